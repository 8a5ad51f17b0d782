//! Image reading/writing for textures, environment maps and film output, with pbrt-v4's
//! colour-encoding rules, plus the texel lookups (wrap modes, bilinear, nearest) the
//! renderer needs.
//!
//! Reading (`read_image`): PNG (8/16-bit gray, gray+alpha, RGB, RGBA, palette), JPEG and TGA
//! through the `image` crate; OpenEXR through `exr` (half/float/uint, first layer,
//! `R,G,B[,A]` or one `Y`/single channel); PFM (own parser). The format is detected from
//! the file signature (TGA, which has none, from the `.tga` extension).
//! Integer data is linearised with the requested [`ColorEncoding`]; float data (EXR, PFM)
//! is kept as is. Alpha is kept as channel 4, linear (`v / max`), never decoded.
//! Gray + alpha is expanded to 4 channels `(Y, Y, Y, A)` so that alpha is always channel 4.
//!
//! pbrt-v4 differences worth knowing: pbrt's PNG reader drops alpha (we keep it as
//! channel 4; all RGB lookups ignore it) and stores 16-bit PNG values as half floats after
//! decoding (we keep f32: differences below 2^-11 relative); pbrt decodes JPEG/TGA (its
//! stb_image path) as sRGB whatever encoding is requested — [`pbrt_effective_encoding`]
//! reproduces that. pbrt's infinite/area lights read images with no encoding, which for
//! PNG means sRGB; image textures default to `"sRGB"` for `.png` and `"linear"` otherwise.

mod exr_io;
mod ldr;
mod lookup;
mod pfm;

use std::path::{Path, PathBuf};

pub use lookup::WrapMode;

/// How 8/16-bit integer texel values map to linear values; pbrt-v4's `"string encoding"`
/// texture parameter (`"sRGB"`, `"linear"`, `"gamma 2.2"`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ColorEncoding {
    /// IEC 61966-2-1 sRGB transfer curve.
    Srgb,
    /// Values are already linear (`v / max`).
    Linear,
    /// `linear = (v / max) ^ gamma`.
    Gamma(f32),
}

impl ColorEncoding {
    /// Converts a normalised encoded value (`v / max`, in `[0,1]`) to linear.
    pub fn to_linear(self, v: f32) -> f32 {
        self.to_linear_f64(v as f64) as f32
    }

    fn to_linear_f64(self, v: f64) -> f64 {
        match self {
            ColorEncoding::Srgb => srgb_to_linear_f64(v),
            ColorEncoding::Linear => v,
            ColorEncoding::Gamma(g) => v.max(0.0).powf(g as f64),
        }
    }

    /// Lookup table for all values of an integer type with maximum `max` (255 or 65535).
    fn lut(self, max: u32) -> Vec<f32> {
        (0..=max)
            .map(|i| self.to_linear_f64(i as f64 / max as f64) as f32)
            .collect()
    }
}

fn srgb_to_linear_f64(v: f64) -> f64 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Exact sRGB decoding of one value (also what `ColorEncoding::Srgb` applies).
pub fn srgb_to_linear(v: f32) -> f32 {
    srgb_to_linear_f64(v as f64) as f32
}

/// sRGB encoding of a linear value (used for PNG output).
pub fn linear_to_srgb(v: f32) -> f32 {
    let v = v as f64;
    (if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }) as f32
}

/// Parses pbrt-v4's `"encoding"` string: `"sRGB"`, `"linear"` (case-insensitive) or
/// `"gamma <g>"` with a finite `g > 0`. `None` for anything else.
pub fn parse_encoding(s: &str) -> Option<ColorEncoding> {
    let s = s.trim();
    if s.eq_ignore_ascii_case("srgb") {
        return Some(ColorEncoding::Srgb);
    }
    if s.eq_ignore_ascii_case("linear") {
        return Some(ColorEncoding::Linear);
    }
    let mut it = s.split_whitespace();
    match (it.next(), it.next(), it.next()) {
        (Some("gamma"), Some(g), None) => {
            let g: f32 = g.parse().ok()?;
            (g.is_finite() && g > 0.0).then_some(ColorEncoding::Gamma(g))
        }
        _ => None,
    }
}

