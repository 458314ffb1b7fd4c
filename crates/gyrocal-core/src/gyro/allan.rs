//! Allan deviation of a rate process from its integrated angle, its confidence intervals, and
//! the fit of the standard gyro noise terms to it.
//!
//! # Overlapping Allan deviation
//!
//! Given `N` samples of the cumulative angle `theta[i]` (rad) at uniform spacing `tau0`, the
//! mean rate over `[t_i, t_i + tau]` is `(theta[i + m] - theta[i]) / tau` with `tau = m tau0`,
//! and the overlapping Allan variance is ([`overlapping_adev_from_angle`]; IEEE Std 952-1997
//! Annex C, eq. C.5; Riley, *Handbook of Frequency Stability Analysis*, NIST SP 1065, eq. 11)
//!
//! ```text
//! AVAR(tau) = sum_{i=0}^{N-2m-1} (theta[i+2m] - 2 theta[i+m] + theta[i])^2 / (2 tau^2 (N - 2m))
//! ```
//!
//! Working on the angle rather than the rate makes every averaging factor `m` cost one pass of
//! `N - 2m` second differences, and a constant rate (the gyro bias, or the Earth's rate) drops
//! out exactly. [`octave_factors`] gives the usual `m = 1, 2, 4, ...`: octave spacing keeps
//! neighbouring points of the curve only moderately correlated, which the fit below relies on.
//!
//! # Confidence intervals
//!
//! The estimate `AVAR_hat` is treated as `AVAR chi2(edf) / edf`, with the equivalent degrees of
//! freedom `edf` of Riley's "simple approximate formulas" for the overlapping ADEV (NIST SP
//! 1065, Table 5; IEEE Std 952-1997 Annex C cites the same chi-square model), [`edf`]:
//!
//! | term (frequency-stability name) | `edf(N, m)`                                               |
//! |---------------------------------|-----------------------------------------------------------|
//! | white angle (white PM)          | `(N+1)(N-2m) / (2(N-m))`                                  |
//! | angle random walk (white FM)    | `(3(N-1)/(2m) - 2(N-2)/N) 4m^2/(4m^2+5)`                  |
//! | bias instability (flicker FM)   | `2(N-2)^2/(2.3N-4.9)` for `m = 1`, `5N^2/(4m(N+3m))` else |
//! | rate random walk (RW FM)        | `(N-2)/(m(N-3)^2) ((N-1)^2 - 3m(N-1) + 4m^2)`             |
//!
//! `N` is the number of angle samples. The 1-sigma interval of the ADEV is then
//! `[ADEV sqrt(edf / chi2_hi), ADEV sqrt(edf / chi2_lo)]` with `chi2_lo`, `chi2_hi` the
//! `Phi(-1) = 15.87 %` and `Phi(1) = 84.13 %` quantiles of `chi2(edf)`
//! ([`confidence_factors`], [`adev_confidence`]). The quantiles come from the Wilson-Hilferty
//! approximation `chi2_p(nu) = nu (1 - 2/(9 nu) + z_p sqrt(2/(9 nu)))^3` (Wilson and Hilferty
//! 1931), which needs no tables or iteration (so no allocation). Against the exact quantiles it
//! is within 1 % for `nu >= 2` and 0.2 % for `nu >= 10`, better than the edf formulas
//! themselves; at `nu = 1` its lower quantile is 28 % low, which makes the upper factor 18 %
//! too wide (conservative).
//!
//! # Noise model and fit
//!
//! The gyro noise terms of IEEE Std 952-1997 Annex C (and El-Sheimy, Hou and Niu, "Analysis and
//! modeling of inertial sensors using Allan variance", IEEE Trans. Instrum. Meas. 57(1), 2008,
//! Table 1) add up in the Allan variance:
//!
//! ```text
//! AVAR(tau) = 3 Q^2 / tau^2 + N^2 / tau + (2 ln 2 / pi) B^2 + K^2 tau / 3
//! ```
//!
//! | term                                   | ADEV slope | ADEV                          |
//! |----------------------------------------|------------|-------------------------------|
//! | white angle (quantization) noise `Q`   | -1         | `sqrt(3) Q / tau`             |
//! | angle random walk `N` (rad/sqrt(s))    | -1/2       | `N / sqrt(tau)`, `N` at 1 s   |
//! | bias instability `B` (rad/s)           | 0          | `0.664 B` (flat minimum)      |
//! | rate random walk `K` (rad/s/sqrt(s))   | +1/2       | `K sqrt(tau / 3)`, `K` at 3 s |
//!
//! A white angle noise of standard deviation `sigma` per sample gives exactly `Q = sigma` (each
//! second difference has variance `6 sigma^2`). A white rate noise of standard deviation
//! `sigma_w` per sample (the rate averaged over `tau0`) gives `N = sigma_w sqrt(tau0)`.
//!
//! [`fit_noise`] fits the four non-negative coefficients `a = (3Q^2, N^2, (2 ln 2/pi) B^2,
//! K^2/3)` of that model to the AVAR curve by weighted least squares. **Why a fit rather than
//! reading each term off its slope** (Annex C's graphical practice): the residual of the gyro
//! against the optical attitude reference is the gyro's angle random walk *plus* the
//! reference's white angle noise, and their `-1` and `-1/2` slopes blend over a decade or more
//! of `tau`. A straight line read where the local slope is "close to -1/2" is biased by the
//! other term, and may find no such region at all; the joint fit separates the terms wherever
//! they overlap and uses every point, each with its own precision.
//!
//! - **Weights.** `var(AVAR_hat) = 2 AVAR^2 / edf`. With several terms present the variance is
//!   taken as `sum_j 2 s_j^2 / edf_j`, `s_j` each term's share of the model at that `tau` and
//!   `edf_j` its Table 5 value (the cross terms between independent noises are neglected). The
//!   weights use the *model's* AVAR, not the measured one, by iterative reweighting from a
//!   first pass weighted by the data (white-FM edf): weighting by the data would favour the
//!   points that scattered low and bias every term down. A pass that reverses the previous
//!   one moves only halfway, which damps the alternation this reweighting is prone to (it
//!   settles in under 25 passes in the simulations below).
//! - **Non-negativity.** With four unknowns the non-negative least-squares optimum is found
//!   exactly by solving the unconstrained problem on each of the 15 non-empty supports and
//!   keeping the best feasible one; that is simpler to trust than an active-set iteration, and
//!   costs fifteen 4x4 Cholesky solves.
//! - **Covariance.** The inverse normal matrix on the support, scaled by
//!   `max(1, chi2 / dof)` so a curve the model does not describe (a drift, a periodic error)
//!   widens the intervals. Points of an overlapping ADEV curve are correlated, which this
//!   treats as independent, so the intervals are optimistic: in simulations (200 to 300
//!   records per case: ARW alone, ARW with white angle noise, ARW with RRW) the scatter of the
//!   fitted `N^2` and `3 Q^2` was 1.3 times their reported standard errors, that of `K^2 / 3`
//!   1.55 times; widen the intervals by that much where it matters. For a coefficient fitted
//!   as zero, [`NoiseFit::sigma`] is its standard error were it freed (from the support plus
//!   that term), which bounds it.
//! - **Reporting.** A term is reported ([`Estimate`]) only if it dominates the fitted AVAR
//!   (at least half of it) at some measured `tau`, i.e. its slope actually shows in the curve,
//!   and its coefficient is at least 3 standard errors from zero. The second condition keeps
//!   the scatter of the last few points (one to a few degrees of freedom each) from being
//!   reported as a flattening or a rise (even so, the same simulations reported a flicker
//!   term in about 2 % of records that had none). [`Estimate::tau_s`] is where the term
//!   dominates most, the analogue of "the `tau` it was read at". A rate random walk that is
//!   not reported needs a longer recording; [`NoiseFit::upper_bound_1sigma`] still bounds it.
//!   Likewise `Q` needs a higher sample rate, `N` a curve that is not hidden by the others.
//! - **Bias instability** is reported as the conventional flat-region value
//!   `B = min ADEV / sqrt(2 ln 2 / pi) = min ADEV / 0.664` ([`BiasInstabilityReading`]), with
//!   its interval from the edf at the minimum, because that is the number datasheets quote.
//!   Since every other term adds variance it is (in expectation) an upper bound on the model's
//!   flicker coefficient, equal to it only where flicker dominates; the fitted value is
//!   [`NoiseFit::bias_instability_model`].
//!
//! Nothing here allocates: the ADEV functions write into caller-provided slices and return how
//! many entries they wrote, and the fit keeps only 4x4 matrices.
//!
//! ```
//! use gyrocal_core::gyro::allan::{fit_noise, octave_factors, overlapping_adev_from_angle};
//!
//! // A gyro residual angle (rad) sampled at 100 Hz: here a white rate noise of 1e-3 rad/s.
//! let tau0 = 0.01;
//! let mut angle = [0.0; 4097];
//! let mut seed = 1u64;
//! for i in 1..angle.len() {
//!     // A tiny linear congruential generator, uniform in [-0.5, 0.5) (sd 1/sqrt(12)).
//!     seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
//!     let u = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
//!     angle[i] = angle[i - 1] + tau0 * 1e-3 * 12f64.sqrt() * u;
//! }
//! let mut m = [0; 64];
//! let k = octave_factors(angle.len(), &mut m);
//! let (mut taus, mut adev, mut counts) = ([0.0; 64], [0.0; 64], [0; 64]);
//! let n = overlapping_adev_from_angle(&angle, tau0, &m[..k], &mut taus, &mut adev, &mut counts)
//!     .unwrap();
//! let fit = fit_noise(&taus[..n], &adev[..n], &counts[..n], angle.len()).unwrap();
//! let arw = fit.angle_random_walk.unwrap(); // expect 1e-3 * sqrt(0.01) = 1e-4 rad/sqrt(s)
//! assert!((arw.value / 1e-4 - 1.0).abs() < 0.1);
//! assert!(fit.rate_random_walk.is_none()); // needs a longer recording
//! ```

