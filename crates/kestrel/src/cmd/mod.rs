//! One module per `kestrel` subcommand; each exposes a clap `Args` struct and
//! a `run(args) -> anyhow::Result<()>`.

pub mod fly;
pub mod goto;
pub mod sim;
