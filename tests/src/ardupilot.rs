//! Flights of ArduPilot's own firmware: the ArduCopter SITL binary started
//! as a program of its own, the agent as a process of its own (so that it
//! can be killed), `rowpilot-sim camera` rendering the scenario's plant
//! under ArduPilot's true pose, and a ground-station stand-in on Zenoh
//! (mission, commands, the scores from the truth) that also speaks MAVLink
//! to ArduPilot's first serial port as a pilot's ground station would
//! (mode changes, parameters, reboot).
//!
//! Ports: ArduPilot instance `-I N` uses TCP 5760 + 10 N (SERIAL0, the
//! pilot's station here), UDP 5501 + 10 N and 9002 + 10 N (its simulator);
//! SERIAL1 sends to the agent's udpin port and SERIAL2 to the camera's.
//! An instance whose ports are all free is picked, so runs in parallel do
//! not meet.

use std::io::Write;
use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavModeFlag, MavParamType, COMMAND_LONG_DATA, PARAM_SET_DATA,
    RC_CHANNELS_OVERRIDE_DATA,
};
use mavlink::{Connectable, MavConnection, MavHeader, TcpConfig, TcpMode};
use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::BusConfig;
use rowpilot_core::protocol::{
    Command as AgentCommand, CommandKind, Decision, Event, EventKind, MissionMsg, MissionState,
    Payload, Progress, Proposal, Telemetry, Topic, Truth, VehicleId,
};
use rowpilot_core::Mission;
use rowpilot_sim::external::{self, AutopilotUrl};
use rowpilot_sim::feed::{FeedConfig, FramePacing};
use rowpilot_sim::scenario::Scenario;
use serde::Serialize;

use crate::sitl::{mission_of, FlightOptions, SETTLE_S};

/// ArduCopter's mode numbers this harness sets.
pub const COPTER_LOITER: u32 = 5;
pub const COPTER_GUIDED: u32 = 4;
pub const COPTER_RTL: u32 = 6;

/// The agent's MAVLink system id in these flights: ArduPilot watches it as
/// its ground station (MAV_GCS_SYSID), so that its GCS failsafe takes over
/// when the agent dies.
pub const AGENT_SYSID: u8 = 245;
/// The pilot's station (SERIAL0) speaks as QGroundControl does.
const PILOT_SYSID: u8 = 255;

/// The ArduCopter SITL binary: `$ROWPILOT_ARDUCOPTER`, else the one beside
/// the checkout (`../shared/ardupilot/arducopter`); `None` when neither
/// exists.
pub fn arducopter_binary() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ROWPILOT_ARDUCOPTER") {
        return Some(PathBuf::from(p)).filter(|p| p.is_file());
    }
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/ardupilot/arducopter");
    p.is_file().then_some(p)
}

/// The scenario these flights use.
pub fn ardupilot_scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/scenarios/ardupilot.toml")
}

/// GNSS error set through ArduPilot's simulator (SIM_GPS1_*).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GpsError {
    /// A constant offset of every fix, metres north and east.
    pub bias_ne_m: [f64; 2],
    /// White noise of each fix, metres.
    pub noise_m: f64,
}

/// One flight.
#[derive(Debug, Clone)]
pub struct ApFlight {
    pub binary: PathBuf,
    pub scenario: PathBuf,
    pub vision: bool,
    /// ArduPilot's `--speedup`.
    pub speedup: f64,
    pub gps: GpsError,
    /// SIM_WIND_SPD [m/s] and SIM_WIND_DIR [deg].
    pub wind: (f64, f64),
    pub rows: Option<usize>,
    pub timeout: Duration,
    pub verbose: bool,
}

impl ApFlight {
    pub fn new(binary: PathBuf, vision: bool) -> Self {
        Self {
            binary,
            scenario: ardupilot_scenario(),
            vision,
            speedup: 5.0,
            gps: GpsError {
                bias_ne_m: [1.0, -1.2],
                noise_m: 0.2,
            },
            wind: (2.0, 270.0),
            rows: None,
            timeout: Duration::from_secs(240),
            verbose: false,
        }
    }
}

