//! `kestrel preflight --config F [--hardware F] [--json OUT]`: is this machine ready to fly
//! F in real time? A go/no-go table (and JSON, schema `kestrel-preflight/1`).
//!
//! | item | required | go when |
//! |---|---|---|
//! | `sched_fifo` | yes | every configured `rt_priority` is allowed: CAP_SYS_NICE or `RLIMIT_RTPRIO` ≥ it, and a test thread really gets SCHED_FIFO at the highest one |
//! | `memlock` | yes | with `mlockall = true` somewhere: `RLIMIT_MEMLOCK` unlimited or CAP_IPC_LOCK |
//! | `rt_throttling` | no | `sched_rt_runtime_us` (-1, or SCHED_FIFO without busy polling) |
//! | `cpu_pins` | yes | every pinned `cpu` is online |
//! | `cpu_isolation` | no | every pinned cpu is in `isolated` (isolcpus) and `nohz_full` |
//! | `cpu_governor` | no | the pinned (or all) cpus' `scaling_governor` is `performance` |
//! | `clocksource` | yes | `current_clocksource` is not `jiffies` (`hpet`/`acpi_pm`: warn, slow reads) |
//! | `ipc_root` | yes | the iceoryx2 root directory is ours and 0700 (or can be created so) |
//! | `certify` | yes | the certify verdict is not `unstable_as_deployed` |
//! | `mavlink_ports` | yes | the configured MAVLink bind addresses can be bound now |
//! | `timing` | no | `stack.timing = "realtime"` |
//! | `imu_device`, `pwm_channels` | with `--hardware` | the IIO device has the channels and is readable/writable; every motor's PWM channel exists and is writable |
//!
//! Statuses: `go`, `no_go` (a required item fails: exit 1), `warn` (an optional item
//! fails: printed, exit unaffected), `skip` (does not apply). Every `no_go`/`warn` carries
//! the fix. Note: run it as the user and with the limits the services get; a systemd unit
//! written by `kestrel install` raises `LimitRTPRIO`/`LimitMEMLOCK` itself, so an
//! unprivileged shell may see `no_go` where the service is fine (the fix says so).

use anyhow::Context;
use kestrel_config::{StackConfig, Timing, VisionSource, WaitStrategySetting};
use serde::Serialize;
use serde_json::{Value, json};
use std::ffi::CString;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Schema tag of the JSON report.
pub const SCHEMA: &str = "kestrel-preflight/1";
/// Linux capability numbers (`linux/capability.h`).
pub const CAP_IPC_LOCK: u32 = 14;
/// CAP_SYS_NICE.
pub const CAP_SYS_NICE: u32 = 23;

/// Arguments of `kestrel preflight`.
#[derive(Debug, clap::Args)]
pub struct PreflightArgs {
    /// Stack configuration file (TOML).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Hardware file (`[io.linux]`) of the Linux backend: also check the IMU and PWM devices.
    #[arg(long, value_name = "FILE")]
    pub hardware: Option<PathBuf>,
    /// Also write the report as JSON to OUT ("-": standard output instead of the table).
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
}

/// Status of one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Ready.
    Go,
    /// A required item is not ready.
    NoGo,
    /// An optional item is not ideal.
    Warn,
    /// Does not apply to this configuration.
    Skip,
}

/// One line of the report.
#[derive(Debug, Clone, Serialize)]
pub struct Item {
    /// Stable id, e.g. `sched_fifo`.
    pub id: &'static str,
    /// Whether a failure is a no-go.
    pub required: bool,
    /// The verdict.
    pub status: Status,
    /// What was found.
    pub found: String,
    /// How to fix it (empty when go).
    pub fix: String,
    /// The raw values the verdict is based on.
    pub values: Value,
}

