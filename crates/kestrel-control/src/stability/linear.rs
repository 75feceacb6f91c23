//! The whole closed loop linearised about hover (continuous time): position law (16)–(19),
//! (11), attitude law (31), (37), (41) and the rigid body (9).
//!
//! Small-angle attitude: `R ≈ I + θ×` with `θ` the rotation vector (≈ ZYX `(φ, θ, ψ)`), so
//! `R e3 ≈ e3 + (θ2, −θ1, 0)`, `θ̇ = Ω`. Hover: `T = m g + δT`. Linearising,
//!
//! ```text
//! ξ̇ = v
//! v̇ = −(δT/m) e3 − g (θ2, −θ1, 0)                        (9)
//! α̇ = v − α                                               (17), (19)
//! δT/m = kx ξ3 + k1 α3,  θd = (−(kx ξ2 + k1 α2)/g, (kx ξ1 + k1 α1)/g, 0)   (18), (11), ψd const
//! θ̇ = Ω
//! Ω̇ = −((l1 + l2)/ε) Ω − ((l1 l2 + 2 l)/ε²) (θ − θd)      (41) with R̃ ≈ I + (θ − θd)×,
//!                                                          V(Ω× R̃ᵀ + R̃ Ω×) ≈ 2 Ω
//! ```
//!
//! (the gyroscopic term of (41) and of (9) cancel; mass and inertia drop out). With `R = R_d`
//! the first nine states obey exactly `A` of (21)–(22). Per horizontal axis the characteristic
//! polynomial is `s²(s + 1)(s² + c1 s + c0) + c0 ((kx + k1) s + kx)`, `c1 = (l1 + l2)/ε`,
//! `c0 = (l1 l2 + 2 l)/ε²` (see [`horizontal_polynomial`]).
//!
//! An optional first-order actuator lag `τ` (rotor model) adds the applied `δT/m` and angular
//! acceleration `Γ/I` as states: `ẋ_act = (x_cmd − x_act)/τ`.

use nalgebra::DMatrix;

/// Number of states of the continuous hover model without actuator lag.
pub const HOVER_STATES: usize = 15;
/// Number of states with actuator lag.
pub const HOVER_STATES_LAG: usize = 19;
/// State names of the hover model, in order (the last four only with actuator lag).
pub const HOVER_STATE_NAMES: [&str; HOVER_STATES_LAG] = [
    "xi1",
    "xi2",
    "xi3",
    "v1",
    "v2",
    "v3",
    "alpha1",
    "alpha2",
    "alpha3",
    "theta1",
    "theta2",
    "theta3",
    "omega1",
    "omega2",
    "omega3",
    "dT_over_m",
    "u1",
    "u2",
    "u3",
];

/// Gains and constants of the linearised loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoverGains {
    /// `kx`, 1/s² (18).
    pub kx: f64,
    /// `k1`, 1/s (18).
    pub k1: f64,
    /// `l` (41).
    pub l: f64,
    /// `l1` (37), (41).
    pub l1: f64,
    /// `l2` (41).
    pub l2: f64,
    /// Time-scale parameter `ε` (dimensionless).
    pub epsilon: f64,
    /// Gravity `g`, m/s².
    pub gravity_mps2: f64,
}

impl HoverGains {
    /// The same gains with another `ε`.
    #[must_use]
    pub const fn with_epsilon(mut self, epsilon: f64) -> Self {
        self.epsilon = epsilon;
        self
    }

    /// `(c1, c0) = ((l1 + l2)/ε, (l1 l2 + 2 l)/ε²)`: the linearised attitude law (41) is
    /// `Ω̇ = −c1 Ω − c0 (θ − θd)` (1/s, 1/s²).
    #[must_use]
    pub fn attitude_coefficients(&self) -> (f64, f64) {
        let e = self.epsilon;
        (
            (self.l1 + self.l2) / e,
            (self.l1 * self.l2 + 2.0 * self.l) / (e * e),
        )
    }

    /// Linearised desired attitude `θd` (rad, ZYX ≈ rotation vector) and specific thrust
    /// deviation `δT/m` (m/s²) for position error `ξ` (m) and `α` (m/s): (18), (11).
    #[must_use]
    pub fn setpoint(&self, xi: [f64; 3], alpha: [f64; 3]) -> ([f64; 3], f64) {
        let ax = |i: usize| self.kx * xi[i] + self.k1 * alpha[i];
        (
            [-ax(1) / self.gravity_mps2, ax(0) / self.gravity_mps2, 0.0],
            ax(2),
        )
    }
}

