//! The `kestrel bench` report: terminal table, ratio lines, goals and the
//! `--json` document.
//!
//! # JSON schema `kestrel.bench.v1` (stable keys)
//! ```text
//! {
//!   "schema": "kestrel.bench.v1",
//!   "config": { BenchPlan: "duration_s", "warmup_s", "imu_rate_hz", "camera_rate_hz",
//!               "wait_strategies", "rt", "cpus", "priority", "baselines" },
//!   "message_bytes": 96,
//!   "runs": [ { "key": "poll", "wait_strategy": "poll" | "event" | {"sleep_spin": {"spin_us": N}},
//!               "rt": { "requested": bool, "applied": bool, "detail": "..." },
//!               "histograms": { "hop.imu_to_attitude": SUMMARY, "e2e.sensor_to_motor": SUMMARY,
//!                               "stage.<stage>": SUMMARY (crate::stages::STAGE_NAMES), "stage.sum": SUMMARY, ... },
//!               "loops": { "<process>": { "rate_hz", "period_ns", "iterations", "overruns",
//!                                         "missed_periods", "unrecorded_hops", "wakeups", "activity_s",
//!                                         "wakeups_per_s", "voluntary_switches_per_s",
//!                                         "involuntary_switches_per_s", "cpu_share" } },
//!               "stage_check": { "io_samples", "attitude_samples", "joined", "unmatched_io",
//!                                "mismatched", "out_of_order", "sum_mismatches", "overflow" } | null } ],
//!   "baselines": { "<transport>.<wait>" (e.g. "iceoryx2.poll", "uds.block"):
//!                  { "transport", "wait", "rate_hz", "message_bytes",
//!                    "one_hop": SUMMARY, "two_hop": SUMMARY, "rt": "...", "peer_rt_applied": bool,
//!                    "interrupted": bool } },
//!   "loaded_baselines": { "<run key>" (event runs): { "baseline": { same keys as a baseline },
//!                                                   "inside_flight": bool, "reply_bytes",
//!                                                   "processes": [names], "logged": { topic: count },
//!                                                   "loops": { "<process>": same keys as runs[].loops } } },
//!   "timer": { "period_ns", "timer_slack_ns", "lateness": SUMMARY, "spin_margin_us",
//!              "margin_rule", "lateness_rt": SUMMARY | null, "rt_detail": "..." | null,
//!              "cpu_dma_latency": "..." | null } | null,
//!   "ratios": { "<run key>.<name>": { "numerator", "denominator", "statistic": "p50",
//!                                      "value": f64 | null } },
//!   "goals": [ { "name", "description", "value": f64 | null, "target": f64,
//!                "comparison": "<=" | ">=" | "<", "met": bool | null } ]
//! }
//! SUMMARY = { "p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns", "min_ns", "mean_ns", "count", "lost" }
//! ```
//! Ratio names per run: `sensor_to_motor_vs_iceoryx2_two_hop` (Kestrel / raw),
//! `sensor_to_motor_p99_vs_iceoryx2_two_hop_p99` (statistic `p99`), with a
//! same-load baseline `sensor_to_motor_vs_loaded_iceoryx2_two_hop` and
//! `sensor_to_motor_p99_vs_loaded_iceoryx2_two_hop_p99` (goals
//! `<run>.sensor_to_motor_within_2x_loaded_raw`, `<run>.sensor_to_motor_p99_within_3x_loaded_raw`),
//! `sensor_to_motor_p99_vs_timer_lateness_p99` (statistic `p99`: the run's tail over the
//! machine's own timer lateness p99, SCHED_FIFO's for RT runs),
//! `imu_to_attitude_vs_iceoryx2_one_hop` (Kestrel / raw), `uds_two_hop_vs_sensor_to_motor`,
//! `udp_two_hop_vs_sensor_to_motor`, `uds_one_hop_vs_imu_to_attitude`,
//! `udp_one_hop_vs_imu_to_attitude` (baseline / Kestrel). Goals (reported, not
//! enforced): `<run>.sensor_to_motor_within_2x_raw` (≤ 2),
//! `<run>.sensor_to_motor_p99_within_3x_raw` (≤ 3), for sleep_spin runs
//! `<run>.sleep_spin_p50_us` (≤ 10), `<run>.sleep_spin_p99_us` (≤ 100),
//! `<run>.sleep_spin_3x_below_uds` (≥ 3: polling UDS two-hop p50 over sensor→motor p50),
//! `<run>.sleep_spin_3x_below_uds_block` (≥ 3: blocking UDS, issue #16's own reading;
//! its ratio `uds_block_two_hop_vs_sensor_to_motor`) and
//! `<run>.cpu_share_io` / `<run>.cpu_share_attitude` (≤ 0.15), `<run>.poll_p99_us`
//! (< 10 µs, poll runs only, on `hop.imu_to_attitude`), `<run>.uds_over_kestrel` and
//! `<run>.udp_over_kestrel` (≥ 10, two-hop p50 over sensor→motor p50).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use kestrel_bus::WaitStrategy;

