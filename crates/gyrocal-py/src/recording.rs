//! `gyrocal.read_recording`: a recording or an attitude result as NumPy arrays, around
//! `gyrocal_io::arrays::read_arrays`.

use crate::convert::{describe, nd_array, optional_int_i64, value_error};
use crate::longcall::{self, Reporter};
use gyrocal_io::arrays::{ArrayRequest, ArraysError, RecordingArrays, read_arrays};
use gyrocal_io::files::rig::Rig;
use numpy::PyArray1;
use numpy::ndarray::Array1;
use pyo3::exceptions::PyFileNotFoundError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};
use std::path::PathBuf;

/// A path argument: str or os.PathLike.
pub(crate) fn path_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<PathBuf> {
    obj.extract::<PathBuf>().map_err(|_| {
        value_error(format!(
            "{name} must be a path (str or os.PathLike); got {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })
}

/// `FileNotFoundError` naming the argument when `path` does not exist.
pub(crate) fn must_exist(path: &std::path::Path, name: &str) -> PyResult<()> {
    if path.exists() {
        Ok(())
    } else {
        Err(PyFileNotFoundError::new_err(format!(
            "{name}: no such file: {}",
            path.display()
        )))
    }
}

/// Topic names from None, one str, or an iterable of str.
fn topic_list(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Vec<String>>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    if let Ok(s) = obj.cast::<PyString>() {
        let name = s.to_cow()?.into_owned();
        if name.is_empty() {
            return Err(value_error("topics is an empty topic name"));
        }
        return Ok(Some(vec![name]));
    }
    let iter = obj
        .try_iter()
        .map_err(|_| value_error("topics must be None, a topic name or a list of topic names"))?;
    let mut out = Vec::new();
    for (i, t) in iter.enumerate() {
        let t = t?;
        let name = t.extract::<String>().map_err(|_| {
            value_error(format!(
                "topics[{i}] must be a topic name (str); got {}",
                describe(&t)
            ))
        })?;
        if name.is_empty() {
            return Err(value_error(format!("topics[{i}] is an empty topic name")));
        }
        out.push(name);
    }
    if out.is_empty() {
        return Err(value_error(
            "topics is empty; give None to read every topic that applies",
        ));
    }
    Ok(Some(out))
}

/// A log time in ns (a Python int, >= 0).
fn log_time(obj: Option<&Bound<'_, PyAny>>, name: &str) -> PyResult<Option<u64>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    if obj.is_instance_of::<pyo3::types::PyBool>() || obj.is_instance_of::<pyo3::types::PyFloat>() {
        return Err(value_error(format!(
            "{name} must be an integer log time in nanoseconds (as in stamp_ns); got {}",
            describe(obj)
        )));
    }
    obj.extract::<u64>().map(Some).map_err(|_| {
        value_error(format!(
            "{name} must be a non-negative integer log time in nanoseconds; got {}",
            describe(obj)
        ))
    })
}

fn i64_array<'py>(py: Python<'py>, v: Vec<i64>) -> Bound<'py, PyAny> {
    PyArray1::from_owned_array(py, Array1::from(v)).into_any()
}

fn bool_array<'py>(py: Python<'py>, v: Vec<bool>) -> Bound<'py, PyAny> {
    PyArray1::from_owned_array(py, Array1::from(v)).into_any()
}

/// Flattens fixed-size rows into one C-ordered buffer.
fn flat<T: Copy, const K: usize>(rows: &[[T; K]]) -> Vec<T> {
    rows.iter().flatten().copied().collect()
}

/// The docstring of `RecordingArrays`.
const RECORDING_ARRAYS_DOC: &str =
    "What read_recording returns: a dict of NumPy arrays (see read_recording for its keys)
that also gives them as pandas tables.

It is a dict (rec[\"t\"], rec.keys(), ...; it pickles as one), with to_dataframe() for the
frames' or the gyro's columns.";

/// The docstring of `RecordingArrays.to_dataframe`.
const TO_DATAFRAME_DOC: &str =
    "The arrays as a pandas DataFrame (pandas is imported here; it is not a dependency:
ImportError without it).

stream: \"frames\" (default), one row per frame with a pose: t_s, stamp_ns, yaw_rad,
pitch_rad, roll_rad, their standard deviations yaw_std_rad, pitch_std_rad, roll_std_rad
(from euler_cov), qw, qx, qy, qz (quaternion), x_mm, y_mm, z_mm (position) and chi2; or
\"gyro\", one row per gyro sample: t_s, stamp_ns, gyro_x_raw, gyro_y_raw, gyro_z_raw (the raw
output, its own units) and invalid. t_s is the same time axis as t and gyro_t.";

