//! Tiled background and noise estimate, and the per-tile thresholds.
//!
//! The image is split into at most [`MAX_TILES_PER_AXIS`]² tiles of about `tile_size` pixels
//! (tiles are made larger when the image would need more; tile widths are multiples of 64 px,
//! the labelling's block). In each tile a sparse grid of 4 rows x 16 columns of pixels is
//! sampled (8 x 32 when the image has fewer than 9 tiles), the sampled rows read across the
//! whole image so that memory is read sequentially (only 4 rows of a 128-row tile are
//! touched). The background of a tile is a plane, not a constant: screens are lit unevenly,
//! and a ramp of a few DN across a tile, taken for noise, would hide a speckled spot's excess
//! noise (the fit's chi-square is judged against it) and, taken for level, put the threshold
//! below the tile's brighter corner. The sample's median and MAD (counted, not sorted: a
//! tile's samples span a few tens of DN) start up to three rounds of clipping: a
//! least-squares plane through the samples within `max(3 sigma, 2 DN)` of the current plane,
//! `sigma` the residuals' standard deviation; a round that keeps the samples of the round
//! before would give its plane again, and ends them. The tile's level is the plane at its centre, its
//! slopes the plane's; the noise, which varies slowly over an image, is the residuals' standard
//! deviation pooled over the tile and its 8 neighbours (up to 576 samples, so about 3 %
//! precision), corrected for the 3-sigma truncation (x 1/0.98658) and floored at `1/sqrt(12)`
//! DN, the quantisation noise, so a noiseless synthetic image still gets a sensible threshold.
//! A spot covering less than half a tile's samples does not move the median; the clip then
//! removes it from the plane.
//!
//! A plane does not follow every background: a lit room's lamps make glows a few hundred
//! pixels wide, a bowl of up to 12 DN within a tile of 128 px, whose residuals were taken for
//! noise (2.5 DN where the pixels have 0.58, `tests/spot_background.rs`) and whose crests passed
//! the threshold. Each sample is therefore read with its right-hand neighbour, and the
//! differences (clipped about their median, pooled like the residuals) give the pixels' noise,
//! which no smooth background reaches (pixel noise uncorrelated between neighbours, as a raw
//! sensor's is). A tile whose plane residuals exceed that by 30 % (and 0.2 DN) misses its
//! background's shape; an image with such a tile is estimated again on tiles a quarter the size
//! (32 px at least, `spot::detect_spots`), whose noise is then the differences' everywhere. The
//! threshold is set in units of the spread about the plane (the noise, and the plane's misfit
//! where there is one), so a glow's crest stays below it; the fits use the pixels' noise, since
//! each fits its own background level. An image without such a tile is estimated as before.
//!
//! The threshold of a pixel is the tile's plane at its row, plus `k spread`, plus the plane's
//! rise over half the tile's width (the labelling compares a whole block of a row with one
//! value): exact along the columns, conservative along the rows by at most that rise.
//!
//! All scratch is fixed-size on the stack (about 20 KiB).

use super::Threshold;
use crate::math::{abs, sqrt};

use super::image::{BLOCK, Pixels};

/// Largest number of background tiles along either axis.
pub const MAX_TILES_PER_AXIS: usize = 32;
const MAX_TILES: usize = MAX_TILES_PER_AXIS * MAX_TILES_PER_AXIS;
const SAMPLE_ROWS: usize = 4;
const SAMPLE_COLS: usize = 16;
/// With fewer than 9 tiles (no full neighbourhood to pool the noise over), each tile is
/// sampled 4 times more densely.
const DENSE_ROWS: usize = 8;
const DENSE_COLS: usize = 32;
const MAX_SAMPLES: usize = DENSE_ROWS * DENSE_COLS;
/// Samples of one row of tiles (either density fits: a dense row has at most 8 tiles).
const ROW_SAMPLES: usize = MAX_TILES_PER_AXIS * SAMPLE_ROWS * SAMPLE_COLS;

/// Quantisation noise of a uniform rounding error, `1/sqrt(12)` DN.
pub(crate) const QUANTISATION_DN: f64 = 0.288_675_134_594_812_9;

