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
use rowpilot_core::MidLine;
use std::f32::consts::PI;

/// Parameters of the row grouping.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RowConfig {
    /// Lines within this angle of the dominant orientation are row-edge
    /// candidates, degrees (perspective from 6 degrees of tilt bends
    /// parallel rows by up to ~3 degrees across the frame).
    pub orientation_tol_deg: f32,
    /// Row width bounds, as fractions of the image width.
    pub min_width_frac: f32,
    pub max_width_frac: f32,
    /// Minimum row width in working pixels whatever the image size (18 px
    /// of a 640 px frame, which is worked at half size). Narrower bands
    /// cannot be told from the ruts of a track or a fence's shadow: the
    /// texture test compares profiles a few tenths of the width apart, and
    /// below this the 5x5 blur alone makes them agree (docs/perf.md:
    /// measured).
    pub min_width_px: f32,
    /// Minimum grey-level difference between the row and the ground on
    /// each side.
    pub min_contrast: f32,
    /// Minimum length both edges are seen together, fraction of the image
    /// height.
    pub min_overlap_frac: f32,
    /// A detection below this confidence is reported as no row.
    pub min_confidence: f32,
    /// A row two modules across shows the frame line between them along its
    /// middle, an edge as long and straight as the row's own: a band found
    /// between one outer edge and that middle line is half a row. The other
    /// half is looked for beyond the middle line, its far edge at this
    /// fraction of the half's width at least (from the middle line) ...
    pub second_half_min_frac: f32,
    /// ... and at most this (perspective and a frame line a few pixels wide
    /// move it).
    pub second_half_max_frac: f32,
    /// The other half must show the module pattern at least this coherent
    /// ([`band_coherence`]): a half next to a strip of ground or shadow of
    /// its own width is not one.
    pub second_half_min_coherence: f32,
}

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

