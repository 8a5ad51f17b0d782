//! A film's partial sums as bytes, in row bands, so an Accum worker in another process can
//! hand its part of the image over (through the ray-queue shards) to whoever assembles
//! the image, and the assembler never holds a whole film: an 8K film is ~1.2 GB of sums
//! and counts, more than one Redis value may be (512 MB) and more than an operator should
//! hold per Accum worker. Each band is checksummed: a damaged band is refused, never
//! merged.

use crate::film::PixelBuffer;
use std::ops::Range;
use xxhash_rust::xxh3::xxh3_64;

/// A band: magic, film width, film height, first row, rows, sums (4 × f64 LE per pixel),
/// counts (u32 LE), then the xxh3-64 of everything before it.
const MAGIC: &[u8; 8] = b"RFFILM02";
/// The whole film in one piece, as workers before row bands wrote it (magic, width,
/// height, sums, counts, hash): read as one band of every row.
const MAGIC_WHOLE: &[u8; 8] = b"RFFILM01";
/// Bytes per pixel of a band: four f64 sums and a u32 count.
pub const PIXEL_BYTES: usize = 36;
/// The most a band holds, so that one Redis value and the assembler's working set stay
/// small whatever the film's size.
pub const BAND_BYTES: usize = 64 << 20;

/// Why film bytes were refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FilmError {
    /// Not a film band at all.
    #[error("not a rayfarm film band")]
    NotAFilm,
    /// The checksum does not match the contents.
    #[error("film band checksum mismatch (damaged in transit or storage)")]
    Checksum,
    /// The header and the length disagree.
    #[error("a band of {rows} rows of {width} pixels should be {want} bytes, is {got}")]
    Length {
        /// Pixels per row.
        width: u32,
        /// Rows.
        rows: u32,
        /// Bytes it should be.
        want: usize,
        /// Bytes it is.
        got: usize,
    },
    /// The rows lie outside the film.
    #[error("rows {y0}..{end} are outside a film of {height} rows", end = *y0 as u64 + *rows as u64)]
    Rows {
        /// First row.
        y0: u32,
        /// Rows.
        rows: u32,
        /// The film's height.
        height: u32,
    },
}

/// Rows per band for a film `width` pixels wide: as many as fit in [`BAND_BYTES`] (at
/// least one).
pub fn band_rows(width: u32) -> u32 {
    (BAND_BYTES / (width.max(1) as usize * PIXEL_BYTES)).clamp(1, u32::MAX as usize) as u32
}

/// The bands of a film of `height` rows, `rows` at a time: their row ranges, in order.
pub fn bands(height: u32, rows: u32) -> impl Iterator<Item = Range<u32>> {
    let rows = rows.max(1);
    (0..height.div_ceil(rows)).map(move |i| i * rows..((i + 1) * rows).min(height))
}

