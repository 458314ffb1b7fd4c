//! The indexed read: the chunks a filter needs, each read whole, decompressed into a buffer
//! reused from chunk to chunk and checked against its CRC, and their messages merged into
//! log-time order.
//!
//! With more than one chunk to read, worker threads read and decompress the next chunks while
//! the caller takes the messages of the current one: one worker per core (at most
//! [`MAX_WORKERS`], and no more than there are chunks), worker `k` taking chunks `k`, `k + n`,
//! `k + 2n`, ... of the reading order, so that the caller, taking from them in turn, gets the
//! chunks in that order whatever the threads' timing. Decompression, which bounds the reading of
//! image streams, runs on every core. Each worker stays at most one chunk ahead: it hands each
//! chunk over through a rendezvous channel, so it holds one finished chunk while it waits, and
//! memory stays at about one decompressed chunk per worker plus the caller's (more only while
//! chunks overlap in time, as they must then be merged). Dropping the iterator drops the
//! receiving ends, which makes each worker's next hand-over fail; the workers then return and
//! the drop joins them.
//!
//! Messages borrow their bytes from the decompressed chunk (a shared [`Bytes`], no copy): a
//! chunk's buffer goes back to the workers, to be decompressed into again, once its last
//! message has been yielded and the caller has dropped every message of it. Memory is then
//! also bounded by what the caller keeps: the chunks its messages hold.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::thread::JoinHandle;

use bytes::{Bytes, BytesMut};
use mcap::McapError;
use mcap::records::{ChunkIndex, MessageHeader, Record, op};

use super::{ChannelInfo, MessageFilter, RecordingError, Scanned};
use crate::codec::{ChunkDecompressor, check_chunk_crc};

/// What the read keeps of a chunk: channels (all when `None`) and the filter's time range.
#[derive(Debug, Clone)]
pub(super) struct Selection {
    pub channels: Option<BTreeSet<u16>>,
    pub filter: MessageFilter,
}

impl Selection {
    fn keeps(&self, h: &MessageHeader) -> bool {
        self.filter.time_matches(h.log_time)
            && self
                .channels
                .as_ref()
                .is_none_or(|c| c.contains(&h.channel_id))
    }
}

/// One selected message of a decompressed chunk.
#[derive(Debug, Clone)]
struct Entry {
    header: MessageHeader,
    /// Its data within the chunk's records.
    data: Range<usize>,
}

/// A decompressed chunk with the messages the selection keeps, in log-time order (file order
/// for equal times).
#[derive(Debug)]
struct Chunk {
    /// Offset of the chunk record: equal log times across chunks go in file order.
    offset: u64,
    records: Bytes,
    entries: Vec<Entry>,
    /// The next entry to yield.
    next: usize,
}

/// Reads, decompresses, checks and indexes chunks. Owns its file handle, so that it can run on
/// the worker thread.
struct Loader {
    path: Arc<Path>,
    file: File,
    file_len: u64,
    /// Largest compressed or decompressed chunk, and largest record inside one (bytes).
    limit: usize,
    selection: Selection,
    codec: ChunkDecompressor,
    /// The chunk record's fields before its records.
    head: Vec<u8>,
    /// Compressed records, reused from chunk to chunk.
    compressed: Vec<u8>,
}

/// The fields of a chunk record before its records.
struct ChunkHead<'a> {
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: &'a [u8],
    compressed_size: u64,
}

/// Parses a chunk record's opcode, length and header fields; `None` if they do not fit.
fn parse_head(b: &[u8]) -> Option<(u8, u64, ChunkHead<'_>)> {
    let u64_at = |at: usize| Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?));
    let u32_at = |at: usize| Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?));
    let opcode = *b.first()?;
    let record_len = u64_at(1)?;
    // Then: message start time, message end time (u64 each).
    let uncompressed_size = u64_at(25)?;
    let uncompressed_crc = u32_at(33)?;
    let name_len = usize::try_from(u32_at(37)?).ok()?;
    let compression = b.get(41..41usize.checked_add(name_len)?)?;
    let compressed_size = u64_at(41 + name_len)?;
    Some((
        opcode,
        record_len,
        ChunkHead {
            uncompressed_size,
            uncompressed_crc,
            compression,
            compressed_size,
        },
    ))
}

impl Loader {
    fn corrupt(&self, what: String) -> RecordingError {
        RecordingError::Corrupt {
            path: self.path.to_path_buf(),
            what,
        }
    }

