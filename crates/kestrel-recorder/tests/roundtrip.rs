//! Flight log round trips, kill safety and recovery.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use kestrel_bus::msg::*;
use kestrel_recorder::*;
use proptest::prelude::*;
use std::path::Path;

/// Check that `got` (`SET` consecutive logged messages) equals `m`, field by field.
fn check_all(got: &[LoggedMessage], m: &AllMessages) {
    assert_eq!(got.len(), SET);
    let topics: Vec<&str> = got.iter().map(|g| g.topic.as_str()).collect();
    assert_eq!(
        topics,
        vec![
            "/imu",
            "/pose",
            "/attitude_setpoint",
            "/actuator_command",
            "/plant_truth",
            "/position_setpoint",
            "/status",
            "/lockstep_ack",
            "/event",
            "/gps"
        ]
    );
    assert_eq!(decode::<ImuSample>(&got[0].value).unwrap(), m.imu);
    assert_eq!(decode::<PoseSample>(&got[1].value).unwrap(), m.pose);
    assert_eq!(decode::<AttitudeSetpoint>(&got[2].value).unwrap(), m.att);
    assert_eq!(decode::<ActuatorCommand>(&got[3].value).unwrap(), m.cmd);
    assert_eq!(decode::<PlantTruth>(&got[4].value).unwrap(), m.truth);
    assert_eq!(decode::<PositionSetpoint>(&got[5].value).unwrap(), m.pos);
    let st = decode::<ProcessStatus>(&got[6].value).unwrap();
    assert_eq!(st, m.status);
    assert_eq!(st.last_error(), "pose timeout → hover (ü)");
    assert_eq!(decode::<LockstepAck>(&got[7].value).unwrap(), m.ack);
    assert_eq!(decode::<LogEvent>(&got[8].value).unwrap(), m.event);
    assert_eq!(decode::<GpsFix>(&got[9].value).unwrap(), m.gps);
    // Times from the header stamps; publish/receive stamps where they exist.
    assert_eq!(got[0].log_time_ns, m.imu.header.stamp_ns);
    assert_eq!(got[0].publish_time_ns, m.imu.publish_ns);
    assert_eq!(got[0].sequence, m.imu.header.seq as u32);
    assert_eq!(got[1].log_time_ns, m.pose.header.stamp_ns);
    assert_eq!(got[1].publish_time_ns, m.pose.receive_ns);
    assert_eq!(got[4].log_time_ns, m.truth.header.stamp_ns);
    assert_eq!(got[8].log_time_ns, m.event.stamp_ns);
    // Field names as in the structs.
    assert_eq!(got[0].value["header"]["stamp_ns"], m.imu.header.stamp_ns);
    assert_eq!(got[0].value["quaternion_wxyz"][0], m.imu.quaternion_wxyz[0]);
    assert_eq!(got[6].value["last_error"], "pose timeout → hover (ü)");
    assert_eq!(got[8].value["level"], "warn");
}

fn opts_no_auto_flush() -> RecorderOptions {
    RecorderOptions {
        flush_interval_ns: u64::MAX,
        flush_every_messages: u64::MAX,
        ..RecorderOptions::default()
    }
}

