//! One test per gate of the spot detector: a candidate built to fail it is rejected with that
//! reason (and the spot next to it, where there is one, is accepted).

use gyrocal_core::spot::{
    Background, DetectOptions, Detection, ImageView, NoiseDraw, RejectedCandidate, Rejection, Run,
    SensorModel, SimSpot, Spot, Threshold, detect_spots, noiseless, render_spots,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};

const W: usize = 96;
const H: usize = 80;

fn sensor() -> SensorModel {
    SensorModel {
        gain_e_per_dn: 2.0,
        read_noise_e: 5.0,
        background_e: 100.0,
        black_level_dn: 100.0,
        full_scale_dn: 4095,
    }
}

fn render(spots: &[SimSpot], seed: u64) -> Vec<u16> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut noise = |d: NoiseDraw| match d {
        NoiseDraw::Poisson(m) if m > 0.0 => Poisson::new(m).unwrap().sample(&mut rng),
        NoiseDraw::Poisson(_) => 0.0,
        NoiseDraw::StandardNormal => rng.sample(StandardNormal),
    };
    let mut buf = vec![0u16; W * H];
    render_spots(&mut buf, W, H, W, spots, &sensor(), &mut noise).unwrap();
    buf
}

/// A round spot of the given sigma and peak SNR.
fn spot(u: f64, v: f64, sigma: f64, snr: f64) -> SimSpot {
    SimSpot::round(
        u,
        v,
        sigma,
        sensor().electrons_for_peak_snr(sigma, sigma, snr),
    )
}

struct Out {
    det: Detection,
    spots: [Spot; 8],
    rejected: [RejectedCandidate; 8],
}

fn detect(buf: &[u16], options: &DetectOptions) -> Out {
    let image = ImageView::new_u16(buf, W, H, W).unwrap();
    let mut runs = vec![Run::EMPTY; 2048];
    let mut out = Out {
        det: detect_spots(&image, options, &mut runs, &mut [], &mut []).unwrap(),
        spots: [Spot::EMPTY; 8],
        rejected: [RejectedCandidate::EMPTY; 8],
    };
    out.det = detect_spots(
        &image,
        options,
        &mut runs,
        &mut out.spots,
        &mut out.rejected,
    )
    .unwrap();
    out
}

fn options() -> DetectOptions {
    DetectOptions {
        gain_e_per_dn: Some(2.0),
        saturation_dn: Some(4095),
        ..Default::default()
    }
}

/// The only rejected candidate, after checking its message names the option to change.
fn only_rejection(out: &Out, option: &str) -> Rejection {
    assert_eq!(
        out.det.rejected_found,
        1,
        "{:?}",
        &out.rejected[..out.det.rejected_written]
    );
    let reason = out.rejected[0].reason;
    let message = reason.to_string();
    assert!(message.contains(option), "{message}");
    reason
}

#[test]
fn a_clean_spot_passes_every_gate() {
    let truth = spot(40.3, 35.6, 2.0, 50.0);
    let out = detect(&render(&[truth], 1), &options());
    assert_eq!(
        (out.det.spots_found, out.det.rejected_found),
        (1, 0),
        "{:?}",
        out.det
    );
    let s = &out.spots[0];
    // Within 4 standard deviations of the reported covariance.
    let (ex, ey) = (s.centroid.x - truth.u, s.centroid.y - truth.v);
    assert!(
        ex * ex < 16.0 * s.covariance[(0, 0)] && ey * ey < 16.0 * s.covariance[(1, 1)],
        "{s:?}"
    );
}

#[test]
fn too_small() {
    // A hot pixel: one pixel far above the background.
    let mut buf = render(&[spot(30.0, 30.0, 2.0, 50.0)], 2);
    buf[60 * W + 70] = 3000;
    let out = detect(&buf, &options());
    assert_eq!(out.det.spots_found, 1);
    let reason = only_rejection(&out, "min_area_px");
    assert_eq!(reason, Rejection::TooSmall { area: 1, min: 3 });
    assert_eq!(out.rejected[0].bbox.x_min, 70);
    assert_eq!(out.rejected[0].peak, 3000);
}

