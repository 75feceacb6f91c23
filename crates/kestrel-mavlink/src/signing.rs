//! MAVLink 2 message signing shared by [`crate::PoseIngest`] and
//! [`crate::Telemetry`]: one verify path and one signed encoder over the
//! `mavlink` crate's `SigningData` (sha256_48 signature, 48-bit timestamp in
//! 10 µs units since 2015-01-01, per-stream replay protection keyed by
//! link id, system id and component id).
//!
//! Without feature `signing` a `FrameSigner` cannot be built (the config
//! validations refuse a key), so the fallbacks below are never reached.

use mavlink::MavlinkVersion;
use mavlink::dialects::common::MavMessage;

use crate::ingest::SigningKey;
use crate::wire::{ParsedFrame, encode_frame};

/// Why a frame failed the signature check (each has its own counter where
/// the caller distinguishes them; the ingest counts all as
/// [`crate::Reject::BadSignature`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignatureFault {
    /// A MAVLink 1 frame (MAVLink 1 cannot be signed).
    Mavlink1,
    /// A MAVLink 2 frame without the signed flag.
    Unsigned,
    /// Signed, but the signature does not verify with our key, or its
    /// timestamp is not newer than the last accepted one of its stream
    /// (replay) or more than a minute older than the newest seen.
    Invalid,
}

/// Verifies incoming and signs outgoing MAVLink 2 frames with one key.
pub(crate) struct FrameSigner {
    #[cfg(feature = "signing")]
    data: mavlink::SigningData,
}

impl std::fmt::Debug for FrameSigner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FrameSigner(<key redacted>)")
    }
}

impl FrameSigner {
    /// A signer for `key` (link id 0, unsigned frames refused), or `None`
    /// when the crate was built without feature `signing`.
    pub(crate) fn new(key: &SigningKey) -> Option<Self> {
        #[cfg(feature = "signing")]
        {
            Some(Self {
                data: mavlink::SigningData::from_config(mavlink::SigningConfig::new(
                    key.0, 0, true, false,
                )),
            })
        }
        #[cfg(not(feature = "signing"))]
        {
            let _ = key;
            None
        }
    }

    /// Check the signature of `frame`, whose raw bytes (exactly one frame,
    /// signature included) are `bytes`.
    pub(crate) fn verify(&self, frame: &ParsedFrame, bytes: &[u8]) -> Result<(), SignatureFault> {
        if frame.version != MavlinkVersion::V2 {
            return Err(SignatureFault::Mavlink1);
        }
        if !frame.signed {
            return Err(SignatureFault::Unsigned);
        }
        #[cfg(feature = "signing")]
        {
            let mut buf = [0u8; mavlink::consts::MAX_FRAME_SIZE];
            let n = bytes.len().min(buf.len());
            buf[..n].copy_from_slice(&bytes[..n]);
            let raw = mavlink::MAVLinkV2MessageRaw::from_bytes_unparsed(buf);
            if self.data.verify_signature(&raw) {
                Ok(())
            } else {
                Err(SignatureFault::Invalid)
            }
        }
        #[cfg(not(feature = "signing"))]
        {
            let _ = bytes;
            Err(SignatureFault::Invalid)
        }
    }

    /// Serialise `message` as one signed MAVLink 2 frame into `out` (no
    /// allocation); returns the frame bytes.
    pub(crate) fn encode<'a>(
        &self,
        out: &'a mut [u8; 280],
        header: mavlink::MavHeader,
        message: &MavMessage,
    ) -> &'a [u8] {
        #[cfg(feature = "signing")]
        {
            let mut raw = mavlink::MAVLinkV2MessageRaw::new();
            raw.serialize_message_for_signing(header, message);
            self.data.sign_message(&mut raw);
            let b = raw.raw_bytes();
            out[..b.len()].copy_from_slice(b);
            &out[..b.len()]
        }
        #[cfg(not(feature = "signing"))]
        {
            encode_frame(out, MavlinkVersion::V2, header, message)
        }
    }
}

/// Encode `message` as MAVLink 2, signed when `signer` is set.
pub(crate) fn encode_v2<'a>(
    signer: Option<&FrameSigner>,
    out: &'a mut [u8; 280],
    header: mavlink::MavHeader,
    message: &MavMessage,
) -> &'a [u8] {
    match signer {
        Some(s) => s.encode(out, header, message),
        None => encode_frame(out, MavlinkVersion::V2, header, message),
    }
}
