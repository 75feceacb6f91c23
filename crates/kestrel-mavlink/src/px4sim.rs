//! PX4's **Simulator MAVLink API** as a Kestrel io backend (`[io] backend =
//! "px4_sim"`): Kestrel is the flight stack, an external simulator (jMAVSim,
//! Gazebo Classic's `mavlink_interface`, a test peer) the world.
//!
//! - In: HIL_SENSOR (#107) → raw [`ImuSample`] (body FRD specific force m/s²,
//!   gyro rad/s, magnetometer gauss; `fields_updated` honoured per sensor);
//!   HIL_STATE_QUATERNION (#115, requested with MAV_CMD_SET_MESSAGE_INTERVAL)
//!   → [`PlantTruth`] (NED = Kestrel's inertial frame, e3 down).
//! - Out: HIL_ACTUATOR_CONTROLS (#93), `controls[motor_order[i]]` = the
//!   normalised command of Kestrel rotor `i` through the rotor model
//!   ([`RotorModel`]); HEARTBEAT with the armed bit (MAV_MODE_FLAG_SAFETY_ARMED)
//!   at the handshake and at least every second of wall time.
//! - Time: [`IoClock::External`]. Tick `k` is the `k`-th HIL_SENSOR after
//!   the first; its stack time is `time_usec − time_usec(first)`, which must
//!   be `k · step` (a lockstep simulator advances exactly one step per
//!   HIL_ACTUATOR_CONTROLS). [`IoBackend::step`] sends the actuator message
//!   and blocks until the next HIL_SENSOR (and, when the truth is streamed
//!   every step, its HIL_STATE_QUATERNION) has arrived: one answer per step.
//! - Faults ([`BackendFault`]): a non-finite or out-of-range sample is
//!   rejected (not published); a repeated `time_usec` is a dropped duplicate;
//!   time going backwards is rejected; a jump of more than one step, or no
//!   sample for `sensor_timeout_ms` of wall time, is a gap (fatal when longer
//!   than the timeout); a closed connection is [`BackendFaultKind::Lost`]
//!   (fatal). After a fatal fault the backend never blocks again.
//!
//! [`Px4SimCodec`] is the pure protocol (no socket, no clock: unit-tested
//! below); [`Px4SimBackend`] adds the TCP stream (either role).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::{Duration, Instant};

use kestrel_bus::msg::{ActuatorCommand, GpsFix, Header, ImuSample, PlantTruth, imu_fields};
use kestrel_config::{Px4SimSection, RotorCurve, TcpRole};
use kestrel_nodes::{BackendFault, BackendFaultKind, IoBackend, IoClock};
use mavlink::MavlinkVersion;
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, HIL_ACTUATOR_CONTROLS_DATA, HIL_GPS_DATA, HIL_SENSOR_DATA,
    HIL_STATE_QUATERNION_DATA, HilActuatorControlsFlags, HilSensorUpdatedFlags, MavAutopilot,
    MavCmd, MavMessage, MavModeFlag, MavState, MavType,
};

use crate::wire::{Reject, encode_frame, frame_len, parse_frame};

/// HIL_SENSOR message id.
pub const ID_HIL_SENSOR: u32 = 107;
/// HIL_STATE_QUATERNION message id.
pub const ID_HIL_STATE_QUATERNION: u32 = 115;
/// HIL_GPS message id.
pub const ID_HIL_GPS: u32 = 113;
const ID_HEARTBEAT: u32 = 0;
/// In realtime, a jump of `time_usec` longer than this is reported as a
/// [`BackendFaultKind::SensorGap`] (shorter ones are a free-running
/// simulator's ordinary missed steps; the tick still follows the world), ms.
pub const REALTIME_GAP_REPORT_MS: u64 = 20;
/// Heartbeat period, wall time (jMAVSim resets the link after 3 s without one).
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(1000);
/// Earth radius of the flat-earth conversion of HIL_STATE_QUATERNION's
/// lat/lon into north/east metres, m (WGS-84 equatorial).
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;
/// Truth altitude above which (e3 down: `z ≥ ground_z − this`) the vehicle
/// counts as on the ground, m.
pub const GROUND_CONTACT_TOLERANCE_M: f64 = 0.01;

/// Rotor model: thrust of one rotor as a function of its normalised command
/// `u ∈ [0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotorModel {
    /// Thrust at `u = 1`, N.
    pub max_thrust_n: f64,
    /// `thrust = max · u` or `max · u²`.
    pub curve: RotorCurve,
    /// `order[i]`: the simulator's `controls[]` index of Kestrel rotor `i`.
    pub order: [u8; 4],
}

impl RotorModel {
    /// Normalised command for a rotor thrust `f` (N): the model's inverse,
    /// clamped to [0, 1]; non-finite → 0 (a NaN never reaches the motors).
    pub fn command(&self, f: f64) -> f32 {
        if !f.is_finite() || f <= 0.0 {
            return 0.0;
        }
        let x = (f / self.max_thrust_n).min(1.0);
        let u = match self.curve {
            RotorCurve::Linear => x,
            RotorCurve::Quadratic => x.sqrt(),
        };
        u as f32
    }

    /// `controls[0..16]` of HIL_ACTUATOR_CONTROLS for Kestrel's rotor
    /// thrusts (N, Kestrel's rotor order); all zero when `armed` is false.
    pub fn controls(&self, rotor_thrust_n: &[f64; 4], armed: bool) -> [f32; 16] {
        let mut c = [0.0f32; 16];
        if armed {
            for (i, f) in rotor_thrust_n.iter().enumerate() {
                c[usize::from(self.order[i] & 3)] = self.command(*f);
            }
        }
        c
    }
}

/// Limits a HIL_SENSOR sample must respect (per axis, absolute).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorLimits {
    /// m/s².
    pub accel_mps2: f64,
    /// rad/s.
    pub gyro_rps: f64,
    /// gauss.
    pub mag_gauss: f64,
}

