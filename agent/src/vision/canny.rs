//! The edge stage of the row detector: Canny with Otsu-derived thresholds
//! (thesis 2.2.4-2.2.6), written for speed on one core.
//!
//! imageproc's `edges::canny` allocates float images per call and costs tens
//! of milliseconds on a 640x480 frame; here every stage works in integers on
//! buffers owned by [`EdgeStage`] and reused across frames:
//! - Gaussian 5x5, sigma 1.4, separable, fixed point (weights /256);
//! - 3x3 Sobel gradients gx, gy (i16) and the L1 magnitude |gx|+|gy|;
//! - non-maximum suppression along the gradient direction quantised to four
//!   sectors, producing the list of candidate edge pixels;
//! - Otsu's level over the histogram of the candidates' magnitudes gives the
//!   high threshold, `low = k * high`;
//! - hysteresis with an explicit stack from the strong candidates.

/// Gaussian 5-tap kernel for sigma = 1.4, exp(-x^2 / 2 sigma^2) for x = 0,
/// +-1, +-2, normalised and rounded so the taps sum to 256.
pub const GAUSS5: [u32; 5] = [28, 61, 78, 61, 28];

/// Gradient magnitudes below this are never edge candidates, whatever the
/// thresholds: they are sensor noise after the blur (4 grey levels of
/// contrast over the Sobel footprint).
pub const MAG_FLOOR: u16 = 16;

/// Which histogram Otsu's method runs on to set the hysteresis thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OtsuOn {
    /// Gradient magnitudes of the image: the split between flat or weakly
    /// textured areas and edges, whatever the exposure.
    Gradient,
    /// Grey levels of the blurred image, as in the thesis; the level is
    /// used directly as the high threshold on the Sobel magnitude scale.
    Intensity,
}

/// One edge pixel that survived hysteresis, with its gradient.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EdgePx {
    pub x: u16,
    pub y: u16,
    pub gx: i16,
    pub gy: i16,
    /// Sub-pixel position of the edge relative to the pixel centre, from a
    /// parabola through the magnitudes across the edge (quantised to 1/64
    /// pixel): what lets a straight edge be fitted below the pixel size
    /// even when it runs exactly along a pixel column.
    pub sub_x: i8,
    pub sub_y: i8,
}

impl EdgePx {
    /// Position of the edge, pixel-centre convention (pixel (i, j) spans
    /// [i, i+1) x [j, j+1)).
    #[inline]
    pub fn position(&self) -> (f32, f32) {
        (
            self.x as f32 + 0.5 + self.sub_x as f32 / 64.0,
            self.y as f32 + 0.5 + self.sub_y as f32 / 64.0,
        )
    }
}

/// Offset of the magnitude peak from pixel `i` along the NMS sector of its
/// gradient, as (dx, dy) in 1/64 pixel.
#[inline]
fn subpixel(mag: &[u16], gx: i16, gy: i16, i: usize, w: usize) -> (i8, i8) {
    let (ax, ay) = (gx.unsigned_abs() as u32, gy.unsigned_abs() as u32);
    let (step, dir) = if ay * 128 < ax * 53 {
        (1, (1, 0))
    } else if ax * 128 < ay * 53 {
        (w, (0, 1))
    } else if (gx ^ gy) >= 0 {
        (w + 1, (1, 1))
    } else {
        (w - 1, (-1, 1))
    };
    let (m0, m1, m2) = (mag[i - step] as f32, mag[i] as f32, mag[i + step] as f32);
    let d = m0 - 2.0 * m1 + m2;
    if d >= 0.0 {
        return (0, 0);
    }
    let delta = (0.5 * (m0 - m2) / d).clamp(-0.5, 0.5);
    let q = (delta * 64.0).round() as i8;
    (q * dir.0, q * dir.1)
}

/// Buffers and results of the edge stage for one image size.
#[derive(Debug, Default)]
pub struct EdgeStage {
    width: usize,
    height: usize,
    tmp: Vec<u16>,
    pub blurred: Vec<u8>,
    pub gx: Vec<i16>,
    pub gy: Vec<i16>,
    pub mag: Vec<u16>,
    state: Vec<u8>,
    candidates: Vec<u32>,
    stack: Vec<u32>,
    pub edges: Vec<EdgePx>,
    /// Thresholds used on the last frame (Sobel L1 magnitude scale).
    pub low: u16,
    pub high: u16,
}

