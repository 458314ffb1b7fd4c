//! Hamilton quaternions stored scalar first, `[w, x, y, z]`, as the attitude's interfaces
//! exchange them: for a world-to-body matrix `B` the quaternion rotates world coordinates into
//! body coordinates, `D v = q (W v) q*` (its conjugate is the body-to-world orientation). The
//! solvers' own quaternion, nalgebra's, is [`super::exp_so3_quaternion`] and
//! [`super::quaternion_matrix`].

use super::euler::matrix_to_euler;
use crate::attitude::AttitudeError;
use crate::math::{cos, sin, sqrt};
use nalgebra::Matrix3;

fn quat_mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

fn quat_canonical(q: [f64; 4]) -> [f64; 4] {
    if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    }
}

/// Unit quaternion `[w, x, y, z]` (Hamilton, scalar first, `w >= 0`) of the rotation matrix
/// `b`; for a world-to-body `b` it rotates world into body coordinates, `D v = q (W v) q*`.
/// Shepperd's method (largest of the four squared components first), stable for every
/// rotation. `b` must be a rotation matrix.
pub fn matrix_to_quaternion(b: &Matrix3<f64>) -> [f64; 4] {
    let m = |i: usize, j: usize| b[(i, j)];
    let tr = m(0, 0) + m(1, 1) + m(2, 2);
    let q = if tr >= m(0, 0) && tr >= m(1, 1) && tr >= m(2, 2) {
        let s = 2.0 * sqrt(1.0 + tr);
        [
            0.25 * s,
            (m(2, 1) - m(1, 2)) / s,
            (m(0, 2) - m(2, 0)) / s,
            (m(1, 0) - m(0, 1)) / s,
        ]
    } else if m(0, 0) >= m(1, 1) && m(0, 0) >= m(2, 2) {
        let s = 2.0 * sqrt(1.0 + m(0, 0) - m(1, 1) - m(2, 2));
        [
            (m(2, 1) - m(1, 2)) / s,
            0.25 * s,
            (m(0, 1) + m(1, 0)) / s,
            (m(0, 2) + m(2, 0)) / s,
        ]
    } else if m(1, 1) >= m(2, 2) {
        let s = 2.0 * sqrt(1.0 + m(1, 1) - m(0, 0) - m(2, 2));
        [
            (m(0, 2) - m(2, 0)) / s,
            (m(0, 1) + m(1, 0)) / s,
            0.25 * s,
            (m(1, 2) + m(2, 1)) / s,
        ]
    } else {
        let s = 2.0 * sqrt(1.0 + m(2, 2) - m(0, 0) - m(1, 1));
        [
            (m(1, 0) - m(0, 1)) / s,
            (m(0, 2) + m(2, 0)) / s,
            (m(1, 2) + m(2, 1)) / s,
            0.25 * s,
        ]
    };
    let n = sqrt(q.iter().map(|v| v * v).sum::<f64>());
    quat_canonical([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

/// Rotation matrix of the quaternion `[w, x, y, z]` (Hamilton, scalar first), normalised first:
/// `R v = q v q*`. Errors if `q` is zero or not finite.
pub fn quaternion_to_matrix(q: &[f64; 4]) -> Result<Matrix3<f64>, AttitudeError> {
    let n = sqrt(q.iter().map(|v| v * v).sum::<f64>());
    if !(n.is_finite() && n > 1e-150) {
        return Err(AttitudeError::InvalidQuaternion { norm: n });
    }
    Ok(crate::rotation::quaternion_matrix(
        &nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]),
    ))
}

/// Quaternion `[w, x, y, z]` (`w >= 0`) of `B = D_B_W(yaw, pitch, roll)` (eq. 2), the
/// world-to-body rotation. Built from the elementary factors `B = Ry(roll) Rx(-pitch)
/// Rz(-yaw)`, independently of [`euler_to_matrix`](super::euler_to_matrix).
pub fn euler_to_quaternion(yaw: f64, pitch: f64, roll: f64) -> [f64; 4] {
    let qy = [cos(0.5 * roll), 0.0, sin(0.5 * roll), 0.0];
    let qx = [cos(0.5 * pitch), -sin(0.5 * pitch), 0.0, 0.0];
    let qz = [cos(0.5 * yaw), 0.0, 0.0, -sin(0.5 * yaw)];
    quat_canonical(quat_mul(&quat_mul(&qy, &qx), &qz))
}

/// `(yaw, pitch, roll)` of eq. (2) from a world-to-body quaternion `[w, x, y, z]` (normalised
/// first; the gimbal-lock convention of [`matrix_to_euler`]).
pub fn quaternion_to_euler(q: &[f64; 4]) -> Result<(f64, f64, f64), AttitudeError> {
    Ok(matrix_to_euler(&quaternion_to_matrix(q)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::euler::{euler_to_matrix, rot_x, rot_y, rot_z};
    use core::f64::consts::{FRAC_PI_2, PI};
    use nalgebra::Vector3;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn random_angles(rng: &mut StdRng) -> (f64, f64, f64) {
        (
            rng.random_range(-PI..PI),
            rng.random_range(-FRAC_PI_2..FRAC_PI_2),
            rng.random_range(-PI..PI),
        )
    }

    #[test]
    fn quaternion_conventions_and_round_trips() {
        let mut rng = StdRng::seed_from_u64(4);
        for _ in 0..5000 {
            let (y, p, r) = random_angles(&mut rng);
            let b = euler_to_matrix(y, p, r);
            let q = euler_to_quaternion(y, p, r);
            let q2 = matrix_to_quaternion(&b);
            assert!(q[0] >= 0.0);
            for i in 0..4 {
                assert!((q[i] - q2[i]).abs() < 1e-14, "{q:?} vs {q2:?}");
            }
            assert!((quaternion_to_matrix(&q).unwrap() - b).amax() < 1e-15);
            // q rotates world into body: q v q* = B v.
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                0.7,
            );
            let qc = [q[0], -q[1], -q[2], -q[3]];
            let rv = quat_mul(&quat_mul(&q, &[0.0, v.x, v.y, v.z]), &qc);
            assert!((Vector3::new(rv[1], rv[2], rv[3]) - b * v).norm() < 1e-14);
            let (y2, p2, r2) = quaternion_to_euler(&q).unwrap();
            assert!((euler_to_matrix(y2, p2, r2) - b).amax() < 1e-14);
        }
        // Non-unit quaternions are normalised; zero and NaN ones are rejected.
        let q = euler_to_quaternion(0.1, 0.2, 0.3);
        let q3 = [3.0 * q[0], 3.0 * q[1], 3.0 * q[2], 3.0 * q[3]];
        assert!(
            (quaternion_to_matrix(&q3).unwrap() - euler_to_matrix(0.1, 0.2, 0.3)).amax() < 1e-15
        );
        assert!(matches!(
            quaternion_to_matrix(&[0.0; 4]),
            Err(AttitudeError::InvalidQuaternion { .. })
        ));
        assert!(quaternion_to_matrix(&[f64::NAN, 0.0, 0.0, 1.0]).is_err());
        // 180-degree rotations take the other branches of Shepperd's method.
        for b in [
            rot_x(PI).transpose(),
            rot_y(PI),
            rot_z(PI),
            euler_to_matrix(PI, 0.0, 0.0),
        ] {
            let q = matrix_to_quaternion(&b);
            assert!((quaternion_to_matrix(&q).unwrap() - b).amax() < 1e-15);
        }
    }
}
