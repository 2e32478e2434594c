//! The SITL loop end to end, without I/O: take-off and hover on a drifting
//! GNSS estimate, the issue-3 "GNSS and map error" flight along a map row,
//! real-time pacing and the truth log. Each flight test prints what it
//! measured (`cargo test -p rowpilot-sim --test sitl -- --nocapture`).

use std::path::Path;
use std::time::Duration;

use nalgebra::Vector3;
use rowpilot_sim::control::Setpoint;
use rowpilot_sim::scenario::{MapError, Scenario};
use rowpilot_sim::sitl::{Clock, Sitl, SitlError};
use rowpilot_sim::truth::{wrap_half_turn_deg, TruthLog, TRUTH_CSV_HEADER};

const ALTITUDE_M: f64 = 10.0;
/// How often the tests stream set-points and sample the truth, as the agent
/// will (>= 10 Hz).
const SAMPLE_S: f64 = 0.1;

fn example() -> Scenario {
    Scenario::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/example.toml"))
        .unwrap()
}

fn without_gnss_noise(mut s: Scenario) -> Scenario {
    s.gnss.random_walk_sigma_m = 0.0;
    s.gnss.white_sigma_m = 0.0;
    s.gnss.velocity_sigma_m_s = 0.0;
    s
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn std(x: &[f64]) -> f64 {
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0, |m, v| m.max(v.abs()))
}

#[test]
fn sits_still_until_told_then_time_is_sim_time() {
    let mut sitl = Sitl::new(&example()).unwrap();
    assert_eq!(sitl.time_s(), 0.0);
    assert!(sitl.state().on_ground);
    assert!(sitl.last_fix().is_some(), "a fix at boot");
    // No set-point: motors stay off in the wind.
    assert_eq!(sitl.step(2.0), 500);
    assert!(sitl.state().on_ground);
    // (The drag of the wind moves a resting vehicle by micrometres within
    // each integration step before the ground stops it.)
    let moved = sitl.state().position_ned_m - Vector3::new(-10.0, 0.0, 0.0);
    assert!(moved.norm() < 1e-3, "{moved}");
    assert_eq!(sitl.state().total_thrust_n(), 0.0);
    assert!((sitl.time_s() - 2.0).abs() < 1e-12);
    assert_eq!(sitl.time_boot_ms(), 2000);
    // Steps shorter than a controller period accumulate.
    assert_eq!(sitl.step(0.001), 0);
    assert_eq!(sitl.step(0.003), 1);
    assert_eq!(sitl.time_boot_ms(), 2004);
}

#[test]
fn many_short_steps_fly_the_same_flight_as_one_long_one() {
    let s = example();
    let sp = Setpoint::position(Vector3::new(0.0, 5.0, -ALTITUDE_M));
    let mut a = Sitl::new(&s).unwrap();
    let mut b = Sitl::new(&s).unwrap();
    a.set_setpoint(sp);
    b.set_setpoint(sp);
    for _ in 0..3000 {
        a.step(0.001);
    }
    b.step(3.0);
    assert_eq!(a.time_s(), b.time_s());
    assert_eq!(a.state(), b.state());
    assert_eq!(a.estimate(), b.estimate());
    assert!(!a.state().on_ground, "it took off");
}

#[test]
fn airframe_file_is_read_and_a_bad_one_named() {
    let mut s = example();
    s.vehicle.airframe = Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/quad.toml"));
    let sitl = Sitl::new(&s).unwrap();
    assert_eq!(sitl.vehicle().airframe().mass_kg, 1.5);

    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.toml");
    s.vehicle.airframe = Some(missing.clone());
    let err = Sitl::new(&s).unwrap_err();
    assert!(matches!(err, SitlError::ReadAirframe { .. }), "{err}");
    assert!(err.to_string().contains(&missing.display().to_string()));

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "mass_kg = 1.5\n").unwrap();
    s.vehicle.airframe = Some(bad.clone());
    let err = Sitl::new(&s).unwrap_err().to_string();
    assert!(
        err.contains(&bad.display().to_string()) && err.contains("inertia_kg_m2"),
        "{err}"
    );
}

