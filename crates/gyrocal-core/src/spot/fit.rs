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
            num += sig * (r * r / (1.0 - lev) - noise2);
            den += sig * sig;
        }
    }
    if den > 0.0 && num > 0.0 && (num / den).is_finite() {
        num / den
    } else {
        0.0
    }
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