/// Encode rows `rows` of a film's sums and per-pixel sample counts as one band.
pub fn encode_band(film: &PixelBuffer, counts: &[u32], rows: Range<u32>) -> Vec<u8> {
    let w = film.size.x as usize;
    let (a, b) = (rows.start as usize * w, rows.end as usize * w);
    let mut out = Vec::with_capacity(32 + (b - a) * PIXEL_BYTES);
    out.extend_from_slice(MAGIC);
    for v in [film.size.x, film.size.y, rows.start, rows.end - rows.start] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for s in &film.sums[a..b] {
        for v in s {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    for i in a..b {
        out.extend_from_slice(&counts.get(i).copied().unwrap_or(0).to_le_bytes());
    }
    let h = xxh3_64(&out);
    out.extend_from_slice(&h.to_le_bytes());
    out
}

/// A checked band, read in place.
#[derive(Debug)]
pub struct Band<'a> {
    /// The film's width and height.
    pub width: u32,
    /// The film's height.
    pub height: u32,
    /// The band's first row and row count.
    pub y0: u32,
    /// Rows it holds.
    pub rows: u32,
    sums: &'a [u8],
    counts: &'a [u8],
}

impl<'a> Band<'a> {
    /// Check `bytes` (magic, checksum, length, rows inside the film) and read its header.
    pub fn read(bytes: &'a [u8]) -> Result<Band<'a>, FilmError> {
        if bytes.len() < 24 {
            return Err(FilmError::NotAFilm);
        }
        let whole = match &bytes[..8] {
            m if m == MAGIC => false,
            m if m == MAGIC_WHOLE => true,
            _ => return Err(FilmError::NotAFilm),
        };
        let (body, tail) = bytes.split_at(bytes.len() - 8);
        let want = u64::from_le_bytes(tail.try_into().map_err(|_| FilmError::NotAFilm)?);
        if xxh3_64(body) != want {
            return Err(FilmError::Checksum);
        }
        let u32_at = |o: usize| {
            body.get(o..o + 4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .ok_or(FilmError::NotAFilm)
        };
        let (width, height) = (u32_at(8)?, u32_at(12)?);
        let (y0, rows, header) = if whole {
            (0, height, 16)
        } else {
            (u32_at(16)?, u32_at(20)?, 24)
        };
        if y0 as u64 + rows as u64 > height as u64 {
            return Err(FilmError::Rows { y0, rows, height });
        }
        let n = width as usize * rows as usize;
        if body.len() != header + n * PIXEL_BYTES {
            return Err(FilmError::Length {
                width,
                rows,
                want: header + n * PIXEL_BYTES + 8,
                got: bytes.len(),
            });
        }
        let (sums, counts) = body[header..].split_at(n * 32);
        Ok(Band {
            width,
            height,
            y0,
            rows,
            sums,
            counts,
        })
    }

    /// The sums of the band's `i`-th pixel (row-major from its first row).
    #[inline]
    pub fn sums(&self, i: usize) -> [f64; 4] {
        let b = &self.sums[i * 32..i * 32 + 32];
        std::array::from_fn(|k| {
            f64::from_le_bytes(b[k * 8..k * 8 + 8].try_into().expect("8 bytes"))
        })
    }

    /// The sample count of the band's `i`-th pixel.
    #[inline]
    pub fn count(&self, i: usize) -> u32 {
        u32::from_le_bytes(self.counts[i * 4..i * 4 + 4].try_into().expect("4 bytes"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::UVec2;

    #[test]
    fn bands_round_trip_and_damage_is_refused() {
        let mut f = PixelBuffer::new(UVec2::new(3, 4));
        f.add(UVec2::new(1, 2), glam::Vec3::new(0.5, 2.0, 3.0), 0.75);
        let counts: Vec<u32> = (1..=12).collect();
        let b = encode_band(&f, &counts, 2..4);
        let band = Band::read(&b).unwrap();
        assert_eq!((band.width, band.height, band.y0, band.rows), (3, 4, 2, 2));
        assert_eq!(band.sums(1), f.sums[7]);
        assert_eq!(band.count(5), 12);
        let mut bad = b.clone();
        bad[40] ^= 1;
        assert_eq!(Band::read(&bad).unwrap_err(), FilmError::Checksum);
        assert!(Band::read(&b[..b.len() - 9]).is_err());
        assert_eq!(Band::read(b"hello").unwrap_err(), FilmError::NotAFilm);
    }

    #[test]
    fn bands_cover_every_row_once_within_the_size_bound() {
        let got: Vec<_> = bands(10, 4).collect();
        assert_eq!(got, vec![0..4, 4..8, 8..10]);
        assert_eq!(bands(0, 4).count(), 0);
        // An 8K film: 242 rows of 7680 pixels per band, 18 bands, each under 64 MiB.
        let rows = band_rows(7680);
        assert!(rows as usize * 7680 * PIXEL_BYTES <= BAND_BYTES);
        assert_eq!(bands(4320, rows).count(), 4320usize.div_ceil(rows as usize));
        assert_eq!(band_rows(u32::MAX), 1);
    }

    #[test]
    fn a_whole_film_in_the_old_format_reads_as_one_band() {
        let mut out = Vec::new();
        out.extend_from_slice(MAGIC_WHOLE);
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&1u32.to_le_bytes());
        for v in [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&9u32.to_le_bytes());
        out.extend_from_slice(&10u32.to_le_bytes());
        let h = xxh3_64(&out);
        out.extend_from_slice(&h.to_le_bytes());
        let band = Band::read(&out).unwrap();
        assert_eq!((band.y0, band.rows), (0, 1));
        assert_eq!(band.sums(1), [5.0, 6.0, 7.0, 8.0]);
        assert_eq!(band.count(1), 10);
    }
}
