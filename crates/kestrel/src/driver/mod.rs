//! The two multi-process drivers of the task graph: [`lockstep`] (tick by
//! tick, handing over in [`kestrel_nodes::graph::TICK_ORDER`] with
//! `LockstepAck`s, byte-identical to `kestrel sim`) and [`realtime`] (each
//! process on the wall clock, woken by its node's [`Trigger`]). The
//! in-process driver is `kestrel_nodes::driver`. All three run the same
//! [`Node`]s from their declarations; a process is a node + a driver + its
//! [`ports::BusPorts`].
//!
//! Status reporting and bench hooks are [`Observer`]s the drivers call at
//! fixed points (inputs read, before publish, after the step, events);
//! faults are node decorators (`kestrel_nodes::faults`). Neither is a branch
//! in a driver's loop.
//!
//! [`Trigger`]: kestrel_nodes::graph::Trigger
//! [`Node`]: kestrel_nodes::graph::Node

pub mod bench_hooks;
pub mod context;
pub mod lockstep;
pub mod observe;
pub mod ports;
pub mod realtime;
pub mod status;

use kestrel_bus::Bus;
use kestrel_bus::msg::ActuatorCommand;
use kestrel_config::StackConfig;
use kestrel_nodes::failsafe::TimedEvent;
use kestrel_nodes::graph::{Mailbox, NodeStatus, Reject};
use kestrel_rt::{ShutdownFlag, SupervisorWatch, Tick};

/// What a driver needs of its process besides the node and its ports.
#[derive(Debug, Clone, Copy)]
pub struct Env<'a> {
    /// The validated configuration.
    pub cfg: &'a StackConfig,
    /// The process's bus.
    pub bus: &'a Bus,
    /// SIGINT/SIGTERM flag.
    pub shutdown: &'a ShutdownFlag,
    /// Whether the launcher that started this process is gone.
    pub supervisor: &'a SupervisorWatch,
}

impl Env<'_> {
    /// `true` once the process is told to stop (one atomic load).
    pub fn stopping(&self) -> bool {
        self.shutdown.is_set()
    }
}

/// The io backend reported a fatal fault (link or device lost): io applied
/// the disarmed output and the flight ended. The fault itself is in the
/// event log (`FailsafeEvent::Backend`).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "the io backend failed at t = {t_s:.3} s (see the flight's events): motors disarmed, flight ended"
)]
pub struct BackendFailed {
    /// Stack time of the tick that saw it, s.
    pub t_s: f64,
}

/// The process ended because its supervisor (the launcher) died: the node
/// brought the vehicle to a safe end first (realtime: LAND, touchdown,
/// disarm) and the process cleaned up. Exit code [`crate::EXIT_SUPERVISOR_LOST`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorLost(pub &'static str);

impl std::fmt::Display for SupervisorLost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the launcher (supervisor) is gone: {}; exiting after cleanup",
            self.0
        )
    }
}

impl std::error::Error for SupervisorLost {}

/// How long an unsupervised process goes on without its trigger input
/// before it exits (its upstream is gone), ns.
pub const UPSTREAM_GONE_NS: u64 = 1_000_000_000;
/// The longest an unsupervised process keeps flying, ns (a landing from the
/// geofence ceiling at the slowest descent rate fits).
pub const MAX_UNSUPERVISED_NS: u64 = 120_000_000_000;

/// Tracks an unsupervised phase: when it began and when the trigger input
/// last arrived.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Unsupervised {
    since_ns: Option<u64>,
    last_input_ns: u64,
}

impl Unsupervised {
    /// After a step at `now` (`input`: the trigger input arrived): `Err` when
    /// the process should end.
    pub(crate) fn check<N: kestrel_nodes::graph::Node + ?Sized>(
        &mut self,
        env: &Env<'_>,
        node: &mut N,
        now: u64,
        input: bool,
    ) -> Result<(), SupervisorLost> {
        if input || self.last_input_ns == 0 {
            self.last_input_ns = now;
        }
        if !env.supervisor.is_lost() {
            return Ok(());
        }
        let since = match self.since_ns {
            Some(s) => s,
            None => {
                tracing::warn!(
                    "the launcher is gone: bringing the vehicle to a safe end, then exiting"
                );
                node.on_supervisor_lost(now);
                self.since_ns = Some(now);
                now
            }
        };
        if node.finished() {
            Err(SupervisorLost("done (disarmed or landed)"))
        } else if now.saturating_sub(self.last_input_ns) > UPSTREAM_GONE_NS {
            Err(SupervisorLost("its input stopped"))
        } else if now.saturating_sub(since) > MAX_UNSUPERVISED_NS {
            Err(SupervisorLost("unsupervised for too long"))
        } else {
            Ok(())
        }
    }
}

