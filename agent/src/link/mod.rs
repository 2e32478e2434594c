//! The agent's MAVLink link to PX4 or ArduPilot, as an onboard computer.
//!
//! [`Link`] owns the connection (UDP, TCP or serial, through the `mavlink`
//! crate) and three threads: a reader that owns the receive side, decodes
//! the autopilot's telemetry into the shared [`VehicleView`] and hands
//! COMMAND_ACKs and mission messages to whoever is waiting for them; a
//! 1 Hz HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER; and the stream keeper,
//! which asks the autopilot for the telemetry the agent needs
//! (`streams.rs`) when it is first heard, after it rebooted, and whenever
//! a stream stops. A vehicle time going back is a reboot: the view drops
//! what belonged to the old boot (home, positions) and counts the boot.
//! Everything else is a
//! call on `&self` from any thread: set-points
//! ([`Link::send_position_target`]), commands with the COMMAND_ACK
//! protocol ([`Link::command`] and the helpers over it), and the mission
//! protocol ([`Link::upload_mission`], [`Link::download_mission`], in
//! `mission.rs`). Dropping the link stops and joins its threads.
//!
//! The reader never blocks a caller: a caller waits on a condition
//! variable the reader signals after each message, so telemetry keeps
//! flowing while a command or a mission transfer waits for its answer.

mod config;
mod error;
mod mission;
mod mode;
mod streams;
mod view;

pub use config::{LinkConfig, LinkUrl};
pub use error::LinkError;
pub use mission::MissionItem;
pub use mode::{AutopilotKind, FlightMode};
pub use streams::{Answer, StreamRequest, StreamStatus, Streams, NEEDED};
pub use view::{
    Attitude, AttitudeHistory, Battery, GlobalPosition, Gps, Heartbeat, Home, LinkStats,
    LocalPosition, Rangefinder, StatusText, VehicleView, ATTITUDE_HISTORY_S, ATTITUDE_NEAREST_S,
    STATUS_TEXTS_KEPT,
};

/// The dialect's types the API takes and returns.
pub use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMissionResult, MavResult, MavSysStatusSensor,
};

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavMessage, MavModeFlag, MavSensorOrientation, MavState, MavType,
    PositionTargetTypemask, COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::error::MessageReadError;
use mavlink::{
    Connectable, MavConnection, MavHeader, Message, SerialConfig, TcpConfig, TcpMode, UdpConfig,
    UdpMode,
};

/// How often the reader looks at the stop flag when nothing arrives.
const READ_TIMEOUT: Duration = Duration::from_millis(50);
/// Our HEARTBEAT period.
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// COMMAND_ACKs kept for waiting callers; an ACK older than the newest
/// this many is of no interest to anyone.
const ACKS_KEPT: usize = 32;
/// Mission messages queued for a transfer; beyond it (nobody is
/// transferring) they are dropped.
const MISSION_QUEUE: usize = 64;
/// MAV_COMP_ID_AUTOPILOT1, the component commands go to until a HEARTBEAT
/// tells us the autopilot's.
const AUTOPILOT_COMPONENT: u8 = 1;
/// How often the stream keeper looks at the streams.
const STREAMS_PERIOD: Duration = Duration::from_millis(250);
/// A stream request waits this long for its ACK, once: the keeper must not
/// hold the command lock for seconds while a mode change waits.
const STREAM_REQUEST_TIMEOUT: Duration = Duration::from_millis(500);
/// A vehicle time this far behind the latest is a reboot, not reordering
/// (messages of one tick carry times a few milliseconds apart).
const REBOOT_BACKSTEP_S: f64 = 0.5;

/// Type-mask bits of SET_POSITION_TARGET_LOCAL_NED; each set bit means
/// "ignore this field".
pub mod type_mask {
    pub const X: u16 = 1;
    pub const Y: u16 = 2;
    pub const Z: u16 = 4;
    pub const VX: u16 = 8;
    pub const VY: u16 = 16;
    pub const VZ: u16 = 32;
    pub const AX: u16 = 64;
    pub const AY: u16 = 128;
    pub const AZ: u16 = 256;
    pub const YAW: u16 = 1024;
    pub const YAW_RATE: u16 = 2048;
    /// Position + yaw: 0b0000_1001_1111_1000 = 2552. PX4 OFFBOARD and
    /// ArduPilot Copter GUIDED both fly the yaw given here.
    pub const POSITION_YAW: u16 = VX | VY | VZ | AX | AY | AZ | YAW_RATE;
    /// Position only: 0b1101_1111_1000 = 3576 (the autopilot keeps its own
    /// yaw rule; ArduPilot then turns to its default heading).
    pub const POSITION: u16 = POSITION_YAW | YAW;
    /// Position, velocity feed-forward and yaw: 0b1001_1100_0000 = 2496.
    pub const POSITION_VELOCITY_YAW: u16 = AX | AY | AZ | YAW_RATE;
}

