//! [`BenchPlan`]: what `kestrel bench` measures (the CLI options as a struct).

use kestrel_bus::WaitStrategy;
use kestrel_rt::RtSettings;

/// Which real-time configurations to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RtChoice {
    /// Default scheduler, no pinning.
    Off,
    /// SCHED_FIFO at [`BenchPlan::priority`] and pinning to [`BenchPlan::cpus`]
    /// where permitted (refusals are reported, not fatal).
    On,
    /// Every run once without and once with real-time settings.
    Both,
}

/// One run of the stack: a wait strategy and an RT on/off choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RunSpec {
    /// How the processes wait for messages.
    pub wait_strategy: WaitStrategy,
    /// Whether SCHED_FIFO / pinning are requested.
    pub rt: bool,
}

impl RunSpec {
    /// Stable key of the run, e.g. `"poll"`, `"event.rt"`, `"sleep_spin"`.
    pub fn key(&self) -> String {
        let w = wait_key(self.wait_strategy);
        if self.rt {
            format!("{w}.rt")
        } else {
            w.to_string()
        }
    }
}

/// Stable name of a wait strategy: `"event"`, `"poll"`, `"sleep_spin"`.
pub fn wait_key(w: WaitStrategy) -> &'static str {
    match w {
        WaitStrategy::Event => "event",
        WaitStrategy::Poll => "poll",
        WaitStrategy::SleepSpin { .. } => "sleep_spin",
    }
}

/// A field of [`BenchPlan`] outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("bench plan: {field} = {value}: {allowed}")]
pub struct PlanError {
    /// The field, e.g. `"duration_s"`.
    pub field: &'static str,
    /// Its value, formatted.
    pub value: String,
    /// What is allowed.
    pub allowed: &'static str,
}

/// What `kestrel bench` measures. JSON (`config` in the report) uses these
/// field names; times in s, rates in Hz.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchPlan {
    /// Measured duration of each run and of each baseline, s (after warm-up).
    pub duration_s: f64,
    /// Warm-up discarded at the start of each run / baseline, s.
    pub warmup_s: f64,
    /// IMU (and fast-loop) rate of the stack, Hz; also the baselines' message rate.
    pub imu_rate_hz: f64,
    /// Camera (pose) rate of the stack, Hz.
    pub camera_rate_hz: f64,
    /// Wait strategies to run, in order (at least one).
    pub wait_strategies: Vec<WaitStrategy>,
    /// Real-time configurations to run.
    pub rt: RtChoice,
    /// CPUs to pin to when RT is on, in process order (io, attitude,
    /// guidance, vision; the baselines use the first two for parent/peer).
    /// Empty = no pinning.
    pub cpus: Vec<usize>,
    /// SCHED_FIFO priority when RT is on, 1..=99.
    pub priority: u8,
    /// Run the raw-iceoryx2, UDS and UDP baselines.
    pub baselines: bool,
}

impl Default for BenchPlan {
    /// 10 s per run, 1 s warm-up, IMU 1 kHz, camera 50 Hz, all three wait
    /// strategies (sleep_spin with a 200 µs spin), RT off, no pinning,
    /// priority 80, baselines on.
    fn default() -> Self {
        Self {
            duration_s: 10.0,
            warmup_s: 1.0,
            imu_rate_hz: 1000.0,
            camera_rate_hz: 50.0,
            wait_strategies: vec![
                WaitStrategy::Event,
                WaitStrategy::Poll,
                WaitStrategy::SleepSpin { spin_us: 200 },
            ],
            rt: RtChoice::Off,
            cpus: Vec::new(),
            priority: 80,
            baselines: true,
        }
    }
}

fn err(field: &'static str, value: impl ToString, allowed: &'static str) -> PlanError {
    PlanError {
        field,
        value: value.to_string(),
        allowed,
    }
}

impl BenchPlan {
    /// Check every field (see each field's docs).
    pub fn validate(&self) -> Result<(), PlanError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(self.duration_s) || self.duration_s > 86_400.0 {
            return Err(err("duration_s", self.duration_s, "a number in (0, 86400]"));
        }
        if !(self.warmup_s.is_finite() && (0.0..=3600.0).contains(&self.warmup_s)) {
            return Err(err("warmup_s", self.warmup_s, "a number in [0, 3600]"));
        }
        if !pos(self.imu_rate_hz) || self.imu_rate_hz > 100_000.0 {
            return Err(err(
                "imu_rate_hz",
                self.imu_rate_hz,
                "a number in (0, 100000]",
            ));
        }
        if !pos(self.camera_rate_hz) || self.camera_rate_hz > self.imu_rate_hz {
            return Err(err(
                "camera_rate_hz",
                self.camera_rate_hz,
                "a number in (0, imu_rate_hz]",
            ));
        }
        if self.wait_strategies.is_empty() {
            return Err(err(
                "wait_strategies",
                "[]",
                "at least one of event, poll, sleep_spin",
            ));
        }
        if !(1..=99).contains(&self.priority) {
            return Err(err("priority", self.priority, "1..=99"));
        }
        // A CPU the OS refuses is reported per process by kestrel_rt::apply, not fatal.
        if self.cpus.len() > 4 {
            return Err(err(
                "cpus",
                format!("{:?}", self.cpus),
                "at most 4 CPU indices (io, attitude, guidance, vision)",
            ));
        }
        Ok(())
    }

    /// Every run to do, wait strategy major, RT off before on.
    pub fn runs(&self) -> Vec<RunSpec> {
        let rts: &[bool] = match self.rt {
            RtChoice::Off => &[false],
            RtChoice::On => &[true],
            RtChoice::Both => &[false, true],
        };
        self.wait_strategies
            .iter()
            .flat_map(|&w| {
                rts.iter().map(move |&rt| RunSpec {
                    wait_strategy: w,
                    rt,
                })
            })
            .collect()
    }

    /// Number of measured messages at `imu_rate_hz` over `duration_s`.
    pub fn samples(&self) -> u64 {
        (self.duration_s * self.imu_rate_hz).round().max(1.0) as u64
    }

    /// Number of warm-up messages at `imu_rate_hz` over `warmup_s`.
    pub fn warmup_samples(&self) -> u64 {
        (self.warmup_s * self.imu_rate_hz).round() as u64
    }

    /// The RT settings of process number `index` (0 io / baseline parent,
    /// 1 attitude / baseline peer, 2 guidance, 3 vision) when `rt` is on:
    /// SCHED_FIFO at `priority`, pinned to `cpus[index]` if given, mlockall.
    /// All off when `rt` is false.
    pub fn rt_settings(&self, rt: bool, index: usize) -> RtSettings {
        if !rt {
            return RtSettings::default();
        }
        RtSettings {
            rt_priority: Some(self.priority),
            cpu: self.cpus.get(index).copied(),
            mlockall: true,
            nice: None,
        }
    }
}
