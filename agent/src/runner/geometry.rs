//! The mission in the autopilot's frame: where the plant frame sits in
//! the autopilot's local NED ([`Frames`]), each row's line there (the map's,
//! moved by a correction), the run-in point, the rows beside a row, the
//! lateral offset carried from row to row, and the geofence every
//! set-point is clamped into.

use super::*;

/// A row prepared in the autopilot's frame.
#[derive(Debug, Clone)]
pub(super) struct PreparedRow {
    pub(super) id: String,
    /// Map row ends in the plant frame (flight direction).
    pub(super) map_entry: [f64; 2],
    pub(super) map_exit: [f64; 2],
}

/// Where the plant frame sits in the autopilot's frame.
#[derive(Debug, Clone)]
pub(super) struct Frames {
    plant: LocalFrame,
    home: LocalFrame,
    home_local: [f64; 3],
}

impl Frames {
    /// Plant-frame (north, east, down) to autopilot local NED. The
    /// horizontal goes through WGS84 (the EKF origin need not be the plant's
    /// reference point); the down is taken from home, since the vehicle
    /// takes off from the plant's ground and HOME_POSITION's altitude is
    /// above mean sea level, not the ellipsoid the plant is surveyed on.
    pub(super) fn to_local(&self, p: [f64; 3]) -> [f64; 3] {
        let g = self.plant.to_geo([p[0], p[1], 0.0]);
        let h = self.home.to_ned(&g);
        [
            h[0] + self.home_local[0],
            h[1] + self.home_local[1],
            p[2] + self.home_local[2],
        ]
    }
}

/// A box in the frame of the first row's direction (along, across), in
/// autopilot local NED, that no set-point leaves.
#[derive(Debug, Clone, Copy)]
pub struct Geofence {
    heading_rad: f64,
    origin: [f64; 2],
    along: (f64, f64),
    across: (f64, f64),
    /// Highest set-point (most negative down).
    min_down: f64,
}

impl Geofence {
    pub(super) fn new(points: &[[f64; 2]], heading_rad: f64, margin_m: f64, min_down: f64) -> Self {
        let origin = points[0];
        let (s, c) = heading_rad.sin_cos();
        let mut along = (f64::INFINITY, f64::NEG_INFINITY);
        let mut across = along;
        for p in points {
            let (dn, de) = (p[0] - origin[0], p[1] - origin[1]);
            let a = dn * c + de * s;
            let x = -dn * s + de * c;
            along = (along.0.min(a), along.1.max(a));
            across = (across.0.min(x), across.1.max(x));
        }
        Self {
            heading_rad,
            origin,
            along: (along.0 - margin_m, along.1 + margin_m),
            across: (across.0 - margin_m, across.1 + margin_m),
            min_down,
        }
    }

    /// `p` moved to the nearest point inside; whether it had to be.
    pub fn clamp(&self, p: [f64; 3]) -> ([f64; 3], bool) {
        let (s, c) = self.heading_rad.sin_cos();
        let (dn, de) = (p[0] - self.origin[0], p[1] - self.origin[1]);
        let a = dn * c + de * s;
        let x = -dn * s + de * c;
        let (ac, xc) = (
            a.clamp(self.along.0, self.along.1),
            x.clamp(self.across.0, self.across.1),
        );
        let d = p[2].max(self.min_down);
        let out = [
            self.origin[0] + ac * c - xc * s,
            self.origin[1] + ac * s + xc * c,
            d,
        ];
        (out, ac != a || xc != x || d != p[2])
    }
}

/// A point on the straight line from `from` to `to`, `speed` seconds... one
/// second of flight at `speed` ahead of `from` (or `to` when nearer): the
/// autopilot flies towards it at about that speed instead of its maximum.
pub(super) fn carrot_3d(from: [f64; 3], to: [f64; 3], speed: f64) -> [f64; 3] {
    let d = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let step = speed.max(0.5);
    if n <= step {
        return to;
    }
    let k = step / n;
    [from[0] + d[0] * k, from[1] + d[1] * k, from[2] + d[2] * k]
}