#[test]
fn every_message_type_round_trips() {
    for (compression, encoding, defer_compression) in [
        (Compression::Zstd, Encoding::Protobuf, false),
        (Compression::Lz4, Encoding::Protobuf, false),
        (Compression::None, Encoding::Protobuf, false),
        (Compression::Zstd, Encoding::Json, false),
        (Compression::Lz4, Encoding::Json, false),
        (Compression::None, Encoding::Json, false),
        (Compression::Zstd, Encoding::Protobuf, true),
        (Compression::Lz4, Encoding::Json, true),
        (Compression::None, Encoding::Protobuf, true),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("flight.mcap");
        let mut r = FlightRecorder::create(
            &path,
            RecorderOptions {
                compression,
                encoding,
                defer_compression,
                // Several chunks.
                flush_every_messages: 3 * SET as u64 + 1,
                ..RecorderOptions::default()
            },
        )
        .unwrap();
        let sets: Vec<AllMessages> = (0..20)
            .map(|k| all_messages(1_000_000 * k, k + 1, k as f64 * 0.37))
            .collect();
        for m in &sets {
            record_all(&mut r, m);
        }
        let stats = r.finish().unwrap();
        assert_eq!(stats.total_messages, 20 * SET as u64);
        for t in Topic::ALL {
            assert_eq!(stats.count(t), 20, "{t:?}");
        }
        let log = read_mcap_log(&path).unwrap();
        assert!(log.complete, "{:?}", log.stopped_by);
        assert!(log.finished);
        assert_eq!(log.messages.len(), 20 * SET);
        for (chunk, m) in log.messages.chunks(SET).zip(&sets) {
            check_all(chunk, m);
        }
        // The simple tuple reader agrees.
        let simple = read_mcap(&path).unwrap();
        assert_eq!(simple.len(), 20 * SET);
        assert_eq!(simple[0].0, "/imu");
        assert_eq!(simple[0].1, sets[0].imu.header.stamp_ns);
        assert_eq!(simple[0].2, log.messages[0].value);
    }
}

#[test]
fn channels_are_json_with_jsonschema_matching_the_messages() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    let mut r = FlightRecorder::create(
        &path,
        RecorderOptions {
            encoding: Encoding::Json,
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    record_all(&mut r, &all_messages(5, 1, 0.5));
    r.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut seen = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let topic = Topic::from_name(&m.channel.topic).unwrap();
        assert_eq!(schema.name, topic.schema_name());
        let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        let value: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        check_against_schema(&value, &schema, &m.channel.topic);
        seen += 1;
    }
    assert_eq!(seen, SET);
}

/// A small structural JSON Schema check (type, properties, required, array length).
fn check_against_schema(v: &serde_json::Value, s: &serde_json::Value, at: &str) {
    match s["type"].as_str().unwrap() {
        "object" => {
            let obj = v
                .as_object()
                .unwrap_or_else(|| panic!("{at}: not an object"));
            let props = s["properties"].as_object().unwrap();
            let mut keys: Vec<&String> = obj.keys().collect();
            let mut want: Vec<&String> = props.keys().collect();
            keys.sort();
            want.sort();
            assert_eq!(keys, want, "{at}: fields differ from schema");
            for req in s["required"].as_array().unwrap() {
                assert!(
                    obj.contains_key(req.as_str().unwrap()),
                    "{at}: missing {req}"
                );
            }
            for (k, sub) in props {
                check_against_schema(&obj[k], sub, &format!("{at}.{k}"));
            }
        }
        "array" => {
            let arr = v.as_array().unwrap_or_else(|| panic!("{at}: not an array"));
            assert_eq!(arr.len() as u64, s["maxItems"].as_u64().unwrap(), "{at}");
            for (i, x) in arr.iter().enumerate() {
                check_against_schema(x, &s["items"], &format!("{at}[{i}]"));
            }
        }
        "number" => assert!(v.is_number(), "{at}: not a number"),
        "integer" => assert!(v.is_u64() || v.is_i64(), "{at}: not an integer: {v}"),
        "string" => {
            assert!(v.is_string(), "{at}: not a string");
            if let Some(allowed) = s["enum"].as_array() {
                assert!(allowed.contains(v), "{at}: {v} not in {allowed:?}");
            }
        }
        other => panic!("{at}: unexpected schema type {other}"),
    }
}

