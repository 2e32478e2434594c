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

mod commands;
mod config;
mod error;
mod mission;
mod mode;
mod reader;
mod setpoint;
mod streams;
mod view;

pub use commands::command_long;
pub use config::{LinkConfig, LinkUrl};
pub use error::LinkError;
pub use mission::MissionItem;
pub use mode::{AutopilotKind, FlightMode};
pub use setpoint::{type_mask, PositionTarget};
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

use commands::{command, interval_us};
use reader::read_loop;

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
