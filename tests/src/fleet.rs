//! A fleet in the SITL: many vehicles through a Zenoh router to one ground
//! station, for the fleet test and `sitl-bench --fleet N`.
//!
//! It owns the composition: a Zenoh router, the real ground station
//! (`rowpilot-gcs`) as a client of it on a fresh SQLite file seeded with an
//! operator and the scenario's map plant, and N [`Vehicle`]s (SITL and
//! agent each) whose agents are clients of the router too, as vehicles on
//! LTE are. The router and the station run in this process, or as
//! `rowpilot-gcs router` and `rowpilot-gcs serve` processes when the
//! binary is given, so that their CPU is their own. Everything goes
//! through the station's HTTP API as an operator would: one mission
//! planned with the plant's rows split between the vehicles, each vehicle
//! sent its sorties and started, every proposal approved.
//!
//! A probe session on the router scores each vehicle from its progress
//! and the SITL's truth (as `sitl-bench` does one flight); the station
//! says what it received from each (`GET /api/vehicles/links`: telemetry
//! and events received and lost by sequence number, worst gap, bytes) and
//! how fast it fanned out to a browser client connected throughout
//! (`GET /api/live/stats`). Optionally one vehicle is killed after its
//! first row and a stand-in floods at 100 times a vehicle's telemetry
//! rate with malformed payloads mixed in: the others must not notice.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use futures_util::StreamExt;
use rowpilot_bus::zenoh::qos::CongestionControl;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_bus::{BusConfig, BusMode};
use rowpilot_core::protocol::{
    self, EventKind, MissionState, Progress, Proposal, Telemetry, Topic, Truth, VehicleId,
    SIM_TRUTH_ALL,
};
use rowpilot_core::{Mission, Row};
use rowpilot_gcs::store::{PlantContent, Store};
use rowpilot_sim::feed::FramePacing;
use rowpilot_sim::scenario::Scenario;
use serde::Serialize;
use serde_json::{json, Value};

use crate::demo::OPERATOR;
use crate::sitl::{example_scenario, free_tcp, Scorer, Vehicle, VehicleBus};

/// The agents' telemetry rate, of vehicle time (their default).
const TELEMETRY_HZ: f64 = 10.0;

/// What to fly and how.
#[derive(Debug, Clone)]
pub struct FleetOptions {
    pub vehicles: usize,
    /// The first this many fly with their camera (and vision) on.
    pub with_camera: usize,
    /// Sim speed factor of every SITL.
    pub speed: f64,
    /// Rows each vehicle flies; the plant has `vehicles` times as many.
    pub rows_per_vehicle: usize,
    pub row_length_m: f64,
    /// Give up after this much wall time.
    pub timeout: Duration,
    /// `rowpilot-gcs` to run the router and the station as their own
    /// processes; `None`: both in this process.
    pub gcs_bin: Option<PathBuf>,
    /// Stop this vehicle (1-based) once it has flown its first row.
    pub kill: Option<usize>,
    /// A stand-in vehicle that floods the router at 100 times a vehicle's
    /// telemetry rate, one payload in ten malformed.
    pub flood: bool,
}

impl Default for FleetOptions {
    fn default() -> Self {
        Self {
            vehicles: 3,
            with_camera: 0,
            speed: 5.0,
            rows_per_vehicle: 2,
            row_length_m: 40.0,
            timeout: Duration::from_secs(600),
            gcs_bin: None,
            kill: None,
            flood: false,
        }
    }
}

/// One vehicle's line of `sitl-bench --fleet`.
#[derive(Debug, Clone, Serialize)]
pub struct FleetVehicle {
    pub vehicle: String,
    pub camera: bool,
    pub killed: bool,
    pub rows_planned: usize,
    pub rows_flown: usize,
    /// It reached its return (or landing) after its rows.
    pub finished: bool,
    pub xtrack_rms_m: f64,
    pub xtrack_p95_m: f64,
    pub neighbour_rows: usize,
    /// What the station received from it, by sequence number.
    pub telemetry_sent: u64,
    pub telemetry_received: u64,
    pub telemetry_lost: u64,
    /// Received over sent.
    pub telemetry_delivered: f64,
    /// The station's telemetry rate from it (over its last 5 s), lowest
    /// and highest of the readings taken while it flew, and the rate its
    /// agent sent at (10 Hz of vehicle time at the SITL's real speed).
    pub telemetry_hz_min: f64,
    pub telemetry_hz_max: f64,
    pub telemetry_hz_sent: f64,
    pub worst_gap_s: f64,
    pub events_received: u64,
    pub events_lost: u64,
    pub over_budget: u64,
    pub bytes: u64,
}

