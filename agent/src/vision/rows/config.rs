//! What the row grouping accepts, refuses and prefers: every threshold and
//! weight of the grouping, read from `[detector.rows]`, with the range each
//! is accepted in.

use super::super::{check, ConfigError};

/// Parameters of the row grouping. Every default was chosen on the rendered
/// test set and the real frames (docs/vision.md, docs/perf.md); grey levels
/// are of the blurred working image, widths and lengths in working pixels
/// unless a field says otherwise.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RowConfig {
    /// Lines within this angle of the dominant orientation are row-edge
    /// candidates, degrees (perspective from 6 degrees of tilt bends
    /// parallel rows by up to ~3 degrees across the frame).
    pub orientation_tol_deg: f32,
    /// The second candidate orientation lies at least this many
    /// `orientation_tol_deg` from the first. Three tolerances keep the
    /// strongest orientation's own spread (a row's edges bent by
    /// perspective) from making the second candidate, while a road or fence
    /// more than 12 degrees off the rows still is one.
    pub second_orientation_min_sep: f32,
    /// The rows are looked for at this many of the strongest orientations
    /// (1 to 3), each this far from the others, and the orientation whose
    /// rows score higher wins: a road's two long edges and a fence can
    /// outvote the rows' edges, but not make rows of their own.
    pub orientations_tried: u8,
    /// Row width bounds, as fractions of the image width (the widest, of
    /// the frame's extent across the rows when that is less: a row lying
    /// across a landscape frame is measured against its height).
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
    /// A band at least this wide, fraction of the image width, whose edges
    /// are not seen together long enough may be seen over the union of
    /// their extents instead: a wide row crossing the frame diagonally
    /// shows one edge at the top and the other at the bottom. Narrower
    /// bands crossing diagonally are short enough for both edges to show
    /// together, so for them the union would only pair unrelated lines.
    pub diagonal_min_width_frac: f32,
    /// ... and that union must be at least this many times the
    /// `min_overlap_frac` length: twice, so that two short lines at
    /// opposite ends of the frame do not make a band.
    pub diagonal_min_seen_factor: f32,
    /// A band whose texture coherence ([`band_coherence`](super::band_coherence))
    /// reaches this shows the module pattern: below it the band is tested
    /// for a row merged with its shadow, a band cut to its coherent part
    /// must reach it, and only at or above it may a side differ from the
    /// row in texture rather than grey level. 0.3 lies between ground (near
    /// 0) and rows of modules (near 1), low enough for a row whose pattern
    /// glare or blur has weakened.
    pub pattern_min_coherence: f32,
    /// A band below `pattern_min_coherence` is a row merged with its shadow
    /// when one of its halves is at least this coherent on its own: the
    /// half that is a row shows the pattern clearly, not marginally.
    pub shadow_cut_min_half_coherence: f32,
    /// A side that differs from the row in texture only (a shadow as dark
    /// as the panels) counts as a grey step of this many levels per unit
    /// of coherence lost across the edge: a full loss is worth a clear
    /// grey step (`full_confidence_contrast`).
    pub texture_step_scale: f32,
    /// A row at the image border shows one side only: that side counts at
    /// this fraction of its step, so a band seen on one side must show a
    /// step a third larger than `min_contrast` (one side is less evidence
    /// than two).
    pub one_side_seen_factor: f32,
    /// The weakest side's grey step at which contrast stops adding to the
    /// confidence, grey levels: a step of 40 levels is an unmistakable
    /// edge, while glare and shadow bring rows down towards `min_contrast`.
    pub full_confidence_contrast: f32,
    /// The confidence grows as the product of the two edges' coverage to
    /// this power: a quarter, because frame lines and glare break row
    /// edges, and a broken edge is still an edge.
    pub edge_coverage_exponent: f32,
    /// The seen length, fraction of the image height, at which length
    /// stops adding to the confidence: a row seen over most of the frame's
    /// height is as sure as one crossing it whole (a row ending in view
    /// is not less of a row).
    pub full_confidence_seen_frac: f32,
    /// The grey difference between the two halves of a band is weighed
    /// against its contrast, but against no less than this many grey
    /// levels: a row of blue panels on soil of its own grey level has next
    /// to no contrast, and would otherwise read as non-uniform.
    pub uniformity_min_contrast: f32,
    /// The confidence falls by this much per unit of that weighed
    /// difference: halves differing by the whole contrast (a row merged
    /// with its shadow, or two rows with the strip between) halve it.
    pub halves_difference_weight: f32,
    /// The texture factor of the confidence is 0 at this coherence ...
    pub texture_zero_coherence: f32,
    /// ... rises linearly to 1 at this one ...
    pub texture_full_coherence: f32,
    /// ... and is never below this: a row whose pattern is lost to glare is
    /// still found on its grey steps, at a fraction of the confidence.
    /// PV rows show their module pattern, ground, roads and the strips
    /// between rows do not (docs/vision.md: measured).
    pub texture_min_factor: f32,
    /// In a natural-colour frame a row's panels are bluer than the ground
    /// beside them (blue-violet cells; grass, soil and gravel are green to
    /// red or grey), which stands in for the module pattern where the
    /// camera does not resolve it (dark module frames, blur, JPEG). The
    /// colour factor is 0 where the band's blue-minus-red exceeds the
    /// ground's on its weaker side by this many levels of
    /// `128 + (B - R) / 2` ...
    pub colour_zero_step: f32,
    /// ... 1 from this many on; the texture factor is the larger of the
    /// two ...
    pub colour_full_step: f32,
    /// ... and a band is weighed on its colour only when it is blue: its
    /// `(B - R) / 2` inside at least this (blue-violet cells 15-50; black
    /// cells 2-7 and asphalt about 1, which the pattern must tell).
    pub colour_min_blueness: f32,
    /// Where neither the pattern nor the colour is seen, a row of modules
    /// is a flat surface and the ground beside it is not: the texture factor
    /// is at least `smooth_max_factor` times the smoothness, which rises
    /// from 0 where the band's band-passed grey level varies
    /// `1 - smooth_zero` times as much as the rougher side's to full at
    /// `1 - smooth_full` times ...
    pub smooth_zero: f32,
    pub smooth_full: f32,
    pub smooth_max_factor: f32,
    /// ... when that side varies by at least this many grey levels (RMS):
    /// next to flat ground a flat band is nothing special.
    pub smooth_min_ground_rms: f32,
    /// A band sure only for its smoothness is a row only beside another
    /// band of its polarity and width (a plant's rows repeat; a road or a
    /// pond does not).
    pub smooth_needs_sibling: bool,
    /// ... of its width within this fraction: looser than
    /// `same_width_tolerance`, since a band without the pattern has its edges
    /// from the grey steps alone, which glare and shadows move by a few
    /// pixels.
    pub smooth_sibling_width_tolerance: f32,
    /// Bands are ranked by confidence times their weakest grey step, the
    /// step capped at this many levels: beyond it a stronger step is glare
    /// or a road's edge, not more of a row.
    pub score_max_contrast: f32,
    /// A detection below this confidence is reported as no row.
    pub min_confidence: f32,
    /// A band whose grey level is within this many levels of the ground's
    /// (blue panels on dark soil) ...
    pub either_polarity_max_contrast: f32,
    /// ... and whose module pattern is at least this coherent may join the
    /// bright rows or the dark ones: its polarity is noise, its texture is
    /// not.
    pub either_polarity_min_coherence: f32,
    /// The frame's rows are its bright bands or its dark ones; the set
    /// whose mean coherence is higher by at least this much wins (PV rows
    /// carry module frames across them, the ground between them does not),
    /// else the set with the higher score.
    pub polarity_coherence_margin: f32,
    /// Rows of one plant are alike: once a row is sure, a band of the same
    /// polarity and width (`same_width_tolerance`) is a row too at this
    /// fraction of `min_confidence`, one whose pattern or contrast suffered
    /// (glare, shadow, a road). The same holds for a row completed from a
    /// lone edge.
    pub weak_confidence_factor: f32,
    /// Two rows are of the same width within this fraction: perspective
    /// changes a row's width by a few per cent across the frame, a strip
    /// between frame lines or a row with its shadow differ by more.
    pub same_width_tolerance: f32,
    /// Bands narrower than this fraction of the most confident row's width
    /// ...
    pub plant_width_min_ratio: f32,
    /// ... or wider than this are dropped: a plant's rows share a width,
    /// and such a band is a strip between frame lines, a row merged with
    /// its shadow or a road. The bounds are a factor of 1.67 either way.
    pub plant_width_max_ratio: f32,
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
    /// ([`band_coherence`](super::band_coherence)): a half next to a strip
    /// of ground or shadow of its own width is not one.
    pub second_half_min_coherence: f32,
    /// The whole row's two halves must be of one grey: their difference at
    /// most this fraction of its contrast. Modules across differ a little;
    /// a half row beside its shadow or a strip of ground differs by about
    /// the whole contrast.
    pub second_half_max_grey_diff: f32,
    /// A long edge left without a partner is given one found as a grey
    /// step a sure row's width away when its coverage is at least this:
    /// a row edge broken by frame lines still covers most of its length,
    /// a chance alignment of texture does not.
    pub lone_edge_min_coverage: f32,
    /// ... when that step is at least this many grey levels: an edge too
    /// weak for the Hough transform, but not ground of the panels' grey
    /// to the level ...
    pub lone_edge_min_step: f32,
    /// ... and when the band so found is at least this coherent: with only
    /// one edge seen, the pattern must be clear (more than
    /// `pattern_min_coherence`).
    pub lone_edge_min_coherence: f32,
    /// The coverage given to an edge found as a grey step rather than by
    /// the Hough transform: half, since its extent is borrowed from the
    /// edge it is paired with and its pixels were never counted.
    pub stepped_edge_coverage: f32,
    /// A band narrower than this is not cut where its pattern stops: the
    /// profiles across it would be too few pixels apart to tell the
    /// pattern's end from the blur.
    pub shadow_cut_min_width_px: f32,
    /// Where the pattern stops is looked for from this fraction of the
    /// band's width from its coherent edge ...
    pub shadow_cut_search_from_frac: f32,
    /// ... to this one (short of the far edge, whose own step would always
    /// end the pattern).
    pub shadow_cut_search_to_frac: f32,
    /// The pattern has stopped where a profile along the band correlates
    /// with the one near the coherent edge below this: the correlation is
    /// near 1 inside a row and near 0 over ground or shadow.
    pub shadow_cut_end_correlation: f32,
    /// The cut is placed on the strongest grey step up to this many pixels
    /// short of where the pattern stopped: the correlation falls only once
    /// the profile is past the blurred panel edge.
    pub shadow_cut_edge_search_px: f32,
    /// ... when that step is at least this many grey levels; a shadow as
    /// dark as the panels may step by little more.
    pub shadow_cut_min_step: f32,
    /// A chosen row is tightened only by a strip of at least this many
    /// pixels (a narrower one is within the edge's own blur) ...
    pub tighten_min_cut_px: f32,
    /// ... at most this fraction of its width (a wider strip is not a thin
    /// shadow, and the band test would have cut it) ...
    pub tighten_max_cut_frac: f32,
    /// ... and when the row that is left loses at most this much coherence:
    /// cutting away a strip without the pattern keeps it, within the noise
    /// of the measure.
    pub tighten_max_coherence_loss: f32,
    /// A chosen row without the module pattern is cut where its roughness
    /// across changes (its shadow on the ground beside it, of the panels'
    /// grey, keeps the ground's texture) when the smooth part varies at
    /// most `1 - smooth_cut_min_smoothness` times as much as the rough one
    /// ...
    pub smooth_cut_min_smoothness: f32,
    /// ... and the rough part is at most this fraction of the band (a
    /// shadow is narrower than the row that casts it at these sun heights).
    pub smooth_cut_max_frac: f32,
}

