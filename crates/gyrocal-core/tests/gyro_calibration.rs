//! Gyro calibration against a simulated attitude: the estimator recovers the error model within
//! its reported uncertainty, its derivatives match finite differences, and bad input is refused.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::gyro::{
    AttitudeSample, GyroError, GyroFitOptions, GyroModel, GyroSample, N_PARAMS, PARAMETER_NAMES,
    RateNoise, TIME_OFFSET_INDEX, Terms, calibrate_gyro,
};
use gyrocal_core::rotation::exp_so3;
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG / 3600.0;
const G0: f64 = 9.80665;

/// Smooth motion over the paper's ranges: world-to-body matrix at time `t` (s).
fn attitude(t: f64) -> Matrix3<f64> {
    let w = 2.0 * std::f64::consts::PI;
    let yaw = 30.0 * DEG * (w * 0.11 * t).sin() + 12.0 * DEG * (w * 0.37 * t + 1.0).sin();
    let pitch = 20.0 * DEG * (w * 0.13 * t + 0.5).sin() + 8.0 * DEG * (w * 0.41 * t).sin();
    let roll = 25.0 * DEG * (w * 0.07 * t + 2.0).sin() + 10.0 * DEG * (w * 0.29 * t + 0.3).sin();
    euler_to_matrix(yaw, pitch, roll)
}

/// Body rate: `[w x] = -dB/dt B^T` (central difference, exact to about 1e-9 rad/s).
fn rate(t: f64) -> Vector3<f64> {
    let e = 1e-5;
    let d = (attitude(t + e) - attitude(t - e)) / (2.0 * e);
    let m = -d * attitude(t).transpose();
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

fn tactical() -> GyroModel {
    GyroModel {
        k: Matrix3::new(
            1.0 + 300e-6,
            1.0e-3,
            -0.5e-3,
            -0.8e-3,
            1.0 - 200e-6,
            0.7e-3,
            0.4e-3,
            -0.6e-3,
            1.0 + 150e-6,
        ),
        bias: Vector3::new(1.0, -2.0, 0.5) * DEG_H,
        g_sensitivity: Matrix3::new(1.0, 0.5, -0.3, -0.4, 1.2, 0.2, 0.3, -0.6, 0.8) * (DEG_H / G0),
        time_offset_s: 0.0123,
        ..GyroModel::IDEAL
    }
}

struct Scenario {
    att: Vec<AttitudeSample>,
    gyro: Vec<GyroSample>,
}

fn scenario(
    truth: &GyroModel,
    seconds: f64,
    att_sigma: f64,
    arw: f64,
    seed: u64,
    att_hz: f64,
    gyro_hz: f64,
) -> Scenario {
    let mut rng = StdRng::seed_from_u64(seed);
    let n01 = Normal::new(0.0, 1.0).unwrap();
    let att = (0..(seconds * att_hz) as usize)
        .map(|j| {
            let t = j as f64 / att_hz;
            let e = Vector3::from_fn(|_, _| att_sigma * n01.sample(&mut rng));
            AttitudeSample {
                t_s: t,
                matrix: exp_so3(&(-e)) * attitude(t),
                covariance: Matrix3::identity() * (att_sigma * att_sigma),
            }
        })
        .collect();
    let h = 1.0 / gyro_hz;
    let sd = arw / h.sqrt();
    // The gyro starts 0.2 s before the camera on its own clock and ends 0.2 s after.
    let gyro = (0..((seconds + 0.4) * gyro_hz) as usize)
        .map(|k| {
            let tg = -0.2 + k as f64 * h;
            let tc = tg + truth.time_offset_s;
            let f = attitude(tc) * Vector3::new(0.0, 0.0, G0);
            let n = Vector3::from_fn(|_, _| sd * n01.sample(&mut rng));
            GyroSample {
                t_s: tg,
                raw: truth.output_at(tg, &rate(tc), &f) + n,
                invalid: false,
            }
        })
        .collect();
    Scenario { att, gyro }
}

fn nse(fit: &gyrocal_core::gyro::GyroFit, truth: &GyroModel) -> f64 {
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    let free: Vec<usize> = (0..N_PARAMS).filter(|&p| fit.terms.free(p)).collect();
    let n = free.len();
    let c = nalgebra::DMatrix::from_fn(n, n, |i, j| fit.covariance[(free[i], free[j])]);
    let v = nalgebra::DVector::from_fn(n, |i, _| e[free[i]]);
    let inv = c.cholesky().unwrap().inverse();
    (v.transpose() * inv * v)[(0, 0)]
}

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
            let fit = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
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
        ..GyroFitOptions::default()
    };
    let fit = calibrate_gyro(&s.att, &s.gyro, &with(Terms::ALL)).unwrap();
    assert_eq!(fit.terms.count(), N_PARAMS);
    // The epoch is mid-recording (the camera clock less the initial clock offset, 0 here).
    let mid = 0.5 * (seconds - 0.01);
    assert!(
        (fit.model.bias_epoch_s - mid).abs() < 1e-9,
        "{}",
        fit.model.bias_epoch_s
    );
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    let sd = fit.std().to_vector();
    for p in 0..N_PARAMS {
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
    let free = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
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
        max_time_offset_s: 0.0,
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
    // Streams that do not overlap.
    let late: Vec<GyroSample> = s
        .gyro
        .iter()
        .map(|g| GyroSample {
            t_s: g.t_s + 100.0,
            ..*g
        })
        .collect();
    assert!(matches!(
        calibrate_gyro(&s.att, &late, &GyroFitOptions::default()),
        Err(GyroError::TooFewIntervals { .. })
    ));
}

