//! MAVLink v1/v2 framing of one UDP datagram, with every failure classified.
//!
//! The `mavlink` crate's stream reader resynchronises silently on a bad CRC,
//! which would hide exactly what the ingest must count; so this module reads
//! the fixed frame header itself (lengths, flags, ids), then uses the crate's
//! CRC (`calculate_crc` with the dialect's CRC_EXTRA) and its payload parser
//! (`MavMessage::parse`, which also handles MAVLink 2 trailing-zero truncation).

use mavlink::dialects::common::MavMessage;
use mavlink::{MavlinkVersion, Message};

/// Why a frame, packet or value was dropped. Each variant has its own counter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Reject {
    /// The datagram ends before the frame its header announces (or is empty).
    #[error("truncated frame: need {needed} bytes, have {have}")]
    Truncated {
        /// Bytes the header announces, including header and CRC.
        needed: usize,
        /// Bytes present.
        have: usize,
    },
    /// The checksum does not match (corruption or a different dialect).
    #[error("bad CRC on message id {msg_id}")]
    BadCrc {
        /// MAVLink message id.
        msg_id: u32,
    },
    /// Not a MAVLink frame (bad start byte, unknown incompatibility flags) or
    /// a payload the dialect cannot decode (e.g. an invalid enum value).
    #[error("parse error: {0}")]
    ParseError(String),
    /// Sender system/component id not in the allow-list.
    #[error("sender {system_id}/{component_id} not allowed")]
    UnknownSystem {
        /// Sender system id.
        system_id: u8,
        /// Sender component id.
        component_id: u8,
    },
    /// A well-formed message this receiver does not use.
    #[error("unsupported message id {msg_id}")]
    UnsupportedMessage {
        /// MAVLink message id.
        msg_id: u32,
    },
    /// Decoded, but a value is unusable (NaN, out of range, not unit, bad frame).
    #[error("bad values: {0}")]
    BadValues(&'static str),
    /// Older than the allowed age, or not newer than the last accepted pose.
    #[error("stale pose: age {age_ns} ns")]
    Stale {
        /// Age of the capture time at receipt, ns (0 when out of order).
        age_ns: u64,
    },
    /// Faster than the configured maximum pose rate (flood protection).
    #[error("rate limited")]
    RateLimited,
    /// Signing is required and the frame is unsigned, MAVLink 1, or its
    /// signature / signature timestamp does not verify.
    #[error("bad or missing signature")]
    BadSignature,
}

/// MAVLink 1 start byte.
pub const STX_V1: u8 = 0xFE;
/// MAVLink 2 start byte.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
pub const IFLAG_SIGNED: u8 = 0x01;
/// Length of a MAVLink 2 signature block, bytes.
pub const SIGNATURE_LEN: usize = 13;

/// One decoded frame.
#[derive(Debug, Clone)]
pub struct ParsedFrame {
    /// Protocol version the frame was sent with.
    pub version: MavlinkVersion,
    /// Sender system id.
    pub system_id: u8,
    /// Sender component id.
    pub component_id: u8,
    /// Packet sequence number (wraps at 256).
    pub sequence: u8,
    /// Whether the frame carried a MAVLink 2 signature (not verified here).
    pub signed: bool,
    /// The decoded message.
    pub message: MavMessage,
}

/// Split the first frame off `bytes`: returns it with the number of bytes it
/// occupied (so a datagram holding several frames can be walked).
///
/// `supported(msg_id)` selects the messages the caller uses; any other id is
/// [`Reject::UnsupportedMessage`] without CRC check (its CRC_EXTRA may be
/// unknown). On `Err` the caller should drop the rest of the datagram,
/// except after `UnsupportedMessage`, which reports its length through
/// [`frame_len`].
pub fn parse_frame(
    bytes: &[u8],
    supported: impl Fn(u32) -> bool,
) -> Result<(ParsedFrame, usize), Reject> {
    let (version, len, hdr) = frame_layout(bytes)?;
    let payload_len = usize::from(bytes[1]);
    let msg_id = match version {
        MavlinkVersion::V1 => u32::from(bytes[5]),
        MavlinkVersion::V2 => u32::from_le_bytes([bytes[7], bytes[8], bytes[9], 0]),
    };
    if !supported(msg_id) {
        return Err(Reject::UnsupportedMessage { msg_id });
    }
    let crc_at = hdr + payload_len;
    let crc = u16::from_le_bytes([bytes[crc_at], bytes[crc_at + 1]]);
    if crc != mavlink::calculate_crc(&bytes[1..crc_at], MavMessage::extra_crc(msg_id)) {
        return Err(Reject::BadCrc { msg_id });
    }
    let payload = &bytes[hdr..crc_at];
    let message = MavMessage::parse(version, msg_id, payload)
        .map_err(|e| Reject::ParseError(e.to_string()))?;
    let (sequence, system_id, component_id, signed) = match version {
        MavlinkVersion::V1 => (bytes[2], bytes[3], bytes[4], false),
        MavlinkVersion::V2 => (bytes[4], bytes[5], bytes[6], bytes[2] & IFLAG_SIGNED != 0),
    };
    Ok((
        ParsedFrame {
            version,
            system_id,
            component_id,
            sequence,
            signed,
            message,
        },
        len,
    ))
}

