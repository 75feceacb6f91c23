//! Kestrel's message types: what crosses process boundaries on the bus.
//!
//! Every message is `#[repr(C)]`, `Copy`, pointer-free and laid out without
//! padding (all `u64`/`f64` fields first, then `u32` fields in pairs), so a
//! sample is the same bytes in every process and can be compared byte for byte.
//! Each carries an explicit iceoryx2 `#[type_name]` that includes the message
//! version ([`MSG_VERSION`]): a process built with a different layout sees a
//! different type name and is refused when it opens the topic.
//!
//! Conventions (see `shared/spec/controller.md`):
//! - inertial frame I with **e3 pointing down** (NED-like); positions in metres;
//! - R maps body vectors to inertial ones; quaternions are `[w, x, y, z]`,
//!   unit norm, of that same body→inertial rotation;
//! - angular rates are body-frame, rad/s;
//! - rotation matrices are stored row-major: `[r11, r12, r13, r21, …, r33]`;
//! - time stamps are nanoseconds of `CLOCK_MONOTONIC` in real-time mode, or of
//!   simulated time (starting at 0) in lockstep mode.
//!
//! Every message starts with a [`Header`]: when its data was taken, its own
//! sequence number, and the stamp/sequence of the sample it was computed from,
//! so latency can be traced end to end. Conversion to and from nalgebra types
//! lives in [`crate::convert`], at the edge.

use iceoryx2::prelude::*;

/// Newest layout version of the messages in this module. Each message's
/// `type_name` ends in `@v<N>` with the version of *its* layout (1 ≤ N ≤
/// `MSG_VERSION`): bump that message's N (to `MSG_VERSION + 1`, and this
/// constant with it) whenever its layout or meaning changes. v2: `ImuSample`
/// (raw measurements) and `ActuatorCommand` (the attitude the law used).
pub const MSG_VERSION: u32 = 2;

/// Common header of every message.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::Header@v1")]
pub struct Header {
    /// When the data in this message was taken (ns, monotonic or sim time).
    pub stamp_ns: u64,
    /// Sequence number of this message on its topic, starting at 1 and
    /// incremented by one per published sample (0 = never published).
    pub seq: u64,
    /// `stamp_ns` of the input sample this message was computed from (ns);
    /// 0 when there is none.
    pub source_stamp_ns: u64,
    /// `seq` of the input sample this message was computed from; 0 when none.
    pub source_seq: u64,
}

/// Bits of [`ImuSample::fields_updated`]: which fields hold a new measurement.
pub mod imu_fields {
    /// `quaternion_wxyz` holds the IMU's attitude (the paper's IMU, `imu.output = "attitude"`).
    pub const ATTITUDE: u32 = 1 << 0;
    /// `angular_rate_rps` holds a gyro reading.
    pub const GYRO: u32 = 1 << 1;
    /// `specific_force_mps2` holds an accelerometer reading.
    pub const ACCEL: u32 = 1 << 2;
    /// `magnetic_field_gauss` holds a magnetometer reading.
    pub const MAG: u32 = 1 << 3;
    /// What an attitude IMU sets: attitude and rate.
    pub const ATTITUDE_IMU: u32 = ATTITUDE | GYRO;
    /// What a raw IMU sets when all its sensors sampled: gyro, accelerometer, magnetometer.
    pub const RAW_IMU: u32 = GYRO | ACCEL | MAG;
}

/// One IMU sample (io → attitude): either the paper's attitude IMU (attitude and
/// rate, Section 8) or a raw IMU (gyro, accelerometer, magnetometer), told apart
/// by [`ImuSample::fields_updated`] ([`imu_fields`]). Fields whose bit is clear
/// are zero and must not be used.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::ImuSample@v2")]
pub struct ImuSample {
    /// `stamp_ns`: when the IMU measured; `source_*`: the plant tick it was sampled at.
    pub header: Header,
    /// Time the io process published this sample (ns); `>= header.stamp_ns`
    /// (the difference is the configured IMU latency).
    pub publish_ns: u64,
    /// Attitude quaternion `[w, x, y, z]` of R (body → inertial), unit norm
    /// ([`imu_fields::ATTITUDE`]; zeros otherwise).
    pub quaternion_wxyz: [f64; 4],
    /// Angular rate, body frame, rad/s ([`imu_fields::GYRO`]): Ω for the attitude
    /// IMU, the raw gyro `Ω + bias + noise` for a raw IMU.
    pub angular_rate_rps: [f64; 3],
    /// Accelerometer specific force `f = Rᵀ(a − g e3)`, body frame, m/s²
    /// ([`imu_fields::ACCEL`]): ≈ `(0, 0, −9.81)` for a level vehicle at rest
    /// (e3 points down).
    pub specific_force_mps2: [f64; 3],
    /// Magnetometer, the Earth's field `Rᵀ m_I` in the body frame, gauss
    /// ([`imu_fields::MAG`]).
    pub magnetic_field_gauss: [f64; 3],
    /// [`imu_fields`] bits: which fields hold a new measurement.
    pub fields_updated: u32,
    /// Reserved, 0.
    pub reserved: u32,
}

