//! Builders from a [`StackConfig`] to the control and plant crates' parameter
//! structs, and the derived timing quantities (ticks per loop, latencies).
//!
//! The builders do not validate (call [`StackConfig::validate`], which [`crate::load`]
//! and [`crate::parse`] already did); the constructors of the control/plant types
//! call the same `validate()` of their parameter struct, which owns the bounds.

use crate::validate::{latency_ticks, period_ticks, step_ns_of};
use crate::{ActuatorKind, FieldError, StackConfig, VelocityEstimateSetting};
use kestrel_control::attitude::AttitudeParams;
use kestrel_control::mixer::MixerParams;
use kestrel_control::position::{PositionParams, VelocityEstimate};
use kestrel_plant::{
    ActuatorModel, CameraParams, ImuParams, PlantParams, RigidBodyState, RotorParams, VehicleParams,
};
use nalgebra::Vector3;

fn from_param(e: &kestrel_control::ParamError) -> FieldError {
    match e {
        kestrel_control::ParamError::Invalid {
            field,
            value,
            allowed,
        } => FieldError::num(*field, *value, *allowed),
    }
}

/// Maps a plant field name to the config key that sets it.
fn plant_field(field: &str) -> String {
    match field {
        "rotors.time_constant_s" => "plant.motor_time_constant_s".to_string(),
        f if f.starts_with("vehicle.inertia_kgm2[") => "vehicle.inertia_kgm2".to_string(),
        f if f.starts_with("rotors.") => format!("mixer.{}", &f["rotors.".len()..]),
        f => f.to_string(),
    }
}

fn from_plant(e: &kestrel_plant::PlantError) -> FieldError {
    match e {
        kestrel_plant::PlantError::Invalid {
            field,
            value,
            allowed,
        } => FieldError::num(plant_field(field), *value, *allowed),
    }
}

impl StackConfig {
    /// Position-law parameters (16)–(19) from `[vehicle]` and `[position]`.
    pub fn position_params(&self) -> PositionParams {
        PositionParams {
            mass_kg: self.vehicle.mass_kg,
            gravity_mps2: self.vehicle.gravity_mps2,
            kx: self.position.kx,
            k1: self.position.k1,
            thrust_min_n: self.position.thrust_min_n,
            thrust_max_n: self.position.thrust_max_n,
            max_tilt_deg: self.position.max_tilt_deg,
            velocity_estimate: match self.position.velocity_estimate {
                VelocityEstimateSetting::Alpha => VelocityEstimate::Alpha,
                VelocityEstimateSetting::FiniteDifference => VelocityEstimate::FiniteDifference,
            },
        }
    }

    /// Attitude-law parameters (31), (37), (41) from `[attitude]` and `vehicle.inertia_kgm2`.
    pub fn attitude_params(&self) -> AttitudeParams {
        AttitudeParams {
            epsilon: self.attitude.epsilon,
            l: self.attitude.l,
            l1: self.attitude.l1,
            l2: self.attitude.l2,
            inertia_kgm2: self.vehicle.inertia_kgm2,
            omega_d_feedforward: self.attitude.omega_d_feedforward,
        }
    }

    /// Quad-X mixer parameters, `None` when there is no `[mixer]` section.
    pub fn mixer_params(&self) -> Option<MixerParams> {
        self.mixer.as_ref().map(|m| MixerParams {
            arm_length_m: m.arm_length_m,
            torque_coeff_m: m.torque_coeff_m,
            rotor_min_thrust_n: m.rotor_min_thrust_n,
            rotor_max_thrust_n: m.rotor_max_thrust_n,
        })
    }

    /// Vehicle mass properties (plant (9)).
    pub fn vehicle_params(&self) -> VehicleParams {
        VehicleParams {
            mass_kg: self.vehicle.mass_kg,
            inertia_kgm2: self.vehicle.inertia_kgm2,
            gravity_mps2: self.vehicle.gravity_mps2,
        }
    }

