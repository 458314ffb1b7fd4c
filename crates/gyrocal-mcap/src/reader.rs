//! Reading MCAP recordings with bounded memory.
//!
//! [`Recording::open`] reads the header record and the summary section only. With a summary
//! that has chunk indexes, messages are read through the indexes (the `indexed` module): only
//! the chunks whose time range overlaps the requested range and whose message indexes list a
//! requested channel are read, decompressed and checked against their CRC, one (or, for chunks
//! overlapping in time, a few) at a time, the next ones on worker threads (one per core) while
//! the caller takes the messages of the current one. Without a usable summary (none at all, no chunk indexes, a
//! truncated file) the file is scanned linearly, streaming, one record or chunk at a time.
//! Either way memory is bounded by a few of the largest chunks, never by the file.

mod indexed;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::{BufReader, ErrorKind, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use bytes::Bytes;
use mcap::McapError;
use mcap::read::ChannelAccumulator;
use mcap::records::{self, MessageHeader, Record, op};
use mcap::sans_io::{
    LinearReadEvent, LinearReader, LinearReaderOptions, SummaryReadEvent, SummaryReader,
    SummaryReaderOptions,
};

use indexed::{IndexedIter, Selection};

use crate::codec::{ChunkDecompressor, check_chunk_crc};

use crate::decode::{Decodable, classify};
use crate::error::{RecordingError, SchemaError};
use crate::stats::{CompressionSummary, RecordingSummary, TopicAccumulator, TopicSummary};

/// Limits applied while reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadOptions {
    /// Largest record, compressed chunk or decompressed chunk accepted (bytes). Larger ones
    /// are reported as corrupt instead of being allocated.
    pub max_record_bytes: usize,
}

impl Default for ReadOptions {
    /// 1 GiB.
    fn default() -> Self {
        Self {
            max_record_bytes: 1 << 30,
        }
    }
}

/// A channel's schema.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct SchemaInfo {
    /// Schema id in the file.
    pub id: u16,
    /// Schema name (`sensor_msgs/msg/Image`, `foxglove.RawImage`, ...).
    pub name: String,
    /// Schema encoding (`ros2msg`, `protobuf`, `jsonschema`, ...).
    pub encoding: String,
    /// The schema text or descriptor.
    #[serde(skip)]
    pub data: Vec<u8>,
}

/// A channel: a topic with its encodings and schema.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ChannelInfo {
    /// Channel id in the file.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Message encoding (`cdr`, `protobuf`, `json`, ...).
    pub message_encoding: String,
    /// The schema, if the channel has one.
    pub schema: Option<SchemaInfo>,
    /// Channel metadata (rosbag2 puts the QoS profiles here).
    pub metadata: BTreeMap<String, String>,
    #[serde(skip)]
    decodable: OnceLock<Result<Decodable, SchemaError>>,
}

impl ChannelInfo {
    fn from_mcap(c: &mcap::Channel<'_>) -> Self {
        ChannelInfo {
            id: c.id,
            topic: c.topic.clone(),
            message_encoding: c.message_encoding.clone(),
            schema: c.schema.as_ref().map(|s| SchemaInfo {
                id: s.id,
                name: s.name.clone(),
                encoding: s.encoding.clone(),
                data: s.data.to_vec(),
            }),
            metadata: c.metadata.clone(),
            decodable: OnceLock::new(),
        }
    }

    /// Schema name, `""` without a schema.
    pub fn schema_name(&self) -> &str {
        self.schema.as_ref().map_or("", |s| s.name.as_str())
    }

    /// Schema encoding, `""` without a schema.
    pub fn schema_encoding(&self) -> &str {
        self.schema.as_ref().map_or("", |s| s.encoding.as_str())
    }

    /// What this channel decodes to, or why it cannot be decoded (computed once).
    pub fn decodable(&self) -> Result<Decodable, SchemaError> {
        self.decodable.get_or_init(|| classify(self)).clone()
    }
}

/// What reading a sample of a recording's chunks of one compression cost
/// ([`Recording::decompression_sample`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DecompressionSample {
    /// The chunks' compression (`zstd`, `lz4`, `""` for none).
    pub compression: String,
    /// Chunks timed.
    pub chunks: usize,
    /// Chunks of this compression in the file.
    pub of_chunks: usize,
    /// Their stored size (bytes).
    pub stored_bytes: u64,
    /// Their records' size (bytes, decompressed).
    pub records_bytes: u64,
    /// Time to read, decompress and check them on one thread (s).
    pub seconds: f64,
}

impl DecompressionSample {
    /// Records per second on one core (bytes/s).
    pub fn rate(&self) -> f64 {
        self.records_bytes as f64 / self.seconds.max(1e-9)
    }
}

/// One message as stored: its channel, times and undecoded bytes.
#[derive(Debug, Clone)]
pub struct RawMessage {
    /// The recording it came from.
    pub file: Arc<Path>,
    /// Its channel (topic, encodings, schema).
    pub channel: Arc<ChannelInfo>,
    /// Index among the messages of this channel yielded by the iterator (0 for the first).
    pub index: u64,
    /// The writer's sequence number (0 when not set).
    pub sequence: u32,
    /// Recorder clock: when the message was written to the file (ns).
    pub log_time: u64,
    /// When the message was published (ns), as given by the recorder.
    pub publish_time: u64,
    /// The encoded message. An indexed read shares it with the decompressed chunk (no copy);
    /// the chunk's buffer is reused once every message of it has been dropped.
    pub data: Bytes,
}

