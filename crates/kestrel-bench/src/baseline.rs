//! Transport baselines: the same message size, rate and two-process layout
//! as Kestrel's io ⇄ attitude pair, over raw iceoryx2 (no Kestrel code on the
//! data path, [`kestrel_bus::baseline`]), a Unix domain socket
//! (`SOCK_DGRAM`) and UDP on 127.0.0.1 (what MAVLink-based stacks use).
//!
//! # Protocol
//! The calling process (the *parent*, standing in for io) spawns a *peer*
//! process (standing in for attitude) by running [`PeerCommand`], which must
//! end up in [`peer_main`]. Paced at `rate_hz` on absolute deadlines
//! ([`kestrel_rt::Pacer`]), the parent stamps message `k` with
//! `CLOCK_MONOTONIC` (`sent_ns`) and sends it; the peer stamps its receive
//! time (`peer_ns`) into the payload and sends it straight back; the parent
//! stamps the echo's arrival (`back_ns`). All messages are
//! [`MESSAGE_BYTES`] = `size_of::<ImuSample>()` bytes.
//! - **one hop** = `peer_ns − sent_ns` (one-way; same clock in both processes);
//! - **two hops** = `back_ns − sent_ns` (round trip, like io → attitude → io
//!   behind Kestrel's sensor→motor figure).
//!
//! An echo not back before the next period's deadline counts as lost in both
//! histograms. The first `warmup` messages are discarded.
//!
//! # Process hygiene
//! The peer dies with its parent thread (`PR_SET_PDEATHSIG` = SIGKILL via
//! [`kestrel_rt::set_parent_death_signal`]), exits on a stop message or when
//! its parent changes, and the parent kills and reaps it on every exit path
//! (a drop guard). [`BaselineResult::peer_pid`] lets tests check it is gone.

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use kestrel_bus::baseline::{RawAttitudeSide, RawEndpoint, RawError, RawSide};
use kestrel_bus::msg::{ActuatorCommand, Header, ImuSample, mode};
use kestrel_bus::{Bus, BusOptions, WaitStrategy};
use kestrel_rt::{Pacer, RtSettings, monotonic_ns};

use crate::histogram::{HistogramError, LatencyHistogram};

/// Size of every baseline message, bytes: Kestrel's `ImuSample`.
pub const MESSAGE_BYTES: usize = core::mem::size_of::<ImuSample>();

/// Sequence number that tells the peer to exit.
const STOP_SEQ: u64 = u64::MAX;
/// On the stack's topics (same-load baseline) the stop message is an
/// `ImuSample` with the next sequence number (the recorder counts no gap)
/// and this value in `reserved`.
pub(crate) const STOP_MARK: u32 = 0x5354_4f50;
/// How long the peer blocks per receive before checking on its parent, ns.
const PEER_POLL_NS: u64 = 200_000_000;
/// How long the parent waits for the peer to exit after the stop message.
pub(crate) const PEER_EXIT_GRACE: Duration = Duration::from_secs(2);

pub(crate) static NEXT_ID: AtomicU64 = AtomicU64::new(0);

/// The transport of a baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// iceoryx2 publish-subscribe, raw ports ([`kestrel_bus::baseline`]).
    Iceoryx2,
    /// Unix domain datagram sockets, one bound path per process.
    Uds,
    /// UDP sockets on 127.0.0.1.
    Udp,
}

impl Transport {
    /// Every transport, in report order.
    pub const ALL: [Transport; 3] = [Transport::Iceoryx2, Transport::Uds, Transport::Udp];

    /// Stable key: `"iceoryx2"`, `"uds"`, `"udp"`.
    pub const fn key(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Uds => "uds",
            Transport::Udp => "udp",
        }
    }

    /// Human label, e.g. `"raw iceoryx2"`.
    pub const fn label(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "raw iceoryx2",
            Transport::Uds => "UDS",
            Transport::Udp => "UDP",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.key() == s)
    }
}

/// How both baseline processes wait for the next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaselineWait {
    /// Block in the kernel: blocking `recv` (sockets) or an iceoryx2
    /// `Listener` woken by a `Notifier` (raw iceoryx2 events).
    Block,
    /// Busy-poll: non-blocking `recv` / `receive` in a spin loop (needs a free
    /// core per process).
    Poll,
}

