//! Cross-process tests: a second OS process (kestrel-bus-test-helper) on the
//! same instance. Synchronisation is by stdin/stdout lines, never by sleeps;
//! long timeouts are failure guards only.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::Helper;
use kestrel_bus::msg::*;
use kestrel_bus::*;

const GUARD_NS: u64 = 30_000_000_000;

fn unique(tag: &str) -> String {
    common::unique("xp", tag)
}

fn bytes<T: Copy>(v: &T) -> Vec<u8> {
    // SAFETY: every message is #[repr(C)], Copy and has no padding (see
    // kestrel_bus::msg), so all size_of::<T>() bytes are initialised.
    unsafe { core::slice::from_raw_parts((v as *const T).cast::<u8>(), core::mem::size_of::<T>()) }
        .to_vec()
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|b| format!("{b:02x}")).collect()
}

/// Distinctive, non-repeating f64s: field k of message m gets m*1000+k+0.5.
fn f(m: u32, k: u32) -> f64 {
    f64::from(m) * 1000.0 + f64::from(k) + 0.5
}

fn header(m: u64) -> Header {
    Header {
        stamp_ns: 0x0102_0304_0506_0708 + m,
        seq: 0,
        source_stamp_ns: 0x1111_2222_3333_4444 + m,
        source_seq: 0xAA00 + m,
    }
}

fn publish_and_expect<T: Topic>(
    bus: &Bus,
    msg: T,
    expected: &mut Vec<(String, String)>,
    keep: &mut Vec<Box<dyn std::any::Any>>,
) {
    let mut p = bus.publisher::<T>().unwrap();
    let seq = p.publish(&msg).unwrap();
    assert_eq!(seq, 1);
    let mut sent = msg;
    sent.header_mut().seq = 1;
    expected.push((T::NAME.to_string(), hex(&bytes(&sent))));
    // keep the publisher (its samples) alive until the helper has read
    keep.push(Box::new(p));
}

#[test]
fn every_message_type_crosses_byte_exact() {
    let inst = unique("bytes");
    let bus = Bus::open(&BusOptions::new(inst.as_str(), "test")).unwrap();
    let mut h = Helper::spawn(&inst, "echo-all");
    assert_eq!(h.line(), "ready");
    let mut exp = Vec::new();
    let mut keep = Vec::new();
    publish_and_expect(
        &bus,
        ImuSample {
            header: header(1),
            publish_ns: 77,
            quaternion_wxyz: [f(1, 0), f(1, 1), f(1, 2), f(1, 3)],
            angular_rate_rps: [f(1, 4), -f(1, 5), f(1, 6)],
            specific_force_mps2: [f(1, 7), f(1, 8), -f(1, 9)],
            magnetic_field_gauss: [f(1, 10), f(1, 11), f(1, 12)],
            fields_updated: imu_fields::RAW_IMU,
            reserved: 0xFEED_F00D,
        },
        &mut exp,
        &mut keep,
    );
    publish_and_expect(
        &bus,
        PoseSample {
            header: header(2),
            receive_ns: 88,
            position_m: [f(2, 0), f(2, 1), -f(2, 2)],
            quaternion_wxyz: [f(2, 3), f(2, 4), f(2, 5), f(2, 6)],
            position_std_m: f(2, 7),
            valid: pose_validity::VALID,
            has_attitude: 1,
        },
        &mut exp,
        &mut keep,
    );
    publish_and_expect(
        &bus,
        AttitudeSetpoint {
            header: header(3),
            thrust_n: f(3, 0),
            thrust_vector_n: [f(3, 1), f(3, 2), f(3, 3)],
            rd_row_major: core::array::from_fn(|i| f(3, 10 + i as u32)),
            omega_d_rps: [f(3, 4), f(3, 5), f(3, 6)],
            position_error_m: [f(3, 7), f(3, 8), f(3, 9)],
            virtual_state_m: [f(3, 20), f(3, 21), f(3, 22)],
            yaw_d_rad: f(3, 23),
            limit_flags: limit_flags::TILT | limit_flags::THRUST_MAX,
            mode: mode::NORMAL,
        },
        &mut exp,
        &mut keep,
    );
    publish_and_expect(
        &bus,
        ActuatorCommand {
            header: header(4),
            setpoint_stamp_ns: 41,
            setpoint_seq: 42,
            pose_stamp_ns: 43,
            thrust_n: f(4, 0),
            torque_nm: [f(4, 1), f(4, 2), f(4, 3)],
            rotor_thrust_n: [f(4, 4), f(4, 5), f(4, 6), f(4, 7)],
            attitude_wxyz: [f(4, 8), f(4, 9), f(4, 10), f(4, 11)],
            angular_rate_rps: [f(4, 12), f(4, 13), f(4, 14)],
            gyro_bias_estimate_rps: [f(4, 15), f(4, 16), f(4, 17)],
            armed: 1,
            mode: mode::FAILSAFE,
            saturation_flags: saturation_flags::ROTOR | saturation_flags::YAW_REDUCED,
            reserved: 0xDEAD_BEEF,
        },
        &mut exp,
        &mut keep,
    );
    publish_and_expect(
        &bus,
        PlantTruth {
            header: header(5),
            command_imu_stamp_ns: 51,
            position_m: [f(5, 0), f(5, 1), f(5, 2)],
            velocity_mps: [f(5, 3), f(5, 4), f(5, 5)],
            quaternion_wxyz: [f(5, 6), f(5, 7), f(5, 8), f(5, 9)],
            angular_rate_rps: [f(5, 10), f(5, 11), f(5, 12)],
            applied_thrust_n: f(5, 13),
            applied_torque_nm: [f(5, 14), f(5, 15), f(5, 16)],
            rotor_thrust_n: [f(5, 17), f(5, 18), f(5, 19), f(5, 20)],
            ground_contact: 1,
            armed: 1,
        },
        &mut exp,
        &mut keep,
    );
    publish_and_expect(
        &bus,
        PositionSetpoint {
            header: header(6),
            position_m: [f(6, 0), f(6, 1), f(6, 2)],
            yaw_rad: -f(6, 3),
        },
        &mut exp,
        &mut keep,
    );
    let mut st = ProcessStatus {
        header: header(7),
        loop_count: 71,
        overruns: 72,
        missed_samples: 73,
        rejected_inputs: 74,
        failsafe_events: 75,
        worst_latency_ns: 76,
        achieved_rate_hz: f(7, 0),
        configured_rate_hz: f(7, 1),
        process: process_id::VISION,
        mode: mode::STOPPING,
        pid: 4242,
        ..Default::default()
    };
    st.set_last_error("kamera ausgefallen — ünïcödé");
    st.last_error[90] = 0x5A; // beyond the text: must still cross intact
    publish_and_expect(&bus, st, &mut exp, &mut keep);
    publish_and_expect(
        &bus,
        LockstepAck {
            header: header(8),
            tick: 0x0123_4567_89AB_CDEF,
            process: process_id::ATTITUDE,
            flags: 7,
        },
        &mut exp,
        &mut keep,
    );
    h.send("go");
    for (topic, want) in &exp {
        let got = h.line();
        assert_eq!(got, format!("{topic} {want}"), "topic {topic}");
    }
    assert_eq!(h.line(), "done");
}

