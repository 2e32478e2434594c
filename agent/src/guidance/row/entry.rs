//! The row's entry: how the vehicle waits at the start of a row until it
//! is on the corrected line ([`Entry`]; at the flight's first row from its
//! run-in's start), the search along and across, and from higher up, for a
//! row not yet in view, a weak sighting at the view's edge as a [`Hint`]
//! that draws the wait towards it, and the look past the plant's edge at the
//! flight's first row ([`EdgeLook`]). The state of each lives in the
//! variant it belongs to; the transitions are [`RowGuidance`]'s methods
//! here, called from its sighting and set-point paths.

use super::{RowGuidance, RowSighting};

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
        /// Seconds the search along may take before the hold counts, with
        /// no row seen: the creep from a wait at the run-in's start to the
        /// entry.
        run_in_s: f64,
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
    /// higher the camera sees a pitch past the row ([`edge_look_climb_m`]);
    /// `search_climb_m`: how much higher it searches from when no row is in
    /// view at the wait (see [`EdgeLook::Searching`]).
    Pending {
        outward: f64,
        climb_m: f64,
        search_climb_m: f64,
    },
    /// No row in view yet at the first row's wait: up by `climb_m` over
    /// the map's line (the search's climb, at least the look's: the
    /// camera sees twice as far either side and ahead), from `from_s`, for
    /// [`SEARCH_LOOK_S`] at the top. A row seen from there is taken,
    /// weighed against the plant's pattern, and the look past the edge
    /// goes on from the top; none, and the vehicle comes back down and
    /// searches along the row at its height. A row beside the view at the
    /// row's height (the map off across by more than the camera sees) is
    /// found before the vehicle moves on over its first panels.
    Searching {
        outward: f64,
        climb_m: f64,
        /// The look's own climb, for the look that follows a row found.
        look_climb_m: f64,
        from_s: f64,
    },
    /// Up by `climb_m` over the row taken, looking at `beyond_m` (offset
    /// from the row line, right positive), where a row past it would be.
    /// `from_s`: when the look's while started (the climb's start, later
    /// when a row past was found and the vehicle moves over it); `seen`:
    /// sightings of a row there; `moved`: rows found past the one first
    /// taken so far. The line-lost clock stands meanwhile.
    Looking {
        outward: f64,
        climb_m: f64,
        beyond_m: f64,
        from_s: f64,
        seen: u32,
        moved: u32,
    },
    /// Back down to the row's height, until `until_s`; then `then`.
    Returning { then: LookEnd, until_s: f64 },
    /// Looked; `moved`: how many rows past the one first taken were found,
    /// the outermost followed instead (0: the row taken is the edge row).
    Done { moved: u32 },
}

/// How a look from higher up ends, once back at the row's height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LookEnd {
    /// [`EdgeLook::Done`].
    Done { moved: u32 },
    /// Nothing seen from the search's climb: [`EdgeLook::Pending`] again,
    /// without a search climb (the look is still made once a row is taken).
    Searched { outward: f64, climb_m: f64 },
}

impl LookEnd {
    fn look(self) -> EdgeLook {
        match self {
            LookEnd::Done { moved } => EdgeLook::Done { moved },
            LookEnd::Searched { outward, climb_m } => EdgeLook::Pending {
                outward,
                climb_m,
                search_climb_m: 0.0,
            },
        }
    }
}

/// The climb's vertical speed assumed for its timing, m/s: below what PX4
/// (MPC_Z_VEL_MAX_UP 3 m/s) and ArduPilot (WPNAV_SPEED_UP 2.5 m/s) climb and
/// descend at by default.
pub const EDGE_CLIMB_M_S: f64 = 1.5;

/// The camera looks this long at the top of the climb (message time)
/// before it concludes that no row lies past the edge, seconds: 10 frames
/// or more at the cameras' rates.
pub const EDGE_LOOK_S: f64 = 1.0;

/// The search climb looks this long from its top (message time), seconds,
/// longer while a row is in view but not yet taken.
pub const SEARCH_LOOK_S: f64 = 2.0;

/// Sightings of a row past the one taken that make it the row to follow.
pub const EDGE_SIGHTINGS: u32 = 3;

/// Rows past the one first taken that the look follows outwards, one after
/// the other: a map off across by more pitches than this is flown that many
/// rows over.
pub const EDGE_MAX_MOVES: u32 = 3;

/// Highest climb for the look, metres.
pub const EDGE_MAX_CLIMB_M: f64 = 30.0;

