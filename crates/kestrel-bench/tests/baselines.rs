//! Baselines between two real processes: short runs give non-empty histograms
//! and leave no process behind. No timing assertions.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bench::{BaselineConfig, BaselineWait, PeerCommand, Transport, run_baseline};
use kestrel_rt::{RtSettings, process_alive};

fn config(transport: Transport, wait: BaselineWait) -> BaselineConfig {
    BaselineConfig {
        transport,
        wait,
        rate_hz: 1000.0,
        samples: 200,
        warmup: 20,
        parent_rt: RtSettings::default(),
        peer_rt: RtSettings::default(),
        peer: PeerCommand {
            program: env!("CARGO_BIN_EXE_kestrel-bench-peer").into(),
            args: vec![],
        },
    }
}

fn check(transport: Transport, wait: BaselineWait) {
    let cfg = config(transport, wait);
    let mut calls = Vec::new();
    let r = run_baseline(&cfg, &mut |done, total| calls.push((done, total))).unwrap();
    let key = format!("{}.{}", transport.key(), wait.key());
    assert_eq!(r.key(), key);
    assert_eq!(r.one_hop.name(), format!("baseline.{key}.one_hop"));
    assert_eq!(r.two_hop.name(), format!("baseline.{key}.two_hop"));
    // Every measured message is either recorded or counted lost.
    assert_eq!(r.one_hop.count() + r.one_hop.lost(), 200, "{key}");
    assert_eq!(r.two_hop.count() + r.two_hop.lost(), 200, "{key}");
    assert!(r.two_hop.count() > 0, "{key}: no echo came back");
    let (one, two) = (r.one_hop.summary(), r.two_hop.summary());
    assert!(two.p50_ns > 0 && one.max_ns > 0, "{key}");
    // A round trip contains the one-way trip of the same message.
    assert!(two.p50_ns >= one.min_ns, "{key}");
    assert!(!r.interrupted);
    assert_eq!(
        r.message_bytes,
        core::mem::size_of::<kestrel_bus::msg::ImuSample>()
    );
    assert_eq!(
        calls.last(),
        Some(&(220, 220)),
        "{key}: progress must reach the total"
    );
    assert!(
        !process_alive(r.peer_pid),
        "{key}: peer {} left behind",
        r.peer_pid
    );
}

#[test]
fn uds_block_and_poll() {
    check(Transport::Uds, BaselineWait::Block);
    check(Transport::Uds, BaselineWait::Poll);
}

#[test]
fn udp_block_and_poll() {
    check(Transport::Udp, BaselineWait::Block);
    check(Transport::Udp, BaselineWait::Poll);
}

#[test]
fn raw_iceoryx2_block_and_poll() {
    check(Transport::Iceoryx2, BaselineWait::Block);
    check(Transport::Iceoryx2, BaselineWait::Poll);
}

#[test]
fn a_failing_peer_is_an_error_and_is_reaped() {
    let mut cfg = config(Transport::Udp, BaselineWait::Block);
    // `false` exits at once without a ready line.
    cfg.peer = PeerCommand {
        program: "false".into(),
        args: vec![],
    };
    let e = run_baseline(&cfg, &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("ready"), "{e}");
    // A peer given bad options fails the same way.
    cfg.peer = PeerCommand {
        program: env!("CARGO_BIN_EXE_kestrel-bench-peer").into(),
        args: vec!["--bogus".into()],
    };
    assert!(run_baseline(&cfg, &mut |_, _| {}).is_err());
}

