//! Pose ingest over MAVLink/UDP: ATT_POS_MOCAP, VISION_POSITION_ESTIMATE,
//! ODOMETRY (MAVLink 2 and 1), with TIMESYNC.
//!
//! # Pipeline per frame (first failing step decides the counted reason)
//! 1. framing and length ([`Reject::Truncated`], [`Reject::ParseError`]);
//! 2. message id in use, else [`Reject::UnsupportedMessage`];
//! 3. CRC with the dialect's CRC_EXTRA ([`Reject::BadCrc`]) and payload decode;
//! 4. signature, when a [`SigningKey`] is configured (feature `signing`):
//!    unsigned, MAVLink 1 or failing frames are [`Reject::BadSignature`]
//!    (and the TIMESYNC frames this receiver sends are signed with the key);
//! 5. sender system/component id allow-list ([`Reject::UnknownSystem`]);
//! 6. TIMESYNC is answered / used here and goes no further;
//! 7. values: finite, |position| bounded, quaternion within tolerance of unit
//!    ([`Reject::BadValues`]);
//! 8. time: capture time (see below); older than `max_age_ms` or not newer
//!    than the sender's previous pose ([`Reject::Stale`]);
//! 9. rate limit: more than `max_rate_hz` × window accepted poses in the
//!    current stats window ([`Reject::RateLimited`]).
//!
//! # Frames
//! ATT_POS_MOCAP and VISION_POSITION_ESTIMATE are read in the configured
//! [`Frame`] (`ned`: passthrough; `enu`: ENU world / FLU body, see
//! [`crate::frames`]). ODOMETRY says its own frame in `frame_id`, which wins:
//! `MAV_FRAME_LOCAL_NED`/`LOCAL_FRD` are read as NED/FRD, `LOCAL_ENU`/`LOCAL_FLU`
//! as ENU/FLU; any other frame is [`Reject::BadValues`].
//!
//! # Capture time (`PoseSample::header.stamp_ns`, local monotonic ns)
//! - [`TimeSource::Latency`]: `receive_ns − latency_ms` (the sender's stamp is
//!   kept in `header.source_stamp_ns` but not trusted for timing).
//! - [`TimeSource::Timesync`]: this receiver sends `TIMESYNC{tc1: 0, ts1: now_ns}`
//!   to the pose sender every `timesync_period_ms`; the sender answers
//!   `TIMESYNC{tc1: its clock (ns), ts1: our ts1}`. With `rtt = now − ts1`,
//!   one offset sample is `tc1 − (ts1 + rtt/2)` (sender clock − local clock,
//!   assuming a symmetric path); answers with `rtt > timesync_max_rtt_ms` are
//!   ignored, the estimate is a first-order filter (gain 1/8) that restarts on
//!   a jump > 1 s (sender reboot). Capture time = `time_usec·1000 − offset`,
//!   so the sender must stamp poses with the clock it answers TIMESYNC with.
//!   Until the first answer (or for a pose with `time_usec = 0`) the latency
//!   rule is used and counted in `timesync_fallback`. A capture time more
//!   than 10 ms after receipt is [`Reject::BadValues`]; one up to 10 ms after
//!   is clamped to the receive time.
//! - Either way, requests from the peer (`tc1 = 0`) are answered with
//!   `tc1 = now_ns`, so a sender can sync to Kestrel's clock instead.

use std::net::{SocketAddr, UdpSocket};
use std::path::Path;

use kestrel_bus::msg::{Header, PoseSample, pose_validity};
use mavlink::dialects::common::{MavFrame, MavMessage, TIMESYNC_DATA};

use crate::frames::{
    BodyFrame, Frame, WorldFrame, position_to_kestrel, quat_from_euler_zyx, quat_normalize,
    quaternion_to_kestrel,
};
use crate::signing::{FrameSigner, encode_v2};
use crate::stats::RateStats;
use crate::wire::{ParsedFrame, Reject, frame_len, parse_frame};

/// MAVLink message ids this receiver uses.
const ID_ATT_POS_MOCAP: u32 = 138;
const ID_VISION_POSITION_ESTIMATE: u32 = 102;
const ID_ODOMETRY: u32 = 331;
const ID_TIMESYNC: u32 = 111;
/// A capture time up to this far after receipt is clamped, further is refused, ns.
const FUTURE_TOLERANCE_NS: u64 = 10_000_000;
/// A sender-clock jump backwards larger than this is a sender restart, ns.
const RESTART_JUMP_NS: u64 = 1_000_000_000;

