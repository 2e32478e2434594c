//! The SITL loop: the vehicle in its world, stepped in simulation time.
//!
//! [`Sitl`] owns everything one simulated flight is made of and the order in
//! which the pieces talk to each other: the true [`Vehicle`], the
//! [`Controller`] flying it, the GNSS receiver and the [`PositionEstimator`]
//! the controller flies on, the wind with its gusts ([`WindModel`]), and the
//! true and map plants of the scenario. It has no I/O and no wall clock:
//! time advances only through [`Sitl::step`], so a test runs a minute of
//! flight in milliseconds and a real-time front end (MAVLink, Zenoh, next
//! step) paces it with a [`Clock`].
//!
//! One controller period (`Controller::dt_s`, 250 Hz by default) is:
//!
//! 1. the estimate: true attitude and body rates (the gyro and the attitude
//!    filter are taken as perfect) with the estimator's position and
//!    velocity, which carry the GNSS error;
//! 2. the controller's motor commands from the estimate and the set-point
//!    (motors off until the first set-point: nothing arms a vehicle that was
//!    not told where to go; and off while the motors are cut with
//!    [`Sitl::set_motors_enabled`], as a disarmed vehicle's are);
//! 3. the wind, mean plus gusts, advanced by one period;
//! 4. the vehicle integrated over the period (RK4 with 1 ms sub-steps, in
//!    `dynamics`);
//! 5. the estimator's prediction with the vehicle's mean acceleration over
//!    the period, `(v_after - v_before) / dt`: what a perfect IMU integrates
//!    to (specific force plus gravity), including the ground's reaction while
//!    the vehicle stands on it, which a specific-force model would have to
//!    add by hand;
//! 6. a GNSS fix, when one is due at the new time, corrects the estimate.
//!
//! Every timestamp the SITL hands out is sim time from 0 at construction
//! ([`Sitl::time_s`], [`Sitl::time_boot_ms`]), never wall time, so the agent
//! behaves the same at 1x and 10x.

use std::path::PathBuf;
use std::time::Duration;

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rowpilot_core::Plant;
use thiserror::Error;

use crate::control::{
    Controller, ControllerParams, ControllerParamsError, EstimatedState, Setpoint,
};
use crate::dynamics::{Airframe, AirframeError, Vehicle, VehicleState};
use crate::gnss::{
    standard_normal, EstimatorConfig, GaussMarkov, Gnss, GnssError, GnssFix, PositionEstimator,
};
use crate::scenario::{Scenario, ScenarioError};
use crate::truth::{truth_of, Truth};

/// Correlation time of the gusts in seconds: a few seconds, the scale on which a
/// multirotor's position loop feels a gust (faster ones average out in the
/// drag, slower ones look like a change of the mean).
pub const GUST_CORRELATION_TIME_S: f64 = 3.0;

/// ChaCha stream of the gust draws; the GNSS uses its own stream of the same
/// scenario seed, so adding gusts does not change the GNSS errors.
const WIND_STREAM: u64 = 0x7717d;

/// Tolerance on sim-time comparisons: sums of controller periods land a
/// hair off the exact multiple.
const TIME_EPS_S: f64 = 1e-9;

/// Why a SITL could not be built from its scenario.
#[derive(Debug, Error)]
pub enum SitlError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("cannot read airframe file {path}: {source}")]
    ReadAirframe {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("airframe file {path}: {source}")]
    Airframe {
        path: PathBuf,
        source: AirframeError,
    },
    #[error("controller: {0}")]
    Controller(ControllerParamsError),
    #[error("gnss: {0}")]
    Gnss(GnssError),
}

/// The wind over the plant: the scenario's mean plus horizontal gusts, each
/// of north and east a first-order Gauss-Markov process of standard
/// deviation `gust_m_s` and correlation time [`GUST_CORRELATION_TIME_S`]
/// (the same exact discretisation as the GNSS bias). No vertical wind.
#[derive(Debug, Clone)]
pub struct WindModel {
    mean_ned_mps: Vector3<f64>,
    gusts: [GaussMarkov; 2],
    rng: ChaCha8Rng,
}

