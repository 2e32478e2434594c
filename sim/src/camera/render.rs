//! The ray-casting renderer and its image-space post-processing.
//!
//! Each pixel casts four rays (2x2 sub-pixel grid around its centre, which
//! is at (i + 0.5, j + 0.5)) through `CameraModel::ray`, rotated into NED,
//! into the world. The row truth is sub-pixel, so edges must be
//! anti-aliased. Then, in image space: an illumination ramp and vignetting,
//! optical blur, sensor noise, and the output encoding (RGB, or thermal
//! through a palette, as 8-bit gray or as 16-bit radiometric counts).
//!
//! Rows of the image are split across threads; every pixel and every noise
//! row is a pure function of the inputs, so the bytes are deterministic.

use image::{DynamicImage, GrayImage, ImageBuffer, Luma, RgbImage};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rowpilot_core::CameraModel;

use super::{footprint, Palette, Pose};
use crate::world::{Subset, World};

/// How thermal frames are delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThermalOutput {
    /// 8-bit RGB through a false-colour palette.
    Palette(Palette),
    /// 8-bit gray, white-hot (or black-hot when `black_hot`).
    Gray8 { black_hot: bool },
    /// 16-bit gray, raw radiometric counts: kelvin x 100, truncated.
    Raw16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Modality {
    Rgb,
    Thermal(ThermalOutput),
}

/// Image-space effects, applied after ray casting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PostFx {
    /// Half the swing of the linear illumination ramp: gain runs from
    /// 1 - amp to 1 + amp across the image.
    pub gradient_amp: f32,
    /// Direction of the ramp in the image, radians from image-x.
    pub gradient_dir_rad: f32,
    /// Gain lost at the corners (cos^4-like falloff, approximated as r^2).
    pub vignetting: f32,
    /// Gaussian blur sigma, pixels (0 = none).
    pub blur_sigma: f32,
    /// Sensor noise sigma on the 0..255 scale (0 = none).
    pub noise_sigma: f32,
    pub noise_seed: u64,
}

impl PostFx {
    /// No effects at all: the ideal anti-aliased image.
    pub fn none() -> Self {
        Self {
            gradient_amp: 0.0,
            gradient_dir_rad: 0.0,
            vignetting: 0.0,
            blur_sigma: 0.0,
            noise_sigma: 0.0,
            noise_seed: 0,
        }
    }
}

/// What a thermal ramp of gain `g` does to a temperature: non-uniformity of
/// a microbolometer reads as an offset, not a gain.
const THERMAL_RAMP_C_PER_GAIN: f32 = 8.0;
/// Colour of the sky, for rays that never reach the ground.
const SKY_RGB: [f32; 3] = [200.0, 210.0, 230.0];
const SKY_C: f32 = -20.0;

/// Render the world as seen from `pose`.
pub fn render(
    world: &World,
    cam: &CameraModel,
    pose: &Pose,
    modality: Modality,
    post: &PostFx,
) -> DynamicImage {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let channels = if modality == Modality::Rgb { 3 } else { 1 };
    let mut buf = vec![0.0f32; w * h * channels];
    cast(world, cam, pose, channels, &mut buf);
    ramp_and_vignette(&mut buf, w, h, channels, modality, post);
    if post.blur_sigma > 0.0 {
        blur(&mut buf, w, h, channels, post.blur_sigma);
    }
    encode(&buf, w, h, modality, post)
}

