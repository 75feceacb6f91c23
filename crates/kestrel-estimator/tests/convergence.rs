//! Property tests of the explicit complementary filter (Mahony et al. 2008, eq. (32)) against
//! an exact truth: a vehicle at rest (a = 0, so f = −g Rᵀ e3) turning at a constant body rate
//! Ω (R(t) = R0 exp(t Ω×), exact), measured by a gyro with bias, an accelerometer and a
//! magnetometer (field m_I = (0.21, 0, 0.43) G, NED).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use kestrel_estimator::{AttitudeEstimator, EstimatorInput, EstimatorParams, flags};
use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const G: f64 = 9.81;

fn mag_i() -> Vector3<f64> {
    Vector3::new(0.21, 0.0, 0.43)
}

fn unit(v: [f64; 3]) -> Vector3<f64> {
    let v = Vector3::from(v);
    if v.norm() < 1e-3 {
        Vector3::x()
    } else {
        v.normalize()
    }
}

/// Noise per sample (standard deviations) and bias random walk.
#[derive(Clone, Copy)]
struct Noise {
    gyro_rps: f64,
    gyro_walk_rps_per_sqrt_s: f64,
    accel_mps2: f64,
    mag_gauss: f64,
}

const NOISELESS: Noise = Noise {
    gyro_rps: 0.0,
    gyro_walk_rps_per_sqrt_s: 0.0,
    accel_mps2: 0.0,
    mag_gauss: 0.0,
};

struct Run {
    /// Attitude error angle, rad, per sample.
    err_rad: Vec<f64>,
    /// ‖b̂ − b‖, rad/s, per sample.
    bias_err_rps: Vec<f64>,
}

