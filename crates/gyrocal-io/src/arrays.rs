//! A recording or an attitude result as columns of numbers: per frame the stamp, the four spots
//! with their covariances, the attitude (Euler angles, quaternion, covariances), the position
//! and the fit's chi-square; per gyro sample the stamp and the raw output. What the Python
//! package's `read_recording` returns, kept here so that every front end reads a recording the
//! same way.
//!
//! Two kinds of input:
//! - a recording of the rig (camera images, a gyro on `sensor_msgs/msg/Imu`): the frames are
//!   computed by the pipeline ([`process_recording`]) when a rig and its calibrated cameras
//!   are given, and the gyro is read from the rig's gyro topic (or the one IMU topic);
//! - an attitude result (`gyrocal attitude`'s MCAP, [`crate::pipeline::output`]): the frames
//!   are read back from its pose, spot and attitude topics; its skipped frames are listed.
//!
//! Times: header stamps in ns as recorded, and seconds relative to an epoch (by default the
//! first frame's stamp, else the first gyro sample's), as the gyro calibration wants them.

use crate::files::rig::Rig;
use crate::gyro::GyroReadStats;
use crate::pipeline::output::{ATTITUDE_TOPIC, POSE_COVARIANCE_TOPIC, SKIPPED_TOPIC, SPOTS_TOPIC};
use crate::pipeline::{FrameRecord, PipelineError, PipelineOptions, PipelineSummary};
use gyrocal_core::attitude::{
    matrix_to_euler, matrix_to_quaternion, quaternion_to_matrix, rotation_vector_jacobian,
};
use gyrocal_core::camera::Camera;
use gyrocal_mcap::results::{self, ResultMessage};
use gyrocal_mcap::{
    Decoded, MessageFilter, PoseWithCovarianceStamped, Recording, RecordingError, Ros2Message,
    decode,
};
use nalgebra::Matrix3;
use std::collections::BTreeMap;
use std::path::Path;

/// The `sensor_msgs/msg/Imu` schema name.
const IMU_SCHEMA: &str = "sensor_msgs/msg/Imu";

/// What a file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    /// A recording of the rig (images, gyro).
    Recording,
    /// An attitude result (`gyrocal attitude`'s MCAP).
    AttitudeResult,
}

impl SourceKind {
    /// `"recording"` or `"attitude"`.
    pub fn name(self) -> &'static str {
        match self {
            SourceKind::Recording => "recording",
            SourceKind::AttitudeResult => "attitude",
        }
    }
}

/// What to read.
#[derive(Debug, Clone, Copy, Default)]
pub struct ArrayRequest<'a> {
    /// The rig: needed to compute the attitude from a recording's images, and names the gyro's
    /// topic.
    pub rig: Option<&'a Rig>,
    /// The rig's cameras (calibrated, rig order); default the rig's calibration files.
    pub cameras: Option<&'a [Camera]>,
    /// Topics to read; `None` for everything that applies. Every name must be in the file.
    pub topics: Option<&'a [String]>,
    /// Earliest log time (ns, inclusive).
    pub start_ns: Option<u64>,
    /// Latest log time (ns, inclusive).
    pub end_ns: Option<u64>,
    /// Epoch of the times in seconds (ns); default the first frame's stamp, else the first
    /// gyro sample's.
    pub epoch_ns: Option<i64>,
    /// Pipeline worker threads (0: one per core).
    pub threads: usize,
}

/// Per-frame columns, one entry per frame with a pose, in stamp order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameArrays {
    /// Header stamp (ns, camera clock).
    pub stamp_ns: Vec<i64>,
    /// `stamp - epoch` (s).
    pub t_s: Vec<f64>,
    /// The spots `[A1, A2, B1, B2]` in {W} (mm).
    pub spots_mm: Vec<[[f64; 3]; 4]>,
    /// Their covariances (mm^2).
    pub spot_cov_mm2: Vec<[[[f64; 3]; 3]; 4]>,
    /// `[yaw, pitch, roll]` (rad, eq. 2).
    pub euler_rad: Vec<[f64; 3]>,
    /// Their covariance (rad^2); NaN at gimbal lock.
    pub euler_cov_rad2: Vec<[[f64; 3]; 3]>,
    /// World-to-body quaternion `[w, x, y, z]` (Hamilton, `w >= 0`).
    pub quaternion: Vec<[f64; 4]>,
    /// Covariance of the body-frame rotation error `eps` (`B <- exp(-[eps x]) B`), rad^2.
    pub rotation_cov_body_rad2: Vec<[[f64; 3]; 3]>,
    /// The model's origin in {W} (mm).
    pub position_mm: Vec<[f64; 3]>,
    /// Its covariance (mm^2).
    pub position_cov_mm2: Vec<[[f64; 3]; 3]>,
    /// Chi-square of the attitude fit (NaN when a result file does not give it).
    pub chi2: Vec<f64>,
}

