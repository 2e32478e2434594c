//! The row detector: from one downward camera frame to the PV row under the
//! vehicle and its mid-line (thesis, chapters 2 and 3.2).
//!
//! Pipeline: grey level ([`colour`]: palette inversion, luminance or the
//! colours' principal component) -> Gaussian 5x5 -> Sobel -> non-maximum suppression
//! -> hysteresis with Otsu thresholds ([`canny`]) -> gradient-directed Hough
//! transform and line fitting ([`hough`]) -> dominant orientation, pairing of
//! edges into rows ([`rows`]) -> the target row nearest the image centre.
//! [`RowTracker`] keeps the same row across frames. A [`Detector`] owns every
//! buffer, so a steady stream of same-sized frames allocates nothing.

pub mod canny;
pub mod colour;
pub mod hough;
pub mod level;
pub mod load;
pub mod overlay;
pub mod rows;
pub mod tracker;

pub use canny::OtsuOn;
pub use colour::{GreyChoice, GreyMethod, KnownPalette, ToGrey};
pub use hough::{EdgeLine, HoughConfig};
pub use level::LevelView;
pub use rows::{RowConfig, RowInView};
pub use tracker::{RowTracker, TrackerConfig};

use image::{DynamicImage, GrayImage};
use rowpilot_core::MidLine;
use serde::{Deserialize, Serialize};

/// Everything that tunes the detector; every field has a default chosen on
/// the rendered test set (docs/vision.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Hysteresis low threshold as a fraction of the high one, in [0.4, 0.5]
    /// per the thesis (accepted in [0.1, 0.9]).
    pub k_low: f32,
    pub otsu_on: OtsuOn,
    pub hough: HoughConfig,
    /// Edge pixels within this distance of a Hough peak refine it, pixels.
    pub fit_band_px: f32,
    /// ... and within this angle of its orientation, degrees.
    pub fit_dir_tol_deg: f32,
    pub rows: RowConfig,
    /// Frames wider than this are reduced by an integer factor (box average
    /// of f x f pixels) before detection; 0 never reduces. Results are in
    /// the frame's own pixels. Rows are tens of pixels wide, so a working
    /// width of ~320-400 keeps sub-pixel mid-lines and costs a quarter of
    /// the full-resolution time, while the averaging calms ground texture
    /// that the 5x5 blur alone leaves as edges (docs/vision.md: measured).
    pub max_work_width: u32,
    /// How colour frames become grey (`auto`: palette inversion, luminance
    /// of grey-looking frames, else the colours' principal component).
    pub grey: GreyChoice,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            k_low: 0.4,
            otsu_on: OtsuOn::Gradient,
            hough: HoughConfig::default(),
            fit_band_px: 2.5,
            fit_dir_tol_deg: 6.0,
            rows: RowConfig::default(),
            max_work_width: 400,
            grey: GreyChoice::Auto,
        }
    }
}

/// A configuration value outside the range the detector works in, named
/// as it is written under `[detector]`.
pub type ConfigError = rowpilot_core::OutOfRange;

/// The range check of one detector field, its value as configured.
pub(crate) fn check(
    field: &'static str,
    ok: bool,
    what: &'static str,
    value: f32,
) -> Result<(), ConfigError> {
    ConfigError::check(field, ok, what, value as f64)
}

impl DetectorConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let h = &self.hough;
        check(
            "k_low",
            (0.1..=0.9).contains(&self.k_low),
            "in [0.1, 0.9]",
            self.k_low,
        )?;
        check(
            "hough.theta_res_deg",
            (0.05..=5.0).contains(&h.theta_res_deg),
            "in [0.05, 5]",
            h.theta_res_deg,
        )?;
        check(
            "hough.rho_res_px",
            (0.25..=8.0).contains(&h.rho_res_px),
            "in [0.25, 8]",
            h.rho_res_px,
        )?;
        check(
            "hough.window_deg",
            (0.0..=90.0).contains(&h.window_deg),
            "in [0, 90]",
            h.window_deg,
        )?;
        check(
            "hough.min_votes_frac",
            (0.01..=2.0).contains(&h.min_votes_frac),
            "in [0.01, 2]",
            h.min_votes_frac,
        )?;
        check(
            "hough.max_peaks",
            (1..=1000).contains(&h.max_peaks),
            "in [1, 1000]",
            h.max_peaks as f32,
        )?;
        check(
            "fit_band_px",
            (0.5..=20.0).contains(&self.fit_band_px),
            "in [0.5, 20]",
            self.fit_band_px,
        )?;
        check(
            "fit_dir_tol_deg",
            (0.5..=45.0).contains(&self.fit_dir_tol_deg),
            "in [0.5, 45]",
            self.fit_dir_tol_deg,
        )?;
        check(
            "max_work_width",
            self.max_work_width == 0 || self.max_work_width >= 64,
            "0 (never reduce) or at least 64",
            self.max_work_width as f32,
        )?;
        self.rows.validate()
    }
}

