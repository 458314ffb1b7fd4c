//! The gyro calibration in a gyro engineer's units, with every value's uncertainty: the
//! fit's statistical standard deviation and, when the reference's budget was made
//! ([`crate::budget`]), the reference's, the total and the share of each source.

use crate::budget::GyroBudget;
use gyrocal_core::gyro::{
    G2_PRODUCTS, GyroFit, Linearity, N_PARAMS, PARAMETER_NAMES, STANDARD_GRAVITY, asymmetry_index,
    g2_index, nonlinearity_cubic_index, nonlinearity_quadratic_index,
};
use nalgebra::{Matrix3, SMatrix};

/// A number with its standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Value {
    /// The estimate.
    pub value: f64,
    /// Its statistical standard deviation (the fit's; 0 for a fixed term).
    pub std: f64,
    /// The reference's standard deviation, all its sources together (when the budget was
    /// made).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub std_reference: Option<f64>,
    /// Statistical and reference together.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub std_total: Option<f64>,
    /// The standard deviation from each source alone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub budget: Option<SourceShares>,
}

impl Value {
    /// A value with its statistical standard deviation only.
    pub fn new(value: f64, std: f64) -> Self {
        Value {
            value,
            std,
            std_reference: None,
            std_total: None,
            budget: None,
        }
    }

    /// The total standard deviation when the budget was made, the statistical one otherwise.
    pub fn uncertainty(&self) -> f64 {
        self.std_total.unwrap_or(self.std)
    }
}

/// A value's standard deviation by source (`docs/uncertainty.md`); a source without a
/// covariance (taken as exact) is absent.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SourceShares {
    /// The fit's statistical share: the attitude's frame-to-frame noise (with the screens'
    /// flatness for spots seen by one camera) and the gyro's own noise, with the clock offset
    /// estimated.
    pub statistical: f64,
    /// The cameras' calibration from the marker pixels' noise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_calibration: Option<f64>,
    /// The markers' survey.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub marker_survey: Option<f64>,
    /// The beams' angles.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beam_angles: Option<f64>,
    /// The spot frames' own share of a self-calibrated reference (their pixel noise through the
    /// adjustment); absent for cameras calibrated each on its own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spot_frames: Option<f64>,
}

/// What the budget covered.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BudgetSummary {
    /// The reference's sources with a covariance.
    pub sources: Vec<String>,
    /// Sources taken as exact, with why.
    pub exact: Vec<String>,
    /// Frames posed again for the sensitivity.
    pub frames: usize,
    /// Frame poses kept at their nominal value under a moved parameter (a different
    /// association): a few are harmless, many mean the sensitivity is underestimated.
    pub frames_held: usize,
}

/// A pair of strongly correlated parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Correlation {
    /// First parameter.
    pub a: &'static str,
    /// Second parameter.
    pub b: &'static str,
    /// Their correlation coefficient.
    pub rho: f64,
}