use crate::baseline::{BaselineResult, BaselineWait, Transport, baseline_key};
use crate::histogram::{HistogramSet, LatencySummary};
use crate::plan::{BenchPlan, RunSpec, wait_key};
use crate::recorder::{HopId, LoopCounters};
use crate::stages::{StageBreakdown, StageCheck};

/// Schema name of the JSON document.
pub const SCHEMA: &str = "kestrel.bench.v1";

/// Real-time state of a run.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct RtInfo {
    /// SCHED_FIFO / pinning requested.
    pub requested: bool,
    /// Every requested setting applied in every process.
    pub applied: bool,
    /// One line per process of what was applied or refused.
    pub detail: String,
}

/// One run of the stack (filled by the stack side).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunReport {
    /// [`RunSpec::key`], e.g. `"poll"`, `"event.rt"`.
    pub key: String,
    /// The wait strategy of every process.
    pub wait_strategy: WaitStrategy,
    /// RT state.
    pub rt: RtInfo,
    /// Histogram name ([`HopId::name`], `loop.<process>.*`) → summary.
    pub histograms: BTreeMap<String, LatencySummary>,
    /// Process → loop counters.
    pub loops: BTreeMap<String, LoopCounters>,
    /// How the per-sample stage join of sensor→motor went (the `stage.*`
    /// histograms); `null` when the processes wrote no stamp logs.
    #[serde(default)]
    pub stage_check: Option<StageCheck>,
}

impl RunReport {
    /// A run report from the histograms and loop counters collected from the
    /// processes (e.g. [`HistogramSet::read_logs`] and
    /// [`crate::read_loop_counters`] of the run's directory).
    pub fn new(
        spec: RunSpec,
        rt: RtInfo,
        histograms: &HistogramSet,
        loops: BTreeMap<String, LoopCounters>,
    ) -> Self {
        Self {
            key: spec.key(),
            wait_strategy: spec.wait_strategy,
            rt,
            histograms: histograms.summaries(),
            loops,
            stage_check: None,
        }
    }

    /// Add the stage breakdown: its histograms (`stage.*`) and join counts.
    pub fn with_stages(mut self, stages: &StageBreakdown) -> Self {
        self.histograms.extend(stages.histograms.summaries());
        self.stage_check = Some(stages.check);
        self
    }

    fn hop(&self, id: HopId) -> Option<&LatencySummary> {
        self.histograms.get(id.name()).filter(|s| s.count > 0)
    }
}

/// One baseline in the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BaselineReport {
    /// The transport.
    pub transport: Transport,
    /// How both processes waited.
    pub wait: BaselineWait,
    /// Message rate, Hz.
    pub rate_hz: f64,
    /// Message size, bytes.
    pub message_bytes: usize,
    /// One-way latency, ns.
    pub one_hop: LatencySummary,
    /// Round trip, ns.
    pub two_hop: LatencySummary,
    /// The parent's RT outcome.
    pub rt: String,
    /// The peer applied every requested RT setting.
    pub peer_rt_applied: bool,
    /// SIGINT/SIGTERM stopped the measurement early.
    pub interrupted: bool,
}

