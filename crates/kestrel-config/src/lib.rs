//! Kestrel's stack configuration: one TOML file configures the whole stack
//! (`kestrel sim`, lockstep and real-time flight); every process reads its own
//! section plus the shared ones.
//!
//! - Every table is `deny_unknown_fields`; every key carries its unit in its
//!   name (`rate_hz`, `latency_ms`, `mass_kg`, ...).
//! - Gains, vehicle mass/inertia, plant rate, setpoint, initial position and
//!   duration are **required** (a silent default would be dangerous); sensors
//!   default to perfect (rate = plant rate, zero latency/noise) and the stack
//!   section to lockstep / event waiting.
//! - [`load`] and [`parse`] parse **and validate**; [`StackConfig::validate`]
//!   can be called again after changing fields in code.
//! - Frames: inertial with e3 **down**, R body→inertial, Euler angles ZYX
//!   (R = Rz(ψ) Ry(θ) Rx(φ)), as in `shared/spec/controller.md`.
//!
//! Time model (docs/architecture.md): the plant runs at `plant.step_hz` with an
//! integer step in ns; every loop rate divides the plant rate and every latency
//! is a whole number of plant ticks (both checked within 1e-9, relative).

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod build;
pub mod error;
pub mod estimator;
pub mod failsafe;
pub mod io;
pub mod links;
pub mod recorder;
pub mod restart;
mod validate;

use serde::{Deserialize, Serialize};
use std::path::Path;

pub use error::{ConfigError, FieldError};
pub use estimator::{EstimatorSection, InitialAlignment, MagModeSetting};
pub use failsafe::{FailsafeSection, GeofenceSection, PoseGateSection, SafeOutput};
pub use io::{IoBackendKind, IoSection, Px4SimSection, RotorCurve, TcpRole};
pub use links::{
    PoseFrameSetting, PoseTimeSetting, TelemetrySection, VisionMavlinkSection, VisionReplaySection,
    VisionSection, VisionSource,
};
pub use recorder::{RecorderEncoding, RecorderSection};
pub use restart::{FaultsSection, RestartPolicy, RestartSettings};
pub use validate::{
    ARM_TIMEOUT_S_RANGE, MAX_CPU_INDEX, MAX_DURATION_S, MAX_INITIAL_ANGULAR_RATE_RPS,
    MAX_INITIAL_SPEED_MPS, MAX_POSITION_M, MAX_THRUST_TO_WEIGHT, PLANT_STEP_HZ_RANGE,
    latency_ticks, period_ticks, step_ns_of,
};

/// The whole stack's configuration (one TOML file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StackConfig {
    /// `[vehicle]`: rigid-body parameters of plant (9). Required.
    pub vehicle: VehicleSection,
    /// `[position]`: gains and limits of the position law (16)–(19). Required.
    pub position: PositionSection,
    /// `[attitude]`: gains of the attitude law (31), (37), (41). Required.
    pub attitude: AttitudeSection,
    /// `[mixer]`: quad-X geometry and rotor limits. Optional with ideal
    /// actuators (then no rotor thrusts are computed); required with rotors.
    #[serde(default)]
    pub mixer: Option<MixerSection>,
    /// `[plant]`: simulation step and actuator model. Required.
    pub plant: PlantSection,
    /// `[imu]`: IMU rate (= attitude loop rate), latency, noise. Default: perfect at plant rate.
    #[serde(default)]
    pub imu: ImuSection,
    /// `[camera]`: position sensor rate, latency, noise, dropouts. Default: perfect at plant rate.
    #[serde(default)]
    pub camera: CameraSection,
    /// `[guidance]`: position loop trigger, setpoint χd and yaw ψd. Required.
    pub guidance: GuidanceSection,
    /// `[scenario]`: duration and initial state of a simulated run. Required.
    pub scenario: ScenarioSection,
    /// `[stack]`: timing mode, bus instance, wait strategy. Defaults: lockstep, "kestrel", event.
    #[serde(default)]
    pub stack: StackSection,
    /// `[processes.*]`: per-process OS settings. Default: none.
    #[serde(default)]
    pub processes: ProcessesSection,
    /// `[certify]`: constants of the stability analysis (`kestrel certify`). Default: see
    /// [`CertifySection`].
    #[serde(default)]
    pub certify: CertifySection,
    /// `[failsafe]`: failsafe timeouts and actions (see [`failsafe`]). Default: sane values.
    #[serde(default)]
    pub failsafe: FailsafeSection,
    /// `[geofence]`: flight volume for setpoints, inertial (e3 down), m. Default ±100 m.
    #[serde(default)]
    pub geofence: GeofenceSection,
    /// `[pose_gate]`: pose validation before the position law. Default: see [`PoseGateSection`].
    #[serde(default)]
    pub pose_gate: PoseGateSection,
    /// `[faults]`: test-only fault injection into the real processes (see
    /// [`restart::FaultsSection`]). Default: none.
    #[serde(default)]
    pub faults: FaultsSection,
    /// `[vision]`: pose source ("sim", "mavlink", "replay"). Default: sim.
    #[serde(default)]
    pub vision: VisionSection,
    /// `[telemetry]`: MAVLink ground-station link. Default: off.
    #[serde(default)]
    pub telemetry: TelemetrySection,
    /// `[estimator]`: attitude estimator on a raw IMU (see [`estimator`]). Required with
    /// `imu.output = "raw"`, refused otherwise.
    #[serde(default)]
    pub estimator: Option<EstimatorSection>,
    /// `[recorder]`: flight log encoding. Default: protobuf.
    #[serde(default)]
    pub recorder: RecorderSection,
    /// `[io]`: the io backend (see [`io`]). Default: the simulator.
    #[serde(default)]
    pub io: IoSection,
}

