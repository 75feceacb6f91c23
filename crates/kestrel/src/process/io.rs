//! `kestrel-io`: the io node ([`IoTask`] over an [`kestrel_nodes::IoBackend`]:
//! sensors out — `PlantTruth` every plant tick, `ImuSample` when due — and
//! the newest `ActuatorCommand` in, zero-order hold) as the tick owner.
//!
//! - **realtime** ([`crate::driver::realtime::run_owner`]): the plant on
//!   absolute deadlines, after holding the vehicle on the stand until the
//!   first armed command (`stack.arm_timeout_s`).
//! - **lockstep** ([`crate::driver::lockstep::run_owner`]): io starts every
//!   tick and waits for attitude's ack before acting; it never runs more than
//!   half the recorder's queue ahead of the launcher's recorder.
//!
//! After the last tick io publishes the final state (tick N) and idles,
//! publishing its status, until it is told to stop.
//!
//! Adding an io backend: implement [`kestrel_nodes::IoBackend`] and add its
//! arm to the `match` in [`run`] plus its `[io] backend` config value.
//!
//! Backends: `sim` ([`IoSim`], the vehicle on the stand is the same plant,
//! never stepped, with a perfect IMU) and `linux` ([`kestrel_nodes::LinuxIo`]
//! on the kernel's sysfs/devfs under `io.linux.device_root`: the motors go to
//! the safe pulse when the devices are opened, the stand is the real IMU
//! ([`kestrel_nodes::LinuxStand`]), and the motors go back to the safe pulse
//! when io returns — at the end of the flight, on SIGTERM/SIGINT (the driver
//! returns on `stopping`), on a fatal backend fault and on any error — as the
//! backend is dropped).

use super::Ctx;
use crate::driver::ports::BusPorts;
use crate::driver::{lockstep, realtime};
use anyhow::Context;
use kestrel_bus::msg::mode;
use kestrel_bus::now_ns;
use kestrel_config::IoBackendKind;
use kestrel_hw::sysfs::KernelSysfs;
use kestrel_nodes::graph::Node;
use kestrel_nodes::tasks::IoTask;
use kestrel_nodes::{IoBackend, IoSim};
use kestrel_plant::ImuParams;

/// Status period while idling after the flight, ms.
const IDLE_POLL_MS: u64 = 5;

/// Run io until stopped.
///
/// # Errors
/// Parameter, bus or timeout errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    let cfg = &ctx.cfg;
    if cfg.io.backend == IoBackendKind::Linux {
        let Some(linux) = cfg.io.linux.as_ref() else {
            anyhow::bail!(
                "io.backend = \"linux\" without [io.linux] (the config check refuses this)"
            );
        };
        let backend = kestrel_nodes::LinuxIo::open(linux, cfg.step_ns(), KernelSysfs)
            .context("io: opening the Linux hardware backend ([io.linux])")?;
        let (backend, stand) = backend.share();
        let io = IoTask::new(backend, cfg);
        return fly(ctx, io, stand);
    }
    let backend = IoSim::new(cfg.plant_params(), cfg.initial_state(), cfg.imu_params())
        .context("io: invalid plant parameters")?;
    // The vehicle on the stand: the same plant, never stepped, perfect IMU.
    let stand = IoSim::new(
        cfg.plant_params(),
        cfg.initial_state(),
        ImuParams::perfect(cfg.imu_rate_hz()),
    )
    .context("io: invalid plant parameters")?;
    fly(ctx, IoTask::new(backend, cfg), stand)
}

fn fly<B: IoBackend, S: IoBackend>(
    ctx: &mut Ctx,
    mut io: IoTask<B>,
    mut stand: S,
) -> anyhow::Result<()> {
    let mut ports = BusPorts::open(&ctx.bus, &io.decl())?;
    let lockstep = ctx.lockstep;
    let done = super::with_driver(ctx, &io.decl(), |env, obs| {
        if lockstep {
            lockstep::run_owner(env, &mut io, &mut ports, obs)
        } else {
            realtime::run_owner(env, &mut io, &mut stand, &mut ports, obs)
        }
    })?;
    if done {
        idle(ctx);
    }
    Ok(())
}

/// After the last tick: publish status until stopped.
fn idle(ctx: &mut Ctx) {
    ctx.status.mode = mode::STOPPING;
    ctx.status.publish(now_ns());
    while !ctx.stopping() {
        ctx.status.poll(now_ns());
        std::thread::sleep(std::time::Duration::from_millis(IDLE_POLL_MS));
    }
}
