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

mod api;
mod flood;
mod ground;
mod probe;
mod report;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rowpilot_core::protocol::VehicleId;
use rowpilot_gcs::store::{PlantContent, Store};
use rowpilot_sim::feed::FramePacing;
use rowpilot_sim::scenario::Scenario;
use serde_json::json;

use crate::sitl::{example_scenario, free_tcp, Vehicle, VehicleBus};
use api::{browser, Api};
use flood::flood;
use ground::start_ground;
use probe::Probe;
use report::{report, Readings};

pub use report::{FleetSummary, FleetVehicle};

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

    let ids: Vec<VehicleId> = (1..=o.vehicles)
        .map(|k| VehicleId::new(format!("uav-{k:02}")))
        .collect::<Result<_, _>>()?;
    // The probe: what every vehicle and SITL says, through the router.
    let mut probe = Probe::open(&router_ep, &ids)?;

    let stop = Arc::new(AtomicBool::new(false));
    let browser = browser(&api, stop.clone())?;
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
    let t0 = Instant::now();
    let (cpu0_station, cpu0_router) = ground.cpu();
    let mut last_send = Instant::now() - Duration::from_secs(10);
    let mut reports = Vec::new();
    let result = (|| -> anyhow::Result<()> {
        loop {
            if t0.elapsed() > o.timeout {
                let states: Vec<String> = probe
                    .watch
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
                    let w = probe.watch.get_mut(id.as_str()).expect("watched");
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
            probe.take_in(&api, &true_rows)?;
            if let Some(k) = o.kill {
                let id = ids
                    .get(k.wrapping_sub(1))
                    .context("--fleet-kill: no such vehicle")?;
                let w = probe.watch.get_mut(id.as_str()).expect("watched");
                if w.flew_first_row && !w.killed {
                    w.killed = true;
                    if let Some(v) = fleet.remove(id.as_str()) {
                        // Its threads end; its sessions close: gone.
                        let _ = v.stop();
                    }
                }
            }
            if probe.watch.values().all(|w| w.finished || w.killed) {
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
    let cpu = |a: Option<f64>, b: Option<f64>| Some(b? - a?);

    Ok(report(
        o,
        &ids,
        probe.watch,
        Readings {
            links,
            live,
            reports,
            wall_s,
            station_cpu_s: cpu(cpu0_station, cpu1_station),
            router_cpu_s: cpu(cpu0_router, cpu1_router),
            flood_sent,
        },
    ))
}
