//! How `kestrel fly` ends, as a script sees it: the exit codes of an
//! interrupted flight (SIGINT → 130, SIGTERM → 143, a second signal does not
//! skip the cleanup), a full disk (exit 3 "data incomplete", the event on
//! the live line and in stack.log, the final report says what is missing and
//! since when, the small files are complete, the flight log is a prefix that
//! the Python `mcap` reader opens), and `kestrel record` as its own process
//! (a previous unfinished log in its run folder is recovered at start).
//! Lockstep flights only: no wall-clock timing is asserted.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

const SIGINT: i32 = 2;
const SIGTERM: i32 = 15;

fn signal(child: &Child, sig: i32) {
    // SAFETY: plain kill(2) on our own child.
    let rc = unsafe { libc_kill(child.id() as i32, sig) };
    assert_eq!(rc, 0);
}

/// Spawn a command with stdout collected as it comes.
fn spawn_collect(mut cmd: Command) -> (Child, Collected) {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let text = Collected::start(&mut child);
    (child, text)
}

fn wait_exit(child: &mut Child, timeout_s: f64) -> std::process::ExitStatus {
    let mut status = None;
    wait_for(timeout_s, "the command to exit", || {
        status = child.try_wait().unwrap();
        status.is_some()
    });
    status.unwrap()
}

fn stderr_of(child: &mut Child) -> String {
    let mut s = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut s);
    }
    s
}

/// A long lockstep flight, interrupted by `signals` once io has started
/// flying: the exit code, the message, and a complete cleanup.
fn interrupt_lockstep(name: &str, signals: &[i32], want_code: i32, want_name: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let inst = instance(name);
    let cmd = fly_cmd(
        &repo().join("config/paper.toml"),
        &out,
        &inst,
        &["--timing", "lockstep", "--duration-s", "600"],
    );
    let (mut child, text) = spawn_collect(cmd);
    let log = out.join("stack.log");
    wait_for(60.0, "the lockstep flight to start", || {
        std::fs::read_to_string(&log).is_ok_and(|l| l.contains("lockstep flight starts"))
    });
    // ... and has flown: the recorder streamed trajectory rows past t = 0 (a
    // signal within the first 10 ms of simulated time, 0.3 ms of wall time,
    // left a summary of duration 0 once in a CI rehearsal).
    let csv_path = out.join("trajectory.csv");
    wait_for(60.0, "the first trajectory rows", || {
        std::fs::read_to_string(&csv_path).is_ok_and(|c| c.lines().count() >= 3)
    });
    for s in signals {
        signal(&child, *s);
    }
    let status = wait_exit(&mut child, 60.0);
    let stderr = stderr_of(&mut child);
    let stdout = text.all(30.0);
    assert_eq!(
        status.code(),
        Some(want_code),
        "{status}\n--- stdout\n{stdout}\n--- stderr\n{stderr}"
    );
    assert!(
        stdout.contains(&format!("interrupted ({want_name})")),
        "{stdout}"
    );
    // The cleanup ran: files written, processes stopped in order and reaped.
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert!(csv.lines().count() > 1, "no trajectory rows:\n{csv}");
    let s = summary_json(&out);
    assert!(s["duration_s"].as_f64().unwrap() > 0.0, "{s}");
    assert_nothing_left(&out, &inst);
}

#[test]
fn sigint_exits_130_after_a_clean_stop() {
    interrupt_lockstep("int130", &[SIGINT], 130, "SIGINT");
}

#[test]
fn sigterm_exits_143_after_a_clean_stop() {
    interrupt_lockstep("term143", &[SIGTERM], 143, "SIGTERM");
}

#[test]
fn a_second_signal_does_not_skip_the_cleanup() {
    interrupt_lockstep("term2x", &[SIGTERM, SIGTERM], 143, "SIGTERM");
}

