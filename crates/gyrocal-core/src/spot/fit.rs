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
//! `w = 1 / (sigma_bg^2 + max(A e, 0) / g + c^2 max(A e, 0)^2)` (background noise plus the
//! spot's shot noise, in DN^2; `1/g = 0` when the gain is unknown; the last term only when the
//! camera's speckle of contrast `c` is known, its correlation left to the covariance). These iteratively reweighted least squares
//! solve `sum (d - m) / v dm/dp = 0`, the score equation of the Poisson (plus Gaussian read
//! noise) likelihood, so the estimate is the maximum-likelihood one. Excluded pixels (saturated,
//! outside the image, or belonging to another component that is not a fragment of this one)
//! carry no weight: a saturated spot is fitted to its unsaturated wings, which keeps the fit
//! unbiased (censored pixels simply drop out).

// math's SPD solves kept: a per-spot hot path, and nalgebra's round and refuse differently.
use super::{Chi2Split, GRAIN_GRID, NoiseSums, SPOT_PIXEL_SIGMAS, SpeckleMoments};
use crate::damping::Damping;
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
    /// The model is integrated over each pixel's area ([`row_model`]), not sampled at its
    /// centre: for undersampled spots, whose pixels a sampled Gaussian does not describe.
    pub(crate) integrate: bool,
    /// The full scale in the window's values at its reference point, and the background's
    /// tilt taken out of them (DN per px along x and y): the ceiling of pixel `(i, j)` is
    /// `full_scale - gx (x0 + i) - gy (y0 + j)`.
    pub(crate) full_scale: f64,
    pub(crate) tilt: (f64, f64),
    /// Some pixel of the spot saturated (and was left out).
    pub(crate) saturated: bool,
}

impl Window {
    pub(crate) fn new() -> Self {
        Window {
            x0: 0.0,
            y0: 0.0,
            nx: 0,
            ny: 0,
            vals: [f32::NAN; MAX_PIX],
            integrate: false,
            full_scale: f64::INFINITY,
            tilt: (0.0, 0.0),
            saturated: false,
        }
    }
}

/// Standard deviations of a pixel's noise within which its model's value may come to full
/// scale before the pixel is left out of a saturated spot's fit ([`censor_near_full_scale`]).
pub(crate) const NEAR_FULL_SCALE_SIGMAS: f64 = 2.5;

/// Leaves out of the fit at `p` the pixels whose model comes within
/// [`NEAR_FULL_SCALE_SIGMAS`] of their noise's standard deviation of full scale: true if any.
/// The pixels that saturated are out already; a pixel whose mean nears full scale stays in only
/// when its noise happened low, which biases the fit and narrows its scatter (the spot's
/// brightest unsaturated pixels, where speckle is strongest). The model's value does not
/// select on the noise.
pub(crate) fn censor_near_full_scale(
    win: &mut Window,
    p: &[f64; NP],
    (noise2, inv_gain, speckle2): (f64, f64, f64),
) -> bool {
    let hf = libm::exp(-p[4]);
    let mut srow = [0.0; MAX_W];
    let (gx, gy) = win.tilt;
    let mut changed = false;
    for j in 0..win.ny {
        row_model(win, j, p, hf, &mut srow, None);
        for i in 0..win.nx {
            let k = j * win.nx + i;
            if win.vals[k].is_nan() {
                continue;
            }
            let s = srow[i];
            let ceiling = win.full_scale - gx * (win.x0 + i as f64) - gy * (win.y0 + j as f64);
            let sd = sqrt(variance(s, noise2, inv_gain, speckle2));
            if p[3] + s + NEAR_FULL_SCALE_SIGMAS * sd >= ceiling {
                win.vals[k] = f32::NAN;
                changed = true;
            }
        }
    }
    changed
}

/// Gauss-Legendre nodes and weights of 3 points on `[-1/2, 1/2]`: a pixel's integral of the
/// model, exact for polynomials of degree 5 in each direction (a Gaussian of 0.5 px to about
/// 1e-3).
const GAUSS_LEGENDRE_3: [(f64, f64); 3] = [
    (-0.387_298_334_620_741_7, 5.0 / 18.0),
    (0.0, 8.0 / 18.0),
    (0.387_298_334_620_741_7, 5.0 / 18.0),
];

