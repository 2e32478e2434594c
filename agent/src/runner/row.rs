//! One row flown: starting the row's guidance from the correction in
//! force, feeding it the sightings, recording the map observations, and
//! closing the row (its shift carried to the next).

use super::*;

impl Runner {
    pub(super) fn start_row(&mut self, i: usize) {
        let m = self.mission.as_ref().expect("mission");
        let (a, b) = self.row_line(i);
        let init = self.carry_lateral(i);
        let mut g = RowGuidance::new(
            &self.guidance_cfg,
            a,
            b,
            self.row_down,
            m.speed_m_s,
            m.run_in_m,
            m.run_out_m,
            init,
        );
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
            if self.carry_ne == [0.0, 0.0] && self.applied.is_none() {
                let half_width_per_m = self.cfg.camera_model().footprint_m(1.0).0 / 2.0;
                let pitch = p.pitch_m();
                // Below the fence's ceiling (heights above home and above
                // the panels differ by the panels' height: a metre or two).
                let room = (self.cfg.safety.max_height_m - m.height_m - 2.0).max(0.0);
                let climb = edge_look_climb_m(pitch, m.height_m, half_width_per_m).min(room);
                g = g.with_edge_look(climb);
            }
        }
        self.guidance = Some(g);
        self.row_correction = self.applied;
        self.last_obs_along = None;
        // The last row's along-track position means nothing on this one.
        self.last_along = None;
        self.row_ref = None;
        self.line_lost = false;
        let id = self.rows[i].id.clone();
        self.event(EventKind::RowStarted, format!("row {id}"), Some(id));
        self.set_phase(Phase::OnRow { row: i });
    }

    /// Keeps what the finished row's loop learnt and drops it.
    pub(super) fn finish_guidance(&mut self) {
        if let (Some(g), Some((i, _))) = (self.guidance.take(), self.current_row()) {
            // The loop's correction is across the line it was started on;
            // a correction applied since moved the row line: carry the
            // physical shift, measured from the line now in force.
            let mid = |l: ([f64; 2], [f64; 2])| [(l.0[0] + l.1[0]) / 2.0, (l.0[1] + l.1[1]) / 2.0];
            let flown = mid(self.row_line_with(i, self.row_correction.as_ref()));
            let now = mid(self.row_line(i));
            let course = g.course_rad();
            let c = g.correction_m();
            self.carry_ne = [
                -c * course.sin() + flown[0] - now[0],
                c * course.cos() + flown[1] - now[1],
            ];
        }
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
        let Phase::OnRow { row } = self.phase else {
            return None;
        };
        let g = self.guidance.as_mut()?;
        let used = g.on_sighting(time_s, vehicle_ne, s, confidence);
        if matches!(used, SightingUse::Accepted) {
            if let Some(offset) = g.observed_offset_m() {
                // Where the vehicle was when the frame was taken, not where
                // the last tick found it.
                let along = g.along_m(vehicle_ne);
                let far_enough = self
                    .last_obs_along
                    .is_none_or(|l| (along - l).abs() >= MAP_OBS_SPACING_M);
                if far_enough && along >= 0.0 {
                    self.last_obs_along = Some(along);
                    self.add_map_observation(row, along, offset);
                }
            }
        }
        Some(used)
    }

    /// `offset` (true row minus the row line flown, right of the flight
    /// direction) at `along` metres into row `row`, referred back to the
    /// uncorrected map for the fit.
    pub(super) fn add_map_observation(&mut self, row: usize, along: f64, offset: f64) {
        let r = &self.rows[row];
        let (a, b) = (r.map_entry, r.map_exit);
        let course = (b[1] - a[1]).atan2(b[0] - a[0]);
        let (s, c) = course.sin_cos();
        let p = [a[0] + along * c, a[1] + along * s];
        // The line flown was the map corrected as when the row started:
        // add back what that correction moved it, across the row.
        let shift = self.row_correction.as_ref().map_or(0.0, |k| {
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
}