/// The gyro's samples, in stamp order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GyroArrays {
    /// The topic read.
    pub topic: String,
    /// Header stamp (ns, gyro clock).
    pub stamp_ns: Vec<i64>,
    /// `stamp - epoch` (s).
    pub t_s: Vec<f64>,
    /// Raw output (`angular_velocity`), the gyro's units.
    pub raw: Vec<[f64; 3]>,
    /// Not finite (kept, flagged).
    pub invalid: Vec<bool>,
    /// Counts.
    pub stats: GyroReadStats,
}

/// A file as columns.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingArrays {
    /// What the file is.
    pub kind: SourceKind,
    /// Epoch of the times in seconds (ns).
    pub epoch_ns: i64,
    /// The frames with a pose.
    pub frames: FrameArrays,
    /// Frames without a pose: stamp (ns) and why.
    pub skipped: Vec<(i64, String)>,
    /// The gyro, when the file has one and it was read.
    pub gyro: Option<GyroArrays>,
    /// The pipeline's totals, when it ran.
    pub summary: Option<PipelineSummary>,
}

/// Why a file could not be read into columns.
#[derive(Debug, thiserror::Error)]
pub enum ArraysError {
    /// The file could not be read (boxed: large and cold).
    #[error(transparent)]
    Recording(#[from] Box<RecordingError>),
    /// The pipeline failed.
    #[error(transparent)]
    Pipeline(#[from] Box<PipelineError>),
    /// A message is not what its topic should carry.
    #[error("{path}: topic {topic}, message {index}: {message}")]
    Message {
        /// The file.
        path: String,
        /// The topic.
        topic: String,
        /// Index on the topic.
        index: u64,
        /// What is wrong.
        message: String,
    },
    /// The request does not fit the file.
    #[error("{0}")]
    Request(String),
}

fn rows3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

fn stamp_i64(ns: i128) -> i64 {
    ns.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64
}

/// Covariance of `(yaw, pitch, roll)` from that of the world-frame rotation vector `delta`
/// (`delta = J d(angles)`); NaN where `J` is singular (gimbal lock).
fn euler_covariance(yaw: f64, pitch: f64, world: &Matrix3<f64>) -> Matrix3<f64> {
    match rotation_vector_jacobian(yaw, pitch).try_inverse() {
        Some(ji) if pitch.cos().abs() > 1e-12 => {
            let c = ji * world * ji.transpose();
            (c + c.transpose()) * 0.5
        }
        _ => Matrix3::repeat(f64::NAN),
    }
}

impl FrameArrays {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.stamp_ns.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.stamp_ns.is_empty()
    }

    /// Appends one frame: `b` the world-to-body matrix, `rot_world` the covariance of the
    /// world-frame rotation vector (rad^2); `euler_cov` when the estimator gave it.
    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        stamp_ns: i64,
        spots: [[f64; 3]; 4],
        spot_cov: [[[f64; 3]; 3]; 4],
        b: &Matrix3<f64>,
        rot_world: &Matrix3<f64>,
        euler_cov: Option<Matrix3<f64>>,
        position: [f64; 3],
        position_cov: [[f64; 3]; 3],
        chi2: f64,
    ) {
        let (yaw, pitch, roll) = matrix_to_euler(b);
        let ec = euler_cov.unwrap_or_else(|| euler_covariance(yaw, pitch, rot_world));
        let body = b * rot_world * b.transpose();
        self.stamp_ns.push(stamp_ns);
        self.spots_mm.push(spots);
        self.spot_cov_mm2.push(spot_cov);
        self.euler_rad.push([yaw, pitch, roll]);
        self.euler_cov_rad2.push(rows3(&ec));
        self.quaternion.push(matrix_to_quaternion(b));
        self.rotation_cov_body_rad2
            .push(rows3(&((body + body.transpose()) * 0.5)));
        self.position_mm.push(position);
        self.position_cov_mm2.push(position_cov);
        self.chi2.push(chi2);
    }

