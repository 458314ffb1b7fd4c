//! `gyrocal.calibrate_gyro` and `gyrocal.GyroCalibration`: argument parsing and validation
//! around `gyrocal_core::gyro::calibrate_gyro`, and the Allan deviation of the fit's residual
//! (`gyrocal_io::gyro::residual_allan`, the command line's).

use crate::convert::{
    Floats, describe, float_array, from_py, matrix_to_array, real, shape_text, to_py_dict,
    value_error, vector_to_array,
};
use gyrocal_core::attitude::{euler_to_matrix, rotation_vector_jacobian};
use gyrocal_core::gyro::{
    self as core_gyro, AttitudeSample, G2_PRODUCTS, GyroError, GyroFit, GyroFitOptions, GyroModel,
    GyroSample, Linearity, MotionRange, N_PARAMS, PARAMETER_NAMES, RateNoise, Terms,
};
use gyrocal_io::gyro::file::BudgetStd;
use gyrocal_io::gyro::report::linearity_failure;
use gyrocal_io::gyro::{GyroResult, ResidualAllanError};
use nalgebra::{Matrix3, SMatrix, Vector3};
use pyo3::exceptions::PyRuntimeWarning;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString, PyTuple, PyType};
use serde::Deserialize;
use std::borrow::Cow;

/// The Python names of the terms, in the parameter vector's order.
pub(crate) const TERM_NAMES: [&str; 9] = Terms::NAMES;

/// Standard deviation of the nominal isotropic attitude error of the first pass when no
/// `euler_cov` is given (rad).
const NOMINAL_ATTITUDE_STD: f64 = 1e-5;

/// `d eps / d(yaw, pitch, roll)`: the body-frame rotation error `eps` (`B <- exp(-[eps x]) B`,
/// the sense of `AttitudeSample::covariance`) produced by small changes of the Euler angles of
/// eq. (2). The world-frame rotation vector is `delta = J d(angles)` with `J` the core's
/// `rotation_vector_jacobian` (`B^T <- exp([delta x]) B^T`), and `eps = B delta`.
fn body_error_jacobian(yaw: f64, pitch: f64, roll: f64) -> Matrix3<f64> {
    euler_to_matrix(yaw, pitch, roll) * rotation_vector_jacobian(yaw, pitch)
}

/// Reads a 1-D series of times (s): finite and strictly increasing, errors naming `name`.
fn times(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let (shape, data) = float_array(obj, name)?;
    if shape.len() != 1 {
        return Err(value_error(format!(
            "{name} must have shape (N,) (times in s); got shape {}",
            shape_text(&shape)
        )));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(value_error(format!(
            "{name}[{i}] is not finite (NaN or infinity); remove the sample"
        )));
    }
    if let Some(i) = (1..data.len()).find(|&i| !(data[i] > data[i - 1])) {
        return Err(value_error(format!(
            "{name}[{i}] = {} is not greater than {name}[{}] = {}: times must increase strictly",
            data[i],
            i - 1,
            data[i - 1]
        )));
    }
    Ok(data)
}

/// Refuses a series whose typical spacing is longer than the fit's longest interval
/// (`limit_s`): every interval would be left out ("0 attitude intervals covered"), and such
/// spacings are nearly always times in ms, us or ns given as seconds. The error names the
/// argument and the unit that gives a plausible rate.
fn check_time_unit(t: &[f64], name: &str, limit_s: f64) -> PyResult<()> {
    if t.len() < 2 {
        return Ok(());
    }
    let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let mid = steps.len() / 2;
    let (_, &mut step, _) = steps.select_nth_unstable_by(mid, f64::total_cmp);
    if step <= limit_s {
        return Ok(());
    }
    // The unit whose rate is at least 1 Hz, from the largest down to the smallest.
    let (unit, scale) = [("ms", 1e3), ("us", 1e6), ("ns", 1e9)]
        .into_iter()
        .find(|&(_, scale)| step / scale <= 1.0)
        .unwrap_or(("ns", 1e9));
    Err(value_error(format!(
        "{name}: its samples are {step} apart (median), {:.3e} Hz if these are seconds, and \
         the fit leaves out every interval longer than {limit_s} s; as {unit} they are {:.1} \
         Hz: give seconds ({name} / {scale:e})",
        1.0 / step,
        scale / step,
    )))
}

/// Refuses Euler angles that look like degrees: a pitch beyond pi/2 in every row (eq. 2's
/// pitch lies in [-pi/2, pi/2]) or beyond pi in any.
pub(crate) fn check_euler_unit(rows: &[[f64; 3]], name: &str) -> PyResult<()> {
    use core::f64::consts::{FRAC_PI_2, PI};
    let beyond = |limit: f64| rows.iter().filter(|r| r[1].abs() > limit).count();
    let wide = beyond(PI);
    if rows.is_empty() || (beyond(FRAC_PI_2) < rows.len() && wide == 0) {
        return Ok(());
    }
    let worst = rows.iter().map(|r| r[1].abs()).fold(0.0, f64::max);
    Err(value_error(format!(
        "{name}: the pitch (column 1) reaches {worst} rad, beyond pi/2 in {} of {} rows: \
         degrees? give radians (np.radians({name})); eq. (2)'s pitch lies in [-pi/2, pi/2] \
         (matrix_to_euler(euler_to_matrix(...)) wraps radians that are meant)",
        beyond(FRAC_PI_2),
        rows.len()
    )))
}

