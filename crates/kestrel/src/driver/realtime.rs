//! The realtime driver: each process on `CLOCK_MONOTONIC`, woken by its
//! node's [`Trigger`] with the configured wait strategy.
//!
//! - `Sample(port)`: wait for the port (expected: the previous sample's
//!   arrival + one period; deadline: half a period after that, at least
//!   half a period ahead); a timeout is a step with no trigger sample (the
//!   node's watchdogs run). A sample a little late therefore does not cause
//!   an extra wake-up and step. With `sleep_spin` the wait is a scheduled
//!   spin around the expected arrival ([`kestrel_bus::Waiter::wait_expected`]).
//! - The owner with `sleep_spin`: a scheduled spin before each plant tick
//!   that samples the IMU, and around the expected arrival of the command
//!   answering it ([`SpinSchedule`]).
//! - `Period`: absolute-deadline pacing at the node's period.
//! - `PlantTick` (the owner, [`run_owner`]): the plant on absolute deadlines
//!   after holding the vehicle "on the stand" until the first armed command.
//!
//! A gap between two wakes well beyond the period is a stall of the process
//! itself, excused from its watchdogs ([`Node::excuse_stall`]).

use super::ports::BusPorts;
use super::{Env, Observer, SupervisorLost, Unsupervised, finish_step};
use anyhow::bail;
use kestrel_bus::msg::ActuatorCommand;
use kestrel_bus::{WaitOutcome, now_ns};
use kestrel_nodes::failsafe::unwatched_interval;
use kestrel_nodes::graph::{Batch, Mailbox, Node, Phase, Port, Trigger};
use kestrel_nodes::tasks::IoTask;
use kestrel_nodes::{IoBackend, IoClock};

/// With an external clock, io flies this long past the duration unless
/// stopped first (the launcher stops the stack at the duration on its own
/// time line), ns.
pub const END_GRACE_NS: u64 = 1_000_000_000;
/// io stops waiting for commands this long before its next plant deadline, ns.
pub const RECEIPT_GUARD_NS: u64 = 20_000;
/// Commands io may take between two plant ticks.
pub const HOLD_CAPACITY: usize = 16;

/// When the sample on the trigger port became available, ns.
fn trigger_time(port: Port, inbox: &Mailbox) -> Option<u64> {
    match port {
        Port::Imu => inbox.imu.last().map(|s| s.publish_ns),
        Port::Pose => inbox.pose.last().map(|p| p.receive_ns),
        Port::Truth => inbox.truth.last().map(|t| t.header.stamp_ns),
        _ => None,
    }
}

/// How much later than its spin window (`2 · spin_us` after the pre-read)
/// the trigger sample may land for attitude's pre-read inputs to stand, ns.
const PRE_READ_SLACK_NS: u64 = 20_000;

/// How long after a sample's stamp a node that sleeps until its next due
/// sample ([`Node::next_input_due_ns`]) wakes, ns: the publisher's lateness
/// (io publishes a tick's truth tens of µs after its stamp on this VM, p99).
pub const DUE_SLACK_NS: u64 = 200_000;