fn is_pose_id(id: u32) -> bool {
    matches!(
        id,
        ID_ATT_POS_MOCAP | ID_VISION_POSITION_ESTIMATE | ID_ODOMETRY
    )
}

/// How a pose's capture time is obtained (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TimeSource {
    /// Capture = receive time − `latency_ms`.
    #[default]
    Latency,
    /// Capture = sender stamp converted with the TIMESYNC offset estimate
    /// (latency rule until the first TIMESYNC answer).
    Timesync,
}

/// A MAVLink 2 signing secret key (32 bytes).
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

impl SigningKey {
    /// Read a key file: exactly 32 raw bytes, or 64 hex digits (surrounding
    /// whitespace ignored).
    ///
    /// The file must be protected like an SSH private key: no permission bit
    /// for group or others (mode `0600` or `0400`) and owned by the effective
    /// user or root; otherwise [`IngestError::KeyFileUnprotected`] (checked on
    /// the opened file, so a swapped path cannot slip in between).
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, IngestError> {
        use std::io::Read;
        use std::os::unix::fs::MetadataExt;
        let path = path.as_ref();
        let io_err = |e: std::io::Error| IngestError::KeyFile {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let file = std::fs::File::open(path).map_err(io_err)?;
        let meta = file.metadata().map_err(io_err)?;
        let mode = meta.mode() & 0o7777;
        let euid = kestrel_bus::private_root::effective_uid();
        if mode & 0o077 != 0 || (meta.uid() != euid && meta.uid() != 0) {
            return Err(IngestError::KeyFileUnprotected {
                path: path.display().to_string(),
                mode,
                owner_uid: meta.uid(),
                euid,
            });
        }
        let mut bytes = Vec::with_capacity(80);
        file.take(4096).read_to_end(&mut bytes).map_err(io_err)?;
        Self::from_bytes(&bytes).ok_or_else(|| IngestError::KeyFile {
            path: path.display().to_string(),
            reason: "expected 32 raw bytes or 64 hex digits".into(),
        })
    }

    /// Parse key bytes as in [`SigningKey::from_file`].
    pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
        if bytes.len() == 32 {
            let mut k = [0u8; 32];
            k.copy_from_slice(bytes);
            return Some(Self(k));
        }
        let text = std::str::from_utf8(bytes).ok()?.trim();
        if text.len() != 64 || !text.is_ascii() {
            return None;
        }
        let mut k = [0u8; 32];
        for (i, byte) in k.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(Self(k))
    }
}

/// Configuration of [`PoseIngest`]. Units are in the field names.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseIngestConfig {
    /// UDP address to listen on (e.g. `127.0.0.1:14550`; port 0 = any free port).
    pub bind: SocketAddr,
    /// Frame convention of ATT_POS_MOCAP / VISION_POSITION_ESTIMATE.
    pub frame: Frame,
    /// Sender system ids accepted; empty = any.
    pub allowed_system_ids: Vec<u8>,
    /// Sender component ids accepted; empty = any.
    pub allowed_component_ids: Vec<u8>,
    /// How capture times are obtained.
    pub time_source: TimeSource,
    /// Assumed capture-to-receive latency for [`TimeSource::Latency`] and the
    /// fallback, ms, in [0, 1000].
    pub latency_ms: f64,
    /// Poses whose capture time is older than this at receipt are stale, ms, in (0, 10000].
    pub max_age_ms: f64,
    /// Maximum accepted pose rate, Hz, in (0, 10000]; faster poses are dropped.
    pub max_rate_hz: f64,
    /// Positions with a larger coordinate magnitude are bad values, m, > 0.
    pub max_abs_position_m: f64,
    /// Allowed |‖q‖ − 1| before a quaternion is refused (else normalised), in (0, 0.5].
    pub quaternion_tolerance: f64,
    /// Period of TIMESYNC requests to the sender ([`TimeSource::Timesync`]), ms, in [10, 60000].
    pub timesync_period_ms: f64,
    /// TIMESYNC answers with a longer round trip are ignored, ms, in (0, 1000].
    pub timesync_max_rtt_ms: f64,
    /// At most this many datagrams are read per poll, in [1, 4096].
    pub max_datagrams_per_poll: usize,
    /// Length of the rate statistics window, ms, in [10, 60000].
    pub rate_window_ms: f64,
    /// Our system id (TIMESYNC frames we send), 1..=255.
    pub system_id: u8,
    /// Our component id (TIMESYNC frames we send).
    pub component_id: u8,
    /// When set, only validly signed MAVLink 2 frames are accepted (feature `signing`).
    pub signing_key: Option<SigningKey>,
}

