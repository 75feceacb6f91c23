//! Plant benches: one RK4 plant step with ideal and rotor actuators, one IMU sample.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use kestrel_plant::{
    ActuatorInput, ActuatorModel, ImuModel, ImuParams, Plant, PlantParams, RigidBodyState,
    RotorParams,
};
use nalgebra::Vector3;
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("plant");
    g.sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));

    let hover = ActuatorInput {
        thrust_n: 24.525,
        torque_nm: Vector3::new(0.01, -0.02, 0.005),
        rotor_thrust_n: [6.13, 6.13, 6.13, 6.13],
        armed: true,
    };
    let mut ideal = Plant::new(PlantParams::paper(), RigidBodyState::paper_initial()).unwrap();
    g.bench_function("step_ideal", |b| b.iter(|| ideal.step(black_box(&hover))));

    let mut params = PlantParams::paper();
    params.actuators = ActuatorModel::Rotors(RotorParams {
        arm_length_m: 0.25,
        torque_coeff_m: 0.016,
        time_constant_s: 0.03,
        rotor_min_thrust_n: 0.2,
        rotor_max_thrust_n: 12.0,
    });
    let mut rotors = Plant::new(params, RigidBodyState::paper_initial()).unwrap();
    g.bench_function("step_rotors", |b| b.iter(|| rotors.step(black_box(&hover))));

    let mut imu_params = ImuParams::perfect(1000.0);
    imu_params.attitude_noise_std_rad = 0.002;
    imu_params.gyro_noise_std_rps = 0.005;
    imu_params.latency_ms = 2.0;
    let mut imu = ImuModel::new(imu_params, 1000.0).unwrap();
    let state = RigidBodyState::paper_initial();
    let mut tick = 0u64;
    g.bench_function("imu_sample_noisy", |b| {
        b.iter(|| {
            tick += 1;
            black_box(imu.sample(tick, black_box(&state)))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
