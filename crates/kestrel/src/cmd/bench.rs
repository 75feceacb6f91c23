//! `kestrel bench [--config config/sitl.toml] [--duration-s S] [--warmup-s S]
//! [--wait event,poll,sleep_spin] [--rt off|on|both] [--cpus 0,1] [--priority P]
//! [--imu-rate-hz R] [--camera-rate-hz R] [--no-baselines] [--json FILE] [--out DIR]`:
//! latency benchmark of the running stack (issue 5).
//!
//! For each run (wait strategy × RT choice, [`kestrel_bench::BenchPlan::runs`])
//! the real four processes fly the configuration in realtime mode with the
//! sim io backend through the `kestrel fly` launcher
//! ([`crate::cmd::fly::run`] with its hidden `--bench-dir`): the
//! configuration is rewritten to `OUT/<run>/config.toml` (timing realtime,
//! the run's wait strategy, rates, duration = warm-up + duration, a private
//! bus instance, `[processes.*]` RT settings from `--priority`/`--cpus` when
//! RT is on, none when off), each process records its hops and loop timing
//! ([`crate::driver::bench_hooks`]) into `OUT/<run>/hist/` (`.hlog` per
//! histogram, `loop.<process>.json`, `rt.<process>.json`), and the flight
//! files go to `OUT/<run>/flight/`. After each event run its same-load
//! baseline ([`kestrel_bench::loaded`], `OUT/<run>.loaded/`): the launcher
//! flies the configuration once more without io and attitude (hidden
//! `--bench-without-io-attitude`) while a raw iceoryx2 ping-pong stands in
//! for them on their topics — io's stand-in in a thread here (plant truths
//! for vision and guidance, IMU samples), attitude's in a `__bench-peer`
//! process — and the bench ends that flight when the ping-pong is done.
//! Then the transport baselines (raw
//! iceoryx2, UDS, UDP; [`kestrel_bench::run_baselines`], peer = this
//! executable's hidden `__bench-peer`) run in the same invocation, their
//! histograms go to `OUT/baselines/*.hlog`. The terminal table and ratio /
//! goal lines are printed, `OUT/bench.json` (and `--json FILE`) is written
//! with schema `kestrel.bench.v1` (keys: [`kestrel_bench::report`]) and the
//! percentile plots `OUT/latency_<run>.{svg,png}`.

use crate::UsageError;
use crate::driver::bench_hooks;
use crate::process::{TimingArg, load_config};
use anyhow::Context;
use kestrel_bench::{
    BenchPlan, BenchReport, HistogramSet, PeerCommand, RtChoice, RtInfo, RunReport, RunSpec,
};
use kestrel_bus::WaitStrategy;
use std::path::{Path, PathBuf};

/// `--wait` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitArg {
    /// Block on iceoryx2 events.
    Event,
    /// Busy-poll the queues.
    Poll,
    /// Sleep, then spin `stack.spin_us` before the expected sample.
    #[value(name = "sleep_spin", alias = "sleep-spin")]
    SleepSpin,
}

/// `--rt` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RtArg {
    /// Default scheduler, no pinning.
    Off,
    /// SCHED_FIFO at `--priority`, pinned to `--cpus`, mlockall (where permitted).
    On,
    /// Every run without, then with RT.
    Both,
}

