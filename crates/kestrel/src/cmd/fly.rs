//! `kestrel fly [--config config/sitl.toml] [--duration-s S] [--out DIR]
//! [--instance NAME] [--timing realtime|lockstep] [--no-plot]`: launch the
//! four flight processes, record the flight, stop everything, report.
//!
//! 1. The whole configuration (with the overrides) is validated first: on a
//!    bad config nothing is started and the exit code is 2.
//! 2. The launcher opens the bus (node `launcher`), starts the recorder
//!    thread ([`super::fly_recorder`]: its own node `recorder`, every topic
//!    subscribed with the deepest queue the topic allows), announces itself
//!    on the status topic, then spawns `std::env::current_exe()` four times in
//!    the hidden multi-call form `kestrel process <role> --config F
//!    --instance N --timing T --duration-s S` ([`super::fly_procs`]). Each
//!    child leads its own process group and gets SIGTERM if the launcher dies
//!    (`PR_SET_PDEATHSIG`); their stderr/stdout are collected, prefixed with
//!    `[role]`, into the run folder's `stack.log`.
//! 3. While flying, the recorder drains every topic in batches on its own
//!    timer at low priority, writes every sample to `flight.mcap`
//!    (kestrel-recorder's writer thread) and streams `trajectory.csv`
//!    (appended and flushed) and `summary.json` (rewritten atomically) — the
//!    same association by stamp that `kestrel sim` uses, so the files of a
//!    lockstep flight are byte-identical to `kestrel sim`'s. In lockstep it
//!    acks the newest tick drained on `lockstep_ack/recorder` (io's flow
//!    control). The launcher supervises ([`super::fly_restart`]) and rewrites
//!    `processes.json` every second. A file that cannot be written (a full
//!    disk) is an event on the live line and in `stack.log`/`/event`; the
//!    flight goes on and the exit code is 3 ("data incomplete").
//! 4. A process that exits early is reported (exit status and the last lines
//!    of its log) and the stack is stopped. At the end (io reached the
//!    duration) or on SIGINT/SIGTERM (exit code 130/143 after the clean stop)
//!    the processes are stopped **attitude first**
//!    (it publishes a disarmed command: motors to zero), then io, guidance,
//!    vision: SIGTERM, then SIGKILL to the process group after a grace period.
//!    Dropping the launcher's process table kills whatever is left.
//! 5. Files: `flight.mcap`, `trajectory.csv`, `summary.json`, `stack.log`,
//!    `processes.json` (per process: configured/achieved rate, loops,
//!    overruns, missed samples, worst latency, pid, exit status) and the
//!    figures of kestrel-plot (unless `--no-plot`).

use super::fly_procs::{ProcTable, SharedLog, Spawner, log_line, log_tail, open_log};
use super::fly_recorder::{Live, RecorderOpts, RecorderThread};
use super::fly_report::{
    FinalReport, PROCESSES_PERIOD_NS, Reports, RunFiles, failure_text, print_final,
    write_processes_json,
};
use super::fly_restart::Supervisor;
use crate::Outcome;
use crate::certify::GateInProgress;
use crate::process::{Role, TimingArg, load_config};
use anyhow::{Context, bail};
use kestrel_bus::msg::{Header, PositionSetpoint, ProcessStatus, mode, process_id};
use kestrel_bus::{Bus, Publisher, now_ns};
use kestrel_config::{StackConfig, Timing};
use kestrel_recorder::{
    DataHealth, EventLevel, FlightRecorder, LogEvent, Logged, RESERVE_BYTES, RecorderOptions,
    RecorderStats, Reserve, RunDir,
};
use std::ffi::OsString;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

