//! Python bindings of gyrocal (the extension module `gyrocal._gyrocal`, re-exported by the
//! pure-Python package `gyrocal`). NumPy in, NumPy out; every computation is in
//! `gyrocal-core` and every file is read or written by `gyrocal-io`; this crate only converts
//! and validates arguments, and releases the GIL around long calls.

use pyo3::prelude::*;

mod attitude;
mod attitude_series;
mod calibrate;
mod camera;
mod convert;
mod gyro;
mod longcall;
mod recording;
mod run;
mod sensor;
mod simulate;
mod tables;
mod triangulate;

pub use attitude_series::PyAttitude;
pub use camera::PyCamera;
pub use gyro::PyGyroCalibration;
pub use sensor::PySensor;

/// Willson's world-to-camera rotation R = Rz(rz) Ry(ry) Rx(rx) from his Euler angles
/// (radians), a new (3, 3) float64 array. Inverse of Camera.euler_angles(). Raises
/// ValueError for an angle that is not finite.
#[pyfunction]
fn rotation_from_euler<'py>(
    py: Python<'py>,
    #[pyo3(from_py_with = convert::real)] rx: f64,
    #[pyo3(from_py_with = convert::real)] ry: f64,
    #[pyo3(from_py_with = convert::real)] rz: f64,
) -> PyResult<Bound<'py, PyAny>> {
    for (name, v) in [("rx", rx), ("ry", ry), ("rz", rz)] {
        if !v.is_finite() {
            return Err(convert::value_error(format!(
                "{name} is {v}; Euler angles must be finite (radians)"
            )));
        }
    }
    let r = gyrocal_core::rotation::rotation_from_tsai_euler(rx, ry, rz);
    let rows: [[f64; 3]; 3] = core::array::from_fn(|i| core::array::from_fn(|j| r[(i, j)]));
    Ok(convert::matrix_to_array(py, &rows))
}

/// Test hook: panics inside Rust (with the GIL released when `detached`), to check that a
/// panic surfaces as a Python exception (pyo3's PanicException) instead of aborting.
#[pyfunction]
#[pyo3(signature = (detached = false))]
fn _panic_for_test(py: Python<'_>, detached: bool) {
    if detached {
        py.detach(|| panic!("gyrocal test panic (detached)"));
    } else {
        panic!("gyrocal test panic");
    }
}

/// Calibrating cameras in Tsai's model against known target points, and gyros against the
/// optical attitude; reading recordings and simulating them (the native part of the `gyrocal`
/// package; import `gyrocal` instead).
///
/// Conventions: lengths in millimetres, angles in radians, pixels with the origin at the
/// top-left pixel's centre (u right, v down); camera frame z along the optical axis, x right,
/// y down; `Camera.rotation` and `Camera.translation` map world to camera.
#[pymodule]
fn _gyrocal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // NumPy's C API is loaded on its first use, by importing a module; were that first use
    // after a Ctrl-C, the import would raise KeyboardInterrupt and rust-numpy would panic
    // ("Failed to access NumPy array API capsule"). Loading it here makes it happen once, at
    // import, where a failure is an ImportError.
    m.py().import("numpy")?;
    let _ = numpy::PyArray1::<f64>::zeros(m.py(), 0, false);
    m.add_class::<PySensor>()?;
    m.add("RecordingArrays", recording::recording_arrays_class(m)?)?;
    m.add_class::<PyCamera>()?;
    m.add_class::<PyGyroCalibration>()?;
    m.add_class::<PyAttitude>()?;
    m.add_class::<run::PyRunResult>()?;
    m.add_function(wrap_pyfunction!(calibrate::calibrate_tsai, m)?)?;
    m.add_function(wrap_pyfunction!(rotation_from_euler, m)?)?;
    m.add_function(wrap_pyfunction!(triangulate::triangulate, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::attitude, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::euler_to_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::matrix_to_euler, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::euler_to_quaternion, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::quaternion_to_euler, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::euler_to_scipy_quat, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::euler_to_scipy, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::scipy_to_euler, m)?)?;
    m.add_function(wrap_pyfunction!(gyro::calibrate_gyro, m)?)?;
    m.add_function(wrap_pyfunction!(recording::read_recording, m)?)?;
    m.add_function(wrap_pyfunction!(run::run, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_test, m)?)?;
    m.add(
        "COVARIANCE_PARAMETERS",
        pyo3::types::PyTuple::new(m.py(), camera::COVARIANCE_PARAMETERS)?,
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
