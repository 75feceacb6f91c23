//! MAVLink in the running stack (real time; lockstep cannot be driven by a
//! wall-clock sender): `[vision] source = "mavlink"` fed by external senders
//! (pymavlink `tests/mavlink/send_mocap.py`, and the hidden
//! `kestrel __truth-bridge` that turns `PlantTruth` into ATT_POS_MOCAP), and the
//! telemetry process watched and commanded by pymavlink `tests/mavlink/gcs.py`.
//!
//! The python tests skip (with a message) when `python3 -c "import pymavlink"`
//! fails; CI installs pymavlink. Flights run one at a time (a lock). Every
//! socket is on 127.0.0.1 with ports chosen free.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;
use kestrel_bus::msg::{PlantTruth, PoseSample, PositionSetpoint, ProcessStatus, process_id};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn pymavlink() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import pymavlink"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!(
            "SKIPPED: pymavlink is not installed (`pip install pymavlink`; .ci/run installs it)"
        );
    }
    ok
}

/// A free UDP port on 127.0.0.1 (bound, read back, released).
fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// config/sitl.toml with a 100 Hz zero-latency camera (the nominal rate of the
/// MAVLink sender: guidance runs on every pose) plus `extra` sections.
fn config(dir: &Path, extra: &str) -> PathBuf {
    let base = std::fs::read_to_string(repo().join("config/sitl.toml")).unwrap();
    let needle = "[camera]\n";
    let i = base.find(needle).expect("sitl.toml has a [camera] section");
    let mut text = base[..i].to_string();
    text.push_str("[camera]\nrate_hz = 100.0\nlatency_ms = 0.0\nposition_noise_std_m = 0.0\n\n");
    // Skip the rest of sitl's [camera] table.
    let rest = &base[i + needle.len()..];
    let next = rest.find("\n[").map_or(rest.len(), |j| j + 1);
    text.push_str(&rest[next..]);
    text.push('\n');
    text.push_str(extra);
    let path = dir.join("stack.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn mavlink_section(port: u16, frame: &str) -> String {
    format!(
        "[vision]\nsource = \"mavlink\"\n[vision.mavlink]\nbind = \"127.0.0.1:{port}\"\nframe = \"{frame}\"\nallowed_system_ids = [1]\nlatency_ms = 2.0\nmax_rate_hz = 200.0\n"
    )
}

fn messages(out: &Path) -> Vec<(String, u64, serde_json::Value)> {
    kestrel_recorder::read_mcap(out.join("flight.mcap")).unwrap()
}

fn decoded<T: kestrel_recorder::Recordable>(
    msgs: &[(String, u64, serde_json::Value)],
    topic: &str,
) -> Vec<T> {
    msgs.iter()
        .filter(|(t, _, _)| t == topic)
        .map(|(_, _, v)| kestrel_recorder::decode::<T>(v).unwrap())
        .collect()
}

fn yaw_of(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut w = a % t;
    if w <= -std::f64::consts::PI {
        w += t;
    } else if w > std::f64::consts::PI {
        w -= t;
    }
    w
}

/// Wait (failure guard 60 s) until something listens on 127.0.0.1:`port`
/// (the vision process: our own bind then fails with "address in use").
fn wait_listening(port: u16) {
    wait_for(60.0, "the vision process to listen", || {
        UdpSocket::bind(("127.0.0.1", port)).is_err()
    });
}

/// `kestrel __truth-bridge` for `config` to 127.0.0.1:`port`.
fn bridge(config: &Path, inst: &str, port: u16, frame: &str, extra: &[&str]) -> Child {
    Command::new(kestrel_bin())
        .arg("__truth-bridge")
        .arg("--config")
        .arg(config)
        .arg("--instance")
        .arg(inst)
        .arg("--target")
        .arg(format!("127.0.0.1:{port}"))
        .arg("--frame")
        .arg(frame)
        .arg("--duration-s")
        .arg("90")
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// SIGTERM our own child, then reap it (its output for messages).
fn stop(child: Child) -> String {
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status();
    let out = child.wait_with_output().unwrap();
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn final_error(out: &Path, stdout: &str) -> f64 {
    let s = summary_json(out);
    let e = s["final_position_error_norm_m"].as_f64().unwrap();
    assert!(e.is_finite(), "{stdout}");
    e
}

/// (a) A pymavlink sender streams a known ENU trajectory at 100 Hz into the
/// vision process: every logged /pose is the ENU→NED conversion of one sent
/// pose (position (y, x, −z), yaw π/2 − ψ_ENU), in order, with capture =
/// receive − latency_ms.
#[test]
fn mocap_poses_arrive_converted_with_capture_times() {
    if !pymavlink() {
        return;
    }
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let cfg = config(tmp.path(), &mavlink_section(port, "enu"));
    let out = tmp.path().join("run");
    let inst = instance("mav_a");
    let fly = fly_cmd(&cfg, &out, &inst, &["--duration-s", "6"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // ENU start = Kestrel's initial position (4, −5, 2.5) in ENU: (−5, 4, −2.5).
    let count = 300;
    wait_listening(port);
    let o = Command::new("python3")
        .arg(repo().join("tests/mavlink/send_mocap.py"))
        .args(["--port", &port.to_string(), "--rate", "100"])
        .args(["--count", &count.to_string(), "--frame", "enu"])
        .args(["--x0", "-5.0", "--y0", "4.0", "--z0", "-2.5"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let sent = String::from_utf8_lossy(&o.stdout).to_string();
    let o = fly.wait_with_output().unwrap();
    assert_ok(&o, "kestrel fly (mavlink source)");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let msgs = messages(&out);
    let poses: Vec<PoseSample> = decoded(&msgs, "/pose");
    assert!(
        poses.len() >= count * 9 / 10,
        "only {} of {count} poses logged (sender: {sent})\n{stdout}",
        poses.len()
    );
    let mut last_k: Option<i64> = None;
    let mut last_stamp = 0u64;
    for p in &poses {
        // Sent pose k (ENU): (−5 + 0.01 k, 4 − 0.02 k, −2.5), yaw 0.01 k.
        let k = ((4.0 - p.position_m[0]) / 0.02).round() as i64;
        assert!((0..count as i64).contains(&k), "{p:?}");
        let k_f = k as f64;
        let expect = [4.0 - 0.02 * k_f, -5.0 + 0.01 * k_f, 2.5];
        for i in 0..3 {
            assert!(
                (p.position_m[i] - expect[i]).abs() < 1e-5,
                "pose {k}: {:?} != {expect:?} (ENU→NED)",
                p.position_m
            );
        }
        let yaw = yaw_of(p.quaternion_wxyz);
        let want = wrap(std::f64::consts::FRAC_PI_2 - 0.01 * k_f);
        assert!(
            wrap(yaw - want).abs() < 1e-4,
            "pose {k}: yaw {yaw} != {want}"
        );
        assert_eq!(p.has_attitude, 1);
        assert!(
            last_k.is_none_or(|l| k > l),
            "out of order: {k} after {last_k:?}"
        );
        last_k = Some(k);
        assert_eq!(
            p.receive_ns - p.header.stamp_ns,
            2_000_000,
            "capture = receive − latency_ms"
        );
        assert!(p.header.stamp_ns > last_stamp, "capture times increase");
        last_stamp = p.header.stamp_ns;
    }
    // Capture times lie on the stack's clock, within the recorded flight.
    let truth: Vec<PlantTruth> = decoded(&msgs, "/plant_truth");
    let t0 = truth.first().unwrap().header.stamp_ns;
    let t1 = truth.last().unwrap().header.stamp_ns;
    for p in &poses {
        assert!(
            p.header.stamp_ns + 2_000_000_000 > t0 && p.header.stamp_ns < t1 + 1_000_000_000,
            "capture {} outside the flight [{t0}, {t1}]",
            p.header.stamp_ns
        );
    }
}

/// (b) The vehicle flies on poses that come over MAVLink (ENU) from an
/// external bridge reading PlantTruth, and converges as with the sim source.
#[test]
fn flight_on_mavlink_poses_from_a_truth_bridge_converges() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let cfg = config(tmp.path(), &mavlink_section(port, "enu"));
    let out = tmp.path().join("run");
    let inst = instance("mav_b");
    let fly = fly_cmd(&cfg, &out, &inst, &["--duration-s", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let b = bridge(&cfg, &inst, port, "enu", &[]);
    let o = fly.wait_with_output().unwrap();
    let b_out = stop(b);
    assert_ok(&o, "kestrel fly (mavlink source, truth bridge)");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let e = final_error(&out, &stdout);
    assert!(
        e < 0.2,
        "final error {e} m >= 0.2 m\n{stdout}\nbridge: {b_out}"
    );
    let msgs = messages(&out);
    let poses: Vec<PoseSample> = decoded(&msgs, "/pose");
    assert!(poses.len() > 1000, "{} poses\n{stdout}", poses.len());
    let st: Vec<ProcessStatus> = decoded(&msgs, "/status");
    let vision = st
        .iter()
        .rev()
        .find(|s| s.process == process_id::VISION)
        .unwrap();
    assert_eq!(vision.rejected_inputs, 0, "{}", vision.last_error());
}

/// (c) gcs.py sees HEARTBEAT / ATTITUDE_QUATERNION / LOCAL_POSITION_NED /
/// SYS_STATUS at their rates, sends a position target (the vehicle moves
/// toward it), an invalid target (refused), LAND (ACCEPTED: a setpoint on the
/// floor of the flight volume below the vehicle, which descends), ARM while
/// armed (ACCEPTED) and an unsupported command (UNSUPPORTED).
#[test]
fn telemetry_is_watched_and_commanded_by_a_gcs() {
    if !pymavlink() {
        return;
    }
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let gcs_port = free_port();
    let tel_port = free_port();
    let extra = format!(
        "[geofence]\nmin_m = [-20.0, -20.0, -20.0]\nmax_m = [20.0, 20.0, 6.0]\n\n[telemetry]\nenabled = true\ntarget = \"127.0.0.1:{gcs_port}\"\nbind = \"127.0.0.1:{tel_port}\"\nattitude_hz = 10.0\nposition_hz = 10.0\n"
    );
    let cfg = config(tmp.path(), &extra);
    let out = tmp.path().join("run");
    let inst = instance("mav_c");
    let gcs = Command::new("python3")
        .arg(repo().join("tests/mavlink/gcs.py"))
        .args(["--port", &gcs_port.to_string(), "--timeout", "15"])
        .args(["--x", "1.0", "--y", "-2.0", "--z", "-1.5", "--yaw", "0.5"])
        .args(["--listen-s", "3", "--land-delay", "7"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = fly(&cfg, &out, &inst, &["--duration-s", "20"]);
    let g = gcs.wait_with_output().unwrap();
    assert_ok(&o, "kestrel fly (telemetry)");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let gtext = String::from_utf8_lossy(&g.stdout).to_string();
    assert!(
        g.status.success(),
        "gcs.py: {gtext}\n{}",
        String::from_utf8_lossy(&g.stderr)
    );
    let r: serde_json::Value = serde_json::from_str(gtext.trim().lines().last().unwrap()).unwrap();
    let hb = &r["heartbeat"];
    assert_eq!(hb["type"], 2, "MAV_TYPE_QUADROTOR: {r}");
    assert_eq!(hb["sysid"], 1);
    assert_eq!(hb["mavlink2"], true);
    let counts = &r["counts"];
    let secs = r["listen_s"].as_f64().unwrap();
    let rate = |name: &str| counts[name].as_f64().unwrap_or(0.0) / secs;
    // Configured 1 / 10 / 10 / 1 Hz: within a factor 2 (a loaded machine).
    for (name, hz) in [
        ("HEARTBEAT", 1.0),
        ("ATTITUDE_QUATERNION", 10.0),
        ("LOCAL_POSITION_NED", 10.0),
        ("SYS_STATUS", 1.0),
    ] {
        let got = rate(name);
        assert!(
            got >= hz * 0.4 && got <= hz * 2.0 + 0.5,
            "{name}: {got} Hz, configured {hz} Hz: {r}"
        );
    }
    let acks = r["acks"].as_array().unwrap();
    let ack = |cmd: u64| {
        acks.iter()
            .find(|a| a["command"] == cmd)
            .unwrap_or_else(|| panic!("no ACK for command {cmd}: {r}"))["result"]
            .as_u64()
            .unwrap()
    };
    assert_eq!(ack(21), 0, "MAV_CMD_NAV_LAND accepted: {r}");
    assert_eq!(ack(400), 0, "ARM while armed accepted: {r}");
    assert_eq!(ack(183), 3, "DO_SET_SERVO unsupported: {r}");
    let texts = r["statustext"].to_string();
    assert!(
        texts.contains("type_mask"),
        "refused velocity target reported: {r}"
    );

    // The flight log: the target, then the landing setpoint, were applied.
    let msgs = messages(&out);
    let setpoints: Vec<(u64, PositionSetpoint)> = msgs
        .iter()
        .filter(|(t, _, _)| t == "/position_setpoint")
        .map(|(_, ts, v)| {
            (
                *ts,
                kestrel_recorder::decode::<PositionSetpoint>(v).unwrap(),
            )
        })
        .filter(|(_, s)| s.header.source_stamp_ns != 0) // the applied echoes
        .collect();
    let target = setpoints
        .iter()
        .find(|(_, s)| s.position_m == [1.0, -2.0, -1.5])
        .unwrap_or_else(|| panic!("target never applied: {setpoints:?}\n{stdout}"));
    assert!((target.1.yaw_rad - 0.5).abs() < 1e-12);
    let land = setpoints
        .iter()
        .find(|(_, s)| s.position_m[2] == 6.0)
        .unwrap_or_else(|| panic!("landing setpoint never applied: {setpoints:?}"));
    assert!(land.0 > target.0);
    let truth: Vec<PlantTruth> = decoded(&msgs, "/plant_truth");
    let at = |t: u64| {
        truth
            .iter()
            .min_by_key(|x| x.header.stamp_ns.abs_diff(t))
            .unwrap()
            .position_m
    };
    let dist = |p: [f64; 3], q: [f64; 3]| {
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
    };
    let goal = [1.0, -2.0, -1.5];
    let d0 = dist(at(target.0), goal);
    let d1 = dist(at(land.0), goal);
    assert!(
        d1 < 0.7 * d0,
        "moved toward the target: {d0} m -> {d1} m\n{stdout}"
    );
    // The landing setpoint is straight below the vehicle; it then descends.
    let p_land = at(land.0);
    assert!((land.1.position_m[0] - p_land[0]).abs() < 0.5);
    assert!((land.1.position_m[1] - p_land[1]).abs() < 0.5);
    let p_end = truth.last().unwrap().position_m;
    assert!(
        p_end[2] > p_land[2] + 0.5,
        "descending: z {} -> {}",
        p_land[2],
        p_end[2]
    );
    let rows = processes_json(&out);
    let tel = rows.iter().find(|p| p["name"] == "telemetry").unwrap();
    assert_eq!(tel["exit"], "exit status: 0", "{tel}");
}

/// (d) Malformed and hostile packets (truncated, bad CRC, wrong system id,
/// NaN, garbage, floods of duplicates) during a MAVLink-fed flight are
/// counted per reason in vision's status and the flight still converges.
#[test]
fn hostile_packets_are_counted_and_the_flight_converges() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let cfg = config(tmp.path(), &mavlink_section(port, "ned"));
    let out = tmp.path().join("run");
    let inst = instance("mav_d");
    let fly = fly_cmd(&cfg, &out, &inst, &["--duration-s", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let b = bridge(&cfg, &inst, port, "ned", &["--hostile-every", "10"]);
    let o = fly.wait_with_output().unwrap();
    let b_out = stop(b);
    assert_ok(&o, "kestrel fly (hostile MAVLink)");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let e = final_error(&out, &stdout);
    assert!(
        e < 0.2,
        "final error {e} m >= 0.2 m\n{stdout}\nbridge: {b_out}"
    );
    let msgs = messages(&out);
    let st: Vec<ProcessStatus> = decoded(&msgs, "/status");
    let vision: Vec<&ProcessStatus> = st
        .iter()
        .filter(|s| s.process == process_id::VISION)
        .collect();
    let rejected = vision.iter().map(|s| s.rejected_inputs).max().unwrap();
    assert!(rejected > 100, "rejected {rejected}");
    let summary = vision
        .iter()
        .rev()
        .map(|s| s.last_error().to_string())
        .find(|t| t.contains("rej "))
        .unwrap_or_else(|| panic!("no per-reason summary in vision's status\n{stdout}"));
    let count = |key: &str| -> u64 {
        let i = summary
            .find(&format!(" {key}"))
            .unwrap_or_else(|| panic!("{key} missing in {summary:?}"));
        summary[i + 1 + key.len()..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect::<String>()
            .parse()
            .unwrap()
    };
    for key in ["crc", "tr", "sys", "val", "st"] {
        assert!(count(key) > 0, "{key} not counted: {summary:?}");
    }
    // Every logged pose is a valid one (no NaN got through).
    let poses: Vec<PoseSample> = decoded(&msgs, "/pose");
    assert!(
        poses
            .iter()
            .all(|p| p.position_m.iter().all(|v| v.is_finite()))
    );
}

/// (e) `[vision] source = "replay"` (lockstep): a recorded run's poses are
/// published again, in order, unchanged, at their original relative timing.
#[test]
fn replayed_poses_match_the_recording() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let sitl = repo().join("config/sitl.toml");
    let out1 = tmp.path().join("rec");
    let o = fly(
        &sitl,
        &out1,
        &instance("replay1"),
        &["--timing", "lockstep", "--duration-s", "3"],
    );
    assert_ok(&o, "kestrel fly (recording)");
    let base = std::fs::read_to_string(&sitl).unwrap();
    let cfg = tmp.path().join("replay.toml");
    std::fs::write(
        &cfg,
        format!(
            "{base}\n[vision]\nsource = \"replay\"\n[vision.replay]\npath = {:?}\n",
            out1.display().to_string()
        ),
    )
    .unwrap();
    let out2 = tmp.path().join("replay");
    let o = fly(
        &cfg,
        &out2,
        &instance("replay2"),
        &["--timing", "lockstep", "--duration-s", "3"],
    );
    assert_ok(&o, "kestrel fly (replay)");
    let rec: Vec<PoseSample> = decoded(&messages(&out1), "/pose");
    let rep: Vec<PoseSample> = decoded(&messages(&out2), "/pose");
    assert!(rec.len() > 50, "{} poses recorded", rec.len());
    assert!(
        rep.len() + 1 >= rec.len(),
        "{} of {} replayed",
        rep.len(),
        rec.len()
    );
    // First publish at the largest latency L, then the original spacing.
    let l = rec
        .iter()
        .map(|p| p.receive_ns - p.header.stamp_ns)
        .max()
        .unwrap();
    let t0 = rec[0].receive_ns;
    for (a, b) in rec.iter().zip(&rep) {
        assert_eq!(a.position_m, b.position_m);
        assert_eq!(
            b.receive_ns,
            a.receive_ns - t0 + l,
            "original relative timing"
        );
        assert_eq!(
            a.receive_ns - a.header.stamp_ns,
            b.receive_ns - b.header.stamp_ns,
            "latency kept"
        );
    }
}
