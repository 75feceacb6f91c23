//! `[failsafe]`, `[geofence]`, `[pose_gate]`: defaults, cross-field checks,
//! and property tests of config parsing (random mutations never panic and
//! errors name a field).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_config::{ConfigError, SafeOutput, StackConfig, parse};
use proptest::prelude::*;

const BASE: &str = r#"
[vehicle]
mass_kg = 2.5
inertia_kgm2 = [0.13, 0.13, 0.16]
gravity_mps2 = 9.81

[position]
kx = 0.1
k1 = 0.41
thrust_min_n = 2.0
thrust_max_n = 44.0
max_tilt_deg = 30.0

[attitude]
epsilon = 0.3
l = 0.77
l1 = 0.75
l2 = 0.26

[mixer]
arm_length_m = 0.25
torque_coeff_m = 0.016
rotor_min_thrust_n = 0.2
rotor_max_thrust_n = 12.0

[plant]
step_hz = 1000.0
actuators = "rotors"
motor_time_constant_s = 0.02
ground_z_m = 0.0

[imu]
rate_hz = 500.0
latency_ms = 1.0

[camera]
rate_hz = 31.25
latency_ms = 30.0
position_noise_std_m = 0.005

[guidance]
trigger = "pose"
setpoint_m = [0.0, 0.0, -1.0]
yaw_deg = 0.0

[scenario]
duration_s = 10.0
initial_position_m = [1.0, -1.0, -0.5]

[failsafe]
setpoint_timeout_ms = 500.0
imu_timeout_ms = 50.0
command_timeout_ms = 50.0
vision_timeout_ms = 250.0
vision_hold_ms = 1000.0
descent_rate_mps = 0.5
descent_thrust_ratio = 0.9
disarm_on_ground = true
safe_output = "off"
idle_thrust_n = 0.0

[geofence]
min_m = [-20.0, -20.0, -30.0]
max_m = [20.0, 20.0, 0.0]

[pose_gate]
max_jump_m = 2.0
max_age_ms = 250.0
max_future_ms = 5.0
bounds_min_m = [-100.0, -100.0, -100.0]
bounds_max_m = [100.0, 100.0, 1.0]
"#;

fn with(from: &str, to: &str) -> Result<StackConfig, ConfigError> {
    assert!(BASE.contains(from), "test bug: {from:?}");
    parse(&BASE.replacen(from, to, 1), "bad.toml")
}

fn field_of(r: Result<StackConfig, ConfigError>) -> String {
    let e = r.expect_err("expected an error");
    let msg = e.to_string();
    let f = e.field().unwrap_or_default().to_string();
    assert!(msg.contains(&f), "{msg}");
    f
}

#[test]
fn sections_parse_and_defaults_are_sane() {
    let c = parse(BASE, "ok.toml").unwrap();
    assert_eq!(c.failsafe.safe_output, SafeOutput::Off);
    assert_eq!(c.setpoint_timeout_ns(), 500_000_000);
    // Without the sections: the documented defaults.
    let start = BASE.find("[failsafe]").unwrap();
    let c = parse(&BASE[..start], "ok.toml").unwrap();
    let f = &c.failsafe;
    assert_eq!(
        (
            f.setpoint_timeout_ms,
            f.imu_timeout_ms,
            f.command_timeout_ms,
            f.vision_timeout_ms
        ),
        (500.0, 50.0, 50.0, 250.0)
    );
    assert_eq!(
        (f.vision_hold_ms, f.descent_rate_mps, f.descent_thrust_ratio),
        (1000.0, 0.5, 0.9)
    );
    assert!(f.disarm_on_ground);
    assert_eq!(c.geofence.min_m, [-100.0; 3]);
    assert_eq!(c.pose_gate.max_jump_m, 2.0);
    assert_eq!(c.vision_hold_ns(), 1_000_000_000);
}