    fn mcap(&self, offset: u64, source: McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.to_path_buf(),
            what: format!("chunk at offset {offset}"),
            source,
        }
    }

    fn io(&self, source: std::io::Error) -> RecordingError {
        RecordingError::Io {
            path: self.path.to_path_buf(),
            source,
        }
    }

    /// A size from the index as `usize`, refused beyond the read limit.
    fn within_limit(&self, offset: u64, what: &str, size: u64) -> Result<usize, RecordingError> {
        usize::try_from(size)
            .ok()
            .filter(|&s| s <= self.limit)
            .ok_or_else(|| {
                self.corrupt(format!(
                    "the chunk at offset {offset} {what} {size} bytes, more than the read limit \
                     of {} bytes",
                    self.limit
                ))
            })
    }

    /// Reads the chunk `c` into `records` (a buffer of an earlier chunk, reused), checks it and
    /// lists the messages the selection keeps.
    fn load(&mut self, c: &ChunkIndex, mut records: BytesMut) -> Result<Chunk, RecordingError> {
        let offset = c.chunk_start_offset;
        let data_offset = c
            .compressed_data_offset()
            .map_err(|e| self.mcap(offset, e))?;
        let stored = self.within_limit(offset, "is stored in", c.compressed_size)?;
        let size = self.within_limit(offset, "decompresses to", c.uncompressed_size)?;
        if data_offset
            .checked_add(c.compressed_size)
            .is_none_or(|end| end > self.file_len)
        {
            return Err(self.corrupt(format!(
                "chunk data at offset {data_offset} lies outside the file"
            )));
        }
        // The index gives the chunk's place and sizes; the record itself holds the CRC, and
        // must agree with its index.
        let head_len = usize::try_from(data_offset - offset).map_err(|_| {
            self.corrupt(format!(
                "the index of the chunk at offset {offset} gives a header too long to read"
            ))
        })?;
        self.file
            .seek(SeekFrom::Start(offset))
            .map_err(|e| self.io(e))?;
        self.head.resize(head_len, 0);
        self.file
            .read_exact(&mut self.head)
            .map_err(|e| self.io(e))?;
        let (crc, compression) = {
            let Some((opcode, record_len, h)) = parse_head(&self.head) else {
                return Err(self.corrupt(format!(
                    "the chunk index points to offset {offset}, where there is no chunk record"
                )));
            };
            if opcode != op::CHUNK {
                return Err(self.corrupt(format!(
                    "the chunk index points to offset {offset}, where there is no chunk record \
                     (opcode {opcode:#04x})"
                )));
            }
            let name = c.compression.as_bytes();
            let body_len = (head_len as u64 - 9).checked_add(c.compressed_size);
            if h.compression != name
                || h.compressed_size != c.compressed_size
                || h.uncompressed_size != c.uncompressed_size
                || body_len != Some(record_len)
            {
                return Err(self.corrupt(format!(
                    "the chunk at offset {offset} does not match its index (record: {record_len} \
                     bytes, compression {:?}, {} bytes stored, {} decompressed; index: \
                     compression {:?}, {} bytes stored, {} decompressed)",
                    String::from_utf8_lossy(h.compression),
                    h.compressed_size,
                    h.uncompressed_size,
                    c.compression,
                    c.compressed_size,
                    c.uncompressed_size
                )));
            }
            (h.uncompressed_crc, c.compression.as_str())
        };
        // The records are written over the earlier chunk's: `resize` zero-fills only past the
        // length the buffer had.
        records.resize(size, 0);
        match compression {
            "" => {
                if stored != size {
                    return Err(self.mcap(
                        offset,
                        McapError::DecompressionError(format!(
                            "uncompressed chunk size mismatch: expected {size}, got {stored}"
                        )),
                    ));
                }
                self.file.read_exact(&mut records).map_err(|e| self.io(e))?;
            }
            "zstd" | "lz4" => {
                self.compressed.resize(stored, 0);
                self.file
                    .read_exact(&mut self.compressed)
                    .map_err(|e| self.io(e))?;
                // The chunk's CRC, when it has one, covers what lz4 frames' checksums do.
                self.codec
                    .decompress(compression, &self.compressed, &mut records, crc == 0)
                    .map_err(|e| self.mcap(offset, e))?;
            }
            other => {
                return Err(self.mcap(offset, McapError::UnsupportedCompression(other.into())));
            }
        }
        check_chunk_crc(&records, crc).map_err(|e| self.mcap(offset, e))?;
        let entries = index_messages(&records, &self.selection, self.limit)
            .map_err(|e| self.mcap(offset, e))?;
        Ok(Chunk {
            offset,
            records: records.freeze(),
            entries,
            next: 0,
        })
    }
}

