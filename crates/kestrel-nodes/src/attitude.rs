//! The attitude node: the attitude law (31), (37), (41) of the paper and the
//! quad-X mixer, run on every IMU sample; with a raw IMU (`imu.output =
//! "raw"`) the law runs on the attitude estimate R̂ and the bias-corrected rate
//! Ω̂ of the explicit complementary filter (`kestrel_estimator`).

use crate::convert::{from_row_major, rotation_of_quaternion, vec3};
use crate::failsafe::{
    AttitudeFailsafeParams, AttitudeMode, EventQueue, FailsafeEvent, SETPOINT_MODE_LAND,
    SETPOINT_MODE_LAND_DESCENT, SETPOINT_MODE_TOUCHDOWN, TimedEvent, UnwatchedTime,
};
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, Header, ImuSample, PoseSample, imu_fields, mode,
};
use kestrel_config::{InitialAlignment, StackConfig};
use kestrel_control::ParamError;
use kestrel_control::attitude::{AttitudeController, AttitudeInput, AttitudeParams};
use kestrel_control::mixer::{MixerParams, QuadXMixer};
use kestrel_estimator::{
    AttitudeEstimator, EstimatorError, EstimatorInput, EstimatorOutput, EstimatorParams,
    unit_quaternion_wxyz,
};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Attitude: owns the [`AttitudeController`] and, when configured, the
/// [`QuadXMixer`]. Holds the newest [`AttitudeSetpoint`].
///
/// The [`ActuatorCommand`] carries the law's commanded thrust T (from the
/// setpoint, (11)) and torque Γ (41) in `thrust_n`/`torque_nm` — what an
/// ideal-actuator plant applies — and the mixer's rotor thrusts in
/// `rotor_thrust_n` (what a rotor plant applies; zeros without a mixer), with
/// the mixer's saturation bits.
///
/// Before the first setpoint: disarmed, zero output, mode `STARTING`.
///
/// Failsafes ([`crate::failsafe`]; enabled by [`AttitudeNode::from_config`] and
/// [`AttitudeNode::with_failsafe`], off with [`AttitudeNode::new`]):
/// - setpoint older than `setpoint_timeout_ns` at the IMU sample's `publish_ns`,
///   or a LAND setpoint ([`SETPOINT_MODE_LAND`]) → landing: Rd = Rz(ψd of the
///   last setpoint) (e3 vertical), Ωd = 0, thrust
///   [`AttitudeFailsafeParams::landing_thrust_n`]; mode `FAILSAFE`. A fresh
///   `NORMAL` setpoint resumes normal control;
/// - ground contact ([`AttitudeNode::on_ground_contact`]) while landing →
///   disarmed (mode `DISARMED`) until [`AttitudeNode::rearm`];
/// - operator LAND: setpoints of mode [`SETPOINT_MODE_LAND_DESCENT`] are
///   tracked like NORMAL ones; ground contact during them, or a
///   [`SETPOINT_MODE_TOUCHDOWN`] setpoint (guidance's land detector) →
///   disarmed (event `TouchdownDisarmed`);
/// - no IMU sample for `imu_timeout_ns` ([`AttitudeNode::on_tick`]) or a sample
///   that old → the safe output; fresh samples resume.
///
/// Events are queued ([`AttitudeNode::pop_event`]) for the process's log.
///
/// IMU samples ([`ImuSample::fields_updated`]): without an estimator the node
/// needs the attitude IMU's `ATTITUDE` field (else the sample is rejected);
/// with one ([`AttitudeNode::with_estimator`], or [`AttitudeNode::from_config`]
/// with `imu.output = "raw"`) it needs `GYRO` and feeds the accelerometer,
/// magnetometer and attitude fields that are set to the estimator on every
/// sample (also before the first setpoint, so the estimate settles before
/// take-off), and the law runs on R̂ and Ω̂. Every command carries the attitude,
/// rate and gyro-bias estimate the law used (`attitude_wxyz`, …).
#[derive(Debug, Clone)]
pub struct AttitudeNode {
    ctrl: AttitudeController,
    mixer: Option<QuadXMixer>,
    setpoint: Option<AttitudeSetpoint>,
    rd: Matrix3<f64>,
    omega_d_rps: Vector3<f64>,
    last_imu_stamp_ns: Option<u64>,
    /// Stalls of the node itself.
    unwatched: UnwatchedTime,
    seq: u64,
    fs: AttitudeFailsafeParams,
    fs_mode: AttitudeMode,
    ground_contact: bool,
    last_cmd: ActuatorCommand,
    events: EventQueue,
    counters: AttitudeCounters,
    estimator: Option<EstimatorState>,
}