/// Background level, noise and threshold per tile.
#[derive(Debug, Clone)]
pub(crate) struct Tiling {
    pub(crate) tx: usize,
    pub(crate) ty: usize,
    /// Column bounds: tile column `k` holds `xb[k]..xb[k + 1]`.
    pub(crate) xb: [u32; MAX_TILES_PER_AXIS + 1],
    pub(crate) yb: [u32; MAX_TILES_PER_AXIS + 1],
    /// The background plane's value at the tile's centre (DN).
    pub(crate) level: [f32; MAX_TILES],
    /// The plane's slopes along x and y (DN per pixel).
    pub(crate) gx: [f32; MAX_TILES],
    pub(crate) gy: [f32; MAX_TILES],
    pub(crate) noise: [f32; MAX_TILES],
    /// The threshold at the tile's centre row; a pixel of row `y` is above threshold when its
    /// value is `> floor(thr + thr_gy (y - yc))` ([`Tiling::threshold_at`]).
    pub(crate) thr: [f32; MAX_TILES],
    pub(crate) thr_gy: [f32; MAX_TILES],
    /// The spread of the background about its plane (DN): the noise, and where the plane
    /// misses the background's shape, that misfit too. The threshold is set in units of it, so
    /// a glow's crest does not pass for a spot; the fits use `noise`, the pixels' own.
    pub(crate) spread: [f32; MAX_TILES],
    /// Tiles whose plane does not describe their background (its residuals well above the
    /// neighbouring pixels' differences: a lit room's glow, a shadow's edge); their noise is
    /// the differences'.
    pub(crate) structured: usize,
}

fn bounds(n: usize, tiles: usize) -> [u32; MAX_TILES_PER_AXIS + 1] {
    let mut b = [0u32; MAX_TILES_PER_AXIS + 1];
    for (k, v) in b.iter_mut().enumerate().take(tiles + 1) {
        *v = (k * n / tiles) as u32;
    }
    b
}

impl Tiling {
    /// One tile over the whole image with the given level and noise.
    pub(crate) fn uniform(width: usize, height: usize, level: f64, noise: f64) -> Self {
        let mut t = Tiling {
            tx: 1,
            ty: 1,
            xb: bounds(width, 1),
            yb: bounds(height, 1),
            level: [0.0; MAX_TILES],
            gx: [0.0; MAX_TILES],
            gy: [0.0; MAX_TILES],
            noise: [0.0; MAX_TILES],
            thr: [0.0; MAX_TILES],
            thr_gy: [0.0; MAX_TILES],
            spread: [0.0; MAX_TILES],
            structured: 0,
        };
        t.level[0] = level as f32;
        t.noise[0] = noise as f32;
        t.spread[0] = noise as f32;
        t
    }

