//! The Gaussian fit over a fixed-size window, and small 2x2 helpers.
//!
//! Model: `m(x, y) = B + A exp(-q / 2)`, `q = a dx^2 + 2 b dx dy + c dy^2`,
//! `dx = x - x0`, `dy = y - y0`, parameters `p = (x0, y0, A, B, a, b, c)` (`[[a, b], [b, c]]` is
//! the inverse of the spot's covariance matrix). It is point-sampled at pixel centres: the
//! pixel integral of a Gaussian is, to within a few 1e-3 of its peak for sigma >= 1 px, a
//! Gaussian with `Sigma + I/12`, and is symmetric about the same centre, so the centre is not
//! biased (the simulated Monte Carlo confirms it).
//!
//! The fit is Levenberg-Marquardt (Marquardt's diagonal scaling) on the weighted squared
//! residuals, the weights recomputed from the model at each iteration,
//! `w = 1 / (sigma_bg^2 + max(A e, 0) / g)` (background noise plus the spot's shot noise, in
//! DN^2; `1/g = 0` when the gain is unknown). These iteratively reweighted least squares
//! solve `sum (d - m) / v dm/dp = 0`, the score equation of the Poisson (plus Gaussian read
//! noise) likelihood, so the estimate is the maximum-likelihood one. Excluded pixels (saturated,
//! outside the image, or belonging to another component that is not a fragment of this one)
//! carry no weight: a saturated spot is fitted to its unsaturated wings, which keeps the fit
//! unbiased (censored pixels simply drop out).

// math's SPD solves kept: a per-spot hot path, and nalgebra's round and refuse differently.
use crate::math::{abs, atan2, invert_spd, solve_spd, sqrt};

/// Largest half-width of the fit window (pixels): windows are at most 41 x 41.
pub(crate) const MAX_HALF: usize = 20;
const MAX_W: usize = 2 * MAX_HALF + 1;
pub(crate) const MAX_PIX: usize = MAX_W * MAX_W;

/// Pixel values of a fit window, `NaN` for excluded pixels; `(x0, y0)` is the image position
/// of the top-left entry, relative to the fit's reference point.
#[derive(Debug, Clone)]
pub(crate) struct Window {
    pub(crate) x0: f64,
    pub(crate) y0: f64,
    pub(crate) nx: usize,
    pub(crate) ny: usize,
    pub(crate) vals: [f32; MAX_PIX],
}

impl Window {
    pub(crate) fn new() -> Self {
        Window {
            x0: 0.0,
            y0: 0.0,
            nx: 0,
            ny: 0,
            vals: [f32::NAN; MAX_PIX],
        }
    }
}

/// Result of a converged fit, relative to the window's reference point.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FitResult {
    pub(crate) p: [f64; 7],
    /// Covariance of `(x0, y0)` (px^2): the top-left block of the inverse information.
    pub(crate) cov: [[f64; 2]; 2],
    pub(crate) iterations: u32,
    pub(crate) chi2: f64,
    pub(crate) dof: usize,
}

const NP: usize = 7;

#[inline]
fn valid(p: &[f64; NP], win: &Window) -> bool {
    let (a, b, c) = (p[4], p[5], p[6]);
    let lim_x = win.nx as f64 + 2.0;
    let lim_y = win.ny as f64 + 2.0;
    p.iter().all(|v| v.is_finite())
        && p[2] > 0.0
        && a > 0.0
        && c > 0.0
        && a * c - b * b > 1e-12 * a * c
        && p[0] > win.x0 - 2.0
        && p[0] < win.x0 + lim_x
        && p[1] > win.y0 - 2.0
        && p[1] < win.y0 + lim_y
        // sigma above 1/20 px and below the window's size
        && a < 400.0
        && c < 400.0
        && c / (a * c - b * b) < lim_x * lim_x
        && a / (a * c - b * b) < lim_y * lim_y
}

