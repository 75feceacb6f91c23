//! The in-process driver (`kestrel_nodes::driver`): a non-finite state
//! stops the run at once with the tick named.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{ActuatorCommand, ImuSample, PlantTruth};
use kestrel_nodes::IoBackend;
use kestrel_nodes::driver::{Graph, NonFiniteState};
use kestrel_nodes::graph::{Mailbox, Node, NodeDecl, NodeId, Phase, Port, Trigger};
use kestrel_nodes::sim::NoObserver;
use kestrel_nodes::tasks::IoTask;

/// A plant whose state turns NaN at tick `bad`.
struct Diverging {
    tick: u64,
    bad: u64,
}

impl IoBackend for Diverging {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        let mut t = PlantTruth {
            quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..PlantTruth::default()
        };
        t.header.stamp_ns = self.tick * 1_000_000;
        if self.tick >= self.bad {
            t.velocity_mps[2] = f64::NAN;
        }
        (t, None)
    }
    fn apply(&mut self, _cmd: &ActuatorCommand) {}
    fn step(&mut self) {
        self.tick += 1;
    }
    fn tick(&self) -> u64 {
        self.tick
    }
    fn time_ns(&self) -> u64 {
        self.tick * 1_000_000
    }
}

/// A node that does nothing, in the slot of `id`.
struct Idle(NodeId);

impl Node for Idle {
    fn decl(&self) -> NodeDecl {
        NodeDecl {
            id: self.0,
            inputs: &[],
            outputs: &[],
            trigger: Trigger::Period,
            period_ticks: 1,
            period_ns: 1_000_000,
            rate_port: Port::Pose,
            idle_without_input: false,
        }
    }
    fn step(&mut self, _phase: Phase, _t: u64, _inbox: &Mailbox, _out: &mut Mailbox) {}
}

#[test]
fn a_non_finite_state_stops_the_run_at_its_tick() {
    let cfg = kestrel_config::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper.toml"
    ))
    .unwrap();
    let mut io = IoTask::new(Diverging { tick: 0, bad: 7 }, &cfg);
    let (mut v, mut g, mut a) = (
        Idle(NodeId::Vision),
        Idle(NodeId::Guidance),
        Idle(NodeId::Attitude),
    );
    let mut graph = Graph::new(&mut io, &mut v, &mut g, &mut a).unwrap();
    let err = graph.run(100, 1_000_000, &mut NoObserver).unwrap_err();
    assert_eq!(
        err,
        NonFiniteState {
            tick: 7,
            t_s: 0.007
        }
    );
    assert!(err.to_string().contains("non-finite"), "{err}");
    // The plant stopped where it diverged: nothing ran past tick 7.
    assert_eq!(io.backend().tick, 7);
}

#[test]
fn nodes_in_the_wrong_slot_are_refused() {
    let cfg = kestrel_config::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper.toml"
    ))
    .unwrap();
    let mut io = IoTask::new(Diverging { tick: 0, bad: 7 }, &cfg);
    let (mut v, mut g, mut a) = (
        Idle(NodeId::Guidance),
        Idle(NodeId::Vision),
        Idle(NodeId::Attitude),
    );
    assert!(Graph::new(&mut io, &mut v, &mut g, &mut a).is_err());
}

/// A backend that reports a fatal fault at tick `bad` and records every
/// command it is given.
struct Failing {
    tick: u64,
    bad: u64,
    pending: Option<kestrel_nodes::BackendFault>,
    applied: Vec<(u64, u32)>,
}

impl IoBackend for Failing {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        if self.tick == self.bad {
            self.pending = Some(kestrel_nodes::BackendFault {
                kind: kestrel_nodes::BackendFaultKind::Lost,
                fatal: true,
            });
        }
        let t = PlantTruth {
            quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..PlantTruth::default()
        };
        (t, None)
    }
    fn apply(&mut self, cmd: &ActuatorCommand) {
        self.applied.push((self.tick, cmd.armed));
    }
    fn step(&mut self) {
        self.tick += 1;
    }
    fn tick(&self) -> u64 {
        self.tick
    }
    fn time_ns(&self) -> u64 {
        self.tick * 1_000_000
    }
    fn fault(&mut self) -> Option<kestrel_nodes::BackendFault> {
        self.pending.take()
    }
}

#[test]
fn a_fatal_backend_fault_disarms_for_good_and_is_reported_once() {
    let cfg = kestrel_config::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper.toml"
    ))
    .unwrap();
    let backend = Failing {
        tick: 0,
        bad: 3,
        pending: None,
        applied: Vec::new(),
    };
    let mut io = IoTask::new(backend, &cfg);
    let armed = ActuatorCommand {
        armed: 1,
        ..ActuatorCommand::default()
    };
    let mut events = Vec::new();
    for k in 0..6u64 {
        let t = k * 1_000_000;
        let mut inbox = Mailbox::default();
        let mut out = Mailbox::default();
        io.step(Phase::Sense, t, &inbox, &mut out);
        while let Some(e) = io.pop_event() {
            events.push(e);
        }
        inbox.command.push(armed);
        io.step(Phase::Act, t, &inbox, &mut out);
        assert_eq!(io.fatal(), k >= 3, "tick {k}");
    }
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0].t_ns, 3_000_000);
    assert!(events[0].event.is_activation());
    assert!(
        events[0].event.to_string().contains("DISARM"),
        "{}",
        events[0].event
    );
    assert!(io.finished());
    // Armed commands pass before the fault; from tick 3 on only the
    // disarmed output reaches the backend, whatever attitude sends.
    let applied = &io.backend().applied;
    assert!(applied.iter().filter(|(k, _)| *k < 3).all(|(_, a)| *a == 1));
    assert!(
        applied
            .iter()
            .filter(|(k, _)| *k >= 3)
            .all(|(_, a)| *a == 0)
    );
    assert_eq!(applied.iter().filter(|(k, _)| *k >= 3).count(), 3);
}
