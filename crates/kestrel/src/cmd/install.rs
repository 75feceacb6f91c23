//! `kestrel install --systemd --config F [--prefix DIR] [--bin PATH] [--hardware F] [--user U]`:
//! installs the stack as systemd services.
//!
//! Writes, under `PREFIX` (default `/`):
//! - `etc/systemd/system/kestrel-{recorder,vision,guidance,attitude,io,telemetry}@.service`
//!   and `kestrel@.target`: the templates of `deploy/systemd/` (embedded in the binary),
//!   with `ExecStart=` pointing at `--bin`;
//! - per instance (`stack.instance` of F, the `%i` of the templates), drop-ins
//!   `kestrel-<role>@<instance>.service.d/50-kestrel.conf` with the values of F:
//!   `Restart=`/`RestartSec=`/`StartLimitBurst=` from `[processes.<role>] restart`,
//!   `max_restarts`, `restart_backoff_ms`; `WatchdogSec=` from `watchdog_ms`;
//!   `CPUAffinity=` from `cpu`; `CPUSchedulingPolicy=fifo`, `CPUSchedulingPriority=`
//!   and `LimitRTPRIO=` from `rt_priority`; `LimitMEMLOCK=infinity` from `mlockall`;
//!   `Nice=` from `nice`; `User=` from `--user`;
//! - `etc/kestrel/<instance>.toml`: F itself (the units and `kestrel fly --config` then
//!   read the same file), and with `--hardware` also `etc/kestrel/<instance>.hw.toml`
//!   (io's `ExecStopPost=` puts the ESCs' safe pulse back after any exit of io);
//! - without `--bin`: this executable, copied to `usr/local/bin/kestrel`.
//!
//! Values are baked in at install time: run `kestrel install` again after editing F.

use anyhow::Context;
use kestrel_config::{ProcessSection, StackConfig, Timing};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::UsageError;

/// The binary the templates name; replaced by `--bin`.
pub const DEFAULT_BIN: &str = "/usr/local/bin/kestrel";
/// Where the units read the configuration (on the target system).
pub const CONFIG_DIR: &str = "/etc/kestrel";
/// Directory of system units under the prefix.
pub const UNIT_DIR: &str = "etc/systemd/system";
/// The window of `StartLimitBurst=` (systemd has no "per flight"): one hour.
pub const START_LIMIT_INTERVAL_S: u32 = 3600;

/// The templates of `deploy/systemd/`, embedded: (file name, text).
pub const TEMPLATES: [(&str, &str); 7] = [
    (
        "kestrel-recorder@.service",
        include_str!("../../../../deploy/systemd/kestrel-recorder@.service"),
    ),
    (
        "kestrel-vision@.service",
        include_str!("../../../../deploy/systemd/kestrel-vision@.service"),
    ),
    (
        "kestrel-guidance@.service",
        include_str!("../../../../deploy/systemd/kestrel-guidance@.service"),
    ),
    (
        "kestrel-attitude@.service",
        include_str!("../../../../deploy/systemd/kestrel-attitude@.service"),
    ),
    (
        "kestrel-io@.service",
        include_str!("../../../../deploy/systemd/kestrel-io@.service"),
    ),
    (
        "kestrel-telemetry@.service",
        include_str!("../../../../deploy/systemd/kestrel-telemetry@.service"),
    ),
    (
        "kestrel@.target",
        include_str!("../../../../deploy/systemd/kestrel@.target"),
    ),
];

/// Arguments of `kestrel install`.
#[derive(Debug, clap::Args)]
pub struct InstallArgs {
    /// Install systemd units (the only installer so far; required).
    #[arg(long)]
    pub systemd: bool,
    /// Stack configuration file (TOML); must have `[stack] timing = "realtime"`.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Root to install under: units in PREFIX/etc/systemd/system, the config in PREFIX/etc/kestrel.
    #[arg(long, value_name = "DIR", default_value = "/")]
    pub prefix: PathBuf,
    /// Absolute path of the kestrel executable on the target. Default: this executable is
    /// copied to PREFIX/usr/local/bin/kestrel and the units run /usr/local/bin/kestrel.
    #[arg(long, value_name = "PATH")]
    pub bin: Option<PathBuf>,
    /// Hardware file (`[io.linux]`, see kestrel-hw): installed next to the config; io's unit
    /// then puts the ESCs' safe pulse back after io exits, however it exits.
    #[arg(long, value_name = "FILE")]
    pub hardware: Option<PathBuf>,
    /// Run the services as this user (default root). The user needs the rights preflight checks.
    #[arg(long, value_name = "USER")]
    pub user: Option<String>,
}

