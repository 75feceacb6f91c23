//! Deterministic in-process fault injection: silence a node (as if its
//! process died or froze) during a time window, drop IMU samples or poses, or
//! inject malformed poses at given ticks. Each fault is a decorator around a
//! [`Node`] ([`Silenced`], [`LoseOutput`], [`InjectPoses`]); the driver does
//! not know about faults. [`run_with_faults`] is the in-process driver over
//! the decorated nodes ([`crate::sim::run`] is it with [`Faults::none`]),
//! with every failsafe of [`crate::failsafe`] active, so tests exercise the
//! node logic the processes use.

use crate::driver::Graph;
use crate::failsafe::{AttitudeMode, TimedEvent, VisionState};
use crate::graph::{Mailbox, Node, NodeDecl, NodeStatus, Phase, Port};
use crate::sim::{SimError, SimObserver, SimResult, TickEvents};
use crate::tasks::{AttitudeTask, GuidanceTask, IoTask, VisionTask};
use crate::validate::{PoseGateParams, PoseRejectCounts, SetpointRejectCounts};
use crate::{AttitudeNode, GuidanceNode, IoBackend, IoSim, VisionSim};
use kestrel_bus::msg::{PoseSample, pose_validity};
use kestrel_config::StackConfig;

/// A simulated-time window `[from_s, until_s)`, s; `until_s = None`: to the end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultWindow {
    /// Start, s (inclusive).
    pub from_s: f64,
    /// End, s (exclusive); `None` = never ends.
    pub until_s: Option<f64>,
}

impl FaultWindow {
    /// From `from_s` to the end of the run.
    pub fn from(from_s: f64) -> Self {
        Self {
            from_s,
            until_s: None,
        }
    }

    /// `[from_s, until_s)`.
    pub fn between(from_s: f64, until_s: f64) -> Self {
        Self {
            from_s,
            until_s: Some(until_s),
        }
    }

    fn contains(&self, t_ns: u64) -> bool {
        let t = t_ns as f64 * 1e-9;
        t >= self.from_s && self.until_s.is_none_or(|u| t < u)
    }
}

fn active(w: &Option<FaultWindow>, t_ns: u64) -> bool {
    w.as_ref().is_some_and(|w| w.contains(t_ns))
}

/// A kind of malformed pose, built from the last real pose delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PoseFault {
    /// `valid = INVALID`.
    InvalidFlag,
    /// x = NaN.
    NonFinite,
    /// Beyond the pose gate's upper x bound.
    OutOfBounds,
    /// Capture stamp `max_future + 1 ms` after now.
    Future,
    /// Capture stamp `max_age + 1 ms` before now.
    TooOld,
    /// An exact copy of the last real pose.
    Duplicate,
    /// The last real pose's stamp minus 1 ns.
    OutOfOrder,
    /// Now-stamped, 3 × `max_jump_m` away in x.
    Jump,
}

impl PoseFault {
    /// All kinds, in a fixed order.
    pub const ALL: [PoseFault; 8] = [
        PoseFault::InvalidFlag,
        PoseFault::NonFinite,
        PoseFault::OutOfBounds,
        PoseFault::Future,
        PoseFault::TooOld,
        PoseFault::Duplicate,
        PoseFault::OutOfOrder,
        PoseFault::Jump,
    ];

    /// The malformed pose at node time `now_ns` from the last real pose `base`;
    /// `None` if it cannot be built yet (e.g. too early for `TooOld`).
    pub fn build(
        &self,
        base: &PoseSample,
        now_ns: u64,
        gate: &PoseGateParams,
    ) -> Option<PoseSample> {
        let mut p = *base;
        p.receive_ns = now_ns;
        p.header.stamp_ns = now_ns;
        match self {
            PoseFault::InvalidFlag => p.valid = pose_validity::INVALID,
            PoseFault::NonFinite => p.position_m[0] = f64::NAN,
            PoseFault::OutOfBounds => p.position_m[0] = gate.bounds_max_m[0] + 1.0,
            PoseFault::Future => p.header.stamp_ns = now_ns + gate.max_future_ns + 1_000_000,
            PoseFault::TooOld => {
                p.header.stamp_ns = now_ns.checked_sub(gate.max_age_ns + 1_000_000)?;
            }
            PoseFault::Duplicate => p = *base,
            PoseFault::OutOfOrder => p.header.stamp_ns = base.header.stamp_ns.checked_sub(1)?,
            PoseFault::Jump => p.position_m[0] += 3.0 * gate.max_jump_m,
        }
        Some(p)
    }
}

