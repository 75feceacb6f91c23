//! Waiting for data or deadlines: [`WaitStrategy`] and [`Waiter`].
//!
//! Cost trade-off:
//! - [`WaitStrategy::Event`]: the waiting process sleeps in the kernel and
//!   wakes when a publisher notifies (the publisher pays one notify — a
//!   syscall per listening process — per sample, and the subscriber a wake-up
//!   of tens of µs). Lowest CPU, higher and more variable latency. Needs
//!   [`crate::BusOptions::events`] on in every process of the instance.
//! - [`WaitStrategy::Poll`]: busy-spins on the shared-memory queues. Lowest
//!   latency (sub-µs detection), one core at 100 %. Publishers pay nothing.
//! - [`WaitStrategy::SleepSpin`]: sleeps until `spin_us` before the deadline,
//!   then spins: for loops whose data arrives at a known time; data arriving
//!   during the sleep is noticed when the sleep ends. With an expected
//!   arrival time, [`Waiter::wait_expected`] is a *scheduled spin*: sleep on
//!   an absolute deadline to `spin_us` before the expected arrival, spin
//!   until it lands (at most until `spin_us` after it), then fall back to
//!   sleep-polling in `spin_us / 4` slices (≥ 20 µs) until the deadline. `spin_us` is the
//!   margin that must absorb the timer's wake-up lateness (`kestrel bench`
//!   measures it). A sleep-spin waiter sets its thread's timer slack to 1 ns
//!   (Linux' default 50 µs would add up to 50 µs to every sleep).
//!
//! Every spinning wait (poll, the spin of sleep-spin, event mode's short
//! tail) yields its CPU once every [`SPIN_YIELD_EVERY_NS`], so that a process
//! queued behind the spinner on its CPU (often the very publisher it waits
//! for) is not held off for the whole spin.
//!
//! Every strategy returns [`WaitOutcome::Terminated`] promptly after SIGINT or
//! SIGTERM (blocking sleeps are cut into slices of at most
//! [`SIGNAL_SLICE_NS`], so even a signal that lands just before the process
//! blocks is seen within that time).
//!
//! Event-mode timing: iceoryx2 0.10's own timed waits cannot honour a
//! sub-millisecond deadline. `Listener::timed_wait` sets `SO_RCVTIMEO` from a
//! `timeval` truncated to whole µs, which the kernel rounds *up* to whole
//! jiffies (10 ms at HZ=100) — and a timeout under 1 µs becomes `{0,0}`, which
//! means "no timeout": it blocks until the next notification. The WaitSet
//! (`epoll_wait`) rounds the timeout up to whole ms. So the [`Waiter`] never
//! uses them: it `ppoll`s the listeners' file descriptors with the exact
//! remaining time (ns `timespec`, hrtimer), ends the block
//! [`EVENT_SPIN_TAIL_NS`] before the deadline and spins on the queues for
//! that last part. The notifications that woke a block are drained with a
//! non-blocking `try_wait` just before the next block, not between the wake
//! and the caller's read of the sample. A [`Waiter::sleep_until`] of at most
//! [`SHORT_SLEEP_SPIN_NS`] is spun (a timer wake-up is later than that).

use crate::subscriber::{Probe, Subscriber};
use crate::time::{latch_termination, now_ns, termination_requested};
// Returns early on a signal, so a termination request is seen at once.
use crate::topic::Topic;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::prelude::*;
use iceoryx2_bb_posix::signal::SignalHandler;
use kestrel_rt::sleep_until_ns_or_signal;
use std::rc::Rc;

/// How a [`Waiter`] waits. Serde: `"event"`, `"poll"`,
/// `{ "sleep_spin": { "spin_us": 200 } }` (snake_case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitStrategy {
    /// Block on the topics' event services (iceoryx2 listener / WaitSet).
    Event,
    /// Busy-poll the subscribers' queues.
    Poll,
    /// Sleep until `spin_us` microseconds before the deadline, then poll.
    SleepSpin {
        /// Spin window before the deadline, µs.
        spin_us: u32,
    },
}

/// Result of a wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// At least one attached subscriber has queued samples.
    Ready,
    /// The deadline passed with no data.
    Timeout,
    /// SIGINT or SIGTERM was received: shut down.
    Terminated,
}

