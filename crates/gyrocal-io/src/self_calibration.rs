//! Rig self-calibration from a recording: the marker sequence and the spot frames together
//! ([`gyrocal_adjust`]), and the adjusted rig as the uncertainty budget's reference.
//!
//! The cameras start from their own calibrations (Tsai, [`crate::pipeline::markers`]); every
//! frame the pipeline poses with them gives its spots' pixels, labelled by its association, and
//! its pose to start from. The marker pixels are weighed by each camera's pixel noise with the
//! survey's share of its residuals taken out ([`gyrocal_core::survey`]).

use crate::budget::{REFERENCE_SOURCES, Reference, ReferenceSource};
use crate::files::camera_file::CameraFile;
use crate::files::rig::Rig;
use crate::pipeline::markers::{CalibratedCamera, CameraMarkers};
use crate::pipeline::views::RigViews;
use crate::pipeline::{FrameRecord, PipelineOptions, process_recording};
use gyrocal_adjust::{
    AdjustOptions, Adjustment, BeamPrior, CAMERA_PARAMS, Frame, MarkerObservation, MarkerPrior,
    Problem, ScreenPrior, SpotObservation,
};
use gyrocal_core::association::AssociatedFrame;
use gyrocal_core::camera::Camera;
use nalgebra::{DMatrix, Vector2, Vector3};
use std::collections::BTreeMap;
use std::path::Path;

