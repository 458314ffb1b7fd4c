//! The adjustment's model: where a frame's spots fall, and how its parameters are moved.

use gyrocal_core::attitude::BeamGeometry;
use gyrocal_core::rotation::exp_so3;
use nalgebra::{Matrix3, Vector3};

/// A plane `normal . x = offset`, moved by a tilt `(a, b)` about its in-plane axes and a shift
/// `c` along its normal: `normal' = normalize(normal + a u + b v)`, `offset' = offset + c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneParameters {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// `normal . x` on the plane (mm).
    pub offset: f64,
}

impl PlaneParameters {
    /// The plane through `point` with unit normal `normal`.
    pub fn through(point: &Vector3<f64>, normal: &Vector3<f64>) -> Self {
        let n = normal.normalize();
        PlaneParameters {
            normal: n,
            offset: n.dot(point),
        }
    }

    /// Two unit axes in the plane, orthogonal to each other and to the normal.
    pub fn axes(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.normal;
        let t = if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = n.cross(&t).normalize();
        (u, n.cross(&u))
    }

    /// The plane moved by `d = (a, b, c)`.
    pub fn moved(&self, d: &[f64; 3]) -> Self {
        let (u, v) = self.axes();
        PlaneParameters {
            normal: (self.normal + u * d[0] + v * d[1]).normalize(),
            offset: self.offset + d[2],
        }
    }
}

/// A frame's pose: world-to-body rotation `B` and origin `o` (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PoseParameters {
    pub attitude: Matrix3<f64>,
    pub origin: Vector3<f64>,
}

impl PoseParameters {
    /// Moved by `d = (w, do)`: `B^T' = exp(w) B^T` (a rotation of the body in the world
    /// frame), `o' = o + do`.
    pub fn moved(&self, d: &[f64; 6]) -> Self {
        let w = Vector3::new(d[0], d[1], d[2]);
        PoseParameters {
            attitude: self.attitude * exp_so3(&w).transpose(),
            origin: self.origin + Vector3::new(d[3], d[4], d[5]),
        }
    }
}

/// Where spot `spot` (`0..4`: `[A1, A2, B1, B2]`) of a model with pose `(attitude, origin)`
/// falls on `plane`: beam B is the line `o + t B^T l_B`, beam A the line `o + h z_d + t B^T l_A`
/// (`z_d`, the body's z axis, normal to both beams), each meeting its screens' planes. `None`
/// when the beam is parallel to the plane.
pub fn spot_on_screen(
    attitude: &Matrix3<f64>,
    origin: &Vector3<f64>,
    geometry: &BeamGeometry,
    separation_mm: f64,
    spot: usize,
    plane: &PlaneParameters,
) -> Option<Vector3<f64>> {
    let bt = attitude.transpose();
    let d = geometry.body_directions();
    let beam = spot / 2;
    let l = bt * d[beam];
    let p = if beam == 0 {
        origin + bt.column(2) * separation_mm
    } else {
        *origin
    };
    let den = plane.normal.dot(&l);
    if den.abs() < 1e-9 {
        return None;
    }
    let t = (plane.offset - plane.normal.dot(&p)) / den;
    Some(p + l * t)
}
