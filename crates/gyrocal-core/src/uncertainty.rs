//! The attitude error analysis (paper section 4, eqs. 34-36) and what a metrologist adds to it:
//! for a pose of the model between the screens and a given spot-coordinate uncertainty,
//!
//! - (a) the paper's own treatment: partial derivatives of eq. (34) with respect to the spot
//!   coordinates in its numerators only, holding `|L|` at its minimum (eqs. 35-36 for pitch,
//!   the same for yaw and roll);
//! - (b) a full first-order propagation of the paper's estimator through all twelve spot
//!   coordinates at the pose's real geometry;
//! - (c) the Cramér-Rao bound of the spot measurement, with the spots free along their beams
//!   (screens unknown) or constrained to the known screen planes;
//! - (d) Monte Carlo of the paper's and the optimal estimators.
//!
//! Nothing here allocates; the Monte Carlo takes its Gaussian samples from the caller so the
//! core needs no random number generator.

use crate::attitude::{
    AttitudeError, AttitudeOptions, BeamGeometry, Method, SpotFrame, estimate_attitude,
    euler_jacobian, euler_to_matrix, matrix_to_euler, paper_closed_form, screen_spots,
};
use crate::math::{abs, cos, invert_spd, sqrt};
use crate::rotation::exp_so3;
use core::f64::consts::PI;
use nalgebra::{Matrix3, Vector3};

/// The rig and measurement a study describes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StudyConfig {
    /// Beam angles.
    pub geometry: BeamGeometry,
    /// Half the distance between the screens (mm): screens at `x = -h` and `x = +h`.
    pub half_distance_mm: f64,
    /// The beams' separation along the body z axis (mm).
    pub separation_mm: f64,
    /// Standard deviation of each spot coordinate (mm).
    pub sigma_mm: f64,
    /// The beam length `|L|` the paper's treatment holds fixed (mm): its minimum, the screen
    /// distance.
    pub paper_length_mm: f64,
}

impl StudyConfig {
    /// The paper's numbers: screens 7 m apart, beams at +-5 deg, 0.1 mm per coordinate.
    pub fn paper() -> Self {
        StudyConfig {
            geometry: BeamGeometry::paper(),
            half_distance_mm: 3500.0,
            separation_mm: 0.0,
            sigma_mm: 0.1,
            paper_length_mm: 7000.0,
        }
    }
}

impl Default for StudyConfig {
    fn default() -> Self {
        Self::paper()
    }
}

/// Standard deviations (or RMS errors) of yaw, pitch and roll (radians).
pub type AngleStd = [f64; 3];

/// (a) The paper's partial-derivative treatment at a pose: eqs. (35)-(36) for pitch, and the same
/// treatment for yaw and roll, differentiating eq. (34) with respect to the coordinates in its
/// numerators only (x for yaw, z for pitch and roll) and holding `|L|`, and the angles in the
/// denominators, fixed.
pub fn paper_partial_derivatives(
    yaw: f64,
    pitch: f64,
    roll: f64,
    config: &StudyConfig,
) -> AngleStd {
    let (a, b) = (config.geometry.alpha, config.geometry.beta);
    let s = abs(crate::math::sin(a - b));
    let (u, l) = (config.sigma_mm, config.paper_length_mm);
    let ct = abs(cos(pitch));
    // Eq. (36): d theta / d z_a1 = cos(beta) / (cos(theta) sin(alpha - beta) |L1|), and the
    // same with cos(alpha) for beam B; two coordinates per beam (eq. 35).
    let k = u / (ct * s * l);
    let pitch_std = k * sqrt(2.0 * cos(b) * cos(b) + 2.0 * cos(a) * cos(a));
    // psi = -asin(B21 / cos theta): d/dx carries 1 / cos(psi) from the asin.
    let yaw_std = k / abs(cos(yaw)) * sqrt(2.0 * cos(b) * cos(b) + 2.0 * cos(a) * cos(a));
    // gamma = asin(B13 / cos theta) with B13 = (l13 sin b - l23 sin a) / sin(b - a).
    let sa = crate::math::sin(a);
    let sb = crate::math::sin(b);
    let roll_std = k / abs(cos(roll)) * sqrt(2.0 * sb * sb + 2.0 * sa * sa);
    [yaw_std, pitch_std, roll_std]
}

/// The noise-free spots of a pose with the model at the origin.
pub fn pose_spots(
    yaw: f64,
    pitch: f64,
    roll: f64,
    config: &StudyConfig,
) -> Result<[Vector3<f64>; 4], AttitudeError> {
    let b = euler_to_matrix(yaw, pitch, roll);
    screen_spots(
        &b,
        &Vector3::zeros(),
        config.separation_mm,
        &config.geometry,
        config.half_distance_mm,
    )
}