use crate::math::{abs, sq, sqrt};
use crate::math::{invert_spd, solve_spd};

/// `2 ln 2 / pi`: the Allan variance of flicker rate noise per unit `B^2` (IEEE Std 952 Annex
/// C); its square root is the `0.664` of the flat-region reading.
pub const FLICKER_AVAR_FACTOR: f64 = 2.0 * core::f64::consts::LN_2 / core::f64::consts::PI;

/// The most averaging factors [`octave_factors`] can produce (one per bit of `usize`).
pub const MAX_OCTAVE_FACTORS: usize = usize::BITS as usize;

/// Fewest ADEV points [`fit_noise`] accepts: one per model coefficient.
pub const MIN_FIT_POINTS: usize = 4;

/// Share of the fitted AVAR a term must reach at some `tau` to be reported.
const RESOLVED_SHARE: f64 = 0.5;

/// Standard errors a term's coefficient must lie above zero to be reported.
const MIN_SIGNIFICANCE: f64 = 3.0;

/// Iterative-reweighting passes before [`fit_noise`] gives up.
const MAX_ITERATIONS: usize = 100;

/// Largest move of the fitted AVAR between passes, in standard errors of each point, at which
/// the reweighting has converged.
const CONVERGENCE: f64 = 1e-4;

/// Why an Allan computation or fit was refused; each message says what to do.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum AllanError {
    /// The sample interval is zero, negative, NaN or infinite.
    #[error("the sample interval tau0 = {tau0_s} s must be a positive finite number of seconds")]
    InvalidSampleInterval {
        /// The value given (s).
        tau0_s: f64,
    },
    /// An input value is NaN or infinite.
    #[error(
        "{what}[{index}] is not finite (NaN or infinity); cut the series at the gap, or fill it, \
         before computing the Allan deviation"
    )]
    NonFinite {
        /// Which input (`"angle"`, `"taus"`, `"adev"`).
        what: &'static str,
        /// Index of the offending value.
        index: usize,
    },
    /// Too few angle samples for even one second difference.
    #[error("{got} angle sample(s) are too few: the Allan deviation needs at least {need}")]
    TooShort {
        /// Number of samples given.
        got: usize,
        /// Number needed.
        need: usize,
    },
    /// Too few ADEV points for the four-term fit.
    #[error(
        "{got} ADEV point(s) cannot fix the {need} noise coefficients; compute the curve at more \
         averaging factors (e.g. `octave_factors`) or record longer"
    )]
    TooFewPoints {
        /// Number of points given.
        got: usize,
        /// Number needed.
        need: usize,
    },
    /// An averaging factor is zero.
    #[error("m_values[{index}] is 0: averaging factors start at 1 (tau = m tau0)")]
    ZeroFactor {
        /// Index in `m_values`.
        index: usize,
    },
    /// A slice has the wrong length.
    #[error("`{what}` has {got} element(s) but {expected} are needed")]
    LengthMismatch {
        /// Which slice.
        what: &'static str,
        /// Length needed (the exact length, or the minimum for an output slice).
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A count of second differences cannot come from an ADEV of `n_samples` samples.
    #[error(
        "counts[{index}] = {count} is not N - 2m for N = {n_samples} samples and an integer \
         m >= 1; pass the counts written by `overlapping_adev_from_angle` and the series' length"
    )]
    InvalidCount {
        /// Index of the point.
        index: usize,
        /// The count given.
        count: usize,
        /// The number of angle samples given.
        n_samples: usize,
    },
    /// The taus are not strictly increasing and positive.
    #[error(
        "taus[{index}] is not positive and greater than the previous tau; sort the curve by tau"
    )]
    NotIncreasing {
        /// Index of the offending tau.
        index: usize,
    },
    /// An ADEV point is zero or negative.
    #[error(
        "adev[{index}] is {value}: a zero deviation means a noiseless (exactly linear) angle, \
         which has no noise terms to fit"
    )]
    NonPositiveDeviation {
        /// Index of the point.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// The fit's normal equations overflowed.
    #[error(
        "the noise fit overflowed: the ADEV values or taus are at the limits of floating point; \
         express them in other units"
    )]
    Overflow,
    /// The iterative reweighting did not settle.
    #[error(
        "the noise fit did not converge in {iterations} reweighting passes; the curve is \
         probably far from the four-term model (check it for drifts or periodic errors)"
    )]
    FitNotConverged {
        /// Passes made.
        iterations: usize,
    },
}

