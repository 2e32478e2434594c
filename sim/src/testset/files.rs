//! A test set on disk: one image file per sample and truth.json, and the
//! encoding of each image in its sample's file format.

use std::io::Cursor;
use std::path::Path;

use anyhow::Context;
use image::codecs::jpeg::JpegEncoder;
use image::{DynamicImage, ImageFormat};
use serde::{Deserialize, Serialize};

use super::{render_scene, scene, FrameTruth, SetError, MAX_COUNT};

/// Write `count` samples to `dir` (created if missing) as img_NNNN.<ext>,
/// plus truth.json: an array of {file, ...FrameTruth}.
pub fn write_set(dir: &Path, seed: u64, count: u64) -> anyhow::Result<()> {
    if count == 0 || count > MAX_COUNT {
        return Err(SetError::Count(count).into());
    }
    if dir.exists() && !dir.is_dir() {
        return Err(SetError::NotADirectory(dir.to_path_buf()).into());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let digits = count.saturating_sub(1).to_string().len().max(4);
    let mut entries = Vec::with_capacity(count as usize);
    for index in 0..count {
        let scene = scene(seed, index);
        let image = render_scene(&scene);
        let format = scene.truth.meta.file_format.as_str();
        let ext = match format {
            "jpeg" => "jpg",
            "tiff16" => "tif",
            _ => "png",
        };
        let file = format!("img_{index:0digits$}.{ext}");
        let bytes = encode(&image, format, scene.truth.meta.jpeg_quality)
            .with_context(|| format!("encoding {file}"))?;
        let path = dir.join(&file);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
        entries.push(Entry {
            file,
            truth: scene.truth,
        });
    }
    let path = dir.join("truth.json");
    let json = serde_json::to_vec_pretty(&entries)?;
    std::fs::write(&path, json).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// One element of truth.json.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Entry {
    pub file: String,
    #[serde(flatten)]
    pub truth: FrameTruth,
}

pub(super) fn encode(image: &DynamicImage, format: &str, quality: u8) -> anyhow::Result<Vec<u8>> {
    let mut out = Cursor::new(Vec::new());
    match format {
        "jpeg" => JpegEncoder::new_with_quality(&mut out, quality).encode_image(image)?,
        "tiff16" => image.write_to(&mut out, ImageFormat::Tiff)?,
        _ => image.write_to(&mut out, ImageFormat::Png)?,
    }
    Ok(out.into_inner())
}
