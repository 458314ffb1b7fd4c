//! The model's motion: a smooth irregular rotation and sway, sums of sinusoids ([`Motion`])
//! drawn from [`MotionOptions`] and evaluated analytically at any time ([`Motion::state`]), so
//! that the truth holds the exact attitude, body rate and position of every frame and gyro
//! sample.

use crate::options::MotionOptions;
use gyrocal_core::attitude::euler_to_matrix;
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// One sinusoid, `amplitude sin(2 pi frequency_hz t + phase_rad)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Term {
    /// Amplitude (rad or mm).
    pub amplitude: f64,
    /// Frequency (Hz).
    pub frequency_hz: f64,
    /// Phase (rad).
    pub phase_rad: f64,
}

fn sum_terms(terms: &[Term], t: f64) -> (f64, f64) {
    let tau = std::f64::consts::TAU;
    terms.iter().fold((0.0, 0.0), |(v, d), k| {
        let w = tau * k.frequency_hz;
        let a = w * t + k.phase_rad;
        (v + k.amplitude * a.sin(), d + k.amplitude * w * a.cos())
    })
}

/// The model's motion: yaw, pitch, roll and each coordinate of the origin are sums of
/// sinusoids (time `t` in seconds on the camera clock, from the first frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    /// Terms of yaw, pitch and roll (rad).
    pub angles: [Vec<Term>; 3],
    /// Terms of the origin's x, y and z offsets from `centre_mm` (mm).
    pub position: [Vec<Term>; 3],
    /// Mean position of the origin (mm).
    pub centre_mm: [f64; 3],
}

/// The model's state at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionState {
    /// Yaw, pitch, roll (rad), eq. (2).
    pub angles: [f64; 3],
    /// Their time derivatives (rad/s).
    pub angle_rates: [f64; 3],
    /// World-to-body matrix `B` (eq. 2).
    pub matrix: Matrix3<f64>,
    /// Angular rate in body axes (rad/s): `[w x] = -dB/dt B^T`, what an ideal gyro measures.
    pub rate_body: Vector3<f64>,
    /// The body origin in {W} (mm).
    pub origin: Vector3<f64>,
    /// Its velocity (mm/s).
    pub velocity: Vector3<f64>,
}

impl Motion {
    /// A random motion: per angle and axis, `terms` sinusoids with frequencies uniform in
    /// `[min_hz, max_hz]`, phases uniform, amplitudes uniform in `[0.5, 1]` scaled so that
    /// they sum to the range (which bounds the motion).
    pub fn random(options: &MotionOptions, rng: &mut impl Rng) -> Motion {
        let mut draw = |range: f64| -> Vec<Term> {
            let mut terms: Vec<Term> = (0..options.terms)
                .map(|_| Term {
                    amplitude: rng.random_range(0.5..=1.0),
                    frequency_hz: if options.max_hz > options.min_hz {
                        rng.random_range(options.min_hz..options.max_hz)
                    } else {
                        options.min_hz
                    },
                    phase_rad: rng.random_range(0.0..std::f64::consts::TAU),
                })
                .collect();
            let total: f64 = terms.iter().map(|t| t.amplitude).sum();
            for t in &mut terms {
                t.amplitude *= range / total;
            }
            terms
        };
        let angles = [
            draw(options.yaw_rad),
            draw(options.pitch_rad),
            draw(options.roll_rad),
        ];
        let position = [
            draw(options.sway_mm),
            draw(options.sway_mm),
            draw(options.sway_mm),
        ];
        Motion {
            angles,
            position,
            centre_mm: options.centre_mm,
        }
    }

    /// The state at time `t` (s).
    pub fn state(&self, t: f64) -> MotionState {
        let mut a = [0.0; 3];
        let mut da = [0.0; 3];
        for k in 0..3 {
            (a[k], da[k]) = sum_terms(&self.angles[k], t);
        }
        let mut o = Vector3::from(self.centre_mm);
        let mut v = Vector3::zeros();
        for k in 0..3 {
            let (p, dp) = sum_terms(&self.position[k], t);
            o[k] += p;
            v[k] = dp;
        }
        let [yaw, pitch, roll] = a;
        let matrix = euler_to_matrix(yaw, pitch, roll);
        // B^T = Rz(yaw) Rx(pitch) Ry(-roll) (docs/conventions.md); with R = B^T,
        // R^T dR/dt = [w x] gives w = Ry(-roll)^T (Rx(pitch)^T yaw' z + pitch' x) - roll' y.
        let ry: Matrix3<f64> = *Rotation3::from_axis_angle(&Vector3::y_axis(), -roll).matrix();
        let rx: Matrix3<f64> = *Rotation3::from_axis_angle(&Vector3::x_axis(), pitch).matrix();
        let rate_body = ry.transpose()
            * (rx.transpose() * Vector3::z() * da[0] + Vector3::x() * da[1])
            - Vector3::y() * da[2];
        MotionState {
            angles: a,
            angle_rates: da,
            matrix,
            rate_body,
            origin: o,
            velocity: v,
        }
    }
}

/// The elements of a vector, as the truth and the gyro samples store them.
pub(crate) fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}
