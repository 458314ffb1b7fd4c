//! Noise-free round trips of the attitude module: random poses -> spots on the two screens
//! (x = +-3500 mm, the paper's screens 7 m apart) -> pose, for the optimal estimator over the
//! full range and for the paper's closed form where it is valid; and the batch functions.

use gyrocal_core::attitude::{
    AttitudeError, AttitudeOptions, BeamGeometry, Method, Pose, SpotFrame, estimate_pose,
    estimate_poses, estimate_poses_vec, euler_to_matrix, matrix_to_euler, screen_spots,
};
use gyrocal_core::rotation::log_so3;
use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::f64::consts::{FRAC_PI_2, PI};

const HALF: f64 = 3500.0;
const DEG: f64 = PI / 180.0;

fn wrap(a: f64) -> f64 {
    let a = a.rem_euclid(2.0 * PI);
    if a > PI { a - 2.0 * PI } else { a }
}

/// Spots of a pose, or `None` when a beam is within ~`min_lx` of parallel to the screens.
fn frame(b: &Matrix3<f64>, o: &Vector3<f64>, h: f64, min_lx: f64) -> Option<SpotFrame> {
    let g = BeamGeometry::paper();
    let d = g.body_directions();
    if d.iter().any(|d| (b.transpose() * d).x.abs() < min_lx) {
        return None;
    }
    Some(SpotFrame::isotropic(
        screen_spots(b, o, h, &g, HALF).unwrap(),
        0.1,
    ))
}

fn check_pose(
    pose: &Pose,
    b: &Matrix3<f64>,
    angles: (f64, f64, f64),
    o: &Vector3<f64>,
    h: f64,
) -> (f64, f64) {
    let err = log_so3(&(pose.attitude.matrix * b.transpose())).norm();
    assert!(err < 1e-10, "rotation error {err} at {angles:?}");
    let (y, p, r) = angles;
    let a = &pose.attitude;
    // Individual angles are well defined away from gimbal lock (sensitivity ~ 1 / cos pitch).
    let tol = 1e-12 / p.cos();
    assert!(
        wrap(a.yaw - y).abs() < tol && (a.pitch - p).abs() < 1e-10 && wrap(a.roll - r).abs() < tol,
        "{:?} vs {angles:?}",
        (a.yaw, a.pitch, a.roll)
    );
    let oe = (pose.position.origin - o).norm();
    let he = (pose.position.separation - h).abs();
    assert!(
        oe < 1e-10 && he < 1e-10,
        "origin error {oe} mm, separation error {he} mm"
    );
    (err, oe)
}

#[test]
fn optimal_round_trip_over_the_full_range() {
    let mut rng = StdRng::seed_from_u64(11);
    let (mut n, mut worst_rot, mut worst_pos) = (0, 0.0f64, 0.0f64);
    while n < 3000 {
        let angles = (
            rng.random_range(-PI..PI),
            rng.random_range(-FRAC_PI_2..FRAC_PI_2),
            rng.random_range(-PI..PI),
        );
        if angles.1.cos() < 1e-3 {
            continue;
        }
        let b = euler_to_matrix(angles.0, angles.1, angles.2);
        let o = Vector3::new(
            rng.random_range(-500.0..500.0),
            rng.random_range(-500.0..500.0),
            rng.random_range(1000.0..2000.0),
        );
        let h = rng.random_range(-200.0..200.0);
        // Beams within 0.1 of parallel to the screens would hit them tens of km away.
        let Some(f) = frame(&b, &o, h, 0.1) else {
            continue;
        };
        n += 1;
        for sep in [None, Some(h)] {
            let opts = AttitudeOptions {
                separation_mm: sep,
                ..Default::default()
            };
            let pose = estimate_pose(&f, &opts).unwrap();
            assert!(
                pose.attitude.iterations <= 5,
                "{} iterations",
                pose.attitude.iterations
            );
            let (e, oe) = check_pose(&pose, &b, angles, &o, h);
            worst_rot = worst_rot.max(e);
            worst_pos = worst_pos.max(oe);
        }
    }
    println!(
        "optimal, {n} poses: worst rotation error {worst_rot:.2e} rad, worst origin error {worst_pos:.2e} mm"
    );
}

