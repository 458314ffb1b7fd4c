//! # gyrocal-sim
//!
//! The rig simulated, so that every part of gyrocal can be checked against a known truth:
//!
//! - [`simulate`]: a recording of a rig (the marker calibration sequence, then the moving
//!   model's spots rendered into each camera's images, and a gyro with its error model), with
//!   its truth.
//! - [`files`]: a simulation written as the files the rest of the chain reads (recording,
//!   truth, rig with its true cameras).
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
pub mod reference_run;
pub mod simulate;
pub mod spot_level;
