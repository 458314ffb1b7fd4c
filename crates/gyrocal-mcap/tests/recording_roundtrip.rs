//! Writing recordings and reading them back: indexed and linear, with and without filters.

use std::path::{Path, PathBuf};

use gyrocal_mcap::{
    Access, ChunkCompression, CompressedImage, DecodeLimits, Decoded, GreyImage, Header, Image,
    Imu, MessageFilter, Quaternion, RawMessage, Recording, RecordingError, RecordingWriter, Time,
    Vector3, WriterOptions, compressed_image_to_foxglove_json, decode, decode_grey,
    raw_image_to_foxglove_json,
};
use gyrocal_output::write::WriteError;

const MS: u64 = 1_000_000;
/// The JSON Schema of the JSON results these tests write, as another tool might.
const JSON_OBJECT: &str = r#"{"type": "object"}"#;
/// Log times start here (1.7e9 s after the epoch, as a recorder's wall clock would).
const T0: u64 = 1_700_000_000_000_000_000;

fn header(t: u64, frame: &str) -> Header {
    // The sensor clock runs 3 ms behind the recorder.
    Header {
        stamp: Time::from_nanos(t - 3 * MS),
        frame_id: frame.into(),
    }
}

fn mono8(t: u64, k: u8) -> Image {
    let pixels = (0..32u32 * 24).map(|i| (i as u8).wrapping_mul(k)).collect();
    Image::mono8(header(t, "cam1"), 32, 24, pixels).unwrap()
}

fn mono16(t: u64, k: u16) -> Image {
    let pixels: Vec<u16> = (0..20u32 * 10)
        .map(|i| (i as u16).wrapping_mul(k).wrapping_add(1000))
        .collect();
    Image::mono16(header(t, "cam2"), 20, 10, &pixels).unwrap()
}

fn grey16(k: u16) -> GreyImage {
    GreyImage::Mono16 {
        width: 8,
        height: 4,
        pixels: (0..32u16).map(|i| i * k).collect(),
    }
}

fn imu(t: u64, i: u64) -> Imu {
    Imu {
        header: header(t, "gyro"),
        orientation: Quaternion::default(),
        orientation_covariance: [-1.0, 0., 0., 0., 0., 0., 0., 0., 0.],
        angular_velocity: Vector3 {
            x: 0.001 * i as f64,
            y: -0.5,
            z: 1e-7,
        },
        angular_velocity_covariance: [1e-8, 0., 0., 0., 1e-8, 0., 0., 0., 1e-8],
        linear_acceleration: Vector3 {
            x: 0.0,
            y: 0.0,
            z: 9.81,
        },
        linear_acceleration_covariance: [0.0; 9],
    }
}

/// What was written, for comparison: topic, log time, publish time, decoded value or JSON.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
enum Written {
    Ros(Decoded),
    Json(serde_json::Value),
}

#[derive(Debug, Clone, PartialEq)]
struct Entry {
    topic: String,
    log_time: u64,
    publish_time: u64,
    value: Written,
}

