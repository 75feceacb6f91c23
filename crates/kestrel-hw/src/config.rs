//! `[io.linux]`: the hardware backend's configuration (typed, `deny_unknown_fields`,
//! units in key names, validated with errors naming the field).
//!
//! Until the lead wires it into `kestrel-config` (as `[io] backend = "linux"`), it
//! lives in a separate TOML file with the same `[io.linux]` tables, read by
//! [`load_hardware_file`] (`kestrel preflight --hardware F`, `kestrel motor-test --hardware F`):
//!
//! ```toml
//! [io.linux]
//! device_root = "/"                 # the tree holding sys/ and dev/ ("/" on a board)
//!
//! [io.linux.imu]
//! device = "iio:device0"            # /sys/bus/iio/devices/<device>, /dev/<device>
//! expect_name = "icm42600"          # optional: must equal the device's `name`
//! trigger = "icm42600-dev0"         # optional: written to trigger/current_trigger
//! buffer_length = 64                # scans the kernel buffer holds
//! axes = ["+x", "-y", "-z"]         # body (FRD) axis i = sign × sensor axis
//! magnetometer = false              # also capture in_magn_{x,y,z} of this device
//! gap_timeout_ms = 50.0             # no scan for this long: failsafe, motors to the safe pulse
//!
//! [io.linux.pwm]
//! protocol = "pwm"                  # "pwm" (1000–2000 µs at 50–490 Hz) | "oneshot125" (125–250 µs)
//! rate_hz = 400.0
//! min_us = 1000.0                   # disarmed / safe pulse
//! idle_us = 1100.0                  # armed, zero thrust
//! max_us = 2000.0                   # full thrust
//! arm_delay_ms = 3000.0             # safe pulse held before arming is allowed (ESC start-up)
//! thrust_curve = [[0.0, 1100.0], [6.0, 1550.0], [12.0, 2000.0]]  # [rotor thrust N, pulse µs]
//! motor_test_max_us = 1150.0        # highest pulse `kestrel motor-test` will send
//!
//! [[io.linux.pwm.motors]]           # in mixer order (kestrel_control::mixer: 0 front right, 1 rear left, 2 front left, 3 rear right)
//! chip = 0
//! channel = 0
//! ```

use crate::HwError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A TOML file holding only `[io.linux]` (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardwareFile {
    /// `[io]`.
    pub io: IoTable,
}

/// `[io]` of a hardware file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoTable {
    /// `[io.linux]`.
    pub linux: LinuxIoConfig,
}

/// `[io.linux]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinuxIoConfig {
    /// Root of the tree holding `sys/` and `dev/`: `/` on a board, a temp dir
    /// for the emulated tree. Default `/`.
    #[serde(default = "default_root")]
    pub device_root: PathBuf,
    /// `[io.linux.imu]`.
    pub imu: ImuConfig,
    /// `[io.linux.pwm]`.
    pub pwm: PwmConfig,
}

fn default_root() -> PathBuf {
    PathBuf::from("/")
}

/// `[io.linux.imu]`: an IIO device with gyro and accelerometer channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// IIO device directory name, `iio:deviceN`.
    pub device: String,
    /// If set, the device's `name` attribute must equal it (guards against renumbering).
    #[serde(default)]
    pub expect_name: Option<String>,
    /// Trigger written to `trigger/current_trigger` (e.g. the driver's own
    /// data-ready trigger `icm42600-dev0`); none: leave it as it is (drivers
    /// with their own FIFO need none).
    #[serde(default)]
    pub trigger: Option<String>,
    /// `buffer/length`, scans (1..=65536). Default 64.
    #[serde(default = "default_buffer_length")]
    pub buffer_length: u32,
    /// Sensor → body (FRD) axes: entry i is `"+x"`, `"-y"`, ... meaning body
    /// axis i = sign × that sensor axis. Default `["+x", "+y", "+z"]`.
    #[serde(default = "default_axes")]
    pub axes: [String; 3],
    /// Also capture `in_magn_{x,y,z}` of the same device. Default false.
    #[serde(default)]
    pub magnetometer: bool,
    /// No scan for this long (stack time) after start is a fatal sensor gap:
    /// the io backend puts the motors to the safe pulse and ends the flight,
    /// ms in [1, 1000]. Default 50.
    #[serde(default = "default_gap_timeout_ms")]
    pub gap_timeout_ms: f64,
}

