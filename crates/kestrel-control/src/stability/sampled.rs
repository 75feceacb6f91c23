//! The hover linearisation of [`super::linear`] as deployed: a discrete-time, periodically
//! time-varying system on the plant tick, lifted over one common period.
//!
//! It reproduces, linearised about hover, the tick order of `kestrel sim`
//! (`docs/architecture.md`). At plant tick `k` (step `h`):
//!
//! 1. **IMU**: when `k % P_imu == 0` the attitude `θ` and rate `Ω` are captured into a FIFO; the
//!    capture of tick `k − L_imu` is published at `k` (latency `L_imu` ticks);
//! 2. **camera**: when `k % P_cam == 0` the position error `ξ` is captured into a FIFO; the
//!    capture of tick `k − L_cam` is published at `k`;
//! 3. **guidance**: trigger `pose` runs on each published pose with `Δt = P_cam h` (capture
//!    stamps); trigger `fixed_rate` stores the newest pose and runs when `k % P_g == 0` with
//!    `Δt = P_g h`. One update is the exact sampled law (19): `q ← ξ_prev + (q − ξ_prev) e^{−Δt}`,
//!    `α = ξ − q` (17), then `θd`, `δT/m` of (18), (11) (held until the next update);
//! 3. **attitude**: on each published IMU sample, `u = −c1 Ω_m − c0 (θ_m − θd)` (41) with the
//!    newest setpoint; the command `(δT/m, u)` is held (zero-order) until the next sample;
//! 4. **plant**: the linearised rigid body (with the optional actuator lag) is integrated
//!    exactly over one tick with the held command (ZOH).
//!
//! All schedules repeat with `N = lcm(P_imu, P_cam[, P_g])` ticks, so stability is decided by the
//! spectral radius of the monodromy matrix `M` (the map of the lifted state over `N` ticks):
//! stable iff `ρ(M) < 1`. `ln ρ / (N h)` is the equivalent continuous decay rate (1/s), which
//! tends to the spectral abscissa of [`super::linear::hover_matrix`] as every rate increases
//! and every latency vanishes.
//!
//! Not modelled: noise, camera dropouts (irregular `Δt`), thrust/tilt/rotor saturation (inactive
//! at hover), the first-update initialisation `q(0) = ξ(0)`.

use nalgebra::{DMatrix, RowDVector};

use super::eigenvalues;
use super::linear::HoverGains;

/// When the guidance (position) loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuidanceSchedule {
    /// On every published pose (the camera period).
    OnPose,
    /// Every `period_ticks` plant ticks on the newest pose.
    FixedRate {
        /// Guidance period, plant ticks (≥ 1).
        period_ticks: u64,
    },
}

/// Timing of the deployed loops, in whole plant ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopTiming {
    /// Plant step `h`, s.
    pub step_s: f64,
    /// IMU (= attitude loop) period, ticks (≥ 1).
    pub imu_period_ticks: u64,
    /// IMU latency, ticks.
    pub imu_latency_ticks: u64,
    /// Camera period, ticks (≥ 1).
    pub camera_period_ticks: u64,
    /// Camera latency, ticks.
    pub camera_latency_ticks: u64,
    /// Guidance schedule.
    pub guidance: GuidanceSchedule,
}

/// Greatest common divisor.
const fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        let t = a % b;
        a = b;
        b = t;
    }
    a
}

/// Least common multiple (0 if either is 0).
const fn lcm(a: u64, b: u64) -> u64 {
    if a == 0 || b == 0 {
        0
    } else {
        a / gcd(a, b) * b
    }
}

impl LoopTiming {
    /// All loops at the plant rate `step_hz` (Hz), no latency, guidance on pose.
    #[must_use]
    pub fn ideal(step_hz: f64) -> Self {
        Self {
            step_s: 1.0 / step_hz,
            imu_period_ticks: 1,
            imu_latency_ticks: 0,
            camera_period_ticks: 1,
            camera_latency_ticks: 0,
            guidance: GuidanceSchedule::OnPose,
        }
    }

