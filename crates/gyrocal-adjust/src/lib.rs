//! Rig self-calibration: one joint estimate of everything the optical reference rests on.
//!
//! The per-camera calibration (Tsai, `gyrocal_core::calibration`) sees only the 40-odd markers
//! of one camera, and carries their survey errors into the camera. The spot frames add what the
//! markers never give: thousands of points sweeping both screens, seen by every camera, under
//! one rigid-body constraint (four spots per frame on two beams fixed to the model). The bundle
//! adjustment estimates together
//!
//! - every camera's 11 parameters (the calibration's coordinates,
//!   [`gyrocal_core::calibration::perturbed_camera`]),
//! - the markers' positions, with their survey as a prior (a marker with no survey uncertainty
//!   is held exact),
//! - the two screens' planes (a weak prior at the rig file's plane keeps an unseen screen
//!   determined),
//! - the beams' angles on the model (with their measurement as a prior) and their separation,
//! - every frame's pose,
//!
//! from the marker pixels, the spot pixels (each spot predicted where its beam meets its screen's
//! plane, eq. 1 and 2 of the paper read forwards) and the priors. The frames' pose blocks are
//! eliminated (Schur complement), and the reduced system of the rig's parameters is solved with
//! faer's dense Cholesky factorisation, in Levenberg-Marquardt steps.
//!
//! The rig's covariance is the inverse of the reduced normal matrix; its share from each kind of
//! observation (`H^-1 H_g H^-1`, which sum to `H^-1`) is the uncertainty budget's split by
//! source. A marker whose survey disagrees with the images is named by its standardised survey
//! residual.

mod model;
mod solve;

pub use model::{PlaneParameters, spot_on_screen};
pub use solve::{
    Adjustment, CameraResiduals, MarkerResiduals, SHARE_NAMES, SURVEY_CHI2_LIMIT, Share, adjust,
};

use gyrocal_core::attitude::BeamGeometry;
use gyrocal_core::camera::Camera;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Parameters of one camera in the adjustment.
pub const CAMERA_PARAMS: usize = gyrocal_core::calibration::N_PARAMS;

/// A marker as surveyed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerPrior {
    /// The marker's id (for messages and the residuals).
    pub id: u32,
    /// Surveyed position (mm, world frame).
    pub world_mm: Vector3<f64>,
    /// The survey's covariance (mm^2); zero: the marker is held exact.
    pub covariance_mm2: Matrix3<f64>,
}

/// One camera's image of one marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerObservation {
    /// Camera (index into [`Problem::cameras`]).
    pub camera: usize,
    /// Marker (index into [`Problem::markers`]).
    pub marker: usize,
    /// Centroid (px).
    pub pixel: Vector2<f64>,
    /// Its standard deviation per coordinate (px).
    pub sigma_px: f64,
}

/// One camera's image of one of a frame's spots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpotObservation {
    /// Camera (index into [`Problem::cameras`]).
    pub camera: usize,
    /// The spot, `0..4` for `[A1, A2, B1, B2]`.
    pub spot: usize,
    /// Centroid (px).
    pub pixel: Vector2<f64>,
    /// Its covariance (px^2).
    pub covariance: Matrix2<f64>,
}

/// One spot frame: its pose to start from and its observations.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Header stamp (ns), for messages.
    pub stamp_ns: i128,
    /// World-to-body rotation to start from.
    pub attitude: Matrix3<f64>,
    /// Origin (mm) to start from (on beam B; beam A through `origin + h z_d`).
    pub origin: Vector3<f64>,
    /// The screen of each spot `[A1, A2, B1, B2]` (0: screen 1, 1: screen 2).
    pub screens: [usize; 4],
    /// The spots' observations.
    pub spots: Vec<SpotObservation>,
}

/// A screen's plane, `normal . x = offset`, and how loosely the rig file knows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScreenPrior {
    /// A point of the plane (mm).
    pub point: Vector3<f64>,
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Standard deviation of the plane's offset along its normal (mm).
    pub offset_sigma_mm: f64,
    /// Standard deviation of its tilt about either in-plane axis (rad).
    pub tilt_sigma_rad: f64,
}

/// The beams as measured on the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamPrior {
    /// The beams' angles as measured.
    pub geometry: BeamGeometry,
    /// Standard deviations of `alpha` and `beta` (rad); zero: held exact.
    pub sigma_rad: [f64; 2],
    /// Separation `h` to start from (mm); estimated from the frames.
    pub separation_mm: f64,
}

/// Everything the adjustment is given.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The cameras to start from (each camera's own calibration).
    pub cameras: Vec<Camera>,
    /// The markers as surveyed.
    pub markers: Vec<MarkerPrior>,
    /// The marker pixels.
    pub marker_observations: Vec<MarkerObservation>,
    /// The screens.
    pub screens: [ScreenPrior; 2],
    /// The beams.
    pub beams: BeamPrior,
    /// The spot frames.
    pub frames: Vec<Frame>,
}

/// Stops of the iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdjustOptions {
    /// Most Levenberg-Marquardt iterations.
    pub max_iterations: usize,
    /// Converged when the cost falls by less than this fraction in an iteration.
    pub tolerance: f64,
    /// A spot observation whose normalised residual (chi-square of its two coordinates) exceeds
    /// this at the first solution is left out, and the adjustment solved again: a mislabelled
    /// blob must not bend the rig.
    pub outlier_chi2: f64,
}

impl Default for AdjustOptions {
    fn default() -> Self {
        AdjustOptions {
            max_iterations: 50,
            tolerance: 1e-10,
            // Chi-square of 2 degrees of freedom at p = 1e-6.
            outlier_chi2: 27.6,
        }
    }
}

/// Fewest markers a camera must see: its 11 parameters need them before the spot frames, which
/// have no scale of their own, can refine them.
pub const MIN_MARKERS_PER_CAMERA: usize = 6;

/// Why the adjustment could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AdjustError {
    /// Too few markers for a camera.
    #[error(
        "camera {camera} sees {seen} markers; self-calibration needs at least {needed} per camera \
         (pass --no-self-calibration to calibrate each camera on its own)"
    )]
    TooFewMarkers {
        /// The camera's index.
        camera: usize,
        /// Markers it sees.
        seen: usize,
        /// Markers it needs.
        needed: usize,
    },
    /// An input is out of range.
    #[error("{what}: {message}")]
    Invalid {
        /// The offending input.
        what: String,
        /// What is wrong with it.
        message: String,
    },
    /// No spot frame to adjust with.
    #[error("no spot frame to adjust the rig with")]
    NoFrames,
    /// A point fell behind a camera or off the model.
    #[error("{what}: {message}")]
    Geometry {
        /// Where.
        what: String,
        /// What.
        message: String,
    },
    /// The normal equations are singular: some parameter is not determined.
    #[error(
        "the rig's normal equations are singular: {0} (a camera, screen or beam the data does \
         not determine)"
    )]
    Singular(String),
}
