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
//! in simulation); armed = `ActuatorCommand.armed`; HEARTBEAT `custom_mode` =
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
//! - SET_POSITION_TARGET_LOCAL_NED (position + optional yaw,
//!   MAV_FRAME_LOCAL_NED): the `kestrel goto` checks (finite, |coordinate| ≤
//!   [`crate::cmd::goto::MAX_ABS_POSITION_M`]) and the flight volume
//!   `[geofence]` (`kestrel_nodes::SetpointGate`); accepted → a
//!   `PositionSetpoint` (yaw ignored → keep the current ψd); refused →
//!   STATUSTEXT with the reason (SET_POSITION_TARGET has no ACK in MAVLink).
//! - MAV_CMD_NAV_LAND: a `PositionSetpoint` straight below the vehicle on the
//!   ground (`plant.ground_z_m`, else the floor of the flight volume
//!   `geofence.max_m[2]`, e3 down), current ψd: ACCEPTED if inside the
//!   geofence, else DENIED. The motors stay armed (Kestrel has no disarm
//!   request on the bus).
//! - MAV_CMD_COMPONENT_ARM_DISARM: DENIED (the stack arms itself at start and
//!   disarms when `kestrel fly` stops it; there is no arm/disarm request on the
//!   bus), except "arm" while already armed: ACCEPTED (nothing to do).

use super::Ctx;
use crate::cmd::goto::MAX_ABS_POSITION_M;
use anyhow::Context;
use kestrel_bus::msg::{
    ActuatorCommand, Header, PlantTruth, PoseSample, PositionSetpoint, ProcessStatus, mode,
    process_id,
};
use kestrel_bus::now_ns;
use kestrel_config::StackConfig;
use kestrel_mavlink::{
    CommandDecision, OperatorCommand, Severity, SigningKey, Telemetry, TelemetryConfig,
    TelemetryInput, TelemetryRates,
};
use kestrel_nodes::validate::SetpointGate;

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

/// Operator-command policy of the telemetry process (pure: unit-testable).
#[derive(Debug, Clone)]
pub struct CommandPolicy {
    gate: SetpointGate,
    ground_z_m: f64,
}

/// What a decided command turns into.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Publish this setpoint (χd inertial NED, m; ψd rad).
    Publish(PositionSetpoint),
    /// Nothing to publish (e.g. arm while armed).
    None,
}

impl CommandPolicy {
    /// The policy of `cfg`: its `[geofence]` and its landing height
    /// (`plant.ground_z_m`, else `geofence.max_m[2]`), m, e3 down.
    pub fn from_config(cfg: &StackConfig) -> Self {
        Self {
            gate: SetpointGate::from_config(cfg),
            ground_z_m: cfg.plant.ground_z_m.unwrap_or(cfg.geofence.max_m[2]),
        }
    }

    /// Landing height, m (e3 down).
    pub fn ground_z_m(&self) -> f64 {
        self.ground_z_m
    }

    /// Decide `cmd` given the vehicle position `position_m` (NED, m; `None`
    /// before the first state), the current ψd `yaw_rad` and `armed`.
    pub fn decide(
        &self,
        cmd: &OperatorCommand,
        position_m: Option<[f64; 3]>,
        yaw_rad: f64,
        armed: bool,
        now: u64,
    ) -> (CommandDecision, Action) {
        let setpoint = |p: [f64; 3], yaw: f64| PositionSetpoint {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            position_m: p,
            yaw_rad: yaw,
        };
        let check = |sp: &PositionSetpoint| -> Result<(), String> {
            for (i, v) in sp.position_m.iter().enumerate() {
                if !v.is_finite() || v.abs() > MAX_ABS_POSITION_M {
                    return Err(format!(
                        "axis {i} = {v}: |coordinate| must be <= {MAX_ABS_POSITION_M} m"
                    ));
                }
            }
            if !sp.yaw_rad.is_finite() {
                return Err("yaw is not finite".into());
            }
            match self.gate.check(sp) {
                Some(r) => Err(format!("outside the flight volume: {}", r.reason())),
                None => Ok(()),
            }
        };
        match *cmd {
            OperatorCommand::SetPosition {
                position_m: p,
                yaw_rad: y,
            } => {
                let yaw = y.map_or(yaw_rad, wrap_pi);
                let sp = setpoint(p, yaw);
                match check(&sp) {
                    Ok(()) => (CommandDecision::Accept, Action::Publish(sp)),
                    Err(e) => (CommandDecision::Deny(e), Action::None),
                }
            }
            OperatorCommand::Land => {
                let Some(p) = position_m else {
                    return (
                        CommandDecision::Deny("no vehicle state yet".into()),
                        Action::None,
                    );
                };
                let sp = setpoint([p[0], p[1], self.ground_z_m], yaw_rad);
                match check(&sp) {
                    Ok(()) => (CommandDecision::Accept, Action::Publish(sp)),
                    Err(e) => (CommandDecision::Deny(format!("land: {e}")), Action::None),
                }
            }
            OperatorCommand::Arm { .. } if armed => (CommandDecision::Accept, Action::None),
            OperatorCommand::Arm { .. } => (
                CommandDecision::Deny("arm: the stack arms itself at start".into()),
                Action::None,
            ),
            OperatorCommand::Disarm { .. } => (
                CommandDecision::Deny("disarm unsupported: stop kestrel fly".into()),
                Action::None,
            ),
        }
    }
}

