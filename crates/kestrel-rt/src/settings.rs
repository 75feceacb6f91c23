//! Real-time settings of a flight process thread: SCHED_FIFO, CPU pinning, mlockall.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};

/// Real-time settings of one process (its config section, e.g. `[attitude.rt]`).
///
/// TOML example: `rt_priority = 80`, `cpu = 1`, `mlockall = true`; leave a key
/// out for "do not touch" (`rt_priority`/`cpu`) or `false` (`mlockall`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct RtSettings {
    /// SCHED_FIFO priority of the calling thread, 1..=99 (higher preempts
    /// lower); `None` keeps the default time-sharing scheduler.
    #[serde(default)]
    pub rt_priority: Option<u8>,
    /// Logical CPU index (as in `/proc/cpuinfo`) to pin the calling thread
    /// to; `None` leaves the affinity unchanged.
    #[serde(default)]
    pub cpu: Option<usize>,
    /// Lock all current and future pages of the process in RAM
    /// (`mlockall(MCL_CURRENT | MCL_FUTURE)`), so the fast loop never page-faults.
    #[serde(default)]
    pub mlockall: bool,
    /// Nice value −20..=19 of the calling thread (and of the threads it
    /// starts afterwards) under the time-sharing scheduler; `None` keeps the
    /// inherited one. Higher is nicer: it yields the CPU to the other
    /// processes' wake-ups. Going below the current value needs CAP_SYS_NICE
    /// or RLIMIT_NICE. Has no effect together with `rt_priority` (SCHED_FIFO
    /// ignores nice), which [`RtSettings::validate`] refuses.
    #[serde(default)]
    pub nice: Option<i32>,
}

/// A field of [`RtSettings`] outside its allowed range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtSettingsError {
    /// `rt_priority` not in 1..=99.
    #[error("rt_priority = {0}: SCHED_FIFO priorities are 1..=99 (or leave rt_priority out)")]
    Priority(u8),
    /// `nice` not in −20..=19.
    #[error("nice = {0}: nice values are -20..=19 (or leave nice out)")]
    Nice(i32),
    /// `nice` together with `rt_priority`.
    #[error("nice = {0} with rt_priority: SCHED_FIFO ignores nice (remove nice or rt_priority)")]
    NiceWithRtPriority(i32),
}

impl RtSettings {
    /// Check the fields that can be checked without asking the OS
    /// (`rt_priority` in 1..=99, `nice` in −20..=19 and not with
    /// `rt_priority`). [`apply`] also checks, and reports a bad value as
    /// refused instead of failing; config loaders should call this first.
    pub fn validate(&self) -> Result<(), RtSettingsError> {
        if let Some(p) = self.rt_priority
            && !(1..=99).contains(&p)
        {
            return Err(RtSettingsError::Priority(p));
        }
        match (self.nice, self.rt_priority) {
            (Some(n), _) if !(-20..=19).contains(&n) => Err(RtSettingsError::Nice(n)),
            (Some(n), Some(_)) => Err(RtSettingsError::NiceWithRtPriority(n)),
            _ => Ok(()),
        }
    }
}

/// Why one setting could not be applied.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RtRefusal {
    /// OS error number when the OS refused (e.g. `libc::EPERM`), else `None`
    /// (invalid value, unknown CPU).
    pub errno: Option<i32>,
    /// What went wrong, human readable.
    pub reason: String,
    /// How to fix it, human readable.
    pub fix: String,
}

/// Outcome of one setting in [`RtReport`].
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RtOutcome {
    /// The setting was not requested.
    NotRequested,
    /// Applied as requested.
    Applied,
    /// Requested but refused; the process carries on without it.
    Refused(RtRefusal),
}

impl RtOutcome {
    /// `true` for [`RtOutcome::Refused`].
    pub fn is_refused(&self) -> bool {
        matches!(self, RtOutcome::Refused(_))
    }
    /// `true` for [`RtOutcome::Applied`].
    pub fn is_applied(&self) -> bool {
        matches!(self, RtOutcome::Applied)
    }
}

/// What [`apply`] did, per setting.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RtReport {
    /// The settings that were requested.
    pub requested: RtSettings,
    /// SCHED_FIFO priority of the calling thread.
    pub rt_priority: RtOutcome,
    /// CPU pinning of the calling thread.
    pub cpu: RtOutcome,
    /// `mlockall` of the process.
    pub mlockall: RtOutcome,
    /// Nice value of the calling thread.
    pub nice: RtOutcome,
}

