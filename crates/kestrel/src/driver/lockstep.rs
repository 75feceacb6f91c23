//! The lockstep driver: io owns simulated time; at every plant tick the
//! stages of [`TICK_ORDER`] hand over in order — each waits for the marker of
//! the stage before it ([`Stage::marker`]: io's `PlantTruth` of the tick, or
//! the previous node's `LockstepAck`), steps at t_k = k · step with its
//! declared inputs, publishes, and acknowledges tick k if a later stage
//! waits on it. Same nodes, same order, same inputs as the in-process
//! driver: the flight is byte-identical to `kestrel sim`.
//!
//! **Idle stages are skipped.** A node whose declaration says
//! [`NodeDecl::idle_without_input`] (guidance) does nothing at a tick off
//! its period that brings none of its inputs; the stage before it knows
//! that from what it published itself and flags its ack
//! [`ack_flags::NEXT_IDLE`]: the idle node drops that ack without stepping,
//! and the stage after it (`AckMarker`) goes on from it — one hand-over
//! fewer, and the same calls with effect as the in-process driver, which
//! still calls the idle step.
//!
//! Waiting polls the queue with `std::thread::yield_now()` between polls (an
//! event wake-up costs tens of µs on a small VM, a yield a few); the stage
//! that is next (its predecessor's own marker has arrived, `wait_turn`)
//! spins instead, for at most [`NEXT_SPIN_NS`], and a spin that runs out
//! (the holder is not running: a loaded machine) stops spinning for
//! [`SPIN_BACKOFF_TURNS`] turns. Quiet, this cut the 30 s paper flight from
//! 0.69–0.79 s to 0.67–0.70 s (6 runs each); beside three busy loops it was
//! no worse. Not solved: on a machine whose CPUs other processes keep busy,
//! a lockstep flight sometimes falls into a slow mode (each hand-over waits
//! for another process's time slice: 20–160 s instead of 1 s for the paper
//! flight, measured beside three busy loops on two vCPUs); neither sleeping
//! nor blocking on the event after a long wait avoided it (tried). Use
//! `kestrel sim` (one process) on a busy machine. Measured on
//! the 2-vCPU VM with `cargo run --release -p kestrel-bench --example
//! handover` (a ring of four processes on `lockstep_ack` ports, as here):
//! one hand-over p50 / mean 4.3 / 9.4 µs with yield-polling, 12.9 / 14.3 µs
//! blocking on the iceoryx2 event, 38.5 / 41.1 µs spinning 20 µs before
//! blocking, and ~8 ms with pure spinning (four spinners on two cores wait
//! for the scheduler tick) — all on a loaded machine; quiet, yield-polling
//! is 2.8–3.2 µs mean. Yield-polling is the cheapest; at its mean, the
//! 30 s, 1 kHz paper flight (4 hand-overs per tick, 120 000 in all) cannot
//! take less than ≈ 0.35–0.38 s quiet (0.8–1.1 s loaded) on that machine.
//! Before tick
//! 0 the owner waits until every other node of the tick order and the
//! launcher's recorder have announced themselves on the status topic (each
//! announces only after creating all its ports), and it never runs more
//! than half the recorder's queue ahead of the recorder's acks.

use super::ports::BusPorts;
use super::{Env, Observer, finish_step};
use anyhow::bail;
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, Header, ImuSample, LockstepAck, PlantTruth, PoseSample,
    ProcessStatus, ack_flags, process_id,
};
use kestrel_bus::{Publisher, Subscriber, Topic, now_ns};
use kestrel_nodes::graph::{
    Mailbox, Marker, Node, NodeDecl, NodeId, Phase, Port, Stage, TICK_ORDER,
};
use kestrel_nodes::tasks::skippable_decl;

/// How long the owner waits for the other processes to announce themselves, ns.
pub const READY_TIMEOUT_NS: u64 = 60_000_000_000;
/// Queue depth of the `LockstepAck` subscriptions.
pub const ACK_QUEUE: usize = 64;
/// Polls between two shutdown/status checks while waiting.
const POLLS_PER_CHECK: u32 = 64;

