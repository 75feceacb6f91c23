//! The message mix of a 30 s lockstep paper flight (1 kHz plant, IMU and
//! attitude loop, 50 Hz camera and guidance, three lockstep acks per tick,
//! a status per process every 0.25 s), with smooth signals plus sensor-like
//! noise in every mantissa so compression is not flattered. Shared by the
//! size test and the criterion bench.
#![allow(dead_code)]

use kestrel_bus::msg::*;
use kestrel_recorder::{FlightRecorder, RecorderError};

/// Deterministic noise in [-1, 1).
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// Plant ticks of the 30 s flight.
pub const TICKS: u64 = 30_000;

/// Messages one tick `k` of the mix produces.
pub fn tick_messages(k: u64) -> u64 {
    let mut n = 3 + 3;
    if k.is_multiple_of(20) {
        n += 2;
    }
    if k.is_multiple_of(250) {
        n += 5;
    }
    n
}

/// Record plant tick `k` (0-based) of the mix: returns the messages written.
pub fn record_tick(r: &mut FlightRecorder, k: u64) -> Result<u64, RecorderError> {
    let mut noise = Noise(k.wrapping_mul(0x9E3779B97F4A7C15) | 1);
    let t = k * 1_000_000;
    let s = k as f64 * 1e-3;
    let h = |stamp, seq, src_stamp, src_seq| Header {
        stamp_ns: stamp,
        seq,
        source_stamp_ns: src_stamp,
        source_seq: src_seq,
    };
    let mut e = |scale: f64| scale * noise.next();
    let pos = [
        (s * 0.3).sin() + e(1e-4),
        (s * 0.2).cos() - 1.0 + e(1e-4),
        -1.0 - 0.1 * s.min(3.0) + e(1e-4),
    ];
    let q = [
        0.999 + e(1e-5),
        0.01 * (s * 2.0).sin() + e(1e-5),
        0.01 * (s * 1.7).cos() + e(1e-5),
        0.001 + e(1e-5),
    ];
    let w = [e(0.02), e(0.02), e(0.01)];
    let truth = PlantTruth {
        header: h(t, k + 1, t.saturating_sub(1_000_000), k),
        command_imu_stamp_ns: t.saturating_sub(1_000_000),
        position_m: pos,
        velocity_mps: [e(0.1), e(0.1), e(0.05)],
        quaternion_wxyz: q,
        angular_rate_rps: w,
        applied_thrust_n: 9.81 * 0.5 + e(0.01),
        applied_torque_nm: [e(1e-3), e(1e-3), e(1e-4)],
        rotor_thrust_n: [1.2 + e(0.01), 1.2 + e(0.01), 1.2 + e(0.01), 1.2 + e(0.01)],
        ground_contact: 0,
        armed: 1,
    };
    let imu = ImuSample {
        header: h(t, k + 1, t, k + 1),
        publish_ns: t,
        quaternion_wxyz: [q[0] + e(1e-4), q[1] + e(1e-4), q[2] + e(1e-4), q[3]],
        angular_rate_rps: [w[0] + e(1e-3), w[1] + e(1e-3), w[2] + e(1e-3)],
        ..ImuSample::default()
    };
    let cmd = ActuatorCommand {
        header: h(t + 50_000, k + 1, t, k + 1),
        setpoint_stamp_ns: t - t % 20_000_000,
        setpoint_seq: k / 20 + 1,
        pose_stamp_ns: t - t % 20_000_000,
        thrust_n: 4.9 + e(0.05),
        torque_nm: [e(1e-3), e(1e-3), e(1e-4)],
        rotor_thrust_n: [1.2 + e(0.02), 1.2 + e(0.02), 1.2 + e(0.02), 1.2 + e(0.02)],
        armed: 1,
        mode: mode::NORMAL,
        saturation_flags: 0,
        reserved: 0,
        ..ActuatorCommand::default()
    };
    r.record(&truth)?;
    r.record(&imu)?;
    r.record(&cmd)?;
    if k.is_multiple_of(20) {
        let j = k / 20 + 1;
        r.record(&PoseSample {
            header: h(t, j, t, k + 1),
            receive_ns: t,
            position_m: [pos[0] + e(1e-3), pos[1] + e(1e-3), pos[2] + e(1e-3)],
            quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            position_std_m: 0.0,
            valid: 1,
            has_attitude: 0,
        })?;
        r.record(&AttitudeSetpoint {
            header: h(t + 100_000, j, t, j),
            thrust_n: 4.9 + e(0.05),
            thrust_vector_n: [e(0.1), e(0.1), -4.9 + e(0.05)],
            rd_row_major: [
                1.0 + e(1e-4),
                e(1e-3),
                e(1e-3),
                e(1e-3),
                1.0 + e(1e-4),
                e(1e-3),
                e(1e-3),
                e(1e-3),
                1.0 + e(1e-4),
            ],
            omega_d_rps: [e(1e-2), e(1e-2), e(1e-3)],
            position_error_m: [e(0.5), e(0.5), e(0.5)],
            virtual_state_m: [e(0.5), e(0.5), e(0.5)],
            yaw_d_rad: 0.0,
            limit_flags: 0,
            mode: mode::NORMAL,
        })?;
    }
    if k.is_multiple_of(250) {
        for p in 0..5 {
            let mut st = ProcessStatus {
                header: h(t, k / 250 + 1, 0, 0),
                loop_count: k,
                achieved_rate_hz: 1000.0 + e(1.0),
                configured_rate_hz: 1000.0,
                worst_latency_ns: 120_000 + (e(1e4) as i64).unsigned_abs(),
                process: p,
                mode: mode::NORMAL,
                pid: 4000 + p,
                ..ProcessStatus::default()
            };
            st.set_last_error("");
            r.record(&st)?;
        }
    }
    for p in [
        process_id::VISION,
        process_id::GUIDANCE,
        process_id::ATTITUDE,
    ] {
        r.record(&LockstepAck {
            header: h(t, k + 1, t, k + 1),
            tick: k,
            process: p,
            flags: 0,
        })?;
    }
    Ok(tick_messages(k))
}
