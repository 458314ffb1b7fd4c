//! Plain Rust types for the messages gyrocal reads and writes, with their ROS 2 CDR encoding.
//!
//! Field names and units follow the ROS 2 messages: angular velocity in rad/s, linear
//! acceleration in m/s^2, orientation as a unit quaternion (x, y, z, w), covariances row-major.

use bytes::Bytes;

use crate::cdr::{CdrReader, CdrWriter};
use crate::error::DecodeError;

/// A time stamp: seconds and nanoseconds since an epoch (the sensor's clock for header stamps).
/// ROS 2 `builtin_interfaces/Time` has a 32-bit signed `sec`; Foxglove's protobuf
/// `google.protobuf.Timestamp` a 64-bit one, so `sec` is an `i64` here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, serde::Serialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i64,
    /// Nanoseconds, `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the epoch.
    pub fn from_nanos(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000) as i64,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch (negative before it).
    pub fn as_nanos(&self) -> i128 {
        i128::from(self.sec) * 1_000_000_000 + i128::from(self.nanosec)
    }

    fn check(self, field: &str) -> Result<Self, DecodeError> {
        if self.nanosec >= 1_000_000_000 {
            return Err(DecodeError::Invalid {
                field: field.to_owned(),
                reason: format!("nanoseconds {} are not below 1e9", self.nanosec),
            });
        }
        Ok(self)
    }
}

/// `std_msgs/msg/Header`: when (sensor clock) and in which frame the data was taken.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct Header {
    /// Acquisition time on the sensor's clock.
    pub stamp: Time,
    /// Coordinate frame of the data.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Vector3 {
    /// x component.
    pub x: f64,
    /// y component.
    pub y: f64,
    /// z component.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w (the scalar part).
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped`: a pose (position in m, orientation of the
/// child frame in the header's frame) with its 6x6 covariance, row-major over
/// `(x, y, z, rotation about x, about y, about z)` in m^2, m rad and rad^2.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseWithCovarianceStamped {
    /// Stamp and the frame the pose is given in.
    pub header: Header,
    /// Position (m).
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
    /// Covariance, row-major 6x6.
    pub covariance: [f64; 36],
}

/// A raw image: `sensor_msgs/msg/Image`, or `foxglove.RawImage` (which has no `is_bigendian`
/// and is little-endian).
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct Image {
    /// Acquisition time (sensor clock) and camera frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`mono8`, `mono16`, `rgb8`, ...).
    pub encoding: String,
    /// Whether multi-byte pixels are big-endian.
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    /// `step * height` bytes of pixels (more are tolerated and ignored). Decoded from a
    /// recording, they are shared with the message (no copy).
    #[serde(skip)]
    pub data: Bytes,
}

/// A compressed image: `sensor_msgs/msg/CompressedImage` or `foxglove.CompressedImage`.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct CompressedImage {
    /// Acquisition time (sensor clock) and camera frame.
    pub header: Header,
    /// `png`, `jpeg`, or a ROS image_transport string such as `mono16; png compressed`.
    pub format: String,
    /// The compressed bytes (shared with the message when decoded from a recording).
    #[serde(skip)]
    pub data: Bytes,
}

/// `sensor_msgs/msg/Imu`.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Imu {
    /// Sample time (sensor clock) and IMU frame.
    pub header: Header,
    /// Orientation estimate.
    pub orientation: Quaternion,
    /// Row-major 3x3 covariance of the orientation (rad^2); `[0] = -1` means no estimate.
    pub orientation_covariance: [f64; 9],
    /// Angular velocity (rad/s).
    pub angular_velocity: Vector3,
    /// Row-major covariance of the angular velocity ((rad/s)^2).
    pub angular_velocity_covariance: [f64; 9],
    /// Linear acceleration (m/s^2).
    pub linear_acceleration: Vector3,
    /// Row-major covariance of the linear acceleration ((m/s^2)^2).
    pub linear_acceleration_covariance: [f64; 9],
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct RegionOfInterest {
    /// Leftmost column.
    pub x_offset: u32,
    /// Topmost row.
    pub y_offset: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Whether a rectified image of this region is wanted.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct CameraInfo {
    /// Time (sensor clock) and camera frame.
    pub header: Header,
    /// Rows of the calibrated image.
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`, ...
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major: `[fx 0 cx; 0 fy cy; 0 0 1]` (pixels).
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// Projection matrix, row-major 3x4.
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

/// One decoded message.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// A raw image (already validated: `data` covers `step * height`).
    Image(Image),
    /// A compressed image (not decompressed yet; see [`CompressedImage::to_grey`]).
    CompressedImage(CompressedImage),
    /// An IMU sample.
    Imu(Imu),
    /// Camera intrinsics.
    CameraInfo(CameraInfo),
}

