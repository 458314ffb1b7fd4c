//! The gyro in the model: its error model ([`GyroOptions`], with the presets of each
//! [`GyroGrade`]), its noise ([`GyroNoise`]: white rate noise, a Gauss-Markov bias and a random
//! walk) with the Allan deviations of that noise and the units its levels are quoted in, and
//! its samples along a motion ([`gyro_samples`]), which a simulation writes and its truth
//! recomputes.

use crate::motion::{Motion, MotionState, arr};
use crate::options::SimError;
use crate::render::frame_seed;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// `header.frame_id` of the simulated gyro's messages.
pub const GYRO_FRAME_ID: &str = "gyro";

/// Standard gravity (m/s^2), the default of [`GyroOptions::gravity`].
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// rad/s in one deg/h.
pub const RAD_S_PER_DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
/// rad/sqrt(s) in one deg/sqrt(h) (angle random walk).
pub const RAD_SQRT_S_PER_DEG_SQRT_H: f64 = std::f64::consts::PI / 180.0 / 60.0;
/// rad/s/sqrt(s) in one deg/h/sqrt(h) (rate random walk).
pub const RAD_S_SQRT_S_PER_DEG_H_SQRT_H: f64 = RAD_S_PER_DEG_H / 60.0;

/// The largest Allan deviation of a first-order Gauss-Markov process, as a fraction of its
/// steady-state standard deviation: `max_x sqrt(f(x))` with `f` of
/// [`gauss_markov_allan_deviation`].
pub const GM_ALLAN_PEAK: f64 = 0.617_364_283_144_441_4;
/// Where that peak is: `tau / tau_c`.
pub const GM_ALLAN_PEAK_TAU: f64 = 1.892_617_851;

/// Allan deviation at averaging time `tau` of a first-order Gauss-Markov process of
/// steady-state standard deviation `sigma` and correlation time `tau_c` (IEEE Std 952-1997,
/// annex C): `sigma^2 (2 / x) [1 - (3 - 4 e^-x + e^-2x) / (2 x)]`, `x = tau / tau_c`, square
/// root taken. It rises as `sigma sqrt(2 tau / (3 tau_c))` (a random walk) for `tau << tau_c`,
/// peaks at [`GM_ALLAN_PEAK`] `sigma` at `tau = GM_ALLAN_PEAK_TAU tau_c`, and falls as
/// `sigma sqrt(2 tau_c / tau)` (white noise) for `tau >> tau_c`.
pub fn gauss_markov_allan_deviation(sigma: f64, tau_c: f64, tau: f64) -> f64 {
    let x = tau / tau_c;
    // 1 - (3 - 4 e^-x + e^-2x) / (2x), its series below 1e-2 (the closed form cancels there).
    let bracket = if x < 1e-2 {
        x * x * (1.0 / 3.0 - x * (0.25 - x * (7.0 / 60.0 - x / 24.0)))
    } else {
        1.0 - (-4.0 * (-x).exp_m1() + (-2.0 * x).exp_m1()) / (2.0 * x)
    };
    sigma * (2.0 / x * bracket).max(0.0).sqrt()
}

/// Allan deviation of white rate noise (angle random walk `n`, rad/sqrt(s)): `n / sqrt(tau)`.
pub fn arw_allan_deviation(n: f64, tau: f64) -> f64 {
    n / tau.sqrt()
}

/// Allan deviation of a random-walk bias (rate random walk `k`, rad/s/sqrt(s)):
/// `k sqrt(tau / 3)`.
pub fn rrw_allan_deviation(k: f64, tau: f64) -> f64 {
    k * (tau / 3.0).sqrt()
}

/// Grade of a gyro preset ([`GyroOptions::preset`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GyroGrade {
    /// A consumer MEMS gyro (phones, hobby IMUs).
    Consumer,
    /// A tactical-grade gyro (good MEMS or small fibre-optic).
    Tactical,
    /// A navigation-grade gyro (ring laser, large fibre-optic).
    Navigation,
}