fn default_gap_timeout_ms() -> f64 {
    50.0
}

fn default_buffer_length() -> u32 {
    64
}

fn default_axes() -> [String; 3] {
    ["+x".into(), "+y".into(), "+z".into()]
}

/// ESC signal protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EscProtocol {
    /// Standard servo PWM: pulses in 1000–2000 µs (calibration may use 900–2100 µs), 50–490 Hz.
    Pwm,
    /// OneShot125: pulses in 125–250 µs, 50–4000 Hz (period longer than the max pulse).
    Oneshot125,
}

impl EscProtocol {
    /// Allowed pulse range, µs (calibration values must lie inside).
    pub fn pulse_range_us(self) -> (f64, f64) {
        match self {
            Self::Pwm => (900.0, 2100.0),
            Self::Oneshot125 => (100.0, 275.0),
        }
    }
    /// Allowed rate range, Hz.
    pub fn rate_range_hz(self) -> (f64, f64) {
        match self {
            Self::Pwm => (50.0, 490.0),
            Self::Oneshot125 => (50.0, 4000.0),
        }
    }
}

/// One motor output: `/sys/class/pwm/pwmchip<chip>/pwm<channel>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorChannel {
    /// PWM chip number N of `pwmchipN`.
    pub chip: u32,
    /// Channel M of `pwmM` on that chip.
    pub channel: u32,
}

/// `[io.linux.pwm]`: ESC outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PwmConfig {
    /// "pwm" or "oneshot125".
    pub protocol: EscProtocol,
    /// Pulse repetition rate, Hz (pwm: 50–490; oneshot125: 50–4000).
    pub rate_hz: f64,
    /// Disarmed / safe pulse, µs (the ESC's "throttle zero").
    pub min_us: f64,
    /// Armed pulse at zero thrust, µs (≥ min_us).
    pub idle_us: f64,
    /// Full-thrust pulse, µs (> idle_us; shorter than the period).
    pub max_us: f64,
    /// How long the safe pulse must have been output before [`crate::pwm::EscOutputs::arm`]
    /// is allowed, ms (ESC start-up; 0..=60000). Default 3000.
    #[serde(default = "default_arm_delay_ms")]
    pub arm_delay_ms: f64,
    /// Rotor thrust → pulse curve: `[thrust_n, pulse_us]` points, both strictly
    /// increasing, thrust ≥ 0, pulses in [idle_us, max_us]; linear in between,
    /// clamped (and reported as saturated) outside. At least 2 points.
    pub thrust_curve: Vec<[f64; 2]>,
    /// Highest pulse `kestrel motor-test` sends, µs (in (idle_us, max_us]).
    /// Default: idle + 10 % of (max − idle).
    #[serde(default)]
    pub motor_test_max_us: Option<f64>,
    /// The four motors in mixer order.
    pub motors: Vec<MotorChannel>,
}

fn default_arm_delay_ms() -> f64 {
    3000.0
}

impl PwmConfig {
    /// Period, ns (rounded to whole ns).
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// The `motor_test_max_us` in effect.
    pub fn motor_test_limit_us(&self) -> f64 {
        self.motor_test_max_us
            .unwrap_or(self.idle_us + 0.1 * (self.max_us - self.idle_us))
    }
}

