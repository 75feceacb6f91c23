//! Runs the built `kestrel` binary: `kestrel sim` output files, and bad
//! configurations giving exit code 2 with a message naming the file and field.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// target/<profile>/kestrel, next to this test's target/<profile>/deps/ directory.
fn kestrel_bin() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().and_then(Path::parent).unwrap();
    let bin = profile_dir.join(format!("kestrel{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} not found: build the workspace first (`cargo build --workspace` or `cargo test --workspace`)",
        bin.display()
    );
    bin
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sim(config: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(kestrel_bin())
        .arg("sim")
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(extra)
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap()
}

const REQUIRED_COLUMNS: &str = "t_s,xi1_m,xi2_m,xi3_m,phi_deg,theta_deg,psi_deg,phid_deg,thetad_deg,psid_deg,thrust_n,gamma1_nm,gamma2_nm,gamma3_nm";

#[test]
fn sim_writes_trajectory_and_summary() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run/nested");
    let o = sim(
        &repo().join("config/paper.toml"),
        &out,
        &["--duration-s", "6"],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("final position error"), "{stdout}");
    assert!(stdout.contains("real time"), "{stdout}");

    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with(REQUIRED_COLUMNS), "{header}");
    let ncols = header.split(',').count();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 601, "rows every 10 ms over 6 s");
    assert!(rows.iter().all(|r| r.len() == ncols));
    assert_eq!(&rows[0][1..4], &[4.0, -5.0, 1.5], "xi(0) = chi(0) - chi_d");
    assert!((rows[600][0] - 6.0).abs() < 1e-9);

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for key in ["thrust_n", "gamma1_nm", "gamma2_nm", "gamma3_nm"] {
        assert!(
            json[key]["min"].is_f64() && json[key]["max"].is_f64(),
            "{key}: {json}"
        );
    }
    let e = &json["position_error_norm_m"];
    assert!(e["at_5_s"].is_f64(), "{json}");
    for late in ["at_10_s", "at_20_s", "at_30_s"] {
        assert!(
            e[late].is_null(),
            "{late} must be null for a 6 s run: {json}"
        );
    }
    assert!(
        json["settle_time_s"].is_null(),
        "not settled after 6 s: {json}"
    );
    let f = &json["final_state"];
    for key in [
        "position_m",
        "velocity_mps",
        "euler_deg",
        "angular_rate_rps",
    ] {
        assert_eq!(f[key].as_array().map(Vec::len), Some(3), "{key}: {json}");
    }
    assert!((f["t_s"].as_f64().unwrap() - 6.0).abs() < 1e-9);
}

/// Apply `edit` to config/paper.toml, run, expect exit 2 and `field` named.
fn expect_config_error(name: &str, edit: impl Fn(&str) -> String, field: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("config/paper.toml")).unwrap();
    let edited = edit(&text);
    assert_ne!(edited, text, "{name}: test edit did nothing");
    let path = tmp.path().join(format!("{name}.toml"));
    std::fs::write(&path, edited).unwrap();
    let o = sim(&path, &tmp.path().join("out"), &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{name}: {stderr}");
    assert!(
        stderr.contains(&*path.to_string_lossy()),
        "{name}: file not named: {stderr}"
    );
    assert!(
        stderr.contains(field),
        "{name}: field {field} not named: {stderr}"
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "{name}: {stderr}"
    );
    assert!(
        !tmp.path().join("out").exists(),
        "{name}: no output on error"
    );
}

#[test]
fn bad_configs_exit_2_naming_file_and_field() {
    expect_config_error(
        "unknown_key",
        |t| t.replace("kx = 0.1", "kx = 0.1\nkxx = 1.0"),
        "position.kxx",
    );
    expect_config_error(
        "wrong_type",
        |t| t.replace("kx = 0.1", "kx = \"0.1\""),
        "position.kx",
    );
    expect_config_error(
        "negative_gain",
        |t| t.replace("k1 = 0.41", "k1 = -0.41"),
        "position.k1",
    );
    expect_config_error(
        "epsilon",
        |t| t.replace("epsilon = 0.3", "epsilon = 1.3"),
        "attitude.epsilon",
    );
    expect_config_error(
        "rate",
        |t| t.replacen("rate_hz = 1000.0", "rate_hz = 300.0", 1),
        "imu.rate_hz",
    );
    expect_config_error(
        "latency",
        |t| t.replacen("latency_ms = 0.0", "latency_ms = 0.5", 2),
        "imu.latency_ms",
    );
}

#[test]
fn missing_config_file_and_bad_duration_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let o = sim(&tmp.path().join("nope.toml"), &tmp.path().join("out"), &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope.toml"));
    let o = sim(
        &repo().join("config/paper.toml"),
        &tmp.path().join("out"),
        &["--duration-s", "-1"],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("scenario.duration_s"), "{stderr}");
}

/// The pre-flight gate's certificate search is cached per (kestrel, config):
/// the second run reads ε* from the cache, says so, and decides and flies
/// exactly as the first; an empty KESTREL_CACHE_DIR turns the cache off.
#[test]
fn the_gate_caches_epsilon_star_per_config_and_flies_the_same() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let cfg = repo().join("config/paper.toml");
    let run = |name: &str, cache_dir: &Path| {
        let out = tmp.path().join(name);
        let o = Command::new(kestrel_bin())
            .args(["sim", "--duration-s", "1", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .env("KESTREL_CACHE_DIR", cache_dir)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        let line = stdout
            .lines()
            .find(|l| l.starts_with("certify: "))
            .unwrap_or_else(|| panic!("no certify line in {stdout}"))
            .to_string();
        (line, std::fs::read(out.join("trajectory.csv")).unwrap())
    };
    let (first, csv1) = run("a", &cache);
    let (second, csv2) = run("b", &cache);
    let (off, _) = run("c", Path::new(""));
    let cached = ", from the cache of this kestrel and config";
    assert!(!first.contains(cached), "{first}");
    assert!(second.contains(cached), "{second}");
    assert_eq!(
        second.replace(cached, ""),
        first,
        "same verdict, same epsilon*"
    );
    assert_eq!(off, first, "no cache with KESTREL_CACHE_DIR empty");
    assert!(csv1 == csv2, "the flights differ");
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1);
}