const CAND: u8 = 1;
const EDGE: u8 = 2;

impl EdgeStage {
    pub fn new() -> Self {
        Self::default()
    }

    fn resize(&mut self, width: usize, height: usize) {
        if self.width == width && self.height == height {
            return;
        }
        let n = width * height;
        self.width = width;
        self.height = height;
        self.tmp = vec![0; n];
        self.blurred = vec![0; n];
        self.gx = vec![0; n];
        self.gy = vec![0; n];
        self.mag = vec![0; n];
        self.state = vec![0; n];
    }

    /// Run the whole edge stage on a grey image; the edges are left in
    /// `self.edges`. `k_low` is low/high.
    pub fn run(&mut self, gray: &[u8], width: usize, height: usize, k_low: f32, otsu_on: OtsuOn) {
        assert_eq!(gray.len(), width * height);
        self.resize(width, height);
        blur5(gray, &mut self.tmp, &mut self.blurred, width, height);
        sobel(
            &self.blurred,
            &mut self.gx,
            &mut self.gy,
            &mut self.mag,
            width,
            height,
        );
        let high = match otsu_on {
            OtsuOn::Gradient => {
                // Histogram of magnitudes / 8 (the L1 Sobel magnitude of an
                // 8-bit image is at most 2040) over every other pixel of
                // every other row: plenty for a 256-bin histogram.
                let mut hist = [0u32; 256];
                for y in (1..height.saturating_sub(1)).step_by(2) {
                    for &m in self.mag[y * width..(y + 1) * width].iter().step_by(2) {
                        hist[(m >> 3).min(255) as usize] += 1;
                    }
                }
                (otsu_level(&hist) as u16) << 3
            }
            OtsuOn::Intensity => {
                let mut hist = [0u32; 256];
                for &v in &self.blurred {
                    hist[v as usize] += 1;
                }
                otsu_level(&hist) as u16
            }
        };
        self.high = high.max(MAG_FLOOR + 1);
        self.low = ((self.high as f32 * k_low) as u16).max(MAG_FLOOR);
        // Only pixels that could join an edge are worth suppressing.
        nms(
            &self.gx,
            &self.gy,
            &self.mag,
            width,
            height,
            self.low,
            &mut self.state,
            &mut self.candidates,
        );
        hysteresis(
            &self.mag,
            &self.gx,
            &self.gy,
            width,
            (height / 16).max(8),
            self.low,
            self.high,
            &mut self.state,
            &self.candidates,
            &mut self.stack,
            &mut self.edges,
        );
    }
}

/// Separable 5x5 Gaussian (sigma 1.4) with replicated borders. The
/// horizontal pass keeps 8 fractional bits in `tmp`; the vertical pass
/// rounds back to u8.
pub fn blur5(src: &[u8], tmp: &mut [u16], dst: &mut [u8], w: usize, h: usize) {
    let [k0, k1, k2, _, _] = GAUSS5;
    let (k0, k1, k2) = (k0 as u16, k1 as u16, k2 as u16);
    for y in 0..h {
        let s = &src[y * w..(y + 1) * w];
        let t = &mut tmp[y * w..(y + 1) * w];
        let at = |x: isize| s[x.clamp(0, w as isize - 1) as usize] as u16;
        let clamped = |x: usize| {
            let xi = x as isize;
            k0 * (at(xi - 2) + at(xi + 2)) + k1 * (at(xi - 1) + at(xi + 1)) + k2 * at(xi)
        };
        // Borders with replicated pixels; the interior without bounds games.
        let tail = w.saturating_sub(2).max(2);
        for (x, v) in t.iter_mut().enumerate().take(w.min(2)) {
            *v = clamped(x);
        }
        if w > 4 {
            for (x, v) in t.iter_mut().enumerate().take(w - 2).skip(2) {
                *v = k0 * (s[x - 2] as u16 + s[x + 2] as u16)
                    + k1 * (s[x - 1] as u16 + s[x + 1] as u16)
                    + k2 * s[x] as u16;
            }
        }
        for (x, v) in t.iter_mut().enumerate().skip(tail) {
            *v = clamped(x);
        }
    }
    let (k0, k1, k2) = (k0 as u32, k1 as u32, k2 as u32);
    for y in 0..h {
        let row = |dy: isize| {
            let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
            &tmp[yy * w..(yy + 1) * w]
        };
        let (a, b, c, d, e) = (row(-2), row(-1), row(0), row(1), row(2));
        let out = &mut dst[y * w..(y + 1) * w];
        for x in 0..w {
            let v = k0 * (a[x] as u32 + e[x] as u32)
                + k1 * (b[x] as u32 + d[x] as u32)
                + k2 * c[x] as u32;
            out[x] = ((v + 32768) >> 16) as u8;
        }
    }
}

