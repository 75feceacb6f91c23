//! The bus side of the flight recorder (`kestrel fly` and `kestrel record`):
//! a thread of its own, at low priority, with its own bus node
//! (`recorder`), that subscribes to every topic with the deepest queue the
//! topic allows and drains them **in batches on its own timer**
//! ([`DRAIN_PERIOD_REALTIME`], [`DRAIN_PERIOD_LOCKSTEP`]), not per sample.
//!
//! Each batch goes to the flight-log writer thread
//! ([`kestrel_recorder::spawn_writer`]); `PlantTruth`, `AttitudeSetpoint`,
//! `ActuatorCommand` and the applied `PositionSetpoint`s feed a
//! [`kestrel_nodes::AlignedRecorder`] — the same association by stamp that
//! `kestrel sim` uses, so a lockstep flight's `trajectory.csv` and
//! `summary.json` are byte-identical to `kestrel sim`'s. Completed rows are
//! appended to `trajectory.csv` and flushed after every batch; `summary.json`
//! is rewritten atomically every [`SUMMARY_PERIOD_NS`] and at the end.
//!
//! Queues and loss: the fast topics hold 1 s of samples, the slow ones 256
//! (≥ 2.5 s at their ≤ 100 Hz), so a 10 ms timer loses nothing in real time;
//! anything lost is counted per topic ([`Live::lost_by_topic`]). In
//! lockstep the recorder acks the newest tick drained on
//! `lockstep_ack/recorder` after every batch, and io never runs more than
//! half the recorder's shallowest queue ahead of that ack.

use super::fly_events::Reliability;
use anyhow::Context;
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, GpsFix, Header, ImuSample, LockstepAck, PlantTruth,
    PoseSample, PositionSetpoint, ProcessStatus, RejectCounts, process_id,
};
use kestrel_bus::{Bus, Publisher, Subscriber, Topic, now_ns};
use kestrel_config::{StackConfig, Timing};
use kestrel_nodes::record::Summary;
use kestrel_nodes::{AlignedRecorder, Epoch, TrajectoryRecorder};
use kestrel_recorder::{AppendFile, DataHealth, Logged, RunDir, write_atomic};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

/// Drain period of the recorder in real time, ns (10 ms: ~10 fast samples
/// per topic per batch, 1 % of the fast queues).
pub const DRAIN_PERIOD_REALTIME_NS: u64 = 10_000_000;
/// Drain period in real time.
pub const DRAIN_PERIOD_REALTIME: Duration = Duration::from_nanos(DRAIN_PERIOD_REALTIME_NS);
/// Drain period of the recorder in lockstep, ns. Lockstep has no wall-clock
/// rate: io may run at most half the shallowest recorder queue (128 ticks)
/// ahead of the recorder's ack, so the period bounds the flight's speed to
/// 128 ticks per period; 2 ms allows 64 000 ticks/s, above what the
/// four-process hand-over achieves.
pub const DRAIN_PERIOD_LOCKSTEP_NS: u64 = 2_000_000;
/// Drain period in lockstep.
pub const DRAIN_PERIOD_LOCKSTEP: Duration = Duration::from_nanos(DRAIN_PERIOD_LOCKSTEP_NS);
/// Nice value of the recorder's drain thread in real time (low priority,
/// above the flight-log writer's [`kestrel_recorder::WRITER_NICE`]); in
/// lockstep it keeps the stack's priority (the flight waits for its acks).
pub const RECORDER_NICE: i32 = 10;
/// How often summary.json is rewritten during the flight, ns.
pub const SUMMARY_PERIOD_NS: u64 = 1_000_000_000;
/// Real-time flights: truths kept queued in the aligned recorder (a
/// command stamped at or before a truth may still be in flight).
const KEEP_TRUTHS_REALTIME: usize = 50;
/// Lockstep: truth k waits for truth k+1.
const KEEP_TRUTHS_LOCKSTEP: usize = 1;
/// Initial capacity of a batch of samples for the writer.
const BATCH_CAPACITY: usize = 1024;

/// Name of trajectory.csv in [`DataHealth`] reports.
pub const TRAJECTORY_FILE: &str = "trajectory.csv";
/// Name of summary.json in [`DataHealth`] reports.
pub const SUMMARY_FILE: &str = "summary.json";

