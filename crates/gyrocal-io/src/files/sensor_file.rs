//! Sensor description files (TOML): the data-sheet constants of a camera, and optionally the
//! image centre to start from.
//!
//! ```toml
//! ncx = 576        # sensor elements per line
//! nfx = 576        # pixels per line sampled by the frame grabber
//! dx = 0.023       # element pitch along x (mm)
//! dy = 0.023       # element pitch along y (mm)
//! width = 576      # image width (pixels)
//! height = 384     # image height (pixels)
//! cx = 258.0       # optional: starting image centre x (pixels)
//! cy = 204.0       # optional: starting image centre y (pixels)
//! ```

use gyrocal_core::Sensor;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A sensor file's contents.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorFile {
    /// Sensor elements per line.
    pub ncx: f64,
    /// Pixels per line as sampled.
    pub nfx: f64,
    /// Element pitch x (mm).
    pub dx: f64,
    /// Element pitch y (mm).
    pub dy: f64,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Starting image centre x (pixels).
    pub cx: Option<f64>,
    /// Starting image centre y (pixels).
    pub cy: Option<f64>,
}

impl SensorFile {
    /// The sensor constants.
    pub fn sensor(&self) -> Sensor {
        Sensor {
            ncx: self.ncx,
            nfx: self.nfx,
            dx: self.dx,
            dy: self.dy,
            width: self.width,
            height: self.height,
        }
    }
}

/// Errors reading a sensor file.
#[derive(Debug, thiserror::Error)]
pub enum SensorFileError {
    /// The file could not be read.
    #[error("cannot read sensor file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown field or lacks a required one.
    #[error("sensor file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (names the field and the line).
        message: String,
    },
    /// A constant is invalid.
    #[error("sensor file {path}: {source}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: gyrocal_core::CameraError,
    },
}

/// Reads and validates a sensor file.
pub fn read_sensor_file(path: &Path) -> Result<SensorFile, SensorFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| SensorFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_sensor(&text, path)
}

/// Parses sensor TOML; `path` is used in messages only.
pub fn parse_sensor(text: &str, path: &Path) -> Result<SensorFile, SensorFileError> {
    let file: SensorFile = toml::from_str(text).map_err(|e| SensorFileError::Parse {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    file.sensor()
        .validate()
        .map_err(|source| SensorFileError::Invalid {
            path: path.to_owned(),
            source,
        })?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        let p = Path::new("s.toml");
        let ok = parse_sensor(
            "ncx = 576\nnfx = 576\ndx = 0.023\ndy = 0.023\nwidth = 576\nheight = 384\ncx = 258\n",
            p,
        )
        .unwrap();
        assert_eq!(ok.sensor().dpx(), 0.023);
        assert_eq!(ok.cx, Some(258.0));
        let e = parse_sensor(
            "ncx = 576\nnfx = 576\ndx = 0.023\ndy = 0.023\nwidth = 576\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("height"), "{e}");
        let e = parse_sensor(
            "ncx = 576\nnfx = 576\ndx = 0.023\ndy = 0.023\nwidth = 576\nheight = 384\npitch = 3\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("pitch"), "{e}");
        let e = parse_sensor(
            "ncx = 576\nnfx = 576\ndx = -0.023\ndy = 0.023\nwidth = 576\nheight = 384\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`dx`"), "{e}");
    }
}
