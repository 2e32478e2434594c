//! A sortie's length, flight time and mission items, row by row: the
//! estimates the battery split and the statistics use.

use super::*;

/// A sortie's cost so far: horizontal length and time up to the end of
/// its last row's run-out, where that is, and the row's height.
pub(super) struct Partial {
    pub(super) len: f64,
    pub(super) t: f64,
    pub(super) exit: [f64; 2],
    pub(super) alt: f64,
}

pub(super) struct Ctx<'a> {
    pub(super) p: &'a PlanParams,
    pub(super) speed: f64,
    pub(super) height: f64,
    pub(super) transit: f64,
    pub(super) home_ne: [f64; 2],
}

pub(super) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}

impl Ctx<'_> {
    /// Where a row's run-in starts and its run-out ends, (north, east).
    pub(super) fn ends(&self, r: &MissionRow) -> ([f64; 2], [f64; 2]) {
        let c = r.course_rad();
        let u = [c.cos(), c.sin()];
        let (a, b) = (r.entry(), r.exit());
        (
            [a[0] - u[0] * self.p.run_in_m, a[1] - u[1] * self.p.run_in_m],
            [
                b[0] + u[0] * self.p.run_out_m,
                b[1] + u[1] * self.p.run_out_m,
            ],
        )
    }

    /// Height of a row's line above home (flat ground: home and the plant's
    /// reference point on the same level).
    pub(super) fn row_alt(&self, r: &MissionRow) -> f64 {
        self.height + r.row.panel_height_m
    }

    /// (horizontal length m, flight time s) of a sortie over `rows`.
    pub(super) fn stats(&self, rows: &[MissionRow], end: EndAction) -> (f64, f64) {
        let first = self.begin(&rows[0]);
        let all = rows[1..].iter().fold(first, |c, r| self.extend(&c, r));
        self.close(&all, end)
    }

    /// The cost of a sortie whose first row is `first`: take-off, transit
    /// to its run-in, descent, the row.
    pub(super) fn begin(&self, first: &MissionRow) -> Partial {
        let p = self.p;
        let (a0, _) = self.ends(first);
        let len = dist(self.home_ne, a0);
        let t = self.transit / p.climb_rate_m_s
            + len / p.transit_speed_m_s
            + (self.transit - self.row_alt(first)).abs() / p.descent_rate_m_s;
        self.with_row(len, t, first)
    }

    /// `c` followed by the hop and turn to row `r`, and `r`.
    pub(super) fn extend(&self, c: &Partial, r: &MissionRow) -> Partial {
        let hop = dist(c.exit, self.ends(r).0);
        self.with_row(
            c.len + hop,
            c.t + (hop / self.speed + self.p.turn_time_s),
            r,
        )
    }

    pub(super) fn with_row(&self, len: f64, t: f64, r: &MissionRow) -> Partial {
        let (a, b) = self.ends(r);
        let l = dist(a, b);
        Partial {
            len: len + l,
            t: t + l / self.speed,
            exit: b,
            alt: self.row_alt(r),
        }
    }

    /// (length, time) of the sortie `c` ended by `end`.
    pub(super) fn close(&self, c: &Partial, end: EndAction) -> (f64, f64) {
        let p = self.p;
        let (mut len, mut t) = (c.len, c.t);
        match end {
            EndAction::Rtl => {
                let back = dist(c.exit, self.home_ne);
                len += back;
                t += (self.transit - c.alt).max(0.0) / p.climb_rate_m_s
                    + back / p.transit_speed_m_s
                    + self.transit.max(c.alt) / p.descent_rate_m_s;
            }
            EndAction::Land => t += c.alt / p.descent_rate_m_s,
        }
        (len, t)
    }

    /// The sortie as MAVLink mission items, altitudes relative to home.
    pub(super) fn items(
        &self,
        frame: &LocalFrame,
        home: GeoPoint,
        rows: &[MissionRow],
        end: EndAction,
    ) -> ItemList {
        let geo = |ne: [f64; 2]| {
            let g = frame.to_geo([ne[0], ne[1], 0.0]);
            (g.lat_deg, g.lon_deg)
        };
        let wp = |ne: [f64; 2], alt: f64, yaw_deg: f64| {
            let (lat, lon) = geo(ne);
            MissionItem::at(
                MAV_CMD_NAV_WAYPOINT,
                FRAME_GLOBAL_RELATIVE_ALT,
                [Some(0.0), Some(0.0), Some(0.0), Some(yaw_deg)],
                lat,
                lon,
                alt,
            )
        };
        let mut items = vec![MissionItem::at(
            MAV_CMD_NAV_TAKEOFF,
            FRAME_GLOBAL_RELATIVE_ALT,
            [Some(0.0), Some(0.0), Some(0.0), None],
            home.lat_deg,
            home.lon_deg,
            self.transit,
        )];
        for (i, r) in rows.iter().enumerate() {
            let yaw = r.course_rad().to_degrees().rem_euclid(360.0);
            let (a, b) = self.ends(r);
            let alt = self.row_alt(r);
            if i == 0 && (self.transit - alt).abs() > 0.01 {
                // Arrive above the run-in at the transit height, then descend.
                items.push(wp(a, self.transit, yaw));
            }
            items.push(wp(a, alt, yaw));
            items.push(wp(b, alt, yaw));
        }
        match end {
            EndAction::Rtl => items.push(MissionItem {
                command: MAV_CMD_NAV_RETURN_TO_LAUNCH,
                frame: FRAME_MISSION,
                params: [Some(0.0); 7],
                auto_continue: true,
            }),
            EndAction::Land => {
                let (_, b) = self.ends(&rows[rows.len() - 1]);
                let (lat, lon) = geo(b);
                items.push(MissionItem::at(
                    MAV_CMD_NAV_LAND,
                    FRAME_GLOBAL_RELATIVE_ALT,
                    [Some(0.0), Some(0.0), Some(0.0), None],
                    lat,
                    lon,
                    0.0,
                ));
            }
        }
        ItemList {
            home: [home.lat_deg, home.lon_deg, home.alt_m],
            items,
            cruise_speed_m_s: Some(self.p.transit_speed_m_s),
            hover_speed_m_s: Some(self.speed),
        }
    }
}
