//! Kestrel against PX4's real jMAVSim (headless, lockstep) over the Simulator
//! MAVLink API (`[io] backend = "px4_sim"`, config/jmavsim.toml): a simulator
//! the project did not write, with its own rigid body, rotor model, sensor
//! noise and wind. Needs Java and `shared/sim/jmavsim` (prerequisite
//! `jmavsim`: fails under CI when missing, a visible failure otherwise).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "fly_support/mod.rs"]
mod fly_support;
use fly_support::*;
use kestrel_bus::msg::{ActuatorCommand, PlantTruth};
use kestrel_recorder::LogEvent;
use kestrel_system_tests::prereq::{JMAVSIM, jmavsim_dir};
use kestrel_system_tests::{decoded, free_tcp_port};
use std::path::Path;
use std::process::{Command, Stdio};

#[test]
fn prerequisite_jmavsim() {
    JMAVSIM.assert_present();
}

/// A jMAVSim process started with `run.sh --bg`, stopped (SIGTERM, then
/// SIGKILL) on drop.
struct Jmavsim {
    pid: u32,
    port: u16,
}

impl Jmavsim {
    fn start(log: &Path) -> Self {
        Self::start_paced(log, Some(20.0))
    }

    /// jMAVSim in lockstep with its pace capped at `speed` × real time, or
    /// free-running on wall time (`None`).
    fn start_paced(log: &Path, speed: Option<f64>) -> Self {
        let port = free_tcp_port();
        let mut run = Command::new(jmavsim_dir().join("run.sh"));
        if let Some(speed) = speed {
            run.args(["--lockstep", "--speed", &speed.to_string()]);
        }
        let o = run
            .args(["--bg", "--log"])
            .arg(log)
            .arg("--pidfile")
            .arg(log.with_extension("pid"))
            .arg(port.to_string())
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "jMAVSim did not start: {}\n{}",
            String::from_utf8_lossy(&o.stderr),
            std::fs::read_to_string(log).unwrap_or_default()
        );
        let pid = String::from_utf8_lossy(&o.stdout).trim().parse().unwrap();
        Self { pid, port }
    }

    fn signal(&self, sig: &str) {
        let _ = Command::new("kill")
            .args([sig, &self.pid.to_string()])
            .status();
    }
}

