//! Per-process figures of `kestrel fly` (processes.json, rewritten
//! atomically as the flight goes and at the end) and the final report on
//! the terminal.

use super::fly_recorder::Live;
use crate::process::Role;
use kestrel_bus::msg::ProcessStatus;
use kestrel_config::StackConfig;
use kestrel_nodes::record::Summary;
use kestrel_recorder::{DataHealth, RecorderStats, WriteFailure, write_atomic};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A status counts for the achieved rate only if its window lies inside
/// the flight: stamped this long after the release, ns (a status window is
/// ~1 s, [`crate::process::STATUS_PERIOD_NS`] × the rate history, plus margin).
pub const RATE_WINDOW_SETTLE_NS: u64 = 1_300_000_000;
/// ... and no older than this when the launcher looks at it, ns.
pub const RATE_STATUS_MAX_AGE_NS: u64 = 250_000_000;
/// Name of processes.json in [`DataHealth`] reports.
pub const PROCESSES_FILE: &str = "processes.json";
/// How often processes.json is rewritten during the flight, ns.
pub const PROCESSES_PERIOD_NS: u64 = 1_000_000_000;
/// The order of the rows of the process table.
const ROW_ORDER: [Role; 5] = [
    Role::Io,
    Role::Attitude,
    Role::Guidance,
    Role::Vision,
    Role::Telemetry,
];
/// ns per s and per ms.
const NS_PER_S: f64 = 1e9;
const NS_PER_MS: f64 = 1e6;

/// Per-process figures for the summary table and processes.json.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ProcessReport {
    /// Process name.
    pub name: String,
    /// OS process id.
    pub pid: u32,
    /// Configured loop rate, Hz.
    pub configured_rate_hz: f64,
    /// Mean of the achieved rates reported during the flight (status windows
    /// entirely inside the flight), Hz; null if none.
    pub achieved_rate_hz: Option<f64>,
    /// Lowest reported achieved rate during the flight, Hz.
    pub achieved_rate_min_hz: Option<f64>,
    /// Highest reported achieved rate during the flight, Hz.
    pub achieved_rate_max_hz: Option<f64>,
    /// Loop iterations (last status).
    pub loops: u64,
    /// Overruns (last status).
    pub overruns: u64,
    /// Missed input samples (last status).
    pub missed_samples: u64,
    /// Worst latency, ns (last status).
    pub worst_latency_ns: u64,
    /// Last error / event text.
    pub last_error: String,
    /// Exit status as text.
    pub exit: String,
    /// Restarts by the launcher during the flight.
    pub restarts: u32,
    #[serde(skip)]
    rate_sum: f64,
    #[serde(skip)]
    rate_n: u64,
    #[serde(skip)]
    rate_last_stamp: u64,
}

impl ProcessReport {
    fn add_rate(&mut self, hz: f64, stamp_ns: u64) {
        self.rate_last_stamp = stamp_ns;
        self.rate_sum += hz;
        self.rate_n += 1;
        self.achieved_rate_min_hz = Some(self.achieved_rate_min_hz.map_or(hz, |m| m.min(hz)));
        self.achieved_rate_max_hz = Some(self.achieved_rate_max_hz.map_or(hz, |m| m.max(hz)));
    }

    fn finish_rate(&mut self) {
        self.achieved_rate_hz = (self.rate_n > 0).then(|| self.rate_sum / self.rate_n as f64);
    }
}

/// The per-process figures, keyed by `process_id`.
#[derive(Debug, Default)]
pub struct Reports {
    by_id: HashMap<u32, ProcessReport>,
}

