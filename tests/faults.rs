//! Fault injection into the real processes of `kestrel fly` (issue 6): SIGKILL
//! of each process mid-flight, restarts, malformed poses, a stack killed
//! outright followed by a new flight of the same instance, and two stacks side
//! by side. Config: tests/configs/faults_sitl.toml (ground plane at z = 3 m,
//! e3 down; 12 s flight). Realtime flights run one at a time (a lock); every
//! test asserts conditions read from the run folder (flight.mcap, summary),
//! never timings. The fault moments are chosen on the stack's own clock (a
//! subscriber of the test's own reads io's `PlantTruth` on the instance's
//! bus: the fault comes when io has integrated that much flight time), and
//! each landing gets the flight time the failsafe's own figures need
//! ([`landing_duration_s`]), so a slow host delays a fault instead of
//! moving it or cutting the landing short.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;
use kestrel_bus::msg::mode;
use kestrel_recorder::read_mcap_log;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::Mutex;

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn base_config() -> String {
    std::fs::read_to_string(repo().join("tests/configs/faults_sitl.toml")).unwrap()
}

/// The faults config with `extra` appended (and `[processes.guidance]`
/// replaced when `guidance` is given), written into `dir`.
fn config_with(dir: &Path, guidance: Option<&str>, extra: &str) -> PathBuf {
    let mut text = base_config();
    if let Some(g) = guidance {
        text = text.replace(
            "[processes.guidance]\nmlockall = false",
            &format!("[processes.guidance]\nmlockall = false\n{g}"),
        );
    }
    text.push_str(extra);
    let p = dir.join("faults.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn spawn_fly(config: &Path, out: &Path, inst: &str, extra: &[&str]) -> Child {
    fly_cmd(config, out, inst, extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Pid of the `kestrel process <role>` of instance `inst`, once running.
fn pid_of(role: &str, inst: &str) -> u32 {
    let mut pid = 0;
    wait_for(60.0, &format!("{role} to start"), || {
        pid = processes_mentioning(inst)
            .into_iter()
            .find(|(_, c)| c.contains(&format!("process {role} ")))
            .map_or(0, |(p, _)| p);
        pid != 0
    });
    pid
}

/// The stack's own clock: io's `PlantTruth` of instance `inst`, read by a
/// subscriber of the test's own (same bus options as the processes of
/// `tests/configs/faults_sitl.toml`: default root directory, events).
struct StackClock {
    truth: kestrel_bus::Subscriber<kestrel_bus::msg::PlantTruth>,
    _bus: kestrel_bus::Bus,
    step_hz: f64,
}

impl StackClock {
    fn open(inst: &str) -> Self {
        let cfg = kestrel_config::load(repo().join("tests/configs/faults_sitl.toml")).unwrap();
        let bus = kestrel_bus::Bus::open(
            &kestrel_bus::BusOptions::new(inst, "faults-test-clock").with_events(true),
        )
        .unwrap();
        let truth = bus.subscriber().unwrap();
        Self {
            truth,
            _bus: bus,
            step_hz: cfg.plant.step_hz,
        }
    }

    /// Wait until io has integrated `t_s` of flight after the release: a
    /// `PlantTruth` of tick ≥ t_s · step_hz (its `seq` is tick + 1; on the
    /// stand io publishes tick 0 only). Guard: 120 s of wall time.
    fn wait_flight_time(&mut self, t_s: f64) {
        let tick = (t_s * self.step_hz).round() as u64;
        let truth = &mut self.truth;
        wait_for(120.0, &format!("io to reach flight time {t_s} s"), || {
            let mut reached = false;
            while let Some(t) = truth.receive().unwrap() {
                reached |= t.header.seq > tick;
            }
            reached
        });
    }
}

/// The flight time a fault at `fault_s` needs for its landing to finish, from
/// the config's own figures: the detection (`detect_ms`, e.g. the setpoint
/// timeout, or the vision timeout plus the hold), the descent from the
/// setpoint to the ground at `failsafe.descent_rate_mps` with 50 % margin,
/// and 1 s for touchdown and disarm.
fn landing_duration_s(fault_s: f64, detect_ms: f64) -> f64 {
    let cfg = kestrel_config::load(repo().join("tests/configs/faults_sitl.toml")).unwrap();
    let height_m = cfg.plant.ground_z_m.unwrap() - cfg.guidance.setpoint_m[2];
    assert!(height_m > 0.0, "the setpoint must be above the ground");
    fault_s + detect_ms * 1e-3 + 1.5 * height_m / cfg.failsafe.descent_rate_mps + 1.0
}

/// The `--duration-s` argument for [`landing_duration_s`].
fn duration_arg(fault_s: f64, detect_ms: f64) -> String {
    format!("{:.1}", landing_duration_s(fault_s, detect_ms))
}

/// The configured failsafe figures of tests/configs/faults_sitl.toml.
fn failsafe_cfg() -> kestrel_config::FailsafeSection {
    kestrel_config::load(repo().join("tests/configs/faults_sitl.toml"))
        .unwrap()
        .failsafe
}

/// SIGKILL `role` once io has integrated `after_s` of flight after the
/// release (on the stack's clock, [`StackClock`]).
fn kill_after_release(role: &str, inst: &str, _out: &Path, after_s: f64) -> u32 {
    let pid = pid_of(role, inst);
    let mut clock = StackClock::open(inst);
    clock.wait_flight_time(after_s);
    drop(clock);
    // SAFETY: kill(2) on a pid we just found; no memory effects.
    let rc = unsafe { libc_kill(pid as i32, 9) };
    assert_eq!(rc, 0, "kill {role} pid {pid}");
    pid
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

fn finish(child: Child, what: &str) -> std::process::Output {
    let o = child.wait_with_output().unwrap();
    eprintln!(
        "--- {what} stdout\n{}\n--- stderr\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

struct Log {
    by_topic: HashMap<String, Vec<(u32, serde_json::Value)>>,
}

fn read_log(out: &Path) -> Log {
    let log = read_mcap_log(out.join("flight.mcap")).unwrap();
    assert!(log.complete, "flight.mcap incomplete: {:?}", log.stopped_by);
    let mut by_topic: HashMap<String, Vec<(u32, serde_json::Value)>> = HashMap::new();
    for m in log.messages {
        by_topic
            .entry(m.topic)
            .or_default()
            .push((m.sequence, m.value));
    }
    Log { by_topic }
}

impl Log {
    fn topic(&self, t: &str) -> &[(u32, serde_json::Value)] {
        self.by_topic.get(t).map_or(&[], Vec::as_slice)
    }

    /// Sequence numbers of `t` contiguous (each incarnation of a restarted
    /// publisher restarts at 1: a drop to 1 starts a new run).
    fn assert_contiguous(&self, t: &str) {
        let msgs = self.topic(t);
        assert!(!msgs.is_empty(), "no {t} in the log");
        for w in msgs.windows(2) {
            let (a, b) = (w[0].0, w[1].0);
            assert!(b == a + 1 || b <= 1, "{t}: sequence {a} then {b}");
        }
    }

    /// Sequence numbers of `t` strictly contiguous: its publisher was never
    /// restarted, so a drop to 1 would be a restart nobody asked for.
    fn assert_never_restarted(&self, t: &str) {
        let msgs = self.topic(t);
        assert!(!msgs.is_empty(), "no {t} in the log");
        for w in msgs.windows(2) {
            let (a, b) = (w[0].0, w[1].0);
            assert_eq!(
                b,
                a + 1,
                "{t}: sequence {a} then {b} (publisher not restarted)"
            );
        }
    }

    /// Number of sequence resets (drops to 1) of `t`, with contiguity between them.
    fn restarts_of(&self, t: &str) -> usize {
        self.assert_contiguous(t);
        self.topic(t).windows(2).filter(|w| w[1].0 <= 1).count()
    }

    fn events(&self) -> Vec<String> {
        self.topic("/event")
            .iter()
            .map(|(_, v)| format!("{} {}", v["kind"], v["text"]))
            .collect()
    }
}

/// Command modes in order, with consecutive repeats collapsed.
fn command_modes(log: &Log) -> Vec<u64> {
    let mut modes: Vec<u64> = Vec::new();
    for (_, v) in log.topic("/actuator_command") {
        let m = v["mode"].as_u64().unwrap();
        if modes.last() != Some(&m) {
            modes.push(m);
        }
    }
    modes
}

/// What the vehicle did from `from_s` (flight-log time of /plant_truth, s)
/// until the first ground contact after it.
#[derive(Debug)]
struct Landing {
    /// Largest tilt (angle between body z and e3), degrees.
    max_tilt_deg: f64,
    /// Largest downward speed (+e3), m/s.
    max_descent_mps: f64,
    /// Downward speed on the last sample before contact, m/s.
    touchdown_mps: f64,
    /// Stamp of the first contact, ns.
    contact_ns: u64,
}

fn landing(log: &Log, from_ns: u64) -> Landing {
    let truth = log.topic("/plant_truth");
    let mut l = Landing {
        max_tilt_deg: 0.0,
        max_descent_mps: f64::NEG_INFINITY,
        touchdown_mps: f64::NAN,
        contact_ns: 0,
    };
    for (_, v) in truth {
        let t = v["header"]["stamp_ns"].as_u64().unwrap();
        if t < from_ns {
            continue;
        }
        if v["ground_contact"].as_u64() == Some(1) {
            l.contact_ns = t;
            break;
        }
        let q: Vec<f64> = v["quaternion_wxyz"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        // (R e3)·e3 = 1 − 2 (qx² + qy²).
        let cos_tilt = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]);
        l.max_tilt_deg = l
            .max_tilt_deg
            .max(cos_tilt.clamp(-1.0, 1.0).acos().to_degrees());
        let vz = v["velocity_mps"][2].as_f64().unwrap();
        l.max_descent_mps = l.max_descent_mps.max(vz);
        l.touchdown_mps = vz;
    }
    assert!(l.contact_ns > 0, "no ground contact after {from_ns} ns");
    l
}

/// Stamp of the first /event whose text contains `text`, ns.
/// Flight time of monotonic stamp `ns`, s: since io's tick 0 after the
/// release (the last `PlantTruth` of seq 1; on the stand io publishes seq 1).
fn flight_time_s(log: &Log, ns: u64) -> f64 {
    let epoch = log
        .topic("/plant_truth")
        .iter()
        .rev()
        .find(|(_, v)| v["header"]["seq"].as_u64() == Some(1))
        .map(|(_, v)| v["header"]["stamp_ns"].as_u64().unwrap())
        .expect("io's tick 0 in the log");
    (ns as f64 - epoch as f64) * 1e-9
}

/// The fault came at flight time `fault_s` (the stack's clock) and its
/// failsafe `detect_ms` later: the event at `[fault + detect − one sender
/// period of 32 ms, fault + detect + 0.3 s]` (the test's 20 ms poll, the
/// signal's delivery, the host).
fn assert_detected_at(log: &Log, text: &str, fault_s: f64, detect_ms: f64) {
    let t = flight_time_s(log, event_stamp(log, text));
    let lo = fault_s + detect_ms * 1e-3 - 0.032;
    let hi = fault_s + detect_ms * 1e-3 + 0.3;
    assert!(
        (lo..=hi).contains(&t),
        "{text:?} at flight time {t:.3} s, expected within [{lo:.3}, {hi:.3}] s"
    );
}

fn event_stamp(log: &Log, text: &str) -> u64 {
    log.topic("/event")
        .iter()
        .find(|(_, v)| v["text"].as_str().is_some_and(|t| t.contains(text)))
        .map(|(_, v)| v["stamp_ns"].as_u64().unwrap())
        .unwrap_or_else(|| panic!("no event {text:?}: {:?}", log.events()))
}

/// The landing failsafe's own figures (tests/configs/faults_sitl.toml and the
/// `[failsafe]` defaults): descent 0.5 m/s, reached open loop after
/// v / ((1 − 0.9) g) = 0.51 s at 0.9 m g; level attitude. Bounds: descent and
/// touchdown ≤ 0.5 + 0.15 m/s (open loop: the rotor lag, the hover thrust
/// error of the noisy IMU-only attitude loop), tilt ≤ 10° (Rd level; the
/// initial attitude error of the hand-over), disarm ≤ 20 ms after contact
/// (attitude acts on its next 500 Hz sample; the host).
fn assert_safe_landing(log: &Log, from_ns: u64) {
    let l = landing(log, from_ns);
    eprintln!("landing: {l:?}");
    assert!(
        l.max_tilt_deg <= 10.0,
        "tilt {} deg while landing",
        l.max_tilt_deg
    );
    assert!(
        l.max_descent_mps <= 0.65,
        "descent {} m/s",
        l.max_descent_mps
    );
    assert!(
        l.touchdown_mps <= 0.65 && l.touchdown_mps > 0.0,
        "touchdown at {} m/s",
        l.touchdown_mps
    );
    let disarm = log
        .topic("/actuator_command")
        .iter()
        .map(|(_, v)| v)
        .find(|v| v["header"]["stamp_ns"].as_u64().unwrap() >= l.contact_ns && v["armed"] == 0)
        .expect("disarmed after the contact");
    let dt_ms = (disarm["header"]["stamp_ns"].as_u64().unwrap() - l.contact_ns) as f64 * 1e-6;
    assert!(dt_ms <= 20.0, "disarmed {dt_ms} ms after the contact");
}

fn final_truth(log: &Log) -> serde_json::Value {
    log.topic("/plant_truth").last().unwrap().1.clone()
}

#[test]
fn lockstep_malformed_poses_are_rejected_counted_and_do_not_change_the_flight() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, "\n[faults]\nmalformed_pose_every_n = 5\n");
    let out = tmp.path().join("fly");
    let inst = instance("malformed");
    let o = fly(
        &cfg,
        &out,
        &inst,
        &["--timing", "lockstep", "--duration-s", "6"],
    );
    assert_ok(&o, "kestrel fly (lockstep, malformed poses)");
    let sim_out = tmp.path().join("sim");
    let s = sim(&cfg, &sim_out, &["--duration-s", "6"]);
    assert_ok(&s, "kestrel sim");
    // Every malformed pose was dropped before the law: same trajectory bytes.
    assert_eq!(
        std::fs::read(out.join("trajectory.csv")).unwrap(),
        std::fs::read(sim_out.join("trajectory.csv")).unwrap(),
        "malformed poses changed the flight"
    );
    let log = read_log(&out);
    let total = log.topic("/pose").len() as u64;
    // Real poses R and malformed ones floor(R / 5): R + floor(R / 5) = total.
    let real = (0..=total).find(|r| r + r / 5 == total).unwrap();
    let injected = total - real;
    assert!(injected >= 5, "only {injected} malformed poses");
    let guidance_final = log
        .topic("/status")
        .iter()
        .filter(|(_, v)| {
            v["process"].as_u64() == Some(u64::from(kestrel_bus::msg::process_id::GUIDANCE))
        })
        .map(|(_, v)| v["rejected_inputs"].as_u64().unwrap())
        .max()
        .unwrap();
    assert_eq!(
        guidance_final, injected,
        "rejections != injected malformed poses"
    );
    // The typed reject counts guidance publishes at its exit (before its
    // final status) reach the flight log as its one `reject_counts` event,
    // and their reasons add up to the injected poses.
    let counts: Vec<&serde_json::Value> = log
        .topic("/event")
        .iter()
        .map(|(_, v)| v)
        .filter(|v| v["kind"] == "reject_counts")
        .collect();
    assert_eq!(counts.len(), 1, "reject_counts events: {counts:?}");
    let text = counts[0]["text"].as_str().unwrap();
    let reasons = text
        .strip_prefix("rejected inputs by reason: ")
        .and_then(|t| t.split(';').next())
        .unwrap_or_else(|| panic!("reject_counts text {text:?}"));
    let sum: u64 = reasons
        .split(", ")
        .map(|r| r.rsplit_once(' ').unwrap().1.parse::<u64>().unwrap())
        .sum();
    assert_eq!(sum, injected, "{text}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains(&format!("({reasons};")), "{stdout}");
    assert_nothing_left(&out, &inst);
}

#[test]
fn realtime_sigkill_guidance_without_restart_lands_and_disarms() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), Some("restart = \"never\""), "");
    let out = tmp.path().join("rt");
    let inst = instance("killg");
    let dur = duration_arg(3.0, failsafe_cfg().setpoint_timeout_ms);
    let child = spawn_fly(&cfg, &out, &inst, &["--duration-s", &dur]);
    kill_after_release("guidance", &inst, &out, 3.0);
    let o = finish(child, "fly");
    assert_ok(&o, "kestrel fly (guidance killed, restart never)");
    let log = read_log(&out);
    let modes = command_modes(&log);
    let fs = modes.iter().position(|m| *m == u64::from(mode::FAILSAFE));
    let dis = modes.iter().rposition(|m| *m == u64::from(mode::DISARMED));
    assert!(
        fs.is_some() && dis.is_some() && fs < dis,
        "expected FAILSAFE then DISARMED, got modes {modes:?}"
    );
    let t = final_truth(&log);
    assert_eq!(
        t["ground_contact"].as_u64(),
        Some(1),
        "not on the ground: {t}"
    );
    for topic in ["/plant_truth", "/imu", "/actuator_command"] {
        log.assert_never_restarted(topic);
    }
    let ev = log.events();
    assert!(ev.iter().any(|e| e.contains("process_exit")), "{ev:?}");
    assert!(ev.iter().any(|e| e.contains("setpoint stale")), "{ev:?}");
    assert!(ev.iter().any(|e| e.contains("disarmed")), "{ev:?}");
    assert_detected_at(
        &log,
        "setpoint stale",
        3.0,
        failsafe_cfg().setpoint_timeout_ms,
    );
    assert_safe_landing(&log, event_stamp(&log, "setpoint stale"));
    assert_nothing_left(&out, &inst);
}

#[test]
fn realtime_sigkill_guidance_with_restart_recovers() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, ""); // default: on_failure
    let out = tmp.path().join("rt");
    let inst = instance("restartg");
    let child = spawn_fly(&cfg, &out, &inst, &[]);
    kill_after_release("guidance", &inst, &out, 3.0);
    let o = finish(child, "fly");
    assert_ok(&o, "kestrel fly (guidance killed, restart on_failure)");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("restarted guidance"), "{stdout}");
    let s = summary_json(&out);
    let err = s["final_position_error_norm_m"].as_f64().unwrap();
    assert!(
        err < 0.3,
        "did not converge again: final error {err} m\n{stdout}"
    );
    let log = read_log(&out);
    let t = final_truth(&log);
    assert_eq!(t["ground_contact"].as_u64(), Some(0), "landed: {t}");
    for topic in ["/plant_truth", "/imu", "/actuator_command"] {
        log.assert_never_restarted(topic);
    }
    // Guidance was restarted once: its setpoints restart their sequence once.
    assert_eq!(log.restarts_of("/attitude_setpoint"), 1);
    let ev = log.events();
    assert!(ev.iter().any(|e| e.contains("process_restart")), "{ev:?}");
    assert_nothing_left(&out, &inst);
}

