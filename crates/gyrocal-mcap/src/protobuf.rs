//! Foxglove `foxglove.RawImage` and `foxglove.CompressedImage` in protobuf encoding: a small
//! wire-format reader for the known field numbers, and a check of the channel's
//! `FileDescriptorSet` that the message really has those numbers.
//!
//! Field numbers (Foxglove SDK `schemas/proto/foxglove/*.proto`):
//! `RawImage { Timestamp timestamp = 1; string frame_id = 7; fixed32 width = 2;
//! fixed32 height = 3; string encoding = 4; fixed32 step = 5; bytes data = 6; }`,
//! `CompressedImage { Timestamp timestamp = 1; string frame_id = 4; bytes data = 2;
//! string format = 3; }`, `google.protobuf.Timestamp { int64 seconds = 1; int32 nanos = 2; }`.
//! Unknown fields are skipped; integer fields are accepted as fixed32 or varint. The writer
//! encodes these messages with the Foxglove SDK's own types (`to_foxglove_raw_image`, ...).

use bytes::Bytes;

use crate::error::{DecodeError, SchemaError};
use crate::types::{CompressedImage, Image, Time};

/// One field value on the wire.
#[derive(Debug, Clone, Copy)]
enum Value<'a> {
    Varint(u64),
    /// A 64-bit fixed field (skipped: none of the fields read here is one).
    Fixed64,
    Bytes(&'a [u8]),
    Fixed32(u32),
}

/// Iterates over the fields of one protobuf message, bounds-checked.
#[derive(Debug)]
struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Name of the message, for errors.
    what: &'static str,
}

impl<'a> Fields<'a> {
    fn new(buf: &'a [u8], what: &'static str) -> Self {
        Self { buf, pos: 0, what }
    }

    fn err(&self, reason: String) -> DecodeError {
        DecodeError::Invalid {
            field: self.what.to_owned(),
            reason,
        }
    }

    fn varint(&mut self) -> Result<u64, DecodeError> {
        let mut v = 0u64;
        for i in 0..10 {
            let Some(&b) = self.buf.get(self.pos) else {
                return Err(DecodeError::Truncated {
                    field: self.what.to_owned(),
                    offset: self.pos,
                    needed: 1,
                    available: 0,
                });
            };
            self.pos += 1;
            if i == 9 && b > 1 {
                return Err(self.err("varint longer than 64 bits".into()));
            }
            v |= u64::from(b & 0x7f) << (7 * i);
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(self.err("varint longer than 10 bytes".into()))
    }

    fn take(&mut self, n: u64) -> Result<&'a [u8], DecodeError> {
        let available = self.buf.len() - self.pos;
        if n > available as u64 {
            return Err(DecodeError::Truncated {
                field: self.what.to_owned(),
                offset: self.pos,
                needed: n,
                available,
            });
        }
        let s = &self.buf[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(s)
    }

    /// The next `(field number, value)`, or `None` at the end of the message.
    fn next_field(&mut self) -> Result<Option<(u32, Value<'a>)>, DecodeError> {
        if self.pos == self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let number = key >> 3;
        if number == 0 || number > u64::from(u32::MAX >> 3) {
            return Err(self.err(format!("invalid field number {number}")));
        }
        let value = match key & 7 {
            0 => Value::Varint(self.varint()?),
            1 => {
                self.take(8)?;
                Value::Fixed64
            }
            2 => {
                let n = self.varint()?;
                Value::Bytes(self.take(n)?)
            }
            5 => {
                let b = self.take(4)?;
                Value::Fixed32(u32::from_le_bytes(b.try_into().expect("4 bytes")))
            }
            t => return Err(self.err(format!("field {number} has unsupported wire type {t}"))),
        };
        Ok(Some((number as u32, value)))
    }
}

fn u32_field(v: Value<'_>, field: &str) -> Result<u32, DecodeError> {
    match v {
        Value::Fixed32(x) => Ok(x),
        Value::Varint(x) => u32::try_from(x).map_err(|_| DecodeError::Invalid {
            field: field.to_owned(),
            reason: format!("{x} does not fit 32 bits"),
        }),
        _ => Err(DecodeError::Invalid {
            field: field.to_owned(),
            reason: "wrong wire type".into(),
        }),
    }
}

fn bytes_field<'a>(v: Value<'a>, field: &str) -> Result<&'a [u8], DecodeError> {
    match v {
        Value::Bytes(b) => Ok(b),
        _ => Err(DecodeError::Invalid {
            field: field.to_owned(),
            reason: "wrong wire type".into(),
        }),
    }
}

fn string_field(v: Value<'_>, field: &str) -> Result<String, DecodeError> {
    let b = bytes_field(v, field)?;
    String::from_utf8(b.to_vec()).map_err(|_| DecodeError::Invalid {
        field: field.to_owned(),
        reason: "string is not UTF-8".into(),
    })
}

