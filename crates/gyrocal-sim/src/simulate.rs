//! The rig simulator: a recording of camera images (calibration markers, then laser spots on
//! the screens) from a known motion, and a truth file beside it. See `docs/simulator.md`.
//!
//! - [`Motion`] is the model's smooth irregular motion; [`Motion::state`] gives the attitude,
//!   the body rate and the position at any time, analytically.
//! - [`Rig::beam_spots`] intersects the beams with the rig's screens.
//! - [`render_camera_image`] renders what one camera sees (perspective-stretched Gaussian blobs
//!   with background, shot and read noise, quantisation and saturation).
//! - [`GyroOptions`] is the gyro in the model (`K w + b + G f + n`, quantised and saturated, on
//!   a clock of its own); [`GyroNoise`] its noise, [`gyro_samples`] its samples.
//! - [`simulate`] writes the MCAP recording (images, markers, gyro samples in log-time order)
//!   and the truth JSON.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::camera::Camera;
use gyrocal_core::spot::{NoiseDraw, SensorModel, SimPixel, SimSpot, render_spots};
use nalgebra::{Matrix2, Matrix3, Rotation3, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, RngCore, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};
use serde::{Deserialize, Serialize};
use std::any::{Any, TypeId};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use gyrocal_io::files::camera_file::{CAMERA_FORMAT, CameraFile};
use gyrocal_io::files::rig::{Rig, ScreenId};
use gyrocal_mcap::schemas::{LIT_MARKER_JSON_SCHEMA, LIT_MARKER_SCHEMA, LitMarker};
use gyrocal_mcap::{
    ChunkCompression, Header, Image, ImageError, Imu, Quaternion, RecordingError, RecordingWriter,
    Time, Vector3 as RosVector3, WriterOptions,
};
use gyrocal_output::write::{WriteError, write_atomic};

