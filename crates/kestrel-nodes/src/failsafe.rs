//! Failsafe logic shared by the nodes and their processes: the event type the
//! processes log, a fixed-size event queue, the safe output, the attitude
//! node's landing failsafe parameters, io's [`CommandWatchdog`] and guidance's
//! [`VisionMonitor`].
//!
//! | trigger | node | timeout | action | recovery |
//! |---|---|---|---|---|
//! | setpoint stale (stamp older than timeout at the IMU's publish time) or a LAND setpoint | attitude | `setpoint_timeout_ms` | **landing**: Rd = Rz(ψ last), Ωd = 0, T = ratio·m g until the descent rate is reached (from rest), then m g | a fresh NORMAL setpoint |
//! | ground contact while landing | attitude | — | **disarm** (`disarm_on_ground`) | [`crate::AttitudeNode::rearm`] only |
//! | IMU stale (no sample, or sample older than the timeout) | attitude | `imu_timeout_ms` | safe output | a fresh IMU sample |
//! | command stale | io | `command_timeout_ms` | safe output (sim: the vehicle falls) | a new command |
//! | no accepted pose | guidance | `vision_timeout_ms` | **hold**: the last setpoint re-stamped (mode FAILSAFE, Ωd = 0) | a valid pose (the law restarts, q = ξ) |
//! | hold expired | guidance | `vision_hold_ms` | **LAND** setpoints ([`SETPOINT_MODE_LAND`]): attitude lands | a valid pose |
//! | operator LAND | guidance → attitude | — | χd ramps down at `descent_rate_mps` ([`SETPOINT_MODE_LAND_DESCENT`]); ground contact or the land detector ([`SETPOINT_MODE_TOUCHDOWN`]) → **disarm** | a new setpoint cancels the descent |
//!
//! Nothing here allocates; times are integer ns in the node's own time base.

use kestrel_bus::msg::{ActuatorCommand, Header, mode, process_id};
use kestrel_config::{SafeOutput, StackConfig};
use std::fmt;

/// `AttitudeSetpoint::mode` of a guidance LAND request: attitude's landing
/// failsafe takes over. The bus has no dedicated LAND mode yet, so guidance
/// uses [`mode::STOPPING`] ("the flight is ending"); hold setpoints use
/// [`mode::FAILSAFE`] and are tracked like normal ones.
pub const SETPOINT_MODE_LAND: u32 = mode::STOPPING;

/// `AttitudeSetpoint::mode` of guidance's operator LAND descent
/// ([`crate::GuidanceNode::request_land`]): a normal, closed-loop setpoint
/// whose χd descends at `failsafe.descent_rate_mps`; attitude tracks it like
/// a NORMAL one and **disarms on ground contact** (sim: `PlantTruth`).
/// Outside the values of [`mode`] on purpose (setpoint modes only).
pub const SETPOINT_MODE_LAND_DESCENT: u32 = 5;

/// `AttitudeSetpoint::mode` after guidance's land detector saw the touchdown
/// (low thrust and no vertical motion for `land_detect_ms`): attitude disarms.
pub const SETPOINT_MODE_TOUCHDOWN: u32 = 6;

/// A failsafe or validation event a node reports; the process logs it (its
/// `Display` is the log line) and copies it into `ProcessStatus::last_error`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafeEvent {
    /// Attitude: the newest setpoint is `age_ns` old → landing.
    SetpointStale {
        /// Age of the newest setpoint, ns.
        age_ns: u64,
    },
    /// Attitude: guidance sent a LAND setpoint → landing.
    LandRequested,
    /// Attitude: fresh NORMAL setpoints returned while landing → normal control.
    SetpointsResumed,
    /// Attitude: ground contact while landing → disarmed.
    LandedDisarmed,
    /// Attitude: re-armed by the operator.
    Rearmed,
    /// Attitude: a setpoint with non-finite fields was rejected.
    SetpointRejected,
    /// Attitude: no fresh IMU sample for `age_ns` → safe output.
    ImuStale {
        /// Time since the newest IMU sample's stamp, ns.
        age_ns: u64,
    },
    /// Attitude: an IMU sample with non-finite fields was rejected.
    ImuRejected,
    /// Attitude: fresh IMU samples returned.
    ImuRestored,
    /// io: the newest command is `age_ns` old → safe output.
    CommandStale {
        /// Time since the newest command arrived, ns.
        age_ns: u64,
    },
    /// io: commands returned.
    CommandRestored,
    /// Guidance: no accepted pose for `age_ns` → holding the last thrust direction.
    VisionLost {
        /// Time since the last accepted pose, ns.
        age_ns: u64,
    },
    /// Guidance: the hold time expired → LAND setpoints.
    VisionHoldExpired,
    /// Guidance: valid poses returned; the position law restarts.
    VisionRestored,
    /// Guidance: operator LAND accepted: χd descends from `from_z_mm` at
    /// `rate_mm_s` (integers, so the event stays `Eq`).
    LandStarted {
        /// Altitude the descent starts from, mm (e3 down).
        from_z_mm: i64,
        /// Descent rate, mm/s.
        rate_mm_s: i64,
    },
    /// Guidance: a new operator setpoint ended the LAND descent.
    LandCancelled,
    /// Guidance: the land detector saw the touchdown (low thrust, no vertical motion).
    TouchdownDetected,
    /// Attitude: touchdown during the operator LAND descent (ground contact or
    /// guidance's land detector) → disarmed.
    TouchdownDisarmed,
    /// io: the backend reported a fault ([`crate::io::IoBackend::fault`]); a
    /// fatal one disarms the motors and ends the flight.
    Backend(crate::io::BackendFault),
}

