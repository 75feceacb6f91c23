//! The best certificate of Proposition 1 (Section 6) for a given initial state or box of initial
//! states, and a check of a certificate made independently of the optimiser.
//!
//! A *certificate* is a Lyapunov weight `Q = Qᵀ > 0` (9×9) and a thrust margin `εg` such that, with
//! `P` solving (23), the region conditions hold: `V(0) < V_max = K2 (g − εg/m)² / (2 (2K1)²)` (52)
//! and `η_max = 4 − V_max / l > 0` (53). Proposition 1 then proves exponential stability for every
//! `ε < ε* = min(ε*1, ε*2)` (65)–(71), with `T_min = εg`, `T_max = 2 m g − εg` (76) and `c` of (56)
//! (the proof's `√η_max / 2`, or a stated `cos(γ_max/2)`).
//!
//! [`search`] maximises ε* over `Q = Q3 ⊗ I3` (`Q3` a 3×3 SPD weight on the three 3-vector blocks
//! `ξ, v, α` of the state, the same on each axis, parametrised by its Cholesky factor) and, unless
//! fixed, over `εg`. Then `P = P3 ⊗ I3` with `½(A3ᵀ P3 + P3 A3) = −Q3`, so every quantity of the
//! bound is a 3×3 computation. Structure used by the search: for a fixed shape of `Q3`, scaling
//! `Q3 → k Q3` scales `P`, `a = λmin(Q)`, `λmax(P)`, `S(0)` and `V_max` by `k` while `L(0)` does
//! not change, so (52) is `k (V₁ − S₁) > L(0)` and (53) is `k V₁ < 4 l`: the feasible `k` form an
//! interval, searched by golden section on `ln k` (ε* is unimodal in `ln k`); the shape (5 numbers)
//! and `εg` are searched by seeded multi-start Nelder–Mead.
//!
//! [`evaluate`] computes a certificate for any 9×9 `Q` (one "bound evaluation"), and [`check`]
//! re-derives everything from `P` alone: `Q = −½(AᵀP + PA)` (23), `Σ(ε)` of (63)–(64) positive
//! definite by Cholesky at `0.999 ε*` and not at `1.001 ε*`, (52) and (53) evaluated from `P` and
//! the initial state (or the box's worst vertex).
//!
//! `V(0)` depends on `ε` through `Ω̃(0) = ε Ω(0) + l1 V(Pa(R̃(0)))` (37); the certificate covers
//! every `ε ∈ (0, ε*)`, so `L(0)` is taken as its largest value over that interval (a convex
//! quadratic in `ε`: the larger of its values at 0 and at ε*).
//!
//! Analysis code (not hot path): allocates.

use nalgebra::{Cholesky, DMatrix, DVector, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::stability::bound::{
    BoundCoefficients, BoundInputs, InitialState, initial_lyapunov, solve_lyapunov,
};
use crate::stability::closed_loop_a;

/// A box of initial states, centred on hover (`ξ = 0`, `v = 0`, `R̃ = I`, `Ω = 0`), with
/// `q(0) = ξ(0)` (`α(0) = 0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialBox {
    /// Half-widths of `ξ(0)` per inertial axis, m (each ≥ 0).
    pub position_error_m: Vector3<f64>,
    /// Half-widths of `v(0)` per inertial axis, m/s (each ≥ 0).
    pub velocity_mps: Vector3<f64>,
    /// Largest rotation angle of `R̃(0) = R_d(0)ᵀ R(0)` (31), rad in `[0, π)`.
    pub attitude_error_rad: f64,
    /// Largest `‖Ω(0)‖`, rad/s, body.
    pub angular_rate_rps: f64,
}

/// The initial states a certificate must cover.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Region {
    /// One initial state (the scenario's).
    State(InitialState),
    /// Every state of a box.
    Box(InitialBox),
}

/// `(S(0), L(0))` for a region: the state's values, or the box's largest (`S` at the worst of the
/// 64 vertices in `(ξ, v)`, `L ≤ 2 l (1 − cos γ) + ½ (ε ω + l1 sin γ)²`, `γ` capped at 90° in the
/// sine), with `L` the largest over `ε' ∈ [0, ε]`.
#[must_use]
pub fn region_lyapunov(
    inputs: &BoundInputs,
    epsilon: f64,
    p: &DMatrix<f64>,
    region: &Region,
) -> (f64, f64) {
    match region {
        Region::State(x0) => {
            let (s, l_eps) = initial_lyapunov(inputs, epsilon, p, x0);
            let (_, l_zero) = initial_lyapunov(inputs, 0.0, p, x0);
            (s, l_eps.max(l_zero))
        }
        Region::Box(b) => {
            let mut s_max: f64 = 0.0;
            for corner in 0..64u32 {
                let mut x = DVector::<f64>::zeros(9);
                for i in 0..3 {
                    let sx = if corner & (1 << i) != 0 { -1.0 } else { 1.0 };
                    let sv = if corner & (1 << (i + 3)) != 0 {
                        -1.0
                    } else {
                        1.0
                    };
                    x[i] = sx * b.position_error_m[i];
                    x[3 + i] = sv * b.velocity_mps[i];
                }
                s_max = s_max.max(0.5 * (x.transpose() * p * &x)[(0, 0)]);
            }
            (s_max, box_l0(inputs, epsilon, b))
        }
    }
}