/// A malformed pose delivered to guidance at plant tick `tick`, before the
/// real pose of that tick (if any).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoseInjection {
    /// Plant tick.
    pub tick: u64,
    /// What to inject.
    pub fault: PoseFault,
}

/// Faults of one run; the default is no fault.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Guidance does nothing (no poses read, no setpoints) in this window.
    pub silence_guidance: Option<FaultWindow>,
    /// No pose reaches guidance in this window (the camera keeps capturing).
    pub silence_vision: Option<FaultWindow>,
    /// Attitude does nothing (no setpoints read, no commands) in this window.
    pub silence_attitude: Option<FaultWindow>,
    /// IMU samples are lost in this window (attitude still runs its watchdog).
    pub silence_imu: Option<FaultWindow>,
    /// Malformed poses, sorted by tick (see [`Faults::inject_every`]).
    pub pose_injections: Vec<PoseInjection>,
}

impl Faults {
    /// No fault.
    pub fn none() -> Self {
        Self::default()
    }

    /// Inject the kinds of `cycle` in turn every `every_ticks` ticks from
    /// `first_tick` up to (excluding) `end_tick`.
    pub fn inject_every(
        mut self,
        first_tick: u64,
        every_ticks: u64,
        end_tick: u64,
        cycle: &[PoseFault],
    ) -> Self {
        let step = every_ticks.max(1);
        let mut tick = first_tick;
        let mut i = 0;
        while tick < end_tick && !cycle.is_empty() {
            self.pose_injections.push(PoseInjection {
                tick,
                fault: cycle[i % cycle.len()],
            });
            i += 1;
            tick += step;
        }
        self.pose_injections.sort_by_key(|p| p.tick);
        self
    }
}

/// Everything a faulted run reports besides the [`SimResult`].
#[derive(Debug, Clone, PartialEq)]
pub struct FaultReport {
    /// Counts and final state (as [`crate::sim::run`]).
    pub sim: SimResult,
    /// Failsafe/validation events of all nodes, in order (at most 1024).
    pub events: Vec<TimedEvent>,
    /// Malformed poses actually injected, per kind (same layout as the gate's counters).
    pub injected: PoseRejectCounts,
    /// Guidance's pose-gate counters.
    pub pose_rejects: PoseRejectCounts,
    /// Guidance's setpoint-gate counters.
    pub setpoint_rejects: SetpointRejectCounts,
    /// Injected poses that the gate let through and produced a setpoint (must be 0).
    pub injected_reaching_law: u64,
    /// Attitude's failsafe mode at the end.
    pub attitude_mode: AttitudeMode,
    /// Guidance's vision state at the end.
    pub vision_state: VisionState,
    /// Failsafe activations: attitude, guidance, io.
    pub failsafe_events: [u64; 3],
    /// Ticks on which io applied its own safe output (command stale).
    pub io_safe_output_ticks: u64,
}

const MAX_EVENTS: usize = 1024;

fn bump(c: &mut PoseRejectCounts, f: PoseFault) {
    let x = match f {
        PoseFault::InvalidFlag => &mut c.invalid_flag,
        PoseFault::NonFinite => &mut c.non_finite,
        PoseFault::OutOfBounds => &mut c.out_of_bounds,
        PoseFault::Future => &mut c.future,
        PoseFault::TooOld => &mut c.too_old,
        PoseFault::Duplicate => &mut c.duplicate,
        PoseFault::OutOfOrder => &mut c.out_of_order,
        PoseFault::Jump => &mut c.jump,
    };
    *x += 1;
}