/// The format tag of truth files.
pub const TRUTH_FORMAT: &str = "gyrocal-sim-truth/1";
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
    /// The gyro in the model (`None`: no gyro topic); see [`GyroOptions`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gyro: Option<GyroOptions>,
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
            // About 2 px in the paper's cameras (1 px binned 2 x 2), peaking at about 60 % of
            // the full well when binned: well sampled and unsaturated, as a user sets a rig up.
            spot_sigma_mm: 15.0,
            spot_electrons: 75_000.0,
            marker_sigma_mm: 10.0,
            marker_electrons: 150_000.0,
            separation_mm: None,
            compression: Compression::Zstd,
            motion: MotionOptions::default(),
            gyro: None,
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
        if let Some(g) = &self.gyro {
            g.validate()?;
            if self.start_time_ns as f64 + g.start_delay_s * 1e9 < 0.0 {
                return bad(
                    "gyro.start_delay_s",
                    format!(
                        "{} s puts the first sample before the clock's zero (start_time_ns {})",
                        g.start_delay_s, self.start_time_ns
                    ),
                );
            }
            if self.duration_s * g.rate_hz > 1e9 {
                return bad("gyro.rate_hz", "more than 1e9 gyro samples".into());
            }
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
    /// A stop was requested (Ctrl-C).
    #[error(transparent)]
    Interrupted(#[from] gyrocal_output::interrupt::Interrupted),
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
///
/// The pixels near a spot are rendered by `gyrocal_core::spot::render_spots`, one window around
/// each group of overlapping spots; every other pixel has the same distribution, drawn from an
/// inverse-CDF table of its DN values (`docs/simulator.md`, "Rendering"). Without noise the
/// image equals `render_spots` over the whole image, byte for byte.
pub fn render_camera_image(
    camera: &Camera,
    blobs: &[Blob],
    options: &SimOptions,
    rng: &mut StdRng,
) -> Pixels {
    let spots: Vec<SimSpot> = blobs.iter().filter_map(|b| image_spot(camera, b)).collect();
    let (w, h) = (camera.sensor.width as usize, camera.sensor.height as usize);
    if options.bit_depth == 16 {
        Pixels::U16(render_pixels(w, h, &spots, options, rng))
    } else {
        Pixels::U8(render_pixels(w, h, &spots, options, rng))
    }
}

/// Mean charge (electrons) below which shot noise is drawn from the Poisson distribution itself;
/// above it the Gaussian approximation is within the read noise's blur and much cheaper.
const EXACT_POISSON_BELOW: f64 = 30.0;

/// The `w x h` image of `spots` (see [`render_camera_image`]).
fn render_pixels<T: SimPixel + Send + Sync + 'static>(
    w: usize,
    h: usize,
    spots: &[SimSpot],
    options: &SimOptions,
    rng: &mut StdRng,
) -> Vec<T> {
    let model = options.sensor_model();
    let full = model.full_scale_dn.min(T::MAX);
    let mut buf = if options.noise {
        let table = background_table::<T>(&model, full);
        let mut buf = vec![T::from_dn(0); w * h];
        // Four 16-bit table indices per 64-bit draw.
        for chunk in buf.chunks_mut(4) {
            let bits = rng.next_u64();
            let lanes: [u16; 4] = std::array::from_fn(|j| (bits >> (16 * j)) as u16);
            for (px, &index) in chunk.iter_mut().zip(&lanes) {
                *px = table.central[usize::from(index)];
            }
            if lanes.iter().any(|&i| i == 0 || i == u16::MAX) {
                for (px, &index) in chunk.iter_mut().zip(&lanes) {
                    if index == 0 || index == u16::MAX {
                        *px = table.tail(index, rng);
                    }
                }
            }
        }
        buf
    } else {
        // The value `render_spots` stores for a pixel no spot reaches, by the same arithmetic.
        let dn = (model.black_level_dn + model.background_e / model.gain_e_per_dn)
            .round()
            .clamp(0.0, f64::from(full));
        vec![T::from_dn(dn as u16); w * h]
    };
    let placed: Vec<(SimSpot, Window)> = spots
        .iter()
        .filter_map(|s| Window::around(s, w, h).map(|win| (*s, win)))
        .collect();
    if placed.is_empty() {
        return buf;
    }
    let read = model.read_noise_e;
    // Read noise is folded into the Poisson draw (one Gaussian variate per bright pixel).
    let quiet = SensorModel {
        read_noise_e: 0.0,
        ..model
    };
    let noise = options.noise;
    let mut draw = |d: NoiseDraw| -> f64 {
        match d {
            NoiseDraw::Poisson(mean) if !noise => mean,
            NoiseDraw::Poisson(mean) if mean < EXACT_POISSON_BELOW => {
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
    for win in merged_windows(placed.iter().map(|(_, win)| *win)) {
        // Every spot whose window meets this one lies within it (the windows are merged), so its
        // light adds up here in the order of `spots`, as over the whole image. The shift by the
        // window's origin is exact: the origin is 0 or an integer between 0 and the centre.
        let local: Vec<SimSpot> = placed
            .iter()
            .filter(|(_, sw)| sw.meets(&win))
            .map(|(s, _)| SimSpot {
                u: s.u - win.x0 as f64,
                v: s.v - win.y0 as f64,
                ..*s
            })
            .collect();
        render_spots(
            &mut buf[win.y0 * w + win.x0..],
            win.x1 - win.x0 + 1,
            win.y1 - win.y0 + 1,
            w,
            &local,
            &quiet,
            &mut draw,
        )
        .expect("validated spots and sensor");
    }
    buf
}

/// The pixels `x0..=x1` by `y0..=y1` of an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Window {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl Window {
    /// The pixels of a `w x h` image that `spot` may light, if any: those within
    /// `8 sigma_major + 1` of its centre per axis, as [`image_spot`] culls. That covers the
    /// core's reach (`7.5 sigma + 1`), beyond which `render_spots` adds no light; the floor and
    /// ceiling keep every pixel the core's own test could accept.
    fn around(spot: &SimSpot, w: usize, h: usize) -> Option<Window> {
        let reach = 8.0 * spot.sigma_major.max(spot.sigma_minor) + 1.0;
        let span = |c: f64, n: usize| {
            let lo = (c - reach).floor().max(0.0);
            let hi = (c + reach).ceil().min(n as f64 - 1.0);
            (lo <= hi).then_some((lo as usize, hi as usize))
        };
        let (x0, x1) = span(spot.u, w)?;
        let (y0, y1) = span(spot.v, h)?;
        Some(Window { x0, y0, x1, y1 })
    }

    fn meets(&self, other: &Window) -> bool {
        self.x0 <= other.x1 && other.x0 <= self.x1 && self.y0 <= other.y1 && other.y0 <= self.y1
    }

    fn union(&self, other: &Window) -> Window {
        Window {
            x0: self.x0.min(other.x0),
            y0: self.y0.min(other.y0),
            x1: self.x1.max(other.x1),
            y1: self.y1.max(other.y1),
        }
    }
}

/// Disjoint windows covering `windows`: overlapping ones are replaced by their bounding box, so
/// no pixel is rendered twice and the work never exceeds one pass over the image.
fn merged_windows(windows: impl Iterator<Item = Window>) -> Vec<Window> {
    let mut merged: Vec<Window> = Vec::new();
    for mut win in windows {
        // The merged windows stay pairwise disjoint: a grown window absorbs every one it meets.
        while let Some(i) = merged.iter().position(|m| m.meets(&win)) {
            win = win.union(&merged.swap_remove(i));
        }
        merged.push(win);
    }
    merged
}

/// Entries of the background's inverse-CDF table: one per 16-bit random index.
const TABLE_LEN: usize = 1 << 16;

/// Standard deviations beyond which a Gaussian component's probability (< 2e-33) is dropped.
const NORMAL_CUT: f64 = 12.0;

/// The distribution of a pixel no spot reaches, for drawing by inversion.
///
/// Index `i` of a uniform 16-bit draw selects the DN at quantile `(i + 1/2) / 2^16`; indices 0
/// and `2^16 - 1` instead select the lowest and highest `2^-16` of the probability, inverted
/// exactly from the cumulative distribution with a 53-bit uniform, so the tails are not cut
/// off. The distribution function of the values drawn is within `2^-17` of the model's at
/// every DN.
#[derive(Debug)]
struct BackgroundTable<T> {
    /// DN at quantile `(i + 1/2) / 2^16`; elements 0 and `2^16 - 1` stand for the tails (a
    /// full-length array lets the 16-bit index go unchecked).
    central: Box<[T; TABLE_LEN]>,
    /// Lowest DN of `cdf` and `sf`.
    first: u16,
    /// `P(DN <= first + k)`; the last element is 1.
    cdf: Vec<f64>,
    /// `P(DN > first + k)`, summed from the top so the upper tail keeps its precision; the last
    /// element is 0.
    sf: Vec<f64>,
}

impl<T: SimPixel> BackgroundTable<T> {
    /// The table of `model`'s background pixel (charge `background_e`) with values clamped to
    /// `[0, full]`.
    fn new(model: &SensorModel, full: u16) -> Self {
        let (first, pmf) = background_pmf(model, full);
        let total: f64 = pmf.iter().sum();
        let mut cdf = Vec::with_capacity(pmf.len());
        let mut acc = 0.0;
        for p in &pmf {
            acc += p;
            cdf.push(acc / total);
        }
        let mut sf = vec![0.0; pmf.len()];
        let mut acc = 0.0;
        for k in (1..pmf.len()).rev() {
            acc += pmf[k];
            sf[k - 1] = acc / total;
        }
        let last = pmf.len() - 1;
        cdf[last] = 1.0;
        // Entry i holds the smallest DN k with P(DN <= k) > (i + 1/2) / 2^16, so the entries up
        // to k are those with i < 2^16 P(DN <= k) - 1/2: filled a run per DN value.
        let mut central = Box::new([T::from_dn(first); TABLE_LEN]);
        let mut start = 0;
        for (k, &f) in cdf.iter().enumerate() {
            let end = ((f * TABLE_LEN as f64 - 0.5)
                .ceil()
                .clamp(0.0, TABLE_LEN as f64) as usize)
                .max(start);
            central[start..end].fill(T::from_dn(first + k as u16));
            start = end;
        }
        BackgroundTable {
            central,
            first,
            cdf,
            sf,
        }
    }

    /// The DN of the tail index 0 (lowest `2^-16` of the probability) or `2^16 - 1` (highest).
    #[cold]
    fn tail(&self, index: u16, rng: &mut StdRng) -> T {
        let k = if index == 0 {
            // Quantile q uniform in [0, 2^-16): the smallest DN with P(DN <= k) > q.
            let q = unit_interval(rng) / TABLE_LEN as f64;
            self.cdf.partition_point(|&f| f <= q)
        } else {
            // Quantile 1 - s, s uniform in (0, 2^-16]: the smallest DN with P(DN > k) < s.
            let s = (1.0 - unit_interval(rng)) / TABLE_LEN as f64;
            self.sf.partition_point(|&f| f >= s)
        };
        T::from_dn(self.first + k.min(self.cdf.len() - 1) as u16)
    }
}

/// The background table of `model` with values clamped to `[0, full]`, built once per sensor
/// model and pixel type: a simulation renders thousands of images with one model, each on a
/// thread of its own, and a table can take milliseconds to build (16 bits with a small
/// background: one Gaussian per electron count over thousands of DN).
fn background_table<T: SimPixel + Send + Sync + 'static>(
    model: &SensorModel,
    full: u16,
) -> Arc<BackgroundTable<T>> {
    type Entry = ([u64; 5], TypeId, Arc<dyn Any + Send + Sync>);
    // A few models at once (tests, several simulations in one process); the oldest goes first.
    const KEPT: usize = 8;
    static CACHE: Mutex<Vec<Entry>> = Mutex::new(Vec::new());
    let key = [
        model.background_e,
        model.read_noise_e,
        model.black_level_dn,
        model.gain_e_per_dn,
        f64::from(full),
    ]
    .map(f64::to_bits);
    let id = TypeId::of::<T>();
    // A panic elsewhere while holding the lock leaves the cache consistent (entries are only
    // pushed or removed whole).
    let mut cache = CACHE.lock().unwrap_or_else(PoisonError::into_inner);
    let hit = cache
        .iter()
        .find(|(k, t, _)| *k == key && *t == id)
        .and_then(|(_, _, table)| Arc::clone(table).downcast::<BackgroundTable<T>>().ok());
    if let Some(table) = hit {
        return table;
    }
    let table = Arc::new(BackgroundTable::<T>::new(model, full));
    if cache.len() == KEPT {
        cache.remove(0);
    }
    cache.push((key, id, Arc::clone(&table) as Arc<dyn Any + Send + Sync>));
    table
}

/// A uniform variate in `[0, 1)` with 53 random bits.
fn unit_interval(rng: &mut StdRng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The DN probabilities of a background pixel: `(first, p)` with `p[k]` the probability of
/// `first + k`, as [`render_camera_image`]'s noise makes it (before the table's rounding).
///
/// The value before rounding, `black_level_dn + charge / gain`, is a mixture of Gaussians in
/// DN: one, of variance `(background_e + read_noise_e^2) / gain^2`, when the Poisson is
/// approximated; otherwise one per photo-electron count `n` (weight the Poisson probability of
/// `n`, centre `black_level_dn + n / gain`, standard deviation `read_noise_e / gain`; a point
/// without read noise). Rounding to DN integrates each over the unit bins; clamping puts
/// everything below 0 in bin 0 and above full scale in bin `full`.
fn background_pmf(model: &SensorModel, full: u16) -> (u16, Vec<f64>) {
    let bg = model.background_e;
    let gain = model.gain_e_per_dn;
    let black = model.black_level_dn;
    let read = model.read_noise_e;
    // (weight, centre DN, standard deviation DN)
    let mut components = Vec::new();
    if bg < EXACT_POISSON_BELOW {
        let mut p = (-bg).exp();
        let mut n = 0.0;
        loop {
            components.push((p, black + n / gain, read / gain));
            n += 1.0;
            p *= bg / n;
            // Past the mode the terms fall fast; the rest is below f64 resolution of the sum.
            if n > bg && p < 1e-20 {
                break;
            }
        }
    } else {
        components.push((1.0, black + bg / gain, (bg + read * read).sqrt() / gain));
    }
    let top = f64::from(full);
    let bin = |x: f64| x.clamp(0.0, top) as u16;
    let span = |c: f64, r: f64| {
        let half = NORMAL_CUT * r + 1.0;
        (bin((c - half).floor()), bin((c + half).ceil()))
    };
    let first = components
        .iter()
        .map(|&(_, c, r)| span(c, r).0)
        .min()
        .unwrap_or(0);
    let last = components
        .iter()
        .map(|&(_, c, r)| span(c, r).1)
        .max()
        .unwrap_or(0);
    let mut pmf = vec![0.0; usize::from(last - first) + 1];
    for &(weight, c, r) in &components {
        if !(r > 0.0) {
            pmf[usize::from(bin(c.round()) - first)] += weight;
            continue;
        }
        let (lo, hi) = span(c, r);
        for k in lo..=hi {
            // The end bins of the span take the tails beyond it: the clamp when they are 0 or
            // full scale, else less than the dropped 2e-33.
            let a = if k == lo {
                f64::NEG_INFINITY
            } else {
                (f64::from(k) - 0.5 - c) / r
            };
            let b = if k == hi {
                f64::INFINITY
            } else {
                (f64::from(k) + 0.5 - c) / r
            };
            pmf[usize::from(k - first)] += weight * normal_mass(a, b);
        }
    }
    (first, pmf)
}

/// Probability of `[a, b]` under the standard normal distribution (either end may be
/// infinite), within `NORMAL_CUT`.
fn normal_mass(a: f64, b: f64) -> f64 {
    let (a, b) = (a.max(-NORMAL_CUT), b.min(NORMAL_CUT));
    if !(a < b) {
        return 0.0;
    }
    gyrocal_core::math::normal_interval(a, b)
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
// Gyro
// ---------------------------------------------------------------------------------------------

/// `header.frame_id` of the simulated gyro's messages.
pub const GYRO_FRAME_ID: &str = "gyro";

/// Standard gravity (m/s^2), the default of [`GyroOptions::gravity`].
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// rad/s in one deg/h.
pub const RAD_S_PER_DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
/// rad/sqrt(s) in one deg/sqrt(h) (angle random walk).
pub const RAD_SQRT_S_PER_DEG_SQRT_H: f64 = std::f64::consts::PI / 180.0 / 60.0;
/// rad/s/sqrt(s) in one deg/h/sqrt(h) (rate random walk).
pub const RAD_S_SQRT_S_PER_DEG_H_SQRT_H: f64 = RAD_S_PER_DEG_H / 60.0;

/// The largest Allan deviation of a first-order Gauss-Markov process, as a fraction of its
/// steady-state standard deviation: `max_x sqrt(f(x))` with `f` of
/// [`gauss_markov_allan_deviation`].
pub const GM_ALLAN_PEAK: f64 = 0.617_364_283_144_441_4;
/// Where that peak is: `tau / tau_c`.
pub const GM_ALLAN_PEAK_TAU: f64 = 1.892_617_851;

/// Allan deviation at averaging time `tau` of a first-order Gauss-Markov process of
/// steady-state standard deviation `sigma` and correlation time `tau_c` (IEEE Std 952-1997,
/// annex C): `sigma^2 (2 / x) [1 - (3 - 4 e^-x + e^-2x) / (2 x)]`, `x = tau / tau_c`, square
/// root taken. It rises as `sigma sqrt(2 tau / (3 tau_c))` (a random walk) for `tau << tau_c`,
/// peaks at [`GM_ALLAN_PEAK`] `sigma` at `tau = GM_ALLAN_PEAK_TAU tau_c`, and falls as
/// `sigma sqrt(2 tau_c / tau)` (white noise) for `tau >> tau_c`.
pub fn gauss_markov_allan_deviation(sigma: f64, tau_c: f64, tau: f64) -> f64 {
    let x = tau / tau_c;
    // 1 - (3 - 4 e^-x + e^-2x) / (2x), its series below 1e-2 (the closed form cancels there).
    let bracket = if x < 1e-2 {
        x * x * (1.0 / 3.0 - x * (0.25 - x * (7.0 / 60.0 - x / 24.0)))
    } else {
        1.0 - (-4.0 * (-x).exp_m1() + (-2.0 * x).exp_m1()) / (2.0 * x)
    };
    sigma * (2.0 / x * bracket).max(0.0).sqrt()
}

/// Allan deviation of white rate noise (angle random walk `n`, rad/sqrt(s)): `n / sqrt(tau)`.
pub fn arw_allan_deviation(n: f64, tau: f64) -> f64 {
    n / tau.sqrt()
}

/// Allan deviation of a random-walk bias (rate random walk `k`, rad/s/sqrt(s)):
/// `k sqrt(tau / 3)`.
pub fn rrw_allan_deviation(k: f64, tau: f64) -> f64 {
    k * (tau / 3.0).sqrt()
}

/// Grade of a gyro preset ([`GyroOptions::preset`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GyroGrade {
    /// A consumer MEMS gyro (phones, hobby IMUs).
    Consumer,
    /// A tactical-grade gyro (good MEMS or small fibre-optic).
    Tactical,
    /// A navigation-grade gyro (ring laser, large fibre-optic).
    Navigation,
}

/// The typical error magnitudes of a [`GyroGrade`]: the scale of the fixed preset's errors and
/// the standard deviation of the drawn ones, and the noise levels and converter of both.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroMagnitudes {
    /// Scale-factor error (diagonal of `K - I`, dimensionless).
    pub scale: f64,
    /// Misalignment and cross-coupling (off-diagonal of `K`, rad).
    pub misalignment_rad: f64,
    /// Bias (rad/s).
    pub bias_rad_s: f64,
    /// g-sensitivity (rad/s per m/s^2).
    pub g_sensitivity: f64,
    /// Angle random walk (rad/sqrt(s)).
    pub arw_rad_sqrt_s: f64,
    /// Bias instability: the Allan floor (rad/s).
    pub bias_instability_rad_s: f64,
    /// Correlation time of the bias instability's Gauss-Markov process (s).
    pub bias_correlation_s: f64,
    /// Rate random walk (rad/s/sqrt(s)).
    pub rrw_rad_s_sqrt_s: f64,
    /// Quantisation step (raw units).
    pub lsb: f64,
    /// Measurement range, +- (raw units).
    pub range: f64,
}

impl GyroGrade {
    /// The grade's typical magnitudes (`docs/simulator.md`, "Gyro").
    pub fn magnitudes(self) -> GyroMagnitudes {
        let deg_s = std::f64::consts::PI / 180.0;
        let per_g = RAD_S_PER_DEG_H / STANDARD_GRAVITY;
        match self {
            GyroGrade::Consumer => GyroMagnitudes {
                scale: 1e-2,
                misalignment_rad: 1e-2,
                bias_rad_s: 1e-2,
                g_sensitivity: 1e-4,
                arw_rad_sqrt_s: 0.3 * RAD_SQRT_S_PER_DEG_SQRT_H,
                bias_instability_rad_s: 10.0 * RAD_S_PER_DEG_H,
                bias_correlation_s: 100.0,
                rrw_rad_s_sqrt_s: 30.0 * RAD_S_SQRT_S_PER_DEG_H_SQRT_H,
                // 16 bits over +-500 deg/s.
                lsb: 500.0 * deg_s / 32768.0,
                range: 500.0 * deg_s,
            },
            GyroGrade::Tactical => GyroMagnitudes {
                scale: 300e-6,
                misalignment_rad: 1e-3,
                bias_rad_s: RAD_S_PER_DEG_H,
                g_sensitivity: per_g,
                arw_rad_sqrt_s: 0.05 * RAD_SQRT_S_PER_DEG_SQRT_H,
                bias_instability_rad_s: 0.5 * RAD_S_PER_DEG_H,
                bias_correlation_s: 300.0,
                rrw_rad_s_sqrt_s: 0.3 * RAD_S_SQRT_S_PER_DEG_H_SQRT_H,
                lsb: 1e-6,
                range: 1000.0 * deg_s,
            },
            GyroGrade::Navigation => GyroMagnitudes {
                scale: 10e-6,
                misalignment_rad: 20e-6,
                bias_rad_s: 0.01 * RAD_S_PER_DEG_H,
                g_sensitivity: 0.01 * per_g,
                arw_rad_sqrt_s: 0.002 * RAD_SQRT_S_PER_DEG_SQRT_H,
                bias_instability_rad_s: 0.003 * RAD_S_PER_DEG_H,
                bias_correlation_s: 1000.0,
                rrw_rad_s_sqrt_s: 0.001 * RAD_S_SQRT_S_PER_DEG_H_SQRT_H,
                lsb: 1e-8,
                range: 500.0 * deg_s,
            },
        }
    }

    /// The grade's lowercase name, as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            GyroGrade::Consumer => "consumer",
            GyroGrade::Tactical => "tactical",
            GyroGrade::Navigation => "navigation",
        }
    }
}

