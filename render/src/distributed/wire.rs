//! The byte-level codec of records: a payload of *columns*, one per kind of field, so
//! that the compressor sees like next to like (every ray origin of a bag together, every
//! direction code together, every pixel delta together) instead of records interleaved.
//!
//! Layout: a varint count of columns, a varint length per column, then the columns. A
//! column of fixed-width values (f32, f64, u16) is stored *byte-shuffled* (every value's
//! first byte, then every second byte, …): the exponent and high mantissa bytes of
//! nearby floats then form runs that LZ4 and zstd find. Integers are LEB128 varints,
//! pixels are delta-coded against the previous record's pixel in the same payload.
//!
//! Measured on the bags of a bmw-m6 render (480x270, 16 spp, 21 treelets, LZ4):
//! interleaved records took 43.2 B per ray, columns 38.5 B, columns with octahedral
//! direction codes ([`crate::direction`]), pixel deltas and byte shuffling 28 B.

use glam::Vec3;

/// Why bytes do not decode as records.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{0}")]
pub struct CodecError(pub String);

/// The columns of a payload. Each holds one kind of field of every record, in record
/// order; fixed-width columns are byte-shuffled by their width.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Col {
    /// Record type tags.
    Tag,
    /// Flag bytes (ray flags, path flags, hit kinds).
    Flags,
    /// Pixel index deltas (zigzag varints).
    Pixel,
    /// Sample index and sampler dimension.
    Sample,
    /// Bounce and skip counts.
    Depth,
    /// Instance, treelet, material and light ids; tile and task bounds.
    Ids,
    /// Primitive indices.
    Prim,
    /// Traversal entries: count, node and instance deltas.
    Entry,
    /// Traversal entries' 16-bit distances.
    EntryT,
    /// Ray origins and other positions (f32).
    Pos,
    /// Octahedral direction codes (u16 pairs).
    Dir,
    /// Directions that have no exact octahedral code (f32).
    DirRaw,
    /// Path throughputs (f32).
    Beta,
    /// Distances: `tmax`, hit distance (f32).
    Dist,
    /// Densities, relative indices of refraction, surface parameters (f32).
    Scalar,
    /// Radiance: shadow-ray contributions, film samples (f32).
    Rgb,
    /// Surface geometry of hits sent to Shade (f32).
    Geom,
    /// Film weights (f64).
    Wide,
}

/// Number of columns.
const COLS: usize = 18;

impl Col {
    /// Bytes per value that shuffling groups by (1: not shuffled).
    fn width(self) -> usize {
        match self {
            Col::Dir | Col::EntryT => 2,
            Col::Pos | Col::DirRaw | Col::Dist | Col::Scalar | Col::Rgb | Col::Geom => 4,
            Col::Wide => 8,
            // Varints, flags, and throughputs: these are often exact ratios whose
            // bytes repeat as they are; shuffled they compressed worse.
            _ => 1,
        }
    }
}

/// Every column, in payload order.
const ALL: [Col; COLS] = [
    Col::Tag,
    Col::Flags,
    Col::Pixel,
    Col::Sample,
    Col::Depth,
    Col::Ids,
    Col::Prim,
    Col::Entry,
    Col::EntryT,
    Col::Pos,
    Col::Dir,
    Col::DirRaw,
    Col::Beta,
    Col::Dist,
    Col::Scalar,
    Col::Rgb,
    Col::Geom,
    Col::Wide,
];

/// Group the bytes of `w`-byte values: every value's byte 0, then byte 1, …; a tail
/// shorter than a value stays as it is.
fn shuffle(b: &[u8], w: usize) -> Vec<u8> {
    if w == 1 {
        return b.to_vec();
    }
    let n = b.len() / w;
    let mut o = Vec::with_capacity(b.len());
    for k in 0..w {
        o.extend((0..n).map(|i| b[i * w + k]));
    }
    o.extend_from_slice(&b[n * w..]);
    o
}

/// The inverse of [`shuffle`].
fn unshuffle(b: &[u8], w: usize) -> Vec<u8> {
    if w == 1 {
        return b.to_vec();
    }
    let n = b.len() / w;
    let mut o = vec![0u8; b.len()];
    for k in 0..w {
        for i in 0..n {
            o[i * w + k] = b[k * n + i];
        }
    }
    o[n * w..].copy_from_slice(&b[n * w..]);
    o
}

