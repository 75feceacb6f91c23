//! The Linux hardware io backend ([`kestrel_nodes::LinuxIo`], `[io] backend = "linux"`)
//! against an emulated sysfs/devfs tree in a temp dir ([`kestrel_hw::emulated`]: binary
//! IIO scans in the advertised layout, PWM attributes that refuse what the kernel refuses).
//!
//! The closed loop: the in-process driver ([`kestrel_nodes::driver::Graph`]) runs the four
//! nodes with io over `LinuxIo`; the harness plays the world behind the fake devices. After
//! io's act step of tick k it reads the PWM `duty_cycle`/`enable` files, decodes each pulse
//! into a rotor thrust through the configured curve (the harness's own inverse), steps a
//! Kestrel plant with them, samples the raw IMU model at tick k + 1 and appends the scan to
//! `dev/iio:device0` (sensor axes, 16-bit/12-bit quantisation, big- and little-endian
//! elements, a shifted element, the s64 timestamp). The backend only ever sees the files.
//! Guidance gets poses from the harness plant (the simulated camera fed with the harness's
//! truth), as a MAVLink/mocap source would give them on a real flight.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{ActuatorCommand, PlantTruth, PoseSample};
use kestrel_config::StackConfig;
use kestrel_hw::emulated::{ChannelSpec, EmulatedSysfs, EmulatedTree, IioFrameWriter};
use kestrel_nodes::driver::Graph;
use kestrel_nodes::failsafe::{FailsafeEvent, TimedEvent};
use kestrel_nodes::graph::Node;
use kestrel_nodes::sim::{self, SimObserver, TickEvents};
use kestrel_nodes::tasks::{AttitudeTask, GuidanceTask, IoTask, VisionTask};
use kestrel_nodes::{
    AttitudeNode, BackendFaultKind, GuidanceNode, IoBackend, LinuxIo, PoseSource, VisionSim,
    has_ground_truth,
};
use kestrel_plant::{ActuatorInput, ImuModel, Plant, specific_force_mps2};
use nalgebra::Vector3;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;

/// Motor i (mixer order) is wired to (chip, channel) — deliberately not the identity.
const WIRING: [(u32, u32); 4] = [(0, 2), (0, 0), (1, 1), (0, 1)];
/// Sensor → body: body x = sensor y, body y = sensor x, body z = −sensor z.
const AXES: &str = r#"["+y", "+x", "-z"]"#;
const GYRO_SCALE: f64 = 0.001064724; // rad/s per LSB (±2000 °/s, 16 bit)
const ACCEL_SCALE: f64 = 0.004788403; // m/s² per LSB (±16 g, 16 bit)
const MAGN_SCALE: f64 = 0.0015; // gauss per LSB (12 bit)

/// A temp dir for the emulated tree: on tmpfs (/dev/shm) when there is one, as sysfs is
/// memory-backed too (a disk-backed /tmp makes the 30 000-tick flight's file traffic slow).
fn tree_dir() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("kestrel-linuxio-")
        .tempdir_in("/dev/shm")
        .or_else(|_| tempfile::tempdir())
        .unwrap()
}

fn repo_config(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name)
}

/// The inv_mpu6050 channel set plus a magnetometer on the same device (12 bits,
/// little-endian, shifted by 4), timestamp last.
fn channels() -> Vec<ChannelSpec> {
    let mut v = kestrel_hw::emulated::mpu6050_channels();
    v.retain(|c| c.name != "timestamp");
    for (i, a) in ["magn_x", "magn_y", "magn_z"].iter().enumerate() {
        v.push(ChannelSpec::new(a, 7 + i as u32, "le:s12/16>>4"));
    }
    v.push(ChannelSpec::new("timestamp", 10, "le:s64/64>>0"));
    v
}

fn build_tree(root: &Path) -> EmulatedTree {
    let t = EmulatedTree::new(root).unwrap();
    t.add_iio_device(
        0,
        "icm20948",
        &channels(),
        &[
            ("anglvel", &GYRO_SCALE.to_string()),
            ("accel", &ACCEL_SCALE.to_string()),
            ("magn", &MAGN_SCALE.to_string()),
            ("temp", "2.941176"),
        ],
    )
    .unwrap();
    t.add_pwm_chip(0, 4).unwrap();
    t.add_pwm_chip(1, 2).unwrap();
    t
}

fn linux_tables(root: &Path, arm_delay_ms: f64) -> String {
    let motors: String = WIRING
        .iter()
        .map(|(c, ch)| format!("[[io.linux.pwm.motors]]\nchip = {c}\nchannel = {ch}\n"))
        .collect();
    format!(
        r#"
[io]
backend = "linux"

[io.linux]
device_root = "{}"

[io.linux.imu]
device = "iio:device0"
expect_name = "icm20948"
buffer_length = 64
axes = {AXES}
magnetometer = true
gap_timeout_ms = 20.0

[io.linux.pwm]
protocol = "pwm"
rate_hz = 400.0
min_us = 1000.0
idle_us = 1100.0
max_us = 2000.0
arm_delay_ms = {arm_delay_ms}
thrust_curve = [[0.0, 1100.0], [3.0, 1400.0], [6.0, 1600.0], [12.0, 2000.0]]
{motors}"#,
        root.display()
    )
}

