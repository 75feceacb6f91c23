//! The **same-load baseline** of `kestrel bench`: a raw iceoryx2 io ⇄
//! attitude ping-pong that runs *in place of* the io and attitude processes
//! of a stack flight, while everything else of that flight (vision,
//! guidance, telemetry if configured, the launcher and its recorder) runs as
//! usual. Its round trip is what two raw hops cost under exactly the stack's
//! load, so "stack sensor→motor ÷ same-load two hops" is Kestrel's own share.
//!
//! # What runs
//! - **io's stand-in** ([`run_loaded_baseline`], a thread of the calling
//!   process, RT settings of io): paced on the plant's absolute deadlines
//!   ([`kestrel_rt::Pacer`]). At every plant tick it publishes a
//!   [`PlantTruth`] (the given hover state, stamped with the tick's deadline,
//!   armed) through Kestrel's typed publisher on the instance's
//!   `plant_truth` topic — vision takes its poses from it and guidance its
//!   setpoints from those poses, as in the stack run. At every IMU tick it
//!   first stamps `sent_ns` and publishes an [`ImuSample`] on the
//!   instance's `imu` topic with raw iceoryx2 ports
//!   ([`kestrel_bus::baseline::RawIoSide`], event notify in block mode); then
//!   it waits (raw listener) for the answer until [`LoadedConfig::receipt_guard_ns`]
//!   before the next plant deadline, like io's command wait, and goes on
//!   waiting after the next ticks until the next IMU sample is due. Same
//!   order as io: IMU sample, then truth, then the wait.
//! - **attitude's stand-in** (the peer process, [`crate::peer_main`] with
//!   `--stack-topics`, RT settings of attitude): receives each `ImuSample`
//!   and publishes an armed [`kestrel_bus::msg::ActuatorCommand`] on the
//!   instance's `actuator_command` topic at once (raw iceoryx2; receive time
//!   in `header.stamp_ns`, the sample in `header.source_*`).
//!
//! So the messages are the stack's (an `ImuSample` out, an
//! `ActuatorCommand` back: [`MESSAGE_BYTES`] and [`REPLY_BYTES`]), on the
//! stack's topics, and the recorder logs them, at the same rate, with the
//! same subscribers as in the stack run. What is missing is only Kestrel's
//! code on the control path: io's and attitude's nodes, drivers, typed ports
//! and bench hooks.
//!
//! One hop = the command's `header.stamp_ns` − `sent_ns`; two hops = the
//! answer's arrival − `sent_ns`. An answer not back when the next IMU sample
//! is due is lost. The first `warmup` samples are discarded. After the
//! measured samples io's stand-in goes on publishing truths for
//! [`LoadedConfig::tail_ns`] (no IMU), so the other processes demonstrably
//! ran past the measured window, then stops the peer.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kestrel_bus::baseline::RawIoSide;
use kestrel_bus::msg::{ActuatorCommand, ImuSample, PlantTruth};
use kestrel_bus::{Bus, BusOptions};
use kestrel_rt::{Pacer, RtSettings, monotonic_ns};

use crate::baseline::{
    BaselineError, BaselineResult, BaselineWait, MESSAGE_BYTES, PEER_EXIT_GRACE, PeerCommand,
    STOP_MARK, Transport, baseline_key, config_err, rt_args, spawn_peer,
};
use crate::histogram::LatencyHistogram;

/// How long io's stand-in keeps its publishers after the peer stopped.
const FINAL_LINGER: Duration = Duration::from_millis(30);
/// How often (plant ticks) io's stand-in checks that the peer still runs.
const PEER_CHECK_TICKS: u64 = 100;

/// Size of the answer (an `ActuatorCommand`), bytes.
pub const REPLY_BYTES: usize = core::mem::size_of::<ActuatorCommand>();

/// One same-load baseline measurement (see the module docs).
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    /// How both stand-ins wait: `Block` (events) or `Poll`.
    pub wait: BaselineWait,
    /// Bus options of io's stand-in: the stack's instance, root directory
    /// and event mode (the truth publisher notifies like io's when on).
    pub bus: BusOptions,
    /// Plant period, ns (≥ 1).
    pub plant_period_ns: u64,
    /// IMU period in plant ticks (≥ 1).
    pub imu_period_ticks: u64,
    /// Measured IMU samples (after warm-up), ≥ 1.
    pub samples: u64,
    /// Warm-up IMU samples, discarded (covers the other processes' start).
    pub warmup: u64,
    /// Truths published after the last measured sample, ns.
    pub tail_ns: u64,
    /// The answer wait ends this long before the next plant deadline, ns
    /// (io's `RECEIPT_GUARD_NS`).
    pub receipt_guard_ns: u64,
    /// The state published every tick (stamp, `seq` and
    /// `command_imu_stamp_ns` are filled in).
    pub truth: PlantTruth,
    /// The IMU sample sent every IMU tick (stamps, `seq` filled in).
    pub imu: ImuSample,
    /// RT settings of io's stand-in (a dedicated thread).
    pub parent_rt: RtSettings,
    /// RT settings of attitude's stand-in (the peer process).
    pub peer_rt: RtSettings,
    /// How to start the peer.
    pub peer: PeerCommand,
}