impl Item {
    fn new(
        id: &'static str,
        required: bool,
        ok: bool,
        found: String,
        fix: &str,
        values: Value,
    ) -> Self {
        let status = match (ok, required) {
            (true, _) => Status::Go,
            (false, true) => Status::NoGo,
            (false, false) => Status::Warn,
        };
        Self {
            id,
            required,
            status,
            found,
            fix: if ok { String::new() } else { fix.to_string() },
            values,
        }
    }
    fn skip(id: &'static str, found: &str) -> Self {
        Self {
            id,
            required: false,
            status: Status::Skip,
            found: found.to_string(),
            fix: String::new(),
            values: Value::Null,
        }
    }
}

fn read_trim(p: &str) -> Option<String> {
    std::fs::read_to_string(p)
        .ok()
        .map(|s| s.trim().to_string())
}

/// Effective capability set of this process from `/proc/self/status` (`CapEff`).
pub fn effective_caps() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|h| u64::from_str_radix(h.trim(), 16).ok())
        })
        .unwrap_or(0)
}

/// `getrlimit(resource)` soft limit; `None` = unlimited.
fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `r` is a valid, writable rlimit.
    let rc = unsafe { libc::getrlimit(resource, &mut r) };
    if rc != 0 || r.rlim_cur == libc::RLIM_INFINITY {
        None
    } else {
        Some(r.rlim_cur)
    }
}

/// Try SCHED_FIFO at `prio` on a short-lived thread; `Ok(())` or the errno text.
fn try_fifo(prio: u32) -> Result<(), String> {
    let h = std::thread::spawn(move || {
        let p = libc::sched_param {
            sched_priority: prio as i32,
        };
        // SAFETY: pid 0 = the calling thread; `p` is a valid sched_param.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error().to_string())
        }
    });
    h.join()
        .unwrap_or_else(|_| Err("test thread panicked".into()))
}

/// Parse a kernel cpu list like `0-2,5` (empty → none).
pub fn parse_cpu_list(s: &str) -> Vec<usize> {
    let mut v = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.trim().parse::<usize>(), b.trim().parse::<usize>()) {
                    v.extend(a..=b);
                }
            }
            None => {
                if let Ok(a) = part.trim().parse() {
                    v.push(a);
                }
            }
        }
    }
    v
}

fn processes(cfg: &StackConfig) -> Vec<(&'static str, &kestrel_config::ProcessSection)> {
    let p = &cfg.processes;
    let mut v = vec![
        ("io", &p.io),
        ("attitude", &p.attitude),
        ("guidance", &p.guidance),
        ("vision", &p.vision),
    ];
    if cfg.telemetry.enabled {
        v.push(("telemetry", &p.telemetry));
    }
    v
}

fn check_sched(cfg: &StackConfig) -> Item {
    let wanted: Vec<(&str, u32)> = processes(cfg)
        .into_iter()
        .filter_map(|(n, s)| s.rt_priority.map(|p| (n, p)))
        .collect();
    let Some(max) = wanted.iter().map(|w| w.1).max() else {
        return Item::new(
            "sched_fifo",
            true,
            true,
            "no rt_priority configured (every process under normal scheduling)".into(),
            "",
            json!({"max_priority": null}),
        );
    };
    let cap = (effective_caps() >> CAP_SYS_NICE) & 1 == 1;
    let rl = rlimit(libc::RLIMIT_RTPRIO);
    let by_limit = rl.is_none_or(|r| r >= u64::from(max));
    let attempt = try_fifo(max);
    let ok = (cap || by_limit) && attempt.is_ok();
    let list: Vec<String> = wanted.iter().map(|(n, p)| format!("{n} {p}")).collect();
    Item::new(
        "sched_fifo",
        true,
        ok,
        format!(
            "priorities {}; CAP_SYS_NICE {}, RLIMIT_RTPRIO {}; SCHED_FIFO {max} on a test thread: {}",
            list.join(", "),
            if cap { "yes" } else { "no" },
            rl.map_or("unlimited".into(), |r| r.to_string()),
            attempt
                .as_ref()
                .map_or_else(|e| format!("refused ({e})"), |_| "ok".into())
        ),
        &format!(
            "under systemd the unit's LimitRTPRIO={max} (written by `kestrel install --systemd`) allows it; in a shell: run as root, `setcap cap_sys_nice+ep $(which kestrel)`, or raise `ulimit -r {max}` (/etc/security/limits.conf: `USER - rtprio {max}`); in a container or cgroup with RT group scheduling give it an RT budget (cpu.rt_runtime_us)"
        ),
        json!({"max_priority": max, "cap_sys_nice": cap, "rlimit_rtprio": rl, "attempt_ok": attempt.is_ok()}),
    )
}