/// Arguments of `kestrel fly`.
#[derive(Debug, clap::Args)]
pub struct FlyArgs {
    /// Stack configuration file (TOML).
    #[arg(long, value_name = "FILE", default_value = "config/sitl.toml")]
    pub config: PathBuf,
    /// Override scenario.duration_s (simulated seconds of flight).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration_s: Option<f64>,
    /// Run folder (default: a new `runs/<UTC time>-<instance>/`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Override stack.instance (bus instance name; use a unique one per parallel run).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Override stack.timing.
    #[arg(long, value_enum, value_name = "T")]
    pub timing: Option<TimingArg>,
    /// Do not render the figures at the end.
    #[arg(long)]
    pub no_plot: bool,
    /// Also write the lockstep acks (3 per tick) to flight.mcap. Off by
    /// default: they are pure synchronisation, would be ~40 % of a lockstep
    /// log's messages, and the recorder does not even subscribe to them
    /// without this flag (a subscriber slows every hand-over).
    #[arg(long)]
    pub log_acks: bool,
    /// Grace period between SIGTERM and SIGKILL when stopping a process, ms.
    #[arg(long, value_name = "MS", default_value_t = 3000)]
    pub grace_ms: u64,
    /// `kestrel bench`: every process records its hop/loop histograms into
    /// DIR (passed on as `kestrel process ... --bench-dir DIR`).
    #[arg(long, value_name = "DIR", hide = true)]
    pub bench_dir: Option<PathBuf>,
    /// `kestrel bench`: warm-up (s) during which the processes record nothing.
    #[arg(long, value_name = "S", default_value_t = 0.0, hide = true)]
    pub bench_warmup_s: f64,
    /// `kestrel bench`'s same-load baseline: start every process except io
    /// and attitude (a raw ping-pong stands in for them on their topics);
    /// the flight then ends when [`FlyArgs::bench_stop`] is set, at the
    /// duration of the truths published, or on SIGINT/SIGTERM.
    #[arg(long, hide = true)]
    pub bench_without_io_attitude: bool,
    /// `kestrel bench` (in-process only, never a command-line option): the
    /// flight ends, as if at its duration, once this is set.
    #[arg(skip)]
    pub bench_stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// Fly a config that `kestrel certify` finds unstable as deployed (for experiments).
    #[arg(long)]
    pub allow_unstable: bool,
    /// Start the external simulator of an `[io] backend = "px4_sim"` flight
    /// with `sh -c CMD` before the stack (output appended to `sim.log` in the
    /// run folder) and stop it (SIGTERM to its process group, SIGKILL after
    /// --grace-ms) when the flight ends, e.g.
    /// `--sim-command '../shared/sim/jmavsim/run.sh --lockstep 4560'`.
    #[arg(long, value_name = "CMD")]
    pub sim_command: Option<String>,
}

/// Progress line period on a terminal, ns.
const PROGRESS_PERIOD_TTY_NS: u64 = 200_000_000;
/// Progress line period when stdout is not a terminal, ns.
const PROGRESS_PERIOD_PLAIN_NS: u64 = 2_000_000_000;
/// A real-time flight whose vehicle is not released (no armed command)
/// within this time after the start is a failure, ns.
pub const RELEASE_TIMEOUT_NS: u64 = 120_000_000_000;
/// Period of the launcher's supervision loop (process exits, restarts,
/// progress, announcements); the recorder drains on its own timer.
const SUPERVISE_PERIOD: Duration = Duration::from_millis(5);
/// ns per ms.
const NS_PER_MS: u64 = 1_000_000;

/// Run `kestrel fly`.
///
/// # Errors
/// A configuration error or a refusal of the stability gate (exit 2), a
/// process that failed, or IO errors at the start (exit 1). A flight that
/// completed but could not write all its data is
/// [`Outcome::DataIncomplete`]; one stopped by a signal is
/// [`Outcome::Interrupted`].
pub fn run(args: &FlyArgs) -> anyhow::Result<Outcome> {
    let command_started = now_ns();
    let (cfg, config_path, gate) = validate(args)?;
    let mut flight = Flight::start(args, cfg, config_path, gate)?;
    flight.command_started = command_started;
    let mut end = flight.supervise()?;
    flight.stop();
    end.stopped_wall = Some(now_ns());
    flight.report(&end)
}

/// 1. Validate everything (configuration, overrides, the stability gate)
///    before starting anything. A lockstep flight only takes the gate's
///    launch decision here (the loop as deployed is stable, or
///    `--allow-unstable`); the proof's ε* is searched on a thread while the
///    processes start, and the flight's first tick waits for it
///    ([`Flight::start`]): the same verdict and line, ~0.1 s less of the
///    whole command.
fn validate(args: &FlyArgs) -> anyhow::Result<(StackConfig, PathBuf, Option<GateInProgress>)> {
    let cfg = load_config(
        &args.config,
        args.instance.as_deref(),
        args.timing,
        args.duration_s,
    )?;
    if args.sim_command.is_some() && cfg.io.backend != kestrel_config::IoBackendKind::PxSim {
        return Err(crate::UsageError(format!(
            "--sim-command starts an external simulator, which only io.backend = \"px4_sim\" flies (this config's backend is {:?}): drop --sim-command or use a px4_sim config such as config/jmavsim.toml",
            cfg.io.backend
        ))
        .into());
    }
    // The stability check (`kestrel certify`) decides before anything starts.
    let gate = if cfg.stack.timing == Timing::Lockstep {
        Some(crate::certify::gate_begin(&cfg, args.allow_unstable)?)
    } else {
        crate::certify::gate(&cfg, args.allow_unstable)?;
        None
    };
    let config_path = args
        .config
        .canonicalize()
        .with_context(|| format!("cannot resolve {}", args.config.display()))?;
    Ok((cfg, config_path, gate))
}