impl Reports {
    /// Take the newest statuses' counters; count their achieved rates when
    /// the flight is under way (`release_wall`: when it started, monotonic
    /// ns) and the status is recent (`now`).
    pub fn update(
        &mut self,
        statuses: &HashMap<u32, ProcessStatus>,
        in_flight_since: Option<u64>,
        now: u64,
    ) {
        for (id, st) in statuses {
            let r = self.by_id.entry(*id).or_default();
            r.pid = st.pid;
            r.loops = st.loop_count;
            r.overruns = st.overruns;
            r.missed_samples = st.missed_samples;
            r.worst_latency_ns = st.worst_latency_ns;
            r.last_error = st.last_error().to_string();
            r.configured_rate_hz = st.configured_rate_hz;
            if let Some(rw) = in_flight_since {
                let stamp = st.header.stamp_ns;
                // Each status counted once: stamp strictly newer than the last one used.
                if stamp > rw + RATE_WINDOW_SETTLE_NS
                    && stamp + RATE_STATUS_MAX_AGE_NS > now
                    && stamp != r.rate_last_stamp
                {
                    r.add_rate(st.achieved_rate_hz, stamp);
                }
            }
        }
    }

    /// The table rows (io, attitude, guidance, vision, telemetry) with the
    /// process table's names, pids, exits and restarts filled in; `procs`
    /// lists (role, pid, exit text, restarts).
    pub fn rows(
        &self,
        procs: &[(Role, u32, String, u32)],
        cfg: &StackConfig,
    ) -> Vec<ProcessReport> {
        let mut by_id = self.by_id.clone();
        for (role, pid, exit, restarts) in procs {
            let r = by_id.entry(role.id()).or_default();
            r.name = role.name().to_string();
            r.pid = *pid;
            r.exit.clone_from(exit);
            if r.configured_rate_hz == 0.0 {
                r.configured_rate_hz = role.configured_rate_hz(cfg);
            }
            r.restarts = *restarts;
            r.finish_rate();
        }
        let mut rows: Vec<ProcessReport> = ROW_ORDER
            .into_iter()
            .filter_map(|r| by_id.remove(&r.id()))
            .collect();
        for r in &mut rows {
            if r.name.is_empty() {
                r.name = "?".into();
            }
        }
        rows
    }
}

/// Rewrite processes.json atomically with `rows`; a failure is a data loss.
pub fn write_processes_json(path: &Path, rows: &[ProcessReport], health: &DataHealth) {
    let r = serde_json::to_vec_pretty(rows)
        .map_err(std::io::Error::other)
        .and_then(|b| write_atomic(path, &b));
    if let Err(e) = r {
        health.fail(PROCESSES_FILE, &e.to_string(), kestrel_bus::now_ns(), 1);
    }
}

/// Where the files of the run are.
#[derive(Debug)]
pub struct RunFiles {
    /// flight.mcap.
    pub mcap: PathBuf,
    /// trajectory.csv.
    pub csv: PathBuf,
    /// summary.json.
    pub json: PathBuf,
    /// processes.json.
    pub procs: PathBuf,
    /// stack.log.
    pub log: PathBuf,
    /// The run folder.
    pub dir: PathBuf,
}

/// What the final report shows.
#[derive(Debug)]
pub struct FinalReport<'a> {
    /// The trajectory summary.
    pub summary: &'a Summary,
    /// Trajectory rows.
    pub rows: usize,
    /// The process table.
    pub procs: &'a [ProcessReport],
    /// The recorder's live state at the end.
    pub live: &'a Live,
    /// The flight log's counters (None if it failed).
    pub mcap: Option<&'a RecorderStats>,
    /// Whether the acks were logged.
    pub log_acks: bool,
    /// Whether the flight was lockstep (acks exist only then).
    pub lockstep: bool,
    /// The files.
    pub files: &'a RunFiles,
    /// Figures rendered.
    pub figures: usize,
    /// Wall time of the whole command, s.
    pub total_s: f64,
    /// Wall time from release to the end of the flight, s.
    pub flight_wall_s: Option<f64>,
    /// The whole command's wall time by phase (None if the flight never started).
    pub phases: Option<Phases>,
    /// The write failures.
    pub failures: &'a [WriteFailure],
    /// When the command started (monotonic ns), for "since" times.
    pub started_ns: u64,
}

