//! Every parameter struct rejects each bad field, naming it; serde layout.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_control::ParamError;
use kestrel_control::attitude::{AttitudeController, AttitudeParams};
use kestrel_control::mixer::{MixerParams, QuadXMixer};
use kestrel_control::position::{PositionController, PositionParams, VelocityEstimate};

fn assert_rejects(r: Result<(), ParamError>, field: &str) {
    let e = r.expect_err(field);
    assert_eq!(e.field(), field);
    let msg = e.to_string();
    assert!(msg.starts_with(&format!("{field} = ")), "{msg}");
}

const BAD: [f64; 4] = [0.0, -1.0, f64::NAN, f64::INFINITY];

#[test]
fn epsilon_message_format() {
    let p = AttitudeParams {
        epsilon: 1.5,
        ..AttitudeParams::paper_simulation()
    };
    assert_eq!(
        p.validate().unwrap_err().to_string(),
        "attitude.epsilon = 1.5: must satisfy 0 < epsilon <= 1"
    );
    assert!(AttitudeController::new(p).is_err());
}

#[test]
fn attitude_params() {
    let ok = AttitudeParams::paper_simulation();
    ok.validate().unwrap();
    AttitudeParams { epsilon: 1.0, ..ok }.validate().unwrap();
    for v in BAD {
        assert_rejects(
            AttitudeParams { epsilon: v, ..ok }.validate(),
            "attitude.epsilon",
        );
        assert_rejects(AttitudeParams { l: v, ..ok }.validate(), "attitude.l");
        assert_rejects(AttitudeParams { l1: v, ..ok }.validate(), "attitude.l1");
        assert_rejects(AttitudeParams { l2: v, ..ok }.validate(), "attitude.l2");
        for i in 0..3 {
            let mut j = ok.inertia_kgm2;
            j[i] = v;
            assert_rejects(
                AttitudeParams {
                    inertia_kgm2: j,
                    ..ok
                }
                .validate(),
                "vehicle.inertia_kgm2",
            );
        }
    }
}

#[test]
fn position_params() {
    let ok = PositionParams::paper_simulation();
    ok.validate().unwrap();
    for v in BAD {
        assert_rejects(
            PositionParams { mass_kg: v, ..ok }.validate(),
            "vehicle.mass_kg",
        );
        assert_rejects(
            PositionParams {
                gravity_mps2: v,
                ..ok
            }
            .validate(),
            "vehicle.gravity_mps2",
        );
        assert_rejects(PositionParams { kx: v, ..ok }.validate(), "position.kx");
        assert_rejects(PositionParams { k1: v, ..ok }.validate(), "position.k1");
        assert_rejects(
            PositionParams {
                thrust_max_n: Some(v),
                ..ok
            }
            .validate(),
            "position.thrust_max_n",
        );
        assert_rejects(
            PositionParams {
                max_tilt_deg: Some(v),
                ..ok
            }
            .validate(),
            "position.max_tilt_deg",
        );
    }
    for v in [-1.0, f64::NAN, f64::INFINITY] {
        assert_rejects(
            PositionParams {
                thrust_min_n: Some(v),
                ..ok
            }
            .validate(),
            "position.thrust_min_n",
        );
    }
    PositionParams {
        thrust_min_n: Some(0.0),
        ..ok
    }
    .validate()
    .unwrap();
    assert_rejects(
        PositionParams {
            max_tilt_deg: Some(90.0),
            ..ok
        }
        .validate(),
        "position.max_tilt_deg",
    );
    PositionParams {
        max_tilt_deg: Some(89.0),
        ..ok
    }
    .validate()
    .unwrap();
    // cross check
    assert_rejects(
        PositionParams {
            thrust_min_n: Some(30.0),
            thrust_max_n: Some(30.0),
            ..ok
        }
        .validate(),
        "position.thrust_max_n",
    );
    PositionParams {
        thrust_min_n: Some(5.0),
        thrust_max_n: Some(30.0),
        ..ok
    }
    .validate()
    .unwrap();
    assert!(PositionController::new(PositionParams { kx: -0.1, ..ok }).is_err());
}

#[test]
fn mixer_params() {
    let ok = MixerParams {
        arm_length_m: 0.25,
        torque_coeff_m: 0.016,
        rotor_min_thrust_n: 0.0,
        rotor_max_thrust_n: 10.0,
    };
    ok.validate().unwrap();
    for v in BAD {
        assert_rejects(
            MixerParams {
                arm_length_m: v,
                ..ok
            }
            .validate(),
            "mixer.arm_length_m",
        );
        assert_rejects(
            MixerParams {
                torque_coeff_m: v,
                ..ok
            }
            .validate(),
            "mixer.torque_coeff_m",
        );
        assert_rejects(
            MixerParams {
                rotor_max_thrust_n: v,
                ..ok
            }
            .validate(),
            "mixer.rotor_max_thrust_n",
        );
    }
    for v in [-1.0, f64::NAN, f64::INFINITY] {
        assert_rejects(
            MixerParams {
                rotor_min_thrust_n: v,
                ..ok
            }
            .validate(),
            "mixer.rotor_min_thrust_n",
        );
    }
    assert_rejects(
        MixerParams {
            rotor_min_thrust_n: 10.0,
            ..ok
        }
        .validate(),
        "mixer.rotor_max_thrust_n",
    );
    assert!(
        QuadXMixer::new(MixerParams {
            arm_length_m: 0.0,
            ..ok
        })
        .is_err()
    );
}

#[test]
fn serde_layout() {
    let p: PositionParams = serde_json::from_str(
        r#"{"mass_kg": 2.5, "gravity_mps2": 9.81, "kx": 0.1, "k1": 0.41, "velocity_estimate": "finite_difference"}"#,
    )
    .unwrap();
    assert_eq!(p.velocity_estimate, VelocityEstimate::FiniteDifference);
    assert_eq!(p.thrust_min_n, None);
    let p: PositionParams =
        serde_json::from_str(r#"{"mass_kg": 2.5, "gravity_mps2": 9.81, "kx": 0.1, "k1": 0.41}"#)
            .unwrap();
    assert_eq!(p.velocity_estimate, VelocityEstimate::Alpha);
    assert!(
        serde_json::from_str::<PositionParams>(
            r#"{"mass_kg": 2.5, "gravity_mps2": 9.81, "kx": 0.1, "k1": 0.41, "kv": 1}"#
        )
        .is_err()
    );
    let a = AttitudeParams::paper_simulation();
    let back: AttitudeParams = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
    assert_eq!(a, back);
    assert_eq!(
        serde_json::to_string(&VelocityEstimate::Alpha).unwrap(),
        "\"alpha\""
    );
    assert!(serde_json::from_str::<MixerParams>(
        r#"{"arm_length_m": 0.2, "torque_coeff_m": 0.01, "rotor_min_thrust_n": 0, "rotor_max_thrust_n": 5, "x": 1}"#
    )
    .is_err());
}