/// A message type with a ROS 2 definition and CDR encoding; the writer registers
/// [`Ros2Message::TYPE_NAME`] with [`Ros2Message::DEFINITION`] as its `ros2msg` schema.
pub trait Ros2Message: Sized {
    /// `package/msg/Name`.
    const TYPE_NAME: &'static str;
    /// The `ros2msg` definition, dependent types appended the way rosbag2 does.
    const DEFINITION: &'static str;
    /// Decodes a CDR message (encapsulation header included).
    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError>;
    /// Encodes as little-endian CDR (encapsulation header included).
    fn to_cdr(&self) -> Result<Vec<u8>, DecodeError>;
}

/// A `builtin_interfaces/Time` with its fields' names (for errors; given whole, so that no
/// name is built for the many messages that decode).
fn read_time(
    r: &mut CdrReader<'_>,
    sec_field: &str,
    nsec_field: &str,
) -> Result<Time, DecodeError> {
    let sec = r.i32(sec_field)?;
    let nanosec = r.u32(nsec_field)?;
    Time {
        sec: i64::from(sec),
        nanosec,
    }
    .check(nsec_field)
}

fn read_header(r: &mut CdrReader<'_>) -> Result<Header, DecodeError> {
    let stamp = read_time(r, "header.stamp.sec", "header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    Ok(Header { stamp, frame_id })
}

fn write_header(w: &mut CdrWriter, h: &Header) -> Result<(), DecodeError> {
    let sec = i32::try_from(h.stamp.sec).map_err(|_| DecodeError::Invalid {
        field: "header.stamp.sec".into(),
        reason: format!("{} s does not fit the 32-bit ROS 2 time", h.stamp.sec),
    })?;
    h.stamp.check("header.stamp.nanosec")?;
    w.i32(sec);
    w.u32(h.stamp.nanosec);
    w.string(&h.frame_id, "header.frame_id")
}

fn read_vector3(r: &mut CdrReader<'_>, x: &str, y: &str, z: &str) -> Result<Vector3, DecodeError> {
    Ok(Vector3 {
        x: r.f64(x)?,
        y: r.f64(y)?,
        z: r.f64(z)?,
    })
}

fn write_vector3(w: &mut CdrWriter, v: &Vector3) {
    w.f64(v.x);
    w.f64(v.y);
    w.f64(v.z);
}

impl Image {
    /// Decodes a CDR message whose pixels are shared with `bytes` (no copy).
    pub fn from_cdr_shared(bytes: &Bytes) -> Result<Self, DecodeError> {
        Self::from_cdr_with(bytes, |d| bytes.slice_ref(d))
    }

    /// Decodes a CDR message, the pixels kept by `keep` (a copy or a shared slice).
    fn from_cdr_with(bytes: &[u8], keep: impl FnOnce(&[u8]) -> Bytes) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(bytes)?;
        let header = read_header(&mut r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let encoding = r.string("encoding")?;
        let is_bigendian = r.u8("is_bigendian")? != 0;
        let step = r.u32("step")?;
        let data = keep(r.bytes("data")?);
        Ok(Image {
            header,
            height,
            width,
            encoding,
            is_bigendian,
            step,
            data,
        })
    }
}

impl CompressedImage {
    /// Decodes a CDR message whose compressed bytes are shared with `bytes` (no copy).
    pub fn from_cdr_shared(bytes: &Bytes) -> Result<Self, DecodeError> {
        Self::from_cdr_with(bytes, |d| bytes.slice_ref(d))
    }

    fn from_cdr_with(bytes: &[u8], keep: impl FnOnce(&[u8]) -> Bytes) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(bytes)?;
        let header = read_header(&mut r)?;
        let format = r.string("format")?;
        let data = keep(r.bytes("data")?);
        Ok(CompressedImage {
            header,
            format,
            data,
        })
    }
}

impl Ros2Message for Image {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/Image";
    const DEFINITION: &'static str = crate::schemas::IMAGE_MSG;

    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        Self::from_cdr_with(bytes, Bytes::copy_from_slice)
    }

    fn to_cdr(&self) -> Result<Vec<u8>, DecodeError> {
        let mut w = CdrWriter::with_capacity(self.data.len() + 64);
        write_header(&mut w, &self.header)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding, "encoding")?;
        w.u8(u8::from(self.is_bigendian));
        w.u32(self.step);
        w.bytes(&self.data, "data")?;
        Ok(w.finish())
    }
}

