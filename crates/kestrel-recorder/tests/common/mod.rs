//! Test helpers shared by the recorder's integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::*;
use kestrel_recorder::*;

pub fn hdr(stamp: u64, seq: u64) -> Header {
    Header {
        stamp_ns: stamp,
        seq,
        source_stamp_ns: stamp.saturating_sub(1_234),
        source_seq: seq.saturating_sub(1),
    }
}

/// One of every message, with distinct non-default values in every field.
#[derive(Debug, Clone)]
pub struct AllMessages {
    pub imu: ImuSample,
    pub pose: PoseSample,
    pub att: AttitudeSetpoint,
    pub cmd: ActuatorCommand,
    pub truth: PlantTruth,
    pub pos: PositionSetpoint,
    pub status: ProcessStatus,
    pub ack: LockstepAck,
    pub event: LogEvent,
    pub gps: GpsFix,
}

/// Messages in one [`AllMessages`] set (one per topic).
pub const SET: usize = Topic::ALL.len();

pub fn all_messages(t: u64, seq: u64, x: f64) -> AllMessages {
    let mut status = ProcessStatus {
        header: hdr(t + 9, seq),
        loop_count: seq * 10,
        overruns: 3,
        missed_samples: 4,
        rejected_inputs: 5,
        failsafe_events: 6,
        worst_latency_ns: 777_000,
        achieved_rate_hz: 999.5 + x,
        configured_rate_hz: 1000.0,
        process: process_id::ATTITUDE,
        mode: mode::FAILSAFE,
        pid: 4242,
        ..ProcessStatus::default()
    };
    status.set_last_error("pose timeout → hover (ü)");
    AllMessages {
        imu: ImuSample {
            header: hdr(t, seq),
            publish_ns: t + 500,
            quaternion_wxyz: [0.5 + x, -0.5, 0.25, -0.125],
            angular_rate_rps: [x, -x * 2.0, 1e-300],
            specific_force_mps2: [0.1 * x, -0.2, -9.81],
            magnetic_field_gauss: [0.21, -x, 0.43],
            fields_updated: 0b1111,
            reserved: 7,
        },
        pose: PoseSample {
            header: hdr(t + 1, seq),
            receive_ns: t + 20_000_000,
            position_m: [1.0 + x, -2.5, -3.75],
            quaternion_wxyz: [1.0, 0.0, -0.0, 0.1 * x],
            position_std_m: 0.003,
            valid: pose_validity::VALID,
            has_attitude: 1,
        },
        att: AttitudeSetpoint {
            header: hdr(t + 2, seq),
            thrust_n: 9.81 * (1.0 + x),
            thrust_vector_n: [0.1, -0.2, -9.81],
            rd_row_major: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0 + x],
            omega_d_rps: [0.01, 0.02, -0.03],
            position_error_m: [x, 0.5, -0.5],
            virtual_state_m: [-x, 1.5, 2.5],
            yaw_d_rad: std::f64::consts::PI,
            limit_flags: limit_flags::TILT | limit_flags::THRUST_MAX,
            mode: mode::NORMAL,
        },
        cmd: ActuatorCommand {
            header: hdr(t + 3, seq),
            setpoint_stamp_ns: t + 2,
            setpoint_seq: seq,
            pose_stamp_ns: t + 1,
            thrust_n: 12.5 + x,
            torque_nm: [0.001, -0.002, 0.0005],
            rotor_thrust_n: [3.0, 3.1, 3.2, 3.3 + x],
            armed: 1,
            mode: mode::NORMAL,
            saturation_flags: saturation_flags::ROTOR | saturation_flags::YAW_REDUCED,
            reserved: 0,
            attitude_wxyz: [0.99, 0.01, -0.02, 0.03 * x],
            angular_rate_rps: [0.4, -0.5, 0.6 + x],
            gyro_bias_estimate_rps: [1e-3, -2e-3, 3e-3],
        },
        truth: PlantTruth {
            header: hdr(t + 4, seq + 1),
            command_imu_stamp_ns: t,
            position_m: [0.1, 0.2, -1.0 - x],
            velocity_mps: [0.01, -0.02, 0.03],
            quaternion_wxyz: [0.9, 0.1, 0.2, 0.3],
            angular_rate_rps: [-0.1, 0.2, -0.3 * x],
            applied_thrust_n: 12.0,
            applied_torque_nm: [1e-3, 2e-3, 3e-3],
            rotor_thrust_n: [2.9, 3.0, 3.1, 3.2],
            ground_contact: 0,
            armed: 1,
        },
        pos: PositionSetpoint {
            header: hdr(t + 5, seq),
            position_m: [1.0, 2.0, -3.0 * x],
            yaw_rad: -1.0,
        },
        status,
        ack: LockstepAck {
            header: hdr(t + 6, seq),
            tick: seq * 5,
            process: process_id::VISION,
            flags: 0,
        },
        event: LogEvent {
            stamp_ns: t + 7,
            level: EventLevel::Warn,
            process: process_id::GUIDANCE,
            kind: "failsafe".into(),
            text: format!("pose lost at seq {seq}, \"hold\""),
        },
        gps: GpsFix {
            header: hdr(t + 8, seq),
            latitude_deg: 47.397742 + x * 1e-6,
            longitude_deg: 8.545594 - x * 1e-6,
            altitude_msl_m: 488.0 + x,
            velocity_ned_mps: [0.5 + x, -0.25, 0.125],
            ground_speed_mps: 0.56 + x,
            course_deg: 333.4,
            hdop: 0.3,
            vdop: 0.4,
            fix_type: gps_fix_type::FIX_3D,
            satellites_visible: 10,
        },
    }
}