/// Why the rig could not be self-calibrated.
#[derive(Debug, thiserror::Error)]
pub enum SelfCalibrationError {
    /// A camera's own calibration failed.
    #[error("calibrating camera {camera} from its markers: {message}")]
    Camera {
        /// The camera's id.
        camera: String,
        /// Why.
        message: String,
    },
    /// The pipeline failed.
    #[error(transparent)]
    Pipeline(#[from] crate::pipeline::PipelineError),
    /// The adjustment failed.
    #[error("{0}")]
    Adjust(String),
}

/// The self-calibration's file in an output directory.
pub const ADJUSTMENT_FILE: &str = "rig-adjustment.json";

/// The `format` of [`ADJUSTMENT_FILE`].
pub const ADJUSTMENT_FORMAT: &str = "gyrocal-rig-adjustment-1";

/// The adjusted cameras as camera files: the camera alone (its covariance, joint with the other
/// cameras', is in [`ADJUSTMENT_FILE`]).
pub fn camera_files(sc: &SelfCalibration) -> Vec<CameraFile> {
    sc.adjustment
        .cameras
        .iter()
        .map(|c| CameraFile {
            format: crate::files::camera_file::CAMERA_FORMAT.to_owned(),
            camera: *c,
            calibration: None,
        })
        .collect()
}

/// How loosely the rig file's screen planes are taken: a weak prior that only keeps a screen no
/// camera pair triangulates determined.
const SCREEN_OFFSET_SIGMA_MM: f64 = 100.0;
const SCREEN_TILT_SIGMA_RAD: f64 = 0.1;

/// A floor on a camera's marker pixel noise, as a fraction of its residuals' RMS: where the
/// stated survey explains all of the residuals, the pixel noise is not zero but unknown.
const PIXEL_SIGMA_FLOOR: f64 = 0.25;

/// The frames posed with the cameras' own calibrations: each frame's blobs and association.
#[derive(Debug, Clone)]
pub struct PosedFrame {
    /// Header stamp (ns).
    pub stamp_ns: i128,
    /// Blobs per camera (rig order).
    pub blobs: Vec<Vec<gyrocal_core::association::PixelSpot>>,
    /// Its association and pose.
    pub associated: AssociatedFrame,
}

/// The adjustment's problem: the rig, each camera's markers and own calibration, the posed
/// frames.
pub fn problem(
    rig: &Rig,
    calibrated: &[(CameraMarkers, CameraFile)],
    frames: &[PosedFrame],
) -> Result<(Problem, Vec<u32>), SelfCalibrationError> {
    let views = RigViews::new(rig).map_err(SelfCalibrationError::Adjust)?;
    let mut ids: Vec<u32> = Vec::new();
    let mut index: BTreeMap<u32, usize> = BTreeMap::new();
    let mut markers = Vec::new();
    let mut marker_observations = Vec::new();
    let mut cameras: Vec<Camera> = Vec::new();
    for (c, ((obs, file), rc)) in calibrated.iter().zip(&rig.cameras).enumerate() {
        cameras.push(file.camera);
        let sigma = pixel_sigma(rig, file).map_err(|message| SelfCalibrationError::Camera {
            camera: rc.id.clone(),
            message,
        })?;
        for ((&id, w), px) in obs.ids.iter().zip(&obs.world).zip(&obs.image) {
            let m = *index.entry(id).or_insert_with(|| {
                ids.push(id);
                markers.push(MarkerPrior {
                    id,
                    world_mm: Vector3::from(*w),
                    covariance_mm2: rig.marker_covariance(id).unwrap_or_default(),
                });
                markers.len() - 1
            });
            marker_observations.push(MarkerObservation {
                camera: c,
                marker: m,
                pixel: Vector2::from(*px),
                sigma_px: sigma,
            });
        }
    }
    let separations: Vec<f64> = frames
        .iter()
        .map(|f| f.associated.pose.position.separation)
        .collect();
    let separation_mm = rig
        .beams
        .separation_mm
        .unwrap_or_else(|| median(&separations));
    let frames = frames
        .iter()
        .map(|f| {
            let mut spots = Vec::new();
            let mut screens = [0usize; 4];
            for (k, src) in f.associated.sources.iter().enumerate() {
                let s = usize::from(src.screen.saturating_sub(1)).min(1);
                screens[k] = s;
                for (v, blob) in src.blobs.iter().enumerate() {
                    let (Some(b), Some(&cam)) = (blob, views.screen_cameras[s].get(v)) else {
                        continue;
                    };
                    let Some(spot) = f.blobs[cam].get(usize::from(*b)) else {
                        continue;
                    };
                    spots.push(SpotObservation {
                        camera: cam,
                        spot: k,
                        pixel: spot.pixel,
                        covariance: spot.covariance,
                    });
                }
            }
            Frame {
                stamp_ns: f.stamp_ns,
                attitude: f.associated.pose.attitude.matrix,
                origin: f.associated.pose.position.origin,
                screens,
                spots,
            }
        })
        .collect();
    let screen = |s: &crate::files::rig::Screen| ScreenPrior {
        point: Vector3::from(s.centre_mm),
        normal: Vector3::from(s.normal),
        offset_sigma_mm: SCREEN_OFFSET_SIGMA_MM,
        tilt_sigma_rad: SCREEN_TILT_SIGMA_RAD,
    };
    Ok((
        Problem {
            cameras,
            markers,
            marker_observations,
            screens: [screen(&rig.screen1), screen(&rig.screen2)],
            beams: BeamPrior {
                geometry: rig.beams.geometry(),
                sigma_rad: rig.beams.angle_sigmas(),
                separation_mm,
            },
            frames,
        },
        ids,
    ))
}

fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    s.get(s.len() / 2).copied().unwrap_or(0.0)
}

/// A camera's marker pixel noise: its calibration's, with the survey's share taken out.
fn pixel_sigma(rig: &Rig, file: &CameraFile) -> Result<f64, String> {
    let record = file
        .calibration
        .as_ref()
        .ok_or("its camera file has no calibration record")?;
    let rms = record.stats.rms_px;
    let sigma = match &record.survey {
        Some(sr) => {
            let (normal, points) = sr.to_core()?;
            let covs: Vec<_> = sr
                .marker_ids
                .iter()
                .map(|&id| rig.marker_covariance(id).unwrap_or_default())
                .collect();
            normal.share(&points, &covs).sigma_px
        }
        None => record.sigma_px,
    };
    let s = sigma.max(PIXEL_SIGMA_FLOOR * rms);
    if s.is_finite() && s > 0.0 {
        Ok(s)
    } else {
        Err(format!(
            "its marker residuals ({rms} px RMS) give no pixel noise"
        ))
    }
}

