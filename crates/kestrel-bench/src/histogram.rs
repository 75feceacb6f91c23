//! Named, preallocated latency histograms ([`LatencyHistogram`], [`HistogramSet`])
//! and their HdrHistogram interval-log files.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use base64::Engine as _;
use hdrhistogram::Histogram;
use hdrhistogram::serialization::interval_log::{
    IntervalLogIterator, IntervalLogWriterBuilder, LogEntry, Tag,
};
use hdrhistogram::serialization::{Deserializer, V2DeflateSerializer};

/// Lowest value every histogram distinguishes, ns.
pub const LOWEST_NS: u64 = 1;
/// Highest value every histogram holds, ns (10 s); larger values are clamped
/// to it and counted in [`LatencyHistogram::saturated`].
pub const HIGHEST_NS: u64 = 10_000_000_000;
/// Significant decimal digits kept by every histogram (value error ≤ 0.1 %).
pub const SIGNIFICANT_DIGITS: u8 = 3;
/// File extension of the interval-log files written by [`LatencyHistogram::write_log_file`].
pub const LOG_EXTENSION: &str = "hlog";

/// Comment (after the log's `#`) carrying the Kestrel metadata of a log file.
const META_COMMENT: &str = "kestrel-bench ";
/// The same comment as a line starts in the file.
const META_PREFIX: &str = "#kestrel-bench ";

/// Errors of histograms and their log files.
#[derive(Debug, thiserror::Error)]
pub enum HistogramError {
    /// A histogram name outside the allowed alphabet.
    #[error("invalid histogram name {name:?}: allowed are 1 to 100 characters of [a-z0-9._-]")]
    InvalidName {
        /// The rejected name.
        name: String,
    },
    /// hdrhistogram refused to create or merge a histogram.
    #[error("histogram {name:?}: {reason}")]
    Hdr {
        /// Histogram name.
        name: String,
        /// hdrhistogram's error.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// An interval log could not be parsed.
    #[error("invalid interval log {what}: {reason}")]
    Log {
        /// Which log (file name or histogram name).
        what: String,
        /// What is wrong.
        reason: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> HistogramError + '_ {
    move |source| HistogramError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Percentiles and counts of one histogram. Every `*_ns` is nanoseconds;
/// all zero when nothing was recorded.
///
/// JSON keys (stable, schema `kestrel.bench.v1`): `p50_ns`, `p90_ns`,
/// `p99_ns`, `p999_ns`, `max_ns`, `min_ns`, `mean_ns`, `count`, `lost`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct LatencySummary {
    /// Median, ns.
    pub p50_ns: u64,
    /// 90th percentile, ns.
    pub p90_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest recorded value, ns (at histogram resolution).
    pub max_ns: u64,
    /// Smallest recorded value, ns.
    pub min_ns: u64,
    /// Mean, ns.
    pub mean_ns: f64,
    /// Number of recorded values.
    pub count: u64,
    /// Number of samples that never arrived (lost, timed out or skipped).
    pub lost: u64,
}

/// A named latency histogram: hdrhistogram `Histogram<u64>` over
/// [`LOWEST_NS`]..=[`HIGHEST_NS`] ns with [`SIGNIFICANT_DIGITS`] digits,
/// preallocated with auto-resize off, plus a count of lost samples.
///
/// [`record`](Self::record), [`record_interval`](Self::record_interval) and
/// [`record_lost`](Self::record_lost) never allocate, lock or log: they may be
/// called in a fast loop.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    name: String,
    hist: Histogram<u64>,
    lost: u64,
    saturated: u64,
    created: SystemTime,
}

/// Check a histogram name: 1..=100 characters of `[a-z0-9._-]` (it is used
/// as a file name and as an interval-log tag).
pub fn validate_name(name: &str) -> Result<(), HistogramError> {
    let ok = !name.is_empty()
        && name.len() <= 100
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b"._-".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(HistogramError::InvalidName {
            name: name.to_string(),
        })
    }
}

impl LatencyHistogram {
    /// An empty histogram called `name` (see [`validate_name`]), e.g.
    /// `"hop.imu_to_attitude"`.
    pub fn new(name: impl Into<String>) -> Result<Self, HistogramError> {
        let name = name.into();
        validate_name(&name)?;
        let hist =
            Histogram::new_with_bounds(LOWEST_NS, HIGHEST_NS, SIGNIFICANT_DIGITS).map_err(|e| {
                HistogramError::Hdr {
                    name: name.clone(),
                    reason: format!("{e:?}"),
                }
            })?;
        Ok(Self {
            name,
            hist,
            lost: 0,
            saturated: 0,
            created: SystemTime::now(),
        })
    }

    /// The histogram's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Record one latency, ns. Values above [`HIGHEST_NS`] are clamped and
    /// counted in [`saturated`](Self::saturated). Never allocates.
    #[inline]
    pub fn record(&mut self, latency_ns: u64) {
        if latency_ns > HIGHEST_NS {
            self.saturated += 1;
        }
        self.hist.saturating_record(latency_ns);
    }