/// Result of [`run_loaded_baseline`].
#[derive(Debug, Clone)]
pub struct LoadedResult {
    /// The ping-pong's histograms (names `baseline.iceoryx2.<wait>.*`).
    pub baseline: BaselineResult,
    /// `[first measured send, last measured send or arrival]`, ns
    /// (`CLOCK_MONOTONIC`); `None` if nothing was measured.
    pub window_ns: Option<(u64, u64)>,
    /// Truths published.
    pub truths: u64,
    /// IMU samples sent (warm-up included).
    pub imu_sent: u64,
    /// Answers received (warm-up included).
    pub answers: u64,
}

fn validate(cfg: &LoadedConfig) -> Result<(), BaselineError> {
    if cfg.plant_period_ns == 0 {
        return Err(config_err("plant_period_ns", 0, "at least 1 ns"));
    }
    if cfg.imu_period_ticks == 0 {
        return Err(config_err("imu_period_ticks", 0, "at least 1"));
    }
    if cfg.samples == 0 {
        return Err(config_err("samples", 0, "at least 1"));
    }
    for (field, rt) in [("parent_rt", &cfg.parent_rt), ("peer_rt", &cfg.peer_rt)] {
        if rt.validate().is_err() {
            return Err(config_err(
                field,
                format!("{rt:?}"),
                "rt_priority in 1..=99",
            ));
        }
    }
    Ok(())
}

/// Run the same-load baseline (see the module docs) on a dedicated thread:
/// start attitude's stand-in, run io's, stop and reap the peer. Stops early
/// (with what was measured, `interrupted` set) once `abort` is set or on
/// SIGINT/SIGTERM.
///
/// # Errors
/// Bad configuration, the peer failed to start or died, a bus error.
pub fn run_loaded_baseline(
    cfg: &LoadedConfig,
    abort: &AtomicBool,
) -> Result<LoadedResult, BaselineError> {
    validate(cfg)?;
    std::thread::scope(|s| {
        s.spawn(|| run_io_stand_in(cfg, abort))
            .join()
            .unwrap_or_else(|_| Err(BaselineError::Peer("measuring thread panicked".into())))
    })
}

