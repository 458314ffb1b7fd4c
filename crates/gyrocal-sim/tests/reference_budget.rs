//! The uncertainty budget against the truth: a small version (four runs of 10 s at 0.5 mm
//! survey) of the Monte Carlo of `docs/uncertainty.md` (`scripts/reference_monte_carlo.sh`
//! runs the full one). Every run
//! redraws the markers' survey, the marker pixels' noise, the beams' angles and the attitude's
//! noise, calibrates the cameras afresh and fits the gyro; the total standard deviations must
//! cover the errors that the statistical ones alone do not.

use gyrocal_core::gyro::GyroFitOptions;
use gyrocal_io::files::rig::Rig;
use gyrocal_sim::reference_run::{ReferenceErrors, coverage, reference_run};
use gyrocal_sim::{Compression, GyroGrade, GyroOptions, SimOptions};
use rayon::prelude::*;

#[test]
fn the_total_uncertainty_covers_the_references_errors() {
    let rig = Rig::paper();
    let options = |seed: u64| SimOptions {
        seed,
        duration_s: 10.0,
        rate_hz: 50.0,
        frames_per_marker: 0,
        compression: Compression::None,
        gyro: Some(GyroOptions::preset(GyroGrade::Tactical)),
        ..SimOptions::default()
    };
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
    // finds the budget about 20 % conservative in standard deviation; four runs of a
    // chi-square with 22 degrees of freedom scatter their mean by 15 %).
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