impl FailsafeEvent {
    /// The process (one of [`process_id`]) that reports this event.
    pub fn process(&self) -> u32 {
        use FailsafeEvent::*;
        match self {
            SetpointStale { .. }
            | LandRequested
            | SetpointsResumed
            | LandedDisarmed
            | Rearmed
            | SetpointRejected
            | ImuStale { .. }
            | ImuRejected
            | ImuRestored
            | TouchdownDisarmed => process_id::ATTITUDE,
            CommandStale { .. } | CommandRestored | Backend(_) => process_id::IO,
            VisionLost { .. }
            | VisionHoldExpired
            | VisionRestored
            | LandStarted { .. }
            | LandCancelled
            | TouchdownDetected => process_id::GUIDANCE,
        }
    }

    /// `true` for events that activate a failsafe (counted in
    /// `ProcessStatus::failsafe_events`), `false` for recoveries and rejections.
    pub fn is_activation(&self) -> bool {
        use FailsafeEvent::*;
        matches!(
            self,
            SetpointStale { .. }
                | LandRequested
                | LandedDisarmed
                | ImuStale { .. }
                | CommandStale { .. }
                | VisionLost { .. }
                | VisionHoldExpired
        ) || matches!(self, Backend(b) if b.fatal)
    }
}

impl fmt::Display for FailsafeEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use FailsafeEvent::*;
        let ms = |ns: &u64| *ns as f64 * 1e-6;
        match self {
            SetpointStale { age_ns } => write!(
                f,
                "failsafe LAND: guidance setpoint stale ({:.1} ms)",
                ms(age_ns)
            ),
            LandRequested => f.write_str("failsafe LAND: requested by guidance"),
            SetpointsResumed => f.write_str("fresh setpoints: normal control resumed"),
            LandedDisarmed => f.write_str("failsafe: ground contact while landing, disarmed"),
            Rearmed => f.write_str("re-armed"),
            SetpointRejected => f.write_str("setpoint rejected: non-finite thrust/attitude"),
            ImuStale { age_ns } => {
                write!(f, "failsafe SAFE OUTPUT: IMU stale ({:.1} ms)", ms(age_ns))
            }
            ImuRejected => {
                f.write_str("IMU sample rejected: non-finite, or without the fields this node uses")
            }
            ImuRestored => f.write_str("IMU restored"),
            CommandStale { age_ns } => write!(
                f,
                "failsafe SAFE OUTPUT: actuator command stale ({:.1} ms)",
                ms(age_ns)
            ),
            CommandRestored => f.write_str("actuator commands restored"),
            VisionLost { age_ns } => write!(
                f,
                "failsafe HOLD: vision lost ({:.1} ms without a valid pose)",
                ms(age_ns)
            ),
            VisionHoldExpired => f.write_str("failsafe LAND: vision hold expired"),
            VisionRestored => f.write_str("vision restored: position law restarted"),
            LandStarted {
                from_z_mm,
                rate_mm_s,
            } => write!(
                f,
                "LAND: descending from z = {:.2} m at {:.2} m/s",
                *from_z_mm as f64 * 1e-3,
                *rate_mm_s as f64 * 1e-3
            ),
            LandCancelled => f.write_str("LAND cancelled by a new setpoint"),
            TouchdownDetected => {
                f.write_str("LAND: touchdown detected (low thrust, no vertical motion)")
            }
            TouchdownDisarmed => f.write_str("LAND: touchdown, disarmed"),
            Backend(b) => fmt::Display::fmt(b, f),
        }
    }
}

