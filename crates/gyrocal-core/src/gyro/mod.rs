//! The gyro error model and its calibration against the measured attitude (the step the paper
//! leaves unspecified; paper-notes section 8).
//!
//! # Model
//!
//! ```text
//! gyro(t) = K w(t + dt) + b + G f(t + dt) + n(t)
//! ```
//!
//! with optionally a bias drifting over the recording, `b(t) = b + b_r (t - t0) + b_q (t - t0)^2`
//! (`t0` mid-recording on the gyro clock; the terms `bias_rate` and `bias_quadratic`), and the
//! further terms of the rate models of IEEE Std 952 and 1431, each opt-in:
//!
//! ```text
//! + A |w| + N2 w^2 + N3 w^3      (per axis: output i from body rate i)
//! + D q(f),  q = [fx^2, fy^2, fx fy, fx fz, fy fz]
//! ```
//!
//! the scale factor's asymmetry (`A_i`: the slope differs by `2 A_i` between positive and
//! negative rates; the term `asymmetry`), its nonlinearity (second and third order; the term
//! `nonlinearity`) and the g-squared, anisoelastic sensitivity (the term `G2`). In a 1-g field
//! `fx^2 + fy^2 + fz^2 = g^2` whatever the attitude, so `fz^2` is not separable from the bias
//! and the squares' coefficients: `D`'s are those less `fz^2`'s (`D_xx - D_zz`, `D_yy - D_zz`)
//! and the bias holds `D_zz g^2`. These terms make the output nonlinear in `w`; the corrected
//! rate is the root of the model by fixed-point iteration from `K^-1 (...)` (they are ppm of
//! `K`), and their derivatives are taken at it, `K`'s own slope unchanged (a ppm-level
//! approximation of the Jacobian, not of the residual).
//!
//! `t` is the gyro's timestamp and `t + dt` the same instant on the camera clock; `w` the body
//! rate (rad/s, body axes; `dB/dt = -[w x] B` for the world-to-body matrix `B` of eq. 2);
//! `f = B [0, 0, g]` gravity's specific force in body axes (m/s^2); `K` (3x3) scale factors and
//! misalignment; `b` the bias; `G` (3x3) the g-sensitivity; `n` noise. The raw output may be
//! in any unit: `K` carries it.
//!
//! # Estimator: the attitude domain
//!
//! Differencing noisy attitudes to get rates and regressing the gyro on them would put the
//! attitude noise into the regressor and bias the scale factors low. Here the gyro is the
//! regressor and the attitude the measurement: for each pair of consecutive attitude samples
//! `B_a` (time `t_a`) and `B_b` the corrected gyro rate `w = K^-1 (gyro - b - G f)`, placed on
//! the camera clock by `dt` and interpolated linearly between samples, is integrated from `t_a`
//! to `t_b` into the predicted relative rotation `P = prod exp(-[phi_s x])` over the segments
//! between gyro samples (`phi_s = h w_mid + h^2/12 w_0 x w_1`, the midpoint rate with the
//! two-sample coning correction), and the residual is
//!
//! ```text
//! r = log(B_b B_a^T P^T)     (body axes at t_b)
//! ```
//!
//! With body-frame attitude errors `e` (`B_meas = exp(-[e x]) B`, [`crate::attitude`]) the
//! residual is `r = dR e_a - e_b` plus the integrated gyro noise, so consecutive residuals share
//! one attitude error: their covariance is block tridiagonal, `cov(r_i) = C_b + dR C_a dR^T +
//! q h I` and `cov(r_i, r_i+1) = -C_b dR_i+1^T`, with `q` the rate noise's power spectral
//! density (rad^2/s, the angle random walk squared). The fit is generalised least squares with
//! exactly that covariance (a streaming block Cholesky whitens the residuals as they come, so
//! nothing is stored per interval), minimised by Gauss-Newton with Levenberg-Marquardt damping
//! on analytic derivatives:
//!
//! - `dr/dw_s = h_s Jr^-1(r) Q_s` with `Q_s` the predicted rotation from segment `s` to `t_b`;
//! - `dw/dK = -K^-1 [.] w`, `dw/db = -K^-1`, `dw/dG = -K^-1 [.] f`;
//! - `dr/d dt = -Jr^-1(r) (w(t_b) - P w(t_a))` (shifting the gyro by `dt` moves the integration
//!   window; the interior cancels because `[w x] w = 0`).
//!
//! `q` is the value at which the whitened chi-square equals its degrees of freedom, unless
//! given, and the fit is repeated with it. The covariance of the estimate is the inverse of
//! the whitened normal matrix. Intervals longer than `max_interval_s` (gaps in the attitude) or
//! not covered by gyro samples within `max_gyro_gap_s` (gaps in the gyro, or samples flagged
//! saturated) are left out, and the chain of correlations restarts after them.
//!
//! The start comes from the data, whatever the output's unit, signs, axis order and clock
//! (the `start` module): the clock offset by a regression of the output on the attitude's
//! rates at every offset at which the streams overlap (FFT cross-correlations; its fit does not
//! depend on `K`), `K` and the bias by that regression at the best offset, then the offset
//! placed finely by the correlation of the rate magnitudes. No offset at which the output
//! follows the rates, or two that fit almost equally well, is an error.
//!
//! # Speed
//!
//! A pass over the intervals needs the Jacobian only when it builds the normal equations: the
//! damped trial steps and the rate-noise search evaluate the cost alone. The chain is cut
//! every [`CHAIN_CHUNK`] intervals so that the chunks can run on separate threads, driven by
//! the caller's [`Executor`] ([`calibrate_gyro_with`]; the core
//! starts no threads), and on a long recording the first, roughly weighted fit runs on the first chunk only.

// Without `alloc` the fit is not built (its start holds both streams on a grid), but the
// model, its residuals and the passes it shares with them are: the solver's parts are then unused.
#![cfg_attr(not(feature = "alloc"), allow(dead_code))]

pub mod allan;
#[cfg(feature = "alloc")]
mod start;

use crate::damping::Damping;
use crate::math::{abs, sqrt};
#[cfg(feature = "alloc")]
use crate::parallel::{Executor, Mapped};
use crate::parallel::{Inline, Jobs};
use crate::rotation::{exp_so3_quaternion, log_so3, quaternion_matrix, skew};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Standard gravity (m/s^2).
pub const STANDARD_GRAVITY: f64 = 9.80665;
/// Number of model parameters: `K` (9, row-major), `b` (3), `G` (9, row-major), `dt` (1), the
/// bias drift's rate (3) and quadratic coefficient (3), the scale factors' asymmetry (3),
/// quadratic (3) and cubic (3) nonlinearity, and the g-squared sensitivity (15: 5 products of
/// the specific force per axis, row-major).
pub const N_PARAMS: usize = 52;
/// Products of the specific force in the g-squared term, `q(f)`: the separable ones in a 1-g
/// field (see the module documentation).
pub const G2_PRODUCTS: usize = 5;
/// The products' names, in `q(f)`'s order.
pub const G2_PRODUCT_NAMES: [&str; G2_PRODUCTS] = ["xx", "yy", "xy", "xz", "yz"];

/// `q(f) = [fx^2, fy^2, fx fy, fx fz, fy fz]`, the g-squared term's products.
pub fn g2_products(f: &Vector3<f64>) -> SVector<f64, G2_PRODUCTS> {
    SVector::<f64, G2_PRODUCTS>::new(
        f[0] * f[0],
        f[1] * f[1],
        f[0] * f[1],
        f[0] * f[2],
        f[1] * f[2],
    )
}
/// The margin by which the gyro's samples must reach beyond an attitude interval for it to be
/// used, in mean gyro sample periods: the clock offset's steps within an iteration stay inside.
const COVER_MARGIN_PERIODS: f64 = 4.0;
/// Most gyro samples within one attitude interval.
pub const MAX_SEGMENTS: usize = 64;

/// Index of `K[(i, j)]` in the parameter vector.
pub const fn k_index(i: usize, j: usize) -> usize {
    3 * i + j
}
/// Index of `b[i]`.
pub const fn bias_index(i: usize) -> usize {
    9 + i
}
/// Index of `G[(i, j)]`.
pub const fn g_index(i: usize, j: usize) -> usize {
    12 + 3 * i + j
}
/// Index of `dt`.
pub const TIME_OFFSET_INDEX: usize = 21;
/// Index of the bias drift rate's component `i`.
pub const fn bias_rate_index(i: usize) -> usize {
    22 + i
}
/// Index of the bias drift's quadratic coefficient, component `i`.
pub const fn bias_quadratic_index(i: usize) -> usize {
    25 + i
}
/// Index of axis `i`'s scale-factor asymmetry `A_i`.
pub const fn asymmetry_index(i: usize) -> usize {
    28 + i
}
/// Index of axis `i`'s quadratic nonlinearity `N2_i`.
pub const fn nonlinearity_quadratic_index(i: usize) -> usize {
    31 + i
}
/// Index of axis `i`'s cubic nonlinearity `N3_i`.
pub const fn nonlinearity_cubic_index(i: usize) -> usize {
    34 + i
}
/// Index of `D[(i, p)]`, output `i`'s g-squared sensitivity to product `p` of `q(f)`.
pub const fn g2_index(i: usize, p: usize) -> usize {
    37 + G2_PRODUCTS * i + p
}

/// The gyro's error model (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GyroModel {
    /// Scale factors and misalignment (raw units per rad/s).
    pub k: Matrix3<f64>,
    /// Bias (raw units).
    pub bias: Vector3<f64>,
    /// g-sensitivity (raw units per m/s^2).
    pub g_sensitivity: Matrix3<f64>,
    /// Offset to add to gyro timestamps to put them on the camera clock (s).
    pub time_offset_s: f64,
    /// Bias drift: `b(t) = bias + bias_rate (t - t0) + bias_quadratic (t - t0)^2` with `t` the
    /// gyro's timestamp and `t0` = [`GyroModel::bias_epoch_s`]; raw units per second.
    pub bias_rate: Vector3<f64>,
    /// Bias drift's quadratic coefficient (raw units per s^2).
    pub bias_quadratic: Vector3<f64>,
    /// The drift polynomial's epoch `t0` (s, gyro clock): `bias` is the bias at that instant.
    /// Not a parameter; [`calibrate_gyro`] places it mid-recording, where the bias and its
    /// drift rate are uncorrelated.
    pub bias_epoch_s: f64,
    /// Scale-factor asymmetry `A` (raw units per rad/s): output `i` gains `A_i |w_i|`, so its
    /// slope is `K_ii + A_i` for positive rates and `K_ii - A_i` for negative ones.
    #[serde(default = "zero3")]
    pub asymmetry: Vector3<f64>,
    /// Quadratic scale-factor nonlinearity `N2` (raw units per (rad/s)^2): output `i` gains
    /// `N2_i w_i^2`.
    #[serde(default = "zero3")]
    pub nonlinearity_quadratic: Vector3<f64>,
    /// Cubic scale-factor nonlinearity `N3` (raw units per (rad/s)^3): output `i` gains
    /// `N3_i w_i^3`.
    #[serde(default = "zero3")]
    pub nonlinearity_cubic: Vector3<f64>,
    /// g-squared (anisoelastic) sensitivity `D` (raw units per (m/s^2)^2): the output gains
    /// `D q(f)` ([`g2_products`]).
    #[serde(default = "zero3x5")]
    pub g_squared: SMatrix<f64, 3, G2_PRODUCTS>,
}

fn zero3() -> Vector3<f64> {
    Vector3::zeros()
}

fn zero3x5() -> SMatrix<f64, 3, G2_PRODUCTS> {
    SMatrix::zeros()
}

impl GyroModel {
    /// The ideal gyro: `K = I`, no bias, no g-sensitivity, no offset, no drift.
    pub const IDEAL: GyroModel = GyroModel {
        k: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        bias: Vector3::new(0.0, 0.0, 0.0),
        g_sensitivity: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        time_offset_s: 0.0,
        bias_rate: Vector3::new(0.0, 0.0, 0.0),
        bias_quadratic: Vector3::new(0.0, 0.0, 0.0),
        bias_epoch_s: 0.0,
        asymmetry: Vector3::new(0.0, 0.0, 0.0),
        nonlinearity_quadratic: Vector3::new(0.0, 0.0, 0.0),
        nonlinearity_cubic: Vector3::new(0.0, 0.0, 0.0),
        g_squared: SMatrix::<f64, 3, G2_PRODUCTS>::new(
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ),
    };

    /// The noise-free output for body rate `w` (rad/s) and specific force `f` (m/s^2) with the
    /// bias at the epoch (no drift).
    pub fn output(&self, w: &Vector3<f64>, f: &Vector3<f64>) -> Vector3<f64> {
        self.k * w
            + self.rate_nonlinearity(w)
            + self.bias
            + self.g_sensitivity * f
            + self.g_squared * g2_products(f)
    }

    /// The noise-free output at gyro time `t` (s), the bias drift included.
    pub fn output_at(&self, t: f64, w: &Vector3<f64>, f: &Vector3<f64>) -> Vector3<f64> {
        self.output(w, f) + (self.bias_at(t) - self.bias)
    }

