//! The paper's sufficient stability bound ε* (Section 6, eqs. (51)–(81)).
//!
//! Proposition 1 of the paper: with `P` solving `½(AᵀP + PA) = −Q` (23) for the translational
//! closed loop `A` of (21)–(22), thrust bounds `T_min ≤ T ≤ T_max` (Assumption 1, (54)–(55)) and
//! an attitude-error bound `cos(γ_R̃ / 2) ≥ c` (Assumption 2, (56)), the whole loop is
//! exponentially stable for every `ε < ε* = min(ε*1, ε*2)` (65)–(71), from initial states with
//! `V(0) < K2 (g − εg/m)² / (2 (2 K1)²)` (52), provided `l ≥ K2 (g − εg/m)² / (2 (2K1)² (4 − η))`
//! for some `0 < η < 4` (53). The proof then takes `T_min = εg`, `T_max = 2 m g − εg` (76) and
//! derives `c` from (77)–(81): `tr(I − R̃) ≤ V(0)/l` and `tr(I − R̃) = 2 (1 − cos γ)` (7) give
//! `cos²(γ/2) ≥ 1 − V/(4 l)`, so with the (52) bound `V_max` the proof's `c = √(1 − V_max/(4l)) = √η / 2`
//! with `η = 4 − V_max / l`.
//!
//! Everything is scaled by the choice of `Q`; with `Q = k I` the solution is `P = k P₁` (`P₁` for
//! `Q = I`), so `a = λmin(Q) = k` and `s1 ∝ λmax(P) = k λmax(P₁)` while `s2, s3` do not depend on
//! `k`: ε* has a maximum over `k`, found by [`optimise_q_scale`] (a 1-D search on `ln k`).
//!
//! Analysis code (not hot path): allocates.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix5, SymmetricEigen, Vector3};

use crate::so3::{pa, rotation_from_euler_zyx, vee};
use crate::stability::closed_loop_a;

/// Solves the paper's Lyapunov equation (23), `½ (Aᵀ P + P A) = −Q`, for `P` (n×n).
///
/// Uses the Kronecker (vec) form `(I ⊗ Aᵀ + Aᵀ ⊗ I) vec(P) = −2 vec(Q)` solved by LU with
/// partial pivoting (nalgebra), then symmetrises `P`. `None` if the shapes do not match or the
/// system is singular (`A` has eigenvalues `λi + λj = 0`).
#[must_use]
pub fn solve_lyapunov(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    if a.ncols() != n || q.nrows() != n || q.ncols() != n || n == 0 {
        return None;
    }
    let at = a.transpose();
    let eye = DMatrix::<f64>::identity(n, n);
    // vec(Aᵀ P) = (I ⊗ Aᵀ) vec(P), vec(P A) = (Aᵀ ⊗ I) vec(P) (column-major vec).
    let k = eye.kronecker(&at) + at.kronecker(&eye);
    let rhs = DVector::from_iterator(n * n, q.iter().map(|v| -2.0 * v));
    let sol = k.lu().solve(&rhs)?;
    if !sol.iter().all(|v| v.is_finite()) {
        return None;
    }
    let p = DMatrix::from_column_slice(n, n, sol.as_slice());
    Some((&p + p.transpose()) * 0.5)
}

/// Extreme eigenvalues `(λmin, λmax)` of a symmetric matrix (nalgebra symmetric eigensolver).
#[must_use]
pub fn symmetric_extremes(m: &DMatrix<f64>) -> (f64, f64) {
    let ev = SymmetricEigen::new(m.clone()).eigenvalues;
    let lo = ev.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ev.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (lo, hi)
}

