//! A gyro calibration against a reference with its own errors, and its check against the truth.
//!
//! One run: the markers are surveyed with an error (the same survey for every camera that sees
//! a marker), each camera sees its markers with pixel noise and is calibrated from the surveyed
//! positions (Tsai, with the survey's sensitivity), the beams' angles are measured with an
//! error; the spot-level simulation then measures the model's attitude with those cameras and
//! beams, the gyro is fitted, and the budget propagates the reference's covariance into the
//! gyro's parameters. The errors of the gyro parameters against the truth, normalised by the
//! total covariance, say whether the budget is honest: the Monte Carlo of
//! `docs/uncertainty.md` repeats this with every error redrawn.

use crate::spot_level::{Measuring, simulate_spot_level_measured};
use crate::{SimError, SimOptions, checked_true_cameras, ideal_pixel};
use gyrocal_core::calibration::{CalibrationOptions, calibrate_tsai};
use gyrocal_core::gyro::{GyroFit, GyroFitOptions, GyroModel, N_PARAMS};
use gyrocal_io::budget::{GyroBudget, Reference, gyro_budget};
use gyrocal_io::files::camera_file::{CameraFile, SurveyRecord};
use gyrocal_io::files::rig::{Marker, Rig};
use gyrocal_io::parallel::calibrate_gyro;
use gyrocal_io::pipeline::markers::CameraMarkers;
use gyrocal_io::pipeline::{PipelineOptions, RigViews};
use gyrocal_io::run::RunOptions;
use gyrocal_io::self_calibration::{self, PosedFrame};
use nalgebra::{DMatrix, DVector, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

/// The reference's errors to draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceErrors {
    /// The markers' survey error, per coordinate (mm).
    pub survey_sigma_mm: f64,
    /// The marker centroids' pixel noise, per coordinate (px).
    pub marker_pixel_sigma_px: f64,
    /// The beams' angle measurement error (rad).
    pub beam_sigma_rad: f64,
}

/// How the reference is calibrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Calibration {
    /// Each camera from its own markers (Tsai).
    PerCamera,
    /// The rig's self-calibration: the per-camera calibrations refined by the bundle adjustment
    /// of the markers and the spot frames together ([`gyrocal_adjust`]).
    SelfCalibrated,
}

/// One run's result.
#[derive(Debug, Clone)]
pub struct ReferenceRun {
    /// The gyro fit.
    pub fit: GyroFit,
    /// Its budget.
    pub budget: GyroBudget,
    /// The gyro's true model as a constant-bias fit sees it.
    pub truth: GyroModel,
    /// Indices of the estimated parameters.
    pub free: Vec<usize>,
    /// Their errors (estimate - truth).
    pub errors: Vec<f64>,
    /// NSE of the estimated parameters with the total covariance.
    pub nse_total: f64,
    /// NSE with the statistical covariance alone.
    pub nse_statistical: f64,
    /// NSE of the reference's own error (its parameters, measured against the truth) with its
    /// total covariance: how honest the reference's covariance is, before any propagation.
    pub nse_reference: f64,
    /// The reference's parameters.
    pub reference_parameters: usize,
    /// NSE of the gyro errors left once the reference's error, carried by the budget's
    /// sensitivity, is taken out, with the statistical covariance: how right the sensitivity is.
    pub nse_after_reference: f64,
    /// Frames posed.
    pub frames_posed: usize,
}

