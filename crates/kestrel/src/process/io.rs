//! `kestrel-io`: steps the plant (backend `sim`: [`IoSim`]; the backend is
//! the [`IoBackend`] trait so a hardware driver can be added), publishes
//! `ImuSample` when the IMU is due and `PlantTruth` every plant tick, and
//! applies the newest `ActuatorCommand` (zero-order hold).
//!
//! - **realtime**: the plant runs on absolute deadlines (`kestrel_rt::Pacer`
//!   at `plant.step_hz`). First the vehicle is held "on the stand": io
//!   publishes the initial state (`PlantTruth` every tick, perfect
//!   `ImuSample`s at the IMU rate, `armed = 0`) without integrating, until
//!   the first armed `ActuatorCommand` arrives (after `stack.arm_timeout_s`:
//!   error). Then the clock starts: tick 0 is the next deadline, which is the
//!   epoch of the flight; every stamp is `epoch + k · step_ns`
//!   (`CLOCK_MONOTONIC`). Periods missed by the pacer are integrated at once
//!   (the plant never loses simulated time) and counted as overruns/missed.
//! - **lockstep**: at tick k io senses and publishes, then waits for
//!   attitude's ack k, applies the command and steps. It never runs more than
//!   half the recorder's queue depth ahead of the launcher's recorder (which
//!   acks the newest tick it has drained on `lockstep_ack/recorder`), so the
//!   flight log loses nothing.
//!
//! After the last tick io publishes the final state (tick N) and idles,
//! publishing its status, until it is told to stop.

use super::{Ctx, poll_wait};
use anyhow::{Context, bail};
use kestrel_bus::msg::process_id;
use kestrel_bus::msg::{ActuatorCommand, ImuSample, LockstepAck, PlantTruth, ProcessStatus, mode};
use kestrel_bus::{Publisher, Subscriber, Topic, now_ns};
use kestrel_nodes::failsafe::CommandWatchdog;
use kestrel_nodes::{IoBackend, IoSim};
use kestrel_plant::ImuParams;

/// How long lockstep io waits for the other processes to announce themselves, ns.
const READY_TIMEOUT_NS: u64 = 60_000_000_000;

struct Ports {
    imu: Publisher<ImuSample>,
    truth: Publisher<PlantTruth>,
    cmd: Subscriber<ActuatorCommand>,
}

/// Run io until stopped.
///
/// # Errors
/// Parameter, bus or timeout errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    let cfg = &ctx.cfg;
    let backend = IoSim::new(cfg.plant_params(), cfg.initial_state(), cfg.imu_params())
        .context("io: invalid plant parameters")?;
    let mut ports = Ports {
        imu: ctx.bus.publisher::<ImuSample>()?,
        truth: ctx.bus.publisher::<PlantTruth>()?,
        cmd: ctx.bus.subscriber_with_buffer::<ActuatorCommand>(64)?,
    };
    if ctx.lockstep {
        lockstep(ctx, backend, &mut ports)
    } else {
        realtime(ctx, backend, &mut ports)
    }
}

/// Log, count and publish the watchdog's queued events.
fn drain_events(ctx: &mut Ctx, wd: &mut CommandWatchdog) {
    while let Some(ev) = wd.pop_event() {
        let total = wd.failsafe_events();
        ctx.status.report_event(now_ns(), &ev, total, wd.bus_mode());
    }
}