/// (b) Full first-order propagation of the paper's estimator (eqs. 9, 11, 6 with the beam
/// normalisation) through all twelve coordinates at the pose's geometry.
pub fn paper_first_order(
    yaw: f64,
    pitch: f64,
    roll: f64,
    config: &StudyConfig,
) -> Result<AngleStd, AttitudeError> {
    let spots = pose_spots(yaw, pitch, roll, config)?;
    let est = paper_closed_form(
        &SpotFrame::isotropic(spots, config.sigma_mm),
        &config.geometry,
    )?;
    est.std().ok_or(AttitudeError::SingularInformation {
        what: "Euler angles at gimbal lock",
    })
}

/// What is known about where the spots lie along their beams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Screens {
    /// Each spot is anywhere on its beam (the information the optimal estimator uses).
    Unknown,
    /// Each spot is where its beam meets the known screen plane.
    Known,
}

/// (c) The Cramér-Rao bound on yaw, pitch and roll (their covariance, rad^2) for the four spots
/// measured with independent isotropic noise `sigma_mm`, the beams' directions tied to one
/// rotation, their positions free.
///
/// Model: each beam is a line crossing the plane `x = 0` at `(0, y, z)` (two free numbers per
/// beam); its spots are at free positions along it ([`Screens::Unknown`], four more numbers) or
/// where it meets the screens `x = -+h` ([`Screens::Known`]). The rotation is a world-frame
/// rotation vector on the left of `B^T`. The Fisher information `J^T J / sigma^2` of the twelve
/// coordinates is built from central differences and inverted; the rotation block is mapped to
/// Euler angles through the exact Jacobian of [`matrix_to_euler`].
pub fn cramer_rao(
    yaw: f64,
    pitch: f64,
    roll: f64,
    config: &StudyConfig,
    screens: Screens,
) -> Result<Matrix3<f64>, AttitudeError> {
    let b0 = euler_to_matrix(yaw, pitch, roll);
    let spots = pose_spots(yaw, pitch, roll, config)?;
    let [d1, d2] = config.geometry.body_directions();
    let dirs = |b: &Matrix3<f64>| [b.transpose() * d1, b.transpose() * d2];
    let [la, lb] = dirs(&b0);
    for (beam, l) in [(0usize, la), (1, lb)] {
        if abs(l.x) < 1e-6 {
            return Err(AttitudeError::BeamParallelToScreens {
                beam: ["A", "B"][beam],
                x_component: l.x,
            });
        }
    }
    // Where each beam crosses x = 0, and each spot's parameter along its beam.
    let cross = |p: &Vector3<f64>, l: &Vector3<f64>| p - l * (p.x / l.x);
    let (pa, pb) = (cross(&spots[0], &la), cross(&spots[2], &lb));
    let t0 = [
        (spots[0] - pa).dot(&la),
        (spots[1] - pa).dot(&la),
        (spots[2] - pb).dot(&lb),
        (spots[3] - pb).dot(&lb),
    ];
    let h = config.half_distance_mm;
    // x = [w (3), ya, za, yb, zb, t1..t4] (the t's only when the screens are unknown)
    let model = |x: &[f64; 11]| -> [f64; 12] {
        let b = b0 * exp_so3(&Vector3::new(-x[0], -x[1], -x[2]));
        let [la, lb] = dirs(&b);
        let pa = Vector3::new(0.0, x[3], x[4]);
        let pb = Vector3::new(0.0, x[5], x[6]);
        let mut out = [0.0; 12];
        for k in 0..4 {
            let (p, l) = if k < 2 { (pa, la) } else { (pb, lb) };
            let t = match screens {
                Screens::Unknown => x[7 + k],
                // First spot of each beam on screen 1 when the beam points towards screen 2.
                Screens::Known => {
                    let first_on_1 = l.x > 0.0;
                    let on_screen_1 = (k % 2 == 0) == first_on_1;
                    (if on_screen_1 { -h } else { h }) / l.x
                }
            };
            let s = p + l * t;
            out[3 * k..3 * k + 3].copy_from_slice(s.as_slice());
        }
        out
    };
    let mut x0 = [0.0; 11];
    x0[3] = pa.y;
    x0[4] = pa.z;
    x0[5] = pb.y;
    x0[6] = pb.z;
    x0[7..11].copy_from_slice(&t0);
    let n = match screens {
        Screens::Unknown => 11,
        Screens::Known => 7,
    };
    let steps = [
        1e-6, 1e-6, 1e-6, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3,
    ];
    let mut jac = [[0.0; 11]; 12];
    for j in 0..n {
        let (mut xp, mut xm) = (x0, x0);
        xp[j] += steps[j];
        xm[j] -= steps[j];
        let (fp, fm) = (model(&xp), model(&xm));
        for i in 0..12 {
            jac[i][j] = (fp[i] - fm[i]) / (2.0 * steps[j]);
        }
    }
    let w = 1.0 / (config.sigma_mm * config.sigma_mm);
    let cov_w = match screens {
        Screens::Unknown => {
            let mut f = [[0.0; 11]; 11];
            fisher(&jac, w, &mut f);
            let inv = invert_spd(&f).ok_or(AttitudeError::SingularInformation {
                what: "Fisher information (screens unknown)",
            })?;
            top_left(&inv)
        }
        Screens::Known => {
            let mut f = [[0.0; 7]; 7];
            fisher(&jac, w, &mut f);
            let inv = invert_spd(&f).ok_or(AttitudeError::SingularInformation {
                what: "Fisher information (screens known)",
            })?;
            top_left(&inv)
        }
    };
    let e = euler_jacobian(&b0).ok_or(AttitudeError::SingularInformation {
        what: "Euler angles at gimbal lock",
    })?;
    Ok(e * cov_w * e.transpose())
}