/// Arguments of `kestrel bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Stack configuration file (TOML).
    #[arg(long, value_name = "FILE", default_value = "config/sitl.toml")]
    pub config: PathBuf,
    /// Measured duration of each run and each baseline, s (after the warm-up).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub duration_s: f64,
    /// Warm-up of each run / baseline that is not recorded, s.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub warmup_s: f64,
    /// Wait strategies to run, comma separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "event,poll,sleep_spin"
    )]
    pub wait: Vec<WaitArg>,
    /// Real-time settings: off, on or both.
    #[arg(long, value_enum, default_value = "off")]
    pub rt: RtArg,
    /// CPUs to pin io, attitude, guidance, vision to with RT on (comma separated).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub cpus: Vec<usize>,
    /// SCHED_FIFO priority with RT on, 1..=99.
    #[arg(long, value_name = "P", default_value_t = 80)]
    pub priority: u8,
    /// IMU / attitude-loop rate, Hz (default: the configuration's); also the baselines' rate.
    #[arg(long, value_name = "R")]
    pub imu_rate_hz: Option<f64>,
    /// Camera rate, Hz (default: the configuration's).
    #[arg(long, value_name = "R")]
    pub camera_rate_hz: Option<f64>,
    /// Scheduled-spin margin of the sleep_spin runs, µs (`stack.spin_us`);
    /// default: from the timer lateness measured first (2 × p90 + 50 µs, 50..=200).
    #[arg(long, value_name = "US")]
    pub spin_margin_us: Option<u32>,
    /// Hold the kernel's CPU latency request at US µs (`stack.cpu_dma_latency_us`;
    /// 0 = no CPU idle states beyond polling) for the whole bench: the timer
    /// measurement, every run and every baseline. Needs root. Default: the
    /// configuration's `stack.cpu_dma_latency_us` (none).
    #[arg(long, value_name = "US")]
    pub cpu_dma_latency_us: Option<u32>,
    /// Skip the raw-iceoryx2 / UDS / UDP baselines.
    #[arg(long)]
    pub no_baselines: bool,
    /// Also write the JSON report (schema kestrel.bench.v1) to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Output directory (default: `runs/bench-<unix time>`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// The plan of `args` for configuration `cfg`.
fn plan_of(args: &BenchArgs, cfg: &kestrel_config::StackConfig) -> BenchPlan {
    let spin_us = cfg.stack.spin_us;
    BenchPlan {
        duration_s: args.duration_s,
        warmup_s: args.warmup_s,
        imu_rate_hz: args.imu_rate_hz.unwrap_or_else(|| cfg.imu_rate_hz()),
        camera_rate_hz: args.camera_rate_hz.unwrap_or_else(|| cfg.camera_rate_hz()),
        wait_strategies: args
            .wait
            .iter()
            .map(|w| match w {
                WaitArg::Event => WaitStrategy::Event,
                WaitArg::Poll => WaitStrategy::Poll,
                WaitArg::SleepSpin => WaitStrategy::SleepSpin { spin_us },
            })
            .collect(),
        rt: match args.rt {
            RtArg::Off => RtChoice::Off,
            RtArg::On => RtChoice::On,
            RtArg::Both => RtChoice::Both,
        },
        cpus: args.cpus.clone(),
        priority: args.priority,
        baselines: !args.no_baselines,
    }
}

fn table<'a>(t: &'a mut toml::Table, key: &str) -> &'a mut toml::Table {
    let v = t
        .entry(key.to_string())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if !v.is_table() {
        *v = toml::Value::Table(toml::Table::new());
    }
    match v {
        toml::Value::Table(t) => t,
        _ => unreachable!("just made a table"),
    }
}

/// The configuration of one run: `base` with the run's overrides.
fn run_config(
    base: &toml::Table,
    plan: &BenchPlan,
    spec: RunSpec,
    instance: &str,
    extra_s: f64,
) -> anyhow::Result<String> {
    let mut t = base.clone();
    let stack = table(&mut t, "stack");
    stack.insert("timing".into(), "realtime".into());
    stack.insert("instance".into(), instance.into());
    stack.insert(
        "wait_strategy".into(),
        kestrel_bench::wait_key(spec.wait_strategy).into(),
    );
    if let WaitStrategy::SleepSpin { spin_us } = spec.wait_strategy {
        stack.insert("spin_us".into(), i64::from(spin_us).into());
    }
    table(&mut t, "scenario").insert(
        "duration_s".into(),
        (plan.warmup_s + plan.duration_s + extra_s).into(),
    );
    table(&mut t, "imu").insert("rate_hz".into(), plan.imu_rate_hz.into());
    table(&mut t, "camera").insert("rate_hz".into(), plan.camera_rate_hz.into());
    let procs = table(&mut t, "processes");
    for (i, role) in ["io", "attitude", "guidance", "vision"].iter().enumerate() {
        let s = plan.rt_settings(spec.rt, i);
        let sec = table(procs, role);
        sec.remove("rt_priority");
        sec.remove("cpu");
        if let Some(p) = s.rt_priority {
            sec.insert("rt_priority".into(), i64::from(p).into());
        }
        if let Some(c) = s.cpu {
            sec.insert("cpu".into(), i64::try_from(c).unwrap_or(i64::MAX).into());
        }
        sec.insert("mlockall".into(), s.mlockall.into());
    }
    Ok(toml::to_string(&t)?)
}

