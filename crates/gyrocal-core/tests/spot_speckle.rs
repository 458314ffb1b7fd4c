//! Speckled laser spots: the centroid's reported covariance against the scatter of its errors.
//!
//! A laser spot on a matte screen is grainy: its light is multiplied by a speckle pattern
//! (exponential intensity statistics averaged down to a contrast of 0.2 to 0.6, grains of about a
//! pixel). The Gaussian fit's residuals then show noise well beyond the shot noise, and the
//! reported covariance must grow with it, whether or not the gain is given; on clean spots it
//! must stay what it was. Run with `--nocapture` for the table.

use gyrocal_core::spot::{
    DetectOptions, ImageView, NoiseDraw, NoiseSums, Run, SensorModel, SimSpot, Speckle,
    SpecklePool, Spot, centroid_cramer_rao, detect_spots, render_spots_lit,
    speckled_centroid_cramer_rao,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};

const SIZE: usize = 40;
/// Side of the speckled patch around the spot (px); outside it the light is negligible.
const PATCH: usize = 24;

/// An 8-bit camera like the rig's: gain 78 e-/DN, background about 13 DN.
fn sensor() -> SensorModel {
    SensorModel {
        gain_e_per_dn: 20_000.0 / 255.0,
        read_noise_e: 15.0,
        background_e: 1000.0,
        black_level_dn: 400.0 / (20_000.0 / 255.0),
        full_scale_dn: 255,
    }
}

/// Intensity of a speckle pattern over `n x n` pixels: mean 1, contrast `contrast` (the mean of
/// `1 / contrast^2` fully developed patterns, each the squared modulus of complex white noise
/// smoothed by a Gaussian of `grain` px).
fn speckle(n: usize, contrast: f64, grain: f64, rng: &mut StdRng) -> Vec<f64> {
    let looks = (1.0 / (contrast * contrast)).round().max(1.0) as usize;
    let r = (3.0 * grain).ceil() as usize;
    let taps: Vec<f64> = (0..=2 * r)
        .map(|i| (-0.5 * (i as f64 - r as f64).powi(2) / (grain * grain)).exp())
        .collect();
    let norm = taps.iter().map(|t| t * t).sum::<f64>().sqrt();
    let p = n + 2 * r;
    let mut out = vec![0.0; n * n];
    for _ in 0..looks {
        let mut parts = [vec![0.0; n * n], vec![0.0; n * n]];
        for part in &mut parts {
            let white: Vec<f64> = (0..p * p)
                .map(|_| rng.sample::<f64, _>(StandardNormal) * std::f64::consts::FRAC_1_SQRT_2)
                .collect();
            let mut rows = vec![0.0; n * p];
            for y in 0..p {
                for x in 0..n {
                    rows[y * n + x] = (0..=2 * r).map(|i| taps[i] * white[y * p + x + i]).sum();
                }
            }
            for y in 0..n {
                for x in 0..n {
                    part[y * n + x] = (0..=2 * r)
                        .map(|j| taps[j] * rows[(y + j) * n + x])
                        .sum::<f64>()
                        / (norm * norm);
                }
            }
        }
        for (o, (a, b)) in out.iter_mut().zip(parts[0].iter().zip(&parts[1])) {
            *o += (a * a + b * b) / looks as f64;
        }
    }
    out
}

#[derive(Debug, Default, Clone)]
struct Stats {
    n: usize,
    /// Sum of squared errors over both coordinates (px^2).
    err2: f64,
    /// Sum of the reported variances over both coordinates (px^2).
    var: f64,
    /// Sum of the normalised squared errors (2 expected each).
    nse: f64,
    /// Spots whose covariance was scaled up for excess noise.
    scaled: usize,
    /// Time spent detecting (s).
    seconds: f64,
    /// Spots whose fit failed (moments centroid).
    moments: usize,
    excess: Vec<f64>,
    contrast: f64,
    grain: f64,
    /// The spots' residual sums, pooled as a camera's are.
    sums: NoiseSums,
    /// Their speckle, pooled as a camera's is.
    pool: SpecklePool,
    /// The moments centroids' squared errors and reported variances (px^2).
    moments_err2: f64,
    moments_var: f64,
    /// Groups of [`GROUP`] spots averaged with inverse-variance weights, as a fit weighs frames:
    /// their count and the sum of the averages' squared errors over their reported variances
    /// (1 expected per coordinate), with the running group's sums `[sum w, sum w e]` per
    /// coordinate.
    groups: usize,
    group_nse: f64,
    group: [[f64; 2]; 2],
    in_group: usize,
}