/// config/sitl_raw.toml (the paper scenario with the MEMS raw IMU and the estimator) on
/// rotors with a 20 ms motor lag, realtime timing, MAVLink poses, and the linux backend on
/// the emulated tree at `root`.
fn linux_config(root: &Path, arm_delay_ms: f64) -> StackConfig {
    let text = std::fs::read_to_string(repo_config("sitl_raw.toml")).unwrap();
    let text = text
        .replace(
            "actuators = \"ideal\"",
            "actuators = \"rotors\"\nmotor_time_constant_s = 0.02",
        )
        .replace("timing = \"lockstep\"", "timing = \"realtime\"")
        + "\n[mixer]\narm_length_m = 0.25\ntorque_coeff_m = 0.016\nrotor_min_thrust_n = 0.2\nrotor_max_thrust_n = 12.0\n"
        + "\n[vision]\nsource = \"mavlink\"\n"
        + &linux_tables(root, arm_delay_ms);
    kestrel_config::parse(&text, "linux_io test").unwrap()
}

/// The same scenario on the simulated io backend (the twin the hardware run is compared with).
fn sim_twin(cfg: &StackConfig) -> StackConfig {
    let mut c = cfg.clone();
    c.io = kestrel_config::IoSection::default();
    c.vision = kestrel_config::VisionSection::default();
    c.stack.timing = kestrel_config::Timing::Lockstep;
    c.validate().unwrap();
    c
}

/// Inverse of the thrust curve (the harness's own): pulse µs → thrust N.
fn pulse_to_thrust(curve: &[[f64; 2]], pulse_us: f64) -> f64 {
    let first = curve[0];
    if pulse_us <= first[1] {
        return first[0];
    }
    for w in curve.windows(2) {
        let ([t0, u0], [t1, u1]) = (w[0], w[1]);
        if pulse_us <= u1 {
            return t0 + (pulse_us - u0) * (t1 - t0) / (u1 - u0);
        }
    }
    curve[curve.len() - 1][0]
}

/// The world behind the fake devices.
struct World {
    tree: EmulatedTree,
    writer: Option<IioFrameWriter>,
    plant: Plant,
    imu: ImuModel,
    curve: Vec<[f64; 2]>,
    idle_us: f64,
    /// Stop delivering scans from this plant tick on (the IMU "stops").
    imu_stops_at: Option<u64>,
    /// Per tick: pulses read back from the PWM files, µs.
    pulses_us: Vec<[f64; 4]>,
}

impl World {
    fn new(cfg: &StackConfig, tree: EmulatedTree) -> Self {
        let linux = cfg.io.linux.as_ref().unwrap();
        Self {
            tree,
            writer: None,
            plant: Plant::new(cfg.plant_params(), cfg.initial_state()).unwrap(),
            imu: ImuModel::new(cfg.imu_params(), cfg.plant.step_hz).unwrap(),
            curve: linux.pwm.thrust_curve.clone(),
            idle_us: linux.pwm.idle_us,
            imu_stops_at: None,
            pulses_us: Vec::new(),
        }
    }

    /// What the ESCs see: per motor (mixer order) the pulse, µs, 0 when disabled.
    fn read_pulses(&self) -> [f64; 4] {
        let mut out = [0.0; 4];
        for (o, (chip, ch)) in out.iter_mut().zip(WIRING) {
            let period: u64 = self.tree.pwm_attr(chip, ch, "period").parse().unwrap();
            let duty: u64 = self.tree.pwm_attr(chip, ch, "duty_cycle").parse().unwrap();
            assert!(duty <= period, "the kernel never lets duty exceed period");
            *o = if self.tree.pwm_attr(chip, ch, "enable") == "1" {
                duty as f64 / 1000.0
            } else {
                0.0
            };
        }
        out
    }

    /// Sample the raw IMU at the plant's current tick and append the scan (sensor axes).
    fn emit_scan(&mut self) {
        let tick = self.plant.tick();
        if self.imu_stops_at.is_some_and(|s| tick >= s) {
            return;
        }
        let f = specific_force_mps2(&self.plant);
        let Some(r) = self.imu.sample_raw(tick, self.plant.state(), &f) else {
            return;
        };
        // body = (sensor y, sensor x, −sensor z)  ⇒  sensor = (body y, body x, −body z)
        let to_sensor = |b: &Vector3<f64>| [b[1], b[0], -b[2]];
        let mut v = BTreeMap::new();
        for (name, s) in [
            ("anglvel", to_sensor(&r.angular_rate_rps)),
            ("accel", to_sensor(&r.specific_force_mps2)),
            ("magn", to_sensor(&r.magnetic_field_gauss)),
        ] {
            for (axis, x) in ["x", "y", "z"].iter().zip(s) {
                v.insert(format!("{name}_{axis}"), x);
            }
        }
        v.insert("timestamp".into(), r.stamp_ns as f64);
        let w = self.writer.as_ref().unwrap();
        w.push(&[w.encode(&v)]).unwrap();
    }

    /// After io acted: decode the PWM outputs, step the plant one tick, emit the next scan.
    fn advance(&mut self) {
        let pulses = self.read_pulses();
        self.pulses_us.push(pulses);
        // An ESC below its idle pulse holds the motor stopped (throttle zero).
        let armed = pulses.iter().all(|p| *p >= self.idle_us - 0.5);
        let mut rotor = [0.0; 4];
        for (t, p) in rotor.iter_mut().zip(pulses) {
            *t = pulse_to_thrust(&self.curve, p);
        }
        self.plant.step(&ActuatorInput {
            thrust_n: 0.0,
            torque_nm: Vector3::zeros(),
            rotor_thrust_n: rotor,
            armed,
        });
        self.emit_scan();
    }

    fn truth(&self) -> PlantTruth {
        let s = self.plant.state();
        let v = |x: &Vector3<f64>| [x[0], x[1], x[2]];
        PlantTruth {
            header: kestrel_bus::msg::Header {
                stamp_ns: self.plant.time_ns(),
                seq: self.plant.tick() + 1,
                ..Default::default()
            },
            position_m: v(&s.position_m),
            velocity_mps: v(&s.velocity_mps),
            quaternion_wxyz: s.quaternion_wxyz(),
            angular_rate_rps: v(&s.angular_rate_rps),
            ..Default::default()
        }
    }
}

