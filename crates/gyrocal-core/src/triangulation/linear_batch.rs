//! Linear triangulation (eqs. 31-33) of many spots seen by the same cameras, vectorised: with
//! two to four cameras and no plane, the cameras' constants are gathered once and [`LANES`]
//! spots are solved side by side, each step a loop over the spots with no branch, which the
//! compiler turns into vector instructions. A spot that fails a check there is solved again on
//! its own by the per-spot solver, which gives its error.

use super::{
    CameraCheck, LinearWeighting, Observation, TriangulationError, TriangulationOptions,
    check_batch, count_failure, linear_impl, positive_finite,
};
use crate::camera::Camera;
use crate::math::{cos, sin};
use nalgebra::Vector2;

/// Summary of a [`triangulate_linear_batch`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LinearBatchSummary {
    /// Number of spots.
    pub spots: usize,
    /// Spots solved.
    pub solved: usize,
    /// Spots that failed (their points are NaN).
    pub failed: usize,
    /// The first failed spot and its error.
    pub first_failure: Option<(usize, TriangulationError)>,
}

/// Spots solved side by side by the linear batch: each step of the solution is a loop over
/// this many spots with no branch, which the compiler turns into vector instructions.
const LANES: usize = 4;

/// What the linear solution needs of a camera, gathered once per batch: eq. (16)'s scales, the
/// rows of the rotation and the translation.
#[derive(Clone, Copy)]
struct RayCamera {
    /// `d'x / sx` and `d'y` (mm per pixel).
    scale: [f64; 2],
    centre_px: [f64; 2],
    kappa1: f64,
    f: f64,
    r: [[f64; 3]; 3],
    t: [f64; 3],
}

impl RayCamera {
    fn new(c: &Camera) -> Self {
        let r = &c.rotation;
        RayCamera {
            scale: [c.sensor.dpx() / c.sx, c.sensor.dpy()],
            centre_px: [c.cx, c.cy],
            kappa1: c.kappa1,
            f: c.f,
            r: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
            t: [c.translation.x, c.translation.y, c.translation.z],
        }
    }
}

type Lanes = [f64; LANES];

