//! Monte Carlo of the attitude estimators at the centre and the corners of the paper's range
//! (yaw +-45 deg, pitch +-30 deg, roll +-40 deg; alpha = 5 deg, beta = -5 deg; screens at
//! x = +-3500 mm; 0.1 mm isotropic noise on every spot coordinate).
//!
//! Checks, per pose and angle, with 20 000 seeded trials:
//! - the optimal estimator's RMS error is within 5 % of the Cramer-Rao bound;
//! - its reported standard deviation (square root of the mean reported variance) is within 10 %
//!   of the Monte Carlo spread;
//! - the paper's closed form's propagated standard deviation matches its own spread within
//!   10 %, and its RMS error is not below the bound;
//! - the mean chi-square of the optimal fit is 1 (its one degree of freedom) within 5 %;
//! - the reported origin standard deviation is within 10 % of the origin's spread.
//!
//! With N = 20 000 the relative standard error of a sample standard deviation is
//! 1 / sqrt(2 N) = 0.5 %, so the 5 % and 10 % limits are 10 and 20 standard errors wide; an
//! estimator 5 % off the bound would fail by a wide margin.
//!
//! The Cramer-Rao bound is computed here independently of the library's estimators and
//! Jacobians: the twelve spot coordinates are modelled as functions of eleven parameters (the
//! three Euler angles of eq. 2, retyped below from the paper; for each beam two transverse
//! offsets of its line and the two spots' positions along it), the 12 x 11 Jacobian is taken
//! by central differences, the Fisher information is `J^T J / sigma^2`, and the bound is the
//! angle block of its inverse (the free line offsets and positions along the beams are
//! nuisance parameters). The library's reported covariance at the noise-free spots must equal
//! this bound.

