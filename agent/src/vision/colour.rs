//! From a colour frame to the one grey channel the detector works on, chosen
//! per frame so that the rows stand out whatever the sensor.
//!
//! - Pseudo-colour thermal (ironbow, rainbow, plasma, inferno, magma,
//!   viridis...): when nearly all of the frame's colours lie on one of the
//!   known palettes, each colour is mapped back to its level on that palette,
//!   which is the temperature. Luminance is not monotonic along most
//!   palettes (rainbow's yellow is brighter than its red), so it would fold
//!   the temperature scale.
//! - Grey-looking RGB (white-hot or black-hot saved as RGB): luminance.
//! - Any other RGB (visible-light cameras): the frame's first principal
//!   component of colour, the projection with the largest spread, so that
//!   blue panels against green grass of about their luminance separate.
//!
//! [`ToGrey`] owns the per-palette inversion tables (built the first time a
//! palette is seen, then kept for the stream) and the sample buffer, so a
//! steady stream allocates nothing. The choice is made again on every frame
//! from a sparse sample: a stream may switch palette, and the test costs
//! far less than the conversion.

use image::{DynamicImage, GrayImage};

/// A thermal false-colour palette the detector can invert: a piecewise
/// linear ramp from cold (level 0) to hot (level 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum KnownPalette {
    Ironbow,
    IronRed,
    Rainbow,
    RainbowHc,
    Plasma,
    Inferno,
    Magma,
    Viridis,
}

impl KnownPalette {
    pub const ALL: [KnownPalette; 8] = [
        KnownPalette::Ironbow,
        KnownPalette::IronRed,
        KnownPalette::Rainbow,
        KnownPalette::RainbowHc,
        KnownPalette::Plasma,
        KnownPalette::Inferno,
        KnownPalette::Magma,
        KnownPalette::Viridis,
    ];

