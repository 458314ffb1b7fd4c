//! Synthetic checks of Tsai calibration: exact recovery without noise, and agreement of the
//! errors with the reported covariance under noise (Monte Carlo).

mod common;

use common::{grid_target, project_all, random_camera};
use gyrocal_core::calibration::{
    CalibrationOptions, N_PARAMS, TsaiCalibration, calibrate_tsai, camera_offset,
};
use gyrocal_core::camera::Camera;
use gyrocal_core::rotation::log_so3;
use nalgebra::{SVector, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

fn error_vector(est: &Camera, truth: &Camera) -> SVector<f64, N_PARAMS> {
    SVector::from_column_slice(&camera_offset(truth, est))
}

/// Normalised squared error over the free parameters.
fn nse(cal: &TsaiCalibration, truth: &Camera) -> f64 {
    let e = error_vector(&cal.camera, truth);
    let idx: Vec<usize> = (0..N_PARAMS)
        .filter(|&i| cal.free.contains_index(i))
        .collect();
    let n = idx.len();
    let mut c = nalgebra::DMatrix::zeros(n, n);
    let mut v = nalgebra::DVector::zeros(n);
    for (a, &i) in idx.iter().enumerate() {
        v[a] = e[i];
        for (b, &j) in idx.iter().enumerate() {
            c[(a, b)] = cal.covariance[(i, j)];
        }
    }
    let ci = c.try_inverse().expect("covariance invertible");
    (v.transpose() * ci * v)[(0, 0)]
}

#[test]
fn noise_free_data_recovers_the_truth() {
    let mut rng = StdRng::seed_from_u64(7);
    for coplanar in [false, true] {
        for trial in 0..40 {
            let origin = Vector3::new(rnd(&mut rng, 0.0, 200.0), rnd(&mut rng, 0.0, 200.0), 0.0);
            let layers: &[f64] = if coplanar { &[0.0] } else { &[0.0, 20.0, 40.0] };
            let world = grid_target(layers, &origin);
            let truth = random_camera(
                &mut rng,
                &(Vector3::new(100.0, 100.0, 20.0) - origin),
                coplanar,
            );
            let image = project_all(&truth, &world);
            let cal = calibrate_tsai(
                &world,
                &image,
                &truth.sensor,
                &CalibrationOptions::default(),
            )
            .unwrap_or_else(|e| panic!("trial {trial} coplanar={coplanar}: {e}"));
            let c = &cal.camera;
            let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
            let angle = log_so3(&(c.rotation * truth.rotation.transpose())).norm();
            assert!(angle < 1e-9, "trial {trial}: rotation off by {angle} rad");
            assert!((c.translation - truth.translation).norm() / truth.translation.norm() < 1e-9);
            for (name, a, b) in [
                ("f", c.f, truth.f),
                ("kappa1", c.kappa1, truth.kappa1),
                ("cx", c.cx, truth.cx),
                ("cy", c.cy, truth.cy),
                ("sx", c.sx, truth.sx),
            ] {
                assert!(
                    rel(a, b) < 1e-9,
                    "trial {trial} coplanar={coplanar}: {name} {a} vs {b}"
                );
            }
            assert!(cal.stats.rms_px < 1e-9);
        }
    }
}

fn rnd(rng: &mut StdRng, lo: f64, hi: f64) -> f64 {
    use rand::Rng;
    rng.random_range(lo..hi)
}

/// Mean normalised squared error must be within 20 % of the number of free parameters.
fn monte_carlo(coplanar: bool, sigma_px: f64, trials: usize, seed: u64) -> (f64, usize) {
    let mut rng = StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma_px).unwrap();
    let (mut total, mut free) = (0.0, 0);
    for _ in 0..trials {
        let origin = Vector3::new(rnd(&mut rng, 0.0, 200.0), rnd(&mut rng, 0.0, 200.0), 0.0);
        let layers: &[f64] = if coplanar { &[0.0] } else { &[0.0, 20.0, 40.0] };
        let world = grid_target(layers, &origin);
        let truth = random_camera(
            &mut rng,
            &(Vector3::new(100.0, 100.0, 20.0) - origin),
            coplanar,
        );
        let image: Vec<[f64; 2]> = project_all(&truth, &world)
            .into_iter()
            .map(|p| [p[0] + noise.sample(&mut rng), p[1] + noise.sample(&mut rng)])
            .collect();
        let cal = match calibrate_tsai(
            &world,
            &image,
            &truth.sensor,
            &CalibrationOptions::default(),
        ) {
            Ok(c) => c,
            Err(e) => {
                let clean = project_all(&truth, &world);
                let ok = calibrate_tsai(
                    &world,
                    &clean,
                    &truth.sensor,
                    &CalibrationOptions::default(),
                );
                panic!(
                    "{e}: truth {truth:?}\nclean: {:?}",
                    ok.map(|c| c.initial_camera)
                );
            }
        };
        let e = nse(&cal, &truth);
        total += e;
        free = cal.free.count();
        assert!(
            (cal.sigma_px / sigma_px - 1.0).abs() < 0.2,
            "sigma {} vs {sigma_px}",
            cal.sigma_px
        );
    }
    (total / trials as f64, free)
}

#[test]
fn errors_agree_with_reported_covariance() {
    for (coplanar, sigma, seed) in [
        (false, 0.02, 1),
        (false, 0.1, 2),
        (false, 0.3, 3),
        (true, 0.02, 4),
        (true, 0.1, 5),
    ] {
        let (mean_nse, free) = monte_carlo(coplanar, sigma, 300, seed);
        eprintln!(
            "coplanar={coplanar} sigma={sigma}: mean NSE {mean_nse:.3} for {free} free parameters"
        );
        assert!(
            (mean_nse / free as f64 - 1.0).abs() < 0.2,
            "coplanar={coplanar} sigma={sigma}: mean NSE {mean_nse} vs {free}"
        );
    }
}