#[test]
fn too_large() {
    let buf = render(
        &[spot(30.0, 30.0, 1.0, 50.0), spot(65.0, 40.0, 4.0, 50.0)],
        3,
    );
    let out = detect(
        &buf,
        &DetectOptions {
            max_area_px: 60,
            ..options()
        },
    );
    assert_eq!(out.det.spots_found, 1);
    assert!((out.spots[0].centroid.x - 30.0).abs() < 0.1);
    match only_rejection(&out, "max_area_px") {
        Rejection::TooLarge { area, max: 60 } => assert!(area > 60),
        other => panic!("{other:?}"),
    }
}

#[test]
fn touches_border() {
    let buf = render(
        &[spot(1.2, 40.0, 2.0, 50.0), spot(50.0, 40.0, 2.0, 50.0)],
        4,
    );
    let out = detect(&buf, &options());
    assert_eq!(out.det.spots_found, 1);
    assert_eq!(
        only_rejection(&out, "border_margin_px"),
        Rejection::TouchesBorder {
            distance: 0,
            margin: 1
        }
    );
    // A larger margin rejects a spot near, but not touching, the edge.
    let buf = render(&[spot(8.0, 40.0, 1.5, 50.0)], 5);
    let near = detect(
        &buf,
        &DetectOptions {
            border_margin_px: 8,
            ..options()
        },
    );
    assert!(matches!(
        only_rejection(&near, "border_margin_px"),
        Rejection::TouchesBorder { distance, margin: 8 } if distance < 8
    ));
    // Margin 0 disables the gate.
    let buf = render(&[spot(1.2, 40.0, 2.0, 50.0)], 4);
    let off = detect(
        &buf,
        &DetectOptions {
            border_margin_px: 0,
            ..options()
        },
    );
    assert_eq!((off.det.spots_found, off.det.rejected_found), (1, 0));
}

#[test]
fn saturated() {
    // Peak SNR 2000 on 12 bits: a saturated core.
    let truth = spot(40.4, 35.7, 2.0, 2000.0);
    let buf = render(&[truth], 6);
    let strict = detect(
        &buf,
        &DetectOptions {
            max_saturated_fraction: 0.05,
            ..options()
        },
    );
    match only_rejection(&strict, "max_saturated_fraction") {
        Rejection::Saturated {
            saturated,
            area,
            max,
        } => {
            assert!(saturated > 0 && saturated as f64 > 0.05 * area as f64 && max == 0.05)
        }
        other => panic!("{other:?}"),
    }
    // The default limit accepts it, and the fit (on the unsaturated wings) stays accurate.
    let lenient = detect(&buf, &options());
    assert_eq!(lenient.det.spots_found, 1);
    let s = &lenient.spots[0];
    assert!(s.saturated > 0);
    assert!(
        (s.centroid.x - truth.u).abs() < 0.02 && (s.centroid.y - truth.v).abs() < 0.02,
        "{s:?}"
    );
}