impl LinuxIoConfig {
    /// Validate every field; errors name the dotted key and what is allowed.
    ///
    /// # Errors
    /// The first invalid field.
    pub fn validate(&self) -> Result<(), HwError> {
        let imu = &self.imu;
        let dev_ok = imu
            .device
            .strip_prefix("iio:device")
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
        if !dev_ok {
            return Err(HwError::config(
                "io.linux.imu.device",
                format!("{:?}", imu.device),
                "must be an IIO device name \"iio:deviceN\" (see /sys/bus/iio/devices/)",
            ));
        }
        if !(1..=65536).contains(&imu.buffer_length) {
            return Err(HwError::config(
                "io.linux.imu.buffer_length",
                imu.buffer_length,
                "must be in 1..=65536 scans",
            ));
        }
        axis_map(&imu.axes)?;
        if !(imu.gap_timeout_ms.is_finite() && (1.0..=1000.0).contains(&imu.gap_timeout_ms)) {
            return Err(HwError::config(
                "io.linux.imu.gap_timeout_ms",
                imu.gap_timeout_ms,
                "must be in [1, 1000] ms",
            ));
        }
        if let Some(t) = &imu.trigger
            && (t.is_empty() || t.contains('\n'))
        {
            return Err(HwError::config(
                "io.linux.imu.trigger",
                format!("{t:?}"),
                "must be a trigger name from /sys/bus/iio/devices/trigger*/name",
            ));
        }
        let p = &self.pwm;
        let (rlo, rhi) = p.protocol.rate_range_hz();
        if !(p.rate_hz.is_finite() && (rlo..=rhi).contains(&p.rate_hz)) {
            return Err(HwError::config(
                "io.linux.pwm.rate_hz",
                p.rate_hz,
                format!("must be in [{rlo}, {rhi}] Hz for protocol {:?}", p.protocol),
            ));
        }
        let (plo, phi) = p.protocol.pulse_range_us();
        for (name, v) in [
            ("min_us", p.min_us),
            ("idle_us", p.idle_us),
            ("max_us", p.max_us),
        ] {
            if !(v.is_finite() && (plo..=phi).contains(&v)) {
                return Err(HwError::config(
                    format!("io.linux.pwm.{name}"),
                    v,
                    format!(
                        "must be a pulse in [{plo}, {phi}] µs for protocol {:?}",
                        p.protocol
                    ),
                ));
            }
        }
        if p.idle_us < p.min_us {
            return Err(HwError::config(
                "io.linux.pwm.idle_us",
                p.idle_us,
                "must be >= io.linux.pwm.min_us",
            ));
        }
        if p.max_us <= p.idle_us {
            return Err(HwError::config(
                "io.linux.pwm.max_us",
                p.max_us,
                "must be > io.linux.pwm.idle_us",
            ));
        }
        let period_us = 1e6 / p.rate_hz;
        if p.max_us >= period_us {
            return Err(HwError::config(
                "io.linux.pwm.rate_hz",
                p.rate_hz,
                format!(
                    "its period {period_us:.1} µs must be longer than max_us = {} µs",
                    p.max_us
                ),
            ));
        }
        if !(p.arm_delay_ms.is_finite() && (0.0..=60_000.0).contains(&p.arm_delay_ms)) {
            return Err(HwError::config(
                "io.linux.pwm.arm_delay_ms",
                p.arm_delay_ms,
                "must be in [0, 60000] ms",
            ));
        }
        if p.thrust_curve.len() < 2 {
            return Err(HwError::config(
                "io.linux.pwm.thrust_curve",
                format!("{} points", p.thrust_curve.len()),
                "needs at least 2 [thrust_n, pulse_us] points",
            ));
        }
        for (i, pt) in p.thrust_curve.iter().enumerate() {
            let [t, u] = *pt;
            let field = format!("io.linux.pwm.thrust_curve[{i}]");
            if !(t.is_finite() && t >= 0.0) {
                return Err(HwError::config(
                    field,
                    t,
                    "thrust_n must be finite and >= 0",
                ));
            }
            if !(u.is_finite() && u >= p.idle_us && u <= p.max_us) {
                return Err(HwError::config(
                    field,
                    u,
                    "pulse_us must lie in [idle_us, max_us]",
                ));
            }
            if i > 0 {
                let [t0, u0] = p.thrust_curve[i - 1];
                if t <= t0 || u <= u0 {
                    return Err(HwError::config(
                        field,
                        format!("[{t}, {u}]"),
                        "thrust_n and pulse_us must both increase strictly along the curve",
                    ));
                }
            }
        }
        let lim = p.motor_test_limit_us();
        if !(lim.is_finite() && lim > p.idle_us && lim <= p.max_us) {
            return Err(HwError::config(
                "io.linux.pwm.motor_test_max_us",
                lim,
                "must be in (idle_us, max_us]",
            ));
        }
        if p.motors.len() != 4 {
            return Err(HwError::config(
                "io.linux.pwm.motors",
                format!("{} entries", p.motors.len()),
                "needs exactly 4 [[io.linux.pwm.motors]] entries (quad-X, mixer order)",
            ));
        }
        for (i, m) in p.motors.iter().enumerate() {
            if p.motors[..i].contains(m) {
                return Err(HwError::config(
                    format!("io.linux.pwm.motors[{i}]"),
                    format!("pwmchip{}/pwm{}", m.chip, m.channel),
                    "is used by two motors",
                ));
            }
        }
        Ok(())
    }