/// 3x3 Sobel. The one-pixel border gets zero gradient, so no edge is ever
/// reported on the frame of the image.
pub fn sobel(src: &[u8], gx: &mut [i16], gy: &mut [i16], mag: &mut [u16], w: usize, h: usize) {
    gx.fill(0);
    gy.fill(0);
    mag.fill(0);
    if w < 3 || h < 3 {
        return;
    }
    for y in 1..h - 1 {
        let a = &src[(y - 1) * w..y * w];
        let b = &src[y * w..(y + 1) * w];
        let c = &src[(y + 1) * w..(y + 2) * w];
        let ox = &mut gx[y * w..(y + 1) * w];
        let oy = &mut gy[y * w..(y + 1) * w];
        let om = &mut mag[y * w..(y + 1) * w];
        for x in 1..w - 1 {
            let dx = (a[x + 1] as i16 + 2 * b[x + 1] as i16 + c[x + 1] as i16)
                - (a[x - 1] as i16 + 2 * b[x - 1] as i16 + c[x - 1] as i16);
            let dy = (c[x - 1] as i16 + 2 * c[x] as i16 + c[x + 1] as i16)
                - (a[x - 1] as i16 + 2 * a[x] as i16 + a[x + 1] as i16);
            ox[x] = dx;
            oy[x] = dy;
            om[x] = dx.unsigned_abs() + dy.unsigned_abs();
        }
    }
}

/// Non-maximum suppression along the gradient direction, quantised to the
/// four sectors of 45 degrees (tan 22.5 = 0.4142 ~ 53/128). A pixel stays a
/// candidate if its magnitude is above both neighbours across the edge
/// (strictly on one side, so a plateau two pixels wide keeps one).
#[allow(clippy::too_many_arguments)]
pub fn nms(
    gx: &[i16],
    gy: &[i16],
    mag: &[u16],
    w: usize,
    h: usize,
    floor: u16,
    state: &mut [u8],
    candidates: &mut Vec<u32>,
) {
    state.fill(0);
    candidates.clear();
    if w < 3 || h < 3 {
        return;
    }
    // Neighbour across the edge, per sector: left/right, up/down, the
    // diagonal down-right (gx, gy of one sign) and down-left.
    let offsets = [1, w, w + 1, w - 1];
    for y in 1..h - 1 {
        let row = y * w;
        for x in 1..w - 1 {
            let i = row + x;
            let m = mag[i];
            if m < floor {
                continue;
            }
            // Sector without branches (they mispredict on texture): 0 along
            // x, 1 along y, 2 and 3 the diagonals; then one table look-up.
            let (ax, ay) = (gx[i].unsigned_abs() as u32, gy[i].unsigned_abs() as u32);
            let not_x = (ay * 128 >= ax * 53) as usize;
            let not_y = (ax * 128 >= ay * 53) as usize;
            let anti = ((gx[i] ^ gy[i]) < 0) as usize;
            let sector = not_x * (1 + not_y * (1 + anti));
            let off = offsets[sector];
            let (n1, n2) = (mag[i - off], mag[i + off]);
            if m > n1 && m >= n2 {
                state[i] = CAND;
                candidates.push(i as u32);
            }
        }
    }
}

