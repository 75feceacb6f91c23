//! `[stack] root_dir` (issue 9): the launcher, every process and `kestrel goto`
//! of one instance use the configured private root directory (created 0700);
//! a `goto` looking in another root does not reach the stack.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};

/// Paths process `pid` holds open: file descriptors, memory maps, and the
/// bound paths of its Unix sockets (from /proc/net/unix).
fn open_paths(pid: u32) -> Vec<String> {
    let mut out = Vec::new();
    let mut socket_inodes = Vec::new();
    if let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) {
        for fd in fds.flatten() {
            let Ok(target) = std::fs::read_link(fd.path()) else {
                continue;
            };
            let t = target.to_string_lossy().into_owned();
            if let Some(inode) = t.strip_prefix("socket:[").and_then(|r| r.strip_suffix(']')) {
                socket_inodes.push(inode.to_string());
            } else if t.starts_with('/') {
                out.push(t);
            }
        }
    }
    if let Ok(maps) = std::fs::read_to_string(format!("/proc/{pid}/maps")) {
        for line in maps.lines() {
            if let Some(path) = line.split_whitespace().nth(5)
                && path.starts_with('/')
            {
                out.push(path.to_string());
            }
        }
    }
    if let Ok(unix) = std::fs::read_to_string("/proc/net/unix") {
        for line in unix.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() >= 8 && socket_inodes.iter().any(|i| i == f[6]) && f[7].starts_with('/') {
                out.push(f[7].to_string());
            }
        }
    }
    out.sort();
    out.dedup();
    out
}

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
    let log = Collected::start(&mut child);
    wait_for(60.0, "the launcher to start the processes", || {
        log.so_far().contains("processes (pid)")
    });
    let meta = std::fs::metadata(&root).expect("root_dir created");
    assert!(meta.is_dir());
    assert_eq!(meta.permissions().mode() & 0o777, 0o700, "root_dir is 0700");
    // Every flight process keeps its bus files under root_dir: each
    // iceoryx2 file or socket path any of them holds open lies under it,
    // and the instance's default root directory was never created.
    let default_root = kestrel_bus::private_root::default_root_dir(&inst);
    let procs: Vec<(u32, String)> = processes_mentioning(&inst)
        .into_iter()
        .filter(|(_, c)| c.contains("process "))
        .collect();
    assert!(procs.len() >= 4, "flight processes: {procs:?}");
    let root_canon = std::fs::canonicalize(&root).unwrap();
    let tmp_canon = std::fs::canonicalize(tmp.path()).unwrap();
    let under = |p: &str, d: &std::path::Path| p.starts_with(&*d.to_string_lossy());
    let mut held_in_root = 0;
    for (pid, cmd) in &procs {
        for p in open_paths(*pid) {
            // System files, the binary and the run folder / config are not
            // bus files; everything else must be under root_dir.
            let system = [
                "/usr/", "/lib", "/etc/", "/proc/", "/sys/", "/dev/", "/bin/", "/sbin/",
            ]
            .iter()
            .any(|s| p.starts_with(s));
            let own = p == kestrel_bin().to_string_lossy()
                || p.contains("/target/")
                || (under(&p, &tmp_canon) || under(&p, tmp.path()))
                    && !under(&p, &root_canon)
                    && !under(&p, &root);
            if system || own {
                continue;
            }
            assert!(
                under(&p, &root_canon) || under(&p, &root),
                "{cmd} (pid {pid}) holds {p} outside root_dir {}",
                root.display()
            );
            held_in_root += 1;
        }
    }
    assert!(held_in_root > 0, "no process holds a file under root_dir");
    assert!(
        !default_root.exists(),
        "the default root {} of the instance exists: some process used it",
        default_root.display()
    );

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
    // Exit 1 (runtime failure: nobody confirmed), not 2 (bad input) nor a
    // crash, and the reason said.
    let miss_err = String::from_utf8_lossy(&miss.stderr);
    assert_eq!(
        miss.status.code(),
        Some(1),
        "goto outside root_dir must fail with exit 1: {}\n{miss_err}",
        String::from_utf8_lossy(&miss.stdout)
    );
    assert!(
        miss_err.contains("no guidance process of instance"),
        "{miss_err}"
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
        log.all(30.0),
        String::from_utf8_lossy(&o.stderr)
    );
    for p in processes_json(&out) {
        assert_eq!(p["exit"], "exit status: 0", "{p}");
    }
}
