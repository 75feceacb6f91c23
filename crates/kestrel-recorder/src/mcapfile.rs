//! A small, fast MCAP writer whose file is a valid MCAP after every flush.
//!
//! Layout while recording: `magic, Header, Schema*, Channel*, (Chunk,
//! MessageIndex*)*, DataEnd, Footer{summary_start: 0}, magic`. Every flush
//! writes the new chunk (and its message indexes) **over** the previous
//! `DataEnd, Footer, magic` tail and appends a new tail, in one positioned
//! write. So a file whose recorder was killed between flushes ends with a
//! valid footer and is read linearly by every standard reader (a footer with
//! `summary_start = 0` means "no summary, read the data section"). Only a kill
//! or power loss *during* that write can leave a torn end; [`crate::recover`]
//! cuts such a file back to its last complete chunk.
//!
//! [`McapFile::finish`] replaces the tail with `DataEnd`, a summary (schemas,
//! channels, statistics, chunk indexes, summary offsets) and a footer
//! pointing at it, so a cleanly finished file is fully indexed.
//!
//! A failed write (full disk, I/O error) never leaves a torn file behind
//! either: the tail is re-written at the last good end (those blocks are
//! already allocated), the file is cut there, the chunk's messages are
//! counted as lost and the error is returned; later flushes try again.

use std::collections::BTreeMap;
use std::fs::File;
use std::os::unix::fs::FileExt;

/// MCAP opcodes used here.
pub(crate) mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const STATISTICS: u8 = 0x0B;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// `DataEnd` (13 bytes) + `Footer` with no summary (29) + magic (8).
pub(crate) const TAIL_LEN: usize = 13 + 29 + 8;

/// Length of a Message record's fixed part: opcode, length, channel, sequence, 2 times.
const MSG_HEAD: usize = 1 + 8 + 2 + 4 + 8 + 8;

/// zstd level: 3 (zstd's default). On a 30 s paper flight's chunks, level 1
/// is 7 % larger (11.5 vs 10.8 MB) for ~40 % less compression CPU; level 3
/// keeps the log with lockstep acks under 15 MB at ≤ 1 µs per message.
const ZSTD_LEVEL: i32 = 3;

/// Chunk compression of the flight log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// No compression (largest file, least CPU).
    None,
    /// zstd (default; best ratio, read by every MCAP tool).
    #[default]
    Zstd,
    /// lz4 frames (fastest compression).
    Lz4,
}

impl Compression {
    /// The MCAP `compression` string.
    pub const fn mcap_name(self) -> &'static str {
        match self {
            Compression::None => "",
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
        }
    }
}

#[inline]
fn put_u16(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_le_bytes());
}
#[inline]
fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}
#[inline]
fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}
fn put_str(out: &mut Vec<u8>, s: &str) {
    put_u32(out, s.len() as u32);
    out.extend_from_slice(s.as_bytes());
}

/// Start a record: opcode and a placeholder length; returns where the length is.
fn begin(out: &mut Vec<u8>, opcode: u8) -> usize {
    out.push(opcode);
    let at = out.len();
    put_u64(out, 0);
    at
}

/// Patch the length of the record begun at `at`.
fn end(out: &mut [u8], at: usize) {
    let len = (out.len() - at - 8) as u64;
    out[at..at + 8].copy_from_slice(&len.to_le_bytes());
}

/// The tail that makes a file valid without a summary.
pub(crate) fn tail() -> [u8; TAIL_LEN] {
    let mut v = Vec::with_capacity(TAIL_LEN);
    let at = begin(&mut v, op::DATA_END);
    put_u32(&mut v, 0);
    end(&mut v, at);
    let at = begin(&mut v, op::FOOTER);
    put_u64(&mut v, 0);
    put_u64(&mut v, 0);
    put_u32(&mut v, 0);
    end(&mut v, at);
    v.extend_from_slice(mcap::MAGIC);
    let mut t = [0u8; TAIL_LEN];
    t.copy_from_slice(&v);
    t
}

struct SchemaRec {
    id: u16,
    name: String,
    encoding: String,
    data: Vec<u8>,
}

struct ChannelRec {
    id: u16,
    schema_id: u16,
    topic: String,
    encoding: String,
}

struct ChunkIndexRec {
    start_ns: u64,
    end_ns: u64,
    offset: u64,
    length: u64,
    index_offsets: Vec<(u16, u64)>,
    index_length: u64,
    compressed: u64,
    uncompressed: u64,
}

