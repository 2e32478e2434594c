//! The autopilot's rules, flown on a [`Sitl`] in sim time.

use super::*;
use crate::scenario::Scenario;

fn calm() -> Scenario {
    let mut s = Scenario::default();
    s.wind.mean_m_s = 0.0;
    s.wind.gust_m_s = 0.0;
    s
}

fn run_until(
    ap: &mut Autopilot,
    sitl: &mut Sitl,
    max_s: f64,
    mut done: impl FnMut(&Autopilot, &Sitl) -> bool,
) -> Option<f64> {
    let end = sitl.time_s() + max_s;
    while sitl.time_s() < end {
        ap.step(sitl, 0.02);
        if done(ap, sitl) {
            return Some(sitl.time_s());
        }
    }
    None
}

fn armed_in_air(alt: f64) -> (Autopilot, Sitl) {
    let mut sitl = Sitl::new(&calm()).unwrap();
    let mut ap = Autopilot::new(&sitl);
    ap.step(&mut sitl, GNSS_CHECKS_S);
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm()),
        MavResult::MAV_RESULT_ACCEPTED
    );
    ap.set_param("MIS_TAKEOFF_ALT", alt as f32).unwrap();
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_NAV_TAKEOFF, nan_alt()),
        MavResult::MAV_RESULT_ACCEPTED
    );
    run_until(&mut ap, &mut sitl, 30.0, |ap, _| {
        ap.mode() == FlightMode::Hold
    })
    .expect("takeoff completes");
    (ap, sitl)
}

fn arm() -> [f32; 7] {
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
}

fn nan_alt() -> [f32; 7] {
    [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN]
}

fn offboard_mode() -> [f32; 7] {
    let base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
    [base, px4_main::OFFBOARD as f32, 0.0, 0.0, 0.0, 0.0, 0.0]
}

#[test]
fn custom_mode_encoding_is_px4s() {
    // Values seen in PX4 SITL heartbeats.
    assert_eq!(FlightMode::Hold.custom_mode(), 0x0304_0000);
    assert_eq!(FlightMode::Offboard.custom_mode(), 0x0006_0000);
    assert_eq!(FlightMode::Takeoff.custom_mode(), 0x0204_0000);
    for m in [
        FlightMode::Manual,
        FlightMode::Posctl,
        FlightMode::Hold,
        FlightMode::Takeoff,
        FlightMode::Land,
        FlightMode::Rtl,
        FlightMode::Offboard,
    ] {
        assert_eq!(FlightMode::from_custom_mode(m.custom_mode()), Some(m));
    }
}

#[test]
fn arming_is_refused_until_the_gnss_checks_pass_then_accepted() {
    let mut sitl = Sitl::new(&calm()).unwrap();
    let mut ap = Autopilot::new(&sitl);
    ap.step(&mut sitl, 1.0);
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm()),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert!(!ap.is_armed());
    assert!(ap
        .drain_status_texts()
        .iter()
        .any(|s| s.text.contains("GNSS")));
    ap.step(&mut sitl, GNSS_CHECKS_S);
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm()),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(ap.is_armed());
    assert!(ap
        .base_mode()
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    // Armed on the ground, the vehicle stays there.
    ap.step(&mut sitl, 2.0);
    assert!(sitl.state().on_ground && ap.is_landed());
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, [0.0; 7]),
        MavResult::MAV_RESULT_UNSUPPORTED
    );
}

#[test]
fn takeoff_reaches_altitude_then_holds_and_disarm_in_air_is_refused() {
    let (mut ap, mut sitl) = armed_in_air(10.0);
    let home = ap.home_ned_m();
    ap.step(&mut sitl, 5.0);
    let est = sitl.estimate().position_ned_m;
    assert!(
        (home.z - est.z - 10.0).abs() < 0.3,
        "alt {}",
        home.z - est.z
    );
    assert!((est.xy() - home.xy()).norm() < 0.5);
    assert_eq!(ap.landed_state(), MavLandedState::MAV_LANDED_STATE_IN_AIR);
    let disarm = [0.0; 7];
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert!(ap.is_armed());
}

#[test]
fn offboard_is_refused_without_a_stream_and_accepted_with_one() {
    let (mut ap, mut sitl) = armed_in_air(10.0);
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, offboard_mode()),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    let target = Vector3::new(sitl.estimate().position_ned_m.x + 10.0, 0.0, -10.0);
    // 2 Hz is not above 2 Hz.
    for _ in 0..4 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
        ap.step(&mut sitl, 0.5);
    }
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, offboard_mode()),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    for _ in 0..20 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
        ap.step(&mut sitl, 0.1);
    }
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, offboard_mode()),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(ap.mode(), FlightMode::Offboard);
    for _ in 0..150 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
        ap.step(&mut sitl, 0.1);
    }
    let err = (sitl.estimate().position_ned_m - target).norm();
    assert!(err < 0.5, "offboard position error {err}");
}

