//! Field and cross-field validation of a [`StackConfig`].

use crate::{ActuatorKind, FieldError, GuidanceTrigger, ProcessSection, StackConfig};

/// Relative tolerance for "is an integer" checks on rates and latencies.
const INT_TOL: f64 = 1e-9;

fn positive(field: &str, v: f64) -> Result<f64, FieldError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(FieldError::num(field, v, "must be finite and > 0"))
    }
}

fn non_negative(field: &str, v: f64) -> Result<f64, FieldError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(FieldError::num(field, v, "must be finite and >= 0"))
    }
}

fn finite3(field: &str, v: &[f64; 3]) -> Result<(), FieldError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(FieldError::text(
            field,
            format!("{v:?}"),
            "every component must be a finite number",
        ))
    }
}

/// The plant step in whole nanoseconds for `step_hz`, or an error on
/// `field` if 1e9 / step_hz is not an integer. The rule is the plant's
/// ([`kestrel_plant::timing::step_ns_from_hz`]); this adds the config key and the numbers.
pub fn step_ns_of(field: &str, step_hz: f64) -> Result<u64, FieldError> {
    positive(field, step_hz)?;
    kestrel_plant::timing::step_ns_from_hz("plant.step_hz", step_hz).map_err(|_| {
        FieldError::num(
            field,
            step_hz,
            format!(
                "1e9 / step_hz must be a whole number of nanoseconds (got {} ns); e.g. 1000, 500, 1250",
                1e9 / step_hz
            ),
        )
    })
}

/// Plant ticks per period of a loop at `rate_hz` on a plant at `step_hz`:
/// `step_hz / rate_hz` must be an integer ≥ 1 within 1e-9 relative (the plant's rule,
/// [`kestrel_plant::timing::period_ticks`]; this adds the config key and the numbers).
pub fn period_ticks(field: &str, rate_hz: f64, step_hz: f64) -> Result<u64, FieldError> {
    positive(field, rate_hz)?;
    kestrel_plant::timing::period_ticks("rate_hz", rate_hz, step_hz).map_err(|_| {
        FieldError::num(
            field,
            rate_hz,
            format!(
                "must be > 0 and divide plant.step_hz = {step_hz} (step_hz / rate_hz = {} is not a whole number >= 1)",
                step_hz / rate_hz
            ),
        )
    })
}

/// Latency `latency_ms` in whole plant ticks of `step_ns`: must be ≥ 0 and a
/// multiple of the step within 1e-9 (relative to the tick count, at least 1e-9 ticks;
/// the plant's rule, [`kestrel_plant::timing::latency_ticks`]).
pub fn latency_ticks(field: &str, latency_ms: f64, step_ns: u64) -> Result<u64, FieldError> {
    non_negative(field, latency_ms)?;
    kestrel_plant::timing::latency_ticks("latency_ms", latency_ms, step_ns).map_err(|_| {
        FieldError::num(
            field,
            latency_ms,
            format!(
                "must be >= 0 and a whole number of plant ticks ({} ms each; got {} ticks)",
                step_ns as f64 / 1e6,
                latency_ms * 1e6 / step_ns as f64
            ),
        )
    })
}

fn process(name: &str, p: &ProcessSection) -> Result<(), FieldError> {
    if let Some(prio) = p.rt_priority
        && !(1..=99).contains(&prio)
    {
        return Err(FieldError::text(
            format!("processes.{name}.rt_priority"),
            prio,
            "must be a SCHED_FIFO priority in 1..=99 (omit it for normal scheduling)",
        ));
    }
    if let Some(cpu) = p.cpu
        && cpu > MAX_CPU_INDEX
    {
        return Err(FieldError::text(
            format!("processes.{name}.cpu"),
            cpu,
            format!("must be a CPU index in 0..={MAX_CPU_INDEX}"),
        ));
    }
    Ok(())
}

