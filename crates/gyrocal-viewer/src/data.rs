//! What the viewer shows, read from the files the command line writes: an attitude result
//! (`gyrocal attitude`, `gyrocal run`, `gyrocal demo --keep`), the recording it came from, the
//! rig and the cameras.
//!
//! The file given is classified by its topics; its companions are found beside it (the same
//! directory) unless named: the other MCAP file (a recording for an attitude result, an
//! attitude result for a recording), a `*.rig.toml` (or `rig.toml`) and `<camera id>.json`
//! calibrated cameras. Loading runs on a background thread ([`spawn_loader`]) and sends its
//! stages as they finish, the first pose first, so that the window shows the first frame while
//! the series load; images and the spots of a frame are read on demand through the MCAP index
//! ([`crate::frames`]).

use crate::decimate::Series;
use gyrocal_core::camera::Camera;
use gyrocal_core::gyro::{AttitudeSample, GyroFitOptions, GyroSample, residuals};
use gyrocal_io::CameraFile;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::file::{ReportRecord, read_gyro_report};
use gyrocal_io::gyro::rates::reference_rates;
use gyrocal_io::gyro::{AllanReport, GyroResult, fit_gyro, read_attitude, read_gyro};
use gyrocal_io::pipeline::markers::{CameraMarkers, calibrate_cameras, marker_observations};
use gyrocal_io::pipeline::output::{
    ATTITUDE_TOPIC, AttitudeWriter, POSE_COVARIANCE_TOPIC, SKIPPED_TOPIC, attitude_message,
};
use gyrocal_io::pipeline::{PipelineOptions, process_recording};
use gyrocal_mcap::results::{Attitude, ResultMessage};
use gyrocal_mcap::{MessageFilter, Recording};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, channel};

/// The files to open: the one given and, optionally, its companions named explicitly.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Inputs {
    /// The file given (an attitude result or a recording, MCAP).
    pub file: PathBuf,
    /// The rig (TOML), if named.
    pub rig: Option<PathBuf>,
    /// The recording, if named.
    pub recording: Option<PathBuf>,
    /// The attitude result, if named.
    pub attitude: Option<PathBuf>,
}

impl Inputs {
    /// Inputs with only the file given.
    pub fn file(path: impl Into<PathBuf>) -> Self {
        Inputs {
            file: path.into(),
            ..Inputs::default()
        }
    }
}

/// The files found: what each role is played by.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Sources {
    /// The attitude result (MCAP).
    pub attitude: Option<PathBuf>,
    /// The recording (images, gyro; MCAP).
    pub recording: Option<PathBuf>,
    /// The rig (TOML).
    pub rig: Option<PathBuf>,
}

/// What an MCAP file holds, as far as the viewer cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// An attitude result: gyrocal's `/gyrocal/...` topics.
    Attitude,
    /// A recording: camera images and/or IMU samples.
    Recording,
}

/// The topics of an MCAP file with their schema names.
fn topics(path: &Path) -> Result<Vec<(String, String)>, String> {
    let rec = Recording::open(path).map_err(|e| e.to_string())?;
    Ok(match rec.channels() {
        Some(ch) => ch
            .iter()
            .map(|c| (c.topic.clone(), c.schema_name().to_owned()))
            .collect(),
        None => rec
            .summary()
            .map_err(|e| e.to_string())?
            .topics
            .into_iter()
            .map(|t| (t.topic, t.schema_name))
            .collect(),
    })
}

/// Classifies an MCAP file by its topics.
pub fn classify(path: &Path) -> Result<FileKind, String> {
    let topics = topics(path)?;
    if topics
        .iter()
        .any(|(t, _)| t == ATTITUDE_TOPIC || t == POSE_COVARIANCE_TOPIC)
    {
        return Ok(FileKind::Attitude);
    }
    let media = [
        "sensor_msgs/msg/Image",
        "sensor_msgs/msg/CompressedImage",
        "sensor_msgs/msg/Imu",
        "foxglove.RawImage",
        "foxglove.CompressedImage",
    ];
    if topics.iter().any(|(_, s)| media.contains(&s.as_str())) {
        return Ok(FileKind::Recording);
    }
    let listed: Vec<&str> = topics.iter().map(|(t, _)| t.as_str()).collect();
    Err(format!(
        "{}: neither an attitude result (no {ATTITUDE_TOPIC} or {POSE_COVARIANCE_TOPIC}) nor a \
         recording (no camera images or IMU samples); topics: {}",
        path.display(),
        if listed.is_empty() {
            "none".to_owned()
        } else {
            listed.join(", ")
        }
    ))
}

