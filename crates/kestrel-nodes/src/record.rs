//! Trajectory recording from bus messages: CSV rows every 10 ms and a
//! [`Summary`] (summary.json).
//!
//! The recorder is fed with `PlantTruth`, `AttitudeSetpoint` and
//! `ActuatorCommand` messages in arrival order (so `kestrel fly` can feed it
//! from bus samples). A row is opened on the first `PlantTruth` at or after
//! each 10 ms mark and completed when the next `PlantTruth` arrives (or on
//! [`TrajectoryRecorder::finish`]) with the newest setpoint and command seen by
//! then — i.e. the command computed from that state, which is held over the
//! following step.

use crate::convert::{euler_deg, from_row_major, rotation_of_quaternion};
use kestrel_bus::msg::{ActuatorCommand, AttitudeSetpoint, PlantTruth, PositionSetpoint};
use kestrel_config::StackConfig;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::io::Write;

/// The CSV header: the required columns, then extra ones.
pub const CSV_HEADER: &str = "t_s,xi1_m,xi2_m,xi3_m,phi_deg,theta_deg,psi_deg,phid_deg,thetad_deg,psid_deg,thrust_n,gamma1_nm,gamma2_nm,gamma3_nm,v1_mps,v2_mps,v3_mps,omega1_rps,omega2_rps,omega3_rps,rotor1_n,rotor2_n,rotor3_n,rotor4_n,armed";

/// Row period of the trajectory, ns (10 ms).
pub const ROW_PERIOD_NS: u64 = 10_000_000;

/// Position-error threshold of [`Summary::settle_time_s`], m.
pub const SETTLE_THRESHOLD_M: f64 = 0.1;

/// One trajectory row (see [`CSV_HEADER`] for the column order).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRow {
    /// Simulated time, s.
    pub t_s: f64,
    /// Position error ξ = χ − χd, inertial (e3 down), m.
    pub xi_m: [f64; 3],
    /// ZYX Euler angles (φ, θ, ψ) of the true R, degrees.
    pub euler_deg: [f64; 3],
    /// ZYX Euler angles (φd, θd, ψd) of Rd of the newest setpoint, degrees (NaN before the first).
    pub euler_d_deg: [f64; 3],
    /// Commanded thrust T of the newest command, N (NaN before the first).
    pub thrust_n: f64,
    /// Commanded torque Γ of the newest command, body, N m (NaN before the first).
    pub torque_nm: [f64; 3],
    /// True velocity, inertial, m/s.
    pub velocity_mps: [f64; 3],
    /// True angular rate, body, rad/s.
    pub angular_rate_rps: [f64; 3],
    /// Rotor thrusts actually applied, N (zeros with ideal actuators).
    pub rotor_thrust_n: [f64; 4],
    /// 1 when the applied command was armed.
    pub armed: u32,
}

/// Min/max of a quantity over the armed commands (null when there were none).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Range {
    /// Minimum.
    pub min: Option<f64>,
    /// Maximum.
    pub max: Option<f64>,
}

impl Range {
    fn add(&mut self, v: f64) {
        self.min = Some(self.min.map_or(v, |m| m.min(v)));
        self.max = Some(self.max.map_or(v, |m| m.max(v)));
    }
}

/// Position-error norm ‖ξ‖ (m) at fixed times (null if the run is shorter).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ErrorNorms {
    /// ‖ξ‖ at 5 s, m.
    pub at_5_s: Option<f64>,
    /// ‖ξ‖ at 10 s, m.
    pub at_10_s: Option<f64>,
    /// ‖ξ‖ at 20 s, m.
    pub at_20_s: Option<f64>,
    /// ‖ξ‖ at 30 s, m.
    pub at_30_s: Option<f64>,
}

/// The final state of a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FinalState {
    /// Time, s.
    pub t_s: f64,
    /// Position χ, inertial (e3 down), m.
    pub position_m: [f64; 3],
    /// Position error ξ = χ − χd, m.
    pub position_error_m: [f64; 3],
    /// Velocity, inertial, m/s.
    pub velocity_mps: [f64; 3],
    /// ZYX Euler angles (φ, θ, ψ), degrees.
    pub euler_deg: [f64; 3],
    /// Angular rate Ω, body, rad/s.
    pub angular_rate_rps: [f64; 3],
}

