//! The rig simulator: a recording of camera images (calibration markers, then laser spots on
//! the screens) from a known motion, and a truth file beside it. See `docs/simulator.md`.
//!
//! - [`Motion`] is the model's smooth irregular motion; [`Motion::state`] gives the attitude,
//!   the body rate and the position at any time, analytically.
//! - [`beam_spots`] intersects the beams with the rig's screens.
//! - [`render_camera_image`] renders what one camera sees (perspective-stretched Gaussian blobs
//!   with background, shot and read noise, quantisation and saturation).
//! - [`simulate`] writes the MCAP recording and the truth JSON.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::camera::Camera;
use gyrocal_core::spot::{NoiseDraw, SensorModel, SimSpot, render_spots};
use nalgebra::{Matrix2, Matrix3, Rotation3, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::camera_file::{CAMERA_FORMAT, CameraFile};
use crate::recording::{
    ChunkCompression, Header, Image, ImageError, RecordingError, RecordingWriter, Time,
    WriterOptions,
};
use crate::rig::{Rig, ScreenId};
use crate::write::{WriteError, write_atomic};

/// The format tag of truth files.
pub const TRUTH_FORMAT: &str = "gyrocal-sim-truth/1";
/// Schema name of the lit-marker messages.
pub const LIT_MARKER_SCHEMA: &str = "gyrocal.LitMarker";
/// JSON Schema of the lit-marker messages.
pub const LIT_MARKER_JSON_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "gyrocal.LitMarker",
  "description": "The calibration marker lit in one camera frame",
  "type": "object",
  "properties": {
    "stamp_ns": {"type": "integer", "minimum": 0, "description": "Frame time, camera clock (ns)"},
    "marker_id": {"type": "integer", "minimum": 0, "description": "Id of the lit marker in the rig file"}
  },
  "required": ["stamp_ns", "marker_id"],
  "additionalProperties": false
}"#;

/// The message on the rig's marker topic in each calibration frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LitMarker {
    /// Frame time on the camera clock (ns).
    pub stamp_ns: u64,
    /// The lit marker.
    pub marker_id: u32,
}

/// Chunk compression of the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// Zstandard.
    Zstd,
    /// LZ4.
    Lz4,
    /// Uncompressed chunks.
    None,
}

/// Parameters of the motion model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionOptions {
    /// Largest |yaw| (rad).
    pub yaw_rad: f64,
    /// Largest |pitch| (rad).
    pub pitch_rad: f64,
    /// Largest |roll| (rad).
    pub roll_rad: f64,
    /// Largest sway of the origin along each world axis (mm).
    pub sway_mm: f64,
    /// Sinusoids per angle and per position axis.
    pub terms: u32,
    /// Lowest frequency (Hz).
    pub min_hz: f64,
    /// Highest frequency (Hz).
    pub max_hz: f64,
    /// Mean position of the model's origin (mm).
    pub centre_mm: [f64; 3],
}

impl Default for MotionOptions {
    /// The paper's ranges (yaw +-45, pitch +-30, roll +-40 deg), 50 mm sway, 3 terms of
    /// 0.05-0.5 Hz, centred at the world origin.
    fn default() -> Self {
        MotionOptions {
            yaw_rad: 45f64.to_radians(),
            pitch_rad: 30f64.to_radians(),
            roll_rad: 40f64.to_radians(),
            sway_mm: 50.0,
            terms: 3,
            min_hz: 0.05,
            max_hz: 0.5,
            centre_mm: [0.0; 3],
        }
    }
}

