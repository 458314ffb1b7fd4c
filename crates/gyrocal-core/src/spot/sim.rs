//! Spot simulator and the Cramér–Rao bound of the centroid (documented at [`render_spots`]
//! and [`centroid_cramer_rao`]).

use super::SpotError;
use super::fit::from_axes;
use super::image::required_elements;
use crate::math::{abs, normal_interval, sqrt};
use nalgebra::Matrix2;

/// A simulated spot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSpot {
    /// Centre, pixels (origin at the top-left pixel's centre, u right).
    pub u: f64,
    /// Centre, pixels (v down).
    pub v: f64,
    /// Standard deviation along the major axis (px).
    pub sigma_major: f64,
    /// Standard deviation along the minor axis (px).
    pub sigma_minor: f64,
    /// Angle of the major axis from +u towards +v (radians).
    pub angle: f64,
    /// Total signal (electrons).
    pub electrons: f64,
}

impl SimSpot {
    /// A round spot.
    pub fn round(u: f64, v: f64, sigma: f64, electrons: f64) -> Self {
        SimSpot {
            u,
            v,
            sigma_major: sigma,
            sigma_minor: sigma,
            angle: 0.0,
            electrons,
        }
    }

    fn check(&self) -> Result<(), &'static str> {
        if !(self.u.is_finite() && self.v.is_finite() && self.angle.is_finite()) {
            return Err("centre and angle must be finite");
        }
        let ok = |s: f64| (0.05..=1e3).contains(&s);
        if !(ok(self.sigma_major) && ok(self.sigma_minor)) {
            return Err("sigma_major and sigma_minor must be in [0.05, 1000] px");
        }
        if !(self.electrons.is_finite() && self.electrons >= 0.0) {
            return Err("electrons must be finite and >= 0");
        }
        Ok(())
    }

    /// Peak of the (continuous) intensity, electrons per pixel area:
    /// `electrons / (2 pi sigma_major sigma_minor)`.
    pub fn peak_density(&self) -> f64 {
        self.electrons / (2.0 * core::f64::consts::PI * self.sigma_major * self.sigma_minor)
    }

    /// Covariance `(sxx, sxy, syy)` of the spot (px^2).
    fn covariance(&self) -> (f64, f64, f64) {
        from_axes(self.sigma_major, self.sigma_minor, self.angle)
    }

    /// Half-width (px) beyond which the spot's light is negligible (< 1e-12 of the peak).
    fn reach(&self) -> f64 {
        7.5 * self.sigma_major.max(self.sigma_minor) + 1.0
    }
}

/// The camera of the simulation (and of the bound).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    /// Conversion gain, electrons per DN (> 0).
    pub gain_e_per_dn: f64,
    /// Read noise, electrons RMS (>= 0).
    pub read_noise_e: f64,
    /// Background (screen illumination, dark current), electrons per pixel (>= 0).
    pub background_e: f64,
    /// Offset added to every pixel, DN (>= 0).
    pub black_level_dn: f64,
    /// Largest value the converter outputs, DN: the saturation level (255 for 8 bits, 4095
    /// for 12, 65535 for 16; clamped to the buffer's type).
    pub full_scale_dn: u16,
}

impl SensorModel {
    fn check(&self) -> Result<(), &'static str> {
        if !(self.gain_e_per_dn.is_finite() && self.gain_e_per_dn > 0.0) {
            return Err("gain_e_per_dn must be finite and > 0");
        }
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !(nonneg(self.read_noise_e) && nonneg(self.background_e) && nonneg(self.black_level_dn))
        {
            return Err("read_noise_e, background_e and black_level_dn must be finite and >= 0");
        }
        if self.full_scale_dn == 0 {
            return Err("full_scale_dn must be >= 1");
        }
        Ok(())
    }

    /// Standard deviation of a background pixel in electrons: Poisson, read and quantisation
    /// noise, `sqrt(background_e + read_noise_e^2 + gain^2 / 12)`.
    pub fn background_noise_e(&self) -> f64 {
        sqrt(
            self.background_e
                + self.read_noise_e * self.read_noise_e
                + self.gain_e_per_dn * self.gain_e_per_dn / 12.0,
        )
    }

    /// Expected value of a background pixel, DN.
    pub fn background_dn(&self) -> f64 {
        self.black_level_dn + self.background_e / self.gain_e_per_dn
    }

    /// Peak SNR of a spot: its peak density over the background noise,
    /// `spot.peak_density() / background_noise_e()`. (The detector's `peak_snr` uses the
    /// brightest pixel instead, which is lower by the pixel integration: by 0.85 for a centred
    /// spot of sigma 1 px, 0.98 for 4 px.)
    pub fn peak_snr(&self, spot: &SimSpot) -> f64 {
        spot.peak_density() / self.background_noise_e()
    }

    /// Total signal (electrons) of a spot with the given axes and peak SNR (as in
    /// [`SensorModel::peak_snr`]).
    pub fn electrons_for_peak_snr(&self, sigma_major: f64, sigma_minor: f64, snr: f64) -> f64 {
        snr * self.background_noise_e() * 2.0 * core::f64::consts::PI * sigma_major * sigma_minor
    }
}

