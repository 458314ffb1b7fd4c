//! Camera calibration files (JSON): the camera, and, when it was calibrated here, how well and
//! how certainly. See `docs/camera-json.md`.

use gyrocal_core::calibration::{
    CalibrationError, N_PARAMS, ParameterStd, ResidualStats, TsaiCalibration, Variant, residuals,
};
use gyrocal_core::camera::Camera;
use gyrocal_core::survey::{CalibrationSurvey, PointSurvey, survey_sensitivity};
use nalgebra::{Matrix3, SMatrix};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The format tag written into every camera file.
pub const CAMERA_FORMAT: &str = "gyrocal-camera/1";

/// The solver's parameter order, used for the covariance matrix: a rotation vector (rad, applied
/// on the left of the rotation), the translation (mm), f (mm), kappa1 (1/mm^2), cx, cy (px), sx.
pub const PARAMETER_ORDER: [&str; N_PARAMS] = [
    "wx", "wy", "wz", "tx", "ty", "tz", "f", "kappa1", "cx", "cy", "sx",
];

/// A camera file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    /// Always [`CAMERA_FORMAT`].
    pub format: String,
    /// The camera.
    pub camera: Camera,
    /// How it was calibrated, if it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationRecord>,
}

/// Willson's Euler angles in degrees, for readers; the rotation matrix is authoritative.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EulerDeg {
    /// Rx (deg).
    pub rx: f64,
    /// Ry (deg).
    pub ry: f64,
    /// Rz (deg).
    pub rz: f64,
}

/// The uncertainty and residuals of a calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRecord {
    /// `coplanar` or `non-coplanar`.
    pub variant: Variant,
    /// Names of the estimated parameters (`rotation`, `tx`, ... as accepted by `--fix`).
    pub free: Vec<String>,
    /// Points given.
    pub n_points: usize,
    /// Indices (0-based, in input order) of points rejected by the robust loss.
    pub rejected: Vec<usize>,
    /// Iterations of the refinement.
    pub iterations: u32,
    /// Estimated pixel noise per coordinate (px).
    pub sigma_px: f64,
    /// Residual statistics over the points used.
    pub stats: ResidualStats,
    /// Standard deviations (angles in radians).
    pub std: ParameterStd,
    /// Willson's Euler angles of the camera (deg).
    pub euler_deg: EulerDeg,
    /// Standard deviations of the Euler angles (deg).
    pub euler_std_deg: EulerDeg,
    /// Order of the covariance's rows and columns.
    pub parameter_order: Vec<String>,
    /// Covariance in [`PARAMETER_ORDER`], scaled by the residual variance.
    pub covariance: Vec<Vec<f64>>,
    /// Per-point residuals, projected minus observed (px), in input order.
    pub residuals_px: Vec<[f64; 2]>,
    /// What each marker does to the calibration, for the uncertainty budget (written by
    /// `calibrate-cameras`, which knows the markers; absent for a calibration from a point file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub survey: Option<SurveyRecord>,
}

/// What the markers of a calibration do to it ([`gyrocal_core::survey`]): enough to split the
/// camera's error into pixel noise and survey for any survey covariance of the markers, and to
/// correlate cameras that share markers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurveyRecord {
    /// The marker of each point (input order, as `residuals_px`).
    pub marker_ids: Vec<u32>,
    /// The calibration's `H^-1`, unscaled, in [`PARAMETER_ORDER`].
    pub h_inverse: Vec<Vec<f64>>,
    /// Sum of squared residuals over the points used (px^2).
    pub sse_px2: f64,
    /// Degrees of freedom, `2 n - p`.
    pub dof: usize,
    /// Per point: how the parameters ([`PARAMETER_ORDER`]) move with the marker's position,
    /// 11 rows of 3 (per mm).
    pub sensitivity: Vec<Vec<[f64; 3]>>,
    /// Per point: `M_i` (px^2/mm^2), the survey's share of the residuals (3 x 3).
    pub residual_share: Vec<[[f64; 3]; 3]>,
}

