//! Typed errors of the plant crate.

use thiserror::Error;

/// Error returned by every parameter validation and constructor of this crate.
///
/// `field` is the dotted configuration path of the offending value (for example
/// `"plant.step_hz"`, `"imu.rate_hz"`, `"camera.latency_ms"`, `"rotors.time_constant_s"`),
/// `value` the rejected value (in the unit its name carries) and `allowed` a human-readable
/// statement of the accepted range.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlantError {
    /// A parameter or initial-state value is outside its allowed range.
    #[error("invalid {field} = {value}: allowed {allowed}")]
    Invalid {
        /// Dotted path of the offending field, e.g. `"imu.rate_hz"`.
        field: &'static str,
        /// The rejected value, in the unit of the field.
        value: f64,
        /// What would have been accepted.
        allowed: &'static str,
    },
}

impl PlantError {
    /// Name of the field this error is about.
    #[must_use]
    pub fn field(&self) -> &'static str {
        match self {
            Self::Invalid { field, .. } => field,
        }
    }
}

/// Shorthand used by the validators.
pub(crate) fn invalid(field: &'static str, value: f64, allowed: &'static str) -> PlantError {
    PlantError::Invalid {
        field,
        value,
        allowed,
    }
}

/// `Ok(())` when `value` is finite and `> 0`.
pub(crate) fn positive(field: &'static str, value: f64) -> Result<(), PlantError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, value, "finite and > 0"))
    }
}

/// `Ok(())` when `value` is finite and `>= 0`.
pub(crate) fn non_negative(field: &'static str, value: f64) -> Result<(), PlantError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, value, "finite and >= 0"))
    }
}

/// `Ok(())` when `value` is finite.
pub(crate) fn finite(field: &'static str, value: f64) -> Result<(), PlantError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, value, "finite"))
    }
}

pub use kestrel_geometry::Bounds;
pub(crate) use kestrel_geometry::bounds;

impl From<kestrel_geometry::OutOfBounds> for PlantError {
    fn from(e: kestrel_geometry::OutOfBounds) -> Self {
        invalid(e.field, e.value, e.allowed)
    }
}
