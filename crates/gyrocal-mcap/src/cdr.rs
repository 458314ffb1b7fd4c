//! A small reader and writer for the OMG CDR encoding that ROS 2 uses on the wire (and so in
//! rosbag2 MCAP files with message encoding `cdr`).
//!
//! Hand-written rather than serde-based so that every read is checked against the bytes that
//! remain (a length prefix is compared with the remaining bytes *before* anything is allocated)
//! and so that every error names the field being read.
//!
//! Layout: a 4-byte encapsulation header (representation identifier, big-endian `u16`, then two
//! option bytes), then the fields in declaration order, each primitive aligned to its own size
//! (8-byte values to 4 in XCDR2) relative to the byte after the header. Strings are a `u32`
//! length that counts a terminating NUL, then the bytes; sequences a `u32` element count, then
//! the elements; fixed arrays have no prefix.

use crate::error::DecodeError;

/// Representation identifiers of the encapsulation header that we read.
const CDR_BE: u16 = 0x0000;
const CDR_LE: u16 = 0x0001;
const CDR2_BE: u16 = 0x0006;
const CDR2_LE: u16 = 0x0007;

/// Reads CDR fields in order, bounds-checked.
#[derive(Debug)]
pub(crate) struct CdrReader<'a> {
    /// The payload after the encapsulation header.
    buf: &'a [u8],
    pos: usize,
    little_endian: bool,
    /// Largest alignment applied (8 for classic CDR, 4 for XCDR2).
    max_align: usize,
}

impl<'a> CdrReader<'a> {
    /// Starts reading a message: checks the encapsulation header.
    pub(crate) fn new(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        if bytes.len() < 4 {
            return Err(DecodeError::Truncated {
                field: "CDR encapsulation header".into(),
                offset: 0,
                needed: 4,
                available: bytes.len(),
            });
        }
        let id = u16::from_be_bytes([bytes[0], bytes[1]]);
        let (little_endian, max_align) = match id {
            CDR_BE => (false, 8),
            CDR_LE => (true, 8),
            CDR2_BE => (false, 4),
            CDR2_LE => (true, 4),
            other => {
                return Err(DecodeError::Invalid {
                    field: "CDR encapsulation header".into(),
                    reason: format!(
                        "representation {other:#06x} is not plain CDR (0x0000/0x0001) or plain \
                         XCDR2 (0x0006/0x0007)"
                    ),
                });
            }
        };
        Ok(Self {
            buf: &bytes[4..],
            pos: 0,
            little_endian,
            max_align,
        })
    }

    /// Bytes not read yet.
    #[cfg(test)]
    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    fn align(&mut self, size: usize, field: &str) -> Result<(), DecodeError> {
        // Element sizes and the largest alignment (4 or 8) are powers of two: a mask instead of
        // two integer divisions, which were most of the decoding time of an Imu message.
        let a = size.min(self.max_align);
        debug_assert!(a.is_power_of_two());
        let pad = self.pos.wrapping_neg() & (a - 1);
        if pad > self.buf.len() - self.pos {
            return Err(self.truncated(field, pad as u64));
        }
        self.pos += pad;
        Ok(())
    }