/// Spots per inverse-variance weighted average.
const GROUP: usize = 10;

impl Stats {
    /// Actual RMS error per coordinate over the RMS reported standard deviation.
    fn ratio(&self) -> f64 {
        (self.err2 / self.var).sqrt()
    }
    /// The weighted averages' RMS error over their reported standard deviation: what a
    /// weighted fit over many spots gets, 1 when the weights are honest.
    fn weighted_ratio(&self) -> f64 {
        (self.group_nse / (2 * self.groups.max(1)) as f64).sqrt()
    }
}

fn run(trials: usize, seed: u64, sigma: f64, contrast: f64, give_gain: bool) -> Stats {
    run_with(trials, seed, sigma, contrast, give_gain, None)
}

/// [`run`] with the speckle known to the detector (`DetectOptions::speckle`).
fn run_with(
    trials: usize,
    seed: u64,
    sigma: f64,
    contrast: f64,
    give_gain: bool,
    known: Option<Speckle>,
) -> Stats {
    // Peak about 150 DN above the background, grain 1 px.
    let electrons = 150.0 * sensor().gain_e_per_dn * 2.0 * std::f64::consts::PI * sigma * sigma;
    let case = Case {
        sigma,
        contrast,
        grain: 1.0,
        electrons,
    };
    let options = DetectOptions {
        gain_e_per_dn: give_gain.then_some(sensor().gain_e_per_dn),
        speckle: known,
        ..Default::default()
    };
    run_case(trials, seed, case, &options)
}

/// The spots of a run: their size (px), speckle and signal (electrons).
#[derive(Debug, Clone, Copy)]
struct Case {
    sigma: f64,
    contrast: f64,
    grain: f64,
    electrons: f64,
}

/// `trials` spots of `case` detected with `options`.
fn run_case(trials: usize, seed: u64, case: Case, options: &DetectOptions) -> Stats {
    let Case {
        sigma,
        contrast,
        grain,
        electrons,
    } = case;
    let sensor = sensor();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut buf = vec![0u8; SIZE * SIZE];
    let mut runs = vec![Run::EMPTY; 1024];
    let mut spots = [Spot::EMPTY; 4];
    let mut st = Stats::default();
    let origin = (SIZE - PATCH) / 2;
    for _ in 0..trials {
        let spot = SimSpot {
            u: 19.0 + rng.random::<f64>(),
            v: 19.0 + rng.random::<f64>(),
            sigma_major: sigma,
            sigma_minor: sigma,
            angle: 0.0,
            electrons,
        };
        let pattern = if contrast > 0.0 {
            speckle(PATCH, contrast, grain, &mut rng)
        } else {
            Vec::new()
        };
        let mut light = |x: usize, y: usize, e: f64| {
            let (px, py) = (x.wrapping_sub(origin), y.wrapping_sub(origin));
            if pattern.is_empty() || px >= PATCH || py >= PATCH {
                e
            } else {
                e * pattern[py * PATCH + px]
            }
        };
        let mut noise_rng = StdRng::seed_from_u64(rng.random());
        let mut noise = |d: NoiseDraw| match d {
            NoiseDraw::Poisson(m) if m > 0.0 => Poisson::new(m).unwrap().sample(&mut noise_rng),
            NoiseDraw::Poisson(_) => 0.0,
            NoiseDraw::StandardNormal => noise_rng.sample(StandardNormal),
        };
        render_spots_lit(
            &mut buf,
            SIZE,
            SIZE,
            SIZE,
            &[spot],
            &sensor,
            &mut light,
            &mut noise,
        )
        .unwrap();
        let image = ImageView::new_u8(&buf, SIZE, SIZE, SIZE).unwrap();
        let started = std::time::Instant::now();
        let det = detect_spots(&image, options, &mut runs, &mut spots, &mut []).unwrap();
        st.seconds += started.elapsed().as_secs_f64();
        if det.spots_found != 1 {
            continue;
        }
        let s = &spots[0];
        let e = s.centroid - nalgebra::Vector2::new(spot.u, spot.v);
        st.n += 1;
        st.err2 += e.norm_squared();
        st.var += s.covariance.trace();
        let z = (e.transpose() * s.covariance.try_inverse().unwrap() * e)[(0, 0)];
        st.nse += z;
        st.moments += usize::from(s.fit.is_none());
        let em = s.moments - nalgebra::Vector2::new(spot.u, spot.v);
        st.moments_err2 += em.norm_squared();
        st.moments_var += s.moments_covariance.trace();
        for c in 0..2 {
            let w = 1.0 / s.covariance[(c, c)];
            st.group[c][0] += w;
            st.group[c][1] += w * e[c];
        }
        st.in_group += 1;
        if st.in_group == GROUP {
            st.groups += 1;
            st.group_nse += st.group.iter().map(|g| g[1] * g[1] / g[0]).sum::<f64>();
            st.group = [[0.0; 2]; 2];
            st.in_group = 0;
        }
        st.scaled += usize::from(s.fit.is_some_and(|f| f.excess_noise > 1.0));
        if let Some(f) = s.fit {
            st.excess.push(f.excess_noise);
            st.contrast += f.speckle_contrast;
            st.grain += f.speckle_grain_px;
            st.sums.add(&f.noise_sums);
            st.pool.add(&f);
        }
    }
    st
}