fn timestamp(v: Value<'_>) -> Result<Time, DecodeError> {
    let mut f = Fields::new(bytes_field(v, "timestamp")?, "timestamp");
    let (mut sec, mut nanos) = (0i64, 0i64);
    while let Some((n, v)) = f.next_field()? {
        match (n, v) {
            // int64 and int32 are two's complement varints (negative int32 as 10 bytes).
            (1, Value::Varint(x)) => sec = x as i64,
            (2, Value::Varint(x)) => nanos = x as i64,
            (1 | 2, _) => return Err(f.err("wrong wire type".into())),
            _ => {}
        }
    }
    if !(0..1_000_000_000).contains(&nanos) {
        return Err(DecodeError::Invalid {
            field: "timestamp.nanos".into(),
            reason: format!("{nanos} is not in 0..1e9"),
        });
    }
    Ok(Time {
        sec,
        nanosec: nanos as u32,
    })
}

/// Decodes a protobuf `foxglove.RawImage`, its pixels shared with `bytes`.
pub(crate) fn decode_raw_image(bytes: &Bytes) -> Result<Image, DecodeError> {
    let mut f = Fields::new(bytes, "foxglove.RawImage");
    let mut img = Image::default();
    while let Some((n, v)) = f.next_field()? {
        match n {
            1 => img.header.stamp = timestamp(v)?,
            7 => img.header.frame_id = string_field(v, "frame_id")?,
            2 => img.width = u32_field(v, "width")?,
            3 => img.height = u32_field(v, "height")?,
            4 => img.encoding = string_field(v, "encoding")?,
            5 => img.step = u32_field(v, "step")?,
            6 => img.data = bytes.slice_ref(bytes_field(v, "data")?),
            _ => {}
        }
    }
    Ok(img)
}

/// Decodes a protobuf `foxglove.CompressedImage`, its data shared with `bytes`.
pub(crate) fn decode_compressed_image(bytes: &Bytes) -> Result<CompressedImage, DecodeError> {
    let mut f = Fields::new(bytes, "foxglove.CompressedImage");
    let mut img = CompressedImage::default();
    while let Some((n, v)) = f.next_field()? {
        match n {
            1 => img.header.stamp = timestamp(v)?,
            4 => img.header.frame_id = string_field(v, "frame_id")?,
            2 => img.data = bytes.slice_ref(bytes_field(v, "data")?),
            3 => img.format = string_field(v, "format")?,
            _ => {}
        }
    }
    Ok(img)
}

// FieldDescriptorProto.Type values used below.
const TYPE_FIXED32: u64 = 7;
const TYPE_STRING: u64 = 9;
const TYPE_MESSAGE: u64 = 11;
const TYPE_BYTES: u64 = 12;
const TYPE_UINT32: u64 = 13;

/// Expected fields: name, number, accepted types, required.
type Expected = &'static [(&'static str, u32, &'static [u64], bool)];

const RAW_IMAGE_FIELDS: Expected = &[
    ("timestamp", 1, &[TYPE_MESSAGE], false),
    ("frame_id", 7, &[TYPE_STRING], false),
    ("width", 2, &[TYPE_FIXED32, TYPE_UINT32], true),
    ("height", 3, &[TYPE_FIXED32, TYPE_UINT32], true),
    ("encoding", 4, &[TYPE_STRING], true),
    ("step", 5, &[TYPE_FIXED32, TYPE_UINT32], true),
    ("data", 6, &[TYPE_BYTES], true),
];

const COMPRESSED_IMAGE_FIELDS: Expected = &[
    ("timestamp", 1, &[TYPE_MESSAGE], false),
    ("frame_id", 4, &[TYPE_STRING], false),
    ("data", 2, &[TYPE_BYTES], true),
    ("format", 3, &[TYPE_STRING], true),
];

/// A field as declared in a descriptor.
#[derive(Debug, Default)]
struct DeclaredField {
    name: String,
    number: u64,
    ty: u64,
}

fn mismatch(schema_name: &str, reason: impl Into<String>) -> SchemaError {
    SchemaError::Mismatch {
        schema_name: schema_name.to_owned(),
        reason: reason.into(),
    }
}

