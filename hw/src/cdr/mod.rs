//! A hand-written OMG CDR (XCDR1) encoder and decoder for the ROS 2 messages demine
//! exchanges with the Husky through zenoh-bridge-ros2dds, which forwards raw CDR.
//!
//! # Wire rules
//!
//! - A payload starts with a 4-byte encapsulation header: `00 01` (CDR, little
//!   endian) or `00 00` (CDR, big endian), then two option bytes that are ignored.
//!   The writer always emits `00 01 00 00`; the reader accepts both byte orders.
//! - A primitive of size `n` (1, 2, 4 or 8 bytes) starts at an offset that is a
//!   multiple of `n`, counted from the first byte **after** the header; padding
//!   bytes are zero.
//! - A string is a `u32` length that counts the terminating NUL, the bytes, then
//!   the NUL. The reader also accepts a zero length as the empty string.
//! - A sequence is a `u32` element count followed by the elements; a fixed array
//!   is its elements alone. Elements are aligned one by one, so a sequence of
//!   `f64` pads once after its count.
//! - Like the reference serializers, the writer adds no padding after the last
//!   field; the reader tolerates up to 3 trailing bytes (some DDS stacks pad the
//!   payload to a multiple of 4) and rejects more.
//!
//! Decoding never panics: any malformed or truncated input gives a [`CdrError`]
//! saying what was being read and where.

pub mod msgs;

use thiserror::Error;

/// Size of the encapsulation header in front of every payload.
pub const HEADER_LEN: usize = 4;

/// The encapsulation header the writer emits: CDR, little endian, no options.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Trailing bytes a reader tolerates after the last field (payload padding).
const MAX_TRAILING: usize = 3;

/// Why a CDR payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrError {
    #[error("payload of {len} bytes is shorter than the 4-byte encapsulation header")]
    NoHeader { len: usize },
    #[error("unsupported encapsulation {kind:02x?} (only plain CDR, 00 00 or 00 01, is read)")]
    Encapsulation { kind: [u8; 2] },
    #[error("truncated reading {what} at offset {offset}: needs {need} bytes, {left} left")]
    Truncated {
        what: &'static str,
        offset: usize,
        need: usize,
        left: usize,
    },
    #[error("string {what} at offset {offset} does not end with NUL")]
    StringNotTerminated { what: &'static str, offset: usize },
    #[error("string {what} at offset {offset} is not UTF-8")]
    StringNotUtf8 { what: &'static str, offset: usize },
    #[error(
        "sequence {what} at offset {offset} claims {count} elements but only {left} bytes are left"
    )]
    SequenceTooLong {
        what: &'static str,
        offset: usize,
        count: u32,
        left: usize,
    },
    #[error("bool {what} at offset {offset} has byte {value:#04x}, not 0 or 1")]
    InvalidBool {
        what: &'static str,
        offset: usize,
        value: u8,
    },
    #[error("{extra} unexpected bytes after the last field")]
    TrailingBytes { extra: usize },
}

/// A [`CdrError`] with the ROS type that was being decoded.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("decoding {ros_type}: {error}")]
pub struct DecodeError {
    pub ros_type: &'static str,
    #[source]
    pub error: CdrError,
}

/// A ROS 2 message with a CDR representation.
pub trait CdrMessage: Sized {
    /// The ROS type name, e.g. `sensor_msgs/msg/NavSatFix`.
    const ROS_TYPE: &'static str;

    /// Appends the message's fields (no header) to `w`.
    fn write_fields(&self, w: &mut CdrWriter);

    /// Reads the message's fields (no header) from `r`.
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// The full payload: encapsulation header and fields.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write_fields(&mut w);
        w.finish()
    }

    /// Decodes a full payload, header included, rejecting trailing garbage.
    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        let wrap = |error| DecodeError {
            ros_type: Self::ROS_TYPE,
            error,
        };
        let mut r = CdrReader::new(bytes).map_err(wrap)?;
        let msg = Self::read_fields(&mut r).map_err(wrap)?;
        r.finish().map_err(wrap)?;
        Ok(msg)
    }
}

