//! What a flight process owns during `kestrel bench`: a [`HopRecorder`] with
//! preallocated histograms for the hops it receives and, optionally, its
//! loop timing; written to a directory at exit.

use std::path::{Path, PathBuf};

use crate::histogram::{HistogramError, HistogramSet, LatencyHistogram};

/// A measured latency of the stack. Stable names (the histogram names, JSON
/// keys and `.hlog` file stems) are given by [`HopId::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum HopId {
    /// `hop.imu_to_attitude`: io publishes `ImuSample` (`publish_ns`) →
    /// attitude receives it. Recorded by attitude.
    ImuToAttitude,
    /// `hop.actuator_to_io`: attitude publishes `ActuatorCommand` → io
    /// receives it. Recorded by io.
    ActuatorToIo,
    /// `hop.pose_to_guidance`: vision publishes `PoseSample` → guidance
    /// receives it. Recorded by guidance.
    PoseToGuidance,
    /// `hop.setpoint_to_attitude`: guidance publishes `AttitudeSetpoint` →
    /// attitude uses it in a control step. Recorded by attitude.
    SetpointToAttitude,
    /// `e2e.sensor_to_motor`: IMU sample taken (`ImuSample.header.stamp_ns`)
    /// → the actuator command computed from it applied by io. Recorded by io.
    SensorToMotor,
    /// `e2e.camera_to_motor`: camera capture (`PoseSample.header.stamp_ns`)
    /// → the first actuator command using that pose applied by io
    /// (`ActuatorCommand.pose_stamp_ns`). Recorded by io.
    CameraToMotor,
}

impl HopId {
    /// Number of hop ids.
    pub const COUNT: usize = 6;
    /// Every hop id, in table order.
    pub const ALL: [HopId; Self::COUNT] = [
        HopId::ImuToAttitude,
        HopId::ActuatorToIo,
        HopId::PoseToGuidance,
        HopId::SetpointToAttitude,
        HopId::SensorToMotor,
        HopId::CameraToMotor,
    ];

    /// Stable name, e.g. `"hop.imu_to_attitude"`, `"e2e.sensor_to_motor"`.
    pub const fn name(self) -> &'static str {
        match self {
            HopId::ImuToAttitude => "hop.imu_to_attitude",
            HopId::ActuatorToIo => "hop.actuator_to_io",
            HopId::PoseToGuidance => "hop.pose_to_guidance",
            HopId::SetpointToAttitude => "hop.setpoint_to_attitude",
            HopId::SensorToMotor => "e2e.sensor_to_motor",
            HopId::CameraToMotor => "e2e.camera_to_motor",
        }
    }

    /// Human label for tables, e.g. `"sensor→motor"`.
    pub const fn label(self) -> &'static str {
        match self {
            HopId::ImuToAttitude => "io→attitude (ImuSample)",
            HopId::ActuatorToIo => "attitude→io (ActuatorCommand)",
            HopId::PoseToGuidance => "vision→guidance (PoseSample)",
            HopId::SetpointToAttitude => "guidance→attitude (AttitudeSetpoint)",
            HopId::SensorToMotor => "sensor→motor",
            HopId::CameraToMotor => "camera→motor",
        }
    }

    /// Index into [`HopId::ALL`].
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The id whose [`name`](Self::name) is `name`.
    pub fn from_name(name: &str) -> Option<HopId> {
        Self::ALL.into_iter().find(|h| h.name() == name)
    }
}

/// Loop-timing counters of one process's fast loop. JSON keys (stable):
/// `rate_hz`, `period_ns`, `iterations`, `overruns`, `missed_periods`,
/// `unrecorded_hops`, `wakeups`, `activity_s`, `wakeups_per_s`,
/// `voluntary_switches_per_s`, `involuntary_switches_per_s`, `cpu_share`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct LoopCounters {
    /// Configured loop rate, Hz.
    pub rate_hz: f64,
    /// Nominal period, ns.
    pub period_ns: u64,
    /// Iterations recorded.
    pub iterations: u64,
    /// Iterations flagged overrun by the pacer (`kestrel_rt::Tick::overrun`).
    pub overruns: u64,
    /// Periods skipped by the pacer (sum of `kestrel_rt::Tick::missed`).
    pub missed_periods: u64,
    /// `record_hop` calls for hops this recorder was not created with (a
    /// wiring bug on the process side; they are dropped).
    pub unrecorded_hops: u64,
    /// Wake-ups of the process's loop (waits returning, ready or timed out)
    /// after the warm-up ([`HopRecorder::record_wake`]).
    #[serde(default)]
    pub wakeups: u64,
    /// Wall time over which the rates below were measured, s.
    #[serde(default)]
    pub activity_s: f64,
    /// Loop wake-ups per second.
    #[serde(default)]
    pub wakeups_per_s: f64,
    /// Voluntary context switches of the loop's thread per second (each is
    /// one block in the kernel and, later, one kernel wake-up).
    #[serde(default)]
    pub voluntary_switches_per_s: f64,
    /// Involuntary context switches (preemptions) of the loop's thread per second.
    #[serde(default)]
    pub involuntary_switches_per_s: f64,
    /// CPU share of the whole process: process CPU time / wall time (1.0 =
    /// one core busy).
    #[serde(default)]
    pub cpu_share: f64,
}