/// `[certify]`: the constants the paper's stability proof (Section 6) leaves free.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CertifySection {
    /// Thrust margin εg of (52)/(76), N, with 0 < εg < m g: the proof's thrust bounds are
    /// T_min = εg and T_max = 2 m g − εg. Default: 10 % of m g
    /// ([`StackConfig::certify_thrust_margin_n`]).
    #[serde(default)]
    pub thrust_margin_n: Option<f64>,
    /// Stated bound on the attitude-error angle γ of R̃ = Rdᵀ R, degrees in (0, 180):
    /// c = cos(γ/2) in Assumption 2 (56). Default: none, c as the proof derives it
    /// from (52)–(53) and (77)–(81).
    #[serde(default)]
    pub max_attitude_error_deg: Option<f64>,
    /// Box of initial states to certify instead of the scenario's own: half-widths of ξ(0) per
    /// inertial axis, m (each >= 0). Setting any `initial_*` key selects the box (absent keys
    /// are 0); `q(0) = ξ(0)`.
    #[serde(default)]
    pub initial_position_error_m: Option<[f64; 3]>,
    /// Box: half-widths of v(0) per inertial axis, m/s (each >= 0).
    #[serde(default)]
    pub initial_velocity_mps: Option<[f64; 3]>,
    /// Box: largest rotation angle of R̃(0) = Rd(0)ᵀ R(0) (31), degrees in [0, 180).
    #[serde(default)]
    pub initial_attitude_error_deg: Option<f64>,
    /// Box: largest ‖Ω(0)‖, rad/s (>= 0), body frame.
    #[serde(default)]
    pub initial_angular_rate_rps: Option<f64>,
    /// Seed of the certificate search's starting points and of `kestrel certify --validate`'s
    /// draws. Default 1.
    #[serde(default)]
    pub seed: Option<u64>,
}

impl CertifySection {
    /// `true` when a box of initial states is configured (any `initial_*` key).
    pub fn has_box(&self) -> bool {
        self.initial_position_error_m.is_some()
            || self.initial_velocity_mps.is_some()
            || self.initial_attitude_error_deg.is_some()
            || self.initial_angular_rate_rps.is_some()
    }
}

/// `[vehicle]`: the rigid body of plant (9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSection {
    /// Mass m, kg, in [0.01, 1000] (`kestrel_plant::vehicle::MASS_KG`). Required.
    pub mass_kg: f64,
    /// Diagonal of the inertia matrix I in the body frame, kg m², each in [1e-6, 1000]
    /// (`kestrel_plant::vehicle::INERTIA_KGM2`) and each <= the sum of the other two. Required.
    pub inertia_kgm2: [f64; 3],
    /// Gravity g along +e3 (down), m/s², in [0.1, 30]
    /// (`kestrel_control::position::GRAVITY_MPS2`). Default 9.81.
    #[serde(default = "default_gravity")]
    pub gravity_mps2: f64,
}