/// The estimator of a raw-IMU node and its bookkeeping.
#[derive(Debug, Clone, Copy)]
struct EstimatorState {
    filter: AttitudeEstimator,
    alignment: InitialAlignment,
    /// Stamp of the last sample fed to the filter (its dt), ns.
    last_stamp_ns: Option<u64>,
    /// The newest vision/mocap attitude not yet fed to the filter.
    pose_attitude: Option<nalgebra::UnitQuaternion<f64>>,
}

/// Counters of the attitude node for `ProcessStatus`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AttitudeCounters {
    /// Setpoints rejected (non-finite fields).
    pub rejected_setpoints: u64,
    /// IMU samples rejected (non-finite fields).
    pub rejected_imu: u64,
    /// Commands whose mixer output saturated (`saturation_flags != 0`); reported, not hidden.
    pub saturated_commands: u64,
    /// Setpoints received whose position law hit a limit (`limit_flags != 0`).
    pub limited_setpoints: u64,
}

impl AttitudeNode {
    /// An attitude node; `mixer` is `None` for ideal actuators without geometry.
    ///
    /// # Errors
    /// The control crate's parameter error naming the field.
    pub fn new(params: AttitudeParams, mixer: Option<MixerParams>) -> Result<Self, ParamError> {
        Self::with_failsafe(params, mixer, AttitudeFailsafeParams::disabled())
    }

    /// An attitude node with failsafes `fs`.
    ///
    /// # Errors
    /// The control crate's parameter error naming the field.
    pub fn with_failsafe(
        params: AttitudeParams,
        mixer: Option<MixerParams>,
        fs: AttitudeFailsafeParams,
    ) -> Result<Self, ParamError> {
        Ok(Self {
            ctrl: AttitudeController::new(params)?,
            mixer: mixer.map(QuadXMixer::new).transpose()?,
            setpoint: None,
            rd: Matrix3::identity(),
            omega_d_rps: Vector3::zeros(),
            last_imu_stamp_ns: None,
            unwatched: UnwatchedTime::default(),
            seq: 0,
            fs,
            fs_mode: AttitudeMode::Starting,
            ground_contact: false,
            last_cmd: ActuatorCommand::default(),
            events: EventQueue::default(),
            counters: AttitudeCounters::default(),
            estimator: None,
        })
    }

    /// This node with an attitude estimator for a raw IMU: every sample's gyro,
    /// accelerometer, magnetometer (and attitude, if set) go through the
    /// explicit complementary filter, and the law runs on its R̂ and Ω̂.
    /// `alignment` says how R̂ starts on the first sample (`Scenario` needs the
    /// scenario's initial attitude, which [`AttitudeNode::from_config`] sets;
    /// here it starts at R̂ = I like `Identity`).
    ///
    /// # Errors
    /// The estimator's parameter error naming the field (`estimator.kp`, …).
    pub fn with_estimator(
        mut self,
        params: EstimatorParams,
        alignment: InitialAlignment,
    ) -> Result<Self, EstimatorError> {
        self.estimator = Some(EstimatorState {
            filter: AttitudeEstimator::new(params)?,
            alignment,
            last_stamp_ns: None,
            pose_attitude: None,
        });
        Ok(self)
    }