impl From<&BaselineResult> for BaselineReport {
    fn from(r: &BaselineResult) -> Self {
        Self {
            transport: r.transport,
            wait: r.wait,
            rate_hz: r.rate_hz,
            message_bytes: r.message_bytes,
            one_hop: r.one_hop.summary(),
            two_hop: r.two_hop.summary(),
            rt: r.parent_rt.clone(),
            peer_rt_applied: r.peer_rt_applied,
            interrupted: r.interrupted,
        }
    }
}

/// A baseline measured under the stack's load: a raw iceoryx2 ping-pong in
/// place of io and attitude, on their topics, while the rest of a stack
/// flight (vision, guidance, telemetry if configured, the launcher's
/// recorder) runs as usual ([`crate::loaded`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LoadedBaseline {
    /// The ping-pong's figures (`message_bytes`: the `ImuSample` out).
    pub baseline: BaselineReport,
    /// Its measured window lay entirely inside the other processes' running
    /// window: vision's poses and guidance's setpoints were logged before
    /// and after it.
    pub inside_flight: bool,
    /// Size of the answer (an `ActuatorCommand`), bytes.
    #[serde(default)]
    pub reply_bytes: usize,
    /// The processes the launcher ran alongside (its `processes.json`), e.g.
    /// `["guidance", "vision"]`: never io or attitude.
    #[serde(default)]
    pub processes: Vec<String>,
    /// Messages per topic in that flight's log (`"imu"`, `"actuator_command"`,
    /// `"plant_truth"`, `"pose"`, `"attitude_setpoint"`, …).
    #[serde(default)]
    pub logged: BTreeMap<String, u64>,
    /// Loop counters of those processes in that flight (their bench hooks
    /// ran as in the stack run), to compare with the run's `loops`.
    #[serde(default)]
    pub loops: BTreeMap<String, LoopCounters>,
}

impl LoadedBaseline {
    /// The entry of `b` (`inside_flight` as measured), with no process or
    /// log details.
    pub fn new(b: &BaselineResult, inside_flight: bool) -> Self {
        Self {
            baseline: BaselineReport::from(b),
            inside_flight,
            reply_bytes: crate::loaded::REPLY_BYTES,
            processes: Vec::new(),
            logged: BTreeMap::new(),
            loops: BTreeMap::new(),
        }
    }
}

/// A ratio of two p50 figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ratio {
    /// Human label, e.g. `"sensor→motor p50 / raw iceoryx2 two-hop p50"`.
    pub label: String,
    /// Histogram of the numerator, e.g. `"e2e.sensor_to_motor"` or `"baseline.uds.poll.two_hop"`.
    pub numerator: String,
    /// Histogram of the denominator.
    pub denominator: String,
    /// Statistic compared: `"p50"`.
    pub statistic: String,
    /// numerator / denominator; `null` if either is missing or empty.
    pub value: Option<f64>,
}

/// A goal of issue 5, reported, never enforced.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Goal {
    /// Stable name, e.g. `"poll.poll_p99_us"`.
    pub name: String,
    /// What is compared.
    pub description: String,
    /// Measured value (ratio, or µs); `null` when not measurable.
    pub value: Option<f64>,
    /// The target.
    pub target: f64,
    /// `"<="`, `">="` or `"<"`.
    pub comparison: String,
    /// Whether the goal is met; `null` when not measurable.
    pub met: Option<bool>,
}

/// The whole `kestrel bench` report; see the module docs for the JSON.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchReport {
    /// [`SCHEMA`].
    pub schema: String,
    /// The plan that was run.
    pub config: BenchPlan,
    /// Message size of the baselines (and `ImuSample`), bytes.
    pub message_bytes: usize,
    /// Kestrel runs.
    pub runs: Vec<RunReport>,
    /// Baselines by `"<transport>.<wait>"`.
    pub baselines: BTreeMap<String, BaselineReport>,
    /// Same-load baselines by run key: a raw iceoryx2 ping-pong (the stack's
    /// messages, rates and wait) in place of io and attitude while the rest
    /// of the run's configuration flew once more
    /// ([`BenchReport::add_loaded_baseline`]).
    #[serde(default)]
    pub loaded_baselines: BTreeMap<String, LoadedBaseline>,
    /// Timer lateness measured before the runs and the scheduled spin's
    /// margin (`null` if not measured).
    #[serde(default)]
    pub timer: Option<crate::timer::TimerReport>,
    /// Ratios by `"<run key>.<ratio name>"`.
    pub ratios: BTreeMap<String, Ratio>,
    /// Issue 5's goals.
    pub goals: Vec<Goal>,
}

