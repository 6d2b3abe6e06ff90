//! MCAP recordings of protobuf samples: a writer that survives `kill -9` up to its last
//! flushed chunk, and a reader that reads such a truncated file without error.
//!
//! Every channel is one topic (a key expression) with message encoding `protobuf`; every
//! schema is one message type, named by its fully-qualified protobuf name, with encoding
//! `protobuf` and the schema's encoded `FileDescriptorSet` as data — what Foxglove and the
//! Python `mcap-protobuf-support` decoder look for.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use mcap::records::Record;

use crate::msg::{self, MessageName};

/// Message and schema encoding of every channel we write.
pub const PROTOBUF: &str = "protobuf";

/// Bytes of an MCAP Message record besides its payload: opcode (1), record length (8),
/// channel id (2), sequence (4), log time (8), publish time (8).
const MESSAGE_RECORD_OVERHEAD: u64 = 31;

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    None,
    Lz4,
    #[default]
    Zstd,
}

impl Compression {
    fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::None => None,
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::Zstd => Some(mcap::Compression::Zstd),
        }
    }
}

#[derive(Debug, Clone)]
pub struct RecorderOptions {
    /// A chunk is closed and written once its uncompressed content reaches this size.
    pub chunk_size_bytes: u64,
    /// ... or once this much time has passed since its first message, so a slow topic
    /// still reaches the disk regularly. This bounds what a `kill -9` loses.
    pub flush_interval: Duration,
    pub compression: Compression,
    /// Also `sync_data` the file at every chunk (survives a power cut, not just a killed
    /// process; costs a disk sync per chunk).
    pub sync_data: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            chunk_size_bytes: 1024 * 1024,
            flush_interval: Duration::from_secs(1),
            compression: Compression::Zstd,
            sync_data: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {source}")]
    Mcap { path: String, source: mcap::McapError },
    #[error("{path}: not an MCAP file (no MCAP magic at the start)")]
    NotMcap { path: String },
    #[error("{0}")]
    Schema(String),
    #[error("{path}: the recording is already finished")]
    Finished { path: String },
}

/// Messages written so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecorderStats {
    pub messages_per_topic: BTreeMap<String, u64>,
    pub messages: u64,
    /// Chunks closed and handed to the OS.
    pub chunks: u64,
}

struct ChannelState {
    id: u16,
    schema_name: String,
    sequence: u32,
}

/// The file under the MCAP writer: buffered, and its `flush` reaches the OS (and, when
/// asked, the disk). The writer never seeks (`disable_seeking`), so a chunk is written only
/// once complete and a killed process never leaves a chunk header pointing at nothing.
struct DurableFile {
    file: BufWriter<File>,
    sync_data: bool,
}

impl Write for DurableFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()?;
        if self.sync_data {
            self.file.get_ref().sync_data()?;
        }
        Ok(())
    }
}

impl Seek for DurableFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

/// Writes protobuf samples to an MCAP file.
pub struct Recorder {
    path: String,
    writer: Option<mcap::Writer<DurableFile>>,
    opts: RecorderOptions,
    known_messages: HashSet<String>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, ChannelState>,
    /// Opening time and uncompressed size of the chunk being filled.
    chunk_opened: Option<Instant>,
    chunk_bytes: u64,
    stats: RecorderStats,
    encode_buf: Vec<u8>,
}

