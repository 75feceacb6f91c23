//! Helpers of the `kestrel fly` system tests: find the built binary, run
//! flights with unique instances, inspect the run folder and the process table.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// target/<profile>/kestrel, next to this test's target/<profile>/deps/.
pub fn kestrel_bin() -> PathBuf {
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

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A bus instance name unique to this test process and `name`.
pub fn instance(name: &str) -> String {
    format!("t{}_{name}", std::process::id())
}

/// `kestrel fly --config CONFIG --out OUT --instance INSTANCE --no-plot EXTRA...`.
pub fn fly_cmd(config: &Path, out: &Path, instance: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(kestrel_bin());
    c.arg("fly")
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .arg("--instance")
        .arg(instance)
        .arg("--no-plot")
        .args(extra)
        .env_remove("RUST_BACKTRACE");
    c
}

/// Run a flight to the end.
pub fn fly(config: &Path, out: &Path, instance: &str, extra: &[&str]) -> Output {
    fly_cmd(config, out, instance, extra).output().unwrap()
}

/// `kestrel sim`.
pub fn sim(config: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(kestrel_bin())
        .arg("sim")
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

/// Panic with both streams unless the command succeeded.
pub fn assert_ok(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what} failed ({}):\n--- stdout\n{}\n--- stderr\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Pids of every process whose command line mentions `needle` (the unique
/// instance name), excluding this test process.
pub fn processes_mentioning(needle: &str) -> Vec<(u32, String)> {
    let me = std::process::id();
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&raw).replace('\0', " ");
        if cmd.contains(needle) {
            found.push((pid, cmd));
        }
    }
    found
}

/// `true` if `/proc/<pid>` exists and is not a zombie.
pub fn pid_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => !s
            .rsplit(')')
            .next()
            .is_some_and(|rest| rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// processes.json of a run folder.
pub fn processes_json(out: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(out.join("processes.json")).unwrap();
    serde_json::from_str::<serde_json::Value>(&text)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

/// summary.json of a run folder.
pub fn summary_json(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// Every pid in processes.json is gone, and no process mentions the instance.
pub fn assert_nothing_left(out: &Path, instance: &str) {
    let procs = processes_json(out);
    assert_eq!(procs.len(), 4, "{procs:?}");
    for p in &procs {
        let pid = p["pid"].as_u64().unwrap() as u32;
        assert!(pid > 0, "{p}");
        assert!(!pid_alive(pid), "process {p} is still running");
    }
    let left = processes_mentioning(instance);
    assert!(left.is_empty(), "processes left behind: {left:?}");
}

/// Poll `cond` every 20 ms until it holds or `timeout_s` passes (failure guard).
pub fn wait_for(timeout_s: f64, what: &str, mut cond: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !cond() {
        assert!(
            t0.elapsed().as_secs_f64() < timeout_s,
            "timed out after {timeout_s} s waiting for {what}"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A child's piped stdout, read on a thread as it comes. Read the whole of
/// it with [`Collected::all`] after the child exited: the thread may not
/// have read the last lines yet when `try_wait` already says it exited (a
/// CI rehearsal lost a flight's final report that way).
pub struct Collected {
    text: std::sync::Arc<std::sync::Mutex<String>>,
    done: std::sync::mpsc::Receiver<()>,
}

impl Collected {
    /// Start reading `child`'s stdout (spawned with `Stdio::piped()`).
    pub fn start(child: &mut std::process::Child) -> Self {
        use std::io::Read as _;
        let mut out = child.stdout.take().expect("stdout piped");
        let text = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let (tx, done) = std::sync::mpsc::channel();
        let t = text.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = out.read(&mut buf) {
                if n == 0 {
                    break;
                }
                t.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
            let _ = tx.send(());
        });
        Self { text, done }
    }

    /// What has been read so far.
    pub fn so_far(&self) -> String {
        self.text.lock().unwrap().clone()
    }

    /// Everything, once the pipe is closed (the command and every process
    /// that inherited its stdout have exited); fails after `timeout_s`.
    pub fn all(&self, timeout_s: f64) -> String {
        let end = self
            .done
            .recv_timeout(std::time::Duration::from_secs_f64(timeout_s));
        let text = self.so_far();
        assert!(
            end.is_ok(),
            "stdout still open {timeout_s} s later; so far:\n{text}"
        );
        text
    }
}
