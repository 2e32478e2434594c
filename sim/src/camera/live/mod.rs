//! The live renderer: the SITL camera feed's fast path, RGB only.
//!
//! It owns everything that makes a live frame cheap, kept across frames:
//! a cache of ground-texture tiles, the box-filter tables of the module
//! frames and cell lines, a table of sensor noise and the row buffers. It
//! draws the same world as [`super::render`] (the test set's renderer,
//! which stays untouched: its bytes are what the detector's accuracy was
//! measured on) but trades its exactness for speed:
//!
//! - one sample per pixel instead of a 2x2 grid; edges are still
//!   anti-aliased, analytically: each image row is intersected with every
//!   panel rectangle and shadow parallelogram in view (the ground and panel
//!   planes map to an image row projectively, so a convex polygon is one
//!   interval of the row), at two sub-rows, and edge pixels blend by the
//!   covered fraction;
//! - the ground texture is sampled bilinearly from tiles of
//!   [`TEXEL_M`] texels (the finest noise octave is 15 cm, so this is
//!   visually the same), built once per tile and reused while in view;
//! - module frames and cell lines are box-filtered through 1-D tables per
//!   pixel footprint instead of per-sample interval arithmetic;
//! - sensor noise is read from a fixed table of normal deviates at a
//!   per-row offset hashed from the frame's noise seed, instead of a
//!   ChaCha stream per row; no optical blur (the feed never blurs);
//! - one thread: the SITL machine shares its cores with the agent.
//!
//! Distractors (roads, bushes...) fall back to the world's own shading of
//! the ground, pixel by pixel; a camera with lens distortion (rays no longer
//! affine in the column, so no spans) falls back to the full renderer, slow
//! but right (the scenarios' cameras have none). Thermal frames are the
//! full renderer's only: the feed publishes RGB and its luma.
//!
//! The ground's tile cache and shading are `ground`, the panels' coverage
//! tables and colour `panels`, and the intersection of an image row with a
//! panel or shadow `spans`; this module paints a frame from them.

mod ground;
mod panels;
mod spans;

use std::collections::HashMap;

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rowpilot_core::CameraModel;

use super::{footprint, render, Modality, Pose, PostFx};
use crate::world::noise::mix64;
use crate::world::World;
use ground::{GroundCtx, Tile, Window};
use panels::AxisLut;
use spans::{lin, pixels, shifted_start, span, Lin, RowRay, Span};

pub use ground::TEXEL_M;

/// Length of the sensor-noise table (normal deviates).
const NOISE_LEN: usize = 1 << 16;

/// The live renderer of one world and camera. Reuse it across frames.
pub struct LiveRenderer {
    world: World,
    cam: CameraModel,
    tiles: Vec<Tile>,
    tile_of: HashMap<(i64, i64), u32>,
    window: Window,
    /// Footprint key of the tables below.
    lut_key: Option<i64>,
    along_lut: Option<AxisLut>,
    /// Across tables per distinct module width, and each row's table.
    across_luts: Vec<AxisLut>,
    row_lut: Vec<usize>,
    noise: Vec<f32>,
    /// Illumination ramp x vignetting per pixel, for the `PostFx` in the key.
    gain_key: Option<[u32; 3]>,
    gain: Vec<f32>,
    line: Vec<[f32; 3]>,
    cover: Vec<f32>,
    shadow: Vec<f32>,
}