/// io's backend in the harness: `LinuxIo`, with the world advanced after every act step.
struct Harnessed {
    io: LinuxIo,
    world: Rc<RefCell<World>>,
}

impl IoBackend for Harnessed {
    fn sense(&mut self) -> (PlantTruth, Option<kestrel_bus::msg::ImuSample>) {
        self.io.sense()
    }
    fn apply(&mut self, cmd: &ActuatorCommand) {
        self.io.apply(cmd);
    }
    fn step(&mut self) {
        self.io.step();
        self.world.borrow_mut().advance();
    }
    fn tick(&self) -> u64 {
        self.io.tick()
    }
    fn time_ns(&self) -> u64 {
        self.io.time_ns()
    }
    fn fault(&mut self) -> Option<kestrel_nodes::BackendFault> {
        self.io.fault()
    }
}

/// Poses of the harness plant through the simulated camera (the backend's own truth has
/// no position: hardware has no ground truth).
struct WorldPoses {
    world: Rc<RefCell<World>>,
    camera: VisionSim,
}

impl PoseSource for WorldPoses {
    fn on_truth(&mut self, truth: &PlantTruth) -> Option<PoseSample> {
        assert!(!has_ground_truth(truth), "the linux backend has no truth");
        let w = self.world.borrow();
        assert_eq!(w.plant.time_ns(), truth.header.stamp_ns);
        self.camera.on_truth(&w.truth())
    }
}

#[derive(Default)]
struct Track {
    xi: Vec<(u64, f64)>,
    events: Vec<TimedEvent>,
    commands: u64,
    world: Option<Rc<RefCell<World>>>,
    chi_d: [f64; 3],
}

impl Track {
    fn xi_at(&self, t_ns: u64) -> f64 {
        let i = self.xi.binary_search_by_key(&t_ns, |(t, _)| *t).unwrap();
        self.xi[i].1
    }
}

impl SimObserver for Track {
    fn on_tick(&mut self, e: &TickEvents<'_>) {
        let p = match &self.world {
            Some(w) => w.borrow().plant.state().position_m,
            None => {
                let p = e.truth.position_m;
                Vector3::new(p[0], p[1], p[2])
            }
        };
        let d = self.chi_d;
        let xi = ((p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2) + (p[2] - d[2]).powi(2)).sqrt();
        self.xi.push((e.truth.header.stamp_ns, xi));
        if let Some(c) = e.command {
            self.commands += 1;
            assert!(c.rotor_thrust_n.iter().all(|t| t.is_finite()));
        }
    }
    fn on_event(&mut self, e: &TimedEvent) {
        self.events.push(*e);
    }
}

struct Flight {
    track: Track,
    world: Rc<RefCell<World>>,
    io_fatal: bool,
    counters: kestrel_nodes::linux::LinuxIoCounters,
}

/// Fly `cfg` (linux backend on the tree at its device_root) for `ticks` ticks in process.
fn fly_linux(
    cfg: &StackConfig,
    tree: EmulatedTree,
    ticks: u64,
    imu_stops_at: Option<u64>,
) -> Flight {
    let step_ns = cfg.step_ns();
    let sysfs = EmulatedSysfs::new();
    let mut io = LinuxIo::open(cfg.io.linux.as_ref().unwrap(), step_ns, sysfs).unwrap();
    // The emulated device stamps scans in plant time: the epoch is 0.
    io.set_epoch_ns(0);
    let world = Rc::new(RefCell::new(World::new(cfg, tree)));
    {
        let mut w = world.borrow_mut();
        w.writer = Some(IioFrameWriter::new(&w.tree, 0).unwrap());
        w.imu_stops_at = imu_stops_at;
        w.emit_scan(); // the scan of tick 0
    }
    let mut io_task = IoTask::new(
        Harnessed {
            io,
            world: world.clone(),
        },
        cfg,
    );
    let mut vision = VisionTask::new(
        WorldPoses {
            world: world.clone(),
            camera: VisionSim::new(cfg.camera_params(), cfg.plant.step_hz).unwrap(),
        },
        step_ns,
    );
    let mut guidance = GuidanceTask::new(GuidanceNode::from_config(cfg).unwrap(), cfg);
    let mut attitude = AttitudeTask::new(AttitudeNode::from_config(cfg).unwrap(), cfg);
    let mut track = Track {
        world: Some(world.clone()),
        chi_d: cfg.guidance.setpoint_m,
        ..Track::default()
    };
    {
        let mut g = Graph::new(&mut io_task, &mut vision, &mut guidance, &mut attitude).unwrap();
        g.run(ticks, step_ns, &mut track).unwrap();
    }
    let io_fatal = io_task.fatal();
    let counters = io_task.backend().io.counters();
    drop(io_task);
    Flight {
        track,
        world,
        io_fatal,
        counters,
    }
}

fn safe_everywhere(tree: &EmulatedTree) -> bool {
    WIRING
        .iter()
        .all(|(c, ch)| tree.pwm_attr(*c, *ch, "duty_cycle") == "1000000")
}

