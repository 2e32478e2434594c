//! Where an image row crosses a panel row or a shadow: the ground and
//! panel planes map to an image row projectively, so a convex polygon is
//! one interval of columns, found from linear functions of the column.

use nalgebra::Vector3;

use crate::world::{RowFrame, ShadowRow};

/// A panel row or shadow in one frame, reduced to linear functions of the
/// image column: `along(u) = (a0 + a1 u) / dz(u)`, the same for `across`.
#[derive(Clone, Copy)]
pub(super) struct Lin {
    pub(super) a0: f64,
    pub(super) a1: f64,
    pub(super) c0: f64,
    pub(super) c1: f64,
}

/// A polygon's interval on an image row, in continuous columns.
#[derive(Clone, Copy)]
pub(super) struct Span {
    pub(super) lo: f64,
    pub(super) hi: f64,
}

impl Span {
    const EMPTY: Span = Span {
        lo: f64::INFINITY,
        hi: f64::NEG_INFINITY,
    };

    pub(super) fn is_empty(&self) -> bool {
        self.lo >= self.hi
    }

    /// Covered length of the pixel column [i, i + 1].
    #[inline]
    pub(super) fn overlap(&self, i: usize) -> f32 {
        let x0 = i as f64;
        (self.hi.min(x0 + 1.0) - self.lo.max(x0)).max(0.0) as f32
    }
}

/// The camera's ray at column u of one image row: `a + b u` (NED).
#[derive(Clone, Copy)]
pub(super) struct RowRay {
    pub(super) a: Vector3<f64>,
    pub(super) b: Vector3<f64>,
}

/// Where a ground point must be to fall in the shadow `s` of row `f`: the
/// row moved away from the sun. Returns that shifted start.
pub(super) fn shifted_start(f: &RowFrame, s: &ShadowRow) -> [f64; 2] {
    [f.start[0] - s.towards_sun[0], f.start[1] - s.towards_sun[1]]
}

/// Along and across numerators of the point where the row's ray meets the
/// plane z = `zp`, relative to `start` in the axes of `f`, as linear
/// functions of the column (divide by dz(u)).
#[inline]
pub(super) fn lin(ray: &RowRay, o: &Vector3<f64>, zp: f64, start: [f64; 2], f: &RowFrame) -> Lin {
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
pub(super) fn span(ray: &RowRay, o: &Vector3<f64>, zp: f64, start: [f64; 2], f: &RowFrame) -> Span {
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
pub(super) fn pixels(spans: &[Span], w: usize) -> std::ops::Range<usize> {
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
