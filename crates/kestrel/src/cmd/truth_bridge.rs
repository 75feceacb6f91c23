//! `kestrel __truth-bridge --target IP:PORT [--config F] [--instance N]
//! [--rate-hz R] [--frame ned|enu] [--sysid S] [--compid C] [--hostile-every K]
//! [--duration-s S]` (hidden, for tests and demos): an *external* MAVLink pose
//! sender standing in for a motion-capture system. It subscribes to
//! `PlantTruth` on the stack's bus and sends ATT_POS_MOCAP (MAVLink 2) with
//! the newest truth to `--target` (the vision process's
//! `vision.mavlink.bind`) at `--rate-hz`, in `--frame` (ENU: position
//! (y, x, −z), attitude FLU → ENU), `time_usec` = the truth's
//! `CLOCK_MONOTONIC` stamp in µs.
//!
//! `--hostile-every K`: every K-th period also sends, in one burst: a
//! truncated frame, a frame with a corrupted CRC, the pose from system id
//! `sysid + 100` (must not be allowed), a pose with NaN x, garbage bytes, and
//! 20 duplicates of the pose (flood; stale after the first).
//!
//! It stops on SIGINT/SIGTERM or after `--duration-s` wall-clock seconds and
//! prints one JSON line `{"sent": N, "hostile_bursts": M}`.

use anyhow::Context;
use kestrel_bus::msg::PlantTruth;
use kestrel_bus::{Bus, BusOptions, now_ns};
use kestrel_mavlink::frames::{
    BodyFrame, WorldFrame, position_from_kestrel, quaternion_from_kestrel,
};
use kestrel_mavlink::mavlink::dialects::common::{ATT_POS_MOCAP_DATA, MavMessage};
use kestrel_mavlink::mavlink::{MavHeader, MavlinkVersion};
use kestrel_mavlink::wire::encode_frame;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;

/// Frame convention of the sent poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BridgeFrame {
    /// North, east, down; body FRD (Kestrel's own).
    Ned,
    /// East, north, up; body FLU (ROS).
    Enu,
}

/// Arguments of `kestrel __truth-bridge`.
#[derive(Debug, clap::Args)]
pub struct TruthBridgeArgs {
    /// Where to send the poses (the vision process's `vision.mavlink.bind`).
    #[arg(long, value_name = "IP:PORT")]
    pub target: SocketAddr,
    /// Configuration whose `stack.instance` / `stack.root_dir` locate the bus.
    #[arg(long, value_name = "FILE", default_value = "config/sitl.toml")]
    pub config: PathBuf,
    /// Override the bus instance of --config.
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Send rate, Hz.
    #[arg(long, default_value_t = 100.0, value_name = "HZ")]
    pub rate_hz: f64,
    /// Frame convention of the sent poses.
    #[arg(long, value_enum, default_value = "ned")]
    pub frame: BridgeFrame,
    /// Our MAVLink system id.
    #[arg(long, default_value_t = 1)]
    pub sysid: u8,
    /// Our MAVLink component id (197 = visual-inertial odometry).
    #[arg(long, default_value_t = 197)]
    pub compid: u8,
    /// Every K-th period also send a burst of malformed/hostile packets (0 = never).
    #[arg(long, default_value_t = 0, value_name = "K")]
    pub hostile_every: u64,
    /// Stop after this many wall-clock seconds (default: until signalled).
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
}

#[allow(clippy::needless_update)]
fn mocap(t: &PlantTruth, world: WorldFrame, body: BodyFrame, nan: bool) -> MavMessage {
    let p = position_from_kestrel(t.position_m, world);
    let q = quaternion_from_kestrel(t.quaternion_wxyz, world, body);
    MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
        time_usec: t.header.stamp_ns / 1000,
        q: q.map(|c| c as f32),
        x: if nan { f32::NAN } else { p[0] as f32 },
        y: p[1] as f32,
        z: p[2] as f32,
        ..Default::default()
    })
}

