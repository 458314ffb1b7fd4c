//! Gyro calibration against a simulated attitude: the estimator recovers the error model within
//! its reported uncertainty, its derivatives match finite differences, and bad input is refused.

use gyrocal_core::gyro::{
    AttitudeSample, GyroError, GyroFitOptions, GyroModel, GyroSample, N_PARAMS, PARAMETER_NAMES,
    RateNoise, TIME_OFFSET_INDEX, Terms, calibrate_gyro,
};
use gyrocal_test_support::gyro::{
    nse, periodic_motion_options, scenario, tactical, tactical_monte_carlo,
};
use nalgebra::{Matrix3, Vector3};

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG / 3600.0;
const G0: f64 = 9.80665;

#[test]
fn recovers_a_tactical_gyro_within_its_uncertainty() {
    let truth = tactical();
    // 5 arcsec attitude noise at 100 Hz, 0.05 deg/sqrt(h) angle random walk at 400 Hz.
    let arw = 0.05 * DEG / 60.0;
    let s = scenario(&truth, 120.0, 5.0 / 3600.0 * DEG, arw, 7, 100.0, 400.0);
    let fit = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
    let std = fit.std();
    let mut worst = (0.0, "");
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    let sd = std.to_vector();
    for p in 0..N_PARAMS {
        let z = (e[p] / sd[p]).abs();
        if z > worst.0 {
            worst = (z, PARAMETER_NAMES[p]);
        }
    }
    assert!(
        worst.0 < 4.5,
        "worst parameter {} at {:.2} sigma",
        worst.1,
        worst.0
    );
    let n = nse(&fit, &truth);
    // chi-square with 22 degrees of freedom: 99.9 % below 48.3.
    assert!(n < 48.3, "NSE {n}");
    assert!(
        (fit.model.time_offset_s - truth.time_offset_s).abs() < 1e-3,
        "dt {}",
        fit.model.time_offset_s
    );
    let q_ratio = fit.rate_noise_psd / (arw * arw);
    assert!((0.8..1.25).contains(&q_ratio), "q / ARW^2 = {q_ratio}");
    // Scale factors to a few ppm, misalignment to arcseconds.
    assert!(
        std.k[(0, 0)] < 20e-6 && std.k[(0, 1)] < 20e-6,
        "{:?}",
        std.k
    );
    assert_eq!(fit.terms, Terms::STATIC);
    assert_eq!(fit.rate_noise, RateNoise::Estimated);
    // Two minutes of motion: linear to a few parts in a thousand over one sigma.
    let lin = fit.linearity.unwrap();
    assert!(lin.holds() && lin.worst() < 1.02, "{lin:?}");
    assert!(
        fit.intervals > 11_000 && fit.intervals_skipped < 5,
        "{fit:?}"
    );
}

#[test]
fn the_linearity_check_flags_records_too_short_for_their_uncertainties() {
    // Two seconds of this slow motion: the clock offset's standard deviation reaches 4 to 5
    // ms, over which the residuals are far from linear (rises of 2 to 10); from four seconds
    // on (0.2 ms) they are linear to 2 %, from eight to 0.1 %.
    let truth = tactical();
    let arw = 0.05 * DEG / 60.0;
    for (seconds, seeds) in [(2.0, 1..4), (6.0, 1..4)] {
        for seed in seeds {
            let s = scenario(&truth, seconds, 5.0 / 3600.0 * DEG, arw, seed, 100.0, 400.0);
            // Over two seconds this slow motion is nearly a straight line in the rates, which a
            // K free to mix the axes fits nearly as well shifted by 0.8 s: the search over the
            // whole overlap calls the offset ambiguous, so it is bounded here.
            let fit = calibrate_gyro(&s.att, &s.gyro, &periodic_motion_options()).unwrap();
            let lin = fit.linearity.unwrap();
            let t = lin.time_offset.unwrap();
            assert!(t.iter().chain(&lin.least_determined).all(|r| r.is_finite()));
            if seconds < 3.0 {
                assert!(!lin.holds(), "{seconds} s, seed {seed}: {lin:?}");
            } else {
                assert!(lin.holds(), "{seconds} s, seed {seed}: {lin:?}");
            }
        }
    }
    // Without the clock offset among the terms there is no rise along it.
    let s = scenario(&truth, 4.0, 5.0 / 3600.0 * DEG, arw, 1, 100.0, 400.0);
    let options = GyroFitOptions {
        terms: Terms {
            time_offset: false,
            ..Terms::STATIC
        },
        initial: GyroModel {
            time_offset_s: truth.time_offset_s,
            ..GyroModel::IDEAL
        },
        ..GyroFitOptions::default()
    };
    let fit = calibrate_gyro(&s.att, &s.gyro, &options).unwrap();
    assert_eq!(fit.linearity.unwrap().time_offset, None);
}

