//! `gyrocal.run`: the whole chain on a recording (`gyrocal_io::run::run`, the command line's
//! `gyrocal run`), cameras to the gyro's uncertainty budget, on a worker thread with progress
//! and Ctrl-C; and `gyrocal.RunResult`, what it returns.

use crate::attitude_series::PyAttitude;
use crate::camera::PyCamera;
use crate::convert::{to_py_dict, value_error};
use crate::gyro::PyGyroCalibration;
use crate::longcall::{self, Counter, Reporter};
use crate::recording::{must_exist, path_arg};
use gyrocal_core::gyro::{GyroFitOptions, GyroModel};
use gyrocal_io::arrays::{ArrayRequest, read_arrays};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::PipelineProgress;
use gyrocal_io::pipeline::output::OutputError;
use gyrocal_io::run::{RunError, RunHook, RunOptions, Stage};
use gyrocal_output::write::WriteError;
use pyo3::exceptions::PyFileExistsError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

/// An error with its sources, as `outer: inner: innermost` (what the command line prints).
pub(crate) fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let part = s.to_string();
        // A transparent wrapper repeats its source's message.
        if !text.ends_with(&part) {
            text.push_str(": ");
            text.push_str(&part);
        }
        source = s.source();
    }
    text
}

/// Progress in percent of the run, by stage: the attitude takes most of a run.
struct Progress<'a> {
    counter: &'a Counter,
}

const TOTAL: u64 = 100;

impl RunHook for Progress<'_> {
    fn stage(&mut self, stage: Stage) {
        let done = match stage {
            Stage::Cameras => 0,
            Stage::SelfCalibration => 5,
            Stage::Attitude => 20,
            Stage::Gyro => 80,
            Stage::Budget => 85,
        };
        self.counter.set(done, TOTAL);
    }

    fn attitude_progress(&mut self, p: &PipelineProgress) {
        self.counter
            .set(20 + (p.fraction.clamp(0.0, 1.0) * 60.0) as u64, TOTAL);
    }
}

/// What the worker returns.
struct Outcome {
    gyro: PyGyroCalibration,
    attitude: PyAttitude,
    cameras: Vec<gyrocal_core::camera::Camera>,
    summary: gyrocal_io::pipeline::PipelineSummary,
    self_calibrated: bool,
    files: gyrocal_io::run::RunFiles,
}

/// The result of run: the attitude of every posed frame, the gyro's calibration with the
/// reference's uncertainty budget, the cameras measured with, the pipeline's counts and the
/// files written.
///
/// - attitude: Attitude (euler, cov and t, s from the first posed frame: the gyro fit's
///   epoch).
/// - gyro: GyroCalibration, with std_reference, std_total, budget, budget_sources and
///   exact_sources.
/// - cameras: dict from camera id to Camera (self-calibrated, or each calibrated on its own
///   with self_calibration=False), the rig's order.
/// - summary: dict of the pipeline's counts (frames, posed, incomplete, decode_errors,
///   unassociated, pose_errors, calibration_images, stray_frames, stray_blobs).
/// - self_calibrated: whether the rig was self-calibrated.
/// - files: dict from role ("cameras", a list; "adjustment", None without self-calibration;
///   "attitude_mcap", "attitude_csv", "gyro") to the paths written, or None when run had no
///   output_dir.
#[pyclass(module = "gyrocal", name = "RunResult", frozen)]
#[derive(Debug)]
pub struct PyRunResult {
    /// The attitude of every posed frame (Attitude: euler, cov, t in s from the first posed
    /// frame).
    #[pyo3(get)]
    attitude: Py<PyAttitude>,
    /// The gyro's calibration with the reference's uncertainty budget (GyroCalibration).
    #[pyo3(get)]
    gyro: Py<PyGyroCalibration>,
    /// The cameras measured with: a dict from camera id to Camera, the rig's order.
    #[pyo3(get)]
    cameras: Py<PyDict>,
    /// The pipeline's counts (dict): frames, posed, incomplete, decode_errors, unassociated,
    /// pose_errors, calibration_images, stray_frames, stray_blobs.
    #[pyo3(get)]
    summary: Py<PyDict>,
    /// Whether the rig was self-calibrated.
    #[pyo3(get)]
    self_calibrated: bool,
    /// The files written (dict: cameras, adjustment, attitude_mcap, attitude_csv, gyro), or
    /// None when run had no output_dir.
    #[pyo3(get)]
    files: Option<Py<PyDict>>,
}

