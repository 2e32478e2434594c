//! End-to-end check of the SITL's MAVLink endpoint: a client built on the
//! `mavlink` crate talks to the vehicle over real UDP on 127.0.0.1, as the
//! agent talks to PX4 SITL, and flies takeoff, OFFBOARD and its failsafe.
//!
//! Every wait polls received messages against a wall-clock deadline; every
//! time compared is the vehicle's sim time from the messages.

mod common;

use std::time::{Duration, Instant};

use common::{px4_main_sub, Client, Flight};
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavType,
    PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use rowpilot_sim::scenario::Scenario;

const SPEED: f64 = 5.0;

/// What only this test asks of the client.
impl Client {
    fn local_position(&mut self) -> [f32; 3] {
        self.wait(Duration::from_secs(1), |m| match m {
            MavMessage::LOCAL_POSITION_NED(p) => Some([p.x, p.y, p.z]),
            _ => None,
        })
        .expect("LOCAL_POSITION_NED")
    }

    fn setpoint(&self, pos: [f32; 3]) {
        use PositionTargetTypemask as M;
        // Position only: everything else ignored explicitly (the crate's
        // default type_mask is X_IGNORE, which would drop x).
        let type_mask = M::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: 0,
                x: pos[0],
                y: pos[1],
                z: pos[2],
                type_mask,
                target_system: 1,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            },
        ));
    }
}

