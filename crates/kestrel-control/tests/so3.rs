//! Tests of `kestrel_control::so3`, including the paper's identities (4)–(8).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use approx::assert_relative_eq;
use common::*;
use kestrel_control::so3::*;
use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

const TOL: f64 = 1e-12;

proptest! {
    #[test]
    fn vee_inverts_hat(a in vec3(10.0)) {
        assert_relative_eq!(vee(&hat(&a)), a, epsilon = TOL);
    }

    #[test]
    fn hat_inverts_vee_on_skew_and_gives_pa_otherwise(m in mat3(10.0)) {
        let s = m - m.transpose();
        assert_relative_eq!(hat(&vee(&s)), s, epsilon = TOL);
        assert_relative_eq!(hat(&vee(&m)), pa(&m), epsilon = TOL);
    }

    #[test]
    fn hat_is_cross_product(a in vec3(10.0), b in vec3(10.0)) {
        assert_relative_eq!(hat(&a) * b, a.cross(&b), epsilon = 1e-10);
        // and it is skew
        assert_relative_eq!(hat(&a).transpose(), -hat(&a), epsilon = TOL);
    }

    #[test]
    fn pa_ps_split(m in mat3(10.0)) {
        assert_relative_eq!(pa(&m) + ps(&m), m, epsilon = TOL);
        assert_relative_eq!(pa(&m).transpose(), -pa(&m), epsilon = TOL);
        assert_relative_eq!(ps(&m).transpose(), ps(&m), epsilon = TOL);
    }

    /// Identity (4): tr(Pa(M) Ps(M)) = 0.
    #[test]
    fn identity_4(m in mat3(10.0)) {
        prop_assert!((pa(&m) * ps(&m)).trace().abs() < 1e-10);
    }

    /// Identity (5): ½ tr(b× M) = −bᵀ V(Pa(M)).
    #[test]
    fn identity_5(b in vec3(10.0), m in mat3(10.0)) {
        let lhs = 0.5 * (hat(&b) * m).trace();
        let rhs = -b.dot(&vee(&pa(&m)));
        assert_relative_eq!(lhs, rhs, epsilon = 1e-9, max_relative = 1e-12);
    }

    /// Identity (6): for skew A, ½ tr(Aᵀ A) = ‖V(A)‖².
    #[test]
    fn identity_6(b in vec3(10.0)) {
        let a = hat(&b);
        assert_relative_eq!(0.5 * (a.transpose() * a).trace(), vee(&a).norm_squared(),
            epsilon = 1e-10, max_relative = 1e-12);
    }

    /// Identity (7): tr(I − R) = 2 (1 − cos γ_R), and rotation_angle recovers γ_R.
    #[test]
    fn identity_7_and_rotation_angle((r, _n, g) in rotation_axis_angle(std::f64::consts::PI)) {
        assert_relative_eq!((Matrix3::identity() - r).trace(), 2.0 * (1.0 - g.cos()), epsilon = 1e-12);
        assert_relative_eq!(rotation_angle(&r), g, epsilon = 1e-7);
    }

    /// Identity (8): ‖V(Pa(R))‖ = cos(γ_R/2) sqrt(tr(I − R)).
    #[test]
    fn identity_8((r, _n, g) in rotation_axis_angle(std::f64::consts::PI)) {
        let lhs = vee(&pa(&r)).norm();
        let rhs = (g / 2.0).cos() * (Matrix3::identity() - r).trace().max(0.0).sqrt();
        assert_relative_eq!(lhs, rhs, epsilon = 1e-9);
    }

    #[test]
    fn euler_matches_elementary_product(phi in -3.1..3.1f64, theta in -3.1..3.1f64, psi in -3.1..3.1f64) {
        let r = rotation_from_euler_zyx(phi, theta, psi);
        assert_relative_eq!(r, rz(psi) * ry(theta) * rx(phi), epsilon = TOL);
        prop_assert!(is_rotation(&r, 1e-12));
    }

    #[test]
    fn euler_round_trip_away_from_gimbal_lock(phi in -3.1..3.1f64, theta in -1.45..1.45f64, psi in -3.1..3.1f64) {
        let r = rotation_from_euler_zyx(phi, theta, psi);
        let e = euler_zyx_from_rotation(&r);
        assert_relative_eq!(e, Vector3::new(phi, theta, psi), epsilon = 1e-9);
    }

    #[test]
    fn euler_from_any_rotation_reproduces_it(r in rotation()) {
        let e = euler_zyx_from_rotation(&r);
        prop_assert!(e.y.abs() <= std::f64::consts::FRAC_PI_2 + 1e-12);
        assert_relative_eq!(rotation_from_euler_zyx(e.x, e.y, e.z), r, epsilon = 1e-9);
    }

    #[test]
    fn quaternion_round_trip(r in rotation()) {
        let q = quaternion_wxyz_from_rotation(&r);
        let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert_relative_eq!(n, 1.0, epsilon = 1e-12);
        prop_assert!(q[0] >= 0.0);
        assert_relative_eq!(rotation_from_quaternion_wxyz(&q), r, epsilon = 1e-12);
    }

    /// q and −q give the same rotation; quaternion_from_rotation returns the canonical one;
    /// an unnormalised quaternion is normalised first.
    #[test]
    fn quaternion_sign_ambiguity_and_normalisation(qv in proptest::array::uniform4(-1.0..1.0f64), scale in 0.1..10.0f64) {
        let n = qv.iter().map(|c| c * c).sum::<f64>().sqrt();
        prop_assume!(n > 1e-3);
        let q: [f64; 4] = qv.map(|c| c / n);
        let neg = q.map(|c| -c);
        let r = rotation_from_quaternion_wxyz(&q);
        assert_relative_eq!(rotation_from_quaternion_wxyz(&neg), r, epsilon = TOL);
        assert_relative_eq!(rotation_from_quaternion_wxyz(&qv.map(|c| c * scale)), r, epsilon = 1e-12);
        prop_assert!(is_rotation(&r, 1e-12));
        let back = quaternion_wxyz_from_rotation(&r);
        let canon = if q[0] < 0.0 { neg } else { q };
        for i in 0..4 {
            prop_assert!((back[i] - canon[i]).abs() < 1e-9, "{back:?} vs {canon:?}");
        }
    }

    /// Hamilton convention, active rotation: q = [cos(g/2), sin(g/2) n] is Rodrigues(n, g).
    #[test]
    fn quaternion_axis_angle_convention((r, n, g) in rotation_axis_angle(3.1)) {
        let (s, c) = (g / 2.0).sin_cos();
        let q = [c, s * n.x, s * n.y, s * n.z];
        assert_relative_eq!(rotation_from_quaternion_wxyz(&q), r, epsilon = 1e-12);
    }

    #[test]
    fn reorthonormalize_gives_nearest_rotation(r in rotation(), noise in mat3(0.2), pert in vec3(0.05)) {
        let m = r + noise;
        prop_assume!(m.determinant() > 0.1);
        let q = reorthonormalize(&m);
        prop_assert!(is_rotation(&q, 1e-10));
        // Local optimality: no nearby rotation is closer to m.
        let d0 = (m - q).norm();
        let other = q * rodrigues(&pert.map(|x| x + 1e-9), pert.norm());
        prop_assert!((m - other).norm() >= d0 - 1e-12);
    }

    #[test]
    fn reorthonormalize_is_identity_on_rotations(r in rotation()) {
        assert_relative_eq!(reorthonormalize(&r), r, epsilon = 1e-12);
    }
}

