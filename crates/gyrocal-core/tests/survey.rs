//! A calibration's sensitivity to its world points (the survey): checked against recalibrating
//! with a moved point, and the split of the residuals into pixel noise and survey checked by a
//! Monte Carlo that redraws both.

mod common;

use common::{grid_target, look_at, project_all, star_i};
use gyrocal_core::calibration::{
    CalibrationOptions, N_PARAMS, calibrate_tsai, camera_offset, perturbed_camera,
};
use gyrocal_core::camera::Camera;
use gyrocal_core::survey::{PointSurvey, survey_sensitivity};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use std::ops::AddAssign;

fn camera() -> Camera {
    let eye = Vector3::new(300.0, 250.0, 1200.0);
    let rotation = look_at(&eye, &Vector3::new(50.0, 70.0, 20.0), &Vector3::y());
    Camera {
        sensor: star_i(),
        f: 30.0,
        kappa1: -3e-4,
        cx: 290.0,
        cy: 195.0,
        sx: 1.002,
        rotation,
        translation: -(rotation * eye),
    }
}

/// `b - a` in the solver's 11 coordinates (rotation as the left rotation vector).
fn difference(a: &Camera, b: &Camera) -> SVector<f64, N_PARAMS> {
    SVector::from_column_slice(&camera_offset(a, b))
}

#[test]
fn the_sensitivity_is_what_recalibrating_with_a_moved_point_gives() {
    let world = grid_target(&[0.0, 20.0, 40.0], &Vector3::new(50.0, 30.0, 0.0));
    let truth = camera();
    let image = project_all(&truth, &world);
    let options = CalibrationOptions::default();
    let cal = calibrate_tsai(&world, &image, &star_i(), &options).unwrap();
    let mut sens = vec![PointSurvey::NONE; world.len()];
    survey_sensitivity(&cal, &world, &image, &mut sens).unwrap();
    for (point, axis) in [(0usize, 0usize), (57, 1), (140, 2)] {
        let h = 0.05;
        let mut moved = world.clone();
        moved[point][axis] += h;
        let cp = calibrate_tsai(&moved, &image, &star_i(), &options).unwrap();
        moved[point][axis] -= 2.0 * h;
        let cm = calibrate_tsai(&moved, &image, &star_i(), &options).unwrap();
        let fd = difference(&cm.camera, &cp.camera) / (2.0 * h);
        let analytic: SVector<f64, N_PARAMS> = sens[point].sensitivity.column(axis).into();
        let scale = analytic.norm().max(1e-12);
        assert!(
            (fd - analytic).norm() < 1e-3 * scale,
            "point {point} axis {axis}: finite difference {fd:?}, analytic {analytic:?}"
        );
    }
    // The perturbation's coordinates are the covariance's: moving by d and differencing gives d.
    let d = [
        1e-5, -2e-5, 3e-5, 0.1, -0.2, 0.3, 1e-3, 1e-6, 0.5, -0.5, 1e-4,
    ];
    let back = difference(&cal.camera, &perturbed_camera(&cal.camera, &d));
    for k in 0..N_PARAMS {
        assert!((back[k] - d[k]).abs() < 1e-9 * d[k].abs().max(1e-6), "{k}");
    }
}

/// A second camera of the same points, from the other side.
fn second_camera() -> Camera {
    let eye = Vector3::new(-250.0, -150.0, 1100.0);
    let rotation = look_at(&eye, &Vector3::new(60.0, 60.0, 20.0), &Vector3::y());
    Camera {
        f: 28.0,
        cx: 300.0,
        cy: 200.0,
        rotation,
        translation: -(rotation * eye),
        ..camera()
    }
}

