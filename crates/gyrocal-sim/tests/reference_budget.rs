//! The uncertainty budget against the truth: a small version (four runs of 10 s at 0.5 mm
//! survey) of the Monte Carlo of `docs/uncertainty.md` (`scripts/reference_monte_carlo.sh`
//! runs the full one). Every run
//! redraws the markers' survey, the marker pixels' noise, the beams' angles and the attitude's
//! noise, calibrates the cameras afresh and fits the gyro; the total standard deviations must
//! cover the errors that the statistical ones alone do not.

use gyrocal_core::gyro::GyroFitOptions;
use gyrocal_io::files::rig::Rig;
use gyrocal_sim::reference_run::{
    Calibration, Coverage, ReferenceErrors, ReferenceRun, coverage, reference_run,
    rendered_reference_run,
};
use gyrocal_sim::{Compression, GyroGrade, GyroOptions, SimOptions};
use rayon::prelude::*;

/// Ten seconds of the paper's rig at 50 Hz with a tactical gyro, no calibration sequence (the
/// markers are seen at the spot level).
fn options(seed: u64) -> SimOptions {
    SimOptions {
        seed,
        duration_s: 10.0,
        rate_hz: 50.0,
        frames_per_marker: 0,
        compression: Compression::None,
        // The reference's errors alone: a gyro the static fit describes exactly.
        gyro: Some(GyroOptions::preset(GyroGrade::Tactical).without_rate_terms()),
        ..SimOptions::default()
    }
}

#[test]
fn the_total_uncertainty_covers_the_references_errors() {
    let rig = Rig::paper();
    let errors = ReferenceErrors {
        survey_sigma_mm: 0.5,
        marker_pixel_sigma_px: 0.02,
        beam_sigma_rad: 2e-5,
    };
    let runs: Vec<_> = (1..=4u64)
        .into_par_iter()
        .map(|seed| {
            reference_run(
                &rig,
                &options(seed),
                &errors,
                Calibration::PerCamera,
                &GyroFitOptions::default(),
                seed,
            )
            .unwrap()
        })
        .collect();
    let c = coverage(&runs);
    println!("{c:#?}");
    let p = c.parameters as f64;
    // Neither optimistic nor grossly conservative (the full Monte Carlo of docs/uncertainty.md
    // finds the mean NSE within 5 % of 22; four runs of a chi-square with 22 degrees of freedom
    // scatter their mean by 15 %).
    assert!(
        c.mean_nse_total > 0.4 * p && c.mean_nse_total < 1.3 * p,
        "mean NSE with the budget {} for {p} parameters",
        c.mean_nse_total
    );
    // Without the reference's share the errors are several times what is reported.
    assert!(
        c.mean_nse_statistical > 2.0 * c.mean_nse_total,
        "the statistical covariance alone: NSE {}",
        c.mean_nse_statistical
    );
    assert!(c.within_3_total >= 0.95, "{c:?}");
    // The reference dominates the scale factors at this survey.
    assert!(c.scale_factor_std_total_ppm > 1.5 * c.scale_factor_std_statistical_ppm);
}

/// The checks of an honest reference: its own NSE (mean over `runs`) within `reference` times
/// its parameter count, the gyro's mean NSE with the total covariance within `gyro` times its
/// parameter count, and 95 % of the errors within three total standard deviations. Returns the
/// coverage.
fn check_honest(
    what: &str,
    runs: &[ReferenceRun],
    reference: (f64, f64),
    gyro: (f64, f64),
) -> Coverage {
    let reference_nse = runs.iter().map(|r| r.nse_reference).sum::<f64>() / runs.len() as f64;
    let n = runs[0].reference_parameters as f64;
    assert!(
        reference_nse > reference.0 * n && reference_nse < reference.1 * n,
        "{what}: the reference's NSE {reference_nse} for {n} parameters"
    );
    let c = coverage(runs);
    println!("{what}: {c:#?}");
    let p = c.parameters as f64;
    assert!(
        c.mean_nse_total > gyro.0 * p && c.mean_nse_total < gyro.1 * p,
        "{what}: mean NSE with the budget {} for {p} parameters",
        c.mean_nse_total
    );
    assert!(c.within_3_total >= 0.95, "{what}: {c:?}");
    c
}

