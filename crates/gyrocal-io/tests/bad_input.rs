//! The bad-input suite: every kind of damaged or absurd input gyrocal reads, each case a test
//! with the error it must give (naming the file, topic, message, field) or the documented
//! recovery (what is kept, what is left out and how it is counted). Nothing here may panic or
//! give a silently wrong answer. The recordings are written with the crate's own writer and
//! then damaged byte by byte.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use gyrocal_core::association::AssociationError;
use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::calibration::{CalibrationError, CalibrationOptions, Variant, calibrate_tsai};
use gyrocal_core::camera::Camera;
use gyrocal_core::gyro::{
    AttitudeSample, GyroError, GyroFitOptions, GyroModel, GyroSample, calibrate_gyro,
};
use gyrocal_io::files::camera_file::{CameraFile, CameraFileError};
use gyrocal_io::files::points::{PointFileError, parse_points};
use gyrocal_io::files::rig::{Rig, RigError, ScreenId};
use gyrocal_io::gyro::{GyroReadError, fit_gyro, read_attitude, read_gyro};
use gyrocal_io::pipeline::output::POSE_COVARIANCE_TOPIC;
use gyrocal_io::pipeline::{FrameError, FrameRecord, PipelineOptions, process_recording};
use gyrocal_mcap::{
    Access, DecodeError, DecodeLimits, Decoded, Header, Image, ImageError, Imu, MessageFilter,
    PoseWithCovarianceStamped, Quaternion, RawMessage, ReadOptions, Recording, RecordingError,
    RecordingWriter, Ros2Message, SchemaError, Time, Vector3 as RosVector3, WriterOptions, decode,
    decode_grey, raw_image_to_foxglove_json,
};
use gyrocal_sim::{SimOptions, simulate};
use nalgebra::{Matrix3, Vector3};

// ---------------------------------------------------------------------------------------------
// The largest single allocation made on the calling thread: an input that makes a reader
// allocate by what a header claims, rather than by what the file holds, shows here.

struct LargestAllocation;

thread_local! {
    // `const` initialisation and no `Drop`: touching it never allocates.
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    // `try_with`: the slot may already be gone while a thread's other locals are dropped.
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

unsafe impl GlobalAlloc for LargestAllocation {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: LargestAllocation = LargestAllocation;

/// Runs `f` and returns its result with the largest allocation it made on this thread.
fn largest_allocation<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|c| c.set(0));
    let out = f();
    (out, LARGEST.with(Cell::get))
}

// ---------------------------------------------------------------------------------------------
// Recordings to damage.

const MS: u64 = 1_000_000;
/// Log times start here (a recorder's wall clock).
const T0: u64 = 1_700_000_000_000_000_000;

fn header(ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(ns),
        frame_id: frame.into(),
    }
}

fn imu(ns: u64, w: [f64; 3]) -> Imu {
    Imu {
        header: header(ns, "gyro"),
        orientation: Quaternion::default(),
        orientation_covariance: [-1.0, 0., 0., 0., 0., 0., 0., 0., 0.],
        angular_velocity: RosVector3 {
            x: w[0],
            y: w[1],
            z: w[2],
        },
        angular_velocity_covariance: [0.0; 9],
        linear_acceleration: RosVector3 {
            x: 0.0,
            y: 0.0,
            z: 9.81,
        },
        linear_acceleration_covariance: [0.0; 9],
    }
}

fn mono8(ns: u64, k: u8) -> Image {
    let pixels = (0..8u32 * 6).map(|i| (i as u8).wrapping_mul(k)).collect();
    Image::mono8(header(ns, "cam1"), 8, 6, pixels).unwrap()
}

/// One message as written: topic, log time and bytes.
#[derive(Debug, Clone, PartialEq)]
struct Written {
    topic: String,
    log_time: u64,
    data: Vec<u8>,
}

impl From<&RawMessage> for Written {
    fn from(m: &RawMessage) -> Self {
        Written {
            topic: m.topic().to_owned(),
            log_time: m.log_time,
            data: m.data.to_vec(),
        }
    }
}

/// A small recording: IMU samples every 5 ms and an image every 50 ms, in small chunks.
fn write_small(path: &Path, options: WriterOptions, imu_samples: u64) -> Vec<Written> {
    let mut w = RecordingWriter::create(path, options).unwrap();
    let mut out = Vec::new();
    for i in 0..imu_samples {
        let t = T0 + i * 5 * MS;
        let m = imu(t, [0.001 * i as f64, -0.5, 1e-7]);
        w.write_ros2("/gyro/imu", t, t, &m).unwrap();
        out.push(Written {
            topic: "/gyro/imu".into(),
            log_time: t,
            data: m.to_cdr().unwrap(),
        });
        if i % 10 == 0 {
            // 1 ns after the IMU sample: log times identify the messages of a chunk.
            let t = t + 1;
            let img = mono8(t, i as u8);
            w.write_ros2("/cam1/image", t, t, &img).unwrap();
            out.push(Written {
                topic: "/cam1/image".into(),
                log_time: t,
                data: img.to_cdr().unwrap(),
            });
        }
    }
    w.finish().unwrap();
    out
}

fn small_options(chunk_size: u64) -> WriterOptions {
    WriterOptions {
        chunk_size,
        ..Default::default()
    }
}

/// The top-level records of an MCAP file: `(offset, opcode, body range)`.
fn records(bytes: &[u8]) -> Vec<(usize, u8, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, bytes[pos], pos + 9..pos + 9 + len));
        pos += 9 + len;
    }
    out
}

const CHUNK: u8 = 0x06;
const CHUNK_INDEX: u8 = 0x08;
const DATA_END: u8 = 0x0f;

/// Writes raw messages with the `mcap` crate directly, for payloads the gyrocal writer
/// refuses: `(topic, schema name, schema encoding, schema text, message encoding, bytes)`.
#[allow(clippy::type_complexity)]
fn write_raw(path: &Path, messages: &[(&str, &str, &str, &[u8], &str, Vec<u8>)]) {
    let file = std::fs::File::create(path).unwrap();
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(BufWriter::new(file))
        .unwrap();
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    for (k, (topic, schema, schema_enc, text, msg_enc, data)) in messages.iter().enumerate() {
        let id = match channels.get(*topic) {
            Some(&id) => id,
            None => {
                let s = w.add_schema(schema, schema_enc, text).unwrap();
                let id = w.add_channel(s, topic, msg_enc, &BTreeMap::new()).unwrap();
                channels.insert((*topic).to_owned(), id);
                id
            }
        };
        let t = T0 + k as u64 * MS;
        let h = mcap::records::MessageHeader {
            channel_id: id,
            sequence: k as u32,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&h, data).unwrap();
    }
    w.finish().unwrap();
}

/// Every message, or the first error (boxed: the error is large).
fn read_all(rec: &Recording) -> Result<Vec<Written>, Box<RecordingError>> {
    rec.messages(&MessageFilter::all())?
        .map(|m| m.map(|m| Written::from(&m)).map_err(Box::new))
        .collect()
}

/// The first error reading and decoding every message of `path` (as images where the topic
/// carries images).
fn first_read_error(path: &Path) -> RecordingError {
    let rec = match Recording::open(path) {
        Ok(r) => r,
        Err(e) => return e,
    };
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        let m = match m {
            Ok(m) => m,
            Err(e) => return e,
        };
        if let Err(e) = decode(&m) {
            return e;
        }
        if m.topic().contains("image")
            && let Err(e) = decode_grey(&m, &DecodeLimits::default())
        {
            return e;
        }
    }
    panic!("{} reads without an error", path.display());
}

// ---------------------------------------------------------------------------------------------
// Cut recordings.