/// The paper scenario (config/sitl_raw.toml's MEMS raw IMU + estimator, on rotors) flown
/// through the linux backend against the emulated tree converges like the same config on
/// the sim backend. Asserted: no failsafe event, one scan read and one sample published per
/// tick, |ξ(30 s)| < 0.1 m (the bound config/sitl_raw.toml meets on the sim backend, see
/// tests/raw_imu.rs), the sim twin meets it too, and the two trajectories stay within
/// 5 cm of each other from 10 s on (they differ by the devices' quantisation: 16-bit gyro
/// and accelerometer, 12-bit magnetometer, 1 ns duty resolution). After the run the
/// backend is dropped and every motor is back at the safe pulse.
#[test]
fn paper_scenario_through_the_emulated_devices_converges_like_the_sim_backend() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 0.0);
    let n = cfg.duration_ticks();
    let f = fly_linux(&cfg, tree.clone(), n, None);
    assert!(f.track.events.is_empty(), "{:?}", f.track.events);
    assert!(!f.io_fatal);
    // n ticks plus the driver's final sense at tick n, one scan each.
    assert_eq!(f.counters.scans, n + 1, "{:?}", f.counters);
    assert_eq!(f.counters.published, n + 1);
    assert_eq!(f.counters.rejected + f.counters.before_epoch, 0);
    assert_eq!(f.track.commands, n);
    let xi30 = f.track.xi_at(n * cfg.step_ns());

    let twin = sim_twin(&cfg);
    let mut st = Track {
        chi_d: twin.guidance.setpoint_m,
        ..Track::default()
    };
    let r = sim::run(&twin, &mut st).unwrap();
    assert!(st.events.is_empty(), "{:?}", st.events);
    assert_eq!(r.imu_samples, n);
    let sim_xi30 = st.xi_at(n * twin.step_ns());
    let step = cfg.step_ns();
    let max_diff_after_10s = (10_000..=n)
        .map(|k| (f.track.xi_at(k * step) - st.xi_at(k * step)).abs())
        .fold(0.0, f64::max);
    let at = |tr: &Track, s: u64| tr.xi_at(s * 1_000_000_000);
    eprintln!(
        "linux backend (emulated tree): |xi| at 5/10/20/30 s = {:.4} / {:.4} / {:.4} / {:.5} m; \
         sim backend, same config: {:.4} / {:.4} / {:.4} / {:.5} m; \
         max | |xi_linux| - |xi_sim| | over 10-30 s = {:.5} m; {} PWM updates",
        at(&f.track, 5),
        at(&f.track, 10),
        at(&f.track, 20),
        xi30,
        at(&st, 5),
        at(&st, 10),
        at(&st, 20),
        sim_xi30,
        max_diff_after_10s,
        f.counters.pwm_updates
    );
    assert!(xi30 < 0.1, "linux backend: |xi(30 s)| = {xi30} m");
    assert!(sim_xi30 < 0.1, "sim backend: |xi(30 s)| = {sim_xi30} m");
    assert!(max_diff_after_10s < 0.05, "{max_diff_after_10s} m");
    // The motors were driven (armed pulses above idle) and are safe after the drop.
    let w = f.world.borrow();
    assert!(
        w.pulses_us
            .iter()
            .skip(100)
            .all(|p| p.iter().all(|u| *u > 1100.0))
    );
    assert!(safe_everywhere(&w.tree));
}

/// The IMU stops delivering 2 s into the flight: io reports a fatal
/// `SensorGap` once `gap_timeout_ms` (20 ms) has passed without a scan, the node turns
/// fatal, and from the failing tick on every motor is at the safe pulse (read back from
/// the PWM files); nothing panics, the run goes on with the motors safe.
#[test]
fn imu_that_stops_after_arming_is_a_failsafe_with_the_motors_safe() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 0.0);
    let f = fly_linux(&cfg, tree, 3000, Some(2000));
    assert!(f.io_fatal);
    let gaps: Vec<_> = f
        .track
        .events
        .iter()
        .filter_map(|e| match e.event {
            FailsafeEvent::Backend(b) => Some((e.t_ns, b)),
            _ => None,
        })
        .collect();
    assert_eq!(gaps.len(), 1, "{:?}", f.track.events);
    let (t_ns, fault) = gaps[0];
    assert!(fault.fatal);
    assert_eq!(fault.kind, BackendFaultKind::SensorGap { gap_ms: 20 });
    // The last scan is of tick 1999; at tick 2019 the gap reaches 20 ms.
    assert_eq!(t_ns, 2019 * 1_000_000);
    let w = f.world.borrow();
    assert!(
        w.pulses_us[..2000]
            .iter()
            .skip(100)
            .all(|p| p.iter().all(|u| *u > 1100.0))
    );
    for (k, p) in w.pulses_us.iter().enumerate().skip(2019) {
        assert_eq!(*p, [1000.0; 4], "tick {k}");
    }
}

fn armed_cmd(seq: u64, thrust: [f64; 4]) -> ActuatorCommand {
    ActuatorCommand {
        header: kestrel_bus::msg::Header {
            stamp_ns: seq * 1_000_000,
            seq,
            ..Default::default()
        },
        rotor_thrust_n: thrust,
        armed: 1,
        ..Default::default()
    }
}

fn duties(tree: &EmulatedTree) -> [String; 4] {
    WIRING.map(|(c, ch)| tree.pwm_attr(c, ch, "duty_cycle"))
}

