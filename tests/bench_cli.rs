//! `kestrel bench` end to end (short): every histogram has samples, the JSON
//! report parses with all documented keys, the .hlog and plot files exist,
//! and no process is left behind. No timing figure is asserted.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;

use std::path::Path;
use std::process::Command;

fn pid_alive(pid: u64) -> bool {
    // A zombie would still have /proc/<pid>; check its state too.
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => !s
            .rsplit(')')
            .next()
            .is_some_and(|r| r.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

fn hlog_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".hlog"))
        .collect()
}

/// min ≤ p50 ≤ p90 ≤ p99 ≤ p99.9 ≤ max, and min ≤ mean ≤ max (ns).
fn check_order(what: &str, s: &serde_json::Value) {
    let f = |k: &str| {
        s[k].as_f64()
            .unwrap_or_else(|| panic!("{what}.{k} is not a number: {s}"))
    };
    let chain = ["min_ns", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"];
    for w in chain.windows(2) {
        assert!(f(w[0]) <= f(w[1]), "{what}: {} > {}: {s}", w[0], w[1]);
    }
    assert!(
        f("min_ns") <= f("mean_ns") && f("mean_ns") <= f("max_ns"),
        "{what}: mean outside [min, max]: {s}"
    );
}

/// io's loop count against the measured window: io is paced by absolute
/// deadlines at `rate_hz`, so its iterations plus the periods it reports as
/// missed are rate_hz × duration_s within 15 % (the warm-up boundary and the
/// catch-up ticks after a host stall; measured here: 2076 to 2193 for 2000),
/// and iterations alone never exceed it by more than 15 %.
/// (The event-driven loops count samples received, which a loaded host
/// legitimately thins — reported as `lost` — so they get no such bound.)
fn check_counts(key: &str, run: &serde_json::Value, config: &serde_json::Value) {
    let duration_s = config["duration_s"].as_f64().unwrap();
    let l = &run["loops"]["io"];
    let rate = l["rate_hz"].as_f64().unwrap();
    let it = l["iterations"].as_f64().unwrap();
    let missed = l["missed_periods"].as_f64().unwrap();
    let want = rate * duration_s;
    eprintln!("runs[{key}].loops.io: {it} iterations, {missed} missed, rate x duration = {want}");
    assert!(
        it <= want * 1.15,
        "runs[{key}].loops.io: {it} iterations > {want} (rate x duration) + 15 %"
    );
    assert!(
        (it + missed - want).abs() <= want * 0.15,
        "runs[{key}].loops.io: {it} iterations + {missed} missed != {want} (rate x duration) within 15 %"
    );
}

/// The stage breakdown of sensor→motor: every stage histogram is there and
/// non-empty, the join found attitude's stamps for (nearly) every command io
/// recorded, no joined sample disagrees on the shared stamps, and the
/// per-sample stage sums are io's own sensor→motor values: recomputed here
/// from the raw stamp logs (`stages.io.csv`, `stages.attitude.csv`), each
/// joined sample's six stages are ≥ 0 and sum exactly to apply − measured,
/// and the `stage.sum` histogram has one value per such sample.
fn check_stages(key: &str, run: &serde_json::Value, hist: &Path) {
    let h = &run["histograms"];
    for name in [
        "stage.sensor_to_io_publish",
        "stage.io_publish_to_attitude_wake",
        "stage.attitude_wake_to_law_done",
        "stage.attitude_law_done_to_publish",
        "stage.attitude_publish_to_io_wake",
        "stage.io_wake_to_apply",
        "stage.sum",
    ] {
        let s = &h[name];
        assert!(
            s["count"].as_u64().unwrap_or(0) > 0,
            "runs[{key}].histograms.{name} missing or empty: {s}"
        );
        check_order(&format!("runs[{key}].{name}"), s);
    }
    let c = &run["stage_check"];
    let n = |k: &str| {
        c[k].as_u64()
            .unwrap_or_else(|| panic!("runs[{key}].stage_check.{k} missing: {c}"))
    };
    let e2e = h["e2e.sensor_to_motor"]["count"].as_u64().unwrap();
    assert_eq!(
        n("io_samples"),
        e2e,
        "io logs one row per sensor→motor sample: {c}"
    );
    assert_eq!(n("mismatched"), 0, "{c}");
    assert_eq!(n("out_of_order"), 0, "{c}");
    assert_eq!(n("sum_mismatches"), 0, "{c}");
    assert_eq!(n("overflow"), 0, "{c}");
    assert!(
        n("joined") as f64 >= 0.9 * e2e as f64,
        "runs[{key}]: only {} of {e2e} commands joined: {c}",
        n("joined")
    );
    assert_eq!(n("joined") + n("unmatched_io"), e2e, "{c}");
    assert_eq!(h["stage.sum"]["count"].as_u64().unwrap(), n("joined"));
    if n("unmatched_io") == 0 {
        // Same samples: the same distribution.
        for k in ["p50_ns", "p99_ns", "max_ns", "min_ns"] {
            assert_eq!(h["stage.sum"][k], h["e2e.sensor_to_motor"][k], "{k}");
        }
    }
    // Independent recomputation from the raw stamp logs.
    let rows = |f: &str, w: usize| -> Vec<Vec<u64>> {
        std::fs::read_to_string(hist.join(f))
            .unwrap_or_else(|e| panic!("{key}: {f}: {e}"))
            .lines()
            .filter(|l| !l.starts_with('#') && !l.is_empty())
            .map(|l| {
                let r: Vec<u64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                assert_eq!(r.len(), w, "{f}: {l}");
                r
            })
            .collect()
    };
    let att = rows("stages.attitude.csv", 6);
    let io = rows("stages.io.csv", 5);
    assert_eq!(io.len() as u64, e2e);
    let by: std::collections::HashMap<(u64, u64), &Vec<u64>> =
        att.iter().map(|a| ((a[0], a[5]), a)).collect();
    let mut checked = 0u64;
    for r in &io {
        let Some(a) = by.get(&(r[0], r[2])) else {
            continue;
        };
        let t = [a[1], a[2], a[3], a[4], a[5], r[3], r[4]];
        let stages: Vec<i128> = t.windows(2).map(|w| w[1] as i128 - w[0] as i128).collect();
        assert!(
            stages.iter().all(|d| *d >= 0),
            "{key}: stages {stages:?} of {r:?} / {a:?}"
        );
        assert_eq!(
            stages.iter().sum::<i128>(),
            r[4] as i128 - r[1] as i128,
            "{key}: stages of {r:?} do not sum to its sensor→motor value"
        );
        checked += 1;
    }
    assert_eq!(checked, n("joined"), "{key}");
}

/// The same-load baseline's flight (`OUT/event.loaded/`): the launcher
/// started vision and guidance but neither io nor attitude (stack.log,
/// processes.json — and both exited), vision and guidance worked as usual
/// (the flight log has poses and attitude setpoints, fed by the truths of
/// io's stand-in), and the ping-pong ran on the stack's own topics: the
/// recorder logged IMU samples and, for at least every measured round trip,
/// a command answering the IMU sample of its sequence number with that
/// sample's stamp. The report's process list and log counts are these.
fn check_loaded(l: &serde_json::Value, dir: &Path) {
    let flight = dir.join("flight");
    let log = std::fs::read_to_string(flight.join("stack.log")).unwrap();
    for role in ["vision", "guidance"] {
        assert!(
            log.contains(&format!("[launcher] started {role} pid")),
            "{role} not started:\n{log}"
        );
    }
    for role in ["io", "attitude"] {
        assert!(
            !log.contains(&format!("[launcher] started {role} pid")),
            "{role} started in the same-load flight:\n{log}"
        );
        assert!(
            !log.lines().any(|x| x.starts_with(&format!("[{role}]"))),
            "{role} logged in the same-load flight:\n{log}"
        );
    }
    let procs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(flight.join("processes.json")).unwrap())
            .unwrap();
    let mut names: Vec<&str> = procs
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    names.sort_unstable();
    assert_eq!(names, ["guidance", "vision"], "{procs}");
    assert_eq!(l["processes"], serde_json::json!(["guidance", "vision"]));
    for p in procs.as_array().unwrap() {
        let pid = p["pid"].as_u64().unwrap();
        assert!(
            pid > 0 && !pid_alive(pid),
            "event.loaded: {pid} still running"
        );
    }
    // Their bench hooks ran as in the stack run; io's and attitude's did not.
    let hist = dir.join("hist");
    assert!(hist.join("loop.vision.json").exists());
    assert!(hist.join("loop.guidance.json").exists());
    assert!(!hist.join("loop.io.json").exists());
    assert!(!hist.join("loop.attitude.json").exists());
    for p in ["vision", "guidance"] {
        assert!(
            l["loops"][p]["iterations"].as_u64().unwrap_or(0) > 0,
            "loaded loops.{p}: {l}"
        );
    }

    let msgs = kestrel_recorder::read_mcap(flight.join("flight.mcap")).unwrap();
    let count = |t: &str| msgs.iter().filter(|(topic, _, _)| topic == t).count() as u64;
    for t in [
        "/pose",
        "/attitude_setpoint",
        "/plant_truth",
        "/imu",
        "/actuator_command",
    ] {
        assert!(count(t) > 0, "no {t} in the same-load flight's log");
        assert_eq!(
            l["logged"][t.trim_start_matches('/')].as_u64(),
            Some(count(t)),
            "logged.{t}: {l}"
        );
    }
    let imu: std::collections::HashMap<u64, u64> =
        kestrel_system_tests::decoded::<kestrel_bus::msg::ImuSample>(&msgs, "/imu")
            .iter()
            .map(|m| (m.header.seq, m.header.stamp_ns))
            .collect();
    let cmds = kestrel_system_tests::decoded::<kestrel_bus::msg::ActuatorCommand>(
        &msgs,
        "/actuator_command",
    );
    let mut answering = 0u64;
    for c in &cmds {
        assert_eq!(c.armed, 1, "{c:?}");
        assert_eq!(c.header.source_seq, c.header.seq, "{c:?}");
        if let Some(stamp) = imu.get(&c.header.seq) {
            assert_eq!(*stamp, c.header.source_stamp_ns, "{c:?}");
            assert!(c.header.stamp_ns >= *stamp, "answered before sent: {c:?}");
            answering += 1;
        }
    }
    let measured = l["baseline"]["two_hop"]["count"].as_u64().unwrap();
    assert!(
        answering >= measured,
        "{answering} logged answers < {measured} measured round trips"
    );
}