/// Sees a driver's loop at fixed points. Every method is called on the hot
/// path and must not allocate, lock or format (except [`Observer::on_event`]
/// and [`Observer::on_reject`], which are rare). Defaults: nothing.
#[allow(unused_variables)]
pub trait Observer {
    /// The step's inputs were read at `now` (before the step).
    fn on_inputs(&mut self, now: u64, inbox: &Mailbox) {}
    /// The node has a new status text ([`kestrel_nodes::graph::Node::status_text`]; rare).
    fn on_status_text(&mut self, text: &str) {}
    /// The step's outputs, about to be published at `now` (may re-stamp).
    fn before_publish(&mut self, now: u64, out: &mut Mailbox) {}
    /// The step's outputs were published; `status` is the node's after it.
    fn after_step(&mut self, now: u64, out: &Mailbox, status: NodeStatus) {}
    /// A failsafe/validation event the node queued.
    fn on_event(&mut self, now: u64, ev: &TimedEvent, status: NodeStatus) {}
    /// A rejected input (reason text, `status.rejected` already counts it).
    fn on_reject(&mut self, reason: Reject, status: NodeStatus) {}
    /// The process is waiting (lockstep hand-over, idle): periodic duties.
    fn idle(&mut self, now: u64) {}
    /// Loop counters the driver knows: samples lost on the trigger input,
    /// pacer overruns.
    fn counters(&mut self, missed: u64, overruns: u64) {}
    /// The driver's loop is starting (mode `NORMAL` from here).
    fn started(&mut self, now: u64) {}

    /// io: whether to take commands as they arrive between plant ticks (to
    /// stamp their receipt) instead of at the next tick.
    fn wants_command_receipt(&self) -> bool {
        false
    }
    /// io: command `c` was taken at `now`.
    fn on_command_receipt(&mut self, c: &ActuatorCommand, now: u64) {}
    /// io: its wait for commands between plant ticks returned at `now`
    /// (ready or timed out).
    fn on_wake(&mut self, now: u64) {}
    /// io: these commands were applied at `now`.
    fn on_commands_applied(&mut self, now: u64, cmds: &[ActuatorCommand]) {}
    /// io: a paced iteration begins.
    fn loop_begin(&mut self, tick: Tick) {}
    /// io: the paced iteration ends.
    fn loop_end(&mut self) {}
}

/// Two observers, called in order.
#[derive(Debug)]
pub struct Both<A, B>(pub A, pub B);

impl<A: Observer, B: Observer> Observer for Both<A, B> {
    fn on_inputs(&mut self, now: u64, inbox: &Mailbox) {
        self.0.on_inputs(now, inbox);
        self.1.on_inputs(now, inbox);
    }
    fn on_status_text(&mut self, text: &str) {
        self.0.on_status_text(text);
        self.1.on_status_text(text);
    }
    fn before_publish(&mut self, now: u64, out: &mut Mailbox) {
        self.0.before_publish(now, out);
        self.1.before_publish(now, out);
    }
    fn after_step(&mut self, now: u64, out: &Mailbox, status: NodeStatus) {
        self.0.after_step(now, out, status);
        self.1.after_step(now, out, status);
    }
    fn on_event(&mut self, now: u64, ev: &TimedEvent, status: NodeStatus) {
        self.0.on_event(now, ev, status);
        self.1.on_event(now, ev, status);
    }
    fn on_reject(&mut self, reason: Reject, status: NodeStatus) {
        self.0.on_reject(reason, status);
        self.1.on_reject(reason, status);
    }
    fn idle(&mut self, now: u64) {
        self.0.idle(now);
        self.1.idle(now);
    }
    fn counters(&mut self, missed: u64, overruns: u64) {
        self.0.counters(missed, overruns);
        self.1.counters(missed, overruns);
    }
    fn started(&mut self, now: u64) {
        self.0.started(now);
        self.1.started(now);
    }
    fn wants_command_receipt(&self) -> bool {
        self.0.wants_command_receipt() || self.1.wants_command_receipt()
    }
    fn on_command_receipt(&mut self, c: &ActuatorCommand, now: u64) {
        self.0.on_command_receipt(c, now);
        self.1.on_command_receipt(c, now);
    }
    fn on_wake(&mut self, now: u64) {
        self.0.on_wake(now);
        self.1.on_wake(now);
    }
    fn on_commands_applied(&mut self, now: u64, cmds: &[ActuatorCommand]) {
        self.0.on_commands_applied(now, cmds);
        self.1.on_commands_applied(now, cmds);
    }
    fn loop_begin(&mut self, tick: Tick) {
        self.0.loop_begin(tick);
        self.1.loop_begin(tick);
    }
    fn loop_end(&mut self) {
        self.0.loop_end();
        self.1.loop_end();
    }
}

