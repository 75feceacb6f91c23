//! The Linux hardware io backend (`[io] backend = "linux"`): a real IMU through
//! the Industrial I/O buffer interface and real ESCs through PWM sysfs, both
//! from [`kestrel_hw`], behind [`IoBackend`].
//!
//! **Clock.** [`IoClock::Driver`]: the driver paces ticks of `plant.step_hz`
//! (on absolute deadlines in realtime); each [`IoBackend::sense`] takes the IIO
//! scans that arrived since the last one (non-blocking) and publishes the
//! newest. Tick `k` is at stack time `k · step_ns`. The IIO timestamp channel
//! (`CLOCK_MONOTONIC`, set through `current_timestamp_clock`) is mapped onto
//! that line by the epoch: the monotonic time of tick 0, taken at the first
//! `sense` (`now − k · step_ns`, so within the scheduling jitter of that
//! call) or set with [`LinuxIo::set_epoch_ns`]. A scan stamped before the
//! epoch is dropped (it belongs to before the flight); a stamp later than the
//! tick (jitter) is clamped to the tick's time so a sample never claims to be
//! from the future.
//!
//! **IMU sample.** `fields_updated = GYRO | ACCEL` (`| MAG` with
//! `io.linux.imu.magnetometer`): gyro rad/s, accelerometer specific force
//! m/s², magnetometer gauss, body frame FRD through `io.linux.imu.axes`; the
//! quaternion is zero (the attitude estimator of `kestrel-estimator` in the
//! attitude node turns the raw sample into attitude). A sample outside the
//! sensors' physical range ([`MAX_GYRO_RPS`], [`MAX_ACCEL_MPS2`]) is not
//! published ([`BackendFaultKind::SensorRejected`], not fatal); a stamp not
//! newer than the last is dropped ([`BackendFaultKind::TimeBackwards`] /
//! [`BackendFaultKind::DuplicateStep`], not fatal).
//!
//! **No ground truth.** Hardware has none: the [`PlantTruth`] published every
//! tick carries the header (stamp, seq, the applied command), the rotor
//! thrusts sent to the ESCs (`rotor_thrust_n`, their sum in
//! `applied_thrust_n`, zeros while disarmed) and `armed`; position, velocity,
//! rate and torque are zero and the quaternion is all zeros — not a rotation,
//! the marker [`has_ground_truth`] tests for. The config refuses
//! `vision.source = "sim"` with this backend (the simulated camera would see
//! the zeros); in-process test harnesses give guidance poses of their own.
//!
//! **Motors.** [`IoBackend::apply`] latches the command; [`IoBackend::step`]
//! writes the ESCs when a new command was latched: an armed command arms the
//! outputs once the safe pulse has been output for `io.linux.pwm.arm_delay_ms`
//! (until then the safe pulse stays; the arming sequence), then maps
//! `rotor_thrust_n` through the thrust curve and the motor map; a disarmed
//! command puts every motor to the safe pulse. A fatal fault (IMU gap: no
//! accepted scan stamped within `io.linux.imu.gap_timeout_ms` before the tick —
//! measured to the scans' own stamps, so a stall of io that the driver catches
//! up is not a gap —, a failed IIO read, a refused PWM write)
//! puts the safe pulse on every motor at once and for good. Dropping the
//! backend (normal exit, the io process ending on SIGTERM, an unwinding
//! panic) outputs the safe pulse too ([`kestrel_hw::pwm::EscOutputs`]'s
//! `Drop`); SIGKILL runs no code and the ESCs keep the last pulse (see
//! `kestrel_hw::pwm` and the systemd unit's `ExecStopPost=`).
//!
//! The hot path (`sense`/`step`) does not allocate: scans decode into a
//! buffer allocated at open, duty cycles go out through attributes opened once,
//! faults go into a fixed queue.

use crate::io::{BackendFault, BackendFaultKind, IoBackend, IoClock};
use kestrel_bus::msg::{ActuatorCommand, Header, ImuSample, PlantTruth, imu_fields};
use kestrel_hw::HwError;
use kestrel_hw::LinuxIoConfig;
use kestrel_hw::iio::{ImuCapture, ImuReading, TESLA_PER_GAUSS};
use kestrel_hw::pwm::{ArmState, EscOutputs};
use kestrel_hw::sysfs::Sysfs;