fn check_memlock(cfg: &StackConfig) -> Item {
    let who: Vec<&str> = processes(cfg)
        .into_iter()
        .filter(|(_, s)| s.mlockall)
        .map(|(n, _)| n)
        .collect();
    let cap = (effective_caps() >> CAP_IPC_LOCK) & 1 == 1;
    let rl = rlimit(libc::RLIMIT_MEMLOCK);
    let values = json!({"mlockall": who, "cap_ipc_lock": cap, "rlimit_memlock_bytes": rl});
    if who.is_empty() {
        return Item::new(
            "memlock",
            true,
            true,
            "mlockall off in every process".into(),
            "",
            values,
        );
    }
    let ok = cap || rl.is_none();
    Item::new(
        "memlock",
        true,
        ok,
        format!(
            "mlockall in {}; CAP_IPC_LOCK {}, RLIMIT_MEMLOCK {}",
            who.join(", "),
            if cap { "yes" } else { "no" },
            rl.map_or("unlimited".into(), |r| format!("{} KiB", r / 1024))
        ),
        "under systemd LimitMEMLOCK=infinity (written by `kestrel install --systemd`); in a shell: run as root or `ulimit -l unlimited` (/etc/security/limits.conf: `USER - memlock unlimited`); or set mlockall = false",
        values,
    )
}

fn check_rt_throttling(cfg: &StackConfig) -> Item {
    let v = read_trim("/proc/sys/kernel/sched_rt_runtime_us");
    let n: Option<i64> = v.as_deref().and_then(|s| s.parse().ok());
    let fifo = processes(cfg).iter().any(|(_, s)| s.rt_priority.is_some());
    let polling = cfg.stack.wait_strategy == WaitStrategySetting::Poll;
    let ok = match n {
        Some(-1) => true,
        Some(_) => !(fifo && polling),
        None => false,
    };
    Item::new(
        "rt_throttling",
        false,
        ok,
        format!(
            "sched_rt_runtime_us = {}{}",
            v.as_deref().unwrap_or("(unreadable)"),
            if fifo && polling {
                " with busy-polling SCHED_FIFO processes"
            } else {
                ""
            }
        ),
        "busy-polling SCHED_FIFO processes are stopped for 50 ms of every second once they use the RT budget: use wait_strategy = \"event\" or \"sleep_spin\", or `sysctl kernel.sched_rt_runtime_us=-1` together with isolated cores",
        json!({"sched_rt_runtime_us": n}),
    )
}

fn pinned(cfg: &StackConfig) -> Vec<(&'static str, usize)> {
    processes(cfg)
        .into_iter()
        .filter_map(|(n, s)| s.cpu.map(|c| (n, c)))
        .collect()
}

