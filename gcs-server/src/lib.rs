//! RowPilot ground station (`rowpilot-gcs`): the operator's side.
//!
//! [`run`] is the whole server; `main` only parses the command line. The
//! modules: [`store`] (the SQLite file and its migrations), [`plants`]
//! (GeoJSON/KML import, regular plants), [`planner`] (PV-row missions, pure
//! and deterministic), [`interchange`] (QGroundControl `.plan`, WPL 110,
//! KML/GeoJSON paths), [`auth`] (roles, passwords, tokens), [`api`] (the
//! HTTP routes and the WebSocket), [`imagery`] (map tiles: the configured
//! source and its cache, orthophotos), [`bridge`] (the Zenoh session to the
//! agents), [`links`] (what each vehicle's link delivers, and its budget)
//! and [`live`] (fan-out to browsers). [`run_router`] is the
//! station's Zenoh router alone, for a site server between the vehicles
//! and the office.

pub mod auth;
pub mod bridge;
pub mod guard;
pub mod http;
pub mod imagery;
pub mod interchange;
pub mod links;
pub mod live;
pub mod planner;
pub mod plants;
pub mod serve;
pub mod station;
pub mod store;
pub mod throttle;
pub mod work;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use axum::Router;

/// What `rowpilot-gcs serve` runs with.
#[derive(Debug, Clone)]
pub struct Config {
    pub db: PathBuf,
    pub listen: SocketAddr,
    /// The browser UI's built files, served at `/` when the directory exists.
    pub web: Option<PathBuf>,
    /// The Zenoh session to the agents; `None`: no bridge (the API still
    /// plans, stores and decides, but cannot send).
    pub zenoh: Option<rowpilot_bus::BusConfig>,
}

/// Bounds on what clients may make the server do: connections, time,
/// concurrent password checks. The defaults suit a ground station on a
/// field laptop; tests lower them to reach them quickly.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Concurrent password checks (argon2id takes 19 MiB each).
    pub password_checks: usize,
    pub login: throttle::LoginLimits,
    pub connections: serve::ConnLimits,
    /// Longest a request may take, body included (a client dribbling its
    /// body holds a connection no longer than this).
    pub request_timeout: std::time::Duration,
    /// Origins besides the server's own that may send changes (a UI
    /// served from another address), as browsers write them.
    pub allowed_origins: Vec<String>,
    /// What one vehicle may send a second before the rest is dropped.
    pub vehicle_budget: links::Budget,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            password_checks: 2,
            login: throttle::LoginLimits::default(),
            connections: serve::ConnLimits::default(),
            request_timeout: std::time::Duration::from_secs(60),
            allowed_origins: Vec::new(),
            vehicle_budget: links::Budget::default(),
        }
    }
}

/// The Zenoh session of a station file ([`station::StationFile`]): its
/// `[zenoh]` table, checked, or an error when it has none.
pub fn read_zenoh_config(path: &std::path::Path) -> anyhow::Result<rowpilot_bus::BusConfig> {
    station::StationFile::load(path)?
        .zenoh
        .with_context(|| format!("{}: no [zenoh] table", path.display()))
}

/// The default database file: `<data dir>/rowpilot/gcs.db`
/// (`$XDG_DATA_HOME`, else `~/.local/share`, on Linux).
pub fn default_db_path() -> PathBuf {
    dirs::data_dir()
        .unwrap_or_else(|| PathBuf::from("."))
        .join("rowpilot")
        .join("gcs.db")
}

/// Opens the store (creating its directory and running migrations).
pub fn open_store(path: &std::path::Path) -> anyhow::Result<store::Store> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the database directory {}", dir.display()))?;
    }
    store::Store::open(path).with_context(|| format!("opening the database {}", path.display()))
}

/// The whole application: the API, and the web UI: from `--web DIR` when
/// that exists (so a newer build can be served), else the copy embedded in
/// a release binary, else none.
pub fn app(config: &Config, state: http::AppState, imagery: Arc<imagery::Imagery>) -> Router {
    // Each request a span (method, path), its answer an event: seen with
    // RUST_LOG=tower_http=debug.
    let api = http::router(state.clone())
        .merge(imagery::router(state, imagery))
        .layer(tower_http::trace::TraceLayer::new_for_http());
    match config.web.as_ref().filter(|d| d.is_dir()) {
        Some(dir) => api.fallback_service(
            tower_http::services::ServeDir::new(dir)
                .fallback(tower_http::services::ServeFile::new(dir.join("index.html"))),
        ),
        #[cfg(embedded_web)]
        None => api.fallback(embedded::serve),
        #[cfg(not(embedded_web))]
        None => api,
    }
}

/// Logs to standard error through `tracing`: the station's warnings and
/// errors, and what `RUST_LOG` asks for (`RUST_LOG=debug`,
/// `RUST_LOG=tower_http=debug` for each request); by default warnings,
/// and the station's own information. The start-up lines ("listening on
/// ...") stay plain lines that scripts wait for.
pub fn init_logging() {
    rowpilot_bus::init_logging("warn,rowpilot_gcs=info");
}

/// Whether this binary carries the web UI (a release build made with
/// `web/dist` built).
pub const EMBEDS_WEB: bool = cfg!(embedded_web);

