//! One declaration, three drivers: recording nodes with the real nodes'
//! declarations run under the in-process, the lockstep and the realtime
//! driver, and each driver must follow `TICK_ORDER`.
//!
//! - in-process and lockstep: every tick's calls are exactly the stages of
//!   `TICK_ORDER`, in that order;
//! - realtime (asynchronous by design): every step that consumes tick k's
//!   data comes after the step that produced it, along the declared chain.
//!
//! The lockstep and realtime drivers run with one thread per node on a
//! private bus instance (same code as the processes, minus `fork`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel::driver::ports::BusPorts;
use kestrel::driver::{Env, Observer, lockstep, realtime};
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, Header, ImuSample, PlantTruth, PoseSample, ProcessStatus,
    process_id,
};
use kestrel_bus::{Bus, BusOptions, now_ns};
use kestrel_nodes::graph::{Mailbox, Node, NodeDecl, NodeId, Phase, TICK_ORDER};
use kestrel_nodes::tasks::{AttitudeTask, GuidanceTask, IoTask, VisionTask};
use kestrel_nodes::{AttitudeNode, GuidanceNode, IoBackend, IoSim, VisionSim};
use kestrel_rt::ShutdownFlag;
use std::sync::{Arc, Mutex};

/// (tick, node, phase) of each call.
type Calls = Vec<(u64, NodeId, Phase)>;
type Log = Arc<Mutex<Calls>>;

/// The drivers under test run one at a time (each spins up several bus
/// nodes and yield-polling threads; side by side on two cores they starve).
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Failure guard: a driver that deadlocks ends the test binary with a
/// message after `secs` (drop the guard when done).
struct Deadline(Arc<std::sync::atomic::AtomicBool>);

