//! Errors in the surveyed world points of a camera calibration: how the markers' survey moves
//! a calibrated camera, and how much of its residuals is left for the pixel noise.
//!
//! At the minimum of eq. (18) the normal equations `H d = -J^T r` hold. A survey error `dX_i`
//! of point `i` moves its residual by `J_X,i dX_i` (`J_X,i`: the pixel's Jacobian with respect
//! to the world point), so the camera's 11 parameters move by
//!
//! `d theta = -H^-1 J_i^T J_X,i dX_i = A_i dX_i`.
//!
//! With survey covariances `S_i` the camera's survey covariance is `sum_i A_i S_i A_i^T`, and two
//! cameras that see the same marker (the two cameras watching one screen) share it: their
//! cross-covariance is `sum_i A_i S_i A'_i^T` over the shared markers. This is why the survey
//! is a separate source of the reference's budget rather than part of each camera's covariance.
//!
//! The pixel noise's variance is estimated from the residuals with the survey's expected share
//! taken out (otherwise the survey would be counted twice, once as white pixel noise):
//! `E[SSE] = sigma^2 (2n - p) + tr(P_perp S)`, `S = blockdiag(J_X,i S_i J_X,i^T)`,
//! `P_perp = I - J H^-1 J^T`, so `tr(P_perp S) = sum_i tr(S'_i) - tr(J_i H^-1 J_i^T S'_i)` with
//! `S'_i = J_X,i S_i J_X,i^T`: each point's `tr(M_i S_i)` with `M_i` of [`PointSurvey`].

use crate::calibration::{CalibrationError, N_PARAMS, TsaiCalibration, point_jacobian};
use nalgebra::{Matrix2, Matrix3, SMatrix};

/// What one world point does to a calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointSurvey {
    /// How the camera's 11 parameters move with the point (per mm), `A_i`; zero for a point
    /// the robust stage rejected.
    pub sensitivity: SMatrix<f64, N_PARAMS, 3>,
    /// `M_i = J_X,i^T (I - J_i H^-1 J_i^T) J_X,i` (px^2/mm^2): the point's survey covariance
    /// `S_i` adds `tr(M_i S_i)` to the expected sum of squared residuals.
    pub residual_share: Matrix3<f64>,
}

impl PointSurvey {
    /// A point without effect.
    pub const NONE: PointSurvey = PointSurvey {
        sensitivity: SMatrix::<f64, N_PARAMS, 3>::from_array_storage(nalgebra::ArrayStorage(
            [[0.0; N_PARAMS]; 3],
        )),
        residual_share: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };
}

/// A calibration's normal equations at its solution, from [`survey_sensitivity`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationSurvey {
    /// `H^-1`, unscaled (solver's coordinates; zero rows and columns for fixed parameters).
    pub h_inverse: SMatrix<f64, N_PARAMS, N_PARAMS>,
    /// Sum of squared residuals over the points used (px^2).
    pub sse_px2: f64,
    /// Degrees of freedom, `2 n - p`.
    pub dof: usize,
}

/// A calibration split into pixel noise and survey, from [`CalibrationSurvey::share`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurveyShare {
    /// Pixel noise per coordinate with the survey's share of the residuals taken out (px); 0
    /// when the survey explains all of the residuals.
    pub sigma_px: f64,
    /// The survey's expected share of the residual variance per coordinate (px^2),
    /// `tr(P_perp S) / (2n - p)`.
    pub survey_variance_px2: f64,
    /// Whether the residuals are smaller than the survey alone would make them (the stated
    /// survey uncertainty looks too large for these data): `sigma_px` is then 0.
    pub survey_exceeds_residuals: bool,
    /// The camera's covariance from the pixel noise alone, `sigma_px^2 H^-1` (solver's
    /// coordinates; fixed parameters' rows and columns zero).
    pub pixel_covariance: SMatrix<f64, N_PARAMS, N_PARAMS>,
    /// The camera's covariance from the survey alone, `sum_i A_i S_i A_i^T`.
    pub survey_covariance: SMatrix<f64, N_PARAMS, N_PARAMS>,
}

