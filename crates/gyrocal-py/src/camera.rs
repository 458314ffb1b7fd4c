//! `gyrocal.Camera`: Tsai's camera model, optionally with the results of the calibration that
//! produced it.

use crate::convert::{
    Finite, Floats, any_vector, from_py, int_usize, matrix, matrix_to_array, points,
    points_to_array, real, to_py, to_py_dict, value_error, vector_to_array,
};
use crate::sensor::PySensor;
use gyrocal_core::calibration::{N_PARAMS, ParameterStd, ResidualStats};
use gyrocal_core::{Camera, Param, ParamSet, TsaiCalibration, Variant};
use gyrocal_io::files::camera_file::{CAMERA_FORMAT, PARAMETER_ORDER};
use gyrocal_io::{CalibrationRecord, CameraFile};
use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};
use numpy::PyUntypedArrayMethods;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple, PyType};

/// Names of the 11 solver parameters, the order of the rows and columns of `covariance`.
pub(crate) const COVARIANCE_PARAMETERS: [&str; N_PARAMS] = [
    "wx", "wy", "wz", "tx", "ty", "tz", "f", "kappa1", "cx", "cy", "sx",
];

/// What a calibration found besides the camera: the core's result and the per-point
/// quantities it defines on the calibration's own data.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CalibrationInfo {
    /// The core's result (its `camera` is the camera's own parameters).
    pub(crate) result: TsaiCalibration,
    /// Projected minus observed (px), every point given (rejected ones included).
    pub(crate) residuals: Vec<[f64; 2]>,
    /// Indices of the points the robust stage rejected.
    pub(crate) rejected: Vec<usize>,
    /// Whether `result.initial_camera` and `result.rejection` are known: camera files do not
    /// store them (`Camera.load`), and then they read as None.
    pub(crate) initial_known: bool,
}

/// A camera in Tsai's model (Willson's conventions).
///
/// Camera(sensor, f, kappa1, cx, cy, sx, rotation, translation)
///
/// A world point Pw (mm) maps to the camera frame by Pc = rotation @ Pw + translation (camera
/// z along the optical axis, x right, y down), to the ideal sensor point by the pinhole
/// Xu = f Xc / Zc, Yu = f Yc / Zc (mm), to the observed (distorted) sensor point through
/// first-order radial distortion defined from distorted to ideal, Xu = Xd (1 + kappa1 rd^2)
/// with rd^2 = Xd^2 + Yd^2, and to pixels by u = sx Xd / dpx + cx, v = Yd / dpy + cy
/// (pixel origin at the top-left pixel's centre, u right, v down).
///
/// - sensor: the `Sensor`.
/// - f: effective focal length (mm, > 0).
/// - kappa1: radial distortion (1/mm^2).
/// - cx, cy: image centre (pixels).
/// - sx: horizontal scale factor (> 0; 1 when the pixel clock matches).
/// - rotation: 3x3 rotation matrix, world to camera.
/// - translation: (3,) translation, world to camera (mm).
///
/// Raises ValueError if a parameter is not finite, f or sx is not positive, or rotation is
/// not a rotation matrix (R R^T = I to 1e-9, det R = +1).
///
/// Cameras are immutable. Cameras returned by `calibrate_tsai` also carry the calibration's
/// results (`rms_px`, `std`, `residuals`, `covariance`, `stats`, `variant`, `rejected`, ...);
/// for cameras constructed directly those attributes are None. Cameras compare equal when
/// their parameters and calibration results are equal, and pickle losslessly.
#[pyclass(module = "gyrocal", name = "Camera", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PyCamera {
    pub(crate) camera: Camera,
    pub(crate) calibration: Option<Box<CalibrationInfo>>,
}

fn rows3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    core::array::from_fn(|i| core::array::from_fn(|j| m[(i, j)]))
}

/// The camera JSON (docs/camera-json.md) as Python built-ins.
pub(crate) fn camera_to_py<'py>(py: Python<'py>, c: &Camera) -> PyResult<Bound<'py, PyDict>> {
    to_py_dict(py, c)
}

/// A camera from the camera JSON as Python built-ins; `what` names it in errors.
pub(crate) fn camera_from_py(d: &Bound<'_, PyAny>, what: &str) -> PyResult<Camera> {
    from_py::<Camera>(d, what, Floats::Finite)
}

fn variant_from_name(name: &str) -> PyResult<Variant> {
    [Variant::NonCoplanar, Variant::Coplanar]
        .into_iter()
        .find(|v| v.name() == name)
        .ok_or_else(|| {
            value_error(format!(
                "calibration variant must be \"coplanar\" or \"non-coplanar\"; got {name:?}"
            ))
        })
}

