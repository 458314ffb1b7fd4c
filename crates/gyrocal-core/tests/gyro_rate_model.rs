//! The rate model's further terms (IEEE Std 952 and 1431): the scale factors' asymmetry and
//! nonlinearity and the g-squared sensitivity. Each is recovered from a gyro that has it, leaves
//! a bias in the other parameters when it is present but not estimated, and is reported as
//! poorly separated when the motion cannot tell it from the others.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::gyro::{
    AttitudeSample, G2_PRODUCTS, GyroError, GyroFit, GyroFitOptions, GyroModel, GyroSample,
    N_PARAMS, PARAMETER_NAMES, Terms, asymmetry_index, calibrate_gyro, g2_index, k_index,
    nonlinearity_cubic_index, nonlinearity_quadratic_index,
};
use gyrocal_test_support::gyro::{
    nse, periodic_motion_options, scenario, scenario_along, tactical,
};
use nalgebra::{Matrix3, SMatrix, Vector3};

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG / 3600.0;
const G0: f64 = 9.80665;

/// A MEMS gyro's rate-model terms on top of the tactical gyro: asymmetries (`2 A / K`) of 1000 to
/// 2000 ppm, quadratic nonlinearities of 8 to 10 ppm per deg/s and cubic ones of 0.1 to 0.15 ppm
/// per (deg/s)^2 (a few hundred to a thousand ppm at the swing's 40 deg/s), g-squared terms of 20
/// to 60 deg/h/g^2.
fn mems_rate_terms() -> GyroModel {
    let t = tactical();
    let per_deg_s = 1e-6 / DEG;
    let per_deg_s2 = 1e-6 / (DEG * DEG);
    let d = [
        [30.0, -20.0, 40.0, -25.0, 35.0],
        [-40.0, 25.0, -30.0, 45.0, -20.0],
        [20.0, 50.0, 25.0, -35.0, 60.0],
    ];
    GyroModel {
        asymmetry: Vector3::new(500e-6, -700e-6, 1000e-6),
        nonlinearity_quadratic: Vector3::new(10.0, -10.0, 8.0) * per_deg_s,
        nonlinearity_cubic: Vector3::new(-0.1, 0.15, 0.1) * per_deg_s2,
        g_squared: SMatrix::<f64, 3, G2_PRODUCTS>::from_fn(|i, p| d[i][p] * DEG_H / (G0 * G0)),
        ..t
    }
}

fn options(terms: Terms, arw: f64) -> GyroFitOptions {
    GyroFitOptions {
        terms,
        rate_noise_psd: Some(arw * arw),
        ..periodic_motion_options()
    }
}

/// The largest error of the free parameters in units of their standard deviation.
fn worst_z(fit: &GyroFit, truth: &GyroModel) -> (f64, &'static str) {
    worst_z_over(fit, truth, &fit.std().to_vector())
}

/// [`worst_z`] in units of the fit's covariance model alone, before its check of the
/// residuals' frame-to-frame correlation grew it (`GyroFit::autocorrelation`): a left-out
/// term's misfit is correlated in time, and the check takes part of it for correlated attitude
/// errors.
fn worst_z_of_the_model(fit: &GyroFit, truth: &GyroModel) -> (f64, &'static str) {
    let grown = fit.autocorrelation.expect("the check's factors");
    let sd = fit.std().to_vector().component_div(&grown);
    worst_z_over(fit, truth, &sd)
}

fn worst_z_over(
    fit: &GyroFit,
    truth: &GyroModel,
    sd: &nalgebra::SVector<f64, N_PARAMS>,
) -> (f64, &'static str) {
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    (0..N_PARAMS)
        .filter(|&p| fit.terms.free(p))
        .map(|p| ((e[p] / sd[p]).abs(), PARAMETER_NAMES[p]))
        .fold((0.0, ""), |a, b| if b.0 > a.0 { b } else { a })
}

