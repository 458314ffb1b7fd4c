//! The rendered pipeline on speckled spots: short recordings (80 frames) of the binned paper
//! rig, their attitude from the images with the true cameras. The centroids' covariance grows
//! with the speckle's noise whether or not the rig gives the gain (without it, the camera's
//! gain comes from the calibration sequence's marker spots, which do not speckle), so the
//! frames stay posed (at least 95 % of those with every spot seen) and the attitude's reported
//! covariance stays honest (mean rotation NSE near 3), on oblique footprints over a background
//! ramp too. Run with `--nocapture` for the numbers; the `spot_effects` example makes the
//! table of docs/pipeline.md.

use gyrocal_test_support::rendered::{RenderedAttitude, SpotEffects, rendered_attitude};

/// The checks: posed and honest. The mean of 80 chi-square(3) NSEs is 3 +- 0.27 were the
/// frames independent; they share their spots' slowly changing shapes, hence a band of 30 %.
fn check(name: &str, r: &RenderedAttitude) {
    println!(
        "{name}: {} of {} frames with every spot seen posed, mean rotation NSE {:.2}, RMS \
         error {:.1?}\", RMS std {:.1?}\"",
        r.posed, r.seen, r.nse, r.rms_error_arcsec, r.rms_std_arcsec
    );
    for n in &r.noise {
        println!("  {}", n.summary());
    }
    for sp in &r.speckle {
        println!("  {}", sp.summary());
    }
    for st in &r.stereo {
        println!("  {}", st.summary());
    }
    assert!(
        r.seen >= 60,
        "{name}: {} frames with every spot seen",
        r.seen
    );
    assert!(
        r.posed * 100 >= r.seen * 95,
        "{name}: {} of {} posed; lost: {:?}; first: {:?}",
        r.posed,
        r.seen,
        r.failures,
        r.first_failure
    );
    assert!(
        (r.nse / 3.0 - 1.0).abs() < 0.3,
        "{name}: mean rotation NSE {}",
        r.nse
    );
}

#[test]
fn speckled_spots_cost_precision_not_frames() {
    let speckled = SpotEffects {
        speckle_contrast: 0.3,
        ..SpotEffects::default()
    };
    let given = rendered_attitude(&speckled);
    check("speckle 0.3, gain given", &given);
    let estimated = rendered_attitude(&SpotEffects {
        gain_given: false,
        ..speckled
    });
    check("speckle 0.3, gain from the markers", &estimated);
    assert!(
        estimated
            .noise
            .iter()
            .all(|n| n.source == gyrocal_io::pipeline::noise_survey::NoiseSource::Markers),
        "{:?}",
        estimated.noise
    );
    // The speckle costs precision: far more than the clean spots' few arcseconds.
    assert!(
        given.rms_error_arcsec[1] > 100.0,
        "{:?}",
        given.rms_error_arcsec
    );
    // Each camera's speckle pooled over its spots, near the rendered contrast (0.3 asked).
    // The 80 frames' spots, a fixed pattern that they cross in 1.6 s, see few independent
    // grains: the cameras' pooled contrasts scatter by about 15 %.
    for r in [&given, &estimated] {
        assert_eq!(r.speckle.len(), 4, "{:?}", r.speckle);
        for sp in &r.speckle {
            let c = sp.speckle.map(|s| s.contrast);
            assert!(
                c.is_some_and(|c| (c / 0.3 - 1.0).abs() < 0.35),
                "{}",
                sp.summary()
            );
        }
    }
}

#[test]
fn speckled_footprints_of_oblique_beams_over_a_background_ramp_stay_posed() {
    // The beams' footprints stretched by their incidence, with speckle and a background ramp of
    // 40 DN across the images (before the background was a plane per tile, only 14 of 80
    // frames were posed: the ramp within a tile passed for noise), the gain not given.
    let r = rendered_attitude(&SpotEffects {
        seed: 19,
        speckle_contrast: 0.3,
        beam_footprint: true,
        background_ramp_dn: 40.0,
        gain_given: false,
        ..SpotEffects::default()
    });
    check(
        "footprints, speckle 0.3, ramp 40 DN, gain from the markers",
        &r,
    );
}

