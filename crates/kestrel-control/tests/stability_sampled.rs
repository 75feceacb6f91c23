//! Tests of `kestrel_control::stability::sampled` (the loop as deployed, discrete time).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_control::stability::linear::{HoverGains, hover_matrix};
use kestrel_control::stability::sampled::*;
use kestrel_control::stability::spectral_abscissa;

const PAPER: HoverGains = HoverGains {
    kx: 0.1,
    k1: 0.41,
    l: 0.77,
    l1: 0.75,
    l2: 0.26,
    epsilon: 0.3,
    gravity_mps2: 9.81,
};

fn x4flyer() -> DeployedLoop {
    DeployedLoop {
        gains: PAPER,
        actuator_lag_s: Some(0.03),
        timing: LoopTiming {
            step_s: 1e-3,
            imu_period_ticks: 6,
            imu_latency_ticks: 0,
            camera_period_ticks: 70,
            camera_latency_ticks: 40,
            guidance: GuidanceSchedule::OnPose,
        },
    }
}

#[test]
fn tends_to_continuous_as_rates_increase() {
    for lag in [None, Some(0.03)] {
        let sa = spectral_abscissa(&hover_matrix(&PAPER, lag));
        let err = |hz: f64| {
            let a = analyse(&DeployedLoop {
                gains: PAPER,
                actuator_lag_s: lag,
                timing: LoopTiming::ideal(hz),
            })
            .unwrap();
            assert_eq!(a.period_ticks, 1);
            (a.decay_rate_per_s - sa).abs()
        };
        let (e1, e2, e3) = (err(100.0), err(1000.0), err(10_000.0));
        assert!(e1 > e2 && e2 > e3, "{e1} {e2} {e3}");
        assert!(e3 < 1e-4, "{e3}");
    }
}

#[test]
fn eigen_and_gelfand_radii_agree() {
    for lp in [
        x4flyer(),
        DeployedLoop {
            gains: PAPER.with_epsilon(0.02),
            ..x4flyer()
        },
    ] {
        let m = monodromy(&lp).unwrap();
        let (a, b) = (spectral_radius(&m), gelfand_radius(&m, 40));
        assert!((a - b).abs() < 1e-6 * a.max(1.0), "{a} vs {b}");
    }
}

#[test]
fn x4flyer_timing_is_stable_and_latency_costs_margin() {
    let lp = x4flyer();
    let a = analyse(&lp).unwrap();
    assert_eq!(a.period_ticks, 210);
    assert!(a.is_stable());
    let rho = |lat: u64| {
        analyse(&DeployedLoop {
            timing: LoopTiming {
                camera_latency_ticks: lat,
                ..lp.timing
            },
            ..lp
        })
        .unwrap()
        .spectral_radius
    };
    assert!(rho(0) < rho(40) && rho(40) < rho(140) && rho(140) < rho(400));
    assert!(rho(5000) > 1.0);
}

#[test]
fn too_small_epsilon_is_unstable_when_sampled() {
    // A continuous-time loop is stable for small ε (singular perturbation), but at 166 Hz the
    // attitude gains ∝ 1/ε² eventually exceed what the sampled loop can take.
    // Ideal actuators: with the 30 ms rotor lag the continuous loop itself is unstable there.
    let lp = DeployedLoop {
        actuator_lag_s: None,
        ..x4flyer()
    };
    assert!(is_stable(&lp));
    let small = DeployedLoop {
        gains: PAPER.with_epsilon(0.005),
        ..lp
    };
    assert!(spectral_abscissa(&hover_matrix(&small.gains, None)) < 0.0);
    assert!(!is_stable(&small));
}

#[test]
fn fixed_rate_guidance_matches_pose_trigger_at_the_same_instants() {
    // Fixed-rate guidance with the camera's period and zero camera latency runs on the same
    // ticks with the same pose as the pose trigger: identical spectra.
    let mut lp = x4flyer();
    lp.timing.camera_latency_ticks = 0;
    let on_pose = analyse(&lp).unwrap().spectral_radius;
    lp.timing.guidance = GuidanceSchedule::FixedRate { period_ticks: 70 };
    let fixed = analyse(&lp).unwrap().spectral_radius;
    assert!((on_pose - fixed).abs() < 1e-9, "{on_pose} vs {fixed}");
    // A faster fixed-rate guidance on held poses only repeats the same ξ: the law still works.
    lp.timing.guidance = GuidanceSchedule::FixedRate { period_ticks: 10 };
    assert_eq!(analyse(&lp).unwrap().period_ticks, 210);
}

#[test]
fn invalid_timing_is_rejected() {
    let mut lp = x4flyer();
    lp.timing.imu_period_ticks = 0;
    assert!(monodromy(&lp).is_none());
    assert!(!is_stable(&lp));
    let mut lp = x4flyer();
    lp.timing.guidance = GuidanceSchedule::FixedRate { period_ticks: 0 };
    assert!(analyse(&lp).is_none());
}

#[test]
fn largest_stable_integer_finds_the_threshold() {
    for threshold in [1u64, 7, 40, 1000, 12_345] {
        let got = largest_stable_integer(|x| x <= threshold, 1, 1_000_000);
        assert_eq!(got, Some(threshold));
    }
    assert_eq!(largest_stable_integer(|x| x < 5, 9, 100), None);
    assert_eq!(largest_stable_integer(|_| true, 3, 100), Some(100));
}