/// Draws the reference's errors with `seed`, calibrates the cameras, runs `options` at the
/// spot level measured with them, fits the gyro with `fit_options` and makes its budget.
/// `rig` carries the true cameras and markers; its survey and beam uncertainties are replaced
/// by `errors`.
pub fn reference_run(
    rig: &Rig,
    options: &SimOptions,
    errors: &ReferenceErrors,
    calibration: Calibration,
    fit_options: &GyroFitOptions,
    seed: u64,
) -> Result<ReferenceRun, SimError> {
    let truths = checked_true_cameras(rig, options)?;
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5245_4645_5245_4e43);
    let mut normal = |s: f64| s * Distribution::<f64>::sample(&StandardNormal, &mut rng);
    let markers: Vec<Marker> = rig.all_markers();
    let measured = surveyed_rig(rig, errors, &mut normal);
    // Each camera calibrated from the markers it sees, with pixel noise.
    let mut files = Vec::with_capacity(truths.len());
    let mut observed = Vec::with_capacity(truths.len());
    for (c, truth) in truths.iter().enumerate() {
        let (mut ids, mut world, mut image) = (Vec::new(), Vec::new(), Vec::new());
        for (m, s) in markers.iter().zip(&measured.markers) {
            let Some(p) = ideal_pixel(truth, &Vector3::from(m.world_mm)) else {
                continue;
            };
            ids.push(m.id);
            world.push(s.world_mm);
            image.push([
                p.x + normal(errors.marker_pixel_sigma_px),
                p.y + normal(errors.marker_pixel_sigma_px),
            ]);
        }
        let camera_error = |e: String| {
            SimError::Rig(format!(
                "calibrating camera {} from {} markers: {e}",
                rig.cameras[c].id,
                ids.len()
            ))
        };
        let cal = calibrate_tsai(
            &world,
            &image,
            &truth.sensor,
            &CalibrationOptions::default(),
        )
        .map_err(|e| camera_error(e.to_string()))?;
        let mut file = CameraFile::calibrated(&cal, &world, &image);
        let survey = SurveyRecord::new(&cal, &ids, &world, &image)
            .map_err(|e| camera_error(e.to_string()))?;
        if let Some(r) = file.calibration.as_mut() {
            r.survey = Some(survey);
        }
        files.push(file);
        observed.push(CameraMarkers {
            ids,
            world,
            image,
            ..CameraMarkers::default()
        });
    }
    let rig_error = |e: String| SimError::Rig(e);
    let mut reference = Reference::new(&measured, &files).map_err(|e| rig_error(e.to_string()))?;
    let measuring = Measuring {
        cameras: reference.cameras.clone(),
        beams: reference.beams,
    };
    let mut run = simulate_spot_level_measured(rig, options, Some(&measuring))?;
    let association = PipelineOptions::for_rig(&measured).association;
    if calibration == Calibration::SelfCalibrated {
        // The frames as the pipeline posed them with the cameras' own calibrations.
        let views = RigViews::new(&measured).map_err(rig_error)?;
        let mut o = association;
        o.attitude.geometry = reference.beams;
        let posed: Vec<PosedFrame> = run
            .frame_blobs
            .iter()
            .filter_map(|f| {
                let a = views
                    .associate(&reference.cameras, &f.blobs, &o, None)
                    .ok()?;
                Some(PosedFrame {
                    stamp_ns: f.stamp_ns,
                    blobs: f.blobs.clone(),
                    associated: a,
                })
            })
            .collect();
        let pairs: Vec<_> = observed.into_iter().zip(files.iter().cloned()).collect();
        let (problem, _) = self_calibration::problem(&measured, &pairs, &posed)
            .map_err(|e| rig_error(e.to_string()))?;
        let adjustment =
            gyrocal_adjust::adjust(&problem, &gyrocal_adjust::AdjustOptions::default())
                .map_err(|e| rig_error(format!("self-calibration: {e}")))?;
        reference = Reference::from_adjustment(&adjustment, &measured);
        // The attitude measured again with the adjusted cameras and beams.
        let mut o = association;
        o.attitude.geometry = reference.beams;
        let epoch = i128::from(run.epoch_ns);
        let mut attitude = Vec::with_capacity(run.frame_blobs.len());
        let mut blobs = Vec::with_capacity(run.frame_blobs.len());
        for f in &run.frame_blobs {
            if let Ok(a) = views.associate(&reference.cameras, &f.blobs, &o, None) {
                attitude.push(gyrocal_core::gyro::AttitudeSample {
                    t_s: (f.stamp_ns - epoch) as f64 * 1e-9,
                    matrix: a.pose.attitude.matrix,
                    covariance: a.pose.attitude.rotation_covariance_body(),
                });
                blobs.push(f.clone());
            }
        }
        run.attitude = attitude;
        run.frame_blobs = blobs;
    }
    let truth = run
        .effective_gyro_truth()
        .ok_or_else(|| SimError::Rig("the scenario has no gyro".into()))?;
    let gyro_error = |e: gyrocal_core::gyro::GyroError| SimError::Rig(format!("gyro fit: {e}"));
    let fit = calibrate_gyro(&run.attitude, &run.gyro, fit_options).map_err(gyro_error)?;
    let budget = gyro_budget(
        &fit,
        &run.gyro,
        &run.frame_blobs,
        i128::from(run.epoch_ns),
        &reference,
        &measured,
        &association,
        fit_options,
    )
    .map_err(|e| SimError::Rig(e.to_string()))?;
    Ok(score(
        rig,
        &truths,
        &reference,
        fit,
        budget,
        truth,
        run.attitude.len(),
    ))
}