/// A tmpfs of `size` mounted at a new folder; unmounted on drop.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    /// `None` (with a visible message; a failure under `CI`) if it cannot be mounted.
    fn mount(parent: &Path, size: &str) -> Option<Self> {
        let dir = parent.join("disk");
        std::fs::create_dir_all(&dir).unwrap();
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .output();
        match o {
            Ok(o) if o.status.success() => Some(Self { dir }),
            other => {
                let why = format!(
                    "cannot mount a {size} tmpfs (needs root): {:?}",
                    other.map(|o| String::from_utf8_lossy(&o.stderr).to_string())
                );
                assert!(std::env::var_os("CI").is_none(), "{why}");
                eprintln!("SKIPPED full-disk test: {why}");
                None
            }
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir).status();
    }
}

/// Messages the Python `mcap` reader reads from a log without a footer
/// (its stream reader, stopping at the end of the valid prefix), or `None`
/// if the package is missing (a failure under `CI`).
fn python_mcap_messages(path: &Path) -> Option<u64> {
    let script = r#"
import sys
from mcap.stream_reader import StreamReader
from mcap.records import Message
n = 0
with open(sys.argv[1], "rb") as f:
    try:
        for record in StreamReader(f).records:
            if isinstance(record, Message):
                n += 1
    except Exception as e:  # the end of a prefix without footer
        print("stopped:", type(e).__name__, file=sys.stderr)
print(n)
"#;
    let o = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(path)
        .output()
        .unwrap();
    if !o.status.success() {
        let why = format!(
            "python3 mcap reader unavailable (pip install mcap): {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(std::env::var_os("CI").is_none(), "{why}");
        eprintln!("SKIPPED the Python mcap check: {why}");
        return None;
    }
    Some(String::from_utf8_lossy(&o.stdout).trim().parse().unwrap())
}

#[test]
fn a_full_disk_is_an_event_the_flight_goes_on_and_the_exit_code_is_3() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(disk) = Tmpfs::mount(tmp.path(), "2m") else {
        return;
    };
    let cfg = repo().join("config/paper.toml");
    let sim_out = tmp.path().join("sim");
    assert_ok(&sim(&cfg, &sim_out, &["--duration-s", "5"]), "kestrel sim");
    let want_csv = std::fs::read_to_string(sim_out.join("trajectory.csv")).unwrap();
    let want_json = std::fs::read_to_string(sim_out.join("summary.json")).unwrap();

    let out = disk.dir.join("run");
    let inst = instance("fulldisk");
    let o = fly(
        &cfg,
        &out,
        &inst,
        &["--timing", "lockstep", "--duration-s", "5"],
    );
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    let all = format!("--- stdout\n{stdout}\n--- stderr\n{stderr}");
    assert_eq!(o.status.code(), Some(3), "{all}");
    // The event on the live line, as it happened, and in the final report.
    let live = stdout
        .lines()
        .find(|l| l.contains("recorder: flight.mcap: not written since"))
        .unwrap_or_else(|| panic!("no live recorder event:\n{all}"));
    assert!(live.contains("the flight continues"), "{live}");
    assert!(
        live.contains("No space left on device") || live.contains("os error 28"),
        "{live}"
    );
    assert!(stdout.contains("data incomplete:"), "{all}");
    let report_line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with("flight.mcap: not written since"))
        .unwrap_or_else(|| panic!("no final data-loss line:\n{all}"));
    assert!(report_line.contains("item(s) lost"), "{report_line}");
    // The flight itself completed: the whole trajectory reached the recorder.
    assert!(stdout.contains("flew 5.000 s of simulated time"), "{all}");
    let log = std::fs::read_to_string(out.join("stack.log")).unwrap();
    assert!(
        log.contains("recorder: flight.mcap: not written since"),
        "{log}"
    );

    // trajectory.csv and summary.json: whatever was written is a clean
    // prefix of kestrel sim's; what did not fail is complete.
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert!(
        want_csv.starts_with(&csv),
        "trajectory.csv is not a prefix of sim's"
    );
    assert!(csv.ends_with('\n') && csv.lines().count() > 1, "{csv}");
    if stdout.contains("trajectory.csv: not written") {
        eprintln!(
            "trajectory.csv failed too: {} of {} bytes",
            csv.len(),
            want_csv.len()
        );
    } else {
        assert_eq!(csv.len(), want_csv.len(), "trajectory.csv incomplete");
    }
    let json = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let _: serde_json::Value = serde_json::from_str(&json).unwrap();
    if !stdout.contains("summary.json: not written") {
        assert_eq!(json, want_json, "summary.json differs from kestrel sim's");
    }
    assert!(!out.join(".reserve").exists(), "the reserve file was left");

    // The flight log is a prefix of complete chunks: the Python reader
    // reads its messages, our tolerant reader agrees on the count.
    let mcap = out.join("flight.mcap");
    let ours = kestrel_recorder::read_mcap_log(&mcap).unwrap();
    assert!(!ours.complete);
    assert!(!ours.messages.is_empty());
    if let Some(n) = python_mcap_messages(&mcap) {
        assert_eq!(n, ours.messages.len() as u64);
    }
    assert_nothing_left(&out, &inst);
}

