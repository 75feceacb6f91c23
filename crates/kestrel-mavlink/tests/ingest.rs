//! Pose ingest with packets built by the `mavlink` crate itself.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_update)]

use std::net::{SocketAddr, UdpSocket};

use approx::assert_relative_eq;
use kestrel_mavlink::frames::{quat_from_euler_zyx, quat_rotate, yaw_of_quat};
use kestrel_mavlink::mavlink::dialects::common::{
    ATT_POS_MOCAP_DATA, HEARTBEAT_DATA, MavFrame, MavMessage, ODOMETRY_DATA, TIMESYNC_DATA,
    VISION_POSITION_ESTIMATE_DATA,
};
use kestrel_mavlink::mavlink::{self, MavHeader, MavlinkVersion};
use kestrel_mavlink::{
    Frame, PoseDecoder, PoseIngest, PoseIngestConfig, Reject, TimeSource, decode_datagram,
};
use proptest::prelude::*;

const MS: u64 = 1_000_000;

fn frame(version: MavlinkVersion, sys: u8, comp: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut out = Vec::new();
    mavlink::write_versioned_msg(
        &mut out,
        version,
        MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: seq,
        },
        msg,
    )
    .unwrap();
    out
}

fn mocap(t_us: u64, p: [f32; 3], q: [f32; 4]) -> MavMessage {
    MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
        time_usec: t_us,
        q,
        x: p[0],
        y: p[1],
        z: p[2],
        ..Default::default()
    })
}

fn loopback() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

fn cfg() -> PoseIngestConfig {
    let mut c = PoseIngestConfig::new(loopback());
    c.latency_ms = 20.0;
    c.allowed_system_ids = vec![1];
    c
}

#[test]
fn att_pos_mocap_v1_and_v2_ned_passthrough() {
    let yaw = 0.3f64;
    let q = quat_from_euler_zyx(0.0, 0.0, yaw).map(|c| c as f32);
    for v in [MavlinkVersion::V1, MavlinkVersion::V2] {
        let bytes = frame(v, 1, 197, 7, &mocap(123, [1.5, -2.0, -3.25], q));
        let now = 10_000 * MS;
        let p = decode_datagram(&cfg(), &bytes, now).unwrap();
        assert_eq!(p.position_m, [1.5, -2.0, -3.25]);
        assert_relative_eq!(yaw_of_quat(p.quaternion_wxyz), yaw, epsilon = 1e-6);
        assert_eq!(p.header.stamp_ns, now - 20 * MS);
        assert_eq!(p.receive_ns, now);
        assert_eq!(p.header.source_stamp_ns, 123_000);
        assert_eq!(p.header.source_seq, 7);
        assert_eq!((p.valid, p.has_attitude), (1, 1));
    }
}

#[test]
fn enu_vision_position_estimate_is_converted() {
    let mut c = cfg();
    c.frame = Frame::Enu;
    // ENU: 1 m east, 2 m north, 3 m up; FLU nose pointing north (ENU yaw +90°).
    let msg = MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
        usec: 5,
        x: 1.0,
        y: 2.0,
        z: 3.0,
        roll: 0.0,
        pitch: 0.0,
        yaw: std::f32::consts::FRAC_PI_2,
        ..Default::default()
    });
    let p = decode_datagram(&c, &frame(MavlinkVersion::V2, 1, 1, 0, &msg), 1_000 * MS).unwrap();
    assert_eq!(p.position_m, [2.0, 1.0, -3.0]);
    // Nose north = NED yaw 0; body z (down) stays down.
    assert_relative_eq!(yaw_of_quat(p.quaternion_wxyz), 0.0, epsilon = 1e-6);
    let nose = quat_rotate(p.quaternion_wxyz, [1.0, 0.0, 0.0]);
    assert_relative_eq!(nose[0], 1.0, epsilon = 1e-6);
    assert_relative_eq!(
        quat_rotate(p.quaternion_wxyz, [0.0, 0.0, 1.0])[2],
        1.0,
        epsilon = 1e-6
    );
}