fn fisher<const N: usize>(jac: &[[f64; 11]; 12], w: f64, f: &mut [[f64; N]; N]) {
    for a in 0..N {
        for b in 0..N {
            let mut s = 0.0;
            for row in jac {
                s += row[a] * row[b];
            }
            f[a][b] = s * w;
        }
    }
}

fn top_left<const N: usize>(m: &[[f64; N]; N]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

/// Standard deviations on the diagonal of an angle covariance.
pub fn diagonal_std(c: &Matrix3<f64>) -> AngleStd {
    [
        sqrt(c[(0, 0)].max(0.0)),
        sqrt(c[(1, 1)].max(0.0)),
        sqrt(c[(2, 2)].max(0.0)),
    ]
}

/// RMS errors of both estimators in a Monte Carlo run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MonteCarlo {
    /// RMS error of the paper's closed form (rad).
    pub paper: AngleStd,
    /// RMS error of the optimal estimator (rad).
    pub optimal: AngleStd,
    /// Trials in which the paper's method failed (its asin left its domain).
    pub paper_failures: usize,
    /// Trials in which the optimal estimator failed.
    pub optimal_failures: usize,
}

/// (d) Monte Carlo of the paper's and the optimal estimators at a pose: `trials` sets of spots
/// with independent Gaussian noise of `sigma_mm` per coordinate. `standard_normal` must return
/// independent N(0, 1) samples.
pub fn monte_carlo(
    yaw: f64,
    pitch: f64,
    roll: f64,
    config: &StudyConfig,
    trials: usize,
    standard_normal: &mut dyn FnMut() -> f64,
) -> Result<MonteCarlo, AttitudeError> {
    let spots = pose_spots(yaw, pitch, roll, config)?;
    let truth = [yaw, pitch, roll];
    let options = AttitudeOptions {
        geometry: config.geometry,
        method: Method::Optimal,
        ..AttitudeOptions::default()
    };
    let (mut sp, mut so) = ([0.0; 3], [0.0; 3]);
    let (mut np, mut no, mut fp, mut fo) = (0usize, 0usize, 0usize, 0usize);
    for _ in 0..trials {
        let mut noisy = spots;
        for s in &mut noisy {
            for c in 0..3 {
                s[c] += config.sigma_mm * standard_normal();
            }
        }
        let frame = SpotFrame::isotropic(noisy, config.sigma_mm);
        match paper_closed_form(&frame, &config.geometry) {
            Ok(e) => {
                accumulate_errors(&mut sp, &e.angles(), &truth);
                np += 1;
            }
            Err(_) => fp += 1,
        }
        match estimate_attitude(&frame, &options) {
            Ok(e) => {
                accumulate_errors(&mut so, &e.angles(), &truth);
                no += 1;
            }
            Err(_) => fo += 1,
        }
    }
    let rms = |s: [f64; 3], n: usize| {
        let n = n.max(1) as f64;
        [sqrt(s[0] / n), sqrt(s[1] / n), sqrt(s[2] / n)]
    };
    Ok(MonteCarlo {
        paper: rms(sp, np),
        optimal: rms(so, no),
        paper_failures: fp,
        optimal_failures: fo,
    })
}

