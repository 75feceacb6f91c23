//! `kestrel-guidance`: the guidance node ([`GuidanceTask`]: position law
//! (16)–(19), (11) on each `PoseSample` (trigger `pose`) or at its own rate
//! (trigger `fixed_rate`, with the newest pose), the pose gate and the
//! vision-loss failsafe) under the lockstep or realtime driver.
//!
//! χd and ψd come from the configuration and from `PositionSetpoint`
//! messages (`kestrel goto`, telemetry; the topic keeps a history of 1 so a
//! late joiner gets the last one). When χd changes, the law's virtual state
//! q is shifted by the same offset (see `GuidanceNode::on_position_setpoint`),
//! so the thrust does not jump. Each applied setpoint is echoed on
//! `position_setpoint/applied`, stamped with the guidance update that applied
//! it and `header.source_*` = the request's stamp and seq, so `kestrel goto`
//! can confirm it and the recorder knows χd per row.

use super::Ctx;
use crate::driver::ports::BusPorts;
use anyhow::Context;
use kestrel_bus::msg::{Header, RejectCounts, process_id};
use kestrel_bus::{Publisher, now_ns};
use kestrel_nodes::GuidanceNode;
use kestrel_nodes::graph::Node;
use kestrel_nodes::tasks::GuidanceTask;

/// Run guidance until stopped; report the rejected inputs at exit.
///
/// # Errors
/// Parameter or bus errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    let node = GuidanceNode::from_config(&ctx.cfg).context("guidance: invalid parameters")?;
    let mut node = GuidanceTask::new(node, &ctx.cfg);
    let mut ports = BusPorts::open(&ctx.bus, &node.decl())?;
    // Opened before the flight: a publisher's samples vanish with it, so it
    // lives until the process's final linger, which ends once the launcher
    // has recorded the final status published after the counts (its
    // recorder drains statuses before reject counts, so it holds both).
    let mut rejects = ctx.bus.publisher::<RejectCounts>()?;
    let r = super::drive(ctx, &mut node, &mut ports);
    report_rejects(ctx, node.node(), &mut rejects);
    ctx.keep_until_released.push(Box::new(rejects));
    r
}

/// At exit: the rejected inputs by reason as a typed [`RejectCounts`]
/// message (the launcher records it and prints it in its reliability
/// summary) and a log line.
fn report_rejects(ctx: &mut Ctx, node: &GuidanceNode, publisher: &mut Publisher<RejectCounts>) {
    ctx.status.rejected = node.rejected_inputs();
    if node.rejected_inputs() == 0 {
        return;
    }
    let c = node.pose_rejects();
    let counts = RejectCounts {
        header: Header {
            stamp_ns: now_ns(),
            ..Header::default()
        },
        invalid_flag: c.invalid_flag,
        non_finite: c.non_finite,
        out_of_bounds: c.out_of_bounds,
        future: c.future,
        too_old: c.too_old,
        duplicate: c.duplicate,
        out_of_order: c.out_of_order,
        jump: c.jump,
        setpoints: node.setpoint_rejects().total(),
        process: process_id::GUIDANCE,
        pid: std::process::id(),
    };
    tracing::info!(?counts, "rejected inputs by reason");
    if let Err(e) = publisher.publish(&counts) {
        tracing::warn!(error = %e, "cannot publish the reject counts");
    }
}
