//! OpenEXR reading (any sample type, first layer) and float RGB writing via `exr`.

use std::io::Cursor;
use std::path::Path;

use super::{Image, ImageError, MAX_SAMPLES, guarded};

fn map_exr_err(e: exr::error::Error, path: &Path) -> ImageError {
    use exr::error::Error as E;
    let path = path.to_path_buf();
    match e {
        E::NotSupported(m) => ImageError::Unsupported {
            path,
            detail: format!("OpenEXR feature not supported: {m}"),
        },
        // exr turns io::ErrorKind::UnexpectedEof into this message.
        E::Invalid(m) if m.contains("missing bytes") => ImageError::Truncated {
            path,
            format: "EXR",
            detail: m.into_owned(),
        },
        E::Invalid(m) => ImageError::Malformed {
            path,
            format: "EXR",
            detail: m.into_owned(),
        },
        E::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => ImageError::Truncated {
            path,
            format: "EXR",
            detail: io.to_string(),
        },
        E::Io(io) => ImageError::Malformed {
            path,
            format: "EXR",
            detail: io.to_string(),
        },
        E::Aborted => ImageError::Malformed {
            path,
            format: "EXR",
            detail: "decoding aborted".into(),
        },
    }
}

/// Decodes the first (non-deep) layer: `R,G,B[,A]`, or `Y[,A]`, or a single channel of any
/// name. Channel names may carry a layer prefix (`diffuse.R`); exact names win.
pub(super) fn decode_exr(data: &[u8], path: &Path) -> Result<Image, ImageError> {
    guarded(path, "EXR", || decode_exr_inner(data, path))
}

fn decode_exr_inner(data: &[u8], path: &Path) -> Result<Image, ImageError> {
    // Check sizes from the header before the decoder allocates anything.
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(data), false)
        .map_err(|e| map_exr_err(e, path))?;
    if meta.headers.iter().all(|h| h.deep) {
        return Err(ImageError::Unsupported {
            path: path.to_path_buf(),
            detail: "deep OpenEXR data is not supported".into(),
        });
    }
    for h in &meta.headers {
        let n = h.layer_size.0 as u64 * h.layer_size.1 as u64 * h.channels.list.len() as u64;
        if n > MAX_SAMPLES {
            return Err(ImageError::TooLarge {
                path: path.to_path_buf(),
                detail: format!(
                    "{}x{} with {} channels exceeds {MAX_SAMPLES} samples",
                    h.layer_size.0,
                    h.layer_size.1,
                    h.channels.list.len()
                ),
            });
        }
    }

    use exr::prelude::traits::*;
    let image = exr::image::read::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(data))
        .map_err(|e| map_exr_err(e, path))?;
    let layer = image.layer_data;
    let (w, h) = (layer.size.0, layer.size.1);
    let list = &layer.channel_data.list;
    if w == 0 || h == 0 || w > u32::MAX as usize || h > u32::MAX as usize {
        return Err(ImageError::Malformed {
            path: path.to_path_buf(),
            format: "EXR",
            detail: format!("invalid data window size {w}x{h}"),
        });
    }

    let names: Vec<String> = list.iter().map(|c| c.name.to_string()).collect();
    let find = |base: &str| -> Option<usize> {
        names.iter().position(|n| n == base).or_else(|| {
            names
                .iter()
                .position(|n| n.rsplit('.').next() == Some(base))
        })
    };
    let (r, g, b, a, y) = (find("R"), find("G"), find("B"), find("A"), find("Y"));
    let picks: Vec<usize> = match (r, g, b, y) {
        (Some(r), Some(g), Some(b), _) => [Some(r), Some(g), Some(b), a]
            .into_iter()
            .flatten()
            .collect(),
        (None, None, None, Some(y)) => match a {
            Some(a) => vec![y, y, y, a],
            None => vec![y],
        },
        (None, None, None, None) if list.len() == 1 => vec![0],
        _ => {
            return Err(ImageError::Unsupported {
                path: path.to_path_buf(),
                detail: format!(
                    "EXR channels {names:?}: need R, G, B (optionally A), or Y, or a single channel"
                ),
            });
        }
    };

    let npx = w * h;
    let mut planes: Vec<Vec<f32>> = Vec::with_capacity(picks.len());
    for &ci in &picks {
        let ch = &list[ci];
        if ch.sampling.0 != 1 || ch.sampling.1 != 1 {
            return Err(ImageError::Unsupported {
                path: path.to_path_buf(),
                detail: format!("EXR channel {} is subsampled", names[ci]),
            });
        }
        if ch.sample_data.len() != npx {
            return Err(ImageError::Malformed {
                path: path.to_path_buf(),
                format: "EXR",
                detail: format!(
                    "channel {} has {} samples, expected {npx}",
                    names[ci],
                    ch.sample_data.len()
                ),
            });
        }
        planes.push(ch.sample_data.values_as_f32().collect());
    }
    let nc = planes.len();
    let mut pixels = vec![0.0f32; npx * nc];
    for (c, plane) in planes.iter().enumerate() {
        for (i, &v) in plane.iter().enumerate() {
            pixels[i * nc + c] = v;
        }
    }
    Ok(Image {
        width: w as u32,
        height: h as u32,
        channels: nc as u32,
        pixels,
    })
}

