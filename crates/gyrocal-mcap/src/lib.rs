//! Recordings: MCAP files of camera images, IMU samples and results.
//!
//! - [`Recording`] opens a file, [`Recording::summary`] lists its topics with counts, time
//!   spans, rates and gaps, and [`Recording::messages`] iterates over the messages of chosen
//!   topics and a log-time range as [`RawMessage`]s, with memory bounded by the largest chunk
//!   (indexed reading through the summary when the file has one, a streaming linear scan
//!   otherwise).
//! - [`decode`] turns a message into a [`Decoded`] value (ROS 2 `sensor_msgs` Image,
//!   CompressedImage, Imu and CameraInfo in CDR; Foxglove RawImage and CompressedImage in
//!   protobuf or JSON), [`decode_grey`] an image message into a [`GreyImage`].
//! - [`RecordingWriter`] writes ROS 2 messages (CDR), Foxglove schemas and gyrocal's own
//!   [`results`] (protobuf) into a compressed, indexed MCAP file, atomically, and optionally
//!   streams the same channels live ([`RecordingWriter::tee`]).
//!
//! The format, clocks and units are described in `docs/recording-format.md`.

mod cdr;
mod codec;
mod decode;
mod error;
#[cfg(feature = "live")]
pub mod live;
mod pixels;
mod protobuf;
mod reader;
pub mod results;
pub mod schemas;
mod stats;
mod types;
mod writer;

/// The shared byte buffer of messages and images ([`RawMessage::data`], [`Image::data`]).
pub use bytes::Bytes;
pub use codec::ChunkDecompressor;
pub use decode::{
    Decodable, MessageType, WireFormat, classify, compressed_image_to_foxglove_json, decode,
    decode_bytes, decode_grey, raw_image_to_foxglove_json,
};
pub use error::{DecodeError, ImageError, RecordingError, SchemaError};
pub use pixels::{DecodeLimits, GreyImage, bytes_per_pixel};
pub use reader::{
    Access, ChannelInfo, ChunkInfo, DecompressionSample, MessageFilter, Messages, RawMessage,
    ReadOptions, Recording, SchemaInfo,
};
pub use stats::{CompressionSummary, MEDIAN_WINDOW, RecordingSummary, TopicSummary};
pub use types::{
    CameraInfo, CompressedImage, Decoded, Header, Image, Imu, PoseWithCovarianceStamped,
    Quaternion, RegionOfInterest, Ros2Message, Time, Vector3,
};
pub use writer::{
    ChunkCompression, LiveSink, ROS2_PROFILE, RecordingWriter, Validate, WriterOptions,
};