#[pymethods]
impl PyRunResult {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let summary = self.summary.bind(py);
        let posed: u64 = summary.get_item("posed")?.map_or(Ok(0), |v| v.extract())?;
        let frames: u64 = summary.get_item("frames")?.map_or(Ok(0), |v| v.extract())?;
        Ok(format!(
            "RunResult({posed} of {frames} frames posed, {} cameras{}, gyro with {} budget \
             sources; .attitude, .gyro, .cameras, .summary, .files)",
            self.cameras.bind(py).len(),
            if self.self_calibrated {
                " self-calibrated"
            } else {
                " each calibrated on its own"
            },
            self.gyro.bind(py).get().budget_source_count(),
        ))
    }
}

/// The run's error as a Python exception: an existing output is FileExistsError (naming it
/// and force), the rest ValueError with the step, the file and the cause.
fn run_error(e: RunError) -> PyErr {
    let exists = |path: &std::path::Path| {
        PyFileExistsError::new_err(format!(
            "{} already exists; pass force=True to replace it",
            path.display()
        ))
    };
    match &e {
        RunError::Write(WriteError::Exists { path })
        | RunError::Output(OutputError::Write(WriteError::Exists { path })) => exists(path),
        _ => value_error(chain(&e)),
    }
}

/// Runs the whole chain on a recording, as `gyrocal run` does (docs/uncertainty.md): the
/// cameras calibrated from its marker sequence and, by default, the rig self-calibrated from
/// the marker sequence and the spot frames together; the attitude of every frame; the gyro
/// fitted against it; and the optical reference's errors carried into the gyro's parameters
/// (GyroCalibration's std_reference, std_total and budget).
///
/// rig: the rig file (TOML, docs/rig.md; str or os.PathLike), with the markers' survey and
/// beam-angle uncertainties the budget uses.
/// recording: the recording (MCAP) with the marker sequence, the spot images and the gyro.
/// output_dir: None (the results are made in a temporary directory, removed before run
/// returns) or a directory (created if missing) that receives the files `gyrocal run` writes
/// except its plots: <camera id>.json, rig-adjustment.json (with self-calibration),
/// attitude.mcap, attitude.csv and gyro.json (which GyroCalibration.load reads back).
///
/// Keyword-only:
/// - self_calibration: True (default) self-calibrates the rig; False calibrates each camera
///   from its own markers only.
/// - terms, rate_noise_psd, time_offset, max_time_offset: the gyro fit's, as calibrate_gyro
///   takes them.
/// - gyro_range: None or the magnitude (raw units) at which a gyro component is saturated.
/// - force: replace existing files in output_dir (default False: FileExistsError, before any
///   work for gyro.json, and nothing is replaced).
/// - progress: None, a callable called as progress(done, 100) with the percent of the run
///   done, on the calling thread, or True for a tqdm bar.
///
/// Returns a RunResult. Raises FileNotFoundError for a missing rig or recording,
/// FileExistsError for an existing output without force=True, and ValueError naming the step
/// and the file for the rest (a rig file that does not parse, a recording without a marker
/// sequence or gyro topic, a calibration or fit that fails). Warns (RuntimeWarning) when the
/// gyro fit is outside its linear regime, as calibrate_gyro does. Runs on a worker thread
/// without the GIL; Ctrl-C raises KeyboardInterrupt within a frame, leaving every output
/// either as it was or complete.
#[pyfunction]
#[pyo3(signature = (
    rig,
    recording,
    output_dir = None,
    *,
    self_calibration = true,
    terms = None,
    rate_noise_psd = None,
    time_offset = 0.0,
    max_time_offset = None,
    gyro_range = None,
    force = false,
    progress = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn run(
    py: Python<'_>,
    rig: &Bound<'_, PyAny>,
    recording: &Bound<'_, PyAny>,
    output_dir: Option<&Bound<'_, PyAny>>,
    self_calibration: bool,
    terms: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = crate::convert::optional_real)] rate_noise_psd: Option<f64>,
    #[pyo3(from_py_with = crate::convert::real)] time_offset: f64,
    #[pyo3(from_py_with = crate::convert::optional_real)] max_time_offset: Option<f64>,
    #[pyo3(from_py_with = crate::convert::optional_real)] gyro_range: Option<f64>,
    force: bool,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<PyRunResult> {
    let rig_path = path_arg(rig, "rig")?;
    must_exist(&rig_path, "rig")?;
    let recording = path_arg(recording, "recording")?;
    must_exist(&recording, "recording")?;
    let output_dir: Option<PathBuf> = output_dir
        .filter(|o| !o.is_none())
        .map(|o| path_arg(o, "output_dir"))
        .transpose()?;
    crate::gyro::check_fit_args(rate_noise_psd, time_offset, max_time_offset)?;
    if let Some(r) = gyro_range
        && !(r.is_finite() && r > 0.0)
    {
        return Err(value_error(format!(
            "gyro_range is {r}; it must be finite and positive (raw units), or None"
        )));
    }
    let terms = crate::gyro::parse_terms(terms)?;
    let rig = Rig::read(&rig_path).map_err(|e| value_error(chain(&e)))?;
    let reporter = Reporter::from_arg(progress, "run", "%")?;
    let fit = GyroFitOptions {
        terms,
        rate_noise_psd,
        max_time_offset_s: max_time_offset,
        initial: GyroModel {
            time_offset_s: time_offset,
            ..GyroModel::IDEAL
        },
        ..GyroFitOptions::default()
    };
    let keep = output_dir.is_some();
    let ids = rig.camera_ids();
    let work = move |counter: &Counter| -> WorkResult {
        // Without an output directory the files go to a temporary one, removed when it drops.
        let temp;
        let dir = match output_dir {
            Some(d) => d,
            None => {
                temp = tempfile::Builder::new()
                    .prefix("gyrocal-run-")
                    .tempdir()
                    .map_err(|e| {
                        Failure::Message(format!("cannot make a temporary directory: {e}"))
                    })?;
                temp.path().to_owned()
            }
        };
        let options = RunOptions {
            output_dir: dir,
            self_calibration,
            fit,
            gyro_range,
            force,
            live: None,
        };
        let mut hook = Progress { counter };
        let r = gyrocal_io::run::run(&rig, &recording, &options, &mut hook)
            .map_err(|e| Failure::Run(Box::new(e)))?;
        let arrays = read_arrays(
            &r.files.attitude_mcap,
            &ArrayRequest {
                rig: Some(&rig),
                ..ArrayRequest::default()
            },
            &mut |_| {},
        )
        .map_err(|e| {
            Failure::Message(format!(
                "reading back {}: {}",
                r.files.attitude_mcap.display(),
                chain(&e)
            ))
        })?;
        let f = arrays.frames;
        let cov: Vec<f64> = f
            .euler_cov_rad2
            .iter()
            .flat_map(|m| m.iter().flatten().copied())
            .collect();
        counter.set(TOTAL, TOTAL);
        Ok(Outcome {
            gyro: PyGyroCalibration::from_result(&r.result),
            attitude: PyAttitude::from_parts(f.euler_rad, Some(cov), Some(f.t_s)),
            cameras: r.reference.cameras.clone(),
            summary: r.pipeline,
            self_calibrated: r.self_calibration.is_some(),
            files: r.files,
        })
    };
    let o = longcall::run(py, reporter, work)?.map_err(|e| match e {
        Failure::Run(e) => run_error(*e),
        Failure::Message(m) => value_error(m),
    })?;
    if let Some(failure) = o.gyro.outside_linear_regime() {
        // As calibrate_gyro: the result stands, but its uncertainties, the budget's included,
        // do not describe its errors.
        PyErr::warn(
            py,
            &py.get_type::<pyo3::exceptions::PyRuntimeWarning>(),
            &std::ffi::CString::new(format!(
                "run: the gyro fit is outside its linear regime ({failure}; see \
                 GyroCalibration.linearity): its standard deviations do not describe its \
                 errors; record longer or with more motion"
            ))
            .unwrap_or_default(),
            1,
        )?;
    }
    let cameras = PyDict::new(py);
    for (id, c) in ids.iter().zip(&o.cameras) {
        cameras.set_item(
            id,
            Py::new(
                py,
                PyCamera {
                    camera: *c,
                    calibration: None,
                },
            )?,
        )?;
    }
    let files = if keep {
        let d = PyDict::new(py);
        let list = PyList::new(py, &o.files.cameras)?;
        d.set_item("cameras", list)?;
        d.set_item("adjustment", &o.files.adjustment)?;
        d.set_item("attitude_mcap", &o.files.attitude_mcap)?;
        d.set_item("attitude_csv", &o.files.attitude_csv)?;
        d.set_item("gyro", &o.files.gyro)?;
        Some(d.unbind())
    } else {
        None
    };
    Ok(PyRunResult {
        attitude: Py::new(py, o.attitude)?,
        gyro: Py::new(py, o.gyro)?,
        cameras: cameras.unbind(),
        summary: to_py_dict(py, &o.summary)?.unbind(),
        self_calibrated: o.self_calibrated,
        files,
    })
}

/// Why the worker failed.
enum Failure {
    Run(Box<RunError>),
    Message(String),
}

type WorkResult = Result<Outcome, Failure>;