/// Cuts `bytes` at each of `cuts` and checks the documented recovery: the file opens (unless
/// its header record is cut), reads without an error, yields a prefix of the messages written,
/// exactly those stored in the chunks complete before the cut, and says where it stopped.
fn check_cuts(
    dir: &Path,
    bytes: &[u8],
    written: &[Written],
    chunks: &[(u64, u64, usize)],
    cuts: &[usize],
) {
    let recs = records(bytes);
    let header_end = recs[0].2.end;
    let data_end = recs
        .iter()
        .find(|r| r.1 == DATA_END)
        .map(|r| r.2.end)
        .unwrap();
    let p = dir.join("cut.mcap");
    for &cut in cuts {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let rec = match Recording::open(&p) {
            Ok(r) => r,
            Err(e) => {
                assert!(
                    cut < header_end,
                    "cut at {cut}: the header is whole, yet: {e}"
                );
                assert!(
                    matches!(
                        e,
                        RecordingError::Corrupt { .. } | RecordingError::Mcap { .. }
                    ),
                    "cut at {cut}: {e:?}"
                );
                assert!(e.to_string().contains("cut.mcap"), "{e}");
                continue;
            }
        };
        assert!(cut >= header_end, "cut at {cut} inside the header opened");
        let Access::Linear { reason } = rec.access() else {
            panic!("cut at {cut}: read through an index")
        };
        assert!(reason.contains("truncated"), "{reason}");
        let mut it = rec.messages(&MessageFilter::all()).unwrap();
        let got: Vec<Written> = it
            .by_ref()
            .map(|m| m.unwrap_or_else(|e| panic!("cut at {cut}: {e}")))
            .map(|m| Written::from(&m))
            .collect();
        assert_eq!(
            &written[..got.len()],
            &got[..],
            "cut at {cut}: not a prefix"
        );
        let whole: usize = chunks
            .iter()
            .filter(|(off, len, _)| (off + len) as usize <= cut)
            .map(|c| c.2)
            .sum();
        assert_eq!(
            got.len(),
            whole,
            "cut at {cut}: a complete chunk was not read"
        );
        // The summary scans the file again: every few cuts suffice to check that it agrees.
        let summary = (cut % 5 == 0).then(|| rec.summary().unwrap());
        if let Some(s) = &summary {
            assert_eq!(s.message_count, got.len() as u64);
        }
        if cut < data_end {
            let at = it
                .truncated_at()
                .unwrap_or_else(|| panic!("cut at {cut}: no stop"));
            assert!(at as usize <= cut, "cut at {cut}: stopped at {at}");
            // Nothing complete lies between where it stopped and the cut.
            assert!(
                recs.iter().all(|r| r.0 < at as usize || r.2.end > cut),
                "cut at {cut}: stopped at {at} before a complete record"
            );
            if let Some(s) = &summary {
                let n = s.notes.join("\n");
                assert!(
                    n.contains(&format!("stopped at offset {at} of its {cut} bytes")),
                    "cut at {cut}: {n}"
                );
            }
        } else {
            assert_eq!(it.truncated_at(), None, "cut at {cut}");
            assert_eq!(got.len(), written.len());
            if let Some(s) = &summary {
                assert!(s.notes.join(" ").contains("summary after it is cut"));
            }
        }
    }
}

/// `(offset, length, messages)` of every chunk of an intact recording.
fn chunk_table(path: &Path, written: &[Written]) -> Vec<(u64, u64, usize)> {
    let rec = Recording::open(path).unwrap();
    rec.chunks()
        .iter()
        .map(|c| {
            let n = written
                .iter()
                .filter(|w| (c.message_start_time..=c.message_end_time).contains(&w.log_time))
                .count();
            (c.offset, c.length, n)
        })
        .collect()
}

#[test]
fn a_recording_cut_at_every_byte_reads_its_complete_chunks_and_says_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.mcap");
    let written = write_small(&path, small_options(500), 20);
    let bytes = std::fs::read(&path).unwrap();
    let chunks = chunk_table(&path, &written);
    assert!(chunks.len() >= 4, "{} chunks", chunks.len());
    let cuts: Vec<usize> = (0..bytes.len()).collect();
    check_cuts(dir.path(), &bytes, &written, &chunks, &cuts);
}

#[test]
fn a_larger_recording_cut_at_hundreds_of_offsets() {
    let dir = tempfile::tempdir().unwrap();
    for (name, compression) in [
        ("lz4", Some(gyrocal_mcap::ChunkCompression::Lz4)),
        ("none", None),
    ] {
        let path = dir.path().join(format!("{name}.mcap"));
        let options = WriterOptions {
            compression,
            ..small_options(8 << 10)
        };
        let written = write_small(&path, options, 600);
        let bytes = std::fs::read(&path).unwrap();
        let chunks = chunk_table(&path, &written);
        assert!(chunks.len() >= 8, "{} chunks", chunks.len());
        // Evenly spread cuts, and cuts on both sides of every record boundary.
        let mut cuts: Vec<usize> = (0..300).map(|k| k * bytes.len() / 300).collect();
        for r in records(&bytes) {
            cuts.extend([r.0 - 1, r.0, r.0 + 1, r.0 + 9, r.2.end - 1]);
        }
        cuts.sort_unstable();
        cuts.dedup();
        check_cuts(dir.path(), &bytes, &written, &chunks, &cuts);
    }
}

// ---------------------------------------------------------------------------------------------
// Damaged chunks.

/// Offsets of the chunk records and of the chunk index records.
fn chunk_records(bytes: &[u8]) -> (Vec<std::ops::Range<usize>>, Vec<std::ops::Range<usize>>) {
    let recs = records(bytes);
    let of = |op| {
        recs.iter()
            .filter(|r| r.1 == op)
            .map(|r| r.2.clone())
            .collect()
    };
    (of(CHUNK), of(CHUNK_INDEX))
}

/// Clears the footer's summary CRC (0: not checked), for a summary that was patched.
fn clear_summary_crc(bytes: &mut [u8]) {
    let n = bytes.len();
    bytes[n - 8 - 4..n - 8].fill(0);
}

/// Removes the summary, so that readers scan the file.
fn strip_summary(bytes: &mut [u8]) {
    let n = bytes.len();
    bytes[n - 8 - 20..n - 8].fill(0);
}

#[test]
fn a_chunk_with_a_wrong_crc_is_an_error_naming_the_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ok.mcap");
    let written = write_small(&path, small_options(600), 30);
    let mut bytes = std::fs::read(&path).unwrap();
    let (chunks, _) = chunk_records(&bytes);
    // Chunk body: start time, end time, uncompressed size (u64 each), uncompressed CRC (u32).
    // The third: the first holds the schema and channel, the second messages, which come
    // before the damaged chunk (none of the damaged chunk's: its CRC is checked before any of
    // its records is read).
    let damaged = chunks[2].clone();
    let crc = damaged.start + 24;
    bytes[crc] ^= 0x5a;
    strip_summary(&mut bytes);
    let bad = dir.path().join("crc.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let rec = Recording::open(&bad).unwrap();
    let mut good = Vec::new();
    let mut err = None;
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        match m {
            Ok(m) => good.push(Written::from(&m)),
            Err(e) => err = Some(e),
        }
    }
    let err = err.expect("a wrong CRC is an error");
    let chunk_offset = damaged.start - 9;
    match &err {
        RecordingError::Mcap { what, source, .. } => {
            assert_eq!(what, &format!("chunk at offset {chunk_offset}"));
            assert!(
                matches!(source, mcap::McapError::BadChunkCrc { .. }),
                "{source}"
            );
        }
        other => panic!("{other:?}"),
    }
    let text = err.to_string();
    assert!(text.contains("crc.mcap") && text.contains("CRC"), "{text}");
    // What came before the damaged chunk was read, and is right.
    assert!(!good.is_empty());
    assert_eq!(&written[..good.len()], &good[..]);
    // The summary (a full scan) fails the same way rather than counting wrong.
    let e = rec.summary().unwrap_err();
    assert!(
        e.to_string()
            .contains(&format!("chunk at offset {chunk_offset}")),
        "{e}"
    );
}

#[test]
fn an_unknown_compression_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lz4.mcap");
    let options = WriterOptions {
        compression: Some(gyrocal_mcap::ChunkCompression::Lz4),
        ..small_options(600)
    };
    write_small(&path, options, 30);
    let mut bytes = std::fs::read(&path).unwrap();
    // Every "lz4" string (chunks and chunk indexes) becomes "lz5".
    let needle = b"\x03\x00\x00\x00lz4";
    let mut patched = 0;
    for i in 0..bytes.len() - needle.len() {
        if &bytes[i..i + needle.len()] == needle {
            bytes[i + 6] = b'5';
            patched += 1;
        }
    }
    let (chunks, indexes) = chunk_records(&bytes);
    assert_eq!(patched, chunks.len() + indexes.len());
    clear_summary_crc(&mut bytes);
    let indexed = dir.path().join("lz5.mcap");
    std::fs::write(&indexed, &bytes).unwrap();
    strip_summary(&mut bytes);
    let linear = dir.path().join("lz5-linear.mcap");
    std::fs::write(&linear, &bytes).unwrap();
    assert_eq!(
        Recording::open(&indexed).unwrap().access(),
        &Access::Indexed
    );
    for p in [&indexed, &linear] {
        let e = first_read_error(p);
        let text = e.to_string();
        assert!(
            matches!(
                &e,
                RecordingError::Mcap {
                    source: mcap::McapError::UnsupportedCompression(c),
                    ..
                } if c == "lz5"
            ),
            "{e:?}"
        );
        assert!(
            text.contains("lz5") && text.contains(&p.display().to_string()),
            "{text}"
        );
    }
    // The chunk list names it; the summary, which must decompress the first chunk (it holds
    // the schemas and channels, and so has no message index), fails the same way.
    let rec = Recording::open(&indexed).unwrap();
    assert!(rec.chunks().iter().all(|c| c.compression == "lz5"));
    let e = rec.summary().unwrap_err();
    let first = format!("chunk at offset {}", rec.chunks()[0].offset);
    assert!(
        e.to_string().contains(&first) && e.to_string().contains("`lz5`"),
        "{e}"
    );
}