    /// The scale factors' asymmetry and nonlinearity at rate `w`: `A |w| + N2 w^2 + N3 w^3`
    /// per axis (raw units).
    pub fn rate_nonlinearity(&self, w: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            let x = w[i];
            self.asymmetry[i] * abs(x)
                + x * x * (self.nonlinearity_quadratic[i] + self.nonlinearity_cubic[i] * x)
        })
    }

    /// Whether the model has an asymmetry or nonlinearity: its rate is then found by
    /// iteration.
    fn nonlinear(&self) -> bool {
        self.asymmetry != Vector3::zeros()
            || self.nonlinearity_quadratic != Vector3::zeros()
            || self.nonlinearity_cubic != Vector3::zeros()
    }

    /// The body rate (rad/s) that gives output `u` once the bias, g-sensitivity and g-squared
    /// terms are taken off it: `K w + A |w| + N2 w^2 + N3 w^3 = u`, with `kinv = K^-1`. The
    /// terms beyond `K` are ppm of it, so each fixed-point step gains that factor; four steps
    /// reach rounding for a nonlinearity of 1e-3 at the rate.
    pub fn rate_from(&self, kinv: &Matrix3<f64>, u: &Vector3<f64>) -> Vector3<f64> {
        let mut w = kinv * u;
        if self.nonlinear() {
            for _ in 0..4 {
                w = kinv * (u - self.rate_nonlinearity(&w));
            }
        }
        w
    }

    /// The bias at gyro time `t` (s).
    pub fn bias_at(&self, t: f64) -> Vector3<f64> {
        let tau = t - self.bias_epoch_s;
        self.bias + self.bias_rate * tau + self.bias_quadratic * (tau * tau)
    }

    /// The same model with the drift polynomial re-expanded about `epoch` (exactly: the bias
    /// at every instant is unchanged).
    pub fn with_bias_epoch(&self, epoch: f64) -> GyroModel {
        let d = epoch - self.bias_epoch_s;
        GyroModel {
            bias: self.bias_at(epoch),
            bias_rate: self.bias_rate + self.bias_quadratic * (2.0 * d),
            bias_epoch_s: epoch,
            ..*self
        }
    }

    /// The parameters as a vector (see [`N_PARAMS`]).
    pub fn to_vector(&self) -> SVector<f64, N_PARAMS> {
        let mut v = SVector::<f64, N_PARAMS>::zeros();
        for i in 0..3 {
            for j in 0..3 {
                v[k_index(i, j)] = self.k[(i, j)];
                v[g_index(i, j)] = self.g_sensitivity[(i, j)];
            }
            v[bias_index(i)] = self.bias[i];
            v[bias_rate_index(i)] = self.bias_rate[i];
            v[bias_quadratic_index(i)] = self.bias_quadratic[i];
            v[asymmetry_index(i)] = self.asymmetry[i];
            v[nonlinearity_quadratic_index(i)] = self.nonlinearity_quadratic[i];
            v[nonlinearity_cubic_index(i)] = self.nonlinearity_cubic[i];
            for p in 0..G2_PRODUCTS {
                v[g2_index(i, p)] = self.g_squared[(i, p)];
            }
        }
        v[TIME_OFFSET_INDEX] = self.time_offset_s;
        v
    }

    /// The model of a parameter vector, its drift about `bias_epoch_s` (s, gyro clock).
    pub fn from_vector(v: &SVector<f64, N_PARAMS>, bias_epoch_s: f64) -> Self {
        let mut m = GyroModel {
            bias_epoch_s,
            ..GyroModel::IDEAL
        };
        for i in 0..3 {
            for j in 0..3 {
                m.k[(i, j)] = v[k_index(i, j)];
                m.g_sensitivity[(i, j)] = v[g_index(i, j)];
            }
            m.bias[i] = v[bias_index(i)];
            m.bias_rate[i] = v[bias_rate_index(i)];
            m.bias_quadratic[i] = v[bias_quadratic_index(i)];
            m.asymmetry[i] = v[asymmetry_index(i)];
            m.nonlinearity_quadratic[i] = v[nonlinearity_quadratic_index(i)];
            m.nonlinearity_cubic[i] = v[nonlinearity_cubic_index(i)];
            for p in 0..G2_PRODUCTS {
                m.g_squared[(i, p)] = v[g2_index(i, p)];
            }
        }
        m.time_offset_s = v[TIME_OFFSET_INDEX];
        m
    }
}

/// Which terms to estimate; the others keep their initial values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Terms {
    /// Scale factors and misalignment.
    pub k: bool,
    /// Bias.
    pub bias: bool,
    /// g-sensitivity.
    pub g_sensitivity: bool,
    /// Clock offset.
    pub time_offset: bool,
    /// The bias's linear drift over the recording.
    #[serde(default)]
    pub bias_rate: bool,
    /// The bias's quadratic drift over the recording.
    #[serde(default)]
    pub bias_quadratic: bool,
    /// The scale factors' asymmetry.
    #[serde(default)]
    pub asymmetry: bool,
    /// The scale factors' quadratic and cubic nonlinearity.
    #[serde(default)]
    pub nonlinearity: bool,
    /// The g-squared sensitivity.
    #[serde(default)]
    pub g_squared: bool,
}

impl Terms {
    /// One past the last estimated parameter's index.
    fn normal_params(&self) -> usize {
        (0..N_PARAMS)
            .rev()
            .find(|&p| self.free(p))
            .map_or(0, |p| p + 1)
    }

    /// The static model: `K`, bias, g-sensitivity and clock offset, no drift (the default).
    pub const STATIC: Terms = Terms {
        k: true,
        bias: true,
        g_sensitivity: true,
        time_offset: true,
        bias_rate: false,
        bias_quadratic: false,
        asymmetry: false,
        nonlinearity: false,
        g_squared: false,
    };
    /// The static model with a bias drifting linearly over the recording.
    pub const LINEAR_DRIFT: Terms = Terms {
        bias_rate: true,
        ..Terms::STATIC
    };
    /// The static model with a bias drifting quadratically.
    pub const QUADRATIC_DRIFT: Terms = Terms {
        bias_rate: true,
        bias_quadratic: true,
        ..Terms::STATIC
    };
    /// The static model with the scale factors' asymmetry and nonlinearity and the g-squared
    /// sensitivity (IEEE Std 952 and 1431's rate model), the bias constant.
    pub const RATE_MODEL: Terms = Terms {
        asymmetry: true,
        nonlinearity: true,
        g_squared: true,
        ..Terms::STATIC
    };
    /// Every term.
    pub const ALL: Terms = Terms {
        bias_rate: true,
        bias_quadratic: true,
        ..Terms::RATE_MODEL
    };
    /// The names of the terms, as the command line and the Python package spell them.
    pub const NAMES: [&'static str; 9] = [
        "K",
        "bias",
        "G",
        "time_offset",
        "bias_rate",
        "bias_quadratic",
        "asymmetry",
        "nonlinearity",
        "G2",
    ];

    /// No term (the start of a list of names).
    pub const NONE: Terms = Terms {
        k: false,
        bias: false,
        g_sensitivity: false,
        time_offset: false,
        bias_rate: false,
        bias_quadratic: false,
        asymmetry: false,
        nonlinearity: false,
        g_squared: false,
    };

    /// Turns on the term called `name` (one of [`Terms::NAMES`]); `false` if there is none.
    pub fn set(&mut self, name: &str) -> bool {
        match name {
            "K" => self.k = true,
            "bias" => self.bias = true,
            "G" => self.g_sensitivity = true,
            "time_offset" => self.time_offset = true,
            "bias_rate" => self.bias_rate = true,
            "bias_quadratic" => self.bias_quadratic = true,
            "asymmetry" => self.asymmetry = true,
            "nonlinearity" => self.nonlinearity = true,
            "G2" => self.g_squared = true,
            _ => return false,
        }
        true
    }

    /// Whether parameter `p` is estimated.
    pub fn free(&self, p: usize) -> bool {
        match p {
            0..=8 => self.k,
            9..=11 => self.bias,
            12..=20 => self.g_sensitivity,
            21 => self.time_offset,
            22..=24 => self.bias_rate,
            25..=27 => self.bias_quadratic,
            28..=30 => self.asymmetry,
            31..=36 => self.nonlinearity,
            _ => self.g_squared,
        }
    }

    /// Number of estimated parameters.
    pub fn count(&self) -> usize {
        (0..N_PARAMS).filter(|&p| self.free(p)).count()
    }
}

/// One attitude sample: time (camera clock, s), world-to-body matrix, and the covariance of
/// its body-frame error `e` (`B_meas = exp(-[e x]) B`), rad^2 (what
/// [`crate::attitude::AttitudeEstimate::rotation_covariance_body`] gives).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AttitudeSample {
    /// Time (s, camera clock).
    pub t_s: f64,
    /// World-to-body matrix `B`.
    pub matrix: Matrix3<f64>,
    /// Covariance of the body-frame rotation error (rad^2).
    pub covariance: Matrix3<f64>,
}

/// One gyro sample: time (s, gyro clock) and raw output.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GyroSample {
    /// Time (s, gyro clock).
    pub t_s: f64,
    /// Raw output.
    pub raw: Vector3<f64>,
    /// The sample is saturated or otherwise invalid: intervals using it are left out.
    pub invalid: bool,
}

/// Options of [`calibrate_gyro`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GyroFitOptions {
    /// Terms estimated.
    pub terms: Terms,
    /// Starting values (and the values of the terms not estimated).
    pub initial: GyroModel,
    /// Gravity (m/s^2).
    pub gravity: f64,
    /// Rate-noise PSD `q` (rad^2/s) if known; `None`: estimated from the residuals.
    pub rate_noise_psd: Option<f64>,
    /// Search the clock offset within this range of `initial`'s (s); `None`: over every offset
    /// at which the two streams overlap by a quarter of the shorter or more; `Some(0.0)`: start
    /// from `initial`'s.
    pub max_time_offset_s: Option<f64>,
    /// Start `K` and the bias (those estimated) from a linear least-squares fit of the gyro's
    /// output on the attitude's rates, whatever the output's unit, signs and axis order;
    /// `false`: from `initial` (a refit from an earlier result).
    #[serde(default = "linear_start_default")]
    pub linear_start: bool,
    /// Attitude intervals longer than this are gaps (s).
    pub max_interval_s: f64,
    /// Gyro samples further apart than this are a gap (s).
    pub max_gyro_gap_s: f64,
    /// Most Gauss-Newton iterations per pass.
    pub max_iterations: u32,
}

impl Default for GyroFitOptions {
    fn default() -> Self {
        GyroFitOptions {
            terms: Terms::STATIC,
            initial: GyroModel::IDEAL,
            gravity: STANDARD_GRAVITY,
            rate_noise_psd: None,
            max_time_offset_s: None,
            linear_start: true,
            max_interval_s: 0.1,
            max_gyro_gap_s: 0.05,
            max_iterations: 200,
        }
    }
}

/// Below this mean squared canonical correlation the output does not follow the rates: a gyro
/// whose noise hides its motion, a stream from another recording, or a motion that leaves an
/// axis still.
pub const MIN_CORRELATION: f64 = 0.5;

fn linear_start_default() -> bool {
    true
}

/// A search's bound in an error message: `" (within +-m s of the initial offset)"`, or nothing.
struct Within(Option<f64>);

impl core::fmt::Display for Within {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            Some(m) => write!(f, " (within +-{m} s of the initial offset)"),
            None => Ok(()),
        }
    }
}

/// Why a gyro calibration failed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum GyroError {
    /// An option is out of range.
    #[error("gyro option `{field}` is invalid: {reason}")]
    InvalidOption {
        /// The option.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A sample is not finite, or times do not increase.
    #[error("{stream} sample {index}: {reason}")]
    BadSample {
        /// `"attitude"` or `"gyro"`.
        stream: &'static str,
        /// Its index.
        index: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// Too few usable intervals.
    #[error(
        "only {intervals} attitude intervals are covered by gyro samples (need {need}): check \
         that the two streams overlap in time (clock offset within the search range) and that \
         the gaps are not too long"
    )]
    TooFewIntervals {
        /// Usable intervals.
        intervals: usize,
        /// Needed.
        need: usize,
    },
    /// The motion does not excite a term.
    #[error(
        "parameter {parameter} is not determined by this motion (its information is \
         {relative:.1e} of the others'); fix it (leave its term out) or record a motion that \
         excites it"
    )]
    NotObservable {
        /// Name of the parameter.
        parameter: &'static str,
        /// Its relative information.
        relative: f64,
    },
    /// The streams do not overlap enough at any clock offset searched.
    #[error(
        "the gyro's samples (t = {:.3} to {:.3} s on its clock) and the attitude's ({:.3} to \
         {:.3} s) overlap by less than a quarter of the shorter stream at every clock offset \
         searched{}: check that they come from the same run",
        gyro_s.0, gyro_s.1, attitude_s.0, attitude_s.1,
        Within(*searched_s)
    )]
    NoOverlap {
        /// The attitude's first and last times (s, camera clock).
        attitude_s: (f64, f64),
        /// The gyro's (s, gyro clock).
        gyro_s: (f64, f64),
        /// The search's bound (s), if the options set one.
        searched_s: Option<f64>,
    },
    /// The gyro's output follows the attitude's rates at no clock offset.
    #[error(
        "the gyro's output does not follow the attitude's rates at any clock offset searched \
         (best mean squared canonical correlation {correlation:.2}, at {offset_s:+.3} s; {min} \
         needed): check that the gyro stream belongs to this recording and has three distinct \
         axes, and that the motion turns the model about all three",
        min = MIN_CORRELATION
    )]
    Uncorrelated {
        /// The best correlation found.
        correlation: f64,
        /// Where (s).
        offset_s: f64,
    },
    /// No clock offset stands out over the whole overlap.
    #[error(
        "no clock offset stands out: over the whole overlap the best one ({best_s:+.3} s) \
         explains the gyro's output only {contrast:.1} times better than a typical offset; \
         {attitude_span_s:.1} s of attitude is too short or too smooth a motion to search every \
         offset: bound the search around the offset you expect (the maximum clock offset, with \
         the offset's initial value) or record longer"
    )]
    IndistinctTimeOffset {
        /// The best offset (s).
        best_s: f64,
        /// The typical offset's unexplained variance over the best's.
        contrast: f64,
        /// The attitude's length (s).
        attitude_span_s: f64,
    },
    /// Two clock offsets fit almost equally well.
    #[error(
        "the clock offset is ambiguous: the gyro's output follows the attitude's rates almost \
         as well at {second_s:+.3} s (unexplained variance {ratio:.2} times the best's) as at \
         {best_s:+.3} s, as a periodic motion makes it; bound the search around the right one \
         (the maximum clock offset, with the offset's initial value) or record a less regular \
         motion"
    )]
    AmbiguousTimeOffset {
        /// The best offset (s).
        best_s: f64,
        /// The rival (s).
        second_s: f64,
        /// The rival's unexplained variance over the best's (`1 - rho^2`, see the `start`
        /// module).
        ratio: f64,
    },
    /// The caller's executor asked the fit to stop (Ctrl-C).
    #[error("the gyro fit was stopped on request before it finished")]
    Stopped,
    /// The iteration did not converge.
    #[error("the gyro fit did not converge in {iterations} iterations (last step {step:.2e})")]
    NotConverged {
        /// Iterations.
        iterations: u32,
        /// Last step in units of its standard deviation.
        step: f64,
    },
}

