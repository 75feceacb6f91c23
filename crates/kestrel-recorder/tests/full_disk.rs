//! A full disk (a real one: a small tmpfs mounted for the test) is a typed,
//! counted error, never a panic or a broken file: the recorder returns
//! `RecorderError::Write` (ENOSPC) with the messages lost, keeps going, the
//! file stays a valid MCAP up to the last good flush, and once space is free
//! again later chunks are written.
//!
//! Needs root (to mount a tmpfs): FAILS when `CI` is set and it cannot mount,
//! prints a visible SKIPPED otherwise. Also reads the result with the Python
//! `mcap` reader when it is installed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use kestrel_bus::msg::*;
use kestrel_recorder::*;
use std::path::{Path, PathBuf};
use std::process::Command;

struct Tmpfs(tempfile::TempDir);

impl Tmpfs {
    fn mount(size_kib: u32) -> Result<Self, String> {
        let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size_kib}k"), "tmpfs"])
            .arg(dir.path())
            .output()
            .map_err(|e| e.to_string())?;
        if !out.status.success() {
            return Err(String::from_utf8_lossy(&out.stderr).into_owned());
        }
        Ok(Tmpfs(dir))
    }
    fn path(&self) -> &Path {
        self.0.path()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.0.path()).status();
    }
}

/// Record one set; returns the write errors it produced (as lost counts).
fn record_set(r: &mut FlightRecorder, m: &AllMessages) -> Vec<u64> {
    let results = [
        r.record(&m.imu),
        r.record(&m.pose),
        r.record(&m.att),
        r.record(&m.cmd),
        r.record(&m.truth),
        r.record(&m.pos),
        r.record(&m.status),
        r.record(&m.ack),
        r.record_event(&m.event),
        r.record(&m.gps),
    ];
    results
        .into_iter()
        .filter_map(|r| match r {
            Ok(()) => None,
            Err(RecorderError::Write {
                lost_messages,
                source,
                ..
            }) => {
                assert_eq!(source.raw_os_error(), Some(libc_enospc()), "{source}");
                Some(lost_messages)
            }
            Err(e) => panic!("unexpected error {e}"),
        })
        .collect()
}

const fn libc_enospc() -> i32 {
    28 // ENOSPC on Linux
}

/// Messages read back must be whole sets `set(k)` with increasing `k`.
fn check_sets(messages: &[LoggedMessage]) -> Vec<u64> {
    assert_eq!(messages.len() % SET, 0);
    let mut ks = Vec::new();
    for group in messages.chunks(SET) {
        let imu: ImuSample = decode(&group[0].value).unwrap();
        let k = imu.header.seq - 1;
        let m = set(k);
        for g in group {
            assert_matches(&g.topic, &g.value, &m);
        }
        if let Some(prev) = ks.last() {
            assert!(k > *prev);
        }
        ks.push(k);
    }
    ks
}

fn python_count(file: &Path) -> Option<usize> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_peer.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(file)
        .output()
        .ok()?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        if err.contains("ModuleNotFoundError") {
            eprintln!("(Python mcap not installed: cross-check skipped)");
            return None;
        }
        panic!("Python mcap could not read {}: {err}", file.display());
    }
    Some(String::from_utf8_lossy(&out.stdout).lines().count() - 1)
}

#[test]
fn full_disk_is_a_counted_error_and_the_file_stays_valid() {
    let fs = match Tmpfs::mount(320) {
        Ok(fs) => fs,
        Err(e) => {
            let msg =
                format!("cannot mount a small tmpfs (needs root): {e}; full-disk test NOT run");
            if std::env::var_os("CI").is_some() {
                panic!("CI: {msg}");
            }
            eprintln!("SKIPPED: {msg}");
            return;
        }
    };
    let filler = fs.path().join("filler");
    std::fs::write(&filler, vec![0x5au8; 160 * 1024]).unwrap();
    let path = fs.path().join("flight.mcap");
    let mut r = FlightRecorder::create(
        &path,
        RecorderOptions {
            flush_interval_ns: u64::MAX,
            flush_every_messages: 5 * SET as u64, // whole sets per chunk
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    let (mut errors, mut lost) = (0u64, 0u64);
    let mut k = 0u64;
    let mut checked_at_failure = false;
    while errors < 3 {
        assert!(k < 100_000, "the disk never filled up");
        for l in record_set(&mut r, &set(k)) {
            errors += 1;
            lost += l;
            assert!(l > 0);
            if !checked_at_failure {
                // The file is valid at the moment of the failure.
                checked_at_failure = true;
                let log = read_mcap_log(&path).unwrap();
                assert!(log.complete, "{:?}", log.stopped_by);
                let s = r.stats();
                assert_eq!(
                    log.messages.len() as u64,
                    s.total_messages - s.lost_messages - s.unflushed_messages
                );
                check_sets(&log.messages);
                if let Some(n) = python_count(&path) {
                    assert_eq!(n, log.messages.len());
                }
            }
        }
        k += 1;
    }
    let s = r.stats().clone();
    assert_eq!(s.lost_messages, lost);
    assert_eq!(s.failed_flushes, errors);
    assert!(s.first_failure_log_ns.is_some());
    assert!(
        s.last_write_error.as_deref().unwrap().contains("space"),
        "{s:?}"
    );

    // Space is freed: the flight goes on and later chunks land.
    std::fs::remove_file(&filler).unwrap();
    let k_free = k;
    for j in 0..50 {
        assert!(record_set(&mut r, &set(k_free + j)).is_empty());
    }
    let s = r.finish().unwrap();
    assert_eq!(s.lost_messages, lost, "nothing lost after space was freed");

    let log = read_mcap_log(&path).unwrap();
    assert!(log.complete && log.finished, "{:?}", log.stopped_by);
    assert_eq!(
        log.messages.len() as u64,
        s.total_messages - s.lost_messages
    );
    let ks = check_sets(&log.messages);
    assert_eq!(*ks.last().unwrap(), k_free + 49);
    assert!(ks.contains(&0));
    assert!(
        ((ks.len() * SET) as u64) < s.total_messages,
        "a gap where the disk was full"
    );
    if let Some(n) = python_count(&path) {
        assert_eq!(n, log.messages.len());
    }
    eprintln!(
        "full disk: {errors} failed flushes, {lost} of {} messages lost, {} read back",
        s.total_messages,
        log.messages.len()
    );
}