/// The typical error magnitudes of a [`GyroGrade`]: the scale of the fixed preset's errors and
/// the standard deviation of the drawn ones, and the noise levels and converter of both.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroMagnitudes {
    /// Scale-factor error (diagonal of `K - I`, dimensionless).
    pub scale: f64,
    /// Misalignment and cross-coupling (off-diagonal of `K`, rad).
    pub misalignment_rad: f64,
    /// Bias (rad/s).
    pub bias_rad_s: f64,
    /// g-sensitivity (rad/s per m/s^2).
    pub g_sensitivity: f64,
    /// Scale-factor asymmetry, `(SF+ - SF-) / SF` (dimensionless): axis `i`'s asymmetry
    /// coefficient is `0.5 asymmetry K_ii`.
    pub asymmetry: f64,
    /// Quadratic scale-factor nonlinearity, the relative scale-factor error per rad/s of rate
    /// (per rad/s): `N2_i = nonlinearity_quadratic K_ii`.
    pub nonlinearity_quadratic: f64,
    /// Cubic scale-factor nonlinearity, the relative scale-factor error per (rad/s)^2 of rate
    /// (per (rad/s)^2): `N3_i = nonlinearity_cubic K_ii`.
    pub nonlinearity_cubic: f64,
    /// g-squared (anisoelastic) sensitivity (rad/s per (m/s^2)^2).
    pub g_squared: f64,
    /// Angle random walk (rad/sqrt(s)).
    pub arw_rad_sqrt_s: f64,
    /// Bias instability: the Allan floor (rad/s).
    pub bias_instability_rad_s: f64,
    /// Correlation time of the bias instability's Gauss-Markov process (s).
    pub bias_correlation_s: f64,
    /// Rate random walk (rad/s/sqrt(s)).
    pub rrw_rad_s_sqrt_s: f64,
    /// Quantisation step (raw units).
    pub lsb: f64,
    /// Measurement range, +- (raw units).
    pub range: f64,
}

impl GyroGrade {
    /// The grade's typical magnitudes (`docs/simulator.md`, "Gyro").
    pub fn magnitudes(self) -> GyroMagnitudes {
        let deg_s = std::f64::consts::PI / 180.0;
        let per_g = RAD_S_PER_DEG_H / STANDARD_GRAVITY;
        let per_g2 = per_g / STANDARD_GRAVITY;
        // The nonlinearities are quoted per deg/s and per (deg/s)^2.
        let (ppm_deg_s, ppm_deg_s2) = (1e-6 / deg_s, 1e-6 / (deg_s * deg_s));
        match self {
            GyroGrade::Consumer => GyroMagnitudes {
                scale: 1e-2,
                misalignment_rad: 1e-2,
                bias_rad_s: 1e-2,
                g_sensitivity: 1e-4,
                asymmetry: 1000e-6,
                // 0.1 % of the 500 deg/s full scale from each.
                nonlinearity_quadratic: 2.0 * ppm_deg_s,
                nonlinearity_cubic: 0.004 * ppm_deg_s2,
                // 0.01 deg/s/g^2.
                g_squared: 36.0 * per_g2,
                arw_rad_sqrt_s: 0.3 * RAD_SQRT_S_PER_DEG_SQRT_H,
                bias_instability_rad_s: 10.0 * RAD_S_PER_DEG_H,
                bias_correlation_s: 100.0,
                rrw_rad_s_sqrt_s: 30.0 * RAD_S_SQRT_S_PER_DEG_H_SQRT_H,
                // 16 bits over +-500 deg/s.
                lsb: 500.0 * deg_s / 32768.0,
                range: 500.0 * deg_s,
            },
            GyroGrade::Tactical => GyroMagnitudes {
                scale: 300e-6,
                misalignment_rad: 1e-3,
                bias_rad_s: RAD_S_PER_DEG_H,
                g_sensitivity: per_g,
                asymmetry: 50e-6,
                // 300 ppm of the 1000 deg/s full scale from each.
                nonlinearity_quadratic: 0.3 * ppm_deg_s,
                nonlinearity_cubic: 3e-4 * ppm_deg_s2,
                g_squared: 0.1 * per_g2,
                arw_rad_sqrt_s: 0.05 * RAD_SQRT_S_PER_DEG_SQRT_H,
                bias_instability_rad_s: 0.5 * RAD_S_PER_DEG_H,
                bias_correlation_s: 300.0,
                rrw_rad_s_sqrt_s: 0.3 * RAD_S_SQRT_S_PER_DEG_H_SQRT_H,
                lsb: 1e-6,
                range: 1000.0 * deg_s,
            },
            GyroGrade::Navigation => GyroMagnitudes {
                scale: 10e-6,
                misalignment_rad: 20e-6,
                bias_rad_s: 0.01 * RAD_S_PER_DEG_H,
                g_sensitivity: 0.01 * per_g,
                asymmetry: 5e-6,
                // 10 ppm of the 500 deg/s full scale from each.
                nonlinearity_quadratic: 0.02 * ppm_deg_s,
                nonlinearity_cubic: 4e-5 * ppm_deg_s2,
                g_squared: 0.001 * per_g2,
                arw_rad_sqrt_s: 0.002 * RAD_SQRT_S_PER_DEG_SQRT_H,
                bias_instability_rad_s: 0.003 * RAD_S_PER_DEG_H,
                bias_correlation_s: 1000.0,
                rrw_rad_s_sqrt_s: 0.001 * RAD_S_SQRT_S_PER_DEG_H_SQRT_H,
                lsb: 1e-8,
                range: 500.0 * deg_s,
            },
        }
    }