fn check_cpus(cfg: &StackConfig) -> (Item, Item) {
    let pins = pinned(cfg);
    let online = parse_cpu_list(&read_trim("/sys/devices/system/cpu/online").unwrap_or_default());
    let isolated =
        parse_cpu_list(&read_trim("/sys/devices/system/cpu/isolated").unwrap_or_default());
    let nohz = parse_cpu_list(&read_trim("/sys/devices/system/cpu/nohz_full").unwrap_or_default());
    let cmdline = read_trim("/proc/cmdline").unwrap_or_default();
    let param = |k: &str| {
        cmdline
            .split_whitespace()
            .find_map(|w| w.strip_prefix(k).map(str::to_string))
    };
    let (isolcpus, nohz_param) = (param("isolcpus="), param("nohz_full="));
    let values = json!({
        "pinned": pins.iter().map(|p| json!({"process": p.0, "cpu": p.1})).collect::<Vec<_>>(),
        "online": online, "isolated": isolated, "nohz_full": nohz,
        "cmdline_isolcpus": isolcpus, "cmdline_nohz_full": nohz_param,
    });
    if pins.is_empty() {
        return (
            Item::new(
                "cpu_pins",
                true,
                true,
                "no process pinned (cpu unset)".into(),
                "",
                values.clone(),
            ),
            Item::new(
                "cpu_isolation",
                false,
                false,
                format!("no process pinned; isolated cpus: {}", fmt_list(&isolated)),
                "pin attitude and io to isolated cores: boot with `isolcpus=2,3 nohz_full=2,3 rcu_nocbs=2,3` and set [processes.attitude] cpu = 2, [processes.io] cpu = 3",
                values,
            ),
        );
    }
    let offline: Vec<String> = pins
        .iter()
        .filter(|(_, c)| !online.contains(c))
        .map(|(n, c)| format!("{n} on cpu {c}"))
        .collect();
    let pins_txt: Vec<String> = pins
        .iter()
        .map(|(n, c)| format!("{n} on cpu {c}"))
        .collect();
    let pin_item = Item::new(
        "cpu_pins",
        true,
        offline.is_empty(),
        format!(
            "pinned: {}; online cpus: {}",
            pins_txt.join(", "),
            fmt_list(&online)
        ),
        &format!(
            "{} not online: set [processes.<name>] cpu to one of {}",
            offline.join(", "),
            fmt_list(&online)
        ),
        values.clone(),
    );
    let not_iso: Vec<String> = pins
        .iter()
        .filter(|(_, c)| !isolated.contains(c) || !nohz.contains(c))
        .map(|(n, c)| format!("{n} (cpu {c})"))
        .collect();
    let iso_item = Item::new(
        "cpu_isolation",
        false,
        not_iso.is_empty(),
        format!(
            "isolated: {}, nohz_full: {} (cmdline isolcpus={}, nohz_full={})",
            fmt_list(&isolated),
            fmt_list(&nohz),
            isolcpus.as_deref().unwrap_or("-"),
            nohz_param.as_deref().unwrap_or("-")
        ),
        &format!(
            "{} not on an isolated nohz_full core: add `isolcpus=<cpus> nohz_full=<cpus> rcu_nocbs=<cpus>` to the kernel command line (bootloader config) for the pinned cpus",
            not_iso.join(", ")
        ),
        values,
    );
    (pin_item, iso_item)
}

fn fmt_list(v: &[usize]) -> String {
    if v.is_empty() {
        "none".into()
    } else {
        v.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
    }
}

fn check_governor(cfg: &StackConfig) -> Item {
    let mut cpus: Vec<usize> = pinned(cfg).into_iter().map(|p| p.1).collect();
    if cpus.is_empty() {
        cpus = parse_cpu_list(&read_trim("/sys/devices/system/cpu/online").unwrap_or_default());
    }
    cpus.sort_unstable();
    cpus.dedup();
    let mut govs = serde_json::Map::new();
    let mut bad = Vec::new();
    let mut missing = 0;
    for c in &cpus {
        match read_trim(&format!(
            "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
        )) {
            Some(g) => {
                if g != "performance" {
                    bad.push(format!("cpu{c} {g}"));
                }
                govs.insert(format!("cpu{c}"), Value::String(g));
            }
            None => {
                missing += 1;
                govs.insert(format!("cpu{c}"), Value::Null);
            }
        }
    }
    let found = if missing == cpus.len() {
        "no cpufreq governor (virtual machine or fixed-frequency CPU)".to_string()
    } else if bad.is_empty() {
        "performance".to_string()
    } else {
        bad.join(", ")
    };
    Item::new(
        "cpu_governor",
        false,
        bad.is_empty() && missing == 0,
        found,
        "`cpupower frequency-set -g performance` (or write performance to /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor at boot); without cpufreq (a VM) the host decides the frequency",
        json!({"governors": govs}),
    )
}