/// The wall time of `kestrel fly` by phase, s (all from the launcher's
/// monotonic clock; the flight's start and end are when the launcher's
/// supervisor, polling every 5 ms, saw the first and the last plant tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phases {
    /// Configuration and the stability gate (`kestrel certify`), s.
    pub check_s: f64,
    /// Run folder, recorder, process spawn, until the first tick, s.
    pub start_s: f64,
    /// First to last tick, s.
    pub flight_s: f64,
    /// Stopping the processes, s.
    pub stop_s: f64,
    /// Flight log, trajectory, summary, figures, report, s.
    pub files_s: f64,
}

impl Phases {
    /// The phases from the launcher's time stamps (monotonic ns): command
    /// start, launch start, first and last tick seen, all processes
    /// stopped, now. `None` without both flight stamps.
    pub fn of(
        command: u64,
        launch: u64,
        first_tick: Option<u64>,
        last_tick: Option<u64>,
        stopped: Option<u64>,
        now: u64,
    ) -> Option<Phases> {
        let (a, b) = (first_tick?, last_tick?);
        let stopped = stopped.unwrap_or(b).max(b);
        let s = |from: u64, to: u64| to.saturating_sub(from) as f64 * 1e-9;
        Some(Phases {
            check_s: s(command, launch),
            start_s: s(launch, a),
            flight_s: s(a, b),
            stop_s: s(b, stopped),
            files_s: s(stopped, now),
        })
    }
}

/// Print the final report (stdout; a closed stdout is ignored).
pub fn print_final(r: &FinalReport<'_>) {
    use crate::print_line as out;
    let s = r.summary;
    out(&format!(
        "  flew {:.3} s of simulated time{} ({:.2} s wall for the whole command)",
        s.duration_s,
        match r.flight_wall_s {
            Some(f) if f > 0.0 => format!(" in {f:.3} s wall: {:.1}x real time", s.duration_s / f),
            _ => String::new(),
        },
        r.total_s
    ));
    if let Some(p) = r.phases {
        out(&format!(
            "  wall time by phase: check {:.3} s, start-up {:.3} s, flight {:.3} s, stop {:.3} s, files and report {:.3} s",
            p.check_s, p.start_s, p.flight_s, p.stop_s, p.files_s
        ));
    }
    print_process_table(r.procs);
    out(&format!(
        "  final position error {:.6} m; {}",
        s.final_position_error_norm_m,
        match s.settle_time_s {
            Some(t) => format!("settled below 0.1 m after {t:.3} s"),
            None => "did not settle below 0.1 m".to_string(),
        }
    ));
    if let Some(st) = r.mcap {
        out(&format!(
            "  flight log {} ({} messages, {} lost by the recorder{})",
            r.files.mcap.display(),
            st.total_messages,
            r.live.lost(),
            match (r.lockstep, r.log_acks) {
                (false, _) => String::new(),
                (true, true) => format!("; {} lockstep acks logged", r.live.acks_seen),
                (true, false) =>
                    "; lockstep acks not recorded: --log-acks records them".to_string(),
            }
        ));
        match &st.deferred {
            Some(kestrel_recorder::DeferredCompression::Done {
                raw_bytes,
                bytes,
                wall_ns,
            }) => out(&format!(
                "  flight log written uncompressed during the lockstep flight ({:.1} MB), compressed after it: {:.1} MB in {:.3} s",
                *raw_bytes as f64 * 1e-6,
                *bytes as f64 * 1e-6,
                *wall_ns as f64 * 1e-9
            )),
            Some(kestrel_recorder::DeferredCompression::Failed(why)) => {
                out(&format!("  WARNING: flight log: {why}"));
            }
            None => {}
        }
    }
    out(&format!(
        "  trajectory {} ({} rows), summary {}, processes {}, log {}",
        r.files.csv.display(),
        r.rows,
        r.files.json.display(),
        r.files.procs.display(),
        r.files.log.display()
    ));
    if r.figures > 0 {
        out(&format!("  figures in {}", r.files.dir.display()));
    }
    for line in r.live.reliability.summary_lines(&r.live.lost_by_topic) {
        out(&format!("  {line}"));
    }
    for line in data_loss_lines(r.failures, r.started_ns) {
        out(&format!("  {line}"));
    }
}