/// A request to the caller's noise source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NoiseDraw {
    /// A Poisson variate of this mean (electrons).
    Poisson(f64),
    /// A standard normal variate.
    StandardNormal,
}

/// A noise source without noise: the mean of a Poisson variate, 0 for a normal one.
pub fn noiseless(draw: NoiseDraw) -> f64 {
    match draw {
        NoiseDraw::Poisson(mean) => mean,
        NoiseDraw::StandardNormal => 0.0,
    }
}

/// Pixel types the simulator writes: `u8` (8-bit) and `u16` (up to 16-bit).
pub trait SimPixel: Copy + sealed::Sealed {
    /// Largest value of the type.
    const MAX: u16;
    /// Converts a value `<= MAX`.
    fn from_dn(v: u16) -> Self;
}
mod sealed {
    pub trait Sealed {}
    impl Sealed for u8 {}
    impl Sealed for u16 {}
}
impl SimPixel for u8 {
    const MAX: u16 = u8::MAX as u16;
    fn from_dn(v: u16) -> Self {
        v.min(255) as u8
    }
}
impl SimPixel for u16 {
    const MAX: u16 = u16::MAX;
    fn from_dn(v: u16) -> Self {
        v
    }
}

// 8-point Gauss-Legendre nodes and weights on [-1, 1].
const GL_X: [f64; 4] = [
    0.183_434_642_495_649_8,
    0.525_532_409_916_329,
    0.796_666_477_413_626_7,
    0.960_289_856_497_536_3,
];
const GL_W: [f64; 4] = [
    0.362_683_783_378_362,
    0.313_706_645_877_887_3,
    0.222_381_034_453_374_5,
    0.101_228_536_290_376_3,
];

/// Fraction of the light of a spot with centre `(u, v)` and covariance `(sxx, sxy, syy)` in the
/// pixel centred at `(x, y)`.
fn fraction(u: f64, v: f64, cov: (f64, f64, f64), x: f64, y: f64) -> f64 {
    let (sxx, sxy, syy) = cov;
    let (dx, dy) = (x - u, y - v);
    if abs(sxy) <= 1e-12 * sqrt(sxx * syy) {
        let (sx, sy) = (sqrt(sxx), sqrt(syy));
        return normal_interval((dx - 0.5) / sx, (dx + 0.5) / sx)
            * normal_interval((dy - 0.5) / sy, (dy + 0.5) / sy);
    }
    // s given t: mean u + sxy / syy (t - v), variance sxx - sxy^2 / syy.
    let k = sxy / syy;
    let sc = sqrt((sxx - sxy * k).max(1e-300));
    let sy = sqrt(syy);
    let norm = 1.0 / (sy * sqrt(2.0 * core::f64::consts::PI));
    let mut sum = 0.0;
    for n in 0..8 {
        let (xi, wi) = if n < 4 {
            (-GL_X[n], GL_W[n])
        } else {
            (GL_X[n - 4], GL_W[n - 4])
        };
        let t = dy + 0.5 * xi; // t - v
        let density = norm * libm::exp(-0.5 * t * t / syy);
        let m = k * t;
        sum += 0.5 * wi * density * normal_interval((dx - 0.5 - m) / sc, (dx + 0.5 - m) / sc);
    }
    sum
}

/// Fraction of `spot`'s light that falls in the pixel centred at `(x, y)` (pixel-integrated
/// elliptical Gaussian; see [`render_spots`]).
pub fn pixel_fraction(spot: &SimSpot, x: f64, y: f64) -> f64 {
    fraction(spot.u, spot.v, spot.covariance(), x, y)
}

