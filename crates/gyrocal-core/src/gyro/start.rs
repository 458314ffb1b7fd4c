//! The fit's starting point from the data alone, whatever the gyro's unit, sign, axis order,
//! mounting and clock.
//!
//! Gauss-Newton converges from a start near the answer; a gyro in counts (131 per deg/s), with a
//! mirrored axis or a clock a second or more away is far from the ideal gyro that used to start
//! it. Here both streams are put on one grid of cells (two samples of the slower stream, or
//! more on a long recording): the attitude's rate over each cell (`w = -log(B_e B_s^T) / h`,
//! the sign of `dB/dt = -[w x] B`) and the gyro's mean output over it. At each clock offset
//! (a whole number of cells) the output is regressed on the rates, `g = K w + b`; the regression's
//! fit, the mean of the squared canonical correlations of `g` and `w`,
//!
//! ```text
//! rho^2 = tr(C_gg^-1 C_gw C_ww^-1 C_wg) / 3,
//! ```
//!
//! does not depend on `K` (any invertible one) or `b`, so it finds the offset before anything
//! is known of the gyro. Its sums over every offset at once are cross-correlations of the two
//! grids, computed by FFT; the offsets searched are all those at which the streams overlap by a
//! quarter of the shorter one (or those within the caller's bound). `K` and `b` are then the
//! regression's at the best offset, and the offset is placed within its cell by the parabola
//! through its neighbours. A result that cannot be trusted (no offset at which the output
//! follows the rates, or a second one almost as good, as a periodic motion gives) is an error.

use super::{
    AttitudeSample, GyroError, GyroFitOptions, GyroModel, GyroSample, MIN_CORRELATION,
    refine_offset,
};
#[cfg(test)]
use crate::math::abs;
use crate::math::{cos, sin};
use crate::parallel::Jobs;
use crate::rotation::log_so3;
use alloc::vec;
use alloc::vec::Vec;
use nalgebra::{Matrix3, Vector3};

/// Most cells of the grid: a power of two, so that the FFT of twice that many is one of the
/// radix-2 sizes (`2^16` points, a few tens of milliseconds per transform).
const MAX_CELLS: usize = 1 << 15;

/// The least overlap of the two streams at an offset searched, as a fraction of the shorter's
/// cells: below it the regression's 12 unknowns rest on too little of the motion to tell a
/// true offset from a chance one.
const MIN_OVERLAP: f64 = 0.25;

/// The least overlap in cells, whatever the streams' lengths.
const MIN_OVERLAP_CELLS: f64 = 32.0;

/// Peaks of the cells' fit whose unexplained fraction `1 - rho^2` is within this factor of the
/// best's are candidates for the offset.
const CANDIDATE_REACH: f64 = 4.0;

/// The least ratio of the typical offset's unexplained fraction to the best's, over the whole
/// overlap: 1.1 to 2.6 on a second of the tactical scenario (a chance best), 18 on four seconds
/// with 30" of attitude noise, hundreds to thousands from six seconds on.
const MIN_CONTRAST: f64 = 10.0;

/// Most candidates judged (each costs a pass over the recording).
const MAX_CANDIDATES: usize = 6;

/// A candidate whose unexplained fraction, its offset placed finely, is within this factor of
/// the best's makes the offset ambiguous.
const AMBIGUITY_FACTOR: f64 = 2.0;

/// One stream on the grid: per cell, a validity mask and the value's components, each scaled
/// by the stream's own mean and standard deviation (the statistic ignores both; the FFT's
/// rounding is then relative to the motion, not to a bias of ten thousand counts).
struct Grid {
    mask: Vec<f64>,
    value: [Vec<f64>; 3],
    /// Per component: the mean and standard deviation removed.
    mean: Vector3<f64>,
    scale: Vector3<f64>,
    /// Valid cells.
    count: usize,
}

