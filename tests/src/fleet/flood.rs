//! The flooding stand-in: a vehicle that is not one, sending telemetry
//! far faster than any agent and malformed payloads among it, so that the
//! fleet test shows the station keeps the real vehicles apart from it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rowpilot_bus::zenoh::qos::CongestionControl;
use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::{BusConfig, BusMode};
use rowpilot_core::protocol::{Topic, VehicleId};
use serde_json::json;

/// The flooding stand-in: a client of the router sending telemetry at
/// `hz` (one in ten malformed) until `stop`; what it sent.
pub(super) fn flood(
    router_ep: String,
    hz: f64,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let Ok(s) = rowpilot_bus::open(&BusConfig {
            mode: BusMode::Client,
            ..BusConfig::peer(&[], &[&router_ep])
        }) else {
            return 0;
        };
        let id = VehicleId::new("flood").expect("a valid id");
        let _alive = s.liveliness().declare_token(id.key(Topic::Alive)).wait();
        let good = serde_json::to_vec(&json!({"v": 1, "time_s": 0.0})).unwrap_or_default();
        let t0 = Instant::now();
        let mut sent = 0u64;
        while !stop.load(Ordering::Relaxed) {
            // Malformed: a telemetry without its fields; one in ten is not
            // even JSON.
            let body = if sent.is_multiple_of(10) {
                b"\xff{{".to_vec()
            } else {
                good.clone()
            };
            let _ = s
                .put(id.key(Topic::Telemetry), body)
                .congestion_control(CongestionControl::Drop)
                .wait();
            sent += 1;
            let due = Duration::from_secs_f64(sent as f64 / hz);
            if let Some(wait) = due.checked_sub(t0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        sent
    })
}