/// Decorator: the wrapped node does nothing (no inputs read, no outputs, no
/// watchdog) while `window` is active — as if its process died or froze.
#[derive(Debug)]
pub struct Silenced<N> {
    inner: N,
    window: Option<FaultWindow>,
}

impl<N: Node> Silenced<N> {
    /// `inner`, silent during `window` (`None`: never).
    pub fn new(inner: N, window: Option<FaultWindow>) -> Self {
        Self { inner, window }
    }
}

/// Decorator: the samples of `port` that the wrapped node publishes are lost
/// while `window` is active (the node itself keeps running).
#[derive(Debug)]
pub struct LoseOutput<N> {
    inner: N,
    port: Port,
    window: Option<FaultWindow>,
}

impl<N: Node> LoseOutput<N> {
    /// `inner`, losing its `port` outputs during `window`.
    pub fn new(inner: N, port: Port, window: Option<FaultWindow>) -> Self {
        Self {
            inner,
            port,
            window,
        }
    }
}

/// Decorator of guidance: delivers the malformed poses of
/// [`Faults::pose_injections`] at their ticks, each built from the last real
/// pose delivered before, ahead of that tick's real inputs.
#[derive(Debug)]
pub struct InjectPoses<'f, N> {
    inner: N,
    injections: &'f [PoseInjection],
    next: usize,
    step_ns: u64,
    gate: PoseGateParams,
    last_real: Option<PoseSample>,
    scratch: Box<Mailbox>,
    /// Malformed poses delivered, per kind.
    pub injected: PoseRejectCounts,
    /// Delivered malformed poses that produced a setpoint (must stay 0).
    pub reaching_law: u64,
}

impl<'f, N: Node> InjectPoses<'f, N> {
    /// `inner` (guidance) with `injections` (sorted by tick).
    pub fn new(
        inner: N,
        injections: &'f [PoseInjection],
        step_ns: u64,
        gate: PoseGateParams,
    ) -> Self {
        Self {
            inner,
            injections,
            next: 0,
            step_ns: step_ns.max(1),
            gate,
            last_real: None,
            scratch: Box::default(),
            injected: PoseRejectCounts::default(),
            reaching_law: 0,
        }
    }
}

macro_rules! forward_node {
    () => {
        fn decl(&self) -> NodeDecl {
            self.inner.decl()
        }
        fn excuse_stall(&mut self, start_ns: u64, end_ns: u64) {
            self.inner.excuse_stall(start_ns, end_ns)
        }
        fn pop_event(&mut self) -> Option<TimedEvent> {
            self.inner.pop_event()
        }
        fn take_reject(&mut self) -> Option<crate::graph::Reject> {
            self.inner.take_reject()
        }
        fn status(&self) -> NodeStatus {
            self.inner.status()
        }
        fn on_supervisor_lost(&mut self, t_ns: u64) {
            self.inner.on_supervisor_lost(t_ns)
        }
        fn finished(&self) -> bool {
            self.inner.finished()
        }
        fn fatal(&self) -> bool {
            self.inner.fatal()
        }
        fn status_text(&mut self) -> Option<&str> {
            self.inner.status_text()
        }
    };
}

impl<N: Node> Node for Silenced<N> {
    forward_node!();
    fn step(&mut self, phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        if !active(&self.window, t_ns) {
            self.inner.step(phase, t_ns, inbox, out);
        }
    }
}

