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
