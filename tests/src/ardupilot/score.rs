//! Scoring an ArduPilot flight against the SITL's truth: cross-track over
//! the mission's rows, after settling, and over the true rows, per-row
//! medians and heading error.

use rowpilot_core::Mission;
use serde::Serialize;

use super::{ApFlight, GpsError, Scored, Station};
use crate::sitl::{p95, rms, SETTLE_S};

/// The scores of an ArduPilot flight.
#[derive(Debug, Clone, Serialize)]
pub struct ApScore {
    pub vision: bool,
    pub rows: usize,
    /// Cross-track over the rows: samples with the vehicle between a row's
    /// entry and its exit (the agent's along-track position), where the
    /// panels are imaged.
    pub xtrack_rms_m: f64,
    pub xtrack_p95_m: f64,
    pub xtrack_max_m: f64,
    /// Cross-track from [`SETTLE_S`] after each row started, run-in and
    /// run-out included: the SITL bench's definition, which also counts a
    /// wait at the entry ([`rowpilot_agent::guidance::GuidanceConfig::entry_settle_m`]).
    pub xtrack_rms_settled_m: f64,
    /// Cross-track over the true rows: samples with the vehicle truly
    /// between the ends of the true row nearest it, from the row's start
    /// (what the camera images, whatever the agent believes; a wait or a
    /// look at the entry before the true row starts does not count, a move
    /// across over its first panels does).
    pub xtrack_rms_true_rows_m: f64,
    /// Per row, the median |cross-track| over the row, metres: a row flown
    /// at about the pitch was flown one row over (the truth scores the
    /// nearest true row, so rows flown one over before the plant's edge
    /// score near 0 and only the edge row shows it).
    pub row_median_m: Vec<f64>,
    pub heading_rms_deg: f64,
    pub heading_max_deg: f64,
    pub samples: usize,
    pub sim_s: f64,
    pub wall_s: f64,
    pub gps: GpsError,
}

impl Station {
    /// The scores so far.
    pub fn score(&self, o: &ApFlight, mission: &Mission, wall_s: f64) -> ApScore {
        let settled: Vec<f64> = (self.scored.iter())
            .filter(|s| s.on_row_s >= SETTLE_S)
            .map(|s| s.xtrack_m)
            .collect();
        let over_row = |s: &&Scored| {
            let len = mission.rows.get(s.row).map_or(0.0, |r| r.row.length_m());
            s.along_m.is_some_and(|a| (0.0..=len).contains(&a))
        };
        let true_rows: Vec<f64> = (self.scored.iter())
            .filter(|s| s.over_true_row)
            .map(|s| s.xtrack_m)
            .collect();
        let x: Vec<f64> = self
            .scored
            .iter()
            .filter(over_row)
            .map(|s| s.xtrack_m)
            .collect();
        let h: Vec<f64> = (self.scored.iter().filter(over_row))
            .map(|s| s.heading_error_deg)
            .collect();
        let mut abs: Vec<f64> = x.iter().map(|x| x.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let row_median_m = (0..mission.rows.len())
            .map(|i| {
                let mut v: Vec<f64> = (self.scored.iter().filter(over_row))
                    .filter(|s| s.row == i)
                    .map(|s| s.xtrack_m.abs())
                    .collect();
                v.sort_by(f64::total_cmp);
                v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
            })
            .collect();
        ApScore {
            vision: o.vision,
            rows: mission.rows.len(),
            row_median_m,
            xtrack_rms_m: rms(&x),
            xtrack_rms_settled_m: rms(&settled),
            xtrack_rms_true_rows_m: rms(&true_rows),
            xtrack_p95_m: p95(&abs),
            xtrack_max_m: abs.last().copied().unwrap_or(f64::NAN),
            heading_rms_deg: rms(&h),
            heading_max_deg: h.iter().map(|v| v.abs()).fold(0.0, f64::max),
            samples: x.len(),
            sim_s: self.last_truth.as_ref().map_or(0.0, |t| t.time_s),
            wall_s,
            gps: o.gps,
        }
    }
}
