//! Replay of recorded poses at their original timing.
//!
//! Sources:
//! - a run folder (its `flight.mcap`, topic `/pose`) or an MCAP file: every
//!   recorded [`PoseSample`], timed by its `receive_ns` (when the vision
//!   process originally published it), keeping its original latency
//!   `receive_ns − header.stamp_ns`;
//! - a CSV `t_s,x_m,y_m,z_m[,qw,qx,qy,qz]` in Kestrel's frame (NED, m; FRD→NED
//!   quaternion), `t_s` = capture time, s. A header line is optional; when
//!   present, columns are found by these names (extra columns are ignored,
//!   so a wider table with those columns also works). Blank lines and lines
//!   starting with `#` are skipped. Rows must be in non-decreasing time.
//!
//! [`PoseReplay`] holds `(offset_ns, PoseSample)` pairs, offsets from the
//! first pose; [`ReplayPlayer`] releases them against a live clock, rebasing
//! every stamp so the first pose is published at the player's start time.

use std::path::{Path, PathBuf};

use kestrel_bus::msg::{Header, PoseSample, pose_validity};

use crate::frames::quat_normalize;

/// Errors loading a replay.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error("replay {path}: {source}")]
    Io {
        /// File path.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// The MCAP log could not be read or decoded.
    #[error("replay {path}: {reason}")]
    Mcap {
        /// File path.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A CSV line is malformed.
    #[error("replay {path} line {line}: {reason}")]
    Csv {
        /// File path.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What went wrong.
        reason: String,
    },
    /// The source holds no pose.
    #[error("replay {path}: no poses")]
    Empty {
        /// File path.
        path: PathBuf,
    },
}

/// One replayed pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayPose {
    /// When to publish it, relative to the first pose's publish time, ns.
    pub offset_ns: u64,
    /// Capture time minus publish time of the original (≤ 0), ns.
    pub capture_minus_publish_ns: i64,
    /// The pose as recorded (stamps in the original clock).
    pub pose: PoseSample,
}

/// A loaded replay, in publish order.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseReplay {
    /// The poses, offsets non-decreasing.
    pub poses: Vec<ReplayPose>,
}

