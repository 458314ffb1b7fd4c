//! The uncertainty budget: what the optical reference rests on, the covariance of each of its
//! sources, and their propagation into the gyro's parameters.
//!
//! The reference's parameters are every camera's 11 (the calibration's coordinates,
//! [`crate::files::camera_file::PARAMETER_ORDER`], rig order) and the beams' two angles. Their
//! errors are common to every frame, so the gyro fit's statistical covariance, which sees only
//! the frame-to-frame noise, leaves them out. The sources:
//!
//! - **camera calibration**: the marker centroids' pixel noise, each camera on its own (the
//!   calibration's covariance with the survey's share of its residuals taken out,
//!   [`gyrocal_core::survey`]);
//! - **marker survey**: the markers' survey covariances (the rig file's `marker_sigma_mm`,
//!   `markers.sigma_mm`, `markers.covariance_mm2`) through each calibration's sensitivity to its
//!   markers; the cameras watching one screen share its markers and so are correlated;
//! - **beam angles**: the rig's `beams.alpha_sigma_rad` and `beams.beta_sigma_rad`.
//!
//! [`propagate`] carries them into the gyro parameters (`docs/uncertainty.md`).

pub mod propagate;

use crate::files::camera_file::CameraFile;
use crate::files::rig::Rig;
use gyrocal_core::attitude::BeamGeometry;
use gyrocal_core::calibration::{N_PARAMS as CAMERA_PARAMS, perturbed_camera};
use gyrocal_core::camera::Camera;
use nalgebra::{DMatrix, Matrix3, SMatrix};
use std::collections::BTreeMap;

pub use propagate::{FrameBlobs, GyroBudget, SourceStd, gyro_budget};

/// The reference's sources of uncertainty, in the order of the report.
pub const REFERENCE_SOURCES: [&str; 4] = [
    "camera calibration",
    "marker survey",
    "beam angles",
    "spot frames",
];

/// Why a budget cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum BudgetError {
    /// A camera's file does not match the rig or is malformed.
    #[error("camera {camera}: {message}")]
    Camera {
        /// Camera id.
        camera: String,
        /// What is wrong.
        message: String,
    },
    /// The rig cannot be used.
    #[error("{0}")]
    Rig(String),
    /// The gyro fit could not be evaluated on the moved reference.
    #[error("propagating the reference into the gyro fit: {0}")]
    Gyro(#[from] gyrocal_core::gyro::GyroError),
    /// Too few frames could be posed again.
    #[error("{0}")]
    Frames(String),
}

/// One source's covariance over the reference's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceSource {
    /// One of [`REFERENCE_SOURCES`].
    pub name: &'static str,
    /// Covariance (`11 n_cameras + 2` square).
    pub covariance: DMatrix<f64>,
}

/// The reference: its parameters' values and the covariance of each source.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// The cameras (rig order).
    pub cameras: Vec<Camera>,
    /// The beams.
    pub beams: BeamGeometry,
    /// The sources with a covariance (those taken as exact are in `exact`).
    pub sources: Vec<ReferenceSource>,
    /// Sources taken as exact, with why (the report names them).
    pub exact: Vec<String>,
    /// Cameras whose pixel noise the survey's stated uncertainty leaves no room for (their
    /// residuals are smaller than the survey alone would make them).
    pub survey_exceeds_residuals: Vec<String>,
}

impl Reference {
    /// Number of parameters, `11 n_cameras + 2`.
    pub fn dim(&self) -> usize {
        CAMERA_PARAMS * self.cameras.len() + 2
    }

    /// The sum of the sources' covariances.
    pub fn total(&self) -> DMatrix<f64> {
        let n = self.dim();
        self.sources
            .iter()
            .fold(DMatrix::zeros(n, n), |acc, s| acc + &s.covariance)
    }

    /// The cameras and beams moved by `d` (length [`Reference::dim`]).
    pub fn perturbed(&self, d: &[f64]) -> (Vec<Camera>, BeamGeometry) {
        let cameras = self
            .cameras
            .iter()
            .enumerate()
            .map(|(c, cam)| {
                let mut dc = [0.0; CAMERA_PARAMS];
                dc.copy_from_slice(&d[CAMERA_PARAMS * c..CAMERA_PARAMS * (c + 1)]);
                perturbed_camera(cam, &dc)
            })
            .collect();
        let k = CAMERA_PARAMS * self.cameras.len();
        let beams = BeamGeometry {
            alpha: self.beams.alpha + d[k],
            beta: self.beams.beta + d[k + 1],
        };
        (cameras, beams)
    }