#[test]
fn realtime_sigkill_vision_holds_then_lands() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, "").to_path_buf();
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "[processes.vision]\nmlockall = false",
        "[processes.vision]\nmlockall = false\nrestart = \"never\"",
    );
    std::fs::write(&cfg, text).unwrap();
    let out = tmp.path().join("rt");
    let inst = instance("killv");
    let fs = failsafe_cfg();
    let dur = duration_arg(3.0, fs.vision_timeout_ms + fs.vision_hold_ms);
    let child = spawn_fly(&cfg, &out, &inst, &["--duration-s", &dur]);
    kill_after_release("vision", &inst, &out, 3.0);
    let o = finish(child, "fly");
    assert_ok(&o, "kestrel fly (vision killed)");
    let log = read_log(&out);
    let ev = log.events();
    assert!(ev.iter().any(|e| e.contains("vision lost")), "{ev:?}");
    assert!(
        ev.iter().any(|e| e.contains("vision hold expired")),
        "{ev:?}"
    );
    let t = final_truth(&log);
    assert_eq!(t["ground_contact"].as_u64(), Some(1), "not landed: {t}");
    assert_eq!(t["armed"].as_u64(), Some(0), "not disarmed: {t}");
    let modes = command_modes(&log);
    assert_eq!(modes.last(), Some(&u64::from(mode::DISARMED)), "{modes:?}");
    assert_detected_at(&log, "vision lost", 3.0, fs.vision_timeout_ms);
    assert_detected_at(
        &log,
        "vision hold expired",
        3.0,
        fs.vision_timeout_ms + fs.vision_hold_ms,
    );
    assert_safe_landing(&log, event_stamp(&log, "vision hold expired"));
    for topic in [
        "/plant_truth",
        "/imu",
        "/actuator_command",
        "/attitude_setpoint",
    ] {
        log.assert_never_restarted(topic);
    }
    assert_nothing_left(&out, &inst);
}

