//! `kestrel fly` in real time: config/sitl.toml converges, every process runs
//! at its configured rate, nothing is left running afterwards; `kestrel goto`
//! moves the vehicle; Ctrl-C (SIGINT to the launcher) stops the whole stack.
//!
//! The flights of this file run one at a time (a lock), so they do not
//! disturb each other's rates on a small machine.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn realtime_sitl_converges_at_configured_rates_and_leaves_nothing() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rt");
    let inst = instance("rt20");
    let o = fly(
        &repo().join("config/sitl.toml"),
        &out,
        &inst,
        &["--timing", "realtime", "--duration-s", "20"],
    );
    assert_ok(&o, "kestrel fly (realtime)");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let s = summary_json(&out);
    let err = s["final_position_error_norm_m"].as_f64().unwrap();
    assert!(err < 0.2, "final position error {err} m >= 0.2 m\n{stdout}");
    assert!((s["duration_s"].as_f64().unwrap() - 20.0).abs() < 1e-6);
    for p in processes_json(&out) {
        let cfg = p["configured_rate_hz"].as_f64().unwrap();
        let got = p["achieved_rate_hz"]
            .as_f64()
            .unwrap_or_else(|| panic!("no achieved rate for {p}\n{stdout}"));
        assert!(
            (got - cfg).abs() <= 0.1 * cfg,
            "{}: achieved {got} Hz, configured {cfg} Hz\n{stdout}",
            p["name"]
        );
        assert_eq!(p["exit"], "exit status: 0", "{p}");
    }
    assert_nothing_left(&out, &inst);
}

/// Spawn `kestrel fly` on sitl.toml with its stdout collected as it comes.
fn spawn_fly(
    extra: &[&str],
    out: &std::path::Path,
    inst: &str,
) -> (std::process::Child, Collected) {
    spawn_fly_with(&repo().join("config/sitl.toml"), extra, out, inst)
}