/// One file to write: path relative to the prefix, contents, mode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstallFile {
    /// Path under the prefix.
    pub path: PathBuf,
    /// Contents.
    pub text: String,
}

/// What `kestrel install --systemd` needs besides the config.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnitOptions {
    /// Executable on the target.
    pub bin: String,
    /// `User=`, if any.
    pub user: Option<String>,
    /// Whether a hardware file is installed (io gets `ExecStopPost=` safe pulse).
    pub hardware: bool,
}

/// The roles with a process section, in start order, and whether they restart by default.
fn roles(cfg: &StackConfig) -> Vec<(&'static str, &ProcessSection, bool)> {
    let p = &cfg.processes;
    let mut v = vec![
        ("vision", &p.vision, true),
        ("guidance", &p.guidance, true),
        ("attitude", &p.attitude, false),
        ("io", &p.io, false),
    ];
    if cfg.telemetry.enabled {
        v.push(("telemetry", &p.telemetry, true));
    }
    v
}

fn ms(v: f64) -> String {
    format!("{}ms", v.round() as u64)
}

/// The `[Service]`/`[Unit]` drop-in of one process from its config section.
pub fn process_dropin(
    role: &str,
    s: &ProcessSection,
    restartable_by_default: bool,
    opts: &UnitOptions,
    origin: &str,
) -> String {
    let r = s.restart_settings(restartable_by_default);
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# Generated by `kestrel install --systemd` from {origin} [processes.{role}]; re-run it after editing."
    );
    let _ = writeln!(o, "[Unit]");
    let on_failure = r.policy == kestrel_config::RestartPolicy::OnFailure;
    if on_failure {
        let _ = writeln!(o, "StartLimitIntervalSec={START_LIMIT_INTERVAL_S}");
        let _ = writeln!(o, "StartLimitBurst={}", r.max_restarts + 1);
    }
    let _ = writeln!(o, "\n[Service]");
    if on_failure {
        let _ = writeln!(o, "Restart=on-failure");
        let _ = writeln!(o, "RestartSec={}", ms(r.backoff_ms));
    } else {
        let _ = writeln!(o, "Restart=no");
    }
    let wd = s
        .watchdog_ms
        .unwrap_or(kestrel_config::restart::DEFAULT_WATCHDOG_MS);
    let _ = writeln!(
        o,
        "WatchdogSec={}",
        if wd == 0 {
            "0".into()
        } else {
            format!("{wd}ms")
        }
    );
    if let Some(cpu) = s.cpu {
        let _ = writeln!(o, "CPUAffinity={cpu}");
    }
    match s.rt_priority {
        Some(p) => {
            let _ = writeln!(o, "CPUSchedulingPolicy=fifo");
            let _ = writeln!(o, "CPUSchedulingPriority={p}");
            let _ = writeln!(o, "LimitRTPRIO={p}");
        }
        None => {
            let _ = writeln!(o, "CPUSchedulingPolicy=other");
            if let Some(n) = s.nice {
                let _ = writeln!(o, "Nice={n}");
            }
        }
    }
    if s.mlockall {
        let _ = writeln!(o, "LimitMEMLOCK=infinity");
    }
    if let Some(u) = &opts.user {
        let _ = writeln!(o, "User={u}");
    }
    if role == "io" && opts.hardware {
        let _ = writeln!(
            o,
            "# ESCs hold the last pulse: after any exit of io (even SIGKILL), put the safe pulse back."
        );
        let _ = writeln!(
            o,
            "ExecStopPost={} motor-test --hardware {CONFIG_DIR}/%i.hw.toml --safe",
            opts.bin
        );
    }
    o
}

/// Every file `kestrel install --systemd` writes for `cfg` (validated), relative to the prefix
/// (the config copies excluded).
pub fn render(cfg: &StackConfig, opts: &UnitOptions, origin: &str) -> Vec<InstallFile> {
    let unit_dir = Path::new(UNIT_DIR);
    let inst = &cfg.stack.instance;
    let mut out = Vec::new();
    for (name, text) in TEMPLATES {
        out.push(InstallFile {
            path: unit_dir.join(name),
            text: text.replace(DEFAULT_BIN, &opts.bin),
        });
    }
    for (role, s, restartable) in roles(cfg) {
        out.push(InstallFile {
            path: unit_dir
                .join(format!("kestrel-{role}@{inst}.service.d"))
                .join("50-kestrel.conf"),
            text: process_dropin(role, s, restartable, opts, origin),
        });
    }
    // The recorder: restarted on failure (the log survives in chunks), never a watchdog.
    let mut rec = format!(
        "# Generated by `kestrel install --systemd` from {origin}.\n[Unit]\nStartLimitIntervalSec={START_LIMIT_INTERVAL_S}\nStartLimitBurst=4\n\n[Service]\nRestart=on-failure\nRestartSec=1s\n"
    );
    if let Some(u) = &opts.user {
        let _ = writeln!(rec, "User={u}");
    }
    out.push(InstallFile {
        path: unit_dir
            .join(format!("kestrel-recorder@{inst}.service.d"))
            .join("50-kestrel.conf"),
        text: rec,
    });
    if cfg.telemetry.enabled {
        out.push(InstallFile {
            path: unit_dir
                .join(format!("kestrel@{inst}.target.d"))
                .join("50-kestrel.conf"),
            text: format!(
                "# Generated by `kestrel install --systemd` from {origin}: [telemetry] enabled = true.\n[Unit]\nWants=kestrel-telemetry@%i.service\nAfter=kestrel-telemetry@%i.service\n"
            ),
        });
    }
    out
}