impl Grid {
    fn new(raw: &[Option<Vector3<f64>>]) -> Grid {
        let cells = raw.len();
        let count = raw.iter().flatten().count();
        let n = count.max(1) as f64;
        let mean = raw.iter().flatten().sum::<Vector3<f64>>() / n;
        let var = raw
            .iter()
            .flatten()
            .map(|v| (v - mean).component_mul(&(v - mean)))
            .sum::<Vector3<f64>>()
            / n;
        let scale = var.map(|v| if v > 0.0 { libm::sqrt(v) } else { 1.0 });
        let mut g = Grid {
            mask: vec![0.0; cells],
            value: [vec![0.0; cells], vec![0.0; cells], vec![0.0; cells]],
            mean,
            scale,
            count,
        };
        for (c, v) in raw.iter().enumerate() {
            if let Some(v) = v {
                g.mask[c] = 1.0;
                for i in 0..3 {
                    g.value[i][c] = (v[i] - mean[i]) / scale[i];
                }
            }
        }
        g
    }

    fn at(&self, c: usize) -> Option<Vector3<f64>> {
        (self.mask[c] > 0.0)
            .then(|| Vector3::new(self.value[0][c], self.value[1][c], self.value[2][c]))
    }

    /// The ten series whose correlations give the statistic's sums: the mask, the three
    /// components and their six products.
    fn series(&self, c: usize, which: usize) -> f64 {
        const PAIRS: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
        match which {
            0 => self.mask[c],
            1..=3 => self.value[which - 1][c],
            _ => {
                let (i, j) = PAIRS[which - 4];
                self.value[i][c] * self.value[j][c]
            }
        }
    }
}

/// The sums of the regression at one offset, in the grids' scaled units.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    n: f64,
    /// Rates: sum and sum of products.
    sw: Vector3<f64>,
    sww: Matrix3<f64>,
    /// Outputs.
    sg: Vector3<f64>,
    sgg: Matrix3<f64>,
    /// `sum g w^T`.
    sgw: Matrix3<f64>,
}

impl Sums {
    /// The mean squared canonical correlation, if both covariances are positive definite.
    fn rho2(&self) -> Option<f64> {
        let n = self.n;
        let (mw, mg) = (self.sw / n, self.sg / n);
        let cww = self.sww / n - mw * mw.transpose();
        let cgg = self.sgg / n - mg * mg.transpose();
        let cgw = self.sgw / n - mg * mw.transpose();
        let lw = cww.cholesky()?;
        let lg = cgg.cholesky()?;
        // L_g^-1 C_gw L_w^-T: its squared Frobenius norm is the trace.
        let a = lg.l().solve_lower_triangular(&cgw)?;
        let m = lw.l().solve_lower_triangular(&a.transpose())?;
        let r = m.norm_squared() / 3.0;
        r.is_finite().then_some(r)
    }
}

