//! The allowed range of a numeric parameter, stated once next to the struct
//! that owns it and shared by the parameter crates (control, plant): a
//! [`Bounds`] built with [`bounds!`](macro@crate::bounds) quotes in its message
//! exactly the numbers it checks.

/// A value outside its [`Bounds`] (or not finite).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutOfBounds {
    /// Configuration key name of the field, e.g. `"vehicle.mass_kg"`.
    pub field: &'static str,
    /// The offending value, in the unit of the field.
    pub value: f64,
    /// What is allowed ([`Bounds::allowed`]).
    pub allowed: &'static str,
}

/// The allowed range of one parameter, stated once next to the struct that owns it
/// (e.g. `kestrel_control::mixer::ARM_LENGTH_M`, `kestrel_plant::vehicle::MASS_KG`); values
/// must also be finite. Build it with [`bounds!`](macro@crate::bounds) so that the message quotes exactly
/// the numbers checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Lower bound, in the unit of the parameter.
    pub min: f64,
    /// Whether `min` itself is allowed (`[min, ...`) or not (`(min, ...`).
    pub min_inclusive: bool,
    /// Upper bound (always allowed), in the unit of the parameter.
    pub max: f64,
    /// Human-readable statement of the range, e.g. `"must be finite and in [0.02, 2] m"`.
    pub allowed: &'static str,
}

impl Bounds {
    /// `true` when `value` is finite and inside the range.
    #[must_use]
    pub fn contains(&self, value: f64) -> bool {
        value.is_finite()
            && (if self.min_inclusive {
                value >= self.min
            } else {
                value > self.min
            })
            && value <= self.max
    }

    /// Checks `value`, naming `field` in the error (each parameter crate turns
    /// [`OutOfBounds`] into its own error type with `?`).
    ///
    /// # Errors
    /// [`OutOfBounds`] naming `field` when `value` is outside the range or not finite.
    pub fn check(&self, field: &'static str, value: f64) -> Result<(), OutOfBounds> {
        if self.contains(value) {
            Ok(())
        } else {
            Err(OutOfBounds {
                field,
                value,
                allowed: self.allowed,
            })
        }
    }
}

/// `bounds!(> 0, <= 100, "1/s^2")` or `bounds!(>= 0.02, <= 2, "m")`: a [`Bounds`] whose
/// message is built from the same literals that are checked.
#[macro_export]
macro_rules! bounds {
    (>= $min:literal, <= $max:literal, $unit:literal) => {
        $crate::Bounds {
            min: $min,
            min_inclusive: true,
            max: $max,
            allowed: concat!(
                "must be finite and in [",
                stringify!($min),
                ", ",
                stringify!($max),
                "] ",
                $unit
            ),
        }
    };
    (> $min:literal, <= $max:literal, $unit:literal) => {
        $crate::Bounds {
            min: $min,
            min_inclusive: false,
            max: $max,
            allowed: concat!(
                "must be finite and in (",
                stringify!($min),
                ", ",
                stringify!($max),
                "] ",
                $unit
            ),
        }
    };
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    #[test]
    fn the_message_quotes_the_numbers_checked_and_open_lower_bounds_exclude_the_bound() {
        let b = crate::bounds!(> 0.0, <= 2.0, "m");
        assert_eq!(b.allowed, "must be finite and in (0.0, 2.0] m");
        assert!(!b.contains(0.0) && b.contains(1e-9) && b.contains(2.0) && !b.contains(2.0001));
        assert!(!b.contains(f64::NAN) && !b.contains(f64::INFINITY));
        let c = crate::bounds!(>= 0.02, <= 2.0, "m");
        assert!(c.contains(0.02));
        let e = c.check("mixer.arm_length_m", 3.0).unwrap_err();
        assert_eq!(
            (e.field, e.value, e.allowed),
            ("mixer.arm_length_m", 3.0, c.allowed)
        );
    }
}