/// Names of the parameters in the vector's order.
pub const PARAMETER_NAMES: [&str; N_PARAMS] = [
    "K11", "K12", "K13", "K21", "K22", "K23", "K31", "K32", "K33", "b1", "b2", "b3", "G11", "G12",
    "G13", "G21", "G22", "G23", "G31", "G32", "G33", "dt", "br1", "br2", "br3", "bq1", "bq2",
    "bq3", "A1", "A2", "A3", "N2_1", "N2_2", "N2_3", "N3_1", "N3_2", "N3_3", "D1xx", "D1yy",
    "D1xy", "D1xz", "D1yz", "D2xx", "D2yy", "D2xy", "D2xz", "D2yz", "D3xx", "D3yy", "D3xy", "D3xz",
    "D3yz",
];

/// Where a fit's rate-noise PSD came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RateNoise {
    /// Estimated: the whitened chi-square equals its degrees of freedom at it.
    Estimated,
    /// The gyro's noise is below what the attitude resolves over this recording (without rate
    /// noise the chi-square exceeds its degrees of freedom by less than two of its standard
    /// deviations), so the data give only an upper bound: the PSD at which the chi-square
    /// lies two standard deviations below its degrees of freedom (or below its value without
    /// rate noise, if lower). The fit weights and its covariance use the bound, so the
    /// reported uncertainties are conservative.
    UpperBound,
    /// Given in the options.
    Given,
}

impl RateNoise {
    /// A short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            RateNoise::Estimated => "estimated",
            RateNoise::UpperBound => "upper_bound",
            RateNoise::Given => "given",
        }
    }

    /// The inverse of [`RateNoise::name`].
    pub fn from_name(name: &str) -> Option<RateNoise> {
        [
            RateNoise::Estimated,
            RateNoise::UpperBound,
            RateNoise::Given,
        ]
        .into_iter()
        .find(|r| r.name() == name)
    }
}

/// The result of [`calibrate_gyro`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GyroFit {
    /// The estimate.
    pub model: GyroModel,
    /// Its covariance in the parameter order ([`PARAMETER_NAMES`]); zero rows and columns for
    /// the terms not estimated.
    pub covariance: SMatrix<f64, N_PARAMS, N_PARAMS>,
    /// Terms estimated.
    pub terms: Terms,
    /// Rate-noise PSD used (rad^2/s): estimated, an upper bound, or given (see `rate_noise`).
    pub rate_noise_psd: f64,
    /// Where `rate_noise_psd` came from.
    pub rate_noise: RateNoise,
    /// Whitened chi-square at the solution.
    pub chi2: f64,
    /// Degrees of freedom (3 per interval less the parameters).
    pub dof: usize,
    /// Intervals used.
    pub intervals: usize,
    /// Intervals left out (gaps, invalid samples, no gyro coverage).
    pub intervals_skipped: usize,
    /// RMS of the residual rotation over the intervals (rad).
    pub residual_rms_rad: f64,
    /// The clock offset the coarse search found (s), if it ran.
    pub coarse_time_offset_s: Option<f64>,
    /// Gauss-Newton iterations over all passes.
    pub iterations: u32,
    /// The check of the fit's linear regime (`None` only for a fit rebuilt from a record
    /// written before the check existed).
    pub linearity: Option<Linearity>,
    /// For each parameter, the share of its information that the others leave it: 1 when the
    /// motion separates it from every other, near 0 when a combination of the others mimics
    /// it (its variance is then `1 / share` times what it would be were they known); 0 for
    /// the terms not estimated (`None` only for a fit rebuilt from a record written before
    /// it existed). See [`GyroFit::poorly_separated`].
    #[serde(default)]
    pub separation: Option<SVector<f64, N_PARAMS>>,
    /// The rates and specific forces the motion covered: the calibration holds over them
    /// (`None` only for a fit rebuilt from a record written before it existed).
    #[serde(default)]
    pub range: Option<MotionRange>,
    /// For each parameter, the factor (at least 1) by which its standard deviation was grown
    /// for the attitude errors' correlation from frame to frame, which the fit's covariance
    /// model leaves out (a speckle fixed to the screens moves the centroids of a slowly moving
    /// spot alike in neighbouring frames): the ratio of the residuals' own (Newey-West)
    /// covariance of the estimate to the model's, over [`AUTOCORRELATION_WINDOW_S`]; 1 for the
    /// terms not estimated (`None` only for a fit rebuilt from a record written before it
    /// existed). The covariance includes it.
    #[serde(default)]
    pub autocorrelation: Option<SVector<f64, N_PARAMS>>,
}

/// The span of lags (s) over which [`GyroFit::autocorrelation`] sums the products of the
/// fit's scores (Bartlett weights): a slowly moving spot keeps its speckle for up to about a
/// tenth of a second near the swing's turning points.
pub const AUTOCORRELATION_WINDOW_S: f64 = 0.5;
/// Most lags [`GyroFit::autocorrelation`] sums (the window at 256 Hz).
const MAX_AUTOCORRELATION_LAGS: usize = 128;

/// The ranges of body rate and specific force a fit's gyro samples covered (over the
/// attitude's span), per body axis: a rate model's nonlinearity and a g-squared term are known
/// over these ranges only.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, expecting = "a map of rate_rad_s and force_m_s2")]
pub struct MotionRange {
    /// Lowest and highest body rate per axis (rad/s, the model's corrected rate).
    pub rate_rad_s: [[f64; 2]; 3],
    /// Lowest and highest specific force per axis (m/s^2).
    pub force_m_s2: [[f64; 2]; 3],
}

/// The ranges of rate and specific force that `model` sees in the gyro's valid samples within
/// the attitude's span.
fn motion_range(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    o: &GyroFitOptions,
) -> MotionRange {
    let e = Eval::new(att, gyro, *model, o);
    let (t0, t1) = (att[0].t_s, att[att.len() - 1].t_s);
    let mut rate = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
    let mut force = rate;
    let mut hint = 0;
    for (k, g) in gyro.iter().enumerate() {
        let t = g.t_s + model.time_offset_s;
        if g.invalid || t < t0 || t > t1 {
            continue;
        }
        while hint + 2 < att.len() && att[hint + 1].t_s < t {
            hint += 1;
        }
        let r = e.rate(k, hint);
        for i in 0..3 {
            rate[i] = [rate[i][0].min(r.w[i]), rate[i][1].max(r.w[i])];
            force[i] = [force[i][0].min(r.f[i]), force[i][1].max(r.f[i])];
        }
    }
    MotionRange {
        rate_rad_s: rate,
        force_m_s2: force,
    }
}

/// The fit's check of its own linear regime, on which its covariance rests: the rise of the
/// chi-square one standard deviation either side of the solution, which is 1 exactly when the
/// residuals are linear in the parameters over that range. Along the least determined
/// combination of the parameters (the leading eigenvector of their correlation matrix) and
/// along the clock offset (with the other parameters following it by their correlations, the
/// path its profile likelihood takes), both ways. On records too short for their uncertainties
/// (a second or two of motion) the clock offset's standard deviation reaches milliseconds,
/// the residuals bend over it and the rises reach tens or thousands.
///
/// The three evaluations of a direction (the solution and its two excursions) use one set of
/// intervals: those the gyro covers at every clock offset they visit. An excursion's chi-square
/// over fewer intervals than the solution's would fall for that alone, and its rise would then
/// measure the record's ends instead of the fit. A rise that is not positive or not finite
/// still says that the fit's uncertainty is not a one-sigma range of a minimum there
/// ([`Linearity::failure`] names the direction).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Linearity {
    /// Rises at minus and plus one standard deviation along the least determined combination.
    pub least_determined: [f64; 2],
    /// Rises along the clock offset (`None` when it is not estimated).
    pub time_offset: Option<[f64; 2]>,
    /// The two parameters with the largest weights in the least determined combination
    /// (indices into [`PARAMETER_NAMES`], the larger first), which name it in messages; `None`
    /// for a check read back from a file written before they were kept.
    #[serde(default)]
    pub least_determined_by: Option<[usize; 2]>,
}

/// A direction along which [`Linearity`] fails, the worse of the two when both do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearityFailure {
    /// Along the clock offset (`true`) or the least determined combination.
    pub time_offset: bool,
    /// The rises at minus and plus one standard deviation.
    pub rises: [f64; 2],
    /// The worse rise as a ratio of at least 1 (infinite for a rise that is not positive).
    pub ratio: f64,
}

impl Linearity {
    /// How far a rise may be from 1 (as a ratio either way) for the uncertainties to hold.
    pub const TOLERANCE: f64 = 1.25;

    /// The rise furthest from 1, as a ratio of at least 1 (`r` or `1 / r`); infinite for a
    /// rise that is not positive or not finite.
    pub fn worst(&self) -> f64 {
        self.least_determined
            .iter()
            .chain(self.time_offset.iter().flatten())
            .map(|&r| rise_ratio(r))
            .fold(1.0, f64::max)
    }

    /// The direction along which the check fails (the worse one), `None` when it holds.
    pub fn failure(&self) -> Option<LinearityFailure> {
        let of = |rises: [f64; 2], time_offset| LinearityFailure {
            time_offset,
            rises,
            ratio: rise_ratio(rises[0]).max(rise_ratio(rises[1])),
        };
        let least = of(self.least_determined, false);
        let worse = match self.time_offset.map(|t| of(t, true)) {
            Some(t) if t.ratio > least.ratio => t,
            _ => least,
        };
        (worse.ratio > Self::TOLERANCE).then_some(worse)
    }

    /// Whether every rise is within [`Linearity::TOLERANCE`] of 1: the reported standard
    /// deviations describe the errors.
    pub fn holds(&self) -> bool {
        self.worst() <= Self::TOLERANCE
    }
}

/// A chi-square rise as a ratio of at least 1 to the 1 expected (`r` or `1 / r`); infinite
/// for a rise that is not positive or not finite.
fn rise_ratio(r: f64) -> f64 {
    if r > 0.0 && r.is_finite() {
        r.max(1.0 / r)
    } else {
        f64::INFINITY
    }
}

impl GyroFit {
    /// Below this share of its information ([`GyroFit::separation`]) a parameter is poorly
    /// separated by the motion: its standard deviation is over ten times what it would be
    /// alone, and the value rests on what the motion barely shows (the swing's small range of
    /// rates and tilts).
    pub const POOR_SEPARATION: f64 = 0.01;

    /// The estimated parameters the motion separates poorly from the others (share below
    /// [`GyroFit::POOR_SEPARATION`]): index and share, in the parameters' order.
    pub fn poorly_separated(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        let share = self.separation;
        (0..N_PARAMS)
            .filter(move |&p| share.is_some() && self.terms.free(p))
            .map(move |p| (p, share.map_or(1.0, |s| s[p])))
            .filter(|&(_, s)| s < Self::POOR_SEPARATION)
    }

    /// The estimated parameter most correlated with `p`, and the correlation.
    pub fn most_correlated(&self, p: usize) -> Option<(usize, f64)> {
        (0..N_PARAMS)
            .filter(|&q| q != p && self.terms.free(q))
            .map(|q| (q, self.correlation(p, q)))
            .max_by(|a, b| abs(a.1).total_cmp(&abs(b.1)))
    }

    /// Standard deviations, shaped as a model.
    pub fn std(&self) -> GyroModel {
        let v = SVector::<f64, N_PARAMS>::from_fn(|i, _| sqrt(self.covariance[(i, i)].max(0.0)));
        GyroModel::from_vector(&v, self.model.bias_epoch_s)
    }

    /// Correlation of parameters `i` and `j` (0 if either is fixed).
    pub fn correlation(&self, i: usize, j: usize) -> f64 {
        let d = self.covariance[(i, i)] * self.covariance[(j, j)];
        if d > 0.0 {
            self.covariance[(i, j)] / sqrt(d)
        } else {
            0.0
        }
    }
}

