//! The flight log read by a reader the project did not write: the Python
//! `mcap` package (`make_reader`, the seeking reader that goes through the
//! footer) with `mcap-protobuf-support` decoding the protobuf channels from
//! the file's own schema records (`tests/mcap_peer.py`). Covers both
//! encodings, every message type field by field, a recorder killed
//! (SIGKILL) at random moments, and files cut at random bytes then
//! [`recover`]ed.
//!
//! Needs `python3 -m pip install mcap mcap-protobuf-support`: without them
//! these tests FAIL when `CI` is set and print a visible SKIPPED otherwise.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use kestrel_recorder::*;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn peer() -> Option<PathBuf> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_peer.py");
    let ok = Command::new("python3")
        .args(["-c", "import mcap, mcap_protobuf, google.protobuf"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return Some(script);
    }
    let msg = "Python packages `mcap` and `mcap-protobuf-support` are missing \
               (python3 -m pip install mcap mcap-protobuf-support): the flight log was NOT \
               checked with an independent reader";
    if std::env::var_os("CI").is_some() {
        panic!("CI: {msg}");
    }
    eprintln!("SKIPPED: {msg}");
    None
}

/// What the Python reader returned.
struct Read {
    ok: bool,
    messages: Vec<serde_json::Value>,
    stderr: String,
}

