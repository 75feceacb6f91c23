//! The flight-recording side that does not touch the bus: the samples on
//! their way to the flight log ([`Logged`]), the low-priority writer thread
//! that serialises them into a [`FlightRecorder`] ([`spawn_writer`]), and
//! the bookkeeping of data that could not be written ([`DataHealth`]).
//!
//! A failed write (typically a full disk) never stops the flight: the writer
//! keeps draining its channel so the drain loop (and with it io's lockstep
//! flow control) never waits, counts what it could not write, and reports
//! the first failure once per file through [`DataHealth`], so the caller can
//! raise a recorder event on the live line and in the log and say at the end
//! what is missing and since when. Files written by the launcher next to the
//! log (trajectory, summary, process figures) use [`AppendFile`] (append +
//! flush, a failed append is cut back so the file stays a clean prefix) and
//! [`write_atomic`] (temporary file + rename, so a reader never sees a torn
//! file and a failed rewrite keeps the previous version).

use crate::{FlightRecorder, LogEvent, RecorderStats};
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, GpsFix, ImuSample, LockstepAck, PlantTruth, PoseSample,
    PositionSetpoint, ProcessStatus,
};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, mpsc};
use std::time::SystemTime;

/// A sample on its way to the flight log (copied out of shared memory).
#[derive(Debug, Clone)]
pub enum Logged {
    /// `/plant_truth`.
    Truth(PlantTruth),
    /// `/imu`.
    Imu(ImuSample),
    /// `/pose`.
    Pose(PoseSample),
    /// `/attitude_setpoint`.
    Setpoint(AttitudeSetpoint),
    /// `/actuator_command`.
    Command(ActuatorCommand),
    /// `/position_setpoint` (requests and applied ones).
    Position(PositionSetpoint),
    /// `/status` (boxed: the largest message).
    Status(Box<ProcessStatus>),
    /// `/lockstep_ack`.
    Ack(LockstepAck),
    /// `/event`.
    Event(LogEvent),
    /// `/gps`.
    Gps(GpsFix),
}

impl Logged {
    /// Log time of the sample, ns (its `header.stamp_ns`, an event's stamp).
    pub fn stamp_ns(&self) -> u64 {
        match self {
            Logged::Truth(x) => x.header.stamp_ns,
            Logged::Imu(x) => x.header.stamp_ns,
            Logged::Pose(x) => x.header.stamp_ns,
            Logged::Setpoint(x) => x.header.stamp_ns,
            Logged::Command(x) => x.header.stamp_ns,
            Logged::Position(x) => x.header.stamp_ns,
            Logged::Status(x) => x.header.stamp_ns,
            Logged::Ack(x) => x.header.stamp_ns,
            Logged::Event(x) => x.stamp_ns,
            Logged::Gps(x) => x.header.stamp_ns,
        }
    }

    fn write_to(&self, w: &mut FlightRecorder) -> Result<(), crate::RecorderError> {
        match self {
            Logged::Truth(x) => w.record(x),
            Logged::Imu(x) => w.record(x),
            Logged::Pose(x) => w.record(x),
            Logged::Setpoint(x) => w.record(x),
            Logged::Command(x) => w.record(x),
            Logged::Position(x) => w.record(x),
            Logged::Status(x) => w.record(x.as_ref()),
            Logged::Ack(x) => w.record(x),
            Logged::Event(x) => w.record_event(x),
            Logged::Gps(x) => w.record(x),
        }
    }
}

/// The first failed write of one output file and what was lost since.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteFailure {
    /// The file (e.g. `flight.mcap`), as given to [`DataHealth::fail`].
    pub file: String,
    /// The first error's text.
    pub error: String,
    /// When it first failed: `CLOCK_MONOTONIC`, ns.
    pub since_mono_ns: u64,
    /// When it first failed: UTC (`YYYYMMDDTHHMMSSZ`).
    pub since_utc: String,
    /// Items (messages, rows, rewrites) that could not be written, counting
    /// the one that failed first.
    pub items_lost: u64,
    /// `true` once the caller has raised its event ([`DataHealth::take_new`]).
    pub reported: bool,
}

/// Write failures of a recorder's output files, shared between the threads
/// that write them (clones share the state). Cheap when nothing fails.
#[derive(Debug, Clone, Default)]
pub struct DataHealth {
    inner: Arc<Mutex<Vec<WriteFailure>>>,
    /// A [`Reserve`] file removed at the first failure.
    reserve: Arc<Mutex<Option<PathBuf>>>,
}

