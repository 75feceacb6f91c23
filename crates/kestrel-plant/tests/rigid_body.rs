//! Rigid body (9) + RK4: accuracy against analytic solutions, SO(3) preservation,
//! conservation laws, ground contact, validation and serde.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use approx::assert_relative_eq;
use kestrel_plant::{
    ActuatorInput, ActuatorModel, Plant, PlantError, PlantParams, RigidBodyState, RotorParams,
    VehicleParams,
};
use nalgebra::{Matrix3, Rotation3, Vector3};
use proptest::prelude::*;

fn paper_plant(initial: RigidBodyState) -> Plant {
    Plant::new(PlantParams::paper(), initial).unwrap()
}

fn step_s(p: &Plant) -> f64 {
    p.step_ns() as f64 * 1e-9
}

#[test]
fn hover_equilibrium_stays_put_exactly() {
    let initial = RigidBodyState::at_rest(Vector3::new(1.0, -2.0, -3.0));
    let mut plant = paper_plant(initial);
    let v = &plant.params().vehicle;
    let hover = ActuatorInput::ideal(v.mass_kg * v.gravity_mps2, Vector3::zeros());
    for _ in 0..10_000 {
        plant.step(&hover);
    }
    assert_eq!(*plant.state(), initial);
    assert_eq!(plant.tick(), 10_000);
    assert_eq!(plant.time_ns(), 10_000 * plant.step_ns());
    assert_eq!(plant.applied().thrust_n, hover.thrust_n);
}

#[test]
fn free_fall_matches_half_g_t_squared() {
    let p0 = Vector3::new(0.5, 1.0, -100.0);
    let v0 = Vector3::new(0.7, -0.5, -2.0);
    let mut initial = RigidBodyState::at_rest(p0);
    initial.velocity_mps = v0;
    let mut plant = paper_plant(initial);
    let g = plant.params().vehicle.gravity_mps2;
    let n = 3_000;
    for _ in 0..n {
        plant.step(&ActuatorInput::disarmed());
    }
    let t = n as f64 * step_s(&plant);
    let expected_p = p0 + v0 * t + Vector3::new(0.0, 0.0, 0.5 * g * t * t);
    let expected_v = v0 + Vector3::new(0.0, 0.0, g * t);
    assert_relative_eq!(plant.state().position_m, expected_p, epsilon = 1e-9);
    assert_relative_eq!(plant.state().velocity_mps, expected_v, epsilon = 1e-9);
    assert_eq!(plant.state().rotation, Matrix3::identity());
}

#[test]
fn tilted_thrust_accelerates_along_minus_r_e3() {
    // Body tilted by roll phi: thrust T along -R e3 gives a = -T/m R e3 + g e3 (eq. 9).
    let phi = 0.2_f64;
    let initial = RigidBodyState::from_euler_zyx(
        Vector3::zeros(),
        Vector3::zeros(),
        phi,
        0.0,
        0.0,
        Vector3::zeros(),
    );
    let mut plant = paper_plant(initial);
    let v = plant.params().vehicle.clone();
    let thrust = 30.0;
    let n = 500;
    for _ in 0..n {
        plant.step(&ActuatorInput::ideal(thrust, Vector3::zeros()));
    }
    let t = n as f64 * step_s(&plant);
    let a =
        -thrust / v.mass_kg * initial.rotation.column(2) + Vector3::new(0.0, 0.0, v.gravity_mps2);
    // Positive roll (right side down) pushes the vehicle to +y (right).
    assert!(a.y > 0.0);
    assert_relative_eq!(plant.state().velocity_mps, a * t, epsilon = 1e-10);
    assert_relative_eq!(plant.state().position_m, a * (0.5 * t * t), epsilon = 1e-10);
}

#[test]
fn constant_torque_spin_up_matches_analytic() {
    // About each principal axis: Ω = (τ/I) t, rotation angle τ t² / (2 I), no gyroscopic term.
    for axis in 0..3 {
        let mut plant = paper_plant(RigidBodyState::at_rest(Vector3::zeros()));
        let inertia = plant.params().vehicle.inertia_kgm2[axis];
        let tau = 0.05;
        let mut torque = Vector3::zeros();
        torque[axis] = tau;
        let v = &plant.params().vehicle;
        let hover = ActuatorInput::ideal(v.mass_kg * v.gravity_mps2, torque);
        let n = 2_000;
        for _ in 0..n {
            plant.step(&hover);
        }
        let t = n as f64 * step_s(&plant);
        let mut unit = Vector3::zeros();
        unit[axis] = 1.0;
        let rate = tau / inertia * t;
        let angle = 0.5 * tau / inertia * t * t;
        assert_relative_eq!(plant.state().angular_rate_rps, unit * rate, epsilon = 1e-12);
        let expected = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(unit), angle);
        assert_relative_eq!(plant.state().rotation, *expected.matrix(), epsilon = 1e-9);
    }
}

