//! PNG / JPEG / TGA decoding through the `image` crate, and 8-bit sRGB PNG writing.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageFormat};

use super::{ColorEncoding, Format, Image, ImageError, MAX_SAMPLES, guarded, linear_to_srgb8};

fn format_name(f: Format) -> &'static str {
    match f {
        Format::Png => "PNG",
        Format::Jpeg => "JPEG",
        Format::Tga => "TGA",
        Format::Exr => "EXR",
        Format::Pfm => "PFM",
    }
}

fn map_image_err(e: image::ImageError, path: &Path, fmt: &'static str) -> ImageError {
    let path = path.to_path_buf();
    let text = e.to_string();
    let lower = text.to_ascii_lowercase();
    let eof = matches!(&e, image::ImageError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof)
        || [
            "eof",
            "end of",
            "truncat",
            "unexpected end",
            "not enough",
            "no more data",
            "fill whole buffer",
        ]
        .iter()
        .any(|k| lower.contains(k));
    match e {
        image::ImageError::Unsupported(_) => ImageError::Unsupported {
            path,
            detail: format!("{fmt}: {text}"),
        },
        image::ImageError::Limits(_) => ImageError::TooLarge { path, detail: text },
        _ if eof => ImageError::Truncated {
            path,
            format: fmt,
            detail: text,
        },
        _ => ImageError::Malformed {
            path,
            format: fmt,
            detail: text,
        },
    }
}

pub(super) fn decode_ldr(
    data: &[u8],
    path: &Path,
    format: Format,
    encoding: ColorEncoding,
) -> Result<Image, ImageError> {
    let fmt = format_name(format);
    let dynimg = guarded(path, fmt, || {
        let mut reader = image::ImageReader::new(Cursor::new(data));
        reader.set_format(match format {
            Format::Png => ImageFormat::Png,
            Format::Jpeg => ImageFormat::Jpeg,
            _ => ImageFormat::Tga,
        });
        let mut limits = image::Limits::default();
        limits.max_alloc = Some(MAX_SAMPLES * 2);
        reader.limits(limits);
        reader.decode().map_err(|e| map_image_err(e, path, fmt))
    })?;
    let (w, h) = (dynimg.width(), dynimg.height());
    if w == 0 || h == 0 {
        return Err(ImageError::Malformed {
            path: path.to_path_buf(),
            format: fmt,
            detail: "image has no pixels".into(),
        });
    }
    if w as u64 * h as u64 * 4 > MAX_SAMPLES {
        return Err(ImageError::TooLarge {
            path: path.to_path_buf(),
            detail: format!("{w}x{h} exceeds {MAX_SAMPLES} samples"),
        });
    }
    Ok(convert(dynimg, encoding))
}