/// What a failed write cost.
#[derive(Debug)]
pub(crate) struct WriteFailure {
    pub source: std::io::Error,
    /// Messages of the chunk that could not be written.
    pub lost_messages: u64,
}

/// A chunk compressor; a zstd one keeps its context from chunk to chunk.
enum Compressor {
    None,
    Zstd(Box<zstd::bulk::Compressor<'static>>),
    Lz4,
}

impl Compressor {
    fn new(compression: Compression) -> std::io::Result<Self> {
        Ok(match compression {
            Compression::None => Compressor::None,
            Compression::Zstd => {
                Compressor::Zstd(Box::new(zstd::bulk::Compressor::new(ZSTD_LEVEL)?))
            }
            Compression::Lz4 => Compressor::Lz4,
        })
    }

    /// `records` compressed into `buf` (cleared; its allocation is reused).
    fn compress_into(&mut self, records: &[u8], mut buf: Vec<u8>) -> std::io::Result<Vec<u8>> {
        buf.clear();
        match self {
            Compressor::None => buf.extend_from_slice(records),
            Compressor::Zstd(z) => {
                buf.reserve(zstd::zstd_safe::compress_bound(records.len()));
                z.compress_to_buffer(records, &mut buf)?;
            }
            Compressor::Lz4 => buf = lz4_frame(records, buf)?,
        }
        Ok(buf)
    }
}

/// The low-level writer (see the module docs). Channel ids are `1..=n` in
/// the order of [`McapFile::add_channel`].
pub(crate) struct McapFile {
    file: File,
    /// Where the current tail starts = end of the good data.
    pos: u64,
    /// Records waiting for the next write (header, schemas, channels, chunks).
    out: Vec<u8>,
    chunk: Vec<u8>,
    chunk_msgs: u64,
    chunk_start_ns: u64,
    chunk_end_ns: u64,
    /// Per channel (index = id − 1): (log time, offset in chunk) of this chunk's messages.
    index: Vec<Vec<(u64, u64)>>,
    /// Per channel: messages in this chunk.
    chunk_counts: Vec<u64>,
    compression: Compression,
    compressor: Compressor,
    compressed: Vec<u8>,
    schemas: Vec<SchemaRec>,
    channels: Vec<ChannelRec>,
    chunk_indexes: Vec<ChunkIndexRec>,
    /// Written (durable) messages per channel.
    counts: Vec<u64>,
    written_messages: u64,
    time_range: Option<(u64, u64)>,
    /// Pending chunk index (committed when its write succeeds).
    pending: Vec<(ChunkIndexRec, Vec<u64>, (u64, u64))>,
    pending_msgs: u64,
}

impl McapFile {
    /// Start a file: magic and Header are queued (written on the first [`flush`](Self::flush)).
    pub fn new(file: File, compression: Compression, library: &str) -> std::io::Result<Self> {
        let compressor = Compressor::new(compression)?;
        let mut out = Vec::with_capacity(1 << 16);
        out.extend_from_slice(mcap::MAGIC);
        let at = begin(&mut out, op::HEADER);
        put_str(&mut out, "");
        put_str(&mut out, library);
        end(&mut out, at);
        Ok(Self {
            file,
            pos: 0,
            out,
            chunk: Vec::with_capacity(1 << 20),
            chunk_msgs: 0,
            chunk_start_ns: u64::MAX,
            chunk_end_ns: 0,
            index: Vec::new(),
            chunk_counts: Vec::new(),
            compression,
            compressor,
            compressed: Vec::new(),
            schemas: Vec::new(),
            channels: Vec::new(),
            chunk_indexes: Vec::new(),
            counts: Vec::new(),
            written_messages: 0,
            time_range: None,
            pending: Vec::new(),
            pending_msgs: 0,
        })
    }

    /// Register a schema (written before any chunk). Returns its id (1-based).
    pub fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> u16 {
        let id = self.schemas.len() as u16 + 1;
        let rec = SchemaRec {
            id,
            name: name.into(),
            encoding: encoding.into(),
            data: data.to_vec(),
        };
        write_schema(&mut self.out, &rec);
        self.schemas.push(rec);
        id
    }