/// Inputs of the bound: gains, vehicle and the constants of Assumptions 1–2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundInputs {
    /// Position gain `kx`, 1/s² (18).
    pub kx: f64,
    /// Gain `k1` on α, 1/s (18).
    pub k1: f64,
    /// Attitude gain `l` (41).
    pub l: f64,
    /// Attitude gain `l1` (37), (41).
    pub l1: f64,
    /// Attitude gain `l2` (41).
    pub l2: f64,
    /// Mass `m`, kg.
    pub mass_kg: f64,
    /// Gravity `g`, m/s² (along e3, down).
    pub gravity_mps2: f64,
    /// Thrust margin `εg`, N, with `0 < εg < m g`: `T_min = εg`, `T_max = 2 m g − εg` (76).
    pub thrust_margin_n: f64,
    /// Stated attitude-error bound `γ_max`, rad in (0, π): `c = cos(γ_max/2)` (56). `None`: `c`
    /// as the proof derives it, `√(1 − V_max/(4 l))` (77)–(81).
    pub max_attitude_error_rad: Option<f64>,
}

/// The coefficients (57)–(61) of the bound (dimensionless up to the units of `V`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundCoefficients {
    /// `s1 = ½ λmax(P) (T_max/m) (√2/c)` (57).
    pub s1: f64,
    /// `s2 = l m / T_min` (57).
    pub s2: f64,
    /// `s3 = (√2/4) l1 m / T_min` (58).
    pub s3: f64,
    /// `a = λmin(Q)` (60).
    pub a: f64,
    /// `b1 … b5` of (60)–(61).
    pub b: [f64; 5],
}

impl BoundCoefficients {
    /// Coefficients (57)–(61) from `λmax(P)`, `λmin(Q)`, the thrust bounds (N), `c` and the gains.
    #[must_use]
    pub fn new(
        inputs: &BoundInputs,
        lambda_max_p: f64,
        lambda_min_q: f64,
        thrust_min_n: f64,
        thrust_max_n: f64,
        c: f64,
    ) -> Self {
        let m = inputs.mass_kg;
        let s1 = 0.5 * lambda_max_p * (thrust_max_n / m) * (2f64.sqrt() / c);
        let s2 = inputs.l * m / thrust_min_n;
        let s3 = 2f64.sqrt() / 4.0 * inputs.l1 * m / thrust_min_n;
        let (kx, k1) = (inputs.kx, inputs.k1);
        let b = [
            s1,
            s1 + s2 * (kx + k1),
            s1 + s2 * k1,
            s3 * (kx + k1),
            s3 * k1,
        ];
        Self {
            s1,
            s2,
            s3,
            a: lambda_min_q,
            b,
        }
    }

    /// The matrix `S` of (63)–(64) at time-scale parameter `ε` (state
    /// `[‖ξ‖, ‖v‖, ‖α‖, ‖V(Pa(R̃))‖, ‖Ω̃‖]`).
    #[must_use]
    pub fn s_matrix(&self, l: f64, l1: f64, l2: f64, epsilon: f64) -> Matrix5<f64> {
        let a = self.a;
        let [b1, b2, b3, b4, b5] = self.b;
        Matrix5::new(
            a,
            0.0,
            0.0,
            -b1,
            0.0,
            0.0,
            a,
            0.0,
            -b2,
            -b4,
            0.0,
            0.0,
            a,
            -b3,
            -b5,
            -b1,
            -b2,
            -b3,
            2.0 * l * l1 / epsilon,
            0.0,
            0.0,
            -b4,
            -b5,
            0.0,
            l2 / epsilon,
        )
    }

    /// `ε*1` (65): positivity of the leading minor of size four of `S`.
    #[must_use]
    pub fn epsilon_star_1(&self, inputs: &BoundInputs) -> f64 {
        let (kx, k1, s1, s2) = (inputs.kx, inputs.k1, self.s1, self.s2);
        2.0 * self.a * inputs.l * inputs.l1
            / (3.0 * s1 * s1
                + s2 * s2 * (2.0 * k1 * k1 + kx * kx + 2.0 * kx * k1)
                + 2.0 * s1 * s2 * (kx + 2.0 * k1))
    }

