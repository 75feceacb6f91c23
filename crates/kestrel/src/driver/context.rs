//! What a process holds while it runs a node: its configuration, bus,
//! shutdown and supervisor flags, systemd notifier, status reporter and the
//! bench hooks ([`Ctx`], set up by [`open`]), and how a node is put under a
//! driver with the standard observers ([`with_driver`], [`drive`]).

use super::observe::{BenchObserver, StatusObserver, SystemdObserver};
use super::ports::BusPorts;
use super::status::StatusReporter;
use super::{Both, Env};
use crate::driver::bench_hooks;
use crate::process::{ProcessArgs, Role, load_config};
use anyhow::Context;
use kestrel_bus::{Bus, BusOptions, WaitStrategy};
use kestrel_config::{StackConfig, Timing, WaitStrategySetting};
use kestrel_nodes::graph::{Node, NodeDecl};
use kestrel_rt::{ShutdownFlag, SupervisorWatch};

/// Whether the bus of this configuration runs in event mode (every process of
/// an instance must agree): real-time flights with `wait_strategy = "event"`,
/// and with `"sleep_spin"`, whose scheduled spins fall back to the event wait
/// for data that misses the spin window (publishers then notify every sample).
pub fn bus_events(cfg: &StackConfig) -> bool {
    cfg.stack.timing == Timing::Realtime
        && matches!(
            cfg.stack.wait_strategy,
            WaitStrategySetting::Event | WaitStrategySetting::SleepSpin
        )
}

/// Bus options of node `node` for this configuration: its instance, its
/// private root directory (`stack.root_dir`, else the bus default
/// `kestrel_bus::default_root_dir(instance)`: every process, the launcher and
/// `kestrel goto` of one instance thus agree) and the event mode.
pub fn bus_options(cfg: &StackConfig, node: &str) -> BusOptions {
    let o = BusOptions::new(cfg.stack.instance.clone(), node).with_events(bus_events(cfg));
    match &cfg.stack.root_dir {
        Some(dir) => o.with_root_dir(dir.clone()),
        None => o,
    }
}

/// The bus wait strategy of the configuration (real-time mode).
pub fn wait_strategy(cfg: &StackConfig) -> WaitStrategy {
    match cfg.stack.wait_strategy {
        WaitStrategySetting::Event => WaitStrategy::Event,
        WaitStrategySetting::Poll => WaitStrategy::Poll,
        WaitStrategySetting::SleepSpin => WaitStrategy::SleepSpin {
            spin_us: cfg.stack.spin_us,
        },
    }
}

/// How long a process keeps its ports after its final status at most, ms:
/// until its launcher signals that the status is recorded
/// ([`kestrel_rt::ReleaseFlag`]; a few ms), or this long (no launcher, or
/// one that is gone).
pub const FINAL_LINGER_MS: u64 = 30;

/// What every process holds: its configuration, bus, shutdown flag, status.
#[derive(Debug)]
pub struct Ctx {
    /// The validated configuration (with command-line overrides).
    pub cfg: StackConfig,
    /// Ports a process keeps until its final linger ends (its launcher has
    /// recorded the final status, see `released`): a publisher's samples
    /// vanish with it, so a message published at exit (guidance's reject
    /// counts) must outlive the final status. Declared before `bus`, so it
    /// is dropped first.
    pub keep_until_released: Vec<Box<dyn std::any::Any>>,
    /// This process's bus.
    pub bus: Bus,
    /// SIGINT/SIGTERM flag (installed after the bus, see [`open`]).
    pub shutdown: ShutdownFlag,
    /// Whether the launcher that started this process died (parent-death signal).
    pub supervisor: SupervisorWatch,
    /// Set when the launcher has recorded this process's final status
    /// ([`kestrel_rt::FINAL_STATUS_RECORDED_SIGNAL`]): it may drop its ports.
    pub released: kestrel_rt::ReleaseFlag,
    /// systemd readiness/watchdog notifications (a no-op outside systemd).
    pub notifier: kestrel_rt::watchdog::Notifier,
    /// Which process this is.
    pub role: Role,
    /// Lockstep (true) or realtime.
    pub lockstep: bool,
    /// Status publisher.
    pub status: StatusReporter,
    /// `kestrel bench` recorder (`--bench-dir`, realtime only), else `None`.
    pub bench: Option<bench_hooks::BenchHooks>,
    /// `[stack] cpu_dma_latency_us`, held by io and attitude in real time for
    /// as long as the process lives (under systemd no launcher holds it; under
    /// `kestrel fly` the launcher holds it too, and the kernel takes the minimum).
    pub cpu_latency: Option<kestrel_rt::CpuLatencyRequest>,
}

impl Ctx {
    /// Plant step, ns.
    pub fn step_ns(&self) -> u64 {
        self.cfg.step_ns()
    }

    /// `true` once SIGINT/SIGTERM arrived (one atomic load). Processes
    /// without a flight role (telemetry, the MAVLink pose ingest) also stop
    /// when the launcher is gone; the flight nodes' drivers land first (see
    /// [`crate::driver::SupervisorLost`]).
    pub fn stopping(&self) -> bool {
        self.shutdown.is_set() || self.supervisor.is_lost()
    }
}

