//! Property tests of the pose gate: invalid poses (NaN/inf/huge, out of
//! order, duplicated, too old, from the future, jumps) never pass; valid
//! ones always do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{Header, PoseSample, pose_validity};
use kestrel_nodes::validate::{PoseGate, PoseGateParams, PoseReject};
use proptest::prelude::*;

fn params() -> PoseGateParams {
    PoseGateParams {
        max_jump_m: 1.0,
        max_age_ns: 100_000_000,
        max_future_ns: 5_000_000,
        jump_reference_ns: 500_000_000,
        bounds_min_m: [-50.0; 3],
        bounds_max_m: [50.0; 3],
    }
}

fn pose(stamp_ns: u64, p: [f64; 3]) -> PoseSample {
    PoseSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        receive_ns: stamp_ns,
        position_m: p,
        valid: pose_validity::VALID,
        ..PoseSample::default()
    }
}

fn any_coord() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -60.0..60.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(1e300),
        1 => any::<f64>(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// A random stream of poses: each accepted pose satisfies every rule with
    /// respect to the previously accepted one, and each rejected one breaks
    /// the rule it is rejected for.
    #[test]
    fn accepted_poses_satisfy_every_rule(
        steps in proptest::collection::vec(
            (any_coord(), any_coord(), any_coord(), -20_000_000i64..60_000_000, 0u64..150_000_000, any::<bool>()),
            1..60,
        )
    ) {
        let p = params();
        let mut gate = PoseGate::new(p);
        let mut now: u64 = 1_000_000_000;
        let mut last: Option<(u64, [f64; 3])> = None;
        let mut rejected = 0u64;
        for (x, y, z, dstamp, age, valid) in steps {
            now += 10_000_000;
            let stamp = match last {
                Some((t, _)) => (t as i64 + dstamp).max(0) as u64,
                None => now.saturating_sub(age),
            };
            let mut s = pose(stamp, [x, y, z]);
            if !valid { s.valid = pose_validity::INVALID; }
            match gate.admit(&s, now) {
                Ok(()) => {
                    prop_assert!(valid);
                    prop_assert!([x, y, z].iter().all(|v| v.is_finite() && v.abs() <= 50.0));
                    prop_assert!(stamp <= now + p.max_future_ns);
                    prop_assert!(now - stamp.min(now) <= p.max_age_ns);
                    if let Some((t, q)) = last {
                        prop_assert!(stamp > t);
                        if stamp - t <= p.jump_reference_ns {
                            let d = ((x - q[0]).powi(2) + (y - q[1]).powi(2) + (z - q[2]).powi(2)).sqrt();
                            prop_assert!(d <= p.max_jump_m + 1e-12);
                        }
                    }
                    last = Some((stamp, [x, y, z]));
                }
                Err(r) => {
                    rejected += 1;
                    let ok = match r {
                        PoseReject::InvalidFlag => !valid,
                        PoseReject::NonFinite => ![x, y, z].iter().all(|v| v.is_finite()),
                        PoseReject::OutOfBounds => [x, y, z].iter().any(|v| v.abs() > 50.0),
                        PoseReject::Future => stamp > now + p.max_future_ns,
                        PoseReject::TooOld => now - stamp > p.max_age_ns,
                        PoseReject::Duplicate => last.is_some_and(|(t, _)| t == stamp),
                        PoseReject::OutOfOrder => last.is_some_and(|(t, _)| stamp < t),
                        PoseReject::Jump => last.is_some(),
                    };
                    prop_assert!(ok, "wrong reason {:?}", r);
                }
            }
        }
        prop_assert_eq!(gate.counts().total(), rejected);
    }

    /// A smooth, strictly increasing, fresh trajectory always passes.
    #[test]
    fn valid_poses_always_pass(
        start in proptest::array::uniform3(-40.0..40.0f64),
        vel in proptest::array::uniform3(-5.0..5.0f64),
        n in 1usize..100,
        latency_ns in 0u64..100_000_000,
    ) {
        let mut gate = PoseGate::new(params());
        for k in 0..n {
            let t = 1_000_000_000 + k as u64 * 20_000_000;
            let dt = k as f64 * 0.02;
            let p = [0, 1, 2].map(|i| (start[i] + vel[i] * dt).clamp(-50.0, 50.0));
            prop_assert_eq!(gate.admit(&pose(t, p), t + latency_ns), Ok(()));
        }
        prop_assert_eq!(gate.accepted(), n as u64);
    }

    /// Any single corruption of a valid pose is rejected, and the reference
    /// is unchanged (the next valid pose still passes).
    #[test]
    fn corrupted_pose_is_rejected_without_side_effects(kind in 0usize..7, v in any_coord()) {
        let mut gate = PoseGate::new(params());
        gate.admit(&pose(1_000_000_000, [1.0, 2.0, -3.0]), 1_000_000_000).unwrap();
        let now = 1_020_000_000;
        let mut bad = pose(now, [1.1, 2.0, -3.0]);
        match kind {
            0 => bad.position_m[1] = if v.is_finite() { f64::NAN } else { v },
            1 => bad.position_m[2] = 51.0 + v.abs().min(1e300),
            2 => bad.header.stamp_ns = now + 5_000_001,
            3 => bad.header.stamp_ns = now - 100_000_001,
            4 => bad.header.stamp_ns = 1_000_000_000,
            5 => bad.header.stamp_ns = 999_999_999,
            _ => bad.position_m[0] = 2.2 + v.abs().min(40.0),
        }
        prop_assert!(gate.admit(&bad, now).is_err());
        prop_assert_eq!(gate.counts().total(), 1);
        prop_assert_eq!(gate.admit(&pose(now, [1.1, 2.0, -3.0]), now), Ok(()));
    }
}

#[test]
fn reasons_have_log_text() {
    assert!(PoseReject::Jump.to_string().contains("max_jump_m"));
    assert!(PoseReject::NonFinite.reason().contains("NaN"));
}

#[test]
fn jump_reference_expires_after_a_long_gap() {
    let mut gate = PoseGate::new(params());
    gate.admit(&pose(0, [0.0; 3]), 0).unwrap();
    assert_eq!(
        gate.admit(&pose(100_000_000, [5.0, 0.0, 0.0]), 100_000_000),
        Err(PoseReject::Jump)
    );
    // More than jump_reference_ns later: re-acquisition.
    assert_eq!(
        gate.admit(&pose(600_000_001, [5.0, 0.0, 0.0]), 600_000_001),
        Ok(())
    );
}