/// summary.json: ranges of the commands, error norms, settle time, final state.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Summary {
    /// Simulated duration (time of the last state), s.
    pub duration_s: f64,
    /// Commanded thrust T over armed commands, N.
    pub thrust_n: Range,
    /// Commanded torque Γ1 over armed commands, N m.
    pub gamma1_nm: Range,
    /// Commanded torque Γ2 over armed commands, N m.
    pub gamma2_nm: Range,
    /// Commanded torque Γ3 over armed commands, N m.
    pub gamma3_nm: Range,
    /// ‖ξ‖ at 5, 10, 20, 30 s, m.
    pub position_error_norm_m: ErrorNorms,
    /// Final ‖ξ‖, m.
    pub final_position_error_norm_m: f64,
    /// Time after which ‖ξ‖ stays below 0.1 m until the end, s (null if it does not).
    pub settle_time_s: Option<f64>,
    /// State at the end of the run.
    pub final_state: FinalState,
}

/// Records trajectory rows every 10 ms and the [`Summary`] statistics from
/// bus messages.
#[derive(Debug, Clone)]
pub struct TrajectoryRecorder {
    chi_d_m: Vector3<f64>,
    rows: Vec<TrajectoryRow>,
    /// Rows handed out by [`TrajectoryRecorder::take_rows`] so far.
    rows_taken: usize,
    pending: Option<TrajectoryRow>,
    next_row_ns: u64,
    euler_d_deg: [f64; 3],
    thrust_n: f64,
    torque_nm: [f64; 3],
    summary: Summary,
    below_since_s: Option<f64>,
    error_marks_done: usize,
    last_truth: Option<PlantTruth>,
}

const ERROR_MARKS_NS: [u64; 4] = [
    5_000_000_000,
    10_000_000_000,
    20_000_000_000,
    30_000_000_000,
];

fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl TrajectoryRecorder {
    /// A recorder for setpoint χd (m, inertial), reserving room for `expected_rows`.
    pub fn new(chi_d_m: Vector3<f64>, expected_rows: usize) -> Self {
        Self {
            chi_d_m,
            rows: Vec::with_capacity(expected_rows),
            rows_taken: 0,
            pending: None,
            next_row_ns: 0,
            euler_d_deg: [f64::NAN; 3],
            thrust_n: f64::NAN,
            torque_nm: [f64::NAN; 3],
            summary: Summary::default(),
            below_since_s: None,
            error_marks_done: 0,
            last_truth: None,
        }
    }

    /// A recorder for the scenario of `cfg` (χd and duration from it).
    pub fn for_config(cfg: &StackConfig) -> Self {
        let rows = (cfg.scenario.duration_s / (ROW_PERIOD_NS as f64 * 1e-9)).ceil();
        let rows = if (0.0..1e8).contains(&rows) {
            rows as usize + 2
        } else {
            0
        };
        Self::new(cfg.setpoint_m(), rows)
    }

    /// A new operator setpoint: later rows use the new χd.
    pub fn on_position_setpoint(&mut self, sp: &PositionSetpoint) {
        self.chi_d_m = Vector3::new(sp.position_m[0], sp.position_m[1], sp.position_m[2]);
    }

    /// A new attitude setpoint (its Rd is shown in later rows).
    pub fn on_setpoint(&mut self, sp: &AttitudeSetpoint) {
        self.euler_d_deg = euler_deg(&from_row_major(&sp.rd_row_major));
    }

    /// A new actuator command (thrust/torque shown in the rows; armed ones
    /// enter the summary ranges).
    pub fn on_command(&mut self, c: &ActuatorCommand) {
        self.thrust_n = c.thrust_n;
        self.torque_nm = c.torque_nm;
        if c.armed != 0 {
            self.summary.thrust_n.add(c.thrust_n);
            self.summary.gamma1_nm.add(c.torque_nm[0]);
            self.summary.gamma2_nm.add(c.torque_nm[1]);
            self.summary.gamma3_nm.add(c.torque_nm[2]);
        }
    }

    /// A new true state (every plant tick).
    ///
    /// A truth without ground truth (the hardware backend's, see
    /// [`crate::has_ground_truth`]) records its time, rotor thrusts and
    /// `armed`; its state columns are NaN and it sets no error norm or settle time.
    pub fn on_truth(&mut self, truth: &PlantTruth) {
        self.complete_pending();
        let ground_truth = crate::has_ground_truth(truth);
        let t_ns = truth.header.stamp_ns;
        let p = truth.position_m;
        let xi = if ground_truth {
            Vector3::new(p[0], p[1], p[2]) - self.chi_d_m
        } else {
            Vector3::repeat(f64::NAN)
        };
        let err = xi.norm();
        let t_s = ns_to_s(t_ns);
        if !ground_truth {
            self.below_since_s = None;
        } else if err < SETTLE_THRESHOLD_M {
            if self.below_since_s.is_none() {
                self.below_since_s = Some(t_s);
            }
        } else {
            self.below_since_s = None;
        }
        while ground_truth
            && self.error_marks_done < ERROR_MARKS_NS.len()
            && t_ns >= ERROR_MARKS_NS[self.error_marks_done]
        {
            let n = &mut self.summary.position_error_norm_m;
            let slot = match self.error_marks_done {
                0 => &mut n.at_5_s,
                1 => &mut n.at_10_s,
                2 => &mut n.at_20_s,
                _ => &mut n.at_30_s,
            };
            *slot = Some(err);
            self.error_marks_done += 1;
        }
        if t_ns >= self.next_row_ns {
            while self.next_row_ns <= t_ns {
                self.next_row_ns += ROW_PERIOD_NS;
            }
            self.pending = Some(TrajectoryRow {
                t_s,
                xi_m: [xi.x, xi.y, xi.z],
                euler_deg: if ground_truth {
                    euler_deg(&rotation_of_quaternion(&truth.quaternion_wxyz))
                } else {
                    [f64::NAN; 3]
                },
                euler_d_deg: [f64::NAN; 3],
                thrust_n: f64::NAN,
                torque_nm: [f64::NAN; 3],
                velocity_mps: if ground_truth {
                    truth.velocity_mps
                } else {
                    [f64::NAN; 3]
                },
                angular_rate_rps: if ground_truth {
                    truth.angular_rate_rps
                } else {
                    [f64::NAN; 3]
                },
                rotor_thrust_n: truth.rotor_thrust_n,
                armed: truth.armed,
            });
        }
        self.last_truth = Some(*truth);
    }

    fn complete_pending(&mut self) {
        if let Some(mut row) = self.pending.take() {
            row.euler_d_deg = self.euler_d_deg;
            row.thrust_n = self.thrust_n;
            row.torque_nm = self.torque_nm;
            self.rows.push(row);
        }
    }

    /// Complete the last row and the summary's final state.
    pub fn finish(&mut self) {
        self.complete_pending();
        self.summary = self.summary_so_far();
    }

    /// The summary as it would be if the run ended at the newest truth (the
    /// final state, duration and settle time filled in from it), without
    /// completing the pending row: what a streaming writer rewrites while
    /// the flight goes on. Equal to [`TrajectoryRecorder::summary`] after
    /// [`TrajectoryRecorder::finish`].
    pub fn summary_so_far(&self) -> Summary {
        let mut s = self.summary;
        if let Some(t) = self.last_truth
            && !crate::has_ground_truth(&t)
        {
            // Hardware: no final state to report.
            s.duration_s = ns_to_s(t.header.stamp_ns);
            s.final_position_error_norm_m = f64::NAN;
            s.settle_time_s = None;
            s.final_state = FinalState {
                t_s: ns_to_s(t.header.stamp_ns),
                position_m: [f64::NAN; 3],
                position_error_m: [f64::NAN; 3],
                velocity_mps: [f64::NAN; 3],
                euler_deg: [f64::NAN; 3],
                angular_rate_rps: [f64::NAN; 3],
            };
        } else if let Some(t) = self.last_truth {
            let p = t.position_m;
            let xi = Vector3::new(p[0], p[1], p[2]) - self.chi_d_m;
            s.duration_s = ns_to_s(t.header.stamp_ns);
            s.final_position_error_norm_m = xi.norm();
            s.settle_time_s = self.below_since_s;
            s.final_state = FinalState {
                t_s: ns_to_s(t.header.stamp_ns),
                position_m: p,
                position_error_m: [xi.x, xi.y, xi.z],
                velocity_mps: t.velocity_mps,
                euler_deg: euler_deg(&rotation_of_quaternion(&t.quaternion_wxyz)),
                angular_rate_rps: t.angular_rate_rps,
            };
        }
        s
    }

    /// The completed rows still held (all of them unless
    /// [`TrajectoryRecorder::take_rows`] was called).
    pub fn rows(&self) -> &[TrajectoryRow] {
        &self.rows
    }

    /// Hand out the completed rows held so far and forget them (a streaming
    /// writer appends them to its file as the flight goes, so a long flight
    /// holds no trajectory in memory).
    pub fn take_rows(&mut self) -> Vec<TrajectoryRow> {
        self.rows_taken += self.rows.len();
        std::mem::take(&mut self.rows)
    }

    /// Every row completed so far, including those handed out by
    /// [`TrajectoryRecorder::take_rows`].
    pub fn row_count(&self) -> usize {
        self.rows_taken + self.rows.len()
    }

    /// Write the CSV header line ([`CSV_HEADER`] and a newline).
    ///
    /// # Errors
    /// The writer's IO error.
    pub fn write_csv_header<W: Write>(mut w: W) -> std::io::Result<()> {
        writeln!(w, "{CSV_HEADER}")
    }

    /// Write one CSV line for `r`, in the format of
    /// [`TrajectoryRecorder::write_csv`] (full f64 precision, NaN as `NaN`).
    ///
    /// # Errors
    /// The writer's IO error.
    pub fn write_csv_row<W: Write>(mut w: W, r: &TrajectoryRow) -> std::io::Result<()> {
        write!(w, "{:?}", r.t_s)?;
        let fields = r
            .xi_m
            .iter()
            .chain(&r.euler_deg)
            .chain(&r.euler_d_deg)
            .chain(std::iter::once(&r.thrust_n))
            .chain(&r.torque_nm)
            .chain(&r.velocity_mps)
            .chain(&r.angular_rate_rps)
            .chain(&r.rotor_thrust_n);
        for v in fields {
            write!(w, ",{v:?}")?;
        }
        writeln!(w, ",{}", r.armed)
    }

    /// The bytes of summary.json for `summary`: pretty JSON and a newline,
    /// as [`TrajectoryRecorder::write_summary_json`] writes them.
    ///
    /// # Errors
    /// A serialisation error.
    pub fn summary_json_bytes(summary: &Summary) -> serde_json::Result<Vec<u8>> {
        let mut v = serde_json::to_vec_pretty(summary)?;
        v.push(b'\n');
        Ok(v)
    }

    /// The summary (complete after [`TrajectoryRecorder::finish`]).
    pub fn summary(&self) -> &Summary {
        &self.summary
    }

    /// Write the CSV ([`CSV_HEADER`], then one line per row) with full f64
    /// precision (shortest round-trip formatting; NaN as `NaN`).
    ///
    /// # Errors
    /// The writer's IO error.
    pub fn write_csv<W: Write>(&self, mut w: W) -> std::io::Result<()> {
        Self::write_csv_header(&mut w)?;
        for r in &self.rows {
            Self::write_csv_row(&mut w, r)?;
        }
        w.flush()
    }

    /// Write the summary as pretty JSON.
    ///
    /// # Errors
    /// The writer's IO error or a serialisation error.
    pub fn write_summary_json<W: Write>(&self, mut w: W) -> std::io::Result<()> {
        w.write_all(&Self::summary_json_bytes(&self.summary)?)?;
        w.flush()
    }
}

