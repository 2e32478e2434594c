//! The plant-level map correction: one rigid motion that lays the map's
//! rows on the true ones, `corrected = R(rotation) p + (north, east)`, the
//! rotation clockwise seen from above (a heading h becomes h + rotation)
//! about the plant's reference point. The agent fits it (its map fit) and
//! applies it to the rows it has still to fly; the ground station applies
//! the same to the plant when an operator approves it.

use serde::{Deserialize, Serialize};

use crate::plant::Row;
use crate::protocol::{Payload, Proposal};

/// A correction of the map, with its one-sigma uncertainties: what the
/// agent's map fit estimates and what a [`Proposal`] carries (its fields
/// at the proposal's top level on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct MapCorrection {
    pub north_m: f64,
    pub east_m: f64,
    pub rotation_deg: f64,
    /// One-sigma uncertainties.
    pub sigma_north_m: f64,
    pub sigma_east_m: f64,
    pub sigma_rotation_deg: f64,
    /// Distinct rows that contributed observations.
    pub rows_used: usize,
}

/// `p` (north, east) rotated by `theta` [rad], clockwise seen from above.
pub fn rotate(theta: f64, p: [f64; 2]) -> [f64; 2] {
    let (s, c) = theta.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1]]
}

impl MapCorrection {
    /// The corrected position of the plant-frame point `p_ne` (north, east).
    pub fn apply(&self, p_ne: [f64; 2]) -> [f64; 2] {
        let r = rotate(self.rotation_deg.to_radians(), p_ne);
        [r[0] + self.north_m, r[1] + self.east_m]
    }

    /// `row` moved by the correction (its ends; width and height stay).
    pub fn apply_row(&self, row: &Row) -> Row {
        Row {
            start: self.apply(row.start),
            end: self.apply(row.end),
            ..row.clone()
        }
    }

    /// Largest displacement the correction makes at the given points,
    /// metres (0 for none).
    pub fn magnitude_m(&self, points: &[[f64; 2]]) -> f64 {
        points
            .iter()
            .map(|&p| {
                let q = self.apply(p);
                (q[0] - p[0]).hypot(q[1] - p[1])
            })
            .fold(0.0, f64::max)
    }
}

impl Proposal {
    /// The proposal of correction `c`; `magnitude_m`: the largest
    /// displacement it makes at a row point.
    pub fn of(
        id: String,
        time_s: f64,
        mission_id: String,
        c: &MapCorrection,
        magnitude_m: f64,
        needs_approval: bool,
    ) -> Proposal {
        Proposal {
            v: Proposal::VERSION,
            id,
            time_s,
            mission_id,
            correction: *c,
            magnitude_m,
            needs_approval,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quarter_turn_clockwise_then_a_move() {
        let c = MapCorrection {
            north_m: 1.0,
            east_m: -2.0,
            rotation_deg: 90.0,
            sigma_north_m: 0.0,
            sigma_east_m: 0.0,
            sigma_rotation_deg: 0.0,
            rows_used: 1,
        };
        // North turns to east (clockwise seen from above), then moves.
        let q = c.apply([10.0, 0.0]);
        assert!(
            (q[0] - 1.0).abs() < 1e-12 && (q[1] - 8.0).abs() < 1e-12,
            "{q:?}"
        );
        assert!((c.magnitude_m(&[[0.0, 0.0]]) - 5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn a_proposal_carries_its_correction() {
        let c = MapCorrection {
            north_m: 1.5,
            east_m: -2.5,
            rotation_deg: 0.7,
            sigma_north_m: 0.1,
            sigma_east_m: 0.2,
            sigma_rotation_deg: 0.03,
            rows_used: 3,
        };
        let p = Proposal::of("m1-p0".into(), 12.0, "m1".into(), &c, 4.2, true);
        assert_eq!(p.correction, c);
        assert_eq!(
            (p.magnitude_m, p.needs_approval, p.v),
            (4.2, true, Proposal::VERSION)
        );
    }
}
