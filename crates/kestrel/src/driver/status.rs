//! `ProcessStatus` publication: the counters a driver's [`super::observe::StatusObserver`]
//! keeps, published about every [`STATUS_PERIOD_NS`].
//!
//! Failsafe glue shared by every process: every node event
//! ([`kestrel_nodes::failsafe::FailsafeEvent`]) is logged with `tracing`,
//! counted in `ProcessStatus::failsafe_events` (activations) and copied into
//! `ProcessStatus::last_error`, and the status is published **at once** (not
//! on the 200 ms period), so the launcher sees every event and turns each one
//! into a `LogEvent` on the flight log's `/event` channel
//! (see `cmd::fly_events`). Events are rare (mode transitions), so the
//! formatting done here is not on the per-sample hot path of a fault-free
//! flight.

use anyhow::Context;
use kestrel_bus::msg::{ProcessStatus, mode};
use kestrel_bus::{Bus, Publisher};
use kestrel_nodes::failsafe::TimedEvent;

/// Status publication period, ns (~5 Hz).
pub const STATUS_PERIOD_NS: u64 = 200_000_000;
/// Samples of (time, count) kept for the achieved rate: the rate is measured
/// over the oldest kept sample, i.e. over ≥ 1 s once running.
const RATE_HISTORY: usize = 6;

/// Publishes this process's [`ProcessStatus`] about every
/// [`STATUS_PERIOD_NS`]. The process updates the public counters in place
/// (plain integer stores: allowed in the hot path); [`StatusReporter::poll`]
/// publishes when due.
#[derive(Debug)]
pub struct StatusReporter {
    publisher: Publisher<ProcessStatus>,
    msg: ProcessStatus,
    next_ns: u64,
    history: [(u64, u64); RATE_HISTORY],
    history_len: usize,
    history_pos: usize,
    /// Loop iterations so far.
    pub loops: u64,
    /// Events counted for the achieved rate (e.g. poses for vision), so far.
    pub rate_events: u64,
    /// Overruns so far.
    pub overruns: u64,
    /// Missed input samples so far.
    pub missed: u64,
    /// Rejected inputs so far.
    pub rejected: u64,
    /// Worst latency so far, ns.
    pub worst_latency_ns: u64,
    /// Current mode (`kestrel_bus::msg::mode`).
    pub mode: u32,
}

impl StatusReporter {
    /// A reporter for `role` publishing on `bus`.
    ///
    /// # Errors
    /// The bus error if the status topic cannot be opened.
    pub fn new(bus: &Bus, process: u32, configured_rate_hz: f64) -> anyhow::Result<Self> {
        let publisher = bus
            .publisher::<ProcessStatus>()
            .context("cannot publish on the status topic")?;
        let msg = ProcessStatus {
            process,
            pid: std::process::id(),
            configured_rate_hz,
            ..ProcessStatus::default()
        };
        Ok(Self {
            publisher,
            msg,
            next_ns: 0,
            history: [(0, 0); RATE_HISTORY],
            history_len: 0,
            history_pos: 0,
            loops: 0,
            rate_events: 0,
            overruns: 0,
            missed: 0,
            rejected: 0,
            worst_latency_ns: 0,
            mode: mode::STARTING,
        })
    }

    /// Store `text` as the last error / event (no allocation).
    pub fn set_last(&mut self, text: &str) {
        self.msg.set_last_error(text);
    }

    /// Publish if the status period elapsed at `now` (monotonic ns).
    pub fn poll(&mut self, now: u64) {
        if now >= self.next_ns {
            self.publish(now);
        }
    }

    /// [`StatusReporter::poll`] for a process that is waiting: also hand
    /// the newest status to subscribers that joined since the last publish
    /// (iceoryx2 delivers history from the publisher's side only), so the
    /// lockstep owner's start-up wait sees a node's announcement at once,
    /// not up to [`STATUS_PERIOD_NS`] later. Cheap when nobody joined.
    pub fn poll_idle(&mut self, now: u64) {
        if now >= self.next_ns {
            self.publish(now);
        } else {
            let _ = self.publisher.deliver_history();
        }
    }

    /// Publish now (start-up announcement, final status).
    pub fn publish(&mut self, now: u64) {
        self.next_ns = now.saturating_add(STATUS_PERIOD_NS);
        // Rate over the oldest kept (time, count) sample.
        let oldest = if self.history_len < RATE_HISTORY {
            self.history[0]
        } else {
            self.history[self.history_pos]
        };
        let rate = if self.history_len > 0 && now > oldest.0 {
            (self.rate_events - oldest.1) as f64 * 1e9 / (now - oldest.0) as f64
        } else {
            0.0
        };
        self.history[self.history_pos] = (now, self.rate_events);
        self.history_pos = (self.history_pos + 1) % RATE_HISTORY;
        self.history_len = (self.history_len + 1).min(RATE_HISTORY);
        let m = &mut self.msg;
        m.header.stamp_ns = now;
        m.loop_count = self.loops;
        m.overruns = self.overruns;
        m.missed_samples = self.missed;
        m.rejected_inputs = self.rejected;
        m.worst_latency_ns = self.worst_latency_ns;
        m.achieved_rate_hz = rate;
        m.mode = self.mode;
        let msg = self.msg;
        if let Err(e) = self.publisher.publish(&msg) {
            tracing::warn!(error = %e, "cannot publish status");
        }
    }
}

impl StatusReporter {
    /// Report one node event at wall/bus time `now` (monotonic ns):
    /// log it (warn for activations, info for recoveries), store its text as
    /// the last error, set the activation count `failsafe_total` and the
    /// current `mode`, and publish the status immediately.
    pub fn report_event(&mut self, now: u64, ev: &TimedEvent, failsafe_total: u64, mode: u32) {
        let text = ev.event.to_string();
        if ev.event.is_activation() {
            tracing::warn!(node_time_ns = ev.t_ns, "{text}");
        } else {
            tracing::info!(node_time_ns = ev.t_ns, "{text}");
        }
        self.msg.failsafe_events = failsafe_total;
        self.mode = mode;
        self.set_last(&text);
        self.publish_now(now);
    }

    /// Report a rejected input (pose, setpoint) with its reason: logged at
    /// warn, counted by the caller in [`StatusReporter::rejected`], text kept
    /// as the last error (published with the next periodic status).
    pub fn report_reject(&mut self, reason: &str) {
        tracing::warn!("{reason}");
        self.set_last(reason);
    }

    /// Publish the current counters without touching the rate history (an
    /// event publication must not distort the achieved-rate window).
    fn publish_now(&mut self, now: u64) {
        let m = &mut self.msg;
        m.header.stamp_ns = now;
        m.loop_count = self.loops;
        m.overruns = self.overruns;
        m.missed_samples = self.missed;
        m.rejected_inputs = self.rejected;
        m.worst_latency_ns = self.worst_latency_ns;
        m.mode = self.mode;
        let msg = self.msg;
        if let Err(e) = self.publisher.publish(&msg) {
            tracing::warn!(error = %e, "cannot publish status");
        }
    }
}
