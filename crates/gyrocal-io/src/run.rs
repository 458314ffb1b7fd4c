//! The whole chain on a recording, as `gyrocal run` and `gyrocal.run` make it: the cameras
//! calibrated from the marker sequence and (by default) the rig self-calibrated from the marker
//! sequence and the spot frames together, the attitude of every frame, the gyro fitted against
//! it, and the reference's uncertainty budget carried into the gyro's parameters. Every result
//! goes into one directory through `gyrocal-output` (atomic, never replacing a file without
//! `force`). The front ends parse their arguments, print and draw; a [`RunHook`] tells them
//! what was done as it is done, so that the command line prints each step when it ends.

use crate::CameraFile;
use crate::budget::{BudgetError, Reference, with_budget_of};
use crate::files::rig::Rig;
use crate::gyro::{
    GyroReadError, GyroResult, fit_gyro, read_attitude, read_frame_blobs, read_gyro,
};
use crate::pipeline::markers::{MarkerError, calibrate_cameras};
use crate::pipeline::output::{AttitudeWriter, OutputError};
use crate::pipeline::{
    PipelineError, PipelineOptions, PipelineProgress, PipelineSummary, process_recording,
};
use crate::self_calibration::{
    ADJUSTMENT_FILE, SelfCalibration, SelfCalibrationError, camera_files, self_calibrate,
};
use gyrocal_core::camera::Camera;
use gyrocal_core::gyro::{AttitudeSample, GyroFitOptions, GyroSample};
use gyrocal_output::interrupt::Interrupted;
use gyrocal_output::write::WriteError;
use gyrocal_output::write_atomic;
use std::path::{Path, PathBuf};

/// The gyro's report in the output directory.
pub const GYRO_FILE: &str = "gyro.json";
/// The attitude result (MCAP) in the output directory.
pub const ATTITUDE_MCAP: &str = "attitude.mcap";
/// The attitude as CSV in the output directory.
pub const ATTITUDE_CSV: &str = "attitude.csv";
/// The Allan deviation plot (PNG) the command line draws in the output directory.
pub const ALLAN_PNG: &str = "allan.png";
/// The residuals plot (PNG) the command line draws in the output directory.
pub const RESIDUALS_PNG: &str = "residuals.png";

/// What a run does.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where every result goes (created if missing).
    pub output_dir: PathBuf,
    /// Self-calibrate the rig (the bundle adjustment of markers and spot frames together)
    /// instead of calibrating each camera from its own markers only.
    pub self_calibration: bool,
    /// The gyro fit's options.
    pub fit: GyroFitOptions,
    /// Gyro samples with a component of this magnitude or more are saturated (raw units).
    pub gyro_range: Option<f64>,
    /// Replace existing results.
    pub force: bool,
    /// Stream the attitude output's channels to this Foxglove SDK context too while it is
    /// written (the live view: `gyrocal run --live`).
    pub live: Option<gyrocal_mcap::LiveSink>,
}

/// The run's stages, in order (for progress).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Each camera calibrated from the marker sequence.
    Cameras,
    /// The rig's bundle adjustment.
    SelfCalibration,
    /// The attitude of every frame.
    Attitude,
    /// The gyro fit.
    Gyro,
    /// The reference's errors carried into the gyro's parameters.
    Budget,
}

/// The cameras as measured with, once they are written.
#[derive(Debug, Clone, Copy)]
pub enum CamerasDone<'a> {
    /// Each camera calibrated on its own: the files written, with the markers each saw.
    PerCamera {
        /// The camera files (rig order).
        files: &'a [CameraFile],
        /// Markers each calibration used.
        markers: &'a [usize],
        /// Where each was written.
        paths: &'a [PathBuf],
    },
    /// The rig self-calibrated.
    SelfCalibrated {
        /// The adjustment.
        self_calibration: &'a SelfCalibration,
        /// Where it was written.
        adjustment: &'a Path,
    },
}