/// Wait until vision, guidance, attitude and the launcher have published a
/// status (each does so after creating all its ports).
fn wait_ready(ctx: &mut Ctx) -> anyhow::Result<bool> {
    let mut status = ctx.bus.subscriber_with_buffer::<ProcessStatus>(64)?;
    let need = [
        process_id::VISION,
        process_id::GUIDANCE,
        process_id::ATTITUDE,
        process_id::LAUNCHER,
    ];
    let mut seen = [false; 4];
    let deadline = now_ns() + READY_TIMEOUT_NS;
    ctx.status.publish(now_ns());
    while !seen.iter().all(|s| *s) {
        while let Some(s) = status.receive()? {
            if let Some(i) = need.iter().position(|p| *p == s.process) {
                seen[i] = true;
            }
        }
        if ctx.stopping() {
            return Ok(false);
        }
        let now = now_ns();
        if now > deadline {
            let missing: Vec<&str> = need
                .iter()
                .zip(seen)
                .filter(|(_, s)| !s)
                .map(|(p, _)| process_id::name(*p))
                .collect();
            bail!("lockstep: timed out waiting for {missing:?} to start");
        }
        ctx.status.poll(now);
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    Ok(true)
}

fn lockstep<B: IoBackend>(ctx: &mut Ctx, mut io: B, p: &mut Ports) -> anyhow::Result<()> {
    let mut ack_att = ctx
        .bus
        .subscriber_on_with_buffer::<LockstepAck>("attitude", 64)?;
    let mut ack_rec = ctx
        .bus
        .subscriber_on_with_buffer::<LockstepAck>("recorder", 64)?;
    if !wait_ready(ctx)? {
        return Ok(());
    }
    ctx.status.mode = mode::NORMAL;
    let mut wd = CommandWatchdog::from_config(&ctx.cfg);
    let n = ctx.cfg.duration_ticks();
    // The recorder reads every topic with its deepest queue; the shallowest
    // of those (the slow topics, which run at up to the plant rate in the
    // paper configuration) bounds how far io may run ahead of it.
    let ahead = (recorder_min_buffer() / 2).max(1) as u64;
    let mut rec_next: u64 = 0; // ticks the recorder has drained (newest + 1)
    tracing::info!(ticks = n, "lockstep flight starts");
    for k in 0..n {
        // Flow control: stay within half the recorder's queue.
        while k >= rec_next + ahead {
            while let Some(a) = ack_rec.receive()? {
                rec_next = rec_next.max(a.tick + 1);
            }
            if k < rec_next + ahead {
                break;
            }
            if !poll_wait(&ack_rec, &ctx.shutdown, &mut ctx.status)? {
                return Ok(());
            }
        }
        let t0 = now_ns();
        let (truth, imu) = io.sense();
        if let Some(s) = &imu {
            p.imu.publish(s)?;
        }
        p.truth.publish(&truth)?;
        // Wait for attitude's ack of tick k.
        'ack: loop {
            while let Some(a) = ack_att.receive()? {
                if a.tick >= k {
                    break 'ack;
                }
            }
            if !poll_wait(&ack_att, &ctx.shutdown, &mut ctx.status)? {
                return Ok(());
            }
        }
        // The newest command, or (none this tick) the command watchdog's safe
        // output once stale, as in `kestrel_nodes::faults::run_with_faults`.
        let t = k * ctx.step_ns();
        let mut got = false;
        while let Some(c) = p.cmd.receive()? {
            io.apply(&c);
            got = true;
        }
        if got {
            wd.on_command(t);
        } else if let Some(safe) = wd.poll(t) {
            io.apply(&safe);
        }
        drain_events(ctx, &mut wd);
        io.step();
        let st = &mut ctx.status;
        st.loops += 1;
        st.rate_events += 1;
        let now = now_ns();
        st.worst_latency_ns = st.worst_latency_ns.max(now.saturating_sub(t0));
        st.missed = p.cmd.lost_samples();
        st.poll(now);
    }
    let (truth, _) = io.sense();
    p.truth.publish(&truth)?;
    tracing::info!(ticks = n, "lockstep flight done; idle until stopped");
    idle(ctx)
}