/// [`LANES`] spots seen by the same `NC` cameras by the steps of `linear_solve` (eqs. 31-33,
/// the rows scaled to unit length or not, two passes from the mean optical centre `x0`),
/// computed side by side: the points, coordinate-major, and for each spot whether every check
/// passed (finite pixels, rays at least the minimum angle apart by `a . b <= 0` or
/// `|a x b|^2 cos^2 >= (a . b)^2 sin^2`, positive-definite normal equations, a finite point in
/// front of every camera). A spot that fails a check is solved again on its own, which gives
/// its error.
#[inline(always)]
fn linear_lanes<const NC: usize>(
    cams: &[RayCamera; NC],
    pixels: &[[f64; 2]],
    unit_rows: bool,
    x0: &[f64; 3],
    (cos_min, sin_min): (f64, f64),
) -> ([Lanes; 3], [bool; LANES]) {
    const { assert!(NC >= 2 && NC <= 4, "rows and rays below hold four cameras") };
    let mut good = [true; LANES];
    // rows[equation][coefficient][spot]: `(a, b, c)` and the right-hand side of eq. (31).
    let mut rows = [[[0.0; LANES]; 4]; 8];
    let mut rays = [[[0.0; LANES]; 3]; 4];
    for (c, k) in cams.iter().enumerate() {
        let [r1, r2, r3] = &k.r;
        for l in 0..LANES {
            let [u, v] = pixels[l * NC + c];
            good[l] &= u.is_finite() && v.is_finite();
            // Eq. (16) and the undistortion `Xu = Xd (1 + kappa1 rd^2)`.
            let xd = k.scale[0] * (u - k.centre_px[0]);
            let yd = k.scale[1] * (v - k.centre_px[1]);
            let s = 1.0 + k.kappa1 * (xd * xd + yd * yd);
            let (x, y) = (xd * s, yd * s);
            for a in 0..3 {
                rays[c][a][l] = x * r1[a] + y * r2[a] + k.f * r3[a];
                rows[2 * c][a][l] = x * r3[a] - k.f * r1[a];
                rows[2 * c + 1][a][l] = y * r3[a] - k.f * r2[a];
            }
            rows[2 * c][3][l] = k.f * k.t[0] - x * k.t[2];
            rows[2 * c + 1][3][l] = k.f * k.t[1] - y * k.t[2];
        }
    }
    let mut apart = [false; LANES];
    let (cos2, sin2) = (cos_min * cos_min, sin_min * sin_min);
    for i in 0..NC {
        for j in (i + 1)..NC {
            let (a, b) = (&rays[i], &rays[j]);
            for l in 0..LANES {
                let cx = a[1][l] * b[2][l] - a[2][l] * b[1][l];
                let cy = a[2][l] * b[0][l] - a[0][l] * b[2][l];
                let cz = a[0][l] * b[1][l] - a[1][l] * b[0][l];
                let cross2 = cx * cx + cy * cy + cz * cz;
                let dot = a[0][l] * b[0][l] + a[1][l] * b[1][l] + a[2][l] * b[2][l];
                apart[l] |= dot <= 0.0 || cross2 * cos2 >= dot * dot * sin2;
            }
        }
    }
    let rows = &rows[..2 * NC];
    // Unit rows: each row's products enter the normal equations and right-hand sides with the
    // weight `1 / |a|^2`, which needs no square root.
    let mut weight = [[1.0; LANES]; 8];
    if unit_rows {
        for (row, w) in rows.iter().zip(weight.iter_mut()) {
            for l in 0..LANES {
                let len2 = row[0][l] * row[0][l] + row[1][l] * row[1][l] + row[2][l] * row[2][l];
                good[l] &= positive_finite(len2);
                w[l] = 1.0 / len2;
            }
        }
    }
    // Normal equations, lower triangle `m00 m10 m11 m20 m21 m22`, and their factor as
    // `Spd3::new` makes it, lane by lane.
    let mut m = [[0.0; LANES]; 6];
    for (row, w) in rows.iter().zip(&weight) {
        for l in 0..LANES {
            let (a, b, c) = (row[0][l], row[1][l], row[2][l]);
            let (wa, wb, wc) = (w[l] * a, w[l] * b, w[l] * c);
            m[0][l] += wa * a;
            m[1][l] += wb * a;
            m[2][l] += wb * b;
            m[3][l] += wc * a;
            m[4][l] += wc * b;
            m[5][l] += wc * c;
        }
    }
    let (mut l10, mut l20, mut l21) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
    let mut inv_p = [[0.0; LANES]; 3];
    for l in 0..LANES {
        for i in [0, 2, 5] {
            good[l] &= m[i][l] > 0.0 && m[i][l].is_finite();
        }
        inv_p[0][l] = 1.0 / m[0][l];
        l10[l] = m[1][l] * inv_p[0][l];
        l20[l] = m[3][l] * inv_p[0][l];
        let p1 = m[2][l] - l10[l] * m[1][l];
        good[l] &= p1 > 1e-14 * m[2][l];
        inv_p[1][l] = 1.0 / p1;
        let e21 = m[4][l] - l20[l] * m[1][l];
        l21[l] = e21 * inv_p[1][l];
        let p2 = m[5][l] - l20[l] * m[3][l] - l21[l] * e21;
        good[l] &= p2 > 1e-14 * m[5][l];
        inv_p[2][l] = 1.0 / p2;
    }
    let mut x = x0.map(|v| [v; LANES]);
    for _ in 0..2 {
        let mut v = [[0.0; LANES]; 3];
        for (row, w) in rows.iter().zip(&weight) {
            for l in 0..LANES {
                let res = w[l]
                    * (row[3][l]
                        - (row[0][l] * x[0][l] + row[1][l] * x[1][l] + row[2][l] * x[2][l]));
                for a in 0..3 {
                    v[a][l] += row[a][l] * res;
                }
            }
        }
        for l in 0..LANES {
            let z0 = v[0][l];
            let z1 = v[1][l] - l10[l] * z0;
            let z2 = v[2][l] - l20[l] * z0 - l21[l] * z1;
            let x2 = z2 * inv_p[2][l];
            let x1 = z1 * inv_p[1][l] - l21[l] * x2;
            let x0 = z0 * inv_p[0][l] - l10[l] * x1 - l20[l] * x2;
            x[0][l] += x0;
            x[1][l] += x1;
            x[2][l] += x2;
        }
    }
    for l in 0..LANES {
        good[l] &= apart[l] && x[0][l].is_finite() && x[1][l].is_finite() && x[2][l].is_finite();
        for k in cams {
            let depth = k.r[2][0] * x[0][l] + k.r[2][1] * x[1][l] + k.r[2][2] * x[2][l] + k.t[2];
            good[l] &= positive_finite(depth);
        }
    }
    (x, good)
}

