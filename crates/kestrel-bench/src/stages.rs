//! The stage breakdown of `e2e.sensor_to_motor` (issue 16): per-sample
//! stamps written by attitude and io during a bench run, joined afterwards
//! into one histogram per stage.
//!
//! Every sample of the fast loop passes seven instants (`CLOCK_MONOTONIC` ns):
//!
//! | # | instant | taken by |
//! |---|---|---|
//! | 0 | IMU measurement (`ImuSample.header.stamp_ns`) | io (the plant tick) |
//! | 1 | io publishes the `ImuSample` (`ImuSample.publish_ns`) | io |
//! | 2 | attitude wakes: its wait returned (or, when the sample landed while attitude was already awake, the sample's publish) | attitude |
//! | 3 | law + mixer done: the node's step returned | attitude |
//! | 4 | attitude publishes the `ActuatorCommand` (`header.stamp_ns`, just before the send) | attitude |
//! | 5 | io wakes: its wait for commands (or its plant tick) returned, or the command's publish when io was already awake | io |
//! | 6 | io takes (applies) the command | io |
//!
//! The six stages are the differences of consecutive instants; their names
//! (histogram names and JSON keys under `histograms`, stable) are
//! [`STAGE_NAMES`]. `6 − 0` is `e2e.sensor_to_motor`; for every joined sample
//! the six stages sum exactly to io's own sensor→motor value of that command
//! ([`StageBreakdown::join`] checks the shared stamps and counts mismatches).
//!
//! attitude logs `[imu_seq, 0, 1, 2, 3, 4]` per command ([`AttitudeStamps`]),
//! io logs `[imu_seq, 0, 4, 5, 6]` per command it takes ([`IoStamps`]) into a
//! preallocated [`StampLog`] (no allocation when pushing); at exit each writes
//! `stages.<process>.csv` into the bench directory.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::histogram::{HistogramError, HistogramSet, LatencyHistogram};

/// Stable names of the six stages, in order (instant `i` → `i + 1`).
pub const STAGE_NAMES: [&str; 6] = [
    "stage.sensor_to_io_publish",
    "stage.io_publish_to_attitude_wake",
    "stage.attitude_wake_to_law_done",
    "stage.attitude_law_done_to_publish",
    "stage.attitude_publish_to_io_wake",
    "stage.io_wake_to_apply",
];

/// Human labels of [`STAGE_NAMES`].
pub const STAGE_LABELS: [&str; 6] = [
    "IMU measurement → io publish",
    "io publish → attitude wake",
    "attitude wake → law+mixer done",
    "law+mixer done → attitude publish",
    "attitude publish → io wake",
    "io wake → apply",
];

/// Name of the histogram of the per-sample stage sums (= io's sensor→motor
/// value of the joined samples).
pub const STAGE_SUM_NAME: &str = "stage.sum";

/// Default capacity of a [`StampLog`]: 131 072 samples (131 s at 1 kHz).
pub const DEFAULT_CAPACITY: usize = 1 << 17;

/// attitude's stamps of one command: `[imu_seq, measured, io_publish, wake,
/// law_done, publish]` (ns, instants 0..=4 of the module table).
pub type AttitudeStamps = [u64; 6];
/// io's stamps of one command: `[imu_seq, measured, attitude_publish,
/// io_wake, apply]` (ns, instants 0, 4, 5, 6).
pub type IoStamps = [u64; 5];

/// A preallocated log of fixed-size stamp rows; [`push`](Self::push) never
/// allocates (rows beyond the capacity are counted in
/// [`overflow`](Self::overflow) and dropped).
#[derive(Debug, Clone)]
pub struct StampLog<const N: usize> {
    rows: Vec<[u64; N]>,
    overflow: u64,
}

