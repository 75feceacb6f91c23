//! Hop and loop recording for `kestrel bench` (issue 5), active only when a
//! process is started with `--bench-dir DIR` (the launcher passes it for
//! `kestrel bench`; `kestrel fly` never does, so ordinary flights are
//! untouched).
//!
//! Each process owns one [`BenchHooks`] holding a preallocated
//! [`HopRecorder`]; every `on_*` / `loop_*` method is allocation-, lock- and
//! log-free. At exit [`BenchHooks::finish`] writes the histograms
//! (`DIR/<name>.hlog`), the loop counters (`DIR/loop.<process>.json`) and
//! the RT outcome (`DIR/rt.<process>.json`, [`RtFile`]).
//!
//! # What is measured (all `CLOCK_MONOTONIC` ns)
//! In bench mode the publishers stamp the *actual publish time* into the
//! field each hop starts from (in ordinary realtime flights these fields hold
//! the nominal tick time instead):
//! `ImuSample.publish_ns` (io), `ActuatorCommand.header.stamp_ns` (attitude),
//! `AttitudeSetpoint.header.stamp_ns` (guidance), `PoseSample.receive_ns`
//! (vision). Consequence: a bench run's `trajectory.csv` may associate a
//! command or setpoint with the next plant row (the bench does not use it).
//!
//! | histogram | recorded by | from | to |
//! |---|---|---|---|
//! | `hop.imu_to_attitude` | attitude | `ImuSample.publish_ns` | receipt |
//! | `hop.setpoint_to_attitude` | attitude | `AttitudeSetpoint.header.stamp_ns` | first control step using it (next IMU sample) |
//! | `hop.actuator_to_io` | io | `ActuatorCommand.header.stamp_ns` | receipt |
//! | `e2e.sensor_to_motor` | io | `ImuSample.header.stamp_ns` (measurement, via `ActuatorCommand.header.source_stamp_ns`) | io takes the command |
//! | `e2e.camera_to_motor` | io | pose capture (`ActuatorCommand.pose_stamp_ns`) | io takes the first command using that pose |
//! | `hop.pose_to_guidance` | guidance | `PoseSample.receive_ns` | receipt |
//! | `loop.<process>.*` | each | see [`HopRecorder::with_loop`] | |
//! | `stage.*` | attitude + io, joined by `kestrel bench` | see [`kestrel_bench::stages`] | |
//!
//! For the stage breakdown attitude logs `[imu seq, measured, io publish,
//! wake, law done, publish]` per command and io `[imu seq, measured,
//! attitude publish, io wake, apply]` per command it takes (preallocated
//! [`StampLog`]s, `stages.<process>.csv` at exit). A wake is clamped to the
//! sample's publish time when the sample landed while the process was
//! already awake (it did not have to wake for it).
//!
//! "io takes the command": in bench mode io waits for commands between its
//! plant ticks with the exact-deadline waiter of the run's wait strategy
//! (`crate::driver::realtime::run_owner`) and stamps each when it sees it —
//! the moment a hardware backend would write it to the ESCs. The sim backend
//! still holds it until its next plant step, exactly as in an ordinary flight
//! (the held commands are applied at the same point, in the same order), so
//! the simulated dynamics are unchanged.

use crate::process::Role;
use anyhow::Context;
use kestrel_bench::stages::{DEFAULT_CAPACITY, StampLog};
use kestrel_bench::{HopId, HopRecorder};
use kestrel_bus::msg::ActuatorCommand;
use kestrel_rt::{RtReport, Tick, cpu_time_ns};
use std::path::{Path, PathBuf};

/// Content of `DIR/rt.<process>.json`: the process's RT outcome.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RtFile {
    /// Whether any RT setting (SCHED_FIFO, CPU, mlockall) was requested.
    pub requested: bool,
    /// Every requested setting was applied.
    pub applied: bool,
    /// `kestrel_rt::RtReport`'s one-line description.
    pub detail: String,
}

/// File name of a process's RT outcome in a bench directory.
pub fn rt_file(process: &str) -> String {
    format!("rt.{process}.json")
}

/// The bench recorder of one process (see the module docs).
#[derive(Debug)]
pub struct BenchHooks {
    rec: HopRecorder,
    dir: PathBuf,
    /// Nothing is recorded before this time (warm-up), ns.
    from_ns: u64,
    period_ns: u64,
    /// Thread CPU time at the end of the previous iteration (0: none yet).
    cpu_prev_end_ns: u64,
    tick: Option<Tick>,
    event_index: u64,
    last_pose_stamp_ns: u64,
    pending_setpoint_ns: u64,
    rt: RtFile,
    /// attitude: per-command stamps (stage breakdown).
    attitude_log: Option<StampLog<6>>,
    /// io: per-command stamps (stage breakdown).
    io_log: Option<StampLog<5>>,
    /// attitude: `[seq, measured, io publish, wake]` of the newest ImuSample.
    pending_imu: [u64; 4],
    /// io: when its last wait (plant tick or command wait) returned, ns.
    last_wake_ns: u64,
}