impl<N: Node> Node for LoseOutput<N> {
    forward_node!();
    fn step(&mut self, phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        self.inner.step(phase, t_ns, inbox, out);
        if active(&self.window, t_ns) {
            match self.port {
                Port::Truth => out.truth.clear(),
                Port::Imu => out.imu.clear(),
                Port::Pose => out.pose.clear(),
                Port::AttitudeSetpoint => out.attitude_setpoint.clear(),
                Port::Command => out.command.clear(),
                Port::PositionRequest => out.position_request.clear(),
                Port::PositionApplied => out.position_applied.clear(),
                Port::LandRequest => out.land_request.clear(),
                Port::Status => out.status.clear(),
                Port::Gps => out.gps.clear(),
            }
        }
    }
}

impl<N: Node> Node for InjectPoses<'_, N> {
    forward_node!();
    fn step(&mut self, phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        let k = t_ns / self.step_ns;
        while self.next < self.injections.len() && self.injections[self.next].tick < k {
            self.next += 1;
        }
        self.scratch.clear();
        while self.next < self.injections.len() && self.injections[self.next].tick == k {
            let fault = self.injections[self.next].fault;
            self.next += 1;
            if let Some(bad) = self
                .last_real
                .and_then(|b| fault.build(&b, t_ns, &self.gate))
            {
                bump(&mut self.injected, fault);
                self.scratch.pose.push(bad);
            }
        }
        if !self.scratch.pose.is_empty() {
            let before = out.attitude_setpoint.len();
            self.inner.step(phase, t_ns, &self.scratch, out);
            self.reaching_law += (out.attitude_setpoint.len() - before) as u64;
        }
        if let Some(p) = inbox.pose.last() {
            self.last_real = Some(*p);
        }
        self.inner.step(phase, t_ns, inbox, out);
    }
}

/// Collects the events a run shows (at most [`MAX_EVENTS`]) and forwards everything.
struct Collect<'a, O: ?Sized> {
    inner: &'a mut O,
    events: Vec<TimedEvent>,
}

impl<O: SimObserver + ?Sized> SimObserver for Collect<'_, O> {
    fn on_tick(&mut self, events: &TickEvents<'_>) {
        self.inner.on_tick(events);
    }
    fn on_event(&mut self, e: &TimedEvent) {
        self.inner.on_event(e);
        if self.events.len() < MAX_EVENTS {
            self.events.push(*e);
        }
    }
}

/// Run the scenario of `cfg` (validated first) with `faults`, showing every
/// tick to `observer` and every failsafe event to [`SimObserver::on_event`].
///
/// The nodes of [`crate::tasks`] run under the in-process driver
/// ([`crate::driver::Graph`], the tick order of [`crate::graph::TICK_ORDER`])
/// with every failsafe active; the faults are decorators around them
/// ([`Silenced`], [`LoseOutput`], [`InjectPoses`]), so with [`Faults::none`]
/// this is exactly `kestrel sim`, and the lockstep processes (same nodes,
/// same order) are byte-identical to it.
///
/// # Errors
/// [`SimError`] if the configuration or a parameter is invalid.
pub fn run_with_faults<O: SimObserver + ?Sized>(
    cfg: &StackConfig,
    faults: &Faults,
    observer: &mut O,
) -> Result<FaultReport, SimError> {
    cfg.validate()?;
    let plant_params = cfg.plant_params();
    let step_hz = plant_params.step_hz;
    let step_ns = cfg.step_ns();
    let mut io = IoTask::new(
        IoSim::new(plant_params, cfg.initial_state(), cfg.imu_params())?,
        cfg,
    );
    let mut vision = VisionTask::new(VisionSim::new(cfg.camera_params(), step_hz)?, step_ns);
    let mut guidance = GuidanceTask::new(GuidanceNode::from_config(cfg)?, cfg);
    let mut attitude = AttitudeTask::new(AttitudeNode::from_config(cfg)?, cfg);
    let n = cfg.duration_ticks();
    let mut collect = Collect {
        inner: observer,
        events: Vec::with_capacity(MAX_EVENTS),
    };
    let (counts, injected, reaching_law) = {
        let mut io_n = LoseOutput::new(&mut io, Port::Imu, faults.silence_imu);
        let mut vision_n = LoseOutput::new(&mut vision, Port::Pose, faults.silence_vision);
        let mut guidance_n = Silenced::new(
            InjectPoses::new(
                &mut guidance,
                &faults.pose_injections,
                step_ns,
                PoseGateParams::from_config(cfg),
            ),
            faults.silence_guidance,
        );
        let mut attitude_n = Silenced::new(&mut attitude, faults.silence_attitude);
        let counts = {
            let mut graph = Graph::new(&mut io_n, &mut vision_n, &mut guidance_n, &mut attitude_n)
                .map_err(SimError::Graph)?;
            graph.run(n, step_ns, &mut collect)?
        };
        let inj = &guidance_n.inner;
        (counts, inj.injected, inj.reaching_law)
    };
    let final_truth = io.backend_mut().sense().0;
    let sim = SimResult {
        ticks: n,
        duration_s: n as f64 * step_ns as f64 * 1e-9,
        final_truth,
        imu_samples: counts.imu_samples,
        poses: counts.poses,
        setpoints: counts.setpoints,
        pose_dropouts: vision.source().dropouts(),
    };
    let g = guidance.node();
    let a = attitude.node();
    Ok(FaultReport {
        sim,
        events: collect.events,
        injected,
        pose_rejects: *g.pose_rejects(),
        setpoint_rejects: *g.setpoint_rejects(),
        injected_reaching_law: reaching_law,
        attitude_mode: a.failsafe_mode(),
        vision_state: g.vision_state(),
        failsafe_events: [
            a.failsafe_events(),
            g.failsafe_events(),
            io.failsafe_events(),
        ],
        io_safe_output_ticks: io.safe_output_ticks(),
    })
}