impl Default for RowConfig {
    fn default() -> Self {
        Self {
            orientation_tol_deg: 4.0,
            second_orientation_min_sep: 3.0,
            orientations_tried: 3,
            min_width_frac: 0.02,
            max_width_frac: 0.7,
            min_width_px: 9.0,
            min_contrast: 8.0,
            min_overlap_frac: 0.3,
            diagonal_min_width_frac: 0.25,
            diagonal_min_seen_factor: 2.0,
            pattern_min_coherence: 0.3,
            shadow_cut_min_half_coherence: 0.5,
            texture_step_scale: 40.0,
            one_side_seen_factor: 0.75,
            full_confidence_contrast: 40.0,
            edge_coverage_exponent: 0.25,
            full_confidence_seen_frac: 0.8,
            uniformity_min_contrast: 15.0,
            halves_difference_weight: 0.5,
            texture_zero_coherence: -0.1,
            texture_full_coherence: 0.4,
            texture_min_factor: 0.15,
            colour_zero_step: 4.0,
            colour_full_step: 20.0,
            colour_min_blueness: 8.0,
            smooth_zero: 0.3,
            smooth_full: 0.7,
            smooth_max_factor: 0.8,
            smooth_min_ground_rms: 1.5,
            smooth_needs_sibling: true,
            smooth_sibling_width_tolerance: 0.25,
            score_max_contrast: 60.0,
            min_confidence: 0.33,
            either_polarity_max_contrast: 20.0,
            either_polarity_min_coherence: 0.5,
            polarity_coherence_margin: 0.15,
            weak_confidence_factor: 0.4,
            same_width_tolerance: 0.12,
            plant_width_min_ratio: 0.6,
            plant_width_max_ratio: 1.67,
            second_half_min_frac: 0.75,
            second_half_max_frac: 1.35,
            second_half_min_coherence: 0.3,
            second_half_max_grey_diff: 0.5,
            lone_edge_min_coverage: 0.4,
            lone_edge_min_step: 2.0,
            lone_edge_min_coherence: 0.4,
            stepped_edge_coverage: 0.5,
            shadow_cut_min_width_px: 12.0,
            shadow_cut_search_from_frac: 0.3,
            shadow_cut_search_to_frac: 0.97,
            shadow_cut_end_correlation: 0.3,
            shadow_cut_edge_search_px: 5.0,
            shadow_cut_min_step: 1.0,
            tighten_min_cut_px: 2.0,
            tighten_max_cut_frac: 0.25,
            tighten_max_coherence_loss: 0.05,
            smooth_cut_min_smoothness: 0.4,
            smooth_cut_max_frac: 0.45,
        }
    }
}