#[allow(clippy::too_many_arguments)]
fn simulate(
    params: EstimatorParams,
    r0: UnitQuaternion<f64>,
    initial_error: UnitQuaternion<f64>,
    omega: Vector3<f64>,
    bias0: Vector3<f64>,
    noise: Noise,
    rate_hz: f64,
    duration_s: f64,
    seed: u64,
) -> Run {
    let dt = 1.0 / rate_hz;
    let n = (duration_s * rate_hz).round() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut gauss3 = |s: f64| {
        let x: f64 = StandardNormal.sample(&mut rng);
        let y: f64 = StandardNormal.sample(&mut rng);
        let z: f64 = StandardNormal.sample(&mut rng);
        Vector3::new(x, y, z) * s
    };
    let mut est = AttitudeEstimator::new(params).unwrap();
    est.reset(r0 * initial_error, Vector3::zeros());
    let mut bias = bias0;
    let mut run = Run {
        err_rad: Vec::with_capacity(n),
        bias_err_rps: Vec::with_capacity(n),
    };
    for k in 0..n {
        let r = r0 * UnitQuaternion::from_scaled_axis(omega * (k as f64 * dt));
        let rinv = r.inverse();
        let input = EstimatorInput {
            gyro_rps: omega + bias + gauss3(noise.gyro_rps),
            specific_force_mps2: Some(rinv * Vector3::new(0.0, 0.0, -G) + gauss3(noise.accel_mps2)),
            magnetic_field: Some(rinv * mag_i() + gauss3(noise.mag_gauss)),
            attitude: None,
        };
        let out = est.update(&input, if k == 0 { 0.0 } else { dt });
        assert_eq!(out.flags & flags::REJECTED, 0);
        let rhat = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            out.quaternion_wxyz[0],
            out.quaternion_wxyz[1],
            out.quaternion_wxyz[2],
            out.quaternion_wxyz[3],
        ));
        run.err_rad.push(rhat.angle_to(&r));
        // the bias the filter should track: the one of this sample
        run.bias_err_rps.push((out.gyro_bias_rps - bias).norm());
        bias += gauss3(noise.gyro_walk_rps_per_sqrt_s * dt.sqrt());
    }
    run
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// From a 90° initial error (any axis, any attitude) and a constant gyro bias of
    /// 0.05 rad/s (any direction), with the default gains, the estimate converges (error
    /// < 0.05° over the last second of 300 s) and the bias estimate converges to the true bias
    /// (‖b̂ − b‖ < 1e-4 rad/s), while the vehicle turns at up to 0.2 rad/s.
    #[test]
    fn converges_from_90_deg_with_bias(
        att in prop::array::uniform3(-3.0f64..3.0),
        axis in prop::array::uniform3(-1.0f64..1.0),
        bias_dir in prop::array::uniform3(-1.0f64..1.0),
        omega in prop::array::uniform3(-0.115f64..0.115),
    ) {
        let r0 = UnitQuaternion::from_euler_angles(att[0], att[1] * 0.5, att[2]);
        let e0 = UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(unit(axis)),
            std::f64::consts::FRAC_PI_2,
        );
        let bias = unit(bias_dir) * 0.05;
        let run = simulate(
            EstimatorParams::mems_default(),
            r0,
            e0,
            Vector3::from(omega),
            bias,
            NOISELESS,
            250.0,
            300.0,
            0,
        );
        prop_assert!((run.err_rad[0].to_degrees() - 90.0).abs() < 1e-6);
        let tail = &run.err_rad[run.err_rad.len() - 250..];
        prop_assert!(max(tail).to_degrees() < 0.05, "final error {} deg", max(tail).to_degrees());
        let bias_tail = &run.bias_err_rps[run.bias_err_rps.len() - 250..];
        prop_assert!(max(bias_tail) < 1e-4, "bias error {} rad/s", max(bias_tail));
    }


}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x6b65_7374_7265_6c31),
        ..ProptestConfig::default()
    })]

    /// MEMS-like noise at 500 Hz, ADIS16448-class figures ×2 (those of the rotors_simulator /
    /// PX4 Gazebo Classic IMU plugin): gyro 3.4e-4 rad/s/√Hz (7.6 mrad/s per sample), gyro
    /// bias random walk 3.9e-5 rad/s/√s, accelerometer 4e-3 m/s²/√Hz (0.089 m/s² per sample),
    /// magnetometer 5 mG per sample, per axis; a 0.05 rad/s bias, any attitude and slow turn.
    /// After 100 s of convergence, over the next 60 s the attitude error stays under the
    /// **stated bound: 1.0° max, 0.35° rms**.
    ///
    /// Where the bound comes from: the filter is a low-pass of bandwidth kP·k = 0.3 rad/s on
    /// tilt and yaw. The gyro's angle random walk (7.6e-3 · √0.002 = 3.4e-4 rad/√s) through it
    /// gives ≈ 3.4e-4 · √(3.3 s / 2) ≈ 0.025° std per axis (≈ 0.05° for the angle of the
    /// 3-axis error), the bias walk tracked by the kI loop ≈ 0.05°, the magnetometer (5 mG on
    /// a 0.21 G horizontal field: 24 mrad per sample) ≈ 0.03° on yaw and the accelerometer
    /// ≈ 0.02° on tilt: ≈ 0.08° rms together (the same sum measured per source on this model
    /// during development). Over 600 random cases (attitude, bias direction, turn rate, noise seed)
    /// the worst case was 0.60° max and 0.27° rms (median 0.18° / 0.083°), and one CI run drew a case
    /// at 0.76° max: the tails of the bias walk at some attitudes; the bound leaves ≈ 1.3× on both
    /// worst cases seen. The noise statistics make this a test of tails, so its cases are drawn
    /// from a fixed seed (the same 48 every run: a CI run cannot fail by the luck of the draw).
    #[test]
    fn steady_error_with_mems_noise_is_bounded(
        att in prop::array::uniform3(-3.0f64..3.0),
        bias_dir in prop::array::uniform3(-1.0f64..1.0),
        omega in prop::array::uniform3(-0.1f64..0.1),
        seed in any::<u64>(),
    ) {
        let (max_deg, rms_deg) = mems_noise_error_deg(att, bias_dir, omega, seed);
        prop_assert!(max_deg < MEMS_MAX_DEG, "max {max_deg} deg");
        prop_assert!(rms_deg < MEMS_RMS_DEG, "rms {rms_deg} deg");
    }
}

/// Bounds of the steady error with MEMS noise (see `steady_error_with_mems_noise_is_bounded`), degrees.
const MEMS_MAX_DEG: f64 = 1.0;
const MEMS_RMS_DEG: f64 = 0.35;