impl RawMessage {
    /// The topic.
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }
}

/// Which messages to read: topics (all by default) and an inclusive log-time range (ns).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MessageFilter {
    /// Topics to read; `None` for all.
    pub topics: Option<BTreeSet<String>>,
    /// Earliest log time (inclusive).
    pub start: Option<u64>,
    /// Latest log time (inclusive).
    pub end: Option<u64>,
}

impl MessageFilter {
    /// Every message.
    pub fn all() -> Self {
        Self::default()
    }

    /// Adds a topic to read.
    pub fn topic(mut self, topic: impl Into<String>) -> Self {
        self.topics
            .get_or_insert_with(BTreeSet::new)
            .insert(topic.into());
        self
    }

    /// Adds topics to read.
    pub fn topics<I, S>(mut self, topics: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        let set = self.topics.get_or_insert_with(BTreeSet::new);
        set.extend(topics.into_iter().map(Into::into));
        self
    }

    /// Only messages logged at or after `ns`.
    pub fn start(mut self, ns: u64) -> Self {
        self.start = Some(ns);
        self
    }

    /// Only messages logged at or before `ns`.
    pub fn end(mut self, ns: u64) -> Self {
        self.end = Some(ns);
        self
    }

    fn time_matches(&self, t: u64) -> bool {
        self.start.is_none_or(|s| t >= s) && self.end.is_none_or(|e| t <= e)
    }

    fn topic_matches(&self, topic: &str) -> bool {
        self.topics.as_ref().is_none_or(|t| t.contains(topic))
    }
}

/// How the messages of a recording are reached.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum Access {
    /// Through the summary's chunk and message indexes.
    Indexed,
    /// By a linear scan of the data section, for the given reason.
    Linear {
        /// Why the indexes are not used.
        reason: String,
    },
}

/// One chunk as listed in the summary.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ChunkInfo {
    /// Offset of the chunk record in the file.
    pub offset: u64,
    /// Length of the chunk record.
    pub length: u64,
    /// `zstd`, `lz4` or `""` (uncompressed).
    pub compression: String,
    /// Compressed size of the records (bytes).
    pub compressed_size: u64,
    /// Uncompressed size of the records (bytes).
    pub uncompressed_size: u64,
    /// Earliest log time in the chunk (ns).
    pub message_start_time: u64,
    /// Latest log time in the chunk (ns).
    pub message_end_time: u64,
    /// Channels with messages in the chunk (empty when the file has no message indexes).
    pub channel_ids: Vec<u16>,
}

#[derive(Debug)]
struct Index {
    summary: mcap::Summary,
    /// Chunk indexes in file order.
    chunks: Vec<records::ChunkIndex>,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
}

/// An open MCAP recording.
#[derive(Debug)]
pub struct Recording {
    path: Arc<Path>,
    file_len: u64,
    profile: String,
    library: String,
    options: ReadOptions,
    index: Option<Index>,
    access: Access,
    /// Whether the file ends with a footer and the end magic (false for a truncated file).
    footer_ok: bool,
}

const FOOTER_AND_MAGIC: u64 = 1 + 8 + 8 + 8 + 4 + 8;