    /// `(A, B, C)` of (66)–(69): `det S > 0 ⇔ A ε² + B ε + C > 0`.
    #[must_use]
    pub fn det_quadratic(&self, inputs: &BoundInputs) -> (f64, f64, f64) {
        let [b1, b2, b3, b4, b5] = self.b;
        let (l, l1, l2, a) = (inputs.l, inputs.l1, inputs.l2, self.a);
        let qa = (b2 * b5 - b3 * b4).powi(2) + b1 * b1 * (b5 * b5 + b4 * b4);
        let qb = -a * (l2 * (b1 * b1 + b2 * b2 + b3 * b3) + 2.0 * l * l1 * (b4 * b4 + b5 * b5));
        let qc = 2.0 * a * a * l * l1 * l2;
        (qa, qb, qc)
    }

    /// `ε*2` (70): the smaller root of `A ε² + B ε + C` (NaN if the discriminant is negative).
    /// Computed as `2C / (−B + √(B² − 4AC))`, the same root without cancellation.
    #[must_use]
    pub fn epsilon_star_2(&self, inputs: &BoundInputs) -> f64 {
        let (qa, qb, qc) = self.det_quadratic(inputs);
        let disc = qb * qb - 4.0 * qa * qc;
        if disc < 0.0 || qa <= 0.0 {
            return f64::NAN;
        }
        2.0 * qc / (-qb + disc.sqrt())
    }
}

/// The bound evaluated for one `Q = k I`.
#[derive(Debug, Clone, PartialEq)]
pub struct BoundResult {
    /// Scale `k` of `Q = k I`.
    pub q_scale: f64,
    /// `P` solving (23) for this `Q` (9×9, state `[ξ, v, α]`).
    pub p: DMatrix<f64>,
    /// `λmin(P) = K2` (73).
    pub lambda_min_p: f64,
    /// `λmax(P)`.
    pub lambda_max_p: f64,
    /// `K1 = max(kx, k1)` (72).
    pub k1_max: f64,
    /// `T_min = εg`, N (76).
    pub thrust_min_n: f64,
    /// `T_max = 2 m g − εg`, N (76).
    pub thrust_max_n: f64,
    /// `V_max = K2 (g − εg/m)² / (2 (2 K1)²)`, the bound of (52) on `V(0)`.
    pub v_max: f64,
    /// `η_max = 4 − V_max / l`: (53) holds for some `η ∈ (0, 4)` iff `η_max > 0`.
    pub eta_max: f64,
    /// `c` used in `s1` (56): `cos(γ_max/2)` or the proof's `√(η_max)/2` (NaN if `η_max ≤ 0`).
    pub c: f64,
    /// `true` when `c` came from the stated attitude-error bound.
    pub c_from_stated_bound: bool,
    /// Coefficients (57)–(61).
    pub coefficients: BoundCoefficients,
    /// `ε*1` (65).
    pub epsilon_star_1: f64,
    /// `ε*2` (70).
    pub epsilon_star_2: f64,
    /// `ε* = min(ε*1, ε*2)` (71); 0 when the proof does not apply (`c` undefined).
    pub epsilon_star: f64,
}

/// `P₁` solving (23) for `Q = I` and the closed loop `A(kx, k1)` of (21)–(22), with its extreme
/// eigenvalues; `P` for `Q = k I` is `k P₁`.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitLyapunov {
    /// `P₁` (9×9, state `[ξ, v, α]`).
    pub p: DMatrix<f64>,
    /// `λmin(P₁)`.
    pub lambda_min: f64,
    /// `λmax(P₁)`.
    pub lambda_max: f64,
}

