//! The agent's MAVLink link against a stand-in autopilot on loopback UDP:
//! a socket of its own with the `mavlink` crate's framing, a reader thread
//! that answers like PX4 or ArduPilot would (commands, the mission
//! protocol, with faults injected where a test asks), and HEARTBEATs at
//! 10 Hz while it is "alive". No part of the link is mocked.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavMessage, MavMissionResult, MavModeFlag, MavState, MavType, ATTITUDE_DATA,
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, MISSION_ACK_DATA, MISSION_COUNT_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{Connectable, MavConnection, MavHeader, UdpConfig, UdpMode};
use rowpilot_agent::link::{
    AutopilotKind, FlightMode, Link, LinkConfig, LinkError, MavCmd, MavFrame, MavResult,
    MissionItem, PositionTarget,
};

/// Every wait in these tests ends by this (wall clock).
const WAIT: Duration = Duration::from_secs(5);

type Conn = mavlink::Connection<MavMessage>;

/// What the stand-in does with what it receives.
#[derive(Default)]
struct Faults {
    /// COMMAND_LONGs to leave unanswered before answering.
    ignore_commands: u32,
    /// Never answer a COMMAND_LONG.
    never_answer: bool,
    /// The result for every command (default ACCEPTED).
    result: Option<MavResult>,
    /// Leave the first MISSION_COUNT unanswered.
    ignore_first_count: bool,
    /// Drop the first MISSION_ITEM_INT received with this seq.
    drop_first_item: Option<u16>,
    /// Answer MISSION_COUNT with this error ACK.
    reject_upload: Option<MavMissionResult>,
    /// Stream requests (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE) of these
    /// message ids are answered UNSUPPORTED; every other one is accepted
    /// at once, outside the faults above, which are about the commands a
    /// test issues.
    unsupported_streams: Vec<u32>,
}

/// Whether `c` is one of the stream keeper's requests.
fn is_stream_request(c: &COMMAND_LONG_DATA) -> bool {
    matches!(
        c.command,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL | MavCmd::MAV_CMD_REQUEST_MESSAGE
    )
}

#[derive(Default)]
struct MissionServer {
    /// The mission the vehicle has.
    items: Vec<MISSION_ITEM_INT_DATA>,
    /// An upload in progress: expected count, items so far, next seq and
    /// when it was requested.
    upload: Option<(u16, Vec<MISSION_ITEM_INT_DATA>, u16, Instant)>,
    counts_seen: u32,
    dropped: bool,
}

/// The vehicle's re-request timeout, as the protocol's item timeout.
const REREQUEST: Duration = Duration::from_millis(100);

struct Behaviour {
    faults: Faults,
    commands_seen: u32,
    mission: MissionServer,
}

impl Behaviour {
    fn on_message(&mut self, msg: &MavMessage, out: &mut Vec<MavMessage>) {
        match msg {
            MavMessage::COMMAND_LONG(c) if is_stream_request(c) => {
                let refused = self.faults.unsupported_streams.contains(&(c.param1 as u32));
                out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result: if refused {
                        MavResult::MAV_RESULT_UNSUPPORTED
                    } else {
                        MavResult::MAV_RESULT_ACCEPTED
                    },
                }));
            }
            MavMessage::COMMAND_LONG(c) => {
                self.commands_seen += 1;
                if self.faults.never_answer || self.commands_seen <= self.faults.ignore_commands {
                    return;
                }
                out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result: self.faults.result.unwrap_or(MavResult::MAV_RESULT_ACCEPTED),
                }));
            }
            MavMessage::MISSION_COUNT(c) => {
                let m = &mut self.mission;
                m.counts_seen += 1;
                if self.faults.ignore_first_count && m.counts_seen == 1 {
                    return;
                }
                if let Some(result) = self.faults.reject_upload {
                    out.push(ack(result));
                    return;
                }
                if c.count == 0 {
                    m.items.clear();
                    out.push(ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                    return;
                }
                m.upload = Some((c.count, Vec::new(), 0, Instant::now()));
                out.push(request(0));
            }
            MavMessage::MISSION_ITEM_INT(it) => {
                let m = &mut self.mission;
                let Some((count, got, next, at)) = &mut m.upload else {
                    return;
                };
                if it.seq != *next {
                    return;
                }
                if self.faults.drop_first_item == Some(it.seq) && !m.dropped {
                    m.dropped = true;
                    return;
                }
                got.push(it.clone());
                *next += 1;
                *at = Instant::now();
                if *next == *count {
                    m.items = std::mem::take(got);
                    m.upload = None;
                    out.push(ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                } else {
                    out.push(request(*next));
                }
            }
            MavMessage::MISSION_REQUEST_LIST(_) => {
                out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: self.mission.items.len() as u16,
                    target_system: 1,
                    target_component: 191,
                }));
            }
            MavMessage::MISSION_REQUEST_INT(r) => {
                if let Some(it) = self.mission.items.get(r.seq as usize) {
                    // Addressed back to the agent, as a vehicle answers.
                    let mut it = it.clone();
                    it.target_component = 191;
                    out.push(MavMessage::MISSION_ITEM_INT(it));
                }
            }
            _ => {}
        }
    }

    /// The vehicle side's own timeout: re-request the item it waits for.
    fn tick(&mut self, out: &mut Vec<MavMessage>) {
        if let Some((_, _, next, at)) = &mut self.mission.upload {
            if at.elapsed() >= REREQUEST {
                *at = Instant::now();
                out.push(request(*next));
            }
        }
    }
}