/// Ray casting: one value per pixel and channel (0..255 RGB, or degrees C).
fn cast(world: &World, cam: &CameraModel, pose: &Pose, channels: usize, buf: &mut [f32]) {
    let w = cam.width as usize;
    let m = pose.camera_to_ned();
    let o = pose.position_ned;
    // Generous margins: culling must never drop a row that a ray can hit.
    let panels = world.rows_in(|hp| footprint(cam, pose, -hp), 1.0);
    let shadows = world.shadows_in(footprint(cam, pose, 0.0), 1.0);
    let rows = Subset {
        panels: &panels,
        shadows: &shadows,
    };
    let max_h = world
        .frames()
        .iter()
        .map(|f| f.panel_height_m)
        .fold(0.0, f64::max);
    // Side of the patch a sub-sample stands for (half a pixel), at the
    // panels, looking straight down: shading box-filters detail over it.
    let footprint_m = ((-o.z - max_h).max(0.1) / cam.focal_px) * 0.5;
    const SUB: [(f64, f64); 4] = [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)];
    // Without distortion the NED ray is affine in (u, v): skip the
    // per-sample matrix product.
    let linear = cam.distortion.k1 == 0.0 && cam.distortion.k2 == 0.0;
    let d0 = m * cam.ray(0.0, 0.0);
    let (du_ned, dv_ned) = (m.column(0) / cam.focal_px, m.column(1) / cam.focal_px);
    par_rows(buf, w * channels, |j, line| {
        for i in 0..w {
            let mut acc = [0.0f32; 3];
            let mut tex = None;
            for (du, dv) in SUB {
                let (u, v) = (i as f64 + du, j as f64 + dv);
                let d: Vector3<f64> = if linear {
                    d0 + du_ned * u + dv_ned * v
                } else {
                    m * cam.ray(u, v)
                };
                let Some(hit) = world.trace(&o, &d, rows.panels) else {
                    if channels == 3 {
                        for (a, s) in acc.iter_mut().zip(SKY_RGB) {
                            *a += s;
                        }
                    } else {
                        acc[0] += SKY_C;
                    }
                    continue;
                };
                let tex = tex.get_or_insert_with(|| world.ground_tex(hit.n, hit.e));
                if channels == 3 {
                    let c = world.radiance_in(&hit, tex, footprint_m, rows);
                    for (a, s) in acc.iter_mut().zip(c) {
                        *a += s;
                    }
                } else {
                    acc[0] += world.temperature_in(&hit, tex, footprint_m, rows);
                }
            }
            for (k, a) in acc.iter().take(channels).enumerate() {
                line[i * channels + k] = a * 0.25;
            }
        }
    });
}

fn ramp_and_vignette(
    buf: &mut [f32],
    w: usize,
    h: usize,
    channels: usize,
    modality: Modality,
    post: &PostFx,
) {
    if post.gradient_amp == 0.0 && post.vignetting == 0.0 {
        return;
    }
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let half_diag = cx.hypot(cy);
    let (gc, gs) = (post.gradient_dir_rad.cos(), post.gradient_dir_rad.sin());
    par_rows(buf, w * channels, |j, line| {
        let y = j as f32 + 0.5 - cy;
        for i in 0..w {
            let x = i as f32 + 0.5 - cx;
            let ramp = post.gradient_amp * (x * gc + y * gs) / half_diag;
            let r2 = (x * x + y * y) / (half_diag * half_diag);
            let gain = (1.0 + ramp) * (1.0 - post.vignetting * r2);
            let px = &mut line[i * channels..(i + 1) * channels];
            if modality == Modality::Rgb {
                px.iter_mut().for_each(|v| *v *= gain);
            } else {
                px[0] += (gain - 1.0) * THERMAL_RAMP_C_PER_GAIN;
            }
        }
    });
}

