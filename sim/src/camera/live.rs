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

use std::collections::HashMap;

use image::RgbImage;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rowpilot_core::CameraModel;

use super::{footprint, render, Modality, Pose, PostFx};
use crate::world::noise::{floor, hash_unit, mix64};
use crate::world::{GroundTex, Hit, RowFrame, ShadowRow, Subset, Surface, World};

/// Ground-texture texel, metres.
pub const TEXEL_M: f64 = 0.05;
/// Texels per tile side (a power of two: texel -> tile is a shift).
const TILE_SHIFT: u32 = 6;
const TILE: usize = 1 << TILE_SHIFT;
/// A tile stores one more texel each way so bilinear lookups stay inside.
const TILE_STRIDE: usize = TILE + 1;
/// The cache is emptied beyond this many tiles (~50 MB): a long flight must
/// not grow it forever, and rebuilding what is in view is cheap.
const MAX_TILES: usize = 768;
/// A view needing more tiles than this (looking at the horizon; 12 m up
/// needs about 30, 50 m about 300) samples the ground texture directly.
const MAX_WINDOW_TILES: usize = 512;
/// Added to texel coordinates so that they are positive and truncation is
/// the floor (one instruction; `floor` is a branchy library call on the
/// baseline x86-64 target). 2^24 texels is 800 km.
const TEXEL_BIAS: f64 = (1u64 << 24) as f64;
/// Resolution of the frame and cell-line coverage tables, metres.
const LUT_RES_M: f64 = 1e-3;
/// Pixel footprints closer than this share their coverage tables.
const FP_QUANTUM_M: f64 = 2.5e-4;
/// Length of the sensor-noise table (normal deviates).
const NOISE_LEN: usize = 1 << 16;

/// Colour of the sky, as in the full renderer.
const SKY_RGB: [f32; 3] = [200.0, 210.0, 230.0];

/// One tile of ground texture: (r, g, b, detail) per texel, texel (a, b) at
/// (north, east) = ((tile_n * TILE + a), (tile_e * TILE + b)) x TEXEL_M.
/// Four f32 lanes: the bilinear blend is then four-wide arithmetic.
type Tile = Box<[[f32; 4]]>;

/// The tiles covering one frame's ground footprint, by slot in the cache.
#[derive(Default)]
struct Window {
    tn0: i64,
    te0: i64,
    nn: i64,
    ne: i64,
    slots: Vec<u32>,
}

/// Coverage tables of one axis of a module: (frame, cell line) fraction of
/// a pixel footprint centred at each offset inside the module.
struct AxisLut {
    cover: Vec<[f32; 2]>,
}

impl AxisLut {
    fn new(period_m: f64, frame_m: f64, cell_m: f64, cell_line_m: f64, fp: f64) -> Self {
        let n = (period_m / LUT_RES_M).ceil() as usize + 1;
        let h = fp / 2.0;
        let cover = (0..n)
            .map(|k| {
                let x = (k as f64 + 0.5) * LUT_RES_M;
                [
                    band_cover(x - h, x + h, period_m, frame_m) as f32,
                    band_cover(x - frame_m - h, x - frame_m + h, cell_m, cell_line_m / 2.0) as f32,
                ]
            })
            .collect();
        Self { cover }
    }

    #[inline]
    fn at(&self, offset_m: f64) -> [f32; 2] {
        // Offsets are >= 0 here (up to rounding): truncation is the floor.
        // Through i64: a float-to-unsigned conversion costs several
        // instructions more on x86-64.
        let k = ((offset_m * (1.0 / LUT_RES_M)) as i64).clamp(0, self.cover.len() as i64 - 1);
        self.cover[k as usize]
    }
}

/// A panel row or shadow in one frame, reduced to linear functions of the
/// image column: `along(u) = (a0 + a1 u) / dz(u)`, the same for `across`.
#[derive(Clone, Copy)]
struct Lin {
    a0: f64,
    a1: f64,
    c0: f64,
    c1: f64,
}

/// A polygon's interval on an image row, in continuous columns.
#[derive(Clone, Copy)]
struct Span {
    lo: f64,
    hi: f64,
}

impl Span {
    const EMPTY: Span = Span {
        lo: f64::INFINITY,
        hi: f64::NEG_INFINITY,
    };

    fn is_empty(&self) -> bool {
        self.lo >= self.hi
    }