/// Why waiting failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WaitError {
    /// [`WaitStrategy::Event`] on a bus opened without events.
    #[error("WaitStrategy::Event needs a bus opened with BusOptions::events = true")]
    EventsDisabled,
    /// The topic's event listener could not be created.
    #[error("cannot listen for events on topic {topic:?}: {reason}")]
    Listener {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// The iceoryx2 WaitSet failed.
    #[error("iceoryx2 WaitSet failed: {reason}")]
    WaitSet {
        /// iceoryx2's reason.
        reason: String,
    },
    /// Checking a subscriber's queue failed.
    #[error("cannot check queue of topic {topic:?}: {reason}")]
    Queue {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

/// Longest uninterrupted block, ns (bounds the reaction to a signal that
/// arrives just before the process blocks).
pub const SIGNAL_SLICE_NS: u64 = 50_000_000;
/// Spin iterations between two termination checks.
const SPINS_PER_SIGNAL_CHECK: u32 = 4096;
/// A spinning wait yields its CPU (`sched_yield`) once every this many ns.
/// The process that is to publish the awaited sample may be queued on the
/// spinner's own CPU (woken there while the other CPUs are busy): without a
/// yield it runs only once the spin's budget ends, so the sample lands late
/// by about that budget. Measured on the 2-vCPU VM (`kestrel bench --wait
/// sleep_spin --rt off`, 6 s runs, 4 each, alternating): sensor→motor p90
/// 293–580 µs without yields, 33–55 µs with them; p99 605–713 → 99–197 µs.
/// A yield with nothing else runnable returns at once (one system call,
/// ≈ 1.1 µs here).
pub const SPIN_YIELD_EVERY_NS: u64 = 5_000;

/// Spin-loop bookkeeping: iterations since the last termination check and
/// when the spinner next yields its CPU ([`SPIN_YIELD_EVERY_NS`]).
#[derive(Debug, Default)]
struct Spin {
    iterations: u32,
    next_yield_ns: u64,
}

impl Spin {
    /// One spin step at `now_ns`: a yield when one is due (the first step
    /// yields), else a spin-loop hint. `true` when a termination check is due.
    fn step(&mut self, now_ns: u64) -> bool {
        if self.yield_due(now_ns) {
            std::thread::yield_now();
        } else {
            core::hint::spin_loop();
        }
        self.iterations += 1;
        if self.iterations >= SPINS_PER_SIGNAL_CHECK {
            self.iterations = 0;
            return true;
        }
        false
    }

    /// Whether the step at `now_ns` yields (and if so, schedule the next).
    fn yield_due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_yield_ns {
            return false;
        }
        self.next_yield_ns = now_ns.saturating_add(SPIN_YIELD_EVERY_NS);
        true
    }
}

/// Event mode: [`Waiter::sleep_until`] spins (yielding every
/// [`SPIN_YIELD_EVERY_NS`]) instead of sleeping when the deadline is at most
/// this far ahead, ns. A timer wake-up on the 2-vCPU VM is late by 16–60 µs
/// at p50 (`kestrel bench`'s timer lateness), so a shorter sleep ends later
/// than spinning it out: io, after its command wait (which ends 20 µs,
/// `kestrel::driver::realtime::RECEIPT_GUARD_NS`, before the plant tick
/// with a spun tail), entered every tick that much late. Costs at most this much
/// CPU per such sleep; longer sleeps are unchanged.
pub const SHORT_SLEEP_SPIN_NS: u64 = 30_000;

/// Event mode: the kernel block ends this long before the deadline, ns, and
/// the rest is spent spinning on the queues. Covers the default 50 µs timer
/// slack of `ppoll` plus the wake-up latency (measured: 80 µs still overshot
/// by ≈7 µs at p50, 120 µs gives sub-µs). Costs at most this much CPU per
/// wait that ends in [`WaitOutcome::Timeout`]; none when data wakes it.
pub const EVENT_SPIN_TAIL_NS: u64 = 120_000;

#[derive(Debug)]
struct Entry {
    topic: String,
    probe: Rc<dyn Probe>,
    listener: Option<Listener<ipc::Service>>,
}

/// Blocks until data arrives on attached subscribers, a deadline passes, or
/// the process is asked to terminate. Made by [`crate::Bus::waiter`].
///
/// Deadlines are absolute `CLOCK_MONOTONIC` ns ([`now_ns`]). Attaching a
/// subscriber does not consume its samples: after [`WaitOutcome::Ready`] the
/// caller reads them with [`Subscriber::latest`] etc.
#[derive(Debug)]
pub struct Waiter {
    strategy: WaitStrategy,
    entries: Vec<Entry>,
    /// One `pollfd` per entry (event mode), same order as `entries`; kept
    /// here so a wait allocates nothing.
    pollfds: Vec<libc::pollfd>,
    /// Scheduled spin: late data is waited for on bus events (see
    /// [`Waiter::with_event_fallback`]).
    event_fallback: bool,
    late: LateCounts,
}

/// What became of the scheduled spins of [`Waiter::wait_expected`] whose
/// data came after the spin window (counts since the waiter was made).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct LateCounts {
    /// Waits whose data had not landed by the end of the spin window.
    pub late_waits: u64,
    /// Blocking event waits of those (the fall-back with bus events).
    pub event_blocks: u64,
    /// Sleep-poll slices of those (the fall-back without bus events).
    pub poll_slices: u64,
}

impl Waiter {
    pub(crate) fn new(strategy: WaitStrategy) -> Result<Self, WaitError> {
        if matches!(strategy, WaitStrategy::SleepSpin { .. }) {
            // SAFETY: PR_SET_TIMERSLACK only changes the calling thread's
            // timer slack; no memory is passed. A refusal keeps the default.
            let _ = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
        }
        Ok(Self {
            strategy,
            entries: Vec::new(),
            pollfds: Vec::new(),
            event_fallback: false,
            late: LateCounts::default(),
        })
    }

    /// For a [`WaitStrategy::SleepSpin`] waiter used only through
    /// [`Waiter::wait_expected`]: on a bus with events, subscribers attached
    /// from now on get a listener, and data that misses the spin window is
    /// waited for by blocking on its event (one kernel wake-up) instead of
    /// sleep-polling. Each scheduled wait drains the notifications that
    /// landed while it spun before it sleeps (off the data's path), so they
    /// never pile up. A waiter whose subscribers got no listener (bus
    /// without events) keeps sleep-polling. No effect on other strategies.
    pub fn with_event_fallback(mut self) -> Self {
        self.event_fallback = matches!(self.strategy, WaitStrategy::SleepSpin { .. });
        self
    }

    /// The late-data counts of the scheduled spins so far.
    pub fn late_counts(&self) -> LateCounts {
        self.late
    }

    /// Every attached subscriber has a listener (event waits possible).
    fn has_events(&self) -> bool {
        !self.pollfds.is_empty() && self.pollfds.len() == self.entries.len()
    }

    /// The strategy of this waiter.
    pub fn strategy(&self) -> WaitStrategy {
        self.strategy
    }

