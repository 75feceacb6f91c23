//! Prerequisites of tests that need a peer program or a privilege the
//! project does not provide (pymavlink, root, `useradd`/`runuser`, the
//! independent reference files), checked so that a missing one can never
//! pass silently:
//!
//! - with env `CI` set (CI sets `CI=true`), every test that needs it
//!   **fails**, naming the prerequisite and the command that installs it;
//! - otherwise the test that needs it returns early with a `SKIPPED` line
//!   (captured by the harness), **and** the test named for the prerequisite
//!   (`prerequisite_<name>`, one per test binary that needs it, built with
//!   [`Prerequisite::assert_present`]) fails with the same message: the skip is visible as
//!   a failed test in the summary a person reads.
//!
//! One source file, used by the root system tests (`kestrel_system_tests::prereq`)
//! and included with `#[path]` by the crates' own test files
//! (`crates/kestrel-mavlink/tests/peers.rs`, `crates/kestrel-bus/tests/security.rs`),
//! so every binary applies the same rule.
#![allow(dead_code)]

use std::process::{Command, Stdio};

/// `true` when env `CI` is set to anything but empty, `0` or `false`.
pub fn ci() -> bool {
    std::env::var("CI").is_ok_and(|v| {
        let v = v.trim().to_ascii_lowercase();
        !(v.is_empty() || v == "0" || v == "false")
    })
}

/// A prerequisite and how to get it.
#[derive(Debug, Clone, Copy)]
pub struct Prerequisite {
    /// Short name, e.g. `pymavlink`.
    pub name: &'static str,
    /// What to run (or do) to provide it.
    pub fix: &'static str,
    /// `Ok(())` when present, else why not.
    pub check: fn() -> Result<(), String>,
}

impl Prerequisite {
    /// The message of a missing prerequisite.
    pub fn message(&self, why: &str) -> String {
        format!(
            "prerequisite `{}` missing: {why}; fix: {} (.ci/run does this)",
            self.name, self.fix
        )
    }

    /// For a test that needs it: `true` when present; when missing, panics
    /// if [`ci`] (a missing prerequisite fails CI), else prints `SKIPPED …`
    /// and returns `false` (the `prerequisite_<name>` test of the same
    /// binary fails visibly).
    pub fn available(&self) -> bool {
        match (self.check)() {
            Ok(()) => true,
            Err(why) => {
                let msg = self.message(&why);
                if ci() {
                    panic!("{msg} — CI is set, so this test fails instead of skipping");
                }
                eprintln!(
                    "SKIPPED: {msg} (test `prerequisite_{}` fails to show it)",
                    self.name
                );
                false
            }
        }
    }

    /// The body of the test named for the prerequisite: panics whenever it
    /// is missing (with or without CI), with the fix.
    pub fn assert_present(&self) {
        if let Err(why) = (self.check)() {
            panic!(
                "{} — the tests that need it were skipped",
                self.message(&why)
            );
        }
    }
}

/// `python3 -c "import pymavlink"` succeeds.
pub const PYMAVLINK: Prerequisite = Prerequisite {
    name: "pymavlink",
    fix: "python3 -m pip install pymavlink",
    check: check_pymavlink,
};

fn check_pymavlink() -> Result<(), String> {
    let out = Command::new("python3")
        .args(["-c", "import pymavlink"])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run python3 ({e})"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`python3 -c \"import pymavlink\"` failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// The tests run as root (uid 0).
pub const ROOT: Prerequisite = Prerequisite {
    name: "root",
    fix: "run the tests as root (sudo -E cargo test …; CI runs as root)",
    check: check_root,
};

fn check_root() -> Result<(), String> {
    // The effective uid: the second field of `Uid:` in /proc/self/status.
    let status = std::fs::read_to_string("/proc/self/status")
        .map_err(|e| format!("cannot read /proc/self/status ({e})"))?;
    let euid = status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .ok_or("no `Uid:` line in /proc/self/status")?;
    if euid == "0" {
        Ok(())
    } else {
        Err(format!("the tests run as uid {euid}, not root"))
    }
}

/// `useradd` and `runuser` (to create another user and run a probe as it).
pub const USER_TOOLS: Prerequisite = Prerequisite {
    name: "useradd_runuser",
    fix: "apt-get install -y passwd util-linux (provides useradd and runuser)",
    check: check_user_tools,
};

/// `true` when `name` is an executable in `PATH` (or `/usr/sbin`, `/sbin`).
pub fn tool_exists(name: &str) -> bool {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin".into(), "/sbin".into()])
        .any(|d| d.join(name).is_file())
}

fn check_user_tools() -> Result<(), String> {
    let missing: Vec<&str> = ["useradd", "runuser"]
        .into_iter()
        .filter(|t| !tool_exists(t))
        .collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(format!("not found in PATH: {}", missing.join(", ")))
    }
}