fn asymmetric_plant(initial: RigidBodyState) -> Plant {
    let params = PlantParams {
        vehicle: VehicleParams {
            mass_kg: 1.5,
            inertia_kgm2: [0.1, 0.2, 0.25],
            gravity_mps2: 9.81,
        },
        ..PlantParams::paper()
    };
    Plant::new(params, initial).unwrap()
}

#[test]
fn torque_free_motion_conserves_energy_and_angular_momentum() {
    let initial = RigidBodyState::from_euler_zyx(
        Vector3::new(0.0, 0.0, -10.0),
        Vector3::new(1.0, -2.0, 0.5),
        0.3,
        -0.2,
        1.0,
        Vector3::new(0.4, -1.5, 2.0),
    );
    let mut plant = asymmetric_plant(initial);
    let v = plant.params().vehicle.clone();
    let inertia = Vector3::from(v.inertia_kgm2);
    let momentum = |s: &RigidBodyState| s.rotation * inertia.component_mul(&s.angular_rate_rps);
    let rot_energy = |s: &RigidBodyState| {
        0.5 * s
            .angular_rate_rps
            .dot(&inertia.component_mul(&s.angular_rate_rps))
    };
    // e3 down: potential energy is -m g z.
    let trans_energy = |s: &RigidBodyState| {
        0.5 * v.mass_kg * s.velocity_mps.norm_squared()
            - v.mass_kg * v.gravity_mps2 * s.position_m.z
    };
    let h0 = momentum(plant.state());
    let e0 = rot_energy(plant.state());
    let t0 = trans_energy(plant.state());
    let mut worst_defect: f64 = 0.0;
    for _ in 0..100_000 {
        plant.step(&ActuatorInput::disarmed());
        worst_defect = worst_defect.max(plant.state().orthonormality_error());
    }
    let s = plant.state();
    assert!(worst_defect < 1e-12, "orthonormality defect {worst_defect}");
    assert_relative_eq!(momentum(s), h0, max_relative = 1e-9, epsilon = 1e-12);
    assert_relative_eq!(rot_energy(s), e0, max_relative = 1e-9);
    // The translational energy is large after 100 s of free fall; compare relative to it.
    assert_relative_eq!(
        trans_energy(s),
        t0,
        max_relative = 1e-9,
        epsilon = 1e-6 * t0.abs().max(1.0)
    );
    // The motion is genuinely non-trivial (the rate vector moved in the body).
    assert!((s.angular_rate_rps - initial.angular_rate_rps).norm() > 0.1);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 6, ..ProptestConfig::default() })]

    #[test]
    fn rotation_stays_orthonormal_over_1e5_steps(
        euler in prop::array::uniform3(-3.0..3.0f64),
        omega in prop::array::uniform3(-8.0..8.0f64),
        torque in prop::array::uniform3(-0.01..0.01f64),
        thrust in 0.0..40.0f64,
    ) {
        let initial = RigidBodyState::from_euler_zyx(
            Vector3::zeros(), Vector3::zeros(), euler[0], euler[1] / 2.0, euler[2], Vector3::from(omega));
        let mut plant = asymmetric_plant(initial);
        let input = ActuatorInput::ideal(thrust, Vector3::from(torque));
        for _ in 0..100_000 {
            plant.step(&input);
            let defect = plant.state().orthonormality_error();
            prop_assert!(defect < 1e-12, "defect {} at tick {}", defect, plant.tick());
        }
        prop_assert!(plant.state().rotation.determinant() > 0.0);
        prop_assert!(plant.state().is_finite());
    }
}

#[test]
fn identical_runs_are_bit_identical() {
    let run = || {
        let mut plant = asymmetric_plant(RigidBodyState::paper_initial());
        for k in 0..5_000u32 {
            let t = f64::from(k) * 1e-3;
            plant.step(&ActuatorInput::ideal(
                20.0 + t.sin(),
                Vector3::new(0.01 * t.cos(), -0.02, 0.005),
            ));
        }
        *plant.state()
    };
    assert_eq!(run(), run());
}

