//! The options of a simulation and its errors: what a scenario is made of ([`SimOptions`], with
//! the motion's [`MotionOptions`] and the recording's [`Compression`]), checked in one place
//! ([`SimOptions::validate`]) before anything is simulated, and [`SimError`], the error of
//! every part of the simulator.

use crate::gyro::GyroOptions;
use crate::speckle::{ImageSpeckle, image_speckle};
use gyrocal_core::camera::Sensor;
use gyrocal_core::spot::SensorModel;
use gyrocal_mcap::{ImageError, RecordingError};
use gyrocal_output::write::WriteError;
use serde::{Deserialize, Serialize};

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

/// Smallest non-zero speckle contrast: fainter, a spot's speckle is below its shot noise.
pub const MIN_SPECKLE_CONTRAST: f64 = 0.01;
/// Smallest speckle grain (px); finer grains are independent from pixel to pixel all the same.
pub const MIN_SPECKLE_GRAIN_PX: f64 = 0.1;
/// Largest speckle grain (px).
pub const MAX_SPECKLE_GRAIN_PX: f64 = 10.0;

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
    /// Camera-clock time of the first frame (ns since the Unix epoch); by default
    /// [`DEFAULT_START_TIME_NS`].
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
    /// Spots as the beams' footprints: a beam of round cross-section (`spot_sigma_mm` across
    /// it) meeting a screen obliquely draws an ellipse stretched by `1 / cos(incidence)` along
    /// the beam. Default false: round spots of `spot_sigma_mm` on the screen.
    pub beam_footprint: bool,
    /// Contrast of the laser spots' speckle in the images (standard deviation over mean of the
    /// pattern's intensity, in `[0, 1]`): 0 (the default) renders smooth spots, 1 fully
    /// developed speckle, 0.2 to 0.6 what a matte screen typically gives once the pattern is
    /// averaged over the lens' aperture and a pixel. See `docs/simulator.md`, "Speckle".
    pub speckle_contrast: f64,
    /// Grain size of the speckle (px): the standard deviation of the Gaussian autocorrelation
    /// of the pattern's intensity in the image. Default 1.
    pub speckle_grain_px: f64,
    /// The cameras' lens, as its working f-number: when given, each camera's speckle contrast
    /// and grain are those a matte screen's laser spot makes through this aperture at
    /// `laser_wavelength_nm` on that camera's pixels (binned pixels average more grains:
    /// [`crate::speckle::image_speckle`]), instead of `speckle_contrast` and
    /// `speckle_grain_px`, which must then be left at their defaults. Default none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speckle_f_number: Option<f64>,
    /// The lasers' wavelength (nm), for the speckle from `speckle_f_number`. Default 650.
    pub laser_wavelength_nm: f64,
    /// A new speckle pattern in every frame, as a diffuser that changes it faster than the
    /// frame rate gives. Default false: the pattern is fixed to each camera's view of its
    /// screen (a still screen), so a spot that moves less than its own size between frames
    /// keeps much of its speckle, and the centroids' speckle errors are correlated in time.
    pub speckle_per_frame: bool,
    /// Uneven illumination of the screens: a background rising linearly across each image by
    /// this much (DN, >= 0; light, so with its shot noise) from the image's darkest corner to its
    /// brightest. Default 0.
    pub background_ramp_dn: f64,
    /// Direction in which the background ramp rises (rad, from +u towards +v). Default 0.
    pub background_ramp_angle_rad: f64,
    /// A lit room: lamps light the screens unevenly. Each camera's background gains an ambient
    /// level of a quarter of this (DN, >= 0) and three broad glows (Gaussians of about a sixth
    /// of the image's width) peaking at a half to the whole of it, placed per camera and the
    /// same in every frame; light, so with its shot noise. Default 0 (a dark room).
    pub room_light_dn: f64,
    /// Stray reflections: each laser spot's ghost, the lens' internal reflection, at the spot's
    /// image point mirrored through the image's centre, `ghost_blur` times the spot's size,
    /// with this fraction of its light (in `[0, 1]`; coated lenses give 0.001 to 0.05, a
    /// window or a filter in front of the lens more). Default 0.
    pub ghost_fraction: f64,
    /// A ghost's size over its spot's (>= 1). Default 1.5.
    pub ghost_blur: f64,
    /// A CCD's blooming: the charge beyond a pixel's full well (`full_well_e`) spills into its
    /// column's neighbours, half each way, until none holds more, so a spot brighter than the
    /// full well draws a saturated trail along its column. Default false (a CMOS sensor's
    /// anti-blooming drains the excess: its spots saturate without a trail).
    pub blooming: bool,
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