/// A lit room (an ambient 15 DN and lamps' glows of up to 60 DN, which the tiles' planes
/// cannot follow), the spots' lens ghosts (5 % of their light, mirrored through each camera's
/// principal point: extra blobs) and the speckle an f/8 lens gives the binned pixels, the gain
/// from the markers: every frame posed, the ghosts set aside as stray light, the covariance
/// honest. Before, the glows' bowls were taken for noise (the attitude's std about twice its
/// error) and their crests for blobs, and every frame with a ghost was skipped.
#[test]
fn a_lit_room_lens_ghosts_and_the_lenss_speckle_cost_no_frames() {
    let e = SpotEffects {
        speckle_f_number: Some(8.0),
        room_light_dn: 60.0,
        ghost_fraction: 0.05,
        gain_given: false,
        ..SpotEffects::default()
    };
    let r = rendered_attitude(&e);
    check("lit room, ghosts, f/8 speckle, gain from the markers", &r);
    assert!(r.stray_frames > 0, "no ghost was set aside");
}

/// At 4 x 4 binning an f/8 lens's speckle is faint on the binned pixels (contrast 0.078) and
/// the spots are half a pixel: a tenth of them show it alone, too few to pool as on larger
/// spots, but their chi-square, pooled, shows it, and every camera's spots are given it
/// (before, none was and, with the gain given, three frames in five were lost). The contrast
/// measured on these saturating, undersampled spots is low (docs/pipeline.md, "The speckle a
/// lens gives"), so the attitude's NSE is not checked here.
/// 4 x 4 binning and a lens at f/8: spots of half a pixel, their brightest pixel saturated,
/// and the lens' faint speckle (contrast 0.078 after the pixels' averaging). A tenth of the
/// spots show it alone; pooled, all of them do, and its contrast is measured beside the
/// background estimate's error of a few per cent, which on these spots adds as much to the
/// chi-square (half the contrast was measured before, and the NSE was 11). Without the gain
/// in the rig, the markers, as small, bound it without resolving it, and the laser spots, whose
/// speckle passes for shot noise on spots this small, give 20 times their shot noise: the
/// markers' estimate is taken, and the speckle measured the same.
#[test]
fn a_faint_speckle_on_undersampled_spots_is_pooled_from_all_of_them() {
    let lens = SpotEffects {
        bin: 4,
        speckle_f_number: Some(8.0),
        ..SpotEffects::default()
    };
    for (name, e) in [
        ("bin 4, f/8, gain given", lens),
        (
            "bin 4, f/8, gain from the markers",
            SpotEffects {
                gain_given: false,
                ..lens
            },
        ),
    ] {
        let r = rendered_attitude(&e);
        check(name, &r);
        assert_eq!(r.speckle.len(), 4, "{:?}", r.speckle);
        for sp in &r.speckle {
            assert!(
                sp.spots[1] * 2 < sp.spots[0],
                "most spots show it alone: {}",
                sp.summary()
            );
        }
        // Pooled over the cameras (a camera's 80 frames give its contrast to about 10 %).
        let c: Vec<f64> = r
            .speckle
            .iter()
            .filter_map(|sp| sp.speckle.map(|s| s.contrast))
            .collect();
        let mean = c.iter().sum::<f64>() / c.len().max(1) as f64;
        assert!(
            c.len() == 4 && (mean / 0.078 - 1.0).abs() < 0.15,
            "{name}: contrasts {c:?} for 0.078"
        );
        if !e.gain_given {
            assert!(
                r.noise.iter().all(|n| n.source
                    == gyrocal_io::pipeline::noise_survey::NoiseSource::MarkersImprecise),
                "{:?}",
                r.noise
            );
        }
    }
}

