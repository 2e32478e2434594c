//! The line stage of the row detector: a (rho, theta) Hough transform whose
//! votes are restricted to each edge pixel's gradient direction, peak
//! picking with non-maximum suppression, and sub-bin refinement of each peak
//! by a total-least-squares fit of the edge pixels that support it.
//!
//! Lines are in normal form `x cos(theta) + y sin(theta) = rho` with (x, y)
//! measured from the image centre (W/2, H/2) and theta in [0, pi). The
//! gradient of an edge pixel is normal to the edge it lies on (thesis 2.2.4),
//! so it votes only for theta within `window` of its gradient direction:
//! an order of magnitude fewer votes than the full 180 degrees, and far fewer
//! spurious peaks from texture.

use super::canny::EdgePx;
use rowpilot_core::MidLine;
use std::f32::consts::PI;

/// Hough parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HoughConfig {
    /// Bin size in theta, degrees.
    pub theta_res_deg: f32,
    /// Bin size in rho, pixels.
    pub rho_res_px: f32,
    /// Half-width of the vote window around each pixel's gradient direction,
    /// degrees.
    pub window_deg: f32,
    /// A peak needs at least this many votes, as a fraction of the image
    /// height (a row edge crosses a good part of the frame).
    pub min_votes_frac: f32,
    /// At most this many peaks are kept, strongest first.
    pub max_peaks: usize,
    /// Non-maximum suppression neighbourhood, in bins (theta, rho).
    pub nms_theta_bins: usize,
    pub nms_rho_bins: usize,
}

impl Default for HoughConfig {
    fn default() -> Self {
        Self {
            theta_res_deg: 0.5,
            rho_res_px: 1.0,
            window_deg: 2.5,
            min_votes_frac: 0.10,
            max_peaks: 64,
            nms_theta_bins: 4,
            nms_rho_bins: 3,
        }
    }
}

/// One accumulator maximum, refined below the bin size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoughPeak {
    pub theta: f32,
    pub rho: f32,
    pub votes: u32,
}

/// A straight edge found in the image, fitted to its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeLine {
    /// Normal angle in [0, pi), radians, image-centre origin.
    pub theta: f32,
    pub rho: f32,
    /// +1 when the grey level rises along the normal (cos, sin), else -1.
    pub polarity: i8,
    /// Edge pixels on the line.
    pub support: u32,
    /// Extent of the support along the line direction (-sin, cos).
    pub t_min: f32,
    pub t_max: f32,
    /// Support per pixel of extent (1 = a gap-free edge).
    pub coverage: f32,
}

impl EdgeLine {
    pub fn length(&self) -> f32 {
        self.t_max - self.t_min
    }

    /// The line in the mid-line convention of docs/design.md, for a W x H image.
    pub fn midline(&self, width: u32, height: u32) -> Option<MidLine> {
        line_to_midline(self.theta, self.rho, width, height)
    }
}

/// Convert a centred normal-form line to the image mid-line convention.
pub fn line_to_midline(theta: f32, rho: f32, width: u32, height: u32) -> Option<MidLine> {
    let (s, c) = (theta as f64).sin_cos();
    let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
    let p = (cx + rho as f64 * c, cy + rho as f64 * s);
    let q = (p.0 - 100.0 * s, p.1 + 100.0 * c);
    MidLine::through(p, q, height as f64)
}

/// Fast atan2 in [-pi, pi], max error ~0.0015 rad (0.09 degree): well under
/// the vote window, and ~5x cheaper than `f32::atan2` in the voting loop.
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    if ax == 0.0 && ay == 0.0 {
        return 0.0;
    }
    let (z, swap) = if ay > ax {
        (ax / ay, true)
    } else {
        (ay / ax, false)
    };
    let mut a = z * (PI / 4.0) - z * (z - 1.0) * (0.2447 + 0.0663 * z);
    if swap {
        a = PI / 2.0 - a;
    }
    if x < 0.0 {
        a = PI - a;
    }
    if y < 0.0 {
        -a
    } else {
        a
    }
}