/// Simulation options.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimOptions {
    /// Seed of every random choice (motion and noise).
    pub seed: u64,
    /// Length of the spot sequence (s), after the calibration sequence.
    pub duration_s: f64,
    /// Camera frame rate (Hz); all cameras are synchronous.
    pub rate_hz: f64,
    /// Camera-clock time of the first frame (ns).
    pub start_time_ns: u64,
    /// Frames each marker stays lit in the calibration sequence (0: no calibration sequence).
    pub frames_per_marker: u32,
    /// Bits per pixel, 8 (`mono8`) or 16 (`mono16`).
    pub bit_depth: u8,
    /// Shot and read noise on (off: every pixel is its expected value, rounded).
    pub noise: bool,
    /// Charge at full scale (electrons); the gain is `full_well_e / (2^bit_depth - 1)`.
    pub full_well_e: f64,
    /// Background (screen illumination), electrons per pixel.
    pub background_e: f64,
    /// Read noise (electrons RMS).
    pub read_noise_e: f64,
    /// Offset of every pixel (electrons equivalent).
    pub black_level_e: f64,
    /// Standard deviation of a laser spot on the screen, per axis of the screen (mm).
    pub spot_sigma_mm: f64,
    /// Total signal of a spot in an image (electrons).
    pub spot_electrons: f64,
    /// Standard deviation of a lit marker, isotropic in 3D (mm).
    pub marker_sigma_mm: f64,
    /// Total signal of a lit marker in an image (electrons).
    pub marker_electrons: f64,
    /// The beams' separation (mm); the rig's if absent, else 0.
    pub separation_mm: Option<f64>,
    /// Chunk compression.
    pub compression: Compression,
    /// The motion model.
    pub motion: MotionOptions,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            seed: 1,
            duration_s: 10.0,
            rate_hz: 200.0,
            start_time_ns: 1_000_000_000,
            frames_per_marker: 1,
            bit_depth: 8,
            noise: true,
            full_well_e: 20_000.0,
            background_e: 1_000.0,
            read_noise_e: 15.0,
            black_level_e: 400.0,
            spot_sigma_mm: 8.0,
            spot_electrons: 120_000.0,
            marker_sigma_mm: 10.0,
            marker_electrons: 150_000.0,
            separation_mm: None,
            compression: Compression::Zstd,
            motion: MotionOptions::default(),
        }
    }
}

impl SimOptions {
    /// The sensor model at this bit depth.
    pub fn sensor_model(&self) -> SensorModel {
        let full = if self.bit_depth == 16 { u16::MAX } else { 255 };
        let gain = self.full_well_e / f64::from(full);
        SensorModel {
            gain_e_per_dn: gain,
            read_noise_e: self.read_noise_e,
            background_e: self.background_e,
            black_level_dn: self.black_level_e / gain,
            full_scale_dn: full,
        }
    }

