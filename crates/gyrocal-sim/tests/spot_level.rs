//! The spot-level simulation against the rendered one, and the Monte Carlo of the gyro
//! calibration with the attitude noise the image pipeline produces.
//!
//! The Monte Carlo runs two short runs here; `scripts/gyro_monte_carlo.sh` runs the full study
//! (100 ten-minute runs per grade) with the example `pipeline_monte_carlo` (`cargo run --release
//! -p gyrocal-sim --example pipeline_monte_carlo -- --runs N --seconds S --grade G`) and keeps
//! what it prints in `docs/`.

use gyrocal_core::gyro::{AttitudeSample, GyroFit, GyroFitOptions, N_PARAMS, PARAMETER_NAMES};
use gyrocal_io::gyro::{GyroReadStats, attitude_sample, check_gyro, fit_gyro, read_gyro};
use gyrocal_io::pipeline::{PipelineOptions, process_recording};
use gyrocal_sim::spot_level::simulate_spot_level;
use gyrocal_sim::{GyroGrade, GyroOptions, simulate};
use gyrocal_test_support::pipeline::{attitude_nse, options, pipeline_monte_carlo, rig};

fn fit_at(
    att: &[AttitudeSample],
    gyro: &[gyrocal_core::gyro::GyroSample],
    rate_noise_psd: Option<f64>,
) -> GyroFit {
    let o = GyroFitOptions {
        rate_noise_psd,
        ..GyroFitOptions::default()
    };
    fit_gyro(att, gyro, GyroReadStats::default(), &o)
        .unwrap()
        .fit
}

#[test]
fn the_spot_level_run_measures_what_the_rendered_images_give() {
    let dir = tempfile::tempdir().unwrap();
    let mut rig = rig();
    let o = options(3, 4.0, GyroOptions::preset(GyroGrade::Tactical));
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(o.sensor_model().gain_e_per_dn);
    }
    let rec = dir.path().join("sim.mcap");
    let truth = simulate(
        &rig,
        &o,
        &rec,
        &dir.path().join("sim.truth.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    let cameras: Vec<_> = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    let mut rendered = Vec::new();
    let mut rendered_truth = Vec::new();
    let spot = simulate_spot_level(&rig, &o).unwrap();
    let epoch = i128::from(spot.epoch_ns);
    process_recording(
        &rig,
        &cameras,
        &rec,
        &PipelineOptions::for_rig(&rig),
        &mut |r| {
            if let Some(a) = attitude_sample(r, epoch) {
                rendered.push(a);
                let f = truth
                    .frames
                    .iter()
                    .find(|f| i128::from(f.stamp_ns) == r.stamp_ns)
                    .unwrap();
                rendered_truth.push(gyrocal_core::attitude::euler_to_matrix(
                    f.angles_rad[0],
                    f.angles_rad[1],
                    f.angles_rad[2],
                ));
            }
            Ok(())
        },
        &mut |_| {},
    )
    .unwrap();
    // The same frames, the same motion.
    assert_eq!(spot.frames, 400);
    assert_eq!(spot.frames_without_pose, 0, "{:?}", spot.first_failure);
    assert_eq!(rendered.len(), spot.attitude.len());
    for (a, b) in spot.true_attitude.iter().zip(&rendered_truth) {
        assert!((a - b).amax() < 1e-12);
    }
    // Each is right about its own noise, and they report the same noise.
    let (nse_r, sd_r) = attitude_nse(&rendered, &rendered_truth);
    let (nse_s, sd_s) = attitude_nse(&spot.attitude, &spot.true_attitude);
    // 400 frames: the mean of chi-square(3) / 3 is 1 +- 0.04; 4.5 sigma either way.
    for (what, nse) in [("rendered", nse_r), ("spot level", nse_s)] {
        assert!((nse / 3.0 - 1.0).abs() < 0.18, "{what}: attitude NSE {nse}");
    }
    assert!(
        (sd_r / sd_s - 1.0).abs() < 0.05,
        "reported attitude std: rendered {sd_r:.3}\", spot level {sd_s:.3}\""
    );
    // The gyro stream is the recording's, sample for sample.
    let (gyro, _) = read_gyro(&rec, &rig.topics.gyro, epoch, Some(o.gyro.unwrap().range)).unwrap();
    assert_eq!(gyro.len(), spot.gyro.len());
    for (a, b) in gyro.iter().zip(&spot.gyro) {
        assert!((a.t_s - b.t_s).abs() < 1e-9 && a.raw == b.raw && a.invalid == b.invalid);
    }
    // The gyro calibrations: the same uncertainty within 10 %, each consistent with the truth.
    let truth_model = spot.effective_gyro_truth().unwrap();
    // At the simulated rate noise, so that the uncertainties differ only by the attitude's.
    let arw = o.gyro.unwrap().arw_rad_sqrt_s;
    let fr = fit_at(&rendered, &gyro, Some(arw * arw));
    let fs = fit_at(&spot.attitude, &spot.gyro, Some(arw * arw));
    // The model's uncertainties, before the check of the residuals' frame-to-frame correlation
    // grows them (`GyroFit::autocorrelation`, by factors that scatter from run to run about 1 on
    // independent frames, as these are): the attitude's covariances alone set them.
    let model_std = |f: &GyroFit| {
        f.std()
            .to_vector()
            .component_div(&f.autocorrelation.expect("the check's factors"))
    };
    let (sr, ss) = (model_std(&fr), model_std(&fs));
    for p in (0..N_PARAMS).filter(|&p| fr.terms.free(p)) {
        let ratio = sr[p] / ss[p];
        assert!(
            (ratio - 1.0).abs() < 0.1,
            "{}: std rendered / spot level = {ratio:.3}",
            PARAMETER_NAMES[p]
        );
    }
    for (what, f) in [("rendered", &fr), ("spot level", &fs)] {
        let (nse, n) = check_gyro(f, &truth_model).unwrap();
        // chi-square(22): 99.9 % below 48.3.
        assert!(nse < 48.3, "{what}: gyro NSE {nse} for {n} parameters");
    }
}

/// The Monte Carlo with the pipeline's noise, fixed and short: two 30 s runs of a tactical gyro,
/// its rate noise estimated. `scripts/gyro_monte_carlo.sh` runs the full study (100 ten-minute
/// runs per grade) with the example `pipeline_monte_carlo`.
#[test]
fn monte_carlo_with_the_pipelines_noise() {
    pipeline_monte_carlo(2, 30.0, GyroGrade::Tactical, false).check();
}