#[test]
fn low_snr() {
    let buf = render(
        &[spot(30.0, 30.0, 2.0, 12.0), spot(65.0, 40.0, 2.0, 100.0)],
        7,
    );
    let out = detect(
        &buf,
        &DetectOptions {
            min_peak_snr: 30.0,
            ..options()
        },
    );
    assert_eq!(out.det.spots_found, 1);
    assert!((out.spots[0].centroid.x - 65.0).abs() < 0.1);
    match only_rejection(&out, "min_peak_snr") {
        Rejection::LowSnr { snr, min: 30.0 } => assert!(snr < 30.0 && snr > 5.0, "{snr}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn elongated() {
    let streak = SimSpot {
        u: 30.0,
        v: 40.0,
        sigma_major: 6.0,
        sigma_minor: 1.2,
        angle: 0.4,
        electrons: sensor().electrons_for_peak_snr(6.0, 1.2, 60.0),
    };
    // Oblique (ratio 2): accepted with the default limit of 3, with its shape measured.
    let oblique = SimSpot {
        u: 70.0,
        v: 40.0,
        sigma_major: 3.0,
        sigma_minor: 1.5,
        angle: -0.6,
        electrons: sensor().electrons_for_peak_snr(3.0, 1.5, 60.0),
    };
    let out = detect(&render(&[streak, oblique], 8), &options());
    assert_eq!(out.det.spots_found, 1);
    let s = &out.spots[0];
    assert!((s.centroid.x - 70.0).abs() < 0.1);
    assert!((s.shape.sigma_major - 3.0).abs() < 0.15 && (s.shape.sigma_minor - 1.5).abs() < 0.1);
    assert!((s.shape.orientation + 0.6).abs() < 0.05, "{:?}", s.shape);
    match only_rejection(&out, "max_axis_ratio") {
        Rejection::Elongated { ratio, max: 3.0 } => assert!((ratio - 5.0).abs() < 0.6, "{ratio}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn fragment() {
    // A faint spot and, 2 px beyond its threshold contour, a separate 4-pixel blob.
    let truth = spot(40.0, 40.0, 3.0, 25.0);
    let mut buf = render(&[truth], 9);
    let bg = sensor().background_dn() as u16;
    for (x, y) in [(49, 40), (50, 40), (49, 41), (50, 41)] {
        buf[y * W + x] = bg + 60;
    }
    let out = detect(&buf, &options());
    assert_eq!(
        out.det.spots_found,
        1,
        "{:?}",
        &out.rejected[..out.det.rejected_written]
    );
    assert!((out.spots[0].centroid.x - 40.0).abs() < 0.3);
    let fragments: Vec<_> = out.rejected[..out.det.rejected_written]
        .iter()
        .filter(|r| matches!(r.reason, Rejection::Fragment { .. }))
        .collect();
    assert!(
        fragments.iter().any(|r| r.bbox.x_min == 49 && r.area == 4),
        "{:?}",
        &out.rejected[..out.det.rejected_written]
    );
    assert!(fragments[0].reason.to_string().contains("fragment"));
}

#[test]
fn no_signal() {
    // A stated background far above the image: the candidate's background-subtracted
    // intensity is negative.
    let buf = vec![60u16; W * H];
    let out = detect(
        &buf,
        &DetectOptions {
            background: Background::Fixed {
                level_dn: 100.0,
                noise_dn: 1.0,
            },
            threshold: Threshold::Absolute(50.0),
            max_area_px: 100_000,
            border_margin_px: 0,
            ..options()
        },
    );
    match only_rejection(&out, "threshold") {
        Rejection::NoSignal { intensity } => assert!(intensity < 0.0),
        other => panic!("{other:?}"),
    }
}

#[test]
fn noiseless_spot_is_exact() {
    // Without noise the fit recovers the centre to 1e-3 px (the model is point-sampled, the
    // image pixel-integrated).
    let truth = spot(40.37, 35.81, 1.5, 300.0);
    let mut buf = vec![0u16; W * H];
    render_spots(&mut buf, W, H, W, &[truth], &sensor(), &mut noiseless).unwrap();
    let out = detect(&buf, &options());
    assert_eq!(out.det.spots_found, 1);
    let s = &out.spots[0];
    assert!(
        (s.centroid.x - truth.u).abs() < 1e-3 && (s.centroid.y - truth.v).abs() < 1e-3,
        "{s:?}"
    );
}

#[test]
fn centroid_outside() {
    // One row, a stated background of 100 DN and a threshold of 50: the candidate's pixels are
    // 99, 99, 99, 99, 110, so its background-subtracted weights are -1, -1, -1, -1, 10 and
    // their mean position (5.67 px from its first pixel) lies beyond its last pixel (4).
    let mut buf = vec![0u16; W * H];
    let row = 40 * W;
    buf[row + 30..row + 35].copy_from_slice(&[99, 99, 99, 99, 110]);
    let out = detect(
        &buf,
        &DetectOptions {
            background: Background::Fixed {
                level_dn: 100.0,
                noise_dn: 1.0,
            },
            threshold: Threshold::Absolute(50.0),
            min_area_px: 1,
            min_peak_snr: 0.0,
            max_axis_ratio: 1e9,
            border_margin_px: 0,
            ..options()
        },
    );
    match only_rejection(&out, "background") {
        Rejection::CentroidOutside { x, y } => {
            assert!(
                (x - (30.0 + 34.0 / 6.0)).abs() < 1e-9 && y == 40.0,
                "({x}, {y})"
            )
        }
        other => panic!("{other:?}"),
    }
}
