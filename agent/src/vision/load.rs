//! Reading camera frames from files, and the plain conversions to 8-bit grey
//! (luminance, the 16-bit stretch) that [`super::colour`] builds on.
//!
//! Files are checked before they are decoded: an empty file, a file that is
//! no PNG/JPEG/TIFF, or a header announcing more pixels than a camera has is
//! refused with an error naming the file and the fault, without allocating
//! the announced image.

use image::{DynamicImage, GrayImage, ImageReader};
use std::io::Cursor;
use std::path::{Path, PathBuf};

/// Largest side accepted, pixels (a 61 MP sensor is 9504 x 6336).
pub const MAX_SIDE: u32 = 12_000;
/// Largest image accepted, pixels.
pub const MAX_PIXELS: u64 = 80_000_000;
/// Smallest side accepted: below this there is no row to see.
pub const MIN_SIDE: u32 = 8;

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: empty file")]
    Empty { path: PathBuf },
    #[error("{path}: not a PNG, JPEG or TIFF image")]
    UnknownFormat { path: PathBuf },
    #[error("{path}: image of {width}x{height} is too large (at most {MAX_SIDE} per side and {MAX_PIXELS} pixels)")]
    TooLarge {
        path: PathBuf,
        width: u32,
        height: u32,
    },
    #[error("{path}: image of {width}x{height} is too small (at least {MIN_SIDE}x{MIN_SIDE})")]
    TooSmall {
        path: PathBuf,
        width: u32,
        height: u32,
    },
    #[error("{path}: cannot decode: {reason}")]
    Decode { path: PathBuf, reason: String },
}

/// Read and decode one frame.
pub fn load_image(path: &Path) -> Result<DynamicImage, LoadError> {
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    decode_image(path, &bytes)
}

/// Decode one frame from memory; `path` only names it in errors.
pub fn decode_image(path: &Path, bytes: &[u8]) -> Result<DynamicImage, LoadError> {
    let p = || path.to_owned();
    if bytes.is_empty() {
        return Err(LoadError::Empty { path: p() });
    }
    let reader = || {
        ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| LoadError::Decode {
                path: p(),
                reason: e.to_string(),
            })
    };
    let r = reader()?;
    match r.format() {
        Some(image::ImageFormat::Png | image::ImageFormat::Jpeg | image::ImageFormat::Tiff) => {}
        _ => return Err(LoadError::UnknownFormat { path: p() }),
    }
    let (width, height) = r.into_dimensions().map_err(|e| LoadError::Decode {
        path: p(),
        reason: e.to_string(),
    })?;
    if width > MAX_SIDE || height > MAX_SIDE || width as u64 * height as u64 > MAX_PIXELS {
        return Err(LoadError::TooLarge {
            path: p(),
            width,
            height,
        });
    }
    if width < MIN_SIDE || height < MIN_SIDE {
        return Err(LoadError::TooSmall {
            path: p(),
            width,
            height,
        });
    }
    let mut r = reader()?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_PIXELS * 8);
    r.limits(limits);
    r.decode().map_err(|e| LoadError::Decode {
        path: p(),
        reason: e.to_string(),
    })
}