fn print_process_table(rows: &[ProcessReport]) {
    use crate::print_line as out;
    out(&format!(
        "  {:<9} {:>11} {:>12} {:>9} {:>9} {:>8} {:>12}  exit",
        "process", "rate cfg Hz", "achieved Hz", "loops", "overruns", "missed", "worst lat ms"
    ));
    for r in rows {
        out(&format!(
            "  {:<9} {:>11.2} {:>12} {:>9} {:>9} {:>8} {:>12.3}  {}",
            r.name,
            r.configured_rate_hz,
            r.achieved_rate_hz
                .map_or_else(|| "-".to_string(), |v| format!("{v:.2}")),
            r.loops,
            r.overruns,
            r.missed_samples,
            r.worst_latency_ns as f64 / NS_PER_MS,
            r.exit
        ));
    }
}

/// One line per file that could not be written completely: what, since
/// when (UTC and seconds after the command started), why, how much.
pub fn data_loss_lines(failures: &[WriteFailure], started_ns: u64) -> Vec<String> {
    let mut out = Vec::new();
    if failures.is_empty() {
        return out;
    }
    out.push(format!(
        "data incomplete: {} file(s) could not be written completely",
        failures.len()
    ));
    for f in failures {
        out.push(format!("  {}", failure_text(f, started_ns)));
    }
    out
}

/// `"flight.mcap: not written since 20261217T221503Z (5.512 s after the
/// start): No space left on device (os error 28); 1234 items lost"`.
pub fn failure_text(f: &WriteFailure, started_ns: u64) -> String {
    format!(
        "{}: not written since {} ({:.3} s after the start): {}; {} item(s) lost",
        f.file,
        f.since_utc,
        f.since_mono_ns.saturating_sub(started_ns) as f64 / NS_PER_S,
        if f.error.is_empty() {
            "write failed"
        } else {
            &f.error
        },
        f.items_lost
    )
}

#[cfg(test)]
mod tests {
    use super::Phases;

    #[test]
    fn phases_split_the_command_at_the_launchers_stamps() {
        let ms = 1_000_000;
        let p = Phases::of(
            1_000 * ms,
            1_200 * ms,
            Some(1_260 * ms),
            Some(2_300 * ms),
            Some(2_340 * ms),
            2_350 * ms,
        )
        .expect("both flight stamps given");
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(close(p.check_s, 0.2), "{p:?}");
        assert!(close(p.start_s, 0.06), "{p:?}");
        assert!(close(p.flight_s, 1.04), "{p:?}");
        assert!(close(p.stop_s, 0.04), "{p:?}");
        assert!(close(p.files_s, 0.01), "{p:?}");
        // The phases add up to the whole command.
        let sum = p.check_s + p.start_s + p.flight_s + p.stop_s + p.files_s;
        assert!(close(sum, 1.35), "{sum}");
    }

    #[test]
    fn no_phases_without_a_flight() {
        assert_eq!(Phases::of(0, 10, None, None, Some(20), 30), None);
        assert_eq!(Phases::of(0, 10, Some(15), None, Some(20), 30), None);
        // No stop stamp: the stop is counted as zero, the rest as files.
        let p = Phases::of(0, 10, Some(15), Some(25), None, 40).expect("stamps");
        assert_eq!(p.stop_s, 0.0);
        assert!((p.files_s - 15e-9).abs() < 1e-15, "{p:?}");
    }
}
