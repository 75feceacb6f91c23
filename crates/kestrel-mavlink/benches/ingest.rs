//! Cost of decoding one pose datagram (framing, CRC, parse, conversion).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::needless_update,
    missing_docs
)]

use criterion::{Criterion, criterion_group, criterion_main};
use kestrel_mavlink::mavlink::dialects::common::{ATT_POS_MOCAP_DATA, MavMessage};
use kestrel_mavlink::mavlink::{MavHeader, MavlinkVersion};
use kestrel_mavlink::{Frame, PoseDecoder, PoseIngestConfig};

fn bench(c: &mut Criterion) {
    let msg = MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
        time_usec: 123_456,
        q: [0.9, 0.1, 0.2, 0.3],
        x: 1.0,
        y: 2.0,
        z: -3.0,
        ..Default::default()
    });
    let mut buf = [0u8; 280];
    let bytes = kestrel_mavlink::wire::encode_frame(
        &mut buf,
        MavlinkVersion::V2,
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &msg,
    )
    .to_vec();
    for frame in [Frame::Ned, Frame::Enu] {
        let mut cfg = PoseIngestConfig::new("127.0.0.1:0".parse().unwrap());
        cfg.frame = frame;
        cfg.quaternion_tolerance = 0.5;
        let d = PoseDecoder::new(&cfg);
        c.bench_function(&format!("decode_att_pos_mocap_{frame:?}"), |b| {
            b.iter(|| {
                d.decode_datagram(std::hint::black_box(&bytes), 1_000_000_000, None)
                    .unwrap()
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
