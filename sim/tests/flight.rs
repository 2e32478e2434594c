//! Closed-loop flight tests of the SITL vehicle: the dynamics of
//! `rowpilot_sim::dynamics` flown by the cascade of `rowpilot_sim::control`
//! with a perfect state estimate. Each test prints the numbers it measured
//! (`cargo test -p rowpilot-sim --test flight -- --nocapture`).

use nalgebra::Vector3;
use rowpilot_sim::control::{Controller, ControllerParams, EstimatedState, Setpoint};
use rowpilot_sim::dynamics::{Airframe, AirframeError, Vehicle, VehicleState, DEFAULT_QUAD_TOML};

const ALTITUDE_M: f64 = 10.0;

fn hover_point() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -ALTITUDE_M)
}

/// The vehicle and its autopilot, stepped together at the controller rate.
struct Flight {
    vehicle: Vehicle,
    controller: Controller,
    wind_ned_mps: Vector3<f64>,
}

impl Flight {
    fn new(params: ControllerParams) -> Self {
        let airframe = Airframe::default_quad();
        let state = VehicleState::hovering(&airframe, hover_point(), 0.0);
        let controller = Controller::new(params, &airframe).unwrap();
        Flight {
            vehicle: Vehicle::new(airframe, state),
            controller,
            wind_ned_mps: Vector3::zeros(),
        }
    }

    /// Flies `sp` for `seconds`, calling `each` after every control period
    /// with the time since this call started.
    fn run(
        &mut self,
        sp: &Setpoint,
        seconds: f64,
        mut each: impl FnMut(f64, &Vehicle, &Controller),
    ) {
        let dt = self.controller.dt_s();
        let steps = (seconds / dt).round() as usize;
        for i in 0..steps {
            let est = EstimatedState::from(self.vehicle.state());
            let cmds = self.controller.update(&est, sp);
            self.vehicle.step(dt, cmds, self.wind_ned_mps);
            each((i + 1) as f64 * dt, &self.vehicle, &self.controller);
        }
    }
}

/// Overshoot [m] and 2 % settling time [s] of a north step of `step_m`.
struct StepResponse {
    overshoot_m: f64,
    settle_s: f64,
    max_tilt_deg: f64,
    final_error_m: f64,
    tilt_saturated_s: f64,
}

fn north_step(params: ControllerParams, step_m: f64, seconds: f64) -> StepResponse {
    let mut flight = Flight::new(params);
    let target = hover_point() + Vector3::new(step_m, 0.0, 0.0);
    let band = 0.02 * step_m;
    let mut max_north: f64 = 0.0;
    let mut settle_s = 0.0;
    let mut max_tilt: f64 = 0.0;
    let mut final_error_m = 0.0;
    let mut tilt_saturated_s = 0.0;
    let dt = flight.controller.dt_s();
    flight.run(&Setpoint::position(target), seconds, |t, v, c| {
        if c.status().tilt_saturated {
            tilt_saturated_s += dt;
        }
        let s = v.state();
        max_north = max_north.max(s.position_ned_m.x);
        max_tilt = max_tilt.max(s.tilt_rad());
        final_error_m = (s.position_ned_m - target).norm();
        if (s.position_ned_m.x - target.x).abs() > band {
            settle_s = t;
        }
    });
    StepResponse {
        overshoot_m: (max_north - step_m).max(0.0),
        settle_s,
        max_tilt_deg: max_tilt.to_degrees(),
        final_error_m,
        tilt_saturated_s,
    }
}

#[test]
fn default_quad_matches_config_file() {
    let from_file = Airframe::from_toml_str(DEFAULT_QUAD_TOML).unwrap();
    assert_eq!(from_file, Airframe::default_quad());
    let on_disk =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/quad.toml")).unwrap();
    assert_eq!(
        Airframe::from_toml_str(&on_disk).unwrap(),
        Airframe::default_quad()
    );
}

