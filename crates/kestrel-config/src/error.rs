//! Configuration errors: every message names the file, the full dotted key and
//! what is allowed.

use std::fmt;

/// One invalid configuration value: the full dotted key (`"imu.rate_hz"`), the
/// value found (as written, formatted) and what would be allowed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field} = {value}: {allowed}")]
pub struct FieldError {
    /// Full dotted key, e.g. `"camera.latency_ms"`.
    pub field: String,
    /// The offending value, formatted (e.g. `"-0.1"`, `"absent"`).
    pub value: String,
    /// What would be accepted, e.g. `"must be > 0 and divide plant.step_hz = 1000"`.
    pub allowed: String,
}

impl FieldError {
    /// A field error for `field` with an `f64` value.
    pub fn num(field: impl Into<String>, value: f64, allowed: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            value: format!("{value}"),
            allowed: allowed.into(),
        }
    }

    /// A field error for `field` with a value that is already text.
    pub fn text(
        field: impl Into<String>,
        value: impl fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        Self {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// Why a configuration could not be loaded. `Display` always starts with the
/// file (origin) so the user knows where to look.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{origin}: cannot read the configuration file: {source}")]
    Read {
        /// The path as given.
        origin: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, unknown key, missing key or wrong type, as reported
    /// by toml/serde (text kept verbatim, with its line and column), plus the
    /// dotted key path when it could be determined from the position.
    #[error("{origin}: {}{message}", key_prefix(.field))]
    Syntax {
        /// The path (or other origin label) of the text.
        origin: String,
        /// Full dotted key at the error position, when known (e.g. `"imu.rat_hz"`).
        field: Option<String>,
        /// toml's own error text (line, column, snippet, reason).
        message: String,
    },
    /// A value is out of range or inconsistent with another one.
    #[error("{origin}: {error}")]
    Invalid {
        /// The path (or other origin label) of the text.
        origin: String,
        /// Which key, its value and what is allowed.
        error: FieldError,
    },
}

fn key_prefix(field: &Option<String>) -> String {
    match field {
        Some(f) => format!("in `{f}`: "),
        None => String::new(),
    }
}

impl ConfigError {
    /// The full dotted key this error is about, when known.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Read { .. } => None,
            ConfigError::Syntax { field, .. } => field.as_deref(),
            ConfigError::Invalid { error, .. } => Some(&error.field),
        }
    }

    /// The origin (file path or label) of the configuration text.
    pub fn origin(&self) -> &str {
        match self {
            ConfigError::Read { origin, .. }
            | ConfigError::Syntax { origin, .. }
            | ConfigError::Invalid { origin, .. } => origin,
        }
    }
}
