//! Synthetic cameras and targets shared by the integration tests.
#![allow(dead_code)]

use gyrocal_core::camera::Camera;
use nalgebra::{Matrix3, Vector3};
use rand::Rng;

pub use gyrocal_test_support::star_i;

/// Rotation world to camera looking from `eye` at `target`, camera y pointing down in the
/// image (towards -`up` as far as possible).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize(); // right
    let y = z.cross(&x); // down
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// Willson-like target: a 10 x 10 grid, 20 mm pitch, on the planes z = 0, 20, 40 mm, shifted
/// so the world origin is at `origin` in target coordinates.
pub fn grid_target(layers: &[f64], origin: &Vector3<f64>) -> Vec<[f64; 3]> {
    let mut pts = Vec::new();
    for &z in layers {
        for i in 0..10 {
            for j in 0..10 {
                let p = Vector3::new(10.0 + 20.0 * f64::from(i), 10.0 + 20.0 * f64::from(j), z)
                    - origin;
                pts.push([p.x, p.y, p.z]);
            }
        }
    }
    pts
}

/// A random camera viewing a target centred at `centre` so that it fills much of the image.
pub fn random_camera(rng: &mut impl Rng, centre: &Vector3<f64>, coplanar: bool) -> Camera {
    let sensor = star_i();
    // Close enough for clear perspective (Tz / f ~ 30): with a near-affine view the image
    // centre is so weakly determined that first-order covariances stop describing the errors.
    let dist = rng.random_range(700.0..1500.0);
    // Oblique views: a coplanar target seen face-on cannot separate f from Tz.
    let tilt: f64 = rng.random_range(if coplanar { 0.35..0.7 } else { 0.1..0.6 });
    let az: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let eye =
        centre + Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos()) * dist;
    let up = Vector3::new(rng.random_range(-1.0..1.0), 1.0, 0.0).normalize();
    let rotation = look_at(&eye, centre, &up);
    // f such that 200 mm span ~ 220 px (the target, turned any way, stays in the image).
    let f = dist * 220.0 * 0.023 / 200.0 * rng.random_range(0.9..1.1);
    Camera {
        sensor,
        f,
        // A coplanar target fixes the image centre only through the distortion (a plane gives a
        // homography, 8 numbers, for 9 intrinsic and pose parameters): give it a lens with some.
        kappa1: if coplanar {
            rng.random_range(-8e-4..-3e-4)
        } else {
            rng.random_range(-8e-4..2e-4)
        },
        cx: 288.0 + rng.random_range(-15.0..15.0),
        cy: 192.0 + rng.random_range(-15.0..15.0),
        sx: if coplanar {
            1.0
        } else {
            rng.random_range(0.99..1.01)
        },
        rotation,
        translation: -(rotation * eye),
    }
}

/// Projects the points; all must be inside the image.
pub fn project_all(cam: &Camera, world: &[[f64; 3]]) -> Vec<[f64; 2]> {
    world
        .iter()
        .map(|w| {
            let p = cam.project(&Vector3::from(*w)).expect("projectable");
            assert!(
                p.x > 0.0 && p.y > 0.0 && p.x < 575.0 && p.y < 383.0,
                "outside image: {p}"
            );
            [p.x, p.y]
        })
        .collect()
}