#[test]
fn initial_rotation_is_projected_and_validated() {
    let mut s = RigidBodyState::paper_initial();
    s.rotation[(0, 0)] += 1e-8;
    let plant = paper_plant(s);
    assert!(plant.state().orthonormality_error() < 1e-15);
    assert_relative_eq!(plant.state().rotation, s.rotation, epsilon = 1e-7);

    let mut bad = s;
    bad.rotation *= 1.1;
    let err = Plant::new(PlantParams::paper(), bad).unwrap_err();
    assert_eq!(err.field(), "initial.rotation");
    let mut reflection = RigidBodyState::at_rest(Vector3::zeros());
    reflection.rotation[(2, 2)] = -1.0;
    assert_eq!(
        Plant::new(PlantParams::paper(), reflection)
            .unwrap_err()
            .field(),
        "initial.rotation"
    );
    let mut nan = s;
    nan.velocity_mps.y = f64::NAN;
    assert_eq!(
        Plant::new(PlantParams::paper(), nan).unwrap_err().field(),
        "initial.velocity_mps"
    );
    let mut inf = s;
    inf.angular_rate_rps.x = f64::INFINITY;
    assert_eq!(
        Plant::new(PlantParams::paper(), inf).unwrap_err().field(),
        "initial.angular_rate_rps"
    );
    let mut far = s;
    far.position_m.x = f64::NAN;
    assert_eq!(
        Plant::new(PlantParams::paper(), far).unwrap_err().field(),
        "initial.position_m"
    );
}

fn ground_plant(z: f64, ground: f64) -> Plant {
    let params = PlantParams {
        ground_z_m: Some(ground),
        ..PlantParams::paper()
    };
    Plant::new(params, RigidBodyState::at_rest(Vector3::new(1.0, 2.0, z))).unwrap()
}

#[test]
fn ground_holds_lifts_off_and_lands() {
    let ground = 0.5;
    let mut plant = ground_plant(ground, ground);
    assert!(plant.ground_contact());
    let start = *plant.state();
    let v = plant.params().vehicle.clone();
    let weight = v.mass_kg * v.gravity_mps2;

    // Disarmed and below-weight thrust: held in place.
    for input in [
        ActuatorInput::disarmed(),
        ActuatorInput::ideal(0.9 * weight, Vector3::zeros()),
    ] {
        for _ in 0..500 {
            plant.step(&input);
            assert!(plant.ground_contact());
        }
        assert_eq!(plant.state().position_m, start.position_m);
        assert_eq!(plant.state().velocity_mps, Vector3::zeros());
    }

    // More thrust than weight: lifts off (up is -z).
    let lift = ActuatorInput::ideal(1.2 * weight, Vector3::zeros());
    for _ in 0..500 {
        plant.step(&lift);
    }
    assert!(!plant.ground_contact());
    assert!(plant.state().position_m.z < ground);
    assert!(plant.state().velocity_mps.z < 0.0);
    // Exact solution of the lift-off phase (constant upward acceleration from rest).
    let a = v.gravity_mps2 - 1.2 * weight / v.mass_kg;
    let t = 500.0 * step_s(&plant);
    assert_relative_eq!(
        plant.state().position_m.z,
        ground + 0.5 * a * t * t,
        epsilon = 1e-9
    );

    // Cut the motors: falls back and lands exactly on the ground, at rest.
    let mut landed_at = None;
    for k in 0..5_000 {
        plant.step(&ActuatorInput::disarmed());
        assert!(plant.state().position_m.z <= ground);
        if plant.ground_contact() && landed_at.is_none() {
            landed_at = Some(k);
        }
    }
    assert!(landed_at.is_some());
    assert_eq!(plant.state().position_m.z, ground);
    assert_eq!(plant.state().velocity_mps, Vector3::zeros());
}

#[test]
fn no_ground_means_no_contact() {
    let mut plant = paper_plant(RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 1e3)));
    for _ in 0..100 {
        plant.step(&ActuatorInput::disarmed());
    }
    assert!(!plant.ground_contact());
    assert!(plant.state().position_m.z > 1e3);
}

#[test]
fn starting_under_the_ground_is_rejected() {
    let params = PlantParams {
        ground_z_m: Some(0.0),
        ..PlantParams::paper()
    };
    let err = Plant::new(params, RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 0.1))).unwrap_err();
    assert_eq!(err.field(), "initial.position_m[2]");
}