/// Reads an `(n, 3)` array of finite rows, errors naming `name`; `n_from` names the argument
/// fixing `n`.
fn rows(obj: &Bound<'_, PyAny>, name: &str, n: usize, n_from: &str) -> PyResult<Vec<[f64; 3]>> {
    let (shape, data) = float_array(obj, name)?;
    if shape.as_slice() != [n, 3] {
        return Err(value_error(format!(
            "{name} must have shape ({n}, 3), one row per entry of {n_from}; got shape {}",
            shape_text(&shape)
        )));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(value_error(format!(
            "{name}[{}] is not finite (NaN or infinity); remove the sample",
            i / 3
        )));
    }
    Ok(data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Reads `euler_cov`, `(n, 3, 3)` symmetric positive-definite matrices (rad^2).
fn euler_covariances(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<Matrix3<f64>>> {
    let (shape, data) = float_array(obj, "euler_cov")?;
    if shape.as_slice() != [n, 3, 3] {
        return Err(value_error(format!(
            "euler_cov must have shape ({n}, 3, 3) (the covariance of each row of euler, \
             rad^2); got shape {}",
            shape_text(&shape)
        )));
    }
    let mut out = Vec::with_capacity(n);
    for (i, c) in data.chunks_exact(9).enumerate() {
        let m = Matrix3::from_fn(|r, k| c[3 * r + k]);
        if !m.iter().all(|v| v.is_finite()) {
            return Err(value_error(format!(
                "euler_cov[{i}] has a non-finite entry (NaN or infinity)"
            )));
        }
        if (m - m.transpose()).amax() > 1e-9 * m.amax() || m.cholesky().is_none() {
            return Err(value_error(format!(
                "euler_cov[{i}] is not symmetric positive definite; give the covariance of \
                 (yaw, pitch, roll) in rad^2"
            )));
        }
        out.push(m);
    }
    Ok(out)
}

/// Checks the fit's scalar arguments, as `calibrate_gyro` and `run` take them.
pub(crate) fn check_fit_args(
    rate_noise_psd: Option<f64>,
    time_offset: f64,
    max_time_offset: Option<f64>,
) -> PyResult<()> {
    if let Some(q) = rate_noise_psd
        && !(q.is_finite() && q > 0.0)
    {
        return Err(value_error(format!(
            "rate_noise_psd is {q}; it must be finite and positive (rad^2/s, the angle random \
             walk squared), or None to estimate it"
        )));
    }
    if !time_offset.is_finite() {
        return Err(value_error(format!(
            "time_offset is {time_offset}; it must be finite (s)"
        )));
    }
    if let Some(m) = max_time_offset
        && !(m.is_finite() && m >= 0.0)
    {
        return Err(value_error(format!(
            "max_time_offset is {m}; it must be finite and >= 0 (s), or None to search the \
             whole overlap"
        )));
    }
    Ok(())
}

/// The estimated terms from `terms` (None: all; a name; or an iterable of names).
pub(crate) fn parse_terms(terms: Option<&Bound<'_, PyAny>>) -> PyResult<Terms> {
    let Some(obj) = terms.filter(|t| !t.is_none()) else {
        return Ok(Terms::STATIC);
    };
    let names: Vec<String> = if let Ok(s) = obj.cast::<PyString>() {
        vec![s.to_cow()?.into_owned()]
    } else {
        let iter = obj.try_iter().map_err(|_| {
            value_error(format!(
                "terms must be None or a list of term names among {}",
                known_terms()
            ))
        })?;
        let mut v = Vec::new();
        for item in iter {
            let item = item?;
            v.push(item.extract::<String>().map_err(|_| {
                value_error(format!(
                    "terms: term names must be strings; got {}",
                    describe(&item)
                ))
            })?);
        }
        v
    };
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    terms_from_names(&names).map_err(|e| value_error(format!("terms {e}")))
}

/// The terms named; the error (after the argument's name) for an unknown name or none.
fn terms_from_names(names: &[&str]) -> Result<Terms, String> {
    let mut t = Terms::NONE;
    for name in names {
        if !t.set(name) {
            return Err(format!(
                "names an unknown term {name:?}; the terms are {}",
                known_terms()
            ));
        }
    }
    if t.count() == 0 {
        return Err(format!(
            "is empty; estimate at least one of {}",
            known_terms()
        ));
    }
    Ok(t)
}

/// The term names, quoted, for messages.
fn known_terms() -> String {
    TERM_NAMES
        .iter()
        .map(|n| format!("\"{n}\""))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Names of the estimated terms.
fn term_names(t: &Terms) -> Vec<&'static str> {
    [
        t.k,
        t.bias,
        t.g_sensitivity,
        t.time_offset,
        t.bias_rate,
        t.bias_quadratic,
        t.asymmetry,
        t.nonlinearity,
        t.g_squared,
    ]
    .into_iter()
    .zip(TERM_NAMES)
    .filter_map(|(on, name)| on.then_some(name))
    .collect()
}

/// The core's error as a message naming the Python arguments where it concerns a sample.
fn gyro_error_message(e: &GyroError) -> String {
    match e {
        GyroError::BadSample {
            stream: "attitude",
            index,
            ..
        } => format!("t_att[{index}] / euler[{index}] / euler_cov[{index}]: {e}"),
        GyroError::BadSample {
            stream: "gyro",
            index,
            ..
        } => format!("t_gyro[{index}] / gyro[{index}]: {e}"),
        _ => e.to_string(),
    }
}

/// What the detached computation returns.
struct Outcome {
    fit: GyroFit,
    attitude_variance: Option<f64>,
    allan_taus: Vec<f64>,
    allan_adev: Vec<[f64; 3]>,
}

/// The result of `calibrate_gyro`: the gyro's error model
/// gyro(t) = K w(t + time_offset) + bias + G f(t + time_offset) + noise, its uncertainty and
/// the fit's statistics.
///
/// t is the gyro's clock and t + time_offset the camera's (the attitude's); w the body rate
/// (rad/s, body axes); f = B [0, 0, gravity] the specific force in body axes (m/s^2). K, bias
/// and G are in the gyro's raw units (per rad/s, -, per m/s^2). The further terms, when
/// estimated, add asymmetry |w| + nonlinearity_quadratic w^2 + nonlinearity_cubic w^3 (per
/// axis) and G2 @ [fx^2, fy^2, fx fy, fx fz, fy fz]. Terms that were not estimated hold their
/// fixed values (K = identity, bias = 0, G = 0, time_offset = 0, the further terms 0) with
/// standard deviation 0. to_dict() gives the whole result as built-ins (json.dumps works on it),
/// GyroCalibration.from_dict() restores it exactly; results compare equal when every number
/// is equal, and pickle losslessly.
///
/// A result of run (or GyroCalibration.load of a gyro.json written by `gyrocal run` or
/// `gyrocal calibrate-gyro`) also carries the optical reference's uncertainty budget:
/// std_reference, std_total, budget (each source's share), budget_sources and exact_sources
/// (docs/uncertainty.md); they are None (or empty) for calibrate_gyro's results.
#[pyclass(module = "gyrocal", name = "GyroCalibration", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PyGyroCalibration {
    fit: GyroFit,
    attitude_variance: Option<f64>,
    allan_taus: Vec<f64>,
    allan_adev: Vec<[f64; 3]>,
    budget: Option<BudgetStd>,
}

fn rows3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    core::array::from_fn(|i| core::array::from_fn(|j| m[(i, j)]))
}

fn rows3x5(m: &SMatrix<f64, 3, G2_PRODUCTS>) -> [[f64; G2_PRODUCTS]; 3] {
    core::array::from_fn(|i| core::array::from_fn(|j| m[(i, j)]))
}

fn covariance_rows(c: &SMatrix<f64, N_PARAMS, N_PARAMS>) -> Vec<Vec<f64>> {
    (0..N_PARAMS)
        .map(|i| (0..N_PARAMS).map(|j| c[(i, j)]).collect())
        .collect()
}

impl PyGyroCalibration {
    /// A run's gyro result: its fit, its Allan deviation (empty when the record was too short
    /// for the report's) and its budget. The same numbers as `GyroCalibration.load` of the
    /// gyro.json the run wrote.
    pub(crate) fn from_result(r: &GyroResult) -> Self {
        let (allan_taus, allan_adev) = r
            .allan
            .as_ref()
            .map(|a| (a.taus_s.clone(), a.adev_rad_s.clone()))
            .unwrap_or_default();
        PyGyroCalibration {
            fit: r.fit,
            attitude_variance: None,
            allan_taus,
            allan_adev,
            budget: r.budget.as_ref().map(BudgetStd::new),
        }
    }

    /// What the fit's check of its linear regime says when it fails (its standard deviations
    /// then do not describe its errors), `None` when it holds.
    pub(crate) fn outside_linear_regime(&self) -> Option<String> {
        self.fit.linearity.as_ref().and_then(linearity_failure)
    }

    /// How many reference sources the budget has (0 without one).
    pub(crate) fn budget_source_count(&self) -> usize {
        self.budget.as_ref().map_or(0, |b| b.sources.len())
    }

    /// The standard deviations, with the keys and shapes of the estimate.
    fn std_dict(&self) -> StdDict {
        let s = self.fit.std();
        StdDict::of(&s)
    }

    /// Standard deviations in the parameter vector's order as a `std`-like dict.
    fn std_dict_of(&self, v: &[f64]) -> StdDict {
        let sd = SMatrix::<f64, N_PARAMS, 1>::from_fn(|i, _| v.get(i).copied().unwrap_or(0.0));
        StdDict::of(&GyroModel::from_vector(&sd, self.fit.model.bias_epoch_s))
    }

    /// `std_reference` and `std_total`.
    fn budget_std_dicts(&self) -> (Option<StdDict>, Option<StdDict>) {
        match &self.budget {
            None => (None, None),
            Some(b) => (
                Some(self.std_dict_of(&b.std_reference)),
                Some(self.std_dict_of(&b.std_total)),
            ),
        }
    }

    /// The dict of `to_dict`.
    fn dict(&self) -> GyroDict<'_> {
        let f = &self.fit;
        let m = &f.model;
        let (std_reference, std_total) = self.budget_std_dicts();
        GyroDict {
            k: rows3(&m.k),
            bias: m.bias.into(),
            g: rows3(&m.g_sensitivity),
            time_offset: m.time_offset_s,
            std: self.std_dict(),
            covariance: covariance_rows(&f.covariance),
            parameter_names: &PARAMETER_NAMES,
            terms: term_names(&f.terms)
                .into_iter()
                .map(Cow::Borrowed)
                .collect(),
            residual_rms: f.residual_rms_rad,
            rate_noise_psd: f.rate_noise_psd,
            rate_noise: Cow::Borrowed(f.rate_noise.name()),
            linearity: f.linearity.as_ref().map(LinearityDict::from),
            chi2: f.chi2,
            dof: f.dof,
            intervals: f.intervals,
            intervals_skipped: f.intervals_skipped,
            attitude_variance: self.attitude_variance,
            allan: AllanDict {
                taus: Cow::Borrowed(&self.allan_taus),
                adev: Cow::Borrowed(&self.allan_adev),
            },
            coarse_time_offset: f.coarse_time_offset_s,
            iterations: f.iterations,
            bias_rate: m.bias_rate.into(),
            bias_quadratic: m.bias_quadratic.into(),
            bias_epoch: Some(m.bias_epoch_s),
            asymmetry: m.asymmetry.into(),
            nonlinearity_quadratic: m.nonlinearity_quadratic.into(),
            nonlinearity_cubic: m.nonlinearity_cubic.into(),
            g2: rows3x5(&m.g_squared),
            separation: f.separation.map(|s| s.iter().copied().collect()),
            autocorrelation: f.autocorrelation.map(|s| s.iter().copied().collect()),
            motion_range: f.range,
            std_reference,
            std_total,
            budget_std: self.budget.as_ref().map(Cow::Borrowed),
        }
    }
}

