//! Tests of the position law (16)–(19), (11), the desired attitude and (A.8).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use approx::assert_relative_eq;
use common::*;
use kestrel_control::position::*;
use kestrel_control::so3::{euler_zyx_from_rotation, is_rotation, vee};
use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

fn params() -> PositionParams {
    PositionParams::paper_simulation()
}

fn input(xi: Vector3<f64>, psi: f64) -> PositionInput {
    PositionInput {
        position_error_m: xi,
        yaw_d_rad: psi,
    }
}

fn e3() -> Vector3<f64> {
    Vector3::z()
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    a - t * ((a + std::f64::consts::PI) / t).floor()
}

#[test]
fn hover_gives_mg_and_identity() {
    let p = params();
    let mut c = PositionController::new(p).unwrap();
    let out = c.update(&input(Vector3::zeros(), 0.0), 0.02);
    assert_relative_eq!(out.thrust_n, p.mass_kg * p.gravity_mps2, epsilon = 1e-12);
    assert_relative_eq!(out.rd, Matrix3::identity(), epsilon = 1e-15);
    assert_relative_eq!(
        out.thrust_vector_n,
        e3() * p.mass_kg * p.gravity_mps2,
        epsilon = 1e-12
    );
    assert_eq!(out.omega_d_rps, Vector3::zeros());
    assert_eq!(out.alpha_m, Vector3::zeros());
    assert!(!out.limits.any());
}

#[test]
fn first_update_sets_q_to_xi() {
    let mut c = PositionController::new(params()).unwrap();
    let xi = Vector3::new(4.0, -5.0, 1.5);
    let out = c.update(&input(xi, 0.0), 123.0);
    assert_eq!(out.q_m, xi);
    assert_eq!(out.alpha_m, Vector3::zeros());
}

#[test]
fn reset_makes_alpha_zero_and_ignores_dt() {
    let mut c = PositionController::new(params()).unwrap();
    for k in 0..10 {
        c.update(&input(Vector3::new(k as f64, 1.0, -2.0), 0.0), 0.05);
    }
    let xi = Vector3::new(0.5, 0.25, -1.0);
    c.reset(&xi);
    let out = c.update(&input(xi, 0.0), 1e6);
    assert_eq!(out.alpha_m, Vector3::zeros());
    assert_eq!(out.q_m, xi);
}