/// The gyro in the model and its error model (`docs/simulator.md`, "Gyro"):
///
/// `gyro(t) = K w(t + dt) + b + G f(t + dt) + n(t)`
///
/// with `t` the gyro's own timestamp, `t + dt` the same instant on the camera clock
/// (`dt` = [`GyroOptions::clock_offset_s`]), `w` the body rate ([`MotionState::rate_body`]),
/// `f = B [0, 0, gravity]` the specific force of gravity in body axes, and `n` the noise:
/// white rate noise (angle random walk), a first-order Gauss-Markov bias (bias instability), a
/// random-walk bias (rate random walk); then quantisation to `lsb` and saturation at
/// `+-range`. Matrices are row-major: `k[i][j]` is `K_ij`, output axis `i`, body axis `j`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GyroOptions {
    /// Sample rate (Hz), on the gyro's clock.
    pub rate_hz: f64,
    /// `dt` (s): add it to a gyro timestamp to put it on the camera clock.
    pub clock_offset_s: f64,
    /// Gyro-clock time of the first sample after `start_time_ns` (s; negative: before).
    pub start_delay_s: f64,
    /// `K`: scale factors on the diagonal, misalignment and cross-coupling off it.
    pub k: [[f64; 3]; 3],
    /// `b`, the constant bias (raw units).
    pub bias: [f64; 3],
    /// `G`, the g-sensitivity (raw units per m/s^2).
    pub g_sensitivity: [[f64; 3]; 3],
    /// Angle random walk `N` (rad/sqrt(s)): white rate noise of PSD `N^2`.
    pub arw_rad_sqrt_s: f64,
    /// Bias instability `B` (rad/s): the peak of the Gauss-Markov bias's Allan deviation.
    pub bias_instability_rad_s: f64,
    /// Correlation time `tau_c` of the Gauss-Markov bias (s).
    pub bias_correlation_s: f64,
    /// Rate random walk `K_rrw` (rad/s/sqrt(s)).
    pub rrw_rad_s_sqrt_s: f64,
    /// Quantisation step (raw units; 0: none).
    pub lsb: f64,
    /// Saturation: outputs are clamped to `+-range` (raw units).
    pub range: f64,
    /// Gravity `g` (m/s^2).
    pub gravity: f64,
}