/// The linear batch over `NC` cameras: [`LANES`] spots at a time by [`linear_lanes`], and
/// every spot that fails a check there by the per-spot solver, whose outcome goes to `record`
/// (the others are solved: their points are written).
fn linear_batch_lanes<const NC: usize>(
    cameras: &[Camera],
    pixels: &[[f64; 2]],
    options: &TriangulationOptions,
    points: &mut [[f64; 3]],
    mut record: impl FnMut(usize, &mut [f64; 3], Result<[f64; 3], TriangulationError>),
) {
    let single = |s: usize| {
        let px = &pixels[s * NC..(s + 1) * NC];
        let obs = |c: usize| Observation::new(&cameras[c], Vector2::from(px[c]));
        linear_impl(NC, &obs, options, CameraCheck::Trusted).map(|p| [p.x, p.y, p.z])
    };
    let cams: [RayCamera; NC] = core::array::from_fn(|c| RayCamera::new(&cameras[c]));
    let mut x0 = [0.0; 3];
    for cam in &cameras[..NC] {
        let c = cam.centre_in_world();
        for a in 0..3 {
            x0[a] += c[a];
        }
    }
    let x0 = x0.map(|v| v / NC as f64);
    let min = options.min_ray_angle_rad;
    let limits = (cos(min), sin(min));
    let unit_rows = options.linear_weighting == LinearWeighting::UnitRows;
    let points_len = points.len();
    let blocks = points_len / LANES;
    let (solved, rest) = points.split_at_mut(blocks * LANES);
    lanes_blocks::<NC>(&cams, pixels, unit_rows, &x0, limits, solved);
    for (s, point) in solved.iter_mut().enumerate() {
        // NaN marks a spot that failed a check of the side-by-side path (a point it solves is
        // finite).
        if point[0].is_nan() {
            record(s, point, single(s));
        }
    }
    // The last few spots as one block padded with copies of the last: so that a spot's point
    // does not depend on where it falls in the batch (the same bits alone as among others).
    if !rest.is_empty() {
        let first = blocks * LANES;
        // Room for four cameras, the most this path takes.
        let mut block = [[0.0; 2]; LANES * 4];
        for l in 0..LANES {
            let s = (first + l).min(points_len - 1);
            block[l * NC..(l + 1) * NC].copy_from_slice(&pixels[s * NC..(s + 1) * NC]);
        }
        let (x, good) = linear_lanes::<NC>(&cams, &block[..LANES * NC], unit_rows, &x0, limits);
        for (l, point) in rest.iter_mut().enumerate() {
            if good[l] {
                *point = [x[0][l], x[1][l], x[2][l]];
            } else {
                record(first + l, point, single(first + l));
            }
        }
    }
}

