//! `kestrel-vision`: publishes `PoseSample`s from a pose source (source
//! `sim`: [`VisionSim`], the simulated camera fed with `PlantTruth`; the
//! source is the [`PoseSource`] trait so network / mocap sources can be
//! added).
//!
//! - **lockstep**: every truth of tick k < N is fed to the source; a pose that
//!   becomes visible is published, then vision acks tick k.
//! - **realtime**: the camera runs on its own time line: its tick 0 is the
//!   first truth it sees (the vehicle may still be on the stand), each truth
//!   advances it by `(stamp − first stamp) / step_ns` ticks; pose stamps are
//!   mapped back to `CLOCK_MONOTONIC` (capture = the truth's stamp, receive =
//!   capture + latency).

use super::{Ctx, poll_wait, wait_strategy};
use anyhow::Context;
use kestrel_bus::msg::process_id;
use kestrel_bus::msg::{Header, LockstepAck, PlantTruth, PoseSample, mode};
use kestrel_bus::{Publisher, Subscriber, WaitOutcome, now_ns};
use kestrel_nodes::{PoseSource, VisionSim};

/// Run vision until stopped.
///
/// # Errors
/// Parameter or bus errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    // `[vision] source`: mavlink and replay live in `vision_net`.
    match ctx.cfg.vision.source {
        kestrel_config::VisionSource::Sim => {}
        kestrel_config::VisionSource::Mavlink => return super::vision_net::run_mavlink(ctx),
        kestrel_config::VisionSource::Replay => {
            let source = super::vision_net::ReplaySource::from_config(&ctx.cfg)?;
            let mut truth = ctx.bus.subscriber_with_buffer::<PlantTruth>(128)?;
            let mut pose = ctx.bus.publisher::<PoseSample>()?;
            return if ctx.lockstep {
                lockstep(ctx, source, &mut truth, &mut pose)
            } else {
                realtime(ctx, source, &mut truth, &mut pose)
            };
        }
    }
    let source = VisionSim::new(ctx.cfg.camera_params(), ctx.cfg.plant.step_hz)
        .context("vision: invalid camera parameters")?;
    let mut truth = ctx.bus.subscriber_with_buffer::<PlantTruth>(128)?;
    let mut pose = ctx.bus.publisher::<PoseSample>()?;
    if ctx.lockstep {
        lockstep(ctx, source, &mut truth, &mut pose)
    } else {
        realtime(ctx, source, &mut truth, &mut pose)
    }
}

fn lockstep<S: PoseSource>(
    ctx: &mut Ctx,
    mut source: S,
    truth: &mut Subscriber<PlantTruth>,
    pose: &mut Publisher<PoseSample>,
) -> anyhow::Result<()> {
    let mut ack = ctx.bus.publisher_on::<LockstepAck>("vision")?;
    let mut inject = super::fault_inject::PoseInjector::from_config(&ctx.cfg);
    let step_ns = ctx.step_ns();
    let n = ctx.cfg.duration_ticks();
    ctx.status.mode = mode::NORMAL;
    ctx.status.publish(now_ns());
    loop {
        if !poll_wait(truth, &ctx.shutdown, &mut ctx.status)? {
            return Ok(());
        }
        while let Some(t) = truth.receive()? {
            let k = t.header.stamp_ns / step_ns;
            if k >= n {
                continue; // the final state: shown to the recorder only
            }
            if let Some(p) = source.on_truth(&t) {
                pose.publish(&p)?;
                ctx.status.rate_events += 1;
                if let Some(bad) = inject.after(&p) {
                    pose.publish(&bad)?;
                }
            }
            ack.publish(&LockstepAck {
                header: Header {
                    stamp_ns: t.header.stamp_ns,
                    ..Header::default()
                },
                tick: k,
                process: process_id::VISION,
                reserved: 0,
            })?;
            ctx.status.loops += 1;
            ctx.status.poll(now_ns());
        }
        ctx.status.missed = truth.lost_samples();
    }
}

fn realtime<S: PoseSource>(
    ctx: &mut Ctx,
    mut source: S,
    truth: &mut Subscriber<PlantTruth>,
    pose: &mut Publisher<PoseSample>,
) -> anyhow::Result<()> {
    let mut waiter = ctx.bus.waiter(wait_strategy(&ctx.cfg))?;
    waiter.attach(truth)?;
    let step_ns = ctx.step_ns();
    let mut first: Option<u64> = None;
    let mut inject = super::fault_inject::PoseInjector::from_config(&ctx.cfg);
    let mut last_tick: Option<u64> = None;
    ctx.status.publish(now_ns());
    loop {
        match waiter.wait_until(now_ns() + 100_000_000)? {
            WaitOutcome::Terminated => return Ok(()),
            WaitOutcome::Timeout => {}
            WaitOutcome::Ready => {
                while let Some(t) = truth.receive()? {
                    let f = *first.get_or_insert(t.header.stamp_ns);
                    let rel = t.header.stamp_ns.saturating_sub(f);
                    let tick = rel / step_ns;
                    if last_tick.is_some_and(|l| tick <= l) {
                        continue; // not newer on the camera's time line
                    }
                    last_tick = Some(tick);
                    if let Some(b) = ctx.bench.as_mut() {
                        b.loop_begin_event(t.header.stamp_ns, now_ns(), 0);
                    }
                    let mut local = t;
                    local.header.stamp_ns = tick * step_ns;
                    ctx.status.loops += 1;
                    if let Some(mut p) = source.on_truth(&local) {
                        p.header.stamp_ns += f;
                        p.header.source_stamp_ns += f;
                        p.receive_ns += f;
                        if ctx.bench.is_some() {
                            // Bench: receive_ns is the pose's publish time.
                            p.receive_ns = now_ns();
                        }
                        pose.publish(&p)?;
                        if let Some(bad) = inject.after(&p) {
                            pose.publish(&bad)?;
                        }
                        let now = now_ns();
                        let st = &mut ctx.status;
                        st.rate_events += 1;
                        st.mode = mode::NORMAL;
                        st.worst_latency_ns = st
                            .worst_latency_ns
                            .max(now.saturating_sub(p.header.stamp_ns));
                    }
                    if let Some(b) = ctx.bench.as_mut() {
                        b.loop_end();
                    }
                }
            }
        }
        ctx.status.missed = truth.lost_samples();
        if ctx.stopping() {
            return Ok(());
        }
        ctx.status.poll(now_ns());
    }
}