/// Writes one second of a rig: two cameras at 10 Hz (mono8, mono16), a PNG camera at 5 Hz,
/// an IMU at 200 Hz with one dropped sample, and results as JSON; Foxglove images too.
fn write_rig(path: &Path, options: WriterOptions) -> Vec<Entry> {
    let mut w = RecordingWriter::create(path, options).unwrap();
    let mut out = Vec::new();
    for i in 0..200u64 {
        let t = T0 + i * 5 * MS;
        if i == 77 {
            continue; // a dropped IMU sample
        }
        let m = imu(t, i);
        w.write_ros2("/gyro/imu", t, t + 1, &m).unwrap();
        out.push(Entry {
            topic: "/gyro/imu".into(),
            log_time: t,
            publish_time: t + 1,
            value: Written::Ros(Decoded::Imu(m)),
        });
        if i % 20 == 0 {
            let img = mono8(t, (i / 20) as u8 + 1);
            w.write_ros2("/cam1/image", t, t, &img).unwrap();
            out.push(Entry {
                topic: "/cam1/image".into(),
                log_time: t,
                publish_time: t,
                value: Written::Ros(Decoded::Image(img)),
            });
            let img = mono16(t, (i / 20) as u16 + 1);
            w.write_ros2("/cam2/image", t, t, &img).unwrap();
            out.push(Entry {
                topic: "/cam2/image".into(),
                log_time: t,
                publish_time: t,
                value: Written::Ros(Decoded::Image(img)),
            });
        }
        if i % 40 == 0 {
            let c = CompressedImage::png_from_grey(header(t, "cam3"), &grey16((i / 40) as u16 + 1))
                .unwrap();
            w.write_ros2("/cam3/compressed", t, t, &c).unwrap();
            out.push(Entry {
                topic: "/cam3/compressed".into(),
                log_time: t,
                publish_time: t,
                value: Written::Ros(Decoded::CompressedImage(c)),
            });
            let pose = serde_json::json!({
                "timestamp": { "sec": t / 1_000_000_000, "nsec": t % 1_000_000_000 },
                "frame_id": "world",
                "pose": { "position": { "x": 1.0, "y": 2.0, "z": 3.0 },
                          "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 } }
            });
            w.write_json(
                "/results/pose",
                "foxglove.PoseInFrame",
                JSON_OBJECT,
                t,
                t,
                &pose,
            )
            .unwrap();
            out.push(Entry {
                topic: "/results/pose".into(),
                log_time: t,
                publish_time: t,
                value: Written::Json(pose),
            });
            let tf = serde_json::json!({
                "timestamp": { "sec": t / 1_000_000_000, "nsec": t % 1_000_000_000 },
                "parent_frame_id": "world", "child_frame_id": "model",
                "translation": { "x": 0.0, "y": 0.0, "z": 0.0 },
                "rotation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 }
            });
            w.write_json(
                "/results/tf",
                "foxglove.FrameTransform",
                JSON_OBJECT,
                t,
                t,
                &tf,
            )
            .unwrap();
            out.push(Entry {
                topic: "/results/tf".into(),
                log_time: t,
                publish_time: t,
                value: Written::Json(tf),
            });
            let bias = serde_json::json!({ "bias_x": 1e-5 * i as f64, "bias_y": -2e-5 });
            w.write_json("/results/bias", "gyrocal.Scalars", JSON_OBJECT, t, t, &bias)
                .unwrap();
            out.push(Entry {
                topic: "/results/bias".into(),
                log_time: t,
                publish_time: t,
                value: Written::Json(bias),
            });
        }
        if i % 50 == 0 {
            let img = mono8(t, 3);
            w.write_foxglove_raw_image("/fox/raw_pb", t, t, &img)
                .unwrap();
            out.push(Entry {
                topic: "/fox/raw_pb".into(),
                log_time: t,
                publish_time: t,
                value: Written::Ros(Decoded::Image(img.clone())),
            });
            w.write_json(
                "/fox/raw_json",
                "foxglove.RawImage",
                "{}",
                t,
                t,
                &raw_image_to_foxglove_json(&img),
            )
            .unwrap();
            out.push(Entry {
                topic: "/fox/raw_json".into(),
                log_time: t,
                publish_time: t,
                value: Written::Ros(Decoded::Image(img)),
            });
            let c = CompressedImage::png_from_grey(header(t, "cam4"), &grey16(9)).unwrap();
            w.write_foxglove_compressed_image("/fox/png_pb", t, t, &c)
                .unwrap();
            out.push(Entry {
                topic: "/fox/png_pb".into(),
                log_time: t,
                publish_time: t,
                value: Written::Ros(Decoded::CompressedImage(c.clone())),
            });
            w.write_json(
                "/fox/png_json",
                "foxglove.CompressedImage",
                "{}",
                t,
                t,
                &compressed_image_to_foxglove_json(&c),
            )
            .unwrap();
            out.push(Entry {
                topic: "/fox/png_json".into(),
                log_time: t,
                publish_time: t,
                value: Written::Ros(Decoded::CompressedImage(c)),
            });
        }
    }
    assert_eq!(w.finish().unwrap(), path);
    out
}

fn entry_of(m: &RawMessage) -> Entry {
    let value = if m.channel.message_encoding == "json" && !m.topic().starts_with("/fox/") {
        Written::Json(serde_json::from_slice(&m.data).unwrap())
    } else {
        Written::Ros(decode(m).unwrap())
    };
    Entry {
        topic: m.topic().to_owned(),
        log_time: m.log_time,
        publish_time: m.publish_time,
        value,
    }
}

fn read_all(rec: &Recording, filter: &MessageFilter) -> Vec<Entry> {
    rec.messages(filter)
        .unwrap()
        .map(|m| entry_of(&m.unwrap()))
        .collect()
}

fn select(all: &[Entry], filter: &MessageFilter) -> Vec<Entry> {
    all.iter()
        .filter(|e| filter.topics.as_ref().is_none_or(|t| t.contains(&e.topic)))
        .filter(|e| {
            filter.start.is_none_or(|s| e.log_time >= s)
                && filter.end.is_none_or(|x| e.log_time <= x)
        })
        .cloned()
        .collect()
}

/// Same multiset, compared in (log time, topic) order: the indexed reader yields log-time
/// order, the writer's order is file order.
fn sorted(mut v: Vec<Entry>) -> Vec<(u64, String, Entry)> {
    let mut out: Vec<_> = v
        .drain(..)
        .map(|e| (e.log_time, e.topic.clone(), e))
        .collect();
    out.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));
    out
}