/// Decorator of a pose source (the `[faults] malformed_pose_every_n` test
/// hook of the real processes): after every `every_n`-th real pose the node
/// publishes, one malformed pose built from it by [`PoseFault::build`] (the
/// kinds of [`PoseFault::ALL`] in turn) follows. Each is built so that
/// guidance's pose gate must reject it, so the flight is identical to one
/// without injection (lockstep: byte-identical to `kestrel sim`) and guidance
/// counts each rejection. `every_n = 0`: off (the node is unchanged).
#[derive(Debug)]
pub struct InjectAfterPoses<N> {
    inner: N,
    every_n: u64,
    real: u64,
    next_kind: usize,
    gate: PoseGateParams,
    /// Malformed poses published so far.
    pub injected: u64,
}

impl<N: Node> InjectAfterPoses<N> {
    /// `inner` with the `[faults]` and `[pose_gate]` of `cfg`.
    pub fn from_config(inner: N, cfg: &StackConfig) -> Self {
        Self {
            inner,
            every_n: cfg.faults.malformed_pose_every_n,
            real: 0,
            next_kind: 0,
            gate: PoseGateParams::from_config(cfg),
            injected: 0,
        }
    }
}

impl<N: Node> Node for InjectAfterPoses<N> {
    forward_node!();
    /// Malformed poses only follow real ones: the inner node's schedule holds.
    fn next_input_due_ns(&self) -> Option<u64> {
        self.inner.next_input_due_ns()
    }
    fn step(&mut self, phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        let before = out.pose.len();
        self.inner.step(phase, t_ns, inbox, out);
        if self.every_n == 0 || out.pose.len() == before {
            return;
        }
        // Each real pose, then its malformed follower when one is due.
        let produced = out.pose;
        out.pose.clear();
        for (i, p) in produced.as_slice().iter().enumerate() {
            out.pose.push(*p);
            if i < before {
                continue;
            }
            self.real += 1;
            if self.real.is_multiple_of(self.every_n) {
                let kind = PoseFault::ALL[self.next_kind % PoseFault::ALL.len()];
                self.next_kind += 1;
                if let Some(bad) = kind.build(p, p.receive_ns, &self.gate) {
                    self.injected += 1;
                    out.pose.push(bad);
                }
            }
        }
    }
}