impl BenchHooks {
    /// Hooks of `role` writing to `dir` (created), recording hops after
    /// `warmup_s` s from now, with loop timing at `rate_hz` (Hz).
    ///
    /// # Errors
    /// `dir` cannot be created, or `rate_hz` / the process name is invalid.
    pub fn new(
        role: Role,
        dir: &Path,
        warmup_s: f64,
        rate_hz: f64,
        rt: &RtReport,
    ) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the bench directory {}", dir.display()))?;
        let hops: &[HopId] = match role {
            Role::Io => &[
                HopId::ActuatorToIo,
                HopId::SensorToMotor,
                HopId::CameraToMotor,
            ],
            Role::Attitude => &[HopId::ImuToAttitude, HopId::SetpointToAttitude],
            Role::Guidance => &[HopId::PoseToGuidance],
            Role::Vision | Role::Telemetry => &[],
        };
        let rec = HopRecorder::new(role.name(), hops)?.with_loop(rate_hz)?;
        if role == Role::Io {
            // io's waits for commands between ticks: no 50 µs default timer slack.
            // SAFETY: PR_SET_TIMERSLACK only changes the calling thread's
            // timer slack; no memory is passed.
            let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
            if rc != 0 {
                tracing::debug!("cannot set the timer slack");
            }
        }
        let warmup_ns = if warmup_s.is_finite() && warmup_s > 0.0 {
            (warmup_s * 1e9) as u64
        } else {
            0
        };
        let r = rt.requested;
        Ok(Self {
            rec,
            dir: dir.to_path_buf(),
            from_ns: kestrel_bus::now_ns().saturating_add(warmup_ns),
            period_ns: (1e9 / rate_hz).round() as u64,
            cpu_prev_end_ns: 0,
            tick: None,
            event_index: 0,
            last_pose_stamp_ns: 0,
            pending_setpoint_ns: 0,
            rt: RtFile {
                requested: r.rt_priority.is_some() || r.cpu.is_some() || r.mlockall,
                applied: rt.all_applied(),
                detail: rt.to_string(),
            },
            attitude_log: (role == Role::Attitude)
                .then(|| StampLog::with_capacity(DEFAULT_CAPACITY)),
            io_log: (role == Role::Io).then(|| StampLog::with_capacity(DEFAULT_CAPACITY)),
            pending_imu: [0; 4],
            last_wake_ns: 0,
        })
    }

    /// Record hop `id` with loss detection from `seq` (after the warm-up).
    #[inline]
    fn hop_seq(&mut self, id: HopId, seq: u64, from_ns: u64, to_ns: u64) {
        if to_ns >= self.from_ns {
            self.rec.record_hop_seq(id, seq, from_ns, to_ns);
        }
    }

    /// Record hop `id` (after the warm-up).
    #[inline]
    fn hop(&mut self, id: HopId, from_ns: u64, to_ns: u64) {
        if to_ns >= self.from_ns {
            self.rec.record_hop(id, from_ns, to_ns);
        }
    }

    /// attitude: an `ImuSample` (`seq`, published at `publish_ns`) received at `now`.
    #[inline]
    pub fn on_imu(&mut self, seq: u64, publish_ns: u64, now: u64) {
        self.hop_seq(HopId::ImuToAttitude, seq, publish_ns, now);
    }

    /// attitude: a new `AttitudeSetpoint` stamped `stamp_ns` was received; it
    /// is "used" at the next [`on_control_step`](Self::on_control_step).
    #[inline]
    pub fn on_setpoint(&mut self, stamp_ns: u64) {
        self.pending_setpoint_ns = stamp_ns;
    }

    /// attitude: a control step ran at `now` (with the newest setpoint).
    #[inline]
    pub fn on_control_step(&mut self, now: u64) {
        if self.pending_setpoint_ns != 0 {
            let s = self.pending_setpoint_ns;
            self.pending_setpoint_ns = 0;
            self.hop(HopId::SetpointToAttitude, s, now);
        }
    }

    /// attitude: the step's trigger `ImuSample` (`seq`, measured at
    /// `measured_ns`, published at `publish_ns`) was read after a wake at `now`.
    #[inline]
    pub fn on_attitude_input(&mut self, seq: u64, measured_ns: u64, publish_ns: u64, now: u64) {
        self.pending_imu = [seq, measured_ns, publish_ns, now.max(publish_ns)];
    }

    /// attitude: the command answering IMU sample `imu_seq` was computed
    /// (law + mixer returned) at `done_ns` and is published at `publish_ns`.
    #[inline]
    pub fn on_attitude_publish(&mut self, imu_seq: u64, done_ns: u64, publish_ns: u64) {
        let [seq, measured, io_publish, wake] = self.pending_imu;
        if seq == imu_seq
            && publish_ns >= self.from_ns
            && let Some(log) = self.attitude_log.as_mut()
        {
            log.push([seq, measured, io_publish, wake, done_ns, publish_ns]);
        }
    }

    /// io: its wait for commands returned at `now`.
    #[inline]
    pub fn on_io_wake(&mut self, now: u64) {
        self.last_wake_ns = now;
        self.on_wake(now);
    }

    /// The loop woke at `now` (a wait returned): counted after the warm-up.
    #[inline]
    pub fn on_wake(&mut self, now: u64) {
        if now >= self.from_ns {
            self.rec.record_wake(now);
        }
    }

    /// io: took command `c` at `now`.
    #[inline]
    pub fn on_command(&mut self, c: &ActuatorCommand, now: u64) {
        self.hop_seq(HopId::ActuatorToIo, c.header.seq, c.header.stamp_ns, now);
        if c.armed != 0 && c.header.source_stamp_ns != 0 {
            self.hop(HopId::SensorToMotor, c.header.source_stamp_ns, now);
            if now >= self.from_ns
                && let Some(log) = self.io_log.as_mut()
            {
                let publish = c.header.stamp_ns;
                log.push([
                    c.header.source_seq,
                    c.header.source_stamp_ns,
                    publish,
                    self.last_wake_ns.max(publish),
                    now,
                ]);
            }
        }
        if c.pose_stamp_ns != 0 && c.pose_stamp_ns > self.last_pose_stamp_ns {
            self.last_pose_stamp_ns = c.pose_stamp_ns;
            self.hop(HopId::CameraToMotor, c.pose_stamp_ns, now);
        }
    }

    /// guidance: a `PoseSample` (`seq`, produced at `receive_ns`) received at `now`.
    #[inline]
    pub fn on_pose(&mut self, seq: u64, receive_ns: u64, now: u64) {
        self.hop_seq(HopId::PoseToGuidance, seq, receive_ns, now);
    }

    /// Start of a paced loop iteration (io: the pacer's tick). Reads no
    /// clock: this runs on the measured path (the thread CPU clock is a
    /// system call of 1–3 µs on this VM, see [`loop_end`](Self::loop_end)).
    #[inline]
    pub fn loop_begin(&mut self, tick: Tick) {
        self.last_wake_ns = tick.deadline_ns.saturating_add(tick.late_ns);
        self.tick = Some(tick);
    }

    /// Start of an input-driven loop iteration: the input was due at
    /// `due_ns` and the process woke at `now`; `missed` inputs were skipped.
    #[inline]
    pub fn loop_begin_event(&mut self, due_ns: u64, now: u64, missed: u64) {
        let late_ns = now.saturating_sub(due_ns);
        self.event_index += 1 + missed;
        self.loop_begin(Tick {
            index: self.event_index,
            deadline_ns: now - late_ns,
            late_ns,
            overrun: late_ns >= self.period_ns || missed > 0,
            missed,
        });
    }

    /// End of the iteration begun by `loop_begin*`: records it (after the
    /// warm-up) with the thread CPU time of the whole cycle, from the end of
    /// the previous iteration to this one (its wait included: a spinning wait
    /// counts, a blocked one does not). The CPU clock is read here only, off
    /// the sensor→motor path: read at the iteration's start it added a
    /// system call (1–3 µs on this VM) to attitude's and io's stages.
    #[inline]
    pub fn loop_end(&mut self) {
        if let Some(t) = self.tick.take() {
            let cpu_now = cpu_time_ns();
            let prev = core::mem::replace(&mut self.cpu_prev_end_ns, cpu_now);
            if t.deadline_ns >= self.from_ns && prev != 0 {
                self.rec.record_loop(&t, cpu_now.saturating_sub(prev));
            }
        }
    }

    /// At exit: write the histograms, loop counters and RT outcome to the
    /// bench directory. Returns the files written.
    ///
    /// # Errors
    /// A file cannot be written.
    pub fn finish(&self) -> anyhow::Result<Vec<PathBuf>> {
        let mut files = self.rec.write_to(&self.dir)?;
        let process = self.rec.process();
        let logs = [
            self.attitude_log
                .as_ref()
                .map(|l| l.write_csv(&self.dir, process)),
            self.io_log
                .as_ref()
                .map(|l| l.write_csv(&self.dir, process)),
        ];
        for r in logs.into_iter().flatten() {
            files.push(r.with_context(|| format!("cannot write the stage log of {process}"))?);
        }
        let path = self.dir.join(rt_file(self.rec.process()));
        std::fs::write(&path, serde_json::to_string_pretty(&self.rt)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        files.push(path);
        Ok(files)
    }
}

/// Read every `rt.<process>.json` of a bench directory: process → outcome.
pub fn read_rt_files(dir: &Path) -> std::collections::BTreeMap<String, RtFile> {
    let mut out = std::collections::BTreeMap::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in rd.flatten() {
        let p = e.path();
        let Some(name) = p.file_name().and_then(|f| f.to_str()) else {
            continue;
        };
        let Some(process) = name
            .strip_prefix("rt.")
            .and_then(|s| s.strip_suffix(".json"))
        else {
            continue;
        };
        if let Ok(text) = std::fs::read_to_string(&p)
            && let Ok(r) = serde_json::from_str::<RtFile>(&text)
        {
            out.insert(process.to_string(), r);
        }
    }
    out
}
