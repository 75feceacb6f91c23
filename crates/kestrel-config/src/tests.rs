//! Unit tests of parsing, defaults, validation and builders.

use super::*;
use approx::assert_relative_eq;

const BASE: &str = r#"
[vehicle]
mass_kg = 2.5
inertia_kgm2 = [0.13, 0.13, 0.16]
gravity_mps2 = 9.81

[position]
kx = 0.1
k1 = 0.41

[attitude]
epsilon = 0.3
l = 0.77
l1 = 0.75
l2 = 0.26

[plant]
step_hz = 1000.0
actuators = "ideal"

[guidance]
setpoint_m = [0.0, 0.0, 1.0]

[scenario]
duration_s = 30.0
initial_position_m = [4.0, -5.0, 2.5]
initial_velocity_mps = [0.7, -0.5, 2.0]
initial_euler_deg = [5.0, -8.0, 10.0]
"#;

const ROTORS: &str = r#"
[mixer]
arm_length_m = 0.25
torque_coeff_m = 0.016
rotor_min_thrust_n = 0.2
rotor_max_thrust_n = 12.0
"#;

fn base() -> StackConfig {
    parse(BASE, "base.toml").unwrap()
}

/// Replace `from` by `to` in BASE (which must contain `from`) and parse.
fn with(from: &str, to: &str) -> Result<StackConfig, ConfigError> {
    assert!(BASE.contains(from), "test bug: {from:?} not in BASE");
    parse(&BASE.replacen(from, to, 1), "bad.toml")
}

/// Append `extra` to BASE and parse.
fn plus(extra: &str) -> Result<StackConfig, ConfigError> {
    parse(&format!("{BASE}\n{extra}"), "bad.toml")
}

fn assert_field(r: Result<StackConfig, ConfigError>, field: &str) -> String {
    let e = r.expect_err("expected a config error");
    let msg = e.to_string();
    assert_eq!(e.field(), Some(field), "wrong field in: {msg}");
    assert!(msg.starts_with("bad.toml: "), "no origin prefix: {msg}");
    assert!(msg.contains(field), "message does not name {field}: {msg}");
    msg
}

#[test]
fn base_parses_with_documented_defaults() {
    let c = base();
    assert_eq!(c.imu_rate_hz(), 1000.0);
    assert_eq!(c.camera_rate_hz(), 1000.0);
    assert_eq!(c.imu.latency_ms, 0.0);
    assert_eq!(c.camera.dropout_probability, 0.0);
    assert_eq!(c.guidance.trigger, GuidanceTrigger::Pose);
    assert_eq!(c.guidance.yaw_deg, 0.0);
    assert_eq!(c.stack.timing, Timing::Lockstep);
    assert_eq!(c.stack.instance, "kestrel");
    assert_eq!(c.stack.wait_strategy, WaitStrategySetting::Event);
    assert_eq!(c.processes.io.rt_priority, None);
    assert!(!c.processes.attitude.mlockall);
    assert!(c.mixer.is_none());
    assert!(!c.attitude.omega_d_feedforward);
    assert_eq!(c.position.velocity_estimate, VelocityEstimateSetting::Alpha);
    assert_eq!(c.step_ns(), 1_000_000);
    assert_eq!(c.duration_ticks(), 30_000);
    assert_eq!(c.imu_period_ticks(), 1);
    assert_eq!(c.guidance_period_ticks(), 1);
}