/// What the launcher's console and supervisor read from the recorder,
/// updated after every batch.
#[derive(Debug, Default)]
pub struct Live {
    /// Newest status of each process (`process_id`).
    pub statuses: HashMap<u32, ProcessStatus>,
    /// Status changes → events, reliability tallies.
    pub reliability: Reliability,
    /// The newest truth drained.
    pub newest_truth: Option<PlantTruth>,
    /// The newest applied operator setpoint χd, m.
    pub chi_d: [f64; 3],
    /// The newest applied operator setpoint (re-sent to a restarted guidance).
    pub last_applied: Option<PositionSetpoint>,
    /// Flight time of the newest truth (since the epoch), ns.
    pub flight_t_ns: Option<u64>,
    /// Trajectory rows completed so far.
    pub rows: usize,
    /// Lockstep acks drained (subscribed only with `--log-acks`).
    pub acks_seen: u64,
    /// Samples the recorder lost to full queues, per topic.
    pub lost_by_topic: Vec<(&'static str, u64)>,
}

impl Live {
    /// Samples lost, summed over the topics.
    pub fn lost(&self) -> u64 {
        self.lost_by_topic.iter().map(|(_, n)| n).sum()
    }

    /// ‖χ − χd‖ of the newest truth, m (`None` without ground truth: hardware).
    pub fn error_norm(&self) -> Option<f64> {
        let t = self.newest_truth.filter(kestrel_nodes::has_ground_truth)?;
        let d = self.chi_d;
        Some(
            ((t.position_m[0] - d[0]).powi(2)
                + (t.position_m[1] - d[1]).powi(2)
                + (t.position_m[2] - d[2]).powi(2))
            .sqrt(),
        )
    }
}

/// The recorder's results at the end.
#[derive(Debug)]
pub struct RecorderEnd {
    /// The final summary (as written to summary.json).
    pub summary: Summary,
    /// Trajectory rows written (or meant to be).
    pub rows: usize,
}

/// Options of [`RecorderThread::start`].
#[derive(Debug, Clone)]
pub struct RecorderOpts {
    /// Also write the lockstep acks to flight.mcap.
    pub log_acks: bool,
    /// Bus node name of the recorder thread.
    pub node: &'static str,
}

/// The recorder thread and what is shared with it.
#[derive(Debug)]
pub struct RecorderThread {
    handle: std::thread::JoinHandle<anyhow::Result<RecorderEnd>>,
    stop: Arc<AtomicBool>,
    /// Live state, updated after every batch.
    pub live: Arc<Mutex<Live>>,
}

impl RecorderThread {
    /// Start the recorder thread: it opens its bus node and every
    /// subscriber before this returns (so nothing published after it is
    /// missed), then drains on its timer. `log_tx` is the flight-log writer.
    ///
    /// # Errors
    /// The bus, a subscriber or trajectory.csv could not be opened.
    pub fn start(
        cfg: &StackConfig,
        run_dir: &RunDir,
        opts: RecorderOpts,
        log_tx: mpsc::Sender<Vec<Logged>>,
        health: DataHealth,
    ) -> anyhow::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let live = Arc::new(Mutex::new(Live::default()));
        let (ready_tx, ready_rx) = mpsc::channel::<anyhow::Result<()>>();
        let (cfg, run_dir) = (cfg.clone(), run_dir.clone());
        let (stop2, live2) = (stop.clone(), live.clone());
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let setup = Recorder::open(&cfg, &run_dir, &opts, log_tx, health, live2);
                let mut r = match setup {
                    Ok(r) => {
                        let _ = ready_tx.send(Ok(()));
                        r
                    }
                    Err(e) => {
                        let text = format!("{e:#}");
                        let _ = ready_tx.send(Err(e));
                        anyhow::bail!("{text}");
                    }
                };
                r.run(&stop2)
            })
            .context("cannot start the recorder thread")?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self { handle, stop, live }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => {
                let r = handle.join();
                match r {
                    Ok(Err(e)) => Err(e),
                    _ => anyhow::bail!("the recorder thread died at start"),
                }
            }
        }
    }

    /// Drain one last time, write the last rows and the final summary, and
    /// return the results.
    ///
    /// # Errors
    /// The thread failed (a bus error) or panicked.
    pub fn finish(self) -> anyhow::Result<RecorderEnd> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.join() {
            Ok(r) => r,
            Err(_) => anyhow::bail!("the recorder thread panicked"),
        }
    }
}

