//! Every kind of bad calibration input gets a typed error with an actionable message.

mod common;

use common::{grid_target, look_at, project_all, star_i};
use gyrocal_core::calibration::{CalibrationError, CalibrationOptions, Variant, calibrate_tsai};
use gyrocal_core::camera::{Camera, CameraError, Sensor};
use nalgebra::Vector3;

fn camera_at(eye: Vector3<f64>, target: Vector3<f64>) -> Camera {
    let rotation = look_at(&eye, &target, &Vector3::new(0.0, 1.0, 0.0));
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

fn good_data() -> (Vec<[f64; 3]>, Vec<[f64; 2]>, Camera) {
    let world = grid_target(&[0.0, 20.0, 40.0], &Vector3::new(50.0, 30.0, 0.0));
    let cam = camera_at(
        Vector3::new(300.0, 250.0, 1200.0),
        Vector3::new(50.0, 70.0, 20.0),
    );
    let image = project_all(&cam, &world);
    (world, image, cam)
}

fn opts() -> CalibrationOptions {
    CalibrationOptions::default()
}

#[test]
fn good_data_calibrates() {
    let (w, i, cam) = good_data();
    let cal = calibrate_tsai(&w, &i, &star_i(), &opts()).unwrap();
    assert!((cal.camera.f - cam.f).abs() < 1e-8);
}

#[test]
fn too_few_points() {
    let (w, i, _) = good_data();
    let err = calibrate_tsai(
        &w[..6],
        &i[..6],
        &star_i(),
        &CalibrationOptions {
            variant: Some(Variant::NonCoplanar),
            ..opts()
        },
    );
    // Six points of this target happen to be collinear (one grid row); take a spread subset.
    let idx = [0usize, 11, 22, 105, 150, 219];
    let ws: Vec<_> = idx.iter().map(|&k| w[k]).collect();
    let is: Vec<_> = idx.iter().map(|&k| i[k]).collect();
    let err2 = calibrate_tsai(&ws, &is, &star_i(), &opts()).unwrap_err();
    assert!(
        matches!(
            err2,
            CalibrationError::TooFewPoints {
                got: 6,
                need: 7,
                ..
            }
        ),
        "{err2}"
    );
    assert!(err2.to_string().contains("at least 7"));
    assert!(err.is_err());
    let err3 = calibrate_tsai(&w[..2], &i[..2], &star_i(), &opts()).unwrap_err();
    assert!(
        matches!(err3, CalibrationError::TooFewPoints { .. }),
        "{err3}"
    );
    let err4 = calibrate_tsai(&[], &[], &star_i(), &opts()).unwrap_err();
    assert!(
        matches!(err4, CalibrationError::TooFewPoints { got: 0, .. }),
        "{err4}"
    );
}

#[test]
fn coplanar_data_to_noncoplanar_solver() {
    let world = grid_target(&[0.0], &Vector3::zeros());
    let cam = camera_at(
        Vector3::new(400.0, 300.0, 1000.0),
        Vector3::new(100.0, 100.0, 0.0),
    );
    let image = project_all(&cam, &world);
    let err = calibrate_tsai(
        &world,
        &image,
        &star_i(),
        &CalibrationOptions {
            variant: Some(Variant::NonCoplanar),
            ..opts()
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, CalibrationError::CoplanarPoints { .. }),
        "{err}"
    );
    // ...which the default choice handles.
    let cal = calibrate_tsai(&world, &image, &star_i(), &opts()).unwrap();
    assert_eq!(cal.variant, Variant::Coplanar);
}

#[test]
fn collinear_points() {
    let world: Vec<[f64; 3]> = (0..30)
        .map(|k| [f64::from(k) * 10.0, f64::from(k) * 5.0, f64::from(k) * 2.0])
        .collect();
    let cam = camera_at(
        Vector3::new(400.0, 300.0, 1000.0),
        Vector3::new(150.0, 75.0, 30.0),
    );
    let image = project_all(&cam, &world);
    let err = calibrate_tsai(&world, &image, &star_i(), &opts()).unwrap_err();
    assert!(
        matches!(err, CalibrationError::CollinearPoints { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("collinear"));
}

#[test]
fn degenerate_world_origin() {
    // Put the world origin exactly in the camera's horizontal plane (Ty = 0), with the image
    // centre where the linear stage assumes it.
    let (w, _, mut cam) = good_data();
    cam.translation.y = 0.0;
    (cam.cx, cam.cy) = star_i().nominal_centre();
    let image = project_all(&cam, &w);
    let err = calibrate_tsai(
        &w,
        &image,
        &star_i(),
        &CalibrationOptions {
            recentre_origin: false,
            ..opts()
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, CalibrationError::DegenerateOrigin { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("move the world origin"));
    // With recentring (the default) the same data calibrate exactly.
    let cal = calibrate_tsai(&w, &image, &star_i(), &opts()).unwrap();
    assert!((cal.camera.f - cam.f).abs() < 1e-8 && cal.camera.translation.y.abs() < 1e-8);
}

#[test]
fn left_handed_world_frame() {
    // Mirror the world (z -> -z) but keep the images: no right-handed camera explains them.
    let (w, i, _) = good_data();
    let mirrored: Vec<[f64; 3]> = w.iter().map(|p| [p[0], p[1], -p[2]]).collect();
    let err = calibrate_tsai(&mirrored, &i, &star_i(), &opts()).unwrap_err();
    assert!(
        matches!(
            err,
            CalibrationError::NegativeFocalLength { .. }
                | CalibrationError::PointBehindCamera { .. }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("left-handed"), "{err}");
}

#[test]
fn points_behind_the_camera() {
    // A camera looking away from the target: the image points belong to points behind it.
    let (w, i, _) = good_data();
    let behind: Vec<[f64; 3]> = w.iter().map(|p| [-p[0], -p[1], -p[2] - 2400.0]).collect();
    let err = calibrate_tsai(&behind, &i, &star_i(), &opts()).unwrap_err();
    assert!(
        matches!(
            err,
            CalibrationError::NegativeFocalLength { .. }
                | CalibrationError::PointBehindCamera { .. }
        ),
        "{err}"
    );
}

#[test]
fn non_finite_values() {
    let (w, i, _) = good_data();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut w2 = w.clone();
        w2[17][1] = bad;
        let err = calibrate_tsai(&w2, &i, &star_i(), &opts()).unwrap_err();
        assert_eq!(
            err,
            CalibrationError::NonFinite {
                what: "world",
                index: 17
            }
        );
        let mut i2 = i.clone();
        i2[42][0] = bad;
        let err = calibrate_tsai(&w, &i2, &star_i(), &opts()).unwrap_err();
        assert_eq!(
            err,
            CalibrationError::NonFinite {
                what: "image",
                index: 42
            }
        );
        assert!(err.to_string().contains("image point 42"));
    }
    let sensor = Sensor {
        dx: f64::NAN,
        ..star_i()
    };
    let err = calibrate_tsai(&w, &i, &sensor, &opts()).unwrap_err();
    assert!(
        matches!(
            err,
            CalibrationError::Camera(CameraError::InvalidSensor { field: "dx", .. })
        ),
        "{err}"
    );
}

#[test]
fn non_convergence() {
    let (w, i, _) = good_data();
    let err = calibrate_tsai(
        &w,
        &i,
        &star_i(),
        &CalibrationOptions {
            max_iterations: 1,
            ..opts()
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, CalibrationError::NotConverged { iterations: 1, .. }),
        "{err}"
    );
    let err = calibrate_tsai(
        &w,
        &i,
        &star_i(),
        &CalibrationOptions {
            max_iterations: 0,
            ..opts()
        },
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            CalibrationError::InvalidOption {
                name: "max_iterations",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn mismatched_lengths() {
    let (w, i, _) = good_data();
    let err = calibrate_tsai(&w, &i[..10], &star_i(), &opts()).unwrap_err();
    assert_eq!(
        err,
        CalibrationError::LengthMismatch {
            world: 300,
            image: 10
        }
    );
}

#[test]
fn robust_loss_rejects_outliers_and_reports_them() {
    use gyrocal_core::calibration::RobustLoss;
    let (w, mut i, cam) = good_data();
    let noise = |k: usize| ((k * 7919) % 1000) as f64 / 1000.0 - 0.5;
    for (k, p) in i.iter_mut().enumerate() {
        p[0] += 0.1 * noise(k);
        p[1] += 0.1 * noise(k + 500);
    }
    let outliers = [3usize, 77, 150, 299];
    for &k in &outliers {
        i[k][0] += 25.0;
        i[k][1] -= 12.0;
    }
    let plain = calibrate_tsai(&w, &i, &star_i(), &opts()).unwrap();
    let robust = calibrate_tsai(
        &w,
        &i,
        &star_i(),
        &CalibrationOptions {
            robust: Some(RobustLoss::Cauchy { scale_px: 0.3 }),
            ..opts()
        },
    )
    .unwrap();
    assert_eq!(robust.rejected_indices(&w, &i), outliers.to_vec());
    assert_eq!(robust.n_rejected, 4);
    assert_eq!(robust.stats.n, 296);
    assert!((robust.camera.f - cam.f).abs() < (plain.camera.f - cam.f).abs());
    assert!(robust.stats.rms_px < 0.1);
    let huber = calibrate_tsai(
        &w,
        &i,
        &star_i(),
        &CalibrationOptions {
            robust: Some(RobustLoss::Huber { scale_px: 0.2 }),
            ..opts()
        },
    )
    .unwrap();
    assert_eq!(huber.rejected_indices(&w, &i), outliers.to_vec());
}