/// `GyroCalibration.std` (as lists in `to_dict`).
#[derive(Default, serde::Serialize)]
struct StdDict {
    #[serde(rename = "K")]
    k: [[f64; 3]; 3],
    bias: [f64; 3],
    #[serde(rename = "G")]
    g: [[f64; 3]; 3],
    time_offset: f64,
    asymmetry: [f64; 3],
    nonlinearity_quadratic: [f64; 3],
    nonlinearity_cubic: [f64; 3],
    #[serde(rename = "G2")]
    g2: [[f64; G2_PRODUCTS]; 3],
}

impl StdDict {
    /// The dict of standard deviations held in a model's shape.
    fn of(s: &GyroModel) -> Self {
        StdDict {
            k: rows3(&s.k),
            bias: s.bias.into(),
            g: rows3(&s.g_sensitivity),
            time_offset: s.time_offset_s,
            asymmetry: s.asymmetry.into(),
            nonlinearity_quadratic: s.nonlinearity_quadratic.into(),
            nonlinearity_cubic: s.nonlinearity_cubic.into(),
            g2: rows3x5(&s.g_squared),
        }
    }

    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("K", matrix_to_array(py, &self.k))?;
        d.set_item("bias", vector_to_array(py, &self.bias))?;
        d.set_item("G", matrix_to_array(py, &self.g))?;
        d.set_item("time_offset", self.time_offset)?;
        d.set_item("asymmetry", vector_to_array(py, &self.asymmetry))?;
        d.set_item(
            "nonlinearity_quadratic",
            vector_to_array(py, &self.nonlinearity_quadratic),
        )?;
        d.set_item(
            "nonlinearity_cubic",
            vector_to_array(py, &self.nonlinearity_cubic),
        )?;
        d.set_item(
            "G2",
            crate::convert::nd_array(py, &[3, G2_PRODUCTS], self.g2.concat())?,
        )?;
        Ok(d)
    }
}

/// `GyroCalibration.linearity` (`holds` is derived: read, then recomputed).
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(
    deny_unknown_fields,
    expecting = "a dict of least_determined, time_offset and holds, or None"
)]
struct LinearityDict {
    least_determined: [f64; 2],
    /// Present, None when the clock offset was not estimated.
    #[serde(deserialize_with = "required")]
    time_offset: Option<[f64; 2]>,
    /// Absent from dicts written before it was kept.
    #[serde(default)]
    least_determined_by: Option<[Cow<'static, str>; 2]>,
    holds: bool,
    #[serde(default, deserialize_with = "derived")]
    failure: Option<String>,
}

impl From<&Linearity> for LinearityDict {
    fn from(l: &Linearity) -> Self {
        LinearityDict {
            least_determined: l.least_determined,
            time_offset: l.time_offset,
            least_determined_by: l
                .least_determined_by
                .map(|by| by.map(|p| Cow::Borrowed(PARAMETER_NAMES[p]))),
            holds: l.holds(),
            failure: linearity_failure(l),
        }
    }
}

/// The `allan` entry of `to_dict`.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, expecting = "a dict of taus and adev")]
struct AllanDict<'a> {
    taus: Cow<'a, [f64]>,
    adev: Cow<'a, [[f64; 3]]>,
}

/// `GyroCalibration.to_dict()`, in its keys' order, and what `from_dict` reads: written from
/// a result's fields, read back owned. The keys absent from dicts written before their term
/// or check existed default to what those dicts meant; the derived ones (std, parameter_names,
/// std_reference, std_total) are only checked for presence.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct GyroDict<'a> {
    #[serde(rename = "K")]
    k: [[f64; 3]; 3],
    bias: [f64; 3],
    #[serde(rename = "G")]
    g: [[f64; 3]; 3],
    time_offset: f64,
    #[serde(deserialize_with = "derived")]
    std: StdDict,
    covariance: Vec<Vec<f64>>,
    #[serde(deserialize_with = "derived")]
    parameter_names: &'static [&'static str],
    terms: Vec<Cow<'static, str>>,
    residual_rms: f64,
    rate_noise_psd: f64,
    #[serde(default = "estimated")]
    rate_noise: Cow<'static, str>,
    #[serde(default)]
    linearity: Option<LinearityDict>,
    chi2: f64,
    dof: usize,
    intervals: usize,
    intervals_skipped: usize,
    #[serde(default)]
    attitude_variance: Option<f64>,
    allan: AllanDict<'a>,
    #[serde(default)]
    coarse_time_offset: Option<f64>,
    #[serde(default)]
    iterations: u32,
    // The bias drift (zero unless its terms were estimated) and its epoch: with them the dict
    // holds the whole model, so that from_dict is exact.
    #[serde(default)]
    bias_rate: [f64; 3],
    #[serde(default)]
    bias_quadratic: [f64; 3],
    #[serde(default)]
    bias_epoch: Option<f64>,
    // The rate model's further terms (zero unless estimated), each parameter's separation
    // and the motion's range.
    #[serde(default)]
    asymmetry: [f64; 3],
    #[serde(default)]
    nonlinearity_quadratic: [f64; 3],
    #[serde(default)]
    nonlinearity_cubic: [f64; 3],
    #[serde(default, rename = "G2")]
    g2: [[f64; G2_PRODUCTS]; 3],
    #[serde(default)]
    separation: Option<Vec<f64>>,
    #[serde(default)]
    autocorrelation: Option<Vec<f64>>,
    #[serde(default)]
    motion_range: Option<MotionRange>,
    // The budget (None without one): std_reference and std_total in std's shapes, derived
    // from budget_std, which holds every parameter's standard deviation by source (the
    // budget_std of gyro.json).
    #[serde(default, deserialize_with = "derived")]
    std_reference: Option<StdDict>,
    #[serde(default, deserialize_with = "derived")]
    std_total: Option<StdDict>,
    #[serde(default)]
    budget_std: Option<Cow<'a, BudgetStd>>,
}

/// An entry that must be present even when it may be None (serde takes a missing `Option`
/// for None otherwise).
fn required<'de, D: serde::Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<T, D::Error> {
    T::deserialize(d)
}

/// A derived entry of the dict: any value is read and dropped (the result recomputes it).
fn derived<'de, D: serde::Deserializer<'de>, T: Default>(d: D) -> Result<T, D::Error> {
    serde::de::IgnoredAny::deserialize(d)?;
    Ok(T::default())
}