    /// Appends a pipeline frame with a pose (others are ignored).
    fn push_record(&mut self, r: &FrameRecord) {
        let Ok(a) = &r.result else { return };
        let att = &a.pose.attitude;
        let pos = &a.pose.position;
        self.push(
            stamp_i64(r.stamp_ns),
            a.spots.spots.map(|p| [p.x, p.y, p.z]),
            a.spots.covariances.map(|c| rows3(&c)),
            &att.matrix,
            &att.rotation_covariance,
            att.euler_covariance.or(Some(Matrix3::repeat(f64::NAN))),
            [pos.origin.x, pos.origin.y, pos.origin.z],
            rows3(&pos.origin_covariance),
            att.chi2,
        );
    }
}

/// `(topic, schema name)` of every channel of `rec`.
fn channels(rec: &Recording) -> Result<Vec<(String, String)>, ArraysError> {
    Ok(match rec.channels() {
        Some(c) => c
            .iter()
            .map(|c| (c.topic.clone(), c.schema_name().to_owned()))
            .collect(),
        // A file without a usable summary: one scan lists its topics.
        None => rec
            .summary()
            .map_err(Box::new)?
            .topics
            .iter()
            .map(|t| (t.topic.clone(), t.schema_name.clone()))
            .collect(),
    })
}

/// Reads `path` into columns (see the module's documentation). `progress` is called with the
/// fraction of the recording the pipeline has read (0 to 1).
pub fn read_arrays(
    path: &Path,
    request: &ArrayRequest<'_>,
    progress: &mut dyn FnMut(f64),
) -> Result<RecordingArrays, ArraysError> {
    if let (Some(s), Some(e)) = (request.start_ns, request.end_ns)
        && s > e
    {
        return Err(ArraysError::Request(format!(
            "start ({s} ns) is after end ({e} ns)"
        )));
    }
    let rec = Recording::open(path).map_err(Box::new)?;
    let present = channels(&rec)?;
    let has = |topic: &str| present.iter().any(|(t, _)| t == topic);
    if let Some(topics) = request.topics {
        let missing: Vec<&str> = topics
            .iter()
            .filter(|t| !has(t))
            .map(String::as_str)
            .collect();
        if !missing.is_empty() {
            let all: Vec<&str> = present.iter().map(|(t, _)| t.as_str()).collect();
            return Err(ArraysError::Request(format!(
                "{}: no topic {} (the file has {})",
                path.display(),
                missing.join(", "),
                all.join(", ")
            )));
        }
    }
    let wanted = |topic: &str| request.topics.is_none_or(|t| t.iter().any(|x| x == topic));
    let filter = {
        let mut f = MessageFilter::all();
        f.start = request.start_ns;
        f.end = request.end_ns;
        f
    };
    if has(POSE_COVARIANCE_TOPIC) {
        let (frames, skipped) = read_result(&rec, path, &filter, request.epoch_ns, &has)?;
        let epoch = request
            .epoch_ns
            .or(frames.stamp_ns.first().copied())
            .unwrap_or(0);
        return Ok(RecordingArrays {
            kind: SourceKind::AttitudeResult,
            epoch_ns: epoch,
            frames,
            skipped,
            gyro: None,
            summary: None,
        });
    }
    // A recording: frames from the images when a rig is given and its camera topics are read.
    let mut frames = FrameArrays::default();
    let mut skipped = Vec::new();
    let mut summary = None;
    if let Some(rig) = request.rig {
        let cam_topics: Vec<&str> = rig.cameras.iter().map(|c| c.topic.as_str()).collect();
        let read = cam_topics.iter().filter(|t| wanted(t)).count();
        if read > 0 && read < cam_topics.len() {
            return Err(ArraysError::Request(format!(
                "the attitude needs the images of every camera of the rig: give all of {} in \
                 topics, or none",
                cam_topics.join(", ")
            )));
        }
        if read == cam_topics.len() {
            let owned: Vec<Camera>;
            let cameras = match request.cameras {
                Some(c) => c,
                None => {
                    owned = rig
                        .cameras
                        .iter()
                        .map(|c| {
                            c.model.ok_or_else(|| {
                                ArraysError::Request(format!(
                                    "camera {} of the rig has no calibration file; give the \
                                     rig's cameras",
                                    c.id
                                ))
                            })
                        })
                        .collect::<Result<_, _>>()?;
                    &owned
                }
            };
            let mut options = PipelineOptions::for_rig(rig);
            options.start_ns = request.start_ns;
            options.end_ns = request.end_ns;
            options.threads = request.threads;
            summary = Some(
                crate::pipeline::process_recording(
                    rig,
                    cameras,
                    path,
                    &options,
                    &mut |r| {
                        match &r.result {
                            Ok(_) => frames.push_record(r),
                            Err(e) => skipped.push((stamp_i64(r.stamp_ns), e.to_string())),
                        }
                        Ok(())
                    },
                    &mut |p| progress(p.fraction),
                )
                .map_err(Box::new)?,
            );
        }
    }
    // The gyro: the rig's topic, else the one IMU topic of the file.
    let gyro_topic = match request.rig {
        Some(rig) => has(&rig.topics.gyro).then(|| rig.topics.gyro.clone()),
        None => {
            let imu: Vec<&String> = present
                .iter()
                .filter(|(t, s)| s == IMU_SCHEMA && wanted(t))
                .map(|(t, _)| t)
                .collect();
            match imu.as_slice() {
                [] => None,
                [one] => Some((*one).clone()),
                many => {
                    let names: Vec<&str> = many.iter().map(|s| s.as_str()).collect();
                    return Err(ArraysError::Request(format!(
                        "{} has several {IMU_SCHEMA} topics ({}); choose one in topics or \
                         give the rig",
                        path.display(),
                        names.join(", ")
                    )));
                }
            }
        }
    }
    .filter(|t| wanted(t));
    let mut gyro = match gyro_topic {
        Some(topic) => Some(read_gyro_arrays(&rec, path, &topic, &filter)?),
        None => None,
    };
    let epoch = request
        .epoch_ns
        .or(frames.stamp_ns.first().copied())
        .or(gyro.as_ref().and_then(|g| g.stamp_ns.first().copied()))
        .unwrap_or(0);
    frames.t_s = frames
        .stamp_ns
        .iter()
        .map(|&s| (i128::from(s) - i128::from(epoch)) as f64 * 1e-9)
        .collect();
    if let Some(g) = &mut gyro {
        g.t_s = g
            .stamp_ns
            .iter()
            .map(|&s| (i128::from(s) - i128::from(epoch)) as f64 * 1e-9)
            .collect();
    }
    Ok(RecordingArrays {
        kind: SourceKind::Recording,
        epoch_ns: epoch,
        frames,
        skipped,
        gyro,
        summary,
    })
}

