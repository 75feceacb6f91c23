//! Tests of the quad-X mixer.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use approx::assert_relative_eq;
use common::*;
use kestrel_control::mixer::*;
use nalgebra::Vector3;
use proptest::prelude::*;

const P: MixerParams = MixerParams {
    arm_length_m: 0.25,
    torque_coeff_m: 0.016,
    rotor_min_thrust_n: 0.5,
    rotor_max_thrust_n: 12.0,
};

fn mixer() -> QuadXMixer {
    QuadXMixer::new(P).unwrap()
}

fn in_bounds(f: &[f64; 4]) -> bool {
    f.iter()
        .all(|x| *x >= P.rotor_min_thrust_n - 1e-12 && *x <= P.rotor_max_thrust_n + 1e-12)
}

proptest! {
    /// Any feasible set of rotor thrusts is reproduced exactly by mix(unmix(f)), without flags.
    #[test]
    fn mix_unmix_exact_without_saturation(f in proptest::array::uniform4(0.6..11.9f64)) {
        let m = mixer();
        let (t, tau) = m.unmix(&f);
        let out = m.mix(t, &tau);
        prop_assert!(!out.saturation.any());
        prop_assert_eq!(out.saturation.bits(), 0);
        for (got, want) in out.rotor_thrust_n.iter().zip(&f) {
            assert_relative_eq!(got, want, epsilon = 1e-12);
        }
        assert_relative_eq!(out.achieved_thrust_n, t, epsilon = 1e-12);
        assert_relative_eq!(out.achieved_torque_nm, tau, epsilon = 1e-12);
    }

    /// unmix agrees with the physics: Σ r_i × (0, 0, −f_i) and Σ s_i c f_i.
    #[test]
    fn unmix_matches_rotor_geometry(f in proptest::array::uniform4(0.0..12.0f64)) {
        let m = mixer();
        let (t, tau) = m.unmix(&f);
        let pos = m.rotor_positions_m();
        let mut expect = Vector3::zeros();
        for i in 0..4 {
            expect += pos[i].cross(&Vector3::new(0.0, 0.0, -f[i]));
            expect.z += ROTOR_YAW_SIGN[i] * P.torque_coeff_m * f[i];
            assert_relative_eq!(pos[i].norm(), P.arm_length_m, epsilon = 1e-12);
        }
        assert_relative_eq!(t, f.iter().sum::<f64>(), epsilon = 1e-12);
        assert_relative_eq!(tau, expect, epsilon = 1e-12);
    }

    /// Under saturation rotors stay in bounds, a flag is raised, and whatever is not
    /// flagged as given up is delivered exactly. Roll/pitch keep their direction.
    #[test]
    fn saturation_in_bounds_and_reported(t in -10.0..80.0f64, tau in vec3(6.0)) {
        let m = mixer();
        let out = m.mix(t, &tau);
        let s = out.saturation;
        prop_assert!(in_bounds(&out.rotor_thrust_n), "{:?}", out.rotor_thrust_n);
        let a = out.achieved_torque_nm;
        if !s.rotor {
            prop_assert!(!s.any());
            assert_relative_eq!(out.achieved_thrust_n, t, epsilon = 1e-9);
            assert_relative_eq!(a, tau, epsilon = 1e-9);
        }
        if !s.thrust_changed {
            assert_relative_eq!(out.achieved_thrust_n, t, epsilon = 1e-9);
        }
        if !s.roll_pitch_reduced {
            assert_relative_eq!(a.x, tau.x, epsilon = 1e-9);
            assert_relative_eq!(a.y, tau.y, epsilon = 1e-9);
        } else {
            // scaled, same direction, smaller
            let k = a.xy().norm() / tau.xy().norm();
            prop_assert!(k < 1.0 + 1e-12);
            assert_relative_eq!(a.xy(), tau.xy() * k, epsilon = 1e-9);
            // yaw is given up before roll/pitch
            prop_assert!(a.z.abs() < 1e-9);
        }
        if !s.yaw_reduced {
            assert_relative_eq!(a.z, tau.z, epsilon = 1e-9);
        } else {
            prop_assert!(a.z.abs() <= tau.z.abs() + 1e-12 && a.z * tau.z >= -1e-12);
        }
        // Recompute feasibility independently: the command was infeasible iff rotor flag.
        let d = P.arm_length_m / 2f64.sqrt();
        let c = P.torque_coeff_m;
        let raw = [
            t / 4.0 - tau.x / (4.0 * d) + tau.y / (4.0 * d) + tau.z / (4.0 * c),
            t / 4.0 + tau.x / (4.0 * d) - tau.y / (4.0 * d) + tau.z / (4.0 * c),
            t / 4.0 + tau.x / (4.0 * d) + tau.y / (4.0 * d) - tau.z / (4.0 * c),
            t / 4.0 - tau.x / (4.0 * d) - tau.y / (4.0 * d) - tau.z / (4.0 * c),
        ];
        let feasible = raw.iter().all(|x| *x >= P.rotor_min_thrust_n && *x <= P.rotor_max_thrust_n);
        prop_assert_eq!(s.rotor, !feasible);
    }
}