/// Largest total thrust of the vehicle as a multiple of its weight m g: the rotors
/// (`4 × mixer.rotor_max_thrust_n`) and the optional clamp `position.thrust_max_n` must not
/// exceed it (racing quads reach about 10).
pub const MAX_THRUST_TO_WEIGHT: f64 = 20.0;
/// Largest magnitude of any position key (setpoint, initial position, ground, geofence and
/// pose-gate corners), m, inertial.
pub const MAX_POSITION_M: f64 = 10_000.0;
/// Largest initial speed ‖v(0)‖, m/s.
pub const MAX_INITIAL_SPEED_MPS: f64 = 50.0;
/// Largest initial angular rate ‖Ω(0)‖, rad/s (about 2000 degrees/s, a gyro's full scale).
pub const MAX_INITIAL_ANGULAR_RATE_RPS: f64 = 35.0;
/// Largest simulated duration, s (one day).
pub const MAX_DURATION_S: f64 = 86_400.0;
/// Plant integration rate range, Hz.
pub const PLANT_STEP_HZ_RANGE: (f64, f64) = (50.0, 100_000.0);
/// Range of `stack.arm_timeout_s`, s: below 1 s the processes may not even have started.
pub const ARM_TIMEOUT_S_RANGE: (f64, f64) = (1.0, 3600.0);
/// Largest CPU index of `processes.*.cpu` (glibc's CPU_SETSIZE is 1024).
pub const MAX_CPU_INDEX: usize = 1023;

fn in_closed(field: &str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<f64, FieldError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(FieldError::num(
            field,
            v,
            format!("must be finite and in [{lo}, {hi}] {unit}"),
        ))
    }
}

fn norm_at_most(field: &str, v: &[f64; 3], max: f64, unit: &str) -> Result<(), FieldError> {
    finite3(field, v)?;
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n <= max {
        Ok(())
    } else {
        Err(FieldError::text(
            field,
            format!("{v:?}"),
            format!("the magnitude ({n:e} {unit}) must be <= {max} {unit}"),
        ))
    }
}

/// Every component finite and within ±[`MAX_POSITION_M`].
pub(crate) fn position3(field: &str, v: &[f64; 3]) -> Result<(), FieldError> {
    if v.iter().all(|x| x.is_finite() && x.abs() <= MAX_POSITION_M) {
        Ok(())
    } else {
        Err(FieldError::text(
            field,
            format!("{v:?}"),
            format!("every component must be finite and within +-{MAX_POSITION_M} m"),
        ))
    }
}