/// The summary line of `sitl-bench --fleet`.
#[derive(Debug, Clone, Serialize)]
pub struct FleetSummary {
    pub summary: bool,
    pub vehicles: usize,
    pub with_camera: usize,
    pub speed: f64,
    /// Vehicles not killed that flew all their rows and returned.
    pub finished: usize,
    pub wall_s: f64,
    /// Where the router and the station ran.
    pub processes: bool,
    /// CPU seconds of the station and the router over the flight, and the
    /// station's as a percent of one core per vehicle (processes only).
    pub station_cpu_s: Option<f64>,
    pub router_cpu_s: Option<f64>,
    pub station_cpu_pct_per_vehicle: Option<f64>,
    /// Payload bytes a second the station received from the vehicles.
    pub station_bytes_per_s: f64,
    /// The lowest telemetry delivery and the worst gap of the vehicles
    /// not killed; events lost by them.
    pub worst_delivered: f64,
    pub worst_gap_s: f64,
    pub events_lost: u64,
    /// Zenoh arrival at the station to the end of the WebSocket send to the
    /// browser client, over every JSON message.
    pub fanout_p50_ms: f64,
    pub fanout_p99_ms: f64,
    pub fanout_max_ms: f64,
    /// What the flooding stand-in sent, and the station dropped of it.
    pub flood_sent: u64,
    pub flood_dropped: u64,
    /// The SITLs' real-time factors (lowest), a sign of a saturated CPU.
    pub min_real_time_factor: Option<f64>,
}

/// The fleet's plant: the example scenario's with `rows` rows of
/// `length` m, written where the SITLs read it.
fn fleet_scenario(dir: &Path, rows: usize, length: f64) -> anyhow::Result<PathBuf> {
    let mut s = Scenario::from_file(&example_scenario()).context("the example scenario")?;
    s.plant.rows = rows as u32;
    s.plant.row_length_m = length;
    let path = dir.join("fleet.toml");
    std::fs::write(&path, toml::to_string(&s).context("the fleet scenario")?)?;
    Scenario::from_file(&path).context("the fleet scenario as written")?;
    Ok(path)
}

/// CPU seconds (user + system) of process `pid`.
fn cpu_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The fields after the command name, which may hold spaces.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on Linux.
    Some(ticks / 100.0)
}

/// The router and the station, wherever they run.
enum Ground {
    InProcess {
        _router: Session,
        _runtime: tokio::runtime::Runtime,
        _server: rowpilot_gcs::Running,
    },
    Processes {
        router: Child,
        station: Child,
    },
}

impl Ground {
    fn cpu(&self) -> (Option<f64>, Option<f64>) {
        match self {
            Ground::InProcess { .. } => (None, None),
            Ground::Processes { router, station } => (cpu_s(station.id()), cpu_s(router.id())),
        }
    }
}