    /// Estimates level and noise per tile (see the module documentation).
    /// `pairs_noise`: take every tile's noise from its pixels' differences (an image whose background
    /// was found to have a shape, estimated again on finer tiles); otherwise only the tiles
    /// whose planes miss their background's shape do.
    pub(crate) fn estimate<P: Pixels>(
        px: P,
        width: usize,
        height: usize,
        stride: usize,
        tile_size: usize,
        pairs_noise: bool,
    ) -> Self {
        // Tile columns are whole blocks wide (except the last), so the scan's blocks never
        // straddle two thresholds.
        let tx0 = width.div_ceil(tile_size).clamp(1, MAX_TILES_PER_AXIS);
        let tw = width.div_ceil(tx0).next_multiple_of(BLOCK);
        let tx = width.div_ceil(tw).max(1);
        let ty = height.div_ceil(tile_size).clamp(1, MAX_TILES_PER_AXIS);
        let mut xb = [0u32; MAX_TILES_PER_AXIS + 1];
        for (k, b) in xb.iter_mut().enumerate().take(tx + 1) {
            *b = (k * tw).min(width) as u32;
        }
        let mut t = Tiling {
            tx,
            ty,
            xb,
            yb: bounds(height, ty),
            level: [0.0; MAX_TILES],
            gx: [0.0; MAX_TILES],
            gy: [0.0; MAX_TILES],
            noise: [0.0; MAX_TILES],
            thr: [0.0; MAX_TILES],
            thr_gy: [0.0; MAX_TILES],
            spread: [0.0; MAX_TILES],
            structured: 0,
        };
        // The samples of a whole row of tiles, gathered row by row so that memory is read
        // sequentially (sampled rows are read across the image, not tile by tile).
        let dense = tx * ty < 9;
        let (srows, scols) = if dense {
            (DENSE_ROWS, DENSE_COLS)
        } else {
            (SAMPLE_ROWS, SAMPLE_COLS)
        };
        let per_tile = srows * scols;
        // Sampled columns of each tile column, and their offsets from its centre: the same
        // for every row of tiles, so computed once (they cost integer divisions).
        let mut col_x = [[0u32; DENSE_COLS]; MAX_TILES_PER_AXIS];
        let mut col_dx = [[0f32; DENSE_COLS]; MAX_TILES_PER_AXIS];
        let mut ncols = [0usize; MAX_TILES_PER_AXIS];
        for i in 0..tx {
            let (x0, x1) = (t.xb[i] as usize, t.xb[i + 1] as usize);
            let cols = (x1 - x0).min(scols);
            let (xc, _) = centre(x0, x1, 0, 0);
            for c in 0..cols {
                let x = x0 + ((2 * c + 1) * (x1 - x0)) / (2 * cols);
                col_x[i][c] = x as u32;
                col_dx[i][c] = (x as f64 - xc) as f32;
            }
            ncols[i] = cols;
        }
        let mut samples = [0u16; ROW_SAMPLES];
        // Each sample's difference with its right-hand neighbour (0 at the image's last
        // column, which has none): free of the background's slope and curve.
        let mut diffs = [0u16; ROW_SAMPLES];
        let mut scratch = [0u16; MAX_SAMPLES];
        let mut at = [(0f32, 0f32); MAX_SAMPLES];
        let mut count = [0usize; MAX_TILES_PER_AXIS];
        // Clipped sum of squared deviations and its degrees of freedom, per tile.
        let mut ss = [0f32; MAX_TILES];
        let mut dof = [0u16; MAX_TILES];
        // The same of the neighbours' differences.
        let mut dss = [0f32; MAX_TILES];
        let mut dcnt = [0u16; MAX_TILES];
        for j in 0..ty {
            let (y0, y1) = (t.yb[j] as usize, t.yb[j + 1] as usize);
            let rows = (y1 - y0).min(srows);
            let (_, yc) = centre(0, 0, y0, y1);
            // Rows and columns at the centres of equal strips of the tile.
            let mut row_dy = [0f32; DENSE_ROWS];
            count[..tx].fill(0);
            for r in 0..rows {
                let y = y0 + ((2 * r + 1) * (y1 - y0)) / (2 * rows);
                row_dy[r] = (y as f64 - yc) as f32;
                let base = y * stride;
                for i in 0..tx {
                    let Some(tile) = samples.get_mut(i * per_tile..(i + 1) * per_tile) else {
                        continue;
                    };
                    let Some(dtile) = diffs.get_mut(i * per_tile..(i + 1) * per_tile) else {
                        continue;
                    };
                    for &x in &col_x[i][..ncols[i]] {
                        let v = px.at(base + x as usize);
                        tile[count[i]] = v;
                        // Offset by 2^15 so that a difference is a u16 (pixels of up to 15
                        // bits differ by less; wider ones saturate, which the clip drops).
                        dtile[count[i]] = if (x as usize) + 1 < width {
                            let r = px.at(base + x as usize + 1);
                            (32768 + i32::from(r) - i32::from(v)).clamp(0, 65535) as u16
                        } else {
                            32768
                        };
                        count[i] += 1;
                    }
                }
            }
            for i in 0..tx {
                let n = count[i];
                let cols = ncols[i].max(1);
                // The samples' positions from the tile's centre, in the order gathered (row by
                // row of `cols` samples).
                for (row, dy) in at[..n].chunks_mut(cols).zip(row_dy) {
                    for (p, &dx) in row.iter_mut().zip(&col_dx[i]) {
                        *p = (dx, dy);
                    }
                }
                let tile = &mut samples[i * per_tile..i * per_tile + n];
                let c = clipped_plane(tile, &at[..n], &mut scratch[..n]);
                let k = j * tx + i;
                let d = clipped_spread(&diffs[i * per_tile..i * per_tile + n], &mut scratch[..n]);
                dss[k] = d.0 as f32;
                dcnt[k] = d.1 as u16;
                t.level[k] = c.level as f32;
                t.gx[k] = c.gx as f32;
                t.gy[k] = c.gy as f32;
                ss[k] = c.sum_sq as f32;
                dof[k] = c.dof as u16;
            }
        }
        for j in 0..ty {
            for i in 0..tx {
                let (mut s, mut d, mut ds, mut dn) = (0.0f64, 0usize, 0.0f64, 0usize);
                for jj in j.saturating_sub(1)..(j + 2).min(ty) {
                    for ii in i.saturating_sub(1)..(i + 2).min(tx) {
                        s += ss[jj * tx + ii] as f64;
                        d += dof[jj * tx + ii] as usize;
                        ds += dss[jj * tx + ii] as f64;
                        dn += dcnt[jj * tx + ii] as usize;
                    }
                }
                let sigma = if d > 0 {
                    sqrt(s / d as f64) / 0.986_58
                } else {
                    0.0
                };
                // A difference of two pixels has twice a pixel's variance.
                let pairs = if dn > 0 {
                    sqrt(ds / (2 * dn) as f64) / 0.986_58
                } else {
                    sigma
                };
                // A plane whose residuals exceed the pixels' own noise by far misses the
                // background's shape: those residuals are not noise.
                let structured = sigma > STRUCTURE_RATIO * pairs && sigma - pairs > 0.2;
                t.structured += usize::from(structured);
                let noise = if structured || pairs_noise {
                    pairs
                } else {
                    sigma
                };
                t.noise[j * tx + i] = noise.max(QUANTISATION_DN) as f32;
                t.spread[j * tx + i] = sigma.max(noise).max(QUANTISATION_DN) as f32;
            }
        }
        t
    }

