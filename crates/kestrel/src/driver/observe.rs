//! The two observers every process can wrap around its driver: the
//! [`StatusObserver`] (counters, mode, events → `ProcessStatus`) and the
//! [`BenchObserver`] (`kestrel bench` hop and loop histograms).

use super::Observer;
use super::status::StatusReporter;
use crate::driver::bench_hooks::BenchHooks;
use kestrel_bus::msg::{ActuatorCommand, mode};
use kestrel_bus::now_ns;
use kestrel_nodes::failsafe::TimedEvent;
use kestrel_nodes::graph::{Mailbox, NodeId, NodeStatus, Port, Reject};
use kestrel_rt::Tick;

/// The stamp a regular output answers (for the worst-latency figure), or
/// `None` for outputs that answer no input (a watchdog's safe output, a
/// failsafe setpoint).
fn answered_stamp(port: Port, out: &Mailbox) -> impl Iterator<Item = u64> + '_ {
    let cmds = out
        .command
        .as_slice()
        .iter()
        .filter(move |_| port == Port::Command);
    let sps = out
        .attitude_setpoint
        .as_slice()
        .iter()
        .filter(move |_| port == Port::AttitudeSetpoint);
    let poses = out
        .pose
        .as_slice()
        .iter()
        .filter(move |_| port == Port::Pose);
    cmds.map(|c| c.header.source_stamp_ns)
        .chain(
            sps.filter(|s| s.mode == mode::NORMAL)
                .map(|s| s.header.source_stamp_ns),
        )
        .chain(poses.map(|p| p.header.stamp_ns))
        .filter(|s| *s != 0)
}

/// `ProcessStatus` from a driver's loop: loops, achieved rate (regular
/// outputs on the node's rate port), worst latency, mode, rejects, events.
#[derive(Debug)]
pub struct StatusObserver<'a> {
    status: &'a mut StatusReporter,
    rate_port: Port,
    /// The node counts its missed samples itself ([`NodeStatus::missed`]).
    missed_by_node: Option<u64>,
    /// Measure the worst latency (realtime: wall-clock stamps). In lockstep
    /// the stamps are stack time and `now` is wall time, so the difference
    /// means nothing: not measured (reported 0).
    latency: bool,
}

impl<'a> StatusObserver<'a> {
    /// Report into `status`, counting the rate on `rate_port`; the worst
    /// latency only when `realtime` (in lockstep the stamps are stack time).
    pub fn new(status: &'a mut StatusReporter, rate_port: Port, realtime: bool) -> Self {
        Self {
            status,
            rate_port,
            missed_by_node: None,
            latency: realtime,
        }
    }
}

impl Observer for StatusObserver<'_> {
    fn after_step(&mut self, now: u64, out: &Mailbox, status: NodeStatus) {
        let st = &mut *self.status;
        st.loops += 1;
        match status.rate_events {
            Some(n) => st.rate_events = n,
            None => {
                let regular = match self.rate_port {
                    Port::Truth => out.truth.len(),
                    port => answered_stamp(port, out).count(),
                };
                st.rate_events += regular as u64;
            }
        }
        match status.worst_latency_ns {
            Some(w) => st.worst_latency_ns = w,
            None if !self.latency => {}
            None => {
                for s in answered_stamp(self.rate_port, out) {
                    st.worst_latency_ns = st.worst_latency_ns.max(now.saturating_sub(s));
                }
            }
        }
        if let Some(m) = status.mode {
            st.mode = m;
        }
        st.rejected = status.rejected;
        self.missed_by_node = status.missed;
        if let Some(m) = status.missed {
            st.missed = m;
        }
        st.poll(now);
    }

    fn on_status_text(&mut self, text: &str) {
        self.status.set_last(text);
    }

    fn on_event(&mut self, now: u64, ev: &TimedEvent, status: NodeStatus) {
        let m = status.mode.unwrap_or(self.status.mode);
        self.status.report_event(now, ev, status.failsafe_events, m);
    }

    fn on_reject(&mut self, reason: Reject, status: NodeStatus) {
        self.status.rejected = status.rejected;
        match reason {
            Reject::Text(t) => self.status.report_reject(t),
            Reject::Land(r) => self.status.report_reject(&r.to_string()),
        }
    }

    fn idle(&mut self, now: u64) {
        self.status.poll_idle(now);
    }

    fn counters(&mut self, missed: u64, overruns: u64) {
        if self.missed_by_node.is_none() {
            self.status.missed = missed;
        }
        self.status.overruns = overruns;
    }

    fn started(&mut self, now: u64) {
        self.status.mode = mode::NORMAL;
        self.status.publish(now);
    }

    fn on_commands_applied(&mut self, now: u64, cmds: &[ActuatorCommand]) {
        for c in cmds {
            note_command_latency(&mut self.status.worst_latency_ns, now, c);
        }
    }
}

/// Sensor-to-motor latency of an applied command: now − the stamp of the IMU
/// sample it answers. A command that answers no IMU sample (attitude's safe
/// output after an IMU timeout carries `source_stamp_ns = 0`) has none.
pub fn note_command_latency(worst_ns: &mut u64, now_ns: u64, c: &ActuatorCommand) {
    if c.header.source_stamp_ns != 0 {
        *worst_ns = (*worst_ns).max(now_ns.saturating_sub(c.header.source_stamp_ns));
    }
}

