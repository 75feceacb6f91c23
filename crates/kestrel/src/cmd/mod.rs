//! One module per `kestrel` subcommand; each exposes a clap `Args` struct and
//! a `run(args) -> anyhow::Result<()>`.

pub mod bench;
pub mod fly;
pub mod fly_events;
pub mod fly_procs;
pub mod fly_recorder;
pub mod fly_report;
pub mod fly_restart;
pub mod fly_sim;
pub mod goto;
pub mod install;
pub mod log;
pub mod motor_test;
pub mod preflight;
pub mod record;
pub mod sim;
pub mod truth_bridge;