    /// The ramp's stops, (level, RGB), levels rising from 0 to 1. Ironbow
    /// and rainbow as FLIR ships them (black-violet-red-orange-yellow-
    /// white; blue-cyan-green-yellow-red); iron red as a DJI Zenmuse XT2
    /// saves it (the median colour of real frames at each level, levels
    /// spaced by distance along the ramp); the perceptual ramps from
    /// matplotlib's published tables, sampled every 1/8.
    pub fn stops(self) -> &'static [(f32, [u8; 3])] {
        match self {
            KnownPalette::Ironbow => &[
                (0.00, [0, 0, 10]),
                (0.15, [40, 0, 100]),
                (0.35, [135, 0, 155]),
                (0.55, [215, 55, 60]),
                (0.75, [250, 145, 0]),
                (0.90, [255, 215, 50]),
                (1.00, [255, 255, 240]),
            ],
            KnownPalette::IronRed => &[
                (0.000, [0, 0, 16]),
                (0.157, [34, 14, 106]),
                (0.242, [79, 14, 134]),
                (0.328, [132, 17, 136]),
                (0.394, [170, 28, 125]),
                (0.451, [191, 45, 102]),
                (0.524, [207, 68, 66]),
                (0.594, [218, 91, 31]),
                (0.661, [229, 129, 18]),
                (0.754, [237, 184, 34]),
                (0.846, [251, 216, 79]),
                (1.000, [255, 245, 170]),
            ],
            KnownPalette::Rainbow => &[
                (0.0, [0, 0, 130]),
                (0.2, [0, 60, 255]),
                (0.4, [0, 220, 220]),
                (0.6, [60, 230, 0]),
                (0.8, [255, 200, 0]),
                (1.0, [255, 0, 0]),
            ],
            KnownPalette::RainbowHc => &[
                (0.0, [0, 0, 0]),
                (0.15, [80, 0, 160]),
                (0.3, [0, 0, 255]),
                (0.45, [0, 220, 255]),
                (0.6, [0, 230, 0]),
                (0.75, [255, 255, 0]),
                (0.9, [255, 0, 0]),
                (1.0, [255, 255, 255]),
            ],
            KnownPalette::Plasma => &[
                (0.0, [13, 8, 135]),
                (0.125, [75, 3, 161]),
                (0.25, [126, 3, 168]),
                (0.375, [168, 34, 150]),
                (0.5, [204, 71, 120]),
                (0.625, [230, 108, 92]),
                (0.75, [248, 149, 64]),
                (0.875, [253, 195, 40]),
                (1.0, [240, 249, 33]),
            ],
            KnownPalette::Inferno => &[
                (0.0, [0, 0, 4]),
                (0.125, [31, 12, 72]),
                (0.25, [85, 15, 109]),
                (0.375, [136, 34, 106]),
                (0.5, [186, 54, 85]),
                (0.625, [227, 89, 51]),
                (0.75, [249, 140, 10]),
                (0.875, [249, 201, 50]),
                (1.0, [252, 255, 164]),
            ],
            KnownPalette::Magma => &[
                (0.0, [0, 0, 4]),
                (0.125, [28, 16, 68]),
                (0.25, [79, 18, 123]),
                (0.375, [129, 37, 129]),
                (0.5, [181, 54, 122]),
                (0.625, [229, 80, 100]),
                (0.75, [251, 135, 97]),
                (0.875, [254, 194, 135]),
                (1.0, [252, 253, 191]),
            ],
            KnownPalette::Viridis => &[
                (0.0, [68, 1, 84]),
                (0.125, [72, 40, 120]),
                (0.25, [62, 74, 137]),
                (0.375, [49, 104, 142]),
                (0.5, [38, 130, 142]),
                (0.625, [31, 158, 137]),
                (0.75, [53, 183, 121]),
                (0.875, [109, 205, 89]),
                (1.0, [253, 231, 37]),
            ],
        }
    }

    /// Colour of level `x` in [0, 1] (clamped).
    pub fn colour(self, x: f32) -> [f32; 3] {
        let stops = self.stops();
        let x = x.clamp(0.0, 1.0);
        for w in stops.windows(2) {
            let ((a, ca), (b, cb)) = (w[0], w[1]);
            if x <= b {
                let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
                return std::array::from_fn(|k| ca[k] as f32 + (cb[k] as f32 - ca[k] as f32) * t);
            }
        }
        let last = stops[stops.len() - 1].1;
        last.map(|v| v as f32)
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Which conversion colour frames get (the detector's `grey` option):
/// `auto` chooses per frame as this module describes; the others force one
/// conversion, for comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GreyChoice {
    #[default]
    Auto,
    Luminance,
    Projection,
}

/// How a frame was turned into grey (reported with each detection).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, Default)]
#[serde(rename_all = "kebab-case", tag = "method")]
pub enum GreyMethod {
    /// 8-bit grey taken as it is.
    #[default]
    Grey,
    /// 16-bit grey stretched between its 0.5 and 99.5 percentiles.
    Stretch16,
    /// Rec. 601 luminance of a frame whose colours are (nearly) grey.
    Luminance,
    /// Each colour's level on this thermal palette.
    Palette { palette: KnownPalette },
    /// The first principal component of the frame's colours, as weights on
    /// (R, G, B) whose absolute values sum to 1.
    Projection { weights: [f32; 3] },
}

/// Colours further than this from a palette's ramp (RGB distance) are off
/// it. JPEG's chroma subsampling smears colour across sharp edges by tens
/// of levels (real XT2 frames: 8 % of colours beyond 30), so the bound is
/// wide ...
const ON_PALETTE_DIST: i32 = 45;
/// ... and the share of the sampled colours within it high (text, a legend
/// bar or a logo may be the rest) ...
const ON_PALETTE_SHARE: f32 = 0.9;
/// ... and half of them must lie close to the ramp (real XT2 frames: the
/// median distance 13 to 17).
const NEAR_PALETTE_DIST: i32 = 20;
/// A sampled colour whose channels differ by at most this is grey.
const GREY_CHROMA: i32 = 24;
/// Share of grey samples above which the frame is treated as grey.
const GREY_SHARE: f32 = 0.9;
/// Sampled pixels per frame for the choice.
const SAMPLES: usize = 1024;

/// Quantisation of the inversion tables: 5 bits per channel.
const Q: usize = 32;

/// A palette's inversion table: for each 5-bit (R, G, B) cell, the level
/// (0..255) of the nearest colour on the ramp.
#[derive(Debug)]
struct Inverse {
    level: Box<[u8; Q * Q * Q]>,
}

impl Inverse {
    fn build(p: KnownPalette) -> Self {
        // The ramp at 256 levels; each cell takes the nearest.
        let ramp: Vec<[f32; 3]> = (0..256).map(|i| p.colour(i as f32 / 255.0)).collect();
        let mut level = Box::new([0u8; Q * Q * Q]);
        for r in 0..Q {
            for g in 0..Q {
                for b in 0..Q {
                    let c = [r, g, b].map(|v| (v * 8 + 4) as f32);
                    let mut best = (f32::MAX, 0u8);
                    for (i, q) in ramp.iter().enumerate() {
                        let d =
                            (c[0] - q[0]).powi(2) + (c[1] - q[1]).powi(2) + (c[2] - q[2]).powi(2);
                        if d < best.0 {
                            best = (d, i as u8);
                        }
                    }
                    level[(r * Q + g) * Q + b] = best.1;
                }
            }
        }
        Self { level }
    }

    #[inline]
    fn of(&self, p: &[u8]) -> u8 {
        self.level[((p[0] as usize >> 3) * Q + (p[1] as usize >> 3)) * Q + (p[2] as usize >> 3)]
    }
}

/// Squared distance from colour `c` to the segment `a`-`b`.
fn seg_dist2(c: [i32; 3], a: [u8; 3], b: [u8; 3]) -> i32 {
    let a = a.map(|v| v as f32);
    let b = b.map(|v| v as f32);
    let c = c.map(|v| v as f32);
    let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let ac = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2];
    let t = if len2 > 0.0 {
        ((ab[0] * ac[0] + ab[1] * ac[1] + ab[2] * ac[2]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let d: f32 = (0..3).map(|k| (ac[k] - t * ab[k]).powi(2)).sum();
    d as i32
}

/// The grey conversion with its tables and buffers; one per camera stream.
#[derive(Debug, Default)]
pub struct ToGrey {
    inverse: [Option<Inverse>; KnownPalette::ALL.len()],
    samples: Vec<[u8; 3]>,
    choice: GreyChoice,
    /// For a camera stream ([`Self::keep_for_stream`]): the kind of frame
    /// last decided and the frames since.
    stream: Option<Kept>,
    /// A natural-colour frame's blue-minus-red, written beside its grey
    /// when `blueness_wanted` ([`Self::blueness`]); `blueness_valid` says
    /// it is the last frame's.
    blueness: GrayImage,
    blueness_wanted: bool,
    blueness_valid: bool,
}

/// What a stream's frames were last found to be, kept for
/// [`STREAM_KEEP_FRAMES`] frames.
#[derive(Debug, Clone, Copy, Default)]
struct Kept {
    kind: Option<Kind>,
    frames: u32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Grey,
    Palette(KnownPalette),
    Colour,
}

/// A stream's kind of frame is decided again after this many frames (about
/// a second at a thermal camera's 9-30 fps): a pilot may switch palette in
/// flight. A palette kept is checked on every frame against that palette
/// alone, and decided again at once when the frame is off it.
pub const STREAM_KEEP_FRAMES: u32 = 15;

impl ToGrey {
    pub fn new() -> Self {
        Self::default()
    }

    /// The frames to come are one camera's stream: the kind of frame (grey,
    /// a palette, natural colour) is kept from frame to frame and decided
    /// again every [`STREAM_KEEP_FRAMES`] frames, or at once when a kept
    /// palette no longer fits; the projection's weights still follow each
    /// frame. Off (the default): every frame is decided on its own, as
    /// files of different cameras need.
    pub fn keep_for_stream(&mut self, on: bool) {
        self.stream = on.then(Kept::default);
    }

    /// Natural-colour frames also get their blue-minus-red,
    /// `128 + (B - R) / 2`, at the grey's size ([`Self::blueness`]); taken
    /// from the same block sums as the grey when it is reduced.
    pub fn want_blueness(&mut self, on: bool) {
        self.blueness_wanted = on;
    }

    /// The next frame is handed in as grey, past the conversion: the last
    /// frame's blue-minus-red is not its own.
    pub fn forget_blueness(&mut self) {
        self.blueness_valid = false;
    }

    /// The last frame's blue-minus-red, when it was natural colour and
    /// [`Self::want_blueness`] is on.
    pub fn blueness(&self) -> Option<&GrayImage> {
        self.blueness_valid.then_some(&self.blueness)
    }

    /// Convert `img` into `out` (reusing its buffer when the size is
    /// unchanged) and say how.
    pub fn convert(&mut self, img: &DynamicImage, out: &mut GrayImage) -> GreyMethod {
        self.convert_with(img, out, GreyChoice::Auto)
    }

    /// [`Self::convert`], colour frames converted as `choice` says.
    pub fn convert_with(
        &mut self,
        img: &DynamicImage,
        out: &mut GrayImage,
        choice: GreyChoice,
    ) -> GreyMethod {
        self.choice = choice;
        self.blueness_valid = false;
        let (w, h) = (img.width(), img.height());
        if out.dimensions() != (w, h) {
            *out = GrayImage::new(w, h);
        }
        // An image buffer may hold more samples than its pixels (the
        // `image` crate accepts a longer buffer): only the pixels count.
        let n = w as usize * h as usize;
        match img {
            DynamicImage::ImageLuma8(g) => {
                out.copy_from_slice(&g.as_raw()[..n]);
                GreyMethod::Grey
            }
            DynamicImage::ImageRgb8(rgb) => self.colour(&rgb.as_raw()[..3 * n], 3, out),
            DynamicImage::ImageRgba8(rgba) => self.colour(&rgba.as_raw()[..4 * n], 4, out),
            DynamicImage::ImageLuma16(g) => {
                super::load::stretch16(&g.as_raw()[..n], out);
                GreyMethod::Stretch16
            }
            DynamicImage::ImageRgb16(_)
            | DynamicImage::ImageRgba16(_)
            | DynamicImage::ImageLumaA16(_) => {
                super::load::stretch16(img.to_luma16().as_raw(), out);
                GreyMethod::Stretch16
            }
            other => {
                let rgb = other.to_rgb8();
                self.colour(rgb.as_raw(), 3, out)
            }
        }
    }

    /// [`Self::convert_with`] and [`super::downsample`] by `f` in one: `out`
    /// gets the frame reduced by `f`, each pixel the grey of an f x f
    /// block. A linear conversion (luminance, projection) of a colour frame
    /// is taken on the block's sums, so the full-size grey is never
    /// written; anything else is converted into `full` first, then reduced.
    pub fn convert_reduced(
        &mut self,
        img: &DynamicImage,
        f: u32,
        out: &mut GrayImage,
        full: &mut GrayImage,
        choice: GreyChoice,
    ) -> GreyMethod {
        self.choice = choice;
        self.blueness_valid = false;
        // A factor of 0 means none (and would divide by zero).
        let f = f.max(1);
        let (px, stride) = match img {
            DynamicImage::ImageRgb8(rgb) if f > 1 => (rgb.as_raw(), 3),
            DynamicImage::ImageRgba8(rgba) if f > 1 => (rgba.as_raw(), 4),
            _ => {
                let m = self.convert_with(img, full, choice);
                super::downsample(full, f, out);
                return m;
            }
        };
        let (w, h) = (img.width(), img.height());
        let method = self.decide(px, stride);
        let linear = match method {
            GreyMethod::Luminance => Some(([77, 150, 29], 128)),
            GreyMethod::Projection { weights } => Some(projection_fixed(weights, &self.samples)),
            _ => None,
        };
        match linear {
            Some((wi, off)) => {
                let blue = (self.blueness_wanted
                    && matches!(method, GreyMethod::Projection { .. }))
                .then_some(&mut self.blueness);
                self.blueness_valid = blue.is_some();
                reduce_linear(px, stride, w, h, f, wi, off, out, blue)
            }
            None => {
                if full.dimensions() != (w, h) {
                    *full = GrayImage::new(w, h);
                }
                self.apply(method, px, stride, full);
                super::downsample(full, f, out);
            }
        }
        method
    }

    /// The palette the frame's colours lie on, if any, with the share of
    /// samples on it (exposed for tests and the accuracy tools).
    pub fn palette_of(&mut self, px: &[u8], stride: usize) -> Option<KnownPalette> {
        self.sample(px, stride);
        self.choose_palette()
    }

    /// Each pixel's level on `p`, into `out` (0 cold .. 255 hot).
    pub fn invert_palette(&mut self, p: KnownPalette, px: &[u8], stride: usize, out: &mut [u8]) {
        let inv = self.inverse[p.index()].get_or_insert_with(|| Inverse::build(p));
        for (o, c) in out.iter_mut().zip(px.chunks_exact(stride)) {
            *o = inv.of(c);
        }
    }

    fn sample(&mut self, px: &[u8], stride: usize) {
        self.samples.clear();
        let n = px.len() / stride;
        if n == 0 {
            return;
        }
        // A fixed, well spread subset: a stride coprime with common widths
        // so the samples do not line up in columns.
        let step = (n / SAMPLES).max(1) | 1;
        let mut i = step / 2;
        while i < n && self.samples.len() < SAMPLES {
            let p = &px[i * stride..i * stride + 3];
            self.samples.push([p[0], p[1], p[2]]);
            i += step;
        }
    }

    fn choose_palette(&self) -> Option<KnownPalette> {
        let mut best: Option<(usize, KnownPalette)> = None;
        for p in KnownPalette::ALL {
            if let Some(near) = self.on_palette(p) {
                if best.is_none_or(|(b, _)| near > b) {
                    best = Some((near, p));
                }
            }
        }
        best.map(|(_, p)| p)
    }

    /// When the sampled colours lie on `p`, how many lie close to its ramp.
    fn on_palette(&self, p: KnownPalette) -> Option<usize> {
        let n = self.samples.len();
        if n == 0 {
            return None;
        }
        let lim = ON_PALETTE_DIST * ON_PALETTE_DIST;
        let near_lim = NEAR_PALETTE_DIST * NEAR_PALETTE_DIST;
        // A palette is given up as soon as too many samples are off it (or
        // too few near) for it to pass: on a visible-light frame every ramp
        // goes after a tenth of the samples, not all of them.
        let off_max = n - (ON_PALETTE_SHARE * n as f32).ceil() as usize;
        let far_max = n / 2;
        let stops = p.stops();
        let (mut on, mut near) = (0usize, 0usize);
        // Levels seen, coarsely: a frame of one colour is on every ramp
        // that passes through it and says nothing about which.
        let mut seen = [false; 16];
        for (k, c) in self.samples.iter().enumerate() {
            if k - on > off_max || k - near > far_max {
                break;
            }
            let c = c.map(|v| v as i32);
            let mut dmin = i32::MAX;
            let mut at = 0usize;
            for (k, s) in stops.windows(2).enumerate() {
                let d = seg_dist2(c, s[0].1, s[1].1);
                if d < dmin {
                    dmin = d;
                    at = k;
                }
            }
            near += (dmin <= near_lim) as usize;
            if dmin <= lim {
                on += 1;
                let lv = 0.5 * (stops[at].0 + stops[at + 1].0);
                seen[((lv * 16.0) as usize).min(15)] = true;
            }
        }
        let spread = seen.iter().filter(|&&s| s).count();
        (on as f32 >= ON_PALETTE_SHARE * n as f32 && 2 * near >= n && spread >= 2).then_some(near)
    }

    fn colour(&mut self, px: &[u8], stride: usize, out: &mut GrayImage) -> GreyMethod {
        let method = self.decide(px, stride);
        self.apply(method, px, stride, out);
        if self.blueness_wanted && matches!(method, GreyMethod::Projection { .. }) {
            blueness_full(px, stride, out.width(), out.height(), &mut self.blueness);
            self.blueness_valid = true;
        }
        method
    }

    /// Converts `px` into `out` (of the frame's size) as `method` says.
    fn apply(&mut self, method: GreyMethod, px: &[u8], stride: usize, out: &mut GrayImage) {
        match method {
            GreyMethod::Palette { palette } => {
                self.invert_palette(palette, px, stride, out.as_mut())
            }
            GreyMethod::Projection { weights } => project(px, stride, weights, &self.samples, out),
            _ => luminance(px, stride, out),
        }
    }

    /// How this colour frame becomes grey, from a sample of it (kept for
    /// the conversion).
    fn decide(&mut self, px: &[u8], stride: usize) -> GreyMethod {
        self.sample(px, stride);
        match self.choice {
            GreyChoice::Auto => {}
            GreyChoice::Luminance => return GreyMethod::Luminance,
            GreyChoice::Projection => {
                return GreyMethod::Projection {
                    weights: principal_component(&self.samples),
                }
            }
        }
        let kept = self
            .stream
            .and_then(|k| k.kind.filter(|_| k.frames < STREAM_KEEP_FRAMES));
        let kind = match kept {
            Some(Kind::Palette(p)) if self.on_palette(p).is_some() => Kind::Palette(p),
            Some(Kind::Grey) if self.looks_grey() => Kind::Grey,
            Some(Kind::Colour) if !self.looks_grey() => Kind::Colour,
            _ => {
                let kind = self.kind_of_frame();
                if let Some(k) = &mut self.stream {
                    *k = Kept {
                        kind: Some(kind),
                        frames: 0,
                    };
                }
                kind
            }
        };
        if let Some(k) = &mut self.stream {
            k.frames += 1;
        }
        match kind {
            Kind::Grey => GreyMethod::Luminance,
            Kind::Palette(palette) => GreyMethod::Palette { palette },
            Kind::Colour => GreyMethod::Projection {
                weights: principal_component(&self.samples),
            },
        }
    }

    /// Nearly every sampled colour is grey.
    fn looks_grey(&self) -> bool {
        let n = self.samples.len().max(1);
        let grey = self
            .samples
            .iter()
            .filter(|c| {
                let (lo, hi) = (c.iter().min().unwrap(), c.iter().max().unwrap());
                (*hi as i32 - *lo as i32) <= GREY_CHROMA
            })
            .count();
        grey as f32 >= GREY_SHARE * n as f32
    }

    /// The kind of the sampled frame, decided from scratch.
    fn kind_of_frame(&self) -> Kind {
        if self.looks_grey() {
            Kind::Grey
        } else if let Some(p) = self.choose_palette() {
            Kind::Palette(p)
        } else {
            Kind::Colour
        }
    }
}

fn luminance(px: &[u8], stride: usize, out: &mut GrayImage) {
    for (o, p) in out.iter_mut().zip(px.chunks_exact(stride)) {
        *o = ((77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8) as u8;
    }
}

/// The direction of largest spread of the sampled colours (power iteration
/// on their 3x3 covariance), scaled so its absolute weights sum to 1 (a
/// grey ramp then keeps its own contrast) and signed so that white projects
/// above black where the direction allows.
pub fn principal_component(samples: &[[u8; 3]]) -> [f32; 3] {
    let n = samples.len().max(1) as f32;
    let mut mean = [0f32; 3];
    for c in samples {
        for k in 0..3 {
            mean[k] += c[k] as f32;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut cov = [[0f32; 3]; 3];
    for c in samples {
        let d = [0, 1, 2].map(|k| c[k] as f32 - mean[k]);
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += d[i] * d[j];
            }
        }
    }
    let lum = [0.299f32, 0.587, 0.114];
    let mut v = lum;
    for _ in 0..32 {
        let nv = [0, 1, 2].map(|i| (0..3).map(|j| cov[i][j] * v[j]).sum::<f32>());
        let norm = nv.iter().map(|x| x * x).sum::<f32>().sqrt();
        if norm < 1e-6 {
            // No spread at all: luminance is as good as any.
            return lum;
        }
        v = nv.map(|x| x / norm);
    }
    let l1: f32 = v.iter().map(|x| x.abs()).sum();
    let sign = if v.iter().sum::<f32>() < 0.0 {
        -1.0
    } else {
        1.0
    };
    v.map(|x| sign * x / l1)
}

/// The projection in fixed point: grey = (wi . RGB + off) >> 8 is
/// weights . (RGB - mean) + 128, rounded, the mean over `samples`.
fn projection_fixed(w: [f32; 3], samples: &[[u8; 3]]) -> ([i32; 3], i32) {
    let n = samples.len().max(1) as f32;
    let mean: f32 = samples
        .iter()
        .map(|c| w[0] * c[0] as f32 + w[1] * c[1] as f32 + w[2] * c[2] as f32)
        .sum::<f32>()
        / n;
    let wi = w.map(|x| (x * 256.0).round() as i32);
    (wi, ((128.0 - mean) * 256.0).round() as i32 + 128)
}

/// The frame reduced by `f` (right and bottom remainders dropped, as
/// [`super::downsample`]), each pixel (wi . S + off f^2) / (256 f^2) with S
/// the f x f block's sums of R, G and B: the block mean of the per-pixel
/// grey (wi . RGB + off) >> 8, clamped to 0..255.
#[allow(clippy::too_many_arguments)]
fn reduce_linear(
    px: &[u8],
    stride: usize,
    width: u32,
    height: u32,
    f: u32,
    wi: [i32; 3],
    off: i32,
    out: &mut GrayImage,
    mut blue: Option<&mut GrayImage>,
) {
    let (w, h) = (width / f, height / f);
    if out.dimensions() != (w, h) {
        *out = GrayImage::new(w, h);
    }
    if let Some(b) = blue.as_deref_mut() {
        if b.dimensions() != (w, h) {
            *b = GrayImage::new(w, h);
        }
    }
    let (fw, f, w) = (width as usize, f as usize, w as usize);
    let n = (f * f) as i64;
    let (bias, div) = (off as i64 * n, 256 * n);
    // A power of two (f = 2, 4, ...) divides by a shift; floor either way.
    let shift = (div as u64).is_power_of_two().then(|| div.trailing_zeros());
    let linear = |wi: [i32; 3], bias: i64, s: [i64; 3]| {
        let v = wi[0] as i64 * s[0] + wi[1] as i64 * s[1] + wi[2] as i64 * s[2] + bias;
        let v = match shift {
            Some(k) => v >> k,
            None => (v as f64 / div as f64).floor() as i64,
        };
        v.clamp(0, 255) as u8
    };
    let blue_bias = BLUENESS_OFF as i64 * n;
    let row_len = fw * stride;
    if f == 2 {
        // The common case (VGA to QVGA) on its own, the channel count known
        // to the compiler.
        match stride {
            3 => reduce_by_2::<3>(px, row_len, w, wi, off, out, blue),
            _ => reduce_by_2::<4>(px, row_len, w, wi, off, out, blue),
        }
        return;
    }
    for (y, row) in out.as_mut().chunks_exact_mut(w).enumerate() {
        let rows = &px[y * f * row_len..(y * f + f) * row_len];
        let mut blue_row = blue
            .as_deref_mut()
            .map(|b| &mut b.as_mut()[y * w..(y + 1) * w]);
        for (x, o) in row.iter_mut().enumerate() {
            let mut s = [0i64; 3];
            for r in rows.chunks_exact(row_len) {
                for p in r[x * f * stride..(x * f + f) * stride].chunks_exact(stride) {
                    s[0] += p[0] as i64;
                    s[1] += p[1] as i64;
                    s[2] += p[2] as i64;
                }
            }
            *o = linear(wi, bias, s);
            if let Some(b) = blue_row.as_deref_mut() {
                b[x] = linear(BLUENESS_W, blue_bias, s);
            }
        }
    }
}

/// [`reduce_linear`] by 2 for `C` channels a pixel: the sums of four
/// pixels and the weights fit in i32, and the division is a shift by 10.
fn reduce_by_2<const C: usize>(
    px: &[u8],
    row_len: usize,
    w: usize,
    wi: [i32; 3],
    off: i32,
    out: &mut GrayImage,
    mut blue: Option<&mut GrayImage>,
) {
    let bias = 4 * off;
    for (y, row) in out.as_mut().chunks_exact_mut(w).enumerate() {
        let a = &px[2 * y * row_len..(2 * y + 1) * row_len];
        let b = &px[(2 * y + 1) * row_len..(2 * y + 2) * row_len];
        let pairs = a.chunks_exact(2 * C).zip(b.chunks_exact(2 * C));
        let sums = |(p, q): (&[u8], &[u8])| {
            let sum = |c: usize| p[c] as i32 + p[C + c] as i32 + q[c] as i32 + q[C + c] as i32;
            [sum(0), sum(1), sum(2)]
        };
        let grey = |s: [i32; 3]| {
            let v = (wi[0] * s[0] + wi[1] * s[1] + wi[2] * s[2] + bias) >> 10;
            v.clamp(0, 255) as u8
        };
        match blue.as_deref_mut() {
            None => {
                for (o, pq) in row.iter_mut().zip(pairs) {
                    *o = grey(sums(pq));
                }
            }
            Some(bl) => {
                let bl = &mut bl.as_mut()[y * w..(y + 1) * w];
                for ((o, ob), pq) in row.iter_mut().zip(bl.iter_mut()).zip(pairs) {
                    let s = sums(pq);
                    *o = grey(s);
                    let v = (BLUENESS_W[0] * s[0] + BLUENESS_W[2] * s[2] + 4 * BLUENESS_OFF) >> 10;
                    *ob = v.clamp(0, 255) as u8;
                }
            }
        }
    }
}

/// The blue-minus-red channel, `128 + (B - R) / 2`, in the fixed point of
/// [`reduce_linear`]: the colour by which PV panels differ from vegetation,
/// soil and gravel (docs/vision.md, "Panel colour").
const BLUENESS_W: [i32; 3] = [-128, 0, 128];
const BLUENESS_OFF: i32 = 128 * 256;

/// [`BLUENESS_W`] per pixel, at full size.
fn blueness_full(px: &[u8], stride: usize, width: u32, height: u32, out: &mut GrayImage) {
    if out.dimensions() != (width, height) {
        *out = GrayImage::new(width, height);
    }
    for (o, p) in out.iter_mut().zip(px.chunks_exact(stride)) {
        let v = (BLUENESS_W[0] * p[0] as i32 + BLUENESS_W[2] * p[2] as i32 + BLUENESS_OFF) >> 8;
        *o = v.clamp(0, 255) as u8;
    }
}

/// Grey = weights . (RGB - mean) + 128, in fixed point.
fn project(px: &[u8], stride: usize, w: [f32; 3], samples: &[[u8; 3]], out: &mut GrayImage) {
    let (wi, off) = projection_fixed(w, samples);
    for (o, p) in out.iter_mut().zip(px.chunks_exact(stride)) {
        let v = (wi[0] * p[0] as i32 + wi[1] * p[1] as i32 + wi[2] * p[2] as i32 + off) >> 8;
        *o = v.clamp(0, 255) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    fn palette_frame(p: KnownPalette) -> RgbImage {
        RgbImage::from_fn(128, 96, |x, y| {
            let lv = ((x + y) % 128) as f32 / 127.0;
            Rgb(p.colour(lv).map(|v| v.round() as u8))
        })
    }

    #[test]
    fn each_palette_is_recognised_and_inverted_monotonically() {
        let mut tg = ToGrey::new();
        let mut g = GrayImage::new(1, 1);
        for p in KnownPalette::ALL {
            let img = DynamicImage::ImageRgb8(palette_frame(p));
            assert_eq!(tg.convert(&img, &mut g), GreyMethod::Palette { palette: p });
            let row: Vec<u8> = (0..128).map(|x| g.get_pixel(x, 0)[0]).collect();
            assert!(row[0] < 12 && row[127] > 243, "{p:?}: {row:?}");
            // Monotonic up to the 5-bit quantisation of the table.
            assert!(
                row.windows(8).all(|w| w[7] as i32 >= w[0] as i32 - 4),
                "{p:?}: {row:?}"
            );
        }
    }

    #[test]
    fn grey_and_natural_colour_frames_are_not_palettes() {
        let mut tg = ToGrey::new();
        let mut g = GrayImage::new(1, 1);
        let grey = RgbImage::from_fn(64, 64, |x, _| Rgb([x as u8 * 4; 3]));
        assert_eq!(
            tg.convert(&DynamicImage::ImageRgb8(grey), &mut g),
            GreyMethod::Luminance
        );
        // Blue panels on green grass, of about the same luminance.
        let field = RgbImage::from_fn(64, 64, |x, _| {
            if (20..40).contains(&x) {
                Rgb([40, 60, 130])
            } else {
                Rgb([70, 80, 40])
            }
        });
        let m = tg.convert(&DynamicImage::ImageRgb8(field), &mut g);
        assert!(matches!(m, GreyMethod::Projection { .. }), "{m:?}");
        let (panel, grass) = (g.get_pixel(30, 5)[0] as i32, g.get_pixel(5, 5)[0] as i32);
        // Their luminances differ by 3 levels; the projection by far more.
        assert!((panel - grass).abs() > 40, "{panel} {grass}");
    }

    /// Blue-violet panels across grass, 97 x 61 (odd, so reductions drop
    /// a remainder).
    fn natural_field() -> RgbImage {
        RgbImage::from_fn(97, 61, |x, y| {
            let v = ((x * 7 + y * 3) % 50) as u8;
            if (30..60).contains(&x) {
                Rgb([40 + v, 60, 130 - v])
            } else {
                Rgb([70, 80 + v, 40])
            }
        })
    }

    /// The largest difference between two grey images, levels.
    fn worst_apart(a: &GrayImage, b: &GrayImage) -> i32 {
        assert_eq!(a.dimensions(), b.dimensions());
        (a.iter().zip(b.iter()))
            .map(|(x, y)| (*x as i32 - *y as i32).abs())
            .max()
            .unwrap_or(0)
    }

    #[test]
    fn reduced_conversion_is_the_block_mean_of_the_full_one() {
        // Natural colour (projection), grey (luminance) and a palette frame,
        // reduced by 2, 3 and 4 straight from colour and through the
        // full-size grey: within one level (rounding) everywhere.
        let field = natural_field();
        let grey = RgbImage::from_fn(97, 61, |x, y| Rgb([((x * 5 + y) % 256) as u8; 3]));
        let palette = palette_frame(KnownPalette::Plasma);
        // No reduction asked (0 or 1): the full-size conversion.
        let mut tg = ToGrey::new();
        let (mut full, mut out) = (GrayImage::new(1, 1), GrayImage::new(1, 1));
        for f in [0, 1] {
            let img = DynamicImage::ImageRgb8(field.clone());
            tg.convert_reduced(&img, f, &mut out, &mut full, GreyChoice::Auto);
            assert_eq!(out.dimensions(), (97, 61), "factor {f}");
        }
        for img in [field, grey, palette].map(DynamicImage::ImageRgb8) {
            for f in [2, 3, 4] {
                let mut tg = ToGrey::new();
                let (mut full, mut reduced) = (GrayImage::new(1, 1), GrayImage::new(1, 1));
                let direct = tg.convert_reduced(&img, f, &mut reduced, &mut full, GreyChoice::Auto);
                let mut via = GrayImage::new(1, 1);
                let m = tg.convert(&img, &mut full);
                assert_eq!(m, direct, "the same choice either way");
                super::super::downsample(&full, f, &mut via);
                let worst = worst_apart(&via, &reduced);
                assert!(worst <= 1, "{m:?} by {f}: {worst} levels apart");
            }
        }
    }

    #[test]
    fn blueness_is_given_for_natural_colour_only_and_reduced_as_its_block_mean() {
        let field = natural_field();
        let img = DynamicImage::ImageRgb8(field.clone());
        let mut tg = ToGrey::new();
        let (mut full, mut out) = (GrayImage::new(1, 1), GrayImage::new(1, 1));
        tg.convert(&img, &mut full);
        assert!(tg.blueness().is_none(), "not asked for");
        tg.want_blueness(true);
        tg.convert(&img, &mut full);
        let whole = tg.blueness().expect("natural colour").clone();
        // 128 + (B - R) / 2, per pixel.
        let p = field.get_pixel(40, 10);
        let want = 128 + (p[2] as i32 - p[0] as i32) / 2;
        assert!((whole.get_pixel(40, 10)[0] as i32 - want).abs() <= 1);
        for f in [2, 3] {
            tg.convert_reduced(&img, f, &mut out, &mut full, GreyChoice::Auto);
            let reduced = tg.blueness().expect("reduced too");
            let mut via = GrayImage::new(1, 1);
            super::super::downsample(&whole, f, &mut via);
            let worst = worst_apart(&via, reduced);
            assert!(worst <= 1, "by {f}: {worst} levels apart");
        }
        // A palette frame and a grey one have no such colour.
        for other in [
            palette_frame(KnownPalette::Plasma),
            RgbImage::from_fn(97, 61, |x, y| Rgb([((x * 5 + y) % 256) as u8; 3])),
        ] {
            let img = DynamicImage::ImageRgb8(other);
            tg.convert_reduced(&img, 2, &mut out, &mut full, GreyChoice::Auto);
            assert!(tg.blueness().is_none());
            tg.convert(&img, &mut full);
            assert!(tg.blueness().is_none());
        }
    }

    #[test]
    fn a_stream_keeps_its_kind_and_notices_a_change() {
        let natural = DynamicImage::ImageRgb8(RgbImage::from_fn(64, 48, |x, y| {
            let v = ((x * 7 + y * 3) % 50) as u8;
            if (20..40).contains(&x) {
                Rgb([40 + v, 60, 130 - v])
            } else {
                Rgb([70, 80 + v, 40])
            }
        }));
        let plasma = DynamicImage::ImageRgb8(palette_frame(KnownPalette::Plasma));
        let inferno = DynamicImage::ImageRgb8(palette_frame(KnownPalette::Inferno));
        let (mut alone, mut stream) = (ToGrey::new(), ToGrey::new());
        stream.keep_for_stream(true);
        let mut g = GrayImage::new(1, 1);
        // Kept, the same answers as deciding every frame.
        for img in [&plasma, &plasma, &plasma] {
            assert_eq!(stream.convert(img, &mut g), alone.convert(img, &mut g));
        }
        // A palette switched in flight: off the kept one, decided at once.
        assert_eq!(
            stream.convert(&inferno, &mut g),
            GreyMethod::Palette {
                palette: KnownPalette::Inferno
            }
        );
        assert!(matches!(
            stream.convert(&natural, &mut g),
            GreyMethod::Projection { .. }
        ));
        // Natural colour kept: a palette that comes in is seen within the
        // frames the kind is kept for.
        let switched = (1..=STREAM_KEEP_FRAMES + 1)
            .find(|_| matches!(stream.convert(&plasma, &mut g), GreyMethod::Palette { .. }));
        assert!(switched.is_some(), "the palette was never seen");
        assert!(
            switched > Some(1),
            "natural colour was not kept: the palette seen at once"
        );
        // Not kept: every frame decided.
        assert!(matches!(
            alone.convert(&natural, &mut g),
            GreyMethod::Projection { .. }
        ));
        assert!(matches!(
            alone.convert(&plasma, &mut g),
            GreyMethod::Palette { .. }
        ));
    }

    #[test]
    fn a_single_colour_frame_has_no_palette_and_no_panic() {
        let mut tg = ToGrey::new();
        let mut g = GrayImage::new(1, 1);
        for c in [[0u8, 0, 0], [255, 255, 255], [255, 0, 0], [250, 145, 0]] {
            let img = DynamicImage::ImageRgb8(RgbImage::from_pixel(16, 16, Rgb(c)));
            let m = tg.convert(&img, &mut g);
            assert!(!matches!(m, GreyMethod::Palette { .. }), "{c:?}: {m:?}");
        }
        let one = DynamicImage::ImageRgb8(RgbImage::from_pixel(1, 1, Rgb([9, 9, 9])));
        tg.convert(&one, &mut g);
        assert_eq!(g.dimensions(), (1, 1));
    }
}