/// Set up a process: parent-death signal, configuration, bus, shutdown flag
/// (installed *after* `Bus::open`, because opening the bus installs
/// iceoryx2's own SIGINT/SIGTERM handler; signal-hook chains to it, so both
/// see the signal), RT settings, status reporter.
///
/// # Errors
/// Configuration, bus or signal-handler errors.
pub fn open(role: Role, args: &ProcessArgs) -> anyhow::Result<Ctx> {
    let notifier = kestrel_rt::watchdog::Notifier::from_env().unwrap_or_else(|e| {
        tracing::warn!(error = %e, "cannot reach systemd's notify socket; not notifying");
        kestrel_rt::watchdog::Notifier::disabled()
    });

    let cfg = load_config(
        &args.config,
        args.instance.as_deref(),
        args.timing,
        args.duration_s,
    )?;
    let bus = Bus::open(&bus_options(&cfg, role.name()))
        .with_context(|| format!("{}: cannot open the bus", role.name()))?;
    let shutdown = ShutdownFlag::install().context("cannot install the SIGINT/SIGTERM handler")?;
    // Before the first status: the launcher signals only a process whose
    // final status it has seen (the signal would otherwise terminate it).
    let released = kestrel_rt::ReleaseFlag::install()
        .context("cannot install the final-status-recorded (SIGUSR1) handler")?;
    // After Bus::open too: iceoryx2 installs signal handlers of its own.
    let supervisor = kestrel_rt::SupervisorWatch::install().unwrap_or_else(|e| {
        tracing::warn!(error = %e, "cannot watch the launcher (parent-death signal)");
        kestrel_rt::SupervisorWatch::none()
    });
    let sec = role.section(&cfg);
    let settings = kestrel_rt::RtSettings {
        rt_priority: sec.rt_priority.map(|p| u8::try_from(p).unwrap_or(u8::MAX)),
        cpu: sec.cpu,
        mlockall: sec.mlockall,
        // Validated by the config loader (-20..=19, not with rt_priority).
        nice: sec.nice,
    };
    let report = kestrel_rt::apply(&settings);
    tracing::info!(process = role.name(), rt = %report, "RT settings");
    let status = StatusReporter::new(&bus, role.id(), role.configured_rate_hz(&cfg))?;
    let lockstep = cfg.stack.timing == Timing::Lockstep;
    let cpu_latency = match cfg.stack.cpu_dma_latency_us {
        Some(us) if !lockstep && matches!(role, Role::Io | Role::Attitude) => {
            let (held, detail) = kestrel_rt::CpuLatencyRequest::try_hold(us);
            if held.is_some() {
                tracing::info!(process = role.name(), us, "cpu latency request held");
            } else {
                tracing::warn!(process = role.name(), %detail, "stack.cpu_dma_latency_us not applied");
            }
            held
        }
        _ => None,
    };
    let bench = match &args.bench_dir {
        Some(dir) if !lockstep => Some(bench_hooks::BenchHooks::new(
            role,
            dir,
            args.bench_warmup_s,
            // Loop rate: vision iterates on every PlantTruth.
            match role {
                Role::Vision => cfg.plant.step_hz,
                _ => role.configured_rate_hz(&cfg),
            },
            &report,
        )?),
        _ => None,
    };
    tracing::info!(
        process = role.name(),
        instance = %cfg.stack.instance,
        timing = if lockstep { "lockstep" } else { "realtime" },
        pid = std::process::id(),
        "started"
    );
    Ok(Ctx {
        cfg,
        keep_until_released: Vec::new(),
        bus,
        shutdown,
        supervisor,
        released,
        notifier,
        role,
        lockstep,
        status,
        bench,
        cpu_latency,
    })
}

/// The observers every process wraps around its driver: status, and the
/// bench hooks when `kestrel bench` asked for them.
pub type Observers<'a> =
    Both<StatusObserver<'a>, Both<Option<BenchObserver<'a>>, SystemdObserver<'a>>>;

/// Split `ctx` into the driver's [`Env`] and the [`Observers`] of a node
/// with declaration `decl`, and run `f` with them.
pub fn with_driver<R>(
    ctx: &mut Ctx,
    decl: &NodeDecl,
    f: impl FnOnce(&Env<'_>, &mut Observers<'_>) -> R,
) -> R {
    let Ctx {
        cfg,
        bus,
        shutdown,
        supervisor,
        status,
        bench,
        notifier,
        ..
    } = ctx;
    let env = Env {
        cfg,
        bus,
        shutdown,
        supervisor,
    };
    let mut obs = Both(
        StatusObserver::new(status, decl.rate_port, cfg.stack.timing == Timing::Realtime),
        Both(
            bench.as_mut().map(|b| BenchObserver::new(b, decl.id)),
            SystemdObserver::new(notifier),
        ),
    );
    f(&env, &mut obs)
}

/// Run an ordinary node (not the tick owner) under the configured driver
/// (lockstep or realtime; a [`kestrel_nodes::graph::Trigger::Wall`] node
/// always realtime) until stopped.
///
/// # Errors
/// Bus errors of the driver.
pub fn drive<N: Node>(ctx: &mut Ctx, node: &mut N, ports: &mut BusPorts) -> anyhow::Result<()> {
    let decl = node.decl();
    let lockstep = ctx.lockstep && decl.trigger != kestrel_nodes::graph::Trigger::Wall;
    with_driver(ctx, &decl, |env, obs| {
        if lockstep {
            crate::driver::lockstep::run(env, node, ports, obs)
        } else {
            crate::driver::realtime::run(env, node, ports, obs)
        }
    })
}
