//! `gyrocal.calibrate_tsai`: argument parsing and validation around
//! `gyrocal_core::calibrate_tsai`.

use crate::camera::{CalibrationInfo, PyCamera};
use crate::convert::{Finite, describe, int_i64, optional_real, points, real, value_error, vector};
use crate::sensor::PySensor;
use gyrocal_core::calibration::residuals;
use gyrocal_core::{
    CalibrationOptions, InitialValues, Param, ParamSet, RobustLoss, Variant,
    calibrate_tsai as core_calibrate,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

fn known_names() -> String {
    Param::ALL
        .iter()
        .map(|p| p.name())
        .collect::<Vec<_>>()
        .join(", ")
}

fn param_from_name(name: &str) -> PyResult<Param> {
    Param::from_name(name).ok_or_else(|| {
        value_error(format!(
            "unknown parameter {name:?} in fix; the parameters are {}",
            known_names()
        ))
    })
}

/// Stores the held value of `p` in `iv`.
fn set_initial(
    iv: &mut InitialValues,
    p: Param,
    value: &Bound<'_, PyAny>,
    key: &str,
) -> PyResult<()> {
    let number = || {
        real(value)
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| value_error(format!("fix[{key:?}] must be a number or None (finite)")))
    };
    match p {
        Param::Rotation => {
            iv.rotation = Some(crate::convert::rotation(value, &format!("fix[{key:?}]"))?);
        }
        Param::Tx => iv.translation[0] = Some(number()?),
        Param::Ty => iv.translation[1] = Some(number()?),
        Param::Tz => iv.translation[2] = Some(number()?),
        Param::F => iv.f = Some(number()?),
        Param::Kappa1 => iv.kappa1 = Some(number()?),
        Param::Cx => iv.cx = Some(number()?),
        Param::Cy => iv.cy = Some(number()?),
        Param::Sx => iv.sx = Some(number()?),
    }
    Ok(())
}