impl UnitLyapunov {
    /// Solves (23) with `Q = I`. `None` if `A` is not Hurwitz (`P₁` not positive definite) or
    /// the solve fails.
    #[must_use]
    pub fn new(kx: f64, k1: f64) -> Option<Self> {
        let a = DMatrix::from_column_slice(9, 9, closed_loop_a(kx, k1).as_slice());
        let p = solve_lyapunov(&a, &DMatrix::<f64>::identity(9, 9))?;
        let (lambda_min, lambda_max) = symmetric_extremes(&p);
        (lambda_min > 0.0).then_some(Self {
            p,
            lambda_min,
            lambda_max,
        })
    }
}

/// Evaluates the bound for `Q = q_scale · I`. `None` if `P` cannot be computed or the inputs
/// are outside the proof's domain (`0 < εg < m g`, gains > 0).
#[must_use]
pub fn bound_for_q_scale(inputs: &BoundInputs, q_scale: f64) -> Option<BoundResult> {
    bound_with_unit(inputs, &UnitLyapunov::new(inputs.kx, inputs.k1)?, q_scale)
}

/// [`bound_for_q_scale`] with `P₁` already solved (`P = q_scale · P₁`).
#[must_use]
pub fn bound_with_unit(
    inputs: &BoundInputs,
    unit: &UnitLyapunov,
    q_scale: f64,
) -> Option<BoundResult> {
    let mg = inputs.mass_kg * inputs.gravity_mps2;
    let eg = inputs.thrust_margin_n;
    if !(q_scale > 0.0 && q_scale.is_finite() && eg > 0.0 && eg < mg) {
        return None;
    }
    let p = &unit.p * q_scale;
    let (lambda_min_p, lambda_max_p) = (unit.lambda_min * q_scale, unit.lambda_max * q_scale);
    let k1_max = inputs.kx.max(inputs.k1);
    let thrust_min_n = eg;
    let thrust_max_n = 2.0 * mg - eg;
    let g_eff = inputs.gravity_mps2 - eg / inputs.mass_kg;
    let v_max = lambda_min_p * g_eff * g_eff / (2.0 * (2.0 * k1_max).powi(2));
    let eta_max = 4.0 - v_max / inputs.l;
    let (c, c_from_stated_bound) = match inputs.max_attitude_error_rad {
        Some(g) => ((0.5 * g).cos(), true),
        None if eta_max > 0.0 => (0.5 * eta_max.min(4.0).sqrt(), false),
        None => (f64::NAN, false),
    };
    let coefficients =
        BoundCoefficients::new(inputs, lambda_max_p, q_scale, thrust_min_n, thrust_max_n, c);
    let (e1, e2) = if c.is_finite() && c > 0.0 {
        (
            coefficients.epsilon_star_1(inputs),
            coefficients.epsilon_star_2(inputs),
        )
    } else {
        (0.0, 0.0)
    };
    let epsilon_star = if e1.is_finite() && e2.is_finite() {
        e1.min(e2).max(0.0)
    } else {
        0.0
    };
    Some(BoundResult {
        q_scale,
        p,
        lambda_min_p,
        lambda_max_p,
        k1_max,
        thrust_min_n,
        thrust_max_n,
        v_max,
        eta_max,
        c,
        c_from_stated_bound,
        coefficients,
        epsilon_star_1: e1,
        epsilon_star_2: e2,
        epsilon_star,
    })
}

/// Range of `k` searched by [`optimise_q_scale`] (`Q = k I`), dimensionless.
pub const Q_SCALE_RANGE: (f64, f64) = (1e-8, 1e4);

