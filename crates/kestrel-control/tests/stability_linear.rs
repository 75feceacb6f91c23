//! Tests of `kestrel_control::stability::linear` (hover linearisation, continuous time).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use approx::assert_relative_eq;
use kestrel_control::stability::linear::*;
use kestrel_control::stability::{closed_loop_a, eigenvalues, is_hurwitz, spectral_abscissa};
use nalgebra::Complex;
use proptest::prelude::*;

const PAPER: HoverGains = HoverGains {
    kx: 0.1,
    k1: 0.41,
    l: 0.77,
    l1: 0.75,
    l2: 0.26,
    epsilon: 0.3,
    gravity_mps2: 9.81,
};

fn poly_at(c: &[f64], z: Complex<f64>) -> Complex<f64> {
    c.iter().fold(Complex::new(0.0, 0.0), |acc, &a| {
        acc * z + Complex::new(a, 0.0)
    })
}

#[test]
fn routh_hurwitz_on_known_polynomials() {
    assert!(routh_hurwitz(&[1.0, 3.0, 3.0, 1.0])); // (s + 1)³
    assert!(!routh_hurwitz(&[1.0, -1.0])); // s − 1
    assert!(!routh_hurwitz(&[1.0, 0.0, 1.0])); // s² + 1 (marginal)
    assert!(routh_hurwitz(&[1.0, 1.0, 2.0, 1.0])); // a1 a2 = 2 > a0 = 1
    assert!(!routh_hurwitz(&[1.0, 1.0, 1.0, 2.0])); // a1 a2 = 1 < a0 = 2
    assert!(routh_hurwitz(&[1.0, 2.0]));
    // (s + 1)(s + 2)(s² + s + 5)(s + 0.5)
    assert!(routh_hurwitz(&[1.0, 4.5, 12.0, 23.5, 26.5, 5.0]));
    assert!(!routh_hurwitz(&[]));
}

#[test]
fn with_attitude_tracking_the_first_nine_states_obey_a() {
    // Rows ξ, v, α of the hover matrix with θ replaced by θd(ξ, α) and the applied δT/m by the
    // commanded one give A of (21)–(22).
    let h = hover_matrix(&PAPER, None);
    let a = closed_loop_a(PAPER.kx, PAPER.k1);
    for j in 0..9 {
        let mut e = [0.0; 9];
        e[j] = 1.0;
        let xi = [e[0], e[1], e[2]];
        let alpha = [e[6], e[7], e[8]];
        let (theta_d, _) = PAPER.setpoint(xi, alpha);
        for i in 0..9 {
            let mut d = h[(i, j)];
            for (t, td) in theta_d.iter().enumerate() {
                d += h[(i, 9 + t)] * td;
            }
            assert_relative_eq!(d, a[(i, j)], epsilon = 1e-12);
        }
    }
}

#[test]
fn paper_gains_stable_for_all_epsilon_up_to_one() {
    let m = epsilon_margins(
        |e| is_hurwitz(&hover_matrix(&PAPER.with_epsilon(e), None)),
        0.3,
        1e-3,
        1.0,
        20,
        1e-4,
    )
    .unwrap();
    assert_eq!(m.upper, None);
    assert_eq!(m.lower, None);
}

#[test]
fn epsilon_limit_agrees_with_routh_hurwitz() {
    for (kx, k1) in [(0.1, 0.41), (0.5, 1.0), (1.0, 2.0), (2.0, 3.0)] {
        let g = HoverGains { kx, k1, ..PAPER }.with_epsilon(0.05);
        let by_eig = epsilon_margins(
            |e| is_hurwitz(&hover_matrix(&g.with_epsilon(e), None)),
            0.05,
            1e-3,
            100.0,
            20,
            1e-6,
        )
        .unwrap()
        .upper
        .unwrap();
        let by_routh = epsilon_margins(
            |e| routh_hurwitz(&horizontal_polynomial(&g.with_epsilon(e))),
            0.05,
            1e-3,
            100.0,
            20,
            1e-6,
        )
        .unwrap()
        .upper
        .unwrap();
        assert!(
            (by_eig - by_routh).abs() < 1e-5,
            "{kx} {k1}: {by_eig} vs {by_routh}"
        );
        // The critical mode crosses the imaginary axis there.
        let sa = |e| spectral_abscissa(&hover_matrix(&g.with_epsilon(e), None));
        assert!(sa(by_eig * 0.999) < 0.0 && sa(by_eig * 1.001) > 0.0);
    }
}

#[test]
fn slow_modes_tend_to_a_as_epsilon_vanishes() {
    // Singular perturbation: for ε → 0 the slowest modes are those of A (21)–(22).
    let sa_a = spectral_abscissa(&closed_loop_a(PAPER.kx, PAPER.k1));
    let err =
        |e: f64| (spectral_abscissa(&hover_matrix(&PAPER.with_epsilon(e), None)) - sa_a).abs();
    assert!(err(1e-3) < 1e-3, "{}", err(1e-3));
    assert!(err(1e-3) < err(1e-2) && err(1e-2) < err(1e-1));
}

#[test]
fn actuator_lag_tends_to_ideal() {
    let sa0 = spectral_abscissa(&hover_matrix(&PAPER, None));
    let sa_lag = |tau| spectral_abscissa(&hover_matrix(&PAPER, Some(tau)));
    assert!((sa_lag(1e-4) - sa0).abs() < 1e-3);
    // A very slow actuator destabilises the fast attitude loop.
    assert!(sa_lag(2.0) > 0.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Every eigenvalue of the hover matrix is a root of the horizontal quintic, the vertical
    /// cubic s³ + s² + (kx + k1) s + kx or the yaw quadratic s² + c1 s + c0.
    #[test]
    fn eigenvalues_are_roots_of_the_channel_polynomials(
        kx in 0.05..2.0f64, k1 in 0.05..2.0f64, l in 0.2..2.0f64,
        l1 in 0.2..2.0f64, l2 in 0.2..2.0f64, eps in 0.05..1.0f64,
    ) {
        let g = HoverGains { kx, k1, l, l1, l2, epsilon: eps, gravity_mps2: 9.81 };
        let h = hover_matrix(&g, None);
        let ev = eigenvalues(&h).unwrap();
        prop_assert_eq!(ev.len(), 15);
        let (c1, c0) = g.attitude_coefficients();
        let quintic = horizontal_polynomial(&g);
        let cubic = [1.0, 1.0, kx + k1, kx];
        let quad = [1.0, c1, c0];
        for z in ev {
            let scale = 1.0 + z.norm().powi(5) + c0 * 10.0;
            let r = [poly_at(&quintic, z).norm(), poly_at(&cubic, z).norm(), poly_at(&quad, z).norm()];
            let best = r.iter().copied().fold(f64::INFINITY, f64::min);
            prop_assert!(best < 1e-6 * scale, "{} residuals {:?}", z, r);
        }
        prop_assert_eq!(is_hurwitz(&h), routh_hurwitz(&quintic));
    }
}