impl Ros2Message for CompressedImage {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/CompressedImage";
    const DEFINITION: &'static str = crate::schemas::COMPRESSED_IMAGE_MSG;

    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        Self::from_cdr_with(bytes, Bytes::copy_from_slice)
    }

    fn to_cdr(&self) -> Result<Vec<u8>, DecodeError> {
        let mut w = CdrWriter::with_capacity(self.data.len() + 64);
        write_header(&mut w, &self.header)?;
        w.string(&self.format, "format")?;
        w.bytes(&self.data, "data")?;
        Ok(w.finish())
    }
}

impl Ros2Message for PoseWithCovarianceStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseWithCovarianceStamped";
    const DEFINITION: &'static str = crate::schemas::POSE_WITH_COVARIANCE_STAMPED_MSG;

    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(bytes)?;
        let header = read_header(&mut r)?;
        let position = read_vector3(
            &mut r,
            "pose.pose.position.x",
            "pose.pose.position.y",
            "pose.pose.position.z",
        )?;
        let orientation = Quaternion {
            x: r.f64("pose.pose.orientation.x")?,
            y: r.f64("pose.pose.orientation.y")?,
            z: r.f64("pose.pose.orientation.z")?,
            w: r.f64("pose.pose.orientation.w")?,
        };
        let covariance = r.f64_array::<36>("pose.covariance")?;
        Ok(PoseWithCovarianceStamped {
            header,
            position,
            orientation,
            covariance,
        })
    }

    fn to_cdr(&self) -> Result<Vec<u8>, DecodeError> {
        let mut w = CdrWriter::with_capacity(400);
        write_header(&mut w, &self.header)?;
        write_vector3(&mut w, &self.position);
        let q = &self.orientation;
        w.f64_array(&[q.x, q.y, q.z, q.w]);
        w.f64_array(&self.covariance);
        Ok(w.finish())
    }
}

impl Ros2Message for Imu {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/Imu";
    const DEFINITION: &'static str = crate::schemas::IMU_MSG;

    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(bytes)?;
        let header = read_header(&mut r)?;
        let orientation = Quaternion {
            x: r.f64("orientation.x")?,
            y: r.f64("orientation.y")?,
            z: r.f64("orientation.z")?,
            w: r.f64("orientation.w")?,
        };
        let orientation_covariance = r.f64_array::<9>("orientation_covariance")?;
        let angular_velocity = read_vector3(
            &mut r,
            "angular_velocity.x",
            "angular_velocity.y",
            "angular_velocity.z",
        )?;
        let angular_velocity_covariance = r.f64_array::<9>("angular_velocity_covariance")?;
        let linear_acceleration = read_vector3(
            &mut r,
            "linear_acceleration.x",
            "linear_acceleration.y",
            "linear_acceleration.z",
        )?;
        let linear_acceleration_covariance = r.f64_array::<9>("linear_acceleration_covariance")?;
        Ok(Imu {
            header,
            orientation,
            orientation_covariance,
            angular_velocity,
            angular_velocity_covariance,
            linear_acceleration,
            linear_acceleration_covariance,
        })
    }

    fn to_cdr(&self) -> Result<Vec<u8>, DecodeError> {
        let mut w = CdrWriter::with_capacity(340);
        write_header(&mut w, &self.header)?;
        let q = &self.orientation;
        w.f64_array(&[q.x, q.y, q.z, q.w]);
        w.f64_array(&self.orientation_covariance);
        write_vector3(&mut w, &self.angular_velocity);
        w.f64_array(&self.angular_velocity_covariance);
        write_vector3(&mut w, &self.linear_acceleration);
        w.f64_array(&self.linear_acceleration_covariance);
        Ok(w.finish())
    }
}

impl Ros2Message for crate::schemas::LitMarker {
    const TYPE_NAME: &'static str = "gyrocal_msgs/msg/LitMarker";
    const DEFINITION: &'static str = crate::schemas::LIT_MARKER_MSG;

    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(bytes)?;
        let stamp = read_time(&mut r, "stamp.sec", "stamp.nanosec")?;
        let stamp_ns = u64::try_from(stamp.as_nanos()).map_err(|_| DecodeError::Invalid {
            field: "stamp.sec".into(),
            reason: format!("{} s is before the epoch", stamp.sec),
        })?;
        Ok(Self {
            stamp_ns,
            marker_id: r.u32("marker_id")?,
        })
    }

    fn to_cdr(&self) -> Result<Vec<u8>, DecodeError> {
        let mut w = CdrWriter::with_capacity(16);
        let t = Time::from_nanos(self.stamp_ns);
        let sec = i32::try_from(t.sec).map_err(|_| DecodeError::Invalid {
            field: "stamp.sec".into(),
            reason: format!("{} s does not fit a ROS 2 time (int32 seconds)", t.sec),
        })?;
        w.i32(sec);
        w.u32(t.nanosec);
        w.u32(self.marker_id);
        Ok(w.finish())
    }
}