    /// Register a channel. Returns its id (1-based).
    pub fn add_channel(&mut self, schema_id: u16, topic: &str, encoding: &str) -> u16 {
        let id = self.channels.len() as u16 + 1;
        let rec = ChannelRec {
            id,
            schema_id,
            topic: topic.into(),
            encoding: encoding.into(),
        };
        write_channel(&mut self.out, &rec);
        self.channels.push(rec);
        self.index.push(Vec::with_capacity(4096));
        self.chunk_counts.push(0);
        self.counts.push(0);
        id
    }

    /// Uncompressed bytes in the open chunk.
    pub fn chunk_len(&self) -> usize {
        self.chunk.len()
    }

    /// Append one message to the open chunk; `body` appends its payload.
    /// `channel` must come from [`add_channel`](Self::add_channel).
    #[inline]
    pub fn message(
        &mut self,
        channel: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        body: impl FnOnce(&mut Vec<u8>),
    ) {
        let c = &mut self.chunk;
        let offset = c.len();
        c.reserve(MSG_HEAD + 256);
        c.push(op::MESSAGE);
        put_u64(c, 0);
        put_u16(c, channel);
        put_u32(c, sequence);
        put_u64(c, log_time);
        put_u64(c, publish_time);
        body(c);
        end(c, offset + 1);
        let ch = usize::from(channel).saturating_sub(1);
        if let Some(ix) = self.index.get_mut(ch) {
            ix.push((log_time, offset as u64));
            self.chunk_counts[ch] += 1;
        }
        self.chunk_msgs += 1;
        self.chunk_start_ns = self.chunk_start_ns.min(log_time);
        self.chunk_end_ns = self.chunk_end_ns.max(log_time);
    }

    /// Compress the open chunk and queue it (with its message indexes) for
    /// the next write. No-op when it is empty.
    fn close_chunk(&mut self) -> std::io::Result<()> {
        if self.chunk_msgs == 0 {
            return Ok(());
        }
        let crc = crc32fast::hash(&self.chunk);
        let data: &[u8] = match &mut self.compressor {
            Compressor::None => &self.chunk,
            c => {
                self.compressed =
                    c.compress_into(&self.chunk, std::mem::take(&mut self.compressed))?;
                &self.compressed
            }
        };
        let base = self.pos + self.out.len() as u64;
        let out = &mut self.out;
        let chunk_at = out.len();
        let at = begin(out, op::CHUNK);
        put_u64(out, self.chunk_start_ns);
        put_u64(out, self.chunk_end_ns);
        put_u64(out, self.chunk.len() as u64);
        put_u32(out, crc);
        put_str(out, self.compression.mcap_name());
        put_u64(out, data.len() as u64);
        out.extend_from_slice(data);
        end(out, at);
        let chunk_length = (out.len() - chunk_at) as u64;
        let index_at = out.len();
        let mut index_offsets = Vec::new();
        for (i, ix) in self.index.iter_mut().enumerate() {
            if ix.is_empty() {
                continue;
            }
            let id = i as u16 + 1;
            index_offsets.push((id, base + (out.len() - chunk_at) as u64));
            let at = begin(out, op::MESSAGE_INDEX);
            put_u16(out, id);
            put_u32(out, (ix.len() * 16) as u32);
            for (t, off) in ix.iter() {
                put_u64(out, *t);
                put_u64(out, *off);
            }
            end(out, at);
            ix.clear();
        }
        let rec = ChunkIndexRec {
            start_ns: self.chunk_start_ns,
            end_ns: self.chunk_end_ns,
            offset: base,
            length: chunk_length,
            index_offsets,
            index_length: (out.len() - index_at) as u64,
            compressed: data.len() as u64,
            uncompressed: self.chunk.len() as u64,
        };
        let counts = std::mem::replace(&mut self.chunk_counts, vec![0; self.channels.len()]);
        self.pending
            .push((rec, counts, (self.chunk_start_ns, self.chunk_end_ns)));
        self.pending_msgs += self.chunk_msgs;
        self.chunk.clear();
        self.chunk_msgs = 0;
        self.chunk_start_ns = u64::MAX;
        self.chunk_end_ns = 0;
        Ok(())
    }

