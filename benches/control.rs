//! Control-law benches: attitude law (41) + quad-X mixer, position law (18) +
//! desired attitude (11)/(A.8). Quick: small sample size, short measurement.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use kestrel_control::attitude::{AttitudeController, AttitudeInput, AttitudeParams};
use kestrel_control::mixer::{MixerParams, QuadXMixer};
use kestrel_control::position::{PositionController, PositionInput, PositionParams};
use kestrel_control::so3;
use nalgebra::Vector3;
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("control");
    g.sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));

    let mut att = AttitudeController::new(AttitudeParams::paper_simulation()).unwrap();
    let mixer = QuadXMixer::new(MixerParams {
        arm_length_m: 0.25,
        torque_coeff_m: 0.016,
        rotor_min_thrust_n: 0.2,
        rotor_max_thrust_n: 12.0,
    })
    .unwrap();
    let input = AttitudeInput {
        r: so3::rotation_from_euler_zyx(0.08, -0.14, 0.17),
        omega_rps: Vector3::new(0.1, -0.2, 0.05),
        rd: so3::rotation_from_euler_zyx(0.05, 0.04, 0.0),
        omega_d_rps: Vector3::zeros(),
    };
    g.bench_function("attitude_law_plus_mixer", |b| {
        b.iter(|| {
            let out = att.update(black_box(&input), 0.001);
            black_box(mixer.mix(black_box(24.9), &out.torque_nm))
        })
    });

    let mut pos = PositionController::new(PositionParams::paper_simulation()).unwrap();
    pos.reset(&Vector3::new(4.0, -5.0, 1.5));
    let pin = PositionInput {
        position_error_m: Vector3::new(4.0, -5.0, 1.5),
        yaw_d_rad: 0.0,
    };
    g.bench_function("position_law_plus_desired_attitude", |b| {
        b.iter(|| black_box(pos.update(black_box(&pin), black_box(0.001))))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