impl Ros2Message for CameraInfo {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/CameraInfo";
    const DEFINITION: &'static str = crate::schemas::CAMERA_INFO_MSG;

    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(bytes)?;
        let header = read_header(&mut r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let distortion_model = r.string("distortion_model")?;
        let d = r.f64_seq("d")?;
        let k = r.f64_array::<9>("k")?;
        let rr = r.f64_array::<9>("r")?;
        let p = r.f64_array::<12>("p")?;
        let binning_x = r.u32("binning_x")?;
        let binning_y = r.u32("binning_y")?;
        let roi = RegionOfInterest {
            x_offset: r.u32("roi.x_offset")?,
            y_offset: r.u32("roi.y_offset")?,
            height: r.u32("roi.height")?,
            width: r.u32("roi.width")?,
            do_rectify: r.bool("roi.do_rectify")?,
        };
        Ok(CameraInfo {
            header,
            height,
            width,
            distortion_model,
            d,
            k,
            r: rr,
            p,
            binning_x,
            binning_y,
            roi,
        })
    }

    fn to_cdr(&self) -> Result<Vec<u8>, DecodeError> {
        let mut w = CdrWriter::with_capacity(400 + 8 * self.d.len());
        write_header(&mut w, &self.header)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model, "distortion_model")?;
        w.f64_seq(&self.d, "d")?;
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        w.u32(self.roi.x_offset);
        w.u32(self.roi.y_offset);
        w.u32(self.roi.height);
        w.u32(self.roi.width);
        w.bool(self.roi.do_rectify);
        Ok(w.finish())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            stamp: Time {
                sec: 12,
                nanosec: 345,
            },
            frame_id: "cam1".into(),
        }
    }

    #[test]
    fn cdr_round_trips() {
        let img = Image {
            header: header(),
            height: 2,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: false,
            step: 3,
            data: vec![1, 2, 3, 4, 5, 6].into(),
        };
        assert_eq!(Image::from_cdr(&img.to_cdr().unwrap()).unwrap(), img);
        let c = CompressedImage {
            header: header(),
            format: "png".into(),
            data: vec![9; 5].into(),
        };
        assert_eq!(CompressedImage::from_cdr(&c.to_cdr().unwrap()).unwrap(), c);
        let imu = Imu {
            header: header(),
            angular_velocity: Vector3 {
                x: 0.1,
                y: -0.2,
                z: 0.3,
            },
            linear_acceleration: Vector3 {
                x: 0.0,
                y: 0.0,
                z: 9.81,
            },
            orientation_covariance: [-1.0, 0., 0., 0., 0., 0., 0., 0., 0.],
            ..Default::default()
        };
        assert_eq!(Imu::from_cdr(&imu.to_cdr().unwrap()).unwrap(), imu);
        let ci = CameraInfo {
            header: header(),
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.01, 0.0, 0.0, 0.0],
            k: [525., 0., 320., 0., 525., 240., 0., 0., 1.],
            ..Default::default()
        };
        assert_eq!(CameraInfo::from_cdr(&ci.to_cdr().unwrap()).unwrap(), ci);
    }

    #[test]
    fn every_truncation_is_an_error_never_a_panic() {
        let imu = Imu {
            header: header(),
            ..Default::default()
        };
        let bytes = imu.to_cdr().unwrap();
        for n in 0..bytes.len() {
            assert!(Imu::from_cdr(&bytes[..n]).is_err(), "{n}");
        }
        let ci = CameraInfo {
            header: header(),
            d: vec![1.0; 5],
            ..Default::default()
        };
        let bytes = ci.to_cdr().unwrap();
        for n in 0..bytes.len() {
            assert!(CameraInfo::from_cdr(&bytes[..n]).is_err(), "{n}");
        }
        let e = Imu::from_cdr(&bytes[..40]).unwrap_err();
        assert!(e.to_string().contains("field "), "{e}");
    }

    #[test]
    fn out_of_range_times_are_rejected() {
        let mut h = header();
        h.stamp.sec = i64::from(i32::MAX) + 1;
        let img = Image {
            header: h,
            ..Default::default()
        };
        assert!(
            img.to_cdr()
                .unwrap_err()
                .to_string()
                .contains("header.stamp.sec")
        );
        assert_eq!(
            Time::from_nanos(1_500_000_000),
            Time {
                sec: 1,
                nanosec: 500_000_000
            }
        );
        assert_eq!(Time { sec: 1, nanosec: 5 }.as_nanos(), 1_000_000_005);
    }
}