fn filters() -> Vec<MessageFilter> {
    vec![
        MessageFilter::all(),
        MessageFilter::all().topic("/gyro/imu"),
        MessageFilter::all().topics(["/cam1/image", "/results/bias", "/fox/png_json"]),
        MessageFilter::all().start(T0 + 250 * MS).end(T0 + 600 * MS),
        MessageFilter::all()
            .topic("/cam2/image")
            .start(T0 + 100 * MS),
        MessageFilter::all()
            .topic("/cam3/compressed")
            .end(T0 + 200 * MS),
        MessageFilter::all().start(T0 + 5 * 1000 * MS),
    ]
}

/// Removes the summary: the footer says there is none.
fn strip_summary(src: &Path, dst: &Path) {
    let mut b = std::fs::read(src).unwrap();
    let n = b.len();
    // Footer body: summary_start u64, summary_offset_start u64, summary_crc u32; then magic.
    b[n - 8 - 20..n - 8].fill(0);
    std::fs::write(dst, b).unwrap();
}

#[test]
fn a_sample_of_each_compressions_chunks_is_timed() {
    let dir = tempfile::tempdir().unwrap();
    for (k, compression) in [
        Some(ChunkCompression::Zstd),
        Some(ChunkCompression::Lz4),
        None,
    ]
    .into_iter()
    .enumerate()
    {
        let path = dir.path().join(format!("c{k}.mcap"));
        write_rig(
            &path,
            WriterOptions {
                compression,
                chunk_size: 8 << 10,
                ..Default::default()
            },
        );
        let rec = Recording::open(&path).unwrap();
        let summary = rec.summary().unwrap();
        let sample = rec.decompression_sample(3).unwrap();
        let name = ["zstd", "lz4", ""][k];
        assert_eq!(sample.len(), 1, "{sample:?}");
        let s = &sample[0];
        let total = &summary.compression[name];
        assert_eq!(s.compression, name);
        assert_eq!(s.of_chunks as u64, total.chunks);
        assert!(
            s.chunks >= 1 && s.chunks <= 3 && s.chunks <= s.of_chunks,
            "{s:?}"
        );
        assert!(s.records_bytes > 0 && s.records_bytes <= total.uncompressed_bytes);
        assert!(s.rate() > 0.0);
        // A file read by a linear scan has no chunk index to sample.
        let flat = dir.path().join(format!("flat{k}.mcap"));
        strip_summary(&path, &flat);
        assert!(
            Recording::open(&flat)
                .unwrap()
                .decompression_sample(3)
                .unwrap()
                .is_empty()
        );
    }
}

