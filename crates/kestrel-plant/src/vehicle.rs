//! Vehicle (rigid body) parameters.

use serde::{Deserialize, Serialize};

use crate::error::{Bounds, PlantError, bounds, invalid};

/// Range of the vehicle mass, kg: a 10 g micro drone to a 1 t heavy lifter.
pub const MASS_KG: Bounds = bounds!(>= 0.01, <= 1000.0, "kg");

/// Range of each principal moment of inertia, kg m².
pub const INERTIA_KGM2: Bounds = bounds!(>= 1e-6, <= 1000.0, "kg m^2");

/// Range of gravity, m/s² (0 for free-flight tests; Jupiter is 24.8).
pub const GRAVITY_MPS2: Bounds = bounds!(>= 0.0, <= 30.0, "m/s^2");

/// Mass properties and gravity of the vehicle (rigid body (9) of the paper).
///
/// The paper's vehicle (Section 7): `mass_kg = 2.5`, `inertia_kgm2 = [0.13, 0.13, 0.16]`,
/// `gravity_mps2 = 9.81` ([`VehicleParams::paper`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Mass `m` in kg; in [0.01, 1000] ([`MASS_KG`]).
    pub mass_kg: f64,
    /// Diagonal of the inertia matrix `I` in kg m², body frame (x forward, y right, z down),
    /// principal axes; each in [1e-6, 1000] ([`INERTIA_KGM2`]), and satisfying the triangle inequality
    /// `I_i <= I_j + I_k` that every physical body obeys.
    pub inertia_kgm2: [f64; 3],
    /// Gravity `g` in m/s², acting along +e3 (down); in [0, 30] ([`GRAVITY_MPS2`]).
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
        MASS_KG.check("vehicle.mass_kg", self.mass_kg)?;
        const NAMES: [&str; 3] = [
            "vehicle.inertia_kgm2[0]",
            "vehicle.inertia_kgm2[1]",
            "vehicle.inertia_kgm2[2]",
        ];
        for (name, &value) in NAMES.iter().zip(self.inertia_kgm2.iter()) {
            INERTIA_KGM2.check(name, value)?;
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
        GRAVITY_MPS2.check("vehicle.gravity_mps2", self.gravity_mps2)?;
        Ok(())
    }
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self::paper()
    }
}
