//! `kestrel-guidance`: runs [`GuidanceNode`] (position law (16)–(19), (11))
//! on each `PoseSample` (trigger `pose`) or at its own rate (trigger
//! `fixed_rate`, with the newest pose) and publishes `AttitudeSetpoint`s.
//!
//! χd and ψd come from the configuration and from `PositionSetpoint`
//! messages (`kestrel goto`; the topic keeps a history of 1 so a late joiner
//! gets the last one). When χd changes, the law's virtual state q is shifted
//! by the same offset (q ← q − Δχd, see `GuidanceNode::on_position_setpoint`),
//! so α = ξ − q, and with it the thrust, does not jump. Each applied setpoint
//! is echoed on `position_setpoint/applied`, stamped with the guidance update
//! that applied it and `header.source_*` = the request's stamp and seq, so
//! `kestrel goto` can confirm it and the recorder knows χd per row.

use super::{Ctx, poll_wait, wait_strategy};
use anyhow::Context;
use kestrel_bus::msg::process_id;
use kestrel_bus::msg::{AttitudeSetpoint, Header, LockstepAck, PoseSample, PositionSetpoint, mode};
use kestrel_bus::{Publisher, Subscriber, WaitOutcome, now_ns};
use kestrel_config::GuidanceTrigger;
use kestrel_nodes::GuidanceNode;

struct Ports {
    pose: Subscriber<PoseSample>,
    request: Subscriber<PositionSetpoint>,
    applied: Publisher<PositionSetpoint>,
    setpoint: Publisher<AttitudeSetpoint>,
}

/// Run guidance until stopped.
///
/// # Errors
/// Parameter or bus errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    let node = GuidanceNode::from_config(&ctx.cfg).context("guidance: invalid parameters")?;
    let mut p = Ports {
        pose: ctx.bus.subscriber_with_buffer::<PoseSample>(32)?,
        request: ctx.bus.subscriber::<PositionSetpoint>()?,
        applied: ctx.bus.publisher_on::<PositionSetpoint>("applied")?,
        setpoint: ctx.bus.publisher::<AttitudeSetpoint>()?,
    };
    if ctx.lockstep {
        lockstep(ctx, node, &mut p)
    } else {
        realtime(ctx, node, &mut p)
    }
}

/// Apply queued operator setpoints; `now` stamps the applied echo.
fn apply_requests(
    node: &mut GuidanceNode,
    p: &mut Ports,
    now: u64,
    ctx: &mut Ctx,
) -> anyhow::Result<()> {
    while let Some(r) = p.request.receive()? {
        let ok = r.position_m.iter().all(|v| v.is_finite()) && r.yaw_rad.is_finite();
        if !ok {
            ctx.status.rejected += 1;
            ctx.status
                .set_last("rejected a non-finite PositionSetpoint");
            continue;
        }
        node.on_position_setpoint(&r);
        let echo = PositionSetpoint {
            header: Header {
                stamp_ns: now,
                seq: 0,
                source_stamp_ns: r.header.stamp_ns,
                source_seq: r.header.seq,
            },
            ..r
        };
        p.applied.publish(&echo)?;
        tracing::info!(
            x = r.position_m[0],
            y = r.position_m[1],
            z = r.position_m[2],
            yaw_rad = r.yaw_rad,
            "new position setpoint"
        );
    }
    Ok(())
}

fn lockstep(ctx: &mut Ctx, mut node: GuidanceNode, p: &mut Ports) -> anyhow::Result<()> {
    let mut ack_in = ctx
        .bus
        .subscriber_on_with_buffer::<LockstepAck>("vision", 64)?;
    let mut ack_out = ctx.bus.publisher_on::<LockstepAck>("guidance")?;
    let step_ns = ctx.step_ns();
    let fixed = ctx.cfg.guidance.trigger == GuidanceTrigger::FixedRate;
    let period = ctx.cfg.guidance_period_ticks().max(1);
    ctx.status.mode = mode::NORMAL;
    ctx.status.publish(now_ns());
    loop {
        if !poll_wait(&ack_in, &ctx.shutdown, &mut ctx.status)? {
            return Ok(());
        }
        while let Some(a) = ack_in.receive()? {
            let t_k = a.tick * step_ns;
            apply_requests(&mut node, p, t_k, ctx)?;
            while let Some(pose) = p.pose.receive()? {
                if let Some(sp) = node.on_pose(&pose) {
                    p.setpoint.publish(&sp)?;
                    ctx.status.rate_events += 1;
                }
            }
            if fixed
                && a.tick % period == 0
                && let Some(sp) = node.on_tick(t_k)
            {
                p.setpoint.publish(&sp)?;
                ctx.status.rate_events += 1;
            }
            ack_out.publish(&LockstepAck {
                header: Header {
                    stamp_ns: t_k,
                    ..Header::default()
                },
                tick: a.tick,
                process: process_id::GUIDANCE,
                reserved: 0,
            })?;
            ctx.status.loops += 1;
            ctx.status.poll(now_ns());
            ctx.status.missed = p.pose.lost_samples();
        }
    }
}

fn realtime(ctx: &mut Ctx, mut node: GuidanceNode, p: &mut Ports) -> anyhow::Result<()> {
    let fixed = ctx.cfg.guidance.trigger == GuidanceTrigger::FixedRate;
    let period_ns = (1e9 / ctx.cfg.guidance_rate_hz()).round() as u64;
    let mut waiter = ctx.bus.waiter(wait_strategy(&ctx.cfg))?;
    if !fixed {
        waiter.attach(&p.pose)?;
    }
    let mut pacer = kestrel_rt::Pacer::new(period_ns.max(1), now_ns() + period_ns)?;
    ctx.status.publish(now_ns());
    loop {
        let outcome = if fixed {
            waiter.sleep_until(pacer.next_deadline_ns())
        } else {
            waiter.wait_until(now_ns() + 100_000_000)?
        };
        if outcome == WaitOutcome::Terminated || ctx.stopping() {
            return Ok(());
        }
        apply_requests(&mut node, p, now_ns(), ctx)?;
        if fixed {
            let tick = pacer.wait_next(); // deadline already reached: returns at once
            while let Some(pose) = p.pose.receive()? {
                node.on_pose(&pose);
            }
            let now = now_ns();
            if let Some(sp) = node.on_tick(now) {
                p.setpoint.publish(&sp)?;
                let st = &mut ctx.status;
                st.rate_events += 1;
                st.loops += 1;
                st.worst_latency_ns = st
                    .worst_latency_ns
                    .max(now.saturating_sub(sp.header.source_stamp_ns));
            }
            if tick.overrun {
                ctx.status.overruns = pacer.overruns_total();
            }
        } else if outcome == WaitOutcome::Ready {
            while let Some(pose) = p.pose.receive()? {
                if let Some(sp) = node.on_pose(&pose) {
                    p.setpoint.publish(&sp)?;
                    let now = now_ns();
                    let st = &mut ctx.status;
                    st.rate_events += 1;
                    st.loops += 1;
                    st.mode = mode::NORMAL;
                    st.worst_latency_ns = st
                        .worst_latency_ns
                        .max(now.saturating_sub(pose.header.stamp_ns));
                } else {
                    ctx.status.rejected += 1;
                }
            }
        }
        ctx.status.missed = p.pose.lost_samples();
        ctx.status.poll(now_ns());
    }
}
