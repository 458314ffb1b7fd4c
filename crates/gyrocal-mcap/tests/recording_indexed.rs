//! The indexed reader: chunk CRCs checked, chunks overlapping in time merged into the order of
//! a linear scan sorted by log time, the worker thread stopped when the iterator is dropped,
//! and files written by other tools read the same through the index as by a linear scan.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use gyrocal_mcap::{Access, MessageFilter, RawMessage, Recording, RecordingError};

/// The tests of this file run one at a time: the drop test counts the reader's worker threads
/// of the whole process, so no other test may have an iterator alive meanwhile.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// One message, all of it: what the readers must agree on.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Msg {
    topic: String,
    log_time: u64,
    publish_time: u64,
    sequence: u32,
    data: Vec<u8>,
}

impl From<&RawMessage> for Msg {
    fn from(m: &RawMessage) -> Self {
        Msg {
            topic: m.topic().to_owned(),
            log_time: m.log_time,
            publish_time: m.publish_time,
            sequence: m.sequence,
            data: m.data.to_vec(),
        }
    }
}

fn read(rec: &Recording, filter: &MessageFilter) -> Vec<Msg> {
    rec.messages(filter)
        .unwrap()
        .map(|m| Msg::from(&m.unwrap()))
        .collect()
}

/// A linear scan's messages (file order) sorted stably by log time: equal times stay in file
/// order, which is the order the indexed read must give.
fn by_log_time(mut v: Vec<Msg>) -> Vec<Msg> {
    v.sort_by_key(|m| m.log_time);
    v
}

/// A copy of `src` whose footer says there is no summary: readers scan it linearly.
fn without_summary(src: &Path, dst: &Path) {
    let mut b = std::fs::read(src).unwrap();
    let n = b.len();
    // Footer body: summary_start u64, summary_offset_start u64, summary_crc u32; then magic.
    b[n - 8 - 20..n - 8].fill(0);
    std::fs::write(dst, b).unwrap();
}

/// The top-level chunk records of an MCAP file: `(record offset, body range)`.
fn chunk_records(bytes: &[u8]) -> Vec<(usize, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if bytes[pos] == 0x06 {
            out.push((pos, pos + 9..pos + 9 + len));
        }
        pos += 9 + len;
    }
    out
}

const COMPRESSIONS: [Option<mcap::Compression>; 3] = [
    Some(mcap::Compression::Zstd),
    Some(mcap::Compression::Lz4),
    None,
];

fn compression_name(c: Option<mcap::Compression>) -> &'static str {
    match c {
        Some(mcap::Compression::Zstd) => "zstd",
        Some(mcap::Compression::Lz4) => "lz4",
        _ => "none",
    }
}

/// Writes `chunks` with the `mcap` crate, one chunk each (`(topic, log time)` per message, in
/// file order), with message indexes and a summary; payloads name the message.
fn write_chunks(path: &Path, compression: Option<mcap::Compression>, chunks: &[&[(&str, u64)]]) {
    let file = std::fs::File::create(path).unwrap();
    let mut w = mcap::WriteOptions::new()
        .profile("")
        .compression(compression)
        .chunk_size(None)
        .create(BufWriter::new(file))
        .unwrap();
    let mut ids: BTreeMap<&str, u16> = BTreeMap::new();
    let mut sequence = 0u32;
    for chunk in chunks {
        for &(topic, t) in *chunk {
            let id = match ids.get(topic) {
                Some(&id) => id,
                None => {
                    let id = w.add_channel(0, topic, "raw", &BTreeMap::new()).unwrap();
                    ids.insert(topic, id);
                    id
                }
            };
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence,
                log_time: t,
                publish_time: t + 7,
            };
            let data = format!("{topic} #{sequence} at {t}").repeat(1 + sequence as usize % 5);
            w.write_to_known_channel(&header, data.as_bytes()).unwrap();
            sequence += 1;
        }
        w.flush().unwrap();
    }
    w.finish().unwrap();
}

/// Image-sized messages in many chunks: 48 messages of 64 KiB, three to a chunk, zstd.
fn write_many_chunks(path: &Path) {
    write_many_chunks_with(path, Some(mcap::Compression::Zstd));
}

/// Message `i` of [`write_many_chunks`].
fn many_chunks_message(i: u64) -> Vec<u8> {
    (0..64u32 << 10)
        .map(|k| (k.wrapping_mul(2654435761) >> 13) as u8 ^ i as u8)
        .collect()
}