    /// Plant parameters. With `actuators = "rotors"` the rotor geometry comes from
    /// `[mixer]` and the lag from `plant.motor_time_constant_s` (a validated
    /// config has both; if absent the ideal model is returned).
    pub fn plant_params(&self) -> PlantParams {
        let actuators = match (
            self.plant.actuators,
            &self.mixer,
            self.plant.motor_time_constant_s,
        ) {
            (ActuatorKind::Rotors, Some(m), Some(tau)) => ActuatorModel::Rotors(RotorParams {
                arm_length_m: m.arm_length_m,
                torque_coeff_m: m.torque_coeff_m,
                time_constant_s: tau,
                rotor_min_thrust_n: m.rotor_min_thrust_n,
                rotor_max_thrust_n: m.rotor_max_thrust_n,
            }),
            _ => ActuatorModel::Ideal,
        };
        PlantParams {
            step_hz: self.plant.step_hz,
            vehicle: self.vehicle_params(),
            actuators,
            ground_z_m: self.plant.ground_z_m,
        }
    }

    /// `true` when the plant uses the rotor model (rotor thrusts are applied).
    pub fn uses_rotors(&self) -> bool {
        matches!(self.plant_params().actuators, ActuatorModel::Rotors(_))
    }

    /// IMU rate, Hz (= attitude loop rate; defaults to the plant rate).
    pub fn imu_rate_hz(&self) -> f64 {
        self.imu.rate_hz.unwrap_or(self.plant.step_hz)
    }

    /// Camera rate, Hz (defaults to the plant rate).
    pub fn camera_rate_hz(&self) -> f64 {
        self.camera.rate_hz.unwrap_or(self.plant.step_hz)
    }

    /// Effective guidance loop rate, Hz: `guidance.rate_hz` with fixed_rate,
    /// the camera rate with trigger = pose.
    pub fn guidance_rate_hz(&self) -> f64 {
        match self.guidance.trigger {
            crate::GuidanceTrigger::FixedRate => {
                self.guidance.rate_hz.unwrap_or(self.camera_rate_hz())
            }
            crate::GuidanceTrigger::Pose => self.camera_rate_hz(),
        }
    }

    /// IMU model parameters (rate resolved).
    pub fn imu_params(&self) -> ImuParams {
        ImuParams {
            rate_hz: self.imu_rate_hz(),
            latency_ms: self.imu.latency_ms,
            attitude_noise_std_rad: self.imu.attitude_noise_std_rad,
            gyro_noise_std_rps: self.imu.gyro_noise_std_rps,
            gyro_bias_rps: self.imu.gyro_bias_rps,
            seed: self.imu.seed,
            output: self.imu.output,
            raw: kestrel_plant::RawImuParams {
                gyro_bias_walk_rps_per_sqrt_s: self.imu.gyro_bias_walk_rps_per_sqrt_s,
                accel_noise_std_mps2: self.imu.accel_noise_std_mps2,
                accel_bias_mps2: self.imu.accel_bias_mps2,
                accel_bias_walk_mps2_per_sqrt_s: self.imu.accel_bias_walk_mps2_per_sqrt_s,
                mag_noise_std_gauss: self.imu.mag_noise_std_gauss,
                mag_bias_gauss: self.imu.mag_bias_gauss,
                mag_bias_walk_gauss_per_sqrt_s: self.imu.mag_bias_walk_gauss_per_sqrt_s,
                mag_field_gauss: self.imu.mag_field_gauss,
            },
        }
    }

    /// Camera model parameters (rate resolved).
    pub fn camera_params(&self) -> CameraParams {
        CameraParams {
            rate_hz: self.camera_rate_hz(),
            latency_ms: self.camera.latency_ms,
            position_noise_std_m: self.camera.position_noise_std_m,
            dropout_probability: self.camera.dropout_probability,
            seed: self.camera.seed,
            attitude_noise_std_rad: self.camera.attitude_noise_std_deg.map(f64::to_radians),
        }
    }

    /// Initial rigid-body state of `[scenario]` (Euler degrees converted to rad, ZYX).
    pub fn initial_state(&self) -> RigidBodyState {
        let s = &self.scenario;
        let [phi, theta, psi] = s.initial_euler_deg.map(f64::to_radians);
        RigidBodyState::from_euler_zyx(
            Vector3::from(s.initial_position_m),
            Vector3::from(s.initial_velocity_mps),
            phi,
            theta,
            psi,
            Vector3::from(s.initial_angular_rate_rps),
        )
    }