impl PoseReplay {
    /// Load `path`: a folder (its `flight.mcap`), a `.csv` file, or any other
    /// file as MCAP.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ReplayError> {
        let path = path.as_ref();
        if path.is_dir() {
            Self::from_mcap(path.join("flight.mcap"))
        } else if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            Self::from_csv(path)
        } else {
            Self::from_mcap(path)
        }
    }

    /// Every `/pose` message of an MCAP flight log, timed by `receive_ns`.
    pub fn from_mcap(path: impl AsRef<Path>) -> Result<Self, ReplayError> {
        let path = path.as_ref();
        let err = |reason: String| ReplayError::Mcap {
            path: path.to_path_buf(),
            reason,
        };
        let messages = kestrel_recorder::read_mcap(path).map_err(|e| err(e.to_string()))?;
        let mut poses: Vec<PoseSample> = Vec::new();
        for (topic, _log_time, json) in messages {
            if topic == kestrel_recorder::Topic::Pose.name() {
                poses.push(
                    kestrel_recorder::decode::<PoseSample>(&json)
                        .map_err(|e| err(e.to_string()))?,
                );
            }
        }
        poses.sort_by_key(|p| p.receive_ns.max(p.header.stamp_ns));
        Self::from_poses(path, poses)
    }

    /// Poses from a CSV file (see module docs).
    pub fn from_csv(path: impl AsRef<Path>) -> Result<Self, ReplayError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ReplayError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse_csv(path, &text)
    }

    /// Parse CSV `text` (`path` is only used in errors).
    pub fn parse_csv(path: &Path, text: &str) -> Result<Self, ReplayError> {
        let csv_err = |line: usize, reason: String| ReplayError::Csv {
            path: path.to_path_buf(),
            line,
            reason,
        };
        const NAMES: [&str; 8] = ["t_s", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"];
        let mut columns: Option<Vec<Option<usize>>> = None;
        let mut poses = Vec::new();
        let mut last_t = f64::NEG_INFINITY;
        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if columns.is_none() && cells.first().is_some_and(|c| c.parse::<f64>().is_err()) {
                let idx: Vec<Option<usize>> = NAMES
                    .iter()
                    .map(|n| cells.iter().position(|c| c == n))
                    .collect();
                if idx[..4].iter().any(Option::is_none) {
                    return Err(csv_err(line_no, "header lacks t_s,x_m,y_m,z_m".into()));
                }
                columns = Some(idx);
                continue;
            }
            let idx = columns.get_or_insert_with(|| (0..8).map(Some).collect());
            let get = |k: usize| -> Result<Option<f64>, ReplayError> {
                match idx[k].and_then(|c| cells.get(c)) {
                    None => Ok(None),
                    Some(s) => s.parse::<f64>().map(Some).map_err(|_| {
                        csv_err(
                            line_no,
                            format!("column {} = {s:?} is not a number", NAMES[k]),
                        )
                    }),
                }
            };
            let mut v = [0.0f64; 8];
            let mut has_q = true;
            for (k, slot) in v.iter_mut().enumerate() {
                match get(k)? {
                    Some(x) => *slot = x,
                    None if k < 4 => return Err(csv_err(line_no, format!("missing {}", NAMES[k]))),
                    None => has_q = false,
                }
            }
            if !v.iter().all(|x| x.is_finite()) {
                return Err(csv_err(line_no, "non-finite value".into()));
            }
            if v[0] < 0.0 || v[0] < last_t {
                return Err(csv_err(
                    line_no,
                    format!("t_s = {} negative or decreasing", v[0]),
                ));
            }
            last_t = v[0];
            let q = if has_q {
                quat_normalize([v[4], v[5], v[6], v[7]], 0.05)
                    .ok_or_else(|| csv_err(line_no, "quaternion not unit".into()))?
            } else {
                [1.0, 0.0, 0.0, 0.0]
            };
            let t_ns = (v[0] * 1e9).round() as u64;
            poses.push(PoseSample {
                header: Header {
                    stamp_ns: t_ns,
                    seq: (poses.len() + 1) as u64,
                    source_stamp_ns: t_ns,
                    source_seq: 0,
                },
                receive_ns: t_ns,
                position_m: [v[1], v[2], v[3]],
                quaternion_wxyz: q,
                position_std_m: 0.0,
                valid: pose_validity::VALID,
                has_attitude: u32::from(has_q),
            });
        }
        Self::from_poses(path, poses)
    }

    fn from_poses(path: &Path, poses: Vec<PoseSample>) -> Result<Self, ReplayError> {
        let publish = |p: &PoseSample| p.receive_ns.max(p.header.stamp_ns);
        let Some(first) = poses.first().map(publish) else {
            return Err(ReplayError::Empty {
                path: path.to_path_buf(),
            });
        };
        Ok(Self {
            poses: poses
                .into_iter()
                .map(|p| ReplayPose {
                    offset_ns: publish(&p) - first,
                    capture_minus_publish_ns: i64::try_from(
                        i128::from(p.header.stamp_ns) - i128::from(publish(&p)),
                    )
                    .unwrap_or(0),
                    pose: p,
                })
                .collect(),
        })
    }

    /// Duration from the first to the last pose, ns.
    pub fn duration_ns(&self) -> u64 {
        self.poses.last().map_or(0, |p| p.offset_ns)
    }
}

/// Releases a [`PoseReplay`] against a live clock.
#[derive(Debug, Clone)]
pub struct ReplayPlayer {
    replay: PoseReplay,
    start_ns: u64,
    next: usize,
    seq: u64,
}

impl ReplayPlayer {
    /// Start playing: the first pose is due at `start_ns` (caller's clock, ns).
    pub fn new(replay: PoseReplay, start_ns: u64) -> Self {
        Self {
            replay,
            start_ns,
            next: 0,
            seq: 0,
        }
    }