/// An event with the node time it happened at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedEvent {
    /// Node time, ns.
    pub t_ns: u64,
    /// What happened.
    pub event: FailsafeEvent,
}

const QUEUE_LEN: usize = 16;

/// Fixed-size FIFO of [`TimedEvent`]s (no allocation); when full the oldest
/// is dropped and counted.
#[derive(Debug, Clone)]
pub struct EventQueue {
    buf: [Option<TimedEvent>; QUEUE_LEN],
    head: usize,
    len: usize,
    dropped: u64,
    activations: u64,
}

impl Default for EventQueue {
    fn default() -> Self {
        Self {
            buf: [None; QUEUE_LEN],
            head: 0,
            len: 0,
            dropped: 0,
            activations: 0,
        }
    }
}

impl EventQueue {
    /// Append an event (counts activations).
    pub fn push(&mut self, t_ns: u64, event: FailsafeEvent) {
        self.activations += u64::from(event.is_activation());
        if self.len == QUEUE_LEN {
            self.head = (self.head + 1) % QUEUE_LEN;
            self.len -= 1;
            self.dropped += 1;
        }
        self.buf[(self.head + self.len) % QUEUE_LEN] = Some(TimedEvent { t_ns, event });
        self.len += 1;
    }

    /// The oldest queued event.
    pub fn pop(&mut self) -> Option<TimedEvent> {
        if self.len == 0 {
            return None;
        }
        let e = self.buf[self.head].take();
        self.head = (self.head + 1) % QUEUE_LEN;
        self.len -= 1;
        e
    }

    /// Failsafe activations since start (for `ProcessStatus::failsafe_events`).
    pub fn activations(&self) -> u64 {
        self.activations
    }

    /// Events dropped because nobody popped them.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The safe output of io and of attitude on a stale IMU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeOutputParams {
    /// Off or idle.
    pub kind: SafeOutput,
    /// Total thrust when idle, N (split equally over the four rotors).
    pub idle_thrust_n: f64,
}

impl Default for SafeOutputParams {
    /// Motors off.
    fn default() -> Self {
        Self {
            kind: SafeOutput::Off,
            idle_thrust_n: 0.0,
        }
    }
}

impl SafeOutputParams {
    /// From `[failsafe]` of a config.
    pub fn from_config(cfg: &StackConfig) -> Self {
        Self {
            kind: cfg.failsafe.safe_output,
            idle_thrust_n: cfg.failsafe.idle_thrust_n,
        }
    }

    /// The safe [`ActuatorCommand`] with `header`: off → disarmed, mode
    /// DISARMED; idle → armed, `idle_thrust_n` (ideal) and a quarter of it
    /// per rotor, zero torque, mode FAILSAFE.
    pub fn command(&self, header: Header) -> ActuatorCommand {
        match self.kind {
            SafeOutput::Off => ActuatorCommand {
                header,
                armed: 0,
                mode: mode::DISARMED,
                ..ActuatorCommand::default()
            },
            SafeOutput::Idle => ActuatorCommand {
                header,
                thrust_n: self.idle_thrust_n,
                rotor_thrust_n: [self.idle_thrust_n / 4.0; 4],
                armed: 1,
                mode: mode::FAILSAFE,
                ..ActuatorCommand::default()
            },
        }
    }
}

/// Parameters of the attitude node's failsafes; `None` timeouts disable them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeFailsafeParams {
    /// Setpoint timeout, ns (`None`: never land on stale setpoints).
    pub setpoint_timeout_ns: Option<u64>,
    /// IMU timeout, ns (`None`: no IMU watchdog).
    pub imu_timeout_ns: Option<u64>,
    /// Hover thrust m g, N.
    pub hover_thrust_n: f64,
    /// Gravity, m/s².
    pub gravity_mps2: f64,
    /// Landing descent rate, m/s (along +e3).
    pub descent_rate_mps: f64,
    /// T / (m g) while accelerating downwards, in [0.5, 1).
    pub descent_thrust_ratio: f64,
    /// Disarm on ground contact while landing.
    pub disarm_on_ground: bool,
    /// Output on a stale IMU.
    pub safe_output: SafeOutputParams,
}

