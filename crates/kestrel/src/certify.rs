//! `kestrel certify --config FILE [--json OUT] [--validate N]`: the stability analysis of a
//! configuration.
//!
//! 1. the paper's sufficient bound ε* (Section 6, (57)–(71)) for `Q = I` and for the scalar
//!    `Q = k I` maximising ε*, with `T_min`, `T_max` of (76) and `c` of (56)/(81), and the
//!    region-of-attraction conditions (52)–(53) for the configured initial state;
//!    then the best *certificate*: the weight `Q = Q3 ⊗ I3` and margin `εg` maximising ε*
//!    subject to (52)–(53) for the scenario's initial state or the `[certify]` box
//!    ([`kestrel_control::stability::certificate`]), with a check made independently of the
//!    optimiser; `--validate N` flies N states drawn from the certified region (module
//!    [`validate`]);
//! 2. the loop linearised about hover (continuous time, ideal actuators as in the paper): its
//!    eigenvalues and ε limit;
//! 3. the loop as deployed: the same linearisation sampled on the plant tick with the configured
//!    rates, latencies, task-graph order and actuator lag, lifted over the common period: its
//!    spectral radius and margins (ε, guidance period, camera latency);
//!    and the sensitivity of its ε range to each timing factor;
//! 4. a verdict: [`Verdict`].
//!
//! Every gain comes from the configuration's builders (`position_params`, `attitude_params`),
//! the same parameter structs the flight uses.
//!
//! [`gate`] is the check `kestrel sim` (and `kestrel fly`) run before flying.

use anyhow::Context;
use kestrel_config::{GuidanceTrigger, StackConfig};
use kestrel_control::stability::bound::{
    BoundInputs, BoundResult, InitialState, bound_for_q_scale, initial_lyapunov, optimise_q_scale,
};
use kestrel_control::stability::certificate::{
    self as cert, Certificate, IndependentCheck, InitialBox, Region, SearchOptions, ThrustMargin,
};
use kestrel_control::stability::linear::{
    EpsilonMargins, HOVER_STATE_NAMES, HOVER_STATES, HoverGains, epsilon_margins, hover_matrix,
};
use kestrel_control::stability::sampled::{
    DeployedLoop, GuidanceSchedule, LoopTiming, analyse as analyse_sampled, is_stable,
    largest_stable_integer,
};
use kestrel_control::stability::{eigenvalues, spectral_abscissa};
use nalgebra::Vector3;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;

pub mod cache;
pub mod validate;

/// Schema tag of the JSON report.
pub const SCHEMA: &str = "kestrel-certify/1";
/// Lowest ε searched for margins (dimensionless).
pub const EPSILON_SEARCH_MIN: f64 = 1e-3;
/// Highest ε searched in the continuous analysis (beyond the configurable range (0, 1]).
pub const EPSILON_SEARCH_MAX_CONTINUOUS: f64 = 10.0;
/// Absolute tolerance of the ε bisections.
pub const EPSILON_TOL: f64 = 1e-4;
/// Upper limit of the period/latency searches, s.
pub const TIMING_SEARCH_MAX_S: f64 = 60.0;
/// Upper limit of the camera latency search in camera periods (each period of latency adds a
/// 3-state slot to the lifted system; this keeps it below ~450 states).
pub const LATENCY_SEARCH_MAX_PERIODS: u64 = 128;

/// Arguments of `kestrel certify`.
#[derive(Debug, clap::Args)]
pub struct CertifyArgs {
    /// Stack configuration file (TOML), e.g. config/paper.toml.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Also write the report as JSON to this file ("-" for standard output instead of the text).
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Fly N initial states drawn (seeded by certify.seed) from the certified region (or box)
    /// in the one-process simulator, at 0.999 ε* and at the configured ε, and report how many
    /// converge (‖ξ‖ < 1 cm at the end).
    #[arg(long, value_name = "N")]
    pub validate: Option<usize>,
}

/// The certify verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Stable at hover as deployed, a certificate covers the scenario's initial state and passed
    /// the independent check, and ε < its ε* (the paper's Proposition 1 applies).
    Proven,
    /// Stable at hover as deployed, but ε ≥ ε*: not covered by the proof.
    StableBeyondProof,
    /// The linearised loop as deployed (sampled, delayed) is unstable at hover.
    UnstableAsDeployed,
}