/// Renders `spots` on a background into `buf` (`height` rows of `width` pixels, row stride
/// `stride` elements; `u8` for 8-bit, `u16` for up to 16-bit data) with the sensor's noise,
/// quantisation and saturation. `noise` supplies the random variates, since the core has no
/// random number generator ([`noiseless`] for none). Pixels beyond each row's `width` are left
/// untouched.
///
/// A spot is a 2D elliptical Gaussian of `electrons` total signal, axes `sigma_major`,
/// `sigma_minor` (px) and orientation `angle` (major axis from +u towards +v), integrated over
/// each pixel: the fraction in the pixel centred at `(x, y)` is
/// `∫∫_{[x-1/2, x+1/2] x [y-1/2, y+1/2]} N(s, t; (u, v), Sigma) ds dt` ([`pixel_fraction`]).
/// For an axis-aligned spot that is the product of two differences of `erf`s (`libm::erf`,
/// `erfc` in the tails); otherwise the integral over `s` is done exactly (the conditional
/// distribution of `s` given `t` is Gaussian, so it is an `erf` difference) and the one over
/// `t` by 8-point Gauss–Legendre quadrature within the pixel (relative error below 1e-6 for
/// sigma >= 0.5 px, checked against brute force in the tests).
///
/// Each pixel's expected charge is `background_e + sum_spots electrons * fraction`; the charge
/// drawn is a Poisson variate of that mean plus `read_noise_e` times a standard normal variate,
/// and the value stored is `round(black_level_dn + charge / gain_e_per_dn)` clamped to
/// `[0, full_scale_dn]` (and to the type's range): values at `full_scale_dn` are saturated.
///
/// Errors: the buffer's dimensions as for [`super::ImageView`] ([`SpotError::EmptyImage`],
/// [`SpotError::StrideTooSmall`], [`SpotError::BufferTooShort`], ...), or
/// [`SpotError::InvalidSimulation`] for a spot or sensor parameter out of range.
pub fn render_spots<T: SimPixel>(
    buf: &mut [T],
    width: usize,
    height: usize,
    stride: usize,
    spots: &[SimSpot],
    sensor: &SensorModel,
    noise: &mut impl FnMut(NoiseDraw) -> f64,
) -> Result<(), SpotError> {
    render_impl(buf, width, height, stride, spots, sensor, None, noise)
}

/// [`render_spots`] with the light of each pixel shaped by the caller: `light(x, y, spot_e)`
/// receives a pixel's column and row (in the buffer's frame) and the expected charge the spots
/// put in it (electrons, pixel-integrated as in [`render_spots`]) and returns the expected
/// charge of the light the pixel receives, to which the sensor's `background_e` is added before
/// the noise is drawn. A speckle pattern multiplies `spot_e` by the pattern's intensity there;
/// an uneven background adds its own charge. `|_, _, e| e` renders what [`render_spots`] does
/// (to the rounding of sums of overlapping spots). A negative or NaN charge counts as 0.
#[allow(clippy::too_many_arguments)]
pub fn render_spots_lit<T: SimPixel>(
    buf: &mut [T],
    width: usize,
    height: usize,
    stride: usize,
    spots: &[SimSpot],
    sensor: &SensorModel,
    light: &mut impl FnMut(usize, usize, f64) -> f64,
    noise: &mut impl FnMut(NoiseDraw) -> f64,
) -> Result<(), SpotError> {
    render_impl(
        buf,
        width,
        height,
        stride,
        spots,
        sensor,
        Some(light),
        noise,
    )
}