fn validate(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    o: &GyroFitOptions,
) -> Result<(), GyroError> {
    let bad = |field, reason| Err(GyroError::InvalidOption { field, reason });
    if !(o.gravity.is_finite() && o.gravity >= 0.0) {
        return bad("gravity", "must be finite and >= 0 (m/s^2)");
    }
    if let Some(q) = o.rate_noise_psd
        && !(q.is_finite() && q >= 0.0)
    {
        return bad("rate_noise_psd", "must be finite and >= 0 (rad^2/s)");
    }
    if let Some(m) = o.max_time_offset_s
        && !(m.is_finite() && m >= 0.0)
    {
        return bad("max_time_offset_s", "must be finite and >= 0 (s)");
    }
    if !(o.max_interval_s > 0.0 && o.max_gyro_gap_s > 0.0) {
        return bad("max_interval_s", "intervals and gaps must be positive (s)");
    }
    if o.max_iterations == 0 {
        return bad("max_iterations", "must be at least 1");
    }
    if o.terms.count() == 0 {
        return bad("terms", "estimate at least one term");
    }
    if !o.initial.to_vector().iter().all(|v| v.is_finite()) || !o.initial.bias_epoch_s.is_finite() {
        return bad("initial", "not finite");
    }
    if o.initial.k.try_inverse().is_none() {
        return bad("initial", "K is singular");
    }
    for (i, a) in att.iter().enumerate() {
        let s = |reason| GyroError::BadSample {
            stream: "attitude",
            index: i,
            reason,
        };
        if !a.t_s.is_finite() || !a.matrix.iter().all(|v| v.is_finite()) {
            return Err(s("not finite"));
        }
        if (a.matrix * a.matrix.transpose() - Matrix3::identity()).amax() > 1e-6 {
            return Err(s("the matrix is not a rotation"));
        }
        let c = &a.covariance;
        if !c.iter().all(|v| v.is_finite())
            || (c - c.transpose()).amax() > 1e-9 * c.amax()
            || c.cholesky().is_none()
        {
            return Err(s("the covariance is not symmetric positive definite"));
        }
        if i > 0 && !(a.t_s > att[i - 1].t_s) {
            return Err(s("time does not increase"));
        }
    }
    for (i, g) in gyro.iter().enumerate() {
        let s = |reason| GyroError::BadSample {
            stream: "gyro",
            index: i,
            reason,
        };
        if !g.t_s.is_finite() || (!g.invalid && !g.raw.iter().all(|v| v.is_finite())) {
            return Err(s("not finite"));
        }
        if i > 0 && !(g.t_s > gyro[i - 1].t_s) {
            return Err(s("time does not increase"));
        }
    }
    Ok(())
}

/// The corrected rate at one gyro sample and the specific force it used: the rate's
/// derivatives with respect to the parameters are linear in them (`dw/dK = -K^-1 [.] w`,
/// `dw/db = -K^-1`, `dw/dG = -K^-1 [.] f`), so interpolating `(w, f)` interpolates them too.
/// The drift terms' derivatives are `-K^-1 tau` and `-K^-1 tau^2` with `tau` the sample's time
/// from the drift epoch, interpolated the same way.
#[derive(Clone, Copy)]
struct Rate {
    w: Vector3<f64>,
    f: Vector3<f64>,
    tau: f64,
    tau2: f64,
}

impl Rate {
    fn lerp(&self, other: &Rate, u: f64) -> Rate {
        Rate {
            w: self.w * (1.0 - u) + other.w * u,
            f: self.f * (1.0 - u) + other.f * u,
            tau: self.tau * (1.0 - u) + other.tau * u,
            tau2: self.tau2 * (1.0 - u) + other.tau2 * u,
        }
    }
}

/// Everything fixed during one evaluation.
struct Eval<'a> {
    att: &'a [AttitudeSample],
    gyro: &'a [GyroSample],
    model: GyroModel,
    kinv: Matrix3<f64>,
    gravity: f64,
    max_gap: f64,
    /// The normal equations hold parameters `0..normal_params`: every free one (the drift
    /// terms, last, are fixed by default and then cost nothing).
    normal_params: usize,
    /// The clock offset at which the intervals' coverage by gyro samples is decided, and the
    /// margin (s) by which the samples must reach beyond each interval there. An iteration
    /// holds the first fixed: were coverage decided at each trial's own offset, a step moving
    /// the gyro's first sample past an attitude sample would drop an interval and be refused
    /// for it, and the fit would stall short of the answer.
    cover_dt: f64,
    cover_margin: f64,
    /// The gyro's mean sample period (s), and how many samples the coverage's window may hold
    /// beyond an interval's own (its two margins).
    period: f64,
    cover_slack: usize,
    /// The model has a g-squared term, and an asymmetry or nonlinearity (its rate is then
    /// iterated): decided once per evaluation, not per sample.
    g_squared: bool,
    nonlinear: bool,
}

impl<'a> Eval<'a> {
    /// The evaluation of `model`, its coverage decided at its own clock offset.
    fn new(
        att: &'a [AttitudeSample],
        gyro: &'a [GyroSample],
        model: GyroModel,
        o: &GyroFitOptions,
    ) -> Self {
        let period = (gyro[gyro.len() - 1].t_s - gyro[0].t_s) / (gyro.len() - 1).max(1) as f64;
        Eval {
            att,
            gyro,
            model,
            kinv: model.k.try_inverse().unwrap_or_else(Matrix3::identity),
            gravity: o.gravity,
            max_gap: o.max_gyro_gap_s,
            normal_params: o.terms.normal_params(),
            cover_dt: model.time_offset_s,
            cover_margin: COVER_MARGIN_PERIODS * period,
            period,
            cover_slack: 2 * COVER_MARGIN_PERIODS as usize + 2,
            g_squared: model.g_squared.iter().any(|v| *v != 0.0),
            nonlinear: model.nonlinear(),
        }
    }

    /// The same, its coverage decided at `cover_dt`.
    fn covered_at(mut self, cover_dt: f64) -> Self {
        self.cover_dt = cover_dt;
        self
    }

    /// The same, its coverage's margin widened by `extra` (s): the intervals it keeps are
    /// covered for any clock offset within `extra` of the coverage's.
    fn widened(mut self, extra: f64) -> Self {
        if extra.is_finite() && extra > 0.0 {
            self.cover_margin += extra;
            let periods = self.cover_margin / self.period.max(f64::MIN_POSITIVE);
            self.cover_slack = 2 * (periods.min(1e9) as usize + 1) + 2;
        }
        self
    }