#[test]
fn bad_airframe_toml_is_refused_naming_the_field() {
    let negative = DEFAULT_QUAD_TOML.replace("mass_kg = 1.5", "mass_kg = -1.5");
    let err = Airframe::from_toml_str(&negative).unwrap_err();
    assert!(
        matches!(&err, AirframeError::OutOfRange(e) if e.field == "mass_kg"),
        "{err}"
    );
    assert!(err.to_string().contains("mass_kg"), "{err}");

    let unknown = format!("{DEFAULT_QUAD_TOML}\nrotor_count = 6\n");
    let err = Airframe::from_toml_str(&unknown).unwrap_err();
    assert!(matches!(err, AirframeError::Parse(_)), "{err}");
    assert!(err.to_string().contains("rotor_count"), "{err}");

    let missing = DEFAULT_QUAD_TOML.replace("arm_length_m = 0.25", "");
    let err = Airframe::from_toml_str(&missing).unwrap_err();
    assert!(err.to_string().contains("arm_length_m"), "{err}");

    let weak = DEFAULT_QUAD_TOML.replace(
        "max_thrust_per_motor_n = 8.0",
        "max_thrust_per_motor_n = 3.0",
    );
    let err = Airframe::from_toml_str(&weak).unwrap_err();
    assert!(err.to_string().contains("max_thrust_per_motor_n"), "{err}");
}

#[test]
fn hover_thrust_equals_weight_and_position_holds() {
    let mut flight = Flight::new(ControllerParams::default());
    let sp = Setpoint::position(hover_point());
    flight.run(&sp, 2.0, |_, _, _| {});
    let weight = Airframe::default_quad().weight_n();
    let mut max_thrust_err: f64 = 0.0;
    let mut max_dev: f64 = 0.0;
    flight.run(&sp, 10.0, |_, v, _| {
        let s = v.state();
        max_thrust_err = max_thrust_err.max((s.total_thrust_n() - weight).abs() / weight);
        max_dev = max_dev.max((s.position_ned_m - hover_point()).norm());
    });
    println!(
        "hover: thrust error max {:.4} % of m*g, position deviation max {:.2e} m over 10 s",
        max_thrust_err * 100.0,
        max_dev
    );
    assert!(max_thrust_err < 0.01);
    assert!(max_dev < 0.01);
}

#[test]
fn hover_from_a_bad_trim_settles_to_weight() {
    // Start with motors at 80 % of hover thrust and 1 m below the set-point:
    // the vertical loop and its integrator must find the weight on their own.
    let airframe = Airframe::default_quad();
    let mut state =
        VehicleState::hovering(&airframe, hover_point() + Vector3::new(0.0, 0.0, 1.0), 0.0);
    state.motor_thrusts_n = [0.8 * airframe.weight_n() / 4.0; 4];
    let mut flight = Flight::new(ControllerParams::default());
    flight.vehicle = Vehicle::new(airframe.clone(), state);
    let sp = Setpoint::position(hover_point());
    flight.run(&sp, 8.0, |_, _, _| {});
    let mut max_thrust_err: f64 = 0.0;
    let mut max_dev: f64 = 0.0;
    flight.run(&sp, 10.0, |_, v, _| {
        let s = v.state();
        max_thrust_err = max_thrust_err
            .max((s.total_thrust_n() - airframe.weight_n()).abs() / airframe.weight_n());
        max_dev = max_dev.max((s.position_ned_m - hover_point()).norm());
    });
    println!(
        "hover from bad trim: thrust error max {:.4} %, position deviation max {:.2e} m",
        max_thrust_err * 100.0,
        max_dev
    );
    assert!(max_thrust_err < 0.01);
    assert!(max_dev < 0.01);
}

#[test]
fn position_step_overshoot_and_settling() {
    let r = north_step(ControllerParams::default(), 10.0, 15.0);
    println!(
        "10 m north step: overshoot {:.3} m ({:.2} %), 2 % settling {:.2} s, max tilt {:.2} deg, final error {:.4} m",
        r.overshoot_m,
        r.overshoot_m * 10.0,
        r.settle_s,
        r.max_tilt_deg,
        r.final_error_m
    );
    assert!(r.overshoot_m < 1.0, "overshoot {} m", r.overshoot_m);
    assert!(r.settle_s < 10.0, "settling {} s", r.settle_s);
    assert!(r.final_error_m < 0.05);
}

