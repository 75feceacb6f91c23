//! `[io]`: which io backend the io process runs.
//!
//! Each backend other than the simulator adds its own sub-table here
//! (`[io.px4_sim]`, `[io.linux]`), required when it is selected and refused
//! otherwise.
//!
//! `backend = "linux"` (the Linux hardware backend, `kestrel_nodes::LinuxIo`):
//! `[io.linux]` is [`kestrel_hw::LinuxIoConfig`] (IIO IMU, PWM ESC outputs;
//! the same tables `kestrel preflight --hardware F` / `kestrel motor-test
//! --hardware F` read from a separate file). Hardware has no ground truth and
//! cannot wait for the stack, so the linux backend also needs
//! `vision.source = "mavlink"` or `"replay"` (the simulated camera would see
//! the backend's zero `PlantTruth`), `stack.timing = "realtime"`,
//! `imu.output = "raw"` with an `[estimator]`, and a `[mixer]` (the ESCs take
//! rotor thrusts).

use crate::{FieldError, StackConfig, Timing, VisionSource};
use serde::{Deserialize, Serialize};

/// The io process's backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IoBackendKind {
    /// Kestrel's own plant and sensor models (`kestrel_nodes::IoSim`), default.
    #[default]
    Sim,
    /// Linux hardware: IMU through IIO, ESCs through PWM sysfs (`[io.linux]`).
    Linux,
    /// An external simulator over PX4's Simulator MAVLink API (jMAVSim,
    /// Gazebo Classic): `[io.px4_sim]`.
    #[serde(rename = "px4_sim")]
    PxSim,
}

/// `[io]`: the io backend and its settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoSection {
    /// `"sim"` (default), `"px4_sim"` or `"linux"`.
    #[serde(default)]
    pub backend: IoBackendKind,
    /// `[io.px4_sim]`: required with `backend = "px4_sim"`, refused otherwise.
    #[serde(default)]
    pub px4_sim: Option<Px4SimSection>,
    /// `[io.linux]`: required with `backend = "linux"`, refused otherwise.
    #[serde(default)]
    pub linux: Option<kestrel_hw::LinuxIoConfig>,
}

/// Who opens the TCP connection to the simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TcpRole {
    /// Kestrel connects to a simulator that listens (jMAVSim, Gazebo Classic's
    /// `mavlink_interface` on 4560). Default.
    #[default]
    Connect,
    /// Kestrel listens and the simulator connects.
    Listen,
}

/// How a rotor's thrust follows its normalised command `u ∈ [0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotorCurve {
    /// `thrust = max_thrust · u` (jMAVSim). Default.
    #[default]
    Linear,
    /// `thrust = max_thrust · u²` (Gazebo's rotor: thrust ∝ ω², u ∝ ω).
    Quadratic,
}

/// `[io.px4_sim]`: the link to a simulator speaking PX4's Simulator MAVLink
/// API (HIL_SENSOR, HIL_STATE_QUATERNION in; HIL_ACTUATOR_CONTROLS, HEARTBEAT
/// out), MAVLink 2 over TCP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Px4SimSection {
    /// `"connect"` (default) or `"listen"`.
    #[serde(default)]
    pub role: TcpRole,
    /// `host:port` to connect to, or to listen on (loopback recommended).
    pub address: String,
    /// Kestrel's MAVLink system id, 1..=255. Default 1.
    #[serde(default = "one_u8")]
    pub system_id: u8,
    /// Kestrel's MAVLink component id, 1..=255. Default 1 (autopilot).
    #[serde(default = "one_u8")]
    pub component_id: u8,
    /// Thrust of one rotor at command 1, N (> 0, ≤ 1000).
    pub rotor_max_thrust_n: f64,
    /// `"linear"` (default) or `"quadratic"`.
    #[serde(default)]
    pub rotor_curve: RotorCurve,
    /// `motor_order[i]` = the simulator's `controls[]` index of Kestrel's
    /// rotor `i` (Kestrel's order: `kestrel_control::mixer`); a permutation of
    /// 0..=3. Default identity (PX4 quad-X, jMAVSim's order).
    #[serde(default = "identity_order")]
    pub motor_order: [u8; 4],
    /// HIL_STATE_QUATERNION (ground truth) interval requested with
    /// MAV_CMD_SET_MESSAGE_INTERVAL, ms, in [1, 1000]. Default 4 (every step at 250 Hz).
    #[serde(default = "default_truth_interval")]
    pub truth_interval_ms: f64,
    /// How long to wait for the connection and the first HIL_SENSOR, ms, in [100, 120000].
    /// Default 30000.
    #[serde(default = "default_connect_timeout")]
    pub connect_timeout_ms: u64,
    /// A sensor gap longer than this (the backend waits in wall time for the next
    /// HIL_SENSOR, and checks `time_usec` steps) is a fatal fault, ms, in [10, 10000].
    /// Default 500.
    #[serde(default = "default_sensor_timeout")]
    pub sensor_timeout_ms: u64,
    /// Largest accepted |specific force| per axis, m/s² (> 0). Default 160 (16 g).
    #[serde(default = "default_max_accel")]
    pub max_accel_mps2: f64,
    /// Largest accepted |angular rate| per axis, rad/s (> 0). Default 35 (2000 °/s).
    #[serde(default = "default_max_gyro")]
    pub max_gyro_rps: f64,
    /// Largest accepted |magnetic field| per axis, gauss (> 0). Default 4.
    #[serde(default = "default_max_mag")]
    pub max_mag_gauss: f64,
}

