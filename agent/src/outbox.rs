//! The agent's publications to the ground station, put off the control
//! loop.
//!
//! Events, proposals and progress must arrive, so they are put reliably and
//! block under congestion ([`rowpilot_bus::put`]). Over a congested radio or
//! LTE link that wait can last seconds (Zenoh closes a link blocked for 5 s
//! by default), while the control loop must go on streaming set-points at
//! 20 Hz whatever the ground link does: PX4 leaves OFFBOARD after
//! COM_OF_LOSS_T (1 s) without them. [`Outbox`] hands every publication to
//! one thread that puts them in the order given; the control loop only
//! sends on a channel. Telemetry is a state, superseded by the next one: of
//! the telemetry waiting on one key only the newest is put, and it is put
//! dropping under congestion.
//!
//! Numbered payloads (telemetry, events) get their sequence number here, in
//! the order they are put, one count per key: a gap the station sees is
//! then a message lost on the way, not one superseded before it left.

use std::collections::HashMap;
use std::sync::mpsc::{self, Receiver, Sender};
use std::thread::JoinHandle;

use rowpilot_bus::zenoh::qos::CongestionControl;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_core::protocol::{self, Numbered, Payload};

/// A payload's bytes, or how to make them once its number is known.
enum Body {
    Encoded(Vec<u8>),
    Numbered(Box<dyn FnOnce(u64) -> Vec<u8> + Send>),
}

impl Body {
    fn of<P: Payload>(p: &P) -> Self {
        Body::Encoded(protocol::encode(p))
    }

    fn numbered<P: Numbered + Send + 'static>(mut p: P) -> Self {
        Body::Numbered(Box::new(move |seq| {
            p.set_seq(seq);
            protocol::encode(&p)
        }))
    }
}

/// A publication waiting for the publisher thread.
enum Outgoing {
    /// Put reliably, in order, blocking under congestion.
    MustArrive { key: String, body: Body },
    /// Put dropping under congestion; skipped when a newer one for the same
    /// key is already waiting.
    Latest { key: String, body: Body },
}

/// What the publisher thread did, for the run's summary.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct OutboxStats {
    /// Publications put.
    pub put: u64,
    /// Telemetry skipped because a newer one was waiting.
    pub superseded: u64,
    /// Puts Zenoh refused (a closed session).
    pub failed: u64,
}

/// The sending side; clone it for each thread that publishes. The thread
/// ends when every clone is dropped, after putting what is waiting.
#[derive(Clone)]
pub struct Outbox {
    tx: Sender<Outgoing>,
}

impl Outbox {
    /// Starts the publisher thread on `session`.
    pub fn spawn(session: Session) -> (Outbox, JoinHandle<OutboxStats>) {
        let (tx, rx) = mpsc::channel();
        let handle = std::thread::spawn(move || publish_all(&session, rx));
        (Outbox { tx }, handle)
    }

    /// `payload` on `key`, reliably and in order with the other
    /// [`Outbox::must_arrive`] publications. Never waits.
    pub fn must_arrive<P: Payload>(&self, key: &str, payload: &P) {
        let _ = self.tx.send(Outgoing::MustArrive {
            key: key.to_string(),
            body: Body::of(payload),
        });
    }

    /// As [`Outbox::must_arrive`], numbered in the order put on `key`.
    pub fn must_arrive_numbered<P: Numbered + Send + 'static>(&self, key: &str, payload: P) {
        let _ = self.tx.send(Outgoing::MustArrive {
            key: key.to_string(),
            body: Body::numbered(payload),
        });
    }

    /// `payload` on `key`, a state that the next one supersedes, as it is
    /// (not numbered). Never waits.
    pub fn state<P: Payload>(&self, key: &str, payload: &P) {
        let _ = self.tx.send(Outgoing::Latest {
            key: key.to_string(),
            body: Body::of(payload),
        });
    }

    /// `payload` on `key`, a state that the next one supersedes, numbered
    /// in the order put on `key` (a superseded one takes no number). Never
    /// waits.
    pub fn latest<P: Numbered + Send + 'static>(&self, key: &str, payload: P) {
        let _ = self.tx.send(Outgoing::Latest {
            key: key.to_string(),
            body: Body::numbered(payload),
        });
    }
}

fn publish_all(session: &Session, rx: Receiver<Outgoing>) -> OutboxStats {
    let mut stats = OutboxStats::default();
    let mut numbers: HashMap<String, u64> = HashMap::new();
    while let Ok(first) = rx.recv() {
        let batch: Vec<Outgoing> = std::iter::once(first).chain(rx.try_iter()).collect();
        let keep = to_put(&batch);
        stats.superseded += (batch.len() - keep.len()) as u64;
        let mut batch: Vec<Option<Outgoing>> = batch.into_iter().map(Some).collect();
        for o in keep.into_iter().filter_map(|i| batch[i].take()) {
            let (key, body, congestion) = match o {
                Outgoing::MustArrive { key, body } => (key, body, CongestionControl::Block),
                Outgoing::Latest { key, body } => (key, body, CongestionControl::Drop),
            };
            let payload = match body {
                Body::Encoded(bytes) => bytes,
                Body::Numbered(encode) => {
                    let n = numbers.entry(key.clone()).or_insert(0);
                    *n += 1;
                    encode(*n)
                }
            };
            match session
                .put(key, payload)
                .congestion_control(congestion)
                .wait()
            {
                Ok(()) => stats.put += 1,
                Err(_) => stats.failed += 1,
            }
        }
    }
    stats
}