    /// Sets the thresholds from the planes and noises.
    pub(crate) fn set_thresholds(&mut self, threshold: Threshold) {
        for j in 0..self.ty {
            for i in 0..self.tx {
                let k = j * self.tx + i;
                let half_width = 0.5 * (self.xb[i + 1] - self.xb[i]) as f64;
                (self.thr[k], self.thr_gy[k]) = match threshold {
                    Threshold::Sigma(k_sigma) => (
                        (self.level[k] as f64
                            + k_sigma * self.spread[k] as f64
                            + abs(self.gx[k] as f64) * half_width) as f32,
                        self.gy[k],
                    ),
                    Threshold::Absolute(dn) => (dn as f32, 0.0),
                };
            }
        }
    }

    /// The integer threshold of row `y` in tile `(j, i)`: a pixel is above it when its value is
    /// `>` it (`p > t  <=>  p > floor(t)` for integer `p`).
    #[inline]
    pub(crate) fn threshold_at(&self, j: usize, i: usize, y: usize) -> u16 {
        let k = j * self.tx + i;
        let yc = 0.5 * (self.yb[j] + self.yb[j + 1]) as f32 - 0.5;
        let t = self.thr[k] + self.thr_gy[k] * (y as f32 - yc);
        // Truncation is the floor for the non-negative values kept (NaN gives 0).
        t.clamp(0.0, u16::MAX as f32) as u16
    }

    /// The background at pixel `(x, y)` (DN), from its tile's plane.
    pub(crate) fn level_at(&self, x: f64, y: f64) -> f64 {
        let (i, j) = (
            self.col_of(x.max(0.0) as usize),
            self.row_of(y.max(0.0) as usize),
        );
        let k = j * self.tx + i;
        let (xc, yc) = centre(
            self.xb[i] as usize,
            self.xb[i + 1] as usize,
            self.yb[j] as usize,
            self.yb[j + 1] as usize,
        );
        self.level[k] as f64 + self.gx[k] as f64 * (x - xc) + self.gy[k] as f64 * (y - yc)
    }

    /// Tile column of column `x`.
    #[inline]
    pub(crate) fn col_of(&self, x: usize) -> usize {
        let k = self.xb[1..=self.tx].partition_point(|&b| b as usize <= x);
        k.min(self.tx - 1)
    }
    /// Tile row of row `y`.
    #[inline]
    pub(crate) fn row_of(&self, y: usize) -> usize {
        let k = self.yb[1..=self.ty].partition_point(|&b| b as usize <= y);
        k.min(self.ty - 1)
    }
    /// Tile index of pixel `(x, y)`.
    #[inline]
    pub(crate) fn tile_of(&self, x: usize, y: usize) -> usize {
        self.row_of(y) * self.tx + self.col_of(x)
    }

    /// Medians over the tiles of level and noise (DN).
    pub(crate) fn medians(&self) -> (f64, f64) {
        let n = self.tx * self.ty;
        let mut a = [0f32; MAX_TILES];
        a[..n].copy_from_slice(&self.level[..n]);
        let level = median_f32(&mut a[..n]);
        a[..n].copy_from_slice(&self.noise[..n]);
        (level, median_f32(&mut a[..n]))
    }
}

fn median_f32(a: &mut [f32]) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    let mid = a.len() / 2;
    let (_, m, _) = a.select_nth_unstable_by(mid, f32::total_cmp);
    *m as f64
}

