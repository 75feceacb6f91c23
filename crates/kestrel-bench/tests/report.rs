//! Report: JSON has every documented key, the terminal table and ratio lines
//! are there, plots are written as valid SVG and PNG.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use approx::assert_relative_eq;
use kestrel_bench::{
    BaselineConfig, BaselineWait, BenchPlan, BenchReport, HistogramSet, HopId, HopRecorder,
    LatencyHistogram, LoadedBaseline, LoopCounters, PeerCommand, RtInfo, RunReport, RunSpec,
    SCHEMA, Transport, plot_percentiles, run_baseline,
};
use kestrel_bus::WaitStrategy;
use kestrel_rt::RtSettings;

/// A fake poll run: sensor→motor 20 µs, io→attitude 5 µs (p50).
fn fake_run() -> RunReport {
    let mut io = HopRecorder::new("io", &[HopId::ActuatorToIo, HopId::SensorToMotor]).unwrap();
    let mut att = HopRecorder::new("attitude", &[HopId::ImuToAttitude]).unwrap();
    for i in 0..1000u64 {
        io.record_hop(HopId::SensorToMotor, 0, 20_000 + i % 3);
        io.record_hop(HopId::ActuatorToIo, 0, 4_000);
        att.record_hop(HopId::ImuToAttitude, 0, 5_000);
    }
    let mut set = io.to_set();
    set.merge(&att.to_set()).unwrap();
    let mut loops = BTreeMap::new();
    loops.insert(
        "io".to_string(),
        LoopCounters {
            rate_hz: 1000.0,
            period_ns: 1_000_000,
            iterations: 1000,
            ..LoopCounters::default()
        },
    );
    RunReport::new(
        RunSpec {
            wait_strategy: WaitStrategy::Poll,
            rt: false,
        },
        RtInfo::default(),
        &set,
        loops,
    )
}

fn baselines() -> Vec<kestrel_bench::BaselineResult> {
    [Transport::Iceoryx2, Transport::Uds, Transport::Udp]
        .into_iter()
        .map(|transport| {
            run_baseline(
                &BaselineConfig {
                    transport,
                    wait: BaselineWait::Poll,
                    rate_hz: 2000.0,
                    samples: 200,
                    warmup: 10,
                    parent_rt: RtSettings::default(),
                    peer_rt: RtSettings::default(),
                    peer: PeerCommand {
                        program: env!("CARGO_BIN_EXE_kestrel-bench-peer").into(),
                        args: vec![],
                    },
                },
                &mut |_, _| {},
            )
            .unwrap()
        })
        .collect()
}