/// Otsu's level of a 256-bin histogram: the threshold t maximising the
/// between-class variance of {< t} and {>= t}... in the convention of
/// imageproc's `contrast::otsu_level` (and OpenCV): pixels `<= t` are the
/// lower class.
pub fn otsu_level(hist: &[u32; 256]) -> u8 {
    let total: u64 = hist.iter().map(|&c| c as u64).sum();
    if total == 0 {
        return 0;
    }
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &c)| i as f64 * c as f64)
        .sum();
    let (mut w0, mut sum0) = (0.0f64, 0.0f64);
    let (mut best, mut best_var) = (0u8, -1.0f64);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        if w0 == 0.0 {
            continue;
        }
        let w1 = total as f64 - w0;
        if w1 == 0.0 {
            break;
        }
        sum0 += t as f64 * c as f64;
        let m0 = sum0 / w0;
        let m1 = (sum_all - sum0) / w1;
        let var = w0 * w1 * (m0 - m1) * (m0 - m1);
        if var > best_var {
            best_var = var;
            best = t as u8;
        }
    }
    best
}

/// Hysteresis: every candidate at or above `high` seeds a flood through
/// 8-connected candidates at or above `low`. Edges are appended in flood
/// order with their gradient; a connected chain shorter than `min_chain`
/// pixels is dropped.
#[allow(clippy::too_many_arguments)]
pub fn hysteresis(
    mag: &[u16],
    gx: &[i16],
    gy: &[i16],
    w: usize,
    min_chain: usize,
    low: u16,
    high: u16,
    state: &mut [u8],
    candidates: &[u32],
    stack: &mut Vec<u32>,
    edges: &mut Vec<EdgePx>,
) {
    edges.clear();
    stack.clear();
    let mark = |i: usize, state: &mut [u8], stack: &mut Vec<u32>, edges: &mut Vec<EdgePx>| {
        state[i] = EDGE;
        stack.push(i as u32);
        let (sub_x, sub_y) = subpixel(mag, gx[i], gy[i], i, w);
        edges.push(EdgePx {
            x: (i % w) as u16,
            y: (i / w) as u16,
            gx: gx[i],
            gy: gy[i],
            sub_x,
            sub_y,
        });
    };
    for &c in candidates {
        let c = c as usize;
        if state[c] != CAND || mag[c] < high {
            continue;
        }
        let start = edges.len();
        mark(c, state, stack, edges);
        while let Some(p) = stack.pop() {
            let p = p as usize;
            // Candidates never lie on the border, so the 8 neighbours exist.
            for q in [
                p - w - 1,
                p - w,
                p - w + 1,
                p - 1,
                p + 1,
                p + w - 1,
                p + w,
                p + w + 1,
            ] {
                if state[q] == CAND && mag[q] >= low {
                    mark(q, state, stack, edges);
                }
            }
        }
        // A short chain of edge pixels is texture: it cannot make the long
        // straight edge of a row, and would only cost Hough votes.
        if edges.len() - start < min_chain {
            edges.truncate(start);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Luma};

    #[test]
    fn gauss_taps_sum_to_256_and_follow_sigma() {
        assert_eq!(GAUSS5.iter().sum::<u32>(), 256);
        let g = |x: f64| (-x * x / (2.0 * 1.4 * 1.4)).exp();
        let norm = g(0.0) + 2.0 * g(1.0) + 2.0 * g(2.0);
        for (i, &k) in GAUSS5.iter().enumerate() {
            let want = 256.0 * g(i as f64 - 2.0) / norm;
            assert!((k as f64 - want).abs() <= 0.6, "tap {i}: {k} vs {want}");
        }
    }

    #[test]
    fn blur_keeps_flat_images_flat_and_matches_float_reference() {
        let (w, h) = (23, 17);
        let flat = vec![200u8; w * h];
        let (mut t, mut d) = (vec![0; w * h], vec![0; w * h]);
        blur5(&flat, &mut t, &mut d, w, h);
        assert!(d.iter().all(|&v| v == 200));
        // An impulse spreads as the outer product of the taps.
        let mut imp = vec![0u8; w * h];
        imp[8 * w + 11] = 255;
        blur5(&imp, &mut t, &mut d, w, h);
        let want = 255.0 * 78.0 * 61.0 / 65536.0;
        assert!((d[8 * w + 12] as f64 - want).abs() <= 1.0);
        assert_eq!(d[8 * w + 14], 0);
    }

    #[test]
    fn sobel_on_a_ramp_is_constant() {
        // Intensity 3*x: gx = 4 * (2 * 3) = 24 inside, gy = 0.
        let (w, h) = (20, 10);
        let img: Vec<u8> = (0..w * h).map(|i| (3 * (i % w)) as u8).collect();
        let (mut gx, mut gy, mut m) = (vec![0; w * h], vec![0; w * h], vec![0; w * h]);
        sobel(&img, &mut gx, &mut gy, &mut m, w, h);
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                assert_eq!(gx[y * w + x], 24);
                assert_eq!(gy[y * w + x], 0);
                assert_eq!(m[y * w + x], 24);
            }
        }
        assert_eq!(m[0], 0);
    }

    #[test]
    fn nms_gives_one_pixel_wide_edges() {
        // A blurred vertical step: after NMS each row has exactly one
        // candidate, at the step.
        let (w, h) = (40, 30);
        let img: Vec<u8> = (0..w * h)
            .map(|i| if i % w < 20 { 40 } else { 200 })
            .collect();
        let mut st = EdgeStage::new();
        st.run(&img, w, h, 0.5, OtsuOn::Gradient);
        for y in 3..h - 3 {
            let xs: Vec<u16> = st
                .edges
                .iter()
                .filter(|e| e.y as usize == y)
                .map(|e| e.x)
                .collect();
            assert_eq!(xs.len(), 1, "row {y}: {xs:?}");
            assert!(xs[0] == 19 || xs[0] == 20);
        }
        // The diagonal case too: a step along x + y = 40.
        let img: Vec<u8> = (0..w * h)
            .map(|i| if (i % w) + (i / w) < 40 { 40 } else { 200 })
            .collect();
        st.run(&img, w, h, 0.5, OtsuOn::Gradient);
        // One pixel wide across the gradient: no edge pixel has an edge
        // neighbour along its gradient direction (here the diagonal).
        let is_edge = |x: i32, y: i32| st.edges.iter().any(|e| (e.x as i32, e.y as i32) == (x, y));
        let inner: Vec<_> = st.edges.iter().filter(|e| (6..24).contains(&e.y)).collect();
        assert!(inner.len() >= 18);
        for e in inner {
            let (x, y) = (e.x as i32, e.y as i32);
            assert!(
                !is_edge(x + 1, y + 1) && !is_edge(x - 1, y - 1),
                "({x}, {y})"
            );
            assert!(
                ((x + y) as f32 - 39.0).abs() <= 1.0,
                "({x}, {y}) off the step"
            );
        }
    }

    #[test]
    fn otsu_splits_a_bimodal_histogram_like_imageproc() {
        let mut hist = [0u32; 256];
        let mut img = GrayImage::new(100, 100);
        for (i, p) in img.pixels_mut().enumerate() {
            let v = if i % 3 == 0 {
                50 + (i % 7) as u8
            } else {
                180 + (i % 11) as u8
            };
            *p = Luma([v]);
            hist[v as usize] += 1;
        }
        let t = otsu_level(&hist);
        assert!((56..180).contains(&t), "t = {t}");
        assert_eq!(t, imageproc::contrast::otsu_level(&img));
    }

    #[test]
    fn hysteresis_keeps_weak_pixels_connected_to_strong_ones() {
        // A row of candidates: one strong, the rest weak but connected; a
        // second weak run alone.
        let (w, h) = (20, 5);
        let mut mag = vec![0u16; w * h];
        let mut state = vec![0u8; w * h];
        let mut cands = vec![];
        for x in 2..10 {
            mag[2 * w + x] = if x == 5 { 100 } else { 40 };
        }
        for x in 13..18 {
            mag[2 * w + x] = 40;
        }
        for x in (2..10).chain(13..18) {
            state[2 * w + x] = CAND;
            cands.push((2 * w + x) as u32);
        }
        let (g, mut stack, mut edges) = (vec![0i16; w * h], vec![], vec![]);
        hysteresis(
            &mag, &g, &g, w, h, 30, 90, &mut state, &cands, &mut stack, &mut edges,
        );
        let mut xs: Vec<u16> = edges.iter().map(|e| e.x).collect();
        xs.sort();
        assert_eq!(xs, (2..10).collect::<Vec<u16>>());
    }
}
