//! MAVLink in the running stack (real time; lockstep cannot be driven by a
//! wall-clock sender): `[vision] source = "mavlink"` fed by external senders
//! (pymavlink `tests/mavlink/send_mocap.py`, a pymavlink TIMESYNC peer written
//! out by the test ([`TIMESYNC_PEER_PY`]), and the hidden
//! `kestrel __truth-bridge` that turns `PlantTruth` into ATT_POS_MOCAP, also
//! stopped mid-flight to test the vision-lost failsafe), and the telemetry
//! process watched and commanded by pymavlink `tests/mavlink/gcs.py`.
//!
//! Without pymavlink (`python3 -c "import pymavlink"` fails) the python tests
//! fail when env `CI` is set; otherwise they skip and
//! `prerequisite_pymavlink_installed` fails with the install command. Flights run one at a time (a lock). Every
//! socket is on 127.0.0.1 with ports chosen free.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod fly_support;
use fly_support::*;
use kestrel_bus::msg::{PlantTruth, PoseSample, PositionSetpoint, ProcessStatus, process_id};
use kestrel_system_tests::decoded;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// pymavlink is importable; a missing one fails the test under `CI` and is
/// otherwise shown by [`prerequisite_pymavlink_installed`] (see
/// `tests/support/prereq.rs`).
fn pymavlink() -> bool {
    kestrel_system_tests::prereq::PYMAVLINK.available()
}

/// Fails whenever pymavlink is missing, with the install command, so the
/// skipped pymavlink tests of this file show in the summary.
#[test]
fn prerequisite_pymavlink_installed() {
    kestrel_system_tests::prereq::PYMAVLINK.assert_present();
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
    config_from("config/sitl.toml", dir, extra)
}