/// The scores of an ArduPilot flight.
#[derive(Debug, Clone, Serialize)]
pub struct ApScore {
    pub vision: bool,
    pub rows: usize,
    /// Cross-track over the rows: samples with the vehicle between a row's
    /// entry and its exit (the agent's along-track position), where the
    /// panels are imaged.
    pub xtrack_rms_m: f64,
    pub xtrack_p95_m: f64,
    pub xtrack_max_m: f64,
    /// Cross-track from [`SETTLE_S`] after each row started, run-in and
    /// run-out included: the SITL bench's definition, which also counts a
    /// wait at the entry ([`rowpilot_agent::guidance::GuidanceConfig::entry_settle_m`]).
    pub xtrack_rms_settled_m: f64,
    /// Cross-track over the true rows: samples with the vehicle truly
    /// between the ends of the true row nearest it, from the row's start
    /// (what the camera images, whatever the agent believes; a wait or a
    /// look at the entry before the true row starts does not count, a move
    /// across over its first panels does).
    pub xtrack_rms_true_rows_m: f64,
    /// Per row, the median |cross-track| over the row, metres: a row flown
    /// at about the pitch was flown one row over (the truth scores the
    /// nearest true row, so rows flown one over before the plant's edge
    /// score near 0 and only the edge row shows it).
    pub row_median_m: Vec<f64>,
    pub heading_rms_deg: f64,
    pub heading_max_deg: f64,
    pub samples: usize,
    pub sim_s: f64,
    pub wall_s: f64,
    pub gps: GpsError,
}

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn free_tcp() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// An ArduPilot instance number whose ports are free now.
fn free_instance() -> anyhow::Result<u32> {
    let start = std::process::id() % 40 + 10;
    for k in 0..40 {
        let n = (start + k) % 50 + 10;
        let tcp = [5760, 5762, 5763].iter().all(|p| {
            TcpListener::bind(("127.0.0.1", (p + 10 * n) as u16)).is_ok()
                && TcpListener::bind(("0.0.0.0", (p + 10 * n) as u16)).is_ok()
        });
        let udp = [5501, 9002, 9003]
            .iter()
            .all(|p| UdpSocket::bind(("0.0.0.0", (p + 10 * n) as u16)).is_ok());
        if tcp && udp {
            return Ok(n);
        }
    }
    bail!("no ArduPilot SITL instance with free ports")
}

/// The ArduCopter SITL process, in a scratch directory of its own.
pub struct ArduCopter {
    child: Child,
    pub instance: u32,
    pub agent_port: u16,
    pub camera_port: u16,
    _dir: tempfile::TempDir,
}

impl ArduCopter {
    /// Starts ArduCopter at the scenario's start with `extra` parameters
    /// (on top of ArduPilot's own SITL defaults).
    pub fn start(
        binary: &Path,
        scenario: &Scenario,
        speedup: f64,
        extra: &[(&str, f64)],
    ) -> anyhow::Result<Self> {
        let dir = tempfile::tempdir()?;
        let defaults = binary
            .parent()
            .map(|d| d.join("copter.parm"))
            .filter(|p| p.is_file())
            .context("copter.parm beside the ArduCopter binary")?;
        let extra_file = dir.path().join("rowpilot.parm");
        let mut f = std::fs::File::create(&extra_file)?;
        for (k, v) in extra {
            writeln!(f, "{k} {v}")?;
        }
        drop(f);
        let instance = free_instance()?;
        let (agent_port, camera_port) = (free_udp(), free_udp());
        let home = external::home_of(scenario);
        let heading = scenario.plant.heading_deg;
        let log = std::fs::File::create(dir.path().join("arducopter.log"))?;
        let child = Command::new(binary)
            .current_dir(dir.path())
            .args(["--model", "+", "-w", "-I", &instance.to_string()])
            .args(["--speedup", &speedup.to_string()])
            .arg("--defaults")
            .arg(format!("{},{}", defaults.display(), extra_file.display()))
            .arg("--home")
            .arg(format!(
                "{:.8},{:.8},{:.2},{heading}",
                home.lat_deg, home.lon_deg, home.alt_m
            ))
            // SERIAL0 without waiting for a client: the pilot's station.
            .args(["--serial0", "tcp:0"])
            .arg("--serial1")
            .arg(format!("udpclient:127.0.0.1:{agent_port}"))
            .arg("--serial2")
            .arg(format!("udpclient:127.0.0.1:{camera_port}"))
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        Ok(Self {
            child,
            instance,
            agent_port,
            camera_port,
            _dir: dir,
        })
    }

