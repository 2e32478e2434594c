//! Live fan-out to browsers: what the bridge hears, to every `/api/ws`
//! client, without a slow client slowing the others or losing what
//! matters.
//!
//! Each client has two queues. JSON messages (telemetry, detection,
//! progress, proposal, event) go into a bounded FIFO; a client so far
//! behind that it fills (4096 messages, minutes of telemetry) is
//! disconnected rather than silently skipped, so a connected client never
//! misses a telemetry or proposal message. Overlay frames go into a
//! one-slot "latest" cell: a client that has not sent the previous frame
//! yet gets only the newest, so slow clients drop frames, never JSON.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::ws::Utf8Bytes;
use hdrhistogram::Histogram;
use rowpilot_core::protocol::{
    DetectionMsg, Event, OverlayMeta, Progress, Proposal, Telemetry, VehicleId,
};
use serde::Serialize;
use tokio::sync::{mpsc, watch};

/// JSON messages a client may have queued before it is dropped.
pub const JSON_QUEUE: usize = 4096;

/// A JSON text message of `GET /api/ws`: what one vehicle sent (core's
/// payload, as the agent put it) or whether it is online, told apart by
/// `type`.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum LiveMessage {
    Telemetry {
        vehicle: VehicleId,
        data: Telemetry,
    },
    Detection {
        vehicle: VehicleId,
        data: DetectionMsg,
    },
    Progress {
        vehicle: VehicleId,
        data: Progress,
    },
    Event {
        vehicle: VehicleId,
        data: Event,
    },
    /// A proposal, sent once it is stored.
    Proposal {
        vehicle: VehicleId,
        /// The stored proposal's id, as `/api/proposals/{id}` takes it.
        id: i64,
        data: Proposal,
    },
    /// The vehicle's liveliness token appeared (`alive`) or went.
    Vehicle {
        vehicle: VehicleId,
        alive: bool,
    },
}

/// The JSON head of a binary message of `GET /api/ws`: which vehicle's
/// overlay frame follows it, and what the frame shows.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct FrameHead {
    pub vehicle: VehicleId,
    pub meta: OverlayMeta,
}

/// A message with the instant the bridge received it from Zenoh, so the
/// socket can measure arrival-to-send. The body is shared: one copy per
/// message, not per client.
#[derive(Clone, Debug)]
pub struct Stamped<T> {
    pub arrived: Instant,
    pub body: T,
}

struct Client {
    id: u64,
    json: mpsc::Sender<Stamped<Utf8Bytes>>,
    frame: watch::Sender<Option<Stamped<Bytes>>>,
}

/// Arrival-to-send delays (microseconds) and frame counts, for
/// `GET /api/live/stats` and the fan-out benchmark.
struct Delays {
    json: Histogram<u64>,
    frame: Histogram<u64>,
    frames_offered: u64,
}

impl Default for Delays {
    fn default() -> Self {
        // 1 us to 60 s at 3 significant figures.
        let h = || Histogram::new_with_bounds(1, 60_000_000, 3).expect("static bounds");
        Self {
            json: h(),
            frame: h(),
            frames_offered: 0,
        }
    }
}

/// The fan-out hub, shared by the bridge (publishing) and the WebSocket
/// handlers (one subscription each).
#[derive(Clone, Default)]
pub struct Hub {
    clients: Arc<Mutex<Vec<Client>>>,
    delays: Arc<Mutex<Delays>>,
    next_id: Arc<AtomicU64>,
}

/// One client's receiving ends; dropping it (the socket closed) removes
/// the client from the hub at once, whether or not anything is published.
pub struct Subscription {
    pub json: mpsc::Receiver<Stamped<Utf8Bytes>>,
    pub frame: watch::Receiver<Option<Stamped<Bytes>>>,
    hub: Hub,
    id: u64,
}

impl Drop for Subscription {
    fn drop(&mut self) {
        lock(&self.hub.clients).retain(|c| c.id != self.id);
    }
}

/// Which queue a sent message came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sent {
    Json,
    Frame,
}