    /// The grade's lowercase name, as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            GyroGrade::Consumer => "consumer",
            GyroGrade::Tactical => "tactical",
            GyroGrade::Navigation => "navigation",
        }
    }
}

/// The gyro in the model and its error model (`docs/simulator.md`, "Gyro"):
///
/// `gyro(t) = K w(t + dt) + A |w| + N2 w^2 + N3 w^3 + b + G f(t + dt) + D p(f) + n(t)`
///
/// with `t` the gyro's own timestamp, `t + dt` the same instant on the camera clock
/// (`dt` = [`GyroOptions::clock_offset_s`]), `w` the body rate ([`MotionState::rate_body`]),
/// the asymmetry and nonlinearity terms per axis (output `i` from body rate `i`),
/// `f = B [0, 0, gravity]` the specific force of gravity in body axes, `p(f)` its six
/// products `[fx^2, fy^2, fz^2, fx fy, fx fz, fy fz]`, and `n` the noise:
/// white rate noise (angle random walk), a first-order Gauss-Markov bias (bias instability), a
/// random-walk bias (rate random walk); then quantisation to `lsb` and saturation at
/// `+-range`. Matrices are row-major: `k[i][j]` is `K_ij`, output axis `i`, body axis `j`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GyroOptions {
    /// Sample rate (Hz), on the gyro's clock.
    pub rate_hz: f64,
    /// `dt` (s): add it to a gyro timestamp to put it on the camera clock.
    pub clock_offset_s: f64,
    /// Gyro-clock time of the first sample after `start_time_ns` (s; negative: before).
    pub start_delay_s: f64,
    /// `K`: scale factors on the diagonal, misalignment and cross-coupling off it.
    pub k: [[f64; 3]; 3],
    /// `b`, the constant bias (raw units).
    pub bias: [f64; 3],
    /// `G`, the g-sensitivity (raw units per m/s^2).
    pub g_sensitivity: [[f64; 3]; 3],
    /// `A`, the scale factors' asymmetry (raw units per rad/s): output `i` gains `A_i |w_i|`,
    /// its slope `K_ii + A_i` for positive rates and `K_ii - A_i` for negative ones.
    pub asymmetry: [f64; 3],
    /// `N2`, the quadratic scale-factor nonlinearity (raw units per (rad/s)^2): output `i`
    /// gains `N2_i w_i^2`.
    pub nonlinearity_quadratic: [f64; 3],
    /// `N3`, the cubic scale-factor nonlinearity (raw units per (rad/s)^3): output `i` gains
    /// `N3_i w_i^3`.
    pub nonlinearity_cubic: [f64; 3],
    /// `D`, the g-squared (anisoelastic) sensitivity (raw units per (m/s^2)^2), the physical
    /// matrix over all six products `[fx^2, fy^2, fz^2, fx fy, fx fz, fy fz]` (row: output
    /// axis). In a 1-g field its `fz^2` column is not separable from the bias and the squares'
    /// columns: `gyrocal_core`'s model folds it (`spot_level::gyro_truth`).
    pub g_squared: [[f64; 6]; 3],
    /// Angle random walk `N` (rad/sqrt(s)): white rate noise of PSD `N^2`.
    pub arw_rad_sqrt_s: f64,
    /// Bias instability `B` (rad/s): the peak of the Gauss-Markov bias's Allan deviation.
    pub bias_instability_rad_s: f64,
    /// Correlation time `tau_c` of the Gauss-Markov bias (s).
    pub bias_correlation_s: f64,
    /// Rate random walk `K_rrw` (rad/s/sqrt(s)).
    pub rrw_rad_s_sqrt_s: f64,
    /// Quantisation step (raw units; 0: none).
    pub lsb: f64,
    /// Saturation: outputs are clamped to `+-range` (raw units).
    pub range: f64,
    /// Gravity `g` (m/s^2).
    pub gravity: f64,
}

impl Default for GyroOptions {
    /// An ideal gyro (`K = I`, no bias, g-sensitivity, asymmetry, nonlinearity, g-squared
    /// sensitivity or noise, no quantisation) at 400 Hz,
    /// `dt = 0.0123 s`, range +-2000 deg/s.
    fn default() -> Self {
        GyroOptions {
            rate_hz: 400.0,
            // Not a multiple of either sample period: a calibration must interpolate.
            clock_offset_s: 0.0123,
            start_delay_s: 0.0,
            k: IDENTITY3,
            bias: [0.0; 3],
            g_sensitivity: [[0.0; 3]; 3],
            asymmetry: [0.0; 3],
            nonlinearity_quadratic: [0.0; 3],
            nonlinearity_cubic: [0.0; 3],
            g_squared: [[0.0; 6]; 3],
            arw_rad_sqrt_s: 0.0,
            bias_instability_rad_s: 0.0,
            bias_correlation_s: 100.0,
            rrw_rad_s_sqrt_s: 0.0,
            lsb: 0.0,
            range: 2000f64.to_radians(),
            gravity: STANDARD_GRAVITY,
        }
    }
}