impl Recording {
    /// Opens a recording with the default [`ReadOptions`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self, RecordingError> {
        Self::open_with(path, ReadOptions::default())
    }

    /// Opens a recording: reads its header record and, if present, its summary section.
    pub fn open_with(path: impl AsRef<Path>, options: ReadOptions) -> Result<Self, RecordingError> {
        let path: Arc<Path> = Arc::from(path.as_ref());
        let io = |source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = File::open(&path).map_err(io)?;
        let file_len = file.metadata().map_err(io)?.len();
        let (profile, library) = read_header(&path, &mut file, file_len)?;
        let footer_ok = footer_present(&mut file, file_len).map_err(io)?;
        let limit = record_limit(file_len, options.max_record_bytes);

        let mut rec = Recording {
            path: path.clone(),
            file_len,
            profile,
            library,
            options,
            index: None,
            access: Access::Indexed,
            footer_ok,
        };
        let linear = |reason: String| Access::Linear { reason };
        if !footer_ok {
            rec.access =
                linear("the file does not end with a footer (truncated recording?)".into());
            return Ok(rec);
        }
        let mut reader = SummaryReader::new_with_options(
            SummaryReaderOptions::default()
                .with_file_size(file_len)
                .with_record_length_limit(limit),
        );
        if let Err(e) = drive_summary(&mut file, &mut reader) {
            rec.access = linear(format!("the summary section cannot be read ({e})"));
            return Ok(rec);
        }
        let Some(summary) = reader.finish() else {
            rec.access = linear("the file has no summary section".into());
            return Ok(rec);
        };
        let empty = summary.stats.as_ref().is_some_and(|s| s.message_count == 0);
        if summary.chunk_indexes.is_empty() && !empty {
            rec.access = linear("the summary has no chunk indexes".into());
            return Ok(rec);
        }
        if let Err(reason) = check_chunk_indexes(&summary, file_len) {
            rec.access = linear(reason);
            return Ok(rec);
        }
        let channels = summary
            .channels
            .iter()
            .map(|(&id, c)| (id, Arc::new(ChannelInfo::from_mcap(c))))
            .collect();
        let mut chunks = summary.chunk_indexes.clone();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        rec.index = Some(Index {
            summary,
            chunks,
            channels,
        });
        Ok(rec)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The header's profile (`ros2`, `""`, ...).
    pub fn profile(&self) -> &str {
        &self.profile
    }

    /// The header's library (the writer).
    pub fn library(&self) -> &str {
        &self.library
    }

    /// Whether messages are read through the indexes or by a linear scan, and why.
    pub fn access(&self) -> &Access {
        &self.access
    }

    /// The chunks listed in the summary, in file order (empty for a linear scan).
    pub fn chunks(&self) -> Vec<ChunkInfo> {
        self.index
            .as_ref()
            .map_or_else(Vec::new, |ix| ix.chunks.iter().map(chunk_info).collect())
    }

    /// The chunks an indexed read with `filter` reads: those overlapping the time range whose
    /// message indexes list a requested channel (or that have no message indexes). Empty for a
    /// linear scan, which reads everything.
    pub fn chunks_for(&self, filter: &MessageFilter) -> Vec<ChunkInfo> {
        self.index.as_ref().map_or_else(Vec::new, |ix| {
            selected_chunks(ix, filter, &wanted_channels(ix, filter))
                .map(chunk_info)
                .collect()
        })
    }

    /// Measures what reading costs, per chunk compression of the file: up to `max_chunks` of
    /// its chunks (spread over the file) read, decompressed and checked on this thread, as
    /// the readers do each chunk. Empty for a file read by a linear scan (no chunk index).
    /// The rates are those of one core with the file in the page cache once read; a second
    /// call measures the cached file.
    pub fn decompression_sample(
        &self,
        max_chunks: usize,
    ) -> Result<Vec<DecompressionSample>, RecordingError> {
        let Some(ix) = &self.index else {
            return Ok(Vec::new());
        };
        let mut by_codec: BTreeMap<&str, Vec<&records::ChunkIndex>> = BTreeMap::new();
        for c in &ix.chunks {
            by_codec.entry(c.compression.as_str()).or_default().push(c);
        }
        let mut out = Vec::new();
        for (codec, chunks) in by_codec {
            let step = chunks.len().div_ceil(max_chunks.max(1)).max(1);
            let sample: Vec<records::ChunkIndex> =
                chunks.iter().step_by(step).map(|c| (*c).clone()).collect();
            let file = File::open(&self.path).map_err(|source| RecordingError::Io {
                path: self.path.to_path_buf(),
                source,
            })?;
            let (stored, records, took) = indexed::time_chunks(
                self.path.clone(),
                file,
                self.file_len,
                self.options.max_record_bytes,
                &sample,
            )?;
            out.push(DecompressionSample {
                compression: codec.to_owned(),
                chunks: sample.len(),
                of_chunks: chunks.len(),
                stored_bytes: stored,
                records_bytes: records,
                seconds: took.as_secs_f64(),
            });
        }
        Ok(out)
    }

    /// The channels listed in the summary (`None` for a linear scan: use [`Self::summary`]).
    pub fn channels(&self) -> Option<Vec<Arc<ChannelInfo>>> {
        self.index
            .as_ref()
            .map(|ix| ix.channels.values().cloned().collect())
    }

    fn err_mcap(&self, what: impl Into<String>, source: McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.to_path_buf(),
            what: what.into(),
            source,
        }
    }

    fn err_corrupt(&self, what: impl Into<String>) -> RecordingError {
        RecordingError::Corrupt {
            path: self.path.to_path_buf(),
            what: what.into(),
        }
    }

    fn limit(&self) -> usize {
        record_limit(self.file_len, self.options.max_record_bytes)
    }

    /// The messages that `filter` selects, without loading the file: in log-time order through
    /// the indexes, in file order for a linear scan. Fails at once for a topic the summary does
    /// not list (a linear scan reports such a topic after the last message).
    pub fn messages(&self, filter: &MessageFilter) -> Result<Messages, RecordingError> {
        if let (Some(start), Some(end)) = (filter.start, filter.end)
            && end < start
        {
            return Err(RecordingError::BadTimeRange {
                path: self.path.to_path_buf(),
                start,
                end,
            });
        }
        let inner = match &self.index {
            Some(ix) => {
                if let Some(topics) = &filter.topics {
                    for t in topics {
                        if !ix.channels.values().any(|c| &c.topic == t) {
                            return Err(RecordingError::UnknownTopic {
                                path: self.path.to_path_buf(),
                                topic: t.clone(),
                                cut_at: None,
                            });
                        }
                    }
                }
                // Refused before anything is read, naming the chunk and the limit.
                for c in self.chunks_for(filter) {
                    for (what, size) in [
                        ("is stored in", c.compressed_size),
                        ("decompresses to", c.uncompressed_size),
                    ] {
                        if size > self.options.max_record_bytes as u64 {
                            return Err(self.err_corrupt(format!(
                                "the chunk at offset {} {what} {size} bytes, more than the read \
                                 limit of {} bytes",
                                c.offset, self.options.max_record_bytes
                            )));
                        }
                    }
                }
                if filter.topics.as_ref().is_some_and(BTreeSet::is_empty) {
                    Inner::Done
                } else {
                    let channels = wanted_channels(ix, filter);
                    let plan = selected_chunks(ix, filter, &channels).cloned().collect();
                    let file = File::open(&self.path).map_err(|source| RecordingError::Io {
                        path: self.path.to_path_buf(),
                        source,
                    })?;
                    // Decompressed chunks may be far larger than the file: the limit on them
                    // is the configured one, not the file's size.
                    Inner::Indexed(Box::new(IndexedIter::new(
                        self.path.clone(),
                        file,
                        self.file_len,
                        self.options.max_record_bytes,
                        ix.channels.clone(),
                        Selection {
                            channels,
                            filter: filter.clone(),
                        },
                        plan,
                    )?))
                }
            }
            None => Inner::Linear(Box::new(Scanner::new(self)?)),
        };
        Ok(Messages {
            path: self.path.clone(),
            filter: filter.clone(),
            inner,
            counts: HashMap::new(),
            done: false,
        })
    }

    /// Per-topic statistics (counts, time span, rates, gaps) and chunk compression. Through the
    /// indexes this reads only the message indexes (and decompresses only chunks that have
    /// none); otherwise it scans the file without copying message data.
    pub fn summary(&self) -> Result<RecordingSummary, RecordingError> {
        let mut acc: BTreeMap<u16, (Arc<ChannelInfo>, TopicAccumulator)> = BTreeMap::new();
        let mut compression: BTreeMap<String, CompressionSummary> = BTreeMap::new();
        let mut notes = Vec::new();
        let has_statistics;
        let (attachments, metadata);
        match &self.index {
            Some(ix) => {
                has_statistics = ix.summary.stats.is_some();
                attachments = ix.summary.attachment_indexes.len() as u64;
                metadata = ix.summary.metadata_indexes.len() as u64;
                for c in ix.channels.values() {
                    acc.insert(c.id, (c.clone(), TopicAccumulator::default()));
                }
                let mut order: Vec<&records::ChunkIndex> = ix.chunks.iter().collect();
                order.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
                let mut file = File::open(&self.path).map_err(|source| RecordingError::Io {
                    path: self.path.to_path_buf(),
                    source,
                })?;
                for c in order {
                    let entry = compression.entry(c.compression.clone()).or_default();
                    entry.add(c.compressed_size, c.uncompressed_size);
                    let times = self.chunk_message_times(&mut file, c)?;
                    for (id, mut ts) in times {
                        let Some((_, a)) = acc.get_mut(&id) else {
                            return Err(self.err_corrupt(format!(
                                "chunk at offset {} has messages on channel {id}, which the \
                                 summary does not list",
                                c.chunk_start_offset
                            )));
                        };
                        ts.sort_unstable();
                        for t in ts {
                            a.push(t);
                        }
                    }
                }
                if let Some(stats) = &ix.summary.stats {
                    let counted: u64 = acc.values().map(|(_, a)| a.count()).sum();
                    if counted != stats.message_count {
                        notes.push(format!(
                            "the Statistics record counts {} messages, the chunk indexes {counted} \
                             (messages outside chunks are not indexed)",
                            stats.message_count
                        ));
                    }
                }
            }
            None => {
                has_statistics = false;
                let mut scan = Scanner::new(self)?;
                while let Some(item) = scan.next_message(&MessageFilter::all(), false) {
                    let (channel, header, _) = item?;
                    acc.entry(channel.id)
                        .or_insert_with(|| (channel.clone(), TopicAccumulator::default()))
                        .1
                        .push(header.log_time);
                }
                for (id, c) in &scan.infos {
                    acc.entry(*id)
                        .or_insert_with(|| (c.clone(), TopicAccumulator::default()));
                }
                compression = std::mem::take(&mut scan.compression);
                attachments = scan.attachments;
                metadata = scan.metadata;
                if let Some(at) = scan.truncated_at {
                    notes.push(format!(
                        "the file is cut: reading stopped at offset {at} of its {} bytes, where a \
                         record is incomplete or missing; the messages before that offset are \
                         listed, any after it are lost",
                        self.file_len
                    ));
                } else if !self.footer_ok {
                    notes.push(
                        "the data section is complete but the summary after it is cut".into(),
                    );
                }
            }
        }
        let mut topics: Vec<TopicSummary> = acc
            .into_values()
            .map(|(c, a)| TopicSummary::new(c, a))
            .collect();
        topics.sort_by(|a, b| (&a.topic, a.channel_id).cmp(&(&b.topic, b.channel_id)));
        Ok(RecordingSummary::new(
            self.path.to_path_buf(),
            self.profile.clone(),
            self.library.clone(),
            self.access.clone(),
            has_statistics,
            attachments,
            metadata,
            topics,
            compression,
            notes,
        ))
    }

    /// Log times per channel of one chunk, from its message indexes (or, without them, from
    /// its decompressed records).
    fn chunk_message_times(
        &self,
        file: &mut File,
        c: &records::ChunkIndex,
    ) -> Result<BTreeMap<u16, Vec<u64>>, RecordingError> {
        let mut out: BTreeMap<u16, Vec<u64>> = BTreeMap::new();
        let limit = self.options.max_record_bytes;
        if !c.message_index_offsets.is_empty() {
            let start = c.chunk_start_offset.saturating_add(c.chunk_length);
            let buf = self.read_range(file, start, c.message_index_length, "message indexes")?;
            let mut pos = 0usize;
            while pos < buf.len() {
                let Some((opcode, body, next)) = split_record(&buf, pos) else {
                    return Err(self.err_corrupt(format!(
                        "message indexes after the chunk at offset {} are truncated",
                        c.chunk_start_offset
                    )));
                };
                pos = next;
                if opcode != op::MESSAGE_INDEX {
                    continue;
                }
                match mcap::parse_record(opcode, body) {
                    Ok(Record::MessageIndex(mi)) => {
                        out.entry(mi.channel_id)
                            .or_default()
                            .extend(mi.records.iter().map(|e| e.log_time));
                    }
                    Ok(_) => {}
                    Err(e) => {
                        return Err(self.err_mcap(
                            format!(
                                "message index after the chunk at offset {}",
                                c.chunk_start_offset
                            ),
                            e,
                        ));
                    }
                }
            }
            return Ok(out);
        }
        let record = self.read_range(file, c.chunk_start_offset, c.chunk_length, "chunk")?;
        let Some((op::CHUNK, body, _)) = split_record(&record, 0) else {
            return Err(self.err_corrupt(format!(
                "the chunk index points to offset {}, where there is no chunk record",
                c.chunk_start_offset
            )));
        };
        let what = || format!("chunk at offset {}", c.chunk_start_offset);
        let (_, records) = chunk_records(body, limit, &mut ChunkDecompressor::default())
            .map_err(|e| self.err_mcap(what(), e))?;
        for record in records {
            let (opcode, data) = record.map_err(|e| self.err_mcap(what(), e))?;
            if opcode != op::MESSAGE {
                continue;
            }
            match mcap::parse_record(op::MESSAGE, &data) {
                Ok(Record::Message { header, .. }) => {
                    out.entry(header.channel_id)
                        .or_default()
                        .push(header.log_time);
                }
                Ok(_) => {}
                Err(e) => return Err(self.err_mcap(what(), e)),
            }
        }
        Ok(out)
    }

    fn read_range(
        &self,
        file: &mut File,
        start: u64,
        len: u64,
        what: &str,
    ) -> Result<Vec<u8>, RecordingError> {
        if start.checked_add(len).is_none_or(|end| end > self.file_len) {
            return Err(self.err_corrupt(format!(
                "{what} at offset {start} ({len} bytes) lies outside the file ({} bytes)",
                self.file_len
            )));
        }
        if len > self.limit() as u64 {
            return Err(self.err_corrupt(format!(
                "{what} at offset {start} is {len} bytes, more than the limit of {}",
                self.limit()
            )));
        }
        let io = |source| RecordingError::Io {
            path: self.path.to_path_buf(),
            source,
        };
        file.seek(SeekFrom::Start(start)).map_err(io)?;
        let mut buf = vec![0u8; len as usize];
        file.read_exact(&mut buf).map_err(io)?;
        Ok(buf)
    }
}

