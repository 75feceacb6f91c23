//! The process side of `kestrel fly`: spawn the flight processes (the hidden
//! multi-call form of this executable), collect their output into
//! `stack.log`, and stop them in order.
//!
//! Each child leads its own process group and gets SIGTERM if the launcher
//! dies (`PR_SET_PDEATHSIG`); its stderr/stdout are collected, prefixed with
//! `[role]`, into `stack.log`. Dropping the [`ProcTable`] kills (SIGKILL to
//! each process group) and reaps whatever is still running.

use crate::process::Role;
use anyhow::Context;
use kestrel_bus::now_ns;
use kestrel_config::{StackConfig, Timing};
use kestrel_recorder::DataHealth;
use std::collections::{HashMap, VecDeque};
use std::ffi::OsString;
use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Lines of each process's log kept for an early-exit report.
const LOG_TAIL: usize = 20;

/// Name of stack.log in [`DataHealth`] reports.
pub const STACK_LOG_FILE: &str = "stack.log";

/// How often a stopping process is checked for its exit.
const STOP_POLL: Duration = Duration::from_millis(2);

/// stack.log writer shared by the log-collecting threads.
#[derive(Debug)]
pub struct LogSink {
    file: File,
    tails: HashMap<&'static str, VecDeque<String>>,
    health: DataHealth,
}

/// The shared stack.log.
pub type SharedLog = Arc<Mutex<LogSink>>;

/// Create stack.log at `path`; write failures are reported to `health`.
///
/// # Errors
/// The file cannot be created.
pub fn open_log(path: &Path, health: DataHealth) -> anyhow::Result<SharedLog> {
    Ok(Arc::new(Mutex::new(LogSink {
        file: File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
        tails: HashMap::new(),
        health,
    })))
}

/// Append `[who] line` to stack.log (a failed write is a data loss, not an
/// error: the flight goes on) and keep it in `who`'s tail.
pub fn log_line(log: &SharedLog, who: &'static str, line: &str) {
    if let Ok(mut l) = log.lock() {
        if let Err(e) = writeln!(l.file, "[{who}] {line}") {
            l.health.fail(STACK_LOG_FILE, &e.to_string(), now_ns(), 1);
        }
        let t = l.tails.entry(who).or_default();
        if t.len() == LOG_TAIL {
            t.pop_front();
        }
        t.push_back(line.to_string());
    }
}

/// The last lines logged for `who`.
pub fn log_tail(log: &SharedLog, who: &str) -> Vec<String> {
    log.lock()
        .ok()
        .and_then(|l| l.tails.get(who).map(|t| t.iter().cloned().collect()))
        .unwrap_or_default()
}

fn collect<R: std::io::Read + Send + 'static>(
    log: SharedLog,
    who: &'static str,
    r: R,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(r).lines() {
            match line {
                Ok(l) => log_line(&log, who, &l),
                Err(_) => break,
            }
        }
    })
}

/// One child process.
#[derive(Debug)]
pub struct Proc {
    /// Its role.
    pub role: Role,
    child: Child,
    /// OS process id.
    pub pid: u32,
    /// Exit status once reaped.
    pub status: Option<ExitStatus>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

/// The spawned processes; dropping it kills (SIGKILL to each process group)
/// and reaps whatever is still running, so no process is ever left behind.
#[derive(Debug, Default)]
pub struct ProcTable {
    /// The current incarnation of each role.
    pub procs: Vec<Proc>,
    /// Dead incarnations of restarted processes.
    retired: Vec<Proc>,
}

impl ProcTable {
    /// The first process found to have exited since the last call.
    pub fn poll(&mut self) -> Option<(Role, ExitStatus)> {
        for p in &mut self.procs {
            if p.status.is_none()
                && let Ok(Some(s)) = p.child.try_wait()
            {
                p.status = Some(s);
                return Some((p.role, s));
            }
        }
        None
    }

    /// The current incarnation of `role`.
    pub fn get(&mut self, role: Role) -> Option<&mut Proc> {
        self.procs.iter_mut().find(|p| p.role == role)
    }

    /// Put the restarted incarnation `p` of its role in the table; the dead
    /// one is kept (reaped, readers joined on drop).
    pub fn replace(&mut self, p: Proc) {
        match self.procs.iter().position(|q| q.role == p.role) {
            Some(i) => {
                let old = std::mem::replace(&mut self.procs[i], p);
                self.retired.push(old);
            }
            None => self.procs.push(p),
        }
    }

    /// Stop the processes in [`Role::STOP_ORDER`] (attitude first: it
    /// publishes a disarmed command, motors to zero; then io, guidance,
    /// vision): SIGTERM, then SIGKILL to the process group after `grace_ms`.
    /// `recorded` says when a process's final status is in the flight log
    /// (see [`FinalStatusRecorded`]): the process is then released.
    pub fn stop_in_order(
        &mut self,
        grace_ms: u64,
        log: &SharedLog,
        recorded: &FinalStatusRecorded<'_>,
    ) {
        for role in Role::STOP_ORDER {
            self.stop(&[role], grace_ms, log, recorded);
        }
    }

    /// Lockstep: SIGTERM to every process at once (still in
    /// [`Role::STOP_ORDER`]), then wait for all within one `grace_ms`
    /// (SIGKILL to a process group after it). The plant is simulated and
    /// stepped only by io's hand-over, so no process needs another's final
    /// output, and the stop costs one process's exit instead of the sum of
    /// all four.
    pub fn stop_all_at_once(
        &mut self,
        grace_ms: u64,
        log: &SharedLog,
        recorded: &FinalStatusRecorded<'_>,
    ) {
        self.stop(&Role::STOP_ORDER, grace_ms, log, recorded);
    }