/// Largest accepted gyro reading per axis, rad/s (≈ 4000 °/s, twice the
/// usual ±2000 °/s full scale).
pub const MAX_GYRO_RPS: f64 = 70.0;
/// Largest accepted accelerometer reading per axis, m/s² (32 g).
pub const MAX_ACCEL_MPS2: f64 = 32.0 * 9.806_65;
/// Most scans taken per `sense` (the rest stay in the kernel buffer).
const MAX_SCANS_PER_SENSE: usize = 256;
const FAULT_QUEUE: usize = 8;

/// `false` for a [`PlantTruth`] without ground truth (the hardware backend's:
/// all-zero quaternion, not a rotation).
pub fn has_ground_truth(t: &PlantTruth) -> bool {
    t.quaternion_wxyz.iter().any(|v| *v != 0.0)
}

/// Counters of the hardware backend.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinuxIoCounters {
    /// Scans read from the IIO device.
    pub scans: u64,
    /// IMU samples published.
    pub published: u64,
    /// Scans not published because a newer one arrived in the same tick.
    pub superseded: u64,
    /// Scans stamped before the epoch (before the flight).
    pub before_epoch: u64,
    /// Scans rejected (range, time).
    pub rejected: u64,
    /// Duty-cycle updates written (commands applied to the ESCs).
    pub pwm_updates: u64,
}

/// Linux hardware io backend (see the module docs).
#[derive(Debug)]
pub struct LinuxIo {
    imu: ImuCapture,
    esc: EscOutputs,
    curve: Vec<[f64; 2]>,
    magnetometer: bool,
    step_ns: u64,
    tick: u64,
    epoch_ns: Option<i64>,
    gap_timeout_ns: u64,
    /// Stack time of the newest accepted scan (its mapped IIO stamp), ns.
    last_rx_ns: u64,
    /// Mapped (unclamped) stamp of the newest accepted scan, ns.
    last_stamp_ns: Option<u64>,
    latched: ActuatorCommand,
    pending: bool,
    sent_n: [f64; 4],
    lost: bool,
    imu_seq: u64,
    faults: [Option<BackendFault>; FAULT_QUEUE],
    counters: LinuxIoCounters,
}

fn errno_of(e: &HwError) -> i32 {
    let src = match e {
        HwError::Capture { source, .. }
        | HwError::Write { source, .. }
        | HwError::Read { source, .. }
        | HwError::Missing { source, .. } => source,
        _ => return libc_eio(),
    };
    src.raw_os_error().unwrap_or_else(libc_eio)
}

/// Linux errno values (asm-generic/errno-base.h).
const EIO: i32 = 5;
const ENXIO: i32 = 6;
const ENODEV: i32 = 19;

fn libc_eio() -> i32 {
    EIO
}

/// ENODEV / ENXIO: the device went away.
fn is_gone(errno: i32) -> bool {
    errno == ENODEV || errno == ENXIO
}

