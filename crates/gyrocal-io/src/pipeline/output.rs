//! The attitude trajectory written out: an MCAP file a viewer understands and a CSV table (see
//! `docs/recording-format.md`, "Attitude output").
//!
//! MCAP topics, each message at log time = the frame's header stamp:
//! - [`TRANSFORM_TOPIC`]: `foxglove.FrameTransform` (JSON), `world` to `model`;
//! - [`POSE_TOPIC`]: `foxglove.PoseInFrame` (JSON) in `world`;
//! - [`POSE_COVARIANCE_TOPIC`]: `geometry_msgs/msg/PoseWithCovarianceStamped` (ROS 2 CDR), the
//!   pose with its full 6x6 covariance;
//! - [`ATTITUDE_TOPIC`]: `gyrocal.Attitude` (JSON), flat numbers to plot: Euler angles (deg)
//!   and their standard deviations (arcsec), position and its standard deviations (mm), the
//!   fit's chi-square;
//! - [`SPOTS_TOPIC`]: `gyrocal.Spots` (JSON), the four spots in space with covariances and the
//!   blobs they came from;
//! - [`SKIPPED_TOPIC`]: `gyrocal.SkippedFrame` (JSON), the frames without a pose and why.
//!
//! Both files are written to temporary files beside their destinations and moved into place by
//! [`AttitudeWriter::finish`]; an existing file is replaced only with `force`.

use crate::pipeline::FrameRecord;
use gyrocal_core::attitude::SPOT_NAMES;
use gyrocal_mcap::schemas::{
    FRAME_TRANSFORM, FRAME_TRANSFORM_JSON_SCHEMA, POSE_IN_FRAME, POSE_IN_FRAME_JSON_SCHEMA,
    SCALARS_JSON_SCHEMA,
};
use gyrocal_mcap::{
    Header, PoseWithCovarianceStamped, Quaternion, RecordingError, RecordingWriter, Time,
    Vector3 as RosVector3, WriterOptions,
};
use gyrocal_output::write::{WriteError, output_tempfile_builder};
use serde_json::json;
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
/// `gyrocal.Spots`: the spots in space.
pub const SPOTS_TOPIC: &str = "/gyrocal/spots";
/// `gyrocal.SkippedFrame`: frames without a pose.
pub const SKIPPED_TOPIC: &str = "/gyrocal/skipped";
/// The world frame's id.
pub const WORLD_FRAME: &str = "world";
/// The model's frame id.
pub const MODEL_FRAME: &str = "model";

const OBJECT_SCHEMA: &str = r#"{"type": "object"}"#;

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
}

/// Writes the attitude MCAP and CSV.
#[derive(Debug)]
pub struct AttitudeWriter {
    mcap: RecordingWriter,
    csv: std::io::BufWriter<tempfile::NamedTempFile>,
    csv_path: PathBuf,
    force: bool,
    camera_ids: Vec<String>,
}

fn time(ns: i128) -> Time {
    Time::from_nanos(ns.clamp(0, i128::from(u64::MAX)) as u64)
}

fn json_time(ns: i128) -> serde_json::Value {
    let t = time(ns);
    json!({ "sec": t.sec, "nsec": t.nanosec })
}