fn param_names(set: ParamSet) -> Vec<&'static str> {
    Param::ALL
        .into_iter()
        .filter(|p| set.contains(*p))
        .map(Param::name)
        .collect()
}

/// The items of a list, tuple or 1-D NumPy array (what `to_dict` writes, or a result's
/// array); anything else, strings and bytes included, is an error naming `what`.
fn list_items<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Vec<Bound<'py, PyAny>>> {
    let is_array = obj
        .cast::<numpy::PyUntypedArray>()
        .is_ok_and(|a| a.ndim() == 1);
    if !(obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() || is_array) {
        return Err(value_error(format!(
            "{what} must be a list; got {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        )));
    }
    obj.try_iter()?.collect()
}

/// An error naming the first key of `d` that is not a string or not in `known`.
fn only_keys(d: &Bound<'_, PyDict>, known: &[&str], what: &str) -> PyResult<()> {
    for (k, _) in d.iter() {
        let k: String = k.extract().map_err(|_| {
            value_error(format!(
                "{what}: keys must be strings; got the key {}",
                k.repr().map(|r| r.to_string()).unwrap_or_default()
            ))
        })?;
        if !known.contains(&k.as_str()) {
            return Err(value_error(format!("{what} has an unknown key '{k}'")));
        }
    }
    Ok(())
}

/// `d[key]`, with an error naming the key when missing.
fn item<'py>(d: &Bound<'py, PyDict>, key: &str, what: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| value_error(format!("{what} has no key '{key}'")))
}

fn float_item(d: &Bound<'_, PyDict>, key: &str, what: &str) -> PyResult<f64> {
    real(&item(d, key, what)?).map_err(|_| value_error(format!("{what}['{key}'] must be a number")))
}

fn count_item<'py, T: FromPyObjectOwned<'py>>(
    d: &Bound<'py, PyDict>,
    key: &str,
    what: &str,
) -> PyResult<T> {
    item(d, key, what)?
        .extract::<T>()
        .map_err(|_| value_error(format!("{what}['{key}'] must be a non-negative integer")))
}

fn covariance_rows(c: &SMatrix<f64, N_PARAMS, N_PARAMS>) -> [[f64; N_PARAMS]; N_PARAMS] {
    core::array::from_fn(|i| core::array::from_fn(|j| c[(i, j)]))
}

/// The robust stage's camera and rejection distance.
#[derive(serde::Serialize)]
struct RejectionDict<'a> {
    camera: &'a Camera,
    limit_px: f64,
}

/// The `calibration` entry of `Camera.to_dict()`.
#[derive(serde::Serialize)]
struct CalibrationDict<'a> {
    variant: &'static str,
    free: Vec<&'static str>,
    covariance: [[f64; N_PARAMS]; N_PARAMS],
    covariance_parameters: [&'static str; N_PARAMS],
    sigma_px: f64,
    stats: &'a ResidualStats,
    std: ParameterStd,
    iterations: u32,
    n_points: usize,
    n_rejected: usize,
    initial_camera: Option<&'a Camera>,
    rejection: Option<RejectionDict<'a>>,
    residuals: &'a [[f64; 2]],
    rejected: &'a [usize],
}

