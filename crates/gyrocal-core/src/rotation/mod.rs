//! Rotations: the exponential map used as the minimal parameterisation in the solvers, the
//! Euler-angle convention of Tsai and Willson (`R = Rz(rz) Ry(ry) Rx(rx)`), a camera's
//! [`look_at`] rotation, and (submodules, re-exported here) the attitude's parameterisations:
//! the paper's eq. (2) Euler angles and other tools' sequences ([`euler`]), and scalar-first
//! Hamilton quaternions ([`quaternion`]).

pub mod euler;
pub mod quaternion;

pub use euler::{
    EulerConvention, GIMBAL_LOCK_COS, aerospace_zyx_to_matrix, euler_jacobian, euler_to_matrix,
    intrinsic_xyz_to_matrix, matrix_to_aerospace_zyx, matrix_to_euler, matrix_to_intrinsic_xyz,
    rotation_vector_jacobian,
};
pub use quaternion::{
    euler_to_quaternion, matrix_to_quaternion, quaternion_to_euler, quaternion_to_matrix,
};

use crate::math::{atan2, cos, sin, sq, sqrt};
use nalgebra::{Matrix3, Quaternion, Vector3};

/// Skew-symmetric matrix `[v x]`, so that `skew(v) * w = v x w`.
#[inline]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rotation matrix `exp([w x])` of the rotation vector `w` (Rodrigues' formula), accurate for
/// small angles as well (series for `|w| < 1e-4`).
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = w.norm_squared();
    let (a, b) = if t2 < 1e-4 {
        // sin(t)/t and (1 - cos t)/t^2 by their Taylor series to t^8: the first term left out
        // is below 1e-27 for t < 0.01, so this is exact to rounding, and it spares the sine
        // and cosine on the hot paths (gyro integration steps are milliradians).
        let t4 = t2 * t2;
        (
            1.0 - t2 / 6.0 + t4 / 120.0 - t4 * t2 / 5040.0 + t4 * t4 / 362_880.0,
            0.5 - t2 / 24.0 + t4 / 720.0 - t4 * t2 / 40_320.0 + t4 * t4 / 3_628_800.0,
        )
    } else {
        let t = sqrt(t2);
        (sin(t) / t, (1.0 - cos(t)) / t2)
    };
    let k = skew(w);
    Matrix3::identity() + k * a + k * k * b
}

/// The unit quaternion `(cos(t/2), sin(t/2) w / t)` of `exp([w x])` (`t = |w|`): the same
/// rotation as [`exp_so3`], cheaper to compose (16 products against 27, and no `[w x]^2`),
/// which is what a chain of many small rotations (a gyro's integration steps) needs. Series for
/// `|w| < 0.01`, exact to rounding like [`exp_so3`]'s.
pub fn exp_so3_quaternion(w: &Vector3<f64>) -> Quaternion<f64> {
    let t2 = w.norm_squared();
    let (c, s) = if t2 < 1e-4 {
        // cos(t/2) and sin(t/2)/t to t^8: the first term left out is below 1e-26.
        let t4 = t2 * t2;
        (
            1.0 - t2 / 8.0 + t4 / 384.0 - t4 * t2 / 46_080.0 + t4 * t4 / 10_321_920.0,
            0.5 - t2 / 48.0 + t4 / 3840.0 - t4 * t2 / 645_120.0 + t4 * t4 / 185_794_560.0,
        )
    } else {
        let t = sqrt(t2);
        (cos(0.5 * t), sin(0.5 * t) / t)
    };
    Quaternion::new(c, s * w.x, s * w.y, s * w.z)
}

