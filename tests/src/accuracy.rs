//! Scoring the row detector on the rendered, labelled test set.
//!
//! A detection is *correct* when its target row's mid-line is within 2
//! degrees and 3% of the image width (at the middle row) of the truth's
//! target row; where the truth marks the frame ambiguous (two rows equally
//! near the centre), either of the two nearest rows counts. A *false
//! detection* is a row reported on a frame with no row in view. Errors are
//! reported over the correct detections; the x error is also scaled to a
//! 640 px wide frame so that resolutions compare.

use anyhow::Context;
use rowpilot_agent::guidance::{camera_to_level, Attitude};
use rowpilot_agent::vision::{Detector, DetectorConfig, LevelView};
use rowpilot_core::midline::normalise_angle_deg;
use rowpilot_core::CameraModel;
use rowpilot_sim::testset::{self, FrameTruth};
use serde::Serialize;
use std::time::Instant;

/// Angle and position tolerances of a correct detection.
pub const ANGLE_TOL_DEG: f64 = 2.0;
pub const X_TOL_FRAC: f64 = 0.03;

#[derive(Debug, Clone, Serialize)]
pub struct SampleResult {
    pub index: u64,
    pub modality: String,
    pub width: u32,
    pub height: u32,
    pub has_row: bool,
    pub found: bool,
    pub correct: bool,
    /// Errors of the reported row against the nearest acceptable truth
    /// (also for wrong detections; the summary uses the correct ones).
    pub angle_err_deg: Option<f64>,
    pub x_err_px: Option<f64>,
    /// x error scaled to a 640 px wide image.
    pub x_err_640: Option<f64>,
    pub ms: f64,
    /// What was reported and the truth it was compared with, for failure
    /// analysis: reported (x, angle, width), the truth target's, and the
    /// distance in x to the nearest truth row of any kind.
    pub reported: Option<(f64, f64, f64)>,
    pub truth: Option<(f64, f64, f64)>,
    pub nearest_any_row_dx: Option<f64>,
    /// Whether some row the detector reported (not only its target) is the
    /// truth's target: tells a wrong choice from a row not seen.
    pub target_among_rows: bool,
    /// The best band the detector weighed that matches the truth's target,
    /// accepted or not: (confidence, coherence, contrast, width in frame
    /// pixels); `None` when no band matched (the edges were not found).
    pub target_candidate: Option<(f32, f32, f32, f32)>,
    /// Whether straight edges were found where the truth target's two edges
    /// are (within 3% of the width and 3 degrees): tells a band never formed
    /// because an edge was missing from one rejected later.
    pub target_edges_found: (bool, bool),
    /// The reported row's confidence and texture coherence.
    pub confidence: Option<f32>,
    pub coherence: Option<f32>,
    /// The scene's categories ([`categories`]), for the per-category table.
    pub categories: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub samples: usize,
    pub with_row: usize,
    pub without_row: usize,
    pub correct_rate: f64,
    pub false_rate: f64,
    pub missed: usize,
    pub wrong: usize,
    pub false_detections: usize,
    pub angle_err_p50_deg: f64,
    pub angle_err_p95_deg: f64,
    pub x_err_p50_640: f64,
    pub x_err_p95_640: f64,
    /// x error p95 on the 640 px wide frames only, pixels.
    pub x_err_p95_px_at_640: f64,
    pub ms_median: f64,
}

/// Compare one detection with its truth.
pub fn score(truth: &FrameTruth, found: Option<(f64, f64)>) -> (bool, Option<f64>, Option<f64>) {
    let Some(t) = truth.target else {
        return (false, None, None);
    };
    let Some((x, a)) = found else {
        return (false, None, None);
    };
    let mut candidates = vec![t];
    if truth.ambiguous {
        // The second-nearest eligible row is as good an answer.
        let h = truth.height as f64;
        let second = truth
            .rows
            .iter()
            .enumerate()
            .filter(|(i, r)| *i != t && r.visible_len_px >= 0.4 * h)
            .min_by(|a, b| a.1.centre_distance_px.total_cmp(&b.1.centre_distance_px))
            .map(|(i, _)| i);
        candidates.extend(second);
    }
    let best = candidates
        .iter()
        .map(|&i| {
            let m = &truth.rows[i].midline;
            (
                normalise_angle_deg(a - m.angle_deg).abs(),
                (x - m.x_px).abs(),
            )
        })
        .min_by(|p, q| {
            (p.1 / truth.width as f64 + p.0 / 90.0)
                .total_cmp(&(q.1 / truth.width as f64 + q.0 / 90.0))
        })
        .unwrap();
    let correct = best.0 <= ANGLE_TOL_DEG && best.1 <= X_TOL_FRAC * truth.width as f64;
    (correct, Some(best.0), Some(best.1))
}

