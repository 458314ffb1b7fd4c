//! Decoding messages by their channel's schema name and encodings.
//!
//! | schema name | schema encoding | message encoding | decoded as |
//! |---|---|---|---|
//! | `sensor_msgs/msg/Image` | `ros2msg` or `ros2idl` | `cdr` | [`Decoded::Image`] |
//! | `sensor_msgs/msg/CompressedImage` | `ros2msg` or `ros2idl` | `cdr` | [`Decoded::CompressedImage`] |
//! | `sensor_msgs/msg/Imu` | `ros2msg` or `ros2idl` | `cdr` | [`Decoded::Imu`] |
//! | `sensor_msgs/msg/CameraInfo` | `ros2msg` or `ros2idl` | `cdr` | [`Decoded::CameraInfo`] |
//! | `foxglove.RawImage` | `protobuf` | `protobuf` | [`Decoded::Image`] |
//! | `foxglove.RawImage` | `jsonschema` | `json` | [`Decoded::Image`] |
//! | `foxglove.CompressedImage` | `protobuf` | `protobuf` | [`Decoded::CompressedImage`] |
//! | `foxglove.CompressedImage` | `jsonschema` | `json` | [`Decoded::CompressedImage`] |
//!
//! A protobuf channel's `FileDescriptorSet` must declare the message with the field numbers
//! read here; a `ros2msg` definition, when the channel has one, the standard fields in their
//! order (comments, constants and defaults aside). Any other schema is [`SchemaError::Unsupported`]; a known name with other
//! encodings is [`SchemaError::Mismatch`].

use base64::Engine as _;
use bytes::Bytes;

use crate::error::{DecodeError, RecordingError, SchemaError};
use crate::pixels::{DecodeLimits, GreyImage};
use crate::protobuf;
use crate::reader::{ChannelInfo, RawMessage};
use crate::types::{CameraInfo, CompressedImage, Decoded, Header, Image, Imu, Ros2Message, Time};

/// The message types this module decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum MessageType {
    /// A raw image.
    Image,
    /// A compressed image.
    CompressedImage,
    /// An IMU sample.
    Imu,
    /// Camera intrinsics.
    CameraInfo,
}

impl MessageType {
    /// A short name for messages.
    pub fn name(self) -> &'static str {
        match self {
            MessageType::Image => "Image",
            MessageType::CompressedImage => "CompressedImage",
            MessageType::Imu => "Imu",
            MessageType::CameraInfo => "CameraInfo",
        }
    }
}

/// How the messages are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum WireFormat {
    /// ROS 2 CDR (`cdr`).
    Ros2Cdr,
    /// Foxglove schema in protobuf.
    FoxgloveProtobuf,
    /// Foxglove schema in JSON (binary fields base64).
    FoxgloveJson,
}

/// What a channel decodes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub struct Decodable {
    /// The type.
    pub message_type: MessageType,
    /// The encoding.
    pub wire: WireFormat,
}

/// Classifies a channel by its schema name and encodings (see the module documentation).
/// [`ChannelInfo::decodable`] caches this.
pub fn classify(channel: &ChannelInfo) -> Result<Decodable, SchemaError> {
    let name = channel.schema_name();
    let schema_encoding = channel.schema_encoding();
    let message_encoding = channel.message_encoding.as_str();
    let mismatch = |reason: String| SchemaError::Mismatch {
        schema_name: name.to_owned(),
        reason,
    };
    let ros = match name {
        "sensor_msgs/msg/Image" => Some(MessageType::Image),
        "sensor_msgs/msg/CompressedImage" => Some(MessageType::CompressedImage),
        "sensor_msgs/msg/Imu" => Some(MessageType::Imu),
        "sensor_msgs/msg/CameraInfo" => Some(MessageType::CameraInfo),
        _ => None,
    };
    if let Some(message_type) = ros {
        if message_encoding != "cdr" {
            return Err(mismatch(format!(
                "ROS 2 messages must be CDR-encoded, this channel's encoding is {message_encoding:?}"
            )));
        }
        if !matches!(schema_encoding, "ros2msg" | "ros2idl") {
            return Err(mismatch(format!(
                "schema encoding {schema_encoding:?} is not ros2msg or ros2idl"
            )));
        }
        // A message definition that is not the standard one would be decoded as if it were:
        // compare its fields (an empty text, which some writers leave, says nothing; IDL is
        // not parsed here).
        let text = channel
            .schema
            .as_ref()
            .map_or(&[][..], |s| s.data.as_slice());
        if schema_encoding == "ros2msg" && !text.is_empty() {
            let expected = match message_type {
                MessageType::Image => Image::DEFINITION,
                MessageType::CompressedImage => CompressedImage::DEFINITION,
                MessageType::Imu => Imu::DEFINITION,
                MessageType::CameraInfo => CameraInfo::DEFINITION,
            };
            check_ros2msg_fields(&String::from_utf8_lossy(text), expected).map_err(mismatch)?;
        }
        return Ok(Decodable {
            message_type,
            wire: WireFormat::Ros2Cdr,
        });
    }
    let foxglove = match name {
        "foxglove.RawImage" => Some(MessageType::Image),
        "foxglove.CompressedImage" => Some(MessageType::CompressedImage),
        _ => None,
    };
    if let Some(message_type) = foxglove {
        return match (schema_encoding, message_encoding) {
            ("protobuf", "protobuf") => {
                let data = channel
                    .schema
                    .as_ref()
                    .map_or(&[][..], |s| s.data.as_slice());
                protobuf::check_descriptor(name, data)?;
                Ok(Decodable {
                    message_type,
                    wire: WireFormat::FoxgloveProtobuf,
                })
            }
            ("jsonschema", "json") => Ok(Decodable {
                message_type,
                wire: WireFormat::FoxgloveJson,
            }),
            _ => Err(mismatch(format!(
                "schema encoding {schema_encoding:?} with message encoding {message_encoding:?} \
                 (expected protobuf/protobuf or jsonschema/json)"
            ))),
        };
    }
    Err(SchemaError::Unsupported {
        schema_name: name.to_owned(),
        schema_encoding: schema_encoding.to_owned(),
        message_encoding: message_encoding.to_owned(),
    })
}

