//! Reading a gyro report back (`gyro.json`, [`super::GyroResult::to_json`], written by `gyrocal
//! run` and `gyrocal calibrate-gyro -o`): the fit in the model's own units with its covariance
//! (`fit`), the budget's standard deviations of the model's parameters by source
//! (`budget_std`), and the report in a gyro engineer's units (`report`), for the Python
//! package's `GyroCalibration.load` and the viewer.

use super::report::{BudgetSummary, Value};
use crate::budget::GyroBudget;
use gyrocal_core::gyro::{GyroFit, N_PARAMS, PARAMETER_NAMES};
use std::path::{Path, PathBuf};

/// One source's standard deviations of the model's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SourceStdRecord {
    /// The source (one of [`crate::budget::REFERENCE_SOURCES`]).
    pub name: String,
    /// Standard deviation of each parameter from this source alone (`parameter_names` order,
    /// the model's units).
    pub std: Vec<f64>,
}

/// The budget's standard deviations of the model's parameters (`budget_std` in `gyro.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BudgetStd {
    /// The parameters, [`PARAMETER_NAMES`].
    pub parameter_names: Vec<String>,
    /// The reference's sources with a covariance, each with its share.
    pub sources: Vec<SourceStdRecord>,
    /// The reference's standard deviations, all its sources together.
    pub std_reference: Vec<f64>,
    /// Statistical and reference together.
    pub std_total: Vec<f64>,
    /// Sources taken as exact, with why.
    pub exact: Vec<String>,
    /// Frames posed again for the sensitivity.
    pub frames: usize,
    /// Frame poses kept at their nominal value under a moved parameter.
    pub frames_held: usize,
}

impl BudgetStd {
    /// The standard deviations of `budget`.
    pub fn new(budget: &GyroBudget) -> Self {
        BudgetStd {
            parameter_names: PARAMETER_NAMES.iter().map(|s| (*s).to_owned()).collect(),
            sources: budget
                .sources
                .iter()
                .map(|s| SourceStdRecord {
                    name: s.name.clone(),
                    std: s.std.clone(),
                })
                .collect(),
            std_reference: budget.std_reference.to_vec(),
            std_total: budget.std_total.to_vec(),
            exact: budget.exact.clone(),
            frames: budget.frames,
            frames_held: budget.frames_held,
        }
    }

    /// Checks the shapes and names; the message names the field.
    pub fn check(&self) -> Result<(), String> {
        if self.parameter_names != PARAMETER_NAMES {
            return Err(format!(
                "parameter_names must be the model's {N_PARAMS}: {}",
                PARAMETER_NAMES.join(", ")
            ));
        }
        let sized = |name: &str, v: &[f64]| {
            if v.len() != N_PARAMS {
                Err(format!("{name} has {} values, not {N_PARAMS}", v.len()))
            } else if v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                Err(format!(
                    "{name} holds a value that is not a finite std >= 0"
                ))
            } else {
                Ok(())
            }
        };
        sized("std_reference", &self.std_reference)?;
        sized("std_total", &self.std_total)?;
        for (i, s) in self.sources.iter().enumerate() {
            if !crate::budget::REFERENCE_SOURCES.contains(&s.name.as_str()) {
                return Err(format!(
                    "sources[{i}].name is {:?}; the sources are {}",
                    s.name,
                    crate::budget::REFERENCE_SOURCES.join(", ")
                ));
            }
            sized(&format!("sources[{i}].std"), &s.std)?;
        }
        Ok(())
    }
}

/// A value of the report as written (the subset the readers use).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct ReportRecord {
    /// `K` row-major, raw units per rad/s.
    pub k: [[Value; 3]; 3],
    /// Scale-factor errors (ppm).
    pub scale_factor_error_ppm: [Value; 3],
    /// Misalignments (arcsec), 0 on the diagonal.
    pub misalignment_arcsec: [[Value; 3]; 3],
    /// Bias as a rate (deg/h).
    pub bias_deg_h: [Value; 3],
    /// g-sensitivity (deg/h/g).
    pub g_sensitivity_deg_h_g: [[Value; 3]; 3],
    /// Clock offset (us).
    pub time_offset_us: Value,
    /// Scale-factor asymmetry (ppm), when estimated.
    #[serde(default)]
    pub scale_factor_asymmetry_ppm: Option<[Value; 3]>,
    /// Scale-factor nonlinearity, when estimated.
    #[serde(default)]
    pub scale_factor_nonlinearity: Option<super::report::ScaleFactorNonlinearity>,
    /// g-squared sensitivity (deg/h/g^2), when estimated.
    #[serde(default)]
    pub g_squared_deg_h_g2: Option<[[Value; gyrocal_core::gyro::G2_PRODUCTS]; 3]>,
    /// What the budget covered, when it was made.
    #[serde(default)]
    pub budget: Option<BudgetSummary>,
}

/// The Allan deviation as written (its curve).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct AllanRecord {
    /// Averaging times (s).
    pub taus_s: Vec<f64>,
    /// ADEV per axis (rad/s).
    pub adev_rad_s: Vec<[f64; 3]>,
}

/// A gyro report read back.
#[derive(Debug, Clone, PartialEq)]
pub struct GyroFile {
    /// The fit, in the model's units, with its covariance.
    pub fit: GyroFit,
    /// The budget's standard deviations of the model's parameters, when it was made.
    pub budget: Option<BudgetStd>,
    /// The report in a gyro engineer's units.
    pub report: ReportRecord,
    /// The residuals' Allan deviation, when the record was long enough for one.
    pub allan: Option<AllanRecord>,
}

/// Why a gyro report cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum GyroFileError {
    /// The file could not be read.
    #[error("reading {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a gyro report.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

