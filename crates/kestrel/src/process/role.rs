//! The five processes and their configured rates.

use kestrel_bus::msg::process_id;
use kestrel_config::StackConfig;

/// One of the five processes (four flight processes and the optional telemetry link).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum Role {
    /// Plant simulator (or hardware driver): sensors out, actuator command in.
    Io,
    /// Fast loop: attitude law (31), (37), (41) and mixer on every IMU sample.
    Attitude,
    /// Slow loop: position law (16)–(19) on every pose (or at a fixed rate).
    Guidance,
    /// Pose source: the simulated camera, MAVLink ingest or a replay (`[vision] source`).
    Vision,
    /// Optional MAVLink ground-station link (`[telemetry] enabled`; see
    /// [`telemetry`](super::telemetry)): listens to the flight topics, publishes operator
    /// setpoints; never in the attitude loop's path.
    Telemetry,
}

impl Role {
    /// All roles, in the order the launcher stops them (motors first).
    pub const STOP_ORDER: [Role; 5] = [
        Role::Attitude,
        Role::Io,
        Role::Guidance,
        Role::Vision,
        Role::Telemetry,
    ];

    /// The process name (`"io"`, ...), also its iceoryx2 node name and the
    /// `kestrel process` argument.
    pub fn name(self) -> &'static str {
        match self {
            Role::Io => "io",
            Role::Attitude => "attitude",
            Role::Guidance => "guidance",
            Role::Vision => "vision",
            Role::Telemetry => "telemetry",
        }
    }

    /// The `kestrel_bus::msg::process_id` of the role.
    pub fn id(self) -> u32 {
        match self {
            Role::Io => process_id::IO,
            Role::Attitude => process_id::ATTITUDE,
            Role::Guidance => process_id::GUIDANCE,
            Role::Vision => process_id::VISION,
            Role::Telemetry => process_id::TELEMETRY,
        }
    }

    /// The role of a `process_id`, if it is one of the five.
    pub fn from_id(id: u32) -> Option<Role> {
        Role::STOP_ORDER.into_iter().find(|r| r.id() == id)
    }

    /// The configured loop rate of the role, Hz: io = plant rate, attitude =
    /// IMU rate, guidance = camera rate (trigger `pose`) or its own rate,
    /// vision = camera rate (poses published per second).
    pub fn configured_rate_hz(self, cfg: &StackConfig) -> f64 {
        match self {
            Role::Io => cfg.plant.step_hz,
            Role::Attitude => cfg.imu_rate_hz(),
            Role::Guidance => cfg.guidance_rate_hz(),
            Role::Vision => cfg.camera_rate_hz(),
            Role::Telemetry => 1e9 / kestrel_mavlink::node::TELEMETRY_PERIOD_NS as f64,
        }
    }

    pub(crate) fn section(self, cfg: &StackConfig) -> &kestrel_config::ProcessSection {
        match self {
            Role::Io => &cfg.processes.io,
            Role::Attitude => &cfg.processes.attitude,
            Role::Guidance => &cfg.processes.guidance,
            Role::Vision => &cfg.processes.vision,
            Role::Telemetry => &cfg.processes.telemetry,
        }
    }
}
