//! Conversions between message fields and nalgebra types, used at the edge
//! of each process (messages stay plain arrays so they are pointer-free and
//! byte-comparable).
//!
//! Conventions: quaternions are `[w, x, y, z]` of the body → inertial
//! rotation R; rotation matrices are stored row-major
//! `[r11, r12, r13, r21, …, r33]`; vectors keep their frame (the field's doc
//! says which).

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// `[x, y, z]` → `Vector3` (same frame and unit as the field).
pub fn vec3(a: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// `Vector3` → `[x, y, z]` (same frame and unit).
pub fn arr3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// `[w, x, y, z]` → unit quaternion (body → inertial). The input is
/// re-normalised; a zero quaternion gives the identity.
pub fn quat(wxyz: &[f64; 4]) -> UnitQuaternion<f64> {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    if q.norm_squared() == 0.0 || !q.norm_squared().is_finite() {
        return UnitQuaternion::identity();
    }
    UnitQuaternion::from_quaternion(q)
}

/// Unit quaternion (body → inertial) → `[w, x, y, z]`.
pub fn wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// `[w, x, y, z]` → rotation matrix R (body → inertial).
pub fn quat_to_matrix(wxyz: &[f64; 4]) -> Matrix3<f64> {
    *quat(wxyz).to_rotation_matrix().matrix()
}

/// Rotation matrix R (body → inertial, assumed orthonormal) → `[w, x, y, z]`
/// with `w >= 0`.
pub fn matrix_to_quat(r: &Matrix3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let a = wxyz(&q);
    if a[0] < 0.0 {
        [-a[0], -a[1], -a[2], -a[3]]
    } else {
        a
    }
}

/// Row-major `[r11, r12, r13, r21, …, r33]` → `Matrix3`.
pub fn matrix_from_row_major(a: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_row_slice(a)
}

/// `Matrix3` → row-major `[r11, r12, r13, r21, …, r33]`.
pub fn matrix_to_row_major(m: &Matrix3<f64>) -> [f64; 9] {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn angles() -> impl Strategy<Value = (f64, f64, f64)> {
        (-3.1f64..3.1, -1.5f64..1.5, -3.1f64..3.1)
    }

    #[test]
    fn row_major_layout_is_rows_first() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];
        let m = matrix_from_row_major(&a);
        assert_eq!(m[(0, 1)], 2.0);
        assert_eq!(m[(1, 0)], 4.0);
        assert_eq!(m[(2, 2)], 9.0);
        assert_eq!(matrix_to_row_major(&m), a);
    }

    #[test]
    fn quat_order_is_wxyz() {
        // 90 degrees about body z: w = cos 45°, z = sin 45°.
        let h = core::f64::consts::FRAC_1_SQRT_2;
        let q = quat(&[h, 0.0, 0.0, h]);
        let r = q.to_rotation_matrix();
        let ex = r * Vector3::x();
        assert_relative_eq!(ex, Vector3::y(), epsilon = 1e-12);
    }

    #[test]
    fn zero_quaternion_is_identity() {
        assert_eq!(quat(&[0.0; 4]), UnitQuaternion::identity());
    }

    proptest! {
        #[test]
        fn vec_round_trip(x in -1e6f64..1e6, y in -1e6f64..1e6, z in -1e6f64..1e6) {
            let a = [x, y, z];
            prop_assert_eq!(arr3(&vec3(&a)), a);
        }

        #[test]
        fn matrix_row_major_round_trip(v in proptest::array::uniform9(-10.0f64..10.0)) {
            prop_assert_eq!(matrix_to_row_major(&matrix_from_row_major(&v)), v);
        }

        #[test]
        fn quat_round_trip((r, p, y) in angles()) {
            let q = UnitQuaternion::from_euler_angles(r, p, y);
            let back = quat(&wxyz(&q));
            assert_relative_eq!(back.angle_to(&q), 0.0, epsilon = 1e-9);
        }

        #[test]
        fn quat_matrix_round_trip((r, p, y) in angles()) {
            let q = UnitQuaternion::from_euler_angles(r, p, y);
            let a = wxyz(&q);
            let m = quat_to_matrix(&a);
            let b = matrix_to_quat(&m);
            let qb = quat(&b);
            assert_relative_eq!(qb.angle_to(&q), 0.0, epsilon = 1e-9);
            assert!(b[0] >= 0.0);
            assert_relative_eq!(quat_to_matrix(&b), m, epsilon = 1e-9);
        }
    }
}
