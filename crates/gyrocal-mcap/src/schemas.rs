//! Schema texts the writer registers: ROS 2 message definitions (`ros2msg` encoding, dependent
//! types appended after a line of 80 `=` and `MSG: package/Type`, as rosbag2 writes them), and
//! the lit-marker message in both its encodings. The Foxglove schemas come with the Foxglove
//! SDK's types, gyrocal's results with [`crate::results`].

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

/// `gyrocal_msgs/msg/LitMarker`: the calibration marker lit in one camera frame, the ROS 2
/// message the simulator writes (CDR).
pub const LIT_MARKER_MSG: &str = ros_def!(
    "# The calibration marker lit in one camera frame.\n# Frame time on the camera clock.\nbuiltin_interfaces/Time stamp\n# Id of the lit marker in the rig file.\nuint32 marker_id\n",
    "builtin_interfaces/Time" => "int32 sec\nuint32 nanosec\n",
);

/// Schema name of the lit-marker messages in JSON (as earlier versions wrote them, and as a
/// lab's own recorder may: still read).
pub const LIT_MARKER_SCHEMA: &str = "gyrocal.LitMarker";
/// JSON Schema of the lit-marker messages in JSON.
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

/// The message on the rig's marker topic in each calibration frame: `gyrocal_msgs/msg/LitMarker`
/// in CDR, or `gyrocal.LitMarker` in JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LitMarker {
    /// Frame time on the camera clock (ns).
    pub stamp_ns: u64,
    /// The lit marker.
    pub marker_id: u32,
}

impl LitMarker {
    /// Decodes a message of either encoding (by the channel's message encoding).
    pub fn decode(msg: &crate::RawMessage) -> Result<Self, String> {
        match msg.channel.message_encoding.as_str() {
            "cdr" => <Self as crate::Ros2Message>::from_cdr(&msg.data).map_err(|e| e.to_string()),
            "json" => serde_json::from_slice(&msg.data).map_err(|e| e.to_string()),
            other => Err(format!(
                "message encoding `{other}`: a lit marker is `gyrocal_msgs/msg/LitMarker` (cdr) \
                 or `gyrocal.LitMarker` (json)"
            )),
        }
    }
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
        assert_eq!(LIT_MARKER_MSG.matches(SEP).count(), 1);
        let v: serde_json::Value = serde_json::from_str(LIT_MARKER_JSON_SCHEMA).unwrap();
        assert_eq!(v["type"], "object");
    }
}
