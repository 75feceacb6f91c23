//! Reading flight logs back, including logs of an unclean stop.

use std::path::Path;

use crate::error::RecorderError;
use crate::proto::ProtoError;
use crate::record::{Recordable, Topic};

/// One message read from a flight log.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedMessage {
    /// MCAP topic, e.g. `"/imu"`.
    pub topic: String,
    /// MCAP log time, ns (`header.stamp_ns` for bus messages).
    pub log_time_ns: u64,
    /// MCAP publish time, ns.
    pub publish_time_ns: u64,
    /// MCAP sequence (`header.seq`, low 32 bits; 0 for events).
    pub sequence: u32,
    /// The message as JSON (for protobuf channels: decoded, then in the
    /// same JSON form as the `json` encoding; see [`message_value`]).
    pub value: serde_json::Value,
}

/// What [`read_mcap_log`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct McapLog {
    /// Every complete message, in file order.
    pub messages: Vec<LoggedMessage>,
    /// `true` when the file is readable to its end (it ends with a footer and
    /// the magic): after a clean finish, and also after a kill *between*
    /// flushes (the recorder keeps a footer after its last chunk). `false`
    /// when the end is torn (messages up to the last complete chunk;
    /// [`crate::recover`] seals such a file for other readers).
    pub complete: bool,
    /// `true` when the file was finished cleanly (it has a summary: indexes
    /// and statistics); `false` after an unclean stop.
    pub finished: bool,
    /// Why reading stopped early (when `complete` is false).
    pub stopped_by: Option<String>,
}

/// Read every message of the MCAP file at `path` as
/// `(topic, log_time_ns, json)`, in file order.
///
/// Tolerates an unclean stop: a file without summary/footer, or whose last
/// record is torn, yields every message up to the last complete chunk. Use
/// [`read_mcap_log`] to also learn whether the file was complete.
/// Errors if the file cannot be read, is not MCAP, or a message is not JSON.
pub fn read_mcap(
    path: impl AsRef<Path>,
) -> Result<Vec<(String, u64, serde_json::Value)>, RecorderError> {
    Ok(read_mcap_log(path)?
        .messages
        .into_iter()
        .map(|m| (m.topic, m.log_time_ns, m.value))
        .collect())
}