/// What [`Px4SimCodec::on_sensor`] made of a HIL_SENSOR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorOutcome {
    /// The next step's sample: tick advanced, sample pending for `sense`.
    Accepted,
    /// Dropped, with the fault to report (tick unchanged).
    Dropped(BackendFault),
    /// Accepted, but it skipped `gap_ms` of simulated time (reported).
    AcceptedAfterGap(BackendFault),
}

/// The pure protocol state: stack tick and time from HIL_SENSOR stamps,
/// the pending IMU sample, the newest truth, and message encoding.
#[derive(Debug)]
pub struct Px4SimCodec {
    step_us: u64,
    sensor_timeout_us: u64,
    limits: SensorLimits,
    rotors: RotorModel,
    ground_z_m: f64,
    system_id: u8,
    component_id: u8,
    seq: u8,
    t0_us: Option<u64>,
    last_us: u64,
    tick: u64,
    pending_imu: Option<ImuSample>,
    imu_seq: u64,
    truth: PlantTruth,
    truth_us: Option<u64>,
    origin_latlon: Option<(i32, i32)>,
    /// The newest HIL_GPS not yet sensed, and HIL_GPS messages so far.
    pending_gps: Option<GpsFix>,
    gps_fixes: u64,
    /// The first step after [`Px4SimCodec::restart_time`]: a free-running
    /// simulator may still complete a step of its own there (no gap fault).
    transition: bool,
    /// Realtime (the simulator free-runs): the tick is the world's,
    /// `round((time_usec − first) / step)`, and may skip; only gaps longer
    /// than [`REALTIME_GAP_REPORT_MS`] are reported.
    follow_world_time: bool,
}

impl Px4SimCodec {
    /// A codec for a plant step of `step_ns` (the simulator's step).
    pub fn new(cfg: &Px4SimSection, step_ns: u64, ground_z_m: f64) -> Self {
        Self {
            step_us: (step_ns / 1000).max(1),
            sensor_timeout_us: cfg.sensor_timeout_ms * 1000,
            limits: SensorLimits {
                accel_mps2: cfg.max_accel_mps2,
                gyro_rps: cfg.max_gyro_rps,
                mag_gauss: cfg.max_mag_gauss,
            },
            rotors: RotorModel {
                max_thrust_n: cfg.rotor_max_thrust_n,
                curve: cfg.rotor_curve,
                order: cfg.motor_order,
            },
            ground_z_m,
            system_id: cfg.system_id,
            component_id: cfg.component_id,
            seq: 0,
            t0_us: None,
            last_us: 0,
            tick: 0,
            pending_imu: None,
            imu_seq: 0,
            truth: PlantTruth::default(),
            truth_us: None,
            origin_latlon: None,
            pending_gps: None,
            gps_fixes: 0,
            transition: false,
            follow_world_time: false,
        }
    }

    /// Realtime mode (`Px4SimCodec::follow_world_time`): ticks follow
    /// `time_usec` and may skip (a free-running simulator's missed steps).
    pub fn set_follow_world_time(&mut self, on: bool) {
        self.follow_world_time = on;
    }

    /// Current tick (0 at the first HIL_SENSOR).
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Stack time of the current tick, ns (`tick · step`).
    pub fn time_ns(&self) -> u64 {
        self.tick * self.step_us * 1000
    }

    /// `time_usec` of the newest accepted HIL_SENSOR (None before the first).
    pub fn sensor_time_us(&self) -> Option<u64> {
        self.t0_us.map(|_| self.last_us)
    }

    /// `time_usec` of the newest HIL_STATE_QUATERNION (None before the first).
    pub fn truth_time_us(&self) -> Option<u64> {
        self.truth_us
    }

    /// The rotor model.
    pub fn rotors(&self) -> &RotorModel {
        &self.rotors
    }

    fn fault(kind: BackendFaultKind, fatal: bool) -> BackendFault {
        BackendFault { kind, fatal }
    }

    /// Take one HIL_SENSOR: time checks, then range checks, then the
    /// pending [`ImuSample`] of the new tick.
    pub fn on_sensor(&mut self, d: &HIL_SENSOR_DATA) -> SensorOutcome {
        let mut gap = None;
        match self.t0_us {
            None => {}
            Some(_) if d.time_usec == self.last_us => {
                return SensorOutcome::Dropped(Self::fault(BackendFaultKind::DuplicateStep, false));
            }
            Some(_) if d.time_usec < self.last_us => {
                return SensorOutcome::Dropped(Self::fault(BackendFaultKind::TimeBackwards, false));
            }
            Some(_) if std::mem::take(&mut self.transition) => {}
            Some(_) => {
                let dt = d.time_usec - self.last_us;
                let report_us = if self.follow_world_time {
                    REALTIME_GAP_REPORT_MS * 1000
                } else {
                    self.step_us + self.step_us / 2
                };
                if dt > report_us {
                    let gap_ms = u32::try_from(dt / 1000).unwrap_or(u32::MAX);
                    gap = Some(Self::fault(
                        BackendFaultKind::SensorGap { gap_ms },
                        dt > self.sensor_timeout_us,
                    ));
                }
            }
        }
        let f = d.fields_updated;
        let all = |a: HilSensorUpdatedFlags, b, c| f.contains(a) && f.contains(b) && f.contains(c);
        use HilSensorUpdatedFlags as F;
        let has_acc = all(
            F::HIL_SENSOR_UPDATED_XACC,
            F::HIL_SENSOR_UPDATED_YACC,
            F::HIL_SENSOR_UPDATED_ZACC,
        );
        let has_gyro = all(
            F::HIL_SENSOR_UPDATED_XGYRO,
            F::HIL_SENSOR_UPDATED_YGYRO,
            F::HIL_SENSOR_UPDATED_ZGYRO,
        );
        let has_mag = all(
            F::HIL_SENSOR_UPDATED_XMAG,
            F::HIL_SENSOR_UPDATED_YMAG,
            F::HIL_SENSOR_UPDATED_ZMAG,
        );
        let acc = [f64::from(d.xacc), f64::from(d.yacc), f64::from(d.zacc)];
        let gyro = [f64::from(d.xgyro), f64::from(d.ygyro), f64::from(d.zgyro)];
        let mag = [f64::from(d.xmag), f64::from(d.ymag), f64::from(d.zmag)];
        let ok = |v: &[f64; 3], lim: f64| v.iter().all(|x| x.is_finite() && x.abs() <= lim);
        if (has_acc && !ok(&acc, self.limits.accel_mps2))
            || (has_gyro && !ok(&gyro, self.limits.gyro_rps))
            || (has_mag && !ok(&mag, self.limits.mag_gauss))
        {
            // The step still happened in the world: time advances, nothing is published.
            self.advance(d.time_usec);
            self.pending_imu = None;
            return SensorOutcome::Dropped(Self::fault(BackendFaultKind::SensorRejected, false));
        }
        self.advance(d.time_usec);
        let mut fields = 0;
        if has_gyro {
            fields |= imu_fields::GYRO;
        }
        if has_acc {
            fields |= imu_fields::ACCEL;
        }
        if has_mag {
            fields |= imu_fields::MAG;
        }
        let stamp = self.time_ns();
        self.imu_seq += 1;
        let z = |b: bool, v: [f64; 3]| if b { v } else { [0.0; 3] };
        self.pending_imu = Some(ImuSample {
            header: Header {
                stamp_ns: stamp,
                seq: self.imu_seq,
                source_stamp_ns: stamp,
                source_seq: self.tick + 1,
            },
            publish_ns: stamp,
            quaternion_wxyz: [0.0; 4],
            angular_rate_rps: z(has_gyro, gyro),
            specific_force_mps2: z(has_acc, acc),
            magnetic_field_gauss: z(has_mag, mag),
            fields_updated: fields,
            reserved: 0,
        });
        match gap {
            Some(g) => SensorOutcome::AcceptedAfterGap(g),
            None => SensorOutcome::Accepted,
        }
    }

