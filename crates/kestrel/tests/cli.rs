//! Smoke tests of the `kestrel` binary (also makes cargo build it before the
//! workspace's system tests run).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

#[test]
fn help_lists_the_sim_subcommand() {
    let o = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("sim"));
}

#[test]
fn unknown_subcommand_is_a_usage_error() {
    let o = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .arg("frobnicate")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn bad_config_exits_2_with_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[vehicle]\nmass_kg = -1.0\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["sim", "--config"])
        .arg(&path)
        .arg("--out")
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("bad.toml"), "{stderr}");
}

#[test]
fn exit_code_mapping() {
    let cfg_err = kestrel_config::parse("nonsense = 1", "x.toml").unwrap_err();
    assert_eq!(
        kestrel::exit_code_for(&anyhow::Error::new(cfg_err)),
        kestrel::EXIT_CONFIG
    );
    assert_eq!(
        kestrel::exit_code_for(&anyhow::anyhow!("io")),
        kestrel::EXIT_FAILURE
    );
}
