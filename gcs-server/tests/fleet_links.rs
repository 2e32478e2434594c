//! A fleet through the station's own Zenoh router: the real server in
//! router mode, vehicle stand-ins as Zenoh clients speaking core's wire
//! types, a real WebSocket client as the browser. Two calm vehicles send
//! numbered telemetry and events at a known rate while a third floods
//! (telemetry at 100 times that rate, malformed payloads, an event storm)
//! and a fourth is killed half-way: the calm ones' telemetry and events all
//! arrive, at their rate, with no gap near a second; the flood is cut to
//! its budget and counted; the killed one is marked offline.

mod common;

use common::{bearer_token, free_port};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use reqwest::Client;
use rowpilot_bus::zenoh::qos::CongestionControl;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_bus::{BusConfig, BusMode};
use rowpilot_core::protocol::{self, Event, EventKind, Payload, Topic, VehicleId};
use rowpilot_gcs::store::Store;
use serde_json::Value;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

/// The calm vehicles' telemetry rate (a SITL's 10 Hz at 5x), Hz.
const RATE_HZ: f64 = 50.0;
/// How long the calm vehicles send.
const SEND: Duration = Duration::from_secs(8);

fn event(t: f64, seq: u64) -> Event {
    Event {
        v: Event::VERSION,
        time_s: t,
        kind: EventKind::Info,
        message: format!("event {seq}"),
        ref_id: None,
        seq,
    }
}

fn client(endpoint: &str) -> Session {
    rowpilot_bus::open(&BusConfig {
        mode: BusMode::Client,
        ..BusConfig::peer(&[], &[endpoint])
    })
    .unwrap()
}

/// What a stand-in sent.
#[derive(Debug, Default, Clone, Copy)]
struct Sent {
    telemetry: u64,
    events: u64,
    malformed: u64,
}

/// A calm vehicle: telemetry at [`RATE_HZ`] and an event every 10th, for
/// `duration` (or until `stop`), numbered as the agent's outbox does.
fn calm(endpoint: String, id: &str, duration: Duration) -> std::thread::JoinHandle<Sent> {
    let id = VehicleId::new(id).unwrap();
    std::thread::spawn(move || {
        let s = client(&endpoint);
        let _alive = s
            .liveliness()
            .declare_token(id.key(Topic::Alive))
            .wait()
            .unwrap();
        let mut sent = Sent::default();
        let t0 = Instant::now();
        let period = Duration::from_secs_f64(1.0 / RATE_HZ);
        while t0.elapsed() < duration {
            let t = t0.elapsed().as_secs_f64();
            sent.telemetry += 1;
            s.put(
                id.key(Topic::Telemetry),
                protocol::encode(&common::telemetry(t, sent.telemetry)),
            )
            .congestion_control(CongestionControl::Drop)
            .wait()
            .unwrap();
            if sent.telemetry.is_multiple_of(10) {
                sent.events += 1;
                rowpilot_bus::put(&s, &id.key(Topic::Event), &event(t, sent.events)).unwrap();
            }
            // Paced on the schedule, not on the last send.
            let next = period * sent.telemetry as u32;
            std::thread::sleep(next.saturating_sub(t0.elapsed()));
        }
        // Let the last puts leave before the session closes.
        std::thread::sleep(Duration::from_millis(300));
        sent
    })
}

