//! From straight edges to PV rows: keep the dominant orientation, pair
//! parallel edges into bands and keep the bands that look like rows.
//!
//! A row is a band between two long parallel edges of opposite polarity
//! (ground -> panel -> ground), whose interior is uniform and differs from
//! the ground on both sides. Module-frame lines across a row and roads or
//! fences at other angles fall out with the orientation filter; frame lines
//! *along* a row (two modules across) fail the test that the interior
//! differs from what lies beyond each edge.

use super::hough::{line_to_midline, EdgeLine};
use super::level::Level;
use rowpilot_core::MidLine;
use std::f32::consts::PI;

mod band;
mod config;
mod edges;
#[cfg(test)]
mod tests;

use band::*;
pub use config::RowConfig;
use edges::*;
pub use edges::{angle_diff, dominant_thetas};

/// Two bands that share an edge do not overlap: fitted edges of neighbouring
/// rows (or of a row and the strip beside it) agree within a pixel.
const SHARED_EDGE_PX: f32 = 1.0;

/// A line within this distance of a chosen row's edge is that edge, fitted
/// again from the same pixels.
const SAME_LINE_PX: f32 = 2.0;

/// The expected orientation of the rows, as a line normal angle theta in
/// [0, pi) and a tolerance, radians (from [`super::AnglePrior`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub theta: f32,
    pub tol: f32,
}

impl Prior {
    fn admits_theta(p: Option<Prior>, theta: f32, slack: f32) -> bool {
        p.is_none_or(|p| angle_diff(theta, p.theta).abs() <= p.tol + slack)
    }
}

/// A PV row seen in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowInView {
    pub midline: MidLine,
    /// The two edges, left then right along the common normal.
    pub left: EdgeLine,
    pub right: EdgeLine,
    pub left_midline: Option<MidLine>,
    pub right_midline: Option<MidLine>,
    /// Width across the row at the image's middle row, pixels.
    pub width_px: f32,
    /// Mean grey level inside the row minus outside (negative: dark row).
    pub contrast: f32,
    /// Perpendicular distance from the image centre to the mid-line.
    pub centre_distance_px: f32,
    /// Coherence of the texture inside across the row (module frames):
    /// near 1 for a row of modules, near 0 for ground.
    pub coherence: f32,
    pub confidence: f32,
}

/// Sampling access to the blurred grey image.
pub struct Gray<'a> {
    pub px: &'a [u8],
    pub width: usize,
    pub height: usize,
    /// The frame's level view, when its tilt is known: the texture
    /// profiles are sampled square to the row there ([`super::level`]).
    pub level: Option<Level>,
}

impl Gray<'_> {
    /// Grey level at centred coordinates, `None` outside the image.
    #[inline]
    fn at(&self, xc: f32, yc: f32) -> Option<f32> {
        let x = xc + self.width as f32 / 2.0;
        let y = yc + self.height as f32 / 2.0;
        if x < 0.0 || y < 0.0 || x >= self.width as f32 || y >= self.height as f32 {
            return None;
        }
        Some(self.px[y as usize * self.width + x as usize] as f32)
    }

    /// Grey level at a point of the level view (the frame's own centred
    /// coordinates without one), `None` outside the image.
    #[inline]
    fn at_level(&self, xl: f32, yl: f32) -> Option<f32> {
        match self.level {
            None => self.at(xl, yl),
            Some(l) => {
                let (x, y) = l.to_image(xl, yl)?;
                self.at(x, y)
            }
        }
    }

    /// Bilinear grey level at centred coordinates (pixel centres at
    /// half-integers), `None` outside the image.
    #[inline]
    fn at_bilinear(&self, xc: f32, yc: f32) -> Option<f32> {
        let x = xc + self.width as f32 / 2.0 - 0.5;
        let y = yc + self.height as f32 / 2.0 - 0.5;
        if x < 0.0 || y < 0.0 || x >= (self.width - 1) as f32 || y >= (self.height - 1) as f32 {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let i = y0 * self.width + x0;
        let p = |k: usize| self.px[k] as f32;
        let top = p(i) + fx * (p(i + 1) - p(i));
        let bot = p(i + self.width) + fx * (p(i + self.width + 1) - p(i + self.width));
        Some(top + fy * (bot - top))
    }
}

