//! The spot simulator and the Cramér–Rao bound: pixel integration against brute force, the
//! noise statistics of rendered images, saturation and bit depth, and the bound against its
//! closed-form limits.

use gyrocal_core::spot::{
    NoiseDraw, SensorModel, SimSpot, SpotError, centroid_cramer_rao, noiseless, pixel_fraction,
    render_spots,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};
use std::f64::consts::PI;

fn sensor() -> SensorModel {
    SensorModel {
        gain_e_per_dn: 2.0,
        read_noise_e: 5.0,
        background_e: 100.0,
        black_level_dn: 100.0,
        full_scale_dn: 4095,
    }
}

fn rotated() -> SimSpot {
    SimSpot {
        u: 10.3,
        v: 9.6,
        sigma_major: 1.3,
        sigma_minor: 0.7,
        angle: 0.7,
        electrons: 1e4,
    }
}

#[test]
fn pixel_fractions_sum_to_one() {
    for spot in [
        SimSpot::round(10.3, 9.6, 1.0, 1.0),
        rotated(),
        SimSpot {
            sigma_major: 0.4,
            ..rotated()
        },
    ] {
        let mut sum = 0.0;
        for y in -20..40 {
            for x in -20..40 {
                sum += pixel_fraction(&spot, x as f64, y as f64);
            }
        }
        assert!((sum - 1.0).abs() < 1e-9, "{spot:?}: {sum}");
    }
}

#[test]
fn pixel_integration_matches_brute_force() {
    let spot = rotated();
    let (s, c) = spot.angle.sin_cos();
    let (a, b) = (spot.sigma_major, spot.sigma_minor);
    let density = |x: f64, y: f64| {
        let (dx, dy) = (x - spot.u, y - spot.v);
        let (p, q) = (c * dx + s * dy, -s * dx + c * dy);
        (-0.5 * (p * p / (a * a) + q * q / (b * b))).exp() / (2.0 * PI * a * b)
    };
    let n = 1200;
    for (x, y) in [
        (10.0, 10.0),
        (11.0, 10.0),
        (9.0, 8.0),
        (12.0, 11.0),
        (8.0, 11.0),
    ] {
        let mut sum = 0.0;
        for i in 0..n {
            for j in 0..n {
                let px = x - 0.5 + (i as f64 + 0.5) / n as f64;
                let py = y - 0.5 + (j as f64 + 0.5) / n as f64;
                sum += density(px, py);
            }
        }
        sum /= (n * n) as f64;
        let got = pixel_fraction(&spot, x, y);
        assert!(
            (got - sum).abs() < 1e-6 * sum.max(1e-3),
            "({x}, {y}): {got} vs {sum}"
        );
    }
    // Axis-aligned: the exact product of erf differences, equal to the rotated formula at a
    // tiny angle.
    let round = SimSpot {
        angle: 0.0,
        ..rotated()
    };
    let tilted = SimSpot {
        angle: 1e-9,
        ..rotated()
    };
    for (x, y) in [(10.0, 10.0), (12.0, 8.0)] {
        let (p, q) = (pixel_fraction(&round, x, y), pixel_fraction(&tilted, x, y));
        assert!((p - q).abs() < 1e-8, "{p} {q}");
    }
}

#[test]
fn noiseless_rendering_quantisation_and_saturation() {
    let sensor = sensor();
    let spot = SimSpot::round(20.25, 15.5, 1.5, 2e4);
    let (w, h) = (40, 30);
    let mut buf = vec![0u16; w * h];
    render_spots(&mut buf, w, h, w, &[spot], &sensor, &mut noiseless).unwrap();
    for (x, y) in [(0usize, 0usize), (20, 15), (21, 16), (18, 15)] {
        let expect = (sensor.black_level_dn
            + (sensor.background_e + spot.electrons * pixel_fraction(&spot, x as f64, y as f64))
                / sensor.gain_e_per_dn)
            .round();
        assert_eq!(buf[y * w + x] as f64, expect.min(4095.0), "({x}, {y})");
    }
    // Total signal: sum of (pixel - background) * gain, to rounding.
    let total: f64 = buf
        .iter()
        .map(|&p| (p as f64 - sensor.background_dn()) * sensor.gain_e_per_dn)
        .sum();
    assert!(
        (total - spot.electrons).abs() < 0.01 * spot.electrons,
        "{total}"
    );
    // A bright spot saturates at the full scale; 8 bits clamp at 255.
    let bright = SimSpot {
        electrons: 1e6,
        ..spot
    };
    render_spots(&mut buf, w, h, w, &[bright], &sensor, &mut noiseless).unwrap();
    assert_eq!(buf.iter().max(), Some(&4095));
    let mut buf8 = vec![0u8; w * h];
    render_spots(
        &mut buf8,
        w,
        h,
        w,
        &[bright],
        &SensorModel {
            full_scale_dn: 4095,
            ..sensor
        },
        &mut noiseless,
    )
    .unwrap();
    assert_eq!(buf8.iter().max(), Some(&255));
    assert_eq!(buf8[0], sensor.background_dn().round() as u8);
}

