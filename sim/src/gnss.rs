//! The SITL's GNSS receiver and the position estimate the autopilot flies
//! on (thesis, 5.3.3, GNSS noise model).
//!
//! It owns the error of a GNSS fix and how that error reaches the vehicle.
//! Per axis (north, east, down) a fix is the true position plus
//! - a first-order Gauss-Markov process, the slowly wandering bias
//!   ("random walk") that makes a real multirotor drift by a metre or two
//!   over minutes: `x_{k+1} = exp(-dt/tau) x_k + sigma sqrt(1 - exp(-2 dt/tau)) w_k`,
//!   with `sigma` the standard deviation of the stationary process and `tau`
//!   its correlation time;
//! - white noise of standard deviation `white_sigma_m`, fresh at every fix.
//!
//! Each fix also reports the velocity (the receiver's Doppler: the truth
//! plus white noise), which carries none of the position's bias.
//!
//! Fixes come at the GNSS rate (5-10 Hz), and every draw is deterministic
//! from a seed (ChaCha8). [`PositionEstimator`] then smooths the fixes as the
//! autopilot's EKF would (its height from the barometer when given, as
//! PX4 and ArduPilot take it by default, not from the fix's down): it follows the vehicle's acceleration between
//! fixes and pulls towards each fix's position and velocity, so the white
//! noise is filtered out and the velocity stays the vehicle's, but
//! the Gauss-Markov bias, which no onboard sensor can observe, goes straight
//! into the estimate. That bias is the error the vision loop exists to
//! remove.
//!
//! The model is the one the thesis names in its 5.3.3; its parameters and
//! defaults are chosen to span the drift of consumer receivers (docs/sim.md).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// ChaCha stream of the GNSS draws, so that other users of the scenario
/// seed (wind gusts, ...) get sequences independent of these.
const GNSS_STREAM: u64 = 0x6e55;

/// ChaCha stream of the fixes' velocity noise: its own, so that adding
/// the velocity left every position draw of a seed as it was.
const GNSS_VELOCITY_STREAM: u64 = 0x6e56;

/// Highest GNSS rate accepted, Hz: faster is a configuration mistake for
/// any receiver a multirotor carries.
pub const MAX_RATE_HZ: f64 = 100.0;

/// Why a GNSS configuration was refused; names the field at fault.
pub type GnssError = rowpilot_core::OutOfRange;

/// The GNSS error model, as the scenario file's `[gnss]` section writes it.
/// The same parameters apply to north, east and down.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssConfig {
    /// Standard deviation of the stationary Gauss-Markov bias, metres.
    pub random_walk_sigma_m: f64,
    /// Correlation time of the bias, seconds.
    pub correlation_time_s: f64,
    /// Standard deviation of the white noise of each fix, metres.
    pub white_sigma_m: f64,
    /// Fixes per second.
    pub rate_hz: f64,
    /// Standard deviation of each fix's velocity (Doppler), m/s per axis.
    /// A receiver's velocity carries none of the position's bias: the
    /// estimate's velocity follows the vehicle's, not the drift.
    pub velocity_sigma_m_s: f64,
}

impl Default for GnssConfig {
    fn default() -> Self {
        Self {
            random_walk_sigma_m: 1.5,
            correlation_time_s: 120.0,
            white_sigma_m: 0.2,
            rate_hz: 10.0,
            // A u-blox M8/M9's speed accuracy.
            velocity_sigma_m_s: 0.05,
        }
    }
}

