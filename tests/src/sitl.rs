//! A whole flight in the SITL, for the closed-loop tests and `sitl-bench`.
//!
//! It owns the harness: the SITL (`rowpilot_sim::cli::run_sim`) and the
//! agent (`rowpilot_agent::run::run`) each on its own thread, talking over
//! real MAVLink/UDP and real Zenoh sessions on loopback exactly as the two
//! processes do; and a third Zenoh session standing in for the ground
//! station, built on core's wire types, that sends the mission over the
//! scenario's MAP rows, starts it, optionally approves the agent's
//! proposals, and scores the flight from the SITL's ground truth.
//!
//! Scoring (issues 4 and 13): over each row, after the first 5 s on it, the
//! cross-track error to the centre line of the TRUE row the mission meant
//! (not whichever row is nearest, so a neighbouring row flown counts as
//! the pitch it is off) and the heading error; rows over which the vehicle
//! was mostly nearer another true row; line-lost time from the agent's
//! telemetry; a failsafe that suspended the flight; the SITL's pacing
//! (real-time factor, slips) and its camera's frames. The threads are in one
//! process so that `cargo run -p rowpilot-e2e --bin sitl-bench` builds
//! only what it needs; nothing in between is simulated.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rowpilot_agent::config::AgentConfig;
use rowpilot_agent::guidance::GuidanceConfig;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_bus::BusConfig;
use rowpilot_core::protocol::{
    Command, CommandKind, Decision, DetectionMsg, Event, EventKind, MissionMsg, MissionState,
    Payload, Progress, Proposal, Telemetry, Topic, Truth, VehicleId,
};
use rowpilot_core::{EndAction, Mission, MissionRow, Row};
use rowpilot_sim::cli::{RunArgs, RunReport};
use rowpilot_sim::feed::FramePacing;
use rowpilot_sim::scenario::Scenario;
use serde::Serialize;

/// What to fly and how.
#[derive(Debug, Clone)]
pub struct FlightOptions {
    pub scenario: PathBuf,
    /// Whether the agent uses its camera.
    pub vision: bool,
    /// Sim speed factor.
    pub speed: f64,
    /// Approve every proposal that needs it.
    pub approve: bool,
    /// Mission parameters.
    pub height_m: f64,
    pub speed_m_s: f64,
    pub run_in_m: f64,
    pub run_out_m: f64,
    /// Give up after this much wall time.
    pub timeout: Duration,
    /// Rows to fly (from the first); `None`: all.
    pub rows: Option<usize>,
    /// Print the agent's events and progress to stderr, and on the first
    /// row what the detector saw twice a second (rows seen, the row chosen,
    /// its offset): the first row is where a flight is put on its row or
    /// one over.
    pub verbose: bool,
    /// The agent's guidance (its default when `None`).
    pub guidance: Option<GuidanceConfig>,
    /// Whether the SITL waits for its camera (`--frame-pacing`).
    pub pacing: FramePacing,
}

impl FlightOptions {
    pub fn new(scenario: impl Into<PathBuf>) -> Self {
        Self {
            scenario: scenario.into(),
            vision: true,
            speed: 5.0,
            approve: true,
            height_m: 12.0,
            speed_m_s: 3.0,
            run_in_m: 10.0,
            run_out_m: 5.0,
            timeout: Duration::from_secs(600),
            rows: None,
            verbose: false,
            guidance: None,
            pacing: FramePacing::Drop,
        }
    }
}

/// The scores of a flight: the line `sitl-bench` prints.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FlightScore {
    pub vision: bool,
    pub rows: usize,
    pub xtrack_rms_m: f64,
    pub xtrack_p95_m: f64,
    /// The signed mean (right of each row's start -> end positive): a bias
    /// shows here, noise does not.
    pub xtrack_mean_m: f64,
    /// The largest |cross-track| scored.
    pub xtrack_max_m: f64,
    pub heading_rms_deg: f64,
    pub line_lost_s: f64,
    pub sim_s: f64,
    pub wall_s: f64,
    /// Truth samples scored.
    pub samples: usize,
    pub proposals: usize,
    pub corrections_applied: usize,
    /// Rows over which most scored samples were nearer another true row
    /// than the one the mission meant.
    pub neighbour_rows: usize,
    /// Each row flown, in the order flown: which one went wrong.
    pub per_row: Vec<RowScore>,
    /// The agent stopped commanding because the autopilot left OFFBOARD
    /// (its offboard-loss failsafe) or a command failed; the flight ends
    /// there and is scored up to it.
    pub failsafe: bool,
    /// The SITL's pacing: sim seconds per wall second, and the times its
    /// schedule slipped (docs/sim.md, "Pacing").
    pub real_time_factor: Option<f64>,
    pub sim_slips: u64,
    /// Camera frames due and published by the SITL.
    pub frames_due: u64,
    pub frames_published: u64,
}

