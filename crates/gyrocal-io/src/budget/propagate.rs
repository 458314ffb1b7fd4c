//! The reference's errors carried into the gyro's parameters, by a linearised sensitivity.
//!
//! The reference is moved by plus and minus one standard deviation along each principal
//! direction `u_k` of its total covariance (eigenvalue `l_k`); every posed frame's spots are
//! triangulated again from its blobs and the frame posed again, keeping the frame's
//! association (its gates are not applied again), and the gyro fit's normal equations are
//! evaluated on the moved attitude series at the fitted model: the fit would move by
//! `r_k = -C (g+ - g-) / 2` (`C` its covariance). The sensitivity is `J = sum_k r_k u_k^T /
//! sqrt(l_k)`; each source's share of the gyro covariance is then `J S J^T`. The reference's covariance and the
//! statistical one are independent (one is common to all frames, the other frame to frame), so
//! the total is their sum. The Monte Carlo of `docs/uncertainty.md`, which redraws the survey,
//! the marker pixels and the attitude noise in every run, checks that the total covers the
//! errors.

use super::{BudgetError, Reference};
use crate::files::rig::Rig;
use crate::pipeline::views::RigViews;
use gyrocal_core::association::{AssociatedFrame, AssociationOptions, PixelSpot};
use gyrocal_core::gyro::{
    AttitudeSample, GyroFit, GyroFitOptions, GyroSample, N_PARAMS, normal_gradient,
};
use nalgebra::{DMatrix, Matrix3, SMatrix};
use rayon::prelude::*;

/// A posed frame's blobs, enough to pose it again with other cameras or beams.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameBlobs {
    /// Header stamp (ns).
    pub stamp_ns: i128,
    /// Blobs per camera (rig order).
    pub blobs: Vec<Vec<PixelSpot>>,
}

/// One source's standard deviations of the gyro parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SourceStd {
    /// The source.
    pub name: String,
    /// Standard deviation of each gyro parameter from this source alone
    /// ([`gyrocal_core::gyro::PARAMETER_NAMES`] order, model units).
    pub std: Vec<f64>,
    /// The source's covariance of the gyro parameters.
    #[serde(skip)]
    pub covariance: SMatrix<f64, N_PARAMS, N_PARAMS>,
}

/// The gyro parameters' uncertainty by source.
#[derive(Debug, Clone, PartialEq)]
pub struct GyroBudget {
    /// The reference's sources (those with a covariance), each with its share.
    pub sources: Vec<SourceStd>,
    /// Statistical standard deviations (the fit's).
    pub std_statistical: [f64; N_PARAMS],
    /// The reference's, all its sources together.
    pub std_reference: [f64; N_PARAMS],
    /// Statistical and reference together.
    pub std_total: [f64; N_PARAMS],
    /// The reference's covariance of the gyro parameters.
    pub covariance_reference: SMatrix<f64, N_PARAMS, N_PARAMS>,
    /// The fit's covariance plus the reference's.
    pub covariance_total: SMatrix<f64, N_PARAMS, N_PARAMS>,
    /// Sources taken as exact, with why.
    pub exact: Vec<String>,
    /// The sensitivity of the gyro parameters to the reference's
    /// ([`Reference::perturbed`] coordinates): `N_PARAMS` rows, one column per reference
    /// parameter.
    pub sensitivity: DMatrix<f64>,
    /// Frames posed again.
    pub frames: usize,
    /// Frame poses that kept their nominal value for some moved parameter because the moved
    /// reference could not pose them.
    pub frames_held: usize,
}

/// Every frame associated and posed with the nominal reference. `None` where the frame cannot
/// be posed.
fn pose_all(
    views: &RigViews,
    cameras: &[gyrocal_core::camera::Camera],
    frames: &[FrameBlobs],
    options: &AssociationOptions,
) -> Vec<Option<AssociatedFrame>> {
    let mut previous: Option<Matrix3<f64>> = None;
    frames
        .iter()
        .map(|f| {
            let r = views
                .associate(cameras, &f.blobs, options, previous.as_ref())
                .ok();
            if let Some(a) = &r {
                previous = Some(a.pose.attitude.matrix);
            }
            r
        })
        .collect()
}

