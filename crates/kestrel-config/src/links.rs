//! `[vision]` (pose source: simulated camera, MAVLink ingest or replay) and
//! `[telemetry]` (MAVLink ground-station link) sections.
//!
//! Addresses are `"ip:port"` strings (checked to parse as a socket address);
//! frames and time sources are names the `kestrel-mavlink` crate understands
//! (this crate stays free of networking dependencies).

use crate::{FieldError, StackConfig, Timing};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::PathBuf;

/// Where the vision process gets its poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisionSource {
    /// The simulated camera fed with `PlantTruth` (default).
    #[default]
    Sim,
    /// MAVLink poses (ATT_POS_MOCAP, VISION_POSITION_ESTIMATE, ODOMETRY) on UDP, see `[vision.mavlink]`.
    /// Real-time timing only.
    Mavlink,
    /// Poses of a recorded run (`flight.mcap`) or a CSV at their original timing, see `[vision.replay]`.
    Replay,
}

/// Inertial frame convention of incoming MAVLink poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseFrameSetting {
    /// x north, y east, z down, body FRD: Kestrel's own frame (default).
    #[default]
    Ned,
    /// x east, y north, z up, body FLU (ROS): position (x, y, z) ↦ (y, x, −z).
    Enu,
}

/// How the capture time of a MAVLink pose is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseTimeSetting {
    /// Capture = receive time − `latency_ms` (default).
    #[default]
    Latency,
    /// Capture = the sender's stamp mapped with a MAVLink TIMESYNC offset estimate.
    Timesync,
}

/// `[vision]`: the pose source of the vision process.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionSection {
    /// "sim" (default), "mavlink" or "replay".
    #[serde(default)]
    pub source: VisionSource,
    /// `[vision.mavlink]`: used with source = "mavlink".
    #[serde(default)]
    pub mavlink: VisionMavlinkSection,
    /// `[vision.replay]`: required with source = "replay".
    #[serde(default)]
    pub replay: Option<VisionReplaySection>,
}

/// `[vision.mavlink]`: the UDP pose listener.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionMavlinkSection {
    /// Address to listen on, `"ip:port"`. Default `"127.0.0.1:14540"`.
    #[serde(default = "d_pose_bind")]
    pub bind: String,
    /// "ned" (default) or "enu".
    #[serde(default)]
    pub frame: PoseFrameSetting,
    /// Sender system ids accepted (1..=255); empty = any. Default: any.
    #[serde(default)]
    pub allowed_system_ids: Vec<u8>,
    /// Sender component ids accepted; empty = any. Default: any.
    #[serde(default)]
    pub allowed_component_ids: Vec<u8>,
    /// "latency" (default) or "timesync".
    #[serde(default)]
    pub time_source: PoseTimeSetting,
    /// Assumed capture-to-receive latency, ms, in [0, 1000]. Default 0.
    #[serde(default)]
    pub latency_ms: f64,
    /// Poses older than this at receipt are dropped as stale, ms, in (0, 10000]. Default 500.
    #[serde(default = "d_max_age_ms")]
    pub max_age_ms: f64,
    /// Poses faster than this are dropped (flood guard), Hz, in (0, 10000]. Default 1000.
    #[serde(default = "d_max_rate_hz")]
    pub max_rate_hz: f64,
    /// With `time_source = "timesync"`: how often a TIMESYNC request is sent
    /// to the pose sender, ms, in [10, 60000]. Default 1000.
    #[serde(default = "d_timesync_period_ms")]
    pub timesync_period_ms: f64,
    /// With `time_source = "timesync"`: TIMESYNC answers with a longer round
    /// trip are ignored (the offset estimate assumes a symmetric path), ms,
    /// in (0, 1000]. Default 100.
    #[serde(default = "d_timesync_max_rtt_ms")]
    pub timesync_max_rtt_ms: f64,
    /// MAVLink 2 signing key file (32 raw bytes or 64 hex digits, mode 0600):
    /// only validly signed frames are accepted. Default: no signing.
    #[serde(default)]
    pub signing_key_file: Option<PathBuf>,
}

fn d_timesync_period_ms() -> f64 {
    1000.0
}
fn d_timesync_max_rtt_ms() -> f64 {
    100.0
}
fn d_pose_bind() -> String {
    "127.0.0.1:14540".into()
}
fn d_max_age_ms() -> f64 {
    500.0
}
fn d_max_rate_hz() -> f64 {
    1000.0
}