/// Pose validity values for [`PoseSample::valid`].
pub mod pose_validity {
    /// The pose is valid and may be used by the position law.
    pub const VALID: u32 = 1;
    /// The source has no pose (dropout); position fields are meaningless.
    pub const INVALID: u32 = 0;
}

/// A position (and optionally attitude) fix from the camera / mocap / vision
/// pipeline (vision → guidance).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::PoseSample@v1")]
pub struct PoseSample {
    /// `stamp_ns`: capture time (when the camera saw the vehicle);
    /// `source_*`: the `PlantTruth` (sim source) or packet it came from.
    pub header: Header,
    /// When the vision process received / produced the pose (ns). The
    /// difference to `header.stamp_ns` is the measurement latency.
    pub receive_ns: u64,
    /// Position χ of the vehicle, inertial frame (e3 down), m.
    pub position_m: [f64; 3],
    /// Attitude quaternion `[w, x, y, z]` (body → inertial); meaningful only
    /// when `has_attitude != 0`.
    pub quaternion_wxyz: [f64; 4],
    /// Position standard deviation claimed by the source, m (0 = unknown).
    pub position_std_m: f64,
    /// [`pose_validity::VALID`] or [`pose_validity::INVALID`].
    pub valid: u32,
    /// 1 when `quaternion_wxyz` holds an attitude, else 0.
    pub has_attitude: u32,
}

/// Bits of [`AttitudeSetpoint::limit_flags`] and of the position law output.
pub mod limit_flags {
    /// ‖N‖ was below the configured minimum thrust and was raised to it.
    pub const THRUST_MIN: u32 = 1 << 0;
    /// ‖N‖ was above the configured maximum thrust and was lowered to it.
    pub const THRUST_MAX: u32 = 1 << 1;
    /// The tilt of N from e3 exceeded the configured maximum and was reduced.
    pub const TILT: u32 = 1 << 2;
}

/// Guidance output: thrust and desired attitude (guidance → attitude).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::AttitudeSetpoint@v1")]
pub struct AttitudeSetpoint {
    /// `stamp_ns`: time of the guidance update; `source_*`: the `PoseSample`
    /// (capture stamp and seq) it was computed from.
    pub header: Header,
    /// Thrust magnitude T = ‖N‖, N (newtons), eq. (11).
    pub thrust_n: f64,
    /// Thrust vector N = T Rd e3, inertial frame, N (newtons), eq. (18).
    pub thrust_vector_n: [f64; 3],
    /// Desired attitude Rd (body → inertial), row-major.
    pub rd_row_major: [f64; 9],
    /// Desired angular velocity Ωd, body frame, rad/s (Appendix A, A.8).
    pub omega_d_rps: [f64; 3],
    /// Position error ξ = χ − χd used for this update, inertial, m.
    pub position_error_m: [f64; 3],
    /// Virtual state q of the position law after this update, m, eq. (19).
    pub virtual_state_m: [f64; 3],
    /// Desired yaw ψd, rad.
    pub yaw_d_rad: f64,
    /// [`limit_flags`] bits: which limits acted on this output.
    pub limit_flags: u32,
    /// Guidance mode, one of [`mode`].
    pub mode: u32,
}

/// Operating modes, used in [`ActuatorCommand::mode`], [`AttitudeSetpoint::mode`]
/// and [`ProcessStatus::mode`].
pub mod mode {
    /// Starting up, waiting for its inputs.
    pub const STARTING: u32 = 0;
    /// Normal closed-loop operation.
    pub const NORMAL: u32 = 1;
    /// A failsafe is active (see the process's log / status for which).
    pub const FAILSAFE: u32 = 2;
    /// Disarmed: motors at the safe output.
    pub const DISARMED: u32 = 3;
    /// Shutting down.
    pub const STOPPING: u32 = 4;
}

