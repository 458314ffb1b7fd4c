//! A camera's image rendered from blobs ([`render_camera_image`]): each spot's light integrated
//! over the pixels on a background, with shot and read noise, quantisation and saturation. The
//! noise of every image comes from a generator of its own ([`frame_seed`]), so an image is
//! reproducible on its own, whatever the order or the threading; the pixels no spot reaches are
//! drawn from an inverse-CDF table built once per sensor model.

use crate::geometry::{Blob, image_spot};
use crate::options::SimOptions;
use crate::speckle::ImageSpeckle;
use gyrocal_core::camera::Camera;
use gyrocal_core::spot::{
    NoiseDraw, SensorModel, SimPixel, SimSpot, noiseless, render_spots, render_spots_lit,
};
use rand::RngCore;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use std::any::{Any, TypeId};
use std::sync::{Arc, Mutex, PoisonError};

/// Pixels of one rendered image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pixels {
    /// 8-bit.
    U8(Vec<u8>),
    /// 16-bit.
    U16(Vec<u16>),
}

/// Renders the image of `blobs` in `camera` (row-major, `width x height`): each blob's image
/// ellipse (see [`image_spot`]) integrated over the pixels on the background, with shot and read
/// noise drawn from `rng` when `noise` (Poisson below a mean of 30 electrons, its Gaussian
/// approximation above), quantised at `bit_depth` bits and clamped at full scale (saturation).
///
/// The pixels near a spot are rendered by `gyrocal_core::spot::render_spots`, one window around
/// each group of overlapping spots; every other pixel has the same distribution, drawn from an
/// inverse-CDF table of its DN values (`docs/simulator.md`, "Rendering"). Without noise the
/// image equals `render_spots` over the whole image, byte for byte.
///
/// With `options.ghost_fraction`, each spot has its lens ghost (see [`SimOptions`]). The laser
/// spots' speckle (`options.speckle_for` the camera's sensor) is fixed to the camera's view of
/// its screen, seeded by `view_seed` (the same for every frame of a camera: [`view_seed`]), unless
/// `options.speckle_per_frame` draws it from `rng` with the noise.
pub fn render_camera_image(
    camera: &Camera,
    blobs: &[Blob],
    options: &SimOptions,
    view_seed: u64,
    rng: &mut StdRng,
) -> Pixels {
    let mut spots: Vec<SimSpot> = blobs.iter().filter_map(|b| image_spot(camera, b)).collect();
    let (w, h) = (camera.sensor.width as usize, camera.sensor.height as usize);
    if options.ghost_fraction > 0.0 {
        let ghosts = ghost_spots(camera, &spots, options, w, h);
        spots.extend(ghosts);
    }
    let speckle = options.speckle_for(&camera.sensor);
    if options.bit_depth == 16 {
        Pixels::U16(render_pixels(
            w, h, &spots, options, speckle, view_seed, rng,
        ))
    } else {
        Pixels::U8(render_pixels(
            w, h, &spots, options, speckle, view_seed, rng,
        ))
    }
}

/// Each spot's lens ghost (`options.ghost_fraction`), mirrored through the principal point (the
/// optical axis), those whose centre is in the `w x h` image.
fn ghost_spots(
    camera: &Camera,
    spots: &[SimSpot],
    options: &SimOptions,
    w: usize,
    h: usize,
) -> Vec<SimSpot> {
    spots
        .iter()
        .map(|s| SimSpot {
            u: 2.0 * camera.cx - s.u,
            v: 2.0 * camera.cy - s.v,
            sigma_major: s.sigma_major * options.ghost_blur,
            sigma_minor: s.sigma_minor * options.ghost_blur,
            angle: s.angle,
            electrons: s.electrons * options.ghost_fraction,
        })
        .filter(|g| g.u > -0.5 && g.u < w as f64 - 0.5 && g.v > -0.5 && g.v < h as f64 - 0.5)
        .collect()
}

/// Mean charge (electrons) below which shot noise is drawn from the Poisson distribution itself;
/// above it the Gaussian approximation is within the read noise's blur and much cheaper.
const EXACT_POISSON_BELOW: f64 = 30.0;

/// The `w x h` image of `spots` (see [`render_camera_image`]).
fn render_pixels<T: SimPixel + Send + Sync + 'static>(
    w: usize,
    h: usize,
    spots: &[SimSpot],
    options: &SimOptions,
    speckle: Option<ImageSpeckle>,
    view_seed: u64,
    rng: &mut StdRng,
) -> Vec<T> {
    let model = options.sensor_model();
    let full = model.full_scale_dn.min(T::MAX);
    let ramp = Uneven::new(options, &model, w, h, view_seed);
    // Every pixel rendered in one pass: the background is uneven, or the spots' charge may
    // bloom anywhere along their columns.
    let whole = ramp.is_some() || options.blooming;
    let mut buf = if whole {
        // Every pixel is rendered below, the background being uneven.
        vec![T::from_dn(0); w * h]
    } else if options.noise {
        let table = background_table::<T>(&model, full);
        let mut buf = vec![T::from_dn(0); w * h];
        // Four 16-bit table indices per 64-bit draw.
        for chunk in buf.chunks_mut(4) {
            let bits = rng.next_u64();
            let lanes: [u16; 4] = std::array::from_fn(|j| (bits >> (16 * j)) as u16);
            for (px, &index) in chunk.iter_mut().zip(&lanes) {
                *px = table.central[usize::from(index)];
            }
            if lanes.iter().any(|&i| i == 0 || i == u16::MAX) {
                for (px, &index) in chunk.iter_mut().zip(&lanes) {
                    if index == 0 || index == u16::MAX {
                        *px = table.tail(index, rng);
                    }
                }
            }
        }
        buf
    } else {
        // The value `render_spots` stores for a pixel no spot reaches, by the same arithmetic.
        let dn = (model.black_level_dn + model.background_e / model.gain_e_per_dn)
            .round()
            .clamp(0.0, f64::from(full));
        vec![T::from_dn(dn as u16); w * h]
    };
    let placed: Vec<(SimSpot, Window)> = spots
        .iter()
        .filter_map(|s| Window::around(s, w, h).map(|win| (*s, win)))
        .collect();
    if placed.is_empty() && !whole {
        return buf;
    }
    let windows = merged_windows(placed.iter().map(|(_, win)| *win));
    // The speckle of each window: the view's own, or drawn after the background and before any
    // spot's noise.
    let speckle: Vec<Vec<f64>> = if let Some(sp) = speckle {
        windows
            .iter()
            .map(|win| {
                let white = if options.speckle_per_frame {
                    White::Drawn(&mut *rng)
                } else {
                    White::Fixed(view_seed)
                };
                speckle_pattern(
                    (win.x0, win.y0),
                    (win.x1 - win.x0 + 1, win.y1 - win.y0 + 1),
                    sp.contrast,
                    sp.grain_px,
                    white,
                )
            })
            .collect()
    } else {
        Vec::new()
    };
    let read = model.read_noise_e;
    // Read noise is folded into the Poisson draw (one Gaussian variate per bright pixel).
    let quiet = SensorModel {
        read_noise_e: 0.0,
        ..model
    };
    let noise = options.noise;
    let mut draw = |d: NoiseDraw| -> f64 {
        match d {
            NoiseDraw::Poisson(mean) if !noise => mean,
            NoiseDraw::Poisson(mean) if mean < EXACT_POISSON_BELOW => {
                let p = Poisson::new(mean.max(1e-12)).map_or(mean, |p| p.sample(rng));
                let n: f64 = StandardNormal.sample(rng);
                p + read * n
            }
            NoiseDraw::Poisson(mean) => {
                let n: f64 = StandardNormal.sample(rng);
                mean + (mean + read * read).sqrt() * n
            }
            NoiseDraw::StandardNormal => 0.0,
        }
    };
    if whole {
        // One pass over the whole image: the uneven light everywhere, the spots' (speckled)
        // where they reach.
        let all: Vec<SimSpot> = placed.iter().map(|(s, _)| *s).collect();
        let speckle_at = |x: usize, y: usize| -> f64 {
            windows
                .iter()
                .zip(&speckle)
                .find(|(win, _)| win.contains(x, y))
                .map_or(1.0, |(win, field)| {
                    field[(y - win.y0) * (win.x1 - win.x0 + 1) + (x - win.x0)]
                })
        };
        let uneven = |x: usize, y: usize| ramp.as_ref().map_or(0.0, |r| r.electrons(x, y));
        let mut light = |x: usize, y: usize, e: f64| uneven(x, y) + e * speckle_at(x, y);
        if options.blooming {
            // The expected charge of every pixel, spilled along its column beyond the full
            // well, is the light the pixels are rendered with (their shot noise on it).
            let mut charge: Vec<f64> = (0..w * h)
                .map(|k| model.background_e + uneven(k % w, k / w).max(0.0))
                .collect();
            let mut scratch = vec![T::from_dn(0); w * h];
            render_spots_lit(
                &mut scratch,
                w,
                h,
                w,
                &all,
                &quiet,
                &mut |x, y, e| {
                    let l = light(x, y, e);
                    charge[y * w + x] = model.background_e + l.max(0.0);
                    l
                },
                &mut noiseless,
            )
            .expect("validated spots and sensor");
            bloom(&mut charge, w, h, options.full_well_e);
            render_spots_lit(
                &mut buf,
                w,
                h,
                w,
                &all,
                &quiet,
                &mut |x, y, _| charge[y * w + x] - model.background_e,
                &mut draw,
            )
            .expect("validated spots and sensor");
        } else {
            render_spots_lit(&mut buf, w, h, w, &all, &quiet, &mut light, &mut draw)
                .expect("validated spots and sensor");
        }
        return buf;
    }
    for (k, win) in windows.iter().enumerate() {
        // Every spot whose window meets this one lies within it (the windows are merged), so its
        // light adds up here in the order of `spots`, as over the whole image. The shift by the
        // window's origin is exact: the origin is 0 or an integer between 0 and the centre.
        let local: Vec<SimSpot> = placed
            .iter()
            .filter(|(_, sw)| sw.meets(win))
            .map(|(s, _)| SimSpot {
                u: s.u - win.x0 as f64,
                v: s.v - win.y0 as f64,
                ..*s
            })
            .collect();
        let (nx, ny) = (win.x1 - win.x0 + 1, win.y1 - win.y0 + 1);
        let out = &mut buf[win.y0 * w + win.x0..];
        match speckle.get(k) {
            Some(field) => render_spots_lit(
                out,
                nx,
                ny,
                w,
                &local,
                &quiet,
                &mut |x, y, e| e * field[y * nx + x],
                &mut draw,
            ),
            None => render_spots(out, nx, ny, w, &local, &quiet, &mut draw),
        }
        .expect("validated spots and sensor");
    }
    buf
}

