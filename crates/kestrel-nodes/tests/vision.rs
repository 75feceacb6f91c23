//! Unit tests of `kestrel_nodes::vision` (the simulated vision node): capture latency and stamps.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::pose_validity;
use kestrel_nodes::{IoBackend, IoSim, PoseSource, VisionSim};
use kestrel_plant::{CameraParams, ImuParams, PlantParams, RigidBodyState};

#[test]
fn vision_sim_latency_and_stamps() {
    let mut cam = CameraParams::perfect(100.0);
    cam.latency_ms = 30.0;
    let mut v = VisionSim::new(cam, 1000.0).unwrap();
    let mut io = IoSim::new(
        PlantParams::paper(),
        RigidBodyState::paper_initial(),
        ImuParams::perfect(1000.0),
    )
    .unwrap();
    let mut got = Vec::new();
    let mut truths = Vec::new();
    for _ in 0..60 {
        let (t, _) = io.sense();
        truths.push(t);
        if let Some(p) = v.on_truth(&t) {
            got.push(p);
        }
        io.step();
    }
    let publish: Vec<u64> = got.iter().map(|p| p.receive_ns / 1_000_000).collect();
    assert_eq!(publish, vec![30, 40, 50]);
    for p in &got {
        assert_eq!(p.receive_ns - p.header.stamp_ns, 30_000_000);
        let captured = &truths[(p.header.stamp_ns / 1_000_000) as usize];
        assert_eq!(p.position_m, captured.position_m, "perfect camera");
        assert_eq!(p.header.source_seq, captured.header.seq);
        assert_eq!(p.valid, pose_validity::VALID);
    }
}

#[test]
fn pose_source_is_object_safe() {
    fn _takes(_: &mut dyn PoseSource) {}
}

/// The realtime driver lets vision sleep until its next due truth
/// (`Node::next_input_due_ns`) and hands it the truths queued meanwhile in one
/// step: that must publish exactly the poses of a vision stepped on every
/// truth, and the due times must be the camera's captures and publications.
#[test]
fn vision_stepped_only_at_its_due_ticks_publishes_the_same_poses() {
    use kestrel_nodes::graph::{Mailbox, Node, Phase};
    use kestrel_nodes::tasks::VisionTask;
    let step_ns = 1_000_000;
    let cam = || {
        let mut c = CameraParams::perfect(31.25);
        c.latency_ms = 30.0;
        c.position_noise_std_m = 0.01;
        c.dropout_probability = 0.2;
        c.seed = 5;
        VisionSim::new(c, 1000.0).unwrap()
    };
    let mut io = IoSim::new(
        PlantParams::paper(),
        RigidBodyState::paper_initial(),
        ImuParams::perfect(1000.0),
    )
    .unwrap();
    // Truths stamped on a wall clock that does not start at 0 (realtime).
    let t0 = 7_000_000_123;
    let truths: Vec<_> = (0..1000)
        .map(|_| {
            let (mut t, _) = io.sense();
            t.header.stamp_ns += t0;
            io.step();
            t
        })
        .collect();
    let (mut every, mut batched) = (
        VisionTask::new(cam(), step_ns),
        VisionTask::new(cam(), step_ns),
    );
    let (mut inbox, mut out) = (Box::<Mailbox>::default(), Box::<Mailbox>::default());
    let mut want = Vec::new();
    for t in &truths {
        inbox.clear();
        inbox.truth.push(*t);
        out.clear();
        every.step(Phase::Step, t.header.stamp_ns, &inbox, &mut out);
        want.extend_from_slice(out.pose.as_slice());
    }
    let mut got = Vec::new();
    let mut wakes = Vec::new();
    inbox.clear();
    for t in &truths {
        inbox.truth.push(*t);
        // Step when the newest truth is the due one (or before the first).
        if batched
            .next_input_due_ns()
            .is_none_or(|due| t.header.stamp_ns >= due)
        {
            out.clear();
            batched.step(Phase::Step, t.header.stamp_ns, &inbox, &mut out);
            let tick = (t.header.stamp_ns - t0) / step_ns;
            for p in out.pose.as_slice() {
                // Published at the wake of its own publication tick, not later.
                assert_eq!((p.receive_ns - t0) / step_ns, tick, "pose published late");
            }
            got.extend_from_slice(out.pose.as_slice());
            wakes.push(tick);
            inbox.clear();
        }
    }
    assert!(want.len() > 10, "{} poses", want.len());
    assert_eq!(
        got, want,
        "poses differ when vision steps only at its due ticks"
    );
    // Woken at the first truth, then at each capture (multiples of 32 ticks)
    // and each publication (capture + 30) — never more often.
    assert_eq!(wakes[0], 0);
    for w in &wakes[1..] {
        assert!(w % 32 == 0 || w % 32 == 30, "woke at tick {w}");
    }
    assert!(
        wakes.len() <= 1 + 2 * 1000 / 32 + 1,
        "{} wakes",
        wakes.len()
    );
}