    /// Forget the time line: the next accepted HIL_SENSOR is tick 0 again.
    pub fn restart_time(&mut self) {
        self.t0_us = None;
        self.tick = 0;
        self.pending_imu = None;
        self.transition = true;
    }

    fn advance(&mut self, time_usec: u64) {
        match self.t0_us {
            None => self.t0_us = Some(time_usec),
            Some(t0) if self.follow_world_time => {
                let k = (time_usec - t0 + self.step_us / 2) / self.step_us;
                self.tick = k.max(self.tick + 1);
            }
            Some(_) => self.tick += 1,
        }
        self.last_us = time_usec;
    }

    /// Take one HIL_STATE_QUATERNION as the truth of the current tick:
    /// attitude, body rates, NED position (lat/lon flat-earth about the first
    /// message's; `alt` is the down position in mm, as jMAVSim sends it),
    /// velocity (cm/s). Non-finite attitude or rates are ignored.
    pub fn on_truth(&mut self, d: &HIL_STATE_QUATERNION_DATA) {
        let q = d.attitude_quaternion.map(f64::from);
        let w = [
            f64::from(d.rollspeed),
            f64::from(d.pitchspeed),
            f64::from(d.yawspeed),
        ];
        if !q.iter().chain(w.iter()).all(|x| x.is_finite()) {
            return;
        }
        let (lat0, lon0) = *self.origin_latlon.get_or_insert((d.lat, d.lon));
        let lat0_rad = (f64::from(lat0) * 1e-7).to_radians();
        let north = (f64::from(d.lat) - f64::from(lat0)) * 1e-7_f64.to_radians() * EARTH_RADIUS_M;
        let east = (f64::from(d.lon) - f64::from(lon0))
            * 1e-7_f64.to_radians()
            * EARTH_RADIUS_M
            * lat0_rad.cos();
        let down = f64::from(d.alt) * 1e-3;
        self.truth.position_m = [north, east, down];
        self.truth.velocity_mps = [
            f64::from(d.vx) * 0.01,
            f64::from(d.vy) * 0.01,
            f64::from(d.vz) * 0.01,
        ];
        self.truth.quaternion_wxyz = q;
        self.truth.angular_rate_rps = w;
        self.truth.ground_contact = u32::from(down >= self.ground_z_m - GROUND_CONTACT_TOLERANCE_M);
        self.truth_us = Some(d.time_usec);
    }

    /// Take one HIL_GPS as the fix to log at the next sensing: degrees from
    /// degE7, m from mm, m/s from cm/s, HDOP/VDOP and course from their
    /// ×100 integers; a field at its "unknown" value (`UINT16_MAX`) is NaN.
    pub fn on_gps(&mut self, d: &HIL_GPS_DATA) {
        let or_nan = |v: u16| {
            if v == u16::MAX {
                f64::NAN
            } else {
                f64::from(v) * 0.01
            }
        };
        self.gps_fixes += 1;
        self.pending_gps = Some(GpsFix {
            header: Header {
                stamp_ns: self.time_ns(),
                seq: self.gps_fixes,
                source_stamp_ns: d.time_usec.saturating_mul(1000),
                source_seq: self.gps_fixes,
            },
            latitude_deg: f64::from(d.lat) * 1e-7,
            longitude_deg: f64::from(d.lon) * 1e-7,
            altitude_msl_m: f64::from(d.alt) * 1e-3,
            velocity_ned_mps: [d.vn, d.ve, d.vd].map(|v| f64::from(v) * 0.01),
            ground_speed_mps: or_nan(d.vel),
            course_deg: or_nan(d.cog),
            hdop: or_nan(d.eph),
            vdop: or_nan(d.epv),
            fix_type: u32::from(d.fix_type),
            satellites_visible: u32::from(d.satellites_visible),
        });
    }

    /// The GPS fix received since the last call (the newest one), if any.
    pub fn take_gps(&mut self) -> Option<GpsFix> {
        self.pending_gps.take()
    }