/// Upper bound of `L(0)` (43) over a box at `ε` (see [`region_lyapunov`]).
fn box_l0(inputs: &BoundInputs, epsilon: f64, b: &InitialBox) -> f64 {
    let g = b.attitude_error_rad;
    let sin_g = g.min(std::f64::consts::FRAC_PI_2).sin();
    2.0 * inputs.l * (1.0 - g.cos())
        + 0.5 * (epsilon * b.angular_rate_rps + inputs.l1 * sin_g).powi(2)
}

/// A certificate (a weight `Q`, a margin `εg`) and everything Proposition 1 derives from it.
#[derive(Debug, Clone, PartialEq)]
pub struct Certificate {
    /// `Q` (9×9, state `[ξ, v, α]`).
    pub q: DMatrix<f64>,
    /// `Q3` when `Q = Q3 ⊗ I3` (block weight on `ξ, v, α`).
    pub q3: Option<Matrix3<f64>>,
    /// `P` solving (23) for `Q`.
    pub p: DMatrix<f64>,
    /// `εg`, N (`0 < εg < m g`).
    pub thrust_margin_n: f64,
    /// `T_min = εg`, N (76).
    pub thrust_min_n: f64,
    /// `T_max = 2 m g − εg`, N (76).
    pub thrust_max_n: f64,
    /// `a = λmin(Q)` (60).
    pub lambda_min_q: f64,
    /// `λmin(P) = K2` (73).
    pub lambda_min_p: f64,
    /// `λmax(P)`.
    pub lambda_max_p: f64,
    /// `V_max` of (52).
    pub v_max: f64,
    /// `η_max = 4 − V_max / l`; (53) holds iff > 0.
    pub eta_max: f64,
    /// `c` of (56) (NaN when the proof's `c` is undefined).
    pub c: f64,
    /// `c` from the stated attitude-error bound rather than the proof's `√η_max / 2`.
    pub c_from_stated_bound: bool,
    /// Coefficients (57)–(61).
    pub coefficients: BoundCoefficients,
    /// `ε*1` (65).
    pub epsilon_star_1: f64,
    /// `ε*2` (70).
    pub epsilon_star_2: f64,
    /// `ε* = min(ε*1, ε*2)` (71), 0 when `c` is undefined.
    pub epsilon_star: f64,
    /// `S(0)` (24) (box: at the worst vertex).
    pub s0: f64,
    /// `L(0)` (43), largest over `ε ∈ [0, ε*]` (box: upper bound).
    pub l0: f64,
    /// `V(0) = S(0) + L(0)` (51).
    pub v0: f64,
    /// `V(0) < V_max` (52).
    pub condition_52: bool,
    /// `η_max > 0` (53).
    pub condition_53: bool,
}

impl Certificate {
    /// `true` when (52) and (53) hold and `ε* > 0`: Proposition 1 applies to the region.
    #[must_use]
    pub fn holds(&self) -> bool {
        self.condition_52 && self.condition_53 && self.epsilon_star > 0.0
    }
}

/// The part of the bound that depends on `Q` only through `λmin(Q)`, `λmin(P)`, `λmax(P)`.
#[derive(Debug, Clone, Copy)]
struct Core {
    v_max: f64,
    eta_max: f64,
    c: f64,
    coefficients: BoundCoefficients,
    e1: f64,
    e2: f64,
    e: f64,
}

