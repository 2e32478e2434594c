//! The agent as a process of its own, so that a flight can kill it and
//! start it again, and its configuration for a flight against ArduCopter.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::Context;
use rowpilot_core::protocol::VehicleId;
use rowpilot_sim::scenario::Scenario;

use super::AGENT_SYSID;

/// The agent as a process of its own (`e2e-agent`, the agent's own main).
pub struct AgentProcess {
    child: Child,
    pub log: PathBuf,
}

impl AgentProcess {
    /// Starts the agent with the configuration `toml`, written to `dir`.
    pub fn start(binary: &Path, dir: &Path, toml: &str, n: u32) -> anyhow::Result<Self> {
        let cfg = dir.join(format!("agent-{n}.toml"));
        std::fs::write(&cfg, toml)?;
        let log = dir.join(format!("agent-{n}.log"));
        let out = std::fs::File::create(&log)?;
        let child = Command::new(binary)
            .args(["run", "--config"])
            .arg(&cfg)
            .stdin(Stdio::null())
            .stdout(out.try_clone()?)
            .stderr(out)
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        Ok(Self { child, log })
    }

    /// SIGKILL: no goodbye, no last set-point.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for AgentProcess {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The agent's configuration for a flight against ArduCopter.
pub fn agent_toml(
    vehicle: &VehicleId,
    agent_port: u16,
    zenoh: &str,
    vision: bool,
    s: &Scenario,
) -> String {
    let intrinsics = toml::to_string(&s.camera_config()).expect("a camera serialises");
    format!(
        r#"vehicle = "{vehicle}"
[mavlink]
url = "udpin:127.0.0.1:{agent_port}"
system_id = {AGENT_SYSID}
[zenoh]
listen = ["tcp/127.0.0.1:0"]
connect = ["{zenoh}"]
[camera]
enabled = {vision}
[camera.intrinsics]
{intrinsics}"#
    )
}