#[test]
fn the_rate_model_is_recovered_within_its_uncertainty() {
    let truth = mems_rate_terms();
    let arw = 0.05 * DEG / 60.0;
    let s = scenario(&truth, 120.0, 5.0 / 3600.0 * DEG, arw, 21, 100.0, 400.0);
    let fit = calibrate_gyro(&s.att, &s.gyro, &options(Terms::RATE_MODEL, arw)).unwrap();
    assert_eq!(fit.terms.count(), 46);
    let (z, name) = worst_z(&fit, &truth);
    assert!(z < 4.5, "worst parameter {name} at {z:.2} sigma");
    let n = nse(&fit, &truth);
    // chi-square with 46 degrees of freedom: 99.9 % below 81.4.
    assert!(n < 81.4, "NSE {n}");
    let per_dof = fit.chi2 / fit.dof as f64;
    assert!((0.98..1.02).contains(&per_dof), "chi2/dof {per_dof}");
    // The asymmetry and nonlinearity are resolved on this motion, and of the g-squared
    // products the one the swing separates, `fx fy`.
    let std = fit.std();
    for i in 0..3 {
        for (name, value, sd) in [
            ("asymmetry", truth.asymmetry[i], std.asymmetry[i]),
            (
                "quadratic",
                truth.nonlinearity_quadratic[i],
                std.nonlinearity_quadratic[i],
            ),
            (
                "cubic",
                truth.nonlinearity_cubic[i],
                std.nonlinearity_cubic[i],
            ),
        ] {
            assert!(value.abs() > 5.0 * sd, "{name} {i}: {value:e} +- {sd:e}");
        }
    }
    // The range it holds over: the swing's rates (about 50, 40 and 30 deg/s at most) and tilts
    // (up to 35 deg: the specific force's x and y up to half a g), in both signs.
    let range = fit.range.unwrap();
    for i in 0..3 {
        let [lo, hi] = range.rate_rad_s[i].map(f64::to_degrees);
        assert!(
            lo < -20.0 && hi > 20.0 && lo > -80.0 && hi < 80.0,
            "{i}: {lo} {hi}"
        );
        let [lo, hi] = range.force_m_s2[i].map(|f| f / G0);
        assert!(lo >= -1.0 && hi <= 1.0 && hi - lo > 0.1, "{i}: {lo} {hi} g");
    }
    for i in 0..3 {
        let (value, sd) = (truth.g_squared[(i, 2)], std.g_squared[(i, 2)]);
        assert!(value.abs() > 5.0 * sd, "D{}xy: {value:e} +- {sd:e}", i + 1);
    }
}

#[test]
fn noise_free_data_give_the_rate_model_exactly() {
    // Tiny noise: what is left is the integration's own error and the Jacobian's ppm-level
    // approximation, which changes the path of the iteration but not its end.
    let truth = mems_rate_terms();
    let s = scenario(&truth, 30.0, 1e-9, 1e-10, 5, 100.0, 400.0);
    let o = GyroFitOptions {
        terms: Terms::RATE_MODEL,
        ..GyroFitOptions::default()
    };
    let fit = calibrate_gyro(&s.att, &s.gyro, &o).unwrap();
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    for i in 0..3 {
        let k = e[k_index(i, i)];
        assert!(k.abs() < 5e-8, "scale factor {i}: {k:e}");
        let a = e[asymmetry_index(i)];
        assert!(a.abs() < 5e-8, "asymmetry {i}: {a:e}");
        let q = e[nonlinearity_quadratic_index(i)];
        assert!(q.abs() < 1e-7, "quadratic {i}: {q:e}");
        let c = e[nonlinearity_cubic_index(i)];
        assert!(c.abs() < 1e-7, "cubic {i}: {c:e}");
    }
}