impl Default for GyroOptions {
    /// An ideal gyro (`K = I`, no bias, g-sensitivity or noise, no quantisation) at 400 Hz,
    /// `dt = 0.0123 s`, range +-2000 deg/s.
    fn default() -> Self {
        GyroOptions {
            rate_hz: 400.0,
            // Not a multiple of either sample period: a calibration must interpolate.
            clock_offset_s: 0.0123,
            start_delay_s: 0.0,
            k: IDENTITY3,
            bias: [0.0; 3],
            g_sensitivity: [[0.0; 3]; 3],
            arw_rad_sqrt_s: 0.0,
            bias_instability_rad_s: 0.0,
            bias_correlation_s: 100.0,
            rrw_rad_s_sqrt_s: 0.0,
            lsb: 0.0,
            range: 2000f64.to_radians(),
            gravity: STANDARD_GRAVITY,
        }
    }
}

const IDENTITY3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
/// The fixed presets' errors in units of the grade's magnitudes.
const SCALE_PATTERN: [f64; 3] = [0.8, -0.5, 1.0];
const MISALIGNMENT_PATTERN: [[f64; 3]; 3] = [[0.0, 0.7, -0.4], [-0.9, 0.0, 0.6], [0.3, -1.0, 0.0]];
const BIAS_PATTERN: [f64; 3] = [0.6, -1.0, 0.8];
const G_PATTERN: [[f64; 3]; 3] = [[1.0, -0.3, 0.5], [0.4, -0.8, 0.2], [-0.6, 0.1, 0.9]];
/// Stream tags of [`stream_seed`].
const GYRO_NOISE_STREAM: u64 = 0x6779_726F_6E6F_6973;
const GYRO_ERRORS_STREAM: u64 = 0x6779_726F_6572_7273;

/// A generator seed for one purpose (`stream`) derived from the simulation's seed, apart from
/// the motion's (`seed` itself) and every image's ([`frame_seed`] of a real frame).
fn stream_seed(seed: u64, stream: u64) -> u64 {
    frame_seed(seed ^ stream, u64::MAX, 0)
}

/// Seed of the gyro noise stream of a simulation with seed `seed`.
pub fn gyro_noise_seed(seed: u64) -> u64 {
    stream_seed(seed, GYRO_NOISE_STREAM)
}