#[test]
fn rendered_noise_has_the_model_statistics() {
    let sensor = sensor();
    let (w, h) = (256, 256);
    let mut rng = StdRng::seed_from_u64(3);
    let mut noise = |d: NoiseDraw| match d {
        NoiseDraw::Poisson(m) => Poisson::new(m).unwrap().sample(&mut rng),
        NoiseDraw::StandardNormal => rng.sample(StandardNormal),
    };
    let mut buf = vec![0u16; w * h];
    render_spots(&mut buf, w, h, w, &[], &sensor, &mut noise).unwrap();
    let n = buf.len() as f64;
    let mean = buf.iter().map(|&p| p as f64).sum::<f64>() / n;
    let var = buf.iter().map(|&p| (p as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let sigma = sensor.background_noise_e() / sensor.gain_e_per_dn;
    assert!((mean - sensor.background_dn()).abs() < 0.05, "{mean}");
    assert!(
        (var.sqrt() / sigma - 1.0).abs() < 0.02,
        "{} vs {sigma}",
        var.sqrt()
    );
}

#[test]
fn cramer_rao_bound_meets_its_closed_forms() {
    // Photon-limited (no background, read or quantisation noise): var = sigma_eff^2 / N, with
    // the pixel's 1/12 px^2 added to the spot's variance.
    let photons = SensorModel {
        gain_e_per_dn: 1e-3,
        read_noise_e: 0.0,
        background_e: 0.0,
        black_level_dn: 0.0,
        full_scale_dn: u16::MAX,
    };
    for sigma in [1.0, 2.0, 4.0] {
        let spot = SimSpot::round(0.3, -0.2, sigma, 1e5);
        let crb = centroid_cramer_rao(&spot, &photons).unwrap();
        let expect = (sigma * sigma + 1.0 / 12.0) / spot.electrons;
        assert!(
            (crb[(0, 0)] / expect - 1.0).abs() < 0.03,
            "sigma {sigma}: {} vs {expect}",
            crb[(0, 0)]
        );
        assert!(crb[(0, 1)].abs() < 1e-3 * crb[(0, 0)]);
    }
    // Background-limited: var = 8 pi sigma_eff^4 sigma_n^2 / N^2.
    let dark = SensorModel {
        background_e: 1e4,
        ..photons
    };
    for sigma in [2.0, 4.0] {
        let spot = SimSpot::round(0.3, -0.2, sigma, 1e4);
        let crb = centroid_cramer_rao(&spot, &dark).unwrap();
        let s2 = sigma * sigma + 1.0 / 12.0;
        let expect = 8.0 * PI * s2 * s2 * dark.background_noise_e().powi(2)
            / (spot.electrons * spot.electrons);
        assert!(
            (crb[(1, 1)] / expect - 1.0).abs() < 0.03,
            "sigma {sigma}: {} vs {expect}",
            crb[(1, 1)]
        );
    }
    // An elongated spot is better located across its major axis.
    let crb = centroid_cramer_rao(
        &SimSpot {
            sigma_major: 3.0,
            sigma_minor: 1.0,
            angle: 0.0,
            ..SimSpot::round(0.0, 0.0, 1.0, 1e4)
        },
        &sensor(),
    )
    .unwrap();
    assert!(crb[(0, 0)] > 4.0 * crb[(1, 1)]);
}

#[test]
fn invalid_simulation_parameters() {
    let mut buf = vec![0u16; 100];
    let spot = SimSpot::round(5.0, 5.0, 1.0, 100.0);
    let bad_spot = SimSpot {
        sigma_minor: 0.0,
        ..spot
    };
    let err = render_spots(
        &mut buf,
        10,
        10,
        10,
        &[spot, bad_spot],
        &sensor(),
        &mut noiseless,
    )
    .unwrap_err();
    assert!(
        matches!(err, SpotError::InvalidSimulation { spot: Some(1), .. }),
        "{err}"
    );
    assert!(err.to_string().contains("spot 1"), "{err}");
    let bad_sensor = SensorModel {
        gain_e_per_dn: 0.0,
        ..sensor()
    };
    let err = render_spots(&mut buf, 10, 10, 10, &[spot], &bad_sensor, &mut noiseless).unwrap_err();
    assert!(
        matches!(err, SpotError::InvalidSimulation { spot: None, .. }),
        "{err}"
    );
    assert!(matches!(
        render_spots(&mut buf, 10, 11, 10, &[spot], &sensor(), &mut noiseless),
        Err(SpotError::BufferTooShort { needed: 110, .. })
    ));
    assert!(matches!(
        render_spots(&mut buf, 10, 10, 5, &[spot], &sensor(), &mut noiseless),
        Err(SpotError::StrideTooSmall { .. })
    ));
    assert!(centroid_cramer_rao(&bad_spot, &sensor()).is_none());
    assert!(centroid_cramer_rao(&spot, &bad_sensor).is_none());
    // A noise source returning garbage does not panic: NaN becomes 0.
    render_spots(&mut buf, 10, 10, 10, &[spot], &sensor(), &mut |_| f64::NAN).unwrap();
    assert!(buf.iter().all(|&p| p == 0));
}