    /// Record `end_ns − start_ns` (ns, same clock); an end before the start
    /// (clock skew) records 0. Never allocates.
    #[inline]
    pub fn record_interval(&mut self, start_ns: u64, end_ns: u64) {
        self.record(end_ns.saturating_sub(start_ns));
    }

    /// Count `n` samples that never arrived. Never allocates.
    #[inline]
    pub fn record_lost(&mut self, n: u64) {
        self.lost = self.lost.saturating_add(n);
    }

    /// Number of recorded values.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// Number of lost samples.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Number of recorded values that exceeded [`HIGHEST_NS`] and were clamped.
    pub fn saturated(&self) -> u64 {
        self.saturated
    }

    /// The underlying hdrhistogram, values in ns.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    /// Value at `percentile` (0..=100), ns; 0 when empty.
    pub fn value_at_percentile(&self, percentile: f64) -> u64 {
        if self.hist.is_empty() {
            return 0;
        }
        self.hist
            .value_at_quantile((percentile / 100.0).clamp(0.0, 1.0))
    }

    /// p50/p90/p99/p99.9/max/min/mean, count and lost.
    pub fn summary(&self) -> LatencySummary {
        if self.hist.is_empty() {
            return LatencySummary {
                lost: self.lost,
                ..LatencySummary::default()
            };
        }
        LatencySummary {
            p50_ns: self.hist.value_at_quantile(0.5),
            p90_ns: self.hist.value_at_quantile(0.9),
            p99_ns: self.hist.value_at_quantile(0.99),
            p999_ns: self.hist.value_at_quantile(0.999),
            max_ns: self.hist.max(),
            min_ns: self.hist.min(),
            mean_ns: self.hist.mean(),
            count: self.hist.len(),
            lost: self.lost,
        }
    }

    /// Add `other`'s values and lost count to this histogram (names may differ).
    pub fn merge(&mut self, other: &LatencyHistogram) -> Result<(), HistogramError> {
        self.hist
            .add(&other.hist)
            .map_err(|e| HistogramError::Hdr {
                name: self.name.clone(),
                reason: format!("merge {:?}: {e:?}", other.name),
            })?;
        self.lost = self.lost.saturating_add(other.lost);
        self.saturated = self.saturated.saturating_add(other.saturated);
        Ok(())
    }

    /// Forget all values and lost samples (the allocation is kept).
    pub fn reset(&mut self) {
        self.hist.reset();
        self.lost = 0;
        self.saturated = 0;
        self.created = SystemTime::now();
    }

    /// Write this histogram as an HdrHistogram interval log (one interval,
    /// V2 deflate-compressed, tagged with the histogram name; `StartTime` /
    /// `BaseTime` = creation or last reset, interval length = time since).
    /// The lost and saturated counts go in a `#kestrel-bench` comment line
    /// read back by [`read_log`](Self::read_log).
    pub fn write_log<W: Write>(&self, out: &mut W) -> Result<(), HistogramError> {
        let log_err = |reason: String| HistogramError::Log {
            what: self.name.clone(),
            reason,
        };
        let mut serializer = V2DeflateSerializer::new();
        let elapsed = SystemTime::now()
            .duration_since(self.created)
            .unwrap_or(Duration::ZERO);
        let mut writer = IntervalLogWriterBuilder::new()
            .add_comment(&format!(
                "{META_COMMENT}name={} lost={} saturated={} unit=ns",
                self.name, self.lost, self.saturated
            ))
            .with_start_time(self.created)
            .with_base_time(self.created)
            .begin_log_with(out, &mut serializer)
            .map_err(|e| log_err(e.to_string()))?;
        let tag = Tag::new(&self.name).ok_or_else(|| log_err("name is not a valid tag".into()))?;
        writer
            .write_histogram(&self.hist, Duration::ZERO, elapsed, Some(tag))
            .map_err(|e| log_err(format!("{e:?}")))
    }

