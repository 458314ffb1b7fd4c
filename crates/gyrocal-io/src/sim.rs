//! Simulated data with known truth, for the demo and for tests.

use gyrocal_core::camera::{Camera, Sensor};
use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// Rotation world to camera for a camera at `eye` looking at `target`: camera z towards the
/// target, x to the right, y down in the image (as close to `-up` as the view allows).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// A simulated camera calibration: surveyed target points, their noisy images and the truth.
#[derive(Debug, Clone)]
pub struct SimulatedCalibration {
    /// The camera that made the images.
    pub truth: Camera,
    /// Target points (mm), with survey noise already applied (the calibration sees these).
    pub world: Vec<[f64; 3]>,
    /// Observed pixels (with image noise).
    pub image: Vec<[f64; 2]>,
    /// Standard deviation of the image noise per coordinate (px).
    pub noise_px: f64,
}

/// A high-speed camera of the kind the rig uses: 1280 x 1024 pixels of 12 um.
pub fn high_speed_sensor() -> Sensor {
    Sensor {
        ncx: 1280.0,
        nfx: 1280.0,
        dx: 0.012,
        dy: 0.012,
        width: 1280,
        height: 1024,
    }
}

/// Simulates one camera viewing a three-level target (a 12 x 12 grid of markers, 150 mm pitch,
/// on planes 0, 300 and 600 mm deep, as a surveyed frame a rig would carry) from about 4.5 m,
/// with Gaussian image noise of `noise_px` per coordinate. Seeded and reproducible.
pub fn simulate_camera_calibration(seed: u64, noise_px: f64) -> SimulatedCalibration {
    let mut rng = StdRng::seed_from_u64(seed);
    let sensor = high_speed_sensor();
    let centre = Vector3::new(800.0, 800.0, 300.0);
    let eye = centre
        + Vector3::new(
            rng.random_range(-900.0..900.0),
            rng.random_range(-900.0..900.0),
            4300.0 + rng.random_range(-300.0..300.0),
        );
    let rotation = look_at(
        &eye,
        &centre,
        &Vector3::new(rng.random_range(-0.2..0.2), 1.0, 0.0),
    );
    let truth = Camera {
        sensor,
        f: 16.0 * rng.random_range(0.97..1.03),
        kappa1: rng.random_range(-6e-4..-2e-4),
        cx: 639.5 + rng.random_range(-12.0..12.0),
        cy: 511.5 + rng.random_range(-12.0..12.0),
        sx: 1.0 + rng.random_range(-5e-4..5e-4),
        rotation,
        translation: -(rotation * eye),
    };
    let noise = Normal::new(0.0, noise_px.max(0.0)).expect("finite noise");
    let (mut world, mut image) = (Vec::new(), Vec::new());
    for level in [0.0, 300.0, 600.0] {
        for i in 0..12 {
            for j in 0..12 {
                let p = Vector3::new(f64::from(i) * 150.0, f64::from(j) * 150.0, level);
                let Ok(px) = truth.project(&p) else { continue };
                let inside = px.x >= 0.0 && px.y >= 0.0 && px.x <= 1279.0 && px.y <= 1023.0;
                if inside {
                    world.push([p.x, p.y, p.z]);
                    image.push([px.x + noise.sample(&mut rng), px.y + noise.sample(&mut rng)]);
                }
            }
        }
    }
    SimulatedCalibration {
        truth,
        world,
        image,
        noise_px,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproducible_and_in_view() {
        let a = simulate_camera_calibration(3, 0.1);
        let b = simulate_camera_calibration(3, 0.1);
        assert_eq!(a.image, b.image);
        assert!(a.world.len() > 300, "{} points", a.world.len());
    }
}