const IDENTITY3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
/// The fixed presets' errors in units of the grade's magnitudes.
const SCALE_PATTERN: [f64; 3] = [0.8, -0.5, 1.0];
const MISALIGNMENT_PATTERN: [[f64; 3]; 3] = [[0.0, 0.7, -0.4], [-0.9, 0.0, 0.6], [0.3, -1.0, 0.0]];
const BIAS_PATTERN: [f64; 3] = [0.6, -1.0, 0.8];
const G_PATTERN: [[f64; 3]; 3] = [[1.0, -0.3, 0.5], [0.4, -0.8, 0.2], [-0.6, 0.1, 0.9]];
const ASYMMETRY_PATTERN: [f64; 3] = [-0.7, 1.0, 0.4];
const NONLINEARITY_QUADRATIC_PATTERN: [f64; 3] = [1.0, 0.5, -0.8];
const NONLINEARITY_CUBIC_PATTERN: [f64; 3] = [-0.6, -1.0, 0.9];
const G_SQUARED_PATTERN: [[f64; 6]; 3] = [
    [0.8, -0.4, 1.0, 0.3, -0.6, 0.2],
    [-0.5, 0.9, -0.7, 0.4, 0.1, -1.0],
    [0.3, -0.2, 0.6, -0.9, 1.0, 0.5],
];
/// Stream tags of [`stream_seed`].
const GYRO_NOISE_STREAM: u64 = 0x6779_726F_6E6F_6973;
const GYRO_ERRORS_STREAM: u64 = 0x6779_726F_6572_7273;

/// A generator seed for one purpose (`stream`) derived from the simulation's seed, apart from
/// the motion's (`seed` itself) and every image's ([`frame_seed`] of a real frame).
fn stream_seed(seed: u64, stream: u64) -> u64 {
    frame_seed(seed ^ stream, u64::MAX, 0)
}

/// Seed of the gyro noise stream of a simulation with seed `seed`.
pub fn gyro_noise_seed(seed: u64) -> u64 {
    stream_seed(seed, GYRO_NOISE_STREAM)
}