/// [`spawn_fly`] with the configuration `cfg`.
fn spawn_fly_with(
    cfg: &std::path::Path,
    extra: &[&str],
    out: &std::path::Path,
    inst: &str,
) -> (std::process::Child, Collected) {
    let mut child = fly_cmd(cfg, out, inst, extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let text = Collected::start(&mut child);
    (child, text)
}

/// Wait until the stack in run folder `out` released the vehicle (its
/// stack.log says the clock starts); the stack.log path.
fn wait_released(out: &std::path::Path) -> std::path::PathBuf {
    let log = out.join("stack.log");
    wait_for(30.0, "the vehicle to be released", || {
        std::fs::read_to_string(&log).is_ok_and(|l| l.contains("armed: the clock starts"))
    });
    log
}

fn wait_exit(child: &mut std::process::Child, timeout_s: u64) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if t0.elapsed() > Duration::from_secs(timeout_s) {
            let _ = child.kill();
            panic!("the launcher did not exit within {timeout_s} s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn goto_moves_the_vehicle_to_the_new_setpoint() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("goto");
    let inst = instance("goto");
    let (mut child, text) = spawn_fly(&["--timing", "realtime", "--duration-s", "30"], &out, &inst);
    wait_for(30.0, "the launcher to start the processes", || {
        text.so_far().contains("processes (pid)")
    });
    // Bad requests are refused before anything is sent.
    let bad = Command::new(kestrel_bin())
        .args(["goto", "nan", "0", "0", "--instance", &inst])
        .output()
        .unwrap();
    assert_eq!(
        bad.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let target = [2.0, -2.0, 1.5];
    let o = Command::new(kestrel_bin())
        .args([
            "goto",
            "2",
            "-2",
            "1.5",
            "--yaw-deg",
            "0",
            "--instance",
            &inst,
            "--timeout-s",
            "30",
        ])
        .output()
        .unwrap();
    assert_ok(&o, "kestrel goto");
    assert!(String::from_utf8_lossy(&o.stdout).contains("applied"));
    let status = wait_exit(&mut child, 120);
    let stdout = text.all(30.0);
    assert!(status.success(), "{status}\n{stdout}");
    let s = summary_json(&out);
    let p = s["final_state"]["position_m"].as_array().unwrap();
    let d: f64 = (0..3)
        .map(|i| (p[i].as_f64().unwrap() - target[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        d < 0.25,
        "final position {p:?} is {d} m from the goto target {target:?}\n{stdout}"
    );
    // The recorder follows the applied setpoint: its error is w.r.t. the new chi_d.
    let err = s["final_position_error_norm_m"].as_f64().unwrap();
    assert!((err - d).abs() < 1e-9, "{err} vs {d}");
    assert_nothing_left(&out, &inst);
}

#[test]
fn sigint_to_the_launcher_stops_the_whole_stack() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("int");
    let inst = instance("sigint");
    let (mut child, text) = spawn_fly(
        &["--timing", "realtime", "--duration-s", "120"],
        &out,
        &inst,
    );
    let log = wait_released(&out);
    assert_eq!(processes_mentioning(&inst).len(), 5); // launcher + 4
    // SAFETY: plain kill(2) on our own child.
    let rc = unsafe { libc_kill(child.id() as i32, 2) };
    assert_eq!(rc, 0);
    let status = wait_exit(&mut child, 60);
    let stdout = text.all(30.0);
    // Interrupted by SIGINT after a clean stop: 130 (README, exit codes).
    assert_eq!(status.code(), Some(130), "{status}\n{stdout}");
    assert!(stdout.contains("interrupted (SIGINT)"), "{stdout}");
    assert!(out.join("trajectory.csv").exists());
    let l = std::fs::read_to_string(&log).unwrap();
    let disarm = l
        .find("published the disarm command")
        .expect("attitude disarmed");
    let io_stop = l.find("stopped process=\"io\"").expect("io stopped");
    assert!(
        disarm < io_stop,
        "io stopped before attitude disarmed:\n{l}"
    );
    assert_nothing_left(&out, &inst);
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

#[test]
fn a_process_that_dies_is_reported_and_the_stack_is_stopped() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("die");
    let inst = instance("die");
    let (mut child, text) = spawn_fly(
        &["--timing", "realtime", "--duration-s", "120"],
        &out,
        &inst,
    );
    wait_released(&out);
    let line = text.so_far();
    let pids = line
        .lines()
        .find(|l| l.contains("processes (pid)"))
        .unwrap()
        .to_string();
    // io owns the plant: its death ends a realtime run (guidance and vision
    // would be restarted by their default `on_failure` policy; tests/faults.rs
    // covers those).
    let io: i32 = pids
        .split("io ")
        .nth(1)
        .and_then(|s| s.split(',').next())
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    // SAFETY: plain kill(2) of the io child of our launcher.
    assert_eq!(unsafe { libc_kill(io, 9) }, 0);
    let status = wait_exit(&mut child, 60);
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("process io"), "{stderr}");
    assert!(stderr.contains("exited early"), "{stderr}");
    assert!(stderr.contains("signal: 9"), "{stderr}");
    assert_nothing_left(&out, &inst);
}

/// The pids of the four processes from the launcher's "processes (pid)" line.
fn process_pids(text: &str) -> Vec<i32> {
    let line = text
        .lines()
        .find(|l| l.contains("processes (pid)"))
        .unwrap_or_else(|| panic!("no pid line in\n{text}"));
    line.split(':')
        .nth(1)
        .unwrap()
        .split(',')
        .map(|s| s.split_whitespace().nth(1).unwrap().parse().unwrap())
        .collect()
}

/// A pause of the whole host (every process stopped at once, as a VM or
/// laptop suspend does) is not a failure of any process: no watchdog may
/// blame its producer for time the watching process itself did not run.
/// Before the fix, a 0.1 s pause on the CI VM made io's command watchdog cut
/// the motors for the rest of the pause, and the paper's soft position gains
/// turned that into a 1.3 m sag.
#[test]
fn a_pause_of_the_whole_stack_trips_no_failsafe_and_the_flight_converges() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("pause");
    let inst = instance("pause");
    let (mut child, text) = spawn_fly(&["--timing", "realtime", "--duration-s", "20"], &out, &inst);
    wait_released(&out);
    let pids = process_pids(&text.so_far());
    assert_eq!(pids.len(), 4, "{pids:?}");
    // Mid-flight (the vehicle near the setpoint, still settling): stop the
    // launcher and all four processes for 300 ms (6 command timeouts).
    std::thread::sleep(Duration::from_secs(10));
    let all: Vec<i32> = std::iter::once(child.id() as i32).chain(pids).collect();
    for p in &all {
        // SAFETY: plain kill(2) of our launcher and its children.
        assert_eq!(unsafe { libc_kill(*p, 19) }, 0, "SIGSTOP {p}");
    }
    std::thread::sleep(Duration::from_millis(300));
    for p in all.iter().rev() {
        // SAFETY: as above (SIGCONT).
        assert_eq!(unsafe { libc_kill(*p, 18) }, 0, "SIGCONT {p}");
    }
    let status = wait_exit(&mut child, 120);
    let stdout = text.all(30.0);
    assert!(status.success(), "{status}\n{stdout}");
    // The pause happened where it matters: io missed its ~300 plant deadlines.
    let io = processes_json(&out)
        .into_iter()
        .find(|p| p["name"] == "io")
        .unwrap();
    let missed = io["missed_samples"].as_u64().unwrap();
    assert!(missed >= 250, "io missed only {missed} ticks\n{stdout}");
    assert!(
        stdout.contains("reliability: 0 failsafe events"),
        "a failsafe fired on a pause of the whole stack:\n{stdout}"
    );
    let err = summary_json(&out)["final_position_error_norm_m"]
        .as_f64()
        .unwrap();
    assert!(err < 0.2, "final position error {err} m >= 0.2 m\n{stdout}");
    assert_nothing_left(&out, &inst);
}

/// A flight of `text` (a variant of sitl.toml) in real time for up to 120 s,
/// written to and flown in `dir`, once the stack released the vehicle.
struct Released {
    child: std::process::Child,
    shared: Collected,
    out: std::path::PathBuf,
    inst: String,
    log: std::path::PathBuf,
}

fn fly_released(dir: &std::path::Path, name: &str, text: &str) -> Released {
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(&cfg, text).unwrap();
    let out = dir.join(name);
    let inst = instance(name);
    let (child, shared) = spawn_fly_with(
        &cfg,
        &["--timing", "realtime", "--duration-s", "120"],
        &out,
        &inst,
    );
    let log = wait_released(&out);
    Released {
        child,
        shared,
        out,
        inst,
        log,
    }
}

/// Ctrl-C to the launcher; it must exit 130 within 60 s.
fn interrupt(child: &mut std::process::Child) {
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc_kill(child.id() as i32, 2) }, 0);
    let status = wait_exit(child, 60);
    assert_eq!(status.code(), Some(130), "{status}");
}