#[test]
fn plant_validation_names_fields() {
    type Mutation = fn(&mut PlantParams);
    let cases: &[(Mutation, &str)] = &[
        (|p| p.step_hz = 0.0, "plant.step_hz"),
        (|p| p.step_hz = 3.0, "plant.step_hz"),
        (|p| p.step_hz = f64::NAN, "plant.step_hz"),
        (|p| p.vehicle.mass_kg = -2.0, "vehicle.mass_kg"),
        (
            |p| p.vehicle.inertia_kgm2[1] = 0.0,
            "vehicle.inertia_kgm2[1]",
        ),
        (
            |p| p.vehicle.inertia_kgm2 = [0.1, 0.1, 0.5],
            "vehicle.inertia_kgm2",
        ),
        (
            |p| p.vehicle.gravity_mps2 = f64::INFINITY,
            "vehicle.gravity_mps2",
        ),
        (|p| p.ground_z_m = Some(f64::NAN), "plant.ground_z_m"),
        (
            |p| {
                p.actuators = ActuatorModel::Rotors(RotorParams {
                    arm_length_m: 0.25,
                    torque_coeff_m: 0.016,
                    time_constant_s: -0.03,
                    rotor_min_thrust_n: 0.0,
                    rotor_max_thrust_n: 12.0,
                });
            },
            "rotors.time_constant_s",
        ),
    ];
    assert_eq!(PlantParams::paper().validate(), Ok(()));
    for (mutate, field) in cases {
        let mut p = PlantParams::paper();
        mutate(&mut p);
        let err = p.validate().unwrap_err();
        assert_eq!(err.field(), *field);
        let PlantError::Invalid { allowed, .. } = &err;
        assert!(!allowed.is_empty());
        assert!(err.to_string().contains(field), "{err}");
        let from_new = Plant::new(p, RigidBodyState::paper_initial()).unwrap_err();
        assert_eq!(from_new.to_string(), err.to_string());
    }
}

#[test]
fn params_round_trip_through_toml_and_json_and_reject_unknown_fields() {
    let rotors = PlantParams {
        actuators: ActuatorModel::Rotors(RotorParams {
            arm_length_m: 0.25,
            torque_coeff_m: 0.016,
            time_constant_s: 0.03,
            rotor_min_thrust_n: 0.2,
            rotor_max_thrust_n: 12.0,
        }),
        ground_z_m: Some(0.0),
        ..PlantParams::paper()
    };
    for p in [PlantParams::paper(), rotors] {
        let text = toml::to_string(&p).unwrap();
        assert_eq!(toml::from_str::<PlantParams>(&text).unwrap(), p, "{text}");
        let json = serde_json::to_string(&p).unwrap();
        assert_eq!(serde_json::from_str::<PlantParams>(&json).unwrap(), p);
    }
    let text = r#"
        step_hz = 500.0
        [vehicle]
        mass_kg = 2.5
        inertia_kgm2 = [0.13, 0.13, 0.16]
        gravity_mps2 = 9.81
        [actuators]
        model = "rotors"
        arm_length_m = 0.25
        torque_coeff_m = 0.016
        time_constant_s = 0.03
        rotor_min_thrust_n = 0.0
        rotor_max_thrust_n = 12.0
    "#;
    let p: PlantParams = toml::from_str(text).unwrap();
    assert_eq!(p.ground_z_m, None);
    assert!(matches!(p.actuators, ActuatorModel::Rotors(_)));
    let typo = text.replace("time_constant_s", "time_constant_ms");
    assert!(toml::from_str::<PlantParams>(&typo).is_err());
    let extra = text.replace("step_hz = 500.0", "step_hz = 500.0\nfoo = 1");
    assert!(toml::from_str::<PlantParams>(&extra).is_err());
    let ideal: PlantParams = toml::from_str(
        "step_hz = 1000.0\n[vehicle]\nmass_kg = 2.5\ninertia_kgm2 = [0.13, 0.13, 0.16]\ngravity_mps2 = 9.81\n[actuators]\nmodel = \"ideal\"\n",
    )
    .unwrap();
    assert_eq!(ideal, PlantParams::paper());
}

#[test]
fn state_helpers_follow_conventions() {
    let s = RigidBodyState::paper_initial();
    let (phi, theta, psi) = s.euler_zyx();
    assert_relative_eq!(phi, 5f64.to_radians(), epsilon = 1e-12);
    assert_relative_eq!(theta, (-8f64).to_radians(), epsilon = 1e-12);
    assert_relative_eq!(psi, 10f64.to_radians(), epsilon = 1e-12);
    // R = Rz(psi) Ry(theta) Rx(phi), body -> inertial.
    let expected = Rotation3::from_axis_angle(&Vector3::z_axis(), psi)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), theta)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), phi);
    assert_relative_eq!(s.rotation, *expected.matrix(), epsilon = 1e-14);
    let [w, x, y, z] = s.quaternion_wxyz();
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    assert!(w >= 0.0);
    assert_relative_eq!(
        *q.to_rotation_matrix().matrix(),
        s.rotation,
        epsilon = 1e-14
    );
}