fn write_many_chunks_with(path: &Path, compression: Option<mcap::Compression>) {
    let file = std::fs::File::create(path).unwrap();
    let mut w = mcap::WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(150 << 10))
        .create(BufWriter::new(file))
        .unwrap();
    let id = w
        .add_channel(0, "/cam1/image", "raw", &BTreeMap::new())
        .unwrap();
    for i in 0..48u64 {
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: i as u32,
            log_time: 1000 + i,
            publish_time: 1000 + i,
        };
        w.write_to_known_channel(&header, &many_chunks_message(i))
            .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn an_indexed_read_of_a_chunk_with_a_wrong_crc_fails_naming_the_chunk() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let chunks: [&[(&str, u64)]; 4] = [
        &[("/gyro/imu", 10), ("/cam1/image", 11), ("/gyro/imu", 12)],
        &[("/gyro/imu", 20), ("/cam1/image", 21), ("/gyro/imu", 22)],
        &[("/gyro/imu", 30), ("/cam1/image", 31), ("/gyro/imu", 32)],
        &[("/gyro/imu", 40), ("/cam1/image", 41)],
    ];
    for compression in COMPRESSIONS {
        let name = compression_name(compression);
        let path = dir.path().join(format!("ok-{name}.mcap"));
        write_chunks(&path, compression, &chunks);
        let intact = read(&Recording::open(&path).unwrap(), &MessageFilter::all());
        assert_eq!(intact.len(), 11, "{name}");
        let bytes = std::fs::read(&path).unwrap();
        let records = chunk_records(&bytes);
        assert_eq!(records.len(), 4, "{name}");
        let (offset, body) = records[2].clone();
        // Chunk body: start time, end time, uncompressed size (u64 each), uncompressed CRC.
        let crc_at = body.start + 24;
        let saved = u32::from_le_bytes(bytes[crc_at..crc_at + 4].try_into().unwrap());
        assert_ne!(saved, 0, "{name}: the writer sets chunk CRCs");
        // Two kinds of damage: the CRC itself, and (uncompressed: readable as is) a byte of a
        // message's data, which only the CRC can reveal.
        let mut damaged = vec![("crc", {
            let mut b = bytes.clone();
            b[crc_at] ^= 0x5a;
            b
        })];
        if compression.is_none() {
            let mut b = bytes.clone();
            b[body.end - 1] ^= 0x01;
            damaged.push(("data", b));
        }
        for (kind, b) in damaged {
            let bad = dir.path().join(format!("bad-{kind}-{name}.mcap"));
            std::fs::write(&bad, &b).unwrap();
            let rec = Recording::open(&bad).unwrap();
            assert_eq!(rec.access(), &Access::Indexed, "{name} {kind}");
            let mut good = Vec::new();
            let mut errors = Vec::new();
            for m in rec.messages(&MessageFilter::all()).unwrap() {
                match m {
                    Ok(m) => good.push(Msg::from(&m)),
                    Err(e) => errors.push(e),
                }
            }
            // The messages of the two chunks before it, then the error, then nothing.
            assert_eq!(good, intact[..6], "{name} {kind}");
            assert_eq!(errors.len(), 1, "{name} {kind}: {errors:?}");
            let err = &errors[0];
            let RecordingError::Mcap { what, source, .. } = err else {
                panic!("{name} {kind}: {err:?}");
            };
            assert_eq!(what, &format!("chunk at offset {offset}"), "{name} {kind}");
            let mcap::McapError::BadChunkCrc {
                saved: in_file,
                calculated,
            } = source
            else {
                panic!("{name} {kind}: {source}");
            };
            let text = err.to_string();
            for part in [
                bad.display().to_string(),
                format!("chunk at offset {offset}"),
                format!("{in_file:08X}"),
                format!("{calculated:08X}"),
            ] {
                assert!(
                    text.contains(&part),
                    "{name} {kind}: {part:?} not in {text}"
                );
            }
            if kind == "crc" {
                assert_eq!((*in_file, *calculated), (saved ^ 0x5a, saved), "{name}");
            } else {
                assert_eq!(*in_file, saved, "{name}");
            }
            // A read that does not need the damaged chunk is unaffected.
            let early = MessageFilter::all().end(22);
            assert_eq!(read(&rec, &early), intact[..6], "{name} {kind}");
        }
    }
}

