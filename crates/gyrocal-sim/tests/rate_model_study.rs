//! The study of what the free swing resolves of the rate model's further terms, small
//! (`examples/rate_model_monte_carlo.rs` runs it at size; `docs/rate-model-monte-carlo.md`
//! holds its results): on a minute of the paper's swing with a consumer gyro (asymmetry,
//! nonlinearity and g-squared terms at the grade's magnitudes), only the fit with every term
//! is consistent with the truth; the static model and the one without the g-squared term are
//! off by far more than their uncertainties say. The price: the swing barely separates the
//! g-squared term from the bias, whose uncertainty grows thirtyfold, and of its products only
//! `fx fy` is told apart.

use gyrocal_sim::GyroGrade;
use gyrocal_test_support::rate_model::rate_model_study;

#[test]
fn the_free_swing_resolves_the_rate_terms_it_claims() {
    let s = rate_model_study(2, 60.0, GyroGrade::Consumer);
    let [fixed, rate, full] = &s.fits[..] else {
        panic!("three term sets");
    };
    // Leaving terms out that the gyro has: errors far beyond the reported uncertainties.
    for t in [fixed, rate] {
        assert!(
            t.nse > 3.0 * t.parameters as f64 && t.worst > 5.0,
            "{}: {t:?}",
            t.terms
        );
    }
    // chi-square(46) over two runs: the mean's 99.9 % point is below 1.4 times 46.
    assert!(full.nse < 1.4 * full.parameters as f64, "NSE {}", full.nse);
    assert!(
        full.within3.0 as f64 >= 0.97 * full.within3.1 as f64,
        "{:?}",
        full.within3
    );
    for c in &full.coefficients {
        assert!(
            c.within3() >= 5,
            "{}: within 3 std on {} of 6",
            c.name,
            c.within3()
        );
    }
    for i in 0..3 {
        let widened = full.bias_std_deg_h[i] / rate.bias_std_deg_h[i];
        assert!(widened > 10.0, "bias {i} std only {widened:.1} times wider");
    }
    let xx = full.coefficient("g-squared xx").mean_std();
    assert!(xx > 3.0 * full.coefficient("g-squared xy").mean_std());
    assert!(full.poorly_separated.iter().any(|(n, _)| *n == "D1xx"));
    assert!(!full.poorly_separated.iter().any(|(n, _)| *n == "D1xy"));
    assert!(
        s.max_rate_deg_s > 30.0 && s.max_tilt_g > 0.2,
        "{} {}",
        s.max_rate_deg_s,
        s.max_tilt_g
    );
}
