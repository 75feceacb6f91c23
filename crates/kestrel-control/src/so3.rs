//! SO(3) helpers (paper Section 2, eqs. (1)–(8)).
//!
//! Conventions: `R` maps body vectors to inertial vectors; Euler angles are the
//! aerospace ZYX set `R = Rz(ψ) Ry(θ) Rx(φ)` in radians; quaternions are
//! `[w, x, y, z]` (scalar first, Hamilton product, body -> inertial).
//! None of these functions allocate.

use nalgebra::{Matrix3, Vector3};

/// Skew-symmetric matrix `b×` of `b` (paper eq. (1)): `hat(b) c = b × c`.
///
/// Unit: that of `b`. Frame: that of `b`.
#[must_use]
#[inline]
pub fn hat(b: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -b.z, b.y, b.z, 0.0, -b.x, -b.y, b.x, 0.0)
}

/// Inverse of [`hat`], the paper's `V(·)` (eq. (2)).
///
/// For a skew-symmetric `m` this is the exact inverse of `hat`. For a general
/// matrix it returns `V(Pa(m))`, i.e. the vee of its antisymmetric part
/// `[(m32 - m23)/2, (m13 - m31)/2, (m21 - m12)/2]`.
#[must_use]
#[inline]
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// Antisymmetric part `Pa(M) = (M − Mᵀ)/2` (paper eq. (3)).
#[must_use]
#[inline]
pub fn pa(m: &Matrix3<f64>) -> Matrix3<f64> {
    (m - m.transpose()) * 0.5
}

/// Symmetric part `Ps(M) = (M + Mᵀ)/2` (paper eq. (3)).
#[must_use]
#[inline]
pub fn ps(m: &Matrix3<f64>) -> Matrix3<f64> {
    (m + m.transpose()) * 0.5
}

/// Rotation angle `γ_R` of a rotation matrix, rad, in `[0, π]`.
///
/// Computed as `atan2(‖V(Pa(R))‖, (tr R − 1)/2)` (sin γ and cos γ, eqs. (7)–(8)),
/// which is accurate near 0 and near π.
#[must_use]
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    let s = vee(r).norm();
    let c = 0.5 * (r.trace() - 1.0);
    s.atan2(c)
}

/// Rotation `R = Rz(psi) Ry(theta) Rx(phi)` from aerospace ZYX Euler angles, rad.
///
/// `phi` roll, `theta` pitch, `psi` yaw. Result maps body to inertial.
#[must_use]
pub fn rotation_from_euler_zyx(phi: f64, theta: f64, psi: f64) -> Matrix3<f64> {
    let (sf, cf) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = psi.sin_cos();
    Matrix3::new(
        cp * ct,
        cp * st * sf - sp * cf,
        cp * st * cf + sp * sf,
        sp * ct,
        sp * st * sf + cp * cf,
        sp * st * cf - cp * sf,
        -st,
        ct * sf,
        ct * cf,
    )
}

/// ZYX Euler angles `[phi, theta, psi]`, rad, of a rotation `R = Rz(psi) Ry(theta) Rx(phi)`.
///
/// Ranges: `phi, psi ∈ (−π, π]`, `theta ∈ [−π/2, π/2]`. At gimbal lock
/// (`|theta| = π/2`) roll and yaw are not separable; the returned pair still
/// reproduces `R` up to rounding as long as `R` is a rotation.
#[must_use]
pub fn euler_zyx_from_rotation(r: &Matrix3<f64>) -> Vector3<f64> {
    let theta = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let c = r[(2, 1)].hypot(r[(2, 2)]);
    if c > 1e-9 {
        Vector3::new(
            r[(2, 1)].atan2(r[(2, 2)]),
            theta,
            r[(1, 0)].atan2(r[(0, 0)]),
        )
    } else {
        // Gimbal lock: put everything into yaw with phi = 0.
        // With phi = 0: R01 = -sin psi, R11 = cos psi (independent of theta).
        Vector3::new(0.0, theta, (-r[(0, 1)]).atan2(r[(1, 1)]))
    }
}