/// The arming sequence on the PWM files: safe pulse (1000 µs) from open; an armed command
/// before `arm_delay_ms` (300 ms of wall time, the ESCs' start-up) leaves the safe pulse;
/// after it the thrusts go out through the curve and the motor map; a non-finite thrust
/// puts every motor to safe; a disarm command → safe; and dropping the backend → safe.
/// Also: the IIO scan's raw values come out in SI through the axis map.
#[test]
fn arming_sequence_thrust_map_and_safe_pulse_on_the_pwm_files() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 300.0);
    let linux = cfg.io.linux.clone().unwrap();
    let opened = std::time::Instant::now();
    let mut io = LinuxIo::open(&linux, 1_000_000, EmulatedSysfs::new()).unwrap();
    io.set_epoch_ns(5_000_000_000);
    for (c, ch) in WIRING {
        assert_eq!(tree.pwm_attr(c, ch, "period"), "2500000");
        assert_eq!(tree.pwm_attr(c, ch, "enable"), "1");
    }
    assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
    // One scan, written by the kernel-like writer in the sensor frame.
    let w = IioFrameWriter::new(&tree, 0).unwrap();
    let mut v = BTreeMap::new();
    for (k, x) in [
        ("anglvel_x", 0.5),
        ("anglvel_y", -0.25),
        ("anglvel_z", 1.0),
        ("accel_x", 0.3),
        ("accel_y", -0.2),
        ("accel_z", 9.81),
        ("magn_x", 0.0),
        ("magn_y", 0.21),
        ("magn_z", -0.43),
    ] {
        v.insert(k.to_string(), x);
    }
    v.insert("timestamp".into(), 5_000_000_000.0 + 3.0e5);
    w.push(&[w.encode(&v)]).unwrap();
    let (truth, s) = io.sense();
    assert!(!has_ground_truth(&truth));
    let s = s.unwrap();
    assert_eq!(s.header.stamp_ns, 0, "stamp clamped to the tick's time");
    // body = (sensor y, sensor x, -sensor z), within one LSB
    let near = |a: [f64; 3], b: [f64; 3], lsb: f64| (0..3).all(|i| (a[i] - b[i]).abs() <= lsb);
    assert!(
        near(s.angular_rate_rps, [-0.25, 0.5, -1.0], GYRO_SCALE),
        "{s:?}"
    );
    assert!(
        near(s.specific_force_mps2, [-0.2, 0.3, -9.81], ACCEL_SCALE),
        "{s:?}"
    );
    assert!(
        near(s.magnetic_field_gauss, [0.21, 0.0, 0.43], MAGN_SCALE),
        "{s:?}"
    );
    assert_eq!(s.fields_updated, kestrel_bus::msg::imu_fields::RAW_IMU);

    io.apply(&armed_cmd(1, [3.0, 6.0, 0.0, 12.0]));
    io.step();
    if opened.elapsed().as_millis() < 300 {
        assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
        assert_eq!(io.arm_state(), kestrel_hw::pwm::ArmState::Disarmed);
    }
    // Wait out the ESC start-up delay (a wall-clock requirement of the ESCs).
    std::thread::sleep(std::time::Duration::from_millis(320).saturating_sub(opened.elapsed()));
    io.step();
    assert_eq!(io.arm_state(), kestrel_hw::pwm::ArmState::Armed);
    // 3 N → 1400 µs, 6 N → 1600 µs, 0 N → idle 1100 µs, 12 N → 2000 µs; mixer order → wiring.
    assert_eq!(duties(&tree), ["1400000", "1600000", "1100000", "2000000"]);
    let (truth, _) = io.sense();
    assert_eq!(truth.armed, 1);
    assert_eq!(truth.rotor_thrust_n, [3.0, 6.0, 0.0, 12.0]);
    io.apply(&armed_cmd(2, [1.5, f64::NAN, 1.0, 1.0]));
    io.step();
    assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
    assert_eq!(io.arm_state(), kestrel_hw::pwm::ArmState::Disarmed);
    std::thread::sleep(std::time::Duration::from_millis(320));
    io.apply(&armed_cmd(3, [1.5, 4.5, 9.0, 0.0]));
    io.step();
    assert_eq!(duties(&tree), ["1250000", "1500000", "1800000", "1100000"]);
    io.apply(&ActuatorCommand::default());
    io.step();
    assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
    io.apply(&armed_cmd(4, [6.0; 4]));
    std::thread::sleep(std::time::Duration::from_millis(320));
    io.step();
    assert_eq!(duties(&tree), ["1600000", "1600000", "1600000", "1600000"]);
    drop(io);
    assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
}

/// A PWM channel that starts refusing values after arming: a fatal `Device{errno: EIO}`
/// fault, every other motor at the safe pulse, later commands ignored.
#[test]
fn pwm_channel_refusing_values_in_flight_is_a_fatal_device_fault() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 0.0);
    let sysfs = EmulatedSysfs::new();
    let mut io = LinuxIo::open(cfg.io.linux.as_ref().unwrap(), 1_000_000, sysfs.clone()).unwrap();
    io.apply(&armed_cmd(1, [6.0; 4]));
    io.step();
    assert_eq!(duties(&tree), ["1600000", "1600000", "1600000", "1600000"]);
    let (c, ch) = WIRING[2];
    sysfs.refuse(&tree.pwm_dir(c, ch).join("duty_cycle"));
    io.apply(&armed_cmd(2, [5.0; 4]));
    io.step();
    let f = io.fault().unwrap();
    assert!(f.fatal);
    assert_eq!(f.kind, BackendFaultKind::Device { errno: 5 });
    assert!(io.fault().is_none());
    let dd = duties(&tree);
    for (i, v) in dd.iter().enumerate() {
        if i != 2 {
            assert_eq!(v, "1000000", "motor {i}: {dd:?}");
        }
    }
    io.apply(&armed_cmd(3, [6.0; 4]));
    io.step();
    assert_eq!(duties(&tree)[0], "1000000");
    assert!(io.is_lost());
}

fn open_err(tree_root: &Path, cfg: &StackConfig, sysfs: EmulatedSysfs) -> String {
    let _ = tree_root;
    LinuxIo::open(cfg.io.linux.as_ref().unwrap(), 1_000_000, sysfs)
        .map(|_| ())
        .unwrap_err()
        .to_string()
}