/// The shallowest queue the launcher's recorder uses (it subscribes to every
/// topic with `T::QOS.max_buffer`), samples.
pub fn recorder_min_buffer() -> usize {
    [
        PlantTruth::QOS.max_buffer,
        ImuSample::QOS.max_buffer,
        ActuatorCommand::QOS.max_buffer,
        kestrel_bus::msg::PoseSample::QOS.max_buffer,
        kestrel_bus::msg::AttitudeSetpoint::QOS.max_buffer,
        LockstepAck::QOS.max_buffer,
    ]
    .into_iter()
    .min()
    .unwrap_or(1)
}

/// After the last tick: publish status until stopped.
fn idle(ctx: &mut Ctx) -> anyhow::Result<()> {
    ctx.status.mode = mode::STOPPING;
    ctx.status.publish(now_ns());
    while !ctx.stopping() {
        ctx.status.poll(now_ns());
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Ok(())
}

/// Shift the stamps of a sensed sample from simulated time to `epoch + t`.
fn stamp_truth(t: &mut PlantTruth, epoch: u64) {
    t.header.stamp_ns += epoch;
}

fn stamp_imu(s: &mut ImuSample, epoch: u64) {
    s.header.stamp_ns += epoch;
    s.header.source_stamp_ns += epoch;
    s.publish_ns += epoch;
}

fn realtime<B: IoBackend>(ctx: &mut Ctx, mut io: B, p: &mut Ports) -> anyhow::Result<()> {
    let cfg = &ctx.cfg;
    let step_ns = cfg.step_ns();
    let n = cfg.duration_ticks();
    let imu_period = cfg.imu_period_ticks().max(1);
    // The vehicle on the stand: the same plant, never stepped, perfect IMU.
    let mut stand = IoSim::new(
        cfg.plant_params(),
        cfg.initial_state(),
        ImuParams::perfect(cfg.imu_rate_hz()),
    )
    .context("io: invalid plant parameters")?;
    let arm_timeout_ns = (cfg.stack.arm_timeout_s * 1e9) as u64;
    let mut wd = CommandWatchdog::from_config(cfg);
    let start = now_ns() + step_ns;
    let mut pacer = kestrel_rt::Pacer::new(step_ns, start)?;
    ctx.status.publish(now_ns());
    tracing::info!("holding the vehicle on the stand until the first armed command");
    // --- hold ---
    let release_index = loop {
        let tick = pacer.wait_next();
        if ctx.stopping() {
            return Ok(());
        }
        let d = tick.deadline_ns;
        let (mut truth, imu) = stand.sense();
        truth.header.stamp_ns = d;
        if tick.index % imu_period == 0
            && let Some(mut s) = imu
        {
            s.header.stamp_ns = d;
            s.header.source_stamp_ns = d;
            s.publish_ns = d;
            p.imu.publish(&s)?;
        }
        p.truth.publish(&truth)?;
        let mut armed = None;
        while let Some(c) = p.cmd.receive()? {
            if c.armed != 0 {
                armed = Some(c);
            }
        }
        let now = now_ns();
        ctx.status.poll(now);
        if let Some(c) = armed {
            io.apply(&c);
            wd.on_command(0);
            break tick.index + 1;
        }
        if now > start + arm_timeout_ns {
            bail!(
                "no armed ActuatorCommand within stack.arm_timeout_s = {} s (is attitude running and receiving setpoints?)",
                ctx.cfg.stack.arm_timeout_s
            );
        }
    };
    let epoch = pacer.deadline_of(release_index);
    ctx.status.mode = mode::NORMAL;
    tracing::info!(epoch_ns = epoch, ticks = n, "armed: the clock starts");
    // --- flight ---
    // Bench mode: take commands as they arrive between plant ticks (see
    // `bench_hooks`); they are held and applied at the next tick as usual.
    let mut hold = super::bench_hooks::CommandHold::default();
    let mut k: u64 = 0;
    while k < n {
        if let Some(b) = ctx.bench.as_mut() {
            b.loop_end();
            // Stop a guard before the deadline: a wait with a sub-µs timeout
            // was seen to block until the next notification (tens of ms).
            let until = pacer
                .next_deadline_ns()
                .saturating_sub(super::bench_hooks::WAIT_GUARD_NS);
            // io checks the queue every POLL_SLEEP_NS instead of blocking on
            // events (iceoryx2 listener timeouts overshoot by up to ~1 ms
            // here) or spinning (a fifth spinner on a small machine); see
            // bench_hooks for the resolution this gives.
            while !hold.is_full() && now_ns() + super::bench_hooks::WAIT_GUARD_NS < until {
                if !p.cmd.has_samples()? {
                    std::thread::sleep(std::time::Duration::from_nanos(
                        super::bench_hooks::POLL_SLEEP_NS,
                    ));
                    continue;
                }
                while !hold.is_full()
                    && let Some(c) = p.cmd.receive()?
                {
                    b.on_command(&c, now_ns());
                    hold.push(c);
                }
            }
        }
        let tick = pacer.wait_next();
        if let Some(b) = ctx.bench.as_mut() {
            b.loop_begin(tick);
        }
        if ctx.stopping() {
            return Ok(());
        }
        let target = tick.index.saturating_sub(release_index);
        // Ticks whose deadline passed while io was not running (a stall of
        // io itself): attitude could not be heard meanwhile, so they do not
        // count toward the command's age (`failsafe::SELF_STALL_SLACK_NS`);
        // the plant holds the last command through them, as motors do.
        wd.excuse_stall(target.saturating_sub(k).saturating_mul(step_ns));
        // Integrate every tick up to the current deadline (missed periods
        // included: the plant never loses simulated time).
        while k <= target && k < n {
            let (mut truth, imu) = io.sense();
            stamp_truth(&mut truth, epoch);
            if let Some(mut s) = imu {
                stamp_imu(&mut s, epoch);
                if ctx.bench.is_some() {
                    // Bench: publish_ns is the actual publish time.
                    s.publish_ns = now_ns();
                }
                p.imu.publish(&s)?;
            }
            p.truth.publish(&truth)?;
            let now = now_ns();
            let mut got = false;
            for c in hold.take() {
                note_command_latency(&mut ctx.status.worst_latency_ns, now, c);
                io.apply(c);
                got = true;
            }
            while let Some(c) = p.cmd.receive()? {
                if let Some(b) = ctx.bench.as_mut() {
                    b.on_command(&c, now_ns());
                }
                note_command_latency(&mut ctx.status.worst_latency_ns, now, &c);
                io.apply(&c);
                got = true;
            }
            // Command watchdog in plant time (attitude dead or frozen → the
            // safe output; in sim the vehicle falls and the event is recorded).
            let t = k * step_ns;
            if got {
                wd.on_command(t);
            } else if let Some(safe) = wd.poll(t) {
                io.apply(&safe);
            }
            drain_events(ctx, &mut wd);
            io.step();
            k += 1;
            ctx.status.loops += 1;
            ctx.status.rate_events += 1;
        }
        let st = &mut ctx.status;
        st.overruns = pacer.overruns_total();
        st.missed = p.cmd.lost_samples() + pacer.missed_total();
        st.poll(now_ns());
    }
    let (mut truth, _) = io.sense();
    stamp_truth(&mut truth, epoch);
    p.truth.publish(&truth)?;
    tracing::info!(ticks = n, "flight duration reached; idle until stopped");
    idle(ctx)
}

/// Sensor-to-motor latency of an applied command: now − the stamp of the IMU
/// sample it answers. A command that answers no IMU sample (attitude's safe
/// output after an IMU timeout carries `source_stamp_ns = 0`) has none.
fn note_command_latency(worst_ns: &mut u64, now_ns: u64, c: &ActuatorCommand) {
    if c.header.source_stamp_ns != 0 {
        *worst_ns = (*worst_ns).max(now_ns.saturating_sub(c.header.source_stamp_ns));
    }
}