/// The encoding pbrt-v4 actually applies when it reads `path` with `requested`: its
/// stb_image path (JPEG, TGA, BMP, ...) always decodes as sRGB; PNG uses `requested`;
/// float formats ignore it. Pass the result to [`read_image`] to match pbrt renders.
pub fn pbrt_effective_encoding(path: &Path, requested: ColorEncoding) -> ColorEncoding {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    match ext.as_deref() {
        Some("png") | Some("exr") | Some("pfm") | Some("hdr") => requested,
        _ => ColorEncoding::Srgb,
    }
}

/// A decoded image: linear `f32` samples, row-major, top row first, `channels`
/// interleaved (1 = Y, 3 = RGB, 4 = RGBA with unpremultiplied linear alpha).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Texels per row.
    pub width: u32,
    /// Number of rows.
    pub height: u32,
    /// Samples per texel: 1, 3 or 4.
    pub channels: u32,
    /// `width * height * channels` linear samples, row-major, top row first.
    pub pixels: Vec<f32>,
}

impl Image {
    /// Wraps pixel data, checking that sizes agree (for procedurally built images).
    pub fn new(
        width: u32,
        height: u32,
        channels: u32,
        pixels: Vec<f32>,
    ) -> Result<Self, ImageError> {
        let expected = width as u64 * height as u64 * channels as u64;
        if ![1, 3, 4].contains(&channels)
            || width == 0
            || height == 0
            || pixels.len() as u64 != expected
        {
            return Err(ImageError::InvalidData {
                detail: format!(
                    "{width}x{height} image with {channels} channels needs {expected} samples, got {}",
                    pixels.len()
                ),
            });
        }
        Ok(Self {
            width,
            height,
            channels,
            pixels,
        })
    }
}

/// Errors of image reading/writing; every variant names the file.
/// (Variant fields are the parts of the message and are not documented one by one.)
#[allow(missing_docs)]
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The file could not be opened or read.
    #[error("{}: cannot read file: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Unknown format, or a feature of a known format we do not read.
    #[error("{}: unsupported image format: {detail}", path.display())]
    Unsupported { path: PathBuf, detail: String },
    /// The file ends before its data does.
    #[error("{}: truncated {format} file: {detail}", path.display())]
    Truncated {
        path: PathBuf,
        format: &'static str,
        detail: String,
    },
    /// The file is corrupt or inconsistent.
    #[error("{}: unreadable {format} file: {detail}", path.display())]
    Malformed {
        path: PathBuf,
        format: &'static str,
        detail: String,
    },
    /// The header declares more than [`MAX_SAMPLES`] samples.
    #[error("{}: image too large: {detail}", path.display())]
    TooLarge { path: PathBuf, detail: String },
    /// Writing failed (bad buffer size, I/O or encoder error).
    #[error("{}: cannot write image: {detail}", path.display())]
    Write { path: PathBuf, detail: String },
    /// [`Image::new`] got inconsistent sizes.
    #[error("invalid image data: {detail}")]
    InvalidData { detail: String },
}

/// Upper bound on `width * height * channels` of a decoded image (2^30 samples = 4 GiB of
/// f32), so that a corrupt header cannot trigger an enormous allocation.
pub const MAX_SAMPLES: u64 = 1 << 30;

/// Which decoder a file goes to.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Exr,
    Pfm,
    Png,
    Jpeg,
    Tga,
}

fn detect_format(path: &Path, data: &[u8]) -> Result<Format, ImageError> {
    if data.starts_with(&[0x76, 0x2f, 0x31, 0x01]) {
        return Ok(Format::Exr);
    }
    if data.len() >= 3
        && (data.starts_with(b"PF") || data.starts_with(b"Pf"))
        && data[2].is_ascii_whitespace()
    {
        return Ok(Format::Pfm);
    }
    if data.starts_with(&[0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a]) {
        return Ok(Format::Png);
    }
    if data.starts_with(&[0xff, 0xd8, 0xff]) {
        return Ok(Format::Jpeg);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    let bad_sig = |what: &'static str| ImageError::Malformed {
        path: path.to_path_buf(),
        format: what,
        detail: "file does not start with the format's signature".into(),
    };
    match ext.as_str() {
        "tga" => Ok(Format::Tga),
        "exr" => Err(bad_sig("EXR")),
        "pfm" => Err(bad_sig("PFM")),
        "png" => Err(bad_sig("PNG")),
        "jpg" | "jpeg" => Err(bad_sig("JPEG")),
        _ => Err(ImageError::Unsupported {
            path: path.to_path_buf(),
            detail: format!(
                "unrecognised file signature/extension {:?} (supported: PNG, JPEG, TGA, OpenEXR, PFM)",
                ext
            ),
        }),
    }
}

