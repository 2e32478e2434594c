//! `rowpilot-gcs`: the command line over the library's [`rowpilot_gcs::run`].

use std::io::Read;
use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use rowpilot_gcs::auth::{self, Role};

#[derive(Parser)]
#[command(name = "rowpilot-gcs", version, about = "RowPilot ground station")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Serve the HTTP API (and the web UI).
    Serve {
        /// SQLite file; default <data dir>/rowpilot/gcs.db.
        #[arg(long)]
        db: Option<PathBuf>,
        #[arg(long, default_value = "127.0.0.1:8080")]
        listen: SocketAddr,
        /// Built web UI to serve at / (skipped when absent).
        #[arg(long, default_value = "web/dist")]
        web: PathBuf,
        /// Zenoh endpoint to connect to (an agent's or SITL's peer, or a
        /// zenohd router); repeatable. Default tcp/127.0.0.1:7447.
        #[arg(long)]
        zenoh_connect: Vec<String>,
        /// Zenoh endpoint to listen on; repeatable. Default tcp/127.0.0.1:0.
        #[arg(long)]
        zenoh_listen: Vec<String>,
        /// Join the Zenoh network as a client of the routers at
        /// --zenoh-connect instead of as a peer.
        #[arg(long, conflicts_with = "zenoh_router")]
        zenoh_client: bool,
        /// Be the fleet's Zenoh router: vehicles connect to --zenoh-listen
        /// as clients (or peers), other routers to it or it to them.
        #[arg(long)]
        zenoh_router: bool,
        /// No Zenoh session: plan, store and decide only.
        #[arg(long, conflicts_with_all = ["zenoh_connect", "zenoh_listen", "zenoh_client", "zenoh_router"])]
        no_zenoh: bool,
        /// An origin besides the server's own allowed to send changes (a UI
        /// served elsewhere), as browsers write it: https://ui.example.org.
        /// Repeatable.
        #[arg(long)]
        allow_origin: Vec<String>,
        /// Most open HTTP connections (kept below the open-file limit).
        #[arg(long, default_value_t = 512)]
        max_connections: usize,
        /// Most open HTTP connections from one client address.
        #[arg(long, default_value_t = 128)]
        max_connections_per_client: usize,
        /// Station file (TOML): the map's tile source ([imagery]), its home
        /// view ([map]) and the Zenoh session ([zenoh], as the agent's, with
        /// [zenoh.auth]; the --zenoh-* flags override its lists); see
        /// docs/gcs.md. None: no tile source, an open Zenoh peer.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Run only a Zenoh router (a site server between the vehicles and the
    /// office's station): no HTTP, no database.
    Router {
        /// Endpoint to route on, tcp/<host>:<port>; repeatable.
        #[arg(long)]
        listen: Vec<String>,
        /// Another router to link to (the office's); repeatable.
        #[arg(long)]
        connect: Vec<String>,
        /// Station file whose [zenoh] table (with [zenoh.auth]) to use; the
        /// flags override its lists.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Manage users.
    User {
        #[command(subcommand)]
        cmd: UserCmd,
    },
    /// Print the API's OpenAPI document (what /api/openapi.json serves),
    /// from which the web UI's types are generated.
    Openapi,
}

#[derive(Subcommand)]
enum UserCmd {
    /// Add a user; the password comes from --password or standard input.
    Add {
        name: String,
        /// viewer, operator or admin.
        #[arg(long)]
        role: String,
        #[arg(long, conflicts_with = "password_stdin")]
        password: Option<String>,
        /// Read the password from standard input (the default without
        /// --password).
        #[arg(long)]
        password_stdin: bool,
        #[arg(long)]
        db: Option<PathBuf>,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    rowpilot_gcs::init_logging();
    match cli.cmd {
        Cmd::Openapi => {
            let doc = rowpilot_gcs::http::openapi_document();
            println!("{}", serde_json::to_string_pretty(&doc)?);
            Ok(())
        }
        Cmd::Serve {
            db,
            listen,
            web,
            zenoh_connect,
            zenoh_listen,
            zenoh_client,
            zenoh_router,
            no_zenoh,
            allow_origin,
            max_connections,
            max_connections_per_client,
            config: station,
        } => {
            let station = match station {
                Some(p) => rowpilot_gcs::imagery::StationFile::load(&p)?,
                None => Default::default(),
            };
            for o in &allow_origin {
                if !(o.starts_with("http://") || o.starts_with("https://")) || o.ends_with('/') {
                    bail!("--allow-origin {o:?}: expected scheme://host[:port], as a browser sends it");
                }
            }
            let limits = rowpilot_gcs::Limits {
                allowed_origins: allow_origin,
                connections: rowpilot_gcs::serve::ConnLimits {
                    max_connections,
                    per_client: max_connections_per_client,
                    ..Default::default()
                },
                ..Default::default()
            };
            let zenoh = if no_zenoh {
                None
            } else {
                let default_connect = zenoh_connect.is_empty() && station.zenoh.is_none();
                let mut z = station.zenoh.clone().unwrap_or_default();
                if !zenoh_connect.is_empty() {
                    z.connect = zenoh_connect;
                }
                if zenoh_client {
                    z.mode = rowpilot_bus::BusMode::Client;
                    z.listen.clear();
                }
                if zenoh_router {
                    z.mode = rowpilot_bus::BusMode::Router;
                    if default_connect {
                        // A router does not look for a peer on 7447.
                        z.connect.clear();
                    }
                }
                if !zenoh_listen.is_empty() {
                    z.listen = zenoh_listen;
                }
                Some(z)
            };
            if let Some(z) = &zenoh {
                z.validate()?;
            }
            let config = rowpilot_gcs::Config {
                db: db.unwrap_or_else(rowpilot_gcs::default_db_path),
                listen,
                web: Some(web),
                zenoh,
            };
            tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
                .context("starting the async runtime")?
                .block_on(rowpilot_gcs::run_station(config, limits, station))
        }
        Cmd::Router {
            listen,
            connect,
            config,
        } => {
            let mut z = match config {
                Some(p) => rowpilot_gcs::read_zenoh_config(&p)?,
                // A router is told where to listen: no default port.
                None => rowpilot_bus::BusConfig {
                    listen: vec![],
                    connect: vec![],
                    ..Default::default()
                },
            };
            if !listen.is_empty() {
                z.listen = listen;
            }
            if !connect.is_empty() {
                z.connect = connect;
            }
            tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
                .context("starting the async runtime")?
                .block_on(rowpilot_gcs::run_router(z))
        }
        Cmd::User {
            cmd:
                UserCmd::Add {
                    name,
                    role,
                    password,
                    password_stdin: _,
                    db,
                },
        } => {
            let Some(role) = Role::parse(&role) else {
                bail!("--role {role:?}: expected viewer, operator or admin");
            };
            let password = match password {
                Some(p) => p,
                None => {
                    let mut s = String::new();
                    std::io::stdin()
                        .read_to_string(&mut s)
                        .context("reading the password from standard input")?;
                    s.lines().next().unwrap_or("").to_string()
                }
            };
            auth::check_new_user(&name, &password).map_err(anyhow::Error::msg)?;
            let path = db.unwrap_or_else(rowpilot_gcs::default_db_path);
            let mut store = rowpilot_gcs::open_store(&path)?;
            store
                .add_user(&name, role.as_str(), &auth::hash_password(&password))
                .with_context(|| format!("adding user {name:?}"))?;
            eprintln!(
                "user {name} ({}) added to {}",
                role.as_str(),
                path.display()
            );
            Ok(())
        }
    }
}
