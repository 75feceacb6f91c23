//! `kestrel process telemetry`: the MAVLink ground-station link, a fifth,
//! lightweight process started by `kestrel fly` when `[telemetry] enabled`.
//!
//! It only *listens* to the flight topics (`PlantTruth`, `ActuatorCommand`,
//! `AttitudeSetpoint`, `ProcessStatus`, the applied `PositionSetpoint`) and
//! publishes operator requests on `position_setpoint`, exactly like
//! `kestrel goto`: it is never in the attitude loop's path (a dead or slow
//! telemetry process changes nothing for io/attitude/guidance).
//!
//! Every [`LOOP_PERIOD_NS`] it drains its subscriptions (keeping the newest
//! samples), reads at most 64 command datagrams and sends what is due
//! (HEARTBEAT, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, SYS_STATUS at
//! `[telemetry]` rates; STATUSTEXT for failsafe entries/exits of any process).
//!
//! Reported state (inertial NED = Kestrel's frame, body FRD): position,
//! velocity, attitude and rate of `PlantTruth` (the io process's state: truth
//! in simulation; with the hardware backend, whose `PlantTruth` has no state,
//! the attitude and rate the attitude law used — `ActuatorCommand` — and the
//! newest pose's position, velocity zero); armed = `ActuatorCommand.armed`; HEARTBEAT `custom_mode` =
//! the worst `kestrel_bus::msg::mode` of the flight processes (FAILSAFE
//! wins); SYS_STATUS vision health = a pose seen within [`VISION_OK_NS`] and
//! vision not in FAILSAFE.
//!
//! With `telemetry.signing_key_file` the key is read at start (a missing,
//! malformed or too-open file ends the process at start, the error naming the
//! file) and only validly signed MAVLink 2 commands are used; unsigned /
//! wrongly signed / MAVLink 1 frames get no answer and count in
//! `ProcessStatus::rejected`; everything sent is signed.
//!
//! Commands (each COMMAND_LONG answered by COMMAND_ACK):
//! Decisions are [`CommandPolicy`]'s (`kestrel_mavlink::policy`):
//! - SET_POSITION_TARGET_LOCAL_NED (position + optional yaw,
//!   MAV_FRAME_LOCAL_NED): the `kestrel goto` checks (finite, |coordinate| ≤
//!   `kestrel_nodes::validate::MAX_ABS_POSITION_M`) and the flight volume
//!   `[geofence]` (`kestrel_nodes::SetpointGate`); accepted → a
//!   `PositionSetpoint` (yaw ignored → keep the current ψd); refused →
//!   STATUSTEXT with the reason (SET_POSITION_TARGET has no ACK in MAVLink).
//! - MAV_CMD_NAV_LAND: a LAND request on `position_setpoint/land`; guidance
//!   descends at `failsafe.descent_rate_mps` and attitude disarms at the
//!   touchdown. COMMAND_ACK IN_PROGRESS + STATUSTEXT "LAND in progress", then
//!   at the disarm a final COMMAND_ACK ACCEPTED + STATUSTEXT "LAND:
//!   touchdown at z = … m, disarmed". DENIED without a ground and a land
//!   detector, before the first state, when not armed, or outside the fence.
//! - MAV_CMD_COMPONENT_ARM_DISARM: DENIED (the stack arms itself at start and
//!   disarms when `kestrel fly` stops it; there is no arm/disarm request on the
//!   bus), except "arm" while already armed: ACCEPTED (nothing to do).

use super::Ctx;
use anyhow::Context;
use kestrel_bus::msg::{
    ActuatorCommand, PlantTruth, PoseSample, PositionSetpoint, ProcessStatus, mode, process_id,
};
use kestrel_bus::now_ns;
use kestrel_config::StackConfig;
use kestrel_mavlink::{
    CommandDecision, Severity, SigningKey, Telemetry, TelemetryConfig, TelemetryInput,
    TelemetryRates,
};

/// Loop period of the telemetry process, ns (200 Hz: well above every send rate).
pub const LOOP_PERIOD_NS: u64 = 5_000_000;
/// Loop rate, Hz (reported as the configured rate).
pub const LOOP_RATE_HZ: f64 = 1e9 / LOOP_PERIOD_NS as f64;
/// Vision is "healthy" in SYS_STATUS while a pose arrived within this, ns.
pub const VISION_OK_NS: u64 = 500_000_000;