/// Like [`read_mcap`], with publish times, sequences and completeness.
pub fn read_mcap_log(path: impl AsRef<Path>) -> Result<McapLog, RecorderError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| RecorderError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut log = McapLog {
        messages: Vec::new(),
        complete: false,
        finished: false,
        stopped_by: None,
    };
    let magic = mcap::MAGIC;
    if bytes.len() < magic.len() {
        // Killed before even the magic was written: empty but not an error.
        if magic.starts_with(&bytes) {
            log.stopped_by = Some(format!("file is only {} bytes long", bytes.len()));
            return Ok(log);
        }
        return Err(RecorderError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    if bytes[..magic.len()] != *magic {
        return Err(RecorderError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        mcap::read::Options::ValidateChunkCrcs.into(),
    )
    .map_err(|source| RecorderError::Mcap {
        path: path.to_path_buf(),
        source,
    })?;
    for item in stream {
        match item {
            Ok(m) => {
                let schema = m.channel.schema.as_ref().map(|s| s.name.as_str());
                let value = message_value(
                    &m.channel.topic,
                    &m.channel.message_encoding,
                    schema,
                    &m.data,
                )?;
                log.messages.push(LoggedMessage {
                    topic: m.channel.topic.clone(),
                    log_time_ns: m.log_time,
                    publish_time_ns: m.publish_time,
                    sequence: m.sequence,
                    value,
                });
            }
            Err(e) => {
                log.stopped_by = Some(e.to_string());
                return Ok(log);
            }
        }
    }
    log.complete = true;
    log.finished = matches!(mcap::Summary::read(&bytes), Ok(Some(_)));
    Ok(log)
}

/// A logged message's payload as its JSON value, whatever its encoding:
/// `json` is parsed, `protobuf` is decoded into its struct (chosen by schema
/// name, else topic name) and turned into the same JSON the `json` encoding
/// writes, so every reader sees one form.
pub fn message_value(
    topic: &str,
    message_encoding: &str,
    schema_name: Option<&str>,
    data: &[u8],
) -> Result<serde_json::Value, RecorderError> {
    let json_err = |source| RecorderError::Json {
        topic: topic.to_string(),
        source,
    };
    match message_encoding {
        "json" => serde_json::from_slice(data).map_err(json_err),
        "protobuf" => {
            let t = schema_name
                .and_then(|n| Topic::ALL.into_iter().find(|t| t.schema_name() == n))
                .or_else(|| Topic::from_name(topic))
                .ok_or_else(|| RecorderError::Proto {
                    topic: topic.to_string(),
                    source: ProtoError {
                        message: "?",
                        field: "<schema>",
                        what: format!("unknown message type {schema_name:?}"),
                    },
                })?;
            let mut buf = Vec::with_capacity(512);
            proto_to_json(t, data, &mut buf).map_err(|source| RecorderError::Proto {
                topic: topic.to_string(),
                source,
            })?;
            serde_json::from_slice(&buf).map_err(json_err)
        }
        other => Err(RecorderError::Proto {
            topic: topic.to_string(),
            source: ProtoError {
                message: "?",
                field: "<encoding>",
                what: format!("message encoding {other:?} is neither \"protobuf\" nor \"json\""),
            },
        }),
    }
}

fn proto_to_json(t: Topic, data: &[u8], out: &mut Vec<u8>) -> Result<(), ProtoError> {
    use kestrel_bus::msg::*;
    fn conv<T: Recordable>(data: &[u8], out: &mut Vec<u8>) -> Result<(), ProtoError> {
        let m = T::from_proto(data)?;
        m.write_json(out).map_err(|e| ProtoError {
            message: T::TOPIC.schema_name(),
            field: "<json>",
            what: e.to_string(),
        })
    }
    match t {
        Topic::Imu => conv::<ImuSample>(data, out),
        Topic::Pose => conv::<PoseSample>(data, out),
        Topic::AttitudeSetpoint => conv::<AttitudeSetpoint>(data, out),
        Topic::ActuatorCommand => conv::<ActuatorCommand>(data, out),
        Topic::PlantTruth => conv::<PlantTruth>(data, out),
        Topic::PositionSetpoint => conv::<PositionSetpoint>(data, out),
        Topic::Status => conv::<ProcessStatus>(data, out),
        Topic::LockstepAck => conv::<LockstepAck>(data, out),
        Topic::Event => conv::<crate::LogEvent>(data, out),
        Topic::Gps => conv::<GpsFix>(data, out),
    }
}

/// Decode a logged message's JSON back into its struct.
pub fn decode<T: Recordable>(value: &serde_json::Value) -> Result<T, RecorderError> {
    T::from_json(value).map_err(|source| RecorderError::Json {
        topic: T::TOPIC.name().into(),
        source,
    })
}

/// Rewrite the (possibly unclean) MCAP file `src` into a clean, indexed MCAP
/// file `dst` with the same schemas, channels and messages (everything up to
/// the last complete chunk of `src`). Returns the number of messages copied
/// and whether `src` was already complete. `dst` must differ from `src`.
pub fn recover_mcap(
    src: impl AsRef<Path>,
    dst: impl AsRef<Path>,
) -> Result<(usize, bool), RecorderError> {
    let (src, dst) = (src.as_ref(), dst.as_ref());
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| RecorderError::Io { path: p, source }
    };
    let bytes = std::fs::read(src).map_err(io(src))?;
    if bytes.len() < mcap::MAGIC.len() || bytes[..mcap::MAGIC.len()] != *mcap::MAGIC {
        return Err(RecorderError::NotMcap {
            path: src.to_path_buf(),
        });
    }
    let mcap_err = |p: &Path| {
        let p = p.to_path_buf();
        move |source| RecorderError::Mcap { path: p, source }
    };
    let out = std::fs::File::create(dst).map_err(io(dst))?;
    let mut writer = mcap::WriteOptions::new()
        .compression_threads(0)
        .create(std::io::BufWriter::new(out))
        .map_err(mcap_err(dst))?;
    let mut n = 0usize;
    let mut complete = true;
    for item in mcap::MessageStream::new(&bytes).map_err(mcap_err(src))? {
        match item {
            Ok(m) => {
                writer.write(&m).map_err(mcap_err(dst))?;
                n += 1;
            }
            Err(_) => {
                complete = false;
                break;
            }
        }
    }
    writer.finish().map_err(mcap_err(dst))?;
    let mut inner = writer.into_inner();
    std::io::Write::flush(&mut inner).map_err(io(dst))?;
    Ok((n, complete))
}