impl LinuxIo {
    /// Open the PWM outputs first (every motor to the safe pulse, the arming
    /// delay starts), then the IIO IMU, for a stack ticking every `step_ns`.
    /// Nothing is armed.
    ///
    /// # Errors
    /// An invalid `[io.linux]`, a missing device or attribute, a channel
    /// layout Kestrel cannot use, an unparsable scale, a PWM channel that
    /// refuses a value: the error names the path or the field.
    pub fn open<S: Sysfs + Clone + 'static>(
        cfg: &LinuxIoConfig,
        step_ns: u64,
        sysfs: S,
    ) -> Result<Self, HwError> {
        cfg.validate()?;
        if step_ns == 0 {
            return Err(HwError::Config {
                field: "plant.step_hz".into(),
                value: "0 ns step".into(),
                message: "the io tick must be longer than 0 ns".into(),
            });
        }
        let esc = EscOutputs::open(&cfg.pwm, &cfg.device_root, &sysfs)?;
        let imu = ImuCapture::open(cfg, Box::new(sysfs))?;
        Ok(Self {
            imu,
            esc,
            curve: cfg.pwm.thrust_curve.clone(),
            magnetometer: cfg.imu.magnetometer,
            step_ns,
            tick: 0,
            epoch_ns: None,
            gap_timeout_ns: (cfg.imu.gap_timeout_ms * 1e6).round() as u64,
            last_rx_ns: 0,
            last_stamp_ns: None,
            latched: ActuatorCommand::default(),
            pending: false,
            sent_n: [0.0; 4],
            lost: false,
            imu_seq: 0,
            faults: [None; FAULT_QUEUE],
            counters: LinuxIoCounters::default(),
        })
    }

    /// Set the IIO timestamp (ns, the device's clock) of stack time 0, e.g.
    /// when the driver's epoch is known or in a test harness whose emulated
    /// device stamps scans in stack time (then 0).
    pub fn set_epoch_ns(&mut self, epoch_ns: i64) {
        self.epoch_ns = Some(epoch_ns);
    }

    /// The epoch in use (`None` before the first `sense`).
    pub fn epoch_ns(&self) -> Option<i64> {
        self.epoch_ns
    }

    /// Counters.
    pub fn counters(&self) -> LinuxIoCounters {
        self.counters
    }

    /// The ESC outputs' state.
    pub fn arm_state(&self) -> ArmState {
        self.esc.state()
    }

    /// `true` once a fatal fault put the motors to safe for good.
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    fn push_fault(&mut self, kind: BackendFaultKind, fatal: bool) {
        if let Some(slot) = self.faults.iter_mut().find(|f| f.is_none()) {
            *slot = Some(BackendFault { kind, fatal });
        }
    }

    /// A fatal fault: motors to the safe pulse now and for good.
    fn fail(&mut self, kind: BackendFaultKind) {
        let _ = self.esc.failsafe();
        self.sent_n = [0.0; 4];
        if !self.lost {
            self.lost = true;
            self.push_fault(kind, true);
        }
    }

    fn accept(&mut self, r: &ImuReading, now_t: u64, epoch: i64) -> Option<ImuSample> {
        if r.timestamp_ns < epoch {
            self.counters.before_epoch += 1;
            return None;
        }
        // The time line is checked on the device's own stamps; only the published stamp
        // is clamped to the tick (strictly increasing too: the tick and the mapped stamp
        // both exceed the last published one).
        let mapped = (r.timestamp_ns - epoch) as u64;
        let stamp = mapped.min(now_t);
        if let Some(last) = self.last_stamp_ns
            && mapped <= last
        {
            self.counters.rejected += 1;
            let kind = if mapped == last {
                BackendFaultKind::DuplicateStep
            } else {
                BackendFaultKind::TimeBackwards
            };
            self.push_fault(kind, false);
            return None;
        }
        let in_range = |v: &[f64; 3], max: f64| v.iter().all(|x| x.is_finite() && x.abs() <= max);
        let mag_ok = r.magn_t.is_none_or(|m| m.iter().all(|x| x.is_finite()));
        if !(in_range(&r.gyro_rps, MAX_GYRO_RPS)
            && in_range(&r.accel_mps2, MAX_ACCEL_MPS2)
            && mag_ok)
        {
            self.counters.rejected += 1;
            self.push_fault(BackendFaultKind::SensorRejected, false);
            return None;
        }
        self.last_stamp_ns = Some(mapped);
        // The gap is measured to the newest accepted scan's own stamp (not to the tick
        // that read it): after a stall of io the driver runs the missed ticks back to
        // back, the first one drains the scans of the whole stall, and the rest must not
        // see a gap the IMU never had.
        self.last_rx_ns = self.last_rx_ns.max(mapped);
        let mut sample = self.accept_unchecked(r, r.timestamp_ns - stamp as i64);
        sample.publish_ns = now_t;
        Some(sample)
    }

    /// The sample of `r` stamped `r.timestamp_ns − epoch` (no checks), published then.
    fn accept_unchecked(&mut self, r: &ImuReading, epoch: i64) -> ImuSample {
        let stamp = (r.timestamp_ns - epoch).max(0) as u64;
        self.imu_seq += 1;
        let mut fields = imu_fields::GYRO | imu_fields::ACCEL;
        let mut mag = [0.0; 3];
        if self.magnetometer
            && let Some(m) = r.magn_t
        {
            fields |= imu_fields::MAG;
            mag = [
                m[0] / TESLA_PER_GAUSS,
                m[1] / TESLA_PER_GAUSS,
                m[2] / TESLA_PER_GAUSS,
            ];
        }
        ImuSample {
            header: Header {
                stamp_ns: stamp,
                seq: self.imu_seq,
                source_stamp_ns: stamp,
                source_seq: stamp / self.step_ns + 1,
            },
            publish_ns: stamp,
            quaternion_wxyz: [0.0; 4],
            angular_rate_rps: r.gyro_rps,
            specific_force_mps2: r.accel_mps2,
            magnetic_field_gauss: mag,
            fields_updated: fields,
            reserved: 0,
        }
    }

    fn truth(&self, now_t: u64) -> PlantTruth {
        let armed = self.esc.state() == ArmState::Armed && !self.lost;
        let rotor = if armed { self.sent_n } else { [0.0; 4] };
        PlantTruth {
            header: Header {
                stamp_ns: now_t,
                seq: self.tick + 1,
                source_stamp_ns: self.latched.header.stamp_ns,
                source_seq: self.latched.header.seq,
            },
            command_imu_stamp_ns: self.latched.header.source_stamp_ns,
            position_m: [0.0; 3],
            velocity_mps: [0.0; 3],
            quaternion_wxyz: [0.0; 4],
            angular_rate_rps: [0.0; 3],
            applied_thrust_n: rotor.iter().sum(),
            applied_torque_nm: [0.0; 3],
            rotor_thrust_n: rotor,
            ground_contact: 0,
            armed: u32::from(armed),
        }
    }

    /// The vehicle on the stand, before the flight's clock starts (the realtime
    /// driver's `hold_on_stand`, which overwrites every stamp with its own
    /// deadline): the newest scan in range, stamped 0, with no time-line or gap
    /// checks and without touching the epoch; the truth of tick 0. A failed read
    /// is fatal as in flight (motors safe; the queued fault ends the flight at
    /// its first tick).
    pub fn sense_stand(&mut self) -> (PlantTruth, Option<ImuSample>) {
        let mut newest = None;
        if !self.lost {
            for _ in 0..MAX_SCANS_PER_SENSE {
                match self.imu.read() {
                    Ok(Some(r)) => {
                        self.counters.scans += 1;
                        let in_range = |v: &[f64; 3], max: f64| {
                            v.iter().all(|x| x.is_finite() && x.abs() <= max)
                        };
                        if in_range(&r.gyro_rps, MAX_GYRO_RPS)
                            && in_range(&r.accel_mps2, MAX_ACCEL_MPS2)
                        {
                            newest = Some(r);
                        } else {
                            self.counters.rejected += 1;
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        let errno = errno_of(&e);
                        self.fail(if is_gone(errno) {
                            BackendFaultKind::Lost
                        } else {
                            BackendFaultKind::Device { errno }
                        });
                        newest = None;
                        break;
                    }
                }
            }
        }
        let sample = newest.map(|r| self.accept_unchecked(&r, r.timestamp_ns));
        (self.truth(0), sample)
    }

    /// Write the latched command to the ESCs (see the module docs).
    fn write_outputs(&mut self) {
        if self.latched.armed == 0 {
            if self.esc.state() == ArmState::Armed
                && let Err(e) = self.esc.disarm()
            {
                let errno = errno_of(&e);
                self.fail(BackendFaultKind::Device { errno });
                return;
            }
            self.sent_n = [0.0; 4];
            self.pending = false;
            return;
        }
        if self.esc.state() == ArmState::Disarmed {
            match self.esc.arm() {
                Ok(()) => {}
                // The ESCs are still initialising: keep the safe pulse, retry next tick.
                Err(HwError::State(_)) => return,
                Err(e) => {
                    let errno = errno_of(&e);
                    self.fail(BackendFaultKind::Device { errno });
                    return;
                }
            }
        }
        match self.esc.set_thrusts(self.latched.rotor_thrust_n) {
            Ok(_) => {
                self.counters.pwm_updates += 1;
                let (lo, hi) = (
                    self.curve.first().map_or(0.0, |p| p[0]),
                    self.curve.last().map_or(0.0, |p| p[0]),
                );
                for (s, t) in self.sent_n.iter_mut().zip(self.latched.rotor_thrust_n) {
                    *s = t.clamp(lo, hi);
                }
                self.pending = false;
            }
            // Non-finite thrust: EscOutputs disarmed itself (safe pulse); a NaN never
            // reaches a motor. The command is dropped; the next armed one re-arms
            // after the arming delay.
            Err(HwError::State(_)) => {
                self.sent_n = [0.0; 4];
                self.pending = false;
                self.counters.rejected += 1;
            }
            Err(e) => {
                let errno = errno_of(&e);
                self.fail(BackendFaultKind::Device { errno });
            }
        }
    }
}