fn mat3(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

/// A per-axis rate term, `K_ii size(i)` for axis `i`: its magnitudes are fractions of the
/// axis's scale factor.
fn per_axis(k: &[[f64; 3]; 3], mut size: impl FnMut(usize) -> f64) -> [f64; 3] {
    [0, 1, 2].map(|i| k[i][i] * size(i))
}

/// `[fx^2, fy^2, fz^2, fx fy, fx fz, fy fz]`, the products of the specific force that the
/// g-squared matrix [`GyroOptions::g_squared`] multiplies.
fn g_squared_products(f: &Vector3<f64>) -> SVector<f64, 6> {
    SVector::<f64, 6>::from([
        f.x * f.x,
        f.y * f.y,
        f.z * f.z,
        f.x * f.y,
        f.x * f.z,
        f.y * f.z,
    ])
}

impl GyroOptions {
    /// The grade's typical gyro with fixed errors: `K = I + diag(s [0.8, -0.5, 1.0]) + m M`,
    /// `M = [[0, 0.7, -0.4], [-0.9, 0, 0.6], [0.3, -1, 0]]`, `b = b0 [0.6, -1, 0.8]`,
    /// `G = g0 [[1, -0.3, 0.5], [0.4, -0.8, 0.2], [-0.6, 0.1, 0.9]]`,
    /// `A_i = 0.5 a K_ii [-0.7, 1, 0.4]_i`, `N2_i = n2 K_ii [1, 0.5, -0.8]_i`,
    /// `N3_i = n3 K_ii [-0.6, -1, 0.9]_i`, `D = d [[0.8, -0.4, 1, 0.3, -0.6, 0.2],
    /// [-0.5, 0.9, -0.7, 0.4, 0.1, -1], [0.3, -0.2, 0.6, -0.9, 1, 0.5]]` with the grade's
    /// magnitudes `s`, `m`, `b0`, `g0`, `a`, `n2`, `n3`, `d` ([`GyroGrade::magnitudes`]), its
    /// noise, quantisation and range, at 400 Hz with the default clock offset.
    pub fn preset(grade: GyroGrade) -> GyroOptions {
        let m = grade.magnitudes();
        let mut k = IDENTITY3;
        for i in 0..3 {
            for j in 0..3 {
                k[i][j] += if i == j {
                    m.scale * SCALE_PATTERN[i]
                } else {
                    m.misalignment_rad * MISALIGNMENT_PATTERN[i][j]
                };
            }
        }
        GyroOptions {
            k,
            bias: BIAS_PATTERN.map(|v| v * m.bias_rad_s),
            g_sensitivity: G_PATTERN.map(|row| row.map(|v| v * m.g_sensitivity)),
            asymmetry: per_axis(&k, |i| 0.5 * m.asymmetry * ASYMMETRY_PATTERN[i]),
            nonlinearity_quadratic: per_axis(&k, |i| {
                m.nonlinearity_quadratic * NONLINEARITY_QUADRATIC_PATTERN[i]
            }),
            nonlinearity_cubic: per_axis(&k, |i| {
                m.nonlinearity_cubic * NONLINEARITY_CUBIC_PATTERN[i]
            }),
            g_squared: G_SQUARED_PATTERN.map(|row| row.map(|v| v * m.g_squared)),
            arw_rad_sqrt_s: m.arw_rad_sqrt_s,
            bias_instability_rad_s: m.bias_instability_rad_s,
            bias_correlation_s: m.bias_correlation_s,
            rrw_rad_s_sqrt_s: m.rrw_rad_s_sqrt_s,
            lsb: m.lsb,
            range: m.range,
            ..GyroOptions::default()
        }
    }

    /// The grade's typical gyro with errors drawn for `seed`: every scale error, misalignment,
    /// bias, g-sensitivity, asymmetry, nonlinearity and g-squared element is its magnitude
    /// times a standard normal variate (the per-axis terms in units of `K_ii` as in
    /// [`GyroOptions::preset`]), from a stream of its own (neither the motion's nor any
    /// noise's). Noise, quantisation and range as [`GyroOptions::preset`].
    pub fn preset_drawn(grade: GyroGrade, seed: u64) -> GyroOptions {
        let m = grade.magnitudes();
        let mut rng = StdRng::seed_from_u64(stream_seed(seed, GYRO_ERRORS_STREAM));
        let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
        let mut k = IDENTITY3;
        for i in 0..3 {
            for j in 0..3 {
                let size = if i == j { m.scale } else { m.misalignment_rad };
                k[i][j] += size * normal();
            }
        }
        let bias = [(); 3].map(|_| m.bias_rad_s * normal());
        let g_sensitivity = [(); 3].map(|_| [(); 3].map(|_| m.g_sensitivity * normal()));
        // After the terms above, so that a seed's K, b and G are what they were before these
        // terms existed.
        let asymmetry = per_axis(&k, |_| 0.5 * m.asymmetry * normal());
        let nonlinearity_quadratic = per_axis(&k, |_| m.nonlinearity_quadratic * normal());
        let nonlinearity_cubic = per_axis(&k, |_| m.nonlinearity_cubic * normal());
        let g_squared = [(); 3].map(|_| [(); 6].map(|_| m.g_squared * normal()));
        GyroOptions {
            k,
            bias,
            g_sensitivity,
            asymmetry,
            nonlinearity_quadratic,
            nonlinearity_cubic,
            g_squared,
            ..GyroOptions::preset(grade)
        }
    }

    /// The same gyro without noise (ARW, bias instability and rate random walk zero); the
    /// fixed errors, quantisation and saturation stay.
    pub fn without_noise(&self) -> GyroOptions {
        GyroOptions {
            arw_rad_sqrt_s: 0.0,
            bias_instability_rad_s: 0.0,
            rrw_rad_s_sqrt_s: 0.0,
            ..*self
        }
    }

    /// The same gyro without the rate model's further terms (asymmetry, nonlinearity,
    /// g-squared zero): the gyro the static model describes exactly, for the studies of that
    /// model's own estimator (`docs/gyro-monte-carlo.md`, the reference's budget); what the
    /// further terms do to a static fit is `docs/rate-model-monte-carlo.md`'s.
    pub fn without_rate_terms(&self) -> GyroOptions {
        GyroOptions {
            asymmetry: [0.0; 3],
            nonlinearity_quadratic: [0.0; 3],
            nonlinearity_cubic: [0.0; 3],
            g_squared: [[0.0; 6]; 3],
            ..*self
        }
    }

    /// Checks every option; errors name it (`gyro.<field>`).
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, problem: String| {
            Err(SimError::Options {
                field: format!("gyro.{field}"),
                problem,
            })
        };
        for (f, v) in [
            ("rate_hz", self.rate_hz),
            ("bias_correlation_s", self.bias_correlation_s),
            ("range", self.range),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, format!("{v} must be finite and positive"));
            }
        }
        for (f, v) in [
            ("arw_rad_sqrt_s", self.arw_rad_sqrt_s),
            ("bias_instability_rad_s", self.bias_instability_rad_s),
            ("rrw_rad_s_sqrt_s", self.rrw_rad_s_sqrt_s),
            ("lsb", self.lsb),
            ("gravity", self.gravity),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, format!("{v} must be finite and >= 0"));
            }
        }
        for (f, v) in [
            ("clock_offset_s", self.clock_offset_s),
            ("start_delay_s", self.start_delay_s),
        ] {
            if !v.is_finite() {
                return bad(f, format!("{v} is not finite"));
            }
        }
        if self.rate_hz > 1e6 {
            return bad("rate_hz", format!("{} exceeds 1 MHz", self.rate_hz));
        }
        if self.lsb >= self.range {
            return bad(
                "lsb",
                format!("{} is not below range {}", self.lsb, self.range),
            );
        }
        for (f, m) in [("k", &self.k), ("g_sensitivity", &self.g_sensitivity)] {
            for (i, row) in m.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    if !v.is_finite() {
                        return bad(f, format!("element [{i}][{j}] = {v} is not finite"));
                    }
                }
            }
        }
        for (i, row) in self.g_squared.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                if !v.is_finite() {
                    return bad(
                        "g_squared",
                        format!("element [{i}][{j}] = {v} is not finite"),
                    );
                }
            }
        }
        for (f, a) in [
            ("bias", &self.bias),
            ("asymmetry", &self.asymmetry),
            ("nonlinearity_quadratic", &self.nonlinearity_quadratic),
            ("nonlinearity_cubic", &self.nonlinearity_cubic),
        ] {
            for (i, v) in a.iter().enumerate() {
                if !v.is_finite() {
                    return bad(f, format!("element [{i}] = {v} is not finite"));
                }
            }
        }
        let det = mat3(&self.k).determinant();
        if !(det.abs() >= 1e-6) {
            return bad("k", format!("singular (determinant {det})"));
        }
        Ok(())
    }

    /// `K` as a matrix.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        mat3(&self.k)
    }

    /// `G` as a matrix.
    pub fn g_matrix(&self) -> Matrix3<f64> {
        mat3(&self.g_sensitivity)
    }

    /// `D`, the physical g-squared matrix, as a matrix (3 x 6).
    pub fn g_squared_matrix(&self) -> SMatrix<f64, 3, 6> {
        SMatrix::<f64, 3, 6>::from_fn(|i, p| self.g_squared[i][p])
    }

    /// The sample interval `h = 1 / rate_hz` (s).
    pub fn sample_interval_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Standard deviation of the white rate noise per sample, `N / sqrt(h)` (rad/s).
    pub fn white_sigma(&self) -> f64 {
        self.arw_rad_sqrt_s * self.rate_hz.sqrt()
    }

    /// Steady-state standard deviation of the Gauss-Markov bias, `B / GM_ALLAN_PEAK` (rad/s),
    /// so that the peak of its Allan deviation is the bias instability `B`.
    pub fn gauss_markov_sigma(&self) -> f64 {
        self.bias_instability_rad_s / GM_ALLAN_PEAK
    }

    /// The model's Allan deviation per axis at `tau` (s): ARW, bias instability and rate random
    /// walk combined, `sqrt(sum of squares)` (quantisation left out).
    pub fn allan_deviation(&self, tau: f64) -> f64 {
        let w = arw_allan_deviation(self.arw_rad_sqrt_s, tau);
        let g =
            gauss_markov_allan_deviation(self.gauss_markov_sigma(), self.bias_correlation_s, tau);
        let r = rrw_allan_deviation(self.rrw_rad_s_sqrt_s, tau);
        (w * w + g * g + r * r).sqrt()
    }

    /// Gyro-clock stamp of sample `k` (ns): `start_time_ns + round((start_delay_s + k / rate_hz) 1e9)`.
    pub fn stamp_ns(&self, start_time_ns: u64, k: u64) -> u64 {
        let offset = ((self.start_delay_s + k as f64 / self.rate_hz) * 1e9).round();
        (i128::from(start_time_ns) + offset as i128).max(0) as u64
    }

    /// The motion time of a sample stamped `stamp_ns` (gyro clock): the same instant on the
    /// camera clock, in seconds from the first frame, `(stamp_ns - start_time_ns) / 1e9 + dt`.
    pub fn motion_time_s(&self, start_time_ns: u64, stamp_ns: u64) -> f64 {
        (i128::from(stamp_ns) - i128::from(start_time_ns)) as f64 * 1e-9 + self.clock_offset_s
    }

    /// The specific force of gravity in body axes, `f = B [0, 0, g]` (m/s^2).
    pub fn specific_force(&self, state: &MotionState) -> Vector3<f64> {
        state.matrix * Vector3::new(0.0, 0.0, self.gravity)
    }

    /// The noise-free output in `state`: `K w + A |w| + N2 w^2 + N3 w^3 + b + G f + D p(f)`
    /// (raw units; the asymmetry and nonlinearity per axis).
    pub fn ideal_output(&self, state: &MotionState) -> Vector3<f64> {
        let w = &state.rate_body;
        let f = self.specific_force(state);
        let rate_terms = Vector3::from_fn(|i, _| {
            self.asymmetry[i] * w[i].abs()
                + w[i] * w[i] * (self.nonlinearity_quadratic[i] + self.nonlinearity_cubic[i] * w[i])
        });
        self.k_matrix() * w
            + rate_terms
            + Vector3::from(self.bias)
            + self.g_matrix() * f
            + self.g_squared_matrix() * g_squared_products(&f)
    }

    /// Quantises one output (`round(x / lsb) lsb`, unless `lsb` is 0) and clamps it to
    /// `+-range`; the flag marks a value at the limit (saturated).
    pub fn quantise(&self, x: f64) -> (f64, bool) {
        let q = if self.lsb > 0.0 {
            (x / self.lsb).round() * self.lsb
        } else {
            x
        };
        if q >= self.range {
            (self.range, true)
        } else if q <= -self.range {
            (-self.range, true)
        } else {
            (q, false)
        }
    }

    /// How many samples have stamps in `[stamp_ns(start_time_ns, 0), end_ns)`.
    pub fn sample_count(&self, start_time_ns: u64, end_ns: u64) -> u64 {
        let span =
            (i128::from(end_ns) - i128::from(start_time_ns)) as f64 * 1e-9 - self.start_delay_s;
        let estimate = (span * self.rate_hz).ceil().max(0.0) as u64;
        let mut n = estimate.saturating_sub(2);
        while self.stamp_ns(start_time_ns, n) < end_ns {
            n += 1;
        }
        while n > 0 && self.stamp_ns(start_time_ns, n - 1) >= end_ns {
            n -= 1;
        }
        n
    }
}