/// Reads, decompresses and checks (CRC) `chunks` on this thread, one after the other, as the
/// readers do; returns the bytes stored, the bytes of records, and the time it took.
pub(super) fn time_chunks(
    path: Arc<Path>,
    file: File,
    file_len: u64,
    limit: usize,
    chunks: &[ChunkIndex],
) -> Result<(u64, u64, std::time::Duration), RecordingError> {
    let mut loader = Loader {
        path,
        file,
        file_len,
        limit,
        // Nothing kept: the cost is the chunk's, not its messages'.
        selection: Selection {
            channels: Some(BTreeSet::new()),
            filter: MessageFilter::all(),
        },
        codec: ChunkDecompressor::default(),
        head: Vec::new(),
        compressed: Vec::new(),
    };
    let (mut stored, mut records) = (0u64, 0u64);
    let mut buf = BytesMut::new();
    let start = std::time::Instant::now();
    for c in chunks {
        let chunk = loader.load(c, buf)?;
        stored += c.compressed_size;
        records += chunk.records.len() as u64;
        buf = reclaim(chunk.records).unwrap_or_default();
    }
    Ok((stored, records, start.elapsed()))
}

/// Channel id (u16), sequence (u32), log time and publish time (u64 each).
const MESSAGE_HEADER_LEN: usize = 22;

/// The header of a message record's body, read directly (this runs for every message of
/// every chunk read, and the general record parser costs several times more); `None` if the
/// body is too short.
fn message_header(body: &[u8]) -> Option<MessageHeader> {
    let head: &[u8; MESSAGE_HEADER_LEN] = body.get(..MESSAGE_HEADER_LEN)?.try_into().ok()?;
    let u64_at = |at: usize| u64::from_le_bytes(head[at..at + 8].try_into().expect("8 bytes"));
    Some(MessageHeader {
        channel_id: u16::from_le_bytes([head[0], head[1]]),
        sequence: u32::from_le_bytes(head[2..6].try_into().expect("4 bytes")),
        log_time: u64_at(6),
        publish_time: u64_at(14),
    })
}

/// The messages of a chunk's records that `selection` keeps, sorted by log time (stably, so
/// equal times stay in file order). Fails on a record that is cut or longer than `limit`.
fn index_messages(
    records: &[u8],
    selection: &Selection,
    limit: usize,
) -> Result<Vec<Entry>, McapError> {
    let mut entries = Vec::new();
    let mut in_order = true;
    let mut latest = 0;
    let mut pos = 0usize;
    while pos < records.len() {
        let rest = &records[pos..];
        let Some((&[opcode], rest)) = rest.split_first_chunk::<1>() else {
            return Err(McapError::UnexpectedEoc);
        };
        let Some((len, rest)) = rest.split_first_chunk::<8>() else {
            return Err(McapError::UnexpectedEoc);
        };
        let len = u64::from_le_bytes(*len);
        let n = usize::try_from(len)
            .ok()
            .filter(|&n| n <= limit)
            .ok_or(McapError::RecordTooLarge { opcode, len })?;
        let Some(body) = rest.get(..n) else {
            return Err(McapError::UnexpectedEoc);
        };
        let start = pos + 9;
        pos = start + n;
        if opcode != op::MESSAGE {
            continue;
        }
        let header = match message_header(body) {
            Some(h) => h,
            // Too short for a header: the mcap crate's parser gives the error.
            None => match mcap::parse_record(op::MESSAGE, body)? {
                Record::Message { header, .. } => header,
                _ => continue,
            },
        };
        if !selection.keeps(&header) {
            continue;
        }
        in_order &= header.log_time >= latest;
        latest = latest.max(header.log_time);
        entries.push(Entry {
            header,
            data: start + MESSAGE_HEADER_LEN..pos,
        });
    }
    if !in_order {
        entries.sort_by_key(|e| e.header.log_time);
    }
    Ok(entries)
}

/// The buffer of `b` back, its bytes as they are (to be written over), if nothing else
/// holds it.
fn reclaim(b: Bytes) -> Result<BytesMut, Bytes> {
    b.try_into_mut()
}

// Own threads, not the rayon pool: ordered chunk delivery, bounded memory; measured faster.
/// The worker thread and its two channels: chunks to the caller, spent buffers back.
struct Worker {
    chunks: Option<Receiver<Result<Chunk, RecordingError>>>,
    spent: Sender<BytesMut>,
    handle: Option<JoinHandle<()>>,
}