/// Two cameras calibrated from the same surveyed points, pixel noise and survey redrawn in
/// every run: the joint covariance (each camera's pixel part, the survey's with the
/// cross-covariance of the shared points) describes the 22 errors and their correlation
/// across the cameras.
#[test]
fn pixel_noise_and_survey_split_the_calibration_error() {
    let truths = [camera(), second_camera()];
    let world = grid_target(&[0.0, 40.0], &Vector3::new(50.0, 30.0, 0.0));
    let clean: Vec<Vec<[f64; 2]>> = truths.iter().map(|c| project_all(c, &world)).collect();
    let (sigma_px, sigma_mm) = (0.05, 0.05);
    let cov = vec![Matrix3::identity() * sigma_mm * sigma_mm; world.len()];
    let mut rng = StdRng::seed_from_u64(17);
    let runs = 200;
    let (mut nse, mut sigma_sum) = (0.0, 0.0);
    type Joint = SMatrix<f64, 22, 22>;
    let (mut empirical, mut predicted) = (Joint::zeros(), Joint::zeros());
    for _ in 0..runs {
        let surveyed: Vec<[f64; 3]> = world
            .iter()
            .map(|w| {
                let mut n = || sigma_mm * Distribution::<f64>::sample(&StandardNormal, &mut rng);
                [w[0] + n(), w[1] + n(), w[2] + n()]
            })
            .collect();
        let mut e = SVector::<f64, 22>::zeros();
        let mut joint = Joint::zeros();
        let mut sens: Vec<Vec<PointSurvey>> = Vec::new();
        for (c, truth) in truths.iter().enumerate() {
            let image: Vec<[f64; 2]> = clean[c]
                .iter()
                .map(|p| {
                    let mut n =
                        || sigma_px * Distribution::<f64>::sample(&StandardNormal, &mut rng);
                    [p[0] + n(), p[1] + n()]
                })
                .collect();
            let cal = calibrate_tsai(&surveyed, &image, &star_i(), &CalibrationOptions::default())
                .unwrap();
            let mut points = vec![PointSurvey::NONE; world.len()];
            let share = survey_sensitivity(&cal, &surveyed, &image, &mut points)
                .unwrap()
                .share(&points, &cov);
            sigma_sum += share.sigma_px;
            e.fixed_rows_mut::<11>(11 * c)
                .copy_from(&difference(truth, &cal.camera));
            joint
                .fixed_view_mut::<11, 11>(11 * c, 11 * c)
                .copy_from(&share.pixel_covariance);
            sens.push(points);
        }
        for a in 0..2 {
            for b in 0..2 {
                let mut block = SMatrix::<f64, 11, 11>::zeros();
                for i in 0..world.len() {
                    block += sens[a][i].sensitivity * cov[i] * sens[b][i].sensitivity.transpose();
                }
                joint
                    .fixed_view_mut::<11, 11>(11 * a, 11 * b)
                    .add_assign(&block);
            }
        }
        nse += (e.transpose() * joint.try_inverse().unwrap() * e)[0];
        empirical += e * e.transpose();
        predicted += joint;
    }
    let (nse, sigma) = (nse / runs as f64, sigma_sum / (2 * runs) as f64);
    // The cross-covariance the shared points give: the most correlated pair of parameters
    // across the two cameras, predicted against the runs' correlation.
    let corr = |m: &Joint, i: usize, j: usize| m[(i, j)] / (m[(i, i)] * m[(j, j)]).sqrt();
    let (i, j) = (0..11)
        .flat_map(|i| (11..22).map(move |j| (i, j)))
        .max_by(|a, b| {
            corr(&predicted, a.0, a.1)
                .abs()
                .total_cmp(&corr(&predicted, b.0, b.1).abs())
        })
        .unwrap();
    let (rho, rho_runs) = (corr(&predicted, i, j), corr(&empirical, i, j));
    assert!(rho.abs() > 0.3, "the cameras are barely correlated ({rho})");
    assert!(
        (rho_runs - rho).abs() < 4.0 * (1.0 - rho * rho) / (runs as f64).sqrt(),
        "correlation of parameters {i} and {j}: predicted {rho}, over the runs {rho_runs}"
    );
    // 22 expected; 200 runs put the mean within about 7 % of it.
    assert!(
        (nse / 22.0 - 1.0).abs() < 0.15,
        "NSE with the shared survey {nse}"
    );
    // The pixel noise is recovered with the survey's share taken out.
    assert!((sigma / sigma_px - 1.0).abs() < 0.1, "pixel noise {sigma}");
}