/// The gyro's noise `n(t)` (raw units), sample after sample, per axis: white rate noise of
/// per-sample standard deviation `N / sqrt(h)`, plus a first-order Gauss-Markov bias
/// (`g_{k+1} = phi g_k + sigma sqrt(1 - phi^2) w`, `phi = exp(-h / tau_c)`, started from its
/// steady state `N(0, sigma^2)`, `sigma` = [`GyroOptions::gauss_markov_sigma`]), plus a random
/// walk (`r_0 = 0`, `r_{k+1} = r_k + K_rrw sqrt(h) w`). Every sample draws nine standard
/// normal variates (white, Gauss-Markov and walk per axis, in that order), whatever the levels,
/// so a level set to 0 leaves the others' draws unchanged. An infinite iterator.
#[derive(Debug, Clone)]
pub struct GyroNoise {
    rng: StdRng,
    white: f64,
    phi: f64,
    gm_drive: f64,
    gm: [f64; 3],
    walk_step: f64,
    walk: [f64; 3],
}

impl GyroNoise {
    /// The noise of `gyro` from the generator seeded with `seed` (a simulation uses
    /// [`gyro_noise_seed`] of its seed).
    pub fn new(gyro: &GyroOptions, seed: u64) -> GyroNoise {
        let mut rng = StdRng::seed_from_u64(seed);
        let h = gyro.sample_interval_s();
        let sigma = gyro.gauss_markov_sigma();
        let gm = [(); 3].map(|_| {
            let z: f64 = StandardNormal.sample(&mut rng);
            sigma * z
        });
        GyroNoise {
            rng,
            white: gyro.white_sigma(),
            phi: (-h / gyro.bias_correlation_s).exp(),
            gm_drive: sigma * (-(-2.0 * h / gyro.bias_correlation_s).exp_m1()).sqrt(),
            gm,
            walk_step: gyro.rrw_rad_s_sqrt_s * h.sqrt(),
            walk: [0.0; 3],
        }
    }
}

