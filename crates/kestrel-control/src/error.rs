//! Typed parameter validation errors shared by every parameter struct of the crate.

/// A parameter failed validation.
///
/// `field` is the configuration key name (e.g. `"attitude.epsilon"`,
/// `"vehicle.mass_kg"`), `value` the offending value (in the unit of that key)
/// and `allowed` a human-readable statement of what is accepted.
///
/// Display example: `attitude.epsilon = 1.5: must satisfy 0 < epsilon <= 1`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// A single field holds a value outside its allowed range (or a cross-field check failed;
    /// then `field` names the field that was judged against the other one).
    #[error("{field} = {value}: {allowed}")]
    Invalid {
        /// Configuration key name of the field, e.g. `"position.kx"`.
        field: &'static str,
        /// The offending value, in the unit of the field.
        value: f64,
        /// What is allowed, e.g. `"must satisfy 0 < epsilon <= 1"`.
        allowed: &'static str,
    },
}

impl ParamError {
    /// Builds a [`ParamError::Invalid`].
    #[must_use]
    pub const fn invalid(field: &'static str, value: f64, allowed: &'static str) -> Self {
        Self::Invalid {
            field,
            value,
            allowed,
        }
    }

    /// The configuration key name of the offending field.
    #[must_use]
    pub const fn field(&self) -> &'static str {
        match self {
            Self::Invalid { field, .. } => field,
        }
    }
}

/// Checks `value` is finite and strictly positive.
pub(crate) fn positive(
    field: &'static str,
    value: f64,
    allowed: &'static str,
) -> Result<(), ParamError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ParamError::invalid(field, value, allowed))
    }
}

/// Checks `value` is finite and non-negative.
pub(crate) fn non_negative(
    field: &'static str,
    value: f64,
    allowed: &'static str,
) -> Result<(), ParamError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ParamError::invalid(field, value, allowed))
    }
}

pub use kestrel_geometry::Bounds;
pub(crate) use kestrel_geometry::bounds;

impl From<kestrel_geometry::OutOfBounds> for ParamError {
    fn from(e: kestrel_geometry::OutOfBounds) -> Self {
        ParamError::invalid(e.field, e.value, e.allowed)
    }
}