/// The accumulator and the per-edge vote data, owned and reused.
#[derive(Debug, Default)]
pub struct Hough {
    n_theta: usize,
    n_rho: usize,
    rho_off: usize,
    cfg_key: (u32, u32, u32, u32),
    cos: Vec<f32>,
    sin: Vec<f32>,
    acc: Vec<u16>,
    /// Per edge: centred x, y and the theta bin of its gradient.
    pub votes_x: Vec<f32>,
    pub votes_y: Vec<f32>,
    pub votes_t: Vec<u16>,
    /// Edge indices ordered by theta bin, and where each bin starts in it,
    /// so a line's supporting pixels are looked for only among the edges of
    /// nearby orientation.
    order: Vec<u32>,
    bucket: Vec<u32>,
    next: Vec<u32>,
    pub peaks: Vec<HoughPeak>,
}

impl Hough {
    pub fn new() -> Self {
        Self::default()
    }

    fn prepare(&mut self, cfg: &HoughConfig, width: usize, height: usize) {
        let key = (
            cfg.theta_res_deg.to_bits(),
            cfg.rho_res_px.to_bits(),
            width as u32,
            height as u32,
        );
        if key == self.cfg_key && !self.acc.is_empty() {
            return;
        }
        self.cfg_key = key;
        self.n_theta = (180.0 / cfg.theta_res_deg).round().max(4.0) as usize;
        let half_diag = ((width * width + height * height) as f32).sqrt() / 2.0 + 2.0;
        self.rho_off = (half_diag / cfg.rho_res_px).ceil() as usize + 1;
        self.n_rho = 2 * self.rho_off + 1;
        let step = PI / self.n_theta as f32;
        self.cos = (0..self.n_theta).map(|t| (t as f32 * step).cos()).collect();
        self.sin = (0..self.n_theta).map(|t| (t as f32 * step).sin()).collect();
        self.acc = vec![0; self.n_theta * self.n_rho];
    }

    pub fn theta_step(&self) -> f32 {
        PI / self.n_theta as f32
    }

    pub fn n_theta(&self) -> usize {
        self.n_theta
    }

    /// Vote and pick the peaks of one frame; they are left in `self.peaks`.
    pub fn run(&mut self, cfg: &HoughConfig, edges: &[EdgePx], width: usize, height: usize) {
        self.prepare(cfg, width, height);
        self.acc.fill(0);
        self.votes_x.clear();
        self.votes_y.clear();
        self.votes_t.clear();
        let (n_theta, n_rho, rho_off) = (self.n_theta, self.n_rho, self.rho_off as f32);
        let step = self.theta_step();
        let inv_res = 1.0 / cfg.rho_res_px;
        let k = (cfg.window_deg.to_radians() / step).round() as isize;
        let (cx, cy) = (width as f32 / 2.0, height as f32 / 2.0);
        // cos and sin pre-scaled to rho bins; the window as a run of theta
        // bins that wraps at pi (where rho changes sign by itself, since it
        // is computed from the wrapped bin's angle).
        let k = k as usize;
        let off = rho_off + 0.5;
        let max_r = (n_rho - 1) as f32;
        for e in edges {
            let mut phi = fast_atan2(e.gy as f32, e.gx as f32);
            if phi < 0.0 {
                phi += PI;
            }
            let (x, y) = e.position();
            self.votes_x.push(x - cx);
            self.votes_y.push(y - cy);
            self.votes_t
                .push((((phi / step + 0.5) as usize) % n_theta) as u16);
        }
        // Local slices so the hot loop keeps its pointers in registers.
        let (cos, sin, acc) = (&self.cos[..], &self.sin[..], &mut self.acc[..]);
        for ((&xc, &yc), &t0) in self.votes_x.iter().zip(&self.votes_y).zip(&self.votes_t) {
            let (x, y) = (xc * inv_res, yc * inv_res);
            let first = (t0 as usize + n_theta - k) % n_theta;
            for j in 0..=2 * k {
                let mut t = first + j;
                if t >= n_theta {
                    t -= n_theta;
                }
                let r = (x * cos[t] + y * sin[t] + off).clamp(0.0, max_r) as usize;
                let cell = &mut acc[t * n_rho + r];
                *cell = cell.saturating_add(1);
            }
        }
        self.pick_peaks(cfg, height);
        self.bucket_edges();
    }

