//! The text files a lab writes or keeps: the rig description (TOML), sensor descriptions
//! (TOML), camera calibration files (JSON) and calibration point files.

pub mod camera_file;
pub mod points;
pub mod rig;
pub mod sensor_file;
