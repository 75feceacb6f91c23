//! The crash-safe MCAP flight recorder.

use std::fs::File;
use std::path::{Path, PathBuf};

use crate::error::RecorderError;
use crate::mcapfile::{McapFile, WriteFailure};
use crate::record::{Recordable, Topic};
use crate::schema::json_schema;

pub use crate::mcapfile::Compression;

/// Message encoding of the flight log's channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Encoding {
    /// Protobuf (proto3), schemas as `FileDescriptorSet`s (schema encoding
    /// `protobuf`). Default: compact and fast; Foxglove, PlotJuggler and the
    /// `mcap` tools decode it.
    #[default]
    Protobuf,
    /// JSON with a JSON Schema per channel (schema encoding `jsonschema`).
    Json,
}

impl Encoding {
    /// The MCAP channel `message_encoding`.
    pub const fn message_encoding(self) -> &'static str {
        match self {
            Encoding::Protobuf => "protobuf",
            Encoding::Json => "json",
        }
    }
    /// The MCAP schema `encoding`.
    pub const fn schema_encoding(self) -> &'static str {
        match self {
            Encoding::Protobuf => "protobuf",
            Encoding::Json => "jsonschema",
        }
    }
}

/// Options of a [`FlightRecorder`].
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// Flush (close the current chunk and write it out) once a message's log
    /// time is this far past the first message of its topic since the last
    /// flush, ns. Default 0.5 s. Must be >= 1.
    pub flush_interval_ns: u64,
    /// Flush after this many messages since the last flush. Default 4096.
    /// Must be >= 1.
    pub flush_every_messages: u64,
    /// Also close a chunk when its uncompressed size exceeds this, bytes.
    /// Default 1 MiB. Must be >= 1024.
    pub chunk_size_bytes: u64,
    /// Chunk compression. Default zstd (level 3, single-threaded, so the
    /// recorder never spawns compression threads next to the flight
    /// processes; only a deferred compression, after the flight, uses a few).
    pub compression: Compression,
    /// Message encoding. Default protobuf.
    pub encoding: Encoding,
    /// After each flush, also `fdatasync` the file, so a power loss (not only
    /// a process crash) keeps everything up to the flush. Default false: the
    /// kernel page cache already survives a crash of the recorder process.
    pub sync_on_flush: bool,
    /// Write the chunks uncompressed while recording and compress the whole
    /// file with [`compression`](Self::compression) at
    /// [`finish`](FlightRecorder::finish) (into a temporary file beside it,
    /// on a few threads, then renamed over it). For lockstep flights, which
    /// use every CPU: compressing during the flight slows it (measured:
    /// the 30 s paper flight's median 0.81 → 0.60 s without it); afterwards
    /// the CPUs are idle. While recording the file is a valid, uncompressed
    /// MCAP (≈ 2.4× larger), as crash-safe as ever; if the compression
    /// fails it stays so and nothing is lost. Default false.
    pub defer_compression: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            flush_interval_ns: 500_000_000,
            flush_every_messages: 4096,
            chunk_size_bytes: 1024 * 1024,
            compression: Compression::Zstd,
            encoding: Encoding::Protobuf,
            sync_on_flush: false,
            defer_compression: false,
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
    /// Messages accepted by `record` but lost because their chunk could not
    /// be written (full disk, I/O error). Included in `messages`/`total_messages`.
    pub lost_messages: u64,
    /// Flushes whose write failed.
    pub failed_flushes: u64,
    /// Log time of the newest message when the first write failed, ns
    /// ("data incomplete since"); None while every write succeeded.
    pub first_failure_log_ns: Option<u64>,
    /// The last write error, as text.
    pub last_write_error: Option<String>,
    /// With [`RecorderOptions::defer_compression`]: the compression at
    /// finish, if it ran.
    pub deferred: Option<DeferredCompression>,
}

/// What the compression at finish did ([`RecorderOptions::defer_compression`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeferredCompression {
    /// The file was compressed: its size before and after, bytes, and the
    /// wall time it took, ns.
    Done {
        /// Size written during the flight, bytes.
        raw_bytes: u64,
        /// Size of the compressed file, bytes.
        bytes: u64,
        /// Wall time of the compression (read back, compress, write, rename), ns.
        wall_ns: u64,
    },
    /// It failed; the file stays uncompressed (valid, complete).
    Failed(String),
}

impl RecorderStats {
    /// Messages written on `topic`.
    pub fn count(&self, topic: Topic) -> u64 {
        self.messages[topic.index()]
    }
}

