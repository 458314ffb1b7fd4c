//! A simulation written as files that the rest of the chain reads: the recording, its truth
//! and, beside them, the rig it used with the true cameras, so that the recording can be
//! processed (attitude, gyro) as if it came from a real rig. The layout of `gyrocal simulate`:
//! for `OUT.mcap`, `OUT.truth.json`, `OUT.rig.toml` and `OUT.<camera id>.json`.

use crate::{Progress, SimError, SimOptions, Truth, simulate};
use gyrocal_io::files::camera_file::{CAMERA_FORMAT, CameraFile};
use gyrocal_io::files::rig::Rig;
use gyrocal_output::write::{WriteError, write_atomic};
use std::path::{Path, PathBuf};

/// The files of a simulation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimulationFiles {
    /// The recording (MCAP).
    pub recording: PathBuf,
    /// The truth (JSON, [`Truth`]).
    pub truth: PathBuf,
    /// The rig used, with its true cameras (TOML).
    pub rig: PathBuf,
    /// The true cameras, one camera file per rig camera (rig order).
    pub cameras: Vec<PathBuf>,
}

/// `output` with its extension replaced by `suffix` (`sim.mcap`, `.rig.toml` -> `sim.rig.toml`).
pub fn sibling(output: &Path, suffix: &str) -> PathBuf {
    let stem = output
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "simulation".into());
    output.with_file_name(format!("{stem}{suffix}"))
}

impl SimulationFiles {
    /// The files of a simulation of `rig` into `recording` (truth: `truth`, default beside).
    pub fn new(rig: &Rig, recording: &Path, truth: Option<&Path>) -> Self {
        SimulationFiles {
            recording: recording.to_owned(),
            truth: truth.map_or_else(|| sibling(recording, ".truth.json"), Path::to_owned),
            rig: sibling(recording, ".rig.toml"),
            cameras: rig
                .cameras
                .iter()
                .map(|c| sibling(recording, &format!(".{}.json", c.id)))
                .collect(),
        }
    }

    /// Every file.
    pub fn all(&self) -> impl Iterator<Item = &PathBuf> {
        [&self.recording, &self.truth, &self.rig]
            .into_iter()
            .chain(&self.cameras)
    }
}

/// Simulates `rig` into `files` (see [`simulate`]), then writes the rig it used with its true
/// cameras beside the recording. Refuses, before simulating, to replace an existing file
/// unless `force`. Returns the truth.
pub fn simulate_to_files(
    rig: &Rig,
    options: &SimOptions,
    files: &SimulationFiles,
    force: bool,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Truth, SimError> {
    if !force && let Some(p) = files.all().find(|p| p.exists()) {
        return Err(WriteError::Exists { path: p.clone() }.into());
    }
    let truth = simulate(
        rig,
        options,
        &files.recording,
        &files.truth,
        force,
        progress,
    )?;
    let mut used = rig.clone();
    for (c, file) in used.cameras.iter_mut().zip(&files.cameras) {
        let camera = c
            .model
            .ok_or_else(|| SimError::Rig(format!("camera `{}` has no true model", c.id)))?;
        let cf = CameraFile {
            format: CAMERA_FORMAT.into(),
            camera,
            calibration: None,
        };
        write_atomic(file, cf.to_json().as_bytes(), force)?;
        // Relative to the rig file, which sits in the same directory.
        c.calibration = file.file_name().map(PathBuf::from);
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
        c.blooming = options.blooming;
    }
    used.markers = used.all_markers();
    used.file_markers.clear();
    used.markers_file = None;
    used.name = format!("{} (simulated, seed {})", rig.name, options.seed);
    write_atomic(&files.rig, used.to_toml().as_bytes(), force)?;
    Ok(truth)
}
