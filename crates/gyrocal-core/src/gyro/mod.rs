//! The gyro error model and its calibration against the measured attitude (the step the paper
//! leaves unspecified; paper-notes section 8).
//!
//! # Model
//!
//! ```text
//! gyro(t) = K w(t + dt) + b + G f(t + dt) + n(t)
//! ```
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
//! The clock offset starts from a coarse search: the correlation of the attitude's rate
//! magnitude with the gyro's output magnitude over offsets within `+-max_time_offset_s`.

pub mod allan;

use crate::math::{abs, sqrt};
use crate::rotation::{exp_so3, log_so3, skew};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Standard gravity (m/s^2).
pub const STANDARD_GRAVITY: f64 = 9.80665;
/// Number of model parameters: `K` (9, row-major), `b` (3), `G` (9, row-major), `dt` (1).
pub const N_PARAMS: usize = 22;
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

/// The gyro's error model (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroModel {
    /// Scale factors and misalignment (raw units per rad/s).
    pub k: Matrix3<f64>,
    /// Bias (raw units).
    pub bias: Vector3<f64>,
    /// g-sensitivity (raw units per m/s^2).
    pub g_sensitivity: Matrix3<f64>,
    /// Offset to add to gyro timestamps to put them on the camera clock (s).
    pub time_offset_s: f64,
}

impl GyroModel {
    /// The ideal gyro: `K = I`, no bias, no g-sensitivity, no offset.
    pub const IDEAL: GyroModel = GyroModel {
        k: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        bias: Vector3::new(0.0, 0.0, 0.0),
        g_sensitivity: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        time_offset_s: 0.0,
    };