/// The subscribers on every topic (the thread's own bus node).
struct Subs {
    truth: Subscriber<PlantTruth>,
    imu: Subscriber<ImuSample>,
    pose: Subscriber<PoseSample>,
    gps: Subscriber<GpsFix>,
    setpoint: Subscriber<AttitudeSetpoint>,
    command: Subscriber<ActuatorCommand>,
    request: Subscriber<PositionSetpoint>,
    applied: Subscriber<PositionSetpoint>,
    status: Subscriber<ProcessStatus>,
    rejects: Subscriber<RejectCounts>,
    acks: Vec<Subscriber<LockstepAck>>,
}

impl Subs {
    fn open(bus: &Bus, log_acks: bool) -> anyhow::Result<Self> {
        // The stages' lockstep acks only when they are logged: each
        // subscriber costs the ack publishers a delivery at every tick on
        // the flight's critical path (3 per tick; measured: flight median
        // 0.61 -> 0.57 s without it, 8 runs each alternating).
        let mut acks = Vec::new();
        for r in ["vision", "guidance", "attitude"]
            .into_iter()
            .filter(|_| log_acks)
        {
            acks.push(
                bus.subscriber_on_with_buffer::<LockstepAck>(r, LockstepAck::QOS.max_buffer)?,
            );
        }
        Ok(Self {
            truth: bus.subscriber_with_buffer(PlantTruth::QOS.max_buffer)?,
            imu: bus.subscriber_with_buffer(ImuSample::QOS.max_buffer)?,
            pose: bus.subscriber_with_buffer(PoseSample::QOS.max_buffer)?,
            gps: bus.subscriber_with_buffer(GpsFix::QOS.max_buffer)?,
            setpoint: bus.subscriber_with_buffer(AttitudeSetpoint::QOS.max_buffer)?,
            command: bus.subscriber_with_buffer(ActuatorCommand::QOS.max_buffer)?,
            request: bus.subscriber_with_buffer(PositionSetpoint::QOS.max_buffer)?,
            applied: bus.subscriber_on_with_buffer("applied", PositionSetpoint::QOS.max_buffer)?,
            status: bus.subscriber_with_buffer(ProcessStatus::QOS.max_buffer)?,
            rejects: bus.subscriber_with_buffer(RejectCounts::QOS.max_buffer)?,
            acks,
        })
    }

    fn lost_by_topic(&self) -> Vec<(&'static str, u64)> {
        vec![
            ("plant_truth", self.truth.lost_samples()),
            ("imu", self.imu.lost_samples()),
            ("pose", self.pose.lost_samples()),
            ("gps", self.gps.lost_samples()),
            ("attitude_setpoint", self.setpoint.lost_samples()),
            ("actuator_command", self.command.lost_samples()),
            ("position_setpoint", self.request.lost_samples()),
            ("position_setpoint/applied", self.applied.lost_samples()),
            ("status", self.status.lost_samples()),
            ("reject_counts", self.rejects.lost_samples()),
            (
                "lockstep_ack",
                self.acks.iter().map(Subscriber::lost_samples).sum::<u64>(),
            ),
        ]
    }
}

/// The recorder thread's state.
struct Recorder {
    subs: Subs,
    ack: Option<Publisher<LockstepAck>>,
    step_ns: u64,
    keep: usize,
    period: Duration,
    log_tx: Option<mpsc::Sender<Vec<Logged>>>,
    batch: Vec<Logged>,
    aligned: Option<AlignedRecorder>,
    csv: AppendFile,
    csv_buf: Vec<u8>,
    summary_path: std::path::PathBuf,
    next_summary_ns: u64,
    health: DataHealth,
    log_acks: bool,
    /// The thread's own copy of the live state (published after each batch).
    state: Live,
    /// Statuses drained in this batch, for the shared reliability tallies.
    pending_statuses: Vec<ProcessStatus>,
    /// Reject counters drained in this batch.
    pending_rejects: Vec<RejectCounts>,
    live: Arc<Mutex<Live>>,
    /// The thread's bus node (dropped after its ports).
    _bus: Bus,
}

