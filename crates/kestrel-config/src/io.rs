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
}

/// `[io]`: the io backend and its settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoSection {
    /// `"sim"` (default) or `"linux"`.
    #[serde(default)]
    pub backend: IoBackendKind,
    /// `[io.linux]`: required with `backend = "linux"`, refused otherwise.
    #[serde(default)]
    pub linux: Option<kestrel_hw::LinuxIoConfig>,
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
            (IoBackendKind::Sim, Some(_)) => {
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