impl Worker {
    fn start(mut loader: Loader, plan: Vec<ChunkIndex>) -> std::io::Result<Self> {
        // Rendezvous: a finished chunk waits in the worker until the caller takes it.
        let (send, chunks) = mpsc::sync_channel::<Result<Chunk, RecordingError>>(0);
        let (spent, reuse) = mpsc::channel::<BytesMut>();
        let handle = std::thread::Builder::new()
            .name("gyrocal-chunks".into())
            .spawn(move || work(&mut loader, &plan, &send, &reuse))?;
        Ok(Worker {
            chunks: Some(chunks),
            spent,
            handle: Some(handle),
        })
    }

    fn take(&mut self, path: &Path) -> Result<Chunk, RecordingError> {
        if let Some(Ok(chunk)) = self.chunks.as_ref().map(Receiver::recv) {
            return chunk;
        }
        // The worker sends one result per chunk, or an error, before it returns: it can only
        // have ended early by panicking, and the panic belongs to the caller.
        if let Some(handle) = self.handle.take()
            && let Err(panic) = handle.join()
        {
            std::panic::resume_unwind(panic);
        }
        Err(RecordingError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other("the chunk reader thread ended early"),
        })
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        // Without a receiver the worker's next hand-over fails, and it returns.
        self.chunks = None;
        if let Some(handle) = self.handle.take() {
            // A panic there is not re-raised while dropping.
            let _ = handle.join();
        }
    }
}

/// The worker's loop: every chunk of `plan` in order, until an error or until the caller is
/// gone.
fn work(
    loader: &mut Loader,
    plan: &[ChunkIndex],
    send: &SyncSender<Result<Chunk, RecordingError>>,
    reuse: &Receiver<BytesMut>,
) {
    for c in plan {
        // Keep the largest spent buffer; more than one comes back only after overlapping
        // chunks, and holding the others would only hold memory.
        let mut buf = BytesMut::new();
        while let Ok(b) = reuse.try_recv() {
            if b.capacity() > buf.capacity() {
                buf = b;
            }
        }
        let chunk = loader.load(c, buf);
        let failed = chunk.is_err();
        if send.send(chunk).is_err() || failed {
            return;
        }
    }
}

/// Most worker threads an iterator starts: beyond the cores of a workstation, more only hold
/// memory.
const MAX_WORKERS: usize = 8;

enum Source {
    /// One chunk or none: read on the caller's thread.
    Inline {
        loader: Box<Loader>,
        plan: Vec<ChunkIndex>,
        spare: BytesMut,
    },
    /// Worker `k` reads chunks `k, k + n, ...` of the reading order; `recycled` counts the
    /// buffers given back, which go to the workers in turn.
    Workers {
        workers: Vec<Worker>,
        recycled: usize,
    },
}

/// The messages of the selected chunks, in log-time order.
pub(super) struct IndexedIter {
    path: Arc<Path>,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
    /// Earliest log time and offset of each chunk to read, in reading order.
    starts: Vec<(u64, u64)>,
    /// How many chunks have been taken in.
    taken: usize,
    /// Taken chunks with messages left (more than one only while chunks overlap in time).
    loaded: Vec<Chunk>,
    /// Chunks whose messages have all been yielded, while the caller still holds some of them.
    lent: Vec<Bytes>,
    source: Source,
}