    /// Close the chunk and write everything queued plus a fresh tail at the
    /// end of the good data, in one positioned write; `sync` = `fdatasync` after.
    pub fn flush(&mut self, sync: bool) -> Result<(), WriteFailure> {
        let prelude = if self.pos == 0 { self.out.len() } else { 0 };
        if let Err(source) = self.close_chunk() {
            let lost = self.chunk_msgs + self.pending_msgs;
            self.drop_pending();
            if self.pos == 0 {
                self.out.truncate(prelude);
            }
            return Err(WriteFailure {
                source,
                lost_messages: lost,
            });
        }
        if self.out.is_empty() {
            return Ok(());
        }
        self.out.extend_from_slice(&tail());
        let r = self.file.write_all_at(&self.out, self.pos);
        let r = r.and_then(|()| if sync { self.file.sync_data() } else { Ok(()) });
        match r {
            Ok(()) => {
                self.pos += (self.out.len() - TAIL_LEN) as u64;
                self.out.clear();
                self.commit_pending();
                Ok(())
            }
            Err(source) => {
                let lost = self.pending_msgs;
                self.restore_tail(prelude);
                Err(WriteFailure {
                    source,
                    lost_messages: lost,
                })
            }
        }
    }

    fn commit_pending(&mut self) {
        for (rec, counts, (a, b)) in self.pending.drain(..) {
            for (c, n) in self.counts.iter_mut().zip(counts) {
                *c += n;
            }
            self.time_range = Some(match self.time_range {
                None => (a, b),
                Some((x, y)) => (x.min(a), y.max(b)),
            });
            self.chunk_indexes.push(rec);
        }
        self.written_messages += self.pending_msgs;
        self.pending_msgs = 0;
    }

    fn drop_pending(&mut self) {
        self.pending.clear();
        self.pending_msgs = 0;
        self.chunk.clear();
        self.chunk_msgs = 0;
        self.chunk_start_ns = u64::MAX;
        self.chunk_end_ns = 0;
        for ix in &mut self.index {
            ix.clear();
        }
        self.chunk_counts.iter_mut().for_each(|c| *c = 0);
    }

    /// After a failed write: forget the queued chunks, put the tail back at
    /// the end of the good data and cut the file there (best effort).
    fn restore_tail(&mut self, prelude: usize) {
        self.drop_pending();
        if self.pos == 0 {
            // Nothing on disk yet: keep magic/header/schemas/channels queued.
            self.out.truncate(prelude);
            let _ = self.file.set_len(0);
            return;
        }
        self.out.clear();
        if self.file.write_all_at(&tail(), self.pos).is_ok() {
            let _ = self.file.set_len(self.pos + TAIL_LEN as u64);
        }
    }

    /// Clean end: last chunk, `DataEnd`, summary, footer. The file is cut to
    /// its final length. On error the file keeps its last flushed state.
    pub fn finish(&mut self, sync: bool) -> Result<(), WriteFailure> {
        self.flush(false)?;
        self.write_summary(sync)
    }