#[test]
fn realtime_sigkill_attitude_gives_io_safe_output() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, "");
    let out = tmp.path().join("rt");
    let inst = instance("killa");
    let child = spawn_fly(&cfg, &out, &inst, &[]);
    kill_after_release("attitude", &inst, &out, 3.0);
    let o = finish(child, "fly");
    assert_ok(&o, "kestrel fly (attitude killed)");
    let log = read_log(&out);
    let ev = log.events();
    assert!(
        ev.iter().any(|e| e.contains("actuator command stale")),
        "{ev:?}"
    );
    // Safe output "off": the vehicle falls onto the ground (recorded, not hidden).
    let t = final_truth(&log);
    assert_eq!(t["ground_contact"].as_u64(), Some(1), "{t}");
    log.assert_contiguous("/plant_truth");
    assert_nothing_left(&out, &inst);
}

#[test]
fn realtime_sigkill_io_stops_the_stack_with_the_event_recorded() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, "");
    let out = tmp.path().join("rt");
    let inst = instance("killio");
    let child = spawn_fly(&cfg, &out, &inst, &[]);
    kill_after_release("io", &inst, &out, 2.0);
    let o = finish(child, "fly");
    assert_eq!(
        o.status.code(),
        Some(1),
        "the launcher reports io's death as a runtime failure (exit 1)"
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("process io (pid"), "{stderr}");
    let log = read_log(&out);
    let exits: Vec<u64> = log
        .topic("/event")
        .iter()
        .filter(|(_, v)| v["kind"] == "process_exit")
        .map(|(_, v)| v["process"].as_u64().unwrap())
        .collect();
    assert_eq!(
        exits,
        [u64::from(kestrel_bus::msg::process_id::IO)],
        "exactly io exited: {:?}",
        log.events()
    );
    log.assert_never_restarted("/plant_truth");
    assert_nothing_left(&out, &inst);
}