/// `gyrocal.RecordingArrays`, a dict subclass. pyo3 cannot subclass dict under abi3 before
/// Python 3.12, so the class is defined in Python, here, and its method calls
/// `recording_dataframe` (Rust) for the work.
pub(crate) fn recording_arrays_class<'py>(m: &Bound<'py, PyModule>) -> PyResult<Bound<'py, PyAny>> {
    let py = m.py();
    let ns = PyDict::new(py);
    ns.set_item("_to_dataframe", wrap_pyfunction!(recording_dataframe, m)?)?;
    ns.set_item("_class_doc", RECORDING_ARRAYS_DOC)?;
    ns.set_item("_method_doc", TO_DATAFRAME_DOC)?;
    py.run(
        c"class RecordingArrays(dict):
    __slots__ = ()
    __module__ = 'gyrocal'
    __doc__ = _class_doc

    def to_dataframe(self, stream='frames'):
        return _to_dataframe(self, stream)

    to_dataframe.__doc__ = _method_doc
",
        Some(&ns),
        None,
    )?;
    ns.get_item("RecordingArrays")?
        .ok_or_else(|| value_error("RecordingArrays was not defined"))
}

/// `RecordingArrays.to_dataframe` (documented there).
#[pyfunction]
fn recording_dataframe<'py>(rec: &Bound<'py, PyAny>, stream: &str) -> PyResult<Bound<'py, PyAny>> {
    let py = rec.py();
    let d = rec
        .cast::<PyDict>()
        .map_err(|_| value_error("to_dataframe needs read_recording's dict"))?;
    let get = |k: &str| {
        d.get_item(k)?
            .ok_or_else(|| value_error(format!("the recording arrays have no key '{k}'")))
    };
    let mut c = crate::tables::Columns::new(py);
    let caller = "RecordingArrays.to_dataframe";
    match stream {
        "frames" => {
            let (_, t) = crate::tables::entry(d, "t", &[])?;
            c.floats("t_s", &t)?;
            c.add("stamp_ns", get("stamp_ns")?)?;
            let (_, e) = crate::tables::entry(d, "euler", &[3])?;
            for (k, name) in ["yaw_rad", "pitch_rad", "roll_rad"].into_iter().enumerate() {
                c.floats(name, &crate::tables::column(&e, 3, k))?;
            }
            let (_, cov) = crate::tables::entry(d, "euler_cov", &[3, 3])?;
            let std = crate::tables::diagonal_std(&cov);
            for (k, name) in ["yaw_std_rad", "pitch_std_rad", "roll_std_rad"]
                .into_iter()
                .enumerate()
            {
                c.floats(name, &std[k])?;
            }
            let (_, q) = crate::tables::entry(d, "quaternion", &[4])?;
            for (k, name) in ["qw", "qx", "qy", "qz"].into_iter().enumerate() {
                c.floats(name, &crate::tables::column(&q, 4, k))?;
            }
            let (_, p) = crate::tables::entry(d, "position", &[3])?;
            for (k, name) in ["x_mm", "y_mm", "z_mm"].into_iter().enumerate() {
                c.floats(name, &crate::tables::column(&p, 3, k))?;
            }
            let (_, chi2) = crate::tables::entry(d, "chi2", &[])?;
            c.floats("chi2", &chi2)?;
        }
        "gyro" => {
            let (_, t) = crate::tables::entry(d, "gyro_t", &[])?;
            c.floats("t_s", &t)?;
            c.add("stamp_ns", get("gyro_stamp_ns")?)?;
            let (_, g) = crate::tables::entry(d, "gyro", &[3])?;
            for (k, name) in ["gyro_x_raw", "gyro_y_raw", "gyro_z_raw"]
                .into_iter()
                .enumerate()
            {
                c.floats(name, &crate::tables::column(&g, 3, k))?;
            }
            c.add("invalid", get("gyro_invalid")?)?;
        }
        other => {
            return Err(value_error(format!(
                "stream must be \"frames\" or \"gyro\"; got {other:?}"
            )));
        }
    }
    c.frame(caller, None)
}