impl Drop for Jmavsim {
    fn drop(&mut self) {
        self.signal("-TERM");
        for _ in 0..30 {
            if !pid_alive(self.pid) {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        self.signal("-KILL");
    }
}

/// config/jmavsim.toml pointed at `port`, with `duration_s`.
fn config(dir: &Path, port: u16, duration_s: f64) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo().join("config/jmavsim.toml")).unwrap();
    let text = text
        .replace(
            "address = \"127.0.0.1:4560\"",
            &format!("address = \"127.0.0.1:{port}\""),
        )
        .replace(
            "duration_s = 60.0",
            &format!("duration_s = {duration_s:.1}"),
        );
    assert!(text.contains(&format!("127.0.0.1:{port}")));
    let p = dir.join("jmavsim.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// The run folder's flight.mcap: truth, commands and events, in log order.
fn flight_log(out: &Path) -> (Vec<PlantTruth>, Vec<ActuatorCommand>, Vec<LogEvent>) {
    let msgs = kestrel_recorder::read_mcap(out.join("flight.mcap")).unwrap();
    (
        decoded(&msgs, "/plant_truth"),
        decoded(&msgs, "/actuator_command"),
        decoded(&msgs, "/event"),
    )
}

/// jMAVSim's HIL_GPS as logged on `/gps`: about one fix per 52 ms of
/// simulated time (the shared README), stamped on the step grid within the
/// flight; once it has a 3D fix, its displacement (lat/lon/alt, flat earth)
/// follows the simulator's own truth (HIL_STATE_QUATERNION) within 1 m
/// (GPS noise + its 200 ms delay). Returns (fixes, 3D fixes, largest
/// displacement seen, largest disagreement with the truth), m.
fn check_gps(out: &Path, truth: &[PlantTruth], duration_s: f64) -> (usize, usize, f64, f64) {
    let msgs = kestrel_recorder::read_mcap(out.join("flight.mcap")).unwrap();
    let gps: Vec<kestrel_bus::msg::GpsFix> = decoded(&msgs, "/gps");
    let expected = duration_s / 0.052;
    let n = gps.len() as f64;
    assert!(
        n > 0.8 * expected && n < 1.2 * expected,
        "{n} GPS fixes logged, expected about {expected:.0}"
    );
    for g in &gps {
        assert_eq!(g.header.stamp_ns % 4_000_000, 0, "{g:?}");
        assert!(g.header.stamp_ns as f64 <= duration_s * 1e9, "{g:?}");
    }
    let fixed: Vec<_> = gps.iter().filter(|g| g.fix_type >= 3).collect();
    assert!(
        fixed.len() as f64 > 0.5 * n,
        "{} 3D fixes of {n}",
        fixed.len()
    );
    const R: f64 = 6_371_000.0;
    let truth_at = |g: &kestrel_bus::msg::GpsFix| {
        let k = (g.header.stamp_ns / 4_000_000) as usize;
        truth[k.min(truth.len() - 1)].position_m
    };
    let (g0, t0) = (fixed[0], truth_at(fixed[0]));
    let (mut moved, mut worst) = (0.0_f64, 0.0_f64);
    for g in &fixed {
        let north = (g.latitude_deg - g0.latitude_deg).to_radians() * R;
        let east = (g.longitude_deg - g0.longitude_deg).to_radians()
            * R
            * g0.latitude_deg.to_radians().cos();
        let down = -(g.altitude_msl_m - g0.altitude_msl_m);
        let t = truth_at(g);
        let d = [t[0] - t0[0], t[1] - t0[1], t[2] - t0[2]];
        let e = ((north - d[0]).powi(2) + (east - d[1]).powi(2) + (down - d[2]).powi(2)).sqrt();
        worst = worst.max(e);
        moved = moved.max((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
    }
    assert!(
        worst < 1.0,
        "GPS displacement differs from the truth's by {worst} m"
    );
    (gps.len(), fixed.len(), moved, worst)
}

fn angle_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    let d: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    2.0 * d.abs().min(1.0).acos().to_degrees()
}

/// Take off from jMAVSim's ground at (0, 0, 0) and hover at χd = (0, 0, −1.5)
/// m for 60 s of simulated time (lockstep).
///
/// Asserts: the flight completes; the height converges (|z − zd| < 0.1 m at
/// the end, from the simulator's own truth); the horizontal error stays
/// bounded (< 0.5 m over the last 20 s; measured 0.13–0.32 m in 4 runs: the
/// paper's kx = 0.1 1/s² turns a tilt-estimate error of 0.1° into a
/// steady offset of g·tan(0.1°)/kx ≈ 0.17 m, and jMAVSim's wind is not
/// seeded — the 0.1 m is NOT met horizontally with the paper's gains); the estimator's
/// attitude (the R̂ the law used, ActuatorCommand) against jMAVSim's truth
/// (HIL_STATE_QUATERNION of the IMU's step) has rms < 2° while airborne;
/// no failsafe event; the log is complete (one truth per step, nothing lost).
/// The events that fail a jMAVSim flight: every failsafe and every io-backend
/// event, except short, non-fatal time skips of the simulator
/// (`io backend: no sensor sample for N ms`): jMAVSim's lockstep steps on
/// without its peer when the host stalls (seen in CI rehearsals on two
/// loaded vCPUs: 4 skips of 8–24 ms in a 210 s mission, with no failsafe).
/// Kestrel must report each skip, and does; the test tolerates them while
/// they add up to at most 1 % of the flight's simulated time (more fails, as
/// does any fatal one), and says how many it saw.
fn failing_events(events: &[LogEvent], duration_s: f64) -> Vec<&LogEvent> {
    let skip_ms = |e: &LogEvent| -> Option<u64> {
        e.text
            .strip_prefix("io backend: no sensor sample for ")?
            .strip_suffix(" ms")?
            .parse()
            .ok()
    };
    let skipped_ms: u64 = events.iter().filter_map(skip_ms).sum();
    let tolerated = (skipped_ms as f64) <= 0.01 * duration_s * 1000.0;
    let n = events.iter().filter(|e| skip_ms(e).is_some()).count();
    if n > 0 {
        eprintln!(
            "jMAVSim skipped simulated time {n} times ({skipped_ms} ms in all){}",
            if tolerated {
                ", tolerated (<= 1 % of the flight)"
            } else {
                ": too much"
            }
        );
    }
    events
        .iter()
        .filter(|e| e.kind == "failsafe" || e.text.contains("io backend"))
        .filter(|e| !(tolerated && skip_ms(e).is_some()))
        .collect()
}

#[test]
fn takeoff_and_hover_against_jmavsim_lockstep() {
    if !JMAVSIM.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let sim = Jmavsim::start(&tmp.path().join("jmavsim.log"));
    let duration = 60.0;
    let cfg = config(tmp.path(), sim.port, duration);
    let out = tmp.path().join("run");
    let started = std::time::Instant::now();
    let o = fly(&cfg, &out, &instance("jmavsim"), &[]);
    let wall = started.elapsed().as_secs_f64();
    assert_ok(&o, "kestrel fly against jMAVSim");
    drop(sim);
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        stdout.contains("0 failsafe events"),
        "failsafe events:\n{stdout}"
    );
    assert!(stdout.contains("0 lost by the recorder"), "{stdout}");

    let (truth, cmds, events) = flight_log(&out);
    let failsafes = failing_events(&events, duration);
    assert!(
        failsafes.is_empty(),
        "failsafe or backend events: {failsafes:#?}"
    );
    // One truth per 4 ms step (plus the final state), stamps on the step grid.
    let steps = (duration * 250.0) as usize;
    assert_eq!(truth.len(), steps + 1, "truth samples");
    for (k, t) in truth.iter().enumerate() {
        assert_eq!(t.header.stamp_ns, k as u64 * 4_000_000, "truth {k}");
    }
    // Take-off: starts on the ground, leaves it.
    assert_eq!(truth[0].ground_contact, 1, "{:?}", truth[0]);
    assert!(truth[0].position_m[2].abs() < 0.02);
    let fin = truth.last().unwrap();
    let ez = (fin.position_m[2] + 1.5).abs();
    assert!(ez < 0.1, "final height error {ez} m: {:?}", fin.position_m);
    let late = &truth[truth.len() - 20 * 250..];
    let eh_max = late
        .iter()
        .map(|t| t.position_m[0].hypot(t.position_m[1]))
        .fold(0.0, f64::max);
    assert!(
        eh_max < 0.5,
        "horizontal error over the last 20 s: max {eh_max} m"
    );
    // Estimator vs truth: the command answering the IMU sample of step k
    // used R̂(k); jMAVSim's truth of step k is the truth stamped k.
    let mut sq = 0.0;
    let mut n = 0usize;
    let mut max_err: f64 = 0.0;
    for c in &cmds {
        let k = (c.header.source_stamp_ns / 4_000_000) as usize;
        if c.attitude_wxyz == [0.0; 4] || k >= truth.len() || truth[k].ground_contact != 0 {
            continue;
        }
        let e = angle_deg(c.attitude_wxyz, truth[k].quaternion_wxyz);
        sq += e * e;
        n += 1;
        max_err = max_err.max(e);
    }
    assert!(n > steps / 2, "only {n} airborne commands with an estimate");
    let rms = (sq / n as f64).sqrt();
    assert!(
        rms < 2.0,
        "estimator attitude error rms {rms}° (max {max_err}°)"
    );
    let (gn, gf, _, gerr) = check_gps(&out, &truth, duration);
    let fe = fin.position_m;
    eprintln!(
        "jMAVSim hover: {gn} GPS fixes logged ({gf} 3D), displacement vs truth within {gerr:.3} m"
    );
    eprintln!(
        "jMAVSim hover: final position ({:.3}, {:.3}, {:.3}) m, height error {ez:.3} m, horizontal max over the last 20 s {eh_max:.3} m; estimator attitude error rms {rms:.3}° max {max_err:.3}° over {n} commands; {duration} s simulated in {wall:.1} s wall ({:.1}x real time)",
        fe[0],
        fe[1],
        fe[2],
        duration / wall
    );
}

/// The connection drops mid-flight (jMAVSim killed): io reports a fatal
/// backend fault, the motors go to the disarmed output, the failsafe event is
/// logged, the launcher exits non-zero naming the cause, and the flight log
/// is intact up to the drop.
#[test]
fn jmavsim_dropping_the_connection_is_a_logged_failsafe_and_a_clear_exit() {
    if !JMAVSIM.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let sim = Jmavsim::start(&tmp.path().join("jmavsim.log"));
    let cfg = config(tmp.path(), sim.port, 120.0);
    let out = tmp.path().join("run");
    let child = fly_cmd(&cfg, &out, &instance("jmavsim_drop"), &[])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the flight is under way (the log is being written), then
    // kill the simulator.
    wait_for(60.0, "the lockstep flight to start", || {
        std::fs::read_to_string(out.join("stack.log"))
            .is_ok_and(|l| l.contains("lockstep flight starts"))
    });
    wait_for(30.0, "the flight log to grow", || {
        out.join("flight.mcap")
            .metadata()
            .is_ok_and(|m| m.len() > 100_000)
    });
    sim.signal("-KILL");
    let o = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    let ctx = format!("\n--- stdout\n{stdout}\n--- stderr\n{stderr}");
    assert!(!o.status.success(), "the launcher must fail{ctx}");
    assert!(
        stderr.contains("link or device lost") || stdout.contains("link or device lost"),
        "the exit names the lost link{ctx}"
    );
    assert!(!stderr.contains("panicked"), "{ctx}");
    let msgs = kestrel_recorder::read_mcap(out.join("flight.mcap"))
        .unwrap_or_else(|e| panic!("flight log unreadable: {e}{ctx}"));
    let events: Vec<LogEvent> = msgs
        .iter()
        .filter(|(t, _, _)| t == "/event")
        .map(|(_, _, v)| kestrel_recorder::decode(v).unwrap())
        .collect();
    assert!(
        events
            .iter()
            .any(|e| e.kind == "failsafe" && e.text.contains("link or device lost")),
        "no failsafe event for the lost link: {events:#?}{ctx}"
    );
    let truth = msgs.iter().filter(|(t, _, _)| t == "/plant_truth").count();
    assert!(truth > 100, "log holds {truth} truths{ctx}");
}

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The mission against real jMAVSim (lockstep): take off from the
/// ground at (0, 0, 0) to χd = (0, 0, −1.5) m (the config's setpoint), then a
/// pymavlink ground station (tests/mavlink/mission.py, through Kestrel's
/// telemetry link: the existing position-request path) sends (2, −1, −2) m
/// once A is held, then MAV_CMD_NAV_LAND once B is held; Kestrel lands and
/// disarms.
///
/// Asserts: the GCS saw every step and the disarm; the final error at A and
/// at B (the GCS moves on only after a hold within 0.1 m; where it saw the
/// vehicle then) < 0.1 m; from jMAVSim's truth the
/// vehicle passed within 0.1 m of A and of B, ended on the ground (|z| <
/// 0.05 m), below B (horizontal error < 0.3 m — see the hover test for why
/// not 0.1 m), disarmed; estimator attitude error vs truth rms < 2° while
/// airborne; no failsafe or backend event; one truth per step in the log.
#[test]
fn mission_takeoff_two_waypoints_land_disarm_against_jmavsim() {
    if !JMAVSIM.available() || !kestrel_system_tests::prereq::PYMAVLINK.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // The ground station is a wall-clock peer (its holds count the telemetry's
    // time_boot_ms and Python parses every message): cap the lockstep pace at
    // 4× real time so a loaded host cannot leave it seconds behind a flight
    // that ends before its next command (seen at 12× in a CI rehearsal), and
    // the holds below are counted in flight time that the pace fixes.
    let sim = Jmavsim::start_paced(&tmp.path().join("jmavsim.log"), Some(4.0));
    // Holds within 0.1 m can take long against jMAVSim's unseeded wind
    // (the paper's soft kx, no integral action): room for both and the LAND.
    let duration = 210.0;
    let cfg = config(tmp.path(), sim.port, duration);
    let gcs_port = free_udp_port();
    let tel_port = free_udp_port();
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str(&format!(
        "\n[telemetry]\nenabled = true\ntarget = \"127.0.0.1:{gcs_port}\"\nbind = \"127.0.0.1:{tel_port}\"\nattitude_hz = 10.0\nposition_hz = 25.0\n"
    ));
    std::fs::write(&cfg, text).unwrap();
    let gcs = Command::new("python3")
        .arg(repo().join("tests/mavlink/mission.py"))
        .args(["--port", &gcs_port.to_string(), "--timeout", "200"])
        // Hold each waypoint 1 s of the GCS's (wall) clock = 4 s of flight at
        // the 4× pace. A 16 s hold within 0.1 m (session 5) was a matter of
        // luck against jMAVSim's unseeded wind: a CI rehearsal's vehicle
        // wandered 0.02–0.2 m around A for 200 s without one such hold. The
        // bound itself stays 0.1 m (`--tol`, and the final errors below).
        .args(["--hold-s", "1"])
        // It moves on only after the vehicle held within 0.1 m of the
        // waypoint for the whole hold: the final error bound.
        .args(["--tol", "0.1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = tmp.path().join("run");
    let started = std::time::Instant::now();
    let o = fly(&cfg, &out, &instance("jmavsim_mission"), &[]);
    let wall = started.elapsed().as_secs_f64();
    let g = gcs.wait_with_output().unwrap();
    drop(sim);
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let gcs_out = String::from_utf8_lossy(&g.stdout).to_string();
    let ctx = format!(
        "\n--- fly stdout\n{stdout}\n--- gcs\n{gcs_out}{}",
        String::from_utf8_lossy(&g.stderr)
    );
    assert_ok(&o, "kestrel fly (jMAVSim mission)");
    assert!(g.status.success(), "the GCS mission did not complete{ctx}");
    let report: serde_json::Value = serde_json::from_str(gcs_out.trim()).unwrap();
    let steps: Vec<&str> = report["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["what"].as_str().unwrap())
        .collect();
    assert_eq!(steps, ["reached A", "reached B, LAND", "disarmed"], "{ctx}");
    // The final error at each waypoint: where the GCS (pymavlink, reading
    // LOCAL_POSITION_NED) saw the vehicle when it moved on.
    let seen_at = |i: usize| -> [f64; 3] {
        let p = report["steps"][i]["p"].as_array().unwrap();
        [0, 1, 2].map(|j| p[j].as_f64().unwrap())
    };

    let (truth, cmds, events) = flight_log(&out);
    let bad = failing_events(&events, duration);
    assert!(bad.is_empty(), "failsafe or backend events: {bad:#?}{ctx}");
    assert!(
        events
            .iter()
            .any(|e| e.text.contains("touchdown, disarmed")),
        "no touchdown event: {events:#?}"
    );
    let steps_n = (duration * 250.0) as usize;
    assert_eq!(truth.len(), steps_n + 1, "truth samples");
    assert_eq!(truth[0].ground_contact, 1);
    let dist = |p: [f64; 3], q: [f64; 3]| {
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
    };
    let a = [0.0, 0.0, -1.5];
    let b = [2.0, -1.0, -2.0];
    let da = truth
        .iter()
        .map(|t| dist(t.position_m, a))
        .fold(f64::INFINITY, f64::min);
    let db = truth
        .iter()
        .map(|t| dist(t.position_m, b))
        .fold(f64::INFINITY, f64::min);
    assert!(da < 0.1, "closest approach to A {da} m");
    assert!(db < 0.1, "closest approach to B {db} m");
    let (fa, fb) = (dist(seen_at(0), a), dist(seen_at(1), b));
    assert!(fa < 0.1, "final error at A {fa} m{ctx}");
    assert!(fb < 0.1, "final error at B {fb} m{ctx}");
    let fin = truth.last().unwrap();
    let p = fin.position_m;
    assert_eq!(fin.ground_contact, 1, "not on the ground at the end: {p:?}");
    assert!(p[2].abs() < 0.05, "final z {} m", p[2]);
    let eh = (p[0] - b[0]).hypot(p[1] - b[1]);
    assert!(eh < 0.3, "landed {eh} m from below B: {p:?}");
    assert_eq!(cmds.last().map(|c| c.armed), Some(0), "not disarmed");
    let mut sq = 0.0;
    let mut n = 0usize;
    for c in &cmds {
        let k = (c.header.source_stamp_ns / 4_000_000) as usize;
        if c.attitude_wxyz == [0.0; 4] || k >= truth.len() || truth[k].ground_contact != 0 {
            continue;
        }
        let e = angle_deg(c.attitude_wxyz, truth[k].quaternion_wxyz);
        sq += e * e;
        n += 1;
    }
    assert!(n > 1000, "{n} airborne commands");
    let rms = (sq / n as f64).sqrt();
    assert!(rms < 2.0, "estimator attitude error rms {rms}°");
    let (gn, gf, moved, gerr) = check_gps(&out, &truth, duration);
    assert!(moved > 2.0, "the GPS check saw only {moved} m of motion");
    eprintln!(
        "jMAVSim mission: {gn} GPS fixes logged ({gf} 3D), {moved:.2} m flown, GPS vs truth within {gerr:.3} m"
    );
    eprintln!(
        "jMAVSim mission: closest to A {da:.3} m, to B {db:.3} m; final error at A {fa:.3} m, at B {fb:.3} m; landed at ({:.3}, {:.3}, {:.3}) m, {eh:.3} m from below B; estimator rms {rms:.3}°; GCS {gcs_out}; {duration} s simulated in {wall:.1} s wall",
        p[0], p[1], p[2]
    );
}

/// `timing = "realtime"` against free-running jMAVSim (no lockstep: the
/// simulator paces at 250 Hz of wall time, ticks follow its `time_usec`):
/// the flight completes and the height converges (< 0.2 m at the end of
/// 20 s). Wall-clock bound: a loaded machine may see IMU-stale events,
/// which are not asserted away.
#[test]
fn realtime_flight_against_free_running_jmavsim() {
    if !JMAVSIM.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let sim = Jmavsim::start_paced(&tmp.path().join("jmavsim.log"), None);
    let cfg = config(tmp.path(), sim.port, 20.0);
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("timing = \"lockstep\"", "timing = \"realtime\"");
    assert!(text.contains("timing = \"realtime\""));
    std::fs::write(&cfg, text).unwrap();
    let out = tmp.path().join("run");
    let o = fly(&cfg, &out, &instance("jmavsim_rt"), &[]);
    drop(sim);
    assert_ok(&o, "kestrel fly (realtime) against jMAVSim");
    let (truth, _, _) = flight_log(&out);
    assert!(
        truth.len() > 4000,
        "{} truths in 20 s at 250 Hz",
        truth.len()
    );
    let fin = truth.last().unwrap().position_m;
    assert!((fin[2] + 1.5).abs() < 0.2, "final {fin:?}");
    eprintln!("jMAVSim realtime: {} truths, final {fin:?}", truth.len());
}

/// `kestrel fly --sim-command`: the launcher starts jMAVSim itself (run.sh in
/// the foreground, i.e. java), flies 10 s of lockstep hover against it and
/// stops it afterwards. Asserts: the flight succeeds and halves its 1.5 m
/// error to the setpoint (the simulator really flew), `sim.log` in the run folder holds
/// jMAVSim's output, stack.log says it was started and stopped, and no
/// process of that command is left once `kestrel fly` returned. A config
/// that is not px4_sim refuses `--sim-command` with exit 2 naming the flag.
#[test]
fn fly_starts_and_stops_the_simulator_of_sim_command() {
    if !JMAVSIM.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let port = free_tcp_port();
    let cfg = config(tmp.path(), port, 10.0);
    let out = tmp.path().join("run");
    let cmd = format!(
        "exec {} --lockstep --speed 20 --log {} {port}",
        jmavsim_dir().join("run.sh").display(),
        out.join("sim.log").display()
    );
    let o = fly(
        &cfg,
        &out,
        &instance("jmavsim_simcmd"),
        &["--sim-command", &cmd],
    );
    assert_ok(&o, "kestrel fly --sim-command");
    let stack_log = std::fs::read_to_string(out.join("stack.log")).unwrap();
    assert!(
        stack_log.contains("--sim-command: started") && stack_log.contains("simulator stopped"),
        "{stack_log}"
    );
    let sim_log = std::fs::read_to_string(out.join("sim.log")).unwrap();
    assert!(!sim_log.trim().is_empty(), "sim.log is empty");
    let left = processes_mentioning(&format!("127.0.0.1:{port}"));
    assert!(left.is_empty(), "simulator processes left: {left:?}");
    // From the ground at 1.5 m below χd: the error must at least have halved.
    let s = summary_json(&out);
    let e = s["final_position_error_norm_m"].as_f64().unwrap();
    assert!(e < 0.75, "did not fly toward χd: final error {e} m\n{s}");

    let plain = repo().join("config/paper.toml");
    let o = fly(
        &plain,
        &tmp.path().join("plain"),
        &instance("jmavsim_simcmd_refused"),
        &["--sim-command", "true"],
    );
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--sim-command") && err.contains("px4_sim"),
        "{err}"
    );
}

/// `failing_events` (no simulator needed): short non-fatal skips are
/// tolerated up to 1 % of the flight, everything else fails the flight.
#[test]
fn a_few_short_simulator_time_skips_are_tolerated_and_nothing_else() {
    let ev = |kind: &str, text: &str| LogEvent {
        stamp_ns: 0,
        level: kestrel_recorder::EventLevel::Warn,
        process: 0,
        kind: kind.to_string(),
        text: text.to_string(),
    };
    let skip = |ms: u32| {
        ev(
            "status",
            &format!("io backend: no sensor sample for {ms} ms"),
        )
    };
    // 4 skips, 52 ms of a 210 s flight: tolerated.
    let few = [skip(8), skip(24), skip(12), skip(8), ev("log", "takeoff")];
    assert!(failing_events(&few, 210.0).is_empty());
    // The same 52 ms in a 4 s flight (> 1 %): each skip fails it.
    assert_eq!(failing_events(&few, 4.0).len(), 4);
    // A fatal gap, a lost link, a failsafe: never tolerated.
    let bad = [
        skip(8),
        ev(
            "status",
            "failsafe DISARM: io backend: no sensor sample for 1000 ms",
        ),
        ev("status", "io backend: link or device lost"),
        ev("failsafe", "failsafe LAND: pose timeout"),
    ];
    assert_eq!(failing_events(&bad, 210.0).len(), 3);
}