/// One mission row of a flight, scored over its own samples.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RowScore {
    /// The mission row's index.
    pub row: usize,
    pub samples: usize,
    pub xtrack_rms_m: f64,
    /// Signed, right of the row's start -> end positive.
    pub xtrack_mean_m: f64,
    /// Most samples were nearer another true row than this one.
    pub neighbour: bool,
}

/// A scored flight with its cross-track over time (sim s, m), for plots.
#[derive(Debug, Clone)]
pub struct Flight {
    pub score: FlightScore,
    pub xtrack: Vec<(f64, f64)>,
}

/// Seconds on a row before its samples count; of those, only the samples
/// over the true row (between its ends) are scored.
pub const SETTLE_S: f64 = 5.0;

/// The scenario's example file.
pub fn example_scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/scenarios/example.toml")
}

/// A UDP port free on 127.0.0.1 now (the OS picks it).
pub(crate) fn free_udp() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A TCP port free on 127.0.0.1 now (the OS picks it).
pub(crate) fn free_tcp() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A subscriber of the ground-station stand-ins, read by polling.
pub(crate) type Sub = rowpilot_bus::zenoh::pubsub::Subscriber<
    rowpilot_bus::zenoh::handlers::FifoChannelHandler<rowpilot_bus::zenoh::sample::Sample>,
>;

/// Subscribes `session` to `key`.
pub(crate) fn subscribe(session: &Session, key: String) -> anyhow::Result<Sub> {
    session
        .declare_subscriber(key)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// Approves proposal `p` of `vehicle` on the bus, signed `by`.
pub(crate) fn approve(
    session: &Session,
    vehicle: &VehicleId,
    p: &Proposal,
    by: &str,
) -> anyhow::Result<()> {
    let d = Decision {
        v: Decision::VERSION,
        proposal_id: p.id.clone(),
        approved: true,
        comment: by.into(),
        operator: by.into(),
    };
    rowpilot_bus::put(session, &vehicle.key(Topic::Decision), &d)?;
    Ok(())
}

/// Whether the mission is past its rows: the vehicle returning, landing
/// or down.
pub(crate) fn past_rows(state: MissionState) -> bool {
    matches!(
        state,
        MissionState::Returning | MissionState::Landing | MissionState::Done
    )
}

/// Whether the vehicle is truly between the ends of row `r` at truth `t`.
pub(crate) fn over_row(r: &Row, t: &Truth) -> bool {
    let a = r.along_m(t.true_ned[0], t.true_ned[1]);
    (0.0..=r.length_m()).contains(&a)
}

/// Root mean square; 0 for none.
pub(crate) fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// The 95th percentile (nearest rank) of `sorted`, ascending; NaN for
/// none.
pub(crate) fn p95(sorted: &[f64]) -> f64 {
    sorted
        .get(((sorted.len() as f64 * 0.95).ceil() as usize).saturating_sub(1))
        .copied()
        .unwrap_or(f64::NAN)
}

/// The mission over the scenario's map rows, serpentine from the first.
pub fn mission_of(scenario: &Scenario, o: &FlightOptions) -> Mission {
    let rows = scenario.map_plant().rows;
    let n = o.rows.unwrap_or(rows.len()).min(rows.len());
    // The rows not flown are named beside the ones flown, as the planner
    // does for a sortie: the mission knows the plant's whole pattern.
    let other_rows = rows[n..].to_vec();
    Mission {
        id: "bench".into(),
        origin: scenario.plant.origin.geo_point(),
        rows: rows
            .into_iter()
            .take(n)
            .enumerate()
            .map(|(i, row)| MissionRow {
                row,
                reverse: i % 2 == 1,
            })
            .collect(),
        height_m: o.height_m,
        speed_m_s: o.speed_m_s,
        run_in_m: o.run_in_m,
        run_out_m: o.run_out_m,
        transit_height_m: None,
        end_action: EndAction::Rtl,
        rows_complete: true,
        other_rows,
    }
}

/// How a vehicle's SITL and agent join the Zenoh network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum VehicleBus {
    /// The agent a peer of its SITL, which listens for the station.
    Direct,
    /// Both through the router at this endpoint: the agent its client (a
    /// vehicle on LTE), the SITL a peer linked to it.
    Router(String),
}

