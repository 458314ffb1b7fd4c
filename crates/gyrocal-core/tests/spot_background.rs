//! The background under uneven lighting: a ramp of 40 DN across a 640 x 512 image (the binned
//! paper camera's) with 0.5 DN of noise. Each tile's background is a plane, so the noise
//! estimate is the pixels' noise, not the ramp's spread within a tile (3.7 DN of it before),
//! no pixel of the bright corners passes the threshold, and a spot's measured background is the
//! ramp's value beneath it. A lit room's lamps, broad glows the tiles' planes cannot follow,
//! are found from the pixels' differences and tiled finer: the same holds under them.

use gyrocal_core::spot::{
    DetectOptions, Detection, ImageView, RejectedCandidate, Run, Spot, detect_spots,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

const W: usize = 640;
const H: usize = 512;

/// The ramp's value at `(x, y)`: 10 DN at the top-left corner, 50 DN at the bottom-right.
fn ramp(x: f64, y: f64) -> f64 {
    10.0 + 40.0 * (x + y) / (W + H - 2) as f64
}

/// A 640 x 512 8-bit image of `light` (DN) with a round spot `(u, v, sigma, peak)` and 0.5 DN
/// of noise drawn with `seed`, detected with the default options: the detection and its spots.
fn detect(
    light: impl Fn(f64, f64) -> f64,
    spot: (f64, f64, f64, f64),
    seed: u64,
) -> (Detection, [Spot; 8]) {
    let mut rng = StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.5).unwrap();
    let mut buf = vec![0u8; W * H];
    for y in 0..H {
        for x in 0..W {
            let (dx, dy) = (x as f64 - spot.0, y as f64 - spot.1);
            let s = spot.3 * (-(dx * dx + dy * dy) / (2.0 * spot.2 * spot.2)).exp();
            let v = light(x as f64, y as f64) + s + noise.sample(&mut rng);
            buf[y * W + x] = v.round().clamp(0.0, 255.0) as u8;
        }
    }
    let image = ImageView::new_u8(&buf, W, H, W).unwrap();
    let mut runs = vec![Run::EMPTY; 1 << 14];
    let mut spots = [Spot::EMPTY; 8];
    let mut rejected = [RejectedCandidate::EMPTY; 8];
    let det = detect_spots(
        &image,
        &DetectOptions::default(),
        &mut runs,
        &mut spots,
        &mut rejected,
    )
    .unwrap();
    (det, spots)
}

#[test]
fn a_ramp_is_background_not_noise() {
    let spot = (401.3, 170.7, 1.2, 120.0);
    let (det, spots) = detect(ramp, spot, 5);
    // The pixels' noise: 0.5 DN, and the rounding's 1/12 DN^2.
    let truth = (0.25f64 + 1.0 / 12.0).sqrt();
    println!(
        "noise {:.3} DN (pixels {truth:.3}), {} components, {} spots",
        det.noise_dn, det.components, det.spots_found
    );
    assert!(
        (det.noise_dn / truth - 1.0).abs() < 0.1,
        "noise {} DN where the pixels have {truth}",
        det.noise_dn
    );
    assert_eq!(
        det.components, 1,
        "the ramp's bright corners passed the threshold"
    );
    assert_eq!(det.spots_found, 1);
    let s = &spots[0];
    let below = ramp(s.centroid.x, s.centroid.y);
    assert!(
        (s.background - below).abs() < 0.3,
        "background {} DN where the ramp is {below}",
        s.background
    );
    assert!((s.centroid.x - spot.0).abs() < 0.1 && (s.centroid.y - spot.1).abs() < 0.1);
}

/// A lit room: an ambient 15 DN and three lamps' glows of 40 to 60 DN, about a sixth of the
/// image wide, on the same 0.5 DN of noise; a spot on a glow's flank. The tiles' planes (128 px)
/// cannot follow the glows (a bowl of up to 12 DN per tile, which made the noise 2 to 3 times
/// the pixels' and put the glows' crests above the threshold); the pixels' differences show it,
/// and tiles of 32 px follow them.
#[test]
fn a_lit_rooms_glows_are_background_not_noise() {
    let glows = [
        (150.0, 120.0, 90.0, 60.0),
        (480.0, 300.0, 110.0, 45.0),
        (300.0, 460.0, 75.0, 40.0),
    ];
    let light = |x: f64, y: f64| {
        15.0 + glows
            .iter()
            .map(|&(cx, cy, s, a)| {
                a * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp()
            })
            .sum::<f64>()
    };
    let spot = (221.4, 160.6, 1.2, 120.0);
    let (det, spots) = detect(light, spot, 6);
    let truth = (0.25f64 + 1.0 / 12.0).sqrt();
    println!(
        "noise {:.3} DN (pixels {truth:.3}), {} components, {} spots",
        det.noise_dn, det.components, det.spots_found
    );
    assert!(
        (det.noise_dn / truth - 1.0).abs() < 0.15,
        "noise {} DN where the pixels have {truth}",
        det.noise_dn
    );
    assert_eq!(det.components, 1, "a glow passed the threshold");
    assert_eq!(det.spots_found, 1);
    let s = &spots[0];
    let below = light(s.centroid.x, s.centroid.y);
    assert!(
        (s.background - below).abs() < 0.5,
        "background {} DN where the room's light is {below}",
        s.background
    );
    assert!((s.centroid.x - spot.0).abs() < 0.1 && (s.centroid.y - spot.1).abs() < 0.1);
}