/// The repository root: the nearest ancestor of the including crate's
/// manifest directory that holds `Cargo.lock`.
pub fn repo_root() -> std::path::PathBuf {
    let here = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    here.ancestors()
        .find(|d| d.join("Cargo.lock").is_file())
        .unwrap_or(&here)
        .to_path_buf()
}

/// Where the independent references live: `../shared/reference` relative to
/// the repository root (CI checks `shared/` out beside the clone), or env
/// `KESTREL_REFERENCE_DIR` when set (a worktree elsewhere).
pub fn reference_dir() -> std::path::PathBuf {
    match std::env::var_os("KESTREL_REFERENCE_DIR") {
        Some(d) if !d.is_empty() => d.into(),
        _ => repo_root().join("../shared/reference"),
    }
}

/// `paper_section7.csv` of [`reference_dir`] (the independent numpy
/// reconstruction of the paper's Section 7 flight).
pub const PAPER_REFERENCE: Prerequisite = Prerequisite {
    name: "paper_reference",
    fix: "check out shared/ beside the repository (../shared/reference/paper_section7.csv) or set KESTREL_REFERENCE_DIR",
    check: check_paper_reference,
};

fn check_paper_reference() -> Result<(), String> {
    let p = reference_dir().join("paper_section7.csv");
    if p.is_file() {
        Ok(())
    } else {
        Err(format!("{} not found", p.display()))
    }
}

/// PX4's jMAVSim, as laid in `shared/sim/jmavsim/` (`run.sh`, its jar), and
/// a Java runtime to run it. The directory: env `KESTREL_JMAVSIM_DIR` when
/// set, else `../shared/sim/jmavsim` beside the repository.
pub const JMAVSIM: Prerequisite = Prerequisite {
    name: "jmavsim",
    fix: "apt-get install -y openjdk-17-jre-headless, and check out shared/ beside the repository (../shared/sim/jmavsim/run.sh) or set KESTREL_JMAVSIM_DIR",
    check: check_jmavsim,
};

/// Where jMAVSim's `run.sh` lives (see [`JMAVSIM`]).
pub fn jmavsim_dir() -> std::path::PathBuf {
    match std::env::var_os("KESTREL_JMAVSIM_DIR") {
        Some(d) if !d.is_empty() => d.into(),
        _ => repo_root().join("../shared/sim/jmavsim"),
    }
}

fn check_jmavsim() -> Result<(), String> {
    let d = jmavsim_dir();
    for f in ["run.sh", "jmavsim_run.jar"] {
        if !d.join(f).is_file() {
            return Err(format!("{} not found", d.join(f).display()));
        }
    }
    if !tool_exists("java") {
        return Err("`java` not found in PATH".into());
    }
    Ok(())
}

/// `/dev/cpu_dma_latency` (the kernel's CPU latency request) exists and opens
/// for writing (root).
pub const CPU_DMA_LATENCY: Prerequisite = Prerequisite {
    name: "cpu_dma_latency",
    fix: "run the tests as root on a Linux kernel with PM QoS (/dev/cpu_dma_latency; every distribution kernel has it)",
    check: check_cpu_dma_latency,
};

fn check_cpu_dma_latency() -> Result<(), String> {
    std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map(drop)
        .map_err(|e| format!("cannot open /dev/cpu_dma_latency for writing ({e})"))
}