/// Bad devices give a clear error before anything is armed, naming the path; the PWM
/// outputs opened before the IMU failed are left at the safe pulse.
#[test]
fn bad_devices_are_refused_before_arming_naming_the_path() {
    // Missing IMU device.
    let d = tree_dir();
    let tree = EmulatedTree::new(d.path()).unwrap();
    tree.add_pwm_chip(0, 4).unwrap();
    tree.add_pwm_chip(1, 2).unwrap();
    let cfg = linux_config(d.path(), 0.0);
    let e = open_err(d.path(), &cfg, EmulatedSysfs::new());
    assert!(
        e.contains("iio:device0") && e.contains("IIO device directory not found"),
        "{e}"
    );
    assert!(safe_everywhere(&tree), "{:?}", duties(&tree));

    // Wrong channel layout: no accel_z.
    let d = tree_dir();
    let tree = EmulatedTree::new(d.path()).unwrap();
    let mut ch = channels();
    ch.retain(|c| c.name != "accel_z");
    tree.add_iio_device(
        0,
        "icm20948",
        &ch,
        &[("anglvel", "0.001"), ("accel", "0.004"), ("magn", "0.0015")],
    )
    .unwrap();
    tree.add_pwm_chip(0, 4).unwrap();
    tree.add_pwm_chip(1, 2).unwrap();
    let cfg = linux_config(d.path(), 0.0);
    let e = open_err(d.path(), &cfg, EmulatedSysfs::new());
    assert!(
        e.contains("scan_elements") && e.contains("no channel in_accel_z"),
        "{e}"
    );
    assert!(safe_everywhere(&tree));

    // A scale that does not parse.
    let d = tree_dir();
    let tree = build_tree(d.path());
    std::fs::write(tree.iio_dir(0).join("in_anglvel_scale"), "0.00106 rad/s\n").unwrap();
    let cfg = linux_config(d.path(), 0.0);
    let e = open_err(d.path(), &cfg, EmulatedSysfs::new());
    assert!(
        e.contains("in_anglvel_scale") && e.contains("0.00106 rad/s"),
        "{e}"
    );

    // A PWM channel that refuses values at open.
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 0.0);
    let sysfs = EmulatedSysfs::new();
    // pwm1 of chip 1 would be exported by the open itself: export it first to refuse its period.
    kestrel_hw::sysfs::Sysfs::write(
        &sysfs,
        &tree.root().join("sys/class/pwm/pwmchip1/export"),
        b"1",
    )
    .unwrap();
    sysfs.refuse(&tree.pwm_dir(1, 1).join("period"));
    let e = open_err(d.path(), &cfg, sysfs);
    assert!(
        e.contains("pwmchip1/pwm1/period") && e.contains("refused"),
        "{e}"
    );
    for (c, ch) in &WIRING[..2] {
        assert_eq!(tree.pwm_attr(*c, *ch, "duty_cycle"), "1000000");
    }

    // A motor on a channel the chip does not have.
    let d = tree_dir();
    let tree = build_tree(d.path());
    let mut cfg = linux_config(d.path(), 0.0);
    cfg.io.linux.as_mut().unwrap().pwm.motors[2].channel = 7;
    let e = open_err(d.path(), &cfg, EmulatedSysfs::new());
    assert!(
        e.contains("io.linux.pwm.motors[2].channel") && e.contains("npwm"),
        "{e}"
    );
    let _ = tree;
}

/// Config: `[io] backend = "linux"` needs `[io.linux]` and refuses it otherwise, refuses
/// the simulated camera, lockstep timing and the attitude IMU, and names the field of a
/// bad `[io.linux]` value or unknown key.
#[test]
fn linux_backend_config_rules_name_the_field() {
    let d = tree_dir();
    let good = linux_config(d.path(), 0.0);
    let base = std::fs::read_to_string(repo_config("sitl_raw.toml")).unwrap();
    let err = |text: &str| kestrel_config::parse(text, "t").unwrap_err().to_string();
    // backend linux, no table
    let e = err(&format!("{base}\n[io]\nbackend = \"linux\"\n"));
    assert!(
        e.contains("io.linux = absent") && e.contains("required"),
        "{e}"
    );
    // table without the backend
    let tables = linux_tables(d.path(), 0.0).replace("backend = \"linux\"\n", "");
    let e = err(&format!("{base}\n{tables}"));
    assert!(e.contains("io.linux = present"), "{e}");
    // the sim camera with the linux backend
    let mut c = good.clone();
    c.vision.source = kestrel_config::VisionSource::Sim;
    let e = c.validate().unwrap_err().to_string();
    assert!(
        e.starts_with("vision.source") && e.contains("mavlink"),
        "{e}"
    );
    let mut c = good.clone();
    c.stack.timing = kestrel_config::Timing::Lockstep;
    // (with MAVLink poses the [vision] rules refuse lockstep first; either way: realtime)
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("realtime"), "{e}");
    let mut c = good.clone();
    c.mixer = None;
    c.plant.actuators = kestrel_config::ActuatorKind::Ideal;
    assert!(c.validate().unwrap_err().to_string().starts_with("mixer"));
    let mut c = good.clone();
    c.io.linux.as_mut().unwrap().pwm.rate_hz = 1000.0;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.starts_with("io.linux.pwm.rate_hz = 1000"), "{e}");
    let mut c = good.clone();
    c.io.linux.as_mut().unwrap().imu.axes[1] = "+q".into();
    let e = c.validate().unwrap_err().to_string();
    assert!(e.starts_with("io.linux.imu.axes[1]"), "{e}");
    // unknown key in a hardware table
    let text = std::fs::read_to_string(repo_config("sitl_raw.toml"))
        .unwrap()
        .replace("timing = \"lockstep\"", "timing = \"realtime\"");
    let bad = linux_tables(d.path(), 0.0).replace("buffer_length = 64", "buffer_len = 64");
    let e = err(&format!("{text}\n[vision]\nsource = \"mavlink\"\n{bad}"));
    assert!(e.contains("buffer_len"), "{e}");
}