impl<const N: usize> StampLog<N> {
    /// An empty log holding up to `capacity` rows (allocated now).
    /// The pages are touched here, so pushing does not fault them in later.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut rows = Vec::with_capacity(capacity);
        rows.resize(capacity, [0u64; N]);
        rows.clear();
        Self { rows, overflow: 0 }
    }

    /// Append a row (no allocation; dropped and counted when full).
    #[inline]
    pub fn push(&mut self, row: [u64; N]) {
        if self.rows.len() < self.rows.capacity() {
            self.rows.push(row);
        } else {
            self.overflow += 1;
        }
    }

    /// The rows logged so far.
    pub fn rows(&self) -> &[[u64; N]] {
        &self.rows
    }

    /// Rows dropped because the log was full.
    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    /// Write `dir/stages.<process>.csv`: a header line `# overflow=<n>`, then
    /// one comma-separated row per line. Returns the file.
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn write_csv(&self, dir: &Path, process: &str) -> std::io::Result<PathBuf> {
        let path = dir.join(stage_file(process));
        let mut text = String::with_capacity(self.rows.len() * N * 12 + 32);
        let _ = writeln!(text, "# overflow={}", self.overflow);
        for r in &self.rows {
            for (i, v) in r.iter().enumerate() {
                if i > 0 {
                    text.push(',');
                }
                let _ = write!(text, "{v}");
            }
            text.push('\n');
        }
        std::fs::write(&path, text)?;
        Ok(path)
    }
}

/// File name of a process's stamp log in a bench directory.
pub fn stage_file(process: &str) -> String {
    format!("stages.{process}.csv")
}

/// Errors reading stamp logs.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line is not a row of the expected width of integers.
    #[error("{path}:{line}: expected {width} comma-separated integers")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Expected fields.
        width: usize,
    },
    /// A histogram error.
    #[error(transparent)]
    Histogram(#[from] HistogramError),
}

/// The rows of a stamp log and its overflow count.
pub type StampRows<const N: usize> = (Vec<[u64; N]>, u64);

/// Read a stamp log written by [`StampLog::write_csv`]: rows and overflow.
/// A missing file reads as `None`.
///
/// # Errors
/// Unreadable file or malformed line.
pub fn read_csv<const N: usize>(path: &Path) -> Result<Option<StampRows<N>>, StageError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(StageError::Io {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    let mut rows = Vec::new();
    let mut overflow = 0;
    for (i, line) in text.lines().enumerate() {
        let bad = || StageError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            width: N,
        };
        if let Some(rest) = line.strip_prefix("# overflow=") {
            overflow = rest.trim().parse().map_err(|_| bad())?;
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let mut row = [0u64; N];
        let mut it = line.split(',');
        for slot in &mut row {
            *slot = it
                .next()
                .and_then(|f| f.trim().parse().ok())
                .ok_or_else(bad)?;
        }
        if it.next().is_some() {
            return Err(bad());
        }
        rows.push(row);
    }
    Ok(Some((rows, overflow)))
}

/// How the per-sample join went. JSON keys (stable): `io_samples`,
/// `attitude_samples`, `joined`, `unmatched_io`, `mismatched`,
/// `out_of_order`, `sum_mismatches`, `overflow`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct StageCheck {
    /// Commands io logged (after its warm-up; = `e2e.sensor_to_motor`'s count).
    pub io_samples: u64,
    /// Commands attitude logged (after its warm-up).
    pub attitude_samples: u64,
    /// io samples joined with attitude's stamps of the same command.
    pub joined: u64,
    /// io samples without an attitude row of the same IMU seq and publish
    /// stamp (logged by attitude before its own warm-up ended, or lost).
    pub unmatched_io: u64,
    /// Joined by IMU seq and publish stamp but the measurement stamps
    /// disagree (a wiring bug; such samples are not recorded).
    pub mismatched: u64,
    /// Joined samples whose instants are not in order (not recorded).
    pub out_of_order: u64,
    /// Recorded samples whose six stages do not sum to io's own
    /// sensor→motor value (must be 0).
    pub sum_mismatches: u64,
    /// Rows dropped by full logs (both processes).
    pub overflow: u64,
}

/// The stage histograms of one run and the join's [`StageCheck`].
#[derive(Debug, Clone)]
pub struct StageBreakdown {
    /// [`STAGE_NAMES`] histograms plus [`STAGE_SUM_NAME`].
    pub histograms: HistogramSet,
    /// The join's counts.
    pub check: StageCheck,
}

