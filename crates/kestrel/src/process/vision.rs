//! `kestrel-vision`: publishes `PoseSample`s from a pose source (`[vision]
//! source`): `sim` ([`VisionSim`], the simulated camera fed with
//! `PlantTruth`) or `replay` ([`ReplaySource`]: a recorded run's poses at
//! their original timing on the camera's time line) as the vision node
//! ([`VisionTask`], which keeps the camera on its own time line) under the
//! lockstep or realtime driver; `mavlink` ([`PoseIngestNode`], real-time
//! only): ATT_POS_MOCAP / VISION_POSITION_ESTIMATE / ODOMETRY on
//! `vision.mavlink.bind`, converted from `vision.mavlink.frame` (NED, or ENU
//! (x, y, z) ↦ (y, x, −z)) into Kestrel's inertial frame (e3 down), stamped
//! with the capture time in `CLOCK_MONOTONIC` ns (receive − `latency_ms`,
//! or the sender's stamp through TIMESYNC); its status fields are
//! documented on [`PoseIngestNode`]. The test hook `[faults]
//! malformed_pose_every_n` decorates the node ([`InjectAfterPoses`]).
//!
//! Adding a pose source: implement [`kestrel_nodes::PoseSource`] and add
//! its arm to the `match` below plus its `[vision] source` value.

use super::Ctx;
use crate::driver::ports::BusPorts;
use anyhow::Context;
use kestrel_config::VisionSource;
use kestrel_mavlink::node::{PoseIngestNode, ReplaySource};
use kestrel_nodes::faults::InjectAfterPoses;
use kestrel_nodes::graph::Node;
use kestrel_nodes::tasks::VisionTask;
use kestrel_nodes::{PoseSource, VisionSim};

/// Run vision until stopped.
///
/// # Errors
/// Parameter or bus errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    match ctx.cfg.vision.source {
        VisionSource::Sim => {
            let source = VisionSim::new(ctx.cfg.camera_params(), ctx.cfg.plant.step_hz)
                .context("vision: invalid camera parameters")?;
            drive_source(ctx, source)
        }
        VisionSource::Replay => {
            let source = ReplaySource::from_config(&ctx.cfg)?;
            drive_source(ctx, source)
        }
        VisionSource::Mavlink => {
            let mut node = PoseIngestNode::new(&ctx.cfg)?;
            tracing::info!(addr = %node.local_addr(), frame = ?ctx.cfg.vision.mavlink.frame, "vision: listening for MAVLink poses");
            let mut ports = BusPorts::open(&ctx.bus, &node.decl())?;
            super::drive(ctx, &mut node, &mut ports)
        }
    }
}

fn drive_source<S: PoseSource>(ctx: &mut Ctx, source: S) -> anyhow::Result<()> {
    let task = VisionTask::new(source, ctx.cfg.step_ns());
    let mut node = InjectAfterPoses::from_config(task, &ctx.cfg);
    let mut ports = BusPorts::open(&ctx.bus, &node.decl())?;
    super::drive(ctx, &mut node, &mut ports)
}