/// `[stack] cpu_dma_latency_us`: can `kestrel fly` hold the kernel's CPU
/// latency request, and what is the effective constraint now.
fn check_cpu_latency(cfg: &StackConfig) -> Item {
    let path = kestrel_rt::CPU_DMA_LATENCY_PATH;
    let effective = kestrel_rt::effective_cpu_latency_us().ok();
    let fix_unset = "set [stack] cpu_dma_latency_us = 0 (kestrel fly holds /dev/cpu_dma_latency for the flight; needs root or write access to the device): every wake-up otherwise pays the CPU's idle-exit latency";
    let Some(us) = cfg.stack.cpu_dma_latency_us else {
        return Item::new(
            "cpu_latency",
            false,
            false,
            format!(
                "no [stack] cpu_dma_latency_us (effective constraint now: {})",
                effective.map_or("unreadable".into(), |e| format!("{e} µs"))
            ),
            fix_unset,
            json!({"requested_us": null, "writable": null, "effective_us": effective}),
        );
    };
    let attempt = std::fs::OpenOptions::new().write(true).open(path);
    let writable = attempt.is_ok();
    Item::new(
        "cpu_latency",
        false,
        writable,
        format!(
            "cpu_dma_latency_us = {us}; {path}: {}",
            attempt.map_or_else(|e| format!("not writable ({e})"), |_| "writable".into())
        ),
        "run kestrel fly as root, or give its user write access to /dev/cpu_dma_latency (udev rule: KERNEL==\"cpu_dma_latency\", GROUP=\"kestrel\", MODE=\"0660\"); without it the flight goes on without the request",
        json!({"requested_us": us, "writable": writable, "effective_us": effective}),
    )
}

fn check_clocksource() -> Item {
    let cs = read_trim("/sys/devices/system/clocksource/clocksource0/current_clocksource");
    let avail = read_trim("/sys/devices/system/clocksource/clocksource0/available_clocksource");
    let name = cs.clone().unwrap_or_default();
    let (ok, required) = match name.as_str() {
        "" | "jiffies" => (false, true),
        "hpet" | "acpi_pm" => (false, false),
        _ => (true, true),
    };
    Item::new(
        "clocksource",
        required,
        ok,
        format!(
            "{} (available: {})",
            cs.as_deref().unwrap_or("(unreadable)"),
            avail.as_deref().unwrap_or("?")
        ),
        "use a fast, fine clock source (tsc on x86, arch_sys_counter on ARM): `echo tsc > /sys/devices/system/clocksource/clocksource0/current_clocksource`, or `clocksource=tsc tsc=reliable` on the kernel command line",
        json!({"current": cs, "available": avail}),
    )
}

