//! `gyrocal.simulate`: the simulator (`gyrocal_sim::simulate`) writing a recording and the rig
//! it used (`gyrocal_sim::files`), returning the truth as NumPy arrays.

use crate::camera::PyCamera;
use crate::convert::{
    int_u32, int_u64, matrix_to_array, nd_array, optional_real, real, value_error, vector_to_array,
};
use crate::longcall::{self, Reporter};
use crate::recording::{must_exist, path_arg};
use gyrocal_io::files::rig::Rig;
use gyrocal_output::write::WriteError;
use gyrocal_sim::files::{SimulationFiles, simulate_to_files};
use gyrocal_sim::{GyroGrade, GyroOptions, SimError, SimOptions, Truth};
use numpy::PyArray1;
use numpy::ndarray::Array1;
use pyo3::exceptions::PyFileExistsError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

fn grade(name: &str) -> PyResult<GyroGrade> {
    match name {
        "consumer" => Ok(GyroGrade::Consumer),
        "tactical" => Ok(GyroGrade::Tactical),
        "navigation" => Ok(GyroGrade::Navigation),
        _ => Err(value_error(format!(
            "gyro must be None, \"consumer\", \"tactical\" or \"navigation\"; got {name:?}"
        ))),
    }
}

fn positive(v: f64, name: &str, unit: &str) -> PyResult<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(value_error(format!(
            "{name} is {v}; it must be finite and positive ({unit})"
        )))
    }
}

/// The truth as the dict `simulate` returns.
fn truth_to_dict<'py>(
    py: Python<'py>,
    truth: &Truth,
    files: &SimulationFiles,
    epoch_ns: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let s = |p: &std::path::Path| p.display().to_string();
    d.set_item("recording", s(&files.recording))?;
    d.set_item("truth_file", s(&files.truth))?;
    d.set_item("rig", s(&files.rig))?;
    d.set_item(
        "camera_files",
        PyList::new(py, files.cameras.iter().map(|p| s(p)))?,
    )?;
    d.set_item("seed", truth.seed)?;
    d.set_item(
        "camera_ids",
        PyList::new(py, truth.cameras.iter().map(|c| c.id.as_str()))?,
    )?;
    let cams: Vec<PyCamera> = truth
        .cameras
        .iter()
        .map(|c| PyCamera {
            camera: c.camera.camera,
            calibration: None,
        })
        .collect();
    d.set_item("cameras", PyList::new(py, cams)?)?;
    d.set_item("separation", truth.separation_mm)?;
    let f = &truth.frames;
    let n = f.len();
    let ns = |v: u64| i64::try_from(v).unwrap_or(i64::MAX);
    let stamps: Vec<i64> = f.iter().map(|x| ns(x.stamp_ns)).collect();
    d.set_item(
        "stamp_ns",
        PyArray1::from_owned_array(py, Array1::from(stamps)),
    )?;
    // Not "t": read_recording's t counts from the first posed frame by default, this from the
    // recording's first frame, calibration sequence included; one name for two clocks' zeros
    // made the same frame 0.46 s apart.
    d.set_item("epoch_ns", epoch_ns)?;
    d.set_item(
        "motion_t",
        nd_array(py, &[n], f.iter().map(|x| x.t_s).collect())?,
    )?;
    let rows = |get: &dyn Fn(&gyrocal_sim::SpotFrameTruth) -> [f64; 3]| -> Vec<f64> {
        f.iter().flat_map(get).collect()
    };
    d.set_item("euler", nd_array(py, &[n, 3], rows(&|x| x.angles_rad))?)?;
    d.set_item(
        "rate_body",
        nd_array(py, &[n, 3], rows(&|x| x.rate_body_rad_s))?,
    )?;
    d.set_item("position", nd_array(py, &[n, 3], rows(&|x| x.position_mm))?)?;
    let spots: Vec<f64> = f.iter().flat_map(|x| x.spots_mm).flatten().collect();
    d.set_item("spots", nd_array(py, &[n, 4, 3], spots)?)?;
    let on: Vec<bool> = f.iter().flat_map(|x| x.on_screen).collect();
    let on = numpy::ndarray::Array2::from_shape_vec((n, 4), on)
        .map_err(|e| value_error(format!("internal shape error: {e}")))?;
    d.set_item("on_screen", numpy::PyArray2::from_owned_array(py, on))?;
    let c = &truth.calibration_frames;
    let m = c.len();
    let marker_stamps: Vec<i64> = c.iter().map(|x| ns(x.stamp_ns)).collect();
    d.set_item(
        "marker_stamp_ns",
        PyArray1::from_owned_array(py, Array1::from(marker_stamps)),
    )?;
    let ids: Vec<i64> = c.iter().map(|x| i64::from(x.marker_id)).collect();
    d.set_item(
        "marker_id",
        PyArray1::from_owned_array(py, Array1::from(ids)),
    )?;
    let world: Vec<f64> = c.iter().flat_map(|x| x.marker_mm).collect();
    d.set_item("marker_world", nd_array(py, &[m, 3], world)?)?;
    let pixels = PyDict::new(py);
    for cam in &truth.cameras {
        let px: Vec<f64> = c
            .iter()
            .flat_map(|x| x.pixels.get(&cam.id).copied().unwrap_or([f64::NAN; 2]))
            .collect();
        pixels.set_item(&cam.id, nd_array(py, &[m, 2], px)?)?;
    }
    d.set_item("marker_pixels", pixels)?;
    match (&truth.gyro, truth.gyro_samples()) {
        (Some(g), Some(stream)) => {
            let o = &g.options;
            let gd = PyDict::new(py);
            gd.set_item("topic", &g.topic)?;
            gd.set_item("K", matrix_to_array(py, &o.k))?;
            gd.set_item("bias", vector_to_array(py, &o.bias))?;
            gd.set_item("G", matrix_to_array(py, &o.g_sensitivity))?;
            gd.set_item("time_offset", o.clock_offset_s)?;
            gd.set_item("rate_hz", o.rate_hz)?;
            gd.set_item("arw", o.arw_rad_sqrt_s)?;
            gd.set_item("bias_instability", o.bias_instability_rad_s)?;
            gd.set_item("bias_correlation", o.bias_correlation_s)?;
            gd.set_item("rrw", o.rrw_rad_s_sqrt_s)?;
            gd.set_item("lsb", o.lsb)?;
            gd.set_item("range", o.range)?;
            gd.set_item("gravity", o.gravity)?;
            let samples: Vec<gyrocal_sim::GyroSample> = py.detach(move || stream.collect());
            let k = samples.len();
            let st: Vec<i64> = samples.iter().map(|x| ns(x.stamp_ns)).collect();
            gd.set_item("stamp_ns", PyArray1::from_owned_array(py, Array1::from(st)))?;
            let rate: Vec<f64> = samples.iter().flat_map(|x| x.rate_body).collect();
            gd.set_item("rate_body", nd_array(py, &[k, 3], rate)?)?;
            let ideal: Vec<f64> = samples.iter().flat_map(|x| x.ideal).collect();
            gd.set_item("ideal", nd_array(py, &[k, 3], ideal)?)?;
            d.set_item("gyro", gd)?;
        }
        _ => d.set_item("gyro", py.None())?,
    }
    Ok(d)
}