/// Bits of [`ActuatorCommand::saturation_flags`] (the mixer's report).
pub mod saturation_flags {
    /// Some rotor hit its minimum or maximum thrust.
    pub const ROTOR: u32 = 1 << 0;
    /// Yaw torque was reduced to keep roll/pitch authority.
    pub const YAW_REDUCED: u32 = 1 << 1;
    /// Roll/pitch torque had to be reduced as well.
    pub const ROLL_PITCH_REDUCED: u32 = 1 << 2;
    /// Collective thrust had to be changed.
    pub const THRUST_CHANGED: u32 = 1 << 3;
}

/// Attitude output: thrust, torque and rotor commands (attitude → io).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::ActuatorCommand@v2")]
pub struct ActuatorCommand {
    /// `stamp_ns`: time the command was computed; `source_*`: the
    /// `ImuSample` (measurement stamp and seq) it answers.
    pub header: Header,
    /// `header.stamp_ns` of the `AttitudeSetpoint` used (ns), 0 if none.
    pub setpoint_stamp_ns: u64,
    /// `header.seq` of the `AttitudeSetpoint` used, 0 if none.
    pub setpoint_seq: u64,
    /// Capture stamp of the pose behind that setpoint (ns), 0 if none; lets
    /// the slow loop's camera-to-motor latency be traced.
    pub pose_stamp_ns: u64,
    /// Collective thrust T, N, along −e3 of the body.
    pub thrust_n: f64,
    /// Torque Γ, body frame, N m, eq. (41).
    pub torque_nm: [f64; 3],
    /// Rotor thrusts after mixing, N, quad-X order (see `kestrel_control::mixer`).
    pub rotor_thrust_n: [f64; 4],
    /// The attitude the law used, `[w, x, y, z]` (body → inertial): the
    /// estimate R̂ with a raw IMU, the IMU's attitude otherwise; zeros when the
    /// law did not run (starting, disarmed, safe output).
    pub attitude_wxyz: [f64; 4],
    /// The angular rate the law used, body frame, rad/s (bias-corrected Ω̂ with
    /// a raw IMU); zeros when the law did not run.
    pub angular_rate_rps: [f64; 3],
    /// The estimator's gyro-bias estimate b̂, body frame, rad/s (zeros without
    /// an estimator).
    pub gyro_bias_estimate_rps: [f64; 3],
    /// 1 when the motors may spin, else 0.
    pub armed: u32,
    /// One of [`mode`].
    pub mode: u32,
    /// [`saturation_flags`] bits from the mixer.
    pub saturation_flags: u32,
    /// Reserved, 0.
    pub reserved: u32,
}

/// The simulated vehicle's true state (io → recorder, simulated camera).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::PlantTruth@v1")]
pub struct PlantTruth {
    /// `stamp_ns`: simulated time of this state; `seq`: plant tick + 1;
    /// `source_*`: the `ActuatorCommand` applied over the last step.
    pub header: Header,
    /// `source_stamp_ns` of the applied command: the IMU stamp it answered (ns),
    /// so io can measure sensor-to-motor latency.
    pub command_imu_stamp_ns: u64,
    /// Position χ, inertial (e3 down), m.
    pub position_m: [f64; 3],
    /// Velocity v, inertial, m/s.
    pub velocity_mps: [f64; 3],
    /// Attitude quaternion `[w, x, y, z]` (body → inertial).
    pub quaternion_wxyz: [f64; 4],
    /// Angular rate Ω, body frame, rad/s.
    pub angular_rate_rps: [f64; 3],
    /// Thrust actually applied, N.
    pub applied_thrust_n: f64,
    /// Torque actually applied, body frame, N m.
    pub applied_torque_nm: [f64; 3],
    /// Rotor thrusts actually applied (after motor lag), N.
    pub rotor_thrust_n: [f64; 4],
    /// 1 when the vehicle rests on the ground (sim), else 0.
    pub ground_contact: u32,
    /// 1 when the applied command was armed, else 0.
    pub armed: u32,
}

/// An operator position setpoint (operator → guidance).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::PositionSetpoint@v1")]
pub struct PositionSetpoint {
    /// `stamp_ns`: when the operator issued it.
    pub header: Header,
    /// Desired position χd, inertial (e3 down), m.
    pub position_m: [f64; 3],
    /// Desired yaw ψd, rad, in (−π, π].
    pub yaw_rad: f64,
}

