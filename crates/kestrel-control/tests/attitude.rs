//! Tests of the attitude law (31), (37), (41) and its Lyapunov function (43).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use approx::assert_relative_eq;
use common::*;
use kestrel_control::attitude::*;
use kestrel_control::so3::{hat, rotation_angle};
use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

#[derive(Clone, Copy)]
struct State {
    r: Matrix3<f64>,
    w: Vector3<f64>,
}

/// Closed attitude dynamics (9): Ṙ = R Ω×, I Ω̇ = −Ω × IΩ + Γ, Γ from the controller.
fn deriv(c: &mut AttitudeController, rd: &Matrix3<f64>, s: &State) -> State {
    let j = c.params().inertia_kgm2;
    let i = Matrix3::from_diagonal(&Vector3::new(j[0], j[1], j[2]));
    let out = c.update(
        &AttitudeInput {
            r: s.r,
            omega_rps: s.w,
            rd: *rd,
            omega_d_rps: Vector3::zeros(),
        },
        0.0,
    );
    let wdot = i.try_inverse().unwrap() * (-s.w.cross(&(i * s.w)) + out.torque_nm);
    State {
        r: s.r * hat(&s.w),
        w: wdot,
    }
}

fn rk4(c: &mut AttitudeController, rd: &Matrix3<f64>, s: &State, h: f64) -> State {
    let add = |a: &State, k: &State, f: f64| State {
        r: a.r + k.r * f,
        w: a.w + k.w * f,
    };
    let k1 = deriv(c, rd, s);
    let k2 = deriv(c, rd, &add(s, &k1, h / 2.0));
    let k3 = deriv(c, rd, &add(s, &k2, h / 2.0));
    let k4 = deriv(c, rd, &add(s, &k3, h));
    State {
        r: s.r + (k1.r + k2.r * 2.0 + k3.r * 2.0 + k4.r) * (h / 6.0),
        w: s.w + (k1.w + k2.w * 2.0 + k3.w * 2.0 + k4.w) * (h / 6.0),
    }
}

fn lyap_of(c: &mut AttitudeController, rd: &Matrix3<f64>, s: &State) -> (f64, f64) {
    let p = *c.params();
    let out = c.update(
        &AttitudeInput {
            r: s.r,
            omega_rps: s.w,
            rd: *rd,
            omega_d_rps: Vector3::zeros(),
        },
        0.0,
    );
    (
        lyapunov(&p, &out.r_tilde, &out.omega_tilde),
        lyapunov_rate_predicted(&p, &out.r_tilde, &out.omega_tilde),
    )
}

