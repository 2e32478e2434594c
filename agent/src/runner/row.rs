//! One row flown: starting the row's guidance from the correction in
//! force, feeding it the sightings, recording the map observations, and
//! closing the row (its shift carried to the next).

use super::*;

/// The row being flown: its loop and what lives for this row only, inside
/// [`Phase::OnRow`] (and in the phase a pause or a suspension returns to).
#[derive(Debug, Clone)]
pub(super) struct RowRun {
    pub(super) row: usize,
    pub(super) guidance: RowGuidance,
    /// The correction in force when the row's loop was started: its line is
    /// the map moved by this, whatever was applied since.
    pub(super) correction: Option<MapCorrection>,
    /// Along-track position of the latest map observation.
    pub(super) last_obs_along: Option<f64>,
    /// The vehicle's along-track position at the latest tick.
    pub(super) along_m: Option<f64>,
    /// The along-track reference and the vehicle time it is for.
    pub(super) reference: Option<(f64, f64)>,
    pub(super) line_lost: bool,
}

impl Runner {
    pub(super) fn start_row(&mut self, i: usize) {
        let m = self.mission.as_ref().expect("mission");
        let (a, b) = self.row_line(i);
        let init = self.carry_lateral(i);
        let mut g = RowGuidance::new(
            &self.guidance_cfg,
            a,
            b,
            self.placement().row_down,
            m.speed_m_s,
            m.run_in_m,
            m.run_out_m,
            init,
        );
        // Once a row has been flown on vision, this one's place is learnt.
        let learnt = self.carry_ne != [0.0, 0.0] || self.applied.is_some();
        if learnt {
            g = g.with_place_learnt();
        }
        let beside = self.rows_beside(i);
        if let Some(p) = beside.iter().map(|o| o.abs()).min_by(f64::total_cmp) {
            g = g.with_row_pitch(p);
        }
        // Only a mission over every row of the plant knows where none is.
        let complete = self.mission.as_ref().is_some_and(|m| m.rows_complete);
        if let Some(p) = RowPattern::new(&beside).filter(|_| complete) {
            g = g.with_row_pattern(p);
            // With nothing learnt yet the row taken may be one over: an
            // edge row is checked by looking past the plant's edge, from as
            // high as the camera needs to see a pitch away.
            if !learnt {
                let half_width_per_m = self.cfg.camera_model().footprint_m(1.0).0 / 2.0;
                let pitch = p.pitch_m();
                // Below the fence's ceiling (heights above home and above
                // the panels differ by the panels' height: a metre or two).
                let room = (self.cfg.safety.max_height_m - m.height_m - 2.0).max(0.0);
                let climb = edge_look_climb_m(pitch, m.height_m, half_width_per_m).min(room);
                // With no row in view at the wait, twice as high: the
                // camera sees twice as far ahead and either side.
                let search = climb.max(m.height_m).min(room);
                g = g.with_edge_look(climb, search);
            }
        }
        let id = self.rows[i].id.clone();
        self.event(EventKind::RowStarted, format!("row {id}"), Some(id));
        self.set_phase(Phase::OnRow(Box::new(RowRun {
            row: i,
            guidance: g,
            correction: self.applied,
            last_obs_along: None,
            along_m: None,
            reference: None,
            line_lost: false,
        })));
    }

    /// Keeps what the finished row's loop learnt and drops it.
    pub(super) fn finish_guidance(&mut self) {
        let Some(run) = self.row_run() else {
            return;
        };
        // The loop's correction is across the line it was started on, as
        // measured last, at the row's exit; a correction applied since
        // moved the row line: carry the physical shift there, from the line
        // now in force. At the exit, not the middle: a correction that
        // turns the plant moves a row's ends across by half its length
        // times the angle more than its middle (2.4 m on 100 m rows at 2.8
        // degrees, a sweep draw's whole half pitch).
        let flown = self.row_line_with(run.row, run.correction.as_ref()).1;
        let now = self.row_line(run.row).1;
        let course = run.guidance.course_rad();
        let (c, row) = (run.guidance.correction_m(), run.row);
        self.carry_ne = [
            -c * course.sin() + flown[0] - now[0],
            c * course.cos() + flown[1] - now[1],
        ];
        self.carry_from = Some(row);
    }

