//! The `[mavlink]` table of the agent's configuration: where the autopilot
//! is and who we are on the link, and the timeouts and retries of the
//! command and mission protocols. It owns the parsing of the connection
//! URL, so that a bad URL is refused when the config is read, with the
//! field named, rather than when the link is opened.

use serde::Deserialize;

use super::LinkError;

/// How to reach the autopilot and how patient to be with it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Where the autopilot is. Default `"udpin:0.0.0.0:14540"`: listen where
    /// PX4 SITL (and a real PX4's onboard link) sends. Also
    /// `"udpout:127.0.0.1:14580"` (send to a fixed address),
    /// `"tcp:127.0.0.1:5762"` (connect to a TCP server: ArduPilot SITL's
    /// serial ports, MAVProxy, mavlink-router) and
    /// `"serial:/dev/ttyS1:921600"` (a TELEM port, device and baud rate).
    pub url: String,
    /// Our MAVLink system id. Default 1: the same system as the autopilot,
    /// as MAVSDK and companion computers do.
    pub system_id: u8,
    /// Our MAVLink component id. Default 191 (MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The autopilot's system id; 0 (default) = learn it from the first
    /// autopilot HEARTBEAT.
    pub target_system: u8,
    /// An autopilot HEARTBEAT older than this [s] means the link is lost.
    /// Default 3.0.
    pub heartbeat_timeout_s: f64,
    /// How long one COMMAND_LONG attempt waits for its COMMAND_ACK [ms].
    /// Default 1000.
    pub command_timeout_ms: u64,
    /// Re-sends of an unanswered COMMAND_LONG (with confirmation + 1 each
    /// time). Default 3, so 4 attempts in all.
    pub command_retries: u32,
    /// Mission protocol timeout [ms] for a step that waits on the vehicle
    /// (MISSION_COUNT -> first request, item -> next request or ACK,
    /// MISSION_REQUEST_LIST -> MISSION_COUNT). Default 1500, as the MAVLink
    /// mission protocol.
    pub mission_timeout_ms: u64,
    /// Per-item timeout [ms] when we request items (download). Default 250,
    /// as the MAVLink mission protocol.
    pub mission_item_timeout_ms: u64,
    /// Re-sends of one mission protocol step before giving up. Default 5.
    pub mission_retries: u32,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            url: "udpin:0.0.0.0:14540".into(),
            system_id: 1,
            component_id: 191,
            target_system: 0,
            heartbeat_timeout_s: 3.0,
            command_timeout_ms: 1000,
            command_retries: 3,
            mission_timeout_ms: 1500,
            mission_item_timeout_ms: 250,
            mission_retries: 5,
        }
    }
}

/// A parsed [`LinkConfig::url`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkUrl {
    /// Listen on `addr`; answer whoever spoke last.
    UdpIn { host: String, port: u16 },
    /// Send to `addr` from an ephemeral port.
    UdpOut { host: String, port: u16 },
    /// Connect to a TCP server at `addr`.
    Tcp { host: String, port: u16 },
    /// A serial device.
    Serial { device: String, baud: u32 },
}