/// The rig self-calibrated from `recording`: each camera from its markers, the frames posed with
/// them, then the joint adjustment.
#[derive(Debug)]
pub struct SelfCalibration {
    /// The adjustment.
    pub adjustment: Adjustment,
    /// The markers' ids, in the adjustment's order.
    pub marker_ids: Vec<u32>,
    /// Frames the adjustment used.
    pub frames: usize,
    /// Each camera's own calibration it started from.
    pub per_camera: Vec<CameraFile>,
}

/// Self-calibrates `rig` from `recording` (its marker sequence and its spot frames).
pub fn self_calibrate(
    rig: &Rig,
    recording: &Path,
    calibrated: Vec<CalibratedCamera>,
    options: &PipelineOptions,
) -> Result<SelfCalibration, SelfCalibrationError> {
    let mut pairs = Vec::with_capacity(calibrated.len());
    for (rc, c) in rig.cameras.iter().zip(calibrated) {
        let file = c.result.map_err(|e| SelfCalibrationError::Camera {
            camera: rc.id.clone(),
            message: e.to_string(),
        })?;
        pairs.push((c.observations, file));
    }
    let cameras: Vec<Camera> = pairs.iter().map(|(_, f)| f.camera).collect();
    let mut frames = Vec::new();
    process_recording(
        rig,
        &cameras,
        recording,
        options,
        &mut |r: &FrameRecord| {
            if let Ok(a) = &r.result {
                frames.push(PosedFrame {
                    stamp_ns: r.stamp_ns,
                    blobs: r.blobs.clone(),
                    associated: *a,
                });
            }
            Ok(())
        },
        &mut |_| {},
    )?;
    let (problem, marker_ids) = problem(rig, &pairs, &frames)?;
    let adjustment = gyrocal_adjust::adjust(&problem, &AdjustOptions::default())
        .map_err(|e| SelfCalibrationError::Adjust(name_cameras(&e.to_string(), rig)))?;
    Ok(SelfCalibration {
        adjustment,
        marker_ids,
        frames: frames.len(),
        per_camera: pairs.into_iter().map(|(_, f)| f).collect(),
    })
}

/// The adjustment's messages name cameras by index; the user knows them by id.
fn name_cameras(message: &str, rig: &Rig) -> String {
    let mut m = message.to_owned();
    for (i, c) in rig.cameras.iter().enumerate().rev() {
        m = m.replace(&format!("camera {i}"), &format!("camera {}", c.id));
    }
    m
}