impl Drop for Ground {
    fn drop(&mut self) {
        if let Ground::Processes { router, station } = self {
            for c in [station, router] {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// Starts the router at `router_ep` and the station (a client of it)
/// serving HTTP on `http`, on the seeded `db`.
fn start_ground(
    o: &FleetOptions,
    router_ep: &str,
    db: &Path,
    http: std::net::SocketAddr,
    log: &Path,
) -> anyhow::Result<Ground> {
    let station_bus = BusConfig {
        mode: BusMode::Client,
        ..BusConfig::peer(&[], &[router_ep])
    };
    match &o.gcs_bin {
        None => {
            let router = rowpilot_bus::open(&BusConfig {
                mode: BusMode::Router,
                ..BusConfig::peer(&[router_ep], &[])
            })?;
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            let server = runtime.block_on(rowpilot_gcs::start(rowpilot_gcs::Config {
                db: db.to_path_buf(),
                listen: http,
                web: None,
                zenoh: Some(station_bus),
            }))?;
            Ok(Ground::InProcess {
                _router: router,
                _runtime: runtime,
                _server: server,
            })
        }
        Some(bin) => {
            let out = |name: &str| -> anyhow::Result<Stdio> {
                Ok(std::fs::File::create(log.join(name))?.into())
            };
            let router = Command::new(bin)
                .args(["router", "--listen", router_ep])
                .stdout(Stdio::null())
                .stderr(out("router.log")?)
                .spawn()
                .with_context(|| format!("starting {} router", bin.display()))?;
            let station = Command::new(bin)
                .arg("serve")
                .arg("--db")
                .arg(db)
                .args(["--listen", &http.to_string(), "--web", "/nonexistent"])
                .args(["--zenoh-client", "--zenoh-connect", router_ep])
                .stdout(Stdio::null())
                .stderr(out("station.log")?)
                .spawn()
                .with_context(|| format!("starting {} serve", bin.display()))?;
            Ok(Ground::Processes { router, station })
        }
    }
}

/// The station's HTTP API, as the operator.
struct Api {
    rt: tokio::runtime::Runtime,
    http: reqwest::Client,
    base: String,
    token: String,
}

impl Api {
    fn login(base: String) -> anyhow::Result<Self> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let http = reqwest::Client::new();
        let t0 = Instant::now();
        let token = loop {
            let r = rt.block_on(async {
                http.post(format!("{base}/api/login"))
                    .json(&json!({"user": OPERATOR.0, "password": OPERATOR.1}))
                    .send()
                    .await?
                    .json::<Value>()
                    .await
            });
            match r {
                Ok(v) if v["token"].is_string() => break v["token"].as_str().unwrap().to_string(),
                Ok(v) => bail!("login refused: {v}"),
                Err(e) if t0.elapsed() > Duration::from_secs(30) => {
                    bail!("the station never answered at {base}: {e}")
                }
                Err(_) => std::thread::sleep(Duration::from_millis(200)),
            }
        };
        Ok(Self {
            rt,
            http,
            base,
            token,
        })
    }

    fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Value>,
    ) -> anyhow::Result<Value> {
        self.rt.block_on(async {
            let mut rq = self
                .http
                .request(method, format!("{}{path}", self.base))
                .bearer_auth(&self.token);
            if let Some(b) = body {
                rq = rq.json(&b);
            }
            let r = rq.send().await?;
            let status = r.status();
            let v: Value = r.json().await.unwrap_or(Value::Null);
            if !status.is_success() {
                bail!("{path}: {status}: {v}");
            }
            Ok(v)
        })
    }

    fn get(&self, path: &str) -> anyhow::Result<Value> {
        self.call(reqwest::Method::GET, path, None)
    }

    fn post(&self, path: &str, body: Value) -> anyhow::Result<Value> {
        self.call(reqwest::Method::POST, path, Some(body))
    }
}

/// A browser client on the station's WebSocket for the whole flight, so
/// that the fan-out has someone to send to; it counts what it gets.
fn browser(api: &Api, stop: Arc<AtomicBool>) -> anyhow::Result<std::thread::JoinHandle<u64>> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut rq = format!("{}/api/ws", api.base.replacen("http", "ws", 1)).into_client_request()?;
    rq.headers_mut()
        .insert("authorization", format!("Bearer {}", api.token).parse()?);
    Ok(std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("a runtime");
        rt.block_on(async move {
            let Ok((mut ws, _)) = tokio_tungstenite::connect_async(rq).await else {
                return 0;
            };
            let mut n = 0;
            while !stop.load(Ordering::Relaxed) {
                match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
                    Ok(Some(Ok(_))) => n += 1,
                    Ok(_) => break,
                    Err(_) => {}
                }
            }
            n
        })
    }))
}

