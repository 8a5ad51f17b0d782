//! Portable float map reader (`PF` = RGB, `Pf` = gray), as pbrt-v4 reads it: the sign of
//! the scale gives the byte order (negative = little endian), values are multiplied by
//! `|scale|` when it is not 1, and rows are stored bottom row first (flipped here).

use std::path::Path;

use super::{Image, ImageError, MAX_SAMPLES};

fn malformed(path: &Path, detail: String) -> ImageError {
    ImageError::Malformed {
        path: path.to_path_buf(),
        format: "PFM",
        detail,
    }
}

/// Reads the next whitespace-delimited header token; `pos` ends just after the single
/// whitespace byte that terminates it.
fn token<'a>(
    data: &'a [u8],
    pos: &mut usize,
    what: &str,
    path: &Path,
) -> Result<&'a str, ImageError> {
    while *pos < data.len() && data[*pos].is_ascii_whitespace() {
        *pos += 1;
    }
    let start = *pos;
    while *pos < data.len() && !data[*pos].is_ascii_whitespace() && *pos - start < 64 {
        *pos += 1;
    }
    if *pos >= data.len() {
        return Err(ImageError::Truncated {
            path: path.to_path_buf(),
            format: "PFM",
            detail: format!("header ends before the {what}"),
        });
    }
    if !data[*pos].is_ascii_whitespace() {
        return Err(malformed(path, format!("{what} is too long")));
    }
    let tok = std::str::from_utf8(&data[start..*pos])
        .map_err(|_| malformed(path, format!("{what} is not text")))?;
    *pos += 1; // the single whitespace separator
    Ok(tok)
}

pub(super) fn decode_pfm(data: &[u8], path: &Path) -> Result<Image, ImageError> {
    let mut pos = 0;
    let nc: usize = match token(data, &mut pos, "type", path)? {
        "PF" => 3,
        "Pf" => 1,
        t => return Err(malformed(path, format!("unknown PFM type {t:?}"))),
    };
    let parse_dim = |t: &str, what: &str| -> Result<usize, ImageError> {
        match t.parse::<usize>() {
            Ok(v) if v > 0 && v <= u32::MAX as usize => Ok(v),
            _ => Err(malformed(path, format!("invalid {what} {t:?}"))),
        }
    };
    let w = parse_dim(token(data, &mut pos, "width", path)?, "width")?;
    let h = parse_dim(token(data, &mut pos, "height", path)?, "height")?;
    let st = token(data, &mut pos, "scale", path)?;
    let scale: f32 = match st.parse::<f32>() {
        Ok(s) if s.is_finite() && s != 0.0 => s,
        _ => return Err(malformed(path, format!("invalid scale {st:?}"))),
    };
    let n = w as u64 * h as u64 * nc as u64;
    if n > MAX_SAMPLES {
        return Err(ImageError::TooLarge {
            path: path.to_path_buf(),
            detail: format!("{w}x{h} with {nc} channels exceeds {MAX_SAMPLES} samples"),
        });
    }
    let n = n as usize;
    let body = &data[pos..];
    if body.len() < n * 4 {
        return Err(ImageError::Truncated {
            path: path.to_path_buf(),
            format: "PFM",
            detail: format!(
                "{w}x{h}x{nc} needs {} data bytes, file has {}",
                n * 4,
                body.len()
            ),
        });
    }
    let little = scale < 0.0;
    let mul = scale.abs();
    let row = w * nc;
    let mut pixels = vec![0.0f32; n];
    for (i, b) in body[..n * 4].chunks_exact(4).enumerate() {
        let bytes = [b[0], b[1], b[2], b[3]];
        let mut v = if little {
            f32::from_le_bytes(bytes)
        } else {
            f32::from_be_bytes(bytes)
        };
        if mul != 1.0 {
            v *= mul;
        }
        // File row r (0 = bottom) becomes image row h - 1 - r.
        let (r, k) = (i / row, i % row);
        pixels[(h - 1 - r) * row + k] = v;
    }
    Ok(Image {
        width: w as u32,
        height: h as u32,
        channels: nc as u32,
        pixels,
    })
}

#[cfg(test)]
pub(super) mod tests_support {
    /// Encodes a PFM with rows bottom first; `data` is top row first.
    pub fn pfm_bytes(w: usize, h: usize, nc: usize, little: bool, data: &[f32]) -> Vec<u8> {
        let kind = if nc == 3 { "PF" } else { "Pf" };
        let scale = if little { "-1.0" } else { "1.0" };
        let mut out = format!("{kind}\n{w} {h}\n{scale}\n").into_bytes();
        for r in (0..h).rev() {
            for v in &data[r * w * nc..(r + 1) * w * nc] {
                out.extend_from_slice(&if little {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::{ColorEncoding, read_image};
    use super::tests_support::pfm_bytes;
    use super::*;

    #[test]
    fn pfm_both_endians_and_flip() {
        let dir = super::super::tests::test_dir("pfm");
        let data: Vec<f32> = (0..4 * 3 * 3).map(|i| i as f32 * 0.5 - 3.0).collect();
        for little in [true, false] {
            let p = dir.join(format!("rgb-{little}.pfm"));
            std::fs::write(&p, pfm_bytes(4, 3, 3, little, &data)).unwrap();
            let img = read_image(&p, ColorEncoding::Srgb).unwrap();
            assert_eq!((img.width, img.height, img.channels), (4, 3, 3));
            assert_eq!(img.pixels, data, "little = {little}");
        }
        let gray = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let img = decode_pfm(&pfm_bytes(2, 3, 1, true, &gray), Path::new("g.pfm")).unwrap();
        assert_eq!((img.channels, img.pixels.as_slice()), (1, &gray[..]));
        // Scale magnitude multiplies (pbrt behaviour); 2.0 = big endian.
        let mut b = b"Pf 1 1 2.0\n".to_vec();
        b.extend_from_slice(&1.5f32.to_be_bytes());
        let img = decode_pfm(&b, Path::new("s.pfm")).unwrap();
        assert_eq!(img.pixels, vec![3.0]);
        // Errors.
        let e = decode_pfm(b"PF\n2 2\n-1.0\n\0\0\0\0", Path::new("t.pfm")).unwrap_err();
        assert!(matches!(e, ImageError::Truncated { .. }) && e.to_string().contains("t.pfm"));
        let e = decode_pfm(b"PF\n0 2\n-1.0\n", Path::new("z.pfm")).unwrap_err();
        assert!(matches!(e, ImageError::Malformed { .. }), "{e}");
        let e = decode_pfm(b"PF\n99999 99999\n-1.0\n", Path::new("big.pfm")).unwrap_err();
        assert!(matches!(e, ImageError::TooLarge { .. }), "{e}");
        assert!(decode_pfm(b"PF\n2 2\nnan\n", Path::new("n.pfm")).is_err());
        assert!(decode_pfm(b"PF\n2", Path::new("h.pfm")).is_err());
    }
}