impl SurveyRecord {
    /// The record of calibration `cal` from markers `ids` at `world`, seen at `image`.
    pub fn new(
        cal: &TsaiCalibration,
        ids: &[u32],
        world: &[[f64; 3]],
        image: &[[f64; 2]],
    ) -> Result<Self, CalibrationError> {
        let mut points = vec![PointSurvey::NONE; world.len()];
        let normal = survey_sensitivity(cal, world, image, &mut points)?;
        Ok(SurveyRecord {
            marker_ids: ids.to_vec(),
            h_inverse: (0..N_PARAMS)
                .map(|i| (0..N_PARAMS).map(|j| normal.h_inverse[(i, j)]).collect())
                .collect(),
            sse_px2: normal.sse_px2,
            dof: normal.dof,
            sensitivity: points
                .iter()
                .map(|p| {
                    (0..N_PARAMS)
                        .map(|r| [0, 1, 2].map(|c| p.sensitivity[(r, c)]))
                        .collect()
                })
                .collect(),
            residual_share: points
                .iter()
                .map(|p| [0, 1, 2].map(|r| [0, 1, 2].map(|c| p.residual_share[(r, c)])))
                .collect(),
        })
    }

    /// The core's form, checking the shapes (an error names the field).
    pub fn to_core(&self) -> Result<(CalibrationSurvey, Vec<PointSurvey>), String> {
        let n = self.marker_ids.len();
        if self.sensitivity.len() != n || self.residual_share.len() != n {
            return Err(format!(
                "survey: {n} marker ids but {} sensitivities and {} residual shares",
                self.sensitivity.len(),
                self.residual_share.len()
            ));
        }
        if self.h_inverse.len() != N_PARAMS || self.h_inverse.iter().any(|r| r.len() != N_PARAMS) {
            return Err(format!("survey.h_inverse: not {N_PARAMS} x {N_PARAMS}"));
        }
        if let Some(k) = self.sensitivity.iter().position(|s| s.len() != N_PARAMS) {
            return Err(format!("survey.sensitivity[{k}]: not {N_PARAMS} rows"));
        }
        let finite = self.h_inverse.iter().flatten().all(|v| v.is_finite())
            && self
                .sensitivity
                .iter()
                .flatten()
                .flatten()
                .all(|v| v.is_finite())
            && self
                .residual_share
                .iter()
                .flatten()
                .flatten()
                .all(|v| v.is_finite())
            && self.sse_px2.is_finite();
        if !finite {
            return Err("survey: a value is not finite".into());
        }
        let normal = CalibrationSurvey {
            h_inverse: SMatrix::from_fn(|i, j| self.h_inverse[i][j]),
            sse_px2: self.sse_px2,
            dof: self.dof.max(1),
        };
        let points = self
            .sensitivity
            .iter()
            .zip(&self.residual_share)
            .map(|(s, m)| PointSurvey {
                sensitivity: SMatrix::from_fn(|r, c| s[r][c]),
                residual_share: Matrix3::from_fn(|r, c| m[r][c]),
            })
            .collect();
        Ok((normal, points))
    }
}

impl CalibrationRecord {
    /// The record of a calibration made from `world` and `image`.
    pub fn new(cal: &TsaiCalibration, world: &[[f64; 3]], image: &[[f64; 2]]) -> Self {
        let mut res = vec![[0.0; 2]; world.len()];
        residuals(&cal.camera, world, image, &mut res);
        Self::from_residuals(cal, res, cal.rejected_indices(world, image))
    }