impl Verdict {
    /// The snake_case name used in the text and JSON output.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Proven => "proven",
            Self::StableBeyondProof => "stable_beyond_proof",
            Self::UnstableAsDeployed => "unstable_as_deployed",
        }
    }

    /// Decides the verdict from ε, ε* and the as-deployed stability.
    pub fn decide(epsilon: f64, epsilon_star: f64, stable_as_deployed: bool) -> Self {
        if !stable_as_deployed {
            Self::UnstableAsDeployed
        } else if epsilon < epsilon_star {
            Self::Proven
        } else {
            Self::StableBeyondProof
        }
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The bound for one `Q = k I` (JSON `bound.q_identity`, `bound.q_optimal`).
#[derive(Debug, Clone, Serialize)]
pub struct BoundAtQ {
    /// k of Q = k I.
    pub q_scale: f64,
    /// λmin(P) = K2 (73).
    pub lambda_min_p: f64,
    /// λmax(P).
    pub lambda_max_p: f64,
    /// c of (56) used in s1 (null if the proof's c is undefined).
    pub c: Option<f64>,
    /// η_max = 4 − V_max/l; (53) holds for some η in (0, 4) iff > 0.
    pub eta_max: f64,
    /// s1, s2, s3 (57)–(58).
    pub s: [f64; 3],
    /// a = λmin(Q) (60).
    pub a: f64,
    /// b1..b5 (60)–(61).
    pub b: [f64; 5],
    /// ε*1 (65).
    pub epsilon_star_1: f64,
    /// ε*2 (70).
    pub epsilon_star_2: f64,
    /// ε* = min(ε*1, ε*2) (71); 0 when the proof does not apply.
    pub epsilon_star: f64,
    /// V_max = K2 (g − εg/m)² / (2 (2 K1)²), the bound (52) on V(0).
    pub v_max: f64,
    /// V(0) = S(0) + L(0) (51) for the configured initial state.
    pub v0: f64,
    /// S(0) = ½ X(0)ᵀ P X(0) (24).
    pub s0: f64,
    /// L(0) (43).
    pub l0: f64,
    /// V(0) < V_max (52).
    pub condition_52: bool,
    /// l ≥ V_max / (4 − η) for some 0 < η < 4 (53).
    pub condition_53: bool,
}

/// Part 1 of the report (JSON `bound`).
#[derive(Debug, Clone, Serialize)]
pub struct BoundSection {
    /// εg, N.
    pub thrust_margin_n: f64,
    /// T_min = εg, N (76).
    pub thrust_min_n: f64,
    /// T_max = 2 m g − εg, N (76).
    pub thrust_max_n: f64,
    /// "stated_bound" (certify.max_attitude_error_deg) or "proof_81" (c = √η/2).
    pub c_source: &'static str,
    /// The stated attitude-error bound, degrees, if any.
    pub max_attitude_error_deg: Option<f64>,
    /// Q = I.
    pub q_identity: Option<BoundAtQ>,
    /// Q = k I maximising ε* (1-D search on ln k; P scales with k).
    pub q_optimal: Option<BoundAtQ>,
    /// ε* used for the verdict: that of the best certificate covering the scenario's initial
    /// state (`certificate`), 0 when there is none. (Until schema growth in issue 17 this was
    /// `q_optimal`'s ε*, which does not require (52) to hold.)
    pub epsilon_star: f64,
    /// Configured ε < ε*.
    pub epsilon_below_bound: bool,
    /// Whether some `Q = k I` satisfies both (52) and (53) for the configured initial state:
    /// with `S(0) = k S₁(0)`, `V_max = k V₁` and `L(0)` independent of k, (52) needs
    /// `k (V₁ − S₁(0)) > L(0)` and (53) `k V₁ < 4 l`, i.e. `L(0) < 4 l (1 − S₁(0)/V₁)`.
    pub region_of_attraction_possible: bool,
}

/// Part 2 (JSON `hover`).
#[derive(Debug, Clone, Serialize)]
pub struct HoverSection {
    /// State order of the linearisation.
    pub states: Vec<&'static str>,
    /// Eigenvalues [re, im], 1/s, sorted by decreasing real part.
    pub eigenvalues: Vec<[f64; 2]>,
    /// max Re λ, 1/s.
    pub spectral_abscissa_per_s: f64,
    /// Hurwitz at the configured ε.
    pub stable: bool,
    /// Largest ε (≤ 1) of the stable interval around the configured ε; null if stable up to 1.
    pub epsilon_max: Option<f64>,
    /// Stable for every ε in (0, 1] (searched down to 1e-3).
    pub stable_for_all_epsilon_up_to_1: bool,
    /// First loss of stability above the configured ε, searched up to 10 (outside the
    /// configurable range); null if none.
    pub epsilon_limit: Option<f64>,
}

/// Part 3 (JSON `deployed`).
#[derive(Debug, Clone, Serialize)]
pub struct DeployedSection {
    /// Plant step h, s.
    pub step_s: f64,
    /// IMU (attitude loop) period, ticks.
    pub imu_period_ticks: u64,
    /// IMU latency, ticks.
    pub imu_latency_ticks: u64,
    /// Camera period, ticks.
    pub camera_period_ticks: u64,
    /// Camera latency, ticks.
    pub camera_latency_ticks: u64,
    /// "pose" or "fixed_rate".
    pub guidance_trigger: &'static str,
    /// Guidance period, ticks (the camera period with trigger pose).
    pub guidance_period_ticks: u64,
    /// Rotor lag time constant, s (null for ideal actuators).
    pub actuator_lag_s: Option<f64>,
    /// Common period N of the lifted system, ticks.
    pub common_period_ticks: u64,
    /// Dimension of the lifted state.
    pub state_dim: usize,
    /// ρ of the monodromy matrix over N ticks.
    pub spectral_radius: f64,
    /// ln ρ / (N h), 1/s.
    pub decay_rate_per_s: f64,
    /// ρ < 1.
    pub stable: bool,
    /// Largest stable ε (≤ 1) around the configured ε; null if stable up to 1.
    pub epsilon_max: Option<f64>,
    /// Smallest stable ε (≥ 1e-3) around the configured ε; null if stable down to 1e-3.
    pub epsilon_min: Option<f64>,
    /// Largest guidance period (camera period with trigger pose) that stays stable, ticks.
    pub max_guidance_period_ticks: Option<u64>,
    /// The same in s.
    pub max_guidance_period_s: Option<f64>,
    /// Largest camera latency that stays stable, ticks.
    pub max_camera_latency_ticks: Option<u64>,
    /// The same in s.
    pub max_camera_latency_s: Option<f64>,
    /// The period/latency searches stopped at their limit (60 s, and 128 camera periods of
    /// latency): the margins above are lower bounds when true.
    pub max_guidance_period_at_search_limit: bool,
    /// See `max_guidance_period_at_search_limit`.
    pub max_camera_latency_at_search_limit: bool,
}

/// The whole report (JSON top level).
#[derive(Debug, Clone, Serialize)]
pub struct CertifyReport {
    /// [`SCHEMA`].
    pub schema: &'static str,
    /// The verdict.
    pub verdict: Verdict,
    /// Configured ε.
    pub epsilon: f64,
    /// Part 1.
    pub bound: BoundSection,
    /// Part 1b: the best certificate (issue 17).
    pub certificate: CertificateSection,
    /// Part 2.
    pub hover: HoverSection,
    /// Part 3.
    pub deployed: DeployedSection,
    /// Part 3b: ε range as deployed with one timing factor changed at a time.
    pub sensitivity: Vec<SensitivityRow>,
    /// Part 4: `--validate N` (absent without it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validate: Option<validate::ValidateReport>,
}

/// Inputs of the bound from the configuration's builders (the flight's own parameter structs).
pub fn bound_inputs(cfg: &StackConfig) -> BoundInputs {
    let pos = cfg.position_params();
    let att = cfg.attitude_params();
    BoundInputs {
        kx: pos.kx,
        k1: pos.k1,
        l: att.l,
        l1: att.l1,
        l2: att.l2,
        mass_kg: pos.mass_kg,
        gravity_mps2: pos.gravity_mps2,
        thrust_margin_n: cfg.certify_thrust_margin_n(),
        max_attitude_error_rad: cfg.certify.max_attitude_error_deg.map(f64::to_radians),
    }
}

/// Linearisation gains of a configuration (from its builders).
pub fn hover_gains(cfg: &StackConfig) -> HoverGains {
    let pos = cfg.position_params();
    let att = cfg.attitude_params();
    HoverGains {
        kx: pos.kx,
        k1: pos.k1,
        l: att.l,
        l1: att.l1,
        l2: att.l2,
        epsilon: att.epsilon,
        gravity_mps2: pos.gravity_mps2,
    }
}

/// The deployed loop of a configuration (rates, latencies, trigger, rotor lag).
pub fn deployed_loop(cfg: &StackConfig) -> DeployedLoop {
    let guidance = match cfg.guidance.trigger {
        GuidanceTrigger::Pose => GuidanceSchedule::OnPose,
        GuidanceTrigger::FixedRate => GuidanceSchedule::FixedRate {
            period_ticks: cfg.guidance_period_ticks(),
        },
    };
    let actuator_lag_s = if cfg.uses_rotors() {
        cfg.plant.motor_time_constant_s
    } else {
        None
    };
    DeployedLoop {
        gains: hover_gains(cfg),
        actuator_lag_s,
        timing: LoopTiming {
            step_s: cfg.step_ns() as f64 * 1e-9,
            imu_period_ticks: cfg.imu_period_ticks(),
            imu_latency_ticks: cfg.imu_latency_ticks(),
            camera_period_ticks: cfg.camera_period_ticks(),
            camera_latency_ticks: cfg.camera_latency_ticks(),
            guidance,
        },
    }
}

/// The scenario's initial state as the proof needs it (from `StackConfig::initial_state`).
pub fn initial_state(cfg: &StackConfig) -> InitialState {
    let x0 = cfg.initial_state();
    InitialState {
        position_error_m: x0.position_m - cfg.setpoint_m(),
        velocity_mps: x0.velocity_mps,
        euler_zyx_rad: kestrel_control::so3::euler_zyx_from_rotation(&x0.rotation),
        angular_rate_rps: x0.angular_rate_rps,
        yaw_d_rad: cfg.yaw_d_rad(),
    }
}

/// The `[certify]` box, if configured (absent half-widths are 0).
pub fn initial_box(cfg: &StackConfig) -> Option<InitialBox> {
    let c = &cfg.certify;
    c.has_box().then(|| InitialBox {
        position_error_m: Vector3::from(c.initial_position_error_m.unwrap_or([0.0; 3])),
        velocity_mps: Vector3::from(c.initial_velocity_mps.unwrap_or([0.0; 3])),
        attitude_error_rad: c.initial_attitude_error_deg.unwrap_or(0.0).to_radians(),
        angular_rate_rps: c.initial_angular_rate_rps.unwrap_or(0.0),
    })
}

/// The region a certificate must cover: the `[certify]` box or the scenario's initial state.
pub fn region(cfg: &StackConfig) -> Region {
    initial_box(cfg).map_or_else(|| Region::State(initial_state(cfg)), Region::Box)
}

fn bound_at_q(cfg: &StackConfig, inputs: &BoundInputs, r: &BoundResult) -> BoundAtQ {
    let (s0, l0) = initial_lyapunov(
        inputs,
        cfg.attitude_params().epsilon,
        &r.p,
        &initial_state(cfg),
    );
    let c = &r.coefficients;
    BoundAtQ {
        q_scale: r.q_scale,
        lambda_min_p: r.lambda_min_p,
        lambda_max_p: r.lambda_max_p,
        c: r.c.is_finite().then_some(r.c),
        eta_max: r.eta_max,
        s: [c.s1, c.s2, c.s3],
        a: c.a,
        b: c.b,
        epsilon_star_1: r.epsilon_star_1,
        epsilon_star_2: r.epsilon_star_2,
        epsilon_star: r.epsilon_star,
        v_max: r.v_max,
        v0: s0 + l0,
        s0,
        l0,
        condition_52: s0 + l0 < r.v_max,
        condition_53: r.eta_max > 0.0,
    }
}

fn bound_section(cfg: &StackConfig, certificate_epsilon_star: f64) -> BoundSection {
    let inputs = bound_inputs(cfg);
    let q_identity = bound_for_q_scale(&inputs, 1.0).map(|r| bound_at_q(cfg, &inputs, &r));
    let q_optimal = optimise_q_scale(&inputs).map(|r| bound_at_q(cfg, &inputs, &r));
    let epsilon_star = certificate_epsilon_star;
    let region_of_attraction_possible = q_identity
        .as_ref()
        .is_some_and(|b| b.v_max > b.s0 && b.l0 < 4.0 * inputs.l * (1.0 - b.s0 / b.v_max));
    let mg = inputs.mass_kg * inputs.gravity_mps2;
    BoundSection {
        thrust_margin_n: inputs.thrust_margin_n,
        thrust_min_n: inputs.thrust_margin_n,
        thrust_max_n: 2.0 * mg - inputs.thrust_margin_n,
        c_source: if inputs.max_attitude_error_rad.is_some() {
            "stated_bound"
        } else {
            "proof_81"
        },
        max_attitude_error_deg: cfg.certify.max_attitude_error_deg,
        q_identity,
        q_optimal,
        epsilon_star,
        epsilon_below_bound: cfg.attitude_params().epsilon < epsilon_star,
        region_of_attraction_possible,
    }
}

/// The `[certify]` box as written to the report (JSON `certificate.box`).
#[derive(Debug, Clone, Serialize)]
pub struct BoxJson {
    /// Half-widths of ξ(0), m.
    pub position_error_m: [f64; 3],
    /// Half-widths of v(0), m/s.
    pub velocity_mps: [f64; 3],
    /// Largest angle of R̃(0), degrees.
    pub attitude_error_deg: f64,
    /// Largest ‖Ω(0)‖, rad/s.
    pub angular_rate_rps: f64,
    /// The scenario's own initial state lies in the box.
    pub contains_scenario_state: bool,
}

/// The check of a certificate made independently of the optimiser (JSON `certificate.check`).
#[derive(Debug, Clone, Serialize)]
pub struct CheckJson {
    /// Every test passed.
    pub passed: bool,
    /// What failed, in words.
    pub failures: Vec<String>,
    /// ‖−½(AᵀP + PA) − Q‖ / ‖Q‖.
    pub lyapunov_residual: f64,
    /// Σ(0.999 ε*) of (64) positive definite (Cholesky).
    pub sigma_pd_at_0999: bool,
    /// Σ(1.001 ε*) positive definite (must be false).
    pub sigma_pd_at_1001: bool,
    /// ε* recomputed from P.
    pub epsilon_star: f64,
    /// V(0) from P and the initial state (box: worst vertex).
    pub v0: f64,
    /// V_max from λmin(P).
    pub v_max: f64,
    /// η_max = 4 − V_max/l.
    pub eta_max: f64,
    /// (52).
    pub condition_52: bool,
    /// (53).
    pub condition_53: bool,
}

impl From<&IndependentCheck> for CheckJson {
    fn from(c: &IndependentCheck) -> Self {
        Self {
            passed: c.passed(),
            failures: c.failures.clone(),
            lyapunov_residual: c.lyapunov_residual,
            sigma_pd_at_0999: c.sigma_pd_below,
            sigma_pd_at_1001: c.sigma_pd_above,
            epsilon_star: c.epsilon_star,
            v0: c.v0,
            v_max: c.v_max,
            eta_max: c.eta_max,
            condition_52: c.condition_52,
            condition_53: c.condition_53,
        }
    }
}

/// Part 1b (JSON `certificate`): the best certificate found by the search.
#[derive(Debug, Clone, Serialize)]
pub struct CertificateSection {
    /// "initial_state" (the scenario's) or "box" (`[certify]` initial_* keys).
    pub region: &'static str,
    /// The box, when `region` is "box".
    #[serde(rename = "box")]
    pub box_: Option<BoxJson>,
    /// The search covered εg too (`certify.thrust_margin_n` absent) or kept it fixed.
    pub thrust_margin_searched: bool,
    /// Weight family searched.
    pub family: &'static str,
    /// Search seed (`certify.seed`).
    pub seed: u64,
    /// Objective evaluations of the search.
    pub evaluations: usize,
    /// A certificate was found.
    pub found: bool,
    /// Why not, naming the config fields to change (null when found).
    pub message: Option<String>,
    /// Smallest feasibility ratio r = S₁/V₁ + L(0)/(4l) met by the search (< 1 iff a scale of
    /// that Q3 is feasible).
    pub best_feasibility_ratio: f64,
    /// Q3 (Q = Q3 ⊗ I3), rows.
    pub q3: Option<[[f64; 3]; 3]>,
    /// Q (9×9, state [ξ, v, α]), rows.
    pub q: Option<Vec<Vec<f64>>>,
    /// P (9×9), rows.
    pub p: Option<Vec<Vec<f64>>>,
    /// εg, N.
    pub thrust_margin_n: Option<f64>,
    /// T_min = εg, N (76).
    pub thrust_min_n: Option<f64>,
    /// T_max = 2 m g − εg, N (76).
    pub thrust_max_n: Option<f64>,
    /// λmin(Q) = a (60).
    pub lambda_min_q: Option<f64>,
    /// λmin(P) = K2.
    pub lambda_min_p: Option<f64>,
    /// λmax(P).
    pub lambda_max_p: Option<f64>,
    /// c of (56).
    pub c: Option<f64>,
    /// V(0) = S(0) + L(0) (51).
    pub v0: Option<f64>,
    /// S(0).
    pub s0: Option<f64>,
    /// L(0) (largest over ε ∈ [0, ε*]).
    pub l0: Option<f64>,
    /// V_max (52).
    pub v_max: Option<f64>,
    /// η_max (53).
    pub eta_max: Option<f64>,
    /// ε*1 (65).
    pub epsilon_star_1: Option<f64>,
    /// ε*2 (70).
    pub epsilon_star_2: Option<f64>,
    /// ε* (71).
    pub epsilon_star: Option<f64>,
    /// Configured ε < ε*.
    pub epsilon_below_bound: bool,
    /// Configured ε / ε*.
    pub epsilon_over_epsilon_star: Option<f64>,
    /// The independent check.
    pub check: Option<CheckJson>,
    /// "proven" (found, check passed, covers the scenario's state), "not_found", "check_failed"
    /// or "box_excludes_scenario_state".
    pub verdict: &'static str,
}

impl CertificateSection {
    /// ε* of a certificate that covers the scenario's initial state and passed the check (else 0).
    pub fn proven_epsilon_star(&self) -> f64 {
        if self.verdict == "proven" {
            self.epsilon_star.unwrap_or(0.0)
        } else {
            0.0
        }
    }
}

fn rows(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|r| (0..m.ncols()).map(|c| m[(r, c)]).collect())
        .collect()
}

