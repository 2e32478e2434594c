//! The ground under a live frame: a cache of bilinear texture tiles built
//! from the world's noise, the window of them one frame sees, and the
//! shading of the ground (or sky) along an image row.

use nalgebra::Vector3;

use super::spans::RowRay;
use super::{footprint, LiveRenderer, Pose};
use crate::world::noise::floor;
use crate::world::{GroundTex, Hit, Subset, Surface, World};

/// Ground-texture texel, metres.
pub const TEXEL_M: f64 = 0.05;
/// Texels per tile side (a power of two: texel -> tile is a shift).
pub(super) const TILE_SHIFT: u32 = 6;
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

/// Colour of the sky, as in the full renderer.
const SKY_RGB: [f32; 3] = [200.0, 210.0, 230.0];

/// One tile of ground texture: (r, g, b, detail) per texel, texel (a, b) at
/// (north, east) = ((tile_n * TILE + a), (tile_e * TILE + b)) x TEXEL_M.
/// Four f32 lanes: the bilinear blend is then four-wide arithmetic.
pub(super) type Tile = Box<[[f32; 4]]>;

/// The tiles covering one frame's ground footprint, by slot in the cache.
#[derive(Default)]
pub(super) struct Window {
    tn0: i64,
    te0: i64,
    nn: i64,
    ne: i64,
    slots: Vec<u32>,
}

impl LiveRenderer {
    /// Makes sure every tile under the ground footprint is built, and maps
    /// them for this frame.
    pub(super) fn prepare_window(&mut self, pose: &Pose) {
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

/// Columns per ground run: texture coordinates are interpolated linearly
/// between a run's ends instead of one division per pixel (the projective
/// error over 16 columns is far below a texel).
const RUN: usize = 16;

/// What shading the ground along one image row needs: the camera's ray
/// along the row, and per column the panels' coverage, the shadows' and
/// the gain.
pub(super) struct GroundCtx<'a> {
    pub(super) world: &'a World,
    pub(super) tiles: &'a [Tile],
    pub(super) win: &'a Window,
    pub(super) o: &'a Vector3<f64>,
    pub(super) ray: &'a RowRay,
    pub(super) shadow_dim: f32,
    pub(super) cover: &'a [f32],
    pub(super) shadow: &'a [f32],
    pub(super) gain: &'a [f32],
}

impl GroundCtx<'_> {
    /// The ground (or sky) into `line` wherever the panels do not cover it
    /// all, run by run.
    pub(super) fn shade_row(&self, line: &mut [[f32; 3]]) {
        let w = line.len();
        let mut i0 = 0;
        while i0 < w {
            let i1 = (i0 + RUN).min(w);
            let fast = self.world.look.distractors.is_empty() && self.run_fast(i0, i1, line);
            if !fast {
                self.run_exact(i0, i1, line);
            }
            i0 = i1;
        }
    }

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
    fn run_exact(&self, i0: usize, i1: usize, line: &mut [[f32; 3]]) {
        let (world, cover, shadow, gain) = (self.world, self.cover, self.shadow, self.gain);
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
    fn run_fast(&self, i0: usize, i1: usize, line: &mut [[f32; 3]]) -> bool {
        let (u0, u1) = (i0 as f64 + 0.5, (i1 - 1) as f64 + 0.5);
        let (Some(p0), Some(p1)) = (self.ground(u0), self.ground(u1)) else {
            return false;
        };
        let (x0, y0) = biased_texel(p0);
        let (x1, y1) = biased_texel(p1);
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
        let (cover, shadow, gain) = (self.cover, self.shadow, self.gain);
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

/// Texel coordinates of the ground point (north, east), offset by
/// [`TEXEL_BIAS`].
#[inline]
fn biased_texel((n, e): (f64, f64)) -> (f64, f64) {
    (
        n * (1.0 / TEXEL_M) + TEXEL_BIAS,
        e * (1.0 / TEXEL_M) + TEXEL_BIAS,
    )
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
    let (x, y) = biased_texel((n, e));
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