/// Puts the streams on the grid, searches the offset and regresses `K` and the bias there.
pub(super) fn start<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    o: &GyroFitOptions,
    jobs: &J,
) -> Result<GyroModel, GyroError> {
    let dt0 = o.initial.time_offset_s;
    let (a0, a1) = (att[0].t_s, att[att.len() - 1].t_s);
    let (g0, g1) = (gyro[0].t_s, gyro[gyro.len() - 1].t_s);
    let cam = (a1 - a0) / (att.len() - 1) as f64;
    let period = (g1 - g0) / (gyro.len() - 1) as f64;
    let lo = a0.min(g0 + dt0);
    let span = a1.max(g1 + dt0) - lo;
    let cell = (2.0 * cam.max(period)).max(span / (MAX_CELLS - 1) as f64);
    let cells = ((span / cell) as usize + 1).min(MAX_CELLS);

    // The attitude's rate over each cell: from its first sample in the cell to its last, if
    // they span a quarter of it with no gap between.
    let mut rates: Vec<Option<Vector3<f64>>> = vec![None; cells];
    let mut windows: Vec<(f64, f64)> = vec![(0.0, 0.0); cells];
    let mut i = 0;
    for (c, (rate, window)) in rates.iter_mut().zip(&mut windows).enumerate() {
        let (c0, c1) = (lo + c as f64 * cell, lo + (c + 1) as f64 * cell);
        while i < att.len() && att[i].t_s < c0 {
            i += 1;
        }
        if i >= att.len() {
            break;
        }
        let (s, mut e, mut gap) = (i, i, false);
        while e + 1 < att.len() && att[e + 1].t_s < c1 {
            gap |= att[e + 1].t_s - att[e].t_s > o.max_interval_s;
            e += 1;
        }
        let h = att[e].t_s - att[s].t_s;
        if e > s && !gap && h >= 0.25 * cell {
            *rate = Some(-log_so3(&(att[e].matrix * att[s].matrix.transpose())) / h);
            *window = (att[s].t_s, att[e].t_s);
        }
    }
    let w = Grid::new(&rates);
    let gyro_grid = |dt: f64| {
        // The gyro's mean valid output over each cell, its clock put on the camera's by `dt`.
        let mut sum = vec![(Vector3::zeros(), 0usize); cells];
        for s in gyro.iter().filter(|s| !s.invalid) {
            let x = (s.t_s + dt - lo) / cell;
            if x >= 0.0 && (x as usize) < cells {
                let e = &mut sum[x as usize];
                e.0 += s.raw;
                e.1 += 1;
            }
        }
        let outputs: Vec<Option<Vector3<f64>>> = sum
            .iter()
            .map(|(s, k)| (*k > 0).then(|| s / *k as f64))
            .collect();
        Grid::new(&outputs)
    };
    let g = gyro_grid(dt0);

    // The offsets searched, in cells: every one with enough overlap, within the bound.
    let min_overlap = (MIN_OVERLAP * w.count.min(g.count) as f64).max(MIN_OVERLAP_CELLS);
    let bound = match o.max_time_offset_s {
        _ if !o.terms.time_offset => 0,
        Some(m) => ((m / cell) as usize).min(cells - 1),
        None => cells - 1,
    };
    let sums = correlate(&w, &g, bound, jobs);
    let bound = bound as i64;
    // Per offset: the fit, if the streams overlap enough there (0 where a covariance is
    // singular: an axis the motion leaves still, a constant output).
    let rho: Vec<Option<f64>> = sums
        .iter()
        .map(|s| (s.n >= min_overlap).then(|| s.rho2().unwrap_or(0.0)))
        .collect();
    let rho_at = |l: i64| {
        (-bound..=bound)
            .contains(&l)
            .then(|| rho[(l + bound) as usize])
            .flatten()
    };
    let offset = |l: f64| dt0 + l * cell;
    // Within the cell: the parabola's vertex through the neighbours.
    let frac = |l: i64| match (rho_at(l - 1), rho_at(l), rho_at(l + 1)) {
        (Some(rm), Some(r), Some(rp)) if rm - 2.0 * r + rp < 0.0 => {
            (0.5 * (rm - rp) / (rm - 2.0 * r + rp)).clamp(-0.5, 0.5)
        }
        _ => 0.0,
    };
    let searched = o.terms.time_offset && o.max_time_offset_s != Some(0.0);
    // The model at offset `l` cells: `K` and the bias regressed there (those estimated; the
    // initial values where the regression is singular, for the fit's observability check to
    // name what the motion leaves undetermined).
    let model_at = |l: i64| {
        let mut m = o.initial;
        if searched {
            m.time_offset_s = offset(l as f64 + frac(l));
            if let Some(b) = o.max_time_offset_s {
                m.time_offset_s = m.time_offset_s.clamp(dt0 - b, dt0 + b);
            }
        }
        if o.linear_start
            && (o.terms.k || o.terms.bias)
            && let Some((k, b)) = regression(&w, &g, l, &o.initial, o.terms.k, o.terms.bias)
        {
            m.k = k;
            m.bias = b;
        }
        m
    };
    let best = (-bound..=bound)
        .filter_map(|l| rho_at(l).map(|r| (l, r)))
        .fold(None, |b: Option<(i64, f64)>, (l, r)| match b {
            Some((_, br)) if br >= r => b,
            _ => Some((l, r)),
        });
    if !searched {
        // The offset is given: only the regression at it.
        return Ok(if best.is_some() {
            model_at(0)
        } else {
            o.initial
        });
    }
    let Some((best, r1)) = best else {
        return Err(GyroError::NoOverlap {
            attitude_s: (a0, a1),
            gyro_s: (g0, g1),
            searched_s: o.max_time_offset_s,
        });
    };
    if r1 < MIN_CORRELATION {
        return Err(GyroError::Uncorrelated {
            correlation: r1,
            offset_s: offset(best as f64),
        });
    }
    // Over the whole overlap the best offset must stand out: on a record too short or too
    // smooth for the range searched, a `K` free to mix the axes fits most offsets about as
    // well, and the best is chance. (A bounded search is the caller's statement that the
    // offset lies within it; its candidates are still judged below.)
    if o.max_time_offset_s.is_none() {
        let mut rest: Vec<f64> = rho.iter().flatten().map(|r| 1.0 - r).collect();
        rest.sort_by(|a, b| a.total_cmp(b));
        let typical = rest[rest.len() / 2];
        if typical < MIN_CONTRAST * (1.0 - r1) {
            return Err(GyroError::IndistinctTimeOffset {
                best_s: offset(best as f64),
                contrast: typical / (1.0 - r1),
                attitude_span_s: a1 - a0,
            });
        }
    }
    // The cells' fit at whole cells tells a true offset from a chance one on a long record,
    // but on a short or slow one a `K` free to mix the axes fits a shifted motion nearly as
    // well as the true offset half a cell off. Every peak within reach of the best is a
    // candidate: its offset placed finely (by the rate magnitudes' correlation), the gyro's
    // cells rebuilt there and the regression and its fit taken again. The true offset's
    // unexplained fraction then falls to the noise's; a wrong one's stays.
    let reach = 1.0 - CANDIDATE_REACH * (1.0 - r1);
    let mut peaks: Vec<(i64, f64)> = Vec::new();
    let mut l = -bound;
    while l <= bound {
        if rho_at(l).is_some_and(|r| r > reach) {
            let mut top = (l, rho_at(l).unwrap_or(0.0));
            while l < bound && rho_at(l + 1).is_some_and(|r| r > reach) {
                l += 1;
                let r = rho_at(l).unwrap_or(0.0);
                if r > top.1 {
                    top = (l, r);
                }
            }
            peaks.push(top);
        }
        l += 1;
    }
    peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
    peaks.truncate(MAX_CANDIDATES);
    let range = o.max_time_offset_s.map_or(cell, |b| b.min(cell));
    let integral = GyroIntegral::new(gyro, o.max_gyro_gap_s);
    let mut judged: Vec<(GyroModel, f64)> = Vec::with_capacity(peaks.len());
    for &(l, _) in &peaks {
        if jobs.stop_requested() {
            return Err(GyroError::Stopped);
        }
        let mut m = model_at(l);
        m.time_offset_s = refine_offset(att, gyro, &m, range, jobs);
        // The gyro's mean over each rate's own window: aligned to the sample, not the cell.
        let means: Vec<Option<Vector3<f64>>> = rates
            .iter()
            .zip(&windows)
            .map(|(r, &(ts, te))| {
                r.and_then(|_| integral.mean(ts - m.time_offset_s, te - m.time_offset_s))
            })
            .collect();
        let gc = Grid::new(&means);
        let sums = direct_sums(&w, &gc);
        let Some(r) = (sums.n >= min_overlap).then(|| sums.rho2()).flatten() else {
            continue;
        };
        if o.linear_start
            && (o.terms.k || o.terms.bias)
            && let Some((k, b)) = regression(&w, &gc, 0, &o.initial, o.terms.k, o.terms.bias)
        {
            m.k = k;
            m.bias = b;
        }
        judged.push((m, 1.0 - r));
    }
    judged.sort_by(|a, b| a.1.total_cmp(&b.1));
    let Some(&(model, best_rest)) = judged.first() else {
        return Err(GyroError::NoOverlap {
            attitude_s: (a0, a1),
            gyro_s: (g0, g1),
            searched_s: o.max_time_offset_s,
        });
    };
    if let Some(&(rival, rest)) = judged.get(1)
        && rest < AMBIGUITY_FACTOR * best_rest
    {
        return Err(GyroError::AmbiguousTimeOffset {
            best_s: model.time_offset_s,
            second_s: rival.time_offset_s,
            ratio: rest / best_rest,
        });
    }
    Ok(model)
}

