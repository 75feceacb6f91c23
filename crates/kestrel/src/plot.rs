//! `kestrel plot DIR [--out OUT]`: the paper's Figures 2, 3 and 4 (PNG and SVG) from a run folder
//! holding `trajectory.csv` (written by `kestrel sim`), via `kestrel_plot::render_run`.

use anyhow::Context;
use std::path::{Path, PathBuf};

/// Arguments of `kestrel plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// Run folder containing trajectory.csv.
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Output folder for the figures (default: DIR).
    #[arg(long, value_name = "OUT")]
    pub out: Option<PathBuf>,
}

/// Renders Figures 2–4 of the run in `dir` into `out` (or `dir`) and returns the written files
/// (fig2 png, fig2 svg, fig3 png, fig3 svg, fig4 png, fig4 svg).
///
/// # Errors
/// A missing or malformed trajectory.csv (named with line/column), or an IO/drawing failure.
pub fn render(dir: &Path, out: Option<&Path>) -> anyhow::Result<Vec<PathBuf>> {
    kestrel_plot::render_run(dir, out)
        .with_context(|| format!("cannot plot the run in {}", dir.display()))
}

/// Run `kestrel plot`.
///
/// # Errors
/// See [`render`].
pub fn run(args: &PlotArgs) -> anyhow::Result<()> {
    let files = render(&args.dir, args.out.as_deref())?;
    for f in &files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