/// Convert any frame to 8-bit grey into `out` by its luminance, reusing its
/// buffer when the size is unchanged (the detector itself chooses per frame,
/// [`super::colour::ToGrey`]). RGB: integer Rec. 601 luminance. 16-bit grey
/// (radiometric thermal): a linear stretch between the 0.5 and 99.5
/// percentiles, so a scene spanning a few kelvin still fills 8 bits.
pub fn to_gray_into(img: &DynamicImage, out: &mut GrayImage) {
    let (w, h) = (img.width(), img.height());
    if out.dimensions() != (w, h) {
        *out = GrayImage::new(w, h);
    }
    match img {
        DynamicImage::ImageLuma8(g) => out.copy_from_slice(g.as_raw()),
        DynamicImage::ImageRgb8(rgb) => {
            for (o, p) in out.iter_mut().zip(rgb.as_raw().chunks_exact(3)) {
                *o = ((77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8) as u8;
            }
        }
        DynamicImage::ImageLuma16(g) => stretch16(g.as_raw(), out),
        DynamicImage::ImageRgb16(_)
        | DynamicImage::ImageRgba16(_)
        | DynamicImage::ImageLumaA16(_) => stretch16(img.to_luma16().as_raw(), out),
        other => out.copy_from_slice(other.to_luma8().as_raw()),
    }
}

pub(crate) fn stretch16(src: &[u16], out: &mut GrayImage) {
    // Percentiles on a 4096-bin histogram spanning the frame's own range, so
    // a scene of a few hundred counts is resolved as finely as a wide one.
    let (min, max) = src
        .iter()
        .fold((u16::MAX, 0u16), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let span = (max.saturating_sub(min) as u32 + 1).max(1);
    let bin = |v: u16| ((v - min) as u32 * 4096 / span) as usize;
    let mut hist = [0u32; 4096];
    for &v in src {
        hist[bin(v)] += 1;
    }
    let n = src.len() as u64;
    let pick = |frac: f64| {
        let target = (n as f64 * frac) as u64;
        let mut acc = 0u64;
        for (i, &c) in hist.iter().enumerate() {
            acc += c as u64;
            if acc > target {
                return i as f32;
            }
        }
        4095.0
    };
    let to_value = |b: f32| min as f32 + b * span as f32 / 4096.0;
    let lo = to_value(pick(0.005));
    let hi = to_value(pick(0.995) + 1.0);
    let scale = 255.0 / (hi - lo).max(1.0);
    for (o, &v) in out.iter_mut().zip(src) {
        *o = ((v as f32 - lo) * scale).clamp(0.0, 255.0) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb, RgbImage};

    fn png_bytes(img: &DynamicImage) -> Vec<u8> {
        let mut v = Cursor::new(Vec::new());
        img.write_to(&mut v, image::ImageFormat::Png).unwrap();
        v.into_inner()
    }

    #[test]
    fn bad_files_are_named_and_refused() {
        let p = Path::new("f.png");
        assert!(matches!(decode_image(p, b""), Err(LoadError::Empty { .. })));
        let err = decode_image(p, b"just some text, not a picture\n").unwrap_err();
        assert!(matches!(err, LoadError::UnknownFormat { .. }), "{err}");
        assert!(err.to_string().starts_with("f.png: "));
        let good = png_bytes(&DynamicImage::ImageRgb8(RgbImage::new(64, 48)));
        let err = decode_image(p, &good[..good.len() / 2]).unwrap_err();
        assert!(matches!(err, LoadError::Decode { .. }), "{err}");
        let tiny = png_bytes(&DynamicImage::ImageRgb8(RgbImage::new(1, 1)));
        assert!(matches!(
            decode_image(p, &tiny),
            Err(LoadError::TooSmall { .. })
        ));
    }

    #[test]
    fn a_huge_header_is_refused_before_allocating() {
        // A valid PNG signature and IHDR announcing 20000 x 20000, no data.
        let mut png = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
        let mut ihdr = b"IHDR".to_vec();
        ihdr.extend(20000u32.to_be_bytes());
        ihdr.extend(20000u32.to_be_bytes());
        ihdr.extend([8, 2, 0, 0, 0]);
        png.extend(13u32.to_be_bytes());
        png.extend(&ihdr);
        png.extend(crc32(&ihdr).to_be_bytes());
        for chunk in [&b"IDAT"[..], &b"IEND"[..]] {
            png.extend(0u32.to_be_bytes());
            png.extend(chunk);
            png.extend(crc32(chunk).to_be_bytes());
        }
        let err = decode_image(Path::new("big.png"), &png).unwrap_err();
        assert!(
            matches!(
                err,
                LoadError::TooLarge {
                    width: 20000,
                    height: 20000,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("20000x20000"));
    }

    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    #[test]
    fn sixteen_bit_thermal_is_stretched() {
        // 300.0 K .. 304.0 K as centikelvin: 30000 .. 30400.
        let img: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_fn(100, 10, |x, _| Luma([30000 + 4 * x as u16]));
        let dynimg = DynamicImage::ImageLuma16(img);
        let back = decode_image(Path::new("t.png"), &png_bytes(&dynimg)).unwrap();
        assert!(matches!(back, DynamicImage::ImageLuma16(_)));
        let mut g = GrayImage::new(1, 1);
        to_gray_into(&back, &mut g);
        let row: Vec<u8> = (0..100).map(|x| g.get_pixel(x, 5)[0]).collect();
        assert!(row[0] < 10 && row[99] > 245, "{row:?}");
        assert!(row.windows(2).all(|p| p[1] >= p[0]));
    }

    #[test]
    fn rgb_luminance() {
        let img = DynamicImage::ImageRgb8(RgbImage::from_pixel(8, 8, Rgb([255, 0, 0])));
        let mut g = GrayImage::new(8, 8);
        to_gray_into(&img, &mut g);
        assert_eq!(g.get_pixel(3, 3)[0], 77);
    }
}
