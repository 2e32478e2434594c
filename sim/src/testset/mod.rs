//! The labelled test set for the row detector: random but reproducible
//! scenes of PV plants (and of ground beside them) seen by the downward
//! camera, each with its exact truth.
//!
//! It owns the scene distribution (resolutions, fields of view, altitudes,
//! attitudes, row geometry, looks, modalities, distractors) and the files
//! of a set on disk. Every sample is seeded on its own (ChaCha8 from the set
//! seed and its index), so any one can be regenerated alone.
//!
//! A sample's plant, pose and truth are drawn in `geometry`, how it looks
//! (modality, colours, distractors, camera effects) in `look`, and a set's
//! files are written by `files`.

mod files;
mod geometry;
mod look;

use image::DynamicImage;
use rowpilot_core::CameraModel;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::{render, Modality, Pose, PostFx, RowTruth};
use crate::world::World;

use files::encode;
pub use files::{write_set, Entry};
pub use geometry::scene;

/// Most samples a set may hold (a bound on disk use, not on the generator).
pub const MAX_COUNT: u64 = 100_000;

pub struct Sample {
    pub image: DynamicImage,
    pub truth: FrameTruth,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    pub index: u64,
    pub width: u32,
    pub height: u32,
    /// Rows whose visible centre line is at least 0.2 x height long.
    pub rows: Vec<RowTruth>,
    /// Index into `rows`: the mid-line nearest the image centre among rows
    /// visible over at least 0.4 x height. `None`: no row in view.
    pub target: Option<usize>,
    /// The two nearest eligible rows are within 0.02 x width of each other
    /// in centre distance: either is an acceptable answer.
    pub ambiguous: bool,
    pub meta: SampleMeta,
}

/// Everything drawn for a sample, for slicing the detector's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleMeta {
    /// Camera height above the ground, metres.
    pub altitude_m: f64,
    pub hfov_deg: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    /// Vehicle yaw minus row heading, in (-90, 90] (a row has no direction).
    pub yaw_rel_row_deg: f64,
    /// "rgb", "thermal-ironbow", "thermal-gray8", "thermal-gray8-blackhot",
    /// "thermal-raw16".
    pub modality: String,
    /// "png", "jpeg", "png16" or "tiff16": how `write_set` stores it.
    pub file_format: String,
    /// JPEG quality, where the format is "jpeg".
    #[serde(default = "default_jpeg_quality")]
    pub jpeg_quality: u8,
    pub blur_sigma: f64,
    pub noise_sigma: f64,
    pub gradient_amp: f64,
    pub vignetting: f64,
    pub rows_in_plant: usize,
    pub row_width_m: f64,
    pub row_pitch_m: f64,
    pub panel_height_m: f64,
    pub sun_elevation_deg: f64,
    /// An end of the target row is inside the image.
    pub row_end_in_view: bool,
    /// "bright-rows" or "dark-rows": panels brighter or darker than the
    /// ground in this image (for negatives: how they would have looked).
    pub polarity: String,
    /// Kinds of distractors placed near the view ("road", "track",
    /// "fence", "tree-shadow", "bush", "glare").
    pub distractors: Vec<String>,
}

fn default_jpeg_quality() -> u8 {
    90
}

/// A drawn scene: everything needed to render it, and its truth.
pub struct Scene {
    pub world: World,
    pub camera: CameraModel,
    pub pose: Pose,
    pub modality: Modality,
    pub post: PostFx,
    pub truth: FrameTruth,
}

#[derive(Debug, Error)]
pub enum SetError {
    #[error("count must be between 1 and {MAX_COUNT}, got {0}")]
    Count(u64),
    #[error("output directory {0} exists and is not a directory")]
    NotADirectory(std::path::PathBuf),
}

/// One sample: deterministic in (seed, index).
pub fn sample(seed: u64, index: u64) -> Sample {
    let scene = scene(seed, index);
    let image = render_scene(&scene);
    let image = if scene.truth.meta.file_format == "jpeg" {
        // What a reader of the file would get.
        let bytes = encode(&image, "jpeg", scene.truth.meta.jpeg_quality);
        image::load_from_memory(&bytes.expect("in-memory JPEG encoding"))
            .expect("decoding our own JPEG")
    } else {
        image
    };
    Sample {
        image,
        truth: scene.truth,
    }
}

pub fn render_scene(s: &Scene) -> DynamicImage {
    render(&s.world, &s.camera, &s.pose, s.modality, &s.post)
}
