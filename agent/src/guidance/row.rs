//! Following one row: from sightings of the row's centre line to the
//! position and yaw set-points streamed to the autopilot.
//!
//! [`RowGuidance`] owns everything that lives for one row: the map's row line
//! (in the autopilot's local NED frame), the PI compensator on the lateral
//! correction, the gating of sightings (confidence, direction, jumps to a
//! neighbouring row), the filtered observed direction, and the line-lost
//! clock. It never reads a clock: every time is a message timestamp.
//!
//! The law (docs/guidance.md, "Row following" and "Rejecting GNSS drift";
//! thesis 1.2 and 3.3): the set-point line is the map row line shifted
//! laterally by the correction `c`. Each sighting gives `m`, the true row's
//! offset from the map row line as the autopilot's estimate sees it (its
//! estimated position at the frame's exposure time plus the line seen from
//! there): the map's error plus the GNSS error across the row. The
//! correction is `m` itself, estimated through a model of the GNSS drift
//! ([`super::drift::OffsetFilter`], a Kalman filter) and predicted to the
//! time the set-point is sent ([`Law::Kalman`], the default), or `m`
//! followed by the PI of [`super::compensator`] ([`Law::Pi`]). Either way
//! the autopilot, driving its estimate to the set-point, puts the true
//! vehicle on the true row. The set-point is a carrot on that line
//! `speed * lookahead_s` ahead of the vehicle's along-track projection.
//!
//! Which row in view is the one to follow is decided here too, through
//! [`ExpectedRow`]: the row whose offset from the row line is nearest the
//! offset the loop expects (the filtered one once the row is acquired, before
//! that the correction carried from the rows flown). The vehicle's own
//! position plays no part: a vehicle still converging on the line, or pushed
//! by a gust, is for a while nearer a neighbouring row than the planned one,
//! and the row nearest the image centre would then be the wrong one.

use rowpilot_core::angle::{wrap_half_pi, wrap_pi};
use rowpilot_core::protocol::CompensatorState;
use serde::{Deserialize, Serialize};

use super::compensator::{Pi, PiConfig};
use super::drift::{DriftConfig, OffsetFilter};
use super::observe::RowSighting;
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

/// Why a sighting was not used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RejectReason {
    /// A coordinate or the confidence was not finite.
    NotFinite,
    /// The detector's confidence was below `min_confidence`.
    LowConfidence { confidence: f64 },
    /// The line's direction is off the map row's by more than
    /// `max_heading_offset_deg` (a road, a fence, a cross row).
    WrongDirection { offset_deg: f64 },
    /// The line is further from the filtered estimate than
    /// `max_sighting_jump_m` (a neighbouring row).
    Jump { jump_m: f64 },
    /// Before the row is acquired: the line is more than half the row pitch
    /// from the expected offset, so nearer where a neighbouring row is
    /// expected than this one, and has not been the only line seen for
    /// long enough to be taken.
    NearerNeighbour { miss_m: f64 },
}

/// What [`RowGuidance::on_sighting`] did with a sighting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SightingUse {
    Accepted,
    Rejected(RejectReason),
}

/// One set-point for the autopilot (local NED of the autopilot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowSetpoint {
    /// The carrot: (north, east), metres.
    pub ne: [f64; 2],
    /// NED down of the set-point (negative up), metres.
    pub down_m: f64,
    /// Yaw set-point, radians from North clockwise, in (-pi, pi].
    pub yaw_rad: f64,
    /// The vehicle's along-track position from the entry, metres (negative
    /// during the run-in).
    pub along_m: f64,
    /// The vehicle is past exit + run_out (within [`FINISH_TOLERANCE_M`]).
    pub finished: bool,
    pub line_lost: bool,
    /// Lateral correction in force, metres, positive right of the flight
    /// direction.
    pub correction_m: f64,
    /// The carrot's along-track position from the entry, metres.
    pub carrot_along_m: f64,
    /// The vehicle waits at the entry for the corrected line
    /// ([`GuidanceConfig::entry_settle_m`]).
    pub waiting_at_entry: bool,
    /// Velocity feed-forward along the row, (north, east) m/s: `speed`
    /// along the flight direction, ramping to zero over the last carrot
    /// distance before exit + run_out. The runner may send it or not.
    pub velocity_ne: [f64; 2],
}

/// Whether the row's entry has been let through (see
/// [`GuidanceConfig::entry_settle_m`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Entry {
    /// The vehicle is not yet on the corrected line: the carrot stops at
    /// `stop_m` along the row (from [`ENTRY_WAIT_BEFORE_M`] before the
    /// entry). `reached_s`: when the vehicle came within
    /// [`ENTRY_REACHED_M`] of it, the start of the wait; `acquired_s`: when
    /// the row was first seen during it. While no row is seen the stop
    /// creeps forward ([`ENTRY_CREEP_M_S`]): the map's entry may lie
    /// before the true row's start by more than the camera sees ahead.
    Waiting {
        reached_s: Option<f64>,
        acquired_s: Option<f64>,
        stop_m: f64,
        /// When the stop was last moved on (message time).
        crept_s: Option<f64>,
        /// Seconds searched so far (nothing in view): where the search has
        /// the vehicle follows from it ([`RowGuidance::search_across_m`]).
        searched_s: f64,
        /// The latest row seen below the confidence the loop takes, before
        /// the row is acquired: a row at the edge of the view, half of it
        /// outside, is found but not trusted.
        hint: Option<Hint>,
        /// How far the waiting point has moved across towards the hint,
        /// metres right of the correction. Over the row the detector sees it
        /// whole and sure, and the usual gates then decide whether to take
        /// it; the hint itself never acquires.
        toward_m: f64,
        /// The look past the plant's edge before the first row is flown.
        edge: EdgeLook,
    },
    /// The row is flown; `timed_out` when the wait ran out rather than the
    /// vehicle reached the line.
    Released { timed_out: bool, edge: EdgeLook },
}

/// The look past the plant's edge at the entry of an edge row flown with
/// no correction learnt yet (the flight's first row). With the map off by
/// about half the pitch the row taken may be the edge row or its inner
/// neighbour, and with one row in view nothing tells them apart. Past the
/// edge the plant has no row: the vehicle climbs over the row taken until
/// the camera sees one pitch past it, and looks. A row there is the edge
/// row, and is taken instead; none, and the row taken was right. Climbing,
/// not moving across, keeps the camera over the row: the images taken
/// meanwhile are of the row, only coarser.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EdgeLook {
    /// Not asked (a row with rows on both sides, or a correction learnt).
    Off,
    /// To be done once the row is acquired. `outward`: +1 when the plant's
    /// edge is right of the flight direction, -1 left; `climb_m`: how much
    /// higher the camera sees a pitch past the row ([`edge_look_climb_m`]).
    Pending { outward: f64, climb_m: f64 },
    /// Up by `climb_m` over the row taken, looking at `beyond_m` (offset
    /// from the row line, right positive), where a row past it would be.
    /// `from_s`: when the climb started; `seen`: sightings of a row there.
    /// The line-lost clock stands meanwhile.
    Looking {
        climb_m: f64,
        beyond_m: f64,
        from_s: f64,
        seen: u32,
    },
    /// Back down to the row's height, until `until_s`; `moved`: a row was
    /// found past the one first taken and is followed instead.
    Returning { moved: bool, until_s: f64 },
    /// Looked.
    Done { moved: bool },
    /// Not looked: the row taken lies where the map puts the edge row, or
    /// outwards of it. Its inner neighbour would lie further from the map
    /// than the row taken by more than half the pitch; such a map error is
    /// far less likely than the one seen, and the look would cost time.
    Unneeded,
}

/// The climb's vertical speed assumed for its timing, m/s: below what PX4
/// (MPC_Z_VEL_MAX_UP 3 m/s) and ArduPilot (WPNAV_SPEED_UP 2.5 m/s) climb and
/// descend at by default.
pub const EDGE_CLIMB_M_S: f64 = 1.5;

/// The camera looks this long at the top of the climb (message time)
/// before it concludes that no row lies past the edge, seconds: 10 frames
/// or more at the cameras' rates.
pub const EDGE_LOOK_S: f64 = 1.0;

/// Sightings of a row past the one taken that make it the row to follow.
pub const EDGE_SIGHTINGS: u32 = 3;

/// The look is made when the row taken lies inwards of the map's edge row
/// by more than this share of the pitch: the edge row itself would then be
/// outwards by at most `1 - share` of the pitch, a map error about as
/// likely as the one the row taken implies.
pub const EDGE_LOOK_MIN_INWARD: f64 = 0.2;

/// Highest climb for the look, metres.
pub const EDGE_MAX_CLIMB_M: f64 = 30.0;

/// How much higher than `height_m` (above the panels) a camera that sees
/// `half_width_per_m` metres either side per metre of height must fly to
/// see a row `pitch_m` away with its whole width (`ROW_MARGIN_M` more) in
/// view; at most [`EDGE_MAX_CLIMB_M`], 0 when it already does.
pub fn edge_look_climb_m(pitch_m: f64, height_m: f64, half_width_per_m: f64) -> f64 {
    const ROW_MARGIN_M: f64 = 1.5;
    if !(half_width_per_m > 0.0 && pitch_m.is_finite() && height_m.is_finite()) {
        return 0.0;
    }
    ((pitch_m + ROW_MARGIN_M) / half_width_per_m - height_m).clamp(0.0, EDGE_MAX_CLIMB_M)
}

/// A row seen at the entry with too little confidence to be taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hint {
    /// Its offset from the row line, right positive, metres.
    pub offset_m: f64,
    /// When it was seen (message time).
    pub seen_s: f64,
}

/// A sighting below [`GuidanceConfig::min_confidence`] but at least this
/// confident is a [`Hint`] at the entry: the detector reports rows from
/// 0.33, and a row cut by the image's edge scores 0.3-0.4 (one edge and
/// half its texture in view).
pub const HINT_MIN_CONFIDENCE: f64 = 0.25;

/// The waiting point moves across towards a hint at this speed, m/s, and
/// back to the line when the hint is no longer seen: as slow as the search
/// along, so that the frames on the way see the row grow surer.
pub const ENTRY_HINT_M_S: f64 = 1.0;

/// The vehicle has reached the entry (and the wait's clock starts) this
/// near it along the row, metres.
pub const ENTRY_REACHED_M: f64 = 1.0;

/// Where the vehicle waits: this far before the entry, metres. The row's
/// start is in view from there, and a position loop's small overshoot
/// stays off the first module.
pub const ENTRY_WAIT_BEFORE_M: f64 = 0.5;

/// With no row seen this long after reaching the entry, seconds, the
/// vehicle searches forward along the row ...
pub const ENTRY_SEARCH_S: f64 = 1.0;

/// ... at this speed, m/s: slow enough that the correction, once the row
/// is seen, has the vehicle on the line within a few metres, and fast
/// enough to cover a map's usual along-row error (5-10 m) within the wait.
pub const ENTRY_CREEP_M_S: f64 = 1.0;

/// ... and across it at this speed, m/s, out to
/// [`GuidanceConfig::entry_search_across_m`] right, then left, and back.
pub const ENTRY_SWEEP_M_S: f64 = 2.0;

/// One sweep across out to `a` either side and back, seconds.
fn sweep_period_s(a: f64) -> f64 {
    if a > 0.0 {
        4.0 * a / ENTRY_SWEEP_M_S
    } else {
        0.0
    }
}

/// Where across the line the search puts the vehicle after `t` seconds of
/// it, metres right: a triangle wave 0 -> +a -> -a -> 0 at
/// [`ENTRY_SWEEP_M_S`].
fn sweep_across(t: f64, a: f64) -> f64 {
    if a <= 0.0 || !t.is_finite() {
        return 0.0;
    }
    let period = sweep_period_s(a);
    let x = (t % period) / period * 4.0;
    a * if x < 1.0 {
        x
    } else if x < 3.0 {
        2.0 - x
    } else {
        x - 4.0
    }
}