    /// The common period `N` (ticks): lcm of the IMU, camera and (fixed-rate) guidance periods.
    #[must_use]
    pub const fn common_period_ticks(&self) -> u64 {
        let n = lcm(self.imu_period_ticks, self.camera_period_ticks);
        match self.guidance {
            GuidanceSchedule::OnPose => n,
            GuidanceSchedule::FixedRate { period_ticks } => lcm(n, period_ticks),
        }
    }

    /// The guidance update interval `Δt`, s.
    #[must_use]
    pub fn guidance_dt_s(&self) -> f64 {
        let p = match self.guidance {
            GuidanceSchedule::OnPose => self.camera_period_ticks,
            GuidanceSchedule::FixedRate { period_ticks } => period_ticks,
        };
        p as f64 * self.step_s
    }

    fn valid(&self) -> bool {
        self.step_s.is_finite()
            && self.step_s > 0.0
            && self.imu_period_ticks > 0
            && self.camera_period_ticks > 0
            && !matches!(
                self.guidance,
                GuidanceSchedule::FixedRate { period_ticks: 0 }
            )
    }
}

/// The deployed loop: gains, optional actuator lag (s) and timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeployedLoop {
    /// Gains of the linearised loop.
    pub gains: HoverGains,
    /// First-order actuator (rotor) time constant, s; `None` for ideal actuators.
    pub actuator_lag_s: Option<f64>,
    /// Loop timing.
    pub timing: LoopTiming,
}

/// Result of [`analyse`].
#[derive(Debug, Clone, PartialEq)]
pub struct SampledAnalysis {
    /// Common period `N`, plant ticks.
    pub period_ticks: u64,
    /// Dimension of the lifted state.
    pub state_dim: usize,
    /// Spectral radius `ρ(M)` of the monodromy matrix over `N` ticks.
    pub spectral_radius: f64,
    /// Equivalent continuous decay rate `ln ρ / (N h)`, 1/s (negative = stable).
    pub decay_rate_per_s: f64,
}

impl SampledAnalysis {
    /// `true` when `ρ(M) < 1`.
    #[must_use]
    pub fn is_stable(&self) -> bool {
        self.spectral_radius < 1.0
    }
}

/// Index layout of the lifted state.
struct Layout {
    np: usize,
    imu: usize,
    n_imu: usize,
    cam: usize,
    n_cam: usize,
    newest: usize,
    q: usize,
    xi_prev: usize,
    sp: usize,
    cmd: usize,
    n: usize,
}

impl Layout {
    fn new(lp: &DeployedLoop) -> Self {
        let t = &lp.timing;
        let np = if lp.actuator_lag_s.is_some() { 16 } else { 12 };
        let n_imu = (t.imu_latency_ticks / t.imu_period_ticks) as usize + 1;
        let n_cam = (t.camera_latency_ticks / t.camera_period_ticks) as usize + 1;
        let imu = np;
        let cam = imu + 6 * n_imu;
        let newest = cam + 3 * n_cam;
        // The stored newest pose exists only with the fixed-rate trigger (an unused state
        // would add a spurious eigenvalue 1).
        let n_newest = match t.guidance {
            GuidanceSchedule::OnPose => 0,
            GuidanceSchedule::FixedRate { .. } => 3,
        };
        let q = newest + n_newest;
        let xi_prev = q + 3;
        let sp = xi_prev + 3;
        let cmd = sp + 3;
        Self {
            np,
            imu,
            n_imu,
            cam,
            n_cam,
            newest,
            q,
            xi_prev,
            sp,
            cmd,
            n: cmd + 4,
        }
    }
}

/// Plant state (ξ, v, θ, Ω[, δT/m, u]) with the held command (δT/m, u) as ZOH input:
/// the continuous `(A, B)` exponentiated over one step: `(Φ, Γ)`.
fn plant_step(lp: &DeployedLoop, np: usize) -> (DMatrix<f64>, DMatrix<f64>) {
    let g = lp.gains.gravity_mps2;
    let m = np + 4;
    let mut a = DMatrix::<f64>::zeros(m, m);
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0;
        a[(6 + i, 9 + i)] = 1.0;
    }
    a[(3, 7)] = -g;
    a[(4, 6)] = g;
    // Applied inputs: the command (columns np..np+4) or the lag states (12..16).
    let applied = if lp.actuator_lag_s.is_some() { 12 } else { np };
    a[(5, applied)] = -1.0;
    for i in 0..3 {
        a[(9 + i, applied + 1 + i)] = 1.0;
    }
    if let Some(tau) = lp.actuator_lag_s {
        for k in 0..4 {
            a[(12 + k, 12 + k)] = -1.0 / tau;
            a[(12 + k, np + k)] = 1.0 / tau;
        }
    }
    let e = (a * lp.timing.step_s).exp();
    (
        e.view((0, 0), (np, np)).into_owned(),
        e.view((0, np), (np, 4)).into_owned(),
    )
}