#[test]
fn odometry_uses_its_own_frame_and_covariance() {
    let mut cov = [0.0f32; 21];
    cov[0] = 0.0004;
    cov[6] = 0.0001;
    cov[11] = 0.0009;
    let msg = |frame_id| {
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: 1,
            x: 1.0,
            y: 2.0,
            z: 3.0,
            q: [1.0, 0.0, 0.0, 0.0],
            pose_covariance: cov,
            frame_id,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        })
    };
    // Config says NED, but the message says ENU: the message wins.
    let enu = frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &msg(MavFrame::MAV_FRAME_LOCAL_ENU),
    );
    let p = decode_datagram(&cfg(), &enu, 1_000 * MS).unwrap();
    assert_eq!(p.position_m, [2.0, 1.0, -3.0]);
    assert_relative_eq!(p.position_std_m, 0.03, epsilon = 1e-6);
    let ned = frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &msg(MavFrame::MAV_FRAME_LOCAL_NED),
    );
    assert_eq!(
        decode_datagram(&cfg(), &ned, 1_000 * MS)
            .unwrap()
            .position_m,
        [1.0, 2.0, 3.0]
    );
    let global = frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &msg(MavFrame::MAV_FRAME_GLOBAL),
    );
    assert!(matches!(
        decode_datagram(&cfg(), &global, 1_000 * MS),
        Err(Reject::BadValues(_))
    ));
}

