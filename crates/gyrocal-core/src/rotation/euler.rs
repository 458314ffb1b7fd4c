//! Euler angles: the paper's eq. (2) `(yaw, pitch, roll)` of the world-to-body matrix, its
//! derivatives, and the other sequences other tools use (aerospace Z-Y-X, intrinsic X-Y-Z) for
//! exchanging attitudes. Willson's camera convention is [`super::rotation_from_tsai_euler`].

use crate::math::{atan2, cos, hypot, sin};
use nalgebra::Matrix3;

/// Below this value of `cos(pitch)` (pitch within about 1e-12 rad of +-90 deg) the
/// decompositions treat the matrix as gimbal-locked (roll, or the sequence's last angle, set to
/// 0) and the Euler-angle covariance is undefined. Setting the last angle to 0 changes the
/// matrix by about `cos(pitch)`, so the threshold is kept at the rounding level.
pub const GIMBAL_LOCK_COS: f64 = 1e-12;

/// The world-to-body matrix `B = D_B_W(yaw, pitch, roll)` of eq. (2), exactly as printed
/// (`D v = B W v`; radians).
pub fn euler_to_matrix(yaw: f64, pitch: f64, roll: f64) -> Matrix3<f64> {
    let (sp, cp) = (sin(yaw), cos(yaw));
    let (st, ct) = (sin(pitch), cos(pitch));
    let (sg, cg) = (sin(roll), cos(roll));
    Matrix3::new(
        cg * cp + sg * st * sp,
        cg * sp - sg * st * cp,
        sg * ct,
        -ct * sp,
        ct * cp,
        st,
        -sg * cp + cg * st * sp,
        -sg * sp - cg * st * cp,
        cg * ct,
    )
}

/// `(yaw, pitch, roll)` (radians) of a world-to-body matrix `b` in the convention of eq. (2),
/// over the full range: pitch in `[-pi/2, pi/2]`, yaw and roll in `(-pi, pi]`.
///
/// Uses atan2 of the matrix elements (`theta = atan2(B23, hypot(B21, B22))`,
/// `psi = atan2(-B21, B22)`, and gamma equal to `atan2(B13, B33)`, computed in a form that stays
/// consistent with psi near gimbal lock) rather than eq. (6)'s asin, which only covers
/// `|psi|, |gamma| < 90 deg`.
///
/// Gimbal lock: at pitch = +90 deg only `yaw - roll` is defined, at -90 deg only `yaw + roll`
/// (the first row of eq. 2 becomes `[cos(yaw -+ roll), sin(yaw -+ roll), 0]`). When
/// `cos(pitch) < GIMBAL_LOCK_COS` this returns roll = 0 and puts the whole angle into yaw,
/// `yaw = atan2(B12, B11)`.
pub fn matrix_to_euler(b: &Matrix3<f64>) -> (f64, f64, f64) {
    let ct = hypot(b[(1, 0)], b[(1, 1)]);
    let pitch = atan2(b[(1, 2)], ct);
    if ct < GIMBAL_LOCK_COS {
        return (atan2(b[(0, 1)], b[(0, 0)]), pitch, 0.0);
    }
    let yaw = atan2(-b[(1, 0)], b[(1, 1)]);
    // Roll from B Rz(yaw) = Ry(roll) Rx(-pitch), whose first column is [cos roll, 0, -sin roll].
    // Equal to atan2(B13, B33) in exact arithmetic, but consistent with the yaw just computed:
    // near gimbal lock yaw and roll are individually ill-determined (errors ~ eps / cos pitch)
    // and only this pairing reproduces the matrix to rounding.
    let (sy, cy) = (sin(yaw), cos(yaw));
    let roll = atan2(
        -(cy * b[(2, 0)] + sy * b[(2, 1)]),
        cy * b[(0, 0)] + sy * b[(0, 1)],
    );
    (yaw, pitch, roll)
}

/// `d delta / d(yaw, pitch, roll)`: the world-frame rotation vector produced by small changes
/// of the Euler angles of eq. (2) (columns for yaw, pitch, roll). From
/// `B^T = Rz(yaw) Rx(pitch) Ry(-roll)`: yaw turns about `z_w`, pitch about `Rz(yaw) x`, roll
/// about minus the body's y axis in the world, `-B^T e_y`.
pub fn rotation_vector_jacobian(yaw: f64, pitch: f64) -> Matrix3<f64> {
    let (sp, cp) = (sin(yaw), cos(yaw));
    let (st, ct) = (sin(pitch), cos(pitch));
    Matrix3::new(0.0, cp, sp * ct, 0.0, sp, -cp * ct, 1.0, 0.0, -st)
}