impl Default for VisionMavlinkSection {
    fn default() -> Self {
        Self {
            bind: d_pose_bind(),
            frame: PoseFrameSetting::default(),
            allowed_system_ids: Vec::new(),
            allowed_component_ids: Vec::new(),
            time_source: PoseTimeSetting::default(),
            latency_ms: 0.0,
            max_age_ms: d_max_age_ms(),
            max_rate_hz: d_max_rate_hz(),
            timesync_period_ms: d_timesync_period_ms(),
            timesync_max_rtt_ms: d_timesync_max_rtt_ms(),
            signing_key_file: None,
        }
    }
}

/// `[vision.replay]`: poses of a recorded run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionReplaySection {
    /// A run folder (its `flight.mcap` `/pose` topic), an `.mcap` file or a CSV
    /// `t_s,x_m,y_m,z_m[,qw,qx,qy,qz]` (inertial, e3 down). Relative paths are
    /// relative to the working directory. Required.
    pub path: PathBuf,
}

/// `[telemetry]`: MAVLink ground-station link (`kestrel process telemetry`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetrySection {
    /// Start the telemetry process with `kestrel fly`. Default false.
    #[serde(default)]
    pub enabled: bool,
    /// Where telemetry is sent (the GCS), `"ip:port"`. Default `"127.0.0.1:14550"` (QGroundControl).
    #[serde(default = "d_tel_target")]
    pub target: String,
    /// Local address commands are read on (and telemetry sent from). Default `"127.0.0.1:14551"`.
    #[serde(default = "d_tel_bind")]
    pub bind: String,
    /// Our MAVLink system id, 1..=255. Default 1.
    #[serde(default = "d_one")]
    pub system_id: u8,
    /// Our MAVLink component id, 1..=255. Default 1 (autopilot).
    #[serde(default = "d_one")]
    pub component_id: u8,
    /// HEARTBEAT rate, Hz, in (0, 100]. Default 1.
    #[serde(default = "d_one_f")]
    pub heartbeat_hz: f64,
    /// ATTITUDE_QUATERNION rate, Hz, in (0, 100]. Default 10.
    #[serde(default = "d_ten")]
    pub attitude_hz: f64,
    /// LOCAL_POSITION_NED rate, Hz, in (0, 100]. Default 10.
    #[serde(default = "d_ten")]
    pub position_hz: f64,
    /// SYS_STATUS rate, Hz, in (0, 100]. Default 1.
    #[serde(default = "d_one_f")]
    pub sys_status_hz: f64,
    /// GCS system ids whose commands are accepted; empty = any. Default: any.
    #[serde(default)]
    pub allowed_gcs_system_ids: Vec<u8>,
    /// GCS component ids whose commands are accepted; empty = any. Default: any.
    #[serde(default)]
    pub allowed_gcs_component_ids: Vec<u8>,
    /// MAVLink 2 signing key file of the command link (32 raw bytes or 64 hex
    /// digits, mode 0600 or 0400, owned by the user running Kestrel or root;
    /// relative paths are relative to the working directory, as for
    /// `vision.mavlink.signing_key_file`). When set, only validly signed
    /// MAVLink 2 commands are accepted and all telemetry is signed. The file
    /// is read (and its permissions checked) by the telemetry process at
    /// start, not here. Default: no signing.
    #[serde(default)]
    pub signing_key_file: Option<PathBuf>,
}

fn d_tel_target() -> String {
    "127.0.0.1:14550".into()
}
fn d_tel_bind() -> String {
    "127.0.0.1:14551".into()
}
fn d_one() -> u8 {
    1
}
fn d_one_f() -> f64 {
    1.0
}
fn d_ten() -> f64 {
    10.0
}

impl Default for TelemetrySection {
    fn default() -> Self {
        Self {
            enabled: false,
            target: d_tel_target(),
            bind: d_tel_bind(),
            system_id: 1,
            component_id: 1,
            heartbeat_hz: 1.0,
            attitude_hz: 10.0,
            position_hz: 10.0,
            sys_status_hz: 1.0,
            allowed_gcs_system_ids: Vec::new(),
            allowed_gcs_component_ids: Vec::new(),
            signing_key_file: None,
        }
    }
}

/// Parse `"ip:port"`; the error names `field`.
///
/// # Errors
/// [`FieldError`] naming `field` when `text` is not a socket address.
pub fn socket_addr(field: &str, text: &str) -> Result<SocketAddr, FieldError> {
    text.parse().map_err(|_| {
        FieldError::text(
            field,
            format!("{text:?}"),
            "must be an \"ip:port\" socket address, e.g. \"127.0.0.1:14540\"",
        )
    })
}

