//! The byte-level codec of records: LEB128 varints and little-endian floats, with
//! bounds-checked reads that fail with the offset they stopped at.

use glam::Vec3;

/// Why bytes do not decode as records.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{0}")]
pub struct CodecError(pub String);

/// Little-endian writer of the wire form. (Splitting floats into byte planes was tried:
/// with LZ4 it saved under 1 % and with zstd it cost 2 %, so records stay interleaved.)
#[derive(Default)]
pub struct Writer {
    /// The bytes written.
    pub buf: Vec<u8>,
}

impl Writer {
    pub(super) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub(super) fn var(&mut self, mut v: u64) {
        loop {
            let b = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                self.buf.push(b);
                return;
            }
            self.buf.push(b | 0x80);
        }
    }
    pub(super) fn f32(&mut self, v: f32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn v3(&mut self, v: Vec3) {
        self.f32(v.x);
        self.f32(v.y);
        self.f32(v.z);
    }

    /// Bytes written so far.
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    /// Whether nothing was written.
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    /// The finished stream; the writer is emptied.
    pub fn finish(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.buf)
    }
}

/// Reader of the wire form; every read is bounds-checked.
pub struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// Read a finished stream (see [`Writer::finish`]).
    pub fn open(bytes: &'a [u8]) -> Result<Reader<'a>, CodecError> {
        Ok(Reader { b: bytes, pos: 0 })
    }
    /// Whether everything was read.
    pub fn at_end(&self) -> bool {
        self.pos >= self.b.len()
    }
    pub(super) fn short(&self) -> CodecError {
        CodecError(format!("record truncated at byte {}", self.pos))
    }
    pub(super) fn u8(&mut self) -> Result<u8, CodecError> {
        let v = *self.b.get(self.pos).ok_or_else(|| self.short())?;
        self.pos += 1;
        Ok(v)
    }
    pub(super) fn var(&mut self) -> Result<u64, CodecError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.u8()?;
            v |= ((b & 0x7f) as u64) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(CodecError(format!("varint too long at byte {}", self.pos)))
    }
    pub(super) fn var32(&mut self) -> Result<u32, CodecError> {
        u32::try_from(self.var()?)
            .map_err(|_| CodecError(format!("value out of range at byte {}", self.pos)))
    }
    pub(super) fn u16(&mut self) -> Result<u16, CodecError> {
        let s = self
            .b
            .get(self.pos..self.pos + 2)
            .ok_or_else(|| self.short())?;
        self.pos += 2;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    pub(super) fn f32(&mut self) -> Result<f32, CodecError> {
        let s = self
            .b
            .get(self.pos..self.pos + 4)
            .ok_or_else(|| self.short())?;
        self.pos += 4;
        Ok(f32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    pub(super) fn f64(&mut self) -> Result<f64, CodecError> {
        let s = self
            .b
            .get(self.pos..self.pos + 8)
            .ok_or_else(|| self.short())?;
        self.pos += 8;
        Ok(f64::from_le_bytes(s.try_into().unwrap_or([0; 8])))
    }
    pub(super) fn v3(&mut self) -> Result<Vec3, CodecError> {
        Ok(Vec3::new(self.f32()?, self.f32()?, self.f32()?))
    }
}