/// `GpsFix::fix_type` values (MAVLink's GPS_FIX_TYPE).
pub mod gps_fix_type {
    /// No GPS connected.
    pub const NO_GPS: u32 = 0;
    /// No position information.
    pub const NO_FIX: u32 = 1;
    /// 2D position.
    pub const FIX_2D: u32 = 2;
    /// 3D position.
    pub const FIX_3D: u32 = 3;
}

/// A GNSS fix as the io backend received it (e.g. a simulator's HIL_GPS),
/// io → flight log. Kestrel's controller does not use it (the pose source
/// gives position); it is logged for analysis and for comparing a
/// simulator's GPS with its ground truth. An unknown value is NaN.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::GpsFix@v1")]
pub struct GpsFix {
    /// `stamp_ns`: stack time of the tick at which io sensed the fix;
    /// `source_stamp_ns`: the source's own time of the fix (HIL_GPS
    /// `time_usec` × 1000), ns; `source_seq`: fixes received so far.
    pub header: Header,
    /// Latitude (WGS84), degrees.
    pub latitude_deg: f64,
    /// Longitude (WGS84), degrees.
    pub longitude_deg: f64,
    /// Altitude above mean sea level, m.
    pub altitude_msl_m: f64,
    /// Velocity north, east, down, m/s.
    pub velocity_ned_mps: [f64; 3],
    /// Ground speed, m/s.
    pub ground_speed_mps: f64,
    /// Course over ground, degrees from north (NaN: unknown).
    pub course_deg: f64,
    /// Horizontal dilution of position (unitless; NaN: unknown).
    pub hdop: f64,
    /// Vertical dilution of position (unitless; NaN: unknown).
    pub vdop: f64,
    /// [`gps_fix_type`] value.
    pub fix_type: u32,
    /// Satellites visible (255: unknown).
    pub satellites_visible: u32,
}

/// Rejected inputs of one process by reason (guidance → launcher/recorder),
/// published once when the process exits (topic history 1, so a recorder
/// that drains later still gets it). Counts since the process started.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::RejectCounts@v1")]
pub struct RejectCounts {
    /// `stamp_ns`: when the counts were taken.
    pub header: Header,
    /// Poses marked invalid by their source.
    pub invalid_flag: u64,
    /// Poses with a non-finite position (NaN/inf).
    pub non_finite: u64,
    /// Poses outside the pose gate's bounds.
    pub out_of_bounds: u64,
    /// Poses whose capture stamp lies in the future.
    pub future: u64,
    /// Poses older than the pose gate's maximum age.
    pub too_old: u64,
    /// Poses with a duplicate capture stamp.
    pub duplicate: u64,
    /// Poses whose capture stamp is out of order.
    pub out_of_order: u64,
    /// Poses that jumped beyond the pose gate's maximum jump.
    pub jump: u64,
    /// Rejected operator setpoints (all reasons).
    pub setpoints: u64,
    /// One of [`process_id`] (the reporting process).
    pub process: u32,
    /// OS process id of the reporting process.
    pub pid: u32,
}

impl RejectCounts {
    /// Rejected poses, summed over the reasons.
    pub fn poses(&self) -> u64 {
        self.invalid_flag
            + self.non_finite
            + self.out_of_bounds
            + self.future
            + self.too_old
            + self.duplicate
            + self.out_of_order
            + self.jump
    }

    /// Every rejected input (poses and setpoints).
    pub fn total(&self) -> u64 {
        self.poses() + self.setpoints
    }

    /// `"invalid_flag 0, non_finite 3, ..., jump 0; setpoints 1"`: the text
    /// of the launcher's reliability summary.
    pub fn summary_text(&self) -> String {
        format!(
            "invalid_flag {}, non_finite {}, out_of_bounds {}, future {}, too_old {}, duplicate {}, out_of_order {}, jump {}; setpoints {}",
            self.invalid_flag,
            self.non_finite,
            self.out_of_bounds,
            self.future,
            self.too_old,
            self.duplicate,
            self.out_of_order,
            self.jump,
            self.setpoints
        )
    }
}

