//! The plant-level map correction: one rigid motion (translation and a
//! rotation about the plant origin) that lays the map's rows on the rows the
//! camera saw, fitted over all rows flown.
//!
//! It owns the observations (lateral offsets of the true rows from the map
//! rows at points along them) and the weighted least-squares fit with a
//! Gaussian prior (zero correction) as regularisation. Observability: a
//! lateral offset constrains only the component of the translation normal
//! to its row, plus the rotation (through the offset's change along the
//! row). With parallel rows, the translation along the rows is not
//! observable at all; the prior keeps it at zero and its reported sigma
//! stays at the prior's (docs/guidance.md, "Map fit").

use std::collections::BTreeSet;

use nalgebra::{Matrix3, Vector3};

/// One lateral offset seen on a map row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapObservation {
    /// Plant-frame point on a map row, (north, east) metres.
    pub map_point_ne: [f64; 2],
    /// Direction of that map row, radians from North clockwise.
    pub row_direction_rad: f64,
    /// True row minus map row along the row's right normal at that point,
    /// metres.
    pub offset_m: f64,
    /// Standard deviation of `offset_m`, metres (> 0).
    pub sigma_m: f64,
}

use rowpilot_core::correction::rotate;
pub use rowpilot_core::MapCorrection;

/// Accumulates observations and fits a [`MapCorrection`].
#[derive(Debug, Clone)]
pub struct MapFit {
    prior_sigma_m: f64,
    prior_sigma_rad: f64,
    obs: Vec<MapObservation>,
    rows: BTreeSet<String>,
}

impl MapFit {
    /// `prior_sigma_m`: a priori standard deviation of the translation in
    /// each axis; `prior_sigma_deg`: of the rotation. Non-positive or
    /// non-finite values are replaced by 1e3 (an uninformative prior).
    pub fn new(prior_sigma_m: f64, prior_sigma_deg: f64) -> MapFit {
        let pos = |v: f64| if v.is_finite() && v > 0.0 { v } else { 1e3 };
        MapFit {
            prior_sigma_m: pos(prior_sigma_m),
            prior_sigma_rad: pos(prior_sigma_deg).to_radians(),
            obs: Vec::new(),
            rows: BTreeSet::new(),
        }
    }

    /// Add one observation on row `row_id`; non-finite ones or ones with a
    /// non-positive sigma are ignored. Observations are treated as
    /// independent: pass few per row (e.g. one per few metres), or inflate
    /// `sigma_m` for those sharing a GNSS bias.
    pub fn add(&mut self, row_id: &str, obs: MapObservation) {
        let ok = [
            obs.map_point_ne[0],
            obs.map_point_ne[1],
            obs.row_direction_rad,
            obs.offset_m,
            obs.sigma_m,
        ]
        .iter()
        .all(|v| v.is_finite())
            && obs.sigma_m > 0.0;
        if ok {
            self.obs.push(obs);
            self.rows.insert(row_id.to_string());
        }
    }

