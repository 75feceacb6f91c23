//! `kestrel fly --sim-command CMD`: the external simulator of an `[io] backend
//! = "px4_sim"` flight, started by the launcher before the stack and stopped
//! after it.
//!
//! `CMD` runs as `sh -c CMD` in a process group of its own (so a wrapper
//! script and the simulator it starts go together), with stdout and stderr
//! appended to `sim.log` in the run folder. At the end of the flight (and if
//! the launcher unwinds early) the group gets SIGTERM, then SIGKILL after
//! the grace period. The io process connects with its own retry
//! (`io.px4_sim.connect_timeout_ms`), so no wait for the simulator's port is
//! needed here.

use anyhow::Context;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The simulator's process group, stopped on [`SimProcess::stop`] or drop.
#[derive(Debug)]
pub struct SimProcess {
    child: Child,
    grace: Duration,
    stopped: bool,
}

impl SimProcess {
    /// Start `sh -c command` with its output appended to `log`.
    ///
    /// # Errors
    /// The log cannot be opened or `sh` cannot be started.
    pub fn start(command: &str, log: &Path, grace_ms: u64) -> anyhow::Result<Self> {
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| format!("--sim-command: cannot open {}", log.display()))?;
        let err = out
            .try_clone()
            .with_context(|| format!("--sim-command: cannot open {}", log.display()))?;
        let child = Command::new("sh")
            .arg("-c")
            .arg(command)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .process_group(0)
            .spawn()
            .with_context(|| format!("--sim-command: cannot start `sh -c {command:?}`"))?;
        Ok(Self {
            child,
            grace: Duration::from_millis(grace_ms),
            stopped: false,
        })
    }

    /// The process id of `sh` (= the process group id).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// `Some(status)` if the simulator already exited.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// SIGTERM to the group, SIGKILL after the grace period; reaps `sh`.
    pub fn stop(&mut self) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        let group = self.child.id();
        let _ = kestrel_rt::kill_process_group(group, kestrel_rt::SIGTERM);
        let until = Instant::now() + self.grace;
        while Instant::now() < until {
            // Signal 0 probes whether any process of the group is left.
            if self.exited().is_some() && kestrel_rt::kill_process_group(group, 0).is_err() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = kestrel_rt::kill_process_group(group, kestrel_rt::SIGKILL);
        let _ = self.child.wait();
    }
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        self.stop();
    }
}
