//! The simulated PV plant world: the true plant (rows in local NED metres,
//! ground at z = 0, panel surface at z = -panel_height_m) and what it looks
//! like, in visible light and in thermal infrared.
//!
//! It owns the geometry a camera ray meets (flat panel rectangles over a flat
//! ground, see [`World::trace`]) and the surface shading at a hit point
//! ([`World::radiance`], [`World::temperature_c`]). It knows nothing about
//! cameras; the renderer in `camera` decides which rays to cast.

pub mod look;
pub mod noise;

use nalgebra::Vector3;
use rowpilot_core::{Plant, PlantError};

pub use look::{
    Distractor, Ellipse, Glare, GroundLine, GroundLook, Look, PanelLook, Rgb, Sun, ThermalLook,
};
pub use noise::ValueNoise;

use noise::{floor, hash_unit};

/// A row reduced to what ray casting needs, precomputed once per world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowFrame {
    pub start: [f64; 2],
    /// Unit vector start -> end.
    pub along: [f64; 2],
    /// Unit vector to the right of `along` (what `Row::cross_track_m` uses).
    pub right: [f64; 2],
    pub length_m: f64,
    pub half_width_m: f64,
    pub panel_height_m: f64,
    pub modules_across: u32,
    pub module_across_m: f64,
}

impl RowFrame {
    /// (along, across) of a point (north, east), metres.
    #[inline]
    pub fn local(&self, n: f64, e: f64) -> (f64, f64) {
        let (dn, de) = (n - self.start[0], e - self.start[1]);
        (
            dn * self.along[0] + de * self.along[1],
            dn * self.right[0] + de * self.right[1],
        )
    }

    #[inline]
    pub fn contains(&self, along: f64, across: f64) -> bool {
        (0.0..=self.length_m).contains(&along) && across.abs() <= self.half_width_m
    }

    /// The footprint's corners (north, east), shifted by `offset`.
    pub fn corners(&self, offset: [f64; 2]) -> [[f64; 2]; 4] {
        let p = |a: f64, c: f64| {
            [
                self.start[0] + a * self.along[0] + c * self.right[0] + offset[0],
                self.start[1] + a * self.along[1] + c * self.right[1] + offset[1],
            ]
        };
        let (l, w) = (self.length_m, self.half_width_m);
        [p(0.0, -w), p(l, -w), p(l, w), p(0.0, w)]
    }
}

/// What a ray met.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    Panel { row: usize, along: f64, across: f64 },
    Ground,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Where, (north, east) metres; the height follows from the surface.
    pub n: f64,
    pub e: f64,
    pub surface: Surface,
}

/// The expensive part of the ground's appearance (noise), evaluated once
/// per pixel and shared by its sub-samples; the sharp features (roads,
/// shadows) are evaluated per sub-sample so that they stay anti-aliased.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTex {
    pub rgb: Rgb,
    /// Fine texture in [0, 1], also used to rag the edges of blobs.
    pub detail: f32,
    pub temp_c: f32,
}

/// The rows a view can touch, found by the caller's culling: rows whose
/// panels may be hit, and rows whose shadows may fall in view.
#[derive(Debug, Clone, Copy)]
pub struct Subset<'a> {
    pub panels: &'a [usize],
    pub shadows: &'a [ShadowRow],
}

/// A row casting a shadow, with the step towards the sun that reaches its
/// panels from the ground (precomputed: trigonometry per sample is slow).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowRow {
    pub row: usize,
    pub towards_sun: [f64; 2],
}

#[derive(Debug, Clone)]
pub struct World {
    pub plant: Plant,
    pub look: Look,
    frames: Vec<RowFrame>,
    all_rows: Vec<usize>,
}

impl World {
    pub fn new(plant: Plant, look: Look) -> Result<Self, PlantError> {
        plant.validate()?;
        let frames = plant
            .rows
            .iter()
            .map(|r| {
                let h = r.heading_rad();
                let modules_across = (r.width_m / look.panels.module_across_m).round().max(1.0);
                RowFrame {
                    start: r.start,
                    along: [h.cos(), h.sin()],
                    right: [-h.sin(), h.cos()],
                    length_m: r.length_m(),
                    half_width_m: r.width_m / 2.0,
                    panel_height_m: r.panel_height_m,
                    modules_across: modules_across as u32,
                    module_across_m: r.width_m / modules_across,
                }
            })
            .collect();
        let all_rows = (0..plant.rows.len()).collect();
        Ok(Self {
            plant,
            look,
            frames,
            all_rows,
        })
    }