impl GnssConfig {
    pub fn validate(&self) -> Result<(), GnssError> {
        let check = |field: &'static str, ok, what, value| GnssError::check(field, ok, what, value);
        let sigma = self.random_walk_sigma_m;
        check(
            "random_walk_sigma_m",
            sigma.is_finite() && sigma >= 0.0,
            "zero or positive",
            sigma,
        )?;
        let tau = self.correlation_time_s;
        check(
            "correlation_time_s",
            tau.is_finite() && tau > 0.0,
            "positive",
            tau,
        )?;
        let white = self.white_sigma_m;
        check(
            "white_sigma_m",
            white.is_finite() && white >= 0.0,
            "zero or positive",
            white,
        )?;
        let rate = self.rate_hz;
        check(
            "rate_hz",
            rate.is_finite() && rate > 0.0 && rate <= MAX_RATE_HZ,
            "positive and at most 100",
            rate,
        )?;
        let vel = self.velocity_sigma_m_s;
        check(
            "velocity_sigma_m_s",
            vel.is_finite() && (0.0..=10.0).contains(&vel),
            "between 0 and 10",
            vel,
        )
    }

    /// Time between fixes, seconds.
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// A first-order Gauss-Markov process, advanced with its exact
/// discretisation so that any step `dt` gives the same statistics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussMarkov {
    /// Standard deviation of the stationary process.
    pub sigma: f64,
    /// Correlation time, seconds.
    pub tau_s: f64,
    pub value: f64,
}

impl GaussMarkov {
    /// The process at `value`.
    pub fn new(sigma: f64, tau_s: f64, value: f64) -> Self {
        Self {
            sigma,
            tau_s,
            value,
        }
    }

    /// Advance by `dt` seconds with the standard normal draw `w`.
    pub fn step(&mut self, dt: f64, w: f64) -> f64 {
        let phi = (-dt / self.tau_s).exp();
        self.value = phi * self.value + self.sigma * (1.0 - phi * phi).sqrt() * w;
        self.value
    }
}

/// One GNSS fix: what the receiver reports, and (for the simulation's own
/// bookkeeping and tests, never for the agent) how its error splits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssFix {
    /// Sim time the fix refers to, seconds.
    pub time_s: f64,
    /// Reported position, local NED metres.
    pub position_ned: [f64; 3],
    /// The Gauss-Markov bias in this fix, metres per axis.
    pub random_walk_m: [f64; 3],
    /// The white noise in this fix, metres per axis.
    pub white_m: [f64; 3],
    /// Reported velocity (Doppler), NED m/s: the truth plus white noise.
    pub velocity_ned: [f64; 3],
}

/// The simulated receiver: truth in, fixes out at the GNSS rate.
#[derive(Debug, Clone)]
pub struct Gnss {
    config: GnssConfig,
    rng: ChaCha8Rng,
    velocity_rng: ChaCha8Rng,
    walk: [GaussMarkov; 3],
    /// Fixes issued so far; the next is due at `issued * period`, counted
    /// rather than summed so that a long flight keeps the exact rate.
    issued: u64,
    last_fix_s: Option<f64>,
}

