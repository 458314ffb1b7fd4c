//! Errors of the recording layer. Every error names the file; errors about one message also
//! name its topic, its index among the messages of that topic that the reader yielded, and its
//! log time; decoding errors name the field.

use std::path::PathBuf;

use gyrocal_output::write::WriteError;

/// Errors reading, decoding or writing a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be opened or read.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The recording.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP library rejected part of the file.
    #[error("{}: {what}: {source}", path.display())]
    Mcap {
        /// The recording.
        path: PathBuf,
        /// What was being read or written ("summary section", "chunk at offset 1234", ...).
        what: String,
        /// The cause.
        source: mcap::McapError,
    },
    /// The file's structure is inconsistent (an index pointing outside the file, a record too
    /// large for the configured limits, ...).
    #[error("{}: {what}", path.display())]
    Corrupt {
        /// The recording.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// A topic that was asked for is not in the recording (or, in a cut one, not in the part
    /// that is left).
    #[error("{}: no topic {topic:?} in the recording{}", path.display(), cut_note(cut_at))]
    UnknownTopic {
        /// The recording.
        path: PathBuf,
        /// The topic asked for.
        topic: String,
        /// For a cut recording, the offset where reading stopped.
        cut_at: Option<u64>,
    },
    /// The time range asked for ends before it starts.
    #[error("{}: time range ends ({end} ns) before it starts ({start} ns)", path.display())]
    BadTimeRange {
        /// The recording.
        path: PathBuf,
        /// Start of the range (log time, ns).
        start: u64,
        /// End of the range (log time, ns).
        end: u64,
    },
    /// The topic's schema or encoding is not one this module decodes (or does not match what
    /// its name promises).
    #[error("{}: topic {topic}: {source}", path.display())]
    Schema {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What is not supported.
        source: SchemaError,
    },
    /// One message could not be decoded or failed validation.
    #[error(
        "{}: topic {topic}, message {index} (log time {log_time} ns): {source}",
        path.display()
    )]
    Message {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Index of the message among the messages of this topic yielded by the reader (0 for
        /// the first).
        index: u64,
        /// Log time of the message (recorder clock, ns).
        log_time: u64,
        /// The cause.
        source: DecodeError,
    },
    /// A message given to the writer is invalid.
    #[error("{}: cannot write on topic {topic}: {source}", path.display())]
    InvalidOutput {
        /// The file being written.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What is wrong with the message.
        source: DecodeError,
    },
    /// A topic is written with two different schemas or encodings.
    #[error(
        "{}: topic {topic} is already written as {existing}, cannot write it as {requested}",
        path.display()
    )]
    TopicConflict {
        /// The file being written.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Schema name and message encoding already registered.
        existing: String,
        /// Schema name and message encoding asked for.
        requested: String,
    },
    /// The live view refused a channel.
    #[error("live view: topic {topic}: {reason}")]
    Live {
        /// The topic.
        topic: String,
        /// What the Foxglove SDK said.
        reason: String,
    },
    /// Creating or renaming the output failed, or it exists and may not be replaced.
    #[error(transparent)]
    Write(#[from] WriteError),
}

fn cut_note(cut_at: &Option<u64>) -> String {
    cut_at.map_or_else(String::new, |at| {
        format!(" that is left: the file is cut, reading stopped at offset {at}")
    })
}

/// Why a channel cannot be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SchemaError {
    /// The schema name is not one this module knows (or the channel has no schema).
    #[error(
        "schema {schema_name:?} (schema encoding {schema_encoding:?}, message encoding \
         {message_encoding:?}) is not one gyrocal decodes"
    )]
    Unsupported {
        /// Schema name ("" when the channel has no schema).
        schema_name: String,
        /// Schema encoding.
        schema_encoding: String,
        /// Message encoding of the channel.
        message_encoding: String,
    },
    /// The schema name is known but the encodings or the schema contents do not match it.
    #[error("schema {schema_name:?} does not match the expected definition: {reason}")]
    Mismatch {
        /// Schema name.
        schema_name: String,
        /// What differs.
        reason: String,
    },
}

/// Why one message's bytes could not be decoded, or why the decoded message is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The message ended before a field was complete.
    #[error("field {field}: needs {needed} bytes at offset {offset} but only {available} remain")]
    Truncated {
        /// The field being read.
        field: String,
        /// Offset in the message where the field starts.
        offset: usize,
        /// Bytes the field needs.
        needed: u64,
        /// Bytes left in the message.
        available: usize,
    },
    /// A field has an invalid value.
    #[error("field {field}: {reason}")]
    Invalid {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// An image is inconsistent or cannot be converted.
    #[error("{0}")]
    Image(#[from] ImageError),
    /// The message is not of the type asked for (for example an Imu where an image was
    /// expected).
    #[error("expected {expected}, the topic carries {found}")]
    WrongType {
        /// What the caller wanted.
        expected: &'static str,
        /// What the topic carries.
        found: &'static str,
    },
}

/// Image validation and conversion errors.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// The image has no pixels (what some drivers publish for a failed capture): nothing to
    /// look for spots in.
    #[error("image of {width} x {height} pixels has no pixels")]
    Empty {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
    },
    /// `data` holds fewer bytes than `step * height`.
    #[error(
        "image data holds {len} bytes, fewer than step * height = {step} * {height} = {needed}"
    )]
    DataTooShort {
        /// Bytes present.
        len: usize,
        /// Row stride.
        step: u32,
        /// Rows.
        height: u32,
        /// `step * height`.
        needed: u64,
    },
    /// `step` is smaller than a row of pixels.
    #[error(
        "image step {step} is smaller than width * bytes per pixel = {width} * {bytes_per_pixel} \
         for encoding {encoding}"
    )]
    StepTooSmall {
        /// Row stride.
        step: u32,
        /// Pixels per row.
        width: u32,
        /// Bytes per pixel of the encoding.
        bytes_per_pixel: u32,
        /// The pixel encoding.
        encoding: String,
    },
    /// The pixel encoding is not one gyrocal converts to grey.
    #[error(
        "pixel encoding {0:?} is not supported (use mono8, mono16, rgb8, bgr8, rgba8 or bgra8)"
    )]
    UnsupportedEncoding(String),
    /// The compressed format is not one gyrocal decodes.
    #[error("compressed image format {0:?} is not supported (use png or jpeg)")]
    UnsupportedFormat(String),
    /// The image is larger than the configured limits.
    #[error("image of {width} x {height} pixels exceeds the limit of {max_width} x {max_height}")]
    TooLarge {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Largest width allowed.
        max_width: u32,
        /// Largest height allowed.
        max_height: u32,
    },
    /// The compressed payload is not a decodable image.
    #[error("compressed {format} image cannot be decoded: {reason}")]
    NotDecodable {
        /// The format tried.
        format: String,
        /// The decoder's message.
        reason: String,
    },
    /// Encoding an image (for writing) failed.
    #[error("cannot encode image: {0}")]
    Encode(String),
    /// The message is not an image (its type named).
    #[error("a {0} message is not an image")]
    NotAnImage(&'static str),
    /// The spot detector cannot view the image as it is (its dimensions).
    #[error("image cannot be measured: {0}")]
    Unmeasurable(String),
}
