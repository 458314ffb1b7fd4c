//! Monte Carlo on the paper's rig: the optimal triangulation's errors have the covariance it
//! reports (within 10 %) and reach the Cramer-Rao bound (RMS per coordinate within 5 %), with
//! and without the screen-plane constraint, for isotropic and for correlated per-camera pixel
//! noise. The bound is computed here independently of the solver, from finite-difference
//! Jacobians of `Camera::project`.

#[path = "rig/mod.rs"]
mod rig;

use gyrocal_core::Camera;
use gyrocal_core::triangulation::{Observation, Plane, TriangulationOptions, triangulate_optimal};
use nalgebra::{Matrix2, Matrix3, Matrix3x2, SymmetricEigen, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

const TRIALS: usize = 20_000;

struct Case {
    name: &'static str,
    cameras: [Camera; 2],
    truth: Vector3<f64>,
    /// Pixel covariance of each camera (px^2).
    covariance: [Matrix2<f64>; 2],
    /// Isotropic noise given through `sigma_px` rather than per observation.
    isotropic: Option<f64>,
    plane: Option<Plane>,
    seed: u64,
}

/// Cramer-Rao bound of the spot for Gaussian pixel noise: the inverse Fisher information at the
/// truth, from central-difference Jacobians; on a screen plane x = const, restricted to (y, z).
fn cramer_rao(case: &Case) -> Matrix3<f64> {
    let mut fisher = Matrix3::zeros();
    for (cam, cov) in case.cameras.iter().zip(&case.covariance) {
        let h = 1e-3;
        let mut j = nalgebra::Matrix2x3::zeros();
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let col = (cam.project(&(case.truth + d)).unwrap()
                - cam.project(&(case.truth - d)).unwrap())
                / (2.0 * h);
            j.set_column(k, &col);
        }
        fisher += j.transpose() * cov.try_inverse().unwrap() * j;
    }
    match case.plane {
        None => fisher.try_inverse().unwrap(),
        Some(_) => {
            // The screens are planes x = const: in-plane coordinates y and z.
            let e = Matrix3x2::new(0.0, 0.0, 1.0, 0.0, 0.0, 1.0);
            e * (e.transpose() * fisher * e).try_inverse().unwrap() * e.transpose()
        }
    }
}

struct Outcome {
    rms_over_crb: Vec<f64>,
    cov_diag_ratio: Vec<f64>,
    whitened_eigen: (f64, f64),
    mean_chi2: f64,
}

fn run(case: &Case) -> Outcome {
    let mut rng = StdRng::seed_from_u64(case.seed);
    let options = TriangulationOptions {
        sigma_px: case.isotropic.unwrap_or(0.1),
        plane: case.plane,
        ..Default::default()
    };
    let chol: Vec<Matrix2<f64>> = case
        .covariance
        .iter()
        .map(|c| c.cholesky().unwrap().l())
        .collect();
    let ideal: Vec<Vector2<f64>> = case
        .cameras
        .iter()
        .map(|c| rig::pixel(c, &case.truth))
        .collect();
    let mut mse = Matrix3::<f64>::zeros();
    let mut reported = Matrix3::<f64>::zeros();
    let mut chi2 = 0.0;
    for _ in 0..TRIALS {
        let obs: [Observation; 2] = core::array::from_fn(|i| {
            let n = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
            let o = Observation::new(&case.cameras[i], ideal[i] + chol[i] * n);
            if case.isotropic.is_some() {
                o
            } else {
                o.with_covariance(case.covariance[i])
            }
        });
        let t = triangulate_optimal(&obs, &options).unwrap();
        let e = t.point - case.truth;
        mse += e * e.transpose();
        reported += t.covariance;
        chi2 += t.chi2;
    }
    let n = TRIALS as f64;
    mse /= n;
    reported /= n;
    let crb = cramer_rao(case);
    // Coordinates the estimate is free in (all three, or y and z on a screen).
    let coords: Vec<usize> = if case.plane.is_some() {
        vec![1, 2]
    } else {
        vec![0, 1, 2]
    };
    if case.plane.is_some() {
        assert!(
            mse[(0, 0)] < 1e-20 && reported[(0, 0)].abs() < 1e-20,
            "off the plane"
        );
    }
    let rms_over_crb = coords
        .iter()
        .map(|&k| (mse[(k, k)] / crb[(k, k)]).sqrt())
        .collect();
    let cov_diag_ratio = coords
        .iter()
        .map(|&k| mse[(k, k)] / reported[(k, k)])
        .collect();
    // Whitened: eigenvalues of R^-1/2 M R^-1/2 on the free coordinates (all 1 if M = R).
    let d = coords.len();
    let sub = |m: &Matrix3<f64>| nalgebra::DMatrix::from_fn(d, d, |i, j| m[(coords[i], coords[j])]);
    let r = sub(&reported).cholesky().unwrap();
    let li = r.l().try_inverse().unwrap();
    let w = &li * sub(&mse) * li.transpose();
    let eig = SymmetricEigen::new(w).eigenvalues;
    let whitened_eigen = (eig.min(), eig.max());
    Outcome {
        rms_over_crb,
        cov_diag_ratio,
        whitened_eigen,
        mean_chi2: chi2 / n,
    }
}

