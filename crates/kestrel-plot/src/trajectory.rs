//! Reading `trajectory.csv` into columns.

use std::path::{Path, PathBuf};

use crate::PlotError;

/// The columns `trajectory.csv` must contain, located by header name (order and extra columns
/// do not matter). In this order: time t (s); position error ξ = χ − χd (m, inertial frame, e3
/// down); ZYX Euler angles φ, θ, ψ of the true attitude R (deg); ZYX Euler angles φd, θd, ψd of
/// the desired attitude Rd (deg); thrust T (N); commanded torque Γ (N m, body frame).
pub const REQUIRED_COLUMNS: [&str; 14] = [
    "t_s",
    "xi1_m",
    "xi2_m",
    "xi3_m",
    "phi_deg",
    "theta_deg",
    "psi_deg",
    "phid_deg",
    "thetad_deg",
    "psid_deg",
    "thrust_n",
    "gamma1_nm",
    "gamma2_nm",
    "gamma3_nm",
];

/// A run's logged trajectory, one vector per column, all of the same length (one entry per
/// CSV data row, in file order). Values are kept as read; non-finite values (`NaN`, `inf`, as a
/// diverging run may log) are accepted and simply left out of the plotted lines.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    /// Time t of each sample (s), as logged (nominally every 10 ms).
    pub t_s: Vec<f64>,
    /// Position error ξ = χ − χd, components 1, 2, 3 (m, inertial frame, e3 down).
    pub xi_m: [Vec<f64>; 3],
    /// ZYX Euler angles [φ, θ, ψ] of the true attitude R, body → inertial (deg).
    pub euler_deg: [Vec<f64>; 3],
    /// ZYX Euler angles [φd, θd, ψd] of the desired attitude Rd (deg).
    pub euler_desired_deg: [Vec<f64>; 3],
    /// Total thrust T (N, along −e3 of the body frame).
    pub thrust_n: Vec<f64>,
    /// Commanded torque Γ, components 1, 2, 3 (N m, body frame).
    pub gamma_nm: [Vec<f64>; 3],
}

impl Trajectory {
    /// Number of samples (rows).
    #[must_use]
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// `true` when there is no sample.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// The Euler-angle errors [φ − φd, θ − θd, ψ − ψd] (deg) of Fig. 4, each wrapped into
    /// (−180, 180] by [`wrap_deg`] (a no-op for φ and θ in normal flight; needed for ψ, which
    /// is logged in (−180, 180] and jumps by 360° when crossing ±180°).
    #[must_use]
    pub fn attitude_error_deg(&self) -> [Vec<f64>; 3] {
        std::array::from_fn(|i| {
            self.euler_deg[i]
                .iter()
                .zip(&self.euler_desired_deg[i])
                .map(|(a, d)| wrap_deg(a - d))
                .collect()
        })
    }

