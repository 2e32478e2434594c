//! Edge lines beside a row: their dominant directions, an edge put in the
//! row's direction, the edge parallel to one at a given distance, the
//! strongest brightness step beside a line, and trimming a line to where
//! the row's pattern runs along it or its smooth panels end.

use super::*;

/// The profile the pattern is followed from lies this fraction of the band's
/// width inside its coherent edge: past the edge's blur, well inside the
/// pattern.
const REFERENCE_PROFILE_FRAC: f32 = 0.15;

/// A step this close to the band's own far edge is that edge's blur (the
/// 5x5 blur spreads an edge over two pixels either side): the shadow's
/// outer edge, the one being cut away.
const FAR_EDGE_BLUR_PX: f32 = 2.5;

/// An edge found as a step has its polarity from the mean grey level this
/// far either side of it: past the blur of the step itself.
const POLARITY_PROBE_PX: f32 = 2.0;

/// Where the module pattern stops inside the band between `a` and `b`, for a
/// row whose edge on one side was not found because the shadow beside it is
/// as dark as the panels: then the band found runs from the row's far edge
/// to the shadow's, and only part of it carries the pattern. `from_a` says
/// the pattern fills the side of `a`. Returns the new edge as a line
/// parallel to the coherent edge, located on the grey-level ridge nearest
/// where the pattern ends, or `None` when no such end is seen.
pub(super) fn trim_to_pattern(
    a: &EdgeLine,
    b: &EdgeLine,
    t0: f32,
    t1: f32,
    cfg: &RowConfig,
    g: &Gray,
    from_a: bool,
) -> Option<EdgeLine> {
    let (keep, other) = if from_a { (a, b) } else { (b, a) };
    let (s, c) = keep.theta.sin_cos();
    let Across { dir, width, .. } = across(keep, other, t0, t1);
    if width < cfg.shadow_cut_min_width_px {
        return None;
    }
    // In a tilted frame the pattern is followed in the level view, where
    // the module frames cross the row square ([`super::super::level`]);
    // where it stops is brought back as a distance in the frame.
    let end_at = match g.level {
        None => pattern_end(keep, other, t0, t1, cfg, &|x, y| g.at_bilinear(x, y)),
        Some(l) => {
            let (lk, lo) = (l.line(keep)?, l.line(other)?);
            let (u0, u1) = l.span((keep, keep), (&lk, &lk), t0, t1)?;
            let sample = |x: f32, y: f32| l.to_image(x, y).and_then(|(u, v)| g.at_bilinear(u, v));
            pattern_end(&lk, &lo, u0, u1, cfg, &sample).and_then(|(x, y)| l.to_image(x, y))
        }
    }?;
    let end = dir * (c * end_at.0 + s * end_at.1 - keep.rho);
    // The edge: the strongest grey-level step within a few pixels short of
    // where the pattern stopped (or a pixel past it, the profiles being a
    // pixel apart), never on the far edge itself.
    let hi = (end + 1.0).min(width - FAR_EDGE_BLUR_PX);
    let (edge, strength) = strongest_step(
        keep,
        dir,
        end - cfg.shadow_cut_edge_search_px,
        hi,
        t0,
        t1,
        g,
    )?;
    if strength < cfg.shadow_cut_min_step || edge >= width - 1.0 {
        return None;
    }
    parallel_edge(keep, dir, edge, t0, t1, cfg, g)
}

/// `other` seen from `keep` at the middle of the span `t0..t1`: the point
/// of `keep` there, its normal, the side `other` lies on (+1 along the
/// normal, -1 against) and how far.
struct Across {
    m0: (f32, f32),
    n: (f32, f32),
    dir: f32,
    width: f32,
}

