//! Bad input seen from the command line: each case exits non-zero (or, for a cut recording,
//! succeeds and says where it stopped), its message names the file and what in it is wrong,
//! and nothing panics. The library-level suite is `crates/gyrocal-io/tests/bad_input.rs`.

use gyrocal_test_support::data;
use std::path::Path;
use std::process::{Command, Output};

use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::output::POSE_COVARIANCE_TOPIC;
use gyrocal_mcap::{
    Header, Image, Imu, PoseWithCovarianceStamped, Quaternion, RecordingWriter, Time, Vector3,
    WriterOptions, raw_image_to_foxglove_json,
};

const MS: u64 = 1_000_000;
const T0: u64 = 1_700_000_000_000_000_000;

fn gyrocal(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs `gyrocal args`, expecting failure; returns stderr, which must hold each of `needles`.
fn fails_saying(args: &[&std::ffi::OsStr], needles: &[&str]) -> String {
    let out = gyrocal(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} succeeded: {stderr}");
    assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(
        !stderr.contains("panicked at"),
        "{args:?} panicked: {stderr}"
    );
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: no {n:?} in: {stderr}");
    }
    stderr
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

fn header(ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(ns),
        frame_id: frame.into(),
    }
}

/// IMU samples every 5 ms and an 8 x 6 image every 50 ms, in small chunks.
fn write_recording(path: &Path) {
    let opts = WriterOptions {
        chunk_size: 2 << 10,
        ..Default::default()
    };
    let mut w = RecordingWriter::create(path, opts).unwrap();
    for i in 0..200u64 {
        let t = T0 + i * 5 * MS;
        let imu = Imu {
            header: header(t, "gyro"),
            angular_velocity: Vector3 {
                x: 0.01,
                y: 0.02,
                z: 0.03,
            },
            ..Imu::default()
        };
        w.write_ros2("/gyro/imu", t, t, &imu).unwrap();
        if i % 10 == 0 {
            let img = Image::mono8(header(t, "cam1"), 8, 6, vec![i as u8; 48]).unwrap();
            w.write_ros2("/cam1/image", t + 1, t + 1, &img).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn inspect_a_file_that_is_not_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("notes.mcap");
    std::fs::write(&p, "these are not the bytes you are looking for").unwrap();
    fails_saying(
        &[os("inspect"), os(&p)],
        &["notes.mcap", "not an MCAP file"],
    );
    fails_saying(
        &[os("inspect"), os(&dir.path().join("missing.mcap"))],
        &["missing.mcap"],
    );
}

#[test]
fn inspect_a_cut_recording_says_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rec.mcap");
    write_recording(&p);
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path().join("cut.mcap");
    let at = bytes.len() / 2 + 7;
    std::fs::write(&cut, &bytes[..at]).unwrap();
    let out = gyrocal(&[os("inspect"), os(&cut)]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("panicked at"), "{stderr}");
    assert!(
        stdout.contains("the file is cut: reading stopped at offset")
            && stdout.contains(&format!("of its {at} bytes")),
        "{stdout}"
    );
    assert!(stdout.contains("/gyro/imu"), "{stdout}");
}

#[test]
fn inspect_a_damaged_chunk_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rec.mcap");
    write_recording(&p);
    let mut bytes = std::fs::read(&p).unwrap();
    // The second chunk record (opcode 0x06): flip its CRC (after three u64 fields).
    let mut pos = 8;
    let mut chunks = Vec::new();
    while pos + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if bytes[pos] == 0x06 {
            chunks.push(pos);
        }
        pos += 9 + len;
    }
    let chunk = chunks[1];
    bytes[chunk + 9 + 24] ^= 0xff;
    // Without a summary (cleared footer offsets) the file is scanned, and every chunk's CRC
    // checked.
    let n = bytes.len();
    bytes[n - 28..n - 8].fill(0);
    let bad = dir.path().join("crc.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    fails_saying(
        &[os("inspect"), os(&bad)],
        &["crc.mcap", &format!("chunk at offset {chunk}"), "CRC"],
    );
}

