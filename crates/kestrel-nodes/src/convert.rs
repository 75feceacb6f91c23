//! Small conversions between bus message arrays and nalgebra types used by the
//! nodes (kept local so the nodes only depend on `kestrel_bus::msg`).
//! Rotation matrices in messages are row-major; quaternions `[w, x, y, z]`.

use kestrel_control::so3;
use nalgebra::{Matrix3, Vector3};

/// Row-major array `[r11, r12, r13, r21, …, r33]` of `m`.
#[must_use]
pub fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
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

/// Matrix from a row-major array (inverse of [`row_major`]).
#[must_use]
pub fn from_row_major(a: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::new(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8])
}

/// `[x, y, z]` of a vector.
#[must_use]
pub fn arr3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Vector from `[x, y, z]`.
#[must_use]
pub fn vec3(a: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// Rotation (body→inertial) of a `[w, x, y, z]` quaternion (normalised first).
#[must_use]
pub fn rotation_of_quaternion(q: &[f64; 4]) -> Matrix3<f64> {
    so3::rotation_from_quaternion_wxyz(q)
}

/// ZYX Euler angles `[φ, θ, ψ]` in degrees of a rotation.
#[must_use]
pub fn euler_deg(r: &Matrix3<f64>) -> [f64; 3] {
    let e = so3::euler_zyx_from_rotation(r);
    [e.x.to_degrees(), e.y.to_degrees(), e.z.to_degrees()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_major_round_trip_and_layout() {
        let m = Matrix3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0);
        let a = row_major(&m);
        assert_eq!(a, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(from_row_major(&a), m);
    }

    #[test]
    fn euler_of_quaternion() {
        let r = so3::rotation_from_euler_zyx(0.1, -0.2, 0.3);
        let q = so3::quaternion_wxyz_from_rotation(&r);
        let e = euler_deg(&rotation_of_quaternion(&q));
        approx::assert_relative_eq!(e[0], 0.1f64.to_degrees(), epsilon = 1e-9);
        approx::assert_relative_eq!(e[1], (-0.2f64).to_degrees(), epsilon = 1e-9);
        approx::assert_relative_eq!(e[2], 0.3f64.to_degrees(), epsilon = 1e-9);
    }
}