fn mat3(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

impl GyroOptions {
    /// The grade's typical gyro with fixed errors: `K = I + diag(s [0.8, -0.5, 1.0]) + m M`,
    /// `M = [[0, 0.7, -0.4], [-0.9, 0, 0.6], [0.3, -1, 0]]`, `b = b0 [0.6, -1, 0.8]`,
    /// `G = g0 [[1, -0.3, 0.5], [0.4, -0.8, 0.2], [-0.6, 0.1, 0.9]]` with the grade's
    /// magnitudes `s`, `m`, `b0`, `g0` ([`GyroGrade::magnitudes`]), its noise, quantisation
    /// and range, at 400 Hz with the default clock offset.
    pub fn preset(grade: GyroGrade) -> GyroOptions {
        let m = grade.magnitudes();
        let mut k = IDENTITY3;
        for i in 0..3 {
            for j in 0..3 {
                k[i][j] += if i == j {
                    m.scale * SCALE_PATTERN[i]
                } else {
                    m.misalignment_rad * MISALIGNMENT_PATTERN[i][j]
                };
            }
        }
        GyroOptions {
            k,
            bias: BIAS_PATTERN.map(|v| v * m.bias_rad_s),
            g_sensitivity: G_PATTERN.map(|row| row.map(|v| v * m.g_sensitivity)),
            arw_rad_sqrt_s: m.arw_rad_sqrt_s,
            bias_instability_rad_s: m.bias_instability_rad_s,
            bias_correlation_s: m.bias_correlation_s,
            rrw_rad_s_sqrt_s: m.rrw_rad_s_sqrt_s,
            lsb: m.lsb,
            range: m.range,
            ..GyroOptions::default()
        }
    }

    /// The grade's typical gyro with errors drawn for `seed`: every scale error, misalignment,
    /// bias and g-sensitivity element is its magnitude times a standard normal variate, from a
    /// stream of its own (neither the motion's nor any noise's). Noise, quantisation and range
    /// as [`GyroOptions::preset`].
    pub fn preset_drawn(grade: GyroGrade, seed: u64) -> GyroOptions {
        let m = grade.magnitudes();
        let mut rng = StdRng::seed_from_u64(stream_seed(seed, GYRO_ERRORS_STREAM));
        let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
        let mut k = IDENTITY3;
        for i in 0..3 {
            for j in 0..3 {
                let size = if i == j { m.scale } else { m.misalignment_rad };
                k[i][j] += size * normal();
            }
        }
        let bias = [(); 3].map(|_| m.bias_rad_s * normal());
        let g_sensitivity = [(); 3].map(|_| [(); 3].map(|_| m.g_sensitivity * normal()));
        GyroOptions {
            k,
            bias,
            g_sensitivity,
            ..GyroOptions::preset(grade)
        }
    }

    /// The same gyro without noise (ARW, bias instability and rate random walk zero); the
    /// fixed errors, quantisation and saturation stay.
    pub fn without_noise(&self) -> GyroOptions {
        GyroOptions {
            arw_rad_sqrt_s: 0.0,
            bias_instability_rad_s: 0.0,
            rrw_rad_s_sqrt_s: 0.0,
            ..*self
        }
    }

    /// Checks every option; errors name it (`gyro.<field>`).
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, problem: String| {
            Err(SimError::Options {
                field: format!("gyro.{field}"),
                problem,
            })
        };
        for (f, v) in [
            ("rate_hz", self.rate_hz),
            ("bias_correlation_s", self.bias_correlation_s),
            ("range", self.range),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, format!("{v} must be finite and positive"));
            }
        }
        for (f, v) in [
            ("arw_rad_sqrt_s", self.arw_rad_sqrt_s),
            ("bias_instability_rad_s", self.bias_instability_rad_s),
            ("rrw_rad_s_sqrt_s", self.rrw_rad_s_sqrt_s),
            ("lsb", self.lsb),
            ("gravity", self.gravity),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, format!("{v} must be finite and >= 0"));
            }
        }
        for (f, v) in [
            ("clock_offset_s", self.clock_offset_s),
            ("start_delay_s", self.start_delay_s),
        ] {
            if !v.is_finite() {
                return bad(f, format!("{v} is not finite"));
            }
        }
        if self.rate_hz > 1e6 {
            return bad("rate_hz", format!("{} exceeds 1 MHz", self.rate_hz));
        }
        if self.lsb >= self.range {
            return bad(
                "lsb",
                format!("{} is not below range {}", self.lsb, self.range),
            );
        }
        for (f, m) in [("k", &self.k), ("g_sensitivity", &self.g_sensitivity)] {
            for (i, row) in m.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    if !v.is_finite() {
                        return bad(f, format!("element [{i}][{j}] = {v} is not finite"));
                    }
                }
            }
        }
        for (i, v) in self.bias.iter().enumerate() {
            if !v.is_finite() {
                return bad("bias", format!("element [{i}] = {v} is not finite"));
            }
        }
        let det = mat3(&self.k).determinant();
        if !(det.abs() >= 1e-6) {
            return bad("k", format!("singular (determinant {det})"));
        }
        Ok(())
    }

    /// `K` as a matrix.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        mat3(&self.k)
    }

    /// `G` as a matrix.
    pub fn g_matrix(&self) -> Matrix3<f64> {
        mat3(&self.g_sensitivity)
    }

    /// The sample interval `h = 1 / rate_hz` (s).
    pub fn sample_interval_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Standard deviation of the white rate noise per sample, `N / sqrt(h)` (rad/s).
    pub fn white_sigma(&self) -> f64 {
        self.arw_rad_sqrt_s * self.rate_hz.sqrt()
    }

    /// Steady-state standard deviation of the Gauss-Markov bias, `B / GM_ALLAN_PEAK` (rad/s),
    /// so that the peak of its Allan deviation is the bias instability `B`.
    pub fn gauss_markov_sigma(&self) -> f64 {
        self.bias_instability_rad_s / GM_ALLAN_PEAK
    }

    /// The model's Allan deviation per axis at `tau` (s): ARW, bias instability and rate random
    /// walk combined, `sqrt(sum of squares)` (quantisation left out).
    pub fn allan_deviation(&self, tau: f64) -> f64 {
        let w = arw_allan_deviation(self.arw_rad_sqrt_s, tau);
        let g =
            gauss_markov_allan_deviation(self.gauss_markov_sigma(), self.bias_correlation_s, tau);
        let r = rrw_allan_deviation(self.rrw_rad_s_sqrt_s, tau);
        (w * w + g * g + r * r).sqrt()
    }

    /// Gyro-clock stamp of sample `k` (ns): `start_time_ns + round((start_delay_s + k / rate_hz) 1e9)`.
    pub fn stamp_ns(&self, start_time_ns: u64, k: u64) -> u64 {
        let offset = ((self.start_delay_s + k as f64 / self.rate_hz) * 1e9).round();
        (i128::from(start_time_ns) + offset as i128).max(0) as u64
    }

    /// The motion time of a sample stamped `stamp_ns` (gyro clock): the same instant on the
    /// camera clock, in seconds from the first frame, `(stamp_ns - start_time_ns) / 1e9 + dt`.
    pub fn motion_time_s(&self, start_time_ns: u64, stamp_ns: u64) -> f64 {
        (i128::from(stamp_ns) - i128::from(start_time_ns)) as f64 * 1e-9 + self.clock_offset_s
    }

    /// The specific force of gravity in body axes, `f = B [0, 0, g]` (m/s^2).
    pub fn specific_force(&self, state: &MotionState) -> Vector3<f64> {
        state.matrix * Vector3::new(0.0, 0.0, self.gravity)
    }

    /// The noise-free output in `state`: `K w + b + G f` (raw units).
    pub fn ideal_output(&self, state: &MotionState) -> Vector3<f64> {
        self.k_matrix() * state.rate_body
            + Vector3::from(self.bias)
            + self.g_matrix() * self.specific_force(state)
    }

    /// Quantises one output (`round(x / lsb) lsb`, unless `lsb` is 0) and clamps it to
    /// `+-range`; the flag marks a value at the limit (saturated).
    pub fn quantise(&self, x: f64) -> (f64, bool) {
        let q = if self.lsb > 0.0 {
            (x / self.lsb).round() * self.lsb
        } else {
            x
        };
        if q >= self.range {
            (self.range, true)
        } else if q <= -self.range {
            (-self.range, true)
        } else {
            (q, false)
        }
    }

    /// How many samples have stamps in `[stamp_ns(start_time_ns, 0), end_ns)`.
    pub fn sample_count(&self, start_time_ns: u64, end_ns: u64) -> u64 {
        let span = (end_ns as f64 - start_time_ns as f64) * 1e-9 - self.start_delay_s;
        let estimate = (span * self.rate_hz).ceil().max(0.0) as u64;
        let mut n = estimate.saturating_sub(2);
        while self.stamp_ns(start_time_ns, n) < end_ns {
            n += 1;
        }
        while n > 0 && self.stamp_ns(start_time_ns, n - 1) >= end_ns {
            n -= 1;
        }
        n
    }
}

/// The gyro's noise `n(t)` (raw units), sample after sample, per axis: white rate noise of
/// per-sample standard deviation `N / sqrt(h)`, plus a first-order Gauss-Markov bias
/// (`g_{k+1} = phi g_k + sigma sqrt(1 - phi^2) w`, `phi = exp(-h / tau_c)`, started from its
/// steady state `N(0, sigma^2)`, `sigma` = [`GyroOptions::gauss_markov_sigma`]), plus a random
/// walk (`r_0 = 0`, `r_{k+1} = r_k + K_rrw sqrt(h) w`). Every sample draws nine standard
/// normal variates (white, Gauss-Markov and walk per axis, in that order), whatever the levels,
/// so a level set to 0 leaves the others' draws unchanged. An infinite iterator.
#[derive(Debug, Clone)]
pub struct GyroNoise {
    rng: StdRng,
    white: f64,
    phi: f64,
    gm_drive: f64,
    gm: [f64; 3],
    walk_step: f64,
    walk: [f64; 3],
}

impl GyroNoise {
    /// The noise of `gyro` from the generator seeded with `seed` (a simulation uses
    /// [`gyro_noise_seed`] of its seed).
    pub fn new(gyro: &GyroOptions, seed: u64) -> GyroNoise {
        let mut rng = StdRng::seed_from_u64(seed);
        let h = gyro.sample_interval_s();
        let sigma = gyro.gauss_markov_sigma();
        let gm = [(); 3].map(|_| {
            let z: f64 = StandardNormal.sample(&mut rng);
            sigma * z
        });
        GyroNoise {
            rng,
            white: gyro.white_sigma(),
            phi: (-h / gyro.bias_correlation_s).exp(),
            gm_drive: sigma * (-(-2.0 * h / gyro.bias_correlation_s).exp_m1()).sqrt(),
            gm,
            walk_step: gyro.rrw_rad_s_sqrt_s * h.sqrt(),
            walk: [0.0; 3],
        }
    }
}

impl GyroNoise {
    /// The slowly varying part of the next sample's noise: the Gauss-Markov bias plus the
    /// random-walk bias (raw units). Over a recording its mean adds to the constant bias: it
    /// is the bias an estimate of a constant bias recovers.
    pub fn drift(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| self.gm[i] + self.walk[i])
    }
}