/// The SITL and the agent, each on its own thread, talking over real
/// MAVLink/UDP and Zenoh on loopback: a vehicle, as the ground station
/// sees it, at the Zenoh endpoint the SITL listens on.
pub struct Vehicle {
    pub id: VehicleId,
    /// The SITL's Zenoh listen endpoint (`tcp/127.0.0.1:PORT`).
    pub endpoint: String,
    stop: Arc<AtomicBool>,
    sim: JoinHandle<anyhow::Result<RunReport>>,
    agent: JoinHandle<anyhow::Result<()>>,
}

impl Vehicle {
    /// Starts the SITL on `scenario` at `speed`, and an agent with the
    /// default configuration (camera on or off) on its MAVLink port.
    pub fn start(scenario: &Path, speed: f64, vision: bool, id: VehicleId) -> Self {
        Self::start_with(scenario, speed, vision, id, None, FramePacing::Drop)
    }

    /// As [`Vehicle::start`], the agent flying `guidance` when given, the
    /// SITL's camera paced by `pacing`.
    pub fn start_with(
        scenario: &Path,
        speed: f64,
        vision: bool,
        id: VehicleId,
        guidance: Option<GuidanceConfig>,
        pacing: FramePacing,
    ) -> Self {
        Self::start_on(
            scenario,
            speed,
            vision,
            id,
            guidance,
            pacing,
            &VehicleBus::Direct,
        )
    }

    /// As [`Vehicle::start_with`], joining the Zenoh network as `bus` says.
    pub fn start_on(
        scenario: &Path,
        speed: f64,
        vision: bool,
        id: VehicleId,
        guidance: Option<GuidanceConfig>,
        pacing: FramePacing,
        bus: &VehicleBus,
    ) -> Self {
        let (agent_port, zport) = (free_udp(), free_tcp());
        let endpoint = format!("tcp/127.0.0.1:{zport}");
        let stop = Arc::new(AtomicBool::new(false));
        let sim_args = RunArgs {
            scenario: scenario.to_path_buf(),
            speed,
            truth_log: None,
            mavlink_bind: "127.0.0.1:0".parse().unwrap(),
            mavlink_remote: format!("127.0.0.1:{agent_port}").parse().unwrap(),
            gcs_remote: "127.0.0.1:9".parse().unwrap(),
            no_gcs: true,
            duration_s: None,
            vehicle: id.clone(),
            zenoh_listen: vec![endpoint.clone()],
            zenoh_connect: match bus {
                VehicleBus::Direct => vec![],
                VehicleBus::Router(r) => vec![r.clone()],
            },
            no_camera: !vision,
            camera_format: None,
            frame_pacing: pacing,
        };
        let sim = {
            let stop = stop.clone();
            std::thread::spawn(move || rowpilot_sim::cli::run_sim(&sim_args, &stop))
        };
        let mut cfg = AgentConfig {
            vehicle: id.to_string(),
            ..AgentConfig::default()
        };
        cfg.mavlink.url = format!("udpin:127.0.0.1:{agent_port}");
        cfg.zenoh = match bus {
            VehicleBus::Direct => BusConfig::peer(&["tcp/127.0.0.1:0"], &[&endpoint]),
            VehicleBus::Router(r) => BusConfig {
                mode: rowpilot_bus::BusMode::Client,
                ..BusConfig::peer(&[], &[r])
            },
        };
        cfg.camera.enabled = vision;
        // The camera the SITL renders with, as a user configures the one
        // on the vehicle. A scenario that does not read is the SITL's error
        // to report, when its thread starts.
        if let Ok(s) = Scenario::from_file(scenario) {
            cfg.camera.intrinsics = s.camera_config();
        }
        if let Some(g) = guidance {
            cfg.guidance = g;
        }
        let agent = {
            let stop = stop.clone();
            std::thread::spawn(move || rowpilot_agent::run::run(&cfg, &stop).map(|_| ()))
        };
        Self {
            id,
            endpoint,
            stop,
            sim,
            agent,
        }
    }