/// The indices in `batch` to put, in order: every must-arrive publication,
/// and of the [`Outgoing::Latest`] ones on a key only the last.
fn to_put(batch: &[Outgoing]) -> Vec<usize> {
    (0..batch.len())
        .filter(|&i| match &batch[i] {
            Outgoing::MustArrive { .. } => true,
            Outgoing::Latest { key, .. } => !batch[i + 1..]
                .iter()
                .any(|n| matches!(n, Outgoing::Latest { key: k, .. } if k == key)),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rowpilot_bus::BusConfig;
    use rowpilot_core::protocol::{Event, EventKind};
    use std::time::Duration;

    fn event(i: usize) -> Event {
        Event {
            v: Event::VERSION,
            time_s: i as f64,
            kind: EventKind::Info,
            message: format!("event {i}"),
            ref_id: None,
            seq: 0,
        }
    }

    #[test]
    fn of_the_states_waiting_only_the_newest_per_key_is_put_and_nothing_else_is_skipped() {
        let latest = |k: &str, n: u8| Outgoing::Latest {
            key: k.into(),
            body: Body::Encoded(vec![n]),
        };
        let must = |n: u8| Outgoing::MustArrive {
            key: "e".into(),
            body: Body::Encoded(vec![n]),
        };
        let batch = [
            latest("a", 1),
            must(1),
            latest("b", 1),
            latest("a", 2),
            must(2),
            must(3),
            latest("a", 3),
        ];
        assert_eq!(to_put(&batch), [1, 2, 4, 5, 6]);
        assert_eq!(to_put(&[]), Vec::<usize>::new());
        assert_eq!(to_put(&[must(1), must(1)]), [0, 1]);
    }

    #[test]
    fn events_arrive_in_order_over_zenoh() {
        // Two real Zenoh peers on loopback: the outbox's and a listener's.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .unwrap()
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let listener = rowpilot_bus::open(&BusConfig::peer(&[endpoint.as_str()], &[])).unwrap();
        let events = listener
            .declare_subscriber("test/outbox/event")
            .wait()
            .unwrap();
        let states = listener
            .declare_subscriber("test/outbox/state")
            .wait()
            .unwrap();
        let session = rowpilot_bus::open(&BusConfig::peer(&[], &[endpoint.as_str()])).unwrap();
        // The subscriptions are known to the publishing peer once a put
        // reaches them.
        let (outbox, publisher) = Outbox::spawn(session);
        let mut warm = 0;
        while events
            .recv_timeout(Duration::from_millis(200))
            .unwrap()
            .is_none()
        {
            outbox.must_arrive_numbered("test/outbox/event", event(0));
            warm += 1;
            assert!(warm < 50, "the listener never heard the outbox");
        }

        for i in 1..=200 {
            outbox.latest("test/outbox/state", event(i));
            if i % 50 == 0 {
                outbox.must_arrive_numbered("test/outbox/event", event(i));
            }
        }
        drop(outbox);
        let stats = publisher.join().expect("publisher thread");

        let mut got = Vec::new();
        let mut numbers = Vec::new();
        while let Ok(Some(s)) = events.recv_timeout(Duration::from_secs(5)) {
            let e: Event = rowpilot_bus::decode_sample(&s).unwrap();
            // A warm-up event may still have been on its way.
            if e.time_s > 0.0 {
                got.push(e.time_s as usize);
                numbers.push(e.seq);
            }
            if got.len() == 4 {
                break;
            }
        }
        assert_eq!(got, [50, 100, 150, 200], "every event, in order");
        // Numbered after the `warm` warm-up events, one by one.
        let first = warm as u64 + 1;
        assert_eq!(numbers, [first, first + 1, first + 2, first + 3]);
        // States are dropped under congestion by design, so only their
        // order is asserted here; which are put is `to_put`'s test.
        let mut seen = Vec::new();
        let mut state_numbers = Vec::new();
        while let Ok(Some(s)) = states.recv_timeout(Duration::from_millis(500)) {
            let e: Event = rowpilot_bus::decode_sample(&s).unwrap();
            seen.push(e.time_s as usize);
            state_numbers.push(e.seq);
        }
        assert!(!seen.is_empty(), "no state crossed");
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
        // A superseded state takes no number: those put count 1, 2, 3, ...
        assert!(
            state_numbers.windows(2).all(|w| w[0] < w[1]) && state_numbers[0] >= 1,
            "{state_numbers:?}"
        );
        assert!(*state_numbers.last().unwrap() <= 200 - stats.superseded);
        assert_eq!(stats.failed, 0);
        assert_eq!(
            stats.put + stats.superseded,
            warm as u64 + 200 + 4,
            "{stats:?}"
        );
    }
}