impl CalibrationInfo {
    /// The `calibration` entry of `Camera.to_dict()`: only built-ins (lists, floats, ints,
    /// strings), so that `json.dumps` works on it.
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = &self.result;
        to_py_dict(
            py,
            &CalibrationDict {
                variant: r.variant.name(),
                free: param_names(r.free),
                covariance: covariance_rows(&r.covariance),
                covariance_parameters: COVARIANCE_PARAMETERS,
                sigma_px: r.sigma_px,
                stats: &r.stats,
                std: r.std(),
                iterations: r.iterations,
                n_points: r.n_points,
                n_rejected: r.n_rejected,
                initial_camera: self.initial_known.then_some(&r.initial_camera),
                rejection: r
                    .rejection
                    .as_ref()
                    .map(|(camera, limit_px)| RejectionDict {
                        camera,
                        limit_px: *limit_px,
                    }),
                residuals: &self.residuals,
                rejected: &self.rejected,
            },
        )
    }

    /// Inverse of `to_py`. `std` and `covariance_parameters` are derived and ignored.
    fn from_py(obj: &Bound<'_, PyAny>, camera: Camera) -> PyResult<Self> {
        let what = "camera dict['calibration']";
        let d = obj
            .cast::<PyDict>()
            .map_err(|_| value_error(format!("{what} must be a dict or None")))?;
        let known = [
            "variant",
            "free",
            "covariance",
            "covariance_parameters",
            "sigma_px",
            "stats",
            "std",
            "iterations",
            "n_points",
            "n_rejected",
            "initial_camera",
            "rejection",
            "residuals",
            "rejected",
        ];
        only_keys(d, &known, what)?;
        let variant_name: String = item(d, "variant", what)?
            .extract()
            .map_err(|_| value_error(format!("{what}['variant'] must be a string")))?;
        let variant = variant_from_name(&variant_name)?;
        let mut free = ParamSet::EMPTY;
        for name in list_items(&item(d, "free", what)?, &format!("{what}['free']"))? {
            let name: String = name
                .extract()
                .map_err(|_| value_error(format!("{what}['free'] must be a list of names")))?;
            let p = Param::from_name(&name).ok_or_else(|| {
                value_error(format!("{what}['free']: unknown parameter '{name}'"))
            })?;
            free = free.with(p);
        }
        let cov: [[f64; N_PARAMS]; N_PARAMS] = matrix(
            &item(d, "covariance", what)?,
            "camera dict['calibration']['covariance']",
            Finite::Optional,
        )?;
        let stats_obj = item(d, "stats", what)?;
        let stats_what = "camera dict['calibration']['stats']";
        let sd = stats_obj
            .cast::<PyDict>()
            .map_err(|_| value_error(format!("{stats_what} must be a dict")))?;
        only_keys(
            sd,
            &["n", "mean_px", "std_px", "max_px", "sse_px2", "rms_px"],
            stats_what,
        )?;
        let stats = ResidualStats {
            n: count_item(sd, "n", stats_what)?,
            mean_px: float_item(sd, "mean_px", stats_what)?,
            std_px: float_item(sd, "std_px", stats_what)?,
            max_px: float_item(sd, "max_px", stats_what)?,
            sse_px2: float_item(sd, "sse_px2", stats_what)?,
            rms_px: float_item(sd, "rms_px", stats_what)?,
        };
        // None: not known (a camera read from a camera file).
        let initial_obj = item(d, "initial_camera", what)?;
        let initial_known = !initial_obj.is_none();
        let initial_camera = if initial_known {
            camera_from_py(&initial_obj, "camera dict['calibration']['initial_camera']")?
        } else {
            camera
        };
        let rej_obj = item(d, "rejection", what)?;
        let rejection = if rej_obj.is_none() {
            None
        } else {
            let rw = "camera dict['calibration']['rejection']";
            let rd = rej_obj
                .cast::<PyDict>()
                .map_err(|_| value_error(format!("{rw} must be a dict or None")))?;
            only_keys(rd, &["camera", "limit_px"], rw)?;
            let cam = camera_from_py(
                &item(rd, "camera", rw)?,
                "camera dict['calibration']['rejection']['camera']",
            )?;
            Some((cam, float_item(rd, "limit_px", rw)?))
        };
        let (residuals, _) = points::<2>(
            &item(d, "residuals", what)?,
            "camera dict['calibration']['residuals']",
            false,
            Finite::Optional,
        )
        .or_else(|e| {
            // An empty list reads as shape (0,).
            if item(d, "residuals", what)?.len().is_ok_and(|n| n == 0) {
                Ok((Vec::new(), false))
            } else {
                Err(e)
            }
        })?;
        let mut rejected = Vec::new();
        for i in list_items(&item(d, "rejected", what)?, &format!("{what}['rejected']"))? {
            rejected.push(int_usize(&i).map_err(|_| {
                value_error(format!(
                    "{what}['rejected'] must be a list of point indices"
                ))
            })?);
        }
        let result = TsaiCalibration {
            camera,
            initial_camera,
            variant,
            free,
            covariance: SMatrix::<f64, N_PARAMS, N_PARAMS>::from_fn(|i, j| cov[i][j]),
            sigma_px: float_item(d, "sigma_px", what)?,
            stats,
            iterations: count_item(d, "iterations", what)?,
            n_points: count_item(d, "n_points", what)?,
            n_rejected: count_item(d, "n_rejected", what)?,
            rejection,
        };
        Ok(CalibrationInfo {
            result,
            residuals,
            rejected,
            initial_known,
        })
    }

    /// The calibration of a camera file's record (`Camera.load`); `file` names it in errors.
    fn from_record(r: &CalibrationRecord, camera: Camera, file: &str) -> PyResult<Self> {
        let field = |f: &str, problem: String| {
            value_error(format!("camera file {file}: calibration.{f}: {problem}"))
        };
        let mut free = ParamSet::EMPTY;
        for name in &r.free {
            let p = Param::from_name(name)
                .ok_or_else(|| field("free", format!("unknown parameter '{name}'")))?;
            free = free.with(p);
        }
        if r.covariance.len() != N_PARAMS || r.covariance.iter().any(|row| row.len() != N_PARAMS) {
            return Err(field(
                "covariance",
                format!("must be {N_PARAMS} rows of {N_PARAMS} numbers"),
            ));
        }
        if r.parameter_order != PARAMETER_ORDER {
            return Err(field(
                "parameter_order",
                format!("must be {PARAMETER_ORDER:?}; got {:?}", r.parameter_order),
            ));
        }
        let result = TsaiCalibration {
            camera,
            initial_camera: camera,
            variant: r.variant,
            free,
            covariance: SMatrix::<f64, N_PARAMS, N_PARAMS>::from_fn(|i, j| r.covariance[i][j]),
            sigma_px: r.sigma_px,
            stats: r.stats,
            iterations: r.iterations,
            n_points: r.n_points,
            n_rejected: r.rejected.len(),
            rejection: None,
        };
        Ok(CalibrationInfo {
            result,
            residuals: r.residuals_px.clone(),
            rejected: r.rejected.clone(),
            initial_known: false,
        })
    }
}