    /// HIL_GPS messages received so far.
    pub fn gps_fixes(&self) -> u64 {
        self.gps_fixes
    }

    /// The truth of the current tick (stamped with its stack time) and the
    /// pending IMU sample (taken: each sample is sensed once).
    pub fn sense(&mut self, cmd: &ActuatorCommand) -> (PlantTruth, Option<ImuSample>) {
        let mut t = self.truth;
        t.header = Header {
            stamp_ns: self.time_ns(),
            seq: self.tick + 1,
            source_stamp_ns: cmd.header.stamp_ns,
            source_seq: cmd.header.seq,
        };
        t.command_imu_stamp_ns = cmd.header.source_stamp_ns;
        t.armed = cmd.armed;
        if cmd.armed != 0 {
            t.rotor_thrust_n = cmd.rotor_thrust_n.map(|f| {
                f64::from(self.rotors.command(f)).powi(match self.rotors.curve {
                    RotorCurve::Linear => 1,
                    RotorCurve::Quadratic => 2,
                }) * self.rotors.max_thrust_n
            });
            t.applied_thrust_n = t.rotor_thrust_n.iter().sum();
        } else {
            t.rotor_thrust_n = [0.0; 4];
            t.applied_thrust_n = 0.0;
        }
        (t, self.pending_imu.take())
    }

    fn header(&mut self) -> mavlink::MavHeader {
        let h = mavlink::MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        h
    }

    /// HIL_ACTUATOR_CONTROLS for `cmd` (zeros unless armed), MAVLink 2 bytes into `out`.
    pub fn encode_actuators<'a>(
        &mut self,
        out: &'a mut [u8; 280],
        cmd: &ActuatorCommand,
        lockstep: bool,
    ) -> &'a [u8] {
        let armed = cmd.armed != 0;
        let msg = MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: self.last_us,
            flags: if lockstep {
                HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
            } else {
                HilActuatorControlsFlags::empty()
            },
            controls: self.rotors.controls(&cmd.rotor_thrust_n, armed),
            mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            } else {
                MavModeFlag::empty()
            },
            ..Default::default()
        });
        let h = self.header();
        encode_frame(out, MavlinkVersion::V2, h, &msg)
    }

    /// HEARTBEAT (quadrotor, armed bit as given), MAVLink 2 bytes into `out`.
    pub fn encode_heartbeat<'a>(&mut self, out: &'a mut [u8; 280], armed: bool) -> &'a [u8] {
        let mut base =
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_HIL_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            base_mode: base,
            system_status: if armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        });
        let h = self.header();
        encode_frame(out, MavlinkVersion::V2, h, &msg)
    }

    /// COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, µs).
    pub fn encode_truth_request<'a>(
        &mut self,
        out: &'a mut [u8; 280],
        interval_us: f32,
    ) -> &'a [u8] {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            param1: ID_HIL_STATE_QUATERNION as f32,
            param2: interval_us,
            ..Default::default()
        });
        let h = self.header();
        encode_frame(out, MavlinkVersion::V2, h, &msg)
    }
}

/// A byte stream split into MAVLink frames (v1 or v2, CRC checked); bytes
/// that do not frame are skipped up to the next start byte.
#[derive(Debug)]
pub struct FrameReader {
    buf: Box<[u8; 16384]>,
    start: usize,
    end: usize,
    /// Bytes skipped while resynchronising (bad CRC, garbage).
    pub skipped_bytes: u64,
}

impl Default for FrameReader {
    fn default() -> Self {
        Self {
            buf: Box::new([0u8; 16384]),
            start: 0,
            end: 0,
            skipped_bytes: 0,
        }
    }
}

impl FrameReader {
    /// Free space to read into (compacts first).
    pub fn space(&mut self) -> &mut [u8] {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        if self.end == self.buf.len() {
            // A full buffer that never framed: drop it.
            self.skipped_bytes += self.end as u64;
            self.end = 0;
        }
        &mut self.buf[self.end..]
    }

    /// `n` bytes were written into [`FrameReader::space`].
    pub fn filled(&mut self, n: usize) {
        self.end = (self.end + n).min(self.buf.len());
    }

    /// Whether bytes that may hold a frame are buffered.
    pub fn has_frame(&self) -> bool {
        self.end > self.start
    }

    /// The next message of the ids `supported` accepts, if a whole one is buffered.
    pub fn next(&mut self, supported: impl Fn(u32) -> bool + Copy) -> Option<MavMessage> {
        loop {
            let bytes = &self.buf[self.start..self.end];
            let stx = bytes.iter().position(|b| *b == 0xFD || *b == 0xFE)?;
            if stx > 0 {
                self.start += stx;
                self.skipped_bytes += stx as u64;
                continue;
            }
            match parse_frame(bytes, supported) {
                Ok((f, len)) => {
                    self.start += len;
                    return Some(f.message);
                }
                Err(Reject::Truncated { .. }) => return None,
                Err(Reject::UnsupportedMessage { .. }) => match frame_len(bytes) {
                    Ok(len) => self.start += len,
                    Err(_) => return None,
                },
                Err(_) => {
                    self.start += 1;
                    self.skipped_bytes += 1;
                }
            }
        }
    }
}

fn supported(id: u32) -> bool {
    matches!(
        id,
        ID_HIL_SENSOR | ID_HIL_STATE_QUATERNION | ID_HIL_GPS | ID_HEARTBEAT
    )
}

/// The io backend over a TCP connection to the simulator.
#[derive(Debug)]
pub struct Px4SimBackend {
    codec: Px4SimCodec,
    stream: TcpStream,
    reader: FrameReader,
    cmd: ActuatorCommand,
    lockstep: bool,
    truth_every_step: bool,
    sensor_timeout: Duration,
    last_heartbeat: Instant,
    lost: bool,
    /// The connection itself is gone (EOF or a write error).
    link_dead: bool,
    disarm_sent: bool,
    started: bool,
    connect_timeout: Duration,
    truth_interval_us: f32,
    pushback: Option<MavMessage>,
    faults: [Option<BackendFault>; 16],
    fault_head: usize,
    fault_len: usize,
    /// Frames written (actuator messages).
    pub actuator_messages: u64,
}