/// The model's signal `s_i = A e_i` (and, with `jac`, its Jacobian) at the pixels of window row
/// `j`: at each pixel's centre, or, in a window marked [`Window::integrate`], averaged over the
/// pixel's area.
#[inline]
fn row_model(
    win: &Window,
    j: usize,
    p: &[f64; NP],
    hf: f64,
    s: &mut [f64; MAX_W],
    mut jac: Option<&mut [[f64; NP]; MAX_W]>,
) {
    let [x0, y0, amp, _, a, b, c] = *p;
    let nx = win.nx;
    let mut ex = [0.0; MAX_W];
    if !win.integrate {
        row_exps(win, j, p, hf, &mut ex);
        let dy = win.y0 + j as f64 - y0;
        for i in 0..nx {
            s[i] = amp * ex[i];
            if let Some(jc) = jac.as_deref_mut() {
                let dx = win.x0 + i as f64 - x0;
                jc[i] = jacobian(s[i], ex[i], dx, dy, a, b, c);
            }
        }
        return;
    }
    s[..nx].fill(0.0);
    if let Some(jc) = jac.as_deref_mut() {
        jc[..nx].fill([0.0; NP]);
    }
    for &(oy, wy) in &GAUSS_LEGENDRE_3 {
        for &(ox, wx) in &GAUSS_LEGENDRE_3 {
            // The pixels' points `(x + ox, y + oy)` are the spot moved by `(-ox, -oy)`.
            let q = [x0 - ox, y0 - oy, amp, p[3], a, b, c];
            row_exps(win, j, &q, hf, &mut ex);
            let w = wx * wy;
            let dy = win.y0 + j as f64 + oy - y0;
            for i in 0..nx {
                let si = amp * ex[i];
                s[i] += w * si;
                if let Some(jc) = jac.as_deref_mut() {
                    let dx = win.x0 + i as f64 + ox - x0;
                    let d = jacobian(si, ex[i], dx, dy, a, b, c);
                    for u in 0..NP {
                        jc[i][u] += w * d[u];
                    }
                }
            }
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

/// A pixel's noise variance (DN^2) for the fit's weights at the model's signal `s`: the
/// background's, the shot noise's and, when the camera's speckle is known, the speckle's
/// (`speckle2` its contrast squared; its correlation between pixels is left to the
/// covariance's sandwich).
#[inline(always)]
fn variance(s: f64, noise2: f64, inv_gain: f64, speckle2: f64) -> f64 {
    let s = s.max(0.0);
    noise2 + s * inv_gain + speckle2 * s * s
}

/// Normal equations `H = J^T W J`, gradient `J^T W r`, cost `r^T W r`, with the weights from
/// the model at `p` stored into `w`.
fn normal_equations(
    win: &Window,
    p: &[f64; NP],
    (noise2, inv_gain, speckle2): (f64, f64, f64),
    w: &mut [f32; MAX_PIX],
) -> ([[f64; NP]; NP], [f64; NP], f64, usize) {
    let mut h = [[0.0; NP]; NP];
    let mut g = [0.0; NP];
    let mut cost = 0.0;
    let mut n = 0;
    let bg = p[3];
    let hf = libm::exp(-p[4]);
    let mut srow = [0.0; MAX_W];
    let mut jrow = [[0.0; NP]; MAX_W];
    for j in 0..win.ny {
        row_model(win, j, p, hf, &mut srow, Some(&mut jrow));
        for i in 0..win.nx {
            let k = j * win.nx + i;
            let d = win.vals[k];
            if d.is_nan() {
                continue;
            }
            let s = srow[i];
            let wk = 1.0 / variance(s, noise2, inv_gain, speckle2);
            w[k] = wk as f32;
            let r = d as f64 - (bg + s);
            let jac = jrow[i];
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
    let bg = p[3];
    let hf = libm::exp(-p[4]);
    let mut srow = [0.0; MAX_W];
    let mut cost = 0.0;
    for j in 0..win.ny {
        row_model(win, j, p, hf, &mut srow, None);
        for i in 0..win.nx {
            let k = j * win.nx + i;
            let d = win.vals[k];
            if d.is_nan() {
                continue;
            }
            let r = d as f64 - (bg + srow[i]);
            cost += w[k] as f64 * r * r;
        }
    }
    cost
}

/// Fits the model to the window from `p` (see the module documentation), each pixel weighed
/// by the inverse of its [`variance`] under `noise = (noise2, inv_gain, speckle2)`. `None`
/// when the fit does not converge within `max_iterations` or its information matrix is
/// singular.
pub(crate) fn gauss_fit(
    win: &Window,
    mut p: [f64; NP],
    noise: (f64, f64, f64),
    max_iterations: u32,
) -> Option<FitResult> {
    if !valid(&p, win) {
        return None;
    }
    let mut w = [0f32; MAX_PIX];
    let (mut h, mut g, mut cost, n) = normal_equations(win, &p, noise, &mut w);
    if n <= NP {
        return None;
    }
    let mut damping = Damping {
        ceiling: 1e10,
        ..Damping::new(1e-3, 1e-9)
    };
    let mut converged = false;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let step = damping.try_steps(|lambda| {
            let mut ha = h;
            for k in 0..NP {
                ha[k][k] *= 1.0 + lambda;
            }
            let d = solve_spd(&ha, &g)?;
            let mut pn = p;
            for k in 0..NP {
                pn[k] += d[k];
            }
            (valid(&pn, win) && cost_with(win, &pn, &w) <= cost).then_some((pn, d))
        });
        let Some((pn, d)) = step else {
            // No step lowers the cost: at the minimum to working precision.
            converged = true;
            break;
        };
        p = pn;
        (h, g, cost, _) = normal_equations(win, &p, noise, &mut w);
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
/// of `e_i = r_i^2 - sigma_bg^2 (1 - h_i)` on `z_i = sum_j (I - H)_ij^2 s_j`, clamped at 0,
/// `H` the fit's hat matrix, `h_i` its diagonal (the leverage of pixel `i`) and `s_i = A e_i`
/// the model's signal: a fit of 7 parameters to a small spot absorbs much of the noise of its
/// central pixels, and under independent noise of variance `sigma_bg^2 + s_i / g`,
/// `E r_i^2 = sigma_bg^2 (1 - h_i) + z_i / g` exactly (to first order in the fit). Used when
/// the caller does not give the gain.
///
/// Speckle adds noise proportional to the signal itself (variance `c^2 s_i^2`, correlated
/// over a grain), which a regression on `s_i` would take for shot noise, hiding it from the
/// excess-noise test ([`excess_noise`]). So when the residuals of neighbouring pixels are
/// correlated ([`correlated`]) or their squares grow as `s_i^2` ([`speckle_resolved`]), the
/// estimate is 0: no shot noise is resolved beside the speckle, and [`excess_noise`] models the
/// whole signal-dependent noise.
///
/// The unbiased regression's sums leave out the pixels whose model exceeds `clip_dn` (the
/// clipping near full scale takes their noise).
///
/// Also returns the sums of the regression of the excess squared residuals on `s` and `s^2`
/// ([`NoiseSums`]), which a caller pools over a camera's spots to resolve the camera's shot
/// noise beside speckle where one spot is too small to.
pub(crate) fn shot_noise_estimate(
    win: &Window,
    p: &[f64; NP],
    noise2: f64,
    clip_dn: f64,
) -> (f64, NoiseSums) {
    let mut w = [0f32; MAX_PIX];
    let (h, _, _, _) = normal_equations(win, p, (noise2, 0.0, 0.0), &mut w);
    let Some(hinv) = invert_spd(&h) else {
        return (0.0, NoiseSums::default());
    };
    let bg = p[3];
    let hf = libm::exp(-p[4]);
    let mut srow = [0.0; MAX_W];
    let mut jrow = [[0.0; NP]; MAX_W];
    // The hat matrix's rows weighted by the signal: E r_i^2 = sigma_bg^2 (1 - h_i) +
    // (1/g) z_i with z_i = sum_j (I - H)_ij^2 s_j = s_i (1 - 2 h_i) + sum_j H_ij^2 s_j, and
    // sum_j H_ij^2 s_j = j_i^T G j_i with G = M K M, M = (J^T J)^-1 = hinv / noise2,
    // K = sum_j s_j j_j j_j^T. Exact for independent noise, where `r_i^2 / (1 - h_i)` is
    // biased wherever the noise varies over the window (it does, with the signal).
    let mut k = [[0.0f64; NP]; NP];
    for j in 0..win.ny {
        row_model(win, j, p, hf, &mut srow, Some(&mut jrow));
        for i in 0..win.nx {
            if win.vals[j * win.nx + i].is_nan() {
                continue;
            }
            let (sig, jac) = (srow[i], jrow[i]);
            for u in 0..NP {
                for v in 0..NP {
                    k[u][v] += sig.max(0.0) * jac[u] * jac[v];
                }
            }
        }
    }
    let mut g = [[0.0f64; NP]; NP];
    for u in 0..NP {
        for v in 0..NP {
            let mut t = 0.0;
            for q in 0..NP {
                for r in 0..NP {
                    t += hinv[u][q] * k[q][r] * hinv[r][v];
                }
            }
            g[u][v] = t / (noise2 * noise2);
        }
    }
    let (mut num, mut den) = (0.0, 0.0);
    // Each pixel's signal and excess squared residual, for the joint regression.
    let mut sigs = [0f32; MAX_PIX];
    let mut ys = [0f32; MAX_PIX];
    let mut unbiased = [[0f32; 3]; MAX_PIX];
    let mut res = [0f32; MAX_PIX];
    let mut m = 0;
    for j in 0..win.ny {
        row_model(win, j, p, hf, &mut srow, Some(&mut jrow));
        for i in 0..win.nx {
            let d = win.vals[j * win.nx + i];
            if d.is_nan() {
                continue;
            }
            let (sig, jac) = (srow[i], jrow[i]);
            let (mut lev, mut q) = (0.0, 0.0);
            for u in 0..NP {
                let (mut t, mut tg) = (0.0, 0.0);
                for v in 0..NP {
                    t += hinv[u][v] * jac[v];
                    tg += g[u][v] * jac[v];
                }
                lev += jac[u] * t;
                q += jac[u] * tg;
            }
            let lev_exact = lev / noise2;
            let lev = lev_exact.clamp(0.0, 0.95);
            let r = d as f64 - (bg + sig);
            let y = r * r / (1.0 - lev) - noise2;
            res[j * win.nx + i] = r as f32;
            // The unbiased pair: E e = z / g.
            let z = sig.max(0.0) * (1.0 - 2.0 * lev_exact) + q;
            let e = r * r - noise2 * (1.0 - lev_exact);
            num += z * e;
            den += z * z;
            sigs[m] = sig as f32;
            ys[m] = y as f32;
            // Pixels whose mean nears full scale are clipped, their noise with them (by the
            // model's value, not the pixel's, which would select on the noise).
            unbiased[m] = if bg + sig < clip_dn {
                [(1.0 - lev_exact) as f32, z as f32, e as f32]
            } else {
                [0.0; 3]
            };
            m += 1;
        }
    }
    let shot_alone = if den > 0.0 { (num / den).max(0.0) } else { 0.0 };
    let mut sums = NoiseSums::of(&sigs[..m], &ys[..m], noise2, shot_alone);
    sums.add_shot(&unbiased[..m]);
    sums.neighbours = neighbour_products(win, &res);
    if sums.neighbour_z() > 2.0 || sums.speckle_resolved() {
        return (0.0, sums);
    }
    if den > 0.0 && num > 0.0 && (num / den).is_finite() {
        (num / den, sums)
    } else {
        (0.0, sums)
    }
}

/// The products of neighbouring residuals `res` of the window (0 for excluded pixels) along
/// rows and columns, `[sum r_i r_j, sum r_i^2 r_j^2]`: their ratio `sum / sqrt(sum of squares)`
/// is the correlation in standard deviations of its value were they independent; above 2 a
/// speckle grain correlates them, as shot noise does not.
fn neighbour_products(win: &Window, res: &[f32; MAX_PIX]) -> [f64; 2] {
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
    [sum, var]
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
    /// The residuals' statistics it was measured from (zero for a known speckle).
    pub(crate) moments: SpeckleMoments,
}

/// Grains (px) at which a spot's speckle statistics are evaluated: [`GRAIN_GRID`] points
/// spaced evenly in `log g` over [`GRAIN_RANGE`].
pub(crate) fn grain_at(j: usize) -> f64 {
    let (lo, hi) = (libm::log(GRAIN_RANGE.0), libm::log(GRAIN_RANGE.1));
    libm::exp(lo + (hi - lo) * j as f64 / (GRAIN_GRID - 1) as f64)
}

/// The chi-square's excess over its degrees of freedom, in its standard deviations, beyond
/// which the residuals show noise the model does not have. High: a small clean spot's fit at
/// low SNR departs a little from its model, and a speckled spot exceeds it by hundreds.
const EXCESS_SIGMAS: f64 = 6.0;

/// Largest reach of the excess noise's correlation (px).
const MAX_GRAIN_REACH: usize = 6;
/// Range of the correlation length searched (px).
pub(crate) const GRAIN_RANGE: (f64, f64) = (0.25, 3.0);

/// The fixed parts of a fit for [`excess_noise`]: the window, the solution, its weights, the
/// model's signal and Jacobian at each pixel, and the pixels whose neighbouring pairs the lag
/// statistic sums (all when `None`).
#[derive(Clone, Copy)]
struct Sandwich<'a> {
    win: &'a Window,
    p: &'a [f64; NP],
    w: &'a [f32; MAX_PIX],
    model: &'a Model,
    pairs: Option<&'a [bool; MAX_PIX]>,
}

/// The model's signal and Jacobian at each pixel of a window, evaluated once: the sandwich's
/// matrices pass over the window some twenty times (a few hundred for a pooled spot's grain
/// grid), and the model's exponentials cost most of each pass.
pub(crate) struct Model {
    s: [f64; MAX_PIX],
    jac: [[f32; NP]; MAX_PIX],
}

impl Model {
    fn of(win: &Window, p: &[f64; NP]) -> Self {
        let mut m = Model {
            s: [0.0; MAX_PIX],
            jac: [[0.0; NP]; MAX_PIX],
        };
        let hf = libm::exp(-p[4]);
        let mut srow = [0.0; MAX_W];
        let mut jrow = [[0.0; NP]; MAX_W];
        for j in 0..win.ny {
            row_model(win, j, p, hf, &mut srow, Some(&mut jrow));
            for i in 0..win.nx {
                let k = j * win.nx + i;
                m.s[k] = srow[i];
                for (a, b) in m.jac[k].iter_mut().zip(&jrow[i]) {
                    *a = *b as f32;
                }
            }
        }
        m
    }
}

impl<'a> Sandwich<'a> {
    /// The fit at `p` of `win` with weights `w` and `model` its [`Model::of`], every pair of
    /// neighbours summed.
    fn new(win: &'a Window, p: &'a [f64; NP], w: &'a [f32; MAX_PIX], model: &'a Model) -> Self {
        Sandwich {
            win,
            p,
            w,
            model,
            pairs: None,
        }
    }

    /// Calls `f(k, s, jac)` for every fitted pixel `k` with its signal and Jacobian.
    fn each(&self, mut f: impl FnMut(usize, f64, &[f64; NP])) {
        let n = self.win.nx * self.win.ny;
        for k in 0..n {
            if self.win.vals[k].is_nan() {
                continue;
            }
            let jac = self.model.jac[k].map(f64::from);
            f(k, self.model.s[k], &jac);
        }
    }

    /// The sum over the four neighbours of each pixel of `field` into `out` (with `pairs`,
    /// over those of the pixels it marks, and 0 at the others: the adjacency restricted to
    /// them, still symmetric).
    fn neighbours(&self, field: &[f32; MAX_PIX], out: &mut [f32; MAX_PIX]) {
        let (nx, ny) = (self.win.nx, self.win.ny);
        let keep = |k: usize| self.pairs.is_none_or(|m| m[k]);
        for j in 0..ny {
            for i in 0..nx {
                let k = j * nx + i;
                let mut acc = 0.0;
                if keep(k) {
                    if i > 0 && keep(k - 1) {
                        acc += field[k - 1];
                    }
                    if i + 1 < nx && keep(k + 1) {
                        acc += field[k + 1];
                    }
                    if j > 0 && keep(k - nx) {
                        acc += field[k - nx];
                    }
                    if j + 1 < ny && keep(k + nx) {
                        acc += field[k + nx];
                    }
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
    /// `A` the four-neighbour adjacency; into `cols`, when given, `rho * (w s J_u)` for each
    /// parameter `u` (the columns of `S W J`, less their pixel's own signal).
    fn speckle_matrices(
        &self,
        g: f64,
        with_d: bool,
        mut cols: Option<&mut [[f32; MAX_PIX]; NP]>,
    ) -> ([[f64; NP]; NP], [[f64; NP]; NP]) {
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
            if let Some(c) = cols.as_deref_mut() {
                c[u] = y;
            }
            if !with_d {
                continue;
            }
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

fn sum(a: &[[f64; NP]; NP], b: &[[f64; NP]; NP]) -> [[f64; NP]; NP] {
    let mut m = *a;
    for (row, brow) in m.iter_mut().zip(b) {
        for (x, y) in row.iter_mut().zip(brow) {
            *x += y;
        }
    }
    m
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
/// products of neighbouring residuals `L = r^T A r / 2` (`A` the four-neighbour adjacency of
/// the spot's pixels, those of [`SPOT_PIXEL_SIGMAS`] or more of signal),
/// `E L = -tr(H^-1 E) / 2 + c^2 (rho(1) sum_(i~j) s_i s_j - tr(H^-1 D) + tr(H^-1 B H^-1 E) / 2)`,
/// `E = J^T A J`, `D = J^T W S A J`. Both growths are evaluated on a grid of grains
/// ([`grain_at`]), and the grain is the one whose `c^2` from the chi-square predicts the
/// observed `L` ([`SpeckleMoments::solve`], which a camera's pooled spots solve the same way).
/// The centroid covariance is then the sandwich `H^-1 + c^2 H^-1 B H^-1` (its centre block).
pub(crate) fn excess_noise(
    win: &Window,
    p: &[f64; NP],
    noise2: f64,
    inv_gain: f64,
    pool: bool,
    split: bool,
) -> (Option<Excess>, Option<SpeckleMoments>, Chi2Split) {
    let none = [[0.0; 4]; 2];
    let mut w = [0f32; MAX_PIX];
    let (h, _, chi2, n) = normal_equations(win, p, (noise2, inv_gain, 0.0), &mut w);
    if n <= NP + 2 {
        return (None, None, none);
    }
    let dof = (n - NP) as f64;
    let significant = chi2 > dof + EXCESS_SIGMAS * sqrt(2.0 * dof);
    // With `pool`, the statistics of every spot, whose excess a camera's spots pool even
    // when none shows it alone (spots of a pixel or less, a faint speckle).
    if !(significant || pool || split) {
        return (None, None, none);
    }
    let Some(hinv) = invert_spd(&h) else {
        return (None, None, none);
    };
    let model = Model::of(win, p);
    let fit = Sandwich::new(win, p, &w, &model);
    let [a_bg, a_shot] = noise_matrices(&fit, noise2, inv_gain);
    let base = chi2_split(&fit, &hinv, [&a_bg, &a_shot], None, noise2, inv_gain);
    let split = if split { base } else { none };
    if !(significant || pool) {
        return (None, None, split);
    }
    let am = sum(&a_bg, &a_shot);
    let moments = speckle_moments(
        &fit,
        &hinv,
        (noise2, inv_gain),
        &am,
        (chi2 - dof, dof),
        &base,
    );
    if !significant {
        return (None, Some(moments), split);
    }
    let excess = moments.solve().and_then(|sp| {
        let (bm, _) = fit.speckle_matrices(sp.grain_px, false, None);
        Some(Excess {
            cov: sandwich_covariance(&hinv, &bm, sp.contrast * sp.contrast)?,
            contrast: sp.contrast,
            grain_px: sp.grain_px,
            moments,
        })
    });
    (excess, Some(moments), split)
}

/// The residuals' speckle statistics of a fit under its weights (the shot noise's, or a
/// known speckle's), `am` the shot and background noise's `J^T W V W J`: the chi-square's
/// `excess` over what that noise gives it (of `dof` degrees of freedom), with `base` its split
/// ([`chi2_split`]), the products of neighbouring residuals beyond
/// what that noise gives them through the fit's projection, and both statistics' growths per
/// unit contrast squared at each grain of the grid ([`excess_noise`] has the formulas).
fn speckle_moments(
    fit: &Sandwich,
    hinv: &[[f64; NP]; NP],
    (noise2, inv_gain): (f64, f64),
    am: &[[f64; NP]; NP],
    (excess, dof): (f64, f64),
    base: &Chi2Split,
) -> SpeckleMoments {
    let (win, w) = (fit.win, fit.w);
    let bg = fit.p[3];
    let (nx, ny) = (win.nx, win.ny);
    // Residuals and signals (0 for excluded pixels), and the spot's pixels, whose neighbouring
    // pairs alone the lag statistic sums: speckle multiplies the spot's light, and the
    // window's other pixels' products carry only the background plane's misfit, which a
    // speckle's grain would otherwise be measured from (twice the grain on a 4 x 4 binned
    // camera's footprints over a ramp).
    let mut res = [0f32; MAX_PIX];
    let mut sig = [0f32; MAX_PIX];
    let mut near = [false; MAX_PIX];
    let spot_from = SPOT_PIXEL_SIGMAS * sqrt(noise2);
    let mut sum_ws2 = 0.0;
    fit.each(|k, s, _| {
        res[k] = (win.vals[k] as f64 - (bg + s)) as f32;
        sig[k] = s as f32;
        near[k] = s >= spot_from;
        sum_ws2 += w[k] as f64 * s * s;
    });
    let fit = &Sandwich {
        pairs: Some(&near),
        ..*fit
    };
    // E = J^T A J, and E_v the same with each neighbour's row scaled by `w v` (1 under the
    // shot noise's weights, where E_v = E).
    // Under the shot noise's weights `w v` is 1 but for rounding, and E_v is E.
    let mut noise_weighted = true;
    fit.each(|k, s, _| {
        noise_weighted &= abs(w[k] as f64 * variance(s, noise2, inv_gain, 0.0) - 1.0) < 1e-4;
    });
    let mut em = [[0.0; NP]; NP];
    let mut em_v = [[0.0; NP]; NP];
    {
        let mut ju = [0f32; MAX_PIX];
        let mut aj = [0f32; MAX_PIX];
        let passes: &[bool] = if noise_weighted {
            &[false]
        } else {
            &[false, true]
        };
        for u in 0..NP {
            for &scaled in passes {
                let m = if scaled { &mut em_v } else { &mut em };
                ju.fill(0.0);
                fit.each(|k, s, jac| {
                    let wv = if scaled {
                        w[k] as f64 * variance(s, noise2, inv_gain, 0.0)
                    } else {
                        1.0
                    };
                    ju[k] = (wv * jac[u]) as f32;
                });
                fit.neighbours(&ju, &mut aj);
                fit.each(|k, _, jac| {
                    for (row, jv) in m.iter_mut().zip(jac) {
                        row[u] += jv * aj[k] as f64;
                    }
                });
            }
        }
    }
    let (mut lag_rr, mut lag_ss) = (0.0, 0.0);
    for j in 0..ny {
        for i in 0..nx {
            let k = j * nx + i;
            if !near[k] {
                continue;
            }
            let (r0, s0) = (res[k] as f64, sig[k] as f64);
            if i + 1 < nx && near[k + 1] {
                lag_rr += r0 * res[k + 1] as f64;
                lag_ss += s0 * sig[k + 1] as f64;
            }
            if j + 1 < ny && near[k + nx] {
                lag_rr += r0 * res[k + nx] as f64;
                lag_ss += s0 * sig[k + nx] as f64;
            }
        }
    }
    // Under white noise `V`: `E L = -tr(H^-1 E_v) + tr(H^-1 A H^-1 E) / 2`, `A = J^T W V W J`
    // (`-tr(H^-1 E) / 2` under the shot noise's weights, where `A = H`).
    let ha = product(hinv, am);
    let em_v = if noise_weighted { &em } else { &em_v };
    let lag_white = -trace_product(hinv, em_v) + 0.5 * trace_product(&product(&ha, hinv), &em);
    // The chi-square's and the lag statistic's growth per unit contrast squared at each grain
    // of the grid: what a camera's spots pool, and what this spot's estimate solves.
    let mut moments = SpeckleMoments {
        excess,
        lag: lag_rr - lag_white,
        dof,
        residual: [base[0][0], base[1][0]],
        background: [base[0][1], base[1][1]],
        ..SpeckleMoments::default()
    };
    let mut cols = [[0f32; MAX_PIX]; NP];
    for j in 0..GRAIN_GRID {
        let g = grain_at(j);
        let (bm, dm) = fit.speckle_matrices(g, true, Some(&mut cols));
        let hb = product(hinv, &bm);
        moments.t1[j] = sum_ws2 - trace_product(hinv, &bm);
        moments.t1_spot[j] = spot_speckle_share(fit, hinv, &bm, &cols, noise2);
        moments.l1[j] = libm::exp(-0.5 / (g * g)) * lag_ss - trace_product(hinv, &dm)
            + 0.5 * trace_product(&product(&hb, hinv), &em);
    }
    moments
}

/// The centroid covariance of a fit at `p` made with the weights of a known speckle
/// ([`variance`] with `speckle2 = c^2`), under the noise it has: shot and background noise
/// `v_i = noise2 + s_i inv_gain` and the speckle, of the caller's contrast and grain, whatever
/// this spot's residuals say (one spot's measurement scatters, and with its own error). The
/// sandwich `H^-1 (A + c^2 B) H^-1`, `H = J^T W J`, `A = J^T W V W J` (`V` the shot and
/// background variances), `B = J^T W S W J` as in [`excess_noise`]. Also returns the trace of
/// the shot and background noise's share, `H^-1 A H^-1`, and the chi-square's expectation
/// `a + c^2 b` as `[a, b]`. `None` when the fit's information is singular.
pub(crate) fn speckle_covariance(
    win: &Window,
    p: &[f64; NP],
    noise2: f64,
    inv_gain: f64,
    speckle: super::Speckle,
    pool: bool,
) -> Option<(Excess, f64, Chi2Split, Option<SpeckleMoments>)> {
    let c2 = speckle.contrast * speckle.contrast;
    let mut w = [0f32; MAX_PIX];
    let (h, _, _, n) = normal_equations(win, p, (noise2, inv_gain, c2), &mut w);
    if n <= NP {
        return None;
    }
    let hinv = invert_spd(&h)?;
    let model = Model::of(win, p);
    let fit = Sandwich::new(win, p, &w, &model);
    let mut cols = [[0f32; MAX_PIX]; NP];
    let (bm, _) = fit.speckle_matrices(speckle.grain_px, false, Some(&mut cols));
    let [a_bg, a_shot] = noise_matrices(&fit, noise2, inv_gain);
    let am = sum(&a_bg, &a_shot);
    let shot = product(&product(&hinv, &am), &hinv);
    let split = chi2_split(
        &fit,
        &hinv,
        [&a_bg, &a_shot],
        Some((&bm, &cols)),
        noise2,
        inv_gain,
    );
    // With `pool`, the residuals' statistics under these weights: pooled, they measure the
    // speckle again, its grain too, as this fit sees it.
    let moments = pool.then(|| {
        let excess = split[0][0] + split[1][0] - split[0][1] - split[1][1];
        speckle_moments(
            &fit,
            &hinv,
            (noise2, inv_gain),
            &am,
            (excess, (n - NP) as f64),
            &split,
        )
    });
    let mut total = [[0.0; NP]; NP];
    for u in 0..NP {
        for v in 0..NP {
            total[u][v] = am[u][v] + c2 * bm[u][v];
        }
    }
    let cov = product(&product(&hinv, &total), &hinv);
    // Symmetric to the last bit (B is summed in single precision).
    let off = 0.5 * (cov[0][1] + cov[1][0]);
    let cov = [[cov[0][0], off], [off, cov[1][1]]];
    if !(cov[0][0] > 0.0 && cov[1][1] > 0.0 && cov[0][0] * cov[1][1] > off * off) {
        return None;
    }
    let excess = Excess {
        cov,
        contrast: speckle.contrast,
        grain_px: speckle.grain_px,
        moments: SpeckleMoments::default(),
    };
    Some((excess, shot[0][0] + shot[1][1], split, moments))
}

/// `J^T W V W J` of the background's variance and of the shot noise's, apart (their sum is
/// `H` under the shot noise's weights): [`chi2_split`] scales the first.
fn noise_matrices(fit: &Sandwich, noise2: f64, inv_gain: f64) -> [[[f64; NP]; NP]; 2] {
    let (mut a_bg, mut a_shot) = ([[0.0; NP]; NP], [[0.0; NP]; NP]);
    fit.each(|k, s, jac| {
        let wk = fit.w[k] as f64;
        let (zb, zs) = (wk * wk * noise2, wk * wk * s.max(0.0) * inv_gain);
        for u in 0..NP {
            for v in 0..NP {
                a_bg[u][v] += zb * jac[u] * jac[v];
                a_shot[u][v] += zs * jac[u] * jac[v];
            }
        }
    });
    [a_bg, a_shot]
}

/// A speckle's `B` and the columns of `S W J` less their pixel's signal, for [`chi2_split`].
type SpeckleShare<'a> = (&'a [[f64; NP]; NP], &'a [[f32; MAX_PIX]; NP]);

/// [`Chi2Split`] of a fit: `a` the background's and the shot noise's [`noise_matrices`],
/// `speckle` the speckle's `B` and the columns of `S W J` less their pixel's signal (the
/// speckle's share is 0 without). Per pixel, the projected variance's diagonal is
/// `V_k (1 - 2 Q_kk) + q_k A q_k^T` and `s_k^2 - 2 s_k q_k . cols_k + q_k B q_k^T`,
/// `q_k = J_k H^-1`.
fn chi2_split(
    fit: &Sandwich,
    hinv: &[[f64; NP]; NP],
    a: [&[[f64; NP]; NP]; 2],
    speckle: Option<SpeckleShare>,
    noise2: f64,
    inv_gain: f64,
) -> Chi2Split {
    let mut out = [[0.0; 4]; 2];
    let spot_from = SPOT_PIXEL_SIGMAS * sqrt(noise2);
    fit.each(|k, s, jac| {
        let wk = fit.w[k] as f64;
        let q = row_projection(jac, hinv);
        let keep = 1.0 - 2.0 * wk * (0..NP).map(|u| q[u] * jac[u]).sum::<f64>();
        let bg = noise2 * keep + quad(a[0], &q);
        let shot = s.max(0.0) * inv_gain * keep + quad(a[1], &q);
        let sp = speckle.map_or(0.0, |(bm, cols)| speckle_diagonal(k, s, &q, bm, cols));
        let r = fit.win.vals[k] as f64 - (fit.p[3] + s);
        let g = &mut out[usize::from(s >= spot_from)];
        g[0] += wk * (r * r - shot);
        g[1] += wk * bg;
        g[2] += wk * sp;
        g[3] += wk * shot;
    });
    out
}

/// The speckle's share per unit contrast squared of the chi-square of the spot's pixels
/// ([`chi2_split`]'s, for one grain's `B` and `cols`).
fn spot_speckle_share(
    fit: &Sandwich,
    hinv: &[[f64; NP]; NP],
    bm: &[[f64; NP]; NP],
    cols: &[[f32; MAX_PIX]; NP],
    noise2: f64,
) -> f64 {
    let spot_from = SPOT_PIXEL_SIGMAS * sqrt(noise2);
    let mut share = 0.0;
    fit.each(|k, s, jac| {
        if s >= spot_from {
            let q = row_projection(jac, hinv);
            share += fit.w[k] as f64 * speckle_diagonal(k, s, &q, bm, cols);
        }
    });
    share
}

/// `q_k = J_k H^-1`, a pixel's row of the fit's projection before its weight.
fn row_projection(jac: &[f64; NP], hinv: &[[f64; NP]; NP]) -> [f64; NP] {
    let mut q = [0.0; NP];
    for (v, qv) in q.iter_mut().enumerate() {
        *qv = (0..NP).map(|u| jac[u] * hinv[u][v]).sum();
    }
    q
}

/// `q^T M q`.
fn quad(m: &[[f64; NP]; NP], q: &[f64; NP]) -> f64 {
    let mut t = 0.0;
    for u in 0..NP {
        for v in 0..NP {
            t += q[u] * m[u][v] * q[v];
        }
    }
    t
}

/// Pixel `k`'s diagonal entry of the speckle's projected covariance per unit contrast
/// squared, `s_k^2 - 2 s_k q_k . cols_k + q_k B q_k^T`.
fn speckle_diagonal(
    k: usize,
    s: f64,
    q: &[f64; NP],
    bm: &[[f64; NP]; NP],
    cols: &[[f32; MAX_PIX]; NP],
) -> f64 {
    let qs = (0..NP).map(|u| q[u] * cols[u][k] as f64).sum::<f64>();
    s * s - 2.0 * s * qs + quad(bm, q)
}

/// The centre block of `H^-1 + c2 H^-1 B H^-1`; `None` unless positive definite.
fn sandwich_covariance(
    hinv: &[[f64; NP]; NP],
    bm: &[[f64; NP]; NP],
    c2: f64,
) -> Option<[[f64; 2]; 2]> {
    let extra = product(&product(hinv, bm), hinv);
    // Symmetric to the last bit (B is summed in single precision).
    let off = 0.5 * (hinv[0][1] + hinv[1][0] + c2 * (extra[0][1] + extra[1][0]));
    let cov = [
        [hinv[0][0] + c2 * extra[0][0], off],
        [off, hinv[1][1] + c2 * extra[1][1]],
    ];
    (cov[0][0] > 0.0 && cov[1][1] > 0.0 && cov[0][0] * cov[1][1] > off * off).then_some(cov)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    /// Pooled over spots drawn from the fit's own model with Gaussian noise of variance
    /// `sigma_bg^2 + s / g`, the shot-noise regression recovers `1 / g` (unweighted: with
    /// weights from each spot's own estimate it came out a third low at sigma 1 px).
    #[test]
    fn the_pooled_shot_noise_regression_is_unbiased_on_the_model() {
        let mut rng = StdRng::seed_from_u64(3);
        for sigma in [1.0f64, 2.0] {
            let (noise2, inv_gain, amp, bg) = (0.2f64, 0.0128f64, 150.0f64, 13.0f64);
            let mut pooled = NoiseSums::default();
            for _ in 0..200 {
                let half = (3.5 * sigma + 1.0).ceil() as usize;
                let n = 2 * half + 1;
                let mut win = Window::new();
                win.nx = n;
                win.ny = n;
                win.x0 = -(half as f64);
                win.y0 = -(half as f64);
                let (u, v) = (rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5);
                let a = 1.0 / (sigma * sigma);
                for j in 0..n {
                    for i in 0..n {
                        let (dx, dy) = (win.x0 + i as f64 - u, win.y0 + j as f64 - v);
                        let s = amp * (-0.5 * a * (dx * dx + dy * dy)).exp();
                        let z: f64 = StandardNormal.sample(&mut rng);
                        win.vals[j * n + i] = (bg + s + z * (noise2 + inv_gain * s).sqrt()) as f32;
                    }
                }
                let f =
                    gauss_fit(&win, [u, v, amp, bg, a, 0.0, a], (noise2, 0.0, 0.0), 30).unwrap();
                let (_, sums) = shot_noise_estimate(&win, &f.p, noise2, f64::INFINITY);
                pooled.add(&sums);
            }
            let m = pooled.noise_model().unwrap();
            std::println!("sigma {sigma}: {m:?}");
            // Within 5 %: first order in the fit, the estimate leaves a few per cent.
            assert!(
                (m.inv_gain / inv_gain - 1.0).abs() < 0.05,
                "sigma {sigma}: {m:?}"
            );
        }
    }
}
