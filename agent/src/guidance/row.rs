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
//!
//! Its parts: [`entry`] (waiting at the row's start, the search, the hint,
//! the look past the plant's edge), [`expected`] (which row in view is
//! this one), [`lateral`] (the correction and its law).

use rowpilot_core::angle::{wrap_half_pi, wrap_pi};
use rowpilot_core::protocol::CompensatorState;

use super::observe::RowSighting;
use super::GuidanceConfig;

mod entry;
mod expected;
mod lateral;

pub use entry::*;
pub use expected::{ExpectedRow, RowPattern};
use lateral::Lateral;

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
    /// Accepted, and the row taken there: it was seen steadily `jump_m`
    /// from where the loop held it, by more than the jump gate, and not at
    /// the held place (the GNSS bias moved it while out of view).
    Moved {
        jump_m: f64,
    },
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
    /// Speed along the flight direction, m/s: the row's speed, ramping to
    /// zero over the last carrot distance before exit + run_out (or the
    /// wait at the entry).
    pub speed_m_s: f64,
    /// Velocity feed-forward, (north, east) m/s: `speed_m_s` along the
    /// flight direction and, across it, the rate at which the row seen
    /// runs away from the line (the row's direction seen against the
    /// line's). The runner may send it or not.
    pub velocity_ne: [f64; 2],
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

/// A row seen beyond the jump gate from where the loop holds it, but
/// nearer that place than any neighbour's, is taken there once it has been
/// seen this long (message time) and [`MOVED_SIGHTINGS`] times, agreeing to
/// [`MOVED_AGREE_M`], with nothing seen at the held place meanwhile. The
/// GNSS bias moves the row in the autopilot's frame while it is out of view
/// (a climb, the move over to the row past the plant's edge, a gap in the
/// panels): a sweep draw traced 2.9 m in the 8 s of such a move. The row
/// itself, steady under the camera, is the row; gated forever, the loop
/// would fly on at the old place, the row out of view at the row's height.
const MOVED_S: f64 = 1.0;

/// See [`MOVED_S`]: a second's frames at the slowest cameras (8 fps).
const MOVED_SIGHTINGS: u32 = 8;

/// See [`MOVED_S`], metres: the detector's spread over a second, and what the
/// bias moves the row by in it.
const MOVED_AGREE_M: f64 = 0.5;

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
    /// The rows flown placed this one ([`Self::with_place_learnt`]).
    place_learnt: bool,
    /// Sightings beyond the jump gate that agree among themselves, with
    /// none at the held place since (see [`MOVED_S`]).
    moved: Option<MovedRow>,
    entry: Entry,
}