/// Flies a 30 m offboard jump north from a 10 m hover with the tilt
/// and speed parameters set first; (peak tilt [deg], peak horizontal
/// speed [m/s]) of the true vehicle, and what the controller flies with.
fn jump_with_limits(tilt_deg: Option<f32>, vel_mps: Option<f32>) -> (f64, f64, f64, f64) {
    let (mut ap, mut sitl) = armed_in_air(10.0);
    if let Some(t) = tilt_deg {
        ap.set_param("MPC_TILTMAX_AIR", t).unwrap();
    }
    if let Some(v) = vel_mps {
        ap.set_param("MPC_XY_VEL_MAX", v).unwrap();
    }
    let start = sitl.estimate().position_ned_m;
    let target = start + Vector3::new(30.0, 0.0, 0.0);
    for _ in 0..20 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(start));
        ap.step(&mut sitl, 0.05);
    }
    assert_eq!(
        ap.set_mode(&sitl, FlightMode::Offboard),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let (mut tilt, mut speed) = (0.0f64, 0.0f64);
    for _ in 0..400 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
        ap.step(&mut sitl, 0.05);
        let s = sitl.state();
        let z = s.attitude * Vector3::z();
        tilt = tilt.max(z.z.clamp(-1.0, 1.0).acos().to_degrees());
        speed = speed.max(s.velocity_ned_mps.xy().norm());
    }
    let cp = sitl.controller().params();
    (tilt, speed, cp.tilt_max_deg, cp.xy_vel_max_mps)
}

#[test]
fn tilt_and_speed_parameters_reach_the_controller() {
    let (tilt, speed, c_tilt, c_vel) = jump_with_limits(None, None);
    assert_eq!((c_tilt, c_vel), (35.0, 12.0));
    assert!(tilt > 30.0, "default: peak tilt {tilt:.2} deg");
    let (tilt, speed_15, c_tilt, _) = jump_with_limits(Some(15.0), None);
    assert_eq!(c_tilt, 15.0);
    assert!(tilt <= 15.5, "MPC_TILTMAX_AIR 15: peak tilt {tilt:.2} deg");
    let (_, slow, _, c_vel) = jump_with_limits(None, Some(3.0));
    assert_eq!(c_vel, 3.0);
    assert!(
        slow <= 3.3 && slow < speed,
        "MPC_XY_VEL_MAX 3: peak speed {slow:.2} m/s (default {speed:.2}, tilt 15: {speed_15:.2})"
    );
}

#[test]
fn losing_the_stream_falls_back_to_hold_after_com_of_loss_t_not_before() {
    let (mut ap, mut sitl) = armed_in_air(10.0);
    let here = sitl.estimate().position_ned_m;
    for _ in 0..20 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(here));
        ap.step(&mut sitl, 0.05);
    }
    assert_eq!(
        ap.set_mode(&sitl, FlightMode::Offboard),
        MavResult::MAV_RESULT_ACCEPTED
    );
    ap.drain_status_texts();
    // A velocity set-point: the vehicle moves while the stream lasts.
    let v = OffboardTarget {
        velocity_ned_mps: [Some(2.0), Some(0.0), Some(0.0)],
        ..Default::default()
    };
    for _ in 0..20 {
        ap.offboard_setpoint(&sitl, v);
        ap.step(&mut sitl, 0.05);
    }
    let last = ap.offboard_last_s().unwrap();
    let wait = 0.97 - (sitl.time_s() - last);
    ap.step(&mut sitl, wait);
    assert_eq!(
        ap.mode(),
        FlightMode::Offboard,
        "too early at {}",
        sitl.time_s() - last
    );
    let t = run_until(&mut ap, &mut sitl, 1.0, |ap, _| {
        ap.mode() == FlightMode::Hold
    })
    .expect("falls back to Hold");
    let after = t - last;
    assert!((1.0..1.03).contains(&after), "Hold after {after} s");
    let texts = ap.drain_status_texts();
    assert!(
        texts
            .iter()
            .any(|s| s.text.contains("offboard control lost")),
        "{texts:?}"
    );
    // Hold keeps the position where it was entered.
    let held = ap.hold_ned_m();
    ap.step(&mut sitl, 8.0);
    let drift = (sitl.estimate().position_ned_m - held).norm();
    assert!(drift < 1.0, "drift from hold {drift}");
}