fn params_strategy() -> impl Strategy<Value = AttitudeParams> {
    (
        0.05..1.0f64,
        0.1..3.0f64,
        0.1..3.0f64,
        0.1..3.0f64,
        0.05..0.5f64,
        0.05..0.5f64,
        0.05..0.5f64,
    )
        .prop_map(|(epsilon, l, l1, l2, a, b, c)| AttitudeParams {
            epsilon,
            l,
            l1,
            l2,
            inertia_kgm2: [a, b, c],
            omega_d_feedforward: false,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// dL/dt measured by a central finite difference of L along the simulated closed loop
    /// (RK4, tiny step) equals the prediction −(2 l l1/ε)‖V(Pa(R̃))‖² − (l2/ε)‖Ω̃‖² and is <= 0.
    #[test]
    fn lyapunov_rate_matches_prediction(p in params_strategy(), rd in rotation(), r in rotation(), w in vec3(2.0)) {
        let mut c = AttitudeController::new(p).unwrap();
        let s0 = State { r, w };
        let h = 1e-5;
        let fwd = rk4(&mut c, &rd, &s0, h);
        let bwd = rk4(&mut c, &rd, &s0, -h);
        let (l_f, _) = lyap_of(&mut c, &rd, &fwd);
        let (l_b, _) = lyap_of(&mut c, &rd, &bwd);
        let (_, predicted) = lyap_of(&mut c, &rd, &s0);
        let measured = (l_f - l_b) / (2.0 * h);
        prop_assert!(predicted <= 0.0);
        let scale = predicted.abs().max(1.0);
        prop_assert!((measured - predicted).abs() <= 1e-5 * scale,
            "measured {measured}, predicted {predicted}");
    }
}

#[test]
fn converges_from_large_error_with_paper_gains() {
    let mut c = AttitudeController::new(AttitudeParams::paper_simulation()).unwrap();
    let rd = rodrigues(&Vector3::new(0.3, -0.2, 1.0), 0.7);
    let mut s = State {
        r: rodrigues(&Vector3::new(1.0, 1.0, 0.0), 2.0),
        w: Vector3::new(0.5, -0.3, 0.2),
    };
    let h = 1e-3;
    let (mut l_prev, _) = lyap_of(&mut c, &rd, &s);
    for _ in 0..20_000 {
        s = rk4(&mut c, &rd, &s, h);
        let (l, _) = lyap_of(&mut c, &rd, &s);
        assert!(l <= l_prev + 1e-12, "L increased: {l_prev} -> {l}");
        l_prev = l;
    }
    assert!(rotation_angle(&(rd.transpose() * s.r)) < 1e-4);
    assert!(s.w.norm() < 1e-3);
}

#[test]
fn zero_error_gives_gyroscopic_torque_only() {
    let p = AttitudeParams::paper_simulation();
    let mut c = AttitudeController::new(p).unwrap();
    let rd = rodrigues(&Vector3::new(0.1, 0.2, 0.3), 0.4);
    let out = c.update(
        &AttitudeInput {
            r: rd,
            omega_rps: Vector3::zeros(),
            rd,
            omega_d_rps: Vector3::zeros(),
        },
        0.01,
    );
    assert_relative_eq!(out.torque_nm, Vector3::zeros(), epsilon = 1e-12);
    assert_relative_eq!(out.r_tilde, Matrix3::identity(), epsilon = 1e-12);
    assert!(out.attitude_error_rad < 1e-7);
}

#[test]
fn small_roll_error_gives_restoring_torque() {
    let mut c = AttitudeController::new(AttitudeParams::paper_simulation()).unwrap();
    let r = rx(0.1); // rolled right by 0.1 rad, desired level
    let out = c.update(
        &AttitudeInput {
            r,
            omega_rps: Vector3::zeros(),
            rd: Matrix3::identity(),
            omega_d_rps: Vector3::zeros(),
        },
        0.0,
    );
    assert!(out.torque_nm.x < 0.0, "{:?}", out.torque_nm);
    assert!(out.torque_nm.y.abs() < 1e-12 && out.torque_nm.z.abs() < 1e-12);
    assert_relative_eq!(out.attitude_error_rad, 0.1, epsilon = 1e-12);
}

#[test]
fn matches_law_41_written_out() {
    // Independent transcription of (41) on one state.
    let p = AttitudeParams {
        epsilon: 0.4,
        l: 0.9,
        l1: 0.6,
        l2: 0.3,
        inertia_kgm2: [0.1, 0.2, 0.3],
        omega_d_feedforward: false,
    };
    let mut c = AttitudeController::new(p).unwrap();
    let r = rodrigues(&Vector3::new(1.0, -2.0, 0.5), 1.3);
    let rd = rodrigues(&Vector3::new(-0.3, 0.2, 1.0), 0.6);
    let w = Vector3::new(0.3, -1.1, 0.7);
    let out = c.update(
        &AttitudeInput {
            r,
            omega_rps: w,
            rd,
            omega_d_rps: Vector3::new(9.0, 9.0, 9.0),
        },
        0.0,
    );
    let rt = rd.transpose() * r;
    let a = (rt - rt.transpose()) / 2.0;
    let va = Vector3::new(a[(2, 1)], a[(0, 2)], a[(1, 0)]);
    let wt = w * p.epsilon + va * p.l1;
    let s = hat(&w) * rt.transpose() + rt * hat(&w);
    let vs = Vector3::new(s[(2, 1)], s[(0, 2)], s[(1, 0)]);
    let i = Matrix3::from_diagonal(&Vector3::new(0.1, 0.2, 0.3));
    let e2 = p.epsilon * p.epsilon;
    let gamma = w.cross(&(i * w))
        + i * (-wt * (p.l2 / e2) - va * (2.0 * p.l / e2) - vs * (p.l1 / (2.0 * p.epsilon)));
    assert_relative_eq!(out.torque_nm, gamma, epsilon = 1e-12, max_relative = 1e-12);
    assert_relative_eq!(out.omega_tilde, wt, epsilon = 1e-12);
    // skew-symmetry of Ω× R̃ᵀ + R̃ Ω× claimed by the spec
    assert_relative_eq!(s.transpose(), -s, epsilon = 1e-12);
}

#[test]
fn feedforward_uses_error_rate() {
    let base = AttitudeParams::paper_simulation();
    let ff = AttitudeParams {
        omega_d_feedforward: true,
        ..base
    };
    let mut c_off = AttitudeController::new(base).unwrap();
    let mut c_on = AttitudeController::new(ff).unwrap();
    let r = rodrigues(&Vector3::new(1.0, 0.5, -0.2), 0.5);
    let rd = rodrigues(&Vector3::new(0.0, 1.0, 0.3), 0.2);
    let w = Vector3::new(0.2, -0.1, 0.4);
    let wd = Vector3::new(-0.3, 0.6, 0.0);
    // With Ω_d = 0 feed-forward changes nothing.
    let z = AttitudeInput {
        r,
        omega_rps: w,
        rd,
        omega_d_rps: Vector3::zeros(),
    };
    assert_eq!(
        c_off.update(&z, 0.0).torque_nm,
        c_on.update(&z, 0.0).torque_nm
    );
    // Without feed-forward Ω_d is ignored.
    let nz = AttitudeInput {
        omega_d_rps: wd,
        ..z
    };
    assert_eq!(
        c_off.update(&nz, 0.0).torque_nm,
        c_off.update(&z, 0.0).torque_nm
    );
    // On the desired trajectory (R = R_d, Ω = Ω_d) the error terms vanish with feed-forward.
    let on_traj = AttitudeInput {
        r: rd,
        omega_rps: wd,
        rd,
        omega_d_rps: wd,
    };
    let out = c_on.update(&on_traj, 0.0);
    let i = Matrix3::from_diagonal(&Vector3::new(0.13, 0.13, 0.16));
    assert_relative_eq!(out.torque_nm, wd.cross(&(i * wd)), epsilon = 1e-12);
    assert_relative_eq!(out.omega_tilde, Vector3::zeros(), epsilon = 1e-12);
}