/// A row seen steadily away from where the loop holds it (see [`MOVED_S`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct MovedRow {
    /// When the first of the agreeing sightings was seen (message time).
    since_s: f64,
    /// The latest one's offset from the row line, right positive, metres.
    offset_m: f64,
    count: u32,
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
            moved: None,
            seen_s: None,
            pattern: None,
            place_learnt: false,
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
                    run_in_s: 0.0,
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

    /// The row's place comes from the rows flown (a map correction or the
    /// shift carried from the last row), not from the map alone: it is
    /// known to within the GNSS drift since, well under half the pitch, so
    /// a line nearer a neighbour's place is that neighbour and is never
    /// taken for this row, however long it stays alone in view (at a row's
    /// end the row just flown may be the only one the camera sees).
    pub fn with_place_learnt(mut self) -> Self {
        self.place_learnt = true;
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
    /// `climb_m`: how much higher the camera sees a pitch past the row;
    /// `search_climb_m`: how much higher it climbs when nothing is in view
    /// at the wait ([`EdgeLook::Searching`]), at least `climb_m`.
    pub fn with_edge_look(mut self, climb_m: f64, search_climb_m: f64) -> Self {
        let Some(p) = self.pattern else {
            return self;
        };
        let Some(outward) = p.outward() else {
            return self;
        };
        if let Entry::Waiting {
            edge,
            stop_m,
            run_in_s,
            ..
        } = &mut self.entry
        {
            // The first row waits at the start of its run-in, not at its
            // entry: with nothing learnt the true row may start anywhere
            // within the map's error along it, and the vehicle should see
            // where before it flies over the first panels. The search along
            // then creeps over the run-in before the hold counts.
            let from = self.run_in_m.max(ENTRY_WAIT_BEFORE_M);
            *stop_m = -from;
            *run_in_s = (from - ENTRY_WAIT_BEFORE_M) / ENTRY_CREEP_M_S;
            let up = |m: f64| {
                if m.is_finite() {
                    m.clamp(0.0, EDGE_MAX_CLIMB_M)
                } else {
                    0.0
                }
            };
            *edge = EdgeLook::Pending {
                outward,
                climb_m: up(climb_m),
                search_climb_m: up(search_climb_m).max(up(climb_m)),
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
        let mut retaken = None;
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
                // there), and so does the row seen steadily where the GNSS
                // bias moved it; the sighting is then used as any other.
                if self.edge_row_seen(time_s, offset, confidence) {
                    self.moved = None;
                } else if self.row_moved(time_s, offset, jump) {
                    retaken = Some(jump);
                } else {
                    return SightingUse::Rejected(Jump { jump_m: jump });
                }
            } else {
                self.moved = None;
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
            // With the plant's pattern known, only a row of the plant
            // nearer the line makes it a neighbour's: a line outwards of
            // the plant's edge row can only be that row.
            let miss = offset - self.lateral.output();
            let nearer = match self.pattern {
                Some(p) => p.nearer_row_than_this(miss),
                None => self.row_pitch_m.is_some_and(|p| miss.abs() > p / 2.0),
            };
            let along_m = self.line.along_of(vehicle_ne);
            if nearer {
                if self.place_learnt {
                    return SightingUse::Rejected(NearerNeighbour { miss_m: miss });
                }
                let since = *self.far_since.get_or_insert(time_s);
                if time_s - since < FAR_ACQUIRE_S {
                    // Weighed where it was first seen, not a metre on.
                    self.hold_where_seen(along_m);
                    return SightingUse::Rejected(NearerNeighbour { miss_m: miss });
                }
            }
            self.take_row(time_s, offset);
            self.hold_where_seen(along_m);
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
        match retaken {
            Some(jump_m) => SightingUse::Moved { jump_m },
            None => SightingUse::Accepted,
        }
    }

    /// A sighting `jump` metres from the held offset, beyond the gate:
    /// counted towards taking the row at `offset` (see [`MOVED_S`]). Only
    /// a jump under half the pitch, nearer the held place than where any
    /// row of the plant beside it lies; without the pitch, never. True when
    /// this sighting took the row there.
    fn row_moved(&mut self, time_s: f64, offset: f64, jump: f64) -> bool {
        let own = self.row_pitch_m.is_some_and(|p| jump.abs() < p / 2.0)
            && !self.pattern.is_some_and(|p| p.nearer_row_than_this(jump));
        if !own {
            return false;
        }
        let m = match self.moved {
            Some(m) if (offset - m.offset_m).abs() <= MOVED_AGREE_M && time_s >= m.since_s => {
                MovedRow {
                    offset_m: offset,
                    count: m.count + 1,
                    ..m
                }
            }
            _ => MovedRow {
                since_s: time_s,
                offset_m: offset,
                count: 1,
            },
        };
        if m.count >= MOVED_SIGHTINGS && time_s - m.since_s >= MOVED_S {
            self.moved = None;
            self.take_row(time_s, offset);
            return true;
        }
        self.moved = Some(m);
        false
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
        self.lateral.at_setpoint(time_s, self.cfg.line_lost_s);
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
        // The row's own direction, as the camera sees it, against the
        // line's: flown on at `v` the corrected line moves across at this
        // rate, and fed forward the autopilot's position loop does not
        // trail it by rate / gain (a 3-degree map error at 3 m/s: 0.16 m
        // at PX4's MPC_XY_P). Not the Kalman law's rate: most of that is
        // the GNSS bias moving the autopilot's position estimate, which its
        // velocity estimate does not carry (Doppler), so the position loop
        // already rejects it once the correction follows the bias; fed
        // forward it would push the vehicle by the bias's rate.
        let across_rate = match self.heading_filtered {
            Some(h) if !self.line_lost => {
                let lim = self.cfg.max_heading_offset_deg.to_radians();
                v * wrap_pi(h - self.line.course_rad).clamp(-lim, lim).tan()
            }
            _ => 0.0,
        };
        let climb = match self.edge_look() {
            EdgeLook::Looking { climb_m, .. } | EdgeLook::Searching { climb_m, .. } => climb_m,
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
            speed_m_s: v,
            velocity_ne: [
                self.line.along[0] * v + self.line.right[0] * across_rate,
                self.line.along[1] * v + self.line.right[1] * across_rate,
            ],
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
mod tests;