impl Recorder {
    fn open(
        cfg: &StackConfig,
        run_dir: &RunDir,
        opts: &RecorderOpts,
        log_tx: mpsc::Sender<Vec<Logged>>,
        health: DataHealth,
        live: Arc<Mutex<Live>>,
    ) -> anyhow::Result<Self> {
        let lockstep = cfg.stack.timing == Timing::Lockstep;
        // In lockstep the flight waits for the recorder's acks (flow
        // control): it is on the flight's critical path and keeps the
        // stack's priority there (lowered, other load on the machine would
        // hold the whole flight back).
        if !lockstep && kestrel_rt::set_thread_nice(RECORDER_NICE).is_err() {
            tracing::debug!("cannot lower the recorder thread's priority");
        }
        let bus = Bus::open(&crate::process::bus_options(cfg, opts.node))
            .context("recorder: cannot open the bus")?;
        let subs = Subs::open(&bus, opts.log_acks)?;
        let ack = if lockstep {
            Some(bus.publisher_on::<LockstepAck>("recorder")?)
        } else {
            None
        };
        let epoch = if lockstep {
            Epoch::Fixed(0)
        } else {
            Epoch::FirstArmedTruth
        };
        let csv_path = run_dir.trajectory_csv();
        let mut csv = AppendFile::create(&csv_path, TRAJECTORY_FILE, health.clone())
            .with_context(|| format!("cannot create {}", csv_path.display()))?;
        let mut header = Vec::new();
        TrajectoryRecorder::write_csv_header(&mut header)?;
        csv.append(&header, 1);
        let sp = cfg.setpoint_m();
        Ok(Self {
            subs,
            ack,
            step_ns: cfg.step_ns(),
            keep: if lockstep {
                KEEP_TRUTHS_LOCKSTEP
            } else {
                KEEP_TRUTHS_REALTIME
            },
            period: if lockstep {
                DRAIN_PERIOD_LOCKSTEP
            } else {
                DRAIN_PERIOD_REALTIME
            },
            log_tx: Some(log_tx),
            batch: Vec::with_capacity(BATCH_CAPACITY),
            aligned: Some(AlignedRecorder::new(
                TrajectoryRecorder::for_config(cfg),
                epoch,
            )),
            csv,
            csv_buf: Vec::new(),
            summary_path: run_dir.summary_json(),
            next_summary_ns: now_ns() + SUMMARY_PERIOD_NS,
            health,
            log_acks: opts.log_acks,
            state: Live {
                chi_d: [sp.x, sp.y, sp.z],
                ..Live::default()
            },
            pending_statuses: Vec::new(),
            pending_rejects: Vec::new(),
            live,
            _bus: bus,
        })
    }

    /// Drain on the timer until stopped, then once more; finish the files.
    fn run(&mut self, stop: &AtomicBool) -> anyhow::Result<RecorderEnd> {
        loop {
            let last = stop.load(Ordering::Relaxed);
            self.cycle()?;
            if last {
                break;
            }
            std::thread::sleep(self.period);
        }
        let aligned = self.aligned.take().context("recorder state lost")?;
        let mut traj = aligned.finish();
        self.stream_rows(&mut traj);
        let summary = *traj.summary();
        self.write_summary(&summary);
        self.state.rows = traj.row_count();
        self.publish_live();
        self.log_tx = None; // closes the channel: the writer finishes the file
        Ok(RecorderEnd {
            summary,
            rows: traj.row_count(),
        })
    }

    /// One batch: drain, advance the trajectory, ack (lockstep), stream.
    fn cycle(&mut self) -> anyhow::Result<()> {
        let drained = self.drain()?;
        if let Some(a) = self.aligned.as_mut() {
            a.advance(self.keep);
        }
        if drained > 0
            && let (Some(ack), Some(t)) = (self.ack.as_mut(), self.state.newest_truth)
        {
            let _ = ack.publish(&LockstepAck {
                header: Header {
                    stamp_ns: t.header.stamp_ns,
                    ..Header::default()
                },
                tick: t.header.stamp_ns / self.step_ns,
                process: process_id::LAUNCHER,
                flags: 0,
            });
        }
        if let Some(mut a) = self.aligned.take() {
            self.stream_rows(a.recorder_mut());
            self.state.flight_t_ns = a.latest_time_ns();
            self.state.rows = a.recorder().row_count();
            let now = now_ns();
            if now >= self.next_summary_ns {
                self.write_summary(&a.recorder().summary_so_far());
                self.next_summary_ns = now + SUMMARY_PERIOD_NS;
            }
            self.aligned = Some(a);
        }
        self.state.lost_by_topic = self.subs.lost_by_topic();
        self.publish_live();
        Ok(())
    }