impl Recorder {
    pub fn create(path: impl AsRef<Path>, opts: RecorderOptions) -> Result<Self, RecordingError> {
        let path_ref = path.as_ref();
        let name = path_ref.display().to_string();
        let file = File::create(path_ref).map_err(|source| RecordingError::Io { path: name.clone(), source })?;
        let sink = DurableFile { file: BufWriter::with_capacity(64 * 1024, file), sync_data: opts.sync_data };
        let writer = mcap::WriteOptions::new()
            .compression(opts.compression.to_mcap())
            // We close chunks ourselves (size or age), each followed by a flush.
            .chunk_size(None)
            .disable_seeking(true)
            // One compression thread per chunk is plenty for samples and keeps a Pi calm.
            .compression_threads(0)
            .profile("")
            .library(concat!("wrenchflow/", env!("CARGO_PKG_VERSION")))
            .create(sink)
            .map_err(|source| RecordingError::Mcap { path: name.clone(), source })?;
        let mut rec = Recorder {
            path: name,
            writer: Some(writer),
            opts,
            known_messages: descriptor_message_names(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            chunk_opened: None,
            chunk_bytes: 0,
            stats: RecorderStats::default(),
            encode_buf: Vec::new(),
        };
        // The header reaches the disk at once: even a recorder killed before its first
        // chunk leaves a file that reads as an (empty) MCAP.
        rec.flush_writer()?;
        Ok(rec)
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    /// Writes one encoded message of type `schema_name` (fully-qualified, e.g.
    /// `wrenchflow.v1.JointState`) on `topic`.
    pub fn write(
        &mut self,
        topic: &str,
        schema_name: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RecordingError> {
        let channel_id = self.channel_for(topic, schema_name)?;
        let state = self.channels.get_mut(topic).expect("channel_for registered the topic");
        let sequence = state.sequence;
        state.sequence = state.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader { channel_id, sequence, log_time: log_time_ns, publish_time: publish_time_ns };
        let path = &self.path;
        let writer = self.writer.as_mut().ok_or_else(|| RecordingError::Finished { path: path.clone() })?;
        writer.write_to_known_channel(&header, payload).map_err(|source| RecordingError::Mcap { path: path.clone(), source })?;
        self.chunk_opened.get_or_insert_with(Instant::now);
        self.chunk_bytes += MESSAGE_RECORD_OVERHEAD + payload.len() as u64;
        // The topic's key is allocated once, not per message.
        match self.stats.messages_per_topic.get_mut(topic) {
            Some(n) => *n += 1,
            None => {
                self.stats.messages_per_topic.insert(topic.to_string(), 1);
            }
        }
        self.stats.messages += 1;
        if self.chunk_bytes >= self.opts.chunk_size_bytes {
            self.flush()?;
        } else {
            self.flush_if_due()?;
        }
        Ok(())
    }

    /// Encodes and writes a wrenchflow message (its schema name from [`MessageName`]).
    pub fn write_message<M: prost::Message + MessageName>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        message: &M,
    ) -> Result<(), RecordingError> {
        let mut buf = std::mem::take(&mut self.encode_buf);
        buf.clear();
        // Encoding into a Vec cannot run out of space.
        let _ = message.encode(&mut buf);
        let r = self.write(topic, M::NAME, log_time_ns, publish_time_ns, &buf);
        self.encode_buf = buf;
        r
    }

    /// Closes the open chunk if it is older than `flush_interval`. Call it from a timer
    /// when messages may stop arriving, so the last ones still reach the disk.
    pub fn flush_if_due(&mut self) -> Result<bool, RecordingError> {
        match self.chunk_opened {
            Some(opened) if opened.elapsed() >= self.opts.flush_interval => {
                self.flush()?;
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// Closes the open chunk (if any) and hands the file's bytes to the OS.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        if self.chunk_opened.is_some() || self.chunk_bytes > 0 {
            self.stats.chunks += 1;
        }
        self.flush_writer()?;
        self.chunk_opened = None;
        self.chunk_bytes = 0;
        Ok(())
    }

    fn flush_writer(&mut self) -> Result<(), RecordingError> {
        let path = &self.path;
        let writer = self.writer.as_mut().ok_or_else(|| RecordingError::Finished { path: path.clone() })?;
        writer.flush().map_err(|source| RecordingError::Mcap { path: path.clone(), source })
    }

    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    /// Writes the last chunk, the summary (indexes, statistics) and the footer.
    pub fn finish(mut self) -> Result<RecorderStats, RecordingError> {
        self.finish_inner()?;
        Ok(std::mem::take(&mut self.stats))
    }

    fn finish_inner(&mut self) -> Result<(), RecordingError> {
        let Some(mut writer) = self.writer.take() else { return Ok(()) };
        if self.chunk_opened.is_some() {
            self.stats.chunks += 1;
        }
        let path = &self.path;
        writer.finish().map_err(|source| RecordingError::Mcap { path: path.clone(), source })?;
        let mut sink = writer.into_inner();
        sink.flush().map_err(|source| RecordingError::Io { path: path.clone(), source })?;
        // The end of a recording is rare and worth a full sync, whatever the options say.
        sink.file.get_ref().sync_all().map_err(|source| RecordingError::Io { path: path.clone(), source })
    }

    fn channel_for(&mut self, topic: &str, schema_name: &str) -> Result<u16, RecordingError> {
        if let Some(state) = self.channels.get(topic) {
            if state.schema_name != schema_name {
                return Err(RecordingError::Schema(format!(
                    "{}: topic {topic} carries {} and cannot also carry {schema_name}",
                    self.path, state.schema_name
                )));
            }
            return Ok(state.id);
        }
        if !self.known_messages.contains(schema_name) {
            return Err(RecordingError::Schema(format!(
                "{}: {schema_name:?} is not a message of the wrenchflow schema (expected a fully-qualified name like {})",
                self.path,
                msg::JointState::NAME
            )));
        }
        let path = &self.path;
        let writer = self.writer.as_mut().ok_or_else(|| RecordingError::Finished { path: path.clone() })?;
        let schema_id = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let id = writer
                    .add_schema(schema_name, PROTOBUF, msg::FILE_DESCRIPTOR_SET)
                    .map_err(|source| RecordingError::Mcap { path: path.clone(), source })?;
                self.schemas.insert(schema_name.to_string(), id);
                self.chunk_bytes += msg::FILE_DESCRIPTOR_SET.len() as u64;
                id
            }
        };
        let id = writer
            .add_channel(schema_id, topic, PROTOBUF, &BTreeMap::new())
            .map_err(|source| RecordingError::Mcap { path: path.clone(), source })?;
        self.chunk_bytes += topic.len() as u64 + 32;
        self.chunk_opened.get_or_insert_with(Instant::now);
        self.channels.insert(topic.to_string(), ChannelState { id, schema_name: schema_name.to_string(), sequence: 0 });
        Ok(id)
    }
}

impl Drop for Recorder {
    /// A recorder dropped without `finish` (an error path, a panic elsewhere) still
    /// leaves a complete file; errors here can only be ignored.
    fn drop(&mut self) {
        let _ = self.finish_inner();
    }
}

/// Fully-qualified names of every message in the embedded schema.
fn descriptor_message_names() -> HashSet<String> {
    use prost::Message as _;
    let mut names = HashSet::new();
    if let Ok(fds) = prost_types::FileDescriptorSet::decode(msg::FILE_DESCRIPTOR_SET) {
        for file in &fds.file {
            let package = file.package.clone().unwrap_or_default();
            for m in &file.message_type {
                collect_names(&package, m, &mut names);
            }
        }
    }
    names
}

fn collect_names(scope: &str, m: &prost_types::DescriptorProto, out: &mut HashSet<String>) {
    let name = m.name.clone().unwrap_or_default();
    let full = if scope.is_empty() { name } else { format!("{scope}.{name}") };
    for nested in &m.nested_type {
        collect_names(&full, nested, out);
    }
    out.insert(full);
}

// ---------------------------------------------------------------------------------------
// Reading

/// One message read back from a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    pub topic: String,
    /// The channel's schema name (e.g. `wrenchflow.v1.JointState`); empty without schema.
    pub schema_name: String,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub payload: Vec<u8>,
}