#[test]
fn yaw_and_pitch_and_roll_senses() {
    // Positive yaw turns the body x axis (north) towards east (e2).
    let r = rotation_from_euler_zyx(0.0, 0.0, 0.3);
    assert_relative_eq!(
        r * Vector3::x(),
        Vector3::new(0.3f64.cos(), 0.3f64.sin(), 0.0),
        epsilon = TOL
    );
    // Positive pitch raises the nose: body x gets a negative (up) e3 component.
    let r = rotation_from_euler_zyx(0.0, 0.3, 0.0);
    assert!((r * Vector3::x()).z < 0.0);
    // Positive roll lowers the right side: body y gets a positive (down) e3 component.
    let r = rotation_from_euler_zyx(0.3, 0.0, 0.0);
    assert!((r * Vector3::y()).z > 0.0);
}

#[test]
fn euler_at_gimbal_lock_reproduces_rotation() {
    for theta in [std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2] {
        let r = rotation_from_euler_zyx(0.4, theta, -1.1);
        let e = euler_zyx_from_rotation(&r);
        assert_relative_eq!(rotation_from_euler_zyx(e.x, e.y, e.z), r, epsilon = 1e-9);
    }
}

#[test]
fn quaternion_canonical_at_half_turn() {
    // 180 deg about -x: w = 0, canonical sign makes x positive.
    let r = rodrigues(&Vector3::new(-1.0, 0.0, 0.0), std::f64::consts::PI);
    let q = quaternion_wxyz_from_rotation(&r);
    assert!(q[0].abs() < 1e-12);
    assert_relative_eq!(q[1], 1.0, epsilon = 1e-12);
    assert_relative_eq!(rotation_angle(&r), std::f64::consts::PI, epsilon = 1e-12);
}

#[test]
fn degenerate_inputs() {
    assert_eq!(
        rotation_from_quaternion_wxyz(&[0.0; 4]),
        Matrix3::identity()
    );
    assert_eq!(
        rotation_from_quaternion_wxyz(&[f64::NAN, 0.0, 0.0, 1.0]),
        Matrix3::identity()
    );
    assert_eq!(
        reorthonormalize(&Matrix3::from_element(f64::NAN)),
        Matrix3::identity()
    );
    // A reflection is mapped to a proper rotation.
    let q = reorthonormalize(&Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0)));
    assert!(is_rotation(&q, 1e-12));
}

#[test]
fn is_rotation_rejects_non_rotations() {
    assert!(is_rotation(&Matrix3::identity(), 1e-12));
    assert!(!is_rotation(
        &Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0)),
        1e-6
    ));
    assert!(!is_rotation(&(Matrix3::identity() * 1.01), 1e-6));
    assert!(!is_rotation(&Matrix3::from_element(f64::NAN), 1e-6));
}