fn ratio_of(a: Option<u64>, b: Option<u64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b > 0 => Some(a as f64 / b as f64),
        _ => None,
    }
}

impl BenchReport {
    /// Assemble a report and compute its ratios and goals.
    pub fn new(config: BenchPlan, runs: Vec<RunReport>, baselines: &[BaselineResult]) -> Self {
        let baselines: BTreeMap<String, BaselineReport> = baselines
            .iter()
            .map(|b| (b.key(), BaselineReport::from(b)))
            .collect();
        let mut r = Self {
            schema: SCHEMA.to_string(),
            config,
            message_bytes: crate::baseline::MESSAGE_BYTES,
            runs,
            baselines,
            loaded_baselines: BTreeMap::new(),
            timer: None,
            ratios: BTreeMap::new(),
            goals: Vec::new(),
        };
        r.compute();
        r
    }

    /// Add the same-load baseline `l` of run `run_key` and recompute the
    /// ratios and goals.
    pub fn add_loaded_baseline(&mut self, run_key: &str, l: LoadedBaseline) {
        self.loaded_baselines.insert(run_key.to_string(), l);
        self.compute();
    }

    /// Set the timer measurement and recompute the ratios and goals (the
    /// runs' tails are compared with the machine's own wake-up lateness).
    pub fn set_timer(&mut self, timer: crate::timer::TimerReport) {
        self.timer = Some(timer);
        self.compute();
    }