/// The regression's sums at every offset in `-bound..=bound` cells (gyro cell `k` against rate
/// cell `k + l`): cross-correlations of the two grids' series, by FFT.
fn correlate<J: Jobs>(w: &Grid, g: &Grid, bound: usize, jobs: &J) -> Vec<Sums> {
    let cells = w.mask.len();
    let size = (2 * cells).next_power_of_two();
    let twiddle = Twiddles::new(size);
    // The spectra of the ten series of each grid, two real series per complex transform.
    let spectra = |grid: &Grid| -> Vec<(Vec<f64>, Vec<f64>)> {
        let mut out = Vec::with_capacity(10);
        jobs.run(
            5,
            |p| {
                let mut re = vec![0.0; size];
                let mut im = vec![0.0; size];
                for c in 0..cells {
                    re[c] = grid.series(c, 2 * p);
                    im[c] = grid.series(c, 2 * p + 1);
                }
                twiddle.fft(&mut re, &mut im, false);
                split(&re, &im)
            },
            |(x, y)| {
                out.push(x);
                out.push(y);
            },
        );
        out
    };
    let sw = spectra(w);
    let sg = spectra(g);
    // The 28 correlations (mask x mask, rates x mask, rate products x mask, mask x outputs,
    // mask x output products, rates x outputs), two per inverse transform: the correlation
    // of real series has a Hermitian spectrum, so `P1 + i P2` transforms back to `c1 + i c2`.
    let mut pairs: Vec<(usize, usize)> = Vec::with_capacity(28);
    pairs.push((0, 0));
    pairs.extend((1..10).map(|p| (p, 0)));
    pairs.extend((1..10).map(|q| (0, q)));
    for i in 1..=3 {
        pairs.extend((1..=3).map(|j| (i, j)));
    }
    let mut corr: Vec<Vec<f64>> = Vec::with_capacity(28);
    jobs.run(
        14,
        |t| {
            let mut re = vec![0.0; size];
            let mut im = vec![0.0; size];
            for (slot, &(p, q)) in pairs[2 * t..2 * t + 2].iter().enumerate() {
                let (a, b) = (&sw[p], &sg[q]);
                for k in 0..size {
                    // A conj(B): the correlation sum_k a[k + l] b[k].
                    let (pr, pi) = (
                        a.0[k] * b.0[k] + a.1[k] * b.1[k],
                        a.1[k] * b.0[k] - a.0[k] * b.1[k],
                    );
                    if slot == 0 {
                        re[k] += pr;
                        im[k] += pi;
                    } else {
                        re[k] -= pi;
                        im[k] += pr;
                    }
                }
            }
            twiddle.fft(&mut re, &mut im, true);
            let s = 1.0 / size as f64;
            (
                re.iter().map(|v| v * s).collect::<Vec<f64>>(),
                im.iter().map(|v| v * s).collect::<Vec<f64>>(),
            )
        },
        |(a, b)| {
            corr.push(a);
            corr.push(b);
        },
    );
    let at = |p: usize, l: i64| corr[p][(l + size as i64) as usize % size];
    let sym = |v: [f64; 6]| Matrix3::new(v[0], v[1], v[2], v[1], v[3], v[4], v[2], v[4], v[5]);
    (-(bound as i64)..=bound as i64)
        .map(|l| Sums {
            n: libm::round(at(0, l)),
            sw: Vector3::from_fn(|i, _| at(1 + i, l)),
            sww: sym(core::array::from_fn(|i| at(4 + i, l))),
            sg: Vector3::from_fn(|i, _| at(10 + i, l)),
            sgg: sym(core::array::from_fn(|i| at(13 + i, l))),
            sgw: Matrix3::from_fn(|i, j| at(19 + 3 * j + i, l)),
        })
        .collect()
}

