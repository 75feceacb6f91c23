//! Frame conventions and conversion into Kestrel's inertial frame.
//!
//! Kestrel's inertial frame I has **e3 pointing down** and is NED-like: when a
//! source uses `frame = "ned"`, Kestrel's `x, y, z` **are** NED north, east,
//! down (m), and the body frame is FRD (x forward, y right, z down); Kestrel
//! quaternions `[w, x, y, z]` rotate body (FRD) vectors into I. This is also
//! MAVLink's own convention for ATT_POS_MOCAP, VISION_POSITION_ESTIMATE and
//! LOCAL_POSITION_NED, so NED input passes through unchanged.
//!
//! With `frame = "enu"` (ROS REP-103, most vision pipelines and many mocap
//! bridges) the world is ENU (x east, y north, z up) and the body FLU
//! (x forward, y left, z up):
//! - position `(x_e, y_n, z_u)` → Kestrel `(y_n, x_e, −z_u)`;
//! - attitude: `R_K = T · R_enu · B`, with `T = [[0,1,0],[1,0,0],[0,0,−1]]`
//!   (ENU → NED, a 180° turn about (1,1,0)/√2, quaternion `(0, ½√2, ½√2, 0)`)
//!   and `B = diag(1, −1, −1)` (FRD → FLU, 180° about x, quaternion
//!   `(0, 1, 0, 0)`); as quaternions `q_K = q_T ⊗ q_enu ⊗ q_B`.
//!   A vehicle whose FLU nose points east (ENU yaw 0) has NED yaw +90°.
//!
//! Euler angles are ZYX (R = Rz(ψ) Ry(θ) Rx(φ)) in the source's own frames.

use std::f64::consts::FRAC_1_SQRT_2;

/// World (inertial) frame of a source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WorldFrame {
    /// x north, y east, z down (Kestrel's own frame; MAVLink's LOCAL_NED).
    #[default]
    Ned,
    /// x east, y north, z up (ROS REP-103).
    Enu,
}

/// Body frame of a source's attitude.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BodyFrame {
    /// x forward, y right, z down (Kestrel's own body frame; MAVLink's).
    #[default]
    Frd,
    /// x forward, y left, z up (ROS REP-103).
    Flu,
}

/// A source's frame convention as selected in config (`frame = "ned" | "enu"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Frame {
    /// World NED, body FRD: passes through unchanged.
    #[default]
    Ned,
    /// World ENU, body FLU (ROS convention).
    Enu,
}

impl Frame {
    /// World frame of this convention.
    pub const fn world(self) -> WorldFrame {
        match self {
            Frame::Ned => WorldFrame::Ned,
            Frame::Enu => WorldFrame::Enu,
        }
    }
    /// Body frame of this convention.
    pub const fn body(self) -> BodyFrame {
        match self {
            Frame::Ned => BodyFrame::Frd,
            Frame::Enu => BodyFrame::Flu,
        }
    }
    /// Parse the config spelling `"ned"` / `"enu"` (case-insensitive).
    pub fn from_name(name: &str) -> Option<Frame> {
        match name.to_ascii_lowercase().as_str() {
            "ned" => Some(Frame::Ned),
            "enu" => Some(Frame::Enu),
            _ => None,
        }
    }
}

/// Quaternion of T (ENU → NED): 180° about (1, 1, 0)/√2.
const Q_NED_ENU: [f64; 4] = [0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2, 0.0];
/// Quaternion of B (FRD → FLU): 180° about x.
const Q_FLU_FRD: [f64; 4] = [0.0, 1.0, 0.0, 0.0];

/// Hamilton product `a ⊗ b` of quaternions `[w, x, y, z]`.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// Conjugate of a quaternion `[w, x, y, z]` (the inverse rotation when unit).
pub fn quat_conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Rotate vector `v` by unit quaternion `q`: `R(q) v`.
pub fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(quat_mul(q, [0.0, v[0], v[1], v[2]]), quat_conj(q));
    [p[1], p[2], p[3]]
}