/// The arrays as the dict `read_recording` returns.
fn arrays_to_dict<'py>(
    py: Python<'py>,
    path: &std::path::Path,
    a: RecordingArrays,
) -> PyResult<Bound<'py, PyAny>> {
    let d = PyDict::new(py);
    let f = a.frames;
    let n = f.stamp_ns.len();
    d.set_item("source", a.kind.name())?;
    d.set_item("path", path.display().to_string())?;
    d.set_item("epoch_ns", a.epoch_ns)?;
    d.set_item("stamp_ns", i64_array(py, f.stamp_ns))?;
    d.set_item("t", nd_array(py, &[n], f.t_s)?)?;
    let spots: Vec<f64> = f.spots_mm.iter().flatten().flatten().copied().collect();
    d.set_item("spots", nd_array(py, &[n, 4, 3], spots)?)?;
    let spot_cov: Vec<f64> = f
        .spot_cov_mm2
        .iter()
        .flatten()
        .flatten()
        .flatten()
        .copied()
        .collect();
    d.set_item("spot_cov", nd_array(py, &[n, 4, 3, 3], spot_cov)?)?;
    d.set_item("euler", nd_array(py, &[n, 3], flat(&f.euler_rad))?)?;
    let m3 = |v: &[[[f64; 3]; 3]]| -> Vec<f64> { v.iter().flatten().flatten().copied().collect() };
    d.set_item(
        "euler_cov",
        nd_array(py, &[n, 3, 3], m3(&f.euler_cov_rad2))?,
    )?;
    d.set_item("quaternion", nd_array(py, &[n, 4], flat(&f.quaternion))?)?;
    d.set_item(
        "rotation_cov",
        nd_array(py, &[n, 3, 3], m3(&f.rotation_cov_body_rad2))?,
    )?;
    d.set_item("position", nd_array(py, &[n, 3], flat(&f.position_mm))?)?;
    d.set_item(
        "position_cov",
        nd_array(py, &[n, 3, 3], m3(&f.position_cov_mm2))?,
    )?;
    d.set_item("chi2", nd_array(py, &[n], f.chi2)?)?;
    let (skipped_ns, reasons): (Vec<i64>, Vec<String>) = a.skipped.into_iter().unzip();
    d.set_item("skipped_stamp_ns", i64_array(py, skipped_ns))?;
    d.set_item("skipped_reason", PyList::new(py, reasons)?)?;
    let g = a.gyro.unwrap_or_default();
    let m = g.stamp_ns.len();
    d.set_item(
        "gyro_topic",
        (!g.topic.is_empty()).then_some(g.topic.as_str()),
    )?;
    d.set_item("gyro_stamp_ns", i64_array(py, g.stamp_ns))?;
    d.set_item("gyro_t", nd_array(py, &[m], g.t_s)?)?;
    d.set_item("gyro", nd_array(py, &[m, 3], flat(&g.raw))?)?;
    d.set_item("gyro_invalid", bool_array(py, g.invalid))?;
    d.set_item("summary", crate::convert::to_py(py, &a.summary)?)?;
    // The module's RecordingArrays (set at import): a dict subclass built from the dict.
    py.import("gyrocal._gyrocal")?
        .getattr("RecordingArrays")?
        .call1((d,))
}