#[test]
fn builders_carry_every_value() {
    let mut c = base();
    c.mixer = Some(MixerSection {
        arm_length_m: 0.25,
        torque_coeff_m: 0.016,
        rotor_min_thrust_n: 0.2,
        rotor_max_thrust_n: 12.0,
    });
    c.plant.actuators = ActuatorKind::Rotors;
    c.plant.motor_time_constant_s = Some(0.03);
    c.validate().unwrap();
    let p = c.position_params();
    assert_eq!(
        (p.kx, p.k1, p.mass_kg, p.gravity_mps2),
        (0.1, 0.41, 2.5, 9.81)
    );
    let a = c.attitude_params();
    assert_eq!((a.epsilon, a.l, a.l1, a.l2), (0.3, 0.77, 0.75, 0.26));
    assert_eq!(a.inertia_kgm2, [0.13, 0.13, 0.16]);
    match c.plant_params().actuators {
        kestrel_plant::ActuatorModel::Rotors(r) => {
            assert_eq!(r.time_constant_s, 0.03);
            assert_eq!(r.arm_length_m, 0.25);
            assert_eq!(r.rotor_max_thrust_n, 12.0);
        }
        other => panic!("expected rotors, got {other:?}"),
    }
    assert!(c.uses_rotors());
    let s = c.initial_state();
    assert_eq!(s.position_m, Vector3::new(4.0, -5.0, 2.5));
    assert_eq!(s.velocity_mps, Vector3::new(0.7, -0.5, 2.0));
    let (phi, theta, psi) = s.euler_zyx();
    assert_relative_eq!(phi.to_degrees(), 5.0, epsilon = 1e-9);
    assert_relative_eq!(theta.to_degrees(), -8.0, epsilon = 1e-9);
    assert_relative_eq!(psi.to_degrees(), 10.0, epsilon = 1e-9);
}

use nalgebra::Vector3;

#[test]
fn non_integer_rates_and_latencies_resolve_to_ticks() {
    let c = plus(
        "[imu]\nrate_hz = 166.66666666666666\n[camera]\nrate_hz = 14.285714285714286\nlatency_ms = 40.0\n",
    )
    .unwrap();
    assert_eq!(c.imu_period_ticks(), 6);
    assert_eq!(c.camera_period_ticks(), 70);
    assert_eq!(c.camera_latency_ticks(), 40);
    assert_eq!(c.guidance_period_ticks(), 70);
}

#[test]
fn unknown_key_is_reported_with_its_path_and_line() {
    let e = plus("[imu]\nrat_hz = 100.0\n").unwrap_err();
    let msg = e.to_string();
    assert_eq!(e.field(), Some("imu.rat_hz"), "{msg}");
    assert!(msg.starts_with("bad.toml: "), "{msg}");
    assert!(msg.contains("rat_hz") && msg.contains("line"), "{msg}");
}

#[test]
fn unknown_top_level_key_and_section() {
    let e = plus("[imuu]\nrate_hz = 100.0\n").unwrap_err();
    assert!(e.to_string().contains("imuu"), "{e}");
    let e = with("kx = 0.1", "kx = 0.1\nkz = 3.0").unwrap_err();
    assert_eq!(e.field(), Some("position.kz"), "{e}");
}

#[test]
fn wrong_type_is_reported_with_its_path() {
    let e = with("kx = 0.1", "kx = \"fast\"").unwrap_err();
    let msg = e.to_string();
    assert_eq!(e.field(), Some("position.kx"), "{msg}");
    assert!(msg.contains("line"), "{msg}");
}

#[test]
fn missing_required_gain_is_an_error() {
    let e = with("k1 = 0.41", "").unwrap_err();
    assert!(e.to_string().contains("k1"), "{e}");
}

#[test]
fn bad_values_name_their_field() {
    assert_field(with("kx = 0.1", "kx = -0.1"), "position.kx");
    assert_field(with("k1 = 0.41", "k1 = 0.0"), "position.k1");
    let m = assert_field(with("epsilon = 0.3", "epsilon = 1.5"), "attitude.epsilon");
    assert!(m.contains("0 < epsilon <= 1"), "{m}");
    assert_field(with("epsilon = 0.3", "epsilon = 0.0"), "attitude.epsilon");
    assert_field(with("l2 = 0.26", "l2 = -1.0"), "attitude.l2");
    assert_field(with("mass_kg = 2.5", "mass_kg = 0.0"), "vehicle.mass_kg");
    assert_field(
        with(
            "inertia_kgm2 = [0.13, 0.13, 0.16]",
            "inertia_kgm2 = [0.13, -0.13, 0.16]",
        ),
        "vehicle.inertia_kgm2",
    );
    assert_field(with("step_hz = 1000.0", "step_hz = 3.0"), "plant.step_hz");
    assert_field(
        with("duration_s = 30.0", "duration_s = -1.0"),
        "scenario.duration_s",
    );
    assert_field(
        with(
            "initial_euler_deg = [5.0, -8.0, 10.0]",
            "initial_euler_deg = [5.0, -90.0, 10.0]",
        ),
        "scenario.initial_euler_deg",
    );
}