    /// `DataEnd`, summary and footer at `pos`, for the chunks of
    /// `chunk_indexes`; the file is cut after them.
    fn write_summary(&mut self, sync: bool) -> Result<(), WriteFailure> {
        let mut s = Vec::with_capacity(4096);
        let at = begin(&mut s, op::DATA_END);
        put_u32(&mut s, 0);
        end(&mut s, at);
        let summary_start = self.pos + s.len() as u64;
        let sum_at = s.len();
        let mut groups: Vec<(u8, usize, u64)> = Vec::new();
        let g = s.len();
        for r in &self.schemas {
            write_schema(&mut s, r);
        }
        groups.push((op::SCHEMA, g, (s.len() - g) as u64));
        let g = s.len();
        for r in &self.channels {
            write_channel(&mut s, r);
        }
        groups.push((op::CHANNEL, g, (s.len() - g) as u64));
        let g = s.len();
        let at = begin(&mut s, op::STATISTICS);
        put_u64(&mut s, self.written_messages);
        put_u16(&mut s, self.schemas.len() as u16);
        put_u32(&mut s, self.channels.len() as u32);
        put_u32(&mut s, 0);
        put_u32(&mut s, 0);
        put_u32(&mut s, self.chunk_indexes.len() as u32);
        let (t0, t1) = self.time_range.unwrap_or((0, 0));
        put_u64(&mut s, t0);
        put_u64(&mut s, t1);
        let counts: BTreeMap<u16, u64> = self
            .counts
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(i, n)| (i as u16 + 1, *n))
            .collect();
        put_u32(&mut s, (counts.len() * 10) as u32);
        for (id, n) in &counts {
            put_u16(&mut s, *id);
            put_u64(&mut s, *n);
        }
        end(&mut s, at);
        groups.push((op::STATISTICS, g, (s.len() - g) as u64));
        if !self.chunk_indexes.is_empty() {
            let g = s.len();
            for c in &self.chunk_indexes {
                let at = begin(&mut s, op::CHUNK_INDEX);
                put_u64(&mut s, c.start_ns);
                put_u64(&mut s, c.end_ns);
                put_u64(&mut s, c.offset);
                put_u64(&mut s, c.length);
                put_u32(&mut s, (c.index_offsets.len() * 10) as u32);
                for (id, off) in &c.index_offsets {
                    put_u16(&mut s, *id);
                    put_u64(&mut s, *off);
                }
                put_u64(&mut s, c.index_length);
                put_str(&mut s, self.compression.mcap_name());
                put_u64(&mut s, c.compressed);
                put_u64(&mut s, c.uncompressed);
                end(&mut s, at);
            }
            groups.push((op::CHUNK_INDEX, g, (s.len() - g) as u64));
        }
        let summary_offset_start = self.pos + s.len() as u64;
        for (opcode, start, len) in groups {
            let at = begin(&mut s, op::SUMMARY_OFFSET);
            s.push(opcode);
            put_u64(&mut s, self.pos + start as u64);
            put_u64(&mut s, len);
            end(&mut s, at);
        }
        let at = begin(&mut s, op::FOOTER);
        put_u64(&mut s, summary_start);
        put_u64(&mut s, summary_offset_start);
        let crc = crc32fast::hash(&s[sum_at..]);
        put_u32(&mut s, crc);
        end(&mut s, at);
        s.extend_from_slice(mcap::MAGIC);
        let r = self
            .file
            .write_all_at(&s, self.pos)
            .and_then(|()| self.file.set_len(self.pos + s.len() as u64))
            .and_then(|()| if sync { self.file.sync_data() } else { Ok(()) });
        if let Err(source) = r {
            self.restore_tail(0);
            return Err(WriteFailure {
                source,
                lost_messages: 0,
            });
        }
        self.pos += s.len() as u64;
        Ok(())
    }

    /// After [`finish`](Self::finish) of a file written uncompressed: write
    /// the same file to `dest` with every chunk compressed as `to` —
    /// header, schemas, channels and message indexes byte for byte, chunk
    /// records re-encoded (same records, same CRC), chunk indexes and
    /// summary re-computed — then `self` describes `dest`. Reads the chunks
    /// back from the finished file a few at a time and compresses them on
    /// up to [`RECOMPRESS_THREADS`] threads. `Ok(false)` (and `dest`
    /// untouched) if there is nothing to do: `to` is none, or the file was
    /// not written uncompressed. On error `dest` is incomplete and `self`
    /// still describes the original, finished file.
    pub fn recompress_into(
        &mut self,
        dest: File,
        to: Compression,
        sync: bool,
    ) -> std::io::Result<bool> {
        if to == Compression::None || self.compression != Compression::None {
            return Ok(false);
        }
        let prelude_len = self.chunk_indexes.first().map_or(self.pos, |c| c.offset);
        let mut prelude = vec![0u8; usize::try_from(prelude_len).map_err(std::io::Error::other)?];
        self.file.read_exact_at(&mut prelude, 0)?;
        dest.write_all_at(&prelude, 0)?;
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .clamp(1, RECOMPRESS_THREADS);
        // One compressor per thread, kept for the whole file.
        let mut compressors = (0..threads)
            .map(|_| Compressor::new(to))
            .collect::<std::io::Result<Vec<_>>>()?;
        let mut out = Rewrite {
            dest: &dest,
            to,
            pos: prelude_len,
            indexes: Vec::with_capacity(self.chunk_indexes.len()),
            scratch: Vec::new(),
        };
        // A pipeline: this thread reads the next chunks while the workers
        // compress, and writes the results in file order; at most
        // RECOMPRESS_WINDOW chunks are read and not yet written.
        let (job_tx, job_rx) = std::sync::mpsc::sync_channel::<Job>(RECOMPRESS_WINDOW);
        let job_rx = std::sync::Mutex::new(job_rx);
        let (done_tx, done_rx) = std::sync::mpsc::channel::<Done>();
        let file = &self.file;
        let chunks = &self.chunk_indexes;
        std::thread::scope(|sc| -> std::io::Result<()> {
            for comp in &mut compressors {
                let (job_rx, done_tx) = (&job_rx, done_tx.clone());
                sc.spawn(move || compress_worker(comp, job_rx, &done_tx));
            }
            drop(done_tx);
            let mut ready: BTreeMap<usize, Done> = BTreeMap::new();
            let mut written = 0usize;
            // Write every result that is next in file order (after waiting
            // for one more if `wait`).
            let mut drain = |ready: &mut BTreeMap<usize, Done>,
                             written: &mut usize,
                             wait: bool|
             -> std::io::Result<()> {
                if wait {
                    let d = done_rx
                        .recv()
                        .map_err(|_| std::io::Error::other("the compression threads stopped"))?;
                    ready.insert(d.index, d);
                }
                while let Some(d) = ready.remove(written) {
                    let c = chunks
                        .get(d.index)
                        .ok_or_else(|| std::io::Error::other("chunk index out of range"))?;
                    out.write(c, &d.raw, d.compressed?)?;
                    *written += 1;
                }
                Ok(())
            };
            for (i, c) in chunks.iter().enumerate() {
                while i - written >= RECOMPRESS_WINDOW {
                    drain(&mut ready, &mut written, true)?;
                }
                let len =
                    usize::try_from(c.length + c.index_length).map_err(std::io::Error::other)?;
                let mut raw = vec![0u8; len];
                file.read_exact_at(&mut raw, c.offset)?;
                job_tx
                    .send(Job {
                        index: i,
                        raw,
                        chunk_len: c.length,
                    })
                    .map_err(|_| std::io::Error::other("the compression threads stopped"))?;
                drain(&mut ready, &mut written, false)?;
            }
            drop(job_tx);
            while written < chunks.len() {
                drain(&mut ready, &mut written, true)?;
            }
            Ok(())
        })?;
        let (pos, indexes) = (out.pos, out.indexes);
        let original = std::mem::replace(&mut self.file, dest);
        let (old_pos, old_indexes) = (
            self.pos,
            std::mem::replace(&mut self.chunk_indexes, indexes),
        );
        self.pos = pos;
        self.compression = to;
        if let Err(f) = self.write_summary(sync) {
            self.file = original;
            self.pos = old_pos;
            self.chunk_indexes = old_indexes;
            self.compression = Compression::None;
            return Err(f.source);
        }
        Ok(true)
    }
}

