//! The SITL vehicle's MAVLink endpoint over UDP, laid out like PX4 SITL's.
//!
//! [`MavlinkLink`] owns the vehicle's UDP sockets and the translation
//! between MAVLink messages and the [`Autopilot`]: it streams the telemetry
//! (HEARTBEAT, SYS_STATUS, ATTITUDE, LOCAL_POSITION_NED,
//! GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION, EXTENDED_SYS_STATE,
//! BATTERY_STATUS) at PX4-like rates that follow SET_MESSAGE_INTERVAL,
//! forwards COMMAND_LONG, SET_POSITION_TARGET_LOCAL_NED and the parameter
//! protocol to the autopilot, and sends COMMAND_ACK, PARAM_VALUE and the
//! autopilot's STATUSTEXTs back. [`MavlinkLink::run`] is the real-time loop:
//! it steps the Sitl at `speed` times real time with a [`Pacer`] and serves
//! the sockets in between. Every `time_boot_ms` / `time_usec` is the Sitl's
//! sim time.
//!
//! Ports as PX4 SITL: the offboard link listens on 14580 and sends to
//! 14540 (where MAVSDK or the agent listens); the GCS link listens on 18570
//! and sends to 14550. Like PX4, a link answers whoever last spoke to it, so
//! a peer on another port is learnt from its first packet. The sockets are
//! plain `std` UDP sockets framed with the `mavlink` crate's reader and
//! writer rather than `mavlink::connect`, whose `udpin` cannot send before
//! it has heard a peer and whose `udpout` cannot listen on a fixed port.
//! Each socket is read by its own thread: the sim loop never blocks on the
//! network, and a burst cannot overflow the socket's buffer while the loop
//! sleeps. Telemetry goes out at sim-time rates, so at `--speed 10` a
//! 50 Hz ATTITUDE is 500 datagrams a wall second.
//!
//! Mission protocol: MISSION_* messages go to the autopilot's
//! [`crate::mission::MissionProtocol`] with the peer and the link they came
//! on, and its answers (and timeout re-requests) go back on that link;
//! MISSION_CURRENT is streamed at 1 Hz and sent when the item changes, with
//! MISSION_ITEM_REACHED, on every link. The dialect is built without
//! MAVLink 2 extension fields, so the `mission_type` extension byte is read
//! from the raw payload and written into the frame here.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    GpsFixType, MavAutopilot, MavBatteryFunction, MavBatteryType, MavFrame, MavMessage,
    MavParamType, MavState, MavSysStatusSensor, MavType, MavVtolState, PositionTargetTypemask,
    ATTITUDE_DATA, BATTERY_STATUS_DATA, COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA,
    GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA,
    LOCAL_POSITION_NED_DATA, MISSION_ACK_DATA, MISSION_CLEAR_ALL_DATA, MISSION_COUNT_DATA,
    MISSION_CURRENT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
    MISSION_REQUEST_LIST_DATA, PARAM_VALUE_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
    STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader, Message, MessageData};
use nalgebra::Vector3;
use thiserror::Error;

use crate::autopilot::{Autopilot, MessageInterval, OffboardTarget, StatusText};
use crate::mission::Peer;
use crate::sitl::{ClockError, Pacer, Sitl};

/// Sim time the loop advances between two services of the sockets:
/// 10 ms, shorter than the fastest stream's period (ATTITUDE, 20 ms).
pub const LOOP_STEP_S: f64 = 0.01;

/// How often the reader threads look at the stop flag.
const READ_TIMEOUT: Duration = Duration::from_millis(50);

/// Longest wall time between two HEARTBEATs, however slowly the sim clock
/// runs: the stream's own 1 Hz.
const KEEPALIVE_PERIOD: Duration = Duration::from_secs(1);

/// One UDP link: where the vehicle listens and where it sends until a peer
/// speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Endpoint {
    pub bind: SocketAddr,
    pub remote: SocketAddr,
}

/// The vehicle's links and identity. The default is PX4 SITL's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkConfig {
    /// The offboard API link (PX4: listens 14580, sends to 14540).
    pub offboard: Endpoint,
    /// The ground-station link (PX4: listens 18570, sends to 14550); `None`
    /// runs without one.
    pub gcs: Option<Endpoint>,
    pub system_id: u8,
    pub component_id: u8,
}