#[test]
fn land_lands_and_auto_disarms() {
    let (mut ap, mut sitl) = armed_in_air(5.0);
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    run_until(&mut ap, &mut sitl, 5.0, |ap, _| {
        ap.landed_state() == MavLandedState::MAV_LANDED_STATE_LANDING
    })
    .expect("landing state");
    let landed = run_until(&mut ap, &mut sitl, 30.0, |ap, _| ap.is_landed()).expect("lands");
    assert!(ap.is_armed(), "not disarmed before COM_DISARM_LAND");
    let disarmed = run_until(&mut ap, &mut sitl, 5.0, |ap, _| !ap.is_armed()).expect("auto-disarm");
    assert!(
        (disarmed - landed - 2.0).abs() < 0.05,
        "{}",
        disarmed - landed
    );
    ap.step(&mut sitl, 3.0);
    assert!(sitl.state().on_ground);
    // Disarmed, the motors are cut, as PX4's: no thrust is left.
    assert!(!sitl.motors_enabled());
    assert!(
        sitl.state().total_thrust_n() < 1e-3,
        "{}",
        sitl.state().total_thrust_n()
    );
}

#[test]
fn rtl_climbs_flies_home_and_lands() {
    let (mut ap, mut sitl) = armed_in_air(5.0);
    ap.set_param("RTL_RETURN_ALT", 15.0).unwrap();
    let home = ap.home_ned_m();
    let away = Vector3::new(home.x + 20.0, home.y + 10.0, home.z - 5.0);
    for _ in 0..10 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(away));
        ap.step(&mut sitl, 0.05);
    }
    assert_eq!(
        ap.set_mode(&sitl, FlightMode::Offboard),
        MavResult::MAV_RESULT_ACCEPTED
    );
    for _ in 0..200 {
        ap.offboard_setpoint(&sitl, OffboardTarget::position(away));
        ap.step(&mut sitl, 0.05);
    }
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut top = f64::MAX;
    run_until(&mut ap, &mut sitl, 60.0, |ap, s| {
        top = top.min(s.estimate().position_ned_m.z);
        !ap.is_armed()
    })
    .expect("RTL ends disarmed");
    assert!(
        (home.z - top - 15.0).abs() < 0.7,
        "rtl alt {}",
        home.z - top
    );
    let est = sitl.estimate().position_ned_m;
    assert!((est.xy() - home.xy()).norm() < 1.5);
}

mod mission_flight {
    use super::*;
    use crate::mission::Peer;
    use mavlink::dialects::ardupilotmega::{MavMissionResult, MISSION_COUNT_DATA};

    const GCS: Peer = Peer {
        system_id: 255,
        component_id: 190,
        link: 0,
    };

    fn item(sitl: &Sitl, seq: u16, command: MavCmd, ne: [f64; 2], alt: f32) -> MavMessage {
        let frame = sitl.scenario().local_frame();
        MavMessage::MISSION_ITEM_INT(crate::mission::global_item(&frame, seq, command, ne, alt))
    }