#[test]
fn a_rate_that_does_not_divide_the_plant_rate_is_rejected() {
    let m = assert_field(plus("[imu]\nrate_hz = 300.0\n"), "imu.rate_hz");
    assert!(m.contains("divide plant.step_hz"), "{m}");
    assert_field(plus("[camera]\nrate_hz = 30.0\n"), "camera.rate_hz");
    assert_field(plus("[imu]\nrate_hz = 2000.0\n"), "imu.rate_hz");
    assert_field(plus("[imu]\nrate_hz = 0.0\n"), "imu.rate_hz");
}

#[test]
fn a_latency_that_is_not_a_whole_tick_is_rejected() {
    let m = assert_field(plus("[camera]\nlatency_ms = 2.5\n"), "camera.latency_ms");
    assert!(m.contains("whole number of plant ticks"), "{m}");
    assert_field(plus("[imu]\nlatency_ms = -1.0\n"), "imu.latency_ms");
}

#[test]
fn sensor_noise_and_dropout_ranges() {
    assert_field(
        plus("[camera]\ndropout_probability = 1.0\n"),
        "camera.dropout_probability",
    );
    assert_field(
        plus("[camera]\nposition_noise_std_m = -0.1\n"),
        "camera.position_noise_std_m",
    );
    assert_field(
        plus("[imu]\ngyro_noise_std_rps = -0.1\n"),
        "imu.gyro_noise_std_rps",
    );
}

#[test]
fn guidance_rate_rules() {
    // fixed_rate needs a rate
    assert_field(
        with("setpoint_m", "trigger = \"fixed_rate\"\nsetpoint_m"),
        "guidance.rate_hz",
    );
    // pose trigger must not have a rate (it would be silently unused)
    assert_field(
        with("setpoint_m", "rate_hz = 100.0\nsetpoint_m"),
        "guidance.rate_hz",
    );
    // guidance faster than the attitude loop
    assert_field(
        parse(
            &format!(
                "{}\n[imu]\nrate_hz = 100.0\n",
                BASE.replacen(
                    "setpoint_m",
                    "trigger = \"fixed_rate\"\nrate_hz = 500.0\nsetpoint_m",
                    1
                )
            ),
            "bad.toml",
        ),
        "guidance.rate_hz",
    );
    // camera (pose trigger) faster than the attitude loop
    assert_field(
        plus("[imu]\nrate_hz = 100.0\n[camera]\nrate_hz = 500.0\n"),
        "camera.rate_hz",
    );
    let ok = parse(
        &BASE.replacen(
            "setpoint_m",
            "trigger = \"fixed_rate\"\nrate_hz = 250.0\nsetpoint_m",
            1,
        ),
        "ok.toml",
    )
    .unwrap();
    assert_eq!(ok.guidance_period_ticks(), 4);
}

#[test]
fn rotors_need_mixer_and_time_constant() {
    assert_field(
        with("\"ideal\"", "\"rotors\"\nmotor_time_constant_s = 0.03"),
        "mixer",
    );
    assert_field(
        parse(
            &format!("{}{ROTORS}", BASE.replacen("\"ideal\"", "\"rotors\"", 1)),
            "bad.toml",
        ),
        "plant.motor_time_constant_s",
    );
    let ok = parse(
        &format!(
            "{}{ROTORS}",
            BASE.replacen("\"ideal\"", "\"rotors\"\nmotor_time_constant_s = 0.03", 1)
        ),
        "ok.toml",
    )
    .unwrap();
    assert!(ok.uses_rotors());
    // rotors too weak to hover
    assert_field(
        plus(&ROTORS.replace("12.0", "6.0")),
        "mixer.rotor_max_thrust_n",
    );
    assert_field(
        plus(&ROTORS.replace("0.2", "13.0")),
        "mixer.rotor_min_thrust_n",
    );
}

