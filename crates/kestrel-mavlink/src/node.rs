//! The MAVLink edge as nodes of the task graph (`kestrel_nodes::graph`):
//! [`TelemetryNode`] (the ground-station link) and [`PoseIngestNode`] (the
//! `mavlink` pose source), both [`Trigger::Wall`] nodes that own a UDP
//! socket, plus [`ReplaySource`] (the `replay` pose source, a
//! [`PoseSource`] for the ordinary vision node). The processes only pick a
//! node and a driver (`kestrel::process::{telemetry, vision}`).
//!
//! Both network nodes run under the realtime driver in either timing mode
//! (their sockets live on wall-clock time; they are not stages of the tick
//! order), and both are [`Node::finished`] at once when the launcher is gone
//! (nothing to bring to a safe end).

use crate::policy::{Action, CommandPolicy};
use crate::{
    CommandDecision, Frame, IngestCounters, IngestError, PoseIngest, PoseIngestConfig, PoseReplay,
    ReplayError, ReplayPlayer, Severity, SigningKey, Telemetry, TelemetryConfig, TelemetryError,
    TelemetryInput, TelemetryRates, TimeSource,
};
use kestrel_bus::msg::{PlantTruth, PoseSample, mode, process_id};
use kestrel_config::{FieldError, PoseFrameSetting, PoseTimeSetting, StackConfig};
use kestrel_nodes::PoseSource;
use kestrel_nodes::graph::{
    InputDecl, Mailbox, Need, Node, NodeDecl, NodeId, NodeStatus, Phase, Port, Trigger,
};
use std::fmt::Write as _;
use std::path::PathBuf;

/// Loop period of the telemetry node, ns (200 Hz: well above every send rate).
pub const TELEMETRY_PERIOD_NS: u64 = 5_000_000;
/// Vision is "healthy" in SYS_STATUS while a pose arrived within this, ns.
pub const VISION_OK_NS: u64 = 500_000_000;
/// Socket poll period of the `mavlink` pose source, ns (1 kHz).
pub const INGEST_PERIOD_NS: u64 = 1_000_000;
/// A gap between accepted poses longer than this many expected periods counts as missed.
pub const GAP_FACTOR: u64 = 3;
/// Silence after which the `mavlink` source's status reports FAILSAFE, ns
/// (guidance's own vision timeout decides the failsafe; this is only the flag).
pub const SILENT_NS: u64 = 500_000_000;