/// Why the link could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum Px4SimError {
    /// Connecting, accepting or configuring the socket failed.
    #[error("io.px4_sim: {what} {addr}: {source}")]
    Socket {
        /// What was attempted.
        what: &'static str,
        /// `io.px4_sim.address`.
        addr: SocketAddr,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The address does not parse.
    #[error("io.px4_sim.address = \"{0}\": not an IP address and port")]
    Address(String),
    /// No simulator connected within the connect timeout (role listen).
    #[error(
        "io.px4_sim: no simulator connected to {addr} within io.px4_sim.connect_timeout_ms = {ms} ms (start the simulator as a TCP client of this address, or raise the timeout)"
    )]
    NoSensor {
        /// The peer.
        addr: SocketAddr,
        /// The timeout.
        ms: u64,
    },
    /// The connection closed during the handshake.
    #[error("io.px4_sim: {addr} closed the connection during the handshake")]
    Closed {
        /// The peer.
        addr: SocketAddr,
    },
}

impl Px4SimBackend {
    /// Connect (or listen and accept), send the heartbeat and the truth
    /// request, and wait for the first HIL_SENSOR (tick 0) and its truth.
    ///
    /// # Errors
    /// [`Px4SimError`] naming the address and the timeout.
    pub fn open(
        cfg: &Px4SimSection,
        step_ns: u64,
        ground_z_m: f64,
        lockstep: bool,
    ) -> Result<Self, Px4SimError> {
        let addr: SocketAddr = cfg
            .address
            .parse()
            .map_err(|_| Px4SimError::Address(cfg.address.clone()))?;
        let timeout = Duration::from_millis(cfg.connect_timeout_ms);
        let deadline = Instant::now() + timeout;
        let sock = |what, source| Px4SimError::Socket { what, addr, source };
        let stream = match cfg.role {
            TcpRole::Connect => loop {
                match TcpStream::connect_timeout(&addr, Duration::from_millis(500)) {
                    Ok(s) => break s,
                    Err(e) if Instant::now() >= deadline => return Err(sock("connect to", e)),
                    Err(_) => std::thread::sleep(Duration::from_millis(100)),
                }
            },
            TcpRole::Listen => {
                let l = TcpListener::bind(addr).map_err(|e| sock("listen on", e))?;
                l.set_nonblocking(true)
                    .map_err(|e| sock("configure listener on", e))?;
                loop {
                    match l.accept() {
                        Ok((s, _)) => break s,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            if Instant::now() >= deadline {
                                return Err(Px4SimError::NoSensor {
                                    addr,
                                    ms: cfg.connect_timeout_ms,
                                });
                            }
                            std::thread::sleep(Duration::from_millis(20));
                        }
                        Err(e) => return Err(sock("accept on", e)),
                    }
                }
            }
        };
        stream
            .set_nonblocking(false)
            .and_then(|()| stream.set_nodelay(true))
            .and_then(|()| stream.set_write_timeout(Some(Duration::from_millis(1000))))
            .map_err(|e| sock("configure socket to", e))?;
        let step_us = step_ns / 1000;
        let mut codec = Px4SimCodec::new(cfg, step_ns, ground_z_m);
        codec.set_follow_world_time(!lockstep);
        let me = Self {
            codec,
            stream,
            reader: FrameReader::default(),
            cmd: ActuatorCommand::default(),
            lockstep,
            truth_every_step: cfg.truth_interval_ms * 1000.0 <= step_us as f64,
            sensor_timeout: Duration::from_millis(cfg.sensor_timeout_ms),
            last_heartbeat: Instant::now(),
            lost: false,
            link_dead: false,
            disarm_sent: false,
            started: false,
            connect_timeout: timeout,
            truth_interval_us: (cfg.truth_interval_ms * 1000.0) as f32,
            pushback: None,
            faults: [None; 16],
            fault_head: 0,
            fault_len: 0,
            actuator_messages: 0,
        };
        let _ = deadline;
        Ok(me)
    }

    /// The handshake, at the first [`IoBackend::sense`] (so that the
    /// simulator's free-running start does not queue samples while the
    /// other processes start): heartbeat with the armed bit (jMAVSim zeroes
    /// the motors on one without it), the truth request, the first
    /// HIL_SENSOR; in lockstep one zero actuator message stops the
    /// simulator's free run, the samples queued meanwhile are drained and
    /// the newest is tick 0. A failure is a fatal [`BackendFaultKind::Lost`].
    fn start(&mut self) {
        self.started = true;
        let mut buf = [0u8; 280];
        let n = self.codec.encode_heartbeat(&mut buf, true).len();
        let hb = buf;
        self.write(&hb[..n]);
        let n = self
            .codec
            .encode_truth_request(&mut buf, self.truth_interval_us)
            .len();
        let rq = buf;
        self.write(&rq[..n]);
        self.last_heartbeat = Instant::now();
        if !self.wait_step(self.connect_timeout) {
            self.lose();
            return;
        }
        if !self.lockstep {
            return;
        }
        let n = self
            .codec
            .encode_actuators(&mut buf, &ActuatorCommand::default(), true)
            .len();
        let z = buf;
        self.write(&z[..n]);
        let mut newest: Option<HIL_SENSOR_DATA> = None;
        let mut newest_truth: Option<HIL_STATE_QUATERNION_DATA> = None;
        let quiet = Duration::from_millis(100);
        let mut last_data = Instant::now();
        while last_data.elapsed() < quiet && !self.lost {
            while let Some(msg) = self.next_msg() {
                match msg {
                    MavMessage::HIL_SENSOR(d) => {
                        newest = Some(d);
                        last_data = Instant::now();
                    }
                    MavMessage::HIL_STATE_QUATERNION(d) => newest_truth = Some(d),
                    _ => {}
                }
            }
            self.read_some(quiet);
        }
        if let Some(d) = newest {
            self.codec.restart_time();
            self.codec.on_sensor(&d);
        }
        if let Some(d) = newest_truth {
            self.codec.on_truth(&d);
        }
        self.fault_len = 0;
    }

    fn next_msg(&mut self) -> Option<MavMessage> {
        self.pushback.take().or_else(|| self.reader.next(supported))
    }

    /// One read of at most `wait`; `false` when the link is lost.
    fn read_some(&mut self, wait: Duration) -> bool {
        if self
            .stream
            .set_read_timeout(Some(wait.max(Duration::from_millis(1))))
            .is_err()
        {
            self.lose();
            return false;
        }
        let space = self.reader.space();
        match self.stream.read(space) {
            Ok(0) => {
                self.lose();
                false
            }
            Ok(n) => {
                self.reader.filled(n);
                true
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                true
            }
            Err(_) => {
                self.lose();
                false
            }
        }
    }

    /// The protocol state (read only).
    pub fn codec(&self) -> &Px4SimCodec {
        &self.codec
    }

    fn push_fault(&mut self, f: BackendFault) {
        if self.fault_len < self.faults.len() {
            let i = (self.fault_head + self.fault_len) % self.faults.len();
            self.faults[i] = Some(f);
            self.fault_len += 1;
        }
    }

    fn write(&mut self, bytes: &[u8]) {
        if self.lost {
            return;
        }
        if self.stream.write_all(bytes).is_err() {
            self.lost = true;
            self.link_dead = true;
            self.push_fault(BackendFault {
                kind: BackendFaultKind::Lost,
                fatal: true,
            });
        }
    }

    /// Read until the next accepted HIL_SENSOR (and its truth when streamed
    /// every step) or `timeout` of wall time. `false` on timeout or loss.
    fn wait_step(&mut self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut have_sensor = false;
        loop {
            if self.lost {
                return false;
            }
            let truth_ok = !self.truth_every_step
                || self
                    .codec
                    .truth_time_us()
                    .zip(self.codec.sensor_time_us())
                    .is_some_and(|(t, s)| t >= s);
            if have_sensor && truth_ok && (self.lockstep || !self.reader.has_frame()) {
                return true;
            }
            if let Some(msg) = self.next_msg() {
                match msg {
                    MavMessage::HIL_SENSOR(d) if have_sensor && !self.lockstep => {
                        // Realtime: a newer sample is already here: it wins
                        // (no backlog; the tick follows the world's time).
                        if let SensorOutcome::Dropped(f) | SensorOutcome::AcceptedAfterGap(f) =
                            self.codec.on_sensor(&d)
                        {
                            self.push_fault(f);
                        }
                    }
                    MavMessage::HIL_SENSOR(d) if have_sensor => {
                        // The next step's sample before this step's truth:
                        // keep it for the next step, the previous truth stands.
                        self.pushback = Some(MavMessage::HIL_SENSOR(d));
                        return true;
                    }
                    MavMessage::HIL_SENSOR(d) => match self.codec.on_sensor(&d) {
                        SensorOutcome::Accepted => have_sensor = true,
                        SensorOutcome::AcceptedAfterGap(f) => {
                            have_sensor = true;
                            self.push_fault(f);
                            if f.fatal {
                                self.lost = true;
                                return false;
                            }
                        }
                        SensorOutcome::Dropped(f) => {
                            // A rejected sample still was the world's step.
                            if f.kind == BackendFaultKind::SensorRejected {
                                have_sensor = true;
                            }
                            self.push_fault(f);
                        }
                    },
                    MavMessage::HIL_STATE_QUATERNION(d) => self.codec.on_truth(&d),
                    MavMessage::HIL_GPS(d) => self.codec.on_gps(&d),
                    _ => {}
                }
                continue;
            }
            let now = Instant::now();
            if now >= deadline {
                return have_sensor; // a late truth keeps the previous one
            }
            if now.duration_since(self.last_heartbeat) >= HEARTBEAT_PERIOD {
                self.heartbeat();
            }
            if !self.read_some((deadline - now).min(HEARTBEAT_PERIOD)) {
                return false;
            }
        }
    }

    fn lose(&mut self) {
        self.link_dead = true;
        if !self.lost {
            self.lost = true;
            self.push_fault(BackendFault {
                kind: BackendFaultKind::Lost,
                fatal: true,
            });
        }
    }

    fn heartbeat(&mut self) {
        let mut buf = [0u8; 280];
        let armed = self.cmd.armed != 0;
        let n = self.codec.encode_heartbeat(&mut buf, armed).len();
        let bytes = buf;
        self.write(&bytes[..n]);
        self.last_heartbeat = Instant::now();
    }
}

