//! Restart policy of `kestrel fly` (real-time flights only): a process that
//! dies during the flight with a failure (non-zero exit or a signal) is
//! restarted after `restart_backoff_ms` if its `[processes.<name>] restart`
//! is `"on_failure"` and it has restarts left (`max_restarts`). The others
//! keep running: a restarted process rejoins the running stack (its bus node
//! cleans up the dead incarnation's resources on open). A restarted guidance
//! restarts its law from the current pose (q = ξ on its first pose: no thrust
//! jump) and is re-sent the newest applied operator setpoint by the launcher.
//!
//! Lockstep flights never restart: a dead process ends the run (the tick
//! hand-over cannot skip a hop).

use crate::process::Role;
use kestrel_config::{RestartPolicy, RestartSettings, StackConfig};
use std::process::ExitStatus;

/// Restart bookkeeping for the four roles.
#[derive(Debug)]
pub struct Supervisor {
    settings: [RestartSettings; 4],
    restarts: [u32; 4],
    pending: [Option<u64>; 4],
}

const ROLES: [Role; 4] = [Role::Io, Role::Attitude, Role::Guidance, Role::Vision];

fn idx(role: Role) -> usize {
    match role {
        Role::Io => 0,
        Role::Attitude => 1,
        Role::Guidance => 2,
        // The optional telemetry process shares vision's restart slot (both
        // are off the control path; `on_failure` by default).
        Role::Vision | Role::Telemetry => 3,
    }
}

impl Supervisor {
    /// From `[processes.*]` of `cfg` (defaults: guidance and vision
    /// `on_failure`, io and attitude `never`).
    pub fn new(cfg: &StackConfig) -> Self {
        let p = &cfg.processes;
        Self {
            settings: [
                p.io.restart_settings(false),
                p.attitude.restart_settings(false),
                p.guidance.restart_settings(true),
                p.vision.restart_settings(true),
            ],
            restarts: [0; 4],
            pending: [None; 4],
        }
    }

    /// `role` exited with `status` at `now_ns` (monotonic) during a real-time
    /// flight: the time of its restart, if the policy allows one.
    pub fn on_exit(&mut self, role: Role, status: ExitStatus, now_ns: u64) -> Option<u64> {
        let i = idx(role);
        let s = self.settings[i];
        if s.policy != RestartPolicy::OnFailure
            || status.success()
            || self.restarts[i] >= s.max_restarts
        {
            return None;
        }
        let at = now_ns + (s.backoff_ms * 1e6) as u64;
        self.pending[i] = Some(at);
        Some(at)
    }

    /// A role whose restart is due at `now_ns` (counted as restarted).
    pub fn due(&mut self, now_ns: u64) -> Option<Role> {
        for role in ROLES {
            let i = idx(role);
            if self.pending[i].is_some_and(|at| now_ns >= at) {
                self.pending[i] = None;
                self.restarts[i] += 1;
                return Some(role);
            }
        }
        None
    }

    /// Restarts of `role` so far.
    pub fn restarts(&self, role: Role) -> u32 {
        self.restarts[idx(role)]
    }
}