impl Iterator for GyroNoise {
    type Item = [f64; 3];

    fn next(&mut self) -> Option<[f64; 3]> {
        let mut n = [0.0; 3];
        for i in 0..3 {
            let w: f64 = StandardNormal.sample(&mut self.rng);
            let g: f64 = StandardNormal.sample(&mut self.rng);
            let r: f64 = StandardNormal.sample(&mut self.rng);
            n[i] = self.white * w + self.gm[i] + self.walk[i];
            self.gm[i] = self.phi * self.gm[i] + self.gm_drive * g;
            self.walk[i] += self.walk_step * r;
        }
        Some(n)
    }
}

/// The first `samples` noise samples of `gyro` from seed `seed` (see [`GyroNoise`]): what a
/// simulation adds to the noise-free output, for testing the noise without a recording.
pub fn gyro_noise(gyro: &GyroOptions, seed: u64, samples: usize) -> Vec<[f64; 3]> {
    GyroNoise::new(gyro, seed).take(samples).collect()
}

/// One simulated gyro sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroSample {
    /// Index (0-based).
    pub index: u64,
    /// Stamp on the gyro clock (ns): the message's header stamp and log time.
    pub stamp_ns: u64,
    /// The motion time it measures: camera clock, seconds from the first frame.
    pub t_s: f64,
    /// The true body rate `w(t + dt)` (rad/s).
    pub rate_body: [f64; 3],
    /// The noise-free output `K w + b + G f` (raw units).
    pub ideal: [f64; 3],
    /// The output: noise added, quantised and clamped (raw units).
    pub raw: [f64; 3],
    /// Per axis, whether the output is at the range's limit.
    pub saturated: [bool; 3],
}

/// The gyro samples of a simulation, in order: see [`gyro_samples`].
#[derive(Debug, Clone)]
pub struct GyroStream<'a> {
    motion: &'a Motion,
    gyro: GyroOptions,
    start_time_ns: u64,
    next: u64,
    samples: u64,
    noise: GyroNoise,
}

impl GyroStream<'_> {
    /// The slowly varying part of the next sample's noise ([`GyroNoise::drift`]).
    pub fn drift(&self) -> [f64; 3] {
        self.noise.drift()
    }
}

impl Iterator for GyroStream<'_> {
    type Item = GyroSample;

    fn next(&mut self) -> Option<GyroSample> {
        if self.next >= self.samples {
            return None;
        }
        let index = self.next;
        self.next += 1;
        let g = &self.gyro;
        let stamp_ns = g.stamp_ns(self.start_time_ns, index);
        let t_s = g.motion_time_s(self.start_time_ns, stamp_ns);
        let state = self.motion.state(t_s);
        let ideal = g.ideal_output(&state);
        let noise = self.noise.next().expect("the noise never ends");
        let mut raw = [0.0; 3];
        let mut saturated = [false; 3];
        for i in 0..3 {
            (raw[i], saturated[i]) = g.quantise(ideal[i] + noise[i]);
        }
        Some(GyroSample {
            index,
            stamp_ns,
            t_s,
            rate_body: arr(&state.rate_body),
            ideal: arr(&ideal),
            raw,
            saturated,
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = usize::try_from(self.samples - self.next).unwrap_or(usize::MAX);
        (left, Some(left))
    }
}

/// The samples a simulation of `motion` with first frame at `start_time_ns` and seed `seed`
/// writes for `gyro`: those with gyro-clock stamps in `[gyro.stamp_ns(start_time_ns, 0),
/// end_ns)`, sample `k` measuring the motion at `gyro.motion_time_s(start_time_ns, stamp)`,
/// its noise from [`GyroNoise`] seeded with [`gyro_noise_seed`]`(seed)`.
pub fn gyro_samples<'a>(
    motion: &'a Motion,
    start_time_ns: u64,
    gyro: &GyroOptions,
    seed: u64,
    end_ns: u64,
) -> GyroStream<'a> {
    GyroStream {
        motion,
        gyro: *gyro,
        start_time_ns,
        next: 0,
        samples: gyro.sample_count(start_time_ns, end_ns),
        noise: GyroNoise::new(gyro, gyro_noise_seed(seed)),
    }
}

/// The noise-free gyro output `K w(t + dt) + b + G f(t + dt)` of a simulation's gyro at the
/// gyro-clock stamp `stamp_ns`, recomputed from its truth (`None` without a gyro).
pub fn gyro_truth_rate(truth: &Truth, stamp_ns: u64) -> Option<Vector3<f64>> {
    let g = truth.gyro.as_ref()?;
    let t = g
        .options
        .motion_time_s(truth.options.start_time_ns, stamp_ns);
    Some(g.options.ideal_output(&truth.motion.state(t)))
}

impl Truth {
    /// The simulation's gyro samples, noise included, recomputed from the truth: the values
    /// the recording holds (`None` without a gyro).
    pub fn gyro_samples(&self) -> Option<GyroStream<'_>> {
        let g = self.gyro.as_ref()?;
        Some(gyro_samples(
            &self.motion,
            self.options.start_time_ns,
            &g.options,
            self.seed,
            g.end_ns,
        ))
    }
}

/// The `sensor_msgs/msg/Imu` message of a sample: `angular_velocity` the output, its
/// covariance diagonal `variance` (`+inf` on a saturated axis); no orientation and no
/// acceleration (covariance element 0 = -1, REP 145).
fn imu_message(s: &GyroSample, variance: f64) -> Imu {
    let mut no_estimate = [0.0; 9];
    no_estimate[0] = -1.0;
    let mut cov = [0.0; 9];
    for i in 0..3 {
        cov[4 * i] = if s.saturated[i] {
            f64::INFINITY
        } else {
            variance
        };
    }
    Imu {
        header: Header {
            stamp: Time::from_nanos(s.stamp_ns),
            frame_id: GYRO_FRAME_ID.into(),
        },
        orientation: Quaternion::default(),
        orientation_covariance: no_estimate,
        angular_velocity: RosVector3 {
            x: s.raw[0],
            y: s.raw[1],
            z: s.raw[2],
        },
        angular_velocity_covariance: cov,
        linear_acceleration: RosVector3::default(),
        linear_acceleration_covariance: no_estimate,
    }
}

/// The gyro's output while a simulation writes it.
struct GyroWriter<'a> {
    stream: std::iter::Peekable<GyroStream<'a>>,
    topic: &'a str,
    variance: f64,
    saturated: [u64; 3],
    written: u64,
}

impl GyroWriter<'_> {
    /// Writes the samples stamped up to `until_ns` (all that are left: `None`).
    fn write_until(
        &mut self,
        writer: &mut RecordingWriter,
        until_ns: Option<u64>,
    ) -> Result<(), SimError> {
        while let Some(s) = self
            .stream
            .next_if(|s| until_ns.is_none_or(|u| s.stamp_ns <= u))
        {
            writer.write_ros2(
                self.topic,
                s.stamp_ns,
                s.stamp_ns,
                &imu_message(&s, self.variance),
            )?;
            for (n, &sat) in self.saturated.iter_mut().zip(&s.saturated) {
                *n += u64::from(sat);
            }
            self.written += 1;
        }
        Ok(())
    }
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
    /// The gyro, if simulated (its samples: [`Truth::gyro_samples`], [`gyro_truth_rate`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro: Option<GyroTruth>,
}

