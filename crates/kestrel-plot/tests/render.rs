//! End-to-end tests: synthetic `trajectory.csv` in a temp dir → six figure files.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use kestrel_plot::{FIGURE_SIZE_PX, FigureKind, PlotError, REQUIRED_COLUMNS, render_run};

/// A paper-like run (Section 7): 30 s at 10 ms, damped position and attitude responses, yaw
/// desired 0. An `extra_col` is appended after the required ones, as the real logger may.
fn synthetic_csv(columns: &[&str], rows: usize) -> String {
    let mut s = columns.join(",");
    s.push_str(",extra_col\n");
    for k in 0..rows {
        let t = k as f64 * 0.01;
        let d = (-t / 4.0).exp();
        let value = |name: &str| -> f64 {
            match name {
                "t_s" => t,
                "xi1_m" => 4.0 * d * (0.5 * t).cos(),
                "xi2_m" => -5.0 * d,
                "xi3_m" => 1.5 * d * (0.3 * t).cos(),
                "phi_deg" => 5.0 * (-t).exp(),
                "theta_deg" => -8.0 * (-t).exp() + 2.0 * d,
                "psi_deg" => 10.0 * (-1.5 * t).exp(),
                "phid_deg" => 4.0 * (-0.8 * t).exp(),
                "thetad_deg" => -7.0 * (-0.8 * t).exp() + 2.0 * d,
                "psid_deg" => 0.0,
                "thrust_n" => 24.5 + 2.0 * d * (0.7 * t).sin(),
                "gamma1_nm" => -0.15 * (-2.0 * t).exp(),
                "gamma2_nm" => 0.6 * (-2.0 * t).exp() * (3.0 * t).cos(),
                "gamma3_nm" => -0.8 * (-2.0 * t).exp() * (2.0 * t).cos(),
                other => panic!("unknown column {other}"),
            }
        };
        let fields: Vec<String> = columns.iter().map(|c| format!("{:.6}", value(c))).collect();
        writeln!(s, "{},{}", fields.join(","), k).unwrap();
    }
    s
}

fn run_dir(csv: &str) -> tempfile::TempDir {
    let dir = tempfile::Builder::new()
        .prefix("run-test-")
        .tempdir()
        .unwrap();
    std::fs::write(dir.path().join("trajectory.csv"), csv).unwrap();
    dir
}

fn png_size_and_pixels(path: &Path) -> ((u32, u32), Vec<u8>, png::ColorType) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    ((info.width, info.height), buf, info.color_type)
}

fn expected_names(dir: &Path) -> Vec<PathBuf> {
    FigureKind::ALL
        .iter()
        .flat_map(|k| ["png", "svg"].map(|ext| dir.join(format!("{}.{ext}", k.file_stem()))))
        .collect()
}

#[test]
fn renders_six_files_with_right_size_labels_and_lines() {
    let dir = run_dir(&synthetic_csv(&REQUIRED_COLUMNS, 3001));
    let written = render_run(dir.path(), None).unwrap();
    assert_eq!(written, expected_names(dir.path()));

    for path in written.iter().filter(|p| p.extension().unwrap() == "png") {
        let (size, pixels, color) = png_size_and_pixels(path);
        assert_eq!(size, FIGURE_SIZE_PX, "{}", path.display());
        assert_eq!(color, png::ColorType::Rgb, "{}", path.display());
        // Lines were drawn: count pixels close to the blue of component 1 (ξ1, φ, Γ1, φ − φd),
        // which no axis, grid or text uses.
        let blue = pixels
            .chunks_exact(3)
            .filter(|p| {
                let (r, g, b) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
                r < 40 && (g - 90).abs() < 40 && (b - 200).abs() < 40
            })
            .count();
        assert!(
            blue > 150,
            "{}: only {blue} blue line pixels",
            path.display()
        );
        let white = pixels
            .chunks_exact(3)
            .filter(|p| p == &[255, 255, 255])
            .count();
        assert!(
            white > pixels.len() / 6,
            "{}: mostly background",
            path.display()
        );
    }

    let run_name = dir
        .path()
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    let svg = |stem: &str| std::fs::read_to_string(dir.path().join(format!("{stem}.svg"))).unwrap();
    let fig2 = svg("fig2_position_attitude");
    let fig3 = svg("fig3_thrust_torque");
    let fig4 = svg("fig4_attitude_error");
    for (doc, needles) in [
        (
            &fig2,
            &[
                "time (s)",
                "ξ (m)",
                "angle (deg)",
                "ξ1",
                "ξ3",
                "φ",
                "ψ",
                "Fig. 2",
            ][..],
        ),
        (
            &fig3,
            &["time (s)", "T (N)", "Γ (N m)", "Γ1", "Γ3", "Fig. 3"][..],
        ),
        (
            &fig4,
            &["time (s)", "error (deg)", "φ − φd", "ψ − ψd", "Fig. 4"][..],
        ),
    ] {
        assert!(doc.starts_with("<svg"), "not an SVG");
        assert!(doc.contains(&run_name), "title lacks run name {run_name}");
        for needle in needles {
            assert!(doc.contains(needle), "SVG lacks {needle:?}");
        }
        assert!(
            doc.matches("<polyline").count() >= 2,
            "no data lines in SVG"
        );
    }
}