/// One activity snapshot (see [`HopRecorder::record_wake`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Snap {
    t_ns: u64,
    wakeups: u64,
    cpu_ns: u64,
    voluntary: u64,
    involuntary: u64,
}

/// Interval between activity snapshots, ns.
const SNAP_INTERVAL_NS: u64 = 50_000_000;

fn snap(t_ns: u64, wakeups: u64) -> Snap {
    // SAFETY: getrusage only writes the rusage struct passed to it.
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
    // SAFETY: `ru` is a valid, writable rusage; RUSAGE_THREAD reports the
    // calling thread (the loop's).
    let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) };
    let (voluntary, involuntary) = if rc == 0 {
        (ru.ru_nvcsw.max(0) as u64, ru.ru_nivcsw.max(0) as u64)
    } else {
        (0, 0)
    };
    Snap {
        t_ns,
        wakeups,
        cpu_ns: kestrel_rt::process_cpu_time_ns(),
        voluntary,
        involuntary,
    }
}

/// Histograms and counters of one loop.
#[derive(Debug, Clone)]
struct LoopRecorder {
    counters: LoopCounters,
    /// `|start − previous start − period·(1 + missed)|`, ns.
    period_error: LatencyHistogram,
    /// Wake-up lateness after the absolute deadline (`Tick::late_ns`), ns.
    wake_late: LatencyHistogram,
    /// Thread CPU time per iteration, ns.
    cpu: LatencyHistogram,
    last_start_ns: Option<u64>,
}

/// Per-process benchmark recorder: preallocated histograms for a chosen set of
/// [`HopId`]s and, with [`with_loop`](Self::with_loop), loop-timing
/// histograms `loop.<process>.period_error`, `loop.<process>.wake_late`,
/// `loop.<process>.cpu` (ns). Every `record_*` method is allocation-, lock-
/// and log-free (fixed array indexed by [`HopId::index`]).
///
/// ```
/// # use kestrel_bench::{HopId, HopRecorder};
/// let mut rec = HopRecorder::new("attitude", &[HopId::ImuToAttitude, HopId::SetpointToAttitude])
///     .unwrap()
///     .with_loop(500.0)
///     .unwrap();
/// // in the loop, on each received ImuSample:
/// rec.record_hop_seq(HopId::ImuToAttitude, 1, 1_000, 9_000);
/// // at exit:
/// let dir = tempfile::tempdir().unwrap();
/// rec.write_to(dir.path()).unwrap();
/// ```
#[derive(Debug, Clone)]
pub struct HopRecorder {
    process: String,
    hops: [Option<LatencyHistogram>; HopId::COUNT],
    last_seq: [u64; HopId::COUNT],
    looping: Option<LoopRecorder>,
    unrecorded: u64,
    wakeups: u64,
    first_snap: Option<Snap>,
    last_snap: Option<Snap>,
}