impl AttitudeFailsafeParams {
    /// Failsafes off (the behaviour of [`crate::AttitudeNode::new`]); the
    /// landing values are the defaults for the paper's vehicle and unused.
    pub fn disabled() -> Self {
        let f = kestrel_config::FailsafeSection::default();
        Self {
            setpoint_timeout_ns: None,
            imu_timeout_ns: None,
            hover_thrust_n: 2.5 * 9.81,
            gravity_mps2: 9.81,
            descent_rate_mps: f.descent_rate_mps,
            descent_thrust_ratio: f.descent_thrust_ratio,
            disarm_on_ground: f.disarm_on_ground,
            safe_output: SafeOutputParams::default(),
        }
    }

    /// From `[failsafe]` and `[vehicle]` of a (validated) config.
    pub fn from_config(cfg: &StackConfig) -> Self {
        let f = &cfg.failsafe;
        Self {
            setpoint_timeout_ns: Some(cfg.setpoint_timeout_ns()),
            imu_timeout_ns: Some(cfg.imu_timeout_ns()),
            hover_thrust_n: cfg.vehicle.mass_kg * cfg.vehicle.gravity_mps2,
            gravity_mps2: cfg.vehicle.gravity_mps2,
            descent_rate_mps: f.descent_rate_mps,
            descent_thrust_ratio: f.descent_thrust_ratio,
            disarm_on_ground: f.disarm_on_ground,
            safe_output: SafeOutputParams::from_config(cfg),
        }
    }

    /// Landing thrust `elapsed_ns` after the landing failsafe started, N:
    /// `ratio · m g` for the time `v / ((1 − ratio) g)` it takes to reach the
    /// descent rate v from vertical rest, then `m g` (constant descent rate,
    /// neglecting drag). Open loop: attitude measures no velocity, so a
    /// vertical velocity at the onset is kept (documented limitation).
    pub fn landing_thrust_n(&self, elapsed_ns: u64) -> f64 {
        let accel = (1.0 - self.descent_thrust_ratio) * self.gravity_mps2;
        let t_acc_s = self.descent_rate_mps / accel;
        if (elapsed_ns as f64) * 1e-9 < t_acc_s {
            self.descent_thrust_ratio * self.hover_thrust_n
        } else {
            self.hover_thrust_n
        }
    }
}

/// Operating mode of the attitude node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AttitudeMode {
    /// No setpoint yet: disarmed.
    #[default]
    Starting,
    /// Tracking guidance setpoints.
    Normal,
    /// Landing failsafe (since the node time `since_ns`).
    Landing {
        /// Node time the landing started, ns.
        since_ns: u64,
    },
    /// IMU stale: safe output.
    ImuLost,
    /// Disarmed after landing; needs [`crate::AttitudeNode::rearm`].
    Disarmed,
}

impl AttitudeMode {
    /// The bus [`mode`] value (for `ProcessStatus::mode`).
    pub fn bus_mode(&self) -> u32 {
        match self {
            AttitudeMode::Starting => mode::STARTING,
            AttitudeMode::Normal => mode::NORMAL,
            AttitudeMode::Landing { .. } | AttitudeMode::ImuLost => mode::FAILSAFE,
            AttitudeMode::Disarmed => mode::DISARMED,
        }
    }
}

/// A node whose own loop was away from its work for longer than its nominal
/// period plus this much, ns, was stalled (descheduled, the host paused, a
/// page fault storm, …): its watchdogs do not count the stall
/// ([`CommandWatchdog::excuse_stall`], [`crate::AttitudeNode::excuse_stall`],
/// [`VisionMonitor::excuse_stall`]).
///
/// Why: a watchdog judges its *producer*; while the watching node itself was
/// not running, the producer could not have been heard, so that time is not
/// evidence of silence. On a stalled host every process pauses at once and,
/// without this, every watchdog fires on resume although every producer is
/// healthy (seen on the shared CI VM: a 0.1 s pause tripped io's command
/// watchdog and cut the motors for the rest of the pause). A stall of the
/// watching node delays detection of a really dead producer by at most the
/// stall's length; it never triggers a failsafe by itself.
pub const SELF_STALL_SLACK_NS: u64 = 5_000_000;