impl PoseIngestConfig {
    /// Defaults listening on `bind`: NED, any sender, latency 0 ms, max age
    /// 500 ms, 1000 Hz max, 1000 m bound, quaternion tolerance 0.05,
    /// TIMESYNC every 1000 ms (max RTT 100 ms), 64 datagrams per poll, 1 s
    /// window, our ids 1/197 (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY), no signing.
    pub fn new(bind: SocketAddr) -> Self {
        Self {
            bind,
            frame: Frame::Ned,
            allowed_system_ids: Vec::new(),
            allowed_component_ids: Vec::new(),
            time_source: TimeSource::Latency,
            latency_ms: 0.0,
            max_age_ms: 500.0,
            max_rate_hz: 1000.0,
            max_abs_position_m: 1000.0,
            quaternion_tolerance: 0.05,
            timesync_period_ms: 1000.0,
            timesync_max_rtt_ms: 100.0,
            max_datagrams_per_poll: 64,
            rate_window_ms: 1000.0,
            system_id: 1,
            component_id: 197,
            signing_key: None,
        }
    }

    /// Check every field; the error names the field, its value and what is allowed.
    pub fn validate(&self) -> Result<(), IngestError> {
        fn range(
            field: &'static str,
            v: f64,
            lo: f64,
            hi: f64,
            lo_open: bool,
        ) -> Result<(), IngestError> {
            let ok = v.is_finite() && v <= hi && if lo_open { v > lo } else { v >= lo };
            if ok {
                Ok(())
            } else {
                Err(IngestError::Config {
                    field,
                    value: v.to_string(),
                    allowed: format!("{}{lo}, {hi}]", if lo_open { "(" } else { "[" }),
                })
            }
        }
        range("latency_ms", self.latency_ms, 0.0, 1000.0, false)?;
        range("max_age_ms", self.max_age_ms, 0.0, 10_000.0, true)?;
        range("max_rate_hz", self.max_rate_hz, 0.0, 10_000.0, true)?;
        range(
            "max_abs_position_m",
            self.max_abs_position_m,
            0.0,
            1e7,
            true,
        )?;
        range(
            "quaternion_tolerance",
            self.quaternion_tolerance,
            0.0,
            0.5,
            true,
        )?;
        range(
            "timesync_period_ms",
            self.timesync_period_ms,
            10.0,
            60_000.0,
            false,
        )?;
        range(
            "timesync_max_rtt_ms",
            self.timesync_max_rtt_ms,
            0.0,
            1000.0,
            true,
        )?;
        range("rate_window_ms", self.rate_window_ms, 10.0, 60_000.0, false)?;
        if !(1..=4096).contains(&self.max_datagrams_per_poll) {
            return Err(IngestError::Config {
                field: "max_datagrams_per_poll",
                value: self.max_datagrams_per_poll.to_string(),
                allowed: "[1, 4096]".into(),
            });
        }
        if self.system_id == 0 {
            return Err(IngestError::Config {
                field: "system_id",
                value: "0".into(),
                allowed: "1..=255 (0 is broadcast)".into(),
            });
        }
        if self.signing_key.is_some() && !cfg!(feature = "signing") {
            return Err(IngestError::SigningUnavailable);
        }
        Ok(())
    }
}

