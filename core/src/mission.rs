//! The PV-row mission: which rows to fly, in which order and direction, at
//! what height and speed, and what to do at the end.
//!
//! It owns the one mission model that the ground station's planner produces,
//! the wire carries on `rowpilot/<vehicle>/mission`, and the agent's mission
//! runner flies. Rows are given in the plant's local NED frame about
//! `origin` (the plant's reference point), so the agent can place them in
//! the autopilot's own local frame whatever its EKF origin is.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::geodesy::GeoPoint;
use crate::plant::Row;

/// Why a mission was refused; names the field at fault.
#[derive(Debug, Error, PartialEq)]
pub enum MissionError {
    #[error("mission.{field}: {what}")]
    Field { field: String, what: String },
}

fn bad(field: impl Into<String>, what: impl Into<String>) -> MissionError {
    MissionError::Field {
        field: field.into(),
        what: what.into(),
    }
}

/// What the vehicle does after the last row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum EndAction {
    /// Return to launch (fly home at the transit altitude, then land).
    #[default]
    Rtl,
    /// Land where the last row ends.
    Land,
}

/// One row as the mission flies it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct MissionRow {
    /// The row as the map (the plant version the mission was planned on)
    /// has it, in the plant's local NED frame.
    pub row: Row,
    /// Flown end -> start instead of start -> end (serpentine order).
    #[serde(default)]
    pub reverse: bool,
}

impl MissionRow {
    /// Where the vehicle enters the row, (north, east).
    pub fn entry(&self) -> [f64; 2] {
        if self.reverse {
            self.row.end
        } else {
            self.row.start
        }
    }

    /// Where the vehicle leaves the row, (north, east).
    pub fn exit(&self) -> [f64; 2] {
        if self.reverse {
            self.row.start
        } else {
            self.row.end
        }
    }

    /// Flight direction along the row, radians from North, clockwise.
    pub fn course_rad(&self) -> f64 {
        let (a, b) = (self.entry(), self.exit());
        (b[1] - a[1]).atan2(b[0] - a[0])
    }
}

/// A mission over PV rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Mission {
    /// Identifier, unique per ground station (the planner's mission id).
    pub id: String,
    /// The plant's reference point: the origin of the rows' NED frame.
    pub origin: GeoPoint,
    /// Rows in flight order.
    pub rows: Vec<MissionRow>,
    /// Flight height above the panel surface, metres.
    pub height_m: f64,
    /// Ground speed along the rows, m/s.
    pub speed_m_s: f64,
    /// Distance flown before each row's entry along its line, metres: the
    /// vision loop settles here before the first module.
    #[serde(default)]
    pub run_in_m: f64,
    /// Distance flown past each row's exit, metres.
    #[serde(default)]
    pub run_out_m: f64,
    /// Height above the origin for take-off and the transit to the first row
    /// and home, metres; `None`: the row height.
    #[serde(default)]
    pub transit_height_m: Option<f64>,
    /// After the last row.
    #[serde(default)]
    pub end_action: EndAction,
    /// The mission's rows with `other_rows` are every row of the plant
    /// beside them: no row of the plant lies next to one of them that the
    /// mission does not name. The vision side then tells the planned row
    /// from its neighbours by the pattern of the rows in view, the plant's
    /// edge included, when the map is off by about half the row pitch and
    /// position alone cannot.
    #[serde(default)]
    pub rows_complete: bool,
    /// Rows of the plant beside the mission's that it does not fly (a
    /// sortie of a larger plant), in the same frame: where the pattern has
    /// rows besides the ones flown. At most [`MAX_OTHER_ROWS`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub other_rows: Vec<Row>,
}

/// Most rows a mission names beside its own: the pattern looks at the
/// nearest few of each row, and a mission message stays small.
pub const MAX_OTHER_ROWS: usize = 1024;

/// Which stored mission, and which of its sorties, a [`Mission`] is: the
/// ground station's mission id and the 1-based sortie, written in
/// [`Mission::id`] as `m<mission>` for a mission of one sortie and
/// `m<mission>-s<sortie>` otherwise. The vehicle reports it back in its
/// progress and proposals; this is the one place it is written and read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissionRef {
    pub mission: i64,
    /// `None` for a mission of one sortie.
    pub sortie: Option<u32>,
}

impl MissionRef {
    /// The `k`-th (0-based) of `n` sorties of stored mission `mission`.
    pub fn sortie_of(mission: i64, k: usize, n: usize) -> Self {
        Self {
            mission,
            sortie: (n > 1).then(|| u32::try_from(k + 1).unwrap_or(u32::MAX)),
        }
    }
}

impl std::fmt::Display for MissionRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.sortie {
            None => write!(f, "m{}", self.mission),
            Some(k) => write!(f, "m{}-s{k}", self.mission),
        }
    }
}

impl std::str::FromStr for MissionRef {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("mission id {s:?} is not m<id> or m<id>-s<sortie>");
        let rest = s.strip_prefix('m').ok_or_else(bad)?;
        let (mission, sortie) = match rest.split_once("-s") {
            Some((m, k)) => (m, Some(k.parse::<u32>().map_err(|_| bad())?)),
            None => (rest, None),
        };
        let digits = |t: &str| !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit());
        if !digits(mission) || sortie == Some(0) {
            return Err(bad());
        }
        Ok(Self {
            mission: mission.parse().map_err(|_| bad())?,
            sortie,
        })
    }
}