fn python_read(script: &Path, file: &Path) -> Read {
    let out = Command::new("python3")
        .arg(script)
        .arg(file)
        .output()
        .expect("run python3");
    let stdout = String::from_utf8(out.stdout).unwrap();
    let mut messages: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    let ok = out.status.success();
    if ok {
        let last = messages.pop().expect("count line");
        assert_eq!(last["count"].as_u64().unwrap() as usize, messages.len());
    }
    Read {
        ok,
        messages,
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// Message `i` of a run that wrote `set(0), set(1), ...` with `record_all`
/// (`SET` messages per set, in `Topic::ALL` order): assert it is exactly that.
fn assert_nth(i: usize, got: &serde_json::Value, encoding: Encoding) {
    let k = (i / SET) as u64;
    let t = Topic::ALL[i % SET];
    let m = set(k);
    assert_eq!(got["topic"], t.name(), "message {i}");
    assert_eq!(got["schema"], t.schema_name(), "message {i}");
    assert_eq!(got["encoding"], encoding.message_encoding(), "message {i}");
    let (log, publish, seq) = times_of(t, &m);
    assert_eq!(got["log_time"].as_u64(), Some(log), "message {i}");
    assert_eq!(got["publish_time"].as_u64(), Some(publish), "message {i}");
    assert_eq!(got["sequence"].as_u64(), Some(seq as u64), "message {i}");
    assert_matches(t.name(), &got["msg"], &m);
}

fn opts(encoding: Encoding, compression: Compression, every: u64) -> RecorderOptions {
    RecorderOptions {
        encoding,
        compression,
        flush_interval_ns: u64::MAX,
        flush_every_messages: every,
        ..RecorderOptions::default()
    }
}

#[test]
fn python_mcap_decodes_every_field_of_every_channel() {
    let Some(script) = peer() else { return };
    for (encoding, compression, defer_compression) in [
        (Encoding::Protobuf, Compression::Zstd, false),
        (Encoding::Protobuf, Compression::Lz4, false),
        (Encoding::Protobuf, Compression::None, false),
        (Encoding::Json, Compression::Zstd, false),
        (Encoding::Json, Compression::Lz4, false),
        // Compressed at finish (lockstep flights): chunk and message
        // indexes re-computed, followed by the seeking reader.
        (Encoding::Protobuf, Compression::Zstd, true),
        (Encoding::Json, Compression::Lz4, true),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("flight.mcap");
        let o = RecorderOptions {
            defer_compression,
            ..opts(encoding, compression, 100)
        };
        let mut r = FlightRecorder::create(&path, o).unwrap();
        for k in 0..60 {
            record_all(&mut r, &set(k));
        }
        let stats = r.finish().unwrap();
        assert_eq!(
            matches!(stats.deferred, Some(DeferredCompression::Done { .. })),
            defer_compression,
            "{:?}",
            stats.deferred
        );
        assert_eq!(stats.total_messages, 60 * SET as u64);
        let got = python_read(&script, &path);
        assert!(got.ok, "{encoding:?}/{compression:?}: {}", got.stderr);
        assert_eq!(got.messages.len(), 60 * SET, "{encoding:?}/{compression:?}");
        let mut per_topic = [0usize; SET];
        for (i, m) in got.messages.iter().enumerate() {
            assert_nth(i, m, encoding);
            per_topic[i % SET] += 1;
        }
        assert_eq!(per_topic, [60; SET]);
    }
}

/// Not a test by itself: the writer process that
/// `python_reads_a_killed_recorder_up_to_its_last_flush` SIGKILLs.
#[test]
#[ignore = "child process of python_reads_a_killed_recorder_up_to_its_last_flush"]
fn child_writer() {
    use std::io::Write;
    let path = std::env::var("KESTREL_RECORDER_CHILD_OUT").expect("run by the parent test");
    let encoding = match std::env::var("KESTREL_RECORDER_CHILD_ENC").as_deref() {
        Ok("json") => Encoding::Json,
        _ => Encoding::Protobuf,
    };
    let mut r = FlightRecorder::create(&path, opts(encoding, Compression::Zstd, 45)).unwrap();
    let mut out = std::io::stdout().lock();
    let mut flushes = r.stats().flushes;
    for k in 0..1_000_000 {
        record_all(&mut r, &set(k));
        if r.stats().flushes != flushes {
            flushes = r.stats().flushes;
            let n = r.stats().total_messages - r.stats().unflushed_messages;
            writeln!(out, "flushed {n}").unwrap();
            out.flush().unwrap();
        }
    }
}

/// A small xorshift, seeded from the clock (printed, to replay a failure).
struct Rng(u64);
impl Rng {
    fn new() -> Self {
        let seed = std::env::var("KESTREL_TEST_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| {
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .unwrap()
                    .as_nanos() as u64
                    | 1
            });
        eprintln!("KESTREL_TEST_SEED={seed}");
        Rng(seed)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n
    }
}

#[test]
fn python_reads_a_killed_recorder_up_to_its_last_flush() {
    let Some(script) = peer() else { return };
    let mut rng = Rng::new();
    let exe = std::env::current_exe().unwrap();
    let (mut direct, mut recovered) = (0, 0);
    for round in 0..10 {
        let encoding = if round % 3 == 2 {
            Encoding::Json
        } else {
            Encoding::Protobuf
        };
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("flight.mcap");
        let mut child = Command::new(&exe)
            .args(["--exact", "child_writer", "--ignored", "--nocapture"])
            .args(["--test-threads", "1"])
            .env("KESTREL_RECORDER_CHILD_OUT", &path)
            .env(
                "KESTREL_RECORDER_CHILD_ENC",
                if encoding == Encoding::Json {
                    "json"
                } else {
                    "protobuf"
                },
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let mut lines = BufReader::new(stdout).lines();
        let want_lines = 1 + rng.below(120);
        let mut flushed = 0u64;
        let mut seen = 0;
        while seen < want_lines {
            let Some(Ok(l)) = lines.next() else { break };
            if let Some(n) = l.strip_prefix("flushed ") {
                flushed = n.parse().unwrap();
                seen += 1;
            }
        }
        // Land at a random moment between (or during) flushes.
        std::thread::sleep(std::time::Duration::from_micros(rng.below(3000)));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        assert!(flushed > 0, "the child never flushed");

        let mut got = python_read(&script, &path);
        if got.ok {
            direct += 1;
        } else {
            // Killed during a write: the file ends torn; recover seals it.
            let rep = recover(&path).unwrap();
            assert!(!rep.was_valid);
            recovered += 1;
            got = python_read(&script, &path);
            assert!(got.ok, "round {round}: after recover: {}", got.stderr);
            assert_eq!(rep.messages as usize, got.messages.len());
        }
        let n = got.messages.len() as u64;
        assert!(
            n >= flushed,
            "round {round}: read {n} messages, {flushed} were flushed before the kill"
        );
        assert_eq!(n % 45, 0, "whole chunks only");
        for (i, m) in got.messages.iter().enumerate() {
            assert_nth(i, m, encoding);
        }
        // A readable file is left alone by recover.
        let again = recover(&path).unwrap();
        assert!(again.was_valid);
        assert_eq!(again.messages, n);
    }
    eprintln!("killed 10 times: {direct} files read directly, {recovered} after recover()");
}

#[test]
fn python_reads_files_cut_at_random_bytes_after_recover() {
    let Some(script) = peer() else { return };
    let mut rng = Rng::new();
    for encoding in [Encoding::Protobuf, Encoding::Json] {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("flight.mcap");
        let mut r =
            FlightRecorder::create(&path, opts(encoding, Compression::Lz4, 1 << 40)).unwrap();
        // (data end offset, messages flushed) after each flush.
        let mut marks = vec![(std::fs::metadata(&path).unwrap().len() - 50, 0u64)];
        for k in 0..40 {
            record_all(&mut r, &set(k));
            if k % 4 == 3 {
                r.flush().unwrap();
                let len = std::fs::metadata(&path).unwrap().len();
                marks.push((len - 50, r.stats().total_messages));
            }
        }
        r.finish().unwrap();
        let full = std::fs::read(&path).unwrap();
        for case in 0..12 {
            let lo = marks[0].0;
            let cut = if case == 0 {
                full.len() as u64
            } else {
                lo + rng.below(full.len() as u64 - lo)
            };
            std::fs::write(&path, &full[..cut as usize]).unwrap();
            let rep = recover(&path).unwrap();
            let got = python_read(&script, &path);
            assert!(got.ok, "cut at {cut}: {}", got.stderr);
            let min = marks
                .iter()
                .filter(|(end, _)| *end <= cut)
                .map(|(_, n)| *n)
                .max()
                .unwrap();
            let n = got.messages.len() as u64;
            assert!(
                n >= min,
                "cut at {cut}: read {n}, {min} were flushed before it"
            );
            assert!(n <= 40 * SET as u64);
            assert_eq!(rep.messages, n);
            if case == 0 {
                assert!(rep.was_valid);
                assert_eq!(n, 40 * SET as u64);
            }
            for (i, m) in got.messages.iter().enumerate() {
                assert_nth(i, m, encoding);
            }
        }
    }
}