/// The calibration in a gyro engineer's units. Rates are referred to the output through `K`:
/// the bias as a rate is `K^-1 b`, the g-sensitivity `K^-1 G`; scale-factor errors are
/// `K_ii - 1` (meaningful when the output is in rad/s), misalignments `K_ij / K_jj`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GyroReport {
    /// `K` row-major, raw units per rad/s.
    pub k: [[Value; 3]; 3],
    /// Scale-factor errors `K_ii - 1` (ppm).
    pub scale_factor_error_ppm: [Value; 3],
    /// Misalignments `K_ij / K_jj` off the diagonal (arcsec), row-major with 0 on the diagonal.
    pub misalignment_arcsec: [[Value; 3]; 3],
    /// Bias as a rate (deg/h).
    pub bias_deg_h: [Value; 3],
    /// g-sensitivity as a rate per g, row-major (deg/h/g).
    pub g_sensitivity_deg_h_g: [[Value; 3]; 3],
    /// Clock offset (microseconds) to add to the gyro's stamps.
    pub time_offset_us: Value,
    /// Angle random walk from the fit's rate noise (deg/sqrt(h)).
    pub angle_random_walk_deg_sqrt_h: f64,
    /// Where that rate noise came from: `estimated`, `upper_bound` (below what the attitude
    /// resolves: the ARW is at most this, and the uncertainties, computed at it, are
    /// conservative) or `given`.
    pub rate_noise: &'static str,
    /// Pairs of estimated parameters correlated beyond 0.9 in magnitude.
    pub correlations: Vec<Correlation>,
    /// Attitude intervals used and left out.
    pub intervals: usize,
    /// Intervals left out (gaps, saturated samples).
    pub intervals_skipped: usize,
    /// Whitened chi-square per degree of freedom.
    pub chi2_per_dof: f64,
    /// RMS residual rotation per interval (arcsec).
    pub residual_rms_arcsec: f64,
    /// The bias drift, when estimated.
    pub bias_drift: Option<BiasDrift>,
    /// The scale factors' asymmetry `(SF+ - SF-) / SF = 2 A_i / K_ii` (ppm; IEEE Std 952's
    /// definition), when estimated.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale_factor_asymmetry_ppm: Option<[Value; 3]>,
    /// The scale factors' nonlinearity, when estimated.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale_factor_nonlinearity: Option<ScaleFactorNonlinearity>,
    /// The g-squared sensitivity as a rate per g^2 (deg/h/g^2), rows the output axes, columns
    /// the products `fx^2, fy^2, fx fy, fx fz, fy fz` (the squares less `fz^2`'s coefficient,
    /// which a 1-g field cannot separate from the bias), when estimated.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub g_squared_deg_h_g2: Option<[[Value; G2_PRODUCTS]; 3]>,
    /// The estimated parameters the motion separates poorly from the others (share of their
    /// information below 0.01, `gyrocal_core::gyro::GyroFit::POOR_SEPARATION`): their values
    /// rest on what the motion barely shows, and their uncertainties are large for it.
    pub poorly_separated: Vec<Separation>,
    /// How much the attitude errors' correlation from frame to frame grew the standard
    /// deviations (`gyrocal_core::gyro::GyroFit::autocorrelation`; absent for a fit rebuilt
    /// from a record written before it existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub autocorrelation: Option<AutocorrelationReport>,
    /// The rates and specific forces the motion covered, over which the calibration holds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub motion_range: Option<MotionRangeReport>,
    /// The fit's check of its linear regime, on which the standard deviations rest.
    pub linearity: Option<LinearityReport>,
    /// The uncertainty budget, when the reference's was made: every value then carries
    /// `std_reference`, `std_total` and its `budget` by source.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub budget: Option<BudgetSummary>,
}

/// The scale factors' nonlinearity: the relative change of axis `i`'s scale factor at rate
/// `w_i` is `quadratic w_i + cubic w_i^2` (`N2_i / K_ii` and `N3_i / K_ii`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScaleFactorNonlinearity {
    /// ppm per deg/s.
    pub quadratic_ppm_per_deg_s: [Value; 3],
    /// ppm per (deg/s)^2.
    pub cubic_ppm_per_deg_s2: [Value; 3],
}

/// The standard deviations' growth for the attitude errors' correlation from frame to frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AutocorrelationReport {
    /// The largest factor (at least 1).
    pub largest: f64,
    /// Its parameter.
    pub parameter: &'static str,
    /// Estimated parameters whose standard deviation grew by more than 5 %.
    pub grown: usize,
    /// Estimated parameters.
    pub estimated: usize,
    /// The span of lags summed (s).
    pub window_s: f64,
}

/// A parameter the motion separates poorly.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Separation {
    /// The parameter.
    pub parameter: &'static str,
    /// The share of its information the others leave it.
    pub share: f64,
    /// The estimated parameter most correlated with it.
    pub partner: Option<&'static str>,
    /// Their correlation.
    pub rho: f64,
}

/// The motion's range in a gyro engineer's units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotionRangeReport {
    /// Lowest and highest body rate per axis (deg/s).
    pub rate_deg_s: [[f64; 2]; 3],
    /// Lowest and highest specific force per axis (g).
    pub force_g: [[f64; 2]; 3],
}

/// The chi-square's rise one standard deviation either side of the solution (1 expected when
/// the residuals are linear in the parameters over that range; see
/// `gyrocal_core::gyro::Linearity`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LinearityReport {
    /// Rises at minus and plus one standard deviation along the least determined combination
    /// of the parameters.
    pub least_determined: [f64; 2],
    /// The same along the clock offset (absent when it is not estimated).
    pub time_offset: Option<[f64; 2]>,
    /// The two parameters with the largest weights in the least determined combination.
    pub least_determined_by: Option<[&'static str; 2]>,
    /// Every rise within a ratio of 1.25 of 1: the standard deviations describe the errors.
    pub holds: bool,
    /// When it does not hold: the direction that fails, its rises and what they mean.
    pub failure: Option<String>,
}

