//! Results against a simulation's truth: are the errors as large as the reported uncertainty
//! says? Each check is a normalised squared error (NSE), `e^T C^-1 e` with `e` the error and `C`
//! the reported covariance, whose mean is the number of parameters when the covariance is right
//! (chi-square distributed for Gaussian errors).

use crate::SpotFrameTruth;
use gyrocal_core::association::AssociatedFrame;
use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::camera::Camera;
use gyrocal_core::math::invert_spd;
use gyrocal_core::rotation::log_so3;
use gyrocal_io::files::camera_file::CameraFile;
use gyrocal_io::pipeline::FrameRecord;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use std::collections::BTreeMap;

/// A camera calibration against the true camera.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CameraCheck {
    /// NSE of the 11 parameters with their full covariance (mean 11 when it is right).
    pub nse: f64,
    /// Largest `|error| / std` over the parameters.
    pub max_normalised_error: f64,
}

/// The calibration in `file` against `truth`, or `None` if the file has no covariance or it
/// is singular. The parameters are those of the file's covariance: a rotation vector (left
/// perturbation), the translation, f, kappa1, cx, cy, sx.
pub fn check_camera(truth: &Camera, file: &CameraFile) -> Option<CameraCheck> {
    let cal = file.calibration.as_ref()?;
    let n = cal.covariance.len();
    if n != 11 || cal.covariance.iter().any(|r| r.len() != 11) {
        return None;
    }
    let e = SVector::<f64, 11>::from_column_slice(&gyrocal_core::calibration::camera_offset(
        truth,
        &file.camera,
    ));
    let mut c = [[0.0; 11]; 11];
    for i in 0..11 {
        for j in 0..11 {
            c[i][j] = cal.covariance[i][j];
        }
    }
    let inv = invert_spd(&c)?;
    let inv = SMatrix::<f64, 11, 11>::from_fn(|i, j| inv[i][j]);
    let max = (0..11)
        .map(|i| (e[i] / c[i][i].sqrt()).abs())
        .fold(0.0, f64::max);
    Some(CameraCheck {
        nse: e.dot(&(inv * e)),
        max_normalised_error: max,
    })
}

/// The attitude trajectory against the truth, accumulated frame by frame.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct AttitudeCheck {
    /// Frames compared (with a pose).
    pub frames: usize,
    /// Frames without a pose although every spot was on its screen and in view.
    pub missed: usize,
    /// Frames without a pose with a spot off its screen or out of view (correctly skipped).
    pub not_visible: usize,
    /// Frames with a pose although a spot was off its screen or out of view.
    pub invented: usize,
    /// Sum of the rotation NSE (3 degrees of freedom).
    pub rotation_nse_sum: f64,
    /// Sum of the position NSE (3 degrees of freedom).
    pub position_nse_sum: f64,
    /// Sums of the squared errors of yaw, pitch, roll (rad^2).
    pub euler_sq_sum: [f64; 3],
    /// Sums of the reported variances of yaw, pitch, roll (rad^2).
    pub euler_var_sum: [f64; 3],
    /// Frames whose beam labels were swapped against the truth (an error of about 180 deg).
    pub swapped: usize,
}

impl AttitudeCheck {
    /// Adds one frame: its record and its truth. `visible` says whether every spot of the
    /// frame was on its screen and in view of every camera of that screen.
    pub fn add(&mut self, record: &FrameRecord, truth: &SpotFrameTruth, visible: bool) {
        let a: &AssociatedFrame = match &record.result {
            Ok(a) => a,
            Err(_) => {
                if visible {
                    self.missed += 1;
                } else {
                    self.not_visible += 1;
                }
                return;
            }
        };
        if !visible {
            self.invented += 1;
        }
        let [y, p, r] = truth.angles_rad;
        let b_true = euler_to_matrix(y, p, r);
        let att = &a.pose.attitude;
        // World-frame rotation error: B_est^T = exp([delta x]) B_true^T.
        let delta = log_so3(&(att.matrix.transpose() * b_true));
        if delta.norm() > 1.0 {
            self.swapped += 1;
            return;
        }
        self.frames += 1;
        let nse = |e: &Vector3<f64>, c: &Matrix3<f64>| {
            c.try_inverse()
                .map_or(f64::INFINITY, |inv| e.dot(&(inv * e)))
        };
        self.rotation_nse_sum += nse(&delta, &att.rotation_covariance);
        let dp = a.pose.position.origin - Vector3::from(truth.position_mm);
        self.position_nse_sum += nse(&dp, &a.pose.position.origin_covariance);
        let est = att.angles();
        if let Some(c) = att.euler_covariance {
            for i in 0..3 {
                self.euler_sq_sum[i] += (est[i] - truth.angles_rad[i]).powi(2);
                self.euler_var_sum[i] += c[(i, i)];
            }
        }
    }

    /// Mean rotation NSE (3 when the covariance is right).
    pub fn rotation_nse(&self) -> f64 {
        self.rotation_nse_sum / self.frames as f64
    }
    /// Mean position NSE (3 when the covariance is right).
    pub fn position_nse(&self) -> f64 {
        self.position_nse_sum / self.frames as f64
    }
    /// RMS errors of yaw, pitch, roll (rad).
    pub fn euler_rms(&self) -> [f64; 3] {
        self.euler_sq_sum.map(|s| (s / self.frames as f64).sqrt())
    }
    /// RMS of the reported standard deviations of yaw, pitch, roll (rad).
    pub fn euler_reported(&self) -> [f64; 3] {
        self.euler_var_sum.map(|s| (s / self.frames as f64).sqrt())
    }
}

/// Whether every spot of a truth frame is on its screen and in view of each camera watching
/// that screen (`watches[camera id]` gives the indices into `[A1, A2, B1, B2]` of the spots on
/// its screen).
pub fn all_visible(truth: &SpotFrameTruth, watches: &BTreeMap<String, [usize; 2]>) -> bool {
    truth.on_screen.iter().all(|&v| v)
        && watches.iter().all(|(id, spots)| {
            truth
                .pixels
                .get(id)
                .is_some_and(|px| spots.iter().all(|&s| px[s].is_some()))
        })
}