/// The mission placed in the autopilot's frame at `start`: the frames,
/// the heights in local NED down, the geofence.
#[derive(Debug, Clone)]
pub(super) struct Placement {
    pub(super) frames: Frames,
    pub(super) fence: Geofence,
    /// Down of the panel surface (negative up): the vision's height
    /// reference.
    pub(super) panel_down: f64,
    /// Down of the row set-points and of the transit.
    pub(super) row_down: f64,
    pub(super) transit_down: f64,
}

impl Runner {
    /// Places the mission in the autopilot's frame: rows, heights, fence.
    pub(super) fn prepare(&mut self) -> Result<(), String> {
        let m = self.mission.as_ref().ok_or("no mission")?;
        let (home_geo, home_local) = self
            .now
            .home
            .ok_or("no HOME_POSITION from the autopilot yet: cannot place the rows")?;
        if !self.now.link_ok {
            return Err("the autopilot link is down".into());
        }
        if self.now.ned.is_none() {
            return Err(
                "no LOCAL_POSITION_NED from the autopilot yet: its estimator has no position"
                    .into(),
            );
        }
        let frames = Frames {
            plant: LocalFrame::new(m.origin).map_err(|e| e.to_string())?,
            home: LocalFrame::new(home_geo).map_err(|e| e.to_string())?,
            home_local,
        };
        let panel = m.panel_height_m();
        let panel_down = frames.to_local([0.0, 0.0, -panel])[2];
        let row_down = frames.to_local([0.0, 0.0, -(panel + m.height_m)])[2];
        let transit_down = frames.to_local([0.0, 0.0, -m.transit_height()])[2];
        let max_up = home_local[2] - self.cfg.safety.max_height_m;
        if row_down < max_up || transit_down < max_up {
            return Err(format!(
                "the mission flies higher than safety.max_height_m = {} m above home",
                self.cfg.safety.max_height_m
            ));
        }
        self.rows = m
            .rows
            .iter()
            .map(|r| PreparedRow {
                id: r.row.id.clone(),
                map_entry: r.entry(),
                map_exit: r.exit(),
            })
            .collect();
        // The fence holds every row (run-in and run-out included, on the
        // map and after the largest correction allowed) and home.
        let reach = m.run_in_m.max(m.run_out_m);
        let mut pts = vec![[home_local[0], home_local[1]]];
        for r in &m.rows {
            for p in [r.row.start, r.row.end] {
                let l = frames.to_local([p[0], p[1], 0.0]);
                pts.push([l[0], l[1]]);
            }
        }
        let heading = m.rows[0].course_rad();
        let fence = Geofence::new(
            &pts,
            heading,
            self.cfg.safety.geofence_margin_m + reach + self.cfg.corrections.max_correction_m,
            max_up,
        );
        self.placed = Some(Placement {
            frames,
            fence,
            panel_down,
            row_down,
            transit_down,
        });
        self.rows_done = 0;
        self.carry_ne = [0.0; 2];
        self.carry_from = None;
        self.offboard_asked_s = None;
        self.boot = self.now.boot;
        Ok(())
    }

    /// A row's line in the autopilot frame, with the plant-level correction
    /// in force applied to the map.
    pub(super) fn row_line(&self, i: usize) -> ([f64; 2], [f64; 2]) {
        self.row_line_with(i, self.applied.as_ref())
    }

    /// A row's line in the autopilot frame with the correction `k`.
    pub(super) fn row_line_with(
        &self,
        i: usize,
        k: Option<&MapCorrection>,
    ) -> ([f64; 2], [f64; 2]) {
        let r = &self.rows[i];
        self.place_line(r.map_entry, r.map_exit, k)
    }