/// The `sensor_msgs/msg/Imu` samples of `topic` (as [`crate::gyro::read_gyro`] reads them,
/// with the log-time filter and the stamps kept): non-finite samples are kept and flagged,
/// samples whose stamp does not increase are dropped and counted.
fn read_gyro_arrays(
    rec: &Recording,
    path: &Path,
    topic: &str,
    filter: &MessageFilter,
) -> Result<GyroArrays, ArraysError> {
    let mut out = GyroArrays {
        topic: topic.to_owned(),
        ..GyroArrays::default()
    };
    let filter = filter.clone().topic(topic);
    for msg in rec.messages(&filter).map_err(Box::new)? {
        let msg = msg.map_err(Box::new)?;
        let imu = match decode(&msg).map_err(Box::new)? {
            Decoded::Imu(i) => i,
            other => {
                return Err(ArraysError::Message {
                    path: path.display().to_string(),
                    topic: topic.into(),
                    index: msg.index,
                    message: format!("not a {IMU_SCHEMA} ({other:?})"),
                });
            }
        };
        let stamp = stamp_i64(imu.header.stamp.as_nanos());
        if out.stamp_ns.last().is_some_and(|&p| stamp <= p) {
            out.stats.out_of_order += 1;
            continue;
        }
        let v = imu.angular_velocity;
        let raw = [v.x, v.y, v.z];
        let invalid = !raw.iter().all(|x| x.is_finite());
        out.stats.invalid += usize::from(invalid);
        out.stamp_ns.push(stamp);
        out.raw.push(raw);
        out.invalid.push(invalid);
    }
    out.stats.samples = out.stamp_ns.len();
    let mut gaps: Vec<i64> = out.stamp_ns.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_unstable();
    out.stats.median_interval_s = gaps.get(gaps.len() / 2).map_or(0.0, |&g| g as f64 * 1e-9);
    Ok(out)
}

/// A frame's four spots (mm) and their covariances (mm^2).
type Spots = ([[f64; 3]; 4], [[[f64; 3]; 3]; 4]);

/// One frame of a result file, gathered from its topics by log time.
#[derive(Default)]
struct ResultFrame {
    /// The pose and its message's index on its topic.
    pose: Option<(u64, PoseWithCovarianceStamped)>,
    spots: Option<Spots>,
    chi2: Option<f64>,
}

