//! `gyrocal.Attitude`: a series of attitudes (Euler angles of eq. (2) with their covariance and
//! times) that serialises (to_dict, from_dict, pickle) and converts to scipy.

use crate::attitude::euler_to_scipy_quat;
use crate::convert::{float_array, nd_array, shape_text, to_py_dict, value_error};
use gyrocal_core::attitude::{euler_to_matrix, euler_to_quaternion};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};

/// A series of N attitudes of the model: [yaw, pitch, roll] in radians (the paper's eq. (2);
/// see euler_to_matrix), optionally with their covariance and times.
///
/// Attitude(euler, cov=None, t=None)
///
/// - euler: (N, 3) array-like [yaw, pitch, roll] (rad), or one (3,) attitude; finite.
/// - cov: None or (N, 3, 3) covariance of each row (rad^2; NaN allowed, as attitude returns
///   at gimbal lock; infinity is refused).
/// - t: None or (N,) times (s; finite).
///
/// Build it from attitude's result, Attitude(*gyrocal.attitude(spots, ...)), or from
/// read_recording's, Attitude.from_recording(rec). matrix gives the world-to-body matrices B,
/// quaternion their [w, x, y, z]; to_scipy() the scipy Rotation of the body-to-world
/// orientation, scipy_quat() its [x, y, z, w] quaternion. Attitudes are immutable, compare
/// equal when every number is equal (NaN equal to NaN), and pickle losslessly. Raises
/// ValueError for wrong shapes or non-finite angles or times, naming the argument, and for
/// angles that look like degrees (a pitch beyond pi/2 in every row, or beyond pi).
#[pyclass(module = "gyrocal", name = "Attitude", frozen)]
#[derive(Debug, Clone)]
pub struct PyAttitude {
    euler: Vec<[f64; 3]>,
    cov: Option<Vec<f64>>,
    t: Option<Vec<f64>>,
}

/// `Attitude.to_dict()`.
#[derive(serde::Serialize)]
struct AttitudeDict<'a> {
    euler: &'a [[f64; 3]],
    cov: Option<Vec<[[f64; 3]; 3]>>,
    t: Option<&'a [f64]>,
}

/// Bitwise equality of floats, so that NaN (gimbal lock) equals NaN and pickling round-trips
/// compare equal.
fn same(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

impl PartialEq for PyAttitude {
    fn eq(&self, other: &Self) -> bool {
        let flat = |e: &[[f64; 3]]| -> Vec<f64> { e.iter().flatten().copied().collect() };
        same(&flat(&self.euler), &flat(&other.euler))
            && match (&self.cov, &other.cov) {
                (Some(a), Some(b)) => same(a, b),
                (None, None) => true,
                _ => false,
            }
            && match (&self.t, &other.t) {
                (Some(a), Some(b)) => same(a, b),
                (None, None) => true,
                _ => false,
            }
    }
}

impl PyAttitude {
    fn new_checked(
        euler: &Bound<'_, PyAny>,
        cov: Option<&Bound<'_, PyAny>>,
        t: Option<&Bound<'_, PyAny>>,
        what: &str,
        cov_key: &str,
    ) -> PyResult<Self> {
        let name = |k: &str| {
            if what.is_empty() {
                k.to_owned()
            } else {
                format!("{what}['{k}']")
            }
        };
        let (shape, data) = float_array(euler, &name("euler"))?;
        let n = match shape.as_slice() {
            [n, 3] => *n,
            [3] => 1,
            _ => {
                return Err(value_error(format!(
                    "{} must have shape (N, 3) [yaw, pitch, roll] or (3,); got shape {}",
                    name("euler"),
                    shape_text(&shape)
                )));
            }
        };
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(value_error(format!(
                "{}[{}] is not finite (NaN or infinity); give angles in radians",
                name("euler"),
                i / 3
            )));
        }
        let euler: Vec<[f64; 3]> = data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let cov = match cov.filter(|c| !c.is_none()) {
            None => None,
            Some(c) => {
                let (cs, cd) = float_array(c, &name(cov_key))?;
                let ok = cs.as_slice() == [n, 3, 3] || (shape.len() == 1 && cs == [3, 3]);
                if !ok {
                    return Err(value_error(format!(
                        "{} must have shape ({n}, 3, 3) like euler; got shape {}",
                        name(cov_key),
                        shape_text(&cs)
                    )));
                }
                // NaN marks a covariance that is not defined (gimbal lock); infinity is no
                // covariance at all.
                if let Some(i) = cd.iter().position(|v| v.is_infinite()) {
                    return Err(value_error(format!(
                        "{}[{}] has an infinite entry; NaN marks an undefined covariance",
                        name(cov_key),
                        i / 9
                    )));
                }
                Some(cd)
            }
        };
        let t = match t.filter(|t| !t.is_none()) {
            None => None,
            Some(t) => {
                let (ts, td) = float_array(t, &name("t"))?;
                let ok = ts.as_slice() == [n] || (shape.len() == 1 && ts.is_empty());
                if !ok {
                    return Err(value_error(format!(
                        "{} must have shape ({n},) like euler; got shape {}",
                        name("t"),
                        shape_text(&ts)
                    )));
                }
                if let Some(i) = td.iter().position(|v| !v.is_finite()) {
                    return Err(value_error(format!(
                        "{}[{i}] is not finite (NaN or infinity)",
                        name("t")
                    )));
                }
                Some(td)
            }
        };
        // Last, so that a malformed cov or t is named first.
        crate::gyro::check_euler_unit(&euler, &name("euler"))?;
        Ok(PyAttitude { euler, cov, t })
    }

    fn angles<'py>(&self, py: Python<'py>) -> [Bound<'py, PyAny>; 3] {
        let col = |k: usize| -> Bound<'py, PyAny> {
            let v: Vec<f64> = self.euler.iter().map(|e| e[k]).collect();
            crate::convert::vector_to_array(py, &v)
        };
        [col(0), col(1), col(2)]
    }
}