/// A CCD's blooming of the `w x h` charge map `charge` (electrons): the charge beyond
/// `full_well` of a pixel spills into its column's neighbours, half up and half down, until no
/// pixel holds more (what reaches the image's edge is lost, as into the sensor's drain).
fn bloom(charge: &mut [f64], w: usize, h: usize, full_well: f64) {
    for x in 0..w {
        if !(0..h).any(|y| charge[y * w + x] > full_well) {
            continue;
        }
        // Each sweep moves every excess a pixel outwards; a trail of n pixels takes n sweeps.
        loop {
            let mut spilled = false;
            for y in 0..h {
                let k = y * w + x;
                let excess = charge[k] - full_well;
                if excess > 1e-9 * full_well {
                    charge[k] = full_well;
                    if y > 0 {
                        charge[k - w] += 0.5 * excess;
                    }
                    if y + 1 < h {
                        charge[k + w] += 0.5 * excess;
                    }
                    spilled = true;
                }
            }
            if !spilled {
                break;
            }
        }
    }
}

/// The uneven part of an image's background light (electrons per pixel, beyond the sensor
/// model's even `background_e`): the ramp, rising linearly along its direction from 0 at the
/// image's first corner that way to `background_ramp_dn` DN at the last, and the lit room's
/// lamps (`room_light_dn`: an ambient level of a quarter of it and [`ROOM_LAMPS`] broad glows
/// peaking at up to it, placed per camera by its view's seed, so the same in every frame).
#[derive(Debug, Clone)]
struct Uneven {
    /// Electrons per pixel of distance along the ramp's direction.
    slope_x: f64,
    slope_y: f64,
    /// Electrons at pixel (0, 0), the room's ambient level included.
    offset: f64,
    /// The lamps' glows: centre (px), standard deviation (px), peak (electrons).
    glows: Vec<([f64; 2], f64, f64)>,
}

/// Lamps of a lit room in each camera's view.
pub const ROOM_LAMPS: usize = 3;