impl Reference {
    /// The adjusted rig as the budget's reference: its cameras and beams, and their covariance
    /// split by source (marker pixels as the cameras' calibration, the survey, the beam angles,
    /// and the spot frames' own share, which the per-camera path does not have).
    pub fn from_adjustment(adj: &Adjustment, rig: &Rig) -> Reference {
        let n_cam = adj.cameras.len();
        let n = CAMERA_PARAMS * n_cam + 2;
        // Reference coordinate -> the adjustment's.
        let mut map: Vec<Option<usize>> = (0..CAMERA_PARAMS * n_cam).map(Some).collect();
        map.extend(adj.angle_offsets());
        let restrict = |m: &DMatrix<f64>| {
            DMatrix::from_fn(n, n, |i, j| match (map[i], map[j]) {
                (Some(a), Some(b)) => m[(a, b)],
                _ => 0.0,
            })
        };
        let share = |name: &str| {
            adj.shares
                .iter()
                .find(|s| s.name == name)
                .map(|s| restrict(&s.covariance))
                .unwrap_or_else(|| DMatrix::zeros(n, n))
        };
        let spots = share("spot pixels") + share("screen planes");
        let mut sources = vec![
            ReferenceSource {
                name: REFERENCE_SOURCES[0],
                covariance: share("marker pixels"),
            },
            ReferenceSource {
                name: REFERENCE_SOURCES[1],
                covariance: share("marker survey"),
            },
            ReferenceSource {
                name: REFERENCE_SOURCES[2],
                covariance: share("beam angles"),
            },
            ReferenceSource {
                name: REFERENCE_SOURCES[3],
                covariance: spots,
            },
        ];
        let mut exact = Vec::new();
        if !rig.all_markers().iter().any(|m| {
            rig.marker_covariance(m.id)
                .is_some_and(|c| c.iter().any(|v| *v != 0.0))
        }) {
            exact.push("marker survey (the rig file gives no marker uncertainty)".into());
            sources.retain(|s| s.name != REFERENCE_SOURCES[1]);
        }
        let [sa, sb] = rig.beams.angle_sigmas();
        if sa == 0.0 && sb == 0.0 {
            exact.push("beam angles (the rig file gives no beam angle uncertainty)".into());
            sources.retain(|s| s.name != REFERENCE_SOURCES[2]);
        }
        Reference {
            cameras: adj.cameras.clone(),
            beams: adj.geometry,
            sources,
            exact,
            survey_exceeds_residuals: Vec::new(),
        }
    }
}

/// The names of the adjustment's free parameters, in its covariance's order.
pub fn parameter_names(sc: &SelfCalibration, rig: &Rig) -> Vec<String> {
    let adj = &sc.adjustment;
    let n = adj.covariance.nrows();
    let mut names = vec![String::new(); n];
    for (c, rc) in rig.cameras.iter().enumerate() {
        for (k, p) in crate::files::camera_file::PARAMETER_ORDER
            .iter()
            .enumerate()
        {
            names[adj.camera_offset(c) + k] = format!("{}.{p}", rc.id);
        }
    }
    for (m, id) in sc.marker_ids.iter().enumerate() {
        if let Some(k) = adj.marker_offset(m) {
            for (a, axis) in ["x", "y", "z"].iter().enumerate() {
                names[k + a] = format!("marker {id}.{axis}_mm");
            }
        }
    }
    for s in 0..2 {
        for (q, p) in ["tilt_u_rad", "tilt_v_rad", "offset_mm"].iter().enumerate() {
            names[adj.screen_offset() + 3 * s + q] = format!("screen{}.{p}", s + 1);
        }
    }
    for (i, k) in adj.angle_offsets().iter().enumerate() {
        if let Some(k) = k {
            names[*k] = format!("beams.{}_rad", ["alpha", "beta"][i]);
        }
    }
    names[adj.separation_offset()] = "beams.separation_mm".into();
    names
}