/// Integer samples: colour via the encoding LUT, alpha linear. Gray+alpha -> (Y,Y,Y,A).
fn convert(img: DynamicImage, enc: ColorEncoding) -> Image {
    let (w, h) = (img.width(), img.height());
    let mk = |channels: u32, pixels: Vec<f32>| Image {
        width: w,
        height: h,
        channels,
        pixels,
    };
    match img {
        DynamicImage::ImageLuma8(b) => {
            let lut = enc.lut(255);
            mk(1, b.as_raw().iter().map(|&v| lut[v as usize]).collect())
        }
        DynamicImage::ImageRgb8(b) => {
            let lut = enc.lut(255);
            mk(3, b.as_raw().iter().map(|&v| lut[v as usize]).collect())
        }
        DynamicImage::ImageLumaA8(b) => {
            let lut = enc.lut(255);
            let px = b.as_raw().chunks_exact(2).flat_map(|p| {
                let y = lut[p[0] as usize];
                [y, y, y, p[1] as f32 / 255.0]
            });
            mk(4, px.collect())
        }
        DynamicImage::ImageRgba8(b) => {
            let lut = enc.lut(255);
            let px = b.as_raw().chunks_exact(4).flat_map(|p| {
                [
                    lut[p[0] as usize],
                    lut[p[1] as usize],
                    lut[p[2] as usize],
                    p[3] as f32 / 255.0,
                ]
            });
            mk(4, px.collect())
        }
        DynamicImage::ImageLuma16(b) => {
            let lut = enc.lut(65535);
            mk(1, b.as_raw().iter().map(|&v| lut[v as usize]).collect())
        }
        DynamicImage::ImageRgb16(b) => {
            let lut = enc.lut(65535);
            mk(3, b.as_raw().iter().map(|&v| lut[v as usize]).collect())
        }
        DynamicImage::ImageLumaA16(b) => {
            let lut = enc.lut(65535);
            let px = b.as_raw().chunks_exact(2).flat_map(|p| {
                let y = lut[p[0] as usize];
                [y, y, y, p[1] as f32 / 65535.0]
            });
            mk(4, px.collect())
        }
        DynamicImage::ImageRgba16(b) => {
            let lut = enc.lut(65535);
            let px = b.as_raw().chunks_exact(4).flat_map(|p| {
                [
                    lut[p[0] as usize],
                    lut[p[1] as usize],
                    lut[p[2] as usize],
                    p[3] as f32 / 65535.0,
                ]
            });
            mk(4, px.collect())
        }
        DynamicImage::ImageRgb32F(b) => mk(3, b.into_raw()),
        DynamicImage::ImageRgba32F(b) => mk(4, b.into_raw()),
        // Future variants: go through 16-bit RGBA.
        other => convert(DynamicImage::ImageRgba16(other.into_rgba16()), enc),
    }
}