    fn truncated(&self, field: &str, needed: u64) -> DecodeError {
        DecodeError::Truncated {
            field: field.to_owned(),
            // Offsets are reported in the whole message, header included.
            offset: self.pos + 4,
            needed,
            available: self.buf.len() - self.pos,
        }
    }

    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], DecodeError> {
        if n > self.buf.len() - self.pos {
            return Err(self.truncated(field, n as u64));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self, field: &str) -> Result<[u8; N], DecodeError> {
        self.align(N, field)?;
        let s = self.take(N, field)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if self.little_endian != cfg!(target_endian = "little") {
            a.reverse();
        }
        Ok(a)
    }

    pub(crate) fn u8(&mut self, field: &str) -> Result<u8, DecodeError> {
        Ok(self.take(1, field)?[0])
    }

    pub(crate) fn bool(&mut self, field: &str) -> Result<bool, DecodeError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(DecodeError::Invalid {
                field: field.to_owned(),
                reason: format!("boolean byte is {v}, not 0 or 1"),
            }),
        }
    }

    pub(crate) fn u32(&mut self, field: &str) -> Result<u32, DecodeError> {
        Ok(u32::from_ne_bytes(self.fixed::<4>(field)?))
    }

    pub(crate) fn i32(&mut self, field: &str) -> Result<i32, DecodeError> {
        Ok(i32::from_ne_bytes(self.fixed::<4>(field)?))
    }

    pub(crate) fn f64(&mut self, field: &str) -> Result<f64, DecodeError> {
        Ok(f64::from_ne_bytes(self.fixed::<8>(field)?))
    }

    /// A fixed-size array of `f64` (no length prefix).
    pub(crate) fn f64_array<const N: usize>(
        &mut self,
        field: &str,
    ) -> Result<[f64; N], DecodeError> {
        let mut a = [0.0; N];
        if N == 0 {
            return Ok(a);
        }
        // Aligned once: each element is 8 bytes, so the next stays aligned.
        self.align(8, field)?;
        let bytes = self.take(8 * N, field)?;
        for (v, b) in a.iter_mut().zip(bytes.chunks_exact(8)) {
            let mut e = [0u8; 8];
            e.copy_from_slice(b);
            *v = if self.little_endian {
                f64::from_le_bytes(e)
            } else {
                f64::from_be_bytes(e)
            };
        }
        Ok(a)
    }

    /// A sequence length, checked against the bytes that remain for `elem_size`-byte elements.
    fn seq_len(&mut self, elem_size: usize, field: &str) -> Result<usize, DecodeError> {
        let n = self.u32(field)? as usize;
        // Elements are aligned; an empty sequence has no element to pad for.
        if n > 0 && elem_size > 1 {
            self.align(elem_size, field)?;
        }
        let bytes = (n as u64).saturating_mul(elem_size as u64);
        if bytes > (self.buf.len() - self.pos) as u64 {
            return Err(self.truncated(field, bytes));
        }
        Ok(n)
    }

    pub(crate) fn string(&mut self, field: &str) -> Result<String, DecodeError> {
        let n = self.seq_len(1, field)?;
        let mut s = self.take(n, field)?;
        // The length counts the terminating NUL; tolerate writers that leave it out.
        if let [head @ .., 0] = s {
            s = head;
        }
        match std::str::from_utf8(s) {
            Ok(s) => Ok(s.to_owned()),
            Err(e) => Err(DecodeError::Invalid {
                field: field.to_owned(),
                reason: format!("string is not UTF-8 ({e})"),
            }),
        }
    }

    /// A `sequence<uint8>` borrowed from the message.
    pub(crate) fn bytes(&mut self, field: &str) -> Result<&'a [u8], DecodeError> {
        let n = self.seq_len(1, field)?;
        self.take(n, field)
    }

    pub(crate) fn f64_seq(&mut self, field: &str) -> Result<Vec<f64>, DecodeError> {
        let n = self.seq_len(8, field)?;
        let mut v = Vec::with_capacity(n);
        for _ in 0..n {
            v.push(self.f64(field)?);
        }
        Ok(v)
    }
}

/// Writes little-endian classic CDR (representation 0x0001), as ROS 2 does.
#[derive(Debug)]
pub(crate) struct CdrWriter {
    out: Vec<u8>,
}

impl CdrWriter {
    #[cfg(test)]
    pub(crate) fn new() -> Self {
        Self {
            out: vec![0x00, 0x01, 0x00, 0x00],
        }
    }

    pub(crate) fn with_capacity(n: usize) -> Self {
        let mut out = Vec::with_capacity(n + 4);
        out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
        Self { out }
    }

    fn align(&mut self, size: usize) {
        let pos = self.out.len() - 4;
        let pad = (size - pos % size) % size;
        self.out.extend(std::iter::repeat_n(0u8, pad));
    }

    pub(crate) fn u8(&mut self, v: u8) {
        self.out.push(v);
    }

    pub(crate) fn bool(&mut self, v: bool) {
        self.out.push(u8::from(v));
    }