/// `exp(-q / 2)` along window row `j` into `out[..nx]`, by recurrence from the pixel nearest
/// the row's peak: along a row `q` is quadratic in `dx`, so neighbouring values differ by a
/// factor `g` that itself changes by the constant factor `h = exp(-a)`. Three `exp` per row
/// instead of one per pixel; the values only decrease away from the start, so underflow to 0 is
/// harmless.
#[inline]
fn row_exps(win: &Window, j: usize, p: &[f64; NP], h: f64, out: &mut [f64; MAX_W]) {
    let [x0, y0, _, _, a, b, c] = *p;
    let nx = win.nx;
    let dy = win.y0 + j as f64 - y0;
    // Nearest pixel to the row's peak, clamped to the window (`as` saturates, NaN gives 0).
    let start = ((x0 - b * dy / a - win.x0 + 0.5).max(0.0) as usize).min(nx - 1);
    let dx = win.x0 + start as f64 - x0;
    let q = a * dx * dx + 2.0 * b * dx * dy + c * dy * dy;
    let e0 = libm::exp(-0.5 * q);
    out[start] = e0;
    if start + 1 < nx {
        let mut g = libm::exp(-a * dx - 0.5 * a - b * dy);
        let mut e = e0;
        for o in out[start + 1..nx].iter_mut() {
            e *= g;
            g *= h;
            *o = e;
        }
    }
    if start > 0 {
        let mut g = libm::exp(a * dx - 0.5 * a + b * dy);
        let mut e = e0;
        for o in out[..start].iter_mut().rev() {
            e *= g;
            g *= h;
            *o = e;
        }
    }
}

/// Derivatives of the model at one pixel with respect to `(x0, y0, A, B, a, b, c)`; `s = A e`.
#[inline(always)]
fn jacobian(s: f64, e: f64, dx: f64, dy: f64, a: f64, b: f64, c: f64) -> [f64; NP] {
    [
        s * (a * dx + b * dy),
        s * (b * dx + c * dy),
        e,
        1.0,
        -0.5 * s * dx * dx,
        -s * dx * dy,
        -0.5 * s * dy * dy,
    ]
}

/// Normal equations `H = J^T W J`, gradient `J^T W r`, cost `r^T W r`, with the weights from
/// the model at `p` stored into `w`.
fn normal_equations(
    win: &Window,
    p: &[f64; NP],
    noise2: f64,
    inv_gain: f64,
    w: &mut [f32; MAX_PIX],
) -> ([[f64; NP]; NP], [f64; NP], f64, usize) {
    let mut h = [[0.0; NP]; NP];
    let mut g = [0.0; NP];
    let mut cost = 0.0;
    let mut n = 0;
    let [x0, y0, amp, bg, a, b, c] = *p;
    let hf = libm::exp(-a);
    let mut ex = [0.0; MAX_W];
    for j in 0..win.ny {
        let dy = win.y0 + j as f64 - y0;
        row_exps(win, j, p, hf, &mut ex);
        for i in 0..win.nx {
            let k = j * win.nx + i;
            let d = win.vals[k];
            if d.is_nan() {
                continue;
            }
            let dx = win.x0 + i as f64 - x0;
            let e = ex[i];
            let s = amp * e;
            let wk = 1.0 / (noise2 + s.max(0.0) * inv_gain);
            w[k] = wk as f32;
            let r = d as f64 - (bg + s);
            let jac = jacobian(s, e, dx, dy, a, b, c);
            // The full square (fixed bounds unroll and vectorise better than the triangle).
            for u in 0..NP {
                let wj = wk * jac[u];
                g[u] += wj * r;
                for v in 0..NP {
                    h[u][v] += wj * jac[v];
                }
            }
            cost += wk * r * r;
            n += 1;
        }
    }
    (h, g, cost, n)
}

fn cost_with(win: &Window, p: &[f64; NP], w: &[f32; MAX_PIX]) -> f64 {
    let amp = p[2];
    let bg = p[3];
    let hf = libm::exp(-p[4]);
    let mut ex = [0.0; MAX_W];
    let mut cost = 0.0;
    for j in 0..win.ny {
        row_exps(win, j, p, hf, &mut ex);
        for i in 0..win.nx {
            let k = j * win.nx + i;
            let d = win.vals[k];
            if d.is_nan() {
                continue;
            }
            let r = d as f64 - (bg + amp * ex[i]);
            cost += w[k] as f64 * r * r;
        }
    }
    cost
}