/// A channel as the file declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    /// Length of the schema data (the descriptor set for protobuf).
    pub schema_data_len: usize,
}

/// What reading a recording found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadReport {
    /// The file ends with its footer and closing magic (the recorder finished it).
    pub complete: bool,
    /// The data stops before the data-end record: a killed recorder, a copy cut short.
    pub truncated: bool,
    /// Bytes at the end that were not read (a partial record or chunk).
    pub ignored_bytes: u64,
    /// Why reading stopped early, when it did.
    pub stopped_because: Option<String>,
    pub chunks: usize,
    pub messages: usize,
    pub channels: Vec<ChannelInfo>,
}

/// Reads every message of every complete chunk (and any message outside chunks), in file
/// order. A file cut anywhere — the usual end of a recorder killed with `kill -9` — reads
/// without error up to the last complete record; the report says what was left.
pub fn read_messages(path: impl AsRef<Path>) -> Result<(Vec<RecordedMessage>, ReadReport), RecordingError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| RecordingError::Io { path: name.clone(), source })?;
    read_messages_from_slice(&name, &bytes)
}

/// Whether `path` starts with the MCAP magic.
pub fn is_mcap(path: impl AsRef<Path>) -> bool {
    use std::io::Read;
    let mut head = [0u8; 8];
    File::open(path.as_ref()).and_then(|mut f| f.read_exact(&mut head)).is_ok() && head == mcap::MAGIC
}

#[derive(Default)]
struct Decls {
    schemas: HashMap<u16, (String, String, usize)>,
    channels: BTreeMap<u16, ChannelInfo>,
}