#[test]
fn optimal_round_trip_near_gimbal_lock() {
    // Pitch at and next to +-90 deg: the matrix and the position are still exact; the Euler
    // angles follow the documented convention (roll = 0 exactly at lock).
    for pitch in [FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2 - 1e-7, -FRAC_PI_2 + 1e-9] {
        for yaw in [0.0, 0.7, -2.5] {
            // At pitch +-90 deg the body y axis is vertical; a roll keeps x_d across the screens.
            let b = euler_to_matrix(yaw, pitch, yaw + 0.2);
            let o = Vector3::new(10.0, 20.0, 1500.0);
            let Some(f) = frame(&b, &o, 50.0, 0.1) else {
                continue;
            };
            let pose = estimate_pose(&f, &AttitudeOptions::default()).unwrap();
            let err = log_so3(&(pose.attitude.matrix * b.transpose())).norm();
            assert!(err < 1e-10, "pitch {pitch}: rotation error {err}");
            assert!((pose.position.origin - o).norm() < 1e-10);
            let (y2, p2, r2) = matrix_to_euler(&pose.attitude.matrix);
            assert!((euler_to_matrix(y2, p2, r2) - pose.attitude.matrix).amax() < 1e-12);
            if pitch.abs() == FRAC_PI_2 {
                assert_eq!(pose.attitude.roll, 0.0);
                assert!(pose.attitude.euler_covariance.is_none());
                assert!(pose.attitude.rotation_covariance[(0, 0)].is_finite());
            }
        }
    }
}

#[test]
fn paper_round_trip_where_valid() {
    let mut rng = StdRng::seed_from_u64(12);
    let mut n = 0;
    while n < 3000 {
        // |yaw|, |roll| < 90 deg and away from the asin edge (|sin| < 0.985).
        let angles = (
            rng.random_range(-80.0..80.0) * DEG,
            rng.random_range(-80.0..80.0) * DEG,
            rng.random_range(-80.0..80.0) * DEG,
        );
        let b = euler_to_matrix(angles.0, angles.1, angles.2);
        let o = Vector3::new(
            rng.random_range(-500.0..500.0),
            rng.random_range(-500.0..500.0),
            1500.0,
        );
        let h = 100.0;
        let Some(f) = frame(&b, &o, h, 0.1) else {
            continue;
        };
        n += 1;
        let opts = AttitudeOptions {
            method: Method::Paper,
            ..Default::default()
        };
        let pose = estimate_pose(&f, &opts).unwrap();
        assert_eq!(pose.attitude.method, Method::Paper);
        check_pose(&pose, &b, angles, &o, h);
    }
}

#[test]
fn paper_closed_form_reports_its_domain() {
    // Yaw beyond 90 deg: the asin of eq. (6) returns the mirrored yaw (the paper's limitation),
    // while the optimal estimator is exact.
    let b = euler_to_matrix(120.0 * DEG, 10.0 * DEG, 5.0 * DEG);
    let f = frame(&b, &Vector3::new(0.0, 0.0, 1500.0), 100.0, 0.1).unwrap();
    let paper = estimate_pose(
        &f,
        &AttitudeOptions {
            method: Method::Paper,
            ..Default::default()
        },
    );
    let opt = estimate_pose(&f, &AttitudeOptions::default()).unwrap();
    assert!((opt.attitude.yaw - 120.0 * DEG).abs() < 1e-10);
    match paper {
        Ok(p) => assert!((p.attitude.yaw - 120.0 * DEG).abs() > 0.1),
        Err(e) => assert!(matches!(
            e,
            AttitudeError::PaperDomain { .. } | AttitudeError::InconsistentSpots { .. }
        )),
    }
}

#[test]
fn batch_functions_write_one_result_per_frame() {
    let mut rng = StdRng::seed_from_u64(13);
    let mut frames = Vec::new();
    let mut truth = Vec::new();
    while frames.len() < 64 {
        let angles = (
            rng.random_range(-0.8..0.8),
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.7..0.7),
        );
        let b = euler_to_matrix(angles.0, angles.1, angles.2);
        let o = Vector3::new(rng.random_range(-500.0..500.0), 0.0, 1500.0);
        frames.push(frame(&b, &o, 100.0, 0.1).unwrap());
        truth.push((b, angles, o));
    }
    frames[7].spots[3].x = f64::NAN;
    let opts = AttitudeOptions {
        separation_mm: Some(100.0),
        ..Default::default()
    };
    let mut out = vec![Err(AttitudeError::SingularInformation { what: "unset" }); frames.len()];
    let ok = estimate_poses(&frames, &opts, &mut out).unwrap();
    assert_eq!(ok, frames.len() - 1);
    let v = estimate_poses_vec(&frames, &opts).unwrap();
    assert_eq!(v, out);
    for (i, r) in out.iter().enumerate() {
        if i == 7 {
            assert_eq!(*r, Err(AttitudeError::NonFiniteSpot { spot: "B2" }));
        } else {
            let (b, angles, o) = truth[i];
            check_pose(r.as_ref().unwrap(), &b, angles, &o, 100.0);
        }
    }
}