    /// Specific force at camera time `t` from the attitude (the third column of `B` is world z
    /// in body axes; interpolated linearly and renormalised).
    fn force(&self, t: f64, hint: usize) -> Vector3<f64> {
        let att = self.att;
        let mut j = hint.min(att.len().saturating_sub(2));
        while j > 0 && att[j].t_s > t {
            j -= 1;
        }
        while j + 2 < att.len() && att[j + 1].t_s < t {
            j += 1;
        }
        let (a, b) = (&att[j], &att[(j + 1).min(att.len() - 1)]);
        let span = b.t_s - a.t_s;
        let u = if span > 0.0 {
            ((t - a.t_s) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let za: Vector3<f64> = a.matrix.column(2).into();
        let zb: Vector3<f64> = b.matrix.column(2).into();
        let z = za * (1.0 - u) + zb * u;
        z * (self.gravity / z.norm())
    }

    /// The corrected rate at sample `k`, the specific force it used and its time from the
    /// drift epoch.
    fn rate(&self, k: usize, hint: usize) -> Rate {
        let g = &self.gyro[k];
        let f = self.force(g.t_s + self.model.time_offset_s, hint);
        let m = &self.model;
        let tau = g.t_s - m.bias_epoch_s;
        let tau2 = tau * tau;
        let mut u =
            g.raw - m.bias - m.bias_rate * tau - m.bias_quadratic * tau2 - m.g_sensitivity * f;
        if self.g_squared {
            u -= m.g_squared * g2_products(&f);
        }
        Rate {
            w: if self.nonlinear {
                m.rate_from(&self.kinv, &u)
            } else {
                self.kinv * u
            },
            f,
            tau,
            tau2,
        }
    }
}

/// One interval's residual and the pieces of its covariance (its Jacobian goes to the caller's
/// buffer).
struct Interval {
    r: Vector3<f64>,
    /// Predicted rotation over the interval.
    p: Matrix3<f64>,
    h: f64,
}

/// `Jr^-1(r)`, the inverse right Jacobian of SO(3) to second order (the residuals are small).
fn jr_inv(r: &Vector3<f64>) -> Matrix3<f64> {
    let k = skew(r);
    Matrix3::identity() + k * 0.5 + k * k * (1.0 / 12.0)
}

/// The rates of the most recent gyro samples: consecutive intervals share their end samples
/// and the curvature's neighbours, so each sample's rate is computed once per pass.
struct RateCache {
    index: [usize; RATE_CACHE],
    rate: [Rate; RATE_CACHE],
}

/// Slots of [`RateCache`]: more than the samples one interval touches.
const RATE_CACHE: usize = 2 * MAX_SEGMENTS;

impl RateCache {
    fn new() -> Self {
        RateCache {
            index: [usize::MAX; RATE_CACHE],
            rate: [Rate {
                w: Vector3::zeros(),
                f: Vector3::zeros(),
                tau: 0.0,
                tau2: 0.0,
            }; RATE_CACHE],
        }
    }

    fn rate(&mut self, e: &Eval<'_>, k: usize, hint: usize) -> Rate {
        let slot = k % RATE_CACHE;
        if self.index[slot] != k {
            self.index[slot] = k;
            self.rate[slot] = e.rate(k, hint);
        }
        self.rate[slot]
    }
}

/// The residual of interval `[att[a], att[a + 1]]`, or `None` if the gyro does not cover it;
/// with its Jacobian, written to `j`, if `JAC` (the passes that only need the cost, the damped
/// trial steps and the rate-noise search, skip it). `cursor` is the index of the first gyro
/// sample at or after the interval's start (advanced).
fn interval<const JAC: bool>(
    e: &Eval<'_>,
    a: usize,
    cursor: &mut usize,
    cover_cursor: &mut usize,
    cache: &mut RateCache,
    j: &mut SMatrix<f64, 3, N_PARAMS>,
) -> Option<Interval> {
    let (ta, tb) = (e.att[a].t_s, e.att[a + 1].t_s);
    let dt = e.model.time_offset_s;
    let g = e.gyro;
    // Coverage: valid, gap-free samples reaching the margin beyond [ta, tb] at the coverage's
    // offset (which holds for the model's offset while it stays within the margin of it).
    let (va, vb) = (ta - e.cover_margin, tb + e.cover_margin);
    while *cover_cursor < g.len() && g[*cover_cursor].t_s + e.cover_dt < va {
        *cover_cursor += 1;
    }
    if *cover_cursor == 0 || *cover_cursor >= g.len() {
        return None;
    }
    let vfirst = *cover_cursor - 1;
    let mut vlast = *cover_cursor;
    while vlast < g.len() && g[vlast].t_s + e.cover_dt < vb {
        vlast += 1;
    }
    if vlast >= g.len() || vlast - vfirst > MAX_SEGMENTS + e.cover_slack {
        return None;
    }
    for k in vfirst..=vlast {
        if g[k].invalid || (k > vfirst && g[k].t_s - g[k - 1].t_s > e.max_gap) {
            return None;
        }
    }
    // The gyro samples bracketing [ta, tb] on the camera clock.
    while *cursor < g.len() && g[*cursor].t_s + dt < ta {
        *cursor += 1;
    }
    if *cursor == 0 || *cursor >= g.len() {
        return None;
    }
    let first = *cursor - 1;
    let mut last = *cursor;
    while last < g.len() && g[last].t_s + dt < tb {
        last += 1;
    }
    if last >= g.len() || last - first > MAX_SEGMENTS {
        return None;
    }
    for k in first..=last {
        if g[k].invalid || (k > first && g[k].t_s - g[k - 1].t_s > e.max_gap) {
            return None;
        }
    }
    // The rate at `t` on the line through the samples at `t0` (`r0`) and `t0 + 1 / inv_span`.
    let at = |r0: &Rate, r1: &Rate, t0: f64, inv_span: f64, t: f64| -> Rate {
        r0.lerp(r1, ((t - t0) * inv_span).clamp(0.0, 1.0))
    };
    // Walk the segments between consecutive knots (the interval's ends and the gyro samples
    // inside it), composing the predicted rotation `P = E_n-1 ... E_0`. The Jacobian needs
    // `sum_s Q_s dphi_s` with `Q_s = E_n-1 ... E_s` the rotation from segment `s` to the end;
    // as `Q_s = P P_s^T` (`P_s` the product before segment `s`) it accumulates forwards,
    // `A = sum_s P_s^T dphi_s` and `J = P A`, without storing the segments.
    let mut acc = SMatrix::<f64, 3, N_PARAMS>::zeros();
    // The product as a quaternion (cheaper to compose), its matrix when needed.
    let mut pq = nalgebra::Quaternion::<f64>::identity();
    let mut t = ta;
    let mut r0 = cache.rate(e, first, a);
    let mut r1 = cache.rate(e, first + 1, a);
    // The neighbours of the current pair, for the rate's curvature.
    let mut rm = (first >= 1).then(|| cache.rate(e, first - 1, a));
    let mut k = first;
    let (t0, t1) = (g[k].t_s + dt, g[k + 1].t_s + dt);
    let w_start = at(&r0, &r1, t0, 1.0 / (t1 - t0), ta).w;
    let mut w_end = w_start;
    let mut segments = 0;
    while t < tb {
        let (t0k, t1k) = (g[k].t_s + dt, g[k + 1].t_s + dt);
        let t1 = t1k.min(tb);
        let h = t1 - t;
        let rp = (k + 2 < g.len()).then(|| cache.rate(e, k + 2, a));
        if h > 0.0 {
            let hh = t1k - t0k;
            let inv_span = 1.0 / hh;
            let mid = at(&r0, &r1, t0k, inv_span, 0.5 * (t + t1));
            let w0 = at(&r0, &r1, t0k, inv_span, t).w;
            let w1 = at(&r0, &r1, t0k, inv_span, t1).w;
            // The samples are of the rate at instants: the straight line between two of them
            // misses the rate's curvature, `w = line + w'' (u (u - H)) / 2` (`u` from the
            // first sample, `H` apart), whose mean over a sinusoid's period scales the rate by
            // `1 - (omega H)^2 / 12`: a scale-factor error of ppm. `w''` from the second
            // differences of the neighbouring samples corrects it (its derivative with
            // respect to the parameters is of that relative size and left out).
            let curvature = match (&rm, &rp) {
                (Some(wm), Some(wp)) => (wp.w - r1.w - r0.w + wm.w) / (2.0 * hh * hh),
                _ => Vector3::zeros(),
            };
            let (ua, ub) = (t - t0k, t1 - t0k);
            let mean_q =
                ((ub * ub * ub - ua * ua * ua) / 3.0 - hh * (ub * ub - ua * ua) / 2.0) / (ub - ua);
            // The segment's rotation vector with the two-sample coning correction (Bortz):
            // for a rate linear over the segment it is h w_mid + h^2 / 12 w0 x w1; without it
            // the midpoint rule's error, systematic along w x dw/dt, biases the scale factors
            // by ppm. Its derivative is of second order and left out of the Jacobian.
            let phi = (mid.w + curvature * (0.5 * mean_q)) * h + w0.cross(&w1) * (h * h / 12.0);
            if JAC {
                // dphi/dtheta = -h K^-1 [w (x) I, I, f (x) I, tau I, tau^2 I]: with
                // `c = -h P_s^T K^-1`, the column of K_mn is `c_m w_n`, of b_m `c_m`, of G_mn
                // `c_m f_n`, of the drift's `c_m tau` and `c_m tau^2`.
                // On the columns' flat storage (three values each, column-major): views
                // per column would cost more than the additions. The drift's columns only
                // when the drift is estimated.
                let c = quaternion_matrix(&pq).transpose() * e.kinv * (-h);
                let drift = e.normal_params > bias_rate_index(0);
                let rate_terms = e.normal_params > asymmetry_index(0);
                let g2 = e.normal_params > g2_index(0, 0);
                let q = if g2 {
                    g2_products(&mid.f)
                } else {
                    SVector::zeros()
                };
                let a = acc.as_mut_slice();
                let mut add = |col: usize, cm: &[f64], x: f64| {
                    for (v, c) in a[3 * col..3 * col + 3].iter_mut().zip(cm) {
                        *v += c * x;
                    }
                };
                for m in 0..3 {
                    let cm = &c.as_slice()[3 * m..3 * m + 3];
                    for n in 0..3 {
                        add(k_index(m, n), cm, mid.w[n]);
                        add(g_index(m, n), cm, mid.f[n]);
                    }
                    add(bias_index(m), cm, 1.0);
                    if drift {
                        add(bias_rate_index(m), cm, mid.tau);
                        add(bias_quadratic_index(m), cm, mid.tau2);
                    }
                    // The output's terms in body rate `m` alone: `|w_m|`, `w_m^2`, `w_m^3`.
                    if rate_terms {
                        let x = mid.w[m];
                        add(asymmetry_index(m), cm, abs(x));
                        add(nonlinearity_quadratic_index(m), cm, x * x);
                        add(nonlinearity_cubic_index(m), cm, x * x * x);
                    }
                    if g2 {
                        for (p, qp) in q.iter().enumerate() {
                            add(g2_index(m, p), cm, *qp);
                        }
                    }
                }
            }
            pq = exp_so3_quaternion(&(-phi)) * pq;
            segments += 1;
            w_end = w1;
        }
        t = t1;
        if t < tb {
            k += 1;
            rm = Some(r0);
            r0 = r1;
            r1 = rp?;
        }
    }
    if segments == 0 {
        return None;
    }
    let p = quaternion_matrix(&pq);
    let meas = e.att[a + 1].matrix * e.att[a].matrix.transpose();
    let r = log_so3(&(meas * p.transpose()));
    if JAC {
        let jri = jr_inv(&r);
        (jri * p).mul_to(&acc, j);
        let djdt = -(jri * (w_end - p * w_start));
        j.set_column(TIME_OFFSET_INDEX, &djdt);
    }
    Some(Interval { r, p, h: tb - ta })
}

/// Totals of one pass over the intervals.
struct Pass {
    h: SMatrix<f64, N_PARAMS, N_PARAMS>,
    g: SVector<f64, N_PARAMS>,
    chi2: f64,
    intervals: usize,
    skipped: usize,
    /// Sum of the squared raw residuals (rad^2).
    sum_r2: f64,
    /// Sums over the intervals of the attitude's variance per residual component (a third of
    /// the trace of its covariance, rad^2) and of the interval lengths (s): the scales that
    /// start the rate-noise search.
    sum_att_var: f64,
    sum_h: f64,
    /// Sum over the chains of unbroken intervals of `N (N + 2) / 6` for a chain of `N`: the
    /// trace of the inverse of the attitude-only chain covariance, in units of the attitude's
    /// variance (per residual component).
    chain_trace: f64,
}

/// Intervals per chain segment. The block Cholesky runs along the chain of intervals, which is
/// sequential; cutting the chain every `CHAIN_CHUNK` intervals (dropping one interval's
/// correlation with its predecessor, a 1/16384 part of the information) lets the chunks run on
/// separate threads. The cuts depend on the data alone, never on the executor or its number of
/// threads, so the result is the same on any machine.
pub const CHAIN_CHUNK: usize = 16384;

impl Pass {
    fn new() -> Self {
        Pass {
            h: SMatrix::zeros(),
            g: SVector::zeros(),
            chi2: 0.0,
            intervals: 0,
            skipped: 0,
            sum_r2: 0.0,
            sum_att_var: 0.0,
            sum_h: 0.0,
            chain_trace: 0.0,
        }
    }

    fn add(&mut self, o: &Pass) {
        self.h += o.h;
        self.g += o.g;
        self.chi2 += o.chi2;
        self.intervals += o.intervals;
        self.skipped += o.skipped;
        self.sum_r2 += o.sum_r2;
        self.sum_att_var += o.sum_att_var;
        self.sum_h += o.sum_h;
        self.chain_trace += o.chain_trace;
    }
}

/// One pass over every interval, chunk by chunk ([`CHAIN_CHUNK`]): the chunks are `jobs`'s
/// (on several threads if its executor has them), their totals added in chunk order whoever
/// ran them, so the result does not depend on the executor.
fn pass<const JAC: bool, J: Jobs>(e: &Eval<'_>, q_psd: f64, max_interval: f64, jobs: &J) -> Pass {
    let n = e.att.len().saturating_sub(1);
    let chunks = n.div_ceil(CHAIN_CHUNK).max(1);
    let chunk = |c: usize| {
        // Stopped: the pass is cut short, and the fit returns its error before using it.
        if jobs.stop_requested() {
            return Pass::new();
        }
        let a0 = c * CHAIN_CHUNK;
        pass_chunk::<JAC>(
            e,
            q_psd,
            max_interval,
            a0,
            (a0 + CHAIN_CHUNK).min(n),
            &mut |_, _, _| {},
            None,
        )
    };
    let mut out = Pass::new();
    jobs.run(chunks, chunk, |p| out.add(&p));
    out
}

/// Streams the intervals `a0..a1` as one chain: whitens each residual against the
/// block-tridiagonal covariance and accumulates the normal equations (if `JAC`; otherwise only
/// the cost); `visit` sees every interval's raw residual; with `scores` (and `JAC`), each
/// interval's score is also added to them.
fn pass_chunk<const JAC: bool>(
    e: &Eval<'_>,
    q_psd: f64,
    max_interval: f64,
    a0: usize,
    a1: usize,
    visit: &mut dyn FnMut(f64, &Vector3<f64>, f64),
    mut scores: Option<&mut ScoreLags>,
) -> Pass {
    let mut out = Pass::new();
    let mut cache = RateCache::new();
    let (ta, dt) = (e.att[a0].t_s, e.model.time_offset_s);
    let mut cursor = e.gyro.partition_point(|g| g.t_s + dt < ta);
    let mut cover_cursor = e
        .gyro
        .partition_point(|g| g.t_s + e.cover_dt < ta - e.cover_margin);
    // The previous interval in the chain: the inverse of its Cholesky block and its whitened
    // residual; its whitened Jacobian is `zj[1 - cur]` (with `JAC`). The Jacobians stay in
    // these buffers, written in place: moving 3 x 28 matrices around costs as much as the
    // arithmetic on them.
    let mut prev: Option<(Matrix3<f64>, Vector3<f64>)> = None;
    let mut jz = SMatrix::<f64, 3, N_PARAMS>::zeros();
    let mut zjs = [SMatrix::<f64, 3, N_PARAMS>::zeros(); 2];
    let mut cur = 0;
    // Length of the current chain of unbroken intervals.
    let mut run = 0usize;
    let mut rows = [[0.0; N_PARAMS]; 3];
    let chain_end = |run: &mut usize, out: &mut Pass| {
        let n = *run as f64;
        out.chain_trace += n * (n + 2.0) / 6.0;
        *run = 0;
    };
    for a in a0..a1 {
        let span = e.att[a + 1].t_s - e.att[a].t_s;
        let iv = if span <= max_interval {
            interval::<JAC>(e, a, &mut cursor, &mut cover_cursor, &mut cache, &mut jz)
        } else {
            None
        };
        let Some(iv) = iv else {
            out.skipped += 1;
            prev = None;
            chain_end(&mut run, &mut out);
            continue;
        };
        let ca = e.att[a].covariance;
        let cb = e.att[a + 1].covariance;
        let att_part = cb + iv.p * ca * iv.p.transpose();
        let d = att_part + Matrix3::identity() * (q_psd * iv.h);
        // cov(r_prev, r_this) = -C_a P^T, so the block of the Cholesky factor below the
        // previous one is L = O^T L_prev^-T with O^T = -P C_a; it removes from this residual
        // what the previous one already explained.
        let (mut rz, mut dd) = (iv.r, d);
        if let Some((lpinv, zp)) = &prev {
            let l = -(iv.p * ca) * lpinv.transpose();
            dd -= l * l.transpose();
            rz -= l * zp;
            if JAC {
                jz.gemm(-1.0, &l, &zjs[1 - cur], 1.0);
            }
        }
        let Some(ch) = dd.cholesky() else {
            out.skipped += 1;
            prev = None;
            chain_end(&mut run, &mut out);
            continue;
        };
        let l = ch.l();
        let Some(linv) = l.try_inverse() else {
            out.skipped += 1;
            prev = None;
            chain_end(&mut run, &mut out);
            continue;
        };
        let z = linv * rz;
        if JAC {
            linv.mul_to(&jz, &mut zjs[cur]);
            let zj = &zjs[cur];
            // `zj^T zj` column by column from the rows of `zj`: contiguous loops the compiler
            // vectorises, several times faster than the upper triangle's short dot products.
            // Each element is the same three products summed in the same order as its mirror,
            // so the result is exactly symmetric.
            // Only parameters `0..normal_params`: the rest are fixed.
            let np = e.normal_params;
            // The rows, from the column-major storage, into a buffer kept across intervals
            // (building fresh arrays copies them once more).
            for (c, col) in zj.as_slice().chunks_exact(3).take(np).enumerate() {
                for m in 0..3 {
                    rows[m][c] = col[m];
                }
            }
            let (r0, r1, r2) = (&rows[0][..np], &rows[1][..np], &rows[2][..np]);
            let h = out.h.as_mut_slice();
            for c in 0..np {
                let (a0, a1, a2) = (r0[c], r1[c], r2[c]);
                out.g[c] += a0 * z[0] + a1 * z[1] + a2 * z[2];
                let col = &mut h[c * N_PARAMS..c * N_PARAMS + np];
                for (((v, x0), x1), x2) in col.iter_mut().zip(r0).zip(r1).zip(r2) {
                    *v += x0 * a0 + x1 * a1 + x2 * a2;
                }
            }
            if let Some(sc) = scores.as_deref_mut() {
                let mut g = [0.0; N_PARAMS];
                for (c, v) in g[..np].iter_mut().enumerate() {
                    *v = r0[c] * z[0] + r1[c] * z[1] + r2[c] * z[2];
                }
                sc.add(&g, np);
            }
        }
        out.chi2 += z.norm_squared();
        out.intervals += 1;
        out.sum_r2 += iv.r.norm_squared();
        out.sum_att_var += att_part.trace() / 3.0;
        out.sum_h += iv.h;
        visit(0.5 * (e.att[a].t_s + e.att[a + 1].t_s), &iv.r, iv.h);
        prev = Some((linv, z));
        cur = 1 - cur;
        run += 1;
    }
    chain_end(&mut run, &mut out);
    out
}

/// The clock offset placed finely within `+-range` of the start's: the shift maximising the
/// correlation of the attitude's rate magnitude with the corrected gyro's (`K` and the bias from
/// the start), on a grid of half the finer stream's sample period.
fn refine_offset<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    range: f64,
    jobs: &J,
) -> f64 {
    let n = att.len() - 1;
    let kinv = model.k.try_inverse().unwrap_or_else(Matrix3::identity);
    let period = (gyro[gyro.len() - 1].t_s - gyro[0].t_s) / (gyro.len() - 1) as f64;
    let cam = (att[n].t_s - att[0].t_s) / n as f64;
    // Each grid node costs a pass over the intervals, so the grid is capped at
    // `MAX_GRID_STEPS` nodes a side: for sampling far finer than the range (or timestamps a
    // few ulps apart) the nodes are spread instead of multiplied.
    let mut fine = 0.5 * period.min(cam);
    let mut steps = libm::ceil(range / fine);
    if !(steps <= MAX_GRID_STEPS) {
        steps = MAX_GRID_STEPS;
        fine = range / MAX_GRID_STEPS;
    }
    best_correlation(
        att,
        gyro,
        period,
        &kinv,
        model,
        model.time_offset_s,
        fine,
        steps as i64,
        jobs,
    )
}

/// Most nodes on either side of the centre of the fine clock-offset search's grid.
const MAX_GRID_STEPS: f64 = 512.0;

/// Most intervals the coarse clock-offset search correlates at one offset (a little under
/// three minutes of a 200 Hz attitude).
const CORRELATION_INTERVALS: usize = 32_768;

/// The offset among `centre + s step` (`|s| <= steps`) with the largest correlation of the
/// rate magnitudes (`period`: the gyro's mean sample period).
#[allow(clippy::too_many_arguments)]
fn best_correlation<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    period: f64,
    kinv: &Matrix3<f64>,
    model: &GyroModel,
    centre: f64,
    step: f64,
    steps: i64,
    jobs: &J,
) -> f64 {
    let n = att.len() - 1;
    let mid = |j: usize| 0.5 * (att[j].t_s + att[j + 1].t_s);
    // The sine of the interval's rotation angle, half the norm of the skew part: the angle to
    // a part in 1e4 at these rates, plenty to place a correlation peak, without an arctangent.
    let mag = |j: usize| {
        let r = att[j + 1].matrix * att[j].matrix.transpose();
        let v = Vector3::new(
            r[(2, 1)] - r[(1, 2)],
            r[(0, 2)] - r[(2, 0)],
            r[(1, 0)] - r[(0, 1)],
        );
        0.5 * v.norm() / (att[j + 1].t_s - att[j].t_s)
    };
    let gmag = |k: usize| (kinv * (gyro[k].raw - model.bias)).norm();
    // Every `stride`-th interval: at most `CORRELATION_INTERVALS` per offset. The peak is as
    // wide as the motion's time scale, so a long recording places it no better with all its
    // intervals, while each offset would cost a pass over them.
    let stride = n.div_ceil(CORRELATION_INTERVALS).max(1);
    // The correlation at offset `centre + s step`, if enough intervals overlap.
    let correlation = |s: i64| -> Option<f64> {
        if jobs.stop_requested() {
            return None;
        }
        let off = centre + s as f64 * step;
        // Pearson correlation over the overlap.
        let (mut sx, mut sy, mut sxx, mut syy, mut sxy, mut cnt) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let mut k = 0;
        for j in (0..n).step_by(stride) {
            let t = mid(j) - off; // gyro clock
            // The last sample before `t`: a jump by the mean period from the previous one,
            // then a search back over the jump if it overshot (a gap) or steps on. Skipped
            // intervals put it many samples on, and a search touching samples all the way
            // there would miss the cache at each of them.
            if gyro[k].t_s < t {
                let jump = (t - gyro[k].t_s) / period;
                let mut g = if jump < (gyro.len() - k) as f64 {
                    k + jump as usize
                } else {
                    gyro.len() - 1
                };
                if gyro[g].t_s >= t {
                    g = k + gyro[k + 1..=g].partition_point(|s| s.t_s < t);
                }
                while g + 1 < gyro.len() && gyro[g + 1].t_s < t {
                    g += 1;
                }
                k = g;
            }
            if k + 1 >= gyro.len() || gyro[k].t_s > t {
                continue;
            }
            let u = (t - gyro[k].t_s) / (gyro[k + 1].t_s - gyro[k].t_s);
            let y = gmag(k) * (1.0 - u) + gmag(k + 1) * u;
            let x = mag(j);
            sx += x;
            sy += y;
            sxx += x * x;
            syy += y * y;
            sxy += x * y;
            cnt += 1.0;
        }
        if cnt < 10.0 {
            return None;
        }
        let cov = sxy - sx * sy / cnt;
        let den = sqrt((sxx - sx * sx / cnt) * (syy - sy * sy / cnt));
        Some(if den > 0.0 { cov / den } else { 0.0 })
    };
    // The offsets are independent: one job each, their correlations taken in order of the
    // offset by the serial loop's rule (the first offset with the largest correlation is kept
    // unless a later one is strictly larger; a correlation that is not a number is never the
    // best), so the choice does not depend on who ran the jobs.
    let mut best: Option<(i64, f64)> = None;
    let mut s = -steps;
    jobs.run(
        (2 * steps + 1) as usize,
        |i| correlation(i as i64 - steps),
        |c| {
            if let Some(c) = c
                && c > best.map_or(f64::NEG_INFINITY, |(_, b)| b)
            {
                best = Some((s, c));
            }
            s += 1;
        },
    );
    best.map_or(centre, |(s, _)| centre + s as f64 * step)
}