    /// Checks every option; errors name the option.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, problem: String| {
            Err(SimError::Options {
                field: field.into(),
                problem,
            })
        };
        let pos = [
            ("duration_s", self.duration_s),
            ("rate_hz", self.rate_hz),
            ("full_well_e", self.full_well_e),
            ("spot_sigma_mm", self.spot_sigma_mm),
            ("marker_sigma_mm", self.marker_sigma_mm),
            ("motion.min_hz", self.motion.min_hz),
            ("motion.max_hz", self.motion.max_hz),
        ];
        for (f, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, format!("{v} must be finite and positive"));
            }
        }
        let nonneg = [
            ("background_e", self.background_e),
            ("read_noise_e", self.read_noise_e),
            ("black_level_e", self.black_level_e),
            ("spot_electrons", self.spot_electrons),
            ("marker_electrons", self.marker_electrons),
            ("motion.yaw_rad", self.motion.yaw_rad),
            ("motion.pitch_rad", self.motion.pitch_rad),
            ("motion.roll_rad", self.motion.roll_rad),
            ("motion.sway_mm", self.motion.sway_mm),
        ];
        for (f, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, format!("{v} must be finite and >= 0"));
            }
        }
        if self.bit_depth != 8 && self.bit_depth != 16 {
            return bad("bit_depth", format!("{} is not 8 or 16", self.bit_depth));
        }
        if self.motion.min_hz > self.motion.max_hz {
            return bad("motion.min_hz", "exceeds motion.max_hz".into());
        }
        if self.motion.terms == 0 {
            return bad("motion.terms", "must be at least 1".into());
        }
        if self.motion.pitch_rad >= std::f64::consts::FRAC_PI_2 {
            return bad(
                "motion.pitch_rad",
                "must stay below pi/2 (gimbal lock)".into(),
            );
        }
        if !self.motion.centre_mm.iter().all(|v| v.is_finite()) {
            return bad("motion.centre_mm", "not finite".into());
        }
        if let Some(s) = self.separation_mm
            && !s.is_finite()
        {
            return bad("separation_mm", "not finite".into());
        }
        if self.duration_s * self.rate_hz > 1e8 {
            return bad("duration_s", "more than 1e8 frames".into());
        }
        Ok(())
    }
}

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// An option is out of range.
    #[error("simulation option `{field}`: {problem}")]
    Options {
        /// The option.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// The rig cannot be simulated.
    #[error("rig: {0}")]
    Rig(String),
    /// Writing the recording failed.
    #[error(transparent)]
    Recording(Box<RecordingError>),
    /// Writing the truth file failed.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// An image could not be built.
    #[error("image: {0}")]
    Image(#[from] ImageError),
}

impl From<RecordingError> for SimError {
    fn from(e: RecordingError) -> Self {
        SimError::Recording(Box::new(e))
    }
}

// ---------------------------------------------------------------------------------------------
// Motion
// ---------------------------------------------------------------------------------------------

/// One sinusoid, `amplitude sin(2 pi frequency_hz t + phase_rad)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Term {
    /// Amplitude (rad or mm).
    pub amplitude: f64,
    /// Frequency (Hz).
    pub frequency_hz: f64,
    /// Phase (rad).
    pub phase_rad: f64,
}

fn sum_terms(terms: &[Term], t: f64) -> (f64, f64) {
    let tau = std::f64::consts::TAU;
    terms.iter().fold((0.0, 0.0), |(v, d), k| {
        let w = tau * k.frequency_hz;
        let a = w * t + k.phase_rad;
        (v + k.amplitude * a.sin(), d + k.amplitude * w * a.cos())
    })
}

/// The model's motion: yaw, pitch, roll and each coordinate of the origin are sums of
/// sinusoids (time `t` in seconds on the camera clock, from the first frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    /// Terms of yaw, pitch and roll (rad).
    pub angles: [Vec<Term>; 3],
    /// Terms of the origin's x, y and z offsets from `centre_mm` (mm).
    pub position: [Vec<Term>; 3],
    /// Mean position of the origin (mm).
    pub centre_mm: [f64; 3],
}

/// The model's state at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionState {
    /// Yaw, pitch, roll (rad), eq. (2).
    pub angles: [f64; 3],
    /// Their time derivatives (rad/s).
    pub angle_rates: [f64; 3],
    /// World-to-body matrix `B` (eq. 2).
    pub matrix: Matrix3<f64>,
    /// Angular rate in body axes (rad/s): `[w x] = -dB/dt B^T`, what an ideal gyro measures.
    pub rate_body: Vector3<f64>,
    /// The body origin in {W} (mm).
    pub origin: Vector3<f64>,
    /// Its velocity (mm/s).
    pub velocity: Vector3<f64>,
}