fn ack(result: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: result,
    })
}

fn request(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: 1,
        target_component: 191,
    })
}

/// Everything the stand-in received, for assertions.
#[derive(Default)]
struct Log {
    msgs: Mutex<Vec<MavMessage>>,
    changed: Condvar,
}

struct StandIn {
    conn: Arc<Conn>,
    port: u16,
    log: Arc<Log>,
    behaviour: Arc<Mutex<Behaviour>>,
    alive: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl StandIn {
    /// A stand-in listening on a free port of 127.0.0.1. With `remote`, it
    /// also sends to that address before anyone speaks (as PX4 SITL sends
    /// to 14540), otherwise it answers whoever spoke last.
    fn start(autopilot: MavAutopilot, custom_mode: u32, faults: Faults) -> StandIn {
        Self::start_to(autopilot, custom_mode, faults, None)
    }

    fn start_to(
        autopilot: MavAutopilot,
        custom_mode: u32,
        faults: Faults,
        remote: Option<u16>,
    ) -> StandIn {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = sock.local_addr().unwrap().port();
        let raw = sock.try_clone().unwrap();
        let conn: Conn = UdpConfig::from_socket(sock, UdpMode::Udpin)
            .unwrap()
            .read_timeout(Duration::from_millis(10))
            .connect::<MavMessage>()
            .unwrap();
        let conn = Arc::new(conn);
        let log = Arc::new(Log::default());
        let behaviour = Arc::new(Mutex::new(Behaviour {
            faults,
            commands_seen: 0,
            mission: MissionServer::default(),
        }));
        let alive = Arc::new(AtomicBool::new(true));
        let stop = Arc::new(AtomicBool::new(false));
        let reader = {
            let (conn, log, behaviour, stop) =
                (conn.clone(), log.clone(), behaviour.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    let mut out = Vec::new();
                    if let Ok((_, msg)) = conn.recv() {
                        behaviour.lock().unwrap().on_message(&msg, &mut out);
                        log.msgs.lock().unwrap().push(msg);
                        log.changed.notify_all();
                    }
                    behaviour.lock().unwrap().tick(&mut out);
                    for m in out {
                        let _ = conn.send(&vehicle_header(), &m);
                    }
                }
            })
        };
        let beater = {
            let (conn, alive, stop) = (conn.clone(), alive.clone(), stop.clone());
            std::thread::spawn(move || {
                let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode,
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot,
                    base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    system_status: MavState::MAV_STATE_STANDBY,
                    mavlink_version: 3,
                });
                while !stop.load(Ordering::Relaxed) {
                    if alive.load(Ordering::Relaxed) {
                        let sent = conn.send(&vehicle_header(), &hb).unwrap_or(0);
                        if let (0, Some(p)) = (sent, remote) {
                            // Nobody spoke yet: send where the agent listens.
                            let mut buf = Vec::new();
                            mavlink::write_v2_msg(&mut buf, vehicle_header(), &hb).unwrap();
                            let _ = raw.send_to(&buf, ("127.0.0.1", p));
                        }
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        StandIn {
            conn,
            port,
            log,
            behaviour,
            alive,
            stop,
            threads: vec![reader, beater],
        }
    }

    fn px4(faults: Faults) -> StandIn {
        Self::start(MavAutopilot::MAV_AUTOPILOT_PX4, 0x0304_0000, faults)
    }

    fn ardupilot(faults: Faults) -> StandIn {
        Self::start(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 5, faults)
    }

    fn config(&self) -> LinkConfig {
        LinkConfig {
            url: format!("udpout:127.0.0.1:{}", self.port),
            command_timeout_ms: 200,
            mission_timeout_ms: 300,
            mission_item_timeout_ms: 100,
            ..LinkConfig::default()
        }
    }

    fn send(&self, msg: &MavMessage) {
        self.conn.send(&vehicle_header(), msg).unwrap();
    }

    /// Waits until the log holds `n` messages that `f` selects; returns them.
    fn wait_for<T>(&self, n: usize, f: impl Fn(&MavMessage) -> Option<T>) -> Vec<T> {
        let end = Instant::now() + WAIT;
        let mut msgs = self.log.msgs.lock().unwrap();
        loop {
            let got: Vec<T> = msgs.iter().filter_map(&f).collect();
            let left = end.saturating_duration_since(Instant::now());
            if got.len() >= n || left.is_zero() {
                return got;
            }
            msgs = self.log.changed.wait_timeout(msgs, left).unwrap().0;
        }
    }

    /// The commands received, less the stream keeper's requests.
    fn commands(&self) -> Vec<COMMAND_LONG_DATA> {
        self.wait_for(0, |m| match m {
            MavMessage::COMMAND_LONG(c) if !is_stream_request(c) => Some(c.clone()),
            _ => None,
        })
    }

    /// Waits for `n` stream requests; returns them.
    fn stream_requests(&self, n: usize) -> Vec<COMMAND_LONG_DATA> {
        self.wait_for(n, |m| match m {
            MavMessage::COMMAND_LONG(c) if is_stream_request(c) => Some(c.clone()),
            _ => None,
        })
    }
}

impl Drop for StandIn {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn vehicle_header() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    }
}

fn open(cfg: &LinkConfig) -> (Link, AutopilotKind) {
    let link = Link::open(cfg).unwrap();
    let hb = link.wait_heartbeat(WAIT).expect("stand-in heartbeat");
    (link, hb.kind)
}

#[test]
fn set_mode_sends_each_autopilots_encoding_chosen_from_its_heartbeat() {
    let px4 = StandIn::px4(Faults::default());
    let (link, kind) = open(&px4.config());
    assert_eq!(kind, AutopilotKind::Px4);
    assert_eq!(link.view().heartbeat.unwrap().mode, FlightMode::Hold);
    link.set_mode(FlightMode::Offboard).unwrap();
    link.set_mode(FlightMode::Mission).unwrap();
    let c = px4.commands();
    assert_eq!(c.len(), 2);
    assert!(c.iter().all(|c| c.command == MavCmd::MAV_CMD_DO_SET_MODE));
    assert_eq!((c[0].param1, c[0].param2, c[0].param3), (1.0, 6.0, 0.0));
    assert_eq!((c[1].param1, c[1].param2, c[1].param3), (1.0, 4.0, 4.0));
    assert_eq!((c[0].target_system, c[0].target_component), (1, 1));
    drop(link);

    let ap = StandIn::ardupilot(Faults::default());
    let (link, kind) = open(&ap.config());
    assert_eq!(kind, AutopilotKind::ArduPilot);
    assert_eq!(link.view().heartbeat.unwrap().mode, FlightMode::Hold);
    link.set_mode(FlightMode::Offboard).unwrap();
    link.set_mode(FlightMode::Rtl).unwrap();
    let c = ap.commands();
    assert_eq!((c[0].param1, c[0].param2), (1.0, 4.0));
    assert_eq!((c[1].param1, c[1].param2), (1.0, 6.0));
    // Copter has no TAKEOFF mode: refused before anything is sent.
    let e = link.set_mode(FlightMode::Takeoff).unwrap_err();
    assert!(matches!(e, LinkError::ModeUnsupported { .. }), "{e}");
    assert_eq!(ap.commands().len(), 2);
}

#[test]
fn an_unanswered_command_is_resent_with_confirmation_plus_one() {
    let px4 = StandIn::px4(Faults {
        ignore_commands: 1,
        ..Faults::default()
    });
    let (link, _) = open(&px4.config());
    link.arm(true).unwrap();
    let c = px4.commands();
    assert_eq!(c.len(), 2, "{c:?}");
    assert_eq!((c[0].confirmation, c[1].confirmation), (0, 1));
    assert!(c
        .iter()
        .all(|c| c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && c.param1 == 1.0));
}

#[test]
fn a_command_never_answered_is_no_ack_after_retries_plus_one_attempts() {
    let px4 = StandIn::px4(Faults {
        never_answer: true,
        ..Faults::default()
    });
    let cfg = LinkConfig {
        command_timeout_ms: 100,
        command_retries: 2,
        ..px4.config()
    };
    let (link, _) = open(&cfg);
    let t0 = Instant::now();
    let e = link
        .command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7])
        .unwrap_err();
    assert!(
        matches!(
            e,
            LinkError::NoAck {
                cmd: MavCmd::MAV_CMD_NAV_LAND,
                attempts: 3
            }
        ),
        "{e}"
    );
    assert!(t0.elapsed() >= Duration::from_millis(300));
    let c = px4.wait_for(3, |m| match m {
        MavMessage::COMMAND_LONG(c) if !is_stream_request(c) => Some(c.clone()),
        _ => None,
    });
    assert_eq!(
        c.iter().map(|c| c.confirmation).collect::<Vec<_>>(),
        [0, 1, 2]
    );
}

