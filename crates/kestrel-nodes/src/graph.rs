//! The task graph as data: which node reads which topic (every sample or
//! the latest), what it publishes, what triggers it, and **the tick order**
//! that every driver follows.
//!
//! A node ([`Node`]) is one `step` that turns the samples of its inputs at
//! node time t into outputs (and queued events). It never waits, reads a
//! clock or touches a transport: a *driver* does that. Three drivers run the
//! same nodes:
//!
//! | driver | where | trigger of a step | time |
//! |---|---|---|---|
//! | in-process ([`crate::driver`]) | `kestrel sim`, fault runs | the stage's turn in [`TICK_ORDER`] | plant tick k · step |
//! | lockstep (crate `kestrel`, `driver::lockstep`) | one process per node | the previous stage's tick marker ([`Stage::marker`]) | plant tick k · step |
//! | realtime (crate `kestrel`, `driver::realtime`) | one process per node | [`Trigger`]: a sample, a period or the plant clock | `CLOCK_MONOTONIC` |
//!
//! Inputs and outputs travel in a [`Mailbox`]: one fixed-capacity batch per
//! [`Port`], filled by the driver according to each input's [`Need`]
//! (every sample since the node last ran, or only the newest). Nothing in a
//! step allocates.

use crate::failsafe::TimedEvent;
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, GpsFix, ImuSample, PlantTruth, PoseSample, PositionSetpoint,
    ProcessStatus,
};

/// A topic of the task graph (one bus topic each in the multi-process drivers).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Port {
    /// `PlantTruth`: the state at t_k (io, every plant tick).
    Truth,
    /// `ImuSample` (io, at the IMU rate).
    Imu,
    /// `PoseSample` (vision, at the camera rate).
    Pose,
    /// `AttitudeSetpoint` (guidance).
    AttitudeSetpoint,
    /// `ActuatorCommand` (attitude).
    Command,
    /// `PositionSetpoint` requests (operator: `kestrel goto`, telemetry).
    PositionRequest,
    /// `PositionSetpoint` applied by guidance (its echo, topic suffix `applied`).
    PositionApplied,
    /// Operator LAND requests (`PositionSetpoint`, topic suffix
    /// [`crate::guidance::LAND_REQUEST_TOPIC`]).
    LandRequest,
    /// `ProcessStatus` of every process (read by telemetry; each process
    /// publishes its own through its status reporter, not as a node output).
    Status,
    /// `GpsFix` (io, when its backend has a GNSS source; logged, read by no node).
    Gps,
}

/// How many samples of an input a step needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Every sample published since the node last ran, oldest first.
    Every,
    /// Only the newest one (older ones are superseded).
    Latest,
}

/// One input of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputDecl {
    /// The topic.
    pub port: Port,
    /// Every sample or the newest.
    pub need: Need,
    /// Samples that may queue between two steps (subscriber buffer), ≤ the
    /// port's [`Mailbox`] capacity.
    pub queue: usize,
}

/// What starts a step of a node in the realtime driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trigger {
    /// The plant clock: the node owns time (io). In lockstep it starts each tick.
    PlantTick,
    /// Every arrival on this port (with a timeout of the node's period, so
    /// watchdogs run when nothing arrives).
    Sample(Port),
    /// The node's own fixed period ([`NodeDecl::period_ns`]).
    Period,
    /// A fixed period on wall-clock time in either timing mode, sleeping
    /// (never spinning, whatever the wait strategy) between steps: a network
    /// edge that owns a socket (telemetry, the MAVLink pose ingest). Not a
    /// stage of [`TICK_ORDER`]; only the realtime driver runs it.
    Wall,
}

/// The nodes of the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NodeId {
    /// Plant simulator or hardware driver.
    Io,
    /// Pose source.
    Vision,
    /// Position law (16)–(19).
    Guidance,
    /// Attitude law (31), (37), (41) + mixer.
    Attitude,
    /// The MAVLink ground-station link (outside the tick order: it only
    /// listens to the flight topics and publishes operator requests).
    Telemetry,
}