#[test]
fn thrust_and_tilt_limits() {
    assert_field(
        with("k1 = 0.41", "k1 = 0.41\nthrust_max_n = 20.0"),
        "position.thrust_max_n",
    );
    assert_field(
        with("k1 = 0.41", "k1 = 0.41\nthrust_min_n = 30.0"),
        "position.thrust_min_n",
    );
    assert_field(
        with("k1 = 0.41", "k1 = 0.41\nmax_tilt_deg = 95.0"),
        "position.max_tilt_deg",
    );
    let ok = with(
        "k1 = 0.41",
        "k1 = 0.41\nthrust_min_n = 5.0\nthrust_max_n = 40.0\nmax_tilt_deg = 30.0",
    )
    .unwrap();
    assert_eq!(ok.position_params().max_tilt_deg, Some(30.0));
}

#[test]
fn stack_and_process_sections() {
    let ok = plus(
        "[stack]\ntiming = \"realtime\"\ninstance = \"test-1\"\nwait_strategy = \"sleep_spin\"\nspin_us = 80\n\
         [processes.attitude]\nrt_priority = 80\ncpu = 1\nmlockall = true\n",
    )
    .unwrap();
    assert_eq!(ok.stack.timing, Timing::Realtime);
    assert_eq!(ok.stack.wait_strategy, WaitStrategySetting::SleepSpin);
    assert_eq!(ok.processes.attitude.rt_priority, Some(80));
    assert_eq!(ok.processes.attitude.cpu, Some(1));
    assert_field(
        plus("[processes.io]\nrt_priority = 120\n"),
        "processes.io.rt_priority",
    );
    assert_field(plus("[stack]\ninstance = \"a b\"\n"), "stack.instance");
    assert_eq!(ok.stack.cpu_dma_latency_us, None, "no request by default");
    let held = plus("[stack]\ncpu_dma_latency_us = 0\n").unwrap();
    assert_eq!(held.stack.cpu_dma_latency_us, Some(0));
    assert_field(
        plus("[stack]\ncpu_dma_latency_us = 2000000\n"),
        "stack.cpu_dma_latency_us",
    );
    let e = plus("[stack]\nwait_strategy = \"busy\"\n").unwrap_err();
    assert_eq!(e.field(), Some("stack.wait_strategy"), "{e}");
    assert!(e.to_string().contains("event"), "{e}");
}

#[test]
fn inertia_triangle_inequality_from_the_plant_crate() {
    assert_field(
        with(
            "inertia_kgm2 = [0.13, 0.13, 0.16]",
            "inertia_kgm2 = [0.01, 0.01, 0.16]",
        ),
        "vehicle.inertia_kgm2",
    );
}

#[test]
fn load_names_a_missing_file() {
    let e = load("/nonexistent/kestrel.toml").unwrap_err();
    assert!(matches!(e, ConfigError::Read { .. }));
    assert!(
        e.to_string().starts_with("/nonexistent/kestrel.toml: "),
        "{e}"
    );
}

#[test]
fn validate_can_be_rerun_after_edits() {
    let mut c = base();
    c.camera.rate_hz = Some(250.0);
    c.validate().unwrap();
    assert_eq!(c.camera_period_ticks(), 4);
    c.camera.rate_hz = Some(260.0);
    assert_eq!(c.validate().unwrap_err().field, "camera.rate_hz");
}

proptest::proptest! {
    /// Every divisor of the plant rate is accepted, with the right tick count.
    #[test]
    fn divisors_are_accepted(n in 1u64..200) {
        let step_hz = 1000.0;
        let rate = step_hz / n as f64;
        let t = period_ticks("imu.rate_hz", rate, step_hz).unwrap();
        proptest::prop_assert_eq!(t, n);
    }

    /// Whole-tick latencies are accepted; half ticks are not.
    #[test]
    fn whole_tick_latencies(n in 0u64..500) {
        proptest::prop_assert_eq!(latency_ticks("camera.latency_ms", n as f64, 1_000_000).unwrap(), n);
        proptest::prop_assert!(latency_ticks("camera.latency_ms", n as f64 + 0.5, 1_000_000).is_err());
    }
}