/// The centre of the tile `[x0, x1) x [y0, y1)` in pixel coordinates.
fn centre(x0: usize, x1: usize, y0: usize, y1: usize) -> (f64, f64) {
    (0.5 * (x0 + x1) as f64 - 0.5, 0.5 * (y0 + y1) as f64 - 0.5)
}

/// A tile's plane residuals over its pixels' differences beyond which its background has a
/// shape the plane misses (the ratio's scatter over a tile and its neighbours is about 5 %).
const STRUCTURE_RATIO: f64 = 1.3;

/// The sum of squares and count of the differences `d - 32768` within three standard
/// deviations (from their MAD) of their median: a spot's edge or a hot pixel drops out.
fn clipped_spread(diffs: &[u16], scratch: &mut [u16]) -> (f64, usize) {
    let n = diffs.len();
    if n == 0 {
        return (0.0, 0);
    }
    let (med, mad) = median_and_mad(diffs, scratch);
    let half = (3.0 * 1.4826 * mad as f64).max(2.0);
    let (mut ss, mut cnt) = (0.0, 0usize);
    for &v in diffs {
        let r = f64::from(v) - 32768.0;
        if abs(f64::from(v) - f64::from(med)) <= half {
            ss += r * r;
            cnt += 1;
        }
    }
    (ss, cnt)
}

/// The median of non-empty `values` and their median absolute deviation from it (the upper
/// median of an even count), with `scratch` of the same length.
fn median_and_mad(values: &[u16], scratch: &mut [u16]) -> (u16, u16) {
    let mid = values.len() / 2;
    let (lo, hi) = values
        .iter()
        .fold((u16::MAX, 0u16), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    // A background's samples span a few tens of DN: counted, both order statistics are found
    // in two short passes (the same values a selection gives, at a fraction of its cost).
    if usize::from(hi - lo) < COUNTED_SPAN {
        let mut counts = [0u16; COUNTED_SPAN];
        for &v in values {
            counts[usize::from(v - lo)] += 1;
        }
        let med = lo + kth_counted(&counts, mid);
        let mut dev = [0u16; COUNTED_SPAN];
        for (k, &c) in counts.iter().enumerate() {
            if c > 0 {
                dev[usize::from((lo + k as u16).abs_diff(med))] += c;
            }
        }
        return (med, kth_counted(&dev, mid));
    }
    scratch.copy_from_slice(values);
    let med = *scratch.select_nth_unstable(mid).1;
    for (d, &s) in scratch.iter_mut().zip(values) {
        *d = s.abs_diff(med);
    }
    (med, *scratch.select_nth_unstable(mid).1)
}

/// Widest range of sample values (DN) whose order statistics are found by counting.
const COUNTED_SPAN: usize = 128;

/// The value (offset) of the `k`-th smallest (from 0) of counted values.
fn kth_counted(counts: &[u16; COUNTED_SPAN], k: usize) -> u16 {
    let mut seen = 0usize;
    for (v, &c) in counts.iter().enumerate() {
        seen += usize::from(c);
        if seen > k {
            return v as u16;
        }
    }
    (COUNTED_SPAN - 1) as u16
}

/// Result of [`clipped_plane`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct ClippedPlane {
    /// The plane's value at the samples' origin.
    pub(crate) level: f64,
    /// Its slopes.
    pub(crate) gx: f64,
    pub(crate) gy: f64,
    /// Sum of squared residuals of the samples kept.
    pub(crate) sum_sq: f64,
    /// Its degrees of freedom: samples kept less the plane's parameters.
    pub(crate) dof: usize,
}

