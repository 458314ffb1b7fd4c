//! A specification: limits per coefficient (a unit's data sheet), and the decision rule that
//! judges each calibrated value against them with its expanded uncertainty.
//!
//! The rule is ILAC-G8:2019's guarded acceptance with a guard band `w = U`, the expanded
//! uncertainty (`k = 2`, about 95 % coverage for a normal distribution): a value passes when
//! it lies inside the limits by at least `U`, fails when it lies outside them by more than `U`,
//! and is indeterminate in between (the certificate says whether it lies inside or outside).
//! The probability of a false pass is then below about 2.5 %.
//!
//! ```toml
//! name = "XG-100 data sheet, revision C"
//! [limits]
//! scale_factor_error_ppm = { max_abs = 500.0 }   # every axis
//! "bias_deg_h.z" = { min = -5.0, max = 5.0 }     # one coefficient
//! ```

use crate::file::{FileError, parse_toml, read_text};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// A specification file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// What it is (shown on the certificate).
    #[serde(default)]
    pub name: Option<String>,
    /// Limits by coefficient name (`bias_deg_h.z`) or group (`bias_deg_h`, every axis).
    #[serde(default)]
    pub limits: BTreeMap<String, Limit>,
}

/// One limit: `|value| <= max_abs`, or `min <= value <= max` (either bound alone allowed).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limit {
    /// Largest magnitude.
    pub max_abs: Option<f64>,
    /// Lower limit.
    pub min: Option<f64>,
    /// Upper limit.
    pub max: Option<f64>,
}

impl Limit {
    /// The tolerance interval `(lo, hi)` (infinite where unbounded).
    pub fn interval(&self) -> (f64, f64) {
        match self.max_abs {
            Some(m) => (-m, m),
            None => (
                self.min.unwrap_or(f64::NEG_INFINITY),
                self.max.unwrap_or(f64::INFINITY),
            ),
        }
    }

    /// The limit as a reader writes it.
    pub fn describe(&self) -> String {
        match (self.max_abs, self.min, self.max) {
            (Some(m), _, _) => format!("|x| <= {m}"),
            (None, Some(a), Some(b)) => format!("{a} <= x <= {b}"),
            (None, Some(a), None) => format!("x >= {a}"),
            (None, None, Some(b)) => format!("x <= {b}"),
            (None, None, None) => "none".into(),
        }
    }

    fn check(&self) -> Result<(), String> {
        let finite = |v: Option<f64>| v.is_none_or(f64::is_finite);
        if !(finite(self.max_abs) && finite(self.min) && finite(self.max)) {
            return Err("limits must be finite numbers".into());
        }
        match (self.max_abs, self.min, self.max) {
            (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
                Err("give either max_abs or min/max, not both".into())
            }
            (Some(m), None, None) if m <= 0.0 => Err(format!("max_abs is {m}: it must be > 0")),
            (None, Some(a), Some(b)) if a >= b => Err(format!("min {a} is not below max {b}")),
            (None, None, None) => Err("no limit: give max_abs, min or max".into()),
            _ => Ok(()),
        }
    }
}

/// The verdict on one coefficient, or on the unit.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Inside the limits by at least the expanded uncertainty.
    Pass,
    /// Within the expanded uncertainty of a limit: neither pass nor fail can be stated.
    Indeterminate,
    /// Outside the limits by more than the expanded uncertainty.
    Fail,
}

impl Verdict {
    /// `PASS`, `INDETERMINATE`, `FAIL`.
    pub fn word(self) -> &'static str {
        match self {
            Verdict::Pass => "PASS",
            Verdict::Indeterminate => "INDETERMINATE",
            Verdict::Fail => "FAIL",
        }
    }
}

/// Judges `value` with expanded uncertainty `u` against the tolerance interval `[lo, hi]`
/// (guarded acceptance, guard band `u`; see the module documentation).
pub fn decide(value: f64, u: f64, (lo, hi): (f64, f64)) -> Verdict {
    if value >= lo + u && value <= hi - u {
        Verdict::Pass
    } else if value < lo - u || value > hi + u {
        Verdict::Fail
    } else {
        Verdict::Indeterminate
    }
}

/// The unit's verdict: fail if any coefficient fails, else indeterminate if any is, else pass
/// (`None` without a judged coefficient).
pub fn overall(verdicts: impl IntoIterator<Item = Verdict>) -> Option<Verdict> {
    verdicts.into_iter().max()
}

/// Why a specification cannot be used.
pub type SpecError = FileError;

impl Spec {
    /// Reads and checks a specification against the coefficient names a calibration may have
    /// ([`crate::coefficient_names`]).
    pub fn read(path: &Path, names: &[String]) -> Result<Self, SpecError> {
        Self::parse(&read_text(path)?, path, names)
    }