/// Fits the model to the window from `p` (see the module documentation). `None` when the fit
/// does not converge within `max_iterations` or its information matrix is singular.
pub(crate) fn gauss_fit(
    win: &Window,
    mut p: [f64; NP],
    noise2: f64,
    inv_gain: f64,
    max_iterations: u32,
) -> Option<FitResult> {
    if !valid(&p, win) {
        return None;
    }
    let mut w = [0f32; MAX_PIX];
    let (mut h, mut g, mut cost, n) = normal_equations(win, &p, noise2, inv_gain, &mut w);
    if n <= NP {
        return None;
    }
    let mut lambda = 1e-3;
    let mut converged = false;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let mut step = None;
        while lambda < 1e10 {
            let mut ha = h;
            for k in 0..NP {
                ha[k][k] *= 1.0 + lambda;
            }
            if let Some(d) = solve_spd(&ha, &g) {
                let mut pn = p;
                for k in 0..NP {
                    pn[k] += d[k];
                }
                if valid(&pn, win) && cost_with(win, &pn, &w) <= cost {
                    step = Some((pn, d));
                    break;
                }
            }
            lambda *= 10.0;
        }
        let Some((pn, d)) = step else {
            // No step lowers the cost: at the minimum to working precision.
            converged = true;
            break;
        };
        lambda = (lambda * 0.1).max(1e-9);
        p = pn;
        (h, g, cost, _) = normal_equations(win, &p, noise2, inv_gain, &mut w);
        let small = abs(d[0]) < 1e-5
            && abs(d[1]) < 1e-5
            && abs(d[2]) <= 1e-5 * p[2]
            && abs(d[4]) <= 1e-5 * p[4]
            && abs(d[6]) <= 1e-5 * p[6];
        if small {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    let inv = invert_spd(&h)?;
    let cov = [[inv[0][0], inv[0][1]], [inv[1][0], inv[1][1]]];
    if !(cov[0][0] > 0.0 && cov[1][1] > 0.0) {
        return None;
    }
    Some(FitResult {
        p,
        cov,
        iterations,
        chi2: cost,
        dof: n - NP,
    })
}

/// Estimates `1 / g` (DN per electron: the spot's shot-noise variance per DN of signal) from
/// the residuals of a fit at `p` made with uniform weights: the regression through the origin
/// of `r_i^2 / (1 - h_i) - sigma_bg^2` on the model's signal `s_i = A e_i`,
/// `sum s_i (r_i^2 / (1 - h_i) - sigma_bg^2) / sum s_i^2`, clamped at 0. `h_i` is the
/// leverage of pixel `i` (the diagonal of the fit's hat matrix `W J H^-1 J^T`): a fit of 7
/// parameters to a small spot absorbs much of the noise of its central pixels, and
/// `E r_i^2 = (1 - h_i) var_i`. Used when the caller does not give the gain.
///
/// Speckle adds noise proportional to the signal itself (variance `c^2 s_i^2`, correlated
/// over a grain), which a regression on `s_i` would take for shot noise, hiding it from the
/// excess-noise test ([`excess_noise`]). So when the residuals of neighbouring pixels are
/// correlated ([`correlated`]) or their squares grow as `s_i^2` ([`speckle_resolved`]), the
/// estimate is 0: no shot noise is resolved beside the speckle, and [`excess_noise`] models the
/// whole signal-dependent noise.
pub(crate) fn shot_noise_estimate(win: &Window, p: &[f64; NP], noise2: f64) -> f64 {
    let mut w = [0f32; MAX_PIX];
    let (h, _, _, _) = normal_equations(win, p, noise2, 0.0, &mut w);
    let Some(hinv) = invert_spd(&h) else {
        return 0.0;
    };
    let [x0, y0, amp, bg, a, b, c] = *p;
    let hf = libm::exp(-a);
    let mut ex = [0.0; MAX_W];
    let (mut num, mut den) = (0.0, 0.0);
    // Each pixel's signal and excess squared residual, for the joint regression.
    let mut sigs = [0f32; MAX_PIX];
    let mut ys = [0f32; MAX_PIX];
    let mut res = [0f32; MAX_PIX];
    let mut m = 0;
    for j in 0..win.ny {
        let dy = win.y0 + j as f64 - y0;
        row_exps(win, j, p, hf, &mut ex);
        for i in 0..win.nx {
            let d = win.vals[j * win.nx + i];
            if d.is_nan() {
                continue;
            }
            let dx = win.x0 + i as f64 - x0;
            let sig = amp * ex[i];
            let jac = jacobian(sig, ex[i], dx, dy, a, b, c);
            let mut lev = 0.0;
            for u in 0..NP {
                let mut t = 0.0;
                for v in 0..NP {
                    t += hinv[u][v] * jac[v];
                }
                lev += jac[u] * t;
            }
            let lev = (lev / noise2).clamp(0.0, 0.95);
            let r = d as f64 - (bg + sig);
            let y = r * r / (1.0 - lev) - noise2;
            res[j * win.nx + i] = r as f32;
            num += sig * y;
            den += sig * sig;
            sigs[m] = sig as f32;
            ys[m] = y as f32;
            m += 1;
        }
    }
    let shot_alone = if den > 0.0 { (num / den).max(0.0) } else { 0.0 };
    if correlated(win, &res) || speckle_resolved(&sigs[..m], &ys[..m], noise2, shot_alone) {
        return 0.0;
    }
    if den > 0.0 && num > 0.0 && (num / den).is_finite() {
        num / den
    } else {
        0.0
    }
}

/// Whether neighbouring residuals `res` of the window (0 for excluded pixels) are correlated,
/// as a speckle grain makes them and shot noise does not: the sum of their products over its
/// standard deviation were they independent, `sum r_i r_j / sqrt(sum r_i^2 r_j^2)` over the
/// pairs of neighbours along rows and columns, above 2.
fn correlated(win: &Window, res: &[f32; MAX_PIX]) -> bool {
    let (nx, ny) = (win.nx, win.ny);
    let (mut sum, mut var) = (0.0, 0.0);
    for j in 0..ny {
        for i in 0..nx {
            let k = j * nx + i;
            let r = res[k] as f64;
            if i + 1 < nx {
                let q = r * res[k + 1] as f64;
                sum += q;
                var += q * q;
            }
            if j + 1 < ny {
                let q = r * res[k + nx] as f64;
                sum += q;
                var += q * q;
            }
        }
    }
    var > 0.0 && sum > 2.0 * sqrt(var)
}

/// Whether the pixels' excess squared residuals `ys` show noise growing as the square of
/// their signals `sigs` (speckle) beside the shot noise `shot` estimated as if there were none:
/// the score test of the regression on `s` and `s^2`, weighted by the inverse of each one's
/// variance under shot noise alone, `2 (noise2 + shot s)^2`, the `s^2` term positive by more
/// than 2 of its standard deviations.
fn speckle_resolved(sigs: &[f32], ys: &[f32], noise2: f64, shot: f64) -> bool {
    let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (&s, &y) in sigs.iter().zip(ys) {
        let (s, y) = (s as f64, y as f64);
        let v = noise2 + shot * s;
        let q = 1.0 / (v * v);
        a11 += q * s * s;
        a12 += q * s * s * s;
        a22 += q * s * s * s * s;
        b1 += q * s * y;
        b2 += q * s * s * y;
    }
    let det = a11 * a22 - a12 * a12;
    if !(det > 1e-12 * a11 * a22) {
        return false;
    }
    let speckle = (a11 * b2 - a12 * b1) / det;
    // The estimate's variance: 2 (X^T Q X)^-1, its speckle entry.
    speckle / sqrt(2.0 * a11 / det) > 2.0
}

/// Covariance matrix `Sigma` from its inverse `[[a, b], [b, c]]`, as `(sxx, sxy, syy)`.
pub(crate) fn inverse_sym(a: f64, b: f64, c: f64) -> Option<(f64, f64, f64)> {
    let det = a * c - b * b;
    if !(det > 0.0) || !det.is_finite() {
        return None;
    }
    Some((c / det, -b / det, a / det))
}

/// `(sigma_major, sigma_minor, orientation)` of the covariance `(sxx, sxy, syy)`; the
/// orientation is the major axis' angle from +u towards +v, in (-pi/2, pi/2].
pub(crate) fn axes(sxx: f64, sxy: f64, syy: f64) -> (f64, f64, f64) {
    let m = 0.5 * (sxx + syy);
    let d = sqrt(0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy);
    let l1 = (m + d).max(0.0);
    let l2 = (m - d).max(0.0);
    let mut angle = 0.5 * atan2(2.0 * sxy, sxx - syy);
    if angle <= -0.5 * core::f64::consts::PI {
        angle += core::f64::consts::PI;
    }
    (sqrt(l1), sqrt(l2), angle)
}

/// Covariance `(sxx, sxy, syy)` with the given axes.
pub(crate) fn from_axes(major: f64, minor: f64, angle: f64) -> (f64, f64, f64) {
    let (s, c) = (libm::sin(angle), libm::cos(angle));
    let (l1, l2) = (major * major, minor * minor);
    (
        l1 * c * c + l2 * s * s,
        (l1 - l2) * s * c,
        l1 * s * s + l2 * c * c,
    )
}

/// Noise in a fit's residuals beyond its noise model, and the centroid covariance it gives.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Excess {
    /// Covariance of `(x0, y0)` (px^2) with the excess noise.
    pub(crate) cov: [[f64; 2]; 2],
    /// Relative standard deviation of the excess (its contrast, were it speckle).
    pub(crate) contrast: f64,
    /// Its correlation length (px).
    pub(crate) grain_px: f64,
}

