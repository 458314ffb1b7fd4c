//! Image views and the detector's handling of buffers: 8-bit, 16-bit, raw little- and
//! big-endian bytes and strided buffers give the same spots; bad buffers and options give typed
//! errors; full output slices and run storage are reported; no input panics.

use gyrocal_core::spot::{
    Background, CentroidMethod, DetectOptions, ImageView, MAX_DIMENSION, NoiseDraw, PixelFormat,
    RejectedCandidate, Rejection, Run, SensorModel, SimSpot, Spot, SpotError, Threshold,
    detect_spots, render_spots,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};

fn noise_source(rng: &mut StdRng) -> impl FnMut(NoiseDraw) -> f64 + '_ {
    move |d| match d {
        NoiseDraw::Poisson(m) if m > 0.0 => Poisson::new(m).unwrap().sample(rng),
        NoiseDraw::Poisson(_) => 0.0,
        NoiseDraw::StandardNormal => rng.sample(StandardNormal),
    }
}

const W: usize = 150;
const H: usize = 110;

fn sensor16() -> SensorModel {
    SensorModel {
        gain_e_per_dn: 0.5,
        read_noise_e: 3.0,
        background_e: 50.0,
        black_level_dn: 500.0,
        full_scale_dn: u16::MAX,
    }
}

fn four_spots(sensor: &SensorModel) -> [SimSpot; 4] {
    let e = |s: f64, snr: f64| sensor.electrons_for_peak_snr(s, s, snr);
    [
        SimSpot::round(20.3, 15.8, 1.0, e(1.0, 80.0)),
        SimSpot::round(120.6, 20.1, 2.0, e(2.0, 40.0)),
        SimSpot::round(30.9, 90.4, 3.0, e(3.0, 150.0)),
        SimSpot {
            u: 110.2,
            v: 80.7,
            sigma_major: 2.5,
            sigma_minor: 1.5,
            angle: 1.0,
            electrons: sensor.electrons_for_peak_snr(2.5, 1.5, 60.0),
        },
    ]
}

fn detect_all(image: &ImageView<'_>, options: &DetectOptions) -> Vec<Spot> {
    let mut runs = vec![Run::EMPTY; 4096];
    let mut spots = [Spot::EMPTY; 16];
    let det = detect_spots(image, options, &mut runs, &mut spots, &mut []).unwrap();
    assert_eq!(det.spots_written, det.spots_found);
    spots[..det.spots_written].to_vec()
}