/// Finds message `name` (e.g. `RawImage`) of package `package` in a `FileDescriptorSet` and
/// returns its fields.
fn find_message(
    set: &[u8],
    package: &str,
    name: &str,
) -> Result<Option<Vec<DeclaredField>>, DecodeError> {
    let mut files = Fields::new(set, "FileDescriptorSet");
    while let Some((n, v)) = files.next_field()? {
        if n != 1 {
            continue;
        }
        let mut file = Fields::new(bytes_field(v, "file")?, "FileDescriptorProto");
        let mut pkg = String::new();
        let mut messages = Vec::new();
        while let Some((n, v)) = file.next_field()? {
            match n {
                2 => pkg = string_field(v, "package")?,
                4 => messages.push(bytes_field(v, "message_type")?),
                _ => {}
            }
        }
        if pkg != package {
            continue;
        }
        for m in messages {
            let mut msg = Fields::new(m, "DescriptorProto");
            let mut msg_name = String::new();
            let mut fields = Vec::new();
            while let Some((n, v)) = msg.next_field()? {
                match n {
                    1 => msg_name = string_field(v, "name")?,
                    2 => {
                        let mut fd = Fields::new(bytes_field(v, "field")?, "FieldDescriptorProto");
                        let mut d = DeclaredField::default();
                        while let Some((n, v)) = fd.next_field()? {
                            match (n, v) {
                                (1, v) => d.name = string_field(v, "name")?,
                                (3, Value::Varint(x)) => d.number = x,
                                (5, Value::Varint(x)) => d.ty = x,
                                _ => {}
                            }
                        }
                        fields.push(d);
                    }
                    _ => {}
                }
            }
            if msg_name == name {
                return Ok(Some(fields));
            }
        }
    }
    Ok(None)
}

/// Checks that the `FileDescriptorSet` in `schema_data` declares `schema_name`
/// (`foxglove.RawImage` or `foxglove.CompressedImage`) with the field numbers this module reads.
pub(crate) fn check_descriptor(schema_name: &str, schema_data: &[u8]) -> Result<(), SchemaError> {
    let (package, name, expected) = match schema_name {
        "foxglove.RawImage" => ("foxglove", "RawImage", RAW_IMAGE_FIELDS),
        "foxglove.CompressedImage" => ("foxglove", "CompressedImage", COMPRESSED_IMAGE_FIELDS),
        _ => return Err(mismatch(schema_name, "not a Foxglove image schema")),
    };
    let fields = find_message(schema_data, package, name)
        .map_err(|e| mismatch(schema_name, format!("unreadable FileDescriptorSet: {e}")))?
        .ok_or_else(|| {
            mismatch(
                schema_name,
                format!("the FileDescriptorSet does not declare {schema_name}"),
            )
        })?;
    for &(fname, number, types, required) in expected {
        match fields.iter().find(|f| f.name == fname) {
            Some(f) if f.number != u64::from(number) || !types.contains(&f.ty) => {
                return Err(mismatch(
                    schema_name,
                    format!(
                        "field {fname} is number {} of type {}, expected number {number} of \
                         type {types:?}",
                        f.number, f.ty
                    ),
                ));
            }
            Some(_) => {}
            None if required => {
                return Err(mismatch(
                    schema_name,
                    format!("field {fname} is not declared"),
                ));
            }
            None => {}
        }
    }
    // A field of another name on one of our numbers would be misread.
    for f in &fields {
        if let Some(&(fname, ..)) = expected.iter().find(|e| u64::from(e.1) == f.number)
            && fname != f.name
        {
            return Err(mismatch(
                schema_name,
                format!("field number {} is {}, expected {fname}", f.number, f.name),
            ));
        }
    }
    Ok(())
}

/// The Foxglove SDK's time of a ROS time (clamped to what it holds, 1970 to 2106).
fn fox_time(t: &Time) -> foxglove::schemas::Timestamp {
    let sec = u32::try_from(t.sec.max(0)).unwrap_or(u32::MAX);
    foxglove::schemas::Timestamp::new(sec, t.nanosec.min(999_999_999))
}

/// A raw image as the Foxglove SDK's `foxglove.RawImage` (what the writer encodes).
pub(crate) fn to_foxglove_raw_image(img: &Image) -> foxglove::schemas::RawImage {
    foxglove::schemas::RawImage {
        timestamp: Some(fox_time(&img.header.stamp)),
        frame_id: img.header.frame_id.clone(),
        width: img.width,
        height: img.height,
        encoding: img.encoding.clone(),
        step: img.step,
        data: img.data.clone(),
    }
}

