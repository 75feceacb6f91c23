//! The four nodes of the task graph as [`Node`]s: each wraps the step logic
//! of its module (io backend, pose source, [`GuidanceNode`], [`AttitudeNode`])
//! and declares its ports. Drivers only see [`Node`].

use crate::failsafe::{CommandWatchdog, TimedEvent};
use crate::graph::{
    InputDecl, Mailbox, Need, Node, NodeDecl, NodeId, NodeStatus, Phase, Port, Reject, Trigger,
};
use crate::validate::PoseReject;
use crate::{AttitudeNode, GuidanceNode, IoBackend, PoseSource};
use kestrel_bus::msg::{Header, PositionSetpoint, mode};
use kestrel_config::{GuidanceTrigger, StackConfig};

/// io: senses at the start of a tick, applies the newest command (or its
/// watchdog's safe output) and steps the backend at its end.
#[derive(Debug)]
pub struct IoTask<B> {
    backend: B,
    watchdog: CommandWatchdog,
    step_ns: u64,
    safe_output_ticks: u64,
    armed: bool,
    /// A fatal backend fault ended the flight: motors disarmed for good.
    backend_lost: bool,
    backend_events: crate::failsafe::EventQueue,
}

const IO_INPUTS: &[InputDecl] = &[InputDecl {
    port: Port::Command,
    need: Need::Every,
    queue: 64,
}];

impl<B: IoBackend> IoTask<B> {
    /// io over `backend` with the command watchdog of `cfg`.
    pub fn new(backend: B, cfg: &StackConfig) -> Self {
        Self {
            backend,
            watchdog: CommandWatchdog::from_config(cfg),
            step_ns: cfg.step_ns(),
            safe_output_ticks: 0,
            armed: false,
            backend_lost: false,
            backend_events: crate::failsafe::EventQueue::default(),
        }
    }

    /// The backend (read only).
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// The backend, e.g. to apply an arming command before the first tick.
    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    /// The command watchdog (e.g. to note the arming command at t = 0).
    pub fn watchdog_mut(&mut self) -> &mut CommandWatchdog {
        &mut self.watchdog
    }

    /// Ticks on which the watchdog's safe output was applied.
    pub fn safe_output_ticks(&self) -> u64 {
        self.safe_output_ticks
    }

    /// Failsafe activations of the watchdog.
    pub fn failsafe_events(&self) -> u64 {
        self.watchdog.failsafe_events()
    }
}

impl<B: IoBackend> Node for IoTask<B> {
    fn decl(&self) -> NodeDecl {
        NodeDecl {
            id: NodeId::Io,
            inputs: IO_INPUTS,
            outputs: &[Port::Imu, Port::Truth, Port::Gps],
            trigger: Trigger::PlantTick,
            period_ticks: 1,
            period_ns: self.step_ns,
            rate_port: Port::Truth,
            idle_without_input: false,
        }
    }

    fn step(&mut self, phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        match phase {
            Phase::Sense => {
                let (truth, imu) = self.backend.sense();
                if let Some(s) = imu {
                    out.imu.push(s);
                }
                out.truth.push(truth);
                if let Some(mut fix) = self.backend.gps() {
                    fix.header.stamp_ns = t_ns;
                    out.gps.push(fix);
                }
                while let Some(fault) = self.backend.fault() {
                    self.backend_events
                        .push(t_ns, crate::failsafe::FailsafeEvent::Backend(fault));
                    self.backend_lost |= fault.fatal;
                }
            }
            Phase::Act if self.backend_lost => {
                self.backend
                    .apply(&kestrel_bus::msg::ActuatorCommand::default());
                self.armed = false;
                self.backend.step();
            }
            Phase::Act => {
                let cmds = inbox.command.as_slice();
                for c in cmds {
                    self.backend.apply(c);
                    self.armed = c.armed != 0;
                }
                if !cmds.is_empty() {
                    self.watchdog.on_command(t_ns);
                } else if let Some(safe) = self.watchdog.poll(t_ns) {
                    self.backend.apply(&safe);
                    self.safe_output_ticks += 1;
                }
                self.backend.step();
            }
            Phase::Step => {}
        }
    }

    /// io's watchdog counts plant time: a stall of io itself (`end − start`
    /// ns of ticks integrated late) does not age the last command.
    fn excuse_stall(&mut self, start_ns: u64, end_ns: u64) {
        self.watchdog.excuse_stall(end_ns.saturating_sub(start_ns));
    }

    fn pop_event(&mut self) -> Option<TimedEvent> {
        self.backend_events
            .pop()
            .or_else(|| self.watchdog.pop_event())
    }