/// The part of a file name before its first dot (`demo.attitude.mcap` -> `demo`).
fn stem_prefix(p: &Path) -> String {
    let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
    name.unwrap_or_default()
        .split('.')
        .next()
        .unwrap_or_default()
        .to_owned()
}

/// Files in `dir` whose names end with `suffix`, sorted; those sharing `like`'s name prefix
/// first.
fn candidates(dir: &Path, suffix: &str, like: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.to_string_lossy().ends_with(suffix) && p != like)
        .collect();
    let prefix = stem_prefix(like);
    out.sort_by_key(|p| (stem_prefix(p) != prefix, p.clone()));
    out
}

fn dir_of(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
        _ => PathBuf::from("."),
    }
}

/// Finds the companions of `inputs.file` that were not named.
pub fn discover(inputs: &Inputs) -> Result<Sources, String> {
    let kind = classify(&inputs.file)?;
    let dir = dir_of(&inputs.file);
    let mut s = Sources {
        rig: inputs.rig.clone(),
        recording: inputs.recording.clone(),
        attitude: inputs.attitude.clone(),
    };
    let (mine, other) = match kind {
        FileKind::Attitude => (&mut s.attitude, FileKind::Recording),
        FileKind::Recording => (&mut s.recording, FileKind::Attitude),
    };
    if mine.is_none() {
        *mine = Some(inputs.file.clone());
    }
    let missing = match other {
        FileKind::Attitude => s.attitude.is_none(),
        FileKind::Recording => s.recording.is_none(),
    };
    if missing {
        let found = candidates(&dir, ".mcap", &inputs.file)
            .into_iter()
            .find(|p| classify(p).is_ok_and(|k| k == other));
        match other {
            FileKind::Attitude => s.attitude = found,
            FileKind::Recording => s.recording = found,
        }
    }
    if s.rig.is_none() {
        s.rig = candidates(&dir, ".rig.toml", &inputs.file)
            .into_iter()
            .next()
            .or_else(|| Some(dir.join("rig.toml")).filter(|p| p.is_file()));
    }
    Ok(s)
}

/// A camera as the viewer draws it.
#[derive(Debug, Clone)]
pub struct ViewCamera {
    /// Its id.
    pub id: String,
    /// Its image topic.
    pub topic: String,
    /// Which screen it watches (1 or 2).
    pub screen: u8,
    /// Image size (pixels).
    pub size: [u32; 2],
    /// The model used for frusta and reprojection: the calibrated camera file beside the data
    /// if there is one, else the rig's (for a simulation, the true camera).
    pub model: Option<Camera>,
    /// Where the model came from.
    pub model_source: String,
    /// The calibration record (residuals and their statistics), if the camera file has one.
    pub calibration: Option<gyrocal_io::CalibrationRecord>,
}

/// The rig and its cameras.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The rig.
    pub rig: Rig,
    /// Its cameras, rig order.
    pub cameras: Vec<ViewCamera>,
}