impl RtReport {
    /// `true` when nothing requested was refused.
    pub fn all_applied(&self) -> bool {
        !self.rt_priority.is_refused()
            && !self.cpu.is_refused()
            && !self.mlockall.is_refused()
            && !self.nice.is_refused()
    }

    /// The refused settings as `(name, refusal)`, name one of
    /// `"rt_priority"`, `"cpu"`, `"mlockall"`, `"nice"`.
    pub fn refusals(&self) -> impl Iterator<Item = (&'static str, &RtRefusal)> {
        [
            ("rt_priority", &self.rt_priority),
            ("cpu", &self.cpu),
            ("mlockall", &self.mlockall),
            ("nice", &self.nice),
        ]
        .into_iter()
        .filter_map(|(n, o)| match o {
            RtOutcome::Refused(r) => Some((n, r)),
            _ => None,
        })
    }
}

impl fmt::Display for RtReport {
    /// One line, e.g. `rt_priority=80 applied, cpu=1 refused (no such CPU ...), mlockall off, nice off`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn one(
            f: &mut fmt::Formatter<'_>,
            name: &str,
            val: Option<String>,
            o: &RtOutcome,
        ) -> fmt::Result {
            match (o, val) {
                (RtOutcome::NotRequested, _) => write!(f, "{name} off"),
                (RtOutcome::Applied, Some(v)) => write!(f, "{name}={v} applied"),
                (RtOutcome::Applied, None) => write!(f, "{name} applied"),
                (RtOutcome::Refused(r), Some(v)) => write!(f, "{name}={v} refused ({})", r.reason),
                (RtOutcome::Refused(r), None) => write!(f, "{name} refused ({})", r.reason),
            }
        }
        one(
            f,
            "rt_priority",
            self.requested.rt_priority.map(|p| p.to_string()),
            &self.rt_priority,
        )?;
        f.write_str(", ")?;
        one(
            f,
            "cpu",
            self.requested.cpu.map(|c| c.to_string()),
            &self.cpu,
        )?;
        f.write_str(", ")?;
        one(f, "mlockall", None, &self.mlockall)?;
        f.write_str(", ")?;
        one(
            f,
            "nice",
            self.requested.nice.map(|n| n.to_string()),
            &self.nice,
        )
    }
}

static WARNED_PRIORITY: AtomicBool = AtomicBool::new(false);
static WARNED_CPU: AtomicBool = AtomicBool::new(false);
static WARNED_MLOCK: AtomicBool = AtomicBool::new(false);
static WARNED_NICE: AtomicBool = AtomicBool::new(false);

fn warn_once(flag: &AtomicBool, what: &str, r: &RtRefusal) {
    if !flag.swap(true, Ordering::Relaxed) {
        tracing::warn!(setting = what, errno = ?r.errno, "{what} refused: {}; fix: {}", r.reason, r.fix);
    }
}

fn errno_text(e: i32) -> String {
    std::io::Error::from_raw_os_error(e).to_string()
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() == 0 }
}

fn read_trimmed(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

fn apply_priority(p: u8) -> RtOutcome {
    use thread_priority::{
        Error, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
        ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
    };
    if !(1..=99).contains(&p) {
        return RtOutcome::Refused(RtRefusal {
            errno: None,
            reason: format!("SCHED_FIFO priority {p} is outside 1..=99"),
            fix: "set rt_priority to 1..=99, or remove rt_priority from the config".into(),
        });
    }
    let value = match ThreadPriorityValue::try_from(p) {
        Ok(v) => v,
        Err(e) => {
            return RtOutcome::Refused(RtRefusal {
                errno: None,
                reason: format!("priority {p} not accepted: {e}"),
                fix: "set rt_priority to 1..=99, or remove rt_priority from the config".into(),
            });
        }
    };
    let res = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    );
    match res {
        Ok(()) => RtOutcome::Applied,
        Err(Error::OS(e)) if e == libc::EPERM => {
            let rt_runtime = read_trimmed("/proc/sys/kernel/sched_rt_runtime_us");
            let (reason, fix) = if is_root() {
                (
                    format!(
                        "SCHED_FIFO {p} refused although running as root ({}): the container or \
                         cgroup gives no real-time budget (RT group scheduling, cpu.rt_runtime_us = 0) \
                         or drops CAP_SYS_NICE (kernel.sched_rt_runtime_us = {})",
                        errno_text(e),
                        rt_runtime.as_deref().unwrap_or("?")
                    ),
                    "run the container with --cap-add SYS_NICE and an RT budget \
                     (e.g. docker --cpu-rt-runtime=950000 with a daemon --cpu-rt-period), \
                     or remove rt_priority from the config"
                        .to_string(),
                )
            } else {
                (
                    format!("SCHED_FIFO {p} refused: {}", errno_text(e)),
                    "needs CAP_SYS_NICE or root (e.g. `setcap cap_sys_nice+ep <binary>`, or \
                     `ulimit -r 99` / rtprio in /etc/security/limits.conf); \
                     or remove rt_priority from the config"
                        .to_string(),
                )
            };
            RtOutcome::Refused(RtRefusal {
                errno: Some(e),
                reason,
                fix,
            })
        }
        Err(Error::OS(e)) => RtOutcome::Refused(RtRefusal {
            errno: Some(e),
            reason: format!("SCHED_FIFO {p} refused: {}", errno_text(e)),
            fix: "check the kernel supports SCHED_FIFO; or remove rt_priority from the config"
                .into(),
        }),
        Err(e) => RtOutcome::Refused(RtRefusal {
            errno: None,
            reason: format!("SCHED_FIFO {p} refused: {e}"),
            fix: "set rt_priority to 1..=99, or remove rt_priority from the config".into(),
        }),
    }
}