/// Recover the flight log of a previous flight that was killed before it
/// finished `flight.mcap`, if the run folder `dir` holds one, into
/// `<dir>/flight.recovered.mcap`. Returns what it did, for the log.
///
/// Call site for `kestrel_recorder::recover(path)` (helper "recorder");
/// until that is merged this uses the crate's existing `recover_mcap`.
pub fn recover_previous_flight(dir: &Path) -> Option<String> {
    let src = dir.join("flight.mcap");
    if !src.is_file() {
        return None;
    }
    let dst = dir.join("flight.recovered.mcap");
    Some(match kestrel_recorder::recover_mcap(&src, &dst) {
        Ok((_, true)) => {
            let _ = std::fs::remove_file(&dst);
            format!("previous {} is complete: nothing to recover", src.display())
        }
        Ok((n, false)) => format!(
            "recovered {n} messages of the unfinished {} into {}",
            src.display(),
            dst.display()
        ),
        Err(e) => format!("cannot recover {}: {e}", src.display()),
    })
}

/// How the flight loop ended.
#[derive(Debug, Default)]
struct FlightEnd {
    failure: Option<String>,
    signal: Option<i32>,
    release_wall: Option<u64>,
    end_wall: Option<u64>,
    /// When every process had exited (monotonic ns).
    stopped_wall: Option<u64>,
}

/// A running flight: the launcher's side of it.
struct Flight {
    cfg: StackConfig,
    lockstep: bool,
    grace_ms: u64,
    no_plot: bool,
    log_acks: bool,
    run_dir: RunDir,
    log: SharedLog,
    health: DataHealth,
    shutdown: kestrel_rt::ShutdownFlag,
    events_tx: mpsc::Sender<Vec<Logged>>,
    writer: Option<WriterHandle>,
    /// Room for the small files once the disk is full (removed at the end).
    _reserve: Reserve,
    recorder: Option<RecorderThread>,
    my_status: Publisher<ProcessStatus>,
    resend: Publisher<PositionSetpoint>,
    spawner: Spawner,
    table: ProcTable,
    supervisor: Supervisor,
    reports: Reports,
    /// When the launch began, after the checks (monotonic ns).
    started: u64,
    /// When the command began, before the checks (monotonic ns).
    command_started: u64,
    /// The launcher's bus node (dropped after its ports).
    _bus: Bus,
    /// The external simulator of `--sim-command` (stopped after the stack).
    sim: Option<super::fly_sim::SimProcess>,
    /// `--bench-without-io-attitude`.
    without_io_attitude: bool,
    /// [`FlyArgs::bench_stop`].
    bench_stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// `[stack] cpu_dma_latency_us`: the kernel's CPU latency request, held
    /// from before the processes start until the launcher is done.
    _cpu_latency: Option<kestrel_rt::CpuLatencyRequest>,
}

/// Hold `[stack] cpu_dma_latency_us` if set; a refusal is logged and printed
/// (with the fix) and the flight goes on without it, like a refused
/// `rt_priority`.
fn hold_cpu_latency(cfg: &StackConfig, log: &SharedLog) -> Option<kestrel_rt::CpuLatencyRequest> {
    let us = cfg.stack.cpu_dma_latency_us?;
    let (held, detail) = kestrel_rt::CpuLatencyRequest::try_hold(us);
    let line = if held.is_some() {
        format!("cpu latency request: {detail} for the flight (stack.cpu_dma_latency_us)")
    } else {
        format!("warning: stack.cpu_dma_latency_us not applied: {detail}")
    };
    log_line(log, "launcher", &line);
    crate::print_line(&format!("  {line}"));
    held
}