#[test]
fn killed_recorder_keeps_everything_up_to_the_last_flush() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    let mut r = FlightRecorder::create(&path, opts_no_auto_flush()).unwrap();
    let first: Vec<AllMessages> = (0..30)
        .map(|k| all_messages(k * 1000, k + 1, 0.1))
        .collect();
    for m in &first {
        record_all(&mut r, m);
    }
    r.flush().unwrap();
    assert_eq!(r.stats().unflushed_messages, 0);
    for k in 30..40 {
        record_all(&mut r, &all_messages(k * 1000, k + 1, 0.2));
    }
    assert_eq!(r.stats().unflushed_messages, 10 * SET as u64);
    // Simulate SIGKILL: no finish, no drop, no destructor flushing anything.
    std::mem::forget(r);

    // The recorder keeps a footer after its last flushed chunk: readable to
    // the end, but not finished (no summary).
    let log = read_mcap_log(&path).unwrap();
    assert!(log.complete, "{:?}", log.stopped_by);
    assert!(!log.finished);
    assert_eq!(log.messages.len(), 30 * SET, "exactly the flushed messages");
    for (chunk, m) in log.messages.chunks(SET).zip(&first) {
        check_all(chunk, m);
    }
    assert_eq!(read_mcap(&path).unwrap().len(), 30 * SET);

    // And it can be rewritten into a clean file.
    let fixed = tmp.path().join("fixed.mcap");
    let (n, was_complete) = recover_mcap(&path, &fixed).unwrap();
    assert_eq!((n, was_complete), (30 * SET, true));
    let log2 = read_mcap_log(&fixed).unwrap();
    assert!(log2.complete && log2.finished);
    assert_eq!(log2.messages, log.messages);
}

#[test]
fn killed_before_any_message_reads_as_empty() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    let r = FlightRecorder::create(&path, opts_no_auto_flush()).unwrap();
    std::mem::forget(r);
    let log = read_mcap_log(&path).unwrap();
    assert!(log.complete && !log.finished);
    assert!(log.messages.is_empty());
    // A zero-length file (killed before the header) is empty, not an error.
    std::fs::write(&path, b"").unwrap();
    assert!(read_mcap(&path).unwrap().is_empty());
    std::fs::write(&path, b"definitely not mcap").unwrap();
    assert!(matches!(
        read_mcap(&path),
        Err(RecorderError::NotMcap { .. })
    ));
    assert!(matches!(
        read_mcap(tmp.path().join("missing.mcap")),
        Err(RecorderError::Io { .. })
    ));
}

/// Write batch A, flush (file length `la`), batch B, flush, finish. Every
/// truncation of the file at or after `la` must still read back all of A,
/// and whatever it reads must be a prefix of the full log.
fn truncation_case(cut_fraction: f64, path: &Path) {
    let mut r = FlightRecorder::create(path, opts_no_auto_flush()).unwrap();
    for k in 0..10 {
        record_all(&mut r, &all_messages(k * 1000, k + 1, 0.3));
    }
    r.flush().unwrap();
    let la = std::fs::metadata(path).unwrap().len();
    for k in 10..20 {
        record_all(&mut r, &all_messages(k * 1000, k + 1, 0.4));
    }
    r.finish().unwrap();
    let full = read_mcap_log(path).unwrap();
    assert!(full.complete && full.finished);
    let bytes = std::fs::read(path).unwrap();
    let cut = la + ((bytes.len() as u64 - la) as f64 * cut_fraction) as u64;
    std::fs::write(path, &bytes[..cut as usize]).unwrap();
    let part = read_mcap_log(path).unwrap();
    assert!(
        part.messages.len() >= 10 * SET,
        "lost flushed messages: {}",
        part.messages.len()
    );
    assert_eq!(part.messages[..], full.messages[..part.messages.len()]);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
    #[test]
    fn truncated_files_keep_the_flushed_prefix(frac in 0.0f64..1.0) {
        let tmp = tempfile::tempdir().unwrap();
        truncation_case(frac, &tmp.path().join("flight.mcap"));
    }
}

