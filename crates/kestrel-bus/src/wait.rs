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
//!   during the sleep is noticed when the sleep ends.
//!
//! Every strategy returns [`WaitOutcome::Terminated`] promptly after SIGINT or
//! SIGTERM (blocking sleeps are cut into slices of at most
//! [`SIGNAL_SLICE_NS`], so even a signal that lands just before the process
//! blocks is seen within that time).

use crate::subscriber::{Probe, Subscriber};
use crate::time::{latch_termination, now_ns, sleep_until_abs, termination_requested};
use crate::topic::Topic;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::rc::Rc;
use std::time::Duration;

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
    waitset: Option<WaitSet<ipc::Service>>,
    entries: Vec<Entry>,
}

impl Waiter {
    pub(crate) fn new(strategy: WaitStrategy) -> Result<Self, WaitError> {
        Ok(Self {
            strategy,
            waitset: None,
            entries: Vec::new(),
        })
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
        let listener = if self.strategy == WaitStrategy::Event {
            match sub.listener() {
                Some(Ok(l)) => Some(l),
                Some(Err(reason)) => {
                    return Err(WaitError::Listener {
                        topic: sub.topic().to_string(),
                        reason,
                    });
                }
                None => return Err(WaitError::EventsDisabled),
            }
        } else {
            None
        };
        if self.strategy == WaitStrategy::Event
            && self.waitset.is_none()
            && !self.entries.is_empty()
        {
            self.waitset = Some(
                WaitSetBuilder::new()
                    .create::<ipc::Service>()
                    .map_err(|e| WaitError::WaitSet {
                        reason: format!("{e:?}"),
                    })?,
            );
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
        let mut spins = 0u32;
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
                    let slice = (deadline_ns - now).min(SIGNAL_SLICE_NS);
                    if let Some(out) = self.block_on_events(slice)? {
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
                        sleep_until_abs(spin_from.min(now + SIGNAL_SLICE_NS));
                    } else if let Some(out) = spin_until_ready(self, deadline_ns, &mut spins)? {
                        return Ok(out);
                    }
                }
            }
        }
    }

    /// Block up to `slice_ns` on the listeners. `Some(outcome)` ends the wait.
    fn block_on_events(&mut self, slice_ns: u64) -> Result<Option<WaitOutcome>, WaitError> {
        let timeout = Duration::from_nanos(slice_ns);
        if self.entries.len() == 1 {
            let e = &self.entries[0];
            let Some(l) = &e.listener else {
                return Err(WaitError::EventsDisabled);
            };
            return match l.timed_wait(|_| {}, timeout) {
                Ok(_) => Ok(None),
                Err(ListenerWaitError::InterruptSignal) => Ok(None),
                Err(err) => Err(WaitError::Listener {
                    topic: e.topic.clone(),
                    reason: format!("{err:?}"),
                }),
            };
        }
        let Some(ws) = &self.waitset else {
            return Err(WaitError::WaitSet {
                reason: "no WaitSet although several topics are attached".into(),
            });
        };
        // The guards borrow the WaitSet and the listeners, so they are
        // re-created per wait (one epoll_ctl add + remove per topic).
        let mut guards = Vec::with_capacity(self.entries.len());
        for e in &self.entries {
            if let Some(l) = &e.listener {
                guards.push(
                    ws.attach_notification(l)
                        .map_err(|err| WaitError::WaitSet {
                            reason: format!("attach {}: {err:?}", e.topic),
                        })?,
                );
            }
        }
        let r = ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout);
        drop(guards);
        match r {
            Ok(WaitSetRunResult::TerminationRequest) => {
                latch_termination();
                return Ok(Some(WaitOutcome::Terminated));
            }
            Ok(_) => {}
            Err(err) => {
                return Err(WaitError::WaitSet {
                    reason: format!("{err:?}"),
                });
            }
        }
        // Consume the notifications so the next wait blocks again.
        for e in &self.entries {
            if let Some(l) = &e.listener {
                match l.try_wait(|_| {}) {
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(err) => {
                        return Err(WaitError::Listener {
                            topic: e.topic.clone(),
                            reason: format!("{err:?}"),
                        });
                    }
                }
            }
        }
        Ok(None)
    }

    /// Sleep (or spin, per strategy) until `deadline_ns`, ignoring data:
    /// absolute-deadline pacing for fixed-rate loops. Returns
    /// [`WaitOutcome::Timeout`] when the deadline is reached or
    /// [`WaitOutcome::Terminated`] on SIGINT/SIGTERM. Event mode uses
    /// `clock_nanosleep(TIMER_ABSTIME)`, so there is no drift.
    pub fn sleep_until(&mut self, deadline_ns: u64) -> WaitOutcome {
        let spin_ns = match self.strategy {
            WaitStrategy::Event => 0,
            WaitStrategy::Poll => u64::MAX,
            WaitStrategy::SleepSpin { spin_us } => u64::from(spin_us) * 1_000,
        };
        let spin_from = deadline_ns.saturating_sub(spin_ns);
        let mut spins = 0u32;
        loop {
            if termination_requested() {
                return WaitOutcome::Terminated;
            }
            let now = now_ns();
            if now >= deadline_ns {
                return WaitOutcome::Timeout;
            }
            if now < spin_from {
                sleep_until_abs(spin_from.min(now + SIGNAL_SLICE_NS));
            } else {
                while now_ns() < deadline_ns {
                    core::hint::spin_loop();
                    spins += 1;
                    if spins >= SPINS_PER_SIGNAL_CHECK {
                        spins = 0;
                        if termination_requested() {
                            return WaitOutcome::Terminated;
                        }
                    }
                }
            }
        }
    }
}

/// Spin until data, the deadline, or termination. `None` never returned
/// except to re-run the outer loop after a termination check interval.
fn spin_until_ready(
    w: &Waiter,
    deadline_ns: u64,
    spins: &mut u32,
) -> Result<Option<WaitOutcome>, WaitError> {
    loop {
        if w.any_ready()? {
            return Ok(Some(WaitOutcome::Ready));
        }
        if now_ns() >= deadline_ns {
            return Ok(Some(WaitOutcome::Timeout));
        }
        core::hint::spin_loop();
        *spins += 1;
        if *spins >= SPINS_PER_SIGNAL_CHECK {
            *spins = 0;
            return Ok(None);
        }
    }
}
