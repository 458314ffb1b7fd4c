//! The gyro fit gives the same bits whoever runs its jobs: on the calling thread ([`Serial`],
//! and `calibrate_gyro`), or on 2, 3 and 7 threads each taking a contiguous block of the jobs.

use gyrocal_core::gyro::{
    AttitudeSample, GyroError, GyroFit, GyroFitOptions, GyroModel, GyroSample, calibrate_gyro,
    calibrate_gyro_with,
};
use gyrocal_core::parallel::{Executor, Serial};
use gyrocal_test_support::gyro::periodic_motion_options;
use nalgebra::Vector3;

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

/// `seconds` of a noisy attitude (5") and a gyro with a bias and a clock offset.
fn scenario(seconds: f64, att_hz: f64, gyro_hz: f64) -> (Vec<AttitudeSample>, Vec<GyroSample>) {
    let truth = GyroModel {
        time_offset_s: 0.0123,
        bias: Vector3::new(1e-5, -2e-5, 5e-6),
        ..GyroModel::IDEAL
    };
    let s = gyrocal_test_support::gyro::scenario(
        &truth,
        seconds,
        5.0 / 3600.0 * DEG,
        0.05 * DEG / 60.0,
        11,
        att_hz,
        gyro_hz,
    );
    (s.att, s.gyro)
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
    // The scenario's motion repeats every 100 s: the clock offset is searched near 0.
    let options = periodic_motion_options();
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

/// Runs the jobs serially and asks the work to stop from its `after`-th poll on.
struct StopAfter {
    polls: std::sync::atomic::AtomicUsize,
    after: usize,
}

impl Executor for StopAfter {
    fn map<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F) -> Vec<T> {
        (0..n).map(f).collect()
    }

    fn stop_requested(&self) -> bool {
        let n = self
            .polls
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        n >= self.after
    }
}

#[test]
fn a_stop_request_ends_the_fit_with_its_error_at_any_moment() {
    let (att, gyro) = scenario(30.0, 100.0, 400.0);
    let options = GyroFitOptions::default();
    // A stop at any of 60 polls spread over the fit (the start, the iterations, the rate
    // noise's search, the last passes): the fit ends with Stopped, never with a result built on
    // a pass cut short, and never runs on (the rate noise's search, fed cut passes, once
    // searched forever).
    let full = StopAfter {
        polls: 0.into(),
        after: usize::MAX,
    };
    calibrate_gyro_with(&att, &gyro, &options, &full).unwrap();
    let polls = full.polls.into_inner();
    assert!(polls > 20, "{polls} polls");
    for after in (0..polls).step_by((polls / 60).max(1)).chain([polls - 1]) {
        let e = StopAfter {
            polls: 0.into(),
            after,
        };
        match calibrate_gyro_with(&att, &gyro, &options, &e) {
            Err(GyroError::Stopped) => {}
            other => panic!("stop after {after} of {polls} polls: {other:?}"),
        }
    }
}