impl DataHealth {
    /// No failure yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// At the first failure (of any file), remove the [`Reserve`] file at
    /// `path`, freeing its space for the files still being written.
    pub fn release_on_failure(&self, reserve: &Reserve) {
        if let Ok(mut r) = self.reserve.lock() {
            *r = Some(reserve.path().to_path_buf());
        }
    }

    /// `items` of `file` could not be written because of `error` at
    /// monotonic time `now_ns`. The first call per file records the error;
    /// later ones only add to `items_lost`. Returns `true` on the first.
    pub fn fail(&self, file: &str, error: &str, now_ns: u64, items: u64) -> bool {
        let Ok(mut v) = self.inner.lock() else {
            return false;
        };
        if let Some(f) = v.iter_mut().find(|f| f.file == file) {
            f.items_lost += items;
            return false;
        }
        if let Ok(mut r) = self.reserve.lock()
            && let Some(p) = r.take()
        {
            let _ = std::fs::remove_file(p);
        }
        v.push(WriteFailure {
            file: file.to_string(),
            error: error.to_string(),
            since_mono_ns: now_ns,
            since_utc: crate::utc_timestamp(SystemTime::now()),
            items_lost: items,
            reported: false,
        });
        true
    }

    /// `true` once any file failed.
    pub fn any(&self) -> bool {
        self.inner.lock().is_ok_and(|v| !v.is_empty())
    }

    /// Whether `file` has failed.
    pub fn failed(&self, file: &str) -> bool {
        self.inner
            .lock()
            .is_ok_and(|v| v.iter().any(|f| f.file == file))
    }

    /// Failures not yet reported (marked reported by this call).
    pub fn take_new(&self) -> Vec<WriteFailure> {
        let Ok(mut v) = self.inner.lock() else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for f in v.iter_mut().filter(|f| !f.reported) {
            f.reported = true;
            out.push(f.clone());
        }
        out
    }

    /// Every failure so far, in the order they happened.
    pub fn failures(&self) -> Vec<WriteFailure> {
        self.inner.lock().map(|v| v.clone()).unwrap_or_default()
    }
}

/// Name under which the writer thread reports failures of the MCAP log.
pub const FLIGHT_LOG_FILE: &str = "flight.mcap";

/// Nice value of the flight-log writer thread (the lowest CPU priority).
pub const WRITER_NICE: i32 = 19;

/// `CLOCK_MONOTONIC`, ns (the clock of the bus stamps in real-time mode).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; no other memory effects.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// The flight-log writer thread: serialises and writes MCAP chunks off the
/// caller's drain loop at the lowest priority ([`WRITER_NICE`]), so draining
/// never waits for serialisation or the disk. On the first failed write it
/// reports to `health` (file [`FLIGHT_LOG_FILE`]), cuts the file back to the
/// end of its last complete chunk (a clean, recoverable prefix; the torn
/// chunk's space is freed for the smaller files) and from then on only
/// counts the messages it drops; the flight goes on. Returns the recorder's
/// stats (`None` when the log failed).
pub fn spawn_writer(
    w: FlightRecorder,
    rx: mpsc::Receiver<Vec<Logged>>,
    health: DataHealth,
) -> std::thread::JoinHandle<Option<RecorderStats>> {
    std::thread::spawn(move || {
        if kestrel_rt::set_thread_nice(WRITER_NICE).is_err() {
            tracing::debug!("cannot lower the flight-log writer's priority");
        }
        let mut log = LogFile::new(w);
        for batch in rx {
            log.write_batch(&batch, &health);
        }
        log.finish(&health)
    })
}

/// The writer thread's flight log: the recorder while it works, and the
/// length of the file at its last complete chunk.
struct LogFile {
    w: Option<FlightRecorder>,
    path: PathBuf,
    good_len: u64,
    flushes: u64,
}

impl LogFile {
    fn new(w: FlightRecorder) -> Self {
        let path = w.path().to_path_buf();
        let good_len = std::fs::metadata(&path).map_or(0, |m| m.len());
        let flushes = w.stats().flushes;
        Self {
            w: Some(w),
            path,
            good_len,
            flushes,
        }
    }

