//! The demo (issue 7): everything a newcomer needs to see RowPilot work, in
//! one process.
//!
//! It owns the composition: a [`Vehicle`] (the SITL on the example scenario
//! and an agent, on their own threads, over real MAVLink/UDP and Zenoh),
//! and the ground station (`rowpilot_gcs::start`) on a fresh SQLite file
//! seeded with an operator and a viewer, the scenario's MAP plant (the
//! plant as the survey drew it, off by the scenario's map error) and a
//! mission planned on it. The browser UI is built from `web/` when its
//! build is missing or older than its sources. Nothing here is simulated
//! that the real parts do: the operator sends and starts the mission, and
//! decides the proposals, in the browser.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime};

use anyhow::{bail, Context};
use rowpilot_core::protocol::VehicleId;
use rowpilot_gcs::store::{PlantContent, Store};
use rowpilot_sim::scenario::Scenario;
use serde_json::json;

use crate::sitl::{example_scenario, Vehicle, VehicleBus};
use rowpilot_sim::feed::FramePacing;

/// The seeded logins: shown by the demo, fixed so that a newcomer can
/// type them (the server binds to loopback only).
pub const OPERATOR: (&str, &str) = ("operator", "rowpilot-demo");
pub const VIEWER: (&str, &str) = ("viewer", "rowpilot-view");

/// What `rowpilot-demo` runs with.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub scenario: PathBuf,
    /// Sim speed factor.
    pub speed: f64,
    /// The database file; it must not exist yet (the demo seeds a fresh
    /// one). `None`: a file in a temporary directory removed at the end.
    pub db: Option<PathBuf>,
    pub listen: SocketAddr,
    /// The web UI's sources (`web/`), built into `web/dist` when that is
    /// missing or older than them...
    pub web: PathBuf,
    /// ...unless built files to serve as they are are given.
    pub web_dist: Option<PathBuf>,
    pub vehicle: String,
    /// Vehicles beside it (camera off), `<vehicle>-2`, `-3`, ...; with any,
    /// the station's Zenoh session is the fleet's router.
    pub extra_vehicles: usize,
}

/// Most vehicles the demo flies beside the first.
pub const MAX_EXTRA_VEHICLES: usize = 15;

impl DemoOptions {
    pub fn new() -> Self {
        Self {
            scenario: example_scenario(),
            speed: 1.0,
            db: None,
            listen: "127.0.0.1:8080".parse().unwrap(),
            web: repo_dir().join("web"),
            web_dist: None,
            vehicle: "sitl".into(),
            extra_vehicles: 0,
        }
    }
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self::new()
    }
}

/// The checkout this crate was built from.
pub fn repo_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The latest modification time under `dir` (recursively), skipping
/// `node_modules` and `dist`.
fn newest(dir: &Path) -> Option<SystemTime> {
    let mut best = None;
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let name = e.file_name();
        if name == "node_modules" || name == "dist" || name == "test-results" {
            continue;
        }
        let t = if e.file_type().ok()?.is_dir() {
            newest(&e.path())
        } else {
            e.metadata().ok()?.modified().ok()
        };
        best = best.max(t);
    }
    best
}

/// Builds `web/dist` with npm when it is missing or older than `web/`'s
/// sources; the directory to serve.
pub fn build_web(web: &Path) -> anyhow::Result<PathBuf> {
    let dist = web.join("dist");
    let built = dist
        .join("index.html")
        .metadata()
        .and_then(|m| m.modified())
        .ok();
    if built.is_some() && built >= newest(web) {
        return Ok(dist);
    }
    let npm = |args: &[&str]| -> anyhow::Result<()> {
        eprintln!(
            "rowpilot-demo: npm {} (in {})",
            args.join(" "),
            web.display()
        );
        let st = Command::new("npm")
            .args(args)
            .current_dir(web)
            .status()
            .context(
                "running npm to build the web UI (install Node.js and npm, e.g. `apt-get install nodejs npm`, \
                 or pass --no-web-build with a built web/dist)",
            )?;
        if !st.success() {
            bail!("npm {} failed ({st})", args.join(" "));
        }
        Ok(())
    };
    if !web.join("node_modules").is_dir() {
        npm(&["ci", "--no-audit", "--no-fund"])?;
    }
    npm(&["run", "build"])?;
    Ok(dist)
}

/// The camera of the scenario as the planner describes cameras (square
/// pixels; the pitch is a nominal 3 um, only the ratios matter).
pub fn plan_camera(s: &Scenario) -> serde_json::Value {
    let cam = s.camera();
    let pitch_mm = 0.003;
    json!({
        "sensor_width_mm": cam.width as f64 * pitch_mm,
        "focal_mm": cam.focal_px * pitch_mm,
        "width_px": cam.width,
        "height_px": cam.height,
    })
}