impl IoBackend for LinuxIo {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        let now_t = self.tick * self.step_ns;
        let epoch = *self
            .epoch_ns
            .get_or_insert_with(|| kestrel_bus::now_ns() as i64 - (now_t as i64));
        let mut newest = None;
        if !self.lost {
            for _ in 0..MAX_SCANS_PER_SENSE {
                match self.imu.read() {
                    Ok(Some(r)) => {
                        self.counters.scans += 1;
                        if let Some(s) = self.accept(&r, now_t, epoch) {
                            if newest.is_some() {
                                self.counters.superseded += 1;
                            }
                            newest = Some(s);
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        let errno = errno_of(&e);
                        let kind = if is_gone(errno) {
                            BackendFaultKind::Lost
                        } else {
                            BackendFaultKind::Device { errno }
                        };
                        self.fail(kind);
                        newest = None;
                        break;
                    }
                }
            }
            if newest.is_none() && now_t.saturating_sub(self.last_rx_ns) >= self.gap_timeout_ns {
                let gap_ms = ((now_t - self.last_rx_ns) / 1_000_000).min(u64::from(u32::MAX));
                self.fail(BackendFaultKind::SensorGap {
                    gap_ms: gap_ms as u32,
                });
            }
        }
        if newest.is_some() {
            self.counters.published += 1;
        }
        (self.truth(now_t), newest)
    }