/// `kestrel bench`'s hooks around a driver (see [`crate::driver::bench_hooks`]
/// for what each hop measures). In bench mode the publishers stamp the actual
/// publish time into the field each hop starts from.
#[derive(Debug)]
pub struct BenchObserver<'a> {
    hooks: &'a mut BenchHooks,
    node: NodeId,
}

impl<'a> BenchObserver<'a> {
    /// Hooks of `node`.
    pub fn new(hooks: &'a mut BenchHooks, node: NodeId) -> Self {
        Self { hooks, node }
    }
}

impl Observer for BenchObserver<'_> {
    fn on_inputs(&mut self, now: u64, inbox: &Mailbox) {
        let b = &mut *self.hooks;
        // Every wait of a sample- or period-driven loop ends in one step.
        b.on_wake(now);
        match self.node {
            NodeId::Attitude => {
                if let Some(sp) = inbox.attitude_setpoint.last() {
                    b.on_setpoint(sp.header.stamp_ns);
                }
                if let Some(imu) = inbox.imu.last() {
                    b.on_imu(imu.header.seq, imu.publish_ns, now);
                    b.on_attitude_input(imu.header.seq, imu.header.stamp_ns, imu.publish_ns, now);
                    b.loop_begin_event(imu.publish_ns, now, 0);
                }
            }
            NodeId::Guidance => {
                for p in inbox.pose.as_slice() {
                    b.on_pose(p.header.seq, p.receive_ns, now);
                }
                if let Some(p) = inbox.pose.last() {
                    b.loop_begin_event(p.receive_ns, now, 0);
                }
            }
            NodeId::Vision => {
                if let Some(t) = inbox.truth.last() {
                    b.loop_begin_event(t.header.stamp_ns, now, 0);
                }
            }
            NodeId::Io | NodeId::Telemetry => {}
        }
    }

    fn before_publish(&mut self, now: u64, out: &mut Mailbox) {
        match self.node {
            NodeId::Attitude => {
                for c in out.command.as_mut_slice() {
                    if c.header.source_stamp_ns != 0 {
                        // The command's stamp is its publish time; `now` is
                        // when the step (law + mixer) returned.
                        c.header.stamp_ns = now_ns();
                        self.hooks.on_control_step(c.header.stamp_ns);
                        self.hooks
                            .on_attitude_publish(c.header.source_seq, now, c.header.stamp_ns);
                    }
                }
            }
            NodeId::Guidance => {
                for sp in out.attitude_setpoint.as_mut_slice() {
                    if sp.mode == mode::NORMAL {
                        sp.header.stamp_ns = now_ns();
                    }
                }
            }
            NodeId::Vision => {
                for p in out.pose.as_mut_slice() {
                    p.receive_ns = now_ns();
                }
            }
            NodeId::Io => {
                for s in out.imu.as_mut_slice() {
                    s.publish_ns = now_ns();
                }
            }
            NodeId::Telemetry => {}
        }
    }

    fn after_step(&mut self, _now: u64, _out: &Mailbox, _status: NodeStatus) {
        if self.node != NodeId::Io {
            self.hooks.loop_end();
        }
    }

    fn wants_command_receipt(&self) -> bool {
        self.node == NodeId::Io
    }

    fn on_command_receipt(&mut self, c: &ActuatorCommand, now: u64) {
        self.hooks.on_command(c, now);
    }

    fn on_wake(&mut self, now: u64) {
        self.hooks.on_io_wake(now);
    }

    fn loop_begin(&mut self, tick: Tick) {
        // io: the pacer's wait for the plant tick returned.
        self.hooks
            .on_wake(tick.deadline_ns.saturating_add(tick.late_ns));
        self.hooks.loop_begin(tick);
    }

    fn loop_end(&mut self) {
        self.hooks.loop_end();
    }
}

/// systemd's readiness and watchdog (`Type=notify`, `WatchdogSec=`): `READY=1`
/// when the driver's loop starts, `WATCHDOG=1` from the loop itself on every
/// step and wait (rate-limited by the notifier), so a stuck loop stops
/// feeding it and systemd restarts the unit. Outside systemd a no-op.
#[derive(Debug)]
pub struct SystemdObserver<'a> {
    notifier: &'a mut kestrel_rt::watchdog::Notifier,
    ready: bool,
}

impl<'a> SystemdObserver<'a> {
    /// Notify through `notifier`.
    pub fn new(notifier: &'a mut kestrel_rt::watchdog::Notifier) -> Self {
        Self {
            notifier,
            ready: false,
        }
    }

    fn feed(&mut self, now: u64) {
        if !self.ready {
            self.ready = true;
            if let Err(e) = self.notifier.ready() {
                tracing::warn!(error = %e, "cannot notify systemd (READY=1)");
            }
        }
        // A refused send is counted by the notifier and retried next time.
        let _ = self.notifier.watchdog(now);
    }
}

impl Observer for SystemdObserver<'_> {
    fn after_step(&mut self, now: u64, _out: &Mailbox, _status: NodeStatus) {
        self.feed(now);
    }
    fn idle(&mut self, now: u64) {
        self.feed(now);
    }
    fn started(&mut self, now: u64) {
        self.feed(now);
    }
}
