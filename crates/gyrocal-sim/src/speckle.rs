//! The speckle a camera sees of a laser spot on a matte screen, from its optics: the lens'
//! working f-number, the laser's wavelength and the camera's pixels ([`image_speckle`]).
//!
//! - **Fully developed, depolarised.** A matte screen scatters each point with a random phase
//!   and depolarises the light: the image is two independent fully developed patterns (one per
//!   polarisation), of contrast `1 / sqrt 2` before any averaging (Goodman, *Speckle Phenomena
//!   in Optics*, 2007, sec. 3.5 and 4.4).
//! - **The grain.** The pattern's intensity autocorrelation in the image is that of the lens'
//!   pupil: `[2 J1(v) / v]^2` with `v = pi d / (lambda N (1 + M))`, the Airy pattern of a
//!   uniformly lit circular aperture (sec. 4.4). A Gaussian of standard deviation
//!   `0.42 lambda N` matches it (the usual Gaussian fit of the Airy disc); the magnification `M`
//!   of a camera a few metres from its screen is below 0.01 and left out.
//! - **The pixels.** A pixel integrates the intensity over its area (a fill factor of 1: the
//!   microlenses of a modern sensor): for a Gaussian autocorrelation of standard deviation `s`
//!   and square-box pixels of pitch `p`, the contrast falls by `F(p / s)` per axis,
//!   `F = (2 / p^2) int_0^p (p - x) exp(-x^2 / (2 s^2)) dx`, which is 1 for grains much larger
//!   than a pixel and `sqrt(2 pi) s / p` for grains much smaller. Binning `b x b` makes the
//!   pitch `b` times larger, hence the contrast about `b` times smaller.
//! - **The grain in the image.** The renderer draws a pattern sampled at the pixels' centres
//!   with a Gaussian autocorrelation (`speckle_grain_px`). The pixel-averaged pattern's
//!   correlation between neighbours is `G(p) / G(0)` with
//!   `G(d) = int_-p^p (p - |x|) exp(-(d - x)^2 / (2 s^2)) dx`, and the Gaussian with the same
//!   neighbour correlation is taken: a grain much smaller than a pixel still correlates
//!   neighbours a little (their shared edge).

use gyrocal_core::camera::Sensor;

/// The contrast of a depolarised fully developed speckle: two independent patterns.
pub const DEPOLARISED_CONTRAST: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// The speckle of one camera's images, as the renderer draws it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageSpeckle {
    /// Standard deviation over mean of a pixel's value.
    pub contrast: f64,
    /// Standard deviation of the Gaussian autocorrelation between pixels (px).
    pub grain_px: f64,
    /// Standard deviation of the pattern's autocorrelation on the sensor (um), before the
    /// pixels average it.
    pub grain_um: f64,
}

/// The speckle of a matte screen's laser spot in the images of a camera with `sensor` behind a
/// lens of working f-number `f_number`, at `wavelength_nm` (see the module documentation).
pub fn image_speckle(f_number: f64, wavelength_nm: f64, sensor: &Sensor) -> ImageSpeckle {
    let s = 0.42 * wavelength_nm * 1e-3 * f_number; // um
    // Pitches in um; an anisotropic pixel averages each axis by its own pitch.
    let (px, py) = (sensor.dx * 1e3, sensor.dy * 1e3);
    let contrast = DEPOLARISED_CONTRAST * (box_factor(px, s) * box_factor(py, s)).sqrt();
    let pitch = (px * py).sqrt();
    let r1 = neighbour_correlation(pitch, s);
    // exp(-1 / (2 g^2)) = r1, the neighbours one pixel apart.
    let grain_px = if r1 > 0.0 && r1 < 1.0 {
        (-0.5 / r1.ln()).sqrt()
    } else {
        f64::INFINITY
    };
    ImageSpeckle {
        contrast,
        grain_px,
        grain_um: s,
    }
}