/// Poll `sub` until it has samples (`yield_now` between polls; the observer's
/// idle duties run now and then). `Ok(false)` on shutdown.
///
/// # Errors
/// The bus error if the queue cannot be checked.
pub fn poll_wait<T: Topic, O: Observer>(
    sub: &Subscriber<T>,
    env: &Env<'_>,
    obs: &mut O,
) -> anyhow::Result<bool> {
    poll_until(env, obs, || Ok(sub.has_samples()?))
}

/// Poll `ready` until it is true ([`poll_wait`] for any condition).
///
/// # Errors
/// The error of `ready`.
fn poll_until<O: Observer>(
    env: &Env<'_>,
    obs: &mut O,
    mut ready: impl FnMut() -> anyhow::Result<bool>,
) -> anyhow::Result<bool> {
    let mut n: u32 = 0;
    loop {
        if ready()? {
            return Ok(true);
        }
        n = n.wrapping_add(1);
        if n.is_multiple_of(POLLS_PER_CHECK) {
            if env.stopping() {
                return Ok(false);
            }
            if env.supervisor.is_lost() {
                // Simulated time stops with the launcher's recorder.
                return Err(
                    super::SupervisorLost("lockstep cannot go on without the recorder").into(),
                );
            }
            obs.idle(now_ns());
        }
        std::thread::yield_now();
    }
}

fn ack(
    p: &mut Option<Publisher<LockstepAck>>,
    id: NodeId,
    k: u64,
    step_ns: u64,
    flags: u32,
) -> anyhow::Result<()> {
    if let Some(p) = p.as_mut() {
        p.publish(&LockstepAck {
            header: Header {
                stamp_ns: k * step_ns,
                ..Header::default()
            },
            tick: k,
            process: process_id_of(id),
            flags,
        })?;
    }
    Ok(())
}

/// [`ack_flags::NEXT_IDLE`] if the node of `next` (the following stage's
/// declaration, if it may be skipped) has nothing due at tick `k` after this
/// stage published `out`: the tick is off its period and `out` holds none of
/// its inputs; else 0.
fn idle_flag(next: Option<&NodeDecl>, k: u64, out: &Mailbox) -> u32 {
    let idle = next.is_some_and(|d| {
        !k.is_multiple_of(d.period_ticks.max(1)) && d.inputs.iter().all(|i| out.count(i.port) == 0)
    });
    if idle { ack_flags::NEXT_IDLE } else { 0 }
}

/// The acks a stage waits on: its predecessor's (one flagged
/// [`ack_flags::NEXT_IDLE`] says this stage is idle at that tick: it is
/// dropped), and, when the predecessor may be skipped
/// ([`NodeDecl::idle_without_input`]), the acks of the stage before that, of
/// which only those flagged [`ack_flags::NEXT_IDLE`] count.
struct AckMarker {
    prev: Subscriber<LockstepAck>,
    bypass: Option<Subscriber<LockstepAck>>,
    /// The newest tick of any ack received (dropped ones included).
    seen: Option<u64>,
}

impl AckMarker {
    /// The marker of stage `index` if it is [`Marker::Ack`]. Subscribes
    /// before the node announces itself (see [`run`]).
    fn open(env: &Env<'_>, index: usize) -> anyhow::Result<Option<Self>> {
        let Marker::Ack(prev) = Stage::marker(index) else {
            return Ok(None);
        };
        let sub = |n: NodeId| {
            env.bus
                .subscriber_on_with_buffer::<LockstepAck>(n.name(), ACK_QUEUE)
        };
        let bypass = match (skippable_decl(prev, env.cfg), Stage::marker(index - 1)) {
            (None, _) => None,
            (Some(_), Marker::Ack(before)) => Some(sub(before)?),
            (Some(_), Marker::Owner | Marker::Truth) => bail!(
                "lockstep: {} may be skipped but follows io, which cannot flag it idle",
                prev.name()
            ),
        };
        Ok(Some(Self {
            prev: sub(prev)?,
            bypass,
            seen: None,
        }))
    }

    /// The tick after the newest ack received (0 before any).
    fn expect(&self) -> u64 {
        self.seen.map_or(0, |t| t.saturating_add(1))
    }

    fn saw(&mut self, tick: u64) {
        self.seen = Some(self.seen.map_or(tick, |s| s.max(tick)));
    }

    /// Whether an ack may be queued.
    fn has_any(&self) -> anyhow::Result<bool> {
        Ok(self.prev.has_samples()?
            || match &self.bypass {
                Some(b) => b.has_samples()?,
                None => false,
            })
    }