    fn upload(ap: &mut Autopilot, sitl: &Sitl, items: &[MavMessage]) -> MavMissionResult {
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            ..Default::default()
        });
        ap.mission_message(sitl, GCS, &count, 0);
        let mut last = Vec::new();
        for it in items {
            last = ap.mission_message(sitl, GCS, it, 0);
        }
        last.iter()
            .find_map(|o| match &o.msg {
                MavMessage::MISSION_ACK(a) => Some(a.mavtype),
                _ => None,
            })
            .expect("ACK after the last item")
    }

    fn reached(ap: &mut Autopilot, seen: &mut Vec<u16>) {
        for m in ap.drain_messages() {
            if let MavMessage::MISSION_ITEM_REACHED(r) = m {
                seen.push(r.seq);
            }
        }
    }

    #[test]
    fn mission_mode_is_refused_without_a_mission() {
        let mut sitl = Sitl::new(&calm()).unwrap();
        let mut ap = Autopilot::new(&sitl);
        ap.step(&mut sitl, GNSS_CHECKS_S);
        let mission_mode = [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            px4_main::AUTO as f32,
            px4_auto::MISSION as f32,
            0.0,
            0.0,
            0.0,
            0.0,
        ];
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, mission_mode),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
            MavResult::MAV_RESULT_DENIED
        );
        assert_eq!(ap.mode(), FlightMode::Hold);
        assert!(!ap.is_armed());
        assert_eq!(FlightMode::Mission.custom_mode(), 0x0404_0000);
        assert_eq!(
            FlightMode::from_custom_mode(0x0404_0000),
            Some(FlightMode::Mission)
        );
    }

    #[test]
    fn mission_start_flies_takeoff_waypoints_and_land_then_disarms() {
        let mut sitl = Sitl::new(&calm()).unwrap();
        let mut ap = Autopilot::new(&sitl);
        let start = sitl.estimate().position_ned_m;
        let (n0, e0) = (start.x, start.y);
        let items = [
            item(&sitl, 0, MavCmd::MAV_CMD_NAV_TAKEOFF, [n0, e0], 10.0),
            item(
                &sitl,
                1,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                [n0 + 20.0, e0],
                10.0,
            ),
            item(
                &sitl,
                2,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                [n0 + 20.0, e0 + 10.0],
                10.0,
            ),
            item(
                &sitl,
                3,
                MavCmd::MAV_CMD_NAV_LAND,
                [n0 + 20.0, e0 + 10.0],
                0.0,
            ),
        ];
        assert_eq!(
            upload(&mut ap, &sitl, &items),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        ap.step(&mut sitl, GNSS_CHECKS_S);
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(ap.is_armed(), "MISSION_START arms");
        assert_eq!(ap.mode(), FlightMode::Mission);
        let home = ap.home_ned_m();
        let mut seen = Vec::new();
        let mut top = f64::MAX;
        let t0 = sitl.time_s();
        let mut touchdown = None;
        let end = run_until(&mut ap, &mut sitl, 120.0, |ap, s| {
            top = top.min(s.estimate().position_ned_m.z);
            if ap.is_landed() && top < home.z - 5.0 {
                touchdown.get_or_insert(s.estimate().position_ned_m);
            }
            !ap.is_armed()
        })
        .expect("the mission ends disarmed");
        eprintln!("mission flown in {:.1} s of sim", end - t0);
        reached(&mut ap, &mut seen);
        assert_eq!(seen, [0, 1, 2, 3]);
        assert!(ap.is_landed(), "disarmed after landing");
        ap.step(&mut sitl, 3.0);
        assert!(!ap.is_armed() && sitl.state().on_ground);
        // On the estimate, as PX4 flies; the GNSS error moves the truth.
        let p = touchdown.expect("touchdown");
        let miss = (p.xy() - Vector2::new(n0 + 20.0, e0 + 10.0)).norm();
        assert!(miss < 1.0, "landed {miss} m from the LAND item");
        assert!(
            (home.z - top - 10.0).abs() < 1.0,
            "flew at {}",
            home.z - top
        );
        assert_eq!(ap.mission_current(), 0, "reset after landing");
    }

    #[test]
    fn a_mission_without_land_ends_in_hold_at_the_last_waypoint() {
        let (mut ap, mut sitl) = armed_in_air(5.0);
        let p = sitl.estimate().position_ned_m;
        let goal = [p.x + 10.0, p.y - 5.0];
        let items = [item(&sitl, 0, MavCmd::MAV_CMD_NAV_WAYPOINT, goal, 8.0)];
        assert_eq!(
            upload(&mut ap, &sitl, &items),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        assert_eq!(
            ap.set_mode(&sitl, FlightMode::Mission),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let mut seen = Vec::new();
        run_until(&mut ap, &mut sitl, 40.0, |ap, _| {
            ap.mode() == FlightMode::Hold
        })
        .expect("Hold at the end");
        reached(&mut ap, &mut seen);
        assert_eq!(seen, [0]);
        ap.step(&mut sitl, 5.0);
        let est = sitl.estimate().position_ned_m;
        assert!((est.xy() - Vector2::new(goal[0], goal[1])).norm() < 1.0);
        assert!((ap.home_ned_m().z - est.z - 8.0).abs() < 0.5);
        assert!(ap.is_armed());
    }
}

#[test]
fn params_and_message_intervals() {
    let sitl = Sitl::new(&calm()).unwrap();
    let mut ap = Autopilot::new(&sitl);
    assert_eq!(ap.param("COM_OF_LOSS_T"), Some(1.0));
    assert_eq!(ap.params().len(), PARAM_SPECS.len());
    assert!(matches!(
        ap.set_param("NOPE", 1.0),
        Err(ParamError::Unknown(_))
    ));
    assert!(ap.set_param("COM_OF_LOSS_T", -1.0).is_err());
    assert_eq!(ap.set_param("COM_OF_LOSS_T", 2.0), Ok((0, 2.0)));
    ap.set_param("MPC_TILTMAX_AIR", 20.0).unwrap();
    assert!(ap.drain_status_texts().is_empty());
    let p = [32.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let Some(MessageInterval::Every(dt)) = ap.message_interval(32) else {
        panic!("interval not stored");
    };
    assert!((dt - 0.1).abs() < 1e-9);
    let p = [32.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    ap.command(&sitl, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p);
    assert_eq!(ap.message_interval(32), Some(MessageInterval::Disabled));
    // REQUEST_MESSAGE: queued once each, bounded under a flood; a bad
    // id is denied.
    let home = [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    for _ in 0..1000 {
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_REQUEST_MESSAGE, home),
            MavResult::MAV_RESULT_ACCEPTED
        );
    }
    let queued = ap.drain_requested();
    assert_eq!((queued.len(), queued[0]), (64, 242));
    assert!(ap.drain_requested().is_empty());
    let nan = [f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        ap.command(&sitl, MavCmd::MAV_CMD_REQUEST_MESSAGE, nan),
        MavResult::MAV_RESULT_DENIED
    );
}
