//! The downward camera of a scenario's plant for an autopilot SITL that is
//! not this crate's: ArduPilot's own firmware (or PX4's) flies its own
//! physics, and this renders what a camera under that vehicle would see.
//!
//! It owns a MAVLink link to the external SITL (`udpin:HOST:PORT` where the
//! SITL sends, or `tcp:HOST:PORT` to one of its serial ports), on which it
//! asks for the simulator's TRUE state (ArduPilot's SIMSTATE for position
//! to the centimetre and attitude, SIM_STATE for the altitude) and ATTITUDE
//! for the autopilot's boot time, and the [`SimFeed`] that renders and
//! publishes: frames on `rowpilot/<vehicle>/camera` stamped with the
//! autopilot's boot time, exactly as `rowpilot-sim run` publishes them,
//! and the truth on `rowpilot/sim/truth/<vehicle>` (cross-track to the TRUE rows,
//! with GLOBAL_POSITION_INT as the autopilot's estimate). The plant is the
//! scenario's TRUE plant; where it lies is the scenario's plant origin, so
//! the external SITL's home must be the scenario's start ([`home_of`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavState, MavType, COMMAND_LONG_DATA,
    HEARTBEAT_DATA,
};
use mavlink::{Connectable, MavConnection, MavHeader, TcpConfig, TcpMode, UdpConfig, UdpMode};
use nalgebra::{UnitQuaternion, Vector3};
use rowpilot_core::geodesy::LocalFrame;
use rowpilot_core::GeoPoint;

use crate::feed::{FeedConfig, FeedReport, SimFeed};
use crate::scenario::Scenario;
use crate::truth::truth_at;

/// Our MAVLink identity: the vehicle's system, MAV_COMP_ID_CAMERA.
const SYSTEM_ID: u8 = 1;
const COMPONENT_ID: u8 = 100;
/// How long one receive waits before the loop looks at `stop`.
const READ_TIMEOUT: Duration = Duration::from_millis(50);
/// The true state is asked for again when it has not come for this long.
const ASK_AGAIN: Duration = Duration::from_secs(2);
/// SIMSTATE, SIM_STATE, ATTITUDE and GLOBAL_POSITION_INT, at 50 Hz of
/// vehicle time: enough to interpolate a frame's pose to its exposure.
const ASKED: [(u32, f64); 4] = [(164, 50.0), (108, 50.0), (30, 50.0), (33, 10.0)];
/// A boot time this far behind the latest is a reboot.
const REBOOT_BACKSTEP_S: f64 = 0.5;

/// Where the external SITL is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AutopilotUrl {
    /// Listen where the SITL sends (ArduPilot `--serialN udpclient:...`).
    UdpIn(String),
    /// Connect to the SITL's TCP serial port.
    Tcp(String),
}

impl AutopilotUrl {
    /// `udpin:HOST:PORT` or `tcp:HOST:PORT`; the error says which part is
    /// wrong.
    pub fn parse(s: &str) -> Result<Self, String> {
        let (scheme, addr) = s
            .split_once(':')
            .ok_or_else(|| format!("{s:?}: expected udpin:HOST:PORT or tcp:HOST:PORT"))?;
        let port_ok = addr
            .rsplit_once(':')
            .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
        if !port_ok {
            return Err(format!(
                "{s:?}: expected {scheme}:HOST:PORT with a port 0..65535"
            ));
        }
        match scheme {
            "udpin" => Ok(Self::UdpIn(addr.to_string())),
            "tcp" => Ok(Self::Tcp(addr.to_string())),
            other => Err(format!(
                "{s:?}: scheme {other:?} is not supported; use udpin or tcp"
            )),
        }
    }

    fn connect(&self) -> std::io::Result<mavlink::Connection<MavMessage>> {
        match self {
            Self::UdpIn(a) => UdpConfig::new(a.clone(), UdpMode::Udpin)
                .read_timeout(READ_TIMEOUT)
                .connect::<MavMessage>(),
            Self::Tcp(a) => TcpConfig::new(a.clone(), TcpMode::TcpOut).connect::<MavMessage>(),
        }
    }
}

/// The vehicle's start on the ground, geodetic: where the external SITL's
/// home must be for its vehicle to stand where the scenario puts it.
pub fn home_of(scenario: &Scenario) -> GeoPoint {
    let origin = scenario.plant.origin.geo_point();
    let frame = LocalFrame::new(origin).expect("a scenario's origin is valid");
    let s = scenario.vehicle.start_ned;
    let mut g = frame.to_geo([s[0], s[1], 0.0]);
    g.alt_m = origin.alt_m;
    g
}

/// What a camera run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraReport {
    /// True states (SIMSTATE) received and turned into poses.
    pub poses: u64,
    /// Reboots of the autopilot seen (its boot time went back).
    pub reboots: u64,
    pub feed: FeedReport,
}

/// The latest of what the external SITL sent.
#[derive(Default)]
struct Latest {
    boot_s: Option<f64>,
    /// SIM_STATE's true altitude, metres AMSL.
    alt_m: Option<f64>,
    /// GLOBAL_POSITION_INT: the autopilot's estimate, geodetic.
    estimate: Option<GeoPoint>,
    target: Option<(u8, u8)>,
    last_pose: Option<Instant>,
    asked: Option<Instant>,
}