/// Errors creating a [`PoseIngest`].
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    /// A configuration field is out of range.
    #[error("pose ingest config: {field} = {value}, allowed {allowed}")]
    Config {
        /// Field name.
        field: &'static str,
        /// Offending value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// The UDP socket could not be set up.
    #[error("pose ingest socket {addr}: {source}")]
    Socket {
        /// Address involved.
        addr: SocketAddr,
        /// OS error.
        source: std::io::Error,
    },
    /// A signing key was given but the crate was built without feature `signing`.
    #[error("signing_key set but kestrel-mavlink was built without feature `signing`")]
    SigningUnavailable,
    /// The key file could not be read or parsed.
    #[error("signing key file {path}: {reason}")]
    KeyFile {
        /// File path.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// The key file is readable or writable by group/others, or owned by
    /// another user (anyone who can read it can forge signed poses).
    #[error(
        "signing key file {path} has mode {mode:04o} and owner uid {owner_uid}: it must grant no access to group or others (0600 or 0400) and be owned by the user running Kestrel (uid {euid}) or root; fix: `chmod 600 {path}` (and `chown` it to that user), and replace the key if others may have read it"
    )]
    KeyFileUnprotected {
        /// File path.
        path: String,
        /// Its permission bits.
        mode: u32,
        /// Its owner.
        owner_uid: u32,
        /// The effective uid of this process.
        euid: u32,
    },
}

/// Per-reason counters of [`PoseIngest`] (monotonic since creation).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IngestCounters {
    /// UDP datagrams read.
    pub datagrams: u64,
    /// MAVLink frames found in them (well-framed or not).
    pub frames: u64,
    /// Poses accepted (returned or superseded).
    pub accepted: u64,
    /// Accepted poses not returned by [`PoseIngest::poll`] because a newer
    /// one arrived in the same poll.
    pub superseded: u64,
    /// [`Reject::Truncated`].
    pub truncated: u64,
    /// [`Reject::BadCrc`].
    pub bad_crc: u64,
    /// [`Reject::ParseError`].
    pub parse_error: u64,
    /// [`Reject::UnknownSystem`].
    pub unknown_system: u64,
    /// [`Reject::UnsupportedMessage`].
    pub unsupported_message: u64,
    /// [`Reject::BadValues`].
    pub bad_values: u64,
    /// [`Reject::Stale`].
    pub stale: u64,
    /// [`Reject::RateLimited`].
    pub rate_limited: u64,
    /// [`Reject::BadSignature`].
    pub bad_signature: u64,
    /// TIMESYNC requests from the peer answered.
    pub timesync_answered: u64,
    /// TIMESYNC answers used for the offset estimate.
    pub timesync_responses: u64,
    /// Poses timed by the latency rule while in [`TimeSource::Timesync`].
    pub timesync_fallback: u64,
    /// Socket receive/send errors other than "would block".
    pub socket_errors: u64,
}

impl IngestCounters {
    /// Sum of all rejection counters (for `ProcessStatus::rejected_inputs`).
    pub fn rejected_total(&self) -> u64 {
        self.truncated
            + self.bad_crc
            + self.parse_error
            + self.unknown_system
            + self.unsupported_message
            + self.bad_values
            + self.stale
            + self.rate_limited
            + self.bad_signature
    }

    fn count(&mut self, r: &Reject) {
        let c = match r {
            Reject::Truncated { .. } => &mut self.truncated,
            Reject::BadCrc { .. } => &mut self.bad_crc,
            Reject::ParseError(_) => &mut self.parse_error,
            Reject::UnknownSystem { .. } => &mut self.unknown_system,
            Reject::UnsupportedMessage { .. } => &mut self.unsupported_message,
            Reject::BadValues(_) => &mut self.bad_values,
            Reject::Stale { .. } => &mut self.stale,
            Reject::RateLimited => &mut self.rate_limited,
            Reject::BadSignature => &mut self.bad_signature,
        };
        *c += 1;
    }
}

/// TIMESYNC offset estimator (sender clock − local clock), see module docs.
#[derive(Debug, Clone)]
pub struct TimesyncEstimator {
    offset_ns: Option<i64>,
    last_rtt_ns: Option<u64>,
    max_rtt_ns: u64,
}

impl TimesyncEstimator {
    /// New estimator ignoring answers with a round trip above `max_rtt_ns`.
    pub fn new(max_rtt_ns: u64) -> Self {
        Self {
            offset_ns: None,
            last_rtt_ns: None,
            max_rtt_ns,
        }
    }

    /// The request to send at local time `now_ns`.
    pub fn request(now_ns: u64) -> TIMESYNC_DATA {
        TIMESYNC_DATA {
            tc1: 0,
            ts1: i64::try_from(now_ns).unwrap_or(i64::MAX),
            ..Default::default()
        }
    }

