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
//! Backends (`[io] backend`): `sim` ([`IoSim`], the vehicle on the stand is
//! the same plant, never stepped, with a perfect IMU), `px4_sim`
//! ([`Px4SimBackend`], an external simulator that keeps time,
//! [`kestrel_nodes::IoClock::External`]) and `linux` ([`kestrel_nodes::LinuxIo`]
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
use kestrel_mavlink::px4sim::Px4SimBackend;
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
    match (cfg.io.backend, &cfg.io.linux, &cfg.io.px4_sim) {
        (IoBackendKind::Linux, Some(linux), _) => {
            let backend = kestrel_nodes::LinuxIo::open(linux, cfg.step_ns(), KernelSysfs)
                .context("io: opening the Linux hardware backend ([io.linux])")?;
            let (backend, stand) = backend.share();
            let io = IoTask::new(backend, cfg);
            fly(ctx, io, stand)
        }
        (IoBackendKind::PxSim, _, Some(px)) => {
            let ground_z = cfg.plant.ground_z_m.unwrap_or(0.0);
            tracing::info!(address = %px.address, role = ?px.role, "io: opening the px4_sim link");
            let backend = Px4SimBackend::open(px, cfg.step_ns(), ground_z, ctx.lockstep)
                .context("io: the simulator link (io.px4_sim) could not be opened")?;
            let io = IoTask::new(backend, cfg);
            // Unused: an external clock has no stand.
            let stand = sim_stand(cfg)?;
            fly(ctx, io, stand)
        }
        (IoBackendKind::Sim, _, _) => {
            let backend = IoSim::new(cfg.plant_params(), cfg.initial_state(), cfg.imu_params())
                .context("io: invalid plant parameters")?;
            let stand = sim_stand(cfg)?;
            fly(ctx, IoTask::new(backend, cfg), stand)
        }
        (backend, _, _) => anyhow::bail!(
            "io.backend = {backend:?} without its [io.*] table (the config check refuses this)"
        ),
    }
}

/// The vehicle on the stand: the same plant, never stepped, perfect IMU
/// (realtime with the simulated plant).
fn sim_stand(cfg: &kestrel_config::StackConfig) -> anyhow::Result<IoSim> {
    IoSim::new(
        cfg.plant_params(),
        cfg.initial_state(),
        ImuParams::perfect(cfg.imu_rate_hz()),
    )
    .context("io: invalid plant parameters")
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