fn one_u8() -> u8 {
    1
}
fn identity_order() -> [u8; 4] {
    [0, 1, 2, 3]
}
fn default_truth_interval() -> f64 {
    4.0
}
fn default_connect_timeout() -> u64 {
    30_000
}
fn default_sensor_timeout() -> u64 {
    500
}
fn default_max_accel() -> f64 {
    160.0
}
fn default_max_gyro() -> f64 {
    35.0
}
fn default_max_mag() -> f64 {
    4.0
}

impl Px4SimSection {
    /// Check every key; the error names `io.px4_sim.<key>`.
    ///
    /// # Errors
    /// The first invalid key.
    pub fn validate(&self) -> Result<(), FieldError> {
        const P: &str = "io.px4_sim.";
        let f = |k: &str| format!("{P}{k}");
        if self.address.parse::<std::net::SocketAddr>().is_err() {
            return Err(FieldError::text(
                f("address"),
                format!("\"{}\"", self.address),
                "must be an IP address and port, e.g. \"127.0.0.1:4560\"",
            ));
        }
        if self.system_id == 0 {
            return Err(FieldError::num(f("system_id"), 0.0, "must be in 1..=255"));
        }
        if self.component_id == 0 {
            return Err(FieldError::num(
                f("component_id"),
                0.0,
                "must be in 1..=255",
            ));
        }
        let pos = |k: &str, v: f64, hi: f64| {
            if v.is_finite() && v > 0.0 && v <= hi {
                Ok(())
            } else {
                Err(FieldError::num(
                    f(k),
                    v,
                    format!("must be finite, > 0 and <= {hi}"),
                ))
            }
        };
        pos("rotor_max_thrust_n", self.rotor_max_thrust_n, 1000.0)?;
        let mut seen = [false; 4];
        for &m in &self.motor_order {
            if m > 3 || seen[usize::from(m)] {
                return Err(FieldError::text(
                    f("motor_order"),
                    format!("{:?}", self.motor_order),
                    "must be a permutation of [0, 1, 2, 3] (simulator index of each Kestrel rotor)",
                ));
            }
            seen[usize::from(m)] = true;
        }
        if !(self.truth_interval_ms.is_finite() && (1.0..=1000.0).contains(&self.truth_interval_ms))
        {
            return Err(FieldError::num(
                f("truth_interval_ms"),
                self.truth_interval_ms,
                "must be in [1, 1000] ms",
            ));
        }
        if !(100..=120_000).contains(&self.connect_timeout_ms) {
            return Err(FieldError::num(
                f("connect_timeout_ms"),
                self.connect_timeout_ms as f64,
                "must be in [100, 120000] ms",
            ));
        }
        if !(10..=10_000).contains(&self.sensor_timeout_ms) {
            return Err(FieldError::num(
                f("sensor_timeout_ms"),
                self.sensor_timeout_ms as f64,
                "must be in [10, 10000] ms",
            ));
        }
        pos("max_accel_mps2", self.max_accel_mps2, 10_000.0)?;
        pos("max_gyro_rps", self.max_gyro_rps, 1000.0)?;
        pos("max_mag_gauss", self.max_mag_gauss, 100.0)?;
        Ok(())
    }
}

impl IoSection {
    /// The backend and its table agree, and the table is valid.
    ///
    /// # Errors
    /// The first invalid key.
    pub fn validate(&self) -> Result<(), FieldError> {
        match (self.backend, &self.px4_sim) {
            (IoBackendKind::PxSim, Some(p)) => p.validate(),
            (IoBackendKind::PxSim, None) => Err(FieldError::text(
                "io.px4_sim",
                "absent",
                "required with io.backend = \"px4_sim\": add an [io.px4_sim] table (address, rotor_max_thrust_n, ...)",
            )),
            (_, Some(_)) => Err(FieldError::text(
                "io.px4_sim",
                "present",
                "only allowed with io.backend = \"px4_sim\"",
            )),
            (_, None) => Ok(()),
        }
    }
}