/// Builds a little-endian CDR payload, header first.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        let mut buf = Vec::with_capacity(64);
        buf.extend_from_slice(&HEADER_LE);
        Self { buf }
    }

    /// Pads with zeros so the next byte's offset (after the header) is a multiple of `n`.
    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - HEADER_LEN;
        let pad = (n - offset % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn write_u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn write_i8(&mut self, v: i8) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    pub fn write_u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_i16(&mut self, v: i16) {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_i64(&mut self, v: i64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence or string length. CDR lengths are `u32`; a longer Rust
    /// collection cannot be represented, and none of ours comes near it.
    fn write_len(&mut self, len: usize) {
        self.write_u32(u32::try_from(len).unwrap_or(u32::MAX));
    }

    /// A string: `u32` length counting the NUL, the bytes, the NUL.
    pub fn write_string(&mut self, s: &str) {
        self.write_len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    pub fn write_f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.write_f64(v);
        }
    }

    pub fn write_f64_seq(&mut self, values: &[f64]) {
        self.write_len(values.len());
        self.write_f64_array(values);
    }

    pub fn write_f32_seq(&mut self, values: &[f32]) {
        self.write_len(values.len());
        for &v in values {
            self.write_f32(v);
        }
    }

    pub fn write_string_seq(&mut self, values: &[String]) {
        self.write_len(values.len());
        for v in values {
            self.write_string(v);
        }
    }

    /// A sequence of nested messages.
    pub fn write_msg_seq<T: CdrMessage>(&mut self, values: &[T]) {
        self.write_len(values.len());
        for v in values {
            v.write_fields(self);
        }
    }

    /// The payload, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads fields from a CDR payload; offsets in errors count from after the header.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    little_endian: bool,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header and positions the reader after it.
    pub fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        let (header, body) = bytes
            .split_at_checked(HEADER_LEN)
            .ok_or(CdrError::NoHeader { len: bytes.len() })?;
        let little_endian = match [header[0], header[1]] {
            [0x00, 0x01] => true,
            [0x00, 0x00] => false,
            kind => return Err(CdrError::Encapsulation { kind }),
        };
        Ok(Self {
            body,
            pos: 0,
            little_endian,
        })
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.body.len() - self.pos
    }

    /// Fails unless at most 3 bytes (payload padding) are left.
    pub fn finish(self) -> Result<(), CdrError> {
        match self.remaining() {
            extra if extra > MAX_TRAILING => Err(CdrError::TrailingBytes { extra }),
            _ => Ok(()),
        }
    }

    fn align(&mut self, n: usize, what: &'static str) -> Result<(), CdrError> {
        let pad = (n - self.pos % n) % n;
        self.take(pad, what).map(|_| ())
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let left = self.remaining();
        if n > left {
            return Err(CdrError::Truncated {
                what,
                offset: self.pos,
                need: n,
                left,
            });
        }
        let out = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn take_array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N, what)?;
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N, what)?);
        if !self.little_endian {
            out.reverse();
        }
        Ok(out)
    }

    pub fn read_u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take_array::<1>(what)?[0])
    }
    pub fn read_i8(&mut self, what: &'static str) -> Result<i8, CdrError> {
        Ok(i8::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_bool(&mut self, what: &'static str) -> Result<bool, CdrError> {
        let offset = self.pos;
        match self.read_u8(what)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::InvalidBool {
                what,
                offset,
                value,
            }),
        }
    }
    pub fn read_u16(&mut self, what: &'static str) -> Result<u16, CdrError> {
        Ok(u16::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_i16(&mut self, what: &'static str) -> Result<i16, CdrError> {
        Ok(i16::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_i32(&mut self, what: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_u64(&mut self, what: &'static str) -> Result<u64, CdrError> {
        Ok(u64::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_i64(&mut self, what: &'static str) -> Result<i64, CdrError> {
        Ok(i64::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_f32(&mut self, what: &'static str) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.take_array(what)?))
    }
    pub fn read_f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.take_array(what)?))
    }

    pub fn read_string(&mut self, what: &'static str) -> Result<String, CdrError> {
        let len = self.read_u32(what)?;
        let offset = self.pos;
        if len == 0 {
            return Ok(String::new());
        }
        let len = usize::try_from(len).unwrap_or(usize::MAX);
        let raw = self.take(len, what)?;
        let (nul, text) = raw
            .split_last()
            .ok_or(CdrError::StringNotTerminated { what, offset })?;
        if *nul != 0 {
            return Err(CdrError::StringNotTerminated { what, offset });
        }
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::StringNotUtf8 { what, offset })
    }

    /// A sequence count, checked against the bytes left assuming each element
    /// takes at least `min_elem_bytes`, so a hostile count cannot make us allocate.
    fn read_count(&mut self, min_elem_bytes: usize, what: &'static str) -> Result<usize, CdrError> {
        let count = self.read_u32(what)?;
        let offset = self.pos;
        let left = self.remaining();
        let n = usize::try_from(count).unwrap_or(usize::MAX);
        if n.saturating_mul(min_elem_bytes) > left {
            return Err(CdrError::SequenceTooLong {
                what,
                offset,
                count,
                left,
            });
        }
        Ok(n)
    }

    pub fn read_f64_array<const N: usize>(
        &mut self,
        what: &'static str,
    ) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.read_f64(what)?;
        }
        Ok(out)
    }

    pub fn read_f64_seq(&mut self, what: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.read_count(8, what)?;
        (0..n).map(|_| self.read_f64(what)).collect()
    }

    pub fn read_f32_seq(&mut self, what: &'static str) -> Result<Vec<f32>, CdrError> {
        let n = self.read_count(4, what)?;
        (0..n).map(|_| self.read_f32(what)).collect()
    }

    pub fn read_string_seq(&mut self, what: &'static str) -> Result<Vec<String>, CdrError> {
        let n = self.read_count(4, what)?;
        (0..n).map(|_| self.read_string(what)).collect()
    }

    /// A sequence of nested messages, each at least `min_elem_bytes` long.
    pub fn read_msg_seq<T: CdrMessage>(
        &mut self,
        min_elem_bytes: usize,
        what: &'static str,
    ) -> Result<Vec<T>, CdrError> {
        let n = self.read_count(min_elem_bytes.max(1), what)?;
        (0..n).map(|_| T::read_fields(self)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[test]
    fn writer_aligns_relative_to_the_end_of_the_header() {
        fn check(build: fn(&mut CdrWriter), expected: &str) {
            let mut w = CdrWriter::new();
            build(&mut w);
            assert_eq!(hex(&w.finish()), expected);
        }
        check(|w| w.write_u8(7), "0001000007");
        check(
            |w| {
                w.write_u8(1);
                w.write_u16(2);
            },
            "0001000001000200",
        );
        check(
            |w| {
                w.write_u8(1);
                w.write_f64(1.0);
            },
            "000100000100000000000000000000000000f03f",
        );
        check(|w| w.write_string("ab"), "0001000003000000616200");
        check(|w| w.write_string(""), "000100000100000000");
        check(
            |w| {
                w.write_string("a");
                w.write_f64_seq(&[2.0]);
            },
            "00010000020000006100000001000000000000000000000000000040",
        );
    }

    #[test]
    fn reader_reports_what_went_wrong() {
        fn check(
            bytes: &[u8],
            read: fn(&mut CdrReader<'_>) -> Result<(), CdrError>,
            expected: CdrError,
        ) {
            let result = CdrReader::new(bytes).and_then(|mut r| read(&mut r));
            assert_eq!(result, Err(expected), "{}", hex(bytes));
        }
        let none = |_: &mut CdrReader<'_>| Ok(());
        check(&[0, 1], none, CdrError::NoHeader { len: 2 });
        check(
            &[0, 7, 0, 0],
            none,
            CdrError::Encapsulation { kind: [0, 7] },
        );
        check(
            &[0, 1, 0, 0, 1, 2],
            |r| r.read_u32("x").map(|_| ()),
            CdrError::Truncated {
                what: "x",
                offset: 0,
                need: 4,
                left: 2,
            },
        );
        check(
            &[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'],
            |r| r.read_string("s").map(|_| ()),
            CdrError::StringNotTerminated {
                what: "s",
                offset: 4,
            },
        );
        check(
            &[0, 1, 0, 0, 2, 0, 0, 0, 0xff, 0],
            |r| r.read_string("s").map(|_| ()),
            CdrError::StringNotUtf8 {
                what: "s",
                offset: 4,
            },
        );
        check(
            &[0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0],
            |r| r.read_f64_seq("d").map(|_| ()),
            CdrError::SequenceTooLong {
                what: "d",
                offset: 4,
                count: u32::MAX,
                left: 4,
            },
        );
        check(
            &[0, 1, 0, 0, 2],
            |r| r.read_bool("b").map(|_| ()),
            CdrError::InvalidBool {
                what: "b",
                offset: 0,
                value: 2,
            },
        );
        check(
            &[0, 1, 0, 0, 1, 2, 3, 4],
            |r| r.clone().finish(),
            CdrError::TrailingBytes { extra: 4 },
        );
    }

    #[test]
    fn reader_reads_big_endian_and_empty_strings() {
        let mut r = CdrReader::new(&[0, 0, 0, 0, 0, 0, 1, 2, 0, 0, 0, 0]).expect("header");
        assert_eq!(r.read_u32("x").expect("u32"), 0x0102);
        assert_eq!(r.read_string("s").expect("string"), "");
        r.finish().expect("no trailing bytes");
    }
}