fn accumulate_errors(acc: &mut [f64; 3], est: &[f64; 3], truth: &[f64; 3]) {
    for i in 0..3 {
        let d = wrap(est[i] - truth[i]);
        acc[i] += d * d;
    }
}

/// An angle difference wrapped to `(-pi, pi]`.
fn wrap(a: f64) -> f64 {
    let mut x = a % (2.0 * PI);
    if x > PI {
        x -= 2.0 * PI;
    } else if x <= -PI {
        x += 2.0 * PI;
    }
    x
}

/// Every analysis at one pose.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseAnalysis {
    /// Yaw, pitch, roll of the pose (rad).
    pub pose: [f64; 3],
    /// (a) the paper's partial derivatives.
    pub paper_partial: AngleStd,
    /// (b) first-order propagation of the paper's estimator.
    pub paper_first_order: AngleStd,
    /// (c) Cramér-Rao bound, screens unknown.
    pub crb_screens_unknown: AngleStd,
    /// (c) Cramér-Rao bound, screens known.
    pub crb_screens_known: AngleStd,
    /// (d) Monte Carlo, if trials were asked for.
    pub monte_carlo: Option<MonteCarlo>,
}

/// Runs (a)-(d) at one pose.
pub fn analyse_pose(
    yaw: f64,
    pitch: f64,
    roll: f64,
    config: &StudyConfig,
    trials: usize,
    standard_normal: &mut dyn FnMut() -> f64,
) -> Result<PoseAnalysis, AttitudeError> {
    Ok(PoseAnalysis {
        pose: [yaw, pitch, roll],
        paper_partial: paper_partial_derivatives(yaw, pitch, roll, config),
        paper_first_order: paper_first_order(yaw, pitch, roll, config)?,
        crb_screens_unknown: diagonal_std(&cramer_rao(yaw, pitch, roll, config, Screens::Unknown)?),
        crb_screens_known: diagonal_std(&cramer_rao(yaw, pitch, roll, config, Screens::Known)?),
        monte_carlo: if trials > 0 {
            Some(monte_carlo(
                yaw,
                pitch,
                roll,
                config,
                trials,
                standard_normal,
            )?)
        } else {
            None
        },
    })
}

/// The pose of a matrix, for callers holding matrices.
pub fn pose_of(b: &Matrix3<f64>) -> [f64; 3] {
    let (y, p, r) = matrix_to_euler(b);
    [y, p, r]
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARCSEC: f64 = PI / 180.0 / 3600.0;
    const DEG: f64 = PI / 180.0;

    #[test]
    fn paper_numbers() {
        let c = StudyConfig::paper();
        let at = paper_partial_derivatives(45.0 * DEG, 30.0 * DEG, 40.0 * DEG, &c);
        // The paper prints 55", 39" and 5": computed 55.21", 39.04" and 4.46".
        assert!(
            (at[0] / ARCSEC - 55.21).abs() < 0.01,
            "yaw {}",
            at[0] / ARCSEC
        );
        assert!(
            (at[1] / ARCSEC - 39.04).abs() < 0.01,
            "pitch {}",
            at[1] / ARCSEC
        );
        assert!(
            (at[2] / ARCSEC - 4.46).abs() < 0.02,
            "roll {}",
            at[2] / ARCSEC
        );
    }

    #[test]
    fn crb_unknown_screens_equals_optimal_covariance_and_known_screens_is_tighter() {
        let c = StudyConfig::paper();
        for pose in [
            [0.0, 0.0, 0.0],
            [45.0, 30.0, 40.0],
            [-45.0, 30.0, -40.0],
            [20.0, -10.0, 5.0],
        ] {
            let [y, p, r] = pose.map(|d| d * DEG);
            let crb = cramer_rao(y, p, r, &c, Screens::Unknown).unwrap();
            let known = cramer_rao(y, p, r, &c, Screens::Known).unwrap();
            let spots = pose_spots(y, p, r, &c).unwrap();
            let est = estimate_attitude(
                &SpotFrame::isotropic(spots, c.sigma_mm),
                &AttitudeOptions::default(),
            )
            .unwrap();
            let reported = est.euler_covariance.unwrap();
            for i in 0..3 {
                assert!(
                    (reported[(i, i)] / crb[(i, i)] - 1.0).abs() < 1e-5,
                    "{pose:?} angle {i}"
                );
                assert!(
                    known[(i, i)] <= crb[(i, i)] * (1.0 + 1e-9),
                    "{pose:?} angle {i}"
                );
            }
        }
    }

    #[test]
    fn wrap_is_principal() {
        assert!((wrap(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!((wrap(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-15);
        assert_eq!(wrap(0.25), 0.25);
    }
}