fn core(inputs: &BoundInputs, a: f64, lmin_p: f64, lmax_p: f64) -> Core {
    let mg = inputs.mass_kg * inputs.gravity_mps2;
    let eg = inputs.thrust_margin_n;
    let g_eff = inputs.gravity_mps2 - eg / inputs.mass_kg;
    let k1_max = inputs.kx.max(inputs.k1);
    let v_max = lmin_p * g_eff * g_eff / (2.0 * (2.0 * k1_max).powi(2));
    let eta_max = 4.0 - v_max / inputs.l;
    let c = match inputs.max_attitude_error_rad {
        Some(g) => (0.5 * g).cos(),
        None if eta_max > 0.0 => 0.5 * eta_max.min(4.0).sqrt(),
        None => f64::NAN,
    };
    let coefficients = BoundCoefficients::new(inputs, lmax_p, a, eg, 2.0 * mg - eg, c);
    let (e1, e2) = if c.is_finite() && c > 0.0 && a > 0.0 {
        (
            coefficients.epsilon_star_1(inputs),
            coefficients.epsilon_star_2(inputs),
        )
    } else {
        (0.0, 0.0)
    };
    let e = if e1.is_finite() && e2.is_finite() {
        e1.min(e2).max(0.0)
    } else {
        0.0
    };
    Core {
        v_max,
        eta_max,
        c,
        coefficients,
        e1,
        e2,
        e,
    }
}

fn inputs_valid(inputs: &BoundInputs) -> bool {
    let mg = inputs.mass_kg * inputs.gravity_mps2;
    let eg = inputs.thrust_margin_n;
    eg.is_finite() && eg > 0.0 && eg < mg && inputs.kx > 0.0 && inputs.k1 > 0.0
}

/// One bound evaluation: the certificate of a 9×9 weight `Q` (symmetric positive definite) at the
/// inputs' `εg`, for a region. Solves (23) (Kronecker form, 81 unknowns). `None` if the inputs are
/// outside the proof's domain, `Q` is not symmetric positive definite or (23) cannot be solved.
#[must_use]
pub fn evaluate(inputs: &BoundInputs, q: &DMatrix<f64>, region: &Region) -> Option<Certificate> {
    if !inputs_valid(inputs) || q.shape() != (9, 9) {
        return None;
    }
    let qs = (q + q.transpose()) * 0.5;
    Cholesky::new(qs.clone())?;
    let a9 = DMatrix::from_column_slice(9, 9, closed_loop_a(inputs.kx, inputs.k1).as_slice());
    let p = solve_lyapunov(&a9, &qs)?;
    let lq = SymmetricEigen::new(qs.clone()).eigenvalues;
    let lp = SymmetricEigen::new(p.clone()).eigenvalues;
    let a = lq.min();
    let (lmin_p, lmax_p) = (lp.min(), lp.max());
    if lmin_p <= 0.0 {
        return None;
    }
    Some(assemble(inputs, qs, None, p, a, lmin_p, lmax_p, region))
}

#[allow(clippy::too_many_arguments)]
fn assemble(
    inputs: &BoundInputs,
    q: DMatrix<f64>,
    q3: Option<Matrix3<f64>>,
    p: DMatrix<f64>,
    a: f64,
    lmin_p: f64,
    lmax_p: f64,
    region: &Region,
) -> Certificate {
    let k = core(inputs, a, lmin_p, lmax_p);
    let (s0, l0) = region_lyapunov(inputs, k.e, &p, region);
    let v0 = s0 + l0;
    let mg = inputs.mass_kg * inputs.gravity_mps2;
    Certificate {
        q,
        q3,
        p,
        thrust_margin_n: inputs.thrust_margin_n,
        thrust_min_n: inputs.thrust_margin_n,
        thrust_max_n: 2.0 * mg - inputs.thrust_margin_n,
        lambda_min_q: a,
        lambda_min_p: lmin_p,
        lambda_max_p: lmax_p,
        v_max: k.v_max,
        eta_max: k.eta_max,
        c: k.c,
        c_from_stated_bound: inputs.max_attitude_error_rad.is_some(),
        coefficients: k.coefficients,
        epsilon_star_1: k.e1,
        epsilon_star_2: k.e2,
        epsilon_star: k.e,
        s0,
        l0,
        v0,
        condition_52: v0 < k.v_max,
        condition_53: k.eta_max > 0.0,
    }
}

/// `A3` of one axis of (21)–(22) (state `[ξ_i, v_i, α_i]`).
fn a3(kx: f64, k1: f64) -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, -kx, 0.0, -k1, 0.0, 1.0, -1.0)
}

/// `P3` solving `½(A3ᵀ P3 + P3 A3) = −Q3` (23) for one axis (9 unknowns, LU).
#[must_use]
pub fn solve_lyapunov3(kx: f64, k1: f64, q3: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let at = a3(kx, k1).transpose();
    let eye = Matrix3::<f64>::identity();
    let k: SMatrix<f64, 9, 9> = eye.kronecker(&at) + at.kronecker(&eye);
    let rhs = SVector::<f64, 9>::from_iterator(q3.iter().map(|v| -2.0 * v));
    let sol = k.lu().solve(&rhs)?;
    let p = Matrix3::from_column_slice(sol.as_slice());
    let p = (p + p.transpose()) * 0.5;
    p.iter().all(|v| v.is_finite()).then_some(p)
}