/// Run `node` (trigger `Sample` or `Period`) until stopped.
///
/// # Errors
/// Bus or pacer errors.
pub fn run<N: Node + ?Sized, O: Observer>(
    env: &Env<'_>,
    node: &mut N,
    ports: &mut BusPorts,
    obs: &mut O,
) -> anyhow::Result<()> {
    let decl = node.decl();
    let period_ns = decl.period_ns.max(1);
    let strategy = match (decl.trigger, crate::process::wait_strategy(env.cfg)) {
        // Sleep to the deadline, never spin.
        (Trigger::Wall, _) => kestrel_bus::WaitStrategy::SleepSpin { spin_us: 0 },
        // The scheduled spin is for the fast loop (attitude's IMU); the
        // other sample-triggered nodes (vision, guidance) take each sample
        // as it lands by event (the bus runs with events in sleep_spin):
        // a sleep to the wait's deadline held their samples back (vision
        // stepped at ~20 Hz on batches of truths, poses reached the motors
        // 76 ms after capture instead of 32 ms).
        (Trigger::Sample(p), kestrel_bus::WaitStrategy::SleepSpin { .. }) if p != Port::Imu => {
            kestrel_bus::WaitStrategy::Event
        }
        (_, s) => s,
    };
    let mut waiter = env.bus.waiter(strategy)?;
    if decl.trigger == Trigger::Sample(Port::Imu) {
        // Waited for only by the scheduled spin below: late samples by event.
        waiter = waiter.with_event_fallback();
    }
    let trigger_port = match decl.trigger {
        Trigger::Sample(port) => {
            ports.attach(&mut waiter, port)?;
            Some(port)
        }
        Trigger::Period | Trigger::Wall => None,
        Trigger::PlantTick => bail!("{}: the tick owner runs under `run_owner`", decl.id.name()),
    };
    let mut pacer = match decl.trigger {
        Trigger::Period | Trigger::Wall => {
            Some(kestrel_rt::Pacer::new(period_ns, now_ns() + period_ns)?)
        }
        _ => None,
    };
    let mut inbox = Box::<Mailbox>::default();
    let mut out = Box::<Mailbox>::default();
    let mut expected_ns = now_ns() + period_ns;
    let mut prev_wake_ns = now_ns();
    let mut unsupervised = Unsupervised::default();
    obs.idle(now_ns());
    // Period overruns: a step that began after its deadline had passed, or
    // whole periods missed (the waiter's sleep always ends just after the
    // deadline, which is not an overrun).
    let mut period_overruns = 0u64;
    let mut entered_late = false;
    // Set when attitude read its other inputs at the start of its spin
    // window (sleep_spin): the time of that read, ns. The read stands if the
    // sample lands within the window (2 · spin_us, plus a little).
    let mut pre_read_ns: Option<u64>;
    let pre_read_max_age_ns = match strategy {
        kestrel_bus::WaitStrategy::SleepSpin { spin_us } => {
            2 * u64::from(spin_us) * 1_000 + PRE_READ_SLACK_NS
        }
        _ => 0,
    };
    loop {
        inbox.clear();
        pre_read_ns = None;
        let outcome = match pacer.as_mut() {
            Some(p) => {
                entered_late = now_ns() > p.next_deadline_ns();
                waiter.sleep_until(p.next_deadline_ns())
            }
            None => {
                // A node that says when it next needs a sample (vision: the
                // camera's next capture or publication) sleeps until then
                // (plus the publisher's lateness, so the due sample is
                // normally queued at the wake) instead of waking for every
                // sample before it.
                if let Some(wake) = node
                    .next_input_due_ns()
                    .filter(|_| trigger_port != Some(Port::Imu))
                    .map(|due| due.saturating_add(DUE_SLACK_NS))
                    && wake > now_ns()
                    && waiter.sleep_until(wake) == WaitOutcome::Terminated
                {
                    return Ok(());
                }
                let deadline = (expected_ns + period_ns / 2).max(now_ns() + period_ns / 2);
                if trigger_port == Some(Port::Imu) {
                    // The fast loop: a scheduled spin with sleep_spin. Its
                    // other inputs (setpoint, truth, pose) are read when the
                    // spin window opens, so that once the IMU sample lands
                    // only that sample is read before the law: reading the
                    // four queues after the wake cost ≈ 6 µs of the
                    // sensor→motor median on this VM (cold shared-memory
                    // lines after the sleep), the law and mixer 72 ns.
                    match waiter.sleep_to_spin_start(expected_ns)? {
                        Some(WaitOutcome::Terminated) => return Ok(()),
                        Some(_) => {
                            ports.fill(&decl, Some(Port::Imu), &mut inbox)?;
                            pre_read_ns = Some(now_ns());
                        }
                        None => {}
                    }
                    waiter.wait_expected(Some(expected_ns), deadline)?
                } else {
                    waiter.wait_until(deadline)?
                }
            }
        };
        if outcome == WaitOutcome::Terminated || env.stopping() {
            return Ok(());
        }
        let wake_ns = now_ns();
        if let Some((a, b)) = unwatched_interval(prev_wake_ns, wake_ns, period_ns) {
            node.excuse_stall(a, b);
        }
        prev_wake_ns = wake_ns;
        if let Some(p) = pacer.as_mut() {
            let tick = p.wait_next(); // the deadline is reached: returns at once
            if entered_late || tick.missed > 0 {
                period_overruns += 1;
            }
        }
        let overruns = period_overruns;
        match pre_read_ns {
            // The trigger landed inside the spin window: the other inputs
            // read at its start stand (one landing in the window, ≤ 2 ·
            // spin_us before the sample, is used a period later).
            Some(at) if wake_ns.saturating_sub(at) <= pre_read_max_age_ns => {
                ports.fill_only(&decl, Port::Imu, &mut inbox)?;
            }
            // A late sample (or none): read everything again on top of what
            // the pre-read took from the queues (newer values replace it).
            _ => ports.fill(&decl, None, &mut inbox)?,
        }
        inbox.periodic = true;
        obs.on_inputs(wake_ns, &inbox);
        out.clear();
        node.step(Phase::Step, wake_ns, &inbox, &mut out);
        finish_step(node, ports, &decl, now_ns(), &mut out, obs)?;
        let arrival = trigger_port.and_then(|p| trigger_time(p, &inbox));
        // No trigger sample (timeout): keep the phase, the next one is due a
        // period after the missed one.
        expected_ns = arrival.map_or((expected_ns + period_ns).max(now_ns()), |t| t + period_ns);
        obs.counters(trigger_port.map_or(0, |p| ports.lost(p)), overruns);
        unsupervised.check(env, node, wake_ns, arrival.is_some() || pacer.is_some())?;
    }
}

