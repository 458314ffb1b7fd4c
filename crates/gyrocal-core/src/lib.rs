//! # gyrocal-core
//!
//! The mathematics of gyrocal: Tsai's camera model and its calibration, and (in later modules)
//! triangulation of laser spots, the model's attitude, uncertainty propagation and the gyro error
//! model. The method follows Chen et al., "A new method for calibrating gyro sensors" (2007);
//! equation numbers in comments refer to that paper.
//!
//! The crate is `#![no_std]`. With no features it needs neither an allocator nor an operating
//! system: every solver works on borrowed slices with fixed-size matrices. `alloc` adds
//! conveniences returning owned collections; `std` (the default) adds `std::error::Error` impls.
//!
//! Conventions (see `docs/conventions.md` in the repository):
//! - lengths in millimetres, angles in radians, pixels with the origin at the top-left pixel's
//!   centre, u to the right, v down;
//! - camera frame: z along the optical axis, x right, y down (Tsai's convention; the paper's
//!   camera frame puts y along the axis, which is only a relabelling);
//! - every pose names its direction: `rotation` of a [`camera::Camera`] maps world to camera.
#![no_std]
#![cfg_attr(docsrs, feature(doc_cfg))]

#[cfg(feature = "alloc")]
extern crate alloc;
#[cfg(any(feature = "std", test))]
extern crate std;

pub mod association;
pub mod attitude;
pub mod calibration;
pub mod camera;
pub mod damping;
pub mod gyro;
pub mod math;
pub mod parallel;
pub mod rotation;
pub mod spot;
pub mod survey;
pub mod triangulation;
pub mod uncertainty;

pub use calibration::{
    CalibrationError, CalibrationOptions, InitialValues, Param, ParamSet, RobustLoss,
    TsaiCalibration, Variant, calibrate_tsai,
};
pub use camera::{Camera, CameraError, Sensor};