impl BaselineWait {
    /// Stable key: `"block"` or `"poll"`.
    pub const fn key(self) -> &'static str {
        match self {
            BaselineWait::Block => "block",
            BaselineWait::Poll => "poll",
        }
    }

    /// The baseline wait to compare a Kestrel run with: `Event` → `Block`;
    /// `Poll` and `SleepSpin` → `Poll` (sleep_spin spins when the sample is
    /// due, so its latency is a polling latency).
    pub const fn for_strategy(w: WaitStrategy) -> Self {
        match w {
            WaitStrategy::Event => BaselineWait::Block,
            WaitStrategy::Poll | WaitStrategy::SleepSpin { .. } => BaselineWait::Poll,
        }
    }

    fn parse(s: &str) -> Option<Self> {
        [BaselineWait::Block, BaselineWait::Poll]
            .into_iter()
            .find(|w| w.key() == s)
    }
}

/// How to start the peer process: `program` run with `args`, followed by the
/// peer's own options. The program must pass those options to
/// [`peer_main`], e.g. `kestrel __bench-peer <options>` →
/// `PeerCommand { program: current_exe, args: vec!["__bench-peer".into()] }`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PeerCommand {
    /// Executable to run.
    pub program: PathBuf,
    /// Arguments placed before the peer options (e.g. a hidden subcommand).
    pub args: Vec<String>,
}

/// One baseline measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineConfig {
    /// The transport.
    pub transport: Transport,
    /// How both processes wait.
    pub wait: BaselineWait,
    /// Message rate, Hz (paced, not flat-out), in (0, 100 000].
    pub rate_hz: f64,
    /// Measured messages (after warm-up), ≥ 1.
    pub samples: u64,
    /// Warm-up messages, discarded.
    pub warmup: u64,
    /// RT settings of the parent's measuring thread (applied to a dedicated
    /// thread; `mlockall` is process-wide and is not undone).
    pub parent_rt: RtSettings,
    /// RT settings of the peer process.
    pub peer_rt: RtSettings,
    /// How to start the peer.
    pub peer: PeerCommand,
}

/// Result of [`run_baseline`].
#[derive(Debug, Clone)]
pub struct BaselineResult {
    /// The transport.
    pub transport: Transport,
    /// How both processes waited.
    pub wait: BaselineWait,
    /// Message rate, Hz.
    pub rate_hz: f64,
    /// Message size, bytes ([`MESSAGE_BYTES`]).
    pub message_bytes: usize,
    /// One-way latency parent → peer, ns; name `baseline.<transport>.<wait>.one_hop`.
    pub one_hop: LatencyHistogram,
    /// Round trip parent → peer → parent, ns; name `baseline.<transport>.<wait>.two_hop`.
    pub two_hop: LatencyHistogram,
    /// Process id of the (now reaped) peer.
    pub peer_pid: u32,
    /// The parent's RT outcome (`kestrel_rt::RtReport` display line).
    pub parent_rt: String,
    /// Whether the peer applied every requested RT setting.
    pub peer_rt_applied: bool,
    /// `true` if SIGINT/SIGTERM stopped the measurement early.
    pub interrupted: bool,
}

impl BaselineResult {
    /// Stable key of this baseline: `"<transport>.<wait>"`, e.g. `"uds.poll"`.
    pub fn key(&self) -> String {
        baseline_key(self.transport, self.wait)
    }
}

/// Stable key of a baseline: `"<transport>.<wait>"`, e.g. `"iceoryx2.block"`.
pub fn baseline_key(transport: Transport, wait: BaselineWait) -> String {
    format!("{}.{}", transport.key(), wait.key())
}

/// Why a baseline could not be run.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// A configuration field outside its range.
    #[error("baseline config: {field} = {value}: {allowed}")]
    Config {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// Bad peer arguments (in [`peer_main`]).
    #[error("bench peer arguments: {0}")]
    Args(String),
    /// The peer could not be started.
    #[error("cannot start bench peer {program:?}: {source}")]
    Spawn {
        /// The program.
        program: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The peer exited or misbehaved.
    #[error("bench peer: {0}")]
    Peer(String),
    /// A socket or file operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Opening the iceoryx2 bus failed.
    #[error("open iceoryx2 node: {0}")]
    Bus(Box<kestrel_bus::OpenError>),
    /// A raw iceoryx2 operation failed.
    #[error(transparent)]
    Raw(#[from] RawError),
    /// A typed Kestrel publisher (the same-load baseline's truths) failed.
    #[error("cannot publish on topic {topic:?}: {reason}")]
    Publish {
        /// The topic.
        topic: &'static str,
        /// Kestrel's error.
        reason: String,
    },
    /// A histogram error.
    #[error(transparent)]
    Histogram(#[from] HistogramError),
}

pub(crate) fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> BaselineError {
    let what = what.into();
    move |source| BaselineError::Io { what, source }
}

/// What crosses the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Wire {
    pub(crate) seq: u64,
    pub(crate) sent_ns: u64,
    pub(crate) peer_ns: u64,
}

fn encode(w: &Wire, buf: &mut [u8; MESSAGE_BYTES]) {
    buf[0..8].copy_from_slice(&w.seq.to_le_bytes());
    buf[8..16].copy_from_slice(&w.sent_ns.to_le_bytes());
    buf[16..24].copy_from_slice(&w.peer_ns.to_le_bytes());
}

fn decode(buf: &[u8]) -> Option<Wire> {
    if buf.len() != MESSAGE_BYTES {
        return None;
    }
    let u = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&buf[i..i + 8]);
        u64::from_le_bytes(b)
    };
    Some(Wire {
        seq: u(0),
        sent_ns: u(8),
        peer_ns: u(16),
    })
}