/// What a scene shows, for slicing the results: modality, size, row
/// polarity, distractors, and the target row's situation (its end in view,
/// cut by the border, narrow or wide, two modules across with a middle
/// line, white module frames). `scene` adds what only the drawn scene
/// knows (module layout, frame colour); a set read from disk lacks it.
pub fn categories(truth: &FrameTruth, scene: Option<&testset::Scene>) -> Vec<String> {
    let m = &truth.meta;
    let mut c = vec![
        "all".to_string(),
        format!("modality {}", m.modality),
        format!("size {}x{}", truth.width, truth.height),
        format!("polarity {}", m.polarity),
    ];
    c.extend(m.distractors.iter().map(|d| format!("distractor {d}")));
    if m.distractors.is_empty() {
        c.push("distractor none".into());
    }
    let w = truth.width as f64;
    if let Some(t) = truth.target.map(|t| &truth.rows[t]) {
        if m.row_end_in_view {
            c.push("row end in view".into());
        }
        let w640 = t.width_px * 640.0 / w;
        c.push(
            if w640 < 60.0 {
                "row width < 60 px at 640"
            } else if w640 <= 150.0 {
                "row width 60-150 px at 640"
            } else {
                "row width > 150 px at 640"
            }
            .into(),
        );
        // Some row (target or not) whose edge lies outside the frame at the
        // middle row.
        let cut = truth.rows.iter().any(|r| {
            let half = r.width_px / 2.0 / r.midline.angle_deg.to_radians().cos().abs().max(0.2);
            r.midline.x_px - half < 0.0 || r.midline.x_px + half > w
        });
        if cut {
            c.push("a row cut by the border".into());
        }
        if truth.rows.len() >= 2 {
            c.push("2+ rows in view".into());
        }
    }
    if let Some(s) = scene {
        let p = &s.world.look.panels;
        let across = (m.row_width_m / p.module_across_m).round().max(1.0);
        if truth.target.is_some() {
            c.push(if across >= 2.0 {
                "two+ modules across (middle line)".into()
            } else {
                "one module across".to_string()
            });
        }
        let luma = 0.299 * p.frame_rgb[0] + 0.587 * p.frame_rgb[1] + 0.114 * p.frame_rgb[2];
        if m.modality == "rgb" {
            c.push(if luma > 100.0 {
                "rgb white frames".into()
            } else {
                "rgb dark frames".to_string()
            });
        }
        if m.sun_elevation_deg < 40.0 {
            c.push("low sun (long shadows)".into());
        }
    }
    c
}

/// Whether the detector is told each frame's tilt, as the agent tells it
/// the attitude at the exposure in flight (`Detector::set_level_view`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tilt {
    /// Each frame is taken as level, as `rowpilot-agent detect` takes files.
    Untold,
    /// The rendered frame's roll and pitch, from its truth.
    Told,
}

/// Render samples `0..count` of set `seed` and run the detector on each.
pub fn evaluate(seed: u64, count: u64, cfg: DetectorConfig) -> (Vec<SampleResult>, Summary) {
    evaluate_with(seed, count, cfg, Tilt::Untold)
}

/// [`evaluate`], the detector told the frames' tilt or not.
pub fn evaluate_with(
    seed: u64,
    count: u64,
    cfg: DetectorConfig,
    tilt: Tilt,
) -> (Vec<SampleResult>, Summary) {
    let (mut results, summary) =
        evaluate_samples((0..count).map(|i| testset::sample(seed, i)), cfg, tilt);
    for r in &mut results {
        let sc = testset::scene(seed, r.index);
        r.categories = categories(&sc.truth, Some(&sc));
    }
    (results, summary)
}

/// One line of the per-category table.
#[derive(Debug, Clone, Serialize)]
pub struct CategoryLine {
    pub category: String,
    pub with_row: usize,
    pub correct: usize,
    pub wrong: usize,
    pub missed: usize,
    pub without_row: usize,
    pub false_detections: usize,
}

/// Results counted per category, in a stable order (by name).
pub fn by_category(results: &[SampleResult]) -> Vec<CategoryLine> {
    let mut map: std::collections::BTreeMap<&str, CategoryLine> = Default::default();
    for r in results {
        for c in &r.categories {
            let e = map.entry(c.as_str()).or_insert_with(|| CategoryLine {
                category: c.clone(),
                with_row: 0,
                correct: 0,
                wrong: 0,
                missed: 0,
                without_row: 0,
                false_detections: 0,
            });
            if r.has_row {
                e.with_row += 1;
                if r.correct {
                    e.correct += 1;
                } else if r.found {
                    e.wrong += 1;
                } else {
                    e.missed += 1;
                }
            } else {
                e.without_row += 1;
                e.false_detections += r.found as usize;
            }
        }
    }
    map.into_values().collect()
}