/// Why a finite input gave a non-finite result.
const OVERFLOW: &str = "the result overflows (not finite): a coordinate or a camera parameter \
                        is too large or too small for this camera";

/// The `ValueError` for a point of `name` whose result is not finite.
fn overflow_error(name: &str, i: usize, single: bool) -> PyErr {
    let at = if single {
        String::new()
    } else {
        format!("[{i}]")
    };
    value_error(format!("{name}{at}: {OVERFLOW}"))
}

impl PyCamera {
    fn calib(&self) -> Option<&CalibrationInfo> {
        self.calibration.as_deref()
    }
}

#[pymethods]
impl PyCamera {
    // Creates an uncalibrated camera (documented on the class).
    #[new]
    #[pyo3(signature = (sensor, f, kappa1, cx, cy, sx, rotation, translation))]
    fn new(
        sensor: PyRef<'_, PySensor>,
        #[pyo3(from_py_with = real)] f: f64,
        #[pyo3(from_py_with = real)] kappa1: f64,
        #[pyo3(from_py_with = real)] cx: f64,
        #[pyo3(from_py_with = real)] cy: f64,
        #[pyo3(from_py_with = real)] sx: f64,
        rotation: &Bound<'_, PyAny>,
        translation: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let r = crate::convert::rotation(rotation, "rotation")?;
        let t = crate::convert::translation(translation, "translation")?;
        let camera = Camera {
            sensor: sensor.inner,
            f,
            kappa1,
            cx,
            cy,
            sx,
            rotation: r,
            translation: Vector3::from(t),
        };
        camera.validate().map_err(|e| value_error(e.to_string()))?;
        Ok(PyCamera {
            camera,
            calibration: None,
        })
    }

    /// The sensor constants.
    #[getter]
    fn sensor(&self) -> PySensor {
        PySensor::from_core(self.camera.sensor)
    }

    /// Effective focal length (mm).
    #[getter]
    fn f(&self) -> f64 {
        self.camera.f
    }

    /// First-order radial distortion, distorted to ideal (1/mm^2).
    #[getter]
    fn kappa1(&self) -> f64 {
        self.camera.kappa1
    }

    /// Image centre, x (pixels).
    #[getter]
    fn cx(&self) -> f64 {
        self.camera.cx
    }

    /// Image centre, y (pixels).
    #[getter]
    fn cy(&self) -> f64 {
        self.camera.cy
    }

    /// Horizontal scale factor (dimensionless).
    #[getter]
    fn sx(&self) -> f64 {
        self.camera.sx
    }