impl Default for LinkConfig {
    fn default() -> Self {
        let addr = |s: &str| s.parse().expect("literal socket address");
        Self {
            offboard: Endpoint {
                bind: addr("0.0.0.0:14580"),
                remote: addr("127.0.0.1:14540"),
            },
            gcs: Some(Endpoint {
                bind: addr("0.0.0.0:18570"),
                remote: addr("127.0.0.1:14550"),
            }),
            system_id: 1,
            component_id: 1,
        }
    }
}

/// Why the link could not start.
#[derive(Debug, Error)]
pub enum LinkError {
    #[error("cannot bind MAVLink UDP socket on {addr}: {source}")]
    Bind { addr: SocketAddr, source: io::Error },
    #[error("MAVLink UDP socket: {0}")]
    Io(#[from] io::Error),
    #[error(transparent)]
    Clock(#[from] ClockError),
}

/// Telemetry streams and their default rates [Hz] of sim time, close to
/// what PX4 streams on its onboard link.
const STREAMS: [(u32, f64); 10] = [
    (HEARTBEAT_DATA::ID, 1.0),
    (SYS_STATUS_DATA::ID, 1.0),
    (ATTITUDE_DATA::ID, 50.0),
    (LOCAL_POSITION_NED_DATA::ID, 30.0),
    (GLOBAL_POSITION_INT_DATA::ID, 10.0),
    (GPS_RAW_INT_DATA::ID, 5.0),
    (HOME_POSITION_DATA::ID, 0.5),
    (EXTENDED_SYS_STATE_DATA::ID, 5.0),
    (BATTERY_STATUS_DATA::ID, 1.0),
    (MISSION_CURRENT_DATA::ID, 1.0),
];

struct Port {
    socket: UdpSocket,
    remote: SocketAddr,
    sequence: u8,
}

struct Incoming {
    port: usize,
    from: SocketAddr,
    system_id: u8,
    component_id: u8,
    /// The `mission_type` extension of a mission message (0 when absent).
    mission_type: u8,
    msg: MavMessage,
}

/// The vehicle's MAVLink endpoint. See the module documentation.
pub struct MavlinkLink {
    config: LinkConfig,
    ports: Vec<Port>,
    rx: Receiver<Incoming>,
    readers: Vec<JoinHandle<()>>,
    readers_stop: Arc<AtomicBool>,
    next_due_s: Vec<f64>,
    buf: Vec<u8>,
    peer_heartbeat_s: Option<f64>,
    warned_frame: bool,
    /// Wall time of the last HEARTBEAT sent.
    heartbeat_at: Option<Instant>,
}

impl MavlinkLink {
    /// Binds the sockets and starts their reader threads.
    pub fn bind(config: &LinkConfig) -> Result<Self, LinkError> {
        let (tx, rx) = mpsc::channel();
        let readers_stop = Arc::new(AtomicBool::new(false));
        let mut ports = Vec::new();
        let mut readers = Vec::new();
        for (i, ep) in std::iter::once(config.offboard)
            .chain(config.gcs)
            .enumerate()
        {
            let socket = UdpSocket::bind(ep.bind).map_err(|source| LinkError::Bind {
                addr: ep.bind,
                source,
            })?;
            let reader = socket.try_clone()?;
            reader.set_read_timeout(Some(READ_TIMEOUT))?;
            let (tx, stop): (Sender<Incoming>, _) = (tx.clone(), readers_stop.clone());
            readers.push(std::thread::spawn(move || read_loop(i, reader, tx, stop)));
            ports.push(Port {
                socket,
                remote: ep.remote,
                sequence: 0,
            });
        }
        Ok(Self {
            config: config.clone(),
            ports,
            rx,
            readers,
            readers_stop,
            next_due_s: vec![0.0; STREAMS.len()],
            buf: Vec::with_capacity(300),
            peer_heartbeat_s: None,
            warned_frame: false,
            heartbeat_at: None,
        })
    }

    /// The address the offboard link listens on (the real port when bound
    /// to port 0).
    pub fn offboard_local_addr(&self) -> io::Result<SocketAddr> {
        self.ports[0].socket.local_addr()
    }

    /// Sim time of the last HEARTBEAT heard from a peer.
    pub fn peer_heartbeat_s(&self) -> Option<f64> {
        self.peer_heartbeat_s
    }

    /// Steps `sitl` under `autopilot` at `speed` times real time and serves
    /// the links until `stop` is set. The Sitl and autopilot are borrowed,
    /// so the caller can inspect the flight afterwards.
    pub fn run(
        &mut self,
        sitl: &mut Sitl,
        autopilot: &mut Autopilot,
        speed: f64,
        stop: &AtomicBool,
    ) -> Result<(), LinkError> {
        let mut pacer = Pacer::new(speed)?;
        while !stop.load(Ordering::Relaxed) {
            self.service(sitl, autopilot);
            autopilot.step(sitl, LOOP_STEP_S);
            pacer.wait_until(sitl.time_s());
        }
        Ok(())
    }

    /// One service of the links without stepping: handles what arrived,
    /// then sends the STATUSTEXTs and the telemetry that is due, and a
    /// HEARTBEAT when none went out for [`KEEPALIVE_PERIOD`] of wall time.
    /// The agent judges the link in wall time, and the sim clock may run
    /// slower than it (a 1280x960 camera drawn from 30 m up takes the
    /// loop to a third of real time): a slow sim must not look like a
    /// lost autopilot.
    pub fn service(&mut self, sitl: &Sitl, autopilot: &mut Autopilot) {
        while let Ok(inc) = self.rx.try_recv() {
            self.ports[inc.port].remote = inc.from;
            self.handle(sitl, autopilot, inc);
        }
        for out in autopilot.mission_poll(sitl) {
            self.send_ext(out.to.link, &out.msg, out.mission_type);
        }
        for st in autopilot.drain_status_texts() {
            self.broadcast(&statustext(&st));
        }
        for msg in autopilot.drain_messages() {
            self.broadcast(&msg);
        }
        for id in autopilot.drain_requested() {
            if let Some(msg) = telemetry(id, sitl, autopilot) {
                self.broadcast(&msg);
            }
        }
        let now = sitl.time_s();
        for (k, &(id, rate_hz)) in STREAMS.iter().enumerate() {
            let interval = match autopilot.message_interval(id) {
                Some(MessageInterval::Disabled) => continue,
                Some(MessageInterval::Every(s)) => s,
                None => 1.0 / rate_hz,
            };
            if now + 1e-9 < self.next_due_s[k] {
                continue;
            }
            // Keep the period but never send a backlog in one burst.
            let next = self.next_due_s[k] + interval;
            self.next_due_s[k] = if next <= now { now + interval } else { next };
            if let Some(msg) = telemetry(id, sitl, autopilot) {
                self.broadcast(&msg);
            }
        }
        if self
            .heartbeat_at
            .is_none_or(|at| at.elapsed() >= KEEPALIVE_PERIOD)
        {
            if let Some(msg) = telemetry(HEARTBEAT_DATA::ID, sitl, autopilot) {
                self.broadcast(&msg);
            }
        }
    }

    fn handle(&mut self, sitl: &Sitl, ap: &mut Autopilot, inc: Incoming) {
        let for_us = |sys: u8, comp: u8| {
            (sys == 0 || sys == self.config.system_id)
                && (comp == 0 || comp == self.config.component_id)
        };
        if is_mission_message(&inc.msg) {
            let to_us = inc
                .msg
                .target_system_id()
                .zip(inc.msg.target_component_id())
                .is_none_or(|(s, c)| for_us(s, c));
            if to_us {
                let from = Peer {
                    system_id: inc.system_id,
                    component_id: inc.component_id,
                    link: inc.port,
                };
                for out in ap.mission_message(sitl, from, &inc.msg, inc.mission_type) {
                    self.send_ext(out.to.link, &out.msg, out.mission_type);
                }
            }
            return;
        }
        match inc.msg {
            MavMessage::HEARTBEAT(_) => self.peer_heartbeat_s = Some(sitl.time_s()),
            MavMessage::COMMAND_LONG(c) if for_us(c.target_system, c.target_component) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let result = ap.command(sitl, c.command, p);
                let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                });
                self.send(inc.port, &ack);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s)
                if for_us(s.target_system, s.target_component) =>
            {
                if s.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED {
                    ap.offboard_setpoint(sitl, offboard_target(&s));
                } else if !self.warned_frame {
                    self.warned_frame = true;
                    let st = StatusText {
                        severity:
                            mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_WARNING,
                        text: format!("Offboard: frame {:?} ignored", s.coordinate_frame),
                    };
                    self.send(inc.port, &statustext(&st));
                }
            }
            MavMessage::PARAM_REQUEST_LIST(r) if for_us(r.target_system, r.target_component) => {
                for idx in 0..ap.params().len() {
                    self.send(inc.port, &param_value(ap, idx));
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) if for_us(r.target_system, r.target_component) => {
                let name = r.param_id.to_str().unwrap_or("");
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|&i| i < ap.params().len())
                } else {
                    ap.params().iter().position(|p| p.0 == name)
                };
                if let Some(idx) = idx {
                    self.send(inc.port, &param_value(ap, idx));
                }
            }
            MavMessage::PARAM_SET(s) if for_us(s.target_system, s.target_component) => {
                let name = s.param_id.to_str().unwrap_or("").to_string();
                match ap.set_param(&name, s.param_value) {
                    Ok((idx, _)) => self.send(inc.port, &param_value(ap, idx)),
                    Err(e) => {
                        let st = StatusText {
                            severity:
                                mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_ERROR,
                            text: e.to_string(),
                        };
                        self.send(inc.port, &statustext(&st));
                        // The peer learns the value still in force, as PX4 answers.
                        if let Some(idx) = ap.params().iter().position(|p| p.0 == name) {
                            self.send(inc.port, &param_value(ap, idx));
                        }
                    }
                }
            }
            _ => {}
        }
    }

    fn broadcast(&mut self, msg: &MavMessage) {
        if matches!(msg, MavMessage::HEARTBEAT(_)) {
            self.heartbeat_at = Some(Instant::now());
        }
        for i in 0..self.ports.len() {
            self.send(i, msg);
        }
    }

    fn send(&mut self, port: usize, msg: &MavMessage) {
        self.send_ext(port, msg, 0);
    }

    /// Sends `msg` with its `mission_type` extension byte set (0: none).
    fn send_ext(&mut self, port: usize, msg: &MavMessage, mission_type: u8) {
        let Some(p) = self.ports.get_mut(port) else {
            return;
        };
        let header = MavHeader {
            system_id: self.config.system_id as u32,
            component_id: self.config.component_id,
            sequence: p.sequence,
        };
        p.sequence = p.sequence.wrapping_add(1);
        self.buf.clear();
        if mavlink::write_v2_msg(&mut self.buf, header, msg).is_ok() {
            if let Some(offset) =
                mission_type_offset(msg.message_id()).filter(|_| mission_type != 0)
            {
                self.buf = with_extension_byte(&self.buf, offset, mission_type, msg);
            }
            // A peer that is not listening yet is normal (PX4 keeps
            // sending too): send errors are not the vehicle's problem.
            let _ = p.socket.send_to(&self.buf, p.remote);
        }
    }
}