    /// Unsupervised, io is done once the motors are disarmed (the newest
    /// command disarmed, or attitude gone and the safe output applied); with
    /// a fatal backend fault it is done at once, supervised or not.
    fn finished(&self) -> bool {
        self.backend_lost || !self.armed || self.watchdog.is_stale()
    }

    fn fatal(&self) -> bool {
        self.backend_lost
    }

    fn status(&self) -> NodeStatus {
        NodeStatus {
            mode: Some(self.watchdog.bus_mode()),
            rejected: 0,
            failsafe_events: self.watchdog.failsafe_events() + self.backend_events.activations(),
            ..NodeStatus::default()
        }
    }
}

/// vision: feeds every `PlantTruth` to a [`PoseSource`] on the camera's own
/// time line and publishes the poses that become visible.
///
/// The camera's tick 0 is the first truth it sees (in the tick-driven
/// drivers that is t = 0, so its time line is the plant's; in realtime the
/// vehicle may still be on the stand): each truth is presented to the source
/// at `(stamp − first) / step` ticks, a truth that is not newer on that line
/// is skipped, and the poses' stamps are mapped back by adding `first`.
#[derive(Debug)]
pub struct VisionTask<S> {
    source: S,
    step_ns: u64,
    first_ns: Option<u64>,
    last_tick: Option<u64>,
    poses: u64,
}

/// vision's wait timeout in realtime (no watchdog depends on it), ns.
pub const VISION_IDLE_NS: u64 = 100_000_000;
/// The most truths vision lets queue before it wakes (half its queue), ticks.
pub const VISION_MAX_BATCH_TICKS: u64 = 64;

const VISION_INPUTS: &[InputDecl] = &[InputDecl {
    port: Port::Truth,
    need: Need::Every,
    queue: 128,
}];

impl<S: PoseSource> VisionTask<S> {
    /// vision over `source` on a plant of `step_ns`.
    pub fn new(source: S, step_ns: u64) -> Self {
        Self {
            source,
            step_ns: step_ns.max(1),
            first_ns: None,
            last_tick: None,
            poses: 0,
        }
    }

    /// The pose source (read only).
    pub fn source(&self) -> &S {
        &self.source
    }
}

impl<S: PoseSource> Node for VisionTask<S> {
    fn decl(&self) -> NodeDecl {
        NodeDecl {
            id: NodeId::Vision,
            inputs: VISION_INPUTS,
            outputs: &[Port::Pose],
            trigger: Trigger::Sample(Port::Truth),
            period_ticks: 1,
            period_ns: VISION_IDLE_NS,
            rate_port: Port::Pose,
            idle_without_input: false,
        }
    }

    /// The truth of the source's next due tick (capture or publication), at
    /// most [`VISION_MAX_BATCH_TICKS`] ahead; `None` before the first truth.
    fn next_input_due_ns(&self) -> Option<u64> {
        let (first, last) = (self.first_ns?, self.last_tick?);
        let from = last.saturating_add(1);
        let due = self
            .source
            .next_due_tick(from)?
            .min(from.saturating_add(VISION_MAX_BATCH_TICKS));
        Some(first.saturating_add(due.saturating_mul(self.step_ns)))
    }

    fn step(&mut self, _phase: Phase, _t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        for t in inbox.truth.as_slice() {
            let first = *self.first_ns.get_or_insert(t.header.stamp_ns);
            let tick = t.header.stamp_ns.saturating_sub(first) / self.step_ns;
            if self.last_tick.is_some_and(|l| tick <= l) {
                continue; // not newer on the camera's time line
            }
            self.last_tick = Some(tick);
            let mut local = *t;
            local.header.stamp_ns = tick * self.step_ns;
            if let Some(mut p) = self.source.on_truth(&local) {
                p.header.stamp_ns += first;
                p.header.source_stamp_ns += first;
                p.receive_ns += first;
                out.pose.push(p);
                self.poses += 1;
            }
        }
    }

    fn status(&self) -> NodeStatus {
        NodeStatus {
            mode: (self.poses > 0).then_some(mode::NORMAL),
            ..NodeStatus::default()
        }
    }
}

/// guidance: operator setpoints, then every pose through the gate into the
/// position law (trigger `pose`), the fixed-rate law on periodic steps
/// (trigger `fixed_rate`), and — on a periodic step that published nothing —
/// the vision-loss check (hold, then LAND).
#[derive(Debug)]
pub struct GuidanceTask {
    node: GuidanceNode,
    fixed_rate: bool,
    period_ticks: u64,
    period_ns: u64,
    last_reject: Option<Reject>,
    land_refused: Option<crate::guidance::LandRefusal>,
}