    fn apply(&mut self, cmd: &ActuatorCommand) {
        self.latched = *cmd;
        self.pending = true;
    }

    fn step(&mut self) {
        if !self.lost && self.pending {
            self.write_outputs();
        }
        self.tick += 1;
    }

    fn tick(&self) -> u64 {
        self.tick
    }

    fn time_ns(&self) -> u64 {
        self.tick * self.step_ns
    }

    fn clock(&self) -> IoClock {
        IoClock::Driver
    }

    fn fault(&mut self) -> Option<BackendFault> {
        let first = self.faults[0].take();
        if first.is_some() {
            self.faults.rotate_left(1);
        }
        first
    }
}

/// [`LinuxIo`] shared between io's flight backend and the stand of the
/// realtime driver (both sense the one IMU; the driver uses them one after the
/// other in one thread). Made by [`LinuxIo::share`].
#[derive(Debug)]
pub struct SharedLinuxIo(std::rc::Rc<std::cell::RefCell<LinuxIo>>);

/// The vehicle on the stand through the real IMU ([`LinuxIo::sense_stand`]);
/// never steps, never writes the motors.
#[derive(Debug)]
pub struct LinuxStand(std::rc::Rc<std::cell::RefCell<LinuxIo>>);

impl LinuxIo {
    /// Split into the flight backend and the stand.
    pub fn share(self) -> (SharedLinuxIo, LinuxStand) {
        let rc = std::rc::Rc::new(std::cell::RefCell::new(self));
        (SharedLinuxIo(rc.clone()), LinuxStand(rc))
    }
}

impl SharedLinuxIo {
    /// Counters of the backend.
    pub fn counters(&self) -> LinuxIoCounters {
        self.0.borrow().counters
    }
}

impl IoBackend for SharedLinuxIo {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        self.0.borrow_mut().sense()
    }
    fn apply(&mut self, cmd: &ActuatorCommand) {
        self.0.borrow_mut().apply(cmd);
    }
    fn step(&mut self) {
        self.0.borrow_mut().step();
    }
    fn tick(&self) -> u64 {
        self.0.borrow().tick()
    }
    fn time_ns(&self) -> u64 {
        self.0.borrow().time_ns()
    }
    fn clock(&self) -> IoClock {
        IoClock::Driver
    }
    fn fault(&mut self) -> Option<BackendFault> {
        self.0.borrow_mut().fault()
    }
}

impl IoBackend for LinuxStand {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        self.0.borrow_mut().sense_stand()
    }
    /// The stand never drives the motors (the first armed command goes to the flight backend).
    fn apply(&mut self, _cmd: &ActuatorCommand) {}
    fn step(&mut self) {}
    fn tick(&self) -> u64 {
        0
    }
    fn time_ns(&self) -> u64 {
        0
    }
}