impl Drop for MavlinkLink {
    fn drop(&mut self) {
        self.readers_stop.store(true, Ordering::Relaxed);
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
    }
}

/// Binds `config`'s links and runs [`MavlinkLink::run`].
pub fn run(
    sitl: &mut Sitl,
    autopilot: &mut Autopilot,
    config: &LinkConfig,
    speed: f64,
    stop: &AtomicBool,
) -> Result<(), LinkError> {
    MavlinkLink::bind(config)?.run(sitl, autopilot, speed, stop)
}

fn read_loop(port: usize, socket: UdpSocket, tx: Sender<Incoming>, stop: Arc<AtomicBool>) {
    let mut buf = [0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            // ICMP "port unreachable" from an earlier send, and the like.
            Err(_) => continue,
        };
        let mut reader = MavlinkReader::new(&buf[..n]);
        loop {
            match reader.read_any_raw_message::<MavMessage>() {
                Ok(raw) => {
                    let payload = raw.payload();
                    let Ok(msg) = MavMessage::parse(raw.version(), raw.message_id(), payload)
                    else {
                        // A message this dialect cannot decode (e.g. an
                        // unknown enum value): skip it, keep the rest.
                        continue;
                    };
                    let mission_type = mission_type_offset(raw.message_id())
                        .and_then(|k| payload.get(k).copied())
                        .unwrap_or(0);
                    let inc = Incoming {
                        port,
                        from,
                        system_id: raw.system_id() as u8,
                        component_id: raw.component_id(),
                        mission_type,
                        msg,
                    };
                    if tx.send(inc).is_err() {
                        return;
                    }
                }
                Err(MessageReadError::Parse(_)) => continue,
                Err(_) => break,
            }
        }
    }
}