/// Field 19 (nice) of `/proc/<pid>/stat` (the kernel's own format; the
/// command name in parentheses may hold spaces): the main thread, which
/// runs each process's loop.
fn kernel_nice(pid: i32) -> i32 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after = &stat[stat.rfind(')').unwrap() + 2..];
    after.split(' ').nth(16).unwrap().parse().unwrap()
}

/// `[processes.<name>] nice` is applied by `kestrel fly` too (not only as
/// systemd's `Nice=`): while the stack flies, the kernel shows each process
/// at the launcher's nice plus its configured one (none: unchanged), and
/// stack.log reports it applied.
#[test]
fn configured_nice_values_are_applied_to_the_flying_processes() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("config/sitl.toml"))
        .unwrap()
        .replace(
            "[processes.guidance]\nmlockall = false\n",
            "[processes.guidance]\nmlockall = false\nnice = 4\n",
        )
        .replace(
            "[processes.vision]\nmlockall = false\n",
            "[processes.vision]\nmlockall = false\nnice = 9\n",
        );
    assert_eq!(text.matches("\nnice = ").count(), 2, "sitl.toml changed");
    let Released {
        mut child,
        shared,
        out,
        inst,
        log,
    } = fly_released(tmp.path(), "nice", &text);
    let launcher = kernel_nice(child.id() as i32);
    let line = shared.so_far();
    let pids = process_pids(&line);
    let names = ["vision", "guidance", "attitude", "io"];
    let line = line
        .lines()
        .find(|l| l.contains("processes (pid)"))
        .unwrap();
    let mut seen = Vec::new();
    for (name, pid) in names.iter().zip(&pids) {
        assert!(line.contains(&format!("{name} {pid}")), "{line}");
        seen.push((*name, kernel_nice(*pid) - launcher));
    }
    interrupt(&mut child);
    assert_eq!(
        seen,
        [("vision", 9), ("guidance", 4), ("attitude", 0), ("io", 0)],
        "nice relative to the launcher's"
    );
    let l = std::fs::read_to_string(&log).unwrap();
    for name in ["vision", "guidance"] {
        let rt = l
            .lines()
            .find(|x| x.contains("RT settings") && x.contains(&format!("process=\"{name}\"")))
            .unwrap_or_else(|| panic!("no RT settings line of {name} in\n{l}"));
        let want = if name == "vision" {
            "nice=9 applied"
        } else {
            "nice=4 applied"
        };
        assert!(rt.contains(want), "{rt}");
    }
    assert_nothing_left(&out, &inst);
}