/// A clipped least-squares plane through integer samples at positions `at` (from the tile's
/// centre), started from the median and MAD (see the module documentation). `scratch` is the
/// same length as `samples`, at most [`MAX_SAMPLES`].
pub(crate) fn clipped_plane(
    samples: &mut [u16],
    at: &[(f32, f32)],
    scratch: &mut [u16],
) -> ClippedPlane {
    let n = samples.len();
    let mut out = ClippedPlane {
        level: 0.0,
        gx: 0.0,
        gy: 0.0,
        sum_sq: 0.0,
        dof: 0,
    };
    if n == 0 {
        return out;
    }
    let (med, mad) = median_and_mad(samples, scratch);
    out.level = med as f64;
    out.dof = n.saturating_sub(1);
    let mut sigma = 1.4826 * mad as f64;
    let mut kept_before = [u64::MAX; MAX_SAMPLES.div_ceil(64)];
    // The first round's clip is as wide as the ramp makes the MAD; two more settle it.
    for round in 0..3 {
        let half = (3.0 * sigma).max(2.0);
        // Normal equations of (level, gx, gy) over the samples kept, about the current plane:
        // the six distinct sums of the symmetric matrix (the sums of 1 and of r exactly as
        // `1 * 1` and `1 * r` would add up), the residuals' sum of squares, and which samples
        // were kept.
        let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
        let mut b = [0.0f64; 3];
        let mut rr = 0.0f64;
        let mut cnt = 0usize;
        let mut kept = [0u64; MAX_SAMPLES.div_ceil(64)];
        for (k, (&s, &(x, y))) in samples.iter().zip(at).enumerate() {
            let (x, y) = (x as f64, y as f64);
            let r = s as f64 - (out.level + out.gx * x + out.gy * y);
            if abs(r) <= half {
                sx += x;
                sy += y;
                sxx += x * x;
                sxy += x * y;
                syy += y * y;
                b[0] += r;
                b[1] += x * r;
                b[2] += y * r;
                rr += r * r;
                cnt += 1;
                if let Some(w) = kept.get_mut(k / 64) {
                    *w |= 1 << (k % 64);
                }
            }
        }
        // The same samples as the round before give the same plane again.
        if round > 0 && kept == kept_before {
            break;
        }
        kept_before = kept;
        let a = [[cnt as f64, sx, sy], [sx, sxx, sxy], [sy, sxy, syy]];
        let Some((d, params)) = solve_plane(a, b, cnt) else {
            break;
        };
        // The residuals' sum of squares about the new plane, `sum (r - phi . d)^2`, from the
        // sums above (no second pass over the samples).
        let mut ss = rr;
        for u in 0..3 {
            ss -= 2.0 * d[u] * b[u];
            for v in 0..3 {
                ss += d[u] * a[u][v] * d[v];
            }
        }
        out = ClippedPlane {
            level: out.level + d[0],
            gx: out.gx + d[1],
            gy: out.gy + d[2],
            sum_sq: ss.max(0.0),
            dof: cnt.saturating_sub(params),
        };
        if out.dof == 0 {
            break;
        }
        sigma = sqrt(out.sum_sq / out.dof as f64);
    }
    out
}

/// The plane's correction from its normal equations; the constant alone when the samples kept
/// span too little to give a slope (a tile one sample wide or tall, say), with the number of
/// parameters fitted. `None` with fewer than 2 samples.
fn solve_plane(a: [[f64; 3]; 3], b: [f64; 3], cnt: usize) -> Option<([f64; 3], usize)> {
    if cnt < 2 {
        return None;
    }
    let n = a[0][0];
    // Centred second moments: the slopes' information.
    let sxx = a[1][1] - a[0][1] * a[0][1] / n;
    let syy = a[2][2] - a[0][2] * a[0][2] / n;
    let sxy = a[1][2] - a[0][1] * a[0][2] / n;
    let det = sxx * syy - sxy * sxy;
    if cnt >= 4 && sxx > 0.0 && syy > 0.0 && det > 1e-6 * sxx * syy {
        let bx = b[1] - a[0][1] * b[0] / n;
        let by = b[2] - a[0][2] * b[0] / n;
        let gx = (syy * bx - sxy * by) / det;
        let gy = (sxx * by - sxy * bx) / det;
        let level = (b[0] - gx * a[0][1] - gy * a[0][2]) / n;
        Some(([level, gx, gy], 3))
    } else {
        Some(([b[0] / n, 0.0, 0.0], 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The counted order statistics are the selection's, on either side of the counted span.
    #[test]
    fn counted_median_and_mad_are_the_selections() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for trial in 0..2000 {
            let n = 1 + (next() % 256) as usize;
            let span = [3u64, 60, 127, 128, 129, 4000][trial % 6];
            let base = (next() % 300) as u16;
            let mut values = [0u16; 256];
            for v in &mut values[..n] {
                *v = base + (next() % span) as u16;
            }
            let values = &values[..n];
            let mut sorted = [0u16; 256];
            sorted[..n].copy_from_slice(values);
            sorted[..n].sort_unstable();
            let med = sorted[n / 2];
            let mut dev = [0u16; 256];
            for (d, v) in dev.iter_mut().zip(values) {
                *d = v.abs_diff(med);
            }
            dev[..n].sort_unstable();
            let mut scratch = [0u16; 256];
            assert_eq!(
                median_and_mad(values, &mut scratch[..n]),
                (med, dev[n / 2]),
                "{values:?}"
            );
        }
    }
}
