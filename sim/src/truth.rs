//! Ground truth of a SITL flight: where the vehicle really is relative to the
//! true rows, for tests, for the flight log and for the
//! `rowpilot/sim/truth/<vehicle>` topic.
//!
//! It computes core's [`Truth`] record (true and estimated position, attitude, and
//! the signed cross-track and heading errors to the centre line of the
//! nearest TRUE row: what the vision loop is meant to drive to zero, and what
//! neither the agent nor the autopilot can see) and its CSV log
//! ([`TruthLog`]), written by hand since every field is a number or a row id.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use rowpilot_core::protocol::Payload;
pub use rowpilot_core::protocol::Truth;
use rowpilot_core::{Plant, Row};
use thiserror::Error;

use nalgebra::{UnitQuaternion, Vector3};

use crate::dynamics::VehicleState;

/// The truth of `state` (with the estimate `est_ned`) at `time_s` against
/// `plant`, which should be the true plant. The record is core's wire type
/// [`Truth`], published as is on `rowpilot/sim/truth/<vehicle>`.
pub fn truth_of(time_s: f64, state: &VehicleState, est_ned: [f64; 3], plant: &Plant) -> Truth {
    truth_at(
        time_s,
        state.position_ned_m,
        &state.attitude,
        est_ned,
        plant,
    )
}

/// The truth of a vehicle at `position` (true, plant-frame NED) with
/// `attitude` (body to NED): [`truth_of`] for a vehicle that is not this
/// SITL's (an external autopilot's, from its own simulator).
pub fn truth_at(
    time_s: f64,
    position: Vector3<f64>,
    attitude: &UnitQuaternion<f64>,
    est_ned: [f64; 3],
    plant: &Plant,
) -> Truth {
    let p = position;
    let (roll, pitch, yaw) = attitude.euler_angles();
    let nearest = nearest_row(plant, p.x, p.y);
    Truth {
        v: Truth::VERSION,
        time_s,
        true_ned: p.into(),
        true_rpy_deg: [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()],
        est_ned,
        nearest_row: nearest.map(|r| r.id.clone()),
        cross_track_m: nearest.map(|r| r.cross_track_m(p.x, p.y)),
        heading_error_deg: nearest
            .map(|r| wrap_half_turn_deg((yaw - r.heading_rad()).to_degrees())),
    }
}

/// The row whose centre-line segment passes nearest (north, east); on a tie
/// the first. Segment, not line: past a row's end the neighbouring rows'
/// lines would all be "near".
pub fn nearest_row(plant: &Plant, n: f64, e: f64) -> Option<&Row> {
    plant
        .rows
        .iter()
        .map(|r| (segment_distance(r, n, e), r))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, r)| r)
}

