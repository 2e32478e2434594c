//! End-to-end check of the SITL's mission protocol and AUTO.MISSION: a
//! client built on the `mavlink` crate uploads a mission over real UDP on
//! 127.0.0.1 (as QGroundControl or MAVSDK would to PX4 SITL), downloads it
//! back, arms, starts it, and follows MISSION_ITEM_REACHED to the landing
//! and the auto-disarm.
//!
//! Every wait polls received messages against a wall-clock deadline.

mod common;

use std::time::{Duration, Instant};

use common::{px4_main_sub, Flight};
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavLandedState, MavMessage, MavMissionResult, MavModeFlag, MavResult, MISSION_ACK_DATA,
    MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA,
};
use rowpilot_sim::mission::global_item;
use rowpilot_sim::scenario::Scenario;

const SPEED: f64 = 5.0;

/// A mission item at local (north, east) of the scenario, `alt` metres
/// above home.
fn item(
    scenario: &Scenario,
    seq: u16,
    command: MavCmd,
    ne: [f64; 2],
    alt: f32,
) -> MISSION_ITEM_INT_DATA {
    global_item(&scenario.local_frame(), seq, command, ne, alt)
}

#[test]
fn mission_is_uploaded_downloaded_and_flown_in_auto_mission_to_a_landing() {
    let started = Instant::now();
    let mut scenario = Scenario::default();
    scenario.wind.gust_m_s = 0.3;
    let [n0, e0, _] = scenario.vehicle.start_ned;
    let plan = [
        item(&scenario, 0, MavCmd::MAV_CMD_NAV_TAKEOFF, [n0, e0], 10.0),
        item(
            &scenario,
            1,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            [n0 + 20.0, e0],
            10.0,
        ),
        item(
            &scenario,
            2,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            [n0 + 20.0, e0 + 10.0],
            10.0,
        ),
        item(
            &scenario,
            3,
            MavCmd::MAV_CMD_NAV_LAND,
            [n0 + 20.0, e0 + 10.0],
            0.0,
        ),
    ];
    let mut flight = Flight::start(scenario, SPEED);
    let c = &mut flight.client;
    c.wait(Duration::from_secs(3), |m| match m {
        MavMessage::HEARTBEAT(_) => Some(()),
        _ => None,
    })
    .expect("HEARTBEAT");
    // MISSION_CURRENT is streamed before there is a mission.
    c.wait(Duration::from_secs(3), |m| match m {
        MavMessage::MISSION_CURRENT(mc) => Some(mc.seq),
        _ => None,
    })
    .expect("MISSION_CURRENT stream");

    // Upload: the vehicle asks for each item.
    c.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: plan.len() as u16,
        target_system: 1,
        target_component: 1,
    }));
    let mut asked = Vec::new();
    let result = loop {
        let next = c
            .wait(Duration::from_secs(2), |m| match m {
                MavMessage::MISSION_REQUEST_INT(r) => Some(Ok(r.seq)),
                MavMessage::MISSION_ACK(a) => Some(Err(a.mavtype)),
                _ => None,
            })
            .expect("MISSION_REQUEST_INT or MISSION_ACK within 2 s");
        match next {
            Ok(seq) => {
                asked.push(seq);
                assert!(asked.len() <= 8, "asked {asked:?}");
                c.send(&MavMessage::MISSION_ITEM_INT(plan[seq as usize].clone()));
            }
            Err(result) => break result,
        }
    };
    assert_eq!(result, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(asked, [0, 1, 2, 3]);

    // Download: what was uploaded comes back.
    c.send(&MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        },
    ));
    let count = c
        .wait(Duration::from_secs(2), |m| match m {
            MavMessage::MISSION_COUNT(mc) => Some(mc.count),
            _ => None,
        })
        .expect("MISSION_COUNT");
    assert_eq!(count as usize, plan.len());
    for (seq, sent) in plan.iter().enumerate() {
        c.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: seq as u16,
            target_system: 1,
            target_component: 1,
        }));
        let got = c
            .wait(Duration::from_secs(2), |m| match m {
                MavMessage::MISSION_ITEM_INT(it) if it.seq == seq as u16 => Some(it.clone()),
                _ => None,
            })
            .expect("MISSION_ITEM_INT");
        assert_eq!(
            (
                got.command,
                got.frame,
                got.x,
                got.y,
                got.z,
                got.autocontinue
            ),
            (
                sent.command,
                sent.frame,
                sent.x,
                sent.y,
                sent.z,
                sent.autocontinue
            ),
            "item {seq}"
        );
        assert_eq!((got.target_system, got.target_component), (245, 190));
    }
    c.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 1,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
    }));

    // Arm once the GNSS checks pass (10 s of sim time), then start.
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let end = Instant::now() + Duration::from_secs(8);
    loop {
        let r = c.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
        if r == MavResult::MAV_RESULT_ACCEPTED {
            break;
        }
        assert!(Instant::now() < end, "arming never accepted: {r:?}");
        c.wait(Duration::from_millis(200), |_| None::<()>);
    }
    assert_eq!(
        c.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t0 = c.sim_s;

    // Every item reached, in order; MISSION_CURRENT follows; AUTO.MISSION
    // in the heartbeat; landed and disarmed at the end.
    let (mut reached, mut currents, mut in_mission) = (Vec::new(), Vec::new(), false);
    let (mut disarmed, mut on_ground) = (false, false);
    c.wait(Duration::from_secs(25), |m| {
        match m {
            MavMessage::MISSION_ITEM_REACHED(r) => reached.push(r.seq),
            MavMessage::MISSION_CURRENT(mc) if currents.last() != Some(&mc.seq) => {
                currents.push(mc.seq)
            }
            MavMessage::HEARTBEAT(h) => {
                in_mission |= px4_main_sub(h.custom_mode) == (4, 4);
                disarmed = in_mission
                    && !h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            MavMessage::EXTENDED_SYS_STATE(s) => {
                on_ground = s.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND
            }
            _ => {}
        }
        (reached.len() == plan.len() && disarmed && on_ground).then_some(())
    })
    .unwrap_or_else(|| {
        panic!("mission not completed: reached {reached:?}, disarmed {disarmed}, on ground {on_ground}")
    });
    eprintln!(
        "mission flown in {:.1} s of sim; MISSION_CURRENT {currents:?}",
        c.sim_s - t0
    );
    assert_eq!(reached, [0, 1, 2, 3]);
    assert!(in_mission);
    for seq in [1, 2, 3] {
        assert!(
            currents.contains(&seq),
            "MISSION_CURRENT {seq} in {currents:?}"
        );
    }

    let (sitl, ap) = flight.finish();
    assert!(!ap.is_armed());
    let p = sitl.estimate().position_ned_m;
    let miss = ((p.x - (n0 + 20.0)).powi(2) + (p.y - (e0 + 10.0)).powi(2)).sqrt();
    assert!(miss < 2.0, "landed {miss:.2} m from the LAND item");
    eprintln!(
        "sim {:.1} s in {:.1} s wall",
        sitl.time_s(),
        started.elapsed().as_secs_f64()
    );
    assert!(started.elapsed() < Duration::from_secs(30));
}