    /// A pose from the vision process: with an estimator, a valid pose that
    /// carries an attitude (`has_attitude`, a motion-capture system or a
    /// simulator's truth through `[camera] attitude_noise_std_deg`) is fed
    /// once to the estimator's attitude term (`estimator.attitude_weight`)
    /// with the next IMU sample. Its camera latency is not compensated (the
    /// attitude is up to `camera.latency_ms` old: fine in hover, a small lag
    /// in fast manoeuvres, weighted by `attitude_weight`). Otherwise ignored.
    pub fn on_pose(&mut self, pose: &PoseSample) {
        let Some(est) = self.estimator.as_mut() else {
            return;
        };
        if pose.has_attitude != 0 && pose.valid == kestrel_bus::msg::pose_validity::VALID {
            est.pose_attitude = unit_quaternion_wxyz(&pose.quaternion_wxyz);
        }
    }

    /// The estimator's newest output (R̂, Ω̂, b̂), `None` without an estimator or
    /// before its first sample.
    pub fn estimate(&self) -> Option<&EstimatorOutput> {
        self.estimator
            .as_ref()
            .filter(|e| e.last_stamp_ns.is_some())
            .map(|e| e.filter.output())
    }

    /// An attitude node from a (validated) stack configuration.
    /// With `imu.output = "raw"` the node gets the `[estimator]`
    /// ([`AttitudeNode::with_estimator`]).
    ///
    /// # Errors
    /// The control crate's parameter error naming the field (the estimator's
    /// errors are mapped into it, field names kept).
    pub fn from_config(cfg: &StackConfig) -> Result<Self, ParamError> {
        let node = Self::with_failsafe(
            cfg.attitude_params(),
            cfg.mixer_params(),
            AttitudeFailsafeParams::from_config(cfg),
        )?;
        match cfg.estimator_params() {
            None => Ok(node),
            Some(p) => {
                let alignment = cfg
                    .estimator
                    .as_ref()
                    .map_or(InitialAlignment::default(), |e| e.initial_alignment);
                let mut node = node.with_estimator(p, alignment).map_err(|e| match e {
                    EstimatorError::Invalid {
                        field,
                        value,
                        allowed,
                    } => ParamError::invalid(field, value, allowed),
                })?;
                if alignment == InitialAlignment::Scenario
                    && let Some(est) = node.estimator.as_mut()
                {
                    let r =
                        nalgebra::Rotation3::from_matrix_unchecked(cfg.initial_state().rotation);
                    est.filter.reset(
                        nalgebra::UnitQuaternion::from_rotation_matrix(&r),
                        Vector3::zeros(),
                    );
                }
                Ok(node)
            }
        }
    }

    /// The newest setpoint (replaces the previous one). A setpoint with a
    /// non-finite thrust, Rd or Ωd is rejected (counted, event queued).
    pub fn on_setpoint(&mut self, sp: &AttitudeSetpoint) {
        if !setpoint_is_finite(sp) {
            self.counters.rejected_setpoints += 1;
            self.events
                .push(sp.header.stamp_ns, FailsafeEvent::SetpointRejected);
            return;
        }
        self.counters.limited_setpoints += u64::from(sp.limit_flags != 0);
        self.rd = from_row_major(&sp.rd_row_major);
        self.omega_d_rps = vec3(&sp.omega_d_rps);
        self.setpoint = Some(*sp);
    }

