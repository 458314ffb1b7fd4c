//! Monte Carlo of the centroid on simulated spots: the default (Gaussian fit) centroid's RMS
//! error is within 20 % of the Cramér–Rao bound for spot sigmas of 1 to 4 px and peak SNRs of
//! 20 to 200, 8- and 16-bit, and its reported covariance agrees with the scatter within 20 %.
//! The moments centroid is measured alongside and printed (run with `--nocapture` for the
//! table).

use gyrocal_core::spot::{
    CentroidMethod, DetectOptions, ImageView, NoiseDraw, Run, SensorModel, SimSpot, Spot,
    centroid_cramer_rao, detect_spots, render_spots,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};

const SIZE: usize = 96;

fn noise_source(rng: &mut StdRng) -> impl FnMut(NoiseDraw) -> f64 + '_ {
    move |d| match d {
        NoiseDraw::Poisson(m) if m > 0.0 => Poisson::new(m).unwrap().sample(rng),
        NoiseDraw::Poisson(_) => 0.0,
        NoiseDraw::StandardNormal => rng.sample(StandardNormal),
    }
}

#[derive(Debug, Clone, Copy)]
struct Case {
    sigma_major: f64,
    sigma_minor: f64,
    angle: f64,
    snr: f64,
    eight_bit: bool,
}

#[derive(Debug, Default, Clone, Copy)]
struct Stats {
    n: usize,
    fit_err2: f64,
    mom_err2: f64,
    fit_cov: f64,
    mom_cov: f64,
    crb: f64,
    fit_used: usize,
    fit_nees: f64,
}

impl Stats {
    /// RMS per coordinate.
    fn rms(sum2: f64, n: usize) -> f64 {
        (sum2 / (2 * n) as f64).sqrt()
    }
}

fn sensor(eight_bit: bool) -> SensorModel {
    if eight_bit {
        // 8-bit: background 10 DN + black 8 DN, noise about 1.1 DN.
        SensorModel {
            gain_e_per_dn: 8.0,
            read_noise_e: 4.0,
            background_e: 60.0,
            black_level_dn: 8.0,
            full_scale_dn: 255,
        }
    } else {
        SensorModel {
            gain_e_per_dn: 2.0,
            read_noise_e: 5.0,
            background_e: 100.0,
            black_level_dn: 100.0,
            full_scale_dn: 65535,
        }
    }
}

fn run_case(case: Case, trials: usize, seed: u64, give_gain: bool) -> Stats {
    let sensor = sensor(case.eight_bit);
    let electrons = sensor.electrons_for_peak_snr(case.sigma_major, case.sigma_minor, case.snr);
    let mut rng = StdRng::seed_from_u64(seed);
    let mut buf8 = vec![0u8; SIZE * SIZE];
    let mut buf16 = vec![0u16; SIZE * SIZE];
    let mut runs = vec![Run::EMPTY; 4096];
    let mut spots = [Spot::EMPTY; 4];
    let options = DetectOptions {
        gain_e_per_dn: give_gain.then_some(sensor.gain_e_per_dn),
        ..Default::default()
    };
    let mut st = Stats::default();
    // The bound varies little with the sub-pixel position: its mean over the uniformly random
    // positions of the trials is its mean over a 4 x 4 grid of positions.
    for i in 0..4 {
        for j in 0..4 {
            let spot = SimSpot {
                u: 47.125 + 0.25 * i as f64,
                v: 47.125 + 0.25 * j as f64,
                sigma_major: case.sigma_major,
                sigma_minor: case.sigma_minor,
                angle: case.angle,
                electrons,
            };
            st.crb += centroid_cramer_rao(&spot, &sensor).unwrap().trace() * trials as f64 / 16.0;
        }
    }
    for _ in 0..trials {
        let spot = SimSpot {
            u: 47.0 + rng.random::<f64>(),
            v: 47.0 + rng.random::<f64>(),
            sigma_major: case.sigma_major,
            sigma_minor: case.sigma_minor,
            angle: case.angle,
            electrons,
        };
        let mut seeded = StdRng::seed_from_u64(rng.random());
        let mut noise = noise_source(&mut seeded);
        let image = if case.eight_bit {
            render_spots(&mut buf8, SIZE, SIZE, SIZE, &[spot], &sensor, &mut noise).unwrap();
            ImageView::new_u8(&buf8, SIZE, SIZE, SIZE).unwrap()
        } else {
            render_spots(&mut buf16, SIZE, SIZE, SIZE, &[spot], &sensor, &mut noise).unwrap();
            ImageView::new_u16(&buf16, SIZE, SIZE, SIZE).unwrap()
        };
        let det = detect_spots(&image, &options, &mut runs, &mut spots, &mut []).unwrap();
        assert_eq!(det.spots_found, 1, "{case:?}: {det:?}");
        let s = &spots[0];
        let (ex, ey) = (s.centroid.x - spot.u, s.centroid.y - spot.v);
        let (mx, my) = (s.moments.x - spot.u, s.moments.y - spot.v);
        st.n += 1;
        st.fit_err2 += ex * ex + ey * ey;
        st.mom_err2 += mx * mx + my * my;
        st.fit_cov += s.covariance.trace();
        st.mom_cov += s.moments_covariance.trace();
        st.fit_used += (s.method == CentroidMethod::GaussianFit) as usize;
        if let Some(inv) = s.covariance.try_inverse() {
            let e = nalgebra::Vector2::new(ex, ey);
            st.fit_nees += (e.transpose() * inv * e)[0] / 2.0;
        }
    }
    st
}