/// The messages routed to the mission protocol.
#[allow(deprecated)]
fn is_mission_message(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_CLEAR_ALL(_)
            | MavMessage::MISSION_ACK(_)
            | MavMessage::MISSION_SET_CURRENT(_)
    )
}

/// Where the `mission_type` extension byte sits in the payload of a
/// message that has one: right after its base fields.
#[allow(deprecated)]
fn mission_type_offset(message_id: u32) -> Option<usize> {
    use mavlink::dialects::ardupilotmega::{MISSION_ITEM_DATA, MISSION_REQUEST_DATA};
    Some(match message_id {
        MISSION_COUNT_DATA::ID => MISSION_COUNT_DATA::ENCODED_LEN,
        MISSION_ITEM_INT_DATA::ID => MISSION_ITEM_INT_DATA::ENCODED_LEN,
        MISSION_ITEM_DATA::ID => MISSION_ITEM_DATA::ENCODED_LEN,
        MISSION_REQUEST_INT_DATA::ID => MISSION_REQUEST_INT_DATA::ENCODED_LEN,
        MISSION_REQUEST_DATA::ID => MISSION_REQUEST_DATA::ENCODED_LEN,
        MISSION_REQUEST_LIST_DATA::ID => MISSION_REQUEST_LIST_DATA::ENCODED_LEN,
        MISSION_CLEAR_ALL_DATA::ID => MISSION_CLEAR_ALL_DATA::ENCODED_LEN,
        MISSION_ACK_DATA::ID => MISSION_ACK_DATA::ENCODED_LEN,
        _ => return None,
    })
}