impl<O: Observer> Observer for Option<O> {
    fn on_inputs(&mut self, now: u64, inbox: &Mailbox) {
        if let Some(o) = self {
            o.on_inputs(now, inbox);
        }
    }
    fn on_status_text(&mut self, text: &str) {
        if let Some(o) = self {
            o.on_status_text(text);
        }
    }
    fn before_publish(&mut self, now: u64, out: &mut Mailbox) {
        if let Some(o) = self {
            o.before_publish(now, out);
        }
    }
    fn after_step(&mut self, now: u64, out: &Mailbox, status: NodeStatus) {
        if let Some(o) = self {
            o.after_step(now, out, status);
        }
    }
    fn on_event(&mut self, now: u64, ev: &TimedEvent, status: NodeStatus) {
        if let Some(o) = self {
            o.on_event(now, ev, status);
        }
    }
    fn on_reject(&mut self, reason: Reject, status: NodeStatus) {
        if let Some(o) = self {
            o.on_reject(reason, status);
        }
    }
    fn idle(&mut self, now: u64) {
        if let Some(o) = self {
            o.idle(now);
        }
    }
    fn counters(&mut self, missed: u64, overruns: u64) {
        if let Some(o) = self {
            o.counters(missed, overruns);
        }
    }
    fn started(&mut self, now: u64) {
        if let Some(o) = self {
            o.started(now);
        }
    }
    fn wants_command_receipt(&self) -> bool {
        self.as_ref().is_some_and(|o| o.wants_command_receipt())
    }
    fn on_command_receipt(&mut self, c: &ActuatorCommand, now: u64) {
        if let Some(o) = self {
            o.on_command_receipt(c, now);
        }
    }
    fn on_wake(&mut self, now: u64) {
        if let Some(o) = self {
            o.on_wake(now);
        }
    }
    fn on_commands_applied(&mut self, now: u64, cmds: &[ActuatorCommand]) {
        if let Some(o) = self {
            o.on_commands_applied(now, cmds);
        }
    }
    fn loop_begin(&mut self, tick: Tick) {
        if let Some(o) = self {
            o.loop_begin(tick);
        }
    }
    fn loop_end(&mut self) {
        if let Some(o) = self {
            o.loop_end();
        }
    }
}

/// After a step: publish, report events and rejects, tell the observer.
///
/// # Errors
/// A sample cannot be sent.
pub(crate) fn finish_step<N: kestrel_nodes::graph::Node + ?Sized, O: Observer>(
    node: &mut N,
    ports: &mut ports::BusPorts,
    decl: &kestrel_nodes::graph::NodeDecl,
    now: u64,
    out: &mut Mailbox,
    obs: &mut O,
) -> anyhow::Result<()> {
    obs.before_publish(now, out);
    ports.publish(decl, out)?;
    let status = node.status();
    obs.after_step(now, out, status);
    if let Some(text) = node.status_text() {
        obs.on_status_text(text);
    }
    if let Some(reason) = node.take_reject() {
        obs.on_reject(reason, status);
    }
    while let Some(ev) = node.pop_event() {
        obs.on_event(now, &ev, node.status());
    }
    Ok(())
}
