//! A band between two parallel edges, weighed as a row: its brightness
//! inside and beyond each edge, how coherent it is along its length, its
//! edges tightened to the panels, and the verdict on whether it is a row.

use super::*;

/// Band-passed profiles are compared over at least this many samples: fewer
/// give a correlation that is noise (and a quarter of the band's length
/// shorter than this is not measured on its own).
const MIN_PROFILE_SAMPLES: usize = 16;

/// A band-passed profile whose mean square is below this (a quarter of a
/// grey level squared) is flat: no structure at all, so it says nothing
/// either way.
const FLAT_MEAN_SQUARE: f32 = 0.25;

/// The profiles beyond each edge are taken this fraction of the band's width
/// past it, within `OUT_PROFILE_GAP_PX`: past the edge's blur, not yet at
/// the next row.
const OUT_PROFILE_GAP_FRAC: f32 = 0.15;
const OUT_PROFILE_GAP_PX: (f32, f32) = (3.0, 12.0);

/// The ground beside a band is sampled on two strips, this fraction of its
/// width and twice that past each edge, the gap within `SIDE_STRIP_GAP_PX`:
/// a guard of a few pixels past the edge blur, then a strip.
const SIDE_STRIP_GAP_FRAC: f32 = 0.2;
const SIDE_STRIP_GAP_PX: (f32, f32) = (2.5, 10.0);

/// Where the band is narrower than this, its inside cannot be sampled apart
/// from its edges.
const MIN_SAMPLED_WIDTH_PX: f32 = 2.0;

/// A band's grey levels need this many positions along it seen whole inside,
/// and as many samples beyond its edges together ...
const MIN_INSIDE_SAMPLES: f32 = 6.0;
/// ... and a side is measured only with this many samples of its own (a
/// row at the border has none on one side).
const MIN_SIDE_SAMPLES: f32 = 3.0;

/// A line's unit normal and offset, computed once for the many samples
/// taken across it.
#[derive(Clone, Copy)]
pub(super) struct Normal {
    pub(super) c: f32,
    pub(super) s: f32,
    pub(super) rho: f32,
}

impl Normal {
    pub(super) fn of(l: &EdgeLine) -> Self {
        let (s, c) = l.theta.sin_cos();
        Self { c, s, rho: l.rho }
    }

    /// Where the normal through point `m` (direction `n`) meets the line, as
    /// the signed distance from `m`.
    #[inline]
    pub(super) fn cross_at(&self, m: (f32, f32), n: (f32, f32)) -> f32 {
        (self.rho - (self.c * m.0 + self.s * m.1)) / (self.c * n.0 + self.s * n.1)
    }
}

/// Where the normal through point `m` (direction `n`) meets line `l`, as
/// the signed distance from `m`.
#[inline]
pub(super) fn cross_at(l: &EdgeLine, m: (f32, f32), n: (f32, f32)) -> f32 {
    Normal::of(l).cross_at(m, n)
}

pub(super) struct BandStats {
    /// Inside minus outside, grey levels, per side (None: off the image).
    pub(super) left: Option<f32>,
    pub(super) right: Option<f32>,
    /// Difference between the two halves of the inside, grey levels.
    pub(super) halves: f32,
    /// Mean grey level inside, and its least part (of six strips across)
    /// below that mean (at most 0).
    pub(super) inside: f32,
    pub(super) inside_low: f32,
}

/// How much the band looks like a row of modules rather than ground, and
/// whether that texture stops at each edge.
///
/// The frames and gaps between modules cross the whole row, so inside a row
/// two grey-level profiles taken along the band, at a quarter and three
/// quarters of its width, rise and fall together (`inside` near 1); ground
/// texture is not coherent over half a row's width (about 0). Just outside a
/// true row edge the profile no longer follows the inside one (`left_out`,
/// `right_out` low), which tells a row edge from a frame line inside the
/// row even where a shadow beside the row is as dark as the panels.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Coherence {
    pub(super) inside: f32,
    /// The two halves' own coherence: near `a` and near `b`.
    pub(super) a_span: f32,
    pub(super) b_span: f32,
    pub(super) left_out: Option<f32>,
    pub(super) right_out: Option<f32>,
    /// Root mean square of the band-passed profiles inside, and just beyond
    /// each edge (None: off the image), grey levels.
    pub(super) rough_in: f32,
    pub(super) rough_left: Option<f32>,
    pub(super) rough_right: Option<f32>,
}