impl Uneven {
    fn new(
        options: &SimOptions,
        model: &SensorModel,
        w: usize,
        h: usize,
        view_seed: u64,
    ) -> Option<Uneven> {
        let ramp = options.background_ramp_dn > 0.0;
        let room = options.room_light_dn > 0.0;
        if !(ramp || room) {
            return None;
        }
        let (mut slope_x, mut slope_y, mut offset) = (0.0, 0.0, 0.0);
        if ramp {
            let (s, c) = options.background_ramp_angle_rad.sin_cos();
            let along = |x: f64, y: f64| x * c + y * s;
            let (xm, ym) = ((w - 1) as f64, (h - 1) as f64);
            let corners = [
                along(0.0, 0.0),
                along(xm, 0.0),
                along(0.0, ym),
                along(xm, ym),
            ];
            let lo = corners.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = corners.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let span = hi - lo;
            let total = options.background_ramp_dn * model.gain_e_per_dn;
            let per = if span > 0.0 { total / span } else { 0.0 };
            (slope_x, slope_y, offset) = (per * c, per * s, -per * lo);
        }
        let mut glows = Vec::new();
        if room {
            let peak = options.room_light_dn * model.gain_e_per_dn;
            offset += 0.25 * peak;
            // Places, sizes and strengths from the view's seed: a hash per lamp and quantity.
            let unit = |lamp: usize, what: u64| {
                let h = frame_seed(
                    view_seed ^ 0x524F_4F4D_4C41_4D50,
                    lamp as u64,
                    what as usize,
                );
                ((h >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            for lamp in 0..ROOM_LAMPS {
                let centre = [unit(lamp, 0) * w as f64, unit(lamp, 1) * h as f64];
                // A sixth of the image's width, give or take a third.
                let sigma = w as f64 / 6.0 * (0.67 + 0.67 * unit(lamp, 2));
                glows.push((centre, sigma, peak * (0.5 + 0.5 * unit(lamp, 3))));
            }
        }
        Some(Uneven {
            slope_x,
            slope_y,
            offset,
            glows,
        })
    }

    fn electrons(&self, x: usize, y: usize) -> f64 {
        let (fx, fy) = (x as f64, y as f64);
        let mut e = self.offset + self.slope_x * fx + self.slope_y * fy;
        for &([cx, cy], sigma, peak) in &self.glows {
            let d2 = (fx - cx).powi(2) + (fy - cy).powi(2);
            e += peak * (-0.5 * d2 / (sigma * sigma)).exp();
        }
        e
    }
}

/// Where a speckle pattern's complex white noise comes from.
enum White<'a> {
    /// Drawn from the image's generator: a new pattern every frame.
    Drawn(&'a mut StdRng),
    /// A function of the seed and the pixel: the same pattern wherever and whenever a window
    /// covers the pixel, as a still screen seen by a still camera gives.
    Fixed(u64),
}

/// The intensity of a speckle pattern over the `nx x ny` pixels from `origin` (the image's
/// pixel of the first), mean 1 and contrast `contrast` (standard deviation over mean) in
/// expectation, its autocorrelation Gaussian of standard deviation `grain_px`.
///
/// Each fully developed pattern is the squared modulus of a circular complex Gaussian field
/// (white noise smoothed by a Gaussian kernel of standard deviation `grain_px`, so the field's
/// correlation is `exp(-d^2 / (4 grain^2))` and the intensity's `exp(-d^2 / (2 grain^2))`),
/// exponentially distributed with contrast 1. `n = ceil(1 / contrast^2)` independent ones are
/// averaged with weights `w_k` (`n - 1` equal, one smaller) such that `sum w_k = 1` and
/// `sum w_k^2 = contrast^2`: the contrast is the one asked, not only the nearest `1 / sqrt(n)`.
/// Below a contrast of [`GAUSSIAN_SPECKLE_BELOW`] (over 100 patterns, whose mean is Gaussian
/// to a skewness of 0.2) the pattern is `1 + contrast g`, `g` a real Gaussian field of unit
/// variance with the same autocorrelation (white noise smoothed by `grain_px / sqrt 2`).
///
/// With [`White::Fixed`] the white noise of each image pixel is a function of the seed and the
/// pixel alone, so the overlap of two windows has the same pattern in both.
fn speckle_pattern(
    origin: (usize, usize),
    (nx, ny): (usize, usize),
    contrast: f64,
    grain_px: f64,
    mut white_noise: White,
) -> Vec<f64> {
    let c2 = contrast * contrast;
    let gaussian = contrast < GAUSSIAN_SPECKLE_BELOW;
    let n = if gaussian {
        1
    } else {
        ((1.0 / c2 - 1e-9).ceil() as usize).max(1)
    };
    let weights: Vec<f64> = if n == 1 {
        vec![1.0]
    } else {
        let m = (n - 1) as f64;
        // (n - 1) a + b = 1 and (n - 1) a^2 + b^2 = contrast^2, with 0 <= b <= a.
        let a = (m + (m * (n as f64 * c2 - 1.0)).max(0.0).sqrt()) / (n as f64 * m);
        let b = (1.0 - m * a).max(0.0);
        let mut w = vec![a; n - 1];
        w.push(b);
        w
    };
    let taps = speckle_kernel(grain_px, gaussian);
    let r = taps.len() / 2;
    let (px, py) = (nx + 2 * r, ny + 2 * r);
    // A circular field's parts have variance 1/2 each (|E|^2 of mean 1); a real one, 1.
    let scale = if gaussian {
        1.0
    } else {
        std::f64::consts::FRAC_1_SQRT_2
    };
    let parts = if gaussian { 1 } else { 2 };
    let mut white = [vec![0.0; px * py], vec![0.0; px * py]];
    let mut rows = vec![0.0; nx * py];
    let mut field = [vec![0.0; nx * ny], vec![0.0; nx * ny]];
    let mut intensity = vec![if gaussian { 1.0 } else { 0.0 }; nx * ny];
    for (k, &wk) in weights.iter().enumerate() {
        let [re, im] = &mut white;
        match &mut white_noise {
            White::Drawn(rng) => {
                for v in re
                    .iter_mut()
                    .chain(im.iter_mut().take(if gaussian { 0 } else { px * py }))
                {
                    let z: f64 = StandardNormal.sample(*rng);
                    *v = scale * z;
                }
            }
            White::Fixed(seed) => {
                for y in 0..py {
                    for x in 0..px {
                        // The padded grid's pixel in the image (may lie outside it).
                        let gx = (origin.0 + x) as i64 - r as i64;
                        let gy = (origin.1 + y) as i64 - r as i64;
                        let (a, b) = pixel_normal_pair(*seed, k as u64, gx, gy);
                        re[y * px + x] = scale * a;
                        im[y * px + x] = scale * b;
                    }
                }
            }
        }
        for (part, src_part) in field.iter_mut().zip(&white).take(parts) {
            for y in 0..py {
                let src = &src_part[y * px..(y + 1) * px];
                for x in 0..nx {
                    rows[y * nx + x] = taps.iter().zip(&src[x..]).map(|(t, v)| t * v).sum();
                }
            }
            for y in 0..ny {
                for x in 0..nx {
                    part[y * nx + x] = taps
                        .iter()
                        .enumerate()
                        .map(|(j, t)| t * rows[(y + j) * nx + x])
                        .sum();
                }
            }
        }
        if gaussian {
            for (i, g) in intensity.iter_mut().zip(&field[0]) {
                *i = (*i + contrast * g).max(0.0);
            }
        } else {
            for ((i, re), im) in intensity.iter_mut().zip(&field[0]).zip(&field[1]) {
                *i += wk * (re * re + im * im);
            }
        }
    }
    intensity
}

/// The smoothing kernel of a speckle pattern of grain `grain_px` (see [`speckle_pattern`]),
/// normalised so that smoothed unit white noise has unit variance: a Gaussian of `grain_px`
/// for the complex fields, of `grain_px / sqrt 2` for the real one (`real`). A kernel of under a
/// pixel is not a Gaussian at the pixels (its taps are few and its correlation between
/// neighbours falls short of the continuous one's), so below 0.8 px its width is chosen such
/// that the intensity's correlation between neighbours is the asked `exp(-1 / (2 grain^2))`.
fn speckle_kernel(grain_px: f64, real: bool) -> Vec<f64> {
    let taps = |s: f64| -> Vec<f64> {
        let r = (3.0 * s).ceil().max(1.0) as usize;
        let mut t: Vec<f64> = (0..=2 * r)
            .map(|i| {
                let d = i as f64 - r as f64;
                (-0.5 * d * d / (s * s)).exp()
            })
            .collect();
        let norm = t.iter().map(|v| v * v).sum::<f64>().sqrt();
        t.iter_mut().for_each(|v| *v /= norm);
        t
    };
    let nominal = if real {
        grain_px * std::f64::consts::FRAC_1_SQRT_2
    } else {
        grain_px
    };
    if nominal >= 0.8 {
        return taps(nominal);
    }
    // The intensity's neighbour correlation: the field's for a real field, its square for a
    // circular one (|E|^2).
    let intensity_r1 = |s: f64| {
        let t = taps(s);
        let r: f64 = t.windows(2).map(|w| w[0] * w[1]).sum();
        if real { r } else { r * r }
    };
    let target = (-0.5 / (grain_px * grain_px)).exp();
    let (mut lo, mut hi) = (0.05, 1.2);
    if intensity_r1(lo) >= target {
        return taps(lo);
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if intensity_r1(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    taps(0.5 * (lo + hi))
}

/// Contrast below which a speckle pattern is drawn as a Gaussian field (see
/// [`speckle_pattern`]).
pub const GAUSSIAN_SPECKLE_BELOW: f64 = 0.1;

/// Two independent standard normal variates that depend only on `seed`, the pattern `k` and the
/// pixel (Box-Muller on two SplitMix64 hashes): the white noise of a speckle fixed to a view.
fn pixel_normal_pair(seed: u64, k: u64, x: i64, y: i64) -> (f64, f64) {
    let h1 = frame_seed(
        seed ^ k.wrapping_mul(0xA24B_AED4_963E_E407),
        ((x as u64) << 32) ^ (y as u64 & 0xFFFF_FFFF),
        0,
    );
    let h2 = frame_seed(h1, 0x2545_F491_4F6C_DD1D, 1);
    // Uniforms in (0, 1) from the top 53 bits.
    let u1 = ((h1 >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = ((h2 >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let radius = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    (radius * c, radius * s)
}

/// The pixels `x0..=x1` by `y0..=y1` of an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Window {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl Window {
    /// The pixels of a `w x h` image that `spot` may light, if any: those within
    /// `8 sigma_major + 1` of its centre per axis, as [`image_spot`] culls. That covers the
    /// core's reach (`7.5 sigma + 1`), beyond which `render_spots` adds no light; the floor and
    /// ceiling keep every pixel the core's own test could accept.
    fn around(spot: &SimSpot, w: usize, h: usize) -> Option<Window> {
        let reach = 8.0 * spot.sigma_major.max(spot.sigma_minor) + 1.0;
        let span = |c: f64, n: usize| {
            let lo = (c - reach).floor().max(0.0);
            let hi = (c + reach).ceil().min(n as f64 - 1.0);
            (lo <= hi).then_some((lo as usize, hi as usize))
        };
        let (x0, x1) = span(spot.u, w)?;
        let (y0, y1) = span(spot.v, h)?;
        Some(Window { x0, y0, x1, y1 })
    }

    fn contains(&self, x: usize, y: usize) -> bool {
        self.x0 <= x && x <= self.x1 && self.y0 <= y && y <= self.y1
    }

    fn meets(&self, other: &Window) -> bool {
        self.x0 <= other.x1 && other.x0 <= self.x1 && self.y0 <= other.y1 && other.y0 <= self.y1
    }

    fn union(&self, other: &Window) -> Window {
        Window {
            x0: self.x0.min(other.x0),
            y0: self.y0.min(other.y0),
            x1: self.x1.max(other.x1),
            y1: self.y1.max(other.y1),
        }
    }
}

/// Disjoint windows covering `windows`: overlapping ones are replaced by their bounding box, so
/// no pixel is rendered twice and the work never exceeds one pass over the image.
fn merged_windows(windows: impl Iterator<Item = Window>) -> Vec<Window> {
    let mut merged: Vec<Window> = Vec::new();
    for mut win in windows {
        // The merged windows stay pairwise disjoint: a grown window absorbs every one it meets.
        while let Some(i) = merged.iter().position(|m| m.meets(&win)) {
            win = win.union(&merged.swap_remove(i));
        }
        merged.push(win);
    }
    merged
}

/// Entries of the background's inverse-CDF table: one per 16-bit random index.
const TABLE_LEN: usize = 1 << 16;

/// Standard deviations beyond which a Gaussian component's probability (< 2e-33) is dropped.
const NORMAL_CUT: f64 = 12.0;

/// The distribution of a pixel no spot reaches, for drawing by inversion.
///
/// Index `i` of a uniform 16-bit draw selects the DN at quantile `(i + 1/2) / 2^16`; indices 0
/// and `2^16 - 1` instead select the lowest and highest `2^-16` of the probability, inverted
/// exactly from the cumulative distribution with a 53-bit uniform, so the tails are not cut
/// off. The distribution function of the values drawn is within `2^-17` of the model's at
/// every DN.
#[derive(Debug)]
struct BackgroundTable<T> {
    /// DN at quantile `(i + 1/2) / 2^16`; elements 0 and `2^16 - 1` stand for the tails (a
    /// full-length array lets the 16-bit index go unchecked).
    central: Box<[T; TABLE_LEN]>,
    /// Lowest DN of `cdf` and `sf`.
    first: u16,
    /// `P(DN <= first + k)`; the last element is 1.
    cdf: Vec<f64>,
    /// `P(DN > first + k)`, summed from the top so the upper tail keeps its precision; the last
    /// element is 0.
    sf: Vec<f64>,
}

impl<T: SimPixel> BackgroundTable<T> {
    /// The table of `model`'s background pixel (charge `background_e`) with values clamped to
    /// `[0, full]`.
    fn new(model: &SensorModel, full: u16) -> Self {
        let (first, pmf) = background_pmf(model, full);
        let total: f64 = pmf.iter().sum();
        let mut cdf = Vec::with_capacity(pmf.len());
        let mut acc = 0.0;
        for p in &pmf {
            acc += p;
            cdf.push(acc / total);
        }
        let mut sf = vec![0.0; pmf.len()];
        let mut acc = 0.0;
        for k in (1..pmf.len()).rev() {
            acc += pmf[k];
            sf[k - 1] = acc / total;
        }
        let last = pmf.len() - 1;
        cdf[last] = 1.0;
        // Entry i holds the smallest DN k with P(DN <= k) > (i + 1/2) / 2^16, so the entries up
        // to k are those with i < 2^16 P(DN <= k) - 1/2: filled a run per DN value.
        let mut central = Box::new([T::from_dn(first); TABLE_LEN]);
        let mut start = 0;
        for (k, &f) in cdf.iter().enumerate() {
            let end = ((f * TABLE_LEN as f64 - 0.5)
                .ceil()
                .clamp(0.0, TABLE_LEN as f64) as usize)
                .max(start);
            central[start..end].fill(T::from_dn(first + k as u16));
            start = end;
        }
        BackgroundTable {
            central,
            first,
            cdf,
            sf,
        }
    }

    /// The DN of the tail index 0 (lowest `2^-16` of the probability) or `2^16 - 1` (highest).
    #[cold]
    fn tail(&self, index: u16, rng: &mut StdRng) -> T {
        let k = if index == 0 {
            // Quantile q uniform in [0, 2^-16): the smallest DN with P(DN <= k) > q.
            let q = unit_interval(rng) / TABLE_LEN as f64;
            self.cdf.partition_point(|&f| f <= q)
        } else {
            // Quantile 1 - s, s uniform in (0, 2^-16]: the smallest DN with P(DN > k) < s.
            let s = (1.0 - unit_interval(rng)) / TABLE_LEN as f64;
            self.sf.partition_point(|&f| f >= s)
        };
        T::from_dn(self.first + k.min(self.cdf.len() - 1) as u16)
    }
}

/// The background table of `model` with values clamped to `[0, full]`, built once per sensor
/// model and pixel type: a simulation renders thousands of images with one model, on the threads
/// of a pool, and a table can take milliseconds to build (16 bits with a small background: one
/// Gaussian per electron count over thousands of DN).
fn background_table<T: SimPixel + Send + Sync + 'static>(
    model: &SensorModel,
    full: u16,
) -> Arc<BackgroundTable<T>> {
    type Entry = ([u64; 5], TypeId, Arc<dyn Any + Send + Sync>);
    // A few models at once (tests, several simulations in one process); the oldest goes first.
    const KEPT: usize = 8;
    static CACHE: Mutex<Vec<Entry>> = Mutex::new(Vec::new());
    let key = [
        model.background_e,
        model.read_noise_e,
        model.black_level_dn,
        model.gain_e_per_dn,
        f64::from(full),
    ]
    .map(f64::to_bits);
    let id = TypeId::of::<T>();
    // A panic elsewhere while holding the lock leaves the cache consistent (entries are only
    // pushed or removed whole).
    let mut cache = CACHE.lock().unwrap_or_else(PoisonError::into_inner);
    let hit = cache
        .iter()
        .find(|(k, t, _)| *k == key && *t == id)
        .and_then(|(_, _, table)| Arc::clone(table).downcast::<BackgroundTable<T>>().ok());
    if let Some(table) = hit {
        return table;
    }
    let table = Arc::new(BackgroundTable::<T>::new(model, full));
    if cache.len() == KEPT {
        cache.remove(0);
    }
    cache.push((key, id, Arc::clone(&table) as Arc<dyn Any + Send + Sync>));
    table
}

/// A uniform variate in `[0, 1)` with 53 random bits.
fn unit_interval(rng: &mut StdRng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The DN probabilities of a background pixel: `(first, p)` with `p[k]` the probability of
/// `first + k`, as [`render_camera_image`]'s noise makes it (before the table's rounding).
///
/// The value before rounding, `black_level_dn + charge / gain`, is a mixture of Gaussians in
/// DN: one, of variance `(background_e + read_noise_e^2) / gain^2`, when the Poisson is
/// approximated; otherwise one per photo-electron count `n` (weight the Poisson probability of
/// `n`, centre `black_level_dn + n / gain`, standard deviation `read_noise_e / gain`; a point
/// without read noise). Rounding to DN integrates each over the unit bins; clamping puts
/// everything below 0 in bin 0 and above full scale in bin `full`.
fn background_pmf(model: &SensorModel, full: u16) -> (u16, Vec<f64>) {
    let bg = model.background_e;
    let gain = model.gain_e_per_dn;
    let black = model.black_level_dn;
    let read = model.read_noise_e;
    // (weight, centre DN, standard deviation DN)
    let mut components = Vec::new();
    if bg < EXACT_POISSON_BELOW {
        let mut p = (-bg).exp();
        let mut n = 0.0;
        loop {
            components.push((p, black + n / gain, read / gain));
            n += 1.0;
            p *= bg / n;
            // Past the mode the terms fall fast; the rest is below f64 resolution of the sum.
            if n > bg && p < 1e-20 {
                break;
            }
        }
    } else {
        components.push((1.0, black + bg / gain, (bg + read * read).sqrt() / gain));
    }
    let top = f64::from(full);
    let bin = |x: f64| x.clamp(0.0, top) as u16;
    let span = |c: f64, r: f64| {
        let half = NORMAL_CUT * r + 1.0;
        (bin((c - half).floor()), bin((c + half).ceil()))
    };
    let first = components
        .iter()
        .map(|&(_, c, r)| span(c, r).0)
        .min()
        .unwrap_or(0);
    let last = components
        .iter()
        .map(|&(_, c, r)| span(c, r).1)
        .max()
        .unwrap_or(0);
    let mut pmf = vec![0.0; usize::from(last - first) + 1];
    for &(weight, c, r) in &components {
        if !(r > 0.0) {
            pmf[usize::from(bin(c.round()) - first)] += weight;
            continue;
        }
        let (lo, hi) = span(c, r);
        for k in lo..=hi {
            // The end bins of the span take the tails beyond it: the clamp when they are 0 or
            // full scale, else less than the dropped 2e-33.
            let a = if k == lo {
                f64::NEG_INFINITY
            } else {
                (f64::from(k) - 0.5 - c) / r
            };
            let b = if k == hi {
                f64::INFINITY
            } else {
                (f64::from(k) + 0.5 - c) / r
            };
            pmf[usize::from(k - first)] += weight * normal_mass(a, b);
        }
    }
    (first, pmf)
}

/// Probability of `[a, b]` under the standard normal distribution (either end may be
/// infinite), within `NORMAL_CUT`.
fn normal_mass(a: f64, b: f64) -> f64 {
    let (a, b) = (a.max(-NORMAL_CUT), b.min(NORMAL_CUT));
    if !(a < b) {
        return 0.0;
    }
    gyrocal_core::math::normal_interval(a, b)
}

/// The seed of what stays the same in camera `camera`'s view of its screen from frame to frame:
/// the laser spots' speckle, fixed to the screen.
pub fn view_seed(seed: u64, camera: usize) -> u64 {
    frame_seed(seed ^ 0x5DEE_CE66_D1CE_5EED, u64::MAX - 1, camera)
}

/// The noise seed of camera `camera` in frame `frame` (SplitMix64 of the three), so every image
/// is reproducible on its own, whatever the order or threading.
pub fn frame_seed(seed: u64, frame: u64, camera: usize) -> u64 {
    let mut z = seed
        ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (camera as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gyrocal_core::spot::{noiseless, pixel_fraction};
    use rand::SeedableRng;

    fn spot(u: f64, v: f64, major: f64, minor: f64, angle: f64, electrons: f64) -> SimSpot {
        SimSpot {
            u,
            v,
            sigma_major: major,
            sigma_minor: minor,
            angle,
            electrons,
        }
    }

    /// Spot layouts on a 97 x 61 image: lone, overlapping, on and over every border, bridged
    /// (A and C apart, B meeting both), saturating, larger than the image, out of reach.
    fn layouts() -> Vec<Vec<SimSpot>> {
        vec![
            vec![],
            vec![SimSpot::round(40.3, 30.7, 1.2, 5e4)],
            vec![
                spot(20.25, 15.5, 3.0, 1.0, 0.6, 8e4),
                SimSpot::round(24.9, 18.1, 1.5, 3e4),
            ],
            vec![
                spot(-1.7, 10.2, 2.0, 1.3, -0.4, 1e5),
                SimSpot::round(96.6, 60.4, 1.0, 4e4),
                SimSpot::round(100.5, 30.0, 1.5, 6e4),
                spot(50.0, -4.0, 0.8, 0.5, 1.1, 2e4),
                SimSpot::round(0.0, 0.0, 0.05, 1e4),
            ],
            vec![
                SimSpot::round(10.0, 30.0, 1.0, 3e4),
                SimSpot::round(70.0, 30.0, 1.0, 3e4),
                spot(40.0, 31.5, 3.5, 0.7, 0.05, 5e4),
            ],
            vec![
                SimSpot::round(60.2, 20.8, 2.0, 1e9),
                SimSpot::round(63.0, 22.0, 1.0, 5e3),
            ],
            vec![
                SimSpot::round(48.0, 30.0, 30.0, 1e7),
                SimSpot::round(12.3, 44.4, 0.7, 2e4),
            ],
            vec![SimSpot::round(-200.0, 30.0, 1.0, 1e5)],
        ]
    }

    /// Each pixel's sum and sum of squares over `images` 16-bit renders of `spots`, seeds 0 on.
    fn pixel_sums(
        w: usize,
        h: usize,
        spots: &[SimSpot],
        opts: &SimOptions,
        images: u64,
    ) -> (Vec<f64>, Vec<f64>) {
        let (mut sum, mut sum2) = (vec![0.0; w * h], vec![0.0; w * h]);
        for seed in 0..images {
            let px: Vec<u16> = render_pixels(
                w,
                h,
                spots,
                opts,
                opts.given_speckle(),
                seed,
                &mut StdRng::seed_from_u64(seed),
            );
            for ((s, s2), &v) in sum.iter_mut().zip(&mut sum2).zip(&px) {
                *s += f64::from(v);
                *s2 += f64::from(v) * f64::from(v);
            }
        }
        (sum, sum2)
    }

    fn full_image<T: SimPixel>(w: usize, h: usize, spots: &[SimSpot], opts: &SimOptions) -> Vec<T> {
        let mut buf = vec![T::from_dn(0); w * h];
        render_spots(
            &mut buf,
            w,
            h,
            w,
            spots,
            &opts.sensor_model(),
            &mut noiseless,
        )
        .unwrap();
        buf
    }

    #[test]
    fn noiseless_windows_equal_the_whole_image_render() {
        let (w, h) = (97, 61);
        for bits in [8, 16] {
            let opts = SimOptions {
                noise: false,
                bit_depth: bits,
                ..SimOptions::default()
            };
            for (i, spots) in layouts().iter().enumerate() {
                let mut rng = StdRng::seed_from_u64(1);
                if bits == 8 {
                    let fast: Vec<u8> =
                        render_pixels(w, h, spots, &opts, opts.given_speckle(), 0, &mut rng);
                    assert!(
                        fast == full_image::<u8>(w, h, spots, &opts),
                        "layout {i}, 8 bit"
                    );
                } else {
                    let fast: Vec<u16> =
                        render_pixels(w, h, spots, &opts, opts.given_speckle(), 0, &mut rng);
                    assert!(
                        fast == full_image::<u16>(w, h, spots, &opts),
                        "layout {i}, 16 bit"
                    );
                }
            }
        }
    }

    /// Mean, contrast and the correlation of neighbours (lag 1 and 3 px along rows) of a
    /// pattern.
    fn pattern_stats(field: &[f64], nx: usize) -> (f64, f64, f64, f64) {
        let n = field.len() as f64;
        let mean = field.iter().sum::<f64>() / n;
        let var = field.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        let corr = |lag: usize| {
            let (mut s, mut k) = (0.0, 0.0);
            for (i, v) in field.iter().enumerate() {
                if i % nx + lag < nx {
                    s += (v - mean) * (field[i + lag] - mean);
                    k += 1.0;
                }
            }
            s / k / var
        };
        (mean, var.sqrt() / mean, corr(1), corr(3))
    }

    #[test]
    fn speckle_has_the_contrast_and_grain_asked() {
        for (contrast, grain) in [
            (1.0, 1.0),
            (0.6, 1.5),
            (0.3, 1.0),
            (0.3, 0.1),
            (0.15, 2.0),
            (0.3, 0.5),
            // Drawn as a Gaussian field.
            (0.05, 1.0),
            (0.03, 0.4),
        ] {
            let (nx, ny) = (240, 200);
            let field = speckle_pattern(
                (0, 0),
                (nx, ny),
                contrast,
                grain,
                White::Drawn(&mut StdRng::seed_from_u64(7)),
            );
            let (mean, c, r1, r3) = pattern_stats(&field, nx);
            // About nx ny / (4 pi grain^2) independent grains (at least one per pixel): the
            // mean and the contrast within a few of their standard errors.
            let grains = (nx * ny) as f64 / (4.0 * std::f64::consts::PI * grain * grain).max(1.0);
            let se = contrast / grains.sqrt();
            assert!(
                (mean - 1.0).abs() < 5.0 * se,
                "{contrast} {grain}: mean {mean}"
            );
            assert!(
                (c / contrast - 1.0).abs() < 0.05 + 5.0 * se,
                "{contrast} {grain}: contrast {c}"
            );
            assert!(field.iter().all(|&v| v >= 0.0));
            // The intensity's autocorrelation exp(-d^2 / (2 grain^2)).
            let expect = |d: f64| (-0.5 * d * d / (grain * grain)).exp();
            assert!((r1 - expect(1.0)).abs() < 0.05, "{grain}: lag 1 {r1}");
            assert!((r3 - expect(3.0)).abs() < 0.05, "{grain}: lag 3 {r3}");
        }
        // Reproducible from the generator's state, different for another.
        let drawn = |seed| {
            speckle_pattern(
                (0, 0),
                (20, 10),
                0.3,
                1.0,
                White::Drawn(&mut StdRng::seed_from_u64(seed)),
            )
        };
        assert_eq!(drawn(1), drawn(1));
        assert_ne!(drawn(1), drawn(2));
    }

    #[test]
    fn a_view_s_speckle_is_the_same_wherever_a_window_covers_it() {
        // Two windows of one view overlapping by 12 x 7 pixels, and the same statistics as a
        // drawn pattern's.
        let (contrast, grain) = (0.3, 1.0);
        let a = speckle_pattern((100, 50), (20, 10), contrast, grain, White::Fixed(9));
        let b = speckle_pattern((108, 53), (20, 10), contrast, grain, White::Fixed(9));
        for y in 53..60 {
            for x in 108..120 {
                let (va, vb) = (a[(y - 50) * 20 + (x - 100)], b[(y - 53) * 20 + (x - 108)]);
                assert!((va - vb).abs() < 1e-12, "({x}, {y}): {va} vs {vb}");
            }
        }
        // Another view (seed) sees another pattern.
        let other = speckle_pattern((100, 50), (20, 10), contrast, grain, White::Fixed(10));
        assert!(a.iter().zip(&other).all(|(p, q)| (p - q).abs() > 0.0));
        let (nx, ny) = (240, 200);
        let field = speckle_pattern((7, 3), (nx, ny), contrast, grain, White::Fixed(11));
        let (mean, c, r1, r3) = pattern_stats(&field, nx);
        let se = contrast / ((nx * ny) as f64 / (4.0 * std::f64::consts::PI)).sqrt();
        assert!((mean - 1.0).abs() < 5.0 * se, "mean {mean}");
        assert!((c / contrast - 1.0).abs() < 0.05 + 5.0 * se, "contrast {c}");
        assert!((r1 - (-0.5f64).exp()).abs() < 0.05, "lag 1 {r1}");
        assert!((r3 - (-4.5f64).exp()).abs() < 0.05, "lag 3 {r3}");
    }

    #[test]
    fn speckled_spots_keep_their_mean_light_and_scatter_it_by_the_contrast() {
        // Noiseless 16-bit renders: the pixel's spread over patterns is the speckle alone.
        let (w, h) = (40, 36);
        let spots = [spot(20.3, 17.6, 2.5, 1.8, 0.4, 1e5)];
        let contrast = 0.4;
        let opts = SimOptions {
            noise: false,
            bit_depth: 16,
            speckle_contrast: contrast,
            speckle_grain_px: 1.2,
            ..SimOptions::default()
        };
        let m = opts.sensor_model();
        let images = 400;
        let (sum, sum2) = pixel_sums(w, h, &spots, &opts, images);
        let n = images as f64;
        let (mut checked, mut ratio) = (0, 0.0);
        for y in 0..h {
            for x in 0..w {
                let light = spots[0].electrons * pixel_fraction(&spots[0], x as f64, y as f64);
                let light_dn = light / m.gain_e_per_dn;
                if light_dn < 200.0 {
                    continue;
                }
                let i = y * w + x;
                let mean = sum[i] / n;
                let sd = (sum2[i] / n - mean * mean).max(0.0).sqrt();
                let expect = m.black_level_dn + (m.background_e + light) / m.gain_e_per_dn;
                // The mean within 5 standard errors, the spread within 20 %.
                let se = contrast * light_dn / n.sqrt();
                assert!(
                    (mean - expect).abs() < 5.0 * se + 1.0,
                    "({x}, {y}): {mean} vs {expect}"
                );
                assert!(
                    (sd / (contrast * light_dn) - 1.0).abs() < 0.2,
                    "({x}, {y}): {sd} vs {}",
                    contrast * light_dn
                );
                ratio += sd / (contrast * light_dn);
                checked += 1;
            }
        }
        assert!(checked > 40, "{checked}");
        assert!(
            (ratio / f64::from(checked) - 1.0).abs() < 0.05,
            "{}",
            ratio / f64::from(checked)
        );
        // The background far from the spot is untouched.
        let clean = full_image::<u16>(w, h, &[], &opts);
        let px: Vec<u16> = render_pixels(
            w,
            h,
            &spots,
            &opts,
            opts.given_speckle(),
            1,
            &mut StdRng::seed_from_u64(1),
        );
        assert_eq!(px[0], clean[0]);
    }

    #[test]
    fn the_background_ramp_rises_by_its_dn_across_the_image() {
        let (w, h) = (64, 48);
        let spots = [SimSpot::round(30.2, 20.7, 1.5, 3e4)];
        for (angle, noise) in [(0.0, false), (0.0, true), (1.2, false), (-2.5, true)] {
            let opts = SimOptions {
                noise,
                bit_depth: 16,
                background_ramp_dn: 2000.0,
                background_ramp_angle_rad: angle,
                ..SimOptions::default()
            };
            let m = opts.sensor_model();
            let flat = m.black_level_dn + m.background_e / m.gain_e_per_dn;
            let mut rng = StdRng::seed_from_u64(3);
            let px: Vec<u16> =
                render_pixels(w, h, &spots, &opts, opts.given_speckle(), 0, &mut rng);
            let (s, c) = f64::sin_cos(angle);
            let along = |x: f64, y: f64| x * c + y * s;
            let corners = [(0.0, 0.0), (63.0, 0.0), (0.0, 47.0), (63.0, 47.0)];
            let lo = corners
                .iter()
                .map(|p| along(p.0, p.1))
                .fold(f64::INFINITY, f64::min);
            let hi = corners
                .iter()
                .map(|p| along(p.0, p.1))
                .fold(f64::NEG_INFINITY, f64::max);
            let (mut chi2, mut count) = (0.0, 0.0);
            for y in 0..h {
                for x in 0..w {
                    let (fx, fy) = (x as f64, y as f64);
                    let ramp = 2000.0 * (along(fx, fy) - lo) / (hi - lo);
                    let light = spots[0].electrons * pixel_fraction(&spots[0], fx, fy);
                    let expect = flat + ramp + light / m.gain_e_per_dn;
                    let v = f64::from(px[y * w + x]);
                    if noise {
                        // Shot noise of the ramp's light too.
                        let charge = m.background_e + ramp * m.gain_e_per_dn + light;
                        let var = (charge + m.read_noise_e * m.read_noise_e)
                            / (m.gain_e_per_dn * m.gain_e_per_dn)
                            + 1.0 / 12.0;
                        chi2 += (v - expect) * (v - expect) / var;
                        count += 1.0;
                    } else {
                        assert!(
                            (v - expect).abs() <= 0.5 + 1e-6,
                            "({x}, {y}): {v} vs {expect}"
                        );
                    }
                }
            }
            if noise {
                assert!(
                    (chi2 / count - 1.0).abs() < 0.1,
                    "angle {angle}: {}",
                    chi2 / count
                );
            }
        }
    }

    #[test]
    fn overlapping_windows_merge_into_disjoint_ones() {
        let win = |x0, y0, x1, y1| Window { x0, y0, x1, y1 };
        // The third window bridges the first two, which do not meet.
        let merged = merged_windows(
            [
                win(0, 0, 4, 4),
                win(10, 0, 14, 4),
                win(3, 2, 11, 3),
                win(20, 20, 21, 21),
            ]
            .into_iter(),
        );
        assert_eq!(merged, vec![win(0, 0, 14, 4), win(20, 20, 21, 21)]);
        // Reach 9 px, clipped to the 10 x 10 image.
        let s = SimSpot::round(-3.5, 2.25, 1.0, 1.0);
        assert_eq!(Window::around(&s, 10, 10), Some(win(0, 0, 6, 9)));
        assert_eq!(
            Window::around(&SimSpot::round(-12.5, 2.0, 1.0, 1.0), 10, 10),
            None
        );
    }

    #[test]
    fn noisy_spots_have_the_expected_mean_and_spread() {
        // Overlapping spots and one over the border, 16-bit (noise >> 1 DN, so the mean of the
        // rounded values is the mean charge in DN).
        let (w, h) = (48, 40);
        let spots = [
            spot(20.3, 18.6, 3.5, 2.0, 0.7, 6e4),
            SimSpot::round(26.1, 22.0, 2.5, 4e4),
            SimSpot::round(46.8, 5.5, 2.0, 3e4),
        ];
        let opts = SimOptions {
            bit_depth: 16,
            ..SimOptions::default()
        };
        let m = opts.sensor_model();
        let images = 300;
        let (sum, sum2) = pixel_sums(w, h, &spots, &opts, images);
        let n = images as f64;
        let (mut chi2, mut var_ratio, mut lit) = (0.0, 0.0, 0);
        for y in 0..h {
            for x in 0..w {
                let light: f64 = spots
                    .iter()
                    .map(|s| s.electrons * pixel_fraction(s, x as f64, y as f64))
                    .sum();
                if light < 50.0 {
                    continue;
                }
                let charge = m.background_e + light;
                let expect = m.black_level_dn + charge / m.gain_e_per_dn;
                let var = (charge + m.read_noise_e * m.read_noise_e) / m.gain_e_per_dn.powi(2)
                    + 1.0 / 12.0;
                let i = y * w + x;
                let mean = sum[i] / n;
                let z = (mean - expect) / (var / n).sqrt();
                assert!(z.abs() < 5.0, "pixel ({x}, {y}): z = {z}");
                chi2 += z * z;
                var_ratio += (sum2[i] - n * mean * mean) / (n - 1.0) / var;
                lit += 1;
            }
        }
        let dof = f64::from(lit);
        assert!(lit > 100, "{lit}");
        assert!(
            (chi2 - dof).abs() < 5.0 * (2.0 * dof).sqrt(),
            "{chi2} over {lit}"
        );
        // Sample variances of n Gaussian values: relative spread sqrt(2 / (n - 1)) each.
        let spread = var_ratio / dof - 1.0;
        assert!(
            spread.abs() < 5.0 * (2.0 / (n - 1.0) / dof).sqrt(),
            "{spread}"
        );
    }

    #[test]
    fn table_draws_the_distribution_within_half_an_entry() {
        let n = TABLE_LEN as f64;
        for (bits, background_e, read_noise_e, black_level_e) in [
            (8, 1000.0, 15.0, 400.0),
            (16, 1000.0, 15.0, 400.0),
            (16, 8.0, 0.4, 400.0),
            (16, 20.0, 30.0, 0.0),
            (8, 0.0, 0.0, 400.0),
        ] {
            let opts = SimOptions {
                bit_depth: bits,
                background_e,
                read_noise_e,
                black_level_e,
                ..SimOptions::default()
            };
            let model = opts.sensor_model();
            let table = BackgroundTable::<u16>::new(&model, model.full_scale_dn);
            let (first, pmf) = background_pmf(&model, model.full_scale_dn);
            let total: f64 = pmf.iter().sum();
            assert!((total - 1.0).abs() < 1e-12, "{total}");
            // P(DN <= k) of the draws: the central entries, 1 / N each, and the tails, the
            // lowest and highest 1 / N of the distribution.
            let (mut f, mut below) = (0.0, 0);
            for (k, p) in pmf.iter().enumerate() {
                f += p;
                let dn = first + k as u16;
                while below < TABLE_LEN - 2 && table.central[below + 1] <= dn {
                    below += 1;
                }
                let g = f.min(1.0 / n) + below as f64 / n + (f - (1.0 - 1.0 / n)).max(0.0);
                assert!(
                    (g - f).abs() <= 0.5 / n + 1e-12,
                    "{bits} bit, {background_e} e: DN {dn}: {g} vs {f}"
                );
            }
            // The tail draws follow the distribution's lowest and highest 1 / N.
            let mut rng = StdRng::seed_from_u64(3);
            for (index, lowest) in [(0, true), (u16::MAX, false)] {
                let draws = 20_000;
                let mut cond = 0.0;
                let mut mean = 0.0;
                let mut var = 0.0;
                let mut f = 0.0;
                for (k, p) in pmf.iter().enumerate() {
                    let before = f;
                    f += p;
                    let tail = if lowest {
                        f.min(1.0 / n) - before.min(1.0 / n)
                    } else {
                        (f - (1.0 - 1.0 / n)).max(0.0) - (before - (1.0 - 1.0 / n)).max(0.0)
                    } * n;
                    let dn = f64::from(first) + k as f64;
                    cond += tail;
                    mean += tail * dn;
                    var += tail * dn * dn;
                }
                var -= mean * mean;
                assert!((cond - 1.0).abs() < 1e-6, "{cond}");
                let drawn = (0..draws)
                    .map(|_| f64::from(table.tail(index, &mut rng)))
                    .sum::<f64>()
                    / f64::from(draws);
                assert!(
                    (drawn - mean).abs() <= 5.0 * (var.max(0.0) / f64::from(draws)).sqrt() + 1e-9,
                    "{bits} bit, {background_e} e, tail {index}: {drawn} vs {mean}"
                );
            }
        }
    }

    #[test]
    fn background_tables_are_kept_per_model_and_pixel_type() {
        let m = SensorModel {
            background_e: 321.0,
            ..SimOptions::default().sensor_model()
        };
        let a = background_table::<u8>(&m, 255);
        assert!(Arc::ptr_eq(&a, &background_table::<u8>(&m, 255)));
        let other = SensorModel {
            read_noise_e: 16.0,
            ..m
        };
        assert!(!Arc::ptr_eq(&a, &background_table::<u8>(&other, 255)));
        let wide = background_table::<u16>(&m, 255);
        assert!(
            wide.central
                .iter()
                .zip(a.central.iter())
                .all(|(&w, &n)| w == u16::from(n))
        );
    }

    #[test]
    fn normal_mass_matches_known_values() {
        let inf = f64::INFINITY;
        let close = |a: f64, b: f64, rel: f64| (a - b).abs() <= rel * b.abs();
        assert!(close(normal_mass(-inf, inf), 1.0, 1e-14));
        assert!(close(normal_mass(-inf, 0.0), 0.5, 1e-14));
        assert!(close(normal_mass(1.0, 2.0), 0.135_905_121_983_277_9, 1e-13));
        assert!(close(
            normal_mass(-inf, -3.0),
            1.349_898_031_630_094_6e-3,
            1e-13
        ));
        assert!(close(
            normal_mass(6.0, inf),
            9.865_876_450_376_946e-10,
            1e-10
        ));
        assert_eq!(normal_mass(2.0, 1.0), 0.0);
    }

    /// A lit room: every pixel gains the ambient quarter, the lamps' glows rise to at least half
    /// their peak somewhere in the view (their centres are in it) and never above three peaks;
    /// the same in every frame of a camera, other in another camera's view.
    #[test]
    fn a_lit_room_adds_its_ambient_and_lamps_per_view() {
        let (w, h) = (320, 256);
        let opts = SimOptions {
            noise: false,
            room_light_dn: 40.0,
            ..SimOptions::default()
        };
        let flat = SimOptions {
            noise: false,
            ..SimOptions::default()
        };
        let render = |o: &SimOptions, view: u64| -> Vec<u16> {
            render_pixels(w, h, &[], o, None, view, &mut StdRng::seed_from_u64(9))
        };
        let base = render(&flat, 3);
        let lit = render(&opts, 3);
        let rise: Vec<f64> = lit
            .iter()
            .zip(&base)
            .map(|(&a, &b)| f64::from(a) - f64::from(b))
            .collect();
        let lo = rise.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = rise.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!((lo - 10.0).abs() <= 1.0, "ambient {lo} DN for 10");
        assert!((29.0..=131.0).contains(&hi), "crest {hi} DN");
        assert_eq!(render(&opts, 3), lit, "fixed to the view");
        assert_ne!(render(&opts, 4), lit, "another view's lamps");
    }

    /// A spot's lens ghost: at its image point mirrored through the principal point, with the
    /// fraction of its light asked, blurred.
    #[test]
    fn a_spots_ghost_lies_mirrored_through_the_principal_point() {
        let rig = gyrocal_io::files::rig::Rig::paper_binned(4);
        let camera = rig.cameras[0].model.expect("a true camera");
        let (w, h) = (camera.sensor.width as usize, camera.sensor.height as usize);
        let spot = SimSpot {
            u: 60.3,
            v: 50.7,
            sigma_major: 1.5,
            sigma_minor: 1.5,
            angle: 0.0,
            electrons: 400_000.0,
        };
        // 16 bits, so that the ghost's faint wings are not rounded away.
        let opts = SimOptions {
            noise: false,
            bit_depth: 16,
            ghost_fraction: 0.2,
            ghost_blur: 2.0,
            ..SimOptions::default()
        };
        let model = opts.sensor_model();
        let mut spots = vec![spot];
        let ghost = SimSpot {
            u: 2.0 * camera.cx - spot.u,
            v: 2.0 * camera.cy - spot.v,
            sigma_major: 3.0,
            sigma_minor: 3.0,
            electrons: 80_000.0,
            ..spot
        };
        spots.push(ghost);
        let expect: Vec<u16> = full_image(w, h, &spots, &opts);
        // What render_camera_image adds to the blob's own spot, through the same renderer.
        let with: Vec<u16> = {
            let mut all = vec![spot];
            all.extend(ghost_spots(&camera, &[spot], &opts, w, h));
            full_image(w, h, &all, &opts)
        };
        assert_eq!(with, expect);
        // The ghost's light sums to its fraction of the spot's, over the image without it.
        let without: Vec<u16> = full_image(w, h, &[spot], &opts);
        let (gx, gy) = (ghost.u.round() as usize, ghost.v.round() as usize);
        let mut sum = 0.0;
        for y in gy - 12..=gy + 12 {
            for x in gx - 12..=gx + 12 {
                sum += f64::from(with[y * w + x]) - f64::from(without[y * w + x]);
            }
        }
        let electrons = sum * model.gain_e_per_dn;
        assert!((electrons / 80_000.0 - 1.0).abs() < 0.02, "{electrons} e-");
    }

    /// Blooming: a spot ten times brighter than the full well saturates a trail along its
    /// column, not its row, and keeps its charge (noiseless, 16 bits: the full scale is the
    /// full well).
    #[test]
    fn a_blooming_spot_spills_along_its_column_and_keeps_its_charge() {
        let (w, h) = (64, 96);
        let spot = SimSpot::round(30.4, 47.6, 1.0, 600_000.0);
        let opts = |blooming| SimOptions {
            noise: false,
            bit_depth: 16,
            blooming,
            ..SimOptions::default()
        };
        let render = |o: &SimOptions| -> Vec<u16> {
            render_pixels(w, h, &[spot], o, None, 0, &mut StdRng::seed_from_u64(1))
        };
        let (clipped, bloomed) = (render(&opts(false)), render(&opts(true)));
        let m = opts(true).sensor_model();
        let full = m.full_scale_dn;
        let saturated = |img: &[u16], along_column: bool| -> usize {
            // The longest run of saturated pixels through the spot's centre.
            let (cx, cy) = (spot.u.round() as usize, spot.v.round() as usize);
            if along_column {
                (0..h).filter(|&y| img[y * w + cx] >= full).count()
            } else {
                (0..w).filter(|&x| img[cy * w + x] >= full).count()
            }
        };
        // The central column holds about 38 % of the 600 000 e-: eleven 20 000 e- wells.
        let (before, after) = (saturated(&clipped, true), saturated(&bloomed, true));
        assert!(
            before <= 5 && (10..=12).contains(&after),
            "{before} -> {after}"
        );
        assert_eq!(saturated(&bloomed, false), saturated(&clipped, false));
        let charge = |img: &[u16]| -> f64 {
            let bg = m.black_level_dn + m.background_e / m.gain_e_per_dn;
            img.iter().map(|&v| f64::from(v) - bg).sum::<f64>() * m.gain_e_per_dn
        };
        // Each full well reads its black level short of the converter's full scale (400 e- of
        // the 20 000, 2 %).
        let read = charge(&bloomed);
        assert!(read < 600_000.0 && read > 0.97 * 600_000.0, "{read}");
        assert!(charge(&clipped) < 0.7 * 600_000.0);
        // Below the full well, nothing changes.
        let faint = SimSpot::round(30.4, 47.6, 1.0, 20_000.0);
        let r = |b| -> Vec<u16> {
            render_pixels(
                w,
                h,
                &[faint],
                &opts(b),
                None,
                0,
                &mut StdRng::seed_from_u64(1),
            )
        };
        assert_eq!(r(true), r(false));
    }
}