/// Run the detector on a set written by `rowpilot-sim render-set` (the
/// files as a user would have them, JPEG artefacts included).
pub fn evaluate_dir(
    dir: &std::path::Path,
    cfg: DetectorConfig,
    tilt: Tilt,
) -> anyhow::Result<(Vec<SampleResult>, Summary)> {
    let text = std::fs::read_to_string(dir.join("truth.json"))?;
    let entries: Vec<testset::Entry> = serde_json::from_str(&text)?;
    let mut samples = Vec::with_capacity(entries.len());
    for e in entries {
        let image = rowpilot_agent::vision::load::load_image(&dir.join(&e.file))?;
        samples.push(testset::Sample {
            image,
            truth: e.truth,
        });
    }
    let cats: Vec<_> = samples.iter().map(|s| categories(&s.truth, None)).collect();
    let (mut results, summary) = evaluate_samples(samples.into_iter(), cfg, tilt);
    for (r, c) in results.iter_mut().zip(cats) {
        r.categories = c;
    }
    Ok((results, summary))
}

/// The level view of a rendered frame, from the roll, pitch and field of
/// view its truth records (`None` for a field of view no camera has).
fn level_view(t: &FrameTruth) -> Option<LevelView> {
    let camera = CameraModel::from_hfov(t.width, t.height, t.meta.hfov_deg).ok()?;
    let attitude = Attitude {
        roll_rad: t.meta.roll_deg.to_radians(),
        pitch_rad: t.meta.pitch_deg.to_radians(),
        yaw_rad: 0.0,
    };
    Some(LevelView {
        camera,
        cam_to_level: camera_to_level(&attitude, false),
    })
}

fn evaluate_samples(
    samples: impl Iterator<Item = testset::Sample>,
    cfg: DetectorConfig,
    tilt: Tilt,
) -> (Vec<SampleResult>, Summary) {
    let mut det = Detector::new(cfg).expect("valid detector config");
    let mut out = Vec::new();
    for s in samples {
        let index = s.truth.index;
        det.set_level_view(match tilt {
            Tilt::Untold => None,
            Tilt::Told => level_view(&s.truth),
        });
        let t0 = Instant::now();
        det.detect_image(&s.image);
        let d = det.last();
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let found = d
            .target_row()
            .map(|r| (r.midline.x_px, r.midline.angle_deg));
        let reported = d
            .target_row()
            .map(|r| (r.midline.x_px, r.midline.angle_deg, r.width_px as f64));
        let truth = s.truth.target.map(|t| {
            let r = &s.truth.rows[t];
            (r.midline.x_px, r.midline.angle_deg, r.width_px)
        });
        let nearest_any_row_dx = reported.and_then(|(x, _, _)| {
            s.truth
                .rows
                .iter()
                .map(|r| (r.midline.x_px - x).abs())
                .min_by(f64::total_cmp)
        });
        let (correct, angle_err, x_err) = score(&s.truth, found);
        out.push(SampleResult {
            index,
            modality: s.truth.meta.modality.clone(),
            width: s.truth.width,
            height: s.truth.height,
            has_row: s.truth.target.is_some(),
            found: found.is_some(),
            correct,
            angle_err_deg: angle_err,
            x_err_px: x_err,
            x_err_640: x_err.map(|e| e * 640.0 / s.truth.width as f64),
            ms,
            reported,
            truth,
            nearest_any_row_dx,
            target_among_rows: d
                .rows
                .iter()
                .any(|r| score(&s.truth, Some((r.midline.x_px, r.midline.angle_deg))).0),
            target_candidate: {
                let f = d.scale as f64;
                det.candidates()
                    .filter(|r| {
                        let x = r.midline.x_px * f;
                        score(&s.truth, Some((x, r.midline.angle_deg))).0
                    })
                    .map(|r| (r.confidence, r.coherence, r.contrast, r.width_px * f as f32))
                    .max_by(|a, b| a.0.total_cmp(&b.0))
            },
            target_edges_found: s.truth.target.map_or((false, false), |t| {
                let r = &s.truth.rows[t];
                let f = d.scale as f64;
                let half = r.width_px / 2.0 / r.midline.angle_deg.to_radians().cos();
                let near = |x_edge: f64| {
                    d.lines.iter().any(|l| {
                        let wk = (s.truth.width as f64 / f) as u32;
                        let hk = (s.truth.height as f64 / f) as u32;
                        l.midline(wk, hk).is_some_and(|m| {
                            (m.x_px * f - x_edge).abs() < 0.03 * s.truth.width as f64
                                && normalise_angle_deg(m.angle_deg - r.midline.angle_deg).abs()
                                    < 3.0
                        })
                    })
                };
                (near(r.midline.x_px - half), near(r.midline.x_px + half))
            }),
            confidence: d.target_row().map(|r| r.confidence),
            coherence: d.target_row().map(|r| r.coherence),
            categories: Vec::new(),
        });
    }
    let summary = summarise(&out);
    (out, summary)
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let k = ((v.len() - 1) as f64 * p).round() as usize;
    v[k]
}

