//! RowPilot bus: one way to open a Zenoh session and to move core's wire
//! types over it, shared by the agent, the SITL and the ground station.
//!
//! It owns the session configuration ([`BusConfig`]: peer on loopback with
//! multicast scouting off by default, client of a router, or a router
//! itself; open, or authenticated with Zenoh's user/password and access
//! control, [`BusAuth`]) and the
//! small typed layer over Zenoh: JSON payloads of [`rowpilot_core::protocol`]
//! in and out ([`put`], [`decode_sample`]), and raw frames with their
//! metadata in the attachment ([`put_frame`], [`frame_of`]). It exists as its
//! own crate because core does no I/O and agent, sim and gcs-server must not
//! depend on each other, yet all three must open sessions the same way.
//!
//! The API is synchronous (`zenoh::Wait`): the agent and the SITL run on
//! plain threads; the ground station may use the same session from async
//! code with `.await`.
//!
//! [`init_logging`] is here too: Zenoh reports its links (connected,
//! refused, closed) through `tracing`, so every process that opens a
//! session installs the same subscriber, or those reports are lost.

use std::path::{Path, PathBuf};

use rowpilot_core::protocol::{self, FrameMeta, Payload, ProtocolError, VehicleId, ROOT};
use serde::{Deserialize, Serialize};
use serde_json::json;
use thiserror::Error;
use zenoh::bytes::ZBytes;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

pub use zenoh;

/// Why the bus could not do what was asked.
#[derive(Debug, Error)]
pub enum BusError {
    #[error("zenoh.{field}: {what}")]
    Config { field: &'static str, what: String },
    #[error("opening the zenoh session: {0}")]
    Open(String),
    #[error("zenoh {op} on {key}: {what}")]
    Op {
        op: &'static str,
        key: String,
        what: String,
    },
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error("frame on {key}: {what}")]
    Frame { key: String, what: String },
}

/// How the session joins the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BusMode {
    /// Talk directly to the peers at `connect` (and accept them on
    /// `listen`): one machine, or a few on one network.
    #[default]
    Peer,
    /// Talk through the routers at `connect`: a vehicle of a fleet across
    /// networks (a client never listens, and never routes for others).
    /// Zenoh opens a client only once one of its routers answers: opening
    /// fails, naming them, when none does (a process supervisor starts
    /// the agent again), and once open it reconnects by itself.
    Client,
    /// Route for the clients and peers that connect on `listen`, and link
    /// to the routers at `connect`: the station of a fleet, or a site
    /// router that forwards a site's vehicles to the office's station.
    /// Zenoh's own router, the same as zenohd's.
    Router,
}