impl NodeId {
    /// Process / bus node name.
    pub fn name(self) -> &'static str {
        match self {
            NodeId::Io => "io",
            NodeId::Vision => "vision",
            NodeId::Guidance => "guidance",
            NodeId::Attitude => "attitude",
            NodeId::Telemetry => "telemetry",
        }
    }

    /// Index 0..5 (for per-node arrays; the four flight nodes of
    /// [`TICK_ORDER`] are 0..4).
    pub fn index(self) -> usize {
        match self {
            NodeId::Io => 0,
            NodeId::Vision => 1,
            NodeId::Guidance => 2,
            NodeId::Attitude => 3,
            NodeId::Telemetry => 4,
        }
    }
}

/// Part of a node's work within one tick. Only the tick owner (io) has two:
/// it senses at the start of the tick and acts at its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// io: sensors at t_k (`PlantTruth`, `ImuSample`).
    Sense,
    /// The one step of an ordinary node.
    Step,
    /// io: apply the newest command (or the watchdog's safe output) and
    /// integrate from t_k to t_{k+1}.
    Act,
}

/// One entry of the tick order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stage {
    /// Whose turn.
    pub node: NodeId,
    /// Which part of its work.
    pub phase: Phase,
}

/// **The tick order** of `docs/architecture.md`, declared once. At tick k:
/// io senses; vision; guidance; attitude; io acts and steps the plant. The
/// in-process driver calls the stages in this order; the lockstep driver
/// hands each tick from one stage to the next in this order.
pub const TICK_ORDER: [Stage; 5] = [
    Stage {
        node: NodeId::Io,
        phase: Phase::Sense,
    },
    Stage {
        node: NodeId::Vision,
        phase: Phase::Step,
    },
    Stage {
        node: NodeId::Guidance,
        phase: Phase::Step,
    },
    Stage {
        node: NodeId::Attitude,
        phase: Phase::Step,
    },
    Stage {
        node: NodeId::Io,
        phase: Phase::Act,
    },
];

/// How a stage learns, in lockstep, that its predecessor finished tick k.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    /// The first stage: it owns the tick (io senses when the previous tick is done).
    Owner,
    /// The predecessor is the owner's sensing: its `PlantTruth` of tick k marks it.
    Truth,
    /// The predecessor node's `LockstepAck` of tick k (topic `lockstep_ack/<node>`).
    Ack(NodeId),
}

impl Stage {
    /// The stages of `node` in [`TICK_ORDER`], in order.
    pub fn of(node: NodeId) -> impl Iterator<Item = (usize, Stage)> {
        TICK_ORDER
            .into_iter()
            .enumerate()
            .filter(move |(_, s)| s.node == node)
    }

    /// What marks, in lockstep, that the stage before `index` in
    /// [`TICK_ORDER`] finished the tick.
    pub fn marker(index: usize) -> Marker {
        match index.checked_sub(1).map(|i| TICK_ORDER[i]) {
            None => Marker::Owner,
            Some(Stage {
                node: NodeId::Io,
                phase: Phase::Sense,
            }) => Marker::Truth,
            Some(prev) => Marker::Ack(prev.node),
        }
    }

    /// Whether a stage's node acknowledges each tick (every stage whose
    /// successor waits on an [`Marker::Ack`] of it).
    pub fn acks(node: NodeId) -> bool {
        (1..TICK_ORDER.len()).any(|i| Stage::marker(i) == Marker::Ack(node))
    }
}