/// `rig` as a survey with `errors` gives it: every marker moved by a drawn survey error (one
/// survey, shared by every camera that sees the marker), the beams' angles by a drawn
/// measurement error, both uncertainties stated. `normal(s)` draws from N(0, s^2).
fn surveyed_rig(rig: &Rig, errors: &ReferenceErrors, normal: &mut impl FnMut(f64) -> f64) -> Rig {
    let mut measured = rig.clone();
    measured.markers = rig
        .all_markers()
        .iter()
        .map(|m| Marker {
            world_mm: m.world_mm.map(|v| v + normal(errors.survey_sigma_mm)),
            ..*m
        })
        .collect();
    measured.markers_file = None;
    measured.file_markers = Vec::new();
    measured.marker_sigma_mm = Some(errors.survey_sigma_mm);
    measured.beams.alpha_rad += normal(errors.beam_sigma_rad);
    measured.beams.beta_rad += normal(errors.beam_sigma_rad);
    measured.beams.alpha_sigma_rad = Some(errors.beam_sigma_rad);
    measured.beams.beta_sigma_rad = Some(errors.beam_sigma_rad);
    measured
}

/// The same check through the whole chain on rendered images: `options` (which must render a
/// calibration sequence, `frames_per_marker > 0`, and simulate a gyro) is rendered on `rig` into
/// a recording in `dir`; the rig file a lab would hold is `rig` surveyed with `errors` (its
/// cameras' true models removed, `errors.marker_pixel_sigma_px` unused: the marker pixels are
/// what the detector finds in the rendered sequence); and the production run
/// ([`gyrocal_io::run::run`]) calibrates the cameras from those images, self-calibrates the rig
/// or not, poses every frame, fits the gyro and makes its budget. Its results are then scored
/// against the truth as [`reference_run`]'s are.
pub fn rendered_reference_run(
    rig: &Rig,
    options: &SimOptions,
    errors: &ReferenceErrors,
    calibration: Calibration,
    fit_options: &GyroFitOptions,
    dir: &std::path::Path,
) -> Result<ReferenceRun, SimError> {
    if options.frames_per_marker == 0 {
        return Err(SimError::Rig(
            "a rendered reference run calibrates its cameras from the recording's marker \
             sequence: frames_per_marker must be at least 1"
                .into(),
        ));
    }
    let gyro = options
        .gyro
        .ok_or_else(|| SimError::Rig("the scenario has no gyro".into()))?;
    let truths = checked_true_cameras(rig, options)?;
    let recording = dir.join("reference.mcap");
    let truth = crate::simulate(
        rig,
        options,
        &recording,
        &dir.join("reference.truth.json"),
        true,
        &mut |_| {},
    )?;
    let mut rng = StdRng::seed_from_u64(options.seed ^ 0x5245_4e44_4552_4544);
    let mut normal = |s: f64| s * Distribution::<f64>::sample(&StandardNormal, &mut rng);
    let mut measured = surveyed_rig(rig, errors, &mut normal);
    for c in &mut measured.cameras {
        c.model = None;
        c.calibration = None;
    }
    let run_options = RunOptions {
        output_dir: dir.join("run"),
        self_calibration: calibration == Calibration::SelfCalibrated,
        fit: *fit_options,
        gyro_range: Some(gyro.range),
        force: true,
        live: None,
    };
    let result = gyrocal_io::run::run(&measured, &recording, &run_options, &mut ())
        .map_err(|e| SimError::Rig(format!("the run: {}", error_chain(&e))))?;
    let span = match (result.attitude.first(), result.attitude.last()) {
        (Some(a), Some(b)) => (a.t_s, b.t_s),
        _ => (0.0, 0.0),
    };
    let epoch = u64::try_from(result.t0_ns)
        .map_err(|_| SimError::Rig("a first frame before 1970".into()))?;
    let drift = truth
        .gyro_samples()
        .ok_or_else(|| SimError::Rig("the truth has no gyro".into()))?
        .mean_drift(epoch, span);
    let mut model = crate::spot_level::gyro_truth(&gyro);
    model.bias += Vector3::from(drift);
    let budget = result
        .result
        .budget
        .ok_or_else(|| SimError::Rig("the run made no budget".into()))?;
    Ok(score(
        rig,
        &truths,
        &result.reference,
        result.result.fit,
        budget,
        model,
        result.attitude.len(),
    ))
}

