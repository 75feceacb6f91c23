//! `kestrel process telemetry`: the MAVLink ground-station link, a fifth,
//! lightweight process started by `kestrel fly` when `[telemetry] enabled`.
//!
//! It only *listens* to the flight topics (`PlantTruth`, `ActuatorCommand`,
//! `AttitudeSetpoint`, `ProcessStatus`, the applied `PositionSetpoint`) and
//! publishes operator requests on `position_setpoint`, exactly like
//! `kestrel goto`: it is never in the attitude loop's path (a dead or slow
//! telemetry process changes nothing for io/attitude/guidance).
//!
//! The node is [`TelemetryNode`] (a `Trigger::Wall` node of the task graph:
//! every [`kestrel_mavlink::node::TELEMETRY_PERIOD_NS`] it takes the newest
//! flight samples and every status, reads at most 64 command datagrams and
//! sends what is due: HEARTBEAT, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
//! SYS_STATUS at `[telemetry]` rates; STATUSTEXT for failsafe entries/exits
//! of any process) under the realtime driver, in either timing mode.
//!
//! Reported state (inertial NED = Kestrel's frame, body FRD): position,
//! velocity, attitude and rate of `PlantTruth` (the io process's state: truth
//! in simulation; with the hardware backend, whose `PlantTruth` has no state,
//! the attitude and rate the attitude law used — `ActuatorCommand` — and the
//! newest pose's position, velocity zero); armed = `ActuatorCommand.armed`;
//! HEARTBEAT `custom_mode` =
//! the worst `kestrel_bus::msg::mode` of the flight processes (FAILSAFE
//! wins); SYS_STATUS vision health = a pose seen within
//! [`kestrel_mavlink::node::VISION_OK_NS`] and
//! vision not in FAILSAFE.
//!
//! With `telemetry.signing_key_file` the key is read at start (a missing,
//! malformed or too-open file ends the process at start, the error naming the
//! file) and only validly signed MAVLink 2 commands are used; unsigned /
//! wrongly signed / MAVLink 1 frames get no answer and count in
//! `ProcessStatus::rejected`; everything sent is signed.
//!
//! Commands (each COMMAND_LONG answered by COMMAND_ACK):
//! Decisions are [`CommandPolicy`]'s (`kestrel_mavlink::policy`):
//! - SET_POSITION_TARGET_LOCAL_NED (position + optional yaw,
//!   MAV_FRAME_LOCAL_NED): the `kestrel goto` checks (finite, |coordinate| ≤
//!   `kestrel_nodes::validate::MAX_ABS_POSITION_M`) and the flight volume
//!   `[geofence]` (`kestrel_nodes::SetpointGate`); accepted → a
//!   `PositionSetpoint` (yaw ignored → keep the current ψd); refused →
//!   STATUSTEXT with the reason (SET_POSITION_TARGET has no ACK in MAVLink).
//! - MAV_CMD_NAV_LAND: a LAND request on `position_setpoint/land`; guidance
//!   descends at `failsafe.descent_rate_mps` and attitude disarms at the
//!   touchdown. COMMAND_ACK IN_PROGRESS + STATUSTEXT "LAND in progress", then
//!   at the disarm a final COMMAND_ACK ACCEPTED + STATUSTEXT "LAND:
//!   touchdown at z = … m, disarmed". DENIED without a ground and a land
//!   detector, before the first state, when not armed, or outside the fence.
//! - MAV_CMD_COMPONENT_ARM_DISARM: DENIED (the stack arms itself at start and
//!   disarms when `kestrel fly` stops it; there is no arm/disarm request on the
//!   bus), except "arm" while already armed: ACCEPTED (nothing to do).

use super::Ctx;
use crate::driver::ports::BusPorts;
use kestrel_mavlink::node::TelemetryNode;
use kestrel_nodes::graph::Node;

/// The operator-command policy (moved to `kestrel_mavlink::policy`, issue 12).
pub use kestrel_mavlink::policy::{Action, CommandPolicy};

/// Run the telemetry process until stopped.
///
/// # Errors
/// Configuration (address, key file), socket or bus errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    let mut node = TelemetryNode::new(&ctx.cfg)?;
    tracing::info!(
        bind = %node.link().local_addr(),
        target = %ctx.cfg.telemetry.target,
        signed = node.link().signing_enabled(),
        "telemetry: MAVLink link up"
    );
    let mut ports = BusPorts::open(&ctx.bus, &node.decl())?;
    super::drive(ctx, &mut node, &mut ports)
}