/// Candidate pairs, their score and the chosen rows, reused across frames.
#[derive(Debug, Default)]
pub struct RowGrouper {
    prior: Option<Prior>,
    near_prior: Vec<EdgeLine>,
    aligned: Vec<EdgeLine>,
    pairs: Vec<Candidate>,
    chosen: [Vec<RowInView>; 2],
    best: Vec<RowInView>,
    best_pairs: Vec<Candidate>,
    halves: Vec<RowInView>,
    pub rows: Vec<RowInView>,
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    score: f32,
    /// [`band_coherence`] of the band.
    coherence: f32,
    /// Sure only for its smooth interior (neither the pattern nor the colour
    /// would have made it a row): a row only beside another like it
    /// ([`has_sibling`]).
    by_smoothness: bool,
    row: RowInView,
}

/// Whether another band of `pairs` beside `c` (not overlapping it) has its
/// polarity and about its width and is at least a weak row: rows of a plant
/// repeat, a smooth road or a pond beside rough ground does not.
fn has_sibling(pairs: &[Candidate], c: &Candidate, cfg: &RowConfig) -> bool {
    let r = &c.row;
    let tol = cfg.smooth_sibling_width_tolerance;
    let alike = (1.0 - tol)..=(1.0 + tol);
    pairs.iter().any(|o| {
        let q = &o.row;
        (q.contrast > 0.0) == (r.contrast > 0.0)
            && q.confidence >= cfg.min_confidence * cfg.weak_confidence_factor
            && alike.contains(&(q.width_px / r.width_px))
            && (q.left.rho >= r.right.rho - SHARED_EDGE_PX
                || q.right.rho <= r.left.rho + SHARED_EDGE_PX)
    })
}

impl RowGrouper {
    pub fn new() -> Self {
        Self::default()
    }

    /// Group `lines` into rows; the rows, ordered left to right by `x_px`,
    /// are left in `self.rows`. Each candidate orientation is tried and
    /// the one whose rows score higher wins.
    ///
    /// `blueness`, for a natural-colour frame, is its blue-minus-red at the
    /// grey image's size: panels are bluer than the ground beside them.
    pub fn run(
        &mut self,
        cfg: &RowConfig,
        lines: &[EdgeLine],
        gray: &Gray,
        blueness: Option<&Gray>,
        prior: Option<Prior>,
    ) {
        self.best.clear();
        self.best_pairs.clear();
        self.prior = prior;
        let mut best_score = 0.0;
        let tol = cfg.orientation_tol_deg.to_radians();
        // With a prior, only lines near it vote for the orientation.
        self.near_prior.clear();
        self.near_prior.extend(
            lines
                .iter()
                .filter(|l| Prior::admits_theta(prior, l.theta, tol))
                .copied(),
        );
        let voters = std::mem::take(&mut self.near_prior);
        let thetas: [Option<f32>; 3] =
            dominant_thetas(&voters, tol, cfg.second_orientation_min_sep);
        for theta in thetas
            .into_iter()
            .take(cfg.orientations_tried as usize)
            .flatten()
        {
            let score = self.group_at(theta, cfg, lines, gray, blueness);
            if score > best_score {
                best_score = score;
                std::mem::swap(&mut self.best, &mut self.rows);
                // Kept for `candidates`; the next orientation clears `pairs`.
                std::mem::swap(&mut self.best_pairs, &mut self.pairs);
            }
        }
        self.near_prior = voters;
        std::mem::swap(&mut self.best, &mut self.rows);
    }
}

/// Whether a row's orientation is admitted by the prior (any, without).
fn admits(prior: Option<Prior>, row: &RowInView) -> bool {
    let Some(p) = prior else { return true };
    let th = (row.midline.angle_deg as f32).to_radians().rem_euclid(PI);
    angle_diff(th, p.theta).abs() <= p.tol
}