/// Warm-up of a same-load baseline beyond the plan's, s: covers the start of
/// vision and guidance (spawned by the launcher while io's stand-in already
/// publishes truths) so the measured window lies inside their running window.
const LOADED_EXTRA_S: f64 = 2.0;
/// Truths published after the measured window, ns: the other processes
/// demonstrably run past it (poses are captured 30 ms before they appear).
const LOADED_TAIL_NS: u64 = 200_000_000;
/// Flight duration beyond the baseline's, s: the launcher ends the flight
/// when the bench says so, this is only the fall-back end.
const LOADED_SLACK_S: f64 = 3.0;
/// Bus node name of io's stand-in.
const LOADED_NODE: &str = "bench_io";

/// The vehicle hovering level at the configured setpoint (yaw ψd, hover
/// thrust m g on four equal rotors), armed: what io's stand-in publishes.
fn hover_truth(cfg: &kestrel_config::StackConfig) -> kestrel_bus::msg::PlantTruth {
    let sp = cfg.setpoint_m();
    let half = 0.5 * cfg.guidance.yaw_deg.to_radians();
    let thrust = cfg.vehicle.mass_kg * cfg.vehicle.gravity_mps2;
    kestrel_bus::msg::PlantTruth {
        position_m: [sp.x, sp.y, sp.z],
        quaternion_wxyz: [half.cos(), 0.0, 0.0, half.sin()],
        applied_thrust_n: thrust,
        rotor_thrust_n: [thrust / 4.0; 4],
        armed: 1,
        ..kestrel_bus::msg::PlantTruth::default()
    }
}

/// The IMU sample of [`hover_truth`]: attitude, zero rates, specific force
/// −g e3 in the body frame.
fn hover_imu(truth: &kestrel_bus::msg::PlantTruth, g: f64) -> kestrel_bus::msg::ImuSample {
    use kestrel_bus::msg::imu_fields;
    kestrel_bus::msg::ImuSample {
        quaternion_wxyz: truth.quaternion_wxyz,
        specific_force_mps2: [0.0, 0.0, -g],
        fields_updated: imu_fields::ATTITUDE | imu_fields::GYRO | imu_fields::ACCEL,
        ..kestrel_bus::msg::ImuSample::default()
    }
}

/// What a same-load baseline run produced.
struct Loaded {
    result: kestrel_bench::LoadedResult,
    /// The report's entry.
    entry: kestrel_bench::LoadedBaseline,
}