/// The flooding vehicle: telemetry as fast as it goes (at least 100 times
/// [`RATE_HZ`]), one malformed payload in ten, an event storm.
fn flood(endpoint: String, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<Sent> {
    let id = VehicleId::new("flood").unwrap();
    std::thread::spawn(move || {
        let s = client(&endpoint);
        let _alive = s
            .liveliness()
            .declare_token(id.key(Topic::Alive))
            .wait()
            .unwrap();
        let mut sent = Sent::default();
        let t0 = Instant::now();
        let mut n = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let t = t0.elapsed().as_secs_f64();
            n += 1;
            let (key, body) = if n.is_multiple_of(10) {
                sent.malformed += 1;
                (
                    id.key(Topic::Telemetry),
                    b"{\"v\":1,\"time_s\":\"soon\"}".to_vec(),
                )
            } else if n % 10 == 5 {
                sent.events += 1;
                (
                    id.key(Topic::Event),
                    protocol::encode(&event(t, sent.events)),
                )
            } else {
                sent.telemetry += 1;
                (
                    id.key(Topic::Telemetry),
                    protocol::encode(&common::telemetry(t, sent.telemetry)),
                )
            };
            s.put(key, body)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .unwrap();
            if n.is_multiple_of(64) {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
        sent
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flooding_or_killed_vehicle_does_not_disturb_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gcs.db");
    {
        let mut s = Store::open(&db).unwrap();
        let hash = rowpilot_gcs::auth::hash_password("secret-password");
        s.add_user("olga", "operator", &hash).unwrap();
    }
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let server = rowpilot_gcs::start(rowpilot_gcs::Config {
        db,
        listen: "127.0.0.1:0".parse().unwrap(),
        web: None,
        zenoh: Some(BusConfig {
            mode: BusMode::Router,
            ..BusConfig::peer(&[&endpoint], &[])
        }),
    })
    .await
    .unwrap();
    let base = format!("http://{}", server.addr);
    let http = Client::new();
    let token = bearer_token(&http, &base, "olga", "secret-password").await;
    let get = |path: &str| {
        let (http, token, url) = (http.clone(), token.clone(), format!("{base}{path}"));
        async move {
            let r = http.get(url).bearer_auth(token).send().await.unwrap();
            assert!(r.status().is_success(), "{}", r.status());
            r.json::<Value>().await.unwrap()
        }
    };

    // The browser: counts the calm vehicles' live telemetry.
    let mut rq = format!("ws://{}/api/ws", server.addr)
        .into_client_request()
        .unwrap();
    rq.headers_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(rq).await.unwrap();
    let browser = tokio::spawn(async move {
        let mut seen = std::collections::HashMap::<String, u64>::new();
        while let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(3), ws.next()).await {
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "telemetry" {
                    *seen
                        .entry(v["vehicle"].as_str().unwrap().into())
                        .or_default() += 1;
                }
            }
        }
        seen
    });

    let stop = Arc::new(AtomicBool::new(false));
    let calm1 = calm(endpoint.clone(), "calm-1", SEND);
    let calm2 = calm(endpoint.clone(), "calm-2", SEND);
    let killed = calm(endpoint.clone(), "killed", SEND / 2);
    let flooder = flood(endpoint.clone(), stop.clone());
    let calm1 = tokio::task::spawn_blocking(move || calm1.join().unwrap());
    let calm2 = tokio::task::spawn_blocking(move || calm2.join().unwrap());
    let killed = tokio::task::spawn_blocking(move || killed.join().unwrap());
    // The rate over the last 5 s, read while the calm ones still send.
    tokio::time::sleep(SEND - Duration::from_millis(500)).await;
    let during = get("/api/vehicles/links").await;
    let (c1, c2, k) = (
        calm1.await.unwrap(),
        calm2.await.unwrap(),
        killed.await.unwrap(),
    );
    stop.store(true, Ordering::Relaxed);
    let f = tokio::task::spawn_blocking(move || flooder.join().unwrap())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let links = get("/api/vehicles/links").await;
    let link = |all: &Value, v: &str| {
        all.as_array()
            .unwrap()
            .iter()
            .find(|l| l["vehicle"] == v)
            .unwrap_or_else(|| panic!("no link for {v}: {all}"))
            .clone()
    };
    let secs = f.telemetry as f64 / SEND.as_secs_f64();
    assert!(
        secs >= 100.0 * RATE_HZ,
        "the flood sent only {secs:.0} telemetry a second: {f:?}"
    );
    for (v, sent) in [("calm-1", c1), ("calm-2", c2), ("killed", k)] {
        let l = link(&links, v);
        assert_eq!(l["telemetry"]["received"], sent.telemetry, "{v}: {l}");
        assert_eq!(l["telemetry"]["lost"], 0, "{v}: {l}");
        assert_eq!(l["events"]["received"], sent.events, "{v}: {l}");
        assert_eq!(l["events"]["lost"], 0, "{v}: {l}");
        assert_eq!(l["over_budget"], 0, "{v}: {l}");
        let gap = l["worst_gap_s"].as_f64().unwrap();
        assert!(gap < 1.0, "{v}: worst gap {gap} s: {l}");
    }
    for v in ["calm-1", "calm-2"] {
        let hz = link(&during, v)["telemetry_hz"].as_f64().unwrap();
        assert!(
            (hz - RATE_HZ).abs() <= 0.05 * RATE_HZ,
            "{v}: {hz} Hz at the station, {RATE_HZ} sent"
        );
    }
    let fl = link(&links, "flood");
    assert!(fl["over_budget"].as_u64().unwrap() > 0, "{fl}");
    assert!(fl["refused"].as_u64().unwrap() > 0, "{fl}");
    let read = fl["telemetry"]["received"].as_u64().unwrap();
    assert!(read < f.telemetry, "{fl}");

    // The killed vehicle is offline, the calm ones went offline when they
    // stopped (their sessions closed), and the browser kept up with both.
    let vehicles = get("/api/vehicles").await;
    let alive = |v: &str| {
        vehicles
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["id"] == v)
            .map(|x| x["alive"].clone())
    };
    assert_eq!(alive("killed"), Some(Value::Bool(false)), "{vehicles}");
    let seen = browser.await.unwrap();
    for (v, sent) in [("calm-1", c1), ("calm-2", c2)] {
        assert_eq!(seen.get(v).copied(), Some(sent.telemetry), "{v}: {seen:?}");
    }
}