/// Normalise `q` to unit norm with `w >= 0` (the canonical sign). Returns
/// `None` when `q` is not finite or its norm differs from 1 by more than
/// `tolerance` (so a zeroed or garbage quaternion is refused, not "fixed").
pub fn quat_normalize(q: [f64; 4], tolerance: f64) -> Option<[f64; 4]> {
    if !q.iter().all(|c| c.is_finite()) {
        return None;
    }
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if n <= 0.0 || (n - 1.0).abs() > tolerance {
        return None;
    }
    let s = if q[0] < 0.0 { -1.0 / n } else { 1.0 / n };
    Some([q[0] * s, q[1] * s, q[2] * s, q[3] * s])
}

/// Quaternion `[w, x, y, z]` of ZYX Euler angles (rad): `R = Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn quat_from_euler_zyx(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll_rad).sin_cos();
    let (sp, cp) = (0.5 * pitch_rad).sin_cos();
    let (sy, cy) = (0.5 * yaw_rad).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// Yaw ψ (rad, ZYX) of a unit quaternion `[w, x, y, z]`, in (−π, π].
pub fn yaw_of_quat(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Position (m) in `world` → Kestrel inertial (NED: north, east, down), m.
/// NED passes through; ENU `(x_e, y_n, z_u)` → `(y_n, x_e, −z_u)`.
pub fn position_to_kestrel(p: [f64; 3], world: WorldFrame) -> [f64; 3] {
    match world {
        WorldFrame::Ned => p,
        WorldFrame::Enu => [p[1], p[0], -p[2]],
    }
}

/// Kestrel inertial position (NED, m) → position in `world`, m (inverse of
/// [`position_to_kestrel`]).
pub fn position_from_kestrel(p: [f64; 3], world: WorldFrame) -> [f64; 3] {
    // The ENU↔NED map is its own inverse.
    position_to_kestrel(p, world)
}

/// Attitude quaternion `[w, x, y, z]` (source body → source world) → Kestrel's
/// (FRD body → NED inertial): `q_K = q_T ⊗ q ⊗ q_B` with `q_T` = identity for
/// NED world / `(0, ½√2, ½√2, 0)` for ENU, and `q_B` = identity for FRD body /
/// `(0, 1, 0, 0)` for FLU. Not normalised (use [`quat_normalize`]).
pub fn quaternion_to_kestrel(q: [f64; 4], world: WorldFrame, body: BodyFrame) -> [f64; 4] {
    let q = match world {
        WorldFrame::Ned => q,
        WorldFrame::Enu => quat_mul(Q_NED_ENU, q),
    };
    match body {
        BodyFrame::Frd => q,
        BodyFrame::Flu => quat_mul(q, Q_FLU_FRD),
    }
}

/// Kestrel attitude (FRD → NED) → source convention (body → world), the
/// inverse of [`quaternion_to_kestrel`].
pub fn quaternion_from_kestrel(q: [f64; 4], world: WorldFrame, body: BodyFrame) -> [f64; 4] {
    let q = match world {
        WorldFrame::Ned => q,
        WorldFrame::Enu => quat_mul(quat_conj(Q_NED_ENU), q),
    };
    match body {
        BodyFrame::Frd => q,
        BodyFrame::Flu => quat_mul(q, quat_conj(Q_FLU_FRD)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn arb_unit_quat() -> impl Strategy<Value = [f64; 4]> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
            .prop_filter("non-degenerate", |(a, b, c, d)| {
                a * a + b * b + c * c + d * d > 1e-3
            })
            .prop_map(|(a, b, c, d)| {
                let n = (a * a + b * b + c * c + d * d).sqrt();
                [a / n, b / n, c / n, d / n]
            })
    }

    fn same_rotation(a: [f64; 4], b: [f64; 4]) {
        let dot: f64 = a.iter().zip(b.iter()).map(|(x, y)| x * y).sum();
        assert_relative_eq!(dot.abs(), 1.0, epsilon = 1e-9);
    }

    #[test]
    fn enu_nose_east_is_ned_yaw_plus_90() {
        let q = quaternion_to_kestrel([1.0, 0.0, 0.0, 0.0], WorldFrame::Enu, BodyFrame::Flu);
        let q = quat_normalize(q, 1e-9).unwrap();
        assert_relative_eq!(yaw_of_quat(q), std::f64::consts::FRAC_PI_2, epsilon = 1e-12);
        // Nose (body x) points east in NED: (0, 1, 0).
        let nose = quat_rotate(q, [1.0, 0.0, 0.0]);
        assert_relative_eq!(nose[1], 1.0, epsilon = 1e-12);
        // Body z (FRD down) points down.
        let down = quat_rotate(q, [0.0, 0.0, 1.0]);
        assert_relative_eq!(down[2], 1.0, epsilon = 1e-12);
    }

    #[test]
    fn enu_position_maps_to_y_x_minus_z() {
        assert_eq!(
            position_to_kestrel([1.0, 2.0, 3.0], WorldFrame::Enu),
            [2.0, 1.0, -3.0]
        );
        assert_eq!(
            position_to_kestrel([1.0, 2.0, 3.0], WorldFrame::Ned),
            [1.0, 2.0, 3.0]
        );
    }

    #[test]
    fn euler_matches_yaw() {
        let q = quat_from_euler_zyx(0.0, 0.0, 0.7);
        assert_relative_eq!(yaw_of_quat(q), 0.7, epsilon = 1e-12);
    }

    #[test]
    fn normalize_refuses_garbage() {
        assert!(quat_normalize([0.0; 4], 0.1).is_none());
        assert!(quat_normalize([f64::NAN, 0.0, 0.0, 1.0], 0.1).is_none());
        assert!(quat_normalize([2.0, 0.0, 0.0, 0.0], 0.1).is_none());
        let q = quat_normalize([-1.01, 0.0, 0.0, 0.0], 0.1).unwrap();
        assert_relative_eq!(q[0], 1.0, epsilon = 1e-12);
    }

    proptest! {
        /// The converted attitude maps a Kestrel body vector exactly as the
        /// source attitude maps the same physical vector, in each frame:
        /// R_K v_frd = T R_src (B v_frd).
        #[test]
        fn enu_attitude_consistent_with_vectors(q in arb_unit_quat(),
                                                v in proptest::array::uniform3(-10.0f64..10.0)) {
            let qk = quaternion_to_kestrel(q, WorldFrame::Enu, BodyFrame::Flu);
            let lhs = quat_rotate(qk, v);
            let v_flu = [v[0], -v[1], -v[2]];
            let w_enu = quat_rotate(q, v_flu);
            let rhs = position_to_kestrel(w_enu, WorldFrame::Enu);
            for i in 0..3 {
                prop_assert!((lhs[i] - rhs[i]).abs() < 1e-9);
            }
        }

        #[test]
        fn quaternion_round_trip(q in arb_unit_quat(), enu in any::<bool>(), flu in any::<bool>()) {
            let w = if enu { WorldFrame::Enu } else { WorldFrame::Ned };
            let b = if flu { BodyFrame::Flu } else { BodyFrame::Frd };
            let back = quaternion_from_kestrel(quaternion_to_kestrel(q, w, b), w, b);
            same_rotation(back, q);
            let n: f64 = quaternion_to_kestrel(q, w, b).iter().map(|c| c * c).sum();
            prop_assert!((n - 1.0).abs() < 1e-12);
        }

        #[test]
        fn position_round_trip(p in proptest::array::uniform3(-1e3f64..1e3), enu in any::<bool>()) {
            let w = if enu { WorldFrame::Enu } else { WorldFrame::Ned };
            prop_assert_eq!(position_from_kestrel(position_to_kestrel(p, w), w), p);
        }

        #[test]
        fn ned_passthrough(q in arb_unit_quat()) {
            prop_assert_eq!(quaternion_to_kestrel(q, WorldFrame::Ned, BodyFrame::Frd), q);
        }

        #[test]
        fn euler_zyx_is_rz_ry_rx(r in -3.0f64..3.0, p in -1.5f64..1.5, y in -3.0f64..3.0) {
            let q = quat_from_euler_zyx(r, p, y);
            let rz = [(0.5 * y).cos(), 0.0, 0.0, (0.5 * y).sin()];
            let ry = [(0.5 * p).cos(), 0.0, (0.5 * p).sin(), 0.0];
            let rx = [(0.5 * r).cos(), (0.5 * r).sin(), 0.0, 0.0];
            let expect = quat_mul(quat_mul(rz, ry), rx);
            for i in 0..4 {
                prop_assert!((q[i] - expect[i]).abs() < 1e-12);
            }
        }
    }
}