impl Flight {
    /// 2./3. Run folder, log, bus, recorder; then the processes.
    fn start(
        args: &FlyArgs,
        cfg: StackConfig,
        config_path: PathBuf,
        gate: Option<GateInProgress>,
    ) -> anyhow::Result<Self> {
        let started = now_ns();
        let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
        let lockstep = cfg.stack.timing == Timing::Lockstep;
        let recovered = args.out.as_deref().and_then(recover_previous_flight);
        let run_dir = match &args.out {
            Some(d) => RunDir::create_at(d, false)?,
            None => RunDir::create_timestamped("runs", &cfg.stack.instance)?,
        };
        let health = DataHealth::new();
        let log = open_log(&run_dir.stack_log(), health.clone())?;
        if let Some(r) = recovered {
            log_line(&log, "launcher", &r);
        }
        let bus = Bus::open(&crate::process::bus_options(&cfg, "launcher"))
            .context("cannot open the bus")?;
        let (writer, events_tx) = start_writer(&run_dir, &cfg, health.clone())?;
        let reserve = reserve_space(&run_dir, &health);
        let recorder = RecorderThread::start(
            &cfg,
            &run_dir,
            RecorderOpts {
                log_acks: args.log_acks,
                node: "recorder",
            },
            events_tx.clone(),
            health.clone(),
        )?;
        // After every Bus::open: iceoryx2 installs its own handler first (see kestrel-rt).
        let shutdown = kestrel_rt::ShutdownFlag::install()?;
        let sim = match &args.sim_command {
            Some(c) => {
                let sim = super::fly_sim::SimProcess::start(
                    c,
                    &run_dir.path().join("sim.log"),
                    args.grace_ms,
                )?;
                log_line(
                    &log,
                    "launcher",
                    &format!(
                        "--sim-command: started `{c}` (pid {}), output in sim.log",
                        sim.pid()
                    ),
                );
                Some(sim)
            }
            None => None,
        };
        let cpu_latency = hold_cpu_latency(&cfg, &log);
        let spawner = Spawner::new(exe, config_path, &cfg, bench_args(args), log.clone());
        let mut me = Self {
            lockstep,
            grace_ms: args.grace_ms,
            no_plot: args.no_plot,
            log_acks: args.log_acks,
            run_dir,
            log,
            health,
            my_status: bus.publisher()?,
            resend: bus.publisher()?,
            _bus: bus,
            shutdown,
            events_tx,
            writer: Some(writer),
            _reserve: reserve,
            recorder: Some(recorder),
            spawner,
            table: ProcTable::default(),
            supervisor: Supervisor::new(&cfg),
            reports: Reports::default(),
            started,
            command_started: started,
            sim,
            without_io_attitude: args.bench_without_io_attitude,
            bench_stop: args.bench_stop.clone(),
            _cpu_latency: cpu_latency,
            cfg,
        };
        match gate {
            None => {
                me.announce(now_ns(), mode::NORMAL);
                me.spawn_all()?;
            }
            Some(g) => {
                // Lockstep io starts tick 0 only once the launcher has
                // announced itself: after the gate's search.
                me.spawn_all()?;
                g.finish()?;
                me.announce(now_ns(), mode::NORMAL);
            }
        }
        Ok(me)
    }

    /// 3. Start the processes (multi-call form of this very executable).
    fn spawn_all(&mut self) -> anyhow::Result<()> {
        let timing = self.spawner.timing;
        log_line(
            &self.log,
            "launcher",
            &format!(
                "kestrel fly: config {} instance {} timing {timing} duration {} s",
                self.spawner.config.display(),
                self.cfg.stack.instance,
                self.cfg.scenario.duration_s
            ),
        );
        for role in [Role::Vision, Role::Guidance, Role::Attitude, Role::Io] {
            if self.without_io_attitude && matches!(role, Role::Attitude | Role::Io) {
                log_line(
                    &self.log,
                    "launcher",
                    &format!(
                        "--bench-without-io-attitude: {} not started (kestrel bench's same-load baseline stands in for it)",
                        role.name()
                    ),
                );
                continue;
            }
            let p = self.spawner.spawn(role)?;
            self.table.procs.push(p);
        }
        if self.cfg.telemetry.enabled {
            // The MAVLink ground-station link: a fifth process off the control path.
            let p = self.spawner.spawn(Role::Telemetry)?;
            self.table.procs.push(p);
        }
        let pids: Vec<String> = self
            .table
            .procs
            .iter()
            .map(|p| format!("{} {}", p.role.name(), p.pid))
            .collect();
        crate::print_line(&format!(
            "kestrel fly: {} ({timing}), instance {}, run folder {}",
            self.spawner.config.display(),
            self.cfg.stack.instance,
            self.run_dir.path().display()
        ));
        crate::print_line(&format!("  processes (pid): {}", pids.join(", ")));
        Ok(())
    }

    fn announce(&mut self, now: u64, m: u32) {
        let s = ProcessStatus {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            process: process_id::LAUNCHER,
            pid: std::process::id(),
            mode: m,
            ..ProcessStatus::default()
        };
        let _ = self.my_status.publish(&s);
    }