/// The ids of the channels whose topics `filter` asks for (`None`: every channel).
fn wanted_channels(ix: &Index, filter: &MessageFilter) -> Option<BTreeSet<u16>> {
    filter.topics.as_ref().map(|t| {
        ix.channels
            .values()
            .filter(|c| t.contains(&c.topic))
            .map(|c| c.id)
            .collect()
    })
}

/// The chunks an indexed read of `filter` needs, in file order: those overlapping its time
/// range whose message indexes list a wanted channel (or that have no message indexes, which
/// may hold anything).
fn selected_chunks<'a>(
    ix: &'a Index,
    filter: &'a MessageFilter,
    wanted: &'a Option<BTreeSet<u16>>,
) -> impl Iterator<Item = &'a records::ChunkIndex> + 'a {
    ix.chunks
        .iter()
        .filter(|c| {
            filter.start.is_none_or(|s| c.message_end_time >= s)
                && filter.end.is_none_or(|e| c.message_start_time <= e)
        })
        .filter(move |c| match wanted {
            None => true,
            Some(w) => {
                c.message_index_offsets.is_empty()
                    || c.message_index_offsets.keys().any(|id| w.contains(id))
            }
        })
}

fn chunk_info(c: &records::ChunkIndex) -> ChunkInfo {
    ChunkInfo {
        offset: c.chunk_start_offset,
        length: c.chunk_length,
        compression: c.compression.clone(),
        compressed_size: c.compressed_size,
        uncompressed_size: c.uncompressed_size,
        message_start_time: c.message_start_time,
        message_end_time: c.message_end_time,
        channel_ids: c.message_index_offsets.keys().copied().collect(),
    }
}