/// What a failing check of the fit's linear regime says (the report, the Python warnings):
/// the direction, its rises and what a rise that is not positive or not finite means; `None`
/// when the check holds.
pub fn linearity_failure(l: &Linearity) -> Option<String> {
    let f = l.failure()?;
    let along = match (f.time_offset, l.least_determined_by) {
        (true, _) => "the clock offset".to_owned(),
        (false, Some([a, b])) => format!(
            "the least determined combination (mostly {} and {})",
            PARAMETER_NAMES[a], PARAMETER_NAMES[b]
        ),
        (false, None) => "the least determined combination".to_owned(),
    };
    let meaning = if f.rises.iter().any(|r| !r.is_finite()) {
        "the model is not defined one standard deviation away: the data do not determine that \
         direction"
    } else if f.rises.iter().any(|&r| r <= 0.0) {
        "the chi-square falls one standard deviation away: the fit is not at a minimum along it"
    } else {
        "the residuals are not linear in the parameters over one standard deviation"
    };
    Some(format!(
        "along {along} the chi-square rises {:.3} / {:.3} at -/+1 sigma (1 expected): {meaning}",
        f.rises[0], f.rises[1]
    ))
}

/// The bias drift over the recording, as a rate: `b(t) = b + r (t - t0) + q (t - t0)^2` with
/// `t` in hours from the epoch.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BiasDrift {
    /// The epoch `t0` (s on the gyro clock, from the first posed frame like the samples).
    pub epoch_s: f64,
    /// Drift rate `r` (deg/h per hour).
    pub rate_deg_h_per_h: [Value; 3],
    /// Quadratic coefficient `q` (deg/h per hour^2).
    pub quadratic_deg_h_per_h2: [Value; 3],
    /// The model as a formula with its coefficients, per axis.
    pub formula: [String; 3],
}

/// What a fit without the scale factors' asymmetry and nonlinearity must say (the report and
/// the certificate): measured in docs/rate-model-monte-carlo.md.
pub const RATE_TERMS_LEFT_OUT: &str = "the scale factors' asymmetry and nonlinearity were not \
    estimated: on a free swing a gyro's asymmetry (5 ppm for a navigation gyro, 50 ppm for a \
    tactical one) moves the bias and the g-sensitivity to f_z by many times their uncertainties \
    (docs/rate-model-monte-carlo.md); estimate them (--terms \
    K,bias,G,time_offset,asymmetry,nonlinearity)";

const DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
const ARCSEC: f64 = std::f64::consts::PI / 180.0 / 3600.0;

impl GyroReport {
    /// The report of a fit. Standard deviations of the derived quantities are first-order
    /// (through `K^-1` at the estimate; `K`'s own uncertainty in them is second order).
    pub fn new(fit: &GyroFit) -> Self {
        Self::with_covariance(fit, &fit.covariance)
    }

    /// The report of a fit with its budget: the statistical standard deviations as in
    /// [`GyroReport::new`], and for every value the reference's, the total and each source's,
    /// each derived quantity through the same first-order map from its own covariance.
    pub fn with_budget(fit: &GyroFit, budget: &GyroBudget) -> Self {
        let mut report = Self::new(fit);
        let reference = Self::with_covariance(fit, &budget.covariance_reference);
        let total = Self::with_covariance(fit, &budget.covariance_total);
        let sources: Vec<(String, GyroReport)> = budget
            .sources
            .iter()
            .map(|s| (s.name.clone(), Self::with_covariance(fit, &s.covariance)))
            .collect();
        let reference_values = reference.values();
        let total_values = total.values();
        let source_values: Vec<(String, Vec<Value>)> = sources
            .iter()
            .map(|(n, r)| (n.clone(), r.values()))
            .collect();
        for (k, v) in report.values_mut().into_iter().enumerate() {
            v.std_reference = Some(reference_values[k].std);
            v.std_total = Some(total_values[k].std);
            let mut shares = SourceShares {
                statistical: v.std,
                ..SourceShares::default()
            };
            for (name, values) in &source_values {
                let slot = match name.as_str() {
                    "camera calibration" => &mut shares.camera_calibration,
                    "marker survey" => &mut shares.marker_survey,
                    "spot frames" => &mut shares.spot_frames,
                    _ => &mut shares.beam_angles,
                };
                *slot = Some(values[k].std);
            }
            v.budget = Some(shares);
        }
        report.budget = Some(BudgetSummary {
            sources: budget.sources.iter().map(|s| s.name.clone()).collect(),
            exact: budget.exact.clone(),
            frames: budget.frames,
            frames_held: budget.frames_held,
        });
        report
    }