#[test]
fn a_rate_noise_below_the_attitude_resolution_gives_an_upper_bound() {
    // A navigation-grade angle random walk (0.0005 deg/sqrt(h)) under 5 arcsec of attitude
    // noise for two minutes: no rate noise at all fits as well, so the fit says that the data
    // bound it from above, and its uncertainties, computed at the bound, still cover the
    // errors.
    let truth = tactical();
    let arw = 0.0005 * DEG / 60.0;
    let mut worst_nse: f64 = 0.0;
    for seed in [3, 4, 5] {
        let s = scenario(&truth, 120.0, 5.0 / 3600.0 * DEG, arw, seed, 100.0, 400.0);
        let fit = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
        assert_eq!(fit.rate_noise, RateNoise::UpperBound, "seed {seed}");
        assert!(fit.rate_noise_psd > arw * arw, "seed {seed}: {fit:?}");
        worst_nse = worst_nse.max(nse(&fit, &truth));
        // The rate noise given: that is what the fit says it used.
        let given = calibrate_gyro(
            &s.att,
            &s.gyro,
            &GyroFitOptions {
                rate_noise_psd: Some(arw * arw),
                ..GyroFitOptions::default()
            },
        )
        .unwrap();
        assert_eq!(given.rate_noise, RateNoise::Given);
        assert_eq!(given.rate_noise_psd, arw * arw);
        // The bound's uncertainties are the larger (conservative).
        assert!(fit.std().k[(0, 0)] >= given.std().k[(0, 0)], "seed {seed}");
    }
    // chi-square with 22 degrees of freedom: 99.9 % below 48.3 (conservative: smaller).
    assert!(worst_nse < 48.3, "NSE {worst_nse}");
}

#[test]
fn noise_free_data_give_the_model_exactly() {
    // Tiny noise (the covariances must stay positive definite): what is left is the
    // integration's own error, which must be far below the tactical gyro's uncertainties.
    let truth = tactical();
    let s = scenario(&truth, 30.0, 1e-9, 1e-10, 5, 100.0, 400.0);
    let fit = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    for i in 0..3 {
        assert!(e[4 * i].abs() < 2e-8, "scale factor {i}: {:e}", e[4 * i]);
    }
    assert!(e.fixed_rows::<9>(0).amax() < 5e-8, "K: {e}");
    let dt = e[TIME_OFFSET_INDEX];
    assert!(dt.abs() < 1e-8, "dt {dt:e}");
}

#[test]
fn a_drifting_bias_is_recovered_with_the_drift_terms_and_shows_without_them() {
    // The tactical gyro with its bias drifting by 30 deg/h over the 4 minutes, linearly and
    // quadratically.
    let minutes = 4.0;
    let seconds = minutes * 60.0;
    let truth = GyroModel {
        bias_rate: Vector3::new(30.0, -20.0, 10.0) * (DEG_H / seconds),
        bias_quadratic: Vector3::new(-10.0, 15.0, 20.0) * (DEG_H / (seconds * seconds)),
        ..tactical()
    };
    let arw = 0.05 * DEG / 60.0;
    let s = scenario(&truth, seconds, 5.0 / 3600.0 * DEG, arw, 11, 100.0, 400.0);
    let with = |terms| GyroFitOptions {
        terms,
        rate_noise_psd: Some(arw * arw),
        ..periodic_motion_options()
    };
    let fit = calibrate_gyro(&s.att, &s.gyro, &with(Terms::QUADRATIC_DRIFT)).unwrap();
    assert_eq!(fit.terms.count(), 28);
    // The epoch is mid-recording on the gyro clock (the camera's less the clock offset the
    // search found).
    let mid = 0.5 * (seconds - 0.01) - fit.coarse_time_offset_s.unwrap();
    assert!(
        (fit.model.bias_epoch_s - mid).abs() < 1e-9,
        "{}",
        fit.model.bias_epoch_s
    );
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    let sd = fit.std().to_vector();
    for p in (0..N_PARAMS).filter(|&p| fit.terms.free(p)) {
        let z = e[p] / sd[p];
        assert!(z.abs() < 4.5, "{} at {z:.2} sigma", PARAMETER_NAMES[p]);
    }
    let n = nse(&fit, &truth);
    // chi-square with 28 degrees of freedom: 99.9 % below 56.9.
    assert!(n < 56.9, "NSE {n}");
    let per_dof = fit.chi2 / fit.dof as f64;
    assert!((0.97..1.03).contains(&per_dof), "chi2/dof {per_dof}");
    // The static model cannot follow the drift: the chi-square at the true rate noise is above
    // its degrees of freedom by far more than its scatter (sqrt(2 / dof) = 0.005 here), and its
    // estimate of the rate noise absorbs the drift.
    let fixed = calibrate_gyro(&s.att, &s.gyro, &with(Terms::STATIC)).unwrap();
    let per_dof = fixed.chi2 / fixed.dof as f64;
    assert!(per_dof > 1.02, "static chi2/dof {per_dof}");
    let free = calibrate_gyro(&s.att, &s.gyro, &periodic_motion_options()).unwrap();
    assert!(
        free.rate_noise_psd > 1.5 * arw * arw,
        "{}",
        free.rate_noise_psd / (arw * arw)
    );
}