    fn publish_live(&mut self) {
        if let Ok(mut l) = self.live.lock() {
            l.statuses.clone_from(&self.state.statuses);
            l.newest_truth = self.state.newest_truth;
            l.chi_d = self.state.chi_d;
            l.last_applied = self.state.last_applied;
            l.flight_t_ns = self.state.flight_t_ns;
            l.rows = self.state.rows;
            l.acks_seen = self.state.acks_seen;
            l.lost_by_topic.clone_from(&self.state.lost_by_topic);
            // Status events are tallied in the shared reliability (the
            // launcher adds its own process events there too).
            for st in self.pending_statuses.drain(..) {
                if let Some(ev) = l.reliability.on_status(&st) {
                    self.batch.push(Logged::Event(ev));
                }
            }
            for rc in self.pending_rejects.drain(..) {
                let ev = l.reliability.on_reject_counts(&rc);
                self.batch.push(Logged::Event(ev));
            }
        }
        self.send_batch();
    }

    /// Append the completed rows to trajectory.csv (one flushed write).
    fn stream_rows(&mut self, traj: &mut TrajectoryRecorder) {
        let rows = traj.take_rows();
        if rows.is_empty() {
            return;
        }
        self.csv_buf.clear();
        for r in &rows {
            // Writing into a Vec cannot fail.
            let _ = TrajectoryRecorder::write_csv_row(&mut self.csv_buf, r);
        }
        self.csv.append(&self.csv_buf, rows.len() as u64);
    }

    /// Rewrite summary.json atomically; a failure keeps the previous one.
    fn write_summary(&self, s: &Summary) {
        let r = TrajectoryRecorder::summary_json_bytes(s)
            .map_err(std::io::Error::other)
            .and_then(|b| write_atomic(&self.summary_path, &b));
        if let Err(e) = r {
            self.health.fail(SUMMARY_FILE, &e.to_string(), now_ns(), 1);
        }
    }

    fn send_batch(&mut self) {
        if self.batch.is_empty() {
            return;
        }
        let b = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH_CAPACITY));
        if let Some(tx) = &self.log_tx
            && tx.send(b).is_err()
        {
            self.log_tx = None; // the writer is gone; its failure is in DataHealth
        }
    }

    /// Drain every topic: truth first, so every setpoint/command stamped at
    /// or before a drained truth's predecessor has been drained too.
    fn drain(&mut self) -> anyhow::Result<usize> {
        let n = self.drain_control()?;
        while let Some(m) = self.subs.request.receive()? {
            self.batch.push(Logged::Position(m));
        }
        while let Some(m) = self.subs.applied.receive()? {
            self.batch.push(Logged::Position(m));
            if let Some(a) = self.aligned.as_mut() {
                a.push_position_setpoint(&m);
            }
            self.state.chi_d = m.position_m;
            self.state.last_applied = Some(m);
        }
        while let Some(m) = self.subs.status.receive()? {
            self.batch.push(Logged::Status(Box::new(m)));
            self.state.statuses.insert(m.process, m);
            self.pending_statuses.push(m);
        }
        while let Some(m) = self.subs.rejects.receive()? {
            self.pending_rejects.push(m);
        }
        for i in 0..self.subs.acks.len() {
            while let Some(m) = self.subs.acks[i].receive()? {
                self.state.acks_seen += 1;
                if self.log_acks {
                    self.batch.push(Logged::Ack(m));
                }
            }
        }
        Ok(n)
    }

    /// The control-path topics (truth first); returns the truths drained.
    fn drain_control(&mut self) -> anyhow::Result<usize> {
        let mut n = 0;
        while let Some(t) = self.subs.truth.receive()? {
            self.batch.push(Logged::Truth(t));
            if let Some(a) = self.aligned.as_mut() {
                a.push_truth(&t);
            }
            self.state.newest_truth = Some(t);
            n += 1;
        }
        while let Some(m) = self.subs.imu.receive()? {
            self.batch.push(Logged::Imu(m));
        }
        while let Some(m) = self.subs.pose.receive()? {
            self.batch.push(Logged::Pose(m));
        }
        while let Some(m) = self.subs.gps.receive()? {
            self.batch.push(Logged::Gps(m));
        }
        while let Some(m) = self.subs.setpoint.receive()? {
            self.batch.push(Logged::Setpoint(m));
            if let Some(a) = self.aligned.as_mut() {
                a.push_setpoint(&m);
            }
        }
        while let Some(m) = self.subs.command.receive()? {
            self.batch.push(Logged::Command(m));
            if let Some(a) = self.aligned.as_mut() {
                a.push_command(&m);
            }
        }
        Ok(n)
    }
}