fn in_range(field: &str, v: f64, lo: f64, lo_incl: bool, hi: f64) -> Result<(), FieldError> {
    let ok = v.is_finite() && (if lo_incl { v >= lo } else { v > lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        let l = if lo_incl { "[" } else { "(" };
        Err(FieldError::num(
            field,
            v,
            format!("must be in {l}{lo}, {hi}]"),
        ))
    }
}

fn ids(field: &str, v: &[u8]) -> Result<(), FieldError> {
    if v.contains(&0) {
        return Err(FieldError::text(
            field,
            format!("{v:?}"),
            "ids must be in 1..=255 (0 is MAVLink's broadcast id)",
        ));
    }
    Ok(())
}

impl StackConfig {
    /// Check `[vision]`, `[telemetry]` and `stack.root_dir`.
    pub(crate) fn validate_links(&self) -> Result<(), FieldError> {
        if let Some(dir) = &self.stack.root_dir
            && !dir.is_absolute()
        {
            return Err(FieldError::text(
                "stack.root_dir",
                dir.display(),
                "must be an absolute path (e.g. /run/kestrel/<instance>); omit it for the default private root",
            ));
        }
        let v = &self.vision;
        let m = &v.mavlink;
        socket_addr("vision.mavlink.bind", &m.bind)?;
        ids("vision.mavlink.allowed_system_ids", &m.allowed_system_ids)?;
        ids(
            "vision.mavlink.allowed_component_ids",
            &m.allowed_component_ids,
        )?;
        in_range("vision.mavlink.latency_ms", m.latency_ms, 0.0, true, 1000.0)?;
        in_range(
            "vision.mavlink.max_age_ms",
            m.max_age_ms,
            0.0,
            false,
            10_000.0,
        )?;
        in_range(
            "vision.mavlink.max_rate_hz",
            m.max_rate_hz,
            0.0,
            false,
            10_000.0,
        )?;
        in_range(
            "vision.mavlink.timesync_period_ms",
            m.timesync_period_ms,
            10.0,
            true,
            60_000.0,
        )?;
        in_range(
            "vision.mavlink.timesync_max_rtt_ms",
            m.timesync_max_rtt_ms,
            0.0,
            false,
            1000.0,
        )?;
        if m.latency_ms >= m.max_age_ms {
            return Err(FieldError::num(
                "vision.mavlink.latency_ms",
                m.latency_ms,
                format!(
                    "must be below vision.mavlink.max_age_ms = {} (else every pose is stale)",
                    m.max_age_ms
                ),
            ));
        }
        match v.source {
            VisionSource::Sim => {}
            VisionSource::Mavlink => {
                if self.stack.timing == Timing::Lockstep {
                    return Err(FieldError::text(
                        "vision.source",
                        "\"mavlink\"",
                        "needs stack.timing = \"realtime\" (a wall-clock sender cannot be stepped in lockstep)",
                    ));
                }
            }
            VisionSource::Replay => {
                if v.replay.is_none() {
                    return Err(FieldError::text(
                        "vision.replay.path",
                        "absent",
                        "is required with vision.source = \"replay\"",
                    ));
                }
            }
        }
        if let Some(r) = &v.replay
            && r.path.as_os_str().is_empty()
        {
            return Err(FieldError::text(
                "vision.replay.path",
                "\"\"",
                "must name a run folder, an .mcap file or a CSV",
            ));
        }
        let t = &self.telemetry;
        let target = socket_addr("telemetry.target", &t.target)?;
        let bind = socket_addr("telemetry.bind", &t.bind)?;
        if target == bind {
            return Err(FieldError::text(
                "telemetry.bind",
                &t.bind,
                "must differ from telemetry.target",
            ));
        }
        if t.system_id == 0 {
            return Err(FieldError::text(
                "telemetry.system_id",
                0,
                "must be in 1..=255",
            ));
        }
        if t.component_id == 0 {
            return Err(FieldError::text(
                "telemetry.component_id",
                0,
                "must be in 1..=255",
            ));
        }
        for (f, hz) in [
            ("telemetry.heartbeat_hz", t.heartbeat_hz),
            ("telemetry.attitude_hz", t.attitude_hz),
            ("telemetry.position_hz", t.position_hz),
            ("telemetry.sys_status_hz", t.sys_status_hz),
        ] {
            in_range(f, hz, 0.0, false, 100.0)?;
        }
        ids(
            "telemetry.allowed_gcs_system_ids",
            &t.allowed_gcs_system_ids,
        )?;
        ids(
            "telemetry.allowed_gcs_component_ids",
            &t.allowed_gcs_component_ids,
        )?;
        if let Some(k) = &t.signing_key_file
            && (k.as_os_str().is_empty() || k.as_os_str().as_encoded_bytes().ends_with(b"/"))
        {
            return Err(FieldError::text(
                "telemetry.signing_key_file",
                format!("{:?}", k.display().to_string()),
                "must name a key file (absolute, or relative to the working directory); omit it for no command signing",
            ));
        }
        if t.enabled && v.source == VisionSource::Mavlink {
            let pose_bind = socket_addr("vision.mavlink.bind", &m.bind)?;
            if pose_bind == bind && bind.port() != 0 {
                return Err(FieldError::text(
                    "telemetry.bind",
                    &t.bind,
                    "must differ from vision.mavlink.bind (two sockets cannot share a port)",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/sitl.toml"
        ))
        .unwrap()
    }

    fn with(extra: &str) -> Result<StackConfig, crate::ConfigError> {
        crate::parse(&format!("{}\n{extra}", base()), "test")
    }

    #[test]
    fn defaults_are_sim_and_telemetry_off() {
        let c = with("").unwrap();
        assert_eq!(c.vision.source, VisionSource::Sim);
        assert!(!c.telemetry.enabled);
        assert!(c.stack.root_dir.is_none());
    }

    #[test]
    fn mavlink_source_parses() {
        let c = with(
            "[vision]\nsource = \"mavlink\"\n[vision.mavlink]\nbind = \"127.0.0.1:0\"\nframe = \"enu\"\nallowed_system_ids = [7]\nlatency_ms = 5\n",
        );
        // sitl.toml may be lockstep: then the source is refused, naming the field.
        match c {
            Ok(c) => {
                assert_eq!(c.vision.source, VisionSource::Mavlink);
                assert_eq!(c.vision.mavlink.frame, PoseFrameSetting::Enu);
                assert_eq!(c.vision.mavlink.allowed_system_ids, vec![7]);
            }
            Err(e) => assert_eq!(e.field(), Some("vision.source"), "{e}"),
        }
    }

    #[test]
    fn telemetry_signing_key_file_and_component_ids_are_accepted() {
        // The file need not exist at load: the telemetry process reads it
        // (and checks its permissions) at start, naming it in the error.
        for path in ["/nonexistent/kestrel/gcs.key", "keys/gcs.key"] {
            let c = with(&format!(
                "[telemetry]\nsigning_key_file = \"{path}\"\nallowed_gcs_component_ids = [190]\n"
            ))
            .unwrap();
            assert_eq!(
                c.telemetry.signing_key_file.as_deref(),
                Some(std::path::Path::new(path))
            );
            assert_eq!(c.telemetry.allowed_gcs_component_ids, vec![190]);
        }
        let c = with("").unwrap();
        assert!(c.telemetry.signing_key_file.is_none());
        assert!(c.telemetry.allowed_gcs_component_ids.is_empty());
    }

    #[test]
    fn bad_values_name_their_field() {
        for (extra, field) in [
            (
                "[vision.mavlink]\nbind = \"nonsense\"\n",
                "vision.mavlink.bind",
            ),
            (
                "[vision.mavlink]\nmax_age_ms = 0\n",
                "vision.mavlink.max_age_ms",
            ),
            (
                "[vision.mavlink]\nlatency_ms = 600\nmax_age_ms = 500\n",
                "vision.mavlink.latency_ms",
            ),
            (
                "[vision.mavlink]\ntimesync_period_ms = 5\n",
                "vision.mavlink.timesync_period_ms",
            ),
            (
                "[vision.mavlink]\ntimesync_max_rtt_ms = 0\n",
                "vision.mavlink.timesync_max_rtt_ms",
            ),
            (
                "[vision.mavlink]\nallowed_system_ids = [0]\n",
                "vision.mavlink.allowed_system_ids",
            ),
            ("[vision]\nsource = \"replay\"\n", "vision.replay.path"),
            ("[telemetry]\ntarget = \"x\"\n", "telemetry.target"),
            ("[telemetry]\nattitude_hz = 0\n", "telemetry.attitude_hz"),
            ("[telemetry]\nsystem_id = 0\n", "telemetry.system_id"),
            (
                "[telemetry]\nallowed_gcs_component_ids = [0]\n",
                "telemetry.allowed_gcs_component_ids",
            ),
            (
                "[telemetry]\nsigning_key_file = \"\"\n",
                "telemetry.signing_key_file",
            ),
            (
                "[telemetry]\nsigning_key_file = \"/etc/kestrel/\"\n",
                "telemetry.signing_key_file",
            ),
            (
                "[telemetry]\nbind = \"127.0.0.1:14550\"\n",
                "telemetry.bind",
            ),
        ] {
            let e = with(extra).unwrap_err();
            assert_eq!(e.field(), Some(field), "{extra}: {e}");
        }
    }
}