#[test]
fn key_path_ignores_comments_after_table_headers() {
    let text = BASE.replace("[position]", "[position]   # law (16)-(19) [see paper]");
    let e = parse(&text.replace("kx = 0.1", "kx = 0.1\nkz = 1.0"), "bad.toml").unwrap_err();
    assert_eq!(e.field(), Some("position.kz"), "{e}");
}

#[test]
fn certify_section_defaults_and_validation() {
    let c = base();
    assert_eq!(c.certify, CertifySection::default());
    let mg = c.vehicle.mass_kg * c.vehicle.gravity_mps2;
    assert_relative_eq!(c.certify_thrust_margin_n(), 0.1 * mg);
    let c = plus("[certify]\nthrust_margin_n = 3.0\nmax_attitude_error_deg = 45.0\n").unwrap();
    assert_eq!(c.certify.thrust_margin_n, Some(3.0));
    assert_eq!(c.certify_thrust_margin_n(), 3.0);
    assert_eq!(c.certify.max_attitude_error_deg, Some(45.0));
    assert_field(
        plus(&format!("[certify]\nthrust_margin_n = {}\n", mg + 1.0)),
        "certify.thrust_margin_n",
    );
    assert_field(
        plus("[certify]\nthrust_margin_n = 0.0\n"),
        "certify.thrust_margin_n",
    );
    assert_field(
        plus("[certify]\nmax_attitude_error_deg = 180.0\n"),
        "certify.max_attitude_error_deg",
    );
    assert_field(plus("[certify]\nbogus = 1.0\n"), "certify.bogus");
    // The box of initial states.
    assert!(!c.certify.has_box());
    let c = plus("[certify]\ninitial_position_error_m = [1.0, 1.0, 0.5]\ninitial_attitude_error_deg = 10.0\n")
        .unwrap();
    assert!(c.certify.has_box());
    assert_field(
        plus("[certify]\ninitial_position_error_m = [1.0, -1.0, 0.5]\n"),
        "certify.initial_position_error_m",
    );
    assert_field(
        plus("[certify]\ninitial_velocity_mps = [0.0, 0.0, -0.1]\n"),
        "certify.initial_velocity_mps",
    );
    assert_field(
        plus("[certify]\ninitial_attitude_error_deg = 180.0\n"),
        "certify.initial_attitude_error_deg",
    );
    assert_field(
        plus("[certify]\ninitial_angular_rate_rps = -1.0\n"),
        "certify.initial_angular_rate_rps",
    );
}

#[test]
fn a_missing_key_is_named_with_its_table() {
    let m = assert_field(with("mass_kg = 2.5", ""), "vehicle.mass_kg");
    assert!(m.contains("missing field"), "{m}");
    let e = parse(&BASE.replace("[vehicle]", "[vehicl]"), "bad.toml").unwrap_err();
    assert!(e.field().is_some_and(|f| f.starts_with("vehicl")), "{e}");
}

#[test]
fn duplicated_and_broken_lines_name_their_key() {
    let e = with("kx = 0.1", "kx = 0.1\nkx = 0.2").unwrap_err();
    assert_eq!(e.field(), Some("position.kx"), "{e}");
    assert!(e.to_string().contains("duplicate"), "{e}");
    let e = with("kx = 0.1", "kx 0.1").unwrap_err();
    assert_eq!(e.field(), Some("position.kx"), "{e}");
    assert!(e.to_string().contains("line"), "{e}");
}

#[test]
fn a_wrong_type_inside_an_array_names_the_array_key() {
    let e = with(
        "inertia_kgm2 = [0.13, 0.13, 0.16]",
        "inertia_kgm2 = [0.13, \"x\", 0.16]",
    )
    .unwrap_err();
    assert_eq!(e.field(), Some("vehicle.inertia_kgm2"), "{e}");
    let e = with("mass_kg = 2.5", "mass_kg = nan").unwrap_err();
    assert_eq!(e.field(), Some("vehicle.mass_kg"), "{e}");
    let e = plus("[imu]\nseed = -1\n").unwrap_err();
    assert_eq!(e.field(), Some("imu.seed"), "{e}");
}