    /// Rotation world to camera, a new (3, 3) float64 array.
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        matrix_to_array(py, &rows3(&self.camera.rotation))
    }

    /// Translation world to camera (mm), a new (3,) float64 array: Pc = R Pw + T.
    #[getter]
    fn translation<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector_to_array(py, self.camera.translation.as_slice())
    }

    /// The optical centre in the world frame (mm), -R^T T, a new (3,) float64 array.
    #[getter]
    fn centre_in_world<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector_to_array(py, self.camera.centre_in_world().as_slice())
    }

    /// Whether the camera carries calibration results.
    #[getter]
    fn is_calibrated(&self) -> bool {
        self.calibration.is_some()
    }

    /// RMS reprojection distance over the points used (px), or None.
    #[getter]
    fn rms_px(&self) -> Option<f64> {
        self.calib().map(|c| c.result.stats.rms_px)
    }

    /// Estimated pixel noise per coordinate, sqrt(sse / (2 n - free)) (px), or None.
    #[getter]
    fn sigma_px(&self) -> Option<f64> {
        self.calib().map(|c| c.result.sigma_px)
    }

    /// Standard deviations by parameter name, or None: f (mm), kappa1 (1/mm^2), cx, cy (px),
    /// sx, tx, ty, tz (mm), rx, ry, rz (Willson's Euler angles, rad) and tz_over_f. Fixed
    /// parameters have 0.
    #[getter]
    fn std<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.calib()
            .map(|c| to_py_dict(py, &c.result.std()))
            .transpose()
    }

    /// Reprojection residuals of the calibration's points, projected minus observed, a new
    /// (N, 2) float64 array in pixels (every point given, rejected ones included; NaN for a
    /// point that cannot be projected), or None.
    #[getter]
    fn residuals<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.calib()
            .map(|c| points_to_array(py, &c.residuals, false))
            .transpose()
    }

    /// Covariance of the 11 solver parameters, a new (11, 11) float64 array, or None. Order
    /// (see COVARIANCE_PARAMETERS): rotation vector wx, wy, wz (rad, a small rotation applied
    /// on the left of `rotation`), tx, ty, tz (mm), f (mm), kappa1 (1/mm^2), cx, cy (px), sx.
    /// Scaled by the residual variance; rows and columns of fixed parameters are zero.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.calib()
            .map(|c| matrix_to_array(py, &covariance_rows(&c.result.covariance)))
    }

    /// Residual statistics over the points used, or None: dict with n, mean_px, std_px
    /// (divisor n - 1), max_px, sse_px2 (px^2) and rms_px.
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.calib()
            .map(|c| to_py_dict(py, &c.result.stats))
            .transpose()
    }

    /// The calibration variant, "coplanar" or "non-coplanar", or None.
    #[getter]
    fn variant(&self) -> Option<&'static str> {
        self.calib().map(|c| c.result.variant.name())
    }

    /// Indices of the points rejected as outliers by the robust stage, a new int64 array
    /// (empty without a robust loss), or None.
    #[getter]
    fn rejected<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.calib().map(|c| {
            let v: Vec<i64> = c.rejected.iter().map(|&i| i as i64).collect();
            numpy::PyArray1::from_vec(py, v).into_any()
        })
    }

    /// Names of the parameters that were estimated (tuple of str), or None.
    #[getter]
    fn free<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyTuple>>> {
        self.calib()
            .map(|c| PyTuple::new(py, param_names(c.result.free)))
            .transpose()
    }

    /// Levenberg-Marquardt iterations of the final refinement, or None.
    #[getter]
    fn iterations(&self) -> Option<u32> {
        self.calib().map(|c| c.result.iterations)
    }

    /// Number of points given to the calibration, or None.
    #[getter]
    fn n_points(&self) -> Option<usize> {
        self.calib().map(|c| c.result.n_points)
    }

    /// Number of points rejected by the robust stage, or None.
    #[getter]
    fn n_rejected(&self) -> Option<usize> {
        self.calib().map(|c| c.result.n_rejected)
    }

    /// The linear stage's camera (the refinement's starting point), uncalibrated, or None (also
    /// for a camera read from a camera file, which does not store it).
    #[getter]
    fn initial_camera(&self) -> Option<PyCamera> {
        self.calib().filter(|c| c.initial_known).map(|c| PyCamera {
            camera: c.result.initial_camera,
            calibration: None,
        })
    }

    /// Projects world points (mm) to pixels.
    ///
    /// world_points: (N, 3) array-like (or a single (3,) point). Returns an (N, 2) float64
    /// array (or (2,)) of observed, i.e. distorted, pixel coordinates. Raises ValueError,
    /// naming the index, for a point on or behind the camera, outside the distortion's valid
    /// field, or whose pixel overflows (not finite). Releases the GIL while projecting.
    fn project<'py>(
        &self,
        py: Python<'py>,
        world_points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (world, single) = points::<3>(world_points, "world_points", true, Finite::Required)?;
        let cam = self.camera;
        let out = py.detach(move || {
            world
                .iter()
                .enumerate()
                .map(|(i, w)| match cam.project(&Vector3::from(*w)) {
                    Ok(p) if p.x.is_finite() && p.y.is_finite() => Ok([p.x, p.y]),
                    // Finite input whose pixel overflows (a huge coordinate, or an absurd
                    // focal length or scale factor): an error rather than inf or NaN.
                    Ok(_) => Err((i, OVERFLOW.to_owned())),
                    Err(e) => Err((i, e.to_string())),
                })
                .collect::<Result<Vec<[f64; 2]>, _>>()
        });
        match out {
            Ok(px) => points_to_array(py, &px, single),
            Err((i, e)) => {
                let at = if single {
                    String::new()
                } else {
                    format!("[{i}]")
                };
                Err(value_error(format!(
                    "world_points{at} cannot be projected: {e}"
                )))
            }
        }
    }

    /// Observed pixels to ideal (undistorted) sensor coordinates (mm).
    ///
    /// pixels: (N, 2) array-like (or (2,)). Returns (N, 2) float64 (or (2,)): the distortion
    /// removed, in mm on the sensor relative to the image centre, x right, y down
    /// (Xu = Xd (1 + kappa1 rd^2)). Raises ValueError, naming the index, for a result that
    /// overflows (not finite).
    fn undistort<'py>(
        &self,
        py: Python<'py>,
        pixels: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (px, single) = points::<2>(pixels, "pixels", true, Finite::Required)?;
        let cam = self.camera;
        let out: Vec<[f64; 2]> = py.detach(move || {
            px.iter()
                .map(|p| {
                    let u = cam.undistort_pixel(&Vector2::from(*p));
                    [u.x, u.y]
                })
                .collect()
        });
        if let Some(i) = out.iter().position(|u| !u.iter().all(|v| v.is_finite())) {
            return Err(overflow_error("pixels", i, single));
        }
        points_to_array(py, &out, single)
    }

    /// Rays in the world frame through observed pixels.
    ///
    /// pixels: (N, 2) array-like (or (2,)). Returns (origins, directions), each (N, 3) float64
    /// (or (3,)): every ray starts at the optical centre (mm) and has a unit direction; the
    /// world point imaged at the pixel is origin + t direction for some t > 0. Raises
    /// ValueError, naming the index, for a ray that overflows (not finite).
    fn back_project<'py>(
        &self,
        py: Python<'py>,
        pixels: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (px, single) = points::<2>(pixels, "pixels", true, Finite::Required)?;
        let cam = self.camera;
        let (origins, dirs): (Vec<[f64; 3]>, Vec<[f64; 3]>) = py.detach(move || {
            px.iter()
                .map(|p| {
                    let ray = cam.back_project(&Vector2::from(*p));
                    let (o, d) = (ray.origin, ray.direction);
                    ([o.x, o.y, o.z], [d.x, d.y, d.z])
                })
                .unzip()
        });
        let bad = |v: &[f64; 3]| !v.iter().all(|x| x.is_finite());
        // A direction whose norm overflowed normalises to zero instead of a unit vector.
        let not_unit = |d: &[f64; 3]| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - 1.0).abs() > 1e-9;
        if let Some(i) =
            (0..dirs.len()).find(|&i| bad(&origins[i]) || bad(&dirs[i]) || not_unit(&dirs[i]))
        {
            return Err(overflow_error("pixels", i, single));
        }
        Ok((
            points_to_array(py, &origins, single)?,
            points_to_array(py, &dirs, single)?,
        ))
    }

    /// Willson's Euler angles (rx, ry, rz) of `rotation` in radians, R = Rz(rz) Ry(ry) Rx(rx),
    /// with ry in [-pi/2, pi/2].
    fn euler_angles(&self) -> (f64, f64, f64) {
        self.camera.euler_angles()
    }

    /// The equivalent OpenCV pinhole camera.
    ///
    /// Returns a dict: camera_matrix ((3, 3) [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels),
    /// dist_coeffs ((5,) [k1, k2, p1, p2, k3], Brown-Conrady, ideal to distorted normalised
    /// coordinates), width, height (pixels) and max_error_px, the largest pixel disagreement
    /// between the two models over the image. The camera matrix is exact; k1, k2, k3 are
    /// fitted, since no finite polynomial inverts Tsai's distortion exactly. The pose is
    /// unchanged: rotation/translation are OpenCV's rvec (as a matrix) and tvec.
    fn to_opencv<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let cv = self.camera.to_opencv();
        let d = PyDict::new(py);
        d.set_item("camera_matrix", matrix_to_array(py, &cv.camera_matrix))?;
        d.set_item("dist_coeffs", vector_to_array(py, &cv.dist_coeffs))?;
        d.set_item("width", cv.width)?;
        d.set_item("height", cv.height)?;
        d.set_item("max_error_px", cv.max_error_px)?;
        Ok(d)
    }

    /// A camera from OpenCV intrinsics and a pose.
    ///
    /// camera_matrix: (3, 3) [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0;
    /// dist_coeffs: [k1, k2, p1, p2, k3, ...] with zero tangential and higher terms (4 or more
    /// entries; shape (n,), or OpenCV's (1, n) or (n, 1)); rotation, world to camera: a (3, 3)
    /// matrix or OpenCV's rvec (a Rodrigues vector, (3,), (3, 1) or (1, 3), converted), and
    /// translation (mm, (3,), (3, 1) or (1, 3)), defaulting to the identity and zero. kappa1
    /// is fitted to OpenCV's radial model over the image; a single kappa1 cannot follow a
    /// strong polynomial distortion (k1 = -0.12 leaves tenths of a pixel to pixels, with the
    /// field of view).
    ///
    /// Keyword-only:
    /// - tolerance_px: the largest disagreement of the two models over the image accepted
    ///   silently (px, default 0.1).
    /// - strict: above the tolerance, raise ValueError (True) instead of warning (False, the
    ///   default: a UserWarning naming the error and the tolerance).
    ///
    /// Returns (camera, max_error_px); raises ValueError for invalid intrinsics or a distortion
    /// that Tsai's kappa1 cannot represent.
    #[classmethod]
    #[pyo3(signature = (sensor, camera_matrix, dist_coeffs, rotation=None, translation=None, *, tolerance_px=0.1, strict=false))]
    #[allow(clippy::too_many_arguments)]
    fn from_opencv(
        cls: &Bound<'_, PyType>,
        sensor: PyRef<'_, PySensor>,
        camera_matrix: &Bound<'_, PyAny>,
        dist_coeffs: &Bound<'_, PyAny>,
        rotation: Option<&Bound<'_, PyAny>>,
        translation: Option<&Bound<'_, PyAny>>,
        #[pyo3(from_py_with = real)] tolerance_px: f64,
        strict: bool,
    ) -> PyResult<(PyCamera, f64)> {
        if !(tolerance_px.is_finite() && tolerance_px >= 0.0) {
            return Err(value_error(format!(
                "tolerance_px is {tolerance_px}; it must be finite and >= 0 (px)"
            )));
        }
        let k: [[f64; 3]; 3] = matrix(camera_matrix, "camera_matrix", Finite::Required)?;
        let dist = any_vector(dist_coeffs, "dist_coeffs")?;
        let r = match rotation {
            Some(r) => crate::convert::rotation(r, "rotation")?,
            None => Matrix3::identity(),
        };
        let t = match translation {
            Some(t) => Vector3::from(crate::convert::translation(t, "translation")?),
            None => Vector3::zeros(),
        };
        let (camera, err) = Camera::from_opencv(sensor.inner, &k, &dist, r, t)
            .map_err(|e| value_error(e.to_string()))?;
        if err > tolerance_px {
            let msg = format!(
                "Camera.from_opencv: Tsai's kappa1 follows this OpenCV distortion only to \
                 {err:.3} px over the image, above tolerance_px = {tolerance_px} px \
                 (dist_coeffs {dist:?}); the camera projects that far from OpenCV's"
            );
            if strict {
                return Err(value_error(msg));
            }
            let py = cls.py();
            PyErr::warn(
                py,
                &py.get_type::<pyo3::exceptions::PyUserWarning>(),
                &std::ffi::CString::new(msg).unwrap_or_default(),
                1,
            )?;
        }
        Ok((
            PyCamera {
                camera,
                calibration: None,
            },
            err,
        ))
    }

    /// The ROS sensor_msgs/CameraInfo intrinsics as a dict: width, height,
    /// distortion_model ("plumb_bob"), d (5 floats), k (9, row-major), r (9, identity),
    /// p (12, row-major) and max_error_px (the plumb_bob model's largest disagreement with
    /// this camera, px; see `to_opencv`).
    fn to_camera_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.camera.to_camera_info())
    }

    /// Reads a camera file (JSON: what gyrocal calibrate and simulate write,
    /// docs/camera-json.md; a bare camera object is read too).
    ///
    /// path: str or os.PathLike. The calibration record, when the file has one, gives the
    /// calibration's results (rms_px, std, covariance, residuals, ...; initial_camera is None:
    /// files do not store it, nor the survey record of calibrate-cameras). Raises
    /// FileNotFoundError for a missing file and ValueError naming the file and the field for a
    /// malformed one.
    #[classmethod]
    fn load(_cls: &Bound<'_, PyType>, path: &Bound<'_, PyAny>) -> PyResult<Self> {
        let p = crate::recording::path_arg(path, "path")?;
        crate::recording::must_exist(&p, "path")?;
        let file = CameraFile::read(&p).map_err(|e| value_error(e.to_string()))?;
        let name = p.display().to_string();
        file.camera
            .validate()
            .map_err(|e| value_error(format!("camera file {name}: camera: {e}")))?;
        let calibration = file
            .calibration
            .as_ref()
            .map(|r| CalibrationInfo::from_record(r, file.camera, &name).map(Box::new))
            .transpose()?;
        Ok(PyCamera {
            camera: file.camera,
            calibration,
        })
    }

    /// Writes the camera file that Camera.load and the gyrocal command line read (JSON,
    /// docs/camera-json.md), with the calibration record when the camera is calibrated.
    ///
    /// path: str or os.PathLike. overwrite (keyword-only, default False): replace an existing
    /// file; without it an existing file raises FileExistsError and is left untouched. The
    /// file is written to a temporary file and renamed into place: it is never half written.
    #[pyo3(signature = (path, *, overwrite = false))]
    fn save(&self, path: &Bound<'_, PyAny>, overwrite: bool) -> PyResult<()> {
        let p = crate::recording::path_arg(path, "path")?;
        let file = CameraFile {
            format: CAMERA_FORMAT.to_owned(),
            camera: self.camera,
            calibration: self.calib().map(|c| {
                CalibrationRecord::from_residuals(
                    &c.result,
                    c.residuals.clone(),
                    c.rejected.clone(),
                )
            }),
        };
        gyrocal_output::write::write_atomic(&p, file.to_json().as_bytes(), overwrite).map_err(|e| {
            match e {
                gyrocal_output::write::WriteError::Exists { path } => {
                    pyo3::exceptions::PyFileExistsError::new_err(format!(
                        "{} already exists; pass overwrite=True to replace it",
                        path.display()
                    ))
                }
                other => pyo3::exceptions::PyOSError::new_err(other.to_string()),
            }
        })
    }

    /// The camera as a dict of built-ins (json.dumps works on it).
    ///
    /// Keys: model ("tsai"), sensor, f_mm, kappa1_per_mm2, cx_px, cy_px, sx,
    /// rotation_world_to_camera (3 rows), translation_world_to_camera_mm — the camera JSON of
    /// the gyrocal command line — and, for calibrated cameras only, calibration (the results:
    /// variant, free, covariance, sigma_px, stats, std, iterations, n_points, n_rejected,
    /// initial_camera, rejection, residuals, rejected). Floats are exact:
    /// Camera.from_dict(c.to_dict()) == c.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = camera_to_py(py, &self.camera)?;
        if let Some(c) = self.calib() {
            d.set_item("calibration", c.to_py(py)?)?;
        }
        Ok(d)
    }

    /// The camera from a dict as returned by `to_dict` (the calibration entry is optional).
    /// Raises ValueError naming the offending key for a missing, unknown or invalid entry.
    #[classmethod]
    fn from_dict(_cls: &Bound<'_, PyType>, d: &Bound<'_, PyAny>) -> PyResult<Self> {
        let d = d
            .cast::<PyDict>()
            .map_err(|_| value_error("Camera.from_dict needs a dict"))?;
        if d.contains("format")? && d.contains("camera")? {
            return Err(value_error(
                "camera dict: this is a camera file's content (format, camera, calibration); \
                 read the file with Camera.load(path)",
            ));
        }
        let rest = d.copy()?;
        let calib = rest.get_item("calibration")?;
        if calib.is_some() {
            rest.del_item("calibration")?;
        }
        let camera = camera_from_py(rest.as_any(), "camera dict")?;
        let calibration = match calib {
            Some(c) if !c.is_none() => Some(Box::new(CalibrationInfo::from_py(&c, camera)?)),
            _ => None,
        };
        Ok(PyCamera {
            camera,
            calibration,
        })
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let from_dict = slf.get_type().getattr("from_dict")?;
        Ok((from_dict, (slf.get().to_dict(slf.py())?,)))
    }

    fn __repr__(&self) -> String {
        let c = &self.camera;
        let s = &c.sensor;
        let (rx, ry, rz) = c.euler_angles();
        let deg = 180.0 / core::f64::consts::PI;
        let mut out = format!(
            "Camera(f={:?}, kappa1={:?}, cx={:?}, cy={:?}, sx={:?}, translation=[{:?}, {:?}, {:?}], \
             euler_deg=[{:.6}, {:.6}, {:.6}], sensor=Sensor(ncx={:?}, nfx={:?}, dx={:?}, dy={:?}, \
             width={}, height={})",
            c.f,
            c.kappa1,
            c.cx,
            c.cy,
            c.sx,
            c.translation.x,
            c.translation.y,
            c.translation.z,
            rx * deg,
            ry * deg,
            rz * deg,
            s.ncx,
            s.nfx,
            s.dx,
            s.dy,
            s.width,
            s.height
        );
        if let Some(k) = self.calib() {
            let r = &k.result;
            out.push_str(&format!(
                ", calibrated: {} on {} points ({} rejected), rms_px={:.6}",
                r.variant.name(),
                r.n_points,
                r.n_rejected,
                r.stats.rms_px
            ));
        }
        out.push(')');
        out
    }
}