/// Errors of [`HopRecorder`].
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The process name is not 1..=40 characters of `[a-z0-9_-]`.
    #[error("invalid process name {0:?}: allowed are 1 to 40 characters of [a-z0-9_-]")]
    InvalidProcess(String),
    /// `rate_hz` of [`HopRecorder::with_loop`] is not a positive finite number ≤ 1 MHz.
    #[error("invalid loop rate_hz = {0}: must be a finite number in (0, 1e6]")]
    InvalidRate(f64),
    /// A histogram error.
    #[error(transparent)]
    Histogram(#[from] HistogramError),
    /// Writing the loop counters failed.
    #[error("{path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// File name of a process's loop counters in a recorder directory.
pub fn loop_counters_file(process: &str) -> String {
    format!("loop.{process}.json")
}

impl HopRecorder {
    /// A recorder for process `process` (e.g. `"attitude"`; 1..=40 chars of
    /// `[a-z0-9_-]`) that records the hops in `hops` (duplicates ignored).
    pub fn new(process: &str, hops: &[HopId]) -> Result<Self, RecorderError> {
        let ok = !process.is_empty()
            && process.len() <= 40
            && process
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b"_-".contains(&b));
        if !ok {
            return Err(RecorderError::InvalidProcess(process.to_string()));
        }
        let mut slots: [Option<LatencyHistogram>; HopId::COUNT] = Default::default();
        for h in hops {
            if slots[h.index()].is_none() {
                slots[h.index()] = Some(LatencyHistogram::new(h.name())?);
            }
        }
        Ok(Self {
            process: process.to_string(),
            hops: slots,
            last_seq: [0; HopId::COUNT],
            looping: None,
            unrecorded: 0,
            wakeups: 0,
            first_snap: None,
            last_snap: None,
        })
    }

    /// Also record loop timing of a loop configured at `rate_hz` (Hz).
    pub fn with_loop(mut self, rate_hz: f64) -> Result<Self, RecorderError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1e6) {
            return Err(RecorderError::InvalidRate(rate_hz));
        }
        let p = &self.process;
        self.looping = Some(LoopRecorder {
            counters: LoopCounters {
                rate_hz,
                period_ns: (1e9 / rate_hz).round() as u64,
                ..LoopCounters::default()
            },
            period_error: LatencyHistogram::new(format!("loop.{p}.period_error"))?,
            wake_late: LatencyHistogram::new(format!("loop.{p}.wake_late"))?,
            cpu: LatencyHistogram::new(format!("loop.{p}.cpu"))?,
            last_start_ns: None,
        });
        Ok(self)
    }

    /// The process name.
    pub fn process(&self) -> &str {
        &self.process
    }

    /// Record one message of hop `id`: published at `publish_ns`, received
    /// (or used) at `receive_ns`, both `CLOCK_MONOTONIC` ns. A hop this
    /// recorder was not created with is counted in
    /// [`LoopCounters::unrecorded_hops`] and dropped. No allocation.
    #[inline]
    pub fn record_hop(&mut self, id: HopId, publish_ns: u64, receive_ns: u64) {
        match &mut self.hops[id.index()] {
            Some(h) => h.record_interval(publish_ns, receive_ns),
            None => self.unrecorded += 1,
        }
    }

    /// [`record_hop`](Self::record_hop) plus loss detection from the
    /// message's sequence number `seq` (`Header::seq`, +1 per published
    /// sample): a gap after the previous `seq` of this hop counts the missing
    /// samples as lost; repeats and reordering count nothing. No allocation.
    #[inline]
    pub fn record_hop_seq(&mut self, id: HopId, seq: u64, publish_ns: u64, receive_ns: u64) {
        let i = id.index();
        let last = self.last_seq[i];
        if last != 0 && seq > last + 1 {
            self.record_lost(id, seq - last - 1);
        }
        if seq > last {
            self.last_seq[i] = seq;
        }
        self.record_hop(id, publish_ns, receive_ns);
    }

    /// Count `n` lost samples of hop `id` (e.g. a timed-out wait). No allocation.
    #[inline]
    pub fn record_lost(&mut self, id: HopId, n: u64) {
        match &mut self.hops[id.index()] {
            Some(h) => h.record_lost(n),
            None => self.unrecorded += 1,
        }
    }

    /// Record one loop iteration: the pacer's `tick` (deadline, lateness,
    /// overrun, missed periods) and the iteration's thread CPU time `cpu_ns`
    /// (e.g. difference of `kestrel_rt::cpu_time_ns()`). Ignored without
    /// [`with_loop`](Self::with_loop). No allocation.
    #[inline]
    pub fn record_loop(&mut self, tick: &kestrel_rt::Tick, cpu_ns: u64) {
        let Some(l) = &mut self.looping else {
            return;
        };
        let start = tick.deadline_ns.saturating_add(tick.late_ns);
        if let Some(prev) = l.last_start_ns {
            let nominal = l.counters.period_ns.saturating_mul(1 + tick.missed);
            l.period_error
                .record(start.saturating_sub(prev).abs_diff(nominal));
        }
        l.last_start_ns = Some(start);
        l.wake_late.record(tick.late_ns);
        l.cpu.record(cpu_ns);
        l.counters.iterations += 1;
        l.counters.overruns += u64::from(tick.overrun);
        l.counters.missed_periods += tick.missed;
    }

    /// Count one wake-up of the process's loop at `now_ns` (a wait returned).
    /// Every 50 ms this also snapshots the thread's context switches
    /// (`getrusage(RUSAGE_THREAD)`) and the process CPU time, from which
    /// [`LoopCounters`]' rates and CPU share are computed (first to last
    /// snapshot). No allocation.
    #[inline]
    pub fn record_wake(&mut self, now_ns: u64) {
        self.wakeups += 1;
        let due = self
            .last_snap
            .is_none_or(|s| now_ns >= s.t_ns + SNAP_INTERVAL_NS);
        if due {
            let s = snap(now_ns, self.wakeups);
            if self.first_snap.is_none() {
                self.first_snap = Some(s);
            }
            self.last_snap = Some(s);
        }
    }

    /// The histogram of hop `id`, if recorded.
    pub fn hop(&self, id: HopId) -> Option<&LatencyHistogram> {
        self.hops[id.index()].as_ref()
    }

    /// Loop counters (`None` without [`with_loop`](Self::with_loop)).
    pub fn loop_counters(&self) -> Option<LoopCounters> {
        self.looping.as_ref().map(|l| {
            let mut c = LoopCounters {
                unrecorded_hops: self.unrecorded,
                wakeups: self.wakeups,
                ..l.counters
            };
            if let (Some(a), Some(b)) = (self.first_snap, self.last_snap)
                && b.t_ns > a.t_ns
            {
                let s = (b.t_ns - a.t_ns) as f64 / 1e9;
                c.activity_s = s;
                c.wakeups_per_s = (b.wakeups - a.wakeups) as f64 / s;
                c.voluntary_switches_per_s = b.voluntary.saturating_sub(a.voluntary) as f64 / s;
                c.involuntary_switches_per_s =
                    b.involuntary.saturating_sub(a.involuntary) as f64 / s;
                c.cpu_share = b.cpu_ns.saturating_sub(a.cpu_ns) as f64 / 1e9 / s;
            }
            c
        })
    }

    /// Every histogram of this recorder (hops, then loop histograms).
    pub fn histograms(&self) -> impl Iterator<Item = &LatencyHistogram> {
        let loops = self
            .looping
            .iter()
            .flat_map(|l| [&l.period_error, &l.wake_late, &l.cpu]);
        self.hops.iter().flatten().chain(loops)
    }

    /// A copy of every histogram as a [`HistogramSet`].
    pub fn to_set(&self) -> HistogramSet {
        let mut set = HistogramSet::new();
        for h in self.histograms() {
            set.insert(h.clone());
        }
        set
    }

    /// At exit: write one `dir/<histogram name>.hlog` per histogram and, with
    /// loop timing, `dir/loop.<process>.json` ([`LoopCounters`]). Several
    /// processes may share `dir` (their histogram names differ). Returns the
    /// files written. Read back with [`HistogramSet::read_logs`] and
    /// [`read_loop_counters`].
    pub fn write_to(&self, dir: &Path) -> Result<Vec<PathBuf>, RecorderError> {
        let mut files = Vec::new();
        for h in self.histograms() {
            files.push(h.write_log_file(dir)?);
        }
        if let Some(c) = self.loop_counters() {
            let path = dir.join(loop_counters_file(&self.process));
            let err = |reason: String| RecorderError::Write {
                path: path.clone(),
                reason,
            };
            let text = serde_json::to_string_pretty(&c).map_err(|e| err(e.to_string()))?;
            std::fs::write(&path, text).map_err(|e| err(e.to_string()))?;
            files.push(path);
        }
        Ok(files)
    }
}

/// Read every `loop.<process>.json` in `dir` written by
/// [`HopRecorder::write_to`]: process name → counters, sorted by name.
pub fn read_loop_counters(
    dir: &Path,
) -> Result<std::collections::BTreeMap<String, LoopCounters>, RecorderError> {
    let mut out = std::collections::BTreeMap::new();
    let rd = std::fs::read_dir(dir).map_err(|e| RecorderError::Write {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    for entry in rd.flatten() {
        let path = entry.path();
        let Some(fname) = path.file_name().and_then(|f| f.to_str()) else {
            continue;
        };
        let Some(process) = fname
            .strip_prefix("loop.")
            .and_then(|s| s.strip_suffix(".json"))
        else {
            continue;
        };
        let err = |reason: String| RecorderError::Write {
            path: path.clone(),
            reason,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| err(e.to_string()))?;
        let c: LoopCounters = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        out.insert(process.to_string(), c);
    }
    Ok(out)
}