impl AttitudeWriter {
    /// Opens the outputs. Refuses existing files unless `force` (before writing anything).
    pub fn create(
        mcap: &Path,
        csv: &Path,
        camera_ids: Vec<String>,
        force: bool,
    ) -> Result<Self, OutputError> {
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
                ..WriterOptions::default()
            },
        )
        .map_err(Box::new)?;
        Ok(AttitudeWriter {
            mcap: writer,
            csv: out,
            csv_path: csv.to_owned(),
            force,
            camera_ids,
        })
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
        let a = match &r.result {
            Ok(a) => a,
            Err(e) => {
                let reason = e.to_string();
                self.mcap
                    .write_json(
                        SKIPPED_TOPIC,
                        "gyrocal.SkippedFrame",
                        OBJECT_SCHEMA,
                        log,
                        log,
                        &json!({
                            "timestamp": json_time(r.stamp_ns),
                            "frame": r.index,
                            "reason": reason,
                            "blobs": r.blobs.iter().map(Vec::len).collect::<Vec<_>>(),
                        }),
                    )
                    .map_err(Box::new)?;
                let mut row = vec![
                    r.index.to_string(),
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
        let translation = json!({ "x": o.x, "y": o.y, "z": o.z });
        let rotation = json!({ "x": qx, "y": qy, "z": qz, "w": qw });
        self.mcap
            .write_json(
                TRANSFORM_TOPIC,
                FRAME_TRANSFORM,
                FRAME_TRANSFORM_JSON_SCHEMA,
                log,
                log,
                &json!({
                    "timestamp": json_time(r.stamp_ns),
                    "parent_frame_id": WORLD_FRAME,
                    "child_frame_id": MODEL_FRAME,
                    "translation": translation,
                    "rotation": rotation,
                }),
            )
            .map_err(Box::new)?;
        self.mcap
            .write_json(
                POSE_TOPIC,
                POSE_IN_FRAME,
                POSE_IN_FRAME_JSON_SCHEMA,
                log,
                log,
                &json!({
                    "timestamp": json_time(r.stamp_ns),
                    "frame_id": WORLD_FRAME,
                    "pose": { "position": translation, "orientation": rotation },
                }),
            )
            .map_err(Box::new)?;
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
        let mut numbers = serde_json::Map::new();
        numbers.insert("timestamp".into(), json_time(r.stamp_ns));
        let mut put = |k: &str, v: f64| {
            // JSON has no NaN: a missing number is left out.
            if v.is_finite() {
                numbers.insert(k.into(), json!(v));
            }
        };
        put("yaw_deg", deg(att.yaw));
        put("pitch_deg", deg(att.pitch));
        put("roll_deg", deg(att.roll));
        if let Some(s) = std {
            put("yaw_std_arcsec", arcsec(s[0]));
            put("pitch_std_arcsec", arcsec(s[1]));
            put("roll_std_arcsec", arcsec(s[2]));
        }
        put("x_mm", pos.origin.x);
        put("y_mm", pos.origin.y);
        put("z_mm", pos.origin.z);
        put("x_std_mm", pstd[0]);
        put("y_std_mm", pstd[1]);
        put("z_std_mm", pstd[2]);
        put("separation_mm", pos.separation);
        put("chi2", att.chi2);
        self.mcap
            .write_json(
                ATTITUDE_TOPIC,
                "gyrocal.Attitude",
                SCALARS_JSON_SCHEMA,
                log,
                log,
                &serde_json::Value::Object(numbers),
            )
            .map_err(Box::new)?;
        let spots: Vec<serde_json::Value> = (0..4)
            .map(|s| {
                let p = a.spots.spots[s];
                let c = a.spots.covariances[s];
                let src = &a.sources[s];
                let cams: Vec<serde_json::Value> = src
                    .blobs
                    .iter()
                    .enumerate()
                    .filter_map(|(v, b)| b.map(|b| (v, b)))
                    .map(|(v, b)| json!({ "view": v, "blob": b }))
                    .collect();
                json!({
                    "name": SPOT_NAMES[s],
                    "screen": src.screen,
                    "position_mm": [p.x, p.y, p.z],
                    "covariance_mm2": [
                        [c[(0, 0)], c[(0, 1)], c[(0, 2)]],
                        [c[(1, 0)], c[(1, 1)], c[(1, 2)]],
                        [c[(2, 0)], c[(2, 1)], c[(2, 2)]],
                    ],
                    "single_camera": src.mono,
                    "triangulation_chi2": src.chi2,
                    "plane_distance_mm": src.plane_distance_mm,
                    "views": cams,
                })
            })
            .collect();
        let blobs: serde_json::Map<String, serde_json::Value> = self
            .camera_ids
            .iter()
            .zip(&r.blobs)
            .map(|(id, b)| {
                (
                    id.clone(),
                    json!(
                        b.iter()
                            .map(|s| json!({
                                "pixel": [s.pixel.x, s.pixel.y],
                                "covariance_px2": [
                                    [s.covariance[(0, 0)], s.covariance[(0, 1)]],
                                    [s.covariance[(1, 0)], s.covariance[(1, 1)]],
                                ],
                            }))
                            .collect::<Vec<_>>()
                    ),
                )
            })
            .collect();
        self.mcap
            .write_json(
                SPOTS_TOPIC,
                "gyrocal.Spots",
                OBJECT_SCHEMA,
                log,
                log,
                &json!({
                    "timestamp": json_time(r.stamp_ns),
                    "frame": r.index,
                    "spots": spots,
                    "blobs": blobs,
                }),
            )
            .map_err(Box::new)?;
        let num = |v: f64| {
            if v.is_finite() {
                format!("{v:.10e}")
            } else {
                String::new()
            }
        };
        let mut row = vec![
            r.index.to_string(),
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
        if gyrocal_output::interrupt::requested() {
            return Err(WriteError::Interrupted { path }.into());
        }
        if self.force {
            temp.persist(&path).map_err(|e| io(e.error))?;
        } else {
            temp.persist_noclobber(&path).map_err(|e| {
                if e.error.kind() == std::io::ErrorKind::AlreadyExists {
                    WriteError::Exists { path: path.clone() }
                } else {
                    io(e.error)
                }
            })?;
        }
        Ok((mcap, path))
    }
}