    fn compute(&mut self) {
        let mut ratios = BTreeMap::new();
        let mut goals = Vec::new();
        for run in &self.runs {
            let w = BaselineWait::for_strategy(run.wait_strategy);
            let base = |t: Transport| self.baselines.get(&baseline_key(t, w));
            let bname = |t: Transport, hop: &str| format!("baseline.{}.{hop}", baseline_key(t, w));
            let s2m = run.hop(HopId::SensorToMotor).map(|s| s.p50_ns);
            let i2a = run.hop(HopId::ImuToAttitude).map(|s| s.p50_ns);
            let two = |t: Transport| {
                base(t)
                    .filter(|b| b.two_hop.count > 0)
                    .map(|b| b.two_hop.p50_ns)
            };
            let one = |t: Transport| {
                base(t)
                    .filter(|b| b.one_hop.count > 0)
                    .map(|b| b.one_hop.p50_ns)
            };
            let mut add = |name: &str, label: String, num: String, den: String, v: Option<f64>| {
                ratios.insert(
                    format!("{}.{name}", run.key),
                    Ratio {
                        label,
                        numerator: num,
                        denominator: den,
                        statistic: "p50".into(),
                        value: v,
                    },
                );
                v
            };
            let wk = w.key();
            let raw2 = add(
                "sensor_to_motor_vs_iceoryx2_two_hop",
                format!("sensor→motor p50 / raw iceoryx2 two-hop ({wk}) p50"),
                HopId::SensorToMotor.name().into(),
                bname(Transport::Iceoryx2, "two_hop"),
                ratio_of(s2m, two(Transport::Iceoryx2)),
            );
            add(
                "imu_to_attitude_vs_iceoryx2_one_hop",
                format!("io→attitude p50 / raw iceoryx2 one-hop ({wk}) p50"),
                HopId::ImuToAttitude.name().into(),
                bname(Transport::Iceoryx2, "one_hop"),
                ratio_of(i2a, one(Transport::Iceoryx2)),
            );
            let mut over = BTreeMap::new();
            for t in [Transport::Uds, Transport::Udp] {
                let k = t.key();
                let v = add(
                    &format!("{k}_two_hop_vs_sensor_to_motor"),
                    format!(
                        "{} two-hop ({wk}) p50 / Kestrel sensor→motor p50",
                        t.label()
                    ),
                    bname(t, "two_hop"),
                    HopId::SensorToMotor.name().into(),
                    ratio_of(two(t), s2m),
                );
                over.insert(k, v);
                add(
                    &format!("{k}_one_hop_vs_imu_to_attitude"),
                    format!("{} one-hop ({wk}) p50 / Kestrel io→attitude p50", t.label()),
                    bname(t, "one_hop"),
                    HopId::ImuToAttitude.name().into(),
                    ratio_of(one(t), i2a),
                );
            }
            let p99 = |s: Option<&LatencySummary>| s.map(|s| s.p99_ns);
            let raw2_p99 = ratio_of(
                p99(run.hop(HopId::SensorToMotor)),
                base(Transport::Iceoryx2)
                    .filter(|b| b.two_hop.count > 0)
                    .map(|b| b.two_hop.p99_ns),
            );
            ratios.insert(
                format!("{}.sensor_to_motor_p99_vs_iceoryx2_two_hop_p99", run.key),
                Ratio {
                    label: format!("sensor→motor p99 / raw iceoryx2 two-hop ({wk}) p99"),
                    numerator: HopId::SensorToMotor.name().into(),
                    denominator: bname(Transport::Iceoryx2, "two_hop"),
                    statistic: "p99".into(),
                    value: raw2_p99,
                },
            );
            // The machine's floor: the timer's own wake-up lateness p99 under
            // the run's scheduling (SCHED_FIFO for RT runs, when measured).
            let timer_p99 = self.timer.as_ref().map(|t| {
                let rt = run.rt.requested && t.lateness_rt.is_some();
                let l = t.lateness_rt.as_ref().filter(|_| rt).unwrap_or(&t.lateness);
                let name = if rt {
                    crate::timer::TIMER_LATENESS_RT_NAME
                } else {
                    crate::timer::TIMER_LATENESS_NAME
                };
                (name, l.p99_ns)
            });
            if let Some((name, p)) = timer_p99 {
                ratios.insert(
                    format!("{}.sensor_to_motor_p99_vs_timer_lateness_p99", run.key),
                    Ratio {
                        label: format!("sensor→motor p99 / the machine's {name} p99"),
                        numerator: HopId::SensorToMotor.name().into(),
                        denominator: name.into(),
                        statistic: "p99".into(),
                        value: ratio_of(p99(run.hop(HopId::SensorToMotor)), Some(p)),
                    },
                );
            }
            let goal =
                |name: String, description: String, value: Option<f64>, target: f64, cmp: &str| {
                    let met = value.map(|v| match cmp {
                        "<=" => v <= target,
                        ">=" => v >= target,
                        _ => v < target,
                    });
                    Goal {
                        name,
                        description,
                        value,
                        target,
                        comparison: cmp.into(),
                        met,
                    }
                };
            goals.push(goal(
                format!("{}.sensor_to_motor_within_2x_raw", run.key),
                "sensor→motor p50 / raw iceoryx2 two-hop p50".into(),
                raw2,
                2.0,
                "<=",
            ));
            goals.push(goal(
                format!("{}.sensor_to_motor_p99_within_3x_raw", run.key),
                "sensor→motor p99 / raw iceoryx2 two-hop p99".into(),
                raw2_p99,
                3.0,
                "<=",
            ));
            if let Some(l) = self
                .loaded_baselines
                .get(&run.key)
                .filter(|l| l.baseline.two_hop.count > 0)
            {
                let s2m = run.hop(HopId::SensorToMotor);
                let den = format!("loaded.{}.{}.two_hop", run.key, l.baseline.transport.key());
                let mut values = [None, None];
                for (i, (stat, target)) in [("p50", 2.0), ("p99", 3.0)].into_iter().enumerate() {
                    let pick = |s: &LatencySummary| if i == 0 { s.p50_ns } else { s.p99_ns };
                    let v = ratio_of(s2m.map(pick), Some(pick(&l.baseline.two_hop)));
                    values[i] = v;
                    let suffix = if i == 0 { "" } else { "_p99" };
                    ratios.insert(
                        format!(
                            "{}.sensor_to_motor{suffix}_vs_loaded_iceoryx2_two_hop{suffix}",
                            run.key
                        ),
                        Ratio {
                            label: format!(
                                "sensor→motor {stat} / same-load raw iceoryx2 two-hop ({}) {stat}",
                                l.baseline.wait.key()
                            ),
                            numerator: HopId::SensorToMotor.name().into(),
                            denominator: den.clone(),
                            statistic: stat.into(),
                            value: v,
                        },
                    );
                    goals.push(goal(
                        format!(
                            "{}.sensor_to_motor{suffix}_within_{target}x_loaded_raw",
                            run.key
                        ),
                        format!("sensor→motor {stat} / same-load raw iceoryx2 two-hop {stat}"),
                        v,
                        target,
                        "<=",
                    ));
                }
            }
            if matches!(run.wait_strategy, WaitStrategy::SleepSpin { .. }) {
                let s2m = run.hop(HopId::SensorToMotor);
                goals.push(goal(
                    format!("{}.sleep_spin_p50_us", run.key),
                    "sensor→motor p50 with the scheduled spin, µs".into(),
                    s2m.map(|s| s.p50_ns as f64 / 1e3),
                    10.0,
                    "<=",
                ));
                goals.push(goal(
                    format!("{}.sleep_spin_p99_us", run.key),
                    "sensor→motor p99 with the scheduled spin, µs".into(),
                    s2m.map(|s| s.p99_ns as f64 / 1e3),
                    100.0,
                    "<=",
                ));
                goals.push(goal(
                    format!("{}.sleep_spin_3x_below_uds", run.key),
                    "UDS two-hop p50 / sensor→motor p50 with the scheduled spin".into(),
                    over.get("uds").copied().flatten(),
                    3.0,
                    ">=",
                ));
                // Issue #16's own reading of "≥ 3× below the UDS two-hop
                // baseline": its p50 ≤ 10 µs target, "i.e." 3× below, is a
                // kernel-wake-up (blocking) UDS pair of hops. The goal above
                // compares with polling UDS, the spin's like-for-like peer.
                let uds_block = self
                    .baselines
                    .get(&baseline_key(Transport::Uds, BaselineWait::Block))
                    .filter(|b| b.two_hop.count > 0)
                    .map(|b| b.two_hop.p50_ns);
                let v = ratio_of(uds_block, s2m.map(|s| s.p50_ns));
                ratios.insert(
                    format!("{}.uds_block_two_hop_vs_sensor_to_motor", run.key),
                    Ratio {
                        label: "UDS two-hop (block) p50 / Kestrel sensor→motor p50".into(),
                        numerator: format!(
                            "baseline.{}.two_hop",
                            baseline_key(Transport::Uds, BaselineWait::Block)
                        ),
                        denominator: HopId::SensorToMotor.name().into(),
                        statistic: "p50".into(),
                        value: v,
                    },
                );
                goals.push(goal(
                    format!("{}.sleep_spin_3x_below_uds_block", run.key),
                    "blocking UDS two-hop p50 / sensor→motor p50 with the scheduled spin".into(),
                    v,
                    3.0,
                    ">=",
                ));
                for p in ["io", "attitude"] {
                    goals.push(goal(
                        format!("{}.cpu_share_{p}", run.key),
                        format!("{p}'s CPU share (process CPU / wall) while spinning"),
                        run.loops
                            .get(p)
                            .filter(|c| c.activity_s > 0.0)
                            .map(|c| c.cpu_share),
                        0.15,
                        "<=",
                    ));
                }
            }
            if matches!(run.wait_strategy, WaitStrategy::Poll) {
                goals.push(goal(
                    format!("{}.poll_p99_us", run.key),
                    "io→attitude p99 with polling, µs".into(),
                    run.hop(HopId::ImuToAttitude).map(|s| s.p99_ns as f64 / 1e3),
                    10.0,
                    "<",
                ));
            }
            for (k, v) in over {
                goals.push(goal(
                    format!("{}.{k}_over_kestrel", run.key),
                    format!(
                        "{} two-hop p50 / Kestrel sensor→motor p50",
                        k.to_uppercase()
                    ),
                    v,
                    10.0,
                    ">=",
                ));
            }
        }
        self.ratios = ratios;
        self.goals = goals;
    }

