//! The gyro fit's start from the data: outputs in any unit (counts, volts, deg/s), mirrored and
//! swapped axes, clocks seconds apart, are calibrated as well as the same gyro in rad/s; what
//! cannot be trusted (no correlation, no overlap, an offset a periodic motion makes ambiguous)
//! is an error.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::gyro::{
    AttitudeSample, GyroError, GyroFit, GyroFitOptions, GyroModel, GyroSample, N_PARAMS,
    PARAMETER_NAMES, TIME_OFFSET_INDEX, Terms, calibrate_gyro,
};
use gyrocal_test_support::gyro::{Scenario, nse, scenario, tactical};
use nalgebra::{Matrix3, Vector3};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// The gyro's output through `a` and offset by `c` (a unit, a mounting), and its samples'
/// times moved by `shift` (its clock started elsewhere).
fn through(s: &Scenario, a: &Matrix3<f64>, c: &Vector3<f64>, shift: f64) -> Vec<GyroSample> {
    s.gyro
        .iter()
        .map(|g| GyroSample {
            t_s: g.t_s + shift,
            raw: a * g.raw + c,
            invalid: g.invalid,
        })
        .collect()
}

/// The model of that output: `K' = A K`, `b' = A b + c`, `G' = A G`, the offset less `shift`.
fn model_through(m: &GyroModel, a: &Matrix3<f64>, c: &Vector3<f64>, shift: f64) -> GyroModel {
    GyroModel {
        k: a * m.k,
        bias: a * m.bias + c,
        g_sensitivity: a * m.g_sensitivity,
        time_offset_s: m.time_offset_s - shift,
        bias_rate: a * m.bias_rate,
        bias_quadratic: a * m.bias_quadratic,
        bias_epoch_s: m.bias_epoch_s + shift,
        // Models without the rate terms, which `A` would mix across the axes.
        ..GyroModel::IDEAL
    }
}

/// Every free parameter within 5 of its standard deviations.
fn assert_within(fit: &GyroFit, truth: &GyroModel, case: &str) {
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    let sd = fit.std().to_vector();
    for p in (0..N_PARAMS).filter(|&p| fit.terms.free(p)) {
        assert!(
            (e[p] / sd[p]).abs() < 5.0,
            "{case}: {} off by {:.2} sigma ({} vs {})",
            PARAMETER_NAMES[p],
            e[p] / sd[p],
            fit.model.to_vector()[p],
            truth.to_vector()[p]
        );
    }
}

/// [`assert_within`], and the NSE of 22 parameters below its 99.9 % point.
fn assert_recovers(fit: &GyroFit, truth: &GyroModel, case: &str) {
    assert_within(fit, truth, case);
    let n = nse(fit, truth);
    assert!(n < 48.3, "{case}: NSE {n}");
}

fn run(clock: f64) -> (GyroModel, Scenario) {
    let truth = GyroModel {
        time_offset_s: clock,
        ..tactical()
    };
    let arw = 0.05 * DEG / 60.0;
    (
        truth,
        scenario(&truth, 30.0, 5.0 / 3600.0 * DEG, arw, 11, 100.0, 400.0),
    )
}

#[test]
fn any_unit_sign_axis_order_and_clock_is_found() {
    let counts = 131.0 / DEG; // a MEMS part's counts per rad/s
    let volts = 0.0067 / DEG; // 6.7 mV per deg/s
    let swap = Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let flip_z = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
    let cases: [(&str, Matrix3<f64>, Vector3<f64>, f64); 9] = [
        (
            "counts",
            Matrix3::identity() * counts,
            Vector3::new(3.0, -2.0, 5.0),
            0.0,
        ),
        ("x 0.1", Matrix3::identity() * 0.1, Vector3::zeros(), 0.0),
        ("x 500", Matrix3::identity() * 500.0, Vector3::zeros(), 0.0),
        ("x 1e6", Matrix3::identity() * 1e6, Vector3::zeros(), 0.0),
        ("x and y swapped", swap, Vector3::zeros(), 0.0),
        ("z mirrored", flip_z, Vector3::zeros(), 0.0),
        (
            "output negated",
            -Matrix3::identity(),
            Vector3::zeros(),
            0.0,
        ),
        (
            "volts about 2.5 V, 1 s apart",
            Matrix3::identity() * volts,
            Vector3::repeat(2.5),
            -1.0,
        ),
        (
            "deg/s with y mirrored, 1000 s apart",
            Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0)) / DEG,
            Vector3::zeros(),
            1000.0,
        ),
    ];
    let (truth, s) = run(0.0123);
    for (case, a, c, shift) in cases {
        let gyro = through(&s, &a, &c, shift);
        let fit = calibrate_gyro(&s.att, &gyro, &GyroFitOptions::default())
            .unwrap_or_else(|e| panic!("{case}: {e}"));
        assert_recovers(&fit, &model_through(&truth, &a, &c, shift), case);
    }
}