    pub(crate) fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn i32(&mut self, v: i32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn f64(&mut self, v: f64) {
        self.align(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn f64_array(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    /// A sequence length; fails when it does not fit the `u32` prefix.
    fn len(&mut self, n: usize, field: &str) -> Result<(), DecodeError> {
        let n = u32::try_from(n).map_err(|_| DecodeError::Invalid {
            field: field.to_owned(),
            reason: format!("{n} elements do not fit a CDR sequence"),
        })?;
        self.u32(n);
        Ok(())
    }

    pub(crate) fn string(&mut self, s: &str, field: &str) -> Result<(), DecodeError> {
        if s.as_bytes().contains(&0) {
            return Err(DecodeError::Invalid {
                field: field.to_owned(),
                reason: "string contains a NUL byte".into(),
            });
        }
        self.len(s.len() + 1, field)?;
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
        Ok(())
    }

    pub(crate) fn bytes(&mut self, b: &[u8], field: &str) -> Result<(), DecodeError> {
        self.len(b.len(), field)?;
        self.out.extend_from_slice(b);
        Ok(())
    }

    pub(crate) fn f64_seq(&mut self, v: &[f64], field: &str) -> Result<(), DecodeError> {
        self.len(v.len(), field)?;
        self.f64_array(v);
        Ok(())
    }

    pub(crate) fn finish(self) -> Vec<u8> {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_alignment() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        w.string("ab", "s").unwrap();
        w.bytes(&[1, 2, 3], "b").unwrap();
        w.f64_seq(&[2.0, -3.0], "d").unwrap();
        w.bool(true);
        w.i32(-4);
        let bytes = w.finish();
        // Header, u8 + 7 padding, f64, "ab\0" with its length, 1 padding, 3 bytes with their
        // length, 1 padding, count + 4 padding + two f64, bool + 3 padding, i32.
        assert_eq!(bytes.len(), 4 + 8 + 8 + 7 + 1 + 7 + 1 + 8 + 16 + 4 + 4);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("f").unwrap(), 1.5);
        assert_eq!(r.string("s").unwrap(), "ab");
        assert_eq!(r.bytes("b").unwrap(), &[1, 2, 3]);
        assert_eq!(r.f64_seq("d").unwrap(), vec![2.0, -3.0]);
        assert!(r.bool("t").unwrap());
        assert_eq!(r.i32("i").unwrap(), -4);
        assert_eq!(r.remaining(), 0);
        assert!(matches!(r.u8("end"), Err(DecodeError::Truncated { .. })));
    }

    #[test]
    fn big_endian_and_xcdr2() {
        // Big-endian classic CDR: u32 1 then f64 aligned to 8.
        let mut b = vec![0x00, 0x00, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0];
        b.extend_from_slice(&2.0f64.to_be_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u32("n").unwrap(), 1);
        assert_eq!(r.f64("x").unwrap(), 2.0);
        // XCDR2 little-endian: f64 aligned to 4 only.
        let mut b = vec![0x00, 0x07, 0, 0, 1, 0, 0, 0];
        b.extend_from_slice(&2.0f64.to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u32("n").unwrap(), 1);
        assert_eq!(r.f64("x").unwrap(), 2.0);
    }

    #[test]
    fn lengths_are_checked_before_allocating() {
        // A sequence claiming 4 billion doubles in a 12-byte message.
        let b = [0x00, 0x01, 0, 0, 0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0];
        let e = CdrReader::new(&b).unwrap().f64_seq("d").unwrap_err();
        assert!(e.to_string().contains("field d"), "{e}");
        let e = CdrReader::new(&b).unwrap().string("frame_id").unwrap_err();
        assert!(matches!(e, DecodeError::Truncated { .. }));
        assert!(CdrReader::new(&[0, 1]).is_err());
        assert!(CdrReader::new(&[0, 2, 0, 0]).is_err());
        let e = CdrReader::new(&[0, 1, 0, 0, 2])
            .unwrap()
            .bool("flag")
            .unwrap_err();
        assert!(e.to_string().contains("flag"));
    }
}