#[test]
fn a_refused_command_is_denied_with_its_result() {
    let px4 = StandIn::px4(Faults {
        result: Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
        ..Faults::default()
    });
    let (link, _) = open(&px4.config());
    assert_eq!(
        link.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        )
        .unwrap(),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    let e = link.arm(true).unwrap_err();
    assert!(
        e.to_string().contains("MAV_RESULT_TEMPORARILY_REJECTED"),
        "{e}"
    );
    assert!(matches!(e, LinkError::Denied { .. }));
}

fn mission(n: u16) -> Vec<MissionItem> {
    (0..n)
        .map(|seq| MissionItem {
            seq,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            current: seq == 0,
            autocontinue: true,
            params: [0.5, 1.0, 0.0, f32::from(seq)],
            x: 454_800_000 + i32::from(seq) * 100,
            y: 91_900_000 - i32::from(seq) * 100,
            z: 20.0 + f32::from(seq),
        })
        .collect()
}

#[test]
fn mission_upload_survives_a_dropped_item_and_downloads_equal() {
    let px4 = StandIn::px4(Faults {
        drop_first_item: Some(1),
        ..Faults::default()
    });
    let (link, _) = open(&px4.config());
    let items = mission(4);
    link.upload_mission(&items).unwrap();
    let sent_seq1 = px4.wait_for(0, |m| match m {
        MavMessage::MISSION_ITEM_INT(it) if it.seq == 1 => Some(()),
        _ => None,
    });
    assert_eq!(
        sent_seq1.len(),
        2,
        "item 1 re-sent on the vehicle's re-request"
    );
    assert_eq!(px4.behaviour.lock().unwrap().mission.items.len(), 4);
    assert_eq!(link.download_mission().unwrap(), items);
}