#[test]
fn cross_field_checks_name_the_field() {
    let cases = [
        (
            "setpoint_timeout_ms = 500.0",
            "setpoint_timeout_ms = 30.0",
            "failsafe.setpoint_timeout_ms",
        ),
        (
            "imu_timeout_ms = 50.0",
            "imu_timeout_ms = 2.5",
            "failsafe.imu_timeout_ms",
        ),
        (
            "command_timeout_ms = 50.0",
            "command_timeout_ms = 2.0",
            "failsafe.command_timeout_ms",
        ),
        (
            "vision_timeout_ms = 250.0",
            "vision_timeout_ms = 32.0",
            "failsafe.vision_timeout_ms",
        ),
        (
            "vision_hold_ms = 1000.0",
            "vision_hold_ms = -1.0",
            "failsafe.vision_hold_ms",
        ),
        (
            "descent_rate_mps = 0.5",
            "descent_rate_mps = 0.0",
            "failsafe.descent_rate_mps",
        ),
        (
            "descent_thrust_ratio = 0.9",
            "descent_thrust_ratio = 1.0",
            "failsafe.descent_thrust_ratio",
        ),
        (
            "idle_thrust_n = 0.0",
            "idle_thrust_n = 30.0",
            "failsafe.idle_thrust_n",
        ),
        (
            "safe_output = \"off\"",
            "safe_output = \"idle\"",
            "failsafe.idle_thrust_n",
        ),
        (
            "safe_output = \"off\"",
            "safe_output = \"spin\"",
            "failsafe.safe_output",
        ),
        (
            "min_m = [-20.0, -20.0, -30.0]",
            "min_m = [-20.0, 20.0, -30.0]",
            "geofence.min_m",
        ),
        (
            "setpoint_m = [0.0, 0.0, -1.0]",
            "setpoint_m = [0.0, 0.0, -31.0]",
            "guidance.setpoint_m",
        ),
        (
            "max_jump_m = 2.0",
            "max_jump_m = 0.0",
            "pose_gate.max_jump_m",
        ),
        (
            "max_age_ms = 250.0",
            "max_age_ms = 30.0",
            "pose_gate.max_age_ms",
        ),
        (
            "max_future_ms = 5.0",
            "max_future_ms = -5.0",
            "pose_gate.max_future_ms",
        ),
        (
            "bounds_max_m = [100.0, 100.0, 1.0]",
            "bounds_max_m = [100.0, 100.0, -1.0]",
            "scenario.initial_position_m",
        ),
        (
            "bounds_min_m = [-100.0, -100.0, -100.0]",
            "bounds_min_m = [-100.0, -100.0, nan]",
            "pose_gate.bounds_min_m",
        ),
        (
            "disarm_on_ground = true",
            "disarm_on_ground = true\nbogus_ms = 1.0",
            "failsafe.bogus_ms",
        ),
        (
            // The vision-lost hold must start before attitude's landing failsafe.
            "vision_timeout_ms = 250.0",
            "vision_timeout_ms = 495.0",
            "failsafe.vision_timeout_ms",
        ),
    ];
    for (from, to, field) in cases {
        assert_eq!(field_of(with(from, to)), field, "{to}");
    }
    // The idle output is accepted when consistent with the rotors' minimum.
    let ok = BASE
        .replacen("safe_output = \"off\"", "safe_output = \"idle\"", 1)
        .replacen("idle_thrust_n = 0.0", "idle_thrust_n = 2.0", 1);
    let c = parse(&ok, "ok.toml").unwrap();
    assert_eq!(c.failsafe.safe_output, SafeOutput::Idle);
}

/// The value lines of BASE (`key = value`), for mutations.
fn value_lines() -> Vec<usize> {
    BASE.lines()
        .enumerate()
        .filter(|(_, l)| l.contains(" = "))
        .map(|(i, _)| i)
        .collect()
}

fn any_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:?}")),
        (-1e4..1e4f64).prop_map(|v| format!("{v:?}")),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        Just("\"idle\"".to_string()),
        Just("true".to_string()),
        Just("[1.0, 2.0]".to_string()),
        proptest::array::uniform3(-1e3..1e3f64)
            .prop_map(|a| format!("[{:?}, {:?}, {:?}]", a[0], a[1], a[2])),
        "[a-z =\\[\\]\"]{0,8}",
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// Replacing values (or deleting lines) of a valid config never panics;
    /// the result is either valid or an error naming a field (dotted key
    /// or section) that the message contains.
    #[test]
    fn mutated_configs_are_ok_or_name_a_field(
        muts in proptest::collection::vec((0usize..1000, any_value(), any::<bool>()), 1..4)
    ) {
        let lines_idx = value_lines();
        let mut lines: Vec<String> = BASE.lines().map(str::to_string).collect();
        for (i, v, delete) in muts {
            let li = lines_idx[i % lines_idx.len()];
            let key = lines[li].split(" = ").next().unwrap_or("").to_string();
            if key.is_empty() {
                continue; // already deleted
            }
            lines[li] = if delete { String::new() } else { format!("{key} = {v}") };
        }
        let text = lines.join("\n");
        match parse(&text, "mutated.toml") {
            Ok(c) => prop_assert!(c.validate().is_ok()),
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.starts_with("mutated.toml: "), "{}", msg);
                let f = e.field();
                prop_assert!(f.is_some_and(|f| !f.is_empty() && msg.contains(f)), "no field in: {}", msg);
            }
        }
    }
}
