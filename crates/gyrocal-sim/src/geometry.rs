//! Where the world's light lands in a camera: Gaussian blobs in the world (laser spots flat on
//! a screen, lit markers), their ideal pixels and their image ellipses. The rendered simulation
//! and the spot-level one share them, so both see the same spots.

use crate::options::SimOptions;
use gyrocal_core::camera::Camera;
use gyrocal_core::spot::SimSpot;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// A Gaussian blob in the world: a laser spot (flat on a screen) or a lit marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centre (mm).
    pub centre_mm: Vector3<f64>,
    /// 3D covariance (mm^2); singular for a flat spot.
    pub covariance_mm2: Matrix3<f64>,
    /// Total signal in an image (electrons).
    pub electrons: f64,
}

/// A spot of standard deviation `sigma_mm` lying flat on a screen with axes `(h, v)`.
pub fn screen_blob(
    centre: Vector3<f64>,
    axes: (Vector3<f64>, Vector3<f64>),
    sigma_mm: f64,
    electrons: f64,
) -> Blob {
    let (h, v) = axes;
    Blob {
        centre_mm: centre,
        covariance_mm2: (h * h.transpose() + v * v.transpose()) * (sigma_mm * sigma_mm),
        electrons,
    }
}

/// A laser spot where a beam of round cross-section (standard deviation `sigma_mm` across the
/// beam) along `direction` meets a screen with axes `(h, v)`: the beam's footprint, an ellipse
/// stretched by `1 / cos(incidence)` along the beam's projection on the screen (round when the
/// beam meets the screen square on).
pub fn beam_blob(
    centre: Vector3<f64>,
    axes: (Vector3<f64>, Vector3<f64>),
    direction: Vector3<f64>,
    sigma_mm: f64,
    electrons: f64,
) -> Blob {
    let mut blob = screen_blob(centre, axes, sigma_mm, electrons);
    let (h, v) = axes;
    let n = h.cross(&v).normalize();
    let d = direction.normalize();
    let cos = d.dot(&n).abs();
    let along = d - n * d.dot(&n);
    if cos > 1e-6 && along.norm() > 1e-12 {
        let p = along.normalize();
        blob.covariance_mm2 +=
            p * p.transpose() * (sigma_mm * sigma_mm * (1.0 / (cos * cos) - 1.0));
    }
    blob
}

/// The blob of spot `s` (`[A1, A2, B1, B2]`) of a frame whose spots are `spots`, on a screen with
/// `axes`: the beam's footprint with `beam_footprint`, else a round spot.
pub(crate) fn spot_blob(
    options: &SimOptions,
    spots: &[Vector3<f64>; 4],
    s: usize,
    axes: (Vector3<f64>, Vector3<f64>),
) -> Blob {
    if options.beam_footprint {
        // A spot's beam runs from its spot on screen 1 to its spot on screen 2.
        let direction = spots[s | 1] - spots[s & !1];
        beam_blob(
            spots[s],
            axes,
            direction,
            options.spot_sigma_mm,
            options.spot_electrons,
        )
    } else {
        screen_blob(
            spots[s],
            axes,
            options.spot_sigma_mm,
            options.spot_electrons,
        )
    }
}

/// Whether a pixel lies on the image (within half a pixel of the outer pixel centres).
pub fn in_image(camera: &Camera, p: &Vector2<f64>) -> bool {
    let (w, h) = (
        f64::from(camera.sensor.width),
        f64::from(camera.sensor.height),
    );
    p.x >= -0.5 && p.y >= -0.5 && p.x <= w - 0.5 && p.y <= h - 0.5
}

/// The ideal pixel of a world point in a camera, if it is in front of the camera, within the
/// lens model's field and on the image.
pub fn ideal_pixel(camera: &Camera, world: &Vector3<f64>) -> Option<Vector2<f64>> {
    camera.project(world).ok().filter(|p| in_image(camera, p))
}

/// The image ellipse of a blob: its 3D covariance pushed through the projection's Jacobian.
pub fn image_spot(camera: &Camera, blob: &Blob) -> Option<SimSpot> {
    let pc = camera.world_to_camera(&blob.centre_mm);
    let j = camera.project_with_jacobian(&pc).ok()?;
    let jw = j.d_camera_point * camera.rotation;
    let s: Matrix2<f64> = jw * blob.covariance_mm2 * jw.transpose();
    let (sxx, sxy, syy) = (s[(0, 0)], 0.5 * (s[(0, 1)] + s[(1, 0)]), s[(1, 1)]);
    let mean = 0.5 * (sxx + syy);
    let half = (0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy).sqrt();
    let major = (mean + half).max(0.0).sqrt().clamp(0.05, 1e3);
    let minor = (mean - half).max(0.0).sqrt().clamp(0.05, 1e3);
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let spot = SimSpot {
        u: j.pixel.x,
        v: j.pixel.y,
        sigma_major: major,
        sigma_minor: minor,
        angle,
        electrons: blob.electrons,
    };
    // Cull spots whose light cannot reach the image.
    let reach = 8.0 * major + 1.0;
    let (w, h) = (
        f64::from(camera.sensor.width),
        f64::from(camera.sensor.height),
    );
    (spot.u > -reach && spot.v > -reach && spot.u < w + reach && spot.v < h + reach).then_some(spot)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_oblique_beam_draws_a_stretched_footprint() {
        let axes = (Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.0, 0.0, 1.0));
        let centre = Vector3::new(3500.0, 10.0, -20.0);
        // 60 deg from the normal (x), tilted in the screen towards (y + z) / sqrt 2.
        let inc = 60f64.to_radians();
        let p = Vector3::new(0.0, 1.0, 1.0).normalize();
        let d = Vector3::new(inc.cos(), 0.0, 0.0) + p * inc.sin();
        let b = beam_blob(centre, axes, -d * 7.0, 15.0, 1e5);
        let var = |u: Vector3<f64>| (u.transpose() * b.covariance_mm2 * u)[(0, 0)];
        let q = Vector3::new(0.0, 1.0, -1.0).normalize();
        assert!((var(p) - 4.0 * 225.0).abs() < 1e-9, "{}", var(p));
        assert!((var(q) - 225.0).abs() < 1e-9, "{}", var(q));
        assert!(var(Vector3::x()).abs() < 1e-9);
        assert_eq!(b.centre_mm, centre);
        // Square on: the round spot.
        let square = beam_blob(centre, axes, Vector3::x(), 15.0, 1e5);
        assert_eq!(square, screen_blob(centre, axes, 15.0, 1e5));
    }
}