#[test]
fn mission_count_is_resent_when_no_request_comes() {
    let px4 = StandIn::px4(Faults {
        ignore_first_count: true,
        ..Faults::default()
    });
    let (link, _) = open(&px4.config());
    link.upload_mission(&mission(2)).unwrap();
    assert_eq!(px4.behaviour.lock().unwrap().mission.counts_seen, 2);
}

#[test]
fn an_error_mission_ack_names_the_result() {
    let px4 = StandIn::px4(Faults {
        reject_upload: Some(MavMissionResult::MAV_MISSION_NO_SPACE),
        ..Faults::default()
    });
    let (link, _) = open(&px4.config());
    let e = link.upload_mission(&mission(3)).unwrap_err();
    assert!(e.to_string().contains("MAV_MISSION_NO_SPACE"), "{e}");
    assert!(matches!(
        e,
        LinkError::MissionRejected {
            result: MavMissionResult::MAV_MISSION_NO_SPACE,
            ..
        }
    ));
    // Items out of order are refused before anything is sent.
    let mut bad = mission(2);
    bad[1].seq = 5;
    assert!(link
        .upload_mission(&bad)
        .unwrap_err()
        .to_string()
        .contains("seq 5"));
}

fn attitude(t_ms: u32, yaw_deg: f32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: t_ms,
        roll: 0.0,
        pitch: 0.01 * (t_ms as f32 / 20.0),
        yaw: yaw_deg.to_radians(),
        rollspeed: 0.0,
        pitchspeed: 0.0,
        yawspeed: 0.0,
    })
}