fn default_gravity() -> f64 {
    9.81
}

/// How the position law estimates the velocity used for Ωd (A.8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocityEstimateSetting {
    /// α = ξ − q, the law's own filtered velocity (default).
    #[default]
    Alpha,
    /// Finite difference of ξ between updates.
    FiniteDifference,
}

/// `[position]`: position-only feedback law (16)–(19).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionSection {
    /// Position gain kx of (18), 1/s², in (0, 100] (`kestrel_control::position::GAIN_PER_S2`).
    /// Required.
    pub kx: f64,
    /// Gain k1 on α of (18), 1/s², in (0, 100]. Required.
    pub k1: f64,
    /// Optional lower clamp on T = ‖N‖, N, in [0, m g). Default: none (as in the paper).
    #[serde(default)]
    pub thrust_min_n: Option<f64>,
    /// Optional upper clamp on T = ‖N‖, N, in (m g, 20 m g] ([`MAX_THRUST_TO_WEIGHT`]) and
    /// > `thrust_min_n`. Default: none (as in the paper).
    #[serde(default)]
    pub thrust_max_n: Option<f64>,
    /// Optional limit on the tilt of N from e3, degrees in (0, 90). Default: none.
    #[serde(default)]
    pub max_tilt_deg: Option<f64>,
    /// Velocity estimate used for Ωd: "alpha" (default) or "finite_difference".
    #[serde(default)]
    pub velocity_estimate: VelocityEstimateSetting,
}

/// `[attitude]`: attitude law (31), (37), (41).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeSection {
    /// Time-scale separation ε, dimensionless, 1e-3 ≤ ε ≤ 1
    /// (`kestrel_control::attitude::EPSILON_MIN`). Required.
    pub epsilon: f64,
    /// Gain l of (41), in (0, 100] (`kestrel_control::attitude::GAIN`). Required.
    pub l: f64,
    /// Gain l1 of (37)/(41), in (0, 100]. Required.
    pub l1: f64,
    /// Gain l2 of (41), in (0, 100]. Required.
    pub l2: f64,
    /// Use the desired angular velocity Ωd as a feed-forward (not in the
    /// paper). Default false.
    #[serde(default)]
    pub omega_d_feedforward: bool,
}

/// `[mixer]`: quad-X allocation (order and spin directions: see
/// `kestrel_control::mixer`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixerSection {
    /// Distance from the centre to each rotor, m, in [0.02, 2]
    /// (`kestrel_control::mixer::ARM_LENGTH_M`).
    pub arm_length_m: f64,
    /// Rotor drag torque per newton of thrust, m, in [0.001, 0.1]
    /// (`kestrel_control::mixer::TORQUE_COEFF_M`).
    pub torque_coeff_m: f64,
    /// Minimum thrust of one rotor, N (≥ 0, < max; 4 × min must be below m g).
    pub rotor_min_thrust_n: f64,
    /// Maximum thrust of one rotor, N (> min, ≤ 10000; m g < 4 × max ≤ 20 m g,
    /// [`MAX_THRUST_TO_WEIGHT`]).
    pub rotor_max_thrust_n: f64,
}

/// Actuator model of the simulated plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActuatorKind {
    /// Thrust T and torque Γ applied directly, as in the paper.
    Ideal,
    /// Four rotors with first-order lag (needs `[mixer]` and `plant.motor_time_constant_s`).
    Rotors,
}

/// `[plant]`: simulated plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    /// Plant integration rate, Hz, in [50, 100000] ([`PLANT_STEP_HZ_RANGE`]); 1e9 / step_hz
    /// must be a whole number of ns. Required.
    pub step_hz: f64,
    /// "ideal" or "rotors". Required.
    pub actuators: ActuatorKind,
    /// First-order motor time constant, s, in [0.001, 1]
    /// (`kestrel_plant::actuators::TIME_CONSTANT_S`). Required with rotors, ignored otherwise.
    #[serde(default)]
    pub motor_time_constant_s: Option<f64>,
    /// Ground height along e3 (down), m: the vehicle rests on it when z ≥ ground_z_m.
    /// Within ±10000 m and ≥ `scenario.initial_position_m[2]` (the start is on or above
    /// the ground). Default: no ground.
    #[serde(default)]
    pub ground_z_m: Option<f64>,
}

