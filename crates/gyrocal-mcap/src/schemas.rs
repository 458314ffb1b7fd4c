//! Schema texts the writer registers: ROS 2 message definitions (`ros2msg` encoding, dependent
//! types appended after a line of 80 `=` and `MSG: package/Type`, as rosbag2 writes them) and
//! the JSON Schemas of the Foxglove result types.

macro_rules! ros_def {
    ($top:expr $(, $name:literal => $body:expr)* $(,)?) => {
        concat!($top $(, "================================================================================\n", "MSG: ", $name, "\n", $body)*)
    };
}

/// `sensor_msgs/msg/Image`.
pub const IMAGE_MSG: &str = ros_def!(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
    "std_msgs/Header" => "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time" => "int32 sec\nuint32 nanosec\n",
);

/// `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE_MSG: &str = ros_def!(
    "std_msgs/Header header\nstring format\nuint8[] data\n",
    "std_msgs/Header" => "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time" => "int32 sec\nuint32 nanosec\n",
);

/// `sensor_msgs/msg/Imu`.
pub const IMU_MSG: &str = ros_def!(
    "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
    "std_msgs/Header" => "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time" => "int32 sec\nuint32 nanosec\n",
    "geometry_msgs/Quaternion" => "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/Vector3" => "float64 x\nfloat64 y\nfloat64 z\n",
);

/// `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO_MSG: &str = ros_def!(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
    "std_msgs/Header" => "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time" => "int32 sec\nuint32 nanosec\n",
    "sensor_msgs/RegionOfInterest" => "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
);

/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
pub const POSE_WITH_COVARIANCE_STAMPED_MSG: &str = ros_def!(
    "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose\n",
    "std_msgs/Header" => "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time" => "int32 sec\nuint32 nanosec\n",
    "geometry_msgs/PoseWithCovariance" => "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/Pose" => "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/Point" => "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion" => "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
);

/// Schema name of [`FRAME_TRANSFORM_JSON_SCHEMA`].
pub const FRAME_TRANSFORM: &str = "foxglove.FrameTransform";
/// JSON Schema of `foxglove.FrameTransform` (from the Foxglove SDK's `schemas/jsonschema`).
pub const FRAME_TRANSFORM_JSON_SCHEMA: &str = include_str!("schemas/foxglove.FrameTransform.json");
/// Schema name of [`POSE_IN_FRAME_JSON_SCHEMA`].
pub const POSE_IN_FRAME: &str = "foxglove.PoseInFrame";
/// JSON Schema of `foxglove.PoseInFrame` (from the Foxglove SDK's `schemas/jsonschema`).
pub const POSE_IN_FRAME_JSON_SCHEMA: &str = include_str!("schemas/foxglove.PoseInFrame.json");

/// A JSON Schema for a plain plottable result: a flat object of named numbers with a time
/// stamp, e.g. `{"timestamp": {"sec": 1, "nsec": 0}, "bias_x": 1e-5, "bias_y": ...}`. Register
/// it under a schema name of your own (e.g. `gyrocal.Scalars`).
pub const SCALARS_JSON_SCHEMA: &str = r#"{
  "title": "gyrocal.Scalars",
  "description": "Named scalar results at one time, for plotting",
  "type": "object",
  "properties": {
    "timestamp": {
      "type": "object",
      "title": "time",
      "properties": {
        "sec": { "type": "integer", "minimum": 0 },
        "nsec": { "type": "integer", "minimum": 0, "maximum": 999999999 }
      }
    }
  },
  "additionalProperties": { "type": "number" }
}
"#;

/// Schema name of the lit-marker messages.
pub const LIT_MARKER_SCHEMA: &str = "gyrocal.LitMarker";
/// JSON Schema of the lit-marker messages.
pub const LIT_MARKER_JSON_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "gyrocal.LitMarker",
  "description": "The calibration marker lit in one camera frame",
  "type": "object",
  "properties": {
    "stamp_ns": {"type": "integer", "minimum": 0, "description": "Frame time, camera clock (ns)"},
    "marker_id": {"type": "integer", "minimum": 0, "description": "Id of the lit marker in the rig file"}
  },
  "required": ["stamp_ns", "marker_id"],
  "additionalProperties": false
}"#;

/// The message on the rig's marker topic (`gyrocal.LitMarker`, JSON) in each calibration frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LitMarker {
    /// Frame time on the camera clock (ns).
    pub stamp_ns: u64,
    /// The lit marker.
    pub marker_id: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEP: &str =
        "================================================================================\n";
    const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
    const TIME: &str = "int32 sec\nuint32 nanosec\n";

    #[test]
    fn definitions_have_the_rosbag2_layout() {
        assert!(IMU_MSG.starts_with("std_msgs/Header header\n"));
        assert!(IMU_MSG.contains(&format!(
            "\n{SEP}MSG: std_msgs/Header\n{HEADER}{SEP}MSG: builtin_interfaces/Time\n{TIME}"
        )));
        assert_eq!(IMAGE_MSG.matches(SEP).count(), 2);
        assert_eq!(CAMERA_INFO_MSG.matches(SEP).count(), 3);
        for s in [
            FRAME_TRANSFORM_JSON_SCHEMA,
            POSE_IN_FRAME_JSON_SCHEMA,
            SCALARS_JSON_SCHEMA,
        ] {
            let v: serde_json::Value = serde_json::from_str(s).unwrap();
            assert_eq!(v["type"], "object");
        }
        assert!(FRAME_TRANSFORM_JSON_SCHEMA.contains("\"title\": \"foxglove.FrameTransform\""));
    }
}
