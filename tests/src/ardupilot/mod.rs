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
//!
//! Here are a flight's options ([`ApFlight`]), the [`Rig`] that starts all
//! of it, and [`fly`], which flies a whole mission and scores it; each part
//! of the rig lives in a module of its own.

mod agent;
mod camera;
mod copter;
mod pilot;
mod score;
mod station;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rowpilot_core::protocol::VehicleId;
use rowpilot_core::Mission;
use rowpilot_sim::scenario::Scenario;
use serde::Serialize;

use crate::sitl::{mission_of, past_rows, FlightOptions};

pub use agent::{agent_toml, AgentProcess};
pub use camera::Camera;
pub use copter::{flight_params, ArduCopter};
pub use pilot::PilotStation;
pub use score::ApScore;
pub use station::{Scored, Station};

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
    let trace = crate::sitl::Trace::open(o.vision)?;
    let mut rig = Rig::start(o, agent_binary)?;
    let mission = rig.mission.clone();
    rig.station
        .start_mission(&mission, o.timeout)
        .with_context(|| format!("agent log:\n{}", rig.agent_log()))?;
    let done = rig
        .station
        .wait(o.timeout.saturating_sub(t0.elapsed()), |s| {
            past_rows(s.state)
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
    if let Some(trace) = trace {
        // And the agent's own log (RUST_LOG=rowpilot_agent=debug for each
        // sighting and what guidance did with it).
        let mut log = trace.path().to_path_buf();
        log.as_mut_os_string().push(".agent.log");
        // Every scored sample, for a look at where the error is.
        trace.write(&rig.station.scored)?;
        std::fs::copy(&rig.agent.log, log)?;
    }
    rig.camera.stop().map(|_| score)
}