#[derive(serde::Deserialize)]
struct Raw {
    report: Option<ReportRecord>,
    fit: Option<GyroFit>,
    #[serde(default)]
    budget_std: Option<BudgetStd>,
    #[serde(default)]
    allan: Option<AllanRecord>,
}

/// Reads `path`, a gyro report (`gyro.json`). Errors name the file and what is missing or
/// wrong in it.
pub fn read_gyro_file(path: &Path) -> Result<GyroFile, GyroFileError> {
    let bytes = std::fs::read(path).map_err(|source| GyroFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_gyro_file(&bytes).map_err(|message| GyroFileError::Invalid {
        path: path.to_owned(),
        message,
    })
}

/// The report alone of `path` (a gyro.json of any gyrocal version: the viewer shows its
/// values and budget).
pub fn read_gyro_report(path: &Path) -> Result<ReportRecord, GyroFileError> {
    let invalid = |message: String| GyroFileError::Invalid {
        path: path.to_owned(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|source| GyroFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    #[derive(serde::Deserialize)]
    struct Only {
        report: Option<ReportRecord>,
    }
    let only: Only =
        serde_json::from_slice(&bytes).map_err(|e| invalid(format!("{NOT_A_REPORT}: {e}")))?;
    only.report
        .ok_or_else(|| invalid(format!("{NOT_A_REPORT}: it has no `report`")))
}

const NOT_A_REPORT: &str =
    "not a gyro report (gyro.json from `gyrocal run` or `gyrocal calibrate-gyro -o`)";

/// Parameters of the model before the rate model's further terms (asymmetry, nonlinearity,
/// g-squared) were added after them.
const PARAMS_BEFORE_RATE_TERMS: usize = 28;

/// Brings a report written with the 28 parameters of earlier versions to today's: the
/// covariance (flat, column-major) and the budget's standard deviations padded with the
/// further terms, not estimated.
fn upgrade(v: &mut serde_json::Value) {
    let old = PARAMS_BEFORE_RATE_TERMS;
    if let Some(c) = v.pointer_mut("/fit/covariance")
        && let Some(flat) = c.as_array()
        && flat.len() == old * old
    {
        let mut padded = vec![serde_json::Value::from(0.0); N_PARAMS * N_PARAMS];
        for j in 0..old {
            for i in 0..old {
                padded[j * N_PARAMS + i] = flat[j * old + i].clone();
            }
        }
        *c = serde_json::Value::Array(padded);
    }
    let Some(b) = v.get_mut("budget_std") else {
        return;
    };
    if b.pointer("/parameter_names")
        .and_then(|n| n.as_array())
        .is_none_or(|n| n.len() != old)
    {
        return;
    }
    b["parameter_names"] = serde_json::json!(PARAMETER_NAMES.as_slice());
    let pad = |x: &mut serde_json::Value| {
        if let Some(a) = x.as_array_mut()
            && a.len() == old
        {
            a.resize(N_PARAMS, serde_json::Value::from(0.0));
        }
    };
    pad(&mut b["std_reference"]);
    pad(&mut b["std_total"]);
    if let Some(sources) = b.get_mut("sources").and_then(|s| s.as_array_mut()) {
        for s in sources {
            pad(&mut s["std"]);
        }
    }
}

/// [`read_gyro_file`] of bytes already read; the error says what is wrong.
pub fn parse_gyro_file(bytes: &[u8]) -> Result<GyroFile, String> {
    let not_a_report = |e: serde_json::Error| {
        format!(
            "not a gyro report (gyro.json from `gyrocal run` or `gyrocal calibrate-gyro -o`): {e}"
        )
    };
    let mut value: serde_json::Value = serde_json::from_slice(bytes).map_err(not_a_report)?;
    upgrade(&mut value);
    let raw: Raw = serde_json::from_value(value).map_err(not_a_report)?;
    let Some(report) = raw.report else {
        return Err(
            "not a gyro report (gyro.json from `gyrocal run` or `gyrocal calibrate-gyro -o`): \
             it has no `report`"
                .into(),
        );
    };
    let Some(fit) = raw.fit else {
        return Err(
            "it has no `fit` (written by an older gyrocal, which kept only the \
                    report): run the calibration again to read it back"
                .into(),
        );
    };
    if fit.model.to_vector().iter().any(|v| !v.is_finite()) {
        return Err("fit.model holds a value that is not finite".into());
    }
    if let Some(b) = &raw.budget_std {
        b.check().map_err(|e| format!("budget_std: {e}"))?;
    }
    Ok(GyroFile {
        fit,
        budget: raw.budget_std,
        report,
        allan: raw.allan,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A report of an earlier version (28 parameters, with its budget) reads back, the
    /// further terms not estimated.
    #[test]
    fn a_report_written_before_the_rate_terms_reads_back() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/data/gyro-reports/before-rate-terms.json");
        let file = read_gyro_file(&path).unwrap();
        let fit = &file.fit;
        assert!(!fit.terms.asymmetry && !fit.terms.nonlinearity && !fit.terms.g_squared);
        assert_eq!(fit.terms.count(), 22);
        assert_eq!(fit.covariance.nrows(), N_PARAMS);
        for p in 0..N_PARAMS {
            assert_eq!(fit.covariance[(p, p)] > 0.0, fit.terms.free(p), "{p}");
        }
        let b = file.budget.unwrap();
        b.check().unwrap();
        assert_eq!(b.std_total[PARAMS_BEFORE_RATE_TERMS], 0.0);
        assert!(b.std_total[0] > 0.0);
        assert!(file.report.scale_factor_asymmetry_ppm.is_none());
    }
}