pub fn record_all(r: &mut FlightRecorder, m: &AllMessages) {
    r.record(&m.imu).unwrap();
    r.record(&m.pose).unwrap();
    r.record(&m.att).unwrap();
    r.record(&m.cmd).unwrap();
    r.record(&m.truth).unwrap();
    r.record(&m.pos).unwrap();
    r.record(&m.status).unwrap();
    r.record(&m.ack).unwrap();
    r.record_event(&m.event).unwrap();
    r.record(&m.gps).unwrap();
}

/// Decode `v` (a message of `topic` in the JSON form) into its struct and
/// assert it equals the one of `m` on that topic. Returns the topic's index.
pub fn assert_matches(topic: &str, v: &serde_json::Value, m: &AllMessages) -> usize {
    let t = Topic::from_name(topic).unwrap_or_else(|| panic!("unknown topic {topic}"));
    match t {
        Topic::Imu => assert_eq!(decode::<ImuSample>(v).unwrap(), m.imu),
        Topic::Pose => assert_eq!(decode::<PoseSample>(v).unwrap(), m.pose),
        Topic::AttitudeSetpoint => assert_eq!(decode::<AttitudeSetpoint>(v).unwrap(), m.att),
        Topic::ActuatorCommand => assert_eq!(decode::<ActuatorCommand>(v).unwrap(), m.cmd),
        Topic::PlantTruth => assert_eq!(decode::<PlantTruth>(v).unwrap(), m.truth),
        Topic::PositionSetpoint => assert_eq!(decode::<PositionSetpoint>(v).unwrap(), m.pos),
        Topic::Status => assert_eq!(decode::<ProcessStatus>(v).unwrap(), m.status),
        Topic::LockstepAck => assert_eq!(decode::<LockstepAck>(v).unwrap(), m.ack),
        Topic::Event => assert_eq!(decode::<LogEvent>(v).unwrap(), m.event),
        Topic::Gps => assert_eq!(decode::<GpsFix>(v).unwrap(), m.gps),
    }
    t.index()
}

/// The MCAP (log time, publish time, sequence) of `m`'s message on `topic`.
pub fn times_of(t: Topic, m: &AllMessages) -> (u64, u64, u32) {
    fn f<T: Recordable>(x: &T) -> (u64, u64, u32) {
        (x.log_time_ns(), x.publish_time_ns(), x.sequence())
    }
    match t {
        Topic::Imu => f(&m.imu),
        Topic::Pose => f(&m.pose),
        Topic::AttitudeSetpoint => f(&m.att),
        Topic::ActuatorCommand => f(&m.cmd),
        Topic::PlantTruth => f(&m.truth),
        Topic::PositionSetpoint => f(&m.pos),
        Topic::Status => f(&m.status),
        Topic::LockstepAck => f(&m.ack),
        Topic::Event => f(&m.event),
        Topic::Gps => f(&m.gps),
    }
}

/// The deterministic message sets the tests write: set `k` of a run.
pub fn set(k: u64) -> AllMessages {
    all_messages(1_000_000 * k + 17, k + 1, k as f64 * 0.37 - 3.0)
}
