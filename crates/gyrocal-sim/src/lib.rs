//! # gyrocal-sim
//!
//! The rig simulated, so that every part of gyrocal can be checked against a known truth. See
//! `docs/simulator.md`.
//!
//! - [`simulate`] writes a recording of a rig (the marker calibration sequence, then the moving
//!   model's spots rendered into each camera's images, and a gyro with its error model) and its
//!   truth; its parts, each re-exported here:
//!   - [`SimOptions`] (module `options`): the scenario, checked before anything is simulated,
//!     and [`SimError`].
//!   - [`Motion`] (module `motion`): the model's smooth irregular motion; [`Motion::state`]
//!     gives the attitude, the body rate and the position at any time, analytically.
//!   - [`Blob`] (module `geometry`): light in the world, and where it lands in a camera
//!     ([`ideal_pixel`], [`image_spot`]); the rig's `beam_spots` intersects the beams with the
//!     screens.
//!   - [`render_camera_image`] (module `render`): what one camera sees (perspective-stretched
//!     Gaussian blobs with background, shot and read noise, quantisation and saturation).
//!   - [`GyroOptions`] (module `gyro`): the gyro in the model (`K w + b + G f + n` with the
//!     scale factors' asymmetry and nonlinearity and the g-squared term, quantised
//!     and saturated, on a clock of its own); [`GyroNoise`] its noise, [`gyro_samples`] its
//!     samples.
//!   - [`Truth`] (module `truth`): the truth file, [`read_truth`].
//!   - [`simulate`] itself (module `record`): the MCAP recording (images, markers, gyro
//!     samples in log-time order) and the truth JSON.
//! - [`files`]: a simulation written as the files the rest of the chain reads (recording,
//!   truth, rig with its true cameras).
//! - [`speckle`]: the speckle a camera sees of a laser spot, from its lens, the laser's
//!   wavelength and its pixels.
//! - [`spot_level`]: the same scenario at the level of the spots, for Monte Carlo studies that
//!   need tens of thousands of frames per run.
//! - [`evaluate`]: results against the truth, as normalised squared errors.
//! - [`reference_run`]: a gyro calibration against a reference with its own errors (survey,
//!   marker pixels, beam angles) and its uncertainty budget, checked against the truth.
//!
//! Nothing in a production path depends on this crate: only the tests, the demo and the Python
//! package's `simulate` do.

pub mod evaluate;
pub mod files;
mod geometry;
mod gyro;
mod motion;
mod options;
mod record;
pub mod reference_run;
mod render;
pub mod speckle;
pub mod spot_level;
mod truth;

pub use geometry::{Blob, beam_blob, ideal_pixel, image_spot, in_image, screen_blob};
pub use gyro::{
    GM_ALLAN_PEAK, GM_ALLAN_PEAK_TAU, GYRO_FRAME_ID, GyroGrade, GyroMagnitudes, GyroNoise,
    GyroOptions, GyroSample, GyroStream, RAD_S_PER_DEG_H, RAD_S_SQRT_S_PER_DEG_H_SQRT_H,
    RAD_SQRT_S_PER_DEG_SQRT_H, STANDARD_GRAVITY, arw_allan_deviation, gauss_markov_allan_deviation,
    gyro_noise, gyro_noise_seed, gyro_samples, rrw_allan_deviation,
};
pub use motion::{Motion, MotionState, Term};
pub use options::{Compression, MotionOptions, SimError, SimOptions};
pub use record::{Progress, checked_true_cameras, simulate};
pub use render::{Pixels, frame_seed, render_camera_image, view_seed};
pub use truth::{
    GyroTruth, MarkerFrameTruth, SpotFrameTruth, TRUTH_FORMAT, Truth, TruthCamera, gyro_truth_rate,
    read_truth,
};