/// The interval a node with nominal period `period_ns` did not watch between
/// two wakes at `prev_wake_ns` and `wake_ns` (see [`SELF_STALL_SLACK_NS`]):
/// `(prev_wake + period, wake)` when the gap exceeds `period + slack`.
pub fn unwatched_interval(prev_wake_ns: u64, wake_ns: u64, period_ns: u64) -> Option<(u64, u64)> {
    let start = prev_wake_ns.saturating_add(period_ns);
    (wake_ns.saturating_sub(prev_wake_ns) > period_ns.saturating_add(SELF_STALL_SLACK_NS))
        .then_some((start, wake_ns))
}

/// The most recent intervals a node did not watch (its own stalls), in its
/// time base; a fixed array, no allocation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UnwatchedTime {
    intervals: [(u64, u64); Self::CAPACITY],
    next: usize,
}

impl UnwatchedTime {
    /// Intervals kept (the oldest is forgotten first; forgetting only makes
    /// a watchdog stricter).
    pub const CAPACITY: usize = 4;

    /// The node did not watch from `start_ns` to `end_ns`.
    pub fn add(&mut self, start_ns: u64, end_ns: u64) {
        if end_ns > start_ns {
            self.intervals[self.next] = (start_ns, end_ns);
            self.next = (self.next + 1) % Self::CAPACITY;
        }
    }

    /// Unwatched time within `[from_ns, to_ns]`, ns.
    pub fn within(&self, from_ns: u64, to_ns: u64) -> u64 {
        self.intervals
            .iter()
            .map(|&(a, b)| b.min(to_ns).saturating_sub(a.max(from_ns)))
            .sum()
    }

    /// Watched time between `from_ns` and `to_ns`, ns.
    pub fn watched(&self, from_ns: u64, to_ns: u64) -> u64 {
        to_ns
            .saturating_sub(from_ns)
            .saturating_sub(self.within(from_ns, to_ns))
    }
}

/// io's watchdog on the actuator command: after `timeout_ns` without a new
/// command (in io's time base, counting only time io was running: see
/// [`CommandWatchdog::excuse_stall`]) it supplies the safe output, every poll,
/// until a command arrives. Inactive before the first command (io is disarmed
/// then).
#[derive(Debug, Clone)]
pub struct CommandWatchdog {
    timeout_ns: u64,
    safe: SafeOutputParams,
    /// Watched time of the newest command, ns.
    last_ns: Option<u64>,
    /// io time not watched (stalls of io itself), ns.
    unwatched_ns: u64,
    /// The latest watched time seen (watched time never runs backwards), ns.
    watched_ns: u64,
    stale: bool,
    events: EventQueue,
}

impl CommandWatchdog {
    /// A watchdog with `timeout_ns` and the `safe` output.
    pub fn new(timeout_ns: u64, safe: SafeOutputParams) -> Self {
        Self {
            timeout_ns,
            safe,
            last_ns: None,
            unwatched_ns: 0,
            watched_ns: 0,
            stale: false,
            events: EventQueue::default(),
        }
    }

    /// From `failsafe.command_timeout_ms` and the safe output of a config.
    pub fn from_config(cfg: &StackConfig) -> Self {
        Self::new(cfg.command_timeout_ns(), SafeOutputParams::from_config(cfg))
    }

    /// A command arrived at io time `now_ns`.
    pub fn on_command(&mut self, now_ns: u64) {
        if self.stale {
            self.stale = false;
            self.events.push(now_ns, FailsafeEvent::CommandRestored);
        }
        self.last_ns = Some(self.watched(now_ns));
    }

    /// io itself did not run for `gap_ns` (e.g. the plant ticks a realtime io
    /// integrates at once after missing their deadlines): that time does not
    /// count toward the command's age. Call it before those ticks: io time
    /// then stands still for the watchdog until it has caught up, so a
    /// command received during the catch-up is as fresh as it really is.
    /// A loss already detected stays detected (the age never decreases).
    pub fn excuse_stall(&mut self, gap_ns: u64) {
        self.unwatched_ns = self.unwatched_ns.saturating_add(gap_ns);
    }

    /// io time `now_ns` minus the unwatched time, never decreasing, ns.
    fn watched(&mut self, now_ns: u64) -> u64 {
        let w = now_ns
            .saturating_sub(self.unwatched_ns)
            .max(self.watched_ns);
        self.watched_ns = w;
        w
    }

