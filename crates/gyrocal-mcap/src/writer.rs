//! Writing MCAP recordings (simulator output, result files).
//!
//! The file is written to a temporary file in the destination directory and renamed into
//! place by [`RecordingWriter::finish`], as [`gyrocal_output::write::write_atomic`] does: a reader never
//! sees a half-written recording, and an existing file is replaced only with
//! [`WriterOptions::force`]. A writer dropped without `finish` leaves nothing behind.
//!
//! Chunks are compressed (zstd by default) and the summary has the schemas, channels,
//! Statistics, chunk indexes and message indexes, so [`super::Recording`] reads it indexed.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use gyrocal_output::write::WriteError;

use crate::error::{DecodeError, RecordingError};
use crate::protobuf;
use crate::types::{CompressedImage, Image, Ros2Message};

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChunkCompression {
    /// Zstandard (what rosbag2 uses).
    Zstd,
    /// LZ4 frames.
    Lz4,
}

/// Options of a [`RecordingWriter`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterOptions {
    /// Chunk compression (`None` for uncompressed chunks).
    pub compression: Option<ChunkCompression>,
    /// Target uncompressed chunk size (bytes).
    pub chunk_size: u64,
    /// Replace an existing file.
    pub force: bool,
    /// Header profile: [`ROS2_PROFILE`] for a file of ROS 2 messages only (every channel `cdr`
    /// with a `ros2msg` schema and the `offered_qos_profiles` metadata rosbag2 writes; any
    /// other channel is then refused), `""` for none.
    pub profile: String,
}

/// The MCAP `ros2` profile.
pub const ROS2_PROFILE: &str = "ros2";

/// The QoS profile a `ros2` file's channels declare (`offered_qos_profiles`, as rosbag2 writes
/// it): keep last 10, reliable, volatile, no deadline, lifespan or liveliness lease.
const OFFERED_QOS_PROFILES: &str = "- history: 1\n  depth: 10\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n  avoid_ros_namespace_conventions: false";

impl Default for WriterOptions {
    /// zstd, 4 MiB chunks, no overwrite, no profile.
    fn default() -> Self {
        Self {
            compression: Some(ChunkCompression::Zstd),
            chunk_size: 4 << 20,
            force: false,
            profile: String::new(),
        }
    }
}

#[derive(Debug)]
struct ChannelEntry {
    id: u16,
    schema_name: String,
    schema_encoding: String,
    schema_data: Vec<u8>,
    message_encoding: String,
    sequence: u32,
}

/// Writes an MCAP recording; see the module documentation.
pub struct RecordingWriter {
    path: PathBuf,
    force: bool,
    ros2: bool,
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    temp: Option<tempfile::TempPath>,
    channels: HashMap<String, ChannelEntry>,
    live: Option<Live>,
}

/// The live copy of a writer's channels: a Foxglove SDK context (whose sink, the live view's
/// WebSocket server, streams them) and the channel of each topic in it.
struct Live {
    sink: LiveSink,
    channels: HashMap<String, Arc<foxglove::RawChannel>>,
}

/// Where a writer's live copy goes ([`RecordingWriter::tee`]): a context whose sinks (a Foxglove
/// WebSocket server) get every channel and message, and how long a new channel waits for a
/// viewer to subscribe to it before its first message is logged (zero: not at all). A viewer
/// subscribes to a channel only once it is advertised, and a run faster than that round trip
/// would otherwise log a channel's messages before anyone listens.
#[derive(Debug, Clone)]
pub struct LiveSink {
    /// The context.
    pub context: Arc<foxglove::Context>,
    /// The wait for a subscription per new channel.
    pub subscribe_wait: std::time::Duration,
}