/// The [`TelemetryConfig`] of `[telemetry]`, with the command-signing key
/// read from `telemetry.signing_key_file` when set.
///
/// # Errors
/// An unparsable address (normally caught by the configuration validation),
/// or an unreadable, malformed or too-open key file (the error names the file).
pub fn telemetry_config(cfg: &StackConfig) -> anyhow::Result<TelemetryConfig> {
    let t = &cfg.telemetry;
    let target = kestrel_config::links::socket_addr("telemetry.target", &t.target)?;
    let bind = kestrel_config::links::socket_addr("telemetry.bind", &t.bind)?;
    let mut c = TelemetryConfig::new(target, bind);
    c.system_id = t.system_id;
    c.component_id = t.component_id;
    c.rates = TelemetryRates {
        heartbeat_hz: t.heartbeat_hz,
        attitude_hz: t.attitude_hz,
        position_hz: t.position_hz,
        sys_status_hz: t.sys_status_hz,
    };
    c.allowed_gcs_system_ids = t.allowed_gcs_system_ids.clone();
    c.allowed_gcs_component_ids = t.allowed_gcs_component_ids.clone();
    if let Some(path) = &t.signing_key_file {
        c.signing_key = Some(
            SigningKey::from_file(path)
                .with_context(|| format!("telemetry.signing_key_file {}", path.display()))?,
        );
    }
    Ok(c)
}

/// The operator-command policy (moved to `kestrel_mavlink::policy`, issue 12).
pub use kestrel_mavlink::policy::{Action, CommandPolicy};