/// Altitude errors over a 20 s hold after 10 s of climb and settling.
struct Hover {
    /// Estimated altitude minus set-point: what the autopilot controls.
    est_alt_err: Vec<f64>,
    /// True altitude minus set-point.
    true_alt_err: Vec<f64>,
    /// Estimated minus true altitude: the GNSS error in the estimate.
    est_err: Vec<f64>,
    horiz_est_err: Vec<f64>,
}

fn take_off_and_hover(s: &Scenario) -> Hover {
    let mut sitl = Sitl::new(s).unwrap();
    let start = sitl.state().position_ned_m;
    let target = Vector3::new(start.x, start.y, -ALTITUDE_M);
    sitl.set_setpoint(Setpoint::position(target));
    sitl.step(10.0);
    let mut h = Hover {
        est_alt_err: vec![],
        true_alt_err: vec![],
        est_err: vec![],
        horiz_est_err: vec![],
    };
    for _ in 0..200 {
        sitl.step(SAMPLE_S);
        let (t, e) = (sitl.state().position_ned_m, sitl.estimate().position_ned_m);
        // Altitude is -down: errors in altitude are minus errors in down.
        h.est_alt_err.push(-(e.z - target.z));
        h.true_alt_err.push(-(t.z - target.z));
        h.est_err.push(-(e.z - t.z));
        h.horiz_est_err.push((e - t).xy().norm());
    }
    h
}

#[test]
fn takes_off_and_holds_10_m_on_a_drifting_estimate() {
    let noisy = take_off_and_hover(&example());
    let quiet = take_off_and_hover(&without_gnss_noise(example()));
    println!(
        "take-off to {ALTITUDE_M} m and 20 s hold, GNSS noise on: estimated altitude error max \
         {:.3} m; true altitude error mean {:+.3} m, max {:.3} m; estimate's altitude error mean \
         {:+.3} m (std {:.3}), horizontal {:.3} m",
        max_abs(&noisy.est_alt_err),
        mean(&noisy.true_alt_err),
        max_abs(&noisy.true_alt_err),
        mean(&noisy.est_err),
        std(&noisy.est_err),
        mean(&noisy.horiz_est_err),
    );
    println!(
        "  GNSS noise off: true altitude error max {:.4} m, estimate error max {:.2e} m",
        max_abs(&quiet.true_alt_err),
        max_abs(&quiet.est_err)
    );
    // The autopilot holds its altitude as it believes it...
    assert!(max_abs(&noisy.est_alt_err) < 0.3);
    // ...so the truth is off by what the estimate is off, and no more.
    for (t, e) in noisy.true_alt_err.iter().zip(&noisy.est_err) {
        assert!(t.abs() <= e.abs() + 0.3, "true {t} vs estimate error {e}");
    }
    assert!(max_abs(&quiet.true_alt_err) < 0.3);
}

/// One flight along map row 1, measured against true row 1.
struct RowRun {
    cross_track: Vec<f64>,
    /// What the map error alone predicts at each sample (see `expected`).
    expected: Vec<f64>,
    /// The estimate's error across the true row at each sample [m].
    est_err_across: Vec<f64>,
    heading_err_deg: Vec<f64>,
    /// Samples at which another true row was nearer than row 1.
    nearer_another_row: usize,
}

