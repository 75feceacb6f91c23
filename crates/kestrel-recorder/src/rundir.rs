//! The run folder of one flight: `runs/<UTC timestamp>-<instance>/`.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Why a run folder could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// The instance name is unusable in a folder name.
    #[error(
        "instance = {0:?}: must be 1..=64 characters of A-Z, a-z, 0-9, '-', '_' (no path separators)"
    )]
    BadInstance(String),
    /// The folder exists and is not empty, and overwriting was not allowed.
    #[error("{0}: run folder exists and is not empty (choose another folder, or allow overwrite)")]
    NotEmpty(PathBuf),
    /// The path exists but is not a folder.
    #[error("{0}: exists and is not a directory")]
    NotADirectory(PathBuf),
    /// The OS refused.
    #[error("{path}: {source}")]
    Io {
        /// The path concerned.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// A flight's run folder and the paths of the files in it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    dir: PathBuf,
}

/// The names of the files a run folder holds.
const FILES: [&str; 4] = ["flight.mcap", "trajectory.csv", "summary.json", "stack.log"];

fn validate_instance(instance: &str) -> Result<(), RunDirError> {
    let ok = !instance.is_empty()
        && instance.len() <= 64
        && instance
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(RunDirError::BadInstance(instance.to_string()))
    }
}

/// `YYYYMMDDTHHMMSSZ` for `t` (UTC, ISO 8601 basic format; no ':' so it is
/// valid in file names everywhere). Times before 1970 print as 1970.
pub fn utc_timestamp(t: SystemTime) -> String {
    let secs = t
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let (h, m, s) = (rem / 3600, (rem % 3600) / 60, rem % 60);
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if mo <= 2 { y + 1 } else { y };
    format!("{y:04}{mo:02}{d:02}T{h:02}{m:02}{s:02}Z")
}

impl RunDir {
    /// Create `<runs_root>/<UTC timestamp>-<instance>/` (and `runs_root` if
    /// needed) for a run starting now. If that folder already exists (two runs
    /// in the same second), `-2`, `-3`, … is appended; an existing folder is
    /// never reused.
    pub fn create_timestamped(
        runs_root: impl AsRef<Path>,
        instance: &str,
    ) -> Result<Self, RunDirError> {
        Self::create_timestamped_at(runs_root, instance, SystemTime::now())
    }