#[test]
fn json_has_every_documented_key_and_ratios_are_right() {
    let b = baselines();
    let mut report = BenchReport::new(BenchPlan::default(), vec![fake_run()], &b);
    // The same-load baseline (here: the raw iceoryx2 one) adds p50 and p99 ratios and goals.
    let mut entry = LoadedBaseline::new(&b[0], true);
    entry.processes = vec!["guidance".into(), "vision".into()];
    entry.logged.insert("pose".into(), 7);
    report.add_loaded_baseline("poll", entry);
    let v: serde_json::Value = serde_json::from_str(&report.to_json().unwrap()).unwrap();
    let l = &v["loaded_baselines"]["poll"];
    assert_eq!(l["inside_flight"], true);
    assert_eq!(l["processes"], serde_json::json!(["guidance", "vision"]));
    assert_eq!(l["logged"]["pose"], 7);
    assert_eq!(
        l["reply_bytes"].as_u64(),
        Some(core::mem::size_of::<kestrel_bus::msg::ActuatorCommand>() as u64)
    );
    assert!(
        report
            .to_terminal()
            .contains("loaded.poll: alongside guidance, vision and the recorder (7 poses"),
        "{}",
        report.to_terminal()
    );
    let lp50 = l["baseline"]["two_hop"]["p50_ns"].as_f64().unwrap();
    let r = &v["ratios"]["poll.sensor_to_motor_vs_loaded_iceoryx2_two_hop"];
    assert_eq!(r["statistic"], "p50");
    assert_relative_eq!(
        r["value"].as_f64().unwrap(),
        20_000.0 / lp50,
        max_relative = 2e-3
    );
    let r = &v["ratios"]["poll.sensor_to_motor_p99_vs_loaded_iceoryx2_two_hop_p99"];
    assert_eq!(r["statistic"], "p99");
    let g = v["goals"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["name"] == "poll.sensor_to_motor_within_2x_loaded_raw")
        .unwrap();
    assert_eq!(g["met"], g["value"].as_f64().unwrap() <= 2.0);
    assert_eq!(v["schema"], SCHEMA);
    for k in [
        "config",
        "message_bytes",
        "runs",
        "baselines",
        "ratios",
        "goals",
    ] {
        assert!(!v[k].is_null(), "missing {k}");
    }
    for k in [
        "duration_s",
        "warmup_s",
        "imu_rate_hz",
        "camera_rate_hz",
        "wait_strategies",
        "rt",
        "cpus",
        "priority",
        "baselines",
    ] {
        assert!(!v["config"][k].is_null(), "config.{k}");
    }
    let run = &v["runs"][0];
    assert_eq!(run["key"], "poll");
    assert_eq!(run["wait_strategy"], "poll");
    for k in ["requested", "applied", "detail"] {
        assert!(!run["rt"][k].is_null(), "rt.{k}");
    }
    let summary_keys = [
        "p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns", "min_ns", "mean_ns", "count", "lost",
    ];
    for h in [
        "hop.imu_to_attitude",
        "hop.actuator_to_io",
        "e2e.sensor_to_motor",
    ] {
        for k in summary_keys {
            assert!(run["histograms"][h][k].is_number(), "{h}.{k}");
        }
    }
    assert_eq!(run["loops"]["io"]["iterations"], 1000);
    for key in ["iceoryx2.poll", "uds.poll", "udp.poll"] {
        let b = &v["baselines"][key];
        for k in [
            "transport",
            "wait",
            "rate_hz",
            "message_bytes",
            "rt",
            "peer_rt_applied",
            "interrupted",
        ] {
            assert!(!b[k].is_null(), "{key}.{k}");
        }
        for hop in ["one_hop", "two_hop"] {
            for k in summary_keys {
                assert!(b[hop][k].is_number(), "{key}.{hop}.{k}");
            }
        }
    }
    // Ratios are computed from the p50s they name.
    let uds2 = v["baselines"]["uds.poll"]["two_hop"]["p50_ns"]
        .as_f64()
        .unwrap();
    let s2m = run["histograms"]["e2e.sensor_to_motor"]["p50_ns"]
        .as_f64()
        .unwrap();
    let r = &v["ratios"]["poll.uds_two_hop_vs_sensor_to_motor"];
    assert_relative_eq!(
        r["value"].as_f64().unwrap(),
        uds2 / s2m,
        max_relative = 1e-12
    );
    assert_eq!(r["numerator"], "baseline.uds.poll.two_hop");
    let raw2 = v["baselines"]["iceoryx2.poll"]["two_hop"]["p50_ns"]
        .as_f64()
        .unwrap();
    let r = &v["ratios"]["poll.sensor_to_motor_vs_iceoryx2_two_hop"];
    assert_relative_eq!(
        r["value"].as_f64().unwrap(),
        s2m / raw2,
        max_relative = 1e-12
    );
    for name in [
        "poll.imu_to_attitude_vs_iceoryx2_one_hop",
        "poll.udp_two_hop_vs_sensor_to_motor",
        "poll.uds_one_hop_vs_imu_to_attitude",
        "poll.udp_one_hop_vs_imu_to_attitude",
    ] {
        assert!(v["ratios"][name]["value"].is_number(), "{name}");
    }
    // Goals: value and met are consistent with the target.
    let goals = v["goals"].as_array().unwrap();
    let poll = goals
        .iter()
        .find(|g| g["name"] == "poll.poll_p99_us")
        .unwrap();
    assert_relative_eq!(poll["value"].as_f64().unwrap(), 5.0, max_relative = 1e-2);
    assert_eq!(poll["met"], true);
    for g in goals {
        for k in [
            "name",
            "description",
            "value",
            "target",
            "comparison",
            "met",
        ] {
            assert!(g.get(k).is_some(), "goal {k}");
        }
    }
    // The JSON parses back into the same report (floats within parse rounding:
    // serde_json's default float parser may be off by one ulp).
    let back: BenchReport = serde_json::from_str(&report.to_json().unwrap()).unwrap();
    assert_eq!(back.config, report.config);
    assert_eq!(back.runs[0].loops, report.runs[0].loops);
    for (k, s) in &report.runs[0].histograms {
        let b = &back.runs[0].histograms[k];
        assert_eq!(
            (b.p50_ns, b.p999_ns, b.count, b.lost),
            (s.p50_ns, s.p999_ns, s.count, s.lost)
        );
        assert_relative_eq!(b.mean_ns, s.mean_ns, max_relative = 1e-12);
    }
    assert_eq!(
        back.baselines.keys().collect::<Vec<_>>(),
        report.baselines.keys().collect::<Vec<_>>()
    );
    assert_eq!(back.ratios.len(), report.ratios.len());
    assert_eq!(back.goals.len(), report.goals.len());

    let text = report.to_terminal();
    for needle in [
        "e2e.sensor_to_motor",
        "baseline.uds.poll.two_hop",
        "p99.9 µs",
        "lost",
        "sensor→motor p50 / raw iceoryx2 two-hop (poll) p50 = ",
        "UDS two-hop (poll) p50 / Kestrel sensor→motor p50 = ",
        "20.0", // sensor→motor p50 in µs, 2 decimals (3-digit histogram: 20.02)
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
}

/// The fake run of [`fake_run`] as another wait strategy and RT choice.
fn fake_run_as(wait_strategy: WaitStrategy, rt: bool) -> RunReport {
    let mut run = fake_run();
    let spec = RunSpec { wait_strategy, rt };
    run.key = spec.key();
    run.wait_strategy = wait_strategy;
    run
}

/// Ratio lines name their whole run key (`sleep_spin.rt`, not `sleep_spin`
/// twice), and a scheduled-spin run is compared with blocking UDS too (issue
/// #16's "3× below the UDS two hops") besides polling UDS.
#[test]
fn ratio_lines_name_the_whole_run_key_and_spin_runs_meet_blocking_uds() {
    let spin = WaitStrategy::SleepSpin { spin_us: 100 };
    // Synthetic baselines (no peer processes: polling pairs beside the
    // other tests' would starve on two CPUs): UDS two hops 60 µs blocking,
    // 30 µs polling; sensor→motor of the fake runs is 20 µs.
    let fake = |transport, wait, two_hop_ns: u64| {
        let stem = format!("baseline.{}", kestrel_bench::baseline_key(transport, wait));
        let mut one_hop = LatencyHistogram::new(format!("{stem}.one_hop")).unwrap();
        let mut two_hop = LatencyHistogram::new(format!("{stem}.two_hop")).unwrap();
        for _ in 0..100 {
            one_hop.record_interval(0, two_hop_ns / 2);
            two_hop.record_interval(0, two_hop_ns);
        }
        kestrel_bench::BaselineResult {
            transport,
            wait,
            rate_hz: 500.0,
            message_bytes: 152,
            one_hop,
            two_hop,
            peer_pid: 0,
            parent_rt: String::new(),
            peer_rt_applied: false,
            interrupted: false,
        }
    };
    let b = [
        fake(Transport::Uds, BaselineWait::Block, 60_000),
        fake(Transport::Uds, BaselineWait::Poll, 30_000),
    ];
    let report = BenchReport::new(
        BenchPlan::default(),
        vec![fake_run_as(spin, false), fake_run_as(spin, true)],
        &b,
    );
    let text = report.to_terminal();
    for key in ["sleep_spin", "sleep_spin.rt"] {
        let line = format!("  [{key}] UDS two-hop (poll) p50 / Kestrel sensor→motor p50 = ");
        assert_eq!(text.matches(&line).count(), 1, "{line:?} in\n{text}");
        let block = &report.ratios[&format!("{key}.uds_block_two_hop_vs_sensor_to_motor")];
        let v: serde_json::Value = serde_json::from_str(&report.to_json().unwrap()).unwrap();
        let uds_block = v["baselines"]["uds.block"]["two_hop"]["p50_ns"]
            .as_f64()
            .unwrap();
        let s2m = v["runs"][0]["histograms"]["e2e.sensor_to_motor"]["p50_ns"]
            .as_f64()
            .unwrap();
        assert_relative_eq!(block.value.unwrap(), uds_block / s2m, max_relative = 1e-12);
        assert_relative_eq!(block.value.unwrap(), 60.0 / 20.0, max_relative = 2e-3);
        assert_eq!(block.numerator, "baseline.uds.block.two_hop");
        let g = report
            .goals
            .iter()
            .find(|g| g.name == format!("{key}.sleep_spin_3x_below_uds_block"))
            .unwrap();
        assert_eq!(g.value, block.value);
        assert_eq!(g.met, Some(uds_block / s2m >= 3.0));
        assert_eq!(g.target, 3.0);
        // The polling goal stays, on the polling baseline.
        let poll = report
            .goals
            .iter()
            .find(|g| g.name == format!("{key}.sleep_spin_3x_below_uds"))
            .unwrap();
        let uds_poll = v["baselines"]["uds.poll"]["two_hop"]["p50_ns"]
            .as_f64()
            .unwrap();
        assert_relative_eq!(poll.value.unwrap(), uds_poll / s2m, max_relative = 1e-12);
        assert_relative_eq!(poll.value.unwrap(), 30.0 / 20.0, max_relative = 2e-3);
        assert_eq!(poll.met, Some(false));
    }
}

/// Every run's tail is set against the machine's own timer lateness p99
/// under the run's scheduling: SCHED_OTHER's for RT-off runs, SCHED_FIFO's
/// for RT runs (when it was measured), and the JSON and the terminal show
/// both measurements.
#[test]
fn run_tails_are_compared_with_the_timer_lateness_of_their_scheduling() {
    let spin = WaitStrategy::SleepSpin { spin_us: 100 };
    let mut rt_run = fake_run_as(spin, true);
    rt_run.rt.requested = true;
    let mut report = BenchReport::new(
        BenchPlan::default(),
        vec![fake_run_as(spin, false), rt_run],
        &[],
    );
    let lateness = |name: &str, ns: u64| {
        let mut h = LatencyHistogram::new(name).unwrap();
        for _ in 0..100 {
            h.record_interval(0, ns);
        }
        h.summary()
    };
    report.set_timer(kestrel_bench::timer::TimerReport {
        period_ns: 2_000_000,
        timer_slack_ns: 1,
        lateness: lateness("timer.lateness", 100_000),
        spin_margin_us: 100,
        margin_rule: "test".into(),
        lateness_rt: Some(lateness("timer.lateness.rt", 40_000)),
        rt_detail: Some("SCHED_FIFO 80".into()),
        cpu_dma_latency: Some("0 µs held on /dev/cpu_dma_latency".into()),
    });
    let v: serde_json::Value = serde_json::from_str(&report.to_json().unwrap()).unwrap();
    let timer = &v["timer"];
    let other_p99 = timer["lateness"]["p99_ns"].as_f64().unwrap();
    let rt_p99 = timer["lateness_rt"]["p99_ns"].as_f64().unwrap();
    assert_eq!(timer["rt_detail"], "SCHED_FIFO 80");
    assert_eq!(
        timer["cpu_dma_latency"],
        "0 µs held on /dev/cpu_dma_latency"
    );
    for (i, (key, floor, name)) in [
        ("sleep_spin", other_p99, "timer.lateness"),
        ("sleep_spin.rt", rt_p99, "timer.lateness.rt"),
    ]
    .into_iter()
    .enumerate()
    {
        let r = &report.ratios[&format!("{key}.sensor_to_motor_p99_vs_timer_lateness_p99")];
        let s2m_p99 = v["runs"][i]["histograms"]["e2e.sensor_to_motor"]["p99_ns"]
            .as_f64()
            .unwrap();
        assert_eq!(r.denominator, name);
        assert_eq!(r.statistic, "p99");
        assert_relative_eq!(r.value.unwrap(), s2m_p99 / floor, max_relative = 1e-12);
    }
    // 20 µs over 100 µs and over 40 µs.
    assert_relative_eq!(
        report.ratios["sleep_spin.rt.sensor_to_motor_p99_vs_timer_lateness_p99"]
            .value
            .unwrap(),
        0.5,
        max_relative = 3e-3
    );
    let text = report.to_terminal();
    assert!(
        text.contains("  timer.lateness.rt: SCHED_FIFO 80"),
        "{text}"
    );
    assert!(
        text.contains(
            "  cpu latency request (/dev/cpu_dma_latency): 0 µs held on /dev/cpu_dma_latency"
        ),
        "{text}"
    );
    assert!(
        text.contains(
            "[sleep_spin.rt] sensor→motor p99 / the machine's timer.lateness.rt p99 = 0.5x"
        ),
        "{text}"
    );
}

#[test]
fn missing_baselines_give_null_ratios() {
    let report = BenchReport::new(BenchPlan::default(), vec![fake_run()], &[]);
    let r = &report.ratios["poll.uds_two_hop_vs_sensor_to_motor"];
    assert!(r.value.is_none());
    assert!(report.goals.iter().any(|g| g.met.is_none()));
    assert!(report.to_terminal().contains("n/a"));
}

#[test]
fn plots_are_written_as_svg_and_png() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = LatencyHistogram::new("a").unwrap();
    let mut b = LatencyHistogram::new("b").unwrap();
    for i in 1..=10_000u64 {
        a.record(1_000 + i);
        b.record(30_000 + 7 * i);
    }
    let empty = LatencyHistogram::new("c").unwrap();
    let (svg, png) = plot_percentiles(
        &[("Kestrel", &a), ("UDS", &b), ("empty", &empty)],
        "latency",
        &dir.path().join("sub/latency"),
    )
    .unwrap();
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("<svg") && text.contains("Kestrel") && text.contains("UDS"));
    assert!(text.contains("99.9"), "nines axis labels");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let info = decoder.read_info().unwrap();
    assert_eq!(
        (info.info().width, info.info().height),
        kestrel_bench::plot::PLOT_SIZE_PX
    );
    assert!(plot_percentiles(&[("empty", &empty)], "x", &dir.path().join("e")).is_err());
    // Empty sets give no curve.
    assert!(HistogramSet::new().is_empty());
}