    /// The next pose due at or before `now_ns`, rebased: `receive_ns` =
    /// `start_ns + offset_ns`, capture stamp = that plus the original
    /// (negative) latency, `seq` renumbered from 1, `source_*` = the original
    /// stamp/seq. Call repeatedly until `None` to drain what is due.
    pub fn poll(&mut self, now_ns: u64) -> Option<PoseSample> {
        let rp = self.replay.poses.get(self.next)?;
        let due = self.start_ns + rp.offset_ns;
        if due > now_ns {
            return None;
        }
        self.next += 1;
        self.seq += 1;
        let mut p = rp.pose;
        p.header.source_stamp_ns = rp.pose.header.stamp_ns;
        p.header.source_seq = rp.pose.header.seq;
        p.header.seq = self.seq;
        p.receive_ns = due;
        p.header.stamp_ns =
            u64::try_from(i128::from(due) + i128::from(rp.capture_minus_publish_ns)).unwrap_or(0);
        Some(p)
    }

    /// When the next pose is due (caller's clock, ns); `None` when finished.
    pub fn next_due_ns(&self) -> Option<u64> {
        self.replay
            .poses
            .get(self.next)
            .map(|p| self.start_ns + p.offset_ns)
    }

    /// Whether every pose has been released.
    pub fn finished(&self) -> bool {
        self.next >= self.replay.poses.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn csv_with_and_without_header() {
        let with = "t_s,x_m,y_m,z_m,qw,qx,qy,qz\n0.5,1,2,-3,1,0,0,0\n0.6,1.5,2,-3,0,0,0,1\n";
        let r = PoseReplay::parse_csv(Path::new("a.csv"), with).unwrap();
        assert_eq!(r.poses.len(), 2);
        assert_eq!(r.poses[1].offset_ns, 100_000_000);
        assert_eq!(r.poses[1].pose.position_m, [1.5, 2.0, -3.0]);
        assert_eq!(r.poses[1].pose.quaternion_wxyz, [0.0, 0.0, 0.0, 1.0]);
        let without = "# comment\n1.0,0,0,-1\n\n1.25,0,0,-2\n";
        let r = PoseReplay::parse_csv(Path::new("b.csv"), without).unwrap();
        assert_eq!(r.poses[1].offset_ns, 250_000_000);
        assert_eq!(r.poses[0].pose.has_attitude, 0);
        // Columns found by name, in any order, with extras.
        let wide = "z_m,extra,t_s,y_m,x_m\n-1,9,0.0,2,1\n";
        let r = PoseReplay::parse_csv(Path::new("c.csv"), wide).unwrap();
        assert_eq!(r.poses[0].pose.position_m, [1.0, 2.0, -1.0]);
    }

    #[test]
    fn csv_errors_name_the_line() {
        for (text, line) in [
            ("t_s,x_m,y_m,z_m\n0,1,2,3\n0.1,1,nan,3\n", 3),
            ("0,1,2,3\n-0.5,1,2,3\n", 2),
            ("0,1,2\n", 1),
            ("0,1,2,3,2,0,0,0\n", 1),
            ("1,1,2,3\n0.5,1,2,3\n", 2),
            ("t_s,a,b\n", 1),
        ] {
            match PoseReplay::parse_csv(Path::new("x.csv"), text) {
                Err(ReplayError::Csv { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: {other:?}"),
            }
        }
        assert!(matches!(
            PoseReplay::parse_csv(Path::new("x.csv"), "# nothing\n"),
            Err(ReplayError::Empty { .. })
        ));
    }

    #[test]
    fn player_releases_at_offsets_and_rebases() {
        let text = "0.0,0,0,0\n0.01,1,0,0\n0.03,2,0,0\n";
        let r = PoseReplay::parse_csv(Path::new("p.csv"), text).unwrap();
        let start = 5_000_000_000u64;
        let mut pl = ReplayPlayer::new(r, start);
        assert!(pl.poll(start - 1).is_none());
        let a = pl.poll(start).unwrap();
        assert_eq!((a.header.stamp_ns, a.header.seq), (start, 1));
        assert!(pl.poll(start + 9_999_999).is_none());
        // Late poll drains both due poses in order.
        let b = pl.poll(start + 40_000_000).unwrap();
        let c = pl.poll(start + 40_000_000).unwrap();
        assert_eq!(b.receive_ns, start + 10_000_000);
        assert_eq!(c.receive_ns, start + 30_000_000);
        assert_relative_eq!(c.position_m[0], 2.0);
        assert!(pl.finished() && pl.poll(u64::MAX).is_none());
    }
}