    /// [`create_timestamped`](Self::create_timestamped) with an explicit start time.
    pub fn create_timestamped_at(
        runs_root: impl AsRef<Path>,
        instance: &str,
        time: SystemTime,
    ) -> Result<Self, RunDirError> {
        validate_instance(instance)?;
        let root = runs_root.as_ref();
        std::fs::create_dir_all(root).map_err(|source| RunDirError::Io {
            path: root.to_path_buf(),
            source,
        })?;
        let base = format!("{}-{instance}", utc_timestamp(time));
        for n in 1u32.. {
            let name = if n == 1 {
                base.clone()
            } else {
                format!("{base}-{n}")
            };
            let dir = root.join(name);
            match std::fs::create_dir(&dir) {
                Ok(()) => return Ok(Self { dir }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 10_000 => continue,
                Err(source) => return Err(RunDirError::Io { path: dir, source }),
            }
        }
        unreachable!("the loop returns")
    }

    /// Use the given folder `dir`, creating it (and its parents) if needed.
    /// An existing non-empty folder is refused unless `overwrite` is true; with
    /// `overwrite` the four run files (`flight.mcap`, `trajectory.csv`,
    /// `summary.json`, `stack.log`) are removed if present, other files are
    /// left alone.
    pub fn create_at(dir: impl AsRef<Path>, overwrite: bool) -> Result<Self, RunDirError> {
        let dir = dir.as_ref().to_path_buf();
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| RunDirError::Io { path, source }
        };
        if dir.exists() {
            if !dir.is_dir() {
                return Err(RunDirError::NotADirectory(dir));
            }
            let non_empty = std::fs::read_dir(&dir).map_err(io(&dir))?.next().is_some();
            if non_empty {
                if !overwrite {
                    return Err(RunDirError::NotEmpty(dir));
                }
                for f in FILES {
                    let p = dir.join(f);
                    match std::fs::remove_file(&p) {
                        Ok(()) => {}
                        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                        Err(source) => return Err(RunDirError::Io { path: p, source }),
                    }
                }
            }
        } else {
            std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        }
        Ok(Self { dir })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }
    /// `<dir>/flight.mcap`: the MCAP flight log ([`crate::FlightRecorder`]).
    pub fn flight_mcap(&self) -> PathBuf {
        self.dir.join(FILES[0])
    }
    /// `<dir>/trajectory.csv`: the trajectory table.
    pub fn trajectory_csv(&self) -> PathBuf {
        self.dir.join(FILES[1])
    }
    /// `<dir>/summary.json`: the end-of-run summary.
    pub fn summary_json(&self) -> PathBuf {
        self.dir.join(FILES[2])
    }
    /// `<dir>/stack.log`: the processes' text logs.
    pub fn stack_log(&self) -> PathBuf {
        self.dir.join(FILES[3])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn timestamps() {
        assert_eq!(utc_timestamp(UNIX_EPOCH), "19700101T000000Z");
        // 2000-02-29 12:34:56 UTC = 951827696
        assert_eq!(
            utc_timestamp(UNIX_EPOCH + Duration::from_secs(951_827_696)),
            "20000229T123456Z"
        );
        // 2024-12-31 23:59:59 UTC = 1735689599
        assert_eq!(
            utc_timestamp(UNIX_EPOCH + Duration::from_secs(1_735_689_599)),
            "20241231T235959Z"
        );
    }

    #[test]
    fn timestamped_dirs_never_collide() {
        let tmp = tempfile::tempdir().unwrap();
        let t = UNIX_EPOCH + Duration::from_secs(1_735_689_599);
        let a = RunDir::create_timestamped_at(tmp.path(), "sim-1", t).unwrap();
        let b = RunDir::create_timestamped_at(tmp.path(), "sim-1", t).unwrap();
        assert_eq!(a.path(), tmp.path().join("20241231T235959Z-sim-1"));
        assert_eq!(b.path(), tmp.path().join("20241231T235959Z-sim-1-2"));
        assert!(a.path().is_dir() && b.path().is_dir());
        assert_eq!(a.flight_mcap(), a.path().join("flight.mcap"));
        assert_eq!(a.trajectory_csv(), a.path().join("trajectory.csv"));
        assert_eq!(a.summary_json(), a.path().join("summary.json"));
        assert_eq!(a.stack_log(), a.path().join("stack.log"));
        assert!(matches!(
            RunDir::create_timestamped_at(tmp.path(), "../evil", t),
            Err(RunDirError::BadInstance(_))
        ));
        assert!(RunDir::create_timestamped(tmp.path(), "").is_err());
    }

    #[test]
    fn given_dir_refuses_non_empty_unless_told() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path().join("a/b");
        let r = RunDir::create_at(&d, false).unwrap();
        assert!(d.is_dir());
        // Empty existing folder is fine.
        RunDir::create_at(&d, false).unwrap();
        std::fs::write(r.flight_mcap(), b"old").unwrap();
        std::fs::write(d.join("notes.txt"), b"keep").unwrap();
        let e = RunDir::create_at(&d, false).unwrap_err();
        assert!(matches!(e, RunDirError::NotEmpty(_)), "{e}");
        assert!(r.flight_mcap().exists());
        RunDir::create_at(&d, true).unwrap();
        assert!(!r.flight_mcap().exists());
        assert!(d.join("notes.txt").exists());
        // A file is not a folder.
        let f = tmp.path().join("file");
        std::fs::write(&f, b"x").unwrap();
        assert!(matches!(
            RunDir::create_at(&f, true),
            Err(RunDirError::NotADirectory(_))
        ));
    }
}