/// `[imu]`: attitude + rate sensor; the attitude loop runs on each sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuSection {
    /// Sample rate, Hz; divides `plant.step_hz`. Default: the plant rate.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// Latency from measurement to publication, ms, in [0, 100]
    /// (`kestrel_plant::imu::LATENCY_MS`); a whole number of plant ticks. Default 0.
    #[serde(default)]
    pub latency_ms: f64,
    /// Std of the attitude noise (small random rotation), rad, in [0, 0.1]. Default 0.
    #[serde(default)]
    pub attitude_noise_std_rad: f64,
    /// Std of the gyro white noise, body frame, rad/s, in [0, 1]. Default 0.
    #[serde(default)]
    pub gyro_noise_std_rps: f64,
    /// Constant gyro bias, body frame, rad/s, each component in [-1, 1]. Default 0.
    #[serde(default)]
    pub gyro_bias_rps: [f64; 3],
    /// Noise seed. Default 1.
    #[serde(default = "default_imu_seed")]
    pub seed: u64,
    /// "attitude" (default: the paper's IMU, attitude + rate) or "raw" (gyro, accelerometer,
    /// magnetometer; needs `[estimator]`). The keys below are used only with "raw".
    #[serde(default)]
    pub output: kestrel_plant::ImuOutput,
    /// Gyro bias random walk, rad/s/√s. Default 0.
    #[serde(default)]
    pub gyro_bias_walk_rps_per_sqrt_s: f64,
    /// Std of the accelerometer white noise, body, m/s². Default 0.
    #[serde(default)]
    pub accel_noise_std_mps2: f64,
    /// Initial accelerometer bias, body, m/s². Default 0.
    #[serde(default)]
    pub accel_bias_mps2: [f64; 3],
    /// Accelerometer bias random walk, m/s²/√s. Default 0.
    #[serde(default)]
    pub accel_bias_walk_mps2_per_sqrt_s: f64,
    /// Std of the magnetometer white noise, body, gauss. Default 0.
    #[serde(default)]
    pub mag_noise_std_gauss: f64,
    /// Initial magnetometer bias, body, gauss. Default 0.
    #[serde(default)]
    pub mag_bias_gauss: [f64; 3],
    /// Magnetometer bias random walk, gauss/√s. Default 0.
    #[serde(default)]
    pub mag_bias_walk_gauss_per_sqrt_s: f64,
    /// The Earth's field, inertial (north, east, down), gauss. Default (0.21, 0, 0.43).
    #[serde(default = "default_mag_field")]
    pub mag_field_gauss: [f64; 3],
}

fn default_mag_field() -> [f64; 3] {
    kestrel_plant::RawImuParams::default().mag_field_gauss
}

fn default_imu_seed() -> u64 {
    1
}

impl Default for ImuSection {
    fn default() -> Self {
        Self {
            rate_hz: None,
            latency_ms: 0.0,
            attitude_noise_std_rad: 0.0,
            gyro_noise_std_rps: 0.0,
            gyro_bias_rps: [0.0; 3],
            seed: default_imu_seed(),
            output: kestrel_plant::ImuOutput::Attitude,
            gyro_bias_walk_rps_per_sqrt_s: 0.0,
            accel_noise_std_mps2: 0.0,
            accel_bias_mps2: [0.0; 3],
            accel_bias_walk_mps2_per_sqrt_s: 0.0,
            mag_noise_std_gauss: 0.0,
            mag_bias_gauss: [0.0; 3],
            mag_bias_walk_gauss_per_sqrt_s: 0.0,
            mag_field_gauss: default_mag_field(),
        }
    }
}

