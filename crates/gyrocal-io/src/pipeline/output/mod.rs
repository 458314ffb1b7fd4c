//! The attitude trajectory written out: an MCAP file that Foxglove and rerun draw and a CSV
//! table (see `docs/recording-format.md`, "Attitude output").
//!
//! MCAP topics (every message at log time = its frame's header stamp; the rig's at the first
//! frame's). Foxglove schemas from the Foxglove SDK and gyrocal's own [`gyrocal_mcap::results`]
//! are protobuf, the pose with its covariance ROS 2 CDR:
//! - the rig, once: [`RIG_TRANSFORMS_TOPIC`] (`foxglove.FrameTransforms`, `world` to each
//!   camera and screen), `/gyrocal/<camera>/calibration` (`foxglove.CameraCalibration`),
//!   [`RIG_SCENE_TOPIC`] (`foxglove.SceneUpdate`: screens, markers), [`SCREENS_TOPIC`]
//!   (`foxglove.PointCloud`, the screens' outlines);
//! - per posed frame: [`TRANSFORM_TOPIC`] (`foxglove.FrameTransform`, `world` to `model`),
//!   [`POSE_TOPIC`] (`foxglove.PoseInFrame`), [`POSE_COVARIANCE_TOPIC`]
//!   (`geometry_msgs/msg/PoseWithCovarianceStamped`, the full 6x6 covariance),
//!   [`ATTITUDE_TOPIC`] (`gyrocal.Attitude`: Euler angles with their standard deviations,
//!   position, chi-square), [`SPOTS_TOPIC`] (`gyrocal.Spots`), [`SCENE_TOPIC`]
//!   (`foxglove.SceneUpdate`: spots and beams), [`SPOT_POINTS_TOPIC`] (`foxglove.PointCloud`);
//! - per frame and camera: `/gyrocal/<camera>/annotations` (`foxglove.ImageAnnotations`: the
//!   blobs, and the spots reprojected);
//! - per frame without a pose: [`SKIPPED_TOPIC`] (`gyrocal.SkippedFrame`).
//!
//! Both files are written to temporary files beside their destinations and moved into place by
//! [`AttitudeWriter::finish`]; an existing file is replaced only with `force`.
//! [`AttitudeWriter::tee`] streams the same channels live.

pub mod scene;

use crate::files::rig::Rig;
use crate::pipeline::FrameRecord;
use crate::pipeline::views::RigViews;
use foxglove::Encode;
use foxglove::schemas::{FrameTransform, Pose as FxPose, PoseInFrame, Timestamp};
use gyrocal_core::association::AssociatedFrame;
use gyrocal_core::attitude::SPOT_NAMES;
use gyrocal_core::camera::Camera;
use gyrocal_mcap::results::{
    self, Attitude, Blob, CameraBlobs, SkippedFrame, Spot, SpotView, Spots,
};
use gyrocal_mcap::{
    Header, PoseWithCovarianceStamped, Quaternion, RecordingError, RecordingWriter, Time,
    Vector3 as RosVector3, WriterOptions,
};
use gyrocal_output::write::{WriteError, output_tempfile_builder};
use scene::{MODEL_FRAME, WORLD_FRAME, fox_time};
use std::io::Write;
use std::path::{Path, PathBuf};

/// `foxglove.FrameTransform`, `world` to `model`.
pub const TRANSFORM_TOPIC: &str = "/gyrocal/model/transform";
/// `foxglove.PoseInFrame` of the model in `world`.
pub const POSE_TOPIC: &str = "/gyrocal/model/pose";
/// `geometry_msgs/msg/PoseWithCovarianceStamped` of the model in `world`.
pub const POSE_COVARIANCE_TOPIC: &str = "/gyrocal/model/pose_covariance";
/// `gyrocal.Attitude`: plottable numbers.
pub const ATTITUDE_TOPIC: &str = "/gyrocal/attitude";
/// `gyrocal.Spots`: the spots in space and the blobs.
pub const SPOTS_TOPIC: &str = "/gyrocal/spots";
/// `gyrocal.SkippedFrame`: frames without a pose.
pub const SKIPPED_TOPIC: &str = "/gyrocal/skipped";
/// `foxglove.SceneUpdate`: each posed frame's spots and beams.
pub const SCENE_TOPIC: &str = "/gyrocal/scene";
/// `foxglove.PointCloud`: each posed frame's four spots.
pub const SPOT_POINTS_TOPIC: &str = "/gyrocal/spots/points";
/// `foxglove.FrameTransforms`: `world` to each camera and screen, once.
pub const RIG_TRANSFORMS_TOPIC: &str = "/gyrocal/rig/transforms";
/// `foxglove.SceneUpdate`: the screens and markers, once.
pub const RIG_SCENE_TOPIC: &str = "/gyrocal/rig/scene";
/// `foxglove.PointCloud`: the screens' outlines, once.
pub const SCREENS_TOPIC: &str = "/gyrocal/rig/screens";