impl IndexedIter {
    /// An iterator over `plan` (the chunks to read) that keeps what `selection` selects.
    /// `limit` bounds chunks and the records inside them.
    pub(super) fn new(
        path: Arc<Path>,
        file: File,
        file_len: u64,
        limit: usize,
        channels: BTreeMap<u16, Arc<ChannelInfo>>,
        selection: Selection,
        mut plan: Vec<ChunkIndex>,
    ) -> Result<Self, RecordingError> {
        // The order of the mcap crate's indexed reader: by earliest log time, then file order.
        plan.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
        let starts = plan
            .iter()
            .map(|c| (c.message_start_time, c.chunk_start_offset))
            .collect();
        let loader = |file| Loader {
            path: path.clone(),
            file,
            file_len,
            limit,
            selection: selection.clone(),
            codec: ChunkDecompressor::default(),
            head: Vec::new(),
            compressed: Vec::new(),
        };
        let io = |source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        };
        let source = if plan.len() < 2 {
            Source::Inline {
                loader: Box::new(loader(file)),
                plan,
                spare: BytesMut::new(),
            }
        } else {
            let cores = std::thread::available_parallelism().map_or(1, usize::from);
            let n = cores.clamp(1, MAX_WORKERS).min(plan.len());
            let mut workers = Vec::with_capacity(n);
            let mut file = Some(file);
            for k in 0..n {
                // Each worker seeks on its own handle: the first is the one given, the others
                // open the same path.
                let f = match file.take() {
                    Some(f) => f,
                    None => File::open(&*path).map_err(io)?,
                };
                let part = plan.iter().skip(k).step_by(n).cloned().collect();
                workers.push(Worker::start(loader(f), part).map_err(io)?);
            }
            Source::Workers {
                workers,
                recycled: 0,
            }
        };
        Ok(IndexedIter {
            path,
            channels,
            starts,
            taken: 0,
            loaded: Vec::new(),
            lent: Vec::new(),
            source,
        })
    }

    /// How many chunks the iterator has taken in (each worker may have read one more).
    pub(super) fn chunks_read(&self) -> usize {
        self.taken
    }

    fn take_chunk(&mut self) -> Result<Chunk, RecordingError> {
        match &mut self.source {
            Source::Inline {
                loader,
                plan,
                spare,
            } => loader.load(&plan[self.taken], std::mem::take(spare)),
            Source::Workers { workers, .. } => {
                let n = workers.len();
                workers[self.taken % n].take(&self.path)
            }
        }
    }

    /// Gives `records` back to the workers once no message holds it any more: now, or at a
    /// later [`Self::sweep`].
    fn release(&mut self, records: Bytes) {
        match reclaim(records) {
            Ok(buf) => self.recycle(buf),
            Err(held) => self.lent.push(held),
        }
    }

    /// Gives back the lent chunks the caller has let go of.
    fn sweep(&mut self) {
        let mut i = 0;
        while i < self.lent.len() {
            if self.lent[i].is_unique() {
                let b = self.lent.swap_remove(i);
                if let Ok(buf) = reclaim(b) {
                    self.recycle(buf);
                }
            } else {
                i += 1;
            }
        }
    }

    fn recycle(&mut self, buf: BytesMut) {
        match &mut self.source {
            Source::Inline { spare, .. } => *spare = buf,
            // A worker is gone once it has sent its last chunk: nothing to recycle then.
            Source::Workers { workers, recycled } => {
                let _ = workers[*recycled % workers.len()].spent.send(buf);
                *recycled += 1;
            }
        }
    }

    /// The next message, or `None` after the last. After an error, yields nothing more.
    pub(super) fn next(&mut self) -> Option<Result<Scanned, RecordingError>> {
        loop {
            // The earliest pending message: log time, then file order.
            let best = self
                .loaded
                .iter()
                .enumerate()
                .min_by_key(|(_, c)| {
                    let e = &c.entries[c.next];
                    (e.header.log_time, c.offset, e.data.start)
                })
                .map(|(i, c)| (i, (c.entries[c.next].header.log_time, c.offset)));
            // The next chunk to read must come in first if it may hold a message that goes
            // before this one: one logged earlier, or at the same time in a chunk earlier in
            // the file. (Chunks after it in reading order start no earlier, and at the same
            // time, further on in the file.)
            let more = self.starts.get(self.taken);
            if more.is_some_and(|&next| best.is_none_or(|(_, here)| next < here)) {
                // Before the next chunk: the buffers the caller has let go of since the last.
                self.sweep();
                match self.take_chunk() {
                    Ok(chunk) => {
                        self.taken += 1;
                        if chunk.entries.is_empty() {
                            self.release(chunk.records);
                        } else {
                            self.loaded.push(chunk);
                        }
                        continue;
                    }
                    Err(e) => {
                        self.taken = self.starts.len();
                        self.loaded.clear();
                        return Some(Err(e));
                    }
                }
            }
            let (i, _) = best?;
            let c = &mut self.loaded[i];
            let e = &c.entries[c.next];
            c.next += 1;
            let header = e.header;
            let data = c.records.slice(e.data.clone());
            if c.next == c.entries.len() {
                let done = self.loaded.swap_remove(i);
                self.release(done.records);
            }
            let Some(channel) = self.channels.get(&header.channel_id) else {
                self.taken = self.starts.len();
                self.loaded.clear();
                return Some(Err(RecordingError::Corrupt {
                    path: self.path.to_path_buf(),
                    what: format!(
                        "a message at log time {} is on channel {}, which the summary does not \
                         list",
                        header.log_time, header.channel_id
                    ),
                }));
            };
            return Some(Ok((channel.clone(), header, data)));
        }
    }
}