/// Reads a recording of the rig, or an attitude result, into NumPy arrays.
///
/// path: an MCAP file (str or os.PathLike), either
/// - a recording of the rig (camera images, a gyro on sensor_msgs/msg/Imu): with `rig` the
///   frames are computed from the images (spot detection, association, triangulation, optimal
///   attitude: what `gyrocal attitude` does), and the gyro is read from the rig's gyro topic;
///   without a rig only the gyro is read (the file's one sensor_msgs/msg/Imu topic);
/// - an attitude result (the MCAP written by `gyrocal attitude`, topics /gyrocal/...): the
///   frames are read back from it (rig and cameras are not needed); it has no gyro.
///
/// rig: None or the rig file (TOML, str or os.PathLike); its cameras' calibration files are
/// used unless `cameras` is given.
/// topics: None (everything that applies), a topic name or a list of them: only these are
/// read (e.g. the gyro's alone, to skip the images); each must be in the file, and the
/// attitude needs every camera's topic.
/// start, end: None or log times (int, ns, the recorder's clock, inclusive): only messages
/// logged within are read.
///
/// Keyword-only:
/// - cameras: None or the rig's cameras (a sequence of Camera, rig order), e.g. calibrated in
///   Python, instead of the rig's calibration files.
/// - epoch_ns: None or the epoch (int, ns) of the times in seconds; default the first frame's
///   stamp, else the first gyro sample's (read an attitude result and its recording with one
///   epoch_ns to put their times on one axis; with a simulation's sim["epoch_ns"], t is on
///   the axis of its motion_t).
/// - progress: None, a callable called as progress(done, total) with the share of the
///   recording's log time processed in permille (total 1000; on the calling thread, about
///   every 50 ms while the images are processed, and once at the end), or True for a tqdm
///   bar (tqdm is optional: without it, a UserWarning and no bar).
///
/// Returns a RecordingArrays, a dict of new arrays (with to_dataframe()). Per frame with a
/// pose (N, in stamp order): stamp_ns (N,)
/// int64 header stamps (ns, camera clock), t (N,) float64 (s, stamp_ns - epoch_ns), spots
/// (N, 4, 3) [A1, A2, B1, B2] in the world frame (mm), spot_cov (N, 4, 3, 3) (mm^2), euler
/// (N, 3) [yaw, pitch, roll] (rad, eq. 2; see euler_to_matrix), euler_cov (N, 3, 3) (rad^2,
/// NaN at gimbal lock), quaternion (N, 4) [w, x, y, z] of the world-to-body matrix,
/// rotation_cov (N, 3, 3) the body-frame rotation error's covariance (rad^2), position (N, 3)
/// the model's origin (mm), position_cov (N, 3, 3) (mm^2), chi2 (N,) of the attitude fit
/// (NaN if not stored). Frames without a pose: skipped_stamp_ns (K,) int64 and
/// skipped_reason (list of K str). The gyro (G samples, stamp order; empty without one):
/// gyro_topic (str or None), gyro_stamp_ns (G,) int64 (ns, gyro clock), gyro_t (G,) float64
/// (s, gyro_stamp_ns - epoch_ns), gyro (G, 3) the raw angular_velocity, gyro_invalid (G,)
/// bool (not finite). Also source ("recording" or "attitude"), path, epoch_ns (int) and
/// summary (the pipeline's frame counts as a dict, or None when it did not run).
///
/// t, euler, euler_cov, gyro_t and gyro go straight into calibrate_gyro. Raises
/// FileNotFoundError for a missing file, ValueError for invalid arguments, an unreadable or
/// malformed file (naming the file, topic and message) or a rig that does not fit. Runs on
/// worker threads without the GIL (the pipeline runs on every core); Ctrl-C raises
/// KeyboardInterrupt within about 50 ms of the frame in hand.
#[pyfunction]
#[pyo3(signature = (path, rig = None, topics = None, start = None, end = None, *, cameras = None, epoch_ns = None, progress = None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn read_recording<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
    rig: Option<&Bound<'py, PyAny>>,
    topics: Option<&Bound<'py, PyAny>>,
    start: Option<&Bound<'py, PyAny>>,
    end: Option<&Bound<'py, PyAny>>,
    cameras: Option<&Bound<'py, PyAny>>,
    #[pyo3(from_py_with = optional_int_i64)] epoch_ns: Option<i64>,
    progress: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let path = path_arg(path, "path")?;
    must_exist(&path, "path")?;
    let rig = match rig.filter(|r| !r.is_none()) {
        None => None,
        Some(r) => {
            let p = path_arg(r, "rig")?;
            must_exist(&p, "rig")?;
            Some(Rig::read(&p).map_err(|e| value_error(e.to_string()))?)
        }
    };
    let cams = match cameras.filter(|c| !c.is_none()) {
        None => None,
        Some(c) => {
            let Some(rig) = &rig else {
                return Err(value_error("cameras needs the rig (rig=...)"));
            };
            let cams = crate::triangulate::read_cameras(c)?;
            if cams.len() != rig.cameras.len() {
                return Err(value_error(format!(
                    "cameras has {} cameras; the rig has {} ({})",
                    cams.len(),
                    rig.cameras.len(),
                    rig.cameras
                        .iter()
                        .map(|c| c.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
            for (i, (cam, rc)) in cams.iter().zip(&rig.cameras).enumerate() {
                if cam.sensor != rc.sensor {
                    return Err(value_error(format!(
                        "cameras[{i}] has a different sensor from the rig's camera {}",
                        rc.id
                    )));
                }
            }
            Some(cams)
        }
    };
    let topics = topic_list(topics)?;
    let start = log_time(start, "start")?;
    let end = log_time(end, "end")?;
    let reporter = Reporter::from_arg(progress, "read_recording", "permille")?;
    let worker_path = path.clone();
    let read = longcall::run(py, reporter, move |counter| {
        let request = ArrayRequest {
            rig: rig.as_ref(),
            cameras: cams.as_deref(),
            topics: topics.as_deref(),
            start_ns: start,
            end_ns: end,
            epoch_ns,
            threads: 0,
        };
        // Reported from the start, so that a read without images (no progress of its own)
        // still ends with one report.
        counter.set(0, 1000);
        read_arrays(&worker_path, &request, &mut |fraction| {
            counter.set((fraction.clamp(0.0, 1.0) * 1000.0).round() as u64, 1000)
        })
    })?;
    let arrays = read.map_err(|e| {
        let text = e.to_string();
        let file = path.display().to_string();
        match e {
            // A topic that is not in the file: name the argument that asked for it.
            ArraysError::Request(_) if text.contains("no topic") => {
                value_error(format!("topics: {text}"))
            }
            ArraysError::Request(_) => value_error(text),
            // Name the file when the message does not.
            _ if text.contains(&file) => value_error(text),
            _ => value_error(format!("{file}: {text}")),
        }
    })?;
    arrays_to_dict(py, &path, arrays)
}
