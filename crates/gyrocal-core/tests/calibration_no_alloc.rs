//! Proves that Tsai calibration makes no heap allocation: a counting global allocator records
//! every allocation made on this thread while the solver runs.
//!
//! One test per file, so no other test's allocations can interleave.

mod common;

use common::{grid_target, look_at, project_all, star_i};
use gyrocal_core::calibration::{CalibrationOptions, RobustLoss, calibrate_tsai, residuals};
use gyrocal_core::camera::Camera;
use nalgebra::Vector3;

mod counting_alloc;

use counting_alloc::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn calibration_makes_no_heap_allocation() {
    let world = grid_target(&[0.0, 20.0, 40.0], &Vector3::new(50.0, 30.0, 0.0));
    let eye = Vector3::new(300.0, 250.0, 1200.0);
    let rotation = look_at(
        &eye,
        &Vector3::new(50.0, 70.0, 20.0),
        &Vector3::new(0.0, 1.0, 0.0),
    );
    let cam = Camera {
        sensor: star_i(),
        f: 30.0,
        kappa1: -3e-4,
        cx: 290.0,
        cy: 195.0,
        sx: 1.002,
        rotation,
        translation: -(rotation * eye),
    };
    let mut image = project_all(&cam, &world);
    for (k, p) in image.iter_mut().enumerate() {
        p[0] += 0.05 * (((k * 31) % 7) as f64 - 3.0);
        p[1] -= 0.05 * (((k * 17) % 5) as f64 - 2.0);
    }
    image[10][0] += 30.0;
    let planar = grid_target(&[0.0], &Vector3::zeros());
    let planar_cam = Camera { sx: 1.0, ..cam }; // the coplanar variant holds sx = 1
    let planar_image = project_all(&planar_cam, &planar);
    let mut out = vec![[0.0; 2]; world.len()];
    let robust = CalibrationOptions {
        robust: Some(RobustLoss::Huber { scale_px: 0.5 }),
        ..Default::default()
    };

    let before = allocations();
    let cal = calibrate_tsai(&world, &image, &cam.sensor, &CalibrationOptions::default()).unwrap();
    let cal_robust = calibrate_tsai(&world, &image, &cam.sensor, &robust).unwrap();
    let cal_planar = calibrate_tsai(
        &planar,
        &planar_image,
        &cam.sensor,
        &CalibrationOptions::default(),
    )
    .unwrap();
    let std = cal.std();
    residuals(&cal.camera, &world, &image, &mut out);
    let after = allocations();

    assert_eq!(
        after - before,
        0,
        "calibration allocated {} times",
        after - before
    );
    assert!(std.f > 0.0);
    assert_eq!(cal_robust.n_rejected, 1);
    assert!(cal_planar.stats.rms_px < 1e-6, "{:?}", cal_planar.stats);
    // The counter works: a Vec allocates.
    let v: Vec<u8> = Vec::with_capacity(std::hint::black_box(3));
    assert!(allocations() > after && v.capacity() >= 3);
}