/// Unit quaternion `[w, x, y, z]` of a rotation matrix (Shepperd's method).
///
/// The sign is canonical: `w >= 0`; for half turns (`|w| <= 1e-12`) the first of x, y, z
/// with magnitude above 1e-12 is made positive.
/// The input should be a rotation; it is not re-orthonormalised.
#[must_use]
pub fn quaternion_wxyz_from_rotation(r: &Matrix3<f64>) -> [f64; 4] {
    let tr = r.trace();
    let (m00, m11, m22) = (r[(0, 0)], r[(1, 1)], r[(2, 2)]);
    let mut q = if tr >= m00 && tr >= m11 && tr >= m22 {
        let s = 2.0 * (1.0 + tr).max(0.0).sqrt();
        [
            0.25 * s,
            (r[(2, 1)] - r[(1, 2)]) / s,
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(1, 0)] - r[(0, 1)]) / s,
        ]
    } else if m00 >= m11 && m00 >= m22 {
        let s = 2.0 * (1.0 + m00 - m11 - m22).max(0.0).sqrt();
        [
            (r[(2, 1)] - r[(1, 2)]) / s,
            0.25 * s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
        ]
    } else if m11 >= m22 {
        let s = 2.0 * (1.0 + m11 - m00 - m22).max(0.0).sqrt();
        [
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            0.25 * s,
            (r[(1, 2)] + r[(2, 1)]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + m22 - m00 - m11).max(0.0).sqrt();
        [
            (r[(1, 0)] - r[(0, 1)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
            (r[(1, 2)] + r[(2, 1)]) / s,
            0.25 * s,
        ]
    };
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n > 0.0 && n.is_finite() {
        for c in &mut q {
            *c /= n;
        }
    }
    // Canonical sign. On the w ≈ 0 boundary (half turns) the sign of w is rounding noise,
    // so the first significant vector component decides instead.
    const TIE: f64 = 1e-12;
    let flip = if q[0].abs() > TIE {
        q[0] < 0.0
    } else {
        q[1..]
            .iter()
            .find(|c| c.abs() > TIE)
            .is_some_and(|c| *c < 0.0)
    };
    if flip {
        for c in &mut q {
            *c = -*c;
        }
    }
    if q[0] < 0.0 {
        // only rounding noise of magnitude <= TIE remains here
        q[0] = 0.0;
    }
    q
}

/// Rotation matrix (body -> inertial) of a quaternion `[w, x, y, z]`.
///
/// The quaternion is normalised first; `q` and `−q` give the same matrix.
/// A zero or non-finite quaternion yields the identity.
#[must_use]
pub fn rotation_from_quaternion_wxyz(q: &[f64; 4]) -> Matrix3<f64> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if !(n.is_finite() && n > 0.0) {
        return Matrix3::identity();
    }
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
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

/// Nearest rotation matrix (in the Frobenius norm) to `m`.
///
/// Construction: singular value decomposition `m = U Σ Vᵀ`, result
/// `U diag(1, 1, det(U Vᵀ)) Vᵀ` with the sign correction applied on the
/// smallest singular value (the special orthogonal Procrustes solution; for
/// `det m > 0` it is the orthogonal polar factor). It is the identity map on
/// rotations (up to rounding). If `m` has non-finite entries, or the SVD does
/// not converge, the identity is returned. Stack-only, no allocation.
#[must_use]
pub fn reorthonormalize(m: &Matrix3<f64>) -> Matrix3<f64> {
    if !m.iter().all(|v| v.is_finite()) {
        return Matrix3::identity();
    }
    let Some(svd) = m.try_svd(true, true, f64::EPSILON, 200) else {
        return Matrix3::identity();
    };
    let (Some(mut u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    if (u * v_t).determinant() < 0.0 {
        let s = &svd.singular_values;
        let mut k = 0;
        for i in 1..3 {
            if s[i] < s[k] {
                k = i;
            }
        }
        let mut col = u.column_mut(k);
        col.neg_mut();
    }
    u * v_t
}

/// `true` when `m` is a rotation within `tol`: `max |mᵀm − I| <= tol` and `|det m − 1| <= tol`.
#[must_use]
pub fn is_rotation(m: &Matrix3<f64>, tol: f64) -> bool {
    let e = m.transpose() * m - Matrix3::identity();
    e.amax() <= tol && (m.determinant() - 1.0).abs() <= tol
}