fn load_scene(rig_path: &Path, near: &Path, notes: &mut Vec<String>) -> Result<Scene, String> {
    let rig = Rig::read(rig_path).map_err(|e| e.to_string())?;
    let dir = dir_of(near);
    let cameras = rig
        .cameras
        .iter()
        .map(|c| {
            let file = dir.join(format!("{}.json", c.id));
            let (model, model_source, calibration) = match CameraFile::read(&file) {
                Ok(f) => (Some(f.camera), file.display().to_string(), f.calibration),
                Err(e) => {
                    if file.exists() {
                        notes.push(e.to_string());
                    }
                    (c.model, format!("rig {}", rig_path.display()), None)
                }
            };
            ViewCamera {
                id: c.id.clone(),
                topic: c.topic.clone(),
                screen: match c.watches {
                    gyrocal_io::files::rig::ScreenId::Screen1 => 1,
                    gyrocal_io::files::rig::ScreenId::Screen2 => 2,
                },
                size: [c.sensor.width, c.sensor.height],
                model,
                model_source,
                calibration,
            }
        })
        .collect();
    Ok(Scene { rig, cameras })
}

/// The attitude series: per posed frame, channels [`ch`]. Times in seconds from the epoch.
#[derive(Debug, Clone)]
pub struct AttitudeTrack {
    /// The series.
    pub series: Series,
    /// Times (s) of the frames without a pose.
    pub skipped: Vec<f64>,
}

/// Channel indices of [`AttitudeTrack::series`].
pub mod ch {
    /// Yaw, pitch, roll (deg).
    pub const ANGLES: [usize; 3] = [0, 1, 2];
    /// Angle minus one standard deviation (deg), per angle.
    pub const LOWER: [usize; 3] = [3, 5, 7];
    /// Angle plus one standard deviation (deg), per angle.
    pub const UPPER: [usize; 3] = [4, 6, 8];
    /// The model's origin x, y, z (mm).
    pub const POSITION: [usize; 3] = [9, 10, 11];
    /// The beams' separation (mm).
    pub const SEPARATION: usize = 12;
    /// Number of channels.
    pub const COUNT: usize = 13;
}

/// The pose of one frame, from the attitude track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseAt {
    /// Frame time (s).
    pub t: f64,
    /// Yaw, pitch, roll (rad).
    pub angles: [f64; 3],
    /// Origin (mm).
    pub origin: [f64; 3],
    /// The beams' separation (mm; NaN if not known).
    pub separation_mm: f64,
}

impl AttitudeTrack {
    /// The pose of frame `i`.
    pub fn pose(&self, i: usize) -> Option<PoseAt> {
        let s = &self.series;
        if i >= s.len() {
            return None;
        }
        let v = |c: usize| f64::from(s.values(c)[i]);
        Some(PoseAt {
            t: s.times()[i],
            angles: ch::ANGLES.map(|c| v(c).to_radians()),
            origin: ch::POSITION.map(v),
            separation_mm: v(ch::SEPARATION),
        })
    }

    /// The pose of the last frame at or before `t`.
    pub fn pose_at(&self, t: f64) -> Option<PoseAt> {
        self.pose(self.series.index_at(t))
    }
}

/// Appends one frame's `gyrocal.Attitude` at time `t` (s) to the attitude track's series.
fn push_attitude(times: &mut Vec<f64>, channels: &mut [Vec<f32>], t: f64, a: &Attitude) {
    times.push(t);
    let deg = 1.0 / 3600.0;
    let stds = [a.yaw_std_arcsec, a.pitch_std_arcsec, a.roll_std_arcsec];
    let angles = [a.yaw_deg, a.pitch_deg, a.roll_deg];
    for k in 0..3 {
        channels[ch::ANGLES[k]].push(angles[k] as f32);
        let s = stds[k].map_or(f64::NAN, |s| s * deg);
        channels[ch::LOWER[k]].push((angles[k] - s) as f32);
        channels[ch::UPPER[k]].push((angles[k] + s) as f32);
    }
    for (k, v) in [a.x_mm, a.y_mm, a.z_mm].into_iter().enumerate() {
        channels[ch::POSITION[k]].push(v as f32);
    }
    channels[ch::SEPARATION].push(a.separation_mm as f32);
}