    /// Number of attached subscribers.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// `true` if no subscriber is attached (waits are then pure sleeps).
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Wake on data of `sub` too. In event mode this creates a listener on
    /// the topic's event service.
    pub fn attach<T: Topic>(&mut self, sub: &Subscriber<T>) -> Result<(), WaitError> {
        let event_mode = self.strategy == WaitStrategy::Event;
        let listener = if event_mode || self.event_fallback {
            match sub.listener() {
                Some(Ok(l)) => Some(l),
                Some(Err(reason)) => {
                    return Err(WaitError::Listener {
                        topic: sub.topic().to_string(),
                        reason,
                    });
                }
                None if event_mode => return Err(WaitError::EventsDisabled),
                None => None, // scheduled spin without bus events: late data is sleep-polled
            }
        } else {
            None
        };
        if let Some(l) = &listener {
            // SAFETY: the descriptor is only passed to ppoll (never closed or
            // read here); it stays valid as long as the listener, which
            // `Entry` owns next to this copy.
            let fd = unsafe { l.file_descriptor().native_handle() };
            self.pollfds.push(libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            });
        }
        self.entries.push(Entry {
            topic: sub.topic().to_string(),
            probe: sub.probe(),
            listener,
        });
        Ok(())
    }

    fn any_ready(&self) -> Result<bool, WaitError> {
        for e in &self.entries {
            match e.probe.has_samples() {
                Ok(true) => return Ok(true),
                Ok(false) => {}
                Err(err) => {
                    return Err(WaitError::Queue {
                        topic: e.topic.clone(),
                        reason: format!("{err:?}"),
                    });
                }
            }
        }
        Ok(false)
    }

    /// Wait at most `timeout_ns` from now; see [`Waiter::wait_until`].
    pub fn wait_for(&mut self, timeout_ns: u64) -> Result<WaitOutcome, WaitError> {
        self.wait_until(now_ns().saturating_add(timeout_ns))
    }

    /// Wait until an attached subscriber has data ([`WaitOutcome::Ready`],
    /// returned at once if data is already queued), the absolute deadline
    /// `deadline_ns` passes ([`WaitOutcome::Timeout`]) or a termination
    /// signal arrives ([`WaitOutcome::Terminated`]). With nothing attached it
    /// sleeps like [`Waiter::sleep_until`].
    pub fn wait_until(&mut self, deadline_ns: u64) -> Result<WaitOutcome, WaitError> {
        if self.entries.is_empty() {
            return Ok(self.sleep_until(deadline_ns));
        }
        let mut spins = Spin::default();
        loop {
            if termination_requested() {
                return Ok(WaitOutcome::Terminated);
            }
            if self.any_ready()? {
                return Ok(WaitOutcome::Ready);
            }
            let now = now_ns();
            if now >= deadline_ns {
                return Ok(WaitOutcome::Timeout);
            }
            match self.strategy {
                WaitStrategy::Event => {
                    let block_until = deadline_ns.saturating_sub(EVENT_SPIN_TAIL_NS);
                    if now < block_until {
                        let slice = (block_until - now).min(SIGNAL_SLICE_NS);
                        if let Some(out) = self.block_on_events(slice)? {
                            return Ok(out);
                        }
                    } else if let Some(out) = spin_until_ready(self, deadline_ns, &mut spins)? {
                        return Ok(out);
                    }
                }
                WaitStrategy::Poll => {
                    if let Some(out) = spin_until_ready(self, deadline_ns, &mut spins)? {
                        return Ok(out);
                    }
                }
                WaitStrategy::SleepSpin { spin_us } => {
                    let spin_from = deadline_ns.saturating_sub(u64::from(spin_us) * 1_000);
                    if now < spin_from {
                        sleep_until_ns_or_signal(spin_from.min(now + SIGNAL_SLICE_NS));
                    } else if let Some(out) = spin_until_ready(self, deadline_ns, &mut spins)? {
                        return Ok(out);
                    }
                }
            }
        }
    }

    /// Wait for data that is expected to land at `expected_ns` (absolute
    /// `CLOCK_MONOTONIC` ns; `None`: nothing is expected before the deadline),
    /// giving up at `deadline_ns`. Outcomes as [`Waiter::wait_until`].
    ///
    /// [`WaitStrategy::SleepSpin`] `{ spin_us }` makes this a scheduled spin:
    /// 1. sleep (absolute deadline) until `expected − spin_us`;
    /// 2. spin on the queues until the data lands, at most until
    ///    `expected + spin_us` (so at most `2 · spin_us` of spinning per wait);
    /// 3. late data: with [`Waiter::with_event_fallback`] on a bus with
    ///    events, block on the subscribers' events until the deadline (one
    ///    kernel wake-up when the data lands); otherwise sleep-poll in
    ///    slices of `spin_us / 4` (at least 20 µs) until the deadline (each
    ///    slice is one more wake-up, so a margin that catches most samples
    ///    matters). [`Waiter::late_counts`] counts both.
    ///
    /// `expected_ns = None`: one sleep to the deadline (no spin), then
    /// [`WaitOutcome::Ready`] if data came meanwhile.
    ///
    /// Data already queued returns at once. The other strategies ignore
    /// `expected_ns` ([`Waiter::wait_until`]`(deadline_ns)`).
    pub fn wait_expected(
        &mut self,
        expected_ns: Option<u64>,
        deadline_ns: u64,
    ) -> Result<WaitOutcome, WaitError> {
        let WaitStrategy::SleepSpin { spin_us } = self.strategy else {
            return self.wait_until(deadline_ns);
        };
        if self.entries.is_empty() {
            return Ok(self.sleep_until(deadline_ns));
        }
        let margin = u64::from(spin_us.max(1)) * 1_000;
        let Some(e) = expected_ns else {
            // Nothing due: one sleep to the deadline, then take what came.
            if !self.any_ready()?
                && self.sleep_until_no_spin(deadline_ns) == WaitOutcome::Terminated
            {
                return Ok(WaitOutcome::Terminated);
            }
            return Ok(if self.any_ready()? {
                WaitOutcome::Ready
            } else {
                WaitOutcome::Timeout
            });
        };
        let spin_to = e.saturating_add(margin).min(deadline_ns);
        let spin_from = e.saturating_sub(margin).min(spin_to);
        // Late data is polled in slices of a quarter margin (at least 20 µs).
        let poll_ns = (margin / 4).max(20_000);
        let mut spins = Spin::default();
        let mut late = false;
        loop {
            if termination_requested() {
                return Ok(WaitOutcome::Terminated);
            }
            if self.any_ready()? {
                return Ok(WaitOutcome::Ready);
            }
            let now = now_ns();
            if now >= deadline_ns {
                return Ok(WaitOutcome::Timeout);
            }
            if now < spin_from {
                sleep_until_ns_or_signal(spin_from.min(now + SIGNAL_SLICE_NS));
            } else if now < spin_to {
                if let Some(WaitOutcome::Ready) = spin_until_ready(self, spin_to, &mut spins)? {
                    return Ok(WaitOutcome::Ready);
                }
            } else {
                if !late {
                    late = true;
                    self.late.late_waits += 1;
                    if self.has_events() {
                        // Notifications of data taken while spinning: drop
                        // them before the first block, so it blocks until new
                        // data, then look at the queues once more (data that
                        // landed before the drain). Not done before the spin:
                        // the drain is a system call, and io's wait for a
                        // command begins right after it published the IMU
                        // sample that the command answers.
                        self.drain_notifications()?;
                        continue;
                    }
                }
                if self.has_events() {
                    // Late data: block on its event.
                    self.late.event_blocks += 1;
                    let slice = (deadline_ns - now).min(SIGNAL_SLICE_NS);
                    if let Some(out) = self.block_on_events(slice)? {
                        return Ok(out);
                    }
                } else {
                    // Late data without bus events: sleep-poll.
                    self.late.poll_slices += 1;
                    sleep_until_ns_or_signal((now + poll_ns).min(deadline_ns));
                }
            }
        }
    }

    /// Take every pending notification of the attached listeners without
    /// blocking.
    fn drain_notifications(&mut self) -> Result<(), WaitError> {
        for p in &mut self.pollfds {
            p.revents = 0;
        }
        self.entries.iter().try_for_each(drain_listener)
    }

    /// Block up to `slice_ns` (exact, ns) until a listener is notified.
    /// `Some(outcome)` ends the wait: [`WaitOutcome::Ready`] if data is
    /// queued after draining, a signal (`EINTR`) that is a termination
    /// request gives [`WaitOutcome::Terminated`]; otherwise (`None`) the
    /// caller re-checks data and the deadline.
    ///
    /// The notifications that woke the previous block are drained here,
    /// before blocking again, not right after the wake: `ppoll` is
    /// level-triggered, so an undrained notification only makes the next
    /// block return at once, and the drain (a non-blocking `recvfrom` until
    /// it finds nothing: two system calls) is then off the path from the
    /// wake to the caller's read of the sample. The queues are checked once
    /// more after the drain (data whose notification it took).
    fn block_on_events(&mut self, slice_ns: u64) -> Result<Option<WaitOutcome>, WaitError> {
        if self.pollfds.len() != self.entries.len() {
            return Err(WaitError::EventsDisabled);
        }
        let mut drained = false;
        for (e, p) in self.entries.iter().zip(&mut self.pollfds) {
            if p.revents != 0 {
                p.revents = 0;
                drain_listener(e)?;
                drained = true;
            }
        }
        if drained && self.any_ready()? {
            return Ok(Some(WaitOutcome::Ready));
        }
        let ts = libc::timespec {
            tv_sec: (slice_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (slice_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: `pollfds` is a valid, writable array of `len` pollfd whose
        // descriptors belong to live listeners; `ts` is a valid timespec and
        // the signal mask pointer may be null. ppoll only writes `revents`.
        let rc = unsafe {
            libc::ppoll(
                self.pollfds.as_mut_ptr(),
                self.pollfds.len() as libc::nfds_t,
                &ts,
                core::ptr::null(),
            )
        };
        if rc < 0 {
            let err = std::io::Error::last_os_error();
            if err.kind() == std::io::ErrorKind::Interrupted {
                // iceoryx2's handler consumes the flag when read: latch it.
                if SignalHandler::termination_requested() {
                    latch_termination();
                    return Ok(Some(WaitOutcome::Terminated));
                }
                return Ok(None);
            }
            return Err(WaitError::Listener {
                topic: self
                    .entries
                    .first()
                    .map(|e| e.topic.clone())
                    .unwrap_or_default(),
                reason: format!("ppoll failed: {err}"),
            });
        }
        // rc == 0: the slice ended. rc > 0: the woken entries keep their
        // `revents`, drained at the next block.
        Ok(None)
    }

    /// The first half of [`Waiter::wait_expected`]'s scheduled spin, for a
    /// caller with work to do just before the spin (attitude reads its slow
    /// inputs there, off the trigger sample's path): with
    /// [`WaitStrategy::SleepSpin`] and attached queues, sleep without
    /// spinning until `expected_ns − spin_us` (absolute `CLOCK_MONOTONIC`
    /// ns) and return `Some(Timeout)` at the spin's start, `Some(Ready)` at
    /// once if data is already queued, `Some(Terminated)` on SIGINT/SIGTERM;
    /// `None` with the other strategies (they have no spin start). A
    /// following `wait_expected(Some(expected_ns), …)` then spins at once.
    ///
    /// # Errors
    /// A queue that cannot be checked.
    pub fn sleep_to_spin_start(
        &mut self,
        expected_ns: u64,
    ) -> Result<Option<WaitOutcome>, WaitError> {
        let WaitStrategy::SleepSpin { spin_us } = self.strategy else {
            return Ok(None);
        };
        if self.entries.is_empty() {
            return Ok(None);
        }
        if self.any_ready()? {
            return Ok(Some(WaitOutcome::Ready));
        }
        let margin = u64::from(spin_us.max(1)) * 1_000;
        Ok(Some(
            self.sleep_until_no_spin(expected_ns.saturating_sub(margin)),
        ))
    }

    /// Sleep until `deadline_ns` without spinning (signal slices).
    fn sleep_until_no_spin(&self, deadline_ns: u64) -> WaitOutcome {
        loop {
            if termination_requested() {
                return WaitOutcome::Terminated;
            }
            let now = now_ns();
            if now >= deadline_ns {
                return WaitOutcome::Timeout;
            }
            sleep_until_ns_or_signal(deadline_ns.min(now + SIGNAL_SLICE_NS));
        }
    }

    /// Sleep (or spin, per strategy) until `deadline_ns`, ignoring data:
    /// absolute-deadline pacing for fixed-rate loops. Returns
    /// [`WaitOutcome::Timeout`] when the deadline is reached or
    /// [`WaitOutcome::Terminated`] on SIGINT/SIGTERM. Event mode uses
    /// `clock_nanosleep(TIMER_ABSTIME)`, so there is no drift.
    ///
    /// Event mode sleeps, except when the deadline is at most
    /// [`SHORT_SLEEP_SPIN_NS`] ahead: that short a wait is spun.
    pub fn sleep_until(&mut self, deadline_ns: u64) -> WaitOutcome {
        let spin_ns = match self.strategy {
            WaitStrategy::Event if deadline_ns.saturating_sub(now_ns()) <= SHORT_SLEEP_SPIN_NS => {
                u64::MAX
            }
            WaitStrategy::Event => 0,
            WaitStrategy::Poll => u64::MAX,
            WaitStrategy::SleepSpin { spin_us } => u64::from(spin_us) * 1_000,
        };
        let spin_from = deadline_ns.saturating_sub(spin_ns);
        let mut spins = Spin::default();
        loop {
            if termination_requested() {
                return WaitOutcome::Terminated;
            }
            let now = now_ns();
            if now >= deadline_ns {
                return WaitOutcome::Timeout;
            }
            if now < spin_from {
                sleep_until_ns_or_signal(spin_from.min(now + SIGNAL_SLICE_NS));
            } else {
                loop {
                    let now = now_ns();
                    if now >= deadline_ns {
                        break;
                    }
                    if spins.step(now) && termination_requested() {
                        return WaitOutcome::Terminated;
                    }
                }
            }
        }
    }
}

/// Take the pending notifications of `e`'s listener (if any) without blocking.
fn drain_listener(e: &Entry) -> Result<(), WaitError> {
    let Some(l) = &e.listener else {
        return Ok(());
    };
    match l.try_wait(|_| {}) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(err) => Err(WaitError::Listener {
            topic: e.topic.clone(),
            reason: format!("{err:?}"),
        }),
    }
}

/// Spin until data, the deadline, or termination. `None` never returned
/// except to re-run the outer loop after a termination check interval.
fn spin_until_ready(
    w: &Waiter,
    deadline_ns: u64,
    spins: &mut Spin,
) -> Result<Option<WaitOutcome>, WaitError> {
    loop {
        if w.any_ready()? {
            return Ok(Some(WaitOutcome::Ready));
        }
        let now = now_ns();
        if now >= deadline_ns {
            return Ok(Some(WaitOutcome::Timeout));
        }
        if spins.step(now) {
            return Ok(None);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::LockstepAck;
    use crate::{Bus, BusOptions};
    use core::sync::atomic::{AtomicU32, Ordering};
    use std::time::Duration;

    static COUNTER: AtomicU32 = AtomicU32::new(0);

    #[test]
    fn a_spin_yields_at_its_first_step_and_then_every_yield_period() {
        let mut s = Spin::default();
        let p = SPIN_YIELD_EVERY_NS;
        let t0 = 1_000_000;
        let yields: Vec<u64> = [0, 1, p - 1, p, p + 1, 2 * p - 1, 2 * p, 10 * p, 10 * p + 1]
            .into_iter()
            .filter(|dt| s.yield_due(t0 + dt))
            .collect();
        assert_eq!(yields, [0, p, 2 * p, 10 * p]);
        // Termination checks every SPINS_PER_SIGNAL_CHECK steps.
        let mut s = Spin::default();
        let checks = (0..3 * SPINS_PER_SIGNAL_CHECK)
            .filter(|i| s.step(t0 + u64::from(*i)))
            .count();
        assert_eq!(checks, 3);
    }

    const GUARD: Duration = Duration::from_secs(5); // failure guard only

    fn instance(tag: &str) -> String {
        format!(
            "wt{}_{}_{}",
            std::process::id(),
            tag,
            COUNTER.fetch_add(1, Ordering::Relaxed)
        )
    }

    /// Runs `f` while a helper thread (own Bus on `instance`) publishes one
    /// sample on topic `name` either when `f` finishes (never, if
    /// `publish_at_once` is false) or, as a rescue if `f` hangs, after
    /// [`GUARD`]. The publisher lives until `f` returns. Returns whether the
    /// rescue fired.
    fn with_rescue_publisher(
        instance: &str,
        name: &'static str,
        publish_at_once: bool,
        f: impl FnOnce(),
    ) -> bool {
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
        let inst = instance.to_string();
        let h = std::thread::spawn(move || {
            let b = Bus::open(&BusOptions::new(&inst, "helper").with_events(true)).unwrap();
            let mut p = b.publisher_on::<LockstepAck>(name).unwrap();
            ready_tx.send(()).unwrap();
            let rescue = if publish_at_once {
                false
            } else {
                done_rx.recv_timeout(GUARD).is_err()
            };
            if publish_at_once || rescue {
                p.publish(&LockstepAck {
                    tick: 7,
                    ..Default::default()
                })
                .unwrap();
            }
            // keep the publisher alive until `f` is done: iceoryx2 drops
            // the unread samples of a publisher that goes away
            let _ = done_rx.recv_timeout(GUARD);
            rescue
        });
        ready_rx.recv().unwrap();
        f();
        let _ = done_tx.send(());
        drop(done_tx);
        h.join().unwrap()
    }

    fn waiters(b: &Bus) -> (Waiter, Waiter, [crate::Subscriber<LockstepAck>; 2]) {
        let sa = b.subscriber_on::<LockstepAck>("a").unwrap();
        let sb = b.subscriber_on::<LockstepAck>("b").unwrap();
        let mut one = b.waiter(WaitStrategy::Event).unwrap();
        one.attach(&sa).unwrap();
        let mut two = b.waiter(WaitStrategy::Event).unwrap();
        two.attach(&sb).unwrap();
        two.attach(&sa).unwrap();
        (one, two, [sa, sb])
    }

    /// Regression: a remaining time under 1 µs became `SO_RCVTIMEO {0,0}`
    /// ("no timeout") inside iceoryx2 and blocked until the next
    /// notification (here: the rescue sample, turning Timeout into Ready).
    #[test]
    fn past_and_sub_microsecond_deadlines_time_out_without_blocking() {
        let inst = instance("past");
        let b = Bus::open(&BusOptions::new(&inst, "n").with_events(true)).unwrap();
        let _pb = b.publisher_on::<LockstepAck>("b").unwrap();
        let (mut one, mut two, _subs) = waiters(&b);
        let rescued = with_rescue_publisher(&inst, "a", false, || {
            for w in [&mut one, &mut two] {
                let now = now_ns();
                assert_eq!(w.wait_until(now - 1_000).unwrap(), WaitOutcome::Timeout);
                assert_eq!(w.wait_until(now_ns()).unwrap(), WaitOutcome::Timeout);
                for ahead in [1, 100, 500, 999, 1_500] {
                    let d = now_ns() + ahead;
                    assert_eq!(w.wait_until(d).unwrap(), WaitOutcome::Timeout);
                    assert!(now_ns() >= d);
                }
                assert_eq!(w.wait_for(0).unwrap(), WaitOutcome::Timeout);
            }
        });
        assert!(!rescued, "a wait blocked until the rescue notification");
    }

    #[test]
    fn scheduled_spin_outcomes() {
        let inst = instance("sched");
        let b = Bus::open(&BusOptions::new(&inst, "n")).unwrap();
        let mut p = b.publisher_on::<LockstepAck>("a").unwrap();
        let mut s = b.subscriber_on::<LockstepAck>("a").unwrap();
        let mut w = b.waiter(WaitStrategy::SleepSpin { spin_us: 50 }).unwrap();
        w.attach(&s).unwrap();
        // Nothing expected, nothing comes: one sleep to the deadline.
        for expected in [None, Some(now_ns() + 300_000), Some(now_ns() - 5_000_000)] {
            let d = now_ns() + 1_000_000;
            assert_eq!(w.wait_expected(expected, d).unwrap(), WaitOutcome::Timeout);
            assert!(now_ns() >= d, "returned before the deadline ({expected:?})");
        }
        // Queued data returns at once, whatever is expected.
        p.publish(&LockstepAck::default()).unwrap();
        let far = now_ns() + 10_000_000_000;
        for expected in [None, Some(far), Some(now_ns())] {
            assert_eq!(
                w.wait_expected(expected, far).unwrap(),
                WaitOutcome::Ready,
                "{expected:?}"
            );
        }
        assert!(s.receive().unwrap().is_some());
        drop(p); // one publisher per topic: the helper's is next
        // Data published while waiting is found (by the spin, or late by the
        // sleep-poll) before the deadline.
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
        let inst2 = inst.clone();
        let h = std::thread::spawn(move || {
            let b = Bus::open(&BusOptions::new(&inst2, "helper")).unwrap();
            let mut p = b.publisher_on::<LockstepAck>("a").unwrap();
            ready_tx.send(()).unwrap();
            // Publish a little after the waiter starts (ordering only).
            std::thread::sleep(Duration::from_millis(2));
            p.publish(&LockstepAck::default()).unwrap();
            // Keep the publisher (and its sample) until the waiter is done.
            let _ = done_rx.recv_timeout(GUARD);
        });
        ready_rx.recv().unwrap();
        let d = now_ns() + 3_000_000_000;
        let expected = now_ns() + 2_000_000;
        assert_eq!(
            w.wait_expected(Some(expected), d).unwrap(),
            WaitOutcome::Ready
        );
        assert!(now_ns() < d);
        // Other strategies ignore the expectation.
        let mut e = b.waiter(WaitStrategy::Poll).unwrap();
        e.attach(&s).unwrap();
        let d = now_ns() + 200_000;
        assert_eq!(e.wait_expected(None, d).unwrap(), WaitOutcome::Ready);
        let _ = done_tx.send(());
        h.join().unwrap();
    }

    /// `sleep_to_spin_start` sleeps (no spin) to `expected − spin_us`, says
    /// `Ready` at once for queued data, and is `None` without a spin (other
    /// strategies, no queues); `wait_expected` then spins at once.
    #[test]
    fn sleep_to_spin_start_ends_where_the_spin_begins() {
        let inst = instance("spinstart");
        let b = Bus::open(&BusOptions::new(&inst, "n")).unwrap();
        let mut p = b.publisher_on::<LockstepAck>("a").unwrap();
        let mut s = b.subscriber_on::<LockstepAck>("a").unwrap();
        let strategy = WaitStrategy::SleepSpin { spin_us: 200 };
        let mut w = b.waiter(strategy).unwrap();
        assert_eq!(w.sleep_to_spin_start(now_ns() + 1_000_000).unwrap(), None);
        w.attach(&s).unwrap();
        for ahead in [3_000_000u64, 300_000, 0] {
            let expected = now_ns() + ahead;
            let out = w.sleep_to_spin_start(expected).unwrap();
            assert_eq!(out, Some(WaitOutcome::Timeout), "{ahead}");
            assert!(now_ns() >= expected.saturating_sub(200_000), "{ahead}");
        }
        // Long past: returns at once (nothing to sleep for).
        assert_eq!(
            w.sleep_to_spin_start(now_ns() - 5_000_000).unwrap(),
            Some(WaitOutcome::Timeout)
        );
        // Queued data: Ready without sleeping, however far the spin.
        p.publish(&LockstepAck::default()).unwrap();
        let t0 = now_ns();
        let far = t0 + 10_000_000_000;
        assert_eq!(
            w.sleep_to_spin_start(far).unwrap(),
            Some(WaitOutcome::Ready)
        );
        assert!(now_ns() < far - 200_000);
        assert!(s.receive().unwrap().is_some());
        // The other strategies have no spin start (an event waiter needs a
        // bus with events).
        let eb = Bus::open(&BusOptions::new(&inst, "e").with_events(true)).unwrap();
        let es = eb.subscriber_on::<LockstepAck>("a").unwrap();
        let mut o = eb.waiter(WaitStrategy::Event).unwrap();
        o.attach(&es).unwrap();
        assert_eq!(o.sleep_to_spin_start(now_ns()).unwrap(), None);
        let mut o = b.waiter(WaitStrategy::Poll).unwrap();
        o.attach(&s).unwrap();
        assert_eq!(o.sleep_to_spin_start(now_ns()).unwrap(), None);
    }

    /// A scheduled spin whose data misses the spin window waits for it on
    /// the bus event with `with_event_fallback` (no sleep-poll slices), and
    /// sleep-polls without it; the notifications of data taken while
    /// spinning do not end a later wait early.
    #[test]
    fn late_data_of_a_scheduled_spin_is_waited_for_by_event() {
        let inst = instance("late");
        let b = Bus::open(&BusOptions::new(&inst, "n").with_events(true)).unwrap();
        let mut p = b.publisher_on::<LockstepAck>("a").unwrap();
        let mut s = b.subscriber_on::<LockstepAck>("a").unwrap();
        let strategy = WaitStrategy::SleepSpin { spin_us: 50 };
        let mut ev = b.waiter(strategy).unwrap().with_event_fallback();
        ev.attach(&s).unwrap();
        let mut poll = b.waiter(strategy).unwrap();
        poll.attach(&s).unwrap();
        // A sample taken at once leaves its notification pending.
        p.publish(&LockstepAck::default()).unwrap();
        assert_eq!(
            ev.wait_expected(Some(now_ns()), now_ns() + 1_000_000_000)
                .unwrap(),
            WaitOutcome::Ready
        );
        assert!(s.receive().unwrap().is_some());
        // Expected long ago: the spin window is over, the data is late.
        for w in [&mut ev, &mut poll] {
            let d = now_ns() + 5_000_000;
            let expected = Some(now_ns() - 10_000_000);
            assert_eq!(w.wait_expected(expected, d).unwrap(), WaitOutcome::Timeout);
            assert!(now_ns() >= d);
        }
        let (e, q) = (ev.late_counts(), poll.late_counts());
        assert_eq!(e.late_waits, 1);
        assert!(e.event_blocks >= 1, "{e:?}");
        assert_eq!(e.poll_slices, 0, "{e:?}");
        assert_eq!(q.late_waits, 1);
        assert_eq!(q.event_blocks, 0, "{q:?}");
        assert!(q.poll_slices >= 1, "{q:?}");
        // Late data wakes the event wait.
        drop(p);
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let inst2 = inst.clone();
        let h = std::thread::spawn(move || {
            let b = Bus::open(&BusOptions::new(&inst2, "helper").with_events(true)).unwrap();
            let mut p = b.publisher_on::<LockstepAck>("a").unwrap();
            std::thread::sleep(Duration::from_millis(2)); // ordering only
            p.publish(&LockstepAck::default()).unwrap();
            let _ = done_rx.recv_timeout(GUARD);
        });
        let d = now_ns() + 3_000_000_000;
        assert_eq!(
            ev.wait_expected(Some(now_ns() - 10_000_000), d).unwrap(),
            WaitOutcome::Ready
        );
        assert!(now_ns() < d);
        let _ = done_tx.send(());
        h.join().unwrap();
    }

    #[test]
    fn deadline_ahead_times_out_at_or_after_deadline() {
        let inst = instance("ahead");
        let b = Bus::open(&BusOptions::new(&inst, "n").with_events(true)).unwrap();
        let _pa = b.publisher_on::<LockstepAck>("a").unwrap();
        let _pb = b.publisher_on::<LockstepAck>("b").unwrap();
        let (mut one, mut two, _subs) = waiters(&b);
        for w in [&mut one, &mut two] {
            for ahead in [2_000_000, 500_000, EVENT_SPIN_TAIL_NS, 1] {
                let d = now_ns() + ahead;
                assert_eq!(w.wait_until(d).unwrap(), WaitOutcome::Timeout);
                assert!(now_ns() >= d, "returned before the deadline");
            }
        }
    }

    /// Voluntary context switches of the calling thread so far (a block in
    /// the kernel counts one; a spin's `sched_yield` does not).
    fn voluntary_switches() -> i64 {
        // SAFETY: getrusage writes one rusage into the zeroed struct we own.
        let mut u: libc::rusage = unsafe { core::mem::zeroed() };
        // SAFETY: as above; RUSAGE_THREAD is the calling thread.
        assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) }, 0);
        u.ru_nvcsw
    }

    #[test]
    fn an_event_sleep_too_short_to_sleep_is_spun_and_a_long_one_sleeps() {
        let inst = instance("short");
        let b = Bus::open(&BusOptions::new(&inst, "n").with_events(true)).unwrap();
        let mut w = b.waiter(WaitStrategy::Event).unwrap();
        // Deadlines SHORT_SLEEP_SPIN_NS / 2 ahead: reached without blocking
        // (a clock_nanosleep that far ahead blocks and counts a voluntary
        // switch every time). A rare block for another reason is tolerated.
        let mut blocked = 0;
        for _ in 0..20 {
            let before = voluntary_switches();
            let d = now_ns() + SHORT_SLEEP_SPIN_NS / 2;
            assert_eq!(w.sleep_until(d), WaitOutcome::Timeout);
            assert!(now_ns() >= d, "returned before the deadline");
            blocked += i32::from(voluntary_switches() > before);
        }
        assert!(
            blocked <= 2,
            "{blocked} of 20 short sleeps blocked in the kernel"
        );
        // 2 ms ahead: a real sleep, every time.
        for _ in 0..3 {
            let before = voluntary_switches();
            let d = now_ns() + 2_000_000;
            assert_eq!(w.sleep_until(d), WaitOutcome::Timeout);
            assert!(now_ns() >= d);
            assert!(
                voluntary_switches() > before,
                "a 2 ms event-mode sleep did not sleep"
            );
        }
    }

    #[test]
    fn data_before_deadline_is_ready() {
        let inst = instance("ready");
        let b = Bus::open(&BusOptions::new(&inst, "n").with_events(true)).unwrap();
        let mut pb = b.publisher_on::<LockstepAck>("b").unwrap();
        let (mut one, mut two, mut subs) = waiters(&b);
        // queued before the wait, deadline 2 ms ahead ("b": only `two` sees it)
        pb.publish(&LockstepAck::default()).unwrap();
        assert_eq!(
            two.wait_until(now_ns() + 2_000_000).unwrap(),
            WaitOutcome::Ready
        );
        assert_eq!(
            one.wait_until(now_ns() + 2_000_000).unwrap(),
            WaitOutcome::Timeout
        );
        assert!(subs[1].latest().unwrap().is_some());
        // consumed; its notification drained or pending: no false Ready
        assert_eq!(
            two.wait_until(now_ns() + 2_000_000).unwrap(),
            WaitOutcome::Timeout
        );
        // published by a peer ("a") while blocked: wakes with Ready
        for w in [&mut one, &mut two] {
            let mut out = None;
            with_rescue_publisher(&inst, "a", true, || {
                out = Some(
                    w.wait_until(now_ns() + 2 * GUARD.as_nanos() as u64)
                        .unwrap(),
                );
            });
            assert_eq!(out, Some(WaitOutcome::Ready));
            assert_eq!(subs[0].latest().unwrap().map(|m| m.tick), Some(7));
            // The sample is taken; its notification, left for the next
            // block, is drained there: the next wait really blocks (a
            // stale one would make every ppoll return at once, no sleep).
            let before = voluntary_switches();
            assert_eq!(
                w.wait_until(now_ns() + 2_000_000).unwrap(),
                WaitOutcome::Timeout
            );
            assert!(
                voluntary_switches() > before,
                "the wait after a wake never blocked"
            );
        }
    }

    fn overshoot_stats(w: &mut Waiter) -> (u64, u64, u64) {
        let mut v = Vec::with_capacity(200);
        for _ in 0..200 {
            let d = now_ns() + 500_000;
            assert_eq!(w.wait_until(d).unwrap(), WaitOutcome::Timeout);
            v.push(now_ns().saturating_sub(d));
        }
        v.sort_unstable();
        (v[100], v[198], v[199])
    }

    /// Measurement, not a test: `cargo test -p kestrel-bus --release --
    /// --ignored --nocapture wait::tests::measure_overshoot`.
    #[test]
    #[ignore = "measurement: prints overshoot figures, asserts nothing on timing"]
    fn measure_overshoot() {
        let inst = instance("meas");
        let b = Bus::open(&BusOptions::new(&inst, "n").with_events(true)).unwrap();
        let _p1 = b.publisher_on::<LockstepAck>("a").unwrap();
        let _p2 = b.publisher_on::<LockstepAck>("b").unwrap();
        let s1 = b.subscriber_on::<LockstepAck>("a").unwrap();
        let s2 = b.subscriber_on::<LockstepAck>("b").unwrap();
        let mut w1 = b.waiter(WaitStrategy::Event).unwrap();
        w1.attach(&s1).unwrap();
        let (p50, p99, max) = overshoot_stats(&mut w1);
        println!(
            "event, 1 topic (Listener): wait_until(now+500us) overshoot p50 {p50} ns, p99 {p99} ns, max {max} ns"
        );
        let mut w2 = b.waiter(WaitStrategy::Event).unwrap();
        w2.attach(&s1).unwrap();
        w2.attach(&s2).unwrap();
        let (p50, p99, max) = overshoot_stats(&mut w2);
        println!(
            "event, 2 topics (WaitSet): wait_until(now+500us) overshoot p50 {p50} ns, p99 {p99} ns, max {max} ns"
        );
    }
}