fn run_io_stand_in(cfg: &LoadedConfig, abort: &AtomicBool) -> Result<LoadedResult, BaselineError> {
    let events = cfg.wait == BaselineWait::Block;
    let bus = Bus::open(&cfg.bus)?;
    let mut link = RawIoSide::open(&bus, events)?;
    let publish_err = |e: &dyn std::fmt::Display| BaselineError::Publish {
        topic: "plant_truth",
        reason: e.to_string(),
    };
    let mut truth_pub = bus.publisher::<PlantTruth>().map_err(|e| publish_err(&e))?;

    let mut peer_args: Vec<String> = vec![
        "--transport".into(),
        Transport::Iceoryx2.key().into(),
        "--wait".into(),
        cfg.wait.key().into(),
        "--stack-topics".into(),
        "--instance".into(),
        cfg.bus.instance.clone(),
    ];
    if let Some(d) = &cfg.bus.root_dir {
        let d = d
            .to_str()
            .ok_or_else(|| config_err("bus.root_dir", d.display(), "a UTF-8 directory path"))?;
        peer_args.extend(["--root-dir".into(), d.to_string()]);
    }
    peer_args.extend(rt_args(&cfg.peer_rt));
    let (mut guard, peer_pid, ready) = spawn_peer(&cfg.peer, &peer_args)?;
    // After the spawn (a child of a SCHED_FIFO / pinned thread would inherit both).
    let parent_rt = kestrel_rt::apply(&cfg.parent_rt).to_string();
    // io's waits run with 1 ns timer slack in bench mode; so do these.
    // SAFETY: PR_SET_TIMERSLACK only changes the calling thread's timer
    // slack; no memory is passed.
    let _ = unsafe {
        libc::prctl(
            libc::PR_SET_TIMERSLACK,
            crate::timer::TIMER_SLACK_NS as libc::c_ulong,
        )
    };

    let stem = format!("baseline.{}", baseline_key(Transport::Iceoryx2, cfg.wait));
    let mut one_hop = LatencyHistogram::new(format!("{stem}.one_hop"))?;
    let mut two_hop = LatencyHistogram::new(format!("{stem}.two_hop"))?;
    let period = cfg.plant_period_ns;
    let total = cfg.warmup + cfg.samples;
    let tail_ticks = cfg.tail_ns.div_ceil(period);
    let mut pacer = Pacer::new(period, monotonic_ns() + period)
        .map_err(|_| config_err("plant_period_ns", period, "a period of at least 1 ns"))?;
    let mut truth = cfg.truth;
    let mut imu = cfg.imu;
    // IMU sample k (0-based) goes out with seq k + 1: the recorder's
    // subscriber sees an unbroken sequence.
    let mut sent: u64 = 0;
    let mut next_imu_tick: u64 = 0;
    // (k, sent_ns) of the sample whose answer is awaited.
    let mut pending: Option<(u64, u64)> = None;
    let mut window: Option<(u64, u64)> = None;
    let (mut truths, mut answers) = (0u64, 0u64);
    let mut tail_end: Option<u64> = None;
    let mut interrupted = false;
    loop {
        let tick = pacer.wait_next();
        if abort.load(Ordering::Relaxed) || kestrel_bus::termination_requested() {
            interrupted = true;
            break;
        }
        if tail_end.is_some_and(|e| tick.index >= e) {
            break;
        }
        if tail_end.is_none() && tick.index >= next_imu_tick {
            if let Some((k, _)) = pending.take()
                && k >= cfg.warmup
            {
                one_hop.record_lost(1);
                two_hop.record_lost(1);
            }
            if sent == total {
                tail_end = Some(tick.index + tail_ticks);
            } else {
                let k = sent;
                let sent_ns = monotonic_ns();
                imu.header.seq = k + 1;
                imu.header.stamp_ns = sent_ns;
                imu.header.source_stamp_ns = tick.deadline_ns;
                imu.publish_ns = sent_ns;
                link.send(&imu)?;
                sent += 1;
                pending = Some((k, sent_ns));
                if k >= cfg.warmup {
                    let w = window.get_or_insert((sent_ns, sent_ns));
                    w.1 = w.1.max(sent_ns);
                }
                next_imu_tick = (tick.index / cfg.imu_period_ticks + 1) * cfg.imu_period_ticks;
            }
        }
        truth.header.stamp_ns = tick.deadline_ns;
        truth_pub.publish(&truth).map_err(|e| publish_err(&e))?;
        truths += 1;
        // The answer wait, until the guard before the next plant deadline.
        let until = pacer
            .next_deadline_ns()
            .saturating_sub(cfg.receipt_guard_ns);
        while let Some((k, sent_ns)) = pending {
            let Some(c) = link.try_receive()? else {
                let now = monotonic_ns();
                if now >= until {
                    break;
                }
                link.wait(until - now)?;
                continue;
            };
            let back_ns = monotonic_ns();
            if c.header.seq != k + 1 {
                continue; // a stale answer to a lost sample
            }
            answers += 1;
            pending = None;
            truth.command_imu_stamp_ns = c.header.source_stamp_ns;
            if k >= cfg.warmup {
                one_hop.record_interval(sent_ns, c.header.stamp_ns);
                two_hop.record_interval(sent_ns, back_ns);
                if let Some(w) = window.as_mut() {
                    w.1 = w.1.max(back_ns);
                }
            }
        }
        if tick.index % PEER_CHECK_TICKS == 0 && matches!(guard.0.try_wait(), Ok(Some(_))) {
            return Err(BaselineError::Peer(format!(
                "peer {peer_pid} exited during the measurement"
            )));
        }
    }
    // Stop attitude's stand-in: the next sample in sequence, marked.
    imu.header.seq = sent + 1;
    imu.header.stamp_ns = monotonic_ns();
    imu.reserved = STOP_MARK;
    let _ = link.send(&imu);
    let t_end = monotonic_ns() + PEER_EXIT_GRACE.as_nanos() as u64;
    while !matches!(guard.0.try_wait(), Ok(Some(_))) && monotonic_ns() < t_end {
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(guard); // kills and reaps if the grace period passed
    // Samples vanish with their publisher: give the subscribers (the
    // recorder drains every 10 ms) time to take the last ones.
    std::thread::sleep(FINAL_LINGER);
    drop(link);
    drop(truth_pub);
    drop(bus);
    Ok(LoadedResult {
        baseline: BaselineResult {
            transport: Transport::Iceoryx2,
            wait: cfg.wait,
            rate_hz: 1e9 / (period * cfg.imu_period_ticks) as f64,
            message_bytes: MESSAGE_BYTES,
            one_hop,
            two_hop,
            peer_pid,
            parent_rt,
            peer_rt_applied: ready.rt_applied,
            interrupted,
        },
        window_ns: window,
        truths,
        imu_sent: sent,
        answers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> LoadedConfig {
        LoadedConfig {
            wait: BaselineWait::Block,
            bus: BusOptions::new("kbench-unit", "bench_io"),
            plant_period_ns: 1_000_000,
            imu_period_ticks: 2,
            samples: 10,
            warmup: 0,
            tail_ns: 0,
            receipt_guard_ns: 20_000,
            truth: PlantTruth::default(),
            imu: ImuSample::default(),
            parent_rt: RtSettings::default(),
            peer_rt: RtSettings::default(),
            peer: PeerCommand {
                program: "/nonexistent".into(),
                args: vec![],
            },
        }
    }

    #[test]
    fn config_is_validated() {
        let never = AtomicBool::new(false);
        for (f, field) in [
            (
                (|c: &mut LoadedConfig| c.plant_period_ns = 0) as fn(&mut LoadedConfig),
                "plant_period_ns",
            ),
            (|c| c.imu_period_ticks = 0, "imu_period_ticks"),
            (|c| c.samples = 0, "samples"),
        ] {
            let mut c = cfg();
            f(&mut c);
            match run_loaded_baseline(&c, &never) {
                Err(BaselineError::Config { field: got, .. }) => assert_eq!(got, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
