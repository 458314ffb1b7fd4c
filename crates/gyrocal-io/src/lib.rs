//! # gyrocal-io
//!
//! gyrocal's files and runs, shared by the command line, the viewer and the Python package so
//! that all three read, compute and write the same way:
//!
//! - [`files`]: the rig description, sensor files, camera calibration files and point files.
//! - [`pipeline`]: a recording to the attitude of every frame: the lit markers of the camera
//!   calibration sequence, frames grouped by stamp, spots detected and associated, the attitude
//!   and its output (MCAP and CSV).
//! - [`gyro`]: the gyro's samples read from a recording, the fit of its error model against the
//!   attitude, the report and the residuals' Allan deviation.
//! - [`budget`]: the uncertainty budget: the optical reference's sources (camera calibration,
//!   marker survey, beam angles) and their propagation into the gyro's parameters.
//! - [`self_calibration`]: the rig's self-calibration from a recording (its marker sequence and
//!   spot frames together), its file and the budget's reference from it.
//! - [`run`]: the whole chain on a recording, cameras to the gyro's budget, into one directory
//!   (what `gyrocal run` and `gyrocal.run` do).
//! - [`parallel`]: rayon's pool driving the core's parallel work (one mechanism everywhere).
//! - [`arrays`]: recordings and results as flat arrays (what the Python package hands out).
//!
//! Recordings themselves are `gyrocal-mcap`'s; writes go through `gyrocal-output`. Nothing here
//! depends on the simulator.

pub mod arrays;
pub mod budget;
pub mod files;
pub mod gyro;
pub mod parallel;
pub mod pipeline;
pub mod run;
pub mod self_calibration;

pub use files::camera_file::{CalibrationRecord, CameraFile};
pub use files::points::{PointFileError, read_point_file};
pub use files::sensor_file::{SensorFile, SensorFileError, read_sensor_file};