/// The rotation matrix of the unit quaternion `q` (normalised first: a product of many unit
/// quaternions drifts from unit length by rounding).
pub fn quaternion_matrix(q: &Quaternion<f64>) -> Matrix3<f64> {
    let q = q / q.norm();
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// Rotation vector `w` with `exp([w x]) = r` (the principal logarithm, `|w| <= pi`).
/// `r` must be a rotation matrix.
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let s2 = 0.25 * v.norm_squared(); // sin^2(theta)
    if c > 0.0 && s2 < 1e-6 {
        // theta / sin(theta) = asin(s) / s by its series to s^6: the first term left out is
        // below 1e-25 for s < 1e-3, exact to rounding without the arctangent (residual and
        // interval rotations are small).
        return v * (0.5 * (1.0 + s2 / 6.0 + 3.0 * s2 * s2 / 40.0 + 5.0 * s2 * s2 * s2 / 112.0));
    }
    let s = sqrt(s2);
    let theta = atan2(s, c);
    if theta < 1e-6 {
        // theta / sin(theta) -> 1
        return v * (0.5 * (1.0 + sq(theta) / 6.0));
    }
    if c > -0.99 {
        return v * (0.5 * theta / s);
    }
    // Near pi: read the axis from the symmetric part, r + r^T = 2 cos(t) I + 2 (1 - cos t) a a^T.
    let m = (r + r.transpose()) * 0.5 - Matrix3::identity() * c;
    let (mut best, mut col) = (0, m[(0, 0)]);
    for i in 1..3 {
        if m[(i, i)] > col {
            best = i;
            col = m[(i, i)];
        }
    }
    let mut axis: Vector3<f64> = m.column(best).into();
    axis /= axis.norm();
    if axis.dot(&v) < 0.0 {
        axis = -axis;
    }
    axis * theta
}

/// `R = Rz(rz) Ry(ry) Rx(rx)`, Willson's world-to-camera rotation from his `(Rx, Ry, Rz)`.
pub fn rotation_from_tsai_euler(rx: f64, ry: f64, rz: f64) -> Matrix3<f64> {
    let (sa, ca) = (sin(rx), cos(rx));
    let (sb, cb) = (sin(ry), cos(ry));
    let (sg, cg) = (sin(rz), cos(rz));
    Matrix3::new(
        cb * cg,
        cg * sa * sb - ca * sg,
        sa * sg + ca * cg * sb,
        cb * sg,
        sa * sb * sg + ca * cg,
        ca * sb * sg - cg * sa,
        -sb,
        cb * sa,
        ca * cb,
    )
}

/// Inverse of [`rotation_from_tsai_euler`]: `(rx, ry, rz)` with `ry` in `[-pi/2, pi/2]`.
/// At `ry = +-pi/2` only `rz -+ rx` is defined; `rx = 0` is returned then.
pub fn tsai_euler_from_rotation(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let cb = sqrt(sq(r[(2, 1)]) + sq(r[(2, 2)]));
    let ry = atan2(-r[(2, 0)], cb);
    if cb < 1e-12 {
        // Gimbal lock: R = Rz(rz) Ry(+-pi/2) Rx(rx) depends on rz -+ rx only.
        let rz = atan2(-r[(0, 1)], r[(1, 1)]);
        return (0.0, ry, rz);
    }
    let rx = atan2(r[(2, 1)], r[(2, 2)]);
    let rz = atan2(r[(1, 0)], r[(0, 0)]);
    (rx, ry, rz)
}

/// Derivative of Willson's Euler angles `(rx, ry, rz)` with respect to a small rotation `w`
/// applied on the left (`R -> exp([w x]) R`), at `R`. Used to map the covariance of the
/// solvers' rotation vector to the angles users read. Singular at `ry = +-pi/2`.
pub fn tsai_euler_jacobian(r: &Matrix3<f64>) -> Matrix3<f64> {
    let (_, ry, rz) = tsai_euler_from_rotation(r);
    // Angular velocity (left, world-to-camera sense) of R = Rz Ry Rx in terms of Euler rates:
    // w = rz' e_z + ry' Rz e_y + rx' Rz Ry e_x.
    let (sb, cb) = (sin(ry), cos(ry));
    let (sg, cg) = (sin(rz), cos(rz));
    let ex = Vector3::new(cb * cg, cb * sg, -sb); // Rz Ry e_x
    let ey = Vector3::new(-sg, cg, 0.0); // Rz e_y
    let ez = Vector3::new(0.0, 0.0, 1.0);
    let m = Matrix3::from_columns(&[ex, ey, ez]);
    m.try_inverse()
        .unwrap_or_else(|| Matrix3::from_element(f64::NAN))
}

/// The rotation matrix closest to `m` in the Frobenius norm (polar decomposition by SVD), with
/// determinant +1.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap_or_default(), svd.v_t.unwrap_or_default());
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * vt
}

