//! The flight processes (io, attitude, guidance, vision, and the optional
//! telemetry): each is a node of `kestrel_nodes::tasks` + a driver of
//! [`crate::driver`] + its [`BusPorts`](crate::driver::ports::BusPorts), glue of a few dozen lines.
//!
//! | process | module | waits on | runs | publishes |
//! |---|---|---|---|---|
//! | io | [`io`] | its plant clock (realtime) / attitude's ack (lockstep) | `IoSim` (trait `IoBackend`) | `ImuSample`, `PlantTruth` |
//! | vision | [`vision`] | `PlantTruth` | `VisionSim` (trait `PoseSource`) | `PoseSample` |
//! | guidance | [`guidance`] | `PoseSample` or its fixed rate / vision's ack | `GuidanceNode` | `AttitudeSetpoint`, applied `PositionSetpoint` |
//! | attitude | [`attitude`] | `ImuSample` / guidance's ack | `AttitudeNode` | `ActuatorCommand` |
//!
//! Each process exists in two forms that run the same code: its own binary
//! (`kestrel-io`, `kestrel-attitude`, `kestrel-guidance`, `kestrel-vision`,
//! each calling [`main_for`]) and the hidden multi-call form
//! `kestrel process <io|attitude|guidance|vision> --config F [--instance N]
//! [--timing T] [--duration-s S]`. The launcher (`kestrel fly`) always spawns
//! `std::env::current_exe()` in the multi-call form, so `cargo run -p kestrel
//! -- fly` works although cargo builds only the default binary, and a stale
//! sibling binary from an older build can never be mixed with a new launcher.
//!
//! Every process reads the same stack configuration, applies its RT settings
//! from `[processes.<name>]` (a refusal is warned about once and the process
//! carries on), publishes a `ProcessStatus` about every 200 ms (loop count,
//! achieved rate over ≥ 1 s, overruns, missed samples, mode, last error, worst
//! latency), logs with `tracing` to stderr and exits cleanly (exit code 0) on
//! SIGINT/SIGTERM.
//!
//! # Timing modes
//! - **realtime**: stamps are `CLOCK_MONOTONIC` ns; io paces the plant with
//!   absolute deadlines, the other processes wake on their inputs with the
//!   configured wait strategy (`stack.wait_strategy`).
//! - **lockstep**: stamps are simulated ns; io owns time and the processes hand
//!   each tick over with `LockstepAck`s in the order of `docs/architecture.md`
//!   (vision → guidance → attitude → io), waiting by polling the queue with
//!   `std::thread::yield_now()` between polls (an event wake-up costs tens of
//!   µs on a small VM, a yield a few). No hop is skipped: every tick runs the
//!   four hops, which keeps the protocol trivially deterministic. Before tick
//!   0, io waits until the other three processes and the launcher's recorder
//!   have announced themselves on the status topic (each announces only after
//!   creating all its ports, so nothing published afterwards is missed).

mod args;
pub mod attitude;
pub mod guidance;
pub mod io;
mod role;
pub mod telemetry;
pub mod vision;

pub use crate::driver::context::{
    Ctx, FINAL_LINGER_MS, Observers, bus_events, bus_options, drive, open, wait_strategy,
    with_driver,
};
pub use crate::driver::status::{STATUS_PERIOD_NS, StatusReporter};
pub use args::{ProcessArgs, ProcessCmd, TimingArg, load_config};
pub use role::Role;

use kestrel_bus::msg::mode;
use kestrel_bus::now_ns;
use std::io::Write as _;
use std::process::ExitCode;

/// Run `role` with `args` until SIGINT/SIGTERM (or the end of a lockstep run
/// for io, which then idles until signalled).
///
/// # Errors
/// Any setup or run-time error (the process then exits with code 1).
pub fn run(role: Role, args: &ProcessArgs) -> anyhow::Result<()> {
    let mut ctx = open(role, args)?;
    let r = match role {
        Role::Io => io::run(&mut ctx),
        Role::Attitude => attitude::run(&mut ctx),
        Role::Guidance => guidance::run(&mut ctx),
        Role::Vision => vision::run(&mut ctx),
        Role::Telemetry => telemetry::run(&mut ctx),
    };
    if let Some(b) = &ctx.bench
        && let Err(e) = b.finish()
    {
        tracing::warn!(error = %format!("{e:#}"), "cannot write the bench histograms");
    }
    ctx.status.mode = mode::STOPPING;
    if let Err(e) = &r {
        let text = format!("{e:#}");
        ctx.status.set_last(&text);
    }
    ctx.status.publish(now_ns());
    tracing::info!(process = role.name(), loops = ctx.status.loops, "stopped");
    // Samples of a publisher that is gone are dropped from the subscribers'
    // queues: keep the ports until the launcher (which drains every 2 ms
    // while stopping) has recorded the final status and says so, at most
    // FINAL_LINGER_MS (best effort; the figures are for the report only).
    ctx.released
        .linger(std::time::Duration::from_millis(FINAL_LINGER_MS));
    r
}

/// Initialise tracing to stderr (default level `info`, `RUST_LOG` overrides).
pub fn init_tracing() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(false)
        // A closed stderr (the launcher died) must not turn a log line into a
        // panic ("failed printing to stderr"): write errors are dropped.
        .log_internal_errors(false)
        .try_init();
}

/// `main` of a process binary: parse [`ProcessArgs`] from the command line,
/// run, map errors to exit codes (2: configuration, 1: other).
pub fn main_for(role: Role) -> ExitCode {
    use clap::{Args, Command, FromArgMatches};
    init_tracing();
    let name: &'static str = match role {
        Role::Io => "kestrel-io",
        Role::Attitude => "kestrel-attitude",
        Role::Guidance => "kestrel-guidance",
        Role::Vision => "kestrel-vision",
        Role::Telemetry => "kestrel-telemetry",
    };
    let cmd = ProcessArgs::augment_args(Command::new(name));
    let args = match cmd
        .try_get_matches()
        .and_then(|m| ProcessArgs::from_arg_matches(&m))
    {
        Ok(a) => a,
        Err(e) => e.exit(),
    };
    exit_with(role, run(role, &args))
}

/// Map a process result to its exit code, printing the error.
pub fn exit_with(role: Role, r: anyhow::Result<()>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::from(crate::EXIT_OK),
        Err(e) => {
            tracing::error!(process = role.name(), "{e:#}");
            // A closed stderr (the launcher died) must not panic the exit path.
            let _ = writeln!(std::io::stderr(), "kestrel-{}: error: {e:#}", role.name());
            ExitCode::from(crate::exit_code_for(&e))
        }
    }
}