#[test]
fn px4_like_endpoint_arms_takes_off_flies_offboard_and_fails_safe() {
    let started = Instant::now();
    let mut scenario = Scenario::default();
    scenario.wind.gust_m_s = 0.3;
    let mut flight = Flight::start(scenario, SPEED);
    let c = &mut flight.client;

    // HEARTBEAT as PX4's.
    let hb = c
        .wait(Duration::from_secs(3), |m| match m {
            MavMessage::HEARTBEAT(h) => Some(h.clone()),
            _ => None,
        })
        .expect("HEARTBEAT");
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert!(hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
    assert_eq!(px4_main_sub(hb.custom_mode), (4, 3), "boots in Hold");

    // Sim timestamps increase, ATTITUDE and LOCAL_POSITION_NED both.
    let (mut last_att, mut last_pos, mut n_att, mut n_pos) = (0u32, 0u32, 0, 0);
    c.wait(Duration::from_secs(3), |m| {
        match m {
            MavMessage::ATTITUDE(a) => {
                assert!(a.time_boot_ms >= last_att);
                last_att = a.time_boot_ms;
                n_att += 1;
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                assert!(p.time_boot_ms >= last_pos);
                last_pos = p.time_boot_ms;
                n_pos += 1;
            }
            _ => {}
        }
        (n_att >= 20 && n_pos >= 10).then_some(())
    })
    .expect("ATTITUDE and LOCAL_POSITION_NED streams");
    assert!(last_att > 0 && last_pos > 0);

    // Unknown to this autopilot: UNSUPPORTED.
    assert_eq!(
        c.command(MavCmd::MAV_CMD_DO_SEND_BANNER, [0.0; 7]),
        MavResult::MAV_RESULT_UNSUPPORTED
    );

    // Arming waits for the GNSS checks (10 s of sim time after boot).
    let home = c
        .wait(Duration::from_secs(5), |m| match m {
            MavMessage::HOME_POSITION(h) => Some(h.clone()),
            _ => None,
        })
        .expect("HOME_POSITION");
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let end = Instant::now() + Duration::from_secs(8);
    let mut first_refusal = None;
    loop {
        let r = c.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
        if r == MavResult::MAV_RESULT_ACCEPTED {
            break;
        }
        first_refusal.get_or_insert(r);
        assert!(Instant::now() < end, "arming never accepted: {r:?}");
        c.wait(Duration::from_millis(200), |_| None::<()>);
    }
    let armed_at = c.sim_s;
    assert!(armed_at >= 9.9, "armed at {armed_at} s of sim time");
    eprintln!("first arming answer {first_refusal:?}, accepted at sim {armed_at:.2} s");

    // Takeoff to 10 m above home, given AMSL as PX4 wants it.
    let home_amsl = home.altitude as f32 / 1000.0;
    let mut tk = [
        0.0,
        0.0,
        0.0,
        f32::NAN,
        f32::NAN,
        f32::NAN,
        home_amsl + 10.0,
    ];
    tk[4] = f32::NAN;
    assert_eq!(
        c.command(MavCmd::MAV_CMD_NAV_TAKEOFF, tk),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t0 = c.sim_s;
    let alt = c
        .wait(Duration::from_secs(10), |m| match m {
            MavMessage::LOCAL_POSITION_NED(p) if (home.z - p.z - 10.0).abs() < 0.3 => {
                Some(home.z - p.z)
            }
            _ => None,
        })
        .expect("reaches 10 m");
    eprintln!(
        "10 m reached ({alt:.2} m) after {:.2} s of sim",
        c.sim_s - t0
    );
    c.wait(Duration::from_secs(3), |m| match m {
        MavMessage::HEARTBEAT(h) if px4_main_sub(h.custom_mode) == (4, 3) => Some(()),
        _ => None,
    })
    .expect("Takeoff ends in Hold");

    // Offboard: stream at 20 Hz of sim time, then switch.
    let start = c.local_position();
    let target = [start[0] + 10.0, start[1], home.z - 10.0];
    let period = Duration::from_secs_f64(0.05 / SPEED);
    let stream_until =
        |c: &mut Client, dur_sim: f64, mut done: Box<dyn FnMut(&MavMessage) -> bool>| {
            let end_sim = c.sim_s + dur_sim;
            let wall_end = Instant::now() + Duration::from_secs_f64(3.0 * dur_sim / SPEED + 2.0);
            let mut hit = false;
            while c.sim_s < end_sim && Instant::now() < wall_end && !hit {
                c.setpoint(target);
                std::thread::sleep(period);
                c.pump(|m| hit |= done(m));
            }
            hit
        };
    stream_until(c, 1.0, Box::new(|_| false));
    let offboard = [
        MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
        6.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    assert_eq!(
        c.command(MavCmd::MAV_CMD_DO_SET_MODE, offboard),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let reached = stream_until(
        c,
        20.0,
        Box::new(move |m| match m {
            MavMessage::LOCAL_POSITION_NED(p) => {
                let d = ((p.x - target[0]).powi(2)
                    + (p.y - target[1]).powi(2)
                    + (p.z - target[2]).powi(2))
                .sqrt();
                d < 0.5 && p.vx.abs() < 0.3
            }
            _ => false,
        }),
    );
    assert!(reached, "10 m north not reached in 20 s of sim");
    let p = c.local_position();
    eprintln!("offboard target reached: {p:?} for {target:?}");

    // Stop streaming: Hold after COM_OF_LOSS_T (1 s), with a STATUSTEXT.
    let last_sent_sim = c.sim_s;
    let (mut texts, mut hold_at) = (Vec::new(), None);
    c.wait(Duration::from_secs(3), |m| {
        match m {
            MavMessage::STATUSTEXT(s) => texts.push(s.text.to_str().unwrap_or("").to_string()),
            MavMessage::HEARTBEAT(h) if px4_main_sub(h.custom_mode) == (4, 3) => {
                hold_at.get_or_insert(());
            }
            _ => {}
        }
        (hold_at.is_some() && texts.iter().any(|t| t.contains("offboard"))).then_some(())
    })
    .expect("falls back to Hold with a STATUSTEXT");
    let after = c.sim_s - last_sent_sim;
    eprintln!("Hold seen {after:.2} s of sim after the last set-point; texts {texts:?}");
    assert!((1.0..2.2).contains(&after), "Hold after {after} s");

    let (sitl, ap) = flight.finish();
    assert!(ap.is_armed());
    eprintln!(
        "sim {:.1} s in {:.1} s wall",
        sitl.time_s(),
        started.elapsed().as_secs_f64()
    );
    assert!(started.elapsed() < Duration::from_secs(30));
}

#[test]
fn a_sim_clock_standing_still_still_answers_and_sends_heartbeats_in_wall_time() {
    use mavlink::dialects::ardupilotmega::{MavResult, COMMAND_LONG_DATA};
    use mavlink::{MavHeader, Message};
    use rowpilot_sim::autopilot::Autopilot;
    use rowpilot_sim::mavlink_link::{Endpoint, LinkConfig, MavlinkLink};
    use rowpilot_sim::sitl::Sitl;
    use std::net::UdpSocket;

    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let config = LinkConfig {
        offboard: Endpoint {
            bind: "127.0.0.1:0".parse().unwrap(),
            remote: client.local_addr().unwrap(),
        },
        gcs: None,
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::bind(&config).unwrap();
    let sitl = Sitl::new(&Scenario::default()).unwrap();
    let mut ap = Autopilot::new(&sitl);
    // What the client hears: HEARTBEATs, and COMMAND_ACK results.
    let hear = |calls: usize, link: &mut MavlinkLink, ap: &mut Autopilot| {
        for _ in 0..calls {
            link.service(&sitl, ap);
            std::thread::sleep(Duration::from_millis(5));
        }
        let (mut beats, mut acks) = (0, Vec::new());
        let mut buf = [0u8; 512];
        while let Ok(len) = client.recv(&mut buf) {
            let mut r = mavlink::MavlinkReader::new(&buf[..len]);
            let raw = r
                .read_any_raw_message::<MavMessage>()
                .expect("a MAVLink frame");
            match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                Ok(MavMessage::HEARTBEAT(h)) => {
                    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
                    beats += 1;
                }
                Ok(MavMessage::COMMAND_ACK(a)) => acks.push(a.result),
                _ => {}
            }
        }
        (beats, acks)
    };
    // The first service sends every stream once (all due at time 0).
    hear(1, &mut link, &mut ap);
    // The sim time never moves here: the HEARTBEATs come from the wall
    // clock, once a second however often the loop asks ...
    assert_eq!(hear(5, &mut link, &mut ap).0, 0, "within the second");
    std::thread::sleep(Duration::from_millis(1100));
    assert_eq!(hear(3, &mut link, &mut ap).0, 1, "the next second");
    // ... and a command sent meanwhile is answered.
    let header = MavHeader {
        system_id: 245,
        component_id: 190,
        sequence: 0,
    };
    let mut frame = Vec::new();
    mavlink::write_v2_msg(
        &mut frame,
        header,
        &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            param1: 242.0, // HOME_POSITION
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
    )
    .unwrap();
    let to = link.offboard_local_addr().unwrap();
    client.send_to(&frame, ("127.0.0.1", to.port())).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let (_, acks) = hear(2, &mut link, &mut ap);
    assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED]);
}