/// A node's declaration: inputs, outputs, trigger, period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeDecl {
    /// Which node.
    pub id: NodeId,
    /// Inputs, read by the driver before each step.
    pub inputs: &'static [InputDecl],
    /// Outputs, published by the driver after each step in this order.
    pub outputs: &'static [Port],
    /// Realtime trigger.
    pub trigger: Trigger,
    /// The node's period in plant ticks (guidance period, IMU period, …):
    /// in the tick-driven drivers [`Mailbox::periodic`] is set on ticks
    /// that are multiples of it.
    pub period_ticks: u64,
    /// The node's period, ns (realtime: wait timeout / pacing / stall detection).
    pub period_ns: u64,
    /// The output counted as the node's achieved rate (status).
    pub rate_port: Port,
    /// In the tick-driven drivers, a step on a tick that is not on the
    /// node's period ([`Mailbox::periodic`] false) and brings none of its
    /// declared inputs does nothing: no output, no change of state. The
    /// lockstep driver then skips the node's hand-over at such ticks
    /// ([`kestrel_bus::msg::ack_flags::NEXT_IDLE`]; the flight stays
    /// byte-identical to the in-process driver, which still calls it).
    /// Inputs from outside the tick order (operator requests) are taken at
    /// the node's next due tick.
    pub idle_without_input: bool,
}

/// A fixed-capacity batch of samples (no allocation): a `Vec` that never grows.
#[derive(Debug, Clone, Copy)]
pub struct Batch<T: Copy + Default, const N: usize> {
    buf: [T; N],
    len: usize,
    dropped: u64,
}

impl<T: Copy + Default, const N: usize> Default for Batch<T, N> {
    fn default() -> Self {
        Self {
            buf: [T::default(); N],
            len: 0,
            dropped: 0,
        }
    }
}

impl<T: Copy + Default, const N: usize> Batch<T, N> {
    /// Capacity.
    pub const CAPACITY: usize = N;

    /// Append `v`; when full the sample is dropped and counted ([`Batch::dropped`]).
    #[inline]
    pub fn push(&mut self, v: T) {
        if self.len < N {
            self.buf[self.len] = v;
            self.len += 1;
        } else {
            self.dropped += 1;
        }
    }

    /// Keep only `v` (the newest).
    #[inline]
    pub fn set_latest(&mut self, v: T) {
        self.buf[0] = v;
        self.len = 1;
    }

    /// Empty the batch (capacity and drop count kept).
    #[inline]
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// The samples, oldest first.
    #[inline]
    pub fn as_slice(&self) -> &[T] {
        &self.buf[..self.len]
    }

    /// The samples, mutable (e.g. to re-stamp before publishing).
    #[inline]
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.buf[..self.len]
    }

    /// The newest sample.
    #[inline]
    pub fn last(&self) -> Option<&T> {
        self.as_slice().last()
    }

    /// Number of samples.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// No samples.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Samples dropped because the batch was full, since creation.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Copy `other` in after the samples held (Every), or keep only its
    /// newest (Latest).
    #[inline]
    pub fn extend_from(&mut self, other: &[T], need: Need) {
        match need {
            Need::Every => {
                for v in other {
                    self.push(*v);
                }
            }
            Need::Latest => {
                if let Some(v) = other.last() {
                    self.set_latest(*v);
                }
            }
        }
    }
}

/// Capacity of [`Mailbox::truth`] (a realtime vision may find this many queued).
pub const TRUTH_CAPACITY: usize = 128;
/// Capacity of the other ports of a [`Mailbox`].
pub const PORT_CAPACITY: usize = 64;
/// Capacity of the operator setpoint ports.
pub const REQUEST_CAPACITY: usize = 8;
/// Capacity of [`Mailbox::status`].
pub const STATUS_CAPACITY: usize = 32;