    fn write_batch(&mut self, batch: &[Logged], health: &DataHealth) {
        let Some(w) = self.w.as_mut() else {
            health.fail(FLIGHT_LOG_FILE, "", monotonic_ns(), batch.len() as u64);
            return;
        };
        for (i, m) in batch.iter().enumerate() {
            if let Err(e) = m.write_to(w) {
                let lost = (batch.len() - i) as u64;
                self.fail(health, &error_chain(&e), lost);
                return;
            }
            Self::note_flush(w, &self.path, &mut self.flushes, &mut self.good_len);
        }
        match w.poll_flush(monotonic_ns()) {
            Ok(_) => Self::note_flush(w, &self.path, &mut self.flushes, &mut self.good_len),
            Err(e) => self.fail(health, &error_chain(&e), 0),
        }
    }

    /// After a flush, the file on disk ends with a complete chunk.
    fn note_flush(w: &FlightRecorder, path: &Path, flushes: &mut u64, good_len: &mut u64) {
        let f = w.stats().flushes;
        if f != *flushes {
            *flushes = f;
            if let Ok(m) = std::fs::metadata(path) {
                *good_len = m.len();
            }
        }
    }

    fn fail(&mut self, health: &DataHealth, error: &str, lost: u64) {
        health.fail(FLIGHT_LOG_FILE, error, monotonic_ns(), lost);
        if let Some(w) = self.w.take() {
            drop(w); // its best-effort finish may write a little more
        }
        // Cut the torn chunk (and anything after it) off; best effort.
        if let Ok(f) = std::fs::OpenOptions::new().write(true).open(&self.path) {
            let _ = f.set_len(self.good_len);
        }
    }

    fn finish(mut self, health: &DataHealth) -> Option<RecorderStats> {
        let w = self.w.take()?;
        match w.finish() {
            Ok(st) => Some(st),
            Err(e) => {
                self.fail(health, &error_chain(&e), 0);
                None
            }
        }
    }
}

/// `e` and its sources, `": "`-separated, without repeats (the OS error,
/// e.g. "No space left on device (os error 28)", is often only a source).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut src = e.source();
    while let Some(s) = src {
        let t = s.to_string();
        if !out.contains(&t) {
            out.push_str(": ");
            out.push_str(&t);
        }
        src = s.source();
    }
    out
}

/// Bytes set aside in the run folder at the start ([`Reserve`]): enough for
/// the trajectory, summary, process figures and log lines of a long flight
/// once the disk is full (a 30 s flight's trajectory.csv is ~1.2 MB).
pub const RESERVE_BYTES: u64 = 2 * 1024 * 1024;

/// Write size while filling a [`Reserve`], bytes.
const RESERVE_BLOCK: usize = 64 * 1024;

/// Bytes available to an unprivileged writer on the file system of `dir`
/// (`None` if `statvfs` fails).
pub fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs only writes into `st`, a zeroed, properly sized
    // struct; `c` is a valid NUL-terminated path that outlives the call.
    let st = unsafe {
        let mut st: libc::statvfs = std::mem::zeroed();
        if libc::statvfs(c.as_ptr(), &mut st) != 0 {
            return None;
        }
        st
    };
    Some((st.f_bavail as u64).saturating_mul(st.f_frsize as u64))
}

/// Space set aside for the small end-of-flight files: a file of zeros in
/// the run folder, removed when the first write fails ([`DataHealth`] does
/// it), so a full disk stops the big flight log but the trajectory,
/// summary, figures and log lines still fit. Removed at the end.
#[derive(Debug)]
pub struct Reserve {
    path: PathBuf,
}

impl Reserve {
    /// Write zeros to `path`: `max_bytes`, but at most a quarter of the
    /// space still free on its file system (a small disk keeps most of its
    /// room for the flight log), and as much as fits.
    pub fn create(path: &Path, max_bytes: u64) -> Self {
        let free = path.parent().and_then(free_bytes).unwrap_or(u64::MAX);
        let bytes = max_bytes.min(free / 4);
        if let Ok(mut f) = File::create(path) {
            let block = vec![0u8; RESERVE_BLOCK];
            let mut left = bytes;
            while left > 0 {
                let n = left.min(block.len() as u64) as usize;
                if f.write_all(&block[..n]).is_err() {
                    break;
                }
                left -= n as u64;
            }
            let _ = f.flush();
        }
        Self {
            path: path.to_path_buf(),
        }
    }