#[test]
fn record_runs_as_its_own_process_and_recovers_a_previous_log() {
    let tmp = tempfile::tempdir().unwrap();
    let inst = instance("recproc");
    let dir = tmp.path().join("rec");
    std::fs::create_dir_all(&dir).unwrap();
    // A previous recorder's unfinished log: a flight's log cut mid-file.
    let fly_out = tmp.path().join("fly");
    let o = fly(
        &repo().join("config/paper.toml"),
        &fly_out,
        &instance("recsrc"),
        &["--timing", "lockstep", "--duration-s", "2"],
    );
    assert_ok(&o, "kestrel fly");
    let full = std::fs::read(fly_out.join("flight.mcap")).unwrap();
    std::fs::write(dir.join("flight.mcap"), &full[..full.len() * 2 / 3]).unwrap();
    std::fs::write(dir.join("stack.log"), b"old log\n").unwrap();

    let mut cmd = Command::new(kestrel_bin());
    cmd.arg("record")
        .arg("--config")
        .arg(repo().join("config/paper.toml"))
        .arg("--instance")
        .arg(&inst)
        .arg("--out")
        .arg(&dir);
    let (mut child, text) = spawn_collect(cmd);
    wait_for(30.0, "the recorder to start", || {
        text.so_far().contains("kestrel record: instance")
    });
    signal(&child, SIGTERM);
    let status = wait_exit(&mut child, 30.0);
    let stdout = text.all(30.0);
    let stderr = stderr_of(&mut child);
    assert_eq!(status.code(), Some(0), "{stdout}\n{stderr}");
    assert!(stdout.contains("stopped by SIGTERM"), "{stdout}");
    assert!(
        stdout.contains("kept the previous run's files in"),
        "{stdout}"
    );
    let prev: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("previous-")
        })
        .collect();
    assert_eq!(prev.len(), 1, "{prev:?}");
    let p = &prev[0];
    assert_eq!(std::fs::read(p.join("stack.log")).unwrap(), b"old log\n");
    let recovered = kestrel_recorder::read_mcap_log(p.join("flight.recovered.mcap")).unwrap();
    assert!(recovered.complete, "the recovered log is a clean file");
    let cut = kestrel_recorder::read_mcap_log(p.join("flight.mcap")).unwrap();
    assert!(!cut.complete);
    assert_eq!(recovered.messages.len(), cut.messages.len());
    assert!(!recovered.messages.is_empty());
    // The new run: a clean (empty) log and the trajectory header.
    assert!(
        kestrel_recorder::read_mcap_log(dir.join("flight.mcap"))
            .unwrap()
            .complete
    );
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    assert!(csv.starts_with("t_s,"), "{csv}");
    assert!(processes_mentioning(&inst).is_empty());
}