/// The chi-square's excess over its degrees of freedom, in its standard deviations, beyond
/// which the residuals show noise the model does not have. High: a small clean spot's fit at
/// low SNR departs a little from its model, and a speckled spot exceeds it by hundreds.
const EXCESS_SIGMAS: f64 = 6.0;

/// Largest reach of the excess noise's correlation (px).
const MAX_GRAIN_REACH: usize = 6;
/// Range of the correlation length searched (px).
const GRAIN_RANGE: (f64, f64) = (0.25, 3.0);

/// The fixed parts of a fit for [`excess_noise`]: the window, the solution, its weights.
struct Sandwich<'a> {
    win: &'a Window,
    p: &'a [f64; NP],
    w: &'a [f32; MAX_PIX],
}

impl Sandwich<'_> {
    /// Calls `f(k, s, jac)` for every fitted pixel `k` with its signal and Jacobian.
    fn each(&self, mut f: impl FnMut(usize, f64, &[f64; NP])) {
        let [x0, y0, amp, _, a, b, c] = *self.p;
        let hf = libm::exp(-a);
        let mut ex = [0.0; MAX_W];
        for j in 0..self.win.ny {
            let dy = self.win.y0 + j as f64 - y0;
            row_exps(self.win, j, self.p, hf, &mut ex);
            for i in 0..self.win.nx {
                let k = j * self.win.nx + i;
                if self.win.vals[k].is_nan() {
                    continue;
                }
                let dx = self.win.x0 + i as f64 - x0;
                let s = amp * ex[i];
                f(k, s, &jacobian(s, ex[i], dx, dy, a, b, c));
            }
        }
    }

    /// The sum over the four neighbours of each pixel of `field` into `out`.
    fn neighbours(&self, field: &[f32; MAX_PIX], out: &mut [f32; MAX_PIX]) {
        let (nx, ny) = (self.win.nx, self.win.ny);
        for j in 0..ny {
            for i in 0..nx {
                let k = j * nx + i;
                let mut acc = 0.0;
                if i > 0 {
                    acc += field[k - 1];
                }
                if i + 1 < nx {
                    acc += field[k + 1];
                }
                if j > 0 {
                    acc += field[k - nx];
                }
                if j + 1 < ny {
                    acc += field[k + nx];
                }
                out[k] = acc;
            }
        }
    }

    /// `field` convolved in place with `exp(-d^2 / (2 g^2))` (separable), `tmp` the scratch.
    fn smooth(&self, g: f64, field: &mut [f32; MAX_PIX], tmp: &mut [f32; MAX_PIX]) {
        let reach = (libm::ceil(3.0 * g) as usize).min(MAX_GRAIN_REACH) as isize;
        let mut taps = [0.0; 2 * MAX_GRAIN_REACH + 1];
        for (t, d) in taps.iter_mut().zip(-reach..=reach) {
            *t = libm::exp(-0.5 * (d * d) as f64 / (g * g));
        }
        let (nx, ny) = (self.win.nx as isize, self.win.ny as isize);
        for j in 0..ny {
            for i in 0..nx {
                let mut acc = 0.0;
                for d in (-reach).max(-i)..=reach.min(nx - 1 - i) {
                    acc += taps[(d + reach) as usize] * field[(j * nx + i + d) as usize] as f64;
                }
                tmp[(j * nx + i) as usize] = acc as f32;
            }
        }
        for j in 0..ny {
            for i in 0..nx {
                let mut acc = 0.0;
                for d in (-reach).max(-j)..=reach.min(ny - 1 - j) {
                    acc += taps[(d + reach) as usize] * tmp[((j + d) * nx + i) as usize] as f64;
                }
                field[(j * nx + i) as usize] = acc as f32;
            }
        }
    }

    /// The matrices of a speckle of grain `g` (per unit contrast squared):
    /// `B = J^T W S W J` and `D = sum_k w_k J_k (S A J)_k^T`, `S_ij = s_i s_j rho(d_ij)`,
    /// `A` the four-neighbour adjacency.
    fn speckle_matrices(&self, g: f64) -> ([[f64; NP]; NP], [[f64; NP]; NP]) {
        let mut bm = [[0.0; NP]; NP];
        let mut dm = [[0.0; NP]; NP];
        let mut ju = [0f32; MAX_PIX];
        let mut y = [0f32; MAX_PIX];
        let mut tmp = [0f32; MAX_PIX];
        for u in 0..NP {
            // B's column u: rho * (w s J_u).
            y.fill(0.0);
            ju.fill(0.0);
            self.each(|k, s, jac| {
                y[k] = (self.w[k] as f64 * s * jac[u]) as f32;
                ju[k] = jac[u] as f32;
            });
            self.smooth(g, &mut y, &mut tmp);
            self.each(|k, s, jac| {
                let z = self.w[k] as f64 * s * y[k] as f64;
                for (row, jv) in bm.iter_mut().zip(jac) {
                    row[u] += z * jv;
                }
            });
            // D's column u: s * (rho * (s (A J_u))).
            self.neighbours(&ju, &mut y);
            let mut sig = [0f32; MAX_PIX];
            self.each(|k, s, _| sig[k] = s as f32);
            for (yk, sk) in y.iter_mut().zip(&sig) {
                *yk *= sk;
            }
            self.smooth(g, &mut y, &mut tmp);
            self.each(|k, s, jac| {
                let z = self.w[k] as f64 * s * y[k] as f64;
                for (row, jv) in dm.iter_mut().zip(jac) {
                    row[u] += z * jv;
                }
            });
        }
        (bm, dm)
    }
}