/// `[camera]`: position sensor used by the vision process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    /// Capture rate, Hz; divides `plant.step_hz`. Default: the plant rate.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// Latency from capture to publication, ms, in [0, 1000]
    /// (`kestrel_plant::camera::LATENCY_MS`); a whole number of plant ticks. Default 0.
    #[serde(default)]
    pub latency_ms: f64,
    /// Std of the white position noise per axis, inertial, m, in [0, 1]. Default 0.
    #[serde(default)]
    pub position_noise_std_m: f64,
    /// Probability that a capture is lost, in [0, 1). Default 0.
    #[serde(default)]
    pub dropout_probability: f64,
    /// Noise/dropout seed. Default 2.
    #[serde(default = "default_camera_seed")]
    pub seed: u64,
    /// Set: the camera is a motion-capture system that also measures the
    /// attitude, with this white noise per body axis, degrees, in [0, 11.45]
    /// (`kestrel_plant::camera::ATTITUDE_NOISE_STD_RAD`); the estimator
    /// (`[estimator] attitude_weight`) then uses it. Default: position only.
    #[serde(default)]
    pub attitude_noise_std_deg: Option<f64>,
}

fn default_camera_seed() -> u64 {
    2
}

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            rate_hz: None,
            latency_ms: 0.0,
            position_noise_std_m: 0.0,
            dropout_probability: 0.0,
            seed: default_camera_seed(),
            attitude_noise_std_deg: None,
        }
    }
}

/// When the guidance (position) loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GuidanceTrigger {
    /// On every new pose (default): the loop runs at the camera rate.
    #[default]
    Pose,
    /// On its own period `guidance.rate_hz`, with the newest pose.
    FixedRate,
}

/// `[guidance]`: position loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuidanceSection {
    /// "pose" (default) or "fixed_rate".
    #[serde(default)]
    pub trigger: GuidanceTrigger,
    /// Loop rate with trigger = "fixed_rate", Hz (divides the plant rate, ≤ IMU rate).
    /// Not allowed with trigger = "pose" (the loop then runs at the camera rate).
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// Desired position χd, inertial (e3 down), m; inside `[geofence]` (and so within
    /// ±10000 m, [`MAX_POSITION_M`]). Required.
    pub setpoint_m: [f64; 3],
    /// Desired yaw ψd, degrees in (−180, 180]. Default 0.
    #[serde(default)]
    pub yaw_deg: f64,
}

/// `[scenario]`: a simulated run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSection {
    /// Simulated duration, s, from one plant step to 86400 ([`MAX_DURATION_S`]), rounded to
    /// whole plant ticks. Required.
    pub duration_s: f64,
    /// Initial position χ(0), inertial (e3 down), m; each component within ±10000
    /// ([`MAX_POSITION_M`]), inside the pose gate bounds and on or above the ground. Required.
    pub initial_position_m: [f64; 3],
    /// Initial velocity v(0), inertial, m/s; ‖v(0)‖ ≤ 50 ([`MAX_INITIAL_SPEED_MPS`]). Default 0.
    #[serde(default)]
    pub initial_velocity_mps: [f64; 3],
    /// Initial attitude (φ, θ, ψ) ZYX, degrees; |φ|, |ψ| ≤ 180, |θ| < 90. Default 0.
    #[serde(default)]
    pub initial_euler_deg: [f64; 3],
    /// Initial angular rate Ω(0), body frame, rad/s; ‖Ω(0)‖ ≤ 35
    /// ([`MAX_INITIAL_ANGULAR_RATE_RPS`]). Default 0.
    #[serde(default)]
    pub initial_angular_rate_rps: [f64; 3],
}

/// How the processes are clocked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Timing {
    /// Processes hand over tick by tick (bit-identical to `kestrel sim`). Default.
    #[default]
    Lockstep,
    /// Each process on the wall clock at its own rate.
    Realtime,
}

/// How a process waits for its inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitStrategySetting {
    /// Block on bus events (default).
    #[default]
    Event,
    /// Busy-poll.
    Poll,
    /// Sleep until `spin_us` before the deadline, then spin.
    SleepSpin,
}