/// [`linear_lanes`] over consecutive blocks of [`LANES`] spots, writing each block's points
/// and NaN for a spot that failed a check.
#[inline(always)]
fn lanes_blocks<const NC: usize>(
    cams: &[RayCamera; NC],
    pixels: &[[f64; 2]],
    unit_rows: bool,
    x0: &[f64; 3],
    limits: (f64, f64),
    points: &mut [[f64; 3]],
) {
    for (block, out) in pixels
        .chunks_exact(LANES * NC)
        .zip(points.chunks_exact_mut(LANES))
    {
        let (x, good) = linear_lanes::<NC>(cams, block, unit_rows, x0, limits);
        for (l, point) in out.iter_mut().enumerate() {
            *point = if good[l] {
                [x[0][l], x[1][l], x[2][l]]
            } else {
                [f64::NAN; 3]
            };
        }
    }
}

/// Linear triangulation (eqs. 31-33) of many spots seen by the same cameras, into a
/// caller-provided slice; no heap allocation. Each spot's point and error are those of
/// [`triangulate_linear_with`](super::triangulate_linear_with) on its observations (to
/// rounding): the same checks, weighting and refinement. With two to four cameras and no plane,
/// the cameras' constants are gathered once and spots are solved several at a time in vector
/// instructions (several times faster per spot), each with the same arithmetic whatever its
/// place in the batch, so that a spot gets the same bits alone as among others; otherwise spot
/// by spot.
///
/// Layout as [`triangulate_batch`](super::triangulate_batch): `pixels[s * cameras.len() + c]`
/// is spot `s` in camera `c`; `points` fixes the number of spots, and `status`, if given, has
/// the same length. Problems with the inputs as a whole are returned before anything is
/// written; a failing spot's point is NaN, its status holds the error, and the summary counts
/// it.
pub fn triangulate_linear_batch(
    cameras: &[Camera],
    pixels: &[[f64; 2]],
    options: &TriangulationOptions,
    points: &mut [[f64; 3]],
    mut status: Option<&mut [Result<(), TriangulationError>]>,
) -> Result<LinearBatchSummary, TriangulationError> {
    let nc = cameras.len();
    let spots = points.len();
    check_batch(
        cameras,
        options,
        &[
            ("pixels", Some(pixels.len()), spots.saturating_mul(nc)),
            ("status", status.as_deref().map(<[_]>::len), spots),
        ],
    )?;
    let mut summary = LinearBatchSummary {
        spots,
        solved: 0,
        failed: 0,
        first_failure: None,
    };
    // Every spot is solved unless `record` hears otherwise.
    if let Some(st) = status.as_deref_mut() {
        st.fill(Ok(()));
    }
    let record = |s: usize, point: &mut [f64; 3], outcome: Result<[f64; 3], TriangulationError>| {
        let st = match outcome {
            Ok(p) => {
                *point = p;
                Ok(())
            }
            Err(e) => {
                *point = [f64::NAN; 3];
                count_failure(&mut summary.failed, &mut summary.first_failure, s, e);
                Err(e)
            }
        };
        if let Some(out) = status.as_deref_mut() {
            out[s] = st;
        }
    };
    match (nc, options.plane.is_none()) {
        (2, true) => linear_batch_lanes::<2>(cameras, pixels, options, points, record),
        (3, true) => linear_batch_lanes::<3>(cameras, pixels, options, points, record),
        (4, true) => linear_batch_lanes::<4>(cameras, pixels, options, points, record),
        _ => {
            let mut record = record;
            for (s, point) in points.iter_mut().enumerate() {
                let px = &pixels[s * nc..(s + 1) * nc];
                let obs = |c: usize| Observation::new(&cameras[c], Vector2::from(px[c]));
                let outcome =
                    linear_impl(nc, &obs, options, CameraCheck::Trusted).map(|p| [p.x, p.y, p.z]);
                record(s, point, outcome);
            }
        }
    }
    summary.solved = spots - summary.failed;
    Ok(summary)
}
