//! Kestrel's MAVLink edge, as a library the vision process and the telemetry
//! link call (no iceoryx2: only [`kestrel_bus::msg`] structs cross this API).
//!
//! - [`frames`]: NED/ENU (and FRD/FLU body) conversion into Kestrel's inertial
//!   frame (e3 down: Kestrel x, y, z = NED north, east, down).
//! - [`wire`]: splitting a UDP datagram into MAVLink v1/v2 frames with the
//!   `mavlink` crate's CRC and payload parsers, classifying every failure as a
//!   [`Reject`] reason.
//! - [`ingest`]: [`PoseIngest`], a non-blocking UDP listener for
//!   ATT_POS_MOCAP, VISION_POSITION_ESTIMATE and ODOMETRY that answers and uses
//!   TIMESYNC, stamps each pose with its capture time in local monotonic time,
//!   filters by system/component id (and optionally MAVLink 2 signing, feature
//!   `signing`), and counts rejections per reason.
//! - [`stats`]: achieved rate, current and longest gap of a pose stream.
//! - [`replay`]: poses from a run folder's MCAP or a CSV at their original timing.
//! - [`policy`]: [`CommandPolicy`], what an operator command turns into
//!   (geofence, LAND only where the touchdown can be sensed).
//! - [`px4sim`]: [`px4sim::Px4SimBackend`], the io backend for PX4's Simulator
//!   MAVLink API (jMAVSim, Gazebo Classic) over TCP, either role.
//! - [`telemetry`]: [`Telemetry`], the ground-station link (HEARTBEAT,
//!   ATTITUDE_QUATERNION, LOCAL_POSITION_NED, SYS_STATUS, STATUSTEXT out;
//!   SET_POSITION_TARGET_LOCAL_NED and COMMAND_LONG in, answered by COMMAND_ACK).
//!
//! Time: every `now_ns` argument is the caller's clock in ns (`CLOCK_MONOTONIC`
//! in real-time mode), the same clock as the bus header stamps. Nothing here
//! blocks: sockets are non-blocking and each poll reads a bounded number of
//! datagrams.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]
// MAVLink message structs gain fields when any crate in the build enables the
// mavlink feature `mav2-message-extensions`; `..Default::default()` keeps our
// struct literals compiling under either feature set.
#![allow(clippy::needless_update)]

pub mod frames;
pub mod ingest;
pub mod node;
pub mod policy;
pub mod px4sim;
pub mod replay;
pub mod signing;
pub mod stats;
pub mod telemetry;
pub mod wire;

pub use frames::{BodyFrame, Frame, WorldFrame};
pub use ingest::{
    IngestCounters, IngestError, PoseDecoder, PoseIngest, PoseIngestConfig, SigningKey, TimeSource,
    TimesyncEstimator, decode_datagram,
};
pub use policy::{Action, CommandPolicy};
pub use replay::{PoseReplay, ReplayError, ReplayPlayer, ReplayPose};
pub use signing::SignatureFault;
pub use stats::RateStats;
pub use telemetry::{
    CommandDecision, CommandFrameRejects, CommandReject, OperatorCommand, Severity, Telemetry,
    TelemetryConfig, TelemetryCounters, TelemetryError, TelemetryInput, TelemetryRates,
};
pub use wire::{ParsedFrame, Reject};

/// Re-export of the `mavlink` crate (common dialect), so callers and tests
/// build packets with the exact version this crate parses.
pub use mavlink;
