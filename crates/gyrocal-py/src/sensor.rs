//! `gyrocal.Sensor`: the data-sheet constants of a camera and its frame grabber.

use crate::convert::{Floats, from_py, int_i64, real, to_py, value_error};
use gyrocal_core::Sensor;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple, PyType};
use std::hash::{Hash, Hasher};

/// Data-sheet constants of a camera and its frame grabber, in Tsai's notation.
///
/// Sensor(ncx, nfx, dx, dy, width, height)
///
/// - ncx: number of sensor elements along a line (x direction).
/// - nfx: number of pixels along a line as sampled by the frame grabber.
/// - dx, dy: centre-to-centre distance of adjacent sensor elements along x and y (mm).
/// - width, height: image size (pixels).
///
/// The effective pixel pitch along x is dx * ncx / nfx (mm). Every constant must be finite
/// and positive (ValueError otherwise). Sensors are immutable, compare by value, hash and
/// pickle.
#[pyclass(module = "gyrocal", name = "Sensor", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PySensor {
    pub(crate) inner: Sensor,
}

impl PySensor {
    pub(crate) fn from_core(inner: Sensor) -> Self {
        PySensor { inner }
    }
}

fn pixel_count(name: &str, v: i64) -> PyResult<u32> {
    u32::try_from(v).ok().filter(|&n| n > 0).ok_or_else(|| {
        value_error(format!(
            "sensor constant `{name}` is {v}; it must be a positive integer"
        ))
    })
}

/// The sensor from the JSON-shaped dict `{ncx, nfx, dx, dy, width, height}`.
pub(crate) fn sensor_from_dict(d: &Bound<'_, PyAny>, what: &str) -> PyResult<Sensor> {
    let sensor: Sensor = from_py(d, what, Floats::Finite)?;
    sensor
        .validate()
        .map_err(|e| value_error(format!("invalid {what}: {e}")))?;
    Ok(sensor)
}

/// The sensor as a dict of built-ins, the same shape as the camera JSON's `sensor` object.
pub(crate) fn sensor_to_dict<'py>(py: Python<'py>, s: &Sensor) -> PyResult<Bound<'py, PyAny>> {
    to_py(py, s)
}

#[pymethods]
impl PySensor {
    // Creates a sensor (documented on the class).
    #[new]
    #[pyo3(signature = (ncx, nfx, dx, dy, width, height))]
    fn new(
        #[pyo3(from_py_with = real)] ncx: f64,
        #[pyo3(from_py_with = real)] nfx: f64,
        #[pyo3(from_py_with = real)] dx: f64,
        #[pyo3(from_py_with = real)] dy: f64,
        #[pyo3(from_py_with = int_i64)] width: i64,
        #[pyo3(from_py_with = int_i64)] height: i64,
    ) -> PyResult<Self> {
        let inner = Sensor {
            ncx,
            nfx,
            dx,
            dy,
            width: pixel_count("width", width)?,
            height: pixel_count("height", height)?,
        };
        inner.validate().map_err(|e| value_error(e.to_string()))?;
        Ok(PySensor { inner })
    }

    /// Number of sensor elements along a line (x direction).
    #[getter]
    fn ncx(&self) -> f64 {
        self.inner.ncx
    }

    /// Number of pixels along a line as sampled by the frame grabber.
    #[getter]
    fn nfx(&self) -> f64 {
        self.inner.nfx
    }

    /// Centre-to-centre distance of adjacent sensor elements along x (mm).
    #[getter]
    fn dx(&self) -> f64 {
        self.inner.dx
    }

    /// Centre-to-centre distance of adjacent sensor elements along y (mm).
    #[getter]
    fn dy(&self) -> f64 {
        self.inner.dy
    }

    /// Image width (pixels).
    #[getter]
    fn width(&self) -> u32 {
        self.inner.width
    }

    /// Image height (pixels).
    #[getter]
    fn height(&self) -> u32 {
        self.inner.height
    }

    /// Effective pixel pitch along x, dx * ncx / nfx (mm).
    #[getter]
    fn dpx(&self) -> f64 {
        self.inner.dpx()
    }

    /// Pixel pitch along y, dy (mm).
    #[getter]
    fn dpy(&self) -> f64 {
        self.inner.dpy()
    }

    /// The geometric image centre ((width - 1) / 2, (height - 1) / 2) in pixels (origin at
    /// the top-left pixel's centre): the default starting value of the calibrated centre.
    fn nominal_centre(&self) -> (f64, f64) {
        self.inner.nominal_centre()
    }

    /// The sensor as a dict {ncx, nfx, dx, dy, width, height} (the `sensor` object of the
    /// camera JSON).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        sensor_to_dict(py, &self.inner)
    }

    /// The sensor from a dict as returned by `to_dict` (exactly those six keys).
    #[classmethod]
    fn from_dict(_cls: &Bound<'_, PyType>, d: &Bound<'_, PyAny>) -> PyResult<Self> {
        if d.cast::<PyDict>().is_err() {
            return Err(value_error("Sensor.from_dict needs a dict"));
        }
        Ok(PySensor {
            inner: sensor_from_dict(d, "sensor dict")?,
        })
    }

    fn __repr__(&self) -> String {
        let s = &self.inner;
        format!(
            "Sensor(ncx={:?}, nfx={:?}, dx={:?}, dy={:?}, width={}, height={})",
            s.ncx, s.nfx, s.dx, s.dy, s.width, s.height
        )
    }

    fn __hash__(&self) -> u64 {
        let s = &self.inner;
        let mut h = std::collections::hash_map::DefaultHasher::new();
        for v in [s.ncx, s.nfx, s.dx, s.dy] {
            // +0.0 and -0.0 compare equal, so they must hash equal.
            (if v == 0.0 { 0.0f64 } else { v }).to_bits().hash(&mut h);
        }
        (s.width, s.height).hash(&mut h);
        h.finish()
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyType>, Bound<'py, PyTuple>)> {
        let s = slf.get().inner;
        let args = PyTuple::new(
            slf.py(),
            [
                s.ncx.into_pyobject(slf.py())?.into_any(),
                s.nfx.into_pyobject(slf.py())?.into_any(),
                s.dx.into_pyobject(slf.py())?.into_any(),
                s.dy.into_pyobject(slf.py())?.into_any(),
                s.width.into_pyobject(slf.py())?.into_any(),
                s.height.into_pyobject(slf.py())?.into_any(),
            ],
        )?;
        Ok((slf.get_type(), args))
    }
}