fn blocking_wait_wakes_on_publish(role: &str, events: bool) {
    let inst = unique(role);
    let bus = Bus::open(&BusOptions::new(inst.as_str(), "test").with_events(events)).unwrap();
    let mut p = bus.publisher::<ImuSample>().unwrap();
    let mut h = Helper::spawn(&inst, role);
    assert_eq!(h.line(), "waiting");
    // the helper's subscriber exists before "waiting": the sample reaches it
    let m = ImuSample {
        header: Header {
            stamp_ns: 4711,
            ..Default::default()
        },
        ..Default::default()
    };
    p.publish(&m).unwrap();
    assert_eq!(h.line(), "ready 4711");
}

#[test]
fn event_wait_in_other_process_wakes_on_publish() {
    blocking_wait_wakes_on_publish("wait-event", true);
}

#[test]
fn poll_wait_in_other_process_wakes_on_publish() {
    blocking_wait_wakes_on_publish("wait-poll", false);
}

#[test]
fn local_event_wait_wakes_on_publish_from_other_process() {
    let inst = unique("evlocal");
    let bus = Bus::open(&BusOptions::new(inst.as_str(), "test").with_events(true)).unwrap();
    let mut s = bus.subscriber::<ImuSample>().unwrap();
    let mut w = bus.waiter(WaitStrategy::Event).unwrap();
    w.attach(&s).unwrap();
    let mut h = Helper::spawn(&inst, "publish-event");
    assert!(h.line().starts_with("ready"));
    for k in 1..=3u64 {
        h.send(&format!("pub {}", 100 + k));
        assert_eq!(h.line(), format!("sent {k}"));
        assert_eq!(
            w.wait_until(now_ns() + GUARD_NS).unwrap(),
            WaitOutcome::Ready
        );
        assert_eq!(s.latest().unwrap().unwrap().header.stamp_ns, 100 + k);
    }
}