/// Reads the attitude track; `progress` gets the fraction of the file's time span read.
pub fn read_attitude_track(
    path: &Path,
    t0_ns: i128,
    progress: &mut dyn FnMut(f32),
) -> Result<AttitudeTrack, String> {
    let rec = Recording::open(path).map_err(|e| e.to_string())?;
    let summary = rec.summary().map_err(|e| e.to_string())?;
    let (start, end) = (
        summary.start_time.unwrap_or(0),
        summary.end_time.unwrap_or(0),
    );
    let span = (end.saturating_sub(start)).max(1) as f64;
    let has_skipped = summary.topics.iter().any(|t| t.topic == SKIPPED_TOPIC);
    let topics: Vec<&str> = if has_skipped {
        vec![ATTITUDE_TOPIC, SKIPPED_TOPIC]
    } else {
        vec![ATTITUDE_TOPIC]
    };
    let count = summary
        .topics
        .iter()
        .find(|t| t.topic == ATTITUDE_TOPIC)
        .map_or(0, |t| t.message_count as usize);
    let mut times = Vec::with_capacity(count);
    let mut channels: Vec<Vec<f32>> = (0..ch::COUNT).map(|_| Vec::with_capacity(count)).collect();
    let mut skipped = Vec::new();
    let sec = |log: u64| (i128::from(log) - t0_ns) as f64 * 1e-9;
    for (n, msg) in rec
        .messages(&MessageFilter::all().topics(topics))
        .map_err(|e| e.to_string())?
        .enumerate()
    {
        let msg = msg.map_err(|e| e.to_string())?;
        if n % 4096 == 0 {
            progress((msg.log_time.saturating_sub(start)) as f32 / span as f32);
        }
        if msg.topic() == SKIPPED_TOPIC {
            skipped.push(sec(msg.log_time));
            continue;
        }
        let a = Attitude::decode_message(&msg.data).map_err(|e| {
            format!(
                "{}: {ATTITUDE_TOPIC} message {} (log time {} ns): {e}",
                path.display(),
                msg.index,
                msg.log_time
            )
        })?;
        push_attitude(&mut times, &mut channels, sec(msg.log_time), &a);
    }
    if times.is_empty() {
        return Err(format!(
            "{}: no {ATTITUDE_TOPIC} messages (no frame has a pose)",
            path.display()
        ));
    }
    Ok(AttitudeTrack {
        series: Series::new(times, channels),
        skipped,
    })
}

/// The first frame's pose, read through the index without loading the series: what the window
/// shows before the rest has loaded.
pub fn read_first_pose(path: &Path) -> Result<(i128, PoseAt), String> {
    let rec = Recording::open(path).map_err(|e| e.to_string())?;
    let first = rec
        .messages(&MessageFilter::all().topic(ATTITUDE_TOPIC))
        .map_err(|e| e.to_string())?
        .next()
        .ok_or_else(|| format!("{}: no {ATTITUDE_TOPIC} messages", path.display()))?
        .map_err(|e| e.to_string())?;
    let a = Attitude::decode_message(&first.data)
        .map_err(|e| format!("{}: {ATTITUDE_TOPIC} message 0: {e}", path.display()))?;
    Ok((
        i128::from(first.log_time),
        PoseAt {
            t: 0.0,
            angles: [a.yaw_deg, a.pitch_deg, a.roll_deg].map(f64::to_radians),
            origin: [a.x_mm, a.y_mm, a.z_mm],
            separation_mm: a.separation_mm,
        },
    ))
}

/// The gyro series and what the fit made of it.
#[derive(Debug, Clone)]
pub struct GyroTrack {
    /// Raw output per axis (deg/s if the gyro reports rad/s), gyro clock shifted by the fitted
    /// offset once known; times (s) from the epoch.
    pub raw: Series,
    /// The reference rate from the attitude (deg/s) per axis.
    pub reference: Option<Series>,
}

/// The gyro fit and the series made from it.
#[derive(Debug, Clone)]
pub struct FitTrack {
    /// The result (fit, report, Allan deviation).
    pub result: GyroResult,
    /// Residual angle per attitude interval (arcsec) per axis.
    pub residuals: Series,
}

impl FitTrack {
    /// The Allan deviation, if the run was long enough for one.
    pub fn allan(&self) -> Option<&AllanReport> {
        self.result.allan.as_ref()
    }
}

