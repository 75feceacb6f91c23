//! `kestrel-attitude`: on each `ImuSample`, runs [`AttitudeNode`] (attitude
//! law (31), (37), (41) of the paper and the quad-X mixer) with the newest
//! `AttitudeSetpoint` and publishes an `ActuatorCommand` stamped with the IMU
//! sample it answers (`header.source_*`).
//!
//! Hot path (one IMU sample): queue reads, the law, one publish, integer
//! counter updates — no allocation, locks or log formatting.
//!
//! On SIGINT/SIGTERM attitude first publishes a **disarmed** command
//! (`armed = 0`, zero rotor thrusts, mode `DISARMED`) so io stops the motors,
//! then exits; the launcher stops attitude before anything else.

use super::{Ctx, poll_wait, wait_strategy};
use anyhow::Context;
use kestrel_bus::msg::process_id;
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, Header, ImuSample, LockstepAck, PlantTruth, mode,
};
use kestrel_bus::{Publisher, Subscriber, WaitOutcome, now_ns};
use kestrel_nodes::AttitudeNode;
use kestrel_nodes::failsafe::unwatched_interval;

struct Ports {
    imu: Subscriber<ImuSample>,
    setpoint: Subscriber<AttitudeSetpoint>,
    /// Ground contact (sim: `PlantTruth::ground_contact`) for the landing failsafe.
    truth: Subscriber<PlantTruth>,
    cmd: Publisher<ActuatorCommand>,
}

/// Log, count and publish the node's queued failsafe events; keep the
/// status counters (rejections, mode) current. Cheap when nothing happened.
fn drain_events(ctx: &mut Ctx, node: &mut AttitudeNode) {
    let c = node.counters();
    ctx.status.rejected = c.rejected_setpoints + c.rejected_imu;
    let m = node.failsafe_mode();
    if m != kestrel_nodes::failsafe::AttitudeMode::Starting {
        ctx.status.mode = m.bus_mode();
    }
    while let Some(ev) = node.pop_event() {
        let total = node.failsafe_events();
        let m = node.failsafe_mode().bus_mode();
        ctx.status.report_event(now_ns(), &ev, total, m);
    }
}

/// Run attitude until stopped.
///
/// # Errors
/// Parameter or bus errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    let node = AttitudeNode::from_config(&ctx.cfg).context("attitude: invalid parameters")?;
    let mut p = Ports {
        imu: ctx.bus.subscriber_with_buffer::<ImuSample>(16)?,
        setpoint: ctx.bus.subscriber_with_buffer::<AttitudeSetpoint>(16)?,
        truth: ctx.bus.subscriber_with_buffer::<PlantTruth>(16)?,
        cmd: ctx.bus.publisher::<ActuatorCommand>()?,
    };
    let r = if ctx.lockstep {
        lockstep(ctx, node, &mut p)
    } else {
        realtime(ctx, node, &mut p)
    };
    // Motors to zero before exiting, whatever happened.
    let disarm = ActuatorCommand {
        header: Header {
            stamp_ns: now_ns(),
            ..Header::default()
        },
        armed: 0,
        mode: mode::DISARMED,
        ..ActuatorCommand::default()
    };
    if let Err(e) = p.cmd.publish(&disarm) {
        tracing::warn!(error = %e, "cannot publish the disarm command");
    } else {
        tracing::info!("published the disarm command");
    }
    r
}