/// Waits until the link has seen ATTITUDE at `t_ms`.
fn wait_attitude(link: &Link, t_ms: u32) {
    let end = Instant::now() + WAIT;
    let mut seq = link.update_seq();
    while link
        .view()
        .attitude
        .is_none_or(|a| a.time_s < t_ms as f64 / 1000.0)
    {
        assert!(Instant::now() < end, "ATTITUDE at {t_ms} ms not seen");
        seq = link.wait_update(seq, Duration::from_millis(100));
    }
}

#[test]
fn attitude_is_interpolated_by_vehicle_time() {
    let px4 = StandIn::px4(Faults::default());
    let (link, _) = open(&px4.config());
    for (t, yaw) in [(1000, 170.0), (1020, 178.0), (1040, -174.0)] {
        px4.send(&attitude(t, yaw));
    }
    wait_attitude(&link, 1040);
    assert_eq!(link.view().time_boot_s, Some(1.04));
    let a = link.attitude_at(1.010).unwrap();
    assert!((a.yaw_rad.to_degrees() - 174.0).abs() < 1e-3, "{a:?}");
    assert!((a.pitch_rad - 0.505).abs() < 1e-5, "{a:?}");
    // Across +-180: 178 -> -174 is +8 degrees, a quarter is 180.
    let a = link.attitude_at(1.025).unwrap();
    assert!((a.yaw_rad.to_degrees().abs() - 180.0).abs() < 1e-3, "{a:?}");
    assert_eq!(link.attitude_at(1.1).unwrap().time_s, 1.04);
    assert!(link.attitude_at(1.2).is_none());
    assert!(link.attitude_at(0.85).is_none());
}

#[test]
fn heartbeat_ok_goes_false_when_the_autopilot_stops_beating() {
    let px4 = StandIn::px4(Faults::default());
    let cfg = LinkConfig {
        heartbeat_timeout_s: 0.3,
        ..px4.config()
    };
    let (link, _) = open(&cfg);
    assert!(link.heartbeat_ok());
    px4.alive.store(false, Ordering::Relaxed);
    let t0 = Instant::now();
    while link.heartbeat_ok() {
        assert!(t0.elapsed() < WAIT, "heartbeat_ok still true");
        std::thread::sleep(Duration::from_millis(20));
    }
    // Not before the timeout (less the 100 ms beat it may have just had).
    assert!(
        t0.elapsed() >= Duration::from_millis(190),
        "{:?}",
        t0.elapsed()
    );
    px4.alive.store(true, Ordering::Relaxed);
    assert!(link.wait_heartbeat(WAIT).is_ok());
    assert!(link.heartbeat_ok());
}

fn targets(s: &StandIn, n: usize) -> Vec<SET_POSITION_TARGET_LOCAL_NED_DATA> {
    s.wait_for(n, |m| match m {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) => Some(t.clone()),
        _ => None,
    })
}