/// The samples of every port for one step: the driver fills a node's inbox
/// with its declared inputs and publishes its declared outputs from its
/// outbox. Fixed capacity, reused every step.
#[derive(Debug, Clone, Default)]
pub struct Mailbox {
    /// `PlantTruth`.
    pub truth: Batch<PlantTruth, TRUTH_CAPACITY>,
    /// `ImuSample`.
    pub imu: Batch<ImuSample, PORT_CAPACITY>,
    /// `PoseSample`.
    pub pose: Batch<PoseSample, PORT_CAPACITY>,
    /// `AttitudeSetpoint`.
    pub attitude_setpoint: Batch<AttitudeSetpoint, PORT_CAPACITY>,
    /// `ActuatorCommand`.
    pub command: Batch<ActuatorCommand, PORT_CAPACITY>,
    /// Operator `PositionSetpoint` requests.
    pub position_request: Batch<PositionSetpoint, REQUEST_CAPACITY>,
    /// `PositionSetpoint`s applied by guidance.
    pub position_applied: Batch<PositionSetpoint, REQUEST_CAPACITY>,
    /// Operator LAND requests.
    pub land_request: Batch<PositionSetpoint, REQUEST_CAPACITY>,
    /// `ProcessStatus` of the processes.
    pub status: Batch<ProcessStatus, STATUS_CAPACITY>,
    /// `GpsFix`es.
    pub gps: Batch<GpsFix, REQUEST_CAPACITY>,
    /// This step falls on the node's period ([`NodeDecl::period_ticks`];
    /// realtime: every wake). Guidance runs its fixed-rate law and its
    /// vision-loss check only on periodic steps.
    pub periodic: bool,
}

impl Mailbox {
    /// Empty every port.
    pub fn clear(&mut self) {
        self.truth.clear();
        self.imu.clear();
        self.pose.clear();
        self.attitude_setpoint.clear();
        self.command.clear();
        self.position_request.clear();
        self.position_applied.clear();
        self.land_request.clear();
        self.status.clear();
        self.gps.clear();
        self.periodic = false;
    }

    /// Number of samples on `port`.
    pub fn count(&self, port: Port) -> usize {
        match port {
            Port::Truth => self.truth.len(),
            Port::Imu => self.imu.len(),
            Port::Pose => self.pose.len(),
            Port::AttitudeSetpoint => self.attitude_setpoint.len(),
            Port::Command => self.command.len(),
            Port::PositionRequest => self.position_request.len(),
            Port::PositionApplied => self.position_applied.len(),
            Port::LandRequest => self.land_request.len(),
            Port::Status => self.status.len(),
            Port::Gps => self.gps.len(),
        }
    }

    /// Copy the samples of `port` from `from` according to `need` (appended
    /// for Every, replacing for Latest).
    pub fn take_from(&mut self, from: &Mailbox, port: Port, need: Need) {
        match port {
            Port::Truth => self.truth.extend_from(from.truth.as_slice(), need),
            Port::Imu => self.imu.extend_from(from.imu.as_slice(), need),
            Port::Pose => self.pose.extend_from(from.pose.as_slice(), need),
            Port::AttitudeSetpoint => self
                .attitude_setpoint
                .extend_from(from.attitude_setpoint.as_slice(), need),
            Port::Command => self.command.extend_from(from.command.as_slice(), need),
            Port::PositionRequest => self
                .position_request
                .extend_from(from.position_request.as_slice(), need),
            Port::PositionApplied => self
                .position_applied
                .extend_from(from.position_applied.as_slice(), need),
            Port::LandRequest => self
                .land_request
                .extend_from(from.land_request.as_slice(), need),
            Port::Status => self.status.extend_from(from.status.as_slice(), need),
            Port::Gps => self.gps.extend_from(from.gps.as_slice(), need),
        }
    }
}

/// Why a node refused an input (for the log line).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// A gate's reason text.
    Text(&'static str),
    /// An operator LAND request was refused.
    Land(crate::guidance::LandRefusal),
}

impl std::fmt::Display for Reject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Reject::Text(t) => f.write_str(t),
            Reject::Land(r) => write!(f, "{r}"),
        }
    }
}

/// A node's counters for the status a driver reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeStatus {
    /// Current mode (`kestrel_bus::msg::mode`), `None` while starting.
    pub mode: Option<u32>,
    /// Rejected inputs so far.
    pub rejected: u64,
    /// Failsafe activations so far.
    pub failsafe_events: u64,
    /// Events of the node's achieved rate counted by the node itself (e.g.
    /// accepted operator commands); `None`: the driver counts the regular
    /// outputs on [`NodeDecl::rate_port`].
    pub rate_events: Option<u64>,
    /// Missed input samples counted by the node (e.g. pose gaps of a network
    /// source); `None`: the driver's count (queue overflows, missed periods).
    pub missed: Option<u64>,
    /// Worst input latency measured by the node, ns; `None`: the driver's
    /// figure from the outputs' source stamps.
    pub worst_latency_ns: Option<u64>,
}