#[cfg(embedded_web)]
mod embedded {
    //! The web UI's built files inside the binary (build.rs decides).
    use axum::http::{header, StatusCode, Uri};
    use axum::response::{IntoResponse, Response};

    #[derive(rust_embed::Embed)]
    // Relative to this crate's directory.
    #[folder = "../web/dist"]
    struct WebDist;

    /// A file of the UI; client-side routes (no extension) get index.html.
    pub async fn serve(uri: Uri) -> Response {
        let path = uri.path().trim_start_matches('/');
        let file = WebDist::get(path).filter(|_| !path.is_empty()).or_else(|| {
            (!path.contains('.'))
                .then(|| WebDist::get("index.html"))
                .flatten()
        });
        match file {
            Some(f) => (
                [(header::CONTENT_TYPE, f.metadata.mimetype().to_string())],
                f.data.into_owned(),
            )
                .into_response(),
            None => (StatusCode::NOT_FOUND, "no such file in the web UI").into_response(),
        }
    }
}

/// A server bound and running: its address and its task.
pub struct Running {
    pub addr: SocketAddr,
    pub task: tokio::task::JoinHandle<std::io::Result<()>>,
}

/// Binds and starts serving in the background (port 0 picks a free one),
/// with the default [`Limits`].
pub async fn start(config: Config) -> anyhow::Result<Running> {
    start_with(config, Limits::default()).await
}

/// [`start`] with other limits.
pub async fn start_with(config: Config, limits: Limits) -> anyhow::Result<Running> {
    start_station(config, limits, imagery::StationFile::default()).await
}

/// [`start_with`] with a station file (`--config`: the map's tile source
/// and home view).
pub async fn start_station(
    config: Config,
    limits: Limits,
    station: imagery::StationFile,
) -> anyhow::Result<Running> {
    station.validate().map_err(anyhow::Error::msg)?;
    let store = open_store(&config.db)?;
    let imagery = Arc::new(
        imagery::Imagery::open(&config.db, &station).context("opening the imagery cache")?,
    );
    // Made before the first login, so that it costs that login no time.
    tokio::task::spawn_blocking(|| auth::dummy_hash().len())
        .await
        .context("making the dummy password hash")?;
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("binding {}", config.listen))?;
    let addr = listener.local_addr()?;
    let store = Arc::new(Mutex::new(store));
    let hub = live::Hub::default();
    let bridge = match &config.zenoh {
        Some(z) => Some(
            bridge::Bridge::start(
                z.clone(),
                store.clone(),
                hub.clone(),
                limits.vehicle_budget.clone(),
            )
            .await
            .context("starting the Zenoh bridge")?,
        ),
        None => None,
    };
    let app = app(
        &config,
        http::AppState {
            store,
            hub,
            bridge,
            work: work::Pools::new(limits.password_checks),
            throttle: Arc::new(throttle::Throttle::new(limits.login.clone())),
            logged_out: tokio::sync::broadcast::channel(256).0,
            guard: guard::Guard {
                request_timeout: limits.request_timeout,
                allowed_origins: limits.allowed_origins.clone().into(),
            },
        },
        imagery,
    );
    let task = tokio::spawn(async move {
        serve::serve(listener, app, limits.connections, async {
            let _ = tokio::signal::ctrl_c().await;
        })
        .await
    });
    Ok(Running { addr, task })
}

/// Runs the server until Ctrl-C.
pub async fn run(config: Config) -> anyhow::Result<()> {
    run_with(config, Limits::default()).await
}

/// [`run`] with other limits.
pub async fn run_with(config: Config, limits: Limits) -> anyhow::Result<()> {
    run_station(config, limits, imagery::StationFile::default()).await
}

/// [`run_with`] with a station file.
pub async fn run_station(
    config: Config,
    limits: Limits,
    station: imagery::StationFile,
) -> anyhow::Result<()> {
    if let Some(z) = &config.zenoh {
        // Open or authenticated, the operator should know which.
        eprintln!("rowpilot-gcs: {}", z.security_line());
    }
    let r = start_station(config, limits, station).await?;
    eprintln!("rowpilot-gcs: listening on http://{}", r.addr);
    r.task.await.context("server task")?.context("serving")?;
    Ok(())
}

/// Runs a Zenoh router with `config` (its mode set to router) until
/// Ctrl-C: no HTTP and no database, only routing between the vehicles,
/// stations and other routers that connect to it (docs/architecture.md,
/// "A fleet through routers").
pub async fn run_router(mut config: rowpilot_bus::BusConfig) -> anyhow::Result<()> {
    config.mode = rowpilot_bus::BusMode::Router;
    config.validate()?;
    eprintln!("rowpilot-gcs router: {}", config.security_line());
    let listen = config.listen.clone();
    let session = tokio::task::spawn_blocking(move || rowpilot_bus::open(&config))
        .await
        .context("opening the router")??;
    eprintln!("rowpilot-gcs router: routing on {listen:?}");
    tokio::signal::ctrl_c()
        .await
        .context("waiting for Ctrl-C")?;
    drop(session);
    Ok(())
}