/// A local NED set-point for Offboard / GUIDED.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionTarget {
    /// Position in the autopilot's local NED frame [m].
    pub ned: [f64; 3],
    /// Heading from North, clockwise [rad]; `None` keeps the current one.
    pub yaw_rad: Option<f64>,
    /// Velocity feed-forward NED [m/s]: the autopilot adds it to what its
    /// position loop asks, so a moving set-point is flown at its speed
    /// rather than chased.
    pub velocity_ned: Option<[f64; 3]>,
}

impl PositionTarget {
    /// The type mask of this set-point; the same for PX4 and ArduPilot,
    /// which both honour position, velocity and yaw in
    /// SET_POSITION_TARGET_LOCAL_NED.
    pub fn type_mask(&self) -> u16 {
        use type_mask as m;
        let mut mask = m::POSITION_YAW;
        if self.velocity_ned.is_some() {
            mask &= !(m::VX | m::VY | m::VZ);
        }
        if self.yaw_rad.is_none() {
            mask |= m::YAW;
        }
        mask
    }
}

struct State {
    view: VehicleView,
    /// Bumped on every message from the autopilot.
    seq: u64,
    attitude: AttitudeHistory,
    target_system: Option<u8>,
    target_component: Option<u8>,
    /// COMMAND_ACKs by arrival number.
    acks: VecDeque<(u64, COMMAND_ACK_DATA)>,
    acks_received: u64,
}

struct Inner {
    cfg: LinkConfig,
    conn: mavlink::Connection<MavMessage>,
    /// UDP returns from `recv` on its read timeout; serial's `recv` retries
    /// timeouts forever, so it is read with `try_recv` (one read with the
    /// port's timeout) instead.
    blocking_recv: bool,
    /// A udpin link has nobody to send to until it has heard a peer.
    udpin: bool,
    state: Mutex<State>,
    changed: Condvar,
    stop: AtomicBool,
    /// Mission messages from the autopilot, for the one transfer at a time
    /// that holds this lock.
    mission_rx: Mutex<Receiver<MavMessage>>,
    /// One COMMAND_LONG waiting for its ACK at a time: two waiters for the
    /// same command could not tell their ACKs apart.
    command_lock: Mutex<()>,
}

/// The MAVLink link. See the module documentation.
pub struct Link {
    inner: Arc<Inner>,
    reader: Option<JoinHandle<()>>,
    heartbeat: Option<JoinHandle<()>>,
    streams: Option<JoinHandle<()>>,
    /// Dropped to wake the heartbeat and stream threads at once on
    /// shutdown.
    heartbeat_stop: Option<mpsc::Sender<()>>,
    streams_stop: Option<mpsc::Sender<()>>,
}

