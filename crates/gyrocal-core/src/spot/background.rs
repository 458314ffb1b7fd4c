//! Tiled background and noise estimate, and the per-tile thresholds.
//!
//! The image is split into at most [`MAX_TILES_PER_AXIS`]² tiles of about `tile_size` pixels
//! (tiles are made larger when the image would need more; tile widths are multiples of 64 px,
//! the labelling's block). In each tile a sparse grid of 4 rows x 16 columns of pixels is
//! sampled (8 x 32 when the image has fewer than 9 tiles), the sampled rows read across the
//! whole image so that memory is read sequentially (only 4 rows of a 128-row tile are
//! touched). The sample's median and MAD start two
//! rounds of clipping: mean and standard deviation of the samples within `max(3 sigma, 2 DN)`
//! of the current centre. The tile's level is the final clipped mean; the noise, which varies
//! slowly over an image, is pooled over the tile and its 8 neighbours (up to 576 samples, so
//! about 3 % precision), corrected for the 3-sigma truncation (x 1/0.98658) and floored at
//! `1/sqrt(12)` DN, the quantisation noise, so a noiseless synthetic image still gets a sensible
//! threshold. A spot covering less than half a tile's samples does not move the median; the
//! clip then removes it from the mean.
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
    pub(crate) level: [f32; MAX_TILES],
    pub(crate) noise: [f32; MAX_TILES],
    /// A pixel is above threshold when its value is `> thr`.
    pub(crate) thr: [u16; MAX_TILES],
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
            noise: [0.0; MAX_TILES],
            thr: [0; MAX_TILES],
        };
        t.level[0] = level as f32;
        t.noise[0] = noise as f32;
        t
    }

    /// Estimates level and noise per tile (see the module documentation).
    pub(crate) fn estimate<P: Pixels>(
        px: P,
        width: usize,
        height: usize,
        stride: usize,
        tile_size: usize,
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
            noise: [0.0; MAX_TILES],
            thr: [0; MAX_TILES],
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
        let mut samples = [0u16; ROW_SAMPLES];
        let mut scratch = [0u16; MAX_SAMPLES];
        let mut count = [0usize; MAX_TILES_PER_AXIS];
        // Clipped sum of squared deviations and its degrees of freedom, per tile.
        let mut ss = [0f32; MAX_TILES];
        let mut dof = [0u16; MAX_TILES];
        for j in 0..ty {
            let (y0, y1) = (t.yb[j] as usize, t.yb[j + 1] as usize);
            let rows = (y1 - y0).min(srows);
            count[..tx].fill(0);
            for r in 0..rows {
                // Rows and columns at the centres of equal strips of the tile.
                let y = y0 + ((2 * r + 1) * (y1 - y0)) / (2 * rows);
                let base = y * stride;
                for i in 0..tx {
                    let (x0, x1) = (t.xb[i] as usize, t.xb[i + 1] as usize);
                    let cols = (x1 - x0).min(scols);
                    let Some(tile) = samples.get_mut(i * per_tile..(i + 1) * per_tile) else {
                        continue;
                    };
                    for c in 0..cols {
                        let x = x0 + ((2 * c + 1) * (x1 - x0)) / (2 * cols);
                        tile[count[i]] = px.at(base + x);
                        count[i] += 1;
                    }
                }
            }
            for i in 0..tx {
                let n = count[i];
                let tile = &mut samples[i * per_tile..i * per_tile + n];
                let c = clipped_stats(tile, &mut scratch[..n]);
                let k = j * tx + i;
                t.level[k] = c.mean as f32;
                ss[k] = c.sum_sq as f32;
                dof[k] = c.count.saturating_sub(1) as u16;
            }
        }
        for j in 0..ty {
            for i in 0..tx {
                let (mut s, mut d) = (0.0f64, 0usize);
                for jj in j.saturating_sub(1)..(j + 2).min(ty) {
                    for ii in i.saturating_sub(1)..(i + 2).min(tx) {
                        s += ss[jj * tx + ii] as f64;
                        d += dof[jj * tx + ii] as usize;
                    }
                }
                let sigma = if d > 0 {
                    sqrt(s / d as f64) / 0.986_58
                } else {
                    0.0
                };
                t.noise[j * tx + i] = sigma.max(QUANTISATION_DN) as f32;
            }
        }
        t
    }

    /// Sets the integer thresholds from the levels and noises.
    pub(crate) fn set_thresholds(&mut self, threshold: Threshold) {
        for k in 0..self.tx * self.ty {
            let t = match threshold {
                Threshold::Sigma(k_sigma) => self.level[k] as f64 + k_sigma * self.noise[k] as f64,
                Threshold::Absolute(dn) => dn,
            };
            // p > t  <=>  p > floor(t) for integer p.
            self.thr[k] = libm::floor(t).clamp(0.0, u16::MAX as f64) as u16;
        }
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

/// Result of [`clipped_stats`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Clipped {
    /// Clipped mean.
    pub(crate) mean: f64,
    /// Sum of squared deviations from it of the samples kept.
    pub(crate) sum_sq: f64,
    /// Samples kept.
    pub(crate) count: usize,
}

/// Clipped mean of integer samples, starting from the median and MAD (see the module
/// documentation). `scratch` is the same length as `samples`.
pub(crate) fn clipped_stats(samples: &mut [u16], scratch: &mut [u16]) -> Clipped {
    let n = samples.len();
    if n == 0 {
        return Clipped {
            mean: 0.0,
            sum_sq: 0.0,
            count: 0,
        };
    }
    let mid = n / 2;
    let med = *samples.select_nth_unstable(mid).1;
    for (d, &s) in scratch.iter_mut().zip(samples.iter()) {
        *d = s.abs_diff(med);
    }
    let mad = *scratch.select_nth_unstable(mid).1;
    let mut out = Clipped {
        mean: med as f64,
        sum_sq: 0.0,
        count: n,
    };
    let mut sigma = 1.4826 * mad as f64;
    for _ in 0..2 {
        let half = (3.0 * sigma).max(2.0);
        let centre = out.mean;
        let (mut cnt, mut sum, mut sum2) = (0usize, 0.0f64, 0.0f64);
        for &s in samples.iter() {
            let d = s as f64 - centre;
            if abs(d) <= half {
                cnt += 1;
                sum += d;
                sum2 += d * d;
            }
        }
        if cnt < 2 {
            break;
        }
        let mean = sum / cnt as f64;
        out = Clipped {
            mean: centre + mean,
            sum_sq: (sum2 - sum * mean).max(0.0),
            count: cnt,
        };
        sigma = sqrt(out.sum_sq / (cnt - 1) as f64);
    }
    out
}