    /// The tick of the next marker queued, if any (oldest first; the
    /// bypass's unflagged acks are dropped: the skippable stage runs then).
    fn next(&mut self) -> anyhow::Result<Option<u64>> {
        while let Some(a) = self.prev.receive()? {
            self.saw(a.tick);
            if a.flags & ack_flags::NEXT_IDLE == 0 {
                return Ok(Some(a.tick));
            }
        }
        if let Some(b) = self.bypass.as_mut() {
            while let Some(a) = b.receive()? {
                if a.flags & ack_flags::NEXT_IDLE != 0 {
                    self.saw(a.tick);
                    return Ok(Some(a.tick));
                }
            }
        }
        Ok(None)
    }

    /// Wait for this stage's turn at tick `expect` (see [`wait_turn`]);
    /// `Ok(false)` on shutdown.
    fn wait<O: Observer>(
        &self,
        env: &Env<'_>,
        obs: &mut O,
        turn: &mut Turn,
        expect: u64,
    ) -> anyhow::Result<bool> {
        wait_turn(env, obs, turn, expect, || self.has_any())
    }
}

/// How long a stage that is next spins for its marker before it goes back to
/// yield-polling, ns: a few stage steps. A longer wait means the holder is
/// not running beside it (a loaded machine), and spinning would only take
/// its CPU.
pub const NEXT_SPIN_NS: u64 = 10_000;
/// Turns after a spin that ran out during which a stage only yield-polls.
pub const SPIN_BACKOFF_TURNS: u32 = 64;

/// What tells a stage that the stage before it now holds the tick, i.e. that
/// it is next: the marker of its predecessor. For the stage after io's
/// sensing (vision) that is the marker of io's acting stage at the tick
/// before (io acts, then senses at once).
enum PreMarker {
    /// Acks (the predecessor's [`AckMarker`]); `lag`: the tick they carry is
    /// this many before the stage's.
    Acks(Box<AckMarker>, u64),
    /// io's `PlantTruth` of the tick (the predecessor follows io's sensing);
    /// the plant step, ns.
    Truth(Box<Subscriber<PlantTruth>>, u64),
}

impl PreMarker {
    /// The pre-marker of stage `index`. Subscribes before the node announces
    /// itself, like its marker.
    fn open(env: &Env<'_>, index: usize) -> anyhow::Result<Self> {
        let last = TICK_ORDER.len() - 1;
        let (of, lag) = match index.checked_sub(1) {
            Some(0) | None => (last, 1),
            Some(prev) => (prev, 0),
        };
        Ok(match Stage::marker(of) {
            Marker::Truth => PreMarker::Truth(
                Box::new(env.bus.subscriber_with_buffer::<PlantTruth>(ACK_QUEUE)?),
                env.cfg.step_ns().max(1),
            ),
            Marker::Ack(_) => match AckMarker::open(env, of)? {
                Some(m) => PreMarker::Acks(Box::new(m), lag),
                None => bail!("lockstep: no marker for stage {of}"),
            },
            Marker::Owner => bail!("lockstep: the owner's first stage has no marker"),
        })
    }

    /// Whether the predecessor's marker of a tick ≥ `expect` arrived (drains).
    fn fired(&mut self, expect: u64) -> anyhow::Result<bool> {
        let mut fired = false;
        match self {
            PreMarker::Acks(m, lag) => {
                while let Some(t) = m.next()? {
                    fired |= t.saturating_add(*lag) >= expect;
                }
            }
            PreMarker::Truth(sub, step_ns) => {
                while let Some(t) = sub.receive()? {
                    fired |= t.header.stamp_ns / *step_ns >= expect;
                }
            }
        }
        Ok(fired)
    }
}

/// A stage's waiting state: its pre-marker and the spin back-off.
struct Turn {
    pre: PreMarker,
    /// Turns left without spinning (after a spin ran out).
    backoff: u32,
}

impl Turn {
    fn open(env: &Env<'_>, index: usize) -> anyhow::Result<Self> {
        Ok(Self {
            pre: PreMarker::open(env, index)?,
            backoff: 0,
        })
    }
}