/// The Zenoh session of one process (the `[zenoh]` table of the agent's and
/// the ground station's configuration).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// `peer` (default) or `client`.
    pub mode: BusMode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`; port 0 picks a
    /// free one. Default `tcp/127.0.0.1:0`: Zenoh peers do not forward
    /// for each other, so two peers that meet through a third (the SITL's
    /// 7447) must be able to connect to each other directly, which gossip
    /// scouting arranges when each listens somewhere. Empty: none (a client
    /// never listens).
    pub listen: Vec<String>,
    /// Endpoints to connect to (peers or routers). The session retries them
    /// in the background, so the other side may start later.
    pub connect: Vec<String>,
    /// Multicast scouting on the LAN. Off by default: explicit endpoints are
    /// predictable, and many networks drop multicast.
    pub multicast_scouting: bool,
    /// User/password authentication and access control (`[zenoh.auth]`).
    /// `None` (default): the session is open to any peer that reaches it.
    pub auth: Option<BusAuth>,
}

/// Zenoh's user/password authentication and access control for one session
/// (the `[zenoh.auth]` table).
///
/// A vehicle sets `user` (its vehicle id) and `password_file`: it presents
/// them on every connection it opens, and, having no `users_file`, lets no
/// one connect to it. The ground station sets `users_file`: only those
/// users may connect to it, and each may publish, subscribe and declare
/// liveliness only under `rowpilot/<user>/` (its own vehicle's keys); a
/// peer the station reached without one of those users (the station opened
/// the connection) may do nothing at all. Zenoh's usrpwd proves the
/// password with an HMAC of a nonce, never sending it, but the traffic
/// itself is not encrypted (docs/gcs.md, Security).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct BusAuth {
    /// The name this session presents when it connects; a vehicle's must be
    /// its vehicle id, since that is the only prefix it may publish under.
    pub user: Option<String>,
    /// A file whose first line is `user`'s password.
    pub password_file: Option<PathBuf>,
    /// Who may connect to this session: `<user>:<password>` lines, each user
    /// a vehicle id (Zenoh reads the file itself; no comments).
    pub users_file: Option<PathBuf>,
}

/// What [`BusAuth`]'s files hold, checked.
struct AuthFiles {
    credentials: Option<(String, String)>,
    users: Vec<VehicleId>,
}

fn auth_err(field: &'static str, what: impl Into<String>) -> BusError {
    BusError::Config {
        field,
        what: what.into(),
    }
}

fn read_file(field: &'static str, path: &Path) -> Result<String, BusError> {
    std::fs::read_to_string(path)
        .map_err(|e| auth_err(field, format!("cannot read {}: {e}", path.display())))
}

impl BusAuth {
    /// Reads and checks the files, naming the field and line at fault.
    fn load(&self) -> Result<AuthFiles, BusError> {
        let credentials = match (&self.user, &self.password_file) {
            (None, None) => None,
            (Some(_), None) => {
                return Err(auth_err("auth.password_file", "is needed with auth.user"))
            }
            (None, Some(_)) => {
                return Err(auth_err("auth.user", "is needed with auth.password_file"))
            }
            (Some(user), Some(path)) => {
                VehicleId::new(user.clone()).map_err(|e| auth_err("auth.user", e.to_string()))?;
                let text = read_file("auth.password_file", path)?;
                let password = text.lines().next().unwrap_or("").trim().to_string();
                if password.is_empty() {
                    return Err(auth_err(
                        "auth.password_file",
                        format!("{}: the first line (the password) is empty", path.display()),
                    ));
                }
                Some((user.clone(), password))
            }
        };
        let mut users: Vec<VehicleId> = Vec::new();
        if let Some(path) = &self.users_file {
            if path.to_str().is_none() {
                return Err(auth_err(
                    "auth.users_file",
                    format!("{}: the path is not UTF-8", path.display()),
                ));
            }
            let text = read_file("auth.users_file", path)?;
            for (n, line) in text.lines().enumerate() {
                let line = line.trim();
                if line.is_empty() {
                    continue;
                }
                let at = |what: String| {
                    auth_err(
                        "auth.users_file",
                        format!("{} line {}: {what}", path.display(), n + 1),
                    )
                };
                // Split as Zenoh does (the first ':'), so both read the
                // same users.
                let (user, password) = line
                    .split_once(':')
                    .ok_or_else(|| at("expected <user>:<password>".into()))?;
                let user = VehicleId::new(user.trim()).map_err(|e| at(e.to_string()))?;
                if password.trim().is_empty() {
                    return Err(at(format!("user {user}: empty password")));
                }
                if users.contains(&user) {
                    return Err(at(format!("user {user} is listed twice")));
                }
                users.push(user);
            }
            if users.is_empty() {
                return Err(auth_err(
                    "auth.users_file",
                    format!("{}: no users, so no one could connect", path.display()),
                ));
            }
        }
        if credentials.is_none() && users.is_empty() {
            return Err(auth_err(
                "auth",
                "set user and password_file (a vehicle), users_file (the station), or both",
            ));
        }
        Ok(AuthFiles { credentials, users })
    }
}

/// Zenoh's access control for a session that lets `users` in: everything
/// denied unless allowed; each user may send only under its own vehicle's
/// keys, and is sent data only under them (the ingress rules bound what it
/// may declare; the egress rule holds even for a declaration that slipped
/// through); the session's own declarations, queries and replies go to
/// every vehicle.
fn access_control(users: &[VehicleId]) -> serde_json::Value {
    let mut rules = vec![json!({
        "id": "to-vehicles",
        "permission": "allow",
        "flows": ["egress"],
        "messages": ["declare_subscriber", "query", "declare_queryable",
                     "reply", "liveliness_token", "declare_liveliness_subscriber",
                     "liveliness_query"],
        "key_exprs": [format!("{ROOT}/**")],
    })];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for u in users {
        rules.push(json!({
            "id": format!("own-{u}"),
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put", "declare_subscriber", "liveliness_token"],
            "key_exprs": [format!("{ROOT}/{u}/**")],
        }));
        rules.push(json!({
            "id": format!("to-{u}"),
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put", "delete"],
            "key_exprs": [format!("{ROOT}/{u}/**")],
        }));
        subjects.push(json!({"id": u.as_str(), "usernames": [u.as_str()]}));
        policies.push(json!({
            "id": u.as_str(),
            "rules": ["to-vehicles", format!("own-{u}"), format!("to-{u}")],
            "subjects": [u.as_str()],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            mode: BusMode::Peer,
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec!["tcp/127.0.0.1:7447".into()],
            multicast_scouting: false,
            auth: None,
        }
    }
}

impl BusConfig {
    /// A peer that listens on `listen` and connects to `connect`.
    pub fn peer(listen: &[&str], connect: &[&str]) -> Self {
        Self {
            mode: BusMode::Peer,
            listen: listen.iter().map(|s| s.to_string()).collect(),
            connect: connect.iter().map(|s| s.to_string()).collect(),
            multicast_scouting: false,
            auth: None,
        }
    }

    /// The same session with `auth`.
    pub fn with_auth(self, auth: BusAuth) -> Self {
        Self {
            auth: Some(auth),
            ..self
        }
    }

    /// The line a process should print when it starts with this session:
    /// a warning when it is open, else who it lets in and as whom it
    /// connects.
    pub fn security_line(&self) -> String {
        let Some(auth) = &self.auth else {
            return format!(
                "warning: Zenoh is open (no [zenoh.auth]): any peer that reaches {:?} or {:?} \
                 can publish as any vehicle; keep it on loopback or a trusted network",
                self.listen, self.connect
            );
        };
        let mut parts = Vec::new();
        if let Some(f) = &auth.users_file {
            parts.push(format!(
                "only the users of {} may connect, each publishing only under {ROOT}/<user>/",
                f.display()
            ));
        }
        if let Some(u) = &auth.user {
            parts.push(format!("connecting as {u}"));
        }
        format!("Zenoh user/password authentication: {}", parts.join("; "))
    }

    /// Check the endpoints' form, naming the one at fault.
    pub fn validate(&self) -> Result<(), BusError> {
        for (field, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for e in list.iter() {
                let ok = e
                    .split_once('/')
                    .is_some_and(|(proto, addr)| proto == "tcp" && addr.contains(':'));
                if !ok {
                    return Err(BusError::Config {
                        field,
                        what: format!("{e:?} is not a tcp/<host>:<port> endpoint"),
                    });
                }
            }
        }
        if self.mode == BusMode::Client && !self.listen.is_empty() {
            return Err(BusError::Config {
                field: "listen",
                what: "a client does not listen; use mode = \"peer\"".into(),
            });
        }
        if self.mode == BusMode::Router && self.listen.is_empty() {
            return Err(BusError::Config {
                field: "listen",
                what: "a router must listen where its clients connect, e.g. \"tcp/0.0.0.0:7447\""
                    .into(),
            });
        }
        if self.listen.is_empty() && self.connect.is_empty() && !self.multicast_scouting {
            return Err(BusError::Config {
                field: "connect",
                what: "no listen or connect endpoint and no scouting: the session could \
                       never meet anyone"
                    .into(),
            });
        }
        if let Some(auth) = &self.auth {
            auth.load()?;
        }
        Ok(())
    }

    fn to_zenoh(&self) -> Result<zenoh::Config, BusError> {
        self.validate()?;
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &'static str, json: String| {
            c.insert_json5(key, &json).map_err(|e| BusError::Config {
                field: key,
                what: e.to_string(),
            })
        };
        let mode = match self.mode {
            BusMode::Peer => "peer",
            BusMode::Client => "client",
            BusMode::Router => "router",
        };
        let list = |l: &[String]| {
            let quoted: Vec<String> = l.iter().map(|e| format!("{e:?}")).collect();
            format!("[{}]", quoted.join(","))
        };
        set(&mut c, "mode", format!("{mode:?}"))?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        set(&mut c, "listen/endpoints", list(&self.listen))?;
        set(&mut c, "connect/endpoints", list(&self.connect))?;
        if let Some(auth) = &self.auth {
            let files = auth.load()?;
            // One insert for the three fields: Zenoh refuses a user without
            // a password at every step.
            let (user, password) = files.credentials.unzip();
            let dictionary = auth.users_file.as_ref().and_then(|p| p.to_str());
            let usrpwd = json!({"user": user, "password": password, "dictionary_file": dictionary});
            set(&mut c, "transport/auth/usrpwd", usrpwd.to_string())?;
            if !files.users.is_empty() {
                set(
                    &mut c,
                    "access_control",
                    access_control(&files.users).to_string(),
                )?;
            }
        }
        Ok(c)
    }
}

/// Sends `tracing` events (ours and Zenoh's) to standard error, filtered
/// by `RUST_LOG` when it is set (`RUST_LOG=debug`, `RUST_LOG=zenoh=info`),
/// else by `default` (e.g. `"warn,rowpilot_agent=info"`). A second call (tests
/// start several processes' parts in one) keeps the first.
pub fn init_logging(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

/// Opens a session as `config` says.
pub fn open(config: &BusConfig) -> Result<Session, BusError> {
    let c = config.to_zenoh()?;
    zenoh::open(c)
        .wait()
        .map_err(|e| BusError::Open(e.to_string()))
}

fn op_err(op: &'static str, key: &str) -> impl FnOnce(zenoh::Error) -> BusError {
    let key = key.to_string();
    move |e| BusError::Op {
        op,
        key,
        what: e.to_string(),
    }
}

/// Publishes `payload` as JSON on `key` (reliable, blocking under
/// congestion: for what must arrive, such as proposals and decisions).
pub fn put<P: Payload>(session: &Session, key: &str, payload: &P) -> Result<(), BusError> {
    session
        .put(key, protocol::encode(payload))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(op_err("put", key))
}

/// The payload of `sample` as a `P`.
pub fn decode_sample<P: Payload>(sample: &Sample) -> Result<P, BusError> {
    Ok(protocol::decode(&sample.payload().to_bytes())?)
}

/// Publishes a frame's bytes with `meta` in the attachment, on a publisher
/// declared for frames (express, dropping under congestion: a late frame is
/// worth less than the next).
pub fn put_frame(
    publisher: &zenoh::pubsub::Publisher<'_>,
    meta: &impl Payload,
    bytes: impl Into<ZBytes>,
) -> Result<(), BusError> {
    publisher
        .put(bytes)
        .attachment(protocol::encode(meta))
        .wait()
        .map_err(op_err("put", publisher.key_expr().as_str()))
}

/// Declares the publisher frames go out on: express, priority real-time,
/// dropped under congestion.
pub fn frame_publisher<'a>(
    session: &'a Session,
    key: &str,
) -> Result<zenoh::pubsub::Publisher<'a>, BusError> {
    session
        .declare_publisher(key.to_string())
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .wait()
        .map_err(op_err("declare_publisher", key))
}

/// A frame's attachment as `M` (a [`FrameMeta`] or an overlay's metadata).
pub fn attachment_of<M: Payload>(sample: &Sample) -> Result<M, BusError> {
    let key = sample.key_expr().as_str();
    let att = sample.attachment().ok_or_else(|| BusError::Frame {
        key: key.to_string(),
        what: "no attachment (the frame metadata)".into(),
    })?;
    Ok(protocol::decode(&att.to_bytes())?)
}

/// A raw camera frame: its checked metadata and bytes.
pub fn frame_of(sample: &Sample) -> Result<(FrameMeta, Vec<u8>), BusError> {
    let meta: FrameMeta = attachment_of(sample)?;
    let bytes = sample.payload().to_bytes().into_owned();
    meta.check(&bytes).map_err(|what| BusError::Frame {
        key: sample.key_expr().as_str().to_string(),
        what,
    })?;
    Ok((meta, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_configs_name_the_field() {
        let mut c = BusConfig::default();
        c.validate().unwrap();
        c.connect = vec!["udp:127.0.0.1".into()];
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.starts_with("zenoh.connect") && e.contains("udp:127"),
            "{e}"
        );
        let c = BusConfig {
            mode: BusMode::Client,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            ..BusConfig::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("zenoh.listen"));
        let c = BusConfig {
            listen: vec![],
            connect: vec![],
            ..BusConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("could never meet anyone"), "{e}");
        let e = toml::from_str::<BusConfig>("mode = \"hub\"").unwrap_err();
        assert!(e.to_string().contains("router"), "{e}");
        let c = BusConfig {
            mode: BusMode::Router,
            listen: vec![],
            ..BusConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.starts_with("zenoh.listen") && e.contains("router"), "{e}");
    }

    #[test]
    fn bad_auth_names_the_field_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let file = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            Some(p)
        };
        let check = |auth: BusAuth| {
            BusConfig::peer(&["tcp/127.0.0.1:0"], &[])
                .with_auth(auth)
                .validate()
                .map_err(|e| e.to_string())
        };
        let users = file("users", "uav-1:pw-one\n\n  uav-2 : pw:two  \n");
        let password = file("pw", "pw-one\nignored\n");
        check(BusAuth {
            users_file: users.clone(),
            ..BusAuth::default()
        })
        .unwrap();
        let vehicle = BusAuth {
            user: Some("uav-1".into()),
            password_file: password.clone(),
            users_file: None,
        };
        check(vehicle.clone()).unwrap();

        let cases: Vec<(BusAuth, &[&str])> = vec![
            (
                BusAuth::default(),
                &["zenoh.auth: set user and password_file"],
            ),
            (
                BusAuth {
                    password_file: dir.path().join("missing").into(),
                    ..vehicle.clone()
                },
                &["zenoh.auth.password_file: cannot read", "missing"],
            ),
            (
                BusAuth {
                    password_file: None,
                    ..vehicle.clone()
                },
                &["zenoh.auth.password_file: is needed with auth.user"],
            ),
            (
                BusAuth {
                    user: None,
                    ..vehicle.clone()
                },
                &["zenoh.auth.user: is needed with auth.password_file"],
            ),
            (
                BusAuth {
                    user: Some("uav 1".into()),
                    ..vehicle.clone()
                },
                &["zenoh.auth.user", "\"uav 1\"", "only letters"],
            ),
            (
                BusAuth {
                    password_file: file("empty-pw", "\n"),
                    ..vehicle.clone()
                },
                &["zenoh.auth.password_file", "is empty"],
            ),
            (
                BusAuth {
                    users_file: Some(dir.path().join("no-users")),
                    ..BusAuth::default()
                },
                &["zenoh.auth.users_file: cannot read", "no-users"],
            ),
            (
                BusAuth {
                    users_file: file("u1", "uav-1:pw\nuav-2\n"),
                    ..BusAuth::default()
                },
                &[
                    "zenoh.auth.users_file",
                    "line 2: expected <user>:<password>",
                ],
            ),
            (
                BusAuth {
                    users_file: file("u2", "uav/1:pw\n"),
                    ..BusAuth::default()
                },
                &["zenoh.auth.users_file", "line 1", "\"uav/1\""],
            ),
            (
                BusAuth {
                    users_file: file("u3", "uav-1: \n"),
                    ..BusAuth::default()
                },
                &["line 1: user uav-1: empty password"],
            ),
            (
                BusAuth {
                    users_file: file("u4", "uav-1:a\nuav-1:b\n"),
                    ..BusAuth::default()
                },
                &["line 2: user uav-1 is listed twice"],
            ),
            (
                BusAuth {
                    users_file: file("u5", "\n \n"),
                    ..BusAuth::default()
                },
                &["zenoh.auth.users_file", "no users"],
            ),
        ];
        for (auth, want) in cases {
            let e = check(auth.clone()).expect_err(&format!("{auth:?} passed"));
            for w in want {
                assert!(e.contains(w), "{auth:?}: {e:?} lacks {w:?}");
            }
        }
        let e = toml::from_str::<BusConfig>("[auth]\npassword = \"x\"").unwrap_err();
        assert!(e.to_string().contains("password"), "{e}");
    }

    #[test]
    fn auth_translates_to_zenoh_usrpwd_and_access_control() {
        let dir = tempfile::tempdir().unwrap();
        let users = dir.path().join("users");
        std::fs::write(&users, "uav-1:one\nuav-2:two\n").unwrap();
        let pw = dir.path().join("pw");
        std::fs::write(&pw, "station-pw\n").unwrap();
        let c = BusConfig::peer(&["tcp/127.0.0.1:7500"], &[]).with_auth(BusAuth {
            user: Some("station".into()),
            password_file: Some(pw),
            users_file: Some(users.clone()),
        });
        let text = format!("{}", c.to_zenoh().unwrap());
        for want in [
            "station-pw",
            users.to_str().unwrap(),
            "rowpilot/uav-1/**",
            "rowpilot/uav-2/**",
            "deny",
        ] {
            assert!(text.contains(want), "{want} not in {text}");
        }
        assert!(c.security_line().contains("only the users of"));
        assert!(BusConfig::default()
            .security_line()
            .starts_with("warning: Zenoh is open"));
    }

    #[test]
    fn config_translates_to_zenoh() {
        let c = BusConfig::peer(&["tcp/127.0.0.1:7500"], &["tcp/127.0.0.1:7501"]);
        let z = c.to_zenoh().unwrap();
        let text = format!("{z}");
        assert!(text.contains("7500") && text.contains("7501"), "{text}");
    }
}
