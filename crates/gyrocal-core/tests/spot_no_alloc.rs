//! Proves that spot detection (and the simulator and the bound) make no heap allocation: a
//! counting global allocator records every allocation made on this thread while they run.
//!
//! One test per file, so no other test's allocations can interleave.

use gyrocal_core::spot::{
    CentroidMethod, DetectOptions, ImageView, NoiseDraw, PixelFormat, RejectedCandidate, Run,
    SensorModel, SimSpot, Spot, SpotError, centroid_cramer_rao, detect_spots, noiseless,
    render_spots, render_spots_lit,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};

mod counting_alloc;

use counting_alloc::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn spot_detection_makes_no_heap_allocation() {
    const W: usize = 300;
    const H: usize = 200;
    let sensor = SensorModel {
        gain_e_per_dn: 2.0,
        read_noise_e: 5.0,
        background_e: 100.0,
        black_level_dn: 100.0,
        full_scale_dn: 4095,
    };
    let e = |s: f64, snr: f64| sensor.electrons_for_peak_snr(s, s, snr);
    let truth = [
        SimSpot::round(40.3, 50.6, 1.5, e(1.5, 80.0)),
        SimSpot::round(200.7, 60.2, 3.0, e(3.0, 20.0)),
        SimSpot::round(100.1, 150.9, 2.0, e(2.0, 3000.0)), // saturated
        SimSpot::round(1.0, 100.0, 2.0, e(2.0, 50.0)),     // on the border
        SimSpot {
            u: 250.0,
            v: 150.0,
            sigma_major: 6.0,
            sigma_minor: 1.0,
            angle: 0.3,
            electrons: sensor.electrons_for_peak_snr(6.0, 1.0, 50.0),
        }, // elongated
    ];
    let mut rng = StdRng::seed_from_u64(1);
    let mut img = vec![0u16; W * H];
    let mut img8 = vec![0u8; W * H];
    let mut runs = vec![Run::EMPTY; 4096];
    let mut few_runs = [Run::EMPTY; 3];
    let mut spots = [Spot::EMPTY; 8];
    let mut rejected = [RejectedCandidate::EMPTY; 8];
    let fit = DetectOptions {
        gain_e_per_dn: Some(2.0),
        saturation_dn: Some(4095),
        ..Default::default()
    };
    let moments = DetectOptions {
        centroid: CentroidMethod::Moments,
        ..fit
    };
    let mut le = vec![0u8; 2 * W * H];
    let mut be = vec![0u8; 2 * W * H];
    // Grainy light (the spots' light times 1 + 0.3 z, z drawn per 2 x 2 pixels), for the
    // excess-noise path.
    let blocks: Vec<f64> = (0..W * H / 4)
        .map(|_| (1.0 + 0.3 * rng.sample::<f64, _>(StandardNormal)).max(0.0))
        .collect();
    let grain: Vec<f64> = (0..W * H)
        .map(|k| blocks[(k / W / 2) * (W / 2) + (k % W) / 2])
        .collect();
    let mut grainy = vec![0u16; W * H];
    let mut grown = [0.0f64; 2];

    let before = allocations();
    {
        let mut noise = |d: NoiseDraw| match d {
            NoiseDraw::Poisson(m) if m > 0.0 => Poisson::new(m).map_or(m, |p| p.sample(&mut rng)),
            NoiseDraw::Poisson(_) => 0.0,
            NoiseDraw::StandardNormal => rng.sample(StandardNormal),
        };
        render_spots(&mut img, W, H, W, &truth, &sensor, &mut noise).unwrap();
        render_spots(&mut img8, W, H, W, &truth, &sensor, &mut noiseless).unwrap();
        let mut light = |x: usize, y: usize, e: f64| e * grain[y * W + x];
        render_spots_lit(
            &mut grainy,
            W,
            H,
            W,
            &truth[..2],
            &sensor,
            &mut light,
            &mut noise,
        )
        .unwrap();
    }
    let grainy_view = ImageView::new_u16(&grainy, W, H, W).unwrap();
    for (g, options) in grown.iter_mut().zip([fit, DetectOptions::default()]) {
        let d = detect_spots(&grainy_view, &options, &mut runs, &mut spots, &mut rejected).unwrap();
        *g = spots[..d.spots_written]
            .iter()
            .filter_map(|s| s.fit.map(|f| f.excess_noise))
            .fold(0.0, f64::max);
    }
    for (k, p) in img.iter().enumerate() {
        le[2 * k..2 * k + 2].copy_from_slice(&p.to_le_bytes());
        be[2 * k..2 * k + 2].copy_from_slice(&p.to_be_bytes());
    }
    let views = [
        ImageView::new_u16(&img, W, H, W).unwrap(),
        ImageView::new_u16_bytes(&le, PixelFormat::U16Le, W, H, W).unwrap(),
        ImageView::new_u16_bytes(&be, PixelFormat::U16Be, W, H, W).unwrap(),
    ];
    let mut found = [0usize; 4];
    let mut methods = [0usize; 2];
    for (k, view) in views.iter().enumerate() {
        for options in [&fit, &moments] {
            let det = detect_spots(view, options, &mut runs, &mut spots, &mut rejected).unwrap();
            found[k] = det.spots_found;
            methods[(spots[0].method == CentroidMethod::GaussianFit) as usize] += 1;
        }
    }
    let det8 = detect_spots(
        &ImageView::new_u8(&img8, W, H, W).unwrap(),
        &DetectOptions::default(),
        &mut runs,
        &mut spots,
        &mut rejected,
    )
    .unwrap();
    found[3] = det8.spots_found;
    let err = detect_spots(&views[0], &fit, &mut few_runs, &mut spots, &mut rejected).unwrap_err();
    let bad = ImageView::new_u8(&img8, W, H + 1, W).unwrap_err();
    let crb = centroid_cramer_rao(&truth[0], &sensor).unwrap();
    let after = allocations();

    assert_eq!(
        after - before,
        0,
        "spot detection allocated {} times",
        after - before
    );
    // It did the work: the saturated spot is accepted (max 50 % saturated), the border and
    // elongated ones are rejected, both centroid methods ran.
    assert_eq!(found[..3], [3, 3, 3]);
    assert!(found[3] >= 2, "{det8:?}");
    assert_eq!(methods, [3, 3]);
    assert!(matches!(err, SpotError::TooManyRuns { capacity: 3, .. }));
    assert!(matches!(bad, SpotError::BufferTooShort { .. }));
    assert!(crb[(0, 0)] > 0.0);
    // A grainy spot's covariance grew, with the gain given and without.
    assert!(grown[0] > 2.0 && grown[1] > 2.0, "{grown:?}");
    // The counter works: a Vec allocates.
    let v: Vec<u8> = Vec::with_capacity(std::hint::black_box(3));
    assert!(allocations() > after && v.capacity() >= 3);
}