/// Truth of the gyro: what recomputes every sample ([`Truth::gyro_samples`]) with the
/// simulation's seed and motion, and the noise levels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroTruth {
    /// Its topic (the rig's `topics.gyro`).
    pub topic: String,
    /// Its `header.frame_id`.
    pub frame_id: String,
    /// The gyro as simulated: the errors `K`, `b`, `G`, the clock offset `dt`, rate, noise
    /// levels, quantisation and range.
    pub options: GyroOptions,
    /// Seed of the noise stream ([`gyro_noise_seed`] of the simulation's seed).
    pub noise_seed: u64,
    /// Samples written.
    pub samples: u64,
    /// Stamp of the first (gyro clock, ns).
    pub first_stamp_ns: u64,
    /// Stamps are below this (gyro clock, ns): the camera-clock end of the last frame period,
    /// `start_time_ns + round(frames 1e9 / rate_hz)`.
    pub end_ns: u64,
    /// Angle random walk `N` (rad/sqrt(s)).
    pub arw_rad_sqrt_s: f64,
    /// Per-sample standard deviation of the white rate noise, `N / sqrt(h)` (rad/s).
    pub white_sigma_rad_s: f64,
    /// Bias instability `B` (rad/s), the Gauss-Markov bias's Allan peak.
    pub bias_instability_rad_s: f64,
    /// Its correlation time `tau_c` (s).
    pub bias_correlation_s: f64,
    /// Its steady-state standard deviation, `B / GM_ALLAN_PEAK` (rad/s).
    pub gauss_markov_sigma_rad_s: f64,
    /// Averaging time of its Allan peak, `GM_ALLAN_PEAK_TAU tau_c` (s).
    pub bias_instability_tau_s: f64,
    /// Rate random walk (rad/s/sqrt(s)).
    pub rrw_rad_s_sqrt_s: f64,
    /// Samples at the range's limit, per axis.
    pub saturated: [u64; 3],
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

/// Checks the options and the rig and returns the rig's true cameras (each camera must name a
/// calibration file: the simulation's truth).
pub fn checked_true_cameras(rig: &Rig, options: &SimOptions) -> Result<Vec<Camera>, SimError> {
    options.validate()?;
    rig.validate(Path::new("<rig>"))
        .map_err(|e| SimError::Rig(e.to_string()))?;
    rig.cameras
        .iter()
        .map(|c| {
            c.model.ok_or_else(|| {
                SimError::Rig(format!(
                    "camera `{}` has no true model (give it a calibration file)",
                    c.id
                ))
            })
        })
        .collect()
}