/// ψ wrapped into (−π, π], rad.
fn wrap_pi(y: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut w = y % t;
    if w <= -std::f64::consts::PI {
        w += t;
    } else if w > std::f64::consts::PI {
        w -= t;
    }
    w
}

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
    let mut yaw_d = ctx.cfg.guidance.yaw_deg.to_radians();
    let mut input = TelemetryInput {
        quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        mode: mode::STARTING,
        ..TelemetryInput::default()
    };
    let mut have_state = false;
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
            input.position_m = t.position_m;
            input.velocity_mps = t.velocity_mps;
            input.quaternion_wxyz = t.quaternion_wxyz;
            input.angular_rate_rps = t.angular_rate_rps;
            have_state = true;
        }
        while let Some(c) = command.receive()? {
            input.armed = c.armed != 0;
        }
        while let Some(p) = pose.receive()? {
            last_pose_ns = Some(p.receive_ns.max(p.header.stamp_ns));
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
        let mut actions: [Option<PositionSetpoint>; 4] = [None; 4];
        let mut n_actions = 0usize;
        let mut denied: Option<String> = None;
        let accepted = link.poll_commands(now, |cmd| {
            let (decision, action) = policy.decide(cmd, position, yaw_d, armed, now);
            if let Action::Publish(sp) = action {
                if n_actions < actions.len() {
                    actions[n_actions] = Some(sp);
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
        for sp in actions.iter().flatten() {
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
    fn setpoints_follow_the_goto_checks_and_the_geofence() {
        let c = cfg("[geofence]\nmin_m = [-10.0, -10.0, -10.0]\nmax_m = [10.0, 10.0, 3.0]\n");
        let p = CommandPolicy::from_config(&c);
        let inside = OperatorCommand::SetPosition {
            position_m: [1.0, 2.0, -1.0],
            yaw_rad: Some(4.0),
        };
        let (d, a) = p.decide(&inside, None, 0.3, true, 7);
        assert_eq!(d, CommandDecision::Accept);
        let Action::Publish(sp) = a else {
            panic!("no setpoint")
        };
        assert_eq!(sp.position_m, [1.0, 2.0, -1.0]);
        assert!((sp.yaw_rad - (4.0 - std::f64::consts::TAU)).abs() < 1e-12);
        assert_eq!(sp.header.stamp_ns, 7);
        let keep_yaw = OperatorCommand::SetPosition {
            position_m: [0.0; 3],
            yaw_rad: None,
        };
        let (_, a) = p.decide(&keep_yaw, None, 0.3, true, 0);
        assert_eq!(a.clone_yaw(), Some(0.3));
        for bad in [[20.0, 0.0, 0.0], [0.0, 0.0, 5.0], [f64::NAN, 0.0, 0.0]] {
            let cmd = OperatorCommand::SetPosition {
                position_m: bad,
                yaw_rad: None,
            };
            let (d, a) = p.decide(&cmd, None, 0.0, true, 0);
            assert!(matches!(d, CommandDecision::Deny(_)), "{bad:?}");
            assert_eq!(a, Action::None);
        }
    }

    #[test]
    fn land_goes_straight_down_to_the_ground_or_the_fence_floor() {
        let c = cfg("[geofence]\nmin_m = [-10.0, -10.0, -10.0]\nmax_m = [10.0, 10.0, 3.0]\n");
        let p = CommandPolicy::from_config(&c);
        assert_eq!(p.ground_z_m(), c.plant.ground_z_m.unwrap_or(3.0));
        let (d, a) = p.decide(&OperatorCommand::Land, Some([1.5, -2.0, 0.5]), 0.2, true, 1);
        assert_eq!(d, CommandDecision::Accept);
        let Action::Publish(sp) = a else {
            panic!("no setpoint")
        };
        assert_eq!(sp.position_m, [1.5, -2.0, p.ground_z_m()]);
        assert_eq!(sp.yaw_rad, 0.2);
        let (d, _) = p.decide(&OperatorCommand::Land, None, 0.0, true, 1);
        assert!(matches!(d, CommandDecision::Deny(_)));
        let (d, _) = p.decide(&OperatorCommand::Land, Some([50.0, 0.0, 0.0]), 0.0, true, 1);
        assert!(matches!(d, CommandDecision::Deny(_)), "outside the fence");
    }

    #[test]
    fn arm_disarm_policy() {
        let p = CommandPolicy::from_config(&cfg(""));
        let arm = OperatorCommand::Arm { force: false };
        let disarm = OperatorCommand::Disarm { force: true };
        assert_eq!(
            p.decide(&arm, None, 0.0, true, 0).0,
            CommandDecision::Accept
        );
        assert!(matches!(
            p.decide(&arm, None, 0.0, false, 0).0,
            CommandDecision::Deny(_)
        ));
        assert!(matches!(
            p.decide(&disarm, None, 0.0, true, 0).0,
            CommandDecision::Deny(_)
        ));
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

    impl Action {
        fn clone_yaw(&self) -> Option<f64> {
            match self {
                Action::Publish(sp) => Some(sp.yaw_rad),
                Action::None => None,
            }
        }
    }
}