#[allow(clippy::needless_range_loop)] // six profiles filled per sample
pub(super) fn band_coherence(a: &EdgeLine, b: &EdgeLine, t0: f32, t1: f32, g: &Gray) -> Coherence {
    // In a tilted frame the module frames cross the row askew: sample the
    // profiles in the level view, where they cross it square.
    let level = g.level.and_then(|l| {
        let (la, lb) = (l.line(a)?, l.line(b)?);
        let (u0, u1) = l.span((a, b), (&la, &lb), t0, t1)?;
        Some((la, lb, u0, u1))
    });
    let (a, b, t0, t1) = match level {
        Some((la, lb, u0, u1)) => (la, lb, u0, u1),
        None => (*a, *b, t0, t1),
    };
    let (a, b) = (&a, &b);
    let (na, nb) = (Normal::of(a), Normal::of(b));
    const N: usize = 256;
    // Band-pass: a sample against its neighbours this far along the band,
    // which keeps frame lines a few pixels wide and drops slow shading.
    const LAG: usize = 4;
    let th = 0.5 * (a.theta + b.theta);
    let (s, c) = th.sin_cos();
    let n = (c, s);
    let rho = 0.5 * (a.rho + b.rho);
    let len = t1 - t0;
    let count = (len as usize).clamp(MIN_PROFILE_SAMPLES, N);
    let step = len / count as f32;
    // Profiles: outside left, four inside (near each edge and either side
    // of the middle, where a frame between two modules across may run),
    // outside right; NaN where off-image.
    const FR: [f32; 4] = [0.12, 0.4, 0.6, 0.88];
    let mut prof = [[f32::NAN; N]; 6];
    for i in 0..count {
        let t = t0 + (i as f32 + 0.5) * step;
        let m = (rho * c - t * s, rho * s + t * c);
        let sa = na.cross_at(m, n);
        let sb = nb.cross_at(m, n);
        let w = sb - sa;
        let gap = (OUT_PROFILE_GAP_FRAC * w).clamp(OUT_PROFILE_GAP_PX.0, OUT_PROFILE_GAP_PX.1);
        let offsets = [
            sa - gap,
            sa + FR[0] * w,
            sa + FR[1] * w,
            sa + FR[2] * w,
            sa + FR[3] * w,
            sb + gap,
        ];
        for (k, d) in offsets.into_iter().enumerate() {
            if let Some(v) = g.at_level(m.0 + d * n.0, m.1 + d * n.1) {
                prof[k][i] = v;
            }
        }
    }
    let mut hp = [[f32::NAN; N]; 6];
    for k in 0..6 {
        for i in LAG..count.saturating_sub(LAG) {
            hp[k][i] = prof[k][i] - 0.5 * (prof[k][i - LAG] + prof[k][i + LAG]);
        }
    }
    let corr_in = |x: &[f32], y: &[f32]| -> Option<f32> {
        let (mut sxy, mut sxx, mut syy, mut cnt) = (0f32, 0f32, 0f32, 0usize);
        for (&p, &q) in x.iter().zip(y) {
            if p.is_nan() || q.is_nan() {
                continue;
            }
            sxy += p * q;
            sxx += p * p;
            syy += q * q;
            cnt += 1;
        }
        if cnt < MIN_PROFILE_SAMPLES {
            return None;
        }
        if sxx < FLAT_MEAN_SQUARE * cnt as f32 || syy < FLAT_MEAN_SQUARE * cnt as f32 {
            return Some(0.0);
        }
        Some(sxy / (sxx * syy).sqrt())
    };
    let corr = |x: &[f32; N], y: &[f32; N]| corr_in(&x[..count], &y[..count]);
    let rms = |x: &[f32; N]| -> Option<f32> {
        let (mut sq, mut cnt) = (0f32, 0usize);
        for &p in x[..count].iter().filter(|p| !p.is_nan()) {
            sq += p * p;
            cnt += 1;
        }
        (cnt >= MIN_PROFILE_SAMPLES).then(|| (sq / cnt as f32).sqrt())
    };
    let inside_rms = hp[1..5].iter().filter_map(rms);
    let (mut rough_in, mut n_in) = (0f32, 0f32);
    for r in inside_rms {
        rough_in += r;
        n_in += 1.0;
    }
    let rough_in = rough_in / n_in.max(1.0);
    // The pattern must repeat along the row: correlation in each quarter of
    // the length, the second lowest of the four kept (one quarter may be
    // lost to glare). A road crossed by a track or two is coherent at those
    // crossings only.
    let spread = |x: &[f32; N], y: &[f32; N]| -> f32 {
        let q = count / 4;
        if q < MIN_PROFILE_SAMPLES {
            return corr(x, y).unwrap_or(0.0);
        }
        let mut c = [0f32; 4];
        for (k, ck) in c.iter_mut().enumerate() {
            let r = k * q..(k + 1) * q;
            *ck = corr_in(&x[r.clone()], &y[r]).unwrap_or(0.0);
        }
        c.sort_by(f32::total_cmp);
        c[1]
    };
    // Both spans must be coherent: a row merged with the shadow beside it
    // has no module pattern in its outer part.
    let a_span = spread(&hp[1], &hp[3]);
    let b_span = spread(&hp[2], &hp[4]);
    Coherence {
        inside: a_span.min(b_span),
        a_span,
        b_span,
        left_out: corr(&hp[0], &hp[1]),
        right_out: corr(&hp[4], &hp[5]),
        rough_in,
        rough_left: rms(&hp[0]),
        rough_right: rms(&hp[5]),
    }
}