pub fn summarise(r: &[SampleResult]) -> Summary {
    let pos: Vec<_> = r.iter().filter(|s| s.has_row).collect();
    let neg: Vec<_> = r.iter().filter(|s| !s.has_row).collect();
    let correct = pos.iter().filter(|s| s.correct).count();
    let missed = pos.iter().filter(|s| !s.found).count();
    let false_det = neg.iter().filter(|s| s.found).count();
    let ok: Vec<_> = pos.iter().filter(|s| s.correct).collect();
    let angles: Vec<f64> = ok.iter().filter_map(|s| s.angle_err_deg).collect();
    let x640: Vec<f64> = ok.iter().filter_map(|s| s.x_err_640).collect();
    let x_at_640: Vec<f64> = ok
        .iter()
        .filter(|s| s.width == 640)
        .filter_map(|s| s.x_err_px)
        .collect();
    Summary {
        samples: r.len(),
        with_row: pos.len(),
        without_row: neg.len(),
        correct_rate: correct as f64 / pos.len().max(1) as f64,
        false_rate: false_det as f64 / neg.len().max(1) as f64,
        missed,
        wrong: pos.len() - correct - missed,
        false_detections: false_det,
        angle_err_p50_deg: percentile(angles.clone(), 0.5),
        angle_err_p95_deg: percentile(angles, 0.95),
        x_err_p50_640: percentile(x640.clone(), 0.5),
        x_err_p95_640: percentile(x640, 0.95),
        x_err_p95_px_at_640: percentile(x_at_640, 0.95),
        ms_median: percentile(r.iter().map(|s| s.ms).collect(), 0.5),
    }
}

/// Tolerances on labelled real frames: the angle as on the rendered set,
/// the mid-line x within 5 % of the width (the labels themselves are good
/// to about 4 px).
pub const REAL_X_TOL_FRAC: f64 = 0.05;

/// One frame's label in a labelled directory's `labels.json` (a map from
/// file name to this): the row nearest the image centre.
#[derive(Debug, Clone, serde::Deserialize)]
pub struct RowLabel {
    pub angle_deg: f64,
    pub x_px: f64,
    #[serde(default)]
    pub width_px: Option<f64>,
    /// The centre lies midway between two rows: the other is `alt_x_px`.
    #[serde(default)]
    pub nearest_ambiguous: bool,
    #[serde(default)]
    pub alt_x_px: Option<f64>,
}

/// How a labelled thermal frame is shown to the detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recolour {
    /// As stored.
    AsIs,
    /// Its ironbow colours mapped back to levels and painted again through
    /// the renderer's palette: the same scene as another camera setting
    /// would have saved it.
    Palette(rowpilot_sim::camera::Palette),
}

