//! Camera-calibration observations from a recording: in each frame of the calibration sequence
//! one marker is lit (announced on the rig's marker topic); every camera that sees it records
//! one blob, whose centroid is that marker's image.

use crate::files::camera_file::SurveyRecord;
use crate::files::rig::Rig;
use gyrocal_core::spot::{DetectOptions, RejectedCandidate, Run, Spot, detect_spots};
use gyrocal_mcap::schemas::LitMarker;
use gyrocal_mcap::{DecodeLimits, MessageFilter, Recording, RecordingError, decode};
use std::collections::BTreeMap;
use std::path::Path;

/// Errors gathering marker observations.
#[derive(Debug, thiserror::Error)]
pub enum MarkerError {
    /// The recording could not be read (boxed: the error is large and this path is cold).
    #[error(transparent)]
    Recording(#[from] Box<RecordingError>),
    /// A marker announcement is not the expected JSON.
    #[error(
        "{topic}: message {index} is not a lit-marker announcement {{\"stamp_ns\", \"marker_id\"}}: {message}"
    )]
    Announcement {
        /// The marker topic.
        topic: String,
        /// Message index on the topic.
        index: u64,
        /// The parser's message.
        message: String,
    },
    /// An announced marker is not in the rig.
    #[error("{topic}: message {index} announces marker {marker_id}, which the rig does not list")]
    UnknownMarker {
        /// The marker topic.
        topic: String,
        /// Message index.
        index: u64,
        /// The marker id.
        marker_id: u32,
    },
    /// No calibration sequence in the recording.
    #[error(
        "no messages on the marker topic {topic}: the recording has no camera calibration sequence"
    )]
    NoSequence {
        /// The marker topic.
        topic: String,
    },
    /// Spot detection failed on a frame.
    #[error("{topic}: frame at {log_time} ns: {message}")]
    Detection {
        /// Camera topic.
        topic: String,
        /// Frame log time.
        log_time: u64,
        /// What went wrong.
        message: String,
    },
}

/// One camera's marker observations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraMarkers {
    /// Marker ids, in recording order.
    pub ids: Vec<u32>,
    /// Their surveyed positions (mm).
    pub world: Vec<[f64; 3]>,
    /// Their observed centroids (pixels).
    pub image: Vec<[f64; 2]>,
    /// Calibration frames in which the camera saw no blob (the marker is out of its view).
    pub unseen: usize,
    /// Calibration frames with more than one blob, left out as ambiguous.
    pub ambiguous: usize,
}

/// Gathers each camera's marker observations (in the order of `rig.cameras`).
pub fn marker_observations(rig: &Rig, recording: &Path) -> Result<Vec<CameraMarkers>, MarkerError> {
    let rec = Recording::open(recording).map_err(Box::new)?;
    let topic = rig.topics.marker.clone();
    let markers: BTreeMap<u32, [f64; 3]> = rig
        .all_markers()
        .into_iter()
        .map(|m| (m.id, m.world_mm))
        .collect();
    let mut lit: BTreeMap<u64, u32> = BTreeMap::new();
    for msg in rec
        .messages(&MessageFilter::all().topic(topic.clone()))
        .map_err(Box::new)?
    {
        let msg = msg.map_err(Box::new)?;
        let a = LitMarker::decode(&msg).map_err(|message| MarkerError::Announcement {
            topic: topic.clone(),
            index: msg.index,
            message,
        })?;
        if !markers.contains_key(&a.marker_id) {
            return Err(MarkerError::UnknownMarker {
                topic: topic.clone(),
                index: msg.index,
                marker_id: a.marker_id,
            });
        }
        lit.insert(msg.log_time, a.marker_id);
    }
    let (Some(&first), Some(&last)) = (lit.keys().next(), lit.keys().next_back()) else {
        return Err(MarkerError::NoSequence { topic });
    };
    let limits = DecodeLimits::default();
    let mut runs = vec![Run::EMPTY; 1 << 16];
    let mut spots = [Spot::EMPTY; 4];
    let mut rejected = [RejectedCandidate::EMPTY; 16];
    let mut out = Vec::with_capacity(rig.cameras.len());
    for cam in &rig.cameras {
        let options = DetectOptions {
            gain_e_per_dn: cam.gain_e_per_dn,
            ..DetectOptions::default()
        };
        let mut obs = CameraMarkers::default();
        let filter = MessageFilter::all()
            .topic(cam.topic.clone())
            .start(first)
            .end(last);
        for msg in rec.messages(&filter).map_err(Box::new)? {
            let msg = msg.map_err(Box::new)?;
            let Some(&id) = lit.get(&msg.log_time) else {
                continue;
            };
            let image = decode(&msg).map_err(Box::new)?;
            let mut converted = None;
            let view =
                image
                    .spot_view(&limits, &mut converted)
                    .map_err(|e| MarkerError::Detection {
                        topic: cam.topic.clone(),
                        log_time: msg.log_time,
                        message: e.to_string(),
                    })?;
            let det = detect_spots(&view, &options, &mut runs, &mut spots, &mut rejected).map_err(
                |e| MarkerError::Detection {
                    topic: cam.topic.clone(),
                    log_time: msg.log_time,
                    message: e.to_string(),
                },
            )?;
            match det.spots_found {
                0 => obs.unseen += 1,
                1 => {
                    obs.ids.push(id);
                    obs.world.push(markers[&id]);
                    obs.image.push([spots[0].centroid.x, spots[0].centroid.y]);
                }
                _ => obs.ambiguous += 1,
            }
        }
        out.push(obs);
    }
    Ok(out)
}

/// One camera calibrated from the marker sequence.
#[derive(Debug, Clone)]
pub struct CalibratedCamera {
    /// Its observations.
    pub observations: CameraMarkers,
    /// The calibration as a camera file, or why it failed.
    pub result: Result<crate::CameraFile, gyrocal_core::calibration::CalibrationError>,
}

/// Calibrates every camera of the rig (Tsai, default options) from the recording's marker
/// sequence, in the rig's order.
pub fn calibrate_cameras(
    rig: &Rig,
    recording: &Path,
) -> Result<Vec<CalibratedCamera>, MarkerError> {
    let observations = marker_observations(rig, recording)?;
    Ok(rig
        .cameras
        .iter()
        .zip(observations)
        .map(|(cam, obs)| {
            let result = gyrocal_core::calibration::calibrate_tsai(
                &obs.world,
                &obs.image,
                &cam.sensor,
                &gyrocal_core::calibration::CalibrationOptions::default(),
            )
            .and_then(|cal| {
                let mut file = crate::CameraFile::calibrated(&cal, &obs.world, &obs.image);
                let survey = SurveyRecord::new(&cal, &obs.ids, &obs.world, &obs.image)?;
                if let Some(record) = file.calibration.as_mut() {
                    record.survey = Some(survey);
                }
                Ok(file)
            });
            CalibratedCamera {
                observations: obs,
                result,
            }
        })
        .collect())
}
