//! The row's offset as the autopilot sees it, estimated through its drift:
//! a two-state Kalman filter (docs/guidance.md, "Rejecting GNSS drift").
//!
//! It owns one row's estimate of `m`, the true row's lateral offset from
//! the row line in the autopilot's frame (`o + b`: the map's error and the
//! estimate's GNSS error across the row), and of its rate `r`. Every
//! sighting measures `m` directly at its frame's exposure time (the
//! vehicle's estimated position then plus the line seen from it); the
//! filter is fed in exposure time and predicts `m` to the time a set-point
//! is sent, which removes the camera-to-set-point latency to first order.
//!
//! Model (per unit of time, `D = 2 sigma^2 / tau` the GNSS bias's diffusion):
//!
//! ```text
//! m' = r + w_m,   E[w_m^2] = offset_walk       (white: GNSS noise the estimate lets through)
//! r' = w_r,       E[w_r^2] = D / lag^2         (the bias, smoothed by the estimator of time constant `lag`)
//! z  = m + v,     E[v^2]   = sighting_sigma^2  (the detector, the pose at the frame's time)
//! ```
//!
//! A Gauss-Markov bias of diffusion `D` seen through a first-order
//! estimator of time constant `lag` has a rate that changes, over times
//! shorter than `lag`, like a random walk of diffusion `D / lag^2`; that
//! is the rate state. A rotated map row adds a constant rate (its slope
//! times the speed), which a random-walk rate follows without a bias. The
//! filter's gains, and so the loop's bandwidth, follow from these numbers;
//! none is tuned by hand.

use serde::{Deserialize, Serialize};

use super::GuidanceError;

/// The drift model the filter is built on. Defaults are the fastest drift
/// of the ranges the guidance is swept over (GNSS bias sigma 3 m,
/// correlation time 30 s) and the SITL estimator's 2 s lag: a filter tuned
/// for a faster drift than the flight's loses little (docs/guidance.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriftConfig {
    /// Standard deviation of the GNSS bias expected, metres.
    pub drift_sigma_m: f64,
    /// Its correlation time, seconds.
    pub drift_tau_s: f64,
    /// Time constant of the autopilot's position estimate following GNSS,
    /// seconds: the bias reaches the estimate through it.
    pub estimate_lag_s: f64,
    /// White random walk of the offset, m^2/s.
    pub offset_walk_m2_s: f64,
    /// Standard deviation of one sighting's offset, metres.
    pub sighting_sigma_m: f64,
}

impl Default for DriftConfig {
    fn default() -> Self {
        Self {
            drift_sigma_m: 3.0,
            drift_tau_s: 30.0,
            estimate_lag_s: 2.0,
            offset_walk_m2_s: 0.01,
            sighting_sigma_m: 0.1,
        }
    }
}

impl DriftConfig {
    /// The GNSS bias's diffusion, `2 sigma^2 / tau`, m^2/s.
    pub fn diffusion_m2_s(&self) -> f64 {
        2.0 * self.drift_sigma_m.powi(2) / self.drift_tau_s
    }

    /// Stationary variance of the offset's rate, (m/s)^2: the spread the
    /// rate starts from.
    fn rate_var(&self) -> f64 {
        self.diffusion_m2_s() / (2.0 * self.estimate_lag_s)
    }

    /// Diffusion of the offset's rate, (m/s)^2 per second.
    fn rate_diffusion(&self) -> f64 {
        self.diffusion_m2_s() / self.estimate_lag_s.powi(2)
    }

    /// Check every field; the error names it as `guidance.<field>`.
    pub fn validate(&self) -> Result<(), GuidanceError> {
        let check = super::check_field;
        let c = self;
        check(
            "drift_sigma_m",
            c.drift_sigma_m,
            c.drift_sigma_m > 0.0 && c.drift_sigma_m <= 100.0,
            "above 0 and at most 100 m",
        )?;
        check(
            "drift_tau_s",
            c.drift_tau_s,
            c.drift_tau_s >= 1.0 && c.drift_tau_s <= 100_000.0,
            "between 1 and 100000 s",
        )?;
        check(
            "estimate_lag_s",
            c.estimate_lag_s,
            c.estimate_lag_s >= 0.05 && c.estimate_lag_s <= 60.0,
            "between 0.05 and 60 s",
        )?;
        check(
            "offset_walk_m2_s",
            c.offset_walk_m2_s,
            (0.0..=100.0).contains(&c.offset_walk_m2_s),
            "between 0 and 100 m^2/s",
        )?;
        check(
            "sighting_sigma_m",
            c.sighting_sigma_m,
            c.sighting_sigma_m >= 0.001 && c.sighting_sigma_m <= 10.0,
            "between 0.001 and 10 m",
        )?;
        Ok(())
    }
}