impl Gnss {
    /// A receiver whose bias is already in its stationary state (a real
    /// receiver has its bias when the vehicle boots, not zero).
    pub fn new(config: GnssConfig, seed: u64) -> Result<Self, GnssError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(GNSS_STREAM);
        let walk = std::array::from_fn(|_| {
            let start = config.random_walk_sigma_m * standard_normal(&mut rng);
            GaussMarkov::new(config.random_walk_sigma_m, config.correlation_time_s, start)
        });
        let mut velocity_rng = ChaCha8Rng::seed_from_u64(seed);
        velocity_rng.set_stream(GNSS_VELOCITY_STREAM);
        Ok(Self {
            config,
            rng,
            velocity_rng,
            walk,
            issued: 0,
            last_fix_s: None,
        })
    }

    pub fn config(&self) -> &GnssConfig {
        &self.config
    }

    /// When the next fix is due, sim seconds.
    pub fn next_fix_s(&self) -> f64 {
        self.issued as f64 * self.config.period_s()
    }

    /// Called at every simulation step with the true position and
    /// velocity: a fix when one is due at `time_s`, else `None`. A caller
    /// stepping slower than the GNSS rate gets one fix per call, with the
    /// bias advanced by the real elapsed time.
    pub fn poll(
        &mut self,
        time_s: f64,
        truth_ned: [f64; 3],
        truth_velocity_ned: [f64; 3],
    ) -> Option<GnssFix> {
        // Tolerance: a step sum like 10 x 0.01 lands a hair short of 0.1.
        if time_s + 1e-9 < self.next_fix_s() {
            return None;
        }
        let dt = self.last_fix_s.map_or(0.0, |last| (time_s - last).max(0.0));
        let period = self.config.period_s();
        self.issued = ((time_s + 1e-9) / period).floor() as u64 + 1;
        self.last_fix_s = Some(time_s);
        Some(self.draw(time_s, dt, truth_ned, truth_velocity_ned))
    }

    /// The next fix, one period after the previous one, of a vehicle
    /// standing at `truth_ned`: for runs that need only fixes (statistics,
    /// replays).
    pub fn next_fix(&mut self, truth_ned: [f64; 3]) -> GnssFix {
        let t = self.next_fix_s();
        self.poll(t, truth_ned, [0.0; 3])
            .expect("a fix is due at its own time")
    }

    fn draw(&mut self, time_s: f64, dt: f64, truth: [f64; 3], velocity: [f64; 3]) -> GnssFix {
        let mut random_walk_m = [0.0; 3];
        let mut white_m = [0.0; 3];
        let mut position_ned = truth;
        let mut velocity_ned = velocity;
        for k in 0..3 {
            let w = standard_normal(&mut self.rng);
            random_walk_m[k] = if dt > 0.0 {
                self.walk[k].step(dt, w)
            } else {
                self.walk[k].value
            };
            white_m[k] = self.config.white_sigma_m * standard_normal(&mut self.rng);
            position_ned[k] += random_walk_m[k] + white_m[k];
            velocity_ned[k] +=
                self.config.velocity_sigma_m_s * standard_normal(&mut self.velocity_rng);
        }
        GnssFix {
            time_s,
            position_ned,
            random_walk_m,
            white_m,
            velocity_ned,
        }
    }
}

/// A standard normal draw (Box-Muller; one of the pair is dropped, which
/// keeps the stream simple to reason about at a negligible cost).
pub fn standard_normal(rng: &mut impl Rng) -> f64 {
    // 1 - u is in (0, 1], so the logarithm is finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Gains of the position estimator, as a second-order complementary filter:
/// from the fixes to the estimate it is a low-pass of natural frequency
/// `bandwidth_rad_s` and damping `damping`; above it the estimate follows
/// the vehicle's acceleration instead. `velocity_gain_per_s` pulls the
/// velocity towards each fix's velocity (0: position fixes only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    pub bandwidth_rad_s: f64,
    pub damping: f64,
    pub velocity_gain_per_s: f64,
}

impl Default for EstimatorConfig {
    /// A 2 s time constant: long against 10 Hz white noise, short against a
    /// bias that wanders over minutes (which is why the bias gets through).
    fn default() -> Self {
        Self {
            bandwidth_rad_s: 0.5,
            damping: 0.7,
            // PX4's EKF2 and ArduPilot's EKF3 fuse the receiver's velocity
            // by default (EKF2_GPS_CTRL, EK3_SRC1_VELXY); fused within half
            // a second, the velocity estimate is the vehicle's, and the
            // position's bias does not leak into it.
            velocity_gain_per_s: 2.0,
        }
    }
}

/// The position and velocity estimate the autopilot controls on, per axis
/// `p' = v + k1 (z - p)`, `v' = a + k2 (z - p)` with `z` the GNSS fix and
/// `a` the vehicle's acceleration in NED (the IMU, taken as perfect: the
/// error that matters here is the GNSS bias, not the accelerometer's).
#[derive(Debug, Clone, PartialEq)]
pub struct PositionEstimator {
    k1: f64,
    k2: f64,
    kv: f64,
    position_ned: [f64; 3],
    velocity_ned: [f64; 3],
    last_fix_s: Option<f64>,
}