/// `Q3 ⊗ I3` in the state order `[ξ, v, α]` (each a 3-vector).
#[must_use]
pub fn block_kron(m3: &Matrix3<f64>) -> DMatrix<f64> {
    DMatrix::from_fn(9, 9, |r, c| {
        if r % 3 == c % 3 {
            m3[(r / 3, c / 3)]
        } else {
            0.0
        }
    })
}

/// The certificate of `Q = Q3 ⊗ I3` (3×3 computations; the same numbers as [`evaluate`] of
/// [`block_kron`]`(Q3)`, up to rounding). `None` as for [`evaluate`].
#[must_use]
pub fn evaluate_q3(
    inputs: &BoundInputs,
    q3: &Matrix3<f64>,
    region: &Region,
) -> Option<Certificate> {
    if !inputs_valid(inputs) {
        return None;
    }
    let q3 = (q3 + q3.transpose()) * 0.5;
    Cholesky::new(q3)?;
    let p3 = solve_lyapunov3(inputs.kx, inputs.k1, &q3)?;
    let lq = SymmetricEigen::new(q3).eigenvalues;
    let lp = SymmetricEigen::new(p3).eigenvalues;
    if lp.min() <= 0.0 {
        return None;
    }
    Some(assemble(
        inputs,
        block_kron(&q3),
        Some(q3),
        block_kron(&p3),
        lq.min(),
        lp.min(),
        lp.max(),
        region,
    ))
}

/// Whether the search may change `εg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThrustMargin {
    /// Keep the inputs' `εg`.
    Fixed,
    /// Search `εg` over `(0, m g)` (`[0.1 %, 99.9 %]` of `m g`).
    Free,
}

/// Options of [`search`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchOptions {
    /// Seed of the random starting points.
    pub seed: u64,
    /// Number of Nelder–Mead starts (the first is `Q3 = I`).
    pub starts: usize,
    /// Nelder–Mead iterations per start.
    pub iterations: usize,
    /// Search `εg` or not.
    pub thrust_margin: ThrustMargin,
}

impl Default for SearchOptions {
    fn default() -> Self {
        Self {
            seed: 1,
            starts: 24,
            iterations: 600,
            thrust_margin: ThrustMargin::Free,
        }
    }
}

/// Result of [`search`].
#[derive(Debug, Clone, PartialEq)]
pub struct SearchOutcome {
    /// The best certificate found (its region conditions hold), if any.
    pub certificate: Option<Certificate>,
    /// Smallest feasibility ratio `r = S₁/V₁ + L(0)/(4 l)` met (per unit scale of `Q3`; a
    /// certificate of that shape exists iff `r < 1`). Explains a failure.
    pub best_ratio: f64,
    /// Objective evaluations made.
    pub evaluations: usize,
}

/// Per-unit quantities of one shape `Q3` (scale `k = 1`) at one `εg`.
struct Shape {
    a1: f64,
    lmin1: f64,
    lmax1: f64,
    s1: f64,
}

fn shape(inputs: &BoundInputs, q3: &Matrix3<f64>, region: &Region) -> Option<Shape> {
    let p3 = solve_lyapunov3(inputs.kx, inputs.k1, q3)?;
    let lq = SymmetricEigen::new(*q3).eigenvalues;
    let lp = SymmetricEigen::new(p3).eigenvalues;
    let (a1, lmin1, lmax1) = (lq.min(), lp.min(), lp.max());
    if !(a1 > 0.0 && lmin1 > 0.0) {
        return None;
    }
    let s1 = match region {
        Region::State(x0) => {
            let mut s = 0.0;
            for i in 0..3 {
                let x = Vector3::new(x0.position_error_m[i], x0.velocity_mps[i], 0.0);
                s += 0.5 * (x.transpose() * p3 * x)[(0, 0)];
            }
            s
        }
        Region::Box(b) => (0..3)
            .map(|i| {
                let (bx, bv) = (b.position_error_m[i], b.velocity_mps[i]);
                0.5 * (p3[(0, 0)] * bx * bx
                    + p3[(1, 1)] * bv * bv
                    + 2.0 * p3[(0, 1)].abs() * bx * bv)
            })
            .sum(),
    };
    Some(Shape {
        a1,
        lmin1,
        lmax1,
        s1,
    })
}

/// Relative margin kept from the boundaries of the feasible scale interval.
const K_MARGIN: f64 = 1e-5;