    /// TCP port of SERIAL0.
    pub fn serial0(&self) -> u16 {
        (5760 + 10 * self.instance) as u16
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for ArduCopter {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The pilot's ground station on ArduPilot's SERIAL0: a MAVLink link over
/// TCP that reads HEARTBEATs and sends commands and parameters as
/// QGroundControl would. It sends no HEARTBEAT itself, so that ArduPilot's
/// GCS failsafe watches the agent alone.
pub struct PilotStation {
    conn: Arc<mavlink::Connection<MavMessage>>,
    mode: Arc<std::sync::Mutex<Option<(u32, bool)>>>,
    /// The pilot holds the sticks centred (RC override at 10 Hz): in LOITER
    /// the vehicle then holds where it is, as with a pilot's hands on them.
    pub sticks_centred: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl PilotStation {
    /// Connects to `port`, retrying while ArduPilot starts.
    pub fn connect(port: u16, within: Duration) -> anyhow::Result<Self> {
        let end = Instant::now() + within;
        let conn = loop {
            match TcpConfig::new(format!("127.0.0.1:{port}"), TcpMode::TcpOut)
                .connect::<MavMessage>()
            {
                Ok(c) => break c,
                Err(e) if Instant::now() > end => {
                    bail!("cannot reach ArduPilot's SERIAL0 on {port}: {e}")
                }
                Err(_) => std::thread::sleep(Duration::from_millis(100)),
            }
        };
        let conn = Arc::new(conn);
        let mode = Arc::new(std::sync::Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let reader = {
            let (conn, mode, stop) = (conn.clone(), mode.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    match conn.recv() {
                        Ok((h, MavMessage::HEARTBEAT(hb))) if h.component_id == 1 => {
                            let armed = hb
                                .base_mode
                                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                            *mode.lock().unwrap() = Some((hb.custom_mode, armed));
                        }
                        Ok(_) => {}
                        Err(mavlink::error::MessageReadError::Io(e))
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::UnexpectedEof
                                    | std::io::ErrorKind::ConnectionReset
                            ) =>
                        {
                            return
                        }
                        Err(_) => {}
                    }
                }
            })
        };
        let sticks_centred = Arc::new(AtomicBool::new(false));
        let sticks = {
            let (conn, centred, stop) = (conn.clone(), sticks_centred.clone(), stop.clone());
            std::thread::spawn(move || {
                let msg = MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
                    chan1_raw: 1500,
                    chan2_raw: 1500,
                    chan3_raw: 1500,
                    chan4_raw: 1500,
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                });
                while !stop.load(Ordering::Relaxed) {
                    if centred.load(Ordering::Relaxed) {
                        let _ = conn.send(&Self::header(), &msg);
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        Ok(Self {
            conn,
            mode,
            sticks_centred,
            stop,
            threads: vec![reader, sticks],
        })
    }

    /// ArduCopter's mode number and whether it is armed, from its last
    /// HEARTBEAT.
    pub fn mode(&self) -> Option<(u32, bool)> {
        *self.mode.lock().unwrap()
    }

    fn header() -> MavHeader {
        MavHeader {
            system_id: PILOT_SYSID as u32,
            component_id: 190,
            sequence: 0,
        }
    }

    pub fn command(&self, command: MavCmd, p: [f32; 7]) -> anyhow::Result<()> {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        });
        self.conn.send(&Self::header(), &msg)?;
        Ok(())
    }

    /// Switches ArduCopter to mode number `mode`.
    pub fn set_mode(&self, mode: u32) -> anyhow::Result<()> {
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, mode as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    pub fn set_param(&self, name: &str, value: f32) -> anyhow::Result<()> {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        let msg = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        self.conn.send(&Self::header(), &msg)?;
        Ok(())
    }

    /// Waits until `f` holds for the mode; whether it did.
    pub fn wait_mode(&self, within: Duration, f: impl Fn((u32, bool)) -> bool) -> bool {
        let end = Instant::now() + within;
        while Instant::now() < end {
            if self.mode().is_some_and(&f) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

impl Drop for PilotStation {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// The agent as a process of its own (`e2e-agent`, the agent's own main).
pub struct AgentProcess {
    child: Child,
    pub log: PathBuf,
}

impl AgentProcess {
    /// Starts the agent with the configuration `toml`, written to `dir`.
    pub fn start(binary: &Path, dir: &Path, toml: &str, n: u32) -> anyhow::Result<Self> {
        let cfg = dir.join(format!("agent-{n}.toml"));
        std::fs::write(&cfg, toml)?;
        let log = dir.join(format!("agent-{n}.log"));
        let out = std::fs::File::create(&log)?;
        let child = Command::new(binary)
            .args(["run", "--config"])
            .arg(&cfg)
            .stdin(Stdio::null())
            .stdout(out.try_clone()?)
            .stderr(out)
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        Ok(Self { child, log })
    }

    /// SIGKILL: no goodbye, no last set-point.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for AgentProcess {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The agent's configuration for a flight against ArduCopter.
pub fn agent_toml(
    vehicle: &VehicleId,
    agent_port: u16,
    zenoh: &str,
    vision: bool,
    s: &Scenario,
) -> String {
    let cam = s.camera;
    format!(
        r#"vehicle = "{vehicle}"
[mavlink]
url = "udpin:127.0.0.1:{agent_port}"
system_id = {AGENT_SYSID}
[zenoh]
listen = ["tcp/127.0.0.1:0"]
connect = ["{zenoh}"]
[camera]
enabled = {vision}
[camera.intrinsics]
width = {}
height = {}
hfov_deg = {}
"#,
        cam.width, cam.height, cam.hfov_deg
    )
}

/// ArduPilot's parameters for a flight: its GNSS error and wind, the
/// agent as the ground station its failsafe watches.
pub fn flight_params(o: &ApFlight, origin_lat_deg: f64) -> Vec<(&'static str, f64)> {
    // SIM_GPS1_GLTCH_* offset every fix by degrees of latitude/longitude.
    let m_per_deg_lat = 111_132.0;
    let m_per_deg_lon = 111_320.0 * origin_lat_deg.to_radians().cos();
    vec![
        ("SIM_GPS1_GLTCH_X", o.gps.bias_ne_m[0] / m_per_deg_lat),
        ("SIM_GPS1_GLTCH_Y", o.gps.bias_ne_m[1] / m_per_deg_lon),
        ("SIM_GPS1_NOISE", o.gps.noise_m),
        ("SIM_WIND_SPD", o.wind.0),
        ("SIM_WIND_DIR", o.wind.1),
        ("MAV_GCS_SYSID", AGENT_SYSID as f64),
        // The pilot's station (255) may override the sticks; it sends no
        // HEARTBEAT, so the failsafe still watches the agent alone.
        ("MAV_GCS_SYSID_HI", PILOT_SYSID as f64),
        ("FS_GCS_ENABLE", 1.0),
        // The agent beats at 1 Hz of wall time: at --speedup K that is every
        // K seconds of ArduPilot's time.
        ("FS_GCS_TIMEOUT", (2.5 * o.speedup).max(5.0)),
    ]
}

/// The camera under ArduPilot, on a thread of this process.
pub struct Camera {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<anyhow::Result<external::CameraReport>>>,
    pub endpoint: String,
}

impl Camera {
    /// Starts it listening for Zenoh peers on a free port; with `frames`
    /// off it publishes the truth alone.
    pub fn start(
        scenario: &Scenario,
        mavlink_port: u16,
        vehicle: &VehicleId,
        frames: bool,
    ) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_tcp());
        let feed = FeedConfig {
            vehicle: vehicle.clone(),
            bus: BusConfig::peer(&[endpoint.as_str()], &[]),
            camera: frames,
            format: scenario.camera.format,
            pacing: FramePacing::Drop,
        };
        let url = AutopilotUrl::UdpIn(format!("127.0.0.1:{mavlink_port}"));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, scenario) = (stop.clone(), scenario.clone());
            std::thread::spawn(move || external::run_camera(&scenario, &url, &feed, &stop))
        };
        Self {
            stop,
            thread: Some(thread),
            endpoint,
        }
    }

    pub fn stop(mut self) -> anyhow::Result<external::CameraReport> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .expect("running")
            .join()
            .map_err(|_| anyhow::anyhow!("the camera thread panicked"))?
    }
}

impl Drop for Camera {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The ground-station stand-in on Zenoh: sends missions and commands,
/// approves proposals, and collects what the agent says and the truth.
pub struct Station {
    session: rowpilot_bus::zenoh::Session,
    vehicle: VehicleId,
    subs: Subs,
    pub events: Vec<Event>,
    pub state: MissionState,
    pub row_index: Option<usize>,
    pub last_progress: Option<Progress>,
    pub last_telemetry: Option<Telemetry>,
    pub last_truth: Option<Truth>,
    pub verbose: bool,
    /// Truth samples while on a row (run-in and run-out included).
    pub scored: Vec<Scored>,
    /// Scoring is paused while this is set (a fault being injected).
    pub scoring: bool,
    row_since: Option<(usize, f64)>,
    /// The plant's true rows, for [`Scored::over_true_row`].
    pub true_rows: Vec<rowpilot_core::Row>,
}

/// One truth sample on a row.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Scored {
    pub time_s: f64,
    pub row: usize,
    /// Seconds since the row started.
    pub on_row_s: f64,
    /// The agent's along-track position on the row then, metres from the
    /// entry.
    pub along_m: Option<f64>,
    pub xtrack_m: f64,
    pub heading_error_deg: f64,
    /// The vehicle truly between the ends of the true row nearest it.
    pub over_true_row: bool,
}

type Sub = rowpilot_bus::zenoh::pubsub::Subscriber<
    rowpilot_bus::zenoh::handlers::FifoChannelHandler<rowpilot_bus::zenoh::sample::Sample>,
>;

struct Subs {
    truth: Sub,
    progress: Sub,
    events: Sub,
    proposals: Sub,
    telemetry: Sub,
}

impl Station {
    pub fn connect(endpoint: &str, vehicle: &VehicleId) -> anyhow::Result<Self> {
        let session = rowpilot_bus::open(&BusConfig::peer(&["tcp/127.0.0.1:0"], &[endpoint]))?;
        let sub = |k: String| {
            session
                .declare_subscriber(k)
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))
        };
        let subs = Subs {
            truth: sub(vehicle.truth_key())?,
            progress: sub(vehicle.key(Topic::Progress))?,
            events: sub(vehicle.key(Topic::Event))?,
            proposals: sub(vehicle.key(Topic::Proposal))?,
            telemetry: sub(vehicle.key(Topic::Telemetry))?,
        };
        Ok(Self {
            session,
            vehicle: vehicle.clone(),
            subs,
            events: Vec::new(),
            state: MissionState::Idle,
            row_index: None,
            last_progress: None,
            last_telemetry: None,
            last_truth: None,
            verbose: false,
            scored: Vec::new(),
            scoring: true,
            row_since: None,
            true_rows: Vec::new(),
        })
    }

    /// Takes in everything that arrived; approves proposals.
    pub fn poll(&mut self) -> anyhow::Result<()> {
        while let Ok(Some(s)) = self.subs.events.try_recv() {
            let e: Event = rowpilot_bus::decode_sample(&s)?;
            if self.verbose {
                eprintln!("[{:7.2}] event {:?}: {}", e.time_s, e.kind, e.message);
            }
            self.events.push(e);
        }
        while let Ok(Some(s)) = self.subs.proposals.try_recv() {
            let p: Proposal = rowpilot_bus::decode_sample(&s)?;
            if p.needs_approval {
                let d = Decision {
                    v: Decision::VERSION,
                    proposal_id: p.id.clone(),
                    approved: true,
                    comment: "e2e".into(),
                    operator: "e2e".into(),
                };
                rowpilot_bus::put(&self.session, &self.vehicle.key(Topic::Decision), &d)?;
            }
        }
        while let Ok(Some(s)) = self.subs.progress.try_recv() {
            let p: Progress = rowpilot_bus::decode_sample(&s)?;
            if self.verbose && (p.state != self.state || p.row_index != self.row_index) {
                eprintln!(
                    "[{:7.2}] progress {:?} row {:?} along {:?}",
                    p.time_s, p.state, p.row_index, p.along_m
                );
            }
            self.state = p.state;
            let on_row = (p.state == MissionState::OnRow)
                .then_some(p.row_index)
                .flatten();
            match (on_row, self.row_since) {
                (Some(i), Some((j, _))) if i == j => {}
                (Some(i), _) => self.row_since = Some((i, p.time_s)),
                (None, _) => self.row_since = None,
            }
            self.row_index = p.row_index;
            self.last_progress = Some(p);
        }
        while let Ok(Some(s)) = self.subs.telemetry.try_recv() {
            self.last_telemetry = Some(rowpilot_bus::decode_sample(&s)?);
        }
        while let Ok(Some(s)) = self.subs.truth.try_recv() {
            let t: Truth = rowpilot_bus::decode_sample(&s)?;
            if let (true, Some((row, since))) = (self.scoring, self.row_since) {
                if let (Some(x), Some(h)) = (t.cross_track_m, t.heading_error_deg) {
                    let over_true_row = (self.true_rows.iter())
                        .find(|r| t.nearest_row.as_deref() == Some(r.id.as_str()))
                        .is_some_and(|r| {
                            let a = r.along_m(t.true_ned[0], t.true_ned[1]);
                            (0.0..=r.length_m()).contains(&a)
                        });
                    self.scored.push(Scored {
                        over_true_row,
                        time_s: t.time_s,
                        row,
                        on_row_s: t.time_s - since,
                        along_m: self.last_progress.as_ref().and_then(|p| p.along_m),
                        xtrack_m: x,
                        heading_error_deg: h,
                    });
                }
            }
            self.last_truth = Some(t);
        }
        Ok(())
    }

    pub fn send_mission(&self, mission: &Mission) -> anyhow::Result<()> {
        let msg = MissionMsg {
            v: MissionMsg::VERSION,
            mission: mission.clone(),
        };
        rowpilot_bus::put(&self.session, &self.vehicle.key(Topic::Mission), &msg)?;
        Ok(())
    }

    pub fn send_command(&self, id: &str, command: CommandKind) -> anyhow::Result<()> {
        let c = AgentCommand {
            v: AgentCommand::VERSION,
            id: id.into(),
            command,
        };
        rowpilot_bus::put(&self.session, &self.vehicle.key(Topic::Command), &c)?;
        Ok(())
    }

    /// Polls until `f` holds; whether it did within `within`.
    pub fn wait(
        &mut self,
        within: Duration,
        mut f: impl FnMut(&Station) -> bool,
    ) -> anyhow::Result<bool> {
        let end = Instant::now() + within;
        loop {
            self.poll()?;
            if f(self) {
                return Ok(true);
            }
            if Instant::now() > end {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The first event of `kind` (and, with `ref_id`, for it) after event
    /// number `from`.
    pub fn event_after(
        &self,
        from: usize,
        kind: EventKind,
        ref_id: Option<&str>,
    ) -> Option<&Event> {
        self.events[from.min(self.events.len())..]
            .iter()
            .find(|e| e.kind == kind && ref_id.is_none_or(|r| e.ref_id.as_deref() == Some(r)))
    }

    /// Sends the mission until accepted and `start` until accepted (the
    /// agent refuses it while the autopilot has no home or position).
    pub fn start_mission(&mut self, mission: &Mission, within: Duration) -> anyhow::Result<()> {
        let end = Instant::now() + within;
        let from = self.events.len();
        let mut last = Instant::now() - Duration::from_secs(10);
        while self
            .event_after(from, EventKind::MissionAccepted, None)
            .is_none()
        {
            if Instant::now() > end {
                bail!("mission never accepted: {:?}", self.events.last());
            }
            if last.elapsed() > Duration::from_millis(500) {
                self.send_mission(mission)?;
                last = Instant::now();
            }
            self.poll()?;
            std::thread::sleep(Duration::from_millis(10));
        }
        let mut n = 0;
        loop {
            let id = format!("start-{n}");
            let sent = self.events.len();
            self.send_command(&id, CommandKind::Start)?;
            let answered = self.wait(Duration::from_secs(2), |s| {
                s.event_after(sent, EventKind::CommandAccepted, Some(&id))
                    .is_some()
                    || s.event_after(sent, EventKind::CommandRejected, Some(&id))
                        .is_some()
            })?;
            if answered
                && self
                    .event_after(sent, EventKind::CommandAccepted, Some(&id))
                    .is_some()
            {
                return Ok(());
            }
            if Instant::now() > end {
                bail!(
                    "start never accepted: {:?}",
                    self.event_after(sent, EventKind::CommandRejected, Some(&id))
                );
            }
            n += 1;
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// The scores so far.
    pub fn score(&self, o: &ApFlight, mission: &Mission, wall_s: f64) -> ApScore {
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
        let settled: Vec<f64> = (self.scored.iter())
            .filter(|s| s.on_row_s >= SETTLE_S)
            .map(|s| s.xtrack_m)
            .collect();
        let over_row = |s: &&Scored| {
            let len = mission.rows.get(s.row).map_or(0.0, |r| r.row.length_m());
            s.along_m.is_some_and(|a| (0.0..=len).contains(&a))
        };
        let true_rows: Vec<f64> = (self.scored.iter())
            .filter(|s| s.over_true_row)
            .map(|s| s.xtrack_m)
            .collect();
        let x: Vec<f64> = self
            .scored
            .iter()
            .filter(over_row)
            .map(|s| s.xtrack_m)
            .collect();
        let h: Vec<f64> = (self.scored.iter().filter(over_row))
            .map(|s| s.heading_error_deg)
            .collect();
        let mut abs: Vec<f64> = x.iter().map(|x| x.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let p95 = abs
            .get(((abs.len() as f64 * 0.95).ceil() as usize).saturating_sub(1))
            .copied()
            .unwrap_or(f64::NAN);
        let row_median_m = (0..mission.rows.len())
            .map(|i| {
                let mut v: Vec<f64> = (self.scored.iter().filter(over_row))
                    .filter(|s| s.row == i)
                    .map(|s| s.xtrack_m.abs())
                    .collect();
                v.sort_by(f64::total_cmp);
                v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
            })
            .collect();
        ApScore {
            vision: o.vision,
            rows: mission.rows.len(),
            row_median_m,
            xtrack_rms_m: rms(&x),
            xtrack_rms_settled_m: rms(&settled),
            xtrack_rms_true_rows_m: rms(&true_rows),
            xtrack_p95_m: p95,
            xtrack_max_m: abs.last().copied().unwrap_or(f64::NAN),
            heading_rms_deg: rms(&h),
            heading_max_deg: h.iter().map(|v| v.abs()).fold(0.0, f64::max),
            samples: x.len(),
            sim_s: self.last_truth.as_ref().map_or(0.0, |t| t.time_s),
            wall_s,
            gps: o.gps,
        }
    }
}

/// Everything of one ArduPilot flight, started.
pub struct Rig {
    pub scenario: Scenario,
    pub mission: Mission,
    pub ardupilot: ArduCopter,
    pub camera: Camera,
    pub agent: AgentProcess,
    pub station: Station,
    pub vehicle: VehicleId,
    pub dir: tempfile::TempDir,
    agent_binary: PathBuf,
    agents_started: u32,
    vision: bool,
}

impl Rig {
    /// Starts ArduCopter, the camera, the agent and the station.
    pub fn start(o: &ApFlight, agent_binary: &Path) -> anyhow::Result<Self> {
        let scenario = Scenario::from_file(&o.scenario)
            .with_context(|| format!("scenario {}", o.scenario.display()))?;
        let mut fo = FlightOptions::new(&o.scenario);
        fo.rows = o.rows;
        let mission = mission_of(&scenario, &fo);
        let params = flight_params(o, scenario.plant.origin.lat);
        let ardupilot = ArduCopter::start(&o.binary, &scenario, o.speedup, &params)?;
        let vehicle = VehicleId::new("ardu").expect("valid id");
        let camera = Camera::start(&scenario, ardupilot.camera_port, &vehicle, o.vision);
        let dir = tempfile::tempdir()?;
        let toml = agent_toml(
            &vehicle,
            ardupilot.agent_port,
            &camera.endpoint,
            o.vision,
            &scenario,
        );
        let agent = AgentProcess::start(agent_binary, dir.path(), &toml, 0)?;
        let mut station = Station::connect(&camera.endpoint, &vehicle)?;
        station.verbose = o.verbose;
        station.true_rows = scenario.true_plant().rows;
        Ok(Self {
            scenario,
            mission,
            ardupilot,
            camera,
            agent,
            station,
            vehicle,
            dir,
            agent_binary: agent_binary.to_path_buf(),
            agents_started: 1,
            vision: o.vision,
        })
    }

    /// Starts the agent again (after it was killed), with the same
    /// configuration.
    pub fn restart_agent(&mut self) -> anyhow::Result<()> {
        let toml = agent_toml(
            &self.vehicle,
            self.ardupilot.agent_port,
            &self.camera.endpoint,
            self.vision,
            &self.scenario,
        );
        self.agent = AgentProcess::start(
            &self.agent_binary,
            self.dir.path(),
            &toml,
            self.agents_started,
        )?;
        self.agents_started += 1;
        Ok(())
    }

    /// The agent's log so far, for a failure's message.
    pub fn agent_log(&self) -> String {
        std::fs::read_to_string(&self.agent.log).unwrap_or_default()
    }
}

/// Flies the whole mission and scores it against the truth.
pub fn fly(o: &ApFlight, agent_binary: &Path) -> anyhow::Result<ApScore> {
    let t0 = Instant::now();
    let mut rig = Rig::start(o, agent_binary)?;
    let mission = rig.mission.clone();
    rig.station
        .start_mission(&mission, o.timeout)
        .with_context(|| format!("agent log:\n{}", rig.agent_log()))?;
    let done = rig
        .station
        .wait(o.timeout.saturating_sub(t0.elapsed()), |s| {
            matches!(
                s.state,
                MissionState::Returning | MissionState::Landing | MissionState::Done
            )
        })?;
    if !done {
        bail!(
            "the flight did not finish within {:?}: state {:?}, row {:?}; last events {:?}",
            o.timeout,
            rig.station.state,
            rig.station.row_index,
            &rig.station.events[rig.station.events.len().saturating_sub(8)..]
        );
    }
    let score = rig.station.score(o, &mission, t0.elapsed().as_secs_f64());
    if let Some(path) = std::env::var_os("ROWPILOT_TRACE") {
        // Every scored sample, for a look at where the error is.
        let lines: Vec<String> = (rig.station.scored.iter())
            .map(|s| serde_json::to_string(s).unwrap_or_default())
            .collect();
        let mut path = PathBuf::from(path);
        path.as_mut_os_string()
            .push(if o.vision { ".on" } else { ".off" });
        std::fs::write(&path, lines.join("\n"))?;
        // And the agent's own log (RUST_LOG=rowpilot_agent=debug for each
        // sighting and what guidance did with it).
        path.as_mut_os_string().push(".agent.log");
        std::fs::copy(&rig.agent.log, path)?;
    }
    rig.camera.stop().map(|_| score)
}