/// One term of the gyro noise model, in the order of [`NoiseFit::coefficients`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum NoiseTerm {
    /// White angle noise `Q` (rad): `AVAR = 3 Q^2 / tau^2` (white PM; IEEE 952's quantization
    /// noise).
    WhiteAngle,
    /// Angle random walk `N` (rad/sqrt(s)): `AVAR = N^2 / tau` (white FM).
    AngleRandomWalk,
    /// Bias instability `B` (rad/s): `AVAR = (2 ln 2 / pi) B^2` (flicker FM).
    BiasInstability,
    /// Rate random walk `K` (rad/s/sqrt(s)): `AVAR = K^2 tau / 3` (random-walk FM).
    RateRandomWalk,
}

impl NoiseTerm {
    /// The four terms, in coefficient order.
    pub const ALL: [NoiseTerm; 4] = [
        NoiseTerm::WhiteAngle,
        NoiseTerm::AngleRandomWalk,
        NoiseTerm::BiasInstability,
        NoiseTerm::RateRandomWalk,
    ];

    /// Position in [`NoiseFit::coefficients`].
    pub const fn index(self) -> usize {
        match self {
            NoiseTerm::WhiteAngle => 0,
            NoiseTerm::AngleRandomWalk => 1,
            NoiseTerm::BiasInstability => 2,
            NoiseTerm::RateRandomWalk => 3,
        }
    }

    /// Slope of the term's ADEV in log-log: `-1`, `-1/2`, `0`, `+1/2`.
    pub const fn adev_slope(self) -> f64 {
        match self {
            NoiseTerm::WhiteAngle => -1.0,
            NoiseTerm::AngleRandomWalk => -0.5,
            NoiseTerm::BiasInstability => 0.0,
            NoiseTerm::RateRandomWalk => 0.5,
        }
    }

    /// The term's AVAR at `tau_s` per unit coefficient: `tau^-2`, `tau^-1`, `1`, `tau`.
    pub fn avar_basis(self, tau_s: f64) -> f64 {
        match self {
            NoiseTerm::WhiteAngle => 1.0 / (tau_s * tau_s),
            NoiseTerm::AngleRandomWalk => 1.0 / tau_s,
            NoiseTerm::BiasInstability => 1.0,
            NoiseTerm::RateRandomWalk => tau_s,
        }
    }

    /// The AVAR coefficient of a parameter value: `3 Q^2`, `N^2`, `(2 ln 2 / pi) B^2`, `K^2 / 3`.
    pub fn coefficient(self, parameter: f64) -> f64 {
        sq(parameter) * self.scale()
    }

    /// The parameter (`Q`, `N`, `B` or `K`) of a non-negative AVAR coefficient.
    pub fn parameter(self, coefficient: f64) -> f64 {
        sqrt(coefficient / self.scale())
    }

    fn scale(self) -> f64 {
        match self {
            NoiseTerm::WhiteAngle => 3.0,
            NoiseTerm::AngleRandomWalk => 1.0,
            NoiseTerm::BiasInstability => FLICKER_AVAR_FACTOR,
            NoiseTerm::RateRandomWalk => 1.0 / 3.0,
        }
    }
}

/// Averaging factors `m = 1, 2, 4, 8, ...` (octave spacing) up to `(n - 1) / 2`, the largest
/// with at least one second difference in a series of `n` samples. Writes at most `out.len()`
/// of them (all fit in [`MAX_OCTAVE_FACTORS`]) and returns how many.
pub fn octave_factors(n: usize, out: &mut [usize]) -> usize {
    let max_m = n.saturating_sub(1) / 2;
    let mut m = 1usize;
    let mut k = 0;
    while m <= max_m && k < out.len() {
        out[k] = m;
        k += 1;
        match m.checked_mul(2) {
            Some(next) => m = next,
            None => break,
        }
    }
    k
}

/// Overlapping Allan deviation (rad/s) of the rate whose cumulative angle (rad) is sampled
/// every `tau0_s` seconds in `angle` (see the [module docs](self)).
///
/// For each `m` of `m_values` with `N - 2m >= 1` (`N = angle.len()`), in order, writes
/// `tau = m tau0_s` to `taus_out`, the deviation to `adev_out` and the number of second
/// differences `N - 2m` to `counts_out` (what [`adev_confidence`] and [`fit_noise`] need), and
/// returns how many it wrote; larger `m` are skipped. The outputs must be at least as long as
/// `m_values`.
pub fn overlapping_adev_from_angle(
    angle: &[f64],
    tau0_s: f64,
    m_values: &[usize],
    taus_out: &mut [f64],
    adev_out: &mut [f64],
    counts_out: &mut [usize],
) -> Result<usize, AllanError> {
    if !(tau0_s > 0.0) || !tau0_s.is_finite() {
        return Err(AllanError::InvalidSampleInterval { tau0_s });
    }
    for (what, got) in [
        ("taus_out", taus_out.len()),
        ("adev_out", adev_out.len()),
        ("counts_out", counts_out.len()),
    ] {
        if got < m_values.len() {
            return Err(AllanError::LengthMismatch {
                what,
                expected: m_values.len(),
                got,
            });
        }
    }
    if let Some(index) = m_values.iter().position(|&m| m == 0) {
        return Err(AllanError::ZeroFactor { index });
    }
    let n = angle.len();
    if n < 3 {
        return Err(AllanError::TooShort { got: n, need: 3 });
    }
    if let Some(index) = angle.iter().position(|x| !x.is_finite()) {
        return Err(AllanError::NonFinite {
            what: "angle",
            index,
        });
    }
    let mut written = 0;
    for &m in m_values {
        // `m <= (n - 1) / 2` is `n - 2m >= 1` without overflowing `2m`.
        if m > (n - 1) / 2 {
            continue;
        }
        let count = n - 2 * m;
        let sum: f64 = angle[2 * m..]
            .iter()
            .zip(&angle[m..])
            .zip(angle)
            .map(|((a2, a1), a0)| sq(a2 - 2.0 * a1 + a0))
            .sum();
        let tau = m as f64 * tau0_s;
        taus_out[written] = tau;
        adev_out[written] = sqrt(sum / (2.0 * tau * tau * count as f64));
        counts_out[written] = count;
        written += 1;
    }
    Ok(written)
}

/// Equivalent degrees of freedom of the overlapping AVAR at averaging factor `m` from
/// `n_samples` angle samples when `noise` dominates (NIST SP 1065 Table 5; see the
/// [module docs](self)). The formula is clamped to `[1, N - 2m]`: the estimate is a sum of
/// `N - 2m` squares, so it has at least the one degree of freedom of a single square and no
/// more than one per square. NaN unless `1 <= m <= (n_samples - 1) / 2`.
pub fn edf(n_samples: usize, m: usize, noise: NoiseTerm) -> f64 {
    if m == 0 || n_samples < 3 || m > (n_samples - 1) / 2 {
        return f64::NAN;
    }
    let n = n_samples as f64;
    let mf = m as f64;
    let raw = match noise {
        NoiseTerm::WhiteAngle => (n + 1.0) * (n - 2.0 * mf) / (2.0 * (n - mf)),
        NoiseTerm::AngleRandomWalk => {
            (3.0 * (n - 1.0) / (2.0 * mf) - 2.0 * (n - 2.0) / n) * 4.0 * mf * mf
                / (4.0 * mf * mf + 5.0)
        }
        NoiseTerm::BiasInstability if m == 1 => 2.0 * sq(n - 2.0) / (2.3 * n - 4.9),
        NoiseTerm::BiasInstability => 5.0 * n * n / (4.0 * mf * (n + 3.0 * mf)),
        NoiseTerm::RateRandomWalk => {
            (n - 2.0) / (mf * sq(n - 3.0)) * (sq(n - 1.0) - 3.0 * mf * (n - 1.0) + 4.0 * mf * mf)
        }
    };
    // `n = 3` makes the random-walk formula divide by zero; the clamp turns that into the
    // single square it is.
    let count = n - 2.0 * mf;
    if raw.is_finite() {
        raw.clamp(1.0, count)
    } else {
        count
    }
}

