//! The paper's Section 7 scenario flown with a raw IMU (config/sitl_raw.toml: gyro,
//! accelerometer and magnetometer with MEMS-like noise, bias and bias walk) and the attitude
//! estimator in the attitude node, against the same scenario with the ideal IMU.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{ActuatorCommand, PlantTruth, imu_fields};
use kestrel_config::StackConfig;
use kestrel_control::so3;
use kestrel_nodes::failsafe::TimedEvent;
use kestrel_nodes::sim::{self, SimObserver, TickEvents};
use kestrel_nodes::{AttitudeNode, GuidanceNode, IoBackend, IoSim, PoseSource, VisionSim};
use kestrel_plant::ImuOutput;
use std::path::PathBuf;

fn config(name: &str) -> StackConfig {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name);
    kestrel_config::load(path).unwrap()
}

/// sitl_raw.toml with the ideal IMU instead (everything else identical).
fn ideal_twin(raw: &StackConfig) -> StackConfig {
    let mut c = raw.clone();
    c.imu = kestrel_config::ImuSection {
        rate_hz: raw.imu.rate_hz,
        ..kestrel_config::ImuSection::default()
    };
    c.estimator = None;
    c.validate().unwrap();
    c
}

fn angle_deg(q: &[f64; 4], truth: &[f64; 4]) -> f64 {
    let r = so3::rotation_from_quaternion_wxyz(q);
    let rt = so3::rotation_from_quaternion_wxyz(truth);
    so3::rotation_angle(&(r.transpose() * rt)).to_degrees()
}

/// Truth vs the attitude each command was computed from, per attitude update.
#[derive(Default)]
struct EstimationError {
    t_s: Vec<f64>,
    err_deg: Vec<f64>,
    xi_at: Vec<(f64, f64)>,
    raw_samples: u64,
    events: Vec<String>,
    chi_d: [f64; 3],
}

impl SimObserver for EstimationError {
    fn on_tick(&mut self, e: &TickEvents<'_>) {
        let t = e.truth.header.stamp_ns as f64 * 1e-9;
        if let (Some(c), Some(imu)) = (e.command, e.imu) {
            assert_eq!(c.armed, 1);
            assert!(c.thrust_n.is_finite() && c.torque_nm.iter().all(|v| v.is_finite()));
            self.raw_samples += u64::from(imu.fields_updated == imu_fields::RAW_IMU);
            // The command answers the sample of this tick (zero latency): the truth of this
            // tick is the attitude the estimate should match.
            self.t_s.push(t);
            self.err_deg
                .push(angle_deg(&c.attitude_wxyz, &e.truth.quaternion_wxyz));
        }
        let p = e.truth.position_m;
        let d = self.chi_d;
        let xi = ((p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2) + (p[2] - d[2]).powi(2)).sqrt();
        self.xi_at.push((t, xi));
    }
    fn on_event(&mut self, e: &TimedEvent) {
        self.events.push(format!("{e:?}"));
    }
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn xi_at(samples: &[(f64, f64)], t: f64) -> f64 {
    samples
        .iter()
        .find(|(ts, _)| (*ts - t).abs() < 1e-9)
        .map(|s| s.1)
        .unwrap()
}

fn flight_report(cfg: &StackConfig, label: &str) -> (f64, f64, f64, f64) {
    let mut obs = EstimationError {
        chi_d: cfg.guidance.setpoint_m,
        ..EstimationError::default()
    };
    let result = sim::run(cfg, &mut obs).unwrap();
    assert!(obs.events.is_empty(), "{:?}", obs.events);
    assert_eq!(obs.raw_samples, result.imu_samples);
    assert_eq!(result.imu_samples, 30_000);
    let xi30 = xi_at(&obs.xi_at, 30.0);
    let settled: Vec<f64> = obs
        .t_s
        .iter()
        .zip(&obs.err_deg)
        .filter(|(t, _)| **t >= 20.0)
        .map(|(_, e)| *e)
        .collect();
    let max = obs.err_deg.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "{label}: |xi| at 5/10/20/30 s = {:.4} / {:.4} / {:.4} / {:.5} m; \
         attitude estimation error over 0-30 s: rms {:.3} deg, max {:.3} deg; \
         over 20-30 s: rms {:.3} deg",
        xi_at(&obs.xi_at, 5.0),
        xi_at(&obs.xi_at, 10.0),
        xi_at(&obs.xi_at, 20.0),
        xi30,
        rms(&obs.err_deg),
        max,
        rms(&settled),
    );
    (xi30, rms(&obs.err_deg), max, rms(&settled))
}