/// Run the bridge.
///
/// # Errors
/// Bad arguments, bus or socket errors.
pub fn run(args: &TruthBridgeArgs) -> anyhow::Result<()> {
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 10_000.0) {
        anyhow::bail!("--rate-hz = {}: must be in (0, 10000]", args.rate_hz);
    }
    let cfg = kestrel_config::load(&args.config)?;
    let instance = args.instance.clone().unwrap_or(cfg.stack.instance.clone());
    let mut options = BusOptions::new(instance.clone(), "truth-bridge");
    if let Some(dir) = &cfg.stack.root_dir {
        options = options.with_root_dir(dir.clone());
    }
    let bus = Bus::open(&options)
        .with_context(|| format!("cannot open the bus of instance {instance:?}"))?;
    let mut truth = bus.subscriber_with_buffer::<PlantTruth>(16)?;
    let bind: SocketAddr = if args.target.is_ipv4() {
        "127.0.0.1:0".parse()?
    } else {
        "[::1]:0".parse()?
    };
    let socket = UdpSocket::bind(bind).context("cannot bind the bridge socket")?;
    let (world, body) = match args.frame {
        BridgeFrame::Ned => (WorldFrame::Ned, BodyFrame::Frd),
        BridgeFrame::Enu => (WorldFrame::Enu, BodyFrame::Flu),
    };
    let period_ns = (1e9 / args.rate_hz).round() as u64;
    let start = now_ns();
    let end = args
        .duration_s
        .map(|s| start.saturating_add((s.max(0.0) * 1e9) as u64));
    let mut newest: Option<PlantTruth> = None;
    let mut last_sent_stamp = 0u64;
    let (mut sent, mut bursts, mut k) = (0u64, 0u64, 0u64);
    let mut seq = 0u8;
    let mut buf = [0u8; 280];
    let mut next = start;
    loop {
        if kestrel_bus::termination_requested() || end.is_some_and(|e| now_ns() >= e) {
            break;
        }
        while let Some(t) = truth.receive()? {
            newest = Some(t);
        }
        if let Some(t) = newest
            && t.header.stamp_ns != last_sent_stamp
        {
            last_sent_stamp = t.header.stamp_ns;
            let mut header = |sys: u8| {
                seq = seq.wrapping_add(1);
                MavHeader {
                    system_id: u32::from(sys),
                    component_id: args.compid,
                    sequence: seq,
                }
            };
            let h = header(args.sysid);
            let frame = encode_frame(
                &mut buf,
                MavlinkVersion::V2,
                h,
                &mocap(&t, world, body, false),
            )
            .to_vec();
            let _ = socket.send_to(&frame, args.target);
            sent += 1;
            k += 1;
            if args.hostile_every > 0 && k.is_multiple_of(args.hostile_every) {
                bursts += 1;
                let _ = socket.send_to(&frame[..frame.len() - 5], args.target);
                let mut bad = frame.clone();
                if let Some(b) = bad.last_mut() {
                    *b ^= 0xFF;
                }
                let _ = socket.send_to(&bad, args.target);
                let h = header(args.sysid.wrapping_add(100));
                let other = encode_frame(
                    &mut buf,
                    MavlinkVersion::V2,
                    h,
                    &mocap(&t, world, body, false),
                )
                .to_vec();
                let _ = socket.send_to(&other, args.target);
                let h = header(args.sysid);
                let nan = encode_frame(
                    &mut buf,
                    MavlinkVersion::V2,
                    h,
                    &mocap(&t, world, body, true),
                )
                .to_vec();
                let _ = socket.send_to(&nan, args.target);
                let _ = socket.send_to(b"\xfd\x00garbage\x00\x01\x02", args.target);
                for _ in 0..20 {
                    let _ = socket.send_to(&frame, args.target);
                }
            }
        }
        next += period_ns;
        let now = now_ns();
        if next > now {
            std::thread::sleep(std::time::Duration::from_nanos(next - now));
        } else {
            next = now;
        }
    }
    println!("{{\"sent\": {sent}, \"hostile_bursts\": {bursts}}}");
    Ok(())
}