#[test]
fn chunks_overlapping_in_time_read_in_the_order_of_a_sorted_linear_scan() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    // In file order. The second chunk starts before the first, the third overlaps both, and
    // both hold messages out of order. Log times tie within and across chunks: at 20 the first
    // chunk's message (read after the second, which ties it, but earlier in the file) comes
    // first, which a reader that loads a chunk only for a strictly later message gets wrong;
    // 40 ties the first and third chunks, 55 the third and the start of the fourth.
    let chunks: [&[(&str, u64)]; 6] = [
        &[("/a", 20), ("/b", 30), ("/a", 40), ("/b", 40), ("/a", 60)],
        &[("/b", 10), ("/a", 25), ("/b", 20), ("/a", 30), ("/b", 70)],
        &[
            ("/a", 55),
            ("/b", 15),
            ("/a", 40),
            ("/b", 35),
            ("/a", 35),
            ("/b", 80),
        ],
        &[("/b", 55), ("/a", 56), ("/b", 57)],
        &[("/a", 90), ("/b", 95)],
        &[("/a", 5), ("/b", 100)],
    ];
    let filters = [
        MessageFilter::all(),
        MessageFilter::all().topic("/a"),
        MessageFilter::all().topic("/b"),
        MessageFilter::all().start(30).end(60),
        MessageFilter::all().topic("/a").start(40),
        MessageFilter::all().end(40),
    ];
    for compression in COMPRESSIONS {
        let name = compression_name(compression);
        let path = dir.path().join(format!("overlap-{name}.mcap"));
        write_chunks(&path, compression, &chunks);
        let flat = dir.path().join(format!("overlap-{name}-linear.mcap"));
        without_summary(&path, &flat);
        let rec = Recording::open(&path).unwrap();
        assert_eq!(rec.access(), &Access::Indexed, "{name}");
        assert_eq!(rec.chunks().len(), chunks.len(), "{name}");
        let lin = Recording::open(&flat).unwrap();
        assert!(matches!(lin.access(), Access::Linear { .. }), "{name}");
        for f in &filters {
            let linear = read(&lin, f);
            assert!(!linear.is_empty(), "{name} {f:?}");
            let indexed = read(&rec, f);
            assert_eq!(indexed, by_log_time(linear), "{name} {f:?}");
            // The chunks read are those the filter selects.
            let mut it = rec.messages(f).unwrap();
            it.by_ref().for_each(|m| drop(m.unwrap()));
            assert_eq!(it.chunks_read(), rec.chunks_for(f).len(), "{name} {f:?}");
        }
    }
}

#[test]
fn messages_the_caller_keeps_keep_their_bytes_while_the_chunks_are_reused() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    for compression in COMPRESSIONS {
        let name = compression_name(compression);
        let path = dir.path().join(format!("many-{name}.mcap"));
        write_many_chunks_with(&path, compression);
        let rec = Recording::open(&path).unwrap();
        assert_eq!(rec.access(), &Access::Indexed, "{name}");
        assert!(
            rec.chunks().len() >= 12,
            "{name}: {} chunks",
            rec.chunks().len()
        );
        // Every third message kept to the end (its chunk's buffer cannot be reused), the
        // others dropped at once (theirs can): the kept bytes must stay those of their
        // message while later chunks are decompressed into the buffers given back.
        let mut kept = Vec::new();
        for (i, m) in rec.messages(&MessageFilter::all()).unwrap().enumerate() {
            let m = m.unwrap();
            assert_eq!(m.data, many_chunks_message(i as u64), "{name} message {i}");
            if i % 3 == 0 {
                kept.push((i, m));
            }
        }
        assert_eq!(kept.len(), 16, "{name}");
        for (i, m) in &kept {
            assert_eq!(
                m.data,
                many_chunks_message(*i as u64),
                "{name} kept message {i}"
            );
        }
    }
}

/// The reader's worker threads alive in this process (Linux: by thread name).
#[cfg(target_os = "linux")]
fn chunk_workers() -> usize {
    std::fs::read_dir("/proc/self/task")
        .unwrap()
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
        .filter(|name| name.trim() == "gyrocal-chunks")
        .count()
}

/// The worker threads running, once `expected` have started and named themselves (a new
/// thread takes its name from its first instructions, so for a moment it has its parent's).
#[cfg(target_os = "linux")]
fn chunk_workers_started(expected: usize) -> usize {
    let deadline = Instant::now() + Duration::from_secs(2);
    while chunk_workers() < expected && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    chunk_workers()
}

/// The workers a read of `chunks` chunks starts: one per core, at most 8, at most one per chunk.
#[cfg(target_os = "linux")]
fn workers_for(chunks: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    cores.clamp(1, 8).min(chunks)
}

/// The worker threads left once those that were joined are gone. A joined thread's entry in
/// /proc goes a moment after the join returns (the kernel wakes the joiner before it has
/// removed the thread), hence the short wait; a thread still running stays.
#[cfg(target_os = "linux")]
fn chunk_workers_left() -> usize {
    let deadline = Instant::now() + Duration::from_secs(2);
    while chunk_workers() > 0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    chunk_workers()
}