    /// Whether the SITL or the agent has stopped by itself (an error).
    pub fn finished(&self) -> bool {
        self.sim.is_finished() || self.agent.is_finished()
    }

    /// Stops both threads; the first error of either.
    pub fn stop(self) -> anyhow::Result<()> {
        self.stop_with_report().map(|_| ())
    }

    /// Stops both threads; the SITL's report, or the first error of either.
    pub fn stop_with_report(self) -> anyhow::Result<RunReport> {
        self.stop.store(true, Ordering::Relaxed);
        let sim_r = self
            .sim
            .join()
            .map_err(|_| anyhow::anyhow!("the SITL thread panicked"))?;
        let agent_r = self
            .agent
            .join()
            .map_err(|_| anyhow::anyhow!("the agent thread panicked"))?;
        let report = sim_r.context("SITL")?;
        agent_r.context("agent")?;
        Ok(report)
    }
}

/// Flies the mission and scores it.
pub fn fly(o: &FlightOptions) -> anyhow::Result<FlightScore> {
    fly_traced(o).map(|f| f.score)
}

/// Flies the mission and scores it, keeping the cross-track over time.
pub fn fly_traced(o: &FlightOptions) -> anyhow::Result<Flight> {
    let scenario = Scenario::from_file(&o.scenario)
        .with_context(|| format!("scenario {}", o.scenario.display()))?;
    let mission = mission_of(&scenario, o);
    let true_rows = scenario.true_plant().rows;
    let vehicle = Vehicle::start_with(
        &o.scenario,
        o.speed,
        o.vision,
        VehicleId::new("bench").unwrap(),
        o.guidance,
        o.pacing,
    );
    let result = ground_station(o, &vehicle.id, &vehicle.endpoint, mission, &true_rows);
    let report = vehicle.stop_with_report()?;
    let mut flight = result?;
    let s = &mut flight.score;
    s.real_time_factor = report.real_time_factor;
    s.sim_slips = report.slips;
    s.frames_due = report.feed.frames_due;
    s.frames_published = report.feed.frames_published;
    Ok(flight)
}

/// Per-row scoring of one flight from the agent's progress and telemetry
/// and the SITL's truth.
#[derive(Default)]
pub(crate) struct Scorer {
    xtrack: Vec<f64>,
    heading: Vec<f64>,
    trace: Vec<(f64, f64)>,
    /// The mission row flown and since when (sim s).
    row_since: Option<(usize, f64)>,
    /// Of the row's scored samples: (scored, nearer another true row).
    row_nearer: (usize, usize),
    /// Where the row's samples start in `xtrack`.
    row_from: usize,
    per_row: Vec<RowScore>,
    neighbour_rows: usize,
    lost_s: f64,
    last_tm: Option<(f64, bool)>,
    /// With `ROWPILOT_TRACE` set: every scored sample, with the autopilot's
    /// estimate's error across the row and the agent's correction then, to
    /// tell the loop's error from the estimate's.
    detail: Option<Vec<serde_json::Value>>,
    correction_m: f64,
    /// The mission's rows as sent (the map's), for the trace: a
    /// correction applied later moves the agent's line off them.
    map_rows: Vec<Row>,
}

/// What a [`Scorer`] found over a flight.
#[derive(Debug, Clone, PartialEq)]
pub struct Scores {
    pub xtrack_rms_m: f64,
    pub xtrack_p95_m: f64,
    pub xtrack_mean_m: f64,
    pub xtrack_max_m: f64,
    pub heading_rms_deg: f64,
    pub line_lost_s: f64,
    pub samples: usize,
    pub neighbour_rows: usize,
    pub per_row: Vec<RowScore>,
    /// The cross-track scored over time (sim s, m).
    pub trace: Vec<(f64, f64)>,
}