    /// Parses the text of a `trajectory.csv`; `path` is only used in error messages.
    ///
    /// Line 1 is the header; blank lines are skipped; fields are trimmed (so `\r\n` line ends
    /// and spaces after commas are accepted); a UTF-8 byte-order mark is ignored.
    ///
    /// # Errors
    /// [`PlotError::EmptyFile`], [`PlotError::MissingColumn`], [`PlotError::MissingField`],
    /// [`PlotError::BadNumber`] (naming line, column and value) or [`PlotError::NoData`].
    pub fn from_csv_str(text: &str, path: &Path) -> Result<Self, PlotError> {
        let mut lines = text.lines().enumerate();
        let header = loop {
            match lines.next() {
                Some((_, l)) if l.trim().is_empty() => {}
                Some((_, l)) => break l.trim_start_matches('\u{feff}'),
                None => {
                    return Err(PlotError::EmptyFile {
                        path: path.to_path_buf(),
                    });
                }
            }
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut index = [0usize; REQUIRED_COLUMNS.len()];
        for (slot, column) in index.iter_mut().zip(REQUIRED_COLUMNS) {
            *slot = names.iter().position(|n| *n == column).ok_or_else(|| {
                PlotError::MissingColumn {
                    path: path.to_path_buf(),
                    column,
                }
            })?;
        }

        let mut cols: [Vec<f64>; REQUIRED_COLUMNS.len()] = std::array::from_fn(|_| Vec::new());
        let mut fields: Vec<&str> = Vec::with_capacity(names.len());
        for (i, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let line_no = i + 1;
            fields.clear();
            fields.extend(line.split(',').map(str::trim));
            for ((col, &field), column) in cols.iter_mut().zip(&index).zip(REQUIRED_COLUMNS) {
                let Some(text) = fields.get(field) else {
                    return Err(PlotError::MissingField {
                        path: path.to_path_buf(),
                        line: line_no,
                        column,
                        field: field + 1,
                        found: fields.len(),
                    });
                };
                let value = text.parse::<f64>().map_err(|_| PlotError::BadNumber {
                    path: path.to_path_buf(),
                    line: line_no,
                    column,
                    field: field + 1,
                    value: (*text).to_owned(),
                })?;
                col.push(value);
            }
        }
        if cols[0].is_empty() {
            return Err(PlotError::NoData {
                path: path.to_path_buf(),
            });
        }

        let [
            t_s,
            xi1,
            xi2,
            xi3,
            phi,
            theta,
            psi,
            phid,
            thetad,
            psid,
            thrust_n,
            g1,
            g2,
            g3,
        ] = cols;
        Ok(Self {
            t_s,
            xi_m: [xi1, xi2, xi3],
            euler_deg: [phi, theta, psi],
            euler_desired_deg: [phid, thetad, psid],
            thrust_n,
            gamma_nm: [g1, g2, g3],
        })
    }
}

/// Reads and parses a `trajectory.csv` file (see [`Trajectory::from_csv_str`]).
///
/// # Errors
/// [`PlotError::Io`] if the file cannot be read, else the parse errors of
/// [`Trajectory::from_csv_str`].
pub fn read_trajectory(path: &Path) -> Result<Trajectory, PlotError> {
    let text = std::fs::read_to_string(path).map_err(|source| PlotError::Io {
        path: PathBuf::from(path),
        source,
    })?;
    Trajectory::from_csv_str(&text, path)
}

/// Wraps an angle (deg) into (−180, 180]; angles already in that interval are returned
/// bit-for-bit unchanged. Non-finite input is returned unchanged (NaN stays
/// NaN, ±inf becomes NaN through `rem_euclid`).
#[must_use]
pub fn wrap_deg(angle_deg: f64) -> f64 {
    if angle_deg > -180.0 && angle_deg <= 180.0 {
        return angle_deg; // exact for the common case
    }
    // rem_euclid gives [0, 360); map (180, 360) down by 360 and keep 180 itself.
    let r = angle_deg.rem_euclid(360.0);
    if r > 180.0 { r - 360.0 } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn wrap_deg_examples() {
        assert_relative_eq!(wrap_deg(190.0), -170.0);
        assert_relative_eq!(wrap_deg(-190.0), 170.0);
        assert_relative_eq!(wrap_deg(180.0), 180.0);
        assert_relative_eq!(wrap_deg(-180.0), 180.0);
        assert_relative_eq!(wrap_deg(359.0), -1.0);
        assert_relative_eq!(wrap_deg(0.0), 0.0);
        assert!(wrap_deg(f64::NAN).is_nan());
    }

    proptest! {
        #[test]
        fn wrap_deg_is_in_range_and_congruent(a in -1.0e4f64..1.0e4) {
            let w = wrap_deg(a);
            prop_assert!(w > -180.0 && w <= 180.0, "wrap_deg({a}) = {w}");
            let k = (a - w) / 360.0;
            prop_assert!((k - k.round()).abs() < 1e-9, "{a} - {w} not a multiple of 360");
        }

        #[test]
        fn wrap_deg_is_identity_inside_range(a in -179.999f64..=180.0) {
            prop_assert_eq!(wrap_deg(a), a);
        }
    }

    #[test]
    fn columns_located_by_name_in_any_order_with_extras() {
        // Reverse the required order and interleave an extra column.
        let mut names: Vec<&str> = REQUIRED_COLUMNS.iter().rev().copied().collect();
        names.insert(3, "extra");
        let header = names.join(",");
        let row: Vec<String> = names
            .iter()
            .map(|n| match REQUIRED_COLUMNS.iter().position(|c| c == n) {
                Some(k) => format!("{}", k as f64 + 0.5),
                None => "not-a-number-but-ignored".to_owned(),
            })
            .collect();
        let text = format!("\u{feff}{header}\r\n{}\r\n\r\n", row.join(", "));
        let tr = Trajectory::from_csv_str(&text, Path::new("x.csv")).unwrap();
        assert_eq!(tr.len(), 1);
        assert_relative_eq!(tr.t_s[0], 0.5);
        assert_relative_eq!(tr.xi_m[2][0], 3.5);
        assert_relative_eq!(tr.euler_desired_deg[2][0], 9.5);
        assert_relative_eq!(tr.gamma_nm[2][0], 13.5);
    }

    #[test]
    fn attitude_error_wraps_yaw() {
        let tr = Trajectory {
            t_s: vec![0.0, 0.01],
            euler_deg: [vec![5.0, 1.0], vec![-8.0, 0.0], vec![179.0, -179.0]],
            euler_desired_deg: [vec![2.0, 1.0], vec![-6.0, 0.0], vec![-179.0, 179.0]],
            ..Trajectory::default()
        };
        let e = tr.attitude_error_deg();
        assert_relative_eq!(e[0][0], 3.0);
        assert_relative_eq!(e[1][0], -2.0);
        assert_relative_eq!(e[2][0], -2.0, epsilon = 1e-12);
        assert_relative_eq!(e[2][1], 2.0, epsilon = 1e-12);
    }

    #[test]
    fn empty_and_header_only_files_are_errors() {
        let p = Path::new("t.csv");
        assert!(matches!(
            Trajectory::from_csv_str("\n\n", p),
            Err(PlotError::EmptyFile { .. })
        ));
        let header = REQUIRED_COLUMNS.join(",");
        assert!(matches!(
            Trajectory::from_csv_str(&header, p),
            Err(PlotError::NoData { .. })
        ));
    }

    #[test]
    fn short_row_names_the_first_absent_column() {
        let header = REQUIRED_COLUMNS.join(",");
        let text = format!("{header}\n0,1,2,3\n");
        let err = Trajectory::from_csv_str(&text, Path::new("t.csv")).unwrap_err();
        match &err {
            PlotError::MissingField {
                line,
                column,
                found,
                ..
            } => {
                assert_eq!((*line, *column, *found), (2, "phi_deg", 4));
            }
            other => panic!("unexpected {other:?}"),
        }
        assert!(err.to_string().contains("t.csv:2"), "{err}");
    }
}