/// The flooding stand-in: a client of the router sending telemetry at
/// `hz` (one in ten malformed) until `stop`; what it sent.
fn flood(router_ep: String, hz: f64, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let Ok(s) = rowpilot_bus::open(&BusConfig {
            mode: BusMode::Client,
            ..BusConfig::peer(&[], &[&router_ep])
        }) else {
            return 0;
        };
        let id = VehicleId::new("flood").expect("a valid id");
        let _alive = s.liveliness().declare_token(id.key(Topic::Alive)).wait();
        let good = serde_json::to_vec(&json!({"v": 1, "time_s": 0.0})).unwrap_or_default();
        let t0 = Instant::now();
        let mut sent = 0u64;
        while !stop.load(Ordering::Relaxed) {
            // Malformed: a telemetry without its fields; one in ten is not
            // even JSON.
            let body = if sent.is_multiple_of(10) {
                b"\xff{{".to_vec()
            } else {
                good.clone()
            };
            let _ = s
                .put(id.key(Topic::Telemetry), body)
                .congestion_control(CongestionControl::Drop)
                .wait();
            sent += 1;
            let due = Duration::from_secs_f64(sent as f64 / hz);
            if let Some(wait) = due.checked_sub(t0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        sent
    })
}

/// Per-vehicle state of the probe.
#[derive(Default)]
struct Watch {
    scorer: Scorer,
    state: Option<MissionState>,
    rows_done: usize,
    accepted: bool,
    started: bool,
    finished: bool,
    killed: bool,
    flew_first_row: bool,
    mission: Option<Mission>,
    /// When it was started, and the station's rate readings since 5 s
    /// after (the window full of flight).
    started_at: Option<Instant>,
    rates: Vec<f64>,
}