#[test]
fn hostile_packets_are_classified() {
    let good = frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &mocap(1, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
    );
    let now = 1_000 * MS;
    let c = cfg();
    assert!(decode_datagram(&c, &good, now).is_ok());
    assert!(matches!(
        decode_datagram(&c, &good[..good.len() - 1], now),
        Err(Reject::Truncated { .. })
    ));
    let mut bad = good.clone();
    let n = bad.len();
    bad[n - 2] ^= 0x5A;
    assert!(matches!(
        decode_datagram(&c, &bad, now),
        Err(Reject::BadCrc { .. })
    ));
    let other = frame(
        MavlinkVersion::V2,
        2,
        1,
        0,
        &mocap(1, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
    );
    assert_eq!(
        decode_datagram(&c, &other, now),
        Err(Reject::UnknownSystem {
            system_id: 2,
            component_id: 1
        })
    );
    let mut c2 = cfg();
    c2.allowed_component_ids = vec![197];
    assert!(matches!(
        decode_datagram(&c2, &good, now),
        Err(Reject::UnknownSystem { .. })
    ));
    let nan = frame(
        MavlinkVersion::V1,
        1,
        1,
        0,
        &mocap(1, [f32::NAN, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
    );
    assert!(matches!(
        decode_datagram(&c, &nan, now),
        Err(Reject::BadValues(_))
    ));
    let zero_q = frame(MavlinkVersion::V2, 1, 1, 0, &mocap(1, [0.0; 3], [0.0; 4]));
    assert!(matches!(
        decode_datagram(&c, &zero_q, now),
        Err(Reject::BadValues(_))
    ));
    let far = frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &mocap(1, [5000.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
    );
    assert!(matches!(
        decode_datagram(&c, &far, now),
        Err(Reject::BadValues(_))
    ));
    let hb = frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    );
    assert_eq!(
        decode_datagram(&c, &hb, now),
        Err(Reject::UnsupportedMessage { msg_id: 0 })
    );
    assert!(matches!(
        decode_datagram(&c, b"hello", now),
        Err(Reject::ParseError(_))
    ));
    assert!(matches!(
        decode_datagram(&c, &[], now),
        Err(Reject::Truncated { .. })
    ));
}

#[test]
fn timesync_offset_times_poses_and_stale_is_refused() {
    let mut c = cfg();
    c.time_source = TimeSource::Timesync;
    c.max_age_ms = 100.0;
    let d = PoseDecoder::new(&c);
    // Sender clock = local + 7 s. Pose captured locally at 9.95 s, received at 10 s.
    let offset = 7_000 * MS as i64;
    let t_us = (9_950 * MS + 7_000 * MS) / 1000;
    let bytes = frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &mocap(t_us, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
    );
    let p = d
        .decode_datagram(&bytes, 10_000 * MS, Some(offset))
        .unwrap();
    assert_eq!(p.header.stamp_ns, 9_950 * MS);
    // Without an offset the latency rule is the fallback.
    let p = d.decode_datagram(&bytes, 10_000 * MS, None).unwrap();
    assert_eq!(p.header.stamp_ns, 10_000 * MS - 20 * MS);
    // Received 200 ms after capture: stale.
    assert_eq!(
        d.decode_datagram(&bytes, 10_150 * MS, Some(offset)),
        Err(Reject::Stale { age_ns: 200 * MS })
    );
    // Captured 50 ms in the future: bad values.
    assert!(matches!(
        d.decode_datagram(&bytes, 9_900 * MS, Some(offset)),
        Err(Reject::BadValues(_))
    ));
}

fn drain(
    ingest: &mut PoseIngest,
    now: u64,
    expect_datagrams: u64,
) -> Vec<kestrel_bus::msg::PoseSample> {
    // Loopback delivery is asynchronous: poll until every datagram sent has
    // been read (bounded number of tries; the counters say how many arrived).
    let mut out = Vec::new();
    for _ in 0..10_000 {
        ingest.poll_each(now, |p| out.push(p));
        if ingest.counters().datagrams >= expect_datagrams {
            break;
        }
        std::thread::yield_now();
    }
    out
}

#[test]
fn socket_ingest_counts_each_reason_and_numbers_poses() {
    let mut ingest = PoseIngest::new(cfg()).unwrap();
    let to = ingest.local_addr();
    assert!(to.ip().is_loopback() && to.port() != 0);
    let tx = UdpSocket::bind(loopback()).unwrap();
    let q = [1.0, 0.0, 0.0, 0.0];
    let mut sent = 0;
    let mut send = |b: &[u8]| {
        tx.send_to(b, to).unwrap();
        sent += 1;
    };
    for k in 0..10u8 {
        send(&frame(
            MavlinkVersion::V2,
            1,
            1,
            k,
            &mocap(1000 + u64::from(k), [f32::from(k), 0.0, 0.0], q),
        ));
    }
    let good = frame(MavlinkVersion::V2, 1, 1, 0, &mocap(2000, [0.0; 3], q));
    send(&good[..good.len() - 3]);
    let mut bad = good.clone();
    bad[12] ^= 1;
    send(&bad);
    send(&frame(
        MavlinkVersion::V2,
        9,
        1,
        0,
        &mocap(2001, [0.0; 3], q),
    ));
    send(&frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &mocap(2002, [f32::INFINITY, 0.0, 0.0], q),
    ));
    send(&frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    ));
    // Out of order (sender stamp older than the last accepted).
    send(&frame(
        MavlinkVersion::V2,
        1,
        1,
        0,
        &mocap(1005, [0.0; 3], q),
    ));
    // Two frames in one datagram: both counted.
    let mut two = frame(
        MavlinkVersion::V1,
        1,
        1,
        0,
        &mocap(3000, [1.0, 1.0, 1.0], q),
    );
    two.extend(frame(
        MavlinkVersion::V2,
        1,
        1,
        1,
        &mocap(3001, [2.0, 2.0, 2.0], q),
    ));
    send(&two);

    let poses = drain(&mut ingest, 10_000 * MS, sent);
    let c = *ingest.counters();
    assert_eq!(c.datagrams, 17);
    assert_eq!(c.accepted, 12);
    assert_eq!(poses.len(), 12);
    assert_eq!(
        (
            c.truncated,
            c.bad_crc,
            c.unknown_system,
            c.bad_values,
            c.unsupported_message,
            c.stale
        ),
        (1, 1, 1, 1, 1, 1)
    );
    assert_eq!(c.rejected_total(), 6);
    assert_eq!(
        poses.iter().map(|p| p.header.seq).collect::<Vec<_>>(),
        (1..=12).collect::<Vec<_>>()
    );
    assert_eq!(poses[3].position_m[0], 3.0);
    assert_eq!(poses[11].position_m, [2.0, 2.0, 2.0]);
    assert!(ingest.poll(10_001 * MS).is_none());
}

#[test]
fn flood_is_bounded_per_poll_and_rate_limited() {
    let mut c = cfg();
    c.max_datagrams_per_poll = 16;
    c.max_rate_hz = 50.0; // 50 per 1 s window
    let mut ingest = PoseIngest::new(c).unwrap();
    let to = ingest.local_addr();
    let tx = UdpSocket::bind(loopback()).unwrap();
    for k in 0..100u64 {
        let b = frame(
            MavlinkVersion::V2,
            1,
            1,
            0,
            &mocap(1 + k, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
        );
        tx.send_to(&b, to).unwrap();
    }
    // One poll never reads more than its bound.
    let mut max_per_poll = 0;
    let mut polls = 0;
    while ingest.counters().datagrams < 100 && polls < 100_000 {
        let n = ingest.poll_each(5_000 * MS, |_| {});
        max_per_poll = max_per_poll.max(n);
        polls += 1;
    }
    assert_eq!(ingest.counters().datagrams, 100);
    assert!(max_per_poll <= 16);
    assert_eq!(ingest.counters().accepted, 50);
    assert_eq!(ingest.counters().rate_limited, 50);
}

#[test]
fn ingest_answers_timesync_and_estimates_offset() {
    let mut c = cfg();
    c.time_source = TimeSource::Timesync;
    c.max_age_ms = 1000.0;
    let mut ingest = PoseIngest::new(c).unwrap();
    let to = ingest.local_addr();
    let peer = UdpSocket::bind(loopback()).unwrap();
    peer.set_read_timeout(Some(std::time::Duration::from_secs(5)))
        .unwrap();
    let mut buf = [0u8; 512];
    let sender_offset: i64 = 3_000_000_000; // sender clock = local + 3 s

    // 1) The peer asks; Kestrel answers with its clock.
    let ask = MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1: 42,
        ..Default::default()
    });
    peer.send_to(&frame(MavlinkVersion::V2, 1, 1, 0, &ask), to)
        .unwrap();
    // 2) Kestrel then asks the peer (it knows the peer's address now).
    let mut answers = Vec::new();
    while answers.len() < 2 {
        ingest.poll(1_000 * MS);
        if let Ok((n, _)) = peer.recv_from(&mut buf) {
            let (f, _) = kestrel_mavlink::wire::parse_frame(&buf[..n], |_| true).unwrap();
            if let MavMessage::TIMESYNC(t) = f.message {
                answers.push(t);
            }
        }
    }
    assert_eq!((answers[0].tc1, answers[0].ts1), (1_000 * MS as i64, 42));
    assert_eq!(answers[1].tc1, 0);
    let req_ts1 = answers[1].ts1;
    assert_eq!(req_ts1, 1_000 * MS as i64);
    // The peer answers 4 ms after the request, its clock at the midpoint.
    let reply = MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: req_ts1 + 2 * MS as i64 + sender_offset,
        ts1: req_ts1,
        ..Default::default()
    });
    peer.send_to(&frame(MavlinkVersion::V2, 1, 1, 1, &reply), to)
        .unwrap();
    while ingest.counters().timesync_responses == 0 {
        ingest.poll(1_004 * MS);
    }
    assert_eq!(ingest.timesync().offset_ns(), Some(sender_offset));
    assert_eq!(ingest.timesync().last_rtt_ns(), Some(4 * MS));
    // A pose captured locally at 1.010 s, received at 1.030 s.
    let t_us = ((1_010 * MS) as i64 + sender_offset) as u64 / 1000;
    peer.send_to(
        &frame(
            MavlinkVersion::V2,
            1,
            1,
            2,
            &mocap(t_us, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
        ),
        to,
    )
    .unwrap();
    let mut got = None;
    while got.is_none() {
        got = ingest.poll(1_030 * MS);
    }
    assert_eq!(got.unwrap().header.stamp_ns, 1_010 * MS);
    assert_eq!(ingest.counters().timesync_answered, 1);
}