impl RowGrouper {
    /// Rows among the lines within tolerance of orientation `theta`, into
    /// `self.rows`; returns their total score.
    fn group_at(
        &mut self,
        theta: f32,
        cfg: &RowConfig,
        lines: &[EdgeLine],
        gray: &Gray,
        blueness: Option<&Gray>,
    ) -> f32 {
        self.rows.clear();
        self.pairs.clear();
        self.aligned.clear();
        let w = gray.width as f32;
        let tol = cfg.orientation_tol_deg.to_radians();
        self.aligned.extend(
            lines
                .iter()
                .filter(|l| angle_diff(l.theta, theta).abs() <= tol)
                .map(|l| aligned(l, theta)),
        );
        self.aligned.sort_by(|a, b| a.rho.total_cmp(&b.rho));
        let min_w = (cfg.min_width_frac * w).max(cfg.min_width_px);
        // Measured against the frame's extent across bands of this
        // orientation, at most its width: a band lying across a landscape
        // frame may span only its height, and module frames that far apart
        // across a row seen from above make just such a band.
        let across = w * theta.cos().abs() + gray.height as f32 * theta.sin().abs();
        let max_w = cfg.max_width_frac * across.min(w);
        for i in 0..self.aligned.len() {
            for j in i + 1..self.aligned.len() {
                let (a, b) = (self.aligned[i], self.aligned[j]);
                let width = b.rho - a.rho;
                if width < min_w {
                    continue;
                }
                if width > max_w {
                    break;
                }
                if let Some(c) = evaluate_band(a, b, cfg, gray, blueness) {
                    self.pairs.push(c);
                }
            }
        }
        // Best bands first; a band may not overlap one already taken. Bright
        // and dark bands are chosen apart: between two bright rows lies a
        // dark strip of ground with the same two edges, so a frame's rows are
        // the bright bands or the dark ones, never both.
        self.pairs.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut stats = [(0f32, 0f32, 0f32); 2]; // (score, cross density, count)
        for (k, bright) in [(0usize, true), (1, false)] {
            self.chosen[k].clear();
            for c in &self.pairs {
                let row = &c.row;
                if !fits_polarity(row, bright, cfg)
                    || row.confidence < cfg.min_confidence
                    || !admits(self.prior, row)
                    || (c.by_smoothness
                        && cfg.smooth_needs_sibling
                        && !has_sibling(&self.pairs, c, cfg))
                {
                    continue;
                }
                if !overlaps(&self.chosen[k], row.left.rho, row.right.rho) {
                    self.chosen[k].push(*row);
                    stats[k].0 += c.score;
                    stats[k].1 += c.coherence;
                    stats[k].2 += 1.0;
                }
            }
            // Rows of one plant are alike: once a row is sure, a weaker band
            // of the same polarity and width is a row too, one whose pattern
            // or contrast suffered (glare, shadow, a road).
            let Some(w_ref) = self.chosen[k].first().map(|r| r.width_px) else {
                continue;
            };
            for c in &self.pairs {
                let row = &c.row;
                if !fits_polarity(row, bright, cfg)
                    || row.confidence < cfg.min_confidence * cfg.weak_confidence_factor
                    || row.confidence >= cfg.min_confidence
                    || !admits(self.prior, row)
                    || !cfg.same_width().contains(&(row.width_px / w_ref))
                {
                    continue;
                }
                if !overlaps(&self.chosen[k], row.left.rho, row.right.rho) {
                    self.chosen[k].push(*row);
                }
            }
        }
        let coherence = |k: usize| stats[k].1 / stats[k].2.max(1.0);
        let pick = if stats[1].2 == 0.0 {
            0
        } else if stats[0].2 == 0.0 {
            1
        } else if coherence(0) > coherence(1) + cfg.polarity_coherence_margin {
            // PV rows carry module frames across them; ground does not.
            0
        } else if coherence(1) > coherence(0) + cfg.polarity_coherence_margin {
            1
        } else if stats[0].0 >= stats[1].0 {
            0
        } else {
            1
        };
        self.rows.extend_from_slice(&self.chosen[pick]);
        self.join_halves(cfg, gray);
        self.complete_by_width(cfg, gray, blueness, pick == 0);
        for r in &mut self.rows {
            tighten(r, cfg, gray);
        }
        // Rows of one plant share a width (perspective changes it by a few
        // per cent across the frame): a band far from the width of the most
        // confident row is a strip between frame lines, a row merged with
        // its shadow or a road, and is dropped.
        if let Some(best) = self
            .rows
            .iter()
            .max_by(|a, b| a.confidence.total_cmp(&b.confidence))
        {
            let w_ref = best.width_px;
            let plant = cfg.plant_width_min_ratio..=cfg.plant_width_max_ratio;
            self.rows.retain(|r| plant.contains(&(r.width_px / w_ref)));
        }
        self.rows
            .sort_by(|a, b| a.midline.x_px.total_cmp(&b.midline.x_px));
        stats[pick].0
    }