/// The filter: state `[m, r]` at time `t`, covariance `p`.
#[derive(Debug, Clone, PartialEq)]
pub struct OffsetFilter {
    cfg: DriftConfig,
    t: f64,
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

impl OffsetFilter {
    /// Started by the first sighting `z_m` (exposure time `t`): the offset
    /// known to the sighting's accuracy, the rate to its stationary spread.
    /// The configuration is used as given: validate it first.
    pub fn new(cfg: DriftConfig, t: f64, z_m: f64) -> OffsetFilter {
        OffsetFilter {
            cfg,
            t,
            x: [z_m, 0.0],
            p: [[cfg.sighting_sigma_m.powi(2), 0.0], [0.0, cfg.rate_var()]],
        }
    }

    /// The offset predicted at `t` (seconds, the same clock as the
    /// sightings'; before the last sighting, the last estimate).
    pub fn predict(&self, t: f64) -> f64 {
        self.predict_within(t, f64::INFINITY)
    }

    /// The offset predicted at `t`, the rate carried at most `horizon_s`
    /// past the last sighting and the offset held from there. The rate is
    /// a random walk only over times shorter than the estimate's lag, and
    /// part of it is the map row's slope times the speed along, which
    /// stops when the vehicle stops: carried on through a long gap (the
    /// row out of view while the camera looks from higher up) it walks the
    /// correction off a row that has not moved.
    pub fn predict_within(&self, t: f64, horizon_s: f64) -> f64 {
        let dt = (t - self.t).min(horizon_s);
        if !(dt.is_finite() && dt > 0.0) {
            return self.x[0];
        }
        self.x[0] + dt * self.x[1]
    }

    /// Standard deviation of the offset predicted at `t`, metres.
    pub fn sigma_at(&self, t: f64) -> f64 {
        let mut g = self.clone();
        g.propagate(t);
        g.p[0][0].max(0.0).sqrt()
    }

    fn propagate(&mut self, t: f64) {
        let dt = t - self.t;
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let c = &self.cfg;
        // The exact discretisation of the model over dt.
        let q = c.rate_diffusion();
        let qmm = q * dt.powi(3) / 3.0 + c.offset_walk_m2_s * dt;
        let qmr = q * dt * dt / 2.0;
        let qrr = q * dt;
        let p = self.p;
        // F P F^T with F = [[1, dt], [0, 1]].
        let p00 = p[0][0] + 2.0 * dt * p[0][1] + dt * dt * p[1][1];
        let p01 = p[0][1] + dt * p[1][1];
        let p11 = p[1][1];
        self.p = [[p00 + qmm, p01 + qmr], [p01 + qmr, p11 + qrr]];
        self.x = [self.x[0] + dt * self.x[1], self.x[1]];
        self.t = t;
    }

    /// A sighting `z_m` of the offset at exposure time `t`. A sighting
    /// older than the last one is used as if taken at the last one's time
    /// (frames arrive in order; this only guards the state). Returns the
    /// innovation, metres.
    pub fn update(&mut self, t: f64, z_m: f64) -> f64 {
        if !(t.is_finite() && z_m.is_finite()) {
            return 0.0;
        }
        self.propagate(t);
        let r = self.cfg.sighting_sigma_m.powi(2);
        let p = self.p;
        let s = p[0][0] + r;
        let k = [p[0][0] / s, p[1][0] / s];
        let innovation = z_m - self.x[0];
        self.x = [self.x[0] + k[0] * innovation, self.x[1] + k[1] * innovation];
        // Joseph-free form; symmetric by construction for a scalar update.
        let p00 = (1.0 - k[0]) * p[0][0];
        let p01 = (1.0 - k[0]) * p[0][1];
        let p11 = p[1][1] - k[1] * p[0][1];
        self.p = [[p00, p01], [p01, p11]];
        innovation
    }

    /// The offset at the last sighting, metres.
    pub fn offset_m(&self) -> f64 {
        self.x[0]
    }

    /// The offset's rate, m/s.
    pub fn rate_m_s(&self) -> f64 {
        self.x[1]
    }