/// The vehicle counts as past exit + run_out within this distance of it: a
/// position loop approaches a fixed set-point only asymptotically.
pub const FINISH_TOLERANCE_M: f64 = 0.5;

/// Before a row is acquired, a line nearer where a neighbouring row is
/// expected than where this one is waits this long (message time) for a
/// line nearer this row's place; if none comes, it is taken: the map may
/// be off by more than half the pitch, and then it is this row. A second is
/// 15 frames at the SITL's rate: the row nearer its expected place, when in
/// view, is seen in that time.
const FAR_ACQUIRE_S: f64 = 1.0;

/// Bandwidth of the first-order filter on the observed row offset used to
/// gate jumps, 1/s: a few frames, enough to smooth detector noise while
/// following the slow drift of the offset along a rotated row.
const OFFSET_FILTER_GAIN: f64 = 2.0;

/// A row line in the autopilot's local NED frame, with its flight sense:
/// the geometry [`RowGuidance`] and [`ExpectedRow`] measure sightings
/// against.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RowLine {
    entry: [f64; 2],
    /// Unit vector along the flight direction and its right normal.
    along: [f64; 2],
    right: [f64; 2],
    course_rad: f64,
}

/// A sighting measured against a [`RowLine`].
#[derive(Debug, Clone, Copy, PartialEq)]
struct Measured {
    /// The observed line's direction, its sense along the flight direction.
    direction_rad: f64,
    /// The observed line's lateral offset from the row line at the
    /// vehicle's along-track position, right positive, metres.
    offset_m: f64,
    /// The vehicle's cross-track to the observed line, right positive.
    cross_track_m: f64,
}

impl RowLine {
    fn along_of(&self, p: [f64; 2]) -> f64 {
        (p[0] - self.entry[0]) * self.along[0] + (p[1] - self.entry[1]) * self.along[1]
    }

    fn right_of(&self, p: [f64; 2]) -> f64 {
        (p[0] - self.entry[0]) * self.right[0] + (p[1] - self.entry[1]) * self.right[1]
    }

    /// The sighting `s` taken at `vehicle_ne`, measured against this line;
    /// a line more than `max_offset_rad` off the row's direction is refused
    /// with its direction offset in degrees.
    fn measure(
        &self,
        vehicle_ne: [f64; 2],
        s: &RowSighting,
        max_offset_rad: f64,
    ) -> Result<Measured, f64> {
        let dpsi = wrap_half_pi(s.direction_rad - self.course_rad);
        if dpsi.abs() > max_offset_rad {
            return Err(dpsi.to_degrees());
        }
        // The observed line, its sense along the flight direction.
        let dir = self.course_rad + dpsi;
        let (u, r) = ([dir.cos(), dir.sin()], [-dir.sin(), dir.cos()]);
        let p = [
            vehicle_ne[0] + s.nearest_ne[0],
            vehicle_ne[1] + s.nearest_ne[1],
        ];
        // Vehicle's cross-track to the observed line, right of the flight
        // direction: the line's nearest point is on the vehicle's left when
        // the vehicle is right of it.
        let d = -(s.nearest_ne[0] * r[0] + s.nearest_ne[1] * r[1]);
        // The observed line's lateral offset from this line, at the
        // vehicle's along-track position (where the set-point acts).
        let sv = self.along_of(vehicle_ne);
        let t = (sv - self.along_of(p)) / (u[0] * self.along[0] + u[1] * self.along[1]);
        Ok(Measured {
            direction_rad: dir,
            offset_m: self.right_of([p[0] + t * u[0], p[1] + t * u[1]]),
            cross_track_m: d,
        })
    }
}

/// Where the loop expects the row it follows, handed to the vision side so
/// that of the rows in view it follows the planned one, not the one nearest
/// the image centre (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpectedRow {
    line: RowLine,
    offset_m: f64,
    acquired: bool,
    min_confidence: f64,
    max_heading_offset_rad: f64,
    /// Before acquisition: where the plant's other rows lie from this one
    /// (see [`RowPattern`]), when the mission knows them all.
    pattern: Option<RowPattern>,
    /// During the look past the plant's edge ([`EdgeLook::Looking`]): the
    /// pattern is weighed as before acquisition, so that a row beyond the
    /// one taken is chosen over it.
    looking: bool,
}

/// Most candidates weighed against the pattern in one frame.
const PATTERN_MAX_CANDIDATES: usize = 16;

/// Where the plant's rows beside a row lie, right of its flight direction
/// positive, metres: the nearest [`RowPattern::CAPACITY`] of them (no
/// allocation, the pattern rides in every [`ExpectedRow`]). A line in view
/// that lies where the pattern has no row (beyond the plant's edge, in a
/// gap) tells that the row followed is not the one assumed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowPattern {
    offsets_m: [f64; RowPattern::CAPACITY],
    len: usize,
    /// The nearest row's distance, metres.
    pitch_m: f64,
    /// A line this near a row of the pattern is that row (a quarter of the
    /// pitch), metres.
    tolerance_m: f64,
}

impl RowPattern {
    /// Rows kept, the nearest first.
    pub const CAPACITY: usize = 8;

    /// The pattern of `offsets_m` (the other rows' offsets from this one;
    /// the nearest [`Self::CAPACITY`] are kept), matched within a quarter of
    /// the nearest one's distance. `None` without a row beside.
    pub fn new(offsets_m: &[f64]) -> Option<RowPattern> {
        let mut kept = [f64::NAN; Self::CAPACITY];
        let mut len = 0;
        let mut rest: Vec<f64> = offsets_m
            .iter()
            .copied()
            .filter(|o| o.is_finite() && o.abs() > 0.1)
            .collect();
        rest.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
        for o in rest.into_iter().take(Self::CAPACITY) {
            kept[len] = o;
            len += 1;
        }
        let nearest = kept.first().copied().filter(|o| o.is_finite())?;
        Some(RowPattern {
            offsets_m: kept,
            len,
            pitch_m: nearest.abs(),
            tolerance_m: nearest.abs() / 4.0,
        })
    }

    /// The nearest row's distance, metres.
    pub fn pitch_m(&self) -> f64 {
        self.pitch_m
    }

    /// A row of the plant lies `offset_m` from this one (0: this one).
    fn has_row_at(&self, offset_m: f64) -> bool {
        offset_m.abs() <= self.tolerance_m
            || self.offsets_m[..self.len]
                .iter()
                .any(|o| (offset_m - o).abs() <= self.tolerance_m)
    }

    /// Whether the pattern knows what lies `offset_m` from this row: up to
    /// two pitches past its farthest row on that side (past the plant's
    /// edge a row would be seen there; farther, the rows kept may have been
    /// cut at [`Self::CAPACITY`]).
    fn covers(&self, offset_m: f64) -> bool {
        let reach = self.offsets_m[..self.len]
            .iter()
            .filter(|o| o.signum() == offset_m.signum())
            .map(|o| o.abs())
            .fold(0.0f64, f64::max);
        offset_m.abs() <= reach + 2.0 * self.pitch_m
    }
}

impl ExpectedRow {
    /// The expected lateral offset of the row from the row line the loop
    /// flies, right of the flight direction positive, metres.
    pub fn offset_m(&self) -> f64 {
        self.offset_m
    }

    /// The row has been seen since it started: the expectation is the
    /// filtered observation, not the correction carried from earlier rows.
    pub fn acquired(&self) -> bool {
        self.acquired
    }

    /// Of `candidates` (a sighting and its detector confidence each, all
    /// taken with the vehicle at `vehicle_ne`), the index of the one to
    /// follow: of those the loop would not refuse for their confidence or
    /// direction, the one whose offset is nearest the expected. `None` when
    /// none passes.
    ///
    /// Before the row is acquired, with a [`RowPattern`]: of those, the one
    /// the other lines in view contradict least (a line where the plant has
    /// no row, were this one the planned row), then the nearest. With the
    /// map off by about half the pitch the nearest line is as likely the
    /// neighbour as the row; the plant's edge, or a gap, tells them apart
    /// when it is in view.
    pub fn choose(&self, vehicle_ne: [f64; 2], candidates: &[(RowSighting, f64)]) -> Option<usize> {
        let mut offsets = [(usize::MAX, f64::NAN); PATTERN_MAX_CANDIDATES];
        let mut n = 0;
        for (i, (s, conf)) in candidates.iter().enumerate() {
            if n == PATTERN_MAX_CANDIDATES || !(conf.is_finite() && *conf >= self.min_confidence) {
                continue;
            }
            let Ok(m) = self
                .line
                .measure(vehicle_ne, s, self.max_heading_offset_rad)
            else {
                continue;
            };
            if m.offset_m.is_finite() {
                offsets[n] = (i, m.offset_m);
                n += 1;
            }
        }
        let seen = &offsets[..n];
        let weigh = !self.acquired || self.looking;
        let contradictions = |o: f64| match (weigh, self.pattern) {
            (true, Some(p)) => seen
                .iter()
                .filter(|(_, k)| {
                    let rel = k - o;
                    p.covers(rel) && !p.has_row_at(rel)
                })
                .count(),
            _ => 0,
        };
        seen.iter()
            .map(|&(i, o)| (i, contradictions(o), (o - self.offset_m).abs()))
            .min_by(|a, b| a.1.cmp(&b.1).then(a.2.total_cmp(&b.2)))
            .map(|(i, _, _)| i)
    }
}

/// The lateral correction and what produces it, per [`Law`].
#[derive(Debug, Clone)]
enum Lateral {
    Pi(Pi),
    Kalman {
        /// Started by the row's first accepted sighting.
        filter: Option<OffsetFilter>,
        limits: PiConfig,
        /// The correction in force, and the time it was set.
        out: f64,
        at: Option<f64>,
        saturated: bool,
        frozen: bool,
    },
}

impl Lateral {
    fn new(cfg: &GuidanceConfig, initial_m: f64) -> Lateral {
        match cfg.law {
            Law::Pi => {
                let mut pi = Pi::new(cfg.pi);
                pi.reset_to(initial_m);
                Lateral::Pi(pi)
            }
            Law::Kalman => Lateral::Kalman {
                filter: None,
                limits: cfg.pi,
                out: clamp_finite(initial_m, cfg.pi.max_correction_m),
                at: None,
                saturated: false,
                frozen: false,
            },
        }
    }

    fn output(&self) -> f64 {
        match self {
            Lateral::Pi(pi) => pi.output(),
            Lateral::Kalman { out, .. } => *out,
        }
    }

    /// The row acquired: the correction starts at the offset seen.
    fn acquire(&mut self, drift: &DriftConfig, time_s: f64, offset_m: f64) {
        match self {
            Lateral::Pi(pi) => pi.reset_to(offset_m),
            Lateral::Kalman {
                filter,
                limits,
                out,
                at,
                ..
            } => {
                *filter = Some(OffsetFilter::new(*drift, time_s, offset_m));
                *out = clamp_finite(offset_m, limits.max_correction_m);
                *at = Some(time_s);
            }
        }
    }

    /// An accepted sighting of the offset, `dt_s` after the previous one
    /// (0 after a loss).
    fn on_offset(&mut self, time_s: f64, offset_m: f64, dt_s: f64) {
        match self {
            Lateral::Pi(pi) => {
                let e = offset_m - pi.output();
                pi.update(e, dt_s);
            }
            Lateral::Kalman { filter, .. } => {
                if let Some(f) = filter {
                    f.update(time_s, offset_m);
                }
            }
        }
    }

    /// At a set-point (vehicle time `time_s`): the Kalman law's correction
    /// is the offset predicted to now, saturated and rate limited.
    fn at_setpoint(&mut self, time_s: f64) {
        if let Lateral::Kalman {
            filter: Some(f),
            limits,
            out,
            at,
            saturated,
            frozen: false,
        } = self
        {
            if !time_s.is_finite() {
                return;
            }
            let target = f.predict(time_s);
            let sat = clamp_finite(target, limits.max_correction_m);
            let dt = at.map_or(0.0, |a| (time_s - a).max(0.0));
            let step = limits.max_rate_m_s * dt;
            let applied = sat.clamp(*out - step, *out + step);
            *saturated = (applied - target).abs() > 1e-9;
            *out = applied;
            *at = Some(time_s);
        }
    }