/// An error with its sources, as the command line prints it.
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out.push_str(": ");
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

/// Scores a run's fit and budget against the truth: `truths` are the true cameras, `truth` the
/// gyro's true model as a constant-bias fit sees it.
fn score(
    rig: &Rig,
    truths: &[gyrocal_core::camera::Camera],
    reference: &Reference,
    fit: GyroFit,
    budget: GyroBudget,
    truth: GyroModel,
    frames_posed: usize,
) -> ReferenceRun {
    // The truth's bias about the fit's epoch, so that the biases compare.
    let truth = truth.with_bias_epoch(fit.model.bias_epoch_s);
    let free: Vec<usize> = (0..N_PARAMS).filter(|&p| fit.terms.free(p)).collect();
    let (est, tru) = (fit.model.to_vector(), truth.to_vector());
    let errors: Vec<f64> = free.iter().map(|&p| est[p] - tru[p]).collect();
    let nse = |cov: &nalgebra::SMatrix<f64, N_PARAMS, N_PARAMS>| {
        let c = DMatrix::from_fn(free.len(), free.len(), |a, b| cov[(free[a], free[b])]);
        let e = DVector::from_column_slice(&errors);
        c.cholesky().map_or(f64::NAN, |ch| e.dot(&ch.solve(&e)))
    };
    // The reference's true error, in the coordinates the budget moves it in: the truth is the
    // measured reference moved by `d_true`.
    let n_ref = reference.dim();
    let mut d_true = DVector::<f64>::zeros(n_ref);
    for (c, (cal, tru)) in reference.cameras.iter().zip(truths).enumerate() {
        let b = gyrocal_core::calibration::N_PARAMS * c;
        let v = gyrocal_core::calibration::camera_offset(cal, tru);
        for (k, x) in v.into_iter().enumerate() {
            d_true[b + k] = x;
        }
    }
    d_true[n_ref - 2] = rig.beams.alpha_rad - reference.beams.alpha;
    d_true[n_ref - 1] = rig.beams.beta_rad - reference.beams.beta;
    let total_ref = reference.total();
    let used: Vec<usize> = (0..n_ref).filter(|&k| total_ref[(k, k)] > 0.0).collect();
    let nse_reference = {
        let c = DMatrix::from_fn(used.len(), used.len(), |a, b| total_ref[(used[a], used[b])]);
        let e = DVector::from_fn(used.len(), |a, _| d_true[used[a]]);
        c.cholesky().map_or(f64::NAN, |ch| e.dot(&ch.solve(&e)))
    };
    // Fitted against the measured reference, the gyro is off by `-J d_true` from what the true
    // reference would give.
    let carried = -(&budget.sensitivity * &d_true);
    let after: Vec<f64> = free
        .iter()
        .zip(&errors)
        .map(|(&p, e)| e - carried[p])
        .collect();
    let nse_after_reference = {
        let c = DMatrix::from_fn(free.len(), free.len(), |a, b| {
            fit.covariance[(free[a], free[b])]
        });
        let e = DVector::from_column_slice(&after);
        c.cholesky().map_or(f64::NAN, |ch| e.dot(&ch.solve(&e)))
    };
    ReferenceRun {
        nse_reference,
        reference_parameters: used.len(),
        nse_after_reference,
        nse_total: nse(&budget.covariance_total),
        nse_statistical: nse(&fit.covariance),
        frames_posed,
        fit,
        budget,
        truth,
        free,
        errors,
    }
}

