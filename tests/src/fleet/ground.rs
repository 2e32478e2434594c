//! The fleet's ground: the Zenoh router and the real ground station
//! (`rowpilot-gcs`), in this process or as processes of their own whose
//! CPU time is read from `/proc`.

use std::path::Path;
use std::process::{Child, Command, Stdio};

use anyhow::Context;
use rowpilot_bus::zenoh::Session;
use rowpilot_bus::{BusConfig, BusMode};

use super::FleetOptions;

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
pub(super) enum Ground {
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
    pub(super) fn cpu(&self) -> (Option<f64>, Option<f64>) {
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
pub(super) fn start_ground(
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