/// Where the time axis of an [`AlignedRecorder`] starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epoch {
    /// Stamps are simulated time already (`kestrel sim`, lockstep): t = stamp − `0`.
    Fixed(u64),
    /// Real-time flight: the first `PlantTruth` with `armed == 1` (the release
    /// from the stand) is t = 0; truths before it (the vehicle held on the
    /// stand) are not recorded as rows.
    FirstArmedTruth,
}

/// Feeds a [`TrajectoryRecorder`] from bus samples that arrive topic by topic,
/// in any interleaving of topics (each topic in publish order), associating
/// them by **stamp**: the row of tick k uses `PlantTruth(k)` and the newest
/// `AttitudeSetpoint` / `ActuatorCommand` stamped `<= t_k`; truth k is only
/// processed once a later truth has arrived ([`AlignedRecorder::advance`] with
/// `keep >= 1`). A reader that drains the truth topic *before* the setpoint
/// and command topics therefore has every item stamped `<= t_k` by then in
/// lockstep (they are published before truth k+1). `kestrel sim` feeds it too
/// (through its [`crate::SimObserver`] impl), so `kestrel sim` and
/// `kestrel fly` produce their files with the very same association.
///
/// Operator setpoints (the guidance's *applied* `PositionSetpoint`s, stamped
/// at the guidance update that applied them) change χd for rows stamped at or
/// after them.
#[derive(Debug, Clone)]
pub struct AlignedRecorder {
    rec: TrajectoryRecorder,
    epoch: Epoch,
    epoch_ns: Option<u64>,
    truths: VecDeque<PlantTruth>,
    setpoints: VecDeque<AttitudeSetpoint>,
    commands: VecDeque<ActuatorCommand>,
    position_setpoints: VecDeque<PositionSetpoint>,
    last_time_ns: Option<u64>,
}