/// A MAVLink 2 frame (unsigned, as the link writes them) with the payload
/// padded to `offset` and `byte` appended, length and CRC recomputed.
fn with_extension_byte(frame: &[u8], offset: usize, byte: u8, msg: &MavMessage) -> Vec<u8> {
    const HEADER: usize = 10;
    let len = frame[1] as usize;
    let mut out = Vec::with_capacity(HEADER + offset + 3);
    out.extend_from_slice(&frame[..HEADER]);
    out.extend_from_slice(&frame[HEADER..HEADER + len.min(offset)]);
    out.resize(HEADER + offset, 0);
    out.push(byte);
    out[1] = (offset + 1) as u8;
    let crc = mavlink::calculate_crc(&out[1..], MavMessage::extra_crc(msg.message_id()));
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// SET_POSITION_TARGET_LOCAL_NED with its type_mask applied. Each bit set
/// means "ignore"; accelerations and force are ignored whatever the mask.
fn offboard_target(s: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> OffboardTarget {
    use PositionTargetTypemask as M;
    let m = s.type_mask;
    let use_if = |bit: M, v: f32| (!m.contains(bit) && v.is_finite()).then_some(v as f64);
    OffboardTarget {
        position_ned_m: [
            use_if(M::POSITION_TARGET_TYPEMASK_X_IGNORE, s.x),
            use_if(M::POSITION_TARGET_TYPEMASK_Y_IGNORE, s.y),
            use_if(M::POSITION_TARGET_TYPEMASK_Z_IGNORE, s.z),
        ],
        velocity_ned_mps: [
            use_if(M::POSITION_TARGET_TYPEMASK_VX_IGNORE, s.vx),
            use_if(M::POSITION_TARGET_TYPEMASK_VY_IGNORE, s.vy),
            use_if(M::POSITION_TARGET_TYPEMASK_VZ_IGNORE, s.vz),
        ],
        yaw_rad: use_if(M::POSITION_TARGET_TYPEMASK_YAW_IGNORE, s.yaw),
        yaw_rate_radps: use_if(M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE, s.yaw_rate),
    }
}

fn statustext(st: &StatusText) -> MavMessage {
    // STATUSTEXT holds 50 bytes; cut on a character boundary.
    let mut end = st.text.len().min(50);
    while !st.text.is_char_boundary(end) {
        end -= 1;
    }
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: st.severity,
        text: st.text[..end].into(),
    })
}

