//! The PV plant as a set of rows in the local NED frame (metres, origin at
//! the plant's reference point). A row is its centre line, at the height of
//! the panel surface above the ground, and its width across. The ground
//! station's WGS84 plants and the SITL's world both reduce to this.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::geodesy::{GeoPoint, LocalFrame};

#[derive(Debug, Error, PartialEq)]
pub enum PlantError {
    #[error("row {row}: {what}")]
    BadRow { row: usize, what: String },
}

/// One PV row: a straight band of modules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Row {
    #[serde(default)]
    pub id: String,
    /// Centre line ends, (north, east) metres.
    pub start: [f64; 2],
    pub end: [f64; 2],
    /// Width across the row, metres.
    pub width_m: f64,
    /// Height of the panel surface above the ground, metres.
    #[serde(default)]
    pub panel_height_m: f64,
}

impl Row {
    pub fn length_m(&self) -> f64 {
        (self.end[0] - self.start[0]).hypot(self.end[1] - self.start[1])
    }

    /// Heading of start -> end, radians from North, clockwise.
    pub fn heading_rad(&self) -> f64 {
        (self.end[1] - self.start[1]).atan2(self.end[0] - self.start[0])
    }

    /// Heading of start -> end, degrees from North, clockwise, in [0, 360).
    pub fn heading_deg(&self) -> f64 {
        let h = self.heading_rad().to_degrees().rem_euclid(360.0);
        // A heading a hair west of north rounds up to 360 itself.
        if h >= 360.0 {
            0.0
        } else {
            h
        }
    }

    /// The footprint's corners, (north, east) metres: along the left edge
    /// (looking from start to end) from start to end, then back along the
    /// right edge.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, e) = (self.start, self.end);
        let len = self.length_m();
        let k = if len > 0.0 {
            self.width_m / 2.0 / len
        } else {
            0.0
        };
        // Half the width to the right, as `cross_track_m` counts it.
        let r = [-(e[1] - s[1]) * k, (e[0] - s[0]) * k];
        [
            [s[0] - r[0], s[1] - r[1]],
            [e[0] - r[0], e[1] - r[1]],
            [e[0] + r[0], e[1] + r[1]],
            [s[0] + r[0], s[1] + r[1]],
        ]
    }

    /// The footprint's corners in WGS84, in the order of
    /// [`Row::corners`], on the plane tangent to the ellipsoid at the
    /// frame's origin (where the rows' north and east are measured).
    pub fn outline(&self, frame: &LocalFrame) -> [GeoPoint; 4] {
        self.corners().map(|[n, e]| frame.to_geo([n, e, 0.0]))
    }

    /// Distance, metres, of point (north, east) along the centre line from
    /// its start (negative before it): with `0..=length_m()`, over the row.
    pub fn along_m(&self, n: f64, e: f64) -> f64 {
        let (dn, de) = (self.end[0] - self.start[0], self.end[1] - self.start[1]);
        ((n - self.start[0]) * dn + (e - self.start[1]) * de) / dn.hypot(de)
    }

    /// Signed distance, metres, of point (north, east) from the centre line:
    /// positive to the right of start -> end.
    pub fn cross_track_m(&self, n: f64, e: f64) -> f64 {
        let (dn, de) = (self.end[0] - self.start[0], self.end[1] - self.start[1]);
        let len = dn.hypot(de);
        ((n - self.start[0]) * -de + (e - self.start[1]) * dn) / len
    }
}

/// A plant: its rows in the local NED frame.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Plant {
    pub rows: Vec<Row>,
}

impl Plant {
    /// A regular plant: `count` parallel rows of `length_m`, heading
    /// `heading_deg`, spaced `pitch_m` centre to centre, the first row's
    /// start at `origin` (north, east), the others offset to its right.
    pub fn regular(
        origin: [f64; 2],
        heading_deg: f64,
        count: usize,
        length_m: f64,
        pitch_m: f64,
        width_m: f64,
        panel_height_m: f64,
    ) -> Self {
        let h = heading_deg.to_radians();
        let (along, right) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
        let rows = (0..count)
            .map(|i| {
                let o = [
                    origin[0] + right[0] * pitch_m * i as f64,
                    origin[1] + right[1] * pitch_m * i as f64,
                ];
                Row {
                    id: format!("R{}", i + 1),
                    start: o,
                    end: [o[0] + along[0] * length_m, o[1] + along[1] * length_m],
                    width_m,
                    panel_height_m,
                }
            })
            .collect();
        Self { rows }
    }

