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
use serde::Serialize;
use tokio::sync::{mpsc, watch};

/// JSON messages a client may have queued before it is dropped.
pub const JSON_QUEUE: usize = 4096;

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
    pub fn json(&self, msg: String, arrived: Instant) {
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

/// The binary WebSocket message of an overlay frame: the metadata JSON's
/// length (u32, big-endian), the metadata JSON, then the JPEG.
pub fn frame_message(meta_json: &[u8], jpeg: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 + meta_json.len() + jpeg.len());
    out.extend_from_slice(&(meta_json.len() as u32).to_be_bytes());
    out.extend_from_slice(meta_json);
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
            hub.json(format!("{{\"t\":{i}}}"), Instant::now());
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
            hub.json(i.to_string(), Instant::now());
            ok.json.recv().await.unwrap();
        }
        assert_eq!(hub.clients(), 2);
        hub.json("one too many".into(), Instant::now());
        // The stuck one is gone; the one that reads stays.
        assert_eq!(hub.clients(), 1);
        assert_eq!(ok.json.recv().await.unwrap().body.as_str(), "one too many");
        drop(stuck);
        // A client whose socket closed is gone without anything published.
        let gone = hub.subscribe();
        assert_eq!(hub.clients(), 2);
        drop(gone);
        assert_eq!(hub.clients(), 1);
        assert_eq!(frame_message(b"{}", b"JPG"), b"\0\0\0\x02{}JPG");
    }

    #[tokio::test]
    async fn stats_count_what_was_sent_and_the_frames_a_newer_one_replaced() {
        let hub = Hub::default();
        let mut sub = hub.subscribe();
        let t0 = Instant::now();
        for i in 0..3 {
            hub.frame(vec![i], t0);
        }
        hub.json("{}".into(), t0);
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
}