impl Scorer {
    /// Closes the row flown: was it mostly nearer another row?
    fn end_row(&mut self) {
        let (n, other) = std::mem::take(&mut self.row_nearer);
        let neighbour = n > 0 && other * 2 > n;
        if neighbour {
            self.neighbour_rows += 1;
        }
        let from = std::mem::replace(&mut self.row_from, self.xtrack.len());
        if let (Some((row, _)), Some(x)) = (self.row_since, self.xtrack.get(from..)) {
            if !x.is_empty() {
                self.per_row.push(RowScore {
                    row,
                    samples: x.len(),
                    xtrack_rms_m: rms(x),
                    xtrack_mean_m: x.iter().sum::<f64>() / x.len() as f64,
                    neighbour,
                });
            }
        }
    }

    /// The agent's progress: which mission row is flown since when.
    pub(crate) fn progress(&mut self, p: &Progress) {
        let on_row = (p.state == MissionState::OnRow)
            .then_some(p.row_index)
            .flatten();
        match (on_row, self.row_since) {
            (Some(i), Some((j, _))) if i == j => {}
            (Some(i), _) => {
                self.end_row();
                self.row_since = Some((i, p.time_s))
            }
            (None, _) => {
                self.end_row();
                self.row_since = None
            }
        }
    }

    /// The agent's telemetry: the time its line was lost on a row.
    pub(crate) fn telemetry(&mut self, t: &Telemetry) {
        if let Some((t0, lost)) = self.last_tm {
            if lost && t.state == MissionState::OnRow && t.time_s > t0 {
                self.lost_s += t.time_s - t0;
            }
        }
        self.last_tm = Some((t.time_s, t.line_lost));
        self.correction_m = t.correction_m;
    }

    /// A truth sample; `planned(i)` is the TRUE row mission row `i` meant.
    pub(crate) fn truth<'r>(&mut self, t: &Truth, planned: impl Fn(usize) -> Option<&'r Row>) {
        let Some((i, since)) = self.row_since else {
            return;
        };
        if t.time_s - since < SETTLE_S {
            return;
        }
        if let (Some(row), Some(h)) = (planned(i).filter(|r| over_row(r, t)), t.heading_error_deg) {
            let x = row.cross_track_m(t.true_ned[0], t.true_ned[1]);
            self.xtrack.push(x);
            self.heading.push(h);
            self.trace.push((t.time_s, x));
            if let Some(d) = self.detail.as_mut() {
                let est = row.cross_track_m(t.est_ned[0], t.est_ned[1]);
                d.push(serde_json::json!({
                    "time_s": t.time_s,
                    "row": i,
                    "xtrack_m": x,
                    "estimate_across_m": est - x,
                    "map_xtrack_m": self.map_rows.get(i)
                        .map(|m| m.cross_track_m(t.true_ned[0], t.true_ned[1])),
                    "correction_m": self.correction_m,
                    "roll_deg": t.true_rpy_deg[0],
                    "yaw_deg": t.true_rpy_deg[2],
                    "row_heading_deg": row.heading_rad().to_degrees(),
                    "line_lost": self.last_tm.is_some_and(|l| l.1),
                }));
            }
            self.row_nearer.0 += 1;
            if t.nearest_row.as_deref() != Some(row.id.as_str()) {
                self.row_nearer.1 += 1;
            }
        }
    }

    /// The scores of what was seen.
    pub(crate) fn finish(mut self) -> Scores {
        self.end_row();
        let mut abs: Vec<f64> = self.xtrack.iter().map(|x| x.abs()).collect();
        abs.sort_by(f64::total_cmp);
        Scores {
            xtrack_rms_m: rms(&self.xtrack),
            xtrack_p95_m: p95(&abs),
            xtrack_mean_m: self.xtrack.iter().sum::<f64>() / self.xtrack.len().max(1) as f64,
            xtrack_max_m: abs.last().copied().unwrap_or(f64::NAN),
            heading_rms_deg: rms(&self.heading),
            line_lost_s: self.lost_s,
            samples: self.xtrack.len(),
            neighbour_rows: self.neighbour_rows,
            per_row: self.per_row,
            trace: self.trace,
        }
    }
}