/// The check a `linearity` dict holds (`holds` and `failure` are derived from it).
fn linearity_of(l: LinearityDict) -> Result<Linearity, (&'static str, String)> {
    let index = |name: &str| {
        PARAMETER_NAMES
            .iter()
            .position(|p| *p == name)
            .ok_or_else(|| {
                (
                    "linearity",
                    format!("least_determined_by names an unknown parameter {name:?}"),
                )
            })
    };
    let least_determined_by = match &l.least_determined_by {
        Some([a, b]) => Some([index(a)?, index(b)?]),
        None => None,
    };
    Ok(Linearity {
        least_determined: l.least_determined,
        time_offset: l.time_offset,
        least_determined_by,
    })
}

/// A dict from before `rate_noise` existed: its rate noise was estimated.
fn estimated() -> Cow<'static, str> {
    Cow::Borrowed(RateNoise::Estimated.name())
}

impl GyroDict<'_> {
    /// The result this dict holds; `Err((key, problem))` for a value outside its domain.
    fn calibration(self) -> Result<PyGyroCalibration, (&'static str, String)> {
        // The model's own numbers must be finite: a NaN clock offset would make every
        // corrected sample NaN.
        let finite = |key: &'static str, v: &[f64]| match v.iter().find(|x| !x.is_finite()) {
            Some(x) => Err((key, format!("holds {x}; it must be finite"))),
            None => Ok(()),
        };
        let per_parameter = |key: &'static str, v: Option<Vec<f64>>| match v {
            None => Ok(None),
            Some(v) if v.len() != N_PARAMS => Err((
                key,
                format!(
                    "must have {N_PARAMS} values, one per parameter; got {}",
                    v.len()
                ),
            )),
            Some(v) => {
                finite(key, &v)?;
                Ok(Some(SMatrix::<f64, N_PARAMS, 1>::from_column_slice(&v)))
            }
        };
        finite("K", self.k.as_flattened())?;
        finite("bias", &self.bias)?;
        finite("G", self.g.as_flattened())?;
        finite("time_offset", &[self.time_offset])?;
        finite("bias_rate", &self.bias_rate)?;
        finite("bias_quadratic", &self.bias_quadratic)?;
        finite("bias_epoch", &[self.bias_epoch.unwrap_or(0.0)])?;
        finite("asymmetry", &self.asymmetry)?;
        finite("nonlinearity_quadratic", &self.nonlinearity_quadratic)?;
        finite("nonlinearity_cubic", &self.nonlinearity_cubic)?;
        finite("G2", self.g2.as_flattened())?;
        let m3 = |m: &[[f64; 3]; 3]| Matrix3::from_fn(|i, j| m[i][j]);
        let model = GyroModel {
            k: m3(&self.k),
            bias: Vector3::from(self.bias),
            g_sensitivity: m3(&self.g),
            time_offset_s: self.time_offset,
            bias_rate: Vector3::from(self.bias_rate),
            bias_quadratic: Vector3::from(self.bias_quadratic),
            bias_epoch_s: self.bias_epoch.unwrap_or(0.0),
            asymmetry: Vector3::from(self.asymmetry),
            nonlinearity_quadratic: Vector3::from(self.nonlinearity_quadratic),
            nonlinearity_cubic: Vector3::from(self.nonlinearity_cubic),
            g_squared: SMatrix::<f64, 3, G2_PRODUCTS>::from_fn(|i, j| self.g2[i][j]),
        };
        // N_PARAMS rows, or the 28 of a dict written before the rate model's further terms
        // existed (those terms then fixed, with zero rows).
        const BEFORE_RATE_TERMS: usize = 28;
        let c = &self.covariance;
        let n = c.len();
        if !matches!(n, BEFORE_RATE_TERMS | N_PARAMS) || c.iter().any(|row| row.len() != n) {
            return Err((
                "covariance",
                format!(
                    "must be {N_PARAMS} rows of {N_PARAMS} (or {BEFORE_RATE_TERMS} of \
                     {BEFORE_RATE_TERMS}, from before the rate model's further terms); got {n} \
                     rows"
                ),
            ));
        }
        let covariance = SMatrix::from_fn(|i, j| if i < n && j < n { c[i][j] } else { 0.0 });
        let names: Vec<&str> = self.terms.iter().map(|t| t.as_ref()).collect();
        let terms = terms_from_names(&names).map_err(|e| ("terms", e))?;
        let rate_noise = RateNoise::from_name(&self.rate_noise).ok_or_else(|| {
            (
                "rate_noise",
                format!(
                    "must be 'estimated', 'upper_bound' or 'given', not {:?}",
                    self.rate_noise
                ),
            )
        })?;
        let autocorrelation = per_parameter("autocorrelation", self.autocorrelation)?;
        if let Some(bad) = autocorrelation.iter().flatten().find(|&&x| x < 1.0) {
            return Err((
                "autocorrelation",
                format!("each factor must be at least 1, not {bad}"),
            ));
        }
        if let Some(r) = &self.motion_range {
            finite("motion_range", r.rate_rad_s.as_flattened())?;
            finite("motion_range", r.force_m_s2.as_flattened())?;
        }
        let AllanDict { taus, adev } = self.allan;
        if taus.len() != adev.len() {
            return Err((
                "allan",
                format!("{} taus but {} rows of adev", taus.len(), adev.len()),
            ));
        }
        let budget = self.budget_std.map(Cow::into_owned);
        if let Some(b) = &budget {
            b.check().map_err(|e| ("budget_std", e))?;
        }
        let fit = GyroFit {
            model,
            covariance,
            separation: per_parameter("separation", self.separation)?,
            autocorrelation,
            range: self.motion_range,
            terms,
            rate_noise_psd: self.rate_noise_psd,
            rate_noise,
            chi2: self.chi2,
            dof: self.dof,
            intervals: self.intervals,
            intervals_skipped: self.intervals_skipped,
            residual_rms_rad: self.residual_rms,
            coarse_time_offset_s: self.coarse_time_offset,
            iterations: self.iterations,
            linearity: self.linearity.map(linearity_of).transpose()?,
        };
        Ok(PyGyroCalibration {
            fit,
            attitude_variance: self.attitude_variance,
            allan_taus: taus.into_owned(),
            allan_adev: adev.into_owned(),
            budget,
        })
    }
}