/// The `(type, name)` of each field of a `ros2msg` definition's top-level message: comments,
/// constants and default values left out, `pkg/msg/Type` written `pkg/Type`, ROS 1's `Header`
/// as `std_msgs/Header` and names in lower case (ROS 1's `CameraInfo` has `D`, `K`, ...), as
/// converters from ROS 1 bags write them: the layout is the same.
fn ros2msg_fields(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for line in text.lines() {
        if line.starts_with("===") {
            break;
        }
        let line = line.split('#').next().unwrap_or("");
        let mut words = line.split_whitespace();
        let (Some(ty), Some(name)) = (words.next(), words.next()) else {
            continue;
        };
        if name.contains('=') || words.next().is_some_and(|w| w.starts_with('=')) {
            continue;
        }
        let ty = match ty {
            "Header" => "std_msgs/Header".to_owned(),
            t => t.replace("/msg/", "/"),
        };
        out.push((ty, name.to_ascii_lowercase()));
    }
    out
}

/// `Ok` if `text` declares the same fields, in the same order, as `expected`.
fn check_ros2msg_fields(text: &str, expected: &str) -> Result<(), String> {
    let (got, want) = (ros2msg_fields(text), ros2msg_fields(expected));
    let show = |f: Option<&(String, String)>| {
        f.map_or_else(|| "nothing".to_owned(), |(t, n)| format!("`{t} {n}`"))
    };
    match (0..got.len().max(want.len())).find(|&i| got.get(i) != want.get(i)) {
        None => Ok(()),
        Some(i) => Err(format!(
            "its message definition has {} where the standard one has {} (field {})",
            show(got.get(i)),
            show(want.get(i)),
            i + 1
        )),
    }
}

#[derive(serde::Deserialize)]
struct JsonTime {
    sec: i64,
    nsec: u32,
}

#[derive(serde::Deserialize)]
struct JsonRawImage {
    timestamp: Option<JsonTime>,
    #[serde(default)]
    frame_id: String,
    width: u32,
    height: u32,
    encoding: String,
    step: u32,
    data: String,
}

#[derive(serde::Deserialize)]
struct JsonCompressedImage {
    timestamp: Option<JsonTime>,
    #[serde(default)]
    frame_id: String,
    format: String,
    data: String,
}

fn json_header(t: Option<JsonTime>, frame_id: String) -> Result<Header, DecodeError> {
    let stamp = t.map_or(Time::default(), |t| Time {
        sec: t.sec,
        nanosec: t.nsec,
    });
    if stamp.nanosec >= 1_000_000_000 {
        return Err(DecodeError::Invalid {
            field: "timestamp.nsec".into(),
            reason: format!("{} is not below 1e9", stamp.nanosec),
        });
    }
    Ok(Header { stamp, frame_id })
}

fn base64_field(s: &str) -> Result<Bytes, DecodeError> {
    base64::engine::general_purpose::STANDARD
        .decode(s)
        .map_err(|e| DecodeError::Invalid {
            field: "data".into(),
            reason: format!("not base64: {e}"),
        })
        .map(Bytes::from)
}

fn json_error(e: serde_json::Error) -> DecodeError {
    DecodeError::Invalid {
        field: "json".into(),
        reason: e.to_string(),
    }
}