proptest! {
    /// The sampled q equals the continuous solution of q̇ = ξ − q for constant ξ,
    /// q(t) = ξ + (q0 − ξ) e^{−t}, at any (random, non-uniform) sample times.
    #[test]
    fn sampled_q_matches_continuous_solution(
        xi0 in vec3(5.0), xi in vec3(5.0),
        dts in proptest::collection::vec(1e-4..0.2f64, 1..40),
    ) {
        let mut c = PositionController::new(params()).unwrap();
        c.reset(&xi0);
        // First update after reset: q stays at xi0, xi is then held from here on.
        let out = c.update(&input(xi, 0.0), 0.5);
        assert_relative_eq!(out.q_m, xi0, epsilon = 1e-15);
        let mut t = 0.0;
        for dt in dts {
            t += dt;
            let out = c.update(&input(xi, 0.0), dt);
            let expect = xi + (xi0 - xi) * (-t).exp();
            assert_relative_eq!(out.q_m, expect, epsilon = 1e-12, max_relative = 1e-12);
            assert_relative_eq!(out.alpha_m, xi - expect, epsilon = 1e-12, max_relative = 1e-12);
        }
    }

    /// The sampled q also matches a fine RK4 integration of q̇ = ξ(t) − q with ξ piecewise constant.
    #[test]
    fn sampled_q_matches_rk4_with_held_xi(xis in proptest::collection::vec(vec3(5.0), 2..10), dt in 0.01..0.1f64) {
        let mut c = PositionController::new(params()).unwrap();
        let mut q = xis[0];
        let mut last = c.update(&input(xis[0], 0.0), dt);
        for w in xis.windows(2) {
            let held = w[0];
            let n = 200;
            let h = dt / n as f64;
            for _ in 0..n {
                let f = |q: Vector3<f64>| held - q;
                let k1 = f(q);
                let k2 = f(q + k1 * (h / 2.0));
                let k3 = f(q + k2 * (h / 2.0));
                let k4 = f(q + k3 * h);
                q += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
            last = c.update(&input(w[1], 0.0), dt);
            assert_relative_eq!(last.q_m, q, epsilon = 1e-10);
        }
        prop_assert!(last.q_m.iter().all(|v| v.is_finite()));
    }

    /// One 4 ms step gives the same state as four 1 ms steps with ξ held constant.
    #[test]
    fn rate_independent(xis in proptest::collection::vec(vec3(5.0), 2..8), psi in -3.0..3.0f64) {
        let mut a = PositionController::new(params()).unwrap();
        let mut b = PositionController::new(params()).unwrap();
        a.update(&input(xis[0], psi), 0.004);
        b.update(&input(xis[0], psi), 0.001);
        for w in xis.windows(2) {
            for _ in 0..3 {
                b.update(&input(w[0], psi), 0.001);
            }
            let oa = a.update(&input(w[1], psi), 0.004);
            let ob = b.update(&input(w[1], psi), 0.001);
            assert_relative_eq!(oa.q_m, ob.q_m, epsilon = 1e-12, max_relative = 1e-12);
            assert_relative_eq!(oa.alpha_m, ob.alpha_m, epsilon = 1e-12, max_relative = 1e-12);
            assert_relative_eq!(oa.thrust_n, ob.thrust_n, epsilon = 1e-12, max_relative = 1e-12);
            assert_relative_eq!(oa.rd, ob.rd, epsilon = 1e-12);
            assert_relative_eq!(oa.omega_d_rps, ob.omega_d_rps, epsilon = 1e-12, max_relative = 1e-10);
        }
    }

    /// Law (18) and (11): N = m (kx ξ + k1 α) + m g e3, T = ‖N‖, R_d e3 = N/T, yaw ψ_d, R_d ∈ SO(3).
    #[test]
    fn thrust_vector_and_desired_attitude(xi0 in vec3(3.0), xi in vec3(3.0), psi in -3.1..3.1f64, dt in 0.001..0.1f64) {
        let p = params();
        let mut c = PositionController::new(p).unwrap();
        c.update(&input(xi0, psi), dt);
        let out = c.update(&input(xi, psi), dt);
        let n = (xi * p.kx + out.alpha_m * p.k1) * p.mass_kg + e3() * (p.mass_kg * p.gravity_mps2);
        assert_relative_eq!(out.thrust_vector_n, n, epsilon = 1e-12);
        assert_relative_eq!(out.thrust_n, n.norm(), epsilon = 1e-12);
        assert_relative_eq!(out.rd * e3(), n / n.norm(), epsilon = 1e-12);
        prop_assert!(is_rotation(&out.rd, 1e-12));
        let e = euler_zyx_from_rotation(&out.rd);
        prop_assert!(wrap(e.z - psi).abs() < 1e-9, "yaw {} vs {}", e.z, psi);
        prop_assert!(!out.limits.any());
        prop_assert_eq!(out.omega_d_rps.z, 0.0);
    }

    /// R_d e3 = r for any unit r (including r3 <= 0) and any yaw.
    #[test]
    fn desired_attitude_third_column(r in unit_axis(), psi in -3.1..3.1f64) {
        let rd = desired_attitude(&r, psi);
        prop_assert!(is_rotation(&rd, 1e-12));
        assert_relative_eq!(rd * e3(), r, epsilon = 1e-12);
    }

    /// Without limits configured no flag is ever raised.
    #[test]
    fn no_limits_no_flags(xis in proptest::collection::vec(vec3(100.0), 1..10)) {
        let mut c = PositionController::new(params()).unwrap();
        for xi in xis {
            let out = c.update(&input(xi, 0.0), 0.02);
            prop_assert_eq!(out.limits.bits(), 0);
        }
    }

    /// With limits: the output always respects them, and a flag is set exactly when the raw
    /// law would have violated the corresponding limit.
    #[test]
    fn limits_respected_and_flagged(xi in vec3(60.0)) {
        let p = PositionParams { thrust_min_n: Some(5.0), thrust_max_n: Some(40.0), max_tilt_deg: Some(30.0), ..params() };
        let mut c = PositionController::new(p).unwrap();
        let out = c.update(&input(xi, 0.0), 0.02);
        let raw = xi * (p.kx * p.mass_kg) + e3() * (p.mass_kg * p.gravity_mps2); // alpha = 0
        let raw_tilt = (raw.z / raw.norm()).acos().to_degrees();
        prop_assert_eq!(out.limits.tilt, raw_tilt > 30.0);
        let tilt = (out.thrust_vector_n.z / out.thrust_n).acos().to_degrees();
        prop_assert!(tilt <= 30.0 + 1e-9);
        prop_assert!(out.thrust_n >= 5.0 - 1e-12 && out.thrust_n <= 40.0 + 1e-12);
        assert_relative_eq!(out.thrust_vector_n.norm(), out.thrust_n, epsilon = 1e-9);
        assert_relative_eq!(out.rd * e3(), out.thrust_vector_n / out.thrust_n, epsilon = 1e-12);
        if !out.limits.any() {
            assert_relative_eq!(out.thrust_vector_n, raw, epsilon = 1e-12);
        }
    }
}

#[test]
fn tilt_limit_keeps_vertical_component() {
    let p = PositionParams {
        max_tilt_deg: Some(20.0),
        ..params()
    };
    let mut c = PositionController::new(p).unwrap();
    let xi = Vector3::new(100.0, -50.0, 0.0);
    let out = c.update(&input(xi, 0.0), 0.02);
    assert!(out.limits.tilt && !out.limits.thrust_min && !out.limits.thrust_max);
    assert_eq!(out.limits.bits(), 4);
    assert_relative_eq!(
        out.thrust_vector_n.z,
        p.mass_kg * p.gravity_mps2,
        epsilon = 1e-12
    );
    let n = out.thrust_vector_n;
    assert_relative_eq!(
        n.xy().norm() / n.z,
        20f64.to_radians().tan(),
        epsilon = 1e-12
    );
    // horizontal direction preserved
    assert_relative_eq!(n.xy().normalize(), xi.xy().normalize(), epsilon = 1e-12);
}

#[test]
fn tilt_limit_when_thrust_points_up() {
    let p = PositionParams {
        max_tilt_deg: Some(35.0),
        ..params()
    };
    let mut c = PositionController::new(p).unwrap();
    // Far above the setpoint (e3 down): raw N3 < 0.
    let out = c.update(&input(Vector3::new(30.0, 0.0, -200.0), 0.0), 0.02);
    assert!(out.limits.tilt);
    let r = out.rd * e3();
    assert!(r.z > 0.0);
    assert_relative_eq!(r.z.acos().to_degrees(), 35.0, epsilon = 1e-9);
    assert!(r.x > 0.0);
}

#[test]
fn thrust_limits_flagged() {
    let p = PositionParams {
        thrust_min_n: Some(10.0),
        thrust_max_n: Some(30.0),
        ..params()
    };
    let mut c = PositionController::new(p).unwrap();
    // Below the setpoint (ξ3 > 0): more thrust.
    let out = c.update(&input(Vector3::new(0.0, 0.0, 50.0), 0.0), 0.02);
    assert!(out.limits.thrust_max && !out.limits.thrust_min && !out.limits.tilt);
    assert_eq!(out.limits.bits(), 2);
    assert_relative_eq!(out.thrust_n, 30.0);
    assert_relative_eq!(out.thrust_vector_n, e3() * 30.0, epsilon = 1e-12);
    c.reset(&Vector3::new(0.0, 0.0, -70.0));
    let out = c.update(&input(Vector3::new(0.0, 0.0, -70.0), 0.0), 0.02);
    assert!(out.limits.thrust_min && !out.limits.thrust_max);
    assert_eq!(out.limits.bits(), 1);
    assert_relative_eq!(out.thrust_n, 10.0);
    // Limits configured but inactive at hover: no flag.
    c.reset(&Vector3::zeros());
    assert!(!c.update(&input(Vector3::zeros(), 0.0), 0.02).limits.any());
}

#[test]
fn limit_flag_bits() {
    let f = |a, b, c| LimitFlags {
        thrust_min: a,
        thrust_max: b,
        tilt: c,
    };
    assert_eq!(f(false, false, false).bits(), 0);
    assert_eq!(f(true, false, false).bits(), 1);
    assert_eq!(f(false, true, false).bits(), 2);
    assert_eq!(f(false, false, true).bits(), 4);
    assert_eq!(f(true, true, true).bits(), 7);
    assert!(!f(false, false, false).any());
    assert!(f(false, false, true).any());
}

/// (A.8): the first two components of the true body rate of R_d(t) (finite difference of
/// successive R_d along a constant-velocity ξ(t)) equal Ω_d1, Ω_d2 with the finite-difference
/// velocity estimate.
#[test]
fn omega_d_matches_rate_of_rd() {
    let p = PositionParams {
        velocity_estimate: VelocityEstimate::FiniteDifference,
        ..params()
    };
    let mut c = PositionController::new(p).unwrap();
    let v = Vector3::new(1.5, -2.0, 0.7);
    let xi0 = Vector3::new(3.0, 4.0, -1.0);
    let h = 1e-4;
    let mut outs = Vec::new();
    c.reset(&(xi0 - v * 2.0));
    for k in 0..20_001 {
        let t = k as f64 * h;
        outs.push(c.update(&input(xi0 - v * 2.0 + v * t, 0.4), h));
    }
    let k = 10_000;
    let rd_dot = (outs[k + 1].rd - outs[k - 1].rd) / (2.0 * h);
    let w_true = vee(&(outs[k].rd.transpose() * rd_dot));
    let w = outs[k].omega_d_rps;
    assert!(w.xy().norm() > 1e-3, "test is not trivial: {w:?}");
    assert_relative_eq!(w.x, w_true.x, epsilon = 1e-6, max_relative = 1e-3);
    assert_relative_eq!(w.y, w_true.y, epsilon = 1e-6, max_relative = 1e-3);
    assert_eq!(w.z, 0.0);
}

#[test]
fn omega_d_alpha_estimate_formula() {
    // With v̂ = α, dN/dt = m kx α; check (A.8) transcribed independently.
    let p = params();
    let mut c = PositionController::new(p).unwrap();
    c.reset(&Vector3::new(1.0, 2.0, 0.5));
    c.update(&input(Vector3::new(1.0, 2.0, 0.5), 0.3), 0.1);
    let out = c.update(&input(Vector3::new(2.0, 1.0, 0.0), 0.3), 0.1);
    let n_dot = out.alpha_m * (p.mass_kg * p.kx);
    let pe3 = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0));
    let w = pe3 * out.rd.transpose() * n_dot / out.thrust_n; // = [Ωd2, −Ωd1, 0]
    assert_relative_eq!(
        out.omega_d_rps,
        Vector3::new(-w.y, w.x, 0.0),
        epsilon = 1e-14
    );
    assert!(out.omega_d_rps.norm() > 1e-4);
}

#[test]
fn bad_dt_does_not_propagate_or_panic() {
    let mut c = PositionController::new(PositionParams {
        velocity_estimate: VelocityEstimate::FiniteDifference,
        ..params()
    })
    .unwrap();
    c.update(&input(Vector3::new(1.0, 0.0, 0.0), 0.0), 0.02);
    for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let out = c.update(&input(Vector3::new(2.0, 0.0, 0.0), 0.0), dt);
        assert_eq!(out.q_m, Vector3::new(1.0, 0.0, 0.0));
        assert!(out.omega_d_rps.iter().all(|v| v.is_finite()));
    }
}