#[pymethods]
impl PyGyroCalibration {
    /// Scale factors and misalignment K, a new (3, 3) float64 array (raw units per rad/s):
    /// row i is gyro axis i's response to the body rate's x, y, z components.
    #[getter(K)]
    fn k<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        matrix_to_array(py, &rows3(&self.fit.model.k))
    }

    /// Bias, a new (3,) float64 array (raw units).
    #[getter]
    fn bias<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector_to_array(py, self.fit.model.bias.as_slice())
    }

    /// g-sensitivity G, a new (3, 3) float64 array (raw units per m/s^2 of the specific force
    /// in body axes).
    #[getter(G)]
    fn g<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        matrix_to_array(py, &rows3(&self.fit.model.g_sensitivity))
    }

    /// Offset added to the gyro's timestamps to put them on the camera clock (s).
    #[getter]
    fn time_offset(&self) -> f64 {
        self.fit.model.time_offset_s
    }

    /// Scale-factor asymmetry A, a new (3,) float64 array (raw units per rad/s): output i gains
    /// A[i] |w_i|, its slope K_ii + A_i for positive rates and K_ii - A_i for negative ones;
    /// zero unless the term "asymmetry" was estimated.
    #[getter]
    fn asymmetry<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector_to_array(py, self.fit.model.asymmetry.as_slice())
    }

    /// Quadratic scale-factor nonlinearity, a new (3,) float64 array (raw units per
    /// (rad/s)^2): output i gains N2[i] w_i^2; zero unless "nonlinearity" was estimated.
    #[getter]
    fn nonlinearity_quadratic<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector_to_array(py, self.fit.model.nonlinearity_quadratic.as_slice())
    }

    /// Cubic scale-factor nonlinearity, a new (3,) float64 array (raw units per (rad/s)^3):
    /// output i gains N3[i] w_i^3; zero unless "nonlinearity" was estimated.
    #[getter]
    fn nonlinearity_cubic<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector_to_array(py, self.fit.model.nonlinearity_cubic.as_slice())
    }

    /// g-squared sensitivity, a new (3, 5) float64 array (raw units per (m/s^2)^2): the
    /// output gains G2 @ [fx^2, fy^2, fx fy, fx fz, fy fz]. In a 1-g field fz^2 is not
    /// separable: the squares' coefficients are less fz^2's, whose g^2 times is in the bias.
    /// Zero unless "G2" was estimated.
    #[getter(G2)]
    fn g2<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::convert::nd_array(
            py,
            &[3, G2_PRODUCTS],
            rows3x5(&self.fit.model.g_squared).concat(),
        )
    }

    /// Each parameter's separation, a new (len(parameter_names),) float64 array: the share of
    /// its information the other estimated parameters leave it (1: the motion separates it
    /// from them; below 0.01: poorly separated, its std over ten times what it would be
    /// alone); 0 for the terms not estimated. None for a result rebuilt from a dict or
    /// gyro.json without it.
    #[getter]
    fn separation<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.fit
            .separation
            .map(|s| vector_to_array(py, s.as_slice()))
    }

    /// Each parameter's standard-deviation factor for the attitude errors' correlation from
    /// frame to frame, a new (len(parameter_names),) float64 array, at least 1 (1 for the terms
    /// not estimated): the covariance includes it. None for a result rebuilt from a dict or
    /// gyro.json without it.
    #[getter]
    fn autocorrelation<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.fit
            .autocorrelation
            .map(|s| vector_to_array(py, s.as_slice()))
    }

    /// The estimated parameters the motion separates poorly (separation below 0.01), a tuple
    /// of (name, separation, most correlated parameter, correlation).
    #[getter]
    fn poorly_separated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let rows: Vec<(&str, f64, Option<&str>, f64)> = self
            .fit
            .poorly_separated()
            .map(|(p, share)| {
                let partner = self.fit.most_correlated(p);
                (
                    PARAMETER_NAMES[p],
                    share,
                    partner.map(|(q, _)| PARAMETER_NAMES[q]),
                    partner.map_or(0.0, |(_, rho)| rho),
                )
            })
            .collect();
        PyTuple::new(py, rows)
    }

    /// The rates and specific forces the motion covered, per body axis, the range over which
    /// the calibration holds: a dict with rate (3 rows of [lowest, highest], rad/s) and force
    /// (m/s^2), or None for a result rebuilt from a dict without it.
    #[getter]
    fn motion_range<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.fit
            .range
            .map(|r| {
                let d = PyDict::new(py);
                d.set_item("rate", matrix_to_array(py, &r.rate_rad_s))?;
                d.set_item("force", matrix_to_array(py, &r.force_m_s2))?;
                Ok(d)
            })
            .transpose()
    }

    /// Standard deviations, a dict with the keys and shapes of the estimate: K (3, 3), bias
    /// (3,), G (3, 3), asymmetry, nonlinearity_quadratic, nonlinearity_cubic (3,) and G2
    /// (3, 5) as new float64 arrays and time_offset (float); 0 for the terms not estimated.
    #[getter]
    fn std<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.std_dict().to_py(py)
    }

    /// The optical reference's standard deviations (all its sources together: camera
    /// calibration, marker survey, beam angles, spot frames; docs/uncertainty.md), a dict
    /// like std; None without a budget (calibrate_gyro's results).
    #[getter]
    fn std_reference<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.budget_std_dicts().0.map(|s| s.to_py(py)).transpose()
    }

    /// The total standard deviations, statistical and reference together (the two are
    /// independent), a dict like std; None without a budget. Never below std.
    #[getter]
    fn std_total<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.budget_std_dicts().1.map(|s| s.to_py(py)).transpose()
    }

    /// Each reference source's share: a dict from the source's name (those of
    /// budget_sources) to a dict like std of the standard deviations that source alone gives;
    /// None without a budget. The statistical share is std.
    #[getter]
    fn budget<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(b) = &self.budget else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        for s in &b.sources {
            d.set_item(&s.name, self.std_dict_of(&s.std).to_py(py)?)?;
        }
        Ok(Some(d))
    }

    /// The reference's sources the budget has a covariance for (tuple of str, among "camera
    /// calibration", "marker survey", "beam angles", "spot frames"); empty without a budget.
    #[getter]
    fn budget_sources<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let names: Vec<&str> = self
            .budget
            .iter()
            .flat_map(|b| b.sources.iter().map(|s| s.name.as_str()))
            .collect();
        PyTuple::new(py, names)
    }

    /// The sources taken as exact, each with why (tuple of str, e.g. "marker survey (the rig
    /// file gives no marker uncertainty)"); empty without a budget.
    #[getter]
    fn exact_sources<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let why: Vec<&str> = self
            .budget
            .iter()
            .flat_map(|b| b.exact.iter().map(String::as_str))
            .collect();
        PyTuple::new(py, why)
    }

    /// The gyro result of a gyro report (gyro.json) written by `gyrocal run` or `gyrocal
    /// calibrate-gyro -o`, with its budget: equal to what run returns for the same recording.
    /// Raises FileNotFoundError for a missing file and ValueError, naming the file and what
    /// is wrong, for a file that is not such a report (or one written by a gyrocal too old to
    /// hold the fit).
    #[classmethod]
    fn load(_cls: &Bound<'_, PyType>, py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<Self> {
        let path = crate::recording::path_arg(path, "path")?;
        crate::recording::must_exist(&path, "GyroCalibration.load")?;
        let file = py
            .detach(|| gyrocal_io::gyro::file::read_gyro_file(&path))
            .map_err(|e| value_error(crate::run::chain(&e)))?;
        let (allan_taus, allan_adev) = file
            .allan
            .map(|a| (a.taus_s, a.adev_rad_s))
            .unwrap_or_default();
        Ok(PyGyroCalibration {
            fit: file.fit,
            attitude_variance: None,
            allan_taus,
            allan_adev,
            budget: file.budget,
        })
    }

    /// Covariance of the 52 parameters, a new (52, 52) float64 array in the order of
    /// parameter_names: K row-major (K11, K12, ..., K33), bias (b1, b2, b3), G row-major
    /// (G11, ..., G33), time_offset (dt), the bias drift's rate (br1, br2, br3; raw units per
    /// s) and quadratic coefficient (bq1, bq2, bq3; raw units per s^2), the asymmetry (A1, A2,
    /// A3), the quadratic and cubic nonlinearity (N2_1 ... N2_3, N3_1 ... N3_3) and G2
    /// row-major (D1xx, D1yy, D1xy, D1xz, D1yz, D2xx, ..., D3yz). Rows and columns of the
    /// terms not estimated are zero.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat: Vec<f64> = covariance_rows(&self.fit.covariance).concat();
        crate::convert::nd_array(py, &[N_PARAMS, N_PARAMS], flat)
    }

    /// Names of the rows and columns of covariance (tuple of 52 str): "K11" ... "K33", "b1",
    /// "b2", "b3", "G11" ... "G33", "dt", "br1", "br2", "br3", "bq1", "bq2", "bq3", "A1", "A2",
    /// "A3", "N2_1", "N2_2", "N2_3", "N3_1", "N3_2", "N3_3", "D1xx" ... "D3yz".
    #[getter]
    fn parameter_names<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, PARAMETER_NAMES)
    }

    /// Names of the terms that were estimated (tuple of str, among "K", "bias", "G",
    /// "time_offset", "bias_rate", "bias_quadratic", "asymmetry", "nonlinearity", "G2").
    #[getter]
    fn terms<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, term_names(&self.fit.terms))
    }

    /// RMS of the residual rotation per axis over the intervals used (rad): the measured
    /// relative rotation between consecutive attitudes against the corrected gyro's.
    #[getter]
    fn residual_rms(&self) -> f64 {
        self.fit.residual_rms_rad
    }

    /// The overlapping Allan deviation of the corrected gyro's error, (taus, adev): taus a new
    /// (n,) float64 array of averaging times (s, octaves of the attitude interval), adev a new
    /// (n, 3) float64 array, one column per body axis (rad/s). From the residual rotations of
    /// consecutive attitude intervals (the longest run without a gap) summed into an angle per
    /// axis; it holds the attitude's white noise (slope -1) as well as the gyro's noise (angle
    /// random walk: slope -1/2).
    #[getter]
    fn allan<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let n = self.allan_taus.len();
        let flat: Vec<f64> = self.allan_adev.iter().flatten().copied().collect();
        Ok((
            vector_to_array(py, &self.allan_taus),
            crate::convert::nd_array(py, &[n, 3], flat)?,
        ))
    }

    /// Power spectral density of the gyro's rate noise used in the fit (rad^2/s, the angle
    /// random walk squared), estimated from the residuals (the whitened chi-square equals its
    /// degrees of freedom). It is only loosely determined, to a factor of about 2, when the
    /// attitude's noise dominates each interval; the standard deviations scale with its square
    /// root.
    #[getter]
    fn rate_noise_psd(&self) -> f64 {
        self.fit.rate_noise_psd
    }

    /// Where rate_noise_psd came from: "estimated"; "upper_bound" when the gyro's noise is
    /// below what the attitude resolves over the recording (the PSD at which the chi-square
    /// lies two standard deviations low; the uncertainties are then conservative);
    /// or "given" (the rate_noise_psd argument).
    #[getter]
    fn rate_noise(&self) -> &'static str {
        self.fit.rate_noise.name()
    }

    /// The fit's check of its linear regime, on which its standard deviations rest: a dict with
    /// least_determined and time_offset (the chi-square's rises at minus and plus one standard
    /// deviation along the least determined combination of the parameters and along the clock
    /// offset, None when it is not estimated; each is 1 when the residuals are linear in the
    /// parameters over that range), least_determined_by (the two parameters weighing most in
    /// that combination, as in parameter_names; None in a dict written before it was kept),
    /// holds (every rise within a ratio of 1.25 of 1) and failure (None when it holds, else the
    /// direction that fails, its rises and what they mean: a rise that is not positive or not
    /// finite says the fit is not at a minimum there, or the model is not defined one standard
    /// deviation away). When it does not hold (records of a second or two) the standard
    /// deviations do not describe the errors, and calibrate_gyro warns (RuntimeWarning) with
    /// failure. None for a result rebuilt from a dict written before the check existed.
    #[getter]
    fn linearity<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.fit
            .linearity
            .as_ref()
            .map(|l| to_py_dict(py, &LinearityDict::from(l)))
            .transpose()
    }

    /// Whitened chi-square of the residuals at the solution.
    #[getter]
    fn chi2(&self) -> f64 {
        self.fit.chi2
    }

    /// Degrees of freedom: 3 per interval less the estimated parameters.
    #[getter]
    fn dof(&self) -> usize {
        self.fit.dof
    }

    /// Number of attitude intervals used.
    #[getter]
    fn intervals(&self) -> usize {
        self.fit.intervals
    }

    /// Number of attitude intervals left out: gaps in the attitude (over 0.1 s) or in the gyro
    /// (over 0.05 s), or not covered by gyro samples.
    #[getter]
    fn intervals_skipped(&self) -> usize {
        self.fit.intervals_skipped
    }

    /// The isotropic attitude error variance per axis (rad^2) estimated from the residuals when
    /// euler_cov was None; None when euler_cov was given, or when it could not be estimated
    /// (then the nominal (1e-5 rad)^2 was used).
    #[getter]
    fn attitude_variance(&self) -> Option<f64> {
        self.attitude_variance
    }

    /// The result as a dict of built-ins (lists, floats, ints, str, None; json.dumps works on
    /// it). Keys: K, bias, G, time_offset, std (K, bias, G, time_offset), covariance (one row
    /// per parameter name), parameter_names, terms, residual_rms, rate_noise_psd, rate_noise, linearity, chi2, dof,
    /// intervals, intervals_skipped, attitude_variance, allan (taus, adev: n rows of 3),
    /// coarse_time_offset (s, the clock-offset search's result, or None), iterations, the
    /// bias drift bias_rate (raw units/s), bias_quadratic (raw units/s^2) with its epoch
    /// bias_epoch (s, gyro clock), the further terms asymmetry, nonlinearity_quadratic,
    /// nonlinearity_cubic and G2, separation and autocorrelation (one per parameter, or None) and motion_range
    /// (rate and force, or None); the budget: std_reference and std_total (like std, or
    /// None) and budget_std (None, or every parameter's standard deviation by source in
    /// parameter_names order: parameter_names, sources (name, std), std_reference, std_total,
    /// exact, frames, frames_held; gyro.json's budget_std). Floats are exact:
    /// GyroCalibration.from_dict(c.to_dict()) == c.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        to_py_dict(py, &self.dict())
    }

    /// The result from a dict as returned by to_dict (std and parameter_names are derived and
    /// only checked for presence). Raises ValueError naming the offending key for a missing,
    /// unknown or invalid entry.
    #[classmethod]
    fn from_dict(_cls: &Bound<'_, PyType>, d: &Bound<'_, PyAny>) -> PyResult<Self> {
        let d = d
            .cast::<PyDict>()
            .map_err(|_| value_error("GyroCalibration.from_dict needs a dict"))?;
        from_dict(d)
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let from_dict = slf.get_type().getattr("from_dict")?;
        Ok((from_dict, (slf.get().to_dict(slf.py())?,)))
    }

    /// The coefficients as a pandas DataFrame (pandas is imported here; it is not a
    /// dependency: ImportError without it), one row per parameter, indexed by
    /// parameter_names: value, std, with a budget std_reference, std_total and one column
    /// per source ("std camera calibration", ...), unit (raw/(rad/s) for K, raw for the bias,
    /// raw/(m/s^2) for G, s for dt, raw/s and raw/s^2 for the drift, raw/(rad/s),
    /// raw/(rad/s)^2 and raw/(rad/s)^3 for the asymmetry and nonlinearity, raw/(m/s^2)^2 for
    /// G2; raw is the gyro's output unit) and estimated (whether its term was fitted).
    fn to_dataframe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let f = &self.fit;
        let values: Vec<f64> = f.model.to_vector().iter().copied().collect();
        let std: Vec<f64> = f.std().to_vector().iter().copied().collect();
        let t = &f.terms;
        let (units, estimated): (Vec<&str>, Vec<bool>) = (0..N_PARAMS)
            .map(|i| match i {
                0..9 => ("raw/(rad/s)", t.k),
                9..12 => ("raw", t.bias),
                12..21 => ("raw/(m/s^2)", t.g_sensitivity),
                21 => ("s", t.time_offset),
                22..25 => ("raw/s", t.bias_rate),
                25..28 => ("raw/s^2", t.bias_quadratic),
                28..31 => ("raw/(rad/s)", t.asymmetry),
                31..34 => ("raw/(rad/s)^2", t.nonlinearity),
                34..37 => ("raw/(rad/s)^3", t.nonlinearity),
                _ => ("raw/(m/s^2)^2", t.g_squared),
            })
            .unzip();
        let mut c = crate::tables::Columns::new(py);
        c.add("parameter", PARAMETER_NAMES.to_vec())?;
        c.floats("value", &values)?;
        c.floats("std", &std)?;
        if let Some(b) = &self.budget {
            c.floats("std_reference", &b.std_reference)?;
            c.floats("std_total", &b.std_total)?;
            for s in &b.sources {
                c.floats(&format!("std {}", s.name), &s.std)?;
            }
        }
        c.add("unit", units)?;
        c.add("estimated", estimated)?;
        c.frame("GyroCalibration.to_dataframe", Some("parameter"))
    }

    fn __repr__(&self) -> String {
        let f = &self.fit;
        let m = &f.model;
        // With a budget the values are shown with their total standard deviation.
        let s = match &self.budget {
            Some(b) => GyroModel::from_vector(
                &SMatrix::<f64, N_PARAMS, 1>::from_fn(|i, _| b.std_total[i]),
                m.bias_epoch_s,
            ),
            None => f.std(),
        };
        let pm = |v: f64, e: f64| format!("{} +- {}", sci(v, 6, true), sci(e, 1, false));
        let rows = |v: &Matrix3<f64>, e: &Matrix3<f64>| -> String {
            let row = |i: usize| {
                let cells: Vec<String> = (0..3).map(|j| pm(v[(i, j)], e[(i, j)])).collect();
                format!("[{}]", cells.join(", "))
            };
            format!("[{}, {}, {}]", row(0), row(1), row(2))
        };
        let vec3 = |v: &Vector3<f64>, e: &Vector3<f64>| -> String {
            let cells: Vec<String> = (0..3).map(|i| pm(v[i], e[i])).collect();
            format!("[{}]", cells.join(", "))
        };
        // The further terms only when estimated.
        let mut further = String::new();
        if f.terms.asymmetry {
            further += &format!(
                "\n  asymmetry = {} raw/(rad/s),",
                vec3(&m.asymmetry, &s.asymmetry)
            );
        }
        if f.terms.nonlinearity {
            further += &format!(
                "\n  nonlinearity_quadratic = {} raw/(rad/s)^2,\n  nonlinearity_cubic = {} \
                 raw/(rad/s)^3,",
                vec3(&m.nonlinearity_quadratic, &s.nonlinearity_quadratic),
                vec3(&m.nonlinearity_cubic, &s.nonlinearity_cubic)
            );
        }
        if f.terms.g_squared {
            let row = |i: usize| {
                let cells: Vec<String> = (0..G2_PRODUCTS)
                    .map(|j| pm(m.g_squared[(i, j)], s.g_squared[(i, j)]))
                    .collect();
                format!("[{}]", cells.join(", "))
            };
            further += &format!(
                "\n  G2 = [{}, {}, {}] raw/(m/s^2)^2,",
                row(0),
                row(1),
                row(2)
            );
        }
        format!(
            "GyroCalibration(\n  K = {} raw/(rad/s),\n  bias = {} raw,\n  G = {} raw/(m/s^2),\n  \
             time_offset = {} s,{further}\n  terms={:?}, residual_rms={:.3e} rad, intervals={}, \
             chi2/dof={:.3}, rate_noise={}{})",
            rows(&m.k, &s.k),
            vec3(&m.bias, &s.bias),
            rows(&m.g_sensitivity, &s.g_sensitivity),
            pm(m.time_offset_s, s.time_offset_s),
            term_names(&f.terms),
            f.residual_rms_rad,
            f.intervals,
            f.chi2 / f.dof.max(1) as f64,
            f.rate_noise.name(),
            match &self.budget {
                Some(b) => format!(
                    ",\n  +- is std_total (statistical and reference: {})",
                    b.sources
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                None => String::new(),
            }
        )
    }
}