/// Takes off, goes to the start of MAP row 1 at 10 m, then follows a carrot
/// running along the map row's centre line at 3 m/s (position with velocity
/// feed-forward, yaw along the map row, streamed at 10 Hz). Samples from
/// 5 s into the row until the carrot is 5 m from its end.
fn fly_map_row(s: &Scenario) -> RowRun {
    const SPEED_MPS: f64 = 3.0;
    let mut sitl = Sitl::new(s).unwrap();
    let map_row = sitl.map_plant().rows[0].clone();
    let true_row = sitl.true_plant().rows[0].clone();
    let h_map = map_row.heading_rad();
    let along = Vector3::new(h_map.cos(), h_map.sin(), 0.0);
    let map_start = Vector3::new(map_row.start[0], map_row.start[1], -ALTITUDE_M);

    let start = sitl.state().position_ned_m;
    let up = Vector3::new(start.x, start.y, -ALTITUDE_M);
    sitl.set_setpoint(Setpoint::position(up).with_yaw(h_map));
    sitl.step(8.0);
    sitl.set_setpoint(Setpoint::position(map_start).with_yaw(h_map));
    sitl.step(10.0);

    // The map line in the true row's frame (a along, c across): the map
    // error rotates row 1 about the plant origin, which is its start, then
    // shifts it, so the map line starts at the shift and leans by the
    // rotation: c(a) = c0 + (a - a0) tan(rotation).
    let h = true_row.heading_rad();
    let (t_along, t_right) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
    let m = s.map_error;
    let a0 = m.north_m * t_along[0] + m.east_m * t_along[1];
    let c0 = m.north_m * t_right[0] + m.east_m * t_right[1];
    let lean = m.rotation_deg.to_radians().tan();
    let expected = |n: f64, e: f64| {
        let a = (n - true_row.start[0]) * t_along[0] + (e - true_row.start[1]) * t_along[1];
        c0 + (a - a0) * lean
    };

    let length = map_row.length_m();
    let mut run = RowRun {
        cross_track: vec![],
        expected: vec![],
        est_err_across: vec![],
        heading_err_deg: vec![],
        nearer_another_row: 0,
    };
    let mut t = 0.0;
    loop {
        let s_c = (SPEED_MPS * t).min(length);
        let mut sp = Setpoint::position(map_start + along * s_c).with_yaw(h_map);
        if s_c < length {
            sp.velocity_ned_mps = Some(along * SPEED_MPS);
        }
        sitl.set_setpoint(sp);
        sitl.step(SAMPLE_S);
        t += SAMPLE_S;
        if s_c > length - 5.0 {
            break;
        }
        if t < 5.0 {
            continue;
        }
        // Against true row 1 itself, not the truth's nearest row: with this
        // map error the vehicle ends the row nearer to row 2.
        let truth = sitl.truth();
        if truth.nearest_row.as_deref() != Some(true_row.id.as_str()) {
            run.nearer_another_row += 1;
        }
        let [n, e, _] = truth.true_ned;
        let err = Vector3::from(truth.est_ned) - Vector3::from(truth.true_ned);
        run.cross_track.push(true_row.cross_track_m(n, e));
        run.expected.push(expected(n, e));
        run.est_err_across
            .push(err.x * t_right[0] + err.y * t_right[1]);
        let yaw_deg = truth.true_rpy_deg[2];
        run.heading_err_deg
            .push(wrap_half_turn_deg(yaw_deg - h.to_degrees()));
    }
    run
}

