//! `kestrel motor-test --hardware F [--motor N] [--pulse-us P] [--duration-s S] [--i-removed-the-props]`
//! and `kestrel motor-test --hardware F --safe`: ESC bring-up on the Linux PWM outputs.
//!
//! Spins one motor at a time (all four in mixer order, or `--motor N`) at a low pulse
//! (default: half-way between idle and `motor_test_max_us`, never above
//! `motor_test_max_us`) for `--duration-s` each, with every other motor at the safe
//! pulse; then puts all of them back to the safe pulse. Before anything is output it asks
//! for a typed props-off confirmation on the terminal, unless `--i-removed-the-props`.
//! It goes through the same layer as the flight (`kestrel_hw::pwm::EscOutputs`): the
//! arming delay (ESC start-up on the safe pulse), the thrust-free test pulse, the safe
//! pulse on exit, Ctrl-C and SIGTERM included.
//!
//! `--safe` only writes the safe pulse to every configured channel that is exported (no
//! prompt, no arming): the io unit's `ExecStopPost=`, for after an io process that died
//! without running its cleanup (SIGKILL), since ESCs hold the last pulse.

use anyhow::Context;
use kestrel_hw::pwm::{EscOutputs, force_safe};
use kestrel_hw::sysfs::KernelSysfs;
use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::UsageError;

/// The phrase to type at the confirmation prompt.
pub const CONFIRM_PHRASE: &str = "props off";

/// Arguments of `kestrel motor-test`.
#[derive(Debug, clap::Args)]
pub struct MotorTestArgs {
    /// Hardware file with `[io.linux]` (see kestrel-hw's config docs), or the stack
    /// configuration with `[io] backend = "linux"` and its `[io.linux]`.
    #[arg(long, value_name = "FILE")]
    pub hardware: PathBuf,
    /// Only this motor (0-3, mixer order). Default: each in turn.
    #[arg(long, value_name = "N")]
    pub motor: Option<usize>,
    /// Test pulse, µs (at most io.linux.pwm.motor_test_max_us). Default: half-way from idle to that limit.
    #[arg(long, value_name = "US")]
    pub pulse_us: Option<f64>,
    /// Seconds per motor (0 < S <= 10).
    #[arg(long, value_name = "S", default_value_t = 2.0)]
    pub duration_s: f64,
    /// Skip the props-off prompt (you have removed every propeller).
    #[arg(long)]
    pub i_removed_the_props: bool,
    /// Only put the safe pulse on every exported motor channel, then exit.
    #[arg(long)]
    pub safe: bool,
}

fn confirm() -> anyhow::Result<()> {
    let stdin = std::io::stdin();
    if !stdin.is_terminal() {
        return Err(UsageError(format!(
            "motor-test: the props-off confirmation needs a terminal; remove all propellers and pass --i-removed-the-props, or run it interactively and type {CONFIRM_PHRASE:?}"
        ))
        .into());
    }
    print!(
        "motor-test spins the motors. REMOVE ALL PROPELLERS first. Type {CONFIRM_PHRASE:?} to continue: "
    );
    std::io::stdout().flush().ok();
    let mut line = String::new();
    stdin
        .lock()
        .read_line(&mut line)
        .context("cannot read the confirmation")?;
    if line.trim() != CONFIRM_PHRASE {
        anyhow::bail!(
            "motor-test: not confirmed ({:?}); nothing was output",
            line.trim()
        );
    }
    Ok(())
}

/// `kestrel motor-test`.
///
/// # Errors
/// A bad hardware file or argument, no confirmation, or a device error (named by path).
pub fn run(args: &MotorTestArgs) -> anyhow::Result<()> {
    let cfg = super::preflight::load_linux_io(&args.hardware)?;
    let pwm = &cfg.pwm;
    if args.safe {
        let done = force_safe(pwm, &cfg.device_root, &KernelSysfs)?;
        println!(
            "motor-test --safe: safe pulse {} µs on {} exported channel(s)",
            pwm.min_us,
            done.len()
        );
        return Ok(());
    }
    let lim = pwm.motor_test_limit_us();
    let pulse = args
        .pulse_us
        .unwrap_or(pwm.idle_us + 0.5 * (lim - pwm.idle_us));
    if !(pulse.is_finite() && pulse >= pwm.min_us && pulse <= lim) {
        return Err(UsageError(format!(
            "--pulse-us {pulse}: must be in [{}, {lim}] µs (io.linux.pwm.min_us .. motor_test_max_us)",
            pwm.min_us
        ))
        .into());
    }
    if !(args.duration_s.is_finite() && args.duration_s > 0.0 && args.duration_s <= 10.0) {
        return Err(UsageError(format!(
            "--duration-s {}: must be in (0, 10]",
            args.duration_s
        ))
        .into());
    }
    let motors: Vec<usize> = match args.motor {
        Some(m) if m >= pwm.motors.len() => {
            return Err(
                UsageError(format!("--motor {m}: must be 0..{}", pwm.motors.len() - 1)).into(),
            );
        }
        Some(m) => vec![m],
        None => (0..pwm.motors.len()).collect(),
    };
    if !args.i_removed_the_props {
        confirm()?;
    }
    // Plain flags (no "second signal exits"): every exit path must run the safe-pulse cleanup.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install the SIGINT/SIGTERM handler")?;
    }
    let stopped = || stop.load(Ordering::Relaxed);
    let mut out = EscOutputs::open(pwm, &cfg.device_root, &KernelSysfs)?;
    println!(
        "motor-test: safe pulse {} µs for {} ms (ESC start-up) ...",
        pwm.min_us, pwm.arm_delay_ms
    );
    let arm_at = Instant::now() + Duration::from_secs_f64(pwm.arm_delay_ms / 1000.0);
    while Instant::now() < arm_at {
        if stopped() {
            println!("motor-test: interrupted; motors safe");
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    out.arm()?;
    for m in motors {
        let ch = pwm.motors[m];
        println!(
            "motor-test: motor {m} (pwmchip{}/pwm{}) at {pulse} µs for {} s",
            ch.chip, ch.channel, args.duration_s
        );
        out.test_pulse(m, pulse)?;
        let end = Instant::now() + Duration::from_secs_f64(args.duration_s);
        while Instant::now() < end && !stopped() {
            std::thread::sleep(Duration::from_millis(20));
        }
        if stopped() {
            break;
        }
    }
    out.disarm()?;
    drop(out);
    println!(
        "motor-test: done; every motor at the safe pulse {} µs",
        pwm.min_us
    );
    Ok(())
}