/// Total length in bytes of the frame at the start of `bytes` (header,
/// payload, CRC and signature), or why it cannot be framed.
pub fn frame_len(bytes: &[u8]) -> Result<usize, Reject> {
    frame_layout(bytes).map(|(_, len, _)| len)
}

/// (version, total frame length, header length incl. start byte).
fn frame_layout(bytes: &[u8]) -> Result<(MavlinkVersion, usize, usize), Reject> {
    let Some(&stx) = bytes.first() else {
        return Err(Reject::Truncated { needed: 1, have: 0 });
    };
    let (version, hdr) = match stx {
        STX_V1 => (MavlinkVersion::V1, 6),
        STX_V2 => (MavlinkVersion::V2, 10),
        other => return Err(Reject::ParseError(format!("bad start byte 0x{other:02x}"))),
    };
    if bytes.len() < hdr {
        return Err(Reject::Truncated {
            needed: hdr + 2,
            have: bytes.len(),
        });
    }
    let mut len = hdr + usize::from(bytes[1]) + 2;
    if version == MavlinkVersion::V2 {
        let flags = bytes[2];
        if flags & !IFLAG_SIGNED != 0 {
            return Err(Reject::ParseError(format!(
                "unsupported incompatibility flags 0x{flags:02x}"
            )));
        }
        if flags & IFLAG_SIGNED != 0 {
            len += SIGNATURE_LEN;
        }
    }
    if bytes.len() < len {
        return Err(Reject::Truncated {
            needed: len,
            have: bytes.len(),
        });
    }
    Ok((version, len, hdr))
}

/// Serialise `message` as one MAVLink frame into `out` (no allocation);
/// returns the frame bytes. Used by the telemetry link and by tests.
pub fn encode_frame<'a>(
    out: &'a mut [u8; 280],
    version: MavlinkVersion,
    header: mavlink::MavHeader,
    message: &MavMessage,
) -> &'a [u8] {
    match version {
        MavlinkVersion::V1 => {
            let mut raw = mavlink::MAVLinkV1MessageRaw::new();
            raw.serialize_message(header, message);
            let b = raw.raw_bytes();
            out[..b.len()].copy_from_slice(b);
            &out[..b.len()]
        }
        MavlinkVersion::V2 => {
            let mut raw = mavlink::MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, message);
            let b = raw.raw_bytes();
            out[..b.len()].copy_from_slice(b);
            &out[..b.len()]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, TIMESYNC_DATA};

    fn hdr() -> mavlink::MavHeader {
        mavlink::MavHeader {
            system_id: 7,
            component_id: 9,
            sequence: 42,
        }
    }

    #[test]
    fn round_trip_v1_and_v2() {
        for v in [MavlinkVersion::V1, MavlinkVersion::V2] {
            let msg = MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 5,
                ts1: -3,
                ..Default::default()
            });
            let mut buf = [0u8; 280];
            let bytes = encode_frame(&mut buf, v, hdr(), &msg).to_vec();
            let (f, n) = parse_frame(&bytes, |_| true).unwrap();
            assert_eq!(n, bytes.len());
            assert_eq!(f.version, v);
            assert_eq!((f.system_id, f.component_id, f.sequence), (7, 9, 42));
            match f.message {
                MavMessage::TIMESYNC(d) => assert_eq!((d.tc1, d.ts1), (5, -3)),
                other => panic!("wrong message {other:?}"),
            }
        }
    }

    #[test]
    fn every_truncation_is_truncated() {
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        for v in [MavlinkVersion::V1, MavlinkVersion::V2] {
            let mut buf = [0u8; 280];
            let bytes = encode_frame(&mut buf, v, hdr(), &msg).to_vec();
            for cut in 0..bytes.len() {
                let r = parse_frame(&bytes[..cut], |_| true);
                assert!(
                    matches!(r, Err(Reject::Truncated { .. })),
                    "cut {cut}: {r:?}"
                );
            }
        }
    }

    #[test]
    fn every_single_bit_flip_in_payload_or_crc_is_bad_crc() {
        let msg = MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 123_456_789,
            ts1: 987_654_321,
            ..Default::default()
        });
        let mut buf = [0u8; 280];
        let bytes = encode_frame(&mut buf, MavlinkVersion::V2, hdr(), &msg).to_vec();
        for i in 10..bytes.len() {
            for bit in 0..8 {
                let mut b = bytes.clone();
                b[i] ^= 1 << bit;
                let r = parse_frame(&b, |_| true);
                assert!(
                    matches!(r, Err(Reject::BadCrc { .. })),
                    "byte {i} bit {bit}: {r:?}"
                );
            }
        }
    }

    #[test]
    fn garbage_and_flags() {
        assert!(matches!(
            parse_frame(&[0x55, 1, 2, 3], |_| true),
            Err(Reject::ParseError(_))
        ));
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let mut buf = [0u8; 280];
        let mut b = encode_frame(&mut buf, MavlinkVersion::V2, hdr(), &msg).to_vec();
        b[2] = 0x80;
        assert!(matches!(
            parse_frame(&b, |_| true),
            Err(Reject::ParseError(_))
        ));
        let b = encode_frame(&mut buf, MavlinkVersion::V2, hdr(), &msg).to_vec();
        assert!(matches!(
            parse_frame(&b, |id| id != 0),
            Err(Reject::UnsupportedMessage { msg_id: 0 })
        ));
        assert_eq!(frame_len(&b).unwrap(), b.len());
    }
}
