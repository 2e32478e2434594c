//! The labelled test set for the row detector: random but reproducible
//! scenes of PV plants (and of ground beside them) seen by the downward
//! camera, each with its exact truth.
//!
//! It owns the scene distribution (resolutions, fields of view, altitudes,
//! attitudes, row geometry, looks, modalities, distractors) and the files
//! of a set on disk. Every sample is seeded on its own (ChaCha8 from the set
//! seed and its index), so any one can be regenerated alone.

use std::f64::consts::PI;
use std::io::Cursor;
use std::path::Path;

use anyhow::Context;
use image::codecs::jpeg::JpegEncoder;
use image::{DynamicImage, ImageFormat};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rowpilot_core::{CameraModel, Plant};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::{footprint, render, Modality, Palette, Pose, PostFx, RowTruth};
use crate::camera::{row_truths, ThermalOutput};
use crate::world::{
    convex_overlap, Distractor, Ellipse, Glare, GroundLine, GroundLook, Look, PanelLook, Rgb, Sun,
    ThermalLook, ValueNoise, World,
};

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

pub fn render_scene(s: &Scene) -> DynamicImage {
    render(&s.world, &s.camera, &s.pose, s.modality, &s.post)
}

fn encode(image: &DynamicImage, format: &str, quality: u8) -> anyhow::Result<Vec<u8>> {
    let mut out = Cursor::new(Vec::new());
    match format {
        "jpeg" => JpegEncoder::new_with_quality(&mut out, quality).encode_image(image)?,
        "tiff16" => image.write_to(&mut out, ImageFormat::Tiff)?,
        _ => image.write_to(&mut out, ImageFormat::Png)?,
    }
    Ok(out.into_inner())
}

fn rng_for(seed: u64, index: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&index.to_le_bytes());
    key[16..].copy_from_slice(b"rowpilot-testset");
    ChaCha8Rng::from_seed(key)
}

