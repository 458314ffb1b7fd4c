//! The unit under calibration, as the certificate names it: from a small TOML file and/or the
//! command line's flags (which win).
//!
//! ```toml
//! model = "XG-100"
//! serial = "SN 0042"
//! operator = "A. Lab"
//! date = "2026-12-24"
//! temperature_c = 23.1
//! customer = "Example Aero"
//! notes = "mounted on fixture F2"
//! ```

use crate::file::{FileError, parse_toml, read_text};
use serde::Deserialize;
use std::path::Path;

/// The unit and the calibration's circumstances.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Unit {
    /// Model.
    pub model: Option<String>,
    /// Serial number.
    pub serial: Option<String>,
    /// Who calibrated it.
    pub operator: Option<String>,
    /// When (as written, e.g. an ISO 8601 date).
    pub date: Option<String>,
    /// Ambient or unit temperature (degrees Celsius).
    pub temperature_c: Option<f64>,
    /// For whom.
    pub customer: Option<String>,
    /// Anything else.
    pub notes: Option<String>,
}

/// Why the unit file cannot be read.
pub type UnitError = FileError;

impl Unit {
    /// Reads a unit file.
    pub fn read(path: &Path) -> Result<Self, UnitError> {
        let unit: Unit = parse_toml(&read_text(path)?, path)?;
        if let Some(t) = unit.temperature_c
            && !t.is_finite()
        {
            return Err(UnitError::Invalid {
                path: path.to_owned(),
                field: "temperature_c".into(),
                problem: format!("{t} is not a temperature"),
            });
        }
        Ok(unit)
    }

    /// `self` with every field `over` gives replaced.
    pub fn overridden_by(self, over: Unit) -> Unit {
        Unit {
            model: over.model.or(self.model),
            serial: over.serial.or(self.serial),
            operator: over.operator.or(self.operator),
            date: over.date.or(self.date),
            temperature_c: over.temperature_c.or(self.temperature_c),
            customer: over.customer.or(self.customer),
            notes: over.notes.or(self.notes),
        }
    }
}