/// The sensitivity of calibration `cal` (made from `world` and `image`) to each world point,
/// written to `out` (one per point, input order), and its normal equations. No allocation.
pub fn survey_sensitivity(
    cal: &TsaiCalibration,
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    out: &mut [PointSurvey],
) -> Result<CalibrationSurvey, CalibrationError> {
    let n = world.len();
    if image.len() != n {
        return Err(CalibrationError::LengthMismatch {
            world: n,
            image: image.len(),
        });
    }
    if out.len() != n {
        return Err(CalibrationError::SurveyLengthMismatch {
            points: n,
            outputs: out.len(),
        });
    }
    let cam = &cal.camera;
    let free = cal.free;
    let used = |i: usize| !cal.is_rejected(&world[i], &image[i]);
    let jacobian = |i: usize| {
        point_jacobian(cam, &world[i])
            .map(|pj| {
                (
                    pj,
                    SMatrix::<f64, 2, N_PARAMS>::from_fn(|r, c| pj.rows[r][c]),
                )
            })
            .map_err(|_| CalibrationError::Unobservable)
    };
    // The unweighted normal equations at the solution, as the calibration's covariance.
    let mut h = SMatrix::<f64, N_PARAMS, N_PARAMS>::zeros();
    let mut sse_px2 = 0.0;
    let mut n_used = 0usize;
    for i in 0..n {
        if !used(i) {
            continue;
        }
        let (pj, j) = jacobian(i)?;
        h += j.transpose() * j;
        sse_px2 += (pj.pixel - nalgebra::Vector2::from(image[i])).norm_squared();
        n_used += 1;
    }
    for a in 0..N_PARAMS {
        for b in 0..N_PARAMS {
            if !free.contains_index(a) || !free.contains_index(b) {
                h[(a, b)] = if a == b { 1.0 } else { 0.0 };
            }
        }
    }
    let mut h_inverse = h
        .cholesky()
        .ok_or(CalibrationError::Unobservable)?
        .inverse();
    for a in 0..N_PARAMS {
        for b in 0..N_PARAMS {
            if !free.contains_index(a) || !free.contains_index(b) {
                h_inverse[(a, b)] = 0.0;
            }
        }
    }
    for i in 0..n {
        if !used(i) {
            out[i] = PointSurvey::NONE;
            continue;
        }
        let (pj, j) = jacobian(i)?;
        let leverage: Matrix2<f64> = j * h_inverse * j.transpose();
        out[i] = PointSurvey {
            sensitivity: -(h_inverse * j.transpose()) * pj.world,
            residual_share: pj.world.transpose() * (Matrix2::identity() - leverage) * pj.world,
        };
    }
    let dof = (2 * n_used).saturating_sub(free.count());
    if dof == 0 {
        return Err(CalibrationError::TooFewPoints {
            variant: cal.variant,
            got: n_used,
            need: cal.variant.min_points(),
            free: free.count(),
        });
    }
    Ok(CalibrationSurvey {
        h_inverse,
        sse_px2,
        dof,
    })
}

impl CalibrationSurvey {
    /// The split of the calibration's error given each point's survey covariance `world_cov`
    /// (mm^2; zero for exact points), same order as `points`.
    pub fn share(&self, points: &[PointSurvey], world_cov: &[Matrix3<f64>]) -> SurveyShare {
        let mut survey_covariance = SMatrix::<f64, N_PARAMS, N_PARAMS>::zeros();
        let mut share = 0.0;
        for (p, s) in points.iter().zip(world_cov) {
            survey_covariance += p.sensitivity * s * p.sensitivity.transpose();
            share += (p.residual_share * s).trace();
        }
        let survey_variance_px2 = share / self.dof as f64;
        let pixel_variance = self.sse_px2 / self.dof as f64 - survey_variance_px2;
        let survey_exceeds_residuals = !(pixel_variance > 0.0);
        let sigma2 = if survey_exceeds_residuals {
            0.0
        } else {
            pixel_variance
        };
        SurveyShare {
            sigma_px: crate::math::sqrt(sigma2),
            survey_variance_px2,
            survey_exceeds_residuals,
            pixel_covariance: self.h_inverse * sigma2,
            survey_covariance,
        }
    }
}