fn uni(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

fn unif(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

/// Draw the scene of sample `index` of set `seed`, without rendering it.
pub fn scene(seed: u64, index: u64) -> Scene {
    let mut rng = rng_for(seed, index);
    let negative = rng.random_bool(0.15);
    const SIZES: [((u32, u32), u32); 5] = [
        ((320, 240), 2),
        ((640, 480), 5),
        ((800, 600), 2),
        ((1024, 768), 1),
        ((1280, 960), 1),
    ];
    let total: u32 = SIZES.iter().map(|s| s.1).sum();
    let mut pick = rng.random_range(0..total);
    let (w, h) = SIZES
        .iter()
        .find(|s| {
            let hit = pick < s.1;
            pick = pick.saturating_sub(s.1);
            hit
        })
        .expect("weights cover the range")
        .0;
    let hfov = uni(&mut rng, 40.0, 75.0);
    let cam = CameraModel::from_hfov(w, h, hfov).expect("hfov range is valid");
    for _ in 0..1000 {
        if let Some(s) = try_scene(&mut rng, index, negative, &cam) {
            return s;
        }
    }
    unreachable!("no acceptable pose in 1000 plants: the distribution is broken")
}

fn try_scene(rng: &mut ChaCha8Rng, index: u64, negative: bool, cam: &CameraModel) -> Option<Scene> {
    let (wf, hf) = (cam.width as f64, cam.height as f64);
    let width = uni(rng, 1.5, 4.5);
    let pitch = width * uni(rng, 1.8, 3.0);
    let panel_h = uni(rng, 0.8, 2.0);
    let heading = uni(rng, 0.0, 360.0);
    let n_rows = rng.random_range(4..=24usize);
    let length = uni(rng, 40.0, 160.0);
    let plant = Plant::regular([0.0, 0.0], heading, n_rows, length, pitch, width, panel_h);
    let hd = heading.to_radians();
    let (along, right) = ([hd.cos(), hd.sin()], [-hd.sin(), hd.cos()]);

    // Altitude from the number of rows across the view, then lowered if
    // the rows would come out narrower than the detector can be asked for.
    let rows_across = uni(rng, 1.0, 5.0);
    let f = cam.focal_px;
    let mut above_panels = rows_across * pitch * f / wf;
    above_panels = above_panels.min(width * f / 13.0);
    let altitude = above_panels + panel_h;
    let fp_w = above_panels * wf / f;
    let fp_h = above_panels * hf / f;

    let yaw_rel = if rng.random_bool(0.9) {
        uni(rng, -30.0, 30.0)
    } else {
        uni(rng, -60.0, 60.0)
    };
    let reverse = if rng.random_bool(0.5) { 180.0 } else { 0.0 };
    let yaw = (heading + yaw_rel + reverse).to_radians();
    let sun = Sun {
        azimuth_rad: uni(rng, 0.0, 2.0 * PI),
        elevation_rad: uni(rng, 25.0, 70.0).to_radians(),
        shadow_gain: unif(rng, 0.35, 0.6),
    };
    let near_end = !negative && rng.random_bool(0.2);

    for _ in 0..30 {
        let roll = uni(rng, -6.0, 6.0).to_radians();
        let pitch_att = uni(rng, -6.0, 6.0).to_radians();
        let (a, c) = if negative {
            // Beside the plant, or beyond its ends, clear of it and of its
            // shadows.
            let diag = fp_w.hypot(fp_h);
            let clear = diag * uni(rng, 0.7, 2.0) + width + 6.0;
            let span = (n_rows - 1) as f64 * pitch;
            match rng.random_range(0..4) {
                0 => (uni(rng, -0.2, 1.2) * length, -clear),
                1 => (uni(rng, -0.2, 1.2) * length, span + clear),
                2 => (-clear, uni(rng, -0.2, 1.2) * span),
                _ => (length + clear, uni(rng, -0.2, 1.2) * span),
            }
        } else {
            let target = rng.random_range(0..n_rows) as f64;
            let lateral = target * pitch + uni(rng, -0.5, 0.5) * pitch;
            let a = if near_end {
                let inward = uni(rng, -0.05, 0.4) * fp_h;
                if rng.random_bool(0.5) {
                    inward
                } else {
                    length - inward
                }
            } else if length > 2.0 * fp_h {
                uni(rng, fp_h, length - fp_h)
            } else {
                length / 2.0
            };
            (a, lateral)
        };
        let n = a * along[0] + c * right[0];
        let e = a * along[1] + c * right[1];
        let pose = Pose {
            position_ned: Vector3::new(n, e, -altitude),
            roll,
            pitch: pitch_att,
            yaw,
        };
        let truths = row_truths(&plant, cam, &pose);
        let (rows, target, ambiguous) = select(&truths, wf, hf);
        if negative {
            let Some(view) = footprint(cam, &pose, -panel_h) else {
                continue;
            };
            let ground = footprint(cam, &pose, 0.0)?;
            let s = sun.towards_sun(panel_h);
            let clear = World::new(plant.clone(), Look::default())
                .expect("regular plants are valid")
                .frames()
                .iter()
                .all(|fr| {
                    !convex_overlap(&view, &fr.corners([0.0, 0.0]), 0.5)
                        && !convex_overlap(&ground, &fr.corners([-s[0], -s[1]]), 0.5)
                });
            if !clear || truths.iter().any(|(_, t)| t.visible_len_px > 0.0) {
                continue;
            }
        } else {
            match target {
                Some(t) if rows[t].width_px >= 12.0 => {}
                _ => continue,
            }
            if near_end && !rows[target?].end_in_view {
                continue;
            }
        }
        let centre = [n, e];
        let ctx = Ctx {
            centre,
            heading_rad: hd,
            fp: fp_w.max(fp_h),
            negative,
            near_end: near_end.then(|| {
                // The end in view: the one nearer the camera.
                if a < length / 2.0 {
                    ([0.0, 0.0], -1.0)
                } else {
                    ([length * along[0], length * along[1]], 1.0)
                }
            }),
            along,
            right,
            span: (n_rows - 1) as f64 * pitch,
        };
        return Some(finish(
            rng,
            index,
            cam,
            plant,
            pose,
            sun,
            &ctx,
            rows,
            target,
            ambiguous,
            SceneNumbers {
                altitude,
                yaw_rel,
                width,
                pitch,
                panel_h,
                n_rows,
            },
        ));
    }
    None
}

/// Rows kept in the truth, the target among them, and ambiguity.
fn select(truths: &[(usize, RowTruth)], w: f64, h: f64) -> (Vec<RowTruth>, Option<usize>, bool) {
    let rows: Vec<RowTruth> = truths
        .iter()
        .filter(|(_, t)| t.visible_len_px >= 0.2 * h)
        .map(|(_, t)| t.clone())
        .collect();
    let mut eligible: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i].visible_len_px >= 0.4 * h)
        .collect();
    eligible.sort_by(|&a, &b| {
        rows[a]
            .centre_distance_px
            .total_cmp(&rows[b].centre_distance_px)
    });
    let target = eligible.first().copied();
    let ambiguous = eligible.len() >= 2
        && rows[eligible[1]].centre_distance_px - rows[eligible[0]].centre_distance_px < 0.02 * w;
    (rows, target, ambiguous)
}