/// Largest uncompressed chunk a recording may declare (the recorder closes its chunks at
/// `chunk_size_bytes`, 1 MiB by default).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// As [`read_messages`], from bytes in memory; `name` is used in messages.
pub fn read_messages_from_slice(name: &str, bytes: &[u8]) -> Result<(Vec<RecordedMessage>, ReadReport), RecordingError> {
    if bytes.len() < mcap::MAGIC.len() || &bytes[..mcap::MAGIC.len()] != mcap::MAGIC {
        return Err(RecordingError::NotMcap { path: name.to_string() });
    }
    let mut report = ReadReport::default();
    let mut decls = Decls::default();
    let mut out = Vec::new();
    let mut pos = mcap::MAGIC.len();
    let mut data_end = false;

    // Walk top-level records ourselves: that is what lets a cut-off tail be measured and
    // skipped instead of failing the whole read.
    let stop = |report: &mut ReadReport, pos: usize, why: String| {
        report.ignored_bytes = (bytes.len() - pos) as u64;
        report.stopped_because = Some(why);
    };
    while pos < bytes.len() && !data_end {
        let rest = &bytes[pos..];
        if rest.len() < 9 {
            report.truncated = true;
            stop(&mut report, pos, format!("a record header is cut short at byte {pos}"));
            break;
        }
        let opcode = rest[0];
        let len = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
        if len > (rest.len() - 9) as u64 {
            report.truncated = true;
            stop(
                &mut report,
                pos,
                format!("record 0x{opcode:02x} at byte {pos} is cut short ({len} bytes declared, {} present)", rest.len() - 9),
            );
            break;
        }
        let body = &rest[9..9 + len as usize];
        if !USED_OPCODES.contains(&opcode) {
            pos += 9 + len as usize;
            continue;
        }
        let record = match parse_record(opcode, body) {
            Ok(r) => r,
            Err(e) => {
                report.truncated = true;
                stop(&mut report, pos, format!("record 0x{opcode:02x} at byte {pos} is unreadable: {e}"));
                break;
            }
        };
        match record {
            Record::Chunk { header, data } => {
                // Read the whole chunk before keeping any of it: a chunk counts entirely or
                // not at all.
                let mut batch = Vec::new();
                let mut chunk_decls = Vec::new();
                let result = (|| -> Result<(), String> {
                    // The declared size bounds every record inside (chunk_records): check it first.
                    let declared = header.uncompressed_size;
                    if header.compression.is_empty() && declared != data.len() as u64 {
                        return Err(format!("uncompressed, it declares {declared} bytes and holds {}", data.len()));
                    }
                    if declared > MAX_CHUNK_BYTES {
                        return Err(format!("it declares {declared} bytes uncompressed, at most {MAX_CHUNK_BYTES}"));
                    }
                    for r in chunk_records(&rest[..9 + len as usize], declared)? {
                        match r {
                            Record::Message { header, data } => batch.push((header, data.into_owned())),
                            r @ (Record::Schema { .. } | Record::Channel(_)) => chunk_decls.push(r),
                            _ => {}
                        }
                    }
                    Ok(())
                })();
                if let Err(e) = result {
                    report.truncated = true;
                    stop(&mut report, pos, format!("chunk at byte {pos} is unreadable: {e}"));
                    break;
                }
                for r in chunk_decls {
                    declare(&mut decls, r);
                }
                for (h, data) in batch {
                    out.push(message(name, &decls, h, data)?);
                }
                report.chunks += 1;
            }
            r @ (Record::Schema { .. } | Record::Channel(_)) => declare(&mut decls, r),
            Record::Message { header, data } => out.push(message(name, &decls, header, data.into_owned())?),
            Record::DataEnd(_) => data_end = true,
            _ => {}
        }
        pos += 9 + len as usize;
    }
    if data_end {
        // The data section is whole; the summary and footer only speed up other readers.
        report.complete = mcap::read::footer(bytes).is_ok();
        if !report.complete {
            report.ignored_bytes = (bytes.len() - pos) as u64;
            report.stopped_because = Some("the summary section or footer is cut short".to_string());
        }
    } else if report.stopped_because.is_none() {
        // Stopped exactly at a record boundary: the usual kill -9 after a flush.
        report.truncated = true;
        report.stopped_because = Some("the file ends before its data-end record".to_string());
    }
    report.messages = out.len();
    report.channels = decls.channels.into_values().collect();
    Ok((out, report))
}

/// The records the reader uses: schema, channel, message, chunk, data end. The others carry
/// nothing it needs and are not parsed (a header's or metadata's strings are allocated at
/// their declared length, below).
const USED_OPCODES: [u8; 5] = [0x03, 0x04, 0x05, 0x06, 0x0f];