/// Closed loop, raw channels without noise or bias: the paper scenario with the raw IMU and
/// the estimator converges below 1 cm by 30 s. What is left is the estimator's own error:
/// airborne, the drag-free body's accelerometer sees its thrust (−(T/m) e3), not gravity, so
/// during the approach its (low-weight) term pulls R̂ towards level.
#[test]
fn paper_scenario_with_noise_free_raw_imu_converges_below_1_cm() {
    let mut cfg = config("sitl_raw.toml");
    let i = &mut cfg.imu;
    i.gyro_noise_std_rps = 0.0;
    i.gyro_bias_rps = [0.0; 3];
    i.gyro_bias_walk_rps_per_sqrt_s = 0.0;
    i.accel_noise_std_mps2 = 0.0;
    i.accel_bias_mps2 = [0.0; 3];
    i.accel_bias_walk_mps2_per_sqrt_s = 0.0;
    i.mag_noise_std_gauss = 0.0;
    cfg.validate().unwrap();
    let (xi30, _, max, _) = flight_report(&cfg, "noise-free raw IMU, paper flight");
    assert!(xi30 < 0.01, "|xi(30 s)| = {xi30} m");
    assert!(max < 1.0, "max estimation error {max} deg");
}

/// Closed loop with config/sitl_raw.toml as shipped (MEMS-like noise, bias walk, accelerometer
/// bias, a 0.03°/s residual gyro bias): the flight converges, but NOT below 1 cm by 30 s. The
/// paper's position gains are soft (kx = 0.1 /s²): a steady tilt-estimation error δ needs a
/// position offset ≈ g δ / kx (≈ 1.7 m per degree) to be balanced, so 1 cm needs δ < 0.006°,
/// below what MEMS noise and biases allow. Asserted: |ξ(30 s)| < 0.1 m, estimation error
/// rms < 0.5° and max < 1° over the flight.
#[test]
fn paper_scenario_with_mems_raw_imu_converges_to_centimetres() {
    let cfg = config("sitl_raw.toml");
    assert_eq!(cfg.imu.output, ImuOutput::Raw);
    let (xi30, rms_all, max, _) = flight_report(&cfg, "sitl_raw.toml (MEMS raw IMU), paper flight");
    assert!(xi30 < 0.1, "|xi(30 s)| = {xi30} m");
    assert!(rms_all < 0.5, "rms estimation error {rms_all} deg");
    assert!(max < 1.0, "max estimation error {max} deg");
}

/// One flight through the nodes with the scheduler's tick order (the order of
/// `kestrel_nodes::sim::run`), optionally replacing each IMU sample's attitude and rate with
/// `substitute[i]` (the i-th sample). Returns the truth of every tick and every command.
fn fly(
    cfg: &StackConfig,
    substitute: Option<&[([f64; 4], [f64; 3])]>,
) -> (Vec<PlantTruth>, Vec<ActuatorCommand>) {
    let mut io = IoSim::new(cfg.plant_params(), cfg.initial_state(), cfg.imu_params()).unwrap();
    let mut vision = VisionSim::new(cfg.camera_params(), cfg.plant.step_hz).unwrap();
    let mut guidance = GuidanceNode::from_config(cfg).unwrap();
    let mut attitude = AttitudeNode::from_config(cfg).unwrap();
    let period = cfg.guidance_period_ticks().max(1);
    let mut truths = Vec::new();
    let mut commands = Vec::new();
    for k in 0..cfg.duration_ticks() {
        let (truth, imu) = io.sense();
        let t = truth.header.stamp_ns;
        let pose = vision.on_truth(&truth);
        let mut setpoint = pose.and_then(|p| guidance.on_pose_at(&p, t));
        if setpoint.is_none() && k % period == 0 {
            setpoint = guidance.check_vision(t);
        }
        attitude.on_ground_contact(truth.ground_contact != 0);
        if let Some(sp) = &setpoint {
            attitude.on_setpoint(sp);
        }
        let command = imu.map(|mut s| {
            if let Some(sub) = substitute {
                let (q, w) = sub[commands.len()];
                s.quaternion_wxyz = q;
                s.angular_rate_rps = w;
            }
            attitude.on_imu(&s)
        });
        truths.push(truth);
        if let Some(c) = command {
            io.apply(&c);
            commands.push(c);
        }
        io.step();
    }
    truths.push(io.sense().0);
    (truths, commands)
}

