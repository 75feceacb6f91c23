//! Small conversions between bus message arrays and nalgebra types used by the
//! nodes (the array conversions are `kestrel_bus::convert`'s).
//! Rotation matrices in messages are row-major; quaternions `[w, x, y, z]`.

use kestrel_control::so3;
use nalgebra::Matrix3;

// The array ↔ nalgebra conversions are the bus's own edge conversions
// (`kestrel_bus::convert`), re-exported under the names the nodes use.
pub use kestrel_bus::convert::{
    arr3, matrix_from_row_major as from_row_major, matrix_to_row_major as row_major, vec3,
};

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