    /// Covered length of the pixel column [i, i + 1].
    #[inline]
    fn overlap(&self, i: usize) -> f32 {
        let x0 = i as f64;
        (self.hi.min(x0 + 1.0) - self.lo.max(x0)).max(0.0) as f32
    }
}

/// The camera's ray at column u of one image row: `a + b u` (NED).
#[derive(Clone, Copy)]
struct RowRay {
    a: Vector3<f64>,
    b: Vector3<f64>,
}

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
            let mut i0 = 0;
            while i0 < w {
                let i1 = (i0 + RUN).min(w);
                let ctx = GroundCtx {
                    world,
                    tiles: &self.tiles,
                    win: &self.window,
                    o: &o,
                    ray: &centre,
                    shadow_dim,
                };
                let fast = world.look.distractors.is_empty()
                    && ctx.run_fast(i0, i1, &self.cover, &self.shadow, gain, &mut self.line);
                if !fast {
                    ctx.run_exact(i0, i1, &self.cover, &self.shadow, gain, &mut self.line);
                }
                i0 = i1;
            }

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

    /// Colour of a panel point (`along`, `across` inside the row):
    /// module variation, frames and cell lines box-filtered over a pixel, as
    /// the world shades panels. `module` caches the last module's
    /// brightness: consecutive pixels mostly fall in the same module.
    #[inline]
    fn panel_rgb(
        &self,
        row: usize,
        f: &RowFrame,
        along: f64,
        across: f64,
        module: &mut ((i64, i64), f32),
    ) -> [f32; 3] {
        let p = &self.world.look.panels;
        let (ma, mc) = (p.module_along_m, f.module_across_m);
        // Both are >= 0 (clamped to the row): truncation is the floor.
        let ua = along * (1.0 / ma);
        let mi = ua as i64;
        let fa = (ua - mi as f64) * ma;
        let uc = (across + f.half_width_m) * (1.0 / mc);
        let mj = (uc as i64).min(f.modules_across as i64 - 1);
        let fc = uc * mc - mj as f64 * mc;
        if module.0 != (mi, mj) {
            let var = hash_unit(self.world.look.seed, row as i64, mi, mj) as f32 * 2.0 - 1.0;
            *module = ((mi, mj), 1.0 + p.module_variation * var);
        }
        let k = module.1;
        let la = self.along_lut.as_ref().expect("prepared").at(fa);
        let lc = self.across_luts[self.row_lut[row]].at(fc);
        let frame = 1.0 - (1.0 - la[0]) * (1.0 - lc[0]);
        let line = (1.0 - (1.0 - la[1]) * (1.0 - lc[1])) * (1.0 - frame);
        let mut rgb = [0.0f32; 3];
        for (i, v) in rgb.iter_mut().enumerate() {
            *v = p.cell_rgb[i] * k * (1.0 - frame)
                + p.frame_rgb[i] * frame
                + p.cell_line_rgb[i] * line;
        }
        rgb
    }

    /// Coverage tables for a pixel footprint of `fp` metres on the panels.
    fn prepare_luts(&mut self, fp: f64) {
        let key = (fp / FP_QUANTUM_M).round() as i64;
        if self.lut_key == Some(key) {
            return;
        }
        let fp = key as f64 * FP_QUANTUM_M;
        let p = &self.world.look.panels;
        self.along_lut = Some(AxisLut::new(
            p.module_along_m,
            p.frame_width_m,
            p.cell_m,
            p.cell_line_m,
            fp,
        ));
        let mut widths: Vec<f64> = Vec::new();
        for (f, &k) in self.world.frames().iter().zip(&self.row_lut) {
            if k == widths.len() {
                widths.push(f.module_across_m);
            }
        }
        self.across_luts = widths
            .iter()
            .map(|&mc| AxisLut::new(mc, p.frame_width_m, p.cell_m, p.cell_line_m, fp))
            .collect();
        self.lut_key = Some(key);
    }

    /// Makes sure every tile under the ground footprint is built, and maps
    /// them for this frame.
    fn prepare_window(&mut self, pose: &Pose) {
        self.window.slots.clear();
        self.window.nn = 0;
        self.window.ne = 0;
        let Some(fp) = footprint(&self.cam, pose, 0.0) else {
            return;
        };
        let tile_m = TILE as f64 * TEXEL_M;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for c in fp {
            for k in 0..2 {
                lo[k] = lo[k].min(c[k]);
                hi[k] = hi[k].max(c[k]);
            }
        }
        let t0 = [floor(lo[0] / tile_m) as i64, floor(lo[1] / tile_m) as i64];
        let t1 = [floor(hi[0] / tile_m) as i64, floor(hi[1] / tile_m) as i64];
        let (nn, ne) = (t1[0] - t0[0] + 1, t1[1] - t0[1] + 1);
        if (nn * ne) as usize > MAX_WINDOW_TILES {
            return;
        }
        if self.tiles.len() + (nn * ne) as usize > MAX_TILES {
            self.tiles.clear();
            self.tile_of.clear();
        }
        for a in 0..nn {
            for b in 0..ne {
                let key = (t0[0] + a, t0[1] + b);
                let slot = match self.tile_of.get(&key) {
                    Some(&s) => s,
                    None => {
                        self.tiles.push(build_tile(&self.world, key));
                        let s = (self.tiles.len() - 1) as u32;
                        self.tile_of.insert(key, s);
                        s
                    }
                };
                self.window.slots.push(slot);
            }
        }
        self.window.tn0 = t0[0];
        self.window.te0 = t0[1];
        self.window.nn = nn;
        self.window.ne = ne;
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

/// Columns per ground run: texture coordinates are interpolated linearly
/// between a run's ends instead of one division per pixel (the projective
/// error over 16 columns is far below a texel).
const RUN: usize = 16;

/// What shading the ground along one image row needs.
struct GroundCtx<'a> {
    world: &'a World,
    tiles: &'a [Tile],
    win: &'a Window,
    o: &'a Vector3<f64>,
    ray: &'a RowRay,
    shadow_dim: f32,
}