#[test]
fn flush_policy_bounds_the_loss() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    let mut r = FlightRecorder::create(
        &path,
        RecorderOptions {
            flush_interval_ns: 500_000_000,
            flush_every_messages: 100_000,
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    let flushes0 = r.stats().flushes;
    // 2.2 s of a 1 kHz IMU.
    for k in 0..2200u64 {
        let m = ImuSample {
            header: hdr(k * 1_000_000, k + 1),
            publish_ns: k * 1_000_000,
            ..ImuSample::default()
        };
        r.record(&m).unwrap();
    }
    let s = r.stats().clone();
    assert_eq!(s.flushes - flushes0, 4, "one flush per 0.5 s of data");
    assert!(s.unflushed_messages <= 500);
    std::mem::forget(r);
    let got = read_mcap(&path).unwrap();
    assert_eq!(got.len() as u64, 2200 - s.unflushed_messages);
    for (i, (topic, t, v)) in got.iter().enumerate() {
        assert_eq!(topic, "/imu");
        assert_eq!(*t, i as u64 * 1_000_000);
        assert_eq!(v["header"]["seq"], i as u64 + 1);
    }

    // Message-count trigger.
    let path2 = tmp.path().join("count.mcap");
    let mut r = FlightRecorder::create(
        &path2,
        RecorderOptions {
            flush_interval_ns: u64::MAX,
            flush_every_messages: 10,
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    for k in 0..25u64 {
        r.record(&ImuSample {
            header: hdr(k, k + 1),
            ..ImuSample::default()
        })
        .unwrap();
    }
    assert_eq!(r.stats().unflushed_messages, 5);
    std::mem::forget(r);
    assert_eq!(read_mcap(&path2).unwrap().len(), 20);
}

#[test]
fn poll_flush_uses_the_callers_clock() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    let mut r = FlightRecorder::create(
        &path,
        RecorderOptions {
            flush_interval_ns: 1_000,
            flush_every_messages: u64::MAX,
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    assert!(!r.poll_flush(10_000).unwrap(), "nothing to flush");
    r.record(&PositionSetpoint {
        header: hdr(7, 1),
        ..PositionSetpoint::default()
    })
    .unwrap();
    assert!(!r.poll_flush(10_500).unwrap(), "interval not elapsed");
    assert!(r.poll_flush(11_000).unwrap());
    assert_eq!(r.stats().unflushed_messages, 0);
    std::mem::forget(r);
    assert_eq!(read_mcap(&path).unwrap().len(), 1);
}

#[test]
fn dropping_the_recorder_finishes_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    {
        let mut r = FlightRecorder::create(&path, opts_no_auto_flush()).unwrap();
        record_all(&mut r, &all_messages(1, 1, 0.0));
    }
    let log = read_mcap_log(&path).unwrap();
    assert!(log.complete && log.finished);
    assert_eq!(log.messages.len(), SET);
}

/// A deferred-compression recorder dropped without `finish` (an error path)
/// finishes the file uncompressed: it does not replace the file under a
/// caller that may still cut it back to its last good length.
#[test]
fn dropping_a_deferred_recorder_leaves_the_raw_file_finished() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    {
        let mut r = FlightRecorder::create(
            &path,
            RecorderOptions {
                defer_compression: true,
                ..opts_no_auto_flush()
            },
        )
        .unwrap();
        record_all(&mut r, &all_messages(1, 1, 0.0));
    }
    let log = read_mcap_log(&path).unwrap();
    assert!(log.complete && log.finished);
    assert_eq!(log.messages.len(), SET);
    let (got, comp) = mcap_crate_read(&path);
    assert_eq!(got.len(), SET);
    assert!(comp.iter().all(|c| c.is_empty()), "{comp:?}");
}

#[test]
fn options_are_validated() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("x.mcap");
    for (opts, field) in [
        (
            RecorderOptions {
                flush_interval_ns: 0,
                ..RecorderOptions::default()
            },
            "flush_interval_ns",
        ),
        (
            RecorderOptions {
                flush_every_messages: 0,
                ..RecorderOptions::default()
            },
            "flush_every_messages",
        ),
        (
            RecorderOptions {
                chunk_size_bytes: 10,
                ..RecorderOptions::default()
            },
            "chunk_size_bytes",
        ),
    ] {
        let e = FlightRecorder::create(&path, opts).unwrap_err();
        assert!(e.to_string().contains(field), "{e}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
    /// Any finite values survive the JSON round trip bit for bit.
    #[test]
    fn arbitrary_truth_round_trips(
        stamp in any::<u64>(), seq in any::<u64>(),
        p in proptest::array::uniform3(-1e12f64..1e12),
        q in proptest::array::uniform4(-1.0f64..1.0),
        flags in any::<u32>(),
    ) {
        let m = PlantTruth {
            header: hdr(stamp, seq),
            command_imu_stamp_ns: stamp / 3,
            position_m: p,
            velocity_mps: [p[2], p[0], p[1]],
            quaternion_wxyz: q,
            angular_rate_rps: [q[0], q[1], q[2]],
            applied_thrust_n: p[0] * 1e-9,
            applied_torque_nm: [1e-310, -0.0, p[1]],
            rotor_thrust_n: q,
            ground_contact: flags,
            armed: flags.rotate_left(7),
        };
        let mut buf = Vec::new();
        m.write_json(&mut buf).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&buf).unwrap();
        let back: PlantTruth = decode(&v).unwrap();
        prop_assert_eq!(back.header, m.header);
        for (a, b) in back.position_m.iter().zip(&m.position_m) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
        for (a, b) in back.applied_torque_nm.iter().zip(&m.applied_torque_nm) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
        prop_assert_eq!(back, m);
    }
}

/// Topics stamped on different clocks (sim time vs. `CLOCK_MONOTONIC` for
/// status in lockstep) must not make every message close a chunk.
#[test]
fn a_topic_on_another_clock_does_not_flush_every_message() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    let mut r = FlightRecorder::create(&path, RecorderOptions::default()).unwrap();
    let f0 = r.stats().flushes;
    for k in 0..2000u64 {
        r.record(&ImuSample {
            header: hdr(k * 100_000, k + 1),
            ..ImuSample::default()
        })
        .unwrap();
        if k % 500 == 0 {
            r.record(&ProcessStatus {
                header: hdr(5_000_000_000_000 + k * 100_000, k + 1),
                ..ProcessStatus::default()
            })
            .unwrap();
        }
    }
    // 0.2 s of IMU time, 4 statuses 0.05 s apart: no log-time flush at all.
    assert_eq!(r.stats().flushes, f0);
    r.finish().unwrap();
    assert_eq!(read_mcap(&path).unwrap().len(), 2004);
}

/// Every field of every message type from pools of arbitrary values.
fn from_pools(u: &[u64; 16], f: &[f64; 32], text: &str) -> AllMessages {
    let h = |i: usize| Header {
        stamp_ns: u[i % 16],
        seq: u[(i + 1) % 16],
        source_stamp_ns: u[(i + 2) % 16],
        source_seq: u[(i + 3) % 16],
    };
    let a3 = |i: usize| [f[i % 32], f[(i + 1) % 32], f[(i + 2) % 32]];
    let a4 = |i: usize| [f[i % 32], f[(i + 1) % 32], f[(i + 2) % 32], f[(i + 3) % 32]];
    let w = |i: usize| u[i % 16] as u32;
    let mut rd = [0.0; 9];
    rd.copy_from_slice(&f[5..14]);
    let mut status = ProcessStatus {
        header: h(5),
        loop_count: u[1],
        overruns: u[2],
        missed_samples: u[3],
        rejected_inputs: u[4],
        failsafe_events: u[5],
        worst_latency_ns: u[6],
        achieved_rate_hz: f[7],
        configured_rate_hz: f[8],
        process: w(9),
        mode: w(10),
        pid: w(11),
        ..ProcessStatus::default()
    };
    status.set_last_error(text);
    AllMessages {
        imu: ImuSample {
            header: h(0),
            publish_ns: u[4],
            quaternion_wxyz: a4(0),
            angular_rate_rps: a3(4),
            specific_force_mps2: a3(7),
            magnetic_field_gauss: a3(10),
            fields_updated: w(14),
            reserved: w(15),
        },
        pose: PoseSample {
            header: h(1),
            receive_ns: u[5],
            position_m: a3(7),
            quaternion_wxyz: a4(10),
            position_std_m: f[14],
            valid: w(6),
            has_attitude: w(7),
        },
        att: AttitudeSetpoint {
            header: h(2),
            thrust_n: f[15],
            thrust_vector_n: a3(16),
            rd_row_major: rd,
            omega_d_rps: a3(19),
            position_error_m: a3(22),
            virtual_state_m: a3(25),
            yaw_d_rad: f[28],
            limit_flags: w(8),
            mode: w(9),
        },
        cmd: ActuatorCommand {
            header: h(3),
            setpoint_stamp_ns: u[6],
            setpoint_seq: u[7],
            pose_stamp_ns: u[8],
            thrust_n: f[29],
            torque_nm: a3(30),
            rotor_thrust_n: a4(1),
            armed: w(10),
            mode: w(11),
            saturation_flags: w(12),
            reserved: w(13),
            attitude_wxyz: a4(13),
            angular_rate_rps: a3(17),
            gyro_bias_estimate_rps: a3(20),
        },
        truth: PlantTruth {
            header: h(4),
            command_imu_stamp_ns: u[9],
            position_m: a3(2),
            velocity_mps: a3(5),
            quaternion_wxyz: a4(8),
            angular_rate_rps: a3(12),
            applied_thrust_n: f[15],
            applied_torque_nm: a3(16),
            rotor_thrust_n: a4(19),
            ground_contact: w(14),
            armed: w(15),
        },
        pos: PositionSetpoint {
            header: h(6),
            position_m: a3(23),
            yaw_rad: f[26],
        },
        status,
        ack: LockstepAck {
            header: h(7),
            tick: u[10],
            process: w(0),
            flags: w(1),
        },
        gps: GpsFix {
            header: h(8),
            latitude_deg: f[3],
            longitude_deg: f[4],
            altitude_msl_m: f[5],
            velocity_ned_mps: a3(6),
            ground_speed_mps: f[9],
            course_deg: f[10],
            hdop: f[11],
            vdop: f[12],
            fix_type: w(2),
            satellites_visible: w(3),
        },
        event: LogEvent {
            stamp_ns: u[11],
            level: EventLevel::ALL[(u[12] % 4) as usize],
            process: w(13),
            kind: text.chars().rev().collect(),
            text: text.into(),
        },
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 40, ..ProptestConfig::default() })]
    /// Lossless: every field of every message type, arbitrary values
    /// (full u64/u32 range; normal, subnormal, ±0 and huge doubles; any
    /// text), written to a file in either encoding and read back equal.
    #[test]
    fn every_field_of_every_type_round_trips_through_the_file(
        u in proptest::array::uniform16(any::<u64>()),
        f in proptest::array::uniform32(
            proptest::num::f64::NORMAL | proptest::num::f64::SUBNORMAL
                | proptest::num::f64::ZERO | proptest::num::f64::NEGATIVE
                | proptest::num::f64::POSITIVE),
        text in "\\PC{0,40}",
        json in any::<bool>(),
    ) {
        let m = from_pools(&u, &f, &text);
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("flight.mcap");
        let encoding = if json { Encoding::Json } else { Encoding::Protobuf };
        let mut r = FlightRecorder::create(&path, RecorderOptions { encoding, ..RecorderOptions::default() }).unwrap();
        record_all(&mut r, &m);
        r.finish().unwrap();
        let log = read_mcap_log(&path).unwrap();
        prop_assert_eq!(log.messages.len(), SET);
        for g in &log.messages {
            assert_matches(&g.topic, &g.value, &m);
        }
        // Bit-exact doubles (−0.0 vs 0.0 included), via the protobuf bytes.
        let mut a = Vec::new();
        m.truth.write_proto(&mut a);
        let back = PlantTruth::from_proto(&a).unwrap();
        let mut b = Vec::new();
        back.write_proto(&mut b);
        prop_assert_eq!(a, b);
        for (x, y) in back.position_m.iter().zip(&m.truth.position_m) {
            prop_assert_eq!(x.to_bits(), y.to_bits());
        }
    }
}