/// io's scheduled spin with `sleep_spin` (off otherwise): when the next IMU
/// sample is due (previous IMU tick + the IMU period in ticks) io spins into
/// that plant tick, and after publishing an IMU sample it expects the
/// answering command at the publish time + the last observed answer delay.
#[derive(Debug)]
pub struct SpinSchedule {
    /// The waiter io enters its plant ticks with: the scheduled spin's
    /// (`sleep_spin`), or an event waiter that spins out a remainder too
    /// short to sleep ([`kestrel_bus::wait::SHORT_SLEEP_SPIN_NS`]: the
    /// command wait ends [`RECEIPT_GUARD_NS`] before the tick); `None` with
    /// `poll` (the pacer's own sleep).
    tick: Option<kestrel_bus::Waiter>,
    /// `sleep_spin`: io spins into the ticks that sample the IMU.
    scheduled: bool,
    imu_period_ticks: u64,
    last_imu_tick: Option<u64>,
    imu_published_ns: Option<u64>,
    answer_delay_ns: u64,
}

impl SpinSchedule {
    /// First guess of the IMU publish → command arrival delay, ns.
    pub const INITIAL_ANSWER_DELAY_NS: u64 = 40_000;
    /// Longest answer delay taken into the estimate, ns.
    pub const MAX_ANSWER_DELAY_NS: u64 = 200_000;

    fn new(env: &Env<'_>) -> anyhow::Result<Self> {
        let strategy = crate::process::wait_strategy(env.cfg);
        let scheduled = matches!(strategy, kestrel_bus::WaitStrategy::SleepSpin { .. });
        let tick = match strategy {
            kestrel_bus::WaitStrategy::SleepSpin { .. } | kestrel_bus::WaitStrategy::Event => {
                Some(env.bus.waiter(strategy)?)
            }
            kestrel_bus::WaitStrategy::Poll => None,
        };
        Ok(Self {
            tick,
            scheduled,
            imu_period_ticks: env.cfg.imu_period_ticks().max(1),
            last_imu_tick: None,
            imu_published_ns: None,
            answer_delay_ns: Self::INITIAL_ANSWER_DELAY_NS,
        })
    }

    /// When the command answering the newest IMU sample should land, if one
    /// is outstanding.
    fn expected_command_ns(&self) -> Option<u64> {
        self.imu_published_ns.map(|p| p + self.answer_delay_ns)
    }

    /// Tick `k`'s samples were published at `now`, an IMU sample among them
    /// if `imu` (else no command is expected until the next IMU sample).
    fn on_published(&mut self, k: u64, now: u64, imu: bool) {
        if imu {
            self.last_imu_tick = Some(k);
            self.imu_published_ns = Some(now);
        } else {
            self.imu_published_ns = None;
        }
    }

    /// A command was taken at `now` while waiting between ticks.
    fn on_command(&mut self, now: u64) {
        if let Some(p) = self.imu_published_ns.take() {
            // Smoothed (3/4 old, 1/4 new), each observation clamped so one
            // late answer cannot push the expectation away.
            let d = now.saturating_sub(p).min(Self::MAX_ANSWER_DELAY_NS);
            self.answer_delay_ns = (3 * self.answer_delay_ns + d) / 4;
        }
    }

    /// Whether the spin is on and plant tick `k` samples the IMU.
    fn spins_into(&self, k: u64) -> bool {
        self.scheduled
            && self
                .last_imu_tick
                .is_none_or(|l| k >= l + self.imu_period_ticks)
    }