/// Factors `(lower, upper)` that turn an ADEV estimate with `edf` degrees of freedom into its
/// `sigmas`-sigma confidence interval `[lower ADEV, upper ADEV]` (two-sided probability
/// `erf(sigmas / sqrt(2))`, 68.3 % for `sigmas = 1`), from the Wilson-Hilferty chi-square
/// quantiles (see the [module docs](self)). `upper` is infinite when the approximated lower
/// quantile is not positive (`edf` below about 0.6 at 1 sigma). NaN for `edf <= 0`,
/// `sigmas < 0` or non-finite arguments.
pub fn confidence_factors(edf: f64, sigmas: f64) -> (f64, f64) {
    if !(edf > 0.0) || !edf.is_finite() || !(sigmas >= 0.0) || !sigmas.is_finite() {
        return (f64::NAN, f64::NAN);
    }
    let h = 2.0 / (9.0 * edf);
    let spread = sigmas * sqrt(h);
    // chi2_p / edf = base^3, and the ADEV factor is sqrt(edf / chi2_p) = base^(-3/2).
    let factor = |base: f64| {
        if base > 0.0 {
            1.0 / sqrt(base * base * base)
        } else {
            f64::INFINITY
        }
    };
    (factor(1.0 - h + spread), factor(1.0 - h - spread))
}

/// 1-sigma confidence factors of each point of an ADEV curve computed from `n_samples` angle
/// samples, for the noise type `noise` (use [`NoiseTerm::AngleRandomWalk`] for white rate
/// noise, the usual choice when the noise type is unknown). `counts` are the second-difference
/// counts written by [`overlapping_adev_from_angle`]; the factors go to `lower_out` and
/// `upper_out` (at least as long as `counts`) as in [`confidence_factors`]. Returns
/// `counts.len()`.
pub fn adev_confidence(
    n_samples: usize,
    counts: &[usize],
    noise: NoiseTerm,
    lower_out: &mut [f64],
    upper_out: &mut [f64],
) -> Result<usize, AllanError> {
    for (what, got) in [
        ("lower_out", lower_out.len()),
        ("upper_out", upper_out.len()),
    ] {
        if got < counts.len() {
            return Err(AllanError::LengthMismatch {
                what,
                expected: counts.len(),
                got,
            });
        }
    }
    for (index, &count) in counts.iter().enumerate() {
        let m = factor_from_count(n_samples, count, index)?;
        (lower_out[index], upper_out[index]) = confidence_factors(edf(n_samples, m, noise), 1.0);
    }
    Ok(counts.len())
}

/// The averaging factor `m = (N - count) / 2` behind a second-difference count.
fn factor_from_count(n_samples: usize, count: usize, index: usize) -> Result<usize, AllanError> {
    let invalid = AllanError::InvalidCount {
        index,
        count,
        n_samples,
    };
    if count == 0 || count + 2 > n_samples || !(n_samples - count).is_multiple_of(2) {
        return Err(invalid);
    }
    Ok((n_samples - count) / 2)
}

/// One noise parameter from [`fit_noise`], with its 1-sigma interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Estimate {
    /// The parameter (`Q` rad, `N` rad/sqrt(s), `B` rad/s or `K` rad/s/sqrt(s)).
    pub value: f64,
    /// Lower end of the 1-sigma interval (the coefficient's `a - sigma_a`, at least 0, mapped
    /// to the parameter).
    pub lower: f64,
    /// Upper end of the 1-sigma interval (from `a + sigma_a`).
    pub upper: f64,
    /// The `tau` (s) of the curve where the term's share of the fitted AVAR is largest: where
    /// the curve shows this term most clearly.
    pub tau_s: f64,
    /// That share, in `[0.5, 1]`.
    pub share: f64,
}

/// The conventional bias-instability reading at the minimum of the ADEV curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BiasInstabilityReading {
    /// `B = min ADEV / sqrt(2 ln 2 / pi)` (rad/s).
    pub value: f64,
    /// Lower end of its 1-sigma interval (from the edf at the minimum).
    pub lower: f64,
    /// Upper end of its 1-sigma interval.
    pub upper: f64,
    /// `tau` of the minimum (s).
    pub tau_s: f64,
    /// The minimum ADEV itself (rad/s).
    pub adev_min: f64,
    /// Equivalent degrees of freedom at the minimum (from the fitted mix of terms).
    pub edf: f64,
    /// The minimum lies strictly inside the curve. When `false` the curve is still falling at
    /// its longest tau (or rising from its shortest), no flat region was seen and `value` only
    /// bounds `B` from above.
    pub interior: bool,
}

/// The noise terms fitted to an ADEV curve by [`fit_noise`] (method in the
/// [module docs](self)). A term is `None` when it never dominates the curve or is not
/// significantly above zero.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseFit {
    /// White angle noise `Q` (rad). `None`: hidden by the other terms even at the shortest tau
    /// (a higher sample rate would show it).
    pub white_angle: Option<Estimate>,
    /// Angle random walk `N` (rad/sqrt(s)).
    pub angle_random_walk: Option<Estimate>,
    /// Bias instability as the flat-region reading (the number usually quoted).
    pub bias_instability: BiasInstabilityReading,
    /// Bias instability `B` (rad/s) from the fitted constant term.
    pub bias_instability_model: Option<Estimate>,
    /// Rate random walk `K` (rad/s/sqrt(s)). `None`: the curve does not (significantly) reach
    /// the `+1/2` slope; it needs a longer recording.
    pub rate_random_walk: Option<Estimate>,
    /// AVAR coefficients `(3 Q^2, N^2, (2 ln 2 / pi) B^2, K^2 / 3)`, indexed by
    /// [`NoiseTerm::index`]; zero for terms outside the fitted support.
    pub coefficients: [f64; 4],
    /// Covariance of the coefficients on the fitted support (zero rows and columns elsewhere),
    /// scaled by `variance_factor`.
    pub covariance: [[f64; 4]; 4],
    /// Standard error of each coefficient: on the support from `covariance`; for a coefficient
    /// fitted as zero, its standard error with that term freed (infinite if it cannot be told
    /// apart from the others).
    pub sigma: [f64; 4],
    /// Weighted sum of squared residuals at the solution.
    pub chi2: f64,
    /// Points minus coefficients on the support.
    pub dof: usize,
    /// `max(1, chi2 / dof)`, applied to `covariance` and `sigma`.
    pub variance_factor: f64,
    /// Reweighting passes made.
    pub iterations: usize,
}

impl NoiseFit {
    /// The fitted Allan variance at `tau_s` (rad^2/s^2).
    pub fn avar(&self, tau_s: f64) -> f64 {
        model_avar(&self.coefficients, tau_s)
    }