impl StackConfig {
    /// Check every field and every cross-field rule; the error names the full
    /// dotted key, its value and what is allowed.
    ///
    /// The bounds of each single parameter are owned by the library structs
    /// (`kestrel_control::{attitude, position, mixer}`, `kestrel_plant::{vehicle,
    /// actuators, imu, camera}`) and checked by their `validate()`; this layer maps
    /// their names to config keys and adds the cross-field rules (hover thrust,
    /// rates dividing the plant rate, failsafe timing, ...) and the keys that have
    /// no library struct (`[scenario]`, `[stack]`, `[failsafe]`, ...). The bounds are
    /// tabulated in docs/config-bounds.md.
    pub fn validate(&self) -> Result<(), FieldError> {
        // Cross-field rules that the library structs also enforce but that the
        // config names by the other field (checked first for that reason).
        if let Some(mx) = &self.mixer
            && mx.rotor_min_thrust_n.is_finite()
            && mx.rotor_max_thrust_n.is_finite()
            && mx.rotor_min_thrust_n >= mx.rotor_max_thrust_n
        {
            return Err(FieldError::num(
                "mixer.rotor_min_thrust_n",
                mx.rotor_min_thrust_n,
                format!(
                    "must be < mixer.rotor_max_thrust_n = {}",
                    mx.rotor_max_thrust_n
                ),
            ));
        }
        if let (Some(lo), Some(hi)) = (self.position.thrust_min_n, self.position.thrust_max_n)
            && lo.is_finite()
            && hi.is_finite()
            && lo >= hi
        {
            return Err(FieldError::num(
                "position.thrust_min_n",
                lo,
                format!("must be < position.thrust_max_n = {hi}"),
            ));
        }
        let step_hz = in_closed(
            "plant.step_hz",
            self.plant.step_hz,
            PLANT_STEP_HZ_RANGE,
            "Hz",
        )?;

        // [imu], [camera]: rates and latencies against the plant rate (before the
        // library checks, whose messages do not quote the plant rate).
        let step_ns = step_ns_of("plant.step_hz", step_hz)?;
        let imu_rate = self.imu.rate_hz.unwrap_or(step_hz);
        period_ticks("imu.rate_hz", imu_rate, step_hz)?;
        latency_ticks("imu.latency_ms", self.imu.latency_ms, step_ns)?;
        let cam_rate = self.camera.rate_hz.unwrap_or(step_hz);
        period_ticks("camera.rate_hz", cam_rate, step_hz)?;
        latency_ticks("camera.latency_ms", self.camera.latency_ms, step_ns)?;
        if let Some(a) = self.camera.attitude_noise_std_deg {
            let max_deg = kestrel_plant::camera::ATTITUDE_NOISE_STD_RAD
                .max
                .to_degrees();
            if !(a.is_finite() && (0.0..=max_deg).contains(&a)) {
                return Err(FieldError::num(
                    "camera.attitude_noise_std_deg",
                    a,
                    format!("must be finite and in [0, {max_deg:.2}] degrees"),
                ));
            }
        }

        // Single-parameter bounds: the library structs' own validation.
        self.library_validation()?;

        // [vehicle], [position], [mixer]: thrust against the weight.
        let hover_n = self.vehicle.mass_kg * self.vehicle.gravity_mps2;
        let max_thrust_n = MAX_THRUST_TO_WEIGHT * hover_n;
        if let Some(t) = self.position.thrust_min_n
            && t >= hover_n
        {
            return Err(FieldError::num(
                "position.thrust_min_n",
                t,
                format!("must be below the hover thrust m g = {hover_n} N"),
            ));
        }
        if let Some(t) = self.position.thrust_max_n {
            if t <= hover_n {
                return Err(FieldError::num(
                    "position.thrust_max_n",
                    t,
                    format!("must exceed the hover thrust m g = {hover_n} N"),
                ));
            }
            if t > max_thrust_n {
                return Err(FieldError::num(
                    "position.thrust_max_n",
                    t,
                    format!(
                        "must be <= {MAX_THRUST_TO_WEIGHT} x m g = {max_thrust_n} N (thrust-to-weight ratio at most {MAX_THRUST_TO_WEIGHT})"
                    ),
                ));
            }
        }
        if let Some(mx) = &self.mixer {
            if 4.0 * mx.rotor_max_thrust_n <= hover_n {
                return Err(FieldError::num(
                    "mixer.rotor_max_thrust_n",
                    mx.rotor_max_thrust_n,
                    format!(
                        "4 rotors must be able to lift the vehicle: 4 x rotor_max_thrust_n must exceed m g = {hover_n} N"
                    ),
                ));
            }
            if 4.0 * mx.rotor_max_thrust_n > max_thrust_n {
                return Err(FieldError::num(
                    "mixer.rotor_max_thrust_n",
                    mx.rotor_max_thrust_n,
                    format!(
                        "4 x rotor_max_thrust_n must be <= {MAX_THRUST_TO_WEIGHT} x m g = {max_thrust_n} N (thrust-to-weight ratio at most {MAX_THRUST_TO_WEIGHT}; check vehicle.mass_kg)"
                    ),
                ));
            }
            if 4.0 * mx.rotor_min_thrust_n >= hover_n {
                return Err(FieldError::num(
                    "mixer.rotor_min_thrust_n",
                    mx.rotor_min_thrust_n,
                    format!("4 x rotor_min_thrust_n must be below m g = {hover_n} N"),
                ));
            }
        }

        // [certify]
        if let Some(eg) = self.certify.thrust_margin_n
            && !(eg.is_finite() && eg > 0.0 && eg < hover_n)
        {
            return Err(FieldError::num(
                "certify.thrust_margin_n",
                eg,
                format!("must satisfy 0 < thrust_margin_n < m g = {hover_n} N"),
            ));
        }
        if let Some(a) = self.certify.max_attitude_error_deg
            && !(a.is_finite() && a > 0.0 && a < 180.0)
        {
            return Err(FieldError::num(
                "certify.max_attitude_error_deg",
                a,
                "must satisfy 0 < max_attitude_error_deg < 180",
            ));
        }

        for (key, v) in [
            (
                "certify.initial_position_error_m",
                self.certify.initial_position_error_m,
            ),
            (
                "certify.initial_velocity_mps",
                self.certify.initial_velocity_mps,
            ),
        ] {
            if let Some(x) = v
                .into_iter()
                .flatten()
                .find(|x| !(x.is_finite() && *x >= 0.0))
            {
                return Err(FieldError::num(
                    key,
                    x,
                    "each half-width of the box must be finite and >= 0",
                ));
            }
        }
        if let Some(a) = self.certify.initial_attitude_error_deg
            && !(a.is_finite() && (0.0..180.0).contains(&a))
        {
            return Err(FieldError::num(
                "certify.initial_attitude_error_deg",
                a,
                "must satisfy 0 <= initial_attitude_error_deg < 180",
            ));
        }
        if let Some(w) = self.certify.initial_angular_rate_rps
            && !(w.is_finite() && w >= 0.0)
        {
            return Err(FieldError::num(
                "certify.initial_angular_rate_rps",
                w,
                "must be finite and >= 0",
            ));
        }

        // [plant]
        if self.plant.actuators == ActuatorKind::Rotors {
            if self.mixer.is_none() {
                return Err(FieldError::text(
                    "mixer",
                    "absent",
                    "a [mixer] section is required with plant.actuators = \"rotors\"",
                ));
            }
            if self.plant.motor_time_constant_s.is_none() {
                return Err(FieldError::text(
                    "plant.motor_time_constant_s",
                    "absent",
                    "required (> 0 s) with plant.actuators = \"rotors\"",
                ));
            }
        }
        if let Some(z) = self.plant.ground_z_m {
            if !(z.is_finite() && z.abs() <= MAX_POSITION_M) {
                return Err(FieldError::num(
                    "plant.ground_z_m",
                    z,
                    format!("must be finite and within +-{MAX_POSITION_M} m"),
                ));
            }
            let z0 = self.scenario.initial_position_m[2];
            if z0.is_finite() && z0 > z {
                return Err(FieldError::num(
                    "plant.ground_z_m",
                    z,
                    format!(
                        "must be >= scenario.initial_position_m[2] = {z0} m (e3 points down: the vehicle must start on or above the ground)"
                    ),
                ));
            }
        }

        // [guidance]
        match (self.guidance.trigger, self.guidance.rate_hz) {
            (GuidanceTrigger::Pose, Some(r)) => {
                return Err(FieldError::num(
                    "guidance.rate_hz",
                    r,
                    "only used with guidance.trigger = \"fixed_rate\"; with \"pose\" the loop runs at camera.rate_hz (remove the key)",
                ));
            }
            (GuidanceTrigger::FixedRate, None) => {
                return Err(FieldError::text(
                    "guidance.rate_hz",
                    "absent",
                    "required with guidance.trigger = \"fixed_rate\" (Hz, dividing plant.step_hz, <= imu.rate_hz)",
                ));
            }
            (GuidanceTrigger::FixedRate, Some(r)) => {
                period_ticks("guidance.rate_hz", r, step_hz)?;
                if r > imu_rate * (1.0 + INT_TOL) {
                    return Err(FieldError::num(
                        "guidance.rate_hz",
                        r,
                        format!("must be <= imu.rate_hz = {imu_rate} (the attitude loop rate)"),
                    ));
                }
            }
            (GuidanceTrigger::Pose, None) => {
                if cam_rate > imu_rate * (1.0 + INT_TOL) {
                    return Err(FieldError::num(
                        "camera.rate_hz",
                        cam_rate,
                        format!(
                            "with guidance.trigger = \"pose\" the position loop runs at the camera rate, which must be <= imu.rate_hz = {imu_rate}"
                        ),
                    ));
                }
            }
        }
        position3("guidance.setpoint_m", &self.guidance.setpoint_m)?;
        let yaw = self.guidance.yaw_deg;
        if !(yaw.is_finite() && yaw > -180.0 && yaw <= 180.0) {
            return Err(FieldError::num(
                "guidance.yaw_deg",
                yaw,
                "must satisfy -180 < yaw_deg <= 180",
            ));
        }

        // [scenario]
        let d = positive("scenario.duration_s", self.scenario.duration_s)?;
        if d > MAX_DURATION_S {
            return Err(FieldError::num(
                "scenario.duration_s",
                d,
                format!("must be <= {MAX_DURATION_S} s (one day)"),
            ));
        }
        if (d * step_hz).round() < 1.0 {
            return Err(FieldError::num(
                "scenario.duration_s",
                d,
                format!(
                    "must last at least one plant step (1 / plant.step_hz = {} s)",
                    1.0 / step_hz
                ),
            ));
        }
        position3(
            "scenario.initial_position_m",
            &self.scenario.initial_position_m,
        )?;
        norm_at_most(
            "scenario.initial_velocity_mps",
            &self.scenario.initial_velocity_mps,
            MAX_INITIAL_SPEED_MPS,
            "m/s",
        )?;
        let e = &self.scenario.initial_euler_deg;
        finite3("scenario.initial_euler_deg", e)?;
        if e[1].abs() >= 90.0 {
            return Err(FieldError::text(
                "scenario.initial_euler_deg",
                format!("{e:?}"),
                "the pitch θ (second entry) must satisfy |θ| < 90 degrees",
            ));
        }
        if e[0].abs() > 180.0 || e[2].abs() > 180.0 {
            return Err(FieldError::text(
                "scenario.initial_euler_deg",
                format!("{e:?}"),
                "the roll φ and yaw ψ (first and third entries) must be within +-180 degrees",
            ));
        }
        norm_at_most(
            "scenario.initial_angular_rate_rps",
            &self.scenario.initial_angular_rate_rps,
            MAX_INITIAL_ANGULAR_RATE_RPS,
            "rad/s",
        )?;

        // [stack]
        let inst = &self.stack.instance;
        if inst.is_empty()
            || inst.len() > 64
            || !inst
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(FieldError::text(
                "stack.instance",
                format!("{inst:?}"),
                "must be 1-64 characters from [A-Za-z0-9_-]",
            ));
        }
        if self.stack.spin_us > 1_000_000 {
            return Err(FieldError::text(
                "stack.spin_us",
                self.stack.spin_us,
                "must be <= 1000000 (1 s)",
            ));
        }
        if let Some(us) = self.stack.cpu_dma_latency_us
            && us > 1_000_000
        // kestrel_rt::CPU_LATENCY_MAX_US
        {
            return Err(FieldError::text(
                "stack.cpu_dma_latency_us",
                us,
                "must be <= 1000000 µs (0 = no idle states beyond polling), or left out for no request",
            ));
        }
        in_closed(
            "stack.arm_timeout_s",
            self.stack.arm_timeout_s,
            ARM_TIMEOUT_S_RANGE,
            "s",
        )?;

        // [processes]
        process("io", &self.processes.io)?;
        process("attitude", &self.processes.attitude)?;
        process("guidance", &self.processes.guidance)?;
        process("vision", &self.processes.vision)?;
        self.validate_restart_and_faults()?;
        process("telemetry", &self.processes.telemetry)?;
        self.validate_links()?;
        self.io.validate()?;
        self.validate_io()?;

        // [failsafe], [geofence], [pose_gate] (after the rates are known good).
        self.validate_failsafe()
    }
}
