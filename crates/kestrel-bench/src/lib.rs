//! The measurement half of `kestrel bench` (issue 5): everything that does
//! not need the running stack.
//!
//! - [`LatencyHistogram`] / [`HistogramSet`]: named hdrhistogram histograms
//!   (ns, 3 significant digits, 1 ns..10 s preallocated, auto-resize off, so
//!   recording never allocates) with lost counts, summaries, merging and
//!   HdrHistogram interval-log files (V2 deflate, one `.hlog` per histogram).
//! - [`HopRecorder`]: what each flight process owns during a bench run:
//!   allocation-free `record_hop` / `record_hop_seq` / `record_loop`, and
//!   `write_to(dir)` at exit.
//! - [`baseline`]: raw iceoryx2, Unix-domain-socket and UDP ping-pong between
//!   two real processes with `ImuSample`-sized messages at a paced rate,
//!   one-hop and two-hop histograms; [`peer_main`] is the peer's entry point.
//! - [`loaded`]: the same-load baseline, a raw iceoryx2 ping-pong on the
//!   stack's own `imu` / `actuator_command` topics in place of io and
//!   attitude while the rest of a stack flight runs as usual.
//! - [`BenchPlan`]: duration, rates, wait strategies, RT, CPUs, priority.
//! - [`BenchReport`]: terminal table, ratio/goal lines and the
//!   `kestrel.bench.v1` JSON (keys documented in [`report`]).
//! - [`stages`]: the per-sample stage breakdown of sensor→motor.
//! - [`timer`]: cyclictest-style timer lateness and the scheduled spin's margin.
//! - [`plot_percentiles`]: SVG + PNG percentile curves (log "nines" x, log y).
//! - [`Progress`]: a one-line progress indicator on stderr.
//!
//! All times are ns of `CLOCK_MONOTONIC` unless stated otherwise.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod baseline;
pub mod histogram;
pub mod loaded;
pub mod plan;
pub mod plot;
pub mod progress;
pub mod recorder;
pub mod report;
pub mod stages;
pub mod timer;

pub use baseline::{
    BaselineConfig, BaselineError, BaselineResult, BaselineWait, MESSAGE_BYTES, PeerCommand,
    Transport, baseline_key, peer_main, run_baseline, run_baselines,
};
pub use histogram::{HistogramError, HistogramSet, LatencyHistogram, LatencySummary};
pub use loaded::{LoadedConfig, LoadedResult, REPLY_BYTES, run_loaded_baseline};
pub use plan::{BenchPlan, PlanError, RtChoice, RunSpec, wait_key};
pub use plot::{PlotError, plot_percentiles, write_plots};
pub use progress::Progress;
pub use recorder::{HopId, HopRecorder, LoopCounters, RecorderError, read_loop_counters};
pub use report::{
    BaselineReport, BenchReport, Goal, LoadedBaseline, Ratio, RtInfo, RunReport, SCHEMA,
};
pub use stages::{STAGE_NAMES, STAGE_SUM_NAME, StageBreakdown, StageCheck, StampLog};
