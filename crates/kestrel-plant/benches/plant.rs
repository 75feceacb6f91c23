//! Criterion benches of the hot paths: one plant step (ideal and rotors), one IMU and one
//! camera sample.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use kestrel_plant::{
    ActuatorInput, ActuatorModel, CameraModel, CameraParams, ImuModel, ImuParams, Plant,
    PlantParams, RigidBodyState, RotorParams,
};
use nalgebra::Vector3;

fn bench_plant(c: &mut Criterion) {
    let mut plant = Plant::new(PlantParams::paper(), RigidBodyState::paper_initial()).unwrap();
    let input = ActuatorInput::ideal(24.5, Vector3::new(0.01, -0.02, 0.003));
    c.bench_function("plant_step_ideal", |b| {
        b.iter(|| {
            plant.step(black_box(&input));
            black_box(plant.state());
        });
    });

    let params = PlantParams {
        actuators: ActuatorModel::Rotors(RotorParams {
            arm_length_m: 0.25,
            torque_coeff_m: 0.016,
            time_constant_s: 0.03,
            rotor_min_thrust_n: 0.0,
            rotor_max_thrust_n: 12.0,
        }),
        ground_z_m: Some(1e9),
        ..PlantParams::paper()
    };
    let mut rotors = Plant::new(params, RigidBodyState::paper_initial()).unwrap();
    let input = ActuatorInput::rotors([6.1, 6.2, 6.0, 6.3]);
    c.bench_function("plant_step_rotors_ground", |b| {
        b.iter(|| {
            rotors.step(black_box(&input));
            black_box(rotors.state());
        });
    });
}

fn bench_sensors(c: &mut Criterion) {
    let state = RigidBodyState::paper_initial();
    let mut imu = ImuModel::new(
        ImuParams {
            rate_hz: 1000.0,
            latency_ms: 2.0,
            attitude_noise_std_rad: 0.01,
            gyro_noise_std_rps: 0.05,
            gyro_bias_rps: [0.01, 0.0, -0.01],
            seed: 1,
            ..ImuParams::perfect(1000.0)
        },
        1000.0,
    )
    .unwrap();
    let mut tick = 0u64;
    c.bench_function("imu_sample_noisy_every_tick", |b| {
        b.iter(|| {
            tick += 1;
            black_box(imu.sample(tick, black_box(&state)))
        });
    });

    let mut camera = CameraModel::new(
        CameraParams {
            rate_hz: 1000.0,
            latency_ms: 30.0,
            position_noise_std_m: 0.02,
            dropout_probability: 0.1,
            seed: 2,
            attitude_noise_std_rad: None,
        },
        1000.0,
    )
    .unwrap();
    let mut tick = 0u64;
    let position = state.position_m;
    c.bench_function("camera_sample_noisy_every_tick", |b| {
        b.iter(|| {
            tick += 1;
            black_box(camera.sample(tick, black_box(&position)))
        });
    });
}

criterion_group!(benches, bench_plant, bench_sensors);
criterion_main!(benches);