/// What one frame showed. Borrowed from the [`Detector`] that made it.
#[derive(Debug, Clone, Default)]
pub struct Detection {
    pub width: u32,
    pub height: u32,
    /// Rows in view, left to right.
    pub rows: Vec<RowInView>,
    /// Index in `rows` of the row nearest the image centre.
    pub target: Option<usize>,
    /// Every straight edge found, before grouping (for tuning). These and
    /// the `left`/`right` edge lines of the rows are in working pixels: the
    /// frame's pixels divided by `scale`.
    pub lines: Vec<EdgeLine>,
    /// Reduction factor from the frame to the working image (1 = none).
    pub scale: u32,
    pub edge_pixels: usize,
    pub thresholds: (u16, u16),
    /// How the frame was turned into grey.
    pub grey: GreyMethod,
    /// Why nothing could be looked for, when that is the case.
    pub unusable: Option<Unusable>,
}

/// A frame in which no row can be looked for, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, thiserror::Error)]
#[serde(rename_all = "kebab-case", tag = "reason")]
pub enum Unusable {
    #[error("frame of {width}x{height} is too small (at least {min}x{min})", min = load::MIN_SIDE)]
    TooSmall { width: u32, height: u32 },
    #[error("frame of {width}x{height} is too large (at most {side} per side and {px} pixels)", side = load::MAX_SIDE, px = load::MAX_PIXELS)]
    TooLarge { width: u32, height: u32 },
    /// Every pixel within a few grey levels: all black, saturated, or a
    /// covered lens.
    #[error("frame is uniform (grey levels {min} to {max}): nothing to see")]
    Uniform { min: u8, max: u8 },
}

/// Where the rows are expected in the image, in flight: the row's course
/// relative to the vehicle's heading and the camera's mounting, as a
/// mid-line angle (from image-up, clockwise positive, degrees), give or
/// take `tolerance_deg`. Only rows within the tolerance are reported.
/// Without a prior every orientation is searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnglePrior {
    pub angle_deg: f64,
    pub tolerance_deg: f64,
}

impl AnglePrior {
    /// A prior; the angle any finite value (taken modulo 180), the
    /// tolerance in [1, 90] degrees.
    pub fn new(angle_deg: f64, tolerance_deg: f64) -> Result<Self, ConfigError> {
        if !angle_deg.is_finite() {
            return Err(ConfigError::new("prior.angle_deg", "finite", angle_deg));
        }
        if !(1.0..=90.0).contains(&tolerance_deg) {
            return Err(ConfigError::new(
                "prior.tolerance_deg",
                "in [1, 90]",
                tolerance_deg,
            ));
        }
        Ok(Self {
            angle_deg: rowpilot_core::midline::normalise_angle_deg(angle_deg),
            tolerance_deg,
        })
    }

    /// Whether a mid-line angle lies within the tolerance.
    pub fn admits(&self, angle_deg: f64) -> bool {
        rowpilot_core::midline::normalise_angle_deg(angle_deg - self.angle_deg).abs()
            <= self.tolerance_deg
    }
}

impl Detection {
    /// Forgets what the previous frame found, keeping the allocations.
    fn clear_found(&mut self) {
        self.rows.clear();
        self.lines.clear();
        self.target = None;
        self.edge_pixels = 0;
        self.thresholds = (0, 0);
    }

    pub fn target_row(&self) -> Option<&RowInView> {
        self.target.map(|i| &self.rows[i])
    }
}

/// The row detector, with all its buffers. Reuse one per camera.
#[derive(Debug, Default)]
pub struct Detector {
    cfg: DetectorConfig,
    prior: Option<AnglePrior>,
    level_view: Option<LevelView>,
    /// The level view's map for the frame being worked on.
    level: Option<level::Level>,
    to_grey: ToGrey,
    gray: GrayImage,
    edges: canny::EdgeStage,
    hough: hough::Hough,
    grouper: rows::RowGrouper,
    work: GrayImage,
    out: Detection,
}