    /// The fitted Allan deviation at `tau_s` (rad/s).
    pub fn adev(&self, tau_s: f64) -> f64 {
        sqrt(self.avar(tau_s))
    }

    /// The 1-sigma upper bound of a term's parameter, `parameter(a + sigma_a)`: what can be
    /// said of a term that is `None` (e.g. "K below this; a longer recording would tell").
    pub fn upper_bound_1sigma(&self, term: NoiseTerm) -> f64 {
        let j = term.index();
        term.parameter(self.coefficients[j] + self.sigma[j])
    }
}

/// Fits the four-term noise model to an overlapping ADEV curve (method in the
/// [module docs](self)).
///
/// `taus` (s, strictly increasing), `adev` (rad/s) and `counts` (second differences per point)
/// are as written by [`overlapping_adev_from_angle`] from `n_samples` angle samples, which set
/// each point's degrees of freedom. Octave-spaced factors ([`octave_factors`]) are the
/// intended input; denser spacing adds little information and more correlation between
/// points, which the covariance does not model.
pub fn fit_noise(
    taus: &[f64],
    adev: &[f64],
    counts: &[usize],
    n_samples: usize,
) -> Result<NoiseFit, AllanError> {
    let points = taus.len();
    for (what, got) in [("adev", adev.len()), ("counts", counts.len())] {
        if got != points {
            return Err(AllanError::LengthMismatch {
                what,
                expected: points,
                got,
            });
        }
    }
    if points < MIN_FIT_POINTS {
        return Err(AllanError::TooFewPoints {
            got: points,
            need: MIN_FIT_POINTS,
        });
    }
    for i in 0..points {
        if !taus[i].is_finite() {
            return Err(AllanError::NonFinite {
                what: "taus",
                index: i,
            });
        }
        if !(taus[i] > 0.0) || (i > 0 && !(taus[i] > taus[i - 1])) {
            return Err(AllanError::NotIncreasing { index: i });
        }
        if !adev[i].is_finite() {
            return Err(AllanError::NonFinite {
                what: "adev",
                index: i,
            });
        }
        if !(adev[i] > 0.0) {
            return Err(AllanError::NonPositiveDeviation {
                index: i,
                value: adev[i],
            });
        }
        factor_from_count(n_samples, counts[i], i)?;
    }
    let curve = Curve {
        taus,
        adev,
        counts,
        n_samples,
    };

    // Iterative reweighting. The weights fall as the model rises, so the plain iteration can
    // overshoot and alternate about the solution (successive steps of opposite sign, in ratios
    // near -0.75 in simulations) as well as creep up to it (ratios near +0.6). A pass whose
    // step reverses the previous one (negative inner product in the metric of the normal
    // matrix) therefore moves only halfway, which turns an alternation of ratio `r` into one
    // of `(1 + r) / 2`; the others are taken in full. The result is the NNLS solution of the
    // last pass, within the tolerance of the model that weighted it.
    let mut weighting: Option<[f64; 4]> = None;
    let mut previous_step: Option<[f64; 4]> = None;
    let mut solution = None;
    for iteration in 1..=MAX_ITERATIONS {
        let (h, g) = curve.normal_equations(weighting.as_ref());
        let Some((next, next_support)) = nnls(&h, &g) else {
            return Err(AllanError::Overflow);
        };
        let Some(old) = weighting else {
            weighting = Some(next);
            continue;
        };
        // Converged when the fitted curve moved by far less than any point's standard error.
        let settled = (0..points).all(|i| {
            let change = abs(model_avar(&next, taus[i]) - model_avar(&old, taus[i]));
            change <= CONVERGENCE * sqrt(1.0 / curve.weight(i, Some(&old)))
        });
        if settled {
            solution = Some((next, next_support, iteration));
            break;
        }
        let step: [f64; 4] = core::array::from_fn(|j| next[j] - old[j]);
        let reverses = previous_step.is_some_and(|p| {
            let mut dot = 0.0;
            for r in 0..4 {
                for c in 0..4 {
                    dot += step[r] * h[r][c] * p[c];
                }
            }
            dot < 0.0
        });
        let fraction = if reverses { 0.5 } else { 1.0 };
        weighting = Some(core::array::from_fn(|j| old[j] + fraction * step[j]));
        previous_step = Some(step);
    }
    let Some((a, support, iterations)) = solution else {
        return Err(AllanError::FitNotConverged {
            iterations: MAX_ITERATIONS,
        });
    };

    // Covariance and chi2 with the weights of the solution itself.
    let (h, _) = curve.normal_equations(Some(&a));
    let chi2: f64 = (0..points)
        .map(|i| {
            let (tau, y) = (taus[i], sq(adev[i]));
            sq(y - model_avar(&a, tau)) * curve.weight(i, Some(&a))
        })
        .sum();
    let dof = points - support.count_ones() as usize;
    let variance_factor = if dof > 0 {
        (chi2 / dof as f64).max(1.0)
    } else {
        1.0
    };
    // The normal matrix at the solution's own weights is not the one the last pass solved;
    // should it be singular, the coefficients are undetermined and their errors infinite.
    let mut covariance = [[0.0; 4]; 4];
    let mut sigma = [f64::INFINITY; 4];
    if let Some(inv) = invert_spd(&restrict(&h, support)) {
        for i in 0..4 {
            for j in 0..4 {
                if in_support(support, i) && in_support(support, j) {
                    covariance[i][j] = inv[i][j] * variance_factor;
                }
            }
            if in_support(support, i) {
                sigma[i] = sqrt(covariance[i][i]);
            }
        }
    }
    for j in 0..4 {
        if !in_support(support, j)
            && let Some(inv) = invert_spd(&restrict(&h, support | (1 << j)))
        {
            sigma[j] = sqrt(inv[j][j] * variance_factor);
        }
    }

    let estimate = |term: NoiseTerm| -> Option<Estimate> {
        let j = term.index();
        if !(a[j] > 0.0 && a[j] >= MIN_SIGNIFICANCE * sigma[j]) {
            return None;
        }
        let (mut tau_s, mut share) = (taus[0], 0.0);
        for &tau in taus {
            let s = a[j] * term.avar_basis(tau) / model_avar(&a, tau);
            if s > share {
                (tau_s, share) = (tau, s);
            }
        }
        (share >= RESOLVED_SHARE).then(|| Estimate {
            value: term.parameter(a[j]),
            lower: term.parameter((a[j] - sigma[j]).max(0.0)),
            upper: term.parameter(a[j] + sigma[j]),
            tau_s,
            share,
        })
    };

    let mut i_min = 0;
    for i in 1..points {
        if adev[i] < adev[i_min] {
            i_min = i;
        }
    }
    let edf_min = curve.edf_mixed(i_min, &a);
    let (lower_factor, upper_factor) = confidence_factors(edf_min, 1.0);
    let b_flat = adev[i_min] / sqrt(FLICKER_AVAR_FACTOR);
    let bias_instability = BiasInstabilityReading {
        value: b_flat,
        lower: b_flat * lower_factor,
        upper: b_flat * upper_factor,
        tau_s: taus[i_min],
        adev_min: adev[i_min],
        edf: edf_min,
        interior: i_min > 0 && i_min + 1 < points,
    };

    Ok(NoiseFit {
        white_angle: estimate(NoiseTerm::WhiteAngle),
        angle_random_walk: estimate(NoiseTerm::AngleRandomWalk),
        bias_instability,
        bias_instability_model: estimate(NoiseTerm::BiasInstability),
        rate_random_walk: estimate(NoiseTerm::RateRandomWalk),
        coefficients: a,
        covariance,
        sigma,
        chi2,
        dof,
        variance_factor,
        iterations,
    })
}