/// The same-load baseline's ping-pong on a stack instance's own topics,
/// seen by a typed Kestrel subscriber of each topic (as the recorder's are,
/// opened before it starts): every measured sample is recorded or lost, the
/// truths go out once per plant tick stamped on the plant's time line with
/// the given state, the IMU samples and the peer's answers arrive on
/// `imu` / `actuator_command` with unbroken sequence numbers (no loss
/// counted), each answer names the sample it answers (seq, stamp), and the
/// peer is gone afterwards.
#[test]
fn same_load_ping_pong_runs_on_the_stack_topics() {
    use kestrel_bus::msg::{ActuatorCommand, ImuSample, PlantTruth};
    use kestrel_bus::{Bus, BusOptions, Topic};
    let instance = format!("kbl{}", std::process::id());
    let bus =
        Bus::open(&BusOptions::new(instance.as_str(), "test_recorder").with_events(true)).unwrap();
    let mut imu = bus
        .subscriber_with_buffer::<ImuSample>(ImuSample::QOS.max_buffer)
        .unwrap();
    let mut cmd = bus
        .subscriber_with_buffer::<ActuatorCommand>(ActuatorCommand::QOS.max_buffer)
        .unwrap();
    let mut truth = bus
        .subscriber_with_buffer::<PlantTruth>(PlantTruth::QOS.max_buffer)
        .unwrap();
    let state = PlantTruth {
        position_m: [0.0, 0.0, 1.0],
        quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        armed: 1,
        ..PlantTruth::default()
    };
    let cfg = kestrel_bench::LoadedConfig {
        wait: BaselineWait::Block,
        bus: BusOptions::new(instance.as_str(), "bench_io").with_events(true),
        plant_period_ns: 1_000_000,
        imu_period_ticks: 2,
        samples: 150,
        warmup: 20,
        tail_ns: 20_000_000,
        receipt_guard_ns: 20_000,
        truth: state,
        imu: ImuSample::default(),
        parent_rt: RtSettings::default(),
        peer_rt: RtSettings::default(),
        peer: PeerCommand {
            program: env!("CARGO_BIN_EXE_kestrel-bench-peer").into(),
            args: vec![],
        },
    };
    // Samples vanish with their publisher: take them while it runs (as the
    // recorder does).
    let (mut imus, mut cmds, mut truths) = (Vec::new(), Vec::new(), Vec::new());
    let h = std::thread::spawn(move || {
        let never = std::sync::atomic::AtomicBool::new(false);
        kestrel_bench::run_loaded_baseline(&cfg, &never)
    });
    loop {
        let done = h.is_finished();
        imu.drain(|m| imus.push(*m)).unwrap();
        cmd.drain(|m| cmds.push(*m)).unwrap();
        truth.drain(|m| truths.push(*m)).unwrap();
        if done {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let r = h.join().unwrap().unwrap();
    let b = &r.baseline;
    assert_eq!(b.key(), "iceoryx2.block");
    assert_eq!(b.two_hop.count() + b.two_hop.lost(), 150);
    assert_eq!(b.one_hop.count() + b.one_hop.lost(), 150);
    assert!(b.two_hop.count() > 0, "no answer came back");
    assert!(!b.interrupted);
    assert_eq!(r.imu_sent, 170);
    let (a, z) = r.window_ns.unwrap();
    assert!(a < z);
    assert!(
        !process_alive(b.peer_pid),
        "peer {} left behind",
        b.peer_pid
    );

    // 170 samples and the stop message, in sequence.
    assert_eq!(imus.len(), 171);
    for (i, m) in imus.iter().enumerate() {
        assert_eq!(m.header.seq, i as u64 + 1);
    }
    // Every answer the baseline counted reached this subscriber too; one
    // that came after its sample's wait window (a loaded host: seen in a CI
    // rehearsal, 170 published, 169 counted) is published but not counted,
    // and its sample is counted lost (or was a warm-up one).
    let late = (cmds.len() as u64)
        .checked_sub(r.answers)
        .unwrap_or_else(|| panic!("{} answers counted, {} published", r.answers, cmds.len()));
    assert!(
        late <= b.two_hop.lost() + 20,
        "{late} late answers, {} lost samples",
        b.two_hop.lost()
    );
    assert!(cmds.len() as u64 <= r.imu_sent);
    assert!(r.answers >= b.two_hop.count());
    for c in &cmds {
        let m = &imus[(c.header.seq - 1) as usize];
        assert_eq!(c.header.source_stamp_ns, m.header.stamp_ns, "{c:?}");
        assert_eq!(c.header.source_seq, m.header.seq);
        assert!(c.header.stamp_ns >= m.header.stamp_ns);
        assert_eq!(c.armed, 1);
    }
    assert_eq!(truths.len() as u64, r.truths);
    // ≥ one truth per IMU sample (two plant ticks each, ticks the pacer
    // skipped on a loaded host publish none) plus the 20 ms tail.
    assert!(r.truths > 170, "{} truths", r.truths);
    let t0 = truths[0].header.stamp_ns;
    for w in truths.windows(2) {
        let d = w[1].header.stamp_ns - w[0].header.stamp_ns;
        assert!(
            d > 0 && d % 1_000_000 == 0,
            "truth stamps off the plant grid: {d}"
        );
    }
    assert_eq!((truths[1].header.stamp_ns - t0) % 1_000_000, 0);
    for t in &truths {
        assert_eq!(t.position_m, state.position_m);
        assert_eq!(t.armed, 1);
    }
    assert_eq!(imu.lost_samples(), 0);
    assert_eq!(cmd.lost_samples(), 0);
    assert_eq!(truth.lost_samples(), 0);
}