/// Writes `rgb` as 32-bit float R, G, B channels with ZIP (16-line) compression.
pub(super) fn write_exr_rgb(
    path: &Path,
    width: u32,
    height: u32,
    rgb: &[f32],
) -> Result<(), ImageError> {
    let bytes = encode_exr_rgb(path, width, height, rgb)?;
    std::fs::write(path, bytes).map_err(|e| ImageError::Write {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

/// The EXR file's bytes, encoded in memory (`path` names it in errors).
pub(super) fn encode_exr_rgb(
    path: &Path,
    width: u32,
    height: u32,
    rgb: &[f32],
) -> Result<Vec<u8>, ImageError> {
    use exr::prelude::WritableImage;
    let w = width as usize;
    let channels = exr::image::SpecificChannels::rgb(|pos: exr::math::Vec2<usize>| {
        let i = (pos.1 * w + pos.0) * 3;
        (rgb[i], rgb[i + 1], rgb[i + 2])
    });
    let image = exr::image::Image::from_encoded_channels(
        (w, height as usize),
        exr::image::Encoding::SMALL_LOSSLESS,
        channels,
    );
    let mut out = std::io::Cursor::new(Vec::new());
    image
        .write()
        .to_buffered(&mut out)
        .map_err(|e| ImageError::Write {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::super::{ColorEncoding, read_image, write_exr};
    use super::*;

    #[test]
    fn exr_round_trip_is_bit_exact() {
        let dir = super::super::tests::test_dir("exr");
        let (w, h) = (37u32, 19u32);
        let mut rgb = Vec::new();
        for i in 0..(w * h * 3) {
            let v = match i % 7 {
                0 => 0.0,
                1 => -1.5e-3,
                2 => 1.0e6,
                3 => f32::MIN_POSITIVE,
                4 => 1.0 / 3.0,
                5 => (i as f32).sqrt(),
                _ => 65504.5,
            };
            rgb.push(v);
        }
        let p = dir.join("rt.exr");
        write_exr(&p, w, h, &rgb).unwrap();
        let img = read_image(&p, ColorEncoding::Srgb).unwrap();
        assert_eq!((img.width, img.height, img.channels), (w, h, 3));
        assert_eq!(
            img.pixels.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            rgb.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        // The file really is ZIP-compressed float RGB.
        let meta = exr::meta::MetaData::read_from_file(&p, false).unwrap();
        let hd = &meta.headers[0];
        assert_eq!(hd.compression, exr::compression::Compression::ZIP16);
        let names: Vec<String> = hd
            .channels
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect();
        assert_eq!(names, ["B", "G", "R"]);
        assert!(
            hd.channels
                .list
                .iter()
                .all(|c| c.sample_type == exr::meta::attribute::SampleType::F32)
        );
    }

    #[test]
    fn exr_half_rgba_and_y() {
        use exr::prelude::WritableImage;
        use exr::prelude::f16;
        let dir = super::super::tests::test_dir("exr-half");
        // Half RGBA.
        let p = dir.join("rgba.exr");
        let ch = exr::image::SpecificChannels::rgba(|pos: exr::math::Vec2<usize>| {
            let v = (pos.0 + 10 * pos.1) as f32 * 0.25;
            (
                f16::from_f32(v),
                f16::from_f32(v + 0.5),
                f16::from_f32(-v),
                f16::from_f32(0.75),
            )
        });
        exr::image::Image::from_channels((3, 2), ch)
            .write()
            .to_file(&p)
            .unwrap();
        let img = read_image(&p, ColorEncoding::Srgb).unwrap();
        assert_eq!((img.width, img.height, img.channels), (3, 2, 4));
        // Pixel (2, 1): v = 12 * 0.25 = 3.
        assert_eq!(
            &img.pixels[(3 + 2) * 4..(3 + 2) * 4 + 4],
            &[3.0, 3.5, -3.0, 0.75]
        );
        // Single Y channel (float).
        let p = dir.join("y.exr");
        let ych = exr::image::AnyChannels::sort(smallvec_one(exr::image::AnyChannel::new(
            "Y",
            exr::image::FlatSamples::F32(vec![1.0, 2.0, 3.0, 4.0]),
        )));
        exr::image::Image::from_channels((2, 2), ych)
            .write()
            .to_file(&p)
            .unwrap();
        let img = read_image(&p, ColorEncoding::Srgb).unwrap();
        assert_eq!(
            (img.channels, img.pixels.clone()),
            (1, vec![1.0, 2.0, 3.0, 4.0])
        );
        // Y + A -> (Y, Y, Y, A); a lone uint channel of any name -> 1 channel.
        let p = dir.join("ya.exr");
        let list = vec![
            exr::image::AnyChannel::new("Y", exr::image::FlatSamples::F32(vec![0.5, 2.0])),
            exr::image::AnyChannel::new("A", exr::image::FlatSamples::F32(vec![0.25, 1.0])),
        ];
        let chans = exr::image::AnyChannels::sort(list.into_iter().collect());
        exr::image::Image::from_channels((2, 1), chans)
            .write()
            .to_file(&p)
            .unwrap();
        let img = read_image(&p, ColorEncoding::Srgb).unwrap();
        assert_eq!(img.channels, 4);
        assert_eq!(img.pixels, vec![0.5, 0.5, 0.5, 0.25, 2.0, 2.0, 2.0, 1.0]);
        let p = dir.join("id.exr");
        let ch =
            exr::image::AnyChannel::new("objectId", exr::image::FlatSamples::U32(vec![7, 70000]));
        let chans = exr::image::AnyChannels::sort(smallvec_one(ch));
        exr::image::Image::from_channels((1, 2), chans)
            .write()
            .to_file(&p)
            .unwrap();
        let img = read_image(&p, ColorEncoding::Srgb).unwrap();
        assert_eq!((img.channels, img.pixels.clone()), (1, vec![7.0, 70000.0]));
        // Unsupported channel set.
        let p = dir.join("rg.exr");
        let list = vec![
            exr::image::AnyChannel::new("R", exr::image::FlatSamples::F32(vec![1.0; 4])),
            exr::image::AnyChannel::new("G", exr::image::FlatSamples::F32(vec![1.0; 4])),
        ];
        let chans = exr::image::AnyChannels::sort(list.into_iter().collect());
        exr::image::Image::from_channels((2, 2), chans)
            .write()
            .to_file(&p)
            .unwrap();
        let e = read_image(&p, ColorEncoding::Srgb).unwrap_err();
        assert!(
            matches!(e, ImageError::Unsupported { .. }) && e.to_string().contains("rg.exr"),
            "{e}"
        );
    }

    fn smallvec_one<T>(t: T) -> exr::prelude::SmallVec<[T; 4]> {
        let mut v = exr::prelude::SmallVec::new();
        v.push(t);
        v
    }
}