    /// Use an answer `(tc1 = sender ns, ts1 = our request's now_ns)` received
    /// at `now_ns`. Returns whether it was used.
    pub fn on_response(&mut self, now_ns: u64, tc1: i64, ts1: i64) -> bool {
        let (Ok(sent), true) = (u64::try_from(ts1), tc1 > 0) else {
            return false;
        };
        if sent > now_ns || now_ns - sent > self.max_rtt_ns {
            return false;
        }
        let rtt = now_ns - sent;
        let mid = i128::from(ts1) + i128::from(rtt / 2);
        let sample = i128::from(tc1) - mid;
        let Ok(sample) = i64::try_from(sample) else {
            return false;
        };
        self.offset_ns = Some(match self.offset_ns {
            Some(o)
                if (i128::from(sample) - i128::from(o)).abs() <= i128::from(RESTART_JUMP_NS) =>
            {
                o + (sample - o) / 8
            }
            _ => sample,
        });
        self.last_rtt_ns = Some(rtt);
        true
    }

    /// Current offset estimate, sender − local, ns.
    pub fn offset_ns(&self) -> Option<i64> {
        self.offset_ns
    }

    /// Round trip of the last used answer, ns.
    pub fn last_rtt_ns(&self) -> Option<u64> {
        self.last_rtt_ns
    }
}

/// The stateless part of the ingest: frame → [`PoseSample`] (steps 5, 7, 8
/// of the pipeline, without the per-sender ordering and rate limit).
#[derive(Debug, Clone)]
pub struct PoseDecoder {
    frame: Frame,
    allowed_system_ids: Vec<u8>,
    allowed_component_ids: Vec<u8>,
    time_source: TimeSource,
    latency_ns: u64,
    max_age_ns: u64,
    max_abs_position_m: f64,
    quaternion_tolerance: f64,
}

/// What [`PoseDecoder::decode_frame`] produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded {
    /// The pose (`header.seq` is 0: the ingest numbers accepted poses).
    pub pose: PoseSample,
    /// Whether the latency rule was used although TIMESYNC was configured.
    pub fallback: bool,
}

fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round().max(0.0) as u64
}

impl PoseDecoder {
    /// Decoder for `config` (not validated here; [`PoseIngest::new`] validates).
    pub fn new(config: &PoseIngestConfig) -> Self {
        Self {
            frame: config.frame,
            allowed_system_ids: config.allowed_system_ids.clone(),
            allowed_component_ids: config.allowed_component_ids.clone(),
            time_source: config.time_source,
            latency_ns: ms_to_ns(config.latency_ms),
            max_age_ns: ms_to_ns(config.max_age_ms),
            max_abs_position_m: config.max_abs_position_m,
            quaternion_tolerance: config.quaternion_tolerance,
        }
    }

    /// Step 5: the sender allow-list.
    pub fn check_sender(&self, system_id: u8, component_id: u8) -> Result<(), Reject> {
        let sys_ok =
            self.allowed_system_ids.is_empty() || self.allowed_system_ids.contains(&system_id);
        let comp_ok = self.allowed_component_ids.is_empty()
            || self.allowed_component_ids.contains(&component_id);
        if sys_ok && comp_ok {
            Ok(())
        } else {
            Err(Reject::UnknownSystem {
                system_id,
                component_id,
            })
        }
    }

    /// Decode the first frame of `bytes` received at `now_ns` into a pose,
    /// with timing offset `offset_ns` (sender − local, from TIMESYNC) if any.
    /// Pure: no socket, no state.
    pub fn decode_datagram(
        &self,
        bytes: &[u8],
        now_ns: u64,
        offset_ns: Option<i64>,
    ) -> Result<PoseSample, Reject> {
        let (frame, _) = parse_frame(bytes, is_pose_id)?;
        self.check_sender(frame.system_id, frame.component_id)?;
        self.decode_frame(&frame, now_ns, offset_ns).map(|d| d.pose)
    }