/// The gyro budget of `fit` (made on `gyro` against the attitude of `frames` with
/// `fit_options`, times from `t0_ns`): the reference's sources propagated by their
/// sensitivity and added to the fit's statistical covariance.
#[allow(clippy::too_many_arguments)]
pub fn gyro_budget(
    fit: &GyroFit,
    gyro: &[GyroSample],
    frames: &[FrameBlobs],
    t0_ns: i128,
    reference: &Reference,
    rig: &Rig,
    association: &AssociationOptions,
    fit_options: &GyroFitOptions,
) -> Result<GyroBudget, BudgetError> {
    let views = RigViews::new(rig).map_err(BudgetError::Rig)?;
    let mut nominal_options = *association;
    nominal_options.attitude.geometry = reference.beams;
    let nominal = pose_all(&views, &reference.cameras, frames, &nominal_options);
    let posed = nominal.iter().filter(|a| a.is_some()).count();
    if posed < 3 {
        return Err(BudgetError::Frames(format!(
            "only {posed} of {} frames could be posed with the reference's cameras",
            frames.len()
        )));
    }
    let t = |f: &FrameBlobs| (f.stamp_ns - t0_ns) as f64 * 1e-9;
    let sample = |f: &FrameBlobs, a: &AssociatedFrame, cov: Matrix3<f64>| AttitudeSample {
        t_s: t(f),
        matrix: a.pose.attitude.matrix,
        covariance: cov,
    };
    let base: Vec<(usize, AttitudeSample)> = frames
        .iter()
        .zip(&nominal)
        .enumerate()
        .filter_map(|(i, (f, a))| {
            a.as_ref()
                .map(|a| (i, sample(f, a, a.pose.attitude.rotation_covariance_body())))
        })
        .collect();
    let total = reference.total();
    let n = reference.dim();
    // The reference is moved along the principal directions of its total covariance, by one
    // standard deviation each: combinations its errors really take. Moving one parameter at a
    // time by its marginal deviation instead (a camera's depth without the focal length that
    // compensates it, say) makes responses that cancel in `J S J^T` only to first order, and
    // their second-order remainders inflate the budget.
    let eigen = nalgebra::SymmetricEigen::new(total.clone());
    let largest = eigen.eigenvalues.iter().copied().fold(0.0, f64::max);
    let columns: Vec<usize> = (0..n)
        .filter(|&k| eigen.eigenvalues[k] > 1e-14 * largest)
        .collect();
    let step = |k: usize| -> Vec<f64> {
        let s = eigen.eigenvalues[k].sqrt();
        eigen.eigenvectors.column(k).iter().map(|v| v * s).collect()
    };
    // The gyro's response to a one-sigma move along direction k, and how many frames kept
    // their nominal pose.
    let column = |k: usize| -> Result<(SMatrix<f64, N_PARAMS, 1>, usize), BudgetError> {
        let dk = step(k);
        let mut g = [SMatrix::<f64, N_PARAMS, 1>::zeros(); 2];
        let mut held = 0;
        for (i, sign) in [1.0, -1.0].into_iter().enumerate() {
            let d: Vec<f64> = dk.iter().map(|v| sign * v).collect();
            let (cams, beams) = reference.perturbed(&d);
            let mut o = *association;
            o.attitude.geometry = beams;
            // Each frame's spots triangulated again from its blobs with the moved reference,
            // its association kept.
            let att: Vec<AttitudeSample> = base
                .iter()
                .map(|(i, s)| {
                    let a = nominal[*i].as_ref().expect("base frames are posed");
                    match views.repose(&cams, &frames[*i].blobs, &a.sources, &o) {
                        Ok(p) => AttitudeSample {
                            matrix: p.attitude.matrix,
                            ..*s
                        },
                        Err(_) => {
                            held += 1;
                            *s
                        }
                    }
                })
                .collect();
            g[i] = normal_gradient(&att, gyro, &fit.model, fit.rate_noise_psd, fit_options)?;
        }
        Ok((-(fit.covariance * (g[0] - g[1])) / 2.0, held))
    };
    let results: Vec<Result<_, BudgetError>> = columns.par_iter().map(|&k| column(k)).collect();
    // J = R L^-1/2 U^T over the directions used (R: the responses, L, U: the eigenvalues and
    // vectors).
    let mut jac = DMatrix::<f64>::zeros(N_PARAMS, n);
    let mut frames_held = 0;
    for (&k, r) in columns.iter().zip(results) {
        let (c, held) = r?;
        frames_held += held;
        let u = eigen.eigenvectors.column(k);
        let s = eigen.eigenvalues[k].sqrt();
        for p in 0..N_PARAMS {
            for j in 0..n {
                jac[(p, j)] += c[p] * u[j] / s;
            }
        }
    }
    let share = |s: &DMatrix<f64>| -> SMatrix<f64, N_PARAMS, N_PARAMS> {
        let m = &jac * s * jac.transpose();
        SMatrix::from_fn(|a, b| 0.5 * (m[(a, b)] + m[(b, a)]))
    };
    let diag_std = |m: &SMatrix<f64, N_PARAMS, N_PARAMS>| -> [f64; N_PARAMS] {
        std::array::from_fn(|p| m[(p, p)].max(0.0).sqrt())
    };
    let mut covariance_reference = SMatrix::<f64, N_PARAMS, N_PARAMS>::zeros();
    let mut sources = Vec::new();
    for s in &reference.sources {
        let c = share(&s.covariance);
        covariance_reference += c;
        sources.push(SourceStd {
            name: s.name.to_owned(),
            std: diag_std(&c).to_vec(),
            covariance: c,
        });
    }
    let covariance_total = fit.covariance + covariance_reference;
    Ok(GyroBudget {
        sources,
        std_statistical: diag_std(&fit.covariance),
        std_reference: diag_std(&covariance_reference),
        std_total: diag_std(&covariance_total),
        covariance_reference,
        covariance_total,
        exact: reference.exact.clone(),
        sensitivity: jac,
        frames: posed,
        frames_held,
    })
}