/// Flies the fleet; one line per vehicle and the summary.
pub fn fly_fleet(o: &FleetOptions) -> anyhow::Result<(Vec<FleetVehicle>, FleetSummary)> {
    if o.vehicles == 0 || o.vehicles > rowpilot_gcs::planner::MAX_VEHICLES {
        bail!(
            "--fleet must be 1 to {}, got {}",
            rowpilot_gcs::planner::MAX_VEHICLES,
            o.vehicles
        );
    }
    let dir = tempfile::tempdir()?;
    let scenario_path =
        fleet_scenario(dir.path(), o.vehicles * o.rows_per_vehicle, o.row_length_m)?;
    let scenario = Scenario::from_file(&scenario_path)?;
    let true_rows = scenario.true_plant().rows;
    let db = dir.path().join("gcs.db");
    {
        let mut store = Store::open(&db)?;
        crate::demo::seed_users(&mut store)?;
        store.create_plant(
            "Fleet plant (surveyed map)",
            &PlantContent {
                origin: scenario.plant.origin.geo_point(),
                rows: scenario.map_plant().rows,
            },
            "seeded by sitl-bench --fleet from the scenario's map plant",
            "sitl-bench",
        )?;
    }
    let router_ep = format!("tcp/127.0.0.1:{}", free_tcp());
    let http: std::net::SocketAddr = format!("127.0.0.1:{}", free_tcp()).parse()?;
    let ground = start_ground(o, &router_ep, &db, http, dir.path())?;
    let api = Api::login(format!("http://{http}"))?;

    // One mission, the rows split between the vehicles.
    let params = json!({
        "camera": crate::demo::plan_camera(&scenario),
        "height_m": 12.0, "speed_m_s": 3.0, "run_in_m": 10.0, "run_out_m": 5.0,
        "end_action": "rtl", "vehicles": o.vehicles,
    });
    let stored = api.post(
        "/api/missions",
        json!({"plant_id": 1, "name": "Fleet rows", "params": params}),
    )?;
    let mission_id = stored["id"].as_i64().context("the stored mission's id")?;
    let sorties = stored["plan"]["plan"]["sorties"]
        .as_array()
        .context("the plan's sorties")?
        .clone();
    // The (1-based) sortie of each vehicle: one each here, the rows being
    // few enough for one battery.
    let sortie_of = |v: usize| {
        sorties
            .iter()
            .position(|s| s["vehicle"].as_u64() == Some(v as u64))
            .map(|i| i + 1)
    };

    // The probe: what every vehicle and SITL says, through the router.
    let probe = rowpilot_bus::open(&BusConfig {
        mode: BusMode::Client,
        ..BusConfig::peer(&[], &[&router_ep])
    })?;
    let sub = |k: String| {
        probe
            .declare_subscriber(k)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
    };
    let progress = sub(Topic::Progress.all_vehicles())?;
    let events = sub(Topic::Event.all_vehicles())?;
    let proposals = sub(Topic::Proposal.all_vehicles())?;
    let telemetry = sub(Topic::Telemetry.all_vehicles())?;
    let truth = sub(SIM_TRUTH_ALL.to_string())?;

    let stop = Arc::new(AtomicBool::new(false));
    let browser = browser(&api, stop.clone())?;
    let ids: Vec<VehicleId> = (1..=o.vehicles)
        .map(|k| VehicleId::new(format!("uav-{k:02}")))
        .collect::<Result<_, _>>()?;
    let mut fleet: HashMap<String, Vehicle> = HashMap::new();
    for (k, id) in ids.iter().enumerate() {
        let v = Vehicle::start_on(
            &scenario_path,
            o.speed,
            k < o.with_camera,
            id.clone(),
            None,
            FramePacing::Drop,
            &VehicleBus::Router(router_ep.clone()),
        );
        fleet.insert(id.to_string(), v);
    }
    let flooder = o.flood.then(|| {
        flood(
            router_ep.clone(),
            100.0 * TELEMETRY_HZ * o.speed,
            stop.clone(),
        )
    });
    let mut watch: HashMap<String, Watch> = ids
        .iter()
        .map(|id| (id.to_string(), Watch::default()))
        .collect();
    let t0 = Instant::now();
    let (cpu0_station, cpu0_router) = ground.cpu();
    let mut last_send = Instant::now() - Duration::from_secs(10);
    let mut reports = Vec::new();
    let vehicle_of = |key: &str| Topic::parse_key(key).map(|(v, _)| v.to_string());
    let result = (|| -> anyhow::Result<()> {
        loop {
            if t0.elapsed() > o.timeout {
                let states: Vec<String> = watch
                    .iter()
                    .map(|(v, w)| format!("{v}: {:?}", w.state))
                    .collect();
                bail!(
                    "the fleet did not finish within {:?}: {states:?}",
                    o.timeout
                );
            }
            // Send and start, again every 3 s until each vehicle answers.
            if last_send.elapsed() > Duration::from_secs(3) {
                last_send = Instant::now();
                let alive: Vec<String> = api
                    .get("/api/vehicles")?
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .filter(|v| v["alive"] == true)
                            .filter_map(|v| v["id"].as_str().map(String::from))
                            .collect()
                    })
                    .unwrap_or_default();
                let links = api.get("/api/vehicles/links")?;
                for (k, id) in ids.iter().enumerate() {
                    let w = watch.get_mut(id.as_str()).expect("watched");
                    let flying = w
                        .started_at
                        .is_some_and(|t| t.elapsed() > Duration::from_secs(5));
                    if flying && !w.finished && !w.killed {
                        let hz = links.as_array().and_then(|a| {
                            a.iter()
                                .find(|l| l["vehicle"] == id.as_str())
                                .and_then(|l| l["telemetry_hz"].as_f64())
                        });
                        w.rates.extend(hz);
                    }
                    if w.killed || !alive.contains(&id.to_string()) {
                        continue;
                    }
                    let path = format!("/api/vehicles/{id}");
                    if !w.accepted {
                        let sortie = sortie_of(k + 1).context("a vehicle without a sortie")?;
                        api.post(
                            &format!("{path}/mission"),
                            json!({"mission_id": mission_id, "sortie": sortie}),
                        )?;
                        let s = &sorties[sortie - 1]["mission"];
                        w.mission = Some(serde_json::from_value(s.clone())?);
                    } else if !w.started {
                        api.post(&format!("{path}/command"), json!({"command": "start"}))?;
                    }
                }
            }
            while let Ok(Some(s)) = events.try_recv() {
                let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                    continue;
                };
                let Ok(e) = protocol::decode::<protocol::Event>(&s.payload().to_bytes()) else {
                    continue;
                };
                let Some(w) = watch.get_mut(&v) else { continue };
                match e.kind {
                    EventKind::MissionAccepted => w.accepted = true,
                    EventKind::CommandAccepted => {
                        w.started = true;
                        w.started_at.get_or_insert_with(Instant::now);
                    }
                    _ => {}
                }
            }
            while let Ok(Some(s)) = proposals.try_recv() {
                if let Ok(p) = protocol::decode::<Proposal>(&s.payload().to_bytes()) {
                    if p.needs_approval {
                        approve(&api, &p)?;
                    }
                }
            }
            while let Ok(Some(s)) = progress.try_recv() {
                let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                    continue;
                };
                let Ok(p) = protocol::decode::<Progress>(&s.payload().to_bytes()) else {
                    continue;
                };
                let Some(w) = watch.get_mut(&v) else { continue };
                w.scorer.progress(&p);
                w.state = Some(p.state);
                w.rows_done = p.rows_done;
                w.flew_first_row |= p.rows_done >= 1;
                if w.started
                    && matches!(
                        p.state,
                        MissionState::Returning | MissionState::Landing | MissionState::Done
                    )
                {
                    w.finished = true;
                }
            }
            while let Ok(Some(s)) = telemetry.try_recv() {
                let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                    continue;
                };
                let Some(w) = watch.get_mut(&v) else { continue };
                if let Ok(t) = protocol::decode::<Telemetry>(&s.payload().to_bytes()) {
                    w.scorer.telemetry(&t);
                }
            }
            while let Ok(Some(s)) = truth.try_recv() {
                let key = s.key_expr().as_str();
                let Some(v) = key.rsplit('/').next() else {
                    continue;
                };
                let Some(w) = watch.get_mut(v) else { continue };
                let Ok(t) = protocol::decode::<Truth>(&s.payload().to_bytes()) else {
                    continue;
                };
                let Some(m) = &w.mission else { continue };
                let planned = |i: usize| -> Option<&Row> {
                    let id = &m.rows.get(i)?.row.id;
                    true_rows.iter().find(|r| &r.id == id)
                };
                w.scorer.truth(&t, planned);
            }
            if let Some(k) = o.kill {
                let id = ids
                    .get(k.wrapping_sub(1))
                    .context("--fleet-kill: no such vehicle")?;
                let w = watch.get_mut(id.as_str()).expect("watched");
                if w.flew_first_row && !w.killed {
                    w.killed = true;
                    if let Some(v) = fleet.remove(id.as_str()) {
                        // Its threads end; its sessions close: gone.
                        let _ = v.stop();
                    }
                }
            }
            if watch.values().all(|w| w.finished || w.killed) {
                return Ok(());
            }
            for (id, v) in &fleet {
                if v.finished() {
                    bail!("vehicle {id} stopped by itself");
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    })();
    let wall_s = t0.elapsed().as_secs_f64();
    let (cpu1_station, cpu1_router) = ground.cpu();
    // What the station received, read before anything is stopped.
    let links = api.get("/api/vehicles/links");
    let live = api.get("/api/live/stats");
    stop.store(true, Ordering::Relaxed);
    let flood_sent = flooder.map(|f| f.join().unwrap_or(0)).unwrap_or(0);
    let _browser_messages = browser.join().unwrap_or(0);
    for id in &ids {
        reports.push(match fleet.remove(id.as_str()) {
            Some(v) => v.stop_with_report(),
            None => Err(anyhow::anyhow!("killed")),
        });
    }
    result?;
    let links = links?;
    let live = live?;
    drop(ground);

    let link = |v: &str| -> Value {
        links
            .as_array()
            .and_then(|a| a.iter().find(|l| l["vehicle"] == v).cloned())
            .unwrap_or(Value::Null)
    };
    let u = |v: &Value| v.as_u64().unwrap_or(0);
    let mut lines = Vec::new();
    for (k, id) in ids.iter().enumerate() {
        let w = watch.remove(id.as_str()).expect("watched");
        let l = link(id.as_str());
        let (received, lost) = (u(&l["telemetry"]["received"]), u(&l["telemetry"]["lost"]));
        let rtf = reports
            .get(k)
            .and_then(|r| r.as_ref().ok())
            .and_then(|r| r.real_time_factor)
            .unwrap_or(o.speed);
        let sc = w.scorer.finish();
        lines.push(FleetVehicle {
            vehicle: id.to_string(),
            camera: k < o.with_camera,
            killed: w.killed,
            rows_planned: w.mission.as_ref().map_or(0, |m| m.rows.len()),
            rows_flown: w.rows_done,
            finished: w.finished,
            xtrack_rms_m: sc.xtrack_rms_m,
            xtrack_p95_m: sc.xtrack_p95_m,
            neighbour_rows: sc.neighbour_rows,
            telemetry_sent: received + lost,
            telemetry_received: received,
            telemetry_lost: lost,
            telemetry_delivered: received as f64 / (received + lost).max(1) as f64,
            telemetry_hz_min: w.rates.iter().copied().fold(f64::NAN, f64::min),
            telemetry_hz_max: w.rates.iter().copied().fold(f64::NAN, f64::max),
            telemetry_hz_sent: TELEMETRY_HZ * rtf,
            worst_gap_s: l["worst_gap_s"].as_f64().unwrap_or(f64::NAN),
            events_received: u(&l["events"]["received"]),
            events_lost: u(&l["events"]["lost"]),
            over_budget: u(&l["over_budget"]),
            bytes: u(&l["bytes"]),
        });
    }
    let calm: Vec<&FleetVehicle> = lines.iter().filter(|l| !l.killed).collect();
    let flood_link = link("flood");
    let bytes: u64 = links
        .as_array()
        .map(|a| a.iter().map(|l| u(&l["bytes"])).sum())
        .unwrap_or(0);
    let cpu = |a: Option<f64>, b: Option<f64>| Some(b? - a?);
    let station_cpu_s = cpu(cpu0_station, cpu1_station);
    let rtf = reports
        .iter()
        .filter_map(|r| r.as_ref().ok().and_then(|r| r.real_time_factor))
        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))));
    let summary = FleetSummary {
        summary: true,
        vehicles: o.vehicles,
        with_camera: o.with_camera.min(o.vehicles),
        speed: o.speed,
        finished: calm
            .iter()
            .filter(|l| l.finished && l.rows_flown == l.rows_planned)
            .count(),
        wall_s,
        processes: o.gcs_bin.is_some(),
        station_cpu_s,
        router_cpu_s: cpu(cpu0_router, cpu1_router),
        station_cpu_pct_per_vehicle: station_cpu_s.map(|c| 100.0 * c / wall_s / o.vehicles as f64),
        station_bytes_per_s: bytes as f64 / wall_s,
        worst_delivered: calm
            .iter()
            .map(|l| l.telemetry_delivered)
            .fold(1.0, f64::min),
        worst_gap_s: calm.iter().map(|l| l.worst_gap_s).fold(0.0, f64::max),
        events_lost: calm.iter().map(|l| l.events_lost).sum(),
        fanout_p50_ms: live["json"]["p50_ms"].as_f64().unwrap_or(f64::NAN),
        fanout_p99_ms: live["json"]["p99_ms"].as_f64().unwrap_or(f64::NAN),
        fanout_max_ms: live["json"]["max_ms"].as_f64().unwrap_or(f64::NAN),
        flood_sent,
        flood_dropped: u(&flood_link["over_budget"]) + u(&flood_link["refused"]),
        min_real_time_factor: rtf,
    };
    Ok((lines, summary))
}

/// Approves proposal `p` at the station, as the operator.
fn approve(api: &Api, p: &Proposal) -> anyhow::Result<()> {
    // The station stores it as it arrives; find its row.
    for _ in 0..50 {
        let pending = api.get("/api/proposals?status=pending")?;
        if let Some(row) = pending
            .as_array()
            .and_then(|a| a.iter().find(|r| r["proposal_id"] == p.id.as_str()))
        {
            let id = row["id"].as_i64().context("a proposal row id")?;
            api.post(
                &format!("/api/proposals/{id}/decision"),
                json!({"approved": true, "comment": "fleet bench"}),
            )?;
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!("proposal {} never reached the station", p.id)
}
