//! The command line every process takes (and the launcher passes), and the
//! configuration it loads.

use super::Role;
use kestrel_config::{ConfigError, StackConfig, Timing};
use std::path::{Path, PathBuf};

/// `--timing` on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TimingArg {
    /// Each process on the wall clock.
    Realtime,
    /// Tick-by-tick hand-over, bit-identical to `kestrel sim`.
    Lockstep,
}

impl TimingArg {
    /// The config value.
    pub fn timing(self) -> Timing {
        match self {
            TimingArg::Realtime => Timing::Realtime,
            TimingArg::Lockstep => Timing::Lockstep,
        }
    }

    /// The command-line spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            TimingArg::Realtime => "realtime",
            TimingArg::Lockstep => "lockstep",
        }
    }
}

/// Arguments shared by every process (and passed by the launcher).
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Stack configuration file (TOML).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Override `stack.instance` (bus instance name).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Override `stack.timing`.
    #[arg(long, value_enum, value_name = "T")]
    pub timing: Option<TimingArg>,
    /// Override `scenario.duration_s` (simulated seconds).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration_s: Option<f64>,
    /// `kestrel bench`: record hop/loop histograms and write them to DIR at
    /// exit (realtime only; see [`crate::driver::bench_hooks`]).
    #[arg(long, value_name = "DIR", hide = true)]
    pub bench_dir: Option<PathBuf>,
    /// `kestrel bench`: record nothing during the first S wall-clock seconds.
    #[arg(long, value_name = "S", default_value_t = 0.0, hide = true)]
    pub bench_warmup_s: f64,
}

/// `kestrel process <role> ...` (hidden multi-call form).
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessCmd {
    /// Which process to run.
    #[arg(value_enum)]
    pub role: Role,
    /// The process arguments.
    #[command(flatten)]
    pub args: ProcessArgs,
}

/// Load and validate `path`, apply the command-line overrides and validate
/// again. Errors name the file (with the overrides mentioned) and the field.
///
/// # Errors
/// [`ConfigError`] naming file and field.
pub fn load_config(
    path: &Path,
    instance: Option<&str>,
    timing: Option<TimingArg>,
    duration_s: Option<f64>,
) -> Result<StackConfig, ConfigError> {
    let mut cfg = kestrel_config::load(path)?;
    if instance.is_none() && timing.is_none() && duration_s.is_none() {
        return Ok(cfg);
    }
    if let Some(i) = instance {
        cfg.stack.instance = i.to_string();
    }
    if let Some(t) = timing {
        cfg.stack.timing = t.timing();
    }
    if let Some(d) = duration_s {
        cfg.scenario.duration_s = d;
    }
    cfg.validate().map_err(|error| ConfigError::Invalid {
        origin: format!("{} (with --instance/--timing/--duration-s)", path.display()),
        error,
    })?;
    Ok(cfg)
}