/// The gyro report beside the attitude result (`gyro.json` of `gyrocal run`, or
/// `<name>.gyro.json`), with its uncertainty budget when the reference's was made.
#[derive(Debug, Clone)]
pub struct ReportTrack {
    /// The file.
    pub path: PathBuf,
    /// Its report.
    pub report: ReportRecord,
    /// The calibration certificate's conclusions beside it (`certificate.json`), if any.
    pub certificate: Option<gyrocal_certificate::Summary>,
}

/// The gyro report beside `attitude`: `gyro.json` in its directory, else a `*.gyro.json`
/// (those sharing its name's prefix first).
pub fn gyro_report_beside(attitude: &Path) -> Option<PathBuf> {
    let dir = dir_of(attitude);
    Some(dir.join("gyro.json"))
        .filter(|p| p.is_file())
        .or_else(|| candidates(&dir, ".gyro.json", attitude).into_iter().next())
}

/// A stage of loading finished (or failed), as sent by [`spawn_loader`].
#[derive(Debug)]
pub enum LoadEvent {
    /// Progress of the current stage (0 to 1).
    Progress {
        /// The stage's name.
        stage: &'static str,
        /// Fraction done.
        fraction: f32,
    },
    /// The files found, the rig and the first pose: enough to draw the first frame.
    Opened(Box<Opened>),
    /// The attitude series.
    Attitude(Box<AttitudeTrack>),
    /// The gyro series.
    Gyro(Box<GyroTrack>),
    /// The gyro fit.
    Fit(Box<FitTrack>),
    /// The gyro report written beside the attitude result.
    Report(Box<ReportTrack>),
    /// The cameras' calibration observations (marker centroids), rig order.
    Calibration(Vec<CameraMarkers>),
    /// The attitude measured from the recording by the viewer itself (no result beside it):
    /// the file, in a temporary directory that lives as long as its handle.
    Measured {
        /// The attitude result written.
        attitude: PathBuf,
        /// Its directory, removed when the last handle goes.
        dir: std::sync::Arc<tempfile::TempDir>,
    },
    /// Something that could not be loaded (the rest goes on).
    Problem(String),
    /// The file itself could not be opened: nothing to show.
    Failed(String),
    /// Everything is loaded.
    Done,
}

/// What is known once the files are open.
#[derive(Debug, Clone)]
pub struct Opened {
    /// The files.
    pub sources: Sources,
    /// The epoch (ns on the log clock): the first attitude frame, else the recording's start.
    pub t0_ns: i128,
    /// Time span (s from the epoch).
    pub span: (f64, f64),
    /// The rig and cameras, if a rig was found.
    pub scene: Option<Scene>,
    /// The first pose.
    pub first_pose: Option<PoseAt>,
    /// Notes (files skipped and why).
    pub notes: Vec<String>,
}

/// Starts loading `inputs` on a background thread; events arrive on the receiver in order.
/// `repaint` is called after each event so that the window wakes up.
pub fn spawn_loader(inputs: Inputs, repaint: impl Fn() + Send + 'static) -> Receiver<LoadEvent> {
    let (tx, rx) = channel();
    std::thread::Builder::new()
        .name("gyrocal-viewer-loader".into())
        .spawn(move || {
            let send = |e: LoadEvent| {
                let ok = tx.send(e).is_ok();
                repaint();
                ok
            };
            load(&inputs, &send);
            send(LoadEvent::Done);
        })
        .expect("spawning the loader thread");
    rx
}

fn span_of(path: &Path) -> Result<(u64, u64), String> {
    let rec = Recording::open(path).map_err(|e| e.to_string())?;
    let s = rec.summary().map_err(|e| e.to_string())?;
    Ok((s.start_time.unwrap_or(0), s.end_time.unwrap_or(0)))
}

/// How often the attitude measured so far is sent while the pipeline runs (at first).
const MEASURE_UPDATE: std::time::Duration = std::time::Duration::from_millis(300);