#[test]
fn round_trip_indexed_and_linear_with_filters() {
    let dir = tempfile::tempdir().unwrap();
    let options = [
        WriterOptions {
            chunk_size: 8 << 10,
            ..Default::default()
        },
        WriterOptions {
            compression: Some(ChunkCompression::Lz4),
            chunk_size: 32 << 10,
            ..Default::default()
        },
        WriterOptions {
            compression: None,
            ..Default::default()
        },
    ];
    for (k, opts) in options.into_iter().enumerate() {
        let path = dir.path().join(format!("rig{k}.mcap"));
        let written = write_rig(&path, opts.clone());
        let rec = Recording::open(&path).unwrap();
        assert_eq!(rec.access(), &Access::Indexed);
        let flat = dir.path().join(format!("flat{k}.mcap"));
        strip_summary(&path, &flat);
        let lin = Recording::open(&flat).unwrap();
        assert!(
            matches!(lin.access(), Access::Linear { .. }),
            "{:?}",
            lin.access()
        );
        for f in filters() {
            let expected = select(&written, &f);
            let got = read_all(&rec, &f);
            assert_eq!(
                sorted(got.clone()),
                sorted(expected.clone()),
                "indexed {k} {f:?}"
            );
            // Indexed reads come in log-time order.
            assert!(got.windows(2).all(|w| w[0].log_time <= w[1].log_time));
            // A linear scan yields file order, which is the order written.
            assert_eq!(read_all(&lin, &f), expected, "linear {k} {f:?}");
        }
        // The summaries agree.
        let (a, b) = (rec.summary().unwrap(), lin.summary().unwrap());
        assert!(a.has_statistics && !b.has_statistics);
        assert_eq!(a.message_count, written.len() as u64);
        assert_eq!(a.message_count, b.message_count);
        for (x, y) in a.topics.iter().zip(&b.topics) {
            assert_eq!(
                (&x.topic, x.message_count, x.first_log_time, x.last_log_time),
                (&y.topic, y.message_count, y.first_log_time, y.last_log_time)
            );
            assert_eq!(
                (
                    x.largest_gap_ns,
                    x.median_period_ns,
                    x.gaps_over_twice_median
                ),
                (
                    y.largest_gap_ns,
                    y.median_period_ns,
                    y.gaps_over_twice_median
                )
            );
        }
        let want = match opts.compression {
            Some(ChunkCompression::Zstd) => "zstd",
            Some(ChunkCompression::Lz4) => "lz4",
            None => "",
        };
        assert_eq!(a.compression.keys().collect::<Vec<_>>(), vec![want]);
        assert_eq!(a.compression, b.compression);
        if k == 0 {
            assert!(a.compression["zstd"].chunks > 3, "{:?}", a.compression);
        }
    }
}

