//! The truth of a simulation, the JSON file beside its recording: the options, the rig and its
//! true cameras, the motion and every frame's ground truth, from which the gyro's samples are
//! recomputed ([`Truth::gyro_samples`], [`gyro_truth_rate`]).

use crate::gyro::{GyroOptions, GyroStream, gyro_samples};
use crate::motion::Motion;
use crate::options::SimOptions;
use gyrocal_io::files::camera_file::CameraFile;
use gyrocal_io::files::rig::{Rig, ScreenId};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The format tag of truth files.
pub const TRUTH_FORMAT: &str = "gyrocal-sim-truth/1";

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
    /// Seed of the noise stream ([`gyro_noise_seed`](crate::gyro_noise_seed) of the
    /// simulation's seed).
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

/// The noise-free gyro output (`GyroOptions::ideal_output`: `K w + b + G f` and the further
/// terms, at `t + dt`) of a simulation's gyro at the gyro-clock stamp `stamp_ns`, recomputed
/// from its truth (`None` without a gyro).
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