    /// Rows two modules across whose middle frame line was taken for an
    /// edge: each chosen row is tried as one half, with the far edge of the
    /// other half looked for among the lines beyond its edge (with the
    /// polarity of an outer row edge, `second_half_*` of its width away). Modules differ in
    /// brightness (and temperature) from their neighbours across, so the
    /// pattern is tested in each half on its own: the other half must show
    /// it, the whole band must step in grey level to the ground on both
    /// outer sides like the half does, and its two halves be of one grey.
    /// The whole row then replaces the half and any chosen row inside it.
    fn join_halves(&mut self, cfg: &RowConfig, gray: &Gray) {
        self.halves.clear();
        self.halves.extend_from_slice(&self.rows);
        self.halves
            .sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        let (gw, gh) = (gray.width as u32, gray.height as u32);
        let halves = std::mem::take(&mut self.halves);
        for &r in &halves {
            // Already absorbed into a whole row.
            if !self
                .rows
                .iter()
                .any(|x| x.left.rho == r.left.rho && x.right.rho == r.right.rho)
            {
                continue;
            }
            let w = r.width_px;
            let sign = r.contrast.signum();
            let mut best: Option<(f32, RowInView)> = None;
            for dir in [1.0f32, -1.0] {
                let near = if dir > 0.0 { r.right } else { r.left };
                for c in &self.aligned {
                    let d = (c.rho - near.rho) * dir;
                    // An outer row edge: grey rises into the row from the
                    // ground (ground -> row -> ground along the normal).
                    if c.polarity as f32 != -dir * sign
                        || d < cfg.second_half_min_frac * w
                        || d > cfg.second_half_max_frac * w
                    {
                        continue;
                    }
                    let (a, b) = if dir > 0.0 {
                        (r.left, *c)
                    } else {
                        (*c, r.right)
                    };
                    let (t0, t1) = (a.t_min.max(b.t_min), a.t_max.min(b.t_max));
                    if t1 - t0 < cfg.min_overlap_frac * gray.height as f32 {
                        continue;
                    }
                    let (oa, ob) = if dir > 0.0 { (near, *c) } else { (*c, near) };
                    let other = band_coherence(&oa, &ob, t0, t1, gray).inside;
                    if other < cfg.second_half_min_coherence {
                        continue;
                    }
                    let Some(st) = band_stats(&a, &b, t0, t1, gray) else {
                        continue;
                    };
                    let steps = [st.left, st.right];
                    let ok_side = |s: Option<f32>| s.is_none_or(|v| v * sign >= cfg.min_contrast);
                    let n = steps.iter().flatten().count().max(1) as f32;
                    let contrast = steps.iter().flatten().sum::<f32>() / n;
                    if !ok_side(st.left)
                        || !ok_side(st.right)
                        || st.halves > cfg.second_half_max_grey_diff * contrast.abs()
                    {
                        continue;
                    }
                    let Some(midline) =
                        line_to_midline(0.5 * (a.theta + b.theta), 0.5 * (a.rho + b.rho), gw, gh)
                    else {
                        continue;
                    };
                    let whole = RowInView {
                        midline,
                        left: a,
                        right: b,
                        left_midline: a.midline(gw, gh),
                        right_midline: b.midline(gw, gh),
                        width_px: b.rho - a.rho,
                        contrast,
                        centre_distance_px: (0.5 * (a.rho + b.rho)).abs(),
                        coherence: r.coherence.min(other),
                        confidence: r.confidence,
                    };
                    if !admits(self.prior, &whole) {
                        continue;
                    }
                    let q = other * contrast.abs().min(cfg.score_max_contrast);
                    if best.is_none_or(|(bq, _)| q > bq) {
                        best = Some((q, whole));
                    }
                }
            }
            if let Some((_, whole)) = best {
                let (lo, hi) = (whole.left.rho, whole.right.rho);
                // The halves, and anything else the whole row covers.
                self.rows.retain(|x| {
                    !(x.left.rho < hi - SHARED_EDGE_PX && x.right.rho > lo + SHARED_EDGE_PX)
                });
                self.rows.push(whole);
            }
        }
        self.halves = halves;
    }

