//! The gyro fit gives the same bits whoever runs its jobs: on the calling thread ([`Serial`],
//! and `calibrate_gyro`), or on 2, 3 and 7 threads each taking a contiguous block of the jobs.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::gyro::{
    AttitudeSample, GyroFit, GyroFitOptions, GyroModel, GyroSample, calibrate_gyro,
    calibrate_gyro_with,
};
use gyrocal_core::parallel::{Executor, Serial};
use gyrocal_core::rotation::exp_so3;
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Runs the jobs on `threads` scoped threads, thread `t` taking the `t`-th contiguous block.
struct Threads(usize);

impl Executor for Threads {
    fn map<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F) -> Vec<T> {
        let per = n.div_ceil(self.0).max(1);
        let f = &f;
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..self.0)
                .map(|t| {
                    scope
                        .spawn(move || (t * per..((t + 1) * per).min(n)).map(f).collect::<Vec<_>>())
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap())
                .collect()
        })
    }
}

/// Smooth motion over the paper's ranges: world-to-body matrix at time `t` (s).
fn attitude(t: f64) -> Matrix3<f64> {
    let w = 2.0 * std::f64::consts::PI;
    let yaw = 30.0 * DEG * (w * 0.11 * t).sin() + 12.0 * DEG * (w * 0.37 * t + 1.0).sin();
    let pitch = 20.0 * DEG * (w * 0.13 * t + 0.5).sin() + 8.0 * DEG * (w * 0.41 * t).sin();
    let roll = 25.0 * DEG * (w * 0.07 * t + 2.0).sin() + 10.0 * DEG * (w * 0.29 * t + 0.3).sin();
    euler_to_matrix(yaw, pitch, roll)
}

/// Body rate: `[w x] = -dB/dt B^T` (central difference).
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

/// `seconds` of a noisy attitude and a gyro with a bias and a clock offset.
fn scenario(seconds: f64, att_hz: f64, gyro_hz: f64) -> (Vec<AttitudeSample>, Vec<GyroSample>) {
    let truth = GyroModel {
        time_offset_s: 0.0123,
        bias: Vector3::new(1e-5, -2e-5, 5e-6),
        ..GyroModel::IDEAL
    };
    let mut rng = StdRng::seed_from_u64(11);
    let n01 = Normal::new(0.0, 1.0).unwrap();
    let s = 5.0 / 3600.0 * DEG;
    let att = (0..(seconds * att_hz) as usize)
        .map(|j| {
            let t = j as f64 / att_hz;
            let e = Vector3::from_fn(|_, _| s * n01.sample(&mut rng));
            AttitudeSample {
                t_s: t,
                matrix: exp_so3(&(-e)) * attitude(t),
                covariance: Matrix3::identity() * (s * s),
            }
        })
        .collect();
    let h = 1.0 / gyro_hz;
    let sd = 0.05 * DEG / 60.0 / h.sqrt();
    let gyro = (0..((seconds + 0.4) * gyro_hz) as usize)
        .map(|k| {
            let tg = -0.2 + k as f64 * h;
            let tc = tg + truth.time_offset_s;
            let f = attitude(tc) * Vector3::new(0.0, 0.0, 9.80665);
            let n = Vector3::from_fn(|_, _| sd * n01.sample(&mut rng));
            GyroSample {
                t_s: tg,
                raw: truth.output_at(tg, &rate(tc), &f) + n,
                invalid: false,
            }
        })
        .collect();
    (att, gyro)
}

/// Every number of the fit, as bits.
fn bits(fit: &GyroFit) -> Vec<u64> {
    let mut v: Vec<u64> = fit
        .model
        .to_vector()
        .iter()
        .chain(fit.covariance.iter())
        .map(|x| x.to_bits())
        .collect();
    v.push(fit.model.bias_epoch_s.to_bits());
    v.extend([fit.chi2, fit.rate_noise_psd, fit.residual_rms_rad].map(f64::to_bits));
    v.push(fit.coarse_time_offset_s.unwrap_or(f64::NAN).to_bits());
    let lin = fit.linearity.unwrap();
    v.extend(lin.least_determined.map(f64::to_bits));
    v.extend(lin.time_offset.unwrap_or([f64::NAN; 2]).map(f64::to_bits));
    v.extend([fit.dof, fit.intervals, fit.intervals_skipped].map(|n| n as u64));
    v.push(fit.iterations.into());
    v
}

#[test]
fn the_fit_does_not_depend_on_the_executor() {
    // Over three chain chunks (16384 intervals each): the passes split.
    let (att, gyro) = scenario(200.0, 200.0, 400.0);
    let options = GyroFitOptions::default();
    let serial = calibrate_gyro_with(&att, &gyro, &options, &Serial).unwrap();
    assert!(serial.coarse_time_offset_s.is_some());
    assert!(serial.intervals > 2 * 16384, "{serial:?}");
    let want = bits(&serial);
    assert_eq!(want, bits(&calibrate_gyro(&att, &gyro, &options).unwrap()));
    for threads in [2, 3, 7] {
        let fit = calibrate_gyro_with(&att, &gyro, &options, &Threads(threads)).unwrap();
        assert_eq!(fit, serial, "{threads} threads");
        assert_eq!(bits(&fit), want, "{threads} threads");
    }
}

#[test]
fn a_recording_of_one_chunk_does_not_depend_on_the_executor() {
    // A single chain chunk, and a rate noise given: one job per pass.
    let (att, gyro) = scenario(30.0, 100.0, 400.0);
    let options = GyroFitOptions {
        rate_noise_psd: Some(1e-12),
        ..GyroFitOptions::default()
    };
    let serial = calibrate_gyro_with(&att, &gyro, &options, &Serial).unwrap();
    for threads in [2, 3, 7] {
        let fit = calibrate_gyro_with(&att, &gyro, &options, &Threads(threads)).unwrap();
        assert_eq!(bits(&fit), bits(&serial), "{threads} threads");
    }
}

/// An hour of a 1 kHz gyro against a 200 Hz attitude on two threads, timed (run on demand:
/// `cargo test -p gyrocal-core --release --test gyro_executor -- --ignored --nocapture`).
#[test]
#[ignore]
fn an_hour_on_two_threads() {
    let (att, gyro) = scenario(3600.0, 200.0, 1000.0);
    let t = std::time::Instant::now();
    let fit = calibrate_gyro_with(&att, &gyro, &GyroFitOptions::default(), &Threads(2)).unwrap();
    eprintln!(
        "an hour on two threads: {:.2} s, chi2 bits {:x}",
        t.elapsed().as_secs_f64(),
        fit.chi2.to_bits()
    );
}