#[test]
fn config_validation_names_the_field() {
    let mut c = cfg();
    c.max_age_ms = f64::NAN;
    let e = PoseIngest::new(c).unwrap_err().to_string();
    assert!(e.contains("max_age_ms"), "{e}");
    let mut c = cfg();
    c.max_datagrams_per_poll = 0;
    assert!(
        PoseIngest::new(c)
            .unwrap_err()
            .to_string()
            .contains("max_datagrams_per_poll")
    );
}

proptest! {
    /// Any byte string: decoding never panics and always yields a verdict.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let _ = decode_datagram(&cfg(), &bytes, 1_000 * MS);
    }

    /// A valid frame cut anywhere, or with any one byte flipped after the
    /// header, is never accepted as a (different) pose.
    #[test]
    fn damaged_frames_are_refused(cut in 0usize..60, flip in 10usize..60, bit in 0u8..8, v2 in any::<bool>()) {
        let v = if v2 { MavlinkVersion::V2 } else { MavlinkVersion::V1 };
        let good = frame(v, 1, 1, 0, &mocap(77, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]));
        let cut = cut.min(good.len() - 1);
        prop_assert!(decode_datagram(&cfg(), &good[..cut], 1_000 * MS).is_err());
        let flip = (flip.min(good.len() - 1)).max(if v2 { 10 } else { 6 });
        let mut b = good.clone();
        b[flip] ^= 1 << bit;
        let r = decode_datagram(&cfg(), &b, 1_000 * MS);
        prop_assert!(matches!(r, Err(Reject::BadCrc { .. })), "{:?}", r);
    }
}