impl Detector {
    pub fn new(cfg: DetectorConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            ..Default::default()
        })
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.cfg
    }

    /// The orientation prior for the frames to come (`None`: search all
    /// orientations, the default). A prior outside [`AnglePrior::new`]'s
    /// ranges is refused and the detector searches all orientations.
    pub fn set_prior(&mut self, prior: Option<AnglePrior>) -> Result<(), ConfigError> {
        self.prior = None;
        if let Some(p) = prior {
            self.prior = Some(AnglePrior::new(p.angle_deg, p.tolerance_deg)?);
        }
        Ok(())
    }

    pub fn prior(&self) -> Option<AnglePrior> {
        self.prior
    }

    /// The camera's tilt for the frames to come (`None`: taken as level,
    /// the default): the rows' module pattern is then measured in the level
    /// view ([`level`]), where a frame flown at 10 degrees of roll shows it
    /// as a level one does.
    pub fn set_level_view(&mut self, view: Option<LevelView>) {
        self.level_view = view;
    }

    /// The map of the level view for a frame of `frame` pixels worked
    /// reduced by `factor` to `work`.
    fn level_for(&mut self, frame: (u32, u32), factor: u32, work: (u32, u32)) {
        self.level =
            (self.level_view.as_ref()).and_then(|v| level::Level::new(v, frame, factor, work));
    }

    /// The frames to come are one camera's stream (in flight): how colour
    /// becomes grey is kept from frame to frame ([`ToGrey::keep_for_stream`]).
    pub fn keep_for_stream(&mut self, on: bool) {
        self.to_grey.keep_for_stream(on);
    }

    /// Detect on any decoded image: 8-bit grey as it is, 16-bit grey
    /// (radiometric thermal) stretched to 8 bits, colour through
    /// [`ToGrey`] (a thermal palette inverted, or the colours' principal
    /// component).
    pub fn detect_image(&mut self, img: &DynamicImage) -> &Detection {
        if let Some(u) = size_unusable(img.width(), img.height()) {
            return self.refuse(img.width(), img.height(), u);
        }
        let f = self.work_factor(img.width());
        let method = if f == 1 {
            let mut gray = std::mem::take(&mut self.gray);
            self.to_grey.want_blueness(true);
            let method = self.to_grey.convert_with(img, &mut gray, self.cfg.grey);
            self.level_for((img.width(), img.height()), 1, gray.dimensions());
            self.detect_work(&gray);
            self.scale_up(1, img.width(), img.height());
            self.gray = gray;
            method
        } else {
            // Straight to the working resolution: a linear conversion of
            // the block means is the block mean of the conversion, and the
            // full-size grey frame is never written.
            let (mut work, mut gray) = (
                std::mem::take(&mut self.work),
                std::mem::take(&mut self.gray),
            );
            self.to_grey.want_blueness(true);
            let method = self
                .to_grey
                .convert_reduced(img, f, &mut work, &mut gray, self.cfg.grey);
            self.level_for((img.width(), img.height()), f, work.dimensions());
            self.detect_work(&work);
            self.scale_up(f, img.width(), img.height());
            (self.work, self.gray) = (work, gray);
            method
        };
        self.out.grey = method;
        &self.out
    }

    /// The integer reduction of a frame `width` wide to the working width.
    fn work_factor(&self, width: u32) -> u32 {
        let max = self.cfg.max_work_width;
        if max > 0 && width > max {
            width.div_ceil(max)
        } else {
            1
        }
    }

    fn refuse(&mut self, width: u32, height: u32, why: Unusable) -> &Detection {
        let out = &mut self.out;
        out.clear_found();
        out.scale = 1;
        out.width = width;
        out.height = height;
        out.grey = GreyMethod::Grey;
        out.unusable = Some(why);
        out
    }

    /// Detect on a grey image.
    pub fn detect_gray(&mut self, gray: &GrayImage) -> &Detection {
        let (fw, fh) = (gray.width(), gray.height());
        if let Some(u) = size_unusable(fw, fh) {
            return self.refuse(fw, fh, u);
        }
        self.out.grey = GreyMethod::Grey;
        self.to_grey.forget_blueness();
        let f = self.work_factor(fw);
        if f == 1 {
            self.level_for(gray.dimensions(), 1, gray.dimensions());
            self.detect_work(gray);
        } else {
            let mut work = std::mem::take(&mut self.work);
            downsample(gray, f, &mut work);
            self.level_for(gray.dimensions(), f, work.dimensions());
            self.detect_work(&work);
            self.work = work;
        }
        self.scale_up(f, fw, fh)
    }

    /// The last detection, made on a working image reduced by `f` from a
    /// `fw` x `fh` frame, in the frame's pixels.
    fn scale_up(&mut self, f: u32, fw: u32, fh: u32) -> &Detection {
        let out = &mut self.out;
        out.scale = f;
        out.width = fw;
        out.height = fh;
        if f > 1 {
            let (wh, s) = (((fh / f) as f64), f as f64);
            let up = |m: MidLine| {
                let p = (m.x_at(0.0, wh) * s, 0.0);
                let q = (m.x_at(wh, wh) * s, wh * s);
                MidLine::through(p, q, fh as f64).unwrap_or(m)
            };
            for r in &mut out.rows {
                r.midline = up(r.midline);
                r.left_midline = r.left_midline.map(up);
                r.right_midline = r.right_midline.map(up);
                r.width_px *= f as f32;
                r.centre_distance_px =
                    r.midline
                        .distance_to(fw as f64 / 2.0, fh as f64 / 2.0, fh as f64)
                        as f32;
            }
        }
        out
    }

    /// The detection proper, on the working image.
    fn detect_work(&mut self, gray: &GrayImage) {
        let (w, h) = (gray.width() as usize, gray.height() as usize);
        let out = &mut self.out;
        out.clear_found();
        out.unusable = None;
        if w < 8 || h < 8 {
            out.unusable = Some(Unusable::TooSmall {
                width: w as u32,
                height: h as u32,
            });
            return;
        }
        let (min, max) = gray
            .as_raw()
            .iter()
            .fold((255u8, 0u8), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        if max - min < 4 {
            out.unusable = Some(Unusable::Uniform { min, max });
            return;
        }
        self.edges
            .run(gray.as_raw(), w, h, self.cfg.k_low, self.cfg.otsu_on);
        out.edge_pixels = self.edges.edges.len();
        out.thresholds = (self.edges.low, self.edges.high);
        self.hough.run(&self.cfg.hough, &self.edges.edges, w, h);
        hough::refine_peaks(
            &self.hough,
            &self.edges.edges,
            self.cfg.fit_band_px,
            self.cfg.fit_dir_tol_deg,
            &mut out.lines,
        );
        let g = rows::Gray {
            px: &self.edges.blurred,
            width: w,
            height: h,
            level: self.level,
        };
        let prior = self.prior.map(|p| rows::Prior {
            theta: (p.angle_deg as f32)
                .to_radians()
                .rem_euclid(std::f32::consts::PI),
            tol: (p.tolerance_deg as f32).to_radians(),
        });
        let blueness = self
            .to_grey
            .blueness()
            .filter(|b| b.dimensions() == gray.dimensions())
            .map(|b| rows::Gray {
                px: b.as_raw(),
                width: w,
                height: h,
                level: None,
            });
        self.grouper
            .run(&self.cfg.rows, &out.lines, &g, blueness.as_ref(), prior);
        out.rows.extend_from_slice(&self.grouper.rows);
        out.target = self.grouper.nearest_centre();
    }

    /// Every band the last frame's row grouping weighed, accepted or not,
    /// in working pixels (see [`Detection::scale`]).
    pub fn candidates(&self) -> impl Iterator<Item = &RowInView> {
        self.grouper.candidates()
    }

    /// The last result.
    pub fn last(&self) -> &Detection {
        &self.out
    }
}