impl PositionEstimator {
    pub fn new(config: EstimatorConfig) -> Self {
        let w = config.bandwidth_rad_s;
        Self {
            k1: 2.0 * config.damping * w,
            k2: w * w,
            kv: config.velocity_gain_per_s.max(0.0),
            position_ned: [0.0; 3],
            velocity_ned: [0.0; 3],
            last_fix_s: None,
        }
    }

    /// Whether a fix has arrived yet; before it the estimate is meaningless.
    pub fn is_initialised(&self) -> bool {
        self.last_fix_s.is_some()
    }

    /// Between fixes: integrate the vehicle's acceleration (NED, m/s^2,
    /// gravity removed) over `dt` seconds.
    pub fn predict(&mut self, dt: f64, accel_ned: [f64; 3]) {
        for (k, a) in accel_ned.iter().enumerate() {
            self.position_ned[k] += self.velocity_ned[k] * dt + 0.5 * a * dt * dt;
            self.velocity_ned[k] += a * dt;
        }
    }

    /// At a fix: pull the estimate towards it. The first fix initialises the
    /// position and the velocity. `baro_down_m`: the barometer's height
    /// (NED down) at the fix's time, when the autopilot takes its height
    /// from it, as PX4's EKF2 and ArduPilot's EKF3 do by default
    /// (EKF2_HGT_REF, EK3_SRC1_POSZ): the down position is then pulled
    /// towards it instead of the fix's, whose down carries the receiver's
    /// bias (and the vehicle, holding its height on it, would fly metres
    /// too low or high over the panels).
    pub fn correct(&mut self, fix: &GnssFix, baro_down_m: Option<f64>) {
        let mut z = fix.position_ned;
        if let Some(d) = baro_down_m.filter(|d| d.is_finite()) {
            z[2] = d;
        }
        let Some(last) = self.last_fix_s else {
            self.position_ned = z;
            self.velocity_ned = fix.velocity_ned;
            self.last_fix_s = Some(fix.time_s);
            return;
        };
        // The gains integrate the correction over the time since the last
        // fix; capped so that a long gap cannot overshoot the fix.
        let dt = (fix.time_s - last).clamp(0.0, 0.5 / self.k1.max(self.kv).max(1e-9));
        for (k, zk) in z.iter().enumerate() {
            let r = zk - self.position_ned[k];
            let rv = fix.velocity_ned[k] - self.velocity_ned[k];
            self.position_ned[k] += self.k1 * dt * r;
            self.velocity_ned[k] += self.k2 * dt * r + self.kv * dt * rv;
        }
        self.last_fix_s = Some(fix.time_s);
    }

    pub fn position_ned(&self) -> [f64; 3] {
        self.position_ned
    }