/// For one shape: the scale `k` maximising ε* subject to (52)–(53) with `L(0) = l0`, and that ε*.
/// `Err(r)` with the feasibility ratio when no scale is feasible.
fn best_scale(inputs: &BoundInputs, sh: &Shape, l0: f64) -> Result<(f64, f64), f64> {
    let g_eff = inputs.gravity_mps2 - inputs.thrust_margin_n / inputs.mass_kg;
    let v1 = sh.lmin1 * g_eff * g_eff / (2.0 * (2.0 * inputs.kx.max(inputs.k1)).powi(2));
    let r = sh.s1 / v1 + l0 / (4.0 * inputs.l);
    if r.is_nan() || r >= 1.0 {
        return Err(if r.is_finite() { r } else { f64::MAX });
    }
    let k_hi = 4.0 * inputs.l / v1 * (1.0 - K_MARGIN);
    let k_lo = if l0 > 0.0 {
        l0 / (v1 - sh.s1) * (1.0 + K_MARGIN)
    } else {
        k_hi * 1e-12
    };
    if k_lo.is_nan() || k_hi.is_nan() || k_lo >= k_hi {
        return Err(r);
    }
    let f = |lk: f64| {
        let k = lk.exp();
        core(inputs, k * sh.a1, k * sh.lmin1, k * sh.lmax1).e
    };
    let (mut lo, mut hi) = (k_lo.ln(), k_hi.ln());
    let gr = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = hi - gr * (hi - lo);
    let mut d = lo + gr * (hi - lo);
    let (mut fc, mut fd) = (f(c), f(d));
    while hi - lo > 1e-9 {
        if fc >= fd {
            hi = d;
            d = c;
            fd = fc;
            c = hi - gr * (hi - lo);
            fc = f(c);
        } else {
            lo = c;
            c = d;
            fc = fd;
            d = lo + gr * (hi - lo);
            fd = f(d);
        }
    }
    // The ends of the interval are candidates too (ε* is often best on the (52) boundary).
    let cands = [
        (k_lo.ln(), f(k_lo.ln())),
        (c, fc),
        (d, fd),
        (k_hi.ln(), f(k_hi.ln())),
    ];
    let (lk, e) =
        cands.iter().copied().fold(
            (0.0, f64::NEG_INFINITY),
            |b, x| if x.1 > b.1 { x } else { b },
        );
    Ok((lk.exp(), e))
}

/// `L(0)` at `ε` for a region (independent of `Q`).
fn region_l0(inputs: &BoundInputs, epsilon: f64, region: &Region) -> f64 {
    match region {
        Region::State(x0) => {
            let z = DMatrix::<f64>::zeros(9, 9);
            let (_, a) = initial_lyapunov(inputs, epsilon, &z, x0);
            let (_, b) = initial_lyapunov(inputs, 0.0, &z, x0);
            a.max(b)
        }
        Region::Box(b) => box_l0(inputs, epsilon, b),
    }
}

/// `true` when `L(0)` depends on `ε` (a non-zero initial angular rate).
fn region_depends_on_epsilon(region: &Region) -> bool {
    match region {
        Region::State(x0) => x0.angular_rate_rps.norm() > 0.0,
        Region::Box(b) => b.angular_rate_rps > 0.0,
    }
}

/// Lower-triangular factor of `Q3` from 5 shape parameters (`L00 = 1`, log-diagonal).
fn q3_of(theta: &[f64]) -> Matrix3<f64> {
    let l = Matrix3::new(
        1.0,
        0.0,
        0.0,
        theta[0],
        theta[1].exp(),
        0.0,
        theta[2],
        theta[3],
        theta[4].exp(),
    );
    l * l.transpose()
}

const EG_FRACTION_RANGE: (f64, f64) = (1e-3, 0.999);

fn eg_of(inputs: &BoundInputs, t: f64) -> f64 {
    let mg = inputs.mass_kg * inputs.gravity_mps2;
    let s = 1.0 / (1.0 + (-t).exp());
    mg * (EG_FRACTION_RANGE.0 + (EG_FRACTION_RANGE.1 - EG_FRACTION_RANGE.0) * s)
}