    fn live(&self) -> Option<std::sync::MutexGuard<'_, Live>> {
        self.recorder.as_ref().and_then(|r| r.live.lock().ok())
    }

    /// A launcher event: tallied, in stack.log and in the flight log.
    fn event(&self, now: u64, role: Role, kind: &str, text: String) {
        log_line(&self.log, "launcher", &text);
        let ev = match self.live() {
            Some(mut l) => l.reliability.launcher_event(now, role.id(), kind, text),
            None => return,
        };
        let _ = self.events_tx.send(vec![Logged::Event(ev)]);
    }

    /// 4. Fly: supervise, restart, show progress, until the flight ends,
    ///    a process fails, or a signal arrives.
    fn supervise(&mut self) -> anyhow::Result<FlightEnd> {
        let end_ns = self.cfg.duration_ticks() * self.cfg.step_ns();
        let tty = std::io::stdout().is_terminal();
        let progress_period = if tty {
            PROGRESS_PERIOD_TTY_NS
        } else {
            PROGRESS_PERIOD_PLAIN_NS
        };
        let mut next_progress = now_ns() + progress_period;
        let mut next_announce = now_ns() + crate::process::STATUS_PERIOD_NS;
        let mut next_procs_json = now_ns() + PROCESSES_PERIOD_NS;
        let mut end = FlightEnd::default();
        let mut resend_to: Option<u32> = None;
        loop {
            let now = now_ns();
            let flight_t = self.update_reports(now, end.release_wall, end_ns);
            if end.release_wall.is_none() && flight_t.is_some() {
                end.release_wall = Some(now);
            }
            if let Some(f) = self.check_exits(now, end.release_wall.is_some()) {
                end.failure = Some(f);
                break;
            }
            if let Some(pid) = self.restart_due(now)? {
                resend_to = Some(pid);
            }
            resend_to = self.resend_setpoint(resend_to, now);
            self.report_data_loss();
            if flight_t.is_some_and(|t| t >= end_ns)
                || self
                    .bench_stop
                    .as_ref()
                    .is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed))
            {
                end.end_wall = Some(now);
                break;
            }
            if self.shutdown.is_set() {
                end.signal = Some(self.shutdown.signal().unwrap_or(kestrel_rt::SIGTERM));
                break;
            }
            if !self.lockstep
                && end.release_wall.is_none()
                && now > self.started + RELEASE_TIMEOUT_NS
            {
                end.failure = Some("the vehicle was never released (no armed command)".into());
                break;
            }
            if now >= next_announce {
                self.announce(now, mode::NORMAL);
                next_announce = now + crate::process::STATUS_PERIOD_NS;
            } else {
                // A process that subscribed since (io's start-up wait) gets
                // the launcher's status now, not at the next announcement.
                let _ = self.my_status.deliver_history();
            }
            if now >= next_procs_json {
                self.write_processes_json();
                next_procs_json = now + PROCESSES_PERIOD_NS;
            }
            if now >= next_progress {
                self.print_progress(tty);
                next_progress = now + progress_period;
            }
            std::thread::sleep(SUPERVISE_PERIOD);
        }
        if tty {
            crate::print_line("");
        }
        Ok(end)
    }

    /// Take the newest statuses into the reports (rates only while the
    /// flight is under way); returns the flight time of the newest truth.
    fn update_reports(&mut self, now: u64, release: Option<u64>, end_ns: u64) -> Option<u64> {
        let r = self.recorder.as_ref()?;
        let Ok(l) = r.live.lock() else { return None };
        let flight_t = l.flight_t_ns;
        let in_flight = release.filter(|_| flight_t.is_some_and(|t| t < end_ns));
        self.reports.update(&l.statuses, in_flight, now);
        flight_t
    }

    /// A process that exited: the failure that ends the run, if it does.
    /// Realtime, in flight: only io's death ends the run (it owns the plant
    /// clock); the others' deaths leave the failsafes to act and may be
    /// restarted (`[processes.<name>] restart`). Lockstep, or before the
    /// release: any death ends the run.
    fn check_exits(&mut self, now: u64, released: bool) -> Option<String> {
        let (role, status) = self.table.poll()?;
        let pid = self.table.get(role).map_or(0, |p| p.pid);
        let text = format!("process {} (pid {pid}) exited with {status}", role.name());
        self.event(now, role, "process_exit", text);
        let in_flight = !self.lockstep && released;
        if !in_flight || role == Role::Io {
            let tail = log_tail(&self.log, role.name());
            return Some(format!(
                "process {} (pid {pid}) exited early with {status}; last lines of its log:\n    {}",
                role.name(),
                tail.join("\n    ")
            ));
        }
        if let Some(at) = self.supervisor.on_exit(role, status, now) {
            log_line(
                &self.log,
                "launcher",
                &format!(
                    "restarting {} in {} ms",
                    role.name(),
                    (at - now) / NS_PER_MS
                ),
            );
        }
        None
    }

    /// Restart a process whose restart is due; returns the new guidance's
    /// pid (it is re-sent the operator setpoint).
    fn restart_due(&mut self, now: u64) -> anyhow::Result<Option<u32>> {
        let Some(role) = self.supervisor.due(now) else {
            return Ok(None);
        };
        let p = self.spawner.spawn(role)?;
        let text = format!(
            "restarted {} (pid {}, restart {})",
            role.name(),
            p.pid,
            self.supervisor.restarts(role)
        );
        crate::print_line(&format!("  {text}"));
        self.event(now, role, "process_restart", text);
        let pid = p.pid;
        self.table.replace(p);
        Ok((role == Role::Guidance).then_some(pid))
    }

    /// A restarted guidance picks up the newest applied operator setpoint
    /// (re-sent once it has announced itself, i.e. created its ports).
    fn resend_setpoint(&mut self, to: Option<u32>, now: u64) -> Option<u32> {
        let pid = to?;
        let (ready, last) = match self.live() {
            Some(l) => (
                l.statuses
                    .get(&process_id::GUIDANCE)
                    .is_some_and(|s| s.pid == pid),
                l.last_applied,
            ),
            None => return None,
        };
        if !ready {
            return Some(pid);
        }
        if let Some(sp) = last {
            let req = PositionSetpoint {
                header: Header {
                    stamp_ns: now,
                    ..Header::default()
                },
                ..sp
            };
            if let Err(e) = self.resend.publish(&req) {
                log_line(
                    &self.log,
                    "launcher",
                    &format!("cannot re-send the setpoint: {e}"),
                );
            }
        }
        None
    }

    /// New write failures: a recorder event on the live line, in stack.log
    /// and in the flight log (if that still works). The flight goes on.
    fn report_data_loss(&self) {
        for f in self.health.take_new() {
            let text = format!(
                "recorder: {}; the flight continues",
                failure_text(&f, self.started)
            );
            log_line(&self.log, "launcher", &text);
            crate::print_line(&format!("\n  {text}"));
            let ev = LogEvent {
                stamp_ns: now_ns(),
                level: EventLevel::Error,
                process: process_id::LAUNCHER,
                kind: "data_loss".to_string(),
                text,
            };
            let _ = self.events_tx.send(vec![Logged::Event(ev)]);
        }
    }

    fn print_progress(&self, tty: bool) {
        let Some(l) = self.live() else { return };
        let mut line = progress_line(&l, &self.cfg);
        drop(l);
        if self.health.any() {
            line.push_str("  DATA INCOMPLETE");
        }
        let mut o = std::io::stdout().lock();
        let _ = if tty {
            write!(o, "\r{line}\x1b[K").and_then(|()| o.flush())
        } else {
            writeln!(o, "  {line}")
        };
    }

    fn process_rows(&self) -> Vec<super::fly_report::ProcessReport> {
        let procs: Vec<(Role, u32, String, u32)> = self
            .table
            .procs
            .iter()
            .map(|p| {
                (
                    p.role,
                    p.pid,
                    p.status
                        .map_or_else(|| "unknown".to_string(), |s| s.to_string()),
                    self.supervisor.restarts(p.role),
                )
            })
            .collect();
        self.reports.rows(&procs, &self.cfg)
    }

    fn write_processes_json(&self) {
        let rows = self.process_rows();
        write_processes_json(
            &self.run_dir.path().join("processes.json"),
            &rows,
            &self.health,
        );
    }

    /// 5. Stop: attitude first (motors to zero), then io, guidance, vision,
    ///    each after the previous one exited; in lockstep all at once (the
    ///    simulated plant moves only by io's hand-over: nothing needs the
    ///    order).
    fn stop(&mut self) {
        let recorder = &self.recorder;
        let recorded = |id: u32, pid: u32, since: u64| {
            recorder
                .as_ref()
                .and_then(|r| r.live.lock().ok())
                .and_then(|l| l.statuses.get(&id).copied())
                .is_some_and(|s| {
                    s.pid == pid && s.mode == mode::STOPPING && s.header.stamp_ns >= since
                })
        };
        if self.lockstep {
            self.table
                .stop_all_at_once(self.grace_ms, &self.log, &recorded);
        } else {
            self.table
                .stop_in_order(self.grace_ms, &self.log, &recorded);
        }
        if let Some(sim) = self.sim.as_mut() {
            sim.stop();
            log_line(&self.log, "launcher", "--sim-command: simulator stopped");
        }
        self.announce(now_ns(), mode::STOPPING);
    }

    /// 6./7. Files and the final report.
    fn report(mut self, end: &FlightEnd) -> anyhow::Result<Outcome> {
        let rec = self.recorder.take().context("recorder state lost")?;
        let live_handle = rec.live.clone();
        let rec_end = rec.finish()?;
        // The final statuses (each process publishes one as it stops, after
        // the supervise loop's last look): the table's counters are final.
        if let Ok(l) = live_handle.lock() {
            self.reports.update(&l.statuses, None, now_ns());
        }
        let rows = self.process_rows();
        write_processes_json(
            &self.run_dir.path().join("processes.json"),
            &rows,
            &self.health,
        );
        drop(std::mem::take(&mut self.table)); // reaps, joins the log readers
        // The last events reach the writer before its channel closes.
        self.report_data_loss();
        let (dead_tx, _) = mpsc::channel();
        drop(std::mem::replace(&mut self.events_tx, dead_tx));
        // The figures come from trajectory.csv: render them while the writer
        // finishes (a lockstep flight's log is compressed now).
        let figures = self.render_figures(rec_end.rows);
        let mcap_stats = match self.writer.take().map(std::thread::JoinHandle::join) {
            Some(Ok(st)) => st,
            _ => {
                crate::eprint_line("warning: the flight-log writer thread panicked");
                None
            }
        };
        let live = live_handle
            .lock()
            .map_err(|_| anyhow::anyhow!("recorder state poisoned"))?;
        let failures = self.health.failures();
        let files = RunFiles {
            mcap: self.run_dir.flight_mcap(),
            csv: self.run_dir.trajectory_csv(),
            json: self.run_dir.summary_json(),
            procs: self.run_dir.path().join("processes.json"),
            log: self.run_dir.stack_log(),
            dir: self.run_dir.path().to_path_buf(),
        };
        print_final(&FinalReport {
            summary: &rec_end.summary,
            rows: rec_end.rows,
            procs: &rows,
            live: &live,
            mcap: mcap_stats.as_ref(),
            log_acks: self.log_acks,
            lockstep: self.lockstep,
            files: &files,
            figures,
            total_s: (now_ns() - self.command_started) as f64 * 1e-9,
            phases: super::fly_report::Phases::of(
                self.command_started,
                self.started,
                end.release_wall,
                end.end_wall,
                end.stopped_wall,
                now_ns(),
            ),
            flight_wall_s: match (end.release_wall, end.end_wall) {
                (Some(a), Some(b)) => Some((b - a) as f64 * 1e-9),
                _ => None,
            },
            failures: &failures,
            started_ns: self.started,
        });
        outcome(end, !failures.is_empty())
    }

    fn render_figures(&self, rows: usize) -> usize {
        if self.no_plot || rows == 0 {
            return 0;
        }
        match kestrel_plot::render_run(self.run_dir.path(), None) {
            Ok(f) => f.len(),
            Err(e) => {
                self.health.fail("figures", &e.to_string(), now_ns(), 1);
                crate::eprint_line(&format!("warning: cannot render the figures: {e}"));
                0
            }
        }
    }
}