/// Simulates `rig` (each camera needs its true model, [`gyrocal_io::files::rig::RigCamera::model`]) and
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
    let cameras = checked_true_cameras(rig, options)?;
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
    // `validate` bounds the spot frames; the calibration sequence's length also depends on
    // the rig's markers, so it is bounded here, before any file is created.
    if n_cal.saturating_add(n_spot) > 100_000_000 {
        return Err(SimError::Options {
            field: "frames_per_marker".into(),
            problem: format!(
                "{} frames per marker for {} markers, with {n_spot} spot frames, make more than \
                 1e8 frames",
                options.frames_per_marker,
                markers.len()
            ),
        });
    }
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
    // The gyro covers the recording: stamps (its clock) from its first sample up to the end of
    // the last frame period (camera clock), interleaved with the frames in log-time order.
    let end_ns = stamp(total);
    let mut gyro = match &options.gyro {
        Some(g) => {
            let first = g.stamp_ns(options.start_time_ns, 0);
            if first >= end_ns {
                return Err(SimError::Options {
                    field: "gyro.start_delay_s".into(),
                    problem: format!(
                        "the first gyro sample ({first} ns) is after the recording's end ({end_ns} ns)"
                    ),
                });
            }
            if g.sample_count(options.start_time_ns, end_ns) > 1_000_000_000 {
                return Err(SimError::Options {
                    field: "gyro.rate_hz".into(),
                    problem: "more than 1e9 gyro samples".into(),
                });
            }
            Some(GyroWriter {
                stream: gyro_samples(&motion, options.start_time_ns, g, options.seed, end_ns)
                    .peekable(),
                topic: &rig.topics.gyro,
                variance: g.white_sigma().powi(2) + g.lsb * g.lsb / 12.0,
                saturated: [0; 3],
                written: 0,
            })
        }
        None => None,
    };
    let mut cal_truth = Vec::new();
    let mut spot_truth = Vec::new();
    let axes = [rig.screen1.axes(), rig.screen2.axes()];
    for k in 0..total {
        let ns = stamp(k);
        if let Some(g) = &mut gyro {
            g.write_until(&mut writer, Some(ns))?;
        }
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
            let (spots, inside) = rig
                .beam_spots(&state.matrix, &state.origin, separation)
                .ok_or_else(|| {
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
        // Stop between frames; the recording's temporary file goes with the writer.
        gyrocal_output::interrupt::check()?;
    }
    if let Some(g) = &mut gyro {
        g.write_until(&mut writer, None)?;
    }
    let gyro_truth = options.gyro.as_ref().zip(gyro).map(|(g, w)| GyroTruth {
        topic: rig.topics.gyro.clone(),
        frame_id: GYRO_FRAME_ID.into(),
        options: *g,
        noise_seed: gyro_noise_seed(options.seed),
        samples: w.written,
        first_stamp_ns: g.stamp_ns(options.start_time_ns, 0),
        end_ns,
        arw_rad_sqrt_s: g.arw_rad_sqrt_s,
        white_sigma_rad_s: g.white_sigma(),
        bias_instability_rad_s: g.bias_instability_rad_s,
        bias_correlation_s: g.bias_correlation_s,
        gauss_markov_sigma_rad_s: g.gauss_markov_sigma(),
        bias_instability_tau_s: GM_ALLAN_PEAK_TAU * g.bias_correlation_s,
        rrw_rad_s_sqrt_s: g.rrw_rad_s_sqrt_s,
        saturated: w.saturated,
    });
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
        gyro: gyro_truth,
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

#[cfg(test)]
mod tests {
    use super::*;
    use gyrocal_core::spot::{noiseless, pixel_fraction};

    fn spot(u: f64, v: f64, major: f64, minor: f64, angle: f64, electrons: f64) -> SimSpot {
        SimSpot {
            u,
            v,
            sigma_major: major,
            sigma_minor: minor,
            angle,
            electrons,
        }
    }

    /// Spot layouts on a 97 x 61 image: lone, overlapping, on and over every border, bridged
    /// (A and C apart, B meeting both), saturating, larger than the image, out of reach.
    fn layouts() -> Vec<Vec<SimSpot>> {
        vec![
            vec![],
            vec![SimSpot::round(40.3, 30.7, 1.2, 5e4)],
            vec![
                spot(20.25, 15.5, 3.0, 1.0, 0.6, 8e4),
                SimSpot::round(24.9, 18.1, 1.5, 3e4),
            ],
            vec![
                spot(-1.7, 10.2, 2.0, 1.3, -0.4, 1e5),
                SimSpot::round(96.6, 60.4, 1.0, 4e4),
                SimSpot::round(100.5, 30.0, 1.5, 6e4),
                spot(50.0, -4.0, 0.8, 0.5, 1.1, 2e4),
                SimSpot::round(0.0, 0.0, 0.05, 1e4),
            ],
            vec![
                SimSpot::round(10.0, 30.0, 1.0, 3e4),
                SimSpot::round(70.0, 30.0, 1.0, 3e4),
                spot(40.0, 31.5, 3.5, 0.7, 0.05, 5e4),
            ],
            vec![
                SimSpot::round(60.2, 20.8, 2.0, 1e9),
                SimSpot::round(63.0, 22.0, 1.0, 5e3),
            ],
            vec![
                SimSpot::round(48.0, 30.0, 30.0, 1e7),
                SimSpot::round(12.3, 44.4, 0.7, 2e4),
            ],
            vec![SimSpot::round(-200.0, 30.0, 1.0, 1e5)],
        ]
    }

    fn full_image<T: SimPixel>(w: usize, h: usize, spots: &[SimSpot], opts: &SimOptions) -> Vec<T> {
        let mut buf = vec![T::from_dn(0); w * h];
        render_spots(
            &mut buf,
            w,
            h,
            w,
            spots,
            &opts.sensor_model(),
            &mut noiseless,
        )
        .unwrap();
        buf
    }

    #[test]
    fn noiseless_windows_equal_the_whole_image_render() {
        let (w, h) = (97, 61);
        for bits in [8, 16] {
            let opts = SimOptions {
                noise: false,
                bit_depth: bits,
                ..SimOptions::default()
            };
            for (i, spots) in layouts().iter().enumerate() {
                let mut rng = StdRng::seed_from_u64(1);
                if bits == 8 {
                    let fast: Vec<u8> = render_pixels(w, h, spots, &opts, &mut rng);
                    assert!(
                        fast == full_image::<u8>(w, h, spots, &opts),
                        "layout {i}, 8 bit"
                    );
                } else {
                    let fast: Vec<u16> = render_pixels(w, h, spots, &opts, &mut rng);
                    assert!(
                        fast == full_image::<u16>(w, h, spots, &opts),
                        "layout {i}, 16 bit"
                    );
                }
            }
        }
    }

    #[test]
    fn overlapping_windows_merge_into_disjoint_ones() {
        let win = |x0, y0, x1, y1| Window { x0, y0, x1, y1 };
        // The third window bridges the first two, which do not meet.
        let merged = merged_windows(
            [
                win(0, 0, 4, 4),
                win(10, 0, 14, 4),
                win(3, 2, 11, 3),
                win(20, 20, 21, 21),
            ]
            .into_iter(),
        );
        assert_eq!(merged, vec![win(0, 0, 14, 4), win(20, 20, 21, 21)]);
        // Reach 9 px, clipped to the 10 x 10 image.
        let s = SimSpot::round(-3.5, 2.25, 1.0, 1.0);
        assert_eq!(Window::around(&s, 10, 10), Some(win(0, 0, 6, 9)));
        assert_eq!(
            Window::around(&SimSpot::round(-12.5, 2.0, 1.0, 1.0), 10, 10),
            None
        );
    }

    #[test]
    fn noisy_spots_have_the_expected_mean_and_spread() {
        // Overlapping spots and one over the border, 16-bit (noise >> 1 DN, so the mean of the
        // rounded values is the mean charge in DN).
        let (w, h) = (48, 40);
        let spots = [
            spot(20.3, 18.6, 3.5, 2.0, 0.7, 6e4),
            SimSpot::round(26.1, 22.0, 2.5, 4e4),
            SimSpot::round(46.8, 5.5, 2.0, 3e4),
        ];
        let opts = SimOptions {
            bit_depth: 16,
            ..SimOptions::default()
        };
        let m = opts.sensor_model();
        let images = 300;
        let (mut sum, mut sum2) = (vec![0.0; w * h], vec![0.0; w * h]);
        for seed in 0..images {
            let px: Vec<u16> = render_pixels(w, h, &spots, &opts, &mut StdRng::seed_from_u64(seed));
            for ((s, s2), &v) in sum.iter_mut().zip(&mut sum2).zip(&px) {
                *s += f64::from(v);
                *s2 += f64::from(v) * f64::from(v);
            }
        }
        let n = images as f64;
        let (mut chi2, mut var_ratio, mut lit) = (0.0, 0.0, 0);
        for y in 0..h {
            for x in 0..w {
                let light: f64 = spots
                    .iter()
                    .map(|s| s.electrons * pixel_fraction(s, x as f64, y as f64))
                    .sum();
                if light < 50.0 {
                    continue;
                }
                let charge = m.background_e + light;
                let expect = m.black_level_dn + charge / m.gain_e_per_dn;
                let var = (charge + m.read_noise_e * m.read_noise_e) / m.gain_e_per_dn.powi(2)
                    + 1.0 / 12.0;
                let i = y * w + x;
                let mean = sum[i] / n;
                let z = (mean - expect) / (var / n).sqrt();
                assert!(z.abs() < 5.0, "pixel ({x}, {y}): z = {z}");
                chi2 += z * z;
                var_ratio += (sum2[i] - n * mean * mean) / (n - 1.0) / var;
                lit += 1;
            }
        }
        let dof = f64::from(lit);
        assert!(lit > 100, "{lit}");
        assert!(
            (chi2 - dof).abs() < 5.0 * (2.0 * dof).sqrt(),
            "{chi2} over {lit}"
        );
        // Sample variances of n Gaussian values: relative spread sqrt(2 / (n - 1)) each.
        let spread = var_ratio / dof - 1.0;
        assert!(
            spread.abs() < 5.0 * (2.0 / (n - 1.0) / dof).sqrt(),
            "{spread}"
        );
    }

    #[test]
    fn table_draws_the_distribution_within_half_an_entry() {
        let n = TABLE_LEN as f64;
        for (bits, background_e, read_noise_e, black_level_e) in [
            (8, 1000.0, 15.0, 400.0),
            (16, 1000.0, 15.0, 400.0),
            (16, 8.0, 0.4, 400.0),
            (16, 20.0, 30.0, 0.0),
            (8, 0.0, 0.0, 400.0),
        ] {
            let opts = SimOptions {
                bit_depth: bits,
                background_e,
                read_noise_e,
                black_level_e,
                ..SimOptions::default()
            };
            let model = opts.sensor_model();
            let table = BackgroundTable::<u16>::new(&model, model.full_scale_dn);
            let (first, pmf) = background_pmf(&model, model.full_scale_dn);
            let total: f64 = pmf.iter().sum();
            assert!((total - 1.0).abs() < 1e-12, "{total}");
            // P(DN <= k) of the draws: the central entries, 1 / N each, and the tails, the
            // lowest and highest 1 / N of the distribution.
            let (mut f, mut below) = (0.0, 0);
            for (k, p) in pmf.iter().enumerate() {
                f += p;
                let dn = first + k as u16;
                while below < TABLE_LEN - 2 && table.central[below + 1] <= dn {
                    below += 1;
                }
                let g = f.min(1.0 / n) + below as f64 / n + (f - (1.0 - 1.0 / n)).max(0.0);
                assert!(
                    (g - f).abs() <= 0.5 / n + 1e-12,
                    "{bits} bit, {background_e} e: DN {dn}: {g} vs {f}"
                );
            }
            // The tail draws follow the distribution's lowest and highest 1 / N.
            let mut rng = StdRng::seed_from_u64(3);
            for (index, lowest) in [(0, true), (u16::MAX, false)] {
                let draws = 20_000;
                let mut cond = 0.0;
                let mut mean = 0.0;
                let mut var = 0.0;
                let mut f = 0.0;
                for (k, p) in pmf.iter().enumerate() {
                    let before = f;
                    f += p;
                    let tail = if lowest {
                        f.min(1.0 / n) - before.min(1.0 / n)
                    } else {
                        (f - (1.0 - 1.0 / n)).max(0.0) - (before - (1.0 - 1.0 / n)).max(0.0)
                    } * n;
                    let dn = f64::from(first) + k as f64;
                    cond += tail;
                    mean += tail * dn;
                    var += tail * dn * dn;
                }
                var -= mean * mean;
                assert!((cond - 1.0).abs() < 1e-6, "{cond}");
                let drawn = (0..draws)
                    .map(|_| f64::from(table.tail(index, &mut rng)))
                    .sum::<f64>()
                    / f64::from(draws);
                assert!(
                    (drawn - mean).abs() <= 5.0 * (var.max(0.0) / f64::from(draws)).sqrt() + 1e-9,
                    "{bits} bit, {background_e} e, tail {index}: {drawn} vs {mean}"
                );
            }
        }
    }

    #[test]
    fn background_tables_are_kept_per_model_and_pixel_type() {
        let m = SensorModel {
            background_e: 321.0,
            ..SimOptions::default().sensor_model()
        };
        let a = background_table::<u8>(&m, 255);
        assert!(Arc::ptr_eq(&a, &background_table::<u8>(&m, 255)));
        let other = SensorModel {
            read_noise_e: 16.0,
            ..m
        };
        assert!(!Arc::ptr_eq(&a, &background_table::<u8>(&other, 255)));
        let wide = background_table::<u16>(&m, 255);
        assert!(
            wide.central
                .iter()
                .zip(a.central.iter())
                .all(|(&w, &n)| w == u16::from(n))
        );
    }

    #[test]
    fn normal_mass_matches_known_values() {
        let inf = f64::INFINITY;
        let close = |a: f64, b: f64, rel: f64| (a - b).abs() <= rel * b.abs();
        assert!(close(normal_mass(-inf, inf), 1.0, 1e-14));
        assert!(close(normal_mass(-inf, 0.0), 0.5, 1e-14));
        assert!(close(normal_mass(1.0, 2.0), 0.135_905_121_983_277_9, 1e-13));
        assert!(close(
            normal_mass(-inf, -3.0),
            1.349_898_031_630_094_6e-3,
            1e-13
        ));
        assert!(close(
            normal_mass(6.0, inf),
            9.865_876_450_376_946e-10,
            1e-10
        ));
        assert_eq!(normal_mass(2.0, 1.0), 0.0);
    }
}
