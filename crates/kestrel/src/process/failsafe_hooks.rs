//! Failsafe glue shared by the four processes: every node event
//! ([`kestrel_nodes::failsafe::FailsafeEvent`]) is logged with `tracing`,
//! counted in `ProcessStatus::failsafe_events` (activations) and copied into
//! `ProcessStatus::last_error`, and the status is published **at once** (not
//! on the 200 ms period), so the launcher sees every event and turns each one
//! into a `LogEvent` on the flight log's `/event` channel
//! (see `cmd::fly_events`).
//!
//! Events are rare (mode transitions), so the formatting done here is not on
//! the per-sample hot path of a fault-free flight.

use super::StatusReporter;
use kestrel_nodes::failsafe::TimedEvent;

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