/// Why a frame of this size cannot be looked at, if it cannot.
fn size_unusable(width: u32, height: u32) -> Option<Unusable> {
    if width < load::MIN_SIDE || height < load::MIN_SIDE {
        Some(Unusable::TooSmall { width, height })
    } else if width > load::MAX_SIDE
        || height > load::MAX_SIDE
        || width as u64 * height as u64 > load::MAX_PIXELS
    {
        Some(Unusable::TooLarge { width, height })
    } else {
        None
    }
}

/// Reduce `src` by `f` in both directions, each output pixel the rounded
/// mean of an f x f block (the right and bottom remainders are dropped).
pub fn downsample(src: &GrayImage, f: u32, out: &mut GrayImage) {
    let (w, h) = (src.width() / f, src.height() / f);
    if out.dimensions() != (w, h) {
        *out = GrayImage::new(w, h);
    }
    let (sw, f, w) = (src.width() as usize, f as usize, w as usize);
    let px = src.as_raw();
    let div = (f * f) as u32;
    for (y, row) in out.as_mut().chunks_exact_mut(w).enumerate() {
        if f == 2 {
            // The common case (VGA to QVGA), written so it vectorises.
            let a = &px[2 * y * sw..2 * y * sw + 2 * w];
            let b = &px[(2 * y + 1) * sw..(2 * y + 1) * sw + 2 * w];
            for ((o, pa), pb) in row.iter_mut().zip(a.chunks_exact(2)).zip(b.chunks_exact(2)) {
                *o = ((pa[0] as u16 + pa[1] as u16 + pb[0] as u16 + pb[1] as u16 + 2) >> 2) as u8;
            }
            continue;
        }
        for (x, o) in row.iter_mut().enumerate() {
            let mut acc = 0u32;
            for dy in 0..f {
                let base = (y * f + dy) * sw + x * f;
                acc += px[base..base + f].iter().map(|&v| v as u32).sum::<u32>();
            }
            *o = ((acc + div / 2) / div) as u8;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use image::Luma;

    /// A synthetic frame: a bright band between two straight edges on a dark
    /// ground, with the given mid-line x at the middle row and angle.
    pub(crate) fn band_image(
        w: u32,
        h: u32,
        x_mid: f32,
        angle_deg: f32,
        width: f32,
        bright: bool,
    ) -> GrayImage {
        let (s, c) = angle_deg.to_radians().sin_cos();
        let (fg, bg) = if bright { (200u8, 60u8) } else { (50u8, 170u8) };
        GrayImage::from_fn(w, h, |x, y| {
            // Distance across the band, sampled 4x4 for anti-aliasing.
            let mut acc = 0f32;
            for sy in 0..4 {
                for sx in 0..4 {
                    let px = x as f32 + (sx as f32 + 0.5) / 4.0;
                    let py = y as f32 + (sy as f32 + 0.5) / 4.0;
                    // Line direction (sin a, -cos a); normal (cos a, sin a).
                    let d = (px - x_mid) * c + (py - h as f32 / 2.0) * s;
                    // Along the band: module frames every 30 px, 2 px wide.
                    let t = -(px - x_mid) * s + (py - h as f32 / 2.0) * c;
                    let frame = t.rem_euclid(30.0) < 2.0;
                    let v = if d.abs() > width / 2.0 {
                        bg
                    } else if frame {
                        (fg as u16 + bg as u16) as u8 / 2
                    } else {
                        fg
                    };
                    acc += v as f32;
                }
            }
            Luma([(acc / 16.0).round() as u8])
        })
    }

    #[test]
    fn an_image_buffer_longer_than_its_pixels_is_read_as_its_pixels() {
        // `image` accepts a buffer with more samples than the image has
        // pixels; only the pixels are the frame.
        let exact = band_image(640, 480, 300.5, 0.0, 80.0, true);
        let mut long = exact.as_raw().clone();
        long.resize(long.len() * 3, 255);
        let long = GrayImage::from_raw(640, 480, long).unwrap();
        let rgb = DynamicImage::ImageLuma8(exact.clone()).to_rgb8();
        let mut long_rgb = rgb.as_raw().clone();
        long_rgb.resize(long_rgb.len() * 2, 0);
        let long_rgb = image::RgbImage::from_raw(640, 480, long_rgb).unwrap();
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let want = det.detect_gray(&exact).target_row().map(|r| r.midline);
        assert!(want.is_some());
        for img in [
            DynamicImage::ImageLuma8(long.clone()),
            DynamicImage::ImageRgb8(long_rgb.clone()),
        ] {
            for max_work_width in [0, 400] {
                let mut det = Detector::new(DetectorConfig {
                    max_work_width,
                    ..Default::default()
                })
                .unwrap();
                let got = det.detect_image(&img).target_row().map(|r| r.midline.x_px);
                let x = got.unwrap_or_else(|| panic!("no row at work width {max_work_width}"));
                assert!((x - 300.5).abs() < 1.0, "{x}");
            }
        }
        assert!(det.detect_gray(&long).target_row().is_some());
    }

    #[test]
    fn a_two_edge_band_gives_its_mid_line() {
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        for (x, a, wd, bright) in [
            (300.5f32, 0.0f32, 80.0f32, true),
            (350.2, -12.4, 60.0, false),
            (280.0, 25.0, 100.0, true),
        ] {
            let img = band_image(640, 480, x, a, wd, bright);
            let d = det.detect_gray(&img);
            let row = d
                .target_row()
                .unwrap_or_else(|| panic!("no row for {x} {a}: {d:?}"));
            assert!(
                (row.midline.x_px - x as f64).abs() < 0.5,
                "x {x}: {:?}",
                row.midline
            );
            assert!(
                (row.midline.angle_deg - a as f64).abs() < 0.2,
                "angle {a}: {:?}",
                row.midline
            );
            assert!(
                (row.width_px - wd).abs() < 1.5,
                "width {wd}: {}",
                row.width_px
            );
            assert_eq!(row.contrast > 0.0, bright);
            assert!(row.confidence > 0.5);
        }
    }

    #[test]
    fn a_flat_or_tiny_frame_has_no_row() {
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let d = det.detect_gray(&GrayImage::from_pixel(320, 240, Luma([90])));
        assert!(d.target.is_none() && d.rows.is_empty());
        let d = det.detect_gray(&GrayImage::from_pixel(1, 1, Luma([90])));
        assert!(d.target.is_none());
    }

    #[test]
    fn unusable_frames_are_named_never_a_panic() {
        use image::{Rgb, RgbImage};
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let rgb = |w, h, c| DynamicImage::ImageRgb8(RgbImage::from_pixel(w, h, Rgb(c)));
        for (img, want) in [
            (rgb(640, 480, [0, 0, 0]), "uniform"),
            (rgb(640, 480, [255, 255, 255]), "uniform"),
            (rgb(1, 1, [90, 90, 90]), "too small"),
            (rgb(7, 300, [90, 90, 90]), "too small"),
            // A side beyond any camera's: refused before any conversion.
            (rgb(20_000, 8, [90, 90, 90]), "too large"),
        ] {
            let d = det.detect_image(&img);
            let why = d.unusable.map(|u| u.to_string()).unwrap_or_default();
            assert!(d.target.is_none() && why.contains(want), "{why}");
            assert!(why.contains("frame"), "{why}");
        }
        // A frame with content is usable again.
        let band = band_image(640, 480, 300.0, 0.0, 80.0, true);
        let d = det.detect_image(&DynamicImage::ImageLuma8(band));
        assert!(d.unusable.is_none() && d.target.is_some());
    }

    #[test]
    fn a_palette_frame_with_a_legend_and_text_gives_its_row() {
        use image::{Rgb, RgbImage};
        let band = band_image(640, 480, 280.0, 8.0, 90.0, true);
        let img = RgbImage::from_fn(640, 480, |x, y| {
            if x >= 610 {
                // The legend bar: the palette from hot (top) to cold.
                let lv = 1.0 - y as f32 / 479.0;
                Rgb(KnownPalette::Ironbow.colour(lv).map(|c| c as u8))
            } else if (20..200).contains(&x) && (10..30).contains(&y) && (x / 6 + y / 4) % 3 == 0 {
                Rgb([255, 255, 255]) // text
            } else {
                let v = band.get_pixel(x, y)[0] as f32 / 255.0;
                Rgb(KnownPalette::Ironbow.colour(v).map(|c| c.round() as u8))
            }
        });
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let d = det.detect_image(&DynamicImage::ImageRgb8(img));
        assert_eq!(
            d.grey,
            GreyMethod::Palette {
                palette: KnownPalette::Ironbow
            }
        );
        let row = d.target_row().expect("the row");
        assert!((row.midline.x_px - 280.0).abs() < 2.0, "{:?}", row.midline);
        assert!(
            (row.midline.angle_deg - 8.0).abs() < 0.5,
            "{:?}",
            row.midline
        );
    }

    #[test]
    fn a_legend_bar_and_text_on_ground_without_a_row_report_no_row() {
        use image::{Rgb, RgbImage};
        // Textured ground (no row), a palette legend bar along the right
        // border and a text overlay: the bar's two long straight edges must
        // not make a row.
        let img = RgbImage::from_fn(640, 480, |x, y| {
            if (600..620).contains(&x) {
                let lv = 1.0 - y as f32 / 479.0;
                Rgb(KnownPalette::Ironbow.colour(lv).map(|c| c as u8))
            } else if (20..260).contains(&x) && (440..462).contains(&y) && (x / 5 + y / 3) % 3 == 0
            {
                Rgb([255, 255, 255])
            } else {
                let n = ((x * 7919 + y * 104_729) % 97) as f32 / 97.0;
                let v =
                    0.35 + 0.08 * n + 0.05 * ((x as f32 / 37.0).sin() * (y as f32 / 53.0).cos());
                Rgb(KnownPalette::Ironbow.colour(v).map(|c| c.round() as u8))
            }
        });
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let d = det.detect_image(&DynamicImage::ImageRgb8(img));
        assert!(d.unusable.is_none(), "{:?}", d.unusable);
        assert!(d.target.is_none(), "{:?}", d.target_row());
    }

    #[test]
    fn a_row_two_modules_across_gives_the_whole_row() {
        // A bright row 120 px wide whose two modules across are split by a
        // dark 3 px line along its middle, and whose modules differ in
        // brightness from their neighbours across.
        let (x_mid, width) = (330.0f32, 120.0f32);
        let img = GrayImage::from_fn(640, 480, |x, y| {
            let (xf, yf) = (x as f32 + 0.5, y as f32 + 0.5);
            let d = xf - x_mid;
            let v = if d.abs() > width / 2.0 {
                60.0 + ((x * 13 + y * 7) % 9) as f32
            } else if d.abs() < 1.5 {
                90.0
            } else {
                let module = (yf / 40.0) as u32 * 2 + (d > 0.0) as u32;
                let var = (module.wrapping_mul(2_654_435_761) >> 28) as f32; // 0..15
                if yf.rem_euclid(40.0) < 2.0 {
                    120.0
                } else {
                    185.0 + var
                }
            };
            Luma([v as u8])
        });
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let row = det
            .detect_gray(&img)
            .target_row()
            .copied()
            .expect("the row");
        assert!((row.midline.x_px - x_mid as f64).abs() < 2.0, "{row:?}");
        assert!((row.width_px - width).abs() < 6.0, "{row:?}");
    }

    #[test]
    fn without_a_prior_any_orientation_is_found_and_a_prior_restricts() {
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        // A row across the frame, 75 degrees from image-up.
        let img = band_image(640, 480, 320.0, 75.0, 70.0, true);
        let row = det
            .detect_gray(&img)
            .target_row()
            .copied()
            .expect("any angle");
        assert!(
            (row.midline.angle_deg - 75.0).abs() < 0.5,
            "{:?}",
            row.midline
        );
        det.set_prior(Some(AnglePrior::new(0.0, 30.0).unwrap()))
            .unwrap();
        assert!(det.detect_gray(&img).target.is_none());
        det.set_prior(Some(AnglePrior::new(80.0, 10.0).unwrap()))
            .unwrap();
        assert!(det.detect_gray(&img).target.is_some());
        // Angles wrap: -100 is 80.
        det.set_prior(Some(AnglePrior::new(-100.0, 10.0).unwrap()))
            .unwrap();
        assert!(det.detect_gray(&img).target.is_some());
        let bad = AnglePrior {
            angle_deg: f64::NAN,
            tolerance_deg: 10.0,
        };
        assert!(det.set_prior(Some(bad)).is_err());
        assert!(det.prior().is_none());
        assert!(AnglePrior::new(0.0, 0.0).is_err());
        assert!(AnglePrior::new(0.0, 200.0).is_err());
    }

    #[test]
    fn a_single_edge_is_not_a_row() {
        let img = GrayImage::from_fn(320, 240, |x, _| Luma([if x < 150 { 40 } else { 190 }]));
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        assert!(det.detect_gray(&img).target.is_none());
    }

    #[test]
    fn bad_config_is_refused_with_the_field() {
        let c = DetectorConfig {
            k_low: 1.5,
            ..Default::default()
        };
        assert_eq!(Detector::new(c).unwrap_err().field, "k_low");
        let mut c = DetectorConfig::default();
        c.hough.theta_res_deg = 0.0;
        assert!(Detector::new(c)
            .unwrap_err()
            .to_string()
            .contains("hough.theta_res_deg"));
        let err = toml::from_str::<DetectorConfig>("k_lo = 0.4").unwrap_err();
        assert!(err.to_string().contains("k_lo"));
    }
}