impl AlignedRecorder {
    /// Wrap `rec` with the time origin `epoch`.
    pub fn new(rec: TrajectoryRecorder, epoch: Epoch) -> Self {
        let epoch_ns = match epoch {
            Epoch::Fixed(e) => Some(e),
            Epoch::FirstArmedTruth => None,
        };
        Self {
            rec,
            epoch,
            epoch_ns,
            truths: VecDeque::with_capacity(4096),
            setpoints: VecDeque::with_capacity(256),
            commands: VecDeque::with_capacity(4096),
            position_setpoints: VecDeque::new(),
            last_time_ns: None,
        }
    }

    /// The stamp taken as t = 0, ns (None until known).
    pub fn epoch_ns(&self) -> Option<u64> {
        self.epoch_ns
    }

    /// Time of the newest truth received, relative to the epoch, ns.
    pub fn latest_time_ns(&self) -> Option<u64> {
        self.last_time_ns
    }

    /// A `PlantTruth` (every plant tick, in order).
    pub fn push_truth(&mut self, truth: &PlantTruth) {
        if self.epoch_ns.is_none() {
            if self.epoch == Epoch::FirstArmedTruth && truth.armed == 0 {
                return;
            }
            self.epoch_ns = Some(truth.header.stamp_ns);
        }
        let e = self.epoch_ns.unwrap_or(0);
        if truth.header.stamp_ns < e {
            return;
        }
        self.last_time_ns = Some(truth.header.stamp_ns - e);
        self.truths.push_back(*truth);
    }

    /// An `AttitudeSetpoint` (in publish order).
    pub fn push_setpoint(&mut self, sp: &AttitudeSetpoint) {
        self.setpoints.push_back(*sp);
    }

    /// An `ActuatorCommand` (in publish order).
    pub fn push_command(&mut self, c: &ActuatorCommand) {
        self.commands.push_back(*c);
    }

    /// A `PositionSetpoint` applied by guidance (stamped when applied).
    pub fn push_position_setpoint(&mut self, sp: &PositionSetpoint) {
        self.position_setpoints.push_back(*sp);
    }

    /// Turn queued truths into rows, keeping the newest `keep` truths queued
    /// (`keep = 1` in lockstep: truth k waits for truth k+1).
    pub fn advance(&mut self, keep: usize) {
        while self.truths.len() > keep {
            let Some(t) = self.truths.pop_front() else {
                break;
            };
            let tk = t.header.stamp_ns;
            while let Some(p) = self.position_setpoints.front() {
                if p.header.stamp_ns > tk {
                    break;
                }
                self.rec.on_position_setpoint(p);
                self.position_setpoints.pop_front();
            }
            let mut shifted = t;
            shifted.header.stamp_ns = tk - self.epoch_ns.unwrap_or(0);
            self.rec.on_truth(&shifted);
            while let Some(sp) = self.setpoints.front() {
                if sp.header.stamp_ns > tk {
                    break;
                }
                self.rec.on_setpoint(sp);
                self.setpoints.pop_front();
            }
            while let Some(c) = self.commands.front() {
                if c.header.stamp_ns > tk {
                    break;
                }
                self.rec.on_command(c);
                self.commands.pop_front();
            }
        }
    }

    /// Process everything queued, complete the last row and the summary, and
    /// return the recorder.
    pub fn finish(mut self) -> TrajectoryRecorder {
        self.advance(0);
        self.rec.finish();
        self.rec
    }

    /// The wrapped recorder (rows completed so far).
    pub fn recorder(&self) -> &TrajectoryRecorder {
        &self.rec
    }

    /// The wrapped recorder, mutable (to [`TrajectoryRecorder::take_rows`]).
    pub fn recorder_mut(&mut self) -> &mut TrajectoryRecorder {
        &mut self.rec
    }
}