/// Renders and publishes the camera of `scenario` under the vehicle of the
/// external SITL at `url`, until `stop` is set.
pub fn run_camera(
    scenario: &Scenario,
    url: &AutopilotUrl,
    feed_config: &FeedConfig,
    stop: &AtomicBool,
) -> anyhow::Result<CameraReport> {
    let frame = LocalFrame::new(scenario.plant.origin.geo_point())
        .map_err(|e| anyhow::anyhow!("the scenario's plant origin: {e}"))?;
    let plant = scenario.true_plant();
    let mut conn = url
        .connect()
        .with_context(|| format!("cannot open the MAVLink link {url:?}"))?;
    conn.set_allow_recv_any_version(true);
    let mut feed = SimFeed::start(feed_config, scenario).context("zenoh feed")?;
    let mut latest = Latest::default();
    let mut report = CameraReport::default();
    let mut last_beat: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        if last_beat.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            last_beat = Some(Instant::now());
            // A udpin link has nobody to send to until the SITL spoke.
            let _ = conn.send(&header(), &heartbeat());
        }
        ask_for_state(&conn, &mut latest);
        let (h, msg) = match conn.recv() {
            Ok(m) => m,
            Err(mavlink::error::MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(mavlink::error::MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::ConnectionReset
                ) =>
            {
                bail!("the autopilot closed the MAVLink link: {e}")
            }
            // A frame that did not parse, or a hiccup: the next one.
            Err(_) => continue,
        };
        match msg {
            MavMessage::HEARTBEAT(hb) if hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID => {
                latest.target = Some((h.system_id as u8, h.component_id));
            }
            MavMessage::ATTITUDE(a) => boot_time(&mut latest, &mut report, a.time_boot_ms),
            MavMessage::SYSTEM_TIME(s) => boot_time(&mut latest, &mut report, s.time_boot_ms),
            MavMessage::SIM_STATE(s) if s.alt.is_finite() => latest.alt_m = Some(s.alt as f64),
            MavMessage::GLOBAL_POSITION_INT(g) => {
                latest.estimate = GeoPoint::new(
                    g.lat as f64 * 1e-7,
                    g.lon as f64 * 1e-7,
                    g.alt as f64 / 1000.0,
                )
                .ok();
            }
            MavMessage::SIMSTATE(s) => {
                let (Some(t), Some(alt)) = (latest.boot_s, latest.alt_m) else {
                    continue;
                };
                let Ok(g) = GeoPoint::new(s.lat as f64 * 1e-7, s.lng as f64 * 1e-7, alt) else {
                    continue;
                };
                let ned = frame.to_ned(&g);
                let position = Vector3::new(ned[0], ned[1], ned[2]);
                let attitude =
                    UnitQuaternion::from_euler_angles(s.roll as f64, s.pitch as f64, s.yaw as f64);
                let est = latest.estimate.map_or(ned, |e| frame.to_ned(&e));
                feed.observe_pose(t, position, attitude, || {
                    truth_at(t, position, &attitude, est, &plant)
                });
                report.poses += 1;
                latest.last_pose = Some(Instant::now());
            }
            _ => {}
        }
    }
    report.feed = feed.finish();
    Ok(report)
}

fn boot_time(latest: &mut Latest, report: &mut CameraReport, time_boot_ms: u32) {
    let t = time_boot_ms as f64 / 1000.0;
    if latest.boot_s.is_some_and(|b| t < b - REBOOT_BACKSTEP_S) {
        report.reboots += 1;
        // The stream rates of the old boot are gone with it.
        latest.asked = None;
        latest.alt_m = None;
    }
    latest.boot_s = Some(t);
}

/// Asks for the true state (again) once the autopilot is known and the
/// state does not come.
fn ask_for_state(conn: &mavlink::Connection<MavMessage>, latest: &mut Latest) {
    let Some((sys, comp)) = latest.target else {
        return;
    };
    let flowing = latest.last_pose.is_some_and(|t| t.elapsed() < ASK_AGAIN);
    let asked_lately = latest.asked.is_some_and(|t| t.elapsed() < ASK_AGAIN);
    if flowing || asked_lately {
        return;
    }
    latest.asked = Some(Instant::now());
    for (id, hz) in ASKED {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: id as f32,
            param2: (1e6 / hz) as f32,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: sys,
            target_component: comp,
            ..Default::default()
        });
        let _ = conn.send(&header(), &msg);
    }
}

fn header() -> MavHeader {
    MavHeader {
        system_id: SYSTEM_ID as u32,
        component_id: COMPONENT_ID,
        sequence: 0,
    }
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_CAMERA,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_are_udpin_or_tcp_with_a_port() {
        assert_eq!(
            AutopilotUrl::parse("udpin:127.0.0.1:14560"),
            Ok(AutopilotUrl::UdpIn("127.0.0.1:14560".into()))
        );
        assert_eq!(
            AutopilotUrl::parse("tcp:127.0.0.1:5762"),
            Ok(AutopilotUrl::Tcp("127.0.0.1:5762".into()))
        );
        for bad in [
            "5762",
            "tcp:5762",
            "serial:/dev/tty:57600",
            "udpin::1",
            "tcp:h:99999",
        ] {
            assert!(AutopilotUrl::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn home_is_the_scenarios_start_on_the_ground() {
        let s = Scenario::default();
        let h = home_of(&s);
        let frame = LocalFrame::new(s.plant.origin.geo_point()).unwrap();
        let ned = frame.to_ned(&h);
        let want = s.vehicle.start_ned;
        assert!(
            (ned[0] - want[0]).abs() < 1e-3 && (ned[1] - want[1]).abs() < 1e-3,
            "{ned:?}"
        );
        assert_eq!(h.alt_m, s.plant.origin.alt_m);
    }
}
