//! The plant-level map correction: one rigid motion that lays the map's
//! rows on the true ones, `corrected = R(rotation) p + (north, east)`, the
//! rotation clockwise seen from above (a heading h becomes h + rotation)
//! about the plant's reference point. The agent fits it (its map fit) and
//! applies it to the rows it has still to fly; the ground station applies
//! the same to the plant when an operator approves it.

use crate::plant::Row;
use crate::protocol::{Payload, Proposal};

/// A correction of the map, with its one-sigma uncertainties.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapCorrection {
    pub north_m: f64,
    pub east_m: f64,
    pub rotation_deg: f64,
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
    /// The proposal of correction `c` (the one place a correction is
    /// written into the wire form, as [`MapCorrection::from`] is the one it
    /// is read back from); `magnitude_m`: the largest displacement it makes
    /// at a row point.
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
            north_m: c.north_m,
            east_m: c.east_m,
            rotation_deg: c.rotation_deg,
            sigma_north_m: c.sigma_north_m,
            sigma_east_m: c.sigma_east_m,
            sigma_rotation_deg: c.sigma_rotation_deg,
            rows_used: c.rows_used,
            magnitude_m,
            needs_approval,
        }
    }
}

impl From<&Proposal> for MapCorrection {
    fn from(p: &Proposal) -> Self {
        Self {
            north_m: p.north_m,
            east_m: p.east_m,
            rotation_deg: p.rotation_deg,
            sigma_north_m: p.sigma_north_m,
            sigma_east_m: p.sigma_east_m,
            sigma_rotation_deg: p.sigma_rotation_deg,
            rows_used: p.rows_used,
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
    fn a_correction_reads_back_from_its_proposal() {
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
        assert_eq!(MapCorrection::from(&p), c);
        assert_eq!(
            (p.magnitude_m, p.needs_approval, p.v),
            (4.2, true, Proposal::VERSION)
        );
    }
}