fn put_var(buf: &mut Vec<u8>, mut v: u64) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            buf.push(b);
            return;
        }
        buf.push(b | 0x80);
    }
}

/// Writer of the columnar wire form.
#[derive(Default)]
pub struct Writer {
    cols: [Vec<u8>; COLS],
    last_pixel: u64,
}

impl Writer {
    fn col(&mut self, c: Col) -> &mut Vec<u8> {
        &mut self.cols[c as usize]
    }
    pub(super) fn u8(&mut self, c: Col, v: u8) {
        self.col(c).push(v);
    }
    pub(super) fn u16(&mut self, c: Col, v: u16) {
        self.col(c).extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn var(&mut self, c: Col, v: u64) {
        put_var(self.col(c), v);
    }
    /// A pixel index, as the zigzag delta from the previous one.
    pub(super) fn pixel(&mut self, p: u64) {
        let d = p.wrapping_sub(self.last_pixel) as i64;
        self.last_pixel = p;
        self.var(Col::Pixel, ((d << 1) ^ (d >> 63)) as u64);
    }
    pub(super) fn f32(&mut self, c: Col, v: f32) {
        self.col(c).extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn f64(&mut self, c: Col, v: f64) {
        self.col(c).extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn v3(&mut self, c: Col, v: Vec3) {
        let b = self.col(c);
        for x in [v.x, v.y, v.z] {
            b.extend_from_slice(&x.to_le_bytes());
        }
    }

    /// Bytes written so far (the payload's size, less its few header bytes).
    pub fn len(&self) -> usize {
        self.cols.iter().map(Vec::len).sum()
    }

    /// Whether nothing was written.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The finished payload; the writer is emptied.
    pub fn finish(&mut self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.len() + 3 * COLS);
        put_var(&mut out, COLS as u64);
        for c in &self.cols {
            put_var(&mut out, c.len() as u64);
        }
        for (c, bytes) in ALL.iter().zip(&mut self.cols) {
            out.extend_from_slice(&shuffle(bytes, c.width()));
            bytes.clear();
        }
        self.last_pixel = 0;
        out
    }
}

/// One column being read.
struct ColReader {
    b: Vec<u8>,
    pos: usize,
}

/// Reader of the columnar wire form; every read is bounds-checked and names the column
/// and offset it stopped at.
pub struct Reader {
    cols: Vec<ColReader>,
    last_pixel: u64,
}

/// A varint read from the payload header.
fn header_var(b: &[u8], pos: &mut usize) -> Result<u64, CodecError> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let x = *b
            .get(*pos)
            .ok_or_else(|| CodecError(format!("payload header truncated at byte {pos}")))?;
        *pos += 1;
        v |= ((x & 0x7f) as u64) << shift;
        if x & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err(CodecError(format!(
        "payload header varint too long at byte {pos}"
    )))
}

impl Reader {
    /// Read a finished payload (see [`Writer::finish`]): its header must describe
    /// exactly its bytes.
    pub fn open(bytes: &[u8]) -> Result<Reader, CodecError> {
        let mut pos = 0;
        let n = header_var(bytes, &mut pos)?;
        if n != COLS as u64 {
            return Err(CodecError(format!(
                "payload of {n} columns (this build writes {COLS})"
            )));
        }
        let mut lens = [0usize; COLS];
        for l in lens.iter_mut() {
            *l = usize::try_from(header_var(bytes, &mut pos)?)
                .map_err(|_| CodecError("column length out of range".into()))?;
        }
        let body = bytes.len() - pos;
        let total = lens.iter().try_fold(0usize, |a, &l| a.checked_add(l));
        if total != Some(body) {
            return Err(CodecError(format!(
                "columns of {} bytes in a payload of {body}",
                lens.iter().map(|&l| l as u128).sum::<u128>()
            )));
        }
        let mut cols = Vec::with_capacity(COLS);
        for (c, l) in ALL.iter().zip(lens) {
            cols.push(ColReader {
                b: unshuffle(&bytes[pos..pos + l], c.width()),
                pos: 0,
            });
            pos += l;
        }
        Ok(Reader {
            cols,
            last_pixel: 0,
        })
    }
    /// Whether every column was read to its end.
    pub fn at_end(&self) -> bool {
        self.cols.iter().all(|c| c.pos >= c.b.len())
    }
    fn take<const N: usize>(&mut self, c: Col) -> Result<[u8; N], CodecError> {
        let r = &mut self.cols[c as usize];
        let s =
            r.b.get(r.pos..r.pos + N)
                .ok_or_else(|| CodecError(format!("{c:?} column truncated at byte {}", r.pos)))?;
        r.pos += N;
        Ok(s.try_into().unwrap_or([0; N]))
    }
    pub(super) fn u8(&mut self, c: Col) -> Result<u8, CodecError> {
        Ok(self.take::<1>(c)?[0])
    }
    pub(super) fn u16(&mut self, c: Col) -> Result<u16, CodecError> {
        Ok(u16::from_le_bytes(self.take(c)?))
    }
    pub(super) fn var(&mut self, c: Col) -> Result<u64, CodecError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.u8(c)?;
            v |= ((b & 0x7f) as u64) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(CodecError(format!(
            "{c:?} varint too long at byte {}",
            self.cols[c as usize].pos
        )))
    }
    pub(super) fn var32(&mut self, c: Col) -> Result<u32, CodecError> {
        u32::try_from(self.var(c)?).map_err(|_| {
            CodecError(format!(
                "{c:?} value out of range at byte {}",
                self.cols[c as usize].pos
            ))
        })
    }
    /// A pixel index written by [`Writer::pixel`].
    pub(super) fn pixel(&mut self) -> Result<u64, CodecError> {
        let z = self.var(Col::Pixel)?;
        let d = ((z >> 1) as i64) ^ -((z & 1) as i64);
        self.last_pixel = self.last_pixel.wrapping_add(d as u64);
        Ok(self.last_pixel)
    }
    pub(super) fn f32(&mut self, c: Col) -> Result<f32, CodecError> {
        Ok(f32::from_le_bytes(self.take(c)?))
    }
    pub(super) fn f64(&mut self, c: Col) -> Result<f64, CodecError> {
        Ok(f64::from_le_bytes(self.take(c)?))
    }
    pub(super) fn v3(&mut self, c: Col) -> Result<Vec3, CodecError> {
        Ok(Vec3::new(self.f32(c)?, self.f32(c)?, self.f32(c)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shuffle_round_trips_every_width_and_tail() {
        let b: Vec<u8> = (0..23u8).collect();
        for w in [1, 2, 4, 8] {
            assert_eq!(unshuffle(&shuffle(&b, w), w), b, "width {w}");
        }
        assert_eq!(shuffle(&[1, 2, 3, 4], 2), vec![1, 3, 2, 4]);
    }

    #[test]
    fn columns_round_trip_and_pixels_delta_code() {
        let mut w = Writer::default();
        for p in [5u64, 3, 1_000_000, 0] {
            w.pixel(p);
            w.f32(Col::Pos, p as f32);
            w.var(Col::Ids, p * 3);
        }
        w.u16(Col::Dir, 0xbeef);
        let bytes = w.finish();
        assert!(w.is_empty());
        let mut r = Reader::open(&bytes).unwrap();
        for p in [5u64, 3, 1_000_000, 0] {
            assert_eq!(r.pixel().unwrap(), p);
            assert_eq!(r.f32(Col::Pos).unwrap(), p as f32);
            assert_eq!(r.var(Col::Ids).unwrap(), p * 3);
        }
        assert_eq!(r.u16(Col::Dir).unwrap(), 0xbeef);
        assert!(r.at_end());
        let e = r.f32(Col::Pos).unwrap_err();
        assert!(e.0.contains("Pos column truncated"), "{e}");
    }

    #[test]
    fn a_header_that_does_not_describe_the_bytes_is_refused() {
        let mut w = Writer::default();
        w.f32(Col::Dist, 1.5);
        let bytes = w.finish();
        for n in 0..bytes.len() {
            assert!(Reader::open(&bytes[..n]).is_err(), "cut at {n}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(Reader::open(&longer).is_err());
        assert!(Reader::open(&[3, 0, 0, 0]).is_err(), "wrong column count");
    }
}
