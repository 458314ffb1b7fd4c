//! pandas DataFrames of the results (`to_dataframe`): columns named with their units. pandas is
//! not a dependency: it is imported when a table is asked for.

use crate::convert::{float_array, shape_text, value_error};
use pyo3::exceptions::PyImportError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// `pandas`, or an ImportError saying what needs it and how to get it.
fn pandas<'py>(py: Python<'py>, caller: &str) -> PyResult<Bound<'py, PyModule>> {
    py.import("pandas").map_err(|e| {
        PyImportError::new_err(format!(
            "{caller} needs pandas, which gyrocal does not depend on: install it \
             (pip install pandas) ({e})"
        ))
    })
}

/// Ordered columns of a table being built.
pub(crate) struct Columns<'py> {
    py: Python<'py>,
    dict: Bound<'py, PyDict>,
}

impl<'py> Columns<'py> {
    pub(crate) fn new(py: Python<'py>) -> Self {
        Columns {
            py,
            dict: PyDict::new(py),
        }
    }

    /// Adds a column (any sequence or array pandas accepts).
    pub(crate) fn add(&mut self, name: &str, values: impl IntoPyObject<'py>) -> PyResult<()> {
        self.dict.set_item(name, values)
    }

    /// Adds a float64 column.
    pub(crate) fn floats(&mut self, name: &str, values: &[f64]) -> PyResult<()> {
        self.add(name, crate::convert::vector_to_array(self.py, values))
    }

    /// The DataFrame, with `index` (a column name) as its index when given.
    pub(crate) fn frame(self, caller: &str, index: Option<&str>) -> PyResult<Bound<'py, PyAny>> {
        let pd = pandas(self.py, caller)?;
        let df = pd.getattr("DataFrame")?.call1((self.dict,))?;
        match index {
            Some(name) => df.call_method1("set_index", (name,)),
            None => Ok(df),
        }
    }
}

/// Columns `k` of rows of `width` floats (row-major `data`).
pub(crate) fn column(data: &[f64], width: usize, k: usize) -> Vec<f64> {
    data.chunks_exact(width).map(|r| r[k]).collect()
}

/// The square roots of the diagonals of `(n, 3, 3)` matrices (row-major), one column per axis.
pub(crate) fn diagonal_std(data: &[f64]) -> [Vec<f64>; 3] {
    core::array::from_fn(|k| data.chunks_exact(9).map(|m| m[4 * k].sqrt()).collect())
}

/// An entry of a dict of arrays (read_recording's) as float64 of the given trailing shape,
/// naming the key in errors.
pub(crate) fn entry(
    d: &Bound<'_, PyDict>,
    key: &str,
    tail: &[usize],
) -> PyResult<(usize, Vec<f64>)> {
    let v = d
        .get_item(key)?
        .ok_or_else(|| value_error(format!("the recording arrays have no key '{key}'")))?;
    let (shape, data) = float_array(&v, key)?;
    if shape.len() != tail.len() + 1 || shape[1..] != *tail {
        let mut want = vec!["N".to_owned()];
        want.extend(tail.iter().map(ToString::to_string));
        return Err(value_error(format!(
            "the recording arrays' {key} must have shape ({}); got shape {}",
            want.join(", "),
            shape_text(&shape)
        )));
    }
    Ok((shape[0], data))
}