    /// Write [`write_log`](Self::write_log) to `dir/<name>.hlog` (creating
    /// `dir`); returns the file's path.
    pub fn write_log_file(&self, dir: &Path) -> Result<PathBuf, HistogramError> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let path = dir.join(format!("{}.{LOG_EXTENSION}", self.name));
        let mut buf = Vec::new();
        self.write_log(&mut buf)?;
        std::fs::write(&path, buf).map_err(io_err(&path))?;
        Ok(path)
    }

    /// Read a log written by [`write_log`](Self::write_log): the histogram of
    /// every interval is summed; the name comes from the first tag (or the
    /// `#kestrel-bench` comment), lost/saturated from that comment (0 if absent).
    pub fn read_log(bytes: &[u8]) -> Result<Self, HistogramError> {
        let text = String::from_utf8_lossy(bytes);
        let mut name: Option<String> = None;
        let mut lost = 0;
        let mut saturated = 0;
        for line in text.lines() {
            if let Some(meta) = line.strip_prefix(META_PREFIX) {
                for kv in meta.split_whitespace() {
                    match kv.split_once('=') {
                        Some(("name", v)) => name = Some(v.to_string()),
                        Some(("lost", v)) => lost = v.parse().unwrap_or(0),
                        Some(("saturated", v)) => saturated = v.parse().unwrap_or(0),
                        _ => {}
                    }
                }
            }
        }
        let mut total: Option<Histogram<u64>> = None;
        let mut deserializer = Deserializer::new();
        let what = |n: &Option<String>| n.clone().unwrap_or_else(|| "<unnamed>".into());
        for entry in IntervalLogIterator::new(bytes) {
            let entry = entry.map_err(|e| HistogramError::Log {
                what: what(&name),
                reason: format!("{e:?}"),
            })?;
            let LogEntry::Interval(interval) = entry else {
                continue;
            };
            if name.is_none() {
                name = interval.tag().map(|t| t.as_str().to_string());
            }
            let raw = base64::engine::general_purpose::STANDARD
                .decode(interval.encoded_histogram())
                .map_err(|e| HistogramError::Log {
                    what: what(&name),
                    reason: format!("base64: {e}"),
                })?;
            let h: Histogram<u64> =
                deserializer
                    .deserialize(&mut raw.as_slice())
                    .map_err(|e| HistogramError::Log {
                        what: what(&name),
                        reason: format!("histogram: {e:?}"),
                    })?;
            match &mut total {
                None => total = Some(h),
                Some(t) => t.add(&h).map_err(|e| HistogramError::Log {
                    what: what(&name),
                    reason: format!("merge intervals: {e:?}"),
                })?,
            }
        }
        let name = name.ok_or_else(|| HistogramError::Log {
            what: "<unnamed>".into(),
            reason: "no tag and no #kestrel-bench comment names the histogram".into(),
        })?;
        let mut out = Self::new(name)?;
        if let Some(t) = total {
            out.hist.add(&t).map_err(|e| HistogramError::Log {
                what: out.name.clone(),
                reason: format!("values outside 1 ns..10 s: {e:?}"),
            })?;
        }
        out.lost = lost;
        out.saturated = saturated;
        Ok(out)
    }

    /// [`read_log`](Self::read_log) of the file at `path`.
    pub fn read_log_file(path: &Path) -> Result<Self, HistogramError> {
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        Self::read_log(&bytes)
    }
}

/// An ordered collection of uniquely named [`LatencyHistogram`]s (e.g. every
/// hop of one run). Lookups by name are linear scans over a few entries:
/// meant for set-up and reporting, not for the fast loop (use
/// [`crate::HopRecorder`] there).
#[derive(Debug, Clone, Default)]
pub struct HistogramSet {
    items: Vec<LatencyHistogram>,
}

impl HistogramSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Add `h`, replacing any histogram of the same name.
    pub fn insert(&mut self, h: LatencyHistogram) {
        match self.items.iter_mut().find(|x| x.name == h.name) {
            Some(slot) => *slot = h,
            None => self.items.push(h),
        }
    }

    /// The histogram called `name`, created empty if missing.
    pub fn get_or_create(&mut self, name: &str) -> Result<&mut LatencyHistogram, HistogramError> {
        let idx = match self.items.iter().position(|x| x.name == name) {
            Some(i) => i,
            None => {
                self.items.push(LatencyHistogram::new(name)?);
                self.items.len() - 1
            }
        };
        Ok(&mut self.items[idx])
    }

    /// The histogram called `name`.
    pub fn get(&self, name: &str) -> Option<&LatencyHistogram> {
        self.items.iter().find(|x| x.name == name)
    }

    /// The histogram called `name`, mutably.
    pub fn get_mut(&mut self, name: &str) -> Option<&mut LatencyHistogram> {
        self.items.iter_mut().find(|x| x.name == name)
    }

    /// All histograms in insertion order.
    pub fn iter(&self) -> impl Iterator<Item = &LatencyHistogram> {
        self.items.iter()
    }

    /// Number of histograms.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// `true` when the set holds no histogram.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Merge every histogram of `other` into the one of the same name here
    /// (created if missing).
    pub fn merge(&mut self, other: &HistogramSet) -> Result<(), HistogramError> {
        for h in &other.items {
            self.get_or_create(&h.name)?.merge(h)?;
        }
        Ok(())
    }

    /// Name → summary of every histogram.
    pub fn summaries(&self) -> BTreeMap<String, LatencySummary> {
        self.items
            .iter()
            .map(|h| (h.name.clone(), h.summary()))
            .collect()
    }

    /// Write one `dir/<name>.hlog` interval log per histogram; returns the paths.
    pub fn write_logs(&self, dir: &Path) -> Result<Vec<PathBuf>, HistogramError> {
        self.items.iter().map(|h| h.write_log_file(dir)).collect()
    }

    /// Read every `*.hlog` file of `dir` (sorted by file name); histograms
    /// with the same name (e.g. from several runs) are merged.
    pub fn read_logs(dir: &Path) -> Result<Self, HistogramError> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io_err(dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == LOG_EXTENSION))
            .collect();
        paths.sort();
        let mut set = Self::new();
        for p in paths {
            let h = LatencyHistogram::read_log_file(&p)?;
            set.get_or_create(&h.name.clone())?.merge(&h)?;
        }
        Ok(set)
    }
}