#[pymethods]
impl PyAttitude {
    // Documented on the class.
    #[new]
    #[pyo3(signature = (euler, cov = None, t = None))]
    fn new(
        euler: &Bound<'_, PyAny>,
        cov: Option<&Bound<'_, PyAny>>,
        t: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        Self::new_checked(euler, cov, t, "", "cov")
    }

    /// The attitudes of a read_recording result: Attitude(rec["euler"], rec["euler_cov"],
    /// rec["t"]).
    #[classmethod]
    fn from_recording(_cls: &Bound<'_, PyType>, rec: &Bound<'_, PyAny>) -> PyResult<Self> {
        let d = rec
            .cast::<PyDict>()
            .map_err(|_| value_error("Attitude.from_recording needs read_recording's dict"))?;
        let get = |k: &str| {
            d.get_item(k)?
                .ok_or_else(|| value_error(format!("read_recording dict has no key '{k}'")))
        };
        Self::new_checked(
            &get("euler")?,
            Some(&get("euler_cov")?),
            Some(&get("t")?),
            "rec",
            "euler_cov",
        )
    }

    /// [yaw, pitch, roll] (rad), a new (N, 3) float64 array.
    #[getter]
    fn euler<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat: Vec<f64> = self.euler.iter().flatten().copied().collect();
        nd_array(py, &[self.euler.len(), 3], flat)
    }

    /// Covariance of each row of euler (rad^2), a new (N, 3, 3) float64 array, or None.
    #[getter]
    fn cov<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.cov
            .as_ref()
            .map(|c| nd_array(py, &[self.euler.len(), 3, 3], c.clone()))
            .transpose()
    }

    /// Times (s), a new (N,) float64 array, or None.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.t
            .as_ref()
            .map(|t| crate::convert::vector_to_array(py, t))
    }

    /// The world-to-body matrices B of eq. (2) (D v = B W v), a new (N, 3, 3) float64 array.
    #[getter]
    fn matrix<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mut out = Vec::with_capacity(9 * self.euler.len());
        for e in &self.euler {
            let b = euler_to_matrix(e[0], e[1], e[2]);
            for r in 0..3 {
                for c in 0..3 {
                    out.push(b[(r, c)]);
                }
            }
        }
        nd_array(py, &[self.euler.len(), 3, 3], out)
    }

    /// The quaternions [w, x, y, z] (Hamilton, scalar first, w >= 0) of B, as
    /// euler_to_quaternion gives them, a new (N, 4) float64 array.
    #[getter]
    fn quaternion<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let out: Vec<f64> = self
            .euler
            .iter()
            .flat_map(|e| euler_to_quaternion(e[0], e[1], e[2]))
            .collect();
        nd_array(py, &[self.euler.len(), 4], out)
    }

    /// The body-to-world quaternions in scipy's order [x, y, z, w] (scalar last), a new (N, 4)
    /// float64 array (see euler_to_scipy_quat); needs no scipy.
    fn scipy_quat<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let [y, p, r] = self.angles(py);
        euler_to_scipy_quat(py, &y, &p, &r)
    }

    /// A scipy.spatial.transform.Rotation of the N body-to-world orientations (as_matrix() is
    /// B^T; apply maps body coordinates to world ones). Imports scipy (not a dependency):
    /// raises ImportError without it.
    fn to_scipy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let [y, p, r] = self.angles(py);
        crate::attitude::euler_to_scipy(py, &y, &p, &r)
    }

    /// The attitudes of a scipy Rotation of body-to-world orientations (the inverse of
    /// to_scipy), with optional cov (N, 3, 3) and t (N,).
    #[classmethod]
    #[pyo3(signature = (rotation, cov = None, t = None))]
    fn from_scipy(
        _cls: &Bound<'_, PyType>,
        rotation: &Bound<'_, PyAny>,
        cov: Option<&Bound<'_, PyAny>>,
        t: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let py = rotation.py();
        let e = crate::attitude::scipy_to_euler(py, rotation)?;
        Self::new_checked(&e, cov, t, "", "cov")
    }

    /// The attitudes as a dict of built-ins (json.dumps works on it when cov has no NaN):
    /// euler (N rows of 3), cov (N 3x3 lists, or None), t (list, or None). Floats are exact:
    /// Attitude.from_dict(a.to_dict()) == a.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let cov = self.cov.as_ref().map(|c| {
            c.chunks_exact(9)
                .map(|m| core::array::from_fn(|i| core::array::from_fn(|j| m[3 * i + j])))
                .collect()
        });
        to_py_dict(
            py,
            &AttitudeDict {
                euler: &self.euler,
                cov,
                t: self.t.as_deref(),
            },
        )
    }

    /// The attitudes from a dict as returned by to_dict. Raises ValueError naming the
    /// offending key for a missing, unknown or invalid entry.
    #[classmethod]
    fn from_dict(_cls: &Bound<'_, PyType>, d: &Bound<'_, PyAny>) -> PyResult<Self> {
        let what = "attitude dict";
        let d = d
            .cast::<PyDict>()
            .map_err(|_| value_error("Attitude.from_dict needs a dict"))?;
        for (k, _) in d.iter() {
            let k: String = k.extract().map_err(|_| {
                value_error(format!(
                    "{what}: keys must be strings; got the key {}",
                    k.repr().map(|r| r.to_string()).unwrap_or_default()
                ))
            })?;
            if !["euler", "cov", "t"].contains(&k.as_str()) {
                return Err(value_error(format!("{what} has an unknown key '{k}'")));
            }
        }
        let euler = d
            .get_item("euler")?
            .ok_or_else(|| value_error(format!("{what} has no key 'euler'")))?;
        // An empty list reads as shape (0,): take it as no attitudes (what to_dict writes).
        let empty = euler.len().is_ok_and(|n| n == 0);
        if empty {
            return Ok(PyAttitude {
                euler: Vec::new(),
                cov: d
                    .get_item("cov")?
                    .filter(|c| !c.is_none())
                    .map(|_| Vec::new()),
                t: d.get_item("t")?
                    .filter(|c| !c.is_none())
                    .map(|_| Vec::new()),
            });
        }
        Self::new_checked(
            &euler,
            d.get_item("cov")?.as_ref(),
            d.get_item("t")?.as_ref(),
            what,
            "cov",
        )
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let from_dict = slf.get_type().getattr("from_dict")?;
        Ok((from_dict, (slf.get().to_dict(slf.py())?,)))
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other.cast::<PyAttitude>().is_ok_and(|o| *self == *o.get())
    }

    fn __len__(&self) -> usize {
        self.euler.len()
    }

    /// att[i] is attitude i's [yaw, pitch, roll] (rad), a new (3,) float64 array; att[a:b],
    /// att[mask] and att[indices] are an Attitude of those attitudes, with their covariance
    /// and times. Indices follow NumPy's rules (negative ones count from the end; IndexError
    /// out of range).
    fn __getitem__<'py>(&self, py: Python<'py>, key: &Bound<'py, PyAny>) -> PyResult<Py<PyAny>> {
        // NumPy resolves the key (slices, negative indices, masks, index arrays) against
        // arange(n); what is left is a list of indices.
        let np = py.import("numpy")?;
        let picked = np
            .call_method1("arange", (self.euler.len(),))?
            .get_item(key)?;
        let ndim: usize = picked.getattr("ndim")?.extract()?;
        if ndim == 0 {
            let i: usize = picked.extract()?;
            return Ok(crate::convert::vector_to_array(py, &self.euler[i]).unbind());
        }
        if ndim != 1 {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "an Attitude is indexed along one axis; the index gives {ndim} dimensions"
            )));
        }
        let idx: Vec<usize> = picked.extract()?;
        let sub = PyAttitude {
            euler: idx.iter().map(|&i| self.euler[i]).collect(),
            cov: self.cov.as_ref().map(|c| {
                idx.iter()
                    .flat_map(|&i| c[9 * i..9 * i + 9].to_vec())
                    .collect()
            }),
            t: self.t.as_ref().map(|t| idx.iter().map(|&i| t[i]).collect()),
        };
        Ok(Bound::new(py, sub)?.into_any().unbind())
    }

    /// Iterates over the attitudes' [yaw, pitch, roll] rows (rad, new (3,) float64 arrays):
    /// for yaw, pitch, roll in att.
    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.euler(py)?.try_iter().map(Bound::into_any)
    }

    /// The attitudes as a pandas DataFrame (pandas is imported here; it is not a dependency:
    /// ImportError without it): t_s (when t is set), yaw_rad, pitch_rad, roll_rad and, when
    /// cov is set, their standard deviations yaw_std_rad, pitch_std_rad, roll_std_rad.
    fn to_dataframe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mut c = crate::tables::Columns::new(py);
        if let Some(t) = &self.t {
            c.floats("t_s", t)?;
        }
        for (k, name) in ["yaw_rad", "pitch_rad", "roll_rad"].into_iter().enumerate() {
            let col: Vec<f64> = self.euler.iter().map(|e| e[k]).collect();
            c.floats(name, &col)?;
        }
        if let Some(cov) = &self.cov {
            let std = crate::tables::diagonal_std(cov);
            for (k, name) in ["yaw_std_rad", "pitch_std_rad", "roll_std_rad"]
                .into_iter()
                .enumerate()
            {
                c.floats(name, &std[k])?;
            }
        }
        c.frame("Attitude.to_dataframe", None)
    }

    fn __repr__(&self) -> String {
        let deg = 180.0 / core::f64::consts::PI;
        let first = self
            .euler
            .first()
            .map(|e| {
                format!(
                    ", first=[{:.6}, {:.6}, {:.6}] deg",
                    e[0] * deg,
                    e[1] * deg,
                    e[2] * deg
                )
            })
            .unwrap_or_default();
        format!(
            "Attitude(n={}{first}, cov={}, t={})",
            self.euler.len(),
            if self.cov.is_some() { "yes" } else { "None" },
            match &self.t {
                Some(t) if !t.is_empty() => format!("{:?}..{:?} s", t[0], t[t.len() - 1]),
                Some(_) => "[]".into(),
                None => "None".into(),
            }
        )
    }
}

impl PyAttitude {
    /// An attitude series from numbers already checked (a run's attitude result as read back):
    /// `cov` flat, 9 per row.
    pub(crate) fn from_parts(
        euler: Vec<[f64; 3]>,
        cov: Option<Vec<f64>>,
        t: Option<Vec<f64>>,
    ) -> Self {
        PyAttitude { euler, cov, t }
    }
}