    /// Number of observations kept.
    pub fn len(&self) -> usize {
        self.obs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    /// Gauss-Newton on the exact model, returning the estimate (north, east,
    /// rotation rad) and its covariance.
    fn solve(&self) -> Option<(Vector3<f64>, Matrix3<f64>)> {
        if self.obs.is_empty() {
            return None;
        }
        let prior = Matrix3::from_diagonal(&Vector3::new(
            self.prior_sigma_m.powi(-2),
            self.prior_sigma_m.powi(-2),
            self.prior_sigma_rad.powi(-2),
        ));
        let mut x = Vector3::zeros();
        let mut cov = Matrix3::zeros();
        for _ in 0..8 {
            // Residual of one observation: the true point q = p + offset *
            // n(psi) must lie on the corrected row, the line through
            // R(theta) p + t with direction psi + theta:
            // f = (q - R p - t) . n(psi + theta).
            let mut h = prior;
            let mut g = -(prior * x);
            for o in &self.obs {
                let (p, psi) = (o.map_point_ne, o.row_direction_rad);
                let n0 = [-psi.sin(), psi.cos()];
                let q = [p[0] + o.offset_m * n0[0], p[1] + o.offset_m * n0[1]];
                let th = x[2];
                let rp = rotate(th, p);
                let w = [q[0] - rp[0] - x[0], q[1] - rp[1] - x[1]];
                let n = [-(psi + th).sin(), (psi + th).cos()];
                let f = w[0] * n[0] + w[1] * n[1];
                // Derivatives: df/dt = -n; df/dtheta = -(dR/dtheta p) . n +
                // w . dn/dtheta, with dR/dtheta p = (-rp_e, rp_n) and
                // dn/dtheta = -u(psi + theta).
                let drp = [-rp[1], rp[0]];
                let u = [(psi + th).cos(), (psi + th).sin()];
                let j = Vector3::new(
                    -n[0],
                    -n[1],
                    -(drp[0] * n[0] + drp[1] * n[1]) - (w[0] * u[0] + w[1] * u[1]),
                );
                let wgt = o.sigma_m.powi(-2);
                h += j * j.transpose() * wgt;
                g -= j * f * wgt;
            }
            let hinv = h.try_inverse()?;
            let dx = hinv * g;
            x += dx;
            cov = hinv;
            if dx.norm() < 1e-12 {
                break;
            }
        }
        Some((x, cov))
    }

    /// Weighted least squares of (north, east, rotation) with the prior as
    /// regularisation; `None` without observations.
    pub fn estimate(&self) -> Option<MapCorrection> {
        let (x, cov) = self.solve()?;
        Some(MapCorrection {
            north_m: x[0],
            east_m: x[1],
            rotation_deg: x[2].to_degrees(),
            sigma_north_m: cov[(0, 0)].sqrt(),
            sigma_east_m: cov[(1, 1)].sqrt(),
            sigma_rotation_deg: cov[(2, 2)].sqrt().to_degrees(),
            rows_used: self.rows.len(),
        })
    }

    /// Covariance of the estimate, (north m, east m, rotation rad).
    pub fn covariance(&self) -> Option<[[f64; 3]; 3]> {
        let (_, c) = self.solve()?;
        Some([
            [c[(0, 0)], c[(0, 1)], c[(0, 2)]],
            [c[(1, 0)], c[(1, 1)], c[(1, 2)]],
            [c[(2, 0)], c[(2, 1)], c[(2, 2)]],
        ])
    }

    /// Standard deviation of the translation along a direction (radians
    /// from North clockwise), metres: along the rows it stays at the prior's
    /// when the rows are parallel.
    pub fn sigma_along_m(&self, direction_rad: f64) -> Option<f64> {
        let c = self.covariance()?;
        let u = [direction_rad.cos(), direction_rad.sin()];
        let v = u[0] * u[0] * c[0][0] + 2.0 * u[0] * u[1] * c[0][1] + u[1] * u[1] * c[1][1];
        Some(v.sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rowpilot_core::{Plant, Row};

    /// A small deterministic generator of N(0, 1) samples (xorshift +
    /// Box-Muller), so the test needs no extra dependency.
    pub(crate) struct Noise(u64);
    impl Noise {
        pub(crate) fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        pub(crate) fn gauss(&mut self) -> f64 {
            let (a, b) = (self.uniform().max(1e-300), self.uniform());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        }
    }

    /// The SITL's map error (sim/src/scenario.rs `map_plant`).
    fn map_of(true_plant: &Plant, t: [f64; 2], rot_deg: f64) -> Plant {
        let (s, c) = rot_deg.to_radians().sin_cos();
        let moved = |[n, e]: [f64; 2]| [c * n - s * e + t[0], s * n + c * e + t[1]];
        let mut p = true_plant.clone();
        for r in &mut p.rows {
            r.start = moved(r.start);
            r.end = moved(r.end);
        }
        p
    }

    /// Lateral displacement of the true row from the map row at the map
    /// point `p`, along the map row's right normal.
    fn offset_at(map_row: &Row, true_row: &Row, p: [f64; 2]) -> f64 {
        let psi = map_row.heading_rad();
        let n = [-psi.sin(), psi.cos()];
        // Intersect p + s n with the true row: cross_track(p + s n) = 0.
        let c0 = true_row.cross_track_m(p[0], p[1]);
        let c1 = true_row.cross_track_m(p[0] + n[0], p[1] + n[1]);
        -c0 / (c1 - c0)
    }

    #[test]
    fn fit_lays_the_map_on_the_true_rows() {
        let truth = Plant::regular([0.0, 0.0], 30.0, 4, 80.0, 7.5, 3.0, 1.2);
        let map = map_of(&truth, [1.0, 4.0], 1.5);
        let (prior_m, prior_deg) = (10.0, 5.0);
        let mut fit = MapFit::new(prior_m, prior_deg);
        let mut noise = Noise(0x9e3779b97f4a7c15);
        let sigma = 0.15;
        for (m, t) in map.rows.iter().zip(&truth.rows) {
            for k in 0..=40 {
                let f = k as f64 / 40.0;
                let p = [
                    m.start[0] + f * (m.end[0] - m.start[0]),
                    m.start[1] + f * (m.end[1] - m.start[1]),
                ];
                fit.add(
                    &m.id,
                    MapObservation {
                        map_point_ne: p,
                        row_direction_rad: m.heading_rad(),
                        offset_m: offset_at(m, t, p) + sigma * noise.gauss(),
                        sigma_m: sigma,
                    },
                );
            }
        }
        let corr = fit.estimate().unwrap();
        assert_eq!(corr.rows_used, 4);
        // The corrected map row ends lie on the true rows.
        let mut worst: f64 = 0.0;
        for (m, t) in map.rows.iter().zip(&truth.rows) {
            for p in [m.start, m.end] {
                let q = corr.apply(p);
                worst = worst.max(t.cross_track_m(q[0], q[1]).abs());
            }
        }
        eprintln!(
            "map fit: row ends {worst:.4} m off; {corr:?}; sigma along {:.3} m, across {:.4} m",
            fit.sigma_along_m(30f64.to_radians()).unwrap(),
            fit.sigma_along_m(120f64.to_radians()).unwrap()
        );
        assert!(
            worst < 0.08,
            "corrected row ends {worst:.4} m off the true rows"
        );
        // The rotation is observed: the ideal correction is -1.5 degrees.
        assert!(
            (corr.rotation_deg + 1.5).abs() < 3.0 * corr.sigma_rotation_deg.max(0.01),
            "rotation {} +- {}",
            corr.rotation_deg,
            corr.sigma_rotation_deg
        );
        assert!(corr.sigma_rotation_deg < 0.05, "{corr:?}");
        // Across the rows the translation is known to a few cm; along them
        // not at all: its sigma stays at the prior's.
        let psi = 30f64.to_radians();
        let along = fit.sigma_along_m(psi).unwrap();
        let across = fit
            .sigma_along_m(psi + std::f64::consts::FRAC_PI_2)
            .unwrap();
        assert!(
            (along - prior_m).abs() < 0.01 * prior_m,
            "along sigma {along}"
        );
        assert!(across < 0.05, "across sigma {across}");
        let total = corr.sigma_north_m.hypot(corr.sigma_east_m);
        assert!((total - prior_m).abs() < 0.02 * prior_m, "{corr:?}");
        // The along-row translation stays near the prior mean (zero): it is
        // not the simulated one.
        let ideal_t = rotate(-1.5f64.to_radians(), [1.0, 4.0]);
        let ideal_along = -(ideal_t[0] * psi.cos() + ideal_t[1] * psi.sin());
        let fitted_along = corr.north_m * psi.cos() + corr.east_m * psi.sin();
        assert!(
            fitted_along.abs() < 1.0 && ideal_along.abs() > 2.0,
            "{fitted_along} {ideal_along}"
        );
        assert!(corr.magnitude_m(&[map.rows[0].start]) > 2.0);
    }

    #[test]
    fn no_observations_no_estimate_and_apply_convention() {
        assert!(MapFit::new(5.0, 2.0).estimate().is_none());
        let c = MapCorrection {
            north_m: 1.0,
            east_m: 0.0,
            rotation_deg: 90.0,
            sigma_north_m: 0.0,
            sigma_east_m: 0.0,
            sigma_rotation_deg: 0.0,
            rows_used: 0,
        };
        // North (heading 0) turns to East (heading 90): clockwise from above.
        let q = c.apply([1.0, 0.0]);
        assert!((q[0] - 1.0).abs() < 1e-12 && (q[1] - 1.0).abs() < 1e-12);
        assert!((c.magnitude_m(&[[0.0, 0.0], [1.0, 0.0]]) - 1.0).abs() < 1e-12);
    }
}