/// `[stack]`: shared runtime settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StackSection {
    /// "lockstep" (default) or "realtime".
    #[serde(default)]
    pub timing: Timing,
    /// Bus instance name (`[A-Za-z0-9_-]`, 1–64 chars). Default "kestrel".
    #[serde(default = "default_instance")]
    pub instance: String,
    /// "event" (default), "poll" or "sleep_spin".
    #[serde(default)]
    pub wait_strategy: WaitStrategySetting,
    /// Spin window of "sleep_spin", µs (≤ 1 000 000). Default 50.
    #[serde(default = "default_spin_us")]
    pub spin_us: u32,
    /// Real-time mode: how long io holds the vehicle "on the stand" (plant at
    /// t = 0) waiting for the first armed `ActuatorCommand` before giving up
    /// with an error, s, in [1, 3600] ([`ARM_TIMEOUT_S_RANGE`]). Default 10.
    #[serde(default = "default_arm_timeout_s")]
    pub arm_timeout_s: f64,
    /// Private root directory of this instance's iceoryx2 files (absolute;
    /// created 0700 and checked by `kestrel_bus::prepare_private_root`).
    /// Default: `kestrel_bus::default_root_dir(instance)`.
    #[serde(default)]
    pub root_dir: Option<std::path::PathBuf>,
    /// CPU latency request held by `kestrel fly` for the whole flight, µs
    /// (0..=1 000 000; 0 = CPUs never enter an idle state beyond polling):
    /// written to `/dev/cpu_dma_latency` (the kernel's PM QoS request) and
    /// kept open until the flight ends, as `cyclictest` does. Shortens every
    /// wake-up (timer, event) by the idle-exit latency; costs power. Needs
    /// root (or write access to the device); a refusal is warned about and
    /// the flight goes on. Default: no request.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
}

fn default_arm_timeout_s() -> f64 {
    10.0
}

fn default_instance() -> String {
    "kestrel".to_string()
}

fn default_spin_us() -> u32 {
    50
}

impl Default for StackSection {
    fn default() -> Self {
        Self {
            timing: Timing::default(),
            instance: default_instance(),
            wait_strategy: WaitStrategySetting::default(),
            spin_us: default_spin_us(),
            arm_timeout_s: default_arm_timeout_s(),
            root_dir: None,
            cpu_dma_latency_us: None,
        }
    }
}

/// `[processes.io|attitude|guidance|vision]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessesSection {
    /// `[processes.io]`.
    #[serde(default)]
    pub io: ProcessSection,
    /// `[processes.attitude]`.
    #[serde(default)]
    pub attitude: ProcessSection,
    /// `[processes.guidance]`.
    #[serde(default)]
    pub guidance: ProcessSection,
    /// `[processes.vision]`.
    #[serde(default)]
    pub vision: ProcessSection,
    /// `[processes.telemetry]` (the optional MAVLink telemetry process).
    #[serde(default)]
    pub telemetry: ProcessSection,
}

/// OS settings of one process.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSection {
    /// SCHED_FIFO priority 1–99. Default: normal scheduling.
    #[serde(default)]
    pub rt_priority: Option<u32>,
    /// CPU core to pin the process to, 0..=1023 ([`MAX_CPU_INDEX`]). Default: not pinned.
    #[serde(default)]
    pub cpu: Option<usize>,
    /// Lock all memory (mlockall). Default false.
    #[serde(default)]
    pub mlockall: bool,
    /// Launcher restart policy in real-time flights: "never" | "on_failure".
    /// Default: "on_failure" for guidance and vision, "never" for io and
    /// attitude (see [`restart`]).
    #[serde(default)]
    pub restart: Option<RestartPolicy>,
    /// Restarts allowed per flight. Default 3 with "on_failure", 0 with "never".
    #[serde(default)]
    pub max_restarts: Option<u32>,
    /// Delay before a restart, ms, in [0, 60000]. Default 200.
    #[serde(default)]
    pub restart_backoff_ms: Option<f64>,
    /// systemd `WatchdogSec=` of this process's unit (`kestrel install --systemd`), ms:
    /// systemd kills the process (and restarts it per `restart`) when its loop sends no
    /// `WATCHDOG=1` for this long. 0 = no watchdog; otherwise in [20, 600000]. Default 1000.
    #[serde(default)]
    pub watchdog_ms: Option<u32>,
    /// Nice value in −20..=19 for a process under normal scheduling (no `rt_priority`):
    /// applied by the process to its loop thread at start (`kestrel fly`, the thin
    /// binaries) and written as systemd `Nice=` by `kestrel install`. Default: none
    /// (the inherited value).
    #[serde(default)]
    pub nice: Option<i32>,
}

