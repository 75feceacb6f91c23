//! Kestrel's OS real-time helpers for the four flight processes (Linux only).
//!
//! - [`RtSettings`] / [`apply`]: SCHED_FIFO priority, CPU pinning and `mlockall`
//!   for the calling thread / process. Refusals by the OS are warned about once
//!   (with the fix) and reported in [`RtReport`]; they never abort the process.
//! - [`ShutdownFlag`]: SIGINT/SIGTERM → an `AtomicBool`, cheap enough to poll
//!   in the fast loop.
//! - [`monotonic_ns`], [`sleep_until_ns`], [`sleep_until_ns_or_signal`], [`cpu_time_ns`]:
//!   `CLOCK_MONOTONIC` time stamps (the stamps of every bus message in real-time mode;
//!   `kestrel_bus::now_ns` is this clock), absolute sleeps (the stack's only
//!   `clock_nanosleep`) and per-thread CPU time.
//! - [`Pacer`]: absolute-deadline periodic loops that skip (and count) missed
//!   periods instead of bursting.
//! - [`LoopStats`]: allocation-free per-loop accounting (rate, jitter,
//!   overruns, CPU time per iteration) with a [`LoopStats::snapshot`] for status
//!   messages.
//! - [`process_alive`], [`signal_process`], [`kill_process_group`],
//!   [`set_parent_death_signal`]: what a supervisor (the launcher) needs.
//!
//! - [`CpuLatencyRequest`]: hold the kernel's CPU latency request
//!   (`/dev/cpu_dma_latency`) so CPUs stay out of deep idle states.
//!
//! - [`watchdog::Notifier`]: systemd `READY=1` / rate-limited `WATCHDOG=1`
//!   (`sd_notify`), allocation-free per call.
//!
//! All times are nanoseconds of `CLOCK_MONOTONIC` unless stated otherwise.
//! Nothing here allocates, locks or logs on the hot paths ([`Pacer::wait_next`],
//! [`LoopStats::record`], [`ShutdownFlag::is_set`], the clock functions).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod clock;
mod pacer;
mod pm_qos;
mod process;
mod settings;
mod signal;
mod stats;
pub mod watchdog;

pub use clock::{
    Clock, MonotonicClock, cpu_time_ns, monotonic_ns, process_cpu_time_ns, sleep_until_ns,
    sleep_until_ns_or_signal,
};
pub use pacer::{Pacer, PacerError, Tick};
pub use pm_qos::{
    CPU_DMA_LATENCY_PATH, CPU_LATENCY_MAX_US, CpuLatencyError, CpuLatencyRequest,
    effective_cpu_latency_us, effective_cpu_latency_us_at,
};
pub use process::{
    SIGINT, SIGKILL, SIGTERM, kill_process_group, process_alive, set_parent_death_signal,
    signal_process,
};
pub use settings::{
    RtOutcome, RtRefusal, RtReport, RtSettings, RtSettingsError, apply, set_thread_nice,
};
pub use signal::{
    FINAL_STATUS_RECORDED_SIGNAL, ReleaseFlag, SUPERVISOR_LOST_SIGNAL, ShutdownFlag,
    SupervisorWatch,
};
pub use stats::{LoopSnapshot, LoopStats};
