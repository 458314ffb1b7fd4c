//! # gyrocal-fuzz
//!
//! The fuzzing harnesses: each takes arbitrary bytes, turns them into the input of one family
//! of entry points and checks what the result must satisfy. A harness never returns an error:
//! a rejected input is fine, a panic (in the code under test or in a failed invariant) is the
//! finding. The same functions run under libFuzzer (`fuzz/`, `cargo +nightly fuzz run TARGET`)
//! and over the kept corpus and every crash found, in this crate's tests, so a crash once found
//! stays fixed.
//!
//! - [`recording`]: MCAP files (the reader, its index and linear fallback, every message decoded
//!   and every image converted to grey) and single message payloads (ROS 2 CDR, Foxglove
//!   protobuf and JSON, PNG and JPEG data).
//! - [`text_inputs`]: the rig TOML (with its round trip through [`Rig::to_toml`]), camera
//!   calibration JSON, sensor descriptions, point files and marker lists.
//! - [`estimators`]: Tsai calibration, triangulation, attitude, spot detection and the gyro
//!   fit, on data drawn both near a consistent geometry (to reach the solvers' inner loops) and
//!   anywhere in `f64` (NaN, infinities, subnormals, huge values).

use std::io::Write;
use std::path::{Path, PathBuf};

use gyrocal_core::attitude::{self, AttitudeOptions, BeamGeometry, Method, SpotFrame};
use gyrocal_core::calibration::{self, CalibrationOptions, Variant};
use gyrocal_core::camera::{Camera, Sensor};
use gyrocal_core::gyro::{self, AttitudeSample, GyroFitOptions, GyroSample, Terms};
use gyrocal_core::spot::{self, DetectOptions, ImageView, PixelFormat, Run};
use gyrocal_core::triangulation::{self, Observation, Plane, TriangulationOptions};
use gyrocal_io::files::rig::Rig;
use gyrocal_mcap::{
    self, Decodable, DecodeLimits, Decoded, MessageFilter, MessageType, ReadOptions, Recording,
    WireFormat,
};
use nalgebra::{Matrix2, Matrix3, Rotation3, Vector2, Vector3};

/// A reader of fuzzer bytes: every read succeeds (zeros once the input is used up), so any
/// input is a valid draw.
#[derive(Debug)]
pub struct Draw<'a> {
    data: &'a [u8],
}

impl<'a> Draw<'a> {
    /// Draws from `data`.
    pub fn new(data: &'a [u8]) -> Self {
        Draw { data }
    }

    /// Bytes not yet drawn.
    pub fn remaining(&self) -> usize {
        self.data.len()
    }

