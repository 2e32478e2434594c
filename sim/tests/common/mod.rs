//! The MAVLink client the SITL's UDP tests share: a socket on 127.0.0.1
//! with a reader thread, the vehicle (Sitl + Autopilot + link) running in
//! its own thread at a speed factor, and waits that poll received messages
//! against a wall-clock deadline while tracking the vehicle's sim time.

// Each test binary uses part of this module.
#![allow(dead_code)]

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavResult, COMMAND_LONG_DATA};
use mavlink::{Connectable, MavConnection, MavHeader, UdpConfig, UdpMode};
use rowpilot_sim::autopilot::Autopilot;
use rowpilot_sim::mavlink_link::{Endpoint, LinkConfig, MavlinkLink};
use rowpilot_sim::scenario::Scenario;
use rowpilot_sim::sitl::Sitl;

pub type Conn = mavlink::Connection<MavMessage>;

pub struct Client {
    pub conn: Arc<Conn>,
    rx: Receiver<MavMessage>,
    /// Latest sim time seen in a timestamped message [s].
    pub sim_s: f64,
}

impl Client {
    /// Next message that `f` maps to `Some`, within `timeout` of wall time.
    pub fn wait<T>(
        &mut self,
        timeout: Duration,
        mut f: impl FnMut(&MavMessage) -> Option<T>,
    ) -> Option<T> {
        let end = Instant::now() + timeout;
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            let Ok(msg) = self.rx.recv_timeout(left) else {
                break;
            };
            self.note_time(&msg);
            if let Some(t) = f(&msg) {
                return Some(t);
            }
        }
        None
    }

    /// Reads everything queued without waiting.
    pub fn pump(&mut self, mut f: impl FnMut(&MavMessage)) {
        while let Ok(msg) = self.rx.try_recv() {
            self.note_time(&msg);
            f(&msg);
        }
    }

    fn note_time(&mut self, msg: &MavMessage) {
        let ms = match msg {
            MavMessage::LOCAL_POSITION_NED(m) => m.time_boot_ms,
            MavMessage::ATTITUDE(m) => m.time_boot_ms,
            MavMessage::GLOBAL_POSITION_INT(m) => m.time_boot_ms,
            _ => return,
        };
        self.sim_s = self.sim_s.max(ms as f64 / 1000.0);
    }

    pub fn send(&self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: 245,
            component_id: 190,
            sequence: 0,
        };
        self.conn.send(&header, msg).expect("send");
    }

    /// COMMAND_LONG to the vehicle, and the result of its COMMAND_ACK.
    pub fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }));
        self.wait(Duration::from_secs(2), |m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        })
        .expect("COMMAND_ACK within 2 s")
    }
}

/// A flight under test: the client, and the vehicle running in its thread.
pub struct Flight {
    pub client: Client,
    stop: Arc<AtomicBool>,
    reader: JoinHandle<()>,
    vehicle: JoinHandle<(Sitl, Autopilot)>,
}

impl Flight {
    /// Start the vehicle of `scenario` at `speed` times real time, talking
    /// to a client on an ephemeral port of 127.0.0.1. The client listens
    /// first; the vehicle sends to it, as PX4 SITL sends to 14540, and
    /// learns the client's address from its first packet.
    pub fn start(scenario: Scenario, speed: f64) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let client_addr = sock.local_addr().unwrap();
        let conn: Conn = UdpConfig::from_socket(sock, UdpMode::Udpin)
            .unwrap()
            .read_timeout(Duration::from_millis(50))
            .connect::<MavMessage>()
            .unwrap();
        let conn = Arc::new(conn);
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = mpsc::channel();
        let reader = {
            let (conn, stop) = (conn.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((_, msg)) = conn.recv() {
                        if tx.send(msg).is_err() {
                            return;
                        }
                    }
                }
            })
        };
        let config = LinkConfig {
            offboard: Endpoint {
                bind: "127.0.0.1:0".parse().unwrap(),
                remote: client_addr,
            },
            gcs: None,
            ..LinkConfig::default()
        };
        let vehicle = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut sitl = Sitl::new(&scenario).unwrap();
                let mut ap = Autopilot::new(&sitl);
                let mut link = MavlinkLink::bind(&config).unwrap();
                link.run(&mut sitl, &mut ap, speed, &stop).unwrap();
                (sitl, ap)
            })
        };
        Self {
            client: Client {
                conn,
                rx,
                sim_s: 0.0,
            },
            stop,
            reader,
            vehicle,
        }
    }

    /// Stop the vehicle and the reader; the vehicle's final state.
    pub fn finish(self) -> (Sitl, Autopilot) {
        self.stop.store(true, Ordering::Relaxed);
        let out = self.vehicle.join().unwrap();
        self.reader.join().unwrap();
        out
    }
}

/// PX4's (main mode, sub mode) from a HEARTBEAT's custom_mode.
pub fn px4_main_sub(custom_mode: u32) -> (u8, u8) {
    ((custom_mode >> 16) as u8, (custom_mode >> 24) as u8)
}