    /// Until when io may wait for commands before plant tick `k` due at
    /// `deadline_ns`: [`RECEIPT_GUARD_NS`] before it, and with the scheduled
    /// spin also the spin's margin (which covers the timer's lateness): the
    /// receipt wait's last sleep ends up to that lateness after its end, so
    /// with the guard alone io entered the ticks it does not spin into late
    /// (an overrun every IMU period, measured: 3658 in 8000 ticks), and for
    /// the ticks it spins into the sleep's lateness would eat the spin.
    fn receipt_until(&self, _k: u64, deadline_ns: u64) -> u64 {
        let margin = match self.tick.as_ref().map(|w| w.strategy()) {
            Some(kestrel_bus::WaitStrategy::SleepSpin { spin_us }) => u64::from(spin_us) * 1_000,
            _ => 0,
        };
        deadline_ns.saturating_sub(RECEIPT_GUARD_NS + margin)
    }

    /// Wait for plant tick `k`: with `sleep_spin` spin into it if it
    /// samples the IMU (the pacer then sees its deadline reached on time);
    /// with `event` the event waiter's sleep (a remainder of at most
    /// [`kestrel_bus::wait::SHORT_SLEEP_SPIN_NS`] spun); else the pacer's
    /// sleep.
    fn wait_tick(&mut self, k: u64, pacer: &mut kestrel_rt::Pacer) -> kestrel_rt::Tick {
        let spin = self.spins_into(k) || !self.scheduled;
        match self.tick.as_mut() {
            Some(w) if spin => pacer.wait_next_with(&mut SpinClock(w)),
            _ => pacer.wait_next(),
        }
    }
}

/// The pacer's clock with a waiter's sleep ([`kestrel_bus::Waiter::sleep_until`]):
/// `sleep_spin` sleeps to the margin before the deadline, then spins onto
/// it; `event` sleeps, spinning only a remainder too short to sleep.
struct SpinClock<'a>(&'a mut kestrel_bus::Waiter);

impl kestrel_rt::Clock for SpinClock<'_> {
    fn now_ns(&mut self) -> u64 {
        now_ns()
    }
    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        // Terminated is seen by the caller's `env.stopping()`.
        let _ = self.0.sleep_until(deadline_ns);
    }
}

/// Shift the stamps of io's sensed samples from plant time to `epoch + t`.
fn to_wall_clock(sensed: &mut Mailbox, epoch: u64) {
    for t in sensed.truth.as_mut_slice() {
        t.header.stamp_ns += epoch;
    }
    for s in sensed.imu.as_mut_slice() {
        s.header.stamp_ns += epoch;
        s.header.source_stamp_ns += epoch;
        s.publish_ns += epoch;
    }
}