    /// SIGTERM to `roles` (those still running), then reap them: each is
    /// sent [`kestrel_rt::FINAL_STATUS_RECORDED_SIGNAL`] once `recorded`
    /// shows a final status it published after the SIGTERM (it lingers
    /// until then, at most `FINAL_LINGER_MS`); SIGKILL to the process group
    /// of any still running after `grace_ms`.
    fn stop(
        &mut self,
        roles: &[Role],
        grace_ms: u64,
        log: &SharedLog,
        recorded: &FinalStatusRecorded<'_>,
    ) {
        let since = now_ns();
        // (role, pid, released)
        let mut pending: Vec<(Role, u32, bool)> = Vec::new();
        for &role in roles {
            if let Some(p) = self.get(role)
                && p.status.is_none()
            {
                let _ = kestrel_rt::signal_process(p.pid, kestrel_rt::SIGTERM);
                pending.push((role, p.pid, false));
            }
        }
        let deadline = since + grace_ms.saturating_mul(1_000_000);
        while !pending.is_empty() {
            let late = now_ns() > deadline;
            pending.retain_mut(|(role, pid, released)| {
                let Some(p) = self.procs.iter_mut().find(|p| p.role == *role) else {
                    return false;
                };
                if let Ok(Some(s)) = p.child.try_wait() {
                    p.status = Some(s);
                    return false;
                }
                if late {
                    log_line(
                        log,
                        "launcher",
                        &format!("{} did not stop within {grace_ms} ms: SIGKILL", role.name()),
                    );
                    let _ = kestrel_rt::kill_process_group(*pid, kestrel_rt::SIGKILL);
                    p.status = p.child.wait().ok();
                    return false;
                }
                if !*released && recorded(role.id(), *pid, since) {
                    let _ =
                        kestrel_rt::signal_process(*pid, kestrel_rt::FINAL_STATUS_RECORDED_SIGNAL);
                    *released = true;
                }
                true
            });
            if !pending.is_empty() {
                std::thread::sleep(STOP_POLL);
            }
        }
    }
}

/// Whether the final status of process `id` (pid `pid`), published at or
/// after `since` (monotonic ns, when it was asked to stop), is in the
/// flight log.
pub type FinalStatusRecorded<'a> = dyn Fn(u32, u32, u64) -> bool + 'a;

impl Drop for ProcTable {
    fn drop(&mut self) {
        for p in &mut self.procs {
            if p.status.is_none() {
                let _ = kestrel_rt::kill_process_group(p.pid, kestrel_rt::SIGKILL);
                p.status = p.child.wait().ok();
            }
        }
        for p in self.procs.iter_mut().chain(self.retired.iter_mut()) {
            for r in p.readers.drain(..) {
                let _ = r.join();
            }
        }
    }
}

/// What every spawn of a flight process shares.
#[derive(Debug)]
pub struct Spawner {
    /// This executable.
    pub exe: PathBuf,
    /// The (canonical) configuration file.
    pub config: PathBuf,
    /// `--instance`.
    pub instance: String,
    /// `--timing`.
    pub timing: &'static str,
    /// `--duration-s`, formatted.
    pub duration_s: String,
    /// Extra arguments of the control-path processes (`--bench-dir ...`).
    pub bench_args: Vec<OsString>,
    /// stack.log.
    pub log: SharedLog,
}

impl Spawner {
    /// For `cfg` (validated, overrides applied) read from `config`.
    pub fn new(
        exe: PathBuf,
        config: PathBuf,
        cfg: &StackConfig,
        bench_args: Vec<OsString>,
        log: SharedLog,
    ) -> Self {
        Self {
            exe,
            config,
            instance: cfg.stack.instance.clone(),
            timing: match cfg.stack.timing {
                Timing::Lockstep => "lockstep",
                Timing::Realtime => "realtime",
            },
            duration_s: format!("{:?}", cfg.scenario.duration_s),
            bench_args,
            log,
        }
    }

    /// Start `role` (`kestrel process <role> ...`). The telemetry process
    /// gets no bench arguments (it is off the control path).
    ///
    /// # Errors
    /// The OS refused to start it.
    pub fn spawn(&self, role: Role) -> anyhow::Result<Proc> {
        use std::os::unix::process::CommandExt;
        let extra: &[OsString] = if role == Role::Telemetry {
            &[]
        } else {
            &self.bench_args
        };
        let mut cmd = Command::new(&self.exe);
        cmd.arg("process")
            .arg(role.name())
            .args(extra)
            .arg("--config")
            .arg(&self.config)
            .arg("--instance")
            .arg(&self.instance)
            .arg("--timing")
            .arg(self.timing)
            .arg("--duration-s")
            .arg(&self.duration_s)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0);
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "info");
        }
        let mut child = cmd
            .spawn()
            .with_context(|| format!("cannot start {} ({})", role.name(), self.exe.display()))?;
        let pid = child.id();
        let mut readers = Vec::new();
        if let Some(e) = child.stderr.take() {
            readers.push(collect(self.log.clone(), role.name(), e));
        }
        if let Some(o) = child.stdout.take() {
            readers.push(collect(self.log.clone(), role.name(), o));
        }
        log_line(
            &self.log,
            "launcher",
            &format!("started {} pid {pid}", role.name()),
        );
        Ok(Proc {
            role,
            child,
            pid,
            status: None,
            readers,
        })
    }
}