    /// One attitude update on an IMU sample; the command is stamped at the
    /// sample's `publish_ns` and answers it (`header.source_*` = the sample's
    /// stamp and seq). Does not allocate.
    pub fn on_imu(&mut self, imu: &ImuSample) -> ActuatorCommand {
        self.seq += 1;
        let header = Header {
            stamp_ns: imu.publish_ns,
            seq: self.seq,
            source_stamp_ns: imu.header.stamp_ns,
            source_seq: imu.header.seq,
        };
        let dt_s = self
            .last_imu_stamp_ns
            .map_or(0.0, |t| imu.header.stamp_ns.saturating_sub(t) as f64 * 1e-9);
        self.last_imu_stamp_ns = Some(imu.header.stamp_ns);
        let now = imu.publish_ns;
        if !imu_is_finite(imu) || !self.usable(imu) {
            // Hold the previous output for this sample (the IMU watchdog
            // catches a sensor that keeps failing).
            self.counters.rejected_imu += 1;
            self.events.push(now, FailsafeEvent::ImuRejected);
            return ActuatorCommand {
                header,
                ..self.last_cmd
            };
        }
        // The attitude and rate the law uses: R̂, Ω̂ of the estimator (run on
        // every usable sample) or the attitude IMU's.
        let (q_used, omega_used, bias) = self.attitude_of(imu);
        if let Some(to) = self.fs.imu_timeout_ns {
            let age = now.saturating_sub(imu.header.stamp_ns);
            if age > to {
                return self.imu_lost(header, age);
            }
        }
        if self.fs_mode == AttitudeMode::ImuLost {
            self.events.push(now, FailsafeEvent::ImuRestored);
            self.fs_mode = if self.setpoint.is_some() {
                AttitudeMode::Normal
            } else {
                AttitudeMode::Starting
            };
        }
        let Some(sp) = self.setpoint else {
            return ActuatorCommand {
                header,
                mode: mode::STARTING,
                attitude_wxyz: q_used,
                angular_rate_rps: omega_used,
                gyro_bias_estimate_rps: bias,
                ..ActuatorCommand::default()
            };
        };
        let landing_since = self.update_mode(&sp, now);
        if self.fs_mode == AttitudeMode::Disarmed {
            return self.remember(ActuatorCommand {
                header,
                setpoint_stamp_ns: sp.header.stamp_ns,
                setpoint_seq: sp.header.seq,
                pose_stamp_ns: sp.header.source_stamp_ns,
                armed: 0,
                mode: mode::DISARMED,
                attitude_wxyz: q_used,
                angular_rate_rps: omega_used,
                gyro_bias_estimate_rps: bias,
                ..ActuatorCommand::default()
            });
        }
        let (rd, omega_d_rps, thrust_n, cmd_mode) = match landing_since {
            None => (self.rd, self.omega_d_rps, sp.thrust_n, mode::NORMAL),
            Some(since) => (
                Matrix3::from(Rotation3::from_axis_angle(&Vector3::z_axis(), sp.yaw_d_rad)),
                Vector3::zeros(),
                self.fs.landing_thrust_n(now.saturating_sub(since)),
                mode::FAILSAFE,
            ),
        };
        let out = self.ctrl.update(
            &AttitudeInput {
                r: rotation_of_quaternion(&q_used),
                omega_rps: vec3(&omega_used),
                rd,
                omega_d_rps,
            },
            dt_s,
        );
        let torque = out.torque_nm;
        let (rotor_thrust_n, saturation_flags) = match &self.mixer {
            Some(m) => {
                let mix = m.mix(thrust_n, &torque);
                (mix.rotor_thrust_n, mix.saturation.bits())
            }
            None => ([0.0; 4], 0),
        };
        self.counters.saturated_commands += u64::from(saturation_flags != 0);
        self.remember(ActuatorCommand {
            header,
            setpoint_stamp_ns: sp.header.stamp_ns,
            setpoint_seq: sp.header.seq,
            pose_stamp_ns: sp.header.source_stamp_ns,
            thrust_n,
            torque_nm: [torque.x, torque.y, torque.z],
            rotor_thrust_n,
            attitude_wxyz: q_used,
            angular_rate_rps: omega_used,
            gyro_bias_estimate_rps: bias,
            armed: 1,
            mode: cmd_mode,
            saturation_flags,
            reserved: 0,
        })
    }