const GUIDANCE_INPUTS: &[InputDecl] = &[
    InputDecl {
        port: Port::PositionRequest,
        need: Need::Every,
        queue: 8,
    },
    InputDecl {
        port: Port::LandRequest,
        need: Need::Every,
        queue: 8,
    },
    InputDecl {
        port: Port::Pose,
        need: Need::Every,
        queue: 32,
    },
];

impl GuidanceTask {
    /// guidance of `cfg` around `node`.
    pub fn new(node: GuidanceNode, cfg: &StackConfig) -> Self {
        let (fixed_rate, period_ticks, period_ns) = Self::params(cfg);
        Self {
            node,
            fixed_rate,
            period_ticks,
            period_ns,
            last_reject: None,
            land_refused: None,
        }
    }

    /// (fixed-rate trigger, period in ticks, period in ns) of `cfg`.
    fn params(cfg: &StackConfig) -> (bool, u64, u64) {
        (
            cfg.guidance.trigger == GuidanceTrigger::FixedRate,
            cfg.guidance_period_ticks().max(1),
            ((1e9 / cfg.guidance_rate_hz()).round() as u64).max(1),
        )
    }

    /// The guidance node (counters, vision state).
    pub fn node(&self) -> &GuidanceNode {
        &self.node
    }
}

/// guidance's declaration (one place for [`GuidanceTask::decl`] and
/// [`skippable_decl`]).
fn guidance_decl(fixed_rate: bool, period_ticks: u64, period_ns: u64) -> NodeDecl {
    NodeDecl {
        id: NodeId::Guidance,
        inputs: GUIDANCE_INPUTS,
        outputs: &[Port::PositionApplied, Port::AttitudeSetpoint],
        trigger: if fixed_rate {
            Trigger::Period
        } else {
            Trigger::Sample(Port::Pose)
        },
        period_ticks,
        period_ns,
        rate_port: Port::AttitudeSetpoint,
        // Without a pose, a request or a periodic tick, its step does nothing.
        idle_without_input: true,
    }
}

/// The declaration of `id` built from the configuration alone, if the node
/// may be skipped at ticks with nothing due ([`NodeDecl::idle_without_input`]):
/// guidance. The lockstep driver of the stage before it uses this to tell
/// whether it is due.
pub fn skippable_decl(id: NodeId, cfg: &StackConfig) -> Option<NodeDecl> {
    match id {
        NodeId::Guidance => {
            let g = GuidanceTask::params(cfg);
            Some(guidance_decl(g.0, g.1, g.2))
        }
        NodeId::Io | NodeId::Vision | NodeId::Attitude | NodeId::Telemetry => None,
    }
}

impl Node for GuidanceTask {
    fn decl(&self) -> NodeDecl {
        guidance_decl(self.fixed_rate, self.period_ticks, self.period_ns)
    }

    fn step(&mut self, _phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        for r in inbox.position_request.as_slice() {
            // SetpointGate: non-finite, outside the geofence, yaw out of range.
            match self.node.submit_position_setpoint(r) {
                Ok(()) => out.position_applied.push(PositionSetpoint {
                    header: Header {
                        stamp_ns: t_ns,
                        seq: 0,
                        source_stamp_ns: r.header.stamp_ns,
                        source_seq: r.header.seq,
                    },
                    ..*r
                }),
                Err(reason) => self.last_reject = Some(Reject::Text(reason.reason())),
            }
        }
        // Operator LAND (telemetry): the node ramps χd down to the ground.
        for r in inbox.land_request.as_slice() {
            if let Err(refusal) = self.node.request_land(r, t_ns) {
                self.last_reject = Some(Reject::Land(refusal));
            }
        }
        let mut published = false;
        for pose in inbox.pose.as_slice() {
            match self.node.admit_pose(pose, t_ns) {
                Ok(Some(sp)) => {
                    out.attitude_setpoint.push(sp);
                    published = true;
                }
                Ok(None) => {}
                // Source dropouts (INVALID flag) are normal with a lossy
                // camera: counted, not logged.
                Err(PoseReject::InvalidFlag) => {}
                Err(reason) => self.last_reject = Some(Reject::Text(reason.reason())),
            }
        }
        if self.fixed_rate
            && inbox.periodic
            && let Some(sp) = self.node.on_tick(t_ns)
        {
            out.attitude_setpoint.push(sp);
            published = true;
        }
        // Vision-loss failsafe: hold, then LAND setpoints (every period
        // without a published setpoint).
        if !published
            && inbox.periodic
            && let Some(sp) = self.node.check_vision(t_ns)
        {
            out.attitude_setpoint.push(sp);
        }
    }

    fn excuse_stall(&mut self, start_ns: u64, end_ns: u64) {
        self.node.excuse_stall(start_ns, end_ns);
    }