/// The record limit: the configured one, and no more than the file for records read whole.
fn record_limit(file_len: u64, max: usize) -> usize {
    usize::try_from(file_len).map_or(max, |l| l.max(1 << 20).min(max))
}

/// `(opcode, body, next offset)` of the record at `pos` of `buf`, or `None` if it does not fit.
fn split_record(buf: &[u8], pos: usize) -> Option<(u8, &[u8], usize)> {
    let head = buf.get(pos..pos.checked_add(9)?)?;
    let len = usize::try_from(u64::from_le_bytes(head[1..9].try_into().ok()?)).ok()?;
    let end = pos.checked_add(9)?.checked_add(len)?;
    Some((head[0], buf.get(pos + 9..end)?, end))
}

/// The records of one chunk, given the chunk record's body: decompressed once (a stored
/// chunk's copied once out of the caller's buffer), checked against the chunk's CRC when it
/// has one, and then handed out as slices of that one buffer; with the chunk's header. `limit`
/// bounds the decompressed records, which may be much larger than the file.
fn chunk_records(
    body: &[u8],
    limit: usize,
    codec: &mut ChunkDecompressor,
) -> Result<(records::ChunkHeader, ChunkRecords), McapError> {
    let Record::Chunk { header, data } = mcap::parse_record(op::CHUNK, body)? else {
        return Err(McapError::UnexpectedEoc);
    };
    let size = usize::try_from(header.uncompressed_size)
        .ok()
        .filter(|&n| n <= limit)
        .ok_or(McapError::ChunkTooLarge(header.uncompressed_size))?;
    let records = match header.compression.as_str() {
        "" => {
            if data.len() != size {
                return Err(McapError::DecompressionError(format!(
                    "uncompressed chunk size mismatch: expected {size}, got {}",
                    data.len()
                )));
            }
            Bytes::copy_from_slice(&data)
        }
        compression => {
            let mut out = vec![0u8; size];
            // The chunk's CRC, when it has one, covers what lz4 frames' checksums do.
            codec.decompress(compression, &data, &mut out, header.uncompressed_crc == 0)?;
            Bytes::from(out)
        }
    };
    check_chunk_crc(&records, header.uncompressed_crc)?;
    Ok((header, ChunkRecords { records, pos: 0 }))
}