/// Read, parse and validate the configuration file at `path`.
/// Errors name the file, the dotted key and what is allowed.
pub fn load(path: impl AsRef<Path>) -> Result<StackConfig, ConfigError> {
    let path = path.as_ref();
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        origin: origin.clone(),
        source,
    })?;
    parse(&text, &origin)
}

/// Parse and validate configuration `text`; `origin` (usually the file path)
/// prefixes every error message.
///
/// Type, range, unknown-key and missing-key errors name the dotted key path as
/// tracked by `serde_path_to_error` during deserialisation (a missing key is named
/// with its table, e.g. `vehicle.mass_kg`); TOML syntax errors (broken TOML,
/// duplicate keys), which happen before there is a path, name the key at the error
/// position.
pub fn parse(text: &str, origin: &str) -> Result<StackConfig, ConfigError> {
    let syntax = |field: Option<String>, e: &toml::de::Error| ConfigError::Syntax {
        origin: origin.to_string(),
        field,
        message: e.to_string(),
    };
    let de = toml::Deserializer::parse(text)
        .map_err(|e| syntax(e.span().and_then(|s| key_path_at(text, s.start)), &e))?;
    let cfg: StackConfig = serde_path_to_error::deserialize(de).map_err(|e| {
        let inner = e.inner();
        let field = field_of_path(&e.path().to_string(), inner.message())
            .or_else(|| inner.span().and_then(|s| key_path_at(text, s.start)));
        syntax(field, inner)
    })?;
    cfg.validate().map_err(|error| ConfigError::Invalid {
        origin: origin.to_string(),
        error,
    })?;
    Ok(cfg)
}

/// The config key of a deserialisation error at `path` (serde_path_to_error's
/// `a.b[1].c` form): array indices dropped (the key is the array), and the key of a
/// "missing field `k`" appended to the table it is missing from.
fn field_of_path(path: &str, message: &str) -> Option<String> {
    let mut key = String::new();
    let mut in_index = false;
    for c in path.chars() {
        match c {
            '[' => in_index = true,
            ']' => in_index = false,
            c if !in_index => key.push(c),
            _ => {}
        }
    }
    let key = key.trim_matches('.').to_string();
    let missing = message
        .strip_prefix("missing field `")
        .and_then(|m| m.split('`').next());
    match (key.is_empty(), missing) {
        (true, None) => None,
        (true, Some(m)) => Some(m.to_string()),
        (false, None) => Some(key),
        (false, Some(m)) => Some(format!("{key}.{m}")),
    }
}

/// Best-effort dotted key path (`table.key`) of the TOML line containing byte
/// `offset`: the nearest preceding `[table]` header plus the key before `=`. Used
/// only for syntax errors, which toml reports before any key path exists.
fn key_path_at(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let mut table = String::new();
    let mut line_start = 0;
    for (start, line) in line_spans(text) {
        if start > offset {
            break;
        }
        line_start = start;
        let t = line.trim();
        if t.starts_with('[') && start + line.len() < offset {
            table = header_name(t).to_string();
        }
    }
    let line = text[line_start..].lines().next().unwrap_or("");
    let t = line.trim();
    if t.starts_with('[') {
        let name = header_name(t);
        return (!name.is_empty()).then(|| name.to_string());
    }
    // The key before `=` (or, on a line broken by a missing `=`, its first word).
    let key = t.split('=').next()?.split_whitespace().next().unwrap_or("");
    if key.is_empty() || key.starts_with('#') {
        return None;
    }
    Some(if table.is_empty() {
        key.to_string()
    } else {
        format!("{table}.{key}")
    })
}

/// `a.b` of a `[a.b]` or `[[a.b]]` header line (comments after it ignored).
fn header_name(line: &str) -> &str {
    let inner = line.trim_start_matches('[');
    inner.split(']').next().unwrap_or("").trim()
}

fn line_spans(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let mut pos = 0;
    text.split_inclusive('\n').map(move |l| {
        let start = pos;
        pos += l.len();
        (start, l.trim_end_matches(['\n', '\r']))
    })
}

#[cfg(test)]
mod tests;
