//! Renders Figures 2–4 of a run folder: `cargo run -p kestrel-plot --example plot_run -- DIR [OUT]`.

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let Some(dir) = args.next() else {
        eprintln!("usage: plot_run DIR [OUT]");
        return ExitCode::FAILURE;
    };
    let out = args.next();
    match kestrel_plot::render_run(&dir, out.as_deref()) {
        Ok(paths) => {
            for p in paths {
                println!("{}", p.display());
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