fn across(keep: &EdgeLine, other: &EdgeLine, t0: f32, t1: f32) -> Across {
    let (s, c) = keep.theta.sin_cos();
    let n = (c, s);
    let tm = 0.5 * (t0 + t1);
    let m0 = (keep.rho * c - tm * s, keep.rho * s + tm * c);
    let width = cross_at(other, m0, n);
    Across {
        m0,
        n,
        dir: width.signum(),
        width: width.abs(),
    }
}

/// Where, walking from `keep` towards `other` across the middle of the
/// span, the pattern beside `keep` stops: the point at which a profile
/// along the band no longer follows the one just inside `keep`; `None` when
/// it follows to the search's end. `sample` reads the grey level at a
/// point of the lines' coordinates.
fn pattern_end(
    keep: &EdgeLine,
    other: &EdgeLine,
    t0: f32,
    t1: f32,
    cfg: &RowConfig,
    sample: &dyn Fn(f32, f32) -> Option<f32>,
) -> Option<(f32, f32)> {
    const N: usize = 256;
    const LAG: usize = 4;
    let (s, c) = keep.theta.sin_cos();
    let Across { m0, n, dir, width } = across(keep, other, t0, t1);
    let count = ((t1 - t0) as usize).clamp(16, N);
    let step = (t1 - t0) / count as f32;
    let profile = |d: f32, out: &mut [f32; N]| {
        for (i, o) in out.iter_mut().enumerate().take(count) {
            let t = t0 + (i as f32 + 0.5) * step;
            let p = (
                keep.rho * c - t * s + dir * d * n.0,
                keep.rho * s + t * c + dir * d * n.1,
            );
            *o = sample(p.0, p.1).unwrap_or(f32::NAN);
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
    profile(REFERENCE_PROFILE_FRAC * width, &mut raw);
    highpass(&raw, &mut reference);
    // Walk away from the coherent edge until the pattern stops following.
    let mut end = None;
    let mut d = cfg.shadow_cut_search_from_frac * width;
    while d < cfg.shadow_cut_search_to_frac * width {
        profile(d, &mut raw);
        highpass(&raw, &mut probe);
        if corr(&reference, &probe) < cfg.shadow_cut_end_correlation {
            end = Some(d);
            break;
        }
        d += 1.0;
    }
    end.map(|d| (m0.0 + dir * d * n.0, m0.1 + dir * d * n.1))
}

/// Mean grey level along the line parallel to `keep` at distance `d` on the
/// `dir` side of it (its normal times `dir`), over `t0..t1` of its length.
pub(super) fn mean_along(
    keep: &EdgeLine,
    dir: f32,
    d: f32,
    t0: f32,
    t1: f32,
    g: &Gray,
) -> Option<f32> {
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
pub(super) fn strongest_step(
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
/// Its coverage is `stepped_edge_coverage`: no edge pixels were counted.
pub(super) fn parallel_edge(
    keep: &EdgeLine,
    dir: f32,
    d: f32,
    t0: f32,
    t1: f32,
    cfg: &RowConfig,
    g: &Gray,
) -> Option<EdgeLine> {
    let near = mean_along(keep, dir, d - POLARITY_PROBE_PX, t0, t1, g)?;
    let far = mean_along(keep, dir, d + POLARITY_PROBE_PX, t0, t1, g)?;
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
        coverage: cfg.stepped_edge_coverage,
    })
}

/// Up to `N` orientations (theta in [0, pi)) around which the long edges
/// lie, strongest first: a circular vote over the lines, each weighted by
/// its support times its length, so that the many short module frames
/// across a row weigh less than the two long edges along it. Each further
/// candidate lies well away from those before it (a road, a fence, or the
/// frames): at least `min_sep` times `tol`.
pub fn dominant_thetas<const N: usize>(
    lines: &[EdgeLine],
    tol: f32,
    min_sep: f32,
) -> [Option<f32>; N] {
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
    let mut out = [None; N];
    for k in 0..N {
        let mut best: Option<(f32, f32)> = None;
        for a in lines {
            let taken = out[..k]
                .iter()
                .flatten()
                .any(|&t: &f32| angle_diff(a.theta, t).abs() <= min_sep * tol);
            if taken {
                continue;
            }
            let v = vote(a.theta);
            if best.is_none_or(|(bw, _)| v.0 > bw) {
                best = Some(v);
            }
        }
        let Some((_, t)) = best else { break };
        out[k] = Some(t);
    }
    out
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
pub(super) fn aligned(l: &EdgeLine, theta_ref: f32) -> EdgeLine {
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

/// Samples along a row for its roughness across ([`trim_to_smoothness`]):
/// enough for a band-passed RMS, few enough to measure many offsets.
const ROUGH_SAMPLES: usize = 128;

/// Offsets across a band at which its roughness is measured, at most: a
/// pixel apart up to this width, evenly spread beyond.
const ROUGH_OFFSETS: usize = 64;

/// A band's roughness across is split into a smooth and a rough part only
/// where two levels fit it with at most this fraction of the squared
/// error a straight slope leaves: a step, not a gradual change.
const STEP_NOT_SLOPE: f32 = 0.5;

/// Root mean square of the grey level along the line parallel to `keep` at
/// distance `d` on its `dir` side, band-passed along it like
/// [`band_coherence`](super::band_coherence)'s profiles: how rough the
/// surface is there (`None`: mostly off the image).
fn rough_along(keep: &EdgeLine, dir: f32, d: f32, t0: f32, t1: f32, g: &Gray) -> Option<f32> {
    const LAG: usize = 4;
    let (s, c) = keep.theta.sin_cos();
    let r = keep.rho + dir * d;
    let mut p = [f32::NAN; ROUGH_SAMPLES];
    for (i, v) in p.iter_mut().enumerate() {
        let t = t0 + (t1 - t0) * (i as f32 + 0.5) / ROUGH_SAMPLES as f32;
        if let Some(x) = g.at(r * c - t * s, r * s + t * c) {
            *v = x;
        }
    }
    let (mut sq, mut n) = (0f32, 0usize);
    for i in LAG..ROUGH_SAMPLES - LAG {
        let h = p[i] - 0.5 * (p[i - LAG] + p[i + LAG]);
        if !h.is_nan() {
            sq += h * h;
            n += 1;
        }
    }
    (n >= ROUGH_SAMPLES / 4).then(|| (sq / n as f32).sqrt())
}

/// Where a row whose module pattern the camera does not resolve ends beside
/// a strip of its own grey level (its shadow on the ground): the panels are
/// smooth, the shadowed ground keeps its texture. The band between `a` and
/// `b` is split where its roughness across changes most (the split that
/// leaves each part most uniform); when the rough part lies along one
/// edge, is rougher than the rest by `smooth_cut_min_smoothness` and no
/// wider than `smooth_cut_max_frac` of the band, the new edge is the
/// strongest grey step near the split. Returns whether the cut is on `a`'s
/// side, and the new edge.
pub(super) fn trim_to_smoothness(
    a: &EdgeLine,
    b: &EdgeLine,
    t0: f32,
    t1: f32,
    cfg: &RowConfig,
    g: &Gray,
) -> Option<(bool, EdgeLine)> {
    let width = b.rho - a.rho;
    if width < cfg.shadow_cut_min_width_px {
        return None;
    }
    // Past the edges' blur on either side, and a pixel more: a fitted edge
    // may be a pixel off the panels' own.
    let margin = FAR_EDGE_BLUR_PX + 1.0;
    let (lo, hi) = (margin, width - margin);
    let n = ((hi - lo) as usize + 1).min(ROUGH_OFFSETS);
    let step = (hi - lo) / (n - 1) as f32;
    let mut rough = [0f32; ROUGH_OFFSETS];
    for (k, r) in rough.iter_mut().enumerate().take(n) {
        *r = rough_along(a, 1.0, lo + k as f32 * step, t0, t1, g)?;
    }
    // The split k (parts 0..k and k..n) with the least squared deviation
    // of each part from its mean.
    let (mut sum, mut sq) = ([0f32; ROUGH_OFFSETS + 1], [0f32; ROUGH_OFFSETS + 1]);
    for k in 0..n {
        sum[k + 1] = sum[k] + rough[k];
        sq[k + 1] = sq[k] + rough[k] * rough[k];
    }
    let cost = |i: usize, j: usize| {
        let m = (j - i) as f32;
        sq[j] - sq[i] - (sum[j] - sum[i]).powi(2) / m
    };
    // A part of fewer samples is an edge's blur, not a strip.
    let min_part = 3usize;
    let (k, _) = (min_part..=n - min_part)
        .map(|k| (k, cost(0, k) + cost(k, n)))
        .min_by(|x, y| x.1.total_cmp(&y.1))?;
    let mean = |i: usize, j: usize| (sum[j] - sum[i]) / (j - i) as f32;
    let (m0, m1) = (mean(0, k), mean(k, n));
    let from_a = m0 > m1;
    let (smooth, rough_m, cut) = if from_a {
        (m1, m0, k as f32 / n as f32)
    } else {
        (m0, m1, (n - k) as f32 / n as f32)
    };
    let split = lo + (k as f32 - 0.5) * step;
    // A step, not a slope: each part lies on its side of the midway level
    // but for one sample (noise, or an edge's blur); a band rougher towards
    // one side throughout is split anywhere along the slope.
    let mid = 0.5 * (m0 + m1);
    let wrong = |i: usize, j: usize, above: bool| {
        rough[i..j].iter().filter(|&&v| (v > mid) != above).count()
    };
    let stray = wrong(0, k, m0 > m1) + wrong(k, n, m1 > m0);
    // ... and a step explains the profile better than a slope by far.
    let line_cost = {
        let nf = n as f32;
        let (mut sx, mut sxx, mut sxy) = (0f32, 0f32, 0f32);
        for (i, &v) in rough[..n].iter().enumerate() {
            let x = i as f32;
            sx += x;
            sxx += x * x;
            sxy += x * v;
        }
        let cov = sxy - sx * sum[n] / nf;
        let var = sxx - sx * sx / nf;
        (sq[n] - sum[n] * sum[n] / nf) - cov * cov / var
    };
    let step_cost = cost(0, k) + cost(k, n);
    if stray > 1
        || step_cost > STEP_NOT_SLOPE * line_cost
        || 1.0 - smooth / rough_m < cfg.smooth_cut_min_smoothness
        || cut > cfg.smooth_cut_max_frac
    {
        return None;
    }
    // The edge: the strongest grey step within a few pixels of the split,
    // measured from the edge that is kept.
    let (keep, dir, d) = if from_a {
        (b, -1.0, width - split)
    } else {
        (a, 1.0, split)
    };
    // Or, where the shadow is of the panels' grey to the level, where the
    // roughness crosses its midway level nearest the split.
    let search = cfg.shadow_cut_edge_search_px;
    let edge = match strongest_step(
        keep,
        dir,
        (d - search).max(FAR_EDGE_BLUR_PX),
        (d + search).min(width - FAR_EDGE_BLUR_PX),
        t0,
        t1,
        g,
    ) {
        Some((e, strength)) if strength >= cfg.shadow_cut_min_step => e,
        _ => {
            let (v0, v1) = (rough[k - 1], rough[k]);
            let f = if (v1 - v0).abs() > f32::EPSILON {
                ((mid - v0) / (v1 - v0)).clamp(0.0, 1.0)
            } else {
                0.5
            };
            let at = lo + (k as f32 - 1.0 + f) * step;
            if from_a {
                width - at
            } else {
                at
            }
        }
    };
    Some((from_a, parallel_edge(keep, dir, edge, t0, t1, cfg, g)?))
}