/// Whether the scenario's initial state lies in the box (ξ, v per axis; angle of R̃(0); ‖Ω‖).
pub fn box_contains(cfg: &StackConfig, b: &InitialBox) -> bool {
    let x = initial_state(cfg);
    let inputs = bound_inputs(cfg);
    let n = x.position_error_m * (inputs.mass_kg * inputs.kx)
        + Vector3::new(0.0, 0.0, inputs.mass_kg * inputs.gravity_mps2);
    let rd = kestrel_control::position::desired_attitude(&n, x.yaw_d_rad);
    let r = kestrel_control::so3::rotation_from_euler_zyx(
        x.euler_zyx_rad.x,
        x.euler_zyx_rad.y,
        x.euler_zyx_rad.z,
    );
    let rt = rd.transpose() * r;
    let angle = ((rt.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
    (0..3).all(|i| {
        x.position_error_m[i].abs() <= b.position_error_m[i]
            && x.velocity_mps[i].abs() <= b.velocity_mps[i]
    }) && angle <= b.attitude_error_rad + 1e-12
        && x.angular_rate_rps.norm() <= b.angular_rate_rps
}

/// The certificate search of a configuration and its result (the certificate, its inputs).
pub fn search_certificate(
    cfg: &StackConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> (cert::SearchOutcome, BoundInputs) {
    let inputs = bound_inputs(cfg);
    let opts = SearchOptions {
        seed: cfg.certify.seed.unwrap_or(1),
        thrust_margin: if cfg.certify.thrust_margin_n.is_some() {
            ThrustMargin::Fixed
        } else {
            ThrustMargin::Free
        },
        ..SearchOptions::default()
    };
    let out = search_parallel(&inputs, &region(cfg), &opts, progress);
    let inputs = out.certificate.as_ref().map_or(inputs, |c| BoundInputs {
        thrust_margin_n: c.thrust_margin_n,
        ..inputs
    });
    (out, inputs)
}

/// [`cert::search`] with its starts spread over the machine's cores (one thread each,
/// before anything else runs): the same outcome as the serial search, since every start
/// depends only on its own starting point and the results combine in start order.
/// `progress(done, total)` is called as starts complete.
pub fn search_parallel(
    inputs: &BoundInputs,
    region: &cert::Region,
    opts: &SearchOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> cert::SearchOutcome {
    let plan = cert::SearchPlan::new(inputs, region, opts);
    let n = plan.starts();
    let threads = std::thread::available_parallelism()
        .map_or(1, std::num::NonZeroUsize::get)
        .clamp(1, n.max(1));
    let mut results: Vec<Option<cert::StartResult>> = vec![None; n];
    std::thread::scope(|sc| {
        let (tx, rx) = std::sync::mpsc::channel();
        for t in 0..threads {
            let (tx, plan) = (tx.clone(), &plan);
            sc.spawn(move || {
                for i in (t..n).step_by(threads) {
                    if tx.send((i, plan.run_start(inputs, region, i))).is_err() {
                        return;
                    }
                }
            });
        }
        drop(tx);
        for (done, (i, r)) in rx.iter().enumerate() {
            results[i] = Some(r);
            progress(done + 1, n);
        }
    });
    // Every start has reported (a panicking start ends the scope with its panic).
    let results: Vec<cert::StartResult> = results
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.unwrap_or_else(|| plan.run_start(inputs, region, i)))
        .collect();
    plan.finish(inputs, region, &results)
}

/// Part 1b and the certificate itself (with the inputs at its εg).
pub fn certificate_section(
    cfg: &StackConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> (CertificateSection, Option<(Certificate, BoundInputs)>) {
    let (out, inputs) = search_certificate(cfg, progress);
    let reg = region(cfg);
    let eps = cfg.attitude_params().epsilon;
    let bx = initial_box(cfg);
    let box_ = bx.map(|b| BoxJson {
        position_error_m: b.position_error_m.into(),
        velocity_mps: b.velocity_mps.into(),
        attitude_error_deg: b.attitude_error_rad.to_degrees(),
        angular_rate_rps: b.angular_rate_rps,
        contains_scenario_state: box_contains(cfg, &b),
    });
    let c = out.certificate.as_ref();
    let check = c.map(|c| cert::check(&inputs, &c.q, &c.p, c.epsilon_star, &reg));
    let in_box = box_.as_ref().is_none_or(|b| b.contains_scenario_state);
    let verdict = match (c, &check) {
        (None, _) => "not_found",
        (Some(_), Some(k)) if !k.passed() => "check_failed",
        (Some(_), _) if !in_box => "box_excludes_scenario_state",
        _ => "proven",
    };
    let message = match verdict {
        "not_found" => Some(match bx {
            Some(_) => format!(
                "no certificate covers the box certify.initial_position_error_m / initial_velocity_mps / initial_attitude_error_deg / initial_angular_rate_rps (best feasibility ratio S1/V1 + L(0)/(4 l) = {:.4}, needs < 1): shrink the box{}",
                out.best_ratio,
                if cfg.certify.thrust_margin_n.is_some() { " or change certify.thrust_margin_n" } else { "" }
            ),
            None => format!(
                "the initial state (scenario.initial_position_m - guidance.setpoint_m, scenario.initial_velocity_mps, scenario.initial_euler_deg, scenario.initial_angular_rate_rps) is outside every certificate found (best feasibility ratio S1/V1 + L(0)/(4 l) = {:.4}, needs < 1): start closer to the setpoint{}",
                out.best_ratio,
                if cfg.certify.thrust_margin_n.is_some() { " or change certify.thrust_margin_n" } else { "" }
            ),
        }),
        "check_failed" => Some(format!(
            "BUG: the certificate found fails the independent check: {}",
            check.as_ref().map_or(String::new(), |k| k.failures.join("; "))
        )),
        "box_excludes_scenario_state" => Some(
            "the box is certified, but the scenario's initial state lies outside it (widen certify.initial_* or move scenario.initial_*)".to_string(),
        ),
        _ => None,
    };
    let section = CertificateSection {
        region: if bx.is_some() { "box" } else { "initial_state" },
        box_,
        thrust_margin_searched: cfg.certify.thrust_margin_n.is_none(),
        family: "Q = Q3 kron I3, Q3 SPD (Cholesky factor), scale on the (52)-(53) interval",
        seed: cfg.certify.seed.unwrap_or(1),
        evaluations: out.evaluations,
        found: c.is_some(),
        message,
        best_feasibility_ratio: out.best_ratio,
        q3: c.and_then(|c| c.q3).map(|m| {
            [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ]
        }),
        q: c.map(|c| rows(&c.q)),
        p: c.map(|c| rows(&c.p)),
        thrust_margin_n: c.map(|c| c.thrust_margin_n),
        thrust_min_n: c.map(|c| c.thrust_min_n),
        thrust_max_n: c.map(|c| c.thrust_max_n),
        lambda_min_q: c.map(|c| c.lambda_min_q),
        lambda_min_p: c.map(|c| c.lambda_min_p),
        lambda_max_p: c.map(|c| c.lambda_max_p),
        c: c.map(|c| c.c),
        v0: c.map(|c| c.v0),
        s0: c.map(|c| c.s0),
        l0: c.map(|c| c.l0),
        v_max: c.map(|c| c.v_max),
        eta_max: c.map(|c| c.eta_max),
        epsilon_star_1: c.map(|c| c.epsilon_star_1),
        epsilon_star_2: c.map(|c| c.epsilon_star_2),
        epsilon_star: c.map(|c| c.epsilon_star),
        epsilon_below_bound: c.is_some_and(|c| eps < c.epsilon_star),
        epsilon_over_epsilon_star: c.map(|c| eps / c.epsilon_star),
        check: check.as_ref().map(CheckJson::from),
        verdict,
    };
    (section, out.certificate.map(|c| (c, inputs)))
}

/// One row of the as-deployed sensitivity (JSON `sensitivity[]`).
#[derive(Debug, Clone, Serialize)]
pub struct SensitivityRow {
    /// "as_configured", "no_rotor_lag", "attitude_at_plant_rate", "camera_at_plant_rate",
    /// "no_camera_latency".
    pub factor: &'static str,
    /// In words, with the value used.
    pub description: String,
    /// Stable at the configured ε.
    pub stable: bool,
    /// Smallest stable ε (≥ 1e-3), null if stable down to 1e-3.
    pub epsilon_min: Option<f64>,
    /// Largest stable ε (≤ 1), null if stable up to 1.
    pub epsilon_max: Option<f64>,
}

/// ε_min/ε_max as deployed with each timing factor changed alone (rows only for factors that
/// differ from the ideal: rotor lag present, attitude or camera slower than the plant, camera
/// latency > 0).
pub fn sensitivity(cfg: &StackConfig) -> Vec<SensitivityRow> {
    let lp = deployed_loop(cfg);
    let t = lp.timing;
    let plant_hz = 1.0 / t.step_s;
    let mut variants: Vec<(&'static str, String, DeployedLoop)> =
        vec![("as_configured", "as configured".to_string(), lp)];
    if let Some(tau) = lp.actuator_lag_s {
        variants.push((
            "no_rotor_lag",
            format!("without rotor lag (configured {:.0} ms)", tau * 1e3),
            DeployedLoop {
                actuator_lag_s: None,
                ..lp
            },
        ));
    }
    if t.imu_period_ticks > 1 {
        variants.push((
            "attitude_at_plant_rate",
            format!(
                "attitude loop at {plant_hz:.0} Hz (configured {:.1} Hz)",
                plant_hz / t.imu_period_ticks as f64
            ),
            DeployedLoop {
                timing: LoopTiming {
                    imu_period_ticks: 1,
                    ..t
                },
                ..lp
            },
        ));
    }
    if t.camera_period_ticks > 1 {
        let mut timing = LoopTiming {
            camera_period_ticks: 1,
            ..t
        };
        if let GuidanceSchedule::FixedRate { .. } = timing.guidance {
            timing.guidance = GuidanceSchedule::FixedRate { period_ticks: 1 };
        }
        variants.push((
            "camera_at_plant_rate",
            format!(
                "camera (and guidance) at {plant_hz:.0} Hz (configured {:.2} Hz)",
                plant_hz / t.camera_period_ticks as f64
            ),
            DeployedLoop { timing, ..lp },
        ));
    }
    if t.camera_latency_ticks > 0 {
        variants.push((
            "no_camera_latency",
            format!(
                "camera latency 0 (configured {:.0} ms)",
                t.camera_latency_ticks as f64 * t.step_s * 1e3
            ),
            DeployedLoop {
                timing: LoopTiming {
                    camera_latency_ticks: 0,
                    ..t
                },
                ..lp
            },
        ));
    }
    variants
        .into_iter()
        .map(|(factor, description, v)| {
            let stable = is_stable(&v);
            let m = stable
                .then(|| {
                    epsilon_margins(
                        |e| {
                            is_stable(&DeployedLoop {
                                gains: v.gains.with_epsilon(e),
                                ..v
                            })
                        },
                        v.gains.epsilon,
                        EPSILON_SEARCH_MIN,
                        1.0,
                        20,
                        EPSILON_TOL,
                    )
                })
                .flatten();
            SensitivityRow {
                factor,
                description,
                stable,
                epsilon_min: m.and_then(|m| m.lower),
                epsilon_max: m.and_then(|m| m.upper),
            }
        })
        .collect()
}

fn hover_section(cfg: &StackConfig) -> HoverSection {
    let g = hover_gains(cfg);
    let a = hover_matrix(&g, None);
    let mut ev: Vec<[f64; 2]> = eigenvalues(&a)
        .unwrap_or_default()
        .iter()
        .map(|z| [z.re, z.im])
        .collect();
    ev.sort_by(|x, y| y[0].total_cmp(&x[0]).then(y[1].total_cmp(&x[1])));
    let sa = spectral_abscissa(&a);
    let stable_at = |e: f64| spectral_abscissa(&hover_matrix(&g.with_epsilon(e), None)) < 0.0;
    let wide = epsilon_margins(
        stable_at,
        g.epsilon,
        EPSILON_SEARCH_MIN,
        EPSILON_SEARCH_MAX_CONTINUOUS,
        20,
        EPSILON_TOL,
    );
    let epsilon_limit = wide.and_then(|m| m.upper);
    let epsilon_max = epsilon_limit.filter(|e| *e < 1.0);
    HoverSection {
        states: HOVER_STATE_NAMES[..HOVER_STATES].to_vec(),
        eigenvalues: ev,
        spectral_abscissa_per_s: sa,
        stable: sa < 0.0,
        epsilon_max,
        stable_for_all_epsilon_up_to_1: matches!(wide, Some(EpsilonMargins { lower: None, .. }))
            && epsilon_max.is_none(),
        epsilon_limit,
    }
}

/// Part 3 of the analysis with margins; `margins = false` skips the searches (for [`gate`]).
fn deployed_section(cfg: &StackConfig, margins: bool) -> anyhow::Result<DeployedSection> {
    let lp = deployed_loop(cfg);
    let t = lp.timing;
    let an = analyse_sampled(&lp).context("invalid loop timing for the sampled analysis")?;
    let (guidance_trigger, guidance_period_ticks) = match t.guidance {
        GuidanceSchedule::OnPose => ("pose", t.camera_period_ticks),
        GuidanceSchedule::FixedRate { period_ticks } => ("fixed_rate", period_ticks),
    };
    let mut out = DeployedSection {
        step_s: t.step_s,
        imu_period_ticks: t.imu_period_ticks,
        imu_latency_ticks: t.imu_latency_ticks,
        camera_period_ticks: t.camera_period_ticks,
        camera_latency_ticks: t.camera_latency_ticks,
        guidance_trigger,
        guidance_period_ticks,
        actuator_lag_s: lp.actuator_lag_s,
        common_period_ticks: an.period_ticks,
        state_dim: an.state_dim,
        spectral_radius: an.spectral_radius,
        decay_rate_per_s: an.decay_rate_per_s,
        stable: an.is_stable(),
        epsilon_max: None,
        epsilon_min: None,
        max_guidance_period_ticks: None,
        max_guidance_period_s: None,
        max_camera_latency_ticks: None,
        max_camera_latency_s: None,
        max_guidance_period_at_search_limit: false,
        max_camera_latency_at_search_limit: false,
    };
    if !margins || !out.stable {
        return Ok(out);
    }
    let m = epsilon_margins(
        |e| {
            is_stable(&DeployedLoop {
                gains: lp.gains.with_epsilon(e),
                ..lp
            })
        },
        lp.gains.epsilon,
        EPSILON_SEARCH_MIN,
        1.0,
        20,
        EPSILON_TOL,
    );
    out.epsilon_max = m.and_then(|m| m.upper);
    out.epsilon_min = m.and_then(|m| m.lower);
    let cap = (TIMING_SEARCH_MAX_S / t.step_s).round().max(1.0) as u64;
    let with_period = |p: u64| {
        let mut timing = t;
        match timing.guidance {
            GuidanceSchedule::OnPose => timing.camera_period_ticks = p,
            GuidanceSchedule::FixedRate { .. } => {
                timing.guidance = GuidanceSchedule::FixedRate { period_ticks: p };
            }
        }
        is_stable(&DeployedLoop { timing, ..lp })
    };
    out.max_guidance_period_ticks = largest_stable_integer(with_period, guidance_period_ticks, cap);
    out.max_guidance_period_at_search_limit = out.max_guidance_period_ticks == Some(cap);
    out.max_guidance_period_s = out.max_guidance_period_ticks.map(|p| p as f64 * t.step_s);
    let with_latency = |l: u64| {
        is_stable(&DeployedLoop {
            timing: LoopTiming {
                camera_latency_ticks: l,
                ..t
            },
            ..lp
        })
    };
    let latency_cap = cap
        .min(
            t.camera_period_ticks
                .saturating_mul(LATENCY_SEARCH_MAX_PERIODS),
        )
        .max(t.camera_latency_ticks);
    out.max_camera_latency_ticks =
        largest_stable_integer(with_latency, t.camera_latency_ticks, latency_cap);
    out.max_camera_latency_at_search_limit = out.max_camera_latency_ticks == Some(latency_cap);
    out.max_camera_latency_s = out.max_camera_latency_ticks.map(|l| l as f64 * t.step_s);
    Ok(out)
}

/// The full analysis of a (validated) configuration.
///
/// # Errors
/// When the loop timing cannot be analysed (invalid rates; validate the config first).
pub fn analyse(cfg: &StackConfig) -> anyhow::Result<CertifyReport> {
    analyse_with_progress(cfg, &mut |_, _| {})
}

/// [`analyse`] with `progress(done, total)` called after each start of the certificate search.
///
/// # Errors
/// As [`analyse`].
pub fn analyse_with_progress(
    cfg: &StackConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<CertifyReport> {
    let (certificate, _) = certificate_section(cfg, progress);
    let bound = bound_section(cfg, certificate.proven_epsilon_star());
    let hover = hover_section(cfg);
    let deployed = deployed_section(cfg, true)?;
    let sensitivity = if deployed.stable {
        sensitivity(cfg)
    } else {
        Vec::new()
    };
    let epsilon = cfg.attitude_params().epsilon;
    let verdict = Verdict::decide(epsilon, bound.epsilon_star, deployed.stable);
    Ok(CertifyReport {
        schema: SCHEMA,
        verdict,
        epsilon,
        bound,
        certificate,
        hover,
        deployed,
        sensitivity,
        validate: None,
    })
}

/// The verdict alone (no margin searches): ε* of the best certificate of the scenario's initial
/// state (0 without one) and ρ as deployed. Returns `(verdict, ε*, ρ)`.
///
/// # Errors
/// When the loop timing cannot be analysed.
pub fn verdict(cfg: &StackConfig) -> anyhow::Result<(Verdict, f64, f64)> {
    let eps_star = epsilon_star(cfg);
    let d = deployed_section(cfg, false)?;
    Ok((
        Verdict::decide(cfg.attitude_params().epsilon, eps_star, d.stable),
        eps_star,
        d.spectral_radius,
    ))
}

/// The ε* used for the verdict: that of the best certificate covering the scenario's initial
/// state (and the box, if one is configured) that passes the independent check; 0 if none.
pub fn epsilon_star(cfg: &StackConfig) -> f64 {
    certificate_section(cfg, &mut |_, _| {})
        .0
        .proven_epsilon_star()
}

/// The stability gate refused a configuration: it is bad input like any invalid key,
/// so the commands exit with [`crate::EXIT_CONFIG`] (2) (see [`crate::exit_code_for`]).
#[derive(Debug, Clone, PartialEq)]
pub struct GateRefusal {
    /// `attitude.epsilon` of the refused configuration.
    pub epsilon: f64,
    /// ε* of the proof at the optimal `Q = k I`.
    pub epsilon_star: f64,
    /// Spectral radius of the sampled loop as deployed (>= 1).
    pub spectral_radius: f64,
}

impl std::fmt::Display for GateRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the configuration is unstable as deployed (linearised at hover, spectral radius {:.6} >= 1; attitude.epsilon = {} vs epsilon* = {:.3e}): check the gains ([position], [attitude]) and the loop rates (imu.rate_hz, camera.rate_hz, plant.step_hz); run `kestrel certify` for margins, or pass --allow-unstable to fly it anyway",
            self.spectral_radius, self.epsilon, self.epsilon_star
        )
    }
}

impl std::error::Error for GateRefusal {}

/// The pre-flight check of `kestrel sim` / `kestrel fly`: computes the verdict, prints one line
/// (`certify: <verdict> (...)`) on standard output, and refuses (returns an error) a
/// configuration that is `unstable_as_deployed` unless `allow_unstable`. The verdict is
/// [`verdict`]'s; ε* comes from the [`cache`] when this executable has searched it for this
/// very configuration before (the line then says so).
///
/// # Errors
/// [`GateRefusal`] (exit code 2) for `unstable_as_deployed` without `allow_unstable`, or
/// a timing that cannot be analysed.
pub fn gate(cfg: &StackConfig, allow_unstable: bool) -> anyhow::Result<Verdict> {
    let d = deployed_section(cfg, false)?;
    let (eps_star, cached) = cache::epsilon_star_in(cache::dir().as_deref(), cfg, epsilon_star);
    let v = Verdict::decide(cfg.attitude_params().epsilon, eps_star, d.stable);
    decide_gate(cfg, allow_unstable, v, eps_star, d.spectral_radius, cached)
}

/// Print the gate's line and refuse `unstable_as_deployed` unless `allow_unstable`.
fn decide_gate(
    cfg: &StackConfig,
    allow_unstable: bool,
    v: Verdict,
    eps_star: f64,
    rho: f64,
    cached: bool,
) -> anyhow::Result<Verdict> {
    let eps = cfg.attitude_params().epsilon;
    let cmp = if eps < eps_star { "<" } else { ">=" };
    let from = if cached {
        ", from the cache of this kestrel and config"
    } else {
        ""
    };
    println!(
        "certify: {v} (epsilon = {eps} {cmp} epsilon* = {eps_star:.3e}{from}; spectral radius as deployed {rho:.6} over one common period)"
    );
    if v == Verdict::UnstableAsDeployed {
        if allow_unstable {
            println!("certify: unstable as deployed, continuing because of --allow-unstable");
        } else {
            return Err(GateRefusal {
                epsilon: eps,
                epsilon_star: eps_star,
                spectral_radius: rho,
            }
            .into());
        }
    }
    Ok(v)
}

/// The stability gate in two halves, for a launcher that starts its processes while the
/// proof is searched ([`gate_begin`], then [`GateInProgress::finish`]). The launch decision
/// ([`Verdict::UnstableAsDeployed`] or not) needs only the loop as deployed (its spectral
/// radius, ~10 ms), and is taken before anything starts; the certificate search behind
/// ε* (which only tells [`Verdict::Proven`] from [`Verdict::StableBeyondProof`], ~0.1 s on
/// two cores) runs on a thread meanwhile. Same verdict, same line as [`gate`].
#[derive(Debug)]
pub struct GateInProgress {
    cfg: StackConfig,
    allow_unstable: bool,
    /// Spectral radius of the loop as deployed (< 1: stable).
    rho: f64,
    /// ε* once known: computed at once for a loop unstable as deployed.
    state: GateState,
}

#[derive(Debug)]
enum GateState {
    Decided(Verdict),
    /// The search (or the cache lookup): ε* and whether it was cached.
    Searching(std::thread::JoinHandle<(f64, bool)>),
}

/// Start the stability gate: decide now whether the configuration may fly (a loop unstable
/// as deployed is refused here, exactly as by [`gate`], line included), and search ε* on a
/// thread for [`GateInProgress::finish`].
///
/// # Errors
/// [`GateRefusal`] for `unstable_as_deployed` without `allow_unstable`, a timing that
/// cannot be analysed, or no thread for the search.
pub fn gate_begin(cfg: &StackConfig, allow_unstable: bool) -> anyhow::Result<GateInProgress> {
    let d = deployed_section(cfg, false)?;
    let dir = cache::dir();
    let state = if d.stable {
        let c = cfg.clone();
        GateState::Searching(
            std::thread::Builder::new()
                .name("certify".into())
                .spawn(move || cache::epsilon_star_in(dir.as_deref(), &c, epsilon_star))
                .context("cannot start the certificate search thread")?,
        )
    } else {
        let (eps_star, cached) = cache::epsilon_star_in(dir.as_deref(), cfg, epsilon_star);
        let v = Verdict::decide(cfg.attitude_params().epsilon, eps_star, false);
        GateState::Decided(decide_gate(
            cfg,
            allow_unstable,
            v,
            eps_star,
            d.spectral_radius,
            cached,
        )?)
    };
    Ok(GateInProgress {
        cfg: cfg.clone(),
        allow_unstable,
        rho: d.spectral_radius,
        state,
    })
}

impl GateInProgress {
    /// Wait for the search, print the gate's line ([`gate`]'s) and return the verdict.
    ///
    /// # Errors
    /// The search thread panicked (a bug: the message says so).
    pub fn finish(self) -> anyhow::Result<Verdict> {
        match self.state {
            GateState::Decided(v) => Ok(v),
            GateState::Searching(h) => {
                let (eps_star, cached) = h
                    .join()
                    .map_err(|_| anyhow::anyhow!("BUG: the certificate search thread panicked"))?;
                let v = Verdict::decide(self.cfg.attitude_params().epsilon, eps_star, true);
                decide_gate(
                    &self.cfg,
                    self.allow_unstable,
                    v,
                    eps_star,
                    self.rho,
                    cached,
                )
            }
        }
    }
}

fn opt_f(v: Option<f64>, unit: &str) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.6}{unit}"))
}

fn bound_lines(out: &mut String, name: &str, b: &Option<BoundAtQ>) {
    let Some(b) = b else {
        let _ = writeln!(out, "  {name}: not computable");
        return;
    };
    let _ = writeln!(out, "  {name} (k = {:.6e}):", b.q_scale);
    let _ = writeln!(
        out,
        "    lambda_min(P) = K2 = {:.6e}, lambda_max(P) = {:.6e}, c = {}, eta_max = 4 - V_max/l = {:.6}",
        b.lambda_min_p,
        b.lambda_max_p,
        b.c.map_or("undefined ((53) fails)".to_string(), |c| format!("{c:.6}")),
        b.eta_max
    );
    let _ = writeln!(
        out,
        "    s1 = {:.6e}, s2 = {:.6}, s3 = {:.6}, a = {:.6e}",
        b.s[0], b.s[1], b.s[2], b.a
    );
    let _ = writeln!(
        out,
        "    eps*1 (65) = {:.6e}, eps*2 (70) = {:.6e}, eps* (71) = {:.6e}",
        b.epsilon_star_1, b.epsilon_star_2, b.epsilon_star
    );
    let _ = writeln!(
        out,
        "    V(0) = S(0) + L(0) = {:.6} + {:.6} = {:.6}; V_max (52) = {:.6}: (52) {}, (53) {}",
        b.s0,
        b.l0,
        b.v0,
        b.v_max,
        if b.condition_52 { "holds" } else { "fails" },
        if b.condition_53 { "holds" } else { "fails" }
    );
}

/// Human-readable rendering of a report.
pub fn render_text(origin: &str, r: &CertifyReport) -> String {
    let mut o = String::new();
    let b = &r.bound;
    let h = &r.hover;
    let d = &r.deployed;
    let _ = writeln!(o, "kestrel certify: {origin}");
    let _ = writeln!(o, "verdict: {}", r.verdict);
    let _ = writeln!(
        o,
        "1. Paper's bound (Section 6): epsilon = {} {} epsilon* = {:.6e}",
        r.epsilon,
        if b.epsilon_below_bound { "<" } else { ">=" },
        b.epsilon_star
    );
    let _ = writeln!(
        o,
        "  thrust bounds (76): eps_g = {:.4} N, T_min = {:.4} N, T_max = {:.4} N; c from {}",
        b.thrust_margin_n,
        b.thrust_min_n,
        b.thrust_max_n,
        match b.max_attitude_error_deg {
            Some(g) => format!("the stated attitude-error bound {g} deg: c = cos(gamma/2)"),
            None => "the proof (77)-(81): c = sqrt(eta_max)/2".to_string(),
        }
    );
    let _ = writeln!(
        o,
        "  region of attraction (52)-(53) for the configured initial state: {} for some Q = k I",
        if b.region_of_attraction_possible {
            "satisfiable"
        } else {
            "not satisfiable"
        }
    );
    bound_lines(&mut o, "Q = I", &b.q_identity);
    bound_lines(
        &mut o,
        "Q = k I maximising eps* (P scales with k; 1-D search on ln k)",
        &b.q_optimal,
    );
    certificate_lines(&mut o, r);
    let _ = writeln!(
        o,
        "2. Hover linearisation (continuous time, ideal actuators; 15 states xi, v, alpha, theta, Omega):"
    );
    let _ = writeln!(
        o,
        "  spectral abscissa {:.6} 1/s ({})",
        h.spectral_abscissa_per_s,
        if h.stable { "stable" } else { "UNSTABLE" }
    );
    let evs: Vec<String> = h
        .eigenvalues
        .iter()
        .map(|[re, im]| {
            if *im == 0.0 {
                format!("{re:.4}")
            } else {
                format!("{re:.4}{im:+.4}i")
            }
        })
        .collect();
    let _ = writeln!(o, "  eigenvalues: {}", evs.join(", "));
    let _ = writeln!(
        o,
        "  epsilon limit: {}",
        match (
            h.epsilon_max,
            h.stable_for_all_epsilon_up_to_1,
            h.epsilon_limit
        ) {
            (Some(e), _, _) => format!("stable up to epsilon = {e:.4}"),
            (None, true, Some(l)) => format!(
                "stable for every epsilon in (0, 1] (first instability at epsilon = {l:.4}, outside the configurable range)"
            ),
            (None, true, None) => "stable for every epsilon in (0, 10]".to_string(),
            (None, false, _) => "stable up to 1 but not down to 1e-3".to_string(),
        }
    );
    let _ = writeln!(
        o,
        "3. As deployed (h = {} s; IMU every {} ticks + {} latency; camera every {} ticks + {} latency; guidance {} every {} ticks; actuator lag {}):",
        d.step_s,
        d.imu_period_ticks,
        d.imu_latency_ticks,
        d.camera_period_ticks,
        d.camera_latency_ticks,
        d.guidance_trigger,
        d.guidance_period_ticks,
        opt_f(d.actuator_lag_s, " s")
    );
    let _ = writeln!(
        o,
        "  lifted over N = {} ticks, {} states: spectral radius {:.8} ({}), decay rate ln(rho)/(N h) = {:.6} 1/s",
        d.common_period_ticks,
        d.state_dim,
        d.spectral_radius,
        if d.stable { "stable" } else { "UNSTABLE" },
        d.decay_rate_per_s
    );
    if d.stable {
        let _ = writeln!(
            o,
            "  epsilon: stable from {} to {}",
            d.epsilon_min
                .map_or("1e-3 (or below)".to_string(), |e| format!("{e:.4}")),
            d.epsilon_max
                .map_or("1 (or above)".to_string(), |e| format!("{e:.4}"))
        );
        let _ = writeln!(
            o,
            "  largest stable guidance period: {}{} ticks ({}); largest stable camera latency: {}{} ticks ({})",
            if d.max_guidance_period_at_search_limit {
                ">= "
            } else {
                ""
            },
            d.max_guidance_period_ticks
                .map_or("-".to_string(), |p| p.to_string()),
            opt_f(d.max_guidance_period_s, " s"),
            if d.max_camera_latency_at_search_limit {
                ">= "
            } else {
                ""
            },
            d.max_camera_latency_ticks
                .map_or("-".to_string(), |p| p.to_string()),
            opt_f(d.max_camera_latency_s, " s"),
        );
    }
    if let Some(v) = &r.validate {
        o.push_str(&validate::render_text(v));
    }
    if !r.sensitivity.is_empty() {
        let _ = writeln!(
            o,
            "  what limits the epsilon range as deployed (one factor at a time):"
        );
        for row in &r.sensitivity {
            let _ = writeln!(
                o,
                "    {:<24} {}: epsilon_min = {}, epsilon_max = {}",
                row.factor,
                row.description,
                if row.stable {
                    row.epsilon_min
                        .map_or("1e-3 (or below)".to_string(), |e| format!("{e:.4}"))
                } else {
                    "UNSTABLE at the configured epsilon".to_string()
                },
                row.epsilon_max
                    .map_or("1 (or above)".to_string(), |e| format!("{e:.4}"))
            );
        }
    }
    o
}

fn certificate_lines(o: &mut String, r: &CertifyReport) {
    let c = &r.certificate;
    let _ = writeln!(
        o,
        "  best certificate (Q = Q3 kron I3, {}; eps_g {}; seed {}, {} evaluations): {}",
        match &c.box_ {
            Some(b) => format!(
                "box |xi| <= {:?} m, |v| <= {:?} m/s, angle(R~) <= {} deg, |Omega| <= {} rad/s{}",
                b.position_error_m,
                b.velocity_mps,
                b.attitude_error_deg,
                b.angular_rate_rps,
                if b.contains_scenario_state {
                    " (contains the scenario's state)"
                } else {
                    " (does NOT contain the scenario's state)"
                }
            ),
            None => "for the scenario's initial state".to_string(),
        },
        if c.thrust_margin_searched {
            "searched"
        } else {
            "fixed by certify.thrust_margin_n"
        },
        c.seed,
        c.evaluations,
        c.verdict
    );
    if let Some(m) = &c.message {
        let _ = writeln!(o, "    {m}");
    }
    let (Some(q3), Some(e), Some(eg)) = (c.q3, c.epsilon_star, c.thrust_margin_n) else {
        return;
    };
    let _ = writeln!(
        o,
        "    Q3 = [[{:.5e}, {:.5e}, {:.5e}], [{:.5e}, {:.5e}, {:.5e}], [{:.5e}, {:.5e}, {:.5e}]]",
        q3[0][0], q3[0][1], q3[0][2], q3[1][0], q3[1][1], q3[1][2], q3[2][0], q3[2][1], q3[2][2]
    );
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.6}"));
    let _ = writeln!(
        o,
        "    eps_g = {eg:.4} N (T_min = {}, T_max = {} N); lambda_min(Q) = {:.6e}, lambda_min(P) = {:.6e}, lambda_max(P) = {:.6e}",
        f(c.thrust_min_n),
        f(c.thrust_max_n),
        c.lambda_min_q.unwrap_or(f64::NAN),
        c.lambda_min_p.unwrap_or(f64::NAN),
        c.lambda_max_p.unwrap_or(f64::NAN)
    );
    let _ = writeln!(
        o,
        "    V(0) = S(0) + L(0) = {} + {} = {} < V_max (52) = {}; eta_max (53) = {}; c = {}",
        f(c.s0),
        f(c.l0),
        f(c.v0),
        f(c.v_max),
        f(c.eta_max),
        f(c.c)
    );
    let _ = writeln!(
        o,
        "    eps*1 (65) = {:.6e}, eps*2 (70) = {:.6e}, eps* (71) = {e:.6e}; configured epsilon = {} is {:.0} x eps*",
        c.epsilon_star_1.unwrap_or(f64::NAN),
        c.epsilon_star_2.unwrap_or(f64::NAN),
        r.epsilon,
        r.epsilon / e
    );
    if let Some(k) = &c.check {
        let _ = writeln!(
            o,
            "    independent check (from P alone): {}; (23) residual {:.1e}; Sigma(0.999 eps*) PD {}, Sigma(1.001 eps*) PD {}; (52) {:.6} < {:.6} {}; (53) eta = {:.4} {}",
            if k.passed { "passed" } else { "FAILED" },
            k.lyapunov_residual,
            k.sigma_pd_at_0999,
            k.sigma_pd_at_1001,
            k.v0,
            k.v_max,
            k.condition_52,
            k.eta_max,
            k.condition_53
        );
    }
}