/// Wait until `ready` (this stage's marker may be queued) for tick `expect`:
/// yield-poll while the tick is further away; once the pre-marker shows that
/// the stage before holds it, spin for at most [`NEXT_SPIN_NS`]. Only the
/// next stage spins, so on two cores the holder and the next stage run while
/// the others yield; a spin that runs out (the holder is not running: a
/// loaded machine) stops spinning for [`SPIN_BACKOFF_TURNS`] turns.
/// `Ok(false)` on shutdown.
///
/// # Errors
/// The error of `ready` or of the pre-marker's queue.
fn wait_turn<O: Observer>(
    env: &Env<'_>,
    obs: &mut O,
    turn: &mut Turn,
    expect: u64,
    mut ready: impl FnMut() -> anyhow::Result<bool>,
) -> anyhow::Result<bool> {
    let mut next = false;
    if turn.backoff > 0 {
        turn.backoff -= 1;
        next = true; // no spin this turn (the pre-marker is drained next turn)
    }
    poll_until(env, obs, || {
        if ready()? {
            return Ok(true);
        }
        if !next && turn.pre.fired(expect)? {
            next = true;
            let end = now_ns() + NEXT_SPIN_NS;
            loop {
                for _ in 0..16 {
                    if ready()? {
                        return Ok(true);
                    }
                    std::hint::spin_loop();
                }
                if now_ns() >= end {
                    turn.backoff = SPIN_BACKOFF_TURNS;
                    break;
                }
            }
        }
        Ok(false)
    })
}

/// The `kestrel_bus::msg::process_id` of a node.
pub fn process_id_of(id: NodeId) -> u32 {
    match id {
        NodeId::Io => process_id::IO,
        NodeId::Vision => process_id::VISION,
        NodeId::Guidance => process_id::GUIDANCE,
        NodeId::Attitude => process_id::ATTITUDE,
        NodeId::Telemetry => process_id::TELEMETRY,
    }
}

/// Run `node` (not the tick owner) in lockstep until stopped.
///
/// # Errors
/// Bus errors.
pub fn run<N: Node + ?Sized, O: Observer>(
    env: &Env<'_>,
    node: &mut N,
    ports: &mut BusPorts,
    obs: &mut O,
) -> anyhow::Result<()> {
    let decl = node.decl();
    if decl.trigger == kestrel_nodes::graph::Trigger::Wall {
        bail!(
            "{}: a wall-clock node runs under the realtime driver in both timings",
            decl.id.name()
        );
    }
    let Some((index, stage)) = Stage::of(decl.id).next() else {
        bail!("{} is not in the tick order", decl.id.name());
    };
    let step_ns = env.cfg.step_ns();
    let n = env.cfg.duration_ticks();
    let mut ack_out = if Stage::acks(decl.id) {
        Some(env.bus.publisher_on::<LockstepAck>(decl.id.name())?)
    } else {
        None
    };
    let mut inbox = Box::<Mailbox>::default();
    let mut out = Box::<Mailbox>::default();
    // Every port exists before the node announces itself (`obs.started`
    // publishes its status, the owner starts tick 0 once all have): an ack
    // subscriber made after it could miss the predecessor's ack of tick 0
    // and wait for ever.
    let mut ack_in = AckMarker::open(env, index)?;
    let mut turn = Turn::open(env, index)?;
    // The next stage's declaration if it may be skipped at idle ticks.
    let next = TICK_ORDER
        .get(index + 1)
        .and_then(|s| skippable_decl(s.node, env.cfg));
    let next = next.as_ref();
    // The vision stage's next tick (its marker is io's PlantTruth).
    let mut expect: u64 = 0;
    obs.started(now_ns());
    match (Stage::marker(index), ack_in.as_mut()) {
        (Marker::Owner, _) => bail!("the tick owner runs under `run_owner`"),
        (Marker::Truth, _) => loop {
            let Some(truth) = ports.truth_in() else {
                bail!(
                    "{}: its marker is PlantTruth, which it does not read",
                    decl.id.name()
                );
            };
            if !wait_turn(env, obs, &mut turn, expect, || Ok(truth.has_samples()?))? {
                return Ok(());
            }
            while let Some(t) = ports
                .truth_in()
                .and_then(|s| s.receive().transpose())
                .transpose()?
            {
                let k = t.header.stamp_ns / step_ns;
                expect = expect.max(k + 1);
                if k >= n {
                    continue; // the final state: shown to the recorder only
                }
                inbox.clear();
                inbox.truth.push(t);
                ports.fill(&decl, Some(Port::Truth), &mut inbox)?;
                step(
                    node,
                    &decl,
                    stage.phase,
                    k,
                    step_ns,
                    &mut inbox,
                    &mut out,
                    ports,
                    obs,
                )?;
                ack(&mut ack_out, decl.id, k, step_ns, idle_flag(next, k, &out))?;
            }
            obs.counters(ports.lost(Port::Truth), 0);
        },
        (Marker::Ack(prev), None) => {
            bail!("{}: no ack subscriber for {}", decl.id.name(), prev.name())
        }
        (Marker::Ack(_), Some(ack_in)) => loop {
            let expect = ack_in.expect();
            if !ack_in.wait(env, obs, &mut turn, expect)? {
                return Ok(());
            }
            while let Some(k) = ack_in.next()? {
                inbox.clear();
                ports.fill(&decl, None, &mut inbox)?;
                step(
                    node,
                    &decl,
                    stage.phase,
                    k,
                    step_ns,
                    &mut inbox,
                    &mut out,
                    ports,
                    obs,
                )?;
                ack(&mut ack_out, decl.id, k, step_ns, idle_flag(next, k, &out))?;
                let trigger_lost = decl.inputs.last().map_or(0, |i| ports.lost(i.port));
                obs.counters(trigger_lost, 0);
            }
        },
    }
}