impl std::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl RecordingWriter {
    /// Starts writing `path` (through a temporary file beside it). Fails at once if `path`
    /// exists and `options.force` is not set.
    pub fn create(path: impl AsRef<Path>, options: WriterOptions) -> Result<Self, RecordingError> {
        let path = path.as_ref().to_path_buf();
        if !options.force && path.exists() {
            return Err(WriteError::Exists { path }.into());
        }
        let io = |source| {
            RecordingError::from(WriteError::Io {
                path: path.clone(),
                source,
            })
        };
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
            _ => PathBuf::from("."),
        };
        let tmp = gyrocal_output::write::output_tempfile_builder(".mcap.tmp")
            .tempfile_in(&dir)
            .map_err(io)?;
        let (file, temp) = tmp.into_parts();
        let mut opts = mcap::WriteOptions::new()
            .profile(options.profile.clone())
            .library(concat!(
                "gyrocal-io ",
                env!("CARGO_PKG_VERSION"),
                " (mcap-rust)"
            ))
            .chunk_size(Some(options.chunk_size))
            .compression(options.compression.map(|c| match c {
                ChunkCompression::Zstd => mcap::Compression::Zstd,
                ChunkCompression::Lz4 => mcap::Compression::Lz4,
            }));
        // Single-threaded compression: no worker threads, reproducible output.
        opts = opts.compression_threads(0);
        let mcap = opts
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| RecordingError::Mcap {
                path: path.clone(),
                what: "starting the recording".into(),
                source,
            })?;
        Ok(Self {
            path,
            force: options.force,
            ros2: options.profile == ROS2_PROFILE,
            mcap: Some(mcap),
            temp: Some(temp),
            channels: HashMap::new(),
            live: None,
        })
    }

    /// Streams every channel and message written from now on to `context` as well (the live
    /// view: its sinks, such as a Foxglove WebSocket server, get the same schemas, encodings
    /// and bytes as the file, at the same log times).
    pub fn tee(&mut self, sink: LiveSink) {
        self.live = Some(Live {
            sink,
            channels: HashMap::new(),
        });
    }

    /// Logs `data` on `topic` to the live copy only (not the file): for messages a viewer that
    /// connects late would otherwise miss, such as the rig's static transforms. Does nothing
    /// without [`RecordingWriter::tee`] or before the topic's first message.
    pub fn log_live(&self, topic: &str, log_time: u64, data: &[u8]) {
        if let Some(c) = self.live.as_ref().and_then(|l| l.channels.get(topic)) {
            c.log_with_meta(data, foxglove::PartialMetadata::with_log_time(log_time));
        }
    }

    /// The destination.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, what: String, source: mcap::McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.clone(),
            what,
            source,
        }
    }

    /// The channel of `topic`, registering its schema and channel on first use.
    fn channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<u16, RecordingError> {
        if let Some(c) = self.channels.get(topic) {
            if c.schema_name == schema_name
                && c.schema_encoding == schema_encoding
                && c.schema_data == schema_data
                && c.message_encoding == message_encoding
            {
                return Ok(c.id);
            }
            let existing = format!("{} ({})", c.schema_name, c.message_encoding);
            let requested =
                if c.schema_name == schema_name && c.message_encoding == message_encoding {
                    format!("{schema_name} ({message_encoding}) with a different schema text")
                } else {
                    format!("{schema_name} ({message_encoding})")
                };
            return Err(RecordingError::TopicConflict {
                path: self.path.clone(),
                topic: topic.to_owned(),
                existing,
                requested,
            });
        }
        let mut metadata = BTreeMap::new();
        if self.ros2 {
            if message_encoding != "cdr" || schema_encoding != "ros2msg" {
                return Err(RecordingError::TopicConflict {
                    path: self.path.clone(),
                    topic: topic.to_owned(),
                    existing: "the file's `ros2` profile (ROS 2 messages in CDR only)".into(),
                    requested: format!("{schema_name} ({message_encoding})"),
                });
            }
            metadata.insert(
                "offered_qos_profiles".to_owned(),
                OFFERED_QOS_PROFILES.to_owned(),
            );
        }
        let mcap = self.mcap.as_mut().expect("writer is open until finish");
        let ids = mcap
            .add_schema(schema_name, schema_encoding, schema_data)
            .and_then(|schema_id| mcap.add_channel(schema_id, topic, message_encoding, &metadata));
        let id = ids.map_err(|e| self.mcap_err(format!("registering topic {topic}"), e))?;
        if let Some(live) = &mut self.live {
            let schema = foxglove::Schema::new(schema_name, schema_encoding, schema_data.to_vec());
            let channel = live
                .sink
                .context
                .channel_builder(topic)
                .message_encoding(message_encoding)
                .schema(schema)
                .build_raw()
                .map_err(|e| RecordingError::Live {
                    topic: topic.to_owned(),
                    reason: e.to_string(),
                })?;
            let until = std::time::Instant::now() + live.sink.subscribe_wait;
            while !channel.has_sinks() && std::time::Instant::now() < until {
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
            live.channels.insert(topic.to_owned(), channel);
        }
        self.channels.insert(
            topic.to_owned(),
            ChannelEntry {
                id,
                schema_name: schema_name.to_owned(),
                schema_encoding: schema_encoding.to_owned(),
                schema_data: schema_data.to_vec(),
                message_encoding: message_encoding.to_owned(),
                sequence: 0,
            },
        );
        Ok(id)
    }

    fn write_bytes(
        &mut self,
        topic: &str,
        id: u16,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let entry = self.channels.get_mut(topic).expect("channel registered");
        entry.sequence = entry.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: entry.sequence,
            log_time,
            publish_time,
        };
        let mcap = self.mcap.as_mut().expect("writer is open until finish");
        mcap.write_to_known_channel(&header, data).map_err(|e| {
            self.mcap_err(
                format!("writing a message on {topic} at log time {log_time} ns"),
                e,
            )
        })?;
        self.log_live(topic, log_time, data);
        Ok(())
    }

    fn invalid(&self, topic: &str, source: DecodeError) -> RecordingError {
        RecordingError::InvalidOutput {
            path: self.path.clone(),
            topic: topic.to_owned(),
            source,
        }
    }

    /// Writes a ROS 2 message (CDR) on `topic`, registering the `ros2msg` schema and the
    /// channel (message encoding `cdr`) on first use. Images are validated first.
    /// `log_time` is the recorder clock, `publish_time` when it was published (ns); the
    /// message's header stamp is the sensor clock.
    pub fn write_ros2<M: Ros2Message + Validate>(
        &mut self,
        topic: &str,
        log_time: u64,
        publish_time: u64,
        msg: &M,
    ) -> Result<(), RecordingError> {
        msg.validate_for_write()
            .map_err(|e| self.invalid(topic, e))?;
        let bytes = msg.to_cdr().map_err(|e| self.invalid(topic, e))?;
        let id = self.channel(
            topic,
            M::TYPE_NAME,
            "ros2msg",
            M::DEFINITION.as_bytes(),
            "cdr",
        )?;
        self.write_bytes(topic, id, log_time, publish_time, &bytes)
    }

    /// Writes a JSON message on `topic`, registering schema `schema_name` with the JSON
    /// Schema text `json_schema` (schema encoding `jsonschema`, message encoding `json`) on
    /// first use (what other tools write; gyrocal's own results are protobuf,
    /// [`RecordingWriter::write_encoded`]).
    pub fn write_json<T: serde::Serialize + ?Sized>(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
        log_time: u64,
        publish_time: u64,
        value: &T,
    ) -> Result<(), RecordingError> {
        let bytes = serde_json::to_vec(value).map_err(|e| {
            self.invalid(
                topic,
                DecodeError::Invalid {
                    field: "json".into(),
                    reason: e.to_string(),
                },
            )
        })?;
        let id = self.channel(
            topic,
            schema_name,
            "jsonschema",
            json_schema.as_bytes(),
            "json",
        )?;
        self.write_bytes(topic, id, log_time, publish_time, &bytes)
    }

    /// Writes a message of a type the Foxglove SDK can encode: the Foxglove schemas
    /// (`foxglove::schemas::FrameTransform`, `CameraCalibration`, `SceneUpdate`, ...) and
    /// gyrocal's own [`crate::results`], protobuf with their descriptors as the schema.
    pub fn write_encoded<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        log_time: u64,
        publish_time: u64,
        msg: &T,
    ) -> Result<(), RecordingError> {
        let schema = T::get_schema().ok_or_else(|| {
            self.invalid(
                topic,
                DecodeError::Invalid {
                    field: "schema".into(),
                    reason: "the message type has no schema".into(),
                },
            )
        })?;
        let mut bytes = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
        msg.encode(&mut bytes).map_err(|e| {
            self.invalid(
                topic,
                DecodeError::Invalid {
                    field: schema.name.clone(),
                    reason: e.to_string(),
                },
            )
        })?;
        let id = self.channel(
            topic,
            &schema.name,
            &schema.encoding,
            &schema.data,
            &T::get_message_encoding(),
        )?;
        self.write_bytes(topic, id, log_time, publish_time, &bytes)
    }

    /// Writes a `foxglove.RawImage` in protobuf (the Foxglove SDK's schema and encoding).
    pub fn write_foxglove_raw_image(
        &mut self,
        topic: &str,
        log_time: u64,
        publish_time: u64,
        img: &Image,
    ) -> Result<(), RecordingError> {
        img.validate_for_write()
            .map_err(|e| self.invalid(topic, e))?;
        let msg = protobuf::to_foxglove_raw_image(img);
        self.write_encoded(topic, log_time, publish_time, &msg)
    }

    /// Writes a `foxglove.CompressedImage` in protobuf (the Foxglove SDK's schema and encoding).
    pub fn write_foxglove_compressed_image(
        &mut self,
        topic: &str,
        log_time: u64,
        publish_time: u64,
        img: &CompressedImage,
    ) -> Result<(), RecordingError> {
        let msg = protobuf::to_foxglove_compressed_image(img);
        self.write_encoded(topic, log_time, publish_time, &msg)
    }

    /// Writes the summary, flushes to disk and renames the file into place (not over an
    /// existing file unless `force`). Returns the destination.
    pub fn finish(mut self) -> Result<PathBuf, RecordingError> {
        let path = self.path.clone();
        let io = |source| {
            RecordingError::from(WriteError::Io {
                path: path.clone(),
                source,
            })
        };
        let mut mcap = self.mcap.take().expect("writer is open until finish");
        mcap.finish()
            .map_err(|e| self.mcap_err("writing the summary".into(), e))?;
        let mut out = mcap.into_inner();
        out.flush().map_err(io)?;
        let file = out.into_inner().map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        drop(file);
        let temp = self.temp.take().expect("temporary file until finish");
        gyrocal_output::write::persist(temp, &path, self.force)?;
        Ok(path)
    }
}

/// Checks done on a message before it is written.
pub trait Validate {
    /// `Ok` if the message may be written.
    fn validate_for_write(&self) -> Result<(), DecodeError> {
        Ok(())
    }
}

impl Validate for Image {
    /// The image must be consistent ([`Image::validate`]).
    fn validate_for_write(&self) -> Result<(), DecodeError> {
        self.validate().map_err(DecodeError::from)
    }
}

impl Validate for CompressedImage {}
impl Validate for crate::schemas::LitMarker {}
impl Validate for crate::types::Imu {}
impl Validate for crate::types::CameraInfo {}
impl Validate for crate::types::PoseWithCovarianceStamped {}