#[test]
fn speckled_spots_report_the_scatter_of_their_centroids() {
    let trials = 300;
    println!(
        "sigma px  contrast  gain given  spots  error/std  NSE (2)  grown  fit failed  \
         measured contrast, grain px  us per image"
    );
    // (sigma, contrast, gain given, whether the reported std must match the scatter): without
    // the gain, the smaller spot and the stronger speckle do not yet (see the spot module's
    // documentation).
    let cases = [
        (2.0, 0.0, true, true),
        (2.0, 0.0, false, true),
        (1.5, 0.0, true, true),
        (2.0, 0.3, true, true),
        (2.0, 0.3, false, true),
        (1.5, 0.3, true, true),
        (1.5, 0.3, false, false),
        (2.0, 0.6, true, true),
        (2.0, 0.6, false, false),
    ];
    let mut failures = Vec::new();
    for (k, &(sigma, contrast, gain, must)) in cases.iter().enumerate() {
        let st = run(trials, 100 + k as u64, sigma, contrast, gain);
        let grown = st.scaled.max(1) as f64;
        println!(
            "{sigma:8.1}  {contrast:8.1}  {gain:10}  {:5}  {:9.3}  {:7.2}  {:5}  {:10}  {:.3}, {:.2}  {:.0}",
            st.n,
            st.ratio(),
            st.nse / st.n as f64,
            st.scaled,
            st.moments,
            st.contrast / grown,
            st.grain / grown,
            st.seconds / trials as f64 * 1e6,
        );
        assert!(st.n >= trials * 95 / 100, "{} of {trials} found", st.n);
        if contrast == 0.0 {
            // Clean spots keep the fit's covariance: at most 1 % grown by chance.
            if st.scaled * 100 > st.n {
                failures.push(format!(
                    "sigma {sigma}, clean, gain {gain}: {} grown",
                    st.scaled
                ));
            }
        } else if must && st.scaled * 100 < st.n * 95 {
            failures.push(format!(
                "sigma {sigma}, contrast {contrast}, gain {gain}: only {} grown",
                st.scaled
            ));
        }
        if must && (st.ratio() - 1.0).abs() > 0.2 {
            failures.push(format!(
                "sigma {sigma}, contrast {contrast}, gain {gain}: error / std {:.3}",
                st.ratio()
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_cameras_pooled_spots_give_its_gain_and_show_its_speckle() {
    // Without the gain, 200 spots' residual sums pooled, as the pipeline pools a camera's:
    // the shot noise per DN within 10 % of the sensor's on clean spots, small and large alike;
    // speckled spots' residuals give a shot noise far above the sensor's (which is why the
    // pipeline takes the gain from the markers first), never a clean camera's gain.
    let truth = 1.0 / sensor().gain_e_per_dn;
    for (k, &(sigma, contrast)) in [(1.0, 0.0), (2.0, 0.0), (1.0, 0.3), (2.0, 0.3)]
        .iter()
        .enumerate()
    {
        let st = run(200, 700 + k as u64, sigma, contrast, false);
        let m = st.sums.noise_model().expect("a noise model");
        println!(
            "sigma {sigma} px, contrast {contrast}: 1/g {:.5} +- {:.5} (sensor {truth:.5}), \
             neighbours z {:.1}, gain {:?}",
            m.inv_gain,
            m.inv_gain_std,
            m.neighbour_z,
            m.gain_e_per_dn()
        );
        if std::env::var_os("NO_ASSERT").is_some() {
            continue;
        }
        if contrast == 0.0 {
            assert!(
                (m.inv_gain / truth - 1.0).abs() < 0.1,
                "{m:?} against {truth}"
            );
        } else {
            assert!(m.inv_gain > 10.0 * truth, "{m:?}");
        }
    }
}

#[test]
fn a_cameras_pooled_speckle_gives_its_spots_an_honest_weight() {
    // A camera's speckle pooled over 300 spots (as the pipeline pools it, its contrast
    // measured twice), then given to the detector: every spot is fitted with weights that include it and its covariance is that
    // speckle's. Against each spot's own measurement, the fit is more than twice as precise
    // (near the Cramér-Rao bound of a speckled spot), the reported std still matches the
    // scatter, and the inverse-variance weighted averages of ten spots (what a fit over frames
    // computes) keep their reported uncertainty, where each spot's own estimate, which
    // scatters with its error, makes them overconfident. The moments' covariance, the
    // fallback of a failed fit, grows with the known speckle too.
    println!(
        "sigma px  contrast  pooled contrast, grain  error/std own, pooled  weighted average \
         own, pooled  moments error/std own, pooled  CRB px clean, speckled  RMS/CRB fit, \
         moments"
    );
    let mut failures = Vec::new();
    for (k, &(sigma, contrast)) in [(2.0, 0.3), (1.5, 0.3), (2.0, 0.6), (1.0, 0.3), (1.0, 0.6)]
        .iter()
        .enumerate()
    {
        let own = run(300, 900 + k as u64, sigma, contrast, true);
        // Pooled from each spot's own measurement, then measured again by the same spots
        // fitted with it, as the pipeline's survey does.
        let first = own.pool.speckle(0.5).expect("a pooled speckle");
        let case = Case {
            sigma,
            contrast,
            grain: 1.0,
            electrons: 150.0 * sensor().gain_e_per_dn * 2.0 * std::f64::consts::PI * sigma * sigma,
        };
        let surveyed = DetectOptions {
            gain_e_per_dn: Some(sensor().gain_e_per_dn),
            speckle: Some(first),
            pool_statistics: true,
            chi2_split: true,
            ..Default::default()
        };
        let again = run_case(300, 900 + k as u64, case, &surveyed);
        let sp = again.pool.refine(first);
        let pooled = run_with(300, 950 + k as u64, sigma, contrast, true, Some(sp));
        let moments = |st: &Stats| (st.moments_err2 / st.moments_var).sqrt();
        // The bound of a spot like the trials' (their mean peak, a sub-pixel position), with the
        // speckle rendered: the mean of 1 / c^2 (rounded) patterns of grain 1 px.
        let sensor = sensor();
        let spot = SimSpot {
            u: 19.3,
            v: 19.6,
            sigma_major: sigma,
            sigma_minor: sigma,
            angle: 0.0,
            electrons: 150.0 * sensor.gain_e_per_dn * 2.0 * std::f64::consts::PI * sigma * sigma,
        };
        let rendered = Speckle {
            contrast: 1.0 / (1.0 / (contrast * contrast)).round().sqrt(),
            grain_px: 1.0,
        };
        let per_axis = |c: nalgebra::Matrix2<f64>| (c.trace() / 2.0).sqrt();
        let clean = per_axis(centroid_cramer_rao(&spot, &sensor).unwrap());
        let crb = per_axis(speckled_centroid_cramer_rao(&spot, &sensor, rendered).unwrap());
        let rms = |e2: f64| (e2 / (2 * pooled.n) as f64).sqrt();
        let (fit_crb, moments_crb) = (rms(pooled.err2) / crb, rms(pooled.moments_err2) / crb);
        println!(
            "{sigma:8.1}  {contrast:8.1}  {:.3}, {:.2}  {:.3}, {:.3}  {:.3}, {:.3}  {:.3}, {:.3}  \
             {clean:.4}, {crb:.4}  {fit_crb:.3}, {moments_crb:.3}",
            sp.contrast,
            sp.grain_px,
            own.ratio(),
            pooled.ratio(),
            own.weighted_ratio(),
            pooled.weighted_ratio(),
            moments(&own),
            moments(&pooled),
        );
        if (sp.contrast / contrast - 1.0).abs() > 0.15 {
            failures.push(format!("sigma {sigma}, contrast {contrast}: pooled {sp:?}"));
        }
        // Both within 30 %: 30 groups of ten leave the weighted ratio 13 % of statistical
        // scatter, and on these spots of 1.5 to 2 px the pooled contrast is 6 to 9 % low, the
        // reported std up to 23 % small at contrast 0.6 (the spot module's documentation).
        for (what, r) in [
            ("error/std", pooled.ratio()),
            ("weighted average", pooled.weighted_ratio()),
        ] {
            if (r - 1.0).abs() > 0.3 {
                failures.push(format!("sigma {sigma}, contrast {contrast}: {what} {r:.3}"));
            }
        }
        // No estimator beats the bound (beyond the 300 spots' 4 % of scatter), and the fit
        // that weighs the pooled speckle comes near it (2.3 to 2.9 times it with the shot
        // noise's weights alone).
        if fit_crb < 0.92 || moments_crb < 0.92 {
            failures.push(format!(
                "sigma {sigma}, contrast {contrast}: below the bound ({fit_crb:.3}, \
                 {moments_crb:.3})"
            ));
        }
        if fit_crb > 1.3 {
            failures.push(format!(
                "sigma {sigma}, contrast {contrast}: the fit at {fit_crb:.3} times the bound"
            ));
        }
        // The moments' std grows from far too small to at least the scatter's 80 %.
        if moments(&pooled) > 1.25 {
            failures.push(format!(
                "sigma {sigma}, contrast {contrast}: moments error/std {:.3}",
                moments(&pooled)
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn the_speckled_bound_is_the_clean_one_without_speckle_and_grows_with_it() {
    let sensor = sensor();
    let spot = SimSpot::round(19.3, 19.6, 1.5, 150.0 * sensor.gain_e_per_dn * 14.1);
    let clean = centroid_cramer_rao(&spot, &sensor).unwrap().trace();
    let mut last = 0.0;
    for contrast in [0.0, 0.1, 0.3, 0.6] {
        let sp = Speckle {
            contrast,
            grain_px: 1.0,
        };
        let b = speckled_centroid_cramer_rao(&spot, &sensor, sp)
            .unwrap()
            .trace();
        if contrast == 0.0 {
            // The same bound (over fewer pixels of wing: within 1 %).
            assert!((b / clean - 1.0).abs() < 0.01, "{b} against {clean}");
        } else {
            assert!(b > 1.5 * last, "contrast {contrast}: {b} after {last}");
        }
        last = b;
    }
}

#[test]
fn a_faint_speckle_on_spots_of_half_a_pixel_is_measured_beside_the_backgrounds_error() {
    // A 4 x 4 binned camera's spots: sigma 0.5 px, their brightest pixel saturated, the lens'
    // faint speckle (contrast 0.078, grain 0.35 px). The speckle adds about two units to a
    // spot's chi-square of some 70 pixels, as much as the background estimate's error of a
    // few per cent does: taking that estimate for exact measured the contrast at half its
    // value, and the spots' std was then half their scatter. Pooled as the pipeline's survey
    // pools it (shot-weighted fits first, then fitted again with it), the spot's pixels and
    // the window's others are solved together for the contrast and that error.
    let case = Case {
        sigma: 0.5,
        contrast: 0.078,
        grain: 0.35,
        electrons: 75_000.0,
    };
    let gain = Some(sensor().gain_e_per_dn);
    let surveyed = DetectOptions {
        gain_e_per_dn: gain,
        pool_statistics: true,
        chi2_split: true,
        ..Default::default()
    };
    let own = run_case(300, 31, case, &surveyed);
    assert!(own.pool.shows_speckle_pooled(), "{:?}", own.pool.chi2_split);
    let first = own.pool.pooled_speckle().expect("a first guess");
    let again = run_case(
        300,
        31,
        case,
        &DetectOptions {
            speckle: Some(first),
            ..surveyed
        },
    );
    let sp = again.pool.refine(first);
    // The whole window's chi-square with the background's variance taken for exact.
    let [[rf, bf, sf, _], [rn, bn, sn, _]] = again.pool.chi2_split;
    let whole = ((rf + rn - bf - bn) / (sf + sn)).max(0.0).sqrt();
    let pooled = run_case(
        300,
        32,
        case,
        &DetectOptions {
            gain_e_per_dn: gain,
            speckle: Some(sp),
            ..Default::default()
        },
    );
    println!(
        "first guess {first:?}; refined {sp:?}; the whole window's chi-square {whole:.4}; \
         error/std {:.3}, weighted average {:.3}, NSE {:.2} (2)",
        pooled.ratio(),
        pooled.weighted_ratio(),
        pooled.nse / pooled.n as f64
    );
    assert!(
        (sp.contrast / case.contrast - 1.0).abs() < 0.15,
        "refined {sp:?}"
    );
    assert!(whole < 0.8 * case.contrast, "the whole window gave {whole}");
    for (what, r) in [
        ("error/std", pooled.ratio()),
        ("weighted average", pooled.weighted_ratio()),
    ] {
        assert!((r - 1.0).abs() < 0.25, "{what} {r:.3}");
    }
}

/// A camera's spots are clearly clean when few show excess alone and their pooled chi-square
/// is within 2 standard deviations of what the shot noise and background give it: the speckle
/// survey's first pass then ends after a quarter of its images.
#[test]
fn clean_spots_are_told_apart_before_the_survey_ends() {
    let clean = SpecklePool {
        spots: 80,
        speckled: 2,
        // The window's other pixels and the spot's: observed (less shot noise), background,
        // speckle per contrast squared, shot noise. z = (500 - 500) / sqrt(2050) = 0.
        chi2_split: [[1000.0, 1000.0, 0.0, 300.0], [500.0, 500.0, 0.0, 200.0]],
        ..Default::default()
    };
    assert!(clean.clearly_clean());
    assert!(
        clean
            .pooled_excess_sigmas()
            .is_some_and(|z| z.abs() < 1e-12)
    );
    // An excess of 300 is 6.6 of its standard deviations.
    let mut faint = clean;
    faint.chi2_split[1][0] = 800.0;
    let z = faint.pooled_excess_sigmas().unwrap();
    assert!((z - 300.0 / 2050f64.sqrt()).abs() < 1e-9, "{z}");
    assert!(!faint.clearly_clean());
    // A fifth of the spots showing excess alone, or too few spots, is not clearly clean.
    assert!(
        !SpecklePool {
            speckled: 16,
            ..clean
        }
        .clearly_clean()
    );
    assert!(
        !SpecklePool {
            spots: 30,
            speckled: 0,
            ..clean
        }
        .clearly_clean()
    );
    // Without the split's sums nothing can be said.
    assert!(
        !SpecklePool {
            chi2_split: Default::default(),
            ..clean
        }
        .clearly_clean()
    );
}
