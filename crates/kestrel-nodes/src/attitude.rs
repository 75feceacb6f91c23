//! The attitude node: the attitude law (31), (37), (41) of the paper and the
//! quad-X mixer, run on every IMU sample.

use crate::convert::{from_row_major, rotation_of_quaternion, vec3};
use kestrel_bus::msg::{ActuatorCommand, AttitudeSetpoint, Header, ImuSample, mode};
use kestrel_config::StackConfig;
use kestrel_control::ParamError;
use kestrel_control::attitude::{AttitudeController, AttitudeInput, AttitudeParams};
use kestrel_control::mixer::{MixerParams, QuadXMixer};
use nalgebra::{Matrix3, Vector3};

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
#[derive(Debug, Clone)]
pub struct AttitudeNode {
    ctrl: AttitudeController,
    mixer: Option<QuadXMixer>,
    setpoint: Option<AttitudeSetpoint>,
    rd: Matrix3<f64>,
    omega_d_rps: Vector3<f64>,
    last_imu_stamp_ns: Option<u64>,
    seq: u64,
}

impl AttitudeNode {
    /// An attitude node; `mixer` is `None` for ideal actuators without geometry.
    ///
    /// # Errors
    /// The control crate's parameter error naming the field.
    pub fn new(params: AttitudeParams, mixer: Option<MixerParams>) -> Result<Self, ParamError> {
        Ok(Self {
            ctrl: AttitudeController::new(params)?,
            mixer: mixer.map(QuadXMixer::new).transpose()?,
            setpoint: None,
            rd: Matrix3::identity(),
            omega_d_rps: Vector3::zeros(),
            last_imu_stamp_ns: None,
            seq: 0,
        })
    }

    /// An attitude node from a (validated) stack configuration.
    ///
    /// # Errors
    /// The control crate's parameter error naming the field.
    pub fn from_config(cfg: &StackConfig) -> Result<Self, ParamError> {
        Self::new(cfg.attitude_params(), cfg.mixer_params())
    }

    /// The newest setpoint (replaces the previous one).
    pub fn on_setpoint(&mut self, sp: &AttitudeSetpoint) {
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
        let Some(sp) = self.setpoint else {
            return ActuatorCommand {
                header,
                mode: mode::STARTING,
                ..ActuatorCommand::default()
            };
        };
        let out = self.ctrl.update(
            &AttitudeInput {
                r: rotation_of_quaternion(&imu.quaternion_wxyz),
                omega_rps: vec3(&imu.angular_rate_rps),
                rd: self.rd,
                omega_d_rps: self.omega_d_rps,
            },
            dt_s,
        );
        let torque = out.torque_nm;
        let (rotor_thrust_n, saturation_flags) = match &self.mixer {
            Some(m) => {
                let mix = m.mix(sp.thrust_n, &torque);
                (mix.rotor_thrust_n, mix.saturation.bits())
            }
            None => ([0.0; 4], 0),
        };
        ActuatorCommand {
            header,
            setpoint_stamp_ns: sp.header.stamp_ns,
            setpoint_seq: sp.header.seq,
            pose_stamp_ns: sp.header.source_stamp_ns,
            thrust_n: sp.thrust_n,
            torque_nm: [torque.x, torque.y, torque.z],
            rotor_thrust_n,
            armed: 1,
            mode: mode::NORMAL,
            saturation_flags,
            reserved: 0,
        }
    }
}