    /// `/sys/bus/iio/devices/<device>` under [`Self::device_root`].
    pub fn iio_dir(&self) -> PathBuf {
        crate::sysfs::under(&self.device_root, "/sys/bus/iio/devices").join(&self.imu.device)
    }

    /// `/dev/<device>` under [`Self::device_root`].
    pub fn iio_dev(&self) -> PathBuf {
        crate::sysfs::under(&self.device_root, "/dev").join(&self.imu.device)
    }

    /// `/sys/class/pwm/pwmchip<chip>` under [`Self::device_root`].
    pub fn pwm_chip_dir(&self, chip: u32) -> PathBuf {
        crate::sysfs::under(&self.device_root, "/sys/class/pwm").join(format!("pwmchip{chip}"))
    }
}

/// Parse the `axes` entries into (sensor axis index, sign) per body axis.
///
/// # Errors
/// An entry is not `[+-][xyz]` or a sensor axis is used twice.
pub fn axis_map(axes: &[String; 3]) -> Result<[(usize, f64); 3], HwError> {
    let mut out = [(0usize, 1.0f64); 3];
    for (i, a) in axes.iter().enumerate() {
        let b = a.as_bytes();
        let parsed = match b {
            [s @ (b'+' | b'-'), ax @ (b'x' | b'y' | b'z')] => {
                Some(((ax - b'x') as usize, if *s == b'-' { -1.0 } else { 1.0 }))
            }
            _ => None,
        };
        let Some(p) = parsed else {
            return Err(HwError::config(
                format!("io.linux.imu.axes[{i}]"),
                format!("{a:?}"),
                "must be one of \"+x\", \"-x\", \"+y\", \"-y\", \"+z\", \"-z\"",
            ));
        };
        if out[..i].iter().any(|(ax, _)| *ax == p.0) {
            return Err(HwError::config(
                format!("io.linux.imu.axes[{i}]"),
                format!("{a:?}"),
                "uses a sensor axis twice (the map must be a signed permutation)",
            ));
        }
        out[i] = p;
    }
    Ok(out)
}

/// Read, parse and validate a hardware file (`[io.linux]` only).
///
/// # Errors
/// The file cannot be read, does not parse (the message names the key), or a value is invalid.
pub fn load_hardware_file(path: &Path) -> Result<LinuxIoConfig, HwError> {
    let text = std::fs::read_to_string(path).map_err(|source| HwError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let file: HardwareFile = toml::from_str(&text).map_err(|e| {
        HwError::config(
            path.display().to_string(),
            "(file)",
            e.message().to_string() + &span_line(&text, e.span()),
        )
    })?;
    file.io.linux.validate().map_err(|e| match e {
        HwError::Config {
            field,
            value,
            message,
        } => HwError::Config {
            field: format!("{}: {field}", path.display()),
            value,
            message,
        },
        other => other,
    })?;
    Ok(file.io.linux)
}

fn span_line(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    span.map(|s| {
        let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
        format!(" (line {line})")
    })
    .unwrap_or_default()
}
