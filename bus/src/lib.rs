//! RowPilot bus: one way to open a Zenoh session and to move core's wire
//! types over it, shared by the agent, the SITL and the ground station.
//!
//! It owns the session configuration ([`BusConfig`]: peer on loopback with
//! multicast scouting off by default, or client of a zenohd router) and the
//! small typed layer over Zenoh: JSON payloads of [`rowpilot_core::protocol`]
//! in and out ([`put`], [`decode_sample`]), and raw frames with their
//! metadata in the attachment ([`put_frame`], [`frame_of`]). It exists as its
//! own crate because core does no I/O and agent, sim and gcs-server must not
//! depend on each other, yet all three must open sessions the same way.
//!
//! The API is synchronous (`zenoh::Wait`): the agent and the SITL run on
//! plain threads; the ground station may use the same session from async
//! code with `.await`.

use rowpilot_core::protocol::{self, FrameMeta, Payload, ProtocolError};
use serde::{Deserialize, Serialize};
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
    /// Talk through the zenohd routers at `connect`: a fleet across networks.
    Client,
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
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            mode: BusMode::Peer,
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec!["tcp/127.0.0.1:7447".into()],
            multicast_scouting: false,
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
        }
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
        if self.listen.is_empty() && self.connect.is_empty() && !self.multicast_scouting {
            return Err(BusError::Config {
                field: "connect",
                what: "no listen or connect endpoint and no scouting: the session could \
                       never meet anyone"
                    .into(),
            });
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
        Ok(c)
    }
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
        let e = toml::from_str::<BusConfig>("mode = \"router\"").unwrap_err();
        assert!(e.to_string().contains("router"), "{e}");
    }

    #[test]
    fn config_translates_to_zenoh() {
        let c = BusConfig::peer(&["tcp/127.0.0.1:7500"], &["tcp/127.0.0.1:7501"]);
        let z = c.to_zenoh().unwrap();
        let text = format!("{z}");
        assert!(text.contains("7500") && text.contains("7501"), "{text}");
    }
}
