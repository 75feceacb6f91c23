//! Size of the flight log of a 30 s lockstep paper flight's message mix
//! (issue target: ≤ 15 MB with the default protobuf + zstd). Prints the
//! size for every encoding/compression; asserts the default's.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "common/mix.rs"]
mod mix;

use kestrel_recorder::*;

#[test]
fn paper_flight_mix_fits_in_15_mb_as_protobuf() {
    let tmp = tempfile::tempdir().unwrap();
    for (encoding, compression, defer_compression) in [
        (Encoding::Protobuf, Compression::Zstd, false),
        // What a lockstep `kestrel fly` writes: raw during the flight, zstd after.
        (Encoding::Protobuf, Compression::Zstd, true),
        (Encoding::Protobuf, Compression::Lz4, false),
        (Encoding::Json, Compression::Zstd, false),
        (Encoding::Json, Compression::Lz4, false),
    ] {
        let path = tmp.path().join(format!(
            "{encoding:?}-{compression:?}-{defer_compression}.mcap"
        ));
        let mut r = FlightRecorder::create(
            &path,
            RecorderOptions {
                encoding,
                compression,
                defer_compression,
                ..RecorderOptions::default()
            },
        )
        .unwrap();
        let mut n = 0;
        for k in 0..mix::TICKS {
            n += mix::record_tick(&mut r, k).unwrap();
        }
        let stats = r.finish().unwrap();
        assert_eq!(stats.total_messages, n);
        let bytes = std::fs::metadata(&path).unwrap().len();
        if defer_compression {
            let Some(DeferredCompression::Done {
                raw_bytes,
                bytes: b,
                ..
            }) = stats.deferred
            else {
                panic!("deferred compression did not run: {:?}", stats.deferred);
            };
            assert_eq!(b, bytes);
            assert!(
                raw_bytes > bytes + bytes / 2,
                "raw {raw_bytes} vs compressed {bytes}"
            );
            // The same chunks compressed the same way: the file compressed
            // while recording, byte for byte.
            let inline = tmp
                .path()
                .join(format!("{encoding:?}-{compression:?}-false.mcap"));
            assert!(
                std::fs::read(&path).unwrap() == std::fs::read(&inline).unwrap(),
                "the deferred file differs from the inline one"
            );
        } else {
            assert_eq!(stats.deferred, None);
        }
        eprintln!(
            "paper-flight mix, {encoding:?}/{compression:?}, deferred {defer_compression}: {n} messages, {bytes} bytes ({:.2} MB, {:.1} B/message)",
            bytes as f64 / 1e6,
            bytes as f64 / n as f64
        );
        let log = read_mcap_log(&path).unwrap();
        assert!(log.complete && log.finished);
        assert_eq!(log.messages.len() as u64, n);
        if (encoding, compression) == (Encoding::Protobuf, Compression::Zstd) {
            // The default (inline and deferred): the target.
            assert!(bytes <= 15_000_000, "{bytes} bytes > 15 MB");
        }
    }
}
