//! Fixtures the gyrocal tests, benchmarks and studies share: the test data directory, Willson's
//! Star-I sensor, the analytic tactical-gyro scenario and its Monte Carlo, and (feature `sim`)
//! the Monte Carlo with the image pipeline's noise, the study of what the free swing resolves
//! of the rate model's further terms, and the rendered pipeline on spots with real-world
//! effects.
//!
//! A dev-dependency only: production code does not depend on this crate.

pub mod gyro;
#[cfg(feature = "sim")]
pub mod pipeline;
#[cfg(feature = "sim")]
pub mod rate_model;
#[cfg(feature = "sim")]
pub mod rendered;
pub mod study;

use gyrocal_core::camera::Sensor;
use std::path::PathBuf;

/// The repository's test data directory, `tests/data`.
pub fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data")
}

/// A file or directory under [`data_dir`].
pub fn data(name: &str) -> PathBuf {
    data_dir().join(name)
}

/// Willson's Photometrics Star I, the camera of the Tsai reference data
/// (`tests/data/star-i.toml`).
pub fn star_i() -> Sensor {
    Sensor {
        ncx: 576.0,
        nfx: 576.0,
        dx: 0.023,
        dy: 0.023,
        width: 576,
        height: 384,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn star_i_is_the_sensor_file() {
        let f = gyrocal_io::read_sensor_file(&super::data("star-i.toml")).unwrap();
        assert_eq!(f.sensor, super::star_i());
    }
}