    /// Takes up to `n` bytes.
    pub fn bytes(&mut self, n: usize) -> &'a [u8] {
        let (head, tail) = self.data.split_at(n.min(self.data.len()));
        self.data = tail;
        head
    }

    /// The rest of the input.
    pub fn rest(&mut self) -> &'a [u8] {
        let r = self.data;
        self.data = &[];
        r
    }

    /// One byte.
    pub fn u8(&mut self) -> u8 {
        self.bytes(1).first().copied().unwrap_or(0)
    }

    /// A little-endian u16.
    pub fn u16(&mut self) -> u16 {
        let b = self.bytes(2);
        let mut a = [0u8; 2];
        a[..b.len()].copy_from_slice(b);
        u16::from_le_bytes(a)
    }

    /// A little-endian u64.
    pub fn u64(&mut self) -> u64 {
        let b = self.bytes(8);
        let mut a = [0u8; 8];
        a[..b.len()].copy_from_slice(b);
        u64::from_le_bytes(a)
    }

    /// A number in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        self.u16() as usize % n
    }

    /// A boolean.
    pub fn bool(&mut self) -> bool {
        self.u8() & 1 == 1
    }

    /// A value near `typical` (within `span` of it) most of the time; otherwise any `f64`
    /// bit pattern or one of the values that break numeric code.
    pub fn f64_near(&mut self, typical: f64, span: f64) -> f64 {
        match self.u8() {
            0..=5 => f64::from_bits(self.u64()),
            6..=11 => {
                const SPECIAL: [f64; 8] = [
                    0.0,
                    -0.0,
                    f64::NAN,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::MIN_POSITIVE,
                    f64::MAX,
                    1e-300,
                ];
                SPECIAL[self.below(SPECIAL.len())]
            }
            _ => typical + span * (self.u16() as i16 as f64 / 32768.0),
        }
    }

    /// A small perturbation (`scale` times a value in [-1, 1)), zero a quarter of the time.
    pub fn noise(&mut self, scale: f64) -> f64 {
        let v = self.u16();
        if v & 3 == 0 {
            0.0
        } else {
            scale * ((v as i16) as f64 / 32768.0)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Recordings
// ---------------------------------------------------------------------------------------------

/// Limits small enough that a fuzzer's input cannot make the decoders allocate much.
fn small_limits() -> DecodeLimits {
    DecodeLimits {
        max_width: 4096,
        max_height: 4096,
        max_alloc_bytes: 64 << 20,
    }
}

/// A file of this process to hand the reader (it reads files, not buffers, so that memory stays
/// bounded whatever a recording's size).
fn scratch_file(name: &str) -> PathBuf {
    let dir = std::env::temp_dir();
    let thread = format!("{:?}", std::thread::current().id());
    let thread: String = thread.chars().filter(char::is_ascii_digit).collect();
    dir.join(format!(
        "gyrocal-fuzz-{}-{thread}-{name}",
        std::process::id()
    ))
}

/// The message payloads [`recording`] decodes, by the index its second byte selects.
pub const PAYLOAD_KINDS: [(MessageType, WireFormat); 8] = [
    (MessageType::Image, WireFormat::Ros2Cdr),
    (MessageType::CompressedImage, WireFormat::Ros2Cdr),
    (MessageType::Imu, WireFormat::Ros2Cdr),
    (MessageType::CameraInfo, WireFormat::Ros2Cdr),
    (MessageType::Image, WireFormat::FoxgloveProtobuf),
    (MessageType::CompressedImage, WireFormat::FoxgloveProtobuf),
    (MessageType::Image, WireFormat::FoxgloveJson),
    (MessageType::CompressedImage, WireFormat::FoxgloveJson),
];

/// The first byte chooses: even, the rest is an MCAP file; odd, a single message payload whose
/// type and encoding the second byte chooses.
pub fn recording(data: &[u8]) {
    let mut d = Draw::new(data);
    if d.u8().is_multiple_of(2) {
        mcap_file(d.rest());
    } else {
        let (message_type, wire) = PAYLOAD_KINDS[d.u8() as usize % PAYLOAD_KINDS.len()];
        payload(Decodable { message_type, wire }, d.rest());
    }
}

fn payload(what: Decodable, bytes: &[u8]) {
    let Ok(decoded) =
        gyrocal_mcap::decode_bytes(what, &gyrocal_mcap::Bytes::copy_from_slice(bytes))
    else {
        return;
    };
    check_decoded(&decoded);
}

fn check_decoded(decoded: &Decoded) {
    match decoded {
        Decoded::Image(img) => {
            if let Ok(grey) = img.to_grey() {
                check_grey(&grey);
            }
        }
        Decoded::CompressedImage(img) => {
            if let Ok(grey) = img.to_grey(&small_limits()) {
                check_grey(&grey);
            }
        }
        Decoded::Imu(_) | Decoded::CameraInfo(_) => {}
    }
}

fn check_grey(grey: &gyrocal_mcap::GreyImage) {
    let (w, h) = (grey.width() as usize, grey.height() as usize);
    let n = match grey {
        gyrocal_mcap::GreyImage::Mono8 { pixels, .. } => pixels.len(),
        gyrocal_mcap::GreyImage::Mono16 { pixels, .. } => pixels.len(),
    };
    assert_eq!(n, w * h, "grey image of {w} x {h} holds {n} pixels");
    assert!(grey.view().is_ok(), "grey image of {w} x {h} has no view");
}

fn mcap_file(bytes: &[u8]) {
    let path = scratch_file("recording.mcap");
    if write_scratch(&path, bytes).is_err() {
        return;
    }
    read_recording(&path, bytes.len());
    let _ = std::fs::remove_file(&path);
}

fn write_scratch(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    f.write_all(bytes)
}

fn read_recording(path: &Path, file_len: usize) {
    let options = ReadOptions {
        max_record_bytes: 16 << 20,
    };
    let Ok(rec) = Recording::open_with(path, options) else {
        return;
    };
    for c in rec.chunks() {
        assert!(
            c.offset.saturating_add(c.length) <= file_len as u64,
            "chunk at {} of {} bytes beyond the file's {file_len} bytes",
            c.offset,
            c.length
        );
    }
    let _ = rec.summary();
    let mut read = 0usize;
    let mut failed = 0usize;
    let mut topics = Vec::new();
    if let Ok(messages) = rec.messages(&MessageFilter::all()) {
        for m in messages {
            let Ok(m) = m else {
                failed += 1;
                continue;
            };
            read += 1;
            if topics.len() < 4 && !topics.iter().any(|t: &String| t == m.topic()) {
                topics.push(m.topic().to_owned());
            }
            if let Ok(decoded) = gyrocal_mcap::decode(&m) {
                check_decoded(&decoded);
            }
            let _ = gyrocal_mcap::decode_grey(&m, &small_limits());
        }
    }
    // A subset read (one topic, a time window) of an intact file must not find more than the
    // whole. (After a damaged chunk the whole read stops where a subset may skip it.)
    if let (Some(topic), 0) = (topics.first(), failed) {
        let filter = MessageFilter::all()
            .topic(topic.clone())
            .start(1)
            .end(u64::MAX / 2);
        if let Ok(messages) = rec.messages(&filter) {
            let n = messages.filter(Result::is_ok).count();
            assert!(
                n <= read,
                "topic {topic:?} gave {n} messages, the whole file {read}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Text inputs
// ---------------------------------------------------------------------------------------------

/// The first byte chooses the parser; the rest is the text (lossily decoded as UTF-8).
pub fn text_inputs(data: &[u8]) {
    let mut d = Draw::new(data);
    let which = d.u8() % 5;
    let text = String::from_utf8_lossy(d.rest());
    let path = Path::new("fuzz-input");
    match which {
        0 => rig(&text),
        1 => {
            if let Ok(c) = gyrocal_io::CameraFile::from_json(&text, path) {
                // What was accepted is a valid camera.
                assert!(
                    c.camera.validate().is_ok(),
                    "accepted camera file fails validation"
                );
            }
        }
        2 => {
            let _ = gyrocal_io::files::sensor_file::parse_sensor(&text, path);
        }
        3 => {
            if let Ok(points) = gyrocal_io::files::points::parse_points(&text, path) {
                assert!(
                    points.world.iter().flatten().all(|v| v.is_finite())
                        && points.image.iter().flatten().all(|v| v.is_finite()),
                    "a point file was accepted with a non-finite value"
                );
            }
        }
        _ => {
            if let Ok(markers) = gyrocal_io::files::rig::parse_markers(&text) {
                assert!(
                    markers
                        .iter()
                        .all(|m| m.world_mm.iter().all(|v| v.is_finite())),
                    "a marker list was accepted with a non-finite position"
                );
            }
        }
    }
}

/// The rig TOML: what parses has validated, and its own TOML reads back to the same rig.
fn rig(text: &str) {
    // Referenced files are resolved in an empty directory, so they are never found: the
    // fuzzer cannot make the parser read the machine's files.
    let base = scratch_file("no-such-dir");
    let Ok(rig) = Rig::parse(text, Path::new("fuzz.rig.toml"), Some(&base)) else {
        return;
    };
    assert!(rig.validate(Path::new("fuzz.rig.toml")).is_ok());
    let again = rig.to_toml();
    let back = Rig::parse(&again, Path::new("again.rig.toml"), None)
        .unwrap_or_else(|e| panic!("a rig's own TOML does not read back: {e}\n{again}"));
    assert_eq!(back.to_toml(), again, "rig TOML round trip changed the rig");
}

// ---------------------------------------------------------------------------------------------
// Estimators
// ---------------------------------------------------------------------------------------------

/// The first byte chooses the estimator.
pub fn estimators(data: &[u8]) {
    let mut d = Draw::new(data);
    match d.u8() % 5 {
        0 => tsai(&mut d),
        1 => triangulate(&mut d),
        2 => pose(&mut d),
        3 => detect(&mut d),
        _ => gyro_fit(&mut d),
    }
}

fn sensor(d: &mut Draw<'_>) -> Sensor {
    if d.u8() < 240 {
        Sensor {
            ncx: 640.0,
            nfx: 640.0,
            dx: 0.0074,
            dy: 0.0074,
            width: 640,
            height: 512,
        }
    } else {
        Sensor {
            ncx: d.f64_near(640.0, 600.0),
            nfx: d.f64_near(640.0, 600.0),
            dx: d.f64_near(0.0074, 0.007),
            dy: d.f64_near(0.0074, 0.007),
            width: d.u16() as u32,
            height: d.u16() as u32,
        }
    }
}

/// A camera about 3 m from the origin looking at it, with drawn intrinsics and pose.
fn camera(d: &mut Draw<'_>, sensor: Sensor) -> Camera {
    let yaw = d.f64_near(0.0, 1.0);
    let pitch = d.f64_near(0.0, 0.5);
    let roll = d.f64_near(0.0, 0.5);
    Camera {
        sensor,
        f: d.f64_near(12.0, 10.0),
        kappa1: d.f64_near(0.0, 1e-3),
        cx: d.f64_near(320.0, 50.0),
        cy: d.f64_near(256.0, 50.0),
        sx: d.f64_near(1.0, 0.01),
        rotation: *Rotation3::from_euler_angles(roll, pitch, yaw).matrix(),
        translation: Vector3::new(
            d.f64_near(0.0, 500.0),
            d.f64_near(0.0, 500.0),
            d.f64_near(3000.0, 2000.0),
        ),
    }
}

fn finite3(m: &Matrix3<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
}

fn tsai(d: &mut Draw<'_>) {
    let sensor = sensor(d);
    let truth = camera(d, sensor);
    let n = d.below(80);
    let flat = d.bool();
    let mut world = Vec::with_capacity(n);
    let mut image = Vec::with_capacity(n);
    for _ in 0..n {
        let w = [
            d.f64_near(0.0, 800.0),
            d.f64_near(0.0, 600.0),
            if flat { 0.0 } else { d.f64_near(0.0, 300.0) },
        ];
        let p = match truth.project(&Vector3::from(w)) {
            Ok(p) => [p.x + d.noise(0.5), p.y + d.noise(0.5)],
            Err(_) => [d.f64_near(320.0, 320.0), d.f64_near(256.0, 256.0)],
        };
        world.push(w);
        image.push(p);
    }
    let options = CalibrationOptions {
        variant: match d.u8() % 3 {
            0 => None,
            1 => Some(Variant::NonCoplanar),
            _ => Some(Variant::Coplanar),
        },
        max_iterations: 1 + d.below(60) as u32,
        recentre_origin: d.bool(),
        ..CalibrationOptions::default()
    };
    let Ok(cal) = calibration::calibrate_tsai(&world, &image, &sensor, &options) else {
        return;
    };
    let c = &cal.camera;
    assert!(
        [c.f, c.kappa1, c.cx, c.cy, c.sx]
            .iter()
            .all(|v| v.is_finite())
            && finite3(&c.rotation)
            && c.translation.iter().all(|v| v.is_finite()),
        "calibration returned a non-finite camera: {c:?}"
    );
    assert!(cal.stats.rms_px.is_finite() && cal.stats.rms_px >= 0.0);
    // Standard deviations are never negative (NaN is allowed only where the fit had no
    // redundancy to estimate the noise from).
    let s = cal.std();
    for v in [
        s.f, s.kappa1, s.cx, s.cy, s.sx, s.tx, s.ty, s.tz, s.rx, s.ry, s.rz,
    ] {
        assert!(!(v < 0.0), "negative standard deviation: {s:?}");
    }
    assert!(cal.n_points <= n && cal.n_rejected <= cal.n_points);
}

fn triangulate(d: &mut Draw<'_>) {
    let sensor = sensor(d);
    let n = 1 + d.below(4);
    let cams: Vec<Camera> = (0..n).map(|_| camera(d, sensor)).collect();
    let point = Vector3::new(
        d.f64_near(0.0, 300.0),
        d.f64_near(0.0, 300.0),
        d.f64_near(0.0, 300.0),
    );
    let obs: Vec<Observation<'_>> = cams
        .iter()
        .map(|c| {
            let p = c
                .project(&point)
                .unwrap_or_else(|_| Vector2::new(d.f64_near(320.0, 320.0), d.f64_near(0.0, 1.0)));
            let o = Observation::new(c, p + Vector2::new(d.noise(1.0), d.noise(1.0)));
            if d.bool() {
                let s = d.f64_near(0.01, 0.01);
                o.with_covariance(Matrix2::new(s, d.noise(0.005), d.noise(0.005), s))
            } else {
                o
            }
        })
        .collect();
    let options = TriangulationOptions {
        sigma_px: d.f64_near(0.1, 0.1),
        plane: d.bool().then(|| {
            Plane::new(
                Vector3::new(d.f64_near(0.0, 10.0), 0.0, 0.0),
                Vector3::new(d.f64_near(1.0, 1.0), d.noise(1.0), d.noise(1.0)),
            )
        }),
        max_iterations: 1 + d.below(30) as u32,
        ..TriangulationOptions::default()
    };
    if let Ok(p) = triangulation::triangulate_linear_with(&obs, &options) {
        assert!(
            p.iter().all(|v| v.is_finite()),
            "linear triangulation gave {p}"
        );
    }
    if let Ok(t) = triangulation::triangulate_optimal(&obs, &options) {
        assert!(
            t.point.iter().all(|v| v.is_finite()),
            "optimal point {}",
            t.point
        );
        assert!(
            finite3(&t.covariance),
            "optimal covariance {}",
            t.covariance
        );
        for i in 0..3 {
            assert!(
                t.covariance[(i, i)] >= 0.0,
                "negative variance {}",
                t.covariance
            );
        }
    }
}

fn pose(d: &mut Draw<'_>) {
    let geometry = if d.u8() < 230 {
        BeamGeometry::paper()
    } else {
        BeamGeometry {
            alpha: d.f64_near(0.1, 0.2),
            beta: d.f64_near(-0.1, 0.2),
        }
    };
    let b = attitude::euler_to_matrix(
        d.f64_near(0.0, 0.8),
        d.f64_near(0.0, 0.5),
        d.f64_near(0.0, 0.7),
    );
    let origin = Vector3::new(d.noise(500.0), d.noise(500.0), d.noise(500.0));
    let h = d.f64_near(100.0, 100.0);
    let mut spots = match attitude::screen_spots(&b, &origin, h, &geometry, 3500.0) {
        Ok(s) => s,
        Err(_) => [Vector3::zeros(); 4],
    };
    for s in &mut spots {
        for v in s.iter_mut() {
            *v += d.noise(5.0);
        }
        if d.u8() == 255 {
            s.x = d.f64_near(0.0, 1e4);
        }
    }
    let sigma = d.f64_near(0.5, 0.5);
    let frame = SpotFrame::isotropic(spots, sigma);
    let options = AttitudeOptions {
        geometry,
        method: if d.bool() {
            Method::Optimal
        } else {
            Method::Paper
        },
        separation_mm: d.bool().then(|| d.f64_near(100.0, 100.0)),
        max_iterations: 1 + d.below(60) as u32,
        ..AttitudeOptions::default()
    };
    if let Ok(e) = attitude::estimate_attitude(&frame, &options) {
        assert!(
            e.angles().iter().all(|v| v.is_finite()) && finite3(&e.matrix),
            "attitude {e:?}"
        );
        assert!(e.pitch.abs() <= core::f64::consts::FRAC_PI_2 + 1e-12);
        assert!(finite3(&e.rotation_covariance), "covariance {e:?}");
        let r = e.matrix.transpose() * e.matrix - Matrix3::identity();
        assert!(
            r.amax() < 1e-9,
            "attitude matrix not a rotation: {}",
            e.matrix
        );
    }
    if let Ok(p) = attitude::estimate_pose(&frame, &options) {
        assert!(
            p.position.origin.iter().all(|v| v.is_finite()),
            "pose {p:?}"
        );
    }
}

fn detect(d: &mut Draw<'_>) {
    let width = d.below(300);
    let height = d.below(300);
    let stride = width + d.below(4);
    let format = match d.u8() % 4 {
        0 | 1 => PixelFormat::U8,
        2 => PixelFormat::U16Le,
        _ => PixelFormat::U16Be,
    };
    let options = DetectOptions {
        threshold: if d.bool() {
            spot::Threshold::Sigma(d.f64_near(5.0, 5.0))
        } else {
            spot::Threshold::Absolute(d.f64_near(50.0, 50.0))
        },
        centroid: if d.bool() {
            spot::CentroidMethod::GaussianFit
        } else {
            spot::CentroidMethod::Moments
        },
        min_area_px: d.below(10) as u32,
        max_area_px: d.below(5000) as u32,
        border_margin_px: d.below(4) as u32,
        // A known speckle, out of its range too (then an option error, never a panic).
        speckle: d.bool().then(|| spot::Speckle {
            contrast: d.f64_near(0.5, 1.0),
            grain_px: d.f64_near(1.0, 1.5),
        }),
        ..DetectOptions::default()
    };
    let mut runs = vec![Run::default(); d.below(4096)];
    let mut spots = vec![spot::Spot::default(); d.below(8)];
    let mut rejected = vec![spot::RejectedCandidate::default(); d.below(8)];
    let pixels = d.rest();
    let Ok(view) = ImageView::new_u16_bytes(pixels, format, width, height, stride) else {
        return;
    };
    let Ok(det) = spot::detect_spots(&view, &options, &mut runs, &mut spots, &mut rejected) else {
        return;
    };
    assert!(det.spots_written <= spots.len() && det.spots_written <= det.spots_found);
    assert!(det.rejected_written <= rejected.len());
    for s in &spots[..det.spots_written] {
        let (x, y) = (s.centroid.x, s.centroid.y);
        assert!(
            x >= -0.5 && y >= -0.5 && x <= width as f64 - 0.5 && y <= height as f64 - 0.5,
            "spot at ({x}, {y}) outside the {width} x {height} image"
        );
        assert!(s.covariance.iter().all(|v| v.is_finite()), "spot {s:?}");
        assert!(
            s.covariance[(0, 0)] >= 0.0 && s.covariance[(1, 1)] >= 0.0,
            "spot {s:?}"
        );
    }
}

fn gyro_fit(d: &mut Draw<'_>) {
    let m = d.below(40);
    let rate = d.f64_near(100.0, 90.0);
    let (a, w) = (d.f64_near(0.3, 0.3), d.f64_near(1.0, 1.0));
    let mut att = Vec::with_capacity(m);
    for i in 0..m {
        let t = i as f64 / rate + d.noise(1e-3);
        let angles = [
            a * (w * t).sin(),
            0.5 * a * (0.7 * w * t).cos(),
            0.2 * a * t,
        ];
        let s = d.f64_near(1e-4, 1e-4);
        att.push(AttitudeSample {
            t_s: if d.u8() == 255 {
                d.f64_near(t, 10.0)
            } else {
                t
            },
            matrix: attitude::euler_to_matrix(angles[0], angles[1], angles[2]),
            covariance: Matrix3::from_diagonal_element(s * s),
        });
    }
    let k = d.below(160);
    let gyro_rate = d.f64_near(400.0, 350.0);
    let scale = d.f64_near(1.0, 0.1);
    let mut samples = Vec::with_capacity(k);
    for i in 0..k {
        let t = i as f64 / gyro_rate;
        let raw = Vector3::new(
            scale * a * w * (w * t).cos() + d.noise(0.01),
            d.noise(0.5),
            0.2 * a + d.noise(0.01),
        );
        samples.push(GyroSample {
            t_s: if d.u8() == 255 {
                d.f64_near(t, 10.0)
            } else {
                t
            },
            raw: if d.u8() == 255 {
                Vector3::new(d.f64_near(0.0, 1.0), 0.0, 0.0)
            } else {
                raw
            },
            invalid: d.u8() == 255,
        });
    }
    let mut terms = Terms::STATIC;
    if d.bool() {
        terms = Terms::ALL;
    }
    let options = GyroFitOptions {
        terms,
        rate_noise_psd: d.bool().then(|| d.f64_near(1e-6, 1e-6)),
        max_time_offset_s: Some(d.f64_near(0.05, 0.05)),
        max_iterations: 1 + d.below(20) as u32,
        ..GyroFitOptions::default()
    };
    let Ok(fit) = gyro::calibrate_gyro(&att, &samples, &options) else {
        return;
    };
    let v = fit.model.to_vector();
    assert!(
        v.iter().all(|x| x.is_finite()),
        "gyro model {:?}",
        fit.model
    );
    assert!(
        fit.covariance.iter().all(|x| x.is_finite()),
        "gyro covariance"
    );
    assert!(fit.rate_noise_psd.is_finite() && fit.rate_noise_psd >= 0.0);
    assert!(fit.residual_rms_rad.is_finite());
    assert!(fit.intervals + fit.intervals_skipped <= m.saturating_sub(1));
}