/// A chunk's decompressed records, read one after the other; each record's body is a slice
/// of the chunk's buffer, so a message's bytes are borrowed from it, never copied.
struct ChunkRecords {
    records: Bytes,
    pos: usize,
}

impl Iterator for ChunkRecords {
    type Item = Result<(u8, Bytes), McapError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.pos >= self.records.len() {
            return None;
        }
        let Some((opcode, body, next)) = split_record(&self.records, self.pos) else {
            // A record that runs past the chunk's end: nothing after it can be read.
            self.pos = self.records.len();
            return Some(Err(McapError::UnexpectedEoc));
        };
        let body = self.records.slice_ref(body);
        self.pos = next;
        Some(Ok((opcode, body)))
    }
}

fn read_header(
    path: &Path,
    file: &mut File,
    file_len: u64,
) -> Result<(String, String), RecordingError> {
    let corrupt = |what: String| RecordingError::Corrupt {
        path: path.to_path_buf(),
        what,
    };
    let io = |source| RecordingError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut head = [0u8; 17];
    if file_len < 17 {
        return Err(corrupt(format!("not an MCAP file: only {file_len} bytes")));
    }
    file.read_exact(&mut head).map_err(io)?;
    if &head[..8] != mcap::MAGIC {
        return Err(corrupt(
            "not an MCAP file: the magic bytes are missing".into(),
        ));
    }
    if head[8] != op::HEADER {
        return Err(corrupt(format!(
            "the first record has opcode {:#04x}, not a header",
            head[8]
        )));
    }
    let len = u64::from_le_bytes(head[9..17].try_into().expect("8 bytes"));
    if len > (1 << 20) || len > file_len - 17 {
        return Err(corrupt(format!("the header record claims {len} bytes")));
    }
    let mut body = vec![0u8; len as usize];
    file.read_exact(&mut body).map_err(io)?;
    match mcap::parse_record(op::HEADER, &body) {
        Ok(Record::Header(h)) => Ok((h.profile, h.library)),
        Ok(_) => Err(corrupt("unreadable header record".into())),
        Err(source) => Err(RecordingError::Mcap {
            path: path.to_path_buf(),
            what: "header record".into(),
            source,
        }),
    }
}

fn footer_present(file: &mut File, file_len: u64) -> std::io::Result<bool> {
    if file_len < 8 + FOOTER_AND_MAGIC {
        return Ok(false);
    }
    file.seek(SeekFrom::Start(file_len - FOOTER_AND_MAGIC))?;
    let mut tail = [0u8; FOOTER_AND_MAGIC as usize];
    file.read_exact(&mut tail)?;
    Ok(tail[0] == op::FOOTER && &tail[tail.len() - 8..] == mcap::MAGIC)
}

fn drive_summary(file: &mut File, reader: &mut SummaryReader) -> Result<(), McapError> {
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = loop {
                    match file.read(reader.insert(n)) {
                        Ok(k) => break k,
                        Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                        Err(e) => return Err(e.into()),
                    }
                };
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(())
}

/// Checks that every chunk index points inside the file and names channels the summary lists.
fn check_chunk_indexes(summary: &mcap::Summary, file_len: u64) -> Result<(), String> {
    for c in &summary.chunk_indexes {
        let end = c.chunk_start_offset.checked_add(c.chunk_length);
        let index_end = end.and_then(|e| e.checked_add(c.message_index_length));
        if index_end.is_none_or(|e| e > file_len) || c.compressed_data_offset().is_err() {
            return Err(format!(
                "a chunk index points outside the file (chunk at offset {})",
                c.chunk_start_offset
            ));
        }
        if let Some(id) = c
            .message_index_offsets
            .keys()
            .find(|id| !summary.channels.contains_key(id))
        {
            return Err(format!(
                "the summary does not list channel {id}, which has messages"
            ));
        }
    }
    if summary.channels.is_empty() && !summary.chunk_indexes.is_empty() {
        return Err("the summary lists no channels".into());
    }
    Ok(())
}

/// The linear scanner: outer records streamed from the file, each chunk's records through a
/// reader of its own.
struct Scanner {
    path: Arc<Path>,
    source: BufReader<File>,
    outer: LinearReader,
    inner: Option<(u64, ChunkRecords)>,
    /// Decompresses the chunks (one zstd context for the scan).
    codec: ChunkDecompressor,
    accumulator: ChannelAccumulator<'static>,
    /// Ids of the channel records seen.
    channel_ids: BTreeSet<u16>,
    infos: BTreeMap<u16, Arc<ChannelInfo>>,
    /// Limit on decompressed records inside chunks.
    inner_limit: usize,
    footer_ok: bool,
    done: bool,
    /// Offset of the record being read (for errors).
    offset: u64,
    /// Length of the file.
    file_len: u64,
    /// The data end record was read.
    saw_data_end: bool,
    /// For a file without a footer whose data section ends before its data end record: the
    /// offset of the first record that is missing or cut (see [`Messages::truncated_at`]).
    truncated_at: Option<u64>,
    compression: BTreeMap<String, CompressionSummary>,
    attachments: u64,
    metadata: u64,
}