#[test]
fn px4_position_targets_are_local_ned_with_position_and_yaw() {
    let px4 = StandIn::px4(Faults::default());
    let (link, _) = open(&px4.config());
    px4.send(&attitude(5_000, 0.0));
    wait_attitude(&link, 5_000);
    link.send_position_target(&PositionTarget {
        ned: [1.0, -2.0, -15.0],
        yaw_rad: Some(0.5),
        velocity_ned: None,
    })
    .unwrap();
    link.send_position_target(&PositionTarget {
        ned: [1.0, -2.0, -15.0],
        yaw_rad: Some(0.5),
        velocity_ned: Some([0.0, 1.5, 0.0]),
    })
    .unwrap();
    let t = targets(&px4, 2);
    assert_eq!(t.len(), 2);
    assert_eq!(t[0].coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
    assert_eq!(t[0].time_boot_ms, 5_000);
    assert_eq!((t[0].x, t[0].y, t[0].z, t[0].yaw), (1.0, -2.0, -15.0, 0.5));
    assert_eq!((t[0].target_system, t[0].target_component), (1, 1));
    let mask = t[0].type_mask.bits();
    assert_eq!(mask, 0b0000_1001_1111_1000);
    assert_eq!(mask, 2552);
    assert_eq!(mask & 0b111, 0, "x, y, z used");
    assert_eq!(mask & (1 << 10), 0, "yaw used");
    assert_ne!(mask & (1 << 11), 0, "yaw rate ignored");
    assert_eq!(mask & (0b111 << 3), 0b111 << 3, "velocity ignored");
    assert_eq!(mask & (0b111 << 6), 0b111 << 6, "acceleration ignored");
    // With a velocity feed-forward, the velocity bits are cleared.
    assert_eq!(t[1].type_mask.bits(), 2552 & !(0b111 << 3));
    assert_eq!(t[1].vy, 1.5);
    assert!(px4.commands().is_empty(), "no CONDITION_YAW on PX4");
}

#[test]
fn ardupilot_position_targets_carry_yaw_and_velocity_in_the_message() {
    // ArduPilot Copter's GUIDED flies the yaw of SET_POSITION_TARGET and
    // resets it to its default on a target that ignores yaw, so the yaw
    // goes in the message, never by a CONDITION_YAW the next target would
    // override; the velocity feed-forward too, or the rows are flown slow.
    let ap = StandIn::ardupilot(Faults::default());
    let (link, _) = open(&ap.config());
    for (yaw_deg, v) in [(90.0f64, None), (91.0, Some([0.0, 3.0, 0.0]))] {
        link.send_position_target(&PositionTarget {
            ned: [3.0, 4.0, -20.0],
            yaw_rad: Some(yaw_deg.to_radians()),
            velocity_ned: v,
        })
        .unwrap();
    }
    let t = targets(&ap, 2);
    assert_eq!(t.len(), 2);
    assert_eq!(t[0].type_mask.bits(), 2552);
    assert_eq!(t[1].type_mask.bits(), 2496, "position, velocity and yaw");
    assert!((t[1].yaw - 91f32.to_radians()).abs() < 1e-6);
    assert_eq!(t[1].vy, 3.0);
    assert!(t
        .iter()
        .all(|t| t.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED));
    assert!(
        ap.commands().is_empty(),
        "no CONDITION_YAW: {:?}",
        ap.commands()
    );
}

#[test]
fn the_link_asks_for_every_stream_it_needs_and_says_what_was_refused() {
    use rowpilot_agent::link::{Answer, NEEDED};
    let ap = StandIn::ardupilot(Faults {
        unsupported_streams: vec![132],
        ..Faults::default()
    });
    let (link, _) = open(&ap.config());
    // One SET_MESSAGE_INTERVAL per needed message at its rate, and
    // HOME_POSITION at once with REQUEST_MESSAGE.
    let reqs = ap.stream_requests(NEEDED.len() + 1);
    for r in NEEDED {
        let got = (reqs.iter())
            .find(|c| c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && c.param1 == r.id as f32)
            .unwrap_or_else(|| panic!("{} not asked for: {reqs:?}", r.name));
        assert!(
            (got.param2 as f64 - 1e6 / r.rate_hz).abs() < 1.0,
            "{}: {got:?}",
            r.name
        );
    }
    assert!(reqs
        .iter()
        .any(|c| c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && c.param1 == 242.0));
    let end = Instant::now() + WAIT;
    loop {
        let v = link.view();
        let all = v
            .streams
            .status
            .iter()
            .all(|s| s.answer != Answer::NotAsked);
        if all {
            let range = v
                .streams
                .status
                .iter()
                .find(|s| s.request.id == 132)
                .unwrap();
            assert!(matches!(
                range.answer,
                Answer::Refused(MavResult::MAV_RESULT_UNSUPPORTED)
            ));
            assert!(
                v.streams.summary().contains("DISTANCE_SENSOR refused"),
                "{}",
                v.streams.summary()
            );
            // Nothing arrives from this stand-in: all four required are missing.
            let missing = v.streams.missing(Instant::now());
            assert!(missing.contains(&"LOCAL_POSITION_NED") && missing.contains(&"HOME_POSITION"));
            break;
        }
        assert!(
            Instant::now() < end,
            "not all answered: {}",
            v.streams.summary()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_vehicle_time_going_back_is_a_reboot_that_drops_home_and_asks_again() {
    use mavlink::dialects::ardupilotmega::{HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA};
    let ap = StandIn::ardupilot(Faults::default());
    let (link, _) = open(&ap.config());
    let first = ap.stream_requests(NEEDED_LEN + 1).len();
    ap.send(&MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: 454_800_000,
        longitude: 91_900_000,
        altitude: 120_500,
        ..Default::default()
    }));
    ap.send(&MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: 95_000,
        x: 3.0,
        ..Default::default()
    }));
    ap.send(&attitude(95_020, 0.0));
    wait_attitude(&link, 95_020);
    let v = link.view();
    assert!(v.home.is_some() && v.local_position.is_some());
    assert_eq!(v.boots, 0);
    // The autopilot reboots: its clock starts again.
    ap.send(&attitude(1_200, 0.0));
    let end = Instant::now() + WAIT;
    while link.view().boots == 0 {
        assert!(Instant::now() < end, "reboot not seen");
        std::thread::sleep(Duration::from_millis(10));
    }
    let v = link.view();
    assert_eq!(v.boots, 1);
    assert!(
        v.home.is_none() && v.local_position.is_none(),
        "old boot's state kept"
    );
    assert_eq!(v.time_boot_s, Some(1.2));
    // Everything is asked for again on the new boot.
    let again = ap.stream_requests(first + NEEDED_LEN);
    assert!(
        again.len() >= first + NEEDED_LEN,
        "{} then {}",
        first,
        again.len()
    );
    // Messages a few milliseconds out of order are not a reboot.
    ap.send(&attitude(1_300, 0.0));
    ap.send(&attitude(1_290, 0.0));
    wait_attitude(&link, 1_290);
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(link.view().boots, 1);
}

