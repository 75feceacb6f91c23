//! Kestrel's task graph: the step logic of the four nodes, shared by
//! `kestrel sim` (one process), the lockstep processes and the real-time
//! processes.
//!
//! Every node works on bus message structs ([`kestrel_bus::msg`]) and takes
//! time as integer nanoseconds: no clocks, no threads, no iceoryx2 calls, no
//! allocation in the per-tick paths.
//!
//! - [`io`]: [`io::IoBackend`] and its simulator [`io::IoSim`] (plant + IMU);
//! - [`vision`]: [`vision::PoseSource`] and the simulated camera [`vision::VisionSim`];
//! - [`guidance`]: [`guidance::GuidanceNode`], the position law (16)–(19);
//! - [`attitude`]: [`attitude::AttitudeNode`], the attitude law (31), (37), (41) + mixer;
//! - [`graph`]: the node interface ([`graph::Node`]), ports, triggers and **the tick order** as data;
//! - [`tasks`]: the four nodes as [`graph::Node`]s; [`driver`]: the in-process driver;
//! - [`sim`]: `kestrel sim` = the in-process driver over the four nodes; [`faults`]: faults as node decorators;
//! - [`record`]: [`record::TrajectoryRecorder`] (CSV rows every 10 ms) and [`record::Summary`].
//!
//! Frames: inertial with e3 **down**, R body→inertial, quaternions `[w, x, y, z]`,
//! Euler ZYX (R = Rz(ψ) Ry(θ) Rx(φ)).

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod attitude;
pub mod convert;
pub mod driver;
pub mod failsafe;
pub mod faults;
pub mod graph;
pub mod guidance;
pub mod io;
pub mod linux;
pub mod record;
pub mod sim;
pub mod tasks;
pub mod validate;
pub mod vision;

pub use attitude::AttitudeNode;
pub use guidance::GuidanceNode;
pub use io::{BackendFault, BackendFaultKind, IoBackend, IoClock, IoSim};
pub use linux::{LinuxIo, LinuxStand, SharedLinuxIo, has_ground_truth};
pub use record::{AlignedRecorder, Epoch, Summary, TrajectoryRecorder};
pub use sim::{SimError, SimObserver, SimResult, TickEvents};
pub use vision::{PoseSource, VisionSim};
