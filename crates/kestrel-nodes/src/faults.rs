//! Deterministic in-process fault injection for the scheduler of
//! `kestrel sim`: silence a node (as if its process died or froze) during a
//! time window, drop IMU samples or poses, or inject malformed poses at given
//! ticks. [`run_with_faults`] runs the same tick order as [`crate::sim::run`]
//! (which is `run_with_faults` with [`Faults::none`]) with every failsafe of
//! [`crate::failsafe`] active, so tests exercise the node logic the processes use.

use crate::failsafe::{AttitudeMode, CommandWatchdog, TimedEvent, VisionState};
use crate::sim::{SimError, SimObserver, SimResult, TickEvents};
use crate::validate::{PoseGateParams, PoseRejectCounts, SetpointRejectCounts};
use crate::{AttitudeNode, GuidanceNode, IoBackend, IoSim, PoseSource, VisionSim};
use kestrel_bus::msg::{PlantTruth, PoseSample, pose_validity};
use kestrel_config::{GuidanceTrigger, StackConfig};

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

fn emit<O: SimObserver + ?Sized>(report: &mut FaultReport, obs: &mut O, e: TimedEvent) {
    obs.on_event(&e);
    if report.events.len() < MAX_EVENTS {
        report.events.push(e);
    }
}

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

/// Run the scenario of `cfg` (validated first) with `faults`, showing every
/// tick to `observer` and every failsafe event to [`SimObserver::on_event`].
///
/// Tick order (docs/architecture.md) with the failsafe hooks:
/// 1. io senses; 2. vision; 3. guidance: injected pose, real pose
///    ([`GuidanceNode::on_pose_at`]), fixed-rate tick, and on the guidance period
///    [`GuidanceNode::check_vision`]; 4. attitude: ground contact, setpoint,
///    IMU sample or (without one) the IMU watchdog [`AttitudeNode::on_tick`];
/// 5. io applies the new command, or — without one — [`CommandWatchdog::poll`]'s
///    safe output, and steps. Without faults the failsafes never fire on the
///    shipped configurations and the run is bit-identical to the original scheduler.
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
    let mut io = IoSim::new(plant_params, cfg.initial_state(), cfg.imu_params())?;
    let mut vision = VisionSim::new(cfg.camera_params(), step_hz)?;
    let mut guidance = GuidanceNode::from_config(cfg)?;
    let mut attitude = AttitudeNode::from_config(cfg)?;
    let mut watchdog = CommandWatchdog::from_config(cfg);
    let gate = PoseGateParams::from_config(cfg);
    let n = cfg.duration_ticks();
    let fixed_rate = cfg.guidance.trigger == GuidanceTrigger::FixedRate;
    let guidance_period = cfg.guidance_period_ticks().max(1);
    let mut result = SimResult {
        ticks: n,
        duration_s: n as f64 * io.step_ns() as f64 * 1e-9,
        final_truth: PlantTruth::default(),
        imu_samples: 0,
        poses: 0,
        setpoints: 0,
        pose_dropouts: 0,
    };
    let mut report = FaultReport {
        sim: result,
        events: Vec::with_capacity(MAX_EVENTS),
        injected: PoseRejectCounts::default(),
        pose_rejects: PoseRejectCounts::default(),
        setpoint_rejects: SetpointRejectCounts::default(),
        injected_reaching_law: 0,
        attitude_mode: AttitudeMode::Starting,
        vision_state: VisionState::Starting,
        failsafe_events: [0; 3],
        io_safe_output_ticks: 0,
    };
    let mut last_real_pose: Option<PoseSample> = None;
    let mut next_injection = 0usize;
    for k in 0..n {
        // 1. io: sensors at t_k.
        let (truth, mut imu) = io.sense();
        let t = truth.header.stamp_ns;
        if active(&faults.silence_imu, t) {
            imu = None;
        }
        // 2. vision.
        let mut pose = vision.on_truth(&truth);
        if active(&faults.silence_vision, t) {
            pose = None;
        }
        // 3. guidance.
        let mut setpoint = None;
        let injections = &faults.pose_injections;
        while next_injection < injections.len() && injections[next_injection].tick < k {
            next_injection += 1;
        }
        let guidance_alive = !active(&faults.silence_guidance, t);
        if guidance_alive {
            while next_injection < injections.len() && injections[next_injection].tick == k {
                let fault = injections[next_injection].fault;
                next_injection += 1;
                if let Some(bad) = last_real_pose.and_then(|b| fault.build(&b, t, &gate)) {
                    bump(&mut report.injected, fault);
                    if let Some(sp) = guidance.on_pose_at(&bad, t) {
                        report.injected_reaching_law += 1;
                        setpoint = Some(sp);
                    }
                }
            }
            if let Some(p) = &pose {
                last_real_pose = Some(*p);
                if let Some(sp) = guidance.on_pose_at(p, t) {
                    setpoint = Some(sp);
                }
            }
            if fixed_rate
                && k % guidance_period == 0
                && let Some(sp) = guidance.on_tick(t)
            {
                setpoint = Some(sp);
            }
            if setpoint.is_none()
                && k % guidance_period == 0
                && let Some(sp) = guidance.check_vision(t)
            {
                setpoint = Some(sp);
            }
            while let Some(e) = guidance.pop_event() {
                emit(&mut report, observer, e);
            }
        }
        // 4. attitude.
        let mut command = None;
        if !active(&faults.silence_attitude, t) {
            attitude.on_ground_contact(truth.ground_contact != 0);
            if let Some(sp) = &setpoint {
                attitude.on_setpoint(sp);
            }
            command = match &imu {
                Some(s) => Some(attitude.on_imu(s)),
                None => attitude.on_tick(t),
            };
            while let Some(e) = attitude.pop_event() {
                emit(&mut report, observer, e);
            }
        }
        observer.on_tick(&TickEvents {
            tick: k,
            truth: &truth,
            imu: imu.as_ref(),
            pose: pose.as_ref(),
            setpoint: setpoint.as_ref(),
            command: command.as_ref(),
        });
        result.imu_samples += u64::from(imu.is_some());
        result.poses += u64::from(pose.is_some());
        result.setpoints += u64::from(setpoint.is_some());
        // 5. io: apply the newest command (ZOH), or its own safe output, and step.
        if let Some(c) = &command {
            io.apply(c);
            watchdog.on_command(t);
        } else if let Some(safe) = watchdog.poll(t) {
            io.apply(&safe);
            report.io_safe_output_ticks += 1;
        }
        while let Some(e) = watchdog.pop_event() {
            emit(&mut report, observer, e);
        }
        io.step();
    }
    let (truth, _) = io.sense();
    observer.on_tick(&TickEvents {
        tick: n,
        truth: &truth,
        imu: None,
        pose: None,
        setpoint: None,
        command: None,
    });
    result.final_truth = truth;
    result.pose_dropouts = vision.dropouts();
    report.sim = result;
    report.pose_rejects = *guidance.pose_rejects();
    report.setpoint_rejects = *guidance.setpoint_rejects();
    report.attitude_mode = attitude.failsafe_mode();
    report.vision_state = guidance.vision_state();
    report.failsafe_events = [
        attitude.failsafe_events(),
        guidance.failsafe_events(),
        watchdog.failsafe_events(),
    ];
    Ok(report)
}