const CASES: [Case; 10] = {
    const fn round(s: f64, snr: f64, eight_bit: bool) -> Case {
        Case {
            sigma_major: s,
            sigma_minor: s,
            angle: 0.0,
            snr,
            eight_bit,
        }
    }
    [
        round(1.0, 20.0, false),
        round(1.0, 200.0, false),
        round(2.0, 20.0, false),
        round(2.0, 200.0, false),
        round(4.0, 20.0, false),
        round(4.0, 200.0, false),
        round(1.0, 20.0, true),
        round(1.5, 100.0, true),
        round(3.0, 50.0, true),
        Case {
            sigma_major: 3.0,
            sigma_minor: 1.5,
            angle: 0.5,
            snr: 50.0,
            eight_bit: false,
        },
    ]
};

/// Runs every case, prints the table and checks the fit against the bound and its reported
/// covariance against the scatter.
fn check_cases(give_gain: bool) {
    let trials = 400;
    let mut table = format!(
        "gain {}\nsigma px        SNR  bits  CRB px   moments/CRB  fit/CRB  fit cov ratio  NEES\n",
        if give_gain {
            "given"
        } else {
            "not given (default options)"
        }
    );
    let mut failures = Vec::new();
    for (k, case) in CASES.iter().enumerate() {
        let st = run_case(*case, trials, 1000 + k as u64, give_gain);
        let crb = (st.crb / (2 * st.n) as f64).sqrt();
        let fit = Stats::rms(st.fit_err2, st.n);
        let mom = Stats::rms(st.mom_err2, st.n);
        let cov_ratio = st.fit_cov / st.fit_err2;
        let mom_cov_ratio = st.mom_cov / st.mom_err2;
        table += &format!(
            "{:>4.1} x {:<4.1}  {:>5.0}  {:>4}  {:.5}  {:>10.3}  {:>7.3}  {:>13.3}  {:.3}  (moments cov ratio {:.3}, fit used {}/{})\n",
            case.sigma_major,
            case.sigma_minor,
            case.snr,
            if case.eight_bit { 8 } else { 16 },
            crb,
            mom / crb,
            fit / crb,
            cov_ratio,
            st.fit_nees / st.n as f64,
            mom_cov_ratio,
            st.fit_used,
            st.n
        );
        // No unbiased estimator beats the bound: well below it means a broken bound or test.
        if !(fit / crb < 1.2 && fit / crb > 0.85) {
            failures.push(format!(
                "{case:?}: fit RMS {fit:.5} px is {:.3} x the CRB {crb:.5} px",
                fit / crb
            ));
        }
        if !(cov_ratio > 0.8 && cov_ratio < 1.2) {
            failures.push(format!("{case:?}: reported/actual variance {cov_ratio:.3}"));
        }
        if st.fit_used != st.n {
            failures.push(format!(
                "{case:?}: the fit fell back to moments {} times",
                st.n - st.fit_used
            ));
        }
    }
    println!("{table}");
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn default_centroid_reaches_the_cramer_rao_bound_with_the_gain_given() {
    check_cases(true);
}

#[test]
fn default_centroid_reaches_the_cramer_rao_bound_with_default_options() {
    check_cases(false);
}

/// Saturated spots (12-bit, peak 2 to 8 times the full scale): the fit ignores the saturated
/// pixels and stays near the precision of the unsaturated wings; the moments of the clipped
/// profile are measured alongside.
#[test]
fn saturated_spots_stay_accurate() {
    let sensor = SensorModel {
        gain_e_per_dn: 2.0,
        read_noise_e: 5.0,
        background_e: 100.0,
        black_level_dn: 100.0,
        full_scale_dn: 4095,
    };
    let options = DetectOptions {
        gain_e_per_dn: Some(2.0),
        saturation_dn: Some(4095),
        ..Default::default()
    };
    let mut rng = StdRng::seed_from_u64(77);
    let mut buf = vec![0u16; SIZE * SIZE];
    let mut runs = vec![Run::EMPTY; 4096];
    let mut spots = [Spot::EMPTY; 4];
    println!(
        "sigma px  peak/full scale  saturated px  fit RMS px  moments RMS px  unsaturated CRB px"
    );
    for (sigma, overload) in [(1.5, 2.0), (1.5, 8.0), (2.5, 2.0), (2.5, 8.0)] {
        // Peak density `overload` times the full scale above the background.
        let peak_e = overload * (4095.0 - sensor.background_dn()) * sensor.gain_e_per_dn;
        let electrons = peak_e * 2.0 * std::f64::consts::PI * sigma * sigma;
        let (mut fit2, mut mom2, mut crb, mut sat, mut n) = (0.0, 0.0, 0.0, 0u32, 0);
        let (mut bias_x, mut bias_y) = (0.0, 0.0);
        for _ in 0..200 {
            let spot = SimSpot::round(
                47.0 + rng.random::<f64>(),
                47.0 + rng.random::<f64>(),
                sigma,
                electrons,
            );
            let mut seeded = StdRng::seed_from_u64(rng.random());
            render_spots(
                &mut buf,
                SIZE,
                SIZE,
                SIZE,
                &[spot],
                &sensor,
                &mut noise_source(&mut seeded),
            )
            .unwrap();
            let image = ImageView::new_u16(&buf, SIZE, SIZE, SIZE).unwrap();
            let det = detect_spots(&image, &options, &mut runs, &mut spots, &mut []).unwrap();
            assert_eq!(det.spots_found, 1);
            let s = &spots[0];
            assert_eq!(s.method, CentroidMethod::GaussianFit);
            let (ex, ey) = (s.centroid.x - spot.u, s.centroid.y - spot.v);
            fit2 += ex * ex + ey * ey;
            bias_x += ex;
            bias_y += ey;
            mom2 += (s.moments.x - spot.u).powi(2) + (s.moments.y - spot.v).powi(2);
            // The bound of the same spot without saturation (a lower bound here).
            crb += centroid_cramer_rao(&spot, &sensor).unwrap().trace();
            sat += s.saturated;
            n += 1;
        }
        let fit = Stats::rms(fit2, n);
        let mom = Stats::rms(mom2, n);
        let crb = (crb / (2 * n) as f64).sqrt();
        println!(
            "{sigma:>8.1}  {overload:>15.0}  {:>12.1}  {fit:>10.4}  {mom:>14.4}  {crb:>18.4}",
            sat as f64 / n as f64
        );
        assert!(
            fit < 2.0 * crb,
            "sigma {sigma}, x{overload}: fit RMS {fit} vs CRB {crb}"
        );
        let bias = ((bias_x / n as f64).powi(2) + (bias_y / n as f64).powi(2)).sqrt();
        assert!(bias < 0.004, "sigma {sigma}, x{overload}: bias {bias}");
    }
}