#[test]
fn a_16_bit_gyro_in_counts_mirrored_with_a_distant_clock_is_calibrated_as_in_rad_s() {
    // 131 counts per deg/s in 16 bits (+-250 deg/s), the y axis mirrored, 2.3 s between the
    // clocks: its output rounded to whole counts.
    let (truth, s) = run(2.3);
    let a = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0)) * (131.0 / DEG);
    let c = Vector3::new(12.0, -7.0, 3.0);
    let mut gyro = through(&s, &a, &c, 0.0);
    for g in &mut gyro {
        g.raw = g.raw.map(|v| v.round());
        g.invalid = g.raw.iter().any(|v| v.abs() > 32767.0);
    }
    let counts = calibrate_gyro(&s.att, &gyro, &GyroFitOptions::default()).unwrap();
    let rad_s = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
    // Both within their uncertainty of the truth...
    let counts_truth = model_through(&truth, &a, &c, 0.0);
    assert_within(&counts, &counts_truth, "16-bit counts");
    assert_within(&rad_s, &truth, "rad/s");
    // ...and the same calibration: the counts' estimate, taken back to rad/s, within half a
    // standard deviation of the rad/s one (rounding to a count, 0.002 deg/s, adds a little
    // independent noise), with standard deviations within 10 %.
    let back = model_through(
        &counts.model,
        &a.try_inverse().unwrap(),
        &Vector3::zeros(),
        0.0,
    );
    let back = GyroModel {
        bias: a.try_inverse().unwrap() * (counts.model.bias - c),
        ..back
    };
    let sd = rad_s.std().to_vector();
    let e = back.to_vector() - rad_s.model.with_bias_epoch(back.bias_epoch_s).to_vector();
    let scale = 131.0 / DEG;
    let counts_sd = counts.std().to_vector();
    for p in (0..N_PARAMS).filter(|&p| rad_s.terms.free(p)) {
        assert!(
            (e[p] / sd[p]).abs() < 0.5,
            "{}: {:.3} sigma apart",
            PARAMETER_NAMES[p],
            e[p] / sd[p]
        );
        // K, bias and G scale with the unit; the clock offset does not.
        let unit = if p == TIME_OFFSET_INDEX { 1.0 } else { scale };
        let r = counts_sd[p] / unit / sd[p];
        assert!(
            (0.9..1.1).contains(&r),
            "{}: std ratio {r}",
            PARAMETER_NAMES[p]
        );
    }
}