/// Run `kestrel certify`.
///
/// # Errors
/// A configuration error (exit code 2), an analysis or IO error.
pub fn run(args: &CertifyArgs) -> anyhow::Result<()> {
    let cfg = kestrel_config::load(&args.config)?;
    let origin = args.config.display().to_string();
    let mut bar = validate::Progress::new("certificate search");
    let report = analyse_with_progress(&cfg, &mut |d, n| bar.update(d, n))
        .with_context(|| format!("{origin}: cannot analyse"))?;
    bar.finish();
    let mut report = report;
    if let Some(n) = args.validate {
        report.validate = Some(validate::run(&cfg, n)?);
    }
    let json = serde_json::to_string_pretty(&report)?;
    match &args.json {
        Some(p) if p.as_os_str() == "-" => println!("{json}"),
        Some(p) => {
            print!("{}", render_text(&origin, &report));
            std::fs::write(p, json + "\n")
                .with_context(|| format!("cannot write {}", p.display()))?;
            println!("wrote {}", p.display());
        }
        None => print!("{}", render_text(&origin, &report)),
    }
    if let Some(v) = &report.validate
        && !v.certified_diverged.is_empty()
    {
        anyhow::bail!(
            "BUG: {} certified initial state(s) did not converge at 0.999 eps* (draws {:?}): the certificate or the simulator is wrong",
            v.certified_diverged.len(),
            v.certified_diverged
        );
    }
    Ok(())
}