    /// The reserve file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// A file written by appending whole records and flushing each batch, so a
/// reader (or a crash) always sees complete records. A failed append is cut
/// back to the last complete batch (the file stays a clean prefix of what
/// should have been written) and the file is reported to [`DataHealth`];
/// later appends are then dropped and counted (no gap in the middle).
#[derive(Debug)]
pub struct AppendFile {
    path: PathBuf,
    name: String,
    file: Option<File>,
    len: u64,
    health: DataHealth,
}

impl AppendFile {
    /// Create (truncate) `path`, reported to `health` as `name`.
    ///
    /// # Errors
    /// The OS error of creating the file.
    pub fn create(path: &Path, name: &str, health: DataHealth) -> std::io::Result<Self> {
        let file = File::create(path)?;
        Ok(Self {
            path: path.to_path_buf(),
            name: name.to_string(),
            file: Some(file),
            len: 0,
            health,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `true` while appends still reach the file.
    pub fn is_ok(&self) -> bool {
        self.file.is_some()
    }

    /// Append `bytes` (whole records; `items` of them, for the loss count)
    /// and flush. Returns whether they were written.
    pub fn append(&mut self, bytes: &[u8], items: u64) -> bool {
        if bytes.is_empty() {
            return true;
        }
        let Some(f) = self.file.as_mut() else {
            self.health.fail(&self.name, "", monotonic_ns(), items);
            return false;
        };
        match f.write_all(bytes).and_then(|()| f.flush()) {
            Ok(()) => {
                self.len += bytes.len() as u64;
                true
            }
            Err(e) => {
                // Cut a torn record off; best effort (truncating frees space).
                let _ = f.set_len(self.len);
                self.health
                    .fail(&self.name, &e.to_string(), monotonic_ns(), items);
                self.file = None;
                false
            }
        }
    }
}

/// Write `bytes` to `path` atomically: into `<path>.tmp`, flushed, then
/// renamed over `path`. On failure the previous `path` (if any) is left as
/// it was, the temporary file is removed, and the error is returned.
///
/// # Errors
/// The OS error of writing or renaming.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let r = File::create(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|()| f.flush()))
        .and_then(|()| std::fs::rename(&tmp, path));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn health_records_the_first_failure_per_file_and_counts_the_rest() {
        let h = DataHealth::new();
        assert!(!h.any());
        assert!(h.fail("a.csv", "No space left on device", 5, 1));
        assert!(!h.fail("a.csv", "other", 9, 3));
        assert!(h.fail("b.json", "x", 7, 1));
        let f = h.failures();
        assert_eq!(f.len(), 2);
        assert_eq!(f[0].error, "No space left on device");
        assert_eq!(f[0].since_mono_ns, 5);
        assert_eq!(f[0].items_lost, 4);
        assert_eq!(h.take_new().len(), 2);
        assert!(h.take_new().is_empty());
        assert!(h.failed("b.json") && !h.failed("c"));
    }

    #[test]
    fn the_reserve_is_released_at_the_first_failure() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join(".reserve");
        let r = Reserve::create(&p, 100_000);
        let len = std::fs::metadata(&p).unwrap().len();
        let free = free_bytes(d.path()).unwrap();
        assert!(len == 100_000 || (len > 0 && len <= free), "{len}");
        let h = DataHealth::new();
        h.release_on_failure(&r);
        h.fail("x", "full", 1, 1);
        assert!(!p.exists());
        drop(r);
    }

    #[test]
    fn atomic_write_replaces_whole_files() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("s.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two two");
        assert!(!d.path().join("s.json.tmp").exists());
        // A rename onto a directory fails: the old content stays.
        let dir_target = d.path().join("dir");
        std::fs::create_dir(&dir_target).unwrap();
        std::fs::write(dir_target.join("x"), b"x").unwrap();
        assert!(write_atomic(&dir_target, b"zzz").is_err());
        assert!(dir_target.is_dir());
    }

    #[test]
    fn append_file_appends_and_flushes() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("t.csv");
        let h = DataHealth::new();
        let mut f = AppendFile::create(&p, "t.csv", h.clone()).unwrap();
        assert!(f.append(b"a\n", 1));
        // Flushed: visible to another reader at once.
        assert_eq!(std::fs::read(&p).unwrap(), b"a\n");
        assert!(f.append(b"b\nc\n", 2));
        assert_eq!(std::fs::read(&p).unwrap(), b"a\nb\nc\n");
        assert!(!h.any());
    }
}