#[test]
fn untrustworthy_starts_are_errors_that_say_why() {
    let (_, s) = run(0.0123);
    // An output that does not follow the motion (another run's gyro, a dead sensor's noise).
    let noise: Vec<GyroSample> = s
        .gyro
        .iter()
        .enumerate()
        .map(|(k, g)| GyroSample {
            raw: Vector3::new(
                (k as f64 * 12.9898).sin() * 43758.5453 % 1.0,
                (k as f64 * 78.233).sin() * 12345.678 % 1.0,
                (k as f64 * 39.425).sin() * 24634.634 % 1.0,
            ),
            ..*g
        })
        .collect();
    match calibrate_gyro(&s.att, &noise, &GyroFitOptions::default()) {
        Err(e @ GyroError::Uncorrelated { correlation, .. }) => {
            assert!(correlation < 0.1, "{e}");
            assert!(e.to_string().contains("belongs to this recording"), "{e}");
        }
        other => panic!("{other:?}"),
    }
    // Clocks 100 s apart, the search bounded to +-0.5 s: the streams never overlap there.
    let far = through(&s, &Matrix3::identity(), &Vector3::zeros(), 100.0);
    let bounded = GyroFitOptions {
        max_time_offset_s: Some(0.5),
        ..GyroFitOptions::default()
    };
    match calibrate_gyro(&s.att, &far, &bounded) {
        Err(e @ GyroError::NoOverlap { .. }) => {
            assert!(e.to_string().contains("within +-0.5 s"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    // Unbounded, the same clocks are found.
    let fit = calibrate_gyro(&s.att, &far, &GyroFitOptions::default()).unwrap();
    assert!(
        (fit.model.time_offset_s - (0.0123 - 100.0)).abs() < 1e-3,
        "{fit:?}"
    );
}

#[test]
fn a_periodic_motion_makes_the_offset_ambiguous_unless_the_search_is_bounded() {
    // Every axis swinging with one period (2 s): shifting the gyro by a period fits as well.
    let att_of = |t: f64| {
        let w = std::f64::consts::PI * t;
        euler_to_matrix(
            20.0 * DEG * w.sin(),
            10.0 * DEG * (w + 1.0).sin(),
            15.0 * DEG * (w + 2.0).sin(),
        )
    };
    let rate = |t: f64| {
        let e = 1e-5;
        let m = -(att_of(t + e) - att_of(t - e)) / (2.0 * e) * att_of(t).transpose();
        Vector3::new(
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
        ) * 0.5
    };
    let sigma = 5.0 / 3600.0 * DEG;
    let att: Vec<AttitudeSample> = (0..2000)
        .map(|j| AttitudeSample {
            t_s: j as f64 * 0.01,
            matrix: att_of(j as f64 * 0.01),
            covariance: Matrix3::identity() * (sigma * sigma),
        })
        .collect();
    let dt = 0.3;
    let gyro: Vec<GyroSample> = (0..8000)
        .map(|k| {
            let t = -0.2 + k as f64 * 0.0025;
            GyroSample {
                t_s: t,
                raw: rate(t + dt) * 1.001,
                invalid: false,
            }
        })
        .collect();
    match calibrate_gyro(&att, &gyro, &GyroFitOptions::default()) {
        Err(e @ GyroError::AmbiguousTimeOffset { .. }) => {
            assert!(e.to_string().contains("bound the search"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    // Bounded to less than half a period around the right one, it is found (the motion
    // swings about one axis's line only: it cannot tell g-sensitivity from bias).
    let bounded = GyroFitOptions {
        max_time_offset_s: Some(0.8),
        terms: Terms {
            g_sensitivity: false,
            ..Terms::STATIC
        },
        ..GyroFitOptions::default()
    };
    let fit = calibrate_gyro(&att, &gyro, &bounded).unwrap();
    assert!((fit.model.time_offset_s - dt).abs() < 1e-4, "{fit:?}");
    assert!(
        (fit.model.k[(0, 0)] - 1.001).abs() < 1e-5,
        "{:?}",
        fit.model.k
    );
}

#[test]
fn a_second_of_attitude_against_a_longer_gyro_is_an_error_not_a_chance_offset() {
    // One second of attitude against four of gyro: a K free to mix the axes fits the second
    // almost anywhere in the gyro's record (before: dt -2.7 s, K diag 1.6, 0.3, -1.7 at a
    // chi-square per degree of freedom of 1.00).
    let truth = tactical();
    let arw = 0.05 * DEG / 60.0;
    for sigma in [5.0, 30.0] {
        let s = scenario(&truth, 4.0, sigma / 3600.0 * DEG, arw, 1, 100.0, 400.0);
        match calibrate_gyro(&s.att[..100], &s.gyro, &GyroFitOptions::default()) {
            Err(e @ GyroError::IndistinctTimeOffset { contrast, .. }) => {
                assert!(contrast < 10.0, "{e}");
                assert!(e.to_string().contains("bound the search"), "{e}");
            }
            other => panic!("{sigma}\": {other:?}"),
        }
        // Bounded near the right offset, the second is calibrated (to its large uncertainty).
        let bounded = GyroFitOptions {
            max_time_offset_s: Some(0.5),
            terms: Terms {
                g_sensitivity: false,
                ..Terms::STATIC
            },
            ..GyroFitOptions::default()
        };
        let fit = calibrate_gyro(&s.att[..100], &s.gyro, &bounded).unwrap();
        let z = (fit.model.time_offset_s - truth.time_offset_s) / fit.std().time_offset_s;
        assert!(z.abs() < 5.0, "{sigma}\": dt off by {z} sigma");
    }
    // Four seconds of it stand out.
    let s = scenario(&truth, 4.0, 30.0 / 3600.0 * DEG, arw, 1, 100.0, 400.0);
    let fit = calibrate_gyro(&s.att, &s.gyro, &GyroFitOptions::default()).unwrap();
    assert!(
        (fit.model.time_offset_s - truth.time_offset_s).abs() < 2e-3,
        "{fit:?}"
    );
}