/// `d(yaw, pitch, roll) / d delta` at `b`: the inverse of [`rotation_vector_jacobian`], used to
/// map a rotation-vector covariance to Euler angles. `None` at gimbal lock
/// (`cos(pitch) < GIMBAL_LOCK_COS`), where the Euler angles are not differentiable.
pub fn euler_jacobian(b: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let (yaw, pitch, _) = matrix_to_euler(b);
    let ct = cos(pitch);
    if !(ct >= GIMBAL_LOCK_COS) {
        return None;
    }
    // Solving delta = yaw' e_z + pitch' [c, s, 0] + roll' [s ct, -c ct, -st] for the rates:
    // pitch' = c dx + s dy, roll' = (s dx - c dy) / ct, yaw' = dz + st roll'.
    let (sp, cp) = (sin(yaw), cos(yaw));
    let tt = sin(pitch) / ct;
    Some(Matrix3::new(
        tt * sp,
        -tt * cp,
        1.0,
        cp,
        sp,
        0.0,
        sp / ct,
        -cp / ct,
        0.0,
    ))
}

// ---------------------------------------------------------------------------------------------
// Other Euler sequences
// ---------------------------------------------------------------------------------------------

pub(crate) fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = (sin(a), cos(a));
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}
pub(crate) fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = (sin(a), cos(a));
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
pub(crate) fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = (sin(a), cos(a));
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// World-to-body `B` from the aerospace Z-Y-X (3-2-1) angles of the body-to-world rotation:
/// `B^T = Rz(yaw) Ry(pitch) Rx(roll)` (active rotations, intrinsic z, then y', then x'').
/// This is the sequence as a mathematical convention, for exchanging attitudes with tools that
/// use it; applied to this rig's body axes (y_d forward) its "roll" turns about x_d, which is
/// the paper's pitch axis.
pub fn aerospace_zyx_to_matrix(yaw: f64, pitch: f64, roll: f64) -> Matrix3<f64> {
    (rot_z(yaw) * rot_y(pitch) * rot_x(roll)).transpose()
}

/// Inverse of [`aerospace_zyx_to_matrix`]: `(yaw, pitch, roll)` with pitch in
/// `[-pi/2, pi/2]`. At gimbal lock (`cos(pitch) < GIMBAL_LOCK_COS`) roll = 0 is returned and
/// yaw carries the combination that is defined.
pub fn matrix_to_aerospace_zyx(b: &Matrix3<f64>) -> (f64, f64, f64) {
    let r = b.transpose();
    let cp = hypot(r[(2, 1)], r[(2, 2)]);
    let pitch = atan2(-r[(2, 0)], cp);
    if cp < GIMBAL_LOCK_COS {
        // R = Rz(yaw) Ry(+-pi/2) has R12 = -sin(yaw), R22 = cos(yaw) for either sign.
        return (atan2(-r[(0, 1)], r[(1, 1)]), pitch, 0.0);
    }
    let yaw = atan2(r[(1, 0)], r[(0, 0)]);
    // Roll from the middle row of Rz(yaw)^T R = Ry(pitch) Rx(roll), [0, cos roll, -sin roll]
    // (consistent with yaw near gimbal lock, as in `matrix_to_euler`).
    let (sy, cy) = (sin(yaw), cos(yaw));
    let roll = atan2(
        sy * r[(0, 2)] - cy * r[(1, 2)],
        cy * r[(1, 1)] - sy * r[(0, 1)],
    );
    (yaw, pitch, roll)
}

/// World-to-body `B` from intrinsic X-Y-Z angles of the body-to-world rotation:
/// `B^T = Rx(a) Ry(b) Rz(c)` (active rotations about x, then y', then z'').
pub fn intrinsic_xyz_to_matrix(a: f64, b: f64, c: f64) -> Matrix3<f64> {
    (rot_x(a) * rot_y(b) * rot_z(c)).transpose()
}

/// Inverse of [`intrinsic_xyz_to_matrix`]: `(a, b, c)` with b in `[-pi/2, pi/2]`. At gimbal
/// lock (`cos b < GIMBAL_LOCK_COS`) c = 0 is returned and a carries the defined combination.
pub fn matrix_to_intrinsic_xyz(m: &Matrix3<f64>) -> (f64, f64, f64) {
    let r = m.transpose();
    let cb = hypot(r[(0, 0)], r[(0, 1)]);
    let b = atan2(r[(0, 2)], cb);
    if cb < GIMBAL_LOCK_COS {
        return (atan2(r[(2, 1)], r[(1, 1)]), b, 0.0);
    }
    let a = atan2(-r[(1, 2)], r[(2, 2)]);
    // c from the middle row of Rx(a)^T R = Ry(b) Rz(c), [sin c, cos c, 0] (consistent with a
    // near gimbal lock, as in `matrix_to_euler`).
    let (sa, ca) = (sin(a), cos(a));
    let c = atan2(
        ca * r[(1, 0)] + sa * r[(2, 0)],
        ca * r[(1, 1)] + sa * r[(2, 1)],
    );
    (a, b, c)
}