fn cov(sx: f64, sy: f64, rho: f64) -> Matrix2<f64> {
    Matrix2::new(sx * sx, rho * sx * sy, rho * sx * sy, sy * sy)
}

#[test]
fn optimal_errors_match_reported_covariance_and_reach_the_cramer_rao_bound() {
    let s2 = rig::cameras_for_screen2();
    let s1 = rig::cameras_for_screen1();
    let iso = |s: f64| [Matrix2::identity() * (s * s); 2];
    let cases = [
        Case {
            name: "free, screen 2 upper middle, 0.1 px",
            cameras: s2,
            truth: Vector3::new(rig::SCREEN_X, 1200.0, 4000.0),
            covariance: iso(0.1),
            isotropic: Some(0.1),
            plane: None,
            seed: 1,
        },
        Case {
            name: "plane, screen 2 upper middle, 0.1 px",
            cameras: s2,
            truth: Vector3::new(rig::SCREEN_X, 1200.0, 4000.0),
            covariance: iso(0.1),
            isotropic: Some(0.1),
            plane: Some(rig::screen2()),
            seed: 2,
        },
        Case {
            name: "free, screen 1 lower corner, 0.2 / 0.05 px correlated",
            cameras: s1,
            truth: Vector3::new(-rig::SCREEN_X, -3200.0, 600.0),
            covariance: [cov(0.2, 0.12, 0.4), cov(0.05, 0.08, -0.3)],
            isotropic: None,
            plane: None,
            seed: 3,
        },
        Case {
            name: "plane, screen 1 lower corner, 0.2 / 0.05 px correlated",
            cameras: s1,
            truth: Vector3::new(-rig::SCREEN_X, -3200.0, 600.0),
            covariance: [cov(0.2, 0.12, 0.4), cov(0.05, 0.08, -0.3)],
            isotropic: None,
            plane: Some(rig::screen1()),
            seed: 4,
        },
        Case {
            name: "plane, screen 2 top edge, 0.05 px",
            cameras: s2,
            truth: Vector3::new(rig::SCREEN_X, -2500.0, 5800.0),
            covariance: iso(0.05),
            isotropic: Some(0.05),
            plane: Some(rig::screen2()),
            seed: 5,
        },
    ];
    let mut failures = Vec::new();
    for case in &cases {
        let out = run(case);
        let dof = if case.plane.is_some() { 2.0 } else { 1.0 };
        eprintln!(
            "{}: RMS/CRB {:?}, MSE/reported {:?}, whitened eigenvalues {:.4}..{:.4}, mean chi2 \
             {:.4} (dof {dof})",
            case.name,
            out.rms_over_crb
                .iter()
                .map(|v| format!("{v:.4}"))
                .collect::<Vec<_>>(),
            out.cov_diag_ratio
                .iter()
                .map(|v| format!("{v:.4}"))
                .collect::<Vec<_>>(),
            out.whitened_eigen.0,
            out.whitened_eigen.1,
            out.mean_chi2,
        );
        let ok = out.rms_over_crb.iter().all(|r| (r - 1.0).abs() < 0.05)
            && out.cov_diag_ratio.iter().all(|r| (r - 1.0).abs() < 0.10)
            && (out.whitened_eigen.0 - 1.0).abs() < 0.10
            && (out.whitened_eigen.1 - 1.0).abs() < 0.10
            && (out.mean_chi2 / dof - 1.0).abs() < 0.05;
        if !ok {
            failures.push(case.name);
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}