/// Mean grey levels inside the band between `a` and `b` and just outside
/// each edge, sampled along the part of the mid-line where both edges are
/// seen.
pub(super) fn band_stats(
    a: &EdgeLine,
    b: &EdgeLine,
    t0: f32,
    t1: f32,
    g: &Gray,
) -> Option<BandStats> {
    let (na, nb) = (Normal::of(a), Normal::of(b));
    let th = 0.5 * (a.theta + b.theta);
    let (s, c) = th.sin_cos();
    let n = (c, s);
    let rho = 0.5 * (a.rho + b.rho);
    const ALONG: usize = 24;
    // Off the middle, where the frame between two modules across runs.
    const FRACS: [f32; 6] = [0.15, 0.27, 0.39, 0.61, 0.73, 0.85];
    let mut inner = [0f32; 6];
    let mut inner_n = 0f32;
    let (mut left, mut right, mut ln, mut rn) = (0f32, 0f32, 0f32, 0f32);
    for i in 0..ALONG {
        let t = t0 + (t1 - t0) * (i as f32 + 0.5) / ALONG as f32;
        let m = (rho * c - t * s, rho * s + t * c);
        let sa = na.cross_at(m, n);
        let sb = nb.cross_at(m, n);
        let w = sb - sa;
        if w <= MIN_SAMPLED_WIDTH_PX {
            continue;
        }
        let mut vals = [0f32; 6];
        let mut seen = true;
        for (v, f) in vals.iter_mut().zip(FRACS) {
            let d = sa + f * w;
            match g.at(m.0 + d * n.0, m.1 + d * n.1) {
                Some(x) => *v = x,
                None => seen = false,
            }
        }
        if seen {
            for (acc, x) in inner.iter_mut().zip(vals) {
                *acc += x;
            }
            inner_n += 1.0;
        }
        let gap = (SIDE_STRIP_GAP_FRAC * w).clamp(SIDE_STRIP_GAP_PX.0, SIDE_STRIP_GAP_PX.1);
        for k in [1.0f32, 2.0] {
            if let Some(v) = g.at(m.0 + (sa - gap * k) * n.0, m.1 + (sa - gap * k) * n.1) {
                left += v;
                ln += 1.0;
            }
            if let Some(v) = g.at(m.0 + (sb + gap * k) * n.0, m.1 + (sb + gap * k) * n.1) {
                right += v;
                rn += 1.0;
            }
        }
    }
    if inner_n < MIN_INSIDE_SAMPLES || ln + rn < MIN_INSIDE_SAMPLES {
        return None;
    }
    for v in &mut inner {
        *v /= inner_n;
    }
    let mean_in = inner.iter().sum::<f32>() / 6.0;
    let side = |sum: f32, cnt: f32| {
        if cnt >= MIN_SIDE_SAMPLES {
            Some(mean_in - sum / cnt)
        } else {
            None
        }
    };
    let (left, right) = (side(left, ln), side(right, rn));
    if left.is_none() && right.is_none() {
        return None;
    }
    // A row merged with its shadow (or two rows with the strip between)
    // has halves of different grey; one thin frame line inside a row moves
    // one sample of three.
    let halves = ((inner[0] + inner[1] + inner[2]) - (inner[3] + inner[4] + inner[5])).abs() / 3.0;
    let low = inner.iter().copied().fold(f32::MAX, f32::min);
    Some(BandStats {
        left,
        right,
        halves,
        inside: mean_in,
        inside_low: low - mean_in,
    })
}

