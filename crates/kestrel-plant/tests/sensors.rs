//! IMU and camera models: timing (exact ticks), latency, determinism, noise statistics,
//! dropouts, validation.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use approx::assert_relative_eq;
use kestrel_plant::{
    ActuatorInput, CameraModel, CameraParams, CameraReading, ImuModel, ImuOutput, ImuParams,
    ImuReading, Plant, PlantParams, RawImuParams, RigidBodyState, specific_force_mps2,
};
use nalgebra::{Matrix3, Vector3};

const STEP_HZ: f64 = 1000.0;

/// States of a tumbling, drifting vehicle at ticks 0..n.
fn trajectory(n: usize) -> Vec<RigidBodyState> {
    let mut initial = RigidBodyState::paper_initial();
    initial.angular_rate_rps = Vector3::new(0.3, -0.4, 0.5);
    let mut plant = Plant::new(PlantParams::paper(), initial).unwrap();
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        out.push(*plant.state());
        plant.step(&ActuatorInput::ideal(20.0, Vector3::new(0.01, 0.0, -0.01)));
    }
    out
}

fn vee_of_skew_part(m: &Matrix3<f64>) -> Vector3<f64> {
    let a = (m - m.transpose()) * 0.5;
    Vector3::new(a[(2, 1)], a[(0, 2)], a[(1, 0)])
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

fn imu(rate_hz: f64, latency_ms: f64) -> ImuModel {
    ImuModel::new(
        ImuParams {
            latency_ms,
            ..ImuParams::perfect(rate_hz)
        },
        STEP_HZ,
    )
    .unwrap()
}

#[test]
fn imu_readings_appear_at_exact_ticks_with_exact_stamps() {
    let states = trajectory(400);
    for (rate_hz, latency_ms) in [
        (250.0, 3.0),
        (1000.0, 0.0),
        (1000.0, 5.0),
        (1000.0 / 6.0, 12.0),
        (100.0, 0.0),
    ] {
        let mut model = imu(rate_hz, latency_ms);
        let period = (STEP_HZ / rate_hz).round() as u64;
        let latency = latency_ms.round() as u64; // 1 ms per tick at 1 kHz
        assert_eq!(model.period_ticks(), period);
        assert_eq!(model.latency_ticks(), latency);
        let mut count = 0;
        for (tick, s) in states.iter().enumerate() {
            let tick = tick as u64;
            let reading = model.sample(tick, s);
            let due = tick >= latency && (tick - latency).is_multiple_of(period);
            assert_eq!(
                reading.is_some(),
                due,
                "rate {rate_hz} latency {latency_ms} tick {tick}"
            );
            if let Some(r) = reading {
                count += 1;
                let taken = (tick - latency) as usize;
                assert_eq!(r.stamp_ns, taken as u64 * 1_000_000);
                assert_eq!(r.publish_ns, tick * 1_000_000);
                // Perfect IMU: exactly the state at the measurement tick.
                assert_eq!(r.rotation, states[taken].rotation);
                assert_eq!(r.angular_rate_rps, states[taken].angular_rate_rps);
                assert_eq!(r.quaternion_wxyz, states[taken].quaternion_wxyz());
            }
        }
        let expected = (states.len() as u64 - latency).div_ceil(period);
        assert_eq!(count, expected);
    }
}

#[test]
fn zero_latency_reading_is_returned_in_the_same_call() {
    let mut model = imu(STEP_HZ, 0.0);
    let s = RigidBodyState::paper_initial();
    for tick in 0..10 {
        let r = model.sample(tick, &s).unwrap();
        assert_eq!(r.stamp_ns, r.publish_ns);
    }
}

fn noisy_imu(seed: u64) -> ImuModel {
    ImuModel::new(
        ImuParams {
            rate_hz: 500.0,
            latency_ms: 4.0,
            attitude_noise_std_rad: 0.01,
            gyro_noise_std_rps: 0.05,
            gyro_bias_rps: [0.01, -0.02, 0.03],
            seed,
            ..ImuParams::perfect(500.0)
        },
        STEP_HZ,
    )
    .unwrap()
}

fn imu_run(seed: u64, states: &[RigidBodyState]) -> Vec<Option<ImuReading>> {
    let mut m = noisy_imu(seed);
    states
        .iter()
        .enumerate()
        .map(|(k, s)| m.sample(k as u64, s))
        .collect()
}

#[test]
fn imu_is_deterministic_per_seed() {
    let states = trajectory(1_000);
    let a = imu_run(7, &states);
    assert_eq!(a, imu_run(7, &states));
    let b = imu_run(8, &states);
    assert_ne!(a, b);
    // Same timing whatever the seed.
    assert_eq!(
        a.iter().map(Option::is_some).collect::<Vec<_>>(),
        b.iter().map(Option::is_some).collect::<Vec<_>>()
    );
}

#[test]
fn imu_noise_and_bias_statistics() {
    let params = noisy_imu(0).params().clone();
    let mut model = ImuModel::new(
        ImuParams {
            rate_hz: STEP_HZ,
            latency_ms: 0.0,
            ..params.clone()
        },
        STEP_HZ,
    )
    .unwrap();
    let s = RigidBodyState::paper_initial();
    let n = 20_000;
    let mut att = [Vec::new(), Vec::new(), Vec::new()];
    let mut gyro = [Vec::new(), Vec::new(), Vec::new()];
    for tick in 0..n {
        let r = model.sample(tick, &s).unwrap();
        assert!((r.rotation.transpose() * r.rotation - Matrix3::identity()).amax() < 1e-14);
        // For small n: R^T R_meas = exp(n×) ≈ I + n×.
        let e = vee_of_skew_part(&(s.rotation.transpose() * r.rotation));
        let g = r.angular_rate_rps - s.angular_rate_rps;
        for i in 0..3 {
            att[i].push(e[i]);
            gyro[i].push(g[i]);
        }
    }
    let se = 1.0 / (n as f64).sqrt();
    for i in 0..3 {
        let (m, sd) = mean_std(&att[i]);
        assert!(
            m.abs() < 5.0 * params.attitude_noise_std_rad * se,
            "att mean {m}"
        );
        assert_relative_eq!(sd, params.attitude_noise_std_rad, max_relative = 0.05);
        let (m, sd) = mean_std(&gyro[i]);
        assert!(
            (m - params.gyro_bias_rps[i]).abs() < 5.0 * params.gyro_noise_std_rps * se,
            "gyro mean {m}"
        );
        assert_relative_eq!(sd, params.gyro_noise_std_rps, max_relative = 0.05);
    }
    // Axes are independent (sample correlation small).
    let (mx, sx) = mean_std(&att[0]);
    let (my, sy) = mean_std(&att[1]);
    let corr = att[0]
        .iter()
        .zip(&att[1])
        .map(|(a, b)| (a - mx) * (b - my))
        .sum::<f64>()
        / ((n - 1) as f64 * sx * sy);
    assert!(corr.abs() < 0.05, "{corr}");
}

fn camera(params: CameraParams) -> CameraModel {
    CameraModel::new(params, STEP_HZ).unwrap()
}

#[test]
fn camera_fixes_appear_at_exact_ticks() {
    let states = trajectory(1_000);
    for (rate_hz, latency_ms) in [
        (1000.0 / 70.0, 30.0),
        (50.0, 0.0),
        (1000.0, 2.0),
        (20.0, 120.0),
    ] {
        let mut m = camera(CameraParams {
            latency_ms,
            ..CameraParams::perfect(rate_hz)
        });
        let period = (STEP_HZ / rate_hz).round() as u64;
        let latency = latency_ms.round() as u64;
        assert_eq!(m.period_ticks(), period);
        assert_eq!(m.latency_ticks(), latency);
        let mut count = 0u64;
        for (tick, s) in states.iter().enumerate() {
            let tick = tick as u64;
            let fix = m.sample(tick, &s.position_m);
            let due = tick >= latency && (tick - latency).is_multiple_of(period);
            assert_eq!(
                fix.is_some(),
                due,
                "rate {rate_hz} latency {latency_ms} tick {tick}"
            );
            if let Some(f) = fix {
                count += 1;
                let taken = tick - latency;
                assert_eq!(
                    f,
                    CameraReading {
                        stamp_ns: taken * 1_000_000,
                        publish_ns: tick * 1_000_000,
                        position_m: states[taken as usize].position_m,
                        valid: true,
                        quaternion_wxyz: None,
                    }
                );
            }
        }
        assert_eq!(count, (states.len() as u64 - latency).div_ceil(period));
        assert_eq!(m.dropped_frames(), 0);
        assert_eq!(m.captured_frames(), (states.len() as u64).div_ceil(period));
    }
}

fn noisy_camera(seed: u64, dropout: f64) -> CameraModel {
    camera(CameraParams {
        rate_hz: STEP_HZ,
        latency_ms: 0.0,
        position_noise_std_m: 0.02,
        dropout_probability: dropout,
        seed,
        attitude_noise_std_rad: None,
    })
}

#[test]
fn camera_is_deterministic_per_seed() {
    let states = trajectory(2_000);
    let run = |seed| {
        let mut m = noisy_camera(seed, 0.3);
        states
            .iter()
            .enumerate()
            .map(|(k, s)| m.sample(k as u64, &s.position_m))
            .collect::<Vec<_>>()
    };
    let a = run(11);
    assert_eq!(a, run(11));
    assert_ne!(a, run(12));
}

#[test]
fn camera_noise_statistics_and_dropout_fraction() {
    let p = Vector3::new(4.0, -5.0, 2.5);
    let n = 20_000u64;
    let dropout = 0.2;
    let mut m = noisy_camera(3, dropout);
    let mut err = [Vec::new(), Vec::new(), Vec::new()];
    for tick in 0..n {
        if let Some(f) = m.sample(tick, &p) {
            assert!(f.valid);
            for i in 0..3 {
                err[i].push(f.position_m[i] - p[i]);
            }
        }
    }
    let received = err[0].len() as u64;
    assert_eq!(m.captured_frames(), n);
    assert_eq!(received + m.dropped_frames(), n);
    let fraction = m.dropped_frames() as f64 / n as f64;
    // Binomial standard deviation sqrt(p(1-p)/n) = 0.0028; allow 5 sigma.
    let sigma = (dropout * (1.0 - dropout) / n as f64).sqrt();
    assert!(
        (fraction - dropout).abs() < 5.0 * sigma,
        "dropout fraction {fraction}"
    );
    for e in &err {
        let (mean, sd) = mean_std(e);
        assert!(mean.abs() < 5.0 * 0.02 / (received as f64).sqrt(), "{mean}");
        assert_relative_eq!(sd, 0.02, max_relative = 0.05);
    }
    // No dropouts with p = 0.
    let mut clean = noisy_camera(3, 0.0);
    assert!((0..1_000).all(|t| clean.sample(t, &p).is_some()));
}

#[test]
fn sensor_validation_names_fields() {
    type ImuMut = fn(&mut ImuParams);
    let imu_cases: &[(ImuMut, &str)] = &[
        (|p| p.rate_hz = 0.0, "imu.rate_hz"),
        (|p| p.rate_hz = 300.0, "imu.rate_hz"),
        (|p| p.rate_hz = 2000.0, "imu.rate_hz"),
        (|p| p.latency_ms = -1.0, "imu.latency_ms"),
        (|p| p.latency_ms = 0.5, "imu.latency_ms"),
        (
            |p| p.attitude_noise_std_rad = -0.1,
            "imu.attitude_noise_std_rad",
        ),
        (
            |p| p.gyro_noise_std_rps = f64::NAN,
            "imu.gyro_noise_std_rps",
        ),
        (|p| p.gyro_bias_rps[2] = f64::INFINITY, "imu.gyro_bias_rps"),
    ];
    for (mutate, field) in imu_cases {
        let mut p = ImuParams::perfect(500.0);
        mutate(&mut p);
        assert_eq!(
            ImuModel::new(p.clone(), STEP_HZ).unwrap_err().field(),
            *field
        );
        assert_eq!(p.validate(STEP_HZ).unwrap_err().field(), *field);
    }
    assert_eq!(
        ImuModel::new(ImuParams::perfect(500.0), 3.0)
            .unwrap_err()
            .field(),
        "plant.step_hz"
    );
    type CamMut = fn(&mut CameraParams);
    let cam_cases: &[(CamMut, &str)] = &[
        (|p| p.rate_hz = -1.0, "camera.rate_hz"),
        (|p| p.rate_hz = 15.0, "camera.rate_hz"),
        (|p| p.latency_ms = 70.4, "camera.latency_ms"),
        (
            |p| p.position_noise_std_m = -1e-3,
            "camera.position_noise_std_m",
        ),
        (
            |p| p.dropout_probability = 1.0,
            "camera.dropout_probability",
        ),
        (
            |p| p.dropout_probability = -0.1,
            "camera.dropout_probability",
        ),
        (
            |p| p.dropout_probability = f64::NAN,
            "camera.dropout_probability",
        ),
    ];
    for (mutate, field) in cam_cases {
        let mut p = CameraParams::perfect(20.0);
        mutate(&mut p);
        assert_eq!(CameraModel::new(p, STEP_HZ).unwrap_err().field(), *field);
    }
    // Unknown fields are rejected when deserialising.
    let ok = r#"{"rate_hz":20.0,"latency_ms":70.0,"position_noise_std_m":0.0,"dropout_probability":0.0,"seed":1}"#;
    assert!(serde_json::from_str::<CameraParams>(ok).is_ok());
    let bad = ok.replace("\"seed\"", "\"sed\"");
    assert!(serde_json::from_str::<CameraParams>(&bad).is_err());
}

#[test]
fn queue_capacity_covers_the_readings_in_flight() {
    for (rate_hz, latency_ms) in [(1000.0, 0.0), (1000.0, 10.0), (250.0, 10.0), (50.0, 70.0)] {
        let m = imu(rate_hz, latency_ms);
        let in_flight = (m.latency_ticks() / m.period_ticks() + 1) as usize;
        assert!(m.queue_capacity() > in_flight);
    }
}

// ---- raw output (gyro, accelerometer specific force, magnetometer) ----

fn raw_params(seed: u64) -> ImuParams {
    ImuParams {
        rate_hz: STEP_HZ,
        gyro_noise_std_rps: 0.004,
        gyro_bias_rps: [0.01, -0.02, 0.03],
        seed,
        output: ImuOutput::Raw,
        raw: RawImuParams {
            gyro_bias_walk_rps_per_sqrt_s: 0.0,
            accel_noise_std_mps2: 0.08,
            accel_bias_mps2: [0.05, -0.1, 0.2],
            accel_bias_walk_mps2_per_sqrt_s: 0.0,
            mag_noise_std_gauss: 0.005,
            mag_bias_gauss: [0.01, 0.0, -0.02],
            mag_bias_walk_gauss_per_sqrt_s: 0.0,
            mag_field_gauss: [0.21, 0.03, 0.43],
        },
        ..ImuParams::perfect(STEP_HZ)
    }
}

/// Each raw channel = truth + constant bias + white noise of the configured std: the sample
/// mean of (reading − truth) is the bias and its std the noise (20 000 readings; 4σ bounds on
/// the mean, 3 % on the std). Truth: specific force from model (9) (an independent formula:
/// Rᵀ(a − g e3) with a from the finite difference of the plant's velocity), field Rᵀ m_I.
#[test]
fn raw_channels_are_truth_plus_bias_plus_noise() {
    let p = raw_params(7);
    let mut model = ImuModel::new(p.clone(), STEP_HZ).unwrap();
    let mut plant = Plant::new(PlantParams::paper(), RigidBodyState::paper_initial()).unwrap();
    let m_i = Vector3::from(p.raw.mag_field_gauss);
    let n = 20_000;
    let mut res: [[Vec<f64>; 3]; 3] = Default::default();
    let h = 1.0 / STEP_HZ;
    for tick in 0..n {
        let input = ActuatorInput::ideal(
            20.0 + (tick as f64 * 1e-3).sin(),
            Vector3::new(0.002, -0.001, 0.0005),
        );
        // f at tick k from the force applied over [k−1, k]: check it against the velocity
        // change of the next step (same thrust held) — the plant is drag-free, so the
        // difference is only the O(h) rotation of R e3 over the step.
        let state = *plant.state();
        let f_true = specific_force_mps2(&plant);
        let r = model.sample_raw(tick, &state, &f_true).unwrap();
        assert_eq!(r.output, ImuOutput::Raw);
        let g = Vector3::from(p.gyro_bias_rps);
        let truth = [
            state.angular_rate_rps + g,
            f_true + Vector3::from(p.raw.accel_bias_mps2),
            state.rotation.transpose() * m_i + Vector3::from(p.raw.mag_bias_gauss),
        ];
        let meas = [
            r.angular_rate_rps,
            r.specific_force_mps2,
            r.magnetic_field_gauss,
        ];
        for c in 0..3 {
            for a in 0..3 {
                res[c][a].push(meas[c][a] - truth[c][a]);
            }
        }
        plant.step(&input);
        if tick > 0 {
            let a_fd = (plant.state().velocity_mps - state.velocity_mps) / h;
            let f_fd = state.rotation.transpose() * (a_fd - Vector3::new(0.0, 0.0, 9.81));
            assert!((f_fd - f_true).norm() < 0.05, "{f_fd:?} vs {f_true:?}");
        }
    }
    let stds = [
        p.gyro_noise_std_rps,
        p.raw.accel_noise_std_mps2,
        p.raw.mag_noise_std_gauss,
    ];
    for (c, (chan, want)) in res.iter().zip(stds).enumerate() {
        for (a, samples) in chan.iter().enumerate() {
            let (mean, std) = mean_std(samples);
            assert!(
                mean.abs() < 4.0 * want / (n as f64).sqrt(),
                "channel {c} axis {a} mean {mean}"
            );
            assert!(
                (std / want - 1.0).abs() < 0.03,
                "channel {c} axis {a} std {std}"
            );
        }
    }
}

/// A level vehicle resting on the ground reads f = (0, 0, −g) (the accelerometer convention
/// of the estimator), and in free fall 0.
#[test]
fn specific_force_at_rest_and_in_free_fall() {
    let params = PlantParams {
        ground_z_m: Some(0.0),
        ..PlantParams::paper()
    };
    let mut at_rest = RigidBodyState::paper_initial();
    at_rest.position_m = Vector3::zeros();
    at_rest.velocity_mps = Vector3::zeros();
    at_rest.rotation = Matrix3::identity();
    at_rest.angular_rate_rps = Vector3::zeros();
    let mut plant = Plant::new(params, at_rest).unwrap();
    plant.step(&ActuatorInput::disarmed());
    assert!(plant.ground_contact());
    assert_relative_eq!(
        specific_force_mps2(&plant),
        Vector3::new(0.0, 0.0, -9.81),
        epsilon = 1e-12
    );
    let mut falling = Plant::new(PlantParams::paper(), RigidBodyState::paper_initial()).unwrap();
    falling.step(&ActuatorInput::disarmed());
    assert_eq!(specific_force_mps2(&falling), Vector3::zeros());
}

/// The bias random walk has the configured rate: after t seconds the walked bias differs from
/// the initial one by σ √t per axis (std over 3 axes × 200 seeds, 10 % tolerance).
#[test]
fn raw_bias_walks_at_the_configured_rate() {
    let sigma = 1e-3;
    let t_s = 4.0;
    let mut d = Vec::new();
    for seed in 0..200 {
        let mut p = raw_params(seed);
        p.rate_hz = 250.0;
        p.raw.gyro_bias_walk_rps_per_sqrt_s = sigma;
        let mut m = ImuModel::new(p.clone(), STEP_HZ).unwrap();
        let s = RigidBodyState::paper_initial();
        for tick in 0..(t_s * STEP_HZ) as u64 {
            m.sample(tick, &s);
        }
        let delta = m.gyro_bias_rps() - Vector3::from(p.gyro_bias_rps);
        d.extend(delta.iter().copied());
    }
    let (_, std) = mean_std(&d);
    assert!((std / (sigma * t_s.sqrt()) - 1.0).abs() < 0.1, "std {std}");
}

/// The attitude output draws the same noise as before raw mode existed (six normals per
/// reading), so its readings do not depend on the raw parameters; raw readings are
/// deterministic per seed.
#[test]
fn raw_mode_is_deterministic_and_leaves_the_attitude_output_alone() {
    let states = trajectory(300);
    let run = |p: &ImuParams| {
        let mut m = ImuModel::new(p.clone(), STEP_HZ).unwrap();
        states
            .iter()
            .enumerate()
            .map(|(k, s)| m.sample_raw(k as u64, s, &Vector3::new(0.0, 0.0, -9.0)))
            .collect::<Vec<_>>()
    };
    let raw = raw_params(3);
    assert_eq!(run(&raw), run(&raw));
    assert_ne!(run(&raw), run(&raw_params(4)));
    let attitude = noisy_imu(3).params().clone();
    let a = run(&attitude);
    assert!(a.iter().flatten().all(|r| r.output == ImuOutput::Attitude
        && r.specific_force_mps2 == Vector3::zeros()
        && r.magnetic_field_gauss == Vector3::zeros()));
    assert_eq!(a, imu_run(3, &states));
}

/// Raw-only fields are refused with output = attitude (they would be ignored), naming the
/// field; a field without a horizontal component is refused.
#[test]
fn raw_fields_are_validated() {
    let mut p = ImuParams::perfect(STEP_HZ);
    p.raw.accel_noise_std_mps2 = 0.1;
    let e = ImuModel::new(p.clone(), STEP_HZ).unwrap_err();
    assert_eq!(e.field(), "imu.accel_noise_std_mps2");
    assert!(e.to_string().contains("imu.output = \"raw\""), "{e}");
    p.output = ImuOutput::Raw;
    assert!(ImuModel::new(p.clone(), STEP_HZ).is_ok());
    p.raw.mag_field_gauss = [0.0, 0.0, 0.5];
    assert_eq!(
        ImuModel::new(p.clone(), STEP_HZ).unwrap_err().field(),
        "imu.mag_field_gauss"
    );
    p.raw.mag_field_gauss = [0.2, 0.0, 0.4];
    p.raw.mag_noise_std_gauss = -1.0;
    assert_eq!(
        ImuModel::new(p, STEP_HZ).unwrap_err().field(),
        "imu.mag_noise_std_gauss"
    );
}

#[test]
fn camera_next_due_tick_is_the_next_capture_or_publication() {
    let mut m = camera(CameraParams {
        latency_ms: 5.0,
        ..CameraParams::perfect(100.0)
    });
    // Period 10 ticks, latency 5 ticks.
    assert_eq!(m.next_due_tick(0), 0);
    assert_eq!(m.next_due_tick(1), 10);
    let p = Vector3::zeros();
    assert!(m.sample(0, &p).is_none()); // captured, visible at tick 5
    assert_eq!(m.next_due_tick(1), 5);
    assert_eq!(
        m.next_due_tick(7),
        7,
        "an overdue publication is due at once"
    );
    assert!(m.sample(5, &p).is_some());
    assert_eq!(m.next_due_tick(6), 10);
    assert_eq!(m.next_due_tick(10), 10);
}