    /// Every value, in a fixed order (for combining reports of one fit).
    fn values(&self) -> Vec<Value> {
        let mut out: Vec<Value> = Vec::new();
        out.extend(self.k.iter().flatten());
        out.extend(&self.scale_factor_error_ppm);
        out.extend(self.misalignment_arcsec.iter().flatten());
        out.extend(&self.bias_deg_h);
        out.extend(self.g_sensitivity_deg_h_g.iter().flatten());
        out.push(self.time_offset_us);
        if let Some(d) = &self.bias_drift {
            out.extend(&d.rate_deg_h_per_h);
            out.extend(&d.quadratic_deg_h_per_h2);
        }
        out.extend(self.scale_factor_asymmetry_ppm.iter().flatten());
        if let Some(n) = &self.scale_factor_nonlinearity {
            out.extend(&n.quadratic_ppm_per_deg_s);
            out.extend(&n.cubic_ppm_per_deg_s2);
        }
        out.extend(self.g_squared_deg_h_g2.iter().flatten().flatten());
        out
    }

    /// [`GyroReport::values`], mutable, same order.
    fn values_mut(&mut self) -> Vec<&mut Value> {
        let mut out: Vec<&mut Value> = Vec::new();
        out.extend(self.k.iter_mut().flatten());
        out.extend(&mut self.scale_factor_error_ppm);
        out.extend(self.misalignment_arcsec.iter_mut().flatten());
        out.extend(&mut self.bias_deg_h);
        out.extend(self.g_sensitivity_deg_h_g.iter_mut().flatten());
        out.push(&mut self.time_offset_us);
        if let Some(d) = &mut self.bias_drift {
            out.extend(&mut d.rate_deg_h_per_h);
            out.extend(&mut d.quadratic_deg_h_per_h2);
        }
        out.extend(self.scale_factor_asymmetry_ppm.iter_mut().flatten());
        if let Some(n) = &mut self.scale_factor_nonlinearity {
            out.extend(&mut n.quadratic_ppm_per_deg_s);
            out.extend(&mut n.cubic_ppm_per_deg_s2);
        }
        out.extend(self.g_squared_deg_h_g2.iter_mut().flatten().flatten());
        out
    }