/// Run the tick owner (io over backend `B`) in real time for the configured
/// duration, then publish the final state. `stand` senses the vehicle held
/// on the stand (the same plant, never stepped, perfect IMU) until the first
/// armed `ActuatorCommand`; then the clock starts: tick 0 is the next
/// deadline, every stamp is `epoch + k · step`. Periods missed by the pacer
/// are integrated at once (the plant never loses time) and counted; they do
/// not age the command watchdog. `Ok(false)`: stopped early.
///
/// # Errors
/// Bus or pacer errors; no armed command within `stack.arm_timeout_s`.
pub fn run_owner<B: IoBackend, S: IoBackend, O: Observer>(
    env: &Env<'_>,
    io: &mut IoTask<B>,
    stand: &mut S,
    ports: &mut BusPorts,
    obs: &mut O,
) -> anyhow::Result<bool> {
    if io.backend().clock() == IoClock::External {
        return run_owner_external(env, io, ports, obs);
    }
    let decl = io.decl();
    let cfg = env.cfg;
    let step_ns = cfg.step_ns();
    let n = cfg.duration_ticks();
    let start = now_ns() + step_ns;
    let mut pacer = kestrel_rt::Pacer::new(step_ns, start)?;
    let mut sensed = Box::<Mailbox>::default();
    let mut inbox = Box::<Mailbox>::default();
    let mut out = Box::<Mailbox>::default();
    obs.idle(now_ns());
    let Some(release_index) = hold_on_stand(env, io, stand, &mut pacer, ports, &mut sensed, obs)?
    else {
        return Ok(false);
    };
    let mut unsupervised = Unsupervised::default();
    let epoch = pacer.deadline_of(release_index);
    obs.started(now_ns());
    tracing::info!(epoch_ns = epoch, ticks = n, "armed: the clock starts");
    // Commands taken as they arrive between ticks (when the observer wants
    // their receipt stamped): the exact-deadline waiter on the command port.
    let mut receipt = if obs.wants_command_receipt() {
        let mut w = env
            .bus
            .waiter(crate::process::wait_strategy(cfg))?
            .with_event_fallback();
        ports.attach(&mut w, Port::Command)?;
        Some(w)
    } else {
        None
    };
    let mut hold = Batch::<ActuatorCommand, HOLD_CAPACITY>::default();
    let mut spin = SpinSchedule::new(env)?;
    let mut k: u64 = 0;
    while k < n {
        if let Some(w) = receipt.as_mut() {
            let until = spin.receipt_until(k, pacer.next_deadline_ns());
            while hold.len() < HOLD_CAPACITY && now_ns() < until {
                let outcome = w.wait_expected(spin.expected_command_ns(), until)?;
                obs.on_wake(now_ns());
                if outcome != WaitOutcome::Ready {
                    break;
                }
                while hold.len() < HOLD_CAPACITY
                    && let Some(c) = ports
                        .command_in()
                        .and_then(|s| s.receive().transpose())
                        .transpose()?
                {
                    let now = now_ns();
                    obs.on_command_receipt(&c, now);
                    spin.on_command(now);
                    hold.push(c);
                }
            }
        }
        // The previous iteration ends here, after the wait for its command
        // (the bench reads the CPU clock, a system call, in `loop_end`: right
        // after the IMU publish it delayed taking the answering command).
        obs.loop_end();
        let tick = spin.wait_tick(k, &mut pacer);
        obs.loop_begin(tick);
        if env.stopping() {
            return Ok(false);
        }
        let target = tick.index.saturating_sub(release_index);
        // Ticks whose deadline passed while io was not running: attitude
        // could not be heard meanwhile, so they do not age the command.
        io.excuse_stall(0, target.saturating_sub(k).saturating_mul(step_ns));
        while k <= target && k < n {
            let t = k * step_ns;
            inbox.clear();
            sensed.clear();
            io.step(Phase::Sense, t, &inbox, &mut sensed);
            if sensed
                .truth
                .as_slice()
                .iter()
                .any(|tr| !kestrel_nodes::driver::truth_is_finite(tr))
            {
                bail!(kestrel_nodes::driver::NonFiniteState {
                    tick: k,
                    t_s: t as f64 * 1e-9
                });
            }
            to_wall_clock(&mut sensed, epoch);
            obs.before_publish(now_ns(), &mut sensed);
            ports.publish(&decl, &sensed)?;
            let now = now_ns();
            spin.on_published(k, now, !sensed.imu.is_empty());
            for c in hold.as_slice() {
                inbox.command.push(*c);
            }
            let held = hold.len();
            hold.clear();
            ports.fill(&decl, None, &mut inbox)?;
            for c in &inbox.command.as_slice()[held..] {
                obs.on_command_receipt(c, now_ns());
            }
            obs.on_commands_applied(now, inbox.command.as_slice());
            out.clear();
            io.step(Phase::Act, t, &inbox, &mut out);
            obs.after_step(now, &sensed, io.status());
            while let Some(ev) = io.pop_event() {
                obs.on_event(now, &ev, io.status());
            }
            if io.fatal() {
                bail!(super::BackendFailed {
                    t_s: t as f64 * 1e-9
                });
            }
            k += 1;
        }
        obs.counters(
            ports.lost(Port::Command) + pacer.missed_total(),
            pacer.overruns_total(),
        );
        unsupervised.check(env, io, tick.deadline_ns, true)?;
    }
    inbox.clear();
    sensed.clear();
    io.step(Phase::Sense, n * step_ns, &inbox, &mut sensed);
    to_wall_clock(&mut sensed, epoch);
    ports.publish_port(Port::Truth, &sensed)?;
    tracing::info!(ticks = n, "flight duration reached");
    Ok(true)
}