enum Sock {
    Unix(UnixDatagram),
    Udp(UdpSocket),
}

impl Sock {
    fn send(&self, b: &[u8]) -> std::io::Result<usize> {
        match self {
            Sock::Unix(s) => s.send(b),
            Sock::Udp(s) => s.send(b),
        }
    }
    fn recv(&self, b: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Sock::Unix(s) => s.recv(b),
            Sock::Udp(s) => s.recv(b),
        }
    }
    fn configure(&self, wait: BaselineWait, block_timeout: Duration) -> std::io::Result<()> {
        let (nb, to) = match wait {
            BaselineWait::Poll => (true, None),
            BaselineWait::Block => (false, Some(block_timeout)),
        };
        match self {
            Sock::Unix(s) => {
                s.set_nonblocking(nb)?;
                s.set_read_timeout(to)
            }
            Sock::Udp(s) => {
                s.set_nonblocking(nb)?;
                s.set_read_timeout(to)
            }
        }
    }
}

/// One side of a baseline link (allocation-free per message).
enum Link {
    Socket {
        sock: Sock,
        buf: [u8; MESSAGE_BYTES],
    },
    /// Boxed: the iceoryx2 ports are large (set-up only, not per message).
    Iceoryx2(Box<IceLink>),
    /// attitude's stand-in on the stack's own topics (same-load baseline):
    /// `ImuSample` in, `ActuatorCommand` out.
    StackAttitude(Box<StackPeerLink>),
}

struct StackPeerLink {
    // Field order: the endpoint drops before the node it was made from.
    ep: RawAttitudeSide,
    _bus: Bus,
}

/// The answer of attitude's stand-in to an `ImuSample` (`w.seq`, stamped
/// `w.sent_ns`) received at `w.peer_ns`: an armed command stamped with its
/// publish (= receive) time that names the sample it answers, the way
/// attitude's commands do (`header.source_*`), with the same sequence number.
pub(crate) fn stand_in_command(w: &Wire) -> ActuatorCommand {
    ActuatorCommand {
        header: Header {
            stamp_ns: w.peer_ns,
            seq: w.seq,
            source_stamp_ns: w.sent_ns,
            source_seq: w.seq,
        },
        armed: 1,
        mode: mode::NORMAL,
        ..ActuatorCommand::default()
    }
}

struct IceLink {
    // Field order: the endpoint drops before the node it was made from.
    ep: RawEndpoint,
    _bus: Bus,
}

impl Link {
    fn send(&mut self, w: &Wire) -> Result<(), BaselineError> {
        match self {
            Link::Socket { sock, buf } => {
                encode(w, buf);
                sock.send(&buf[..]).map_err(io("send"))?;
                Ok(())
            }
            Link::Iceoryx2(ice) => {
                let m = ImuSample {
                    header: Header {
                        stamp_ns: w.sent_ns,
                        seq: w.seq,
                        ..Header::default()
                    },
                    publish_ns: w.peer_ns,
                    ..ImuSample::default()
                };
                Ok(ice.ep.send(&m)?)
            }
            Link::StackAttitude(l) => Ok(l.ep.send(&stand_in_command(w))?),
        }
    }