    /// Check every row; the first fault found is named by row index.
    pub fn validate(&self) -> Result<(), PlantError> {
        for (i, r) in self.rows.iter().enumerate() {
            let bad = |what: &str| PlantError::BadRow {
                row: i,
                what: what.to_string(),
            };
            let finite = r.start.iter().chain(&r.end).all(|v| v.is_finite());
            if !finite {
                return Err(bad("coordinates must be finite"));
            }
            if r.length_m() < 0.1 {
                return Err(bad("start and end coincide"));
            }
            if !(r.width_m.is_finite() && r.width_m > 0.0) {
                return Err(bad("width_m must be positive"));
            }
            if !(r.panel_height_m.is_finite() && r.panel_height_m >= 0.0) {
                return Err(bad("panel_height_m must be zero or positive"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regular_plant_rows_are_parallel_and_spaced() {
        let p = Plant::regular([0.0, 0.0], 90.0, 3, 50.0, 6.0, 2.0, 1.0);
        assert_eq!(p.rows.len(), 3);
        p.validate().unwrap();
        // Heading east: the right is south, so row 2 starts 6 m south.
        assert!((p.rows[1].start[0] + 6.0).abs() < 1e-9);
        assert!((p.rows[2].heading_rad().to_degrees() - 90.0).abs() < 1e-9);
        assert!((p.rows[0].length_m() - 50.0).abs() < 1e-9);
    }

    #[test]
    fn cross_track_is_positive_to_the_right() {
        let r = &Plant::regular([0.0, 0.0], 0.0, 1, 50.0, 6.0, 2.0, 1.0).rows[0];
        assert!((r.cross_track_m(10.0, 1.5) - 1.5).abs() < 1e-9);
        assert!((r.cross_track_m(10.0, -2.0) + 2.0).abs() < 1e-9);
        assert!((r.along_m(10.0, 1.5) - 10.0).abs() < 1e-9);
        assert!(r.along_m(-3.0, 0.0) < 0.0);
    }

    #[test]
    fn corners_lie_half_the_width_either_side_in_order() {
        let mut r = Plant::regular([10.0, -5.0], 30.0, 1, 40.0, 6.0, 3.0, 1.0).rows[0].clone();
        let c = r.corners();
        let (a, b) = (
            r.along_m(c[0][0], c[0][1]),
            r.cross_track_m(c[0][0], c[0][1]),
        );
        assert!(a.abs() < 1e-9 && (b + 1.5).abs() < 1e-9);
        let (a, b) = (
            r.along_m(c[1][0], c[1][1]),
            r.cross_track_m(c[1][0], c[1][1]),
        );
        assert!((a - 40.0).abs() < 1e-9 && (b + 1.5).abs() < 1e-9);
        let (a, b) = (
            r.along_m(c[2][0], c[2][1]),
            r.cross_track_m(c[2][0], c[2][1]),
        );
        assert!((a - 40.0).abs() < 1e-9 && (b - 1.5).abs() < 1e-9);
        let (a, b) = (
            r.along_m(c[3][0], c[3][1]),
            r.cross_track_m(c[3][0], c[3][1]),
        );
        assert!(a.abs() < 1e-9 && (b - 1.5).abs() < 1e-9);
        assert!((r.heading_deg() - 30.0).abs() < 1e-9);
        // West of north is just under 360, never negative.
        r.end = [r.start[0] + 10.0, r.start[1] - 10.0];
        assert!((r.heading_deg() - 315.0).abs() < 1e-9);
        r.end = [r.start[0] + 10.0, r.start[1] - 1e-300];
        assert!((0.0..360.0).contains(&r.heading_deg()));
    }

    #[test]
    fn bad_rows_are_named() {
        let mut p = Plant::regular([0.0, 0.0], 0.0, 2, 50.0, 6.0, 2.0, 1.0);
        p.rows[1].width_m = -1.0;
        assert_eq!(
            p.validate().unwrap_err().to_string(),
            "row 1: width_m must be positive"
        );
    }
}