    /// The report of `fit` with the standard deviations of covariance `cov`.
    fn with_covariance(fit: &GyroFit, cov: &SMatrix<f64, N_PARAMS, N_PARAMS>) -> Self {
        let m = &fit.model;
        let sd = SMatrix::<f64, N_PARAMS, 1>::from_fn(|i, _| cov[(i, i)].max(0.0).sqrt());
        let s = gyrocal_core::gyro::GyroModel::from_vector(&sd, m.bias_epoch_s);
        let kinv = m.k.try_inverse().unwrap_or_else(Matrix3::identity);
        let v = Value::new;
        let k = std::array::from_fn(|i| std::array::from_fn(|j| v(m.k[(i, j)], s.k[(i, j)])));
        let sf = std::array::from_fn(|i| v((m.k[(i, i)] - 1.0) * 1e6, s.k[(i, i)] * 1e6));
        let mis = std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                if i == j {
                    v(0.0, 0.0)
                } else {
                    v(
                        m.k[(i, j)] / m.k[(j, j)] / ARCSEC,
                        s.k[(i, j)] / m.k[(j, j)].abs() / ARCSEC,
                    )
                }
            })
        });
        // Rates: propagate the covariance of b (and G) through K^-1.
        let block = |r0: usize, stride: usize| {
            Matrix3::from_fn(|i, j| cov[(r0 + stride * i, r0 + stride * j)])
        };
        let rate_bias = kinv * m.bias;
        let cb = kinv * block(9, 1) * kinv.transpose();
        let bias =
            std::array::from_fn(|i| v(rate_bias[i] / DEG_H, cb[(i, i)].max(0.0).sqrt() / DEG_H));
        let g = kinv * m.g_sensitivity;
        let per_g = STANDARD_GRAVITY / DEG_H;
        let gs = std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                // Column j of G: its covariance block, through K^-1.
                let cj = kinv * block(12 + j, 3) * kinv.transpose();
                v(g[(i, j)] * per_g, cj[(i, i)].max(0.0).sqrt() * per_g)
            })
        });
        let bias_drift = (fit.terms.bias_rate || fit.terms.bias_quadratic).then(|| {
            let hour = 3600.0;
            let rate = kinv * m.bias_rate;
            let cr = kinv * block(22, 1) * kinv.transpose();
            let quad = kinv * m.bias_quadratic;
            let cq = kinv * block(25, 1) * kinv.transpose();
            let rate_deg_h_per_h: [Value; 3] = std::array::from_fn(|i| {
                v(
                    rate[i] * hour / DEG_H,
                    cr[(i, i)].max(0.0).sqrt() * hour / DEG_H,
                )
            });
            let quadratic_deg_h_per_h2: [Value; 3] = std::array::from_fn(|i| {
                v(
                    quad[i] * hour * hour / DEG_H,
                    cq[(i, i)].max(0.0).sqrt() * hour * hour / DEG_H,
                )
            });
            let formula = std::array::from_fn(|i| {
                format!(
                    "b_{axis}(t) = {:+.4} {:+.4} u {:+.4} u^2 deg/h, u = (t - {:.3} s) / 1 h",
                    rate_bias[i] / DEG_H,
                    rate_deg_h_per_h[i].value,
                    quadratic_deg_h_per_h2[i].value,
                    m.bias_epoch_s,
                    axis = ["x", "y", "z"][i]
                )
            });
            BiasDrift {
                epoch_s: m.bias_epoch_s,
                rate_deg_h_per_h,
                quadratic_deg_h_per_h2,
                formula,
            }
        });
        // Relative to the scale factor: the diagonal of K (its own uncertainty is second order).
        let values = m.to_vector();
        let relative = |index: fn(usize) -> usize, scale: f64| -> [Value; 3] {
            std::array::from_fn(|i| {
                let k = m.k[(i, i)];
                let p = index(i);
                v(
                    values[p] / k * scale,
                    cov[(p, p)].max(0.0).sqrt() / k.abs() * scale,
                )
            })
        };
        let scale_factor_asymmetry_ppm =
            fit.terms.asymmetry.then(|| relative(asymmetry_index, 2e6));
        let deg = std::f64::consts::PI / 180.0;
        let scale_factor_nonlinearity = fit.terms.nonlinearity.then(|| ScaleFactorNonlinearity {
            quadratic_ppm_per_deg_s: relative(nonlinearity_quadratic_index, 1e6 * deg),
            cubic_ppm_per_deg_s2: relative(nonlinearity_cubic_index, 1e6 * deg * deg),
        });
        // As the g-sensitivity: each product's column through K^-1.
        let g_squared_deg_h_g2 = fit.terms.g_squared.then(|| {
            let per_g2 = STANDARD_GRAVITY * STANDARD_GRAVITY / DEG_H;
            let d = kinv * m.g_squared;
            std::array::from_fn(|i| {
                std::array::from_fn(|p| {
                    let block = Matrix3::from_fn(|a, b| cov[(g2_index(a, p), g2_index(b, p))]);
                    let cp = kinv * block * kinv.transpose();
                    v(d[(i, p)] * per_g2, cp[(i, i)].max(0.0).sqrt() * per_g2)
                })
            })
        });
        let poorly_separated = fit
            .poorly_separated()
            .map(|(p, share)| {
                let partner = fit.most_correlated(p);
                Separation {
                    parameter: PARAMETER_NAMES[p],
                    share,
                    partner: partner.map(|(q, _)| PARAMETER_NAMES[q]),
                    rho: partner.map_or(0.0, |(_, rho)| rho),
                }
            })
            .collect();
        let autocorrelation = fit.autocorrelation.map(|f| {
            let free: Vec<usize> = (0..N_PARAMS).filter(|&p| fit.terms.free(p)).collect();
            let top = free
                .iter()
                .copied()
                .max_by(|&a, &b| f[a].total_cmp(&f[b]))
                .unwrap_or(0);
            AutocorrelationReport {
                largest: f[top],
                parameter: PARAMETER_NAMES[top],
                grown: free.iter().filter(|&&p| f[p] > 1.05).count(),
                estimated: free.len(),
                window_s: gyrocal_core::gyro::AUTOCORRELATION_WINDOW_S,
            }
        });
        let motion_range = fit.range.map(|r| MotionRangeReport {
            rate_deg_s: r.rate_rad_s.map(|a| a.map(f64::to_degrees)),
            force_g: r.force_m_s2.map(|a| a.map(|f| f / STANDARD_GRAVITY)),
        });
        let mut correlations = Vec::new();
        for a in 0..N_PARAMS {
            for b in a + 1..N_PARAMS {
                let rho = fit.correlation(a, b);
                if rho.abs() > 0.9 {
                    correlations.push(Correlation {
                        a: PARAMETER_NAMES[a],
                        b: PARAMETER_NAMES[b],
                        rho,
                    });
                }
            }
        }
        GyroReport {
            k,
            scale_factor_error_ppm: sf,
            misalignment_arcsec: mis,
            bias_deg_h: bias,
            g_sensitivity_deg_h_g: gs,
            time_offset_us: v(m.time_offset_s * 1e6, s.time_offset_s * 1e6),
            angle_random_walk_deg_sqrt_h: fit.rate_noise_psd.sqrt().to_degrees() * 60.0,
            rate_noise: fit.rate_noise.name(),
            correlations,
            intervals: fit.intervals,
            intervals_skipped: fit.intervals_skipped,
            chi2_per_dof: fit.chi2 / fit.dof.max(1) as f64,
            residual_rms_arcsec: fit.residual_rms_rad / ARCSEC,
            bias_drift,
            scale_factor_asymmetry_ppm,
            scale_factor_nonlinearity,
            g_squared_deg_h_g2,
            poorly_separated,
            autocorrelation,
            motion_range,
            linearity: fit.linearity.map(|l| LinearityReport {
                least_determined: l.least_determined,
                time_offset: l.time_offset,
                least_determined_by: l
                    .least_determined_by
                    .map(|by| by.map(|p| PARAMETER_NAMES[p])),
                holds: l.holds(),
                failure: linearity_failure(&l),
            }),
            budget: None,
        }
    }

    /// A readable summary.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let pm = |x: &Value, d: usize| format!("{:+.*} +- {:.*}", d, x.value, d, x.uncertainty());
        // One line's three axes.
        let xyz = |v: &[Value; 3], d: usize| {
            format!(
                "x {}   y {}   z {}",
                pm(&v[0], d),
                pm(&v[1], d),
                pm(&v[2], d)
            )
        };
        if self.budget.is_some() {
            let _ = writeln!(
                s,
                "gyro error model (value +- total std: statistical and reference; the budget below splits it):"
            );
        } else {
            let _ = writeln!(
                s,
                "gyro error model (value +- statistical std; the reference's errors are not included):"
            );
        }
        let _ = writeln!(
            s,
            "  scale-factor error (ppm)  {}",
            xyz(&self.scale_factor_error_ppm, 1)
        );
        let _ = writeln!(s, "  misalignment (arcsec), K_ij / K_jj:");
        for i in 0..3 {
            let row: Vec<String> = (0..3)
                .map(|j| {
                    if i == j {
                        format!("{:>20}", "-")
                    } else {
                        format!("{:>20}", pm(&self.misalignment_arcsec[i][j], 2))
                    }
                })
                .collect();
            let _ = writeln!(s, "    {}", row.join(" "));
        }
        let _ = writeln!(
            s,
            "  bias (deg/h)              {}",
            xyz(&self.bias_deg_h, 4)
        );
        if let Some(d) = &self.bias_drift {
            let _ = writeln!(
                s,
                "  bias drift rate (deg/h/h)  {}",
                xyz(&d.rate_deg_h_per_h, 4)
            );
            let _ = writeln!(
                s,
                "  bias drift quadratic (deg/h/h^2)  {}",
                xyz(&d.quadratic_deg_h_per_h2, 4)
            );
            for f in &d.formula {
                let _ = writeln!(s, "    {f}");
            }
        }
        let _ = writeln!(
            s,
            "  g-sensitivity (deg/h/g), rows x y z, columns f_x f_y f_z:"
        );
        for i in 0..3 {
            let row: Vec<String> = (0..3)
                .map(|j| format!("{:>22}", pm(&self.g_sensitivity_deg_h_g[i][j], 4)))
                .collect();
            let _ = writeln!(s, "    {}", row.join(" "));
        }
        if let Some(a) = &self.scale_factor_asymmetry_ppm {
            let _ = writeln!(s, "  scale-factor asymmetry (ppm)  {}", xyz(a, 1));
        }
        if let Some(n) = &self.scale_factor_nonlinearity {
            let q = &n.quadratic_ppm_per_deg_s;
            let c = &n.cubic_ppm_per_deg_s2;
            let _ = writeln!(
                s,
                "  scale-factor nonlinearity, quadratic (ppm per deg/s)  {}",
                xyz(q, 3)
            );
            let _ = writeln!(
                s,
                "  scale-factor nonlinearity, cubic (ppm per (deg/s)^2)  {}",
                xyz(c, 5)
            );
        }
        if let Some(d) = &self.g_squared_deg_h_g2 {
            let _ = writeln!(
                s,
                "  g-squared (deg/h/g^2), rows x y z, columns fx^2 fy^2 fx.fy fx.fz fy.fz \
                 (the squares less fz^2's, which is in the bias):"
            );
            for row in d {
                let cells: Vec<String> = row.iter().map(|v| format!("{:>20}", pm(v, 3))).collect();
                let _ = writeln!(s, "    {}", cells.join(" "));
            }
        }
        let _ = writeln!(
            s,
            "  clock offset (us)         {}",
            pm(&self.time_offset_us, 2)
        );
        if let Some(r) = &self.motion_range {
            let span = |a: &[[f64; 2]; 3], d: usize| {
                let axes = ["x", "y", "z"];
                (0..3)
                    .map(|i| format!("{} {:+.d$} to {:+.d$}", axes[i], a[i][0], a[i][1]))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let _ = writeln!(
                s,
                "  valid over the motion's range: rate (deg/s) {}; specific force (g) {}",
                span(&r.rate_deg_s, 1),
                span(&r.force_g, 3)
            );
        }
        let arw = self.angle_random_walk_deg_sqrt_h;
        let _ = match self.rate_noise {
            "upper_bound" => writeln!(
                s,
                "  angle random walk         < {arw:.5} deg/sqrt(h) (upper bound: the gyro's noise is below \
                 what the attitude resolves over this recording; the uncertainties above are computed \
                 at the bound, so conservative; --arw gives a datasheet value)"
            ),
            "given" => writeln!(
                s,
                "  angle random walk         {arw:.5} deg/sqrt(h) (given)"
            ),
            _ => writeln!(s, "  angle random walk         {arw:.5} deg/sqrt(h)"),
        };
        let _ = writeln!(
            s,
            "  fit: {} intervals ({} left out), chi2/dof {:.3}, residual {:.3} arcsec RMS",
            self.intervals, self.intervals_skipped, self.chi2_per_dof, self.residual_rms_arcsec
        );
        if let Some(l) = &self.linearity {
            let pair = |r: &[f64; 2]| format!("{:.3} / {:.3}", r[0], r[1]);
            let along = match &l.time_offset {
                Some(t) => format!(
                    "{} along the least determined combination, {} along the clock offset",
                    pair(&l.least_determined),
                    pair(t)
                ),
                None => format!(
                    "{} along the least determined combination",
                    pair(&l.least_determined)
                ),
            };
            if l.holds {
                let _ = writeln!(
                    s,
                    "  linearity: chi2 rises {along} at -/+1 sigma (1 expected): the uncertainties hold"
                );
            } else {
                let _ = writeln!(
                    s,
                    "  WARNING: the fit is outside its linear regime: chi2 rises {along} at -/+1 \
                     sigma (1 expected), so the uncertainties above do not describe the errors; \
                     record longer or with more motion"
                );
                if let Some(f) = &l.failure {
                    let _ = writeln!(s, "    {f}");
                }
            }
        }
        if let Some(a) = &self.autocorrelation {
            let _ = if a.grown == 0 {
                writeln!(
                    s,
                    "  frame-to-frame correlation of the attitude errors: none that the \
                     uncertainties miss (largest factor {:.3}, {}; lags over {} s)",
                    a.largest, a.parameter, a.window_s
                )
            } else {
                writeln!(
                    s,
                    "  frame-to-frame correlation of the attitude errors (such as a speckle fixed to the \
                     screens, a slow spot): {} of {} standard deviations grown for it, by up to \
                     {:.3} ({}; the residuals' covariance over lags of {} s); included above",
                    a.grown, a.estimated, a.largest, a.parameter, a.window_s
                )
            };
        }
        if !self.correlations.is_empty() {
            let list: Vec<String> = self
                .correlations
                .iter()
                .map(|c| format!("{}~{} {:+.3}", c.a, c.b, c.rho))
                .collect();
            let _ = writeln!(
                s,
                "  strongly correlated (the motion barely separates them): {}",
                list.join(", ")
            );
        }
        if self.scale_factor_asymmetry_ppm.is_none() || self.scale_factor_nonlinearity.is_none() {
            let _ = writeln!(s, "  note: {RATE_TERMS_LEFT_OUT}");
        }
        if !self.poorly_separated.is_empty() {
            let list: Vec<String> = self
                .poorly_separated
                .iter()
                .map(|p| match p.partner {
                    Some(q) => format!(
                        "{} ({:.1e}, mimicked by {q} at {:+.4})",
                        p.parameter, p.share, p.rho
                    ),
                    None => format!("{} ({:.1e})", p.parameter, p.share),
                })
                .collect();
            let _ = writeln!(
                s,
                "  WARNING: poorly separated by this motion (share of their information the \
                 others leave them, below 0.01; their uncertainties are large for it: fix them \
                 from a data sheet, leave their term out, or record a motion with a wider range \
                 of rates and tilts): {}",
                list.join(", ")
            );
        }
        if let Some(b) = &self.budget {
            self.budget_text(&mut s, b);
        }
        s
    }

    /// The budget's table: each main parameter's standard deviation by source.
    fn budget_text(&self, s: &mut String, b: &BudgetSummary) {
        use std::fmt::Write;
        let cell =
            |v: Option<f64>, d: usize| v.map_or_else(|| "exact".to_owned(), |x| format!("{x:.d$}"));
        let _ = writeln!(s, "  uncertainty budget (standard deviation by source):");
        let _ = writeln!(
            s,
            "    {:<24} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11}",
            "",
            "statistical",
            "camera cal.",
            "survey",
            "beams",
            "spot frames",
            "reference",
            "total"
        );
        let mut row = |name: String, v: &Value, d: usize| {
            let sh = v.budget.unwrap_or_default();
            let _ = writeln!(
                s,
                "    {name:<24} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11}",
                format!("{:.d$}", v.std),
                cell(sh.camera_calibration, d),
                cell(sh.marker_survey, d),
                cell(sh.beam_angles, d),
                sh.spot_frames
                    .map_or_else(|| "-".to_owned(), |x| format!("{x:.d$}")),
                cell(v.std_reference, d),
                cell(v.std_total, d),
            );
        };
        let axes = ["x", "y", "z"];
        for i in 0..3 {
            row(
                format!("scale factor {} (ppm)", axes[i]),
                &self.scale_factor_error_ppm[i],
                2,
            );
        }
        for i in 0..3 {
            for j in 0..3 {
                if i != j {
                    row(
                        format!("misalignment {}{} (\")", axes[i], axes[j]),
                        &self.misalignment_arcsec[i][j],
                        3,
                    );
                }
            }
        }
        for i in 0..3 {
            row(format!("bias {} (deg/h)", axes[i]), &self.bias_deg_h[i], 4);
        }
        row("clock offset (us)".into(), &self.time_offset_us, 3);
        let _ = writeln!(
            s,
            "    (every value's budget, the g-sensitivity's included, is in the JSON report)"
        );
        for e in &b.exact {
            let _ = writeln!(s, "  taken as exact: {e}");
        }
        if b.frames_held > 0 {
            let _ = writeln!(
                s,
                "  note: {} frame poses kept their nominal value under a moved reference \
                 parameter (associated differently); over {} frames",
                b.frames_held, b.frames
            );
        }
    }
}
