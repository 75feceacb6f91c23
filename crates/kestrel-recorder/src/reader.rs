//! Reading flight logs back, including logs of an unclean stop.

use std::path::Path;

use crate::error::RecorderError;
use crate::record::Recordable;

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
    /// The message's JSON.
    pub value: serde_json::Value,
}

/// What [`read_mcap_log`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct McapLog {
    /// Every complete message, in file order.
    pub messages: Vec<LoggedMessage>,
    /// `true` when the file ended cleanly (data end, summary, footer, magic);
    /// `false` after an unclean stop (messages up to the last complete chunk).
    pub complete: bool,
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
                let value =
                    serde_json::from_slice(&m.data).map_err(|source| RecorderError::Json {
                        topic: m.channel.topic.clone(),
                        source,
                    })?;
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
    Ok(log)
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