    /// The noise-free output for body rate `w` (rad/s) and specific force `f` (m/s^2).
    pub fn output(&self, w: &Vector3<f64>, f: &Vector3<f64>) -> Vector3<f64> {
        self.k * w + self.bias + self.g_sensitivity * f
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
        }
        v[TIME_OFFSET_INDEX] = self.time_offset_s;
        v
    }

    /// The model of a parameter vector.
    pub fn from_vector(v: &SVector<f64, N_PARAMS>) -> Self {
        let mut m = GyroModel::IDEAL;
        for i in 0..3 {
            for j in 0..3 {
                m.k[(i, j)] = v[k_index(i, j)];
                m.g_sensitivity[(i, j)] = v[g_index(i, j)];
            }
            m.bias[i] = v[bias_index(i)];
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
}

impl Terms {
    /// Every term.
    pub const ALL: Terms = Terms {
        k: true,
        bias: true,
        g_sensitivity: true,
        time_offset: true,
    };

    /// Whether parameter `p` is estimated.
    pub fn free(&self, p: usize) -> bool {
        match p {
            0..=8 => self.k,
            9..=11 => self.bias,
            12..=20 => self.g_sensitivity,
            _ => self.time_offset,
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
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSample {
    /// Time (s, camera clock).
    pub t_s: f64,
    /// World-to-body matrix `B`.
    pub matrix: Matrix3<f64>,
    /// Covariance of the body-frame rotation error (rad^2).
    pub covariance: Matrix3<f64>,
}

/// One gyro sample: time (s, gyro clock) and raw output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroSample {
    /// Time (s, gyro clock).
    pub t_s: f64,
    /// Raw output.
    pub raw: Vector3<f64>,
    /// The sample is saturated or otherwise invalid: intervals using it are left out.
    pub invalid: bool,
}

/// Options of [`calibrate_gyro`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroFitOptions {
    /// Terms estimated.
    pub terms: Terms,
    /// Starting values (and the values of the terms not estimated).
    pub initial: GyroModel,
    /// Gravity (m/s^2).
    pub gravity: f64,
    /// Rate-noise PSD `q` (rad^2/s) if known; `None`: estimated from the residuals.
    pub rate_noise_psd: Option<f64>,
    /// Search the clock offset first within this range (s); 0: start from `initial`.
    pub max_time_offset_s: f64,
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
            terms: Terms::ALL,
            initial: GyroModel::IDEAL,
            gravity: STANDARD_GRAVITY,
            rate_noise_psd: None,
            max_time_offset_s: 0.5,
            max_interval_s: 0.1,
            max_gyro_gap_s: 0.05,
            max_iterations: 50,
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
    "G13", "G21", "G22", "G23", "G31", "G32", "G33", "dt",
];

/// The result of [`calibrate_gyro`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroFit {
    /// The estimate.
    pub model: GyroModel,
    /// Its covariance in the parameter order ([`PARAMETER_NAMES`]); zero rows and columns for
    /// the terms not estimated.
    pub covariance: SMatrix<f64, N_PARAMS, N_PARAMS>,
    /// Terms estimated.
    pub terms: Terms,
    /// Rate-noise PSD used (rad^2/s): estimated or given.
    pub rate_noise_psd: f64,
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
}

impl GyroFit {
    /// Standard deviations, shaped as a model.
    pub fn std(&self) -> GyroModel {
        let v = SVector::<f64, N_PARAMS>::from_fn(|i, _| sqrt(self.covariance[(i, i)].max(0.0)));
        GyroModel::from_vector(&v)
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
    if !(o.max_time_offset_s.is_finite() && o.max_time_offset_s >= 0.0) {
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
    if !o.initial.to_vector().iter().all(|v| v.is_finite()) {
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

/// The rate and its derivatives at one gyro sample, for the current parameters.
#[derive(Clone, Copy)]
struct Rate {
    w: Vector3<f64>,
    /// `dw / dtheta`.
    d: SMatrix<f64, 3, N_PARAMS>,
}

/// Everything fixed during one evaluation.
struct Eval<'a> {
    att: &'a [AttitudeSample],
    gyro: &'a [GyroSample],
    model: GyroModel,
    kinv: Matrix3<f64>,
    gravity: f64,
    max_gap: f64,
}

impl Eval<'_> {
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
        z / z.norm() * self.gravity
    }

    /// The corrected rate at sample `k` and the specific force it used.
    fn rate_and_force(&self, k: usize, hint: usize) -> (Vector3<f64>, Vector3<f64>) {
        let g = &self.gyro[k];
        let f = self.force(g.t_s + self.model.time_offset_s, hint);
        let u = g.raw - self.model.bias - self.model.g_sensitivity * f;
        (self.kinv * u, f)
    }

    fn rate(&self, k: usize, hint: usize) -> Rate {
        let (w, f) = self.rate_and_force(k, hint);
        let mut d = SMatrix::<f64, 3, N_PARAMS>::zeros();
        for m in 0..3 {
            let col: Vector3<f64> = self.kinv.column(m).into();
            for n in 0..3 {
                d.set_column(k_index(m, n), &(-col * w[n]));
                d.set_column(g_index(m, n), &(-col * f[n]));
            }
            d.set_column(bias_index(m), &(-col));
        }
        Rate { w, d }
    }
}

/// One interval's residual, its Jacobian and the pieces of its covariance.
struct Interval {
    r: Vector3<f64>,
    j: SMatrix<f64, 3, N_PARAMS>,
    /// Predicted rotation over the interval.
    p: Matrix3<f64>,
    h: f64,
}

/// `Jr^-1(r)`, the inverse right Jacobian of SO(3) to second order (the residuals are small).
fn jr_inv(r: &Vector3<f64>) -> Matrix3<f64> {
    let k = skew(r);
    Matrix3::identity() + k * 0.5 + k * k * (1.0 / 12.0)
}

/// The residual of interval `[att[a], att[a + 1]]`, or `None` if the gyro does not cover it.
/// `cursor` is the index of the first gyro sample at or after the interval's start (advanced).
fn interval(e: &Eval<'_>, a: usize, cursor: &mut usize) -> Option<Interval> {
    let (ta, tb) = (e.att[a].t_s, e.att[a + 1].t_s);
    let dt = e.model.time_offset_s;
    let g = e.gyro;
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
    // Rates at the samples first..=last, then segments between consecutive knots.
    let mut rates = [Rate {
        w: Vector3::zeros(),
        d: SMatrix::zeros(),
    }; 2];
    let interp = |r0: &Rate, r1: &Rate, t0: f64, t1: f64, t: f64| -> Rate {
        let u = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        Rate {
            w: r0.w * (1.0 - u) + r1.w * u,
            d: r0.d * (1.0 - u) + r1.d * u,
        }
    };
    // Forward pass: segment rotations and rate derivatives; the Jacobian needs the rotation
    // from each segment to the end, accumulated backwards from the stored segments.
    let mut seg_e = [Matrix3::identity(); MAX_SEGMENTS + 1];
    let mut seg_d = [SMatrix::<f64, 3, N_PARAMS>::zeros(); MAX_SEGMENTS + 1];
    let mut n = 0;
    let mut p = Matrix3::identity();
    let mut t = ta;
    rates[0] = e.rate(first, a);
    rates[1] = e.rate(first + 1, a);
    let mut k = first;
    let w_start = interp(&rates[0], &rates[1], g[k].t_s + dt, g[k + 1].t_s + dt, ta).w;
    let mut w_end = w_start;
    while t < tb {
        let t1 = (g[k + 1].t_s + dt).min(tb);
        let h = t1 - t;
        if h > 0.0 {
            let (t0k, t1k) = (g[k].t_s + dt, g[k + 1].t_s + dt);
            let mid = interp(&rates[0], &rates[1], t0k, t1k, 0.5 * (t + t1));
            let w0 = interp(&rates[0], &rates[1], t0k, t1k, t).w;
            let w1 = interp(&rates[0], &rates[1], t0k, t1k, t1).w;
            // The samples are of the rate at instants: the straight line between two of them
            // misses the rate's curvature, `w = line + w'' (u (u - H)) / 2` (`u` from the
            // first sample, `H` apart), whose mean over a sinusoid's period scales the rate by
            // `1 - (omega H)^2 / 12`: a scale-factor error of ppm. `w''` from the second
            // differences of the neighbouring samples corrects it (its derivative with
            // respect to the parameters is of that relative size and left out).
            let curvature = if k >= 1 && k + 2 < g.len() {
                let wm = e.rate_and_force(k - 1, a).0;
                let wp = e.rate_and_force(k + 2, a).0;
                let hh = t1k - t0k;
                (wp - rates[1].w - rates[0].w + wm) / (2.0 * hh * hh)
            } else {
                Vector3::zeros()
            };
            let (ua, ub) = (t - t0k, t1 - t0k);
            let hh = t1k - t0k;
            let mean_q =
                ((ub * ub * ub - ua * ua * ua) / 3.0 - hh * (ub * ub - ua * ua) / 2.0) / (ub - ua);
            let mid = Rate {
                w: mid.w + curvature * (0.5 * mean_q),
                d: mid.d,
            };
            // The segment's rotation vector with the two-sample coning correction (Bortz):
            // for a rate linear over the segment it is h w_mid + h^2 / 12 w0 x w1; without it
            // the midpoint rule's error, systematic along w x dw/dt, biases the scale factors
            // by ppm. Its derivative is of second order and left out of the Jacobian.
            let phi = mid.w * h + w0.cross(&w1) * (h * h / 12.0);
            let ek = exp_so3(&(-phi));
            p = ek * p;
            seg_e[n] = ek;
            seg_d[n] = mid.d * h;
            n += 1;
            w_end = interp(&rates[0], &rates[1], t0k, t1k, t1).w;
        }
        t = t1;
        if t < tb {
            k += 1;
            rates[0] = rates[1];
            rates[1] = e.rate(k + 1, a);
        }
    }
    if n == 0 {
        return None;
    }
    let meas = e.att[a + 1].matrix * e.att[a].matrix.transpose();
    let r = log_so3(&(meas * p.transpose()));
    let jri = jr_inv(&r);
    let mut j = SMatrix::<f64, 3, N_PARAMS>::zeros();
    // Q_s = E_n ... E_s: the rotation from segment s (inclusive) to the end.
    let mut q = Matrix3::identity();
    for s in (0..n).rev() {
        q *= seg_e[s];
        j += q * seg_d[s];
    }
    j = jri * j;
    let djdt = -(jri * (w_end - p * w_start));
    j.set_column(TIME_OFFSET_INDEX, &djdt);
    Some(Interval {
        r,
        j,
        p,
        h: tb - ta,
    })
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
}

/// Streams the intervals: whitens each residual against the block-tridiagonal covariance and
/// accumulates the normal equations; `visit` sees every interval's raw residual.
fn pass(
    e: &Eval<'_>,
    q_psd: f64,
    max_interval: f64,
    visit: &mut dyn FnMut(f64, &Vector3<f64>, f64),
) -> Pass {
    let mut out = Pass {
        h: SMatrix::zeros(),
        g: SVector::zeros(),
        chi2: 0.0,
        intervals: 0,
        skipped: 0,
        sum_r2: 0.0,
    };
    let mut cursor = 0;
    // The previous interval in the chain: its Cholesky block and whitened residual/Jacobian.
    let mut prev: Option<(Matrix3<f64>, Vector3<f64>, SMatrix<f64, 3, N_PARAMS>)> = None;
    for a in 0..e.att.len().saturating_sub(1) {
        let span = e.att[a + 1].t_s - e.att[a].t_s;
        let iv = if span <= max_interval {
            interval(e, a, &mut cursor)
        } else {
            None
        };
        let Some(iv) = iv else {
            out.skipped += 1;
            prev = None;
            continue;
        };
        let ca = e.att[a].covariance;
        let cb = e.att[a + 1].covariance;
        let att_part = cb + iv.p * ca * iv.p.transpose();
        let d = att_part + Matrix3::identity() * (q_psd * iv.h);
        // cov(r_prev, r_this) = -C_a P^T, so the block of the Cholesky factor below the
        // previous one is L = O^T L_prev^-T with O^T = -P C_a; it removes from this residual
        // what the previous one already explained.
        let (mut rz, mut jz, mut dd) = (iv.r, iv.j, d);
        if let Some((lp, zp, zj)) = &prev
            && let Some(lpinv) = lp.try_inverse()
        {
            let l = -(iv.p * ca) * lpinv.transpose();
            dd -= l * l.transpose();
            rz -= l * zp;
            jz -= l * zj;
        }
        let Some(ch) = dd.cholesky() else {
            out.skipped += 1;
            prev = None;
            continue;
        };
        let l = ch.l();
        let Some(linv) = l.try_inverse() else {
            out.skipped += 1;
            prev = None;
            continue;
        };
        let z = linv * rz;
        let zj = linv * jz;
        out.h += zj.transpose() * zj;
        out.g += zj.transpose() * z;
        out.chi2 += z.norm_squared();
        out.intervals += 1;
        out.sum_r2 += iv.r.norm_squared();
        visit(0.5 * (e.att[a].t_s + e.att[a + 1].t_s), &iv.r, iv.h);
        prev = Some((l, z, zj));
    }
    out
}

/// Coarse clock offset: the shift maximising the correlation of the attitude's rate magnitude
/// with the gyro's output magnitude (bias removed by the mean).
fn coarse_offset(att: &[AttitudeSample], gyro: &[GyroSample], model: &GyroModel, max: f64) -> f64 {
    // Attitude rate magnitudes at interval midpoints.
    let n = att.len() - 1;
    let mid = |j: usize| 0.5 * (att[j].t_s + att[j + 1].t_s);
    let mag = |j: usize| {
        log_so3(&(att[j + 1].matrix * att[j].matrix.transpose())).norm()
            / (att[j + 1].t_s - att[j].t_s)
    };
    let kinv = model.k.try_inverse().unwrap_or_else(Matrix3::identity);
    let gmag = |k: usize| (kinv * (gyro[k].raw - model.bias)).norm();
    let period = (gyro[gyro.len() - 1].t_s - gyro[0].t_s) / (gyro.len() - 1) as f64;
    let cam = (att[n].t_s - att[0].t_s) / n as f64;
    let step = 0.5 * period.min(cam);
    let steps = libm::ceil(max / step) as i64;
    let (mut best, mut best_c) = (model.time_offset_s, f64::NEG_INFINITY);
    for s in -steps..=steps {
        let off = model.time_offset_s + s as f64 * step;
        // Pearson correlation over the overlap.
        let (mut sx, mut sy, mut sxx, mut syy, mut sxy, mut cnt) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let mut k = 0;
        for j in 0..n {
            let t = mid(j) - off; // gyro clock
            while k + 1 < gyro.len() && gyro[k + 1].t_s < t {
                k += 1;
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
            continue;
        }
        let cov = sxy - sx * sy / cnt;
        let den = sqrt((sxx - sx * sx / cnt) * (syy - sy * sy / cnt));
        let c = if den > 0.0 { cov / den } else { 0.0 };
        if c > best_c {
            best_c = c;
            best = off;
        }
    }
    best
}

/// Runs Gauss-Newton (with damping) from `model`; returns the model, the last pass and the
/// iterations.
fn solve(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    mut model: GyroModel,
    q_psd: f64,
    o: &GyroFitOptions,
) -> Result<(GyroModel, Pass, u32), GyroError> {
    let eval = |m: GyroModel| Eval {
        att,
        gyro,
        model: m,
        kinv: m.k.try_inverse().unwrap_or_else(Matrix3::identity),
        gravity: o.gravity,
        max_gap: o.max_gyro_gap_s,
    };
    let need = o.terms.count().div_ceil(3) + 2;
    let mut lambda = 1e-6;
    let mut last_step = f64::INFINITY;
    for it in 1..=o.max_iterations {
        let cur = pass(&eval(model), q_psd, o.max_interval_s, &mut |_, _, _| {});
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
        let mut accepted = false;
        for _ in 0..10 {
            let damped = hs + SMatrix::<f64, N_PARAMS, N_PARAMS>::identity() * lambda;
            let Some(ch) = damped.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let dxs = -ch.solve(&gs);
            let dx = SVector::<f64, N_PARAMS>::from_fn(|i, _| dxs[i] * s[i]);
            let trial = GyroModel::from_vector(&(model.to_vector() + dx));
            if trial.k.try_inverse().is_none() {
                lambda *= 10.0;
                continue;
            }
            let tp = pass(&eval(trial), q_psd, o.max_interval_s, &mut |_, _, _| {});
            if tp.intervals >= cur.intervals && tp.chi2 <= cur.chi2 * (1.0 + 1e-12) {
                model = trial;
                lambda = (lambda * 0.1).max(1e-12);
                last_step = dxs.norm();
                // Converged when the step no longer changes the cost: 1e-4 in chi-square is
                // a hundredth of a standard deviation along any direction.
                if cur.chi2 - tp.chi2 < 1e-4 {
                    last_step = 0.0;
                }
                accepted = true;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted || last_step < 1e-6 {
            let fin = pass(&eval(model), q_psd, o.max_interval_s, &mut |_, _, _| {});
            return Ok((model, fin, it));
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
    let Some(inv) = hs.cholesky().map(|c| c.inverse()) else {
        let p = (0..N_PARAMS)
            .filter(|&p| terms.free(p))
            .min_by(|&a, &b| h[(a, a)].total_cmp(&h[(b, b)]))
            .unwrap_or(0);
        return Err(GyroError::NotObservable {
            parameter: PARAMETER_NAMES[p],
            relative: 0.0,
        });
    };
    // 1 / inv_ii is the fraction of a parameter's information left after the others.
    for p in (0..N_PARAMS).filter(|&p| terms.free(p)) {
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

/// The rate-noise PSD `q` (rad^2/s) at which the whitened chi-square of `model` equals its
/// degrees of freedom. Per interval the gyro's noise is far below the attitude's, but it
/// accumulates like a random walk along the chain of intervals while the attitude's does not,
/// so the chi-square of the whole chain fixes it. Bisection in `log q` (the chi-square falls
/// as `q` grows).
fn rate_noise(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    o: &GyroFitOptions,
) -> f64 {
    let e = Eval {
        att,
        gyro,
        model: *model,
        kinv: model.k.try_inverse().unwrap_or_else(Matrix3::identity),
        gravity: o.gravity,
        max_gap: o.max_gyro_gap_s,
    };
    let chi2_per_dof = |q: f64| {
        let p = pass(&e, q, o.max_interval_s, &mut |_, _, _| {});
        let dof = (3 * p.intervals).saturating_sub(o.terms.count()).max(1);
        p.chi2 / dof as f64
    };
    let (mut lo, mut hi) = (-24.0f64, 0.0f64);
    if chi2_per_dof(libm::pow(10.0, lo)) <= 1.0 {
        return 0.0;
    }
    for _ in 0..40 {
        if hi - lo < 2e-3 {
            break;
        }
        let mid = 0.5 * (lo + hi);
        if chi2_per_dof(libm::pow(10.0, mid)) > 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    libm::pow(10.0, 0.5 * (lo + hi))
}

/// Calibrates the gyro against the attitude (see the module documentation). Allocates nothing.
pub fn calibrate_gyro(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    options: &GyroFitOptions,
) -> Result<GyroFit, GyroError> {
    validate(att, gyro, options)?;
    if att.len() < 3 || gyro.len() < 3 {
        return Err(GyroError::TooFewIntervals {
            intervals: att.len().saturating_sub(1),
            need: 2,
        });
    }
    let mut model = options.initial;
    let mut coarse = None;
    if options.terms.time_offset && options.max_time_offset_s > 0.0 {
        model.time_offset_s = coarse_offset(att, gyro, &model, options.max_time_offset_s);
        coarse = Some(model.time_offset_s);
    }
    // First pass with a small rate noise (or the given one); then the rate noise that makes
    // the whitened chi-square equal its degrees of freedom, and the fit again with it.
    let mut q = options.rate_noise_psd.unwrap_or(1e-16);
    let (mut m, mut last, mut iterations) = solve(att, gyro, model, q, options)?;
    if options.rate_noise_psd.is_none() {
        for _ in 0..2 {
            q = rate_noise(att, gyro, &m, options);
            let (m2, l2, it) = solve(att, gyro, m, q, options)?;
            m = m2;
            last = l2;
            iterations += it;
        }
    }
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
    Ok(GyroFit {
        model: m,
        covariance: (cov + cov.transpose()) * 0.5,
        terms: options.terms,
        rate_noise_psd: q,
        chi2: last.chi2,
        dof,
        intervals: last.intervals,
        intervals_skipped: last.skipped,
        residual_rms_rad: sqrt(last.sum_r2 / (3.0 * last.intervals as f64)),
        coarse_time_offset_s: coarse,
        iterations,
    })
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
    validate(att, gyro, options)?;
    let e = Eval {
        att,
        gyro,
        model: *model,
        kinv: model.k.try_inverse().ok_or(GyroError::InvalidOption {
            field: "model",
            reason: "K is singular",
        })?,
        gravity: options.gravity,
        max_gap: options.max_gyro_gap_s,
    };
    Ok(pass(&e, 0.0, options.max_interval_s, visit).intervals)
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