fn trace_product(a: &[[f64; NP]; NP], b: &[[f64; NP]; NP]) -> f64 {
    let mut t = 0.0;
    for u in 0..NP {
        for v in 0..NP {
            t += a[u][v] * b[v][u];
        }
    }
    t
}

fn product(a: &[[f64; NP]; NP], b: &[[f64; NP]; NP]) -> [[f64; NP]; NP] {
    let mut m = [[0.0; NP]; NP];
    for u in 0..NP {
        for v in 0..NP {
            m[u][v] = (0..NP).map(|k| a[u][k] * b[k][v]).sum();
        }
    }
    m
}

/// The centroid covariance of a fit at `p` whose residuals show noise beyond the model
/// `v_i = noise2 + s_i inv_gain` (`s_i = A e_i` the spot's signal): `None` when they do not
/// (the chi-square is within [`EXCESS_SIGMAS`] of its standard deviations of the degrees of
/// freedom) or the
/// excess cannot be measured.
///
/// The excess is modelled as speckle: noise proportional to the signal, `s_i n_i` with
/// `E n_i n_j = c^2 rho(d_ij)`, `rho(d) = exp(-d^2 / (2 g^2))`. Two statistics of the
/// residuals `r = (I - Q) e` (`Q = J H^-1 J^T W` the fit's projection, which absorbs part of the
/// noise: a spot spans few grains) measure `c` and `g` by their exact expectations under
/// that model: the chi-square, `E chi2 = (n - 7) + c^2 T1(g)`,
/// `T1 = sum_i w_i s_i^2 - tr(H^-1 B)`, `B = J^T W S W J`, `S_ij = s_i s_j rho(d_ij)`; and the
/// products of neighbouring residuals `L = r^T A r / 2` (`A` the four-neighbour adjacency),
/// `E L = -tr(H^-1 E) / 2 + c^2 (rho(1) sum_(i~j) s_i s_j - tr(H^-1 D) + tr(H^-1 B H^-1 E) / 2)`,
/// `E = J^T A J`, `D = J^T W S A J`. The grain is the one whose `c^2` from the chi-square
/// predicts the observed `L` (bisection on `log g` within [`GRAIN_RANGE`]). The centroid
/// covariance is then the sandwich `H^-1 + c^2 H^-1 B H^-1` (its centre block).
pub(crate) fn excess_noise(
    win: &Window,
    p: &[f64; NP],
    noise2: f64,
    inv_gain: f64,
) -> Option<Excess> {
    let mut w = [0f32; MAX_PIX];
    let (h, _, chi2, n) = normal_equations(win, p, noise2, inv_gain, &mut w);
    if n <= NP + 2 {
        return None;
    }
    let dof = (n - NP) as f64;
    if !(chi2 > dof + EXCESS_SIGMAS * sqrt(2.0 * dof)) {
        return None;
    }
    let hinv = invert_spd(&h)?;
    let fit = Sandwich { win, p, w: &w };
    let bg = p[3];
    let (nx, ny) = (win.nx, win.ny);
    // Residuals and signals (0 for excluded pixels); E = J^T A J.
    let mut res = [0f32; MAX_PIX];
    let mut sig = [0f32; MAX_PIX];
    let mut sum_ws2 = 0.0;
    fit.each(|k, s, _| {
        res[k] = (win.vals[k] as f64 - (bg + s)) as f32;
        sig[k] = s as f32;
        sum_ws2 += w[k] as f64 * s * s;
    });
    let mut em = [[0.0; NP]; NP];
    {
        let mut ju = [0f32; MAX_PIX];
        let mut aj = [0f32; MAX_PIX];
        for u in 0..NP {
            ju.fill(0.0);
            fit.each(|k, _, jac| ju[k] = jac[u] as f32);
            fit.neighbours(&ju, &mut aj);
            fit.each(|k, _, jac| {
                for (row, jv) in em.iter_mut().zip(jac) {
                    row[u] += jv * aj[k] as f64;
                }
            });
        }
    }
    let (mut lag_rr, mut lag_ss) = (0.0, 0.0);
    for j in 0..ny {
        for i in 0..nx {
            let k = j * nx + i;
            let (r0, s0) = (res[k] as f64, sig[k] as f64);
            if i + 1 < nx {
                lag_rr += r0 * res[k + 1] as f64;
                lag_ss += s0 * sig[k + 1] as f64;
            }
            if j + 1 < ny {
                lag_rr += r0 * res[k + nx] as f64;
                lag_ss += s0 * sig[k + nx] as f64;
            }
        }
    }
    let lag_white = -0.5 * trace_product(&hinv, &em);
    // For a grain g: c^2 from the chi-square, the lag statistic it predicts, and B.
    let predict = |g: f64| {
        let (bm, dm) = fit.speckle_matrices(g);
        let t1 = sum_ws2 - trace_product(&hinv, &bm);
        let c2 = (chi2 - dof) / t1;
        let hb = product(&hinv, &bm);
        let l1 = libm::exp(-0.5 / (g * g)) * lag_ss - trace_product(&hinv, &dm)
            + 0.5 * trace_product(&product(&hb, &hinv), &em);
        (lag_white + c2 * l1, c2, bm)
    };
    let (mut lo, mut hi) = (libm::log(GRAIN_RANGE.0), libm::log(GRAIN_RANGE.1));
    for _ in 0..7 {
        let mid = 0.5 * (lo + hi);
        if predict(libm::exp(mid)).0 < lag_rr {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let grain = libm::exp(0.5 * (lo + hi));
    let (_, c2, bm) = predict(grain);
    if !(c2 > 0.0 && c2.is_finite()) {
        return None;
    }
    let extra = product(&product(&hinv, &bm), &hinv);
    // Symmetric to the last bit (B is summed in single precision).
    let off = 0.5 * (hinv[0][1] + hinv[1][0] + c2 * (extra[0][1] + extra[1][0]));
    let cov = [
        [hinv[0][0] + c2 * extra[0][0], off],
        [off, hinv[1][1] + c2 * extra[1][1]],
    ];
    if !(cov[0][0] > 0.0 && cov[1][1] > 0.0 && cov[0][0] * cov[1][1] > off * off) {
        return None;
    }
    Some(Excess {
        cov,
        contrast: sqrt(c2),
        grain_px: grain,
    })
}