/// The self-calibration as JSON (`rig-adjustment.json`): the adjusted cameras with their
/// standard deviations, the markers with their residuals (those whose survey disagrees with the
/// images flagged), the screens, the beams, the joint covariance of every free parameter and
/// each kind of observation's share of the standard deviations.
pub fn to_json(sc: &SelfCalibration, rig: &Rig) -> serde_json::Value {
    use serde_json::json;
    let adj = &sc.adjustment;
    let std = |k: usize| adj.covariance[(k, k)].max(0.0).sqrt();
    let names = parameter_names(sc, rig);
    let cameras: Vec<_> = rig
        .cameras
        .iter()
        .enumerate()
        .map(|(c, rc)| {
            let o = adj.camera_offset(c);
            let stds: serde_json::Map<String, serde_json::Value> =
                crate::files::camera_file::PARAMETER_ORDER
                    .iter()
                    .enumerate()
                    .map(|(k, p)| ((*p).to_owned(), json!(std(o + k))))
                    .collect();
            let before = &sc.per_camera[c].camera;
            let after = &adj.cameras[c];
            json!({
                "id": rc.id,
                "camera": after,
                "std": stds,
                "change_from_own_calibration": {
                    "f_mm": after.f - before.f,
                    "translation_mm": (after.translation - before.translation).as_slice(),
                    "rotation_rad": gyrocal_core::rotation::log_so3(
                        &(after.rotation * before.rotation.transpose())).as_slice(),
                },
                "residuals": adj.camera_residuals[c],
            })
        })
        .collect();
    let markers: Vec<_> = adj
        .marker_residuals
        .iter()
        .zip(&adj.markers)
        .map(|(r, x)| json!({ "adjusted_mm": x.as_slice(), "residuals": r }))
        .collect();
    let screens: Vec<_> = (0..2)
        .map(|s| {
            let p = &adj.screens[s];
            let o = adj.screen_offset() + 3 * s;
            json!({
                "normal": p.normal.as_slice(),
                "offset_mm": p.offset,
                "std": { "tilt_u_rad": std(o), "tilt_v_rad": std(o + 1), "offset_mm": std(o + 2) },
            })
        })
        .collect();
    let [ka, kb] = adj.angle_offsets();
    let shares: serde_json::Map<String, serde_json::Value> = adj
        .shares
        .iter()
        .map(|s| {
            let v: Vec<f64> = (0..s.covariance.nrows())
                .map(|k| s.covariance[(k, k)].max(0.0).sqrt())
                .collect();
            (s.name.to_owned(), json!(v))
        })
        .collect();
    let cov: Vec<Vec<f64>> = (0..adj.covariance.nrows())
        .map(|i| adj.covariance.row(i).iter().copied().collect())
        .collect();
    json!({
        "format": ADJUSTMENT_FORMAT,
        "frames": sc.frames,
        "outlier_spots": adj.outliers,
        "iterations": adj.iterations,
        "cost": adj.cost,
        "degrees_of_freedom": adj.degrees_of_freedom,
        "cameras": cameras,
        "markers": markers,
        "markers_disagreeing": adj.marker_residuals.iter().filter(|m| m.disagrees).map(|m| m.id).collect::<Vec<_>>(),
        "screens": screens,
        "beams": {
            "alpha_rad": adj.geometry.alpha,
            "alpha_std_rad": ka.map(std),
            "beta_rad": adj.geometry.beta,
            "beta_std_rad": kb.map(std),
            "separation_mm": adj.separation_mm,
            "separation_std_mm": std(adj.separation_offset()),
        },
        "parameters": names,
        "std_by_source": shares,
        "covariance": cov,
        "budget_reference": budget_reference_json(&Reference::from_adjustment(adj, rig), rig),
    })
}

/// The budget's reference of a self-calibrated rig (`Reference::from_adjustment`) as JSON: its
/// parameters' names, each source's covariance over them and the sources taken as exact, so
/// that `calibrate-gyro --cameras DIR` makes the same budget as the run that wrote DIR (the
/// joint covariance alone does not split by source).
fn budget_reference_json(reference: &Reference, rig: &Rig) -> serde_json::Value {
    let mut names: Vec<String> = rig
        .cameras
        .iter()
        .flat_map(|rc| {
            crate::files::camera_file::PARAMETER_ORDER
                .iter()
                .map(move |p| format!("{}.{p}", rc.id))
        })
        .collect();
    names.push("beams.alpha_rad".into());
    names.push("beams.beta_rad".into());
    let sources: Vec<_> = reference
        .sources
        .iter()
        .map(|s| {
            let rows: Vec<Vec<f64>> = (0..s.covariance.nrows())
                .map(|i| s.covariance.row(i).iter().copied().collect())
                .collect();
            serde_json::json!({ "name": s.name, "covariance": rows })
        })
        .collect();
    serde_json::json!({
        "parameters": names,
        "beams": reference.beams,
        "sources": sources,
        "exact": reference.exact,
    })
}