/// The tick owner over a backend whose world keeps time
/// ([`IoClock::External`], e.g. a simulator that steps on its own clock):
/// no stand, no pacer — [`IoBackend::step`] returns when the next sample is
/// there. Stamps are `epoch + backend time`, the epoch the smallest
/// `wall − backend time` seen so far (a stamp is never ahead of the wall clock).
fn run_owner_external<B: IoBackend, O: Observer>(
    env: &Env<'_>,
    io: &mut IoTask<B>,
    ports: &mut BusPorts,
    obs: &mut O,
) -> anyhow::Result<bool> {
    let decl = io.decl();
    let n = env.cfg.duration_ticks();
    let mut sensed = Box::<Mailbox>::default();
    let mut inbox = Box::<Mailbox>::default();
    let mut out = Box::<Mailbox>::default();
    let mut unsupervised = Unsupervised::default();
    obs.started(now_ns());
    let mut epoch = None;
    tracing::info!(ticks = n, "external clock: the simulator paces the flight");
    let end_ns = n * env.cfg.step_ns();
    let mut first_stamp: Option<u64> = None;
    loop {
        if env.stopping() {
            return Ok(false);
        }
        inbox.clear();
        sensed.clear();
        let t = io.backend().time_ns();
        io.step(Phase::Sense, t, &inbox, &mut sensed);
        let t = io.backend().time_ns();
        // Stamps never ahead of the wall clock: a sample that arrives early
        // relative to the first (which may have come late) pulls the epoch back.
        let e0 = now_ns().saturating_sub(t);
        let e = *epoch.insert(epoch.map_or(e0, |e: u64| e.min(e0)));
        to_wall_clock(&mut sensed, e);
        let stamp = t + e;
        let first = *first_stamp.get_or_insert(stamp);
        // The launcher ends the flight on its own time line (which starts at
        // its first aligned sample, possibly a few steps after ours); io goes
        // on until told to stop, or a grace second past the duration.
        if stamp.saturating_sub(first) >= end_ns + END_GRACE_NS {
            // The final state.
            ports.publish_port(Port::Truth, &sensed)?;
            tracing::info!(ticks = n, "flight duration reached");
            return Ok(true);
        }
        obs.before_publish(now_ns(), &mut sensed);
        ports.publish(&decl, &sensed)?;
        let now = now_ns();
        ports.fill(&decl, None, &mut inbox)?;
        obs.on_commands_applied(now, inbox.command.as_slice());
        out.clear();
        io.step(Phase::Act, t, &inbox, &mut out);
        obs.after_step(now, &sensed, io.status());
        while let Some(ev) = io.pop_event() {
            obs.on_event(now, &ev, io.status());
        }
        if io.fatal() {
            bail!(super::BackendFailed {
                t_s: t as f64 * 1e-9
            });
        }
        obs.counters(ports.lost(Port::Command), 0);
        unsupervised.check(env, io, now, true)?;
    }
}

/// Publish the vehicle on the stand every plant period (IMU at its rate)
/// until the first armed command, which is latched into `io`. Returns the
/// pacer index of the first flight tick, `None` if stopped.
fn hold_on_stand<B: IoBackend, S: IoBackend, O: Observer>(
    env: &Env<'_>,
    io: &mut IoTask<B>,
    stand: &mut S,
    pacer: &mut kestrel_rt::Pacer,
    ports: &mut BusPorts,
    sensed: &mut Mailbox,
    obs: &mut O,
) -> anyhow::Result<Option<u64>> {
    let decl = io.decl();
    let imu_period = env.cfg.imu_period_ticks().max(1);
    let arm_timeout_ns = (env.cfg.stack.arm_timeout_s * 1e9) as u64;
    let start = pacer.next_deadline_ns();
    tracing::info!("holding the vehicle on the stand until the first armed command");
    loop {
        let tick = pacer.wait_next();
        if env.stopping() {
            return Ok(None);
        }
        if env.supervisor.is_lost() {
            return Err(SupervisorLost("the vehicle never left the stand").into());
        }
        let d = tick.deadline_ns;
        let (mut truth, imu) = stand.sense();
        truth.header.stamp_ns = d;
        sensed.clear();
        if tick.index.is_multiple_of(imu_period)
            && let Some(mut s) = imu
        {
            s.header.stamp_ns = d;
            s.header.source_stamp_ns = d;
            s.publish_ns = d;
            sensed.imu.push(s);
        }
        sensed.truth.push(truth);
        ports.publish(&decl, sensed)?;
        let mut armed = None;
        while let Some(c) = ports
            .command_in()
            .and_then(|s| s.receive().transpose())
            .transpose()?
        {
            if c.armed != 0 {
                armed = Some(c);
            }
        }
        let now = now_ns();
        obs.idle(now);
        if let Some(c) = armed {
            io.backend_mut().apply(&c);
            io.watchdog_mut().on_command(0);
            return Ok(Some(tick.index + 1));
        }
        if now > start + arm_timeout_ns {
            bail!(
                "no armed ActuatorCommand within stack.arm_timeout_s = {} s (is attitude running and receiving setpoints?)",
                env.cfg.stack.arm_timeout_s
            );
        }
    }
}