/// The monodromy matrix `M` of the lifted state over one common period (state at tick 0 of a
/// period, before sensing, to tick `N`). `None` for an invalid timing.
#[must_use]
pub fn monodromy(lp: &DeployedLoop) -> Option<DMatrix<f64>> {
    let t = &lp.timing;
    if !t.valid() {
        return None;
    }
    let lay = Layout::new(lp);
    let n = lay.n;
    let big_n = t.common_period_ticks();
    let (phi, gam) = plant_step(lp, lay.np);
    let (c1, c0) = lp.gains.attitude_coefficients();
    let (kx, k1, gr) = (lp.gains.kx, lp.gains.k1, lp.gains.gravity_mps2);
    let decay = (-t.guidance_dt_s()).exp();
    let mut m = DMatrix::<f64>::identity(n, n);
    let row = |m: &DMatrix<f64>, i: usize| -> RowDVector<f64> { m.row(i).into_owned() };
    let due = |k: u64, period: u64, latency: u64| -> bool {
        (k as i128 - latency as i128).rem_euclid(period as i128) == 0
    };
    let j_imu = lay.n_imu - 1;
    let j_cam = lay.n_cam - 1;
    for k in 0..big_n {
        // 1. IMU capture (θ at 6.., Ω at 9..) and publication.
        if k % t.imu_period_ticks == 0 {
            for s in (1..lay.n_imu).rev() {
                for c in 0..6 {
                    let r = row(&m, lay.imu + 6 * (s - 1) + c);
                    m.set_row(lay.imu + 6 * s + c, &r);
                }
            }
            for c in 0..6 {
                let r = row(&m, 6 + c);
                m.set_row(lay.imu + c, &r);
            }
        }
        let imu_pub = due(k, t.imu_period_ticks, t.imu_latency_ticks);
        // 2. Camera capture (ξ at 0..3) and publication.
        if k % t.camera_period_ticks == 0 {
            for s in (1..lay.n_cam).rev() {
                for c in 0..3 {
                    let r = row(&m, lay.cam + 3 * (s - 1) + c);
                    m.set_row(lay.cam + 3 * s + c, &r);
                }
            }
            for c in 0..3 {
                let r = row(&m, c);
                m.set_row(lay.cam + c, &r);
            }
        }
        let pose_pub = due(k, t.camera_period_ticks, t.camera_latency_ticks);
        // 3. Guidance.
        let run_guidance = match t.guidance {
            GuidanceSchedule::OnPose => pose_pub,
            GuidanceSchedule::FixedRate { period_ticks } => {
                if pose_pub {
                    for c in 0..3 {
                        let r = row(&m, lay.cam + 3 * j_cam + c);
                        m.set_row(lay.newest + c, &r);
                    }
                }
                k % period_ticks == 0
            }
        };
        if run_guidance {
            let src = match t.guidance {
                GuidanceSchedule::OnPose => lay.cam + 3 * j_cam,
                GuidanceSchedule::FixedRate { .. } => lay.newest,
            };
            let mut alpha = Vec::with_capacity(3);
            let mut xim = Vec::with_capacity(3);
            for c in 0..3 {
                let xi_m = row(&m, src + c);
                let q_new = row(&m, lay.q + c) * decay + row(&m, lay.xi_prev + c) * (1.0 - decay);
                alpha.push(&xi_m - &q_new);
                m.set_row(lay.q + c, &q_new);
                m.set_row(lay.xi_prev + c, &xi_m);
                xim.push(xi_m);
            }
            let acc = |i: usize| &xim[i] * kx + &alpha[i] * k1;
            m.set_row(lay.sp, &(acc(1) * (-1.0 / gr)));
            m.set_row(lay.sp + 1, &(acc(0) * (1.0 / gr)));
            m.set_row(lay.sp + 2, &acc(2));
        }
        // 4. Attitude.
        if imu_pub {
            let base = lay.imu + 6 * j_imu;
            let thrust = row(&m, lay.sp + 2);
            m.set_row(lay.cmd, &thrust);
            for i in 0..3 {
                let theta = row(&m, base + i);
                let omega = row(&m, base + 3 + i);
                let err = if i < 2 {
                    theta - row(&m, lay.sp + i)
                } else {
                    theta
                };
                m.set_row(lay.cmd + 1 + i, &(omega * (-c1) - err * c0));
            }
        }
        // 5. Plant step with the held command.
        let xp = m.rows(0, lay.np).into_owned();
        let u = m.rows(lay.cmd, 4).into_owned();
        let new_xp = &phi * xp + &gam * u;
        m.rows_mut(0, lay.np).copy_from(&new_xp);
    }
    Some(m)
}