impl LinkUrl {
    /// Parses `url`; the error names the field `mavlink.url` and says what
    /// part is wrong.
    pub fn parse(url: &str) -> Result<LinkUrl, LinkError> {
        let bad = |problem: String| LinkError::Config {
            field: "mavlink.url",
            problem,
        };
        let (scheme, rest) = url.split_once(':').ok_or_else(|| {
            bad(format!(
                "{url:?} has no scheme; expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD"
            ))
        })?;
        // Both parts split at the last ':' so that a device path or an
        // IPv6 literal in brackets keeps its own colons.
        let (head, tail) = rest
            .rsplit_once(':')
            .ok_or_else(|| bad(format!("{url:?}: expected {scheme}:HOST:PORT")))?;
        match scheme {
            "udpin" | "udpout" | "tcp" => {
                if head.is_empty() {
                    return Err(bad(format!("{url:?}: the host is empty")));
                }
                let port: u16 = tail
                    .parse()
                    .map_err(|_| bad(format!("{url:?}: port {tail:?} is not a number 0..65535")))?;
                let host = head.to_string();
                if scheme == "udpin" {
                    return Ok(LinkUrl::UdpIn { host, port });
                }
                // Nobody can be reached at port 0 or at "any address".
                if port == 0 {
                    return Err(bad(format!("{url:?}: {scheme} needs a port other than 0")));
                }
                if head == "0.0.0.0" || head == "[::]" {
                    return Err(bad(format!(
                        "{url:?}: {scheme} needs the autopilot's address, not {head}"
                    )));
                }
                if scheme == "tcp" {
                    Ok(LinkUrl::Tcp { host, port })
                } else {
                    Ok(LinkUrl::UdpOut { host, port })
                }
            }
            "serial" => {
                if head.is_empty() {
                    return Err(bad(format!("{url:?}: the serial device is empty")));
                }
                let baud: u32 = tail.parse().ok().filter(|&b| b > 0).ok_or_else(|| {
                    bad(format!(
                        "{url:?}: baud rate {tail:?} is not a positive number"
                    ))
                })?;
                Ok(LinkUrl::Serial {
                    device: head.to_string(),
                    baud,
                })
            }
            other => Err(bad(format!(
                "{url:?}: scheme {other:?} is not supported; use udpin, udpout, tcp or serial"
            ))),
        }
    }

    /// `host:port` of a UDP or TCP URL, to resolve.
    pub(crate) fn socket_addr_text(&self) -> Option<String> {
        match self {
            LinkUrl::UdpIn { host, port }
            | LinkUrl::UdpOut { host, port }
            | LinkUrl::Tcp { host, port } => Some(format!("{host}:{port}")),
            LinkUrl::Serial { .. } => None,
        }
    }
}