fn apply_cpu(cpu: usize) -> RtOutcome {
    let allowed: Vec<usize> = core_affinity::get_core_ids()
        .unwrap_or_default()
        .into_iter()
        .map(|c| c.id)
        .collect();
    if !allowed.contains(&cpu) {
        return RtOutcome::Refused(RtRefusal {
            errno: None,
            reason: format!(
                "no such CPU {cpu} available to this process (allowed CPUs: {allowed:?})"
            ),
            fix: format!(
                "set cpu to one of {allowed:?} (see `nproc` / taskset / the container's cpuset), \
                 or remove cpu from the config"
            ),
        });
    }
    if core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
        RtOutcome::Applied
    } else {
        let e = std::io::Error::last_os_error();
        RtOutcome::Refused(RtRefusal {
            errno: e.raw_os_error(),
            reason: format!("pinning to CPU {cpu} refused: {e}"),
            fix: "check the cpuset of the process/container (taskset -p, cpuset.cpus), \
                  or remove cpu from the config"
                .into(),
        })
    }
}

fn apply_nice(n: i32, rt_priority: Option<u8>) -> RtOutcome {
    let refused = |errno, reason: String, fix: &str| {
        RtOutcome::Refused(RtRefusal {
            errno,
            reason,
            fix: fix.into(),
        })
    };
    if !(-20..=19).contains(&n) {
        return refused(
            None,
            format!("nice {n} is outside -20..=19"),
            "set nice to -20..=19, or remove nice from the config",
        );
    }
    if rt_priority.is_some() {
        return refused(
            None,
            format!("nice {n} has no effect under SCHED_FIFO (rt_priority is set)"),
            "remove nice or rt_priority from the config",
        );
    }
    let Err(err) = set_thread_nice(n) else {
        return RtOutcome::Applied;
    };
    let errno = err.raw_os_error();
    let fix = match errno {
        Some(libc::EACCES | libc::EPERM) => {
            "a nice value below the current one needs CAP_SYS_NICE or root, or RLIMIT_NICE \
             (`ulimit -e`, nice in /etc/security/limits.conf); or use a nice value >= the \
             current one, or remove nice from the config"
        }
        _ => "remove nice from the config",
    };
    refused(errno, format!("nice {n} refused: {err}"), fix)
}

/// Give the calling thread nice value `nice` (Linux threads are tasks, so
/// this changes the calling thread only; threads it starts later inherit it).
///
/// # Errors
/// The OS's refusal (e.g. `EACCES` for a value below the current one without
/// CAP_SYS_NICE or RLIMIT_NICE).
pub fn set_thread_nice(nice: i32) -> std::io::Result<()> {
    // SAFETY: setpriority(PRIO_PROCESS, 0, nice) changes the nice value of
    // the calling thread only (on Linux a thread is a task and `who = 0` is
    // the caller); it touches no memory of ours.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn apply_mlockall() -> RtOutcome {
    // SAFETY: mlockall has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        return RtOutcome::Applied;
    }
    let err = std::io::Error::last_os_error();
    let errno = err.raw_os_error();
    let fix = match errno {
        Some(libc::EPERM) => "needs CAP_IPC_LOCK or root (or a large enough RLIMIT_MEMLOCK); \
                              or set mlockall = false"
            .to_string(),
        Some(libc::ENOMEM) => "RLIMIT_MEMLOCK is too small: raise it (`ulimit -l unlimited`, \
                               memlock in /etc/security/limits.conf, docker --ulimit memlock=-1) \
                               or run with CAP_IPC_LOCK; or set mlockall = false"
            .to_string(),
        _ => "set mlockall = false".to_string(),
    };
    RtOutcome::Refused(RtRefusal {
        errno,
        reason: format!("mlockall(MCL_CURRENT|MCL_FUTURE) refused: {err}"),
        fix,
    })
}