/// The realtime driver's stand and the flight share one device ([`LinuxIo::share`]): the
/// stand publishes the real IMU's newest scan (stamped 0, the driver restamps it) without
/// fixing the epoch, never drives the motors, and the flight's first sense takes the epoch
/// from the clock then (scans from before it are dropped).
#[test]
fn stand_and_flight_share_the_device() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 0.0);
    let io = LinuxIo::open(
        cfg.io.linux.as_ref().unwrap(),
        1_000_000,
        EmulatedSysfs::new(),
    )
    .unwrap();
    let (mut flight, mut stand) = io.share();
    let w = IioFrameWriter::new(&tree, 0).unwrap();
    let scan = |ts: f64, gz: f64| {
        let mut v = BTreeMap::new();
        v.insert("accel_z".to_string(), 9.81);
        v.insert("anglvel_z".to_string(), gz);
        v.insert("timestamp".to_string(), ts);
        w.encode(&v)
    };
    let now = kestrel_bus::now_ns() as f64;
    w.push(&[scan(now - 2e6, 0.1), scan(now - 1e6, 0.2)])
        .unwrap();
    let (truth, s) = stand.sense();
    let s = s.unwrap();
    assert_eq!(s.header.stamp_ns, 0);
    assert!(
        (s.angular_rate_rps[2] + 0.2).abs() <= GYRO_SCALE,
        "newest scan: {s:?}"
    );
    assert_eq!(truth.armed, 0);
    stand.apply(&armed_cmd(1, [6.0; 4]));
    stand.step();
    assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
    // A scan from before the flight's clock starts, then one after.
    w.push(&[scan(now - 0.5e6, 0.3)]).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(2));
    let (_, s) = flight.sense();
    assert!(s.is_none());
    assert_eq!(flight.counters().before_epoch, 1);
    flight.step();
    w.push(&[scan(kestrel_bus::now_ns() as f64, 0.4)]).unwrap();
    let (_, s) = flight.sense();
    let s = s.unwrap();
    assert!(
        s.header.stamp_ns <= 1_000_000 && s.publish_ns == 1_000_000,
        "{s:?}"
    );
    assert_eq!(flight.fault(), None);
}

/// deploy/hardware/board.toml (the stack config of a board with the linux backend) parses
/// and validates, and its `[io.linux]` is the one of deploy/hardware/example.hw.toml.
#[test]
fn the_board_example_config_parses_and_matches_the_hardware_file() {
    let deploy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/hardware");
    let cfg = kestrel_config::load(deploy.join("board.toml")).unwrap();
    assert_eq!(cfg.io.backend, kestrel_config::IoBackendKind::Linux);
    let hw = kestrel_hw::load_hardware_file(&deploy.join("example.hw.toml")).unwrap();
    assert_eq!(cfg.io.linux.as_ref(), Some(&hw));
}

/// The flight log's trajectory rows and summary do not misread the hardware backend's
/// `PlantTruth` (no ground truth) as a state: state columns NaN, no error norms or settle
/// time; the rotor thrusts and `armed` (real) are recorded. A sim truth is ground truth.
#[test]
fn recorder_does_not_read_the_hardware_truth_as_a_state() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 0.0);
    let mut io = LinuxIo::open(
        cfg.io.linux.as_ref().unwrap(),
        cfg.step_ns(),
        EmulatedSysfs::new(),
    )
    .unwrap();
    io.set_epoch_ns(0);
    let w = IioFrameWriter::new(&tree, 0).unwrap();
    let mut rec = kestrel_nodes::TrajectoryRecorder::for_config(&cfg);
    for k in 0..6000u64 {
        let mut v = BTreeMap::new();
        v.insert("accel_z".to_string(), 9.81);
        v.insert("timestamp".to_string(), (k * 1_000_000) as f64);
        w.push(&[w.encode(&v)]).unwrap();
        let (truth, s) = io.sense();
        assert!(s.is_some());
        rec.on_truth(&truth);
        io.apply(&armed_cmd(k + 1, [6.0; 4]));
        io.step();
    }
    rec.finish();
    let s = rec.summary();
    assert_eq!(s.position_error_norm_m.at_5_s, None);
    assert!(s.final_position_error_norm_m.is_nan() && s.settle_time_s.is_none());
    assert!(s.final_state.position_m.iter().all(|v| v.is_nan()));
    let rows = rec.rows();
    assert!(rows.len() >= 599);
    let last = rows.last().unwrap();
    assert!(last.xi_m.iter().chain(&last.euler_deg).all(|v| v.is_nan()));
    assert_eq!((last.rotor_thrust_n, last.armed), ([6.0; 4], 1));
    let sim_truth =
        kestrel_nodes::IoSim::new(cfg.plant_params(), cfg.initial_state(), cfg.imu_params())
            .unwrap()
            .sense()
            .0;
    assert!(has_ground_truth(&sim_truth));
}