    /// Steps 7–8 for an already framed, allowed frame.
    pub fn decode_frame(
        &self,
        frame: &ParsedFrame,
        now_ns: u64,
        offset_ns: Option<i64>,
    ) -> Result<Decoded, Reject> {
        let (frame_conv, time_usec, position, quaternion, std_m) = match &frame.message {
            MavMessage::ATT_POS_MOCAP(d) => (
                self.frame,
                d.time_usec,
                [f64::from(d.x), f64::from(d.y), f64::from(d.z)],
                d.q.map(f64::from),
                0.0,
            ),
            MavMessage::VISION_POSITION_ESTIMATE(d) => {
                let (r, p, y) = (f64::from(d.roll), f64::from(d.pitch), f64::from(d.yaw));
                if !(r.is_finite() && p.is_finite() && y.is_finite()) {
                    return Err(Reject::BadValues("non-finite Euler angle"));
                }
                (
                    self.frame,
                    d.usec,
                    [f64::from(d.x), f64::from(d.y), f64::from(d.z)],
                    quat_from_euler_zyx(r, p, y),
                    0.0,
                )
            }
            MavMessage::ODOMETRY(d) => {
                let conv = match d.frame_id {
                    MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD => Frame::Ned,
                    MavFrame::MAV_FRAME_LOCAL_ENU | MavFrame::MAV_FRAME_LOCAL_FLU => Frame::Enu,
                    _ => return Err(Reject::BadValues("ODOMETRY frame_id not a local frame")),
                };
                let c = &d.pose_covariance;
                let var = [c[0], c[6], c[11]].map(f64::from);
                let std_m = if var.iter().all(|v| v.is_finite() && *v >= 0.0) {
                    var.iter().copied().fold(0.0, f64::max).sqrt()
                } else {
                    0.0
                };
                (
                    conv,
                    d.time_usec,
                    [f64::from(d.x), f64::from(d.y), f64::from(d.z)],
                    d.q.map(f64::from),
                    std_m,
                )
            }
            other => {
                return Err(Reject::UnsupportedMessage {
                    msg_id: mavlink::Message::message_id(other),
                });
            }
        };
        if !position.iter().all(|v| v.is_finite()) {
            return Err(Reject::BadValues("non-finite position"));
        }
        if position.iter().any(|v| v.abs() > self.max_abs_position_m) {
            return Err(Reject::BadValues("position beyond max_abs_position_m"));
        }
        let world: WorldFrame = frame_conv.world();
        let body: BodyFrame = frame_conv.body();
        let q_src = quat_normalize(quaternion, self.quaternion_tolerance)
            .ok_or(Reject::BadValues("quaternion not finite or not unit"))?;
        let q = quat_normalize(quaternion_to_kestrel(q_src, world, body), 1e-6)
            .ok_or(Reject::BadValues("quaternion conversion failed"))?;
        let position_m = position_to_kestrel(position, world);

        let sender_ns = time_usec.saturating_mul(1000);
        let by_latency = now_ns.saturating_sub(self.latency_ns);
        let (mut stamp_ns, fallback) = match (self.time_source, offset_ns, sender_ns) {
            (TimeSource::Timesync, Some(off), s) if s > 0 => {
                let local = i128::from(s) - i128::from(off);
                let local = u64::try_from(local.max(0)).unwrap_or(u64::MAX);
                (local, false)
            }
            (TimeSource::Timesync, _, _) => (by_latency, true),
            (TimeSource::Latency, _, _) => (by_latency, false),
        };
        if stamp_ns > now_ns {
            if stamp_ns - now_ns > FUTURE_TOLERANCE_NS {
                return Err(Reject::BadValues("capture time after receive time"));
            }
            stamp_ns = now_ns;
        }
        let age_ns = now_ns - stamp_ns;
        if age_ns > self.max_age_ns {
            return Err(Reject::Stale { age_ns });
        }
        Ok(Decoded {
            pose: PoseSample {
                header: Header {
                    stamp_ns,
                    seq: 0,
                    source_stamp_ns: sender_ns,
                    source_seq: u64::from(frame.sequence),
                },
                receive_ns: now_ns,
                position_m,
                quaternion_wxyz: q,
                position_std_m: std_m,
                valid: pose_validity::VALID,
                has_attitude: 1,
            },
            fallback,
        })
    }
}