/// Runs the pipeline on `recording` with the scene's cameras (those of `<camera>.json` beside
/// the files or the rig's; calibrated from the recording's marker sequence when a camera has
/// none) into a temporary attitude result, sending the attitude measured so far as it grows.
/// `Ok(None)`: the viewer went away.
fn measure_attitude(
    recording: &Path,
    scene: &Scene,
    t0_ns: i128,
    send: &dyn Fn(LoadEvent) -> bool,
) -> Result<Option<(tempfile::TempDir, PathBuf)>, String> {
    let rig = &scene.rig;
    let known: Option<Vec<Camera>> = scene.cameras.iter().map(|c| c.model).collect();
    let cameras = match known {
        Some(c) => c,
        None => {
            send(LoadEvent::Progress {
                stage: "calibrating the cameras",
                fraction: 0.0,
            });
            calibrate_cameras(rig, recording)
                .map_err(|e| format!("calibrating the cameras from {}: {e}", recording.display()))?
                .into_iter()
                .zip(&rig.cameras)
                .map(|(c, rc)| {
                    c.result
                        .map(|f| f.camera)
                        .map_err(|e| format!("camera {}: {e}", rc.id))
                })
                .collect::<Result<_, _>>()?
        }
    };
    let dir = tempfile::Builder::new()
        .prefix("gyrocal-viewer-")
        .tempdir()
        .map_err(|e| format!("a temporary directory for the attitude: {e}"))?;
    let mcap = dir.path().join("attitude.mcap");
    let mut writer = AttitudeWriter::create(
        &mcap,
        &dir.path().join("attitude.csv"),
        rig,
        &cameras,
        false,
    )
    .map_err(|e| e.to_string())?;
    let mut times = Vec::new();
    let mut channels: Vec<Vec<f32>> = vec![Vec::new(); ch::COUNT];
    let mut skipped = Vec::new();
    let mut sent = std::time::Instant::now();
    let mut gone = false;
    let sec = |ns: i128| (ns - t0_ns) as f64 * 1e-9;
    let run = process_recording(
        rig,
        &cameras,
        recording,
        &PipelineOptions::for_rig(rig),
        &mut |r| {
            writer.write(r).map_err(|e| e.to_string())?;
            match attitude_message(r) {
                Some(a) => push_attitude(&mut times, &mut channels, sec(r.stamp_ns), &a),
                None => skipped.push(sec(r.stamp_ns)),
            }
            // Each update copies the track so far: a long run's updates come rarer as it
            // grows (every 20 000 frames one more interval), so the copies stay linear.
            let every = MEASURE_UPDATE * (1 + (times.len() / 20_000) as u32);
            if sent.elapsed() >= every && !times.is_empty() {
                sent = std::time::Instant::now();
                let track = AttitudeTrack {
                    series: Series::new(times.clone(), channels.clone()),
                    skipped: skipped.clone(),
                };
                if !send(LoadEvent::Attitude(Box::new(track))) {
                    gone = true;
                    return Err("the viewer was closed".into());
                }
            }
            Ok(())
        },
        &mut |p| {
            send(LoadEvent::Progress {
                stage: "measuring the attitude",
                fraction: p.fraction as f32,
            });
        },
    );
    if gone {
        return Ok(None);
    }
    let summary = run.map_err(|e| format!("{}: {e}", recording.display()))?;
    writer.finish().map_err(|e| e.to_string())?;
    if summary.posed == 0 {
        return Err(format!(
            "{}: no frame has a pose ({} frames measured with the rig's cameras)",
            recording.display(),
            summary.frames
        ));
    }
    Ok(Some((dir, mcap)))
}