    /// IMU watchdog, to be called when no IMU sample arrived (e.g. on the
    /// process's wait timeout, or every plant tick in sim) at node time
    /// `now_ns`: if the newest sample is older than the IMU timeout, returns
    /// the safe output (every call while stale), else `None`. Never fires
    /// before the first sample, nor when disarmed.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<ActuatorCommand> {
        let to = self.fs.imu_timeout_ns?;
        let last = self.last_imu_stamp_ns?;
        let age = self.unwatched.watched(last, now_ns);
        if age <= to || self.fs_mode == AttitudeMode::Disarmed {
            return None;
        }
        self.seq += 1;
        let header = Header {
            stamp_ns: now_ns,
            seq: self.seq,
            ..Header::default()
        };
        Some(self.imu_lost(header, age))
    }

    /// The node itself did not run from `start_ns` to `end_ns` (node time;
    /// [`crate::failsafe::unwatched_interval`]): not counted toward the IMU
    /// timeout of [`AttitudeNode::on_tick`], since io could not be heard
    /// meanwhile. A loss already detected stays detected until a sample.
    pub fn excuse_stall(&mut self, start_ns: u64, end_ns: u64) {
        if self.fs_mode != AttitudeMode::ImuLost {
            self.unwatched.add(start_ns, end_ns);
        }
    }

    /// Ground contact as reported by io (sim: `PlantTruth::ground_contact`;
    /// hardware: a landing detector). Only used while landing.
    pub fn on_ground_contact(&mut self, contact: bool) {
        self.ground_contact = contact;
    }

    /// Re-arm after a landing disarm: normal control resumes on the next IMU
    /// sample if the newest setpoint is fresh (else the landing failsafe
    /// engages again). No effect in other modes.
    pub fn rearm(&mut self, now_ns: u64) {
        if self.fs_mode == AttitudeMode::Disarmed {
            self.fs_mode = AttitudeMode::Normal;
            self.events.push(now_ns, FailsafeEvent::Rearmed);
        }
    }

    /// Current failsafe mode.
    pub fn failsafe_mode(&self) -> AttitudeMode {
        self.fs_mode
    }

    /// Counters for `ProcessStatus` (rejections, saturations).
    pub fn counters(&self) -> &AttitudeCounters {
        &self.counters
    }

    /// Failsafe activations since start (`ProcessStatus::failsafe_events`).
    pub fn failsafe_events(&self) -> u64 {
        self.events.activations()
    }

    /// The next queued event, oldest first (log it; copy its text into
    /// `ProcessStatus::last_error`).
    pub fn pop_event(&mut self) -> Option<TimedEvent> {
        self.events.pop()
    }

    /// `true` when the sample has the fields this node needs: `GYRO` with an
    /// estimator, `ATTITUDE` without.
    fn usable(&self, imu: &ImuSample) -> bool {
        let need = if self.estimator.is_some() {
            imu_fields::GYRO
        } else {
            imu_fields::ATTITUDE
        };
        imu.fields_updated & need == need
    }

    /// Attitude `[w, x, y, z]`, rate (rad/s, body) and gyro-bias estimate for
    /// the law from a usable, finite sample; runs the estimator if there is one.
    fn attitude_of(&mut self, imu: &ImuSample) -> ([f64; 4], [f64; 3], [f64; 3]) {
        let Some(est) = self.estimator.as_mut() else {
            return (imu.quaternion_wxyz, imu.angular_rate_rps, [0.0; 3]);
        };
        let has = |bit: u32| imu.fields_updated & bit != 0;
        let input = EstimatorInput {
            gyro_rps: vec3(&imu.angular_rate_rps),
            specific_force_mps2: has(imu_fields::ACCEL).then(|| vec3(&imu.specific_force_mps2)),
            magnetic_field: has(imu_fields::MAG).then(|| vec3(&imu.magnetic_field_gauss)),
            attitude: if has(imu_fields::ATTITUDE) {
                unit_quaternion_wxyz(&imu.quaternion_wxyz)
            } else {
                est.pose_attitude.take()
            },
        };
        let dt_s = match est.last_stamp_ns {
            None => {
                if est.alignment == InitialAlignment::FirstSample
                    && let (Some(f), Some(m)) = (&input.specific_force_mps2, &input.magnetic_field)
                {
                    // At rest → aligned; accelerating (outside the gate) → R̂ stays I.
                    let _ = est.filter.align(f, m);
                }
                0.0
            }
            Some(t) => imu.header.stamp_ns.saturating_sub(t) as f64 * 1e-9,
        };
        est.last_stamp_ns = Some(imu.header.stamp_ns);
        let out = est.filter.update(&input, dt_s);
        let w = &out.angular_rate_rps;
        let b = &out.gyro_bias_rps;
        (out.quaternion_wxyz, [w.x, w.y, w.z], [b.x, b.y, b.z])
    }

    fn remember(&mut self, cmd: ActuatorCommand) -> ActuatorCommand {
        self.last_cmd = cmd;
        cmd
    }

    fn imu_lost(&mut self, header: Header, age_ns: u64) -> ActuatorCommand {
        if self.fs_mode != AttitudeMode::ImuLost {
            self.fs_mode = AttitudeMode::ImuLost;
            self.events
                .push(header.stamp_ns, FailsafeEvent::ImuStale { age_ns });
        }
        let cmd = self.fs.safe_output.command(header);
        self.remember(cmd)
    }

    /// Setpoint-driven transitions at node time `now`; returns the landing
    /// start time while landing.
    fn update_mode(&mut self, sp: &AttitudeSetpoint, now: u64) -> Option<u64> {
        let age = now.saturating_sub(sp.header.stamp_ns);
        let fresh = self.fs.setpoint_timeout_ns.is_none_or(|to| age <= to);
        // Operator LAND: guidance's land detector saw the touchdown, or the
        // descent met the ground (ground contact) → disarm. Only fresh
        // setpoints count (a stale one leaves it to the landing failsafe).
        let descending =
            fresh && (sp.mode == SETPOINT_MODE_LAND_DESCENT || sp.mode == SETPOINT_MODE_TOUCHDOWN);
        let touchdown = fresh
            && (sp.mode == SETPOINT_MODE_TOUCHDOWN
                || (sp.mode == SETPOINT_MODE_LAND_DESCENT
                    && self.ground_contact
                    && self.fs.disarm_on_ground));
        if touchdown && self.fs_mode != AttitudeMode::Disarmed {
            self.fs_mode = AttitudeMode::Disarmed;
            self.events.push(now, FailsafeEvent::TouchdownDisarmed);
            return None;
        }
        match self.fs_mode {
            AttitudeMode::Starting | AttitudeMode::Normal | AttitudeMode::ImuLost => {
                if sp.mode == SETPOINT_MODE_LAND {
                    self.fs_mode = AttitudeMode::Landing { since_ns: now };
                    self.events.push(now, FailsafeEvent::LandRequested);
                } else if !fresh {
                    self.fs_mode = AttitudeMode::Landing { since_ns: now };
                    self.events
                        .push(now, FailsafeEvent::SetpointStale { age_ns: age });
                } else {
                    self.fs_mode = AttitudeMode::Normal;
                }
            }
            AttitudeMode::Landing { .. } => {
                if (sp.mode == mode::NORMAL || descending) && fresh {
                    self.fs_mode = AttitudeMode::Normal;
                    self.events.push(now, FailsafeEvent::SetpointsResumed);
                }
            }
            AttitudeMode::Disarmed => {}
        }
        if let AttitudeMode::Landing { since_ns } = self.fs_mode {
            if self.ground_contact && self.fs.disarm_on_ground {
                self.fs_mode = AttitudeMode::Disarmed;
                self.events.push(now, FailsafeEvent::LandedDisarmed);
                return None;
            }
            return Some(since_ns);
        }
        None
    }
}

fn setpoint_is_finite(sp: &AttitudeSetpoint) -> bool {
    sp.thrust_n.is_finite()
        && sp.yaw_d_rad.is_finite()
        && sp.rd_row_major.iter().all(|v| v.is_finite())
        && sp.omega_d_rps.iter().all(|v| v.is_finite())
}

fn imu_is_finite(imu: &ImuSample) -> bool {
    imu.quaternion_wxyz.iter().all(|v| v.is_finite())
        && imu.angular_rate_rps.iter().all(|v| v.is_finite())
        && imu.specific_force_mps2.iter().all(|v| v.is_finite())
        && imu.magnetic_field_gauss.iter().all(|v| v.is_finite())
}
