//! The crash-safe MCAP flight recorder.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::error::RecorderError;
use crate::record::{Recordable, Topic};
use crate::schema::json_schema;

/// Chunk compression of the flight log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// No compression (largest file, least CPU).
    None,
    /// zstd (default; best ratio, read by every MCAP tool).
    #[default]
    Zstd,
    /// lz4 (fastest compression).
    Lz4,
}

/// Options of a [`FlightRecorder`].
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// Flush (close the current chunk and write it out) once the newest
    /// message's log time is this far past the last flush, ns. Default 0.5 s.
    /// Must be >= 1.
    pub flush_interval_ns: u64,
    /// Flush after this many messages since the last flush. Default 4096.
    /// Must be >= 1.
    pub flush_every_messages: u64,
    /// Also close a chunk when its uncompressed size exceeds this, bytes.
    /// Default 1 MiB. Must be >= 1024.
    pub chunk_size_bytes: u64,
    /// Chunk compression. Default zstd (single-threaded, so the recorder
    /// never spawns compression threads next to the flight processes).
    pub compression: Compression,
    /// After each flush, also `fdatasync` the file, so a power loss (not only
    /// a process crash) keeps everything up to the flush. Default false: the
    /// kernel page cache already survives a crash of the recorder process.
    pub sync_on_flush: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            flush_interval_ns: 500_000_000,
            flush_every_messages: 4096,
            chunk_size_bytes: 1024 * 1024,
            compression: Compression::Zstd,
            sync_on_flush: false,
        }
    }
}

impl RecorderOptions {
    /// Check every field; the error names the field, its value and what is allowed.
    pub fn validate(&self) -> Result<(), RecorderError> {
        if self.flush_interval_ns == 0 {
            return Err(RecorderError::Option {
                field: "flush_interval_ns",
                value: "0".into(),
                allowed: "at least 1 ns",
            });
        }
        if self.flush_every_messages == 0 {
            return Err(RecorderError::Option {
                field: "flush_every_messages",
                value: "0".into(),
                allowed: "at least 1 message",
            });
        }
        if self.chunk_size_bytes < 1024 {
            return Err(RecorderError::Option {
                field: "chunk_size_bytes",
                value: self.chunk_size_bytes.to_string(),
                allowed: "at least 1024 bytes",
            });
        }
        Ok(())
    }
}

/// Counters of a [`FlightRecorder`].
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecorderStats {
    /// Messages written per topic, indexed by [`Topic::index`].
    pub messages: [u64; Topic::ALL.len()],
    /// Messages written in total.
    pub total_messages: u64,
    /// Flushes done (each writes one chunk).
    pub flushes: u64,
    /// Messages written since the last flush (lost if killed now).
    pub unflushed_messages: u64,
    /// Smallest and largest log time written, ns (None before the first message).
    pub log_time_range_ns: Option<(u64, u64)>,
}

impl RecorderStats {
    /// Messages written on `topic`.
    pub fn count(&self, topic: Topic) -> u64 {
        self.messages[topic.index()]
    }
}

/// Writes the flight log (MCAP, JSON messages with JSON Schemas) from bus
/// message structs; see the crate documentation for crash safety.
///
/// Not for a flight process's hot loop: each sample is serialised to JSON
/// (into a reused buffer) and chunks are compressed on flush.
pub struct FlightRecorder {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    sync_handle: Option<File>,
    channels: [u16; Topic::ALL.len()],
    buf: Vec<u8>,
    opts: RecorderOptions,
    stats: RecorderStats,
    last_flush_log_ns: Option<u64>,
    newest_log_ns: u64,
    last_flush_wall_ns: Option<u64>,
}

impl std::fmt::Debug for FlightRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlightRecorder")
            .field("path", &self.path)
            .field("open", &self.writer.is_some())
            .field("stats", &self.stats)
            .finish()
    }
}