/// Process identifiers for [`ProcessStatus::process`] and lockstep acks.
pub mod process_id {
    /// The io process (plant simulator or hardware driver).
    pub const IO: u32 = 0;
    /// The attitude (fast loop) process.
    pub const ATTITUDE: u32 = 1;
    /// The guidance (slow loop) process.
    pub const GUIDANCE: u32 = 2;
    /// The vision (pose ingest) process.
    pub const VISION: u32 = 3;
    /// The launcher / recorder.
    pub const LAUNCHER: u32 = 4;
    /// The optional MAVLink telemetry / ground-station link process.
    pub const TELEMETRY: u32 = 5;
    /// Human-readable name of a process id.
    pub fn name(id: u32) -> &'static str {
        match id {
            IO => "io",
            ATTITUDE => "attitude",
            GUIDANCE => "guidance",
            VISION => "vision",
            LAUNCHER => "launcher",
            TELEMETRY => "telemetry",
            _ => "unknown",
        }
    }
}

/// Length of [`ProcessStatus::last_error`] in bytes.
pub const STATUS_TEXT_LEN: usize = 96;

/// Health report of one process (every process → launcher), published at a
/// low rate (a few Hz).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::ProcessStatus@v1")]
pub struct ProcessStatus {
    /// `stamp_ns`: when the status was taken.
    pub header: Header,
    /// Loop iterations since start.
    pub loop_count: u64,
    /// Iterations whose work took longer than the loop period.
    pub overruns: u64,
    /// Input samples lost or overwritten before being read (sequence gaps).
    pub missed_samples: u64,
    /// Inputs rejected as invalid (all reasons summed).
    pub rejected_inputs: u64,
    /// Failsafe activations since start.
    pub failsafe_events: u64,
    /// Worst input-to-output latency seen so far by this process, ns.
    pub worst_latency_ns: u64,
    /// Achieved loop rate over the last status period, Hz.
    pub achieved_rate_hz: f64,
    /// Configured loop rate, Hz.
    pub configured_rate_hz: f64,
    /// One of [`process_id`].
    pub process: u32,
    /// One of [`mode`].
    pub mode: u32,
    /// OS process id.
    pub pid: u32,
    /// Number of valid bytes in `last_error`.
    pub last_error_len: u32,
    /// Last error or event, UTF-8, not NUL-terminated; `last_error_len` bytes.
    pub last_error: [u8; STATUS_TEXT_LEN],
}

impl Default for ProcessStatus {
    fn default() -> Self {
        Self {
            header: Header::default(),
            loop_count: 0,
            overruns: 0,
            missed_samples: 0,
            rejected_inputs: 0,
            failsafe_events: 0,
            worst_latency_ns: 0,
            achieved_rate_hz: 0.0,
            configured_rate_hz: 0.0,
            process: 0,
            mode: mode::STARTING,
            pid: 0,
            last_error_len: 0,
            last_error: [0; STATUS_TEXT_LEN],
        }
    }
}

impl ProcessStatus {
    /// Store `text` in `last_error`, truncated at a UTF-8 boundary to fit.
    pub fn set_last_error(&mut self, text: &str) {
        let mut n = text.len().min(STATUS_TEXT_LEN);
        while n > 0 && !text.is_char_boundary(n) {
            n -= 1;
        }
        self.last_error = [0; STATUS_TEXT_LEN];
        self.last_error[..n].copy_from_slice(&text.as_bytes()[..n]);
        self.last_error_len = n as u32;
    }

    /// The text in `last_error` (empty if none or not valid UTF-8).
    pub fn last_error(&self) -> &str {
        let n = (self.last_error_len as usize).min(STATUS_TEXT_LEN);
        core::str::from_utf8(&self.last_error[..n]).unwrap_or("")
    }
}

/// Lockstep acknowledgement: `process` has finished all its work for plant
/// tick `tick` (published after its output samples for that tick).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::LockstepAck@v2")]
pub struct LockstepAck {
    /// `stamp_ns`: simulated time of the tick; `seq`: ack sequence.
    pub header: Header,
    /// The plant tick (0-based) this ack completes.
    pub tick: u64,
    /// One of [`process_id`].
    pub process: u32,
    /// Bit set of [`ack_flags`] (0: none).
    pub flags: u32,
}

/// The bits of [`LockstepAck::flags`].
pub mod ack_flags {
    /// The stage after the sender in the tick order has nothing due at this
    /// tick (its node declares `idle_without_input` and the tick is neither
    /// on its period nor brought it a sample): it does not run at this tick,
    /// and the stage after it goes on from this ack.
    pub const NEXT_IDLE: u32 = 1;
}