/// The integral of the gyro's output, linear between samples, from its first sample: the mean
/// over any window from two look-ups.
struct GyroIntegral {
    t: Vec<f64>,
    raw: Vec<Vector3<f64>>,
    /// `q[k]`: the integral up to sample `k`.
    q: Vec<Vector3<f64>>,
    /// `bad[k]`: how many of the segments before sample `k` touch an invalid sample or span a
    /// gap.
    bad: Vec<u32>,
}

impl GyroIntegral {
    fn new(gyro: &[GyroSample], max_gap: f64) -> Self {
        let n = gyro.len();
        let raw: Vec<Vector3<f64>> = gyro
            .iter()
            .map(|s| if s.invalid { Vector3::zeros() } else { s.raw })
            .collect();
        let (mut q, mut bad) = (vec![Vector3::zeros(); n], vec![0u32; n]);
        for k in 1..n {
            let h = gyro[k].t_s - gyro[k - 1].t_s;
            q[k] = q[k - 1] + (raw[k - 1] + raw[k]) * (0.5 * h);
            let b = gyro[k].invalid || gyro[k - 1].invalid || h > max_gap;
            bad[k] = bad[k - 1] + u32::from(b);
        }
        GyroIntegral {
            t: gyro.iter().map(|s| s.t_s).collect(),
            raw,
            q,
            bad,
        }
    }