/// Where the view is, for placing distractors and glare in it.
struct Ctx {
    centre: [f64; 2],
    heading_rad: f64,
    fp: f64,
    negative: bool,
    /// The row end in view and the outward sense along the rows.
    near_end: Option<([f64; 2], f64)>,
    along: [f64; 2],
    right: [f64; 2],
    span: f64,
}

struct SceneNumbers {
    altitude: f64,
    yaw_rel: f64,
    width: f64,
    pitch: f64,
    panel_h: f64,
    n_rows: usize,
}

#[allow(clippy::too_many_arguments)]
fn finish(
    rng: &mut ChaCha8Rng,
    index: u64,
    cam: &CameraModel,
    plant: Plant,
    pose: Pose,
    sun: Sun,
    ctx: &Ctx,
    rows: Vec<RowTruth>,
    target: Option<usize>,
    ambiguous: bool,
    k: SceneNumbers,
) -> Scene {
    let u = rng.random::<f64>();
    let (modality, name) = if u < 0.55 {
        (Modality::Rgb, "rgb")
    } else if u < 0.72 {
        (
            Modality::Thermal(ThermalOutput::Palette(Palette::Ironbow)),
            "thermal-ironbow",
        )
    } else if u < 0.80 {
        (
            Modality::Thermal(ThermalOutput::Gray8 { black_hot: false }),
            "thermal-gray8",
        )
    } else if u < 0.87 {
        (
            Modality::Thermal(ThermalOutput::Gray8 { black_hot: true }),
            "thermal-gray8-blackhot",
        )
    } else {
        (Modality::Thermal(ThermalOutput::Raw16), "thermal-raw16")
    };
    let file_format = match modality {
        Modality::Rgb if rng.random_bool(0.2) => "jpeg",
        Modality::Thermal(ThermalOutput::Raw16) if rng.random_bool(0.25) => "tiff16",
        Modality::Thermal(ThermalOutput::Raw16) => "png16",
        _ => "png",
    };

    let panels = draw_panels(rng);
    let ground = draw_ground(rng);
    let thermal = draw_thermal(rng);
    let mut glare = Vec::new();
    if modality == Modality::Rgb && !ctx.negative && rng.random_bool(0.5) {
        for _ in 0..rng.random_range(1..=3) {
            glare.push(Glare {
                shape: Ellipse {
                    axes: GroundLine::new(near(rng, ctx, 0.4), uni(rng, 0.0, PI)),
                    semi_m: [uni(rng, 0.6, 3.0), uni(rng, 0.3, 1.5)],
                },
                peak: unif(rng, 40.0, 170.0),
            });
        }
    }
    let distractors = draw_distractors(rng, ctx);

    let polarity_bright = match modality {
        Modality::Rgb => rgb_rows_bright(&panels, &ground),
        Modality::Thermal(out) => {
            let hot = thermal.panel_c > thermal.ground_c;
            let hot_bright = match out {
                ThermalOutput::Palette(p) => p.hot_is_bright(),
                ThermalOutput::Gray8 { black_hot } => !black_hot,
                ThermalOutput::Raw16 => true,
            };
            hot == hot_bright
        }
    };
    let mut kinds: Vec<String> = distractors.iter().map(|d| d.kind().to_string()).collect();
    if !glare.is_empty() {
        kinds.push("glare".into());
    }
    kinds.sort();
    kinds.dedup();

    let post = PostFx {
        gradient_amp: unif(rng, 0.0, 0.3),
        gradient_dir_rad: unif(rng, 0.0, std::f32::consts::TAU),
        vignetting: unif(rng, 0.0, 0.3),
        blur_sigma: unif(rng, 0.4, 1.2),
        noise_sigma: unif(rng, 1.0, 6.0),
        noise_seed: rng.random(),
    };
    let look = Look {
        seed: rng.random(),
        panels,
        ground,
        sun,
        glare,
        distractors,
        thermal,
    };
    let row_end_in_view = target.is_some_and(|t| rows[t].end_in_view);
    let meta = SampleMeta {
        altitude_m: k.altitude,
        hfov_deg: cam.hfov_deg(),
        roll_deg: pose.roll.to_degrees(),
        pitch_deg: pose.pitch.to_degrees(),
        yaw_rel_row_deg: rowpilot_core::midline::normalise_angle_deg(k.yaw_rel),
        modality: name.into(),
        file_format: file_format.into(),
        jpeg_quality: 90,
        blur_sigma: post.blur_sigma as f64,
        noise_sigma: post.noise_sigma as f64,
        gradient_amp: post.gradient_amp as f64,
        vignetting: post.vignetting as f64,
        rows_in_plant: k.n_rows,
        row_width_m: k.width,
        row_pitch_m: k.pitch,
        panel_height_m: k.panel_h,
        sun_elevation_deg: sun.elevation_rad.to_degrees(),
        row_end_in_view,
        polarity: if polarity_bright {
            "bright-rows"
        } else {
            "dark-rows"
        }
        .into(),
        distractors: kinds,
    };
    let mut scene = Scene {
        world: World::new(plant, look).expect("regular plants are valid"),
        camera: *cam,
        pose,
        modality,
        post,
        truth: FrameTruth {
            index,
            width: cam.width,
            height: cam.height,
            rows,
            target,
            ambiguous,
            meta,
        },
    };
    realism(rng, &mut scene);
    scene
}