#[test]
fn decoded_images_convert_to_grey() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.mcap");
    write_rig(&path, WriterOptions::default());
    let rec = Recording::open(&path).unwrap();
    let limits = DecodeLimits::default();
    let topics = [
        "/cam1/image",
        "/cam2/image",
        "/cam3/compressed",
        "/fox/raw_pb",
        "/fox/raw_json",
        "/fox/png_pb",
        "/fox/png_json",
    ];
    for topic in topics {
        let m = rec
            .messages(&MessageFilter::all().topic(topic))
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        let g = decode_grey(&m, &limits).unwrap();
        match topic {
            "/cam1/image" => assert_eq!(
                (g.width(), g.height(), g.bit_depth(), g.get(5, 0)),
                (32, 24, 8, Some(5))
            ),
            "/cam2/image" => assert_eq!(
                (g.width(), g.bit_depth(), g.get(3, 0)),
                (20, 16, Some(1003))
            ),
            "/cam3/compressed" => assert_eq!(g, grey16(1)),
            "/fox/png_pb" | "/fox/png_json" => assert_eq!(g, grey16(9)),
            _ => assert_eq!((g.width(), g.bit_depth(), g.get(2, 0)), (32, 8, Some(6))),
        }
        // What the spot detector reads: the same pixels, raw images in place in the message.
        let decoded = decode(&m).unwrap();
        let mut converted = None;
        let view = decoded.spot_view(&limits, &mut converted).unwrap();
        for y in 0..g.height() {
            for x in 0..g.width() {
                assert_eq!(
                    view.get(x as usize, y as usize),
                    g.get(x, y),
                    "{topic} ({x}, {y})"
                );
            }
        }
        if let Decoded::Image(img) = &decoded
            && topic != "/fox/raw_json"
        {
            let within = m.data.as_ptr_range();
            assert!(
                within.contains(&img.data.as_ptr()),
                "{topic}: pixels copied"
            );
            assert!(converted.is_none(), "{topic}: converted");
        }
    }
    let imu = rec
        .messages(&MessageFilter::all().topic("/gyro/imu"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    let e = decode_grey(&imu, &limits).unwrap_err();
    assert!(e.to_string().contains("/gyro/imu"), "{e}");
}

#[test]
fn summary_statistics() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.mcap");
    write_rig(&path, WriterOptions::default());
    let s = Recording::open(&path).unwrap().summary().unwrap();
    let imu = s.topic("/gyro/imu").unwrap();
    assert_eq!(imu.schema_name, "sensor_msgs/msg/Imu");
    assert_eq!(
        (imu.schema_encoding.as_str(), imu.message_encoding.as_str()),
        ("ros2msg", "cdr")
    );
    assert_eq!(imu.message_count, 199);
    assert_eq!(
        (imu.first_log_time, imu.last_log_time),
        (Some(T0), Some(T0 + 995 * MS))
    );
    assert_eq!(imu.median_period_ns, Some(5 * MS));
    assert_eq!(imu.largest_gap_ns, Some(10 * MS));
    // The dropped sample makes a gap of exactly twice the period: not more than twice.
    assert_eq!(imu.gaps_over_twice_median, 0);
    let rate = imu.mean_rate_hz.unwrap();
    assert!((rate - 198.0 / 0.995).abs() < 1e-9, "{rate}");
    let cam = s.topic("/cam1/image").unwrap();
    assert_eq!(
        (cam.message_count, cam.median_period_ns),
        (10, Some(100 * MS))
    );
    let pose = s.topic("/results/pose").unwrap();
    assert_eq!(
        (
            pose.schema_name.as_str(),
            pose.schema_encoding.as_str(),
            pose.message_encoding.as_str()
        ),
        ("foxglove.PoseInFrame", "jsonschema", "json")
    );
    assert!(pose.decodable.is_none(), "results are listed, not decoded");
    // ROS 2 messages beside JSON ones: no profile claimed.
    assert_eq!(s.profile, "");
    assert!(s.library.starts_with("gyrocal-io"));
}

#[test]
fn a_ros2_profile_file_holds_cdr_channels_with_their_qos_only() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ros2.mcap");
    let mut w = RecordingWriter::create(
        &path,
        WriterOptions {
            profile: gyrocal_mcap::ROS2_PROFILE.into(),
            ..WriterOptions::default()
        },
    )
    .unwrap();
    w.write_ros2("/imu", T0, T0, &imu(T0, 0)).unwrap();
    let e = w
        .write_json(
            "/results/x",
            "gyrocal.X",
            "{}",
            T0,
            T0,
            &serde_json::json!({}),
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("/results/x") && e.contains("ros2"), "{e}");
    w.finish().unwrap();
    let rec = Recording::open(&path).unwrap();
    let s = rec.summary().unwrap();
    assert_eq!(s.profile, "ros2");
    assert_eq!(s.topics.len(), 1);
    let channels = rec.channels().expect("a summary");
    let channel = channels.iter().find(|c| c.topic == "/imu").unwrap();
    let qos = &channel.metadata["offered_qos_profiles"];
    assert!(
        qos.starts_with("- history: 1\n") && qos.contains("reliability: 1"),
        "{qos}"
    );
}