/// Score of one point of the search (higher is better): `ln ε*` when feasible, else below every
/// feasible score, decreasing with the feasibility ratio. Also returns `(Q3 scaled, εg)`.
fn score(
    inputs: &BoundInputs,
    region: &Region,
    l0_zero: f64,
    x: &[f64],
    free_eg: bool,
) -> (f64, f64, Option<(Matrix3<f64>, f64)>) {
    let mut inp = *inputs;
    if free_eg {
        inp.thrust_margin_n = eg_of(inputs, x[5]);
    }
    let q3 = q3_of(&x[..5]);
    let Some(sh) = shape(&inp, &q3, region) else {
        return (-1e6, f64::MAX, None);
    };
    // L(0) at ε = 0, then once more at the ε* found (L grows with ε when Ω(0) ≠ 0, which only
    // tightens (52); the final certificate is re-evaluated in full).
    let mut l0 = l0_zero;
    let mut out = None;
    let mut ratio = f64::MAX;
    let rounds = if region_depends_on_epsilon(region) {
        2
    } else {
        1
    };
    for _ in 0..rounds {
        match best_scale(&inp, &sh, l0) {
            Ok((k, e)) if e > 0.0 => {
                out = Some((q3 * k, inp.thrust_margin_n, e));
                l0 = region_l0(&inp, e, region);
            }
            Ok(_) => return (-1e3 - 1.0, 1.0, None),
            Err(r) => {
                ratio = r;
                out = None;
                break;
            }
        }
    }
    match out {
        Some((q, eg, e)) => (e.ln(), 0.0, Some((q, eg))),
        None => (-1e3 - ratio.min(1e3), ratio, None),
    }
}

