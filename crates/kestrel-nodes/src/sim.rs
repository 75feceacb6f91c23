//! The in-process scheduler of `kestrel sim`: runs the four nodes in the tick
//! order of `docs/architecture.md`.
//!
//! At tick k (time t_k = k · step_ns):
//! 1. io senses: `PlantTruth`, and an `ImuSample` when one becomes visible;
//! 2. vision: a `PoseSample` when one becomes visible;
//! 3. guidance: on the pose (trigger `pose`) or on its period (`fixed_rate`);
//!    the new `AttitudeSetpoint` is handed to attitude;
//! 4. attitude: on the IMU sample, an `ActuatorCommand`;
//! 5. io applies the newest command (zero-order hold) and steps the plant to t_{k+1}.
//!
//! After the last step the final state (tick N) is sensed once more and shown
//! to the observer, so a 30 s run reports the state at exactly 30 s.
//! The loop does not allocate.

use crate::record::TrajectoryRecorder;
use crate::{AttitudeNode, GuidanceNode, IoBackend, IoSim, PoseSource, VisionSim};
use kestrel_bus::msg::{ActuatorCommand, AttitudeSetpoint, ImuSample, PlantTruth, PoseSample};
use kestrel_config::{FieldError, GuidanceTrigger, StackConfig};

/// Why a simulation could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The configuration is invalid (validated again before running).
    #[error("invalid configuration: {0}")]
    Config(#[from] FieldError),
    /// A control-law parameter was rejected.
    #[error("invalid control parameter: {0}")]
    Param(#[from] kestrel_control::ParamError),
    /// A plant/sensor parameter was rejected.
    #[error("invalid plant parameter: {0}")]
    Plant(#[from] kestrel_plant::PlantError),
}

/// Everything published during one tick, shown to the observer in tick order
/// (before io applies the command and steps).
#[derive(Debug, Clone, Copy)]
pub struct TickEvents<'a> {
    /// Plant tick k.
    pub tick: u64,
    /// True state at t_k.
    pub truth: &'a PlantTruth,
    /// IMU sample published at t_k, if any.
    pub imu: Option<&'a ImuSample>,
    /// Pose published at t_k, if any.
    pub pose: Option<&'a PoseSample>,
    /// Attitude setpoint computed at t_k, if any.
    pub setpoint: Option<&'a AttitudeSetpoint>,
    /// Actuator command computed at t_k, if any.
    pub command: Option<&'a ActuatorCommand>,
}

/// Sees every tick of a simulation.
pub trait SimObserver {
    /// Called once per tick, and once more for the final state (with no
    /// outputs). Must not assume anything about allocation-freedom of the loop.
    fn on_tick(&mut self, events: &TickEvents<'_>);
}

/// An observer that ignores everything.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoObserver;

impl SimObserver for NoObserver {
    fn on_tick(&mut self, _events: &TickEvents<'_>) {}
}

impl SimObserver for TrajectoryRecorder {
    fn on_tick(&mut self, ev: &TickEvents<'_>) {
        self.on_truth(ev.truth);
        if let Some(sp) = ev.setpoint {
            self.on_setpoint(sp);
        }
        if let Some(c) = ev.command {
            self.on_command(c);
        }
    }
}

/// Counts and final state of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimResult {
    /// Plant ticks simulated (N).
    pub ticks: u64,
    /// Simulated duration N · step_ns, s.
    pub duration_s: f64,
    /// True state at tick N.
    pub final_truth: PlantTruth,
    /// IMU samples (= attitude updates = commands).
    pub imu_samples: u64,
    /// Poses published.
    pub poses: u64,
    /// Attitude setpoints published (guidance updates).
    pub setpoints: u64,
    /// Camera captures lost to dropouts.
    pub pose_dropouts: u64,
}

/// Run the scenario of `cfg` (validated first) and show every tick to `observer`.
///
/// # Errors
/// [`SimError`] if the configuration or a parameter is invalid.
pub fn run<O: SimObserver + ?Sized>(
    cfg: &StackConfig,
    observer: &mut O,
) -> Result<SimResult, SimError> {
    cfg.validate()?;
    let plant_params = cfg.plant_params();
    let step_hz = plant_params.step_hz;
    let mut io = IoSim::new(plant_params, cfg.initial_state(), cfg.imu_params())?;
    let mut vision = VisionSim::new(cfg.camera_params(), step_hz)?;
    let mut guidance = GuidanceNode::from_config(cfg)?;
    let mut attitude = AttitudeNode::from_config(cfg)?;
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
    for k in 0..n {
        // 1. io: sensors at t_k.
        let (truth, imu) = io.sense();
        // 2. vision.
        let pose = vision.on_truth(&truth);
        // 3. guidance.
        let mut setpoint = pose.as_ref().and_then(|p| guidance.on_pose(p));
        if fixed_rate
            && k % guidance_period == 0
            && let Some(sp) = guidance.on_tick(truth.header.stamp_ns)
        {
            setpoint = Some(sp);
        }
        if let Some(sp) = &setpoint {
            attitude.on_setpoint(sp);
        }
        // 4. attitude.
        let command = imu.as_ref().map(|s| attitude.on_imu(s));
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
        // 5. io: apply the newest command (ZOH) and step to t_{k+1}.
        if let Some(c) = &command {
            io.apply(c);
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
    Ok(result)
}

/// Run the scenario of `cfg` with a [`TrajectoryRecorder`] (rows every 10 ms)
/// and return both.
///
/// # Errors
/// [`SimError`] if the configuration or a parameter is invalid.
pub fn run_recorded(cfg: &StackConfig) -> Result<(SimResult, TrajectoryRecorder), SimError> {
    let mut rec = TrajectoryRecorder::for_config(cfg);
    let result = run(cfg, &mut rec)?;
    rec.finish();
    Ok((result, rec))
}
