//! Test-only fault injection into the real processes (`[faults]` of the
//! configuration; off by default and in every shipped configuration).
//!
//! Malformed poses cannot come from a separate injector process (the pose
//! topic allows one publisher), so the vision process itself publishes, after
//! every `faults.malformed_pose_every_n`-th real pose, one malformed pose
//! built from it by [`PoseFault::build`] (the kinds of [`PoseFault::ALL`] in
//! turn: invalid flag, NaN, out of bounds, future, too old, duplicate, out of
//! order, jump). Each is built so that guidance's pose gate must reject it;
//! the flight is then identical to one without injection (lockstep:
//! byte-identical to `kestrel sim`), and guidance counts each rejection.

use kestrel_bus::msg::PoseSample;
use kestrel_config::StackConfig;
use kestrel_nodes::faults::PoseFault;
use kestrel_nodes::validate::PoseGateParams;

/// Builds the malformed poses of `[faults] malformed_pose_every_n`.
#[derive(Debug, Clone)]
pub struct PoseInjector {
    every_n: u64,
    real: u64,
    next_kind: usize,
    gate: PoseGateParams,
    /// Malformed poses built so far.
    pub injected: u64,
}

impl PoseInjector {
    /// From `[faults]` and `[pose_gate]` of `cfg`.
    pub fn from_config(cfg: &StackConfig) -> Self {
        Self {
            every_n: cfg.faults.malformed_pose_every_n,
            real: 0,
            next_kind: 0,
            gate: PoseGateParams::from_config(cfg),
            injected: 0,
        }
    }

    /// After the real pose `p` was published: the malformed pose to publish
    /// now, if one is due (never when injection is off).
    pub fn after(&mut self, p: &PoseSample) -> Option<PoseSample> {
        if self.every_n == 0 {
            return None;
        }
        self.real += 1;
        if !self.real.is_multiple_of(self.every_n) {
            return None;
        }
        let kind = PoseFault::ALL[self.next_kind % PoseFault::ALL.len()];
        self.next_kind += 1;
        let bad = kind.build(p, p.receive_ns, &self.gate)?;
        self.injected += 1;
        tracing::debug!(?kind, "injecting a malformed pose ([faults])");
        Some(bad)
    }
}