#[test]
fn dropping_the_iterator_mid_file_stops_its_workers() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("many.mcap");
    write_many_chunks(&path);
    let rec = Recording::open(&path).unwrap();
    assert_eq!(rec.access(), &Access::Indexed);
    assert!(rec.chunks().len() >= 10, "{} chunks", rec.chunks().len());
    let all = read(&rec, &MessageFilter::all());
    assert_eq!(all.len(), 48);
    for take in [0, 1, 4, 20] {
        let t0 = Instant::now();
        let mut it = rec.messages(&MessageFilter::all()).unwrap();
        let first: Vec<Msg> = it
            .by_ref()
            .take(take)
            .map(|m| Msg::from(&m.unwrap()))
            .collect();
        assert_eq!(first, all[..take]);
        #[cfg(target_os = "linux")]
        let expected = workers_for(rec.chunks().len());
        assert_eq!(
            chunk_workers_started(expected),
            expected,
            "after {take} messages"
        );
        drop(it);
        let dropped = t0.elapsed();
        // A hang would never return; the bound is loose for a loaded machine.
        assert!(dropped < Duration::from_secs(20), "{dropped:?}");
        #[cfg(target_os = "linux")]
        assert_eq!(chunk_workers_left(), 0, "after dropping at message {take}");
    }
    // Reading to the end also ends the workers, and a read of one chunk needs none.
    assert_eq!(read(&rec, &MessageFilter::all()).len(), 48);
    #[cfg(target_os = "linux")]
    assert_eq!(chunk_workers_left(), 0);
    let one = MessageFilter::all().end(1000);
    assert_eq!(rec.chunks_for(&one).len(), 1);
    let mut it = rec.messages(&one).unwrap();
    #[cfg(target_os = "linux")]
    assert_eq!(chunk_workers(), 0);
    assert_eq!(it.by_ref().count(), 1);
}

fn reference(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data/ros2-mcap")
        .join(name)
}

#[test]
fn reference_files_read_the_same_through_the_index_as_by_a_linear_scan() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "rosbags_test_bag.mcap",
        "rosbag2_talker_zstd.mcap",
        "rosbag2_cdr_test.mcap",
    ] {
        let path = reference(name);
        let rec = Recording::open(&path).unwrap();
        assert_eq!(rec.access(), &Access::Indexed, "{name}");
        let flat = dir.path().join(name);
        without_summary(&path, &flat);
        let lin = Recording::open(&flat).unwrap();
        assert!(matches!(lin.access(), Access::Linear { .. }), "{name}");
        let linear = read(&lin, &MessageFilter::all());
        assert!(!linear.is_empty(), "{name}");
        assert_eq!(
            read(&rec, &MessageFilter::all()),
            by_log_time(linear.clone()),
            "{name}"
        );
        // Topic by topic, and the first half of the time span.
        let mut topics: Vec<&str> = linear.iter().map(|m| m.topic.as_str()).collect();
        topics.sort_unstable();
        topics.dedup();
        for t in topics {
            let f = MessageFilter::all().topic(t);
            let want: Vec<Msg> = linear.iter().filter(|m| m.topic == t).cloned().collect();
            assert_eq!(read(&rec, &f), by_log_time(want), "{name} {t}");
        }
        let (lo, hi) = (
            linear.iter().map(|m| m.log_time).min().unwrap(),
            linear.iter().map(|m| m.log_time).max().unwrap(),
        );
        let mid = lo + (hi - lo) / 2;
        let f = MessageFilter::all().end(mid);
        let want: Vec<Msg> = linear
            .iter()
            .filter(|m| m.log_time <= mid)
            .cloned()
            .collect();
        assert_eq!(read(&rec, &f), by_log_time(want), "{name} up to {mid}");
    }
}

#[test]
fn an_iterator_moved_to_another_thread_mid_read_goes_on() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("many.mcap");
    write_many_chunks(&path);
    let rec = Recording::open(&path).unwrap();
    let all = read(&rec, &MessageFilter::all());
    let mut it = rec.messages(&MessageFilter::all()).unwrap();
    let head: Vec<Msg> = it
        .by_ref()
        .take(5)
        .map(|m| Msg::from(&m.unwrap()))
        .collect();
    // A viewer or the bindings read in a background thread: the iterator, with its worker,
    // must be `Send`.
    let tail: Vec<Msg> = std::thread::spawn(move || it.map(|m| Msg::from(&m.unwrap())).collect())
        .join()
        .unwrap();
    assert_eq!([head, tail].concat(), all);
}
