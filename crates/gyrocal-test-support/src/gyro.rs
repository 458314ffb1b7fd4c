//! The analytic tactical-gyro scenario: a smooth motion over the paper's ranges, a tactical
//! gyro's error model, the attitude and gyro samples of a run, and the Monte Carlo of the
//! estimator on it (`gyrocal-core`'s test `monte_carlo_of_the_tactical_scenario` and example
//! `tactical_monte_carlo`).

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::gyro::{
    AttitudeSample, GyroFit, GyroFitOptions, GyroModel, GyroSample, N_PARAMS, TIME_OFFSET_INDEX,
    calibrate_gyro,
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
pub fn attitude(t: f64) -> Matrix3<f64> {
    let w = 2.0 * std::f64::consts::PI;
    let yaw = 30.0 * DEG * (w * 0.11 * t).sin() + 12.0 * DEG * (w * 0.37 * t + 1.0).sin();
    let pitch = 20.0 * DEG * (w * 0.13 * t + 0.5).sin() + 8.0 * DEG * (w * 0.41 * t).sin();
    let roll = 25.0 * DEG * (w * 0.07 * t + 2.0).sin() + 10.0 * DEG * (w * 0.29 * t + 0.3).sin();
    euler_to_matrix(yaw, pitch, roll)
}

/// The fit's options for runs of [`attitude`] longer than its period: every frequency of the
/// motion is a multiple of 0.01 Hz, so it repeats every 100 s, and on a longer run a clock
/// offset of 100 s fits as well as the true one (the fit says so and stops). The search is
/// bounded to +-0.5 s around 0, as a lab knowing its clocks to a second would.
pub fn periodic_motion_options() -> GyroFitOptions {
    GyroFitOptions {
        max_time_offset_s: Some(0.5),
        ..GyroFitOptions::default()
    }
}

/// Body rate of [`attitude`]: `[w x] = -dB/dt B^T` (central difference, exact to about 1e-9
/// rad/s).
pub fn rate(t: f64) -> Vector3<f64> {
    rate_along(&attitude, t)
}

/// Body rate at time `t` of a motion given by its world-to-body matrix, as [`rate`].
pub fn rate_along(attitude: &dyn Fn(f64) -> Matrix3<f64>, t: f64) -> Vector3<f64> {
    let e = 1e-5;
    let d = (attitude(t + e) - attitude(t - e)) / (2.0 * e);
    let m = -d * attitude(t).transpose();
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// A tactical gyro: scale factors of a few hundred ppm, misalignments near a milliradian,
/// biases of a few deg/h, a g-sensitivity near 1 deg/h/g and a 12.3 ms clock offset.
pub fn tactical() -> GyroModel {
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

/// The samples of one run.
#[derive(Debug)]
pub struct Scenario {
    /// The measured attitude, on the camera's clock.
    pub att: Vec<AttitudeSample>,
    /// The gyro's samples, on its own clock.
    pub gyro: Vec<GyroSample>,
}

/// A run of `seconds` of [`attitude`]: the attitude at `att_hz` with `att_sigma` (rad) of
/// isotropic noise, the gyro `truth` at `gyro_hz` with an angle random walk `arw`
/// (rad/sqrt(s)), from 0.2 s before the attitude to 0.2 s after on its own clock.
pub fn scenario(
    truth: &GyroModel,
    seconds: f64,
    att_sigma: f64,
    arw: f64,
    seed: u64,
    att_hz: f64,
    gyro_hz: f64,
) -> Scenario {
    scenario_along(
        &attitude, truth, seconds, att_sigma, arw, seed, att_hz, gyro_hz,
    )
}

/// [`scenario`] along another motion, given by its world-to-body matrix at time `t` (s).
#[allow(clippy::too_many_arguments)]
pub fn scenario_along(
    attitude: &dyn Fn(f64) -> Matrix3<f64>,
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
                raw: truth.output_at(tg, &rate_along(attitude, tc), &f) + n,
                invalid: false,
            }
        })
        .collect();
    Scenario { att, gyro }
}

/// Normalised squared error of the fit's free parameters against the truth.
pub fn nse(fit: &GyroFit, truth: &GyroModel) -> f64 {
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    let free: Vec<usize> = (0..N_PARAMS).filter(|&p| fit.terms.free(p)).collect();
    let n = free.len();
    let c = nalgebra::DMatrix::from_fn(n, n, |i, j| fit.covariance[(free[i], free[j])]);
    let v = nalgebra::DVector::from_fn(n, |i, _| e[free[i]]);
    let inv = c.cholesky().unwrap().inverse();
    (v.transpose() * inv * v)[(0, 0)]
}

/// What the Monte Carlo of the tactical scenario showed (its statistics are printed as it ends).
#[derive(Debug, Clone, Copy)]
pub struct TacticalMonteCarlo {
    /// Runs.
    pub runs: usize,
    /// Length of each run (s).
    pub seconds: f64,
    /// Worst |error| / std over the estimates.
    pub worst: f64,
    /// Mean NSE over the runs.
    pub mean_nse: f64,
    /// Worst clock offset error (s).
    pub dt_worst: f64,
    /// Worst relative error of the angle random walk.
    pub arw_worst: f64,
}

/// Monte Carlo of the estimator: `runs` runs (seeds 1000, 1001, ...) of a `seconds` long
/// tactical-grade scenario with 5" attitude noise at 100 Hz and a 400 Hz gyro. Prints the
/// statistics (`runs ...` to `typical std ...`).
pub fn tactical_monte_carlo(runs: usize, seconds: f64) -> TacticalMonteCarlo {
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
        let fit = calibrate_gyro(&s.att, &s.gyro, &periodic_motion_options()).unwrap();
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
    TacticalMonteCarlo {
        runs,
        seconds,
        worst,
        mean_nse,
        dt_worst,
        arw_worst,
    }
}

impl TacticalMonteCarlo {
    /// Checks what the runs must show (panics otherwise): every estimate within 4.5 sigma, the
    /// NSE within the chi-square's 99.9 % range, the clock offset within a tenth of a camera
    /// period, the ARW within 40 % (20 % from 10 minutes).
    pub fn check(&self) {
        let TacticalMonteCarlo {
            runs,
            seconds,
            worst,
            mean_nse,
            dt_worst,
            arw_worst,
        } = *self;
        let n = runs as f64;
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