    /// The segment holding `x` and the integral up to `x`.
    fn at(&self, x: f64) -> Option<(usize, Vector3<f64>)> {
        let n = self.t.len();
        if !(x >= self.t[0] && x < self.t[n - 1]) {
            return None;
        }
        let i = self.t.partition_point(|&t| t <= x) - 1;
        let h = self.t[i + 1] - self.t[i];
        let u = x - self.t[i];
        let at_x = self.raw[i] + (self.raw[i + 1] - self.raw[i]) * (u / h);
        Some((i, self.q[i] + (self.raw[i] + at_x) * (0.5 * u)))
    }

    /// The mean output over `[x, y]` (gyro clock), if samples cover it without a bad segment.
    fn mean(&self, x: f64, y: f64) -> Option<Vector3<f64>> {
        let (i, qx) = self.at(x)?;
        let (j, qy) = self.at(y)?;
        (self.bad[j + 1] == self.bad[i] && y > x).then(|| (qy - qx) / (y - x))
    }
}

/// The regression's sums with the grids aligned (gyro cell `k` against rate cell `k`).
fn direct_sums(w: &Grid, g: &Grid) -> Sums {
    let mut s = Sums::default();
    for c in 0..w.mask.len() {
        let (Some(x), Some(y)) = (w.at(c), g.at(c)) else {
            continue;
        };
        s.n += 1.0;
        s.sw += x;
        s.sg += y;
        s.sww += x * x.transpose();
        s.sgg += y * y.transpose();
        s.sgw += y * x.transpose();
    }
    s
}

/// `K` and the bias by least squares of the gyro's cells on the rates' at `lag` (the free ones;
/// the others from `initial`), in the stream's own units.
fn regression(
    w: &Grid,
    g: &Grid,
    lag: i64,
    initial: &GyroModel,
    k_free: bool,
    bias_free: bool,
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let cells = w.mask.len() as i64;
    // Raw rates and outputs, centred by the grids' means for the sums' conditioning.
    let (mut n, mut sw, mut sg) = (0.0, Vector3::zeros(), Vector3::zeros());
    let (mut sww, mut sgw) = (Matrix3::zeros(), Matrix3::zeros());
    for k in (0..cells).filter(|k| (0..cells).contains(&(k + lag))) {
        let (Some(x), Some(y)) = (w.at((k + lag) as usize), g.at(k as usize)) else {
            continue;
        };
        let x = x.component_mul(&w.scale);
        let y = y.component_mul(&g.scale);
        n += 1.0;
        sw += x;
        sg += y;
        sww += x * x.transpose();
        sgw += y * x.transpose();
    }
    // With x, y centred by the grids' means (`m_w`, `m_g`), `g = K w + b` reads `y = K x + c`
    // with `c = b + K m_w - m_g`.
    let (mw, mg) = (w.mean, g.mean);
    let k = match (k_free, bias_free) {
        (true, true) => {
            let (mx, my) = (sw / n, sg / n);
            let cxx = sww / n - mx * mx.transpose();
            let cyx = sgw / n - my * mx.transpose();
            cyx * cxx.try_inverse()?
        }
        // The bias fixed: `y - d = K (x + m_w)` with `d = b - m_g`, through the origin.
        (true, false) => {
            let d = initial.bias - mg;
            let syx = sgw + sg * mw.transpose() - d * sw.transpose() - d * mw.transpose() * n;
            let sxx = sww + sw * mw.transpose() + mw * sw.transpose() + mw * mw.transpose() * n;
            syx * sxx.try_inverse()?
        }
        (false, _) => initial.k,
    };
    let b = if bias_free {
        // c = mean(y) - K mean(x).
        (sg - k * sw) / n - k * mw + mg
    } else {
        initial.bias
    };
    (k.iter().all(|v| v.is_finite())
        && b.iter().all(|v| v.is_finite())
        && k.try_inverse().is_some())
    .then_some((k, b))
}