/// Issue 3, "GNSS and map error": flying the map, the vehicle misses the
/// true row by the map error, give or take the GNSS drift; with a perfect
/// map and GNSS it stays on the row.
#[test]
fn flying_the_map_row_misses_the_true_row_by_the_map_error() {
    let s = example();
    let run = fly_map_row(&s);
    let (ct_mean, ct_std) = (mean(&run.cross_track), std(&run.cross_track));
    let exp_mean = mean(&run.expected);
    let gnss_across = mean(&run.est_err_across);
    let m = s.map_error;
    let h = s.plant.heading_deg.to_radians();
    let shift_across = -m.north_m * h.sin() + m.east_m * h.cos();
    println!(
        "map row 1 at 3 m/s, map error N {} m E {} m rot {} deg, GNSS noise on, wind {} m/s \
         gusts {} m/s: {} samples, {} of them nearer true row 2 than row 1",
        m.north_m,
        m.east_m,
        m.rotation_deg,
        s.wind.mean_m_s,
        s.wind.gust_m_s,
        run.cross_track.len(),
        run.nearer_another_row,
    );
    println!(
        "  true cross-track error mean {ct_mean:+.3} m, std {ct_std:.3} m (range {:+.3} .. \
         {:+.3}); the map error predicts mean {exp_mean:+.3} m (shift across the row \
         {shift_across:+.3} m, rotation leans it {:+.3} m per 10 m along); GNSS error across \
         the row in the estimate mean {gnss_across:+.3} m; map minus GNSS {:+.3} m; heading \
         error mean {:+.3} deg (std {:.3})",
        run.cross_track.iter().cloned().fold(f64::MAX, f64::min),
        run.cross_track.iter().cloned().fold(f64::MIN, f64::max),
        10.0 * m.rotation_deg.to_radians().tan(),
        exp_mean - gnss_across,
        mean(&run.heading_err_deg),
        std(&run.heading_err_deg),
    );
    assert!(
        (ct_mean - exp_mean).abs() < 1.5,
        "mean {ct_mean} vs map error {exp_mean}"
    );
    // What is left is the GNSS bias the controller flew on, to tracking
    // error (gusts, carrot lag).
    assert!((ct_mean - (exp_mean - gnss_across)).abs() < 0.3);
    // The vehicle points along the map row: off by the map's rotation.
    assert!((mean(&run.heading_err_deg) - m.rotation_deg).abs() < 0.3);

    let perfect = Scenario {
        map_error: MapError {
            north_m: 0.0,
            east_m: 0.0,
            rotation_deg: 0.0,
        },
        ..without_gnss_noise(s.clone())
    };
    let run = fly_map_row(&perfect);
    println!(
        "  no map error, no GNSS noise: true cross-track error mean {:+.4} m, std {:.4} m, max \
         |.| {:.4} m; heading error max |.| {:.3} deg",
        mean(&run.cross_track),
        std(&run.cross_track),
        max_abs(&run.cross_track),
        max_abs(&run.heading_err_deg),
    );
    assert!(max_abs(&run.cross_track) < 0.3);
}

#[test]
fn clock_paces_sim_time_at_the_requested_speed() {
    let mut c = Clock::new(10.0).unwrap();
    assert_eq!(c.pace(0.0, Duration::ZERO), Duration::ZERO);
    // 1 s of sim time computed instantly: wait 0.1 s at 10x.
    let sleep = c.pace(1.0, Duration::ZERO);
    assert!((sleep.as_secs_f64() - 0.1).abs() < 1e-12, "{sleep:?}");
    let on_time = Duration::from_millis(100);
    assert!((c.real_time_factor(1.0, on_time).unwrap() - 10.0).abs() < 1e-9);
    assert!(!c.is_lagging(1.0, on_time));
    // The loop needed 0.4 s of wall time for the next second of sim.
    let late = Duration::from_millis(500);
    assert_eq!(c.pace(2.0, late), Duration::ZERO);
    assert!((c.real_time_factor(2.0, late).unwrap() - 4.0).abs() < 1e-9);
    assert!(c.is_lagging(2.0, late));
    // 0.3 s behind is beyond the catch-up allowance: the schedule restarts
    // from there instead of bursting.
    assert_eq!(c.slips(), 1);
    let next = c.pace(2.1, late);
    assert!((next.as_secs_f64() - 0.01).abs() < 1e-9, "{next:?}");
}