    /// A sighting of the row at frame time `time_s`, the vehicle then at
    /// `vehicle_ne` (estimated, autopilot frame).
    pub fn on_sighting(
        &mut self,
        time_s: f64,
        vehicle_ne: [f64; 2],
        s: &RowSighting,
        confidence: f64,
    ) -> Option<SightingUse> {
        let Phase::OnRow(run) = &mut self.phase else {
            return None;
        };
        let used = run.guidance.on_sighting(time_s, vehicle_ne, s, confidence);
        let observed = match (used, run.guidance.observed_offset_m()) {
            (SightingUse::Accepted | SightingUse::Moved { .. }, Some(offset)) => {
                // Where the vehicle was when the frame was taken, not where
                // the last tick found it.
                let along = run.guidance.along_m(vehicle_ne);
                let far_enough = run
                    .last_obs_along
                    .is_none_or(|l| (along - l).abs() >= MAP_OBS_SPACING_M);
                (far_enough && along >= 0.0).then(|| {
                    run.last_obs_along = Some(along);
                    (run.row, along, offset, run.correction)
                })
            }
            _ => None,
        };
        if let Some((row, along, offset, correction)) = observed {
            self.add_map_observation(row, along, offset, correction.as_ref());
        }
        if let (SightingUse::Moved { jump_m }, Phase::OnRow(run)) = (used, &self.phase) {
            let id = self.rows[run.row].id.clone();
            self.event(
                EventKind::Info,
                format!(
                    "row {id}: the row seen steadily {jump_m:+.1} m across from where \
                     it was held, and not there: following it"
                ),
                Some(id),
            );
        }
        Some(used)
    }

    /// `offset` (true row minus the row line flown, right of the flight
    /// direction) at `along` metres into row `row`, referred back to the
    /// uncorrected map for the fit; `correction`: the one the row's line
    /// was moved by.
    pub(super) fn add_map_observation(
        &mut self,
        row: usize,
        along: f64,
        offset: f64,
        correction: Option<&MapCorrection>,
    ) {
        let r = &self.rows[row];
        let (a, b) = (r.map_entry, r.map_exit);
        let course = (b[1] - a[1]).atan2(b[0] - a[0]);
        let (s, c) = course.sin_cos();
        let p = [a[0] + along * c, a[1] + along * s];
        // The line flown was the map corrected as when the row started:
        // add back what that correction moved it, across the row.
        let shift = correction.map_or(0.0, |k| {
            let q = k.apply(p);
            -(q[0] - p[0]) * s + (q[1] - p[1]) * c
        });
        let id = r.id.clone();
        self.fit.add(
            &id,
            MapObservation {
                map_point_ne: p,
                row_direction_rad: course,
                offset_m: offset + shift,
                sigma_m: MAP_OBS_SIGMA_M,
            },
        );
    }

