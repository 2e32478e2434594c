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

use std::sync::{Arc, Mutex};

use tokio::sync::{mpsc, watch};

/// JSON messages a client may have queued before it is dropped.
pub const JSON_QUEUE: usize = 4096;

struct Client {
    json: mpsc::Sender<Arc<str>>,
    frame: watch::Sender<Option<Arc<Vec<u8>>>>,
}

/// The fan-out hub, shared by the bridge (publishing) and the WebSocket
/// handlers (one subscription each).
#[derive(Clone, Default)]
pub struct Hub {
    clients: Arc<Mutex<Vec<Client>>>,
}

/// One client's receiving ends.
pub struct Subscription {
    pub json: mpsc::Receiver<Arc<str>>,
    pub frame: watch::Receiver<Option<Arc<Vec<u8>>>>,
}

impl Hub {
    pub fn subscribe(&self) -> Subscription {
        let (jt, jr) = mpsc::channel(JSON_QUEUE);
        let (ft, fr) = watch::channel(None);
        self.lock().push(Client {
            json: jt,
            frame: ft,
        });
        Subscription {
            json: jr,
            frame: fr,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Client>> {
        self.clients.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Queues a JSON message for every client; clients whose queue is full
    /// or closed are dropped (their socket then closes).
    pub fn json(&self, msg: String) {
        let msg: Arc<str> = msg.into();
        self.lock().retain(|c| c.json.try_send(msg.clone()).is_ok());
    }

    /// Offers an overlay frame to every client, replacing one not yet sent.
    pub fn frame(&self, bytes: Vec<u8>) {
        let bytes = Arc::new(bytes);
        self.lock().retain(|c| {
            c.frame.send_replace(Some(bytes.clone()));
            !c.json.is_closed()
        });
    }

    pub fn clients(&self) -> usize {
        self.lock().len()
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
            hub.json(format!("{{\"t\":{i}}}"));
            hub.frame(vec![i as u8]);
            // The fast client reads as it goes.
            assert_eq!(&*fast.json.recv().await.unwrap(), format!("{{\"t\":{i}}}"));
            fast.frame.changed().await.unwrap();
            assert_eq!(
                fast.frame.borrow_and_update().as_deref(),
                Some(&vec![i as u8])
            );
        }
        // The slow one reads late: all 100 JSON messages, in order...
        for i in 0..100 {
            assert_eq!(&*slow.json.recv().await.unwrap(), format!("{{\"t\":{i}}}"));
        }
        // ...and only the newest frame.
        assert_eq!(slow.frame.borrow_and_update().as_deref(), Some(&vec![99u8]));
        assert!(!slow.frame.has_changed().unwrap());
    }

    #[tokio::test]
    async fn a_client_that_falls_a_queue_behind_is_dropped_not_skipped() {
        let hub = Hub::default();
        let stuck = hub.subscribe();
        let mut ok = hub.subscribe();
        for i in 0..JSON_QUEUE {
            hub.json(i.to_string());
            ok.json.recv().await.unwrap();
        }
        assert_eq!(hub.clients(), 2);
        hub.json("one too many".into());
        // The stuck one is gone; the one that reads stays.
        assert_eq!(hub.clients(), 1);
        assert_eq!(&*ok.json.recv().await.unwrap(), "one too many");
        drop(stuck);
        assert_eq!(frame_message(b"{}", b"JPG"), b"\0\0\0\x02{}JPG");
    }
}