/// Run the telemetry process until stopped.
///
/// # Errors
/// Socket or bus errors.
pub fn run(ctx: &mut Ctx) -> anyhow::Result<()> {
    let mut link = Telemetry::new(telemetry_config(&ctx.cfg)?)
        .context("telemetry: cannot open the MAVLink link")?;
    tracing::info!(
        bind = %link.local_addr(),
        target = %ctx.cfg.telemetry.target,
        signed = link.signing_enabled(),
        "telemetry: MAVLink link up"
    );
    let policy = CommandPolicy::from_config(&ctx.cfg);
    let mut truth = ctx.bus.subscriber_with_buffer::<PlantTruth>(16)?;
    let mut command = ctx.bus.subscriber_with_buffer::<ActuatorCommand>(16)?;
    let mut pose = ctx.bus.subscriber_with_buffer::<PoseSample>(8)?;
    let mut status = ctx.bus.subscriber_with_buffer::<ProcessStatus>(32)?;
    let mut applied = ctx.bus.subscriber_on::<PositionSetpoint>("applied")?;
    let mut request = ctx.bus.publisher::<PositionSetpoint>()?;
    let mut land_request = ctx
        .bus
        .publisher_on::<PositionSetpoint>(kestrel_nodes::guidance::LAND_REQUEST_TOPIC)?;
    // Armed before the last poll: a LAND in progress ends at the disarm.
    let mut was_armed = false;
    let mut yaw_d = ctx.cfg.guidance.yaw_deg.to_radians();
    let mut input = TelemetryInput {
        quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        mode: mode::STARTING,
        ..TelemetryInput::default()
    };
    let mut have_state = false;
    let mut hardware = false;
    let mut last_pose_ns: Option<u64> = None;
    // Per flight process: last mode and failsafe count seen (for STATUSTEXT).
    let mut modes = [mode::STARTING; 4];
    let mut failsafes = [0u64; 4];
    ctx.status.mode = mode::NORMAL;
    ctx.status.publish(now_ns());
    let mut next = now_ns();
    loop {
        if ctx.stopping() || kestrel_bus::termination_requested() {
            return Ok(());
        }
        let now = now_ns();
        while let Some(t) = truth.receive()? {
            // Hardware (io.backend = "linux") has no ground truth: its PlantTruth carries
            // no state (all-zero quaternion); report the estimate and the poses instead.
            hardware = !kestrel_nodes::has_ground_truth(&t);
            if hardware {
                continue;
            }
            input.position_m = t.position_m;
            input.velocity_mps = t.velocity_mps;
            input.quaternion_wxyz = t.quaternion_wxyz;
            input.angular_rate_rps = t.angular_rate_rps;
            have_state = true;
        }
        while let Some(c) = command.receive()? {
            input.armed = c.armed != 0;
            if hardware && c.attitude_wxyz.iter().any(|v| *v != 0.0) {
                input.quaternion_wxyz = c.attitude_wxyz;
                input.angular_rate_rps = c.angular_rate_rps;
                have_state = true;
            }
        }
        while let Some(p) = pose.receive()? {
            last_pose_ns = Some(p.receive_ns.max(p.header.stamp_ns));
            if hardware {
                input.position_m = p.position_m;
            }
        }
        while let Some(a) = applied.receive()? {
            yaw_d = a.yaw_rad;
        }
        while let Some(s) = status.receive()? {
            let Ok(i) = usize::try_from(s.process) else {
                continue;
            };
            if i >= modes.len() {
                continue;
            }
            let name = process_id::name(s.process);
            if s.mode == mode::FAILSAFE && modes[i] != mode::FAILSAFE
                || s.failsafe_events > failsafes[i]
            {
                let text = format!("{name} FAILSAFE {}", s.last_error());
                link.push_event(Severity::Critical, &text);
            } else if s.mode != mode::FAILSAFE && modes[i] == mode::FAILSAFE {
                link.push_event(Severity::Info, &format!("{name} failsafe cleared"));
            }
            modes[i] = s.mode;
            failsafes[i] = failsafes[i].max(s.failsafe_events);
        }
        input.mode = if modes.contains(&mode::FAILSAFE) {
            mode::FAILSAFE
        } else {
            modes.iter().copied().min().unwrap_or(mode::STARTING)
        };
        // Real time: any pose within VISION_OK_NS; lockstep stamps are
        // simulated ns, then only the vision status counts.
        let fresh =
            ctx.lockstep || last_pose_ns.is_some_and(|t| now.saturating_sub(t) < VISION_OK_NS);
        input.vision_ok = fresh && modes[process_id::VISION as usize] != mode::FAILSAFE;

        let position = have_state.then_some(input.position_m);
        let armed = input.armed;
        let mut actions: [Option<Action>; 4] = [None; 4];
        let mut n_actions = 0usize;
        let mut denied: Option<String> = None;
        let accepted = link.poll_commands(now, |cmd| {
            let (decision, action) = policy.decide(cmd, position, yaw_d, armed, now);
            if action != Action::None {
                if n_actions < actions.len() {
                    actions[n_actions] = Some(action);
                    n_actions += 1;
                } else {
                    return CommandDecision::Deny("too many commands at once".into());
                }
            }
            if let CommandDecision::Deny(r) = &decision {
                denied = Some(r.clone());
            }
            decision
        });
        for action in actions.iter().flatten() {
            match action {
                Action::Publish(sp) => {
                    request.publish(sp)?;
                    yaw_d = sp.yaw_rad;
                    tracing::info!(
                        x = sp.position_m[0],
                        y = sp.position_m[1],
                        z = sp.position_m[2],
                        yaw_rad = sp.yaw_rad,
                        "telemetry: operator setpoint"
                    );
                }
                Action::Land(sp) => {
                    land_request.publish(sp)?;
                    link.push_event(
                        Severity::Info,
                        &format!(
                            "LAND in progress: descending at {:.2} m/s",
                            ctx.cfg.failsafe.descent_rate_mps
                        ),
                    );
                    tracing::info!(
                        x = sp.position_m[0],
                        y = sp.position_m[1],
                        "telemetry: operator LAND"
                    );
                }
                Action::None => {}
            }
        }
        // A LAND in progress ends with the disarm at the touchdown: final
        // COMMAND_ACK ACCEPTED and a STATUSTEXT.
        if was_armed && !input.armed && link.command_in_progress() {
            let text = format!(
                "LAND: touchdown at z = {:.2} m, disarmed",
                input.position_m[2]
            );
            link.finish_command(true, &text);
            tracing::info!("telemetry: {text}");
        }
        was_armed = input.armed;
        ctx.status.rate_events += accepted.len() as u64;
        if let Some(r) = denied {
            ctx.status.rejected += 1;
            ctx.status.set_last(&format!("denied: {r}"));
            tracing::warn!(reason = %r, "telemetry: operator command denied");
        }
        link.update(now, &input);
        let c = link.counters();
        // Refused commands plus frames dropped by the signing check.
        let refused = c.rejected + link.frame_rejects().signing_total();
        ctx.status.rejected = ctx.status.rejected.max(refused);
        ctx.status.loops += 1;
        ctx.status.poll(now);
        next += LOOP_PERIOD_NS;
        let now = now_ns();
        if next > now {
            std::thread::sleep(std::time::Duration::from_nanos(next - now));
        } else {
            next = now;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(extra: &str) -> StackConfig {
        let base = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/sitl.toml"
        ))
        .unwrap();
        kestrel_config::parse(&format!("{base}\n{extra}"), "test").unwrap()
    }

    #[test]
    fn signing_key_file_is_loaded_at_start_and_errors_name_it() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let key = dir.path().join("gcs.key");
        std::fs::write(&key, "ab".repeat(32)).unwrap();
        let with_key = |path: &std::path::Path| {
            cfg(&format!(
                "[telemetry]\nsigning_key_file = \"{}\"\nallowed_gcs_component_ids = [190]\n",
                path.display()
            ))
        };
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = format!("{:#}", telemetry_config(&with_key(&key)).unwrap_err());
        assert!(e.contains("telemetry.signing_key_file"), "{e}");
        assert!(e.contains(&key.display().to_string()), "{e}");
        assert!(e.contains("0644"), "{e}");
        let missing = dir.path().join("missing.key");
        let e = format!("{:#}", telemetry_config(&with_key(&missing)).unwrap_err());
        assert!(e.contains(&missing.display().to_string()), "{e}");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let c = telemetry_config(&with_key(&key)).unwrap();
        assert_eq!(c.signing_key, Some(SigningKey([0xab; 32])));
        assert_eq!(c.allowed_gcs_component_ids, vec![190]);
        assert!(telemetry_config(&cfg("")).unwrap().signing_key.is_none());
    }
}