/// Apply `settings` to the **calling thread** (priority, CPU, nice) and the
/// process (mlockall). Call it from the thread that runs the loop, before the loop.
///
/// Never fails and never panics: each refusal (EPERM, no such CPU, an RT
/// budget of 0 in a container, an out-of-range value) is logged once per
/// process and setting with `tracing::warn!` (reason and fix) and recorded in
/// the returned [`RtReport`]; the process carries on without that setting.
pub fn apply(settings: &RtSettings) -> RtReport {
    let rt_priority = match settings.rt_priority {
        None => RtOutcome::NotRequested,
        Some(p) => apply_priority(p),
    };
    if let RtOutcome::Refused(r) = &rt_priority {
        warn_once(&WARNED_PRIORITY, "rt_priority", r);
    }
    let cpu = match settings.cpu {
        None => RtOutcome::NotRequested,
        Some(c) => apply_cpu(c),
    };
    if let RtOutcome::Refused(r) = &cpu {
        warn_once(&WARNED_CPU, "cpu", r);
    }
    let mlockall = if settings.mlockall {
        apply_mlockall()
    } else {
        RtOutcome::NotRequested
    };
    if let RtOutcome::Refused(r) = &mlockall {
        warn_once(&WARNED_MLOCK, "mlockall", r);
    }
    let nice = match settings.nice {
        None => RtOutcome::NotRequested,
        Some(n) => apply_nice(n, settings.rt_priority),
    };
    if let RtOutcome::Refused(r) = &nice {
        warn_once(&WARNED_NICE, "nice", r);
    }
    RtReport {
        requested: *settings,
        rt_priority,
        cpu,
        mlockall,
        nice,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_the_field() {
        let s = RtSettings {
            rt_priority: Some(0),
            ..Default::default()
        };
        let e = s.validate().unwrap_err();
        assert_eq!(e, RtSettingsError::Priority(0));
        assert!(e.to_string().contains("rt_priority = 0"));
        assert!(
            RtSettings {
                rt_priority: Some(150),
                ..Default::default()
            }
            .validate()
            .is_err()
        );
        assert!(
            RtSettings {
                rt_priority: Some(99),
                ..Default::default()
            }
            .validate()
            .is_ok()
        );
    }

    #[test]
    fn validate_checks_nice() {
        let nice = |n, rt_priority| RtSettings {
            nice: Some(n),
            rt_priority,
            ..Default::default()
        };
        assert_eq!(nice(20, None).validate(), Err(RtSettingsError::Nice(20)));
        assert_eq!(nice(-21, None).validate(), Err(RtSettingsError::Nice(-21)));
        let e = nice(5, Some(80)).validate().unwrap_err();
        assert_eq!(e, RtSettingsError::NiceWithRtPriority(5));
        assert!(e.to_string().contains("remove nice or rt_priority"), "{e}");
        assert!(nice(-20, None).validate().is_ok());
        assert!(nice(19, None).validate().is_ok());
    }

    /// Field 19 (nice) of the kernel's `/proc/thread-self/stat` (after the
    /// parenthesised command name, which may hold spaces).
    fn kernel_nice_of_this_thread() -> i32 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        let after = &stat[stat.rfind(')').unwrap() + 2..];
        // `after` starts at field 3 (state): field 19 is its 17th.
        after.split(' ').nth(16).unwrap().parse().unwrap()
    }

    #[test]
    fn nice_is_applied_to_the_calling_thread_as_the_kernel_shows() {
        let (r, seen, other) = std::thread::spawn(|| {
            let before = kernel_nice_of_this_thread();
            let r = apply(&RtSettings {
                nice: Some(before + 7),
                ..Default::default()
            });
            let seen = kernel_nice_of_this_thread();
            // A thread started afterwards inherits it.
            let other = std::thread::spawn(kernel_nice_of_this_thread)
                .join()
                .unwrap();
            (r, seen - before, other - before)
        })
        .join()
        .unwrap();
        assert_eq!(r.nice, RtOutcome::Applied, "{r}");
        assert_eq!((seen, other), (7, 7));
        assert!(r.to_string().ends_with("applied"), "{r}");
        assert!(r.to_string().contains(", nice="), "{r}");
    }

    #[test]
    fn impossible_nice_is_refused_not_fatal() {
        let r = std::thread::spawn(|| {
            let before = kernel_nice_of_this_thread();
            let out = apply(&RtSettings {
                nice: Some(40),
                ..Default::default()
            });
            assert_eq!(kernel_nice_of_this_thread(), before, "nothing changed");
            out
        })
        .join()
        .unwrap();
        let RtOutcome::Refused(x) = &r.nice else {
            panic!("{r:?}")
        };
        assert!(
            x.reason.contains("nice 40 is outside -20..=19"),
            "{}",
            x.reason
        );
        assert!(x.fix.contains("remove nice"), "{}", x.fix);
        assert_eq!(r.refusals().map(|(n, _)| n).collect::<Vec<_>>(), ["nice"]);
        // With SCHED_FIFO requested nice is refused (it would have no effect).
        let r = std::thread::spawn(|| {
            apply(&RtSettings {
                rt_priority: Some(150), // refused too: the thread stays SCHED_OTHER
                nice: Some(3),
                ..Default::default()
            })
        })
        .join()
        .unwrap();
        let RtOutcome::Refused(x) = &r.nice else {
            panic!("{r:?}")
        };
        assert!(
            x.reason.contains("no effect under SCHED_FIFO"),
            "{}",
            x.reason
        );
    }

    #[test]
    fn nothing_requested_is_nothing_applied() {
        let r = apply(&RtSettings::default());
        assert_eq!(r.rt_priority, RtOutcome::NotRequested);
        assert_eq!(r.cpu, RtOutcome::NotRequested);
        assert_eq!(r.mlockall, RtOutcome::NotRequested);
        assert!(r.all_applied());
        assert_eq!(r.refusals().count(), 0);
        assert_eq!(r.nice, RtOutcome::NotRequested);
        assert_eq!(
            r.to_string(),
            "rt_priority off, cpu off, mlockall off, nice off"
        );
    }

    #[test]
    fn impossible_priority_and_cpu_are_refused_not_fatal() {
        // Run on a scratch thread so the test harness thread keeps its policy.
        let r = std::thread::spawn(|| {
            apply(&RtSettings {
                rt_priority: Some(150),
                cpu: Some(100_000),
                mlockall: false,
                nice: None,
            })
        })
        .join()
        .unwrap();
        assert!(r.rt_priority.is_refused(), "{r:?}");
        assert!(r.cpu.is_refused(), "{r:?}");
        assert_eq!(r.mlockall, RtOutcome::NotRequested);
        assert!(!r.all_applied());
        let names: Vec<_> = r.refusals().map(|(n, _)| n).collect();
        assert_eq!(names, vec!["rt_priority", "cpu"]);
        let RtOutcome::Refused(cpu) = &r.cpu else {
            unreachable!()
        };
        assert!(cpu.reason.contains("no such CPU 100000"), "{}", cpu.reason);
        assert!(cpu.fix.contains("remove cpu"));
        let text = r.to_string();
        assert!(text.contains("rt_priority=150 refused"), "{text}");
        assert!(text.contains("cpu=100000 refused"), "{text}");
    }

    #[test]
    fn valid_requests_are_applied_or_refused_with_a_reason() {
        // Whether the OS allows SCHED_FIFO here depends on privileges: either
        // outcome is fine, but it must be one of the two, with a fix if refused.
        let r = std::thread::spawn(|| {
            apply(&RtSettings {
                rt_priority: Some(1),
                cpu: Some(0),
                mlockall: false,
                nice: None,
            })
        })
        .join()
        .unwrap();
        for o in [&r.rt_priority, &r.cpu] {
            match o {
                RtOutcome::Applied => {}
                RtOutcome::Refused(x) => assert!(!x.reason.is_empty() && !x.fix.is_empty()),
                RtOutcome::NotRequested => panic!("requested setting reported as not requested"),
            }
        }
    }

    #[test]
    fn settings_deserialize_strictly() {
        let s: RtSettings = toml::from_str("rt_priority = 80\ncpu = 1\nmlockall = true").unwrap();
        assert_eq!(
            s,
            RtSettings {
                rt_priority: Some(80),
                cpu: Some(1),
                mlockall: true,
                nice: None,
            }
        );
        let s: RtSettings = toml::from_str("nice = 5").unwrap();
        assert_eq!(s.nice, Some(5));
        let s: RtSettings = toml::from_str("").unwrap();
        assert_eq!(s, RtSettings::default());
        assert!(toml::from_str::<RtSettings>("priority = 3").is_err());
    }
}