    /// The record of a calibration whose points are gone but whose residuals (projected minus
    /// observed, px, input order) and rejected indices were kept (a calibrated camera saved
    /// from the Python bindings).
    pub fn from_residuals(
        cal: &TsaiCalibration,
        residuals_px: Vec<[f64; 2]>,
        rejected: Vec<usize>,
    ) -> Self {
        let std = cal.std();
        let (rx, ry, rz) = cal.camera.euler_angles();
        let deg = 180.0 / std::f64::consts::PI;
        let free = gyrocal_core::Param::ALL
            .into_iter()
            .filter(|p| cal.free.contains(*p))
            .map(|p| p.name().to_owned())
            .collect();
        CalibrationRecord {
            variant: cal.variant,
            free,
            n_points: cal.n_points,
            rejected,
            iterations: cal.iterations,
            sigma_px: cal.sigma_px,
            stats: cal.stats,
            std,
            euler_deg: EulerDeg {
                rx: rx * deg,
                ry: ry * deg,
                rz: rz * deg,
            },
            euler_std_deg: EulerDeg {
                rx: std.rx * deg,
                ry: std.ry * deg,
                rz: std.rz * deg,
            },
            parameter_order: PARAMETER_ORDER.iter().map(|s| (*s).to_owned()).collect(),
            covariance: (0..N_PARAMS)
                .map(|i| (0..N_PARAMS).map(|j| cal.covariance[(i, j)]).collect())
                .collect(),
            residuals_px,
            survey: None,
        }
    }
}

impl CameraFile {
    /// A file for a calibrated camera.
    pub fn calibrated(cal: &TsaiCalibration, world: &[[f64; 3]], image: &[[f64; 2]]) -> Self {
        CameraFile {
            format: CAMERA_FORMAT.to_owned(),
            camera: cal.camera,
            calibration: Some(CalibrationRecord::new(cal, world, image)),
        }
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("camera files serialise")
    }

    /// Parses a camera file, or a bare camera object.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, CameraFileError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| CameraFileError::Parse {
                path: path.to_owned(),
                message: e.to_string(),
            })?;
        // Typed parsing from the text, not from `value`: its errors give the line and column
        // (of a `null` or a negative focal length, say), which `from_value` loses.
        let file = if value.get("format").is_some() {
            let file =
                serde_json::from_str::<CameraFile>(text).map_err(|e| CameraFileError::Parse {
                    path: path.to_owned(),
                    message: e.to_string(),
                })?;
            if file.format != CAMERA_FORMAT {
                return Err(CameraFileError::Format {
                    path: path.to_owned(),
                    found: file.format,
                });
            }
            file
        } else {
            let camera: Camera =
                serde_json::from_str(text).map_err(|e| CameraFileError::Parse {
                    path: path.to_owned(),
                    message: e.to_string(),
                })?;
            CameraFile {
                format: CAMERA_FORMAT.to_owned(),
                camera,
                calibration: None,
            }
        };
        Ok(file)
    }

    /// Reads a camera file.
    pub fn read(path: &Path) -> Result<Self, CameraFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| CameraFileError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_json(&text, path)
    }
}

/// Errors reading a camera file.
#[derive(Debug, thiserror::Error)]
pub enum CameraFileError {
    /// The file could not be read.
    #[error("cannot read camera file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Malformed JSON or an invalid camera.
    #[error("camera file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong (names the field).
        message: String,
    },
    /// An unknown format tag.
    #[error("camera file {path}: format `{found}` is not `gyrocal-camera/1`")]
    Format {
        /// The file.
        path: PathBuf,
        /// The tag found.
        found: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use gyrocal_core::calibration::{CalibrationOptions, calibrate_tsai};

    #[test]
    fn round_trip_is_lossless() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/willson-tsai/ncc_cd.dat");
        let pts = crate::read_point_file(&path).unwrap();
        let sensor = gyrocal_core::Sensor {
            ncx: 576.0,
            nfx: 576.0,
            dx: 0.023,
            dy: 0.023,
            width: 576,
            height: 384,
        };
        let cal = calibrate_tsai(
            &pts.world,
            &pts.image,
            &sensor,
            &CalibrationOptions::default(),
        )
        .unwrap();
        let file = CameraFile::calibrated(&cal, &pts.world, &pts.image);
        let back = CameraFile::from_json(&file.to_json(), Path::new("x.json")).unwrap();
        assert_eq!(back, file);
        // A bare camera is accepted too.
        let bare = serde_json::to_string(&cal.camera).unwrap();
        assert_eq!(
            CameraFile::from_json(&bare, Path::new("b.json"))
                .unwrap()
                .camera,
            cal.camera
        );
        let e = CameraFile::from_json(
            "{\"format\": \"other/2\", \"camera\": {}}",
            Path::new("c.json"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("c.json"), "{e}");
    }
}
