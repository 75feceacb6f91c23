//! `kestrel`: the Kestrel command-line tool. See `kestrel --help`.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Kestrel quadrotor flight stack (Bertrand et al. 2011 hierarchical controller).
#[derive(Debug, Parser)]
#[command(name = "kestrel", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate a scenario in one process (the four nodes in tick order).
    Sim(kestrel::cmd::sim::SimArgs),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => kestrel::cmd::sim::run(&args),
    };
    match result {
        Ok(()) => ExitCode::from(kestrel::EXIT_OK),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(kestrel::exit_code_for(&e))
        }
    }
}