#[test]
fn sigterm_ends_a_blocking_event_wait() {
    let inst = unique("sigterm");
    let _bus = Bus::open(&BusOptions::new(inst.as_str(), "test").with_events(true)).unwrap();
    let mut h = Helper::spawn(&inst, "wait-event");
    assert_eq!(h.line(), "waiting");
    // SAFETY: plain kill(2) on our own child's pid.
    let rc = unsafe { libc::kill(h.child.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(rc, 0);
    assert_eq!(h.line(), "terminated");
    assert!(h.child.wait().unwrap().success());
}

#[test]
fn sigkilled_publisher_is_cleaned_up_and_replaced() {
    let inst = unique("kill");
    let bus = Bus::open(&BusOptions::new(inst.as_str(), "test")).unwrap();
    let mut s = bus.subscriber::<ImuSample>().unwrap();
    let mut w = bus.waiter(WaitStrategy::Poll).unwrap();
    w.attach(&s).unwrap();

    let mut a = Helper::spawn(&inst, "publish");
    assert_eq!(a.line(), "ready cleaned=0");
    a.send("pub 1");
    assert_eq!(a.line(), "sent 1");
    a.send("pub 2");
    assert_eq!(a.line(), "sent 2");
    assert_eq!(
        w.wait_until(now_ns() + GUARD_NS).unwrap(),
        WaitOutcome::Ready
    );
    assert_eq!(s.latest().unwrap().unwrap().header.stamp_ns, 2);
    a.kill9();

    // the dead node (its publisher slot: imu allows one) is removed ...
    let report = bus.cleanup_dead_nodes();
    assert_eq!(report.cleaned, 1, "{report:?}");
    assert_eq!(report.failed, 0);
    assert_eq!(bus.cleanup_dead_nodes().cleaned, 0);

    // ... so a new publisher process can take over the single-writer topic.
    let mut b = Helper::spawn(&inst, "publish");
    assert!(b.line().starts_with("ready cleaned="));
    b.send("pub 3");
    assert_eq!(b.line(), "sent 1");
    assert_eq!(
        w.wait_until(now_ns() + GUARD_NS).unwrap(),
        WaitOutcome::Ready
    );
    let m = s.latest().unwrap().unwrap();
    assert_eq!(m.header.stamp_ns, 3);
    assert_eq!(m.header.seq, 1);
    // new publisher, new sequence: not a gap
    assert_eq!(s.lost_samples(), 0);
}

#[test]
fn dead_node_is_cleaned_when_the_next_process_opens() {
    let inst = unique("killopen");
    let mut a = Helper::spawn(&inst, "publish");
    assert_eq!(a.line(), "ready cleaned=0");
    a.kill9();
    let mut b = Helper::spawn(&inst, "publish");
    assert_eq!(b.line(), "ready cleaned=1");
    b.send("pub 5");
    assert_eq!(b.line(), "sent 1");
}

#[test]
fn two_instances_stay_isolated_across_processes() {
    let x = unique("isoX");
    let y = unique("isoY");
    let bx = Bus::open(&BusOptions::new(x.as_str(), "test")).unwrap();
    let by = Bus::open(&BusOptions::new(y.as_str(), "test")).unwrap();
    let mut sx = bx.subscriber::<ImuSample>().unwrap();
    let mut sy = by.subscriber::<ImuSample>().unwrap();
    let mut wx = bx.waiter(WaitStrategy::Poll).unwrap();
    wx.attach(&sx).unwrap();
    let mut hx = Helper::spawn(&x, "publish");
    assert!(hx.line().starts_with("ready"));
    // instance y's single imu publisher slot is still free
    let mut py = by.publisher::<ImuSample>().unwrap();
    hx.send("pub 10");
    assert_eq!(hx.line(), "sent 1");
    assert_eq!(
        wx.wait_until(now_ns() + GUARD_NS).unwrap(),
        WaitOutcome::Ready
    );
    assert_eq!(sx.latest().unwrap().unwrap().header.stamp_ns, 10);
    // delivered to x's subscribers in the same send: y saw nothing
    assert!(sy.latest().unwrap().is_none());
    py.publish(&ImuSample::default()).unwrap();
    assert!(sy.latest().unwrap().is_some());
    assert!(sx.latest().unwrap().is_none());
}

#[test]
fn type_mismatch_across_processes_names_both_types() {
    let inst = unique("mismatch");
    let mut h = Helper::spawn(&inst, "old-imu");
    assert_eq!(h.line(), "ready");
    let bus = Bus::open(&BusOptions::new(inst.as_str(), "test")).unwrap();
    let err = bus.publisher::<ImuSample>().unwrap_err();
    let text = err.to_string();
    assert!(text.contains("\"imu\""), "{text}");
    assert!(text.contains("kestrel::ImuSample@v0"), "{text}");
    assert!(text.contains("kestrel::ImuSample@v2"), "{text}");
    let err = bus.subscriber::<ImuSample>().unwrap_err();
    assert!(err.to_string().contains("kestrel::ImuSample@v0"));
}