#[test]
fn sign_conventions() {
    let m = mixer();
    let hover = 4.0 * 5.0;
    let f = m.mix(hover, &Vector3::new(0.1, 0.0, 0.0)).rotor_thrust_n;
    // positive roll (right side down): left rotors (rear-left 1, front-left 2) push harder
    assert!(f[1] > f[0] && f[2] > f[3] && f[1] > 5.0 && f[0] < 5.0);
    let f = m.mix(hover, &Vector3::new(0.0, 0.1, 0.0)).rotor_thrust_n;
    // positive pitch (nose up): front rotors (0, 2) push harder
    assert!(f[0] > 5.0 && f[2] > 5.0 && f[1] < 5.0 && f[3] < 5.0);
    let f = m.mix(hover, &Vector3::new(0.0, 0.0, 0.01)).rotor_thrust_n;
    // positive yaw (clockwise from above): CCW rotors (0, 1) push harder
    assert!(f[0] > 5.0 && f[1] > 5.0 && f[2] < 5.0 && f[3] < 5.0);
}

#[test]
fn collective_shift_keeps_torques() {
    let m = mixer();
    // Too much collective, modest torques: thrust reduced, torques kept.
    let tau = Vector3::new(0.2, -0.1, 0.02);
    let out = m.mix(60.0, &tau);
    let s = out.saturation;
    assert!(s.rotor && s.thrust_changed && !s.yaw_reduced && !s.roll_pitch_reduced);
    assert_eq!(s.bits(), 0b1001);
    assert_relative_eq!(out.achieved_torque_nm, tau, epsilon = 1e-12);
    assert!(out.achieved_thrust_n < 60.0);
    assert!(
        out.rotor_thrust_n
            .iter()
            .any(|f| (*f - P.rotor_max_thrust_n).abs() < 1e-12)
    );
}

#[test]
fn yaw_reduced_before_roll_pitch() {
    let m = mixer();
    // Roll alone is feasible, roll + this much yaw is not.
    let tau = Vector3::new(1.5, 0.0, 0.5);
    let out = m.mix(24.0, &tau);
    let s = out.saturation;
    assert!(s.rotor && s.yaw_reduced && !s.roll_pitch_reduced);
    assert_relative_eq!(out.achieved_torque_nm.x, 1.5, epsilon = 1e-12);
    assert_relative_eq!(out.achieved_torque_nm.y, 0.0, epsilon = 1e-12);
    let yaw = out.achieved_torque_nm.z;
    assert!(yaw > 0.0 && yaw < 0.5, "{yaw}");
    // The yaw kept is the most that fits: rotors span the whole range.
    let f = out.rotor_thrust_n;
    let spread =
        f.iter().copied().fold(f64::MIN, f64::max) - f.iter().copied().fold(f64::MAX, f64::min);
    assert_relative_eq!(
        spread,
        P.rotor_max_thrust_n - P.rotor_min_thrust_n,
        epsilon = 1e-9
    );
}

#[test]
fn roll_pitch_scaled_when_alone_infeasible() {
    let m = mixer();
    let tau = Vector3::new(3.0, 2.0, 0.3);
    let out = m.mix(24.0, &tau);
    let s = out.saturation;
    assert!(s.rotor && s.yaw_reduced && s.roll_pitch_reduced);
    let a = out.achieved_torque_nm;
    assert!(a.z.abs() < 1e-12);
    assert_relative_eq!(a.x / a.y, 1.5, epsilon = 1e-12);
    assert!(a.x < 3.0);
    assert!(in_bounds(&out.rotor_thrust_n));
}

#[test]
fn non_finite_command() {
    let m = mixer();
    let out = m.mix(f64::NAN, &Vector3::zeros());
    assert_eq!(out.rotor_thrust_n, [P.rotor_min_thrust_n; 4]);
    assert_eq!(out.saturation.bits(), 0b1111);
    let out = m.mix(10.0, &Vector3::new(0.0, f64::INFINITY, 0.0));
    assert_eq!(out.rotor_thrust_n, [P.rotor_min_thrust_n; 4]);
}

#[test]
fn saturation_bits() {
    let f = |a, b, c, d| SaturationReport {
        rotor: a,
        yaw_reduced: b,
        roll_pitch_reduced: c,
        thrust_changed: d,
    };
    assert_eq!(f(true, false, false, false).bits(), 1);
    assert_eq!(f(false, true, false, false).bits(), 2);
    assert_eq!(f(false, false, true, false).bits(), 4);
    assert_eq!(f(false, false, false, true).bits(), 8);
    assert!(!f(false, false, false, false).any());
    assert!(f(false, false, false, true).any());
}