/// The flight's outcome: a failure is an error (exit 1), a signal an
/// interruption (130/143), missing data "data incomplete" (3).
fn outcome(end: &FlightEnd, data_incomplete: bool) -> anyhow::Result<Outcome> {
    if let Some(f) = &end.failure {
        bail!("{f}");
    }
    if let Some(sig) = end.signal {
        crate::print_line(&format!(
            "  interrupted ({}): stack stopped{}",
            Outcome::signal_name(sig),
            if data_incomplete {
                "; data incomplete"
            } else {
                ""
            }
        ));
        return Ok(Outcome::Interrupted(sig));
    }
    Ok(if data_incomplete {
        Outcome::DataIncomplete
    } else {
        Outcome::Completed
    })
}

/// `--bench-dir DIR --bench-warmup-s S` for the control-path processes.
fn bench_args(args: &FlyArgs) -> Vec<OsString> {
    match &args.bench_dir {
        Some(d) => vec![
            "--bench-dir".into(),
            d.clone().into_os_string(),
            "--bench-warmup-s".into(),
            format!("{:?}", args.bench_warmup_s).into(),
        ],
        None => Vec::new(),
    }
}

/// The flight-log writer thread (its stats; `None` if the log failed).
pub type WriterHandle = std::thread::JoinHandle<Option<RecorderStats>>;