/// World-to-camera rotation of a camera at `eye` looking at `target`: camera z towards the
/// target, x to the right, y down in the image (as close to `-up` as the view allows). The rows
/// are the camera axes in world coordinates. `up` must not be parallel to the line of sight.
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_z_at_the_target_with_y_down() {
        let eye = Vector3::new(100.0, -2000.0, 300.0);
        let target = Vector3::new(-50.0, 40.0, 0.0);
        let up = Vector3::new(0.0, 0.0, 1.0);
        let r = look_at(&eye, &target, &up);
        assert!((r * r.transpose() - Matrix3::identity()).amax() < 1e-15);
        assert!((r.determinant() - 1.0).abs() < 1e-15);
        // The target is on the optical axis, in front of the camera.
        let t = r * (target - eye);
        assert!(t.x.abs() < 1e-12 && t.y.abs() < 1e-12 && t.z > 0.0, "{t}");
        // Up in the world is up in the image (negative y), and x is horizontal.
        let u = r * up;
        assert!(u.y < 0.0 && u.x.abs() < 1e-15, "{u}");
        // A camera level at the origin looking along world y: x = world x, y = -world z.
        let r = look_at(&Vector3::zeros(), &Vector3::new(0.0, 5.0, 0.0), &up);
        let want = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        assert!((r - want).amax() < 1e-15, "{r}");
    }

    #[test]
    fn the_quaternion_exponential_is_the_matrix_one() {
        // Both sides of the series' limit, and their products.
        let vs = [
            Vector3::new(1e-9, -2e-9, 3e-9),
            Vector3::new(3e-3, -4e-3, 5e-3),
            Vector3::new(0.007, 0.002, -0.006),
            Vector3::new(0.3, -0.8, 1.1),
            Vector3::new(-2.0, 1.0, 0.5),
        ];
        for a in &vs {
            let m = quaternion_matrix(&exp_so3_quaternion(a));
            assert!((m - exp_so3(a)).amax() < 1e-15, "{a:?}");
            for b in &vs {
                let q = exp_so3_quaternion(a) * exp_so3_quaternion(b);
                let m = exp_so3(a) * exp_so3(b);
                assert!((quaternion_matrix(&q) - m).amax() < 1e-15, "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn exp_log_round_trip() {
        for w in [
            Vector3::new(0.1, -0.2, 0.3),
            Vector3::new(1e-9, 2e-9, -1e-9),
            Vector3::new(0.0, 0.0, 3.1),
            Vector3::new(2.0, -1.0, 1.5),
        ] {
            let r = exp_so3(&w);
            assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-14);
            let w2 = log_so3(&r);
            assert!((w - w2).norm() < 1e-12, "{w} vs {w2}");
        }
    }

    #[test]
    fn tsai_euler_matches_willson_printout() {
        // nccal.log prints R for (Rx, Ry, Rz) = (30, 1, 2) degrees.
        let d = core::f64::consts::PI / 180.0;
        let r = rotation_from_tsai_euler(30.0 * d, 1.0 * d, 2.0 * d);
        let printed = Matrix3::new(
            0.999239, -0.021503, 0.032555, 0.034894, 0.865802, -0.499168, -0.017452, 0.499924,
            0.865894,
        );
        assert!((r - printed).amax() < 1e-6);
        let (rx, ry, rz) = tsai_euler_from_rotation(&r);
        assert!(
            (rx - 30.0 * d).abs() < 1e-14 && (ry - d).abs() < 1e-14 && (rz - 2.0 * d).abs() < 1e-14
        );
    }

    #[test]
    fn euler_jacobian_matches_finite_differences() {
        let r = rotation_from_tsai_euler(0.4, -0.3, 1.2);
        let j = tsai_euler_jacobian(&r);
        let h = 1e-7;
        for k in 0..3 {
            let mut w = Vector3::zeros();
            w[k] = h;
            let (a1, b1, c1) = tsai_euler_from_rotation(&(exp_so3(&w) * r));
            let (a0, b0, c0) = tsai_euler_from_rotation(&(exp_so3(&-w) * r));
            let fd = Vector3::new(a1 - a0, b1 - b0, c1 - c0) / (2.0 * h);
            assert!(
                (fd - j.column(k)).norm() < 1e-7,
                "column {k}: {fd} vs {}",
                j.column(k)
            );
        }
    }
}