    /// Counting sort of the edges by theta bin.
    #[inline(never)]
    fn bucket_edges(&mut self) {
        self.bucket.clear();
        self.bucket.resize(self.n_theta + 1, 0);
        for &t in &self.votes_t {
            self.bucket[t as usize + 1] += 1;
        }
        for i in 1..self.bucket.len() {
            self.bucket[i] += self.bucket[i - 1];
        }
        self.order.clear();
        self.order.resize(self.votes_t.len(), 0);
        let mut next = std::mem::take(&mut self.next);
        next.clear();
        next.extend_from_slice(&self.bucket[..self.n_theta]);
        for (i, &t) in self.votes_t.iter().enumerate() {
            let slot = &mut next[t as usize];
            self.order[*slot as usize] = i as u32;
            *slot += 1;
        }
        self.next = next;
    }

    /// The runs of `order` holding the edges whose gradient bin is within
    /// `tol` bins of `t`: at most two, where the window wraps at pi.
    pub fn edges_near_theta(&self, t: i32, tol: i32) -> [&[u32]; 2] {
        let n = self.n_theta as i32;
        if 2 * tol + 1 >= n {
            return [&self.order[..], &[]];
        }
        let (lo, hi) = (t - tol, t + tol + 1);
        let run = |a: i32, b: i32| {
            &self.order[self.bucket[a as usize] as usize..self.bucket[b as usize] as usize]
        };
        if lo < 0 {
            [run(lo + n, n), run(0, hi)]
        } else if hi > n {
            [run(lo, n), run(0, hi - n)]
        } else {
            [run(lo, hi), &[]]
        }
    }

    fn at(&self, t: isize, r: isize) -> u16 {
        // Across theta = 0 / pi the same line has rho of opposite sign.
        let n = self.n_theta as isize;
        let (t, r) = if t < 0 {
            (t + n, 2 * self.rho_off as isize - r)
        } else if t >= n {
            (t - n, 2 * self.rho_off as isize - r)
        } else {
            (t, r)
        };
        if r < 0 || r >= self.n_rho as isize {
            0
        } else {
            self.acc[t as usize * self.n_rho + r as usize]
        }
    }

    #[inline(never)]
    fn pick_peaks(&mut self, cfg: &HoughConfig, height: usize) {
        self.peaks.clear();
        let min_votes = ((cfg.min_votes_frac * height as f32) as u16).max(12);
        let (dt, dr) = (cfg.nms_theta_bins as isize, cfg.nms_rho_bins as isize);
        let step = self.theta_step();
        for t in 0..self.n_theta {
            let row = &self.acc[t * self.n_rho..(t + 1) * self.n_rho];
            for (r, &c) in row.iter().enumerate() {
                if c < min_votes {
                    continue;
                }
                let (ti, ri) = (t as isize, r as isize);
                let mut is_max = true;
                'nb: for a in -dt..=dt {
                    for b in -dr..=dr {
                        if a == 0 && b == 0 {
                            continue;
                        }
                        let v = self.at(ti + a, ri + b);
                        // Ties go to the lower index so a plateau gives one peak.
                        let later = (a, b) > (0, 0);
                        if v > c || (v == c && !later) {
                            is_max = false;
                            break 'nb;
                        }
                    }
                }
                if !is_max {
                    continue;
                }
                let sub = |m: u16, p: u16| {
                    let (m, c, p) = (m as f32, c as f32, p as f32);
                    let d = m - 2.0 * c + p;
                    if d < 0.0 {
                        (0.5 * (m - p) / d).clamp(-0.5, 0.5)
                    } else {
                        0.0
                    }
                };
                let st = sub(self.at(ti - 1, ri), self.at(ti + 1, ri));
                let sr = sub(self.at(ti, ri - 1), self.at(ti, ri + 1));
                self.peaks.push(HoughPeak {
                    theta: (t as f32 + st) * step,
                    rho: (r as f32 + sr - self.rho_off as f32) * cfg.rho_res_px,
                    votes: c as u32,
                });
            }
        }
        self.peaks.sort_by_key(|p| std::cmp::Reverse(p.votes));
        self.peaks.truncate(cfg.max_peaks);
    }
}