/// Whether panels come out brighter than the ground in an RGB frame.
fn rgb_rows_bright(panels: &PanelLook, ground: &GroundLook) -> bool {
    let luma = |c: Rgb| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
    let frame_frac = (2.0 * panels.frame_width_m / panels.module_along_m) as f32;
    let panel = luma(panels.cell_rgb) * (1.0 - frame_frac) + luma(panels.frame_rgb) * frame_frac;
    let soil = 0.5 * (luma(ground.colours[0]) + luma(ground.colours[1]));
    panel > soil
}

/// What real cameras add to the scene drawn above: the palette the pilot
/// chose, JPEG files at the camera's quality, blue-violet polycrystalline
/// panels. Drawn last, from the sample's own stream, so that everything
/// drawn before is the same whatever is added here.
fn realism(rng: &mut ChaCha8Rng, s: &mut Scene) {
    let meta = &mut s.truth.meta;
    match s.modality {
        Modality::Thermal(ThermalOutput::Palette(_)) => {
            // Ironbow is the most common default; the others as chosen.
            const PICK: [Palette; 5] = [
                Palette::Ironbow,
                Palette::Rainbow,
                Palette::Plasma,
                Palette::Inferno,
                Palette::Magma,
            ];
            let p = if rng.random_bool(0.4) {
                Palette::Ironbow
            } else {
                PICK[rng.random_range(1..PICK.len())]
            };
            s.modality = Modality::Thermal(ThermalOutput::Palette(p));
            meta.modality = format!("thermal-{}", p.name());
            // Thermal cameras save pseudo-colour frames as JPEG.
            if rng.random_bool(0.6) {
                meta.file_format = "jpeg".into();
                meta.jpeg_quality = rng.random_range(75..=95);
            }
        }
        Modality::Rgb => {
            if meta.file_format == "jpeg" {
                meta.jpeg_quality = rng.random_range(70..=95);
            }
            if rng.random_bool(0.3) {
                // Polycrystalline cells: blue-violet, lighter than mono.
                let panels = &mut s.world.look.panels;
                panels.cell_rgb = [
                    unif(rng, 45.0, 75.0),
                    unif(rng, 50.0, 80.0),
                    unif(rng, 110.0, 160.0),
                ];
                let look = &s.world.look;
                meta.polarity = if rgb_rows_bright(&look.panels, &look.ground) {
                    "bright-rows"
                } else {
                    "dark-rows"
                }
                .into();
            }
        }
        _ => {}
    }
}

/// A point near the view centre, within `frac` of the footprint.
fn near(rng: &mut ChaCha8Rng, ctx: &Ctx, frac: f64) -> [f64; 2] {
    [
        ctx.centre[0] + uni(rng, -frac, frac) * ctx.fp,
        ctx.centre[1] + uni(rng, -frac, frac) * ctx.fp,
    ]
}

fn jitter(rng: &mut ChaCha8Rng, c: Rgb, rel: f32) -> Rgb {
    let k = unif(rng, 1.0 - rel, 1.0 + rel);
    [
        c[0] * k * unif(rng, 0.95, 1.05),
        c[1] * k * unif(rng, 0.95, 1.05),
        c[2] * k * unif(rng, 0.95, 1.05),
    ]
}

