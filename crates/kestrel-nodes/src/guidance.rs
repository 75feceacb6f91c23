//! The guidance node: the position-only feedback law (16)–(19), (11) of the
//! paper, run on poses and publishing [`AttitudeSetpoint`]s.

use crate::convert::{arr3, row_major};
use kestrel_bus::msg::{
    AttitudeSetpoint, Header, PoseSample, PositionSetpoint, mode, pose_validity,
};
use kestrel_config::{GuidanceTrigger, StackConfig};
use kestrel_control::ParamError;
use kestrel_control::position::{PositionController, PositionInput, PositionParams};
use nalgebra::Vector3;

/// Guidance: owns the [`PositionController`], the setpoint χd (inertial, e3
/// down, m) and the desired yaw ψd (rad).
///
/// - Trigger `pose`: [`GuidanceNode::on_pose`] runs the law on every new valid
///   pose; the elapsed time `dt` of the sampled law is the difference of the
///   poses' **capture** stamps (so latency does not distort it).
/// - Trigger `fixed_rate`: [`GuidanceNode::on_pose`] only stores the newest
///   pose and [`GuidanceNode::on_tick`] runs the law on it every period;
///   `dt` is the time between updates (the pose is held in between).
///
/// The first update resets the law's virtual state to the first position error,
/// q(0) = ξ(0) (α(0) = 0), as in the paper.
#[derive(Debug, Clone)]
pub struct GuidanceNode {
    ctrl: PositionController,
    trigger: GuidanceTrigger,
    chi_d_m: Vector3<f64>,
    yaw_d_rad: f64,
    newest_pose: Option<PoseSample>,
    last_pose_stamp_ns: Option<u64>,
    last_update_ns: Option<u64>,
    started: bool,
    seq: u64,
}

impl GuidanceNode {
    /// A guidance node with setpoint `chi_d_m` (m, inertial, e3 down) and yaw
    /// `yaw_d_rad` (rad).
    ///
    /// # Errors
    /// The control crate's parameter error naming the field.
    pub fn new(
        params: PositionParams,
        trigger: GuidanceTrigger,
        chi_d_m: Vector3<f64>,
        yaw_d_rad: f64,
    ) -> Result<Self, ParamError> {
        Ok(Self {
            ctrl: PositionController::new(params)?,
            trigger,
            chi_d_m,
            yaw_d_rad,
            newest_pose: None,
            last_pose_stamp_ns: None,
            last_update_ns: None,
            started: false,
            seq: 0,
        })
    }

    /// A guidance node from a (validated) stack configuration.
    ///
    /// # Errors
    /// The control crate's parameter error naming the field.
    pub fn from_config(cfg: &StackConfig) -> Result<Self, ParamError> {
        Self::new(
            cfg.position_params(),
            cfg.guidance.trigger,
            cfg.setpoint_m(),
            cfg.yaw_d_rad(),
        )
    }

    /// Current setpoint χd, m, inertial.
    pub fn setpoint_m(&self) -> &Vector3<f64> {
        &self.chi_d_m
    }

    /// A new operator setpoint χd / ψd. Once the law runs, its virtual state q
    /// is shifted by the same amount as ξ (q ← q − Δχd), so α = ξ − q — the
    /// law's velocity estimate — is continuous and the step in χd does not
    /// produce a thrust spike through α (a choice of this implementation; the
    /// paper only treats a constant χd). The next update does not propagate q.
    pub fn on_position_setpoint(&mut self, sp: &PositionSetpoint) {
        let new = Vector3::new(sp.position_m[0], sp.position_m[1], sp.position_m[2]);
        if self.started {
            let delta = new - self.chi_d_m;
            let shifted = self.ctrl.q_m() - delta;
            self.ctrl.reset(&shifted);
        }
        self.chi_d_m = new;
        self.yaw_d_rad = sp.yaw_rad;
    }

    /// A new pose. Invalid or not newer than the previous pose: ignored
    /// (`None`). With trigger `pose` runs the law and returns the setpoint,
    /// stamped at the pose's `receive_ns`; with `fixed_rate` only stores it.
    pub fn on_pose(&mut self, pose: &PoseSample) -> Option<AttitudeSetpoint> {
        if pose.valid != pose_validity::VALID {
            return None;
        }
        if let Some(prev) = self.newest_pose
            && pose.header.stamp_ns <= prev.header.stamp_ns
        {
            return None;
        }
        self.newest_pose = Some(*pose);
        match self.trigger {
            GuidanceTrigger::Pose => {
                let dt_s = self
                    .last_pose_stamp_ns
                    .map_or(0.0, |t| ns_to_s(pose.header.stamp_ns - t));
                self.last_pose_stamp_ns = Some(pose.header.stamp_ns);
                Some(self.update(pose, pose.receive_ns, dt_s))
            }
            GuidanceTrigger::FixedRate => None,
        }
    }

    /// The fixed-rate period elapsed at `now_ns`: with trigger `fixed_rate` and
    /// a pose received, runs the law on the newest pose and returns the
    /// setpoint stamped `now_ns`; otherwise `None`.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<AttitudeSetpoint> {
        if self.trigger != GuidanceTrigger::FixedRate {
            return None;
        }
        let pose = self.newest_pose?;
        let dt_s = self
            .last_update_ns
            .map_or(0.0, |t| ns_to_s(now_ns.saturating_sub(t)));
        Some(self.update(&pose, now_ns, dt_s))
    }

    fn update(&mut self, pose: &PoseSample, now_ns: u64, dt_s: f64) -> AttitudeSetpoint {
        let p = pose.position_m;
        let xi = Vector3::new(p[0], p[1], p[2]) - self.chi_d_m;
        if !self.started {
            // q(0) = ξ(0): the paper's initialisation (Section 7).
            self.ctrl.reset(&xi);
            self.started = true;
        }
        let out = self.ctrl.update(
            &PositionInput {
                position_error_m: xi,
                yaw_d_rad: self.yaw_d_rad,
            },
            dt_s,
        );
        self.last_update_ns = Some(now_ns);
        self.seq += 1;
        AttitudeSetpoint {
            header: Header {
                stamp_ns: now_ns,
                seq: self.seq,
                source_stamp_ns: pose.header.stamp_ns,
                source_seq: pose.header.seq,
            },
            thrust_n: out.thrust_n,
            thrust_vector_n: arr3(&out.thrust_vector_n),
            rd_row_major: row_major(&out.rd),
            omega_d_rps: arr3(&out.omega_d_rps),
            position_error_m: arr3(&xi),
            virtual_state_m: arr3(&out.q_m),
            yaw_d_rad: self.yaw_d_rad,
            limit_flags: out.limits.bits(),
            mode: mode::NORMAL,
        }
    }
}

fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}