/// An Euler-angle convention, for converting attitudes to and from other tools' sequences.
/// Every convention describes the same world-to-body matrix `B`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum EulerConvention {
    /// The paper's eq. (2): `(yaw, pitch, roll)`, see [`euler_to_matrix`].
    #[default]
    Paper,
    /// Aerospace Z-Y-X of the body-to-world rotation, see [`aerospace_zyx_to_matrix`].
    AerospaceZyx,
    /// Intrinsic X-Y-Z of the body-to-world rotation, see [`intrinsic_xyz_to_matrix`].
    IntrinsicXyz,
}

impl EulerConvention {
    /// World-to-body matrix of the three angles (radians, in the convention's order).
    pub fn to_matrix(self, angles: [f64; 3]) -> Matrix3<f64> {
        let [a, b, c] = angles;
        match self {
            EulerConvention::Paper => euler_to_matrix(a, b, c),
            EulerConvention::AerospaceZyx => aerospace_zyx_to_matrix(a, b, c),
            EulerConvention::IntrinsicXyz => intrinsic_xyz_to_matrix(a, b, c),
        }
    }
    /// The three angles (radians) of a world-to-body matrix in this convention.
    pub fn from_matrix(self, b: &Matrix3<f64>) -> [f64; 3] {
        let (x, y, z) = match self {
            EulerConvention::Paper => matrix_to_euler(b),
            EulerConvention::AerospaceZyx => matrix_to_aerospace_zyx(b),
            EulerConvention::IntrinsicXyz => matrix_to_intrinsic_xyz(b),
        };
        [x, y, z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::exp_so3;
    use core::f64::consts::{FRAC_PI_2, PI};
    use nalgebra::Vector3;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn wrap(a: f64) -> f64 {
        let mut a = a % (2.0 * PI);
        if a > PI {
            a -= 2.0 * PI;
        } else if a <= -PI {
            a += 2.0 * PI;
        }
        a
    }

    fn random_angles(rng: &mut StdRng) -> (f64, f64, f64) {
        (
            rng.random_range(-PI..PI),
            rng.random_range(-FRAC_PI_2..FRAC_PI_2),
            rng.random_range(-PI..PI),
        )
    }

    #[test]
    fn eq2_is_orthonormal_and_the_documented_product() {
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..1000 {
            let (y, p, r) = random_angles(&mut rng);
            let b = euler_to_matrix(y, p, r);
            assert!((b * b.transpose() - Matrix3::identity()).amax() < 1e-15);
            assert!((b.determinant() - 1.0).abs() < 1e-15);
            let prod = (rot_z(y) * rot_x(p) * rot_y(-r)).transpose();
            assert!((b - prod).amax() < 1e-15);
        }
        // psi = theta = 0: a rotation about y (the notes' check of eq. 2).
        let b = euler_to_matrix(0.0, 0.0, 0.3);
        assert!((b - rot_y(0.3)).amax() < 1e-16);
    }

    #[test]
    fn euler_round_trip_full_range() {
        let mut rng = StdRng::seed_from_u64(2);
        for _ in 0..10000 {
            let (y, p, r) = random_angles(&mut rng);
            let b = euler_to_matrix(y, p, r);
            let (y2, p2, r2) = matrix_to_euler(&b);
            let tol = 1e-14 / cos(p);
            assert!(
                wrap(y2 - y).abs() < tol && (p2 - p).abs() < 1e-14 && wrap(r2 - r).abs() < tol,
                "{y} {p} {r}"
            );
            assert!((euler_to_matrix(y2, p2, r2) - b).amax() < 1e-15);
        }
    }

    #[test]
    fn euler_gimbal_lock_convention() {
        for (y, r) in [(0.3, 0.5), (-2.0, 1.0), (3.0, -2.9)] {
            for sign in [1.0, -1.0] {
                let b = euler_to_matrix(y, sign * FRAC_PI_2, r);
                let (y2, p2, r2) = matrix_to_euler(&b);
                assert_eq!(r2, 0.0);
                assert!((p2 - sign * FRAC_PI_2).abs() < 1e-15);
                // +90 deg: only yaw - roll is defined; -90 deg: only yaw + roll.
                assert!(
                    wrap(y2 - (y - sign * r)).abs() < 1e-14,
                    "{y2} vs {}",
                    y - sign * r
                );
                assert!((euler_to_matrix(y2, p2, r2) - b).amax() < 1e-15);
                assert!(euler_jacobian(&b).is_none());
            }
        }
        // Next to the lock, yaw and roll are individually ill-conditioned but the pair read
        // back reproduces the matrix to rounding, in every convention.
        for dp in [1e-6, 1e-9, 1e-11] {
            for sign in [1.0, -1.0] {
                for conv in [
                    EulerConvention::Paper,
                    EulerConvention::AerospaceZyx,
                    EulerConvention::IntrinsicXyz,
                ] {
                    let m = conv.to_matrix([0.9, sign * (FRAC_PI_2 - dp), -2.2]);
                    let back = conv.to_matrix(conv.from_matrix(&m));
                    assert!(
                        (back - m).amax() < 1e-15,
                        "{conv:?} {dp} {sign}: {}",
                        (back - m).amax()
                    );
                }
            }
        }
    }

    #[test]
    fn euler_jacobians_match_finite_differences() {
        let mut rng = StdRng::seed_from_u64(3);
        for _ in 0..50 {
            let (y, p, r) = (
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.4..1.4),
                rng.random_range(-3.0..3.0),
            );
            let b = euler_to_matrix(y, p, r);
            let je = euler_jacobian(&b).unwrap();
            let me = rotation_vector_jacobian(y, p);
            assert!((je * me - Matrix3::identity()).amax() < 1e-12);
            let h = 1e-6;
            for k in 0..3 {
                let mut w = Vector3::zeros();
                w[k] = h;
                // delta perturbs B^T on the left.
                let f =
                    |w: &Vector3<f64>| matrix_to_euler(&(exp_so3(w) * b.transpose()).transpose());
                let (a1, b1, c1) = f(&w);
                let (a0, b0, c0) = f(&-w);
                let fd = Vector3::new(wrap(a1 - a0), b1 - b0, wrap(c1 - c0)) / (2.0 * h);
                assert!(
                    (fd - je.column(k)).norm() < 1e-8 * (1.0 + je.column(k).norm()),
                    "{fd} vs {}",
                    je.column(k)
                );
            }
        }
    }

    #[test]
    fn other_sequences_round_trip() {
        let mut rng = StdRng::seed_from_u64(5);
        for conv in [
            EulerConvention::AerospaceZyx,
            EulerConvention::IntrinsicXyz,
            EulerConvention::Paper,
        ] {
            for _ in 0..5000 {
                let (a, b, c) = random_angles(&mut rng);
                let m = conv.to_matrix([a, b, c]);
                assert!((m * m.transpose() - Matrix3::identity()).amax() < 1e-15);
                let [a2, b2, c2] = conv.from_matrix(&m);
                let tol = 1e-14 / cos(b);
                assert!(
                    wrap(a2 - a).abs() < tol && (b2 - b).abs() < 1e-14 && wrap(c2 - c).abs() < tol,
                    "{conv:?}"
                );
                // Through every other convention and back to this one's matrix.
                for other in [
                    EulerConvention::AerospaceZyx,
                    EulerConvention::IntrinsicXyz,
                    EulerConvention::Paper,
                ] {
                    let m2 = other.to_matrix(other.from_matrix(&m));
                    assert!((m2 - m).amax() < 1e-14);
                }
            }
            // Gimbal lock: the last angle is 0 and the matrix is reproduced.
            for sign in [1.0, -1.0] {
                let m = conv.to_matrix([0.4, sign * FRAC_PI_2, -1.1]);
                let ang = conv.from_matrix(&m);
                assert_eq!(ang[2], 0.0);
                assert!((conv.to_matrix(ang) - m).amax() < 1e-15, "{conv:?} {sign}");
            }
        }
        // Definitions: the aerospace body-to-world matrix is Rz Ry Rx; the intrinsic one Rx Ry Rz.
        let r = aerospace_zyx_to_matrix(0.3, 0.2, 0.1).transpose();
        assert!((r - crate::rotation::rotation_from_tsai_euler(0.1, 0.2, 0.3)).amax() < 1e-15);
        let r = intrinsic_xyz_to_matrix(0.3, 0.0, 0.0).transpose();
        assert!((r - rot_x(0.3)).amax() < 1e-16 && (r[(2, 1)] - sin(0.3)).abs() < 1e-16);
    }
}