fn segment_distance(r: &Row, n: f64, e: f64) -> f64 {
    let (dn, de) = (r.end[0] - r.start[0], r.end[1] - r.start[1]);
    let len2 = dn * dn + de * de;
    let t = if len2 > 0.0 {
        (((n - r.start[0]) * dn + (e - r.start[1]) * de) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (n - r.start[0] - t * dn).hypot(e - r.start[1] - t * de)
}

/// An angle in degrees wrapped to (-90, 90].
pub fn wrap_half_turn_deg(deg: f64) -> f64 {
    let w = deg.rem_euclid(180.0);
    if w > 90.0 {
        w - 180.0
    } else {
        w
    }
}

/// Why the truth log failed; every variant names the file.
#[derive(Debug, Error)]
pub enum TruthLogError {
    #[error("cannot create truth log {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write truth log {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The CSV header of [`TruthLog`], one column per number of [`Truth`].
pub const TRUTH_CSV_HEADER: &str = "time_s,true_n_m,true_e_m,true_d_m,roll_deg,pitch_deg,yaw_deg,\
est_n_m,est_e_m,est_d_m,nearest_row,cross_track_m,heading_error_deg";

/// A CSV file of [`Truth`] records: a header line, then one line per record.
/// Absent values (no row) are empty fields.
#[derive(Debug)]
pub struct TruthLog {
    path: PathBuf,
    out: BufWriter<File>,
}

impl TruthLog {
    /// Creates (or truncates) the file at `path` and writes the header.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, TruthLogError> {
        let path = path.as_ref().to_path_buf();
        // On some systems opening a directory for writing succeeds until the
        // first write; refuse it up front so the message is the right one.
        if path.is_dir() {
            return Err(TruthLogError::Create {
                source: std::io::Error::new(std::io::ErrorKind::IsADirectory, "is a directory"),
                path,
            });
        }
        let file = File::create(&path).map_err(|source| TruthLogError::Create {
            path: path.clone(),
            source,
        })?;
        let mut log = Self {
            path,
            out: BufWriter::new(file),
        };
        log.write_line(TRUTH_CSV_HEADER)?;
        Ok(log)
    }

    /// The file written to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one record.
    pub fn write(&mut self, t: &Truth) -> Result<(), TruthLogError> {
        let opt = |v: Option<f64>, decimals: usize| {
            v.map_or(String::new(), |v| format!("{v:.decimals$}"))
        };
        let [n, e, d] = t.true_ned;
        let [roll, pitch, yaw] = t.true_rpy_deg;
        let [en, ee, ed] = t.est_ned;
        let line = format!(
            "{:.4},{n:.4},{e:.4},{d:.4},{roll:.3},{pitch:.3},{yaw:.3},{en:.4},{ee:.4},{ed:.4},{},{},{}",
            t.time_s,
            t.nearest_row.as_deref().map_or(String::new(), csv_field),
            opt(t.cross_track_m, 4),
            opt(t.heading_error_deg, 3),
        );
        self.write_line(&line)
    }

    /// Flushes what is buffered; dropping the log flushes too but cannot
    /// report a failure.
    pub fn flush(&mut self) -> Result<(), TruthLogError> {
        self.out.flush().map_err(|source| TruthLogError::Write {
            path: self.path.clone(),
            source,
        })
    }

    fn write_line(&mut self, line: &str) -> Result<(), TruthLogError> {
        writeln!(self.out, "{line}").map_err(|source| TruthLogError::Write {
            path: self.path.clone(),
            source,
        })
    }
}

/// A row id as a CSV field: quoted (RFC 4180) only when it holds a comma, a
/// quote or a line break, which generated ids never do but a plant file's
/// might.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn wrap_to_a_half_turn() {
        for (x, w) in [
            (0.0, 0.0),
            (90.0, 90.0),
            (-90.0, 90.0),
            (91.0, -89.0),
            (180.0, 0.0),
            (-179.0, 1.0),
            (270.0, 90.0),
            (-45.0, -45.0),
        ] {
            assert!((wrap_half_turn_deg(x) - w).abs() < 1e-12, "{x} -> {w}");
        }
    }

    #[test]
    fn cross_track_and_heading_error_to_the_nearest_row() {
        // Rows heading East (90 deg), the second 10 m to the right (south).
        let plant = Plant::regular([0.0, 0.0], 90.0, 2, 50.0, 10.0, 2.0, 1.0);
        let af = crate::dynamics::Airframe::default_quad();
        // 2 m south of row 1, i.e. to its right, heading 100 deg.
        let s = VehicleState::hovering(&af, Vector3::new(-2.0, 20.0, -10.0), 100f64.to_radians());
        let t = truth_of(1.5, &s, [0.0; 3], &plant);
        assert_eq!(t.nearest_row.as_deref(), Some("R1"));
        assert!((t.cross_track_m.unwrap() - 2.0).abs() < 1e-9);
        assert!((t.heading_error_deg.unwrap() - 10.0).abs() < 1e-9);
        // Flying the row the other way (heading -80) is the same error.
        let s = VehicleState::hovering(&af, Vector3::new(-7.0, 20.0, -10.0), -80f64.to_radians());
        let t = truth_of(1.5, &s, [0.0; 3], &plant);
        assert_eq!(t.nearest_row.as_deref(), Some("R2"));
        assert!((t.cross_track_m.unwrap() + 3.0).abs() < 1e-9);
        assert!((t.heading_error_deg.unwrap() - 10.0).abs() < 1e-9);
        let json = serde_json::to_value(&t).unwrap();
        assert_eq!(json["v"], 1);
        assert_eq!(json["nearest_row"], "R2");
        assert_eq!(json["true_ned"][2], -10.0);

        let none = truth_of(0.0, &s, [0.0; 3], &Plant::default());
        assert_eq!(none.nearest_row, None);
        assert!(serde_json::to_value(&none).unwrap()["cross_track_m"].is_null());
    }

    #[test]
    fn awkward_ids_are_quoted() {
        assert_eq!(csv_field("R1"), "R1");
        assert_eq!(csv_field("a,\"b\""), "\"a,\"\"b\"\"\"");
    }
}