/// What a front end hears of a run while it runs. Every method has a default that does
/// nothing, except [`RunHook::stop_requested`], which answers the process's stop request
/// (Ctrl-C, `gyrocal_output::interrupt`).
pub trait RunHook {
    /// A stage begins.
    fn stage(&mut self, _stage: Stage) {}
    /// The cameras are calibrated and written.
    fn cameras(&mut self, _done: CamerasDone<'_>) {}
    /// The attitude's progress.
    fn attitude_progress(&mut self, _progress: &PipelineProgress) {}
    /// The attitude is written.
    fn attitude_done(&mut self, _summary: &PipelineSummary) {}
    /// Whether to stop, polled between stages (the pipeline and the gyro fit poll the
    /// process's stop request themselves, more often).
    fn stop_requested(&self) -> bool {
        gyrocal_output::interrupt::requested()
    }
}

/// A hook that hears nothing.
impl RunHook for () {}

/// Where a run put its results.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunFiles {
    /// The cameras measured with, `<camera id>.json`, rig order.
    pub cameras: Vec<PathBuf>,
    /// The self-calibration (`rig-adjustment.json`), when made.
    pub adjustment: Option<PathBuf>,
    /// The attitude result (MCAP).
    pub attitude_mcap: PathBuf,
    /// The attitude as CSV.
    pub attitude_csv: PathBuf,
    /// The gyro's report.
    pub gyro: PathBuf,
}

/// Everything a run made.
#[derive(Debug)]
pub struct RunResult {
    /// The cameras the attitude was measured with (rig order), as written.
    pub cameras: Vec<CameraFile>,
    /// The self-calibration, when made.
    pub self_calibration: Option<SelfCalibration>,
    /// The reference the budget rests on.
    pub reference: Reference,
    /// The pipeline's totals.
    pub pipeline: PipelineSummary,
    /// The attitude as written (times from `t0_ns`).
    pub attitude: Vec<AttitudeSample>,
    /// The epoch: the first posed frame's stamp (ns).
    pub t0_ns: i128,
    /// The gyro's samples (times from `t0_ns`, gyro clock).
    pub gyro: Vec<GyroSample>,
    /// The gyro's fit, report and budget.
    pub result: GyroResult,
    /// The files written.
    pub files: RunFiles,
}

