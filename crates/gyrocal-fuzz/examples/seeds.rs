//! Writes the fuzzers' starting corpus: small recordings in every encoding and chunk compression
//! the reader accepts (written by the crate's own writer, plus the third-party files in
//! `tests/data/ros2-mcap`), every message of those as a single payload, and the text inputs in
//! `tests/data`. libFuzzer mutates from these; the corpus it grows is kept in `fuzz/corpus`.
//!
//! `cargo run -p gyrocal-fuzz --example seeds -- fuzz/corpus` (from the repository's root).

use std::path::{Path, PathBuf};

use gyrocal_fuzz::PAYLOAD_KINDS;
use gyrocal_mcap::{
    ChunkCompression, CompressedImage, GreyImage, Header, Image, Imu, MessageFilter, Quaternion,
    Recording, RecordingWriter, Time, Vector3, WriterOptions, compressed_image_to_foxglove_json,
    raw_image_to_foxglove_json,
};

fn header(t: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(t),
        frame_id: frame.into(),
    }
}

fn imu(t: u64, i: u64) -> Imu {
    Imu {
        header: header(t, "gyro"),
        orientation: Quaternion::default(),
        orientation_covariance: [-1.0, 0., 0., 0., 0., 0., 0., 0., 0.],
        angular_velocity: Vector3 {
            x: 0.01 * i as f64,
            y: 0.02,
            z: 0.03,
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

/// A few messages of each kind: mono8 and mono16 images (CDR, Foxglove protobuf and JSON), PNG
/// images, IMU samples.
fn write_small(path: &Path, compression: Option<ChunkCompression>, chunk_size: u64) {
    let options = WriterOptions {
        compression,
        chunk_size,
        force: true,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create(path, options).expect("create");
    let t0 = 1_700_000_000_000_000_000u64;
    for i in 0..6u64 {
        let t = t0 + i * 10_000_000;
        w.write_ros2("/imu", t, t, &imu(t, i)).expect("imu");
        if i % 3 == 0 {
            let pixels: Vec<u8> = (0..8u32 * 6).map(|k| (k * 5) as u8).collect();
            let img = Image::mono8(header(t, "cam1"), 8, 6, pixels).expect("mono8");
            w.write_ros2("/cam1/image", t, t, &img).expect("cam1");
            w.write_foxglove_raw_image("/cam1/foxglove", t, t, &img)
                .expect("foxglove raw");
            let json = raw_image_to_foxglove_json(&img);
            w.write_json("/cam1/json", "foxglove.RawImage", "{}", t, t, &json)
                .expect("json raw");
            let words: Vec<u16> = (0..4u32 * 3).map(|k| (k * 999) as u16).collect();
            let img16 = Image::mono16(header(t, "cam2"), 4, 3, &words).expect("mono16");
            w.write_ros2("/cam2/image", t, t, &img16).expect("cam2");
            let grey = GreyImage::Mono8 {
                width: 4,
                height: 2,
                pixels: vec![0, 50, 100, 150, 200, 250, 255, 1],
            };
            let png = CompressedImage::png_from_grey(header(t, "cam3"), &grey).expect("png");
            w.write_ros2("/cam3/compressed", t, t, &png).expect("cam3");
            w.write_foxglove_compressed_image("/cam3/foxglove", t, t, &png)
                .expect("foxglove compressed");
            let json = compressed_image_to_foxglove_json(&png);
            w.write_json("/cam3/json", "foxglove.CompressedImage", "{}", t, t, &json)
                .expect("json compressed");
        }
    }
    w.finish().expect("finish");
}

fn put(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).expect("corpus directory");
    std::fs::write(dir.join(name), bytes).expect("seed");
}

fn main() {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "fuzz/corpus".into()),
    );
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let scratch = tempdir();

    // Recordings: ours in each compression and chunking, and two foreign ones.
    let mut files = Vec::new();
    for (name, compression, chunk) in [
        ("zstd", Some(ChunkCompression::Zstd), 4 << 20),
        ("lz4", Some(ChunkCompression::Lz4), 4 << 20),
        ("none", None, 4 << 20),
        ("zstd-small-chunks", Some(ChunkCompression::Zstd), 256),
    ] {
        let p = scratch.join(format!("{name}.mcap"));
        write_small(&p, compression, chunk);
        files.push((name.to_owned(), p));
    }
    for name in ["rosbag2_cdr_test.mcap", "rosbag2_talker_zstd.mcap"] {
        files.push((
            name.to_owned(),
            repo.join("tests/data/ros2-mcap").join(name),
        ));
    }
    let rec_dir = out.join("recording");
    for (name, path) in &files {
        let mut seed = vec![0u8];
        seed.extend(std::fs::read(path).expect("recording"));
        put(&rec_dir, &format!("mcap-{name}"), &seed);
        // Every message as a payload seed, tagged with the kind the harness decodes it as.
        let rec = Recording::open(path).expect("open");
        for m in rec
            .messages(&MessageFilter::all())
            .expect("messages")
            .flatten()
        {
            let Ok(what) = m.channel.decodable() else {
                continue;
            };
            let Some(kind) = PAYLOAD_KINDS
                .iter()
                .position(|&(t, w)| t == what.message_type && w == what.wire)
            else {
                continue;
            };
            let mut seed = vec![1u8, kind as u8];
            seed.extend_from_slice(&m.data);
            let topic: String = m
                .topic()
                .chars()
                .filter(char::is_ascii_alphanumeric)
                .collect();
            put(
                &rec_dir,
                &format!("payload-{name}-{topic}-{}", m.index),
                &seed,
            );
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);

    // Text inputs, tagged as `gyrocal_fuzz::text_inputs` reads them.
    let text_dir = out.join("text_inputs");
    let data = repo.join("tests/data");
    for (tag, file) in [
        (0u8, "rigs/paper.toml"),
        (0, "rigs/two-cameras.toml"),
        (1, "rigs/paper-cam1.json"),
        (2, "star-i.toml"),
        (3, "willson-tsai/cc_cpcc.dat"),
        (4, "rigs/two-cameras-markers.txt"),
    ] {
        let mut seed = vec![tag];
        seed.extend(std::fs::read(data.join(file)).expect("text input"));
        let name: String = file
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        put(&text_dir, &format!("text-{name}"), &seed);
    }

    // Estimators: one zero-filled seed per entry point (the harness draws near its typical
    // geometry from zeros); the fuzzer grows the rest.
    let est_dir = out.join("estimators");
    for tag in 0..5u8 {
        let mut seed = vec![tag];
        seed.extend(std::iter::repeat_n(100u8, 600));
        put(&est_dir, &format!("entry-{tag}"), &seed);
    }
    println!("seeds written under {}", out.display());
}

fn tempdir() -> PathBuf {
    let p = std::env::temp_dir().join(format!("gyrocal-seeds-{}", std::process::id()));
    std::fs::create_dir_all(&p).expect("scratch directory");
    p
}