impl Mission {
    /// Check every field; the first fault is named.
    pub fn validate(&self) -> Result<(), MissionError> {
        if self.id.trim().is_empty() {
            return Err(bad("id", "must not be empty"));
        }
        self.origin
            .validate()
            .map_err(|e| bad("origin", e.to_string()))?;
        if self.rows.is_empty() {
            return Err(bad("rows", "a mission needs at least one row"));
        }
        for (i, r) in self.rows.iter().enumerate() {
            crate::plant::Plant {
                rows: vec![r.row.clone()],
            }
            .validate()
            .map_err(|e| bad(format!("rows[{i}]"), e.to_string()))?;
        }
        if self.other_rows.len() > MAX_OTHER_ROWS {
            return Err(bad(
                "other_rows",
                format!("{} rows: at most {MAX_OTHER_ROWS}", self.other_rows.len()),
            ));
        }
        crate::plant::Plant {
            rows: self.other_rows.clone(),
        }
        .validate()
        .map_err(|e| bad("other_rows", e.to_string()))?;
        let positive = |field: &str, v: f64, max: f64| {
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(())
            } else {
                Err(bad(field, format!("must be in (0, {max}], got {v}")))
            }
        };
        positive("height_m", self.height_m, 500.0)?;
        positive("speed_m_s", self.speed_m_s, 25.0)?;
        for (field, v) in [("run_in_m", self.run_in_m), ("run_out_m", self.run_out_m)] {
            if !(v.is_finite() && (0.0..=500.0).contains(&v)) {
                return Err(bad(field, format!("must be in [0, 500], got {v}")));
            }
        }
        if let Some(h) = self.transit_height_m {
            positive("transit_height_m", h, 500.0)?;
        }
        Ok(())
    }

    /// The highest panel surface of the mission's rows, metres above ground.
    pub fn panel_height_m(&self) -> f64 {
        self.rows
            .iter()
            .map(|r| r.row.panel_height_m)
            .fold(0.0, f64::max)
    }

    /// The transit height above the origin, metres.
    pub fn transit_height(&self) -> f64 {
        self.transit_height_m
            .unwrap_or(self.height_m + self.panel_height_m())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Plant;

    pub(crate) fn example() -> Mission {
        let plant = Plant::regular([0.0, 0.0], 30.0, 2, 80.0, 7.5, 3.0, 1.2);
        Mission {
            id: "m1".into(),
            origin: GeoPoint::new(45.4642, 9.19, 120.0).unwrap(),
            rows: plant
                .rows
                .into_iter()
                .enumerate()
                .map(|(i, row)| MissionRow {
                    row,
                    reverse: i % 2 == 1,
                })
                .collect(),
            height_m: 12.0,
            speed_m_s: 3.0,
            run_in_m: 5.0,
            run_out_m: 5.0,
            transit_height_m: None,
            end_action: EndAction::Rtl,
            rows_complete: false,
            other_rows: Vec::new(),
        }
    }

    #[test]
    fn serpentine_rows_enter_at_alternate_ends() {
        let m = example();
        m.validate().unwrap();
        assert_eq!(m.rows[0].entry(), m.rows[0].row.start);
        assert_eq!(m.rows[1].entry(), m.rows[1].row.end);
        assert!((m.rows[0].course_rad().to_degrees() - 30.0).abs() < 1e-9);
        assert!((m.rows[1].course_rad().to_degrees() + 150.0).abs() < 1e-9);
        assert!((m.transit_height() - 13.2).abs() < 1e-9);
    }

    #[test]
    fn bad_missions_name_the_field() {
        let mut m = example();
        m.speed_m_s = 0.0;
        assert!(m.validate().unwrap_err().to_string().contains("speed_m_s"));
        let mut m = example();
        m.rows[1].row.width_m = -1.0;
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("rows[1]") && e.contains("width_m"), "{e}");
        let mut m = example();
        m.rows.clear();
        assert!(m.validate().unwrap_err().to_string().contains("rows"));
        let mut m = example();
        m.origin.lat_deg = 95.0;
        assert!(m.validate().unwrap_err().to_string().contains("origin"));
        // The rows beside: each checked, and a bounded number of them.
        let mut m = example();
        let mut beside = m.rows[0].row.clone();
        beside.end = [f64::NAN, 0.0];
        m.other_rows = vec![beside];
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("other_rows") && e.contains("finite"), "{e}");
        let mut m = example();
        m.other_rows = vec![m.rows[0].row.clone(); MAX_OTHER_ROWS + 1];
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("other_rows") && e.contains("at most"), "{e}");
        // An old message without them still reads.
        let mut v = serde_json::to_value(example()).unwrap();
        v.as_object_mut().unwrap().remove("other_rows");
        let back: Mission = serde_json::from_value(v).unwrap();
        assert!(back.other_rows.is_empty());
    }

    #[test]
    fn mission_refs_read_what_they_write_and_refuse_the_rest() {
        for (text, r) in [
            (
                "m12",
                MissionRef {
                    mission: 12,
                    sortie: None,
                },
            ),
            (
                "m3-s2",
                MissionRef {
                    mission: 3,
                    sortie: Some(2),
                },
            ),
        ] {
            assert_eq!(text.parse::<MissionRef>(), Ok(r));
            assert_eq!(r.to_string(), text);
        }
        assert_eq!(MissionRef::sortie_of(7, 0, 1).to_string(), "m7");
        assert_eq!(MissionRef::sortie_of(7, 1, 3).to_string(), "m7-s2");
        for bad in [
            "",
            "m",
            "12",
            "m-1",
            "m1-s",
            "m1-s0",
            "m1-sx",
            "mx",
            "m1-s2-s3",
            "m99999999999999999999",
        ] {
            let e = bad.parse::<MissionRef>().unwrap_err();
            assert!(e.contains("is not m<id>"), "{bad}: {e}");
        }
    }
}