    pub fn frames(&self) -> &[RowFrame] {
        &self.frames
    }

    /// Every row casting a shadow, for callers that do not cull.
    pub fn all_shadows(&self) -> Vec<ShadowRow> {
        self.shadows_in(None, 0.0)
    }

    /// Rows whose panel rectangle overlaps the convex polygon `view` (the
    /// camera footprint on the plane of that row's panels, given by
    /// `view_at(panel_height)`), within `margin_m`. `None` from `view_at`
    /// means the footprint is unbounded: the row is kept.
    pub fn rows_in(
        &self,
        view_at: impl Fn(f64) -> Option<[[f64; 2]; 4]>,
        margin_m: f64,
    ) -> Vec<usize> {
        self.frames
            .iter()
            .enumerate()
            .filter(|(_, f)| match view_at(f.panel_height_m) {
                Some(q) => convex_overlap(&q, &f.corners([0.0, 0.0]), margin_m),
                None => true,
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// Rows whose shadow on the ground overlaps the ground footprint `view`.
    pub fn shadows_in(&self, view: Option<[[f64; 2]; 4]>, margin_m: f64) -> Vec<ShadowRow> {
        self.frames
            .iter()
            .enumerate()
            .map(|(row, f)| ShadowRow {
                row,
                towards_sun: self.look.sun.towards_sun(f.panel_height_m),
            })
            .filter(|s| match &view {
                Some(q) => {
                    let t = s.towards_sun;
                    convex_overlap(q, &self.frames[s.row].corners([-t[0], -t[1]]), margin_m)
                }
                None => true,
            })
            .collect()
    }

    /// Every row, for callers that do not cull.
    pub fn all_rows(&self) -> &[usize] {
        &self.all_rows
    }

    /// Cast a ray from `origin` (NED) along `dir`: the nearest panel among
    /// `rows`, else the ground. `None` when the ray never comes down to the
    /// ground (above the horizon).
    #[inline]
    pub fn trace(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, rows: &[usize]) -> Option<Hit> {
        if dir.z <= 1e-12 {
            return None;
        }
        let mut best: Option<(f64, Hit)> = None;
        // Rows of a plant usually share one panel height: intersect that
        // plane once, not once per row.
        let (mut plane_h, mut t, mut n, mut e) = (f64::NAN, 0.0, 0.0, 0.0);
        for &i in rows {
            let f = &self.frames[i];
            if f.panel_height_m != plane_h {
                plane_h = f.panel_height_m;
                t = (-plane_h - origin.z) / dir.z;
                n = origin.x + t * dir.x;
                e = origin.y + t * dir.y;
            }
            if t <= 0.0 || best.as_ref().is_some_and(|(bt, _)| t >= *bt) {
                continue;
            }
            let (along, across) = f.local(n, e);
            if f.contains(along, across) {
                best = Some((
                    t,
                    Hit {
                        n,
                        e,
                        surface: Surface::Panel {
                            row: i,
                            along,
                            across,
                        },
                    },
                ));
            }
        }
        if let Some((_, h)) = best {
            return Some(h);
        }
        let t = -origin.z / dir.z;
        (t > 0.0).then(|| Hit {
            n: origin.x + t * dir.x,
            e: origin.y + t * dir.y,
            surface: Surface::Ground,
        })
    }

    /// The surface at (north, east) as seen from straight above: the top
    /// panel there, else the ground.
    pub fn surface_at(&self, n: f64, e: f64) -> Hit {
        let origin = Vector3::new(n, e, -1e4);
        self.trace(&origin, &Vector3::new(0.0, 0.0, 1.0), &self.all_rows)
            .expect("a ray straight down reaches the ground")
    }

    /// Visible-light colour (linear 0..255 RGB) at a hit, considering every
    /// row for shadows. `footprint_m` is the size of the patch a sample
    /// stands for: detail finer than it is averaged rather than aliased.
    pub fn radiance(&self, hit: &Hit, footprint_m: f64) -> Rgb {
        let tex = self.ground_tex(hit.n, hit.e);
        let shadows = self.all_shadows();
        let rows = Subset {
            panels: &self.all_rows,
            shadows: &shadows,
        };
        self.radiance_in(hit, &tex, footprint_m, rows)
    }

    /// Temperature, degrees Celsius, at a hit.
    pub fn temperature_c(&self, hit: &Hit, footprint_m: f64) -> f32 {
        let tex = self.ground_tex(hit.n, hit.e);
        let shadows = self.all_shadows();
        let rows = Subset {
            panels: &self.all_rows,
            shadows: &shadows,
        };
        self.temperature_in(hit, &tex, footprint_m, rows)
    }

    /// Ground texture at (north, east): the noise-driven part of the ground.
    #[inline]
    pub fn ground_tex(&self, n: f64, e: f64) -> GroundTex {
        let g = &self.look.ground;
        let t = &self.look.thermal;
        let p = g.patches.at(n, e) as f32;
        let s = g.spots.at(n, e) as f32;
        let d = if g.detail_gain > 0.0 {
            g.detail.at(n, e) as f32
        } else {
            0.5
        };
        let w1 = smoothstep(0.38, 0.62, p);
        let w2 = smoothstep(0.62, 0.72, s);
        let gain = 1.0 + g.detail_gain * (2.0 * d - 1.0);
        let mut rgb = [0.0; 3];
        for (k, c) in rgb.iter_mut().enumerate() {
            let base = g.colours[0][k] * (1.0 - w1) + g.colours[1][k] * w1;
            *c = (base * (1.0 - w2) + g.colours[2][k] * w2) * gain;
        }
        let temp_c = t.ground_c + t.ground_variation_c * ((2.0 * p - 1.0) + 0.4 * (2.0 * d - 1.0));
        GroundTex {
            rgb,
            detail: d,
            temp_c,
        }
    }

    /// [`World::radiance`] with the ground texture and the row subset given.
    #[inline]
    pub fn radiance_in(&self, hit: &Hit, tex: &GroundTex, footprint_m: f64, rows: Subset) -> Rgb {
        match hit.surface {
            Surface::Panel { row, along, across } => {
                self.panel_rgb(row, along, across, hit.n, hit.e, footprint_m)
            }
            Surface::Ground => {
                let mut rgb = tex.rgb;
                let mut shade = 1.0f32;
                for d in &self.look.distractors {
                    match d {
                        Distractor::Road {
                            line,
                            width_m,
                            rgb: c,
                            ..
                        } => {
                            if line.local(hit.n, hit.e).1.abs() <= width_m / 2.0 {
                                let k = 0.85 + 0.3 * tex.detail;
                                rgb = [c[0] * k, c[1] * k, c[2] * k];
                            }
                        }
                        Distractor::Track {
                            line,
                            gauge_m,
                            rut_m,
                            rgb: c,
                            ..
                        } => {
                            let x = line.local(hit.n, hit.e).1.abs();
                            if (x - gauge_m / 2.0).abs() <= rut_m / 2.0 {
                                let k = 0.8 + 0.4 * tex.detail;
                                rgb = [c[0] * k, c[1] * k, c[2] * k];
                            }
                        }
                        Distractor::Fence {
                            line,
                            wire_m,
                            post_m,
                            post_spacing_m,
                            rgb: c,
                        } => {
                            let (a, x) = line.local(hit.n, hit.e);
                            let on_post =
                                a.rem_euclid(*post_spacing_m) < *post_m && x.abs() <= post_m / 2.0;
                            if x.abs() <= wire_m / 2.0 || on_post {
                                rgb = *c;
                            }
                        }
                        Distractor::Blob {
                            shape,
                            gain,
                            rgb: c,
                            ..
                        } => {
                            if blob_inside(shape, hit.n, hit.e, tex.detail) {
                                match c {
                                    Some(c) => {
                                        let k = 0.75 + 0.5 * tex.detail;
                                        rgb = [c[0] * k, c[1] * k, c[2] * k];
                                    }
                                    None => shade = shade.min(*gain),
                                }
                            }
                        }
                    }
                }
                if self.in_row_shadow(hit.n, hit.e, rows.shadows) {
                    shade = shade.min(self.look.sun.shadow_gain);
                }
                [rgb[0] * shade, rgb[1] * shade, rgb[2] * shade]
            }
        }
    }

    /// [`World::temperature_c`] with the ground texture and row subset given.
    #[inline]
    pub fn temperature_in(
        &self,
        hit: &Hit,
        tex: &GroundTex,
        footprint_m: f64,
        rows: Subset,
    ) -> f32 {
        let t = &self.look.thermal;
        match hit.surface {
            Surface::Panel { row, along, across } => {
                let f = &self.frames[row];
                let p = &self.look.panels;
                let c = ModuleCoords::new(f, p, along, across);
                let seed = self.look.seed;
                let (ri, mi, mj) = (row as i64, c.mi, c.mj);
                let var = hash_unit(seed ^ 0x7e57, ri, mi, mj) as f32 * 2.0 - 1.0;
                let mut temp = t.panel_c + t.module_variation_c * var;
                let frame = c.frame_cover(f, p, along, across, footprint_m);
                if hash_unit(seed ^ 0x4077, ri, mi, mj) < t.hot_module_prob {
                    // One of three bypass-diode substrings, across the module.
                    let third = floor(c.fc / f.module_across_m * 3.0) as i64;
                    if third == (hash_unit(seed ^ 0x5ab, ri, mi, mj) * 3.0) as i64 {
                        temp += t.hot_module_delta_c;
                    }
                }
                let (ca, cc) = (floor(c.fa / p.cell_m) as i64, floor(c.fc / p.cell_m) as i64);
                let cell = (mi * 64 + ca) * 64 + cc;
                if hash_unit(seed ^ 0xce11, ri, cell, mj) < t.hot_cell_prob {
                    temp += t.hot_cell_delta_c;
                }
                temp + frame * t.frame_delta_c
            }
            Surface::Ground => {
                let mut temp = tex.temp_c;
                let mut delta_shadow = 0.0f32;
                for d in &self.look.distractors {
                    match d {
                        Distractor::Road {
                            line,
                            width_m,
                            temp_delta_c,
                            ..
                        } => {
                            if line.local(hit.n, hit.e).1.abs() <= width_m / 2.0 {
                                temp = tex.temp_c + temp_delta_c;
                            }
                        }
                        Distractor::Track {
                            line,
                            gauge_m,
                            rut_m,
                            temp_delta_c,
                            ..
                        } => {
                            let x = line.local(hit.n, hit.e).1.abs();
                            if (x - gauge_m / 2.0).abs() <= rut_m / 2.0 {
                                temp = tex.temp_c + temp_delta_c;
                            }
                        }
                        Distractor::Fence { line, wire_m, .. } => {
                            if line.local(hit.n, hit.e).1.abs() <= wire_m / 2.0 {
                                temp = tex.temp_c - 1.0;
                            }
                        }
                        Distractor::Blob {
                            shape,
                            temp_delta_c,
                            rgb,
                            ..
                        } => {
                            if blob_inside(shape, hit.n, hit.e, tex.detail) {
                                if rgb.is_some() {
                                    temp = tex.temp_c + temp_delta_c;
                                } else {
                                    delta_shadow = delta_shadow.min(*temp_delta_c);
                                }
                            }
                        }
                    }
                }
                if self.in_row_shadow(hit.n, hit.e, rows.shadows) {
                    delta_shadow = delta_shadow.min(t.shadow_delta_c);
                }
                temp + delta_shadow
            }
        }
    }

    /// A ground point is in a row's shadow when the point reached by moving
    /// towards the sun, up to the panel height, lies inside the row.
    #[inline]
    fn in_row_shadow(&self, n: f64, e: f64, rows: &[ShadowRow]) -> bool {
        rows.iter().any(|s| {
            let f = &self.frames[s.row];
            let (a, c) = f.local(n + s.towards_sun[0], e + s.towards_sun[1]);
            f.contains(a, c)
        })
    }

    #[inline]
    fn panel_rgb(&self, row: usize, along: f64, across: f64, n: f64, e: f64, fp: f64) -> Rgb {
        let f = &self.frames[row];
        let p = &self.look.panels;
        let c = ModuleCoords::new(f, p, along, across);
        let var = hash_unit(self.look.seed, row as i64, c.mi, c.mj) as f32 * 2.0 - 1.0;
        let k = 1.0 + p.module_variation * var;
        // Frames and cell lines are finer than a pixel at most altitudes:
        // box-filter them over the sample's footprint instead of point
        // sampling them, which would alias into moire.
        let frame = c.frame_cover(f, p, along, across, fp);
        let line = c.cell_line_cover(p, fp) * (1.0 - frame);
        let mut rgb = [0.0f32; 3];
        for (i, v) in rgb.iter_mut().enumerate() {
            let cell = p.cell_rgb[i] * k;
            *v = cell * (1.0 - frame) + p.frame_rgb[i] * frame + p.cell_line_rgb[i] * line;
        }
        for g in &self.look.glare {
            let r2 = g.shape.r2(n, e);
            if r2 < 9.0 {
                let add = g.peak * (-0.5 * r2 as f32).exp();
                for v in rgb.iter_mut() {
                    *v += add;
                }
            }
        }
        rgb
    }
}

/// Position of a panel point within its module.
struct ModuleCoords {
    mi: i64,
    mj: i64,
    /// Offsets inside the module, along and across, metres.
    fa: f64,
    fc: f64,
    /// Distance to the nearest module edge, metres.
    edge: f64,
}

impl ModuleCoords {
    #[inline]
    fn new(f: &RowFrame, p: &PanelLook, along: f64, across: f64) -> Self {
        let (ma, mc) = (p.module_along_m, f.module_across_m);
        let ua = along / ma;
        let mi = floor(ua);
        let fa = (ua - mi) * ma;
        let uc = (across + f.half_width_m) / mc;
        let mj = floor(uc).clamp(0.0, f.modules_across as f64 - 1.0);
        let fc = uc * mc - mj * mc;
        let edge = fa.min(ma - fa).min(fc).min(mc - fc);
        Self {
            mi: mi as i64,
            mj: mj as i64,
            fa,
            fc,
            edge,
        }
    }

    /// Fraction of a square of side `fp` around the point covered by module
    /// frames, counting only the part of the square on the row.
    #[inline]
    fn frame_cover(&self, f: &RowFrame, p: &PanelLook, along: f64, across: f64, fp: f64) -> f32 {
        if self.edge > p.frame_width_m + fp {
            return 0.0;
        }
        let h = fp / 2.0;
        let u = across + f.half_width_m;
        let ca = band_cover(
            (along - h).max(0.0),
            (along + h).min(f.length_m),
            p.module_along_m,
            p.frame_width_m,
        );
        let cc = band_cover(
            (u - h).max(0.0),
            (u + h).min(2.0 * f.half_width_m),
            f.module_across_m,
            p.frame_width_m,
        );
        (1.0 - (1.0 - ca) * (1.0 - cc)) as f32
    }

    /// Fraction covered by the faint lines between cells.
    #[inline]
    fn cell_line_cover(&self, p: &PanelLook, fp: f64) -> f32 {
        let (h, half) = (fp / 2.0, p.cell_line_m / 2.0);
        let off = p.frame_width_m;
        let ca = band_cover(self.fa - off - h, self.fa - off + h, p.cell_m, half);
        let cc = band_cover(self.fc - off - h, self.fc - off + h, p.cell_m, half);
        (1.0 - (1.0 - ca) * (1.0 - cc)) as f32
    }
}

/// Fraction of [x0, x1] covered by the bands [k period - half, k period +
/// half] (all integers k): the exact box filter of a periodic line pattern.
#[inline]
pub(crate) fn band_cover(x0: f64, x1: f64, period: f64, half: f64) -> f64 {
    if x1 - x0 < 1e-12 {
        // A sample exactly on the edge of the row: point-sample.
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

#[inline]
fn blob_inside(shape: &Ellipse, n: f64, e: f64, detail: f32) -> bool {
    shape.r2(n, e) < 0.75 + 0.5 * detail as f64
}

#[inline]
fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Whether two convex polygons (vertices in order) overlap, allowing a gap
/// of up to `margin` (separating-axis test).
pub fn convex_overlap(a: &[[f64; 2]], b: &[[f64; 2]], margin: f64) -> bool {
    let separated_along_edges = |p: &[[f64; 2]], q: &[[f64; 2]]| {
        (0..p.len()).any(|i| {
            let (u, v) = (p[i], p[(i + 1) % p.len()]);
            let (nx, ny) = (-(v[1] - u[1]), v[0] - u[0]);
            let len = nx.hypot(ny);
            if len < 1e-12 {
                return false;
            }
            let proj = |s: &[[f64; 2]]| {
                s.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), w| {
                        let d = (w[0] * nx + w[1] * ny) / len;
                        (lo.min(d), hi.max(d))
                    })
            };
            let ((alo, ahi), (blo, bhi)) = (proj(p), proj(q));
            ahi + margin < blo || bhi + margin < alo
        })
    };
    !(separated_along_edges(a, b) || separated_along_edges(b, a))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world() -> World {
        let plant = Plant::regular([0.0, 0.0], 0.0, 2, 20.0, 6.0, 2.0, 1.5);
        World::new(plant, Look::default()).unwrap()
    }

    #[test]
    fn rays_hit_panels_before_ground() {
        let w = world();
        let down = Vector3::new(0.0, 0.0, 1.0);
        let h = w.trace(&Vector3::new(5.0, 0.5, -30.0), &down, w.all_rows());
        assert!(matches!(h.unwrap().surface, Surface::Panel { row: 0, .. }));
        // Between the rows (row 2 is 6 m to the east): ground.
        let h = w.trace(&Vector3::new(5.0, 3.0, -30.0), &down, w.all_rows());
        assert_eq!(h.unwrap().surface, Surface::Ground);
        // Beyond the row's end.
        let h = w.trace(&Vector3::new(20.5, 0.0, -30.0), &down, w.all_rows());
        assert_eq!(h.unwrap().surface, Surface::Ground);
        assert!(w
            .trace(&Vector3::zeros(), &Vector3::new(1.0, 0.0, -0.1), &[])
            .is_none());
    }

    #[test]
    fn surface_at_a_point_and_its_temperature() {
        let w = world();
        let panel = w.surface_at(10.5, 0.4);
        assert!(matches!(panel.surface, Surface::Panel { row: 0, .. }));
        let ground = w.surface_at(10.5, 3.0);
        assert_eq!(ground.surface, Surface::Ground);
        // Default look: panels near 45 C, ground near 28 C.
        assert!((w.temperature_c(&panel, 0.05) - 45.0).abs() < 6.0);
        assert!((w.temperature_c(&ground, 0.05) - 28.0).abs() < 6.0);
    }

    #[test]
    fn shadow_falls_away_from_the_sun() {
        let mut w = world();
        // Sun in the west at 45 degrees: a 1.5 m panel shades 1.5 m east.
        w.look.sun = Sun {
            azimuth_rad: -std::f64::consts::FRAC_PI_2,
            elevation_rad: std::f64::consts::FRAC_PI_4,
            shadow_gain: 0.4,
        };
        w.look.ground = GroundLook::flat([100.0, 100.0, 100.0]);
        let g = |e: f64| {
            w.radiance(
                &Hit {
                    n: 10.0,
                    e,
                    surface: Surface::Ground,
                },
                0.05,
            )[0]
        };
        assert!((g(2.2) - 40.0).abs() < 1e-3, "east of the row: shadow");
        assert!((g(-1.2) - 100.0).abs() < 1e-3, "west of the row: sun");
        assert!((g(2.6) - 100.0).abs() < 1e-3, "beyond the shadow");
    }

    #[test]
    fn frames_and_modules_shade_differently() {
        let w = world();
        let panel = |along: f64, across: f64| {
            w.radiance(
                &Hit {
                    n: along,
                    e: across,
                    surface: Surface::Panel {
                        row: 0,
                        along,
                        across,
                    },
                },
                0.01,
            )
        };
        let frame = panel(3.01, 0.3);
        let cell = panel(3.5, 0.3);
        assert!(frame[0] > 120.0 && cell[2] < 120.0 && cell[2] > cell[0]);
        let t_frame = w.temperature_c(
            &Hit {
                n: 0.0,
                e: 0.0,
                surface: Surface::Panel {
                    row: 0,
                    along: 3.01,
                    across: 0.3,
                },
            },
            0.01,
        );
        assert!(t_frame < 45.0);
    }

    #[test]
    fn separating_axis_overlap() {
        let sq = |x: f64, y: f64| [[x, y], [x + 1.0, y], [x + 1.0, y + 1.0], [x, y + 1.0]];
        assert!(convex_overlap(&sq(0.0, 0.0), &sq(0.5, 0.5), 0.0));
        assert!(!convex_overlap(&sq(0.0, 0.0), &sq(1.5, 0.0), 0.0));
        assert!(convex_overlap(&sq(0.0, 0.0), &sq(1.5, 0.0), 0.6));
        let diamond = [[2.0, 0.0], [3.0, 1.0], [2.0, 2.0], [1.0, 1.0]];
        assert!(!convex_overlap(
            &[[0.0, 0.0], [1.2, 0.0], [0.0, 0.6]],
            &diamond,
            0.0
        ));
    }
}