#[test]
fn each_term_left_out_biases_the_others() {
    let arw = 0.05 * DEG / 60.0;
    let tac = tactical();
    let full = mems_rate_terms();
    // One gyro per term, the others absent; each fitted with the static model.
    let cases = [
        (
            "asymmetry",
            GyroModel {
                asymmetry: full.asymmetry,
                ..tac
            },
        ),
        (
            "nonlinearity",
            GyroModel {
                nonlinearity_quadratic: full.nonlinearity_quadratic,
                nonlinearity_cubic: full.nonlinearity_cubic,
                ..tac
            },
        ),
        (
            "G2",
            GyroModel {
                g_squared: full.g_squared,
                ..tac
            },
        ),
    ];
    for (seed, (term, truth)) in cases.into_iter().enumerate() {
        let s = scenario(
            &truth,
            60.0,
            5.0 / 3600.0 * DEG,
            arw,
            30 + seed as u64,
            100.0,
            400.0,
        );
        let mut with = Terms::STATIC;
        assert!(with.set(term));
        let good = calibrate_gyro(&s.att, &s.gyro, &options(with, arw)).unwrap();
        let (z, name) = worst_z(&good, &truth);
        assert!(z < 4.5, "{term} estimated: {name} at {z:.2} sigma");
        let left_out = calibrate_gyro(&s.att, &s.gyro, &options(Terms::STATIC, arw)).unwrap();
        let (z, name) = worst_z_of_the_model(&left_out, &truth);
        assert!(
            z > 5.0,
            "{term} left out: the worst, {name}, only {z:.2} sigma off"
        );
        // The misfit shows: the chi-square at the true rate noise is above its degrees of
        // freedom by many times its scatter (sqrt(2 / dof), 0.005 here).
        let per_dof = left_out.chi2 / left_out.dof as f64;
        assert!(per_dof > 1.02, "{term} left out: chi2/dof {per_dof}");
    }
}

/// A swing about the vertical with small tilts (`tilt_deg`).
fn narrow_motion(
    truth: &GyroModel,
    tilt_deg: f64,
    seconds: f64,
    seed: u64,
) -> (Vec<AttitudeSample>, Vec<GyroSample>) {
    let w = 2.0 * std::f64::consts::PI;
    let attitude = |t: f64| {
        let yaw = 30.0 * DEG * (w * 0.11 * t).sin() + 12.0 * DEG * (w * 0.37 * t + 1.0).sin();
        let pitch = tilt_deg * DEG * ((w * 0.13 * t + 0.5).sin() + 0.4 * (w * 0.41 * t).sin());
        let roll = tilt_deg * DEG * ((w * 0.07 * t + 2.0).sin() + 0.4 * (w * 0.29 * t).sin());
        euler_to_matrix(yaw, pitch, roll)
    };
    samples(truth, &attitude, seconds, seed)
}

/// The attitude (100 Hz, 5 arcsec of noise) and gyro samples (400 Hz, 0.05 deg/sqrt(h)) of
/// `truth` along `attitude` (world-to-body matrix at time `t`).
fn samples(
    truth: &GyroModel,
    attitude: &dyn Fn(f64) -> Matrix3<f64>,
    seconds: f64,
    seed: u64,
) -> (Vec<AttitudeSample>, Vec<GyroSample>) {
    let arw = 0.05 * DEG / 60.0;
    let s = scenario_along(
        attitude,
        truth,
        seconds,
        5.0 / 3600.0 * DEG,
        arw,
        seed,
        100.0,
        400.0,
    );
    (s.att, s.gyro)
}

/// The names of the estimated parameters the fit calls poorly separated.
fn poor(fit: &GyroFit) -> Vec<&'static str> {
    fit.poorly_separated()
        .map(|(p, _)| PARAMETER_NAMES[p])
        .collect()
}