    /// Desired position χd, inertial (e3 down), m.
    pub fn setpoint_m(&self) -> Vector3<f64> {
        Vector3::from(self.guidance.setpoint_m)
    }

    /// Desired yaw ψd, rad.
    pub fn yaw_d_rad(&self) -> f64 {
        self.guidance.yaw_deg.to_radians()
    }

    /// Plant step, ns (0 if `plant.step_hz` is invalid; validate first).
    pub fn step_ns(&self) -> u64 {
        step_ns_of("plant.step_hz", self.plant.step_hz).unwrap_or(0)
    }

    /// Plant ticks between IMU samples (= attitude updates); 0 if invalid.
    pub fn imu_period_ticks(&self) -> u64 {
        period_ticks("imu.rate_hz", self.imu_rate_hz(), self.plant.step_hz).unwrap_or(0)
    }

    /// Plant ticks between camera captures; 0 if invalid.
    pub fn camera_period_ticks(&self) -> u64 {
        period_ticks("camera.rate_hz", self.camera_rate_hz(), self.plant.step_hz).unwrap_or(0)
    }

    /// Plant ticks between fixed-rate guidance updates (camera period with trigger = pose); 0 if invalid.
    pub fn guidance_period_ticks(&self) -> u64 {
        period_ticks(
            "guidance.rate_hz",
            self.guidance_rate_hz(),
            self.plant.step_hz,
        )
        .unwrap_or(0)
    }

    /// IMU latency in plant ticks; 0 if invalid.
    pub fn imu_latency_ticks(&self) -> u64 {
        latency_ticks("imu.latency_ms", self.imu.latency_ms, self.step_ns()).unwrap_or(0)
    }

    /// Camera latency in plant ticks; 0 if invalid.
    pub fn camera_latency_ticks(&self) -> u64 {
        latency_ticks("camera.latency_ms", self.camera.latency_ms, self.step_ns()).unwrap_or(0)
    }

    /// Thrust margin εg of the stability proof (52)/(76), N: `certify.thrust_margin_n`, or
    /// 10 % of the hover thrust m g when absent.
    pub fn certify_thrust_margin_n(&self) -> f64 {
        self.certify
            .thrust_margin_n
            .unwrap_or(0.1 * self.vehicle.mass_kg * self.vehicle.gravity_mps2)
    }

    /// Number of plant ticks of the scenario: `round(duration_s × step_hz)`.
    pub fn duration_ticks(&self) -> u64 {
        let t = (self.scenario.duration_s * self.plant.step_hz).round();
        if t.is_finite() && t > 0.0 {
            t as u64
        } else {
            0
        }
    }

    /// Runs the control and plant crates' own validation of every parameter
    /// struct built from this config (where every single-parameter bound is stated),
    /// mapping their field names to config keys.
    pub(crate) fn library_validation(&self) -> Result<(), FieldError> {
        self.position_params()
            .validate()
            .map_err(|e| from_param(&e))?;
        self.attitude_params()
            .validate()
            .map_err(|e| from_param(&e))?;
        if let Some(m) = self.mixer_params() {
            m.validate().map_err(|e| from_param(&e))?;
        }
        let plant = self.plant_params();
        plant.validate().map_err(|e| from_plant(&e))?;
        if let Some(tau) = self.plant.motor_time_constant_s {
            // Checked by the rotor model only when it is used; a value given with ideal
            // actuators must still be plausible.
            kestrel_plant::actuators::TIME_CONSTANT_S
                .check("rotors.time_constant_s", tau)
                .map_err(|e| from_plant(&e.into()))?;
        }
        self.imu_params()
            .validate(plant.step_hz)
            .map_err(|e| from_plant(&e))?;
        self.camera_params()
            .validate(plant.step_hz)
            .map_err(|e| from_plant(&e))?;
        self.estimator_validation()?;
        Ok(())
    }
}
