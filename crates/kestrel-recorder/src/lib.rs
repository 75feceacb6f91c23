//! Kestrel's flight log.
//!
//! The launcher subscribes to every bus topic (with deep buffers) and feeds
//! each received sample to a [`FlightRecorder`], which writes an MCAP file
//! (`flight.mcap` in the run folder, see [`RunDir`]) that Foxglove Studio and
//! PlotJuggler open directly:
//!
//! - one channel per [`Topic`] (`/imu`, `/pose`, `/attitude_setpoint`,
//!   `/actuator_command`, `/plant_truth`, `/position_setpoint`, `/status`,
//!   `/lockstep_ack`, and `/event` for [`LogEvent`]s), message encoding
//!   `protobuf` (default; schemas are `FileDescriptorSet`s built in code, see
//!   [`file_descriptor_set`]) or `json` (JSON Schemas), chosen by
//!   [`RecorderOptions::encoding`]; field names are exactly those of the
//!   structs in `kestrel_bus::msg` (one table line per field in `record.rs`);
//! - MCAP `log_time` = `header.stamp_ns`, `publish_time` = the message's own
//!   publish/receive stamp where it has one (else `header.stamp_ns`),
//!   MCAP `sequence` = `header.seq` (low 32 bits), all in ns.
//!
//! # Crash safety
//! Messages are collected in an in-memory chunk that is compressed and
//! written, whole, at every flush (by default every 0.5 s of message time per
//! topic or 4096 messages, plus whenever the caller calls
//! [`FlightRecorder::flush`] / [`FlightRecorder::poll_flush`]), followed by a
//! `DataEnd` + footer, which the next flush overwrites. So a recorder killed
//! between flushes leaves a valid MCAP that standard readers (Python `mcap`,
//! the `mcap` CLI, Foxglove) open; it has no summary and loses only the
//! messages since the last flush. A kill or power loss *during* a write can
//! leave a torn end: [`recover`] (and `kestrel log recover DIR`) cuts the file
//! back to its last complete chunk and seals it, in place. [`read_mcap`]
//! tolerates torn files as they are. A failed write (full disk) returns
//! [`RecorderError::Write`] with the messages lost, leaves the file valid up to
//! the previous flush, and later flushes try again.
//! [`FlightRecorder::finish`] writes the summary (indexes, statistics) and
//! footer for a clean end (dropping the recorder also tries to).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod error;
mod flight;
mod mcapfile;
mod proto;
mod reader;
mod record;
mod recover;
mod rundir;
mod schema;
mod writer;

pub use error::RecorderError;
pub use flight::{
    AppendFile, DataHealth, FLIGHT_LOG_FILE, Logged, RESERVE_BYTES, Reserve, WRITER_NICE,
    WriteFailure, error_chain, free_bytes, monotonic_ns, spawn_writer, write_atomic,
};
pub use proto::ProtoError;
pub use reader::{
    LoggedMessage, McapLog, decode, message_value, read_mcap, read_mcap_log, recover_mcap,
};
pub use record::{EventLevel, LogEvent, Recordable, Topic};
pub use recover::{Recovery, recover};
pub use rundir::{RunDir, RunDirError, utc_timestamp};
pub use schema::{file_descriptor_set, file_descriptor_set_bytes, json_schema};
pub use writer::{
    Compression, DeferredCompression, Encoding, FlightRecorder, RecorderOptions, RecorderStats,
};