/// Reads an image file into linear `f32`. `encoding` applies to 8/16-bit integer data
/// (PNG/JPEG/TGA); EXR and PFM are float and stay linear. Never panics on bad files.
pub fn read_image(path: &Path, encoding: ColorEncoding) -> Result<Image, ImageError> {
    let data = std::fs::read(path).map_err(|source| ImageError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_image(&data, path, encoding)
}

/// Decodes an in-memory image file; `path` is used for messages and for recognising TGA.
pub fn decode_image(
    data: &[u8],
    path: &Path,
    encoding: ColorEncoding,
) -> Result<Image, ImageError> {
    let format = detect_format(path, data)?;
    let image = match format {
        Format::Exr => exr_io::decode_exr(data, path)?,
        Format::Pfm => pfm::decode_pfm(data, path)?,
        Format::Png | Format::Jpeg | Format::Tga => ldr::decode_ldr(data, path, format, encoding)?,
    };
    debug_assert_eq!(
        image.pixels.len(),
        image.width as usize * image.height as usize * image.channels as usize
    );
    Ok(image)
}

/// Runs a third-party decoder, turning a panic inside it into an error, so that no input
/// file can take the renderer down (the decoders are believed panic-free; this is a net).
fn guarded<T>(
    path: &Path,
    format: &'static str,
    f: impl FnOnce() -> Result<T, ImageError>,
) -> Result<T, ImageError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|_| {
        Err(ImageError::Malformed {
            path: path.to_path_buf(),
            format,
            detail: "decoder failed on corrupt data".into(),
        })
    })
}

fn check_rgb_buffer(path: &Path, width: u32, height: u32, rgb: &[f32]) -> Result<(), ImageError> {
    let expected = width as u64 * height as u64 * 3;
    if width == 0 || height == 0 || rgb.len() as u64 != expected {
        return Err(ImageError::Write {
            path: path.to_path_buf(),
            detail: format!(
                "{width}x{height} RGB image needs {expected} samples, got {}",
                rgb.len()
            ),
        });
    }
    Ok(())
}

/// Writes 32-bit float RGB OpenEXR (ZIP compression, channels R, G, B, no alpha) — the
/// film output format. `rgb` is row-major, top row first.
pub fn write_exr(path: &Path, width: u32, height: u32, rgb: &[f32]) -> Result<(), ImageError> {
    check_rgb_buffer(path, width, height, rgb)?;
    exr_io::write_exr_rgb(path, width, height, rgb)
}

/// Writes an 8-bit sRGB PNG for viewing: each linear value is clamped to `[0,1]`
/// (NaN -> 0), sRGB-encoded and rounded to nearest.
pub fn write_png_srgb(path: &Path, width: u32, height: u32, rgb: &[f32]) -> Result<(), ImageError> {
    check_rgb_buffer(path, width, height, rgb)?;
    ldr::write_png_srgb8(path, width, height, rgb)
}

/// [`write_exr`]'s file as bytes, without a file system (the operator writes outputs
/// straight to object storage; `name` names the image in errors).
pub fn encode_exr(
    name: &Path,
    width: u32,
    height: u32,
    rgb: &[f32],
) -> Result<Vec<u8>, ImageError> {
    check_rgb_buffer(name, width, height, rgb)?;
    exr_io::encode_exr_rgb(name, width, height, rgb)
}

/// [`write_png_srgb`]'s file as bytes, without a file system.
pub fn encode_png_srgb(
    name: &Path,
    width: u32,
    height: u32,
    rgb: &[f32],
) -> Result<Vec<u8>, ImageError> {
    check_rgb_buffer(name, width, height, rgb)?;
    ldr::encode_png_srgb8(name, width, height, rgb)
}