/// Decode one datagram with `config` (latency timing, no TIMESYNC state):
/// the pure entry point for unit tests and tools.
pub fn decode_datagram(
    config: &PoseIngestConfig,
    bytes: &[u8],
    now_ns: u64,
) -> Result<PoseSample, Reject> {
    PoseDecoder::new(config).decode_datagram(bytes, now_ns, None)
}

/// Size of the receive buffer: a full UDP datagram.
const RX_BUF: usize = 65_536;

/// The non-blocking MAVLink pose listener (see module docs).
#[derive(Debug)]
pub struct PoseIngest {
    socket: UdpSocket,
    local_addr: SocketAddr,
    decoder: PoseDecoder,
    config: PoseIngestConfig,
    counters: IngestCounters,
    stats: RateStats,
    timesync: TimesyncEstimator,
    next_timesync_ns: u64,
    peer: Option<SocketAddr>,
    last_sender_ns: Option<u64>,
    seq: u64,
    last_reject: Option<Reject>,
    tx_seq: u8,
    rx: Box<[u8]>,
    signing: Option<FrameSigner>,
}

impl PoseIngest {
    /// Validate `config`, bind a non-blocking UDP socket on `config.bind`.
    pub fn new(config: PoseIngestConfig) -> Result<Self, IngestError> {
        config.validate()?;
        let sock_err = |source| IngestError::Socket {
            addr: config.bind,
            source,
        };
        let socket = UdpSocket::bind(config.bind).map_err(sock_err)?;
        socket.set_nonblocking(true).map_err(sock_err)?;
        let local_addr = socket.local_addr().map_err(sock_err)?;
        let signing = config.signing_key.as_ref().and_then(FrameSigner::new);
        Ok(Self {
            socket,
            local_addr,
            decoder: PoseDecoder::new(&config),
            stats: RateStats::new(ms_to_ns(config.rate_window_ms)),
            timesync: TimesyncEstimator::new(ms_to_ns(config.timesync_max_rtt_ms)),
            next_timesync_ns: 0,
            counters: IngestCounters::default(),
            peer: None,
            last_sender_ns: None,
            seq: 0,
            last_reject: None,
            tx_seq: 0,
            rx: vec![0u8; RX_BUF].into_boxed_slice(),
            signing,
            config,
        })
    }

    /// The bound address (read back after binding port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Counters so far.
    pub fn counters(&self) -> &IngestCounters {
        &self.counters
    }

    /// Rate/gap statistics of accepted poses (by receive time).
    pub fn stats(&mut self) -> &mut RateStats {
        &mut self.stats
    }

    /// TIMESYNC offset estimator.
    pub fn timesync(&self) -> &TimesyncEstimator {
        &self.timesync
    }

    /// The most recent rejection, for `ProcessStatus::last_error`.
    pub fn last_reject(&self) -> Option<&Reject> {
        self.last_reject.as_ref()
    }

    /// Read pending datagrams (at most `max_datagrams_per_poll`) at `now_ns`
    /// and return the newest accepted pose, if any (older ones of the same
    /// poll are counted as `superseded`). Never blocks.
    pub fn poll(&mut self, now_ns: u64) -> Option<PoseSample> {
        let mut newest: Option<PoseSample> = None;
        let mut n = 0u64;
        self.poll_each(now_ns, |p| {
            n += 1;
            newest = Some(p);
        });
        self.counters.superseded += n.saturating_sub(1);
        newest
    }

    /// Like [`PoseIngest::poll`] but hands every accepted pose, oldest first,
    /// to `sink`. Returns the number of datagrams read.
    pub fn poll_each(&mut self, now_ns: u64, sink: impl FnMut(PoseSample)) -> usize {
        self.poll_each_clocked(|| now_ns, sink)
    }