#[test]
fn sigkill_whole_stack_then_fly_again_with_the_same_instance() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, "");
    let inst = instance("killall");
    let out1 = tmp.path().join("first");
    let mut child = spawn_fly(
        &cfg,
        &out1,
        &inst,
        &["--timing", "lockstep", "--duration-s", "60"],
    );
    for role in ["vision", "guidance", "attitude", "io"] {
        pid_of(role, &inst);
    }
    wait_for(60.0, "the flight log to grow", || {
        std::fs::metadata(out1.join("flight.mcap")).is_ok_and(|m| m.len() > 0)
    });
    // SIGKILL the launcher first (its children get SIGTERM by PDEATHSIG,
    // which we pre-empt with SIGKILL), then every process.
    let launcher = child.id();
    unsafe {
        libc_kill(launcher as i32, 9);
    }
    for (pid, _) in processes_mentioning(&inst) {
        unsafe {
            libc_kill(pid as i32, 9);
        }
    }
    let _ = child.wait();
    wait_for(30.0, "every process to be gone", || {
        processes_mentioning(&inst).is_empty()
    });
    let out2 = tmp.path().join("second");
    let o = fly(
        &cfg,
        &out2,
        &inst,
        &["--timing", "lockstep", "--duration-s", "2"],
    );
    assert_ok(&o, "kestrel fly after SIGKILL of the whole stack");
    let sim_out = tmp.path().join("sim");
    assert_ok(&sim(&cfg, &sim_out, &["--duration-s", "2"]), "kestrel sim");
    assert_eq!(
        std::fs::read(out2.join("trajectory.csv")).unwrap(),
        std::fs::read(sim_out.join("trajectory.csv")).unwrap()
    );
    assert_nothing_left(&out2, &inst);
}