    pub fn velocity_ned(&self) -> [f64; 3] {
        self.velocity_ned
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mean(x: &[f64]) -> f64 {
        x.iter().sum::<f64>() / x.len() as f64
    }

    fn std(x: &[f64]) -> f64 {
        let m = mean(x);
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
    }

    /// Sample autocorrelation at `lag` samples.
    fn autocorrelation(x: &[f64], lag: usize) -> f64 {
        let m = mean(x);
        let var: f64 = x.iter().map(|v| (v - m).powi(2)).sum();
        let cov: f64 = x
            .iter()
            .zip(&x[lag..])
            .map(|(a, b)| (a - m) * (b - m))
            .sum();
        cov / var
    }

    /// 24 hours of fixes at 10 Hz of a static vehicle, per axis: the
    /// Gauss-Markov part, the white part and the total error. A day holds
    /// about 360 correlation times of 120 s per axis, enough for the
    /// sample standard deviation to land within a few per cent.
    fn day_of_fixes(seed: u64) -> (GnssConfig, [Vec<f64>; 3], [Vec<f64>; 3]) {
        let config = GnssConfig::default();
        let mut gnss = Gnss::new(config, seed).unwrap();
        let n = (24.0 * 3600.0 * config.rate_hz) as usize;
        let mut walk: [Vec<f64>; 3] = Default::default();
        let mut white: [Vec<f64>; 3] = Default::default();
        for _ in 0..n {
            let fix = gnss.next_fix([0.0; 3]);
            for k in 0..3 {
                walk[k].push(fix.random_walk_m[k]);
                white[k].push(fix.white_m[k]);
                assert_eq!(fix.position_ned[k], fix.random_walk_m[k] + fix.white_m[k]);
            }
        }
        (config, walk, white)
    }

    #[test]
    fn gauss_markov_has_its_sigma_and_correlation_time() {
        let (config, walk, white) = day_of_fixes(7);
        let lag = (config.correlation_time_s * config.rate_hz) as usize;
        for (k, axis) in ["north", "east", "down"].iter().enumerate() {
            let s = std(&walk[k]);
            let rho = autocorrelation(&walk[k], lag);
            let sw = std(&white[k]);
            eprintln!(
                "{axis}: random-walk std {s:.3} m (sigma 1.5), lag-tau autocorrelation \
                 {rho:.3} (exp(-1) = 0.368), white std {sw:.4} m (sigma 0.2)"
            );
            assert!(
                (s / config.random_walk_sigma_m - 1.0).abs() < 0.1,
                "{axis} std {s}"
            );
            assert!((rho - (-1f64).exp()).abs() < 0.1, "{axis} rho {rho}");
            assert!(
                (sw / config.white_sigma_m - 1.0).abs() < 0.02,
                "{axis} white {sw}"
            );
            // White noise has no memory from one fix to the next.
            assert!(autocorrelation(&white[k], 1).abs() < 0.01);
        }
    }

    #[test]
    fn same_seed_same_fixes_and_the_rate_is_kept() {
        let config = GnssConfig {
            rate_hz: 5.0,
            ..GnssConfig::default()
        };
        let run = |seed| {
            let mut g = Gnss::new(config, seed).unwrap();
            // A 400 Hz physics loop for 10 s.
            (0..4000)
                .filter_map(|i| g.poll(i as f64 / 400.0, [1.0, 2.0, -30.0], [0.0; 3]))
                .collect::<Vec<_>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        assert_eq!(a.len(), 50, "5 Hz over 10 s");
        for (i, f) in a.iter().enumerate() {
            assert!(
                (f.time_s - i as f64 * 0.2).abs() < 1e-9,
                "fix {i} at {}",
                f.time_s
            );
        }
    }

    #[test]
    fn bad_configs_are_refused_naming_the_field() {
        let bad = [
            (
                GnssConfig {
                    white_sigma_m: -0.1,
                    ..Default::default()
                },
                "white_sigma_m must be zero or positive, got -0.1",
            ),
            (
                GnssConfig {
                    correlation_time_s: 0.0,
                    ..Default::default()
                },
                "correlation_time_s must be positive, got 0",
            ),
            (
                GnssConfig {
                    rate_hz: f64::NAN,
                    ..Default::default()
                },
                "rate_hz must be positive and at most 100, got NaN",
            ),
            (
                GnssConfig {
                    velocity_sigma_m_s: 1e12,
                    ..Default::default()
                },
                "velocity_sigma_m_s must be between 0 and 10, got 1000000000000",
            ),
        ];
        for (c, msg) in bad {
            assert_eq!(Gnss::new(c, 1).unwrap_err().to_string(), msg);
        }
    }

    /// Two hours of a vehicle flying a 20 m circle at 3 m/s, physics at
    /// 50 Hz, fixes at 10 Hz, compared at each fix: the estimate is smoother
    /// than the fixes but carries their bias, so the vehicle that flies on
    /// it drifts. The filter is linear and the acceleration exact, so its
    /// error splits exactly into its response to the white noise (run on
    /// its own in `white_only`) and its response to the bias.
    #[test]
    fn estimator_smooths_the_fixes_but_keeps_the_bias() {
        let config = GnssConfig::default();
        let mut gnss = Gnss::new(config, 11).unwrap();
        let mut est = PositionEstimator::new(EstimatorConfig::default());
        let mut white_only = PositionEstimator::new(EstimatorConfig::default());
        let (r, speed, hz) = (20.0, 3.0, 50.0);
        let w = speed / r;
        let truth = |t: f64| {
            let p = [r * (w * t).cos(), r * (w * t).sin(), -30.0];
            let v = [-speed * (w * t).sin(), speed * (w * t).cos(), 0.0];
            let a = [-speed * w * (w * t).cos(), -speed * w * (w * t).sin(), 0.0];
            (p, v, a)
        };
        let n = (2.0 * 3600.0 * hz) as usize;
        let mut fix_err = Vec::new();
        let mut est_err = Vec::new();
        let mut walk = Vec::new();
        let mut white_residual = Vec::new();
        let mut vel_err = Vec::new();
        for i in 0..n {
            let t = i as f64 / hz;
            let (p, v, _) = truth(t);
            if i > 0 {
                est.predict(1.0 / hz, truth(t - 1.0 / hz).2);
                white_only.predict(1.0 / hz, [0.0; 3]);
            }
            let Some(fix) = gnss.poll(t, p, v) else {
                continue;
            };
            est.correct(&fix, None);
            let white_fix = GnssFix {
                position_ned: fix.white_m,
                velocity_ned: [0.0; 3],
                ..fix
            };
            white_only.correct(&white_fix, None);
            // Skip the first minute: the filter settles from its start.
            if t > 60.0 {
                fix_err.push(fix.position_ned[0] - p[0]);
                est_err.push(est.position_ned()[0] - p[0]);
                walk.push(fix.random_walk_m[0]);
                white_residual.push(white_only.position_ned()[0]);
                vel_err.push(est.velocity_ned()[0] - v[0]);
            }
        }
        let diff = |x: &[f64]| x.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>();
        let lag: Vec<f64> = est_err
            .iter()
            .zip(&walk)
            .zip(&white_residual)
            .map(|((e, b), wr)| e - b - wr)
            .collect();
        let (sf, se, sv) = (std(&fix_err), std(&est_err), std(&vel_err));
        let (jf, je) = (std(&diff(&fix_err)), std(&diff(&est_err)));
        let (swr, slag) = (std(&white_residual), std(&lag));
        let corr = {
            let (me, mw) = (mean(&est_err), mean(&walk));
            let cov: f64 = est_err
                .iter()
                .zip(&walk)
                .map(|(e, b)| (e - me) * (b - mw))
                .sum();
            cov / ((est_err.len() - 1) as f64 * se * std(&walk))
        };
        eprintln!(
            "north: fix error std {sf:.3} m, estimate error std {se:.3} m; fix-to-fix jitter \
             std {jf:.3} m (fixes) vs {je:.4} m (estimate); white noise left in the estimate \
             {swr:.3} m (white 0.2); lag behind the bias {slag:.3} m; correlation of the \
             estimate error with the bias {corr:.4}; velocity error std {sv:.3} m/s"
        );
        assert!(se < sf, "the estimate is smoother than the fixes");
        assert!(je < 0.2 * jf, "the estimate does not jitter like the fixes");
        assert!(swr < 0.3 * config.white_sigma_m, "white noise filtered out");
        assert!(corr > 0.99, "the estimate follows the bias");
        assert!(
            se > 0.8 * config.random_walk_sigma_m,
            "the bias is not removed"
        );
        assert!(slag < 0.3, "the estimate keeps up with the bias");
        assert!(sv < 0.2, "velocity error std {sv}");
    }

    /// Under the sweep's largest bias (3 m, 53 s), the height taken from
    /// the barometer stays the vehicle's while the fix's down wanders by
    /// metres; north still carries the bias (nothing onboard sees it).
    #[test]
    fn the_height_comes_from_the_barometer_not_the_fixes_down() {
        let config = GnssConfig {
            random_walk_sigma_m: 3.0,
            correlation_time_s: 53.0,
            ..GnssConfig::default()
        };
        let run = |baro: bool| {
            let mut gnss = Gnss::new(config, 4).unwrap();
            let mut est = PositionEstimator::new(EstimatorConfig::default());
            let (mut down, mut north) = (Vec::new(), Vec::new());
            let true_down = -9.0;
            for i in 0..(1800 * 50) {
                let t = f64::from(i) / 50.0;
                if i > 0 {
                    est.predict(0.02, [0.0; 3]);
                }
                let truth = [0.0, 0.0, true_down];
                if let Some(fix) = gnss.poll(t, truth, [0.0; 3]) {
                    est.correct(&fix, baro.then_some(true_down));
                    if t > 60.0 {
                        down.push((est.position_ned()[2] - true_down).abs());
                        north.push(est.position_ned()[0]);
                    }
                }
            }
            let worst = down.iter().copied().fold(0.0, f64::max);
            (worst, std(&north))
        };
        let (baro_worst, baro_north) = run(true);
        let (gnss_worst, gnss_north) = run(false);
        eprintln!(
            "height error at most {baro_worst:.3} m from the barometer, {gnss_worst:.2} m \
             from the fixes; north std {baro_north:.2} / {gnss_north:.2} m"
        );
        assert!(baro_worst < 0.1, "{baro_worst}");
        assert!(gnss_worst > 3.0, "{gnss_worst}");
        assert!((baro_north - gnss_north).abs() < 1e-9 && baro_north > 1.0);
    }

    /// A vehicle standing still under the sweep's fastest drift (3 m,
    /// 30 s): with the fixes' velocity fused the velocity estimate stays
    /// the vehicle's (zero); with position fixes only it carries the
    /// bias's rate, and an autopilot holding its estimated velocity then
    /// moves the vehicle by it.
    #[test]
    fn the_fixes_velocity_keeps_the_bias_out_of_the_velocity_estimate() {
        let config = GnssConfig {
            random_walk_sigma_m: 3.0,
            correlation_time_s: 30.0,
            ..GnssConfig::default()
        };
        let run = |velocity_gain_per_s| {
            let mut gnss = Gnss::new(config, 5).unwrap();
            let mut est = PositionEstimator::new(EstimatorConfig {
                velocity_gain_per_s,
                ..EstimatorConfig::default()
            });
            let mut vel = Vec::new();
            let mut pos = Vec::new();
            for i in 0..(3600 * 50) {
                let t = f64::from(i) / 50.0;
                if i > 0 {
                    est.predict(0.02, [0.0; 3]);
                }
                if let Some(fix) = gnss.poll(t, [0.0; 3], [0.0; 3]) {
                    est.correct(&fix, None);
                    if t > 60.0 {
                        vel.push(est.velocity_ned()[1]);
                        pos.push(est.position_ned()[1] - fix.random_walk_m[1]);
                    }
                }
            }
            (std(&vel), std(&pos))
        };
        let (fused, lag_fused) = run(EstimatorConfig::default().velocity_gain_per_s);
        let (position_only, lag_position_only) = run(0.0);
        eprintln!(
            "velocity estimate std {fused:.3} m/s with the fixes' velocity, \
             {position_only:.3} m/s without; position behind the bias {lag_fused:.3} / \
             {lag_position_only:.3} m"
        );
        assert!(fused < 0.4 * position_only, "{fused} vs {position_only}");
        // The position still follows the bias as closely (nothing onboard
        // sees the bias).
        assert!(
            lag_fused < 1.1 * lag_position_only,
            "{lag_fused} vs {lag_position_only}"
        );
    }
}