/// A flight's trace: `$ROWPILOT_TRACE` with `.on` or `.off` (vision on or
/// off), when that is set. The benches write every scored sample there, to
/// look at where the error is. The file is created before the flight, so a
/// path that cannot be written fails at once, naming it, and not after
/// minutes of flying.
pub(crate) struct Trace {
    path: PathBuf,
    file: std::fs::File,
}

impl Trace {
    /// The trace `$ROWPILOT_TRACE` asks for, created; `None` when unset.
    pub(crate) fn open(vision: bool) -> anyhow::Result<Option<Self>> {
        Self::open_at(std::env::var_os("ROWPILOT_TRACE"), vision)
    }

    fn open_at(base: Option<std::ffi::OsString>, vision: bool) -> anyhow::Result<Option<Self>> {
        let Some(base) = base else {
            return Ok(None);
        };
        let mut path = PathBuf::from(base);
        path.as_mut_os_string()
            .push(if vision { ".on" } else { ".off" });
        let file = std::fs::File::create(&path)
            .with_context(|| format!("ROWPILOT_TRACE: cannot write {}", path.display()))?;
        Ok(Some(Self { path, file }))
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one line per record and closes the file.
    pub(crate) fn write<T: Serialize>(self, records: &[T]) -> anyhow::Result<()> {
        use std::io::Write;
        let mut out = std::io::BufWriter::new(self.file);
        for r in records {
            serde_json::to_writer(&mut out, r)?;
            out.write_all(b"\n")?;
        }
        out.flush()
            .with_context(|| format!("ROWPILOT_TRACE: cannot write {}", self.path.display()))
    }
}

fn ground_station(
    o: &FlightOptions,
    vehicle: &VehicleId,
    endpoint: &str,
    mission: Mission,
    true_rows: &[Row],
) -> anyhow::Result<Flight> {
    let session = rowpilot_bus::open(&BusConfig::peer(&["tcp/127.0.0.1:0"], &[endpoint]))?;
    let sub = |k: String| subscribe(&session, k);
    let truth = sub(vehicle.truth_key())?;
    let progress = sub(vehicle.key(Topic::Progress))?;
    let events = sub(vehicle.key(Topic::Event))?;
    let proposals = sub(vehicle.key(Topic::Proposal))?;
    let telemetry = sub(vehicle.key(Topic::Telemetry))?;
    let trace_to = Trace::open(o.vision)?;
    let detections = if o.verbose || trace_to.is_some() {
        Some(sub(vehicle.key(Topic::Detection))?)
    } else {
        None
    };
    let mut detection_printed_s = f64::NEG_INFINITY;
    let alive = session
        .liveliness()
        .declare_subscriber(vehicle.key(Topic::Alive))
        .history(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let start = Instant::now();
    let deadline = start + o.timeout;
    let left = || deadline.saturating_duration_since(Instant::now());
    // The agent is up when its token is seen; then the mission, repeated
    // until accepted (the first put may precede the subscription's match).
    alive
        .recv_timeout(left())
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .context("the agent never declared its liveliness token")?;
    let key = |t| vehicle.key(t);
    let msg = MissionMsg {
        v: MissionMsg::VERSION,
        mission: mission.clone(),
    };
    let mut accepted = false;
    let mut started = false;
    let mut last_put = Instant::now() - Duration::from_secs(10);
    let mut sc = Scorer {
        detail: trace_to.is_some().then(Vec::new),
        map_rows: mission.rows.iter().map(|r| r.row.clone()).collect(),
        ..Scorer::default()
    };
    let mut state = MissionState::Idle;
    let mut row_index: Option<usize> = None;
    let mut sim_s = 0.0;
    let (mut n_prop, mut n_applied) = (0, 0);
    let mut failsafe = false;
    let planned = |i: usize| {
        let id = &mission.rows.get(i)?.row.id;
        true_rows.iter().find(|r| &r.id == id)
    };
    loop {
        if Instant::now() > deadline {
            bail!(
                "the flight did not end within {:?} (state {state:?}, row {row_index:?}, sim {sim_s:.1} s)",
                o.timeout
            );
        }
        if !accepted && last_put.elapsed() > Duration::from_millis(500) {
            rowpilot_bus::put(&session, &key(Topic::Mission), &msg)?;
            last_put = Instant::now();
        }
        if accepted && !started && last_put.elapsed() > Duration::from_millis(500) {
            let c = Command {
                v: Command::VERSION,
                id: "start".into(),
                command: CommandKind::Start,
            };
            rowpilot_bus::put(&session, &key(Topic::Command), &c)?;
            last_put = Instant::now();
        }
        while let Ok(Some(s)) = events.try_recv() {
            let e: Event = rowpilot_bus::decode_sample(&s)?;
            if o.verbose {
                eprintln!("[{:7.2}] event {:?}: {}", e.time_s, e.kind, e.message);
            }
            match e.kind {
                EventKind::MissionAccepted => accepted = true,
                EventKind::CommandAccepted if e.ref_id.as_deref() == Some("start") => {
                    started = true
                }
                EventKind::CommandRejected if e.ref_id.as_deref() == Some("start") => {
                    // Not ready yet (no home): asked again.
                }
                EventKind::MissionRejected => bail!("mission rejected: {}", e.message),
                EventKind::CorrectionApplied => n_applied += 1,
                // The agent suspends itself when the autopilot leaves
                // OFFBOARD (the offboard-loss failsafe) or refuses a
                // command: the flight goes no further.
                EventKind::Failsafe => failsafe = true,
                EventKind::ModeChange if e.message.contains("not commanding") => failsafe = true,
                _ => {}
            }
        }
        while let Ok(Some(s)) = proposals.try_recv() {
            let p: Proposal = rowpilot_bus::decode_sample(&s)?;
            n_prop += 1;
            if p.needs_approval && o.approve {
                approve(&session, vehicle, &p, "bench")?;
            }
        }
        while let Ok(Some(s)) = progress.try_recv() {
            let p: Progress = rowpilot_bus::decode_sample(&s)?;
            if o.verbose && (p.state != state || p.row_index != row_index) {
                eprintln!(
                    "[{:7.2}] progress {:?} row {:?}",
                    p.time_s, p.state, p.row_index
                );
            }
            state = p.state;
            sc.progress(&p);
            row_index = p.row_index;
        }
        while let Some(Ok(Some(s))) = detections.as_ref().map(|d| d.try_recv()) {
            let d: DetectionMsg = rowpilot_bus::decode_sample(&s)?;
            if let (Some(detail), Some(i)) = (sc.detail.as_mut(), row_index) {
                detail.push(serde_json::json!({
                    "detection_s": d.time_s,
                    "row": i,
                    "offset_m": d.offset_m,
                    "rows_seen": d.rows_seen,
                }));
            }
            if !o.verbose || row_index != Some(0) {
                continue;
            }
            if d.time_s - detection_printed_s >= 0.5 {
                detection_printed_s = d.time_s;
                eprintln!(
                    "[{:7.2}] detection: {} rows seen; chosen x {:?} px, angle {:?} deg, \
                     confidence {:.2}, offset {:?} m",
                    d.time_s,
                    d.rows_seen,
                    d.x_px.map(|x| x.round()),
                    d.angle_deg.map(|a| (a * 10.0).round() / 10.0),
                    d.confidence,
                    d.offset_m.map(|o| (o * 100.0).round() / 100.0),
                );
            }
        }
        while let Ok(Some(s)) = telemetry.try_recv() {
            let t: Telemetry = rowpilot_bus::decode_sample(&s)?;
            sc.telemetry(&t);
        }
        while let Ok(Some(s)) = truth.try_recv() {
            let t: Truth = rowpilot_bus::decode_sample(&s)?;
            sim_s = t.time_s;
            if let Some(detail) = sc.detail.as_mut() {
                detail.push(serde_json::json!({
                    "truth_s": t.time_s,
                    "true_ned": t.true_ned,
                    "true_rpy_deg": t.true_rpy_deg,
                    "est_ned": t.est_ned,
                }));
            }
            sc.truth(&t, planned);
        }
        if failsafe {
            break;
        }
        if started && past_rows(state) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if let (Some(trace), Some(d)) = (trace_to, &sc.detail) {
        trace.write(d)?;
    }
    let sc = sc.finish();
    let score = FlightScore {
        vision: o.vision,
        rows: mission.rows.len(),
        xtrack_rms_m: sc.xtrack_rms_m,
        xtrack_p95_m: sc.xtrack_p95_m,
        xtrack_mean_m: sc.xtrack_mean_m,
        xtrack_max_m: sc.xtrack_max_m,
        heading_rms_deg: sc.heading_rms_deg,
        line_lost_s: sc.line_lost_s,
        sim_s,
        wall_s: start.elapsed().as_secs_f64(),
        samples: sc.samples,
        proposals: n_prop,
        corrections_applied: n_applied,
        neighbour_rows: sc.neighbour_rows,
        per_row: sc.per_row,
        failsafe,
        real_time_factor: None,
        sim_slips: 0,
        frames_due: 0,
        frames_published: 0,
    };
    Ok(Flight {
        score,
        xtrack: sc.trace,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trace_path_that_cannot_be_written_fails_before_the_flight_naming_it() {
        assert!(Trace::open_at(None, true).unwrap().is_none());
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("no-such-dir").join("t");
        let e = Trace::open_at(Some(bad.clone().into()), true)
            .err()
            .expect("a trace in a missing directory");
        let msg = format!("{e:#}");
        assert!(msg.contains("ROWPILOT_TRACE"), "{msg}");
        assert!(msg.contains(&format!("{}.on", bad.display())), "{msg}");
        // A good one holds one JSON line per record.
        let good = dir.path().join("t");
        let t = Trace::open_at(Some(good.clone().into()), false)
            .unwrap()
            .unwrap();
        assert_eq!(t.path(), dir.path().join("t.off"));
        t.write(&[serde_json::json!({"a": 1}), serde_json::json!({"b": 2})])
            .unwrap();
        let text = std::fs::read_to_string(dir.path().join("t.off")).unwrap();
        assert_eq!(text, "{\"a\":1}\n{\"b\":2}\n");
    }

    fn row(id: &str, east: f64) -> Row {
        Row {
            id: id.into(),
            start: [0.0, east],
            end: [100.0, east],
            width_m: 2.0,
            panel_height_m: 1.0,
        }
    }

    fn progress(time_s: f64, row: Option<usize>) -> Progress {
        Progress {
            v: 1,
            time_s,
            mission_id: None,
            state: if row.is_some() {
                MissionState::OnRow
            } else {
                MissionState::Transit
            },
            row_index: row,
            row_id: None,
            rows_total: 2,
            rows_done: 0,
            along_m: None,
        }
    }

    fn truth(time_s: f64, north: f64, east: f64, nearest: &str) -> Truth {
        Truth {
            v: 1,
            time_s,
            true_ned: [north, east, -8.0],
            true_rpy_deg: [0.0; 3],
            est_ned: [north, east, -8.0],
            nearest_row: Some(nearest.into()),
            cross_track_m: None,
            heading_error_deg: Some(0.0),
        }
    }

    #[test]
    fn each_row_flown_is_scored_on_its_own_and_a_neighbours_is_named() {
        let rows = [row("A", 0.0), row("B", 8.0)];
        let planned = |i: usize| rows.get(i);
        let mut sc = Scorer::default();
        // Row A flown 0.5 m right of it, row B flown over row A (8 m left).
        sc.progress(&progress(0.0, Some(0)));
        for k in 0..40 {
            let t = SETTLE_S + f64::from(k);
            sc.truth(&truth(t, 2.0 * f64::from(k), 0.5, "A"), planned);
        }
        sc.progress(&progress(50.0, None));
        sc.progress(&progress(60.0, Some(1)));
        for k in 0..20 {
            let t = 60.0 + SETTLE_S + f64::from(k);
            sc.truth(&truth(t, 90.0 - 4.0 * f64::from(k), 0.0, "A"), planned);
        }
        let s = sc.finish();
        assert_eq!(s.neighbour_rows, 1);
        assert_eq!(s.per_row.len(), 2, "{:?}", s.per_row);
        let (a, b) = (&s.per_row[0], &s.per_row[1]);
        assert_eq!((a.row, a.samples, a.neighbour), (0, 40, false));
        assert!((a.xtrack_rms_m - 0.5).abs() < 1e-9, "{a:?}");
        assert_eq!((b.row, b.samples, b.neighbour), (1, 20, true));
        assert!((b.xtrack_mean_m + 8.0).abs() < 1e-9, "{b:?}");
        assert_eq!(s.samples, 60);
    }
}
