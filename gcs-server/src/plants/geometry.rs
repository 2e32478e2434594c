//! Plane geometry of row footprints and centre lines, in the local frame's
//! metres: how far a centre line bends, whether a footprint crosses itself,
//! and the centre line and width a footprint stands for.

/// Distance of `p` from the straight line through `a` and `b` (from `a`
/// when the two coincide).
pub(super) fn distance_to_line(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    if len < 1e-9 {
        return (p[0] - a[0]).hypot(p[1] - a[1]);
    }
    ((p[0] - a[0]) * dy - (p[1] - a[1]) * dx).abs() / len
}

/// The first pair of non-adjacent edges of a closed ring that cross.
pub(super) fn self_intersection(ring: &[[f64; 2]]) -> Option<(usize, usize)> {
    let n = ring.len();
    let edge = |i: usize| (ring[i], ring[(i + 1) % n]);
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    for i in 0..n {
        for j in i + 1..n {
            // Adjacent edges share a corner; that is not a crossing.
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            let ((p1, p2), (q1, q2)) = (edge(i), edge(j));
            let (d1, d2) = (cross(q1, q2, p1), cross(q1, q2, p2));
            let (d3, d4) = (cross(p1, p2, q1), cross(p1, p2, q2));
            if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
                return Some((i, j));
            }
        }
    }
    None
}

/// Centre line (start, end) and width of a footprint: the minimum-area
/// enclosing rectangle (one of its sides lies along a convex-hull edge),
/// its long axis through its centre, its short side the width.
pub(super) fn long_axis(pts: &[[f64; 2]]) -> ([f64; 2], [f64; 2], f64) {
    /// A candidate rectangle: area, axes, extents along them.
    struct Rect {
        area: f64,
        u: [f64; 2],
        v: [f64; 2],
        umin: f64,
        umax: f64,
        vmin: f64,
        vmax: f64,
    }
    let hull = convex_hull(pts);
    let mut best: Option<Rect> = None;
    for i in 0..hull.len() {
        let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len < 1e-9 {
            continue;
        }
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let v = [-u[1], u[0]];
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in &hull {
            let (pu, pv) = (p[0] * u[0] + p[1] * u[1], p[0] * v[0] + p[1] * v[1]);
            umin = umin.min(pu);
            umax = umax.max(pu);
            vmin = vmin.min(pv);
            vmax = vmax.max(pv);
        }
        let area = (umax - umin) * (vmax - vmin);
        // Ties (a rectangle's four sides) are broken by the first edge, so
        // the result does not depend on float noise beyond 1e-9 m^2.
        if best.as_ref().is_none_or(|b| area < b.area - 1e-9) {
            best = Some(Rect {
                area,
                u,
                v,
                umin,
                umax,
                vmin,
                vmax,
            });
        }
    }
    let Some(Rect {
        u,
        v,
        umin,
        umax,
        vmin,
        vmax,
        ..
    }) = best
    else {
        return (pts[0], pts[0], 0.0);
    };
    let at = |a: f64, b: f64| [a * u[0] + b * v[0], a * u[1] + b * v[1]];
    let (lu, lv) = (umax - umin, vmax - vmin);
    if lu >= lv {
        let c = (vmin + vmax) / 2.0;
        (at(umin, c), at(umax, c), lv)
    } else {
        let c = (umin + umax) / 2.0;
        (at(c, vmin), at(c, vmax), lu)
    }
}

/// Andrew's monotone chain, counter-clockwise, no repeated points.
fn convex_hull(pts: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p = pts.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut lower: Vec<[f64; 2]> = Vec::new();
    for &q in &p {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], q) <= 0.0 {
            lower.pop();
        }
        lower.push(q);
    }
    let mut upper: Vec<[f64; 2]> = Vec::new();
    for &q in p.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], q) <= 0.0 {
            upper.pop();
        }
        upper.push(q);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}
