//! Vision sources other than the simulated camera (`[vision] source`):
//!
//! - **`mavlink`** ([`run_mavlink`], real-time only): a
//!   [`kestrel_mavlink::PoseIngest`] listens on `vision.mavlink.bind` for
//!   ATT_POS_MOCAP / VISION_POSITION_ESTIMATE / ODOMETRY (MAVLink 1 or 2),
//!   converts `vision.mavlink.frame` (NED passthrough, ENU (x, y, z) ↦
//!   (y, x, −z)) into Kestrel's inertial frame (e3 down) and stamps each pose
//!   with its capture time in `CLOCK_MONOTONIC` ns (receive − `latency_ms`, or
//!   the sender's stamp through TIMESYNC). The socket is polled every
//!   [`POLL_PERIOD_NS`] (≤ 64 datagrams per poll, so a flood cannot stall the
//!   process); every accepted pose is published at once. Rejected frames are
//!   counted per reason. `PlantTruth` is not read: a silent sender publishes
//!   nothing, so guidance's vision timeout (the vision-lost failsafe) trips
//!   exactly as with a dead camera.
//! - **`replay`** ([`ReplaySource`], lockstep and real-time): poses of a
//!   recorded run at their original relative timing and latency on the
//!   camera's time line (0 = the first truth the vision process sees): the
//!   first pose is published at the recording's largest capture-to-publish
//!   latency L (so every replayed capture time is ≥ 0), pose i at
//!   L + (publish_i − publish_0). One pose per truth at most (truths come at
//!   the plant rate, faster than any camera).
//!
//! Status of the `mavlink` source (`ProcessStatus` of vision):
//! `achieved_rate_hz` = accepted poses per second, `rejected_inputs` = all
//! rejected frames, `missed_samples` = pose gaps longer than
//! [`GAP_FACTOR`] × the expected period (1 / `camera.rate_hz`),
//! `worst_latency_ns` = worst receive − capture, `mode` = NORMAL while poses
//! arrive, STARTING before the first one, FAILSAFE while silent longer than
//! [`SILENT_NS`] (a status flag only: guidance's `failsafe.vision_timeout_ms`
//! decides the failsafe); `last_error` (at most once per second, only when
//! something is wrong) = after new rejections the per-reason counters
//! `"<rate> Hz gap <cur>/<max> ms rej crc<n> tr<n> pa<n> sys<n> val<n> st<n>
//! rt<n> sig<n>"` (bad CRC, truncated, parse error, unknown system/component,
//! bad values, stale, rate limited, bad signature), during a gap
//! `"no pose for <n> ms (longest gap <n> ms, <rate> Hz)"`.

use super::Ctx;
use anyhow::Context;
use kestrel_bus::msg::{PlantTruth, PoseSample, mode};
use kestrel_bus::now_ns;
use kestrel_config::{PoseFrameSetting, PoseTimeSetting, StackConfig};
use kestrel_mavlink::{
    Frame, IngestCounters, PoseIngest, PoseIngestConfig, PoseReplay, ReplayPlayer, SigningKey,
    TimeSource,
};
use kestrel_nodes::PoseSource;
use std::fmt::Write as _;

/// Socket poll period of the `mavlink` source, ns (1 kHz).
pub const POLL_PERIOD_NS: u64 = 1_000_000;
/// A gap between accepted poses longer than this many expected periods counts as missed.
pub const GAP_FACTOR: u64 = 3;
/// Silence after which the vision status reports FAILSAFE, ns (guidance's own
/// vision timeout decides the failsafe; this is only the status flag).
pub const SILENT_NS: u64 = 500_000_000;

/// The [`PoseIngestConfig`] of `[vision.mavlink]`.
///
/// # Errors
/// An unparsable bind address or an unreadable / unprotected signing key file.
pub fn ingest_config(cfg: &StackConfig) -> anyhow::Result<PoseIngestConfig> {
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
        c.signing_key = Some(
            SigningKey::from_file(path)
                .with_context(|| format!("vision.mavlink.signing_key_file {}", path.display()))?,
        );
    }
    Ok(c)
}

/// Compact per-reason summary for `ProcessStatus::last_error` (≤ 96 bytes).
fn summary(out: &mut String, rate_hz: f64, gap_ms: u64, max_gap_ms: u64, c: &IngestCounters) {
    out.clear();
    let _ = write!(
        out,
        "{rate_hz:.0} Hz gap {gap_ms}/{max_gap_ms} ms rej crc{} tr{} pa{} sys{} val{} st{} rt{} sig{}",
        c.bad_crc,
        c.truncated,
        c.parse_error,
        c.unknown_system,
        c.bad_values,
        c.stale,
        c.rate_limited,
        c.bad_signature
    );
}

