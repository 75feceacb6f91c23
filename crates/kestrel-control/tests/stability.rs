//! Tests of `kestrel_control::stability`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use approx::assert_relative_eq;
use kestrel_control::stability::*;
use nalgebra::{Complex, DMatrix, Matrix2, Vector3};
use proptest::prelude::*;

proptest! {
    /// A of (21)–(22) is Hurwitz for every kx, k1 > 0, and each eigenvalue is a root of the
    /// per-axis characteristic polynomial s³ + s² + (kx + k1) s + kx.
    #[test]
    fn hurwitz_for_positive_gains(kx in 1e-3..20.0f64, k1 in 1e-3..20.0f64) {
        let a = closed_loop_a(kx, k1);
        prop_assert!(is_hurwitz(&a));
        let ev = eigenvalues(&a).unwrap();
        prop_assert_eq!(ev.len(), 9);
        for z in ev {
            let p = z * z * z + z * z + z * (kx + k1) + Complex::new(kx, 0.0);
            prop_assert!(p.norm() < 1e-6 * (1.0 + kx + k1), "p({z}) = {p}");
        }
    }

    /// With k1 <= 0 (kx > 0) the loop is unstable (Routh: needs k1 > 0).
    #[test]
    fn not_hurwitz_for_negative_k1(kx in 0.01..5.0f64, k1 in -5.0..-0.01f64) {
        prop_assert!(!is_hurwitz(&closed_loop_a(kx, k1)));
        prop_assert!(spectral_abscissa(&closed_loop_a(kx, k1)) > 0.0);
    }

    #[test]
    fn not_hurwitz_for_negative_kx(kx in -5.0..-0.01f64, k1 in 0.01..5.0f64) {
        prop_assert!(!is_hurwitz(&closed_loop_a(kx, k1)));
    }
}

#[test]
fn structure_of_a() {
    let a = closed_loop_a(0.1, 0.41);
    // ξ̇ = v
    assert_eq!(a.fixed_view::<3, 3>(0, 3).diagonal(), Vector3::repeat(1.0));
    // v̇ = −kx ξ − k1 α
    assert_eq!(a[(4, 1)], -0.1);
    assert_eq!(a[(5, 8)], -0.41);
    // α̇ = v − α
    assert_eq!(a[(6, 3)], 1.0);
    assert_eq!(a[(8, 8)], -1.0);
    assert_eq!(a.iter().filter(|x| **x != 0.0).count(), 15);
}

#[test]
fn paper_gains_and_boundary() {
    assert!(is_hurwitz(&closed_loop_a(0.1, 0.41)));
    // kx = 0: a zero eigenvalue
    assert!(spectral_abscissa(&closed_loop_a(0.0, 0.41)).abs() < 1e-9);
}

#[test]
fn dynamic_and_degenerate_inputs() {
    let rot = DMatrix::from_row_slice(2, 2, &[-0.5, 2.0, -2.0, -0.5]);
    assert_relative_eq!(spectral_abscissa(&rot), -0.5, epsilon = 1e-12);
    let ev = eigenvalues(&rot).unwrap();
    assert!(ev.iter().all(|z| (z.im.abs() - 2.0).abs() < 1e-12));
    assert!(!is_hurwitz(&Matrix2::new(1.0, 0.0, 0.0, -1.0)));
    let non_square = DMatrix::<f64>::zeros(2, 3);
    assert!(eigenvalues(&non_square).is_none());
    assert!(spectral_abscissa(&non_square).is_nan());
    assert!(!is_hurwitz(&non_square));
    assert!(!is_hurwitz(&Matrix2::new(f64::NAN, 0.0, 0.0, -1.0)));
}