/// A read from the IIO character device that fails (here: the node is a directory, so
/// `read(2)` answers EISDIR) is a fatal `Device{errno}` fault: motors to the safe pulse
/// at once, no sample published, later armed commands ignored.
#[test]
fn failing_iio_read_is_a_fatal_device_fault_with_the_motors_safe() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let dev = tree.root().join("dev/iio:device0");
    std::fs::remove_file(&dev).unwrap();
    std::fs::create_dir(&dev).unwrap();
    let cfg = linux_config(d.path(), 0.0);
    let mut io = LinuxIo::open(
        cfg.io.linux.as_ref().unwrap(),
        1_000_000,
        EmulatedSysfs::new(),
    )
    .unwrap();
    io.set_epoch_ns(0);
    io.apply(&armed_cmd(1, [6.0; 4]));
    io.step();
    assert_eq!(duties(&tree), ["1600000", "1600000", "1600000", "1600000"]);
    let (_, s) = io.sense();
    assert!(s.is_none());
    let f = io.fault().unwrap();
    assert!(f.fatal);
    assert_eq!(f.kind, BackendFaultKind::Device { errno: 21 }); // EISDIR
    assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
    io.apply(&armed_cmd(2, [6.0; 4]));
    io.step();
    assert_eq!(duties(&tree), ["1000000", "1000000", "1000000", "1000000"]);
}

/// io stalls for 100 ms (5 × gap_timeout_ms) while the IMU keeps sampling: the realtime
/// driver then runs the missed ticks back to back; the first drains the 100 queued scans
/// (publishing the newest), and the rest must not report a sensor gap, because the gap is
/// measured to the newest scan's stamp, not to the tick that read it. When the IMU really
/// stops, the gap fires 20 ms after its last scan's stamp.
#[test]
fn a_stall_of_io_is_not_a_sensor_gap() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    let cfg = linux_config(d.path(), 0.0);
    let mut io = LinuxIo::open(
        cfg.io.linux.as_ref().unwrap(),
        1_000_000,
        EmulatedSysfs::new(),
    )
    .unwrap();
    io.set_epoch_ns(0);
    let w = IioFrameWriter::new(&tree, 0).unwrap();
    let scan = |k: u64| {
        let mut v = BTreeMap::new();
        v.insert("accel_z".to_string(), 9.81);
        v.insert("timestamp".to_string(), (k * 1_000_000) as f64);
        w.encode(&v)
    };
    w.push(&[scan(0)]).unwrap();
    assert!(io.sense().1.is_some());
    io.step();
    // The stall: scans 1..=100 arrive while io does not run.
    w.push(&(1..=100).map(scan).collect::<Vec<_>>()).unwrap();
    let mut published = 0;
    for _ in 1..=100 {
        published += u32::from(io.sense().1.is_some());
        assert_eq!(io.fault(), None, "tick {}", io.tick());
        io.step();
    }
    assert_eq!(published, 1);
    assert_eq!(io.counters().superseded, 99);
    // Now the IMU stops (last scan stamped 100 ms): the gap fires at tick 120.
    loop {
        io.sense();
        if let Some(f) = io.fault() {
            assert_eq!(f.kind, BackendFaultKind::SensorGap { gap_ms: 20 });
            assert!(f.fatal);
            assert_eq!(io.tick(), 120);
            break;
        }
        io.step();
        assert!(io.tick() <= 120);
    }
}

/// Scans the stack must not use are dropped with a non-fatal fault each: a repeated stamp
/// (`DuplicateStep`), a stamp older than the last (`TimeBackwards`), an accelerometer
/// reading beyond 32 g (`SensorRejected`; the device here has a ±64 g range). The next good
/// scan is published; the motors stay as commanded.
#[test]
fn duplicate_backward_and_out_of_range_scans_are_dropped_not_fatal() {
    let d = tree_dir();
    let tree = build_tree(d.path());
    std::fs::write(tree.iio_dir(0).join("in_accel_scale"), "0.019153613\n").unwrap();
    let cfg = linux_config(d.path(), 0.0);
    let mut io = LinuxIo::open(
        cfg.io.linux.as_ref().unwrap(),
        1_000_000,
        EmulatedSysfs::new(),
    )
    .unwrap();
    io.set_epoch_ns(0);
    io.apply(&armed_cmd(1, [6.0; 4]));
    io.step();
    let w = IioFrameWriter::new(&tree, 0).unwrap();
    let scan = |t_ns: u64, az: f64| {
        let mut v = BTreeMap::new();
        v.insert("accel_z".to_string(), az);
        v.insert("timestamp".to_string(), t_ns as f64);
        w.encode(&v)
    };
    let mut tick = |scans: &[Vec<u8>]| {
        w.push(scans).unwrap();
        let (_, s) = io.sense();
        let mut faults = Vec::new();
        while let Some(f) = io.fault() {
            faults.push(f);
        }
        io.step();
        (s, faults)
    };
    let (s, f) = tick(&[scan(500_000, 9.8)]);
    assert_eq!(s.unwrap().header.stamp_ns, 500_000);
    assert!(f.is_empty());
    let (s, f) = tick(&[scan(500_000, 9.8)]);
    assert!(s.is_none());
    assert_eq!(f.len(), 1);
    assert_eq!(
        (f[0].kind, f[0].fatal),
        (BackendFaultKind::DuplicateStep, false)
    );
    let (s, f) = tick(&[scan(300_000, 9.8)]);
    assert!(s.is_none());
    assert_eq!(
        (f[0].kind, f[0].fatal),
        (BackendFaultKind::TimeBackwards, false)
    );
    let (s, f) = tick(&[scan(3_500_000, 400.0)]);
    assert!(s.is_none());
    assert_eq!(
        (f[0].kind, f[0].fatal),
        (BackendFaultKind::SensorRejected, false)
    );
    let (s, f) = tick(&[scan(4_500_000, 9.8)]);
    assert_eq!(s.unwrap().header.stamp_ns, 4_500_000);
    assert!(f.is_empty());
    assert!(!io.is_lost());
    assert_eq!(duties(&tree), ["1600000", "1600000", "1600000", "1600000"]);
}
