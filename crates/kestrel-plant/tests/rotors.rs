//! Rotor actuator model: first-order lag, limits, disarm, allocation inside the plant.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use approx::assert_relative_eq;
use kestrel_plant::{
    ActuatorInput, ActuatorModel, Plant, PlantParams, RigidBodyState, RotorParams,
};
use nalgebra::Vector3;

fn rotor_params() -> RotorParams {
    RotorParams {
        arm_length_m: 0.25,
        torque_coeff_m: 0.016,
        time_constant_s: 0.03,
        rotor_min_thrust_n: 0.0,
        rotor_max_thrust_n: 12.0,
    }
}

fn rotor_plant(r: RotorParams) -> Plant {
    let params = PlantParams {
        actuators: ActuatorModel::Rotors(r),
        ..PlantParams::paper()
    };
    Plant::new(params, RigidBodyState::at_rest(Vector3::zeros())).unwrap()
}

#[test]
fn motor_lag_step_response_is_one_minus_exp() {
    let r = rotor_params();
    let tau = r.time_constant_s;
    let mut plant = rotor_plant(r.clone());
    let h = plant.step_ns() as f64 * 1e-9;
    let command = [5.0, 4.0, 3.0, 2.0];
    for k in 1..=200u32 {
        plant.step(&ActuatorInput::rotors(command));
        let t = f64::from(k) * h;
        let applied = plant.applied();
        for (&f, &c) in applied.rotor_thrust_n.iter().zip(command.iter()) {
            let expected = c * (1.0 - (-t / tau).exp());
            assert_relative_eq!(f, expected, max_relative = 1e-11);
        }
        let (thrust, torque) = r.wrench(&applied.rotor_thrust_n);
        assert_eq!(applied.thrust_n, thrust);
        assert_eq!(applied.torque_nm, torque);
    }
    // After one time constant: 63.2 % of the step.
    let k_tau = (tau / h).round() as usize;
    let mut fresh = rotor_plant(r);
    for _ in 0..k_tau {
        fresh.step(&ActuatorInput::rotors(command));
    }
    assert_relative_eq!(
        fresh.applied().rotor_thrust_n[0] / command[0],
        1.0 - (-1.0f64).exp(),
        max_relative = 1e-9
    );
}

#[test]
fn commands_are_clamped_to_the_rotor_limits() {
    let mut r = rotor_params();
    r.rotor_min_thrust_n = 0.5;
    let mut plant = rotor_plant(r.clone());
    let command = [100.0, -5.0, f64::NAN, 6.0];
    for _ in 0..2_000 {
        plant.step(&ActuatorInput::rotors(command));
        for f in plant.applied().rotor_thrust_n {
            assert!((0.0..=r.rotor_max_thrust_n).contains(&f), "{f}");
        }
    }
    let f = plant.applied().rotor_thrust_n;
    // 2 s = 66 time constants: converged to the clamped commands.
    assert_relative_eq!(f[0], r.rotor_max_thrust_n, max_relative = 1e-12);
    assert_relative_eq!(f[1], r.rotor_min_thrust_n, max_relative = 1e-12);
    assert_relative_eq!(f[2], r.rotor_min_thrust_n, max_relative = 1e-12);
    assert_relative_eq!(f[3], 6.0, max_relative = 1e-12);
}

#[test]
fn disarm_stops_rotors_and_zeroes_the_wrench() {
    let mut plant = rotor_plant(rotor_params());
    for _ in 0..100 {
        plant.step(&ActuatorInput::rotors([3.0; 4]));
    }
    assert!(plant.applied().thrust_n > 0.0);
    let mut cmd = ActuatorInput::rotors([3.0; 4]);
    cmd.armed = false;
    plant.step(&cmd);
    let a = plant.applied();
    assert_eq!(a.thrust_n, 0.0);
    assert_eq!(a.torque_nm, Vector3::zeros());
    assert_eq!(a.rotor_thrust_n, [0.0; 4]);
    // Re-arming starts from rest again.
    plant.step(&ActuatorInput::rotors([3.0; 4]));
    let first = plant.applied().rotor_thrust_n[0];
    let h = plant.step_ns() as f64 * 1e-9;
    assert_relative_eq!(
        first,
        3.0 * (1.0 - (-h / 0.03f64).exp()),
        max_relative = 1e-12
    );
}

#[test]
fn ideal_model_applies_thrust_and_torque_directly_and_disarm_zeroes_them() {
    let mut plant = Plant::new(PlantParams::paper(), RigidBodyState::paper_initial()).unwrap();
    let cmd = ActuatorInput::ideal(24.0, Vector3::new(0.1, -0.2, 0.3));
    plant.step(&cmd);
    assert_eq!(plant.applied().thrust_n, 24.0);
    assert_eq!(plant.applied().torque_nm, cmd.torque_nm);
    plant.step(&ActuatorInput::ideal(-3.0, Vector3::zeros()));
    assert_eq!(plant.applied().thrust_n, 0.0);
    let mut off = cmd;
    off.armed = false;
    plant.step(&off);
    assert_eq!(plant.applied().thrust_n, 0.0);
    assert_eq!(plant.applied().torque_nm, Vector3::zeros());
    assert!(plant.set_rotor_thrust_n([1.0; 4]).is_err());
}

#[test]
fn spun_up_rotors_hover_in_place() {
    let r = rotor_params();
    let mut plant = rotor_plant(r.clone());
    let v = plant.params().vehicle.clone();
    let hover = r.rotor_thrusts_for(v.mass_kg * v.gravity_mps2, &Vector3::zeros());
    plant.set_rotor_thrust_n(hover).unwrap();
    for _ in 0..1_000 {
        plant.step(&ActuatorInput::rotors(hover));
    }
    assert!(
        plant.state().position_m.norm() < 1e-9,
        "{}",
        plant.state().position_m
    );
    assert!(plant.state().angular_rate_rps.norm() < 1e-12);
    assert!(plant.set_rotor_thrust_n([13.0, 0.0, 0.0, 0.0]).is_err());
    assert_eq!(
        plant
            .set_rotor_thrust_n([-1.0, 0.0, 0.0, 0.0])
            .unwrap_err()
            .field(),
        "plant.rotor_thrust_n"
    );
}

#[test]
fn differential_thrust_yaws_the_documented_way() {
    // More thrust on CCW rotors 1 and 2 => positive yaw torque (nose right, +z body down).
    let r = rotor_params();
    let mut plant = rotor_plant(r.clone());
    let v = plant.params().vehicle.clone();
    let f = r.rotor_thrusts_for(v.mass_kg * v.gravity_mps2, &Vector3::new(0.0, 0.0, 0.05));
    assert!(f[0] > f[2] && f[1] > f[3]);
    plant.set_rotor_thrust_n(f).unwrap();
    for _ in 0..500 {
        plant.step(&ActuatorInput::rotors(f));
    }
    let s = plant.state();
    let t = 0.5;
    let inertia = v.inertia_kgm2[2];
    assert_relative_eq!(
        s.angular_rate_rps.z,
        0.05 / inertia * t,
        max_relative = 1e-9
    );
    let (_, _, psi) = s.euler_zyx();
    assert!(psi > 0.0);
}
