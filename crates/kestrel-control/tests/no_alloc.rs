//! The hot paths (position update, attitude update, mixer) must not allocate.
//! A counting global allocator in this test binary checks it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use kestrel_control::attitude::{AttitudeController, AttitudeInput, AttitudeParams};
use kestrel_control::mixer::{MixerParams, QuadXMixer};
use kestrel_control::position::{
    PositionController, PositionInput, PositionParams, VelocityEstimate,
};
use nalgebra::{Matrix3, Vector3};

struct Counting;

thread_local! {
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only counts calls on the current thread.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        COUNT.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations<F: FnMut()>(mut f: F) -> usize {
    let before = COUNT.with(Cell::get);
    f();
    COUNT.with(Cell::get) - before
}

#[test]
fn hot_paths_do_not_allocate() {
    let pp = PositionParams {
        thrust_min_n: Some(5.0),
        thrust_max_n: Some(40.0),
        max_tilt_deg: Some(30.0),
        velocity_estimate: VelocityEstimate::FiniteDifference,
        ..PositionParams::paper_simulation()
    };
    let mut pos = PositionController::new(pp).unwrap();
    let ap = AttitudeParams {
        omega_d_feedforward: true,
        ..AttitudeParams::paper_simulation()
    };
    let mut att = AttitudeController::new(ap).unwrap();
    let mix = QuadXMixer::new(MixerParams {
        arm_length_m: 0.25,
        torque_coeff_m: 0.016,
        rotor_min_thrust_n: 0.5,
        rotor_max_thrust_n: 12.0,
    })
    .unwrap();
    // Sanity: the counter works.
    assert!(allocations(|| drop(std::hint::black_box(vec![1u8; 16]))) >= 1);
    let n = allocations(|| {
        for k in 0..200 {
            let xi = Vector3::new(k as f64 * 0.7, -3.0 + k as f64 * 0.1, 40.0 - k as f64);
            let out = pos.update(
                &PositionInput {
                    position_error_m: xi,
                    yaw_d_rad: 0.2,
                },
                0.02,
            );
            let a = att.update(
                &AttitudeInput {
                    r: Matrix3::identity(),
                    omega_rps: Vector3::new(0.1, -0.2, 0.3),
                    rd: out.rd,
                    omega_d_rps: out.omega_d_rps,
                },
                0.006,
            );
            let m = mix.mix(out.thrust_n, &a.torque_nm);
            std::hint::black_box(m);
        }
    });
    assert_eq!(n, 0);
}