impl FlightRecorder {
    /// Create (truncating) the MCAP file at `path` and register every
    /// [`Topic`]'s schema and channel; the file header, schemas and channels are
    /// on disk when this returns.
    pub fn create(path: impl AsRef<Path>, opts: RecorderOptions) -> Result<Self, RecorderError> {
        opts.validate()?;
        let path = path.as_ref().to_path_buf();
        let io_err = |source| RecorderError::Io {
            path: path.clone(),
            source,
        };
        let file = File::create(&path).map_err(io_err)?;
        let sync_handle = if opts.sync_on_flush {
            Some(file.try_clone().map_err(io_err)?)
        } else {
            None
        };
        let compression = match opts.compression {
            Compression::None => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let mcap_err = |source| RecorderError::Mcap {
            path: path.clone(),
            source,
        };
        // disable_seeking: chunks are built in memory and written whole, so the
        // file never holds a half-written chunk with a placeholder header.
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("kestrel-recorder ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_size_bytes))
            .disable_seeking(true)
            .create(BufWriter::with_capacity(256 * 1024, file))
            .map_err(mcap_err)?;
        let mut channels = [0u16; Topic::ALL.len()];
        let meta = BTreeMap::new();
        for topic in Topic::ALL {
            let schema = schema_for(topic).map_err(|source| RecorderError::Json {
                topic: topic.name().into(),
                source,
            })?;
            let schema_id = writer
                .add_schema(topic.schema_name(), "jsonschema", &schema)
                .map_err(mcap_err)?;
            channels[topic.index()] = writer
                .add_channel(schema_id, topic.name(), "json", &meta)
                .map_err(mcap_err)?;
        }
        let mut me = Self {
            path,
            writer: Some(writer),
            sync_handle,
            channels,
            buf: Vec::with_capacity(2048),
            opts,
            stats: RecorderStats::default(),
            last_flush_log_ns: None,
            newest_log_ns: 0,
            last_flush_wall_ns: None,
        };
        me.flush()?;
        Ok(me)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The counters so far.
    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    /// Log one message on its topic's channel (log time `header.stamp_ns`),
    /// flushing first if the flush policy says so.
    pub fn record<T: Recordable>(&mut self, msg: &T) -> Result<(), RecorderError> {
        let topic = T::TOPIC;
        self.buf.clear();
        msg.write_json(&mut self.buf)
            .map_err(|source| RecorderError::Json {
                topic: topic.name().into(),
                source,
            })?;
        let log_time = msg.log_time_ns();
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic.index()],
            sequence: msg.sequence(),
            log_time,
            publish_time: msg.publish_time_ns(),
        };
        let path = &self.path;
        let writer = self.writer.as_mut().ok_or_else(|| RecorderError::Io {
            path: path.clone(),
            source: std::io::Error::other("recorder already finished"),
        })?;
        writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(|source| RecorderError::Mcap {
                path: path.clone(),
                source,
            })?;
        let s = &mut self.stats;
        s.messages[topic.index()] += 1;
        s.total_messages += 1;
        s.unflushed_messages += 1;
        s.log_time_range_ns = Some(match s.log_time_range_ns {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
        self.newest_log_ns = self.newest_log_ns.max(log_time);
        let since = *self.last_flush_log_ns.get_or_insert(log_time);
        if self.stats.unflushed_messages >= self.opts.flush_every_messages
            || self.newest_log_ns.saturating_sub(since) >= self.opts.flush_interval_ns
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Log an event on `/event`.
    pub fn record_event(&mut self, event: &crate::LogEvent) -> Result<(), RecorderError> {
        self.record(event)
    }

    /// Close the current chunk, write it and flush the OS buffers (and
    /// `fdatasync` with [`RecorderOptions::sync_on_flush`]). After this returns,
    /// every message recorded so far survives a kill of this process.
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        let path = &self.path;
        if let Some(w) = self.writer.as_mut() {
            w.flush().map_err(|source| RecorderError::Mcap {
                path: path.clone(),
                source,
            })?;
        }
        if let Some(f) = &self.sync_handle {
            f.sync_data().map_err(|source| RecorderError::Io {
                path: path.clone(),
                source,
            })?;
        }
        self.stats.flushes += 1;
        self.stats.unflushed_messages = 0;
        self.last_flush_log_ns = None;
        Ok(())
    }

    /// Wall-clock flush policy for a caller's idle loop: flush if there are
    /// unflushed messages and `now_ns` (any monotonic clock, ns) is at least
    /// [`RecorderOptions::flush_interval_ns`] past the previous `poll_flush`
    /// flush. Keeps the loss bounded when messages stop arriving (e.g. a
    /// flight process crashed). Returns whether it flushed.
    pub fn poll_flush(&mut self, now_ns: u64) -> Result<bool, RecorderError> {
        let last = *self.last_flush_wall_ns.get_or_insert(now_ns);
        if self.stats.unflushed_messages > 0
            && now_ns.saturating_sub(last) >= self.opts.flush_interval_ns
        {
            self.flush()?;
            self.last_flush_wall_ns = Some(now_ns);
            return Ok(true);
        }
        Ok(false)
    }

    /// Clean end: write the last chunk, the summary (indexes, statistics) and
    /// the footer, and flush. Returns the final counters.
    pub fn finish(mut self) -> Result<RecorderStats, RecorderError> {
        self.finish_inner()?;
        Ok(self.stats.clone())
    }

    fn finish_inner(&mut self) -> Result<(), RecorderError> {
        let path = &self.path;
        if let Some(mut w) = self.writer.take() {
            w.finish().map_err(|source| RecorderError::Mcap {
                path: path.clone(),
                source,
            })?;
            let mut inner = w.into_inner();
            std::io::Write::flush(&mut inner).map_err(|source| RecorderError::Io {
                path: path.clone(),
                source,
            })?;
            if let Some(f) = &self.sync_handle {
                f.sync_data().map_err(|source| RecorderError::Io {
                    path: path.clone(),
                    source,
                })?;
            }
            self.stats.unflushed_messages = 0;
        }
        Ok(())
    }
}

impl Drop for FlightRecorder {
    /// Best effort clean end (errors are logged, not raised).
    fn drop(&mut self) {
        if self.writer.is_some()
            && let Err(e) = self.finish_inner()
        {
            tracing::warn!(
                "flight log {}: finishing on drop failed: {e}",
                self.path.display()
            );
        }
    }
}

fn schema_for(topic: Topic) -> serde_json::Result<Vec<u8>> {
    use kestrel_bus::msg::*;
    let v = match topic {
        Topic::Imu => json_schema::<ImuSample>(),
        Topic::Pose => json_schema::<PoseSample>(),
        Topic::AttitudeSetpoint => json_schema::<AttitudeSetpoint>(),
        Topic::ActuatorCommand => json_schema::<ActuatorCommand>(),
        Topic::PlantTruth => json_schema::<PlantTruth>(),
        Topic::PositionSetpoint => json_schema::<PositionSetpoint>(),
        Topic::Status => json_schema::<ProcessStatus>(),
        Topic::LockstepAck => json_schema::<LockstepAck>(),
        Topic::Event => json_schema::<crate::LogEvent>(),
    }?;
    serde_json::to_vec(&v)
}