/// An unknown GPS figure (NaN) survives both encodings (JSON writes it as
/// `null`, which reads back as NaN).
#[test]
fn an_unknown_gps_figure_reads_back_as_nan_in_both_encodings() {
    for encoding in [Encoding::Protobuf, Encoding::Json] {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("flight.mcap");
        let mut r = FlightRecorder::create(
            &path,
            RecorderOptions {
                encoding,
                ..RecorderOptions::default()
            },
        )
        .unwrap();
        let fix = GpsFix {
            latitude_deg: 47.4,
            hdop: f64::NAN,
            course_deg: f64::NAN,
            ..GpsFix::default()
        };
        r.record(&fix).unwrap();
        r.finish().unwrap();
        let log = read_mcap_log(&path).unwrap();
        assert_eq!(log.messages.len(), 1);
        let back = decode::<GpsFix>(&log.messages[0].value).unwrap();
        assert!(
            back.hdop.is_nan() && back.course_deg.is_nan(),
            "{encoding:?}: {back:?}"
        );
        assert_eq!(back.latitude_deg, 47.4);
    }
}

/// Every message of `path` as (topic, log time, sequence, payload), read
/// with the `mcap` crate: once as a stream, once through the summary's chunk
/// indexes and message indexes (seeking each message by its offsets), which
/// must agree. Also returns each chunk's compression.
/// (topic, log time, sequence, payload) of one message.
type Msg = (String, u64, u32, Vec<u8>);