/// Why a run failed. The messages name the file and the step; the source says what went
/// wrong there.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The output directory could not be made.
    #[error("creating {}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The marker sequence could not be read.
    #[error("reading the marker sequence of {}", path.display())]
    Markers {
        /// The recording.
        path: PathBuf,
        /// Why.
        #[source]
        source: MarkerError,
    },
    /// A camera's calibration failed.
    #[error("calibrating camera {camera}")]
    Camera {
        /// Its id.
        camera: String,
        /// Why.
        #[source]
        source: gyrocal_core::calibration::CalibrationError,
    },
    /// The per-camera reference could not be made.
    #[error("the uncertainty budget's reference")]
    Reference(#[source] BudgetError),
    /// The self-calibration failed.
    #[error("self-calibrating the rig from {}", path.display())]
    SelfCalibration {
        /// The recording.
        path: PathBuf,
        /// Why.
        #[source]
        source: SelfCalibrationError,
    },
    /// An output could not be written (or exists and `force` was not given).
    #[error(transparent)]
    Write(#[from] WriteError),
    /// The attitude's outputs could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// The pipeline failed.
    #[error("processing {}", path.display())]
    Pipeline {
        /// The recording.
        path: PathBuf,
        /// Why.
        #[source]
        source: PipelineError,
    },
    /// No frame could be posed.
    #[error("no frame of {} gave a pose", path.display())]
    NoPose {
        /// The recording.
        path: PathBuf,
    },
    /// The attitude result as written could not be read back.
    #[error(transparent)]
    ReadAttitude(GyroReadError),
    /// The gyro's samples could not be read.
    #[error("reading the gyro of {}", path.display())]
    ReadGyro {
        /// The recording.
        path: PathBuf,
        /// Why.
        #[source]
        source: GyroReadError,
    },
    /// The gyro fit failed.
    #[error(transparent)]
    Fit(#[from] gyrocal_core::gyro::GyroError),
    /// The budget could not be made.
    #[error("the uncertainty budget")]
    Budget(#[source] BudgetError),
    /// A stop was requested between two stages.
    #[error(transparent)]
    Interrupted(#[from] Interrupted),
}

impl RunOptions {
    /// The files a run of these options writes (the cameras' named after `rig`'s).
    pub fn files(&self, rig: &Rig) -> RunFiles {
        let dir = &self.output_dir;
        RunFiles {
            cameras: rig
                .cameras
                .iter()
                .map(|c| dir.join(format!("{}.json", c.id)))
                .collect(),
            adjustment: self.self_calibration.then(|| dir.join(ADJUSTMENT_FILE)),
            attitude_mcap: dir.join(ATTITUDE_MCAP),
            attitude_csv: dir.join(ATTITUDE_CSV),
            gyro: dir.join(GYRO_FILE),
        }
    }
}

fn check_stop(hook: &dyn RunHook) -> Result<(), RunError> {
    if hook.stop_requested() {
        Err(Interrupted.into())
    } else {
        Ok(())
    }
}

fn pretty(json: &serde_json::Value) -> Vec<u8> {
    // A `Value` has string keys only: serialising it cannot fail.
    serde_json::to_vec_pretty(json).unwrap_or_default()
}

/// Where [`write_attitude`] writes.
#[derive(Debug, Clone)]
pub struct AttitudeOutput<'a> {
    /// The MCAP file.
    pub mcap: &'a Path,
    /// The CSV table.
    pub csv: &'a Path,
    /// Replace existing files.
    pub force: bool,
    /// Stream the MCAP's channels to this context too (the live view).
    pub live: Option<gyrocal_mcap::LiveSink>,
}

/// Runs the pipeline into the attitude's two outputs; returns the summary. `progress` hears the
/// pipeline's progress.
pub fn write_attitude(
    rig: &Rig,
    cameras: &[Camera],
    recording: &Path,
    output: AttitudeOutput<'_>,
    options: &PipelineOptions,
    progress: &mut dyn FnMut(&PipelineProgress),
) -> Result<PipelineSummary, RunError> {
    let mut writer = AttitudeWriter::create(output.mcap, output.csv, rig, cameras, output.force)?;
    if let Some(live) = output.live {
        writer.tee(live);
    }
    let summary = process_recording(
        rig,
        cameras,
        recording,
        options,
        &mut |r| writer.write(r).map_err(|e| e.to_string()),
        progress,
    )
    .map_err(|source| RunError::Pipeline {
        path: recording.to_owned(),
        source,
    })?;
    writer.finish()?;
    Ok(summary)
}

/// The whole chain on `recording` of `rig` (see the module's documentation). Refuses an
/// existing gyro report before any work unless `options.force`.
pub fn run(
    rig: &Rig,
    recording: &Path,
    options: &RunOptions,
    hook: &mut dyn RunHook,
) -> Result<RunResult, RunError> {
    let dir = &options.output_dir;
    let force = options.force;
    let files = options.files(rig);
    std::fs::create_dir_all(dir).map_err(|source| RunError::CreateDir {
        path: dir.clone(),
        source,
    })?;
    if !force && files.gyro.exists() {
        return Err(WriteError::Exists {
            path: files.gyro.clone(),
        }
        .into());
    }
    // 1. Cameras: each from its markers, then (by default) the rig self-calibrated.
    hook.stage(Stage::Cameras);
    let calibrated = calibrate_cameras(rig, recording).map_err(|source| RunError::Markers {
        path: recording.to_owned(),
        source,
    })?;
    check_stop(hook)?;
    let mut pipeline = PipelineOptions::for_rig(rig);
    let (cameras, self_calibration, reference) = if !options.self_calibration {
        let mut own = Vec::with_capacity(calibrated.len());
        let mut markers = Vec::with_capacity(calibrated.len());
        for (rc, c) in rig.cameras.iter().zip(calibrated) {
            let file = c.result.map_err(|source| RunError::Camera {
                camera: rc.id.clone(),
                source,
            })?;
            markers.push(c.observations.ids.len());
            own.push(file);
        }
        for (file, path) in own.iter().zip(&files.cameras) {
            write_atomic(path, file.to_json().as_bytes(), force)?;
        }
        hook.cameras(CamerasDone::PerCamera {
            files: &own,
            markers: &markers,
            paths: &files.cameras,
        });
        let reference = Reference::new(rig, &own).map_err(RunError::Reference)?;
        (own, None, reference)
    } else {
        hook.stage(Stage::SelfCalibration);
        let sc = self_calibrate(rig, recording, calibrated, &pipeline).map_err(|source| {
            RunError::SelfCalibration {
                path: recording.to_owned(),
                source,
            }
        })?;
        let adjusted = camera_files(&sc);
        for (file, path) in adjusted.iter().zip(&files.cameras) {
            write_atomic(path, file.to_json().as_bytes(), force)?;
        }
        let adjustment = dir.join(ADJUSTMENT_FILE);
        let json = crate::self_calibration::to_json(&sc, rig);
        write_atomic(&adjustment, &pretty(&json), force)?;
        hook.cameras(CamerasDone::SelfCalibrated {
            self_calibration: &sc,
            adjustment: &adjustment,
        });
        let reference = Reference::from_adjustment(&sc.adjustment, rig);
        pipeline.association.attitude.geometry = reference.beams;
        (adjusted, Some(sc), reference)
    };
    check_stop(hook)?;
    // 2. Attitude.
    hook.stage(Stage::Attitude);
    let measured: Vec<Camera> = reference.cameras.clone();
    let summary = write_attitude(
        rig,
        &measured,
        recording,
        AttitudeOutput {
            mcap: &files.attitude_mcap,
            csv: &files.attitude_csv,
            force,
            live: options.live.clone(),
        },
        &pipeline,
        &mut |p| hook.attitude_progress(p),
    )?;
    hook.attitude_done(&summary);
    if summary.posed == 0 {
        return Err(RunError::NoPose {
            path: recording.to_owned(),
        });
    }
    check_stop(hook)?;
    // 3. Gyro, from the attitude as written (what a later `calibrate-gyro --attitude` reads).
    hook.stage(Stage::Gyro);
    let (att, t0) = read_attitude(&files.attitude_mcap).map_err(RunError::ReadAttitude)?;
    let (gyro, stats) =
        read_gyro(recording, &rig.topics.gyro, t0, options.gyro_range).map_err(|source| {
            RunError::ReadGyro {
                path: recording.to_owned(),
                source,
            }
        })?;
    let result = fit_gyro(&att, &gyro, stats, &options.fit)?;
    check_stop(hook)?;
    // 4. The reference's errors carried into the gyro's uncertainty.
    hook.stage(Stage::Budget);
    let frames = read_frame_blobs(&files.attitude_mcap, &rig.camera_ids())
        .map_err(RunError::ReadAttitude)?;
    let result = with_budget_of(result, &gyro, &frames, t0, rig, &reference, &options.fit)
        .map_err(RunError::Budget)?;
    write_atomic(&files.gyro, &pretty(&result.to_json()), force)?;
    Ok(RunResult {
        cameras,
        self_calibration,
        reference,
        pipeline: summary,
        attitude: att,
        t0_ns: t0,
        gyro,
        result,
        files,
    })
}