/// A validated ADEV curve.
struct Curve<'a> {
    taus: &'a [f64],
    adev: &'a [f64],
    counts: &'a [usize],
    n_samples: usize,
}

impl Curve<'_> {
    fn m(&self, i: usize) -> usize {
        (self.n_samples - self.counts[i]) / 2
    }

    /// Each term's AVAR contribution at point `i`, paired with its edf there.
    fn terms(&self, i: usize, a: &[f64; 4]) -> [(f64, f64); 4] {
        let (tau, m) = (self.taus[i], self.m(i));
        NoiseTerm::ALL.map(|t| (a[t.index()] * t.avar_basis(tau), edf(self.n_samples, m, t)))
    }

    /// `1 / var(AVAR_hat)` at point `i`: from the model `a` (`sum 2 s_j^2 / edf_j`), or before
    /// there is one from the measured AVAR with the white-FM edf.
    fn weight(&self, i: usize, a: Option<&[f64; 4]>) -> f64 {
        match a {
            None => {
                edf(self.n_samples, self.m(i), NoiseTerm::AngleRandomWalk)
                    / (2.0 * sq(sq(self.adev[i])))
            }
            Some(a) => {
                1.0 / self
                    .terms(i, a)
                    .iter()
                    .map(|&(s, e)| 2.0 * s * s / e)
                    .sum::<f64>()
            }
        }
    }

    /// Effective edf at point `i` of the mix of terms in `a`: `S^2 / sum s_j^2 / edf_j`.
    fn edf_mixed(&self, i: usize, a: &[f64; 4]) -> f64 {
        let terms = self.terms(i, a);
        let total: f64 = terms.iter().map(|&(s, _)| s).sum();
        let denominator: f64 = terms.iter().map(|&(s, e)| s * s / e).sum();
        total * total / denominator
    }

    /// Weighted normal equations `H a = g` of the linear model in the four coefficients.
    fn normal_equations(&self, a: Option<&[f64; 4]>) -> ([[f64; 4]; 4], [f64; 4]) {
        let mut h = [[0.0; 4]; 4];
        let mut g = [0.0; 4];
        for i in 0..self.taus.len() {
            let w = self.weight(i, a);
            let f = NoiseTerm::ALL.map(|t| t.avar_basis(self.taus[i]));
            let y = sq(self.adev[i]);
            for r in 0..4 {
                g[r] += w * f[r] * y;
                for c in 0..4 {
                    h[r][c] += w * f[r] * f[c];
                }
            }
        }
        (h, g)
    }
}

fn model_avar(a: &[f64; 4], tau: f64) -> f64 {
    NoiseTerm::ALL
        .iter()
        .map(|t| a[t.index()] * t.avar_basis(tau))
        .sum()
}

fn in_support(support: u8, j: usize) -> bool {
    support & (1 << j) != 0
}

/// `h` with the rows and columns outside `support` replaced by the identity's, so a 4x4 solve
/// fixes those coefficients at zero and leaves the others to the restricted problem.
fn restrict(h: &[[f64; 4]; 4], support: u8) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            out[i][j] = if in_support(support, i) && in_support(support, j) {
                h[i][j]
            } else if i == j {
                1.0
            } else {
                0.0
            };
        }
    }
    out
}