    /// A line of the map in the autopilot frame with the correction `k`.
    pub(super) fn place_line(
        &self,
        a: [f64; 2],
        b: [f64; 2],
        k: Option<&MapCorrection>,
    ) -> ([f64; 2], [f64; 2]) {
        let frames = &self.placement().frames;
        let place = |p: [f64; 2]| {
            let p = k.map_or(p, |c| c.apply(p));
            let l = frames.to_local([p[0], p[1], 0.0]);
            [l[0], l[1]]
        };
        (place(a), place(b))
    }

    /// The placement: rows are flown, and their lines asked for, only
    /// after `start` made it (`row_course_rad` checks first).
    pub(super) fn placement(&self) -> &Placement {
        self.placed.as_ref().expect("placed by start")
    }

    /// The run-in point of row `i` and its course.
    pub(super) fn run_in_point(&self, i: usize) -> ([f64; 3], f64) {
        let (a, b) = self.row_line(i);
        let course = (b[1] - a[1]).atan2(b[0] - a[0]);
        let run_in = self.mission.as_ref().map_or(0.0, |m| m.run_in_m);
        let carry = self.carry_lateral(i);
        let (s, c) = course.sin_cos();
        // Right of the course is (-sin, cos).
        (
            [
                a[0] - run_in * c - carry * s,
                a[1] - run_in * s + carry * c,
                self.placement().row_down,
            ],
            course,
        )
    }

    /// The carried lateral shift projected on row `i`'s right normal.
    pub(super) fn carry_lateral(&self, i: usize) -> f64 {
        let (a, b) = self.row_line(i);
        let course = (b[1] - a[1]).atan2(b[0] - a[0]);
        -self.carry_ne[0] * course.sin() + self.carry_ne[1] * course.cos()
    }

    /// The signed distances (right of row `i`'s flight direction positive)
    /// of the rows that run beside row `i`, the mission's own and the
    /// plant's it names beside them (`Mission::other_rows`): parallel within
    /// 10 degrees and overlapping it along the row. The nearest is the
    /// pitch that gates the acquisition; a mission that skips rows without
    /// naming them sees a multiple of it.
    pub(super) fn rows_beside(&self, i: usize) -> Vec<f64> {
        let (a, b) = self.row_line(i);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len < 1e-6 {
            return Vec::new();
        }
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let along = |p: [f64; 2]| (p[0] - a[0]) * u[0] + (p[1] - a[1]) * u[1];
        let across = |p: [f64; 2]| -(p[0] - a[0]) * u[1] + (p[1] - a[1]) * u[0];
        // The mission's other rows, and the plant's rows it names beside
        // them, placed as the rows flown are (the same correction).
        let others = self.mission.as_ref().map_or(&[][..], |m| &m.other_rows[..]);
        let lines = (0..self.rows.len())
            .filter(|&j| j != i)
            .map(|j| self.row_line(j))
            .chain(
                others
                    .iter()
                    .map(|r| self.place_line(r.start, r.end, self.applied.as_ref())),
            );
        lines
            .filter_map(|(c, d)| {
                let lj = (d[0] - c[0]).hypot(d[1] - c[1]);
                let cos = ((d[0] - c[0]) * u[0] + (d[1] - c[1]) * u[1]) / lj.max(1e-9);
                let (s0, s1) = (along(c).min(along(d)), along(c).max(along(d)));
                let parallel = cos.abs() >= 10f64.to_radians().cos();
                let overlaps = s1 > 0.0 && s0 < len;
                let mid = [(c[0] + d[0]) / 2.0, (c[1] + d[1]) / 2.0];
                (parallel && overlaps).then(|| across(mid))
            })
            .filter(|p| p.abs() > 0.1)
            .collect()
    }

    pub(super) fn home_xy(&self) -> ([f64; 2], f64) {
        let h = self.now.home.map_or([0.0; 3], |h| h.1);
        ([h[0], h[1]], h[2])
    }
}