/// `foxglove.CameraCalibration` of the camera `id`.
pub fn calibration_topic(id: &str) -> String {
    format!("/gyrocal/{id}/calibration")
}

/// `foxglove.ImageAnnotations` on the images of the camera `id`.
pub fn annotations_topic(id: &str) -> String {
    format!("/gyrocal/{id}/annotations")
}

/// The CSV table's columns.
pub const CSV_COLUMNS: &[&str] = &[
    "frame",
    "stamp_ns",
    "status",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "yaw_std_arcsec",
    "pitch_std_arcsec",
    "roll_std_arcsec",
    "qw",
    "qx",
    "qy",
    "qz",
    "x_mm",
    "y_mm",
    "z_mm",
    "x_std_mm",
    "y_std_mm",
    "z_std_mm",
    "separation_mm",
    "chi2",
    "A1_x_mm",
    "A1_y_mm",
    "A1_z_mm",
    "A2_x_mm",
    "A2_y_mm",
    "A2_z_mm",
    "B1_x_mm",
    "B1_y_mm",
    "B1_z_mm",
    "B2_x_mm",
    "B2_y_mm",
    "B2_z_mm",
];

/// Errors writing the output.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The MCAP writer failed.
    #[error(transparent)]
    Recording(#[from] Box<RecordingError>),
    /// The CSV file failed.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// The rig and cameras do not fit together.
    #[error("attitude output: {0}")]
    Rig(String),
}

/// Writes the attitude MCAP and CSV.
#[derive(Debug)]
pub struct AttitudeWriter {
    mcap: RecordingWriter,
    csv: std::io::BufWriter<tempfile::NamedTempFile>,
    csv_path: PathBuf,
    force: bool,
    rig: Rig,
    cameras: Vec<Camera>,
    views: RigViews,
    /// The rig's messages (topic, bytes), once written: sent again to the live view every
    /// second, for viewers that connect late.
    statics: Option<Vec<(String, Vec<u8>)>>,
    /// Log time the statics last went to the live view (ns).
    statics_live_ns: u64,
}

fn time(ns: i128) -> Time {
    Time::from_nanos(ns.clamp(0, i128::from(u64::MAX)) as u64)
}

fn encoded<T: Encode>(m: &T) -> Vec<u8> {
    let mut out = Vec::with_capacity(m.encoded_len().unwrap_or(256));
    // Protobuf encoding into a growing vector does not fail.
    let _ = m.encode(&mut out);
    out
}

/// The `gyrocal.Attitude` message of a posed frame (`None` without a pose): what the file's
/// `/gyrocal/attitude` carries, for a viewer that follows a run as it goes.
pub fn attitude_message(r: &FrameRecord) -> Option<Attitude> {
    r.result.as_ref().ok().map(|a| attitude_of(r, a))
}

fn attitude_of(r: &FrameRecord, a: &AssociatedFrame) -> Attitude {
    let att = &a.pose.attitude;
    let pos = &a.pose.position;
    let deg = |v: f64| v.to_degrees();
    let arcsec = |v: f64| v.to_degrees() * 3600.0;
    let std = att.std();
    let pstd = [0, 1, 2].map(|i| pos.origin_covariance[(i, i)].max(0.0).sqrt());
    Attitude {
        timestamp: Some(results::timestamp(r.stamp_ns)),
        frame: r.frame,
        yaw_deg: deg(att.yaw),
        pitch_deg: deg(att.pitch),
        roll_deg: deg(att.roll),
        yaw_std_arcsec: std.map(|s| arcsec(s[0])),
        pitch_std_arcsec: std.map(|s| arcsec(s[1])),
        roll_std_arcsec: std.map(|s| arcsec(s[2])),
        x_mm: pos.origin.x,
        y_mm: pos.origin.y,
        z_mm: pos.origin.z,
        x_std_mm: pstd[0],
        y_std_mm: pstd[1],
        z_std_mm: pstd[2],
        separation_mm: pos.separation,
        chi2: att.chi2,
        chi2_dof: if pos.separation_variance.is_some() {
            1
        } else {
            2
        },
    }
}

