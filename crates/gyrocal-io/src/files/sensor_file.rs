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
use toml::Spanned;
use toml::de::{DeTable, DeValue, ValueDeserializer};

/// A sensor file's contents: the sensor's constants and the optional starting centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFile {
    /// The data-sheet constants (the file's keys other than `cx` and `cy`).
    pub sensor: Sensor,
    /// Starting image centre x (pixels).
    pub cx: Option<f64>,
    /// Starting image centre y (pixels).
    pub cy: Option<f64>,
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
///
/// The file is `Sensor`'s fields beside `cx` and `cy`. The document is parsed once with its
/// spans; the centre's keys are taken out and the rest read as a `Sensor`, so that an unknown
/// key or a bad value is reported at its line, as `toml::from_str` would.
pub fn parse_sensor(text: &str, path: &Path) -> Result<SensorFile, SensorFileError> {
    let parse_error = |mut e: toml::de::Error, key: Option<&str>| {
        e.set_input(Some(text));
        SensorFileError::Parse {
            path: path.to_owned(),
            message: match key {
                Some(key) => format!("`{key}`: {e}"),
                None => e.to_string(),
            },
        }
    };
    let document = DeTable::parse(text).map_err(|e| parse_error(e, None))?;
    let span = document.span();
    let mut rest = DeTable::new();
    let (mut cx, mut cy) = (None, None);
    for (key, value) in document.into_inner() {
        match key.get_ref().as_ref() {
            "cx" => cx = Some(value),
            "cy" => cy = Some(value),
            _ => {
                rest.insert(key, value);
            }
        }
    }
    let sensor = Sensor::deserialize(toml::de::Deserializer::from(Spanned::new(span, rest)))
        .map_err(|e| parse_error(e, None))?;
    let coordinate = |value: Option<Spanned<DeValue<'_>>>, key: &str| {
        value
            .map(|v| f64::deserialize(ValueDeserializer::from(v)))
            .transpose()
            .map_err(|e| parse_error(e, Some(key)))
    };
    let file = SensorFile {
        sensor,
        cx: coordinate(cx, "cx")?,
        cy: coordinate(cy, "cy")?,
    };
    file.sensor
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
        assert_eq!(ok.sensor.dpx(), 0.023);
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
        assert!(e.contains("pitch") && e.contains("line 7"), "{e}");
        // The centre's keys are read apart from the sensor's, still at their line.
        let e = parse_sensor(
            "ncx = 576\nnfx = 576\ndx = 0.023\ndy = 0.023\nwidth = 576\nheight = 384\ncy = 'x'\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`cy`") && e.contains("line 7"), "{e}");
        let e = parse_sensor(
            "ncx = 576\nnfx = 576\ndx = 0.023\ndy = 'wide'\nwidth = 576\nheight = 384\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("dy") && e.contains("line 4"), "{e}");
        let e = parse_sensor(
            "ncx = 576\nnfx = 576\ndx = -0.023\ndy = 0.023\nwidth = 576\nheight = 384\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`dx`"), "{e}");
    }
}