/// Simulates the rig and writes a recording of it, returning the truth.
///
/// The simulator renders the cameras' images of a calibration sequence (one lit marker per
/// frame) and then of the moving model's four laser spots, with shot and read noise, into an
/// MCAP recording (ROS 2 sensor_msgs/msg/Image; the gyro, if any, on sensor_msgs/msg/Imu), as
/// `gyrocal simulate` does (docs/simulator.md). Beside `path` (say run.mcap) it writes the
/// truth (run.truth.json), the rig it used (run.rig.toml) and its true cameras
/// (run.<camera id>.json), so that read_recording(path, rig=...) processes it like a real
/// recording.
///
/// path: the recording to write (str or os.PathLike, conventionally *.mcap).
///
/// Keyword-only:
/// - duration: length of the spot sequence (s, default 10), after the calibration sequence.
/// - rate: camera frame rate (Hz, default 200).
/// - seed: seed of the motion, the noise and the drawn gyro errors (int, default 1).
/// - gyro: None (default, no gyro), "consumer", "tactical" or "navigation": a gyro of that
///   grade with its errors (K, bias, G) drawn for the seed, its noise, quantisation and range.
/// - gyro_rate: its sample rate (Hz; default the preset's 400).
/// - gyro_clock_offset: its clock offset (s, added to a gyro stamp to give camera time;
///   default 0.0123).
/// - bin: bin the paper rig's pixels bin x bin (int, default 1): smaller images over the same
///   field of view, faster to simulate and to process.
/// - rig: None (the paper's rig) or a rig file (TOML) whose cameras have calibration files
///   (their true models); bin must then be 1.
/// - noise: render shot and read noise (default True).
/// - frames_per_marker: frames each calibration marker stays lit (default 1; 0: no
///   calibration sequence).
/// - spot_sigma_mm, spot_electrons: a laser spot's size on its screen (mm) and its signal in
///   an image (electrons); default the simulator's (15 mm, 75 000 e-).
/// - What real spots do (docs/simulator.md; the defaults render clean spots in a dark room):
///   speckle_contrast (0: smooth; 0.2 to 0.6 on a matte screen) and speckle_grain_px (px,
///   default 1), or speckle_f_number (the lens' working f-number, which gives each camera's
///   contrast and grain on its pixels) with laser_wavelength_nm (default 650);
///   speckle_per_frame (a new pattern every frame, as a rotating diffuser gives; default one
///   fixed to each camera's view of its screen); background_ramp_dn (a background rising this
///   much across each image, DN); room_light_dn (a lit room: an ambient quarter of it and
///   three lamps' glows peaking at up to it, DN); ghost_fraction (each spot's lens ghost, this
///   fraction of its light) and ghost_blur (its size over the spot's, default 1.5); blooming
///   (a CCD's: charge beyond a pixel's full well spills along its column; the rig written
///   says blooming = true); beam_footprint (spots as the beams' oblique footprints).
/// - overwrite: replace existing files (default False).
/// - progress: None, a callable called as progress(done, total) with the frames written and
///   the frames in all (on the calling thread, about every 50 ms while it runs, and once at
///   the end), or True for a tqdm bar (tqdm is optional: without it, a UserWarning and no
///   bar).
///
/// Returns a dict. Files: recording, truth_file, rig, camera_files (str paths). The rig:
/// seed, camera_ids (list of str), cameras (list of the true Camera), separation (the beams'
/// separation, mm), epoch_ns (int, the stamp of the recording's first frame, the calibration
/// sequence's). Per spot frame (N): stamp_ns (N,) int64 header stamps (ns, camera clock),
/// motion_t (N,) the motion's time (s, stamp_ns - epoch_ns: read_recording(...,
/// epoch_ns=sim["epoch_ns"]) puts its t on this axis), euler (N, 3) the true [yaw, pitch, roll]
/// (rad, eq. 2), rate_body (N, 3) the true body rate (rad/s, body axes), position (N, 3) the
/// model's origin (mm), spots (N, 4, 3) the true [A1, A2, B1, B2] on the screens' planes (mm),
/// on_screen (N, 4) bool. Per calibration frame (M): marker_stamp_ns (M,) int64, marker_id
/// (M,) int64, marker_world (M, 3) the lit marker (mm), marker_pixels {camera id: (M, 2) its
/// ideal pixel, NaN where the camera does not see it}. gyro: None, or a dict of the simulated
/// gyro: topic, K (3, 3), bias (3,), G (3, 3) (the error model of calibrate_gyro, in rad/s,
/// rad/s per rad/s and rad/s per m/s^2), time_offset (s), rate_hz, arw (rad/sqrt(s)),
/// bias_instability (rad/s), bias_correlation (s), rrw (rad/s/sqrt(s)), lsb, range (rad/s),
/// gravity (m/s^2), and per sample (S): stamp_ns (S,) int64 (gyro clock), rate_body (S, 3)
/// the true rate it measures, ideal (S, 3) its noise-free output.
///
/// Match frames with read_recording's by stamp_ns. Raises FileExistsError naming an existing
/// file unless overwrite (before simulating), ValueError for invalid options (naming them).
/// Runs on a worker thread without the GIL; Ctrl-C raises KeyboardInterrupt within about
/// 50 ms of the frame being rendered, and the files not yet in place are not written (an
/// interrupted run leaves no recording behind).
#[pyfunction]
#[pyo3(signature = (
    path,
    *,
    duration = 10.0,
    rate = 200.0,
    seed = 1,
    gyro = None,
    gyro_rate = None,
    gyro_clock_offset = None,
    bin = 1,
    rig = None,
    noise = true,
    frames_per_marker = 1,
    spot_sigma_mm = None,
    spot_electrons = None,
    speckle_contrast = 0.0,
    speckle_grain_px = 1.0,
    speckle_f_number = None,
    laser_wavelength_nm = None,
    speckle_per_frame = false,
    background_ramp_dn = 0.0,
    room_light_dn = 0.0,
    ghost_fraction = 0.0,
    ghost_blur = 1.5,
    blooming = false,
    beam_footprint = false,
    overwrite = false,
    progress = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn simulate<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = real)] duration: f64,
    #[pyo3(from_py_with = real)] rate: f64,
    #[pyo3(from_py_with = int_u64)] seed: u64,
    gyro: Option<&str>,
    #[pyo3(from_py_with = optional_real)] gyro_rate: Option<f64>,
    #[pyo3(from_py_with = optional_real)] gyro_clock_offset: Option<f64>,
    #[pyo3(from_py_with = int_u32)] bin: u32,
    rig: Option<&Bound<'py, PyAny>>,
    noise: bool,
    #[pyo3(from_py_with = int_u32)] frames_per_marker: u32,
    #[pyo3(from_py_with = optional_real)] spot_sigma_mm: Option<f64>,
    #[pyo3(from_py_with = optional_real)] spot_electrons: Option<f64>,
    #[pyo3(from_py_with = real)] speckle_contrast: f64,
    #[pyo3(from_py_with = real)] speckle_grain_px: f64,
    #[pyo3(from_py_with = optional_real)] speckle_f_number: Option<f64>,
    #[pyo3(from_py_with = optional_real)] laser_wavelength_nm: Option<f64>,
    speckle_per_frame: bool,
    #[pyo3(from_py_with = real)] background_ramp_dn: f64,
    #[pyo3(from_py_with = real)] room_light_dn: f64,
    #[pyo3(from_py_with = real)] ghost_fraction: f64,
    #[pyo3(from_py_with = real)] ghost_blur: f64,
    blooming: bool,
    beam_footprint: bool,
    overwrite: bool,
    progress: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let path = path_arg(path, "path")?;
    let duration = positive(duration, "duration", "s")?;
    let rate = positive(rate, "rate", "Hz")?;
    if bin == 0 {
        return Err(value_error("bin is 0; it must be 1 or more"));
    }
    let rig = match rig.filter(|r| !r.is_none()) {
        None => Rig::paper_binned(bin),
        Some(r) => {
            if bin != 1 {
                return Err(value_error(
                    "bin applies to the paper's rig only (rig=None)",
                ));
            }
            let p = path_arg(r, "rig")?;
            must_exist(&p, "rig")?;
            Rig::read(&p).map_err(|e| value_error(e.to_string()))?
        }
    };
    let gyro = match gyro {
        None => {
            if gyro_rate.is_some() || gyro_clock_offset.is_some() {
                return Err(value_error(
                    "gyro_rate and gyro_clock_offset need a gyro (gyro=\"tactical\", ...)",
                ));
            }
            None
        }
        Some(name) => {
            let preset = GyroOptions::preset_drawn(grade(name)?, seed);
            let rate_hz = match gyro_rate {
                Some(r) => positive(r, "gyro_rate", "Hz")?,
                None => preset.rate_hz,
            };
            let clock_offset_s = match gyro_clock_offset {
                Some(o) if !o.is_finite() => {
                    return Err(value_error(format!(
                        "gyro_clock_offset is {o}; it must be finite (s)"
                    )));
                }
                Some(o) => o,
                None => preset.clock_offset_s,
            };
            Some(GyroOptions {
                rate_hz,
                clock_offset_s,
                ..preset
            })
        }
    };
    // As `gyrocal simulate`'s flags: a lens' f-number gives the speckle instead of a contrast
    // and grain, and the wavelength is its.
    if speckle_f_number.is_some() && (speckle_contrast != 0.0 || speckle_grain_px != 1.0) {
        return Err(value_error(
            "speckle_f_number gives the speckle from the lens: leave speckle_contrast and \
             speckle_grain_px at their defaults",
        ));
    }
    if laser_wavelength_nm.is_some() && speckle_f_number.is_none() {
        return Err(value_error(
            "laser_wavelength_nm is for speckle_f_number: give the lens' f-number too",
        ));
    }
    let d = SimOptions::default();
    let options = SimOptions {
        seed,
        duration_s: duration,
        rate_hz: rate,
        frames_per_marker,
        noise,
        gyro,
        spot_sigma_mm: spot_sigma_mm.unwrap_or(d.spot_sigma_mm),
        spot_electrons: spot_electrons.unwrap_or(d.spot_electrons),
        speckle_contrast,
        speckle_grain_px,
        speckle_f_number,
        laser_wavelength_nm: laser_wavelength_nm.unwrap_or(d.laser_wavelength_nm),
        speckle_per_frame,
        background_ramp_dn,
        room_light_dn,
        ghost_fraction,
        ghost_blur,
        blooming,
        beam_footprint,
        ..d
    };
    let files = SimulationFiles::new(&rig, &path, None);
    let reporter = Reporter::from_arg(progress, "simulate", "frame")?;
    let worker_files = files.clone();
    let truth = longcall::run(py, reporter, move |counter| {
        simulate_to_files(&rig, &options, &worker_files, overwrite, &mut |p| {
            counter.set(p.frames_done, p.frames_total)
        })
    })?
    .map_err(|e| match e {
        SimError::Write(WriteError::Exists { path }) => PyFileExistsError::new_err(format!(
            "{} already exists; pass overwrite=True to replace it",
            path.display()
        )),
        // The paper's rig binned too far has no pixels left: name the argument.
        SimError::Rig(msg) if bin != 1 => {
            value_error(format!("bin = {bin} does not fit the paper's rig: {msg}"))
        }
        other => value_error(other.to_string()),
    })?;
    truth_to_dict(py, &truth, &files, options.start_time_ns)
}