impl WindModel {
    /// The scenario's wind, gusts started in their stationary state (the
    /// air was moving before the flight began).
    pub fn new(scenario: &Scenario) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed);
        rng.set_stream(WIND_STREAM);
        let sigma = scenario.wind.gust_m_s;
        let gusts = std::array::from_fn(|_| {
            let start = sigma * standard_normal(&mut rng);
            GaussMarkov::new(sigma, GUST_CORRELATION_TIME_S, start)
        });
        Self {
            mean_ned_mps: Vector3::from(scenario.wind.mean_velocity_ned()),
            gusts,
            rng,
        }
    }

    /// The mean wind, NED m/s (velocity of the air).
    pub fn mean_ned_mps(&self) -> Vector3<f64> {
        self.mean_ned_mps
    }

    /// The wind now: mean plus the current gusts, NED m/s.
    pub fn velocity_ned_mps(&self) -> Vector3<f64> {
        self.mean_ned_mps + Vector3::new(self.gusts[0].value, self.gusts[1].value, 0.0)
    }

    /// Advances the gusts by `dt_s` and returns the new wind.
    pub fn step(&mut self, dt_s: f64) -> Vector3<f64> {
        for g in &mut self.gusts {
            let w = standard_normal(&mut self.rng);
            g.step(dt_s, w);
        }
        self.velocity_ned_mps()
    }
}

/// One simulated flight. See the module documentation for the loop.
#[derive(Debug, Clone)]
pub struct Sitl {
    scenario: Scenario,
    vehicle: Vehicle,
    controller: Controller,
    gnss: Gnss,
    estimator: PositionEstimator,
    wind: WindModel,
    true_plant: Plant,
    map_plant: Plant,
    setpoint: Option<Setpoint>,
    /// False while the motors are cut (disarmed): zero commands whatever the
    /// set-point.
    motors_enabled: bool,
    /// Controller periods run; time is counted, not summed, so an hour of
    /// flight keeps exact 4 ms ticks.
    ticks: u64,
    /// Sim time asked for by `step`, which may fall between ticks.
    target_s: f64,
    last_fix: Option<GnssFix>,
}

impl Sitl {
    /// The flight of `scenario` with PX4-like default gains.
    pub fn new(scenario: &Scenario) -> Result<Self, SitlError> {
        Self::with_params(scenario, ControllerParams::default())
    }

    /// The flight of `scenario` with the controller's gains `params`.
    ///
    /// The vehicle starts at `vehicle.start_ned` heading North: on the
    /// ground with its motors stopped when the start's down is 0, else in a
    /// trimmed hover there. Its airframe is read from `vehicle.airframe`
    /// when the scenario names one, else [`Airframe::default_quad`].
    pub fn with_params(scenario: &Scenario, params: ControllerParams) -> Result<Self, SitlError> {
        scenario.validate()?;
        let airframe = match &scenario.vehicle.airframe {
            None => Airframe::default_quad(),
            Some(path) => {
                let text =
                    std::fs::read_to_string(path).map_err(|source| SitlError::ReadAirframe {
                        path: path.clone(),
                        source,
                    })?;
                Airframe::from_toml_str(&text).map_err(|source| SitlError::Airframe {
                    path: path.clone(),
                    source,
                })?
            }
        };
        let [n, e, d] = scenario.vehicle.start_ned;
        let state = if d < 0.0 {
            VehicleState::hovering(&airframe, Vector3::new(n, e, d), 0.0)
        } else {
            VehicleState::on_ground(n, e, 0.0)
        };
        let controller = Controller::new(params, &airframe).map_err(SitlError::Controller)?;
        let mut gnss = Gnss::new(scenario.gnss, scenario.seed).map_err(SitlError::Gnss)?;
        let mut estimator = PositionEstimator::new(EstimatorConfig::default());
        // The receiver has a fix at boot: the estimate is never uninitialised
        // when the controller first reads it.
        let last_fix = gnss.poll(
            0.0,
            state.position_ned_m.into(),
            state.velocity_ned_mps.into(),
        );
        if let Some(fix) = &last_fix {
            estimator.correct(fix, Some(state.position_ned_m.z));
        }
        Ok(Self {
            wind: WindModel::new(scenario),
            true_plant: scenario.true_plant(),
            map_plant: scenario.map_plant(),
            scenario: scenario.clone(),
            vehicle: Vehicle::new(airframe, state),
            controller,
            gnss,
            estimator,
            setpoint: None,
            motors_enabled: true,
            ticks: 0,
            target_s: 0.0,
            last_fix,
        })
    }