#[derive(Debug, Clone, Serialize)]
pub struct LabelledResult {
    pub file: String,
    pub found: bool,
    pub correct: bool,
    /// Reported (x, angle, width) of the target row.
    pub reported: Option<(f64, f64, f64)>,
    /// Label (x, angle).
    pub label: (f64, f64),
    pub angle_err_deg: Option<f64>,
    pub x_err_px: Option<f64>,
    /// Whether some reported row (not only the target) matches the label.
    pub label_among_rows: bool,
    pub grey: rowpilot_agent::vision::GreyMethod,
    pub ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LabelledSummary {
    pub frames: usize,
    pub correct: usize,
    pub found: usize,
    pub correct_rate: f64,
    pub angle_err_p95_deg: f64,
    pub x_err_p95_px: f64,
}

/// Whether (x, angle) matches a label, and the errors against the nearer of
/// its acceptable rows.
pub fn score_label(l: &RowLabel, width: u32, x: f64, a: f64) -> (bool, f64, f64) {
    let da = normalise_angle_deg(a - l.angle_deg).abs();
    let mut dx = (x - l.x_px).abs();
    if l.nearest_ambiguous {
        if let Some(alt) = l.alt_x_px {
            dx = dx.min((x - alt).abs());
        }
    }
    let ok = da <= ANGLE_TOL_DEG && dx <= REAL_X_TOL_FRAC * width as f64;
    (ok, da, dx)
}

/// Paint a pseudo-colour frame's levels (on the palette its colours lie on)
/// through `p`.
pub fn recolour(
    img: &image::DynamicImage,
    p: rowpilot_sim::camera::Palette,
) -> anyhow::Result<image::DynamicImage> {
    use rowpilot_agent::vision::ToGrey;
    let rgb = img.to_rgb8();
    let mut level = vec![0u8; (rgb.width() * rgb.height()) as usize];
    let mut tg = ToGrey::new();
    let from = tg
        .palette_of(rgb.as_raw(), 3)
        .context("the frame's colours lie on no known palette")?;
    tg.invert_palette(from, rgb.as_raw(), 3, &mut level);
    let out = image::RgbImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let v = level[(y * rgb.width() + x) as usize] as f32 / 255.0;
        image::Rgb(p.colour(v).map(|c| c.round().clamp(0.0, 255.0) as u8))
    });
    Ok(image::DynamicImage::ImageRgb8(out))
}

/// Run the detector on every labelled frame of `dir`, in file-name order.
pub fn evaluate_labelled(
    labels: &std::path::Path,
    dir: &std::path::Path,
    cfg: DetectorConfig,
    how: Recolour,
) -> anyhow::Result<(Vec<LabelledResult>, LabelledSummary)> {
    let text =
        std::fs::read_to_string(labels).with_context(|| format!("reading {}", labels.display()))?;
    let map: std::collections::BTreeMap<String, RowLabel> =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", labels.display()))?;
    anyhow::ensure!(!map.is_empty(), "{}: no labels", labels.display());
    let mut det = Detector::new(cfg).expect("valid detector config");
    let mut out = Vec::with_capacity(map.len());
    for (file, l) in &map {
        let image = rowpilot_agent::vision::load::load_image(&dir.join(file))?;
        let image = match how {
            Recolour::AsIs => image,
            Recolour::Palette(p) => recolour(&image, p).with_context(|| file.clone())?,
        };
        let t0 = Instant::now();
        let d = det.detect_image(&image);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let reported = d
            .target_row()
            .map(|r| (r.midline.x_px, r.midline.angle_deg, r.width_px as f64));
        let s = reported.map(|(x, a, _)| score_label(l, d.width, x, a));
        out.push(LabelledResult {
            file: file.clone(),
            found: reported.is_some(),
            correct: s.is_some_and(|s| s.0),
            reported,
            label: (l.x_px, l.angle_deg),
            angle_err_deg: s.map(|s| s.1),
            x_err_px: s.map(|s| s.2),
            label_among_rows: d
                .rows
                .iter()
                .any(|r| score_label(l, d.width, r.midline.x_px, r.midline.angle_deg).0),
            grey: d.grey,
            ms,
        });
    }
    let ok: Vec<_> = out.iter().filter(|r| r.correct).collect();
    let summary = LabelledSummary {
        frames: out.len(),
        correct: ok.len(),
        found: out.iter().filter(|r| r.found).count(),
        correct_rate: ok.len() as f64 / out.len() as f64,
        angle_err_p95_deg: percentile(ok.iter().filter_map(|r| r.angle_err_deg).collect(), 0.95),
        x_err_p95_px: percentile(ok.iter().filter_map(|r| r.x_err_px).collect(), 0.95),
    };
    Ok((out, summary))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rendered_frames_tilt_becomes_its_level_view_and_an_absurd_camera_none() {
        let mut t = testset::scene(2026, 0).truth;
        t.meta.roll_deg = 8.0;
        t.meta.pitch_deg = -3.0;
        let v = level_view(&t).expect("a level view");
        assert_eq!((v.camera.width, v.camera.height), (t.width, t.height));
        // Turning the camera back to level is a rotation by the tilt.
        let angle = ((v.cam_to_level.trace() - 1.0) / 2.0).acos().to_degrees();
        assert!((angle - 8.0f64.hypot(3.0)).abs() < 0.1, "{angle}");
        for hfov in [0.0, 180.0, f64::NAN] {
            t.meta.hfov_deg = hfov;
            assert!(level_view(&t).is_none(), "hfov {hfov}");
        }
    }
}