#[test]
fn tilt_never_exceeds_the_limit() {
    for tilt_max_deg in [35.0, 20.0] {
        let params = ControllerParams {
            tilt_max_deg,
            ..Default::default()
        };
        let mut flight = Flight::new(params);
        let mut max_tilt: f64 = 0.0;
        let mut max_tilt_sp: f64 = 0.0;
        let mut track = |_: f64, v: &Vehicle, c: &Controller| {
            max_tilt = max_tilt.max(v.state().tilt_rad());
            max_tilt_sp = max_tilt_sp.max(rowpilot_sim::dynamics::tilt_of(
                &c.status().attitude_setpoint,
            ));
        };
        // Far diagonal jump with a climb and a heading change, then a full
        // reversal at top speed, then a dive with a sidestep.
        let far = Setpoint::position(Vector3::new(80.0, 40.0, -20.0)).with_yaw(1.5);
        flight.run(&far, 5.0, &mut track);
        let back = Setpoint::velocity(Vector3::new(-12.0, -6.0, 1.5)).with_yaw(-1.5);
        flight.run(&back, 4.0, &mut track);
        let side = Setpoint::position(Vector3::new(0.0, 60.0, -8.0)).with_yaw(3.0);
        flight.run(&side, 6.0, &mut track);
        let (tilt, tilt_sp) = (max_tilt.to_degrees(), max_tilt_sp.to_degrees());
        println!("aggressive manoeuvre, limit {tilt_max_deg} deg: max tilt {tilt:.3} deg (set-point max {tilt_sp:.3} deg)");
        assert!(
            tilt <= tilt_max_deg + 0.5,
            "tilt {tilt} deg over {tilt_max_deg}"
        );
        // It really was pushed to the limit.
        assert!(tilt > tilt_max_deg - 1.0);
    }
}

#[test]
fn anti_windup_reduces_overshoot_of_a_saturated_step() {
    // A long step under a tight camera tilt budget (20 deg): the tilt stays
    // saturated for seconds while the vehicle accelerates to top speed.
    let step_m = 60.0;
    let tight = ControllerParams {
        tilt_max_deg: 20.0,
        ..Default::default()
    };
    let on = north_step(tight.clone(), step_m, 25.0);
    let off = north_step(
        ControllerParams {
            anti_windup: false,
            ..tight
        },
        step_m,
        25.0,
    );
    println!("{step_m} m north step, tilt limit 20 deg:");
    for (name, r) in [("anti-windup on ", &on), ("anti-windup off", &off)] {
        println!(
            "  {name}: tilt saturated {:.2} s, overshoot {:.3} m ({:.2} %), 2 % settling {:.2} s, max tilt {:.2} deg",
            r.tilt_saturated_s,
            r.overshoot_m,
            100.0 * r.overshoot_m / step_m,
            r.settle_s,
            r.max_tilt_deg
        );
    }
    assert!(on.tilt_saturated_s > 2.0 && off.tilt_saturated_s > 2.0);
    assert!(
        on.overshoot_m < 0.1 * step_m,
        "with anti-windup {} m",
        on.overshoot_m
    );
    assert!(
        off.overshoot_m > 0.15 * step_m,
        "without anti-windup {} m",
        off.overshoot_m
    );
    assert!(on.overshoot_m < 0.5 * off.overshoot_m);
    assert!(on.settle_s < off.settle_s);
    assert!(on.max_tilt_deg <= 20.5);
}

