//! The Zenoh bridge with a real agent stand-in: a second Zenoh peer on
//! loopback built on core's wire types, the real server, a real WebSocket
//! client. Every wait is a bounded poll on an observable state, never a
//! sleep-and-hope (a subscription reaches the other peer asynchronously).

mod common;

use common::{bearer_token, free_port};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use reqwest::{Client, StatusCode};
use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::BusConfig;
use rowpilot_core::protocol::{
    Decision, Event, EventKind, MissionMsg, MissionState, Progress, Proposal, Topic, VehicleId,
};
use rowpilot_core::MapCorrection;
use rowpilot_gcs::store::Store;
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

type Subscriber = rowpilot_bus::zenoh::pubsub::Subscriber<
    rowpilot_bus::zenoh::handlers::FifoChannelHandler<rowpilot_bus::zenoh::sample::Sample>,
>;

/// The next sample queued on `sub`, decoded; `None` when none is queued.
fn next<P: rowpilot_core::protocol::Payload>(sub: &Subscriber) -> Option<P> {
    sub.try_recv()
        .ok()
        .flatten()
        .map(|s| rowpilot_bus::decode_sample(&s).unwrap())
}

/// Polls `f` every 50 ms for at most 10 s.
async fn until<T>(what: &str, mut f: impl AsyncFnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn agents_are_discovered_sent_missions_and_their_proposals_decided_and_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gcs.db");
    {
        let mut s = Store::open(&db).unwrap();
        let hash = rowpilot_gcs::auth::hash_password("secret-password");
        s.add_user("olga", "operator", &hash).unwrap();
    }
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let server = rowpilot_gcs::start(rowpilot_gcs::Config {
        db: db.clone(),
        listen: "127.0.0.1:0".parse().unwrap(),
        web: None,
        zenoh: Some(BusConfig::peer(&[&endpoint], &[])),
    })
    .await
    .unwrap();
    let base = format!("http://{}", server.addr);
    let http = Client::new();
    let token = bearer_token(&http, &base, "olga", "secret-password").await;
    let get = |path: String| {
        let (http, token) = (http.clone(), token.clone());
        async move {
            let r = http.get(path).bearer_auth(token).send().await.unwrap();
            r.json::<Value>().await.unwrap()
        }
    };
    let post = |path: String, body: Value| {
        let (http, token) = (http.clone(), token.clone());
        async move {
            let r = http
                .post(path)
                .bearer_auth(token)
                .json(&body)
                .send()
                .await
                .unwrap();
            (r.status(), r.json::<Value>().await.unwrap())
        }
    };

    // A plant and a planned mission to send.
    let (st, _) = post(
        format!("{base}/api/plants"),
        json!({"name": "p", "origin": {"lat_deg": 45.0, "lon_deg": 9.0, "alt_m": 120.0},
               "heading_deg": 0.0, "rows": 2, "length_m": 50.0, "pitch_m": 6.0, "width_m": 2.0}),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, _) = post(
        format!("{base}/api/missions"),
        json!({"plant_id": 1, "params": {"camera": {"sensor_width_mm": 13.2, "focal_mm": 8.8,
               "width_px": 5472, "height_px": 3648}, "height_m": 12.0}}),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED);

    // The WebSocket client.
    let mut rq = format!("ws://{}/api/ws", server.addr)
        .into_client_request()
        .unwrap();
    rq.headers_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(rq).await.unwrap();

    // The agent stand-in: a peer connecting to the server's endpoint.
    let agent = rowpilot_bus::open(&BusConfig::peer(&[], &[&endpoint])).unwrap();
    let vid = VehicleId::new("uav-1").unwrap();
    let token_alive = agent
        .liveliness()
        .declare_token(vid.key(Topic::Alive))
        .wait()
        .unwrap();
    until("the vehicle to be discovered", async || {
        let v = get(format!("{base}/api/vehicles")).await;
        (v[0]["id"] == "uav-1" && v[0]["alive"] == true).then_some(())
    })
    .await;

    // Sending the mission: the agent receives core's Mission.
    let missions = agent
        .declare_subscriber(vid.key(Topic::Mission))
        .wait()
        .unwrap();
    let decisions = agent
        .declare_subscriber(vid.key(Topic::Decision))
        .wait()
        .unwrap();
    let msg: MissionMsg = until("the mission to reach the agent", async || {
        let (st, r) = post(
            format!("{base}/api/vehicles/uav-1/mission"),
            json!({"mission_id": 1}),
        )
        .await;
        assert_eq!(st, StatusCode::OK, "{r}");
        tokio::time::sleep(Duration::from_millis(100)).await;
        next(&missions)
    })
    .await;
    assert_eq!(msg.mission.id, "m1");
    assert_eq!(msg.mission.rows.len(), 2);
    let (st, e) = post(
        format!("{base}/api/vehicles/a b/mission"),
        json!({"mission_id": 1}),
    )
    .await;
    assert_eq!(st, StatusCode::BAD_REQUEST, "{e}");
    let (st, e) = post(
        format!("{base}/api/vehicles/uav-1/command"),
        json!({"command": "fly"}),
    )
    .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");

    // Telemetry goes live to the browser and into the flight's track.
    let mut t = 0.0;
    let live: Value = until("telemetry on the WebSocket", async || {
        t += 1.5;
        rowpilot_bus::put(&agent, &vid.key(Topic::Telemetry), &common::telemetry(t, 0)).unwrap();
        match tokio::time::timeout(Duration::from_millis(100), ws.next()).await {
            Ok(Some(Ok(Message::Text(m)))) => {
                let v: Value = serde_json::from_str(&m).unwrap();
                (v["type"] == "telemetry").then_some(v)
            }
            _ => None,
        }
    })
    .await;
    assert_eq!(live["vehicle"], "uav-1");
    assert_eq!(live["data"]["row_id"], "R1");
    // What reached the socket was timed from its Zenoh arrival.
    let stats = get(format!("{base}/api/live/stats")).await;
    assert_eq!(stats["clients"], 1, "{stats}");
    assert!(stats["json"]["sent"].as_u64().unwrap() >= 1, "{stats}");
    assert!(stats["json"]["p99_ms"].as_f64().unwrap() > 0.0, "{stats}");
    let flights = get(format!("{base}/api/flights")).await;
    let flight = flights[0]["id"].as_i64().unwrap();
    until("the track to be stored", async || {
        let track = get(format!("{base}/api/flights/{flight}/track")).await;
        (!track.as_array().unwrap().is_empty()).then_some(())
    })
    .await;

    // A proposal is stored; the decision is stored, then published; the
    // agent's acknowledgement is recorded.
    let p = Proposal {
        v: 1,
        id: "p-7".into(),
        time_s: 30.0,
        mission_id: "m1".into(),
        correction: MapCorrection {
            north_m: 0.8,
            east_m: 0.3,
            rotation_deg: 0.5,
            sigma_north_m: 0.1,
            sigma_east_m: 0.1,
            sigma_rotation_deg: 0.05,
            rows_used: 2,
        },
        magnitude_m: 1.1,
        needs_approval: true,
    };
    rowpilot_bus::put(&agent, &vid.key(Topic::Proposal), &p).unwrap();
    let row: i64 = until("the proposal to be stored", async || {
        let ps = get(format!("{base}/api/proposals")).await;
        ps[0]["id"].as_i64()
    })
    .await;
    let (st, d) = post(
        format!("{base}/api/proposals/{row}/decision"),
        json!({"approved": true, "comment": "ok"}),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{d}");
    assert_eq!(d["published"], true, "{d}");
    let got: Decision = until("the decision to reach the agent", async || next(&decisions)).await;
    assert_eq!(got.proposal_id, "p-7");
    assert!(got.approved);
    assert_eq!(got.operator, "olga");
    let ack = Event {
        v: 1,
        time_s: 31.0,
        kind: EventKind::DecisionReceived,
        message: "decision on p-7 received".into(),
        ref_id: Some("p-7".into()),
        seq: 0,
    };
    rowpilot_bus::put(&agent, &vid.key(Topic::Event), &ack).unwrap();
    let d = until("the acknowledgement", async || {
        let p = get(format!("{base}/api/proposals/{row}")).await;
        (!p["decision"]["acknowledged_at"].is_null()).then_some(p["decision"].clone())
    })
    .await;
    assert!(!d["published_at"].is_null());
    assert!(d["corrected_plant_version"].is_i64());

    // The report has the row flown; the agent's `done` closes the flight.
    let report = get(format!("{base}/api/flights/{flight}/report")).await;
    assert_eq!(report["rows"][0]["row_id"], "R1");
    let done = Progress {
        v: 1,
        time_s: 60.0,
        mission_id: Some("m1".into()),
        state: MissionState::Done,
        row_index: None,
        row_id: None,
        rows_total: 2,
        rows_done: 2,
        along_m: None,
    };
    rowpilot_bus::put(&agent, &vid.key(Topic::Progress), &done).unwrap();
    until("the flight to end", async || {
        let f = get(format!("{base}/api/flights")).await;
        (f[0]["state"] == "done" && !f[0]["ended_at"].is_null()).then_some(())
    })
    .await;

    // A second proposal, then the agent leaves: its token goes, the
    // vehicle is no longer alive.
    let p8 = Proposal {
        id: "p-8".into(),
        ..p.clone()
    };
    rowpilot_bus::put(&agent, &vid.key(Topic::Proposal), &p8).unwrap();
    let row8: i64 = until("the second proposal to be stored", async || {
        let ps = get(format!("{base}/api/proposals?status=pending")).await;
        ps[0]["id"].as_i64()
    })
    .await;
    drop(token_alive);
    drop(decisions);
    agent.close().wait().unwrap();
    until("the vehicle to be gone", async || {
        let v = get(format!("{base}/api/vehicles")).await;
        (v[0]["alive"] == false).then_some(())
    })
    .await;
    // Decided while the agent is away: stored; the put reaches nobody.
    let (st, d) = post(
        format!("{base}/api/proposals/{row8}/decision"),
        json!({"approved": false, "comment": "decided offline"}),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{d}");
    // The agent comes back: the unacknowledged decision is sent again, the
    // acknowledged one (p-7) is not.
    let agent = rowpilot_bus::open(&BusConfig::peer(&[], &[&endpoint])).unwrap();
    let decisions = agent
        .declare_subscriber(vid.key(Topic::Decision))
        .wait()
        .unwrap();
    let _alive = agent
        .liveliness()
        .declare_token(vid.key(Topic::Alive))
        .wait()
        .unwrap();
    let got: Decision = until("the offline decision to be re-sent", async || {
        next(&decisions)
    })
    .await;
    assert_eq!(got.proposal_id, "p-8");
    assert!(!got.approved);
    assert_eq!(got.comment, "decided offline");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        next::<Decision>(&decisions).is_none(),
        "p-7 was acknowledged: not re-sent"
    );
    server.task.abort();
}

#[test]
fn the_flight_report_sums_line_lost_time_and_cross_track_per_row() {
    let track: Vec<rowpilot_gcs::store::TrackPoint> = serde_json::from_value(json!([
        json!({"time_s": 0.0, "row_id": "R1", "cross_track_m": 0.3, "line_lost": false, "ned": [0.0, 0.0, -10.0]}),
        json!({"time_s": 1.0, "row_id": "R1", "cross_track_m": -0.4, "line_lost": true, "ned": [0.0, 0.0, -10.0]}),
        json!({"time_s": 3.0, "row_id": "R1", "cross_track_m": null, "line_lost": true, "ned": [0.0, 0.0, -10.0]}),
        json!({"time_s": 4.0, "row_id": "R2", "cross_track_m": 0.1, "line_lost": false, "ned": [0.0, 0.0, -10.0]}),
        json!({"time_s": 5.0, "row_id": null, "cross_track_m": null, "line_lost": false, "ned": [0.0, 0.0, -10.0]}),
    ]))
    .unwrap();
    let events = vec![
        (
            2.0,
            "correction_applied".to_string(),
            "moved 0.8 m".to_string(),
            Some("p-7".to_string()),
        ),
        (2.5, "row_done".to_string(), "R1".to_string(), None),
    ];
    // As the API answers it.
    let r = serde_json::to_value(rowpilot_gcs::http::flights::flight_report(
        3, &track, &events,
    ))
    .unwrap();
    assert_eq!(r["rows"][0]["row_id"], "R1");
    assert_eq!(r["rows"][0]["line_lost_s"], 3.0); // 1 -> 3 and 3 -> 4
    assert!((r["rows"][0]["cross_track_rms_m"].as_f64().unwrap() - 0.125f64.sqrt()).abs() < 1e-12);
    assert_eq!(r["rows"][1]["cross_track"][0][1], 0.1);
    assert_eq!(r["line_lost_s"], 3.0);
    assert_eq!(r["corrections"].as_array().unwrap().len(), 1);
    assert_eq!(r["corrections"][0]["ref_id"], "p-7");
    // Every event of the flight is in the report, corrections among them.
    let kinds: Vec<&str> = r["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["kind"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["correction_applied", "row_done"]);
}