#[allow(clippy::too_many_arguments)]
fn step<N: Node + ?Sized, O: Observer>(
    node: &mut N,
    decl: &NodeDecl,
    phase: Phase,
    k: u64,
    step_ns: u64,
    inbox: &mut Mailbox,
    out: &mut Mailbox,
    ports: &mut BusPorts,
    obs: &mut O,
) -> anyhow::Result<()> {
    inbox.periodic = k.is_multiple_of(decl.period_ticks.max(1));
    out.clear();
    node.step(phase, k * step_ns, inbox, out);
    finish_step(node, ports, decl, now_ns(), out, obs)
}

/// Wait until every other node of the tick order and the launcher have
/// published a status (each does so after creating all its ports).
fn wait_ready<O: Observer>(env: &Env<'_>, obs: &mut O) -> anyhow::Result<bool> {
    let mut status = env.bus.subscriber_with_buffer::<ProcessStatus>(ACK_QUEUE)?;
    let mut need: Vec<u32> = TICK_ORDER
        .iter()
        .map(|s| process_id_of(s.node))
        .filter(|p| *p != process_id::IO)
        .collect();
    need.push(process_id::LAUNCHER);
    need.dedup();
    let mut seen = vec![false; need.len()];
    let deadline = now_ns() + READY_TIMEOUT_NS;
    obs.idle(now_ns());
    while !seen.iter().all(|s| *s) {
        while let Some(s) = status.receive()? {
            if let Some(i) = need.iter().position(|p| *p == s.process) {
                seen[i] = true;
            }
        }
        if env.stopping() {
            return Ok(false);
        }
        let now = now_ns();
        if now > deadline {
            let missing: Vec<&str> = need
                .iter()
                .zip(&seen)
                .filter(|(_, s)| !**s)
                .map(|(p, _)| process_id::name(*p))
                .collect();
            bail!("lockstep: timed out waiting for {missing:?} to start");
        }
        obs.idle(now);
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    Ok(true)
}

/// The shallowest queue the launcher's recorder uses (it subscribes to every
/// topic with `T::QOS.max_buffer`), samples.
pub fn recorder_min_buffer() -> usize {
    [
        PlantTruth::QOS.max_buffer,
        ImuSample::QOS.max_buffer,
        ActuatorCommand::QOS.max_buffer,
        PoseSample::QOS.max_buffer,
        AttitudeSetpoint::QOS.max_buffer,
        LockstepAck::QOS.max_buffer,
    ]
    .into_iter()
    .min()
    .unwrap_or(1)
}

/// Run the tick owner (io) in lockstep for the configured duration, then
/// publish the final state (tick N). Returns `Ok(false)` if stopped early.
///
/// # Errors
/// Bus errors or a start-up timeout.
pub fn run_owner<N: Node + ?Sized, O: Observer>(
    env: &Env<'_>,
    node: &mut N,
    ports: &mut BusPorts,
    obs: &mut O,
) -> anyhow::Result<bool> {
    let decl = node.decl();
    let step_ns = env.cfg.step_ns();
    let n = env.cfg.duration_ticks();
    // The stages of the owner: sensing first, acting last, each waiting on its marker.
    let mut acts = Stage::of(decl.id).skip(1);
    let Some((act_index, act)) = acts.next() else {
        bail!("{}: the tick owner needs a second stage", decl.id.name());
    };
    let Marker::Ack(before_act) = Stage::marker(act_index) else {
        bail!(
            "{}: its acting stage must follow an acknowledging node",
            decl.id.name()
        );
    };
    let Some(mut ack_in) = AckMarker::open(env, act_index)? else {
        bail!(
            "{}: no ack subscriber for {}",
            decl.id.name(),
            before_act.name()
        );
    };
    let mut turn = Turn::open(env, act_index)?;
    let mut ack_rec = env
        .bus
        .subscriber_on_with_buffer::<LockstepAck>("recorder", ACK_QUEUE)?;
    if !wait_ready(env, obs)? {
        return Ok(false);
    }
    obs.started(now_ns());
    let ahead = (recorder_min_buffer() / 2).max(1) as u64;
    let mut rec_next: u64 = 0; // ticks the recorder has drained (newest + 1)
    let mut inbox = Box::<Mailbox>::default();
    let mut sensed = Box::<Mailbox>::default();
    let mut out = Box::<Mailbox>::default();
    tracing::info!(ticks = n, "lockstep flight starts");
    // Ticks that waited for the recorder, and how long (ns), for the log.
    let (mut held_ticks, mut held_ns) = (0u64, 0u64);
    for k in 0..n {
        // Flow control: stay within half the recorder's queue.
        let held_from = (k >= rec_next + ahead).then(now_ns);
        while k >= rec_next + ahead {
            while let Some(a) = ack_rec.receive()? {
                rec_next = rec_next.max(a.tick + 1);
            }
            if k < rec_next + ahead {
                break;
            }
            if !poll_wait(&ack_rec, env, obs)? {
                return Ok(false);
            }
        }
        if let Some(from) = held_from {
            held_ticks += 1;
            held_ns += now_ns().saturating_sub(from);
        }
        let t = k * step_ns;
        inbox.clear();
        sensed.clear();
        node.step(Phase::Sense, t, &inbox, &mut sensed);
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
        obs.before_publish(now_ns(), &mut sensed);
        ports.publish(&decl, &sensed)?;
        // A backend whose world is gone (IoClock::External: its clock stops)
        // ends the flight here: the later stages would wait for a tick that
        // never comes.
        if node.fatal() {
            // io applies the disarmed output (its backend sends it if the
            // link still carries anything), then the flight ends.
            inbox.clear();
            out.clear();
            node.step(act.phase, t, &inbox, &mut out);
            let now = now_ns();
            while let Some(ev) = node.pop_event() {
                obs.on_event(now, &ev, node.status());
            }
            bail!(super::BackendFailed {
                t_s: t as f64 * 1e-9
            });
        }
        // Wait for the ack of tick k by the stage before acting.
        'ack: loop {
            while let Some(tick) = ack_in.next()? {
                if tick >= k {
                    break 'ack;
                }
            }
            if !ack_in.wait(env, obs, &mut turn, k)? {
                return Ok(false);
            }
        }
        ports.fill(&decl, None, &mut inbox)?;
        out.clear();
        node.step(act.phase, t, &inbox, &mut out);
        let now = now_ns();
        let status = node.status();
        obs.after_step(now, &sensed, status);
        while let Some(ev) = node.pop_event() {
            obs.on_event(now, &ev, node.status());
        }
        obs.counters(ports.lost(Port::Command), 0);
        if node.fatal() {
            bail!(super::BackendFailed {
                t_s: t as f64 * 1e-9
            });
        }
    }
    // The final state: PlantTruth of tick N only.
    inbox.clear();
    sensed.clear();
    node.step(Phase::Sense, n * step_ns, &inbox, &mut sensed);
    ports.publish_port(Port::Truth, &sensed)?;
    tracing::info!(
        ticks = n,
        held_by_recorder_ticks = held_ticks,
        held_by_recorder_ms = held_ns as f64 * 1e-6,
        "lockstep flight done"
    );
    Ok(true)
}
