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
//! Backends: `[io] backend = "sim"` ([`IoSim`]) or `"px4_sim"`
//! ([`Px4SimBackend`], an external simulator that keeps time,
//! [`kestrel_nodes::IoClock::External`]).
//!
//! Adding an io backend: implement [`kestrel_nodes::IoBackend`] and add its
//! arm to the `match` in [`run`] plus its `[io] backend` config value.

use super::Ctx;
use crate::driver::ports::BusPorts;
use crate::driver::{lockstep, realtime};
use anyhow::Context;
use kestrel_bus::msg::mode;
use kestrel_bus::now_ns;
use kestrel_config::IoBackendKind;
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
    // The vehicle on the stand: the same plant, never stepped, perfect IMU
    // (realtime with the simulated plant only).
    let stand = IoSim::new(
        cfg.plant_params(),
        cfg.initial_state(),
        ImuParams::perfect(cfg.imu_rate_hz()),
    )
    .context("io: invalid plant parameters")?;
    if let (IoBackendKind::PxSim, Some(px)) = (cfg.io.backend, &cfg.io.px4_sim) {
        let ground_z = cfg.plant.ground_z_m.unwrap_or(0.0);
        tracing::info!(address = %px.address, role = ?px.role, "io: opening the px4_sim link");
        let backend = Px4SimBackend::open(px, cfg.step_ns(), ground_z, ctx.lockstep)
            .context("io: the simulator link (io.px4_sim) could not be opened")?;
        let task = IoTask::new(backend, cfg);
        return fly(ctx, task, stand);
    }
    let backend = IoSim::new(cfg.plant_params(), cfg.initial_state(), cfg.imu_params())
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