/// The same-load baseline of run `spec` (see [`kestrel_bench::loaded`]):
/// the launcher flies the run's configuration once more (into
/// `OUT/<run>.loaded/`) with everything but io and attitude
/// (`--bench-without-io-attitude`), while a raw iceoryx2 ping-pong with the
/// stack's message sizes, rates and wait (`BaselineWait::for_strategy`)
/// stands in for them on their topics: io's stand-in in a thread of this
/// process, publishing the plant truths vision and guidance need, and
/// attitude's in a peer process. The bench ends the flight when the
/// ping-pong is done. Whether its measured window lay inside the other
/// processes' running window comes from the flight log (first and last
/// pose and attitude setpoint).
fn run_loaded(
    out: &Path,
    base: &toml::Table,
    plan: &BenchPlan,
    spec: RunSpec,
    index: usize,
    peer: &PeerCommand,
) -> anyhow::Result<Loaded> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let key = format!("{}.loaded", spec.key());
    let extra_s = LOADED_EXTRA_S + LOADED_TAIL_NS as f64 * 1e-9 + LOADED_SLACK_S;
    let (dir, cfg_path) = write_run_config(out, &key, base, plan, spec, index, extra_s)?;
    let cfg = load_config(&cfg_path, None, Some(TimingArg::Realtime), None)?;
    let truth = hover_truth(&cfg);
    let lcfg = kestrel_bench::LoadedConfig {
        wait: kestrel_bench::BaselineWait::for_strategy(spec.wait_strategy),
        bus: crate::process::bus_options(&cfg, LOADED_NODE),
        plant_period_ns: cfg.step_ns(),
        imu_period_ticks: cfg.imu_period_ticks().max(1),
        samples: plan.samples(),
        warmup: ((plan.warmup_s + LOADED_EXTRA_S) * plan.imu_rate_hz).round() as u64,
        tail_ns: LOADED_TAIL_NS,
        receipt_guard_ns: crate::driver::realtime::RECEIPT_GUARD_NS,
        truth,
        imu: hover_imu(&truth, cfg.vehicle.gravity_mps2),
        parent_rt: plan.rt_settings(spec.rt, 0),
        peer_rt: plan.rt_settings(spec.rt, 1),
        peer: peer.clone(),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let abort = AtomicBool::new(false);
    let (r, flown) = std::thread::scope(|sc| {
        let h = sc.spawn(|| {
            // Done, failed or panicked: the launcher ends the flight.
            let _end = SetOnDrop(&stop);
            kestrel_bench::run_loaded_baseline(&lcfg, &abort)
        });
        let flown = fly_in(&dir, &key, &cfg_path, plan, true, Some(stop.clone()));
        abort.store(true, Ordering::Relaxed);
        let r = h
            .join()
            .map_err(|_| anyhow::anyhow!("the same-load baseline's thread panicked"));
        (r, flown)
    });
    flown.with_context(|| format!("the flight of {key}"))?;
    let result = r?.context("same-load baseline")?;
    let flight = dir.join("flight");
    let processes = flown_processes(&flight)?;
    let log = kestrel_recorder::read_mcap_log(flight.join("flight.mcap"))
        .with_context(|| format!("cannot read the flight log of {key}"))?;
    let mut logged = std::collections::BTreeMap::<String, u64>::new();
    let mut span = std::collections::BTreeMap::<&str, (u64, u64)>::new();
    for m in &log.messages {
        *logged
            .entry(m.topic.trim_start_matches('/').to_string())
            .or_default() += 1;
        for t in ["/pose", "/attitude_setpoint"] {
            if m.topic == t {
                let e = span.entry(t).or_insert((m.log_time_ns, m.log_time_ns));
                e.0 = e.0.min(m.log_time_ns);
                e.1 = e.1.max(m.log_time_ns);
            }
        }
    }
    let covered = match result.window_ns {
        Some((a, b)) => ["/pose", "/attitude_setpoint"]
            .iter()
            .all(|t| span.get(t).is_some_and(|s| s.0 <= a && s.1 >= b)),
        None => false,
    };
    if !covered {
        eprintln!(
            "kestrel bench: run {key}: the same-load baseline's measured window was not entirely inside vision's and guidance's output (poses and setpoints logged before and after it)"
        );
    }
    let entry = kestrel_bench::LoadedBaseline {
        baseline: kestrel_bench::BaselineReport::from(&result.baseline),
        inside_flight: covered,
        reply_bytes: kestrel_bench::REPLY_BYTES,
        processes,
        logged,
        loops: kestrel_bench::read_loop_counters(&dir.join("hist"))?,
    };
    Ok(Loaded { result, entry })
}