    /// Parses and checks specification TOML (`path` for messages).
    pub fn parse(text: &str, path: &Path, names: &[String]) -> Result<Self, SpecError> {
        let spec: Spec = parse_toml(text, path)?;
        for (key, limit) in &spec.limits {
            let known = names
                .iter()
                .any(|n| n == key || n.split('.').next() == Some(key.as_str()));
            if !known {
                let mut groups: Vec<&str> =
                    names.iter().filter_map(|n| n.split('.').next()).collect();
                groups.dedup();
                return Err(SpecError::Invalid {
                    path: path.to_owned(),
                    field: format!("limits.\"{key}\""),
                    problem: format!(
                        "no such coefficient in this calibration; the coefficients are {} \
                         (a group, such as `{}`, sets every axis)",
                        names.join(", "),
                        groups.first().copied().unwrap_or("bias_deg_h")
                    ),
                });
            }
            limit.check().map_err(|problem| SpecError::Invalid {
                path: path.to_owned(),
                field: format!("limits.\"{key}\""),
                problem,
            })?;
        }
        Ok(spec)
    }

    /// The limit of coefficient `name` (its own, else its group's).
    pub fn limit(&self, name: &str) -> Option<&Limit> {
        self.limits
            .get(name)
            .or_else(|| self.limits.get(name.split('.').next()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        [
            "scale_factor_error_ppm.x",
            "scale_factor_error_ppm.y",
            "bias_deg_h.z",
        ]
        .map(String::from)
        .to_vec()
    }

    #[test]
    fn guarded_acceptance_passes_fails_and_cannot_tell() {
        let lim = (-10.0, 10.0);
        assert_eq!(decide(5.0, 2.0, lim), Verdict::Pass);
        assert_eq!(decide(8.0, 2.0, lim), Verdict::Pass);
        assert_eq!(decide(9.0, 2.0, lim), Verdict::Indeterminate);
        assert_eq!(decide(11.0, 2.0, lim), Verdict::Indeterminate);
        assert_eq!(decide(12.5, 2.0, lim), Verdict::Fail);
        assert_eq!(decide(-12.5, 2.0, lim), Verdict::Fail);
        // An uncertainty wider than the tolerance can never pass.
        assert_eq!(decide(0.0, 11.0, lim), Verdict::Indeterminate);
        assert_eq!(
            overall([Verdict::Pass, Verdict::Indeterminate]),
            Some(Verdict::Indeterminate)
        );
        assert_eq!(overall([Verdict::Fail, Verdict::Pass]), Some(Verdict::Fail));
        assert_eq!(overall([]), None);
    }

    #[test]
    fn groups_and_single_coefficients_take_their_limits() {
        let s = Spec::parse(
            "name = \"sheet\"\n[limits]\nscale_factor_error_ppm = { max_abs = 500 }\n\
             \"scale_factor_error_ppm.y\" = { min = -1, max = 2 }\n",
            Path::new("s.toml"),
            &names(),
        )
        .unwrap();
        assert_eq!(
            s.limit("scale_factor_error_ppm.x").unwrap().interval(),
            (-500.0, 500.0)
        );
        assert_eq!(
            s.limit("scale_factor_error_ppm.y").unwrap().interval(),
            (-1.0, 2.0)
        );
        assert!(s.limit("bias_deg_h.z").is_none());
    }

    #[test]
    fn malformed_specifications_name_the_field() {
        let bad = |text: &str| {
            Spec::parse(text, Path::new("spec.toml"), &names())
                .unwrap_err()
                .to_string()
        };
        let e = bad("[limits]\n\"bias_deg_h.q\" = { max_abs = 1 }\n");
        assert!(
            e.contains("spec.toml") && e.contains("limits.\"bias_deg_h.q\""),
            "{e}"
        );
        assert!(e.contains("bias_deg_h.z"), "{e}");
        let e = bad("[limits]\n\"bias_deg_h.z\" = { max_abs = -1 }\n");
        assert!(
            e.contains("limits.\"bias_deg_h.z\"") && e.contains("> 0"),
            "{e}"
        );
        let e = bad("[limits]\n\"bias_deg_h.z\" = { min = 3, max = 1 }\n");
        assert!(e.contains("not below"), "{e}");
        let e = bad("[limits]\n\"bias_deg_h.z\" = { max_abs = 1, max = 2 }\n");
        assert!(e.contains("not both"), "{e}");
        let e = bad("[limits]\n\"bias_deg_h.z\" = { maximum = 2 }\n");
        assert!(e.contains("maximum"), "{e}");
        let e = bad("[limits]\n\"bias_deg_h.z\" = {}\n");
        assert!(e.contains("no limit"), "{e}");
        let e = bad("limits = 3\n");
        assert!(e.contains("spec.toml") && e.contains("limits"), "{e}");
    }
}