    fn pop_event(&mut self) -> Option<TimedEvent> {
        self.node.pop_event()
    }

    fn take_reject(&mut self) -> Option<Reject> {
        self.last_reject.take()
    }

    /// LAND where the vehicle is (the operator LAND: ramped descent,
    /// touchdown, disarm); refused LAND leaves the vehicle to attitude's
    /// landing failsafe once guidance exits.
    fn on_supervisor_lost(&mut self, t_ns: u64) {
        let request = PositionSetpoint {
            header: Header {
                stamp_ns: t_ns,
                ..Header::default()
            },
            position_m: [0.0; 3],
            yaw_rad: self.node.yaw_d_rad(),
        };
        self.land_refused = self.node.request_land(&request, t_ns).err();
        if let Some(r) = self.land_refused {
            self.last_reject = Some(Reject::Land(r));
        }
    }

    fn finished(&self) -> bool {
        self.land_refused.is_some()
            || matches!(
                self.node.land_state(),
                crate::guidance::LandState::Touchdown { .. }
            )
    }

    fn status(&self) -> NodeStatus {
        NodeStatus {
            mode: Some(self.node.bus_mode()),
            rejected: self.node.rejected_inputs(),
            failsafe_events: self.node.failsafe_events(),
            ..NodeStatus::default()
        }
    }
}

/// attitude: ground contact, the newest setpoint, then the law on the newest
/// IMU sample — or, without one, the IMU watchdog.
#[derive(Debug)]
pub struct AttitudeTask {
    node: AttitudeNode,
    period_ticks: u64,
    period_ns: u64,
}

const ATTITUDE_INPUTS: &[InputDecl] = &[
    InputDecl {
        port: Port::Truth,
        need: Need::Latest,
        queue: 16,
    },
    InputDecl {
        port: Port::AttitudeSetpoint,
        need: Need::Latest,
        queue: 16,
    },
    InputDecl {
        port: Port::Imu,
        need: Need::Latest,
        queue: 16,
    },
    // The vision/mocap attitude for the estimator (poses with `has_attitude`).
    InputDecl {
        port: Port::Pose,
        need: Need::Latest,
        queue: 8,
    },
];

impl AttitudeTask {
    /// attitude of `cfg` around `node`.
    pub fn new(node: AttitudeNode, cfg: &StackConfig) -> Self {
        let period_ticks = cfg.imu_period_ticks().max(1);
        Self {
            node,
            period_ticks,
            period_ns: cfg.step_ns() * period_ticks,
        }
    }

    /// The attitude node (mode, counters).
    pub fn node(&self) -> &AttitudeNode {
        &self.node
    }
}

impl Node for AttitudeTask {
    fn decl(&self) -> NodeDecl {
        NodeDecl {
            id: NodeId::Attitude,
            inputs: ATTITUDE_INPUTS,
            outputs: &[Port::Command],
            trigger: Trigger::Sample(Port::Imu),
            period_ticks: self.period_ticks,
            period_ns: self.period_ns,
            rate_port: Port::Command,
            idle_without_input: false,
        }
    }

    fn step(&mut self, _phase: Phase, t_ns: u64, inbox: &Mailbox, out: &mut Mailbox) {
        if let Some(t) = inbox.truth.last() {
            self.node.on_ground_contact(t.ground_contact != 0);
        }
        if let Some(sp) = inbox.attitude_setpoint.last() {
            self.node.on_setpoint(sp);
        }
        if let Some(p) = inbox.pose.last() {
            self.node.on_pose(p);
        }
        match inbox.imu.last() {
            Some(imu) => out.command.push(self.node.on_imu(imu)),
            None => {
                if let Some(c) = self.node.on_tick(t_ns) {
                    out.command.push(c);
                }
            }
        }
    }

    fn excuse_stall(&mut self, start_ns: u64, end_ns: u64) {
        self.node.excuse_stall(start_ns, end_ns);
    }

    fn pop_event(&mut self) -> Option<TimedEvent> {
        self.node.pop_event()
    }

    /// Unsupervised, attitude is done once disarmed (after the touchdown).
    fn finished(&self) -> bool {
        self.node.failsafe_mode() == crate::failsafe::AttitudeMode::Disarmed
    }

    fn status(&self) -> NodeStatus {
        let c = self.node.counters();
        let m = self.node.failsafe_mode();
        NodeStatus {
            mode: (m != crate::failsafe::AttitudeMode::Starting).then(|| m.bus_mode()),
            rejected: c.rejected_setpoints + c.rejected_imu,
            failsafe_events: self.node.failsafe_events(),
            ..NodeStatus::default()
        }
    }
}