/// Nelder–Mead maximisation of `f` from `x0` (initial simplex step `step`), `iters` iterations.
fn nelder_mead(
    f: &mut dyn FnMut(&[f64]) -> f64,
    x0: &[f64],
    step: f64,
    iters: usize,
) -> (Vec<f64>, f64) {
    let n = x0.len();
    let mut simplex: Vec<(Vec<f64>, f64)> = (0..=n)
        .map(|i| {
            let mut x = x0.to_vec();
            if i > 0 {
                x[i - 1] += step;
            }
            let v = f(&x);
            (x, v)
        })
        .collect();
    for _ in 0..iters {
        simplex.sort_by(|a, b| b.1.total_cmp(&a.1));
        let best = simplex[0].1;
        let worst = simplex[n].1;
        if (best - worst).abs() < 1e-12 * (1.0 + best.abs()) {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|j| simplex[..n].iter().map(|p| p.0[j]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64, w: &[f64]| -> Vec<f64> {
            (0..n)
                .map(|j| centroid[j] + t * (w[j] - centroid[j]))
                .collect()
        };
        let wx = simplex[n].0.clone();
        let xr = along(-1.0, &wx);
        let fr = f(&xr);
        if fr > best {
            let xe = along(-2.0, &wx);
            let fe = f(&xe);
            simplex[n] = if fe > fr { (xe, fe) } else { (xr, fr) };
        } else if fr > simplex[n - 1].1 {
            simplex[n] = (xr, fr);
        } else {
            let xc = if fr > worst {
                along(-0.5, &wx)
            } else {
                along(0.5, &wx)
            };
            let fc = f(&xc);
            if fc > worst.max(fr) {
                simplex[n] = (xc, fc);
            } else {
                let x_best = simplex[0].0.clone();
                for p in simplex.iter_mut().skip(1) {
                    let x: Vec<f64> = (0..n)
                        .map(|j| x_best[j] + 0.5 * (p.0[j] - x_best[j]))
                        .collect();
                    let v = f(&x);
                    *p = (x, v);
                }
            }
        }
    }
    simplex.sort_by(|a, b| b.1.total_cmp(&a.1));
    simplex.swap_remove(0)
}

/// Searches the certificate with the largest ε* for a region: `Q = Q3 ⊗ I3` (Cholesky-factor
/// parametrisation) and, with [`ThrustMargin::Free`], `εg`. Deterministic for given options;
/// `progress(done, total)` is called after each start. The returned certificate is evaluated in
/// full with [`evaluate_q3`] and holds (52)–(53); `None` when no start found a feasible point.
///
/// The starts are independent: [`SearchPlan`] runs them one by one (as here) or side by side,
/// with the same outcome.
pub fn search(
    inputs: &BoundInputs,
    region: &Region,
    opts: &SearchOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> SearchOutcome {
    let plan = SearchPlan::new(inputs, region, opts);
    let n = plan.starts();
    let results: Vec<StartResult> = (0..n)
        .map(|i| {
            let r = plan.run_start(inputs, region, i);
            progress(i + 1, n);
            r
        })
        .collect();
    plan.finish(inputs, region, &results)
}

/// The multi-start search of [`search`], split so that a caller may run the starts in any order
/// or in parallel: the starting points are drawn up front from the seed, each start depends only
/// on its own point, and [`SearchPlan::finish`] combines the results in start order.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchPlan {
    points: Vec<Vec<f64>>,
    free_eg: bool,
    l0_zero: f64,
    iterations: usize,
}

/// What one start of a [`SearchPlan`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct StartResult {
    /// End point of the start (Cholesky parameters, then `εg`'s logit if searched).
    x: Vec<f64>,
    /// Objective there.
    value: f64,
    /// Smallest feasibility ratio met during the start.
    best_ratio: f64,
    /// Objective evaluations made.
    evaluations: usize,
}

impl SearchPlan {
    /// The starting points of `opts` (the first: `Q3 = I` and the inputs' `εg`).
    pub fn new(inputs: &BoundInputs, region: &Region, opts: &SearchOptions) -> Self {
        let free_eg = opts.thrust_margin == ThrustMargin::Free;
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        // The configured εg as the starting point of the margin (logit of its fraction of m g).
        let mg = inputs.mass_kg * inputs.gravity_mps2;
        let frac = ((inputs.thrust_margin_n / mg - EG_FRACTION_RANGE.0)
            / (EG_FRACTION_RANGE.1 - EG_FRACTION_RANGE.0))
            .clamp(1e-6, 1.0 - 1e-6);
        let t0 = (frac / (1.0 - frac)).ln();
        let points = (0..opts.starts.max(1))
            .map(|s| {
                let mut x0: Vec<f64> = if s == 0 {
                    vec![0.0; 5]
                } else {
                    (0..5).map(|_| rng.random_range(-4.0..4.0)).collect()
                };
                if free_eg {
                    x0.push(if s == 0 {
                        t0
                    } else {
                        t0 + rng.random_range(-2.0..2.0)
                    });
                }
                x0
            })
            .collect();
        Self {
            points,
            free_eg,
            l0_zero: region_l0(inputs, 0.0, region),
            iterations: opts.iterations,
        }
    }

    /// Number of starts.
    pub fn starts(&self) -> usize {
        self.points.len()
    }

    /// Run start `i` (< [`SearchPlan::starts`]): Nelder–Mead from its point, then once more
    /// from the end point with a small simplex (Nelder–Mead can stall).
    pub fn run_start(&self, inputs: &BoundInputs, region: &Region, i: usize) -> StartResult {
        let mut evaluations = 0usize;
        let mut best_ratio = f64::MAX;
        let mut f = |x: &[f64]| {
            evaluations += 1;
            let (v, r, _) = score(inputs, region, self.l0_zero, x, self.free_eg);
            if r < best_ratio {
                best_ratio = r;
            }
            v
        };
        let x0 = self.points.get(i).map_or(&[][..], Vec::as_slice);
        let (x, v) = nelder_mead(&mut f, x0, 1.0, self.iterations);
        let (x, v2) = nelder_mead(&mut f, &x, 0.1, self.iterations / 2);
        StartResult {
            x,
            value: v.max(v2),
            best_ratio,
            evaluations,
        }
    }

    /// Combine the results of every start, in start order (the first of equal values wins).
    pub fn finish(
        &self,
        inputs: &BoundInputs,
        region: &Region,
        results: &[StartResult],
    ) -> SearchOutcome {
        let mut best: Option<&StartResult> = None;
        for r in results {
            if best.is_none_or(|b| r.value > b.value) {
                best = Some(r);
            }
        }
        let mut best_ratio = results
            .iter()
            .map(|r| r.best_ratio)
            .fold(f64::MAX, f64::min);
        let certificate = best.and_then(|b| {
            let (_, _, found) = score(inputs, region, self.l0_zero, &b.x, self.free_eg);
            let (q3, eg) = found?;
            let inp = BoundInputs {
                thrust_margin_n: eg,
                ..*inputs
            };
            evaluate_q3(&inp, &q3, region).filter(Certificate::holds)
        });
        if certificate.is_some() {
            best_ratio = best_ratio.min(0.0);
        }
        SearchOutcome {
            certificate,
            best_ratio,
            evaluations: results.iter().map(|r| r.evaluations).sum(),
        }
    }
}

/// The result of [`check`]: each test made from `P` and the region alone.
#[derive(Debug, Clone, PartialEq)]
pub struct IndependentCheck {
    /// `‖−½(AᵀP + PA) − Q‖ / ‖Q‖` (Frobenius): `P` solves (23) for the certificate's `Q`.
    pub lyapunov_residual: f64,
    /// `P` positive definite (Cholesky).
    pub p_positive_definite: bool,
    /// `Q` recomputed from `P` positive definite (Cholesky).
    pub q_positive_definite: bool,
    /// `ε*` recomputed from `P` (closed forms (65), (70)).
    pub epsilon_star: f64,
    /// `Σ(0.999 ε*)` of (63)–(64) positive definite (Cholesky), with the claimed ε*.
    pub sigma_pd_below: bool,
    /// `Σ(1.001 ε*)` positive definite (must be false: ε* is where Σ stops being definite).
    pub sigma_pd_above: bool,
    /// `V(0)` evaluated from `P` and the region.
    pub v0: f64,
    /// `V_max` evaluated from `λmin(P)`.
    pub v_max: f64,
    /// `η_max = 4 − V_max / l`.
    pub eta_max: f64,
    /// (52) `V(0) < V_max`.
    pub condition_52: bool,
    /// (53) `η_max > 0`.
    pub condition_53: bool,
    /// What failed, in words (empty when passed).
    pub failures: Vec<String>,
}

impl IndependentCheck {
    /// Every test passed.
    #[must_use]
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

/// Relative tolerance of the (23) residual in [`check`].
pub const CHECK_LYAPUNOV_TOL: f64 = 1e-8;

/// Checks a certificate `(Q, P, εg, ε*)` from `P` itself, not from the optimiser's numbers:
/// recomputes `Q = −½(AᵀP + PA)` and compares it with the claimed `Q`, tests `P`, `Q` by Cholesky,
/// recomputes `λmin(Q)`, `λmin(P)`, `λmax(P)`, `V_max`, `η_max`, `c` and the coefficients (57)–(61),
/// tests `Σ(ε)` (64) by Cholesky at `0.999 ε*` (must be definite) and `1.001 ε*` (must not be),
/// and evaluates (52) with `V(0)` from `P` and the region, and (53).
#[must_use]
pub fn check(
    inputs: &BoundInputs,
    q_claimed: &DMatrix<f64>,
    p: &DMatrix<f64>,
    epsilon_star_claimed: f64,
    region: &Region,
) -> IndependentCheck {
    let mut failures = Vec::new();
    let a9 = DMatrix::from_column_slice(9, 9, closed_loop_a(inputs.kx, inputs.k1).as_slice());
    let ps = (p + p.transpose()) * 0.5;
    let q = (a9.transpose() * &ps + &ps * &a9) * -0.5;
    let lyapunov_residual = (&q - q_claimed).norm() / q_claimed.norm().max(f64::MIN_POSITIVE);
    if lyapunov_residual.is_nan() || lyapunov_residual > CHECK_LYAPUNOV_TOL {
        failures.push(format!(
            "P does not solve (23) for the certificate's Q (relative residual {lyapunov_residual:.3e})"
        ));
    }
    let p_positive_definite = Cholesky::new(ps.clone()).is_some();
    let q_positive_definite = Cholesky::new(q.clone()).is_some();
    if !p_positive_definite {
        failures.push("P is not positive definite".to_string());
    }
    if !q_positive_definite {
        failures.push("Q = -1/2 (A^T P + P A) is not positive definite".to_string());
    }
    let lq = SymmetricEigen::new(q).eigenvalues;
    let lp = SymmetricEigen::new(ps.clone()).eigenvalues;
    let k = core(inputs, lq.min(), lp.min(), lp.max());
    let sigma_pd = |e: f64| {
        e > 0.0
            && k.coefficients
                .s_matrix(inputs.l, inputs.l1, inputs.l2, e)
                .cholesky()
                .is_some()
    };
    let e = epsilon_star_claimed;
    let sigma_pd_below = sigma_pd(0.999 * e);
    let sigma_pd_above = sigma_pd(1.001 * e);
    if !sigma_pd_below {
        failures.push(format!(
            "Sigma(eps) of (64) is not positive definite at 0.999 eps* = {:.6e}",
            0.999 * e
        ));
    }
    if sigma_pd_above {
        failures.push(format!(
            "Sigma(eps) of (64) is still positive definite at 1.001 eps* = {:.6e}: eps* is not the bound of this P",
            1.001 * e
        ));
    }
    let (s0, l0) = region_lyapunov(inputs, e, &ps, region);
    let v0 = s0 + l0;
    let condition_52 = v0 < k.v_max;
    let condition_53 = k.eta_max > 0.0;
    if !condition_52 {
        failures.push(format!(
            "(52) fails: V(0) = {v0:.6} >= V_max = {:.6}",
            k.v_max
        ));
    }
    if !condition_53 {
        failures.push(format!("(53) fails: eta_max = {:.6} <= 0", k.eta_max));
    }
    IndependentCheck {
        lyapunov_residual,
        p_positive_definite,
        q_positive_definite,
        epsilon_star: k.e,
        sigma_pd_below,
        sigma_pd_above,
        v0,
        v_max: k.v_max,
        eta_max: k.eta_max,
        condition_52,
        condition_53,
        failures,
    }
}