/// Move an edge of a chosen row inwards where the module pattern stops short
/// of it: a strip of shadow as dark as the panels, too narrow to spoil the
/// band's coherence, still shifts the mid-line by half its width.
pub(super) fn tighten(r: &mut RowInView, cfg: &RowConfig, g: &Gray) {
    let (t0, t1) = (
        r.left.t_min.max(r.right.t_min),
        r.left.t_max.min(r.right.t_max),
    );
    if r.coherence < cfg.pattern_min_coherence {
        if let Some((from_a, cut)) = trim_to_smoothness(&r.left, &r.right, t0, t1, cfg, g) {
            let (a, b) = if from_a {
                (cut, r.right)
            } else {
                (r.left, cut)
            };
            set_edges(r, a, b, g);
        }
    }
    let before = band_coherence(&r.left, &r.right, t0, t1, g).inside;
    for from_left in [true, false] {
        let Some(cut) = trim_to_pattern(&r.left, &r.right, t0, t1, cfg, g, from_left) else {
            continue;
        };
        let (a, b) = if from_left {
            (r.left, cut)
        } else {
            (cut, r.right)
        };
        let width = b.rho - a.rho;
        if width > r.width_px - cfg.tighten_min_cut_px
            || width < (1.0 - cfg.tighten_max_cut_frac) * r.width_px
        {
            continue;
        }
        if band_coherence(&a, &b, t0, t1, g).inside < before - cfg.tighten_max_coherence_loss {
            continue;
        }
        set_edges(r, a, b, g);
    }
}

/// Give a row new edges, and the mid-line and width they make.
fn set_edges(r: &mut RowInView, a: EdgeLine, b: EdgeLine, g: &Gray) {
    let (w, h) = (g.width as u32, g.height as u32);
    let Some(midline) = line_to_midline(0.5 * (a.theta + b.theta), 0.5 * (a.rho + b.rho), w, h)
    else {
        return;
    };
    r.midline = midline;
    r.left = a;
    r.right = b;
    r.left_midline = a.midline(w, h);
    r.right_midline = b.midline(w, h);
    r.width_px = b.rho - a.rho;
    r.centre_distance_px = (0.5 * (a.rho + b.rho)).abs();
}

/// Whether the band `lo..hi` (offsets along the rows' normal) overlaps a
/// row already taken; sharing an edge is not overlapping.
pub(super) fn overlaps(rows: &[RowInView], lo: f32, hi: f32) -> bool {
    rows.iter()
        .any(|r| lo < r.right.rho - SHARED_EDGE_PX && hi > r.left.rho + SHARED_EDGE_PX)
}