/// Seeds a fresh store: the two users, the scenario's map plant, and a
/// mission over it at 12 m and 3 m/s (what the closed-loop tests fly).
/// Returns the mission's id.
pub fn seed(store: &mut Store, scenario: &Scenario) -> anyhow::Result<i64> {
    seed_users(store)?;
    let plant = scenario.map_plant();
    let content = PlantContent {
        origin: scenario.plant.origin.geo_point(),
        rows: plant.rows,
    };
    let v = store.create_plant(
        "Example plant (surveyed map)",
        &content,
        "seeded by rowpilot-demo from the scenario's map plant",
        "rowpilot-demo",
    )?;
    let params = serde_json::from_value(json!({
        "camera": plan_camera(scenario),
        "height_m": 12.0,
        "speed_m_s": 3.0,
        "run_in_m": 10.0,
        "run_out_m": 5.0,
        "end_action": "rtl",
    }))
    .context("the demo's plan parameters")?;
    rowpilot_gcs::http::missions::store_planned_mission(
        store,
        &v,
        &params,
        "Example rows",
        "rowpilot-demo",
    )
    .map_err(|e| anyhow::anyhow!("planning the demo mission: {}", e.error))
}

/// Adds the two seeded logins, [`OPERATOR`] and [`VIEWER`].
pub fn seed_users(store: &mut Store) -> anyhow::Result<()> {
    for (name, pw, role) in [
        (OPERATOR.0, OPERATOR.1, "operator"),
        (VIEWER.0, VIEWER.1, "viewer"),
    ] {
        store.add_user(name, role, &rowpilot_gcs::auth::hash_password(pw))?;
    }
    Ok(())
}

/// Runs the demo until `stop` is set (Ctrl-C in `rowpilot-demo`), or until
/// the vehicle's threads end by themselves (an error).
/// `ready` gets the server's address once everything listens.
pub fn run_demo(
    o: &DemoOptions,
    stop: &AtomicBool,
    ready: impl FnOnce(SocketAddr),
) -> anyhow::Result<()> {
    if !(o.speed > 0.0 && o.speed <= 100.0) {
        bail!("--speed must be in (0, 100], got {}", o.speed);
    }
    let id = VehicleId::new(&o.vehicle).map_err(|e| anyhow::anyhow!("--vehicle: {e}"))?;
    if o.extra_vehicles > MAX_EXTRA_VEHICLES {
        bail!(
            "--extra-vehicles must be at most {MAX_EXTRA_VEHICLES}, got {}",
            o.extra_vehicles
        );
    }
    let extra_ids = (2..=o.extra_vehicles + 1)
        .map(|k| VehicleId::new(format!("{}-{k}", o.vehicle)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("--vehicle with --extra-vehicles: {e}"))?;
    let scenario = Scenario::from_file(&o.scenario)
        .with_context(|| format!("scenario {}", o.scenario.display()))?;
    let tmp;
    let db = match &o.db {
        Some(p) => {
            if p.exists() {
                bail!(
                    "--db {}: the file exists; the demo seeds a fresh database (remove it, or pick another path)",
                    p.display()
                );
            }
            p.clone()
        }
        None => {
            tmp = tempfile::tempdir().context("a temporary directory for the database")?;
            tmp.path().join("demo.db")
        }
    };
    let web = match &o.web_dist {
        Some(d) if d.join("index.html").is_file() => d.clone(),
        Some(d) => bail!(
            "--web {}: no index.html there (a built web UI)",
            d.display()
        ),
        None => build_web(&o.web)?,
    };
    {
        let mut store = rowpilot_gcs::open_store(&db)?;
        seed(&mut store, &scenario)?;
    }

    // One vehicle: the station a peer of its SITL. A fleet: the station
    // the router every vehicle connects to, as on a site.
    let router = (!extra_ids.is_empty()).then(|| {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port());
        port.map(|p| format!("tcp/127.0.0.1:{p}"))
    });
    let router = router.transpose().context("a port for the router")?;
    let bus = match &router {
        Some(r) => VehicleBus::Router(r.clone()),
        None => VehicleBus::Direct,
    };
    let start = |id: VehicleId, camera: bool| {
        Vehicle::start_on(
            &o.scenario,
            o.speed,
            camera,
            id,
            None,
            FramePacing::Drop,
            &bus,
        )
    };
    // A client opens only once its router answers: with the station as
    // the router, the vehicles start after it.
    let mut vehicles: Vec<Vehicle> = Vec::new();
    let zenoh = match &router {
        Some(r) => rowpilot_bus::BusConfig {
            mode: rowpilot_bus::BusMode::Router,
            ..rowpilot_bus::BusConfig::peer(&[r], &[])
        },
        None => {
            vehicles.push(start(id.clone(), true));
            rowpilot_bus::BusConfig::peer(&["tcp/127.0.0.1:0"], &[&vehicles[0].endpoint])
        }
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("the ground station's runtime")?;
    let served = rt.block_on(async {
        let config = rowpilot_gcs::Config {
            db: db.clone(),
            listen: o.listen,
            web: Some(web),
            zenoh: Some(zenoh),
        };
        let running = rowpilot_gcs::start(config).await?;
        if router.is_some() {
            vehicles.push(start(id, true));
            vehicles.extend(extra_ids.into_iter().map(|id| start(id, false)));
        }
        ready(running.addr);
        let any_stopped = || vehicles.iter().any(|v| v.finished());
        while !stop.load(Ordering::Relaxed) && !any_stopped() && !running.task.is_finished() {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        if running.task.is_finished() && !stop.load(Ordering::Relaxed) {
            running.task.await??;
            bail!("the ground station stopped");
        }
        running.task.abort();
        anyhow::Ok(())
    });
    rt.shutdown_timeout(Duration::from_secs(2));
    let stopped: Vec<anyhow::Result<()>> = vehicles.into_iter().map(|v| v.stop()).collect();
    served?;
    stopped.into_iter().collect()
}