fn lockstep(ctx: &mut Ctx, mut node: AttitudeNode, p: &mut Ports) -> anyhow::Result<()> {
    let mut ack_in = ctx
        .bus
        .subscriber_on_with_buffer::<LockstepAck>("guidance", 64)?;
    let mut ack_out = ctx.bus.publisher_on::<LockstepAck>("attitude")?;
    let step_ns = ctx.step_ns();
    ctx.status.mode = mode::NORMAL;
    ctx.status.publish(now_ns());
    loop {
        if !poll_wait(&ack_in, &ctx.shutdown, &mut ctx.status)? {
            return Ok(());
        }
        while let Some(a) = ack_in.receive()? {
            // The tick order of `kestrel_nodes::faults::run_with_faults`:
            // ground contact, setpoint, IMU sample or the IMU watchdog.
            while let Some(t) = p.truth.receive()? {
                node.on_ground_contact(t.ground_contact != 0);
            }
            while let Some(sp) = p.setpoint.receive()? {
                node.on_setpoint(&sp);
            }
            let mut got_imu = false;
            while let Some(imu) = p.imu.receive()? {
                let c = node.on_imu(&imu);
                p.cmd.publish(&c)?;
                ctx.status.rate_events += 1;
                got_imu = true;
            }
            if !got_imu && let Some(c) = node.on_tick(a.tick * step_ns) {
                p.cmd.publish(&c)?;
            }
            drain_events(ctx, &mut node);
            ack_out.publish(&LockstepAck {
                header: Header {
                    stamp_ns: a.tick * step_ns,
                    ..Header::default()
                },
                tick: a.tick,
                process: process_id::ATTITUDE,
                reserved: 0,
            })?;
            ctx.status.loops += 1;
            ctx.status.poll(now_ns());
            ctx.status.missed = p.imu.lost_samples();
        }
    }
}

fn realtime(ctx: &mut Ctx, mut node: AttitudeNode, p: &mut Ports) -> anyhow::Result<()> {
    let mut waiter = ctx.bus.waiter(wait_strategy(&ctx.cfg))?;
    waiter.attach(&p.imu)?;
    let period_ns = ctx.cfg.step_ns() * ctx.cfg.imu_period_ticks().max(1);
    let mut expected_ns = now_ns() + period_ns;
    let mut prev_wake_ns = now_ns();
    ctx.status.publish(now_ns());
    loop {
        // Deadline: the next expected sample (sleep_spin spins just before
        // it); a timeout only re-arms the wait.
        let deadline = expected_ns.max(now_ns() + period_ns / 2);
        let outcome = waiter.wait_until(deadline)?;
        // A gap between wakes well beyond the period is a stall of attitude
        // itself: not counted toward the IMU timeout.
        let wake_ns = now_ns();
        if let Some((a, b)) = unwatched_interval(prev_wake_ns, wake_ns, period_ns) {
            node.excuse_stall(a, b);
        }
        prev_wake_ns = wake_ns;
        match outcome {
            WaitOutcome::Terminated => return Ok(()),
            WaitOutcome::Timeout => {
                expected_ns = now_ns() + period_ns;
                // No IMU sample: the IMU watchdog (safe output once stale).
                if let Some(t) = p.truth.latest()? {
                    node.on_ground_contact(t.ground_contact != 0);
                }
                if let Some(c) = node.on_tick(now_ns()) {
                    p.cmd.publish(&c)?;
                }
            }
            WaitOutcome::Ready => {
                if let Some(t) = p.truth.latest()? {
                    node.on_ground_contact(t.ground_contact != 0);
                }
                if let Some(sp) = p.setpoint.latest()? {
                    if let Some(b) = ctx.bench.as_mut() {
                        b.on_setpoint(sp.header.stamp_ns);
                    }
                    node.on_setpoint(&sp);
                }
                if let Some(imu) = p.imu.latest()? {
                    if let Some(b) = ctx.bench.as_mut() {
                        let got = now_ns();
                        b.on_imu(imu.header.seq, imu.publish_ns, got);
                        b.loop_begin_event(imu.publish_ns, got, 0);
                    }
                    let mut c = node.on_imu(&imu);
                    if let Some(b) = ctx.bench.as_mut() {
                        // Bench: the command's stamp is its publish time.
                        c.header.stamp_ns = now_ns();
                        b.on_control_step(c.header.stamp_ns);
                    }
                    p.cmd.publish(&c)?;
                    if let Some(b) = ctx.bench.as_mut() {
                        b.loop_end();
                    }
                    let now = now_ns();
                    let st = &mut ctx.status;
                    st.worst_latency_ns = st
                        .worst_latency_ns
                        .max(now.saturating_sub(imu.header.stamp_ns));
                    st.loops += 1;
                    st.rate_events += 1;
                    st.mode = node.failsafe_mode().bus_mode();
                    expected_ns = imu.publish_ns + period_ns;
                }
            }
        }
        drain_events(ctx, &mut node);
        ctx.status.missed = p.imu.lost_samples();
        if ctx.stopping() {
            return Ok(());
        }
        ctx.status.poll(now_ns());
    }
}