impl LinkConfig {
    /// Checks every field; the error names the first bad one as
    /// `mavlink.<field>`.
    pub fn validate(&self) -> Result<(), LinkError> {
        let url = LinkUrl::parse(&self.url)?;
        if let Some(addr) = url.socket_addr_text() {
            use std::net::ToSocketAddrs;
            // Resolve now so that a typo in a host name is a config error.
            let ok = addr.to_socket_addrs().map(|mut a| a.next().is_some());
            if !matches!(ok, Ok(true)) {
                return Err(LinkError::Config {
                    field: "mavlink.url",
                    problem: format!("{:?}: host of {addr:?} does not resolve", self.url),
                });
            }
        }
        let check = |field: &'static str, ok: bool, problem: String| {
            if ok {
                Ok(())
            } else {
                Err(LinkError::Config { field, problem })
            }
        };
        check(
            "mavlink.system_id",
            self.system_id != 0,
            "must be 1..255 (0 is the broadcast id)".into(),
        )?;
        check(
            "mavlink.component_id",
            self.component_id != 0,
            "must be 1..255 (0 is the broadcast id)".into(),
        )?;
        check(
            "mavlink.heartbeat_timeout_s",
            self.heartbeat_timeout_s.is_finite() && self.heartbeat_timeout_s > 0.0,
            format!(
                "must be a positive number of seconds, got {}",
                self.heartbeat_timeout_s
            ),
        )?;
        for (field, v) in [
            ("mavlink.command_timeout_ms", self.command_timeout_ms),
            ("mavlink.mission_timeout_ms", self.mission_timeout_ms),
            (
                "mavlink.mission_item_timeout_ms",
                self.mission_item_timeout_ms,
            ),
        ] {
            check(field, v > 0, "must be at least 1 ms".into())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_url(url: &str) -> LinkConfig {
        LinkConfig {
            url: url.into(),
            ..LinkConfig::default()
        }
    }

    #[test]
    fn the_default_is_valid_and_listens_where_px4_sends() {
        let c = LinkConfig::default();
        c.validate().unwrap();
        assert_eq!(
            LinkUrl::parse(&c.url).unwrap(),
            LinkUrl::UdpIn {
                host: "0.0.0.0".into(),
                port: 14540
            }
        );
        assert_eq!((c.system_id, c.component_id, c.target_system), (1, 191, 0));
    }

    #[test]
    fn urls_parse_by_scheme() {
        assert_eq!(
            LinkUrl::parse("tcp:127.0.0.1:5762").unwrap(),
            LinkUrl::Tcp {
                host: "127.0.0.1".into(),
                port: 5762
            }
        );
        for bad in [
            "tcp:0.0.0.0:5762",
            "tcp:127.0.0.1:0",
            "tcp:127.0.0.1:x",
            "tcp::5760",
        ] {
            let e = LinkUrl::parse(bad).unwrap_err().to_string();
            assert!(e.contains("mavlink.url"), "{bad}: {e}");
        }
        assert_eq!(
            LinkUrl::parse("udpout:127.0.0.1:14580").unwrap(),
            LinkUrl::UdpOut {
                host: "127.0.0.1".into(),
                port: 14580
            }
        );
        assert_eq!(
            LinkUrl::parse("serial:/dev/ttyS1:921600").unwrap(),
            LinkUrl::Serial {
                device: "/dev/ttyS1".into(),
                baud: 921600
            }
        );
        with_url("serial:/dev/ttyS1:921600").validate().unwrap();
    }

    #[test]
    fn bad_urls_name_mavlink_url_and_the_part() {
        for (url, part) in [
            ("", "no scheme"),
            ("14540", "no scheme"),
            ("tcpout:127.0.0.1:5760", "scheme \"tcpout\""),
            ("udpin:0.0.0.0", "expected udpin:HOST:PORT"),
            ("udpin::14540", "host is empty"),
            ("udpin:0.0.0.0:145400", "port \"145400\""),
            ("udpout:127.0.0.1:0", "port other than 0"),
            ("udpout:0.0.0.0:14580", "autopilot's address"),
            ("udpout:no-such-host.invalid:14580", "does not resolve"),
            ("serial:/dev/ttyS1:0", "baud rate"),
            ("serial::57600", "device is empty"),
        ] {
            let e = with_url(url).validate().unwrap_err();
            let text = e.to_string();
            assert!(text.starts_with("invalid mavlink.url: "), "{url}: {text}");
            assert!(text.contains(part), "{url}: {text}");
        }
    }

    #[test]
    fn bad_numbers_name_their_field() {
        let bad = |f: fn(&mut LinkConfig)| {
            let mut c = LinkConfig::default();
            f(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert!(bad(|c| c.heartbeat_timeout_s = 0.0).contains("mavlink.heartbeat_timeout_s"));
        assert!(bad(|c| c.heartbeat_timeout_s = f64::NAN).contains("mavlink.heartbeat_timeout_s"));
        assert!(bad(|c| c.command_timeout_ms = 0).contains("mavlink.command_timeout_ms"));
        assert!(bad(|c| c.mission_item_timeout_ms = 0).contains("mavlink.mission_item_timeout_ms"));
        assert!(bad(|c| c.system_id = 0).contains("mavlink.system_id"));
    }

    #[test]
    fn toml_fills_defaults_and_refuses_unknown_fields() {
        let c: LinkConfig =
            toml::from_str("url = \"udpout:127.0.0.1:14580\"\ncommand_retries = 1").unwrap();
        assert_eq!(c.url, "udpout:127.0.0.1:14580");
        assert_eq!(c.command_retries, 1);
        assert_eq!(c.mission_timeout_ms, 1500);
        let e =
            toml::from_str::<LinkConfig>("url = \"udpin:0.0.0.0:14540\"\nheartbeat_timeout = 2.0")
                .unwrap_err()
                .to_string();
        assert!(
            e.contains("unknown field") && e.contains("heartbeat_timeout"),
            "{e}"
        );
        // As the agent's config file holds it, under [mavlink].
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct File {
            mavlink: LinkConfig,
        }
        let f: File = toml::from_str("[mavlink]\ntarget_system = 1\n").unwrap();
        assert_eq!(f.mavlink.target_system, 1);
    }
}