impl GroundCtx<'_> {
    /// Ground point (north, east) of column `u`, `None` for the sky.
    #[inline]
    fn ground(&self, u: f64) -> Option<(f64, f64)> {
        let (a, b, o) = (&self.ray.a, &self.ray.b, self.o);
        let dz = a.z + b.z * u;
        if dz <= 1e-12 || o.z >= 0.0 {
            return None;
        }
        let t = -o.z / dz;
        Some((o.x + t * (a.x + b.x * u), o.y + t * (a.y + b.y * u)))
    }

    /// Columns `i0..i1` pixel by pixel: exact ground points, any tile, the
    /// sky, distractors.
    fn run_exact(
        &self,
        i0: usize,
        i1: usize,
        cover: &[f32],
        shadow: &[f32],
        gain: &[f32],
        line: &mut [[f32; 3]],
    ) {
        let world = self.world;
        for i in i0..i1 {
            if cover[i] >= 0.999 {
                continue;
            }
            let Some((n, e)) = self.ground(i as f64 + 0.5) else {
                line[i] = SKY_RGB.map(|c| c * gain[i]);
                continue;
            };
            let tex = ground_at(world, self.tiles, self.win, n, e);
            let rgb = if world.look.distractors.is_empty() {
                tex.rgb
            } else {
                let hit = Hit {
                    n,
                    e,
                    surface: Surface::Ground,
                };
                let none = Subset {
                    panels: &[],
                    shadows: &[],
                };
                world.radiance_in(&hit, &tex, 0.0, none)
            };
            let k = (1.0 - self.shadow_dim * shadow[i].min(1.0)) * gain[i];
            line[i] = [rgb[0] * k, rgb[1] * k, rgb[2] * k];
        }
    }

    /// Columns `i0..i1` when the whole run is ground inside one tile: the
    /// texel coordinates step linearly. `false` (nothing drawn) otherwise.
    fn run_fast(
        &self,
        i0: usize,
        i1: usize,
        cover: &[f32],
        shadow: &[f32],
        gain: &[f32],
        line: &mut [[f32; 3]],
    ) -> bool {
        let (u0, u1) = (i0 as f64 + 0.5, (i1 - 1) as f64 + 0.5);
        let (Some(p0), Some(p1)) = (self.ground(u0), self.ground(u1)) else {
            return false;
        };
        let texel = |p: (f64, f64)| {
            (
                p.0 * (1.0 / TEXEL_M) + TEXEL_BIAS,
                p.1 * (1.0 / TEXEL_M) + TEXEL_BIAS,
            )
        };
        let (x0, y0) = texel(p0);
        let (x1, y1) = texel(p1);
        if x0.min(x1) < 0.0 || y0.min(y1) < 0.0 {
            return false;
        }
        let bias = TEXEL_BIAS as i64;
        let tile_of = |x: f64| ((x as i64) - bias) >> TILE_SHIFT;
        let (tn, te) = (tile_of(x0), tile_of(y0));
        if tile_of(x1) != tn || tile_of(y1) != te {
            return false;
        }
        let (wn, we) = (tn - self.win.tn0, te - self.win.te0);
        if !(0..self.win.nn).contains(&wn) || !(0..self.win.ne).contains(&we) {
            return false;
        }
        let tile = &self.tiles[self.win.slots[(wn * self.win.ne + we) as usize] as usize];
        // Coordinates inside the tile, in [0, TILE): f32 is plenty there.
        let (bn, be) = (
            ((tn << TILE_SHIFT) + bias) as f64,
            ((te << TILE_SHIFT) + bias) as f64,
        );
        let (lx0, ly0) = ((x0 - bn) as f32, (y0 - be) as f32);
        let steps = (i1 - i0 - 1).max(1) as f32;
        let (dx, dy) = (
            ((x1 - bn) as f32 - lx0) / steps,
            ((y1 - be) as f32 - ly0) / steps,
        );
        let top = (TILE - 1) as f32;
        for (k, i) in (i0..i1).enumerate() {
            if cover[i] >= 0.999 {
                continue;
            }
            // Clamped: rounding must not step out of the tile at its edge.
            let lx = (lx0 + dx * k as f32).clamp(0.0, top + 0.999);
            let ly = (ly0 + dy * k as f32).clamp(0.0, top + 0.999);
            // Through i32: float-to-unsigned conversions cost more on x86-64.
            let (a, b) = (lx as i32 as usize, ly as i32 as usize);
            let (sx, sy) = (lx - a as f32, ly - b as f32);
            let t = a * TILE_STRIDE + b;
            let (t00, t01) = (tile[t], tile[t + 1]);
            let (t10, t11) = (tile[t + TILE_STRIDE], tile[t + TILE_STRIDE + 1]);
            let g = (1.0 - self.shadow_dim * shadow[i].min(1.0)) * gain[i];
            let px = &mut line[i];
            for c in 0..3 {
                let top = t00[c] + (t01[c] - t00[c]) * sy;
                let bot = t10[c] + (t11[c] - t10[c]) * sy;
                px[c] = (top + (bot - top) * sx) * g;
            }
        }
        true
    }
}