#[test]
fn inspect_decode_stops_at_a_short_image_naming_topic_and_message() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("short.mcap");
    // Foxglove JSON raw images: the writer passes their JSON through as given.
    let mut w = RecordingWriter::create(&p, WriterOptions::default()).unwrap();
    for k in 0..3u64 {
        let mut img = Image::mono8(header(T0, "cam1"), 8, 6, vec![9; 48]).unwrap();
        if k == 2 {
            img.data.truncate(30);
        }
        let t = T0 + k * MS;
        let json = raw_image_to_foxglove_json(&img);
        w.write_json("/cam1/image", "foxglove.RawImage", "{}", t, t, &json)
            .unwrap();
    }
    w.finish().unwrap();
    fails_saying(
        &[
            os("inspect"),
            os(&p),
            os("--decode"),
            os("5"),
            os("--on-error"),
            os("stop"),
        ],
        &[
            "short.mcap",
            "topic /cam1/image, message 2",
            "image data holds 30 bytes, fewer than step * height = 8 * 6 = 48",
        ],
    );
}

#[test]
fn calibrate_camera_with_a_nan_or_degenerate_points() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(data("willson-tsai/ncc_cd.dat")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut f: Vec<String> = lines[2].split_whitespace().map(str::to_owned).collect();
    f[3] = "nan".into();
    lines[2] = f.join(" ");
    let p = dir.path().join("pts.dat");
    std::fs::write(&p, lines.join("\n")).unwrap();
    let sensor = data("star-i.toml");
    fails_saying(
        &[os("calibrate-camera"), os(&p), os("--sensor"), os(&sensor)],
        &["pts.dat:3: column 4 (`u`) is not finite"],
    );
    // A planar target for the non-coplanar method.
    fails_saying(
        &[
            os("calibrate-camera"),
            os(&data("willson-tsai/cc_cd.dat")),
            os("--sensor"),
            os(&sensor),
            os("--variant"),
            os("non-coplanar"),
        ],
        &["coplanar"],
    );
}

#[test]
fn attitude_with_a_nan_in_the_rig_names_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let mut rig = Rig::paper();
    rig.beams.alpha_rad = f64::NAN;
    let rig_path = dir.path().join("bad-rig.toml");
    std::fs::write(&rig_path, rig.to_toml()).unwrap();
    let rec = dir.path().join("rec.mcap");
    write_recording(&rec);
    fails_saying(
        &[
            os("attitude"),
            os(&rig_path),
            os(&rec),
            os("-o"),
            os(&dir.path().join("att.mcap")),
        ],
        &["bad-rig.toml", "beams.alpha_rad", "finite"],
    );
}

#[test]
fn calibrate_gyro_with_attitude_out_of_order_or_a_bad_option() {
    let dir = tempfile::tempdir().unwrap();
    let rig_path = dir.path().join("rig.toml");
    std::fs::write(&rig_path, Rig::paper().to_toml()).unwrap();
    let rec = dir.path().join("rec.mcap");
    write_recording(&rec);
    let att = dir.path().join("att.mcap");
    let mut w = RecordingWriter::create(&att, WriterOptions::default()).unwrap();
    for (k, s) in [0u64, 20, 10].into_iter().enumerate() {
        let mut covariance = [0.0; 36];
        for i in 0..6 {
            covariance[7 * i] = 1e-10;
        }
        let msg = PoseWithCovarianceStamped {
            header: header(T0 + s * MS, "world"),
            position: Vector3::default(),
            orientation: Quaternion::default(),
            covariance,
        };
        let t = T0 + k as u64 * MS;
        w.write_ros2(POSE_COVARIANCE_TOPIC, t, t, &msg).unwrap();
    }
    w.finish().unwrap();
    fails_saying(
        &[
            os("calibrate-gyro"),
            os(&rig_path),
            os(&rec),
            os("--attitude"),
            os(&att),
            os("--quiet"),
        ],
        &[
            "att.mcap",
            &format!("topic {POSE_COVARIANCE_TOPIC}, message 2"),
            "does not come after",
        ],
    );
    fails_saying(
        &[
            os("calibrate-gyro"),
            os(&rig_path),
            os(&rec),
            os("--attitude"),
            os(&att),
            os("--arw"),
            os("nan"),
        ],
        &["--arw NaN", "finite"],
    );
    fails_saying(
        &[
            os("calibrate-gyro"),
            os(&rig_path),
            os(&rec),
            os("--attitude"),
            os(&att),
            os("--max-time-offset-s"),
            os("-2"),
        ],
        &["--max-time-offset-s is -2", "finite and >= 0"],
    );
}