#[test]
fn a_chunk_that_decompresses_beyond_the_limit_is_refused_before_it_is_allocated() {
    let dir = tempfile::tempdir().unwrap();
    // Blank 1 MiB frames: each 4 MiB chunk compresses to a few hundred bytes.
    let path = dir.path().join("bomb.mcap");
    let mut w = RecordingWriter::create(&path, WriterOptions::default()).unwrap();
    for i in 0..8u64 {
        let t = T0 + i * 10 * MS;
        let img = Image::mono8(header(t, "cam1"), 1024, 1024, vec![0; 1 << 20]).unwrap();
        w.write_ros2("/cam1/image", t, t, &img).unwrap();
    }
    w.finish().unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    assert!(bytes.len() < 1 << 16, "{} bytes", bytes.len());
    let flat = dir.path().join("bomb-linear.mcap");
    let mut flat_bytes = bytes.clone();
    strip_summary(&mut flat_bytes);
    std::fs::write(&flat, &flat_bytes).unwrap();
    let limit = ReadOptions {
        max_record_bytes: 1 << 20,
    };
    // Honest sizes, over the limit.
    for p in [&path, &flat] {
        let rec = Recording::open_with(p, limit).unwrap();
        let (result, largest) = largest_allocation(|| read_all(&rec));
        let e = *result.unwrap_err();
        let text = e.to_string();
        assert!(
            largest < 3 << 20,
            "{}: allocated {largest} bytes",
            p.display()
        );
        match &e {
            RecordingError::Corrupt { what, .. } => {
                assert!(
                    what.contains("decompresses to") && what.contains("limit of 1048576"),
                    "{what}"
                );
            }
            RecordingError::Mcap { what, source, .. } => {
                assert!(what.starts_with("chunk at offset"), "{what}");
                assert!(
                    matches!(
                        source,
                        mcap::McapError::ChunkTooLarge(_) | mcap::McapError::RecordTooLarge { .. }
                    ),
                    "{source}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(text.contains(&p.display().to_string()), "{text}");
    }
    // A header that lies: 1 TiB uncompressed, in the chunk and in its index.
    let (chunks, indexes) = chunk_records(&bytes);
    let huge = (1u64 << 40).to_le_bytes();
    for c in &chunks {
        bytes[c.start + 16..c.start + 24].copy_from_slice(&huge);
    }
    for ix in &indexes {
        // Chunk index: 4 u64, the offsets map (u32 length + entries), message index length
        // (u64), compression (u32 length + text), compressed size, then uncompressed size.
        let map_len = u32::from_le_bytes(bytes[ix.start + 32..ix.start + 36].try_into().unwrap());
        let mut at = ix.start + 36 + map_len as usize + 8;
        let name_len = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        at += 4 + name_len + 8;
        bytes[at..at + 8].copy_from_slice(&huge);
    }
    clear_summary_crc(&mut bytes);
    let liar = dir.path().join("liar.mcap");
    std::fs::write(&liar, &bytes).unwrap();
    assert_eq!(Recording::open(&liar).unwrap().access(), &Access::Indexed);
    strip_summary(&mut bytes);
    let liar_flat = dir.path().join("liar-linear.mcap");
    std::fs::write(&liar_flat, &bytes).unwrap();
    for p in [&liar, &liar_flat] {
        let rec = Recording::open(p).unwrap();
        let (result, largest) = largest_allocation(|| read_all(&rec));
        let e = result.unwrap_err();
        // Read buffers of a megabyte at most, not the terabyte claimed.
        assert!(
            largest < 2 << 20,
            "{}: allocated {largest} bytes",
            p.display()
        );
        let text = e.to_string();
        assert!(
            text.contains("chunk at offset") && text.contains(&p.display().to_string()),
            "{text}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Schemas.

/// `sensor_msgs/msg/Imu` in the style of rosbag2's schema texts (a constant added).
const ROS_IMU_MSG: &str = "# This is a message to hold data from an IMU (Inertial Measurement Unit)
#
# Accelerations should be in m/s^2 (not in g's), and rotational velocity should be in rad/sec
std_msgs/msg/Header header # timestamp in the header is the acquisition time
int8 EXAMPLE_CONSTANT = 3

geometry_msgs/msg/Quaternion orientation
float64[9] orientation_covariance # Row major about x, y, z axes

geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance # Row major about x, y, z axes

geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance # Row major x, y z
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
";

#[test]
fn an_unknown_or_mismatched_schema_is_an_error_naming_the_topic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("schemas.mcap");
    let imu_cdr = imu(T0, [0.1, 0.2, 0.3]).to_cdr().unwrap();
    let def = Imu::DEFINITION.as_bytes();
    write_raw(
        &path,
        &[
            // A type gyrocal does not know.
            (
                "/acme/thing",
                "acme_msgs/msg/Thing",
                "ros2msg",
                b"int32 x\n",
                "cdr",
                vec![0, 1, 0, 0, 1, 0, 0, 0],
            ),
            // A known type in the wrong encodings.
            (
                "/imu/json",
                "sensor_msgs/msg/Imu",
                "ros2msg",
                def,
                "json",
                b"{}".to_vec(),
            ),
            (
                "/imu/jsonschema",
                "sensor_msgs/msg/Imu",
                "jsonschema",
                b"{}",
                "cdr",
                imu_cdr.clone(),
            ),
            // A known type whose definition is another's.
            (
                "/imu/other",
                "sensor_msgs/msg/Imu",
                "ros2msg",
                b"float32 x\nfloat32 y\n",
                "cdr",
                imu_cdr.clone(),
            ),
            // A Foxglove type whose protobuf descriptor is not one.
            (
                "/fox/raw",
                "foxglove.RawImage",
                "protobuf",
                b"not a descriptor",
                "protobuf",
                vec![8, 1],
            ),
            // No schema at all.
            ("/none", "", "", b"", "cdr", imu_cdr.clone()),
            // The standard definition as ROS 2 writes it: comments, a constant, blank lines.
            (
                "/imu/ros",
                "sensor_msgs/msg/Imu",
                "ros2msg",
                ROS_IMU_MSG.as_bytes(),
                "cdr",
                imu_cdr,
            ),
            // ROS 1's spelling, as bag converters write it: the same layout.
            (
                "/cam/ros1",
                "sensor_msgs/msg/Image",
                "ros2msg",
                b"Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
                "cdr",
                image_cdr(8, 6, 8, "mono8", vec![0; 48]),
            ),
        ],
    );
    let rec = Recording::open(&path).unwrap();
    let mut seen = 0;
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        let m = m.unwrap();
        if m.topic() == "/imu/ros" || m.topic() == "/cam/ros1" {
            assert!(
                matches!(decode(&m), Ok(Decoded::Imu(_) | Decoded::Image(_))),
                "{:?}",
                decode(&m)
            );
            continue;
        }
        let e = decode(&m).unwrap_err();
        let RecordingError::Schema { topic, source, .. } = &e else {
            panic!("{}: {e:?}", m.topic())
        };
        assert_eq!(topic, m.topic());
        let text = e.to_string();
        assert!(
            text.contains("schemas.mcap") && text.contains(m.topic()),
            "{text}"
        );
        match m.topic() {
            "/acme/thing" | "/none" => {
                assert!(
                    matches!(source, SchemaError::Unsupported { .. }),
                    "{source}"
                )
            }
            "/imu/json" => assert!(text.contains("\"json\""), "{text}"),
            "/imu/jsonschema" => assert!(text.contains("jsonschema"), "{text}"),
            "/imu/other" => assert!(
                text.contains("`float32 x` where the standard one has `std_msgs/Header header`"),
                "{text}"
            ),
            "/fox/raw" => assert!(matches!(source, SchemaError::Mismatch { .. }), "{source}"),
            t => panic!("{t}"),
        }
        if m.topic() != "/acme/thing" && m.topic() != "/none" {
            assert!(matches!(source, SchemaError::Mismatch { .. }), "{source}");
        }
        seen += 1;
    }
    assert_eq!(seen, 6);
    // The gyro reader says which topic and why.
    let e = read_gyro(&path, "/imu/other", 0, None).unwrap_err();
    assert!(e.to_string().contains("/imu/other"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Images.

/// A `sensor_msgs/msg/Image` as CDR, whatever its fields say.
fn image_cdr(width: u32, height: u32, step: u32, encoding: &str, data: Vec<u8>) -> Vec<u8> {
    Image {
        header: header(T0, "cam1"),
        height,
        width,
        encoding: encoding.into(),
        is_bigendian: false,
        step,
        data: data.into(),
    }
    .to_cdr()
    .unwrap()
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG file of only a header claiming `width x height` grey pixels.
fn png_header_only(width: u32, height: u32) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend(width.to_be_bytes());
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    png.extend(13u32.to_be_bytes());
    png.extend(&ihdr);
    png.extend(crc32(&ihdr).to_be_bytes());
    // One IDAT chunk (an empty zlib stream): the decoder reads the header up to the first.
    let mut idat = b"IDAT".to_vec();
    idat.extend([0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    png.extend(8u32.to_be_bytes());
    png.extend(&idat);
    png.extend(crc32(&idat).to_be_bytes());
    png.extend(0u32.to_be_bytes());
    png.extend(b"IEND");
    png.extend(crc32(b"IEND").to_be_bytes());
    png
}

#[test]
fn image_data_shorter_than_its_header_says_is_an_error_naming_the_message() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("short.mcap");
    let def = Image::DEFINITION.as_bytes();
    let good = image_cdr(8, 6, 8, "mono8", vec![7; 48]);
    let short = image_cdr(8, 6, 8, "mono8", vec![7; 40]);
    let narrow = image_cdr(8, 6, 4, "mono8", vec![7; 48]);
    let mono16_short = image_cdr(8, 6, 16, "mono16", vec![7; 95]);
    // A Foxglove JSON raw image: the reader validates it the same way.
    let mut fox = mono8(T0, 3);
    fox.data.truncate(20);
    let fox_json = serde_json::to_vec(&raw_image_to_foxglove_json(&fox)).unwrap();
    write_raw(
        &path,
        &[
            (
                "/cam1/image",
                "sensor_msgs/msg/Image",
                "ros2msg",
                def,
                "cdr",
                good,
            ),
            (
                "/cam1/image",
                "sensor_msgs/msg/Image",
                "ros2msg",
                def,
                "cdr",
                short,
            ),
            (
                "/cam1/image",
                "sensor_msgs/msg/Image",
                "ros2msg",
                def,
                "cdr",
                narrow,
            ),
            (
                "/cam1/image",
                "sensor_msgs/msg/Image",
                "ros2msg",
                def,
                "cdr",
                mono16_short,
            ),
            (
                "/fox/image",
                "foxglove.RawImage",
                "jsonschema",
                b"{}",
                "json",
                fox_json,
            ),
        ],
    );
    let rec = Recording::open(&path).unwrap();
    let msgs: Vec<RawMessage> = rec
        .messages(&MessageFilter::all())
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert!(decode_grey(&msgs[0], &DecodeLimits::default()).is_ok());
    let expect = [
        (
            1,
            "/cam1/image",
            "image data holds 40 bytes, fewer than step * height = 8 * 6 = 48",
        ),
        (
            2,
            "/cam1/image",
            "image step 4 is smaller than width * bytes per pixel = 8 * 1",
        ),
        (
            3,
            "/cam1/image",
            "image data holds 95 bytes, fewer than step * height = 16 * 6 = 96",
        ),
        (0, "/fox/image", "image data holds 20 bytes"),
    ];
    for (k, m) in msgs[1..].iter().enumerate() {
        let (index, topic, what) = expect[k];
        let e = decode(m).unwrap_err();
        let RecordingError::Message {
            topic: t,
            index: i,
            source,
            ..
        } = &e
        else {
            panic!("{e:?}")
        };
        assert_eq!((t.as_str(), *i), (topic, index));
        assert!(
            matches!(
                source,
                DecodeError::Image(
                    ImageError::DataTooShort { .. } | ImageError::StepTooSmall { .. }
                )
            ),
            "{source:?}"
        );
        let text = e.to_string();
        assert!(
            text.contains(what)
                && text.contains(&format!("topic {topic}, message {index}"))
                && text.contains("short.mcap"),
            "{text}"
        );
    }
}

#[test]
fn absurd_image_dimensions_are_an_error_without_a_large_allocation() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("absurd.mcap");
    let def = Image::DEFINITION.as_bytes();
    let big = 1u32 << 31;
    let compressed = gyrocal_mcap::CompressedImage {
        header: header(T0, "cam1"),
        format: "png".into(),
        data: (png_header_only(big - 1, big - 1)).into(),
    }
    .to_cdr()
    .unwrap();
    let cdef = gyrocal_mcap::CompressedImage::DEFINITION.as_bytes();
    let huge = Image {
        header: header(T0, "cam1"),
        height: big,
        width: big,
        encoding: "mono8".into(),
        is_bigendian: false,
        step: big,
        data: vec![0; 64].into(),
    };
    let fox_json = serde_json::to_vec(&raw_image_to_foxglove_json(&huge)).unwrap();
    write_raw(
        &path,
        &[
            // 2^31 x 2^31 mono8 with 64 bytes of data.
            (
                "/raw",
                "sensor_msgs/msg/Image",
                "ros2msg",
                def,
                "cdr",
                image_cdr(big, big, big, "mono8", vec![0; 64]),
            ),
            // u32::MAX x u32::MAX rgba8: step * height and width * 4 overflow 32 bits.
            (
                "/raw",
                "sensor_msgs/msg/Image",
                "ros2msg",
                def,
                "cdr",
                image_cdr(u32::MAX, u32::MAX, u32::MAX, "rgba8", vec![0; 64]),
            ),
            // A PNG whose header claims (2^31 - 1)^2 pixels.
            (
                "/png",
                "sensor_msgs/msg/CompressedImage",
                "ros2msg",
                cdef,
                "cdr",
                compressed,
            ),
            (
                "/fox",
                "foxglove.RawImage",
                "jsonschema",
                b"{}",
                "json",
                fox_json,
            ),
        ],
    );
    let rec = Recording::open(&path).unwrap();
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        let m = m.unwrap();
        let start = std::time::Instant::now();
        let (result, largest) =
            largest_allocation(|| decode_grey(&m, &DecodeLimits::default()).map_err(Box::new));
        let e = *result.unwrap_err();
        assert!(
            largest < 1 << 20,
            "{}: allocated {largest} bytes",
            m.topic()
        );
        assert!(
            start.elapsed().as_secs() < 5,
            "{}: {:?}",
            m.topic(),
            start.elapsed()
        );
        let RecordingError::Message { source, .. } = &e else {
            panic!("{e:?}")
        };
        let text = e.to_string();
        assert!(
            text.contains(&format!("topic {}, message", m.topic())),
            "{text}"
        );
        match m.topic() {
            "/png" => assert!(
                matches!(
                    source,
                    DecodeError::Image(ImageError::TooLarge {
                        width: 2147483647,
                        max_width: 16384,
                        ..
                    })
                ),
                "{source:?}"
            ),
            _ => assert!(
                matches!(
                    source,
                    DecodeError::Image(
                        ImageError::DataTooShort { .. } | ImageError::StepTooSmall { .. }
                    )
                ),
                "{source:?}"
            ),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The gyro: timestamps, NaN, saturation.

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG / 3600.0;
/// The attitude's epoch (camera clock, ns): sample times are seconds from it.
const EPOCH: i128 = 1_700_000_000_000_000_000;

/// Smooth motion: world-to-body matrix at time `t` (s).
fn attitude(t: f64) -> Matrix3<f64> {
    let w = 2.0 * std::f64::consts::PI;
    let yaw = 30.0 * DEG * (w * 0.31 * t).sin() + 12.0 * DEG * (w * 0.77 * t + 1.0).sin();
    let pitch = 20.0 * DEG * (w * 0.43 * t + 0.5).sin() + 8.0 * DEG * (w * 0.91 * t).sin();
    let roll = 25.0 * DEG * (w * 0.27 * t + 2.0).sin() + 10.0 * DEG * (w * 0.59 * t + 0.3).sin();
    euler_to_matrix(yaw, pitch, roll)
}

/// Body rate from `[w x] = -dB/dt B^T`.
fn rate(t: f64) -> Vector3<f64> {
    let e = 1e-5;
    let d = (attitude(t + e) - attitude(t - e)) / (2.0 * e);
    let m = -d * attitude(t).transpose();
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

fn truth() -> GyroModel {
    // The tactical gyro's scale factors and misalignments, larger biases, nothing else.
    GyroModel {
        k: gyrocal_test_support::gyro::tactical().k,
        bias: Vector3::new(10.0, -20.0, 5.0) * DEG_H,
        ..GyroModel::IDEAL
    }
}

/// Noise-free attitude at 100 Hz for `seconds`.
fn attitude_samples(seconds: f64) -> Vec<AttitudeSample> {
    (0..(seconds * 100.0) as usize)
        .map(|j| {
            let t = j as f64 / 100.0;
            AttitudeSample {
                t_s: t,
                matrix: attitude(t),
                covariance: Matrix3::identity() * 1e-12,
            }
        })
        .collect()
}

/// The gyro's output at 400 Hz from 0.1 s before the attitude to 0.1 s after: `(stamp ns,
/// rate)`.
fn gyro_stream(seconds: f64) -> Vec<(u64, [f64; 3])> {
    let m = truth();
    (0..((seconds + 0.2) * 400.0) as usize)
        .map(|k| {
            let t = -0.1 + k as f64 / 400.0;
            let f = attitude(t) * Vector3::new(0.0, 0.0, 9.80665);
            let w = m.output_at(t, &rate(t), &f);
            let stamp = (EPOCH + (t * 1e9).round() as i128) as u64;
            (stamp, [w.x, w.y, w.z])
        })
        .collect()
}

fn write_imu(path: &Path, samples: &[(u64, [f64; 3])]) {
    let mut w = RecordingWriter::create(path, small_options(16 << 10)).unwrap();
    for (k, (stamp, r)) in samples.iter().enumerate() {
        // Log times increase whatever the stamps do, as a recorder's would.
        let t = T0 + k as u64 * MS;
        w.write_ros2("/gyro/imu", t, t, &imu(*stamp, *r)).unwrap();
    }
    w.finish().unwrap();
}

fn k_error(model: &GyroModel) -> f64 {
    (model.k - truth().k).amax()
}

#[test]
fn imu_timestamps_out_of_order_duplicated_or_with_gaps_are_dropped_counted_and_left_out() {
    let dir = tempfile::tempdir().unwrap();
    let att = attitude_samples(3.0);
    let clean = gyro_stream(3.0);
    let mut damaged = clean.clone();
    // Out of order: sample 300 arrives after 301 (301 is kept, 300 dropped).
    damaged.swap(300, 301);
    // Duplicated: sample 500 twice.
    damaged.insert(501, damaged[500]);
    // A gap of 0.25 s.
    damaged.drain(800..900);
    let path = dir.path().join("imu.mcap");
    write_imu(&path, &damaged);
    let (gyro, stats) = read_gyro(&path, "/gyro/imu", EPOCH, None).unwrap();
    assert_eq!(stats.out_of_order, 2, "{stats:?}");
    assert_eq!(stats.samples, clean.len() - 100 - 1);
    assert_eq!(gyro.len(), stats.samples);
    assert!(gyro.windows(2).all(|w| w[1].t_s > w[0].t_s));
    assert!((stats.median_interval_s - 0.0025).abs() < 1e-9, "{stats:?}");
    let result = fit_gyro(&att, &gyro, stats, &GyroFitOptions::default()).unwrap();
    // The attitude intervals inside the gap have no gyro samples: left out and counted.
    assert!(
        (20..=30).contains(&result.report.intervals_skipped),
        "{} skipped",
        result.report.intervals_skipped
    );
    assert!(
        k_error(&result.fit.model) < 1e-6,
        "{}",
        k_error(&result.fit.model)
    );
}

#[test]
fn attitude_timestamps_out_of_order_or_duplicated_are_an_error_naming_the_message() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, stamps: &[u64]| -> PathBuf {
        let p = dir.path().join(name);
        let mut w = RecordingWriter::create(&p, WriterOptions::default()).unwrap();
        for (k, &s) in stamps.iter().enumerate() {
            let mut cov = [0.0; 36];
            for i in 0..6 {
                cov[7 * i] = 1e-10;
            }
            let msg = PoseWithCovarianceStamped {
                header: header(s, "world"),
                position: RosVector3::default(),
                orientation: Quaternion::default(),
                covariance: cov,
            };
            let t = T0 + k as u64 * MS;
            w.write_ros2(POSE_COVARIANCE_TOPIC, t, t, &msg).unwrap();
        }
        w.finish().unwrap();
        p
    };
    let ok = write("ok.mcap", &[T0, T0 + 10 * MS, T0 + 20 * MS]);
    assert_eq!(read_attitude(&ok).unwrap().0.len(), 3);
    for (name, stamps) in [
        ("backwards.mcap", [T0, T0 + 20 * MS, T0 + 10 * MS]),
        ("duplicate.mcap", [T0, T0 + 10 * MS, T0 + 10 * MS]),
    ] {
        let p = write(name, &stamps);
        let e = read_attitude(&p).unwrap_err();
        match &e {
            GyroReadError::Message { topic, index, .. } => {
                assert_eq!((topic.as_str(), *index), (POSE_COVARIANCE_TOPIC, 2));
            }
            other => panic!("{other:?}"),
        }
        let text = e.to_string();
        assert!(
            text.contains(name) && text.contains("does not come after"),
            "{text}"
        );
    }
    // Given to the fit directly, the sample is named.
    let mut att = attitude_samples(1.0);
    att[40].t_s = att[39].t_s;
    let gyro: Vec<GyroSample> = gyro_stream(1.0)
        .iter()
        .map(|(s, r)| GyroSample {
            t_s: (*s as i128 - EPOCH) as f64 * 1e-9,
            raw: Vector3::from(*r),
            invalid: false,
        })
        .collect();
    let e = calibrate_gyro(&att, &gyro, &GyroFitOptions::default()).unwrap_err();
    assert_eq!(
        e,
        GyroError::BadSample {
            stream: "attitude",
            index: 40,
            reason: "time does not increase"
        }
    );
}

#[test]
fn nan_and_infinite_imu_rates_are_flagged_excluded_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let att = attitude_samples(3.0);
    let mut stream = gyro_stream(3.0);
    stream[200].1[0] = f64::NAN;
    stream[400].1[1] = f64::INFINITY;
    stream[600].1[2] = f64::NEG_INFINITY;
    let path = dir.path().join("nan.mcap");
    write_imu(&path, &stream);
    let (gyro, stats) = read_gyro(&path, "/gyro/imu", EPOCH, None).unwrap();
    assert_eq!((stats.invalid, stats.samples), (3, stream.len()));
    for k in [200, 400, 600] {
        assert!(gyro[k].invalid, "sample {k}");
    }
    let result = fit_gyro(&att, &gyro, stats, &GyroFitOptions::default()).unwrap();
    assert!(result.report.intervals_skipped >= 3);
    assert!(k_error(&result.fit.model) < 1e-6);
    assert!(result.fit.model.to_vector().iter().all(|v| v.is_finite()));
    // Unflagged, the fit refuses the sample by its index.
    let mut raw = gyro.clone();
    raw[200].invalid = false;
    let e = calibrate_gyro(&att, &raw, &GyroFitOptions::default()).unwrap_err();
    assert_eq!(
        e,
        GyroError::BadSample {
            stream: "gyro",
            index: 200,
            reason: "not finite"
        }
    );
}

#[test]
fn an_imu_stamp_with_invalid_nanoseconds_is_an_error_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    // The writer refuses it...
    let mut w =
        RecordingWriter::create(dir.path().join("w.mcap"), WriterOptions::default()).unwrap();
    let mut m = imu(T0, [0.0; 3]);
    m.header.stamp.nanosec = 2_000_000_000;
    let e = w.write_ros2("/gyro/imu", T0, T0, &m).unwrap_err();
    assert!(
        matches!(e, RecordingError::InvalidOutput { .. })
            && e.to_string().contains("header.stamp.nanosec"),
        "{e}"
    );
    // ...and the reader, for a file written by another tool.
    let mut cdr = imu(T0, [0.0; 3]).to_cdr().unwrap();
    cdr[8..12].copy_from_slice(&2_000_000_000u32.to_le_bytes());
    let path = dir.path().join("stamp.mcap");
    let def = Imu::DEFINITION.as_bytes();
    write_raw(
        &path,
        &[(
            "/gyro/imu",
            "sensor_msgs/msg/Imu",
            "ros2msg",
            def,
            "cdr",
            cdr,
        )],
    );
    let e = read_gyro(&path, "/gyro/imu", 0, None).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("stamp.mcap")
            && text.contains("topic /gyro/imu, message 0")
            && text.contains("field header.stamp.nanosec"),
        "{text}"
    );
}

#[test]
fn saturated_gyro_samples_are_flagged_excluded_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let att = attitude_samples(3.0);
    let stream = gyro_stream(3.0);
    let t = |s: &(u64, [f64; 3])| (s.0 as i128 - EPOCH) as f64 * 1e-9;
    // A range under the peak rate of the middle second: its peaks are saturated.
    let peak = stream
        .iter()
        .filter(|s| (1.0..2.0).contains(&t(s)))
        .flat_map(|s| s.1)
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let range = 0.9 * peak;
    let is_saturated = |s: &(u64, [f64; 3])| s.1.iter().any(|v| v.abs() >= range);
    let saturated = stream.iter().filter(|s| is_saturated(s)).count();
    let inside = stream
        .iter()
        .filter(|s| is_saturated(s) && (0.0..3.0).contains(&t(s)))
        .count();
    assert!(
        inside >= 8,
        "{inside} saturated samples inside the attitude's span"
    );
    let path = dir.path().join("sat.mcap");
    write_imu(&path, &stream);
    let (gyro, stats) = read_gyro(&path, "/gyro/imu", EPOCH, Some(range)).unwrap();
    assert_eq!(stats.invalid, saturated, "{stats:?}");
    assert_eq!(gyro.iter().filter(|g| g.invalid).count(), saturated);
    let result = fit_gyro(&att, &gyro, stats, &GyroFitOptions::default()).unwrap();
    // An interval with a saturated sample among its four or five is left out.
    assert!(
        result.report.intervals_skipped >= inside / 5,
        "{} intervals skipped for {inside} saturated samples",
        result.report.intervals_skipped,
    );
    assert_eq!(result.stats.invalid, saturated);
    assert!(
        k_error(&result.fit.model) < 1e-6,
        "{}",
        k_error(&result.fit.model)
    );
    // Without a range nothing is flagged and every interval is used.
    let (all, s) = read_gyro(&path, "/gyro/imu", EPOCH, None).unwrap();
    assert_eq!(s.invalid, 0);
    let r = fit_gyro(&att, &all, s, &GyroFitOptions::default()).unwrap();
    assert!(r.report.intervals_skipped < result.report.intervals_skipped);
}

#[test]
fn non_finite_attitude_inputs_are_refused_with_their_index() {
    let gyro: Vec<GyroSample> = gyro_stream(1.0)
        .iter()
        .map(|(s, r)| GyroSample {
            t_s: (*s as i128 - EPOCH) as f64 * 1e-9,
            raw: Vector3::from(*r),
            invalid: false,
        })
        .collect();
    type Damage = fn(&mut AttitudeSample);
    let cases: [(&str, Damage, &str); 4] = [
        ("time", |a| a.t_s = f64::NAN, "not finite"),
        ("matrix", |a| a.matrix[(1, 2)] = f64::INFINITY, "not finite"),
        (
            "covariance",
            |a| a.covariance[(0, 0)] = f64::NAN,
            "the covariance is not symmetric positive definite",
        ),
        (
            "not a rotation",
            |a| a.matrix *= 2.0,
            "the matrix is not a rotation",
        ),
    ];
    for (what, damage, reason) in cases {
        let mut att = attitude_samples(1.0);
        damage(&mut att[17]);
        let e = calibrate_gyro(&att, &gyro, &GyroFitOptions::default()).unwrap_err();
        assert_eq!(
            e,
            GyroError::BadSample {
                stream: "attitude",
                index: 17,
                reason
            },
            "{what}"
        );
        assert!(e.to_string().contains("attitude sample 17"), "{e}");
    }
    // Through an attitude file: a NaN orientation names the message.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("att.mcap");
    let mut w = RecordingWriter::create(&p, WriterOptions::default()).unwrap();
    for k in 0..3u64 {
        let mut q = Quaternion::default();
        if k == 1 {
            q.w = f64::NAN;
        }
        let msg = PoseWithCovarianceStamped {
            header: header(T0 + k * 10 * MS, "world"),
            position: RosVector3::default(),
            orientation: q,
            covariance: [0.0; 36],
        };
        w.write_ros2(POSE_COVARIANCE_TOPIC, T0 + k * MS, T0 + k * MS, &msg)
            .unwrap();
    }
    w.finish().unwrap();
    let e = read_attitude(&p).unwrap_err();
    assert!(
        matches!(&e, GyroReadError::Message { index: 1, .. }),
        "{e:?}"
    );
    let text = e.to_string();
    assert!(
        text.contains("att.mcap") && text.contains("quaternion"),
        "{text}"
    );
}

// ---------------------------------------------------------------------------------------------
// NaN and infinity in the files a user writes: rig, camera, points.

#[test]
fn nan_or_infinite_rig_numbers_are_an_error_naming_the_field() {
    type Edit = fn(&mut Rig, f64);
    let cases: [(Edit, &str); 6] = [
        (|r, v| r.beams.alpha_rad = v, "beams.alpha_rad"),
        (|r, v| r.screen1.width_mm = v, "screen1.width_mm"),
        (|r, v| r.screen2.centre_mm[1] = v, "screen2.centre_mm"),
        (|r, v| r.cameras[1].sensor.dx = v, "cameras[1].sensor.dx"),
        (
            |r, v| r.cameras[2].gain_e_per_dn = Some(v),
            "cameras[2].gain_e_per_dn",
        ),
        (
            |r, v| r.beams.separation_mm = Some(v),
            "beams.separation_mm",
        ),
    ];
    for (set, field) in cases {
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut rig = Rig::paper();
            set(&mut rig, v);
            // Through the TOML text, as a user would write it (`nan`, `inf`, `-inf`).
            let text = rig.to_toml();
            let e = Rig::parse(&text, Path::new("my-rig.toml"), None).unwrap_err();
            match &e {
                RigError::Invalid { field: f, .. } => assert_eq!(f, field, "{e}"),
                other => panic!("{field} = {v}: {other:?}"),
            }
            assert!(e.to_string().starts_with("rig file my-rig.toml: `"), "{e}");
        }
    }
    // A marker.
    let text = format!(
        "{}\n[[markers]]\nid = 7\nworld_mm = [1.0, nan, 3.0]\n",
        Rig::paper().to_toml()
    );
    let e = Rig::parse(&text, Path::new("my-rig.toml"), None).unwrap_err();
    assert!(
        matches!(&e, RigError::Invalid { field, .. } if field.ends_with(".world_mm")),
        "{e:?}"
    );
    assert!(e.to_string().contains("marker 7"), "{e}");
}

#[test]
fn nan_or_infinite_camera_file_values_are_an_error_naming_the_file() {
    let cam = Rig::paper().cameras[0].model.unwrap();
    let file = CameraFile {
        format: gyrocal_io::files::camera_file::CAMERA_FORMAT.into(),
        camera: cam,
        calibration: None,
    };
    let good = file.to_json();
    assert!(CameraFile::from_json(&good, Path::new("cam1.json")).is_ok());
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    let keys: Vec<String> = v["camera"].as_object().unwrap().keys().cloned().collect();
    assert!(keys.iter().any(|k| k == "f_mm"), "{keys:?}");
    // JSON has no NaN: a writer puts null (serde_json, Python's json with allow_nan off), NaN
    // (Python's default) or an out-of-range number.
    let f_line = good.lines().position(|l| l.contains("\"f_mm\"")).unwrap() + 1;
    let variants = [
        good.replacen(
            &format!("\"f_mm\": {}", v["camera"]["f_mm"]),
            "\"f_mm\": null",
            1,
        ),
        good.replacen(
            &format!("\"f_mm\": {}", v["camera"]["f_mm"]),
            "\"f_mm\": NaN",
            1,
        ),
        good.replacen(
            &format!("\"f_mm\": {}", v["camera"]["f_mm"]),
            "\"f_mm\": 1e999",
            1,
        ),
    ];
    for text in &variants {
        assert_ne!(text, &good);
        let e = CameraFile::from_json(text, Path::new("cam1.json")).unwrap_err();
        assert!(matches!(e, CameraFileError::Parse { .. }), "{e:?}");
        let msg = e.to_string();
        assert!(
            msg.starts_with("camera file cam1.json: ") && msg.contains(&format!("line {f_line}")),
            "{msg}"
        );
    }
    // A finite but impossible value names the field.
    v["camera"]["f_mm"] = serde_json::json!(-5.0);
    let e = CameraFile::from_json(&v.to_string(), Path::new("cam1.json")).unwrap_err();
    assert!(
        e.to_string().contains("cam1.json") && e.to_string().contains('f'),
        "{e}"
    );
    // Through a rig, the camera's index is named too.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("cam1.json"), &variants[0]).unwrap();
    let mut rig = Rig::paper();
    rig.cameras[0].calibration = Some("cam1.json".into());
    let rig_path = dir.path().join("rig.toml");
    std::fs::write(&rig_path, rig.to_toml()).unwrap();
    let e = Rig::read(&rig_path).unwrap_err();
    assert!(
        matches!(&e, RigError::Invalid { field, .. } if field == "cameras[0].calibration"),
        "{e:?}"
    );
    assert!(e.to_string().contains("cam1.json"), "{e}");
}

#[test]
fn nan_or_infinite_calibration_points_are_an_error_naming_the_line_and_column() {
    for (bad, column, name) in [
        ("nan", 1, "xw"),
        ("inf", 3, "zw"),
        ("-inf", 5, "v"),
        ("NaN", 4, "u"),
    ] {
        let mut fields = ["1.0", "2.0", "3.0", "4.0", "5.0"];
        fields[column - 1] = bad;
        let text = format!("0 0 0 1 1\n# a comment\n{}\n", fields.join(" "));
        let e = parse_points(&text, Path::new("pts.dat")).unwrap_err();
        assert!(
            matches!(e, PointFileError::NonFinite { line: 3, .. }),
            "{bad}: {e:?}"
        );
        assert_eq!(
            e.to_string(),
            format!("pts.dat:3: column {column} (`{name}`) is not finite")
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Degenerate calibration data (Willson's points with the Photometrics Star I).

fn willson(name: &str) -> (Vec<[f64; 3]>, Vec<[f64; 2]>) {
    let p = gyrocal_test_support::data("willson-tsai").join(name);
    let pts = gyrocal_io::read_point_file(&p).unwrap();
    (pts.world, pts.image)
}

fn variant(v: Variant) -> CalibrationOptions {
    CalibrationOptions {
        variant: Some(v),
        ..CalibrationOptions::default()
    }
}

#[test]
fn degenerate_calibration_data_is_an_error_naming_the_problem() {
    let sensor = gyrocal_test_support::star_i();
    let (cw, ci) = willson("cc_cd.dat");
    // Coplanar points for the non-coplanar method.
    let e = calibrate_tsai(&cw, &ci, &sensor, &variant(Variant::NonCoplanar)).unwrap_err();
    assert!(matches!(e, CalibrationError::CoplanarPoints { .. }), "{e}");
    // Non-coplanar points for the coplanar method.
    let (nw, ni) = willson("ncc_cd.dat");
    let e = calibrate_tsai(&nw, &ni, &sensor, &variant(Variant::Coplanar)).unwrap_err();
    assert!(matches!(e, CalibrationError::NotCoplanar { .. }), "{e}");
    // All on a line: points along a line in the world, projected by Willson's camera.
    let cam: Camera = calibrate_tsai(&nw, &ni, &sensor, &CalibrationOptions::default())
        .unwrap()
        .camera;
    let line: Vec<[f64; 3]> = (0..40)
        .map(|k| {
            let s = f64::from(k);
            [nw[0][0] + 5.0 * s, nw[0][1] + 2.0 * s, nw[0][2] + 1.0 * s]
        })
        .collect();
    let line_img: Vec<[f64; 2]> = line
        .iter()
        .map(|w| {
            let p = cam.project(&Vector3::from(*w)).unwrap();
            [p.x, p.y]
        })
        .collect();
    let e = calibrate_tsai(&line, &line_img, &sensor, &CalibrationOptions::default()).unwrap_err();
    assert!(matches!(e, CalibrationError::CollinearPoints { .. }), "{e}");
    // Too few.
    // Six points off any one plane (the non-coplanar method needs seven).
    let idx = [0usize, 13, 57, 115, 168, 242];
    let fw: Vec<_> = idx.iter().map(|&k| nw[k]).collect();
    let fi: Vec<_> = idx.iter().map(|&k| ni[k]).collect();
    let e = calibrate_tsai(&fw, &fi, &sensor, &CalibrationOptions::default()).unwrap_err();
    assert!(
        matches!(e, CalibrationError::TooFewPoints { got: 6, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("at least"), "{e}");
    // One point repeated: as degenerate as a single point.
    let same_w = vec![nw[10]; 50];
    let same_i = vec![ni[10]; 50];
    let e = calibrate_tsai(&same_w, &same_i, &sensor, &CalibrationOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            CalibrationError::CollinearPoints { .. } | CalibrationError::TooFewPoints { .. }
        ),
        "{e}"
    );
}

#[test]
fn duplicated_calibration_points_are_repeated_observations_of_the_same_camera() {
    // Every point given twice (a marker seen in two frames): the same camera, since each
    // point's residual just counts twice, and the reported uncertainty shrinks by sqrt(2) as
    // for any repeated independent observation.
    let sensor = gyrocal_test_support::star_i();
    let (w, i) = willson("ncc_cd.dat");
    let once = calibrate_tsai(&w, &i, &sensor, &CalibrationOptions::default()).unwrap();
    let w2: Vec<_> = w.iter().chain(&w).copied().collect();
    let i2: Vec<_> = i.iter().chain(&i).copied().collect();
    let twice = calibrate_tsai(&w2, &i2, &sensor, &CalibrationOptions::default()).unwrap();
    assert_eq!(twice.n_points, 600);
    assert!((twice.camera.f - once.camera.f).abs() < 1e-6 * once.camera.f);
    assert!((twice.camera.translation - once.camera.translation).norm() < 1e-5);
    let (s1, s2) = (once.std().f, twice.std().f);
    assert!(
        (s2 * 2f64.sqrt() / s1 - 1.0).abs() < 0.05,
        "std of f: {s1} once, {s2} twice"
    );
}

// ---------------------------------------------------------------------------------------------
// Frames with a missing spot.

#[test]
fn frames_with_a_missing_spot_are_skipped_with_the_reason_never_posed() {
    let dir = tempfile::tempdir().unwrap();
    let mut rig = Rig::paper_binned(2);
    let options = SimOptions {
        duration_s: 0.08,
        rate_hz: 50.0,
        frames_per_marker: 0,
        ..SimOptions::default()
    };
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let sim = dir.path().join("sim.mcap");
    let truth = simulate(
        &rig,
        &options,
        &sim,
        &dir.path().join("t.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(truth.frames.len(), 4);
    // Frame 1: neither camera of screen 1 sees a spot; frame 2: neither of screen 2's; frame 3:
    // one camera of screen 1 sees none (the other one places both spots: a pose).
    let on = |s: ScreenId| -> Vec<String> {
        rig.cameras
            .iter()
            .filter(|c| c.watches == s)
            .map(|c| c.topic.clone())
            .collect()
    };
    let (screen1, screen2) = (on(ScreenId::Screen1), on(ScreenId::Screen2));
    assert_eq!((screen1.len(), screen2.len()), (2, 2));
    let blank = |k: usize, topic: &str| {
        (k == 1 && screen1.iter().any(|t| t == topic))
            || (k == 2 && screen2.iter().any(|t| t == topic))
            || (k == 3 && topic == screen1[0])
    };
    let blanked = dir.path().join("blank.mcap");
    let rec = Recording::open(&sim).unwrap();
    let mut w = RecordingWriter::create(&blanked, WriterOptions::default()).unwrap();
    let mut frame_of: BTreeMap<u64, usize> = BTreeMap::new();
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        let m = m.unwrap();
        let n = frame_of.len();
        let k = *frame_of.entry(m.log_time).or_insert(n);
        let Decoded::Image(mut img) = decode(&m).unwrap() else {
            panic!("{}: not a raw image", m.topic())
        };
        if blank(k, m.topic()) {
            // The background level everywhere: the image of a spot that is off the screen.
            let mut sorted = img.data.to_vec();
            sorted.sort_unstable();
            let median = sorted[sorted.len() / 2];
            img.data = vec![median; sorted.len()].into();
        }
        w.write_ros2(m.topic(), m.log_time, m.log_time, &img)
            .unwrap();
    }
    w.finish().unwrap();
    let cams: Vec<Camera> = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    let mut out: Vec<FrameRecord> = Vec::new();
    let summary = process_recording(
        &rig,
        &cams,
        &blanked,
        &PipelineOptions {
            threads: 1,
            ..PipelineOptions::for_rig(&rig)
        },
        &mut |r| {
            out.push(r.clone());
            Ok(())
        },
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(out.len(), 4, "every frame is reported");
    for (k, screen) in [(1usize, 1u8), (2, 2)] {
        match &out[k].result {
            Err(FrameError::Association(AssociationError::MissingSpots {
                screen: s,
                found,
                ..
            })) => {
                assert_eq!(*s, screen, "frame {k}");
                assert!(*found < 2);
                let text = out[k].result.as_ref().unwrap_err().to_string();
                assert!(text.contains(&format!("screen {screen}: only")), "{text}");
            }
            other => panic!("frame {k}: {other:?}"),
        }
        assert_eq!(out[k].stamp_ns, i128::from(truth.frames[k].stamp_ns));
    }
    for k in [0, 3] {
        assert!(out[k].result.is_ok(), "frame {k}: {:?}", out[k].result);
    }
    let c0 = rig
        .cameras
        .iter()
        .position(|c| c.topic == screen1[0])
        .unwrap();
    assert!(out[3].blobs[c0].is_empty(), "{:?}", out[3].blobs[c0]);
    assert_eq!(
        (summary.frames, summary.posed, summary.unassociated),
        (4, 2, 2)
    );
}

#[test]
fn the_gyro_and_pipeline_reads_of_a_cut_recording_say_where_they_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("imu.mcap");
    let stream = gyro_stream(1.0);
    write_imu(&path, &stream);
    let (_, whole) = read_gyro(&path, "/gyro/imu", EPOCH, None).unwrap();
    assert_eq!((whole.samples, whole.truncated_at), (stream.len(), None));
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("imu-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let (gyro, stats) = read_gyro(&cut, "/gyro/imu", EPOCH, None).unwrap();
    let at = stats.truncated_at.expect("the cut is reported");
    assert!(at as usize <= bytes.len() * 2 / 3);
    assert!(
        !gyro.is_empty() && gyro.len() < stream.len(),
        "{}",
        gyro.len()
    );
    // What was read is the start of the stream.
    for (g, s) in gyro.iter().zip(&stream) {
        assert_eq!(g.raw, Vector3::from(s.1));
    }
    // Cut before the first sample: the topic is said to be missing because of the cut.
    let first_chunk = Recording::open(&path).unwrap().chunks()[0].clone();
    let early = (first_chunk.offset + first_chunk.length / 2) as usize;
    std::fs::write(&cut, &bytes[..early]).unwrap();
    let e = read_gyro(&cut, "/gyro/imu", EPOCH, None).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("imu-cut.mcap")
            && text
                .contains("no topic \"/gyro/imu\" in the recording that is left: the file is cut"),
        "{text}"
    );

    let mut rig = Rig::paper_binned(2);
    let options = SimOptions {
        duration_s: 0.1,
        rate_hz: 50.0,
        frames_per_marker: 0,
        ..SimOptions::default()
    };
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let one_chunk = dir.path().join("one-chunk.mcap");
    simulate(
        &rig,
        &options,
        &one_chunk,
        &dir.path().join("t.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    // Rewritten in small chunks, so that half the file holds complete ones.
    let sim = dir.path().join("sim.mcap");
    let mut w = RecordingWriter::create(&sim, small_options(64 << 10)).unwrap();
    for m in Recording::open(&one_chunk)
        .unwrap()
        .messages(&MessageFilter::all())
        .unwrap()
    {
        let m = m.unwrap();
        let Decoded::Image(img) = decode(&m).unwrap() else {
            panic!("{}: not a raw image", m.topic())
        };
        w.write_ros2(m.topic(), m.log_time, m.log_time, &img)
            .unwrap();
    }
    w.finish().unwrap();
    let cams: Vec<Camera> = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    let bytes = std::fs::read(&sim).unwrap();
    let cut = dir.path().join("sim-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let run = |p: &Path| {
        process_recording(
            &rig,
            &cams,
            p,
            &PipelineOptions::for_rig(&rig),
            &mut |_| Ok(()),
            &mut |_| {},
        )
        .unwrap()
    };
    let (full, part) = (run(&sim), run(&cut));
    assert_eq!((full.frames, full.truncated_at), (5, None));
    assert!(part.frames < full.frames, "{part:?}");
    assert!(
        part.truncated_at
            .is_some_and(|at| at as usize <= bytes.len() / 2)
    );
}

#[test]
fn image_timestamps_out_of_order_duplicated_or_with_gaps_keep_the_poses_in_stamp_order() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(2);
    let options = SimOptions {
        duration_s: 0.12,
        rate_hz: 50.0,
        frames_per_marker: 0,
        ..SimOptions::default()
    };
    let sim = dir.path().join("sim.mcap");
    let truth = simulate(
        &rig,
        &options,
        &sim,
        &dir.path().join("t.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(truth.frames.len(), 6);
    // The images of each frame, in log-time order.
    let mut frames: Vec<Vec<(String, u64, Image)>> = Vec::new();
    let mut frame_of: BTreeMap<u64, usize> = BTreeMap::new();
    for m in Recording::open(&sim)
        .unwrap()
        .messages(&MessageFilter::all())
        .unwrap()
    {
        let m = m.unwrap();
        let n = frame_of.len();
        let k = *frame_of.entry(m.log_time).or_insert(n);
        let Decoded::Image(img) = decode(&m).unwrap() else {
            panic!("{}: not a raw image", m.topic())
        };
        if k == frames.len() {
            frames.push(Vec::new());
        }
        frames[k].push((m.topic().to_owned(), m.log_time, img));
    }
    // Frame 1: one camera's image twice (before the frame is complete: a duplicate after it
    // would be a frame of its own, out of order); frames 2 and 3 logged the other way round;
    // frame 4 lost (a gap).
    let second = frames[1][1].clone();
    frames[1].insert(2, second.clone());
    let order = [0usize, 1, 3, 2, 5];
    let damaged = dir.path().join("damaged.mcap");
    let mut w = RecordingWriter::create(&damaged, WriterOptions::default()).unwrap();
    for (slot, &k) in order.iter().enumerate() {
        // Log times increase in the order written, as a recorder's do.
        let log = T0 + slot as u64 * 20 * MS;
        for (j, (topic, _, img)) in frames[k].iter().enumerate() {
            let t = log + j as u64;
            w.write_ros2(topic, t, t, img).unwrap();
        }
    }
    w.finish().unwrap();
    let cams: Vec<Camera> = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    let mut out: Vec<FrameRecord> = Vec::new();
    let summary = process_recording(
        &rig,
        &cams,
        &damaged,
        &PipelineOptions::for_rig(&rig),
        &mut |r| {
            out.push(r.clone());
            Ok(())
        },
        &mut |_| {},
    )
    .unwrap();
    let stamp = |k: usize| i128::from(truth.frames[k].stamp_ns);
    let stamps: Vec<i128> = out.iter().map(|r| r.stamp_ns).collect();
    assert_eq!(stamps, order.map(stamp).to_vec());
    let camera = rig
        .cameras
        .iter()
        .find(|c| c.topic == second.0)
        .unwrap()
        .id
        .clone();
    assert_eq!(out[1].result, Err(FrameError::Duplicate { camera }));
    assert_eq!(
        out[3].result,
        Err(FrameError::OutOfOrder { later_ns: stamp(3) })
    );
    assert!(
        out[3]
            .result
            .as_ref()
            .unwrap_err()
            .to_string()
            .contains("out of order"),
    );
    for k in [0, 2, 4] {
        assert!(out[k].result.is_ok(), "record {k}: {:?}", out[k].result);
    }
    // The poses, which the gyro fit takes, are in stamp order; the gap is just a longer
    // interval.
    let posed: Vec<i128> = out
        .iter()
        .filter(|r| r.result.is_ok())
        .map(|r| r.stamp_ns)
        .collect();
    assert!(posed.windows(2).all(|w| w[1] > w[0]), "{posed:?}");
    assert_eq!(
        (summary.frames, summary.posed, summary.incomplete),
        (5, 3, 2)
    );
}

#[test]
fn a_cut_inside_a_chunk_longer_than_the_rest_of_the_file_is_a_cut_not_an_error() {
    // Incompressible 1 MiB frames in uncompressed 2 MiB chunks: a file cut to 1.5 MB holds a
    // chunk header that claims more than the whole (cut) file, which the reader's limit (the
    // file's size) would otherwise refuse as too large.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.mcap");
    let options = WriterOptions {
        compression: None,
        ..small_options(2 << 20)
    };
    let mut w = RecordingWriter::create(&path, options).unwrap();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    for i in 0..4u64 {
        let t = T0 + i * 10 * MS;
        let pixels = (0..1 << 20)
            .map(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                seed as u8
            })
            .collect();
        let img = Image::mono8(header(t, "cam1"), 1024, 1024, pixels).unwrap();
        w.write_ros2("/cam1/image", t, t, &img).unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let chunks = Recording::open(&path).unwrap().chunks();
    assert!(chunks[0].length > 1_500_000, "{:?}", chunks[0]);
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..1_500_000]).unwrap();
    let rec = Recording::open(&cut).unwrap();
    let mut it = rec.messages(&MessageFilter::all()).unwrap();
    assert_eq!(it.by_ref().map(Result::unwrap).count(), 0);
    assert_eq!(it.truncated_at(), Some(chunks[0].offset));
}