use gyrocal_core::attitude::{
    AttitudeOptions, BeamGeometry, Method, SpotFrame, estimate_attitude, estimate_position,
    screen_spots,
};
use nalgebra::{Matrix3, SMatrix, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use std::f64::consts::PI;

const DEG: f64 = PI / 180.0;
const SIGMA: f64 = 0.1;
const TRIALS: usize = 20_000;
const SEPARATION: f64 = 100.0;

/// Eq. (2) as printed, retyped (independent of the library's `euler_to_matrix`).
fn eq2(psi: f64, theta: f64, gamma: f64) -> Matrix3<f64> {
    let (sp, cp, st, ct, sg, cg) = (
        psi.sin(),
        psi.cos(),
        theta.sin(),
        theta.cos(),
        gamma.sin(),
        gamma.cos(),
    );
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

fn body_dirs() -> [Vector3<f64>; 2] {
    [
        Vector3::new((5.0 * DEG).cos(), (5.0 * DEG).sin(), 0.0),
        Vector3::new((-5.0 * DEG).cos(), (-5.0 * DEG).sin(), 0.0),
    ]
}

/// Cramer-Rao bound of (yaw, pitch, roll) for the spot model with free line offsets.
fn cramer_rao(angles: [f64; 3], spots: &[Vector3<f64>; 4]) -> Matrix3<f64> {
    let d = body_dirs();
    let b0 = eq2(angles[0], angles[1], angles[2]);
    // Per beam: a point on the true line, a transverse basis, the spots' true parameters.
    let mut base = [(
        Vector3::zeros(),
        Vector3::zeros(),
        Vector3::zeros(),
        [0.0; 2],
    ); 2];
    for i in 0..2 {
        let l = b0.transpose() * d[i];
        let c = spots[2 * i];
        let u = l.cross(&Vector3::z()).normalize();
        let v = l.cross(&u);
        let s = [0.0, (spots[2 * i + 1] - c).dot(&l)];
        base[i] = (c, u, v, s);
    }
    let model = |p: &[f64; 11]| -> [f64; 12] {
        let b = eq2(p[0], p[1], p[2]);
        let mut out = [0.0; 12];
        for i in 0..2 {
            let (c, u, v, _) = base[i];
            let l = b.transpose() * d[i];
            let q = c + u * p[3 + 4 * i] + v * p[4 + 4 * i];
            for k in 0..2 {
                let x = q + l * p[5 + 4 * i + k];
                for j in 0..3 {
                    out[6 * i + 3 * k + j] = x[j];
                }
            }
        }
        out
    };
    let mut p0 = [0.0; 11];
    p0[..3].copy_from_slice(&angles);
    for i in 0..2 {
        p0[5 + 4 * i] = base[i].3[0];
        p0[6 + 4 * i] = base[i].3[1];
    }
    let mut jac = SMatrix::<f64, 12, 11>::zeros();
    for c in 0..11 {
        let h = if c < 3 { 1e-6 } else { 1e-3 };
        let (mut pp, mut pm) = (p0, p0);
        pp[c] += h;
        pm[c] -= h;
        let (fp, fm) = (model(&pp), model(&pm));
        for r in 0..12 {
            jac[(r, c)] = (fp[r] - fm[r]) / (2.0 * h);
        }
    }
    let fisher = jac.transpose() * jac / (SIGMA * SIGMA);
    let inv = fisher
        .cholesky()
        .expect("Fisher information is positive definite")
        .inverse();
    inv.fixed_view::<3, 3>(0, 0).into()
}

#[derive(Default)]
struct Stats {
    sum: [f64; 3],
    sum2: [f64; 3],
    reported: [f64; 3],
    n: usize,
}

impl Stats {
    fn add(&mut self, err: [f64; 3], var: [f64; 3]) {
        for i in 0..3 {
            self.sum[i] += err[i];
            self.sum2[i] += err[i] * err[i];
            self.reported[i] += var[i];
        }
        self.n += 1;
    }
    fn rms(&self, i: usize) -> f64 {
        (self.sum2[i] / self.n as f64).sqrt()
    }
    fn spread(&self, i: usize) -> f64 {
        let n = self.n as f64;
        let m = self.sum[i] / n;
        ((self.sum2[i] - n * m * m) / (n - 1.0)).sqrt()
    }
    fn reported(&self, i: usize) -> f64 {
        (self.reported[i] / self.n as f64).sqrt()
    }
}

fn diag(m: &Matrix3<f64>) -> [f64; 3] {
    [m[(0, 0)], m[(1, 1)], m[(2, 2)]]
}

fn wrap(a: f64) -> f64 {
    let a = a.rem_euclid(2.0 * PI);
    if a > PI { a - 2.0 * PI } else { a }
}

#[test]
fn estimators_against_the_cramer_rao_bound() {
    let mut poses = vec![[0.0; 3]];
    for sy in [-1.0, 1.0] {
        for sp in [-1.0, 1.0] {
            for sr in [-1.0, 1.0] {
                poses.push([45.0 * DEG * sy, 30.0 * DEG * sp, 40.0 * DEG * sr]);
            }
        }
    }
    let geometry = BeamGeometry::paper();
    let opt = AttitudeOptions::default();
    let paper = AttitudeOptions {
        method: Method::Paper,
        ..opt
    };
    let origin = Vector3::new(0.0, 0.0, 0.0);
    let arcsec = 180.0 * 3600.0 / PI;
    let mut rng = StdRng::seed_from_u64(2007);
    let names = ["yaw", "pitch", "roll"];
    let mut failures = Vec::new();
    println!(
        "pose (deg)      angle  CRB(\")  opt RMS/CRB  opt rep/spread  paper RMS/CRB  paper rep/spread"
    );
    for angles in &poses {
        let b = eq2(angles[0], angles[1], angles[2]);
        let truth = screen_spots(&b, &origin, SEPARATION, &geometry, 3500.0).unwrap();
        let crb = cramer_rao(*angles, &truth);
        // At the noise-free spots the reported covariance is the inverse Fisher information.
        let exact = estimate_attitude(&SpotFrame::isotropic(truth, SIGMA), &opt).unwrap();
        let rep = exact.euler_covariance.unwrap();
        assert!(
            (rep - crb).amax() < 1e-6 * crb.amax(),
            "reported {rep} vs CRB {crb}"
        );

        let (mut so, mut sp) = (Stats::default(), Stats::default());
        let mut pos = Stats::default();
        let mut chi2 = 0.0;
        for _ in 0..TRIALS {
            let mut spots = truth;
            for s in &mut spots {
                for j in 0..3 {
                    s[j] += SIGMA * rng.sample::<f64, _>(StandardNormal);
                }
            }
            let f = SpotFrame::isotropic(spots, SIGMA);
            let e = estimate_attitude(&f, &opt).unwrap();
            let err = [
                wrap(e.yaw - angles[0]),
                e.pitch - angles[1],
                wrap(e.roll - angles[2]),
            ];
            so.add(err, diag(&e.euler_covariance.unwrap()));
            chi2 += e.chi2;
            let p = estimate_position(&f, &e, &geometry, None).unwrap();
            let oe = p.origin - origin;
            pos.add([oe.x, oe.y, oe.z], diag(&p.origin_covariance));
            let e = estimate_attitude(&f, &paper).unwrap();
            let err = [
                wrap(e.yaw - angles[0]),
                e.pitch - angles[1],
                wrap(e.roll - angles[2]),
            ];
            sp.add(err, diag(&e.euler_covariance.unwrap()));
        }
        let chi2 = chi2 / TRIALS as f64;
        for i in 0..3 {
            let bound = crb[(i, i)].sqrt();
            let r_opt = so.rms(i) / bound;
            let c_opt = so.reported(i) / so.spread(i);
            let r_pap = sp.rms(i) / bound;
            let c_pap = sp.reported(i) / sp.spread(i);
            println!(
                "{:>4.0} {:>4.0} {:>4.0}  {:<5}  {:>6.2}  {:>11.4}  {:>14.4}  {:>13.3}  {:>16.4}",
                angles[0] / DEG,
                angles[1] / DEG,
                angles[2] / DEG,
                names[i],
                bound * arcsec,
                r_opt,
                c_opt,
                r_pap,
                c_pap
            );
            if (r_opt - 1.0).abs() > 0.05 {
                failures.push(format!(
                    "{angles:?} {}: optimal RMS/CRB = {r_opt}",
                    names[i]
                ));
            }
            if (c_opt - 1.0).abs() > 0.10 {
                failures.push(format!(
                    "{angles:?} {}: optimal reported/spread = {c_opt}",
                    names[i]
                ));
            }
            if (c_pap - 1.0).abs() > 0.10 {
                failures.push(format!(
                    "{angles:?} {}: paper reported/spread = {c_pap}",
                    names[i]
                ));
            }
            if r_pap < 0.95 {
                failures.push(format!(
                    "{angles:?} {}: paper beats the bound, RMS/CRB = {r_pap}",
                    names[i]
                ));
            }
            let c_pos = pos.reported(i) / pos.spread(i);
            if (c_pos - 1.0).abs() > 0.10 {
                failures.push(format!("{angles:?} origin {i}: reported/spread = {c_pos}"));
            }
        }
        println!(
            "                 mean chi2 {chi2:.4}; origin std (mm) reported/spread: {:.3}/{:.3} {:.3}/{:.3} {:.3}/{:.3}",
            pos.reported(0),
            pos.spread(0),
            pos.reported(1),
            pos.spread(1),
            pos.reported(2),
            pos.spread(2)
        );
        if (chi2 - 1.0).abs() > 0.05 {
            failures.push(format!("{angles:?}: mean chi2 = {chi2}"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