/// Whether a band belongs with the frame's bright rows (or dark ones). A row
/// whose grey level is close to the ground's (blue panels on dark soil) but
/// which shows the module pattern clearly goes with either: its polarity is
/// noise, its texture is not.
pub(super) fn fits_polarity(row: &RowInView, bright: bool, cfg: &RowConfig) -> bool {
    (row.contrast > 0.0) == bright
        || (row.contrast.abs() < cfg.either_polarity_max_contrast
            && row.coherence >= cfg.either_polarity_min_coherence)
}

/// Test the band between `a` and `b` (ordered along the shared normal) as a
/// row: grey steps, texture, the shadow cut, and its confidence.
pub(super) fn evaluate_band(
    mut a: EdgeLine,
    mut b: EdgeLine,
    cfg: &RowConfig,
    gray: &Gray,
    blueness: Option<&Gray>,
) -> Option<Candidate> {
    let (w, h) = (gray.width as f32, gray.height as f32);
    let min_overlap = cfg.min_overlap_frac * h;
    let min_w = (cfg.min_width_frac * w).max(cfg.min_width_px);
    let (mut t0, mut t1) = (a.t_min.max(b.t_min), a.t_max.min(b.t_max));
    if t1 - t0 < min_overlap {
        // A wide row crossing the frame diagonally shows one edge at the
        // top of the frame and the other at the bottom: its band is seen
        // over the union of the two, the image clipping the rest.
        let (u0, u1) = (a.t_min.min(b.t_min), a.t_max.max(b.t_max));
        if (b.rho - a.rho) < cfg.diagonal_min_width_frac * w
            || u1 - u0 < cfg.diagonal_min_seen_factor * min_overlap
        {
            return None;
        }
        (t0, t1) = (u0, u1);
    }
    let mut st = band_stats(&a, &b, t0, t1, gray)?;
    // A row differs in grey level from the ground on at least
    // one side (the sunlit one); the costlier texture measures
    // are only worth taking for bands that do.
    let step_max = st
        .left
        .unwrap_or(0.0)
        .abs()
        .max(st.right.unwrap_or(0.0).abs());
    if step_max < cfg.min_contrast {
        return None;
    }
    let mut coh = band_coherence(&a, &b, t0, t1, gray);
    // Half the band carries the module pattern, half not: the
    // row and the shadow beside it; cut the band where the
    // pattern stops.
    if coh.inside < cfg.pattern_min_coherence
        && coh.a_span.max(coh.b_span) >= cfg.shadow_cut_min_half_coherence
    {
        let from_a = coh.a_span >= coh.b_span;
        if let Some(cut) = trim_to_pattern(&a, &b, t0, t1, cfg, gray, from_a) {
            let (na, nb) = if from_a { (a, cut) } else { (cut, b) };
            if let Some(nst) = band_stats(&na, &nb, t0, t1, gray) {
                let ncoh = band_coherence(&na, &nb, t0, t1, gray);
                if ncoh.inside >= cfg.pattern_min_coherence {
                    (a, b, st, coh) = (na, nb, nst, ncoh);
                }
            }
        }
    }
    let width = b.rho - a.rho;
    if width < min_w {
        return None;
    }
    // Bright or dark row: the sign of the larger grey step.
    let steps = [st.left, st.right];
    let sum: f32 = steps.iter().flatten().sum();
    let bright = sum > 0.0;
    let sign = if bright { 1.0 } else { -1.0 };
    // Each side must differ from the row: in grey level (with
    // the edge's polarity agreeing: ground -> row -> ground), or,
    // where a shadow is as dark as the panels, in texture (the
    // module pattern stops at the edge).
    let texture = |out: Option<f32>| match out {
        Some(o) if coh.inside >= cfg.pattern_min_coherence => {
            cfg.texture_step_scale * (coh.inside - o.max(0.0))
        }
        _ => 0.0,
    };
    let grey = |step: Option<f32>, edge: &EdgeLine, rising_into_row: i8| match step {
        Some(d) if d * sign > 0.0 && edge.polarity == rising_into_row * sign as i8 => d.abs(),
        _ => 0.0,
    };
    let side_l = grey(st.left, &a, 1).max(texture(coh.left_out));
    let side_r = grey(st.right, &b, -1).max(texture(coh.right_out));
    let side_min = match (st.left, st.right) {
        (Some(_), Some(_)) => side_l.min(side_r),
        // A row at the image border: only one side is seen.
        (Some(_), None) => cfg.one_side_seen_factor * side_l,
        _ => cfg.one_side_seen_factor * side_r,
    };
    let contrast = sum / steps.iter().flatten().count() as f32;
    if side_min < cfg.min_contrast {
        return None;
    }
    // Relative to the contrast, but not to a vanishing one: a row of blue
    // panels on soil of its own grey level has next to none.
    let nonuniform = st.halves / contrast.abs().max(cfg.uniformity_min_contrast);
    let contrast_q = (side_min / cfg.full_confidence_contrast).min(1.0);
    let cover_q = (a.coverage * b.coverage).powf(cfg.edge_coverage_exponent);
    let overlap_q = ((t1 - t0) / (cfg.full_confidence_seen_frac * h)).min(1.0);
    let uniform_q = (1.0 - cfg.halves_difference_weight * nonuniform).clamp(0.0, 1.0);
    // PV rows show their module pattern; ground, roads and the
    // strips between rows do not (docs/vision.md: measured).
    let texture_q = ((coh.inside - cfg.texture_zero_coherence)
        / (cfg.texture_full_coherence - cfg.texture_zero_coherence))
        .clamp(cfg.texture_min_factor, 1.0);
    // Or their smoothness, where the pattern is not resolved: a row of
    // modules the camera cannot resolve is a flat surface, the ground beside
    // it (grass, soil, gravel) is not; the strip of ground between two such
    // rows is the rougher band of the two.
    let rough_out = match (coh.rough_left, coh.rough_right) {
        (Some(l), Some(r)) => Some(l.max(r)),
        (l, r) => l.or(r),
    };
    let smooth_q = match rough_out {
        Some(o) if o >= cfg.smooth_min_ground_rms && texture_q < 1.0 => {
            let s = 1.0 - coh.rough_in / o;
            cfg.smooth_max_factor
                * ((s - cfg.smooth_zero) / (cfg.smooth_full - cfg.smooth_zero)).clamp(0.0, 1.0)
        }
        _ => 0.0,
    };
    // Or their colour, where the pattern is not resolved: blue, and bluer
    // than the ground on every side seen across all its width (a band of
    // two rows and the ground between is not; a grey road on brown soil is
    // bluer than the soil, but not blue).
    // (Not measured where the pattern already gives the full factor.)
    let blueness = blueness.filter(|_| texture_q < 1.0);
    let texture_q = match blueness.and_then(|g| band_stats(&a, &b, t0, t1, g)) {
        Some(bs) if bs.inside >= 128.0 + cfg.colour_min_blueness => {
            let step = match (bs.left, bs.right) {
                (Some(l), Some(r)) => l.min(r),
                (l, r) => l.or(r).unwrap_or(0.0),
            } + bs.inside_low;
            let colour_q = ((step - cfg.colour_zero_step)
                / (cfg.colour_full_step - cfg.colour_zero_step))
                .clamp(0.0, 1.0);
            texture_q.max(colour_q)
        }
        _ => texture_q,
    };
    let others = contrast_q.sqrt() * cover_q * overlap_q.sqrt() * uniform_q;
    let by_smoothness = smooth_q > texture_q && others * texture_q < cfg.min_confidence;
    let conf = (others * texture_q.max(smooth_q)).clamp(0.0, 1.0);
    let th = 0.5 * (a.theta + b.theta);
    let rho = 0.5 * (a.rho + b.rho);
    let midline = line_to_midline(th, rho, gray.width as u32, gray.height as u32)?;
    let row = RowInView {
        midline,
        left: a,
        right: b,
        left_midline: a.midline(gray.width as u32, gray.height as u32),
        right_midline: b.midline(gray.width as u32, gray.height as u32),
        width_px: width,
        contrast,
        centre_distance_px: rho.abs(),
        coherence: coh.inside,
        confidence: conf,
    };
    Some(Candidate {
        score: conf * side_min.min(cfg.score_max_contrast),
        coherence: coh.inside,
        by_smoothness,
        row,
    })
}