impl Inner {
    /// Waits on `changed` for at most `left`, a poisoned lock taken as is
    /// (the reader thread's panic must not stop the callers' timeouts).
    fn wait_changed<'a>(&self, st: MutexGuard<'a, State>, left: Duration) -> MutexGuard<'a, State> {
        self.changed
            .wait_timeout(st, left)
            .unwrap_or_else(|e| e.into_inner())
            .0
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic in another holder leaves plain data behind; keep going.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Link {
    /// Validates `cfg`, opens the transport and starts the reader and
    /// heartbeat threads. Does not wait for the autopilot: see
    /// [`Link::wait_heartbeat`].
    pub fn open(cfg: &LinkConfig) -> Result<Link, LinkError> {
        cfg.validate()?;
        let url = LinkUrl::parse(&cfg.url)?;
        let open_err = |source| LinkError::Open {
            url: cfg.url.clone(),
            source,
        };
        let (mut conn, blocking_recv, udpin) = match &url {
            LinkUrl::UdpIn { .. } | LinkUrl::UdpOut { .. } => {
                let udpin = matches!(url, LinkUrl::UdpIn { .. });
                let mode = if udpin {
                    UdpMode::Udpin
                } else {
                    UdpMode::Udpout
                };
                let addr = url.socket_addr_text().expect("a UDP url has an address");
                let conn = UdpConfig::new(addr, mode)
                    .read_timeout(READ_TIMEOUT)
                    .connect::<MavMessage>()
                    .map_err(open_err)?;
                (conn, true, udpin)
            }
            LinkUrl::Tcp { .. } => {
                let addr = url.socket_addr_text().expect("a TCP url has an address");
                let conn = TcpConfig::new(addr, TcpMode::TcpOut)
                    .connect::<MavMessage>()
                    .map_err(open_err)?;
                (conn, true, false)
            }
            LinkUrl::Serial { device, baud } => {
                let conn = SerialConfig::new(device.clone(), *baud)
                    .timeout(READ_TIMEOUT)
                    .connect::<MavMessage>()
                    .map_err(open_err)?;
                (conn, false, false)
            }
        };
        // We send MAVLink 2; an autopilot may still talk 1 on a serial port
        // at boot.
        conn.set_allow_recv_any_version(true);
        let (mission_tx, mission_rx) = mpsc::sync_channel(MISSION_QUEUE);
        let inner = Arc::new(Inner {
            cfg: cfg.clone(),
            conn,
            blocking_recv,
            udpin,
            state: Mutex::new(State {
                view: VehicleView::default(),
                seq: 0,
                attitude: AttitudeHistory::new(),
                target_system: (cfg.target_system != 0).then_some(cfg.target_system),
                target_component: None,
                acks: VecDeque::new(),
                acks_received: 0,
            }),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
            mission_rx: Mutex::new(mission_rx),
            command_lock: Mutex::new(()),
        });
        let reader = {
            let inner = inner.clone();
            std::thread::Builder::new()
                .name("mavlink-rx".into())
                .spawn(move || read_loop(&inner, mission_tx))
                .map_err(open_err)?
        };
        let (heartbeat_stop, stopped) = mpsc::channel::<()>();
        let heartbeat = {
            let inner = inner.clone();
            std::thread::Builder::new()
                .name("mavlink-hb".into())
                .spawn(move || heartbeat_loop(&inner, stopped))
                .map_err(open_err)?
        };
        let (streams_stop, stopped) = mpsc::channel::<()>();
        let streams = {
            let inner = inner.clone();
            std::thread::Builder::new()
                .name("mavlink-streams".into())
                .spawn(move || streams_loop(&inner, stopped))
                .map_err(open_err)?
        };
        Ok(Link {
            inner,
            reader: Some(reader),
            heartbeat: Some(heartbeat),
            streams: Some(streams),
            heartbeat_stop: Some(heartbeat_stop),
            streams_stop: Some(streams_stop),
        })
    }

    /// The config the link was opened with.
    pub fn config(&self) -> &LinkConfig {
        &self.inner.cfg
    }

    /// A copy of the latest view.
    pub fn view(&self) -> VehicleView {
        lock(&self.inner.state).view.clone()
    }

    /// The update counter now (bumped by every message from the autopilot).
    pub fn update_seq(&self) -> u64 {
        lock(&self.inner.state).seq
    }

    /// Blocks until a message newer than `after_seq` has arrived, or
    /// `timeout`; returns the update counter then (equal to `after_seq` on
    /// timeout when nothing came).
    pub fn wait_update(&self, after_seq: u64, timeout: Duration) -> u64 {
        let end = Instant::now() + timeout;
        let mut st = lock(&self.inner.state);
        while st.seq <= after_seq {
            let Some(left) = end.checked_duration_since(Instant::now()) else {
                break;
            };
            st = self.inner.wait_changed(st, left);
        }
        st.seq
    }

    /// Waits up to `timeout` for an autopilot HEARTBEAT younger than
    /// `heartbeat_timeout_s`, and returns it.
    pub fn wait_heartbeat(&self, timeout: Duration) -> Result<Heartbeat, LinkError> {
        let end = Instant::now() + timeout;
        let fresh = Duration::from_secs_f64(self.inner.cfg.heartbeat_timeout_s);
        let mut st = lock(&self.inner.state);
        loop {
            if let Some(hb) = &st.view.heartbeat {
                if hb.received.elapsed() <= fresh {
                    return Ok(hb.clone());
                }
            }
            let Some(left) = end.checked_duration_since(Instant::now()) else {
                return Err(LinkError::NoHeartbeat { waited: timeout });
            };
            st = self.inner.wait_changed(st, left);
        }
    }

    /// Whether the autopilot's last HEARTBEAT arrived within
    /// `heartbeat_timeout_s` of wall-clock time.
    pub fn heartbeat_ok(&self) -> bool {
        let fresh = Duration::from_secs_f64(self.inner.cfg.heartbeat_timeout_s);
        lock(&self.inner.state)
            .view
            .heartbeat
            .as_ref()
            .is_some_and(|hb| hb.received.elapsed() <= fresh)
    }

    /// The autopilot kind from its HEARTBEAT, once heard.
    pub fn autopilot(&self) -> Option<AutopilotKind> {
        lock(&self.inner.state)
            .view
            .heartbeat
            .as_ref()
            .map(|h| h.kind)
    }

    /// The attitude at vehicle time `time_s` from the last ~2 s of
    /// ATTITUDE (see [`AttitudeHistory::at`]).
    pub fn attitude_at(&self, time_s: f64) -> Option<Attitude> {
        lock(&self.inner.state).attitude.at(time_s)
    }

    /// Sends one SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED,
    /// stamped with the latest vehicle time): position and yaw, and the
    /// velocity feed-forward when given. PX4 and ArduPilot Copter take the
    /// same message and mask; a yaw sent any other way (CONDITION_YAW)
    /// would be overridden by the next set-point on ArduPilot.
    pub fn send_position_target(&self, t: &PositionTarget) -> Result<(), LinkError> {
        let finite = t.ned.iter().all(|v| v.is_finite())
            && t.yaw_rad.is_none_or(f64::is_finite)
            && t.velocity_ned
                .is_none_or(|v| v.iter().all(|x| x.is_finite()));
        if !finite {
            return Err(LinkError::InvalidArgument {
                name: "position target",
                problem: format!("not finite: {t:?}"),
            });
        }
        let (time_ms, (sys, comp)) = {
            let st = lock(&self.inner.state);
            let time_ms = st
                .view
                .time_boot_s
                .map_or(0, |s| (s * 1000.0).round() as u32);
            (time_ms, target_of(&st)?)
        };
        let v = t.velocity_ned.unwrap_or([0.0; 3]);
        let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: time_ms,
            x: t.ned[0] as f32,
            y: t.ned[1] as f32,
            z: t.ned[2] as f32,
            vx: v[0] as f32,
            vy: v[1] as f32,
            vz: v[2] as f32,
            yaw: t.yaw_rad.unwrap_or(0.0) as f32,
            type_mask: PositionTargetTypemask::from_bits_truncate(t.type_mask()),
            target_system: sys,
            target_component: comp,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        });
        self.send("SET_POSITION_TARGET_LOCAL_NED", &msg)
    }

    /// COMMAND_LONG to the autopilot, and the result of the COMMAND_ACK for
    /// `cmd`. Each attempt waits `command_timeout_ms`; an unanswered one is
    /// re-sent with confirmation + 1, up to `command_retries` times.
    /// MAV_RESULT_IN_PROGRESS restarts the wait of the attempt without a
    /// re-send. Any final result, accepted or not, is `Ok` (the caller
    /// decides); no final ACK at all is [`LinkError::NoAck`].
    pub fn command(&self, cmd: MavCmd, params: [f32; 7]) -> Result<MavResult, LinkError> {
        let cfg = &self.inner.cfg;
        command(
            &self.inner,
            cmd,
            params,
            Duration::from_millis(cfg.command_timeout_ms),
            cfg.command_retries.saturating_add(1),
        )
    }

    /// [`Link::command`], with anything but MAV_RESULT_ACCEPTED an error.
    fn command_accepted(&self, what: String, cmd: MavCmd, p: [f32; 7]) -> Result<(), LinkError> {
        match self.command(cmd, p)? {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            result => Err(LinkError::Denied { what, result }),
        }
    }

    /// Arms (`true`) or disarms the vehicle.
    pub fn arm(&self, arm: bool) -> Result<(), LinkError> {
        let what = if arm { "arm" } else { "disarm" };
        let p1 = if arm { 1.0 } else { 0.0 };
        self.command_accepted(
            what.into(),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// MAV_CMD_DO_SET_MODE with `mode` encoded for the autopilot heard in
    /// HEARTBEAT: PX4 takes (base mode, main mode, sub mode) in params 1-3,
    /// ArduPilot (base mode, mode number).
    pub fn set_mode(&self, mode: FlightMode) -> Result<(), LinkError> {
        let kind = self.autopilot().ok_or(LinkError::NotConnected {
            need: "the autopilot kind, to encode the flight mode",
        })?;
        let (base, custom) = mode
            .encode(kind)
            .ok_or_else(|| LinkError::ModeUnsupported {
                mode: mode.name(kind),
                kind,
            })?;
        let p = match kind {
            AutopilotKind::Px4 => [
                base as f32,
                ((custom >> 16) & 0xff) as f32,
                (custom >> 24) as f32,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            _ => [base as f32, custom as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        };
        self.command_accepted(
            format!("mode {}", mode.name(kind)),
            MavCmd::MAV_CMD_DO_SET_MODE,
            p,
        )
    }

    /// MAV_CMD_NAV_TAKEOFF to `rel_alt_m` above home. PX4 takes the
    /// altitude AMSL (home's altitude is added, so home must be known);
    /// ArduPilot takes it relative, and wants GUIDED and armed first.
    pub fn takeoff(&self, rel_alt_m: f64) -> Result<(), LinkError> {
        if !(rel_alt_m.is_finite() && rel_alt_m > 0.0) {
            return Err(LinkError::InvalidArgument {
                name: "takeoff altitude",
                problem: format!("must be a positive height above home [m], got {rel_alt_m}"),
            });
        }
        let (kind, home_amsl) = {
            let st = lock(&self.inner.state);
            let v = &st.view;
            let home = v
                .home
                .map(|h| h.alt_m)
                .or(v.global_position.map(|g| g.alt_m - g.relative_alt_m));
            (v.heartbeat.as_ref().map(|h| h.kind), home)
        };
        let p = if kind == Some(AutopilotKind::ArduPilot) {
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, rel_alt_m as f32]
        } else {
            let amsl = home_amsl.ok_or(LinkError::NoHome)? + rel_alt_m;
            // NaN: keep the current yaw and take off where we are.
            let nan = f32::NAN;
            [0.0, 0.0, 0.0, nan, nan, nan, amsl as f32]
        };
        self.command_accepted("takeoff".into(), MavCmd::MAV_CMD_NAV_TAKEOFF, p)
    }

    /// Lands where the vehicle is: MAV_CMD_NAV_LAND on PX4, LAND mode on
    /// ArduPilot (whose NAV_LAND as a command is not in every version).
    pub fn land(&self) -> Result<(), LinkError> {
        if self.autopilot() == Some(AutopilotKind::ArduPilot) {
            return self.set_mode(FlightMode::Land);
        }
        let nan = f32::NAN;
        self.command_accepted(
            "land".into(),
            MavCmd::MAV_CMD_NAV_LAND,
            [0.0, 0.0, 0.0, nan, nan, nan, nan],
        )
    }

    /// Returns to launch: MAV_CMD_NAV_RETURN_TO_LAUNCH on PX4, RTL mode on
    /// ArduPilot.
    pub fn return_to_launch(&self) -> Result<(), LinkError> {
        if self.autopilot() == Some(AutopilotKind::ArduPilot) {
            return self.set_mode(FlightMode::Rtl);
        }
        self.command_accepted(
            "return to launch".into(),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            [0.0; 7],
        )
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: `message_id` at `rate_hz`; 0 Hz
    /// stops the stream.
    pub fn set_message_interval(&self, message_id: u32, rate_hz: f64) -> Result<(), LinkError> {
        let us = interval_us(rate_hz)?;
        self.command_accepted(
            format!("message interval of message {message_id}"),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [message_id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// The autopilot's (system, component), for the mission protocol.
    fn target(&self) -> Result<(u8, u8), LinkError> {
        target_of(&lock(&self.inner.state))
    }

    fn send(&self, what: &'static str, msg: &MavMessage) -> Result<(), LinkError> {
        send(&self.inner, what, msg)
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.inner.stop.store(true, Ordering::Relaxed);
        self.heartbeat_stop.take();
        self.streams_stop.take();
        for t in [
            self.streams.take(),
            self.heartbeat.take(),
            self.reader.take(),
        ]
        .into_iter()
        .flatten()
        {
            let _ = t.join();
        }
    }
}

fn target_of(st: &State) -> Result<(u8, u8), LinkError> {
    let sys = st.target_system.ok_or(LinkError::NotConnected {
        need: "the autopilot's system id",
    })?;
    Ok((sys, st.target_component.unwrap_or(AUTOPILOT_COMPONENT)))
}

/// COMMAND_LONG `cmd` and the result of its COMMAND_ACK: each of
/// `attempts` waits `timeout`, re-sent with confirmation + 1;
/// MAV_RESULT_IN_PROGRESS restarts the wait without a re-send.
fn command(
    inner: &Inner,
    cmd: MavCmd,
    params: [f32; 7],
    timeout: Duration,
    attempts: u32,
) -> Result<MavResult, LinkError> {
    let _one = lock(&inner.command_lock);
    let target = target_of(&lock(&inner.state))?;
    let mut seen = lock(&inner.state).acks_received;
    for attempt in 0..attempts {
        let confirmation = attempt.min(255) as u8;
        send_command_long(inner, target, cmd, params, confirmation)?;
        let mut deadline = Instant::now() + timeout;
        let mut st = lock(&inner.state);
        loop {
            let fresh: Vec<_> = st
                .acks
                .iter()
                .filter(|(n, _)| *n > seen)
                .map(|(n, a)| (*n, a.clone()))
                .collect();
            for (n, ack) in fresh {
                seen = n;
                if ack.command != cmd {
                    continue;
                }
                if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
                    deadline = Instant::now() + timeout;
                } else {
                    return Ok(ack.result);
                }
            }
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                break;
            };
            st = inner.wait_changed(st, left);
        }
    }
    Err(LinkError::NoAck { cmd, attempts })
}

fn send_command_long(
    inner: &Inner,
    (sys, comp): (u8, u8),
    cmd: MavCmd,
    p: [f32; 7],
    confirmation: u8,
) -> Result<(), LinkError> {
    let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: cmd,
        target_system: sys,
        target_component: comp,
        confirmation,
    });
    send(inner, "COMMAND_LONG", &msg)
}

/// MAV_CMD_SET_MESSAGE_INTERVAL's second parameter for `rate_hz`: -1
/// stops the stream.
fn interval_us(rate_hz: f64) -> Result<f32, LinkError> {
    if rate_hz == 0.0 {
        Ok(-1.0)
    } else if rate_hz.is_finite() && rate_hz > 0.0 {
        Ok((1e6 / rate_hz) as f32)
    } else {
        Err(LinkError::InvalidArgument {
            name: "message rate",
            problem: format!("must be >= 0 Hz, got {rate_hz}"),
        })
    }
}

/// The stream keeper: asks for each stream of [`NEEDED`] that is due
/// (`streams.rs`), once the autopilot is heard, one request at a time and
/// never holding the command lock for long. HOME_POSITION is also asked
/// for at once with MAV_CMD_REQUEST_MESSAGE while home is unknown.
fn streams_loop(inner: &Inner, stopped: Receiver<()>) {
    let mut home_asked: Option<Instant> = None;
    loop {
        match stopped.recv_timeout(STREAMS_PERIOD) {
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            _ => return,
        }
        let (due, home_known) = {
            let st = lock(&inner.state);
            if st.view.heartbeat.is_none() {
                continue;
            }
            let now = Instant::now();
            let due: Vec<StreamRequest> = (st.view.streams.status.iter())
                .filter(|s| s.due(now))
                .map(|s| s.request)
                .collect();
            (due, st.view.home.is_some())
        };
        for r in due {
            if inner.stop.load(Ordering::Relaxed) {
                return;
            }
            let Ok(us) = interval_us(r.rate_hz) else {
                continue;
            };
            let p = [r.id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0];
            let cmd = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL;
            let answer = match command(inner, cmd, p, STREAM_REQUEST_TIMEOUT, 1) {
                Ok(MavResult::MAV_RESULT_ACCEPTED) => Answer::Accepted,
                Ok(other) => Answer::Refused(other),
                Err(LinkError::NoAck { .. }) => Answer::Unanswered,
                // Nobody to send to yet, or the link is closing.
                Err(_) => continue,
            };
            let mut st = lock(&inner.state);
            if let Some(s) = (st.view.streams.status.iter_mut()).find(|s| s.request.id == r.id) {
                s.answer = answer;
                s.asked = Some(Instant::now());
                s.requests += 1;
            }
        }
        let ask_home =
            !home_known && home_asked.is_none_or(|t| t.elapsed() > Duration::from_secs(2));
        if ask_home {
            home_asked = Some(Instant::now());
            let p = [
                streams::HOME_POSITION_ID as f32,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ];
            let cmd = MavCmd::MAV_CMD_REQUEST_MESSAGE;
            let _ = command(inner, cmd, p, STREAM_REQUEST_TIMEOUT, 1);
        }
        inner.changed.notify_all();
    }
}

fn send(inner: &Inner, what: &'static str, msg: &MavMessage) -> Result<(), LinkError> {
    let header = MavHeader {
        system_id: inner.cfg.system_id.into(),
        component_id: inner.cfg.component_id,
        sequence: 0, // the connection numbers them
    };
    match inner.conn.send(&header, msg) {
        // Nothing written: a udpin link that has heard no one yet.
        Ok(0) if inner.udpin => Err(LinkError::NoPeer { what }),
        Ok(_) => Ok(()),
        Err(source) => Err(LinkError::Send { what, source }),
    }
}

fn heartbeat_loop(inner: &Inner, stopped: Receiver<()>) {
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    loop {
        // Before a udpin link has a peer this sends nothing; that is fine.
        let _ = send(inner, "HEARTBEAT", &msg);
        match stopped.recv_timeout(HEARTBEAT_PERIOD) {
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            _ => return,
        }
    }
}

fn read_loop(inner: &Inner, mission_tx: SyncSender<MavMessage>) {
    while !inner.stop.load(Ordering::Relaxed) {
        let got = if inner.blocking_recv {
            inner.conn.recv()
        } else {
            inner.conn.try_recv()
        };
        match got {
            Ok((header, msg)) => handle(inner, header, msg, &mission_tx),
            Err(MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(MessageReadError::Io(_)) => {
                // ICMP port unreachable from an earlier send, a serial
                // hiccup: count it, and do not spin on a dead port.
                lock(&inner.state).view.stats.io_errors += 1;
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(_) => lock(&inner.state).view.stats.parse_errors += 1,
        }
    }
}

/// Whether `msg` is part of the mission protocol (routed to the transfer).
#[allow(deprecated)]
fn is_mission_message(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_ACK(_)
    )
}

fn handle(inner: &Inner, header: MavHeader, msg: MavMessage, mission_tx: &SyncSender<MavMessage>) {
    let (sys, comp) = (header.system_id as u8, header.component_id);
    let mut st = lock(&inner.state);
    st.view.stats.received += 1;
    if let MavMessage::HEARTBEAT(hb) = &msg {
        // Only an autopilot's HEARTBEAT: not a GCS's, a camera's or ours.
        let from_autopilot = hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && st.target_system.is_none_or(|t| t == sys)
            && st.target_component.is_none_or(|c| c == comp);
        if !from_autopilot {
            return;
        }
        st.target_system = Some(sys);
        st.target_component = Some(comp);
    }
    // Everything else only from the autopilot we talk to.
    if st.target_system != Some(sys) || st.target_component.is_some_and(|c| c != comp) {
        return;
    }
    if is_mission_message(&msg) {
        let to_us = msg
            .target_system_id()
            .zip(msg.target_component_id())
            .is_none_or(|(s, c)| {
                (s == 0 || s == inner.cfg.system_id) && (c == 0 || c == inner.cfg.component_id)
            });
        if to_us {
            // Full: nobody is transferring; drop rather than block telemetry.
            let _ = mission_tx.try_send(msg);
        }
    } else {
        st.view.streams.seen(msg.message_id(), Instant::now());
        update(&mut st, msg);
    }
    st.seq += 1;
    drop(st);
    inner.changed.notify_all();
}

fn ms(t: u32) -> f64 {
    t as f64 / 1000.0
}

/// Folds one telemetry message into the state.
fn update(st: &mut State, msg: MavMessage) {
    let v = &mut st.view;
    let mut time_ms = None;
    match msg {
        MavMessage::HEARTBEAT(hb) => {
            let kind = AutopilotKind::from_mav_autopilot(hb.autopilot as u8);
            let base = hb.base_mode.bits();
            v.heartbeat = Some(Heartbeat {
                kind,
                mode: FlightMode::decode(kind, base, hb.custom_mode),
                armed: base & mode::MAV_MODE_FLAG_SAFETY_ARMED != 0,
                system_status: hb.system_status,
                mav_type: hb.mavtype,
                base_mode: base,
                custom_mode: hb.custom_mode,
                system_id: st.target_system.unwrap_or(0),
                component_id: st.target_component.unwrap_or(0),
                received: Instant::now(),
            });
        }
        MavMessage::ATTITUDE(a) => {
            time_ms = Some(a.time_boot_ms);
            let att = Attitude {
                time_s: ms(a.time_boot_ms),
                roll_rad: a.roll as f64,
                pitch_rad: a.pitch as f64,
                yaw_rad: a.yaw as f64,
                rates_radps: [a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64],
            };
            v.attitude = Some(att);
            st.attitude.push(att);
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            time_ms = Some(p.time_boot_ms);
            v.local_position = Some(LocalPosition {
                time_s: ms(p.time_boot_ms),
                ned: [p.x as f64, p.y as f64, p.z as f64],
                vel: [p.vx as f64, p.vy as f64, p.vz as f64],
            });
        }
        MavMessage::GLOBAL_POSITION_INT(g) => {
            time_ms = Some(g.time_boot_ms);
            v.global_position = Some(GlobalPosition {
                time_s: ms(g.time_boot_ms),
                lat_deg: g.lat as f64 * 1e-7,
                lon_deg: g.lon as f64 * 1e-7,
                alt_m: g.alt as f64 / 1000.0,
                relative_alt_m: g.relative_alt as f64 / 1000.0,
                heading_deg: (g.hdg != u16::MAX).then(|| g.hdg as f64 / 100.0),
            });
        }
        MavMessage::HOME_POSITION(h) => {
            v.home = Some(Home {
                lat_deg: h.latitude as f64 * 1e-7,
                lon_deg: h.longitude as f64 * 1e-7,
                alt_m: h.altitude as f64 / 1000.0,
                ned: [h.x as f64, h.y as f64, h.z as f64],
            });
        }
        // Only the downward rangefinder gives height above the panels.
        MavMessage::DISTANCE_SENSOR(d)
            if d.orientation == MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270 =>
        {
            time_ms = Some(d.time_boot_ms);
            let in_range =
                d.current_distance >= d.min_distance && d.current_distance <= d.max_distance;
            v.distance_sensor = in_range.then(|| Rangefinder {
                time_s: ms(d.time_boot_ms),
                distance_m: d.current_distance as f64 / 100.0,
            });
        }
        MavMessage::SYS_STATUS(s) => {
            // PX4 reports its pre-arm checks as this sensor bit (what MAVSDK's
            // health.is_armable reads); an autopilot without it says nothing.
            let prearm = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
            v.prearm_ok = s
                .onboard_control_sensors_present
                .contains(prearm)
                .then(|| s.onboard_control_sensors_health.contains(prearm));
            v.battery = Some(Battery {
                voltage_v: (s.voltage_battery != u16::MAX)
                    .then(|| s.voltage_battery as f64 / 1000.0),
                remaining_pct: (s.battery_remaining >= 0).then_some(s.battery_remaining as f64),
                current_a: (s.current_battery >= 0).then(|| s.current_battery as f64 / 100.0),
            });
        }
        MavMessage::BATTERY_STATUS(b) if b.id == 0 => {
            let cells: Vec<f64> = b
                .voltages
                .iter()
                .filter(|&&mv| mv != u16::MAX)
                .map(|&mv| mv as f64 / 1000.0)
                .collect();
            v.battery = Some(Battery {
                voltage_v: (!cells.is_empty()).then(|| cells.iter().sum()),
                remaining_pct: (b.battery_remaining >= 0).then_some(b.battery_remaining as f64),
                current_a: (b.current_battery >= 0).then(|| b.current_battery as f64 / 100.0),
            });
        }
        MavMessage::GPS_RAW_INT(g) => {
            v.gps = Some(Gps {
                fix_type: g.fix_type as u8,
                satellites: g.satellites_visible,
            });
        }
        MavMessage::EXTENDED_SYS_STATE(e) => v.landed_state = Some(e.landed_state),
        MavMessage::STATUSTEXT(s) => v.push_status_text(StatusText {
            severity: s.severity as u8,
            text: s
                .text
                .to_str()
                .unwrap_or("")
                .trim_end_matches('\0')
                .to_string(),
        }),
        MavMessage::MISSION_CURRENT(m) => v.mission_current = Some(m.seq),
        MavMessage::MISSION_ITEM_REACHED(m) => v.mission_reached = Some(m.seq),
        MavMessage::COMMAND_ACK(a) => {
            st.acks_received += 1;
            let n = st.acks_received;
            if st.acks.len() == ACKS_KEPT {
                st.acks.pop_front();
            }
            st.acks.push_back((n, a));
        }
        _ => {}
    }
    if let Some(t) = time_ms {
        let t = ms(t);
        if st
            .view
            .time_boot_s
            .is_some_and(|last| t < last - REBOOT_BACKSTEP_S)
        {
            rebooted(st);
        }
        st.view.time_boot_s = Some(t);
    }
}

/// The autopilot's clock went back: it rebooted. What belonged to the old
/// boot (home, positions, the EKF origin they are in, the pre-arm state)
/// is dropped, every stream is asked for again, and the boot is counted so
/// that the runner can tell.
fn rebooted(st: &mut State) {
    let v = &mut st.view;
    v.boots += 1;
    v.home = None;
    v.local_position = None;
    v.global_position = None;
    v.distance_sensor = None;
    v.prearm_ok = None;
    v.landed_state = None;
    v.mission_current = None;
    v.mission_reached = None;
    v.streams.forget_answers();
    st.attitude = AttitudeHistory::new();
}