/// A node of the task graph: one `step` from inputs at time t to outputs.
///
/// Contract for every driver: before a step the driver fills `inbox` with
/// the node's declared inputs (and nothing else) and sets
/// [`Mailbox::periodic`]; the node pushes its outputs into `out` (cleared by
/// the driver); after the step the driver publishes `out`'s declared outputs
/// and drains [`Node::pop_event`]. A step must not allocate, block, log or
/// read a clock: `t_ns` is the node time (plant time in the tick-driven
/// drivers, `CLOCK_MONOTONIC` in realtime).
pub trait Node {
    /// The declaration (inputs, outputs, trigger, period).
    fn decl(&self) -> NodeDecl;

    /// One step of `phase` at node time `t_ns`.
    fn step(&mut self, phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox);

    /// The node did not run from `start_ns` to `end_ns` (a stall of its own
    /// process): its watchdogs do not count that time. Default: nothing.
    fn excuse_stall(&mut self, _start_ns: u64, _end_ns: u64) {}

    /// The next queued failsafe/validation event, oldest first.
    fn pop_event(&mut self) -> Option<TimedEvent> {
        None
    }

    /// The reason of the newest rejected input since the last call, for the
    /// log (counted in [`NodeStatus::rejected`] in any case).
    fn take_reject(&mut self) -> Option<Reject> {
        None
    }

    /// Counters for the status.
    fn status(&self) -> NodeStatus {
        NodeStatus::default()
    }

    /// The supervisor (launcher) is gone at node time `t_ns`: bring the
    /// vehicle to a safe end (guidance: LAND). Default: nothing.
    fn on_supervisor_lost(&mut self, _t_ns: u64) {}

    /// Unsupervised, the node has nothing left to do (attitude: disarmed;
    /// guidance: touched down; io: motors disarmed). Default: `false`.
    fn finished(&self) -> bool {
        false
    }

    /// The node cannot go on (io: a fatal backend fault; the motors were
    /// given the disarmed output). Drivers end the run with an error.
    /// Default: `false`.
    fn fatal(&self) -> bool {
        false
    }

    /// A new status text for the process's `last_error` since the last
    /// call (formatted by the node, rarely: not on a fast loop's path).
    /// Default: none.
    fn status_text(&mut self) -> Option<&str> {
        None
    }

    /// The stamp (node time, ns) of the next trigger sample this node has to
    /// see as it lands; samples stamped before it change nothing until then
    /// and may be taken together with it. The realtime driver sleeps until
    /// then instead of waking for each sample (vision: the camera's next
    /// capture or publication, not every 1 kHz truth). Default `None`: each
    /// sample as it lands.
    fn next_input_due_ns(&self) -> Option<u64> {
        None
    }
}

impl<N: Node + ?Sized> Node for &mut N {
    fn decl(&self) -> NodeDecl {
        (**self).decl()
    }
    fn step(&mut self, phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        (**self).step(phase, t_ns, inbox, out)
    }
    fn excuse_stall(&mut self, start_ns: u64, end_ns: u64) {
        (**self).excuse_stall(start_ns, end_ns)
    }
    fn pop_event(&mut self) -> Option<TimedEvent> {
        (**self).pop_event()
    }
    fn take_reject(&mut self) -> Option<Reject> {
        (**self).take_reject()
    }
    fn status(&self) -> NodeStatus {
        (**self).status()
    }
    fn on_supervisor_lost(&mut self, t_ns: u64) {
        (**self).on_supervisor_lost(t_ns)
    }
    fn finished(&self) -> bool {
        (**self).finished()
    }
    fn fatal(&self) -> bool {
        (**self).fatal()
    }
    fn status_text(&mut self) -> Option<&str> {
        (**self).status_text()
    }
    fn next_input_due_ns(&self) -> Option<u64> {
        (**self).next_input_due_ns()
    }
}