impl StackConfig {
    /// Check `[io]` and the rules the chosen backend puts on other sections.
    pub(crate) fn validate_io(&self) -> Result<(), FieldError> {
        let io = &self.io;
        match (io.backend, &io.linux) {
            (IoBackendKind::Linux, None) => {
                return Err(FieldError::text(
                    "io.linux",
                    "absent",
                    "is required with io.backend = \"linux\" (the IMU device and the PWM motor channels, see README: Flying real hardware)",
                ));
            }
            (b, Some(_)) if b != IoBackendKind::Linux => {
                return Err(FieldError::text(
                    "io.linux",
                    "present",
                    "is only allowed with io.backend = \"linux\" (remove [io.linux] or set the backend)",
                ));
            }
            _ => {}
        }
        let Some(linux) = &io.linux else {
            return Ok(());
        };
        linux.validate().map_err(|e| match e {
            kestrel_hw::HwError::Config {
                field,
                value,
                message,
            } => FieldError::text(field, value, message),
            other => FieldError::text("io.linux", "invalid", other.to_string()),
        })?;
        if self.vision.source == VisionSource::Sim {
            return Err(FieldError::text(
                "vision.source",
                "\"sim\"",
                "must be \"mavlink\" or \"replay\" with io.backend = \"linux\": hardware has no ground truth for the simulated camera",
            ));
        }
        if self.stack.timing != Timing::Realtime {
            return Err(FieldError::text(
                "stack.timing",
                "\"lockstep\"",
                "must be \"realtime\" with io.backend = \"linux\": hardware cannot wait for the stack",
            ));
        }
        if self.imu.output != kestrel_plant::ImuOutput::Raw || self.estimator.is_none() {
            return Err(FieldError::text(
                "imu.output",
                format!("{:?}", self.imu.output),
                "must be \"raw\" with an [estimator] with io.backend = \"linux\": the IIO IMU delivers gyro and accelerometer, not attitude",
            ));
        }
        if self.mixer.is_none() {
            return Err(FieldError::text(
                "mixer",
                "absent",
                "is required with io.backend = \"linux\": the ESCs take rotor thrusts",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use crate::{ConfigError, IoBackendKind, RotorCurve, TcpRole, parse};

    fn jmavsim() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/jmavsim.toml"
        ))
        .unwrap()
    }

    fn field_of(text: &str) -> String {
        match parse(text, "t.toml") {
            Err(ConfigError::Invalid { error, .. }) => error.field,
            Err(e) => format!("other error: {e}"),
            Ok(_) => "accepted".into(),
        }
    }

    #[test]
    fn jmavsim_config_selects_px4_sim_with_its_table() {
        let c = parse(&jmavsim(), "jmavsim.toml").unwrap();
        assert_eq!(c.io.backend, IoBackendKind::PxSim);
        let p = c.io.px4_sim.unwrap();
        assert_eq!(p.role, TcpRole::Connect);
        assert_eq!(p.rotor_curve, RotorCurve::Linear);
        assert_eq!(p.motor_order, [0, 1, 2, 3]);
    }

    #[test]
    fn bad_px4_sim_keys_are_named() {
        let t = jmavsim();
        let bad = [
            (
                "address = \"127.0.0.1:4560\"",
                "address = \"localhost\"",
                "io.px4_sim.address",
            ),
            (
                "motor_order = [0, 1, 2, 3]",
                "motor_order = [0, 1, 1, 3]",
                "io.px4_sim.motor_order",
            ),
            (
                "rotor_max_thrust_n = 4.0              # N at u = 1",
                "rotor_max_thrust_n = -4.0",
                "io.px4_sim.rotor_max_thrust_n",
            ),
            (
                "truth_interval_ms = 4.0",
                "truth_interval_ms = 0.0",
                "io.px4_sim.truth_interval_ms",
            ),
            (
                "sensor_timeout_ms = 1000",
                "sensor_timeout_ms = 5",
                "io.px4_sim.sensor_timeout_ms",
            ),
            ("system_id = 1", "system_id = 0", "io.px4_sim.system_id"),
            (
                "[io]\nbackend = \"px4_sim\"",
                "[io]\nbackend = \"sim\"",
                "io.px4_sim",
            ),
        ];
        for (from, to, field) in bad {
            assert!(t.contains(from), "{from}");
            assert_eq!(field_of(&t.replacen(from, to, 1)), field, "{to}");
        }
        // backend px4_sim without the table.
        let cut = t.find("[io.px4_sim]").unwrap();
        assert_eq!(field_of(&t[..cut]), "io.px4_sim");
    }
}