#[test]
fn output_folder_can_differ_and_is_created() {
    let dir = run_dir(&synthetic_csv(&REQUIRED_COLUMNS, 200));
    let out = dir.path().join("figs").join("nested");
    let written = render_run(dir.path(), Some(&out)).unwrap();
    assert_eq!(written, expected_names(&out));
    assert!(written.iter().all(|p| p.is_file()));
    assert!(!dir.path().join("fig2_position_attitude.png").exists());
}

#[test]
fn non_finite_values_and_a_single_row_still_render() {
    let mut csv = synthetic_csv(&REQUIRED_COLUMNS, 50);
    csv.push_str(&format!(
        "0.5,{}\n",
        vec!["NaN"; REQUIRED_COLUMNS.len()].join(",")
    ));
    let dir = run_dir(&csv);
    assert_eq!(render_run(dir.path(), None).unwrap().len(), 6);

    let dir = run_dir(&synthetic_csv(&REQUIRED_COLUMNS, 1));
    assert_eq!(render_run(dir.path(), None).unwrap().len(), 6);
}

#[test]
fn missing_column_is_named() {
    let columns: Vec<&str> = REQUIRED_COLUMNS
        .iter()
        .copied()
        .filter(|c| *c != "thetad_deg")
        .collect();
    let dir = run_dir(&synthetic_csv(&columns, 10));
    let err = render_run(dir.path(), None).unwrap_err();
    match &err {
        PlotError::MissingColumn { path, column } => {
            assert_eq!(*column, "thetad_deg");
            assert_eq!(path, &dir.path().join("trajectory.csv"));
        }
        other => panic!("unexpected {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("trajectory.csv:1") && msg.contains("`thetad_deg`"),
        "{msg}"
    );
    assert!(!dir.path().join("fig2_position_attitude.png").exists());
}

#[test]
fn bad_number_names_line_column_and_value() {
    let csv = synthetic_csv(&REQUIRED_COLUMNS, 10);
    // Corrupt gamma2_nm (field 13) on the 4th data row = line 5 of the file.
    let mut lines: Vec<String> = csv.lines().map(str::to_owned).collect();
    let mut fields: Vec<String> = lines[4].split(',').map(str::to_owned).collect();
    fields[12] = "0.1.2".to_owned();
    lines[4] = fields.join(",");
    let dir = run_dir(&(lines.join("\n") + "\n"));
    let err = render_run(dir.path(), None).unwrap_err();
    match &err {
        PlotError::BadNumber {
            line,
            column,
            field,
            value,
            ..
        } => {
            assert_eq!(
                (*line, *column, *field, value.as_str()),
                (5, "gamma2_nm", 13, "0.1.2")
            );
        }
        other => panic!("unexpected {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("trajectory.csv:5") && msg.contains("gamma2_nm") && msg.contains("0.1.2"),
        "{msg}"
    );
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let err = render_run(dir.path(), None).unwrap_err();
    assert!(matches!(err, PlotError::Io { .. }), "{err:?}");
    assert!(err.to_string().contains("trajectory.csv"), "{err}");
}

#[test]
fn read_trajectory_matches_written_values() {
    let dir = run_dir(&synthetic_csv(&REQUIRED_COLUMNS, 101));
    let tr = kestrel_plot::read_trajectory(&dir.path().join("trajectory.csv")).unwrap();
    assert_eq!(tr.len(), 101);
    approx::assert_relative_eq!(tr.t_s[100], 1.0);
    approx::assert_relative_eq!(tr.xi_m[1][0], -5.0);
    approx::assert_relative_eq!(tr.thrust_n[0], 24.5);
    approx::assert_relative_eq!(tr.euler_deg[0][0], 5.0);
}