/// The scalar `Q = k I` maximising ε*: a log-spaced scan of [`Q_SCALE_RANGE`] (241 points)
/// refined by golden-section search on `ln k` around the best point (relative tolerance 1e-8
/// on `k`). `None` if the bound cannot be evaluated at any `k`.
#[must_use]
pub fn optimise_q_scale(inputs: &BoundInputs) -> Option<BoundResult> {
    let unit = UnitLyapunov::new(inputs.kx, inputs.k1)?;
    let (lo, hi) = (Q_SCALE_RANGE.0.ln(), Q_SCALE_RANGE.1.ln());
    let n = 240;
    let f = |x: f64| {
        bound_with_unit(inputs, &unit, x.exp()).map_or(f64::NEG_INFINITY, |r| r.epsilon_star)
    };
    let xs: Vec<f64> = (0..=n)
        .map(|i| lo + (hi - lo) * i as f64 / n as f64)
        .collect();
    let vals: Vec<f64> = xs.iter().map(|&x| f(x)).collect();
    let (best, _) = vals
        .iter()
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |(bi, bv), (i, &v)| {
            if v > bv { (i, v) } else { (bi, bv) }
        });
    if !vals[best].is_finite() {
        return None;
    }
    let mut a = xs[best.saturating_sub(1)];
    let mut b = xs[(best + 1).min(n)];
    let gr = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - gr * (b - a);
    let mut d = a + gr * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    while (b - a).abs() > 1e-8 {
        if fc >= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - gr * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + gr * (b - a);
            fd = f(d);
        }
    }
    let x = if fc >= fd { c } else { d };
    let refined = bound_with_unit(inputs, &unit, x.exp())?;
    if refined.epsilon_star >= vals[best] {
        Some(refined)
    } else {
        bound_with_unit(inputs, &unit, xs[best].exp())
    }
}

/// The initial state of a scenario, as the proof needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialState {
    /// Position error `ξ(0) = χ(0) − χ_d`, m, inertial (e3 down).
    pub position_error_m: Vector3<f64>,
    /// Velocity `v(0)`, m/s, inertial.
    pub velocity_mps: Vector3<f64>,
    /// Attitude `(φ, θ, ψ)(0)`, rad, ZYX.
    pub euler_zyx_rad: Vector3<f64>,
    /// Angular rate `Ω(0)`, rad/s, body.
    pub angular_rate_rps: Vector3<f64>,
    /// Desired yaw `ψ_d`, rad.
    pub yaw_d_rad: f64,
}

/// `V(0) = S(0) + L(0)` (51) with `q(0) = ξ(0)` (so `α(0) = 0`), `S = ½ Xᵀ P X` (24) for
/// `X = [ξ, v, α]`, and `L = l tr(I − R̃) + ½ ‖Ω̃‖²` (43) with `R̃ = R_dᵀ R` (31), `R_d` from
/// `N(0) = m (kx ξ(0)) + m g e3` (18), (11) and `ψ_d`, and `Ω̃ = ε Ω + l1 V(Pa(R̃))` (37).
/// Returns `(S(0), L(0))`.
#[must_use]
pub fn initial_lyapunov(
    inputs: &BoundInputs,
    epsilon: f64,
    p: &DMatrix<f64>,
    x0: &InitialState,
) -> (f64, f64) {
    let mut x = DVector::<f64>::zeros(9);
    x.fixed_rows_mut::<3>(0).copy_from(&x0.position_error_m);
    x.fixed_rows_mut::<3>(3).copy_from(&x0.velocity_mps);
    let s = 0.5 * (x.transpose() * p * &x)[(0, 0)];
    let e3 = Vector3::new(0.0, 0.0, 1.0);
    let n = x0.position_error_m * (inputs.mass_kg * inputs.kx)
        + e3 * (inputs.mass_kg * inputs.gravity_mps2);
    let rd = crate::position::desired_attitude(&n, x0.yaw_d_rad);
    let r = rotation_from_euler_zyx(x0.euler_zyx_rad.x, x0.euler_zyx_rad.y, x0.euler_zyx_rad.z);
    let rt: Matrix3<f64> = rd.transpose() * r;
    let omega_t = x0.angular_rate_rps * epsilon + vee(&pa(&rt)) * inputs.l1;
    let l = inputs.l * (3.0 - rt.trace()) + 0.5 * omega_t.norm_squared();
    (s, l)
}