/// What a set of runs says of the budget.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Coverage {
    /// Runs.
    pub runs: usize,
    /// Estimated parameters per run.
    pub parameters: usize,
    /// Mean NSE with the total covariance (`parameters` expected).
    pub mean_nse_total: f64,
    /// Mean NSE with the statistical covariance alone.
    pub mean_nse_statistical: f64,
    /// Fraction of the parameters' errors within 3 total standard deviations.
    pub within_3_total: f64,
    /// The same with the statistical standard deviations.
    pub within_3_statistical: f64,
    /// Largest error in total standard deviations.
    pub worst_z_total: f64,
    /// RMS of the scale-factor errors (ppm).
    pub scale_factor_rms_ppm: f64,
    /// RMS of the scale factors' total standard deviations (ppm).
    pub scale_factor_std_total_ppm: f64,
    /// RMS of their statistical standard deviations (ppm).
    pub scale_factor_std_statistical_ppm: f64,
    /// RMS of the misalignment errors (`K_ij`, i != j; arcsec for a gyro in rad/s).
    pub misalignment_rms_arcsec: f64,
    /// RMS of their total standard deviations (arcsec).
    pub misalignment_std_total_arcsec: f64,
}

/// The coverage of `runs`.
pub fn coverage(runs: &[ReferenceRun]) -> Coverage {
    const ARCSEC: f64 = std::f64::consts::PI / 180.0 / 3600.0;
    let n = runs.len().max(1) as f64;
    let (mut within_t, mut within_s, mut count, mut worst) = (0usize, 0usize, 0usize, 0.0f64);
    let (mut sf, mut sf_t, mut sf_s, mut nsf) = (0.0, 0.0, 0.0, 0.0);
    let (mut mis, mut mis_t, mut nmis) = (0.0, 0.0, 0.0);
    for r in runs {
        for (k, &p) in r.free.iter().enumerate() {
            let (st, ss) = (r.budget.std_total[p], r.budget.std_statistical[p]);
            let e = r.errors[k];
            within_t += usize::from((e / st).abs() < 3.0);
            within_s += usize::from((e / ss).abs() < 3.0);
            worst = worst.max((e / st).abs());
            count += 1;
            if p < 9 {
                let (i, j) = (p / 3, p % 3);
                if i == j {
                    sf += (e * 1e6).powi(2);
                    sf_t += (st * 1e6).powi(2);
                    sf_s += (ss * 1e6).powi(2);
                    nsf += 1.0;
                } else {
                    mis += (e / ARCSEC).powi(2);
                    mis_t += (st / ARCSEC).powi(2);
                    nmis += 1.0;
                }
            }
        }
    }
    let rms = |s: f64, k: f64| if k > 0.0 { (s / k).sqrt() } else { f64::NAN };
    let c = count.max(1) as f64;
    Coverage {
        runs: runs.len(),
        parameters: runs.first().map_or(0, |r| r.free.len()),
        mean_nse_total: runs.iter().map(|r| r.nse_total).sum::<f64>() / n,
        mean_nse_statistical: runs.iter().map(|r| r.nse_statistical).sum::<f64>() / n,
        within_3_total: within_t as f64 / c,
        within_3_statistical: within_s as f64 / c,
        worst_z_total: worst,
        scale_factor_rms_ppm: rms(sf, nsf),
        scale_factor_std_total_ppm: rms(sf_t, nsf),
        scale_factor_std_statistical_ppm: rms(sf_s, nsf),
        misalignment_rms_arcsec: rms(mis, nmis),
        misalignment_std_total_arcsec: rms(mis_t, nmis),
    }
}