/// Threads [`McapFile::recompress_into`] compresses on (at most).
pub const RECOMPRESS_THREADS: usize = 4;
/// Chunks read back and compressed together (bounds the memory to a few
/// chunk sizes).
const RECOMPRESS_WINDOW: usize = 8;

/// A chunk read back, for a compression worker.
struct Job {
    /// Position in the file's chunk order.
    index: usize,
    /// The Chunk record and its MessageIndex records.
    raw: Vec<u8>,
    /// Length of the Chunk record in `raw`.
    chunk_len: u64,
}

/// A chunk compressed by a worker: its records' compressed bytes, or why not.
struct Done {
    index: usize,
    raw: Vec<u8>,
    compressed: std::io::Result<Vec<u8>>,
}

/// Compress the jobs of `jobs` until it closes, each into one [`Done`]
/// (a panic while compressing becomes that chunk's error, so the writer
/// never waits for a result that cannot come).
fn compress_worker(
    comp: &mut Compressor,
    jobs: &std::sync::Mutex<std::sync::mpsc::Receiver<Job>>,
    done: &std::sync::mpsc::Sender<Done>,
) {
    loop {
        let job = match jobs.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(job) = job else { return };
        let compressed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            RawChunk::parse(&job.raw, job.chunk_len)
                .and_then(|p| comp.compress_into(p.records, Vec::new()))
        }))
        .unwrap_or_else(|_| Err(std::io::Error::other("a compression thread panicked")));
        if done
            .send(Done {
                index: job.index,
                raw: job.raw,
                compressed,
            })
            .is_err()
        {
            return;
        }
    }
}

/// The compressed file being written by [`McapFile::recompress_into`].
struct Rewrite<'a> {
    dest: &'a File,
    to: Compression,
    /// Where the next chunk goes.
    pos: u64,
    /// The new file's chunk indexes so far.
    indexes: Vec<ChunkIndexRec>,
    scratch: Vec<u8>,
}