/// The spots of a `gyrocal.Spots` message.
fn parse_spots(m: &results::Spots) -> Result<Spots, String> {
    if m.spots.len() != 4 {
        return Err(format!("{} spots where four are expected", m.spots.len()));
    }
    let mut pos = [[0.0; 3]; 4];
    let mut cov = [[[0.0; 3]; 3]; 4];
    for (s, spot) in m.spots.iter().enumerate() {
        pos[s] = [spot.x_mm, spot.y_mm, spot.z_mm];
        if spot.covariance_mm2.len() != 9 {
            return Err(format!(
                "spots[{s}].covariance_mm2 has {} numbers where 9 are expected",
                spot.covariance_mm2.len()
            ));
        }
        for i in 0..3 {
            for j in 0..3 {
                cov[s][i][j] = spot.covariance_mm2[3 * i + j];
            }
        }
    }
    Ok((pos, cov))
}

/// The frames and skipped frames of an attitude result.
fn read_result(
    rec: &Recording,
    path: &Path,
    filter: &MessageFilter,
    epoch_ns: Option<i64>,
    has: &dyn Fn(&str) -> bool,
) -> Result<(FrameArrays, Vec<(i64, String)>), ArraysError> {
    // A topic without messages may be missing altogether (no frame was skipped).
    let topics = [
        POSE_COVARIANCE_TOPIC,
        SPOTS_TOPIC,
        ATTITUDE_TOPIC,
        SKIPPED_TOPIC,
    ]
    .into_iter()
    .filter(|t| has(t));
    let filter = filter.clone().topics(topics);
    let mut by_time: BTreeMap<u64, ResultFrame> = BTreeMap::new();
    let mut skipped = Vec::new();
    for msg in rec.messages(&filter).map_err(Box::new)? {
        let msg = msg.map_err(Box::new)?;
        let bad = |message: String| ArraysError::Message {
            path: path.display().to_string(),
            topic: msg.topic().to_owned(),
            index: msg.index,
            message,
        };
        match msg.topic() {
            POSE_COVARIANCE_TOPIC => {
                let p = PoseWithCovarianceStamped::from_cdr(&msg.data)
                    .map_err(|e| bad(e.to_string()))?;
                by_time.entry(msg.log_time).or_default().pose = Some((msg.index, p));
            }
            SPOTS_TOPIC => {
                let m = results::Spots::decode_message(&msg.data).map_err(&bad)?;
                let s = parse_spots(&m).map_err(bad)?;
                by_time.entry(msg.log_time).or_default().spots = Some(s);
            }
            ATTITUDE_TOPIC => {
                let a = results::Attitude::decode_message(&msg.data).map_err(bad)?;
                by_time.entry(msg.log_time).or_default().chi2 = Some(a.chi2);
            }
            _ => {
                let m = results::SkippedFrame::decode_message(&msg.data).map_err(bad)?;
                let t = results::stamp_ns(m.timestamp.as_ref());
                skipped.push((stamp_i64(t), m.reason));
            }
        }
    }
    let mut frames = FrameArrays::default();
    for f in by_time.into_values() {
        let Some((index, p)) = f.pose else { continue };
        let (spots, spot_cov) = f
            .spots
            .unwrap_or(([[f64::NAN; 3]; 4], [[[f64::NAN; 3]; 3]; 4]));
        let q = p.orientation;
        // The message carries the body-to-world orientation, the conjugate of B's quaternion.
        let b =
            quaternion_to_matrix(&[q.w, -q.x, -q.y, -q.z]).map_err(|e| ArraysError::Message {
                path: path.display().to_string(),
                topic: POSE_COVARIANCE_TOPIC.into(),
                index,
                message: e.to_string(),
            })?;
        let c = &p.covariance;
        let rot = Matrix3::from_fn(|i, j| c[6 * (i + 3) + j + 3]);
        let pos_cov = std::array::from_fn(|i| std::array::from_fn(|j| c[6 * i + j] * 1e6));
        frames.push(
            stamp_i64(p.header.stamp.as_nanos()),
            spots,
            spot_cov,
            &b,
            &rot,
            None,
            [p.position.x * 1e3, p.position.y * 1e3, p.position.z * 1e3],
            pos_cov,
            f.chi2.unwrap_or(f64::NAN),
        );
    }
    let epoch = epoch_ns.or(frames.stamp_ns.first().copied()).unwrap_or(0);
    frames.t_s = frames
        .stamp_ns
        .iter()
        .map(|&s| (i128::from(s) - i128::from(epoch)) as f64 * 1e-9)
        .collect();
    skipped.sort_by_key(|s| s.0);
    Ok((frames, skipped))
}