    /// Like [`PoseIngest::poll_each`], but every datagram is stamped with
    /// `clock()` (local monotonic time, ns) read right after it was received,
    /// so receive times and the `tc1` of TIMESYNC answers are not earlier
    /// than the packet's arrival when the process was delayed within a poll.
    pub fn poll_each_clocked(
        &mut self,
        mut clock: impl FnMut() -> u64,
        mut sink: impl FnMut(PoseSample),
    ) -> usize {
        let mut now_ns = clock();
        let mut read = 0;
        while read < self.config.max_datagrams_per_poll {
            let (len, from) = match self.socket.recv_from(&mut self.rx) {
                Ok(v) => {
                    now_ns = clock().max(now_ns);
                    v
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => {
                    self.counters.socket_errors += 1;
                    break;
                }
            };
            read += 1;
            self.counters.datagrams += 1;
            let mut off = 0;
            while off < len {
                self.counters.frames += 1;
                let rest = &self.rx[off..len];
                let step = frame_len(rest).ok();
                match self.handle_frame(off, len, from, now_ns) {
                    Ok(Some(p)) => sink(p),
                    Ok(None) => {}
                    Err(r) => {
                        self.counters.count(&r);
                        self.last_reject = Some(r);
                    }
                }
                match step {
                    Some(s) => off += s,
                    None => break,
                }
            }
        }
        self.maybe_request_timesync(now_ns);
        read
    }

    fn handle_frame(
        &mut self,
        off: usize,
        len: usize,
        from: SocketAddr,
        now_ns: u64,
    ) -> Result<Option<PoseSample>, Reject> {
        let bytes = &self.rx[off..len];
        let (frame, flen) = parse_frame(bytes, |id| is_pose_id(id) || id == ID_TIMESYNC)?;
        self.verify_signature(&frame, &bytes[..flen])?;
        self.decoder
            .check_sender(frame.system_id, frame.component_id)?;
        if let MavMessage::TIMESYNC(t) = &frame.message {
            self.peer = Some(from);
            if t.tc1 == 0 {
                let answer = TIMESYNC_DATA {
                    tc1: i64::try_from(now_ns).unwrap_or(i64::MAX),
                    ts1: t.ts1,
                    ..Default::default()
                };
                self.send(from, &MavMessage::TIMESYNC(answer));
                self.counters.timesync_answered += 1;
            } else if self.timesync.on_response(now_ns, t.tc1, t.ts1) {
                self.counters.timesync_responses += 1;
            }
            return Ok(None);
        }
        let offset = self.timesync.offset_ns();
        let decoded = self.decoder.decode_frame(&frame, now_ns, offset)?;
        let mut pose = decoded.pose;
        let sender_ns = pose.header.source_stamp_ns;
        if sender_ns > 0
            && let Some(last) = self.last_sender_ns
            && sender_ns <= last
            && last - sender_ns < RESTART_JUMP_NS
        {
            return Err(Reject::Stale { age_ns: 0 });
        }
        let budget = (self.config.max_rate_hz * self.config.rate_window_ms / 1000.0).ceil() as u64;
        if self.stats.count_in_current_window(now_ns) >= budget.max(1) {
            return Err(Reject::RateLimited);
        }
        if decoded.fallback {
            self.counters.timesync_fallback += 1;
        }
        if sender_ns > 0 {
            self.last_sender_ns = Some(sender_ns);
        }
        self.peer = Some(from);
        self.stats.record(now_ns);
        self.seq += 1;
        self.counters.accepted += 1;
        pose.header.seq = self.seq;
        Ok(Some(pose))
    }

    fn verify_signature(&self, frame: &ParsedFrame, bytes: &[u8]) -> Result<(), Reject> {
        match &self.signing {
            None => Ok(()),
            Some(v) => v.verify(frame, bytes).map_err(|_| Reject::BadSignature),
        }
    }

    fn maybe_request_timesync(&mut self, now_ns: u64) {
        if self.config.time_source != TimeSource::Timesync || now_ns < self.next_timesync_ns {
            return;
        }
        let Some(peer) = self.peer else {
            return;
        };
        self.next_timesync_ns = now_ns + ms_to_ns(self.config.timesync_period_ms);
        self.send(
            peer,
            &MavMessage::TIMESYNC(TimesyncEstimator::request(now_ns)),
        );
    }

    fn send(&mut self, to: SocketAddr, msg: &MavMessage) {
        let mut buf = [0u8; 280];
        let header = mavlink::MavHeader {
            system_id: u32::from(self.config.system_id),
            component_id: self.config.component_id,
            sequence: self.tx_seq,
        };
        self.tx_seq = self.tx_seq.wrapping_add(1);
        let bytes = encode_v2(self.signing.as_ref(), &mut buf, header, msg);
        match self.socket.send_to(bytes, to) {
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(_) => self.counters.socket_errors += 1,
        }
    }
}