fn check_ipc_root(cfg: &StackConfig) -> Item {
    let root = cfg
        .stack
        .root_dir
        .clone()
        .unwrap_or_else(|| kestrel_bus::default_root_dir(&cfg.stack.instance));
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    match std::fs::symlink_metadata(&root) {
        Ok(m) => {
            let values = json!({"path": root, "exists": true, "owner_uid": m.uid(), "mode": m.mode() & 0o7777, "euid": euid});
            match kestrel_bus::prepare_private_root(&root) {
                Ok(_) => Item::new(
                    "ipc_root",
                    true,
                    true,
                    format!(
                        "{} owner uid {} mode {:04o}",
                        root.display(),
                        m.uid(),
                        m.mode() & 0o7777
                    ),
                    "",
                    values,
                ),
                Err(e) => Item::new(
                    "ipc_root",
                    true,
                    false,
                    format!("{e}"),
                    "see the message (it names the fix)",
                    values,
                ),
            }
        }
        Err(_) => {
            // Nearest existing ancestor must be safe for the directory to be created safely.
            let mut anc = root.parent();
            while let Some(a) = anc {
                if a.exists() {
                    break;
                }
                anc = a.parent();
            }
            let a = anc.unwrap_or(Path::new("/"));
            let m = std::fs::metadata(a);
            let (ok, found, values) = match m {
                Ok(m) => {
                    let mode = m.mode() & 0o7777;
                    let owner_ok = m.uid() == 0 || m.uid() == euid;
                    let open = mode & 0o022 != 0 && mode & 0o1000 == 0;
                    (
                        owner_ok && !open,
                        format!(
                            "{} does not exist yet (created 0700 at start); nearest parent {} owner uid {} mode {mode:04o}",
                            root.display(),
                            a.display(),
                            m.uid()
                        ),
                        json!({"path": root, "exists": false, "parent": a, "parent_owner_uid": m.uid(), "parent_mode": mode, "euid": euid}),
                    )
                }
                Err(e) => (
                    false,
                    format!("{}: {e}", a.display()),
                    json!({"path": root, "exists": false}),
                ),
            };
            Item::new(
                "ipc_root",
                true,
                ok,
                found,
                "the parent must be owned by root or this user and not writable by group/others (unless sticky, like /tmp): fix its owner/mode or set [stack] root_dir elsewhere",
                values,
            )
        }
    }
}

fn check_certify(cfg: &StackConfig) -> Item {
    match crate::certify::verdict(cfg) {
        Ok((v, _, _)) => Item::new(
            "certify",
            true,
            v != crate::certify::Verdict::UnstableAsDeployed,
            format!("verdict {}", v.as_str()),
            "the loop is unstable as deployed: run `kestrel certify --config F` for the margins (rates, latencies, epsilon) and change the config",
            json!({"verdict": v.as_str()}),
        ),
        Err(e) => Item::new(
            "certify",
            true,
            false,
            format!("cannot analyse: {e:#}"),
            "fix the configuration's rates",
            Value::Null,
        ),
    }
}

fn check_ports(cfg: &StackConfig) -> Item {
    let mut binds: Vec<(&str, &str)> = Vec::new();
    if cfg.vision.source == VisionSource::Mavlink {
        binds.push(("vision.mavlink.bind", &cfg.vision.mavlink.bind));
    }
    if cfg.telemetry.enabled {
        binds.push(("telemetry.bind", &cfg.telemetry.bind));
    }
    if binds.is_empty() {
        return Item::skip(
            "mavlink_ports",
            "no MAVLink port configured (vision source not mavlink, telemetry off)",
        );
    }
    let mut res = Vec::new();
    let mut busy = Vec::new();
    for (field, addr) in &binds {
        let r = std::net::UdpSocket::bind(addr);
        if let Err(e) = &r {
            busy.push(format!("{field} = {addr}: {e}"));
        }
        res.push(json!({"field": field, "addr": addr, "free": r.is_ok()}));
    }
    let list: Vec<String> = binds.iter().map(|(f, a)| format!("{f} {a}")).collect();
    Item::new(
        "mavlink_ports",
        true,
        busy.is_empty(),
        if busy.is_empty() {
            format!("{} free", list.join(", "))
        } else {
            busy.join("; ")
        },
        "another program holds the port (`ss -ulpn | grep PORT`): stop it (another Kestrel instance, MAVProxy, a ground station on the same machine) or change the bind address",
        json!({"ports": res}),
    )
}

/// `access(2)` for the real uid/gid.
fn can(path: &Path, mode: libc::c_int) -> bool {
    CString::new(path.as_os_str().as_encoded_bytes())
        // SAFETY: `c` is a valid NUL-terminated path for the duration of the call.
        .map(|c| unsafe { libc::access(c.as_ptr(), mode) } == 0)
        .unwrap_or(false)
}

