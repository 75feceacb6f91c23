//! Vehicle (rigid body) parameters.

use serde::{Deserialize, Serialize};

use crate::error::{PlantError, invalid, non_negative, positive};

/// Mass properties and gravity of the vehicle (rigid body (9) of the paper).
///
/// The paper's vehicle (Section 7): `mass_kg = 2.5`, `inertia_kgm2 = [0.13, 0.13, 0.16]`,
/// `gravity_mps2 = 9.81` ([`VehicleParams::paper`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Mass `m` in kg; finite and > 0.
    pub mass_kg: f64,
    /// Diagonal of the inertia matrix `I` in kg m², body frame (x forward, y right, z down),
    /// principal axes; each finite and > 0, and satisfying the triangle inequality
    /// `I_i <= I_j + I_k` that every physical body obeys.
    pub inertia_kgm2: [f64; 3],
    /// Gravity `g` in m/s², acting along +e3 (down); finite and >= 0.
    pub gravity_mps2: f64,
}

impl VehicleParams {
    /// The paper's vehicle (Section 7): 2.5 kg, diag(0.13, 0.13, 0.16) kg m², g = 9.81 m/s².
    #[must_use]
    pub fn paper() -> Self {
        Self {
            mass_kg: 2.5,
            inertia_kgm2: [0.13, 0.13, 0.16],
            gravity_mps2: 9.81,
        }
    }

    /// Checks every field.
    ///
    /// # Errors
    /// [`PlantError::Invalid`] naming `vehicle.mass_kg`, `vehicle.inertia_kgm2[i]`,
    /// `vehicle.inertia_kgm2` (triangle inequality) or `vehicle.gravity_mps2`.
    pub fn validate(&self) -> Result<(), PlantError> {
        positive("vehicle.mass_kg", self.mass_kg)?;
        const NAMES: [&str; 3] = [
            "vehicle.inertia_kgm2[0]",
            "vehicle.inertia_kgm2[1]",
            "vehicle.inertia_kgm2[2]",
        ];
        for (name, &value) in NAMES.iter().zip(self.inertia_kgm2.iter()) {
            positive(name, value)?;
        }
        let [a, b, c] = self.inertia_kgm2;
        for (i, j, k) in [(a, b, c), (b, c, a), (c, a, b)] {
            // Small relative slack for thin plates/rods given with rounded values.
            if i > (j + k) * (1.0 + 1e-9) {
                return Err(invalid(
                    "vehicle.inertia_kgm2",
                    i,
                    "principal moments with each <= the sum of the other two (triangle inequality)",
                ));
            }
        }
        non_negative("vehicle.gravity_mps2", self.gravity_mps2)
    }
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self::paper()
    }
}