#[test]
fn two_stacks_side_by_side_do_not_interfere() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, "");
    let (ia, ib) = (instance("sideA"), instance("sideB"));
    let (oa, ob) = (tmp.path().join("a"), tmp.path().join("b"));
    let a = spawn_fly(
        &cfg,
        &oa,
        &ia,
        &["--timing", "lockstep", "--duration-s", "3"],
    );
    let b = spawn_fly(
        &cfg,
        &ob,
        &ib,
        &["--timing", "lockstep", "--duration-s", "3"],
    );
    let (ra, rb) = (finish(a, "A"), finish(b, "B"));
    assert_ok(&ra, "stack A");
    assert_ok(&rb, "stack B");
    let sim_out = tmp.path().join("sim");
    assert_ok(&sim(&cfg, &sim_out, &["--duration-s", "3"]), "kestrel sim");
    let want = std::fs::read(sim_out.join("trajectory.csv")).unwrap();
    assert_eq!(
        std::fs::read(oa.join("trajectory.csv")).unwrap(),
        want,
        "stack A != sim"
    );
    assert_eq!(
        std::fs::read(ob.join("trajectory.csv")).unwrap(),
        want,
        "stack B != sim"
    );
    assert_nothing_left(&oa, &ia);
    assert_nothing_left(&ob, &ib);
}