fn check_hardware(hw: &kestrel_hw::LinuxIoConfig) -> (Item, Item) {
    let dir = hw.iio_dir();
    let dev = hw.iio_dev();
    let mut problems = Vec::new();
    if !dir.is_dir() {
        problems.push(format!("{} missing", dir.display()));
    } else {
        if let Some(n) = &hw.imu.expect_name {
            let got = std::fs::read_to_string(dir.join("name")).unwrap_or_default();
            if got.trim() != n {
                problems.push(format!("name is {:?}, expected {n:?}", got.trim()));
            }
        }
        let mut need = vec![
            "anglvel_x",
            "anglvel_y",
            "anglvel_z",
            "accel_x",
            "accel_y",
            "accel_z",
            "timestamp",
        ];
        if hw.imu.magnetometer {
            need.extend(["magn_x", "magn_y", "magn_z"]);
        }
        for c in need {
            let en = dir.join("scan_elements").join(format!("in_{c}_en"));
            if !en.exists() {
                problems.push(format!("no channel in_{c}"));
            } else if !can(&en, libc::W_OK) {
                problems.push(format!("{} not writable", en.display()));
            }
        }
        let be = dir.join("buffer/enable");
        if !can(&be, libc::W_OK) {
            problems.push(format!("{} not writable", be.display()));
        }
    }
    if !can(&dev, libc::R_OK) {
        problems.push(format!("{} missing or not readable", dev.display()));
    }
    let imu = Item::new(
        "imu_device",
        true,
        problems.is_empty(),
        if problems.is_empty() {
            format!(
                "{} and {} present and accessible",
                dir.display(),
                dev.display()
            )
        } else {
            problems.join("; ")
        },
        "load the IMU driver / device-tree overlay (README: Flying real hardware), check io.linux.imu.device against /sys/bus/iio/devices/*/name, and give the service user access (udev rule for iio:device*)",
        json!({"dir": dir, "dev": dev, "problems": problems}),
    );
    let mut pp = Vec::new();
    for (i, m) in hw.pwm.motors.iter().enumerate() {
        let chip = hw.pwm_chip_dir(m.chip);
        let ch = chip.join(format!("pwm{}", m.channel));
        if !chip.is_dir() {
            pp.push(format!("motor {i}: {} missing", chip.display()));
            continue;
        }
        let npwm: Option<u32> = std::fs::read_to_string(chip.join("npwm"))
            .ok()
            .and_then(|s| s.trim().parse().ok());
        if npwm.is_some_and(|n| m.channel >= n) {
            pp.push(format!(
                "motor {i}: channel {} >= npwm {}",
                m.channel,
                npwm.unwrap_or(0)
            ));
            continue;
        }
        if ch.is_dir() {
            for a in ["period", "duty_cycle", "enable"] {
                if !can(&ch.join(a), libc::W_OK) {
                    pp.push(format!("motor {i}: {} not writable", ch.join(a).display()));
                }
            }
        } else if !can(&chip.join("export"), libc::W_OK) {
            pp.push(format!(
                "motor {i}: {} not writable",
                chip.join("export").display()
            ));
        }
    }
    let pwm = Item::new(
        "pwm_channels",
        true,
        pp.is_empty(),
        if pp.is_empty() {
            format!(
                "{} motor channels present and writable",
                hw.pwm.motors.len()
            )
        } else {
            pp.join("; ")
        },
        "enable the PWM controller (device-tree overlay), check io.linux.pwm.motors against /sys/class/pwm/pwmchip*/npwm, and give the service user write access (udev rule for the pwm subsystem)",
        json!({"problems": pp}),
    );
    (imu, pwm)
}