impl IoBackend for Px4SimBackend {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        if !self.started {
            self.start();
        }
        self.codec.sense(&self.cmd)
    }

    fn apply(&mut self, cmd: &ActuatorCommand) {
        self.cmd = *cmd;
    }

    /// Answer the current step with HIL_ACTUATOR_CONTROLS and wait for the
    /// next one (no pacing of its own: the simulator keeps time).
    fn step(&mut self) {
        if !self.started {
            self.start();
        }
        if self.lost {
            // After a fatal fault: one disarmed (all-zero) actuator message
            // if the link still carries it, and never block again.
            if !self.link_dead && !self.disarm_sent {
                self.disarm_sent = true;
                let mut buf = [0u8; 280];
                let n = self
                    .codec
                    .encode_actuators(&mut buf, &ActuatorCommand::default(), self.lockstep)
                    .len();
                let bytes = buf;
                let _ = self.stream.write_all(&bytes[..n]);
            }
            return;
        }
        let mut buf = [0u8; 280];
        let n = self
            .codec
            .encode_actuators(&mut buf, &self.cmd, self.lockstep)
            .len();
        let bytes = buf;
        self.write(&bytes[..n]);
        self.actuator_messages += 1;
        if self.last_heartbeat.elapsed() >= HEARTBEAT_PERIOD {
            self.heartbeat();
        }
        if !self.wait_step(self.sensor_timeout) && !self.lost {
            let gap_ms = u32::try_from(self.sensor_timeout.as_millis()).unwrap_or(u32::MAX);
            self.lost = true;
            self.push_fault(BackendFault {
                kind: BackendFaultKind::SensorGap { gap_ms },
                fatal: true,
            });
        }
    }

    fn tick(&self) -> u64 {
        self.codec.tick()
    }

    fn time_ns(&self) -> u64 {
        self.codec.time_ns()
    }

    fn clock(&self) -> IoClock {
        IoClock::External
    }

    fn gps(&mut self) -> Option<GpsFix> {
        self.codec.take_gps()
    }

    fn fault(&mut self) -> Option<BackendFault> {
        if self.fault_len == 0 {
            return None;
        }
        let f = self.faults[self.fault_head].take();
        self.fault_head = (self.fault_head + 1) % self.faults.len();
        self.fault_len -= 1;
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Px4SimSection {
        Px4SimSection {
            role: TcpRole::Connect,
            address: "127.0.0.1:4560".into(),
            system_id: 1,
            component_id: 1,
            rotor_max_thrust_n: 4.0,
            rotor_curve: RotorCurve::Linear,
            motor_order: [0, 1, 2, 3],
            truth_interval_ms: 4.0,
            connect_timeout_ms: 1000,
            sensor_timeout_ms: 500,
            max_accel_mps2: 160.0,
            max_gyro_rps: 35.0,
            max_mag_gauss: 4.0,
        }
    }

    fn sensor(t_us: u64) -> HIL_SENSOR_DATA {
        HIL_SENSOR_DATA {
            time_usec: t_us,
            xacc: 0.1,
            yacc: -0.2,
            zacc: -9.8,
            xgyro: 0.01,
            ygyro: 0.02,
            zgyro: 0.03,
            xmag: 0.21,
            ymag: 0.0,
            zmag: 0.43,
            fields_updated: HilSensorUpdatedFlags::from_bits_truncate(0x1FFF),
            ..Default::default()
        }
    }

    #[test]
    fn sensor_becomes_a_raw_imu_sample_on_the_step_grid() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        assert_eq!(c.on_sensor(&sensor(1_000_000)), SensorOutcome::Accepted);
        let (_, s) = c.sense(&ActuatorCommand::default());
        let s = s.unwrap();
        assert_eq!(s.header.stamp_ns, 0);
        assert_eq!(s.fields_updated, imu_fields::RAW_IMU);
        assert!((s.specific_force_mps2[2] + 9.8).abs() < 1e-6);
        assert!((s.magnetic_field_gauss[2] - 0.43).abs() < 1e-6);
        // Sensed once only.
        assert!(c.sense(&ActuatorCommand::default()).1.is_none());
        assert_eq!(c.on_sensor(&sensor(1_004_000)), SensorOutcome::Accepted);
        assert_eq!(c.tick(), 1);
        let (t, s) = c.sense(&ActuatorCommand::default());
        assert_eq!(s.unwrap().header.stamp_ns, 4_000_000);
        assert_eq!(t.header.stamp_ns, 4_000_000);
    }

    #[test]
    fn hil_gps_becomes_one_fix_in_si_units_with_unknowns_as_nan() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        assert!(c.take_gps().is_none());
        c.on_sensor(&sensor(1_000_000));
        c.on_sensor(&sensor(1_004_000));
        // jMAVSim's home (Zurich), 488 m MSL, moving north-east and up.
        c.on_gps(&HIL_GPS_DATA {
            time_usec: 1_002_000,
            lat: 473_977_420,
            lon: 85_455_940,
            alt: 488_123,
            eph: 30,
            epv: u16::MAX,
            vel: 141,
            vn: 100,
            ve: 100,
            vd: -50,
            cog: u16::MAX,
            fix_type: 3,
            satellites_visible: 10,
        });
        let f = c.take_gps().unwrap();
        assert_eq!(
            f.header.stamp_ns, 4_000_000,
            "the stack time it was sensed at"
        );
        assert_eq!(f.header.source_stamp_ns, 1_002_000_000);
        assert!((f.latitude_deg - 47.397742).abs() < 1e-9);
        assert!((f.longitude_deg - 8.545594).abs() < 1e-9);
        assert!((f.altitude_msl_m - 488.123).abs() < 1e-9);
        assert_eq!(f.velocity_ned_mps, [1.0, 1.0, -0.5]);
        assert!((f.ground_speed_mps - 1.41).abs() < 1e-12);
        assert!((f.hdop - 0.3).abs() < 1e-12);
        assert!(f.vdop.is_nan() && f.course_deg.is_nan());
        assert_eq!((f.fix_type, f.satellites_visible), (3, 10));
        // Taken once.
        assert!(c.take_gps().is_none());
        assert_eq!(c.gps_fixes(), 1);
    }

    #[test]
    fn the_step_after_a_restart_may_be_long_then_gaps_count_again() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        c.on_sensor(&sensor(100_000));
        c.restart_time();
        assert_eq!(c.on_sensor(&sensor(104_000)), SensorOutcome::Accepted);
        assert_eq!(c.tick(), 0);
        assert_eq!(c.on_sensor(&sensor(112_000)), SensorOutcome::Accepted);
        assert!(matches!(
            c.on_sensor(&sensor(120_000)),
            SensorOutcome::AcceptedAfterGap(BackendFault {
                kind: BackendFaultKind::SensorGap { gap_ms: 8 },
                fatal: false
            })
        ));
    }

    #[test]
    fn realtime_ticks_follow_the_world_clock_and_skip() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        c.set_follow_world_time(true);
        c.on_sensor(&sensor(1_000_000));
        assert_eq!(c.on_sensor(&sensor(1_012_000)), SensorOutcome::Accepted);
        assert_eq!(c.tick(), 3);
        assert_eq!(c.time_ns(), 12_000_000);
        assert!(matches!(
            c.on_sensor(&sensor(1_060_000)),
            SensorOutcome::AcceptedAfterGap(BackendFault {
                kind: BackendFaultKind::SensorGap { gap_ms: 48 },
                fatal: false
            })
        ));
        assert_eq!(c.tick(), 15);
    }

    #[test]
    fn fields_updated_is_honoured_per_sensor() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        let mut d = sensor(10);
        // Accel and gyro only; the mag is NaN but not flagged, so not checked.
        d.fields_updated = HilSensorUpdatedFlags::from_bits_truncate(0x3F);
        d.xmag = f32::NAN;
        assert_eq!(c.on_sensor(&d), SensorOutcome::Accepted);
        let s = c.sense(&ActuatorCommand::default()).1.unwrap();
        assert_eq!(s.fields_updated, imu_fields::GYRO | imu_fields::ACCEL);
        assert_eq!(s.magnetic_field_gauss, [0.0; 3]);
    }

    #[test]
    fn bad_samples_and_bad_time_are_faults_not_samples() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        assert_eq!(c.on_sensor(&sensor(1_000_000)), SensorOutcome::Accepted);
        c.sense(&ActuatorCommand::default());
        let mut nan = sensor(1_004_000);
        nan.ygyro = f32::NAN;
        assert!(matches!(
            c.on_sensor(&nan),
            SensorOutcome::Dropped(BackendFault {
                kind: BackendFaultKind::SensorRejected,
                fatal: false
            })
        ));
        assert!(c.sense(&ActuatorCommand::default()).1.is_none());
        let mut absurd = sensor(1_008_000);
        absurd.zacc = 1e6;
        assert!(matches!(c.on_sensor(&absurd), SensorOutcome::Dropped(_)));
        // Duplicate and backwards.
        assert!(matches!(
            c.on_sensor(&sensor(1_008_000)),
            SensorOutcome::Dropped(BackendFault {
                kind: BackendFaultKind::DuplicateStep,
                ..
            })
        ));
        assert!(matches!(
            c.on_sensor(&sensor(1_000_000)),
            SensorOutcome::Dropped(BackendFault {
                kind: BackendFaultKind::TimeBackwards,
                ..
            })
        ));
        assert_eq!(c.tick(), 2);
        // A 1 s jump: a gap longer than the 500 ms default timeout, fatal.
        match c.on_sensor(&sensor(2_008_000)) {
            SensorOutcome::AcceptedAfterGap(f) => {
                assert_eq!(f.kind, BackendFaultKind::SensorGap { gap_ms: 1000 });
                assert!(f.fatal);
            }
            o => panic!("{o:?}"),
        }
    }

    #[test]
    fn rotor_model_maps_order_and_curve_and_never_passes_nan() {
        let lin = RotorModel {
            max_thrust_n: 4.0,
            curve: RotorCurve::Linear,
            order: [2, 0, 3, 1],
        };
        let c = lin.controls(&[1.0, 2.0, f64::NAN, 8.0], true);
        assert_eq!(&c[..4], &[2.0 / 4.0, 1.0, 0.25, 0.0]);
        assert_eq!(lin.controls(&[1.0; 4], false), [0.0; 16]);
        let quad = RotorModel {
            curve: RotorCurve::Quadratic,
            order: [0, 1, 2, 3],
            ..lin
        };
        assert!((quad.command(1.0) - 0.5).abs() < 1e-6);
        assert_eq!(quad.command(-1.0), 0.0);
    }

    #[test]
    fn truth_from_hil_state_quaternion_in_ned() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        let mut d = HIL_STATE_QUATERNION_DATA {
            time_usec: 5,
            attitude_quaternion: [1.0, 0.0, 0.0, 0.0],
            lat: 473_977_420,
            lon: 85_455_940,
            alt: 0,
            ..Default::default()
        };
        c.on_truth(&d);
        let (t, _) = c.sense(&ActuatorCommand::default());
        assert_eq!(t.ground_contact, 1);
        // 1e-5 deg north = 1.113 m; alt = down in mm; 150 cm/s east.
        d.lat += 100;
        d.alt = -1500;
        d.vy = 150;
        c.on_truth(&d);
        let (t, _) = c.sense(&ActuatorCommand::default());
        assert!(
            (t.position_m[0] - 1.1132).abs() < 1e-3,
            "{:?}",
            t.position_m
        );
        assert!((t.position_m[2] + 1.5).abs() < 1e-9);
        assert!((t.velocity_mps[1] - 1.5).abs() < 1e-9);
        assert_eq!(t.ground_contact, 0);
    }

    #[test]
    fn frames_round_trip_through_the_reader_with_garbage_between() {
        let mut c = Px4SimCodec::new(&cfg(), 4_000_000, 0.0);
        let mut out = [0u8; 280];
        let mut stream = vec![0x00, 0x13, 0xFD];
        stream.extend_from_slice(c.encode_heartbeat(&mut out, true));
        let cmd = ActuatorCommand {
            armed: 1,
            rotor_thrust_n: [1.96; 4],
            ..Default::default()
        };
        stream.extend_from_slice(c.encode_actuators(&mut out, &cmd, true));
        let mut r = FrameReader::default();
        let sp = r.space();
        sp[..stream.len()].copy_from_slice(&stream);
        r.filled(stream.len());
        let all = |_| true;
        assert!(
            matches!(r.next(all), Some(MavMessage::HEARTBEAT(h)) if h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))
        );
        match r.next(all) {
            Some(MavMessage::HIL_ACTUATOR_CONTROLS(a)) => {
                assert!((a.controls[0] - 0.49).abs() < 1e-6);
                assert!(
                    a.flags
                        .contains(HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)
                );
            }
            o => panic!("{o:?}"),
        }
        assert!(r.next(all).is_none());
    }
}