    /// Rows whose second edge was never found as a line: next to a shadow,
    /// or to ground of the panels' own grey level, the edge is too weak for
    /// the Hough transform, but where a sure row gives the width, the
    /// strongest grey step about one width from a long edge is looked for
    /// and the band tested like any other. Its polarity must be the frame's
    /// (`bright`), unless every row so far would go with either (grey levels
    /// close to the ground's, a clear pattern): then the frame's polarity is
    /// not known yet, and the first completed row of a sure polarity sets it.
    fn complete_by_width(
        &mut self,
        cfg: &RowConfig,
        gray: &Gray,
        blueness: Option<&Gray>,
        bright: bool,
    ) {
        let either = |r: &RowInView| fits_polarity(r, true, cfg) && fits_polarity(r, false, cfg);
        let mut polarity = if self.rows.iter().all(either) {
            None
        } else {
            Some(bright)
        };
        let Some(w_ref) = self
            .rows
            .iter()
            .max_by(|a, b| a.confidence.total_cmp(&b.confidence))
            .map(|r| r.width_px)
        else {
            return;
        };
        let min_len = cfg.min_overlap_frac * gray.height as f32;
        for i in 0..self.aligned.len() {
            let l = self.aligned[i];
            if l.coverage < cfg.lone_edge_min_coverage || l.length() < min_len {
                continue;
            }
            let used = self.rows.iter().any(|r| {
                (r.left.rho - l.rho).abs() < SAME_LINE_PX
                    || (r.right.rho - l.rho).abs() < SAME_LINE_PX
            });
            if used {
                continue;
            }
            for dir in [-1.0f32, 1.0] {
                let (lo, hi) = if dir > 0.0 {
                    (l.rho, l.rho + w_ref)
                } else {
                    (l.rho - w_ref, l.rho)
                };
                if overlaps(&self.rows, lo, hi) {
                    continue;
                }
                let same = cfg.same_width();
                let Some((d, step)) = strongest_step(
                    &l,
                    dir,
                    same.start() * w_ref,
                    same.end() * w_ref,
                    l.t_min,
                    l.t_max,
                    gray,
                ) else {
                    continue;
                };
                if step < cfg.lone_edge_min_step {
                    continue;
                }
                let Some(other) = parallel_edge(&l, dir, d, l.t_min, l.t_max, cfg, gray) else {
                    continue;
                };
                let (a, b) = if dir > 0.0 { (l, other) } else { (other, l) };
                let Some(c) = evaluate_band(a, b, cfg, gray, blueness) else {
                    continue;
                };
                let row = c.row;
                if polarity.is_none_or(|b| fits_polarity(&row, b, cfg))
                    && row.coherence >= cfg.lone_edge_min_coherence
                    && row.confidence >= cfg.weak_confidence_factor * cfg.min_confidence
                    && admits(self.prior, &row)
                    && same.contains(&(row.width_px / w_ref))
                {
                    if polarity.is_none() && !either(&row) {
                        polarity = Some(row.contrast > 0.0);
                    }
                    self.rows.push(row);
                    break;
                }
            }
        }
    }

    /// Every band considered at the chosen orientation on the last frame,
    /// accepted or not (for tuning and debug overlays).
    pub fn candidates(&self) -> impl Iterator<Item = &RowInView> {
        self.best_pairs.iter().map(|c| &c.row)
    }

    /// Index of the row nearest the image centre.
    pub fn nearest_centre(&self) -> Option<usize> {
        self.rows
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.centre_distance_px.total_cmp(&b.1.centre_distance_px))
            .map(|(i, _)| i)
    }
}
