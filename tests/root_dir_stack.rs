//! `[stack] root_dir` (issue 9): the launcher, every process and `kestrel goto`
//! of one instance use the configured private root directory (created 0700);
//! a `goto` looking in another root does not reach the stack.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;
use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};

#[test]
fn configured_root_dir_is_shared_by_the_stack_and_goto() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("private-root");
    let base = std::fs::read_to_string(repo().join("config/sitl.toml")).unwrap();
    let text = base.replacen(
        "[stack]\n",
        &format!("[stack]\nroot_dir = {:?}\n", root.display().to_string()),
        1,
    );
    assert_ne!(text, base, "sitl.toml has a [stack] table");
    let cfg = tmp.path().join("stack.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = tmp.path().join("run");
    let inst = instance("rootdir");
    let mut child = fly_cmd(&cfg, &out, &inst, &["--duration-s", "12"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let log = Arc::new(Mutex::new(String::new()));
    let l = log.clone();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let mut g = l.lock().unwrap();
            g.push_str(&line);
            g.push('\n');
        }
    });
    wait_for(60.0, "the launcher to start the processes", || {
        log.lock().unwrap().contains("processes (pid)")
    });
    let meta = std::fs::metadata(&root).expect("root_dir created");
    assert!(meta.is_dir());
    assert_eq!(meta.permissions().mode() & 0o777, 0o700, "root_dir is 0700");

    // A goto in the default root of the instance finds no guidance.
    let miss = Command::new(kestrel_bin())
        .args([
            "goto",
            "1",
            "1",
            "1",
            "--instance",
            &inst,
            "--timeout-s",
            "1",
        ])
        .output()
        .unwrap();
    assert!(
        !miss.status.success(),
        "goto outside root_dir must not reach the stack: {}",
        String::from_utf8_lossy(&miss.stdout)
    );
    // With --config (its root_dir, and --instance for the test's unique name
    // via --root-dir) it is applied by guidance.
    let hit = Command::new(kestrel_bin())
        .args([
            "goto",
            "1",
            "1",
            "1",
            "--instance",
            &inst,
            "--timeout-s",
            "20",
        ])
        .arg("--root-dir")
        .arg(&root)
        .output()
        .unwrap();
    assert_ok(&hit, "kestrel goto --root-dir");
    assert!(String::from_utf8_lossy(&hit.stdout).contains("applied"));
    let o = child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "{}\n{}",
        log.lock().unwrap(),
        String::from_utf8_lossy(&o.stderr)
    );
    for p in processes_json(&out) {
        assert_eq!(p["exit"], "exit status: 0", "{p}");
    }
}