    /// The set-point the controller flies to from the next period on; the
    /// first one starts the motors. Its position is in the estimated local
    /// frame (as an autopilot's set-points are): a GNSS bias moves the
    /// vehicle, not the set-point.
    pub fn set_setpoint(&mut self, setpoint: Setpoint) {
        self.setpoint = Some(setpoint);
    }

    /// The set-point in force, `None` before the first.
    pub fn setpoint(&self) -> Option<&Setpoint> {
        self.setpoint.as_ref()
    }

    /// Cuts the motors (`false`) or lets the controller drive them again
    /// (`true`, the state at construction). While cut, every motor command is
    /// zero, so the thrust decays to nothing with the motors' lag and a
    /// vehicle on the ground stays there, motors stopped, as a disarmed one
    /// does; the controller is not run. Cutting them resets the controller
    /// ([`Controller::reset`]): what its integrators had wound up (e.g.
    /// against the ground) is gone when the motors start again. The
    /// set-point is kept; motors run only when enabled and a set-point has
    /// been given.
    pub fn set_motors_enabled(&mut self, enabled: bool) {
        if self.motors_enabled && !enabled {
            self.controller.reset();
        }
        self.motors_enabled = enabled;
    }

    /// Whether the motors may run (see [`Sitl::set_motors_enabled`]).
    pub fn motors_enabled(&self) -> bool {
        self.motors_enabled
    }