    /// At io time `now_ns`: the safe command to apply if the newest command is
    /// stale (every call while stale), else `None`.
    pub fn poll(&mut self, now_ns: u64) -> Option<ActuatorCommand> {
        let last = self.last_ns?;
        let age = self.watched(now_ns).saturating_sub(last);
        if age <= self.timeout_ns {
            return None;
        }
        if !self.stale {
            self.stale = true;
            self.events
                .push(now_ns, FailsafeEvent::CommandStale { age_ns: age });
        }
        Some(self.safe.command(Header {
            stamp_ns: now_ns,
            ..Header::default()
        }))
    }

    /// `true` while the safe output is applied.
    pub fn is_stale(&self) -> bool {
        self.stale
    }

    /// The next queued event.
    pub fn pop_event(&mut self) -> Option<TimedEvent> {
        self.events.pop()
    }

    /// Failsafe activations since start.
    pub fn failsafe_events(&self) -> u64 {
        self.events.activations()
    }

    /// Bus mode for `ProcessStatus::mode`.
    pub fn bus_mode(&self) -> u32 {
        if self.stale {
            mode::FAILSAFE
        } else {
            mode::NORMAL
        }
    }
}

/// Guidance's vision state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VisionState {
    /// No pose accepted yet.
    #[default]
    Starting,
    /// Poses arriving.
    Tracking,
    /// Vision lost since `since_ns`: holding the last thrust direction.
    Hold {
        /// Node time the loss was detected, ns.
        since_ns: u64,
    },
    /// Hold expired: LAND setpoints.
    Land,
}

/// Guidance's vision-loss detector: timeouts on the node time of the last
/// accepted pose.
#[derive(Debug, Clone)]
pub struct VisionMonitor {
    timeout_ns: u64,
    hold_ns: u64,
    last_accept_ns: Option<u64>,
    /// Stalls of guidance itself.
    unwatched: UnwatchedTime,
    state: VisionState,
}

impl VisionMonitor {
    /// A monitor with the vision timeout and hold time, ns.
    pub fn new(timeout_ns: u64, hold_ns: u64) -> Self {
        Self {
            timeout_ns,
            hold_ns,
            last_accept_ns: None,
            unwatched: UnwatchedTime::default(),
            state: VisionState::Starting,
        }
    }

    /// From `failsafe.vision_timeout_ms` / `vision_hold_ms`.
    pub fn from_config(cfg: &StackConfig) -> Self {
        Self::new(cfg.vision_timeout_ns(), cfg.vision_hold_ns())
    }

    /// Current state.
    pub fn state(&self) -> VisionState {
        self.state
    }

    /// `true` if a pose accepted at `now_ns` ends a loss (also when the loss
    /// was never polled, e.g. the whole process was frozen).
    pub fn is_reacquisition(&self, now_ns: u64) -> bool {
        match self.state {
            VisionState::Hold { .. } | VisionState::Land => true,
            VisionState::Starting => false,
            VisionState::Tracking => self.age_ns(now_ns).is_some_and(|age| age > self.timeout_ns),
        }
    }

    /// A pose was accepted at `now_ns`.
    pub fn on_accept(&mut self, now_ns: u64) {
        self.last_accept_ns = Some(now_ns);
        self.state = VisionState::Tracking;
    }

    /// Guidance itself did not run from `start_ns` to `end_ns`
    /// ([`unwatched_interval`]): not counted toward the vision timeout (poses
    /// could not be received meanwhile). The hold timer is not shortened.
    pub fn excuse_stall(&mut self, start_ns: u64, end_ns: u64) {
        self.unwatched.add(start_ns, end_ns);
    }

    /// Watched time since the last accepted pose at `now_ns`, ns.
    fn age_ns(&self, now_ns: u64) -> Option<u64> {
        self.last_accept_ns
            .map(|t| self.unwatched.watched(t, now_ns))
    }

    /// Advance the state at `now_ns`; returns the event of a transition.
    pub fn poll(&mut self, now_ns: u64) -> Option<FailsafeEvent> {
        let age = self.age_ns(now_ns)?;
        match self.state {
            VisionState::Tracking if age > self.timeout_ns => {
                self.state = VisionState::Hold { since_ns: now_ns };
                Some(FailsafeEvent::VisionLost { age_ns: age })
            }
            VisionState::Hold { since_ns } if now_ns.saturating_sub(since_ns) >= self.hold_ns => {
                self.state = VisionState::Land;
                Some(FailsafeEvent::VisionHoldExpired)
            }
            _ => None,
        }
    }
}