/// `F(p / s)`: the factor by which a box of width `p` lowers the variance of a pattern whose
/// autocorrelation is Gaussian of standard deviation `s`, per axis.
fn box_factor(p: f64, s: f64) -> f64 {
    let q = p / s;
    let erf = libm::erf(q / std::f64::consts::SQRT_2);
    (2.0 / (q * q)) * (q * (std::f64::consts::PI / 2.0).sqrt() * erf - (1.0 - (-0.5 * q * q).exp()))
}

/// The correlation of two neighbouring box averages (width and distance `p`) of a pattern whose
/// autocorrelation is Gaussian of standard deviation `s`: `G(p) / G(0)`, by Simpson's rule.
fn neighbour_correlation(p: f64, s: f64) -> f64 {
    let g = |d: f64| {
        const N: usize = 400;
        let h = 2.0 * p / N as f64;
        let f = |x: f64| (p - x.abs()) * (-(d - x) * (d - x) / (2.0 * s * s)).exp();
        let mut sum = f(-p) + f(p);
        for i in 1..N {
            sum += f(-p + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        sum * h / 3.0
    };
    g(p) / g(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor(pitch_mm: f64) -> Sensor {
        Sensor {
            ncx: 1280.0,
            nfx: 1280.0,
            dx: pitch_mm,
            dy: pitch_mm,
            width: 1280,
            height: 1024,
        }
    }

    /// The box factor against its limits and a direct quadrature.
    #[test]
    fn the_pixels_average_the_pattern_as_the_integral_says() {
        // Grains much larger than a pixel: no averaging.
        assert!((box_factor(1.0, 1e3) - 1.0).abs() < 1e-6);
        // Much smaller: sqrt(2 pi) s / p.
        let f = box_factor(100.0, 1.0);
        let limit = (2.0 * std::f64::consts::PI).sqrt() / 100.0;
        assert!((f / limit - 1.0).abs() < 0.01, "{f} against {limit}");
        // In between, the integral by the trapezoidal rule.
        let (p, s) = (12.0, 2.18);
        let n = 100_000;
        let direct: f64 = (0..n)
            .map(|i| {
                let x = (i as f64 + 0.5) * p / n as f64;
                (p - x) * (-x * x / (2.0 * s * s)).exp() * p / n as f64
            })
            .sum::<f64>()
            * 2.0
            / (p * p);
        assert!((box_factor(p, s) - direct).abs() < 1e-6);
    }

    /// The paper's 12 um pixels at f/8 and 650 nm, unbinned and binned: the contrasts a lab
    /// sees (0.2 to 0.6 is the range quoted for matte screens), falling with the binning.
    #[test]
    fn the_papers_cameras_at_f8_see_a_contrast_that_falls_with_binning() {
        let one = image_speckle(8.0, 650.0, &sensor(0.012));
        let two = image_speckle(8.0, 650.0, &sensor(0.024));
        let four = image_speckle(8.0, 650.0, &sensor(0.048));
        assert!((one.grain_um - 2.184).abs() < 1e-3);
        assert!(one.contrast > 0.25 && one.contrast < 0.30, "{one:?}");
        // Roughly inversely with the pitch once the grain is well below a pixel.
        assert!((one.contrast / two.contrast - 1.85).abs() < 0.1, "{two:?}");
        assert!((two.contrast / four.contrast - 1.9).abs() < 0.1, "{four:?}");
        // A grain below a pixel leaves neighbours weakly correlated: well under a pixel.
        assert!(one.grain_px > 0.3 && one.grain_px < 0.7, "{one:?}");
        assert!(four.grain_px < one.grain_px);
        // A slower lens makes larger grains, fewer per pixel: more contrast.
        let f16 = image_speckle(16.0, 650.0, &sensor(0.012));
        assert!(f16.contrast > 1.6 * one.contrast && f16.contrast < DEPOLARISED_CONTRAST);
        assert!(f16.grain_px > one.grain_px);
    }
}