impl Motion {
    /// A random motion: per angle and axis, `terms` sinusoids with frequencies uniform in
    /// `[min_hz, max_hz]`, phases uniform, amplitudes uniform in `[0.5, 1]` scaled so that
    /// they sum to the range (which bounds the motion).
    pub fn random(options: &MotionOptions, rng: &mut impl Rng) -> Motion {
        let mut draw = |range: f64| -> Vec<Term> {
            let mut terms: Vec<Term> = (0..options.terms)
                .map(|_| Term {
                    amplitude: rng.random_range(0.5..=1.0),
                    frequency_hz: if options.max_hz > options.min_hz {
                        rng.random_range(options.min_hz..options.max_hz)
                    } else {
                        options.min_hz
                    },
                    phase_rad: rng.random_range(0.0..std::f64::consts::TAU),
                })
                .collect();
            let total: f64 = terms.iter().map(|t| t.amplitude).sum();
            for t in &mut terms {
                t.amplitude *= range / total;
            }
            terms
        };
        let angles = [
            draw(options.yaw_rad),
            draw(options.pitch_rad),
            draw(options.roll_rad),
        ];
        let position = [
            draw(options.sway_mm),
            draw(options.sway_mm),
            draw(options.sway_mm),
        ];
        Motion {
            angles,
            position,
            centre_mm: options.centre_mm,
        }
    }