/// The fixed set from `fix` (None, a name, an iterable of names, or a dict name -> value or
/// None), storing held values in `iv`.
fn parse_fix(fix: Option<&Bound<'_, PyAny>>, iv: &mut InitialValues) -> PyResult<ParamSet> {
    let mut set = ParamSet::EMPTY;
    let Some(fix) = fix else { return Ok(set) };
    if fix.is_none() {
        return Ok(set);
    }
    if let Ok(d) = fix.cast::<PyDict>() {
        for (k, v) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                value_error("fix: the keys of a fix dict must be parameter names (str)")
            })?;
            let p = param_from_name(&key)?;
            set = set.with(p);
            if !v.is_none() {
                set_initial(iv, p, &v, &key)?;
            }
        }
        return Ok(set);
    }
    if let Ok(s) = fix.cast::<PyString>() {
        return Ok(set.with(param_from_name(&s.to_cow()?)?));
    }
    let iter = fix.try_iter().map_err(|_| {
        value_error(format!(
            "fix must be None, a list of parameter names or a dict {{name: value}}; got {}",
            fix.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })?;
    for name in iter {
        let name = name?;
        let name: String = name.extract().map_err(|_| {
            value_error(format!(
                "fix: parameter names must be strings; got {}",
                describe(&name)
            ))
        })?;
        set = set.with(param_from_name(&name)?);
    }
    Ok(set)
}

fn parse_robust(robust: Option<&Bound<'_, PyAny>>) -> PyResult<Option<RobustLoss>> {
    let Some(r) = robust else { return Ok(None) };
    if r.is_none() {
        return Ok(None);
    }
    let bad = || {
        value_error(format!(
            "robust must be None or a pair (\"huber\" | \"cauchy\", scale_px); got {}",
            r.repr().map(|s| s.to_string()).unwrap_or_default()
        ))
    };
    if r.cast::<PyString>().is_ok() {
        return Err(bad());
    }
    let items: Vec<Bound<'_, PyAny>> = r.try_iter().map_err(|_| bad())?.collect::<PyResult<_>>()?;
    let [kind, scale] = items.as_slice() else {
        return Err(bad());
    };
    let kind: String = kind.extract().map_err(|_| bad())?;
    let scale_px: f64 = real(scale).map_err(|_| bad())?;
    if !(scale_px.is_finite() && scale_px > 0.0) {
        return Err(value_error(format!(
            "robust scale_px is {scale_px}; it must be finite and positive (pixels)"
        )));
    }
    match kind.to_ascii_lowercase().as_str() {
        "huber" => Ok(Some(RobustLoss::Huber { scale_px })),
        "cauchy" => Ok(Some(RobustLoss::Cauchy { scale_px })),
        _ => Err(value_error(format!(
            "unknown robust loss {kind:?}; use \"huber\" or \"cauchy\""
        ))),
    }
}

/// Calibrates a camera from corresponding world points and observed pixels (Tsai's method).
///
/// world_points: (N, 3) array-like of target points (mm, a right-handed world frame).
/// image_points: (N, 2) array-like of the observed pixels (origin at the top-left pixel's
/// centre, u right, v down), one per world point.
/// sensor: the `Sensor`.
///
/// Keyword-only:
/// - coplanar: None chooses the variant from the points (coplanar when the target's thickness
///   is below 1e-3 of its extent); True/False forces Tsai's coplanar/non-coplanar method (the
///   coplanar method holds sx fixed, at 1 unless fix gives it).
/// - fix: None; a list of parameter names ("rotation", "tx", "ty", "tz", "f", "kappa1", "cx",
///   "cy", "sx") held at their initial values (the linear stage's estimate, kappa1 = 0, the
///   centre = `centre` or the sensor's nominal centre, sx = the linear stage's); or a dict
///   {name: value} holding those parameters at the given values (rotation: a 3x3 world-to-
///   camera matrix; tx, ty, tz, f in mm; kappa1 in 1/mm^2; cx, cy in px, also the centre the
///   linear stage assumes). A value of None in the dict holds the initial value.
/// - centre: (cx, cy) starting image centre in pixels (not fixed); default the sensor's
///   nominal centre.
/// - robust: None or ("huber" | "cauchy", scale_px): a robust loss on each point's
///   reprojection distance; afterwards points farther than reject_px (default 3 scale_px)
///   are dropped and the rest refitted by least squares.
/// - reject_px: rejection distance (px) after a robust fit; needs `robust`.
/// - max_iterations: Levenberg-Marquardt iteration limit (default 200).
/// - recentre_origin: move the linear stage's working origin when the world origin lies
///   almost in the camera's horizontal plane (default True); with False such data is an
///   error.
///
/// Returns the calibrated `Camera`, carrying rms_px, std, residuals, covariance, stats,
/// variant and rejected. Raises ValueError for invalid input (naming the argument) and for
/// every failure of the calibration (with the core's explanation). Releases the GIL while
/// calibrating.
#[pyfunction]
#[pyo3(signature = (
    world_points,
    image_points,
    sensor,
    *,
    coplanar = None,
    fix = None,
    centre = None,
    robust = None,
    reject_px = None,
    max_iterations = 200,
    recentre_origin = true
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn calibrate_tsai(
    py: Python<'_>,
    world_points: &Bound<'_, PyAny>,
    image_points: &Bound<'_, PyAny>,
    sensor: PyRef<'_, PySensor>,
    coplanar: Option<bool>,
    fix: Option<&Bound<'_, PyAny>>,
    centre: Option<&Bound<'_, PyAny>>,
    robust: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = optional_real)] reject_px: Option<f64>,
    #[pyo3(from_py_with = int_i64)] max_iterations: i64,
    recentre_origin: bool,
) -> PyResult<PyCamera> {
    let (world, _) = points::<3>(world_points, "world_points", false, Finite::Required)?;
    let (image, _) = points::<2>(image_points, "image_points", false, Finite::Required)?;
    if world.len() != image.len() {
        return Err(value_error(format!(
            "world_points has {} points but image_points has {}: give one image point per world point",
            world.len(),
            image.len()
        )));
    }
    let mut initial = InitialValues::default();
    let fixed = parse_fix(fix, &mut initial)?;
    if let Some(c) = centre.filter(|c| !c.is_none()) {
        let [cx, cy] = vector::<2>(c, "centre", Finite::Required)?;
        for (name, given, held) in [("cx", cx, &mut initial.cx), ("cy", cy, &mut initial.cy)] {
            match *held {
                Some(h) if h != given => {
                    return Err(value_error(format!(
                        "centre gives {name} = {given} but fix holds {name} = {h}; give it once"
                    )));
                }
                _ => *held = Some(given),
            }
        }
    }
    let robust = parse_robust(robust)?;
    if reject_px.is_some() && robust.is_none() {
        return Err(value_error(
            "reject_px needs a robust loss: pass robust=(\"huber\" | \"cauchy\", scale_px)",
        ));
    }
    if let Some(r) = reject_px
        && !(r.is_finite() && r > 0.0)
    {
        return Err(value_error(format!(
            "reject_px is {r}; it must be finite and positive (pixels)"
        )));
    }
    let max_iterations = u32::try_from(max_iterations)
        .ok()
        .filter(|&n| n >= 1)
        .ok_or_else(|| {
            value_error(format!(
                "max_iterations is {max_iterations}; it must be a positive integer"
            ))
        })?;
    let options = CalibrationOptions {
        variant: coplanar.map(|c| {
            if c {
                Variant::Coplanar
            } else {
                Variant::NonCoplanar
            }
        }),
        fixed,
        initial,
        robust,
        reject_px,
        max_iterations,
        recentre_origin,
    };
    let sensor = sensor.inner;
    let outcome = py.detach(move || {
        core_calibrate(&world, &image, &sensor, &options).map(|result| {
            let mut res = vec![[0.0; 2]; world.len()];
            residuals(&result.camera, &world, &image, &mut res);
            let rejected = result.rejected_indices(&world, &image);
            CalibrationInfo {
                result,
                residuals: res,
                rejected,
                initial_known: true,
            }
        })
    });
    let info = outcome.map_err(|e| value_error(e.to_string()))?;
    Ok(PyCamera {
        camera: info.result.camera,
        calibration: Some(Box::new(info)),
    })
}