/// A compressed image as the Foxglove SDK's `foxglove.CompressedImage`.
pub(crate) fn to_foxglove_compressed_image(
    img: &CompressedImage,
) -> foxglove::schemas::CompressedImage {
    foxglove::schemas::CompressedImage {
        timestamp: Some(fox_time(&img.header.stamp)),
        frame_id: img.header.frame_id.clone(),
        data: img.data.clone(),
        format: img.format.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Header;

    /// A minimal protobuf writer, for malformed messages and descriptors.
    #[derive(Debug, Default)]
    struct PbWriter {
        out: Vec<u8>,
    }

    impl PbWriter {
        fn varint(&mut self, mut v: u64) {
            while v >= 0x80 {
                self.out.push((v as u8) | 0x80);
                v >>= 7;
            }
            self.out.push(v as u8);
        }

        fn uint(&mut self, field: u32, v: u64) {
            self.varint(u64::from(field) << 3);
            self.varint(v);
        }

        fn bytes(&mut self, field: u32, b: &[u8]) {
            self.varint((u64::from(field) << 3) | 2);
            self.varint(b.len() as u64);
            self.out.extend_from_slice(b);
        }
    }

    fn field_descriptor(name: &str, number: u32, ty: u64, type_name: Option<&str>) -> Vec<u8> {
        let mut w = PbWriter::default();
        w.bytes(1, name.as_bytes());
        w.uint(3, u64::from(number));
        w.uint(4, 1); // LABEL_OPTIONAL
        w.uint(5, ty);
        if let Some(t) = type_name {
            w.bytes(6, t.as_bytes());
        }
        w.out
    }

    fn image() -> Image {
        Image {
            header: Header {
                stamp: Time { sec: 3, nanosec: 7 },
                frame_id: "cam".into(),
            },
            height: 2,
            width: 2,
            encoding: "mono8".into(),
            is_bigendian: false,
            step: 2,
            data: vec![1, 2, 3, 4].into(),
        }
    }

    fn sdk_encoded<T: foxglove::Encode>(m: &T) -> Vec<u8> {
        let mut out = Vec::new();
        m.encode(&mut out).unwrap();
        out
    }

    fn sdk_schema<T: foxglove::Encode>() -> Vec<u8> {
        T::get_schema().unwrap().data.into_owned()
    }

    fn encode_raw_image(img: &Image) -> Vec<u8> {
        sdk_encoded(&to_foxglove_raw_image(img))
    }

    #[test]
    fn what_the_foxglove_sdk_encodes_decodes() {
        let img = image();
        assert_eq!(
            decode_raw_image(&Bytes::copy_from_slice(&encode_raw_image(&img))).unwrap(),
            img
        );
        let c = CompressedImage {
            header: img.header.clone(),
            format: "png".into(),
            data: vec![5; 3].into(),
        };
        assert_eq!(
            decode_compressed_image(&sdk_encoded(&to_foxglove_compressed_image(&c)).into())
                .unwrap(),
            c
        );
    }

    #[test]
    fn truncations_and_garbage_are_errors() {
        let b = encode_raw_image(&image());
        for n in 1..b.len() {
            // Either an error or a (partial) image, never a panic; cutting inside a field errs.
            let _ = decode_raw_image(&Bytes::copy_from_slice(&b[..n]));
        }
        assert!(decode_raw_image(&Bytes::copy_from_slice(&b[..b.len() - 1])).is_err());
        assert!(
            decode_raw_image(&Bytes::copy_from_slice(&[0x0b])).is_err(),
            "group wire type"
        );
        assert!(
            decode_raw_image(&Bytes::copy_from_slice(&[
                0x32, 0xff, 0xff, 0xff, 0xff, 0x0f
            ]))
            .is_err(),
            "huge length"
        );
        assert!(
            decode_raw_image(&Bytes::copy_from_slice(&[0x08; 12])).is_err(),
            "overlong varint"
        );
    }

    #[test]
    fn descriptors_are_checked() {
        // The Foxglove SDK's own descriptors pass.
        let raw = sdk_schema::<foxglove::schemas::RawImage>();
        check_descriptor("foxglove.RawImage", &raw).unwrap();
        let compressed = sdk_schema::<foxglove::schemas::CompressedImage>();
        check_descriptor("foxglove.CompressedImage", &compressed).unwrap();
        // A RawImage descriptor does not declare CompressedImage.
        let e = check_descriptor("foxglove.CompressedImage", &raw).unwrap_err();
        assert!(e.to_string().contains("does not declare"), "{e}");
        // A RawImage whose data is field 8.
        let mut msg = PbWriter::default();
        msg.bytes(1, b"RawImage");
        for (name, number, ty) in [
            ("width", 2, TYPE_FIXED32),
            ("height", 3, TYPE_FIXED32),
            ("encoding", 4, TYPE_STRING),
            ("step", 5, TYPE_FIXED32),
            ("data", 8, TYPE_BYTES),
        ] {
            msg.bytes(2, &field_descriptor(name, number, ty, None));
        }
        let mut file = PbWriter::default();
        file.bytes(2, b"foxglove");
        file.bytes(4, &msg.out);
        let mut set = PbWriter::default();
        set.bytes(1, &file.out);
        let e = check_descriptor("foxglove.RawImage", &set.out).unwrap_err();
        assert!(e.to_string().contains("field data is number 8"), "{e}");
        assert!(check_descriptor("foxglove.RawImage", b"\xff\xff").is_err());
        assert!(check_descriptor("foxglove.RawImage", b"").is_err());
    }
}