/// Fit each peak to its supporting edge pixels (total least squares, two
/// passes with a shrinking band), merge peaks that converge to the same
/// line, and append the lines to `out`.
pub fn refine_peaks(
    hough: &Hough,
    edges: &[EdgePx],
    band_px: f32,
    dir_tol_deg: f32,
    out: &mut Vec<EdgeLine>,
) {
    out.clear();
    let step = hough.theta_step();
    let n = hough.n_theta() as i32;
    let tol_bins = (dir_tol_deg.to_radians() / step).round() as i32;
    for p in &hough.peaks {
        let (mut theta, mut rho) = (p.theta, p.rho);
        let mut fitted = None;
        for band in [band_px, band_px * 0.6] {
            let (c, s) = (theta.cos(), theta.sin());
            let tp = ((theta / step).round() as i32).rem_euclid(n);
            // Moments of the supporting pixels, split by polarity.
            let mut m = [[0f64; 6]; 2];
            for i in hough.edges_near_theta(tp, tol_bins).into_iter().flatten() {
                let i = *i as usize;
                let (x, y) = (hough.votes_x[i], hough.votes_y[i]);
                if (x * c + y * s - rho).abs() > band {
                    continue;
                }
                let e = &edges[i];
                let pol = (e.gx as f32 * c + e.gy as f32 * s >= 0.0) as usize;
                let (x, y) = (x as f64, y as f64);
                let mm = &mut m[pol];
                mm[0] += 1.0;
                mm[1] += x;
                mm[2] += y;
                mm[3] += x * x;
                mm[4] += y * y;
                mm[5] += x * y;
            }
            let pol = if m[1][0] >= m[0][0] { 1 } else { 0 };
            let mm = m[pol];
            if mm[0] < 8.0 {
                fitted = None;
                break;
            }
            let (mx, my) = (mm[1] / mm[0], mm[2] / mm[0]);
            let sxx = mm[3] / mm[0] - mx * mx;
            let syy = mm[4] / mm[0] - my * my;
            let sxy = mm[5] / mm[0] - mx * my;
            // Normal = eigenvector of the smaller eigenvalue of the scatter.
            let phi = 0.5 * (2.0 * sxy).atan2(sxx - syy); // direction of the major axis
            let (mut nt, mut nr) = (phi + std::f64::consts::FRAC_PI_2, 0.0);
            nr += mx * nt.cos() + my * nt.sin();
            // Keep the normal on the side of the peak's so theta stays close.
            let dot = nt.cos() * c as f64 + nt.sin() * s as f64;
            if dot < 0.0 {
                nt += std::f64::consts::PI;
                nr = -nr;
            }
            let mut th = nt.rem_euclid(2.0 * std::f64::consts::PI);
            let mut polarity = if pol == 1 { 1i8 } else { -1 };
            if th >= std::f64::consts::PI {
                th -= std::f64::consts::PI;
                nr = -nr;
                polarity = -polarity;
            }
            theta = th as f32;
            rho = nr as f32;
            fitted = Some((polarity, mm[0] as u32));
        }
        let Some((polarity, _)) = fitted else {
            continue;
        };
        // Extent and support on the final line.
        let (c, s) = (theta.cos(), theta.sin());
        let tp = ((theta / step).round() as i32).rem_euclid(n);
        let (mut t_min, mut t_max, mut support) = (f32::MAX, f32::MIN, 0u32);
        for i in hough.edges_near_theta(tp, tol_bins).into_iter().flatten() {
            let i = *i as usize;
            let (x, y) = (hough.votes_x[i], hough.votes_y[i]);
            if (x * c + y * s - rho).abs() > band_px * 0.6 {
                continue;
            }
            let e = &edges[i];
            let pol = if e.gx as f32 * c + e.gy as f32 * s >= 0.0 {
                1
            } else {
                -1
            };
            if pol != polarity {
                continue;
            }
            let t = -x * s + y * c;
            t_min = t_min.min(t);
            t_max = t_max.max(t);
            support += 1;
        }
        if support < 8 {
            continue;
        }
        let len = (t_max - t_min).max(1.0);
        // A gap-free digital line has max(|dx|, |dy|) pixels per unit length.
        let per_len = s.abs().max(c.abs());
        let line = EdgeLine {
            theta,
            rho,
            polarity,
            support,
            t_min,
            t_max,
            coverage: (support as f32 / (len * per_len)).min(1.0),
        };
        let dup = out.iter().position(|o| same_line(o, &line));
        match dup {
            Some(j) if out[j].support >= line.support => {}
            Some(j) => out[j] = line,
            None => out.push(line),
        }
    }
}