#[allow(clippy::too_many_arguments)]
fn render_impl<T: SimPixel>(
    buf: &mut [T],
    width: usize,
    height: usize,
    stride: usize,
    spots: &[SimSpot],
    sensor: &SensorModel,
    mut light: Option<&mut dyn FnMut(usize, usize, f64) -> f64>,
    noise: &mut impl FnMut(NoiseDraw) -> f64,
) -> Result<(), SpotError> {
    let needed = required_elements(width, height, stride)?;
    if buf.len() < needed {
        return Err(SpotError::BufferTooShort {
            len: buf.len(),
            needed,
            unit: "pixels",
        });
    }
    sensor
        .check()
        .map_err(|reason| SpotError::InvalidSimulation { spot: None, reason })?;
    for (i, s) in spots.iter().enumerate() {
        s.check().map_err(|reason| SpotError::InvalidSimulation {
            spot: Some(i),
            reason,
        })?;
    }
    let full = sensor.full_scale_dn.min(T::MAX) as f64;
    for y in 0..height {
        let fy = y as f64;
        for x in 0..width {
            let fx = x as f64;
            let mut mean = sensor.background_e;
            let mut spot_e = 0.0;
            for s in spots {
                let r = s.reach();
                if abs(fx - s.u) <= r && abs(fy - s.v) <= r {
                    let e = s.electrons * fraction(s.u, s.v, s.covariance(), fx, fy);
                    mean += e;
                    spot_e += e;
                }
            }
            if let Some(f) = light.as_mut() {
                let lit = f(x, y, spot_e);
                mean = sensor.background_e + if lit > 0.0 { lit } else { 0.0 };
            }
            let mut charge = noise(NoiseDraw::Poisson(mean));
            if sensor.read_noise_e > 0.0 {
                charge += sensor.read_noise_e * noise(NoiseDraw::StandardNormal);
            }
            let dn = libm::round(sensor.black_level_dn + charge / sensor.gain_e_per_dn);
            // NaN from a faulty noise source becomes 0 (saturating cast).
            buf[y * stride + x] = T::from_dn(dn.clamp(0.0, full) as u16);
        }
    }
    Ok(())
}

/// The fraction of `spot`'s light (covariance `cov`) in the pixel centred at `(x, y)` and its
/// derivatives with respect to the spot's centre, by central differences (step 1e-4 px).
fn fraction_and_slopes(spot: &SimSpot, cov: (f64, f64, f64), x: f64, y: f64) -> (f64, f64, f64) {
    let h = 1e-4;
    let at = |u: f64, v: f64| fraction(u, v, cov, x, y);
    (
        at(spot.u, spot.v),
        (at(spot.u + h, spot.v) - at(spot.u - h, spot.v)) / (2.0 * h),
        (at(spot.u, spot.v + h) - at(spot.u, spot.v - h)) / (2.0 * h),
    )
}

/// Cramér–Rao bound (px^2) of the centroid of `spot` seen by `sensor`: the smallest
/// covariance any unbiased centroid estimator can have, for a Gaussian spot of *known shape*
/// with its centre `(u, v)`, total signal `N` and background `B` (electrons per pixel)
/// unknown.
///
/// With the expected charge of pixel `i` `mu_i = B + N f_i(u, v)` (`f_i` the pixel-integrated
/// fraction of [`pixel_fraction`]) and its variance under Poisson plus read noise plus the
/// converter's quantisation `var_i = mu_i + sigma_read^2 + g^2 / 12` (electrons^2, `g` the
/// gain; the Poisson + Gaussian likelihood approximated by a Gaussian of that variance, which
/// gives exactly the Poisson part's Fisher information `(dmu/dtheta)^2 / mu`), the Fisher
/// information of `theta = (u, v, N, B)` is
///
/// ```text
/// F_jk = sum_i (d mu_i / d theta_j) (d mu_i / d theta_k) / var_i
/// ```
///
/// summed over the pixels within `8 sigma_major + 3` of the spot, and the bound is the
/// top-left 2x2 block of `F^-1`. The derivatives of `f_i` are central differences (step
/// 1e-4 px). In the limits it gives `(sigma^2 + 1/12) / N` (photon-limited) and
/// `8 pi (sigma^2 + 1/12)^2 sigma_bg^2 / N^2` (background-limited) per coordinate for a round
/// spot. Saturation is not modelled: the bound is for unsaturated spots.
///
/// `None` for invalid parameters or a singular information matrix.
pub fn centroid_cramer_rao(spot: &SimSpot, sensor: &SensorModel) -> Option<Matrix2<f64>> {
    spot.check().ok()?;
    sensor.check().ok()?;
    let cov = spot.covariance();
    let var_fixed = sensor.read_noise_e * sensor.read_noise_e
        + sensor.gain_e_per_dn * sensor.gain_e_per_dn / 12.0;
    let reach = libm::ceil(8.0 * spot.sigma_major.max(spot.sigma_minor) + 3.0) as i64;
    let (cu, cv) = (libm::round(spot.u) as i64, libm::round(spot.v) as i64);
    let n = spot.electrons;
    let mut f = [[0.0; 4]; 4];
    for y in (cv - reach)..=(cv + reach) {
        for x in (cu - reach)..=(cu + reach) {
            let (fx, fy) = (x as f64, y as f64);
            let (p, du, dv) = fraction_and_slopes(spot, cov, fx, fy);
            let mu = sensor.background_e + n * p;
            let var = mu + var_fixed;
            if !(var > 0.0) {
                continue;
            }
            let g = [n * du, n * dv, p, 1.0];
            for j in 0..4 {
                for k in 0..4 {
                    f[j][k] += g[j] * g[k] / var;
                }
            }
        }
    }
    let inv = crate::math::invert_spd(&f)?;
    Some(Matrix2::new(inv[0][0], inv[0][1], inv[1][0], inv[1][1]))
}

