//! A film's partial sums as bytes, so an Accum worker in another process can hand its
//! part of the image over (through a ray-queue shard) to whoever assembles the image.
//! Checksummed: a damaged film is refused, never merged.

use crate::film::PixelBuffer;
use glam::UVec2;
use xxhash_rust::xxh3::xxh3_64;

const MAGIC: &[u8; 8] = b"RFFILM01";

/// Encode sums and per-pixel sample counts: magic, width, height, sums (4 × f64 LE per
/// pixel), counts (u32 LE), then the xxh3-64 of everything before it.
pub fn encode_film(film: &PixelBuffer, counts: &[u32]) -> Vec<u8> {
    let n = film.sums.len();
    let mut out = Vec::with_capacity(24 + n * 36);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&film.size.x.to_le_bytes());
    out.extend_from_slice(&film.size.y.to_le_bytes());
    for s in &film.sums {
        for v in s {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    for i in 0..n {
        out.extend_from_slice(&counts.get(i).copied().unwrap_or(0).to_le_bytes());
    }
    let h = xxh3_64(&out);
    out.extend_from_slice(&h.to_le_bytes());
    out
}

/// Decode [`encode_film`]'s bytes; the error says what is wrong.
pub fn decode_film(bytes: &[u8]) -> Result<(PixelBuffer, Vec<u32>), String> {
    if bytes.len() < 24 || &bytes[..8] != MAGIC {
        return Err("not a rayfarm film".into());
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    let want = u64::from_le_bytes(tail.try_into().map_err(|_| "truncated")?);
    if xxh3_64(body) != want {
        return Err("film checksum mismatch (damaged in transit or storage)".into());
    }
    let u32_at = |o: usize| u32::from_le_bytes([body[o], body[o + 1], body[o + 2], body[o + 3]]);
    let size = UVec2::new(u32_at(8), u32_at(12));
    let n = size.x as usize * size.y as usize;
    if body.len() != 16 + n * 36 {
        return Err(format!(
            "film of {}x{} pixels should be {} bytes, is {}",
            size.x,
            size.y,
            16 + n * 36 + 8,
            bytes.len()
        ));
    }
    let mut film = PixelBuffer::new(size);
    let mut o = 16;
    for s in &mut film.sums {
        for v in s.iter_mut() {
            *v = f64::from_le_bytes(body[o..o + 8].try_into().map_err(|_| "truncated")?);
            o += 8;
        }
    }
    let counts = (0..n).map(|i| u32_at(o + 4 * i)).collect();
    Ok((film, counts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn films_round_trip_and_damage_is_refused() {
        let mut f = PixelBuffer::new(UVec2::new(3, 2));
        f.add(UVec2::new(1, 1), glam::Vec3::new(0.5, 2.0, 3.0), 0.75);
        let counts = vec![1, 2, 3, 4, 5, 6];
        let b = encode_film(&f, &counts);
        let (g, c) = decode_film(&b).unwrap();
        assert_eq!(g.sums, f.sums);
        assert_eq!(g.size, f.size);
        assert_eq!(c, counts);
        let mut bad = b.clone();
        bad[30] ^= 1;
        assert!(decode_film(&bad).unwrap_err().contains("checksum"));
        assert!(decode_film(&b[..b.len() - 9]).is_err());
        assert!(decode_film(b"hello").is_err());
    }
}