    /// Next message, or `None` once `deadline_ns` has passed. Returns as
    /// soon as a message is there, stamping nothing itself.
    fn recv(&mut self, deadline_ns: u64) -> Result<Option<Wire>, BaselineError> {
        match self {
            Link::Socket { sock, buf } => loop {
                match sock.recv(&mut buf[..]) {
                    Ok(n) => {
                        if let Some(w) = decode(&buf[..n]) {
                            return Ok(Some(w));
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock
                                | std::io::ErrorKind::TimedOut
                                | std::io::ErrorKind::Interrupted
                        ) =>
                    {
                        if monotonic_ns() >= deadline_ns {
                            return Ok(None);
                        }
                        core::hint::spin_loop();
                    }
                    Err(e) => return Err(io("recv")(e)),
                }
            },
            Link::Iceoryx2(ice) => loop {
                if let Some(m) = ice.ep.try_receive()? {
                    return Ok(Some(Wire {
                        seq: m.header.seq,
                        sent_ns: m.header.stamp_ns,
                        peer_ns: m.publish_ns,
                    }));
                }
                let now = monotonic_ns();
                if now >= deadline_ns {
                    return Ok(None);
                }
                ice.ep.wait(deadline_ns - now)?;
            },
            Link::StackAttitude(l) => loop {
                if let Some(m) = l.ep.try_receive()? {
                    let seq = if m.reserved == STOP_MARK {
                        STOP_SEQ
                    } else {
                        m.header.seq
                    };
                    return Ok(Some(Wire {
                        seq,
                        sent_ns: m.header.stamp_ns,
                        peer_ns: 0,
                    }));
                }
                let now = monotonic_ns();
                if now >= deadline_ns {
                    return Ok(None);
                }
                l.ep.wait(deadline_ns - now)?;
            },
        }
    }
}

/// Removes a private socket directory on drop.
struct TempDir(PathBuf);
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Kills (if still running) and reaps the peer on drop.
pub(crate) struct PeerGuard(pub(crate) Child);
impl Drop for PeerGuard {
    fn drop(&mut self) {
        if !matches!(self.0.try_wait(), Ok(Some(_))) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

pub(crate) fn config_err(
    field: &'static str,
    value: impl ToString,
    allowed: &'static str,
) -> BaselineError {
    BaselineError::Config {
        field,
        value: value.to_string(),
        allowed,
    }
}

fn validate(cfg: &BaselineConfig) -> Result<(), BaselineError> {
    if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0 && cfg.rate_hz <= 100_000.0) {
        return Err(config_err(
            "rate_hz",
            cfg.rate_hz,
            "a number in (0, 100000]",
        ));
    }
    if cfg.samples == 0 {
        return Err(config_err("samples", 0, "at least 1"));
    }
    for (field, rt) in [("parent_rt", &cfg.parent_rt), ("peer_rt", &cfg.peer_rt)] {
        if rt.validate().is_err() {
            return Err(config_err(
                field,
                format!("{rt:?}"),
                "rt_priority in 1..=99",
            ));
        }
    }
    Ok(())
}

/// Run one baseline (see the module docs): spawn the peer, measure
/// `cfg.warmup + cfg.samples` paced messages, stop and reap the peer.
/// `progress(done, total)` is called about ten times per second of
/// measurement (outside the timed section). Runs on a dedicated thread so the
/// parent RT settings do not stick to the caller's thread.
pub fn run_baseline(
    cfg: &BaselineConfig,
    progress: &mut (dyn FnMut(u64, u64) + Send),
) -> Result<BaselineResult, BaselineError> {
    validate(cfg)?;
    std::thread::scope(|s| {
        s.spawn(|| run_parent(cfg, progress))
            .join()
            .unwrap_or_else(|_| Err(BaselineError::Peer("measuring thread panicked".into())))
    })
}

pub(crate) fn rt_args(rt: &RtSettings) -> Vec<String> {
    let mut a = Vec::new();
    if let Some(p) = rt.rt_priority {
        a.extend(["--rt-priority".to_string(), p.to_string()]);
    }
    if let Some(c) = rt.cpu {
        a.extend(["--cpu".to_string(), c.to_string()]);
    }
    if rt.mlockall {
        a.push("--mlockall".to_string());
    }
    a
}

fn run_parent(
    cfg: &BaselineConfig,
    progress: &mut (dyn FnMut(u64, u64) + Send),
) -> Result<BaselineResult, BaselineError> {
    let id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
    let pid = std::process::id();
    let period_ns = (1e9 / cfg.rate_hz).round().max(1.0) as u64;
    let mut peer_args: Vec<String> = vec![
        "--transport".into(),
        cfg.transport.key().into(),
        "--wait".into(),
        cfg.wait.key().into(),
    ];
    peer_args.extend(rt_args(&cfg.peer_rt));

    // Parent side of the link, before the peer exists.
    let mut _sock_dir = None;
    let pending = match cfg.transport {
        Transport::Iceoryx2 => {
            let instance = format!("kbench{pid}x{id}");
            let bus = Bus::open(
                &BusOptions::new(instance.as_str(), "bench_parent")
                    .with_events(cfg.wait == BaselineWait::Block),
            )?;
            let ep = RawEndpoint::open(&bus, RawSide::Ping, cfg.wait == BaselineWait::Block)?;
            peer_args.extend(["--instance".into(), instance]);
            Pending::Ice(Link::Iceoryx2(Box::new(IceLink { ep, _bus: bus })))
        }
        Transport::Uds => {
            let dir = std::env::temp_dir().join(format!("kestrel-bench-{pid}-{id}"));
            std::fs::create_dir_all(&dir).map_err(io(format!("create {}", dir.display())))?;
            let dir = TempDir(dir);
            let mine = dir.0.join("parent.sock");
            let theirs = dir.0.join("peer.sock");
            let sock = UnixDatagram::bind(&mine).map_err(io(format!("bind {}", mine.display())))?;
            peer_args.extend([
                "--parent-path".into(),
                path_arg(&mine)?,
                "--peer-path".into(),
                path_arg(&theirs)?,
            ]);
            _sock_dir = Some(dir);
            Pending::Unix(sock, theirs)
        }
        Transport::Udp => {
            let sock = UdpSocket::bind("127.0.0.1:0").map_err(io("bind UDP 127.0.0.1:0"))?;
            let port = sock.local_addr().map_err(io("UDP local address"))?.port();
            peer_args.extend(["--parent-port".into(), port.to_string()]);
            Pending::Udp(sock)
        }
    };

    let (mut guard, peer_pid, ready) = spawn_peer(&cfg.peer, &peer_args)?;

    // Only now: a child spawned from a SCHED_FIFO / pinned thread would
    // inherit both (and kestrel_rt refuses CPUs outside the inherited mask).
    let parent_rt = kestrel_rt::apply(&cfg.parent_rt).to_string();
    let block_timeout = Duration::from_nanos(period_ns);
    let mut link = match pending {
        Pending::Ice(l) => l,
        Pending::Unix(sock, theirs) => {
            sock.connect(&theirs)
                .map_err(io(format!("connect {}", theirs.display())))?;
            let sock = Sock::Unix(sock);
            sock.configure(cfg.wait, block_timeout)
                .map_err(io("configure UDS"))?;
            Link::Socket {
                sock,
                buf: [0; MESSAGE_BYTES],
            }
        }
        Pending::Udp(sock) => {
            sock.connect(("127.0.0.1", ready.port))
                .map_err(io(format!("connect UDP 127.0.0.1:{}", ready.port)))?;
            let sock = Sock::Udp(sock);
            sock.configure(cfg.wait, block_timeout)
                .map_err(io("configure UDP"))?;
            Link::Socket {
                sock,
                buf: [0; MESSAGE_BYTES],
            }
        }
    };

    let stem = format!("baseline.{}", baseline_key(cfg.transport, cfg.wait));
    let mut one_hop = LatencyHistogram::new(format!("{stem}.one_hop"))?;
    let mut two_hop = LatencyHistogram::new(format!("{stem}.two_hop"))?;
    let total = cfg.warmup + cfg.samples;
    let every = ((cfg.rate_hz / 10.0).round() as u64).max(1);
    let mut pacer = Pacer::new(period_ns, monotonic_ns() + period_ns)
        .map_err(|_| config_err("rate_hz", cfg.rate_hz, "a period of at least 1 ns"))?;
    let mut interrupted = false;
    for k in 0..total {
        let tick = pacer.wait_next();
        let deadline = tick.deadline_ns + period_ns;
        let sent_ns = monotonic_ns();
        link.send(&Wire {
            seq: k,
            sent_ns,
            peer_ns: 0,
        })?;
        // Stale echoes of earlier (lost) messages are skipped.
        let echo = loop {
            match link.recv(deadline)? {
                Some(w) if w.seq == k => break Some((w, monotonic_ns())),
                Some(_) => continue,
                None => break None,
            }
        };
        if k >= cfg.warmup {
            match echo {
                Some((w, back_ns)) => {
                    one_hop.record_interval(sent_ns, w.peer_ns);
                    two_hop.record_interval(sent_ns, back_ns);
                }
                None => {
                    one_hop.record_lost(1);
                    two_hop.record_lost(1);
                }
            }
        }
        if (k + 1) % every == 0 || k + 1 == total {
            progress(k + 1, total);
            if kestrel_bus::termination_requested() {
                interrupted = true;
                break;
            }
            if matches!(guard.0.try_wait(), Ok(Some(_))) {
                return Err(BaselineError::Peer(format!(
                    "peer {peer_pid} exited during the measurement"
                )));
            }
        }
    }
    let _ = link.send(&Wire {
        seq: STOP_SEQ,
        sent_ns: 0,
        peer_ns: 0,
    });
    let t_end = monotonic_ns() + PEER_EXIT_GRACE.as_nanos() as u64;
    while !matches!(guard.0.try_wait(), Ok(Some(_))) && monotonic_ns() < t_end {
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(guard); // kills and reaps if the grace period passed
    drop(link);
    Ok(BaselineResult {
        transport: cfg.transport,
        wait: cfg.wait,
        rate_hz: cfg.rate_hz,
        message_bytes: MESSAGE_BYTES,
        one_hop,
        two_hop,
        peer_pid,
        parent_rt,
        peer_rt_applied: ready.rt_applied,
        interrupted,
    })
}

/// Every baseline a [`crate::BenchPlan`] asks for (nothing if
/// `plan.baselines` is false): each [`Transport`] for each distinct
/// [`BaselineWait::for_strategy`] of `plan.wait_strategies`, at
/// `plan.imu_rate_hz` for `plan.samples()` messages after
/// `plan.warmup_samples()`, with RT (process indices 0 = parent, 1 = peer)
/// when `plan.rt` is [`crate::RtChoice::On`]. Shows a [`crate::Progress`]
/// line per baseline on stderr when `show_progress`.
pub fn run_baselines(
    plan: &crate::BenchPlan,
    peer: &PeerCommand,
    show_progress: bool,
) -> Result<Vec<BaselineResult>, BaselineError> {
    if !plan.baselines {
        return Ok(Vec::new());
    }
    let mut waits: Vec<BaselineWait> = Vec::new();
    for w in &plan.wait_strategies {
        let b = BaselineWait::for_strategy(*w);
        if !waits.contains(&b) {
            waits.push(b);
        }
    }
    let rt = plan.rt == crate::RtChoice::On;
    let mut out = Vec::new();
    for wait in waits {
        for transport in Transport::ALL {
            let cfg = BaselineConfig {
                transport,
                wait,
                rate_hz: plan.imu_rate_hz,
                samples: plan.samples(),
                warmup: plan.warmup_samples(),
                parent_rt: plan.rt_settings(rt, 0),
                peer_rt: plan.rt_settings(rt, 1),
                peer: peer.clone(),
            };
            let mut p = crate::Progress::new(
                format!("baseline {:<14}", baseline_key(transport, wait)),
                show_progress,
            );
            let r = run_baseline(&cfg, &mut |d, t| p.update(d, t));
            p.finish();
            let r = r?;
            let stop = r.interrupted;
            out.push(r);
            if stop {
                return Ok(out);
            }
        }
    }
    Ok(out)
}

enum Pending {
    Ice(Link),
    Unix(UnixDatagram, PathBuf),
    Udp(UdpSocket),
}

fn path_arg(p: &Path) -> Result<String, BaselineError> {
    p.to_str().map(str::to_string).ok_or_else(|| {
        config_err(
            "socket path",
            p.display(),
            "a UTF-8 temporary directory path",
        )
    })
}

pub(crate) struct Ready {
    pub(crate) port: u16,
    pub(crate) rt_applied: bool,
}

/// Start the peer process (`peer` + `peer_args`, stdout piped) and read its
/// ready line: the guard that reaps it, its pid and what it announced.
///
/// # Errors
/// The peer cannot be spawned or announced nothing readable.
pub(crate) fn spawn_peer(
    peer: &PeerCommand,
    peer_args: &[String],
) -> Result<(PeerGuard, u32, Ready), BaselineError> {
    let mut child = Command::new(&peer.program)
        .args(&peer.args)
        .args(peer_args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|source| BaselineError::Spawn {
            program: peer.program.clone(),
            source,
        })?;
    let stdout = child.stdout.take();
    let mut guard = PeerGuard(child);
    let peer_pid = guard.0.id();
    let mut line = String::new();
    if let Some(out) = stdout {
        BufReader::new(out)
            .read_line(&mut line)
            .map_err(io("read peer ready line"))?;
    }
    let ready = parse_ready(&line).ok_or_else(|| {
        let status = guard.0.try_wait().ok().flatten();
        BaselineError::Peer(format!(
            "no ready line (got {:?}, exit status {status:?})",
            line.trim()
        ))
    })?;
    Ok((guard, peer_pid, ready))
}

/// `ready port=<u16> rt_applied=<0|1>`
pub(crate) fn parse_ready(line: &str) -> Option<Ready> {
    let mut it = line.split_whitespace();
    if it.next()? != "ready" {
        return None;
    }
    let mut r = Ready {
        port: 0,
        rt_applied: true,
    };
    for kv in it {
        match kv.split_once('=')? {
            ("port", v) => r.port = v.parse().ok()?,
            ("rt_applied", v) => r.rt_applied = v == "1",
            _ => {}
        }
    }
    Some(r)
}

/// The peer side of a baseline, for a hidden subcommand / helper binary:
/// `args` are the options after the program and its prefix arguments
/// (`--transport iceoryx2|uds|udp --wait block|poll` plus
/// `--instance NAME` | `--parent-path P --peer-path Q` | `--parent-port N`,
/// and optionally `--rt-priority P --cpu N --mlockall`; with iceoryx2 also
/// `--stack-topics` — attitude's stand-in of the same-load baseline, on the
/// instance's own `imu` / `actuator_command` topics
/// ([`crate::loaded`]) — and `--root-dir DIR`, the instance's bus root). Prints one
/// `ready ...` line on stdout, then echoes messages until the stop message,
/// SIGINT/SIGTERM, or its parent going away. Never returns early on a lost
/// message; returns `Err` on bad arguments or a broken link.
pub fn peer_main(args: &[String]) -> Result<(), BaselineError> {
    let mut transport = None;
    let mut wait = None;
    let mut rt = RtSettings::default();
    let (mut instance, mut parent_path, mut peer_path, mut parent_port) = (None, None, None, None);
    let (mut stack_topics, mut root_dir) = (false, None);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut val = || {
            it.next()
                .cloned()
                .ok_or_else(|| BaselineError::Args(format!("{a} needs a value")))
        };
        let bad = |v: &str| BaselineError::Args(format!("{a}: invalid value {v:?}"));
        match a.as_str() {
            "--transport" => {
                let v = val()?;
                transport = Some(Transport::parse(&v).ok_or_else(|| bad(&v))?);
            }
            "--wait" => {
                let v = val()?;
                wait = Some(BaselineWait::parse(&v).ok_or_else(|| bad(&v))?);
            }
            "--rt-priority" => {
                let v = val()?;
                rt.rt_priority = Some(v.parse().map_err(|_| bad(&v))?);
            }
            "--cpu" => {
                let v = val()?;
                rt.cpu = Some(v.parse().map_err(|_| bad(&v))?);
            }
            "--mlockall" => rt.mlockall = true,
            "--instance" => instance = Some(val()?),
            "--stack-topics" => stack_topics = true,
            "--root-dir" => root_dir = Some(PathBuf::from(val()?)),
            "--parent-path" => parent_path = Some(PathBuf::from(val()?)),
            "--peer-path" => peer_path = Some(PathBuf::from(val()?)),
            "--parent-port" => {
                let v = val()?;
                parent_port = Some(v.parse::<u16>().map_err(|_| bad(&v))?);
            }
            other => return Err(BaselineError::Args(format!("unknown option {other:?}"))),
        }
    }
    let missing = |what: &str| BaselineError::Args(format!("missing {what}"));
    let transport = transport.ok_or_else(|| missing("--transport"))?;
    let wait = wait.ok_or_else(|| missing("--wait"))?;
    if stack_topics && transport != Transport::Iceoryx2 {
        return Err(BaselineError::Args(
            "--stack-topics needs --transport iceoryx2".into(),
        ));
    }
    let parent = std::os::unix::process::parent_id();
    kestrel_rt::set_parent_death_signal(kestrel_rt::SIGKILL)
        .map_err(io("prctl(PR_SET_PDEATHSIG)"))?;
    if parent == 1 {
        return Err(BaselineError::Peer(
            "started without a parent (ppid 1)".into(),
        ));
    }
    let rt_applied = kestrel_rt::apply(&rt).all_applied();
    let block_timeout = Duration::from_nanos(PEER_POLL_NS);
    let (mut link, port) = match transport {
        Transport::Iceoryx2 => {
            let instance = instance.ok_or_else(|| missing("--instance"))?;
            let events = wait == BaselineWait::Block;
            let mut opts = BusOptions::new(instance, "bench_peer").with_events(events);
            if let Some(d) = root_dir {
                opts = opts.with_root_dir(d);
            }
            let bus = Bus::open(&opts)?;
            if stack_topics {
                let ep = RawAttitudeSide::open(&bus, events)?;
                (
                    Link::StackAttitude(Box::new(StackPeerLink { ep, _bus: bus })),
                    0,
                )
            } else {
                let ep = RawEndpoint::open(&bus, RawSide::Pong, events)?;
                (Link::Iceoryx2(Box::new(IceLink { ep, _bus: bus })), 0)
            }
        }
        Transport::Uds => {
            let theirs = parent_path.ok_or_else(|| missing("--parent-path"))?;
            let mine = peer_path.ok_or_else(|| missing("--peer-path"))?;
            let s = UnixDatagram::bind(&mine).map_err(io(format!("bind {}", mine.display())))?;
            s.connect(&theirs)
                .map_err(io(format!("connect {}", theirs.display())))?;
            let sock = Sock::Unix(s);
            sock.configure(wait, block_timeout)
                .map_err(io("configure UDS"))?;
            let link = Link::Socket {
                sock,
                buf: [0; MESSAGE_BYTES],
            };
            (link, 0)
        }
        Transport::Udp => {
            let port = parent_port.ok_or_else(|| missing("--parent-port"))?;
            let s = UdpSocket::bind("127.0.0.1:0").map_err(io("bind UDP 127.0.0.1:0"))?;
            s.connect(("127.0.0.1", port))
                .map_err(io(format!("connect UDP 127.0.0.1:{port}")))?;
            let mine = s.local_addr().map_err(io("UDP local address"))?.port();
            let sock = Sock::Udp(s);
            sock.configure(wait, block_timeout)
                .map_err(io("configure UDP"))?;
            let link = Link::Socket {
                sock,
                buf: [0; MESSAGE_BYTES],
            };
            (link, mine)
        }
    };
    {
        use std::io::Write as _;
        let mut out = std::io::stdout().lock();
        writeln!(out, "ready port={port} rt_applied={}", u8::from(rt_applied))
            .and_then(|()| out.flush())
            .map_err(io("write ready line"))?;
    }
    loop {
        match link.recv(monotonic_ns() + PEER_POLL_NS)? {
            Some(w) => {
                let peer_ns = monotonic_ns();
                if w.seq == STOP_SEQ {
                    return Ok(());
                }
                link.send(&Wire { peer_ns, ..w })?;
            }
            None => {
                if std::os::unix::process::parent_id() != parent
                    || kestrel_bus::termination_requested()
                {
                    return Ok(());
                }
            }
        }
    }
}

impl From<kestrel_bus::OpenError> for BaselineError {
    fn from(e: kestrel_bus::OpenError) -> Self {
        BaselineError::Bus(Box::new(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_round_trips_and_has_imu_size() {
        let w = Wire {
            seq: 7,
            sent_ns: 123_456_789,
            peer_ns: u64::MAX - 3,
        };
        let mut buf = [0xAAu8; MESSAGE_BYTES];
        encode(&w, &mut buf);
        assert_eq!(decode(&buf), Some(w));
        assert_eq!(decode(&buf[..MESSAGE_BYTES - 1]), None);
        assert_eq!(MESSAGE_BYTES, core::mem::size_of::<ImuSample>());
    }

    #[test]
    fn ready_line_parses() {
        let r = parse_ready("ready port=4242 rt_applied=0\n").unwrap();
        assert_eq!(r.port, 4242);
        assert!(!r.rt_applied);
        assert!(parse_ready("").is_none());
        assert!(parse_ready("hello").is_none());
    }

    #[test]
    fn config_is_validated() {
        let mut cfg = BaselineConfig {
            transport: Transport::Udp,
            wait: BaselineWait::Poll,
            rate_hz: 0.0,
            samples: 10,
            warmup: 0,
            parent_rt: RtSettings::default(),
            peer_rt: RtSettings::default(),
            peer: PeerCommand {
                program: "/nonexistent".into(),
                args: vec![],
            },
        };
        let e = run_baseline(&cfg, &mut |_, _| {}).unwrap_err();
        assert!(e.to_string().contains("rate_hz"), "{e}");
        cfg.rate_hz = 100.0;
        cfg.samples = 0;
        assert!(matches!(
            run_baseline(&cfg, &mut |_, _| {}),
            Err(BaselineError::Config {
                field: "samples",
                ..
            })
        ));
        cfg.samples = 1;
        assert!(matches!(
            run_baseline(&cfg, &mut |_, _| {}),
            Err(BaselineError::Spawn { .. })
        ));
    }

    #[test]
    fn peer_rejects_bad_arguments() {
        let a = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert!(matches!(
            peer_main(&a(&["--transport", "carrier-pigeon", "--wait", "poll"])),
            Err(BaselineError::Args(_))
        ));
        assert!(matches!(
            peer_main(&a(&["--wait", "poll"])),
            Err(BaselineError::Args(_))
        ));
        assert!(matches!(
            peer_main(&a(&["--bogus"])),
            Err(BaselineError::Args(_))
        ));
    }

    #[test]
    fn sleep_spin_compares_with_polling() {
        assert_eq!(
            BaselineWait::for_strategy(WaitStrategy::SleepSpin { spin_us: 100 }),
            BaselineWait::Poll
        );
        assert_eq!(
            BaselineWait::for_strategy(WaitStrategy::Event),
            BaselineWait::Block
        );
    }
}