/// The values issue 18 found accepted (and flown to a NaN state, or failing only at
/// run time) are refused, each naming its config key.
#[test]
fn implausible_values_are_refused_naming_the_key() {
    let rotors = |from: &str, to: &str| {
        let text = format!(
            "{}{}",
            BASE.replacen("\"ideal\"", "\"rotors\"\nmotor_time_constant_s = 0.03", 1),
            ROTORS.replacen(from, to, 1)
        );
        parse(&text, "bad.toml")
    };
    for (from, to, field) in [
        (
            "torque_coeff_m = 0.016",
            "torque_coeff_m = 1e300",
            "mixer.torque_coeff_m",
        ),
        (
            "torque_coeff_m = 0.016",
            "torque_coeff_m = 1e-300",
            "mixer.torque_coeff_m",
        ),
        (
            "arm_length_m = 0.25",
            "arm_length_m = 1e300",
            "mixer.arm_length_m",
        ),
        (
            "arm_length_m = 0.25",
            "arm_length_m = 1e-300",
            "mixer.arm_length_m",
        ),
        (
            "arm_length_m = 0.25",
            "arm_length_m = 16.0",
            "mixer.arm_length_m",
        ),
        (
            "rotor_max_thrust_n = 12.0",
            "rotor_max_thrust_n = 1e300",
            "mixer.rotor_max_thrust_n",
        ),
        (
            "rotor_max_thrust_n = 12.0",
            "rotor_max_thrust_n = 200.0",
            "mixer.rotor_max_thrust_n",
        ),
    ] {
        assert_field(rotors(from, to), field);
    }
    assert_field(
        parse(
            &format!(
                "{}{ROTORS}",
                BASE.replacen("\"ideal\"", "\"rotors\"\nmotor_time_constant_s = 1e-300", 1)
            ),
            "bad.toml",
        ),
        "plant.motor_time_constant_s",
    );
    for (extra, field) in [
        (
            "[imu]\nattitude_noise_std_rad = 1e300\n",
            "imu.attitude_noise_std_rad",
        ),
        (
            "[imu]\ngyro_noise_std_rps = 1e300\n",
            "imu.gyro_noise_std_rps",
        ),
        (
            "[imu]\ngyro_bias_rps = [0.0, 1e300, 0.0]\n",
            "imu.gyro_bias_rps",
        ),
        ("[imu]\nlatency_ms = 1000.0\n", "imu.latency_ms"),
        (
            "[camera]\nposition_noise_std_m = 1e300\n",
            "camera.position_noise_std_m",
        ),
        (
            "[failsafe]\nsetpoint_timeout_ms = 1e300\n",
            "failsafe.setpoint_timeout_ms",
        ),
        (
            "[failsafe]\nimu_timeout_ms = 1e300\n",
            "failsafe.imu_timeout_ms",
        ),
        (
            "[failsafe]\ncommand_timeout_ms = 1e300\n",
            "failsafe.command_timeout_ms",
        ),
        (
            "[failsafe]\nvision_timeout_ms = 1e300\n",
            "failsafe.vision_timeout_ms",
        ),
        (
            "[failsafe]\nvision_hold_ms = 1e300\n",
            "failsafe.vision_hold_ms",
        ),
        ("[pose_gate]\nmax_jump_m = 1e-300\n", "pose_gate.max_jump_m"),
        (
            "[pose_gate]\nmax_jump_m = 0.04\n[camera]\nposition_noise_std_m = 0.005\n",
            "pose_gate.max_jump_m",
        ),
        ("[pose_gate]\nmax_age_ms = 1e300\n", "pose_gate.max_age_ms"),
        (
            "[pose_gate]\nbounds_max_m = [1e300, 1000.0, 1000.0]\n",
            "pose_gate.bounds_max_m",
        ),
        (
            "[geofence]\nmin_m = [-1e300, -100.0, -100.0]\n",
            "geofence.min_m",
        ),
        ("[stack]\narm_timeout_s = 1e-300\n", "stack.arm_timeout_s"),
        ("[processes.io]\ncpu = 100000\n", "processes.io.cpu"),
    ] {
        assert_field(plus(extra), field);
    }
    for (from, to, field) in [
        (
            "initial_euler_deg = [5.0, -8.0, 10.0]",
            "initial_euler_deg = [5.0, -8.0, 10.0]\ninitial_angular_rate_rps = [1e300, 0.0, 0.0]",
            "scenario.initial_angular_rate_rps",
        ),
        (
            "initial_velocity_mps = [0.7, -0.5, 2.0]",
            "initial_velocity_mps = [1e300, -0.5, 2.0]",
            "scenario.initial_velocity_mps",
        ),
        (
            "initial_euler_deg = [5.0, -8.0, 10.0]",
            "initial_euler_deg = [500.0, -8.0, 10.0]",
            "scenario.initial_euler_deg",
        ),
        (
            "initial_position_m = [4.0, -5.0, 2.5]",
            "initial_position_m = [4.0, -5.0, 1e300]",
            "scenario.initial_position_m",
        ),
        (
            "duration_s = 30.0",
            "duration_s = 1e300",
            "scenario.duration_s",
        ),
        (
            "duration_s = 30.0",
            "duration_s = 1e-300",
            "scenario.duration_s",
        ),
        ("epsilon = 0.3", "epsilon = 1e-300", "attitude.epsilon"),
        ("l2 = 0.26", "l2 = 1e300", "attitude.l2"),
        ("kx = 0.1", "kx = 1e300", "position.kx"),
        ("mass_kg = 2.5", "mass_kg = 1e-300", "vehicle.mass_kg"),
        ("mass_kg = 2.5", "mass_kg = 1e300", "vehicle.mass_kg"),
        (
            "gravity_mps2 = 9.81",
            "gravity_mps2 = 1e300",
            "vehicle.gravity_mps2",
        ),
        (
            "inertia_kgm2 = [0.13, 0.13, 0.16]",
            "inertia_kgm2 = [1e300, 1e300, 1e300]",
            "vehicle.inertia_kgm2",
        ),
        ("step_hz = 1000.0", "step_hz = 1e9", "plant.step_hz"),
        (
            "setpoint_m = [0.0, 0.0, 1.0]",
            "setpoint_m = [0.0, 0.0, 1e300]",
            "guidance.setpoint_m",
        ),
        (
            "k1 = 0.41",
            "k1 = 0.41\nthrust_max_n = 1e300",
            "position.thrust_max_n",
        ),
    ] {
        assert_field(with(from, to), field);
    }
}