#[test]
fn yaw_step_reaches_the_setpoint() {
    let mut flight = Flight::new(ControllerParams::default());
    let yaw_sp = 90f64.to_radians();
    let sp = Setpoint::position(hover_point()).with_yaw(yaw_sp);
    let mut reached_s = None;
    let mut max_dev: f64 = 0.0;
    let mut last_err = 0.0;
    flight.run(&sp, 8.0, |t, v, _| {
        let err = (v.state().yaw_rad() - yaw_sp).abs();
        if err > 1f64.to_radians() {
            reached_s = None;
        } else if reached_s.is_none() {
            reached_s = Some(t);
        }
        last_err = err.to_degrees();
        max_dev = max_dev.max((v.state().position_ned_m - hover_point()).norm());
    });
    println!(
        "yaw step 90 deg: within 1 deg for good after {:?} s, final error {last_err:.4} deg, position deviation max {max_dev:.3} m",
        reached_s
    );
    assert!(reached_s.is_some_and(|t| t < 6.0));
    assert!(last_err < 0.1);
    assert!(max_dev < 0.1);
}

#[test]
fn steady_wind_hover_holds_position() {
    let mut flight = Flight::new(ControllerParams::default());
    // 5 m/s from the north-west, blowing towards south-east.
    flight.wind_ned_mps = Vector3::new(-1.0, 1.0, 0.0).normalize() * 5.0;
    let sp = Setpoint::position(hover_point());
    let mut max_dev_early: f64 = 0.0;
    flight.run(&sp, 15.0, |_, v, _| {
        max_dev_early = max_dev_early.max((v.state().position_ned_m - hover_point()).norm());
    });
    let mut max_dev: f64 = 0.0;
    let mut tilt = 0.0;
    flight.run(&sp, 5.0, |_, v, _| {
        max_dev = max_dev.max((v.state().position_ned_m - hover_point()).norm());
        tilt = v.state().tilt_rad().to_degrees();
    });
    println!(
        "5 m/s wind: max deviation {max_dev_early:.3} m while settling (15 s), {max_dev:.4} m after; tilt into the wind {tilt:.2} deg, velocity integrator {:?}",
        flight.controller.velocity_integrator().as_slice()
    );
    assert!(max_dev < 0.2);
    // The integrator, not the position error, carries the drag.
    assert!(flight.controller.velocity_integrator().xy().norm() > 0.5);
}

#[test]
fn velocity_setpoint_and_speed_limits() {
    let params = ControllerParams::default();
    let mut flight = Flight::new(params.clone());
    let mut max_speed: f64 = 0.0;
    let mut max_climb: f64 = 0.0;
    let far = Setpoint::position(Vector3::new(500.0, 0.0, -60.0));
    flight.run(&far, 12.0, |_, v, _| {
        let vel = v.state().velocity_ned_mps;
        max_speed = max_speed.max(vel.xy().norm());
        max_climb = max_climb.max(-vel.z);
    });
    println!(
        "far set-point: max horizontal speed {max_speed:.2} m/s, max climb {max_climb:.2} m/s"
    );
    assert!(max_speed <= params.xy_vel_max_mps * 1.05);
    assert!(max_climb <= params.z_vel_max_up_mps * 1.05);

    // Velocity only, from a fresh hover. The start nearly saturates the
    // tilt, and what back-calculation leaves in the integrator decays with
    // its ~4.5 s time constant (Kp / Ki), hence 15 s.
    let mut flight = Flight::new(params);
    let vel_sp = Vector3::new(2.0, -3.0, 0.5);
    flight.run(&Setpoint::velocity(vel_sp), 15.0, |_, _, _| {});
    let vel = flight.vehicle.state().velocity_ned_mps;
    println!("velocity set-point {vel_sp:?}: flying {vel:?}");
    assert!((vel - vel_sp).norm() < 0.05);
}

#[test]
fn lands_on_the_ground_and_not_through_it() {
    let mut flight = Flight::new(ControllerParams::default());
    let mut lowest: f64 = f64::MIN;
    flight.run(
        &Setpoint::velocity(Vector3::new(0.0, 0.0, 1.5)),
        10.0,
        |_, v, _| {
            lowest = lowest.max(v.state().position_ned_m.z);
        },
    );
    let s = flight.vehicle.state();
    println!("descent: lowest z {lowest}, on ground {}", s.on_ground);
    assert!(lowest <= 0.0);
    assert_eq!(s.position_ned_m.z, 0.0);
}