pub(super) fn write_png_srgb8(
    path: &Path,
    width: u32,
    height: u32,
    rgb: &[f32],
) -> Result<(), ImageError> {
    let out = encode_png_srgb8(path, width, height, rgb)?;
    std::fs::write(path, out).map_err(|e| ImageError::Write {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

/// The 8-bit sRGB PNG's bytes, encoded in memory (`path` names it in errors).
pub(super) fn encode_png_srgb8(
    path: &Path,
    width: u32,
    height: u32,
    rgb: &[f32],
) -> Result<Vec<u8>, ImageError> {
    use image::ImageEncoder;
    let bytes: Vec<u8> = rgb.iter().map(|&v| linear_to_srgb8(v)).collect();
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&bytes, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| ImageError::Write {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
    Ok(out)
}

#[cfg(test)]
pub(super) mod tests_support {
    use image::{DynamicImage, ImageFormat, Rgb, RgbImage};
    use std::io::Cursor;

    fn encode(img: DynamicImage, f: ImageFormat) -> Vec<u8> {
        let mut c = Cursor::new(Vec::new());
        img.write_to(&mut c, f).unwrap();
        c.into_inner()
    }

    /// Test pattern pixel (x, y) of the 8-bit RGB images.
    pub fn pattern(x: u32, y: u32) -> [u8; 3] {
        [
            (x * 37 + y * 11) as u8,
            (x * 5 + y * 71 + 3) as u8,
            ((x ^ y) * 29) as u8,
        ]
    }

    pub fn tga_bytes(w: u32, h: u32) -> Vec<u8> {
        let img = RgbImage::from_fn(w, h, |x, y| Rgb(pattern(x, y)));
        encode(DynamicImage::ImageRgb8(img), ImageFormat::Tga)
    }

    pub fn jpeg_bytes(w: u32, h: u32) -> Vec<u8> {
        let img = RgbImage::from_fn(w, h, |_, _| Rgb([200, 100, 50]));
        encode(DynamicImage::ImageRgb8(img), ImageFormat::Jpeg)
    }

    pub fn png_bytes(img: DynamicImage) -> Vec<u8> {
        encode(img, ImageFormat::Png)
    }
}

#[cfg(test)]
mod tests {
    use super::super::{decode_image, read_image, write_png_srgb};
    use super::tests_support::*;
    use super::*;
    use image::ImageBuffer;
    use image::{GrayAlphaImage, GrayImage, Luma, LumaA, Rgb, RgbImage, Rgba, RgbaImage};

    /// The sRGB formula evaluated on the exact code value `c = v / max`, rounded once.
    fn srgb_ref(c: f64) -> f32 {
        (if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }) as f32
    }

    fn decode(bytes: &[u8], name: &str, enc: ColorEncoding) -> Image {
        decode_image(bytes, Path::new(name), enc).unwrap()
    }

    #[test]
    fn png8_all_layouts_and_encodings() {
        let vals: Vec<u8> = (0..=255u8).collect();
        let gray = GrayImage::from_raw(16, 16, vals.clone()).unwrap();
        let bytes = png_bytes(DynamicImage::ImageLuma8(gray));
        for (enc, f) in [
            (
                ColorEncoding::Srgb,
                Box::new(srgb_ref) as Box<dyn Fn(f64) -> f32>,
            ),
            (ColorEncoding::Linear, Box::new(|v: f64| v as f32)),
            (
                ColorEncoding::Gamma(2.2),
                Box::new(|v: f64| v.powf(2.2f32 as f64) as f32),
            ),
        ] {
            let img = decode(&bytes, "g.png", enc);
            assert_eq!((img.width, img.height, img.channels), (16, 16, 1));
            for (i, &p) in img.pixels.iter().enumerate() {
                assert_eq!(p, f(i as f64 / 255.0), "{enc:?} value {i}");
            }
        }
        // Spot values of the exact formula (computed independently in double precision).
        // pbrt-v4's SRGBToLinearLUT agrees to ~1.3e-7 (it was evidently built in float).
        let img = decode(&bytes, "g.png", ColorEncoding::Srgb);
        for (i, e) in [
            (1usize, 0.000_303_526_983_548_837_5),
            (10, 0.003_035_269_835_488_375),
            (11, 0.003_346_535_763_899_161),
            (128, 0.215_860_500_113_899_26),
            (254, 0.991_102_097_113_829_8),
        ] {
            assert!(
                (img.pixels[i] as f64 - e).abs() < 6e-8 * e.max(0.01),
                "{i}: {}",
                img.pixels[i]
            );
        }
        // Gray + alpha -> (Y, Y, Y, A) with linear alpha.
        let ga = GrayAlphaImage::from_fn(3, 2, |x, y| LumaA([(x * 80) as u8, (y * 200 + 5) as u8]));
        let img = decode(
            &png_bytes(DynamicImage::ImageLumaA8(ga)),
            "ga.png",
            ColorEncoding::Srgb,
        );
        assert_eq!(img.channels, 4);
        let p = &img.pixels[(3 + 2) * 4..(3 + 2) * 4 + 4];
        let y = srgb_ref(160.0 / 255.0);
        assert_eq!(p, &[y, y, y, 205.0 / 255.0]);
        // RGB and RGBA.
        let rgb = RgbImage::from_fn(5, 4, |x, y| Rgb(pattern(x, y)));
        let img = decode(
            &png_bytes(DynamicImage::ImageRgb8(rgb)),
            "c.png",
            ColorEncoding::Linear,
        );
        assert_eq!(img.channels, 3);
        for y in 0..4 {
            for x in 0..5 {
                let i = ((y * 5 + x) * 3) as usize;
                let e = pattern(x, y).map(|v| v as f32 / 255.0);
                assert_eq!(&img.pixels[i..i + 3], &e);
            }
        }
        let rgba = RgbaImage::from_fn(2, 2, |x, y| Rgba([255, 128, 0, (x * 100 + y * 50) as u8]));
        let img = decode(
            &png_bytes(DynamicImage::ImageRgba8(rgba)),
            "a.png",
            ColorEncoding::Srgb,
        );
        assert_eq!(img.channels, 4);
        assert_eq!(
            &img.pixels[12..16],
            &[1.0, srgb_ref(128.0 / 255.0), 0.0, 150.0 / 255.0]
        );
    }

    #[test]
    fn png16_is_exact() {
        let img16: ImageBuffer<Rgb<u16>, Vec<u16>> = ImageBuffer::from_fn(7, 3, |x, y| {
            Rgb([x as u16 * 9000, y as u16 * 30000 + 1, 65535 - x as u16])
        });
        let bytes = png_bytes(DynamicImage::ImageRgb16(img16.clone()));
        let lin = decode(&bytes, "h.png", ColorEncoding::Linear);
        let srgb = decode(&bytes, "h.png", ColorEncoding::Srgb);
        assert_eq!(lin.channels, 3);
        for (i, &v) in img16.as_raw().iter().enumerate() {
            assert_eq!(lin.pixels[i], (v as f64 / 65535.0) as f32);
            assert_eq!(srgb.pixels[i], srgb_ref(v as f64 / 65535.0));
        }
        let rgba: ImageBuffer<Rgba<u16>, Vec<u16>> =
            ImageBuffer::from_pixel(1, 1, Rgba([65535, 32768, 0, 1234]));
        let img = decode(
            &png_bytes(DynamicImage::ImageRgba16(rgba)),
            "h4.png",
            ColorEncoding::Gamma(2.0),
        );
        let h = 32768.0f64 / 65535.0;
        assert_eq!(
            img.pixels,
            vec![1.0, (h * h) as f32, 0.0, (1234.0f64 / 65535.0) as f32]
        );
        let g16: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_pixel(2, 1, Luma([40000]));
        let img = decode(
            &png_bytes(DynamicImage::ImageLuma16(g16)),
            "g16.png",
            ColorEncoding::Linear,
        );
        assert_eq!(
            (img.channels, img.pixels[1]),
            (1, (40000.0f64 / 65535.0) as f32)
        );
    }

    #[test]
    fn tga_and_jpeg() {
        let img = decode(&tga_bytes(6, 5), "t.tga", ColorEncoding::Srgb);
        assert_eq!((img.width, img.height, img.channels), (6, 5, 3));
        for y in 0..5 {
            for x in 0..6 {
                let i = ((y * 6 + x) * 3) as usize;
                let e = pattern(x, y).map(|v| srgb_ref(v as f64 / 255.0));
                assert_eq!(&img.pixels[i..i + 3], &e, "texel {x},{y}");
            }
        }
        // JPEG is lossy: a flat colour decodes to within a couple of code values.
        let img = decode(&jpeg_bytes(16, 8), "j.jpg", ColorEncoding::Linear);
        assert_eq!((img.width, img.height, img.channels), (16, 8, 3));
        for px in img.pixels.chunks_exact(3) {
            for (v, e) in px.iter().zip([200.0f32, 100.0, 50.0]) {
                assert!((v * 255.0 - e).abs() <= 3.0, "{px:?}");
            }
        }
    }

    #[test]
    fn png_writer_quantises_srgb() {
        let dir = super::super::tests::test_dir("pngw");
        let p = dir.join("out.png");
        let rgb = [
            0.0f32,
            0.5,
            1.0,
            2.0,
            -1.0,
            f32::NAN,
            0.214,
            0.0031308,
            1e-4,
        ];
        write_png_srgb(&p, 3, 1, &rgb).unwrap();
        let back = read_image(&p, ColorEncoding::Linear).unwrap();
        let bytes: Vec<u8> = back
            .pixels
            .iter()
            .map(|v| (v * 255.0).round() as u8)
            .collect();
        assert_eq!(bytes, vec![0, 188, 255, 255, 0, 0, 127, 10, 0]);
        // sRGB read-back recovers the value to within the 8-bit step.
        let back = read_image(&p, ColorEncoding::Srgb).unwrap();
        assert!((back.pixels[1] - 0.5).abs() < 0.003);
    }
}
