//! The px4_sim io backend against a second, independent peer: a quadrotor
//! simulator written for the test in Python (tests/px4sim/peer.py: pymavlink
//! for the wire, its own rigid-body integrator and seeded noise), as the TCP
//! *client* with Kestrel listening (`io.px4_sim.role = "listen"`), lockstep.
//! Covers the server side, determinism (the same flight twice is identical),
//! and bad input from the simulator (NaN, absurd values, duplicated step,
//! time backwards, a 1 s gap, the connection dropping).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "fly_support/mod.rs"]
mod fly_support;
use fly_support::*;
use kestrel_bus::msg::{ActuatorCommand, PlantTruth};
use kestrel_recorder::LogEvent;
use kestrel_system_tests::prereq::PYMAVLINK;
use kestrel_system_tests::{decoded, free_tcp_port};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

#[test]
fn prerequisite_pymavlink() {
    PYMAVLINK.assert_present();
}

/// config/jmavsim.toml, Kestrel listening on `port`, `duration_s`, extra
/// `[io.px4_sim]` keys appended to the table.
fn config(dir: &Path, port: u16, duration_s: f64, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("config/jmavsim.toml")).unwrap();
    let mut text = text
        .replace("role = \"connect\"", "role = \"listen\"")
        .replace(
            "address = \"127.0.0.1:4560\"",
            &format!("address = \"127.0.0.1:{port}\""),
        )
        .replace(
            "duration_s = 60.0",
            &format!("duration_s = {duration_s:.1}"),
        );
    assert!(text.contains("role = \"listen\""));
    if !extra.is_empty() {
        text = text.replace("sensor_timeout_ms = 1000", extra);
        assert!(text.contains(extra));
    }
    let p = dir.join("peer.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// One flight against the peer: (fly output, peer stdout).
fn fly_peer(
    dir: &Path,
    name: &str,
    duration_s: f64,
    extra: &str,
    inject: &[&str],
) -> (Output, String, PathBuf) {
    let port = free_tcp_port();
    let cfg = config(dir, port, duration_s, extra);
    let mut peer = Command::new("python3");
    peer.arg(repo().join("tests/px4sim/peer.py")).args([
        "--port",
        &port.to_string(),
        "--seed",
        "7",
    ]);
    for i in inject {
        peer.args(["--inject", i]);
    }
    let peer = peer
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = dir.join(name);
    let o = fly(&cfg, &out, &instance(name), &[]);
    let p = peer.wait_with_output().unwrap();
    let ps = format!(
        "{}{}",
        String::from_utf8_lossy(&p.stdout),
        String::from_utf8_lossy(&p.stderr)
    );
    (o, ps, out)
}

/// Kestrel listening, the Python peer connecting; the same lockstep flight
/// twice: take-off to (0, 0, −1.5) m converges (height error < 0.1 m,
/// horizontal < 0.1 m at the end: this peer has no wind), and both runs'
/// trajectories, truths and actuator commands are identical.
#[test]
fn python_peer_as_tcp_client_flies_the_same_flight_twice_identically() {
    if !PYMAVLINK.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let (o1, p1, out1) = fly_peer(tmp.path(), "peer_a", 30.0, "", &[]);
    assert_ok(&o1, &format!("kestrel fly (peer, run 1): peer {p1}"));
    let (o2, p2, out2) = fly_peer(tmp.path(), "peer_b", 30.0, "", &[]);
    assert_ok(&o2, &format!("kestrel fly (peer, run 2): peer {p2}"));
    let m1 = kestrel_recorder::read_mcap(out1.join("flight.mcap")).unwrap();
    let m2 = kestrel_recorder::read_mcap(out2.join("flight.mcap")).unwrap();
    let t1: Vec<PlantTruth> = decoded(&m1, "/plant_truth");
    let t2: Vec<PlantTruth> = decoded(&m2, "/plant_truth");
    assert_eq!(t1.len(), 30 * 250 + 1);
    // The flight's commands (the launcher's stop command at the end carries
    // a wall-clock stamp and is left out).
    let flight = |c: &ActuatorCommand| c.header.stamp_ns < 30_000_000_000;
    let c1: Vec<ActuatorCommand> = decoded::<ActuatorCommand>(&m1, "/actuator_command")
        .into_iter()
        .filter(flight)
        .collect();
    let c2: Vec<ActuatorCommand> = decoded::<ActuatorCommand>(&m2, "/actuator_command")
        .into_iter()
        .filter(flight)
        .collect();
    assert!(c1.len() > 7000, "{} commands", c1.len());
    // Wall-clock fields aside (none in these sim-time stamps), identical.
    let dt = t1.iter().zip(&t2).filter(|(a, b)| a != b).count();
    assert!(
        t1.len() == t2.len() && dt == 0,
        "{dt} truths differ between the two runs"
    );
    let dc = c1.iter().zip(&c2).filter(|(a, b)| a != b).count();
    assert!(
        c1.len() == c2.len() && dc == 0,
        "{dc} commands differ between the two runs"
    );
    let a = std::fs::read(out1.join("trajectory.csv")).unwrap();
    let b = std::fs::read(out2.join("trajectory.csv")).unwrap();
    assert!(a == b, "trajectory.csv differs");
    let fin = t1.last().unwrap().position_m;
    assert!((fin[2] + 1.5).abs() < 0.1, "final {fin:?}");
    assert!(fin[0].hypot(fin[1]) < 0.1, "final {fin:?}");
    let events: Vec<LogEvent> = decoded(&m1, "/event");
    assert!(
        !events
            .iter()
            .any(|e| e.kind == "failsafe" || e.text.contains("io backend")),
        "{events:#?}"
    );
    eprintln!(
        "peer flight: final {fin:?}; both runs identical ({} truths, {} commands)",
        t1.len(),
        c1.len()
    );
}

/// Bad input from the simulator. Non-fatal (the sample is not used, the
/// event is logged, the flight goes on to its end): NaN gyro, absurd
/// accelerometer, a duplicated step, a sample from the past. Fatal (motors
/// to the disarmed output, event logged, io ends the flight, the launcher
/// exits non-zero naming the backend): a 1 s gap in time_usec (timeout
/// 500 ms), the connection dropping. Never a panic; the log always reads.
#[test]
fn bad_input_from_the_simulator_is_a_logged_fault_never_a_panic() {
    if !PYMAVLINK.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, bool); 6] = [
        ("nan@1000", "sensor sample rejected", false),
        ("absurd@1000", "sensor sample rejected", false),
        ("dup@1000", "duplicated step dropped", false),
        ("backwards@1000", "sensor time went backwards", false),
        (
            "gap@1000",
            "failsafe DISARM: io backend: no sensor sample for 1004 ms",
            true,
        ),
        (
            "drop@1000",
            "failsafe DISARM: io backend: link or device lost",
            true,
        ),
    ];
    for (i, (inject, text, fatal)) in cases.iter().enumerate() {
        let (o, peer, out) = fly_peer(
            tmp.path(),
            &format!("bad{i}"),
            10.0,
            "sensor_timeout_ms = 500",
            &[inject],
        );
        let stdout = String::from_utf8_lossy(&o.stdout).to_string();
        let stderr = String::from_utf8_lossy(&o.stderr).to_string();
        let ctx =
            format!("\n[{inject}] --- stdout\n{stdout}\n--- stderr\n{stderr}\n--- peer\n{peer}");
        assert!(
            !stderr.contains("panicked") && !stdout.contains("panicked"),
            "{ctx}"
        );
        let msgs = kestrel_recorder::read_mcap(out.join("flight.mcap"))
            .unwrap_or_else(|e| panic!("log unreadable: {e}{ctx}"));
        let events: Vec<LogEvent> = decoded(&msgs, "/event");
        let texts: Vec<&str> = events.iter().map(|e| e.text.as_str()).collect();
        assert!(
            texts.iter().any(|e| e.contains(text)),
            "no event '{text}': {texts:#?}{ctx}"
        );
        let truth: Vec<PlantTruth> = decoded(&msgs, "/plant_truth");
        let cmds: Vec<ActuatorCommand> = decoded(&msgs, "/actuator_command");
        assert!(
            cmds.iter()
                .all(|c| c.rotor_thrust_n.iter().all(|f| f.is_finite())),
            "{ctx}"
        );
        if *fatal {
            assert!(!o.status.success(), "the launcher must fail{ctx}");
            assert!(
                stderr.contains("exited early")
                    && (stderr.contains("io backend failed")
                        || stdout.contains("io backend failed")),
                "exit message{ctx}"
            );
            assert!(
                truth.len() > 900 && truth.len() < 1100,
                "{} truths{ctx}",
                truth.len()
            );
        } else {
            assert_ok(&o, &format!("kestrel fly [{inject}]{ctx}"));
            assert_eq!(truth.len(), 10 * 250 + 1, "{ctx}");
            let fin = truth.last().unwrap().position_m;
            assert!((fin[2] + 1.5).abs() < 0.2, "flight disturbed: {fin:?}{ctx}");
        }
        eprintln!("[{inject}] ok: '{text}' logged, exit {}", o.status);
    }
}
