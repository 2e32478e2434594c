//! The panels in a live frame: module frames and cell lines box-filtered
//! through coverage tables per pixel footprint, and a panel point's colour.

use super::LiveRenderer;
use crate::world::noise::hash_unit;
use crate::world::{band_cover, RowFrame};

/// Resolution of the frame and cell-line coverage tables, metres.
const LUT_RES_M: f64 = 1e-3;
/// Pixel footprints closer than this share their coverage tables.
const FP_QUANTUM_M: f64 = 2.5e-4;

/// Coverage tables of one axis of a module: (frame, cell line) fraction of
/// a pixel footprint centred at each offset inside the module.
pub(super) struct AxisLut {
    cover: Vec<[f32; 2]>,
}

impl AxisLut {
    pub(super) fn new(period_m: f64, frame_m: f64, cell_m: f64, cell_line_m: f64, fp: f64) -> Self {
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

impl LiveRenderer {
    /// Colour of a panel point (`along`, `across` inside the row):
    /// module variation, frames and cell lines box-filtered over a pixel, as
    /// the world shades panels. `module` caches the last module's
    /// brightness: consecutive pixels mostly fall in the same module.
    #[inline]
    pub(super) fn panel_rgb(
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
    pub(super) fn prepare_luts(&mut self, fp: f64) {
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
}
