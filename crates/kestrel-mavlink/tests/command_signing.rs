//! MAVLink 2 signing of the ground-station command link, with frames built
//! by the `mavlink` crate: with a key, MAVLink 1, unsigned, wrongly signed and
//! replayed COMMAND_LONGs get no ACK and are counted per reason; a correctly
//! signed one is ACKed and the ACK (like the telemetry) is signed with the key.
#![cfg(feature = "signing")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_update)]

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use kestrel_mavlink::mavlink::dialects::common::{
    COMMAND_LONG_DATA, MavCmd, MavMessage, MavResult,
};
use kestrel_mavlink::mavlink::{
    self, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, SigningConfig, SigningData,
};
use kestrel_mavlink::{
    CommandDecision, CommandFrameRejects, OperatorCommand, SigningKey, Telemetry, TelemetryConfig,
    TelemetryInput,
};

const KEY: [u8; 32] = [0x5e; 32];
const WRONG: [u8; 32] = [0xa1; 32];

fn loopback() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

fn header(component_id: u8) -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id,
        sequence: 0,
    }
}

fn land() -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn unsigned(version: MavlinkVersion, msg: &MavMessage) -> Vec<u8> {
    let mut buf = [0u8; 280];
    kestrel_mavlink::wire::encode_frame(&mut buf, version, header(190), msg).to_vec()
}

fn signed(signer: &SigningData, component_id: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(header(component_id), msg);
    signer.sign_message(&mut raw);
    raw.raw_bytes().to_vec()
}

fn signer(key: [u8; 32]) -> SigningData {
    SigningData::from_config(SigningConfig::new(key, 0, true, false))
}

/// Verify a received frame with `key` (fresh replay state).
fn verifies(bytes: &[u8], key: [u8; 32]) -> bool {
    let mut buf = [0u8; mavlink::consts::MAX_FRAME_SIZE];
    buf[..bytes.len()].copy_from_slice(bytes);
    signer(key).verify_signature(&MAVLinkV2MessageRaw::from_bytes_unparsed(buf))
}

fn link(component_ids: Vec<u8>) -> (Telemetry, UdpSocket) {
    let gcs = UdpSocket::bind(loopback()).unwrap();
    let mut cfg = TelemetryConfig::new(gcs.local_addr().unwrap(), loopback());
    cfg.signing_key = Some(SigningKey(KEY));
    cfg.allowed_gcs_system_ids = vec![255];
    cfg.allowed_gcs_component_ids = component_ids;
    let tel = Telemetry::new(cfg).unwrap();
    assert!(tel.signing_enabled());
    gcs.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    (tel, gcs)
}

/// Poll until `datagrams` datagrams have been read in total; returns the accepted commands.
fn poll_until(tel: &mut Telemetry, datagrams: u64) -> Vec<OperatorCommand> {
    let mut accepted = Vec::new();
    for _ in 0..100_000 {
        accepted.extend(tel.poll_commands(0, |_| CommandDecision::Accept));
        if tel.counters().datagrams >= datagrams {
            return accepted;
        }
        std::thread::yield_now();
    }
    panic!("only {} datagrams arrived", tel.counters().datagrams);
}

/// Every frame that arrives at `gcs` until it is quiet for the read timeout.
fn received(gcs: &UdpSocket) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut buf = [0u8; 2048];
    while let Ok((n, _)) = gcs.recv_from(&mut buf) {
        out.push(buf[..n].to_vec());
    }
    out
}

#[test]
fn only_correctly_signed_commands_are_acked_and_the_ack_is_signed() {
    let (mut tel, gcs) = link(Vec::new());
    let to = tel.local_addr();
    let gcs_signer = signer(KEY);
    let good = signed(&gcs_signer, 190, &land());
    for bytes in [
        unsigned(MavlinkVersion::V2, &land()),
        unsigned(MavlinkVersion::V1, &land()),
        signed(&signer(WRONG), 190, &land()),
    ] {
        gcs.send_to(&bytes, to).unwrap();
    }
    assert!(poll_until(&mut tel, 3).is_empty());
    assert_eq!(
        *tel.frame_rejects(),
        CommandFrameRejects {
            unsigned: 1,
            mavlink1: 1,
            bad_signature: 1,
            ..CommandFrameRejects::default()
        }
    );
    assert_eq!(tel.counters().bad_frames, 3);
    assert_eq!(tel.counters().commands, 0);

    // The correctly signed LAND is accepted; the same frame replayed is not.
    gcs.send_to(&good, to).unwrap();
    gcs.send_to(&good, to).unwrap();
    assert_eq!(poll_until(&mut tel, 5), vec![OperatorCommand::Land]);
    assert_eq!(tel.frame_rejects().bad_signature, 2, "replay not refused");
    assert_eq!(tel.frame_rejects().signing_total(), 4);
    assert_eq!(tel.counters().acks_sent, 1);

    let frames = received(&gcs);
    assert_eq!(frames.len(), 1, "exactly one ACK expected");
    let (f, n) = kestrel_mavlink::wire::parse_frame(&frames[0], |_| true).unwrap();
    assert_eq!(n, frames[0].len());
    match f.message {
        MavMessage::COMMAND_ACK(a) => {
            assert_eq!(a.command, MavCmd::MAV_CMD_NAV_LAND);
            assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
        }
        other => panic!("expected COMMAND_ACK, got {other:?}"),
    }
    assert!(f.signed, "ACK not signed");
    assert!(verifies(&frames[0], KEY), "ACK signature does not verify");
    assert!(!verifies(&frames[0], WRONG));

    // Telemetry is signed too.
    tel.update(0, &TelemetryInput::default());
    let frames = received(&gcs);
    assert!(!frames.is_empty());
    for b in &frames {
        assert!(verifies(b, KEY), "telemetry frame not signed with the key");
    }
}

#[test]
fn signed_frames_from_a_component_not_allowed_are_refused() {
    let (mut tel, gcs) = link(vec![190]);
    let to = tel.local_addr();
    let gcs_signer = signer(KEY);
    gcs.send_to(&signed(&gcs_signer, 191, &land()), to).unwrap();
    gcs.send_to(&signed(&gcs_signer, 190, &land()), to).unwrap();
    assert_eq!(poll_until(&mut tel, 2), vec![OperatorCommand::Land]);
    assert_eq!(tel.frame_rejects().unknown_sender, 1);
    assert_eq!(tel.frame_rejects().signing_total(), 0);
    assert_eq!(tel.counters().acks_sent, 1);
}

#[test]
fn without_a_key_unsigned_commands_are_acked_unsigned() {
    let gcs = UdpSocket::bind(loopback()).unwrap();
    let mut tel =
        Telemetry::new(TelemetryConfig::new(gcs.local_addr().unwrap(), loopback())).unwrap();
    assert!(!tel.signing_enabled());
    gcs.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    gcs.send_to(&unsigned(MavlinkVersion::V2, &land()), tel.local_addr())
        .unwrap();
    assert_eq!(poll_until(&mut tel, 1), vec![OperatorCommand::Land]);
    let frames = received(&gcs);
    assert_eq!(frames.len(), 1);
    let (f, _) = kestrel_mavlink::wire::parse_frame(&frames[0], |_| true).unwrap();
    assert!(!f.signed);
}