/// The change of chi-square below which Gauss-Newton has converged: a hundredth of a standard
/// deviation along any direction.
const CONVERGED_CHI2: f64 = 1e-4;

/// Runs Gauss-Newton (with damping) from `model`; returns the model, the last pass and the
/// iterations. Each trial step's pass carries its normal equations: near the solution almost
/// every step is accepted, and the accepted step's pass is then the next iteration's (one pass
/// per iteration instead of a pass for the step's cost and another for its derivatives), but
/// for the last step, whose pass needs only its cost.
fn solve<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    mut model: GyroModel,
    q_psd: f64,
    o: &GyroFitOptions,
    jobs: &J,
) -> Result<(GyroModel, Pass, u32), GyroError> {
    // Coverage decided at the start's offset until the estimate moves by half the margin.
    let mut cover = model.time_offset_s;
    let eval = |m: GyroModel, cover: f64| Eval::new(att, gyro, m, o).covered_at(cover);
    let need = o.terms.count().div_ceil(3) + 2;
    // An added multiple of the (Jacobi-scaled) identity.
    let mut damping = Damping {
        max_trials: 10,
        ..Damping::new(1e-6, 1e-12)
    };
    let mut last_step = f64::INFINITY;
    let mut cur = pass::<true, J>(&eval(model, cover), q_psd, o.max_interval_s, jobs);
    for it in 1..=o.max_iterations {
        if jobs.stop_requested() {
            return Err(GyroError::Stopped);
        }
        if cur.intervals < need {
            return Err(GyroError::TooFewIntervals {
                intervals: cur.intervals,
                need,
            });
        }
        // Fixed parameters: identity rows, zero gradient.
        let h = mask_fixed(&cur.h, &o.terms);
        let mut g = cur.g;
        for p in (0..N_PARAMS).filter(|&p| !o.terms.free(p)) {
            g[p] = 0.0;
        }
        check_observable(&h, &o.terms)?;
        let (s, hs) = jacobi_scaled(&h);
        let gs = SVector::<f64, N_PARAMS>::from_fn(|i, _| g[i] * s[i]);
        let accepted = damping.try_steps(|lambda| {
            let damped = hs + SMatrix::<f64, N_PARAMS, N_PARAMS>::identity() * lambda;
            let ch = damped.cholesky()?;
            let dxs = -ch.solve(&gs);
            let dx = SVector::<f64, N_PARAMS>::from_fn(|i, _| dxs[i] * s[i]);
            let trial = GyroModel::from_vector(&(model.to_vector() + dx), model.bias_epoch_s);
            trial.k.try_inverse()?;
            // The decrease of the chi-square the linearised model predicts for the step
            // (`|z + J dx|^2`). Below the convergence threshold the step should be the last:
            // its pass then needs only the cost, and the normal matrix just computed is the
            // solution's to rounding (the step is far below the estimate's uncertainty).
            let predicted = -(2.0 * gs.dot(&dxs) + dxs.dot(&(hs * dxs)));
            let last = predicted < CONVERGED_CHI2;
            let tp = if last {
                pass::<false, J>(&eval(trial, cover), q_psd, o.max_interval_s, jobs)
            } else {
                pass::<true, J>(&eval(trial, cover), q_psd, o.max_interval_s, jobs)
            };
            (tp.intervals >= cur.intervals && tp.chi2 <= cur.chi2 * (1.0 + 1e-12)).then_some((
                trial,
                tp,
                last,
                dxs.norm(),
            ))
        });
        let Some((trial, tp, cost_only, step)) = accepted else {
            return Ok((model, cur, it));
        };
        model = trial;
        last_step = if cur.chi2 - tp.chi2 < CONVERGED_CHI2 {
            0.0
        } else {
            step
        };
        let converged = last_step < 1e-6;
        cur = match (cost_only, converged) {
            // The cost and counts are the new point's, the normal equations the last ones.
            (true, true) if tp.intervals == cur.intervals => Pass {
                h: cur.h,
                g: cur.g,
                ..tp
            },
            (true, _) => pass::<true, J>(&eval(model, cover), q_psd, o.max_interval_s, jobs),
            (false, _) => tp,
        };
        if converged {
            // The last step moved the estimate by far less than its standard deviation.
            return Ok((model, cur, it));
        }
        let margin = eval(model, cover).cover_margin;
        if abs(model.time_offset_s - cover) > 0.5 * margin {
            cover = model.time_offset_s;
            cur = pass::<true, J>(&eval(model, cover), q_psd, o.max_interval_s, jobs);
        }
    }
    Err(GyroError::NotConverged {
        iterations: o.max_iterations,
        step: last_step,
    })
}

/// The normal matrix with the fixed parameters' rows and columns replaced by the identity's, so
/// that it can be factored and their steps are zero.
fn mask_fixed(
    h: &SMatrix<f64, N_PARAMS, N_PARAMS>,
    terms: &Terms,
) -> SMatrix<f64, N_PARAMS, N_PARAMS> {
    let mut h = *h;
    for p in (0..N_PARAMS).filter(|&p| !terms.free(p)) {
        for q in 0..N_PARAMS {
            h[(p, q)] = 0.0;
            h[(q, p)] = 0.0;
        }
        h[(p, p)] = 1.0;
    }
    h
}

/// Jacobi scaling `s_i = 1 / sqrt(h_ii)` and the scaled matrix `S H S` (parameters of very
/// different units: ppm, microseconds, deg/h).
fn jacobi_scaled(
    h: &SMatrix<f64, N_PARAMS, N_PARAMS>,
) -> (SVector<f64, N_PARAMS>, SMatrix<f64, N_PARAMS, N_PARAMS>) {
    let s = SVector::<f64, N_PARAMS>::from_fn(|i, _| 1.0 / sqrt(h[(i, i)].max(1e-300)));
    let hs = SMatrix::<f64, N_PARAMS, N_PARAMS>::from_fn(|i, j| h[(i, j)] * s[i] * s[j]);
    (s, hs)
}

/// Refuses a normal matrix in which a free parameter has (almost) no information beyond the
/// others: the motion does not excite it.
fn check_observable(h: &SMatrix<f64, N_PARAMS, N_PARAMS>, terms: &Terms) -> Result<(), GyroError> {
    let (_, hs) = jacobi_scaled(h);
    // Exactly collinear columns (a rate of one sign makes the asymmetry the scale factor) fail
    // the factorisation; a ridge far below the threshold then tells which parameters share
    // the degeneracy.
    let inv = hs
        .cholesky()
        .or_else(|| (hs + SMatrix::<f64, N_PARAMS, N_PARAMS>::identity() * 1e-14).cholesky());
    let Some(inv) = inv.map(|c| c.inverse()) else {
        let p = (0..N_PARAMS)
            .filter(|&p| terms.free(p))
            .min_by(|&a, &b| h[(a, a)].total_cmp(&h[(b, b)]))
            .unwrap_or(0);
        return Err(GyroError::NotObservable {
            parameter: PARAMETER_NAMES[p],
            relative: 0.0,
        });
    };
    // 1 / inv_ii is the fraction of a parameter's information left after the others. The
    // last such parameter is named: the opt-in terms come last, and leaving one out is the
    // likelier cure than leaving out K or the bias.
    for p in (0..N_PARAMS).rev().filter(|&p| terms.free(p)) {
        let rel = 1.0 / inv[(p, p)];
        if !(rel > 1e-12) {
            return Err(GyroError::NotObservable {
                parameter: PARAMETER_NAMES[p],
                relative: rel,
            });
        }
    }
    Ok(())
}

/// What a rate-noise search found: the PSD (rad^2/s), its kind and the chi-square without rate
/// noise over its degrees of freedom.
struct RateNoiseSearch {
    q: f64,
    kind: RateNoise,
    chi2_0_dof: f64,
}