#[test]
fn the_g_terms_poorly_separated_by_the_tilts_are_named() {
    let truth = tactical();
    let arw = 0.05 * DEG / 60.0;
    // The paper's tilts (20 to 30 deg). In a 1-g field the bias and the g-sensitivity to f_z
    // differ by the tilts' `1 - cos` alone: those two are poorly separated, the rest not.
    let s = scenario(&truth, 60.0, 5.0 / 3600.0 * DEG, arw, 41, 100.0, 400.0);
    let fit = calibrate_gyro(&s.att, &s.gyro, &options(Terms::STATIC, arw)).unwrap();
    assert_eq!(poor(&fit), ["b1", "b2", "b3", "G13", "G23", "G33"]);
    for i in 0..3 {
        let (q, rho) = fit.most_correlated(9 + i).unwrap();
        assert_eq!(PARAMETER_NAMES[q], ["G13", "G23", "G33"][i]);
        assert!(rho.abs() > 0.99, "{rho}");
    }
    // With the g-squared term, its squares and its products with f_z mimic the bias and the
    // g-sensitivity; of its products only `fx fy` is told apart.
    let g2 = Terms {
        g_squared: true,
        ..Terms::STATIC
    };
    let wide = calibrate_gyro(&s.att, &s.gyro, &options(g2, arw)).unwrap();
    let poor_wide = poor(&wide);
    for i in 0..3 {
        for p in 0..G2_PRODUCTS {
            let name = PARAMETER_NAMES[g2_index(i, p)];
            assert_eq!(poor_wide.contains(&name), p != 2, "{name}: {poor_wide:?}");
        }
    }
    // Tilts of 10 deg: `fx fy` is as well separated as before, but its standard deviation grows
    // as the square of the tilts shrink; at 5 deg the bias, the g-sensitivity to f_z and the
    // squares are no longer told apart at all, and the fit refuses.
    let o = GyroFitOptions {
        terms: g2,
        ..periodic_motion_options()
    };
    let (att, gyro) = narrow_motion(&truth, 10.0, 60.0, 42);
    let narrow = calibrate_gyro(&att, &gyro, &o).unwrap();
    for i in 0..3 {
        let p = g2_index(i, 2);
        assert!(
            narrow.separation.unwrap()[p] > 0.5,
            "{:?}",
            narrow.separation
        );
        let ratio = narrow.covariance[(p, p)].sqrt() / wide.covariance[(p, p)].sqrt();
        assert!(
            ratio > 3.0,
            "{} std only {ratio:.2} times the wide tilts'",
            PARAMETER_NAMES[p]
        );
    }
    let (att, gyro) = narrow_motion(&truth, 5.0, 60.0, 43);
    match calibrate_gyro(&att, &gyro, &o) {
        Err(GyroError::NotObservable { parameter, .. }) => {
            assert!(
                ["b", "G", "D"].iter().any(|p| parameter.starts_with(p)),
                "{parameter}"
            )
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_rate_of_one_sign_cannot_separate_the_asymmetry() {
    // The model turning one way about z (20 deg/s with a wobble of 12 deg/s): on that axis
    // `|w| = w`, and the asymmetry is the scale factor.
    let truth = tactical();
    let w = 2.0 * std::f64::consts::PI;
    let attitude = |t: f64| {
        let yaw = 20.0 * DEG * t + 5.0 * DEG * (w * 0.37 * t).sin();
        let pitch = 5.0 * DEG * (w * 0.13 * t + 0.5).sin();
        let roll = 5.0 * DEG * (w * 0.07 * t + 2.0).sin();
        euler_to_matrix(yaw, pitch, roll)
    };
    let (att, gyro) = samples(&truth, &attitude, 60.0, 51);
    let terms = Terms {
        asymmetry: true,
        g_sensitivity: false,
        ..Terms::STATIC
    };
    let o = GyroFitOptions {
        terms,
        ..periodic_motion_options()
    };
    match calibrate_gyro(&att, &gyro, &o) {
        Err(GyroError::NotObservable { parameter, .. }) => assert_eq!(parameter, "A3"),
        other => panic!("{other:?}"),
    }
}