/// Run every check.
pub fn check_all(cfg: &StackConfig, hw: Option<&kestrel_hw::LinuxIoConfig>) -> Vec<Item> {
    let (pins, iso) = check_cpus(cfg);
    let mut items = vec![
        check_sched(cfg),
        check_memlock(cfg),
        check_rt_throttling(cfg),
        pins,
        iso,
        check_governor(cfg),
        check_cpu_latency(cfg),
        check_clocksource(),
        check_ipc_root(cfg),
        check_certify(cfg),
        check_ports(cfg),
        Item::new(
            "timing",
            false,
            cfg.stack.timing == Timing::Realtime,
            format!("stack.timing = {:?}", cfg.stack.timing).to_lowercase(),
            "set [stack] timing = \"realtime\" to fly on the wall clock (lockstep is for simulation)",
            Value::Null,
        ),
    ];
    match hw {
        Some(h) => {
            let (a, b) = check_hardware(h);
            items.push(a);
            items.push(b);
        }
        None => {
            items.push(Item::skip(
                "imu_device",
                "no --hardware file (simulated io backend)",
            ));
            items.push(Item::skip(
                "pwm_channels",
                "no --hardware file (simulated io backend)",
            ));
        }
    }
    items
}

/// The table as text.
pub fn render(origin: &str, items: &[Item], go: bool) -> String {
    let mut o = format!("kestrel preflight: {origin}\n");
    for it in items {
        let tag = match it.status {
            Status::Go => "GO   ",
            Status::NoGo => "NO-GO",
            Status::Warn => "WARN ",
            Status::Skip => "SKIP ",
        };
        o.push_str(&format!("  {tag} {:<14} {}\n", it.id, it.found));
        if !it.fix.is_empty() {
            o.push_str(&format!("        {:<14} fix: {}\n", "", it.fix));
        }
    }
    o.push_str(if go {
        "preflight: GO\n"
    } else {
        "preflight: NO-GO (a required item failed)\n"
    });
    o
}

/// The `[io.linux]` tables of `path`: a hardware file (only `[io.linux]`, see
/// `kestrel_hw::config`) or a whole stack configuration with `[io] backend =
/// "linux"` (for `--hardware F` of preflight, motor-test and install).
///
/// # Errors
/// Neither parses with `[io.linux]`: the hardware file's error (naming the field), plus
/// the stack config's when that parsed but has no `[io.linux]`.
pub fn load_linux_io(path: &Path) -> anyhow::Result<kestrel_hw::LinuxIoConfig> {
    match kestrel_hw::load_hardware_file(path) {
        Ok(c) => Ok(c),
        Err(hw_err) => match kestrel_config::load(path) {
            Ok(cfg) => cfg.io.linux.ok_or_else(|| {
                crate::UsageError(format!(
                    "{}: a stack configuration without [io.linux] (set io.backend = \"linux\" and add the [io.linux] tables)",
                    path.display()
                ))
                .into()
            }),
            Err(_) => Err(crate::UsageError(hw_err.to_string()).into()),
        },
    }
}

/// `kestrel preflight`; returns whether every required item is go.
///
/// # Errors
/// An invalid config or hardware file, or the JSON cannot be written.
pub fn run(args: &PreflightArgs) -> anyhow::Result<bool> {
    let origin = args.config.display().to_string();
    let cfg = kestrel_config::load(&args.config)?;
    // --hardware F wins; else the stack config's own [io.linux] (io.backend = "linux").
    let hw = match &args.hardware {
        Some(h) => Some(load_linux_io(h)?),
        None => cfg.io.linux.clone(),
    };
    let items = check_all(&cfg, hw.as_ref());
    let go = items.iter().all(|i| i.status != Status::NoGo);
    let report = json!({"schema": SCHEMA, "config": origin, "go": go, "items": items});
    match args.json.as_deref() {
        Some(p) if p == Path::new("-") => {
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Some(p) => {
            std::fs::write(p, serde_json::to_string_pretty(&report)? + "\n")
                .with_context(|| format!("cannot write {}", p.display()))?;
            print!("{}", render(&origin, &items, go));
        }
        None => print!("{}", render(&origin, &items, go)),
    }
    Ok(go)
}
