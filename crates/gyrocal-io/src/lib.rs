//! # gyrocal-io
//!
//! Files in and out for gyrocal, shared by the command line, the viewer and the Python package
//! so that all three read and write the same formats: point files, sensor descriptions, camera
//! calibration files, and simulated data. Writes are atomic and never overwrite silently.

pub mod arrays;
pub mod attitude_output;
pub mod camera_file;
pub mod evaluate;
pub mod gyro;
pub mod gyro_rates;
pub mod interrupt;
pub mod markers;
pub mod pipeline;
pub mod plot;
pub mod points;
pub mod recording;
pub mod rig;
pub mod sensor_file;
pub mod sim;
pub mod simulate;
pub mod simulation_files;
pub mod spot_level;
pub mod write;

pub use camera_file::{CalibrationRecord, CameraFile};
pub use points::{PointFileError, read_point_file};
pub use sensor_file::{SensorFile, SensorFileError, read_sensor_file};
pub use write::{WriteError, write_atomic};