impl RowConfig {
    /// Ratio bounds of two widths that count as the same width.
    pub(super) fn same_width(&self) -> std::ops::RangeInclusive<f32> {
        (1.0 - self.same_width_tolerance)..=(1.0 + self.same_width_tolerance)
    }

    /// The range each field is accepted in; the error names the field as
    /// it is written under `[detector]`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let within = |field, value: f32, lo: f32, hi: f32, what| {
            check(field, (lo..=hi).contains(&value), what, value)
        };
        let grey = |field, value: f32| within(field, value, 0.0, 255.0, "in [0, 255]");
        let coherence = |field, value: f32| within(field, value, -1.0, 1.0, "in [-1, 1]");
        let fraction = |field, value: f32| within(field, value, 0.0, 1.0, "in [0, 1]");
        let px = |field, value: f32| within(field, value, 0.0, 1000.0, "in [0, 1000]");
        let r = self;
        within(
            "rows.orientation_tol_deg",
            r.orientation_tol_deg,
            0.1,
            45.0,
            "in [0.1, 45]",
        )?;
        within(
            "rows.second_orientation_min_sep",
            r.second_orientation_min_sep,
            1.0,
            20.0,
            "in [1, 20]",
        )?;
        check(
            "rows.orientations_tried",
            (1..=3).contains(&r.orientations_tried),
            "in [1, 3]",
            r.orientations_tried as f32,
        )?;
        check(
            "rows.min_width_frac",
            r.min_width_frac >= 0.0 && r.min_width_frac < r.max_width_frac,
            "at least 0 and below rows.max_width_frac",
            r.min_width_frac,
        )?;
        check(
            "rows.max_width_frac",
            r.max_width_frac <= 1.0,
            "at most 1",
            r.max_width_frac,
        )?;
        px("rows.min_width_px", r.min_width_px)?;
        grey("rows.min_contrast", r.min_contrast)?;
        fraction("rows.min_overlap_frac", r.min_overlap_frac)?;
        fraction("rows.diagonal_min_width_frac", r.diagonal_min_width_frac)?;
        within(
            "rows.diagonal_min_seen_factor",
            r.diagonal_min_seen_factor,
            1.0,
            5.0,
            "in [1, 5]",
        )?;
        coherence("rows.pattern_min_coherence", r.pattern_min_coherence)?;
        coherence(
            "rows.shadow_cut_min_half_coherence",
            r.shadow_cut_min_half_coherence,
        )?;
        grey("rows.texture_step_scale", r.texture_step_scale)?;
        fraction("rows.one_side_seen_factor", r.one_side_seen_factor)?;
        check(
            "rows.full_confidence_contrast",
            r.full_confidence_contrast > 0.0 && r.full_confidence_contrast <= 255.0,
            "in (0, 255]",
            r.full_confidence_contrast,
        )?;
        within(
            "rows.edge_coverage_exponent",
            r.edge_coverage_exponent,
            0.0,
            4.0,
            "in [0, 4]",
        )?;
        check(
            "rows.full_confidence_seen_frac",
            r.full_confidence_seen_frac > 0.0 && r.full_confidence_seen_frac <= 2.0,
            "in (0, 2]",
            r.full_confidence_seen_frac,
        )?;
        check(
            "rows.uniformity_min_contrast",
            r.uniformity_min_contrast > 0.0 && r.uniformity_min_contrast <= 255.0,
            "in (0, 255]",
            r.uniformity_min_contrast,
        )?;
        within(
            "rows.halves_difference_weight",
            r.halves_difference_weight,
            0.0,
            10.0,
            "in [0, 10]",
        )?;
        check(
            "rows.texture_zero_coherence",
            r.texture_zero_coherence >= -1.0 && r.texture_zero_coherence < r.texture_full_coherence,
            "at least -1 and below rows.texture_full_coherence",
            r.texture_zero_coherence,
        )?;
        check(
            "rows.texture_full_coherence",
            r.texture_full_coherence <= 1.0,
            "at most 1",
            r.texture_full_coherence,
        )?;
        check(
            "rows.colour_zero_step",
            r.colour_zero_step.is_finite() && r.colour_zero_step >= 0.0,
            "a number of at least 0",
            r.colour_zero_step,
        )?;
        check(
            "rows.colour_full_step",
            r.colour_full_step.is_finite()
                && r.colour_full_step > r.colour_zero_step
                && r.colour_full_step <= 128.0,
            "above rows.colour_zero_step and at most 128",
            r.colour_full_step,
        )?;
        check(
            "rows.colour_min_blueness",
            (0.0..=127.0).contains(&r.colour_min_blueness),
            "in [0, 127]",
            r.colour_min_blueness,
        )?;
        fraction("rows.texture_min_factor", r.texture_min_factor)?;
        check(
            "rows.smooth_zero",
            (-1.0..1.0).contains(&r.smooth_zero) && r.smooth_zero < r.smooth_full,
            "in [-1, 1) and below rows.smooth_full",
            r.smooth_zero,
        )?;
        check(
            "rows.smooth_full",
            r.smooth_full <= 1.0,
            "at most 1",
            r.smooth_full,
        )?;
        fraction("rows.smooth_max_factor", r.smooth_max_factor)?;
        grey("rows.smooth_min_ground_rms", r.smooth_min_ground_rms)?;
        within(
            "rows.smooth_sibling_width_tolerance",
            r.smooth_sibling_width_tolerance,
            0.0,
            0.9,
            "in [0, 0.9]",
        )?;
        check(
            "rows.score_max_contrast",
            r.score_max_contrast > 0.0 && r.score_max_contrast <= 255.0,
            "in (0, 255]",
            r.score_max_contrast,
        )?;
        fraction("rows.min_confidence", r.min_confidence)?;
        grey(
            "rows.either_polarity_max_contrast",
            r.either_polarity_max_contrast,
        )?;
        coherence(
            "rows.either_polarity_min_coherence",
            r.either_polarity_min_coherence,
        )?;
        within(
            "rows.polarity_coherence_margin",
            r.polarity_coherence_margin,
            0.0,
            2.0,
            "in [0, 2]",
        )?;
        fraction("rows.weak_confidence_factor", r.weak_confidence_factor)?;
        within(
            "rows.same_width_tolerance",
            r.same_width_tolerance,
            0.0,
            0.9,
            "in [0, 0.9]",
        )?;
        check(
            "rows.plant_width_min_ratio",
            r.plant_width_min_ratio > 0.0 && r.plant_width_min_ratio <= 1.0,
            "in (0, 1]",
            r.plant_width_min_ratio,
        )?;
        within(
            "rows.plant_width_max_ratio",
            r.plant_width_max_ratio,
            1.0,
            10.0,
            "in [1, 10]",
        )?;
        check(
            "rows.second_half_min_frac",
            r.second_half_min_frac > 0.0 && r.second_half_min_frac < r.second_half_max_frac,
            "above 0 and below rows.second_half_max_frac",
            r.second_half_min_frac,
        )?;
        check(
            "rows.second_half_max_frac",
            r.second_half_max_frac <= 3.0,
            "at most 3",
            r.second_half_max_frac,
        )?;
        coherence(
            "rows.second_half_min_coherence",
            r.second_half_min_coherence,
        )?;
        within(
            "rows.second_half_max_grey_diff",
            r.second_half_max_grey_diff,
            0.0,
            2.0,
            "in [0, 2]",
        )?;
        fraction("rows.lone_edge_min_coverage", r.lone_edge_min_coverage)?;
        grey("rows.lone_edge_min_step", r.lone_edge_min_step)?;
        coherence("rows.lone_edge_min_coherence", r.lone_edge_min_coherence)?;
        fraction("rows.stepped_edge_coverage", r.stepped_edge_coverage)?;
        px("rows.shadow_cut_min_width_px", r.shadow_cut_min_width_px)?;
        check(
            "rows.shadow_cut_search_from_frac",
            r.shadow_cut_search_from_frac > 0.0
                && r.shadow_cut_search_from_frac < r.shadow_cut_search_to_frac,
            "above 0 and below rows.shadow_cut_search_to_frac",
            r.shadow_cut_search_from_frac,
        )?;
        check(
            "rows.shadow_cut_search_to_frac",
            r.shadow_cut_search_to_frac <= 1.0,
            "at most 1",
            r.shadow_cut_search_to_frac,
        )?;
        coherence(
            "rows.shadow_cut_end_correlation",
            r.shadow_cut_end_correlation,
        )?;
        within(
            "rows.shadow_cut_edge_search_px",
            r.shadow_cut_edge_search_px,
            0.0,
            60.0,
            "in [0, 60]",
        )?;
        grey("rows.shadow_cut_min_step", r.shadow_cut_min_step)?;
        px("rows.tighten_min_cut_px", r.tighten_min_cut_px)?;
        check(
            "rows.tighten_max_cut_frac",
            r.tighten_max_cut_frac >= 0.0 && r.tighten_max_cut_frac < 1.0,
            "in [0, 1)",
            r.tighten_max_cut_frac,
        )?;
        within(
            "rows.tighten_max_coherence_loss",
            r.tighten_max_coherence_loss,
            0.0,
            2.0,
            "in [0, 2]",
        )?;
        fraction(
            "rows.smooth_cut_min_smoothness",
            r.smooth_cut_min_smoothness,
        )?;
        check(
            "rows.smooth_cut_max_frac",
            r.smooth_cut_max_frac >= 0.0 && r.smooth_cut_max_frac < 1.0,
            "in [0, 1)",
            r.smooth_cut_max_frac,
        )?;
        Ok(())
    }
}