/// Raw (uncompressed) flight-log bytes per plant tick assumed when deciding
/// whether a lockstep log may be compressed at the end: the 30 s paper
/// flight writes 32.5 MB in 30 000 ticks (1.08 kB per tick, every loop at
/// 1 kHz); twice that for margin.
pub const LOCKSTEP_RAW_BYTES_PER_TICK: u64 = 2_200;
/// Largest estimated raw log a lockstep flight writes before compressing it
/// at the end, bytes (≈ 1 min of simulated time at 1 kHz: the 30 s paper
/// flight's estimate is 66 MB); longer flights compress as they go, so the
/// compression after the flight stays short (≈ 0.2 s here) and a long
/// flight never writes hundreds of MB raw.
pub const DEFER_MAX_RAW_BYTES: u64 = 128 * 1024 * 1024;

/// Whether a lockstep flight of `ticks` plant ticks compresses its log at
/// the end ([`kestrel_recorder::RecorderOptions::defer_compression`]): its
/// estimated raw size is at most [`DEFER_MAX_RAW_BYTES`] and the run folder's
/// disk has room for twice that (the raw file and, while compressing, the
/// compressed copy). Compressing during a lockstep flight takes CPU from the
/// flight's four processes (measured: the 30 s paper flight's median 0.81 s
/// → 0.60 s without it); after the flight the CPUs are idle.
pub fn defer_log_compression(cfg: &StackConfig, run_dir: &Path) -> bool {
    if cfg.stack.timing != Timing::Lockstep {
        return false;
    }
    let raw = cfg
        .duration_ticks()
        .saturating_mul(LOCKSTEP_RAW_BYTES_PER_TICK);
    raw <= DEFER_MAX_RAW_BYTES
        && kestrel_recorder::free_bytes(run_dir)
            .is_some_and(|free| free / 2 > raw.saturating_add(kestrel_recorder::RESERVE_BYTES))
}