impl std::fmt::Debug for Scanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scanner")
            .field("path", &self.path)
            .field("offset", &self.offset)
            .finish()
    }
}

type Scanned = (Arc<ChannelInfo>, MessageHeader, Bytes);

enum Step {
    /// A message for the caller.
    Message(Scanned),
    /// Nothing to yield yet.
    Continue,
}

impl Scanner {
    fn new(rec: &Recording) -> Result<Self, RecordingError> {
        let file = File::open(&rec.path).map_err(|source| RecordingError::Io {
            path: rec.path.to_path_buf(),
            source,
        })?;
        let limit = rec.limit();
        Ok(Scanner {
            path: rec.path.clone(),
            source: BufReader::with_capacity(1 << 16, file),
            outer: LinearReader::new_with_options(
                LinearReaderOptions::default()
                    // Reading stops at the data end record; a truncated file has none.
                    .with_skip_end_magic(!rec.footer_ok)
                    .with_emit_chunks(true)
                    .with_record_length_limit(limit),
            ),
            inner: None,
            codec: ChunkDecompressor::default(),
            accumulator: ChannelAccumulator::default(),
            channel_ids: BTreeSet::new(),
            infos: BTreeMap::new(),
            inner_limit: rec.options.max_record_bytes,
            footer_ok: rec.footer_ok,
            done: false,
            offset: 8,
            file_len: rec.file_len,
            saw_data_end: false,
            truncated_at: None,
            compression: BTreeMap::new(),
            attachments: 0,
            metadata: 0,
        })
    }

    fn err(&self, what: String, source: McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.to_path_buf(),
            what,
            source,
        }
    }

    /// Handles one schema, channel or message record; returns the message if `filter` wants it.
    fn record(
        &mut self,
        opcode: u8,
        record: &Bytes,
        filter: &MessageFilter,
        copy: bool,
        where_: &str,
    ) -> Result<Step, RecordingError> {
        let parse = |opcode, data| mcap::parse_record(opcode, data);
        let data: &[u8] = record;
        match opcode {
            op::SCHEMA => match parse(opcode, data) {
                Ok(Record::Schema { header, data }) => self
                    .accumulator
                    .add_schema(header, std::borrow::Cow::Owned(data.into_owned()))
                    .map_err(|e| self.err(format!("schema record {where_}"), e))?,
                Ok(_) => {}
                Err(e) => return Err(self.err(format!("schema record {where_}"), e)),
            },
            op::CHANNEL => match parse(opcode, data) {
                Ok(Record::Channel(c)) => {
                    self.channel_ids.insert(c.id);
                    self.accumulator
                        .add_channel(c)
                        .map_err(|e| self.err(format!("channel record {where_}"), e))?;
                }
                Ok(_) => {}
                Err(e) => return Err(self.err(format!("channel record {where_}"), e)),
            },
            op::MESSAGE => match parse(opcode, data) {
                Ok(Record::Message { header, data }) => {
                    let channel = match self.infos.get(&header.channel_id) {
                        Some(c) => c.clone(),
                        None => {
                            let Some(c) = self.accumulator.get(header.channel_id) else {
                                return Err(self.err(
                                    format!("message record {where_}"),
                                    McapError::UnknownChannel(header.sequence, header.channel_id),
                                ));
                            };
                            let info = Arc::new(ChannelInfo::from_mcap(&c));
                            self.infos.insert(header.channel_id, info.clone());
                            info
                        }
                    };
                    if filter.topic_matches(&channel.topic) && filter.time_matches(header.log_time)
                    {
                        let bytes = match data {
                            _ if !copy => Bytes::new(),
                            // The parser borrows the message's bytes from the record.
                            std::borrow::Cow::Borrowed(d) => record.slice_ref(d),
                            std::borrow::Cow::Owned(d) => Bytes::from(d),
                        };
                        return Ok(Step::Message((channel, header, bytes)));
                    }
                }
                Ok(_) => {}
                Err(e) => return Err(self.err(format!("message record {where_}"), e)),
            },
            op::ATTACHMENT => self.attachments += 1,
            op::METADATA => self.metadata += 1,
            _ => {}
        }
        Ok(Step::Continue)
    }

    /// Channels that appear in the file, including those whose messages were all filtered out.
    fn note_channels(&mut self) {
        // Channels defined without messages are known only to the accumulator.
        for &id in &self.channel_ids {
            if self.infos.contains_key(&id) {
                continue;
            }
            if let Some(c) = self.accumulator.get(id) {
                self.infos.insert(id, Arc::new(ChannelInfo::from_mcap(&c)));
            }
        }
    }

    /// The next message that `filter` selects (with its bytes if `copy`), or `None` at the end.
    fn next_message(
        &mut self,
        filter: &MessageFilter,
        copy: bool,
    ) -> Option<Result<Scanned, RecordingError>> {
        loop {
            if self.done {
                return None;
            }
            match self.step(filter, copy) {
                Ok(Step::Message(m)) => return Some(Ok(m)),
                Ok(Step::Continue) => {}
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
    }

    fn step(&mut self, filter: &MessageFilter, copy: bool) -> Result<Step, RecordingError> {
        if let Some((chunk_offset, inner)) = &mut self.inner {
            let chunk_offset = *chunk_offset;
            let what = || format!("chunk at offset {chunk_offset}");
            match inner.next() {
                None => {
                    self.inner = None;
                }
                Some(Err(e)) => return Err(self.err(what(), e)),
                // A slice of the chunk's decompressed records: a message borrows from them.
                Some(Ok((opcode, data))) => {
                    return self.record(opcode, &data, filter, copy, &format!("in {}", what()));
                }
            }
            return Ok(Step::Continue);
        }
        match self.outer.next_event() {
            None => {
                self.finish();
                Ok(Step::Continue)
            }
            Some(Err(McapError::UnexpectedEof)) if !self.footer_ok => {
                // A truncated recording: keep what was complete (Recording::access says so).
                self.finish();
                Ok(Step::Continue)
            }
            // In a cut file, a record longer than what is left of the file is the cut record
            // (its length is beyond the limit only because the limit follows the file's size).
            Some(Err(McapError::RecordTooLarge { len, .. }))
                if !self.footer_ok && len > self.file_len.saturating_sub(self.offset + 9) =>
            {
                self.finish();
                Ok(Step::Continue)
            }
            Some(Err(e)) => Err(self.err(format!("record at offset {}", self.offset), e)),
            Some(Ok(LinearReadEvent::ReadRequest(n))) => {
                let buf = self.outer.insert(n);
                let read = loop {
                    match self.source.read(buf) {
                        Ok(k) => break k,
                        Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                        Err(source) => {
                            return Err(RecordingError::Io {
                                path: self.path.to_path_buf(),
                                source,
                            });
                        }
                    }
                };
                self.outer.notify_read(read);
                Ok(Step::Continue)
            }
            Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                let offset = self.offset;
                self.offset += 9 + data.len() as u64;
                match opcode {
                    op::CHUNK => {
                        let (header, inner) =
                            chunk_records(data, self.inner_limit, &mut self.codec)
                                .map_err(|e| self.err(format!("chunk at offset {offset}"), e))?;
                        self.compression
                            .entry(header.compression)
                            .or_default()
                            .add(header.compressed_size, header.uncompressed_size);
                        self.inner = Some((offset, inner));
                        Ok(Step::Continue)
                    }
                    op::DATA_END => {
                        self.saw_data_end = true;
                        self.finish();
                        Ok(Step::Continue)
                    }
                    _ => {
                        let data = Bytes::copy_from_slice(data);
                        self.record(opcode, &data, filter, copy, &format!("at offset {offset}"))
                    }
                }
            }
        }
    }

    fn finish(&mut self) {
        self.done = true;
        // A cut file ends inside (or right before) a record: everything before `offset` was
        // read whole, nothing after it.
        if !self.footer_ok && !self.saw_data_end {
            self.truncated_at = Some(self.offset);
        }
        self.note_channels();
    }
}

