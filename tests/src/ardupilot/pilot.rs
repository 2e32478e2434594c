//! The pilot's ground station on ArduCopter's SERIAL0 (MAVLink over TCP):
//! what a pilot does to the vehicle behind the agent's back, mode changes,
//! parameters, sticks held centred, and the mode it reports.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::bail;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavModeFlag, MavParamType, PARAM_SET_DATA, RC_CHANNELS_OVERRIDE_DATA,
};
use mavlink::{Connectable, MavConnection, MavHeader, TcpConfig, TcpMode};

use super::PILOT_SYSID;

/// The pilot's ground station on ArduPilot's SERIAL0: a MAVLink link over
/// TCP that reads HEARTBEATs and sends commands and parameters as
/// QGroundControl would. It sends no HEARTBEAT itself, so that ArduPilot's
/// GCS failsafe watches the agent alone.
pub struct PilotStation {
    conn: Arc<mavlink::Connection<MavMessage>>,
    mode: Arc<std::sync::Mutex<Option<(u32, bool)>>>,
    /// The pilot holds the sticks centred (RC override at 10 Hz): in LOITER
    /// the vehicle then holds where it is, as with a pilot's hands on them.
    pub sticks_centred: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl PilotStation {
    /// Connects to `port`, retrying while ArduPilot starts.
    pub fn connect(port: u16, within: Duration) -> anyhow::Result<Self> {
        let end = Instant::now() + within;
        let conn = loop {
            match TcpConfig::new(format!("127.0.0.1:{port}"), TcpMode::TcpOut)
                .connect::<MavMessage>()
            {
                Ok(c) => break c,
                Err(e) if Instant::now() > end => {
                    bail!("cannot reach ArduPilot's SERIAL0 on {port}: {e}")
                }
                Err(_) => std::thread::sleep(Duration::from_millis(100)),
            }
        };
        let conn = Arc::new(conn);
        let mode = Arc::new(std::sync::Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let reader = {
            let (conn, mode, stop) = (conn.clone(), mode.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    match conn.recv() {
                        Ok((h, MavMessage::HEARTBEAT(hb))) if h.component_id == 1 => {
                            let armed = hb
                                .base_mode
                                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                            *mode.lock().unwrap() = Some((hb.custom_mode, armed));
                        }
                        Ok(_) => {}
                        Err(mavlink::error::MessageReadError::Io(e))
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::UnexpectedEof
                                    | std::io::ErrorKind::ConnectionReset
                            ) =>
                        {
                            return
                        }
                        Err(_) => {}
                    }
                }
            })
        };
        let sticks_centred = Arc::new(AtomicBool::new(false));
        let sticks = {
            let (conn, centred, stop) = (conn.clone(), sticks_centred.clone(), stop.clone());
            std::thread::spawn(move || {
                let msg = MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
                    chan1_raw: 1500,
                    chan2_raw: 1500,
                    chan3_raw: 1500,
                    chan4_raw: 1500,
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                });
                while !stop.load(Ordering::Relaxed) {
                    if centred.load(Ordering::Relaxed) {
                        let _ = conn.send(&Self::header(), &msg);
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        Ok(Self {
            conn,
            mode,
            sticks_centred,
            stop,
            threads: vec![reader, sticks],
        })
    }

    /// ArduCopter's mode number and whether it is armed, from its last
    /// HEARTBEAT.
    pub fn mode(&self) -> Option<(u32, bool)> {
        *self.mode.lock().unwrap()
    }

    fn header() -> MavHeader {
        MavHeader {
            system_id: PILOT_SYSID as u32,
            component_id: 190,
            sequence: 0,
        }
    }

    pub fn command(&self, command: MavCmd, p: [f32; 7]) -> anyhow::Result<()> {
        let msg = rowpilot_agent::link::command_long((1, 1), command, p, 0);
        self.conn.send(&Self::header(), &msg)?;
        Ok(())
    }

    /// Switches ArduCopter to mode number `mode`.
    pub fn set_mode(&self, mode: u32) -> anyhow::Result<()> {
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, mode as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    pub fn set_param(&self, name: &str, value: f32) -> anyhow::Result<()> {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        let msg = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        self.conn.send(&Self::header(), &msg)?;
        Ok(())
    }

    /// Waits until `f` holds for the mode; whether it did.
    pub fn wait_mode(&self, within: Duration, f: impl Fn((u32, bool)) -> bool) -> bool {
        let end = Instant::now() + within;
        while Instant::now() < end {
            if self.mode().is_some_and(&f) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

impl Drop for PilotStation {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