impl LiveRenderer {
    pub fn new(world: World, cam: CameraModel) -> Self {
        // Standard normal deviates (Box-Muller), fixed: the per-frame
        // variation comes from where each row starts reading.
        let mut rng = ChaCha8Rng::seed_from_u64(0x5e_a5_0e);
        let noise = (0..NOISE_LEN)
            .map(|_| {
                let u1: f64 = rng.random::<f64>().max(1e-12);
                let u2: f64 = rng.random();
                ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
            })
            .collect();
        let mut widths: Vec<f64> = Vec::new();
        let row_lut = world
            .frames()
            .iter()
            .map(|f| {
                let k = widths.iter().position(|&w| w == f.module_across_m);
                k.unwrap_or_else(|| {
                    widths.push(f.module_across_m);
                    widths.len() - 1
                })
            })
            .collect();
        let w = cam.width as usize;
        Self {
            world,
            cam,
            tiles: Vec::new(),
            tile_of: HashMap::new(),
            window: Window::default(),
            lut_key: None,
            along_lut: None,
            across_luts: Vec::new(),
            row_lut,
            noise,
            gain_key: None,
            gain: Vec::new(),
            line: vec![[0.0; 3]; w],
            cover: vec![0.0; w],
            shadow: vec![0.0; w],
        }
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn camera(&self) -> &CameraModel {
        &self.cam
    }

    /// The frame seen from `pose` as an image.
    pub fn render(&mut self, pose: &Pose, post: &PostFx) -> RgbImage {
        let mut bytes = Vec::new();
        self.render_rgb_into(pose, post, &mut bytes);
        RgbImage::from_raw(self.cam.width, self.cam.height, bytes).expect("size")
    }

    /// The frame seen from `pose` as packed RGB8 bytes into `out` (resized).
    /// The illumination ramp, vignetting and noise of `post` are applied;
    /// its blur is not (the live path never blurs).
    pub fn render_rgb_into(&mut self, pose: &Pose, post: &PostFx, out: &mut Vec<u8>) {
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        out.clear();
        let d = self.cam.distortion;
        if d.k1 != 0.0 || d.k2 != 0.0 {
            // Rays are no longer affine in the column: no spans. Correct,
            // slow, and unused by the scenarios' distortion-free cameras.
            let img = render(&self.world, &self.cam, pose, Modality::Rgb, post);
            out.extend_from_slice(img.as_bytes());
            return;
        }
        out.resize(w * h * 3, 0);
        let o = pose.position_ned;
        let m = pose.camera_to_ned();
        let d0 = m * self.cam.ray(0.0, 0.0);
        let (du, dv) = (
            m.column(0) / self.cam.focal_px,
            m.column(1) / self.cam.focal_px,
        );
        let row_ray = |v: f64| RowRay {
            a: d0 + dv * v,
            b: du,
        };

        let max_h = self
            .world
            .frames()
            .iter()
            .map(|f| f.panel_height_m)
            .fold(0.0, f64::max);
        // One sample per pixel: the filter footprint is a whole pixel at
        // the panels, looking straight down.
        self.prepare_luts(((-o.z - max_h).max(0.1)) / self.cam.focal_px);
        self.prepare_window(pose);
        self.prepare_gain(post);

        let world = &self.world;
        let mut panels = world.rows_in(|hp| footprint(&self.cam, pose, -hp), 1.0);
        // Painted in this order: the highest panels are nearest a camera
        // looking down, so they go last.
        panels.sort_by(|&a, &b| {
            let f = world.frames();
            f[a].panel_height_m.total_cmp(&f[b].panel_height_m)
        });
        // Panels above the camera are not seen from below.
        panels.retain(|&r| -world.frames()[r].panel_height_m - o.z > 0.0);
        let shadows = if o.z < 0.0 {
            world.shadows_in(footprint(&self.cam, pose, 0.0), 1.0)
        } else {
            Vec::new()
        };

        let shadow_dim = 1.0 - world.look.sun.shadow_gain;
        let mut spans: Vec<(usize, Span, Span, Span, Lin)> = Vec::with_capacity(panels.len());
        for j in 0..h {
            let v = j as f64;
            let (centre, sub0, sub1) = (row_ray(v + 0.5), row_ray(v + 0.25), row_ray(v + 0.75));

            // Panels: which columns, how much of each.
            self.cover.fill(0.0);
            spans.clear();
            for &r in &panels {
                let f = &world.frames()[r];
                let zp = -f.panel_height_m;
                let s0 = span(&sub0, &o, zp, f.start, f);
                let s1 = span(&sub1, &o, zp, f.start, f);
                if s0.is_empty() && s1.is_empty() {
                    continue;
                }
                let sc = span(&centre, &o, zp, f.start, f);
                let lin = lin(&centre, &o, zp, f.start, f);
                for i in pixels(&[s0, s1], w) {
                    self.cover[i] += 0.5 * (s0.overlap(i) + s1.overlap(i));
                }
                spans.push((r, s0, s1, sc, lin));
            }

            // Shadows on the ground: coverage per column.
            self.shadow.fill(0.0);
            for s in &shadows {
                let f = &world.frames()[s.row];
                let start = shifted_start(f, s);
                let s0 = span(&sub0, &o, 0.0, start, f);
                let s1 = span(&sub1, &o, 0.0, start, f);
                for i in pixels(&[s0, s1], w) {
                    let c = 0.5 * (s0.overlap(i) + s1.overlap(i));
                    self.shadow[i] = self.shadow[i].max(c);
                }
            }

            // The ground (or sky) wherever panels do not cover it all.
            let gain = &self.gain[j * w..(j + 1) * w];
            GroundCtx {
                world,
                tiles: &self.tiles,
                win: &self.window,
                o: &o,
                ray: &centre,
                shadow_dim,
                cover: &self.cover,
                shadow: &self.shadow,
                gain,
            }
            .shade_row(&mut self.line);

            // Panels over it, blended by coverage at their edges.
            for &(r, s0, s1, sc, lin) in &spans {
                let f = &world.frames()[r];
                let (lo, hi) = if sc.is_empty() {
                    let s = if s0.is_empty() { s1 } else { s0 };
                    (s.lo, s.hi)
                } else {
                    (sc.lo, sc.hi)
                };
                let mut module = ((i64::MIN, i64::MIN), 1.0);
                for i in pixels(&[s0, s1], w) {
                    let c = 0.5 * (s0.overlap(i) + s1.overlap(i));
                    if c <= 0.0 {
                        continue;
                    }
                    let u = (i as f64 + 0.5).clamp(lo, hi);
                    let dz = centre.a.z + centre.b.z * u;
                    let inv = 1.0 / dz;
                    let along = ((lin.a0 + lin.a1 * u) * inv).clamp(0.0, f.length_m);
                    let across =
                        ((lin.c0 + lin.c1 * u) * inv).clamp(-f.half_width_m, f.half_width_m);
                    let mut rgb = self.panel_rgb(r, f, along, across, &mut module);
                    if !world.look.glare.is_empty() {
                        let t = (-f.panel_height_m - o.z) * inv;
                        let n = o.x + t * (centre.a.x + centre.b.x * u);
                        let e = o.y + t * (centre.a.y + centre.b.y * u);
                        for g in &world.look.glare {
                            let r2 = g.shape.r2(n, e);
                            if r2 < 9.0 {
                                let add = g.peak * (-0.5 * r2 as f32).exp();
                                rgb.iter_mut().for_each(|v| *v += add);
                            }
                        }
                    }
                    let g = gain[i];
                    rgb.iter_mut().for_each(|v| *v *= g);
                    let px = &mut self.line[i];
                    if c >= 0.999 {
                        *px = rgb;
                    } else {
                        for k in 0..3 {
                            px[k] = px[k] * (1.0 - c) + rgb[k] * c;
                        }
                    }
                }
            }

            // Noise and 8-bit encoding (the gain is already in), flat over
            // the row's samples so that it vectorises.
            let sigma = post.noise_sigma;
            let row_out = &mut out[j * w * 3..(j + 1) * w * 3];
            let line = self.line.as_flattened();
            if sigma > 0.0 {
                let off = (mix64(post.noise_seed ^ (j as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
                    % (NOISE_LEN - 3 * w) as u64) as usize;
                let noise = &self.noise[off..off + 3 * w];
                for ((o8, v), nz) in row_out.iter_mut().zip(line).zip(noise) {
                    *o8 = to_u8(v + sigma * nz);
                }
            } else {
                for (o8, v) in row_out.iter_mut().zip(line) {
                    *o8 = to_u8(*v);
                }
            }
        }
    }

    /// The gain of the illumination ramp and vignetting at every pixel, as
    /// the full renderer applies them; kept while `post` keeps them.
    fn prepare_gain(&mut self, post: &PostFx) {
        let key = [
            post.gradient_amp.to_bits(),
            post.gradient_dir_rad.to_bits(),
            post.vignetting.to_bits(),
        ];
        if self.gain_key == Some(key) {
            return;
        }
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
        let half_diag = cx.hypot(cy);
        let (gc, gs) = (post.gradient_dir_rad.cos(), post.gradient_dir_rad.sin());
        self.gain.clear();
        for j in 0..h {
            let y = j as f32 + 0.5 - cy;
            for i in 0..w {
                let x = i as f32 + 0.5 - cx;
                let ramp = post.gradient_amp * (x * gc + y * gs) / half_diag;
                let r2 = (x * x + y * y) / (half_diag * half_diag);
                self.gain.push((1.0 + ramp) * (1.0 - post.vignetting * r2));
            }
        }
        self.gain_key = Some(key);
    }
}

/// `v.round().clamp(0, 255)` as a byte, without a float-to-int conversion
/// (saturating conversions do not vectorise on SSE2): adding 2^23 leaves
/// the rounded integer in the low mantissa bits. Ties round to even, which
/// a noisy image cannot tell.
#[inline(always)]
fn to_u8(v: f32) -> u8 {
    ((v.clamp(0.0, 255.0) + 8_388_608.0).to_bits() & 0xff) as u8
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::world::{Look, Sun};
    use rowpilot_core::Plant;

    /// The SITL's camera world: the example plant, sun from the south-east.
    fn world() -> World {
        let plant = Plant::regular([0.0, 0.0], 30.0, 4, 80.0, 7.5, 3.0, 1.2);
        let look = Look {
            seed: 7,
            sun: Sun {
                azimuth_rad: 150f64.to_radians(),
                elevation_rad: 55f64.to_radians(),
                shadow_gain: 0.5,
            },
            ..Look::default()
        };
        World::new(plant, look).unwrap()
    }

    fn cam() -> CameraModel {
        CameraModel::from_hfov(640, 480, 60.0).unwrap()
    }

    /// Hovering `alt` m up, `right` m right of the middle of the first row.
    fn pose(right: f64, alt: f64, roll: f64, pitch: f64, dyaw: f64) -> Pose {
        let h = 30f64.to_radians();
        let (al, ri) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
        Pose {
            position_ned: Vector3::new(
                40.0 * al[0] + right * ri[0],
                40.0 * al[1] + right * ri[1],
                -alt,
            ),
            roll,
            pitch,
            yaw: h + dyaw,
        }
    }

    #[test]
    fn live_frames_look_like_the_full_render() {
        let (w, cam) = (world(), cam());
        let mut live = LiveRenderer::new(w.clone(), cam);
        for p in [
            pose(0.0, 12.0, 0.0, 0.0, 0.0),
            pose(2.5, 12.0, 0.06, -0.05, 0.1),
            pose(-4.0, 8.0, -0.1, 0.08, -0.3),
            pose(7.5, 30.0, 0.02, 0.1, 1.2),
        ] {
            let a = live.render(&p, &PostFx::none());
            let b = render(&w, &cam, &p, Modality::Rgb, &PostFx::none()).into_rgb8();
            let diffs: Vec<u8> = a
                .as_raw()
                .iter()
                .zip(b.as_raw())
                .map(|(x, y)| x.abs_diff(*y))
                .collect();
            let mean = diffs.iter().map(|&d| d as f64).sum::<f64>() / diffs.len() as f64;
            let big = diffs.iter().filter(|&&d| d > 24).count() as f64 / diffs.len() as f64;
            // One sample instead of four and a 5 cm texture: edges and
            // fine texture differ by a few levels, nothing moves.
            assert!(mean < 2.5, "{p:?}: mean difference {mean:.2}");
            assert!(
                big < 0.01,
                "{p:?}: {:.2}% of samples off by > 24",
                100.0 * big
            );
        }
    }

    #[test]
    fn rows_cast_shadows_on_the_ground() {
        let mut live = LiveRenderer::new(world(), cam());
        let p = pose(0.0, 12.0, 0.0, 0.0, 0.0);
        let img = live.render(&p, &PostFx::none());
        let w = live.world();
        // A ground point just outside the row, on the side away from the
        // sun, is in shadow; the same distance on the sun's side is not.
        let f = w.frames()[0];
        let ts = w.look.sun.towards_sun(f.panel_height_m);
        let side = (ts[0] * f.right[0] + ts[1] * f.right[1]).signum();
        let mid = [
            f.start[0] + 40.0 * f.along[0],
            f.start[1] + 40.0 * f.along[1],
        ];
        let at = |off: f64| {
            let q = Vector3::new(mid[0] + off * f.right[0], mid[1] + off * f.right[1], 0.0);
            let px = cam().project(&p.to_camera(&q)).unwrap();
            let v = img.get_pixel(px.x as u32, px.y as u32);
            v.0.iter().map(|&c| c as f64).sum::<f64>()
        };
        let d = f.half_width_m + 0.2;
        assert!(at(-side * d) < 0.7 * at(side * d));
    }

    #[test]
    fn a_frame_depends_only_on_pose_and_effects() {
        let (w, cam) = (world(), cam());
        let post = PostFx {
            gradient_amp: 0.08,
            gradient_dir_rad: 0.6,
            vignetting: 0.15,
            blur_sigma: 0.0,
            noise_sigma: 2.0,
            noise_seed: 99,
        };
        let p = pose(1.0, 12.0, 0.03, 0.02, 0.05);
        let mut reused = LiveRenderer::new(w.clone(), cam);
        for k in 0..4 {
            let q = pose(k as f64, 10.0 + k as f64, 0.0, 0.05, 0.2 * k as f64);
            reused.render(&q, &PostFx::none());
        }
        let a = reused.render(&p, &post);
        let b = LiveRenderer::new(w, cam).render(&p, &post);
        assert_eq!(a, b);
        // The noise follows its seed.
        let c = reused.render(
            &p,
            &PostFx {
                noise_seed: 100,
                ..post
            },
        );
        assert_ne!(a, c);
    }
}