/// The raw-IMU flight and the ideal-IMU flight of the paper scenario differ **only** by the
/// estimation error: flying the ideal-IMU stack with each IMU sample's attitude and rate
/// replaced by the estimate (R̂, Ω̂) the raw flight's law used reproduces the raw flight
/// bit for bit (every tick's true state, every command's thrust and torque) — nothing else
/// (timing, failsafes, setpoints) differs. Without the substitution the two flights do differ
/// (by the amount printed). The harness itself is checked against `sim::run` (same final
/// state, bit for bit, for both configurations).
#[test]
fn raw_and_ideal_flights_differ_only_by_the_estimation_error() {
    let raw_cfg = config("sitl_raw.toml");
    let ideal_cfg = ideal_twin(&raw_cfg);
    let (raw_truth, raw_cmds) = fly(&raw_cfg, None);
    let (ideal_truth, _) = fly(&ideal_cfg, None);
    for (cfg, truth) in [(&raw_cfg, &raw_truth), (&ideal_cfg, &ideal_truth)] {
        let r = sim::run(cfg, &mut sim::NoObserver).unwrap();
        assert_eq!(r.final_truth, *truth.last().unwrap(), "harness != sim::run");
    }
    let estimates: Vec<([f64; 4], [f64; 3])> = raw_cmds
        .iter()
        .map(|c| (c.attitude_wxyz, c.angular_rate_rps))
        .collect();
    let (replayed_truth, replayed_cmds) = fly(&ideal_cfg, Some(&estimates));
    assert_eq!(replayed_truth, raw_truth);
    for (a, b) in replayed_cmds.iter().zip(&raw_cmds) {
        assert_eq!((a.thrust_n, a.torque_nm), (b.thrust_n, b.torque_nm));
    }
    let max_dpos = raw_truth
        .iter()
        .zip(&ideal_truth)
        .map(|(a, b)| {
            (0..3)
                .map(|i| (a.position_m[i] - b.position_m[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    let end = |t: &[PlantTruth]| t.last().unwrap().position_m;
    let d_end = (0..3)
        .map(|i| (end(&raw_truth)[i] - end(&ideal_truth)[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    eprintln!(
        "raw vs ideal IMU: max position difference {max_dpos:.4} m over the flight, {d_end:.5} m at 30 s"
    );
    assert!(max_dpos > 0.0, "the estimation error must show");
    // The ideal twin is the paper's own flight: same trajectory as config/paper.toml.
    let paper = sim::run(&config("paper.toml"), &mut sim::NoObserver).unwrap();
    assert_eq!(paper.final_truth, *ideal_truth.last().unwrap());
}

fn raw_sample(t_ns: u64, seq: u64, f: [f64; 3]) -> kestrel_bus::msg::ImuSample {
    kestrel_bus::msg::ImuSample {
        header: kestrel_bus::msg::Header {
            stamp_ns: t_ns,
            seq,
            ..Default::default()
        },
        publish_ns: t_ns,
        angular_rate_rps: [0.0; 3],
        specific_force_mps2: f,
        magnetic_field_gauss: [0.21, 0.0, 0.43],
        fields_updated: imu_fields::RAW_IMU,
        ..Default::default()
    }
}

/// Node level: a node without an estimator rejects a raw sample (no attitude field); a node
/// with one estimates from the first sample on (before any setpoint: the command is STARTING
/// but carries R̂), aligns at rest, and rejects a non-finite accelerometer reading.
#[test]
fn attitude_node_uses_raw_samples_only_with_an_estimator() {
    let raw_cfg = config("sitl_raw.toml");
    let ideal = AttitudeNode::from_config(&ideal_twin(&raw_cfg)).unwrap();
    let mut ideal = ideal;
    ideal.on_imu(&raw_sample(0, 1, [0.0, 0.0, -9.81]));
    assert_eq!(ideal.counters().rejected_imu, 1);
    assert!(ideal.estimate().is_none());

    let mut cfg = raw_cfg.clone();
    cfg.estimator.as_mut().unwrap().initial_alignment =
        kestrel_config::InitialAlignment::FirstSample;
    let mut node = AttitudeNode::from_config(&cfg).unwrap();
    // level at rest, 90° yaw: the field seen in the body points along −y
    let yawed = raw_sample(0, 1, [0.0, 0.0, -9.81]);
    let yawed = kestrel_bus::msg::ImuSample {
        magnetic_field_gauss: [0.0, -0.21, 0.43],
        ..yawed
    };
    let cmd = node.on_imu(&yawed);
    assert_eq!(cmd.mode, kestrel_bus::msg::mode::STARTING);
    assert_eq!(node.counters().rejected_imu, 0);
    let q = node.estimate().unwrap().quaternion_wxyz;
    assert_eq!(cmd.attitude_wxyz, q);
    let truth = so3::quaternion_wxyz_from_rotation(&so3::rotation_from_euler_zyx(
        0.0,
        0.0,
        std::f64::consts::FRAC_PI_2,
    ));
    assert!(angle_deg(&q, &truth) < 1e-6, "{q:?}");
    node.on_imu(&raw_sample(1_000_000, 2, [f64::NAN, 0.0, -9.81]));
    assert_eq!(node.counters().rejected_imu, 1);
    assert_eq!(node.estimate().unwrap().quaternion_wxyz, q);
}

/// The mocap attitude (`[camera] attitude_noise_std_deg` → poses with `has_attitude`, used by
/// the estimator with `estimator.attitude_weight`): the config/sitl_raw.toml flight (MEMS raw
/// IMU) once without it and once with the camera also measuring the attitude (0.5° white noise
/// per axis, the camera's 30 ms latency, weight 1). The pose attitude is an unbiased measurement
/// of the tilt, which the thrusting accelerometer is not, so the steady estimation error
/// (20–30 s) must shrink (measured 0.125° → 0.038°). |ξ(30 s)| does not shrink with it
/// (3.6 cm → 3.9 cm, asserted only < 0.1 m): at 30 s the soft position law (kx = 0.1 /s²) has
/// not finished settling, so the estimate is not what limits it.
#[test]
fn a_mocap_attitude_lowers_the_estimation_error_of_the_mems_flight() {
    let base = config("sitl_raw.toml");
    let (xi_a, _, _, settled_a) = flight_report(&base, "sitl_raw.toml without pose attitude");
    let mut cfg = base.clone();
    cfg.camera.attitude_noise_std_deg = Some(0.5);
    cfg.estimator.as_mut().unwrap().attitude_weight = 1.0;
    cfg.validate().unwrap();
    let (xi_b, rms_b, max_b, settled_b) = flight_report(&cfg, "sitl_raw.toml with pose attitude");
    assert!(
        settled_b < 0.5 * settled_a,
        "steady estimation error {settled_b} deg with the pose attitude vs {settled_a} deg without"
    );
    assert!(xi_b < 0.1, "|xi(30 s)| {xi_b} m with vs {xi_a} m without");
    assert!(
        rms_b < 0.5 && max_b < 1.0,
        "rms {rms_b} deg, max {max_b} deg"
    );
}
