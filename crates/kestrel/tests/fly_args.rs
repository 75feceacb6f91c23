//! Argument and configuration checks of `kestrel fly`, `kestrel goto` and the
//! process command line (no processes are started here).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel::cmd::goto::{GotoArgs, validate, wrap_yaw_rad};
use kestrel::process::{Role, TimingArg, load_config};
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo_config(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name)
}

fn goto(x: f64, y: f64, z: f64, yaw: f64) -> GotoArgs {
    GotoArgs {
        x,
        y,
        z,
        yaw_deg: yaw,
        instance: Some("x".into()),
        config: PathBuf::from("unused.toml"),
        root_dir: None,
        timeout_s: 1.0,
    }
}

#[test]
fn goto_refuses_non_finite_and_absurd_values() {
    assert!(validate(&goto(1.0, -2.0, 0.5, 90.0)).is_ok());
    for bad in [
        goto(f64::NAN, 0.0, 0.0, 0.0),
        goto(0.0, f64::INFINITY, 0.0, 0.0),
        goto(0.0, 0.0, 1e6, 0.0),
        goto(0.0, 0.0, 0.0, f64::NAN),
    ] {
        let e = validate(&bad).unwrap_err().to_string();
        assert!(e.contains("must be"), "{e}");
    }
}

#[test]
fn yaw_is_wrapped_into_minus_pi_pi() {
    for (deg, want) in [
        (0.0, 0.0),
        (180.0, 180.0),
        (-180.0, 180.0),
        (270.0, -90.0),
        (-450.0, -90.0),
    ] {
        let got = wrap_yaw_rad(deg).to_degrees();
        assert!((got - want).abs() < 1e-9, "{deg} -> {got}, want {want}");
        let r = wrap_yaw_rad(deg);
        assert!(r > -std::f64::consts::PI && r <= std::f64::consts::PI + 1e-12);
    }
}

#[test]
fn overrides_are_applied_and_validated() {
    let cfg = load_config(
        &repo_config("sitl.toml"),
        Some("abc_1"),
        Some(TimingArg::Lockstep),
        Some(2.5),
    )
    .unwrap();
    assert_eq!(cfg.stack.instance, "abc_1");
    assert_eq!(cfg.stack.timing, kestrel_config::Timing::Lockstep);
    assert_eq!(cfg.duration_ticks(), 2500);
    let e = load_config(&repo_config("sitl.toml"), Some("bad name"), None, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("stack.instance") && e.contains("sitl.toml"),
        "{e}"
    );
    let e = load_config(&repo_config("paper.toml"), None, None, Some(f64::NAN))
        .unwrap_err()
        .to_string();
    assert!(e.contains("scenario.duration_s"), "{e}");
}

#[test]
fn arm_timeout_is_validated() {
    let text = std::fs::read_to_string(repo_config("sitl.toml")).unwrap();
    let bad = text.replace("[stack]\n", "[stack]\narm_timeout_s = 0.0\n");
    let e = kestrel_config::parse(&bad, "x.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("stack.arm_timeout_s"), "{e}");
    let ok = text.replace("[stack]\n", "[stack]\narm_timeout_s = 2.0\n");
    assert_eq!(
        kestrel_config::parse(&ok, "x.toml")
            .unwrap()
            .stack
            .arm_timeout_s,
        2.0
    );
}

#[test]
fn roles_round_trip_and_rates_follow_the_config() {
    let cfg = load_config(&repo_config("sitl.toml"), None, None, None).unwrap();
    for r in Role::STOP_ORDER {
        assert_eq!(Role::from_id(r.id()), Some(r));
    }
    assert_eq!(Role::STOP_ORDER[0], Role::Attitude, "motors stop first");
    assert_eq!(Role::Io.configured_rate_hz(&cfg), 1000.0);
    assert_eq!(Role::Attitude.configured_rate_hz(&cfg), 500.0);
    assert_eq!(Role::Vision.configured_rate_hz(&cfg), 31.25);
}

#[test]
fn process_binary_rejects_a_bad_config_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, "[vehicle]\nmass_kg = -1.0\n").unwrap();
    for bin in [
        env!("CARGO_BIN_EXE_kestrel-io"),
        env!("CARGO_BIN_EXE_kestrel-vision"),
    ] {
        let o = Command::new(bin).arg("--config").arg(&p).output().unwrap();
        assert_eq!(
            o.status.code(),
            Some(2),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let o = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["process", "attitude", "--config"])
        .arg(&p)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn goto_without_a_stack_times_out_with_an_error() {
    let o = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["goto", "1", "2", "-3", "--timeout-s", "0.3"])
        .arg("--instance")
        .arg(format!("nostack_{}", std::process::id()))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("confirmed"));
}