    /// Gain on the offset of the next sighting `dt` after the last,
    /// were it in steady state: the share of each frame's innovation taken.
    pub fn gain_after(&self, dt: f64) -> f64 {
        let mut g = self.clone();
        g.propagate(self.t + dt);
        g.p[0][0] / (g.p[0][0] + self.cfg.sighting_sigma_m.powi(2))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Normal deviates from a small xorshift (Box-Muller): the model test
    /// needs no better.
    pub(crate) struct Normal(u64);
    impl Normal {
        pub(crate) fn new(seed: u64) -> Normal {
            // splitmix64 of the seed: nearby seeds give unrelated streams.
            let mut z = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            Normal((z ^ (z >> 31)) | 1)
        }
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        pub(crate) fn next(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    #[test]
    fn a_constant_offset_is_found_and_held() {
        let mut f = OffsetFilter::new(DriftConfig::default(), 0.0, 2.0);
        let mut n = Normal::new(3);
        for k in 1..300 {
            f.update(k as f64 / 15.0, 2.5 + 0.05 * n.next());
        }
        assert!((f.offset_m() - 2.5).abs() < 0.08, "{}", f.offset_m());
        assert!(f.rate_m_s().abs() < 0.1, "{}", f.rate_m_s());
        // Steady state: each frame's innovation is taken by about half.
        let g = f.gain_after(1.0 / 15.0);
        eprintln!("steady gain per frame at 15 fps: {g:.3}");
        assert!(g > 0.2 && g < 0.8, "{g}");
    }

    #[test]
    fn a_ramp_is_followed_without_lag_and_predicted_ahead() {
        // A map rotated by 3 degrees, flown at 3 m/s: the offset grows by
        // 0.157 m/s. A first-order lag of 1 s would trail it by 0.157 m.
        let rate = 3.0 * 3f64.to_radians().tan();
        let mut f = OffsetFilter::new(DriftConfig::default(), 0.0, 0.0);
        for k in 1..300 {
            let t = k as f64 / 15.0;
            f.update(t, rate * t);
        }
        let t = 299.0 / 15.0;
        assert!((f.rate_m_s() - rate).abs() < 0.01, "{}", f.rate_m_s());
        let ahead = f.predict(t + 0.2);
        assert!(
            (ahead - rate * (t + 0.2)).abs() < 0.01,
            "{ahead} vs {}",
            rate * (t + 0.2)
        );
        assert!(f.sigma_at(t + 0.2) > f.sigma_at(t));
    }

    #[test]
    fn the_rate_is_carried_over_the_horizon_only() {
        let rate = 0.3;
        let mut f = OffsetFilter::new(DriftConfig::default(), 0.0, 0.0);
        for k in 1..150 {
            let t = k as f64 / 15.0;
            f.update(t, rate * t);
        }
        let t = 149.0 / 15.0;
        let held = f.predict_within(t + 1.0, 1.0);
        assert!((held - rate * (t + 1.0)).abs() < 0.02, "{held}");
        // Fourteen seconds without a sighting: held where the horizon
        // ends, not walked on by the rate (4.2 m further).
        assert_eq!(f.predict_within(t + 14.0, 1.0), held);
        assert!((f.predict(t + 14.0) - rate * (t + 14.0)).abs() < 0.1);
        assert_eq!(f.predict_within(t - 1.0, 1.0), f.offset_m());
    }

    #[test]
    fn hostile_input_leaves_the_state_alone() {
        let mut f = OffsetFilter::new(DriftConfig::default(), 1.0, 1.0);
        let before = f.clone();
        assert_eq!(f.update(f64::NAN, 3.0), 0.0);
        assert_eq!(f.update(2.0, f64::INFINITY), 0.0);
        assert_eq!(f, before);
        // A frame older than the last: no propagation backwards.
        f.update(0.5, 1.2);
        assert_eq!(f.t, 1.0);
        assert!(f.predict(f64::NAN).is_finite());
        // A long gap: the offset's spread grows, and stays finite.
        let s = f.sigma_at(1e6);
        assert!(s.is_finite() && s > 1.0, "{s}");
    }

    #[test]
    fn bad_drift_models_are_named() {
        let d = DriftConfig::default();
        d.validate().unwrap();
        for (c, field) in [
            (
                DriftConfig {
                    drift_sigma_m: 0.0,
                    ..d
                },
                "guidance.drift_sigma_m",
            ),
            (
                DriftConfig {
                    drift_tau_s: f64::INFINITY,
                    ..d
                },
                "guidance.drift_tau_s",
            ),
            (
                DriftConfig {
                    estimate_lag_s: 0.0,
                    ..d
                },
                "guidance.estimate_lag_s",
            ),
            (
                DriftConfig {
                    offset_walk_m2_s: -1.0,
                    ..d
                },
                "guidance.offset_walk_m2_s",
            ),
            (
                DriftConfig {
                    sighting_sigma_m: 1e9,
                    ..d
                },
                "guidance.sighting_sigma_m",
            ),
        ] {
            let msg = c.validate().unwrap_err().to_string();
            assert!(msg.contains(field), "{field}: {msg}");
        }
    }
}