/// `v` in scientific notation as Python prints it (`+9.996249e-01`: a sign when `signed`, two
/// exponent digits), for reprs read by Python users.
fn sci(v: f64, digits: usize, signed: bool) -> String {
    let text = if signed {
        format!("{v:+.digits$e}")
    } else {
        format!("{v:.digits$e}")
    };
    match text.split_once('e') {
        Some((mantissa, exp)) => {
            let (sign, num) = exp.strip_prefix('-').map_or(("+", exp), |n| ("-", n));
            format!("{mantissa}e{sign}{num:0>2}")
        }
        None => text, // NaN, inf
    }
}

/// `GyroCalibration.from_dict`.
fn from_dict(d: &Bound<'_, PyDict>) -> PyResult<PyGyroCalibration> {
    let what = "gyro calibration dict";
    let dict: GyroDict<'static> = from_py(d, what, Floats::Any)?;
    dict.calibration()
        .map_err(|(key, problem)| value_error(format!("{what}['{key}']: {problem}")))
}

/// Calibrates a gyro against the optical attitude: estimates K, bias, G and time_offset of
/// gyro(t) = K w(t + time_offset) + bias + G f(t + time_offset) + noise (see GyroCalibration).
///
/// t_att: (M,) attitude times (s, camera clock), strictly increasing.
/// euler: (M, 3) attitudes [yaw, pitch, roll] (radians, eq. 2; see euler_to_matrix).
/// t_gyro: (N,) gyro times (s, gyro clock), strictly increasing.
/// gyro: (N, 3) raw gyro output, any unit (K converts rad/s to it: with rad/s, K is near the
/// identity).
///
/// Keyword-only:
/// - euler_cov: (M, 3, 3) covariance of each row of euler (rad^2; as returned by attitude),
///   or None: the attitude's noise is then unknown, and is taken as isotropic and the same
///   for every sample: a first fit with a nominal (1e-5 rad)^2 per axis, the variance
///   estimated from the correlation of consecutive residuals (see attitude_variance), and the
///   final fit with it.
/// - gravity: magnitude of gravity (m/s^2, default 9.80665); f = B [0, 0, gravity].
/// - terms: None (the static model: "K", "bias", "G", "time_offset") or a list of the terms
///   to estimate among those and "bias_rate", "bias_quadratic" (the bias drifting over the
///   recording, b(t) = bias + bias_rate (t - bias_epoch) + bias_quadratic (t - bias_epoch)^2,
///   the epoch mid-recording on the gyro clock), "asymmetry" (+ A |w| per axis),
///   "nonlinearity" (+ N2 w^2 + N3 w^3 per axis) and "G2" (+ G2 @ [fx^2, fy^2, fx fy, fx fz,
///   fy fz]), IEEE Std 952's and 1431's further terms (docs/gyro.md says which a free swing
///   resolves); the others hold K = identity, bias = 0, G = 0, time_offset = 0, no drift and
///   no further term.
/// - rate_noise_psd: None (estimated from the residuals) or the gyro's rate-noise power
///   spectral density (rad^2/s, the angle random walk squared, e.g. from a datasheet); the
///   result's rate_noise is then "given".
/// - time_offset: the clock offset's initial value (s, added to t_gyro to put it on the
///   camera's clock; default 0): the centre of a bounded search, or the value when
///   "time_offset" is not among the terms.
/// - max_time_offset: None (search every clock offset at which the two streams overlap by a
///   quarter of the shorter) or a bound (s) on the search around time_offset; bound it when a
///   periodic or very short motion makes the offset ambiguous (the error says so).
/// - progress: None, a callable called as progress(done, total) with the passes done of 3
///   (the fit; the attitude noise's estimate and the second fit; the Allan deviation), on the
///   calling thread, or True for a tqdm bar (tqdm is optional: without it, a UserWarning and
///   no bar).
///
/// The gyro's output may be in any unit (counts, volts, deg/s), its axes in any order and sign:
/// the fit starts from K, the bias and the clock offset found from the data (docs/gyro.md).
/// Attitude intervals longer than 0.1 s and gyro gaps longer than 0.05 s are left out. Returns
/// a GyroCalibration. Raises ValueError for invalid input (naming the argument: wrong shapes,
/// NaN, times that do not increase, unknown term names) and for a failed calibration (with the
/// core's explanation: the streams do not overlap, the output does not follow the motion, the
/// clock offset is ambiguous, a term is not excited by the motion, ...), and names the likely
/// unit for times
/// that look like ms, us or ns (their median spacing longer than the longest interval the fit
/// uses) or angles that look like degrees (a pitch beyond pi/2 in every row, or beyond pi).
/// Runs on a worker thread without the GIL; Ctrl-C raises KeyboardInterrupt within about
/// 50 ms (the fit stops at its next iteration). Warns
/// (RuntimeWarning) when the fit is outside its linear regime (see GyroCalibration.linearity):
/// its standard deviations then do not describe its errors.
#[pyfunction]
#[pyo3(signature = (
    t_att,
    euler,
    t_gyro,
    gyro,
    *,
    euler_cov = None,
    gravity = 9.80665,
    terms = None,
    rate_noise_psd = None,
    time_offset = 0.0,
    max_time_offset = None,
    progress = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn calibrate_gyro(
    py: Python<'_>,
    t_att: &Bound<'_, PyAny>,
    euler: &Bound<'_, PyAny>,
    t_gyro: &Bound<'_, PyAny>,
    gyro: &Bound<'_, PyAny>,
    euler_cov: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = real)] gravity: f64,
    terms: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = crate::convert::optional_real)] rate_noise_psd: Option<f64>,
    #[pyo3(from_py_with = real)] time_offset: f64,
    #[pyo3(from_py_with = crate::convert::optional_real)] max_time_offset: Option<f64>,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<PyGyroCalibration> {
    let defaults = GyroFitOptions::default();
    // Reading and checking millions of samples takes a while on this thread: a Ctrl-C during
    // it is raised between the steps, before any work has started.
    let t_att = times(t_att, "t_att")?;
    check_time_unit(&t_att, "t_att", defaults.max_interval_s)?;
    py.check_signals()?;
    let angles = rows(euler, "euler", t_att.len(), "t_att")?;
    check_euler_unit(&angles, "euler")?;
    py.check_signals()?;
    let t_gyro = times(t_gyro, "t_gyro")?;
    check_time_unit(&t_gyro, "t_gyro", defaults.max_gyro_gap_s)?;
    py.check_signals()?;
    let raw = rows(gyro, "gyro", t_gyro.len(), "t_gyro")?;
    check_fit_args(rate_noise_psd, time_offset, max_time_offset)?;
    py.check_signals()?;
    let reporter = crate::longcall::Reporter::from_arg(progress, "calibrate_gyro", "pass")?;
    let covs = euler_cov
        .filter(|c| !c.is_none())
        .map(|c| euler_covariances(c, t_att.len()))
        .transpose()?;
    if !(gravity.is_finite() && gravity >= 0.0) {
        return Err(value_error(format!(
            "gravity is {gravity}; it must be finite and >= 0 (m/s^2)"
        )));
    }
    let terms = parse_terms(terms)?;
    let nominal = Matrix3::identity() * (NOMINAL_ATTITUDE_STD * NOMINAL_ATTITUDE_STD);
    let mut att: Vec<AttitudeSample> = t_att
        .iter()
        .zip(&angles)
        .enumerate()
        .map(|(i, (&t_s, &[yaw, pitch, roll]))| {
            let covariance = match &covs {
                Some(c) => {
                    let j = body_error_jacobian(yaw, pitch, roll);
                    let body = j * c[i] * j.transpose();
                    (body + body.transpose()) * 0.5
                }
                None => nominal,
            };
            AttitudeSample {
                t_s,
                matrix: euler_to_matrix(yaw, pitch, roll),
                covariance,
            }
        })
        .collect();
    py.check_signals()?;
    let samples: Vec<GyroSample> = t_gyro
        .iter()
        .zip(&raw)
        .map(|(&t_s, r)| GyroSample {
            t_s,
            raw: Vector3::from(*r),
            invalid: false,
        })
        .collect();
    let given = covs.is_some();
    // On Ctrl-C the fit stops at its next iteration (gyrocal_io's executor polls the flag).
    let work = move |counter: &crate::longcall::Counter| -> Result<Outcome, String> {
        let err = |e: GyroError| gyro_error_message(&e);
        let mut options = GyroFitOptions {
            terms,
            gravity,
            rate_noise_psd,
            initial: GyroModel {
                time_offset_s: time_offset,
                ..GyroModel::IDEAL
            },
            max_time_offset_s: max_time_offset,
            ..GyroFitOptions::default()
        };
        // Progress by pass: the fit, the attitude noise's estimate and second fit, the Allan
        // deviation.
        counter.set(0, 3);
        let mut fit =
            gyrocal_io::parallel::calibrate_gyro(&att, &samples, &options).map_err(err)?;
        counter.set(1, 3);
        let mut attitude_variance = None;
        if !given {
            attitude_variance =
                core_gyro::estimate_attitude_noise(&att, &samples, &fit.model, &options)
                    .map_err(err)?;
            if let Some(v) = attitude_variance {
                for a in &mut att {
                    a.covariance = Matrix3::identity() * v;
                }
                // Start from the first fit: no second search of the clock offset.
                options.initial = fit.model;
                options.max_time_offset_s = Some(0.0);
                options.linear_start = false;
                fit =
                    gyrocal_io::parallel::calibrate_gyro(&att, &samples, &options).map_err(err)?;
            }
        }
        counter.set(2, 3);
        let allan = gyrocal_io::gyro::residual_allan(&att, &samples, &fit.model, &options)
            .map_err(|e| match e {
                ResidualAllanError::Gyro(e) => gyro_error_message(&e),
                e => e.to_string(),
            })?;
        Ok(Outcome {
            fit,
            attitude_variance,
            allan_taus: allan.taus_s,
            allan_adev: allan.adev_rad_s,
        })
    };
    let outcome = crate::longcall::run(py, reporter, work)?;
    let o = outcome.map_err(value_error)?;
    if let Some(l) = o.fit.linearity.filter(|l| !l.holds()) {
        // The result stands (a caller may still want it), but its standard deviations do not
        // describe its errors: say so where a script's author will see it.
        let warning = py.get_type::<PyRuntimeWarning>();
        PyErr::warn(
            py,
            &warning,
            &std::ffi::CString::new(format!(
                "calibrate_gyro: the fit is outside its linear regime ({}; see \
                 GyroCalibration.linearity): its standard deviations do not describe its \
                 errors; record longer or with more motion",
                linearity_failure(&l).unwrap_or_default()
            ))
            .unwrap_or_default(),
            1,
        )?;
    }
    Ok(PyGyroCalibration {
        fit: o.fit,
        attitude_variance: o.attitude_variance,
        allan_taus: o.allan_taus,
        allan_adev: o.allan_adev,
        budget: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use gyrocal_core::rotation::{exp_so3, log_so3};

    /// The body-frame error of a small change of the Euler angles is `eps = B J d`, with
    /// `B_new = exp(-[eps x]) B` (the sense of `AttitudeSample::covariance`).
    #[test]
    fn body_error_jacobian_matches_finite_differences() {
        let h = 1e-6;
        for &(yaw, pitch, roll) in &[
            (0.3, -0.2, 0.4),
            (-2.5, 1.1, -0.7),
            (1.9, -1.3, 2.8),
            (0.0, 0.0, 0.0),
        ] {
            let b = euler_to_matrix(yaw, pitch, roll);
            let j = body_error_jacobian(yaw, pitch, roll);
            for k in 0..3 {
                let mut d = [0.0; 3];
                d[k] = h;
                let plus = euler_to_matrix(yaw + d[0], pitch + d[1], roll + d[2]);
                let minus = euler_to_matrix(yaw - d[0], pitch - d[1], roll - d[2]);
                // exp(-[eps x]) = B_new B^T.
                let e_plus = -log_so3(&(plus * b.transpose()));
                let e_minus = -log_so3(&(minus * b.transpose()));
                let fd = (e_plus - e_minus) / (2.0 * h);
                let col: Vector3<f64> = j.column(k).into();
                assert!((fd - col).norm() < 1e-8, "{fd} vs {col}");
                // And the sense: the perturbed matrix is exp(-[eps x]) B.
                let eps = col * h;
                assert!((exp_so3(&-eps) * b - plus).amax() < 1e-11);
            }
        }
    }
}