    /// The correction in force is still catching up with its target at
    /// the rate limit (the Kalman law; the PI has no separate target).
    fn rate_limited(&self) -> bool {
        matches!(
            self,
            Lateral::Kalman {
                saturated: true,
                ..
            }
        )
    }

    fn freeze(&mut self, on: bool) {
        match self {
            Lateral::Pi(pi) => pi.freeze(on),
            Lateral::Kalman { frozen, at, .. } => {
                *frozen = on;
                // The rate limit restarts when the line is found again.
                *at = None;
            }
        }
    }

    fn state(&self) -> CompensatorState {
        match self {
            Lateral::Pi(pi) => pi.state(),
            // For the filter: the offset estimated at the last sighting
            // (`i_m`) and what the correction adds to it, the prediction to
            // the set-point's time and the limits (`p_m`).
            Lateral::Kalman {
                filter,
                out,
                saturated,
                frozen,
                ..
            } => {
                let m = filter.as_ref().map_or(*out, OffsetFilter::offset_m);
                CompensatorState {
                    p_m: *out - m,
                    i_m: m,
                    saturated: *saturated,
                    frozen: *frozen,
                }
            }
        }
    }
}

fn clamp_finite(v: f64, max: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-max, max)
    } else {
        0.0
    }
}

/// Row following: see the module docs.
#[derive(Debug, Clone)]
pub struct RowGuidance {
    cfg: GuidanceConfig,
    line: RowLine,
    length_m: f64,
    down_m: f64,
    speed_m_s: f64,
    run_in_m: f64,
    run_out_m: f64,
    lateral: Lateral,
    /// Time the line-lost clock starts from: the latest accepted sighting,
    /// or the first message seen.
    clock_from: Option<f64>,
    last_accepted: Option<f64>,
    line_lost: bool,
    cross_track: Option<f64>,
    observed_offset: Option<f64>,
    offset_filtered: Option<f64>,
    heading_filtered: Option<f64>,
    last_direction: Option<f64>,
    /// Centre-to-centre distance to the nearest neighbouring row of the
    /// mission, metres, when known: gates the acquisition.
    row_pitch_m: Option<f64>,
    /// When a line nearer a neighbour's place than this row's was first
    /// seen, before acquisition.
    far_since: Option<f64>,
    /// The latest sighting of a row of the right direction, accepted or
    /// not (message time): a row is in view, even if not yet this one.
    seen_s: Option<f64>,
    pattern: Option<RowPattern>,
    entry: Entry,
}