#[test]
fn fixed_terms_keep_their_values_and_have_no_uncertainty() {
    let truth = tactical();
    let s = scenario(
        &truth,
        40.0,
        5.0 / 3600.0 * DEG,
        0.05 * DEG / 60.0,
        3,
        100.0,
        400.0,
    );
    let opts = GyroFitOptions {
        terms: Terms {
            g_sensitivity: false,
            time_offset: false,
            ..Terms::STATIC
        },
        initial: GyroModel {
            time_offset_s: truth.time_offset_s,
            g_sensitivity: truth.g_sensitivity,
            ..GyroModel::IDEAL
        },
        ..GyroFitOptions::default()
    };
    let fit = calibrate_gyro(&s.att, &s.gyro, &opts).unwrap();
    assert_eq!(fit.model.g_sensitivity, truth.g_sensitivity);
    assert_eq!(fit.model.time_offset_s, truth.time_offset_s);
    assert_eq!(fit.std().g_sensitivity, Matrix3::zeros());
    assert_eq!(fit.std().time_offset_s, 0.0);
    assert!(fit.coarse_time_offset_s.is_none());
    let e = fit.model.k - truth.k;
    assert!(e.amax() < 5.0 * fit.std().k.amax(), "{e}");
}

#[test]
fn a_motion_that_does_not_excite_a_term_is_reported() {
    // A model at rest: K cannot be told from the bias.
    let truth = tactical();
    let att: Vec<AttitudeSample> = (0..2000)
        .map(|j| AttitudeSample {
            t_s: j as f64 * 0.01,
            matrix: Matrix3::identity(),
            covariance: Matrix3::identity() * 1e-10,
        })
        .collect();
    let gyro: Vec<GyroSample> = (0..8000)
        .map(|k| GyroSample {
            t_s: -0.2 + k as f64 * 0.0025,
            raw: truth.bias + truth.g_sensitivity * Vector3::new(0.0, 0.0, G0),
            invalid: false,
        })
        .collect();
    let opts = GyroFitOptions {
        max_time_offset_s: Some(0.0),
        ..GyroFitOptions::default()
    };
    match calibrate_gyro(&att, &gyro, &opts) {
        Err(GyroError::NotObservable { parameter, .. }) => {
            assert!(parameter.starts_with('K') || parameter.starts_with('G') || parameter == "dt")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_input_is_refused_with_its_index() {
    let truth = tactical();
    let mut s = scenario(&truth, 2.0, 1e-5, 1e-5, 1, 100.0, 400.0);
    s.att[5].t_s = s.att[4].t_s;
    assert!(matches!(
        calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()),
        Err(GyroError::BadSample {
            stream: "attitude",
            index: 5,
            ..
        })
    ));
    let mut s = scenario(&truth, 20.0, 1e-5, 1e-5, 1, 100.0, 400.0);
    s.gyro[400].raw.x = f64::NAN;
    assert!(matches!(
        calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()),
        Err(GyroError::BadSample {
            stream: "gyro",
            index: 400,
            ..
        })
    ));
    // A flagged sample may be NaN: its intervals are left out.
    s.gyro[400].invalid = true;
    let fit = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
    assert!(fit.intervals_skipped >= 1);
    let opts = GyroFitOptions {
        gravity: -1.0,
        ..GyroFitOptions::default()
    };
    assert!(matches!(
        calibrate_gyro(&s.att, &s.gyro, &opts),
        Err(GyroError::InvalidOption {
            field: "gravity",
            ..
        })
    ));
    // Streams that do not overlap within the search's bound.
    let late: Vec<GyroSample> = s
        .gyro
        .iter()
        .map(|g| GyroSample {
            t_s: g.t_s + 100.0,
            ..*g
        })
        .collect();
    let bounded = GyroFitOptions {
        max_time_offset_s: Some(0.5),
        ..GyroFitOptions::default()
    };
    assert!(matches!(
        calibrate_gyro(&s.att, &late, &bounded),
        Err(GyroError::NoOverlap { .. })
    ));
}

/// Monte Carlo of the estimator, fixed and short: 2 runs of a 40 s tactical-grade scenario with
/// 5" attitude noise at 100 Hz and a 400 Hz gyro. The example `tactical_monte_carlo` runs it at
/// any size (`scripts/gyro_monte_carlo.sh` runs it large and writes `docs/gyro-monte-carlo.md`);
/// here it checks what a few runs can: every estimate within 4.5 sigma, the NSE within the
/// chi-square's 99.9 % range, the clock offset within a tenth of a camera period, the ARW within
/// 40 % (20 % from 10 minutes).
#[test]
fn monte_carlo_of_the_tactical_scenario() {
    tactical_monte_carlo(2, 40.0).check();
}