/// The ground texture of one tile, from the world's own noise.
fn build_tile(world: &World, (tn, te): (i64, i64)) -> Tile {
    let mut t = vec![[0f32; 4]; TILE_STRIDE * TILE_STRIDE].into_boxed_slice();
    for a in 0..TILE_STRIDE {
        let n = (tn * TILE as i64 + a as i64) as f64 * TEXEL_M;
        for b in 0..TILE_STRIDE {
            let e = (te * TILE as i64 + b as i64) as f64 * TEXEL_M;
            let g = world.ground_tex(n, e);
            t[a * TILE_STRIDE + b] = [g.rgb[0], g.rgb[1], g.rgb[2], g.detail];
        }
    }
    t
}

/// Ground texture at (north, east): bilinear from the frame's tiles, or
/// from the world directly outside them.
#[inline]
fn ground_at(world: &World, tiles: &[Tile], win: &Window, n: f64, e: f64) -> GroundTex {
    let (x, y) = (
        n * (1.0 / TEXEL_M) + TEXEL_BIAS,
        e * (1.0 / TEXEL_M) + TEXEL_BIAS,
    );
    let (ix, iy) = (x as i64, y as i64);
    let (sx, sy) = ((x - ix as f64) as f32, (y - iy as f64) as f32);
    let bias = TEXEL_BIAS as i64;
    let (ix, iy) = (ix - bias, iy - bias);
    let (tn, te) = ((ix >> TILE_SHIFT) - win.tn0, (iy >> TILE_SHIFT) - win.te0);
    if !(0..win.nn).contains(&tn) || !(0..win.ne).contains(&te) || x < 0.0 || y < 0.0 {
        return world.ground_tex(n, e);
    }
    let tile = &tiles[win.slots[(tn * win.ne + te) as usize] as usize];
    let (a, b) = (
        (ix & (TILE as i64 - 1)) as usize,
        (iy & (TILE as i64 - 1)) as usize,
    );
    let k = a * TILE_STRIDE + b;
    let (t00, t01, t10, t11) = (
        tile[k],
        tile[k + 1],
        tile[k + TILE_STRIDE],
        tile[k + TILE_STRIDE + 1],
    );
    let mut v = [0f32; 4];
    for c in 0..4 {
        let top = t00[c] + (t01[c] - t00[c]) * sy;
        let bot = t10[c] + (t11[c] - t10[c]) * sy;
        v[c] = top + (bot - top) * sx;
    }
    GroundTex {
        rgb: [v[0], v[1], v[2]],
        detail: v[3],
        // Unused by RGB shading.
        temp_c: 0.0,
    }
}