/// Separable Gaussian blur, clamping at the borders.
fn blur(buf: &mut [f32], w: usize, h: usize, channels: usize, sigma: f32) {
    let r = (3.0 * sigma).ceil() as isize;
    let mut k: Vec<f32> = (-r..=r)
        .map(|x| (-(x * x) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    let src = buf.to_vec();
    let ru = r as usize;
    par_rows(buf, w * channels, |j, line| {
        // Pad the row by edge replication once, then accumulate whole-row
        // shifted copies: no per-tap clamping, and the inner loop vectorises.
        let row = &src[j * w * channels..(j + 1) * w * channels];
        let mut padded = Vec::with_capacity((w + 2 * ru) * channels);
        for _ in 0..ru {
            padded.extend_from_slice(&row[..channels]);
        }
        padded.extend_from_slice(row);
        for _ in 0..ru {
            padded.extend_from_slice(&row[(w - 1) * channels..]);
        }
        line.fill(0.0);
        for (t, kv) in k.iter().enumerate() {
            let shifted = &padded[t * channels..t * channels + w * channels];
            line.iter_mut().zip(shifted).for_each(|(o, s)| *o += kv * s);
        }
    });
    let src = buf.to_vec();
    par_rows(buf, w * channels, |j, line| {
        for (t, kv) in k.iter().enumerate() {
            let y = (j as isize + t as isize - r).clamp(0, h as isize - 1) as usize;
            let row = &src[y * w * channels..(y + 1) * w * channels];
            if t == 0 {
                line.iter_mut().zip(row).for_each(|(o, s)| *o = kv * s);
            } else {
                line.iter_mut().zip(row).for_each(|(o, s)| *o += kv * s);
            }
        }
    });
}

/// Noise and output encoding. Thermal 8-bit frames go through an automatic
/// gain control like a real camera's: the 1st..99th percentile of the
/// frame's temperatures spans the output range.
fn encode(buf: &[f32], w: usize, h: usize, modality: Modality, post: &PostFx) -> DynamicImage {
    let sigma = post.noise_sigma;
    let noisy = |j: usize, line: &mut [f32]| {
        if sigma > 0.0 {
            let mut rng = ChaCha8Rng::seed_from_u64(
                post.noise_seed ^ (j as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
            );
            for v in line.iter_mut() {
                *v += sigma * gaussian(&mut rng);
            }
        }
    };
    match modality {
        Modality::Rgb => {
            let mut out = buf.to_vec();
            par_rows(&mut out, w * 3, noisy);
            let bytes = out
                .iter()
                .map(|v| v.round().clamp(0.0, 255.0) as u8)
                .collect();
            DynamicImage::ImageRgb8(RgbImage::from_raw(w as u32, h as u32, bytes).expect("size"))
        }
        Modality::Thermal(kind) => {
            let (lo, hi) = agc(buf);
            let mut level: Vec<f32> = buf.iter().map(|t| (t - lo) / (hi - lo) * 255.0).collect();
            par_rows(&mut level, w, noisy);
            match kind {
                ThermalOutput::Raw16 => {
                    // Noise was added on the AGC scale: convert it back so
                    // the raw frame has the same noise-equivalent contrast.
                    let counts = level
                        .iter()
                        .map(|l| {
                            let t = lo + l / 255.0 * (hi - lo);
                            ((t + 273.15) * 100.0).clamp(0.0, 65535.0) as u16
                        })
                        .collect();
                    DynamicImage::ImageLuma16(
                        ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(w as u32, h as u32, counts)
                            .expect("size"),
                    )
                }
                ThermalOutput::Gray8 { black_hot } => {
                    let p = if black_hot {
                        Palette::BlackHot
                    } else {
                        Palette::WhiteHot
                    };
                    let bytes = level
                        .iter()
                        .map(|l| p.colour(l / 255.0)[0].round() as u8)
                        .collect();
                    DynamicImage::ImageLuma8(
                        GrayImage::from_raw(w as u32, h as u32, bytes).expect("size"),
                    )
                }
                ThermalOutput::Palette(p) => {
                    let bytes = level
                        .iter()
                        .flat_map(|l| p.colour(l / 255.0).map(|c| c.round() as u8))
                        .collect();
                    DynamicImage::ImageRgb8(
                        RgbImage::from_raw(w as u32, h as u32, bytes).expect("size"),
                    )
                }
            }
        }
    }
}

/// The temperature span the automatic gain control maps to 0..255.
fn agc(temps: &[f32]) -> (f32, f32) {
    let step = (temps.len() / 20_000).max(1);
    let mut s: Vec<f32> = temps.iter().step_by(step).copied().collect();
    s.sort_by(f32::total_cmp);
    let (lo, hi) = (s[s.len() / 100], s[(s.len() * 99) / 100]);
    // A nearly uniform scene must not turn into amplified noise.
    let mid = (lo + hi) / 2.0;
    let half = ((hi - lo) / 2.0).max(1.5);
    // Headroom so hot cells are not all clipped.
    (mid - half * 1.1, mid + half * 1.1)
}

/// Approximately standard normal deviate: the sum of four 16-bit uniforms
/// (Irwin-Hall), rescaled. One generator call per pixel instead of a
/// logarithm and a cosine; the tails stop at 3.5 sigma, which sensor noise
/// does not miss.
#[inline]
fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let r: u64 = rng.random();
    let s: u32 = (0..4).map(|k| ((r >> (16 * k)) & 0xffff) as u32).sum();
    // Mean 2 x 65535, variance 4/12 in units of 65536.
    (s as f32 / 65536.0 - 2.0) * 3f32.sqrt()
}

/// Run `f(row_index, row)` over the rows of `buf`, split across threads.
fn par_rows<T: Send>(buf: &mut [T], row_len: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    let rows = buf.len() / row_len;
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, 8)
        .min(rows.max(1));
    if threads == 1 {
        for (j, line) in buf.chunks_mut(row_len).enumerate() {
            f(j, line);
        }
        return;
    }
    // Small bands handed out on demand: the cost per image row varies a
    // lot (panels, ground, sky), so fixed halves would leave a core idle.
    const BAND: usize = 8;
    let queue = std::sync::Mutex::new(buf.chunks_mut(BAND * row_len).enumerate());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let next = queue.lock().expect("no panics while holding").next();
                let Some((c, chunk)) = next else { break };
                for (k, line) in chunk.chunks_mut(row_len).enumerate() {
                    f(c * BAND + k, line);
                }
            });
        }
    });
}