    /// The state at time `t` (s).
    pub fn state(&self, t: f64) -> MotionState {
        let mut a = [0.0; 3];
        let mut da = [0.0; 3];
        for k in 0..3 {
            (a[k], da[k]) = sum_terms(&self.angles[k], t);
        }
        let mut o = Vector3::from(self.centre_mm);
        let mut v = Vector3::zeros();
        for k in 0..3 {
            let (p, dp) = sum_terms(&self.position[k], t);
            o[k] += p;
            v[k] = dp;
        }
        let [yaw, pitch, roll] = a;
        let matrix = euler_to_matrix(yaw, pitch, roll);
        // B^T = Rz(yaw) Rx(pitch) Ry(-roll) (docs/conventions.md); with R = B^T,
        // R^T dR/dt = [w x] gives w = Ry(-roll)^T (Rx(pitch)^T yaw' z + pitch' x) - roll' y.
        let ry: Matrix3<f64> = *Rotation3::from_axis_angle(&Vector3::y_axis(), -roll).matrix();
        let rx: Matrix3<f64> = *Rotation3::from_axis_angle(&Vector3::x_axis(), pitch).matrix();
        let rate_body = ry.transpose()
            * (rx.transpose() * Vector3::z() * da[0] + Vector3::x() * da[1])
            - Vector3::y() * da[2];
        MotionState {
            angles: a,
            angle_rates: da,
            matrix,
            rate_body,
            origin: o,
            velocity: v,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry
// ---------------------------------------------------------------------------------------------

/// The four spots `[A1, A2, B1, B2]` (mm) where the beams of a model in `state` meet the planes
/// of the rig's screens (A1, B1 on screen 1), and whether each lies within its screen's extent.
/// Beam B passes through the origin, beam A through `origin + separation_mm z_d`. `None` for a
/// beam parallel to the screens.
pub fn beam_spots(
    rig: &Rig,
    state: &MotionState,
    separation_mm: f64,
) -> Option<([Vector3<f64>; 4], [bool; 4])> {
    let bt = state.matrix.transpose();
    let dirs = rig.beams.geometry().body_directions();
    let zd: Vector3<f64> = bt.column(2).into();
    let through = [state.origin + zd * separation_mm, state.origin];
    let mut spots = [Vector3::zeros(); 4];
    let mut inside = [false; 4];
    for i in 0..2 {
        let l = bt * dirs[i];
        for (j, screen) in [&rig.screen1, &rig.screen2].into_iter().enumerate() {
            let p = screen.intersect(&through[i], &l)?;
            spots[2 * i + j] = p;
            inside[2 * i + j] = screen.contains(&p);
        }
    }
    Some((spots, inside))
}

/// A Gaussian blob in the world: a laser spot (flat on a screen) or a lit marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centre (mm).
    pub centre_mm: Vector3<f64>,
    /// 3D covariance (mm^2); singular for a flat spot.
    pub covariance_mm2: Matrix3<f64>,
    /// Total signal in an image (electrons).
    pub electrons: f64,
}

/// A spot of standard deviation `sigma_mm` lying flat on a screen with axes `(h, v)`.
pub fn screen_blob(
    centre: Vector3<f64>,
    axes: (Vector3<f64>, Vector3<f64>),
    sigma_mm: f64,
    electrons: f64,
) -> Blob {
    let (h, v) = axes;
    Blob {
        centre_mm: centre,
        covariance_mm2: (h * h.transpose() + v * v.transpose()) * (sigma_mm * sigma_mm),
        electrons,
    }
}

/// Whether a pixel lies on the image (within half a pixel of the outer pixel centres).
pub fn in_image(camera: &Camera, p: &Vector2<f64>) -> bool {
    let (w, h) = (
        f64::from(camera.sensor.width),
        f64::from(camera.sensor.height),
    );
    p.x >= -0.5 && p.y >= -0.5 && p.x <= w - 0.5 && p.y <= h - 0.5
}

/// The ideal pixel of a world point in a camera, if it is in front of the camera, within the
/// lens model's field and on the image.
pub fn ideal_pixel(camera: &Camera, world: &Vector3<f64>) -> Option<Vector2<f64>> {
    camera.project(world).ok().filter(|p| in_image(camera, p))
}

/// The image ellipse of a blob: its 3D covariance pushed through the projection's Jacobian.
pub fn image_spot(camera: &Camera, blob: &Blob) -> Option<SimSpot> {
    let pc = camera.world_to_camera(&blob.centre_mm);
    let j = camera.project_with_jacobian(&pc).ok()?;
    let jw = j.d_camera_point * camera.rotation;
    let s: Matrix2<f64> = jw * blob.covariance_mm2 * jw.transpose();
    let (sxx, sxy, syy) = (s[(0, 0)], 0.5 * (s[(0, 1)] + s[(1, 0)]), s[(1, 1)]);
    let mean = 0.5 * (sxx + syy);
    let half = (0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy).sqrt();
    let major = (mean + half).max(0.0).sqrt().clamp(0.05, 1e3);
    let minor = (mean - half).max(0.0).sqrt().clamp(0.05, 1e3);
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let spot = SimSpot {
        u: j.pixel.x,
        v: j.pixel.y,
        sigma_major: major,
        sigma_minor: minor,
        angle,
        electrons: blob.electrons,
    };
    // Cull spots whose light cannot reach the image.
    let reach = 8.0 * major + 1.0;
    let (w, h) = (
        f64::from(camera.sensor.width),
        f64::from(camera.sensor.height),
    );
    (spot.u > -reach && spot.v > -reach && spot.u < w + reach && spot.v < h + reach).then_some(spot)
}

/// Pixels of one rendered image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pixels {
    /// 8-bit.
    U8(Vec<u8>),
    /// 16-bit.
    U16(Vec<u16>),
}

/// Renders the image of `blobs` in `camera` (row-major, `width x height`): each blob's image
/// ellipse (see [`image_spot`]) integrated over the pixels on the background, with shot and read
/// noise drawn from `rng` when `noise` (Poisson below a mean of 30 electrons, its Gaussian
/// approximation above), quantised at `bit_depth` bits and clamped at full scale (saturation).
/// Uses `gyrocal_core::spot::render_spots`.
pub fn render_camera_image(
    camera: &Camera,
    blobs: &[Blob],
    options: &SimOptions,
    rng: &mut StdRng,
) -> Pixels {
    let spots: Vec<SimSpot> = blobs.iter().filter_map(|b| image_spot(camera, b)).collect();
    let model = options.sensor_model();
    let read = model.read_noise_e;
    // Read noise is folded into the Poisson draw (one Gaussian variate per bright pixel).
    let quiet = SensorModel {
        read_noise_e: 0.0,
        ..model
    };
    let (w, h) = (camera.sensor.width as usize, camera.sensor.height as usize);
    let noise = options.noise;
    let mut draw = |d: NoiseDraw| -> f64 {
        match d {
            NoiseDraw::Poisson(mean) if !noise => mean,
            NoiseDraw::Poisson(mean) if mean < 30.0 => {
                let p = Poisson::new(mean.max(1e-12)).map_or(mean, |p| p.sample(rng));
                let n: f64 = StandardNormal.sample(rng);
                p + read * n
            }
            NoiseDraw::Poisson(mean) => {
                let n: f64 = StandardNormal.sample(rng);
                mean + (mean + read * read).sqrt() * n
            }
            NoiseDraw::StandardNormal => 0.0,
        }
    };
    if options.bit_depth == 16 {
        let mut buf = vec![0u16; w * h];
        render_spots(&mut buf, w, h, w, &spots, &quiet, &mut draw)
            .expect("validated spots and sensor");
        Pixels::U16(buf)
    } else {
        let mut buf = vec![0u8; w * h];
        render_spots(&mut buf, w, h, w, &spots, &quiet, &mut draw)
            .expect("validated spots and sensor");
        Pixels::U8(buf)
    }
}

/// The noise seed of camera `camera` in frame `frame` (SplitMix64 of the three), so every image
/// is reproducible on its own, whatever the order or threading.
pub fn frame_seed(seed: u64, frame: u64, camera: usize) -> u64 {
    let mut z = seed
        ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (camera as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

// ---------------------------------------------------------------------------------------------
// Truth
// ---------------------------------------------------------------------------------------------

/// A true camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthCamera {
    /// The rig's camera id.
    pub id: String,
    /// Its image topic.
    pub topic: String,
    /// The screen it watches.
    pub watches: ScreenId,
    /// The true camera (a gyrocal camera file).
    pub camera: CameraFile,
}

/// Truth of one calibration frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerFrameTruth {
    /// Frame index in the recording (0-based).
    pub frame: u64,
    /// Frame time, camera clock (ns).
    pub stamp_ns: u64,
    /// The lit marker.
    pub marker_id: u32,
    /// Its position (mm).
    pub marker_mm: [f64; 3],
    /// Ideal pixel of the marker in each camera that sees it (by camera id).
    pub pixels: BTreeMap<String, [f64; 2]>,
}

/// Truth of one spot frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpotFrameTruth {
    /// Frame index in the recording (0-based).
    pub frame: u64,
    /// Frame time, camera clock (ns).
    pub stamp_ns: u64,
    /// Time of the motion model (s): `(stamp_ns - start_time_ns) / 1e9`.
    pub t_s: f64,
    /// Yaw, pitch, roll (rad), eq. (2).
    pub angles_rad: [f64; 3],
    /// Body rate (rad/s) in body axes.
    pub rate_body_rad_s: [f64; 3],
    /// Body origin in {W} (mm).
    pub position_mm: [f64; 3],
    /// `[A1, A2, B1, B2]` on the screens' planes (mm).
    pub spots_mm: [[f64; 3]; 4],
    /// Whether each spot is within its screen (spots outside are not rendered).
    pub on_screen: [bool; 4],
    /// Per camera id, the ideal pixel of each spot (order `[A1, A2, B1, B2]`) it sees: on
    /// its screen, within the screen, and on the image; `null` otherwise.
    pub pixels: BTreeMap<String, [Option<[f64; 2]>; 4]>,
}