#[test]
fn plan_validates_and_expands_runs() {
    let mut p = BenchPlan::default();
    p.validate().unwrap();
    assert_eq!(p.runs().len(), 3);
    p.rt = kestrel_bench::RtChoice::Both;
    let keys: Vec<String> = p.runs().iter().map(RunSpec::key).collect();
    assert_eq!(
        keys,
        [
            "event",
            "event.rt",
            "poll",
            "poll.rt",
            "sleep_spin",
            "sleep_spin.rt"
        ]
    );
    assert_eq!(p.samples(), 10_000);
    p.cpus = vec![0, 1];
    assert_eq!(p.rt_settings(true, 1).cpu, Some(1));
    assert_eq!(p.rt_settings(true, 2).cpu, None);
    assert_eq!(p.rt_settings(false, 0), RtSettings::default());
    for (field, bad) in [
        (
            "duration_s",
            BenchPlan {
                duration_s: 0.0,
                ..BenchPlan::default()
            },
        ),
        (
            "priority",
            BenchPlan {
                priority: 0,
                ..BenchPlan::default()
            },
        ),
        (
            "wait_strategies",
            BenchPlan {
                wait_strategies: vec![],
                ..BenchPlan::default()
            },
        ),
        (
            "camera_rate_hz",
            BenchPlan {
                camera_rate_hz: 5000.0,
                ..BenchPlan::default()
            },
        ),
    ] {
        let e = bad.validate().unwrap_err();
        assert_eq!(e.field, field);
        assert!(e.to_string().contains(field));
    }
}
