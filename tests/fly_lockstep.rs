//! `kestrel fly --timing lockstep` really launches the four processes and
//! reproduces `kestrel sim` byte for byte (trajectory.csv and summary.json);
//! two lockstep flights are identical; a bad configuration starts nothing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;

fn read(p: &std::path::Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Fly `config` in lockstep for `duration` s and compare with `kestrel sim`.
fn lockstep_equals_sim(config: &str, duration: &str, name: &str, runs: usize) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = repo().join(config);
    let sim_out = tmp.path().join("sim");
    assert_ok(
        &sim(&cfg, &sim_out, &["--duration-s", duration]),
        "kestrel sim",
    );
    let want_csv = read(&sim_out.join("trajectory.csv"));
    let want_json = read(&sim_out.join("summary.json"));
    for run in 0..runs {
        let out = tmp.path().join(format!("fly{run}"));
        let inst = instance(&format!("{name}{run}"));
        let o = fly(
            &cfg,
            &out,
            &inst,
            &["--timing", "lockstep", "--duration-s", duration],
        );
        assert_ok(&o, "kestrel fly");
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(stdout.contains(" 0 lost by the recorder"), "{stdout}");
        let csv = read(&out.join("trajectory.csv"));
        assert!(
            csv == want_csv,
            "run {run}: trajectory.csv of the lockstep flight differs from kestrel sim ({} vs {} bytes)",
            csv.len(),
            want_csv.len()
        );
        assert_eq!(
            String::from_utf8_lossy(&read(&out.join("summary.json"))),
            String::from_utf8_lossy(&want_json),
            "run {run}: summary.json differs"
        );
        // The log is written raw during the flight and compressed after it
        // (every lockstep flight here is short enough): zstd chunks, every
        // message the launcher counted, no temporary file left.
        assert!(stdout.contains("compressed after it"), "{stdout}");
        let mcap = out.join("flight.mcap");
        let log = kestrel_recorder::read_mcap_log(&mcap).unwrap();
        assert!(log.complete && log.finished, "{:?}", log.stopped_by);
        let counted = format!("({} messages,", log.messages.len());
        assert!(stdout.contains(&counted), "{counted} not in {stdout}");
        let bytes = std::fs::read(&mcap).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
        assert!(
            summary
                .chunk_indexes
                .iter()
                .all(|c| c.compression == "zstd"),
            "chunks not all zstd"
        );
        if config == "config/paper.toml" {
            // Every stage runs at every tick (1 kHz): the report's counters
            // are each process's final status (published as it stops).
            let ticks: u64 = duration.parse::<u64>().unwrap() * 1000;
            let procs: serde_json::Value =
                serde_json::from_slice(&read(&out.join("processes.json"))).unwrap();
            for p in procs.as_array().unwrap() {
                assert_eq!(p["loops"].as_u64(), Some(ticks), "{p}");
            }
        }
        if config == "config/paper.toml" && duration == "30" {
            // Issue #16: the 30 s lockstep paper flight's log is at most 15 MB.
            assert!(bytes.len() <= 15_000_000, "{} bytes", bytes.len());
        }
        let left: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("compressing"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
        assert!(out.join("stack.log").exists());
        assert_nothing_left(&out, &inst);
    }
}

#[test]
fn paper_lockstep_equals_sim_and_repeats_bit_for_bit() {
    // Two flights, each compared with the same sim output: they are equal to each other too.
    lockstep_equals_sim("config/paper.toml", "5", "paper5_", 2);
}

#[test]
fn sitl_lockstep_equals_sim() {
    // sitl.toml is a realtime config: --timing lockstep overrides it.
    lockstep_equals_sim("config/sitl.toml", "30", "sitl30_", 1);
}

#[test]
fn x4flyer_lockstep_equals_sim() {
    // IMU every 6 ticks, camera every 70: guidance has nothing due at 69 of
    // 70 ticks and the lockstep driver skips it there.
    lockstep_equals_sim("config/x4flyer.toml", "10", "x4f10_", 1);
}

#[test]
fn raw_imu_lockstep_equals_sim() {
    // The raw IMU and the attitude estimator across the four processes.
    lockstep_equals_sim("config/sitl_raw.toml", "5", "raw5_", 1);
}

#[test]
fn paper_full_30_s_lockstep_equals_sim() {
    lockstep_equals_sim("config/paper.toml", "30", "paper30_", 1);
}

#[test]
fn bad_config_starts_no_process() {
    let tmp = tempfile::tempdir().unwrap();
    let inst = instance("badcfg");
    let text = std::fs::read_to_string(repo().join("config/sitl.toml"))
        .unwrap()
        .replace("mass_kg = 2.5", "mass_kg = -2.5");
    let bad = tmp.path().join("bad_mass.toml");
    std::fs::write(&bad, text).unwrap();
    let out = tmp.path().join("run");
    let o = fly(&bad, &out, &inst, &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("bad_mass.toml"), "{stderr}");
    assert!(stderr.contains("vehicle.mass_kg"), "{stderr}");
    assert!(!out.exists(), "a run folder was created for a bad config");
    assert!(processes_mentioning(&inst).is_empty());
    assert!(!String::from_utf8_lossy(&o.stdout).contains("processes (pid)"));

    // A bad override is a bad config too.
    let out2 = tmp.path().join("run2");
    let o = fly(
        &repo().join("config/paper.toml"),
        &out2,
        &inst,
        &["--duration-s", "-1"],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("scenario.duration_s"), "{stderr}");
    assert!(!out2.exists());
    assert!(processes_mentioning(&inst).is_empty());
}

#[test]
fn log_acks_records_every_stage_ack_and_the_default_log_has_none() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = repo().join("config/paper.toml");
    let mut acks_by_run = Vec::new();
    for (run, extra) in [(0, None), (1, Some("--log-acks"))] {
        let out = tmp.path().join(format!("fly{run}"));
        let inst = instance(&format!("acks{run}"));
        let mut args = vec!["--timing", "lockstep", "--duration-s", "0.5"];
        args.extend(extra);
        let o = fly(&cfg, &out, &inst, &args);
        assert_ok(&o, "kestrel fly");
        let log = kestrel_recorder::read_mcap_log(out.join("flight.mcap")).unwrap();
        let acks: Vec<_> = log
            .messages
            .iter()
            .filter(|m| m.topic.contains("lockstep_ack"))
            .collect();
        acks_by_run.push(acks.len());
        if extra.is_some() {
            // paper.toml runs every stage at every tick: vision, guidance and
            // attitude each acknowledge all 500 ticks.
            let mut per_process = std::collections::BTreeMap::new();
            for m in &acks {
                *per_process
                    .entry(m.value["process"].as_u64().unwrap())
                    .or_insert(0) += 1;
            }
            let want: std::collections::BTreeMap<u64, usize> = [
                kestrel_bus::msg::process_id::VISION,
                kestrel_bus::msg::process_id::GUIDANCE,
                kestrel_bus::msg::process_id::ATTITUDE,
            ]
            .into_iter()
            .map(|p| (u64::from(p), 500))
            .collect();
            assert_eq!(per_process, want);
            let stdout = String::from_utf8_lossy(&o.stdout);
            assert!(stdout.contains("1500 lockstep acks logged"), "{stdout}");
        }
        assert_nothing_left(&out, &inst);
    }
    assert_eq!(acks_by_run[0], 0, "acks in a default log");
}