impl StageBreakdown {
    /// Join io's and attitude's rows (see the module docs).
    ///
    /// # Errors
    /// A histogram cannot be created.
    pub fn join(
        io: &[IoStamps],
        attitude: &[AttitudeStamps],
        overflow: u64,
    ) -> Result<Self, StageError> {
        let mut hs: Vec<LatencyHistogram> = STAGE_NAMES
            .iter()
            .map(|n| LatencyHistogram::new(*n))
            .collect::<Result<_, _>>()?;
        let mut sum = LatencyHistogram::new(STAGE_SUM_NAME)?;
        // (imu seq, attitude publish stamp) → attitude row.
        let by_key: HashMap<(u64, u64), &AttitudeStamps> =
            attitude.iter().map(|a| ((a[0], a[5]), a)).collect();
        let mut check = StageCheck {
            io_samples: io.len() as u64,
            attitude_samples: attitude.len() as u64,
            overflow,
            ..StageCheck::default()
        };
        for r in io {
            let [seq, measured, publish, io_wake, apply] = *r;
            let Some(a) = by_key.get(&(seq, publish)) else {
                check.unmatched_io += 1;
                continue;
            };
            check.joined += 1;
            if a[1] != measured {
                check.mismatched += 1;
                continue;
            }
            let t = [a[1], a[2], a[3], a[4], a[5], io_wake, apply];
            if t.windows(2).any(|w| w[1] < w[0]) {
                check.out_of_order += 1;
                continue;
            }
            let mut s = 0u64;
            for (h, w) in hs.iter_mut().zip(t.windows(2)) {
                let d = w[1] - w[0];
                h.record(d);
                s += d;
            }
            // io's own sensor→motor value of this command.
            let e2e = apply.saturating_sub(measured);
            if s != e2e {
                check.sum_mismatches += 1;
            }
            sum.record(s);
        }
        let mut histograms = HistogramSet::new();
        for h in hs {
            histograms.insert(h);
        }
        histograms.insert(sum);
        Ok(Self { histograms, check })
    }

    /// Read `stages.io.csv` and `stages.attitude.csv` of a bench directory
    /// and join them; `None` when either is missing.
    ///
    /// # Errors
    /// Unreadable or malformed files.
    pub fn from_dir(dir: &Path) -> Result<Option<Self>, StageError> {
        let io = read_csv::<5>(&dir.join(stage_file("io")))?;
        let att = read_csv::<6>(&dir.join(stage_file("attitude")))?;
        match (io, att) {
            (Some((io, o1)), Some((att, o2))) => Ok(Some(Self::join(&io, &att, o1 + o2)?)),
            _ => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_telescope_and_mismatches_are_counted() {
        // seq 1: 0 → 100 → 150 → 170 → 175 → 180 → 200.
        let att = [
            [1, 0, 100, 150, 170, 175],
            [2, 1000, 1100, 1120, 1130, 1140],
        ];
        let io = [
            [1, 0, 175, 180, 200],
            [2, 999, 1140, 1150, 1160], // measurement stamp disagrees
            [3, 0, 5, 6, 7],            // no attitude row
        ];
        let b = StageBreakdown::join(&io, &att, 0).unwrap();
        assert_eq!(b.check.joined, 2);
        assert_eq!(b.check.mismatched, 1);
        assert_eq!(b.check.unmatched_io, 1);
        assert_eq!(b.check.sum_mismatches, 0);
        let s = b.histograms.summaries();
        assert_eq!(s[STAGE_SUM_NAME].count, 1);
        assert_eq!(s[STAGE_SUM_NAME].max_ns, 200);
        assert_eq!(s["stage.io_publish_to_attitude_wake"].max_ns, 50);
        assert_eq!(s["stage.io_wake_to_apply"].max_ns, 20);
    }

    #[test]
    fn csv_round_trip_and_bad_lines() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = StampLog::<5>::with_capacity(2);
        log.push([1, 2, 3, 4, 5]);
        log.push([6, 7, 8, 9, 10]);
        log.push([0; 5]);
        assert_eq!(log.overflow(), 1);
        let p = log.write_csv(dir.path(), "io").unwrap();
        let (rows, overflow) = read_csv::<5>(&p).unwrap().unwrap();
        assert_eq!(rows, log.rows());
        assert_eq!(overflow, 1);
        std::fs::write(&p, "1,2,3\n").unwrap();
        let e = read_csv::<5>(&p).unwrap_err().to_string();
        assert!(e.contains(":1: expected 5"), "{e}");
        assert!(
            read_csv::<5>(&dir.path().join("none.csv"))
                .unwrap()
                .is_none()
        );
    }
}