fn same_line(a: &EdgeLine, b: &EdgeLine) -> bool {
    if a.polarity != b.polarity {
        return false;
    }
    let mut d = (a.theta - b.theta).abs();
    let mut rb = b.rho;
    if d > PI / 2.0 {
        d = PI - d;
        rb = -rb;
    }
    d < 1f32.to_radians() && (a.rho - rb).abs() < 1.5
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_is_close_everywhere() {
        for i in 0..360 {
            let a = (i as f32).to_radians() - PI + 0.001;
            let (y, x) = (a.sin() * 7.0, a.cos() * 7.0);
            assert!((fast_atan2(y, x) - y.atan2(x)).abs() < 0.002, "angle {a}");
        }
    }

    fn line_pixels(theta_deg: f32, rho: f32, w: usize, h: usize) -> Vec<EdgePx> {
        // Pixels whose centres lie within half a pixel of the line, with the
        // gradient along its normal.
        let (s, c) = theta_deg.to_radians().sin_cos();
        let mut v = vec![];
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let (xc, yc) = (
                    x as f32 + 0.5 - w as f32 / 2.0,
                    y as f32 + 0.5 - h as f32 / 2.0,
                );
                let d = xc * c + yc * s - rho;
                let along_x = c.abs() >= s.abs();
                let half = 0.5 * if along_x { c.abs() } else { s.abs() };
                if d > -half && d <= half {
                    v.push(EdgePx {
                        x: x as u16,
                        y: y as u16,
                        gx: (100.0 * c) as i16,
                        gy: (100.0 * s) as i16,
                        sub_x: 0,
                        sub_y: 0,
                    });
                }
            }
        }
        v
    }

    #[test]
    fn peak_at_known_rho_theta_with_sub_bin_refinement() {
        let (w, h) = (320, 240);
        for (theta, rho) in [
            (10.3f32, 37.4f32),
            (90.0, -50.2),
            (170.6, 12.0),
            (0.2, -80.7),
        ] {
            let edges = line_pixels(theta, rho, w, h);
            let mut hough = Hough::new();
            let cfg = HoughConfig::default();
            hough.run(&cfg, &edges, w, h);
            let p = hough.peaks[0];
            let mut dt = p.theta.to_degrees() - theta;
            let mut pr = p.rho;
            if dt.abs() > 90.0 {
                dt -= 180.0 * dt.signum();
                pr = -pr;
            }
            assert!(dt.abs() < 0.6, "theta {theta}: peak {:?}", p);
            assert!((pr - rho).abs() < 1.2, "rho {rho}: peak {:?}", p);
            let mut lines = vec![];
            refine_peaks(&hough, &edges, 2.5, 4.0, &mut lines);
            let l = lines[0];
            let mut dt = l.theta.to_degrees() - theta;
            let mut lr = l.rho;
            if dt.abs() > 90.0 {
                dt -= 180.0 * dt.signum();
                lr = -lr;
            }
            assert!(dt.abs() < 0.1, "refined theta {theta}: {:?}", l);
            assert!((lr - rho).abs() < 0.3, "refined rho {rho}: {:?}", l);
            assert!(l.coverage > 0.9);
        }
    }

    #[test]
    fn votes_stay_in_the_gradient_window() {
        let (w, h) = (100, 80);
        let edges = line_pixels(30.0, 5.0, w, h);
        let mut hough = Hough::new();
        let cfg = HoughConfig::default();
        hough.run(&cfg, &edges, w, h);
        let total: u64 = hough.acc.iter().map(|&c| c as u64).sum();
        let per_edge = (2.0 * cfg.window_deg / cfg.theta_res_deg).round() as u64 + 1;
        assert_eq!(total, edges.len() as u64 * per_edge);
    }

    #[test]
    fn midline_of_a_vertical_line() {
        // theta = 0: x_c = rho, so x_px = W/2 + rho, angle 0.
        let m = line_to_midline(0.0, -20.0, 640, 480).unwrap();
        assert!((m.x_px - 300.0).abs() < 1e-4 && m.angle_deg.abs() < 1e-4);
    }
}