    /// The reference of `rig` with its cameras' files (rig order): the cameras' pixel noise
    /// and survey from their calibration records, the survey's covariances and the beams'
    /// from the rig.
    pub fn new(rig: &Rig, files: &[CameraFile]) -> Result<Reference, BudgetError> {
        if files.len() != rig.cameras.len() {
            return Err(BudgetError::Rig(format!(
                "{} camera files for the rig's {} cameras",
                files.len(),
                rig.cameras.len()
            )));
        }
        let n_cam = files.len();
        let n = CAMERA_PARAMS * n_cam + 2;
        let mut pixel = DMatrix::<f64>::zeros(n, n);
        let mut survey = DMatrix::<f64>::zeros(n, n);
        let mut exact = Vec::new();
        let mut exceeds = Vec::new();
        let mut any_survey = false;
        // Per marker, each camera's summed sensitivity to it (a marker seen twice by one
        // camera moves it twice), and the marker's covariance.
        type Sens = SMatrix<f64, CAMERA_PARAMS, 3>;
        let mut by_marker: BTreeMap<u32, Vec<(usize, Sens)>> = BTreeMap::new();
        let mut marker_cov: BTreeMap<u32, Matrix3<f64>> = BTreeMap::new();
        for (c, (rc, file)) in rig.cameras.iter().zip(files).enumerate() {
            let err = |message: String| BudgetError::Camera {
                camera: rc.id.clone(),
                message,
            };
            let block = CAMERA_PARAMS * c;
            let Some(record) = &file.calibration else {
                exact.push(format!(
                    "camera calibration of {} (its camera file has no calibration record)",
                    rc.id
                ));
                continue;
            };
            let Some(sr) = &record.survey else {
                // A calibration from a point file: its covariance as calibrated, the survey
                // unknown.
                for i in 0..CAMERA_PARAMS {
                    for j in 0..CAMERA_PARAMS {
                        pixel[(block + i, block + j)] = record
                            .covariance
                            .get(i)
                            .and_then(|r| r.get(j))
                            .copied()
                            .ok_or_else(|| err("covariance: not 11 x 11".into()))?;
                    }
                }
                exact.push(format!(
                    "marker survey of {} (its camera file has no marker sensitivities: \
                     calibrate it with `gyrocal calibrate-cameras`)",
                    rc.id
                ));
                continue;
            };
            let (normal, points) = sr.to_core().map_err(err)?;
            let mut covs = Vec::with_capacity(points.len());
            let mut surveyed = false;
            for &id in &sr.marker_ids {
                let cov = rig.marker_covariance(id).ok_or_else(|| {
                    err(format!(
                        "its calibration used marker {id}, which the rig file does not have"
                    ))
                })?;
                surveyed |= cov.iter().any(|v| *v != 0.0);
                marker_cov.insert(id, cov);
                covs.push(cov);
            }
            any_survey |= surveyed;
            let share = normal.share(&points, &covs);
            if share.survey_exceeds_residuals && surveyed {
                exceeds.push(rc.id.clone());
            }
            for i in 0..CAMERA_PARAMS {
                for j in 0..CAMERA_PARAMS {
                    pixel[(block + i, block + j)] = share.pixel_covariance[(i, j)];
                }
            }
            let mut mine: BTreeMap<u32, Sens> = BTreeMap::new();
            for (&id, p) in sr.marker_ids.iter().zip(&points) {
                *mine.entry(id).or_insert_with(Sens::zeros) += p.sensitivity;
            }
            for (id, s) in mine {
                by_marker.entry(id).or_default().push((c, s));
            }
        }
        for (id, cams) in &by_marker {
            let s = marker_cov[id];
            if s.iter().all(|v| *v == 0.0) {
                continue;
            }
            for (ca, sa) in cams {
                for (cb, sb) in cams {
                    let block = sa * s * sb.transpose();
                    let (a0, b0) = (CAMERA_PARAMS * ca, CAMERA_PARAMS * cb);
                    for i in 0..CAMERA_PARAMS {
                        for j in 0..CAMERA_PARAMS {
                            survey[(a0 + i, b0 + j)] += block[(i, j)];
                        }
                    }
                }
            }
        }
        let mut sources = vec![ReferenceSource {
            name: REFERENCE_SOURCES[0],
            covariance: pixel,
        }];
        if any_survey {
            sources.push(ReferenceSource {
                name: REFERENCE_SOURCES[1],
                covariance: survey,
            });
        } else {
            exact.push("marker survey (the rig file gives no marker uncertainty)".into());
        }
        let [sa, sb] = rig.beams.angle_sigmas();
        if sa > 0.0 || sb > 0.0 {
            let mut beams = DMatrix::<f64>::zeros(n, n);
            beams[(n - 2, n - 2)] = sa * sa;
            beams[(n - 1, n - 1)] = sb * sb;
            sources.push(ReferenceSource {
                name: REFERENCE_SOURCES[2],
                covariance: beams,
            });
        } else {
            exact.push("beam angles (the rig file gives no beam angle uncertainty)".into());
        }
        Ok(Reference {
            cameras: files.iter().map(|f| f.camera).collect(),
            beams: rig.beams.geometry(),
            sources,
            exact,
            survey_exceeds_residuals: exceeds,
        })
    }
}

/// `result` (a gyro fit on `gyro` against the attitude of `frames`, times from `t0_ns`) with the
/// budget of the reference made of `rig` and its cameras' files: what `gyrocal run` and
/// `gyrocal calibrate-gyro` report.
#[allow(clippy::too_many_arguments)]
pub fn with_reference_budget(
    result: crate::gyro::GyroResult,
    gyro: &[gyrocal_core::gyro::GyroSample],
    frames: &[FrameBlobs],
    t0_ns: i128,
    rig: &Rig,
    files: &[CameraFile],
    fit_options: &gyrocal_core::gyro::GyroFitOptions,
) -> Result<crate::gyro::GyroResult, BudgetError> {
    with_budget_of(
        result,
        gyro,
        frames,
        t0_ns,
        rig,
        &Reference::new(rig, files)?,
        fit_options,
    )
}

/// [`with_reference_budget`] for a reference already made (a self-calibrated rig's,
/// [`Reference::from_adjustment`]).
pub fn with_budget_of(
    result: crate::gyro::GyroResult,
    gyro: &[gyrocal_core::gyro::GyroSample],
    frames: &[FrameBlobs],
    t0_ns: i128,
    rig: &Rig,
    reference: &Reference,
    fit_options: &gyrocal_core::gyro::GyroFitOptions,
) -> Result<crate::gyro::GyroResult, BudgetError> {
    let association = crate::pipeline::PipelineOptions::for_rig(rig).association;
    let budget = gyro_budget(
        &result.fit,
        gyro,
        frames,
        t0_ns,
        reference,
        rig,
        &association,
        fit_options,
    )?;
    Ok(result.with_budget(budget))
}
