//! The row-following loop's tuning: [`GuidanceConfig`], its law, its
//! defaults, how it reads from and writes to the `[guidance]` table of a
//! configuration file (every field flat, the PI's included), and its
//! validation, which names the field at fault.

use serde::{Deserialize, Serialize};

use super::compensator::PiConfig;
use super::drift::DriftConfig;
use super::GuidanceError;

/// Tuning of the row-following loop. In a configuration file every field,
/// the PI's included, sits flat in the `[guidance]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "GuidanceToml", into = "GuidanceToml")]
pub struct GuidanceConfig {
    /// How the correction follows the offset seen.
    pub law: Law,
    /// The PI's gains ([`Law::Pi`]) and the correction's limits (both laws).
    pub pi: PiConfig,
    /// The drift model of the Kalman filter ([`Law::Kalman`]).
    pub drift: DriftConfig,
    /// Carrot distance = speed * lookahead_s (at least 1 m), seconds.
    pub lookahead_s: f64,
    /// No accepted sighting for this long (message time) => line lost, s.
    pub line_lost_s: f64,
    /// Detections below this confidence are ignored (0..1).
    pub min_confidence: f64,
    /// Align the yaw set-point with the observed row direction (filtered).
    pub heading_from_vision: bool,
    /// Bandwidth of the first-order filter on the observed direction, 1/s.
    pub heading_gain: f64,
    /// A sighting whose direction differs from the map row's by more than
    /// this is rejected as a wrong row, degrees.
    pub max_heading_offset_deg: f64,
    /// A sighting whose cross-track jumps more than this from the filtered
    /// one is rejected (a neighbouring row), metres.
    pub max_sighting_jump_m: f64,
    /// The vehicle waits at the row's entry until it is this near the
    /// corrected line (the row acquired and the correction no longer rate
    /// limited), so that the first panels are imaged on the line and not
    /// while the loop still removes the map's error, metres.
    pub entry_settle_m: f64,
    /// Longest wait at the entry for [`Self::entry_settle_m`]; the row is
    /// then flown on the correction in force. 0 flies through the entry
    /// without waiting, seconds.
    pub entry_hold_s: f64,
    /// While no row is in view at the entry, the vehicle first searches
    /// this far either side of the line, then forward along it: for a map
    /// off across the row by more than half the camera's footprint. 0 (the
    /// default): the search goes along only, metres (docs/guidance.md says
    /// what each measured).
    pub entry_search_across_m: f64,
}

/// How the lateral correction follows the row's offset seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    /// The offset estimated by a Kalman filter on the GNSS drift and
    /// predicted to the set-point's time (docs/guidance.md, "Rejecting GNSS
    /// drift").
    #[default]
    Kalman,
    /// The offset followed by a PI: a first-order lag of `(1 + kp) / ki`.
    Pi,
}

impl Default for GuidanceConfig {
    fn default() -> Self {
        Self {
            law: Law::default(),
            pi: PiConfig::default(),
            drift: DriftConfig::default(),
            lookahead_s: 1.0,
            line_lost_s: 1.0,
            min_confidence: 0.4,
            heading_from_vision: true,
            heading_gain: 0.5,
            max_heading_offset_deg: 10.0,
            max_sighting_jump_m: 2.5,
            entry_settle_m: 0.3,
            entry_hold_s: 8.0,
            entry_search_across_m: 0.0,
        }
    }
}

/// The flat file form of [`GuidanceConfig`] (serde's `flatten` cannot be
/// combined with `deny_unknown_fields`, so the flattening is done by hand).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct GuidanceToml {
    law: Law,
    drift_sigma_m: f64,
    drift_tau_s: f64,
    estimate_lag_s: f64,
    offset_walk_m2_s: f64,
    sighting_sigma_m: f64,
    kp: f64,
    ki: f64,
    kaw: f64,
    max_correction_m: f64,
    max_rate_m_s: f64,
    lookahead_s: f64,
    line_lost_s: f64,
    min_confidence: f64,
    heading_from_vision: bool,
    heading_gain: f64,
    max_heading_offset_deg: f64,
    max_sighting_jump_m: f64,
    entry_settle_m: f64,
    entry_hold_s: f64,
    entry_search_across_m: f64,
}

impl Default for GuidanceToml {
    fn default() -> Self {
        GuidanceConfig::default().into()
    }
}