/// Percentiles of one kind of message, milliseconds.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct DelaySummary {
    pub sent: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// What `GET /api/live/stats` answers.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct LiveStats {
    pub clients: usize,
    /// Zenoh arrival to the end of the WebSocket send, per client message.
    pub json: DelaySummary,
    pub frames: DelaySummary,
    /// Frame offers to clients (one per frame per client); those not sent
    /// were replaced by a newer frame before the client could take them.
    pub frames_offered: u64,
    pub frames_replaced: u64,
}

fn summary(h: &Histogram<u64>) -> DelaySummary {
    let ms = |us: u64| us as f64 / 1000.0;
    DelaySummary {
        sent: h.len(),
        p50_ms: ms(h.value_at_quantile(0.5)),
        p99_ms: ms(h.value_at_quantile(0.99)),
        max_ms: ms(h.max()),
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Hub {
    pub fn subscribe(&self) -> Subscription {
        let (jt, jr) = mpsc::channel(JSON_QUEUE);
        let (ft, fr) = watch::channel(None);
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        lock(&self.clients).push(Client {
            id,
            json: jt,
            frame: ft,
        });
        Subscription {
            json: jr,
            frame: fr,
            hub: self.clone(),
            id,
        }
    }

    /// Queues a JSON message for every client; clients whose queue is full
    /// or closed are dropped (their socket then closes).
    pub fn json(&self, msg: &LiveMessage, arrived: Instant) {
        // Plain structs of numbers and strings: serialising cannot fail.
        let text = serde_json::to_string(msg).expect("live messages serialise");
        self.text(text, arrived);
    }

    fn text(&self, msg: String, arrived: Instant) {
        let m = Stamped {
            arrived,
            body: Utf8Bytes::from(msg),
        };
        lock(&self.clients).retain(|c| c.json.try_send(m.clone()).is_ok());
    }

    /// Offers an overlay frame to every client, replacing one not yet sent.
    pub fn frame(&self, bytes: Vec<u8>, arrived: Instant) {
        let f = Stamped {
            arrived,
            body: Bytes::from(bytes),
        };
        let mut clients = lock(&self.clients);
        clients.retain(|c| {
            c.frame.send_replace(Some(f.clone()));
            !c.json.is_closed()
        });
        lock(&self.delays).frames_offered += clients.len() as u64;
    }

    /// Records one message written to a socket (called by the socket pump).
    pub fn sent(&self, kind: Sent, arrived: Instant) {
        let us = (arrived.elapsed().as_micros() as u64).max(1);
        let mut d = lock(&self.delays);
        let h = match kind {
            Sent::Json => &mut d.json,
            Sent::Frame => &mut d.frame,
        };
        h.saturating_record(us);
    }

    pub fn clients(&self) -> usize {
        lock(&self.clients).len()
    }

    pub fn stats(&self) -> LiveStats {
        let clients = self.clients();
        let d = lock(&self.delays);
        LiveStats {
            clients,
            json: summary(&d.json),
            frames: summary(&d.frame),
            frames_offered: d.frames_offered,
            frames_replaced: d.frames_offered.saturating_sub(d.frame.len()),
        }
    }

    /// Forgets the delays recorded so far (a benchmark's warm-up).
    pub fn reset_stats(&self) {
        *lock(&self.delays) = Delays::default();
    }
}

/// The binary WebSocket message of an overlay frame: the length of the
/// [`FrameHead`]'s JSON (u32, big-endian), that JSON, then the JPEG.
pub fn frame_message(head: &FrameHead, jpeg: &[u8]) -> Vec<u8> {
    let head_json = serde_json::to_vec(head).expect("frame heads serialise");
    let mut out = Vec::with_capacity(4 + head_json.len() + jpeg.len());
    out.extend_from_slice(&(head_json.len() as u32).to_be_bytes());
    out.extend_from_slice(&head_json);
    out.extend_from_slice(jpeg);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_slow_client_keeps_every_json_message_and_only_the_last_frame() {
        let hub = Hub::default();
        let mut slow = hub.subscribe();
        let mut fast = hub.subscribe();
        for i in 0..100 {
            hub.text(format!("{{\"t\":{i}}}"), Instant::now());
            hub.frame(vec![i as u8], Instant::now());
            // The fast client reads as it goes.
            assert_eq!(
                fast.json.recv().await.unwrap().body.as_str(),
                format!("{{\"t\":{i}}}")
            );
            fast.frame.changed().await.unwrap();
            assert_eq!(
                fast.frame
                    .borrow_and_update()
                    .as_ref()
                    .map(|f| f.body.to_vec()),
                Some(vec![i as u8])
            );
        }
        // The slow one reads late: all 100 JSON messages, in order...
        for i in 0..100 {
            assert_eq!(
                slow.json.recv().await.unwrap().body.as_str(),
                format!("{{\"t\":{i}}}")
            );
        }
        // ...and only the newest frame.
        assert_eq!(
            slow.frame
                .borrow_and_update()
                .as_ref()
                .map(|f| f.body.to_vec()),
            Some(vec![99u8])
        );
        assert!(!slow.frame.has_changed().unwrap());
    }

    #[tokio::test]
    async fn a_client_that_falls_a_queue_behind_is_dropped_not_skipped() {
        let hub = Hub::default();
        let stuck = hub.subscribe();
        let mut ok = hub.subscribe();
        for i in 0..JSON_QUEUE {
            hub.text(i.to_string(), Instant::now());
            ok.json.recv().await.unwrap();
        }
        assert_eq!(hub.clients(), 2);
        hub.text("one too many".into(), Instant::now());
        // The stuck one is gone; the one that reads stays.
        assert_eq!(hub.clients(), 1);
        assert_eq!(ok.json.recv().await.unwrap().body.as_str(), "one too many");
        drop(stuck);
        // A client whose socket closed is gone without anything published.
        let gone = hub.subscribe();
        assert_eq!(hub.clients(), 2);
        drop(gone);
        assert_eq!(hub.clients(), 1);
    }

    #[tokio::test]
    async fn stats_count_what_was_sent_and_the_frames_a_newer_one_replaced() {
        let hub = Hub::default();
        let mut sub = hub.subscribe();
        let t0 = Instant::now();
        for i in 0..3 {
            hub.frame(vec![i], t0);
        }
        hub.text("{}".into(), t0);
        std::thread::sleep(std::time::Duration::from_millis(5));
        // The pump takes the newest frame and the one JSON message.
        let f = sub.frame.borrow_and_update().clone().unwrap();
        hub.sent(Sent::Frame, f.arrived);
        let m = sub.json.recv().await.unwrap();
        hub.sent(Sent::Json, m.arrived);
        let s = hub.stats();
        assert_eq!((s.clients, s.frames_offered, s.frames_replaced), (1, 3, 2));
        assert_eq!((s.json.sent, s.frames.sent), (1, 1));
        assert!(s.json.p99_ms >= 5.0 && s.json.max_ms < 60_000.0, "{s:?}");
        hub.reset_stats();
        assert_eq!(hub.stats().frames_offered, 0);
    }

    /// Every socket message as the browser decodes it (web/src/live.ts):
    /// `type`, `vehicle` and the payload as `data`, beside the proposal's
    /// stored `id`.
    #[test]
    fn socket_messages_are_tagged_with_the_vehicle_and_the_payload_as_data() {
        use serde_json::{json, Value};
        let vehicle = VehicleId::new("uav-1").unwrap();
        let telemetry: Telemetry = serde_json::from_value(json!({
            "v": 1, "time_s": 1.5, "position_ned": [1.0, 2.0, -3.0],
            "velocity_ned": [0.0, 1.0, 0.0], "lat_deg": 45.0, "lon_deg": 9.0,
            "alt_m": null, "attitude_deg": [0.0, 1.0, 90.0], "mode": "GUIDED",
            "armed": true, "battery_pct": 80.0, "battery_v": null, "gnss_fix": 3,
            "satellites": 12, "link": {"autopilot": true, "heartbeat_age_s": 0.2, "camera": true},
            "state": "on_row", "row_index": 1, "row_id": "R2", "cross_track_m": 0.1,
            "heading_error_deg": null, "correction_m": 0.0,
            "compensator": {"p_m": 0.1, "i_m": 0.0, "saturated": false, "frozen": false},
            "line_lost": false, "seq": 7}))
        .unwrap();
        let event: Event = serde_json::from_value(json!({
            "v": 1, "time_s": 2.0, "kind": "row_done", "message": "R2 done",
            "ref_id": "R2", "seq": 3}))
        .unwrap();
        let progress: Progress = serde_json::from_value(json!({
            "v": 1, "time_s": 2.0, "mission_id": "m1", "state": "transit",
            "row_index": null, "row_id": null, "rows_total": 4, "rows_done": 2,
            "along_m": null}))
        .unwrap();
        let proposal: Proposal = serde_json::from_value(json!({
            "v": 1, "id": "m1-p1", "time_s": 3.0, "mission_id": "m1",
            "north_m": 1.0, "east_m": 0.5, "rotation_deg": 0.2, "sigma_north_m": 0.1,
            "sigma_east_m": 0.1, "sigma_rotation_deg": 0.05, "rows_used": 2,
            "magnitude_m": 1.2, "needs_approval": true}))
        .unwrap();
        let detection: DetectionMsg = serde_json::from_value(json!({
            "v": 1, "time_s": 1.4, "seq": 9, "width": 640, "height": 480,
            "found": true, "x_px": 320.5, "angle_deg": -1.0, "confidence": 0.9,
            "edges": [{"x0": 1.0, "y0": 0.0, "x1": 2.0, "y1": 480.0}],
            "rows_seen": 3, "latency_ms": 40.0, "offset_m": 0.2}))
        .unwrap();
        let data = |m: LiveMessage| serde_json::to_value(m).unwrap();
        let v = || vehicle.clone();
        let cases: [(Value, Value); 6] = [
            (
                data(LiveMessage::Telemetry {
                    vehicle: v(),
                    data: telemetry.clone(),
                }),
                json!({"type": "telemetry", "vehicle": "uav-1", "data": telemetry}),
            ),
            (
                data(LiveMessage::Detection {
                    vehicle: v(),
                    data: detection.clone(),
                }),
                json!({"type": "detection", "vehicle": "uav-1", "data": detection}),
            ),
            (
                data(LiveMessage::Progress {
                    vehicle: v(),
                    data: progress.clone(),
                }),
                json!({"type": "progress", "vehicle": "uav-1", "data": progress}),
            ),
            (
                data(LiveMessage::Event {
                    vehicle: v(),
                    data: event.clone(),
                }),
                json!({"type": "event", "vehicle": "uav-1", "data": event}),
            ),
            (
                data(LiveMessage::Proposal {
                    vehicle: v(),
                    id: 4,
                    data: proposal.clone(),
                }),
                json!({"type": "proposal", "vehicle": "uav-1", "id": 4, "data": proposal}),
            ),
            (
                data(LiveMessage::Vehicle {
                    vehicle: v(),
                    alive: false,
                }),
                json!({"type": "vehicle", "vehicle": "uav-1", "alive": false}),
            ),
        ];
        for (got, want) in cases {
            assert_eq!(got, want);
        }
        assert_eq!(
            data(LiveMessage::Telemetry {
                vehicle: v(),
                data: telemetry
            })["data"]["position_ned"],
            json!([1.0, 2.0, -3.0])
        );

        let meta = OverlayMeta {
            v: 1,
            time_s: 1.4,
            seq: 9,
            width: 320,
            height: 240,
            scale: 2.0,
            detection,
        };
        let head = FrameHead {
            vehicle: v(),
            meta: meta.clone(),
        };
        let bytes = frame_message(&head, b"JPG");
        let n = u32::from_be_bytes(bytes[..4].try_into().unwrap()) as usize;
        let got: Value = serde_json::from_slice(&bytes[4..4 + n]).unwrap();
        assert_eq!(got, json!({"vehicle": "uav-1", "meta": meta}));
        assert_eq!(&bytes[4 + n..], b"JPG");
    }
}