/// The row past the one taken is looked for within this share of the
/// camera's half view: the camera tilts with the vehicle by a few degrees
/// in wind (at 20 m, 5 degrees move the view by almost 2 m), and the
/// detector is least sure of a row at the view's edge, where a sweep draw's
/// look found nothing with the row past at nine tenths of the half view.
pub const EDGE_VIEW_SHARE: f64 = 0.75;

/// How much higher than `height_m` (above the panels) a camera that sees
/// `half_width_per_m` metres either side per metre of height must fly to
/// see a row `pitch_m` away with its whole width (`ROW_MARGIN_M` more)
/// within [`EDGE_VIEW_SHARE`] of its half view; at most
/// [`EDGE_MAX_CLIMB_M`], 0 when it already does.
pub fn edge_look_climb_m(pitch_m: f64, height_m: f64, half_width_per_m: f64) -> f64 {
    const ROW_MARGIN_M: f64 = 1.5;
    if !(half_width_per_m > 0.0 && pitch_m.is_finite() && height_m.is_finite()) {
        return 0.0;
    }
    ((pitch_m + ROW_MARGIN_M) / (EDGE_VIEW_SHARE * half_width_per_m) - height_m)
        .clamp(0.0, EDGE_MAX_CLIMB_M)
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

/// ... and before the hold counts, it covers this far along, metres: the
/// map's error along the row (its shift along, and its rotation times the
/// distance across the plant) puts a row's entry up to this far before the
/// true row's start, and a row flown the other way starts at the map row's
/// far end. The hold counts only after the creep's time for that distance
/// (a weak hint that stands the creep meanwhile shortens the distance, not
/// the time), so that the vehicle meets the first panels on the line rather
/// than on the correction in force.
pub const ENTRY_SEARCH_ALONG_M: f64 = 12.0;

/// ... and across it at this speed, m/s, out to
/// [`GuidanceConfig::entry_search_across_m`] right, then left, and back.
pub const ENTRY_SWEEP_M_S: f64 = 2.0;

/// One sweep across out to `a` either side and back, seconds.
pub(super) fn sweep_period_s(a: f64) -> f64 {
    if a > 0.0 {
        4.0 * a / ENTRY_SWEEP_M_S
    } else {
        0.0
    }
}

/// Where across the line the search puts the vehicle after `t` seconds of
/// it, metres right: a triangle wave 0 -> +a -> -a -> 0 at
/// [`ENTRY_SWEEP_M_S`].
pub(super) fn sweep_across(t: f64, a: f64) -> f64 {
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

impl RowGuidance {
    /// Acquires the row at `offset` (the row line's offset, right
    /// positive): the correction starts there. The waiting point at the
    /// entry stays where it is and moves to the new line at its own pace.
    pub(super) fn take_row(&mut self, time_s: f64, offset: f64) {
        let before = self.lateral.output();
        self.offset_filtered = Some(offset);
        self.lateral.acquire(&self.cfg.drift, time_s, offset);
        let moved = self.lateral.output() - before;
        if let Entry::Waiting { toward_m, .. } = &mut self.entry {
            *toward_m -= moved;
        }
    }

    /// The row taken, or first seen and weighed against a neighbour's
    /// place, with the vehicle `along_m` along the line, while the wait's
    /// stop crept on ahead of it: the stop comes back to where the row was
    /// seen, since a row coming into view from the front is reported only
    /// when its start is about under the camera, and the vehicle should
    /// move across before it flies on over the first panels (a position
    /// loop lags a creeping stop by a metre). Further back would take the
    /// row's start out of view.
    pub(super) fn hold_where_seen(&mut self, along_m: f64) {
        if let Entry::Waiting {
            stop_m,
            reached_s: Some(_),
            searched_s,
            ..
        } = &mut self.entry
        {
            // Only a wait that crept on: at a wait that never moved the
            // row was in view from where the vehicle stands.
            if along_m.is_finite() && *searched_s > 0.0 {
                *stop_m = stop_m.min(along_m);
            }
        }
    }

    /// During the edge look, a sighting near the place looked at counts;
    /// with [`EDGE_SIGHTINGS`] of them that row is taken instead (the map
    /// is off by more than half the pitch), and the look goes on past it
    /// once the vehicle is over it (up to [`EDGE_MAX_MOVES`] rows), else
    /// the vehicle goes back down. True when this sighting made the change
    /// (the row is then acquired at `offset`).
    pub(super) fn edge_row_seen(&mut self, time_s: f64, offset: f64, confidence: f64) -> bool {
        let Some(pitch) = self.row_pitch_m else {
            return false;
        };
        let Entry::Waiting { edge, .. } = &mut self.entry else {
            return false;
        };
        let EdgeLook::Looking {
            outward,
            climb_m,
            beyond_m,
            from_s,
            ref mut seen,
            moved,
        } = *edge
        else {
            return false;
        };
        if (offset - beyond_m).abs() > pitch / 4.0 || confidence < self.cfg.min_confidence {
            return false;
        }
        *seen += 1;
        if *seen < EDGE_SIGHTINGS {
            return false;
        }
        let moved = moved + 1;
        let up_s = climb_m / EDGE_CLIMB_M_S;
        *edge = if moved < EDGE_MAX_MOVES {
            // The camera sees a pitch past the vehicle: the row past this
            // one comes into view once the vehicle is over it (the waiting
            // point moves across at ENTRY_HINT_M_S), and is looked for
            // that long again from the top.
            EdgeLook::Looking {
                outward,
                climb_m,
                beyond_m: offset + outward * pitch,
                from_s: from_s.max(time_s - up_s) + pitch / ENTRY_HINT_M_S,
                seen: 0,
                moved,
            }
        } else {
            EdgeLook::Returning {
                then: LookEnd::Done { moved },
                until_s: time_s + up_s,
            }
        };
        self.take_row(time_s, offset);
        true
    }

    /// Keeps a sighting too weak to be taken as the entry's [`Hint`], when
    /// the vehicle waits at the entry for a row not yet acquired and the
    /// line runs the row's way.
    pub(super) fn hint(
        &mut self,
        time_s: f64,
        vehicle_ne: [f64; 2],
        s: &RowSighting,
        confidence: f64,
    ) {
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

    /// Lets the entry through once the row is acquired, the correction has
    /// caught up with the offset seen and the vehicle is within
    /// `entry_settle_m` of the corrected line (`lateral_error_m`), or once
    /// it has waited `entry_hold_s` (from reaching the entry, or from
    /// seeing the row when it did during the wait). Until the row is seen
    /// the wait's stop creeps forward; a [`Hint`] draws it across; an
    /// [`EdgeLook`] asked for holds the entry until it is done.
    pub(super) fn update_entry(&mut self, time_s: f64, along_m: f64, lateral_error_m: f64) {
        let Entry::Waiting {
            reached_s,
            acquired_s,
            stop_m,
            crept_s,
            searched_s,
            hint,
            toward_m,
            edge,
            run_in_s,
        } = &mut self.entry
        else {
            return;
        };
        let correction_m = self.lateral.output();
        let acquired = self.offset_filtered.is_some();
        let looked = matches!(edge, EdgeLook::Off | EdgeLook::Done { .. });
        let on_line = acquired
            && looked
            && !self.lateral.rate_limited()
            && lateral_error_m.abs() <= self.cfg.entry_settle_m;
        // A vehicle already past where it waits when the row starts (a row
        // resumed mid-way) is never sent back; one that reached the wait
        // and overshot it is.
        let past = reached_s.is_none() && along_m > *stop_m + ENTRY_WAIT_BEFORE_M + ENTRY_REACHED_M;
        if on_line || past {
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
        let fresh = |s: f64| time_s - s <= ENTRY_SEARCH_S;
        let hinted = hint.filter(|h| !acquired && fresh(h.seen_s));
        let nothing_seen = !self.seen_s.is_some_and(fresh) && hinted.is_none();
        // The look past the plant's edge, once a row is taken: up until the
        // camera sees a pitch past it, a while there, and back down; before
        // one is taken and with none in view, the same climb searches.
        let pitch = self.row_pitch_m.unwrap_or(0.0);
        let taken = self.offset_filtered.unwrap_or(correction_m);
        // Whatever the row taken's offset: with the map off by more than
        // the pitch (or GNSS bias beside a map error of most of it) a row on
        // the map's line, or outwards of its edge row, may still be the
        // inner neighbour.
        let look = |outward: f64, climb_m: f64, from_s: f64| EdgeLook::Looking {
            outward,
            climb_m,
            beyond_m: taken + outward * pitch,
            from_s,
            seen: 0,
            moved: 0,
        };
        match *edge {
            EdgeLook::Pending {
                outward, climb_m, ..
            } if acquired && pitch > 0.0 => {
                *edge = look(outward, climb_m, time_s);
            }
            EdgeLook::Pending {
                outward,
                climb_m,
                search_climb_m,
            } if !acquired
                && search_climb_m > 0.0
                && nothing_seen
                && time_s - since > ENTRY_SEARCH_S =>
            {
                self.clock_from = Some(time_s);
                *edge = EdgeLook::Searching {
                    outward,
                    climb_m: search_climb_m,
                    look_climb_m: climb_m,
                    from_s: time_s,
                };
            }
            EdgeLook::Searching {
                outward,
                climb_m,
                look_climb_m,
                from_s,
            } => {
                self.clock_from = Some(time_s);
                // How far up the camera is (at the climb's assumed speed).
                let up_s = (time_s - from_s).min(climb_m / EDGE_CLIMB_M_S);
                let top_s = climb_m / EDGE_CLIMB_M_S + SEARCH_LOOK_S;
                // A row in view but not yet taken (weighed against a
                // neighbour's place, not yet sure) holds the search on, up
                // to twice its while.
                let over =
                    time_s - from_s >= top_s && (nothing_seen || time_s - from_s >= 2.0 * top_s);
                if acquired {
                    // Taken from above: the look past the edge goes on
                    // from there, for its usual while at its own height.
                    let look_up_s = look_climb_m / EDGE_CLIMB_M_S;
                    *edge = if pitch > 0.0 {
                        look(outward, look_climb_m, time_s - up_s.min(look_up_s))
                    } else {
                        EdgeLook::Returning {
                            then: LookEnd::Done { moved: 0 },
                            until_s: time_s + up_s,
                        }
                    };
                } else if over {
                    *edge = EdgeLook::Returning {
                        then: LookEnd::Searched {
                            outward,
                            climb_m: look_climb_m,
                        },
                        until_s: time_s + up_s,
                    };
                }
            }
            EdgeLook::Looking {
                climb_m,
                from_s,
                moved,
                ..
            } => {
                // The row may leave the view while climbing: not a lost line.
                self.clock_from = Some(time_s);
                let up_s = climb_m / EDGE_CLIMB_M_S;
                if time_s - from_s >= up_s + EDGE_LOOK_S {
                    *edge = EdgeLook::Returning {
                        then: LookEnd::Done { moved },
                        until_s: time_s + up_s,
                    };
                }
            }
            EdgeLook::Returning { then, until_s } => {
                self.clock_from = Some(time_s);
                if time_s >= until_s {
                    *edge = then.look();
                    // The hold starts again: the look took its time (a row
                    // not found keeps the hold it has run out).
                    if acquired {
                        *acquired_s = Some(time_s);
                    } else {
                        // Nothing from above: the wait, and its search
                        // along, start again at the row's height.
                        *reached_s = Some(time_s);
                    }
                }
            }
            _ => {}
        }
        // The search goes on only while no row at all is in view: rows seen
        // but not yet taken for this one (a neighbour's place, a jump) are
        // weighed where the vehicle is, not while it moves along. With a
        // search climb to come, or any climb going on, it stands.
        let may_creep = match *edge {
            EdgeLook::Pending { search_climb_m, .. } => search_climb_m <= 0.0,
            EdgeLook::Searching { .. } | EdgeLook::Looking { .. } | EdgeLook::Returning { .. } => {
                false
            }
            EdgeLook::Off | EdgeLook::Done { .. } => true,
        };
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
        if !acquired && nothing_seen && may_creep && time_s - since > ENTRY_SEARCH_S {
            let step = dt.min(time_s - since - ENTRY_SEARCH_S);
            let forward = (*searched_s + step - sweep_s).clamp(0.0, step);
            *stop_m += ENTRY_CREEP_M_S * forward;
            *searched_s += step;
        }
        // The hold counts from the row's first sighting; without one, from
        // the end of the sweep across and the search along the map's error.
        let since = reached_s.unwrap_or(since);
        let search_along_s = ENTRY_SEARCH_ALONG_M / ENTRY_CREEP_M_S;
        let hold_from =
            acquired_s.unwrap_or(since + ENTRY_SEARCH_S + sweep_s + *run_in_s + search_along_s);
        // A row never taken ends the wait as well, its look undone.
        let unseen = !acquired && matches!(edge, EdgeLook::Pending { .. });
        if (looked || unseen) && time_s - hold_from >= self.cfg.entry_hold_s {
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
    pub(super) fn search_across_m(&self, searched_s: f64) -> f64 {
        let a = self.cfg.entry_search_across_m;
        if self.offset_filtered.is_some() || searched_s >= sweep_period_s(a) {
            0.0
        } else {
            sweep_across(searched_s, a)
        }
    }
}