/// Run the `mavlink` vision source until stopped (real-time only).
///
/// # Errors
/// Socket, key-file or bus errors.
pub fn run_mavlink(ctx: &mut Ctx) -> anyhow::Result<()> {
    let config = ingest_config(&ctx.cfg)?;
    let mut ingest = PoseIngest::new(config).context("vision: cannot start the MAVLink ingest")?;
    let mut pose = ctx.bus.publisher::<PoseSample>()?;
    tracing::info!(addr = %ingest.local_addr(), frame = ?ctx.cfg.vision.mavlink.frame, "vision: listening for MAVLink poses");
    let expected_ns = (1e9 / ctx.cfg.camera_rate_hz()).round() as u64;
    let gap_limit_ns = expected_ns.saturating_mul(GAP_FACTOR);
    let mut text = String::with_capacity(128);
    let mut last_accept: Option<u64> = None;
    let mut last_rejected = 0u64;
    let mut next_summary = 0u64;
    let mut publish_error: Option<kestrel_bus::SendError> = None;
    ctx.status.mode = mode::STARTING;
    ctx.status.publish(now_ns());
    let mut next = now_ns();
    loop {
        if ctx.stopping() || kestrel_bus::termination_requested() {
            return Ok(());
        }
        let now = now_ns();
        let st = &mut ctx.status;
        ingest.poll_each_clocked(now_ns, |p| {
            if let Err(e) = pose.publish(&p) {
                publish_error = Some(e);
                return;
            }
            st.rate_events += 1;
            st.loops += 1;
            if let Some(prev) = last_accept
                && p.receive_ns.saturating_sub(prev) > gap_limit_ns
            {
                st.missed += 1;
            }
            last_accept = Some(p.receive_ns);
            st.worst_latency_ns = st
                .worst_latency_ns
                .max(p.receive_ns.saturating_sub(p.header.stamp_ns));
        });
        if let Some(e) = publish_error.take() {
            return Err(e).context("vision: cannot publish a pose");
        }
        let c = *ingest.counters();
        st.rejected = c.rejected_total();
        let silent = last_accept.map(|t| now.saturating_sub(t));
        st.mode = match silent {
            None => mode::STARTING,
            Some(s) if s > SILENT_NS => mode::FAILSAFE,
            Some(_) => mode::NORMAL,
        };
        // last_error: at most once per second, only when something is wrong
        // (new rejections, or a gap longer than GAP_FACTOR periods).
        let gap_open = silent.is_some_and(|s| s > gap_limit_ns);
        if now >= next_summary && (st.rejected != last_rejected || gap_open) {
            next_summary = now + 1_000_000_000;
            let rate = ingest.stats().achieved_rate_hz(now);
            let max_gap = ingest.stats().longest_gap_ns(now) / 1_000_000;
            if st.rejected != last_rejected {
                last_rejected = st.rejected;
                summary(
                    &mut text,
                    rate,
                    silent.unwrap_or(0) / 1_000_000,
                    max_gap,
                    &c,
                );
                if let Some(r) = ingest.last_reject() {
                    tracing::warn!(total = st.rejected, last = %r, "vision: {text}");
                }
            } else {
                text.clear();
                let _ = write!(
                    text,
                    "no pose for {} ms (longest gap {max_gap} ms, {rate:.0} Hz)",
                    silent.unwrap_or(0) / 1_000_000
                );
                tracing::warn!("vision: {text}");
            }
            st.set_last(&text);
        }
        st.poll(now);
        next += POLL_PERIOD_NS;
        let now = now_ns();
        if next > now {
            std::thread::sleep(std::time::Duration::from_nanos(next - now));
        } else {
            next = now; // late: do not try to catch up
        }
    }
}

/// The `replay` source as a [`PoseSource`]: truths only advance its clock
/// (their stamp is the camera's time line, ns, starting at 0), poses come
/// from the recording at their original offsets.
#[derive(Debug)]
pub struct ReplaySource {
    player: ReplayPlayer,
}

impl ReplaySource {
    /// Load `[vision.replay] path` (run folder, `.mcap` or CSV).
    ///
    /// # Errors
    /// The replay file cannot be read or has no poses.
    pub fn from_config(cfg: &StackConfig) -> anyhow::Result<Self> {
        let path = &cfg
            .vision
            .replay
            .as_ref()
            .context("vision.replay.path is required with vision.source = \"replay\"")?
            .path;
        let replay = PoseReplay::load(path)
            .with_context(|| format!("vision.replay.path {}", path.display()))?;
        tracing::info!(
            poses = replay.poses.len(),
            duration_s = replay.duration_ns() as f64 * 1e-9,
            path = %path.display(),
            "vision: replaying poses"
        );
        // Start at the recording's largest capture-to-publish latency so no
        // replayed capture time falls before 0 on the camera's time line.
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
