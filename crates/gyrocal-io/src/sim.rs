//! Geometry helpers of the simulator.

use nalgebra::{Matrix3, Vector3};

/// Rotation world to camera for a camera at `eye` looking at `target`: camera z towards the
/// target, x to the right, y down in the image (as close to `-up` as the view allows).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}