impl AttitudeWriter {
    /// Opens the outputs for a run on `rig` measured with `cameras` (rig order). Refuses
    /// existing files unless `force` (before writing anything).
    pub fn create(
        mcap: &Path,
        csv: &Path,
        rig: &Rig,
        cameras: &[Camera],
        force: bool,
    ) -> Result<Self, OutputError> {
        let views = RigViews::new(rig).map_err(OutputError::Rig)?;
        if cameras.len() != rig.cameras.len() {
            return Err(OutputError::Rig(format!(
                "{} cameras for the rig's {}",
                cameras.len(),
                rig.cameras.len()
            )));
        }
        for p in [mcap, csv] {
            if !force && p.exists() {
                return Err(WriteError::Exists { path: p.to_owned() }.into());
            }
        }
        let io = |path: &Path| {
            let path = path.to_owned();
            move |source| WriteError::Io { path, source }
        };
        let dir = match csv.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
            _ => PathBuf::from("."),
        };
        let temp = output_tempfile_builder(".csv")
            .tempfile_in(&dir)
            .map_err(io(csv))?;
        let mut out = std::io::BufWriter::new(temp);
        writeln!(out, "{}", CSV_COLUMNS.join(",")).map_err(io(csv))?;
        let writer = RecordingWriter::create(
            mcap,
            WriterOptions {
                force,
                // Foxglove and gyrocal messages beside the ROS 2 one: not a `ros2` profile file.
                profile: String::new(),
                ..WriterOptions::default()
            },
        )
        .map_err(Box::new)?;
        Ok(AttitudeWriter {
            mcap: writer,
            csv: out,
            csv_path: csv.to_owned(),
            force,
            rig: rig.clone(),
            cameras: cameras.to_vec(),
            views,
            statics: None,
            statics_live_ns: 0,
        })
    }

    /// Streams every channel written from now on to `context` as well (the live view).
    pub fn tee(&mut self, sink: gyrocal_mcap::LiveSink) {
        self.mcap.tee(sink);
    }

    fn put<T: Encode>(&mut self, topic: &str, log: u64, msg: &T) -> Result<(), OutputError> {
        self.mcap
            .write_encoded(topic, log, log, msg)
            .map_err(|e| Box::new(e).into())
    }

    /// The rig's messages, before the first frame's and at its log time; then, to the live
    /// view only, again every second.
    fn write_statics(&mut self, log: u64, stamp: Timestamp) -> Result<(), OutputError> {
        if let Some(statics) = &self.statics {
            if log.saturating_sub(self.statics_live_ns) >= 1_000_000_000 {
                for (topic, bytes) in statics {
                    self.mcap.log_live(topic, log, bytes);
                }
                self.statics_live_ns = log;
            }
            return Ok(());
        }
        let mut statics = Vec::new();
        let tf = scene::rig_transforms(&self.rig, &self.cameras, stamp);
        statics.push((RIG_TRANSFORMS_TOPIC.to_owned(), encoded(&tf)));
        self.put(RIG_TRANSFORMS_TOPIC, log, &tf)?;
        for i in 0..self.cameras.len() {
            let id = self.rig.cameras[i].id.clone();
            let cal = scene::camera_calibration(&id, &self.cameras[i], stamp);
            let topic = calibration_topic(&id);
            statics.push((topic.clone(), encoded(&cal)));
            self.put(&topic, log, &cal)?;
        }
        let rig_scene = scene::rig_scene(&self.rig, stamp);
        statics.push((RIG_SCENE_TOPIC.to_owned(), encoded(&rig_scene)));
        self.put(RIG_SCENE_TOPIC, log, &rig_scene)?;
        let outlines = scene::point_cloud(WORLD_FRAME, stamp, &scene::screen_outlines(&self.rig));
        statics.push((SCREENS_TOPIC.to_owned(), encoded(&outlines)));
        self.put(SCREENS_TOPIC, log, &outlines)?;
        self.statics = Some(statics);
        self.statics_live_ns = log;
        Ok(())
    }

    /// Every camera's blobs of a frame.
    fn camera_blobs(&self, r: &FrameRecord) -> Vec<CameraBlobs> {
        self.rig
            .cameras
            .iter()
            .zip(&r.blobs)
            .map(|(c, b)| CameraBlobs {
                camera: c.id.clone(),
                blobs: b
                    .iter()
                    .map(|s| Blob {
                        u_px: s.pixel.x,
                        v_px: s.pixel.y,
                        covariance_px2: s.covariance.transpose().as_slice().to_vec(),
                    })
                    .collect(),
            })
            .collect()
    }

    fn csv_line(&mut self, line: &str) -> Result<(), OutputError> {
        writeln!(self.csv, "{line}").map_err(|source| {
            WriteError::Io {
                path: self.csv_path.clone(),
                source,
            }
            .into()
        })
    }

    /// Writes one frame.
    pub fn write(&mut self, r: &FrameRecord) -> Result<(), OutputError> {
        let log = u64::try_from(r.stamp_ns.max(0)).unwrap_or(u64::MAX);
        let stamp = fox_time(r.stamp_ns);
        self.write_statics(log, stamp)?;
        let posed = r.result.as_ref().ok();
        for i in 0..self.cameras.len() {
            let blobs = r.blobs.get(i).map_or(&[][..], Vec::as_slice);
            let ann = scene::image_annotations(&self.cameras[i], blobs, posed, stamp);
            let topic = annotations_topic(&self.rig.cameras[i].id);
            self.put(&topic, log, &ann)?;
        }
        let a = match &r.result {
            Ok(a) => a,
            Err(e) => {
                let reason = e.to_string();
                let msg = SkippedFrame {
                    timestamp: Some(results::timestamp(r.stamp_ns)),
                    frame: r.frame,
                    reason: reason.clone(),
                    cameras: self.camera_blobs(r),
                };
                self.put(SKIPPED_TOPIC, log, &msg)?;
                let mut row = vec![
                    r.frame.to_string(),
                    r.stamp_ns.to_string(),
                    format!("\"{}\"", reason.replace('"', "'")),
                ];
                row.resize(CSV_COLUMNS.len(), String::new());
                return self.csv_line(&row.join(","));
            }
        };
        let att = &a.pose.attitude;
        let pos = &a.pose.position;
        // The model's orientation in the world is B^T: the conjugate of B's quaternion.
        let [w, x, y, z] = att.quaternion();
        let (qx, qy, qz, qw) = (-x, -y, -z, w);
        let o = pos.origin / 1000.0;
        let translation = foxglove::schemas::Vector3 {
            x: o.x,
            y: o.y,
            z: o.z,
        };
        let rotation = foxglove::schemas::Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        };
        self.put(
            TRANSFORM_TOPIC,
            log,
            &FrameTransform {
                timestamp: Some(stamp),
                parent_frame_id: WORLD_FRAME.into(),
                child_frame_id: MODEL_FRAME.into(),
                translation: Some(translation),
                rotation: Some(rotation),
            },
        )?;
        self.put(
            POSE_TOPIC,
            log,
            &PoseInFrame {
                timestamp: Some(stamp),
                frame_id: WORLD_FRAME.into(),
                pose: Some(FxPose {
                    position: Some(translation),
                    orientation: Some(rotation),
                }),
            },
        )?;
        // 6x6 over (position m, world-frame rotation vector rad).
        let mut cov = [0.0; 36];
        let pc = pos.origin_covariance * 1e-6;
        let xc = pos.origin_rotation_covariance * 1e-3;
        let rc = att.rotation_covariance;
        for i in 0..3 {
            for j in 0..3 {
                cov[6 * i + j] = pc[(i, j)];
                cov[6 * i + j + 3] = xc[(i, j)];
                cov[6 * (i + 3) + j] = xc[(j, i)];
                cov[6 * (i + 3) + j + 3] = rc[(i, j)];
            }
        }
        self.mcap
            .write_ros2(
                POSE_COVARIANCE_TOPIC,
                log,
                log,
                &PoseWithCovarianceStamped {
                    header: Header {
                        stamp: time(r.stamp_ns),
                        frame_id: WORLD_FRAME.into(),
                    },
                    position: RosVector3 {
                        x: o.x,
                        y: o.y,
                        z: o.z,
                    },
                    orientation: Quaternion {
                        x: qx,
                        y: qy,
                        z: qz,
                        w: qw,
                    },
                    covariance: cov,
                },
            )
            .map_err(Box::new)?;
        let deg = |v: f64| v.to_degrees();
        let arcsec = |v: f64| v.to_degrees() * 3600.0;
        let std = att.std();
        let pstd = [0, 1, 2].map(|i| pos.origin_covariance[(i, i)].max(0.0).sqrt());
        let attitude = attitude_of(r, a);
        self.put(ATTITUDE_TOPIC, log, &attitude)?;
        let spots = (0..4)
            .map(|s| {
                let p = a.spots.spots[s];
                let c = a.spots.covariances[s];
                let src = &a.sources[s];
                let screen_cameras = &self.views.screen_cameras[usize::from(src.screen == 2)];
                let views = src
                    .blobs
                    .iter()
                    .enumerate()
                    .filter_map(|(v, b)| Some((screen_cameras.get(v)?, (*b)?)))
                    .map(|(&c, b)| SpotView {
                        camera: self.rig.cameras[c].id.clone(),
                        blob: u32::from(b),
                    })
                    .collect();
                Spot {
                    name: SPOT_NAMES[s].into(),
                    screen: u32::from(src.screen),
                    x_mm: p.x,
                    y_mm: p.y,
                    z_mm: p.z,
                    covariance_mm2: c.transpose().as_slice().to_vec(),
                    single_camera: src.mono,
                    triangulation_chi2: src.chi2,
                    plane_distance_mm: src.plane_distance_mm,
                    views,
                }
            })
            .collect();
        let msg = Spots {
            timestamp: Some(results::timestamp(r.stamp_ns)),
            frame: r.frame,
            spots,
            cameras: self.camera_blobs(r),
        };
        self.put(SPOTS_TOPIC, log, &msg)?;
        self.put(SCENE_TOPIC, log, &scene::frame_scene(a, stamp))?;
        self.put(
            SPOT_POINTS_TOPIC,
            log,
            &scene::point_cloud(WORLD_FRAME, stamp, &a.spots.spots),
        )?;
        let num = |v: f64| {
            if v.is_finite() {
                format!("{v:.10e}")
            } else {
                String::new()
            }
        };
        let mut row = vec![
            r.frame.to_string(),
            r.stamp_ns.to_string(),
            "ok".to_owned(),
            num(deg(att.yaw)),
            num(deg(att.pitch)),
            num(deg(att.roll)),
        ];
        match std {
            Some(s) => row.extend(s.map(|v| num(arcsec(v)))),
            None => row.extend([String::new(), String::new(), String::new()]),
        }
        row.extend([w, x, y, z].map(num));
        row.extend([pos.origin.x, pos.origin.y, pos.origin.z].map(num));
        row.extend(pstd.map(num));
        row.push(num(pos.separation));
        row.push(num(att.chi2));
        for p in &a.spots.spots {
            row.extend([p.x, p.y, p.z].map(num));
        }
        self.csv_line(&row.join(","))
    }

    /// Writes the MCAP summary and moves both files into place. Returns the two paths.
    pub fn finish(self) -> Result<(PathBuf, PathBuf), OutputError> {
        let mcap = self.mcap.finish().map_err(Box::new)?;
        let path = self.csv_path;
        let io = |source| WriteError::Io {
            path: path.clone(),
            source,
        };
        let temp = self.csv.into_inner().map_err(|e| io(e.into_error()))?;
        temp.as_file().sync_all().map_err(io)?;
        gyrocal_output::write::persist(temp.into_temp_path(), &path, self.force)?;
        Ok((mcap, path))
    }
}