const NEEDED_LEN: usize = rowpilot_agent::link::NEEDED.len();

#[test]
fn a_tcp_link_talks_to_an_autopilot_server() {
    use std::net::TcpListener;
    // A TCP server speaking MAVLink 2, as ArduPilot SITL's serial ports and
    // MAVProxy are: it beats, and answers a command with its ACK.
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        use mavlink::TcpConfig;
        // Blocks until the link connects.
        let conn: Arc<Conn> = Arc::new(
            TcpConfig::from_listener(listener)
                .unwrap()
                .connect::<MavMessage>()
                .unwrap(),
        );
        let done = Arc::new(AtomicBool::new(false));
        let beater = {
            let (conn, done) = (conn.clone(), done.clone());
            std::thread::spawn(move || {
                let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 4,
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    system_status: MavState::MAV_STATE_STANDBY,
                    mavlink_version: 3,
                });
                while !done.load(Ordering::Relaxed) {
                    let _ = conn.send(&vehicle_header(), &hb);
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        let end = Instant::now() + WAIT;
        let mut modes = 0;
        while Instant::now() < end && modes == 0 {
            if let Ok((_, MavMessage::COMMAND_LONG(c))) = conn.recv() {
                let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result: MavResult::MAV_RESULT_ACCEPTED,
                });
                conn.send(&vehicle_header(), &ack).unwrap();
                if c.command == MavCmd::MAV_CMD_DO_SET_MODE {
                    modes += 1;
                }
            }
        }
        done.store(true, Ordering::Relaxed);
        beater.join().unwrap();
        modes
    });
    let cfg = LinkConfig {
        url: format!("tcp:127.0.0.1:{port}"),
        ..LinkConfig::default()
    };
    let (link, kind) = open(&cfg);
    assert_eq!(kind, AutopilotKind::ArduPilot);
    assert_eq!(link.view().heartbeat.unwrap().mode, FlightMode::Offboard);
    link.set_mode(FlightMode::Rtl).unwrap();
    assert_eq!(server.join().unwrap(), 1);
    // Nobody listening: a clear error naming the URL.
    let dead = TcpListener::bind("127.0.0.1:0").unwrap();
    let dead_port = dead.local_addr().unwrap().port();
    drop(dead);
    let e = Link::open(&LinkConfig {
        url: format!("tcp:127.0.0.1:{dead_port}"),
        ..LinkConfig::default()
    })
    .err()
    .expect("nothing listens");
    assert!(
        e.to_string()
            .contains(&format!("tcp:127.0.0.1:{dead_port}")),
        "{e}"
    );
}