/// The truth file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Truth {
    /// Always [`TRUTH_FORMAT`].
    pub format: String,
    /// The seed.
    pub seed: u64,
    /// The options.
    pub options: SimOptions,
    /// The rig (markers inline, no file references or camera models).
    pub rig: Rig,
    /// The true cameras, in the rig's order.
    pub cameras: Vec<TruthCamera>,
    /// The beams' separation used (mm).
    pub separation_mm: f64,
    /// The motion (evaluate with [`Motion::state`] at `t_s`).
    pub motion: Motion,
    /// Name of the recording file.
    pub recording: String,
    /// The calibration frames.
    pub calibration_frames: Vec<MarkerFrameTruth>,
    /// The spot frames.
    pub frames: Vec<SpotFrameTruth>,
}

/// Progress of a simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Frames written.
    pub frames_done: u64,
    /// Frames in all.
    pub frames_total: u64,
    /// Camera time of the last frame written, from the first frame (s).
    pub sim_time_s: f64,
}

fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Simulates `rig` (each camera needs its true model, [`crate::rig::RigCamera::model`]) and
/// writes the recording to `recording` and the truth JSON to `truth`, atomically; an existing
/// file is replaced only with `force`. `progress` is called after every frame. Returns the
/// truth.
pub fn simulate(
    rig: &Rig,
    options: &SimOptions,
    recording: &Path,
    truth: &Path,
    force: bool,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Truth, SimError> {
    options.validate()?;
    rig.validate(Path::new("<rig>"))
        .map_err(|e| SimError::Rig(e.to_string()))?;
    let cameras: Vec<Camera> = rig
        .cameras
        .iter()
        .map(|c| {
            c.model.ok_or_else(|| {
                SimError::Rig(format!(
                    "camera `{}` has no true model (give it a calibration file)",
                    c.id
                ))
            })
        })
        .collect::<Result<_, _>>()?;
    for p in [recording, truth] {
        if !force && p.exists() {
            return Err(WriteError::Exists { path: p.to_owned() }.into());
        }
    }
    if recording == truth {
        return Err(SimError::Rig(
            "the recording and the truth file must differ".into(),
        ));
    }
    let separation = options
        .separation_mm
        .or(rig.beams.separation_mm)
        .unwrap_or(0.0);
    let motion = Motion::random(&options.motion, &mut StdRng::seed_from_u64(options.seed));
    let markers = rig.all_markers();
    let n_cal = markers.len() as u64 * u64::from(options.frames_per_marker);
    let n_spot = (options.duration_s * options.rate_hz).round() as u64;
    let total = n_cal + n_spot;
    let stamp = |k: u64| options.start_time_ns + (k as f64 * 1e9 / options.rate_hz).round() as u64;
    let mut writer = RecordingWriter::create(
        recording,
        WriterOptions {
            compression: match options.compression {
                Compression::Zstd => Some(ChunkCompression::Zstd),
                Compression::Lz4 => Some(ChunkCompression::Lz4),
                Compression::None => None,
            },
            force,
            ..WriterOptions::default()
        },
    )?;
    let mut cal_truth = Vec::new();
    let mut spot_truth = Vec::new();
    let axes = [rig.screen1.axes(), rig.screen2.axes()];
    for k in 0..total {
        let ns = stamp(k);
        let t = (ns - options.start_time_ns) as f64 * 1e-9;
        // The blobs every camera may see, and the truth.
        let mut per_camera: Vec<Vec<Blob>> = vec![Vec::new(); cameras.len()];
        let mut lit = None;
        if k < n_cal {
            let m = markers[(k / u64::from(options.frames_per_marker)) as usize];
            let s = options.marker_sigma_mm;
            let blob = Blob {
                centre_mm: Vector3::from(m.world_mm),
                covariance_mm2: Matrix3::identity() * (s * s),
                electrons: options.marker_electrons,
            };
            let mut pixels = BTreeMap::new();
            for (i, cam) in cameras.iter().enumerate() {
                per_camera[i].push(blob);
                if let Some(p) = ideal_pixel(cam, &blob.centre_mm) {
                    pixels.insert(rig.cameras[i].id.clone(), [p.x, p.y]);
                }
            }
            lit = Some(m.id);
            cal_truth.push(MarkerFrameTruth {
                frame: k,
                stamp_ns: ns,
                marker_id: m.id,
                marker_mm: m.world_mm,
                pixels,
            });
        } else {
            let state = motion.state(t);
            let (spots, inside) = beam_spots(rig, &state, separation).ok_or_else(|| {
                SimError::Rig(format!("a beam is parallel to the screens at t = {t} s"))
            })?;
            let mut pixels = BTreeMap::new();
            for (i, (cam, rc)) in cameras.iter().zip(&rig.cameras).enumerate() {
                let mut px = [None; 4];
                let ax = axes[usize::from(rc.watches == ScreenId::Screen2)];
                for s in rc.watches.spot_indices() {
                    if inside[s] {
                        per_camera[i].push(screen_blob(
                            spots[s],
                            ax,
                            options.spot_sigma_mm,
                            options.spot_electrons,
                        ));
                        px[s] = ideal_pixel(cam, &spots[s]).map(|p| [p.x, p.y]);
                    }
                }
                pixels.insert(rc.id.clone(), px);
            }
            spot_truth.push(SpotFrameTruth {
                frame: k,
                stamp_ns: ns,
                t_s: t,
                angles_rad: state.angles,
                rate_body_rad_s: arr(&state.rate_body),
                position_mm: arr(&state.origin),
                spots_mm: spots.map(|s| arr(&s)),
                on_screen: inside,
                pixels,
            });
        }
        // Render the cameras in parallel; each image has its own noise stream.
        let images: Vec<Pixels> = std::thread::scope(|scope| {
            let handles: Vec<_> = cameras
                .iter()
                .zip(&per_camera)
                .enumerate()
                .map(|(i, (cam, blobs))| {
                    scope.spawn(move || {
                        render_camera_image(
                            cam,
                            blobs,
                            options,
                            &mut StdRng::seed_from_u64(frame_seed(options.seed, k, i)),
                        )
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("rendering does not panic"))
                .collect()
        });
        for ((rc, cam), pixels) in rig.cameras.iter().zip(&cameras).zip(images) {
            let header = Header {
                stamp: Time::from_nanos(ns),
                frame_id: rc.id.clone(),
            };
            let (w, h) = (cam.sensor.width, cam.sensor.height);
            let img = match pixels {
                Pixels::U8(p) => Image::mono8(header, w, h, p)?,
                Pixels::U16(p) => Image::mono16(header, w, h, &p)?,
            };
            writer.write_ros2(&rc.topic, ns, ns, &img)?;
        }
        if let Some(id) = lit {
            writer.write_json(
                &rig.topics.marker,
                LIT_MARKER_SCHEMA,
                LIT_MARKER_JSON_SCHEMA,
                ns,
                ns,
                &LitMarker {
                    stamp_ns: ns,
                    marker_id: id,
                },
            )?;
        }
        progress(&Progress {
            frames_done: k + 1,
            frames_total: total,
            sim_time_s: t,
        });
    }
    let written: PathBuf = writer.finish()?;
    // The true cameras are listed separately; the rig carries none (as its JSON would).
    let mut truth_rig = rig.resolved();
    for c in &mut truth_rig.cameras {
        c.model = None;
    }
    let truth_value = Truth {
        format: TRUTH_FORMAT.into(),
        seed: options.seed,
        options: *options,
        rig: truth_rig,
        cameras: rig
            .cameras
            .iter()
            .zip(&cameras)
            .map(|(rc, cam)| TruthCamera {
                id: rc.id.clone(),
                topic: rc.topic.clone(),
                watches: rc.watches,
                camera: CameraFile {
                    format: CAMERA_FORMAT.into(),
                    camera: *cam,
                    calibration: None,
                },
            })
            .collect(),
        separation_mm: separation,
        motion,
        recording: written
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default(),
        calibration_frames: cal_truth,
        frames: spot_truth,
    };
    let json = serde_json::to_vec_pretty(&truth_value).expect("truth serialises");
    write_atomic(truth, &json, force)?;
    Ok(truth_value)
}

/// Reads a truth file.
pub fn read_truth(path: &Path) -> Result<Truth, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let t: Truth = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if t.format != TRUTH_FORMAT {
        return Err(format!(
            "{}: format `{}` is not `{TRUTH_FORMAT}`",
            path.display(),
            t.format
        ));
    }
    Ok(t)
}