/// Why `rig-adjustment.json` cannot give the budget's reference.
#[derive(Debug, thiserror::Error)]
pub enum AdjustmentFileError {
    /// The file could not be read.
    #[error("reading {}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a rig adjustment, or not one for this rig.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        message: String,
    },
}

#[derive(serde::Deserialize)]
struct AdjustmentFileCamera {
    id: String,
    camera: Camera,
}

#[derive(serde::Deserialize)]
struct BudgetReferenceSource {
    name: String,
    covariance: Vec<Vec<f64>>,
}

#[derive(serde::Deserialize)]
struct BudgetReferenceJson {
    parameters: Vec<String>,
    beams: gyrocal_core::attitude::BeamGeometry,
    sources: Vec<BudgetReferenceSource>,
    exact: Vec<String>,
}

#[derive(serde::Deserialize)]
struct AdjustmentFile {
    format: String,
    cameras: Vec<AdjustmentFileCamera>,
    budget_reference: Option<BudgetReferenceJson>,
}

/// The budget's reference of the self-calibration in `path` (a `rig-adjustment.json` written
/// by `gyrocal calibrate-rig` or `gyrocal run`) for `rig`: the adjusted cameras and beams with
/// each source's covariance, as [`Reference::from_adjustment`] made it.
pub fn read_adjustment_reference(path: &Path, rig: &Rig) -> Result<Reference, AdjustmentFileError> {
    let invalid = |message: String| AdjustmentFileError::Invalid {
        path: path.to_owned(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|source| AdjustmentFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    let file: AdjustmentFile = serde_json::from_slice(&bytes)
        .map_err(|e| invalid(format!("not a rig adjustment ({e})")))?;
    if file.format != ADJUSTMENT_FORMAT {
        return Err(invalid(format!(
            "format {:?}, not {ADJUSTMENT_FORMAT:?}",
            file.format
        )));
    }
    let ids: Vec<&str> = file.cameras.iter().map(|c| c.id.as_str()).collect();
    let rig_ids: Vec<&str> = rig.cameras.iter().map(|c| c.id.as_str()).collect();
    if ids != rig_ids {
        return Err(invalid(format!(
            "its cameras are {ids:?}, the rig's {rig_ids:?}: it is another rig's"
        )));
    }
    let Some(b) = file.budget_reference else {
        return Err(invalid(
            "it has no budget_reference (written by an older gyrocal): run `gyrocal \
             calibrate-rig` again"
                .into(),
        ));
    };
    let n = CAMERA_PARAMS * rig.cameras.len() + 2;
    if b.parameters.len() != n {
        return Err(invalid(format!(
            "budget_reference has {} parameters, {n} expected for {} cameras",
            b.parameters.len(),
            rig.cameras.len()
        )));
    }
    let mut sources = Vec::with_capacity(b.sources.len());
    for s in b.sources {
        let Some(name) = REFERENCE_SOURCES.iter().find(|n| **n == s.name) else {
            return Err(invalid(format!(
                "budget_reference: unknown source {:?} (the sources are {})",
                s.name,
                REFERENCE_SOURCES.join(", ")
            )));
        };
        if s.covariance.len() != n || s.covariance.iter().any(|r| r.len() != n) {
            return Err(invalid(format!(
                "budget_reference: the covariance of {name} is not {n} x {n}"
            )));
        }
        let covariance = DMatrix::from_fn(n, n, |i, j| s.covariance[i][j]);
        if covariance.iter().any(|v| !v.is_finite()) {
            return Err(invalid(format!(
                "budget_reference: the covariance of {name} is not finite"
            )));
        }
        sources.push(ReferenceSource { name, covariance });
    }
    Ok(Reference {
        cameras: file.cameras.into_iter().map(|c| c.camera).collect(),
        beams: b.beams,
        sources,
        exact: b.exact,
        survey_exceeds_residuals: Vec::new(),
    })
}