#[test]
fn udpin_link_answers_an_autopilot_that_speaks_first() {
    // A free port for the link: bind, note, release.
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = LinkConfig {
        url: format!("udpin:127.0.0.1:{port}"),
        command_timeout_ms: 200,
        ..LinkConfig::default()
    };
    let link = Link::open(&cfg).unwrap();
    let px4 = StandIn::start_to(
        MavAutopilot::MAV_AUTOPILOT_PX4,
        0x0006_0000,
        Faults::default(),
        Some(port),
    );
    let hb = link.wait_heartbeat(WAIT).unwrap();
    assert_eq!(
        (hb.kind, hb.mode),
        (AutopilotKind::Px4, FlightMode::Offboard)
    );
    link.set_message_interval(31, 50.0).unwrap();
    let c = px4.stream_requests(0);
    let asked = c
        .iter()
        .find(|c| c.param1 == 31.0)
        .expect("message 31 asked for");
    assert_eq!(asked.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    assert_eq!(asked.param2, 20_000.0);
    // Our own HEARTBEAT reaches it as an onboard controller.
    let ours = px4.wait_for(1, |m| match m {
        MavMessage::HEARTBEAT(h) => Some(h.clone()),
        _ => None,
    });
    assert_eq!(ours[0].mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    assert_eq!(ours[0].autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
}

#[test]
fn drop_stops_the_threads_promptly() {
    let px4 = StandIn::px4(Faults::default());
    let (link, _) = open(&px4.config());
    px4.send(&attitude(6_000, 0.0));
    wait_attitude(&link, 6_000);
    let t0 = Instant::now();
    drop(link);
    assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());
}

#[test]
fn a_bad_url_is_refused_naming_the_field() {
    for url in [
        "tcpin:127.0.0.1:5760",
        "udpout:127.0.0.1",
        "udpin:0.0.0.0:99999",
        "serial:/dev/ttyS1:fast",
    ] {
        let cfg = LinkConfig {
            url: url.into(),
            ..LinkConfig::default()
        };
        let e = Link::open(&cfg).err().expect(url);
        assert!(e.to_string().contains("mavlink.url"), "{url}: {e}");
    }
}

#[test]
fn telemetry_lands_in_the_view_and_takeoff_is_amsl_on_px4() {
    use mavlink::dialects::ardupilotmega::{
        MavDistanceSensor, MavLandedState, MavSensorOrientation, MavSeverity, MavVtolState,
        DISTANCE_SENSOR_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA,
        HOME_POSITION_DATA, STATUSTEXT_DATA,
    };
    let px4 = StandIn::px4(Faults::default());
    let (link, _) = open(&px4.config());
    px4.send(&MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: 454_800_000,
        longitude: 91_900_000,
        altitude: 120_500,
        q: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    }));
    px4.send(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: 9_000,
        lat: 454_800_100,
        lon: 91_900_200,
        alt: 135_500,
        relative_alt: 15_000,
        hdg: 9_000,
        ..Default::default()
    }));
    let range = |cm: u16, orientation| {
        MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
            time_boot_ms: 9_010,
            min_distance: 20,
            max_distance: 4_000,
            current_distance: cm,
            mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
            id: 0,
            orientation,
            covariance: 0,
        })
    };
    px4.send(&range(
        1_480,
        MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
    ));
    // A forward-looking sensor is not the height above the panels.
    px4.send(&range(300, MavSensorOrientation::MAV_SENSOR_ROTATION_NONE));
    px4.send(&MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
        landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
    }));
    px4.send(&MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_WARNING,
        text: "Preflight Fail: low battery".into(),
    }));
    let end = Instant::now() + WAIT;
    let mut seq = 0;
    while link.view().status_texts.is_empty() {
        assert!(Instant::now() < end, "STATUSTEXT not seen");
        seq = link.wait_update(seq, Duration::from_millis(100));
    }
    let v = link.view();
    let g = v.global_position.unwrap();
    assert!((g.lat_deg - 45.48001).abs() < 1e-9 && (g.alt_m - 135.5).abs() < 1e-9);
    assert_eq!(g.heading_deg, Some(90.0));
    assert_eq!(v.home.unwrap().alt_m, 120.5);
    let r = v.distance_sensor.unwrap();
    assert_eq!((r.time_s, r.distance_m), (9.01, 14.8));
    assert_eq!(
        v.landed_state,
        Some(MavLandedState::MAV_LANDED_STATE_IN_AIR)
    );
    assert_eq!(v.status_texts[0].severity, 4);
    assert_eq!(v.status_texts[0].text, "Preflight Fail: low battery");
    assert_eq!(v.time_boot_s, Some(9.01));

    link.takeoff(10.0).unwrap();
    let c = px4.commands();
    assert_eq!(c[0].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    assert_eq!(c[0].param7, 130.5, "home AMSL + 10 m");
    assert!(c[0].param4.is_nan(), "yaw kept");
    assert!(matches!(
        link.takeoff(-1.0),
        Err(LinkError::InvalidArgument { .. })
    ));
}
