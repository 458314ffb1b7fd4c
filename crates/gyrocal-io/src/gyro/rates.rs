//! The reference angular rate the attitude implies, to compare with a gyro's output (the
//! viewer plots the two per axis; Python can do the same).

use gyrocal_core::gyro::AttitudeSample;
use nalgebra::{Rotation3, Vector3};

/// One interval's rate: its mid time (s, the attitude's clock) and the body-frame angular rate
/// (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntervalRate {
    /// Mid time of the interval (s).
    pub t_s: f64,
    /// Body-frame angular rate (rad/s).
    pub rate: Vector3<f64>,
}

/// The body-frame angular rate the attitude implies over each pair of consecutive samples no
/// more than `max_interval_s` apart: with `B` world-to-body, `[w x] = -dB/dt B^T`, so over an
/// interval `B1 B0^T = exp(-[theta x])` and the mean rate is `theta / dt` (exact for a constant
/// rate, whatever its size). Longer intervals (gaps) are left out.
pub fn reference_rates(att: &[AttitudeSample], max_interval_s: f64) -> Vec<IntervalRate> {
    att.windows(2)
        .filter_map(|w| {
            let dt = w[1].t_s - w[0].t_s;
            if !(dt > 0.0 && dt <= max_interval_s) {
                return None;
            }
            let d = w[1].matrix * w[0].matrix.transpose();
            let theta = Rotation3::from_matrix(&d).scaled_axis();
            Some(IntervalRate {
                t_s: 0.5 * (w[0].t_s + w[1].t_s),
                rate: -theta / dt,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    /// A constant body rate `w`: `B(t) = exp(-[w x] t) B0`.
    fn spin(w: Vector3<f64>, n: usize, dt: f64) -> Vec<AttitudeSample> {
        let b0 = *Rotation3::from_euler_angles(0.1, -0.2, 0.3).matrix();
        (0..n)
            .map(|i| {
                let t = i as f64 * dt;
                let r = *Rotation3::from_scaled_axis(-w * t).matrix();
                AttitudeSample {
                    t_s: t,
                    matrix: r * b0,
                    covariance: Matrix3::identity() * 1e-10,
                }
            })
            .collect()
    }

    #[test]
    fn a_constant_rate_is_recovered() {
        let w = Vector3::new(0.3, -0.5, 1.2);
        let att = spin(w, 50, 0.005);
        let r = reference_rates(&att, 0.1);
        assert_eq!(r.len(), 49);
        for x in &r {
            assert!((x.rate - w).norm() < 1e-9, "{:?}", x.rate);
        }
        assert!((r[0].t_s - 0.0025).abs() < 1e-12);
    }

    #[test]
    fn gaps_are_left_out() {
        let mut att = spin(Vector3::new(0.0, 0.0, 0.1), 10, 0.005);
        for a in &mut att[5..] {
            a.t_s += 1.0;
        }
        assert_eq!(reference_rates(&att, 0.1).len(), 8);
    }
}