/// [`config`] with the repository file `base` (which has a `[camera]`
/// section) in place of config/sitl.toml.
fn config_from(base: &str, dir: &Path, extra: &str) -> PathBuf {
    let base = std::fs::read_to_string(repo().join(base)).unwrap();
    let needle = "[camera]\n";
    let i = base
        .find(needle)
        .expect("the base config has a [camera] section");
    let mut text = base[..i].to_string();
    text.push_str("[camera]\nrate_hz = 100.0\nlatency_ms = 0.0\nposition_noise_std_m = 0.0\n\n");
    // Skip the rest of the base's [camera] table.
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

/// A UDP socket is bound to `port`, read from the kernel's own tables
/// (`/proc/net/udp`, `/proc/net/udp6`: "local_address" is `HEXIP:HEXPORT`).
/// Reading them never holds the port: probing with our own bind did, and a
/// CI run lost the race (the vision process's bind came while the probe held
/// the port, so vision never listened).
fn udp_port_bound(port: u16) -> bool {
    ["/proc/net/udp", "/proc/net/udp6"].iter().any(|table| {
        std::fs::read_to_string(table).is_ok_and(|text| {
            text.lines().skip(1).any(|line| {
                line.split_whitespace()
                    .nth(1)
                    .and_then(|local| local.rsplit(':').next())
                    .and_then(|hex| u16::from_str_radix(hex, 16).ok())
                    == Some(port)
            })
        })
    })
}

/// Wait (failure guard 60 s) until the vision process of `fly` listens on
/// 127.0.0.1:`port`; if `fly` exits first, fail at once with its output.
fn wait_listening(port: u16, fly: &mut Child) {
    wait_for(60.0, "the vision process to listen", || {
        if let Ok(Some(status)) = fly.try_wait() {
            let mut out = String::new();
            let mut err = String::new();
            use std::io::Read;
            if let Some(s) = fly.stdout.as_mut() {
                let _ = s.read_to_string(&mut out);
            }
            if let Some(s) = fly.stderr.as_mut() {
                let _ = s.read_to_string(&mut err);
            }
            panic!(
                "kestrel fly exited ({status}) before anything listened on port {port}\nstdout:\n{out}\nstderr:\n{err}"
            );
        }
        udp_port_bound(port)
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
    let mut fly = fly_cmd(&cfg, &out, &inst, &["--duration-s", "6"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // ENU start = Kestrel's initial position (4, −5, 2.5) in ENU: (−5, 4, −2.5).
    let count = 300;
    wait_listening(port, &mut fly);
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
        "[geofence]\nmin_m = [-20.0, -20.0, -20.0]\nmax_m = [20.0, 20.0, 7.0]\n\n[telemetry]\nenabled = true\ntarget = \"127.0.0.1:{gcs_port}\"\nbind = \"127.0.0.1:{tel_port}\"\nattitude_hz = 10.0\nposition_hz = 10.0\n"
    );
    let cfg = config(tmp.path(), &extra);
    // The ground 4 m below the target (sitl.toml's is 7 m below its setpoint),
    // 1.4 m below the deepest point of the Section 7 start: LAND then takes
    // 4 m / 0.5 m/s + the tracking lag k1 v / kx / v ≈ 12 s.
    let text = std::fs::read_to_string(&cfg).unwrap();
    let text2 = text.replace("ground_z_m = 8.0", "ground_z_m = 7.0");
    assert_ne!(text, text2, "sitl.toml has ground_z_m = 8.0");
    std::fs::write(&cfg, text2).unwrap();
    let out = tmp.path().join("run");
    let inst = instance("mav_c");
    let gcs = Command::new("python3")
        .arg(repo().join("tests/mavlink/gcs.py"))
        .args(["--port", &gcs_port.to_string(), "--timeout", "15"])
        .args(["--x", "1.0", "--y", "-2.0", "--z", "3.0", "--yaw", "0.5"])
        .args([
            "--listen-s",
            "3",
            "--land-delay",
            "7",
            "--land-final-s",
            "30",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = fly(&cfg, &out, &inst, &["--duration-s", "38"]);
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
    // LAND: IN_PROGRESS (5) at once, ACCEPTED (0) at the touchdown, and the
    // HEARTBEATs after it say disarmed.
    let land_acks: Vec<u64> = acks
        .iter()
        .filter(|a| a["command"] == 21)
        .map(|a| a["result"].as_u64().unwrap())
        .collect();
    assert_eq!(
        land_acks,
        [5, 0],
        "MAV_CMD_NAV_LAND IN_PROGRESS then ACCEPTED: {r}"
    );
    let hb_after = r["heartbeats_after_final"].as_array().unwrap();
    assert!(
        !hb_after.is_empty() && hb_after.iter().all(|h| h["armed"] == false),
        "HEARTBEAT disarmed after the touchdown: {r}"
    );
    let texts = r["statustext"].to_string();
    assert!(texts.contains("LAND in progress"), "{r}");
    assert!(texts.contains("LAND: touchdown at z = "), "{r}");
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
        .find(|(_, s)| s.position_m == [1.0, -2.0, 3.0])
        .unwrap_or_else(|| panic!("target never applied: {setpoints:?}\n{stdout}"));
    assert!((target.1.yaw_rad - 0.5).abs() < 1e-12);
    // Guidance's LAND descent: attitude setpoints of the descent mode.
    let att_sp: Vec<(u64, kestrel_bus::msg::AttitudeSetpoint)> = msgs
        .iter()
        .filter(|(t, _, _)| t == "/attitude_setpoint")
        .map(|(_, ts, v)| (*ts, kestrel_recorder::decode(v).unwrap()))
        .collect();
    let land = att_sp
        .iter()
        .find(|(_, s)| s.mode == kestrel_nodes::failsafe::SETPOINT_MODE_LAND_DESCENT)
        .map(|(ts, _)| *ts)
        .unwrap_or_else(|| panic!("no LAND descent setpoint{}", stdout));
    assert!(land > target.0);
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
    let goal = [1.0, -2.0, 3.0];
    let d0 = dist(at(target.0), goal);
    let d1 = dist(at(land), goal);
    assert!(
        d1 < 0.7 * d0,
        "moved toward the target: {d0} m -> {d1} m\n{stdout}"
    );
    // Straight down onto the ground, at the configured rate, then disarmed.
    let p_land = at(land);
    // The touchdown that ends the flight: the first sample of the final
    // ground-contact run (io's truth, one clock for contact and disarm).
    let airborne_last = truth
        .iter()
        .rposition(|x| x.ground_contact == 0)
        .unwrap_or_else(|| panic!("never airborne{stdout}"));
    let contact = truth
        .get(airborne_last + 1)
        .unwrap_or_else(|| {
            let n = truth.len();
            let tail: Vec<(u64, f64, u32, u32)> = truth[n.saturating_sub(5)..]
                .iter()
                .map(|x| (x.header.stamp_ns, x.position_m[2], x.ground_contact, x.armed))
                .collect();
            let first_contact = truth.iter().position(|x| x.ground_contact != 0);
            panic!("never touched the ground: last samples {tail:?}, first contact at index {first_contact:?} of {n}{stdout}")
        });
    let c = contact.position_m;
    assert!(
        (c[0] - p_land[0]).abs() < 0.5 && (c[1] - p_land[1]).abs() < 0.5,
        "touchdown {c:?} not below the LAND point {p_land:?}"
    );
    // Descent rate over the last 2 s before the contact (the start of the
    // descent inherits the motion toward the target) and the touchdown speed:
    // ≤ 0.5 m/s + 0.05 (the in-process test `land` bounds the whole descent).
    let window: Vec<&PlantTruth> = truth
        .iter()
        .filter(|x| {
            x.header.stamp_ns < contact.header.stamp_ns
                && x.header.stamp_ns + 2_000_000_000 >= contact.header.stamp_ns
        })
        .collect();
    let vmax = window
        .iter()
        .map(|x| x.velocity_mps[2])
        .fold(f64::NEG_INFINITY, f64::max);
    // Touchdown speed: the fastest descent in the last 0.3 s before the
    // final contact (the ground model may register a first contact and a
    // settle a few ms apart).
    let v_td = window
        .iter()
        .filter(|x| x.header.stamp_ns + 300_000_000 >= contact.header.stamp_ns)
        .map(|x| x.velocity_mps[2])
        .fold(f64::NEG_INFINITY, f64::max);
    eprintln!("LAND: touchdown at {c:?}, speed {v_td:.3} m/s, max over the last 2 s {vmax:.3} m/s");
    assert!(
        vmax <= 0.55 && v_td <= 0.55,
        "descent {vmax} m/s, touchdown {v_td} m/s"
    );
    // Disarmed (as io applies it: `PlantTruth::armed`, on io's clock like the
    // contact) within 50 ms of the contact: one attitude period, the hops
    // io → attitude → io, and the host.
    let disarm = truth[airborne_last..]
        .iter()
        .find(|x| x.armed == 0)
        .unwrap_or_else(|| panic!("never disarmed{stdout}"));
    assert!(
        truth[..airborne_last]
            .iter()
            .rev()
            .take(100)
            .all(|x| x.armed == 1),
        "disarmed in the air"
    );
    let dt_ms = (disarm.header.stamp_ns as f64 - contact.header.stamp_ns as f64) * 1e-6;
    eprintln!("LAND: disarmed {dt_ms:.1} ms after the contact");
    assert!(
        (0.0..=50.0).contains(&dt_ms),
        "disarm {dt_ms} ms after the contact"
    );
    let fin = truth.last().unwrap();
    assert_eq!((fin.ground_contact, fin.armed), (1, 0), "{fin:?}");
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

/// Wait (failure guard 60 s) until io announces the release in the
/// launcher's stack.log ("armed: the clock starts").
fn wait_release(out: &Path) {
    wait_for(60.0, "the release", || {
        std::fs::read_to_string(out.join("stack.log")).is_ok_and(|l| l.contains("the clock starts"))
    });
}

/// Modes of `v` in order, consecutive repeats collapsed.
fn collapsed(v: impl IntoIterator<Item = u32>) -> Vec<u32> {
    let mut out: Vec<u32> = Vec::new();
    for m in v {
        if out.last() != Some(&m) {
            out.push(m);
        }
    }
    out
}

/// (f) Issue 8: the MAVLink pose sender (the truth bridge) goes silent 3 s
/// after the release, the vehicle airborne. Vision publishes nothing more and
/// says so in its status (mode FAILSAFE, "no pose for <n> ms", rate → 0);
/// guidance's vision timeout trips (HOLD), the hold expires (LAND setpoints),
/// attitude lands and disarms on ground contact, and the vehicle ends on the
/// ground. Config: tests/configs/faults_sitl.toml (ground at z = 3 m, 2 m
/// below the setpoint) with the 100 Hz MAVLink source and the default
/// failsafe timings (vision 250 ms, hold 1 s, descent 0.5 m/s: on the ground
/// about 5.5 s after the silence; the flight lasts 14 s). The sleep only
/// chooses when the sender stops; every assertion reads the run folder.
#[test]
fn a_silent_mavlink_sender_trips_vision_lost_then_the_vehicle_lands() {
    use kestrel_bus::msg::{ActuatorCommand, AttitudeSetpoint, mode};
    use kestrel_recorder::LogEvent;
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let cfg = config_from(
        "tests/configs/faults_sitl.toml",
        tmp.path(),
        &mavlink_section(port, "enu"),
    );
    let out = tmp.path().join("run");
    let inst = instance("mav_f");
    let fly = fly_cmd(&cfg, &out, &inst, &["--duration-s", "14"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let b = bridge(&cfg, &inst, port, "enu", &[]);
    wait_release(&out);
    std::thread::sleep(std::time::Duration::from_secs(3));
    let b_out = stop(b);
    // The bridge has exited: nothing is sent from here on.
    let silent_ns = kestrel_bus::now_ns();
    let o = fly.wait_with_output().unwrap();
    assert_ok(&o, "kestrel fly (mavlink sender goes silent)");
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let ctx = format!("\n--- fly stdout\n{stdout}\n--- bridge\n{b_out}");
    let sent: serde_json::Value = serde_json::from_str(b_out.trim().lines().last().unwrap())
        .unwrap_or_else(|e| panic!("bridge summary: {e}{ctx}"));
    assert!(sent["sent"].as_u64().unwrap() > 200, "{ctx}");

    let msgs = messages(&out);
    let poses: Vec<PoseSample> = decoded(&msgs, "/pose");
    let truth: Vec<PlantTruth> = decoded(&msgs, "/plant_truth");
    let last_pose = poses.last().unwrap_or_else(|| panic!("no poses{ctx}"));
    assert!(poses.len() > 200, "{} poses{ctx}", poses.len());
    // Vision published nothing after the sender stopped (receive ≤ a poll late).
    assert!(
        last_pose.receive_ns < silent_ns + 200_000_000,
        "pose received {} ms after the sender stopped{ctx}",
        (last_pose.receive_ns as f64 - silent_ns as f64) * 1e-6
    );
    let t_end = truth.last().unwrap().header.stamp_ns;
    assert!(
        t_end > last_pose.receive_ns + 7_000_000_000,
        "the flight went on ≥ 7 s after the last pose{ctx}"
    );
    let at = |t: u64| {
        truth
            .iter()
            .min_by_key(|x| x.header.stamp_ns.abs_diff(t))
            .unwrap()
    };
    // Airborne, near the setpoint (z = 1 m, ground at 3 m) when vision went silent.
    let t_lost = at(last_pose.receive_ns);
    assert_eq!(t_lost.ground_contact, 0, "{t_lost:?}{ctx}");
    assert!(
        t_lost.position_m[2] < 2.0,
        "not airborne at the silence: {t_lost:?}{ctx}"
    );

    // Events: HOLD, then LAND requested by guidance, then landed and disarmed.
    let events: Vec<LogEvent> = decoded(&msgs, "/event");
    let find = |process: u32, text: &str| {
        events
            .iter()
            .find(|e| e.process == process && e.text.contains(text))
            .unwrap_or_else(|| panic!("no {text:?} event of process {process}: {events:#?}{ctx}"))
    };
    let hold = find(process_id::GUIDANCE, "failsafe HOLD: vision lost");
    let expired = find(process_id::GUIDANCE, "failsafe LAND: vision hold expired");
    let land = find(process_id::ATTITUDE, "failsafe LAND: requested by guidance");
    let disarmed = find(
        process_id::ATTITUDE,
        "failsafe: ground contact while landing, disarmed",
    );
    for e in [hold, expired, land, disarmed] {
        assert_eq!(e.kind, "failsafe", "{e:?}");
    }
    let ms = |a: u64, b: u64| (b as f64 - a as f64) * 1e-6;
    // Both intervals on the stack's own clock (CLOCK_MONOTONIC stamps of
    // vision's receive and of guidance's events). Guidance counts the vision
    // timeout (250 ms) from its acceptance of the last pose (not before its
    // receive) and checks it once per guidance period (the 100 Hz pose rate:
    // 10 ms); the hold (1000 ms) from the HOLD event, also checked per
    // period. Allowed beyond that: one period plus HOST_MARGIN_MS for the
    // loaded 2-core host (wake-up latency; `kestrel fly` reports worst loop
    // latencies of ~30 ms here). A 10x slower failsafe fails.
    const PERIOD_MS: f64 = 10.0;
    const HOST_MARGIN_MS: f64 = 40.0;
    // The log stamps an event when guidance's status reports it, a few µs
    // after the step that decided it (that step's own time is what the node
    // compares): two such stamps can be closer than the decisions by that
    // much (a CI rehearsal: LAND 999.9998 ms after HOLD). An early failsafe
    // would be off by a guidance period or more.
    const REPORT_JITTER_MS: f64 = 0.5;
    let d_hold = ms(last_pose.receive_ns, hold.stamp_ns);
    assert!(
        (250.0 - REPORT_JITTER_MS..=250.0 + PERIOD_MS + HOST_MARGIN_MS).contains(&d_hold),
        "HOLD {d_hold} ms after the last pose (timeout 250 ms){ctx}"
    );
    let d_exp = ms(hold.stamp_ns, expired.stamp_ns);
    assert!(
        (1000.0 - REPORT_JITTER_MS..=1000.0 + PERIOD_MS + HOST_MARGIN_MS).contains(&d_exp),
        "LAND {d_exp} ms after HOLD (hold 1000 ms){ctx}"
    );
    assert!(land.stamp_ns >= expired.stamp_ns && disarmed.stamp_ns > land.stamp_ns);
    assert!(
        !events
            .iter()
            .any(|e| e.text.contains("vision restored") || e.text.contains("setpoint stale")),
        "no recovery, and attitude landed on guidance's request (not its own setpoint timeout): {events:#?}"
    );
    // The same chain in the guidance setpoints and the actuator commands.
    let sp: Vec<AttitudeSetpoint> = decoded(&msgs, "/attitude_setpoint");
    let sp_modes = collapsed(sp.iter().map(|s| s.mode));
    let pos = |v: &[u32], m: u32| v.iter().position(|x| *x == m);
    let (n, f, l) = (
        pos(&sp_modes, mode::NORMAL),
        pos(&sp_modes, mode::FAILSAFE),
        pos(&sp_modes, mode::STOPPING),
    );
    assert!(
        n.is_some() && f > n && l > f,
        "guidance setpoints NORMAL → FAILSAFE (hold) → STOPPING (LAND): {sp_modes:?}"
    );
    let cmd: Vec<ActuatorCommand> = decoded(&msgs, "/actuator_command");
    let cmd_modes = collapsed(cmd.iter().map(|c| c.mode));
    let fs = cmd_modes.iter().rposition(|m| *m == mode::FAILSAFE);
    assert!(
        fs.is_some() && cmd_modes.last() == Some(&mode::DISARMED),
        "commands end FAILSAFE (landing) → DISARMED: {cmd_modes:?}"
    );
    assert_eq!(cmd.last().unwrap().armed, 0);
    // On the ground, disarmed.
    let fin = truth.last().unwrap();
    assert_eq!(fin.ground_contact, 1, "not landed: {fin:?}{ctx}");
    assert!(fin.position_m[2] > 2.9, "{fin:?}");
    assert_eq!(fin.armed, 0, "{fin:?}");
    let touchdown = truth.iter().find(|t| t.ground_contact == 1).unwrap();
    assert!(touchdown.header.stamp_ns > land.stamp_ns, "{touchdown:?}");
    eprintln!(
        "last pose → HOLD {d_hold:.0} ms, HOLD → LAND {d_exp:.0} ms, LAND → touchdown {:.0} ms, → disarmed {:.0} ms; final z {:.3} m",
        ms(land.stamp_ns, touchdown.header.stamp_ns),
        ms(land.stamp_ns, disarmed.stamp_ns),
        fin.position_m[2]
    );

    // Vision's status showed the gap: NORMAL at ~100 Hz before, then FAILSAFE,
    // "no pose for <n> ms", and a falling achieved rate.
    let st: Vec<ProcessStatus> = decoded(&msgs, "/status");
    let vision: Vec<&ProcessStatus> = st
        .iter()
        .filter(|s| s.process == process_id::VISION)
        .collect();
    let before = vision
        .iter()
        .rev()
        .find(|s| s.header.stamp_ns < last_pose.receive_ns)
        .unwrap();
    assert_eq!(before.mode, mode::NORMAL, "{before:?}");
    assert!(before.achieved_rate_hz > 50.0, "{before:?}");
    let after: Vec<&&ProcessStatus> = vision
        .iter()
        .filter(|s| s.header.stamp_ns > last_pose.receive_ns + 2_000_000_000)
        .collect();
    // (The last status, at shutdown, says STOPPING.)
    assert!(
        after.iter().filter(|s| s.mode == mode::FAILSAFE).count() >= 5,
        "vision not FAILSAFE in the silence: {:?}",
        after.iter().map(|s| s.mode).collect::<Vec<_>>()
    );
    for s in &after {
        assert!(
            s.mode == mode::FAILSAFE || s.mode == mode::STOPPING,
            "{} {s:?}",
            s.last_error()
        );
        assert!(s.achieved_rate_hz < 5.0, "{} {s:?}", s.last_error());
    }
    let gap_ms = |t: &str| -> Option<u64> {
        let rest = t.strip_prefix("no pose for ")?;
        rest.split(' ').next()?.parse().ok()
    };
    let gap = after
        .iter()
        .filter_map(|s| gap_ms(s.last_error()))
        .max()
        .unwrap_or_else(|| {
            panic!(
                "no \"no pose for\" in vision's status: {:?}",
                after.iter().map(|s| s.last_error()).collect::<Vec<_>>()
            )
        });
    assert!(gap >= 2000, "gap {gap} ms");
    assert!(
        events
            .iter()
            .any(|e| e.process == process_id::VISION && e.text.starts_with("no pose for ")),
        "vision's gap is a flight-log event: {events:#?}"
    );
    // The launcher's reliability summary tallies the activations.
    let tally = |name: &str| -> u64 {
        let line = stdout
            .lines()
            .find(|l| l.trim_start().starts_with(name) && l.contains("failsafe events"))
            .unwrap_or_else(|| panic!("no {name} line in the reliability summary{ctx}"));
        let i = line.find("failsafe events ").unwrap() + "failsafe events ".len();
        line[i..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect::<String>()
            .parse()
            .unwrap()
    };
    assert!(tally("guidance") >= 2, "HOLD and LAND{ctx}");
    assert!(tally("attitude") >= 2, "landing and disarm{ctx}");
    assert!(
        stdout.contains("event: guidance: failsafe HOLD: vision lost"),
        "{ctx}"
    );
    assert_nothing_left(&out, &inst);
}

/// A companion computer with its own clock (CLOCK_MONOTONIC + `--offset-ns`)
/// doing MAVLink TIMESYNC as PX4/ArduPilot peers do: it asks Kestrel
/// (`TIMESYNC{tc1: 0, ts1: its clock}`) until Kestrel asks back, answers
/// every request at once (`TIMESYNC{tc1: its clock, ts1: echoed}`, from a
/// select loop, so an answer waits for no pose), waits 100 ms, then streams
/// `--count` ATT_POS_MOCAP (NED, at the fixed position `--x/--y/--z`, level)
/// at `--rate` Hz, each stamped with its capture time on its own clock:
/// `time_usec = (monotonic − latency + offset) / 1000` with `--latency-ms` of
/// simulated camera pipeline. Prints one JSON line: requests answered and
/// Kestrel's answers to ours as `[our send, Kestrel's tc1, our receive]`
/// (CLOCK_MONOTONIC ns).
const TIMESYNC_PEER_PY: &str = r#"
import argparse, json, os, select, socket, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2

ap = argparse.ArgumentParser()
ap.add_argument("--port", type=int, required=True)
ap.add_argument("--rate", type=float, default=100.0)
ap.add_argument("--count", type=int, default=400)
ap.add_argument("--offset-ns", type=int, required=True)
ap.add_argument("--latency-ms", type=float, default=30.0)
ap.add_argument("--x", type=float, default=0.0)
ap.add_argument("--y", type=float, default=0.0)
ap.add_argument("--z", type=float, default=1.0)
a = ap.parse_args()
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
dst = ("127.0.0.1", a.port)
mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=197)
state = {"answered": 0, "kestrel_answers": [], "answer_delay_ns": []}

def clock():
    return time.monotonic_ns() + a.offset_ns

def send(msg):
    sock.sendto(msg.pack(mav), dst)

def serve(timeout_s):
    ready, _, _ = select.select([sock], [], [], max(timeout_s, 0.0))
    while ready:
        data = sock.recv(4096)
        t_rx = time.monotonic_ns()
        for m in mav.parse_buffer(data) or []:
            if m.get_type() != "TIMESYNC":
                continue
            if m.tc1 == 0:
                send(mav.timesync_encode(clock(), m.ts1))
                state["answered"] += 1
                state["answer_delay_ns"].append(time.monotonic_ns() - t_rx)
            else:
                state["kestrel_answers"].append([m.ts1 - a.offset_ns, m.tc1, t_rx])
        ready, _, _ = select.select([sock], [], [], 0.0)

deadline = time.monotonic() + 20.0
while state["answered"] == 0:
    if time.monotonic() > deadline:
        sys.exit("Kestrel never sent a TIMESYNC request")
    send(mav.timesync_encode(0, clock()))
    serve(0.02)
end = time.monotonic() + 0.1
while time.monotonic() < end:
    serve(end - time.monotonic())

period_ns = int(round(1e9 / a.rate))
lat_ns = int(round(a.latency_ms * 1e6))
start = time.monotonic_ns()
for k in range(a.count):
    due = start + k * period_ns
    while True:
        now = time.monotonic_ns()
        if now >= due:
            break
        serve((due - now) * 1e-9)
    t_us = (time.monotonic_ns() - lat_ns + a.offset_ns) // 1000
    send(mav.att_pos_mocap_encode(t_us, [1.0, 0.0, 0.0, 0.0], a.x, a.y, a.z))
serve(0.0)
d = sorted(state["answer_delay_ns"])
print(json.dumps({"sent": a.count, "answered": state["answered"],
                  "answer_delay_max_ns": d[-1] if d else None,
                  "kestrel_answers": state["kestrel_answers"]}))
"#;

/// (g) `time_source = "timesync"` through the stack: a pymavlink companion
/// computer whose clock runs 7777.777777 s ahead of this machine's runs
/// TIMESYNC with the vision process and streams poses stamped with their
/// capture time (30 ms before sending) on its own clock. Kestrel answers the
/// peer's requests with its CLOCK_MONOTONIC; every logged pose's capture time
/// is the true capture time on the local clock within 3 ms (the latency rule,
/// receive − 2 ms, would be ~28 ms late), except at most a prefix timed by the
/// latency rule before the first TIMESYNC answer was used.
#[test]
fn timesync_poses_carry_the_senders_capture_times_on_the_local_clock() {
    if !pymavlink() {
        return;
    }
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let section = format!(
        "{}time_source = \"timesync\"\ntimesync_period_ms = 250\n",
        mavlink_section(port, "ned")
    );
    let cfg = config(tmp.path(), &section);
    let out = tmp.path().join("run");
    let inst = instance("mav_g");
    let mut fly = fly_cmd(&cfg, &out, &inst, &["--duration-s", "6"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let script = tmp.path().join("timesync_peer.py");
    std::fs::write(&script, TIMESYNC_PEER_PY).unwrap();
    let offset_ns: u64 = 7_777_777_777_000;
    let capture_latency_ns: u64 = 30_000_000;
    let count = 400;
    wait_listening(port, &mut fly);
    // The pose sits on sitl's setpoint (0, 0, 1): guidance asks for a hover.
    let o = Command::new("python3")
        .arg(&script)
        .args(["--port", &port.to_string(), "--rate", "100"])
        .args(["--count", &count.to_string()])
        .args(["--offset-ns", &offset_ns.to_string(), "--latency-ms", "30"])
        .output()
        .unwrap();
    let peer_err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "timesync peer: {peer_err}");
    let peer: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    let f = fly.wait_with_output().unwrap();
    assert_ok(&f, "kestrel fly (mavlink source, timesync)");
    let stdout = String::from_utf8_lossy(&f.stdout).to_string();
    let answered = peer["answered"].as_u64().unwrap();
    // 400 poses at 100 Hz = 4 s of link at one request per 250 ms.
    assert!(
        answered >= 10,
        "Kestrel requested TIMESYNC every 250 ms (timesync_period_ms): {answered} requests answered\n{peer}"
    );
    // Kestrel answers the peer's requests with its own monotonic clock.
    let answers = peer["kestrel_answers"].as_array().unwrap();
    assert!(!answers.is_empty(), "{peer}");
    for a in answers {
        let [sent, tc1, recv] = [0, 1, 2].map(|i| a[i].as_u64().unwrap());
        assert!(
            sent <= tc1 && tc1 <= recv,
            "Kestrel's tc1 {tc1} outside [{sent}, {recv}]: not this machine's CLOCK_MONOTONIC"
        );
    }

    let msgs = messages(&out);
    let poses: Vec<PoseSample> = decoded(&msgs, "/pose");
    assert!(
        poses.len() >= count * 9 / 10,
        "only {} of {count} poses logged\n{peer}\n{stdout}",
        poses.len()
    );
    let mut timesync_err_ns: Vec<i64> = Vec::new();
    let mut fallback = 0usize;
    for (i, p) in poses.iter().enumerate() {
        // The sender's stamp (µs on its clock) back on the local clock: the
        // true capture time, to < 1 µs.
        let truth = p.header.source_stamp_ns - offset_ns;
        let err = p.header.stamp_ns as i64 - truth as i64;
        if err.abs() <= 3_000_000 {
            timesync_err_ns.push(err);
            // Captured 30 ms before sending, received after sending.
            assert!(
                p.receive_ns - p.header.stamp_ns >= capture_latency_ns - 3_000_000,
                "pose {i}: receive − capture {} ns{peer}",
                p.receive_ns - p.header.stamp_ns
            );
        } else if p.receive_ns - p.header.stamp_ns == 2_000_000 && timesync_err_ns.is_empty() {
            fallback += 1; // before the first TIMESYNC answer: latency rule
        } else {
            panic!(
                "pose {i}: capture {} ns off the sender's capture time (receive − capture {} ns, {} poses timed by TIMESYNC before)\n{peer}",
                err,
                p.receive_ns as i64 - p.header.stamp_ns as i64,
                timesync_err_ns.len()
            );
        }
    }
    assert!(
        timesync_err_ns.len() * 3 >= poses.len() * 2,
        "{} of {} poses timed by TIMESYNC ({fallback} by the latency rule)\n{peer}",
        timesync_err_ns.len(),
        poses.len()
    );
    let mut abs: Vec<i64> = timesync_err_ns.iter().map(|e| e.abs()).collect();
    abs.sort_unstable();
    eprintln!(
        "timesync: {} poses, {fallback} latency-rule poses first; |capture error| median {:.3} ms, max {:.3} ms; peer answer delay max {} ns",
        timesync_err_ns.len(),
        abs[abs.len() / 2] as f64 * 1e-6,
        abs[abs.len() - 1] as f64 * 1e-6,
        peer["answer_delay_max_ns"]
    );
}