/// Entries of `/dev/shm` of `instance` other than iceoryx2's global
/// management segment (kept by design).
fn shm_segments(instance: &str) -> Vec<PathBuf> {
    let prefix = format!("kestrel_{instance}_");
    let global = kestrel_bus::private_root::global_mgmt_segment_path(&prefix);
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .filter(|p| Some(p) != global.as_ref())
        .collect()
}

/// Every file (not directory) under `dir`.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                todo.push(e.path());
            } else {
                out.push(e.path());
            }
        }
    }
    out
}

#[test]
fn realtime_sigkill_of_the_launcher_lands_disarms_and_cleans_up() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_with(tmp.path(), None, "");
    let inst = instance("launcherdeath");
    // A recorder of its own (the launcher's dies with it), as a systemd
    // deployment runs it.
    let rec_out = tmp.path().join("rec");
    let mut recorder = std::process::Command::new(kestrel_bin())
        .args(["record", "--config"])
        .arg(&cfg)
        .args(["--instance", &inst, "--out"])
        .arg(&rec_out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(30.0, "the recorder to start", || {
        std::fs::metadata(rec_out.join("flight.mcap")).is_ok()
    });
    let out = tmp.path().join("fly");
    let mut child = spawn_fly(&cfg, &out, &inst, &["--duration-s", "40"]);
    let pids: Vec<u32> = ["vision", "guidance", "attitude", "io"]
        .iter()
        .map(|r| pid_of(r, &inst))
        .collect();
    let mut clock = StackClock::open(&inst);
    clock.wait_flight_time(3.0);
    drop(clock);
    // SAFETY: kill(2) on our own child; no memory effects.
    assert_eq!(unsafe { libc_kill(child.id() as i32, 9) }, 0);
    let _ = child.wait();
    // The flight processes land, disarm and exit on their own (no signal
    // from the test): the landing failsafe's descent from ≈ 3 m at 0.5 m/s.
    // Wall-time guard: twice what the landing needs on the stack's clock
    // (detection after 1 s without the launcher, the descent, disarm).
    let guard_s = 2.0 * landing_duration_s(0.0, 1000.0 + failsafe_cfg().setpoint_timeout_ms);
    wait_for(
        guard_s,
        "every flight process to exit after the launcher died",
        || pids.iter().all(|p| !pid_alive(*p)),
    );
    // SAFETY: kill(2) with SIGINT on our own child.
    assert_eq!(unsafe { libc_kill(recorder.id() as i32, 2) }, 0);
    let rec = finish_recorder(&mut recorder);
    assert!(rec.status.code().is_some(), "recorder: {:?}", rec.status);
    let left = processes_mentioning(&inst);
    assert!(left.is_empty(), "processes left behind: {left:?}");
    // Nothing left in shared memory or the instance's root directory.
    let shm = shm_segments(&inst);
    assert!(shm.is_empty(), "segments left in /dev/shm: {shm:?}");
    let root = kestrel_bus::default_root_dir(&inst);
    let stale = files_under(&root);
    assert!(
        stale.is_empty(),
        "files left under {}: {stale:?}",
        root.display()
    );
    // The vehicle: LAND after the loss (guidance's descent setpoints), a
    // safe touchdown, disarmed.
    let log = read_log(&rec_out);
    let land_ns = log
        .topic("/attitude_setpoint")
        .iter()
        .map(|(_, v)| v)
        .find(|v| {
            v["mode"].as_u64()
                == Some(u64::from(
                    kestrel_nodes::failsafe::SETPOINT_MODE_LAND_DESCENT,
                ))
        })
        .map(|v| v["header"]["stamp_ns"].as_u64().unwrap())
        .expect("guidance switched to LAND after the launcher died");
    assert_safe_landing(&log, land_ns);
    let last = log.topic("/actuator_command").last().unwrap().1.clone();
    assert_eq!(last["armed"], 0, "the last command is disarmed: {last}");
}

fn finish_recorder(child: &mut Child) -> std::process::Output {
    let mut status = None;
    wait_for(30.0, "the recorder to stop", || {
        status = child.try_wait().unwrap();
        status.is_some()
    });
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    eprintln!("--- recorder stderr\n{stderr}");
    std::process::Output {
        status: status.unwrap(),
        stdout: Vec::new(),
        stderr: stderr.into_bytes(),
    }
}