/// Where a ground point must be to fall in the shadow `s` of row `f`: the
/// row moved away from the sun. Returns that shifted start.
fn shifted_start(f: &RowFrame, s: &ShadowRow) -> [f64; 2] {
    [f.start[0] - s.towards_sun[0], f.start[1] - s.towards_sun[1]]
}

/// Along and across numerators of the point where the row's ray meets the
/// plane z = `zp`, relative to `start` in the axes of `f`, as linear
/// functions of the column (divide by dz(u)).
#[inline]
fn lin(ray: &RowRay, o: &Vector3<f64>, zp: f64, start: [f64; 2], f: &RowFrame) -> Lin {
    let hgt = zp - o.z;
    let (rn, re) = (o.x - start[0], o.y - start[1]);
    // P(u) = (o - start) dz(u) + H d_xy(u), linear in u.
    let p0 = [rn * ray.a.z + hgt * ray.a.x, re * ray.a.z + hgt * ray.a.y];
    let p1 = [rn * ray.b.z + hgt * ray.b.x, re * ray.b.z + hgt * ray.b.y];
    Lin {
        a0: p0[0] * f.along[0] + p0[1] * f.along[1],
        a1: p1[0] * f.along[0] + p1[1] * f.along[1],
        c0: p0[0] * f.right[0] + p0[1] * f.right[1],
        c1: p1[0] * f.right[0] + p1[1] * f.right[1],
    }
}

/// The columns where the row's rays meet the rectangle of `f` (placed at
/// `start`) on the plane z = `zp`: four half-planes and dz > 0, each
/// linear in u once multiplied by dz.
#[inline]
fn span(ray: &RowRay, o: &Vector3<f64>, zp: f64, start: [f64; 2], f: &RowFrame) -> Span {
    let l = lin(ray, o, zp, start, f);
    let (z0, z1) = (ray.a.z, ray.b.z);
    let (len, hw) = (f.length_m, f.half_width_m);
    // Each constraint: k0 + k1 u <= 0.
    let cons = [
        (-l.a0, -l.a1),
        (l.a0 - len * z0, l.a1 - len * z1),
        (-l.c0 - hw * z0, -l.c1 - hw * z1),
        (l.c0 - hw * z0, l.c1 - hw * z1),
        (1e-12 - z0, -z1),
    ];
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for (k0, k1) in cons {
        if k1.abs() < 1e-300 {
            if k0 > 0.0 {
                return Span::EMPTY;
            }
        } else if k1 > 0.0 {
            hi = hi.min(-k0 / k1);
        } else {
            lo = lo.max(-k0 / k1);
        }
    }
    if lo >= hi {
        Span::EMPTY
    } else {
        Span { lo, hi }
    }
}

/// The pixel columns touched by any of `spans`, clipped to the image.
fn pixels(spans: &[Span], w: usize) -> std::ops::Range<usize> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in spans.iter().filter(|s| !s.is_empty()) {
        lo = lo.min(s.lo);
        hi = hi.max(s.hi);
    }
    if lo >= hi || hi <= 0.0 || lo >= w as f64 {
        return 0..0;
    }
    let i0 = lo.max(0.0).floor() as usize;
    let i1 = (hi.min(w as f64).ceil() as usize).min(w);
    i0..i1
}

/// Fraction of [x0, x1] covered by the bands [k period - half, k period +
/// half]: the exact box filter of a periodic line pattern (the world's
/// own, which is private to its shading).
fn band_cover(x0: f64, x1: f64, period: f64, half: f64) -> f64 {
    if x1 - x0 < 1e-12 {
        let r = x0.rem_euclid(period);
        return if r.min(period - r) <= half { 1.0 } else { 0.0 };
    }
    let width = (2.0 * half).min(period);
    let cumulative = |x: f64| {
        let y = x + half;
        let k = floor(y / period);
        k * width + (y - k * period).min(width)
    };
    ((cumulative(x1) - cumulative(x0)) / (x1 - x0)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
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
