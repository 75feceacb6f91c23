//! Replay of poses recorded by kestrel-recorder into a run folder.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{Header, PoseSample};
use kestrel_mavlink::{PoseReplay, ReplayPlayer};
use kestrel_recorder::{FlightRecorder, RecorderOptions};

#[test]
fn run_folder_poses_replay_at_original_timing() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec =
        FlightRecorder::create(dir.path().join("flight.mcap"), RecorderOptions::default()).unwrap();
    // Poses published every 20 ms with 5 ms latency, starting at 3 s.
    for k in 0..5u64 {
        let receive = 3_000_000_000 + k * 20_000_000;
        rec.record(&PoseSample {
            header: Header {
                stamp_ns: receive - 5_000_000,
                seq: k + 1,
                ..Default::default()
            },
            receive_ns: receive,
            position_m: [k as f64, 0.0, -1.0],
            quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            valid: 1,
            has_attitude: 1,
            ..Default::default()
        })
        .unwrap();
    }
    rec.finish().unwrap();

    let replay = PoseReplay::load(dir.path()).unwrap();
    assert_eq!(replay.poses.len(), 5);
    assert_eq!(replay.duration_ns(), 80_000_000);
    let start = 100_000_000_000u64;
    let mut player = ReplayPlayer::new(replay, start);
    let mut out = Vec::new();
    for t in (start..=start + 100_000_000).step_by(1_000_000) {
        while let Some(p) = player.poll(t) {
            out.push((t, p));
        }
    }
    assert_eq!(out.len(), 5);
    for (k, (t, p)) in out.iter().enumerate() {
        let due = start + k as u64 * 20_000_000;
        assert_eq!(*t, due);
        assert_eq!(p.receive_ns, due);
        assert_eq!(p.header.stamp_ns, due - 5_000_000);
        assert_eq!(p.header.source_seq, k as u64 + 1);
        assert_eq!(p.position_m[0], k as f64);
    }
}