#[test]
fn a_topic_subset_reads_only_its_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bursts.mcap");
    let opts = WriterOptions {
        chunk_size: 4 << 10,
        ..Default::default()
    };
    let mut w = RecordingWriter::create(&path, opts).unwrap();
    // First a burst of images, then a burst of IMU samples, then images again: chunks hold
    // one topic each.
    let mut t = T0;
    for phase in 0..3 {
        for i in 0..30u64 {
            t += MS;
            if phase == 1 {
                w.write_ros2("/gyro/imu", t, t, &imu(t, i)).unwrap();
            } else {
                w.write_ros2("/cam1/image", t, t, &mono8(t, i as u8))
                    .unwrap();
            }
        }
    }
    w.finish().unwrap();
    let rec = Recording::open(&path).unwrap();
    let all = rec.chunks();
    let imu_id = rec
        .channels()
        .unwrap()
        .iter()
        .find(|c| c.topic == "/gyro/imu")
        .unwrap()
        .id;
    let filter = MessageFilter::all().topic("/gyro/imu");
    let selected = rec.chunks_for(&filter);
    assert!(all.len() >= 6, "{} chunks", all.len());
    assert!(
        !selected.is_empty() && selected.len() < all.len() / 2,
        "{} of {}",
        selected.len(),
        all.len()
    );
    assert!(selected.iter().all(|c| c.channel_ids.contains(&imu_id)));
    assert_eq!(
        all.iter()
            .filter(|c| c.channel_ids.contains(&imu_id))
            .count(),
        selected.len()
    );
    let mut it = rec.messages(&filter).unwrap();
    let n = it.by_ref().collect::<Result<Vec<_>, _>>().unwrap().len();
    assert_eq!(n, 30);
    assert_eq!(it.chunks_read(), selected.len());
    // A time range inside the first image burst reads one chunk.
    let filter = MessageFilter::all().start(T0 + 2 * MS).end(T0 + 3 * MS);
    let mut it = rec.messages(&filter).unwrap();
    assert_eq!(it.by_ref().count(), 2);
    assert_eq!(it.chunks_read(), 1);
    assert_eq!(rec.chunks_for(&filter).len(), 1);
}

#[test]
fn truncated_recording_keeps_complete_messages() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.mcap");
    let opts = WriterOptions {
        chunk_size: 8 << 10,
        ..Default::default()
    };
    let written = write_rig(&path, opts);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let rec = Recording::open(&cut).unwrap();
    let Access::Linear { reason } = rec.access() else {
        panic!()
    };
    assert!(reason.contains("truncated"), "{reason}");
    let got = read_all(&rec, &MessageFilter::all());
    assert!(!got.is_empty() && got.len() < written.len());
    assert_eq!(&written[..got.len()], &got[..]);
    assert_eq!(rec.summary().unwrap().message_count, got.len() as u64);
    // Unknown topics are reported after the scan.
    let last = rec
        .messages(&MessageFilter::all().topic("/nope"))
        .unwrap()
        .last()
        .unwrap();
    assert!(matches!(last, Err(RecordingError::UnknownTopic { .. })));
}

#[test]
fn garbage_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.mcap");
    write_rig(
        &path,
        WriterOptions {
            chunk_size: 8 << 10,
            ..Default::default()
        },
    );
    let reference = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data/ros2-mcap/rosbags_test_bag.mcap");
    let p = dir.path().join("bad.mcap");
    for source in [path.clone(), reference] {
        let bytes = std::fs::read(&source).unwrap();
        // Overwrite stretches of the file with noise: every read ends in messages or an error.
        let mut seed = 12345u64;
        // GYROCAL_FUZZ_ROUNDS raises the count for a longer run.
        let rounds = std::env::var("GYROCAL_FUZZ_ROUNDS")
            .ok()
            .and_then(|r| r.parse().ok())
            .unwrap_or(40);
        for round in 0..rounds {
            let mut b = bytes.clone();
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let at = (seed >> 33) as usize % b.len();
            for (j, x) in b[at..].iter_mut().take(1 + round % 64).enumerate() {
                *x = (seed >> (j % 56)) as u8;
            }
            std::fs::write(&p, &b).unwrap();
            let Ok(rec) = Recording::open(&p) else {
                continue;
            };
            let _ = rec.summary();
            for m in rec
                .messages(&MessageFilter::all())
                .into_iter()
                .flatten()
                .take(2000)
                .flatten()
            {
                let _ = decode(&m);
                let _ = decode_grey(&m, &DecodeLimits::default());
            }
        }
    }
    std::fs::write(&p, b"not an mcap file at all").unwrap();
    assert!(matches!(
        Recording::open(&p),
        Err(RecordingError::Corrupt { .. })
    ));
    let e = Recording::open(dir.path().join("missing.mcap")).unwrap_err();
    assert!(matches!(e, RecordingError::Io { .. }) && e.to_string().contains("missing.mcap"));
}