fn mcap_crate_read(path: &Path) -> (Vec<Msg>, Vec<String>) {
    let bytes = std::fs::read(path).unwrap();
    let stream: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (
                m.channel.topic.clone(),
                m.log_time,
                m.sequence,
                m.data.to_vec(),
            )
        })
        .collect();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut seeked = Vec::new();
    let mut compression = Vec::new();
    for ci in &summary.chunk_indexes {
        compression.push(ci.compression.clone());
        let indexes = summary.read_message_indexes(&bytes, ci).unwrap();
        let mut entries: Vec<_> = indexes.values().flatten().cloned().collect();
        entries.sort_by_key(|e| e.offset);
        for e in &entries {
            let m = summary.seek_message(&bytes, ci, e).unwrap();
            seeked.push((
                m.channel.topic.clone(),
                m.log_time,
                m.sequence,
                m.data.to_vec(),
            ));
        }
    }
    assert_eq!(
        seeked,
        stream,
        "{}: indexed read differs from the stream",
        path.display()
    );
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, stream.len() as u64);
    (stream, compression)
}

/// `defer_compression`: while recording the file is an uncompressed, valid
/// MCAP (a kill loses nothing flushed); after finish the same messages are
/// in zstd chunks, with chunk and message indexes that a third-party reader
/// (the `mcap` crate) follows, and no temporary file is left.
#[test]
fn deferred_compression_writes_raw_then_the_same_file_compressed() {
    let tmp = tempfile::tempdir().unwrap();
    let sets: Vec<AllMessages> = (0..200)
        .map(|k| all_messages(1_000_000 * k, k + 1, k as f64 * 0.37))
        .collect();
    let write = |name: &str, defer_compression: bool, stop_after: Option<usize>| {
        let path = tmp.path().join(name);
        let mut r = FlightRecorder::create(
            &path,
            RecorderOptions {
                defer_compression,
                flush_every_messages: 7 * SET as u64,
                flush_interval_ns: u64::MAX,
                ..RecorderOptions::default()
            },
        )
        .unwrap();
        for (i, m) in sets.iter().enumerate() {
            if stop_after == Some(i) {
                r.flush().unwrap();
                return (path, None, Some(r));
            }
            record_all(&mut r, m);
        }
        (path, Some(r.finish().unwrap()), None)
    };
    // The reference: zstd while recording.
    let (inline, st, _) = write("inline.mcap", false, None);
    assert_eq!(st.unwrap().deferred, None);
    let (want, want_comp) = mcap_crate_read(&inline);
    assert!(
        want_comp.len() > 20 && want_comp.iter().all(|c| c == "zstd"),
        "{want_comp:?}"
    );

    // Mid-recording: a valid uncompressed prefix.
    let (mid, _, live) = write("mid.mcap", true, Some(100));
    let log = read_mcap_log(&mid).unwrap();
    assert!(log.complete, "{:?}", log.stopped_by);
    assert_eq!(log.messages.len(), 100 * SET);
    let raw = std::fs::read(&mid).unwrap();
    let mut n = 0;
    for rec in mcap::read::LinearReader::new(&raw).unwrap() {
        if let mcap::records::Record::Chunk { header, .. } = rec.unwrap() {
            assert_eq!(header.compression, "", "chunk compressed while recording");
            n += 1;
        }
    }
    assert!(n >= 14, "{n} chunks");
    drop(live);

    let (deferred, st, _) = write("deferred.mcap", true, None);
    let st = st.unwrap();
    let Some(DeferredCompression::Done {
        raw_bytes, bytes, ..
    }) = st.deferred
    else {
        panic!("not compressed: {:?}", st.deferred);
    };
    let size = std::fs::metadata(&deferred).unwrap().len();
    assert_eq!(bytes, size);
    assert!(size * 2 < raw_bytes, "{size} vs raw {raw_bytes}");
    let (got, comp) = mcap_crate_read(&deferred);
    assert_eq!(
        comp.len(),
        want_comp.len(),
        "same chunks as the inline file"
    );
    assert!(comp.iter().all(|c| c == "zstd"), "{comp:?}");
    assert_eq!(
        got, want,
        "deferred file's messages differ from the inline file's"
    );
    // Same chunk boundaries, same zstd level: the very same bytes.
    assert!(
        std::fs::read(&deferred).unwrap() == std::fs::read(&inline).unwrap(),
        "the deferred file differs from the inline one"
    );
    let ours = read_mcap_log(&deferred).unwrap();
    assert!(ours.complete && ours.finished);
    assert_eq!(ours.messages.len(), 200 * SET);
    for (chunk, m) in ours.messages.chunks(SET).zip(&sets) {
        check_all(chunk, m);
    }
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("compressing"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// A deferred compression that cannot run (here: its temporary file's name
/// is taken by a directory) keeps the finished, uncompressed file and says
/// so; nothing is lost.
#[test]
fn a_failed_deferred_compression_keeps_the_complete_raw_file() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("flight.mcap");
    std::fs::create_dir(tmp.path().join("flight.mcap.compressing")).unwrap();
    let mut r = FlightRecorder::create(
        &path,
        RecorderOptions {
            defer_compression: true,
            flush_every_messages: 5 * SET as u64,
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    let sets: Vec<AllMessages> = (0..40)
        .map(|k| all_messages(1_000_000 * k, k + 1, k as f64))
        .collect();
    for m in &sets {
        record_all(&mut r, m);
    }
    let st = r.finish().unwrap();
    match &st.deferred {
        Some(DeferredCompression::Failed(why)) => {
            assert!(why.contains("stays uncompressed and complete"), "{why}");
        }
        other => panic!("expected a failure, got {other:?}"),
    }
    assert_eq!(st.lost_messages, 0);
    let (got, comp) = mcap_crate_read(&path);
    assert_eq!(got.len(), 40 * SET);
    assert!(comp.iter().all(|c| c.is_empty()), "{comp:?}");
    let ours = read_mcap_log(&path).unwrap();
    assert!(ours.complete && ours.finished);
    for (chunk, m) in ours.messages.chunks(SET).zip(&sets) {
        check_all(chunk, m);
    }
}