/// Why a MAVLink node cannot start (each names the configuration field).
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// An address field does not parse.
    #[error(transparent)]
    Field(#[from] FieldError),
    /// A signing key file is missing, malformed or too open.
    #[error("{field} {path}: {source}")]
    Key {
        /// The configuration key.
        field: &'static str,
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        source: IngestError,
    },
    /// The telemetry link cannot be opened.
    #[error("telemetry: cannot open the MAVLink link: {0}")]
    Telemetry(#[from] TelemetryError),
    /// The pose ingest socket cannot be opened.
    #[error("vision: cannot start the MAVLink ingest: {0}")]
    Ingest(IngestError),
    /// The replay file cannot be used.
    #[error("vision.replay.path {path}: {source}")]
    Replay {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        source: ReplayError,
    },
    /// `vision.source = "replay"` without `[vision.replay]`.
    #[error("vision.replay.path is required with vision.source = \"replay\"")]
    NoReplay,
}

fn key(field: &'static str, path: &std::path::Path) -> Result<SigningKey, SetupError> {
    SigningKey::from_file(path).map_err(|source| SetupError::Key {
        field,
        path: path.to_path_buf(),
        source,
    })
}

/// The [`TelemetryConfig`] of `[telemetry]`, with the command-signing key
/// read from `telemetry.signing_key_file` when set.
///
/// # Errors
/// An unparsable address, or an unreadable, malformed or too-open key file
/// (the error names the key and the file).
pub fn telemetry_config(cfg: &StackConfig) -> Result<TelemetryConfig, SetupError> {
    let t = &cfg.telemetry;
    let target = kestrel_config::links::socket_addr("telemetry.target", &t.target)?;
    let bind = kestrel_config::links::socket_addr("telemetry.bind", &t.bind)?;
    let mut c = TelemetryConfig::new(target, bind);
    c.system_id = t.system_id;
    c.component_id = t.component_id;
    c.rates = TelemetryRates {
        heartbeat_hz: t.heartbeat_hz,
        attitude_hz: t.attitude_hz,
        position_hz: t.position_hz,
        sys_status_hz: t.sys_status_hz,
    };
    c.allowed_gcs_system_ids = t.allowed_gcs_system_ids.clone();
    c.allowed_gcs_component_ids = t.allowed_gcs_component_ids.clone();
    if let Some(path) = &t.signing_key_file {
        c.signing_key = Some(key("telemetry.signing_key_file", path)?);
    }
    Ok(c)
}

/// The [`PoseIngestConfig`] of `[vision.mavlink]`.
///
/// # Errors
/// An unparsable bind address or an unreadable / unprotected signing key file.
pub fn ingest_config(cfg: &StackConfig) -> Result<PoseIngestConfig, SetupError> {
    let m = &cfg.vision.mavlink;
    let bind = kestrel_config::links::socket_addr("vision.mavlink.bind", &m.bind)?;
    let mut c = PoseIngestConfig::new(bind);
    c.frame = match m.frame {
        PoseFrameSetting::Ned => Frame::Ned,
        PoseFrameSetting::Enu => Frame::Enu,
    };
    c.allowed_system_ids = m.allowed_system_ids.clone();
    c.allowed_component_ids = m.allowed_component_ids.clone();
    c.time_source = match m.time_source {
        PoseTimeSetting::Latency => TimeSource::Latency,
        PoseTimeSetting::Timesync => TimeSource::Timesync,
    };
    c.latency_ms = m.latency_ms;
    c.max_age_ms = m.max_age_ms;
    c.max_rate_hz = m.max_rate_hz;
    c.timesync_period_ms = m.timesync_period_ms;
    c.timesync_max_rtt_ms = m.timesync_max_rtt_ms;
    if let Some(path) = &m.signing_key_file {
        c.signing_key = Some(key("vision.mavlink.signing_key_file", path)?);
    }
    Ok(c)
}

const TELEMETRY_INPUTS: &[InputDecl] = &[
    InputDecl {
        port: Port::Truth,
        need: Need::Latest,
        queue: 16,
    },
    InputDecl {
        port: Port::Command,
        need: Need::Latest,
        queue: 16,
    },
    InputDecl {
        port: Port::Pose,
        need: Need::Latest,
        queue: 8,
    },
    InputDecl {
        port: Port::Status,
        need: Need::Every,
        queue: 32,
    },
    InputDecl {
        port: Port::PositionApplied,
        need: Need::Latest,
        queue: 8,
    },
];

/// Flight processes whose status telemetry follows (io, attitude, guidance, vision).
const FLIGHT_PROCESSES: usize = 4;

/// The ground-station link as a node (see `kestrel::process::telemetry`
/// for what it reports and which commands it takes).
///
/// Every [`TELEMETRY_PERIOD_NS`] it takes the newest flight samples and
/// every status, reads at most 64 command datagrams and sends what is due
/// (HEARTBEAT, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, SYS_STATUS at
/// `[telemetry]` rates; STATUSTEXT for failsafe entries/exits of any flight
/// process). Accepted operator setpoints go out on
/// [`Port::PositionRequest`], LAND requests on [`Port::LandRequest`].
/// Status: rate = accepted commands, rejected = refused commands plus
/// frames dropped by the signing check, text = the last denial.
#[derive(Debug)]
pub struct TelemetryNode {
    link: Telemetry,
    policy: CommandPolicy,
    lockstep: bool,
    descent_rate_mps: f64,
    input: TelemetryInput,
    have_state: bool,
    /// io has no ground truth (hardware backend): state from the estimate and the poses.
    hardware: bool,
    last_pose_ns: Option<u64>,
    modes: [u32; FLIGHT_PROCESSES],
    failsafes: [u64; FLIGHT_PROCESSES],
    was_armed: bool,
    yaw_d: f64,
    accepted: u64,
    denied: u64,
    rejected: u64,
    text: String,
    text_new: bool,
}

impl TelemetryNode {
    /// The link of `[telemetry]` (socket bound), the command policy of `cfg`.
    ///
    /// # Errors
    /// [`SetupError`] naming the field or the socket.
    pub fn new(cfg: &StackConfig) -> Result<Self, SetupError> {
        let link = Telemetry::new(telemetry_config(cfg)?)?;
        Ok(Self {
            link,
            policy: CommandPolicy::from_config(cfg),
            lockstep: cfg.stack.timing == kestrel_config::Timing::Lockstep,
            descent_rate_mps: cfg.failsafe.descent_rate_mps,
            input: TelemetryInput {
                quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
                mode: mode::STARTING,
                ..TelemetryInput::default()
            },
            have_state: false,
            hardware: false,
            last_pose_ns: None,
            modes: [mode::STARTING; FLIGHT_PROCESSES],
            failsafes: [0; FLIGHT_PROCESSES],
            was_armed: false,
            yaw_d: cfg.guidance.yaw_deg.to_radians(),
            accepted: 0,
            denied: 0,
            rejected: 0,
            text: String::with_capacity(128),
            text_new: false,
        })
    }

    /// The link (local address, counters, signing).
    pub fn link(&self) -> &Telemetry {
        &self.link
    }

    fn take_inputs(&mut self, inbox: &Mailbox, now: u64) {
        if let Some(t) = inbox.truth.last() {
            // Hardware (io.backend = "linux") has no ground truth: its
            // PlantTruth carries no state (all-zero quaternion); report the
            // estimate and the poses instead.
            self.hardware = !kestrel_nodes::has_ground_truth(t);
            if !self.hardware {
                self.input.position_m = t.position_m;
                self.input.velocity_mps = t.velocity_mps;
                self.input.quaternion_wxyz = t.quaternion_wxyz;
                self.input.angular_rate_rps = t.angular_rate_rps;
                self.have_state = true;
            }
        }
        if let Some(c) = inbox.command.last() {
            self.input.armed = c.armed != 0;
            if self.hardware && c.attitude_wxyz.iter().any(|v| *v != 0.0) {
                self.input.quaternion_wxyz = c.attitude_wxyz;
                self.input.angular_rate_rps = c.angular_rate_rps;
                self.have_state = true;
            }
        }
        if let Some(p) = inbox.pose.last() {
            self.last_pose_ns = Some(p.receive_ns.max(p.header.stamp_ns));
            if self.hardware {
                self.input.position_m = p.position_m;
            }
        }
        if let Some(a) = inbox.position_applied.last() {
            self.yaw_d = a.yaw_rad;
        }
        for s in inbox.status.as_slice() {
            let Ok(i) = usize::try_from(s.process) else {
                continue;
            };
            if i >= FLIGHT_PROCESSES {
                continue;
            }
            let name = process_id::name(s.process);
            if s.mode == mode::FAILSAFE && self.modes[i] != mode::FAILSAFE
                || s.failsafe_events > self.failsafes[i]
            {
                let text = format!("{name} FAILSAFE {}", s.last_error());
                self.link.push_event(Severity::Critical, &text);
            } else if s.mode != mode::FAILSAFE && self.modes[i] == mode::FAILSAFE {
                self.link
                    .push_event(Severity::Info, &format!("{name} failsafe cleared"));
            }
            self.modes[i] = s.mode;
            self.failsafes[i] = self.failsafes[i].max(s.failsafe_events);
        }
        self.input.mode = if self.modes.contains(&mode::FAILSAFE) {
            mode::FAILSAFE
        } else {
            self.modes.iter().copied().min().unwrap_or(mode::STARTING)
        };
        // Real time: any pose within VISION_OK_NS; lockstep stamps are
        // simulated ns, then only the vision status counts.
        let fresh = self.lockstep
            || self
                .last_pose_ns
                .is_some_and(|t| now.saturating_sub(t) < VISION_OK_NS);
        self.input.vision_ok = fresh && self.modes[process_id::VISION as usize] != mode::FAILSAFE;
    }

    fn act(&mut self, action: &Action, out: &mut Mailbox) {
        match action {
            Action::Publish(sp) => {
                out.position_request.push(*sp);
                self.yaw_d = sp.yaw_rad;
                tracing::info!(
                    x = sp.position_m[0],
                    y = sp.position_m[1],
                    z = sp.position_m[2],
                    yaw_rad = sp.yaw_rad,
                    "telemetry: operator setpoint"
                );
            }
            Action::Land(sp) => {
                out.land_request.push(*sp);
                let text = format!(
                    "LAND in progress: descending at {:.2} m/s",
                    self.descent_rate_mps
                );
                self.link.push_event(Severity::Info, &text);
                tracing::info!(
                    x = sp.position_m[0],
                    y = sp.position_m[1],
                    "telemetry: operator LAND"
                );
            }
            Action::None => {}
        }
    }
}

impl Node for TelemetryNode {
    fn decl(&self) -> NodeDecl {
        NodeDecl {
            id: NodeId::Telemetry,
            inputs: TELEMETRY_INPUTS,
            outputs: &[Port::PositionRequest, Port::LandRequest],
            trigger: Trigger::Wall,
            period_ticks: 1,
            period_ns: TELEMETRY_PERIOD_NS,
            rate_port: Port::PositionRequest,
            idle_without_input: false,
        }
    }

    fn step(&mut self, _phase: Phase, now: u64, inbox: &Mailbox, out: &mut Mailbox) {
        self.take_inputs(inbox, now);
        let position = self.have_state.then_some(self.input.position_m);
        let armed = self.input.armed;
        let mut actions: [Option<Action>; 4] = [None; 4];
        let mut n_actions = 0usize;
        let mut denied: Option<String> = None;
        let (policy, yaw_d) = (&self.policy, self.yaw_d);
        let accepted = self.link.poll_commands(now, |cmd| {
            let (decision, action) = policy.decide(cmd, position, yaw_d, armed, now);
            if action != Action::None {
                if n_actions < actions.len() {
                    actions[n_actions] = Some(action);
                    n_actions += 1;
                } else {
                    return CommandDecision::Deny("too many commands at once".into());
                }
            }
            if let CommandDecision::Deny(r) = &decision {
                denied = Some(r.clone());
            }
            decision
        });
        for action in actions.iter().flatten() {
            self.act(action, out);
        }
        // A LAND in progress ends with the disarm at the touchdown: final
        // COMMAND_ACK ACCEPTED and a STATUSTEXT.
        if self.was_armed && !self.input.armed && self.link.command_in_progress() {
            let text = format!(
                "LAND: touchdown at z = {:.2} m, disarmed",
                self.input.position_m[2]
            );
            self.link.finish_command(true, &text);
            tracing::info!("telemetry: {text}");
        }
        self.was_armed = self.input.armed;
        self.accepted += accepted.len() as u64;
        if let Some(r) = denied {
            self.denied += 1;
            self.text.clear();
            let _ = write!(self.text, "denied: {r}");
            self.text_new = true;
            tracing::warn!(reason = %r, "telemetry: operator command denied");
        }
        self.link.update(now, &self.input);
        // Refused commands plus frames dropped by the signing check.
        let refused = self.link.counters().rejected + self.link.frame_rejects().signing_total();
        self.rejected = self.rejected.max(self.denied).max(refused);
    }

    fn status(&self) -> NodeStatus {
        NodeStatus {
            mode: Some(mode::NORMAL),
            rejected: self.rejected,
            rate_events: Some(self.accepted),
            ..NodeStatus::default()
        }
    }

    fn status_text(&mut self) -> Option<&str> {
        std::mem::take(&mut self.text_new).then_some(self.text.as_str())
    }

    /// Nothing to land: done as soon as the launcher is gone.
    fn finished(&self) -> bool {
        true
    }
}

/// The `mavlink` pose source as a node: a [`PoseIngest`] listening on
/// `vision.mavlink.bind`, polled every [`INGEST_PERIOD_NS`] (≤ 64 datagrams
/// per poll, so a flood cannot stall it); every accepted pose is published
/// in the same step. `PlantTruth` is not read: a silent sender publishes
/// nothing, so guidance's vision timeout trips exactly as with a dead camera.
///
/// Status: rate = accepted poses, rejected = all rejected frames, missed =
/// pose gaps longer than [`GAP_FACTOR`] × the expected period (1 /
/// `camera.rate_hz`), worst latency = receive − capture, mode NORMAL while
/// poses arrive, STARTING before the first, FAILSAFE while silent longer
/// than [`SILENT_NS`]; text (at most once per second, only when something is
/// wrong) = after new rejections `"<rate> Hz gap <cur>/<max> ms rej crc<n>
/// tr<n> pa<n> sys<n> val<n> st<n> rt<n> sig<n>"` (bad CRC, truncated,
/// parse error, unknown system/component, bad values, stale, rate limited,
/// bad signature), during a gap `"no pose for <n> ms (longest gap <n> ms,
/// <rate> Hz)"`.
#[derive(Debug)]
pub struct PoseIngestNode {
    ingest: PoseIngest,
    gap_limit_ns: u64,
    last_accept: Option<u64>,
    accepted: u64,
    missed: u64,
    worst_latency_ns: u64,
    rejected: u64,
    last_rejected: u64,
    mode: u32,
    next_summary_ns: u64,
    text: String,
    text_new: bool,
}

impl PoseIngestNode {
    /// The ingest of `[vision.mavlink]` (socket bound).
    ///
    /// # Errors
    /// [`SetupError`] naming the field or the socket.
    pub fn new(cfg: &StackConfig) -> Result<Self, SetupError> {
        let ingest = PoseIngest::new(ingest_config(cfg)?).map_err(SetupError::Ingest)?;
        let expected_ns = (1e9 / cfg.camera_rate_hz()).round() as u64;
        Ok(Self {
            ingest,
            gap_limit_ns: expected_ns.saturating_mul(GAP_FACTOR),
            last_accept: None,
            accepted: 0,
            missed: 0,
            worst_latency_ns: 0,
            rejected: 0,
            last_rejected: 0,
            mode: mode::STARTING,
            next_summary_ns: 0,
            text: String::with_capacity(128),
            text_new: false,
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> std::net::SocketAddr {
        self.ingest.local_addr()
    }

    fn accept(&mut self, p: &PoseSample) {
        self.accepted += 1;
        if let Some(prev) = self.last_accept
            && p.receive_ns.saturating_sub(prev) > self.gap_limit_ns
        {
            self.missed += 1;
        }
        self.last_accept = Some(p.receive_ns);
        self.worst_latency_ns = self
            .worst_latency_ns
            .max(p.receive_ns.saturating_sub(p.header.stamp_ns));
    }

    /// `last_error`: at most once per second, only when something is wrong
    /// (new rejections, or a gap longer than [`GAP_FACTOR`] periods).
    fn summarise(&mut self, now: u64, silent: Option<u64>, c: &IngestCounters) {
        let gap_open = silent.is_some_and(|s| s > self.gap_limit_ns);
        if now < self.next_summary_ns || (self.rejected == self.last_rejected && !gap_open) {
            return;
        }
        self.next_summary_ns = now + 1_000_000_000;
        let rate = self.ingest.stats().achieved_rate_hz(now);
        let max_gap = self.ingest.stats().longest_gap_ns(now) / 1_000_000;
        let gap_ms = silent.unwrap_or(0) / 1_000_000;
        self.text.clear();
        if self.rejected != self.last_rejected {
            self.last_rejected = self.rejected;
            let _ = write!(
                self.text,
                "{rate:.0} Hz gap {gap_ms}/{max_gap} ms rej crc{} tr{} pa{} sys{} val{} st{} rt{} sig{}",
                c.bad_crc,
                c.truncated,
                c.parse_error,
                c.unknown_system,
                c.bad_values,
                c.stale,
                c.rate_limited,
                c.bad_signature
            );
            if let Some(r) = self.ingest.last_reject() {
                tracing::warn!(total = self.rejected, last = %r, "vision: {}", self.text);
            }
        } else {
            let _ = write!(
                self.text,
                "no pose for {gap_ms} ms (longest gap {max_gap} ms, {rate:.0} Hz)"
            );
            tracing::warn!("vision: {}", self.text);
        }
        self.text_new = true;
    }
}

impl Node for PoseIngestNode {
    fn decl(&self) -> NodeDecl {
        NodeDecl {
            id: NodeId::Vision,
            inputs: &[],
            outputs: &[Port::Pose],
            trigger: Trigger::Wall,
            period_ticks: 1,
            period_ns: INGEST_PERIOD_NS,
            rate_port: Port::Pose,
            idle_without_input: false,
        }
    }

    fn step(&mut self, _phase: Phase, now: u64, _inbox: &Mailbox, out: &mut Mailbox) {
        // Each datagram is stamped on receipt (the socket's own clock read).
        self.ingest
            .poll_each_clocked(kestrel_bus::now_ns, |p| out.pose.push(p));
        for p in out.pose.as_slice() {
            self.accept(p);
        }
        let c = *self.ingest.counters();
        self.rejected = c.rejected_total();
        let silent = self.last_accept.map(|t| now.saturating_sub(t));
        self.mode = match silent {
            None => mode::STARTING,
            Some(s) if s > SILENT_NS => mode::FAILSAFE,
            Some(_) => mode::NORMAL,
        };
        self.summarise(now, silent, &c);
    }

    fn status(&self) -> NodeStatus {
        NodeStatus {
            mode: Some(self.mode),
            rejected: self.rejected,
            rate_events: Some(self.accepted),
            missed: Some(self.missed),
            worst_latency_ns: Some(self.worst_latency_ns),
            ..NodeStatus::default()
        }
    }

    fn status_text(&mut self) -> Option<&str> {
        std::mem::take(&mut self.text_new).then_some(self.text.as_str())
    }

    /// A network source has nothing to land: done once the launcher is gone.
    fn finished(&self) -> bool {
        true
    }
}

/// The `replay` pose source: truths only advance its clock (their stamp is
/// the camera's time line, ns, starting at 0), poses come from the
/// recording at their original offsets: the first at the recording's largest
/// capture-to-publish latency L (so every replayed capture time is ≥ 0),
/// pose i at L + (publish_i − publish_0). One pose per truth at most (truths
/// come at the plant rate, faster than any camera).
#[derive(Debug)]
pub struct ReplaySource {
    player: ReplayPlayer,
}

impl ReplaySource {
    /// Load `[vision.replay] path` (run folder, `.mcap` or CSV).
    ///
    /// # Errors
    /// No `[vision.replay]`, or the file cannot be read or has no poses.
    pub fn from_config(cfg: &StackConfig) -> Result<Self, SetupError> {
        let path = &cfg.vision.replay.as_ref().ok_or(SetupError::NoReplay)?.path;
        let replay = PoseReplay::load(path).map_err(|source| SetupError::Replay {
            path: path.clone(),
            source,
        })?;
        tracing::info!(
            poses = replay.poses.len(),
            duration_s = replay.duration_ns() as f64 * 1e-9,
            path = %path.display(),
            "vision: replaying poses"
        );
        let start_ns = replay
            .poses
            .iter()
            .map(|p| p.capture_minus_publish_ns.min(0).unsigned_abs())
            .max()
            .unwrap_or(0);
        Ok(Self {
            player: ReplayPlayer::new(replay, start_ns),
        })
    }

    /// Whether every pose has been released.
    pub fn finished(&self) -> bool {
        self.player.finished()
    }
}

impl PoseSource for ReplaySource {
    fn on_truth(&mut self, truth: &PlantTruth) -> Option<PoseSample> {
        self.player.poll(truth.header.stamp_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(extra: &str) -> StackConfig {
        let base = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/sitl.toml"
        ))
        .unwrap();
        kestrel_config::parse(&format!("{base}\n{extra}"), "test").unwrap()
    }

    #[test]
    fn signing_key_file_is_loaded_at_start_and_errors_name_it() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let key = dir.path().join("gcs.key");
        std::fs::write(&key, "ab".repeat(32)).unwrap();
        let with_key = |path: &std::path::Path| {
            cfg(&format!(
                "[telemetry]\nsigning_key_file = \"{}\"\nallowed_gcs_component_ids = [190]\n",
                path.display()
            ))
        };
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = telemetry_config(&with_key(&key)).unwrap_err().to_string();
        assert!(e.contains("telemetry.signing_key_file"), "{e}");
        assert!(e.contains(&key.display().to_string()), "{e}");
        assert!(e.contains("0644"), "{e}");
        let missing = dir.path().join("missing.key");
        let e = telemetry_config(&with_key(&missing))
            .unwrap_err()
            .to_string();
        assert!(e.contains(&missing.display().to_string()), "{e}");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let c = telemetry_config(&with_key(&key)).unwrap();
        assert_eq!(c.signing_key, Some(SigningKey([0xab; 32])));
        assert_eq!(c.allowed_gcs_component_ids, vec![190]);
        assert!(telemetry_config(&cfg("")).unwrap().signing_key.is_none());
    }

    #[test]
    fn the_network_nodes_declare_wall_triggers_outside_the_tick_order() {
        let c = cfg(
            "[telemetry]\nbind = \"127.0.0.1:0\"\n[vision]\nsource = \"mavlink\"\n[vision.mavlink]\nbind = \"127.0.0.1:0\"\n",
        );
        let t = TelemetryNode::new(&c).unwrap();
        let d = t.decl();
        assert_eq!(d.id, NodeId::Telemetry);
        assert_eq!(d.trigger, Trigger::Wall);
        assert_eq!(d.period_ns, TELEMETRY_PERIOD_NS);
        assert!(
            d.inputs
                .iter()
                .any(|i| i.port == Port::Status && i.need == Need::Every)
        );
        assert_eq!(d.outputs, &[Port::PositionRequest, Port::LandRequest]);
        let v = PoseIngestNode::new(&c).unwrap();
        let d = v.decl();
        assert_eq!((d.id, d.trigger), (NodeId::Vision, Trigger::Wall));
        assert!(d.inputs.is_empty());
        assert_eq!(d.outputs, &[Port::Pose]);
        assert!(
            kestrel_nodes::graph::TICK_ORDER
                .iter()
                .all(|s| s.node != NodeId::Telemetry)
        );
    }

    #[test]
    fn a_pose_gap_is_counted_reported_once_per_second_and_turns_the_mode_to_failsafe() {
        let c = cfg("[vision]\nsource = \"mavlink\"\n[vision.mavlink]\nbind = \"127.0.0.1:0\"\n");
        let mut v = PoseIngestNode::new(&c).unwrap();
        let mut out = Mailbox::default();
        let inbox = Mailbox::default();
        let t0 = kestrel_bus::now_ns();
        v.step(Phase::Step, t0, &inbox, &mut out);
        assert_eq!(v.status().mode, Some(mode::STARTING));
        // A pose accepted at t0, then silence.
        let p = PoseSample {
            receive_ns: t0,
            ..PoseSample::default()
        };
        v.accept(&p);
        v.step(Phase::Step, t0 + SILENT_NS + 1, &inbox, &mut out);
        assert_eq!(v.status().mode, Some(mode::FAILSAFE));
        let text = v.status_text().map(str::to_string).unwrap();
        assert!(text.starts_with("no pose for 500 ms"), "{text}");
        v.step(Phase::Step, t0 + SILENT_NS + 2, &inbox, &mut out);
        assert_eq!(v.status_text(), None, "at most once per second");
        v.accept(&PoseSample {
            receive_ns: t0 + SILENT_NS + 3,
            ..PoseSample::default()
        });
        assert_eq!(v.status().missed, Some(1));
        assert_eq!(v.status().rate_events, Some(2));
    }
}