fn assert_found(spots: &[Spot], truth: &[SimSpot]) {
    assert_eq!(spots.len(), truth.len(), "{spots:#?}");
    for t in truth {
        let s = spots
            .iter()
            .min_by(|a, b| {
                let d = |s: &Spot| (s.centroid.x - t.u).hypot(s.centroid.y - t.v);
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let (ex, ey) = (s.centroid.x - t.u, s.centroid.y - t.v);
        assert!(
            ex * ex < 25.0 * s.covariance[(0, 0)] && ey * ey < 25.0 * s.covariance[(1, 1)],
            "{t:?} -> {s:?}"
        );
        assert_eq!(s.method, CentroidMethod::GaussianFit);
    }
}

#[test]
fn formats_and_strides_agree() {
    let sensor = sensor16();
    let truth = four_spots(&sensor);
    let mut rng = StdRng::seed_from_u64(7);
    let mut img = vec![0u16; W * H];
    render_spots(
        &mut img,
        W,
        H,
        W,
        &truth,
        &sensor,
        &mut noise_source(&mut rng),
    )
    .unwrap();
    let options = DetectOptions {
        gain_e_per_dn: Some(sensor.gain_e_per_dn),
        ..Default::default()
    };
    let reference = detect_all(&ImageView::new_u16(&img, W, H, W).unwrap(), &options);
    assert_found(&reference, &truth);

    // Raw bytes, both byte orders, and a strided copy with junk in the padding.
    let le: Vec<u8> = img.iter().flat_map(|p| p.to_le_bytes()).collect();
    let be: Vec<u8> = img.iter().flat_map(|p| p.to_be_bytes()).collect();
    let stride = W + 37;
    let mut strided = vec![u16::MAX; stride * (H - 1) + W];
    for y in 0..H {
        strided[y * stride..y * stride + W].copy_from_slice(&img[y * W..(y + 1) * W]);
    }
    let strided_le: Vec<u8> = strided.iter().flat_map(|p| p.to_le_bytes()).collect();
    let views = [
        ImageView::new_u16_bytes(&le, PixelFormat::U16Le, W, H, W).unwrap(),
        ImageView::new_u16_bytes(&be, PixelFormat::U16Be, W, H, W).unwrap(),
        ImageView::new_u16(&strided, W, H, stride).unwrap(),
        ImageView::new_u16_bytes(&strided_le, PixelFormat::U16Le, W, H, stride).unwrap(),
    ];
    for view in &views {
        assert_eq!(view.get(5, 7), Some(img[7 * W + 5]));
        assert_eq!(view.get(W, 0), None);
        assert_eq!(detect_all(view, &options), reference, "{:?}", view.format());
    }
    // Native-order bytes through the generic constructor.
    let native: Vec<u8> = img.iter().flat_map(|p| p.to_ne_bytes()).collect();
    let view = ImageView::new_u16_bytes(&native, PixelFormat::U16, W, H, W).unwrap();
    assert_eq!(detect_all(&view, &options), reference);
}

#[test]
fn eight_bit_and_strided_eight_bit() {
    let sensor = SensorModel {
        gain_e_per_dn: 6.0,
        read_noise_e: 4.0,
        background_e: 40.0,
        black_level_dn: 10.0,
        full_scale_dn: 255,
    };
    let e = |s: f64, snr: f64| sensor.electrons_for_peak_snr(s, s, snr);
    let truth = [
        SimSpot::round(20.3, 15.8, 1.2, e(1.2, 60.0)),
        SimSpot::round(120.6, 20.1, 2.0, e(2.0, 30.0)),
        SimSpot::round(70.9, 80.4, 3.0, e(3.0, 100.0)),
    ];
    let mut rng = StdRng::seed_from_u64(8);
    let stride = W + 5;
    let mut buf = vec![0xAAu8; stride * H];
    render_spots(
        &mut buf,
        W,
        H,
        stride,
        &truth,
        &sensor,
        &mut noise_source(&mut rng),
    )
    .unwrap();
    let options = DetectOptions {
        gain_e_per_dn: Some(sensor.gain_e_per_dn),
        ..Default::default()
    };
    let spots = detect_all(&ImageView::new_u8(&buf, W, H, stride).unwrap(), &options);
    assert_found(&spots, &truth);
    // The padding was left alone by the simulator.
    assert!((0..H).all(|y| {
        buf[y * stride + W..(y + 1) * stride]
            .iter()
            .all(|&p| p == 0xAA)
    }));
    // The same pixels widened to 16 bits give the same spots.
    let wide: Vec<u16> = buf.iter().map(|&p| p as u16).collect();
    let wide_options = DetectOptions {
        saturation_dn: Some(255),
        ..options
    };
    let wide_spots = detect_all(
        &ImageView::new_u16(&wide, W, H, stride).unwrap(),
        &wide_options,
    );
    assert_eq!(wide_spots, spots);
}

#[test]
fn moments_method_and_background_gradient() {
    // A strong horizontal gradient of the background (x3 across the image): the tiled
    // estimate follows it, no false detections.
    let sensor = sensor16();
    let truth = four_spots(&sensor);
    let mut rng = StdRng::seed_from_u64(9);
    let (w, h) = (512, 256);
    let mut img = vec![0u16; w * h];
    let moved: Vec<SimSpot> = truth
        .iter()
        .map(|s| SimSpot {
            u: s.u * 3.0,
            v: s.v * 2.0,
            ..*s
        })
        .collect();
    render_spots(
        &mut img,
        w,
        h,
        w,
        &moved,
        &sensor,
        &mut noise_source(&mut rng),
    )
    .unwrap();
    for y in 0..h {
        for x in 0..w {
            img[y * w + x] += (x as f64 * 800.0 / w as f64) as u16;
        }
    }
    let options = DetectOptions {
        background: Background::Estimate { tile_size: 64 },
        gain_e_per_dn: Some(sensor.gain_e_per_dn),
        ..Default::default()
    };
    let image = ImageView::new_u16(&img, w, h, w).unwrap();
    let mut runs = vec![Run::EMPTY; 4096];
    let mut spots = [Spot::EMPTY; 8];
    let mut rejected = [RejectedCandidate::EMPTY; 8];
    let det = detect_spots(&image, &options, &mut runs, &mut spots, &mut rejected).unwrap();
    assert_eq!(
        det.spots_found,
        4,
        "{det:?} {:?}",
        &rejected[..det.rejected_written]
    );
    assert_eq!(det.tiles, (8, 4));
    let moments = detect_all(
        &image,
        &DetectOptions {
            centroid: CentroidMethod::Moments,
            ..options
        },
    );
    assert_eq!(moments.len(), 4);
    for (s, m) in spots.iter().zip(&moments) {
        assert_eq!(m.method, CentroidMethod::Moments);
        assert_eq!(m.centroid, s.moments);
        assert!(m.fit.is_none() && s.fit.is_some());
        assert!((m.centroid - s.centroid).norm() < 0.2, "{m:?} {s:?}");
    }
}

#[test]
fn full_outputs_are_counted() {
    let sensor = sensor16();
    let truth = four_spots(&sensor);
    let mut rng = StdRng::seed_from_u64(10);
    let mut img = vec![0u16; W * H];
    render_spots(
        &mut img,
        W,
        H,
        W,
        &truth,
        &sensor,
        &mut noise_source(&mut rng),
    )
    .unwrap();
    // Three hot pixels for three rejections.
    for k in 0..3 {
        img[(50 + 10 * k) * W + 75] = 60000;
    }
    let image = ImageView::new_u16(&img, W, H, W).unwrap();
    let mut runs = vec![Run::EMPTY; 4096];
    let mut spots = [Spot::EMPTY; 2];
    let mut rejected = [RejectedCandidate::EMPTY; 1];
    let mut all_spots = [Spot::EMPTY; 16];
    let mut all_rejected = [RejectedCandidate::EMPTY; 16];
    let full = detect_spots(
        &image,
        &DetectOptions::default(),
        &mut runs,
        &mut all_spots,
        &mut all_rejected,
    )
    .unwrap();
    assert_eq!(full.spots_found, 4);
    let hot: Vec<_> = all_rejected[..full.rejected_written]
        .iter()
        .filter(|r| r.peak == 60000)
        .collect();
    assert_eq!(hot.len(), 3);
    assert!(
        hot.iter()
            .all(|r| matches!(r.reason, Rejection::TooSmall { area: 1, .. }))
    );
    let det = detect_spots(
        &image,
        &DetectOptions::default(),
        &mut runs,
        &mut spots,
        &mut rejected,
    )
    .unwrap();
    assert_eq!((det.spots_found, det.spots_written), (4, 2));
    assert_eq!(
        (det.rejected_found, det.rejected_written),
        (full.rejected_found, 1)
    );
    assert_eq!(det.components, det.spots_found + det.rejected_found);
    assert_eq!(spots[..], all_spots[..2]);
    assert_eq!(rejected[0], all_rejected[0]);
    // Too little run storage is an error, not a panic or a partial result.
    let mut few = vec![Run::EMPTY; 5];
    let err = detect_spots(
        &image,
        &DetectOptions::default(),
        &mut few,
        &mut spots,
        &mut [],
    )
    .unwrap_err();
    assert!(
        matches!(err, SpotError::TooManyRuns { capacity: 5, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("run storage"));
    let err = detect_spots(
        &image,
        &DetectOptions::default(),
        &mut [],
        &mut spots,
        &mut [],
    )
    .unwrap_err();
    assert!(matches!(err, SpotError::TooManyRuns { capacity: 0, .. }));
    // A threshold at the background: every other pixel is a run.
    let noisy = DetectOptions {
        threshold: Threshold::Sigma(0.01),
        ..Default::default()
    };
    let err = detect_spots(&image, &noisy, &mut runs[..1000], &mut spots, &mut []).unwrap_err();
    assert!(
        matches!(err, SpotError::TooManyRuns { capacity: 1000, .. }),
        "{err}"
    );
}

#[test]
fn bad_buffers_give_typed_errors() {
    let buf8 = [0u8; 100];
    let buf16 = [0u16; 100];
    assert_eq!(
        ImageView::new_u8(&buf8, 0, 10, 10).unwrap_err(),
        SpotError::EmptyImage {
            width: 0,
            height: 10
        }
    );
    assert_eq!(
        ImageView::new_u16(&buf16, 10, 0, 10).unwrap_err(),
        SpotError::EmptyImage {
            width: 10,
            height: 0
        }
    );
    assert!(matches!(
        ImageView::new_u8(&buf8, MAX_DIMENSION + 1, 1, MAX_DIMENSION + 1).unwrap_err(),
        SpotError::ImageTooLarge { .. }
    ));
    assert_eq!(
        ImageView::new_u8(&buf8, 10, 10, 9).unwrap_err(),
        SpotError::StrideTooSmall {
            stride: 9,
            width: 10
        }
    );
    assert_eq!(
        ImageView::new_u8(&buf8, 10, 3, usize::MAX / 2).unwrap_err(),
        SpotError::SizeOverflow {
            stride: usize::MAX / 2,
            height: 3
        }
    );
    assert!(matches!(
        ImageView::new_u16_bytes(&buf8, PixelFormat::U16Le, 10, 2, usize::MAX / 2).unwrap_err(),
        SpotError::SizeOverflow { .. }
    ));
    // Exactly long enough (no padding after the last row) is fine, one short is not.
    assert!(ImageView::new_u8(&buf8, 10, 10, 10).is_ok());
    // 11 * 8 + 8 = 96 elements fit in 100, 11 * 9 + 8 = 107 do not.
    assert!(ImageView::new_u8(&buf8, 8, 9, 11).is_ok());
    assert_eq!(
        ImageView::new_u8(&buf8, 8, 10, 11).unwrap_err(),
        SpotError::BufferTooShort {
            len: 100,
            needed: 107,
            unit: "bytes"
        }
    );
    assert_eq!(
        ImageView::new_u8(&buf8, 10, 11, 10).unwrap_err(),
        SpotError::BufferTooShort {
            len: 100,
            needed: 110,
            unit: "bytes"
        }
    );
    assert_eq!(
        ImageView::new_u16(&buf16, 10, 11, 10).unwrap_err(),
        SpotError::BufferTooShort {
            len: 100,
            needed: 110,
            unit: "u16 words"
        }
    );
    assert_eq!(
        ImageView::new_u16_bytes(&buf8, PixelFormat::U16Be, 10, 6, 10).unwrap_err(),
        SpotError::BufferTooShort {
            len: 100,
            needed: 120,
            unit: "bytes"
        }
    );
    assert!(ImageView::new_u16_bytes(&buf8, PixelFormat::U16Le, 10, 5, 10).is_ok());
    for err in [
        ImageView::new_u8(&buf8, 10, 11, 10).unwrap_err(),
        ImageView::new_u8(&buf8, 10, 10, 9).unwrap_err(),
    ] {
        assert!(err.to_string().contains("stride"), "{err}");
    }
}

#[test]
fn bad_options_give_typed_errors() {
    let buf = [100u8; 64 * 64];
    let image = ImageView::new_u8(&buf, 64, 64, 64).unwrap();
    let mut runs = [Run::EMPTY; 16];
    let d = DetectOptions::default();
    let bad = [
        (
            DetectOptions {
                threshold: Threshold::Sigma(0.0),
                ..d
            },
            "threshold",
        ),
        (
            DetectOptions {
                threshold: Threshold::Sigma(f64::NAN),
                ..d
            },
            "threshold",
        ),
        (
            DetectOptions {
                threshold: Threshold::Absolute(-1.0),
                ..d
            },
            "threshold",
        ),
        (
            DetectOptions {
                background: Background::Estimate { tile_size: 4 },
                ..d
            },
            "background.tile_size",
        ),
        (
            DetectOptions {
                background: Background::Fixed {
                    level_dn: 10.0,
                    noise_dn: 0.0,
                },
                ..d
            },
            "background.noise_dn",
        ),
        (
            DetectOptions {
                background: Background::Fixed {
                    level_dn: f64::INFINITY,
                    noise_dn: 1.0,
                },
                ..d
            },
            "background.level_dn",
        ),
        (
            DetectOptions {
                gain_e_per_dn: Some(-2.0),
                ..d
            },
            "gain_e_per_dn",
        ),
        (
            DetectOptions {
                saturation_dn: Some(0),
                ..d
            },
            "saturation_dn",
        ),
        (
            DetectOptions {
                min_area_px: 0,
                ..d
            },
            "min_area_px",
        ),
        (
            DetectOptions {
                min_area_px: 10,
                max_area_px: 5,
                ..d
            },
            "min_area_px",
        ),
        (
            DetectOptions {
                max_saturated_fraction: 1.5,
                ..d
            },
            "max_saturated_fraction",
        ),
        (
            DetectOptions {
                max_axis_ratio: 0.5,
                ..d
            },
            "max_axis_ratio",
        ),
        (
            DetectOptions {
                max_axis_ratio: f64::NAN,
                ..d
            },
            "max_axis_ratio",
        ),
        (
            DetectOptions {
                min_peak_snr: -1.0,
                ..d
            },
            "min_peak_snr",
        ),
        (
            DetectOptions {
                max_fit_iterations: 0,
                ..d
            },
            "max_fit_iterations",
        ),
    ];
    for (options, name) in bad {
        match detect_spots(&image, &options, &mut runs, &mut [], &mut []) {
            Err(SpotError::InvalidOption { name: got, .. }) => assert_eq!(got, name),
            other => panic!("{name}: {other:?}"),
        }
    }
    // An infinite axis ratio disables the gate; a flat image has no spots.
    let ok = DetectOptions {
        max_axis_ratio: f64::INFINITY,
        ..d
    };
    let det = detect_spots(&image, &ok, &mut runs, &mut [], &mut []).unwrap();
    assert_eq!((det.components, det.runs_used), (0, 0));
    assert_eq!(det.background_dn, 100.0);
}

#[test]
fn no_input_panics() {
    // Random small images of every format, random strides, contents and options.
    let mut rng = StdRng::seed_from_u64(11);
    let mut runs = vec![Run::EMPTY; 256];
    let mut spots = [Spot::EMPTY; 4];
    let mut rejected = [RejectedCandidate::EMPTY; 4];
    for trial in 0..3000 {
        let w = rng.random_range(1..80);
        let h = rng.random_range(1..40);
        let stride = w + rng.random_range(0..5);
        let len = (stride * (h - 1) + w) * 2 + rng.random_range(0..4);
        let kind = rng.random_range(0..4);
        let sparse = rng.random_bool(0.5);
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                if sparse && rng.random_bool(0.97) {
                    20
                } else {
                    rng.random()
                }
            })
            .collect();
        let words: Vec<u16> = bytes
            .chunks(2)
            .map(|c| c[0] as u16 * 256 + c[c.len() - 1] as u16)
            .collect();
        let view = match kind {
            0 => ImageView::new_u8(&bytes, w, h, stride),
            1 => ImageView::new_u16(&words, w, h, stride),
            2 => ImageView::new_u16_bytes(&bytes, PixelFormat::U16Le, w, h, stride),
            _ => ImageView::new_u16_bytes(&bytes, PixelFormat::U16Be, w, h, stride),
        }
        .unwrap();
        let options = DetectOptions {
            background: if rng.random_bool(0.5) {
                Background::Estimate {
                    tile_size: rng.random_range(8..100),
                }
            } else {
                Background::Fixed {
                    level_dn: rng.random_range(0.0..300.0),
                    noise_dn: rng.random_range(0.1..50.0),
                }
            },
            threshold: if rng.random_bool(0.7) {
                Threshold::Sigma(rng.random_range(0.5..8.0))
            } else {
                Threshold::Absolute(rng.random_range(0.0..70000.0))
            },
            centroid: if rng.random_bool(0.8) {
                CentroidMethod::GaussianFit
            } else {
                CentroidMethod::Moments
            },
            gain_e_per_dn: rng.random_bool(0.5).then(|| rng.random_range(0.01..100.0)),
            saturation_dn: rng.random_bool(0.5).then(|| rng.random_range(1..u16::MAX)),
            min_area_px: rng.random_range(1..4),
            border_margin_px: rng.random_range(0..3),
            ..Default::default()
        };
        match detect_spots(&view, &options, &mut runs, &mut spots, &mut rejected) {
            Ok(det) => {
                assert_eq!(
                    det.components,
                    det.spots_found + det.rejected_found,
                    "trial {trial}"
                );
                for s in &spots[..det.spots_written] {
                    assert!(
                        s.centroid.iter().all(|c| c.is_finite()),
                        "trial {trial}: {s:?}"
                    );
                    assert!(
                        s.covariance.iter().all(|c| c.is_finite()),
                        "trial {trial}: {s:?}"
                    );
                    assert!(
                        s.centroid.x >= -0.5 && s.centroid.x <= w as f64 - 0.5,
                        "trial {trial}: {s:?}"
                    );
                }
            }
            Err(SpotError::TooManyRuns { .. }) => {}
            Err(e) => panic!("trial {trial}: {e}"),
        }
    }
}