/// Decodes one message's bytes as `what`. Images are validated ([`Image::validate`]); their
/// pixels (or compressed bytes) are shared with `bytes`, not copied.
pub fn decode_bytes(what: Decodable, bytes: &Bytes) -> Result<Decoded, DecodeError> {
    use MessageType as T;
    use WireFormat as W;
    let decoded = match (what.message_type, what.wire) {
        (T::Image, W::Ros2Cdr) => Decoded::Image(Image::from_cdr_shared(bytes)?),
        (T::CompressedImage, W::Ros2Cdr) => {
            Decoded::CompressedImage(CompressedImage::from_cdr_shared(bytes)?)
        }
        (T::Imu, W::Ros2Cdr) => Decoded::Imu(Imu::from_cdr(bytes)?),
        (T::CameraInfo, W::Ros2Cdr) => Decoded::CameraInfo(CameraInfo::from_cdr(bytes)?),
        (T::Image, W::FoxgloveProtobuf) => Decoded::Image(protobuf::decode_raw_image(bytes)?),
        (T::CompressedImage, W::FoxgloveProtobuf) => {
            Decoded::CompressedImage(protobuf::decode_compressed_image(bytes)?)
        }
        (T::Image, W::FoxgloveJson) => {
            let j: JsonRawImage = serde_json::from_slice(bytes).map_err(json_error)?;
            Decoded::Image(Image {
                header: json_header(j.timestamp, j.frame_id)?,
                height: j.height,
                width: j.width,
                encoding: j.encoding,
                is_bigendian: false,
                step: j.step,
                data: base64_field(&j.data)?,
            })
        }
        (T::CompressedImage, W::FoxgloveJson) => {
            let j: JsonCompressedImage = serde_json::from_slice(bytes).map_err(json_error)?;
            Decoded::CompressedImage(CompressedImage {
                header: json_header(j.timestamp, j.frame_id)?,
                format: j.format,
                data: base64_field(&j.data)?,
            })
        }
        (t, w) => {
            return Err(DecodeError::Invalid {
                field: "schema".into(),
                reason: format!("{} is not decoded from {w:?}", t.name()),
            });
        }
    };
    if let Decoded::Image(img) = &decoded {
        img.validate()?;
    }
    Ok(decoded)
}

fn message_error(msg: &RawMessage, source: DecodeError) -> RecordingError {
    RecordingError::Message {
        path: msg.file.to_path_buf(),
        topic: msg.topic().to_owned(),
        index: msg.index,
        log_time: msg.log_time,
        source,
    }
}

/// Decodes a message by its channel's schema. Errors name the file, the topic and the message
/// (index and log time); an unsupported schema is [`RecordingError::Schema`].
pub fn decode(msg: &RawMessage) -> Result<Decoded, RecordingError> {
    let what = msg
        .channel
        .decodable()
        .map_err(|source| RecordingError::Schema {
            path: msg.file.to_path_buf(),
            topic: msg.topic().to_owned(),
            source,
        })?;
    decode_bytes(what, &msg.data).map_err(|e| message_error(msg, e))
}

/// Decodes an image message (raw or compressed) to a grey image; see [`crate::pixels`] for
/// the encodings accepted.
pub fn decode_grey(msg: &RawMessage, limits: &DecodeLimits) -> Result<GreyImage, RecordingError> {
    let grey = match decode(msg)? {
        Decoded::Image(img) => img.to_grey().map_err(DecodeError::from),
        Decoded::CompressedImage(img) => img.to_grey(limits).map_err(DecodeError::from),
        Decoded::Imu(_) => Err(DecodeError::WrongType {
            expected: "an image",
            found: "Imu",
        }),
        Decoded::CameraInfo(_) => Err(DecodeError::WrongType {
            expected: "an image",
            found: "CameraInfo",
        }),
    };
    grey.map_err(|e| message_error(msg, e))
}

fn json_time(t: &Time) -> serde_json::Value {
    serde_json::json!({ "sec": t.sec, "nsec": t.nanosec })
}

/// A `foxglove.RawImage` JSON message (data base64), for [`super::RecordingWriter::write_json`].
pub fn raw_image_to_foxglove_json(img: &Image) -> serde_json::Value {
    serde_json::json!({
        "timestamp": json_time(&img.header.stamp),
        "frame_id": img.header.frame_id,
        "width": img.width,
        "height": img.height,
        "encoding": img.encoding,
        "step": img.step,
        "data": base64::engine::general_purpose::STANDARD.encode(&img.data),
    })
}

/// A `foxglove.CompressedImage` JSON message (data base64).
pub fn compressed_image_to_foxglove_json(img: &CompressedImage) -> serde_json::Value {
    serde_json::json!({
        "timestamp": json_time(&img.header.stamp),
        "frame_id": img.header.frame_id,
        "format": img.format,
        "data": base64::engine::general_purpose::STANDARD.encode(&img.data),
    })
}