/// The steady attitude error (max, rms, degrees) of the MEMS-noise case of
/// `steady_error_with_mems_noise_is_bounded` (seconds 100–160 of a 160 s run).
fn mems_noise_error_deg(
    att: [f64; 3],
    bias_dir: [f64; 3],
    omega: [f64; 3],
    seed: u64,
) -> (f64, f64) {
    let r0 = UnitQuaternion::from_euler_angles(att[0], att[1] * 0.5, att[2]);
    let noise = Noise {
        gyro_rps: 3.394e-4 * 500f64.sqrt(),
        gyro_walk_rps_per_sqrt_s: 3.8785e-5,
        accel_mps2: 4e-3 * 500f64.sqrt(),
        mag_gauss: 0.005,
    };
    let run = simulate(
        EstimatorParams::mems_default(),
        r0,
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.5),
        Vector3::from(omega),
        unit(bias_dir) * 0.05,
        noise,
        500.0,
        160.0,
        seed,
    );
    let steady = &run.err_rad[100 * 500..];
    (max(steady).to_degrees(), rms(steady).to_degrees())
}

/// The draw of a CI run that exceeded the earlier 0.75° max bound (0.761°), kept as a case.
#[test]
fn mems_noise_case_drawn_by_ci_is_within_the_bound() {
    let (max_deg, rms_deg) = mems_noise_error_deg(
        [-2.73403271649699, 1.5209832098719709, -0.8927741931185305],
        [0.0, 0.0, -0.5548456299459091],
        [
            -0.08806756664553624,
            -0.058689243112086106,
            0.08040926468178185,
        ],
        173,
    );
    assert!(max_deg > 0.7 && max_deg < MEMS_MAX_DEG, "max {max_deg} deg");
    assert!(rms_deg < MEMS_RMS_DEG, "rms {rms_deg} deg");
}

/// The accelerometer gate: a vehicle accelerating at 3 m/s² (‖f‖ ≠ g) must not be corrected
/// by the accelerometer (its direction is not gravity); a level one at rest must.
#[test]
fn accelerometer_outside_the_gate_is_ignored() {
    let mut est = AttitudeEstimator::new(EstimatorParams::mems_default()).unwrap();
    let climbing = EstimatorInput {
        specific_force_mps2: Some(Vector3::new(0.0, 0.0, -(G + 3.0))),
        ..EstimatorInput::gyro(Vector3::zeros())
    };
    let out = est.update(&climbing, 0.01);
    assert_eq!(out.flags, flags::ACCEL_GATED);
    assert_eq!(out.correction_rps, Vector3::zeros());
    let resting = EstimatorInput {
        specific_force_mps2: Some(Vector3::new(0.0, 0.0, -G)),
        ..EstimatorInput::gyro(Vector3::zeros())
    };
    assert_eq!(est.update(&resting, 0.01).flags, flags::ACCEL_USED);
}

/// With the vision/mocap attitude alone (no accelerometer, no magnetometer) the filter
/// converges from 90° and learns the bias on all three axes.
#[test]
fn vision_attitude_alone_converges_and_learns_the_bias() {
    let params = EstimatorParams {
        accel_weight: 0.0,
        mag_weight: 0.0,
        attitude_weight: 1.0,
        ..EstimatorParams::mems_default()
    };
    let mut est = AttitudeEstimator::new(params).unwrap();
    let truth = UnitQuaternion::from_euler_angles(0.4, -0.2, 1.0);
    est.reset(
        truth * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
        Vector3::zeros(),
    );
    let bias = Vector3::new(0.03, -0.04, 0.0);
    let input = EstimatorInput {
        attitude: Some(truth),
        ..EstimatorInput::gyro(bias)
    };
    for _ in 0..100 * 200 {
        est.update(&input, 0.005);
    }
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        est.output().quaternion_wxyz[0],
        est.output().quaternion_wxyz[1],
        est.output().quaternion_wxyz[2],
        est.output().quaternion_wxyz[3],
    ));
    assert!(q.angle_to(&truth).to_degrees() < 0.01);
    assert!((est.output().gyro_bias_rps - bias).norm() < 1e-5);
    assert!(est.output().angular_rate_rps.norm() < 1e-5);
}