fn draw_panels(rng: &mut ChaCha8Rng) -> PanelLook {
    let cell_rgb = if rng.random_bool(0.6) {
        [
            unif(rng, 20.0, 38.0),
            unif(rng, 30.0, 52.0),
            unif(rng, 65.0, 110.0),
        ]
    } else {
        let g = unif(rng, 14.0, 26.0);
        [g, g + unif(rng, 0.0, 4.0), g + unif(rng, 4.0, 14.0)]
    };
    let frame_rgb = if rng.random_bool(0.7) {
        let g = unif(rng, 150.0, 205.0);
        [g, g + 2.0, g + 5.0]
    } else {
        let g = unif(rng, 22.0, 40.0);
        [g; 3]
    };
    let line = unif(rng, 18.0, 40.0);
    PanelLook {
        module_along_m: uni(rng, 0.98, 1.13),
        module_across_m: uni(rng, 1.65, 2.2),
        frame_width_m: uni(rng, 0.03, 0.04),
        cell_m: uni(rng, 0.155, 0.166),
        cell_line_m: uni(rng, 0.008, 0.015),
        cell_line_rgb: [line, line, line * 1.1],
        cell_rgb,
        module_variation: unif(rng, 0.03, 0.09),
        frame_rgb,
    }
}

fn draw_ground(rng: &mut ChaCha8Rng) -> GroundLook {
    const COVERS: [Rgb; 6] = [
        [78.0, 104.0, 48.0],   // green grass
        [138.0, 128.0, 82.0],  // dry grass
        [112.0, 88.0, 64.0],   // soil
        [152.0, 147.0, 136.0], // gravel
        [72.0, 62.0, 50.0],    // dark soil
        [168.0, 150.0, 110.0], // sand
    ];
    let mut pick = || {
        let c = COVERS[rng.random_range(0..COVERS.len())];
        jitter(rng, c, 0.12)
    };
    let colours = [pick(), pick(), pick()];
    GroundLook {
        colours,
        patches: ValueNoise::new(rng.random(), uni(rng, 5.0, 20.0), 2),
        spots: ValueNoise::new(rng.random(), uni(rng, 2.0, 8.0), 1),
        detail: ValueNoise::new(rng.random(), uni(rng, 0.3, 1.2), 3),
        detail_gain: unif(rng, 0.15, 0.45),
    }
}

fn draw_thermal(rng: &mut ChaCha8Rng) -> ThermalLook {
    // Reverse polarity (panels colder than the ground) happens at dawn,
    // under clouds, or with panels radiating to a clear sky.
    let (panel_c, ground_c) = if rng.random_bool(0.3) {
        let g = unif(rng, 25.0, 40.0);
        (g - unif(rng, 4.0, 10.0), g)
    } else {
        let p = unif(rng, 35.0, 60.0);
        (p, unif(rng, 15.0, (p - 5.0).min(40.0)))
    };
    ThermalLook {
        panel_c,
        module_variation_c: unif(rng, 0.5, 2.0),
        frame_delta_c: unif(rng, -5.0, -1.0),
        hot_cell_prob: if rng.random_bool(0.5) {
            uni(rng, 0.0005, 0.004)
        } else {
            0.0
        },
        hot_cell_delta_c: unif(rng, 5.0, 20.0),
        hot_module_prob: if rng.random_bool(0.3) {
            uni(rng, 0.005, 0.03)
        } else {
            0.0
        },
        hot_module_delta_c: unif(rng, 3.0, 8.0),
        ground_c,
        ground_variation_c: unif(rng, 1.0, 4.0),
        shadow_delta_c: unif(rng, -8.0, -3.0),
    }
}