    /// A tick on a row: the loop's set-point, held on the corrected line at
    /// the row's speed, and the row's events; at the row's end, the next
    /// phase.
    pub(super) fn fly_row(
        &mut self,
        t: f64,
        ned: [f64; 3],
        out: &mut Tick,
        velocity: &mut Option<[f64; 3]>,
    ) -> Option<([f64; 3], f64)> {
        let Phase::OnRow(run) = &mut self.phase else {
            return None;
        };
        let row = run.row;
        let g = &mut run.guidance;
        let was = g.entry();
        let s = g.setpoint(t, [ned[0], ned[1]]);
        let course = g.course_rad();
        let entry = g.entry();
        run.along_m = Some(s.along_m);
        let line_changed = s.line_lost != run.line_lost;
        run.line_lost = s.line_lost;
        // Flown at the row's speed by feed-forward, the position on the
        // corrected line where the vehicle should be now: the autopilot's
        // position gain holds the line and the place along it, the speed is
        // not left to a carrot.
        let v = s.speed_m_s;
        let along_ref = match run.reference {
            Some((t0, a0)) if t >= t0 => a0 + v * (t - t0),
            _ => s.along_m,
        }
        .clamp(
            s.along_m - ROW_REF_BEHIND_M,
            s.along_m + v * ROW_REF_AHEAD_S,
        )
        .min(s.carrot_along_m);
        run.reference = Some((t, along_ref));
        if let (Entry::Waiting { .. }, Entry::Released { timed_out, edge }) = (was, entry) {
            self.entry_events(row, timed_out, edge);
        }
        // The search climb is a move the pilot did not plan: say why.
        if let (
            Entry::Waiting {
                edge: EdgeLook::Pending { .. },
                ..
            },
            Entry::Waiting {
                edge: EdgeLook::Searching { climb_m, .. },
                ..
            },
        ) = (was, entry)
        {
            let id = self.rows[row].id.clone();
            self.event(
                EventKind::Info,
                format!(
                    "row {id}: no row in view at the start of the run-in; \
                     climbing {climb_m:.1} m to look for it"
                ),
                Some(id),
            );
        }
        if line_changed {
            let id = self.rows[row].id.clone();
            if s.line_lost {
                self.event(
                    EventKind::LineLost,
                    format!("row {id}: no row seen; holding the correction"),
                    Some(id),
                );
            } else {
                self.event(
                    EventKind::LineFound,
                    format!("row {id}: row seen again"),
                    Some(id),
                );
            }
        }
        if s.finished {
            self.finish_row(row, out);
        }
        let back = s.carrot_along_m - along_ref;
        let (sn, cs) = course.sin_cos();
        *velocity = Some([s.velocity_ne[0], s.velocity_ne[1], 0.0]);
        Some((
            [s.ne[0] - back * cs, s.ne[1] - back * sn, s.down_m],
            s.yaw_rad,
        ))
    }

    /// The row's entry let through: how (and what the look past the
    /// plant's edge found).
    fn entry_events(&mut self, row: usize, timed_out: bool, edge: EdgeLook) {
        let id = self.rows[row].id.clone();
        let looked = match edge {
            EdgeLook::Done { moved: 0 } => Some(format!(
                "row {id}: no row past the plant's edge seen from higher up; \
                 the row taken is the edge row"
            )),
            EdgeLook::Done { moved: 1 } => Some(format!(
                "row {id}: a row past the one taken, where the plant has none: \
                 following it (the map is off by more than half the row pitch)"
            )),
            EdgeLook::Done { moved } => Some(format!(
                "row {id}: {moved} rows past the one taken, where the plant has none: \
                 following the outermost (the map is off by more than {:.1} row pitches)",
                f64::from(moved) - 0.5
            )),
            _ => None,
        };
        if let Some(message) = looked {
            self.event(EventKind::Info, message, Some(id.clone()));
        }
        let message = if timed_out {
            format!(
                "row {id}: not on the corrected line after waiting at the entry; \
                 flying the row on the correction in force"
            )
        } else {
            format!("row {id}: on the corrected line, flying the row")
        };
        self.event(EventKind::Info, message, Some(id));
    }

    /// Row `row` flown: what its loop learnt is kept, a map correction may
    /// be proposed, and the next row, or the mission's end, follows.
    fn finish_row(&mut self, row: usize, out: &mut Tick) {
        self.finish_guidance();
        self.rows_done += 1;
        let id = self.rows[row].id.clone();
        self.event(EventKind::RowDone, format!("row {id} flown"), Some(id));
        if let Some(p) = self.maybe_propose() {
            self.new_proposal = Some(p);
        }
        if row + 1 < self.rows.len() {
            self.set_phase(Phase::Transit { row: row + 1 });
            return;
        }
        let end = self
            .mission
            .as_ref()
            .map_or(EndAction::Rtl, |m| m.end_action);
        match end {
            EndAction::Rtl => {
                self.set_phase(Phase::Returning);
                out.actions.push(Action::ReturnToLaunch);
            }
            EndAction::Land => {
                self.set_phase(Phase::Landing);
                out.actions.push(Action::Land);
            }
        }
    }
}
