//! The paper's rig for the triangulation tests: screens at x = -3500 mm and x = +3500 mm (7 m
//! apart, 7 m wide in y, 6 m high in z from the floor at z = 0), two Tsai cameras beside each
//! screen looking across at the other. The other `triangulation_*` test files include this one
//! with `#[path]`; on its own it is an empty test target.
#![allow(dead_code)]

use gyrocal_core::{Camera, Sensor};
use nalgebra::{Matrix3, Vector2, Vector3};

/// x of screen 2 (screen 1 is at `-SCREEN_X`).
pub const SCREEN_X: f64 = 3500.0;
/// Half the screens' width (y from -3500 to 3500 mm).
pub const HALF_WIDTH: f64 = 3500.0;
/// Height of the screens (z from 0 to 6000 mm).
pub const HEIGHT: f64 = 6000.0;

/// A 1280 x 1024 sensor with 12 um square pixels, sampled one to one.
pub fn sensor() -> Sensor {
    Sensor {
        ncx: 1280.0,
        nfx: 1280.0,
        dx: 0.012,
        dy: 0.012,
        width: 1280,
        height: 1024,
    }
}

/// World-to-camera rotation of a camera at `centre` looking at `target`: camera z towards the
/// target, x to the right, y down in the image, world z up.
pub fn look_at(centre: &Vector3<f64>, target: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - centre).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// A Tsai camera at `centre` looking at `target`.
pub fn camera(
    centre: Vector3<f64>,
    target: Vector3<f64>,
    f: f64,
    kappa1: f64,
    (cx, cy): (f64, f64),
    sx: f64,
) -> Camera {
    let rotation = look_at(&centre, &target);
    let cam = Camera {
        sensor: sensor(),
        f,
        kappa1,
        cx,
        cy,
        sx,
        rotation,
        translation: -(rotation * centre),
    };
    cam.validate().unwrap();
    cam
}

/// Cameras 1 and 2: beside screen 1, looking across at screen 2 (they see spots A2, B2).
pub fn cameras_for_screen2() -> [Camera; 2] {
    [
        camera(
            Vector3::new(-3300.0, 2500.0, 800.0),
            Vector3::new(SCREEN_X, 480.0, 3000.0),
            12.0,
            -4e-4,
            (643.2, 509.1),
            1.0002,
        ),
        camera(
            Vector3::new(-3300.0, -2500.0, 500.0),
            Vector3::new(SCREEN_X, -490.0, 3000.0),
            12.0,
            -7e-4,
            (636.8, 514.6),
            0.9997,
        ),
    ]
}

/// Cameras 3 and 4: beside screen 2, looking across at screen 1 (they see spots A1, B1).
pub fn cameras_for_screen1() -> [Camera; 2] {
    [
        camera(
            Vector3::new(3300.0, -2500.0, 900.0),
            Vector3::new(-SCREEN_X, -480.0, 3000.0),
            12.0,
            -2e-4,
            (640.0, 512.0),
            1.0,
        ),
        camera(
            Vector3::new(3300.0, 2500.0, 700.0),
            Vector3::new(-SCREEN_X, 490.0, 3000.0),
            12.0,
            -1e-3,
            (645.5, 505.5),
            1.0001,
        ),
    ]
}

/// The plane of screen 2 (`x = +3500`), normal towards the cameras that watch it.
pub fn screen2() -> gyrocal_core::triangulation::Plane {
    gyrocal_core::triangulation::Plane::new(Vector3::new(SCREEN_X, 0.0, 0.0), -Vector3::x())
}

/// The plane of screen 1 (`x = -3500`).
pub fn screen1() -> gyrocal_core::triangulation::Plane {
    gyrocal_core::triangulation::Plane::new(Vector3::new(-SCREEN_X, 0.0, 0.0), Vector3::x())
}

/// Whether `p` projects into the image of `cam` at least `margin` pixels from the border.
pub fn visible(cam: &Camera, p: &Vector3<f64>, margin: f64) -> bool {
    match cam.project(p) {
        Ok(px) => {
            px.x >= margin
                && px.y >= margin
                && px.x <= f64::from(cam.sensor.width) - 1.0 - margin
                && px.y <= f64::from(cam.sensor.height) - 1.0 - margin
        }
        Err(_) => false,
    }
}

/// Spots on the screen at `x`, on an `ny` x `nz` grid spanning the given fraction of it.
pub fn screen_grid(x: f64, ny: usize, nz: usize, fraction: f64) -> Vec<Vector3<f64>> {
    let mut out = Vec::with_capacity(ny * nz);
    for i in 0..ny {
        for j in 0..nz {
            let s = i as f64 / (ny - 1) as f64 * 2.0 - 1.0;
            let t = j as f64 / (nz - 1) as f64 * 2.0 - 1.0;
            out.push(Vector3::new(
                x,
                s * HALF_WIDTH * fraction,
                0.5 * HEIGHT + t * 0.5 * HEIGHT * fraction,
            ));
        }
    }
    out
}

/// The pixel of `p` in `cam`.
pub fn pixel(cam: &Camera, p: &Vector3<f64>) -> Vector2<f64> {
    cam.project(p).unwrap()
}