/// Cramér–Rao bound (px^2) of the centroid of a speckled `spot`: [`centroid_cramer_rao`] with
/// the speckle's noise added to the pixels' covariance.
///
/// The spot's charge in pixel `i`, `m_i = N f_i`, is multiplied by `1 + n_i`, `n` of contrast
/// `c` and correlation `rho(d) = exp(-d^2 / (2 g^2))` between pixels `d` apart; taken as
/// Gaussian noise of that covariance, the pixels' covariance is
/// `Sigma = diag(var_i) + c^2 S`, `S_ij = m_i m_j rho(d_ij)`, and the information of
/// `theta = (u, v, N, B)` carried by the pixels' means is
///
/// ```text
/// F = G^T Sigma^-1 G,   G_ij = d mu_i / d theta_j
/// ```
///
/// over the pixels within `4 sigma_major + 3` of the spot (the speckle's correlation makes
/// `Sigma` dense: the wings beyond carry no information worth its cost). It bounds every
/// estimator that uses the spot's mean profile, a fit of any shape model included. It leaves
/// out what the noise's own shape says (its variance follows the spot's, `m_i^2`), about
/// `2 c^2` of the mean's information for a pixel dominated by speckle and not what a real
/// speckle, whose intensity is not Gaussian, would give an estimator.
///
/// `None` for invalid parameters or a singular information matrix.
#[cfg(feature = "alloc")]
pub fn speckled_centroid_cramer_rao(
    spot: &SimSpot,
    sensor: &SensorModel,
    speckle: super::Speckle,
) -> Option<Matrix2<f64>> {
    use nalgebra::{DMatrix, DVector};
    spot.check().ok()?;
    sensor.check().ok()?;
    if !(speckle.contrast >= 0.0 && speckle.grain_px > 0.0) {
        return None;
    }
    let cov = spot.covariance();
    let var_fixed = sensor.read_noise_e * sensor.read_noise_e
        + sensor.gain_e_per_dn * sensor.gain_e_per_dn / 12.0;
    let reach = libm::ceil(4.0 * spot.sigma_major.max(spot.sigma_minor) + 3.0) as i64;
    let (cu, cv) = (libm::round(spot.u) as i64, libm::round(spot.v) as i64);
    let side = (2 * reach + 1) as usize;
    let n_px = side * side;
    let n = spot.electrons;
    let mut g = DMatrix::<f64>::zeros(n_px, 4);
    let mut m = DVector::<f64>::zeros(n_px);
    let mut sigma = DMatrix::<f64>::zeros(n_px, n_px);
    let mut at = alloc::vec::Vec::with_capacity(n_px);
    for y in (cv - reach)..=(cv + reach) {
        for x in (cu - reach)..=(cu + reach) {
            let k = at.len();
            let (fx, fy) = (x as f64, y as f64);
            let (p, du, dv) = fraction_and_slopes(spot, cov, fx, fy);
            sigma[(k, k)] = sensor.background_e + n * p + var_fixed;
            m[k] = n * p;
            for (j, d) in [n * du, n * dv, p, 1.0].into_iter().enumerate() {
                g[(k, j)] = d;
            }
            at.push((fx, fy));
        }
    }
    let (c2, g2) = (
        speckle.contrast * speckle.contrast,
        speckle.grain_px * speckle.grain_px,
    );
    for i in 0..n_px {
        for j in 0..n_px {
            let (dx, dy) = (at[i].0 - at[j].0, at[i].1 - at[j].1);
            sigma[(i, j)] += c2 * m[i] * m[j] * libm::exp(-0.5 * (dx * dx + dy * dy) / g2);
        }
    }
    let chol = sigma.cholesky()?;
    let info = g.transpose() * chol.solve(&g);
    let inv = info.try_inverse()?;
    Some(Matrix2::new(
        inv[(0, 0)],
        inv[(0, 1)],
        inv[(1, 0)],
        inv[(1, 1)],
    ))
}