#[cfg(feature = "signing")]
#[test]
fn signing_key_requires_valid_signatures() {
    use kestrel_mavlink::SigningKey;
    use kestrel_mavlink::mavlink::{MAVLinkV2MessageRaw, SigningConfig, SigningData};
    let key = SigningKey::from_bytes(&[7u8; 32]).unwrap();
    let mut c = cfg();
    c.signing_key = Some(key.clone());
    let mut ingest = PoseIngest::new(c).unwrap();
    let to = ingest.local_addr();
    let tx = UdpSocket::bind(loopback()).unwrap();
    let signed = |k: [u8; 32], t_us: u64| {
        let signer = SigningData::from_config(SigningConfig::new(k, 0, true, false));
        let mut raw = MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        raw.serialize_message_for_signing(
            header,
            &mocap(t_us, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]),
        );
        signer.sign_message(&mut raw);
        raw.raw_bytes().to_vec()
    };
    tx.send_to(
        &frame(
            MavlinkVersion::V2,
            1,
            1,
            0,
            &mocap(1, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
        ),
        to,
    )
    .unwrap();
    tx.send_to(
        &frame(
            MavlinkVersion::V1,
            1,
            1,
            0,
            &mocap(2, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
        ),
        to,
    )
    .unwrap();
    tx.send_to(&signed([8u8; 32], 3), to).unwrap();
    tx.send_to(&signed(key.0, 4), to).unwrap();
    let poses = drain(&mut ingest, 1_000 * MS, 4);
    assert_eq!(ingest.counters().bad_signature, 3);
    assert_eq!(poses.len(), 1);
    assert_eq!(poses[0].position_m, [1.0, 2.0, 3.0]);
}

#[test]
fn signing_key_file_formats() {
    use kestrel_mavlink::SigningKey;
    let dir = tempfile::tempdir().unwrap();
    let hex = dir.path().join("k.hex");
    std::fs::write(&hex, format!("{}\n", "0a".repeat(32))).unwrap();
    set_mode(&hex, 0o600);
    assert_eq!(SigningKey::from_file(&hex).unwrap().0, [10u8; 32]);
    let bad = dir.path().join("bad");
    std::fs::write(&bad, "short").unwrap();
    set_mode(&bad, 0o600);
    assert!(SigningKey::from_file(&bad).is_err());
    #[cfg(not(feature = "signing"))]
    {
        let mut c = cfg();
        c.signing_key = SigningKey::from_file(&hex).ok();
        assert!(matches!(
            PoseIngest::new(c),
            Err(kestrel_mavlink::IngestError::SigningUnavailable)
        ));
    }
}

fn set_mode(path: &std::path::Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
}

#[test]
fn signing_key_file_readable_by_others_is_refused() {
    use kestrel_mavlink::{IngestError, SigningKey};
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("k.bin");
    std::fs::write(&raw, [3u8; 32]).unwrap();
    for (mode, ok) in [
        (0o600, true),
        (0o400, true),
        (0o644, false),
        (0o640, false),
        (0o604, false),
        (0o660, false),
        (0o602, false),
    ] {
        set_mode(&raw, mode);
        match SigningKey::from_file(&raw) {
            Ok(k) => {
                assert!(ok, "mode {mode:o} accepted");
                assert_eq!(k.0, [3u8; 32]);
            }
            Err(e) => {
                assert!(!ok, "mode {mode:o} refused: {e}");
                assert!(
                    matches!(e, IngestError::KeyFileUnprotected { mode: m, .. } if m == mode),
                    "{e}"
                );
                let text = e.to_string();
                assert!(text.contains(&format!("{mode:04o}")), "{text}");
                assert!(text.contains(&raw.display().to_string()), "{text}");
                assert!(text.contains("chmod 600"), "{text}");
            }
        }
    }
}