#[test]
fn ground_above_the_start_is_refused_naming_the_ground_key() {
    // e3 down: the start z = 2.5 m lies below a ground at z = 1 m.
    let m = assert_field(
        with(
            "actuators = \"ideal\"",
            "actuators = \"ideal\"\nground_z_m = 1.0",
        ),
        "plant.ground_z_m",
    );
    assert!(m.contains("scenario.initial_position_m[2]"), "{m}");
    assert!(
        !m.contains("initial.position_m"),
        "internal name leaked: {m}"
    );
    with(
        "actuators = \"ideal\"",
        "actuators = \"ideal\"\nground_z_m = 2.5",
    )
    .unwrap();
}

/// The config layer adds the key path only: a single-parameter bound is the library
/// struct's, quoted verbatim.
#[test]
fn single_parameter_bounds_come_from_the_library_structs() {
    let m = assert_field(with("l = 0.77", "l = 1000.0"), "attitude.l");
    assert!(m.contains(kestrel_control::attitude::GAIN.allowed), "{m}");
    let m = assert_field(with("mass_kg = 2.5", "mass_kg = 0.001"), "vehicle.mass_kg");
    assert!(m.contains(kestrel_plant::vehicle::MASS_KG.allowed), "{m}");
    let m = assert_field(
        plus(
            &ROTORS
                .to_string()
                .replace("arm_length_m = 0.25", "arm_length_m = 3.0"),
        ),
        "mixer.arm_length_m",
    );
    assert!(
        m.contains(kestrel_control::mixer::ARM_LENGTH_M.allowed),
        "{m}"
    );
    let m = assert_field(plus("[camera]\nlatency_ms = 2000.0\n"), "camera.latency_ms");
    assert!(m.contains(kestrel_plant::camera::LATENCY_MS.allowed), "{m}");
}