impl RowGuidance {
    /// `entry`/`exit`: the row line in the autopilot's local NED frame
    /// (north, east), as the map has it (plus any plant-level correction the
    /// runner applied); `down_m`: the NED down of the set-point (negative
    /// up); `speed_m_s`; `run_in_m`/`run_out_m`: flown before entry / after
    /// exit along the line; `initial_correction_m`: carried over from the
    /// previous row (bumpless start of the compensator).
    ///
    /// The configuration is used as given: validate it first
    /// ([`GuidanceConfig::validate`]). Entry and exit must differ.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &GuidanceConfig,
        entry: [f64; 2],
        exit: [f64; 2],
        down_m: f64,
        speed_m_s: f64,
        run_in_m: f64,
        run_out_m: f64,
        initial_correction_m: f64,
    ) -> RowGuidance {
        let (dn, de) = (exit[0] - entry[0], exit[1] - entry[1]);
        let length_m = dn.hypot(de);
        let (un, ue) = if length_m > 1e-9 {
            (dn / length_m, de / length_m)
        } else {
            (1.0, 0.0)
        };
        RowGuidance {
            cfg: *cfg,
            line: RowLine {
                entry,
                along: [un, ue],
                right: [-ue, un],
                course_rad: ue.atan2(un),
            },
            length_m,
            down_m,
            speed_m_s: speed_m_s.max(0.0),
            run_in_m: run_in_m.max(0.0),
            run_out_m: run_out_m.max(0.0),
            lateral: Lateral::new(cfg, initial_correction_m),
            clock_from: None,
            last_accepted: None,
            line_lost: false,
            cross_track: None,
            observed_offset: None,
            offset_filtered: None,
            heading_filtered: None,
            last_direction: None,
            row_pitch_m: None,
            far_since: None,
            seen_s: None,
            pattern: None,
            entry: if cfg.entry_hold_s > 0.0 {
                Entry::Waiting {
                    reached_s: None,
                    acquired_s: None,
                    stop_m: -ENTRY_WAIT_BEFORE_M,
                    crept_s: None,
                    searched_s: 0.0,
                    hint: None,
                    toward_m: 0.0,
                    edge: EdgeLook::Off,
                }
            } else {
                Entry::Released {
                    timed_out: false,
                    edge: EdgeLook::Off,
                }
            },
        }
    }

    /// The distance to the nearest neighbouring row (centre to centre),
    /// metres: until the row is acquired, a line more than half of it from
    /// the expected offset is refused ([`RejectReason::NearerNeighbour`])
    /// for a while, in case a line nearer comes. Without it the first line
    /// that passes direction and confidence is acquired.
    pub fn with_row_pitch(mut self, pitch_m: f64) -> Self {
        self.row_pitch_m = (pitch_m.is_finite() && pitch_m > 0.0).then_some(pitch_m);
        self
    }

    /// Where the plant's other rows lie from this one (see
    /// [`ExpectedRow::choose`]): only when the mission knows every row
    /// beside its own.
    pub fn with_row_pattern(mut self, pattern: RowPattern) -> Self {
        self.pattern = Some(pattern);
        self
    }

    /// Asks for the look past the plant's edge ([`EdgeLook`]) at this
    /// row's entry, when the pattern ([`Self::with_row_pattern`]) shows the
    /// row is at the plant's edge. For the first row of a flight: later
    /// rows start from the correction the rows flown have learnt.
    pub fn with_edge_look(mut self, climb_m: f64) -> Self {
        let Some(p) = self.pattern else {
            return self;
        };
        let o = &p.offsets_m[..p.len];
        let outward = if o.iter().all(|&x| x > 0.0) {
            -1.0
        } else if o.iter().all(|&x| x < 0.0) {
            1.0
        } else {
            return self;
        };
        if let Entry::Waiting { edge, .. } = &mut self.entry {
            *edge = EdgeLook::Pending {
                outward,
                climb_m: if climb_m.is_finite() {
                    climb_m.clamp(0.0, EDGE_MAX_CLIMB_M)
                } else {
                    0.0
                },
            };
        }
        self
    }

    /// The look past the plant's edge, when the row has one.
    pub fn edge_look(&self) -> EdgeLook {
        match self.entry {
            Entry::Waiting { edge, .. } => edge,
            Entry::Released { edge, .. } => edge,
        }
    }

    /// Where the loop expects the row (see [`ExpectedRow`]).
    pub fn expected(&self) -> ExpectedRow {
        ExpectedRow {
            line: self.line,
            offset_m: self
                .offset_filtered
                .unwrap_or_else(|| self.lateral.output()),
            acquired: self.offset_filtered.is_some(),
            min_confidence: self.cfg.min_confidence,
            max_heading_offset_rad: self.cfg.max_heading_offset_deg.to_radians(),
            pattern: self.pattern,
            looking: matches!(self.edge_look(), EdgeLook::Looking { .. }),
        }
    }

    /// Advance the line-lost clock to `time_s`.
    fn tick(&mut self, time_s: f64) {
        let from = *self.clock_from.get_or_insert(time_s);
        if !self.line_lost && time_s - from > self.cfg.line_lost_s {
            self.line_lost = true;
            self.lateral.freeze(true);
        }
    }

    /// A sighting of the row from the frame taken at `time_s`, with
    /// `vehicle_ne` the autopilot's estimated position at that time.
    pub fn on_sighting(
        &mut self,
        time_s: f64,
        vehicle_ne: [f64; 2],
        s: &RowSighting,
        confidence: f64,
    ) -> SightingUse {
        use RejectReason::*;
        let finite = [
            time_s,
            vehicle_ne[0],
            vehicle_ne[1],
            s.right_m,
            s.direction_rad,
            s.nearest_ne[0],
            s.nearest_ne[1],
            confidence,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite {
            return SightingUse::Rejected(NotFinite);
        }
        self.tick(time_s);
        if confidence < self.cfg.min_confidence {
            self.hint(time_s, vehicle_ne, s, confidence);
            return SightingUse::Rejected(LowConfidence { confidence });
        }
        let m = match self
            .line
            .measure(vehicle_ne, s, self.cfg.max_heading_offset_deg.to_radians())
        {
            Ok(m) => m,
            Err(offset_deg) => return SightingUse::Rejected(WrongDirection { offset_deg }),
        };
        self.seen_s = Some(self.seen_s.map_or(time_s, |s| s.max(time_s)));
        let (dir, offset, d) = (m.direction_rad, m.offset_m, m.cross_track_m);
        let was_lost = self.line_lost;
        let dt = match self.last_accepted {
            // After a loss, or a frame older than the last used, restart
            // the integration step rather than integrate across the gap.
            Some(l) if !was_lost && time_s > l => time_s - l,
            _ => 0.0,
        };
        if let Some(f) = self.offset_filtered {
            let jump = offset - f;
            // A neighbouring row is a pitch away: half of it is a jump too
            // (with rows closer than twice the configured jump).
            let gate = self.row_pitch_m.map_or(self.cfg.max_sighting_jump_m, |p| {
                self.cfg.max_sighting_jump_m.min(p / 2.0)
            });
            if jump.abs() > gate {
                // The edge look's row beyond takes the row's place (taken
                // there); the sighting is then used as any other.
                if !self.edge_row_seen(time_s, offset, confidence) {
                    return SightingUse::Rejected(Jump { jump_m: jump });
                }
            } else {
                let a = 1.0 - (-OFFSET_FILTER_GAIN * dt).exp();
                self.offset_filtered = Some(f + a * jump);
            }
        } else {
            // The first sighting acquires the row: the correction starts at
            // the offset seen, so the loop only has to follow what changes
            // along the row (GNSS drift, the map's rotation), not the whole
            // map error. The map may be off by more than the jump gate, so
            // the gate here is wider: the line should be nearer where this
            // row is expected (the correction carried from the rows flown)
            // than where its neighbours are. Of the rows in view the vision side
            // sends the one nearest the expected offset
            // ([`ExpectedRow::choose`]).
            // A line nearer a neighbour's place is taken only when no line
            // nearer this row's has been seen for FAR_ACQUIRE_S since it
            // first was: the map may be off by more than half the pitch.
            let miss = offset - self.lateral.output();
            if self.row_pitch_m.is_some_and(|p| miss.abs() > p / 2.0) {
                let since = *self.far_since.get_or_insert(time_s);
                if time_s - since < FAR_ACQUIRE_S {
                    return SightingUse::Rejected(NearerNeighbour { miss_m: miss });
                }
            }
            self.take_row(time_s, offset);
        }
        self.heading_filtered = Some(match self.heading_filtered {
            Some(h) if dt > 0.0 => {
                let a = 1.0 - (-self.cfg.heading_gain * dt).exp();
                wrap_pi(h + a * wrap_pi(dir - h))
            }
            Some(h) => h,
            None => dir,
        });
        if was_lost {
            self.line_lost = false;
            self.lateral.freeze(false);
        }
        // The correction follows the true line's offset from the map line,
        // as seen at the frame's time (docs/guidance.md): it does not
        // depend on where the vehicle is, so the loop does not couple with
        // the autopilot's position loop, and the vehicle's own GNSS error,
        // which is in the offset, is removed.
        self.lateral.on_offset(time_s, offset, dt);
        self.last_accepted = Some(time_s);
        self.clock_from = Some(time_s);
        self.cross_track = Some(d);
        self.observed_offset = Some(offset);
        self.last_direction = Some(dir);
        SightingUse::Accepted
    }

    /// Acquires the row at `offset` (the row line's offset, right
    /// positive): the correction starts there. The waiting point at the
    /// entry stays where it is and moves to the new line at its own pace.
    fn take_row(&mut self, time_s: f64, offset: f64) {
        let before = self.lateral.output();
        self.offset_filtered = Some(offset);
        self.lateral.acquire(&self.cfg.drift, time_s, offset);
        let moved = self.lateral.output() - before;
        if let Entry::Waiting { toward_m, .. } = &mut self.entry {
            *toward_m -= moved;
        }
    }

    /// During the edge look, a sighting near the place looked at counts;
    /// with [`EDGE_SIGHTINGS`] of them that row is taken instead (the map
    /// is off by more than half the pitch) and the vehicle goes back down.
    /// True when this sighting made the change (the row is then acquired
    /// at `offset`).
    fn edge_row_seen(&mut self, time_s: f64, offset: f64, confidence: f64) -> bool {
        let Entry::Waiting { edge, .. } = &mut self.entry else {
            return false;
        };
        let EdgeLook::Looking {
            climb_m,
            beyond_m,
            ref mut seen,
            ..
        } = *edge
        else {
            return false;
        };
        let near = self
            .row_pitch_m
            .is_some_and(|p| (offset - beyond_m).abs() <= p / 4.0);
        if !near || confidence < self.cfg.min_confidence {
            return false;
        }
        *seen += 1;
        if *seen < EDGE_SIGHTINGS {
            return false;
        }
        *edge = EdgeLook::Returning {
            moved: true,
            until_s: time_s + climb_m / EDGE_CLIMB_M_S,
        };
        self.take_row(time_s, offset);
        true
    }

    /// Keeps a sighting too weak to be taken as the entry's [`Hint`], when
    /// the vehicle waits at the entry for a row not yet acquired and the
    /// line runs the row's way.
    fn hint(&mut self, time_s: f64, vehicle_ne: [f64; 2], s: &RowSighting, confidence: f64) {
        let Entry::Waiting { hint, .. } = &mut self.entry else {
            return;
        };
        if self.offset_filtered.is_some() || confidence < HINT_MIN_CONFIDENCE {
            return;
        }
        let max_rad = self.cfg.max_heading_offset_deg.to_radians();
        if let Ok(m) = self.line.measure(vehicle_ne, s, max_rad) {
            if m.offset_m.is_finite() && hint.is_none_or(|h| h.seen_s <= time_s) {
                *hint = Some(Hint {
                    offset_m: m.offset_m,
                    seen_s: time_s,
                });
            }
        }
    }

    /// The set-point at `time_s` (vehicle time; call at the set-point rate,
    /// e.g. 20 Hz) for the autopilot's estimated position `vehicle_ne`.
    pub fn setpoint(&mut self, time_s: f64, vehicle_ne: [f64; 2]) -> RowSetpoint {
        let sv = self.line.along_of(vehicle_ne);
        let sv = if sv.is_finite() { sv } else { -self.run_in_m };
        // The line-lost clock starts with the first sighting or at the
        // entry: during the run-in the row may not be in view yet.
        if time_s.is_finite() && (self.clock_from.is_some() || sv >= 0.0) {
            self.tick(time_s);
        }
        self.lateral.at_setpoint(time_s);
        let c = self.lateral.output();
        self.update_entry(time_s, sv, self.line.right_of(vehicle_ne) - c);
        let (stop_at, search) = match self.entry {
            Entry::Waiting {
                stop_m,
                searched_s,
                toward_m,
                ..
            } => (Some(stop_m), self.search_across_m(searched_s) + toward_m),
            Entry::Released { .. } => (None, 0.0),
        };
        let waiting = stop_at.is_some();
        let end = self.length_m + self.run_out_m;
        let carrot_dist = (self.speed_m_s * self.cfg.lookahead_s).max(1.0);
        let mut carrot = (sv + carrot_dist).clamp(-self.run_in_m, end);
        if let Some(stop) = stop_at {
            carrot = carrot.min(stop);
        }
        let across = c + search;
        let ne = [
            self.line.entry[0] + self.line.along[0] * carrot + self.line.right[0] * across,
            self.line.entry[1] + self.line.along[1] * carrot + self.line.right[1] * across,
        ];
        let yaw = match self.heading_filtered {
            Some(h) if self.cfg.heading_from_vision => {
                let lim = self.cfg.max_heading_offset_deg.to_radians();
                wrap_pi(self.line.course_rad + wrap_pi(h - self.line.course_rad).clamp(-lim, lim))
            }
            _ => self.line.course_rad,
        };
        // The speed ramps down over the last carrot distance before where
        // the carrot stops: the exit plus run-out, or the entry while waiting.
        let stop = stop_at.unwrap_or(end);
        let ramp = ((stop - sv) / carrot_dist).clamp(0.0, 1.0);
        let v = self.speed_m_s * ramp;
        let climb = match self.edge_look() {
            EdgeLook::Looking { climb_m, .. } => climb_m,
            _ => 0.0,
        };
        RowSetpoint {
            ne,
            down_m: self.down_m - climb,
            yaw_rad: yaw,
            along_m: sv,
            finished: sv >= end - FINISH_TOLERANCE_M,
            line_lost: self.line_lost,
            correction_m: c,
            carrot_along_m: carrot,
            waiting_at_entry: waiting,
            velocity_ne: [self.line.along[0] * v, self.line.along[1] * v],
        }
    }

    /// Lets the entry through once the row is acquired, the correction has
    /// caught up with the offset seen and the vehicle is within
    /// `entry_settle_m` of the corrected line (`lateral_error_m`), or once
    /// it has waited `entry_hold_s` (from reaching the entry, or from
    /// seeing the row when it did during the wait). Until the row is seen
    /// the wait's stop creeps forward; a [`Hint`] draws it across; an
    /// [`EdgeLook`] asked for holds the entry until it is done.
    fn update_entry(&mut self, time_s: f64, along_m: f64, lateral_error_m: f64) {
        let Entry::Waiting {
            reached_s,
            acquired_s,
            stop_m,
            crept_s,
            searched_s,
            hint,
            toward_m,
            edge,
        } = &mut self.entry
        else {
            return;
        };
        let correction_m = self.lateral.output();
        let acquired = self.offset_filtered.is_some();
        let looked = matches!(
            edge,
            EdgeLook::Off | EdgeLook::Done { .. } | EdgeLook::Unneeded
        );
        let on_line = acquired
            && looked
            && !self.lateral.rate_limited()
            && lateral_error_m.abs() <= self.cfg.entry_settle_m;
        // A vehicle already past where it waits (a row resumed mid-way) is
        // never sent back.
        if on_line || along_m > *stop_m + ENTRY_WAIT_BEFORE_M + ENTRY_REACHED_M {
            let edge = *edge;
            self.entry = Entry::Released {
                timed_out: false,
                edge,
            };
            return;
        }
        if !time_s.is_finite() {
            return;
        }
        if reached_s.is_none() && along_m >= *stop_m - ENTRY_REACHED_M {
            *reached_s = Some(time_s);
        }
        let Some(since) = *reached_s else {
            return;
        };
        if acquired && acquired_s.is_none() {
            *acquired_s = Some(time_s);
        }
        // The look past the plant's edge, once a row is taken: up until the
        // camera sees a pitch past it, a while there, and back down.
        let pitch = self.row_pitch_m.unwrap_or(0.0);
        match *edge {
            EdgeLook::Pending { outward, climb_m } if acquired && pitch > 0.0 => {
                let taken = self.offset_filtered.unwrap_or(correction_m);
                *edge = if -outward * taken > EDGE_LOOK_MIN_INWARD * pitch {
                    EdgeLook::Looking {
                        climb_m,
                        beyond_m: taken + outward * pitch,
                        from_s: time_s,
                        seen: 0,
                    }
                } else {
                    EdgeLook::Unneeded
                };
            }
            EdgeLook::Looking {
                climb_m, from_s, ..
            } => {
                // The row may leave the view while climbing: not a lost line.
                self.clock_from = Some(time_s);
                let up_s = climb_m / EDGE_CLIMB_M_S;
                if time_s - from_s >= up_s + EDGE_LOOK_S {
                    *edge = EdgeLook::Returning {
                        moved: false,
                        until_s: time_s + up_s,
                    };
                }
            }
            EdgeLook::Returning { moved, until_s } => {
                self.clock_from = Some(time_s);
                if time_s >= until_s {
                    *edge = EdgeLook::Done { moved };
                    // The hold starts again: the look took its time.
                    *acquired_s = Some(time_s);
                }
            }
            _ => {}
        }
        // The search goes on only while no row at all is in view: rows seen
        // but not yet taken for this one (a neighbour's place, a jump) are
        // weighed where the vehicle is, not while it moves along.
        let fresh = |s: f64| time_s - s <= ENTRY_SEARCH_S;
        let hinted = hint.filter(|h| !acquired && fresh(h.seen_s));
        let nothing_seen = !self.seen_s.is_some_and(fresh) && hinted.is_none();
        let dt = crept_s.map_or(0.0, |c| (time_s - c).max(0.0));
        *crept_s = Some(time_s);
        // The waiting point moves across towards a row seen too weakly to
        // be taken (it may lie beside the view, not ahead), else back to the
        // line (once the row is acquired, the correction holds where it is).
        let max = self.cfg.pi.max_correction_m;
        let goal = hinted.map_or(0.0, |h| h.offset_m - correction_m);
        let step = ENTRY_HINT_M_S * dt;
        *toward_m += (goal.clamp(-max, max) - *toward_m).clamp(-step, step);
        // First one sweep across at the entry, then on along the row on the
        // line: searching forward first would carry the vehicle over the
        // row's first panels off the line when the row is beside the view
        // rather than ahead of it, and sweeping across while moving on
        // would take the row out of view as often as into it.
        let sweep_s = sweep_period_s(self.cfg.entry_search_across_m);
        if !acquired && nothing_seen && time_s - since > ENTRY_SEARCH_S {
            let step = dt.min(time_s - since - ENTRY_SEARCH_S);
            let forward = (*searched_s + step - sweep_s).clamp(0.0, step);
            *stop_m += ENTRY_CREEP_M_S * forward;
            *searched_s += step;
        }
        // The hold counts from the row's first sighting; without one, from
        // the end of the sweep across.
        let hold_from = acquired_s.unwrap_or(since + ENTRY_SEARCH_S + sweep_s);
        if looked && time_s - hold_from >= self.cfg.entry_hold_s {
            let edge = *edge;
            self.entry = Entry::Released {
                timed_out: true,
                edge,
            };
        }
    }

    /// Where across the line the entry search puts the vehicle after
    /// `searched_s` of it, metres right of the correction: during the one
    /// sweep across, and never once the row is acquired (the correction
    /// then says where the row is).
    fn search_across_m(&self, searched_s: f64) -> f64 {
        let a = self.cfg.entry_search_across_m;
        if self.offset_filtered.is_some() || searched_s >= sweep_period_s(a) {
            0.0
        } else {
            sweep_across(searched_s, a)
        }
    }

    /// Whether the entry has been let through, and how (see [`Entry`]).
    pub fn entry(&self) -> Entry {
        self.entry
    }

    /// The along-track position of `ne` (autopilot frame) from the row's
    /// entry, metres (negative before it).
    pub fn along_m(&self, ne: [f64; 2]) -> f64 {
        self.line.along_of(ne)
    }

    /// Lateral correction in force, metres, positive to the right of the
    /// flight direction.
    pub fn correction_m(&self) -> f64 {
        self.lateral.output()
    }

    /// Latest vision estimate of the vehicle's distance from the TRUE row
    /// centre line, positive right of the flight direction; `None` before
    /// the first accepted sighting and while the line is lost.
    pub fn cross_track_m(&self) -> Option<f64> {
        self.cross_track.filter(|_| !self.line_lost)
    }

    /// The yaw set-point in force minus the latest observed row direction,
    /// degrees (the vehicle tracks its yaw set-point, so this is the
    /// vehicle's heading error to the row); `None` as for
    /// [`Self::cross_track_m`].
    pub fn heading_error_deg(&self) -> Option<f64> {
        let dir = self.last_direction.filter(|_| !self.line_lost)?;
        let yaw = match self.heading_filtered {
            Some(h) if self.cfg.heading_from_vision => {
                let lim = self.cfg.max_heading_offset_deg.to_radians();
                self.line.course_rad + wrap_pi(h - self.line.course_rad).clamp(-lim, lim)
            }
            _ => self.line.course_rad,
        };
        Some(wrap_pi(yaw - dir).to_degrees())
    }

    pub fn line_lost(&self) -> bool {
        self.line_lost
    }

    pub fn compensator(&self) -> CompensatorState {
        self.lateral.state()
    }

    /// The true row's lateral displacement from the map row line (right of
    /// the flight direction positive), metres, at the vehicle's along-track
    /// position, from the latest accepted sighting: input to the plant-level
    /// map fit. It is in the autopilot's frame, so it includes the GNSS
    /// bias across the row.
    pub fn observed_offset_m(&self) -> Option<f64> {
        self.observed_offset
    }

    /// Length of the row line, entry to exit, metres.
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// Flight direction along the map row, radians from North clockwise.
    pub fn course_rad(&self) -> f64 {
        self.line.course_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: f64 = 0.95;

    /// A sighting of the line through `a` with direction `psi` from a
    /// vehicle truly at `v`.
    fn sighting(v: [f64; 2], a: [f64; 2], psi: f64) -> RowSighting {
        let u = [psi.cos(), psi.sin()];
        let s = (v[0] - a[0]) * u[0] + (v[1] - a[1]) * u[1];
        let nearest = [a[0] + s * u[0] - v[0], a[1] + s * u[1] - v[1]];
        RowSighting {
            right_m: -nearest[0] * u[1] + nearest[1] * u[0],
            direction_rad: psi,
            nearest_ne: nearest,
        }
    }

    struct Xorshift(u64);
    impl Xorshift {
        fn noise(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    struct Trace {
        /// (time, true cross-track to the true row, along, finished)
        samples: Vec<(f64, f64, f64, bool)>,
        carrot_ahead: bool,
        finished_at: Option<f64>,
        rejected: usize,
        final_correction: f64,
    }

    /// Map row from (0, 0), heading 30 degrees, `length` m; the true row 3 m
    /// to its right; GNSS bias 1 m (estimate = truth + bias). A first-order
    /// position loop (x' = K (r - x) on the estimate), a 15 fps camera with
    /// 0.1 s latency and +-5 cm uniform noise, set-points at 20 Hz.
    fn fly(cfg: &GuidanceConfig, length: f64, bias: [f64; 2]) -> Trace {
        fly_from(cfg, length, bias, 10.0)
    }

    /// [`fly`] with a run-in of `run_in` metres.
    fn fly_from(cfg: &GuidanceConfig, length: f64, bias: [f64; 2], run_in: f64) -> Trace {
        fly_case(cfg, length, bias, run_in, f64::NEG_INFINITY)
    }

    /// What the camera sees ahead of the vehicle, metres.
    const VIEW_AHEAD_M: f64 = 4.0;

    /// [`fly_from`] with the true row starting `row_start` metres along the
    /// map row: no sighting before the camera sees that far.
    fn fly_case(
        cfg: &GuidanceConfig,
        length: f64,
        bias: [f64; 2],
        run_in: f64,
        row_start: f64,
    ) -> Trace {
        let view = View {
            row_start,
            across: f64::INFINITY,
            edge: 0.0,
        };
        fly_seen(cfg, length, bias, run_in, view)
    }

    /// What the camera of [`fly_seen`] sees.
    #[derive(Clone, Copy)]
    struct View {
        /// The true row starts this far along the map row: no sighting
        /// before the camera sees that far ([`VIEW_AHEAD_M`]).
        row_start: f64,
        /// A row is seen within this distance either side of the vehicle ...
        across: f64,
        /// ... and, half cut by the image's edge, this much further at
        /// [`EDGE_CONFIDENCE`].
        edge: f64,
    }

    /// The detector's confidence in a row cut by the image's edge.
    const EDGE_CONFIDENCE: f64 = 0.35;

    /// [`fly_case`] with a camera that sees what `view` says.
    fn fly_seen(
        cfg: &GuidanceConfig,
        length: f64,
        bias: [f64; 2],
        run_in: f64,
        view: View,
    ) -> Trace {
        let View {
            row_start,
            across: view_across,
            edge,
        } = view;
        let psi = 30f64.to_radians();
        let (u, r) = ([psi.cos(), psi.sin()], [-psi.sin(), psi.cos()]);
        let exit = [u[0] * length, u[1] * length];
        let true_a = [3.0 * r[0], 3.0 * r[1]];
        let (run_out, speed) = (10.0, 3.0);
        let mut g = RowGuidance::new(cfg, [0.0, 0.0], exit, -16.0, speed, run_in, run_out, 0.0);
        let mut est = [-run_in * u[0], -run_in * u[1]];
        let mut sp = est;
        let (h, mut t) = (0.005, 0.0);
        let (mut next_frame, mut next_sp) = (0.0, 0.0);
        let mut queue: Vec<(f64, f64, [f64; 2], RowSighting, f64)> = Vec::new();
        let mut rng = Xorshift(0x2545f4914f6cdd1d);
        let mut trace = Trace {
            samples: Vec::new(),
            carrot_ahead: true,
            finished_at: None,
            rejected: 0,
            final_correction: 0.0,
        };
        while t < 200.0 && trace.finished_at.is_none() {
            let truth = [est[0] - bias[0], est[1] - bias[1]];
            let across = (truth[0] - true_a[0]) * r[0] + (truth[1] - true_a[1]) * r[1];
            let in_view = truth[0] * u[0] + truth[1] * u[1] + VIEW_AHEAD_M >= row_start
                && across.abs() <= view_across + edge;
            let confidence = if across.abs() <= view_across {
                0.9
            } else {
                EDGE_CONFIDENCE
            };
            if t >= next_frame - 1e-9 && in_view {
                let mut s = sighting(truth, true_a, psi);
                let n = 0.05 * rng.noise();
                s.nearest_ne = [s.nearest_ne[0] + n * r[0], s.nearest_ne[1] + n * r[1]];
                s.right_m += n;
                queue.push((t + 0.1, t, est, s, confidence));
                next_frame += 1.0 / 15.0;
            }
            while !queue.is_empty() && queue[0].0 <= t + 1e-9 {
                let (_, tf, e, s, confidence) = queue.remove(0);
                if g.on_sighting(tf, e, &s, confidence) != SightingUse::Accepted {
                    trace.rejected += 1;
                }
            }
            if t >= next_sp - 1e-9 {
                let out = g.setpoint(t, est);
                sp = out.ne;
                if out.carrot_along_m <= out.along_m
                    && out.carrot_along_m < length + run_out
                    && !out.waiting_at_entry
                {
                    trace.carrot_ahead = false;
                }
                if out.finished {
                    trace.finished_at = Some(t);
                }
                let xt = (truth[0] - true_a[0]) * r[0] + (truth[1] - true_a[1]) * r[1];
                trace.samples.push((t, xt, out.along_m, out.finished));
                next_sp += 0.05;
            }
            est = [
                est[0] + K * (sp[0] - est[0]) * h,
                est[1] + K * (sp[1] - est[1]) * h,
            ];
            t += h;
        }
        trace.final_correction = g.correction_m();
        trace
    }

    #[test]
    fn closed_loop_settles_on_the_true_row() {
        let bias = [0.0, 1.0];
        let trace = fly(&GuidanceConfig::default(), 150.0, bias);
        let settle = 12.0;
        let worst_after = trace
            .samples
            .iter()
            .filter(|s| s.0 > settle)
            .map(|s| s.1.abs())
            .fold(0.0, f64::max);
        let time_in_10cm = trace
            .samples
            .iter()
            .filter(|s| s.1.abs() > 0.1)
            .map(|s| s.0)
            .fold(0.0, f64::max);
        eprintln!(
            "row: |true cross-track| after {settle} s <= {worst_after:.3} m, within 10 cm from \
             {time_in_10cm:.1} s, correction {:.3} m, finished at {:?} s",
            trace.final_correction, trace.finished_at
        );
        assert!(
            worst_after < 0.1,
            "|true cross-track| after {settle} s: {worst_after:.3} m (within 10 cm from {time_in_10cm:.1} s)"
        );
        // Steady state: the correction is the map offset plus the GNSS bias
        // across the row (3 m + 1 m * cos 30 deg).
        let expect = 3.0 + bias[1] * 30f64.to_radians().cos();
        assert!(
            (trace.final_correction - expect).abs() < 0.1,
            "correction {} vs {expect}",
            trace.final_correction
        );
        assert!(trace.carrot_ahead, "the carrot fell behind the vehicle");
        let done = trace.finished_at.expect("finished");
        let last = trace.samples.last().unwrap();
        assert!(last.3 && last.2 >= 150.0 + 10.0 - FINISH_TOLERANCE_M);
        // ~170 m at ~2.85 m/s (first-order loop on a 3 m carrot).
        assert!(done > 50.0 && done < 75.0, "finished at {done}");
        assert_eq!(trace.rejected, 0);
        // No finish before the exit + run-out.
        assert!(trace.samples.iter().all(|s| !s.3 || s.2 >= 159.5));
    }

    fn steady_row() -> (RowGuidance, f64) {
        steady_row_with(&GuidanceConfig::default())
    }

    fn steady_row_with(cfg: &GuidanceConfig) -> (RowGuidance, f64) {
        let mut g = RowGuidance::new(cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0);
        // The true row 2 m east of the map row (to the right going north),
        // the vehicle on the map row.
        let mut t = 0.0;
        for k in 0..60 {
            t = k as f64 / 15.0;
            let v = [3.0 * t, 0.0];
            let s = sighting(v, [0.0, 2.0], 0.0);
            assert_eq!(g.on_sighting(t, v, &s, 0.9), SightingUse::Accepted);
            g.setpoint(t, v);
        }
        (g, t)
    }

    #[test]
    fn line_lost_clock_starts_at_the_entry() {
        let cfg = GuidanceConfig::default();
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 10.0, 5.0, 0.0);
        for k in 0..60 {
            assert!(!g.setpoint(k as f64 * 0.05, [-8.0, 0.0]).line_lost);
        }
        assert!(!g.setpoint(3.0, [0.5, 0.0]).line_lost);
        assert!(
            !g.setpoint(3.0 + cfg.line_lost_s - 0.01, [3.0, 0.0])
                .line_lost
        );
        assert!(
            g.setpoint(3.0 + cfg.line_lost_s + 0.01, [3.0, 0.0])
                .line_lost
        );
    }

    #[test]
    fn line_lost_freezes_and_is_found_again() {
        for law in [Law::Kalman, Law::Pi] {
            line_lost_case(law);
        }
    }

    fn line_lost_case(law: Law) {
        let cfg = GuidanceConfig {
            law,
            ..GuidanceConfig::default()
        };
        let (mut g, t0) = steady_row_with(&cfg);
        assert!(!g.line_lost());
        assert!((g.cross_track_m().unwrap() + 2.0).abs() < 1e-9);
        assert!((g.observed_offset_m().unwrap() - 2.0).abs() < 1e-9);
        let c = g.correction_m();
        let i = g.compensator().i_m;
        assert!(c > 0.5, "the correction moves towards the true row: {c}");
        // No sighting: still tracking until line_lost_s has passed.
        let sp = g.setpoint(t0 + cfg.line_lost_s - 0.05, [3.0 * t0, 0.0]);
        assert!(!sp.line_lost);
        let sp = g.setpoint(t0 + cfg.line_lost_s + 0.05, [3.0 * t0, 0.0]);
        assert!(sp.line_lost && g.line_lost());
        assert!(g.compensator().frozen);
        assert!(g.cross_track_m().is_none());
        for k in 0..40 {
            let sp = g.setpoint(t0 + 1.1 + k as f64 * 0.05, [3.0 * t0, 0.0]);
            assert_eq!(sp.correction_m, c);
            assert!((sp.ne[1] - c).abs() < 1e-12, "set-point on the held line");
        }
        assert_eq!(g.compensator().i_m, i);
        // A low-confidence detection does not bring it back.
        let t1 = t0 + 3.5;
        let v = [3.0 * t1, 0.0];
        let s = sighting(v, [0.0, 2.0], 0.0);
        assert!(matches!(
            g.on_sighting(t1, v, &s, 0.1),
            SightingUse::Rejected(RejectReason::LowConfidence { .. })
        ));
        assert!(g.line_lost());
        // The next accepted one does; the PI without integrating across
        // the gap.
        assert_eq!(g.on_sighting(t1, v, &s, 0.9), SightingUse::Accepted);
        assert!(!g.line_lost() && !g.compensator().frozen);
        if law == Law::Pi {
            assert_eq!(g.compensator().i_m, i);
        }
    }

    #[test]
    fn neighbour_row_and_cross_lines_are_rejected() {
        let (mut g, t0) = steady_row();
        let c = g.correction_m();
        let t = t0 + 1.0 / 15.0;
        let v = [3.0 * t, 0.0];
        // The neighbouring row, 7.5 m further right.
        let s = sighting(v, [0.0, 9.5], 0.0);
        match g.on_sighting(t, v, &s, 0.95) {
            SightingUse::Rejected(RejectReason::Jump { jump_m }) => {
                assert!((jump_m - 7.5).abs() < 0.1, "jump {jump_m}")
            }
            other => panic!("neighbour row {other:?}"),
        }
        // A line across the row (a road).
        let s = sighting(v, [0.0, 2.0], 40f64.to_radians());
        assert!(matches!(
            g.on_sighting(t, v, &s, 0.95),
            SightingUse::Rejected(RejectReason::WrongDirection { .. })
        ));
        let nan = RowSighting {
            right_m: f64::NAN,
            ..sighting(v, [0.0, 2.0], 0.0)
        };
        assert_eq!(
            g.on_sighting(t, v, &nan, 0.9),
            SightingUse::Rejected(RejectReason::NotFinite)
        );
        assert_eq!(g.correction_m(), c);
        // The same row flown the other way (direction 180 deg off) is
        // still the row: a line has no sense.
        let s = sighting(v, [0.0, 2.0], std::f64::consts::PI);
        assert_eq!(g.on_sighting(t, v, &s, 0.9), SightingUse::Accepted);
    }

    #[test]
    fn the_row_chosen_is_the_one_nearest_where_it_is_expected_not_the_nadir() {
        // Flying north along the map row at east 0, the row expected 2 m
        // east of it (carried from the rows before). The vehicle is pushed
        // to east 7: the neighbour at east 10 is nearer its nadir than the
        // planned row at east 2.5.
        let cfg = GuidanceConfig::default();
        let g = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 2.0)
            .with_row_pitch(7.5);
        let x = g.expected();
        assert!(!x.acquired());
        assert_eq!(x.offset_m(), 2.0);
        let v = [10.0, 7.0];
        let candidates = [
            (sighting(v, [0.0, 10.0], 0.0), 0.9),
            // Nearer the expected offset, but too faint or across the row.
            (sighting(v, [0.0, 2.1], 0.0), 0.2),
            (sighting(v, [0.0, 2.0], 30f64.to_radians()), 0.9),
            (sighting(v, [0.0, 2.5], 0.0), 0.8),
            (sighting(v, [0.0, -5.0], 0.0), 0.9),
        ];
        assert_eq!(x.choose(v, &candidates), Some(3));
        assert_eq!(x.choose(v, &candidates[..3]), Some(0));
        assert_eq!(x.choose(v, &candidates[1..3]), None);
        let mut g = g;
        assert_eq!(
            g.on_sighting(0.0, v, &candidates[3].0, 0.8),
            SightingUse::Accepted
        );
        // Acquired: the expectation is now the row seen.
        let x = g.expected();
        assert!(x.acquired());
        assert!((x.offset_m() - 2.5).abs() < 1e-9, "{}", x.offset_m());
        assert!((g.correction_m() - 2.5).abs() < 1e-9);
    }

    #[test]
    fn the_plants_edge_tells_the_row_from_its_neighbour() {
        // Flying north along the map row at east 0, the plant's first row:
        // the others lie west of it, 7.5 m apart. The map is off by half
        // the pitch: the planned row is 3.8 m east, its neighbour 3.7 m west,
        // nearer the map row.
        let cfg = GuidanceConfig::default();
        let v = [10.0, 0.0];
        let candidates = [
            (sighting(v, [0.0, -3.7], 0.0), 0.9),
            (sighting(v, [0.0, 3.8], 0.0), 0.9),
        ];
        let row = || {
            RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0)
                .with_row_pitch(7.5)
        };
        // Flying north, right is east: the other rows are to the left.
        let edge = RowPattern::new(&[-7.5, -15.0, -22.5]).unwrap();
        assert_eq!(
            row().expected().choose(v, &candidates),
            Some(0),
            "position alone"
        );
        let x = row().with_row_pattern(edge).expected();
        assert_eq!(x.choose(v, &candidates), Some(1), "the edge tells");
        // A row inside the plant, rows on both sides: nothing tells, the
        // nearest is taken as before.
        let inner = RowPattern::new(&[-7.5, 7.5, -15.0, 15.0]).unwrap();
        let x = row().with_row_pattern(inner).expected();
        assert_eq!(x.choose(v, &candidates), Some(0));
        // One line in view: nothing to weigh it against.
        let x = row().with_row_pattern(edge).expected();
        assert_eq!(x.choose(v, &candidates[..1]), Some(0));
        // A line far beyond what the pattern knows says nothing.
        let far = [
            (sighting(v, [0.0, -3.7], 0.0), 0.9),
            (sighting(v, [0.0, 40.0], 0.0), 0.9),
        ];
        assert_eq!(x.choose(v, &far), Some(0));
        // Once acquired, the expectation alone decides.
        let mut g = row().with_row_pattern(edge);
        assert_eq!(
            g.on_sighting(0.0, v, &candidates[1].0, 0.9),
            SightingUse::Rejected(RejectReason::NearerNeighbour { miss_m: 3.8 })
        );
        assert_eq!(
            g.on_sighting(1.5, v, &candidates[1].0, 0.9),
            SightingUse::Accepted
        );
        assert_eq!(g.expected().choose(v, &candidates), Some(1));
        assert!(RowPattern::new(&[]).is_none() && RowPattern::new(&[f64::NAN, 0.0]).is_none());
    }

    #[test]
    fn acquisition_waits_on_a_line_nearer_a_neighbours_place() {
        // The map row at east 0, nothing carried; rows 7.5 m apart. A line
        // 4.3 m east is nearer where the next row should be than this one.
        let cfg = GuidanceConfig::default();
        let v = [10.0, 0.5];
        let far = sighting(v, [0.0, 4.3], 0.0);
        let near = sighting(v, [0.0, -3.3], 0.0);
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0)
            .with_row_pitch(7.5);
        match g.on_sighting(0.0, v, &far, 0.9) {
            SightingUse::Rejected(RejectReason::NearerNeighbour { miss_m }) => {
                assert!((miss_m - 4.3).abs() < 1e-9, "{miss_m}")
            }
            other => panic!("{other:?}"),
        }
        assert!(!g.expected().acquired());
        assert_eq!(g.correction_m(), 0.0);
        let mut alone = g.clone();
        assert_eq!(g.on_sighting(0.1, v, &near, 0.9), SightingUse::Accepted);
        assert!((g.correction_m() + 3.3).abs() < 1e-9);
        // Alone in view for FAR_ACQUIRE_S, it is taken: the map may be off
        // by more than half the pitch.
        assert!(matches!(
            alone.on_sighting(0.9, v, &far, 0.9),
            SightingUse::Rejected(RejectReason::NearerNeighbour { .. })
        ));
        assert_eq!(alone.on_sighting(1.0, v, &far, 0.9), SightingUse::Accepted);
        assert!((alone.correction_m() - 4.3).abs() < 1e-9);
        // A lone row (no pitch known) takes the first line it sees.
        let mut lone = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0);
        assert_eq!(lone.on_sighting(0.0, v, &far, 0.9), SightingUse::Accepted);
        // A pitch that is no distance is no gate.
        let lone = lone.with_row_pitch(f64::NAN);
        assert_eq!(lone.row_pitch_m, None);
    }

    #[test]
    fn carrot_yaw_and_finish() {
        let mut cfg = GuidanceConfig::default();
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [0.0, 50.0], -15.0, 3.0, 5.0, 8.0, 1.5);
        // Flying east; right is south. The carried-over correction is used.
        let sp = g.setpoint(0.0, [0.0, -20.0]);
        assert_eq!(sp.carrot_along_m, -5.0, "clamped to entry - run_in");
        assert!((sp.ne[0] + 1.5).abs() < 1e-12 && (sp.ne[1] + 5.0).abs() < 1e-12);
        assert!((sp.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(sp.down_m, -15.0);
        let sp = g.setpoint(0.1, [0.0, 20.0]);
        assert!((sp.carrot_along_m - 23.0).abs() < 1e-12, "3 m ahead");
        assert!((sp.velocity_ne[1] - 3.0).abs() < 1e-12);
        let sp = g.setpoint(0.2, [0.0, 57.4]);
        assert_eq!(sp.carrot_along_m, 58.0);
        assert!(!sp.finished && sp.velocity_ne[1] < 1.0);
        let sp = g.setpoint(0.3, [0.0, 57.6]);
        assert!(sp.finished);
        // Heading from vision: the yaw set-point follows the observed
        // direction (2 degrees off the map's), filtered.
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [0.0, 50.0], -15.0, 3.0, 5.0, 8.0, 0.0);
        let dir = std::f64::consts::FRAC_PI_2 + 2f64.to_radians();
        for k in 0..150 {
            let t = k as f64 / 15.0;
            let v = [0.0, 3.0 * t];
            g.on_sighting(t, v, &sighting(v, [0.0, 0.0], dir), 0.9);
        }
        let sp = g.setpoint(10.0, [0.0, 30.0]);
        assert!(
            (sp.yaw_rad - dir).abs() < 0.01f64.to_radians(),
            "yaw {}",
            sp.yaw_rad.to_degrees()
        );
        assert!(g.heading_error_deg().unwrap().abs() < 0.01);
        cfg.heading_from_vision = false;
        let mut g2 = RowGuidance::new(&cfg, [0.0, 0.0], [0.0, 50.0], -15.0, 3.0, 5.0, 8.0, 0.0);
        g2.on_sighting(0.0, [0.0, 0.0], &sighting([0.0, 0.0], [0.0, 0.0], dir), 0.9);
        assert!((g2.setpoint(0.0, [0.0, 0.0]).yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((g2.heading_error_deg().unwrap() + 2.0).abs() < 1e-9);
    }

    /// A 200 s row flown north at 3 m/s, the true row 1 m east of the map
    /// row. The autopilot's estimate is the SITL's (docs/sim.md): GNSS
    /// fixes at 10 Hz with a Gauss-Markov bias (`sigma`, `tau`) across the
    /// row and 0.3 m white noise, through the complementary filter
    /// (k1 0.7, k2 0.25); the autopilot a first-order loop `x' = K (r - x)`
    /// on that estimate. A 15 fps camera sees the true row with 5 cm noise,
    /// each frame delivered 0.15 s after its exposure with the estimate of
    /// that time; set-points at 20 Hz. Returns the RMS of the true
    /// cross-track after the first 20 s.
    fn drift_case(law: Law, sigma: f64, tau: f64, seed: u64) -> f64 {
        use crate::guidance::drift::tests::Normal;
        let cfg = GuidanceConfig {
            law,
            ..GuidanceConfig::default()
        };
        let (speed, length, o) = (3.0, 600.0, 1.0);
        let mut g = RowGuidance::new(
            &cfg,
            [0.0, 0.0],
            [length, 0.0],
            -15.0,
            speed,
            10.0,
            5.0,
            0.0,
        );
        let mut n = Normal::new(seed);
        let (k1, k2, fix_dt) = (0.7, 0.25, 0.1);
        let mut bias = sigma * n.next();
        let (mut e, mut ve) = (bias, 0.0);
        let mut y = [-10.0, 0.0];
        let mut sp = y;
        let (h, mut t) = (0.004, 0.0);
        let (mut next_fix, mut next_frame, mut next_sp) = (0.0, 0.0, 0.0);
        let mut queue: std::collections::VecDeque<(f64, f64, [f64; 2], RowSighting)> =
            Default::default();
        let (mut sum, mut count) = (0.0, 0);
        while t < 200.0 {
            if t >= next_fix - 1e-9 {
                let a = (-fix_dt / tau).exp();
                bias = a * bias + sigma * (1.0 - a * a).sqrt() * n.next();
                let innovation = bias + 0.3 * n.next() - e;
                e += k1 * fix_dt * innovation;
                ve += k2 * fix_dt * innovation;
                next_fix += fix_dt;
            }
            let est = [y[0], y[1] + e];
            if t >= next_frame - 1e-9 {
                let mut s = sighting(y, [0.0, o], 0.0);
                let noise = 0.05 * n.next();
                s.nearest_ne[1] += noise;
                s.right_m += noise;
                queue.push_back((t + 0.15, t, est, s));
                next_frame += 1.0 / 15.0;
            }
            while queue.front().is_some_and(|f| f.0 <= t + 1e-9) {
                let (_, tf, ef, s) = queue.pop_front().unwrap();
                g.on_sighting(tf, ef, &s, 0.9);
            }
            if t >= next_sp - 1e-9 {
                sp = g.setpoint(t, est).ne;
                next_sp += 0.05;
            }
            y = [
                y[0] + K * (sp[0] - est[0]) * h,
                y[1] + K * (sp[1] - est[1]) * h,
            ];
            e += ve * h;
            if t > 20.0 {
                sum += (y[1] - o).powi(2);
                count += 1;
            }
            t += h;
        }
        (sum / count as f64).sqrt()
    }

    #[test]
    fn the_vehicle_waits_at_the_entry_until_it_is_on_the_corrected_line() {
        // A run-in too short to remove the map's 3 m error flying through.
        let bias = [0.0, 1.0];
        let worst_on_row = |cfg: &GuidanceConfig| {
            let trace = fly_from(cfg, 60.0, bias, 2.0);
            assert!(trace.finished_at.is_some(), "the row was never finished");
            trace
                .samples
                .iter()
                .filter(|s| s.2 >= 0.0)
                .map(|s| s.1.abs())
                .fold(0.0f64, f64::max)
        };
        let waits = worst_on_row(&GuidanceConfig::default());
        let through = worst_on_row(&GuidanceConfig {
            entry_hold_s: 0.0,
            ..GuidanceConfig::default()
        });
        eprintln!(
            "worst cross-track past the entry: waiting {waits:.3} m, flying through {through:.3} m"
        );
        assert!(
            waits < 0.4,
            "waiting at the entry: {waits:.3} m off the row"
        );
        assert!(through > 1.0, "flying through: {through:.3} m off the row");
    }

    #[test]
    fn the_vehicle_searches_forward_for_a_row_that_starts_past_the_maps_entry() {
        // The map's entry 7 m before the true row's start: 3 m more than
        // the camera sees ahead from where the vehicle waits.
        let bias = [0.0, 1.0];
        let row_start = 7.0;
        let trace = fly_case(&GuidanceConfig::default(), 60.0, bias, 2.0, row_start);
        assert!(trace.finished_at.is_some(), "the row was never finished");
        let over_row: Vec<f64> = (trace.samples.iter())
            .filter(|s| s.2 >= row_start)
            .map(|s| s.1.abs())
            .collect();
        let worst = over_row.iter().copied().fold(0.0f64, f64::max);
        let waited = (trace.samples.iter())
            .filter(|s| s.2 > 0.0 && s.2 < row_start)
            .count() as f64
            * 0.05;
        eprintln!("worst cross-track over the row {worst:.3} m, {waited:.1} s before it");
        assert!(!over_row.is_empty());
        assert!(worst < 0.4, "{worst:.3} m off the row over it");
    }

    #[test]
    fn the_search_sweeps_across_for_a_row_beside_the_cameras_view() {
        assert_eq!(sweep_across(0.0, 3.0), 0.0);
        assert!((sweep_across(1.5, 3.0) - 3.0).abs() < 1e-9);
        assert!((sweep_across(4.5, 3.0) + 3.0).abs() < 1e-9);
        assert!(sweep_across(6.0, 3.0).abs() < 1e-9);
        assert_eq!(sweep_across(5.0, 0.0), 0.0);
        // The true row 3.9 m right of the vehicle flying the map line, the
        // camera seeing 3 m either side: out of view at the entry.
        let bias = [0.0, 1.0];
        let worst_over_row = |cfg: &GuidanceConfig| {
            let view = View {
                row_start: 0.0,
                across: 3.0,
                edge: 0.0,
            };
            let trace = fly_seen(cfg, 60.0, bias, 2.0, view);
            assert!(trace.finished_at.is_some(), "the row was never finished");
            (trace.samples.iter())
                .filter(|s| s.2 >= 0.0)
                .map(|s| s.1.abs())
                .fold(0.0f64, f64::max)
        };
        let searched = worst_over_row(&GuidanceConfig {
            entry_search_across_m: 3.0,
            ..GuidanceConfig::default()
        });
        let along_only = worst_over_row(&GuidanceConfig::default());
        eprintln!(
            "worst over the row: searching across {searched:.3} m, along only {along_only:.3} m"
        );
        assert!(
            searched < 0.5,
            "searching across: {searched:.3} m off the row"
        );
        assert!(
            along_only > 3.0,
            "along only: {along_only:.3} m off the row"
        );
    }

    #[test]
    fn a_row_seen_weakly_at_the_views_edge_draws_the_vehicle_over_it() {
        // The true row 3.9 m right of the vehicle on the map line; the
        // camera sees it sure within 3 m either side and, half cut by the
        // image's edge, weakly out to 4.5 m.
        let bias = [0.0, 1.0];
        let fly = |edge: f64| {
            let view = View {
                row_start: 0.0,
                across: 3.0,
                edge,
            };
            let trace = fly_seen(&GuidanceConfig::default(), 60.0, bias, 2.0, view);
            assert!(trace.finished_at.is_some(), "the row was never finished");
            (trace.samples.iter())
                .filter(|s| s.2 >= 0.0)
                .map(|s| s.1.abs())
                .fold(0.0f64, f64::max)
        };
        let (hinted, unseen) = (fly(1.5), fly(0.0));
        eprintln!("worst over the row: with the edge seen {hinted:.3} m, unseen {unseen:.3} m");
        assert!(
            hinted < 0.5,
            "with the edge seen: {hinted:.3} m off the row"
        );
        assert!(unseen > 3.0, "unseen: {unseen:.3} m off the row");
    }

    #[test]
    fn a_hint_moves_the_wait_across_but_never_acquires() {
        let cfg = GuidanceConfig::default();
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
        let v = [-0.5, 0.0];
        assert!(g.setpoint(1.0, v).waiting_at_entry);
        let weak = sighting(v, [0.0, 4.0], 0.0);
        let mut last = g.setpoint(1.0, v);
        for k in 0..=30 {
            let t = 1.1 + 0.1 * k as f64;
            assert!(matches!(
                g.on_sighting(t, v, &weak, 0.3),
                SightingUse::Rejected(RejectReason::LowConfidence { .. })
            ));
            last = g.setpoint(t, v);
        }
        assert!(last.waiting_at_entry && g.observed_offset_m().is_none());
        assert!(
            (last.ne[1] - (4.0f64).min(ENTRY_HINT_M_S * 3.0)).abs() < 0.15,
            "the wait moved across to {:?}",
            last.ne
        );
        assert!(
            (last.carrot_along_m + ENTRY_WAIT_BEFORE_M).abs() < 1e-9,
            "no search along while a hint is seen: {}",
            last.carrot_along_m
        );
        // Too weak, or the wrong way: no hint.
        let mut g2 = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
        g2.setpoint(1.0, v);
        let cross = sighting(v, [0.0, 4.0], 1.0);
        for k in 0..=20 {
            let t = 1.1 + 0.1 * k as f64;
            g2.on_sighting(t, v, &weak, HINT_MIN_CONFIDENCE - 0.01);
            g2.on_sighting(t, v, &cross, 0.3);
            assert!(g2.setpoint(t, v).ne[1].abs() < 1e-9);
        }
        // Seen no more: back to the line.
        let back = g.setpoint(4.1 + ENTRY_SEARCH_S + 4.0, v);
        assert!(back.ne[1].abs() < 1e-9, "{:?}", back.ne);
        // Taken once sure: the correction jumps there, the waiting point
        // does not; it goes to the row at its pace.
        let sure = sighting(v, [0.0, 4.0], 0.0);
        assert_eq!(g.on_sighting(9.2, v, &sure, 0.9), SightingUse::Accepted);
        let on = g.setpoint(9.25, v);
        assert!((on.correction_m - 4.0).abs() < 0.1, "{on:?}");
        assert!(on.ne[1].abs() < 0.5, "the waiting point jumped: {on:?}");
        let mut t = 9.25;
        while t < 16.0 {
            t += 0.1;
            g.on_sighting(t, v, &sure, 0.9);
            g.setpoint(t, v);
        }
        let there = g.setpoint(t, v);
        assert!((there.ne[1] - there.correction_m).abs() < 1e-6, "{there:?}");
    }

    /// The flight's first row at the plant's edge, the other rows `pitch`
    /// apart to its right, and a camera seeing `view` m either side at the
    /// row's height (16 m, more when higher): the vehicle flies the map line
    /// north from (0, 0), the planned (edge) row lies `edge_at` m right of
    /// it. Each frame the vision side chooses among the rows in view as the
    /// agent does ([`ExpectedRow::choose`]). Returns the median cross-track
    /// to the planned row over the row and the entry's edge look.
    fn fly_edge(edge_at: f64, pitch: f64, view: f64, look: bool) -> (f64, EdgeLook) {
        let cfg = GuidanceConfig::default();
        let length = 60.0;
        let pattern = RowPattern::new(&[pitch, 2.0 * pitch]).expect("a pattern");
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [length, 0.0], -16.0, 3.0, 5.0, 5.0, 0.0)
            .with_row_pitch(pitch)
            .with_row_pattern(pattern);
        let per_m = view / 16.0;
        if look {
            g = g.with_edge_look(edge_look_climb_m(pitch, 16.0, per_m));
        }
        let rows = [edge_at, edge_at + pitch, edge_at + 2.0 * pitch];
        let (mut v, mut sp) = ([-5.0, 0.0], [-5.0, 0.0]);
        let (mut height, mut height_sp) = (16.0, 16.0);
        let mut highest: f64 = 16.0;
        let (h, mut t, mut next_frame, mut next_sp) = (0.005, 0.0, 0.0, 0.0);
        let mut over_row = Vec::new();
        let mut edge = g.edge_look();
        while t < 120.0 {
            if t >= next_frame - 1e-9 {
                let seen: Vec<(RowSighting, f64)> = (rows.iter())
                    .filter(|&&r| (r - v[1]).abs() <= per_m * height)
                    .map(|&r| (sighting(v, [0.0, r], 0.0), 0.9))
                    .collect();
                if let Some(k) = g.expected().choose(v, &seen) {
                    g.on_sighting(t, v, &seen[k].0, 0.9);
                }
                next_frame += 0.1;
            }
            if t >= next_sp - 1e-9 {
                let out = g.setpoint(t, v);
                sp = out.ne;
                height_sp = -out.down_m;
                edge = g.edge_look();
                assert!(
                    !(out.line_lost && matches!(edge, EdgeLook::Looking { .. })),
                    "line lost during the look at {t:.2} s"
                );
                if (0.0..=length).contains(&out.along_m) && !out.waiting_at_entry {
                    over_row.push((v[1] - edge_at).abs());
                }
                if out.finished {
                    break;
                }
                next_sp += 0.05;
            }
            v = [v[0] + K * (sp[0] - v[0]) * h, v[1] + K * (sp[1] - v[1]) * h];
            // Up and down at the speed the look assumes.
            let dz = EDGE_CLIMB_M_S * h;
            height += (height_sp - height).clamp(-dz, dz);
            highest = highest.max(height);
            t += h;
        }
        over_row.sort_by(f64::total_cmp);
        assert!(!over_row.is_empty(), "the row was never flown");
        // Nothing found: it climbed all the way (a row found stops it early).
        if edge == (EdgeLook::Done { moved: false }) {
            let need = (pitch + 1.5) / per_m;
            assert!(
                highest >= need - 0.5,
                "climbed to {highest:.1} m of {need:.1}"
            );
        }
        assert!(
            (height - 16.0).abs() < 0.5,
            "the row flown at {height:.1} m"
        );
        (over_row[over_row.len() / 2], edge)
    }

    #[test]
    fn the_look_past_the_plants_edge_tells_the_edge_row_from_its_neighbour() {
        // The map line half a pitch from both: the edge row 3.9 m left,
        // its neighbour 3.6 m right, the camera seeing 3.75 m either side.
        let (off, edge) = fly_edge(-3.9, 7.5, 3.75, false);
        assert!(
            off > 7.0,
            "without the look the neighbour is flown: {off:.2} m"
        );
        assert_eq!(edge, EdgeLook::Off);
        let (off, edge) = fly_edge(-3.9, 7.5, 3.75, true);
        assert!(off < 0.2, "with the look: {off:.2} m off the edge row");
        assert_eq!(edge, EdgeLook::Done { moved: true });
        // The row taken is the edge row: nothing past it, flown as taken.
        let (off, edge) = fly_edge(3.6, 7.5, 3.75, true);
        assert!(off < 0.2, "{off:.2} m off the edge row");
        assert_eq!(edge, EdgeLook::Done { moved: false });
        // The row taken lies outwards of the map's edge row, or on it: its
        // neighbour would need a map error larger by more than half a
        // pitch, and no look is made.
        for at in [-2.0, 1.0] {
            let (off, edge) = fly_edge(at, 7.5, 3.75, true);
            assert!(off < 0.2, "{off:.2} m off the edge row");
            assert_eq!(edge, EdgeLook::Unneeded);
        }
        // The map more than a pitch off outwards: the look finds the row
        // past the one taken and follows it; one look only (such an error is
        // taken as unlikely), so the row flown is still one over.
        let (off, edge) = fly_edge(-11.4, 7.5, 3.75, true);
        assert!((off - 7.5).abs() < 0.3, "{off:.2} m off the edge row");
        assert_eq!(edge, EdgeLook::Done { moved: true });
        // Rows on both sides: no look is asked.
        let both = RowPattern::new(&[7.5, -7.5]).expect("a pattern");
        let g = RowGuidance::new(
            &GuidanceConfig::default(),
            [0.0, 0.0],
            [50.0, 0.0],
            -16.0,
            3.0,
            5.0,
            5.0,
            0.0,
        )
        .with_row_pitch(7.5)
        .with_row_pattern(both)
        .with_edge_look(10.0);
        assert_eq!(g.edge_look(), EdgeLook::Off);
        // The climb: what the camera needs to see a pitch away, capped.
        assert!((edge_look_climb_m(7.5, 8.0, 0.5) - 10.0).abs() < 1e-9);
        assert_eq!(edge_look_climb_m(7.5, 30.0, 0.5), 0.0);
        assert_eq!(edge_look_climb_m(100.0, 8.0, 0.5), EDGE_MAX_CLIMB_M);
        assert_eq!(edge_look_climb_m(f64::NAN, 8.0, 0.5), 0.0);
    }

    #[test]
    fn the_search_stands_while_a_row_is_in_view_but_not_yet_taken() {
        let cfg = GuidanceConfig {
            entry_search_across_m: 3.0,
            ..GuidanceConfig::default()
        };
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0)
            .with_row_pitch(7.5);
        let v = [-0.5, 0.0];
        assert!(g.setpoint(1.0, v).waiting_at_entry);
        // A line where the neighbour should be, weighed for FAR_ACQUIRE_S.
        let far = sighting(v, [0.0, 4.3], 0.0);
        for k in 0..9 {
            let t = 1.5 + 0.1 * k as f64;
            assert!(matches!(
                g.on_sighting(t, v, &far, 0.9),
                SightingUse::Rejected(RejectReason::NearerNeighbour { .. })
            ));
            g.setpoint(t, v);
        }
        let stood = g.setpoint(3.0, v);
        assert!(
            (stood.carrot_along_m + ENTRY_WAIT_BEFORE_M).abs() < 1e-9,
            "crept with a row in view: {}",
            stood.carrot_along_m
        );
        assert!(
            stood.ne[1].abs() < 1e-9,
            "swept with a row in view: {:?}",
            stood.ne
        );
        // Nothing in view since: the search goes on (across first).
        let on = g.setpoint(5.0, v);
        assert!(on.ne[1] > 0.5, "no search without a row: {:?}", on.ne);
    }

    #[test]
    fn the_wait_at_the_entry_ends_without_a_row_in_view() {
        let cfg = GuidanceConfig {
            entry_search_across_m: 3.0,
            ..GuidanceConfig::default()
        };
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
        let first = g.setpoint(0.0, [-5.0, 0.0]);
        assert!(first.waiting_at_entry && first.carrot_along_m <= 0.0);
        assert!(
            first.velocity_ne[0] > 0.0,
            "the run-in is flown towards the entry"
        );
        let at = g.setpoint(1.0, [-0.8, 0.0]);
        assert!(at.waiting_at_entry);
        assert!(at.velocity_ne[0] < 0.5, "slows down to wait at the entry");
        // Nothing in view: first a sweep across at the entry ...
        let a = cfg.entry_search_across_m;
        let sweep = sweep_period_s(a);
        let quarter = g.setpoint(1.0 + ENTRY_SEARCH_S + sweep / 4.0, [-0.5, 0.0]);
        assert!(quarter.waiting_at_entry);
        assert!((quarter.ne[1] - a).abs() < 1e-9, "{:?}", quarter.ne);
        assert!((quarter.carrot_along_m + ENTRY_WAIT_BEFORE_M).abs() < 1e-9);
        // ... then on along the row, on the line.
        let t = 1.0 + ENTRY_SEARCH_S + sweep + 2.0;
        let search = g.setpoint(t, [0.8, 0.0]);
        assert!(search.waiting_at_entry);
        assert!(search.ne[1].abs() < 1e-9, "{:?}", search.ne);
        assert!(
            (search.carrot_along_m - (2.0 * ENTRY_CREEP_M_S - ENTRY_WAIT_BEFORE_M)).abs() < 1e-9,
            "the search creeps at {ENTRY_CREEP_M_S} m/s: {}",
            search.carrot_along_m
        );
        let later = g.setpoint(1.0 + ENTRY_SEARCH_S + sweep + cfg.entry_hold_s, [2.0, 0.0]);
        assert!(!later.waiting_at_entry);
        assert_eq!(
            g.entry(),
            Entry::Released {
                timed_out: true,
                edge: EdgeLook::Off
            }
        );
        assert!(
            later.carrot_along_m > 0.5,
            "the row is flown on the correction in force"
        );
        // Past the entry already (a row resumed mid-way): no going back.
        let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
        let mid = g.setpoint(0.0, [20.0, 0.0]);
        assert!(!mid.waiting_at_entry && mid.carrot_along_m > 20.0);
        assert_eq!(
            g.entry(),
            Entry::Released {
                timed_out: false,
                edge: EdgeLook::Off
            }
        );
    }

    #[test]
    fn the_kalman_law_rejects_gnss_drift_the_pi_does_not() {
        let mean =
            |law, sigma, tau| (1..=3).map(|k| drift_case(law, sigma, tau, k)).sum::<f64>() / 3.0;
        let mut worst = (0.0f64, 0.0f64);
        for (sigma, tau) in [
            (0.5, 300.0),
            (1.5, 120.0),
            (1.0, 30.0),
            (3.0, 100.0),
            (3.0, 30.0),
        ] {
            let (kf, pi) = (mean(Law::Kalman, sigma, tau), mean(Law::Pi, sigma, tau));
            let d = 2.0 * sigma * sigma / tau;
            eprintln!(
                "drift sigma {sigma} m, tau {tau} s (2 sigma^2/tau {d:.3} m^2/s): \
                 cross-track RMS Kalman {kf:.3} m, PI {pi:.3} m"
            );
            worst = (worst.0.max(kf), worst.1.max(pi));
        }
        assert!(worst.0 < 0.12, "Kalman law, worst RMS {:.3} m", worst.0);
        assert!(worst.1 > 0.25, "PI law, worst RMS {:.3} m", worst.1);
    }

    #[test]
    fn config_is_flat_and_checked() {
        let c: GuidanceConfig = toml::from_str("kp = 0.5\nlookahead_s = 2.0").unwrap();
        assert_eq!(c.pi.kp, 0.5);
        assert_eq!(c.lookahead_s, 2.0);
        assert_eq!(c.pi.ki, PiConfig::default().ki);
        let err = toml::from_str::<GuidanceConfig>("look_ahead = 2.0").unwrap_err();
        assert!(err.to_string().contains("look_ahead"), "{err}");
        let back: GuidanceConfig =
            toml::from_str(&toml::to_string(&GuidanceConfig::default()).unwrap()).unwrap();
        assert_eq!(back, GuidanceConfig::default());
        let c: GuidanceConfig = toml::from_str("law = \"pi\"\ndrift_sigma_m = 1.0").unwrap();
        assert_eq!((c.law, c.drift.drift_sigma_m), (Law::Pi, 1.0));
        let err = toml::from_str::<GuidanceConfig>("law = \"lqr\"").unwrap_err();
        assert!(err.to_string().contains("lqr"), "{err}");
        GuidanceConfig::default().validate().unwrap();
        let d = GuidanceConfig::default();
        let bad = [
            (
                GuidanceConfig {
                    lookahead_s: 0.0,
                    ..d
                },
                "guidance.lookahead_s",
            ),
            (
                GuidanceConfig {
                    line_lost_s: f64::NAN,
                    ..d
                },
                "guidance.line_lost_s",
            ),
            (
                GuidanceConfig {
                    min_confidence: 1.5,
                    ..d
                },
                "guidance.min_confidence",
            ),
            (
                GuidanceConfig {
                    heading_gain: -1.0,
                    ..d
                },
                "guidance.heading_gain",
            ),
            (
                GuidanceConfig {
                    max_heading_offset_deg: 90.0,
                    ..d
                },
                "guidance.max_heading_offset_deg",
            ),
            (
                GuidanceConfig {
                    max_sighting_jump_m: 0.0,
                    ..d
                },
                "guidance.max_sighting_jump_m",
            ),
            (
                GuidanceConfig {
                    entry_settle_m: 0.0,
                    ..d
                },
                "guidance.entry_settle_m",
            ),
            (
                GuidanceConfig {
                    entry_hold_s: f64::INFINITY,
                    ..d
                },
                "guidance.entry_hold_s",
            ),
            (
                GuidanceConfig {
                    entry_search_across_m: 1e9,
                    ..d
                },
                "guidance.entry_search_across_m",
            ),
            (
                GuidanceConfig {
                    pi: PiConfig { ki: -0.1, ..d.pi },
                    ..d
                },
                "guidance.ki",
            ),
            (
                GuidanceConfig {
                    drift: DriftConfig {
                        drift_tau_s: 0.0,
                        ..d.drift
                    },
                    ..d
                },
                "guidance.drift_tau_s",
            ),
        ];
        for (cfg, field) in bad {
            let msg = cfg.validate().unwrap_err().to_string();
            assert!(msg.contains(field), "{field}: {msg}");
        }
    }
}