/// Create flight.mcap (`[recorder] encoding`: protobuf by default) and start
/// its writer thread. Compression: zstd (protobuf + zstd costs < 1 µs of CPU
/// per message and is the smallest); JSON in lockstep: lz4, the cheapest,
/// so the log keeps up with a fast flight. A lockstep flight compresses its
/// log at the end when it fits ([`defer_log_compression`]).
///
/// # Errors
/// The file cannot be created.
pub fn start_writer(
    run_dir: &RunDir,
    cfg: &StackConfig,
    health: DataHealth,
) -> anyhow::Result<(WriterHandle, mpsc::Sender<Vec<Logged>>)> {
    let lockstep = cfg.stack.timing == Timing::Lockstep;
    let mcap = FlightRecorder::create(
        run_dir.flight_mcap(),
        RecorderOptions {
            compression: if lockstep
                && cfg.recorder.encoding == kestrel_config::RecorderEncoding::Json
            {
                kestrel_recorder::Compression::Lz4
            } else {
                kestrel_recorder::Compression::Zstd
            },
            encoding: match cfg.recorder.encoding {
                kestrel_config::RecorderEncoding::Protobuf => kestrel_recorder::Encoding::Protobuf,
                kestrel_config::RecorderEncoding::Json => kestrel_recorder::Encoding::Json,
            },
            defer_compression: defer_log_compression(cfg, run_dir.path()),
            ..RecorderOptions::default()
        },
    )?;
    let (tx, rx) = mpsc::channel();
    Ok((kestrel_recorder::spawn_writer(mcap, rx, health), tx))
}

/// Name of the [`Reserve`] file in the run folder.
pub const RESERVE_FILE: &str = ".reserve";

/// Set space aside in the run folder for the small files, released at the
/// first failed write (see [`Reserve`]).
pub fn reserve_space(run_dir: &RunDir, health: &DataHealth) -> Reserve {
    let r = Reserve::create(&run_dir.path().join(RESERVE_FILE), RESERVE_BYTES);
    health.release_on_failure(&r);
    r
}

/// Where the flight stands, for the progress line.
fn progress_line(live: &Live, cfg: &StackConfig) -> String {
    let t = live.flight_t_ns.map_or(0.0, |t| t as f64 * 1e-9);
    let err = live
        .error_norm()
        .map_or_else(|| "-".to_string(), |e| format!("{e:.3}"));
    let mut s = format!("t {t:7.2}/{:.1} s  |xi| {err} m ", cfg.scenario.duration_s);
    let mut worst = 0u64;
    for r in [Role::Io, Role::Attitude, Role::Guidance, Role::Vision] {
        match live.statuses.get(&r.id()) {
            Some(st) => {
                s.push_str(&format!(" {} {:.0} Hz", r.name(), st.achieved_rate_hz));
                worst = worst.max(st.worst_latency_ns);
            }
            None => s.push_str(&format!(" {} -", r.name())),
        }
    }
    s.push_str(&format!("  worst lat {:.2} ms", worst as f64 * 1e-6));
    s
}