/// The rate-noise PSD `q` (rad^2/s) at which the whitened chi-square of `model` equals its
/// degrees of freedom. Per interval the gyro's noise is far below the attitude's, but it
/// accumulates like a random walk along the chain of intervals while the attitude's does not,
/// so the chi-square of the whole chain fixes it. The chi-square falls smoothly as `q` grows;
/// each evaluation is a pass over the whole recording (the cost only), so the search spares
/// them: it starts at `guess` (the previous search's answer, a refit ago) or else at what the
/// chi-square without rate noise implies for chains of attitude differences, steps towards the
/// root by secants until it is bracketed, and closes the bracket by regula falsi (Illinois) on
/// `ln(chi2 / dof)` against `log10 q`. Typically three to five passes from no guess, one or two
/// from a guess.
fn rate_noise<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    o: &GyroFitOptions,
    guess: Option<&RateNoiseSearch>,
    jobs: &J,
) -> RateNoiseSearch {
    let e = Eval::new(att, gyro, *model, o);
    const LOWEST: f64 = -24.0;
    const HIGHEST: f64 = 0.0;
    let dof_of = |p: &Pass| (3 * p.intervals).saturating_sub(o.terms.count()).max(1) as f64;
    let done = |x: Option<f64>, kind: RateNoise, chi2_0_dof: f64| RateNoiseSearch {
        q: x.map_or(0.0, |x| libm::pow(10.0, x)),
        kind,
        chi2_0_dof,
    };
    // The chi-square's standard deviation is sqrt(2 dof). Unless the chi-square without rate
    // noise exceeds its degrees of freedom by two of them, the rate noise is not detected:
    // the fit then seeks its upper bound, the rate noise at which the chi-square would lie two
    // standard deviations below what it should (or below its value without rate noise, if
    // that is lower still). An estimate from an undetected noise would be as likely far too
    // small as right, and with it the uncertainties. When the previous search (the model then
    // a refit away from this one) found the chi-square without rate noise over ten times that
    // far above, the pass that would tell again is spared: a refit moves it by far less.
    let spared = guess.is_some_and(|g| {
        let n = (3 * att.len()) as f64;
        g.kind == RateNoise::Estimated && (g.chi2_0_dof - 1.0) * n > 10.0 * 2.0 * sqrt(2.0 * n)
    });
    let (p0, chi2_0_dof, level, kind) = match guess {
        Some(g) if spared => (None, g.chi2_0_dof, 0.0, RateNoise::Estimated),
        _ => {
            let p0 = pass::<false, J>(&e, libm::pow(10.0, LOWEST), o.max_interval_s, jobs);
            let (chi2_0, dof) = (p0.chi2, dof_of(&p0));
            let two_sd = 2.0 * sqrt(2.0 * dof);
            let (level, kind) = if chi2_0 <= dof + two_sd {
                let bound = chi2_0.min(dof) - two_sd;
                if !(bound > 0.0) {
                    // Too few intervals for even a bound.
                    return done(None, RateNoise::UpperBound, chi2_0 / dof);
                }
                (libm::log(bound / dof), RateNoise::UpperBound)
            } else {
                (0.0, RateNoise::Estimated)
            };
            (Some(p0), chi2_0 / dof, level, kind)
        }
    };
    let f = |x: f64| {
        let p = pass::<false, J>(&e, libm::pow(10.0, x), o.max_interval_s, jobs);
        libm::log(p.chi2 / dof_of(&p)) - level
    };
    let f_lowest = libm::log(chi2_0_dof) - level;
    if !(f_lowest > 0.0) {
        return done(None, kind, chi2_0_dof);
    }
    // The start and the first step. Without a guess, from the pass without rate noise: with
    // `s` the attitude's variance, `h` the interval and chains of `N` intervals whose
    // residuals are attitude differences (covariance `s` times the second-difference matrix),
    // a rate noise `q` adds `q h` times the trace of its inverse, `N (N + 2) / 6` per chain
    // and component, to the chi-square: the excess gives `q`. For the upper bound (no rate
    // noise), the chi-square falls below its degrees of freedom by the share of the chain's
    // spectrum below `q h`, about `3/2 n sqrt(q h / s)` over `n` intervals.
    let (x0, step) = match (guess, &p0) {
        (Some(g), _) if g.q > 0.0 => (libm::log10(g.q), 0.02),
        (_, Some(p0)) => {
            let n = p0.intervals.max(1) as f64;
            let (s, h) = (0.5 * p0.sum_att_var / n, p0.sum_h / n);
            let dof = dof_of(p0);
            let q = match kind {
                RateNoise::Estimated => s / h * (p0.chi2 - dof) / (3.0 * p0.chain_trace.max(1.0)),
                _ => {
                    let r = 2.0 * dof * (1.0 - libm::exp(level)) / (3.0 * n);
                    s / h * r * r
                }
            };
            (if q > 0.0 { libm::log10(q) } else { LOWEST }, 0.1)
        }
        // Spared only with a guess of zero: from the floor.
        _ => (LOWEST, 0.1),
    };
    let x0 = x0.clamp(LOWEST, HIGHEST);
    let f0 = if x0 == LOWEST { f_lowest } else { f(x0) };
    // 1e-5 in ln(chi2/dof) is far below the chi-square's own scatter.
    const TOLERANCE: f64 = 1e-5;
    if abs(f0) < TOLERANCE {
        return done(Some(x0), kind, chi2_0_dof);
    }
    // A bracket [lo, hi] with f(lo) > 0 >= f(hi): from the start, secant steps towards the
    // root (f falls as q grows), a fifth past where the secant puts it so that they cross it,
    // and between a quarter and eight times the last stride.
    let (mut lo, mut flo, mut hi, mut fhi);
    let (mut x, mut fx) = (x0, f0);
    let mut stride = if fx > 0.0 { step } else { -step };
    loop {
        // Stopped, the passes are cut short and `f` means nothing: the fit returns its error.
        if jobs.stop_requested() || !fx.is_finite() {
            return done(None, kind, chi2_0_dof);
        }
        let xn = (x + stride).clamp(LOWEST, HIGHEST);
        let fxn = if xn == LOWEST { f_lowest } else { f(xn) };
        if abs(fxn) < TOLERANCE {
            return done(Some(xn), kind, chi2_0_dof);
        }
        if (fx > 0.0) != (fxn > 0.0) {
            (lo, flo, hi, fhi) = if fx > 0.0 {
                (x, fx, xn, fxn)
            } else {
                (xn, fxn, x, fx)
            };
            break;
        }
        if xn == HIGHEST && fxn > 0.0 {
            return done(Some(HIGHEST), kind, chi2_0_dof);
        }
        if xn == LOWEST {
            // f(LOWEST) > 0 and f(x) <= 0 were bracketing: unreachable; answer the floor.
            return done(None, kind, chi2_0_dof);
        }
        let secant = if fxn != fx {
            -fxn * (xn - x) / (fxn - fx)
        } else {
            f64::INFINITY
        };
        stride *= (1.2 * secant / stride).clamp(0.25, 8.0);
        (x, fx) = (xn, fxn);
    }
    let mut side = 0;
    for _ in 0..60 {
        if jobs.stop_requested() {
            return done(None, kind, chi2_0_dof);
        }
        let x = (lo * fhi - hi * flo) / (fhi - flo);
        let fx = f(x);
        // A bracket of 1e-4 decades is 0.023 % in q.
        if abs(fx) < TOLERANCE || hi - lo < 1e-4 {
            return done(Some(x), kind, chi2_0_dof);
        }
        if fx > 0.0 {
            lo = x;
            flo = fx;
            if side == 1 {
                fhi *= 0.5;
            }
            side = 1;
        } else {
            hi = x;
            fhi = fx;
            if side == -1 {
                flo *= 0.5;
            }
            side = -1;
        }
    }
    done(Some(0.5 * (lo + hi)), kind, chi2_0_dof)
}

/// Calibrates the gyro against the attitude (see the module documentation), on the calling
/// thread. The same bits as [`calibrate_gyro_with`] with any executor. Needs `alloc`: the
/// start's search over every clock offset holds both streams on a grid.
#[cfg(feature = "alloc")]
pub fn calibrate_gyro(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    options: &GyroFitOptions,
) -> Result<GyroFit, GyroError> {
    fit(att, gyro, options, &Inline)
}

/// [`calibrate_gyro`] with its passes over the recording (chunks of [`CHAIN_CHUNK`] intervals)
/// and its coarse clock-offset search (one job per candidate offset) run by `executor`, for
/// instance on a thread pool. The jobs' results are combined in index order, so the fit is
/// the same bits whatever the executor and its number of threads.
#[cfg(feature = "alloc")]
pub fn calibrate_gyro_with(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    options: &GyroFitOptions,
    executor: &impl Executor,
) -> Result<GyroFit, GyroError> {
    fit(att, gyro, options, &Mapped(executor))
}

#[cfg(feature = "alloc")]
fn fit<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    options: &GyroFitOptions,
    jobs: &J,
) -> Result<GyroFit, GyroError> {
    validate(att, gyro, options)?;
    if att.len() < 3 || gyro.len() < 3 {
        return Err(GyroError::TooFewIntervals {
            intervals: att.len().saturating_sub(1),
            need: 2,
        });
    }
    let searched = options.terms.time_offset && options.max_time_offset_s != Some(0.0);
    let mut model = options.initial;
    if searched || options.linear_start {
        model = start::start(att, gyro, options, jobs)?;
    }
    let coarse = searched.then_some(model.time_offset_s);
    // The drift polynomial about mid-recording (gyro clock), where the bias and the drift rate
    // are uncorrelated.
    let mid = 0.5 * (att[0].t_s + att[att.len() - 1].t_s) - model.time_offset_s;
    let model = model.with_bias_epoch(mid);
    // With the rate noise given, one fit. Otherwise a first fit with a negligible rate noise,
    // then the rate noise that makes the whitened chi-square equal its degrees of freedom, the
    // fit again with it, and so on until the rate noise settles. On a long recording the first
    // fit, whose weights are rough anyway, runs on the first chain chunk alone: it starts the
    // full fit so close to the answer that two or three iterations finish it (if that chunk
    // cannot determine the model, the first fit uses everything).
    let Some(q_given) = options.rate_noise_psd else {
        let head = &att[..att.len().min(CHAIN_CHUNK + 1)];
        let first = if head.len() < att.len() {
            solve(head, gyro, model, 1e-16, options, jobs).ok()
        } else {
            None
        };
        // The first rate-noise search on the data of the first fit (the head's, on a long
        // recording: a start for the search over everything, which follows the full fit).
        let (m, mut iterations, first_att) = match first {
            Some((m, _, it)) => (m, it, head),
            None => {
                let (m, _, it) = solve(att, gyro, model, 1e-16, options, jobs)?;
                (m, it, att)
            }
        };
        let mut search = rate_noise(first_att, gyro, &m, options, None, jobs);
        let (mut m, mut last, it) = solve(att, gyro, m, search.q, options, jobs)?;
        iterations += it;
        let mut q = search.q;
        for _ in 0..2 {
            search = rate_noise(att, gyro, &m, options, Some(&search), jobs);
            // Refitting no longer moves `q` (1 %, far inside its own uncertainty): the fit at
            // the current `q` is the answer.
            if search.q == q || abs(libm::log(search.q / q)) < 0.01 {
                break;
            }
            q = search.q;
            let (m2, l2, it) = solve(att, gyro, m, q, options, jobs)?;
            m = m2;
            last = l2;
            iterations += it;
        }
        let mut fit = finish(m, &last, (q, search.kind), iterations, coarse, options)?;
        // The linear regime is the model's: checked along its own covariance, before the
        // residuals' autocorrelation grows it.
        fit.linearity = Some(linearity(att, gyro, &fit, options, jobs));
        fit.range = Some(motion_range(att, gyro, &fit.model, options));
        let fit = with_autocorrelation(att, gyro, fit, options, jobs);
        return stopped_or(fit, jobs);
    };
    let (m, last, iterations) = solve(att, gyro, model, q_given, options, jobs)?;
    let mut fit = finish(
        m,
        &last,
        (q_given, RateNoise::Given),
        iterations,
        coarse,
        options,
    )?;
    fit.linearity = Some(linearity(att, gyro, &fit, options, jobs));
    fit.range = Some(motion_range(att, gyro, &fit.model, options));
    let fit = with_autocorrelation(att, gyro, fit, options, jobs);
    stopped_or(fit, jobs)
}

/// The fit, unless a stop was requested: then a pass may have been cut short.
#[cfg(feature = "alloc")]
fn stopped_or<J: Jobs>(fit: GyroFit, jobs: &J) -> Result<GyroFit, GyroError> {
    if jobs.stop_requested() {
        Err(GyroError::Stopped)
    } else {
        Ok(fit)
    }
}

/// The fit's result from the last pass at the solution: the covariance is the inverse of its
/// normal matrix.
fn finish(
    m: GyroModel,
    last: &Pass,
    (q, rate_noise): (f64, RateNoise),
    iterations: u32,
    coarse: Option<f64>,
    options: &GyroFitOptions,
) -> Result<GyroFit, GyroError> {
    let h = mask_fixed(&last.h, &options.terms);
    let (s, hs) = jacobi_scaled(&h);
    let inv = hs
        .cholesky()
        .map(|c| c.inverse())
        .ok_or(GyroError::NotObservable {
            parameter: "K11",
            relative: 0.0,
        })?;
    let mut cov = SMatrix::<f64, N_PARAMS, N_PARAMS>::from_fn(|i, j| inv[(i, j)] * s[i] * s[j]);
    for p in 0..N_PARAMS {
        if !options.terms.free(p) {
            for k in 0..N_PARAMS {
                cov[(p, k)] = 0.0;
                cov[(k, p)] = 0.0;
            }
        }
    }
    let dof = (3 * last.intervals).saturating_sub(options.terms.count());
    // With Jacobi scaling the information alone is 1, and 1 / inv_pp what the others leave.
    let separation = SVector::<f64, N_PARAMS>::from_fn(|p, _| {
        if options.terms.free(p) {
            1.0 / inv[(p, p)]
        } else {
            0.0
        }
    });
    Ok(GyroFit {
        model: m,
        covariance: (cov + cov.transpose()) * 0.5,
        terms: options.terms,
        rate_noise_psd: q,
        rate_noise,
        chi2: last.chi2,
        dof,
        intervals: last.intervals,
        intervals_skipped: last.skipped,
        residual_rms_rad: sqrt(last.sum_r2 / (3.0 * last.intervals as f64)),
        coarse_time_offset_s: coarse,
        iterations,
        linearity: None,
        separation: Some(separation),
        range: None,
        autocorrelation: None,
    })
}