#[test]
fn bench_short_run_writes_complete_report() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("bench");
    let json = tmp.path().join("report.json");
    let output = Command::new(fly_support::kestrel_bin())
        .current_dir(fly_support::repo())
        .args(["bench", "--config", "config/sitl.toml", "--duration-s", "2"])
        .args(["--warmup-s", "0.5", "--rt", "off"])
        .args(["--wait", "poll,sleep_spin,event"])
        .arg("--out")
        .arg(&out)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "kestrel bench failed: {}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        output.status
    );
    // Terminal table and ratio lines.
    for needle in [
        "p50 µs",
        "p99.9 µs",
        "lost",
        "e2e.sensor_to_motor",
        "== Ratios ==",
        "== Goals",
    ] {
        assert!(
            stdout.contains(needle),
            "{needle:?} missing from:\n{stdout}"
        );
    }

    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["schema"], "kestrel.bench.v1");
    for k in [
        "config",
        "message_bytes",
        "runs",
        "baselines",
        "ratios",
        "goals",
    ] {
        assert!(v.get(k).is_some(), "top-level key {k} missing");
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
        assert!(v["config"].get(k).is_some(), "config.{k} missing");
    }
    let summary_keys = [
        "p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns", "min_ns", "mean_ns", "count", "lost",
    ];
    let runs = v["runs"].as_array().unwrap();
    let keys: Vec<&str> = runs.iter().map(|r| r["key"].as_str().unwrap()).collect();
    assert_eq!(keys, ["poll", "sleep_spin", "event"]);
    let hops = [
        "hop.imu_to_attitude",
        "hop.actuator_to_io",
        "hop.pose_to_guidance",
        "hop.setpoint_to_attitude",
        "e2e.sensor_to_motor",
        "e2e.camera_to_motor",
    ];
    for run in runs {
        let key = run["key"].as_str().unwrap();
        for k in ["wait_strategy", "rt", "histograms", "loops"] {
            assert!(run.get(k).is_some(), "runs[{key}].{k} missing");
        }
        for k in ["requested", "applied", "detail"] {
            assert!(run["rt"].get(k).is_some(), "runs[{key}].rt.{k} missing");
        }
        let h = run["histograms"].as_object().unwrap();
        let mut names: Vec<String> = hops.iter().map(|s| s.to_string()).collect();
        for p in ["io", "attitude", "guidance", "vision"] {
            for l in ["period_error", "wake_late", "cpu"] {
                names.push(format!("loop.{p}.{l}"));
            }
        }
        for name in &names {
            let s = h
                .get(name)
                .unwrap_or_else(|| panic!("runs[{key}] has no histogram {name}"));
            for k in summary_keys {
                assert!(s.get(k).is_some(), "runs[{key}].{name}.{k} missing");
            }
            assert!(
                s["count"].as_u64().unwrap() > 0,
                "runs[{key}].{name} is empty"
            );
            check_order(&format!("runs[{key}].{name}"), s);
        }
        check_counts(key, run, &v["config"]);
        // Every setpoint guidance computed (one per pose) reached attitude's
        // law: with sleep_spin attitude reads its setpoint when its spin
        // window opens, not after the IMU sample lands; none may be lost.
        let count = |name: &str| h[name]["count"].as_u64().unwrap();
        let (poses, used) = (
            count("hop.pose_to_guidance"),
            count("hop.setpoint_to_attitude"),
        );
        assert!(
            used.abs_diff(poses) <= 2,
            "runs[{key}]: {used} setpoints used by attitude for {poses} poses taken by guidance"
        );
        check_stages(key, run, &out.join(key).join("hist"));
        let loops = run["loops"].as_object().unwrap();
        for p in ["io", "attitude", "guidance", "vision"] {
            let l = loops
                .get(p)
                .unwrap_or_else(|| panic!("runs[{key}].loops.{p} missing"));
            for k in [
                "rate_hz",
                "period_ns",
                "iterations",
                "overruns",
                "missed_periods",
                "unrecorded_hops",
            ] {
                assert!(l.get(k).is_some(), "runs[{key}].loops.{p}.{k} missing");
            }
            assert_eq!(l["unrecorded_hops"], 0, "wiring bug in {p}");
            // Wake-ups: every loop iteration follows a wait returning, so a
            // process wakes at least as often as it iterates (io also wakes
            // for commands between plant ticks), and a process that waits
            // on anything blocks in the kernel.
            for k in [
                "wakeups",
                "activity_s",
                "wakeups_per_s",
                "voluntary_switches_per_s",
                "involuntary_switches_per_s",
                "cpu_share",
            ] {
                assert!(l[k].is_number(), "runs[{key}].loops.{p}.{k} missing: {l}");
            }
            let f = |k: &str| l[k].as_f64().unwrap();
            let dur = v["config"]["duration_s"].as_f64().unwrap();
            assert!(
                f("activity_s") > 0.5 * dur && f("activity_s") <= dur + 1.0,
                "runs[{key}].loops.{p}: activity_s {} for a {dur} s run",
                f("activity_s")
            );
            assert!(
                f("wakeups") >= 0.9 * f("iterations"),
                "runs[{key}].loops.{p}: {} wake-ups < {} iterations",
                f("wakeups"),
                f("iterations")
            );
            let rate = f("iterations") / dur;
            assert!(
                f("wakeups_per_s") >= 0.8 * rate,
                "runs[{key}].loops.{p}: {} wake-ups/s below its loop rate {rate}",
                f("wakeups_per_s")
            );
            assert!(
                f("cpu_share") > 0.0 && f("cpu_share") <= 1.05,
                "runs[{key}].loops.{p}: CPU share {}",
                f("cpu_share")
            );
            if key == "event" {
                assert!(
                    f("voluntary_switches_per_s") > 0.5 * rate,
                    "runs[{key}].loops.{p}: event waits block: {l}"
                );
            }
        }
        // One .hlog per histogram in the run's directory.
        let files = hlog_files(&out.join(key).join("hist"));
        for name in &names {
            assert!(
                files.contains(&format!("{name}.hlog")),
                "{key}: {name}.hlog missing"
            );
        }
        // Plot of the run.
        for ext in ["svg", "png"] {
            let f = out.join(format!("latency_{key}.{ext}"));
            assert!(
                std::fs::metadata(&f).unwrap().len() > 0,
                "{} missing",
                f.display()
            );
        }
    }
    // Baselines: every transport for both waits, non-empty, with .hlog files.
    let b = v["baselines"].as_object().unwrap();
    let bfiles = hlog_files(&out.join("baselines"));
    for t in ["iceoryx2", "uds", "udp"] {
        for w in ["poll", "block"] {
            let k = format!("{t}.{w}");
            let e = b.get(&k).unwrap_or_else(|| panic!("baseline {k} missing"));
            for hop in ["one_hop", "two_hop"] {
                assert!(
                    e[hop]["count"].as_u64().unwrap() > 0,
                    "baseline {k}.{hop} empty"
                );
                assert!(
                    bfiles.contains(&format!("baseline.{k}.{hop}.hlog")),
                    "{k}.{hop}.hlog missing"
                );
            }
        }
    }
    assert!(
        v["ratios"]
            .as_object()
            .unwrap()
            .contains_key("poll.sensor_to_motor_vs_iceoryx2_two_hop")
    );
    // Timer lateness, measured before the runs, and the margin chosen from it.
    let t = &v["timer"];
    assert!(t["lateness"]["count"].as_u64().unwrap_or(0) >= 100, "{t}");
    check_order("timer.lateness", &t["lateness"]);
    assert_eq!(t["timer_slack_ns"], 1);
    let m = t["spin_margin_us"].as_u64().unwrap();
    assert!((50..=200).contains(&m), "margin {m} µs outside its clamp");
    assert!(out.join("timer.lateness.hlog").exists());
    // The same-load baseline of the event run: a raw iceoryx2 ping-pong
    // (blocking, like event waits) in place of io and attitude, measured
    // while vision, guidance and the recorder ran as in the stack run.
    let l = &v["loaded_baselines"]["event"];
    assert_eq!(l["baseline"]["transport"], "iceoryx2", "{l}");
    assert_eq!(l["baseline"]["wait"], "block", "{l}");
    assert_eq!(l["inside_flight"], true, "measured outside the flight: {l}");
    for hop in ["one_hop", "two_hop"] {
        assert!(l["baseline"][hop]["count"].as_u64().unwrap() > 0, "{l}");
        check_order(
            &format!("loaded_baselines.event.{hop}"),
            &l["baseline"][hop],
        );
    }
    assert!(v["loaded_baselines"].get("poll").is_none());
    check_loaded(l, &out.join("event.loaded"));
    let event_run = runs.iter().find(|r| r["key"] == "event").unwrap();
    let s2m = event_run["histograms"]["e2e.sensor_to_motor"].clone();
    for (name, stat) in [
        ("event.sensor_to_motor_vs_loaded_iceoryx2_two_hop", "p50_ns"),
        (
            "event.sensor_to_motor_p99_vs_loaded_iceoryx2_two_hop_p99",
            "p99_ns",
        ),
    ] {
        let r = &v["ratios"][name];
        let want = s2m[stat].as_f64().unwrap() / l["baseline"]["two_hop"][stat].as_f64().unwrap();
        let got = r["value"].as_f64().unwrap_or_else(|| panic!("{name}: {r}"));
        assert!((got - want).abs() <= 1e-9 * want, "{name}: {got} != {want}");
    }
    assert!(
        out.join("event.loaded")
            .join("baseline")
            .join("baseline.iceoryx2.block.two_hop.hlog")
            .exists()
    );
    let goals = v["goals"].as_array().unwrap();
    for g in goals {
        for k in [
            "name",
            "description",
            "value",
            "target",
            "comparison",
            "met",
        ] {
            assert!(g.get(k).is_some(), "goal key {k} missing");
        }
        // `met` is exactly `value <comparison> target` (null without a value).
        let target = g["target"].as_f64().unwrap();
        match g["value"].as_f64() {
            None => assert!(g["met"].is_null(), "goal without value has met: {g}"),
            Some(value) => {
                let want = match g["comparison"].as_str().unwrap() {
                    "<=" => value <= target,
                    ">=" => value >= target,
                    "<" => value < target,
                    c => panic!("unknown comparison {c} in {g}"),
                };
                assert_eq!(g["met"].as_bool(), Some(want), "goal {g}");
            }
        }
    }
    assert!(goals.iter().any(|g| g["name"] == "poll.poll_p99_us"));
    // The scheduled spin's "≥ 3× below UDS": UDS two hops over the
    // sleep_spin run's sensor→motor, p50 — polling UDS (the spin's
    // baseline) and blocking UDS (issue #16's own reading).
    let spin_run = runs.iter().find(|r| r["key"] == "sleep_spin").unwrap();
    let s2m = spin_run["histograms"]["e2e.sensor_to_motor"]["p50_ns"]
        .as_f64()
        .unwrap();
    for (goal, baseline) in [
        ("sleep_spin.sleep_spin_3x_below_uds", "uds.poll"),
        ("sleep_spin.sleep_spin_3x_below_uds_block", "uds.block"),
    ] {
        let g = goals
            .iter()
            .find(|g| g["name"] == goal)
            .unwrap_or_else(|| panic!("{goal} goal"));
        let want = v["baselines"][baseline]["two_hop"]["p50_ns"]
            .as_f64()
            .unwrap()
            / s2m;
        let got = g["value"].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-9 * want, "{g}: {got} != {want}");
        assert_eq!(g["target"].as_f64(), Some(3.0), "{g}");
    }

    // No process left behind: the flight processes of every run (pids in
    // processes.json) are gone.
    for key in ["poll", "sleep_spin", "event"] {
        let procs: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(key).join("flight").join("processes.json")).unwrap(),
        )
        .unwrap();
        let procs = procs.as_array().unwrap();
        assert_eq!(procs.len(), 4, "{key}: {procs:?}");
        for p in procs {
            let pid = p["pid"].as_u64().unwrap();
            assert!(
                pid > 0 && !pid_alive(pid),
                "{key}: process {pid} still running"
            );
        }
    }
}