impl From<GuidanceToml> for GuidanceConfig {
    fn from(t: GuidanceToml) -> Self {
        Self {
            law: t.law,
            drift: DriftConfig {
                drift_sigma_m: t.drift_sigma_m,
                drift_tau_s: t.drift_tau_s,
                estimate_lag_s: t.estimate_lag_s,
                offset_walk_m2_s: t.offset_walk_m2_s,
                sighting_sigma_m: t.sighting_sigma_m,
            },
            pi: PiConfig {
                kp: t.kp,
                ki: t.ki,
                kaw: t.kaw,
                max_correction_m: t.max_correction_m,
                max_rate_m_s: t.max_rate_m_s,
            },
            lookahead_s: t.lookahead_s,
            line_lost_s: t.line_lost_s,
            min_confidence: t.min_confidence,
            heading_from_vision: t.heading_from_vision,
            heading_gain: t.heading_gain,
            max_heading_offset_deg: t.max_heading_offset_deg,
            max_sighting_jump_m: t.max_sighting_jump_m,
            entry_settle_m: t.entry_settle_m,
            entry_hold_s: t.entry_hold_s,
            entry_search_across_m: t.entry_search_across_m,
        }
    }
}

impl From<GuidanceConfig> for GuidanceToml {
    fn from(c: GuidanceConfig) -> Self {
        Self {
            law: c.law,
            drift_sigma_m: c.drift.drift_sigma_m,
            drift_tau_s: c.drift.drift_tau_s,
            estimate_lag_s: c.drift.estimate_lag_s,
            offset_walk_m2_s: c.drift.offset_walk_m2_s,
            sighting_sigma_m: c.drift.sighting_sigma_m,
            kp: c.pi.kp,
            ki: c.pi.ki,
            kaw: c.pi.kaw,
            max_correction_m: c.pi.max_correction_m,
            max_rate_m_s: c.pi.max_rate_m_s,
            lookahead_s: c.lookahead_s,
            line_lost_s: c.line_lost_s,
            min_confidence: c.min_confidence,
            heading_from_vision: c.heading_from_vision,
            heading_gain: c.heading_gain,
            max_heading_offset_deg: c.max_heading_offset_deg,
            max_sighting_jump_m: c.max_sighting_jump_m,
            entry_settle_m: c.entry_settle_m,
            entry_hold_s: c.entry_hold_s,
            entry_search_across_m: c.entry_search_across_m,
        }
    }
}

impl GuidanceConfig {
    /// Check every field; the error names it as `guidance.<field>`.
    pub fn validate(&self) -> Result<(), GuidanceError> {
        self.pi.validate()?;
        self.drift.validate()?;
        let check = super::check_field;
        let c = self;
        check(
            "lookahead_s",
            c.lookahead_s,
            c.lookahead_s > 0.0 && c.lookahead_s <= 30.0,
            "above 0 and at most 30 s",
        )?;
        check(
            "line_lost_s",
            c.line_lost_s,
            c.line_lost_s > 0.0 && c.line_lost_s <= 60.0,
            "above 0 and at most 60 s",
        )?;
        check(
            "min_confidence",
            c.min_confidence,
            (0.0..=1.0).contains(&c.min_confidence),
            "between 0 and 1",
        )?;
        check(
            "heading_gain",
            c.heading_gain,
            c.heading_gain > 0.0 && c.heading_gain <= 100.0,
            "above 0 and at most 100 1/s",
        )?;
        check(
            "max_heading_offset_deg",
            c.max_heading_offset_deg,
            c.max_heading_offset_deg > 0.0 && c.max_heading_offset_deg < 90.0,
            "between 0 and 90 degrees (exclusive)",
        )?;
        check(
            "max_sighting_jump_m",
            c.max_sighting_jump_m,
            c.max_sighting_jump_m > 0.0 && c.max_sighting_jump_m <= 100.0,
            "above 0 and at most 100 m",
        )?;
        check(
            "entry_settle_m",
            c.entry_settle_m,
            c.entry_settle_m > 0.0 && c.entry_settle_m <= 10.0,
            "above 0 and at most 10 m",
        )?;
        check(
            "entry_hold_s",
            c.entry_hold_s,
            (0.0..=120.0).contains(&c.entry_hold_s),
            "between 0 and 120 s",
        )?;
        check(
            "entry_search_across_m",
            c.entry_search_across_m,
            (0.0..=20.0).contains(&c.entry_search_across_m),
            "between 0 and 20 m",
        )?;
        Ok(())
    }
}
