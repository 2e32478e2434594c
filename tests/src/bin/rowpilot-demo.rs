//! `rowpilot-demo`: the SITL flying the example plant, an agent on it, and
//! the ground station with the browser UI, seeded and ready; Ctrl-C stops
//! everything. See [`rowpilot_e2e::demo`].

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::Parser;
use rowpilot_e2e::demo::{run_demo, DemoOptions, OPERATOR, VIEWER};

#[derive(Debug, Parser)]
#[command(
    name = "rowpilot-demo",
    about = "SITL + agent + ground station with the web UI, seeded with the example plant and a mission"
)]
struct Args {
    /// Scenario file (default: sim/scenarios/example.toml).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Sim speed factor, (0, 100].
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// A fresh database file to seed (default: a temporary one).
    #[arg(long)]
    db: Option<PathBuf>,
    /// Address of the ground station (port 0 picks a free one); the
    /// environment's ROWPILOT_DEMO_LISTEN overrides it.
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// A built web UI to serve as it is (default: web/dist, built with
    /// npm from web/ when missing or older than its sources).
    #[arg(long)]
    web: Option<PathBuf>,
    /// The vehicle's id on Zenoh.
    #[arg(long, default_value = "sitl")]
    vehicle: String,
    /// More vehicles beside it, camera off, named <vehicle>-2, -3, ...:
    /// the station is then their Zenoh router (a fleet).
    #[arg(long, default_value_t = 0)]
    extra_vehicles: usize,
}

fn main() -> ExitCode {
    let a = Args::parse();
    let mut o = DemoOptions::new();
    if let Some(s) = a.scenario {
        o.scenario = s;
    }
    o.web_dist = a.web;
    o.speed = a.speed;
    o.db = a.db;
    // Tests run the README's command as written, on a free port.
    o.listen = match std::env::var("ROWPILOT_DEMO_LISTEN") {
        Ok(l) => match l.parse() {
            Ok(a) => a,
            Err(e) => {
                eprintln!("rowpilot-demo: ROWPILOT_DEMO_LISTEN={l:?}: {e}");
                return ExitCode::FAILURE;
            }
        },
        Err(_) => a.listen,
    };
    o.vehicle = a.vehicle;
    o.extra_vehicles = a.extra_vehicles;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed)) {
            eprintln!("rowpilot-demo: cannot catch Ctrl-C: {e}");
            return ExitCode::FAILURE;
        }
    }
    let r = run_demo(&o, &stop, |addr| {
        println!(
            "rowpilot-demo: open http://{addr}  (login: {} / {}; viewer: {} / {})",
            OPERATOR.0, OPERATOR.1, VIEWER.0, VIEWER.1
        );
        println!(
            "{}",
            serde_json::json!({"url": format!("http://{addr}"), "user": OPERATOR.0, "password": OPERATOR.1,
                               "viewer": VIEWER.0, "viewer_password": VIEWER.1})
        );
        println!(
            "rowpilot-demo: in Fly, send the mission to vehicle {}, then Start; Ctrl-C stops",
            o.vehicle
        );
    });
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rowpilot-demo: {e:#}");
            ExitCode::FAILURE
        }
    }
}