fn param_value(ap: &Autopilot, idx: usize) -> MavMessage {
    let (name, value) = ap.params()[idx];
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value,
        param_count: ap.params().len() as u16,
        param_index: idx as u16,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

fn cdeg_heading(rad: f64) -> u16 {
    ((rad.to_degrees().rem_euclid(360.0) * 100.0).round() as u16) % 36000
}

/// The telemetry message `id` now, `None` for an id the SITL does not send.
fn telemetry(id: u32, sitl: &Sitl, ap: &Autopilot) -> Option<MavMessage> {
    let t_ms = sitl.time_boot_ms();
    let est = sitl.estimate();
    let (roll, pitch, yaw) = est.attitude.euler_angles();
    let frame = sitl.scenario().local_frame();
    let home = ap.home_ned_m();
    let geo = |ned: Vector3<f64>| frame.to_geo(ned.into());
    let msg = match id {
        HEARTBEAT_DATA::ID => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: ap.mode().custom_mode(),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: ap.base_mode(),
            system_status: if ap.is_armed() {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        }),
        SYS_STATUS_DATA::ID => {
            use MavSysStatusSensor as S;
            let present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | S::MAV_SYS_STATUS_SENSOR_GPS
                | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | S::MAV_SYS_STATUS_SENSOR_BATTERY
                | S::MAV_SYS_STATUS_PREARM_CHECK;
            let gnss_ok = ap.gnss_ok(sitl);
            let mut health = present;
            if !gnss_ok {
                // What a client waits on before arming, as with PX4.
                health.remove(S::MAV_SYS_STATUS_SENSOR_GPS | S::MAV_SYS_STATUS_PREARM_CHECK);
            }
            let b = ap.battery();
            MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                onboard_control_sensors_present: present,
                onboard_control_sensors_enabled: present,
                onboard_control_sensors_health: health,
                load: 250,
                voltage_battery: (b.voltage_v * 1000.0).round() as u16,
                current_battery: (b.current_a * 100.0).round() as i16,
                battery_remaining: (b.remaining * 100.0).round() as i8,
                ..Default::default()
            })
        }
        ATTITUDE_DATA::ID => MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: t_ms,
            roll: roll as f32,
            pitch: pitch as f32,
            yaw: yaw as f32,
            rollspeed: est.body_rates_radps.x as f32,
            pitchspeed: est.body_rates_radps.y as f32,
            yawspeed: est.body_rates_radps.z as f32,
        }),
        LOCAL_POSITION_NED_DATA::ID => {
            let (p, v) = (est.position_ned_m, est.velocity_ned_mps);
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t_ms,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
            })
        }
        GLOBAL_POSITION_INT_DATA::ID => {
            let (p, v) = (est.position_ned_m, est.velocity_ned_mps);
            let g = geo(p);
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: t_ms,
                lat: deg_e7(g.lat_deg),
                lon: deg_e7(g.lon_deg),
                // The scenario's heights are above the ellipsoid; the SITL
                // has no geoid, so they are reported as MSL.
                alt: (g.alt_m * 1000.0).round() as i32,
                relative_alt: ((home.z - p.z) * 1000.0).round() as i32,
                vx: (v.x * 100.0).round() as i16,
                vy: (v.y * 100.0).round() as i16,
                vz: (v.z * 100.0).round() as i16,
                hdg: cdeg_heading(yaw),
            })
        }
        GPS_RAW_INT_DATA::ID => {
            let fix = sitl.last_fix()?;
            let fresh = sitl.time_s() - fix.time_s <= crate::autopilot::GNSS_FIX_TIMEOUT_S;
            let g = geo(Vector3::from(fix.position_ned));
            let v = est.velocity_ned_mps;
            MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: (fix.time_s * 1e6).round() as u64,
                lat: deg_e7(g.lat_deg),
                lon: deg_e7(g.lon_deg),
                alt: (g.alt_m * 1000.0).round() as i32,
                eph: 80,
                epv: 120,
                vel: (v.xy().norm() * 100.0).round() as u16,
                cog: cdeg_heading(v.y.atan2(v.x)),
                fix_type: if fresh {
                    GpsFixType::GPS_FIX_TYPE_3D_FIX
                } else {
                    GpsFixType::GPS_FIX_TYPE_NO_FIX
                },
                satellites_visible: if fresh { 14 } else { 0 },
            })
        }
        HOME_POSITION_DATA::ID => {
            let g = geo(home);
            MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: deg_e7(g.lat_deg),
                longitude: deg_e7(g.lon_deg),
                altitude: (g.alt_m * 1000.0).round() as i32,
                x: home.x as f32,
                y: home.y as f32,
                z: home.z as f32,
                q: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            })
        }
        EXTENDED_SYS_STATE_DATA::ID => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
            landed_state: ap.landed_state(),
        }),
        MISSION_CURRENT_DATA::ID => MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: ap.mission_current(),
        }),
        BATTERY_STATUS_DATA::ID => {
            let b = ap.battery();
            let mut voltages = [u16::MAX; 10];
            let cell_mv = (b.voltage_v / 4.0 * 1000.0).round() as u16;
            voltages[..4].fill(cell_mv);
            MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                current_consumed: b.consumed_mah.round() as i32,
                energy_consumed: -1,
                temperature: i16::MAX,
                voltages,
                current_battery: (b.current_a * 100.0).round() as i16,
                id: 0,
                battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                battery_remaining: (b.remaining * 100.0).round() as i8,
            })
        }
        _ => return None,
    };
    Some(msg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_mask_selects_fields_and_the_crates_default_ignores_only_x() {
        use PositionTargetTypemask as M;
        let mut s = SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vx: 4.0,
            yaw: 0.5,
            type_mask: M::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
                | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
                | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            ..Default::default()
        };
        let t = offboard_target(&s);
        assert_eq!(t.position_ned_m, [Some(1.0), Some(2.0), Some(-3.0)]);
        assert_eq!(t.velocity_ned_mps, [None; 3]);
        assert_eq!(t.yaw_rad, Some(0.5));
        assert_eq!(t.yaw_rate_radps, None);
        s.type_mask = PositionTargetTypemask::default();
        let t = offboard_target(&s);
        assert_eq!(t.position_ned_m[0], None);
        assert_eq!(t.velocity_ned_mps[0], Some(4.0));
    }

    #[test]
    fn mission_type_extension_is_written_and_read_back() {
        let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: 255,
            target_component: 190,
            mavtype: mavlink::dialects::ardupilotmega::MavMissionResult::MAV_MISSION_UNSUPPORTED,
        });
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 9,
        };
        let mut buf = Vec::new();
        mavlink::write_v2_msg(&mut buf, header, &ack).unwrap();
        let offset = mission_type_offset(ack.message_id()).unwrap();
        let frame = with_extension_byte(&buf, offset, 1, &ack);
        // The reader checks the CRC: a bad one would not be read.
        let mut reader = MavlinkReader::new(&frame[..]);
        let raw = reader.read_any_raw_message::<MavMessage>().unwrap();
        assert_eq!(raw.payload().len(), 4);
        assert_eq!(raw.payload()[offset], 1);
        let msg = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()).unwrap();
        assert_eq!(msg, ack);
    }

    #[test]
    fn statustext_is_cut_to_fifty_bytes() {
        let st = StatusText {
            severity: mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_INFO,
            text: "é".repeat(40),
        };
        let MavMessage::STATUSTEXT(m) = statustext(&st) else {
            unreachable!()
        };
        assert_eq!(m.text.to_str().unwrap().len(), 50);
    }
}