fn write_file(path: &Path, text: &[u8], mode: u32) -> anyhow::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p).with_context(|| format!("cannot create {}", p.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("cannot chmod {}", path.display()))?;
    Ok(())
}

/// `kestrel install`.
///
/// # Errors
/// No `--systemd`, an invalid or lockstep config, a bad hardware file, a relative `--bin`,
/// or a file that cannot be written.
pub fn run(args: &InstallArgs) -> anyhow::Result<()> {
    if !args.systemd {
        return Err(UsageError(
            "kestrel install: nothing to install; pass --systemd (the only installer so far)"
                .into(),
        )
        .into());
    }
    let origin = args.config.display().to_string();
    let cfg = kestrel_config::load(&args.config)?;
    if cfg.stack.timing != Timing::Realtime {
        return Err(UsageError(format!(
            "{origin}: stack.timing = \"lockstep\": separately started services fly on the wall clock; set [stack] timing = \"realtime\""
        ))
        .into());
    }
    // The io unit's ExecStopPost= reads %i.hw.toml: the --hardware file, or else (with
    // io.backend = "linux") a copy of the stack config itself, whose [io.linux] it takes.
    let hw_text = match &args.hardware {
        Some(h) => {
            super::preflight::load_linux_io(h)?;
            Some(std::fs::read(h).with_context(|| format!("cannot read {}", h.display()))?)
        }
        None if cfg.io.linux.is_some() => Some(
            std::fs::read(&args.config)
                .with_context(|| format!("cannot read {}", args.config.display()))?,
        ),
        None => None,
    };
    let bin = match &args.bin {
        Some(b) if !b.is_absolute() => {
            return Err(UsageError(format!(
                "--bin {}: must be an absolute path on the target system",
                b.display()
            ))
            .into());
        }
        Some(b) => b.display().to_string(),
        None => DEFAULT_BIN.to_string(),
    };
    if let Some(u) = &args.user
        && (u.is_empty()
            || !u
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b)))
    {
        return Err(UsageError(format!("--user {u:?}: not a valid user name")).into());
    }
    let opts = UnitOptions {
        bin,
        user: args.user.clone(),
        hardware: hw_text.is_some(),
    };
    let inst = cfg.stack.instance.clone();
    let files = render(&cfg, &opts, &origin);
    let prefix = &args.prefix;
    let mut written = Vec::new();
    for f in &files {
        let p = prefix.join(&f.path);
        write_file(&p, f.text.as_bytes(), 0o644)?;
        written.push(p);
    }
    let conf_dir = prefix.join(CONFIG_DIR.trim_start_matches('/'));
    let config_text =
        std::fs::read(&args.config).with_context(|| format!("cannot read {origin}"))?;
    let conf = conf_dir.join(format!("{inst}.toml"));
    write_file(&conf, &config_text, 0o644)?;
    written.push(conf);
    if let Some(t) = &hw_text {
        let p = conf_dir.join(format!("{inst}.hw.toml"));
        write_file(&p, t, 0o644)?;
        written.push(p);
    }
    if args.bin.is_none() {
        let exe = std::env::current_exe().context("cannot find this executable to copy it")?;
        let dst = prefix.join(DEFAULT_BIN.trim_start_matches('/'));
        let bytes =
            std::fs::read(&exe).with_context(|| format!("cannot read {}", exe.display()))?;
        write_file(&dst, &bytes, 0o755)?;
        written.push(dst);
    }
    println!("kestrel install: instance {inst} from {origin}");
    for p in &written {
        println!("  wrote {}", p.display());
    }
    println!(
        "next: kestrel preflight --config {CONFIG_DIR}/{inst}.toml; systemctl daemon-reload; systemctl start kestrel@{inst}.target (enable it to start at boot); journalctl -u 'kestrel-*@{inst}' -f"
    );
    Ok(())
}