fn deadline(what: &'static str, secs: u64) -> Deadline {
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let d = done.clone();
    std::thread::spawn(move || {
        let t0 = std::time::Instant::now();
        while t0.elapsed().as_secs() < secs {
            if d.load(std::sync::atomic::Ordering::Relaxed) {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        eprintln!("{what}: no progress after {secs} s (deadlock?)");
        std::process::exit(101);
    });
    Deadline(done)
}

impl Drop for Deadline {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// These drivers run without a supervisor to lose.
static NO_SUPERVISOR: std::sync::LazyLock<kestrel_rt::SupervisorWatch> =
    std::sync::LazyLock::new(kestrel_rt::SupervisorWatch::none);

/// A tick number carried through every message (`header.source_seq`;
/// `header.seq` is the publisher's).
const STAND: u64 = u64::MAX;

fn cfg() -> kestrel_config::StackConfig {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sitl.toml");
    kestrel_config::load(root).unwrap()
}

/// The real declarations, from the real nodes of the config.
fn real_decls(cfg: &kestrel_config::StackConfig) -> [NodeDecl; 4] {
    let io = IoTask::new(
        IoSim::new(cfg.plant_params(), cfg.initial_state(), cfg.imu_params()).unwrap(),
        cfg,
    );
    let vision = VisionTask::new(
        VisionSim::new(cfg.camera_params(), cfg.plant.step_hz).unwrap(),
        cfg.step_ns(),
    );
    let guidance = GuidanceTask::new(GuidanceNode::from_config(cfg).unwrap(), cfg);
    let attitude = AttitudeTask::new(AttitudeNode::from_config(cfg).unwrap(), cfg);
    [io.decl(), vision.decl(), guidance.decl(), attitude.decl()]
}

/// io's backend: records sensing and acting, tick number in every sample.
struct RecBackend {
    log: Option<Log>,
    tick: u64,
    step_ns: u64,
}

impl IoBackend for RecBackend {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        let k = if self.log.is_some() { self.tick } else { STAND };
        if let Some(l) = &self.log {
            l.lock().unwrap().push((k, NodeId::Io, Phase::Sense));
        }
        let header = Header {
            stamp_ns: self.tick * self.step_ns,
            seq: 0,
            source_stamp_ns: self.tick * self.step_ns,
            source_seq: k,
        };
        let truth = PlantTruth {
            header,
            ..PlantTruth::default()
        };
        let imu = ImuSample {
            header,
            publish_ns: header.stamp_ns,
            quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..ImuSample::default()
        };
        (truth, Some(imu))
    }
    fn apply(&mut self, cmd: &ActuatorCommand) {
        if let Some(l) = &self.log
            && cmd.header.source_seq != STAND
        {
            l.lock()
                .unwrap()
                .push((cmd.header.source_seq, NodeId::Io, Phase::Act));
        }
    }
    fn step(&mut self) {
        self.tick += 1;
    }
    fn tick(&self) -> u64 {
        self.tick
    }
    fn time_ns(&self) -> u64 {
        self.tick * self.step_ns
    }
}

/// vision, guidance or attitude with the real declaration, recording each
/// step with the tick of the sample it consumed.
struct RecNode {
    decl: NodeDecl,
    log: Log,
    /// Tick-driven drivers: record every step at its tick t / step (`Some(step_ns)`);
    /// realtime: record the tick of each consumed sample (`None`).
    tick_of_time: Option<u64>,
    /// Tick-driven drivers: (tick, node) of every step that did not find its
    /// predecessor's output of the same tick among its inputs.
    missing: Log,
    /// Time the step takes before it publishes (simulated work, so that a
    /// driver handing over before the step ends is caught).
    work: std::time::Duration,
    /// vision: a pose only at ticks that are multiples of this (1: every tick).
    pose_every: u64,
}

impl RecNode {
    fn record(&self, log: &mut Vec<(u64, NodeId, Phase)>, k: u64, phase: Phase) {
        if self.tick_of_time.is_none() && k != STAND {
            log.push((k, self.decl.id, phase));
        }
    }
}

impl Node for RecNode {
    fn decl(&self) -> NodeDecl {
        self.decl
    }
    fn step(&mut self, phase: Phase, _t: u64, inbox: &Mailbox, out: &mut Mailbox) {
        if let Some(step) = self.tick_of_time {
            // The predecessor in TICK_ORDER published its sample of this very tick.
            let k = _t / step;
            let seen = match self.decl.id {
                NodeId::Vision => inbox
                    .truth
                    .as_slice()
                    .iter()
                    .any(|t| t.header.source_seq == k),
                // (A step on guidance's period without a pose has none to see.)
                NodeId::Guidance => {
                    !k.is_multiple_of(self.pose_every)
                        || inbox
                            .pose
                            .as_slice()
                            .iter()
                            .any(|p| p.header.source_seq == k)
                }
                // A setpoint of this tick exactly when vision made a pose.
                NodeId::Attitude => {
                    let sp = inbox.attitude_setpoint.last().map(|s| s.header.source_seq);
                    if k.is_multiple_of(self.pose_every) {
                        sp == Some(k)
                    } else {
                        sp.is_none()
                    }
                }
                NodeId::Io | NodeId::Telemetry => true,
            };
            if !seen {
                self.missing.lock().unwrap().push((k, self.decl.id, phase));
            }
        }
        std::thread::sleep(self.work);
        let mut log = self.log.lock().unwrap();
        if let Some(step) = self.tick_of_time {
            log.push((_t / step, self.decl.id, phase));
        }
        match self.decl.id {
            NodeId::Vision => {
                for t in inbox.truth.as_slice() {
                    let k = t.header.source_seq;
                    self.record(&mut log, k, phase);
                    if k == STAND || k.is_multiple_of(self.pose_every) {
                        let mut p = PoseSample::default();
                        p.header.source_seq = k;
                        out.pose.push(p);
                    }
                }
            }
            NodeId::Guidance => {
                for p in inbox.pose.as_slice() {
                    let k = p.header.source_seq;
                    self.record(&mut log, k, phase);
                    let mut sp = AttitudeSetpoint::default();
                    sp.header.source_seq = k;
                    out.attitude_setpoint.push(sp);
                }
            }
            NodeId::Attitude => {
                if let Some(imu) = inbox.imu.last() {
                    let k = imu.header.source_seq;
                    self.record(&mut log, k, phase);
                    out.command.push(ActuatorCommand {
                        header: Header {
                            source_seq: k,
                            ..Header::default()
                        },
                        armed: 1,
                        ..ActuatorCommand::default()
                    });
                }
            }
            NodeId::Io | NodeId::Telemetry => unreachable!(),
        }
    }
}

/// Observer that does nothing (status is not under test).
struct Quiet;
impl Observer for Quiet {}

/// Observer that announces its node when the driver starts, as the
/// processes' status observer does, then lingers `linger` before the driver
/// goes on: a driver that creates a port after announcing itself misses the
/// first tick's hand-over and hangs.
/// It announces again every 20 ms while waiting (as the status observer
/// publishes periodically), for an owner that subscribed late.
struct Announce {
    status: kestrel_bus::Publisher<ProcessStatus>,
    process: u32,
    linger: std::time::Duration,
    next_ns: u64,
}
impl Announce {
    fn announce(&mut self, now: u64) {
        self.status
            .publish(&ProcessStatus {
                process: self.process,
                ..ProcessStatus::default()
            })
            .unwrap();
        self.next_ns = now + 20_000_000;
    }
}
impl Observer for Announce {
    fn started(&mut self, now: u64) {
        self.announce(now);
        std::thread::sleep(self.linger);
    }
    fn idle(&mut self, now: u64) {
        if now >= self.next_ns {
            self.announce(now);
        }
    }
}

fn expected_tick() -> Vec<(NodeId, Phase)> {
    TICK_ORDER.iter().map(|s| (s.node, s.phase)).collect()
}

fn by_tick(log: &[(u64, NodeId, Phase)], k: u64) -> Vec<(NodeId, Phase)> {
    log.iter()
        .filter(|(t, _, _)| *t == k)
        .map(|(_, n, p)| (*n, *p))
        .collect()
}

#[test]
fn in_process_driver_follows_the_tick_order() {
    let _g = serial();
    let cfg = cfg();
    let d = real_decls(&cfg);
    let log: Log = Arc::default();
    let mut io = IoTask::new(
        RecBackend {
            log: Some(log.clone()),
            tick: 0,
            step_ns: cfg.step_ns(),
        },
        &cfg,
    );
    let step = Some(cfg.step_ns());
    let missing: Log = Arc::default();
    let node = |decl| RecNode {
        decl,
        log: log.clone(),
        tick_of_time: step,
        missing: missing.clone(),
        work: std::time::Duration::ZERO,
        pose_every: 1,
    };
    let (mut v, mut g, mut a) = (node(d[1]), node(d[2]), node(d[3]));
    let mut graph = kestrel_nodes::driver::Graph::new(&mut io, &mut v, &mut g, &mut a).unwrap();
    graph
        .run(20, cfg.step_ns(), &mut kestrel_nodes::sim::NoObserver)
        .unwrap();
    let log = log.lock().unwrap().clone();
    let missing = missing.lock().unwrap().clone();
    assert!(
        missing.is_empty(),
        "steps without their predecessor's output: {missing:?}"
    );
    for k in 0..20 {
        assert_eq!(by_tick(&log, k), expected_tick(), "tick {k}");
    }
}

struct Stack {
    _dir: tempfile::TempDir,
    instance: String,
    root: std::path::PathBuf,
}

impl Stack {
    fn new(tag: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("bus");
        Self {
            instance: format!("order-{tag}-{}", std::process::id()),
            root,
            _dir: dir,
        }
    }
    fn bus(&self, node: &str, events: bool) -> Bus {
        Bus::open(
            &BusOptions::new(self.instance.clone(), node)
                .with_root_dir(self.root.clone())
                .with_events(events),
        )
        .unwrap()
    }
}

/// Run `n` ticks under the lockstep driver, vision making a pose every
/// `pose_every` ticks; returns the call log and the steps that missed their
/// predecessor's output.
fn run_lockstep(tag: &str, n: u64, pose_every: u64) -> (Calls, Calls) {
    let mut cfg = cfg();
    cfg.stack.timing = kestrel_config::Timing::Lockstep;
    assert!(
        n < (lockstep::recorder_min_buffer() / 2) as u64,
        "no recorder in this test"
    );
    cfg.scenario.duration_s = n as f64 * cfg.step_ns() as f64 * 1e-9;
    let d = real_decls(&cfg);
    let stack = Arc::new(Stack::new(tag));
    let log: Log = Arc::default();
    let stop = ShutdownFlag::new();
    let mut threads = Vec::new();
    // Each node announces itself when its driver starts, as the processes do.
    let missing: Log = Arc::default();
    for decl in [d[1], d[2], d[3]] {
        let (stack, log, stop, cfg) = (stack.clone(), log.clone(), stop.clone(), cfg.clone());
        let missing = missing.clone();
        threads.push(std::thread::spawn(move || {
            let bus = stack.bus(decl.id.name(), false);
            let mut node = RecNode {
                decl,
                log,
                tick_of_time: Some(cfg.step_ns()),
                missing,
                // Guidance "computes" for 1 ms before it publishes.
                work: if decl.id == NodeId::Guidance {
                    std::time::Duration::from_millis(1)
                } else {
                    std::time::Duration::ZERO
                },
                pose_every,
            };
            let mut ports = BusPorts::open(&bus, &decl).unwrap();
            let env = Env {
                cfg: &cfg,
                bus: &bus,
                shutdown: &stop,
                supervisor: &NO_SUPERVISOR,
            };
            // Guidance is slow to go on after announcing itself: vision's
            // ack of tick 0 is out by then (the race that hung this test
            // now and then when the ack subscriber came after the announcement).
            let mut obs = Announce {
                status: bus.publisher::<ProcessStatus>().unwrap(),
                process: lockstep::process_id_of(decl.id),
                linger: if decl.id == NodeId::Guidance {
                    std::time::Duration::from_millis(300)
                } else {
                    std::time::Duration::ZERO
                },
                next_ns: 0,
            };
            lockstep::run(&env, &mut node, &mut ports, &mut obs).unwrap();
        }));
    }
    let bus = stack.bus("io", false);
    let mut io = IoTask::new(
        RecBackend {
            log: Some(log.clone()),
            tick: 0,
            step_ns: cfg.step_ns(),
        },
        &cfg,
    );
    let mut ports = BusPorts::open(&bus, &io.decl()).unwrap();
    // Announce the launcher (there is no recorder in this test).
    let announcer = std::thread::spawn({
        let stack = stack.clone();
        let stop = stop.clone();
        move || {
            let bus = stack.bus("announcer", false);
            let mut p = bus.publisher::<ProcessStatus>().unwrap();
            while !stop.is_set() {
                p.publish(&ProcessStatus {
                    process: process_id::LAUNCHER,
                    ..ProcessStatus::default()
                })
                .unwrap();
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        }
    });
    let env = Env {
        cfg: &cfg,
        bus: &bus,
        shutdown: &stop,
        supervisor: &NO_SUPERVISOR,
    };
    let done = lockstep::run_owner(&env, &mut io, &mut ports, &mut Quiet).unwrap();
    stop.request();
    for t in threads {
        t.join().unwrap();
    }
    announcer.join().unwrap();
    assert!(done);
    let missing = missing.lock().unwrap().clone();
    let log = log.lock().unwrap().clone();
    (log, missing)
}

/// The log's common checks: nothing missed its predecessor's output, the
/// final state is sensed once, ticks do not interleave.
fn assert_lockstep_log(log: &[(u64, NodeId, Phase)], missing: &[(u64, NodeId, Phase)], n: u64) {
    assert!(
        missing.is_empty(),
        "steps without their predecessor's output: {missing:?}"
    );
    // The final state (tick n) is sensed once more, nothing else runs on it.
    assert_eq!(by_tick(log, n), vec![(NodeId::Io, Phase::Sense)]);
    // Globally, tick k's calls all come before tick k+1's.
    let order: Vec<u64> = log.iter().map(|(k, _, _)| *k).filter(|k| *k < n).collect();
    assert!(
        order.windows(2).all(|w| w[0] <= w[1]),
        "ticks interleaved: {order:?}"
    );
}

#[test]
fn lockstep_driver_follows_the_tick_order() {
    let _g = serial();
    let _d = deadline("lockstep_driver_follows_the_tick_order", 60);
    let n = 40;
    let (log, missing) = run_lockstep("lockstep", n, 1);
    assert_lockstep_log(&log, &missing, n);
    let expected = expected_tick();
    for k in 0..n {
        assert_eq!(by_tick(&log, k), expected, "tick {k}");
    }
}

#[test]
fn lockstep_driver_skips_guidance_exactly_at_its_idle_ticks() {
    let _g = serial();
    let _d = deadline(
        "lockstep_driver_skips_guidance_exactly_at_its_idle_ticks",
        60,
    );
    // Poses every 3rd tick; guidance's period (the camera's, 32 ticks in
    // sitl.toml) puts tick 32 on its period without a pose.
    let (n, pose_every) = (40, 3);
    let period = real_decls(&cfg())[2].period_ticks;
    assert_eq!(period, 32, "sitl.toml's guidance period changed");
    let (log, missing) = run_lockstep("skip", n, pose_every);
    assert_lockstep_log(&log, &missing, n);
    let mut skipped = 0;
    for k in 0..n {
        let due = k.is_multiple_of(pose_every) || k.is_multiple_of(period);
        let expected: Vec<(NodeId, Phase)> = expected_tick()
            .into_iter()
            .filter(|(id, _)| due || *id != NodeId::Guidance)
            .collect();
        skipped += u64::from(!due);
        assert_eq!(by_tick(&log, k), expected, "tick {k} (guidance due: {due})");
    }
    // 40 ticks − 14 multiples of 3 − tick 32.
    assert_eq!(skipped, 25, "ticks where guidance had nothing due");
}

#[test]
fn realtime_driver_respects_the_declared_data_flow() {
    let _g = serial();
    let _d = deadline("realtime_driver_respects_the_declared_data_flow", 120);
    let mut cfg = cfg();
    cfg.stack.timing = kestrel_config::Timing::Realtime;
    cfg.stack.wait_strategy = kestrel_config::WaitStrategySetting::Event;
    let n: u64 = 300;
    cfg.scenario.duration_s = n as f64 * cfg.step_ns() as f64 * 1e-9;
    let d = real_decls(&cfg);
    let stack = Arc::new(Stack::new("realtime"));
    let log: Log = Arc::default();
    let stop = ShutdownFlag::new();
    let mut threads = Vec::new();
    for decl in [d[1], d[2], d[3]] {
        let (stack, log, stop, cfg) = (stack.clone(), log.clone(), stop.clone(), cfg.clone());
        threads.push(std::thread::spawn(move || {
            let bus = stack.bus(decl.id.name(), true);
            let mut node = RecNode {
                decl,
                log,
                tick_of_time: None,
                missing: Arc::default(),
                work: std::time::Duration::ZERO,
                pose_every: 1,
            };
            let mut ports = BusPorts::open(&bus, &decl).unwrap();
            let env = Env {
                cfg: &cfg,
                bus: &bus,
                shutdown: &stop,
                supervisor: &NO_SUPERVISOR,
            };
            realtime::run(&env, &mut node, &mut ports, &mut Quiet).unwrap();
        }));
    }
    std::thread::sleep(std::time::Duration::from_millis(200)); // subscribers up
    let bus = stack.bus("io", true);
    let step_ns = cfg.step_ns();
    let mut io = IoTask::new(
        RecBackend {
            log: Some(log.clone()),
            tick: 0,
            step_ns,
        },
        &cfg,
    );
    let mut stand = RecBackend {
        log: None,
        tick: 0,
        step_ns,
    };
    let mut ports = BusPorts::open(&bus, &io.decl()).unwrap();
    let env = Env {
        cfg: &cfg,
        bus: &bus,
        shutdown: &stop,
        supervisor: &NO_SUPERVISOR,
    };
    let t0 = now_ns();
    let done = realtime::run_owner(&env, &mut io, &mut stand, &mut ports, &mut Quiet).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(100));
    stop.request();
    for t in threads {
        t.join().unwrap();
    }
    assert!(
        done,
        "flight did not complete ({} ms)",
        (now_ns() - t0) / 1_000_000
    );
    let log = log.lock().unwrap().clone();
    let pos = |k: u64, id: NodeId, ph: Phase| log.iter().position(|e| *e == (k, id, ph));
    let mut chains = 0;
    for k in 0..n {
        let sense = pos(k, NodeId::Io, Phase::Sense).expect("io senses every tick");
        if let Some(v) = pos(k, NodeId::Vision, Phase::Step) {
            assert!(sense < v, "tick {k}: vision before io sensed");
            if let Some(g) = pos(k, NodeId::Guidance, Phase::Step) {
                assert!(v < g, "tick {k}: guidance before vision");
            }
        }
        if let Some(a) = pos(k, NodeId::Attitude, Phase::Step) {
            assert!(sense < a, "tick {k}: attitude before io sensed");
            if let Some(act) = pos(k, NodeId::Io, Phase::Act) {
                assert!(
                    a < act,
                    "tick {k}: io acted on a command before attitude made it"
                );
                chains += 1;
            }
        }
    }
    // Most ticks' IMU samples went through attitude to io on a 2-core host.
    assert!(
        chains > n / 2,
        "only {chains} of {n} sensor-to-motor chains completed"
    );
}