    /// The report as pretty JSON (see the module docs).
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    /// Write [`to_json`](Self::to_json) to `path` (the `--json FILE` option).
    pub fn write_json(&self, path: &Path) -> std::io::Result<()> {
        let text = self.to_json().map_err(std::io::Error::other)?;
        std::fs::write(path, text + "\n")
    }

    /// The terminal report: one table per run and one for the baselines
    /// (µs, 2 decimals), then the ratio and goal lines.
    pub fn to_terminal(&self) -> String {
        let mut out = String::new();
        for run in &self.runs {
            let rt = if run.rt.requested {
                if run.rt.applied {
                    "RT on"
                } else {
                    "RT requested, partly refused"
                }
            } else {
                "RT off"
            };
            let _ = writeln!(
                out,
                "== Kestrel, wait strategy {} ({rt}) ==",
                wait_key(run.wait_strategy)
            );
            let rows: Vec<(&str, &LatencySummary)> = run
                .histograms
                .iter()
                .map(|(k, v)| (k.as_str(), v))
                .collect();
            out.push_str(&format_table(&rows));
            if let Some(c) = &run.stage_check {
                let _ = writeln!(
                    out,
                    "  stages: {} of {} io samples joined with attitude's stamps, {} unmatched, {} mismatched, {} out of order, {} sums ≠ sensor→motor, {} overflowed",
                    c.joined,
                    c.io_samples,
                    c.unmatched_io,
                    c.mismatched,
                    c.out_of_order,
                    c.sum_mismatches,
                    c.overflow
                );
            }
            for (p, c) in &run.loops {
                let _ = writeln!(
                    out,
                    "  loop {p}: {} iterations at {} Hz, {} overruns, {} missed periods; {:.0} wake-ups/s, {:.0} voluntary + {:.0} involuntary switches/s, CPU {:.1} %",
                    c.iterations,
                    c.rate_hz,
                    c.overruns,
                    c.missed_periods,
                    c.wakeups_per_s,
                    c.voluntary_switches_per_s,
                    c.involuntary_switches_per_s,
                    c.cpu_share * 100.0
                );
            }
            out.push('\n');
        }
        if !self.baselines.is_empty() {
            let _ = writeln!(out, "== Baselines ({} B messages) ==", self.message_bytes);
            let names: Vec<(String, &LatencySummary)> = self
                .baselines
                .iter()
                .flat_map(|(k, b)| {
                    [
                        (format!("baseline.{k}.one_hop"), &b.one_hop),
                        (format!("baseline.{k}.two_hop"), &b.two_hop),
                    ]
                })
                .collect();
            let rows: Vec<(&str, &LatencySummary)> =
                names.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            out.push_str(&format_table(&rows));
            out.push('\n');
        }
        if !self.loaded_baselines.is_empty() {
            let _ = writeln!(
                out,
                "== Same-load baselines (raw iceoryx2 ping-pong on the imu / actuator_command topics in place of io and attitude; the rest of the flight as usual) =="
            );
            let names: Vec<(String, &LatencySummary)> = self
                .loaded_baselines
                .iter()
                .flat_map(|(k, l)| {
                    let t = l.baseline.transport.key();
                    let w = l.baseline.wait.key();
                    [
                        (format!("loaded.{k}.{t}.{w}.one_hop"), &l.baseline.one_hop),
                        (format!("loaded.{k}.{t}.{w}.two_hop"), &l.baseline.two_hop),
                    ]
                })
                .collect();
            let rows: Vec<(&str, &LatencySummary)> =
                names.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            out.push_str(&format_table(&rows));
            for (k, l) in &self.loaded_baselines {
                if !l.processes.is_empty() {
                    let n = |t: &str| l.logged.get(t).copied().unwrap_or(0);
                    let _ = writeln!(
                        out,
                        "  loaded.{k}: alongside {} and the recorder ({} poses, {} attitude setpoints, {} IMU samples, {} commands logged); {} B out, {} B back",
                        l.processes.join(", "),
                        n("pose"),
                        n("attitude_setpoint"),
                        n("imu"),
                        n("actuator_command"),
                        l.baseline.message_bytes,
                        l.reply_bytes
                    );
                }
                for (p, c) in &l.loops {
                    let _ = writeln!(
                        out,
                        "  loaded.{k} loop {p}: {} iterations, {:.0} wake-ups/s, CPU {:.1} %",
                        c.iterations,
                        c.wakeups_per_s,
                        c.cpu_share * 100.0
                    );
                }
                if !l.inside_flight {
                    let _ = writeln!(
                        out,
                        "  loaded.{k}: WARNING the measured window was not entirely inside the other processes' running window"
                    );
                }
            }
            out.push('\n');
        }
        if let Some(t) = &self.timer {
            let _ = writeln!(
                out,
                "== Timer lateness (clock_nanosleep to absolute deadlines every {} µs, slack {} ns) ==",
                t.period_ns / 1_000,
                t.timer_slack_ns
            );
            let mut rows = vec![(crate::timer::TIMER_LATENESS_NAME, &t.lateness)];
            if let Some(rt) = &t.lateness_rt {
                rows.push((crate::timer::TIMER_LATENESS_RT_NAME, rt));
            }
            out.push_str(&format_table(&rows));
            if let (Some(_), Some(d)) = (&t.lateness_rt, &t.rt_detail) {
                let _ = writeln!(out, "  {}: {d}", crate::timer::TIMER_LATENESS_RT_NAME);
            }
            let _ = writeln!(
                out,
                "  cpu latency request (/dev/cpu_dma_latency): {}",
                t.cpu_dma_latency.as_deref().unwrap_or("none")
            );
            let _ = writeln!(
                out,
                "  scheduled spin margin: {} µs ({})\n",
                t.spin_margin_us, t.margin_rule
            );
        }
        if !self.ratios.is_empty() {
            let _ = writeln!(out, "== Ratios ==");
            for (k, r) in &self.ratios {
                let v = r
                    .value
                    .map_or_else(|| "n/a".to_string(), |v| format!("{v:.1}x"));
                let _ = writeln!(out, "  [{}] {} = {v}", ratio_run_key(k), r.label);
            }
        }
        if !self.goals.is_empty() {
            let _ = writeln!(out, "== Goals (reported, not enforced) ==");
            for g in &self.goals {
                let v = g
                    .value
                    .map_or_else(|| "n/a".to_string(), |v| format!("{v:.2}"));
                let met = match g.met {
                    Some(true) => "met",
                    Some(false) => "NOT met",
                    None => "not measured",
                };
                let _ = writeln!(
                    out,
                    "  {}: {} = {v} (goal {} {}): {met}",
                    g.name, g.description, g.comparison, g.target
                );
            }
        }
        out
    }
}

/// The run key of a ratio key `"<run key>.<ratio name>"`: the run key may
/// itself hold dots (`event.rt`), the ratio name never does.
fn ratio_run_key(key: &str) -> &str {
    key.rsplit_once('.').map_or(key, |(run, _)| run)
}

fn us(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1e3)
}

/// A table with one row per `(name, summary)`: name, p50, p90, p99, p99.9,
/// max (µs, 2 decimals), count, lost.
pub fn format_table(rows: &[(&str, &LatencySummary)]) -> String {
    let w = rows
        .iter()
        .map(|(n, _)| n.chars().count())
        .max()
        .unwrap_or(4)
        .max(4);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "  {:<w$} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9} {:>7}",
        "name", "p50 µs", "p90 µs", "p99 µs", "p99.9 µs", "max µs", "count", "lost"
    );
    for (name, s) in rows {
        let _ = writeln!(
            out,
            "  {:<w$} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9} {:>7}",
            name,
            us(s.p50_ns),
            us(s.p90_ns),
            us(s.p99_ns),
            us(s.p999_ns),
            us(s.max_ns),
            s.count,
            s.lost
        );
    }
    out
}