fn draw_distractors(rng: &mut ChaCha8Rng, ctx: &Ctx) -> Vec<Distractor> {
    let mut out = Vec::new();
    let p = |pos: f64, neg: f64| if ctx.negative { neg } else { pos };
    let road_rgb = |rng: &mut ChaCha8Rng| {
        if rng.random_bool(0.7) {
            jitter(rng, [165.0, 158.0, 145.0], 0.1) // gravel
        } else {
            jitter(rng, [70.0, 70.0, 72.0], 0.15) // asphalt
        }
    };
    // A heading crossing the rows at some angle, or any heading at all.
    let crossing = |rng: &mut ChaCha8Rng| {
        if rng.random_bool(0.5) {
            ctx.heading_rad
                + uni(rng, 20.0, 90.0).to_radians() * if rng.random_bool(0.5) { 1.0 } else { -1.0 }
        } else {
            uni(rng, 0.0, PI)
        }
    };
    if rng.random_bool(p(0.3, 0.6)) {
        let heading = crossing(rng);
        out.push(Distractor::Road {
            line: GroundLine::new(near(rng, ctx, 0.4), heading),
            width_m: uni(rng, 2.5, 6.0),
            rgb: road_rgb(rng),
            temp_delta_c: unif(rng, 2.0, 8.0),
        });
    }
    if let Some((end, sense)) = ctx.near_end {
        if rng.random_bool(0.5) {
            // The service road along the end of the rows.
            let d = uni(rng, 3.0, 8.0) * sense;
            let mid = ctx.span / 2.0;
            let through = [
                end[0] + ctx.along[0] * d + ctx.right[0] * mid,
                end[1] + ctx.along[1] * d + ctx.right[1] * mid,
            ];
            out.push(Distractor::Road {
                line: GroundLine::new(through, ctx.heading_rad + PI / 2.0),
                width_m: uni(rng, 3.0, 5.0),
                rgb: road_rgb(rng),
                temp_delta_c: unif(rng, 2.0, 8.0),
            });
        }
    }
    if rng.random_bool(p(0.15, 0.3)) {
        let heading = crossing(rng);
        out.push(Distractor::Track {
            line: GroundLine::new(near(rng, ctx, 0.4), heading),
            gauge_m: uni(rng, 1.5, 1.9),
            rut_m: uni(rng, 0.25, 0.5),
            rgb: jitter(rng, [118.0, 96.0, 72.0], 0.12),
            temp_delta_c: unif(rng, -1.0, 3.0),
        });
    }
    if rng.random_bool(p(0.2, 0.5)) {
        let heading = crossing(rng);
        let g = unif(rng, 25.0, 55.0);
        out.push(Distractor::Fence {
            line: GroundLine::new(near(rng, ctx, 0.4), heading),
            wire_m: uni(rng, 0.04, 0.09),
            post_m: uni(rng, 0.1, 0.16),
            post_spacing_m: uni(rng, 2.5, 4.0),
            rgb: [g, g, g],
        });
    }
    if rng.random_bool(p(0.15, 0.6)) {
        for _ in 0..rng.random_range(1..=if ctx.negative { 6 } else { 3 }) {
            out.push(Distractor::Blob {
                shape: Ellipse {
                    axes: GroundLine::new(near(rng, ctx, 0.5), uni(rng, 0.0, PI)),
                    semi_m: [uni(rng, 1.0, 4.5), uni(rng, 0.8, 3.0)],
                },
                gain: unif(rng, 0.35, 0.6),
                rgb: None,
                temp_delta_c: unif(rng, -6.0, -2.0),
            });
        }
    }
    if rng.random_bool(p(0.08, 0.3)) {
        for _ in 0..rng.random_range(1..=4) {
            out.push(Distractor::Blob {
                shape: Ellipse {
                    axes: GroundLine::new(near(rng, ctx, 0.5), uni(rng, 0.0, PI)),
                    semi_m: [uni(rng, 0.6, 2.0), uni(rng, 0.5, 1.8)],
                },
                gain: 1.0,
                rgb: Some(jitter(rng, [48.0, 70.0, 34.0], 0.15)),
                temp_delta_c: unif(rng, -4.0, -1.0),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_independent_per_index() {
        let a = scene(7, 3);
        let b = scene(7, 3);
        assert_eq!(a.truth, b.truth);
        assert_ne!(scene(7, 4).truth, a.truth);
        assert_ne!(scene(8, 3).truth, a.truth);
    }

    #[test]
    fn targets_are_eligible_and_nearest() {
        for i in 0..60 {
            let t = scene(11, i).truth;
            let h = t.height as f64;
            assert!(t.rows.iter().all(|r| r.visible_len_px >= 0.2 * h));
            if let Some(k) = t.target {
                let d = t.rows[k].centre_distance_px;
                assert!(t.rows[k].visible_len_px >= 0.4 * h);
                assert!(t.rows[k].width_px >= 12.0);
                for r in t.rows.iter().filter(|r| r.visible_len_px >= 0.4 * h) {
                    assert!(r.centre_distance_px >= d);
                }
            } else {
                assert!(t.rows.is_empty());
            }
        }
    }
}