/// Non-negative least squares on the normal equations, exactly: the optimum is the
/// unconstrained solution on its support, so the best feasible one of the 15 supports is it.
/// For a support's solution `H a = g` holds there, so its cost is `const - a . g` and the best
/// is the largest `a . g` (a sum of non-negative terms: no cancellation). Returns the
/// coefficients and the support as a bit mask; `None` only if no support can be solved, which
/// takes an overflowed `h` (every single-term support has the positive 1x1 system `h_jj`).
fn nnls(h: &[[f64; 4]; 4], g: &[f64; 4]) -> Option<([f64; 4], u8)> {
    let mut best = None;
    let mut best_gain = f64::NEG_INFINITY;
    for support in 1u8..16 {
        let mut rhs = [0.0; 4];
        for j in 0..4 {
            if in_support(support, j) {
                rhs[j] = g[j];
            }
        }
        let Some(a) = solve_spd(&restrict(h, support), &rhs) else {
            continue;
        };
        if a.iter().any(|&x| !(x >= 0.0)) {
            continue;
        }
        let gain: f64 = (0..4).map(|j| a[j] * g[j]).sum();
        if gain > best_gain {
            best_gain = gain;
            best = Some((a, support));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use rand_distr::{Distribution, StandardNormal};
    use std::vec;
    use std::vec::Vec;

    /// An ADEV curve at octave factors: `(taus, adev, counts)`.
    fn octave_curve(angle: &[f64], tau0: f64) -> (Vec<f64>, Vec<f64>, Vec<usize>) {
        let mut m = [0; MAX_OCTAVE_FACTORS];
        let k = octave_factors(angle.len(), &mut m);
        let (mut taus, mut adev, mut counts) = (vec![0.0; k], vec![0.0; k], vec![0; k]);
        let n =
            overlapping_adev_from_angle(angle, tau0, &m[..k], &mut taus, &mut adev, &mut counts)
                .unwrap();
        assert_eq!(n, k);
        (taus, adev, counts)
    }

    fn gauss(rng: &mut StdRng) -> f64 {
        StandardNormal.sample(rng)
    }

    /// Cumulative angle of `n` samples of a rate with angle random walk `arw` (white rate of
    /// standard deviation `arw / sqrt(tau0)`) and rate random walk `rrw` (the rate steps by
    /// `rrw sqrt(tau0)` per sample), plus white angle noise `q` on each sample.
    fn simulate(n: usize, tau0: f64, arw: f64, rrw: f64, q: f64, seed: u64) -> Vec<f64> {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut angle = Vec::with_capacity(n);
        let (mut theta, mut walk) = (0.0, 0.0);
        for _ in 0..n {
            angle.push(theta + q * gauss(&mut rng));
            walk += rrw * sqrt(tau0) * gauss(&mut rng);
            let rate = 0.3 + walk + arw / sqrt(tau0) * gauss(&mut rng);
            theta += rate * tau0;
        }
        angle
    }

    fn rel(got: f64, want: f64) -> f64 {
        abs(got / want - 1.0)
    }

    #[test]
    fn octave_factors_stop_at_one_difference() {
        let mut out = [0; MAX_OCTAVE_FACTORS];
        assert_eq!(octave_factors(0, &mut out), 0);
        assert_eq!(octave_factors(2, &mut out), 0);
        assert_eq!(octave_factors(3, &mut out), 1);
        let k = octave_factors(17, &mut out);
        assert_eq!(&out[..k], &[1, 2, 4, 8]);
        let k = octave_factors(16, &mut out);
        assert_eq!(&out[..k], &[1, 2, 4]);
        assert_eq!(octave_factors(usize::MAX, &mut out), 63);
        let mut short = [0; 2];
        assert_eq!(octave_factors(1000, &mut short), 2);
    }

    #[test]
    fn adev_by_hand_and_skipped_factors() {
        // Second differences of 0, 1, 4, 9, 16 at m = 1 are all 2; at m = 2 one of 8.
        let angle = [0.0, 1.0, 4.0, 9.0, 16.0];
        let (mut taus, mut adev, mut counts) = ([0.0; 4], [0.0; 4], [0; 4]);
        let n = overlapping_adev_from_angle(
            &angle,
            0.5,
            &[1, 3, 2, usize::MAX],
            &mut taus,
            &mut adev,
            &mut counts,
        )
        .unwrap();
        assert_eq!(n, 2);
        assert_eq!(&counts[..2], &[3, 1]);
        assert_eq!(&taus[..2], &[0.5, 1.0]);
        assert!(rel(adev[0], sqrt(3.0 * 4.0 / (2.0 * 0.25 * 3.0))) < 1e-15);
        assert!(rel(adev[1], sqrt(64.0 / 2.0)) < 1e-15);
    }

    #[test]
    fn edf_and_confidence_factors() {
        // Riley's white-FM formula, by hand for N = 1025, m = 4.
        let want = (3.0 * 1024.0 / 8.0 - 2.0 * 1023.0 / 1025.0) * 64.0 / 69.0;
        assert!(rel(edf(1025, 4, NoiseTerm::AngleRandomWalk), want) < 1e-14);
        // Every formula stays within [1, N - 2m], including at the ends of the range.
        for t in NoiseTerm::ALL {
            for (n, m) in [
                (3, 1),
                (4, 1),
                (1001, 1),
                (1001, 2),
                (1001, 250),
                (1001, 500),
            ] {
                let e = edf(n, m, t);
                assert!((1.0..=(n - 2 * m) as f64).contains(&e), "{t:?} {n} {m} {e}");
            }
        }
        assert!(edf(10, 0, NoiseTerm::WhiteAngle).is_nan());
        assert!(edf(10, 5, NoiseTerm::WhiteAngle).is_nan());
        // Wilson-Hilferty against exact chi-square quantiles (15.87 % and 84.13 %).
        for (nu, lo, hi) in [(10.0, 5.68062, 14.32551), (100.0, 85.90533, 114.09527)] {
            let (l, u) = confidence_factors(nu, 1.0);
            assert!(rel(l, sqrt(nu / hi)) < 2e-3, "{nu}");
            assert!(rel(u, sqrt(nu / lo)) < 2e-3, "{nu}");
        }
        let (l, u) = confidence_factors(1e6, 1.0);
        assert!(rel(1.0 - l, 1.0 / sqrt(2e6)) < 1e-2 && rel(u - 1.0, 1.0 / sqrt(2e6)) < 1e-2);
        assert_eq!(confidence_factors(0.3, 1.0).1, f64::INFINITY);
        assert!(confidence_factors(0.0, 1.0).0.is_nan());
        assert!(confidence_factors(5.0, f64::NAN).0.is_nan());
    }

    #[test]
    fn white_rate_noise_gives_arw() {
        let (tau0, arw) = (0.01, 1e-4);
        let n = (1 << 18) + 1;
        let angle = simulate(n, tau0, arw, 0.0, 0.0, 11);
        let (taus, adev, counts) = octave_curve(&angle, tau0);
        let (mut lo, mut hi) = (vec![0.0; taus.len()], vec![0.0; taus.len()]);
        adev_confidence(n, &counts, NoiseTerm::AngleRandomWalk, &mut lo, &mut hi).unwrap();
        for i in [0, 3, 6, 9, 12] {
            let want = arw / sqrt(taus[i]);
            // The 1-sigma interval is checked for coverage in `white_fm_interval_coverage`;
            // here each point must lie in its 3-sigma interval.
            let m = (n - counts[i]) / 2;
            let (l3, u3) = confidence_factors(edf(n, m, NoiseTerm::AngleRandomWalk), 3.0);
            assert!(
                adev[i] * l3 <= want && want <= adev[i] * u3,
                "tau {}",
                taus[i]
            );
        }
        let fit = fit_noise(&taus, &adev, &counts, n).unwrap();
        let n_fit = fit.angle_random_walk.unwrap();
        assert!(rel(n_fit.value, arw) < 0.05, "{}", n_fit.value);
        assert!(n_fit.lower <= n_fit.value && n_fit.value <= n_fit.upper);
        assert!(fit.white_angle.is_none());
        assert!(fit.rate_random_walk.is_none());
        // The scatter of the last points (edf near 1) is not taken for a flat region.
        assert!(fit.bias_instability_model.is_none());
        assert!(
            fit.upper_bound_1sigma(NoiseTerm::RateRandomWalk)
                .is_finite()
        );
    }

    #[test]
    fn white_fm_interval_coverage() {
        // Over many short records the 1-sigma interval holds the truth about 68 % of the time.
        let (tau0, arw, n, runs) = (0.01, 1e-3, 4097, 300);
        let mut covered = [0usize; 2];
        for run in 0..runs {
            let angle = simulate(n, tau0, arw, 0.0, 0.0, 1000 + run);
            let m = [8, 64];
            let (mut taus, mut adev, mut counts) = ([0.0; 2], [0.0; 2], [0; 2]);
            overlapping_adev_from_angle(&angle, tau0, &m, &mut taus, &mut adev, &mut counts)
                .unwrap();
            let (mut lo, mut hi) = ([0.0; 2], [0.0; 2]);
            adev_confidence(n, &counts, NoiseTerm::AngleRandomWalk, &mut lo, &mut hi).unwrap();
            for k in 0..2 {
                let want = arw / sqrt(taus[k]);
                if adev[k] * lo[k] <= want && want <= adev[k] * hi[k] {
                    covered[k] += 1;
                }
            }
        }
        for c in covered {
            let p = c as f64 / runs as f64;
            assert!((0.60..=0.76).contains(&p), "{p}");
        }
    }

    #[test]
    fn rate_random_walk_on_a_long_record() {
        // The +1/2 slope takes over from the ARW at sqrt(3) N / K = 50 s of a 10486 s record.
        let (tau0, arw) = (0.01, 1e-4);
        let rrw = sqrt(3.0) * arw / 50.0;
        let n = (1 << 20) + 1;
        let angle = simulate(n, tau0, arw, rrw, 0.0, 12);
        let (taus, adev, counts) = octave_curve(&angle, tau0);
        let fit = fit_noise(&taus, &adev, &counts, n).unwrap();
        let k = fit.rate_random_walk.unwrap();
        let n_fit = fit.angle_random_walk.unwrap();
        assert!(rel(k.value, rrw) < 0.2, "{}", k.value);
        assert!(k.tau_s > 50.0 && k.share > 0.5);
        assert!(rel(n_fit.value, arw) < 0.05);

        // The first 41 s never leave the ARW region: K is not reported.
        let short = &angle[..4096];
        let (taus, adev, counts) = octave_curve(short, tau0);
        let fit = fit_noise(&taus, &adev, &counts, short.len()).unwrap();
        assert!(fit.rate_random_walk.is_none());
    }

    #[test]
    fn white_angle_noise_gives_q() {
        let (tau0, q) = (0.01, 1e-4);
        let n = 1 << 17;
        let angle = simulate(n, tau0, 0.0, 0.0, q, 13);
        let (taus, adev, counts) = octave_curve(&angle, tau0);
        let slope = libm::log(adev[10] / adev[0]) / libm::log(taus[10] / taus[0]);
        assert!(abs(slope + 1.0) < 0.05);
        let fit = fit_noise(&taus, &adev, &counts, n).unwrap();
        let q_fit = fit.white_angle.unwrap();
        assert!(rel(q_fit.value, q) < 0.1);
        assert!(fit.angle_random_walk.is_none());
    }

    #[test]
    fn arw_plus_white_angle_noise() {
        // The gyro-versus-attitude residual: the gyro's ARW plus the optical reference's white
        // angle noise, crossing over at 3 Q^2 / N^2 = 0.75 s.
        let (tau0, arw, q) = (0.01, 1e-4, 5e-5);
        let n = (1 << 18) + 1;
        let angle = simulate(n, tau0, arw, 0.0, q, 14);
        let (taus, adev, counts) = octave_curve(&angle, tau0);
        let fit = fit_noise(&taus, &adev, &counts, n).unwrap();
        let (n_fit, q_fit) = (fit.angle_random_walk.unwrap(), fit.white_angle.unwrap());
        assert!(rel(n_fit.value, arw) < 0.05);
        assert!(rel(q_fit.value, q) < 0.1);
        assert!(q_fit.tau_s < 0.75 && n_fit.tau_s > 0.75);
        assert!(fit.rate_random_walk.is_none());
    }

    #[test]
    fn exact_four_term_curve() {
        // Crossovers Q-N at 0.1 s, N-B at 100 s, B-K at 1000 s; noise-free ADEV values.
        let (tau0, n) = (0.01, (1 << 22) + 1);
        let arw = 1e-4;
        let q = arw * sqrt(0.1 / 3.0);
        let b = arw / sqrt(100.0 * FLICKER_AVAR_FACTOR);
        let k = sqrt(3.0 * FLICKER_AVAR_FACTOR / 1e3) * b;
        let truth = [q, arw, b, k];
        let mut m = [0; MAX_OCTAVE_FACTORS];
        let points = octave_factors(n, &mut m);
        let (mut taus, mut adev, mut counts) = ([0.0; 32], [0.0; 32], [0; 32]);
        for i in 0..points {
            taus[i] = m[i] as f64 * tau0;
            counts[i] = n - 2 * m[i];
            let avar: f64 = NoiseTerm::ALL
                .iter()
                .map(|t| t.coefficient(truth[t.index()]) * t.avar_basis(taus[i]))
                .sum();
            adev[i] = sqrt(avar);
        }
        let fit = fit_noise(&taus[..points], &adev[..points], &counts[..points], n).unwrap();
        let estimates = [
            fit.white_angle,
            fit.angle_random_walk,
            fit.bias_instability_model,
            fit.rate_random_walk,
        ];
        for (e, want) in estimates.iter().zip(truth) {
            let e = e.unwrap();
            assert!(rel(e.value, want) < 1e-6, "{e:?} vs {want}");
        }
        let flat = fit.bias_instability;
        assert!(flat.interior && flat.tau_s > 100.0 && flat.tau_s < 1e3);
        // The reading is the curve's minimum, above B by the other terms' share there.
        let adev_min = adev[..points].iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(flat.adev_min, adev_min);
        assert!(rel(flat.value, adev_min / sqrt(FLICKER_AVAR_FACTOR)) < 1e-15);
        assert!(flat.value > b && flat.value < 1.3 * b);
        assert!(flat.lower < flat.value && flat.value < flat.upper);
        assert!(rel(fit.adev(taus[5]), adev[5]) < 1e-9);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let angle = [0.0, 1.0, 2.0, 4.0, 5.0];
        let (mut t, mut a, mut c) = ([0.0; 2], [0.0; 2], [0; 2]);
        let mut run = |angle: &[f64], tau0: f64, m: &[usize]| {
            overlapping_adev_from_angle(angle, tau0, m, &mut t, &mut a, &mut c)
        };
        for tau0 in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                run(&angle, tau0, &[1]),
                Err(AllanError::InvalidSampleInterval { .. })
            ));
        }
        assert_eq!(
            run(&[0.0, 1.0, f64::NAN, 3.0], 1.0, &[1]),
            Err(AllanError::NonFinite {
                what: "angle",
                index: 2
            })
        );
        assert_eq!(
            run(&[0.0, 1.0], 1.0, &[1]),
            Err(AllanError::TooShort { got: 2, need: 3 })
        );
        assert_eq!(
            run(&angle, 1.0, &[1, 0]),
            Err(AllanError::ZeroFactor { index: 1 })
        );
        assert_eq!(
            run(&angle, 1.0, &[1, 2, 4]),
            Err(AllanError::LengthMismatch {
                what: "taus_out",
                expected: 3,
                got: 2
            })
        );
        let (mut lo, mut hi) = ([0.0; 1], [0.0; 2]);
        assert!(matches!(
            adev_confidence(5, &[3, 1], NoiseTerm::WhiteAngle, &mut lo, &mut hi),
            Err(AllanError::LengthMismatch {
                what: "lower_out",
                ..
            })
        ));
        let mut lo = [0.0; 2];
        assert_eq!(
            adev_confidence(5, &[3, 2], NoiseTerm::WhiteAngle, &mut lo, &mut hi),
            Err(AllanError::InvalidCount {
                index: 1,
                count: 2,
                n_samples: 5
            })
        );

        let taus = [1.0, 2.0, 4.0, 8.0];
        let adev = [1.0, 0.7, 0.5, 0.35];
        let counts = [31, 29, 25, 17];
        assert!(fit_noise(&taus, &adev, &counts, 33).is_ok());
        assert_eq!(
            fit_noise(&taus, &adev[..3], &counts, 33),
            Err(AllanError::LengthMismatch {
                what: "adev",
                expected: 4,
                got: 3
            })
        );
        assert_eq!(
            fit_noise(&taus[..3], &adev[..3], &counts[..3], 33),
            Err(AllanError::TooFewPoints { got: 3, need: 4 })
        );
        assert_eq!(
            fit_noise(&[1.0, 2.0, 2.0, 8.0], &adev, &counts, 33),
            Err(AllanError::NotIncreasing { index: 2 })
        );
        assert_eq!(
            fit_noise(&taus, &[1.0, 0.7, f64::NAN, 0.35], &counts, 33),
            Err(AllanError::NonFinite {
                what: "adev",
                index: 2
            })
        );
        assert_eq!(
            fit_noise(&taus, &[1.0, 0.0, 0.5, 0.35], &counts, 33),
            Err(AllanError::NonPositiveDeviation {
                index: 1,
                value: 0.0
            })
        );
        assert_eq!(
            fit_noise(&taus, &adev, &counts, 34),
            Err(AllanError::InvalidCount {
                index: 0,
                count: 31,
                n_samples: 34
            })
        );
        // An ADEV so small that its square underflows leaves nothing to solve.
        assert_eq!(
            fit_noise(&taus, &[1e-160, 1e-160, 1e-160, 1e-160], &counts, 33),
            Err(AllanError::Overflow)
        );
        // The messages render (they are what the command line shows).
        use std::string::ToString;
        assert!(
            AllanError::TooShort { got: 2, need: 3 }
                .to_string()
                .contains("at least 3")
        );
    }
}