/// Sets its flag when dropped.
struct SetOnDrop<'a>(&'a std::sync::atomic::AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// The processes of a flight (names from its `processes.json`).
fn flown_processes(flight: &Path) -> anyhow::Result<Vec<String>> {
    let path = flight.join("processes.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("cannot parse {}", path.display()))?;
    Ok(v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| p["name"].as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default())
}

/// Run one stack run; returns its report and histograms.
fn run_stack(
    out: &Path,
    base: &toml::Table,
    plan: &BenchPlan,
    spec: RunSpec,
    index: usize,
) -> anyhow::Result<(RunReport, HistogramSet)> {
    run_stack_in(out, &spec.key(), base, plan, spec, index)
}

/// Write run `spec`'s configuration (flying `extra_s` s longer) to
/// `OUT/<key>/config.toml` and validate it; returns the run directory and
/// the file.
fn write_run_config(
    out: &Path,
    key: &str,
    base: &toml::Table,
    plan: &BenchPlan,
    spec: RunSpec,
    index: usize,
    extra_s: f64,
) -> anyhow::Result<(PathBuf, PathBuf)> {
    let dir = out.join(key);
    let hist = dir.join("hist");
    std::fs::create_dir_all(&hist).with_context(|| format!("cannot create {}", hist.display()))?;
    let instance = format!("kbench-{}-{index}", std::process::id());
    let cfg_path = dir.join("config.toml");
    std::fs::write(&cfg_path, run_config(base, plan, spec, &instance, extra_s)?)
        .with_context(|| format!("cannot write {}", cfg_path.display()))?;
    // Validate before starting anything (a bad rate is a configuration error).
    load_config(&cfg_path, None, Some(TimingArg::Realtime), None)?;
    Ok((dir, cfg_path))
}

/// Fly `cfg_path` through the launcher into `dir/flight/`, the processes
/// recording into `dir/hist/`; `without_io_attitude`: the same-load
/// baseline's flight, ended by `stop`.
fn fly_in(
    dir: &Path,
    key: &str,
    cfg_path: &Path,
    plan: &BenchPlan,
    without_io_attitude: bool,
    stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
) -> anyhow::Result<()> {
    let hist = dir.join("hist");
    let flight = dir.join("flight");
    let mut argv: Vec<std::ffi::OsString> = vec![
        "fly".into(),
        "--config".into(),
        cfg_path.as_os_str().to_owned(),
        "--out".into(),
        flight.into_os_string(),
        "--no-plot".into(),
        "--bench-dir".into(),
        hist.into_os_string(),
        "--bench-warmup-s".into(),
        format!("{:?}", plan.warmup_s).into(),
    ];
    if without_io_attitude {
        argv.push("--bench-without-io-attitude".into());
    }
    let mut fly_args = {
        use clap::{Args, FromArgMatches};
        let m = crate::cmd::fly::FlyArgs::augment_args(clap::Command::new("fly"))
            .try_get_matches_from(argv)
            .context("internal: cannot build the fly arguments")?;
        crate::cmd::fly::FlyArgs::from_arg_matches(&m)?
    };
    fly_args.bench_stop = stop;
    eprintln!(
        "kestrel bench: run {key} ({} s + {} s warm-up)",
        plan.duration_s, plan.warmup_s
    );
    crate::cmd::fly::run(&fly_args).with_context(|| format!("bench run {key}"))?;
    Ok(())
}

/// [`run_stack`] into `OUT/<key>/`.
fn run_stack_in(
    out: &Path,
    key: &str,
    base: &toml::Table,
    plan: &BenchPlan,
    spec: RunSpec,
    index: usize,
) -> anyhow::Result<(RunReport, HistogramSet)> {
    let (dir, cfg_path) = write_run_config(out, key, base, plan, spec, index, 0.0)?;
    fly_in(&dir, key, &cfg_path, plan, false, None)?;
    let hist = dir.join("hist");
    let set = HistogramSet::read_logs(&hist)
        .with_context(|| format!("cannot read the histograms of {}", hist.display()))?;
    let loops = kestrel_bench::read_loop_counters(&hist)?;
    let rts = bench_hooks::read_rt_files(&hist);
    let rt = RtInfo {
        requested: spec.rt,
        applied: spec.rt && rts.len() == 4 && rts.values().all(|r| r.applied),
        detail: rts
            .iter()
            .map(|(p, r)| format!("{p}: {}", r.detail))
            .collect::<Vec<_>>()
            .join("; "),
    };
    let mut report = RunReport::new(spec, rt, &set, loops);
    match kestrel_bench::StageBreakdown::from_dir(&hist)
        .with_context(|| format!("cannot read the stage logs of {}", hist.display()))?
    {
        Some(stages) => {
            stages.histograms.write_logs(&hist)?;
            report = report.with_stages(&stages);
        }
        None => eprintln!(
            "kestrel bench: run {key}: no stage logs from io and attitude (no stage breakdown)"
        ),
    }
    Ok((report, set))
}

/// Run `kestrel bench`.
///
/// # Errors
/// Bad options or configuration (exit code 2), a failed run or baseline.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let cfg = load_config(&args.config, None, Some(TimingArg::Realtime), None)?;
    let mut plan = plan_of(args, &cfg);
    plan.validate().map_err(|e| UsageError(e.to_string()))?;
    if let Some(m) = args.spin_margin_us
        && !(1..=1_000_000).contains(&m)
    {
        return Err(UsageError(format!(
            "--spin-margin-us = {m}: must be 1..=1000000 µs (the scheduled spin's margin)"
        ))
        .into());
    }
    if let Some(us) = args.cpu_dma_latency_us
        && us > kestrel_rt::CPU_LATENCY_MAX_US
    {
        return Err(UsageError(format!(
            "--cpu-dma-latency-us = {us}: must be 0..={} µs (0 = no idle states beyond polling)",
            kestrel_rt::CPU_LATENCY_MAX_US
        ))
        .into());
    }
    // The CPU latency request, held for everything measured below (the
    // flights hold their own copy from their configuration too).
    let latency_us = args.cpu_dma_latency_us.or(cfg.stack.cpu_dma_latency_us);
    let (_cpu_latency, cpu_latency_detail) = match latency_us {
        None => (None, None),
        Some(us) => {
            let (held, detail) = kestrel_rt::CpuLatencyRequest::try_hold(us);
            if held.is_none() {
                eprintln!("kestrel bench: warning: cpu latency request {detail}");
            }
            (held, Some(detail))
        }
    };
    // Timer lateness first (nothing of the bench runs yet), at the IMU period.
    let period_ns = (1e9 / plan.imu_rate_hz).round() as u64;
    let samples = ((plan.duration_s.min(3.0)) * plan.imu_rate_hz)
        .round()
        .max(100.0) as u64;
    eprintln!(
        "kestrel bench: timer lateness ({samples} sleeps of {} µs)",
        period_ns / 1_000
    );
    let lateness = kestrel_bench::timer::measure_timer_lateness(period_ns, samples)?;
    // With RT runs, the same on a SCHED_FIFO thread at their priority: the
    // machine's own wake-up lateness for a real-time thread, the floor under
    // the RT runs' tails (on a VM: the hypervisor's).
    let lateness_rt = if plan.runs().iter().any(|r| r.rt) {
        eprintln!(
            "kestrel bench: timer lateness under SCHED_FIFO {} ({samples} sleeps of {} µs)",
            plan.priority,
            period_ns / 1_000
        );
        Some(kestrel_bench::timer::measure_timer_lateness_with(
            period_ns,
            samples,
            kestrel_bench::timer::TimerScheduling::Fifo(plan.priority),
        )?)
    } else {
        None
    };
    let (margin, rule) = match args.spin_margin_us {
        Some(m) => (m, "--spin-margin-us".to_string()),
        None => (
            kestrel_bench::timer::margin_us(&lateness.summary()),
            format!(
                "2 x measured p90 + 50 µs, clamped to {}..={} µs",
                kestrel_bench::timer::MARGIN_MIN_US,
                kestrel_bench::timer::MARGIN_MAX_US
            ),
        ),
    };
    for w in &mut plan.wait_strategies {
        if let WaitStrategy::SleepSpin { spin_us } = w {
            *spin_us = margin;
        }
    }
    let timer = kestrel_bench::timer::TimerReport {
        period_ns,
        timer_slack_ns: kestrel_bench::timer::TIMER_SLACK_NS,
        lateness: lateness.summary(),
        spin_margin_us: margin,
        margin_rule: rule,
        lateness_rt: lateness_rt.as_ref().map(|m| m.histogram.summary()),
        rt_detail: lateness_rt.as_ref().map(|m| m.detail.clone()),
        cpu_dma_latency: cpu_latency_detail,
    };
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read {}", args.config.display()))?;
    let mut base: toml::Table =
        toml::from_str(&text).with_context(|| format!("cannot parse {}", args.config.display()))?;
    if let Some(us) = args.cpu_dma_latency_us {
        table(&mut base, "stack").insert("cpu_dma_latency_us".into(), i64::from(us).into());
    }
    let out = match &args.out {
        Some(d) => d.clone(),
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            PathBuf::from("runs").join(format!("bench-{secs}"))
        }
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let out = out
        .canonicalize()
        .with_context(|| format!("cannot resolve {}", out.display()))?;
    let exe = std::env::current_exe().context("cannot find the kestrel executable")?;

    let peer = PeerCommand {
        program: exe,
        args: vec!["__bench-peer".into()],
    };
    let mut runs = Vec::new();
    let mut sets = Vec::new();
    let mut loaded = Vec::new();
    let specs = plan.runs();
    for (i, spec) in specs.iter().copied().enumerate() {
        let (r, set) = run_stack(&out, &base, &plan, spec, i)?;
        runs.push(r);
        sets.push((spec, set));
        if plan.baselines && spec.wait_strategy == WaitStrategy::Event {
            eprintln!(
                "kestrel bench: same-load baseline of run {} (a raw iceoryx2 ping-pong in place of io and attitude; vision, guidance and the recorder as usual)",
                spec.key()
            );
            let l = run_loaded(&out, &base, &plan, spec, specs.len() + i, &peer)?;
            let dir = out.join(format!("{}.loaded", spec.key())).join("baseline");
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            l.result.baseline.one_hop.write_log_file(&dir)?;
            l.result.baseline.two_hop.write_log_file(&dir)?;
            loaded.push((spec.key(), l.entry));
        }
    }
    let show = std::io::IsTerminal::is_terminal(&std::io::stderr());
    if plan.baselines {
        eprintln!("kestrel bench: baselines (raw iceoryx2, UDS, UDP)");
    }
    let baselines = kestrel_bench::run_baselines(&plan, &peer, show)?;
    let bdir = out.join("baselines");
    if !baselines.is_empty() {
        std::fs::create_dir_all(&bdir)
            .with_context(|| format!("cannot create {}", bdir.display()))?;
        for b in &baselines {
            b.one_hop.write_log_file(&bdir)?;
            b.two_hop.write_log_file(&bdir)?;
        }
    }
    let mut report = BenchReport::new(plan, runs, &baselines);
    for (key, l) in loaded {
        report.add_loaded_baseline(&key, l);
    }
    report.set_timer(timer);
    lateness.write_log_file(&out)?;
    if let Some(m) = &lateness_rt {
        m.histogram.write_log_file(&out)?;
    }
    print!("{}", report.to_terminal());
    let json = out.join("bench.json");
    report
        .write_json(&json)
        .with_context(|| format!("cannot write {}", json.display()))?;
    if let Some(j) = &args.json {
        report
            .write_json(j)
            .with_context(|| format!("cannot write {}", j.display()))?;
    }
    let refs: Vec<(RunSpec, &HistogramSet)> = sets.iter().map(|(s, h)| (*s, h)).collect();
    let plots = kestrel_bench::write_plots(&refs, &baselines, &out)?;
    println!(
        "kestrel bench: report {}{}, {} plot files and the .hlog histograms in {}",
        json.display(),
        args.json
            .as_ref()
            .map_or_else(String::new, |j| format!(" and {}", j.display())),
        plots.len(),
        out.display()
    );
    Ok(())
}

/// The hidden `kestrel __bench-peer ...`: the baselines' peer process.
///
/// # Errors
/// Bad arguments or a broken link.
pub fn peer(args: &[String]) -> anyhow::Result<()> {
    kestrel_bench::peer_main(args)?;
    Ok(())
}