#[test]
fn writer_is_atomic_and_does_not_clobber() {
    let dir = tempfile::tempdir().unwrap();
    let path: PathBuf = dir.path().join("out.mcap");
    std::fs::write(&path, b"precious").unwrap();
    let e = RecordingWriter::create(&path, WriterOptions::default()).unwrap_err();
    assert!(
        matches!(e, RecordingError::Write(WriteError::Exists { .. })),
        "{e}"
    );
    assert_eq!(std::fs::read(&path).unwrap(), b"precious");
    // A writer dropped without finish leaves nothing behind.
    let other = dir.path().join("other.mcap");
    {
        let mut w = RecordingWriter::create(&other, WriterOptions::default()).unwrap();
        w.write_ros2("/gyro/imu", T0, T0, &imu(T0, 0)).unwrap();
    }
    assert!(!other.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    // With force, the file is replaced.
    let mut w = RecordingWriter::create(
        &path,
        WriterOptions {
            force: true,
            ..Default::default()
        },
    )
    .unwrap();
    w.write_ros2("/gyro/imu", T0, T0, &imu(T0, 0)).unwrap();
    // A topic keeps its type.
    let e = w
        .write_ros2("/gyro/imu", T0, T0, &mono8(T0, 1))
        .unwrap_err();
    assert!(matches!(e, RecordingError::TopicConflict { .. }), "{e}");
    // Inconsistent images are refused.
    let mut bad = mono8(T0, 1);
    bad.data.truncate(10);
    let e = w.write_ros2("/cam1/image", T0, T0, &bad).unwrap_err();
    assert!(
        matches!(e, RecordingError::InvalidOutput { .. }) && e.to_string().contains("/cam1/image"),
        "{e}"
    );
    w.finish().unwrap();
    assert_eq!(
        Recording::open(&path)
            .unwrap()
            .summary()
            .unwrap()
            .message_count,
        1
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn chunks_that_decompress_to_more_than_the_file() {
    // Blank frames compress a thousandfold: the decompressed chunks are larger than the file.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("blank.mcap");
    let mut w = RecordingWriter::create(&path, WriterOptions::default()).unwrap();
    for i in 0..8u64 {
        let t = T0 + i * 10 * MS;
        let img = Image::mono8(header(t, "cam1"), 1024, 1024, vec![0; 1 << 20]).unwrap();
        w.write_ros2("/cam1/image", t, t, &img).unwrap();
    }
    w.finish().unwrap();
    let len = std::fs::metadata(&path).unwrap().len();
    let flat = dir.path().join("flat.mcap");
    strip_summary(&path, &flat);
    for p in [&path, &flat] {
        let rec = Recording::open(p).unwrap();
        let s = rec.summary().unwrap();
        let stored: u64 = s.compression.values().map(|c| c.uncompressed_bytes).sum();
        assert!(stored > 4 * len, "{stored} vs {len}");
        let mut n = 0;
        for m in rec.messages(&MessageFilter::all()).unwrap() {
            let g = decode_grey(&m.unwrap(), &DecodeLimits::default()).unwrap();
            assert_eq!((g.width(), g.get(1023, 1023)), (1024, Some(0)));
            n += 1;
        }
        assert_eq!(n, 8);
    }
}
