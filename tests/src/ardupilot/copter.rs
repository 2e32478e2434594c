//! The ArduCopter SITL as a process of its own: the instance whose ports
//! are free, the command line that points its serial ports at the agent
//! and the camera, and the parameters a flight sets on top of ArduPilot's
//! SITL defaults (GNSS error, wind, the GCS failsafe on the agent).

use std::io::Write;
use std::net::{TcpListener, UdpSocket};
use std::path::Path;
use std::process::{Child, Command, Stdio};

use anyhow::{bail, Context};
use rowpilot_sim::external;
use rowpilot_sim::scenario::Scenario;

use super::{ApFlight, AGENT_SYSID, PILOT_SYSID};
use crate::sitl::free_udp;

/// An ArduPilot instance number whose ports are free now.
fn free_instance() -> anyhow::Result<u32> {
    let start = std::process::id() % 40 + 10;
    for k in 0..40 {
        let n = (start + k) % 50 + 10;
        let tcp = [5760, 5762, 5763].iter().all(|p| {
            TcpListener::bind(("127.0.0.1", (p + 10 * n) as u16)).is_ok()
                && TcpListener::bind(("0.0.0.0", (p + 10 * n) as u16)).is_ok()
        });
        let udp = [5501, 9002, 9003]
            .iter()
            .all(|p| UdpSocket::bind(("0.0.0.0", (p + 10 * n) as u16)).is_ok());
        if tcp && udp {
            return Ok(n);
        }
    }
    bail!("no ArduPilot SITL instance with free ports")
}

/// The ArduCopter SITL process, in a scratch directory of its own.
pub struct ArduCopter {
    child: Child,
    pub instance: u32,
    pub agent_port: u16,
    pub camera_port: u16,
    _dir: tempfile::TempDir,
}

impl ArduCopter {
    /// Starts ArduCopter at the scenario's start with `extra` parameters
    /// (on top of ArduPilot's own SITL defaults).
    pub fn start(
        binary: &Path,
        scenario: &Scenario,
        speedup: f64,
        extra: &[(&str, f64)],
    ) -> anyhow::Result<Self> {
        let dir = tempfile::tempdir()?;
        let defaults = binary
            .parent()
            .map(|d| d.join("copter.parm"))
            .filter(|p| p.is_file())
            .context("copter.parm beside the ArduCopter binary")?;
        let extra_file = dir.path().join("rowpilot.parm");
        let mut f = std::fs::File::create(&extra_file)?;
        for (k, v) in extra {
            writeln!(f, "{k} {v}")?;
        }
        drop(f);
        let instance = free_instance()?;
        let (agent_port, camera_port) = (free_udp(), free_udp());
        let home = external::home_of(scenario);
        let heading = scenario.plant.heading_deg;
        let log = std::fs::File::create(dir.path().join("arducopter.log"))?;
        let child = Command::new(binary)
            .current_dir(dir.path())
            .args(["--model", "+", "-w", "-I", &instance.to_string()])
            .args(["--speedup", &speedup.to_string()])
            .arg("--defaults")
            .arg(format!("{},{}", defaults.display(), extra_file.display()))
            .arg("--home")
            .arg(format!(
                "{:.8},{:.8},{:.2},{heading}",
                home.lat_deg, home.lon_deg, home.alt_m
            ))
            // SERIAL0 without waiting for a client: the pilot's station.
            .args(["--serial0", "tcp:0"])
            .arg("--serial1")
            .arg(format!("udpclient:127.0.0.1:{agent_port}"))
            .arg("--serial2")
            .arg(format!("udpclient:127.0.0.1:{camera_port}"))
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        Ok(Self {
            child,
            instance,
            agent_port,
            camera_port,
            _dir: dir,
        })
    }

    /// TCP port of SERIAL0.
    pub fn serial0(&self) -> u16 {
        (5760 + 10 * self.instance) as u16
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for ArduCopter {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// ArduPilot's parameters for a flight: its GNSS error and wind, the
/// agent as the ground station its failsafe watches.
pub fn flight_params(o: &ApFlight, origin_lat_deg: f64) -> Vec<(&'static str, f64)> {
    // SIM_GPS1_GLTCH_* offset every fix by degrees of latitude/longitude.
    let m_per_deg_lat = 111_132.0;
    let m_per_deg_lon = 111_320.0 * origin_lat_deg.to_radians().cos();
    vec![
        ("SIM_GPS1_GLTCH_X", o.gps.bias_ne_m[0] / m_per_deg_lat),
        ("SIM_GPS1_GLTCH_Y", o.gps.bias_ne_m[1] / m_per_deg_lon),
        ("SIM_GPS1_NOISE", o.gps.noise_m),
        ("SIM_WIND_SPD", o.wind.0),
        ("SIM_WIND_DIR", o.wind.1),
        ("MAV_GCS_SYSID", AGENT_SYSID as f64),
        // The pilot's station (255) may override the sticks; it sends no
        // HEARTBEAT, so the failsafe still watches the agent alone.
        ("MAV_GCS_SYSID_HI", PILOT_SYSID as f64),
        ("FS_GCS_ENABLE", 1.0),
        // The agent beats at 1 Hz of wall time: at --speedup K that is every
        // K seconds of ArduPilot's time.
        ("FS_GCS_TIMEOUT", (2.5 * o.speedup).max(5.0)),
    ]
}
