//! Histograms: percentiles of known data, lost counting, merge, log round trip,
//! hop recorder.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use approx::assert_relative_eq;
use kestrel_bench::histogram::{HIGHEST_NS, validate_name};
use kestrel_bench::{HistogramSet, HopId, HopRecorder, LatencyHistogram, read_loop_counters};
use proptest::prelude::*;

/// 1..=1000 µs, one value each.
fn uniform() -> LatencyHistogram {
    let mut h = LatencyHistogram::new("hop.test").unwrap();
    for i in 1..=1000u64 {
        h.record(i * 1000);
    }
    h
}

#[test]
fn percentiles_of_known_data() {
    let s = uniform().summary();
    assert_eq!(s.count, 1000);
    assert_eq!(s.lost, 0);
    // 3 significant digits: within 0.1 %.
    for (got, want) in [
        (s.p50_ns, 500_000.0),
        (s.p90_ns, 900_000.0),
        (s.p99_ns, 990_000.0),
        (s.p999_ns, 999_000.0),
        (s.max_ns, 1_000_000.0),
        (s.min_ns, 1_000.0),
    ] {
        assert_relative_eq!(got as f64, want, max_relative = 1e-3);
    }
    assert_relative_eq!(s.mean_ns, 500_500.0, max_relative = 1e-3);
}

#[test]
fn empty_histogram_summarises_to_zero_and_keeps_lost() {
    let mut h = LatencyHistogram::new("hop.empty").unwrap();
    h.record_lost(3);
    let s = h.summary();
    assert_eq!((s.count, s.lost, s.p50_ns, s.max_ns), (0, 3, 0, 0));
}

#[test]
fn lost_and_saturation_are_counted() {
    let mut h = LatencyHistogram::new("hop.x").unwrap();
    h.record_lost(2);
    h.record_lost(5);
    h.record(HIGHEST_NS * 3);
    h.record_interval(10, 5); // clock skew records 0
    assert_eq!(h.lost(), 7);
    assert_eq!(h.saturated(), 1);
    assert_eq!(h.count(), 2);
    assert!(h.summary().max_ns >= HIGHEST_NS);
    assert_eq!(h.summary().min_ns, 0);
}

#[test]
fn names_are_validated() {
    for bad in ["", "Hop", "a b", "x/y", "a,b"] {
        assert!(LatencyHistogram::new(bad).is_err(), "{bad:?}");
        assert!(validate_name(bad).is_err());
    }
    assert!(LatencyHistogram::new("baseline.uds.poll.one_hop").is_ok());
}

#[test]
fn merge_adds_values_and_lost() {
    let mut a = uniform();
    a.record_lost(1);
    let mut b = LatencyHistogram::new("hop.other").unwrap();
    for _ in 0..1000 {
        b.record(2_000_000);
    }
    b.record_lost(4);
    a.merge(&b).unwrap();
    let s = a.summary();
    assert_eq!(s.count, 2000);
    assert_eq!(s.lost, 5);
    assert_relative_eq!(s.p90_ns as f64, 2_000_000.0, max_relative = 1e-3);
    assert_relative_eq!(s.p50_ns as f64, 1_000_000.0, max_relative = 1e-3);
}

#[test]
fn log_round_trip_keeps_every_count() {
    let mut h = uniform();
    h.record(123_456_789);
    h.record_lost(11);
    let mut buf = Vec::new();
    h.write_log(&mut buf).unwrap();
    let text = String::from_utf8(buf.clone()).unwrap();
    assert!(text.contains("Tag=hop.test,"), "{text}");
    let back = LatencyHistogram::read_log(&buf).unwrap();
    assert_eq!(back.name(), "hop.test");
    assert_eq!(back.lost(), 11);
    assert_eq!(back.histogram(), h.histogram());
    assert_eq!(back.summary(), h.summary());
}

#[test]
fn set_writes_one_file_per_histogram_and_reads_them_back() {
    let dir = tempfile::tempdir().unwrap();
    let mut set = HistogramSet::new();
    set.insert(uniform());
    let other = set.get_or_create("e2e.sensor_to_motor").unwrap();
    other.record(42_000);
    other.record_lost(2);
    let files = set.write_logs(dir.path()).unwrap();
    assert_eq!(files.len(), 2);
    assert!(dir.path().join("hop.test.hlog").is_file());
    assert!(dir.path().join("e2e.sensor_to_motor.hlog").is_file());
    let back = HistogramSet::read_logs(dir.path()).unwrap();
    assert_eq!(back.len(), 2);
    assert_eq!(back.summaries(), set.summaries());
    // Merging a set into itself doubles counts and lost.
    let mut twice = back.clone();
    twice.merge(&back).unwrap();
    let s = twice.get("e2e.sensor_to_motor").unwrap().summary();
    assert_eq!((s.count, s.lost), (2, 4));
}

