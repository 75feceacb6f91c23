//! # kestrel-geometry
//!
//! The SO(3) helpers of the paper's Section 2 (eqs. (1)–(8)), shared by the plant model
//! (`kestrel-plant`) and the control laws (`kestrel-control`) so that neither depends on the
//! other and there is one implementation of each conversion.
//!
//! Conventions (the paper's, and `docs/architecture.md` "Frames and units"):
//! - `R` maps body vectors to inertial vectors;
//! - Euler angles are the aerospace ZYX set `R = Rz(ψ) Ry(θ) Rx(φ)`, radians;
//! - quaternions are `[w, x, y, z]` (scalar first, Hamilton product, body -> inertial);
//! - `f64` everywhere; no function allocates, locks or logs.
//!
//! Modules:
//! - [`skew`]: `hat` (1), `vee` (2), `Pa`/`Ps` (3);
//! - [`euler`]: ZYX Euler angles ↔ rotation matrix (with the plant's pinned rounding variant);
//! - [`quaternion`]: unit quaternion ↔ rotation matrix;
//! - [`exp`]: exponential map and rotation angle (7)–(8);
//! - [`orthonormal`]: orthonormality defect and the two re-orthonormalisations (the cheap
//!   Newton–Schulz step of the plant's integrator, the exact SVD projection);
//! - [`bounds`](mod@crate::bounds): the allowed range of a numeric parameter ([`Bounds`], [`bounds!`]), shared by
//!   the parameter structs of both crates (not geometry, but the one crate below both).
//!
//! The numerics are pinned: the plant's trajectory and the lockstep = `kestrel sim` identity
//! depend on the exact floating-point operations here, so any change of operation order must be
//! checked against `kestrel sim` output byte for byte.

pub mod bounds;
pub mod euler;
pub mod exp;
pub mod orthonormal;
pub mod quaternion;
pub mod skew;
#[cfg(feature = "testing")]
pub mod testing;

pub use bounds::{Bounds, OutOfBounds};
pub use euler::{
    euler_zyx_from_rotation, rotation_from_euler_zyx, rotation_from_euler_zyx_roll_first,
};
pub use exp::{exp_so3, rotation_angle};
pub use orthonormal::{
    is_rotation, nearest_rotation_svd, orthonormality_error, reorthonormalize_newton_schulz,
};
pub use quaternion::{quaternion_wxyz_from_rotation, rotation_from_quaternion_wxyz};
pub use skew::{hat, pa, ps, vee};
