//! `kestrel sim --config FILE --out DIR [--duration-s S]`: run the scenario of
//! a configuration in one process (`kestrel_nodes::sim::run`) and write
//! DIR/trajectory.csv and DIR/summary.json.

use anyhow::Context;
use kestrel_config::ConfigError;
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `kestrel sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Stack configuration file (TOML), e.g. config/paper.toml.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Output directory (created if missing): trajectory.csv, summary.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Override scenario.duration_s (simulated seconds).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration_s: Option<f64>,
    /// Fly even if `kestrel certify` finds the loop unstable as deployed (for experiments).
    #[arg(long)]
    pub allow_unstable: bool,
    /// Do not draw Figures 2-4 into DIR at the end (`kestrel plot`).
    #[arg(long)]
    pub no_plot: bool,
}

/// Run `kestrel sim`.
///
/// # Errors
/// A [`ConfigError`] for an invalid configuration (exit code 2), IO errors otherwise.
pub fn run(args: &SimArgs) -> anyhow::Result<()> {
    let mut cfg = kestrel_config::load(&args.config)?;
    let origin = args.config.display().to_string();
    if let Some(d) = args.duration_s {
        cfg.scenario.duration_s = d;
        cfg.validate().map_err(|error| ConfigError::Invalid {
            origin: format!("{origin} (with --duration-s)"),
            error,
        })?;
    }
    crate::certify::gate(&cfg, args.allow_unstable)
        .with_context(|| format!("{origin}: refused by the stability check"))?;
    tracing::info!(config = %origin, "starting simulation");
    let wall = Instant::now();
    let (result, rec) = kestrel_nodes::sim::run_recorded(&cfg).map_err(|e| match e {
        kestrel_nodes::SimError::Config(error) => anyhow::Error::new(ConfigError::Invalid {
            origin: origin.clone(),
            error,
        }),
        other => {
            anyhow::Error::new(other).context(format!("{origin}: cannot start the simulation"))
        }
    })?;
    let wall_s = wall.elapsed().as_secs_f64();

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create the output directory {}", args.out.display()))?;
    let csv_path = args.out.join("trajectory.csv");
    let json_path = args.out.join("summary.json");
    let csv =
        File::create(&csv_path).with_context(|| format!("cannot create {}", csv_path.display()))?;
    rec.write_csv(BufWriter::new(csv))
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    let json = File::create(&json_path)
        .with_context(|| format!("cannot create {}", json_path.display()))?;
    rec.write_summary_json(BufWriter::new(json))
        .with_context(|| format!("cannot write {}", json_path.display()))?;

    let s = rec.summary();
    let fmt_range = |r: &kestrel_nodes::record::Range| match (r.min, r.max) {
        (Some(a), Some(b)) => format!("[{a:.4}, {b:.4}]"),
        _ => "(no armed command)".to_string(),
    };
    println!("kestrel sim: {origin}");
    println!(
        "  simulated {:.3} s ({} ticks) in {:.3} s wall: {:.0}x real time",
        result.duration_s,
        result.ticks,
        wall_s,
        if wall_s > 0.0 {
            result.duration_s / wall_s
        } else {
            f64::INFINITY
        }
    );
    println!(
        "  final position error {:.6} m; {}",
        s.final_position_error_norm_m,
        match s.settle_time_s {
            Some(t) => format!("stays below 0.1 m after {t:.3} s"),
            None => "does not settle below 0.1 m".to_string(),
        }
    );
    println!("  thrust T {} N", fmt_range(&s.thrust_n));
    println!(
        "  torque G1 {} G2 {} G3 {} N m",
        fmt_range(&s.gamma1_nm),
        fmt_range(&s.gamma2_nm),
        fmt_range(&s.gamma3_nm)
    );
    println!(
        "  {} IMU samples, {} poses ({} dropped), {} setpoints",
        result.imu_samples, result.poses, result.pose_dropouts, result.setpoints
    );
    println!(
        "  wrote {} ({} rows) and {}",
        csv_path.display(),
        rec.rows().len(),
        json_path.display()
    );
    if !args.no_plot {
        let figures = crate::plot::render(&args.out, None)?;
        println!(
            "  wrote {} figures (Figures 2-4, PNG and SVG)",
            figures.len()
        );
    }
    Ok(())
}