impl GyroNoise {
    /// The slowly varying part of the next sample's noise: the Gauss-Markov bias plus the
    /// random-walk bias (raw units). Over a recording its mean adds to the constant bias: it
    /// is the bias an estimate of a constant bias recovers.
    pub fn drift(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| self.gm[i] + self.walk[i])
    }
}

impl Iterator for GyroNoise {
    type Item = [f64; 3];

    fn next(&mut self) -> Option<[f64; 3]> {
        let mut n = [0.0; 3];
        for i in 0..3 {
            let w: f64 = StandardNormal.sample(&mut self.rng);
            let g: f64 = StandardNormal.sample(&mut self.rng);
            let r: f64 = StandardNormal.sample(&mut self.rng);
            n[i] = self.white * w + self.gm[i] + self.walk[i];
            self.gm[i] = self.phi * self.gm[i] + self.gm_drive * g;
            self.walk[i] += self.walk_step * r;
        }
        Some(n)
    }
}

/// The first `samples` noise samples of `gyro` from seed `seed` (see [`GyroNoise`]): what a
/// simulation adds to the noise-free output, for testing the noise without a recording.
pub fn gyro_noise(gyro: &GyroOptions, seed: u64, samples: usize) -> Vec<[f64; 3]> {
    GyroNoise::new(gyro, seed).take(samples).collect()
}