/// Writes the flight log (MCAP; protobuf or JSON messages with their
/// schemas) from bus message structs; see the crate documentation for crash
/// safety.
///
/// Not for a flight process's hot loop (chunks are compressed and written on
/// flush), but cheap: a protobuf message is encoded straight into the open
/// chunk, without allocation.
pub struct FlightRecorder {
    path: PathBuf,
    file: Option<McapFile>,
    channels: [u16; Topic::ALL.len()],
    buf: Vec<u8>,
    opts: RecorderOptions,
    stats: RecorderStats,
    /// Per topic: log time of its first message since the last flush. Per
    /// topic because topics may stamp on different clocks (sim time vs.
    /// `CLOCK_MONOTONIC` for the processes' status in lockstep).
    first_log_ns: [Option<u64>; Topic::ALL.len()],
    newest_log_ns: u64,
    last_flush_wall_ns: Option<u64>,
}

impl std::fmt::Debug for FlightRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlightRecorder")
            .field("path", &self.path)
            .field("open", &self.file.is_some())
            .field("stats", &self.stats)
            .finish()
    }
}

impl FlightRecorder {
    /// Create (truncating) the MCAP file at `path` and register every
    /// [`Topic`]'s schema and channel; the file header, schemas and channels
    /// are on disk (as a valid, empty MCAP) when this returns.
    pub fn create(path: impl AsRef<Path>, opts: RecorderOptions) -> Result<Self, RecorderError> {
        opts.validate()?;
        let path = path.as_ref().to_path_buf();
        let io_err = |source| RecorderError::Io {
            path: path.clone(),
            source,
        };
        // Readable too: a deferred compression reads the chunks back.
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .map_err(io_err)?;
        let mut mcap = McapFile::new(
            file,
            if opts.defer_compression {
                Compression::None
            } else {
                opts.compression
            },
            concat!("kestrel-recorder ", env!("CARGO_PKG_VERSION")),
        )
        .map_err(io_err)?;
        let mut channels = [0u16; Topic::ALL.len()];
        let fds = match opts.encoding {
            Encoding::Protobuf => Some(crate::schema::file_descriptor_set_bytes()),
            Encoding::Json => None,
        };
        for topic in Topic::ALL {
            let schema = match &fds {
                Some(b) => b.clone(),
                None => schema_for(topic).map_err(|source| RecorderError::Json {
                    topic: topic.name().into(),
                    source,
                })?,
            };
            let schema_id = mcap.add_schema(
                topic.schema_name(),
                opts.encoding.schema_encoding(),
                &schema,
            );
            channels[topic.index()] =
                mcap.add_channel(schema_id, topic.name(), opts.encoding.message_encoding());
        }
        mcap.flush(opts.sync_on_flush)
            .map_err(|f| io_err(f.source))?;
        Ok(Self {
            path,
            file: Some(mcap),
            channels,
            buf: Vec::with_capacity(2048),
            opts,
            stats: RecorderStats {
                flushes: 1,
                ..RecorderStats::default()
            },
            first_log_ns: [None; Topic::ALL.len()],
            newest_log_ns: 0,
            last_flush_wall_ns: None,
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The counters so far.
    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    /// The options in force.
    pub fn options(&self) -> &RecorderOptions {
        &self.opts
    }

    /// Log one message on its topic's channel (log time `header.stamp_ns`),
    /// then flush if the flush policy says so.
    ///
    /// Errors: [`RecorderError::Write`] when that flush could not write (the
    /// message is kept in memory no longer; it and the rest of its chunk are
    /// counted in [`RecorderStats::lost_messages`]); the recorder stays usable
    /// and later flushes try again, so the caller reports the error and
    /// carries on. [`RecorderError::Finished`] after [`finish`](Self::finish).
    pub fn record<T: Recordable>(&mut self, msg: &T) -> Result<(), RecorderError> {
        let topic = T::TOPIC;
        let Some(w) = self.file.as_mut() else {
            return Err(RecorderError::Finished {
                path: self.path.clone(),
            });
        };
        let log_time = msg.log_time_ns();
        let ch = self.channels[topic.index()];
        match self.opts.encoding {
            Encoding::Protobuf => {
                w.message(ch, msg.sequence(), log_time, msg.publish_time_ns(), |out| {
                    msg.write_proto(out)
                });
            }
            Encoding::Json => {
                self.buf.clear();
                msg.write_json(&mut self.buf)
                    .map_err(|source| RecorderError::Json {
                        topic: topic.name().into(),
                        source,
                    })?;
                let buf = &self.buf;
                w.message(ch, msg.sequence(), log_time, msg.publish_time_ns(), |out| {
                    out.extend_from_slice(buf)
                });
            }
        }
        let chunk_full = w.chunk_len() as u64 >= self.opts.chunk_size_bytes;
        let s = &mut self.stats;
        s.messages[topic.index()] += 1;
        s.total_messages += 1;
        s.unflushed_messages += 1;
        s.log_time_range_ns = Some(match s.log_time_range_ns {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
        self.newest_log_ns = self.newest_log_ns.max(log_time);
        let since = *self.first_log_ns[topic.index()].get_or_insert(log_time);
        if chunk_full
            || self.stats.unflushed_messages >= self.opts.flush_every_messages
            || log_time.saturating_sub(since) >= self.opts.flush_interval_ns
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Log an event on `/event`.
    pub fn record_event(&mut self, event: &crate::LogEvent) -> Result<(), RecorderError> {
        self.record(event)
    }

    /// Close the current chunk, write it (and a fresh footer after it) and,
    /// with [`RecorderOptions::sync_on_flush`], `fdatasync`. After this
    /// returns `Ok`, every message recorded so far survives a kill of this
    /// process and the file is a valid MCAP for standard readers.
    ///
    /// A failed write returns [`RecorderError::Write`] with the number of
    /// messages lost; the file stays valid up to the previous flush.
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        let Some(w) = self.file.as_mut() else {
            return Ok(());
        };
        let r = w.flush(self.opts.sync_on_flush);
        self.stats.flushes += 1;
        self.stats.unflushed_messages = 0;
        self.first_log_ns = [None; Topic::ALL.len()];
        r.map_err(|f| self.write_failed(f))
    }

    fn write_failed(&mut self, f: WriteFailure) -> RecorderError {
        let s = &mut self.stats;
        s.lost_messages += f.lost_messages;
        s.failed_flushes += 1;
        s.first_failure_log_ns.get_or_insert(self.newest_log_ns);
        s.last_write_error = Some(f.source.to_string());
        RecorderError::Write {
            path: self.path.clone(),
            lost_messages: f.lost_messages,
            source: f.source,
        }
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
            self.last_flush_wall_ns = Some(now_ns);
            self.flush()?;
            return Ok(true);
        }
        Ok(false)
    }

    /// Clean end: write the last chunk, the summary (indexes, statistics) and
    /// the footer. Returns the final counters. On a write error the file
    /// keeps its last flushed state (still valid) and the error says what
    /// was lost.
    ///
    /// With [`RecorderOptions::defer_compression`] the finished file is then
    /// compressed ([`RecorderStats::deferred`] says how it went). Only here:
    /// a recorder dropped without `finish` (an error path, whose caller may
    /// still cut the file back) leaves the finished, uncompressed file.
    pub fn finish(mut self) -> Result<RecorderStats, RecorderError> {
        self.finish_inner(true)?;
        Ok(self.stats.clone())
    }

    fn finish_inner(&mut self, compress: bool) -> Result<(), RecorderError> {
        if let Some(mut w) = self.file.take() {
            let r = w.finish(self.opts.sync_on_flush);
            self.stats.unflushed_messages = 0;
            r.map_err(|f| self.write_failed(f))?;
            if compress && self.opts.defer_compression && self.opts.compression != Compression::None
            {
                self.stats.deferred = Some(self.compress_now(&mut w));
            }
        }
        Ok(())
    }

    /// The deferred compression of the finished file `w` (see
    /// [`RecorderOptions::defer_compression`]).
    fn compress_now(&self, w: &mut McapFile) -> DeferredCompression {
        let t0 = crate::monotonic_ns();
        let raw_bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        let mut tmp_name = self.path.as_os_str().to_owned();
        tmp_name.push(".compressing");
        let tmp = PathBuf::from(tmp_name);
        let sync = self.opts.sync_on_flush;
        let r = (|| -> std::io::Result<()> {
            let dest = File::create(&tmp)?;
            if w.recompress_into(dest, self.opts.compression, sync)? {
                std::fs::rename(&tmp, &self.path)
            } else {
                // Nothing was written to `dest`: never put it over the log.
                std::fs::remove_file(&tmp)
            }
        })();
        match r {
            Ok(()) => DeferredCompression::Done {
                raw_bytes,
                bytes: std::fs::metadata(&self.path).map_or(0, |m| m.len()),
                wall_ns: crate::monotonic_ns().saturating_sub(t0),
            },
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                let why = format!(
                    "compressing {} failed ({e}); it stays uncompressed and complete",
                    self.path.display()
                );
                tracing::warn!("{why}");
                DeferredCompression::Failed(why)
            }
        }
    }
}

impl Drop for FlightRecorder {
    /// Best effort clean end (errors are logged, not raised).
    fn drop(&mut self) {
        if self.file.is_some()
            && let Err(e) = self.finish_inner(false)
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
        Topic::Gps => json_schema::<GpsFix>(),
    }?;
    serde_json::to_vec(&v)
}