#[test]
fn the_clock_never_bursts_through_more_than_a_tenth_of_a_sim_second() {
    // At 1x, 50 ms behind (0.05 s of sim) is caught up: no sleep, no slip.
    let mut c = Clock::new(1.0).unwrap();
    c.pace(0.0, Duration::ZERO);
    assert_eq!(c.pace(1.0, Duration::from_millis(1050)), Duration::ZERO);
    assert_eq!(c.slips(), 0);
    assert!(c.pace(1.1, Duration::from_millis(1050)) > Duration::ZERO);
    // At 10x, 50 ms of wall behind is 0.5 s of sim time, more than
    // MAX_CATCH_UP_SIM_S (0.1 s), although less than MAX_CATCH_UP: the schedule
    // restarts there, and the next period is paced, not burst through.
    let mut c = Clock::new(10.0).unwrap();
    c.pace(0.0, Duration::ZERO);
    let late = Duration::from_millis(150);
    assert_eq!(c.pace(1.0, late), Duration::ZERO);
    assert_eq!(c.slips(), 1);
    let next = c.pace(1.05, late);
    assert!((next.as_secs_f64() - 0.005).abs() < 1e-9, "{next:?}");
    // 5 ms behind at 10x (0.05 s of sim) is still caught up.
    assert_eq!(c.pace(1.1, Duration::from_millis(165)), Duration::ZERO);
    assert_eq!(c.slips(), 1);
}

/// The pacing of a real loop over the SITL, with the wall clock injected:
/// each period costs `cost` of wall time to compute, then the loop sleeps
/// what the clock asks.
fn paced_run(speed: f64, cost: Duration) -> (f64, bool) {
    let mut sitl = Sitl::new(&example()).unwrap();
    sitl.set_setpoint(Setpoint::position(Vector3::new(-10.0, 0.0, -5.0)));
    let mut clock = Clock::new(speed).unwrap();
    let mut wall = Duration::ZERO;
    clock.pace(sitl.time_s(), wall);
    for _ in 0..500 {
        sitl.step(sitl.controller().dt_s());
        wall += cost;
        wall += clock.pace(sitl.time_s(), wall);
    }
    (
        clock.real_time_factor(sitl.time_s(), wall).unwrap(),
        clock.is_lagging(sitl.time_s(), wall),
    )
}

#[test]
fn a_lagging_loop_is_reported() {
    // 4 ms periods at 10x are due every 0.4 ms of wall time.
    let (fast, fast_lag) = paced_run(10.0, Duration::from_micros(50));
    let (slow, slow_lag) = paced_run(10.0, Duration::from_micros(1000));
    println!(
        "pacing at 10x: 0.05 ms per period -> real-time factor {fast:.3}; 1 ms per period -> \
         {slow:.3}"
    );
    assert!((fast - 10.0).abs() < 0.05 && !fast_lag);
    assert!((slow - 4.0).abs() < 0.05 && slow_lag);
}

#[test]
fn truth_log_writes_a_header_and_one_line_per_record() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("truth.csv");
    let mut log = TruthLog::create(&path).unwrap();
    let mut sitl = Sitl::new(&example()).unwrap();
    sitl.set_setpoint(Setpoint::position(Vector3::new(-10.0, 0.0, -5.0)));
    for _ in 0..3 {
        sitl.step(SAMPLE_S);
        log.write(&sitl.truth()).unwrap();
    }
    log.flush().unwrap();
    drop(log);
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4, "{text}");
    assert_eq!(lines[0], TRUTH_CSV_HEADER);
    let columns = TRUTH_CSV_HEADER.split(',').count();
    assert_eq!(columns, 13);
    for (i, line) in lines[1..].iter().enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), columns, "{line}");
        let t: f64 = fields[0].parse().unwrap();
        assert!((t - 0.1 * (i + 1) as f64).abs() < 1e-9);
        // The start, 10 m before row 1's start, is nearest row 2's start.
        assert_eq!(fields[10], "R2");
        for (k, f) in fields.iter().enumerate().filter(|(k, _)| *k != 10) {
            f.parse::<f64>()
                .unwrap_or_else(|_| panic!("field {k} `{f}`"));
        }
    }

    let err = TruthLog::create(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains(&dir.path().display().to_string()),
        "names the path: {err}"
    );
    println!("a directory is refused: {err}");
}