/// Quantises a linear value to 8-bit sRGB the way [`write_png_srgb`] does.
pub fn linear_to_srgb8(v: f32) -> u8 {
    let v = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
    (linear_to_srgb(v) * 255.0).round().clamp(0.0, 255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_encodings() {
        assert_eq!(parse_encoding("sRGB"), Some(ColorEncoding::Srgb));
        assert_eq!(parse_encoding("linear"), Some(ColorEncoding::Linear));
        assert_eq!(parse_encoding("gamma 2.2"), Some(ColorEncoding::Gamma(2.2)));
        assert_eq!(
            parse_encoding("  gamma   1.8 "),
            Some(ColorEncoding::Gamma(1.8))
        );
        assert_eq!(parse_encoding("gamma"), None);
        assert_eq!(parse_encoding("gamma 0"), None);
        assert_eq!(parse_encoding("gamma x"), None);
        assert_eq!(parse_encoding("gamma 2 3"), None);
        assert_eq!(parse_encoding("rec709"), None);
        assert_eq!(
            pbrt_effective_encoding(Path::new("a/b.JPG"), ColorEncoding::Linear),
            ColorEncoding::Srgb
        );
        assert_eq!(
            pbrt_effective_encoding(Path::new("b.png"), ColorEncoding::Linear),
            ColorEncoding::Linear
        );
    }

    #[test]
    fn srgb_curve_values() {
        // Values from pbrt-v4's SRGBToLinearLUT (color.cpp).
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0 / 255.0) - 0.000_303_527).abs() < 1e-9);
        assert!((srgb_to_linear(128.0 / 255.0) - 0.215_860_53).abs() < 1e-7);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-7);
        for i in 0..=255u8 {
            assert_eq!(linear_to_srgb8(srgb_to_linear(i as f32 / 255.0)), i);
        }
        assert_eq!(linear_to_srgb8(f32::NAN), 0);
        assert_eq!(linear_to_srgb8(-3.0), 0);
        assert_eq!(linear_to_srgb8(7.0), 255);
    }

    #[test]
    fn garbage_and_truncated_inputs_do_not_panic() {
        let dir = test_dir("garbage");
        let mut seed = 1u64;
        let mut noise = |n: usize| -> Vec<u8> {
            (0..n)
                .map(|_| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (seed >> 56) as u8
                })
                .collect()
        };
        // Valid files of every format, to truncate and corrupt.
        let rgb: Vec<f32> = (0..8 * 6 * 3).map(|i| (i % 17) as f32 / 16.0).collect();
        let png = dir.join("ok.png");
        let exr = dir.join("ok.exr");
        write_png_srgb(&png, 8, 6, &rgb).unwrap();
        write_exr(&exr, 8, 6, &rgb).unwrap();
        let mut files: Vec<(String, Vec<u8>)> = vec![
            ("png".into(), std::fs::read(&png).unwrap()),
            ("exr".into(), std::fs::read(&exr).unwrap()),
            (
                "pfm".into(),
                pfm::tests_support::pfm_bytes(4, 3, 3, true, &[0.5; 36]),
            ),
            ("tga".into(), ldr::tests_support::tga_bytes(5, 4)),
            ("jpg".into(), ldr::tests_support::jpeg_bytes(9, 7)),
        ];
        for (ext, bytes) in files.drain(..) {
            let name = PathBuf::from(format!("x.{ext}"));
            assert!(
                decode_image(&bytes, &name, ColorEncoding::Srgb).is_ok(),
                "{ext} baseline"
            );
            // PNG decoders stop after the image data; a damaged IEND trailer (last 12
            // bytes) is harmless, so only cut into the data there.
            let last = if ext == "png" {
                bytes.len() - 13
            } else {
                bytes.len() - 1
            };
            for cut in [0, 1, 3, 4, 8, 12, 20, 33, 64, bytes.len() / 2, last] {
                if cut < bytes.len() {
                    let r = decode_image(&bytes[..cut], &name, ColorEncoding::Srgb);
                    if ext != "tga" && ext != "jpg" {
                        assert!(r.is_err(), "{ext} truncated at {cut} was accepted");
                    }
                    if let Err(e) = r {
                        assert!(
                            e.to_string().contains("x."),
                            "message must name the file: {e}"
                        );
                    }
                }
            }
            for k in 0..300 {
                let mut b = bytes.clone();
                let n = b.len();
                let junk = noise(8);
                let at = (k * 7919) % n;
                for (j, v) in junk.iter().enumerate() {
                    if at + j < n {
                        b[at + j] = *v;
                    }
                }
                let _ = decode_image(&b, &name, ColorEncoding::Srgb);
            }
        }
        for n in [0, 1, 2, 5, 100, 5000] {
            for ext in ["png", "exr", "pfm", "tga", "jpg", "bin"] {
                let _ = decode_image(
                    &noise(n),
                    Path::new(&format!("g.{ext}")),
                    ColorEncoding::Linear,
                );
            }
        }
        // Error kinds and messages.
        let e = read_image(&dir.join("missing.png"), ColorEncoding::Srgb).unwrap_err();
        assert!(matches!(e, ImageError::Io { .. }) && e.to_string().contains("missing.png"));
        let e = decode_image(b"hello world", Path::new("t.hdr"), ColorEncoding::Srgb).unwrap_err();
        assert!(matches!(e, ImageError::Unsupported { .. }), "{e}");
        let e = decode_image(b"hello world", Path::new("t.png"), ColorEncoding::Srgb).unwrap_err();
        assert!(matches!(e, ImageError::Malformed { .. }), "{e}");
        let trunc = std::fs::read(&png).unwrap();
        let e = decode_image(
            &trunc[..trunc.len() - 30],
            Path::new("t.png"),
            ColorEncoding::Srgb,
        )
        .unwrap_err();
        assert!(matches!(e, ImageError::Truncated { .. }), "{e}");
        let trunc = std::fs::read(&exr).unwrap();
        let e = decode_image(
            &trunc[..trunc.len() - 30],
            Path::new("t.exr"),
            ColorEncoding::Srgb,
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                ImageError::Truncated { .. } | ImageError::Malformed { .. }
            ),
            "{e}"
        );
        // A header claiming a gigantic data window is rejected before decoding.
        let mut big = std::fs::read(&exr).unwrap();
        let key = b"dataWindow\0box2i\0";
        let at = big.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
        big[at + 8..at + 12].copy_from_slice(&200_000i32.to_le_bytes());
        big[at + 12..at + 16].copy_from_slice(&200_000i32.to_le_bytes());
        let e = decode_image(&big, Path::new("big.exr"), ColorEncoding::Srgb).unwrap_err();
        assert!(
            matches!(
                e,
                ImageError::TooLarge { .. } | ImageError::Malformed { .. }
            ),
            "{e}"
        );
        let tga = ldr::tests_support::tga_bytes(5, 4);
        let e = decode_image(
            &tga[..tga.len() / 2],
            Path::new("half.tga"),
            ColorEncoding::Srgb,
        )
        .unwrap_err();
        assert!(matches!(e, ImageError::Truncated { .. }), "{e}");
        let jpg = ldr::tests_support::jpeg_bytes(9, 7);
        let e = decode_image(
            &jpg[..jpg.len() / 2],
            Path::new("half.jpg"),
            ColorEncoding::Srgb,
        )
        .unwrap_err();
        assert!(matches!(e, ImageError::Truncated { .. }), "{e}");
        assert!(write_exr(&dir.join("bad.exr"), 2, 2, &[0.0; 11]).is_err());
        assert!(write_png_srgb(&dir.join("bad.png"), 0, 2, &[]).is_err());
        assert!(Image::new(2, 2, 2, vec![0.0; 8]).is_err());
        assert!(Image::new(2, 2, 3, vec![0.0; 12]).is_ok());
    }

    /// A fresh per-test directory under the target dir's temp space.
    pub(super) fn test_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("scratch-imaging-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn real_bmw_sky_exr() {
        let Some(p) = crate::test_scenes::scene_file("bmw-m6/textures/sky.exr") else {
            return;
        };
        let p = p.as_path();
        let img = read_image(p, ColorEncoding::Srgb).unwrap();
        assert_eq!((img.width, img.height, img.channels), (256, 256, 3));
        let want = [0.4746f32, 0.6904, 0.9020];
        for px in img.pixels.chunks_exact(3) {
            for c in 0..3 {
                assert!((px[c] - want[c]).abs() < 1e-3, "{px:?}");
            }
        }
    }

    #[test]
    fn real_shimmer_sky_png() {
        let Some(p) = crate::test_scenes::scene_file("shimmer-image-skybox/textures/sky.png")
        else {
            return;
        };
        let p = p.as_path();
        let img = read_image(p, ColorEncoding::Srgb).unwrap();
        assert_eq!((img.width, img.height, img.channels), (1280, 1280, 4));
        let lin = read_image(p, ColorEncoding::Linear).unwrap();
        // 16-bit: linear values are multiples of 1/65535; sRGB decoding lowers mid-tones,
        // alpha is identical in both.
        let mut lowered = 0usize;
        for (a, b) in img.pixels.chunks_exact(4).zip(lin.pixels.chunks_exact(4)) {
            assert_eq!(a[3], b[3]);
            for c in 0..3 {
                let q = b[c] * 65535.0;
                assert!((q - q.round()).abs() < 1e-2);
                assert!((a[c] - srgb_to_linear(b[c])).abs() < 1e-6);
                lowered += (a[c] < b[c]) as usize;
            }
        }
        assert!(lowered > 0);
    }
}