/// The self-calibrated reference on the same runs: its covariance describes its own errors (the
/// cameras' and beams' 46 parameters against the truth), the gyro's total covers the gyro's
/// errors, and the reference's share of the scale factors is smaller than the per-camera
/// calibration's.
#[test]
fn the_self_calibrated_reference_is_honest_and_better_than_its_markers() {
    let rig = Rig::paper();
    let errors = ReferenceErrors {
        survey_sigma_mm: 0.3,
        marker_pixel_sigma_px: 0.02,
        beam_sigma_rad: 2e-5,
    };
    let run = |cal: Calibration| -> Vec<_> {
        (1..=3u64)
            .into_par_iter()
            .map(|seed| {
                reference_run(
                    &rig,
                    &options(seed),
                    &errors,
                    cal,
                    &GyroFitOptions::default(),
                    seed,
                )
                .unwrap()
            })
            .collect()
    };
    let own = run(Calibration::PerCamera);
    let adjusted = run(Calibration::SelfCalibrated);
    // Three runs of a chi-square with 46 degrees of freedom scatter their mean by 12 %.
    check_honest("self-calibrated", &adjusted, (0.6, 1.5), (0.4, 1.4));
    // The reference's share of the scale factors, RMS over runs and axes.
    let share = |runs: &[ReferenceRun]| {
        let s: f64 = runs
            .iter()
            .flat_map(|r| [0, 4, 8].map(|k| r.budget.std_reference[k].powi(2)))
            .sum();
        (s / (3 * runs.len()) as f64).sqrt() * 1e6
    };
    let (before, after) = (share(&own), share(&adjusted));
    println!(
        "scale factors' reference std: per camera {before:.2} ppm, self-calibrated {after:.2} ppm"
    );
    assert!(after < 0.8 * before, "{before} -> {after} ppm");
}

/// The same check through the whole chain on rendered images, as a lab runs it: each run
/// renders its recording (the marker sequence and the spot frames, the paper's rig binned
/// 2 x 2), the rig file states markers surveyed with a drawn 0.3 mm error, and the production
/// run calibrates the cameras from the rendered markers, self-calibrates the rig, poses every
/// frame from the rendered spots, fits the gyro and makes its budget. The reference's
/// covariance describes its own errors, and the total standard deviations cover the gyro's.
/// (`scripts/reference_monte_carlo.sh` with `--source rendered` runs the full study.)
#[test]
fn a_rendered_run_through_the_whole_chain_is_covered_by_its_budget() {
    let rig = Rig::paper_binned(2);
    let errors = ReferenceErrors {
        survey_sigma_mm: 0.3,
        marker_pixel_sigma_px: 0.0,
        beam_sigma_rad: 2e-5,
    };
    let runs: Vec<_> = (1..=3u64)
        .into_par_iter()
        .map(|seed| {
            let dir = tempfile::tempdir().unwrap();
            let options = SimOptions {
                frames_per_marker: 1,
                compression: Compression::Lz4,
                ..options(seed)
            };
            rendered_reference_run(
                &rig,
                &options,
                &errors,
                Calibration::SelfCalibrated,
                &GyroFitOptions::default(),
                dir.path(),
            )
            .unwrap()
        })
        .collect();
    for r in &runs {
        println!(
            "NSE {:.2} total, {:.2} statistical; reference {:.1}; {} frames posed",
            r.nse_total, r.nse_statistical, r.nse_reference, r.frames_posed
        );
        // Every frame of 10 s at 50 Hz but those whose spots leave the screens.
        assert!(r.frames_posed > 450, "{} frames posed", r.frames_posed);
    }
    let c = check_honest("rendered", &runs, (0.5, 1.6), (0.35, 1.6));
    // The survey still matters after the adjustment: the reference's share is reported.
    assert!(
        c.scale_factor_std_total_ppm > 1.1 * c.scale_factor_std_statistical_ppm,
        "{c:?}"
    );
}
