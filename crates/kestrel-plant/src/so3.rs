//! Private SO(3) helpers (kept local so this crate does not depend on `kestrel-control`).
//!
//! Conventions (spec/controller.md): `R` maps body to inertial vectors, ZYX Euler angles
//! `R = Rz(psi) Ry(theta) Rx(phi)`, Hamilton quaternions stored `[w, x, y, z]`.

use nalgebra::{Matrix3, Vector3};

/// Skew matrix `b×` with `hat(b) c = b × c`.
#[inline]
pub(crate) fn hat(b: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -b.z, b.y, b.z, 0.0, -b.x, -b.y, b.x, 0.0)
}

/// Exponential map `exp(hat(w))` (Rodrigues), `w` a rotation vector in rad.
/// Returns exactly the identity for `w = 0`; uses a Taylor expansion for tiny angles.
#[inline]
pub(crate) fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = hat(w);
    if theta2 == 0.0 {
        return Matrix3::identity();
    }
    let (a, b) = if theta2 < 1e-8 {
        // sin(t)/t and (1-cos t)/t^2 to O(t^4); error below 1e-17 here.
        (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0)
    } else {
        let theta = theta2.sqrt();
        (theta.sin() / theta, (1.0 - theta.cos()) / theta2)
    };
    Matrix3::identity() + k * a + (k * k) * b
}

/// `R = Rz(psi) Ry(theta) Rx(phi)` (angles in rad).
#[must_use]
pub(crate) fn rotation_from_euler_zyx(phi: f64, theta: f64, psi: f64) -> Matrix3<f64> {
    let (sf, cf) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = psi.sin_cos();
    Matrix3::new(
        ct * cp,
        sf * st * cp - cf * sp,
        cf * st * cp + sf * sp,
        ct * sp,
        sf * st * sp + cf * cp,
        cf * st * sp - sf * cp,
        -st,
        sf * ct,
        cf * ct,
    )
}

/// ZYX Euler angles `(phi, theta, psi)` in rad of a rotation; `theta` in [-pi/2, pi/2].
#[must_use]
pub(crate) fn euler_zyx_from_rotation(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let theta = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let phi = r[(2, 1)].atan2(r[(2, 2)]);
    let psi = r[(1, 0)].atan2(r[(0, 0)]);
    (phi, theta, psi)
}