/// Continuous-time hover matrix (15×15, or 19×19 with actuator lag `tau_s`, s), state order
/// [`HOVER_STATE_NAMES`].
#[must_use]
pub fn hover_matrix(g: &HoverGains, actuator_lag_s: Option<f64>) -> DMatrix<f64> {
    let n = if actuator_lag_s.is_some() {
        HOVER_STATES_LAG
    } else {
        HOVER_STATES
    };
    let mut a = DMatrix::<f64>::zeros(n, n);
    let (c1, c0) = g.attitude_coefficients();
    let gr = g.gravity_mps2;
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0; // ξ̇ = v
        a[(6 + i, 3 + i)] = 1.0; // α̇ = v − α
        a[(6 + i, 6 + i)] = -1.0;
        a[(9 + i, 12 + i)] = 1.0; // θ̇ = Ω
    }
    // Commanded δT/m and angular acceleration u as rows over the state.
    let mut cmd = DMatrix::<f64>::zeros(4, n);
    cmd[(0, 2)] = g.kx;
    cmd[(0, 8)] = g.k1;
    for i in 0..3 {
        cmd[(1 + i, 12 + i)] = -c1;
        cmd[(1 + i, 9 + i)] = -c0;
    }
    // θd1 = −(kx ξ2 + k1 α2)/g, θd2 = (kx ξ1 + k1 α1)/g: u += c0 θd.
    cmd[(1, 1)] += -c0 * g.kx / gr;
    cmd[(1, 7)] += -c0 * g.k1 / gr;
    cmd[(2, 0)] += c0 * g.kx / gr;
    cmd[(2, 6)] += c0 * g.k1 / gr;
    // Applied inputs: the command itself, or the lag states.
    let apply = |a: &mut DMatrix<f64>, row_dt: &[f64], row_u: [&[f64]; 3]| {
        // v̇3 = −δT/m, v̇1 = −g θ2, v̇2 = g θ1; Ω̇ = u.
        for (j, v) in row_dt.iter().enumerate() {
            a[(5, j)] -= v;
        }
        for i in 0..3 {
            for (j, v) in row_u[i].iter().enumerate() {
                a[(12 + i, j)] += v;
            }
        }
    };
    a[(3, 10)] = -gr;
    a[(4, 9)] = gr;
    match actuator_lag_s {
        None => {
            let r: Vec<Vec<f64>> = (0..4)
                .map(|k| cmd.row(k).iter().copied().collect())
                .collect();
            apply(&mut a, &r[0], [&r[1], &r[2], &r[3]]);
        }
        Some(tau) => {
            let mut sel = vec![vec![0.0; n]; 4];
            for (k, s) in sel.iter_mut().enumerate() {
                s[15 + k] = 1.0;
            }
            apply(&mut a, &sel[0], [&sel[1], &sel[2], &sel[3]]);
            for k in 0..4 {
                for j in 0..n {
                    a[(15 + k, j)] += cmd[(k, j)] / tau;
                }
                a[(15 + k, 15 + k)] -= 1.0 / tau;
            }
        }
    }
    a
}

/// Coefficients (highest degree first) of the per-horizontal-axis characteristic polynomial of
/// [`hover_matrix`] without lag: `s²(s + 1)(s² + c1 s + c0) + c0 ((kx + k1) s + kx)`.
#[must_use]
pub fn horizontal_polynomial(g: &HoverGains) -> [f64; 6] {
    let (c1, c0) = g.attitude_coefficients();
    [1.0, c1 + 1.0, c0 + c1, c0, c0 * (g.kx + g.k1), c0 * g.kx]
}

/// `true` when the real polynomial (highest degree first, leading coefficient > 0) is Hurwitz,
/// by the Routh array (strict: a zero first-column entry counts as not Hurwitz).
#[must_use]
pub fn routh_hurwitz(coeffs: &[f64]) -> bool {
    let n = coeffs.len();
    if n == 0 || coeffs[0] <= 0.0 || coeffs.iter().any(|c| !c.is_finite()) {
        return false;
    }
    let width = n.div_ceil(2) + 1;
    let row = |start: usize| -> Vec<f64> {
        (0..width)
            .map(|i| coeffs.get(start + 2 * i).copied().unwrap_or(0.0))
            .collect()
    };
    let mut prev = row(0);
    let mut cur = row(1);
    for _ in 1..n {
        if cur[0] <= 0.0 {
            return false;
        }
        let next: Vec<f64> = (0..width)
            .map(|i| {
                let p1 = prev.get(i + 1).copied().unwrap_or(0.0);
                let c1 = cur.get(i + 1).copied().unwrap_or(0.0);
                (cur[0] * p1 - prev[0] * c1) / cur[0]
            })
            .collect();
        prev = cur;
        cur = next;
    }
    true
}

/// A stability margin in ε found by [`epsilon_margins`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpsilonMargins {
    /// Largest ε of the stable interval containing the reference ε, to the tolerance; `None` if
    /// it stays stable up to the upper search limit.
    pub upper: Option<f64>,
    /// Smallest ε of that interval; `None` if it stays stable down to the lower search limit.
    pub lower: Option<f64>,
}

/// The stable interval in ε containing `eps_ref` (which must be stable), searched in
/// `[lo, hi]`: a log-spaced scan (`scan` points per decade) to bracket the first change of
/// stability on each side, then bisection to `tol` (absolute). `is_stable` must return `false`
/// for an unstable or non-computable system. `None` if `eps_ref` itself is not stable.
pub fn epsilon_margins(
    mut is_stable: impl FnMut(f64) -> bool,
    eps_ref: f64,
    lo: f64,
    hi: f64,
    scan: usize,
    tol: f64,
) -> Option<EpsilonMargins> {
    if !is_stable(eps_ref) {
        return None;
    }
    let ratio = 10f64.powf(1.0 / scan.max(1) as f64);
    let bisect = |mut good: f64, mut bad: f64, f: &mut dyn FnMut(f64) -> bool| {
        while (bad - good).abs() > tol {
            let mid = 0.5 * (good + bad);
            if f(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        good
    };
    let mut upper = None;
    let mut e = eps_ref;
    while e < hi {
        let next = (e * ratio).min(hi);
        if !is_stable(next) {
            upper = Some(bisect(e, next, &mut is_stable));
            break;
        }
        e = next;
    }
    let mut lower = None;
    let mut e = eps_ref;
    while e > lo {
        let next = (e / ratio).max(lo);
        if !is_stable(next) {
            lower = Some(bisect(e, next, &mut is_stable));
            break;
        }
        e = next;
    }
    Some(EpsilonMargins { upper, lower })
}