/// `mcap::parse_record` after checking that every length-prefixed field fits in the body:
/// mcap (through binrw) allocates a string's declared length before reading it, so one
/// flipped byte of a 40-byte record would ask for 4 GiB.
fn parse_record(opcode: u8, body: &[u8]) -> Result<Record<'_>, String> {
    struct Fields<'a> {
        body: &'a [u8],
        at: usize,
    }
    impl Fields<'_> {
        fn skip(&mut self, n: u64, what: &str) -> Result<(), String> {
            let left = (self.body.len() - self.at) as u64;
            if n > left {
                return Err(format!("{what} declares {n} bytes, {left} left in the record"));
            }
            self.at += n as usize;
            Ok(())
        }
        fn int(&mut self, bytes: usize, what: &str) -> Result<u64, String> {
            let start = self.at;
            self.skip(bytes as u64, what)?;
            Ok(self.body[start..self.at].iter().rev().fold(0, |v, &b| (v << 8) | b as u64))
        }
        fn prefixed(&mut self, what: &str) -> Result<(), String> {
            let n = self.int(4, what)?;
            self.skip(n, what)
        }
    }
    let mut f = Fields { body, at: 0 };
    let layout = match opcode {
        // Schema: id, name, encoding, data.
        0x03 => f
            .skip(2, "schema id")
            .and_then(|_| f.prefixed("schema name"))
            .and_then(|_| f.prefixed("schema encoding"))
            .and_then(|_| f.prefixed("schema data")),
        // Channel: id, schema id, topic, message encoding, metadata (a map of strings).
        0x04 => (|| {
            f.skip(4, "channel ids")?;
            f.prefixed("channel topic")?;
            f.prefixed("channel message encoding")?;
            let map = f.int(4, "channel metadata")?;
            let start = f.at;
            f.skip(map, "channel metadata")?;
            let mut m = Fields { body: &body[..f.at], at: start };
            while m.at < m.body.len() {
                m.prefixed("channel metadata key")?;
                m.prefixed("channel metadata value")?;
            }
            Ok(())
        })(),
        // Chunk: start, end, uncompressed size, CRC, compression, records.
        0x06 => f.skip(28, "chunk header").and_then(|_| f.prefixed("chunk compression")).and_then(|_| {
            let n = f.int(8, "chunk records")?;
            f.skip(n, "chunk records")
        }),
        _ => Ok(()),
    };
    layout.and_then(|_| mcap::parse_record(opcode, body).map_err(|e| e.to_string()))
}

/// The records inside one chunk; `chunk` is the whole top-level record (opcode, length,
/// body). mcap's `ChunkReader` sizes its buffer from each inner record's length field
/// unchecked (a flipped byte asks for exabytes): here a record may not be longer than the
/// chunk's declared uncompressed size.
fn chunk_records(chunk: &[u8], uncompressed_size: u64) -> Result<Vec<Record<'static>>, String> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let limit = usize::try_from(uncompressed_size).unwrap_or(usize::MAX);
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(limit);
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = chunk;
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| e.to_string())? {
            LinearReadEvent::ReadRequest(need) => {
                let k = need.min(rest.len());
                reader.insert(k).copy_from_slice(&rest[..k]);
                reader.notify_read(k);
                rest = &rest[k..];
            }
            LinearReadEvent::Record { data, opcode } if USED_OPCODES.contains(&opcode) => {
                out.push(parse_record(opcode, data)?.into_owned())
            }
            LinearReadEvent::Record { .. } => {}
        }
    }
    Ok(out)
}

fn declare(decls: &mut Decls, record: Record<'_>) {
    match record {
        Record::Schema { header, data } => {
            decls.schemas.insert(header.id, (header.name, header.encoding, data.len()));
        }
        Record::Channel(c) => {
            let (schema_name, schema_encoding, schema_data_len) = decls.schemas.get(&c.schema_id).cloned().unwrap_or_default();
            decls.channels.insert(
                c.id,
                ChannelInfo {
                    id: c.id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_name,
                    schema_encoding,
                    schema_data_len,
                },
            );
        }
        _ => {}
    }
}

fn message(name: &str, decls: &Decls, h: mcap::records::MessageHeader, payload: Vec<u8>) -> Result<RecordedMessage, RecordingError> {
    let channel = decls.channels.get(&h.channel_id).ok_or_else(|| {
        RecordingError::Schema(format!(
            "{name}: message (sequence {}, log time {}) on channel {} that the file never declares",
            h.sequence, h.log_time, h.channel_id
        ))
    })?;
    Ok(RecordedMessage {
        topic: channel.topic.clone(),
        schema_name: channel.schema_name.clone(),
        sequence: h.sequence,
        log_time_ns: h.log_time,
        publish_time_ns: h.publish_time,
        payload,
    })
}