#[test]
fn garbage_log_is_an_error() {
    assert!(LatencyHistogram::read_log(b"not a log\n").is_err());
    assert!(LatencyHistogram::read_log(b"Tag=a,0.0,1.0,1.0,!!!notbase64\n").is_err());
}

#[test]
fn hop_recorder_records_hops_losses_and_loops() {
    let mut r = HopRecorder::new(
        "attitude",
        &[HopId::ImuToAttitude, HopId::SetpointToAttitude],
    )
    .unwrap()
    .with_loop(1000.0)
    .unwrap();
    r.record_hop_seq(HopId::ImuToAttitude, 1, 1_000, 6_000);
    r.record_hop_seq(HopId::ImuToAttitude, 2, 2_000, 9_000);
    r.record_hop_seq(HopId::ImuToAttitude, 5, 3_000, 4_000); // 3 and 4 lost
    r.record_hop_seq(HopId::ImuToAttitude, 4, 3_000, 4_000); // late arrival: no new loss
    r.record_hop(HopId::CameraToMotor, 0, 1); // not recorded by this process
    for i in 0..10u64 {
        let tick = kestrel_rt::Tick {
            index: i,
            deadline_ns: i * 1_000_000,
            late_ns: if i == 5 { 30_000 } else { 10_000 },
            overrun: i == 7,
            missed: 0,
        };
        r.record_loop(&tick, 2_000 + i);
    }
    let imu = r.hop(HopId::ImuToAttitude).unwrap().summary();
    assert_eq!((imu.count, imu.lost), (4, 2));
    assert_relative_eq!(imu.max_ns as f64, 7_000.0, max_relative = 1e-3);
    assert!(r.hop(HopId::CameraToMotor).is_none());
    let c = r.loop_counters().unwrap();
    assert_eq!(
        (
            c.iterations,
            c.overruns,
            c.missed_periods,
            c.unrecorded_hops
        ),
        (10, 1, 0, 1)
    );
    assert_eq!(c.period_ns, 1_000_000);

    let set = r.to_set();
    let pe = set.get("loop.attitude.period_error").unwrap().summary();
    assert_eq!(pe.count, 9);
    assert_relative_eq!(pe.max_ns as f64, 20_000.0, max_relative = 1e-3);
    assert_eq!(set.get("loop.attitude.cpu").unwrap().count(), 10);

    let dir = tempfile::tempdir().unwrap();
    let files = r.write_to(dir.path()).unwrap();
    assert_eq!(files.len(), 2 + 3 + 1);
    let back = HistogramSet::read_logs(dir.path()).unwrap();
    assert_eq!(back.summaries(), set.summaries());
    let loops = read_loop_counters(dir.path()).unwrap();
    assert_eq!(loops.get("attitude"), Some(&c));
}

#[test]
fn hop_names_are_unique_and_parse_back() {
    for h in HopId::ALL {
        assert_eq!(HopId::from_name(h.name()), Some(h));
        assert!(validate_name(h.name()).is_ok());
    }
    assert!(HopRecorder::new("Bad Name", &[]).is_err());
    assert!(HopRecorder::new("io", &[]).unwrap().with_loop(0.0).is_err());
}

proptest! {
    /// Summary order and bounds hold for any data; merge = recording both.
    #[test]
    fn summaries_are_ordered_and_merge_is_union(
        a in proptest::collection::vec(0u64..5_000_000_000, 1..200),
        b in proptest::collection::vec(0u64..5_000_000_000, 0..200),
    ) {
        let mut ha = LatencyHistogram::new("a").unwrap();
        let mut hb = LatencyHistogram::new("b").unwrap();
        let mut hab = LatencyHistogram::new("ab").unwrap();
        for &v in &a { ha.record(v); hab.record(v); }
        for &v in &b { hb.record(v); hab.record(v); }
        let s = ha.summary();
        prop_assert!(s.min_ns <= s.p50_ns && s.p50_ns <= s.p90_ns && s.p90_ns <= s.p99_ns);
        prop_assert!(s.p99_ns <= s.p999_ns && s.p999_ns <= s.max_ns);
        let max = *a.iter().max().unwrap();
        prop_assert!((s.max_ns as f64 - max as f64).abs() <= max as f64 * 1e-3 + 1.0);
        ha.merge(&hb).unwrap();
        prop_assert_eq!(ha.histogram(), hab.histogram());
    }
}