#[test]
fn prerequisite_cpu_dma_latency() {
    kestrel_system_tests::prereq::CPU_DMA_LATENCY.assert_present();
}

/// The kernel's effective CPU latency constraint, µs: `/dev/cpu_dma_latency`
/// read back in the kernel's own format (a native-endian s32).
fn kernel_cpu_latency_us() -> i32 {
    let mut b = [0u8; 4];
    std::io::Read::read_exact(
        &mut std::fs::File::open("/dev/cpu_dma_latency").unwrap(),
        &mut b,
    )
    .unwrap();
    i32::from_ne_bytes(b)
}

/// `[stack] cpu_dma_latency_us = 0`: while the stack flies the kernel's own
/// device reads 0 (the request is held), stack.log says so for the launcher,
/// io and attitude, and once the stack has exited the request is gone.
#[test]
fn the_cpu_latency_request_is_held_for_the_flight_and_released_after() {
    if !kestrel_system_tests::prereq::CPU_DMA_LATENCY.available() {
        return;
    }
    let _g = serial();
    let before = kernel_cpu_latency_us();
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("config/sitl.toml"))
        .unwrap()
        .replacen("[stack]\n", "[stack]\ncpu_dma_latency_us = 0\n", 1);
    assert!(text.contains("cpu_dma_latency_us = 0"), "sitl.toml changed");
    let Released {
        mut child,
        out,
        inst,
        log,
        ..
    } = fly_released(tmp.path(), "pmqos", &text);
    let during = kernel_cpu_latency_us();
    interrupt(&mut child);
    assert_eq!(during, 0, "the kernel's constraint while the stack flies");
    if before != 0 {
        assert_ne!(
            kernel_cpu_latency_us(),
            0,
            "released once the launcher exited (before the flight: {before} µs)"
        );
    }
    let l = std::fs::read_to_string(&log).unwrap();
    assert!(
        l.contains("cpu latency request: 0 µs held on /dev/cpu_dma_latency"),
        "{l}"
    );
    // io and attitude hold it too (their own request, for systemd units).
    for name in ["io", "attitude"] {
        assert!(
            l.lines().any(|x| x.contains("cpu latency request held")
                && x.contains(&format!("process=\"{name}\""))),
            "no request of {name} in\n{l}"
        );
    }
    assert_nothing_left(&out, &inst);
}
