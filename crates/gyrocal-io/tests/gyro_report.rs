//! The rate model's further terms in the gyro engineer's report: the scale factors' asymmetry
//! and nonlinearity in ppm, the g-squared term in deg/h/g^2, the poorly separated parameters
//! and the motion's range, in the text and the JSON that the certificate reads back.

use gyrocal_core::gyro::{
    G2_PRODUCTS, GyroFitOptions, GyroModel, Terms, asymmetry_index, calibrate_gyro, g2_index,
    nonlinearity_cubic_index, nonlinearity_quadratic_index,
};
use gyrocal_io::gyro::GyroReport;
use gyrocal_io::gyro::file::ReportRecord;
use gyrocal_test_support::gyro::{periodic_motion_options, scenario, tactical};
use nalgebra::{SMatrix, Vector3};

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG / 3600.0;
const G0: f64 = 9.80665;

#[test]
fn the_further_terms_are_reported_in_a_gyro_engineers_units() {
    let truth = GyroModel {
        asymmetry: Vector3::new(500e-6, -700e-6, 1000e-6),
        nonlinearity_quadratic: Vector3::new(10.0, -10.0, 8.0) * (1e-6 / DEG),
        nonlinearity_cubic: Vector3::new(-0.1, 0.15, 0.1) * (1e-6 / (DEG * DEG)),
        g_squared: SMatrix::<f64, 3, G2_PRODUCTS>::from_fn(|i, p| {
            (10.0 * i as f64 + p as f64) * DEG_H / (G0 * G0)
        }),
        ..tactical()
    };
    let arw = 0.05 * DEG / 60.0;
    let s = scenario(&truth, 60.0, 5.0 / 3600.0 * DEG, arw, 5, 100.0, 400.0);
    let o = GyroFitOptions {
        terms: Terms::RATE_MODEL,
        rate_noise_psd: Some(arw * arw),
        ..periodic_motion_options()
    };
    let fit = calibrate_gyro(&s.att, &s.gyro, &o).unwrap();
    let r = GyroReport::new(&fit);
    let m = &fit.model;
    let v = m.to_vector();
    let sd = fit.std().to_vector();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-12);
    let asym = r.scale_factor_asymmetry_ppm.unwrap();
    let nl = r.scale_factor_nonlinearity.as_ref().unwrap();
    let d = r.g_squared_deg_h_g2.unwrap();
    let kinv = m.k.try_inverse().unwrap();
    for i in 0..3 {
        let k = m.k[(i, i)];
        // (SF+ - SF-) / SF = 2 A / K.
        assert!(close(asym[i].value, 2e6 * v[asymmetry_index(i)] / k));
        assert!(close(asym[i].std, 2e6 * sd[asymmetry_index(i)] / k));
        let q = nonlinearity_quadratic_index(i);
        assert!(close(
            nl.quadratic_ppm_per_deg_s[i].value,
            1e6 * DEG * v[q] / k
        ));
        let c = nonlinearity_cubic_index(i);
        assert!(close(
            nl.cubic_ppm_per_deg_s2[i].value,
            1e6 * DEG * DEG * v[c] / k
        ));
        assert!(close(
            nl.cubic_ppm_per_deg_s2[i].std,
            1e6 * DEG * DEG * sd[c] / k
        ));
        for p in 0..G2_PRODUCTS {
            let rate: f64 = (0..3).map(|j| kinv[(i, j)] * v[g2_index(j, p)]).sum();
            assert!(close(d[i][p].value, rate * G0 * G0 / DEG_H), "{i} {p}");
        }
    }
    // The truth in these units, for a reader checking the test: 1000 to 2000 ppm.
    assert!((asym[2].value - 2e6 * 1000e-6 / truth.k[(2, 2)]).abs() < 5.0 * asym[2].std);
    // The swing's tilts leave the bias and the squares poorly separated, `fx fy` not.
    let poor: Vec<&str> = r.poorly_separated.iter().map(|p| p.parameter).collect();
    for name in ["b1", "b2", "b3", "D1xx", "D2yy", "D3xz"] {
        assert!(poor.contains(&name), "{name} not in {poor:?}");
    }
    assert!(!poor.contains(&"D1xy") && !poor.contains(&"A1"), "{poor:?}");
    assert!(
        r.poorly_separated
            .iter()
            .all(|p| p.partner.is_some() && p.share < 0.01)
    );
    let range = r.motion_range.as_ref().unwrap();
    assert!(range.rate_deg_s[0][0] < -20.0 && range.rate_deg_s[0][1] > 20.0);
    assert!(range.force_g[2][1] <= 1.0 && range.force_g[2][0] > 0.5);

    let text = r.text();
    for line in [
        "scale-factor asymmetry (ppm)",
        "scale-factor nonlinearity, quadratic (ppm per deg/s)",
        "scale-factor nonlinearity, cubic (ppm per (deg/s)^2)",
        "g-squared (deg/h/g^2)",
        "valid over the motion's range: rate (deg/s) x ",
        "WARNING: poorly separated by this motion",
        "b1 (",
    ] {
        assert!(text.contains(line), "{line:?} not in\n{text}");
    }
    assert!(!text.contains("were not estimated"), "{text}");
    // What the certificate reads back.
    let json = serde_json::to_value(&r).unwrap();
    let back: ReportRecord = serde_json::from_value(json).unwrap();
    assert_eq!(
        back.scale_factor_asymmetry_ppm,
        r.scale_factor_asymmetry_ppm
    );
    assert_eq!(back.scale_factor_nonlinearity, r.scale_factor_nonlinearity);
    assert_eq!(back.g_squared_deg_h_g2, r.g_squared_deg_h_g2);

    // The static model reports none of them.
    let fit = calibrate_gyro(&s.att, &s.gyro, &periodic_motion_options()).unwrap();
    let r = GyroReport::new(&fit);
    assert!(r.scale_factor_asymmetry_ppm.is_none() && r.g_squared_deg_h_g2.is_none());
    assert!(!r.text().contains("scale-factor asymmetry (ppm)"));
    assert!(
        r.text()
            .contains(gyrocal_io::gyro::report::RATE_TERMS_LEFT_OUT)
    );
}