enum Inner {
    Indexed(Box<IndexedIter>),
    Linear(Box<Scanner>),
    Done,
}

impl std::fmt::Debug for Inner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Inner::Indexed(_) => f.write_str("Indexed"),
            Inner::Linear(s) => write!(f, "Linear({s:?})"),
            Inner::Done => f.write_str("Done"),
        }
    }
}

/// Iterator over the messages a [`MessageFilter`] selects. Yields nothing after an error.
#[derive(Debug)]
pub struct Messages {
    path: Arc<Path>,
    filter: MessageFilter,
    inner: Inner,
    counts: HashMap<u16, u64>,
    done: bool,
}

impl Messages {
    /// How many chunks an indexed read has taken in so far (0 for a linear scan, which reads
    /// the whole data section). Each worker thread may have read and decompressed one more.
    pub fn chunks_read(&self) -> usize {
        match &self.inner {
            Inner::Indexed(it) => it.chunks_read(),
            _ => 0,
        }
    }

    fn path(&self) -> PathBuf {
        self.path.to_path_buf()
    }

    /// Where a linear scan of a cut recording stopped: the offset of the first record that is
    /// incomplete (or missing), once the iterator has yielded its last message. Every message
    /// stored before that offset was yielded; the bytes from it to the end of the file (the
    /// file's length) were not usable. `None` for an intact data section and for indexed reads.
    pub fn truncated_at(&self) -> Option<u64> {
        match &self.inner {
            Inner::Linear(scan) => scan.truncated_at,
            _ => None,
        }
    }
}

impl Iterator for Messages {
    type Item = Result<RawMessage, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let item = match &mut self.inner {
            Inner::Done => None,
            Inner::Indexed(it) => it.next(),
            Inner::Linear(scan) => {
                let item = scan.next_message(&self.filter, true);
                if item.is_none() {
                    // Report a requested topic the whole file never defined.
                    if let Some(topics) = &self.filter.topics {
                        let defined: BTreeSet<&str> =
                            scan.infos.values().map(|c| c.topic.as_str()).collect();
                        if let Some(t) = topics.iter().find(|t| !defined.contains(t.as_str())) {
                            // In a cut file the topic may well be in the part that is lost.
                            let cut_at = scan.truncated_at;
                            self.done = true;
                            return Some(Err(RecordingError::UnknownTopic {
                                path: self.path(),
                                topic: t.clone(),
                                cut_at,
                            }));
                        }
                    }
                }
                item
            }
        };
        match item {
            None => {
                self.done = true;
                None
            }
            Some(Err(e)) => {
                self.done = true;
                Some(Err(e))
            }
            Some(Ok((channel, header, data))) => {
                let n = self.counts.entry(channel.id).or_insert(0);
                let index = *n;
                *n += 1;
                Some(Ok(RawMessage {
                    file: self.path.clone(),
                    channel,
                    index,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data,
                }))
            }
        }
    }
}