    /// Advances the simulation by `dt_s` seconds of sim time, in whole
    /// controller periods: time asked for that does not fill a period is
    /// kept and run by a later call, so many short steps and one long one
    /// fly the same flight. Returns the number of periods run.
    pub fn step(&mut self, dt_s: f64) -> u64 {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return 0;
        }
        self.target_s += dt_s;
        let period = self.controller.dt_s();
        let mut ran = 0;
        while (self.ticks + 1) as f64 * period <= self.target_s + TIME_EPS_S {
            self.tick();
            ran += 1;
        }
        ran
    }

    /// One controller period.
    fn tick(&mut self) {
        let dt = self.controller.dt_s();
        let cmds = match &self.setpoint {
            Some(sp) if self.motors_enabled => {
                let est = self.estimate();
                self.controller.update(&est, sp)
            }
            _ => [0.0; 4],
        };
        let wind = self.wind.step(dt);
        let v_before = self.vehicle.state().velocity_ned_mps;
        self.vehicle.step(dt, cmds, wind);
        let s = self.vehicle.state();
        let accel = (s.velocity_ned_mps - v_before) / dt;
        self.estimator.predict(dt, accel.into());
        self.ticks += 1;
        let t = self.time_s();
        let s = self.vehicle.state();
        if let Some(fix) = self
            .gnss
            .poll(t, s.position_ned_m.into(), s.velocity_ned_mps.into())
        {
            // The barometer, taken as exact like the IMU: a real one drifts
            // by a metre or so over a flight, under a receiver's vertical
            // bias, and the error the vision loop exists for is across.
            self.estimator.correct(&fix, Some(s.position_ned_m.z));
            self.last_fix = Some(fix);
        }
    }

    /// Sim time in seconds, 0 at construction, a whole number of controller
    /// periods.
    pub fn time_s(&self) -> f64 {
        self.ticks as f64 * self.controller.dt_s()
    }

    /// Sim time in milliseconds, wrapping as MAVLink's `time_boot_ms` does
    /// (after 49.7 days).
    pub fn time_boot_ms(&self) -> u32 {
        ((self.time_s() * 1000.0).round() as u64 % (u32::MAX as u64 + 1)) as u32
    }

    /// The true state of the vehicle.
    pub fn state(&self) -> &VehicleState {
        self.vehicle.state()
    }

    /// What the controller flies on: the estimator's position and velocity,
    /// the true attitude and body rates.
    pub fn estimate(&self) -> EstimatedState {
        let s = self.vehicle.state();
        EstimatedState {
            position_ned_m: Vector3::from(self.estimator.position_ned()),
            velocity_ned_mps: Vector3::from(self.estimator.velocity_ned()),
            attitude: s.attitude,
            body_rates_radps: s.body_rates_radps,
        }
    }

    /// The ground truth now, against the true plant.
    pub fn truth(&self) -> Truth {
        truth_of(
            self.time_s(),
            self.vehicle.state(),
            self.estimator.position_ned(),
            &self.true_plant,
        )
    }

    /// The latest GNSS fix (the one at boot until the next).
    pub fn last_fix(&self) -> Option<&GnssFix> {
        self.last_fix.as_ref()
    }

    /// The wind blowing now, NED m/s.
    pub fn wind_ned_mps(&self) -> Vector3<f64> {
        self.wind.velocity_ned_mps()
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The controller, to change its limits in flight
    /// ([`Controller::set_limits`], e.g. from `MPC_TILTMAX_AIR`) or reset it.
    /// Its period must stay the Sitl's tick, which nothing here can change.
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    /// The plant as it really is (what the camera sees, what truth is
    /// measured against).
    pub fn true_plant(&self) -> &Plant {
        &self.true_plant
    }

    /// The plant as the map has it (what missions are planned on).
    pub fn map_plant(&self) -> &Plant {
        &self.map_plant
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
}

/// Why a clock speed was refused.
#[derive(Debug, Error, PartialEq)]
#[error("speed must be a finite number > 0 (times real time), got {0}")]
pub struct ClockError(pub f64);

/// How far behind its schedule a paced loop may fall before the clock stops
/// trying to catch up: past this the debt is dropped, because running many
/// periods back to back would show the agent a burst of messages instead of
/// a steady rate.
pub const MAX_CATCH_UP: Duration = Duration::from_millis(250);

/// The same bound in sim time: at `--speed N` the loop catches up at most
/// this much sim time ([`MAX_CATCH_UP`] alone would allow 2.5 s at 10x).
/// The agent runs on wall time: while the SITL bursts through seconds of
/// sim time in a few milliseconds, the agent's 20 Hz set-points cannot
/// follow, and the autopilot's offboard-loss failsafe (COM_OF_LOSS_T, 1 s
/// of sim time) switched to Hold with nothing wrong in the agent; it did in
/// 4 of 6 `sitl-bench --speed 10` flights on a loaded machine, and in none
/// with this bound (docs/perf.md). A tenth of the failsafe's time keeps a
/// burst well inside it.
pub const MAX_CATCH_UP_SIM_S: f64 = 0.1;

/// Real-time pacing of a sim-time loop at `speed` times real time.
///
/// Pure logic: it is given the sim time reached and the wall time now (any
/// monotonic origin, e.g. an `Instant` taken at start-up) and answers how
/// long to sleep, so it is tested without sleeping. Sim time `t` is due at
/// wall time `anchor_wall + (t - anchor_sim) / speed`; the anchor is the first
/// call, and moves when the loop falls more than [`MAX_CATCH_UP`] behind,
/// or [`MAX_CATCH_UP_SIM_S`] of sim time (counted in [`Clock::slips`]). The real-time factor is measured from the
/// first call, through slips, so a slow machine shows up in it.
#[derive(Debug, Clone, PartialEq)]
pub struct Clock {
    speed: f64,
    start: Option<(f64, Duration)>,
    anchor: Option<(f64, Duration)>,
    slips: u64,
}

impl Clock {
    /// A clock running `speed` times faster than real time (`--speed N`).
    pub fn new(speed: f64) -> Result<Self, ClockError> {
        if !(speed.is_finite() && speed > 0.0) {
            return Err(ClockError(speed));
        }
        Ok(Self {
            speed,
            start: None,
            anchor: None,
            slips: 0,
        })
    }

    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// How long to sleep, at wall time `wall`, before running past sim time
    /// `sim_s`. Zero when the loop is late.
    pub fn pace(&mut self, sim_s: f64, wall: Duration) -> Duration {
        let start = *self.start.get_or_insert((sim_s, wall));
        let (anchor_sim, anchor_wall) = *self.anchor.get_or_insert(start);
        let due = anchor_wall.as_secs_f64() + (sim_s - anchor_sim) / self.speed;
        let ahead = due - wall.as_secs_f64();
        if ahead >= 0.0 {
            return Duration::from_secs_f64(ahead);
        }
        let allowance = MAX_CATCH_UP
            .as_secs_f64()
            .min(MAX_CATCH_UP_SIM_S / self.speed);
        if -ahead > allowance {
            self.anchor = Some((sim_s, wall));
            self.slips += 1;
        }
        Duration::ZERO
    }

    /// Sim seconds per wall second since the first [`Clock::pace`] call;
    /// `None` before any wall time has passed.
    pub fn real_time_factor(&self, sim_s: f64, wall: Duration) -> Option<f64> {
        let (sim0, wall0) = self.start?;
        let elapsed = wall.checked_sub(wall0)?.as_secs_f64();
        (elapsed > 0.0).then(|| (sim_s - sim0) / elapsed)
    }

    /// Whether the loop runs measurably slower than asked: its real-time
    /// factor below 95 % of the speed.
    pub fn is_lagging(&self, sim_s: f64, wall: Duration) -> bool {
        self.real_time_factor(sim_s, wall)
            .is_some_and(|f| f < 0.95 * self.speed)
    }

    /// Times the loop fell more than its catch-up allowance behind and the
    /// schedule was moved.
    pub fn slips(&self) -> u64 {
        self.slips
    }
}

/// A [`Clock`] on the machine's monotonic clock, for the binary's loop.
#[derive(Debug, Clone)]
pub struct Pacer {
    clock: Clock,
    epoch: std::time::Instant,
}

impl Pacer {
    pub fn new(speed: f64) -> Result<Self, ClockError> {
        Ok(Self {
            clock: Clock::new(speed)?,
            epoch: std::time::Instant::now(),
        })
    }

    /// Sleeps until sim time `sim_s` is due.
    pub fn wait_until(&mut self, sim_s: f64) {
        let sleep = self.clock.pace(sim_s, self.epoch.elapsed());
        if !sleep.is_zero() {
            std::thread::sleep(sleep);
        }
    }

    /// The real-time factor measured so far.
    pub fn real_time_factor(&self, sim_s: f64) -> Option<f64> {
        self.clock.real_time_factor(sim_s, self.epoch.elapsed())
    }

    pub fn clock(&self) -> &Clock {
        &self.clock
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gusts_have_their_sigma_and_vanish_when_off() {
        let s = Scenario {
            seed: 3,
            ..Scenario::default()
        };
        let mut w = WindModel::new(&s);
        let mean = w.mean_ned_mps();
        let n = 200_000;
        let (mut sum2, mut vert) = (0.0, 0.0f64);
        for _ in 0..n {
            let v = w.step(0.02) - mean;
            sum2 += v.x * v.x;
            vert = vert.max(v.z.abs());
        }
        // 4000 s, over 1000 correlation times: within a few per cent.
        let std = (sum2 / n as f64).sqrt();
        assert!((std / s.wind.gust_m_s - 1.0).abs() < 0.1, "gust std {std}");
        assert_eq!(vert, 0.0);

        let mut calm = Scenario::default();
        calm.wind.gust_m_s = 0.0;
        let mut w = WindModel::new(&calm);
        assert_eq!(w.step(0.1), w.mean_ned_mps());
    }

    fn calm(start_ned: [f64; 3]) -> Scenario {
        let mut s = Scenario::default();
        s.wind.mean_m_s = 0.0;
        s.wind.gust_m_s = 0.0;
        s.gnss.random_walk_sigma_m = 0.0;
        s.gnss.white_sigma_m = 0.0;
        s.gnss.velocity_sigma_m_s = 0.0;
        s.vehicle.start_ned = start_ned;
        s
    }

    #[test]
    fn cut_motors_stop_with_their_lag_and_the_vehicle_stays_down() {
        let mut sitl = Sitl::new(&calm([0.0, 0.0, 0.0])).unwrap();
        assert!(sitl.motors_enabled());
        // Armed on the ground and told to descend (what a disarm used to
        // be): minimum thrust, and the velocity integrator winds up against
        // the ground.
        let idle = Setpoint::velocity(Vector3::new(0.0, 0.0, 0.7));
        sitl.set_setpoint(idle);
        sitl.step(3.0);
        assert!(sitl.state().on_ground);
        let t0 = sitl.state().total_thrust_n();
        assert!(t0 > 1.0, "thrust before the cut {t0}");
        assert!(sitl.controller().velocity_integrator().norm() > 0.1);

        sitl.set_motors_enabled(false);
        assert!(!sitl.motors_enabled());
        assert_eq!(sitl.controller().velocity_integrator(), Vector3::zeros());
        // Zero commands: each motor decays as exp(-t / tau_m).
        let tau = sitl.vehicle().airframe().motor_time_constant_s;
        let m0 = sitl.state().motor_thrusts_n;
        let dt = 8.0 * sitl.controller().dt_s();
        sitl.step(dt);
        for (m, m0) in sitl.state().motor_thrusts_n.iter().zip(m0) {
            let want = m0 * (-dt / tau).exp();
            assert!((m - want).abs() < 1e-6 * m0.max(1.0), "{m} vs {want}");
        }
        for _ in 0..50 {
            sitl.step(0.1);
            assert!(sitl.state().on_ground);
            assert_eq!(sitl.state().velocity_ned_mps, Vector3::zeros());
        }
        assert!(sitl.state().total_thrust_n() < 1e-9);
        eprintln!(
            "motor cut on the ground: {t0:.3} N before, {:.3e} N 5 s after (tau {tau} s)",
            sitl.state().total_thrust_n()
        );
        assert_eq!(sitl.controller().velocity_integrator(), Vector3::zeros());
        assert_eq!(sitl.setpoint(), Some(&idle), "the set-point is kept");

        // Enabled again, the controller drives them from a clean start.
        sitl.set_motors_enabled(true);
        sitl.step(0.1);
        assert!(sitl.state().total_thrust_n() > 1.0);
    }

    #[test]
    fn a_changed_tilt_limit_changes_the_tilt_of_a_step() {
        let max_tilt_deg = |tilt_max_deg: Option<f64>| {
            let mut sitl = Sitl::new(&calm([0.0, 0.0, -10.0])).unwrap();
            if let Some(t) = tilt_max_deg {
                let v = sitl.controller().params().xy_vel_max_mps;
                sitl.controller_mut().set_limits(t, v).unwrap();
                assert_eq!(sitl.controller().params().tilt_max_deg, t);
            }
            sitl.set_setpoint(Setpoint::position(Vector3::new(30.0, 0.0, -10.0)).with_yaw(0.0));
            let mut max = 0.0f64;
            for _ in 0..250 {
                sitl.step(0.02);
                max = max.max(sitl.state().tilt_rad().to_degrees());
            }
            max
        };
        let default = max_tilt_deg(None);
        let limited = max_tilt_deg(Some(15.0));
        eprintln!("30 m step: max tilt {default:.2} deg (limit 35), {limited:.2} deg (limit 15)");
        assert!(default > 30.0 && default < 36.0, "{default}");
        assert!(limited > 13.0 && limited < 16.0, "{limited}");

        // A refused limit changes nothing.
        let mut sitl = Sitl::new(&calm([0.0, 0.0, -10.0])).unwrap();
        let e = sitl.controller_mut().set_limits(95.0, 12.0).unwrap_err();
        assert_eq!(e.field, "tilt_max_deg");
        let e = sitl.controller_mut().set_limits(20.0, 0.0).unwrap_err();
        assert_eq!(e.field, "xy_vel_max_mps");
        assert_eq!(sitl.controller().params(), &ControllerParams::default());
    }

    #[test]
    fn clock_rejects_a_bad_speed() {
        assert_eq!(Clock::new(0.0).unwrap_err(), ClockError(0.0));
        assert!(Clock::new(f64::NAN).is_err());
        assert!(Clock::new(-2.0).unwrap_err().to_string().contains("-2"));
    }
}