fn load(inputs: &Inputs, send: &dyn Fn(LoadEvent) -> bool) {
    let progress = |stage: &'static str, fraction: f32| {
        send(LoadEvent::Progress { stage, fraction });
    };
    progress("opening", 0.0);
    let sources = match discover(inputs) {
        Ok(s) => s,
        Err(e) => {
            send(LoadEvent::Failed(e));
            return;
        }
    };
    let mut notes = Vec::new();
    let scene = sources.rig.as_deref().and_then(|r| {
        load_scene(r, &inputs.file, &mut notes)
            .map_err(|e| notes.push(e))
            .ok()
    });
    let first = sources.attitude.as_deref().map(read_first_pose);
    let (t0_ns, first_pose) = match first {
        Some(Ok((t0, p))) => (t0, Some(p)),
        Some(Err(e)) => {
            send(LoadEvent::Failed(e));
            return;
        }
        None => (0, None),
    };
    let span_file = sources.attitude.as_deref().or(sources.recording.as_deref());
    let (start, end) = match span_file.map(span_of) {
        Some(Ok(s)) => s,
        Some(Err(e)) => {
            send(LoadEvent::Failed(e));
            return;
        }
        None => (0, 0),
    };
    let t0_ns = if first_pose.is_some() {
        t0_ns
    } else {
        i128::from(start)
    };
    let sec = |ns: u64| (i128::from(ns) - t0_ns) as f64 * 1e-9;
    if sources.rig.is_none() {
        notes.push(
            "no rig file (*.rig.toml) beside the file: no screens or cameras in the 3D view \
             (pass --rig)"
                .into(),
        );
    }
    let opened = Opened {
        sources: sources.clone(),
        t0_ns,
        span: (sec(start).min(0.0), sec(end).max(0.0)),
        scene: scene.clone(),
        first_pose,
        notes,
    };
    if !send(LoadEvent::Opened(Box::new(opened))) {
        return;
    }
    let mut sources = sources;
    // A recording without its result: measure the attitude here, as `gyrocal attitude` would,
    // showing the frames as they come; the rest then loads from what was written.
    if let (None, Some(rec), Some(scene)) = (&sources.attitude, &sources.recording, &scene) {
        match measure_attitude(rec, scene, t0_ns, send) {
            Ok(Some((dir, path))) => {
                sources.attitude = Some(path.clone());
                let dir = std::sync::Arc::new(dir);
                if !send(LoadEvent::Measured {
                    attitude: path,
                    dir,
                }) {
                    return;
                }
            }
            Ok(None) => return,
            Err(e) => {
                send(LoadEvent::Problem(e));
            }
        }
    }

    // The report a run wrote (its budget is what the viewer's own fit cannot make: it needs
    // the cameras' covariance).
    if let Some(path) = sources.attitude.as_deref().and_then(gyro_report_beside) {
        match read_gyro_report(&path) {
            Ok(report) => {
                let summary = dir_of(&path).join("certificate.json");
                let certificate = match summary
                    .is_file()
                    .then(|| gyrocal_certificate::read_summary(&summary))
                {
                    Some(Ok(c)) => Some(c),
                    Some(Err(e)) => {
                        send(LoadEvent::Problem(e.to_string()));
                        None
                    }
                    None => None,
                };
                let track = ReportTrack {
                    path,
                    report,
                    certificate,
                };
                if !send(LoadEvent::Report(Box::new(track))) {
                    return;
                }
            }
            Err(e) => {
                send(LoadEvent::Problem(e.to_string()));
            }
        }
    }

    let mut att_samples: Option<Vec<AttitudeSample>> = None;
    if let Some(att) = sources.attitude.as_deref() {
        match read_attitude_track(att, t0_ns, &mut |f| progress("attitude", f)) {
            Ok(track) => {
                if !send(LoadEvent::Attitude(Box::new(track))) {
                    return;
                }
            }
            Err(e) => {
                send(LoadEvent::Problem(e));
            }
        }
        progress("attitude covariance", 0.0);
        match read_attitude(att) {
            Ok((samples, t0)) => {
                // read_attitude's epoch is its first stamp; ours is the first frame's log time,
                // which the writer sets to the same stamp. Shift in case they ever differ.
                let shift = (t0 - t0_ns) as f64 * 1e-9;
                let mut samples = samples;
                if shift != 0.0 {
                    for s in &mut samples {
                        s.t_s += shift;
                    }
                }
                att_samples = Some(samples);
            }
            Err(e) => {
                send(LoadEvent::Problem(format!("{}: {e}", att.display())));
            }
        }
    }

    let options = GyroFitOptions::default();
    let mut gyro_samples: Option<Vec<GyroSample>> = None;
    if let Some(rec) = sources.recording.as_deref() {
        let topic = scene
            .as_ref()
            .map_or_else(|| "/gyro/imu".to_owned(), |s| s.rig.topics.gyro.clone());
        let has_gyro = topics(rec).is_ok_and(|t| t.iter().any(|(name, _)| *name == topic));
        if has_gyro {
            progress("gyro", 0.0);
            match read_gyro(rec, &topic, t0_ns, None) {
                Ok((samples, stats)) => {
                    let raw = rate_series(
                        samples.iter().map(|s| (s.t_s, [s.raw.x, s.raw.y, s.raw.z])),
                        samples.len(),
                    );
                    let reference = att_samples.as_ref().map(|a| {
                        let r = reference_rates(a, options.max_interval_s);
                        rate_series(r.iter().map(|r| (r.t_s, r.rate.into())), r.len())
                    });
                    if !send(LoadEvent::Gyro(Box::new(GyroTrack { raw, reference }))) {
                        return;
                    }
                    gyro_samples = Some(samples);
                    if let Some(att) = &att_samples {
                        progress("gyro fit", 0.0);
                        match fit(att, gyro_samples.as_deref().unwrap_or(&[]), stats, &options) {
                            Ok(f) => {
                                if !send(LoadEvent::Fit(Box::new(f))) {
                                    return;
                                }
                            }
                            Err(e) => {
                                send(LoadEvent::Problem(format!("gyro fit: {e}")));
                            }
                        }
                    }
                }
                Err(e) => {
                    send(LoadEvent::Problem(format!("{}: {e}", rec.display())));
                }
            }
        }
    }
    // The fit's samples are no longer needed: free them before the calibration pass.
    drop(att_samples);
    drop(gyro_samples);

    if let (Some(rec), Some(scene)) = (sources.recording.as_deref(), &scene) {
        let has_markers =
            topics(rec).is_ok_and(|t| t.iter().any(|(name, _)| *name == scene.rig.topics.marker));
        if has_markers && scene.cameras.iter().any(|c| c.calibration.is_some()) {
            progress("calibration markers", 0.0);
            match marker_observations(&scene.rig, rec) {
                Ok(obs) => {
                    send(LoadEvent::Calibration(obs));
                }
                Err(e) => {
                    send(LoadEvent::Problem(format!("calibration markers: {e}")));
                }
            }
        }
    }
}