/// Monte Carlo of the estimator: `GYROCAL_MC_RUNS` runs (default 2) of a `GYROCAL_MC_SECONDS`
/// (default 40) tactical-grade scenario with 5" attitude noise at 100 Hz and a 400 Hz gyro.
/// `scripts/gyro_monte_carlo.sh` runs it large and writes `docs/gyro-monte-carlo.md`; here it
/// checks what a few runs can: every estimate within 4.5 sigma, the NSE within the chi-square's
/// 99.9 % range, the clock offset within a tenth of a camera period, the ARW within 40 % (20 % from 10 minutes).
#[test]
fn monte_carlo_of_the_tactical_scenario() {
    let runs: usize = std::env::var("GYROCAL_MC_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let seconds: f64 = std::env::var("GYROCAL_MC_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40.0);
    let truth = tactical();
    let arw = 0.05 * DEG / 60.0;
    let (mut within3, mut total, mut nse_sum) = (0usize, 0usize, 0.0);
    let mut worst: f64 = 0.0;
    let mut sf_z = [0.0; 3];
    let (mut dt_worst, mut arw_worst): (f64, f64) = (0.0, 0.0);
    let mut sd_sum = SVectorSum::default();
    for r in 0..runs {
        let s = scenario(
            &truth,
            seconds,
            5.0 / 3600.0 * DEG,
            arw,
            1000 + r as u64,
            100.0,
            400.0,
        );
        let fit = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
        let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
        let sd = fit.std().to_vector();
        for p in (0..N_PARAMS).filter(|&p| fit.terms.free(p)) {
            let z = e[p] / sd[p];
            within3 += usize::from(z.abs() < 3.0);
            total += 1;
            worst = worst.max(z.abs());
        }
        for i in 0..3 {
            sf_z[i] += e[i * 4] / sd[i * 4];
        }
        nse_sum += nse(&fit, &truth);
        dt_worst = dt_worst.max(e[TIME_OFFSET_INDEX].abs());
        arw_worst = arw_worst.max((fit.rate_noise_psd.sqrt() / arw - 1.0).abs());
        sd_sum.add(&sd);
    }
    let n = runs as f64;
    let mean_nse = nse_sum / n;
    let sf_mean_z = sf_z.map(|s| s / n);
    let sd = sd_sum.mean(n);
    println!("runs {runs} of {seconds} s");
    println!(
        "within 3 sigma: {:.4} ({within3} of {total}); worst |error|/std {worst:.2}",
        within3 as f64 / total as f64
    );
    println!("mean NSE {mean_nse:.2} (22 parameters)");
    println!(
        "mean scale-factor error / std: {:.3} {:.3} {:.3} (std of this mean {:.3})",
        sf_mean_z[0],
        sf_mean_z[1],
        sf_mean_z[2],
        1.0 / n.sqrt()
    );
    println!("worst clock offset error {:.1} us", dt_worst * 1e6);
    println!("worst ARW error {:.1} %", arw_worst * 100.0);
    println!(
        "typical std: scale factor {:.2} ppm, misalignment {:.2} arcsec, bias {:.4} deg/h, \
         g-sensitivity {:.4} deg/h/g, clock offset {:.2} us",
        sd[0] * 1e6,
        sd[1] / DEG * 3600.0,
        sd[9] / DEG_H,
        sd[12] / DEG_H * G0,
        sd[21] * 1e6
    );
    assert!(worst < 4.5, "worst {worst}");
    // Mean of `runs` chi-square(22) variables: 22 +- 6.6 / sqrt(runs); 99.9 % within 3.3 of that.
    let spread = 3.3 * (44.0 / n).sqrt();
    assert!((mean_nse - 22.0).abs() < spread, "mean NSE {mean_nse}");
    assert!(dt_worst < 1e-3, "clock offset error {dt_worst} s");
    // The rate noise shows only at long time scales (the attitude's noise dominates the short
    // ones): 20 % needs the 10-minute recordings of the large run.
    let arw_bound = if seconds >= 600.0 { 0.2 } else { 0.4 };
    assert!(arw_worst < arw_bound, "ARW error {arw_worst}");
}

/// Running sum of the parameters' standard deviations.
#[derive(Default)]
struct SVectorSum(Vec<f64>);

impl SVectorSum {
    fn add(&mut self, v: &nalgebra::SVector<f64, N_PARAMS>) {
        if self.0.is_empty() {
            self.0 = vec![0.0; N_PARAMS];
        }
        for (s, x) in self.0.iter_mut().zip(v.iter()) {
            *s += x;
        }
    }
    fn mean(&self, n: f64) -> Vec<f64> {
        self.0.iter().map(|s| s / n).collect()
    }
}