impl Rewrite<'_> {
    /// Write chunk `c` (read back as `raw`) with its records compressed to
    /// `data`, then its message indexes unchanged.
    fn write(&mut self, c: &ChunkIndexRec, raw: &[u8], data: Vec<u8>) -> std::io::Result<()> {
        let p = RawChunk::parse(raw, c.length)?;
        let out = &mut self.scratch;
        out.clear();
        let at = begin(out, op::CHUNK);
        put_u64(out, p.start_ns);
        put_u64(out, p.end_ns);
        put_u64(out, p.records.len() as u64);
        put_u32(out, p.crc);
        put_str(out, self.to.mcap_name());
        put_u64(out, data.len() as u64);
        out.extend_from_slice(&data);
        end(out, at);
        let length = out.len() as u64;
        out.extend_from_slice(p.indexes);
        self.dest.write_all_at(out, self.pos)?;
        let pos = self.pos;
        self.indexes.push(ChunkIndexRec {
            start_ns: c.start_ns,
            end_ns: c.end_ns,
            offset: pos,
            length,
            // Same place within the message-index block.
            index_offsets: c
                .index_offsets
                .iter()
                .map(|(id, off)| (*id, pos + length + (off - c.offset - c.length)))
                .collect(),
            index_length: c.index_length,
            compressed: data.len() as u64,
            uncompressed: c.uncompressed,
        });
        self.pos += out.len() as u64;
        Ok(())
    }
}

/// An uncompressed Chunk record read back, and the MessageIndex records after it.
struct RawChunk<'a> {
    start_ns: u64,
    end_ns: u64,
    crc: u32,
    records: &'a [u8],
    indexes: &'a [u8],
}

impl<'a> RawChunk<'a> {
    /// `buf`: the Chunk record (`chunk_len` bytes) and its message indexes.
    fn parse(buf: &'a [u8], chunk_len: u64) -> std::io::Result<Self> {
        let bad = |what: &str| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("flight log: chunk read back for compression: {what}"),
            )
        };
        let u64_at = |at: usize| -> std::io::Result<u64> {
            buf.get(at..at + 8)
                .and_then(|b| b.try_into().ok())
                .map(u64::from_le_bytes)
                .ok_or_else(|| bad("truncated"))
        };
        let u32_at = |at: usize| -> std::io::Result<u32> {
            buf.get(at..at + 4)
                .and_then(|b| b.try_into().ok())
                .map(u32::from_le_bytes)
                .ok_or_else(|| bad("truncated"))
        };
        if buf.first() != Some(&op::CHUNK) {
            return Err(bad("not a Chunk record"));
        }
        let chunk_len = usize::try_from(chunk_len).map_err(|_| bad("too long"))?;
        let start_ns = u64_at(9)?;
        let end_ns = u64_at(17)?;
        let uncompressed = u64_at(25)?;
        let crc = u32_at(33)?;
        let name_len = u32_at(37)? as usize;
        if name_len != 0 {
            return Err(bad("already compressed"));
        }
        let records_len = u64_at(41)?;
        if records_len != uncompressed {
            return Err(bad("record length differs from the uncompressed size"));
        }
        let from = 49usize;
        let to = usize::try_from(records_len)
            .ok()
            .and_then(|n| from.checked_add(n))
            .filter(|t| *t <= chunk_len && chunk_len <= buf.len())
            .ok_or_else(|| bad("records overrun the chunk"))?;
        Ok(Self {
            start_ns,
            end_ns,
            crc,
            records: &buf[from..to],
            indexes: &buf[chunk_len..],
        })
    }
}

/// `records` as one lz4 frame (level 1), written into `buf` (cleared; its
/// allocation is reused).
fn lz4_frame(records: &[u8], mut buf: Vec<u8>) -> std::io::Result<Vec<u8>> {
    buf.clear();
    let mut enc = lz4::EncoderBuilder::new().level(1).build(buf)?;
    std::io::Write::write_all(&mut enc, records)?;
    let (buf, r) = enc.finish();
    r.map(|()| buf)
}

fn write_schema(out: &mut Vec<u8>, r: &SchemaRec) {
    let at = begin(out, op::SCHEMA);
    put_u16(out, r.id);
    put_str(out, &r.name);
    put_str(out, &r.encoding);
    put_u32(out, r.data.len() as u32);
    out.extend_from_slice(&r.data);
    end(out, at);
}

fn write_channel(out: &mut Vec<u8>, r: &ChannelRec) {
    let at = begin(out, op::CHANNEL);
    put_u16(out, r.id);
    put_u16(out, r.schema_id);
    put_str(out, &r.topic);
    put_str(out, &r.encoding);
    put_u32(out, 0);
    end(out, at);
}
