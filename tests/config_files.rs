//! Every *.toml in config/ parses and validates (the directory is scanned,
//! not a fixed list).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

#[test]
fn every_config_file_parses_and_validates() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let cfg = kestrel_config::load(&path).unwrap_or_else(|e| panic!("{e}"));
        // The builders produce parameters the library crates accept.
        kestrel_control::position::PositionController::new(cfg.position_params()).unwrap();
        kestrel_control::attitude::AttitudeController::new(cfg.attitude_params()).unwrap();
        kestrel_plant::Plant::new(cfg.plant_params(), cfg.initial_state()).unwrap();
        assert!(
            cfg.step_ns() > 0 && cfg.duration_ticks() > 0,
            "{}",
            path.display()
        );
        checked.push(path.file_name().unwrap().to_string_lossy().into_owned());
    }
    checked.sort();
    eprintln!("validated {checked:?}");
    for required in ["paper.toml", "sitl.toml", "x4flyer.toml"] {
        assert!(checked.iter().any(|c| c == required), "{required} missing");
    }
}

#[test]
fn the_paper_config_is_section_7() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config");
    let c = kestrel_config::load(dir.join("paper.toml")).unwrap();
    let p = c.position_params();
    assert_eq!(
        (p.kx, p.k1, p.mass_kg, p.gravity_mps2),
        (0.1, 0.41, 2.5, 9.81)
    );
    let a = c.attitude_params();
    assert_eq!((a.l, a.l1, a.l2, a.epsilon), (0.77, 0.75, 0.26, 0.3));
    assert_eq!(a.inertia_kgm2, [0.13, 0.13, 0.16]);
    assert_eq!(c.guidance.setpoint_m, [0.0, 0.0, 1.0]);
    assert_eq!(c.scenario.initial_position_m, [4.0, -5.0, 2.5]);
    assert_eq!(c.scenario.initial_velocity_mps, [0.7, -0.5, 2.0]);
    assert_eq!(c.scenario.initial_euler_deg, [5.0, -8.0, 10.0]);
    assert_eq!(c.scenario.duration_s, 30.0);
    assert!(!c.uses_rotors());
    assert_eq!(
        (
            c.imu_period_ticks(),
            c.camera_period_ticks(),
            c.guidance_period_ticks()
        ),
        (1, 1, 1)
    );
    assert_eq!((c.imu_latency_ticks(), c.camera_latency_ticks()), (0, 0));
}