impl Default for RowConfig {
    fn default() -> Self {
        Self {
            orientation_tol_deg: 4.0,
            min_width_frac: 0.02,
            max_width_frac: 0.7,
            min_width_px: 9.0,
            min_contrast: 8.0,
            min_overlap_frac: 0.3,
            min_confidence: 0.33,
            second_half_min_frac: 0.75,
            second_half_max_frac: 1.35,
            second_half_min_coherence: 0.3,
        }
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

/// Where the module pattern stops inside the band between `a` and `b`, for a
/// row whose edge on one side was not found because the shadow beside it is
/// as dark as the panels: then the band found runs from the row's far edge
/// to the shadow's, and only part of it carries the pattern. `from_a` says
/// the pattern fills the side of `a`. Returns the new edge as a line
/// parallel to the coherent edge, located on the grey-level ridge nearest
/// where the pattern ends, or `None` when no such end is seen.
fn trim_to_pattern(
    a: &EdgeLine,
    b: &EdgeLine,
    t0: f32,
    t1: f32,
    g: &Gray,
    from_a: bool,
) -> Option<EdgeLine> {
    const N: usize = 256;
    const LAG: usize = 4;
    let (keep, other) = if from_a { (a, b) } else { (b, a) };
    let (s, c) = keep.theta.sin_cos();
    let n = (c, s);
    // Distance of `other` from `keep` along n at the middle of the span.
    let tm = 0.5 * (t0 + t1);
    let m0 = (keep.rho * c - tm * s, keep.rho * s + tm * c);
    let width = cross_at(other, m0, n);
    let dir = width.signum();
    let width = width.abs();
    if width < 12.0 {
        return None;
    }
    let count = ((t1 - t0) as usize).clamp(16, N);
    let step = (t1 - t0) / count as f32;
    let profile = |d: f32, out: &mut [f32; N]| {
        for (i, o) in out.iter_mut().enumerate().take(count) {
            let t = t0 + (i as f32 + 0.5) * step;
            let p = (
                keep.rho * c - t * s + dir * d * n.0,
                keep.rho * s + t * c + dir * d * n.1,
            );
            *o = g.at_bilinear(p.0, p.1).unwrap_or(f32::NAN);
        }
    };
    let highpass = |p: &[f32; N], out: &mut [f32; N]| {
        for i in 0..count {
            out[i] = if i >= LAG && i + LAG < count {
                p[i] - 0.5 * (p[i - LAG] + p[i + LAG])
            } else {
                f32::NAN
            };
        }
    };
    let corr = |x: &[f32; N], y: &[f32; N]| {
        let (mut sxy, mut sxx, mut syy) = (0f32, 0f32, 0f32);
        for i in 0..count {
            if x[i].is_nan() || y[i].is_nan() {
                continue;
            }
            sxy += x[i] * y[i];
            sxx += x[i] * x[i];
            syy += y[i] * y[i];
        }
        if sxx < 1e-3 || syy < 1e-3 {
            0.0
        } else {
            sxy / (sxx * syy).sqrt()
        }
    };
    let (mut raw, mut reference, mut probe) = ([0f32; N], [0f32; N], [0f32; N]);
    profile(0.15 * width, &mut raw);
    highpass(&raw, &mut reference);
    // Walk away from the coherent edge until the pattern stops following.
    let mut end = None;
    let mut d = 0.3 * width;
    while d < 0.97 * width {
        profile(d, &mut raw);
        highpass(&raw, &mut probe);
        if corr(&reference, &probe) < 0.3 {
            end = Some(d);
            break;
        }
        d += 1.0;
    }
    let end = end?;
    // The edge: the strongest grey-level step within a few pixels of where
    // the pattern stopped.
    // Not within 2.5 px of the band's own far edge: that step is the
    // shadow's outer edge, the one being cut away.
    let hi = (end + 1.0).min(width - 2.5);
    let (edge, strength) = strongest_step(keep, dir, end - 5.0, hi, t0, t1, g)?;
    if strength < 1.0 || edge >= width - 1.0 {
        return None;
    }
    parallel_edge(keep, dir, edge, t0, t1, g)
}

/// Mean grey level along the line parallel to `keep` at distance `d` on the
/// `dir` side of it (its normal times `dir`), over `t0..t1` of its length.
fn mean_along(keep: &EdgeLine, dir: f32, d: f32, t0: f32, t1: f32, g: &Gray) -> Option<f32> {
    const SAMPLES: usize = 96;
    let (s, c) = keep.theta.sin_cos();
    let (mut sum, mut n) = (0f32, 0usize);
    for i in 0..SAMPLES {
        let t = t0 + (t1 - t0) * (i as f32 + 0.5) / SAMPLES as f32;
        let r = keep.rho + dir * d;
        if let Some(v) = g.at_bilinear(r * c - t * s, r * s + t * c) {
            sum += v;
            n += 1;
        }
    }
    (n >= SAMPLES / 4).then(|| sum / n as f32)
}

/// The strongest mean grey-level step across lines parallel to `keep`, at
/// distances `lo..=hi` on its `dir` side, placed below the pixel by a
/// parabola: (distance, step in grey levels).
fn strongest_step(
    keep: &EdgeLine,
    dir: f32,
    lo: f32,
    hi: f32,
    t0: f32,
    t1: f32,
    g: &Gray,
) -> Option<(f32, f32)> {
    const MAX: usize = 64;
    let n = ((hi - lo).max(0.0) as usize + 1).min(MAX);
    let mut steps = [0f32; MAX];
    for (k, st) in steps.iter_mut().enumerate().take(n) {
        let d = lo + k as f32;
        *st = (mean_along(keep, dir, d + 1.0, t0, t1, g)?
            - mean_along(keep, dir, d - 1.0, t0, t1, g)?)
        .abs();
    }
    let (k, &v) = steps[..n]
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let mut d = lo + k as f32;
    if k > 0 && k + 1 < n {
        let (m0, m1, m2) = (steps[k - 1], steps[k], steps[k + 1]);
        let den = m0 - 2.0 * m1 + m2;
        if den < 0.0 {
            d += (0.5 * (m0 - m2) / den).clamp(-0.5, 0.5);
        }
    }
    Some((d, v))
}

/// An edge line parallel to `keep` at distance `d` on its `dir` side,
/// seen over `t0..t1`, its polarity from the grey level either side of it.
fn parallel_edge(
    keep: &EdgeLine,
    dir: f32,
    d: f32,
    t0: f32,
    t1: f32,
    g: &Gray,
) -> Option<EdgeLine> {
    let near = mean_along(keep, dir, d - 2.0, t0, t1, g)?;
    let far = mean_along(keep, dir, d + 2.0, t0, t1, g)?;
    // Along `keep`'s normal the grey level rises across the new edge when it
    // rises going away from `keep` on the + side, or towards it on the -.
    let polarity = if (far > near) == (dir > 0.0) { 1 } else { -1 };
    Some(EdgeLine {
        theta: keep.theta,
        rho: keep.rho + dir * d,
        polarity,
        support: 0,
        t_min: t0,
        t_max: t1,
        coverage: 0.5,
    })
}

/// Up to two orientations (theta in [0, pi)) around which the long edges
/// lie, strongest first: a circular vote over the lines, each weighted by
/// its support times its length, so that the many short module frames
/// across a row weigh less than the two long edges along it. The second
/// candidate lies well away from the first (a road, a fence, or the frames).
pub fn dominant_thetas(lines: &[EdgeLine], tol: f32) -> [Option<f32>; 2] {
    let vote = |centre: f32| {
        let (mut w, mut sx, mut sy) = (0.0f32, 0.0f32, 0.0f32);
        for b in lines {
            if angle_diff(centre, b.theta).abs() <= tol {
                let wt = b.support as f32 * b.length();
                w += wt;
                // Average on the doubled angle so 0 and pi agree.
                sx += wt * (2.0 * b.theta).cos();
                sy += wt * (2.0 * b.theta).sin();
            }
        }
        (w, (0.5 * sy.atan2(sx)).rem_euclid(PI))
    };
    let mut first: Option<(f32, f32)> = None;
    for a in lines {
        let v = vote(a.theta);
        if first.is_none_or(|(bw, _)| v.0 > bw) {
            first = Some(v);
        }
    }
    let Some((_, t1)) = first else {
        return [None, None];
    };
    let mut second: Option<(f32, f32)> = None;
    for a in lines {
        if angle_diff(a.theta, t1).abs() <= 3.0 * tol {
            continue;
        }
        let v = vote(a.theta);
        if second.is_none_or(|(bw, _)| v.0 > bw) {
            second = Some(v);
        }
    }
    [Some(t1), second.map(|(_, t)| t)]
}

/// Signed difference a - b of two line orientations, in (-pi/2, pi/2].
pub fn angle_diff(a: f32, b: f32) -> f32 {
    let mut d = (a - b).rem_euclid(PI);
    if d > PI / 2.0 {
        d -= PI;
    }
    d
}

/// A line re-expressed with its normal on the side of `theta_ref`, so that
/// parallel lines can be ordered by rho.
fn aligned(l: &EdgeLine, theta_ref: f32) -> EdgeLine {
    let d = l.theta - theta_ref;
    if d.abs() > PI / 2.0 {
        let shift = if d > 0.0 { -PI } else { PI };
        EdgeLine {
            theta: l.theta + shift,
            rho: -l.rho,
            polarity: -l.polarity,
            t_min: -l.t_max,
            t_max: -l.t_min,
            ..*l
        }
    } else {
        *l
    }
}

/// A line's unit normal and offset, computed once for the many samples
/// taken across it.
#[derive(Clone, Copy)]
struct Normal {
    c: f32,
    s: f32,
    rho: f32,
}

impl Normal {
    fn of(l: &EdgeLine) -> Self {
        let (s, c) = l.theta.sin_cos();
        Self { c, s, rho: l.rho }
    }

    /// Where the normal through point `m` (direction `n`) meets the line, as
    /// the signed distance from `m`.
    #[inline]
    fn cross_at(&self, m: (f32, f32), n: (f32, f32)) -> f32 {
        (self.rho - (self.c * m.0 + self.s * m.1)) / (self.c * n.0 + self.s * n.1)
    }
}

/// Where the normal through point `m` (direction `n`) meets line `l`, as
/// the signed distance from `m`.
#[inline]
fn cross_at(l: &EdgeLine, m: (f32, f32), n: (f32, f32)) -> f32 {
    Normal::of(l).cross_at(m, n)
}

struct BandStats {
    /// Inside minus outside, grey levels, per side (None: off the image).
    left: Option<f32>,
    right: Option<f32>,
    /// Difference between the two halves of the inside, grey levels.
    halves: f32,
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
struct Coherence {
    inside: f32,
    /// The two halves' own coherence: near `a` and near `b`.
    a_span: f32,
    b_span: f32,
    left_out: Option<f32>,
    right_out: Option<f32>,
}

#[allow(clippy::needless_range_loop)] // six profiles filled per sample
fn band_coherence(a: &EdgeLine, b: &EdgeLine, t0: f32, t1: f32, g: &Gray) -> Coherence {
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
    let count = (len as usize).clamp(16, N);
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
        let gap = (0.15 * w).clamp(3.0, 12.0);
        let offsets = [
            sa - gap,
            sa + FR[0] * w,
            sa + FR[1] * w,
            sa + FR[2] * w,
            sa + FR[3] * w,
            sb + gap,
        ];
        for (k, d) in offsets.into_iter().enumerate() {
            if let Some(v) = g.at(m.0 + d * n.0, m.1 + d * n.1) {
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
        if cnt < 16 {
            return None;
        }
        // A flat profile (no structure at all) says nothing either way.
        if sxx < 0.25 * cnt as f32 || syy < 0.25 * cnt as f32 {
            return Some(0.0);
        }
        Some(sxy / (sxx * syy).sqrt())
    };
    let corr = |x: &[f32; N], y: &[f32; N]| corr_in(&x[..count], &y[..count]);
    // The pattern must repeat along the row: correlation in each quarter of
    // the length, the second lowest of the four kept (one quarter may be
    // lost to glare). A road crossed by a track or two is coherent at those
    // crossings only.
    let spread = |x: &[f32; N], y: &[f32; N]| -> f32 {
        let q = count / 4;
        if q < 16 {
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
    }
}

/// Mean grey levels inside the band between `a` and `b` and just outside
/// each edge, sampled along the part of the mid-line where both edges are
/// seen.
fn band_stats(a: &EdgeLine, b: &EdgeLine, t0: f32, t1: f32, g: &Gray) -> Option<BandStats> {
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
        if w <= 2.0 {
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
        // Outside: a guard of a few pixels past the edge blur, then a strip.
        let gap = (0.2 * w).clamp(2.5, 10.0);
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
    if inner_n < 6.0 || ln + rn < 6.0 {
        return None;
    }
    for v in &mut inner {
        *v /= inner_n;
    }
    let mean_in = inner.iter().sum::<f32>() / 6.0;
    let side = |sum: f32, cnt: f32| {
        if cnt >= 3.0 {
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
    Some(BandStats {
        left,
        right,
        halves,
    })
}

/// Move an edge of a chosen row inwards where the module pattern stops short
/// of it: a strip of shadow as dark as the panels, too narrow to spoil the
/// band's coherence, still shifts the mid-line by half its width.
fn tighten(r: &mut RowInView, g: &Gray) {
    let (t0, t1) = (
        r.left.t_min.max(r.right.t_min),
        r.left.t_max.min(r.right.t_max),
    );
    let before = band_coherence(&r.left, &r.right, t0, t1, g).inside;
    for from_left in [true, false] {
        let Some(cut) = trim_to_pattern(&r.left, &r.right, t0, t1, g, from_left) else {
            continue;
        };
        let (a, b) = if from_left {
            (r.left, cut)
        } else {
            (cut, r.right)
        };
        let width = b.rho - a.rho;
        // A strip of at least two pixels, at most a quarter of the band, and
        // the row that is left at least as coherent as before.
        if width > r.width_px - 2.0 || width < 0.75 * r.width_px {
            continue;
        }
        if band_coherence(&a, &b, t0, t1, g).inside < before - 0.05 {
            continue;
        }
        let (w, h) = (g.width as u32, g.height as u32);
        let Some(midline) = line_to_midline(0.5 * (a.theta + b.theta), 0.5 * (a.rho + b.rho), w, h)
        else {
            continue;
        };
        r.midline = midline;
        r.left = a;
        r.right = b;
        r.left_midline = a.midline(w, h);
        r.right_midline = b.midline(w, h);
        r.width_px = width;
        r.centre_distance_px = (0.5 * (a.rho + b.rho)).abs();
    }
}

/// Whether the band `lo..hi` (offsets along the rows' normal) overlaps a
/// row already taken; sharing an edge is not overlapping.
fn overlaps(rows: &[RowInView], lo: f32, hi: f32) -> bool {
    rows.iter()
        .any(|r| lo < r.right.rho - 1.0 && hi > r.left.rho + 1.0)
}

/// Whether a band belongs with the frame's bright rows (or dark ones). A row
/// whose grey level is close to the ground's (blue panels on dark soil) but
/// which shows the module pattern clearly goes with either: its polarity is
/// noise, its texture is not.
fn fits_polarity(row: &RowInView, bright: bool) -> bool {
    (row.contrast > 0.0) == bright || (row.contrast.abs() < 20.0 && row.coherence >= 0.5)
}

/// Test the band between `a` and `b` (ordered along the shared normal) as a
/// row: grey steps, texture, the shadow cut, and its confidence.
fn evaluate_band(
    mut a: EdgeLine,
    mut b: EdgeLine,
    cfg: &RowConfig,
    gray: &Gray,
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
        if (b.rho - a.rho) < 0.25 * w || u1 - u0 < 2.0 * min_overlap {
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
    if coh.inside < 0.3 && coh.a_span.max(coh.b_span) >= 0.5 {
        let from_a = coh.a_span >= coh.b_span;
        if let Some(cut) = trim_to_pattern(&a, &b, t0, t1, gray, from_a) {
            let (na, nb) = if from_a { (a, cut) } else { (cut, b) };
            if let Some(nst) = band_stats(&na, &nb, t0, t1, gray) {
                let ncoh = band_coherence(&na, &nb, t0, t1, gray);
                if ncoh.inside >= 0.3 {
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
        Some(o) if coh.inside >= 0.3 => 40.0 * (coh.inside - o.max(0.0)),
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
        (Some(_), None) => 0.75 * side_l,
        _ => 0.75 * side_r,
    };
    let contrast = sum / steps.iter().flatten().count() as f32;
    if side_min < cfg.min_contrast {
        return None;
    }
    // Relative to the contrast, but not to a vanishing one: a row of blue
    // panels on soil of its own grey level has next to none.
    let nonuniform = st.halves / contrast.abs().max(15.0);
    let contrast_q = (side_min / 40.0).min(1.0);
    let cover_q = (a.coverage * b.coverage).powf(0.25);
    let overlap_q = ((t1 - t0) / (0.8 * h)).min(1.0);
    let uniform_q = (1.0 - 0.5 * nonuniform).clamp(0.0, 1.0);
    // PV rows show their module pattern; ground, roads and the
    // strips between rows do not (docs/vision.md: measured).
    let texture_q = ((coh.inside + 0.1) / 0.5).clamp(0.15, 1.0);
    let conf =
        (contrast_q.sqrt() * cover_q * overlap_q.sqrt() * uniform_q * texture_q).clamp(0.0, 1.0);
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
        score: conf * side_min.min(60.0),
        coherence: coh.inside,
        row,
    })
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
    row: RowInView,
}

impl RowGrouper {
    pub fn new() -> Self {
        Self::default()
    }

    /// Group `lines` into rows; the rows, ordered left to right by `x_px`,
    /// are left in `self.rows`. Both candidate orientations are tried and
    /// the one whose rows score higher wins.
    pub fn run(&mut self, cfg: &RowConfig, lines: &[EdgeLine], gray: &Gray, prior: Option<Prior>) {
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
        for theta in dominant_thetas(&voters, tol).into_iter().flatten() {
            let score = self.group_at(theta, cfg, lines, gray);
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
    fn group_at(&mut self, theta: f32, cfg: &RowConfig, lines: &[EdgeLine], gray: &Gray) -> f32 {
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
        let max_w = cfg.max_width_frac * w;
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
                if let Some(c) = evaluate_band(a, b, cfg, gray) {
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
                if !fits_polarity(row, bright)
                    || row.confidence < cfg.min_confidence
                    || !admits(self.prior, row)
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
            // of the same polarity and width (within 12%) is a row too, one
            // whose pattern or contrast suffered (glare, shadow, a road).
            let Some(w_ref) = self.chosen[k].first().map(|r| r.width_px) else {
                continue;
            };
            for c in &self.pairs {
                let row = &c.row;
                if !fits_polarity(row, bright)
                    || row.confidence < cfg.min_confidence * 0.4
                    || row.confidence >= cfg.min_confidence
                    || !admits(self.prior, row)
                    || !(0.88..=1.12).contains(&(row.width_px / w_ref))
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
        } else if coherence(0) > coherence(1) + 0.15 {
            // PV rows carry module frames across them; ground does not.
            0
        } else if coherence(1) > coherence(0) + 0.15 {
            1
        } else if stats[0].0 >= stats[1].0 {
            0
        } else {
            1
        };
        self.rows.extend_from_slice(&self.chosen[pick]);
        self.join_halves(cfg, gray);
        self.complete_by_width(cfg, gray, pick == 0);
        for r in &mut self.rows {
            tighten(r, gray);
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
            self.rows
                .retain(|r| (0.6..=1.67).contains(&(r.width_px / w_ref)));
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
                    if !ok_side(st.left) || !ok_side(st.right) || st.halves > 0.5 * contrast.abs() {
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
                    let q = other * contrast.abs().min(60.0);
                    if best.is_none_or(|(bq, _)| q > bq) {
                        best = Some((q, whole));
                    }
                }
            }
            if let Some((_, whole)) = best {
                let (lo, hi) = (whole.left.rho, whole.right.rho);
                // The halves, and anything else the whole row covers.
                self.rows
                    .retain(|x| !(x.left.rho < hi - 1.0 && x.right.rho > lo + 1.0));
                self.rows.push(whole);
            }
        }
        self.halves = halves;
    }

    /// Rows whose second edge was never found as a line: next to a shadow,
    /// or to ground of the panels' own grey level, the edge is too weak for
    /// the Hough transform, but where a sure row gives the width, the
    /// strongest grey step about one width from a long edge is looked for
    /// and the band tested like any other.
    fn complete_by_width(&mut self, cfg: &RowConfig, gray: &Gray, bright: bool) {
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
            if l.coverage < 0.4 || l.length() < min_len {
                continue;
            }
            let used = self
                .rows
                .iter()
                .any(|r| (r.left.rho - l.rho).abs() < 2.0 || (r.right.rho - l.rho).abs() < 2.0);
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
                let Some((d, step)) =
                    strongest_step(&l, dir, 0.88 * w_ref, 1.12 * w_ref, l.t_min, l.t_max, gray)
                else {
                    continue;
                };
                if step < 2.0 {
                    continue;
                }
                let Some(other) = parallel_edge(&l, dir, d, l.t_min, l.t_max, gray) else {
                    continue;
                };
                let (a, b) = if dir > 0.0 { (l, other) } else { (other, l) };
                let Some(c) = evaluate_band(a, b, cfg, gray) else {
                    continue;
                };
                let row = c.row;
                if fits_polarity(&row, bright)
                    && row.coherence >= 0.4
                    && row.confidence >= 0.4 * cfg.min_confidence
                    && admits(self.prior, &row)
                    && (0.88..=1.12).contains(&(row.width_px / w_ref))
                {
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