const DEG: f64 = 180.0 / std::f64::consts::PI;

/// A three-axis rate series in deg/s from samples in rad/s.
fn rate_series(samples: impl Iterator<Item = (f64, [f64; 3])>, n: usize) -> Series {
    let mut t = Vec::with_capacity(n);
    let mut ch: [Vec<f32>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
    for (ts, v) in samples {
        t.push(ts);
        for k in 0..3 {
            ch[k].push((v[k] * DEG) as f32);
        }
    }
    Series::new(t, ch.into())
}

fn fit(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    stats: gyrocal_io::gyro::GyroReadStats,
    options: &GyroFitOptions,
) -> Result<FitTrack, String> {
    let result = fit_gyro(att, gyro, stats, options).map_err(|e| e.to_string())?;
    let arcsec = DEG * 3600.0;
    let mut t = Vec::with_capacity(att.len());
    let mut ch: [Vec<f32>; 3] = std::array::from_fn(|_| Vec::with_capacity(att.len()));
    residuals(att, gyro, &result.fit.model, options, &mut |ts, r, _| {
        t.push(ts);
        for k in 0..3 {
            ch[k].push((r[k] * arcsec) as f32);
        }
    })
    .map_err(|e| e.to_string())?;
    Ok(FitTrack {
        result,
        residuals: Series::new(t, ch.into()),
    })
}