/// Unit quaternion `[w, x, y, z]` (Hamilton, `w >= 0`) of a rotation matrix (Shepperd's method).
#[must_use]
pub(crate) fn quaternion_wxyz_from_rotation(r: &Matrix3<f64>) -> [f64; 4] {
    let tr = r[(0, 0)] + r[(1, 1)] + r[(2, 2)];
    let q = if tr > 0.0 {
        let s = 2.0 * (1.0 + tr).sqrt();
        [
            0.25 * s,
            (r[(2, 1)] - r[(1, 2)]) / s,
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(1, 0)] - r[(0, 1)]) / s,
        ]
    } else if r[(0, 0)] > r[(1, 1)] && r[(0, 0)] > r[(2, 2)] {
        let s = 2.0 * (1.0 + r[(0, 0)] - r[(1, 1)] - r[(2, 2)]).sqrt();
        [
            (r[(2, 1)] - r[(1, 2)]) / s,
            0.25 * s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
        ]
    } else if r[(1, 1)] > r[(2, 2)] {
        let s = 2.0 * (1.0 + r[(1, 1)] - r[(0, 0)] - r[(2, 2)]).sqrt();
        [
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            0.25 * s,
            (r[(1, 2)] + r[(2, 1)]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + r[(2, 2)] - r[(0, 0)] - r[(1, 1)]).sqrt();
        [
            (r[(1, 0)] - r[(0, 1)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
            (r[(1, 2)] + r[(2, 1)]) / s,
            0.25 * s,
        ]
    };
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let k = sign / n;
    [q[0] * k, q[1] * k, q[2] * k, q[3] * k]
}

/// Projects a near-rotation matrix onto SO(3) with two Newton–Schulz iterations
/// `R <- R (3 I - R^T R) / 2`, which converge quadratically to the orthogonal polar factor
/// (the closest rotation in Frobenius norm). Leaves an exact rotation such as `I` unchanged.
#[inline]
pub(crate) fn reorthonormalize(r: &Matrix3<f64>) -> Matrix3<f64> {
    let mut x = *r;
    for _ in 0..2 {
        let e = Matrix3::identity() * 3.0 - x.transpose() * x;
        x = x * e * 0.5;
    }
    x
}

/// `||R^T R - I||_max`, the orthonormality defect of a matrix.
#[must_use]
pub(crate) fn orthonormality_error(r: &Matrix3<f64>) -> f64 {
    (r.transpose() * r - Matrix3::identity()).amax()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn rotation_from_quaternion(q: [f64; 4]) -> Matrix3<f64> {
        let [w, x, y, z] = q;
        Matrix3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        )
    }

    proptest! {
        #[test]
        fn hat_is_cross_product(a in prop::array::uniform3(-10.0..10.0f64), b in prop::array::uniform3(-10.0..10.0f64)) {
            let a = Vector3::from(a);
            let b = Vector3::from(b);
            assert_relative_eq!(hat(&a) * b, a.cross(&b), epsilon = 1e-12);
        }

        #[test]
        fn exp_is_a_rotation_about_its_axis(w in prop::array::uniform3(-3.0..3.0f64)) {
            let w = Vector3::from(w);
            let r = exp_so3(&w);
            prop_assert!(orthonormality_error(&r) < 1e-14);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-14);
            assert_relative_eq!(r * w, w, epsilon = 1e-12);
            // Agrees with nalgebra's own axis-angle construction.
            let reference = nalgebra::Rotation3::new(w);
            assert_relative_eq!(r, *reference.matrix(), epsilon = 1e-13);
        }

        #[test]
        fn quaternion_round_trip(w in prop::array::uniform3(-3.1..3.1f64)) {
            let r = exp_so3(&Vector3::from(w));
            let q = quaternion_wxyz_from_rotation(&r);
            prop_assert!(q[0] >= 0.0);
            assert_relative_eq!(rotation_from_quaternion(q), r, epsilon = 1e-12);
        }

        #[test]
        fn euler_round_trip(phi in -3.1..3.1f64, theta in -1.5..1.5f64, psi in -3.1..3.1f64) {
            let r = rotation_from_euler_zyx(phi, theta, psi);
            prop_assert!(orthonormality_error(&r) < 1e-14);
            let (p2, t2, s2) = euler_zyx_from_rotation(&r);
            assert_relative_eq!(p2, phi, epsilon = 1e-9);
            assert_relative_eq!(t2, theta, epsilon = 1e-9);
            assert_relative_eq!(s2, psi, epsilon = 1e-9);
            let reference = nalgebra::Rotation3::from_euler_angles(phi, theta, psi);
            assert_relative_eq!(r, *reference.matrix(), epsilon = 1e-13);
        }

        #[test]
        fn reorthonormalize_projects_perturbed_rotations(w in prop::array::uniform3(-3.0..3.0f64), d in prop::array::uniform3(-1e-6..1e-6f64)) {
            let r = exp_so3(&Vector3::from(w));
            let perturbed = r + Matrix3::from_diagonal(&Vector3::from(d));
            let fixed = reorthonormalize(&perturbed);
            prop_assert!(orthonormality_error(&fixed) < 1e-15);
            assert_relative_eq!(fixed, r, epsilon = 1e-5);
        }
    }

    #[test]
    fn identity_is_a_fixed_point() {
        assert_eq!(reorthonormalize(&Matrix3::identity()), Matrix3::identity());
        assert_eq!(exp_so3(&Vector3::zeros()), Matrix3::identity());
    }
}