/// Spectral radius of a square matrix: the largest eigenvalue modulus from
/// [`super::eigenvalues`]; if those cannot be computed, a Gelfand estimate
/// `‖M^(2^j)‖^(1/2^j)` (40 squarings, renormalised). NaN for a non-finite matrix.
#[must_use]
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    if !m.iter().all(|v| v.is_finite()) {
        return f64::NAN;
    }
    if let Some(ev) = eigenvalues(m) {
        return ev.iter().map(|z| z.norm()).fold(0.0, f64::max);
    }
    gelfand_radius(m, 40)
}

/// Gelfand estimate of the spectral radius, `‖M^(2^j)‖^(1/2^j)` with renormalisation
/// (Frobenius norm), after `squarings` squarings.
#[must_use]
pub fn gelfand_radius(m: &DMatrix<f64>, squarings: u32) -> f64 {
    let mut p = m.clone();
    let mut log_scale = 0.0; // ln of the accumulated scale of p = M^(2^j) / e^{log_scale}
    let mut power = 1.0;
    for _ in 0..squarings {
        let nrm = p.norm();
        if nrm == 0.0 || !nrm.is_finite() {
            return if nrm == 0.0 { 0.0 } else { f64::NAN };
        }
        p /= nrm;
        log_scale += nrm.ln();
        p = &p * &p;
        log_scale *= 2.0;
        power *= 2.0;
    }
    let nrm = p.norm();
    if nrm == 0.0 {
        return 0.0;
    }
    ((log_scale + nrm.ln()) / power).exp()
}

/// Builds the monodromy matrix and its spectral radius. `None` for an invalid timing.
#[must_use]
pub fn analyse(lp: &DeployedLoop) -> Option<SampledAnalysis> {
    let m = monodromy(lp)?;
    let rho = spectral_radius(&m);
    let n = lp.timing.common_period_ticks();
    Some(SampledAnalysis {
        period_ticks: n,
        state_dim: m.nrows(),
        spectral_radius: rho,
        decay_rate_per_s: rho.ln() / (n as f64 * lp.timing.step_s),
    })
}

/// `true` when [`analyse`] succeeds and `ρ < 1`.
#[must_use]
pub fn is_stable(lp: &DeployedLoop) -> bool {
    analyse(lp).is_some_and(|a| a.is_stable())
}

/// The largest integer `x ≥ start` such that `stable(y)` holds for the searched points up to `x`,
/// found by doubling from `start` (while `≤ cap`) then bisecting on integers; assumes stability
/// is monotone (lost once, at one threshold). `None` if `stable(start)` is false; `Some(cap)` if
/// still stable at `cap`.
pub fn largest_stable_integer(
    mut stable: impl FnMut(u64) -> bool,
    start: u64,
    cap: u64,
) -> Option<u64> {
    if !stable(start) {
        return None;
    }
    let mut good = start;
    let mut step = start.max(1);
    let bad = loop {
        let next = good.saturating_add(step).min(cap);
        if next == good {
            return Some(cap);
        }
        if stable(next) {
            good = next;
            step = step.saturating_mul(2);
        } else {
            break next;
        }
    };
    let mut bad = bad;
    while bad - good > 1 {
        let mid = good + (bad - good) / 2;
        if stable(mid) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    Some(good)
}
