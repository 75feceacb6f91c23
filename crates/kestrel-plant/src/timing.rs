//! Integer tick time model (docs/architecture.md, "Time").
//!
//! Simulated time is an integer plant tick `k`; `t_ns = k * step_ns` with
//! `step_ns = 1e9 / step_hz` an integer. A loop of rate `rate_hz` runs on ticks that are
//! multiples of `step_hz / rate_hz` (an integer within a relative 1e-9); a latency is a
//! whole number of ticks (within a relative 1e-9 of a multiple of `step_ns`).

use crate::error::{PlantError, invalid, non_negative, positive};

/// Relative tolerance used to accept a rate ratio or a latency in ticks as an integer.
pub const INTEGER_TOLERANCE: f64 = 1e-9;

/// Absolute tolerance, in ns, used to accept `1e9 / step_hz` as a whole number of ns.
pub const STEP_NS_TOLERANCE: f64 = 1e-6;

/// Rounds `x` to the nearest integer if it is one within `tol(n)`, else `None`.
fn as_integer_within(x: f64, tol: impl Fn(f64) -> f64) -> Option<u64> {
    if !x.is_finite() || x < -0.5 {
        return None;
    }
    let n = x.round();
    #[allow(clippy::cast_precision_loss)]
    if (x - n).abs() <= tol(n) && n < u64::MAX as f64 {
        // n is a finite non-negative integer-valued f64 below u64::MAX.
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        Some(n as u64)
    } else {
        None
    }
}

/// [`as_integer_within`] with the relative [`INTEGER_TOLERANCE`] (floor 1e-9 absolute).
fn as_integer(x: f64) -> Option<u64> {
    as_integer_within(x, |n| INTEGER_TOLERANCE * n.max(1.0))
}

/// Plant step in nanoseconds for a plant rate `step_hz` (Hz).
///
/// # Errors
/// [`PlantError::Invalid`] naming `field` when `step_hz` is not finite and > 0, or when
/// `1e9 / step_hz` is not a whole number of nanoseconds (>= 1, within [`STEP_NS_TOLERANCE`]).
pub fn step_ns_from_hz(field: &'static str, step_hz: f64) -> Result<u64, PlantError> {
    positive(field, step_hz)?;
    match as_integer_within(1e9 / step_hz, |_| STEP_NS_TOLERANCE) {
        Some(n) if n >= 1 => Ok(n),
        _ => Err(invalid(
            field,
            step_hz,
            "a rate whose period 1e9/step_hz is a whole number (>= 1) of nanoseconds",
        )),
    }
}

/// Number of plant ticks between two runs of a loop of rate `rate_hz` (Hz) on a plant of
/// rate `step_hz` (Hz).
///
/// # Errors
/// [`PlantError::Invalid`] naming `field` when `rate_hz` is not finite and > 0, exceeds
/// `step_hz`, or does not divide it.
pub fn period_ticks(field: &'static str, rate_hz: f64, step_hz: f64) -> Result<u64, PlantError> {
    positive(field, rate_hz)?;
    match as_integer(step_hz / rate_hz) {
        Some(n) if n >= 1 => Ok(n),
        _ => Err(invalid(
            field,
            rate_hz,
            "> 0, <= the plant step rate, and dividing it (step_hz / rate_hz an integer)",
        )),
    }
}

/// A latency `latency_ms` (ms) as a whole number of plant ticks of `step_ns` (ns).
///
/// # Errors
/// [`PlantError::Invalid`] naming `field` when `latency_ms` is negative, not finite or not a
/// whole number of plant ticks.
pub fn latency_ticks(
    field: &'static str,
    latency_ms: f64,
    step_ns: u64,
) -> Result<u64, PlantError> {
    non_negative(field, latency_ms)?;
    #[allow(clippy::cast_precision_loss)]
    let ticks = latency_ms * 1e6 / step_ns as f64;
    as_integer(ticks).ok_or_else(|| {
        invalid(
            field,
            latency_ms,
            ">= 0 and a whole number of plant ticks (a multiple of 1000/step_hz ms)",
        )
    })
}

/// Time in nanoseconds of plant tick `tick` for a step of `step_ns` (saturating at `u64::MAX`).
#[must_use]
pub fn tick_time_ns(tick: u64, step_ns: u64) -> u64 {
    tick.saturating_mul(step_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_ns_accepts_integer_periods_and_rejects_others() {
        assert_eq!(step_ns_from_hz("plant.step_hz", 1000.0), Ok(1_000_000));
        assert_eq!(step_ns_from_hz("plant.step_hz", 1e9), Ok(1));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 3.0, 1e10, 166.0] {
            let err = step_ns_from_hz("plant.step_hz", bad).unwrap_err();
            assert_eq!(err.field(), "plant.step_hz", "{bad}");
        }
    }

    #[test]
    fn period_ticks_requires_a_divisor() {
        assert_eq!(period_ticks("imu.rate_hz", 250.0, 1000.0), Ok(4));
        assert_eq!(period_ticks("imu.rate_hz", 1000.0, 1000.0), Ok(1));
        assert_eq!(period_ticks("imu.rate_hz", 1000.0 / 6.0, 1000.0), Ok(6));
        for bad in [0.0, -5.0, 2000.0, 166.0, 300.0, f64::NAN] {
            let err = period_ticks("imu.rate_hz", bad, 1000.0).unwrap_err();
            assert_eq!(err.field(), "imu.rate_hz", "{bad}");
        }
    }

    #[test]
    fn latency_ticks_requires_whole_ticks() {
        assert_eq!(latency_ticks("camera.latency_ms", 0.0, 1_000_000), Ok(0));
        assert_eq!(latency_ticks("camera.latency_ms", 70.0, 1_000_000), Ok(70));
        assert_eq!(latency_ticks("camera.latency_ms", 0.5, 500_000), Ok(1));
        for bad in [-1.0, 0.5, 1.2, f64::NAN, f64::INFINITY] {
            let err = latency_ticks("camera.latency_ms", bad, 1_000_000).unwrap_err();
            assert_eq!(err.field(), "camera.latency_ms", "{bad}");
        }
    }
}