/// The running sums of the scores' autocorrelation (Newey-West): each interval's score
/// `g_i = Z_i^T z_i` (its whitened Jacobian and residual) with the last `lags` ones, Bartlett
/// weighted, `sum_i g_i g_i^T + sum_l w_l (g_i g_i-l^T + g_i-l g_i^T)`.
struct ScoreLags {
    lags: usize,
    ring: [[f64; N_PARAMS]; MAX_AUTOCORRELATION_LAGS],
    next: usize,
    filled: usize,
    sum: SMatrix<f64, N_PARAMS, N_PARAMS>,
}

impl ScoreLags {
    fn new(lags: usize) -> Self {
        ScoreLags {
            lags: lags.clamp(1, MAX_AUTOCORRELATION_LAGS),
            ring: [[0.0; N_PARAMS]; MAX_AUTOCORRELATION_LAGS],
            next: 0,
            filled: 0,
            sum: SMatrix::zeros(),
        }
    }

    /// Adds the score `g` (its first `np` entries; the rest are fixed parameters').
    fn add(&mut self, g: &[f64; N_PARAMS], np: usize) {
        let mut lagged = [0.0; N_PARAMS];
        for l in 1..=self.filled.min(self.lags) {
            let w = 1.0 - l as f64 / (self.lags + 1) as f64;
            let past = &self.ring[(self.next + self.lags - l) % self.lags];
            for (v, x) in lagged[..np].iter_mut().zip(&past[..np]) {
                *v += w * x;
            }
        }
        let h = self.sum.as_mut_slice();
        for b in 0..np {
            let col = &mut h[b * N_PARAMS..b * N_PARAMS + np];
            let (gb, lb) = (g[b], lagged[b]);
            for ((v, ga), la) in col.iter_mut().zip(&g[..np]).zip(&lagged[..np]) {
                *v += ga * (gb + lb) + la * gb;
            }
        }
        self.ring[self.next] = *g;
        self.next = (self.next + 1) % self.lags;
        self.filled += 1;
    }
}

/// `fit` with its covariance grown for the attitude errors' autocorrelation
/// ([`GyroFit::autocorrelation`]): one pass at the solution summing the scores' products over
/// [`AUTOCORRELATION_WINDOW_S`]; each free parameter's variance becomes the larger of the
/// model's and the sandwich `C M C`'s (`C` the model's covariance, `M` those sums), the
/// correlations kept. Under the fit's model `M` estimates `C^-1` and the factors scatter about
/// 1 by about `sqrt(4 L / 3 n)` (`L` lags, `n` intervals): taking the larger makes a short
/// record's uncertainty a little conservative.
#[cfg(feature = "alloc")]
fn with_autocorrelation<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    mut fit: GyroFit,
    options: &GyroFitOptions,
    jobs: &J,
) -> GyroFit {
    let n = att.len().saturating_sub(1);
    let mean_interval = (att[n].t_s - att[0].t_s) / n.max(1) as f64;
    let lags = if mean_interval > 0.0 {
        libm::round(AUTOCORRELATION_WINDOW_S / mean_interval) as usize
    } else {
        1
    };
    let e = Eval::new(att, gyro, fit.model, options).covered_at(fit.model.time_offset_s);
    let np = e.normal_params;
    let chunks = n.div_ceil(CHAIN_CHUNK).max(1);
    let mut sum = SMatrix::<f64, N_PARAMS, N_PARAMS>::zeros();
    jobs.run(
        chunks,
        |c| {
            if jobs.stop_requested() {
                return SMatrix::zeros();
            }
            let a0 = c * CHAIN_CHUNK;
            let mut scores = alloc::boxed::Box::new(ScoreLags::new(lags));
            pass_chunk::<true>(
                &e,
                fit.rate_noise_psd,
                options.max_interval_s,
                a0,
                (a0 + CHAIN_CHUNK).min(n),
                &mut |_, _, _| {},
                Some(&mut scores),
            );
            scores.sum
        },
        |m| sum += m,
    );
    // Only the first `np` parameters' sums are kept: the rest are fixed.
    let free = |p: usize| p < np && options.terms.free(p);
    let c = &fit.covariance;
    let mut factor = SVector::<f64, N_PARAMS>::from_element(1.0);
    for p in (0..N_PARAMS).filter(|&p| free(p) && c[(p, p)] > 0.0) {
        // (C M C)_pp = c_p^T M c_p, c_p the covariance's column p.
        let mut v = 0.0;
        for a in (0..np).filter(|&a| free(a)) {
            let mut row = 0.0;
            for b in (0..np).filter(|&b| free(b)) {
                row += sum[(a, b)] * c[(b, p)];
            }
            v += c[(a, p)] * row;
        }
        let ratio = v / c[(p, p)];
        if ratio.is_finite() && ratio > 1.0 {
            factor[p] = sqrt(ratio);
        }
    }
    fit.covariance = SMatrix::from_fn(|i, j| c[(i, j)] * factor[i] * factor[j]);
    fit.autocorrelation = Some(factor);
    fit
}

/// The chi-square's rises at one standard deviation either side of `fit` (see [`Linearity`]):
/// five passes over the recording (the solution and four excursions), the cost only.
fn linearity<J: Jobs>(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    fit: &GyroFit,
    options: &GyroFitOptions,
    jobs: &J,
) -> Linearity {
    let cov = &fit.covariance;
    let free = |i: usize| options.terms.free(i) && cov[(i, i)] > 0.0;
    let sd =
        SVector::<f64, N_PARAMS>::from_fn(|i, _| if free(i) { sqrt(cov[(i, i)]) } else { 0.0 });
    // Correlation matrix of the free parameters (zero rows for the fixed ones, whose
    // eigenvalues are then 0); its leading eigenvector `v` with eigenvalue `l` gives the
    // excursion `sqrt(l) v_i sd_i`, on the one-sigma ellipsoid.
    let corr = SMatrix::<f64, N_PARAMS, N_PARAMS>::from_fn(|i, j| {
        if free(i) && free(j) {
            cov[(i, j)] / (sd[i] * sd[j])
        } else {
            0.0
        }
    });
    let eig = nalgebra::SymmetricEigen::new(corr);
    let lead = (0..N_PARAMS)
        .max_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
        .unwrap_or(0);
    let l = eig.eigenvalues[lead].max(0.0);
    let v = eig.eigenvectors.column(lead);
    let least = SVector::<f64, N_PARAMS>::from_fn(|i, _| sqrt(l) * v[i] * sd[i]);
    let heaviest = |skip: Option<usize>| {
        (0..N_PARAMS)
            .filter(|&i| Some(i) != skip)
            .max_by(|&a, &b| abs(v[a]).total_cmp(&abs(v[b])))
            .unwrap_or(0)
    };
    let first = heaviest(None);
    let by = [first, heaviest(Some(first))];
    // The clock offset's column of the covariance over its standard deviation: one sigma in
    // the offset, the others moved by their regression on it.
    let along_offset = free(TIME_OFFSET_INDEX).then(|| {
        SVector::<f64, N_PARAMS>::from_fn(|i, _| {
            cov[(i, TIME_OFFSET_INDEX)] / sd[TIME_OFFSET_INDEX]
        })
    });
    // One set of intervals for every evaluation: those covered at the fit's offset with a
    // margin widened by the furthest excursion of the offset.
    let shift =
        abs(least[TIME_OFFSET_INDEX]).max(along_offset.map_or(0.0, |d| abs(d[TIME_OFFSET_INDEX])));
    let chi2 = |m: GyroModel| {
        let e = Eval::new(att, gyro, m, options)
            .covered_at(fit.model.time_offset_s)
            .widened(shift);
        pass::<false, J>(&e, fit.rate_noise_psd, options.max_interval_s, jobs).chi2
    };
    let at_solution = chi2(fit.model);
    let rise = |d: &SVector<f64, N_PARAMS>| -> [f64; 2] {
        [-1.0, 1.0].map(|sign| {
            let m =
                GyroModel::from_vector(&(fit.model.to_vector() + d * sign), fit.model.bias_epoch_s);
            chi2(m) - at_solution
        })
    };
    Linearity {
        least_determined: rise(&least),
        time_offset: along_offset.map(|d| rise(&d)),
        least_determined_by: Some(by),
    }
}

/// The residual of every interval used by a fit with `model` (as [`calibrate_gyro`] computes
/// it): `visit(t_mid, r, h)` with the interval's mid time (camera clock, s), residual rotation
/// (rad, body axes) and length (s). For the Allan deviation of the gyro's error, accumulate
/// `r` into an angle. Allocates nothing; returns the number of intervals visited.
pub fn residuals(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    options: &GyroFitOptions,
    visit: &mut dyn FnMut(f64, &Vector3<f64>, f64),
) -> Result<usize, GyroError> {
    let e = checked_eval(att, gyro, model, options)?;
    let n = att.len().saturating_sub(1);
    Ok(pass_chunk::<false>(&e, 0.0, options.max_interval_s, 0, n, visit, None).intervals)
}

/// The gradient `J^T W r` of the whitened chi-square of `model` on `att` at rate-noise PSD
/// `q_psd` (the fit's weights): how a change of the attitude series moves the fit. To first
/// order a fit at `model` with covariance `C` moves by `-C (g' - g)` when the series changes
/// from the one giving `g` to the one giving `g'` (the uncertainty budget propagates the
/// reference's errors this way). Zero for the terms not estimated.
pub fn normal_gradient(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    q_psd: f64,
    options: &GyroFitOptions,
) -> Result<SVector<f64, N_PARAMS>, GyroError> {
    let e = checked_eval(att, gyro, model, options)?;
    let mut g = pass::<true, _>(&e, q_psd, options.max_interval_s, &Inline).g;
    for p in (0..N_PARAMS).filter(|&p| !options.terms.free(p)) {
        g[p] = 0.0;
    }
    Ok(g)
}

/// The evaluation of a given `model` (not a fit's iterate): the inputs checked, `K` invertible.
fn checked_eval<'a>(
    att: &'a [AttitudeSample],
    gyro: &'a [GyroSample],
    model: &GyroModel,
    options: &GyroFitOptions,
) -> Result<Eval<'a>, GyroError> {
    validate(att, gyro, options)?;
    if model.k.try_inverse().is_none() {
        return Err(GyroError::InvalidOption {
            field: "model",
            reason: "K is singular",
        });
    }
    Ok(Eval::new(att, gyro, *model, options))
}

/// The attitude's noise variance per axis (rad^2), assumed isotropic and the same for every
/// sample, estimated from the residuals of `model` when the attitude covariances are not known:
/// consecutive intervals share one attitude error, so `E[r_i . r_i+1] = -tr(C)` to first order
/// (`C` the error's covariance), while the gyro's white noise does not correlate them. Returns
/// `None` with fewer than 10 consecutive pairs, or if the estimate is not positive (the
/// attitude is noise-free at the gyro's resolution).
pub fn estimate_attitude_noise(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    options: &GyroFitOptions,
) -> Result<Option<f64>, GyroError> {
    let mut prev: Option<(f64, Vector3<f64>, f64)> = None;
    let (mut sum, mut pairs) = (0.0, 0usize);
    residuals(att, gyro, model, options, &mut |t, r, h| {
        if let Some((tp, rp, hp)) = prev
            && abs(t - tp - 0.5 * (h + hp)) < 1e-6 * (h + hp)
        {
            sum += rp.dot(r);
            pairs += 1;
        }
        prev = Some((t, *r, h));
    })?;
    if pairs < 10 {
        return Ok(None);
    }
    let v = -sum / (3.0 * pairs as f64);
    Ok((v > 0.0).then_some(v))
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use crate::rotation::exp_so3;

    /// Runs the jobs last to first, handing the results on in index order.
    struct Reversed;

    impl Jobs for Reversed {
        fn run<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F, sink: impl FnMut(T)) {
            let mut v: std::vec::Vec<T> = (0..n).rev().map(f).collect();
            v.reverse();
            v.into_iter().for_each(sink);
        }
    }

    /// The chunks' totals are added in chunk order whatever order the jobs ran in: the same
    /// bits in order and in reverse (threads: `tests/gyro_executor.rs`).
    #[test]
    fn passes_do_not_depend_on_the_order_of_the_jobs() {
        let w = Vector3::new(0.3, -0.2, 0.5);
        let att: std::vec::Vec<_> = (0..(2 * CHAIN_CHUNK + 500))
            .map(|j| {
                let t = j as f64 * 0.01;
                let wobble = Vector3::new(libm::sin(t), libm::cos(1.3 * t), 0.0) * 1e-5;
                AttitudeSample {
                    t_s: t,
                    matrix: exp_so3(&(-(w * t + wobble))),
                    covariance: Matrix3::identity() * 1e-10,
                }
            })
            .collect();
        let gyro: std::vec::Vec<_> = (0..(4 * att.len() + 24))
            .map(|k| GyroSample {
                t_s: k as f64 * 0.0025 - 0.02,
                raw: w * 1.0001 + Vector3::new(1e-5, 0.0, -2e-5),
                invalid: false,
            })
            .collect();
        let e = Eval {
            normal_params: N_PARAMS,
            ..Eval::new(&att, &gyro, GyroModel::IDEAL, &GyroFitOptions::default())
        };
        let one = pass::<true, _>(&e, 1e-12, 0.1, &Inline);
        let three = pass::<true, _>(&e, 1e-12, 0.1, &Reversed);
        assert_eq!(one.intervals, att.len() - 1);
        assert_eq!(one.intervals, three.intervals);
        assert_eq!(one.chi2.to_bits(), three.chi2.to_bits());
        assert_eq!(one.h, three.h);
        assert_eq!(one.g, three.g);
        assert!(one.chi2 > 0.0);
    }
}