/// One simulated gyro sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroSample {
    /// Index (0-based).
    pub index: u64,
    /// Stamp on the gyro clock (ns): the message's header stamp and log time.
    pub stamp_ns: u64,
    /// The motion time it measures: camera clock, seconds from the first frame.
    pub t_s: f64,
    /// The true body rate `w(t + dt)` (rad/s).
    pub rate_body: [f64; 3],
    /// The noise-free output ([`GyroOptions::ideal_output`], raw units).
    pub ideal: [f64; 3],
    /// The output: noise added, quantised and clamped (raw units).
    pub raw: [f64; 3],
    /// Per axis, whether the output is at the range's limit.
    pub saturated: [bool; 3],
}

/// The gyro samples of a simulation, in order: see [`gyro_samples`].
#[derive(Debug, Clone)]
pub struct GyroStream<'a> {
    motion: &'a Motion,
    gyro: GyroOptions,
    start_time_ns: u64,
    next: u64,
    samples: u64,
    noise: GyroNoise,
}

impl GyroStream<'_> {
    /// The slowly varying part of the next sample's noise ([`GyroNoise::drift`]).
    pub fn drift(&self) -> [f64; 3] {
        self.noise.drift()
    }

    /// The mean drift (raw units) of the stream's samples that measure the motion within
    /// `span_s` (camera-clock seconds from `epoch_ns`: a sample's stamp from the epoch plus the
    /// clock offset): what a constant-bias estimate over that span recovers on top of the
    /// constant bias. Zero when no sample is in the span.
    pub fn mean_drift(mut self, epoch_ns: u64, span_s: (f64, f64)) -> [f64; 3] {
        let (mut sum, mut count) = ([0.0; 3], 0.0);
        loop {
            // The drift of each sample, read from the stream before it draws the sample.
            let drift = self.drift();
            let Some(s) = self.next() else {
                break;
            };
            let t_s = (s.stamp_ns as i128 - epoch_ns as i128) as f64 * 1e-9;
            let camera_t = t_s + self.gyro.clock_offset_s;
            if camera_t >= span_s.0 && camera_t <= span_s.1 {
                for i in 0..3 {
                    sum[i] += drift[i];
                }
                count += 1.0;
            }
        }
        if count > 0.0 {
            sum.map(|x| x / count)
        } else {
            [0.0; 3]
        }
    }
}

impl Iterator for GyroStream<'_> {
    type Item = GyroSample;

    fn next(&mut self) -> Option<GyroSample> {
        if self.next >= self.samples {
            return None;
        }
        let index = self.next;
        self.next += 1;
        let g = &self.gyro;
        let stamp_ns = g.stamp_ns(self.start_time_ns, index);
        let t_s = g.motion_time_s(self.start_time_ns, stamp_ns);
        let state = self.motion.state(t_s);
        let ideal = g.ideal_output(&state);
        let noise = self.noise.next().expect("the noise never ends");
        let mut raw = [0.0; 3];
        let mut saturated = [false; 3];
        for i in 0..3 {
            (raw[i], saturated[i]) = g.quantise(ideal[i] + noise[i]);
        }
        Some(GyroSample {
            index,
            stamp_ns,
            t_s,
            rate_body: arr(&state.rate_body),
            ideal: arr(&ideal),
            raw,
            saturated,
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = usize::try_from(self.samples - self.next).unwrap_or(usize::MAX);
        (left, Some(left))
    }
}

/// The samples a simulation of `motion` with first frame at `start_time_ns` and seed `seed`
/// writes for `gyro`: those with gyro-clock stamps in `[gyro.stamp_ns(start_time_ns, 0),
/// end_ns)`, sample `k` measuring the motion at `gyro.motion_time_s(start_time_ns, stamp)`,
/// its noise from [`GyroNoise`] seeded with [`gyro_noise_seed`]`(seed)`.
pub fn gyro_samples<'a>(
    motion: &'a Motion,
    start_time_ns: u64,
    gyro: &GyroOptions,
    seed: u64,
    end_ns: u64,
) -> GyroStream<'a> {
    GyroStream {
        motion,
        gyro: *gyro,
        start_time_ns,
        next: 0,
        samples: gyro.sample_count(start_time_ns, end_ns),
        noise: GyroNoise::new(gyro, gyro_noise_seed(seed)),
    }
}