/// The spectrum of each of two real series from the transform of `x + i y`:
/// `X[k] = (Z[k] + conj Z[-k]) / 2`, `Y[k] = (Z[k] - conj Z[-k]) / 2i`.
#[allow(clippy::type_complexity)]
fn split(re: &[f64], im: &[f64]) -> ((Vec<f64>, Vec<f64>), (Vec<f64>, Vec<f64>)) {
    let n = re.len();
    let mut x = (vec![0.0; n], vec![0.0; n]);
    let mut y = (vec![0.0; n], vec![0.0; n]);
    for k in 0..n {
        let m = (n - k) % n;
        x.0[k] = 0.5 * (re[k] + re[m]);
        x.1[k] = 0.5 * (im[k] - im[m]);
        y.0[k] = 0.5 * (im[k] + im[m]);
        y.1[k] = -0.5 * (re[k] - re[m]);
    }
    (x, y)
}

/// The roots of unity of one radix-2 size, from the sine and cosine directly (a recurrence
/// would lose a digit per doubling).
struct Twiddles {
    cos: Vec<f64>,
    sin: Vec<f64>,
}

impl Twiddles {
    fn new(size: usize) -> Self {
        let step = 2.0 * core::f64::consts::PI / size as f64;
        Twiddles {
            cos: (0..size / 2).map(|k| cos(step * k as f64)).collect(),
            sin: (0..size / 2).map(|k| sin(step * k as f64)).collect(),
        }
    }

    /// In place, iterative radix-2 (`size` a power of two); `inverse` without the `1 / size`.
    fn fft(&self, re: &mut [f64], im: &mut [f64], inverse: bool) {
        let n = re.len();
        let mut j = 0;
        for i in 1..n {
            let mut bit = n >> 1;
            while j & bit != 0 {
                j ^= bit;
                bit >>= 1;
            }
            j |= bit;
            if i < j {
                re.swap(i, j);
                im.swap(i, j);
            }
        }
        let sign = if inverse { 1.0 } else { -1.0 };
        let mut len = 2;
        while len <= n {
            let stride = n / len;
            for start in (0..n).step_by(len) {
                for k in 0..len / 2 {
                    let (wr, wi) = (self.cos[k * stride], sign * self.sin[k * stride]);
                    let (a, b) = (start + k, start + k + len / 2);
                    let tr = re[b] * wr - im[b] * wi;
                    let ti = re[b] * wi + im[b] * wr;
                    re[b] = re[a] - tr;
                    im[b] = im[a] - ti;
                    re[a] += tr;
                    im[a] += ti;
                }
            }
            len <<= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fft_correlates_as_the_direct_sum_does() {
        let n: usize = 37;
        let a: Vec<f64> = (0..n)
            .map(|i| sin(0.3 * i as f64) + 0.1 * i as f64)
            .collect();
        let b: Vec<f64> = (0..n)
            .map(|i| cos(0.7 * i as f64) - 0.05 * i as f64)
            .collect();
        let size = (2 * n).next_power_of_two();
        let t = Twiddles::new(size);
        let mut re = vec![0.0; size];
        let mut im = vec![0.0; size];
        re[..n].copy_from_slice(&a);
        im[..n].copy_from_slice(&b);
        t.fft(&mut re, &mut im, false);
        let (fa, fb) = split(&re, &im);
        let mut cr: Vec<f64> = (0..size)
            .map(|k| fa.0[k] * fb.0[k] + fa.1[k] * fb.1[k])
            .collect();
        let mut ci: Vec<f64> = (0..size)
            .map(|k| fa.1[k] * fb.0[k] - fa.0[k] * fb.1[k])
            .collect();
        t.fft(&mut cr, &mut ci, true);
        for l in -(n as i64 - 1)..n as i64 {
            let direct: f64 = (0..n as i64)
                .filter(|k| (0..n as i64).contains(&(k + l)))
                .map(|k| a[(k + l) as usize] * b[k as usize])
                .sum();
            let fft = cr[(l + size as i64) as usize % size] / size as f64;
            assert!(
                abs(fft - direct) < 1e-12 * 100.0,
                "lag {l}: {fft} vs {direct}"
            );
            assert!(abs(ci[(l + size as i64) as usize % size]) < 1e-9);
        }
    }
}
