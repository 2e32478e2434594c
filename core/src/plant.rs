//! The PV plant as a set of rows in the local NED frame (metres, origin at
//! the plant's reference point). A row is its centre line, at the height of
//! the panel surface above the ground, and its width across. The ground
//! station's WGS84 plants and the SITL's world both reduce to this.

use serde::{Deserialize, Serialize};
use thiserror::Error;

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
    fn bad_rows_are_named() {
        let mut p = Plant::regular([0.0, 0.0], 0.0, 2, 50.0, 6.0, 2.0, 1.0);
        p.rows[1].width_m = -1.0;
        assert_eq!(
            p.validate().unwrap_err().to_string(),
            "row 1: width_m must be positive"
        );
    }
}