/// The first frame of a simulated recording by default: 2026-01-01T00:00:00 UTC, a fixed date
/// (so that files are reproducible) on a real epoch (so that every timeline reads a real date).
pub const DEFAULT_START_TIME_NS: u64 = 1_767_225_600_000_000_000;

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            seed: 1,
            duration_s: 10.0,
            rate_hz: 200.0,
            start_time_ns: DEFAULT_START_TIME_NS,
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
            beam_footprint: false,
            speckle_contrast: 0.0,
            speckle_grain_px: 1.0,
            speckle_f_number: None,
            laser_wavelength_nm: 650.0,
            speckle_per_frame: false,
            background_ramp_dn: 0.0,
            background_ramp_angle_rad: 0.0,
            room_light_dn: 0.0,
            ghost_fraction: 0.0,
            ghost_blur: 1.5,
            blooming: false,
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

    /// The speckle of the laser spots in the images of a camera with `sensor`: from the lens
    /// (`speckle_f_number`) or as given; `None` for smooth spots.
    pub fn speckle_for(&self, sensor: &Sensor) -> Option<ImageSpeckle> {
        match self.speckle_f_number {
            Some(n) => {
                let mut s = image_speckle(n, self.laser_wavelength_nm, sensor);
                s.grain_px = s.grain_px.clamp(MIN_SPECKLE_GRAIN_PX, MAX_SPECKLE_GRAIN_PX);
                Some(s)
            }
            None => self.given_speckle(),
        }
    }

    /// The speckle `speckle_contrast` and `speckle_grain_px` give, the same in every camera;
    /// `None` for smooth spots.
    pub fn given_speckle(&self) -> Option<ImageSpeckle> {
        (self.speckle_contrast > 0.0).then_some(ImageSpeckle {
            contrast: self.speckle_contrast,
            grain_px: self.speckle_grain_px,
            grain_um: f64::NAN,
        })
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
        if !(0.0..=1.0).contains(&self.speckle_contrast) {
            return bad(
                "speckle_contrast",
                format!("{} must be in [0, 1]", self.speckle_contrast),
            );
        }
        if !(self.speckle_contrast >= MIN_SPECKLE_CONTRAST || self.speckle_contrast == 0.0) {
            return bad(
                "speckle_contrast",
                format!(
                    "{} is below {MIN_SPECKLE_CONTRAST}: a speckle that faint changes nothing \
                     the shot noise does not; give 0 for smooth spots",
                    self.speckle_contrast
                ),
            );
        }
        if !(self.speckle_grain_px.is_finite()
            && (MIN_SPECKLE_GRAIN_PX..=MAX_SPECKLE_GRAIN_PX).contains(&self.speckle_grain_px))
        {
            return bad(
                "speckle_grain_px",
                format!(
                    "{} must be in [{MIN_SPECKLE_GRAIN_PX}, {MAX_SPECKLE_GRAIN_PX}] px",
                    self.speckle_grain_px
                ),
            );
        }
        if let Some(n) = self.speckle_f_number {
            if !(n.is_finite() && (0.5..=64.0).contains(&n)) {
                return bad(
                    "speckle_f_number",
                    format!("{n} must be a lens' f-number, in [0.5, 64]"),
                );
            }
            if self.speckle_contrast != 0.0 || self.speckle_grain_px != 1.0 {
                return bad(
                    "speckle_f_number",
                    "gives the speckle's contrast and grain from the lens: leave \
                     speckle_contrast and speckle_grain_px at their defaults (0 and 1), or give \
                     them instead of the f-number"
                        .into(),
                );
            }
        }
        if !(self.laser_wavelength_nm.is_finite()
            && (200.0..=2000.0).contains(&self.laser_wavelength_nm))
        {
            return bad(
                "laser_wavelength_nm",
                format!("{} must be in [200, 2000] nm", self.laser_wavelength_nm),
            );
        }
        if !(self.background_ramp_dn.is_finite() && self.background_ramp_dn >= 0.0) {
            return bad(
                "background_ramp_dn",
                format!("{} must be finite and >= 0", self.background_ramp_dn),
            );
        }
        if !(self.room_light_dn.is_finite() && self.room_light_dn >= 0.0) {
            return bad(
                "room_light_dn",
                format!("{} must be finite and >= 0", self.room_light_dn),
            );
        }
        if !(0.0..=1.0).contains(&self.ghost_fraction) {
            return bad(
                "ghost_fraction",
                format!("{} must be in [0, 1]", self.ghost_fraction),
            );
        }
        if !(self.ghost_blur.is_finite() && self.ghost_blur >= 1.0) {
            return bad(
                "ghost_blur",
                format!("{} must be finite and >= 1", self.ghost_blur),
            );
        }
        if !self.background_ramp_angle_rad.is_finite() {
            return bad("background_ramp_angle_rad", "not finite".into());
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