/// A CCD that blooms: spots eight times the default signal draw saturated trails along their
/// columns. With `blooming = true` on the rig's cameras (as `gyrocal simulate --blooming`
/// writes it) each fit leaves out the columns that bloomed, whose other pixels hold spilled
/// charge: every frame posed, honest. Before, 47 of 200 frames were posed, their std far too
/// large.
#[test]
fn blooming_spots_are_fitted_on_the_columns_that_did_not_bloom() {
    let r = rendered_attitude(&SpotEffects {
        spot_electrons: Some(600_000.0),
        blooming: true,
        ..SpotEffects::default()
    });
    check("blooming, 600 000 e- spots", &r);
}

#[test]
fn undersampled_spots_are_fitted_over_their_pixels() {
    // 4 x 4 binning: spots of about 0.5 px, which a Gaussian sampled at the pixels' centres
    // does not describe (mean NSE 6.7 before the fit integrated the model over the pixels).
    // Without a calibration sequence and without the gain, the gain comes from the laser
    // spots themselves, pooled over their first images.
    let clean = SpotEffects {
        bin: 4,
        // The survey needs about 150 images of spots this small.
        frames: 200,
        seed: 21,
        ..SpotEffects::default()
    };
    let given = rendered_attitude(&clean);
    check("bin 4, gain given", &given);
    // Clean spots: no camera is given a speckle, so no stereo survey.
    assert!(
        given.speckle.iter().all(|sp| sp.speckle.is_none()) && given.stereo.is_empty(),
        "{:?} {:?}",
        given.speckle,
        given.stereo
    );
    let r = rendered_attitude(&SpotEffects {
        gain_given: false,
        markers: false,
        ..clean
    });
    check("bin 4, no markers, gain from the spots", &r);
    assert!(
        r.noise.iter().all(
            |n| n.source == gyrocal_io::pipeline::noise_survey::NoiseSource::Spots
                && n.gain_e_per_dn.is_some()
        ),
        "{:?}",
        r.noise
    );
}

/// Speckle grains twice the size of spots of half a pixel (4 x 4 binning, grain 1 px): over so
/// small a spot the pattern is a smooth ramp, which moves the centroid as a whole while the fit
/// absorbs it, so the residuals hardly show it and the covariances were 2 to 3 times too small
/// (mean NSE 7.0 to 9.3 over 200 frames). The two cameras of a screen see different patterns,
/// and the stereo survey scales their covariances to the scatter their triangulations show.
#[test]
fn a_coarse_speckle_on_undersampled_spots_is_measured_by_the_stereo_pairs() {
    let e = SpotEffects {
        bin: 4,
        frames: 200,
        speckle_contrast: 0.3,
        ..SpotEffects::default()
    };
    let r = rendered_attitude(&e);
    check("bin 4, contrast 0.3, grain 1 px", &r);
    assert!(
        r.stereo.len() == 2
            && r.stereo
                .iter()
                .all(|s| s.mean_chi2 > 1.3 && s.scales[0].max(s.scales[1]) > 1.5),
        "{:?}",
        r.stereo
    );
}

#[test]
fn monte_carlo_on_speckled_images() {
    // The small version of docs/gyro-monte-carlo.md's "Speckled images": the gyro calibration
    // with the attitude measured from images whose spots speckle (contrast 0.3, a new pattern
    // every frame, as behind a rotating diffuser), the tactical gyro's datasheet rate noise
    // given (the speckled attitude's noise hides it): the attitude honest per frame and the
    // gyro's errors within their reported uncertainty (the doc's study has the fixed pattern
    // and contrast 0.6 too, honest once each camera's speckle is pooled).
    use gyrocal_sim::GyroGrade;
    use gyrocal_test_support::pipeline::{Source, monte_carlo};
    let speckled = SpotEffects {
        speckle_contrast: 0.3,
        speckle_per_frame: true,
        ..SpotEffects::default()
    };
    // 20 s: on 10 s the uncertainties of a speckled attitude are too large for the fit's
    // linear regime (two runs gave NSEs of 32 and 45).
    let study = monte_carlo(
        Source::Rendered(speckled),
        2,
        20.0,
        GyroGrade::Tactical,
        true,
    );
    study.check();
    let s = &study.stats;
    let att_nse = s.att_nse / s.runs as f64;
    assert!((att_nse / 3.0 - 1.0).abs() < 0.15, "attitude NSE {att_nse}");
}
