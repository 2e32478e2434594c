//! Hostile input against the real server on loopback: each test sends
//! what an attacker (or a broken tool) would, and shows the server
//! answering it clearly and staying up for everyone else (`/api/health`
//! and ordinary reads still answer while it runs).

mod common;

use std::time::{Duration, Instant};

use common::bearer_token;
use reqwest::{Client, StatusCode};
use rowpilot_gcs::store::Store;
use serde_json::{json, Value};

struct Server {
    base: String,
    http: Client,
    _dir: tempfile::TempDir,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl Server {
    async fn start() -> Self {
        Self::with(rowpilot_gcs::Limits::default()).await
    }

    async fn with(limits: rowpilot_gcs::Limits) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("gcs.db");
        {
            let mut s = Store::open(&db).unwrap();
            let hash = rowpilot_gcs::auth::hash_password("secret-password");
            s.add_user("olga", "operator", &hash).unwrap();
            s.add_user("vic", "viewer", &hash).unwrap();
        }
        let r = rowpilot_gcs::start_with(
            rowpilot_gcs::Config {
                db,
                listen: "127.0.0.1:0".parse().unwrap(),
                web: None,
                zenoh: None,
            },
            limits,
        )
        .await
        .unwrap();
        Self {
            base: format!("http://{}", r.addr),
            http: Client::new(),
            _dir: dir,
            task: r.task,
        }
    }

    async fn token(&self, user: &str) -> String {
        bearer_token(&self.http, &self.base, user, "secret-password").await
    }

    /// POSTs `body` with its content type; status and body text.
    async fn post(&self, path: &str, token: &str, ct: &str, body: String) -> (StatusCode, String) {
        let r = self
            .http
            .post(format!("{}{path}", self.base))
            .bearer_auth(token)
            .header("content-type", ct)
            .body(body)
            .send()
            .await
            .unwrap();
        (r.status(), r.text().await.unwrap())
    }

    /// `GET /api/health`: whether it answered 200, and how long it took.
    async fn health(&self) -> (bool, Duration) {
        let t = Instant::now();
        let ok = self
            .http
            .get(format!("{}/api/health", self.base))
            .timeout(Duration::from_secs(30))
            .send()
            .await
            .is_ok_and(|r| r.status() == StatusCode::OK);
        (ok, t.elapsed())
    }
}

/// Polls `/api/health` and an authenticated read (`/api/plants`, which
/// checks the token in the store) until `done`; every answer's time.
async fn read_while<F: std::future::Future>(
    s: &Server,
    token: &str,
    done: F,
) -> (F::Output, Vec<Duration>) {
    tokio::pin!(done);
    let mut times = Vec::new();
    loop {
        tokio::select! {
            out = &mut done => return (out, times),
            _ = async {
                let (ok, t) = s.health().await;
                assert!(ok, "/api/health did not answer");
                let t0 = Instant::now();
                let r = s.http.get(format!("{}/api/plants", s.base)).bearer_auth(token)
                    .timeout(Duration::from_secs(60)).send().await.unwrap();
                assert_eq!(r.status(), StatusCode::OK);
                times.push(t.max(t0.elapsed()));
                tokio::time::sleep(Duration::from_millis(20)).await;
            } => {}
        }
    }
}

/// The slowest of `times`, printed with the count.
fn slowest(what: &str, times: &[Duration]) -> Duration {
    let max = times.iter().max().copied().unwrap_or_default();
    eprintln!(
        "{what}: {} reads answered meanwhile, slowest {max:?}",
        times.len()
    );
    max
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_kml_nested_thousands_deep_is_refused_and_the_server_stays_up() {
    let s = Server::start().await;
    let op = s.token("olga").await;
    for depth in [4000usize, 200_000] {
        let kml = format!(
            "<kml>{}<Placemark/>{}</kml>",
            "<Folder>".repeat(depth),
            "</Folder>".repeat(depth)
        );
        let (st, e) = s
            .post(
                "/api/plants/import",
                &op,
                "application/vnd.google-earth.kml+xml",
                kml,
            )
            .await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
        assert!(e.contains("nested more than 100 deep"), "{e}");
        assert!(s.health().await.0);
    }
    // Nested GeoJSON is refused by the JSON parser's own depth limit.
    let deep = format!("{}{}", "[".repeat(100_000), "]".repeat(100_000));
    let gj = format!(r#"{{"type":"FeatureCollection","features":{deep}}}"#);
    let (st, e) = s
        .post("/api/plants/import", &op, "application/geo+json", gj)
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(e.contains("recursion limit"), "{e}");
    assert!(s.health().await.0);
    // A KML nested within the limit still imports.
    let ok = format!(
        "<kml><Document>{}<Placemark><name>R1</name><LineString><coordinates>\
         9.0,45.0 9.0,45.001</coordinates></LineString></Placemark>{}</Document></kml>",
        "<Folder>".repeat(50),
        "</Folder>".repeat(50)
    );
    let (st, e) = s
        .post(
            "/api/plants/import?width_m=2",
            &op,
            "application/vnd.google-earth.kml+xml",
            ok,
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{e}");
    s.task.abort();
}

/// `n` north-going rows as GeoJSON centre lines: blocks of 200 rows 3 m
/// apart, 70 m long, the blocks 100 m apart northwards.
fn many_rows(n: usize) -> String {
    let features: Vec<Value> = (0..n)
        .map(|i| {
            let lon = 9.0 + (i % 200) as f64 * 3.0 / 78_850.0;
            let lat = 45.0 + (i / 200) as f64 * 100.0 / 111_130.0;
            json!({"type": "Feature", "properties": {"id": format!("R{i}"), "width_m": 2.0},
                   "geometry": {"type": "LineString",
                                "coordinates": [[lon, lat], [lon, lat + 0.00063]]}})
        })
        .collect();
    json!({"type": "FeatureCollection", "name": "huge", "features": features}).to_string()
}

fn plan_params() -> Value {
    json!({"camera": {"sensor_width_mm": 13.2, "focal_mm": 8.8, "width_px": 5472, "height_px": 3648},
           "height_m": 12.0, "battery": {"flight_time_s": 3000.0}})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_20000_row_mission_is_planned_while_other_clients_read() {
    let s = Server::start().await;
    let op = s.token("olga").await;
    let vic = s.token("vic").await;
    let (st, e) = s
        .post(
            "/api/plants/import",
            &op,
            "application/geo+json",
            many_rows(20_000),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{}", &e[..e.len().min(300)]);
    let (_, base) = read_while(&s, &vic, tokio::time::sleep(Duration::from_millis(300))).await;
    let body = json!({"plant_id": 1, "name": "all", "params": plan_params()}).to_string();
    let t = Instant::now();
    let ((st, m), times) = read_while(
        &s,
        &vic,
        s.post("/api/missions", &op, "application/json", body),
    )
    .await;
    let took = t.elapsed();
    assert_eq!(st, StatusCode::CREATED, "{}", &m[..m.len().min(300)]);
    let m: Value = serde_json::from_str(&m).unwrap();
    let stats = &m["plan"]["plan"]["stats"];
    assert_eq!(stats["rows"], 20_000);
    assert!(stats["sorties"].as_u64().unwrap() > 100, "{stats}");
    assert_eq!(m["plan"]["plan"]["sorties"][1]["mission"]["id"], "m1-s2");
    eprintln!("the 20000-row mission took {took:?}");
    let max = slowest("during the mission", &times);
    // Reads go on: never anywhere near the planning time (before the fix
    // every request waited for the whole 34-105 s plan).
    assert!(!times.is_empty());
    assert!(
        max < Duration::from_secs(5).max(slowest("baseline", &base) * 20),
        "a read waited {max:?} while the mission was planned"
    );
    // The stored mission reads back, named after its id.
    let r: Value = s
        .http
        .get(format!("{}/api/missions/1", s.base))
        .bearer_auth(&vic)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(r["plan"]["plan"]["sorties"][0]["mission"]["id"], "m1-s1");
    s.task.abort();
}

/// A closed ring of `n` corners on a circle of ~50 m about (45, 9).
fn polygon(n: usize, id: &str) -> Value {
    let ring: Vec<Value> = (0..=n)
        .map(|k| {
            let a = (k % n) as f64 / n as f64 * std::f64::consts::TAU;
            json!([9.0 + 0.0006 * a.cos(), 45.0 + 0.0004 * a.sin()])
        })
        .collect();
    json!({"type": "Feature", "properties": {"id": id},
           "geometry": {"type": "Polygon", "coordinates": [ring]}})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn polygons_of_80000_corners_are_refused_while_health_answers() {
    let s = Server::start().await;
    let op = s.token("olga").await;
    let vic = s.token("vic").await;
    let fc = json!({"type": "FeatureCollection",
                    "features": [polygon(80_000, "A"), polygon(80_000, "B")]})
    .to_string();
    let uploads = futures_util::future::join_all((0..3).map(|_| {
        s.post(
            "/api/plants/import",
            &op,
            "application/geo+json",
            fc.clone(),
        )
    }));
    let (answers, times) = read_while(&s, &vic, uploads).await;
    for (st, e) in answers {
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
        assert!(
            e.contains("feature 0 (A): the polygon has 80000 corners"),
            "{e}"
        );
    }
    assert!(!times.is_empty());
    let max = slowest("during the uploads", &times);
    assert!(max < Duration::from_secs(5), "a read waited {max:?}");
    // A footprint with a few hundred corners is still read.
    let fc = json!({"type": "FeatureCollection", "features": [polygon(400, "C")]}).to_string();
    let (st, e) = s
        .post("/api/plants/import", &op, "application/geo+json", fc)
        .await;
    assert_eq!(st, StatusCode::CREATED, "{e}");
    s.task.abort();
}

fn regular(panel_height_m: f64, alt_m: f64) -> Value {
    json!({"name": "tall", "origin": {"lat_deg": 45.0, "lon_deg": 9.0, "alt_m": alt_m},
           "heading_deg": 0.0, "rows": 3, "length_m": 60.0, "pitch_m": 6.0, "width_m": 2.0,
           "panel_height_m": panel_height_m})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn absurd_heights_and_altitudes_are_refused_where_they_enter() {
    let s = Server::start().await;
    let op = s.token("olga").await;
    let json_ct = "application/json";
    // A panel a billion metres tall, an origin at 1e300 m: refused, named.
    let (st, e) = s
        .post("/api/plants", &op, json_ct, regular(1e9, 100.0).to_string())
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(e.contains("panel_height_m: must be in [0, 30]"), "{e}");
    let (st, e) = s
        .post("/api/plants", &op, json_ct, regular(1.0, 1e300).to_string())
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(e.contains("altitude 1e300 m is outside"), "{e}");
    let line = json!({"type": "Feature", "properties": {"id": "A", "width_m": 2},
                      "geometry": {"type": "LineString", "coordinates": [[9.0, 45.0], [9.0, 45.001]]}})
    .to_string();
    for q in ["panel_height_m=1e9", "origin_alt_m=1e300"] {
        let (st, e) = s
            .post(
                &format!("/api/plants/import?{q}"),
                &op,
                "application/geo+json",
                line.clone(),
            )
            .await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{q}: {e}");
    }
    // A plant with 30 m panels (the most allowed) stores; a row edit to a
    // tall panel is refused and leaves the plant as it was.
    let (st, e) = s
        .post(
            "/api/plants",
            &op,
            json_ct,
            regular(30.0, 100.0).to_string(),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{e}");
    let r = s
        .http
        .put(format!("{}/api/plants/1/rows/R1", s.base))
        .bearer_auth(&op)
        .header("content-type", json_ct)
        .body(r#"{"panel_height_m": 1e9}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    // The mission's real altitude counts: 100 m above 30 m panels is 130 m
    // above home, over the 120 m limit, though the height asked is 100 m.
    let mut params = plan_params();
    params["height_m"] = json!(100.0);
    let body = json!({"plant_id": 1, "params": params}).to_string();
    let (st, e) = s.post("/api/missions", &op, json_ct, body).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(e.contains("130.0 m above home"), "{e}");
    params["height_m"] = json!(20.0);
    params["transit_height_m"] = json!(400.0);
    let body = json!({"plant_id": 1, "params": params}).to_string();
    let (st, e) = s.post("/api/missions", &op, json_ct, body).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(e.contains("\"field\":\"transit_height_m\""), "{e}");
    params["transit_height_m"] = json!(60.0);
    let body = json!({"plant_id": 1, "params": params}).to_string();
    let (st, m) = s.post("/api/missions", &op, json_ct, body).await;
    assert_eq!(st, StatusCode::CREATED, "{m}");
    let m: Value = serde_json::from_str(&m).unwrap();
    let top = m["plan"]["plan"]["sorties"][0]["items"]["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|i| i["params"][6].as_f64())
        .fold(0.0, f64::max);
    assert_eq!(top, 60.0);

    // A WPL whose home altitude is `inf` is refused (it would be stored as
    // null and break every export); nothing is stored; exports still work.
    let wpl = "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t45.0\t9.0\tinf\t1\n\
               1\t0\t3\t22\t0\t0\t0\t0\t45.0\t9.0\t20\t1\n";
    let (st, e) = s
        .post("/api/missions/import", &op, "text/plain", wpl.into())
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(e.contains("line 2: param7 inf is not a finite"), "{e}");
    let wpl = wpl.replace("inf", "1e300");
    let (st, e) = s.post("/api/missions/import", &op, "text/plain", wpl).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    let plan = json!({"fileType": "Plan", "version": 1, "mission": {"version": 2,
        "plannedHomePosition": [45, 9, 1e300], "items": []}})
    .to_string();
    let (st, e) = s.post("/api/missions/import", &op, json_ct, plan).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    let list: Value = s
        .http
        .get(format!("{}/api/missions", s.base))
        .bearer_auth(&op)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(list.as_array().unwrap().len(), 1);
    for f in ["plan", "waypoints", "kml", "geojson"] {
        let r = s
            .http
            .get(format!("{}/api/missions/1/{f}", s.base))
            .bearer_auth(&op)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{f}");
    }
    s.task.abort();
}

/// One login attempt: its status, its Retry-After, and its time.
async fn login(s: &Server, user: &str, password: &str) -> (StatusCode, Option<u64>, Duration) {
    let t = Instant::now();
    let r = s
        .http
        .post(format!("{}/api/login", s.base))
        .json(&json!({"user": user, "password": password}))
        .send()
        .await
        .unwrap();
    let retry = r
        .headers()
        .get("retry-after")
        .and_then(|v| v.to_str().ok()?.parse().ok());
    (r.status(), retry, t.elapsed())
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_users_take_as_long_as_known_ones_and_guessing_is_throttled() {
    let s = Server::with(rowpilot_gcs::Limits {
        login: rowpilot_gcs::throttle::LoginLimits {
            per_address: 25,
            ..Default::default()
        },
        ..Default::default()
    })
    .await;
    // Interleaved, so that machine load falls on both alike; unknown names
    // tried once each, olga 5 times and vic 4 (the per-user throttle
    // allows 5 failures). The fastest of each is compared: load only ever
    // adds time, so the minimum is the work itself (before the real dummy
    // hash: 0.8 ms for unknown users against 34 ms for known ones).
    let (mut known, mut unknown) = (Vec::new(), Vec::new());
    for i in 0..9 {
        let (st, _, t) = login(&s, &format!("nobody-{i}"), "wrong-password").await;
        assert_eq!(st, StatusCode::UNAUTHORIZED);
        unknown.push(t);
        let user = if i % 2 == 0 { "olga" } else { "vic" };
        let (st, _, t) = login(&s, user, "wrong-password").await;
        assert_eq!(st, StatusCode::UNAUTHORIZED);
        known.push(t);
    }
    let (k, u) = (
        known.iter().min().copied().unwrap(),
        unknown.iter().min().copied().unwrap(),
    );
    eprintln!(
        "login: known users fastest {k:?} median {:?}, unknown users fastest {u:?} median {:?} (9 each)",
        median(known.clone()),
        median(unknown.clone())
    );
    assert!(u * 2 > k && k * 2 > u, "known {k:?} against unknown {u:?}");

    // olga has failed 5 times: the next attempt, even with the right
    // password, is a 429 with Retry-After, without a password check.
    let (st, retry, _) = login(&s, "olga", "secret-password").await;
    assert_eq!(st, StatusCode::TOO_MANY_REQUESTS);
    assert!(
        retry.is_some_and(|r| r > 60 && r <= 15 * 60 + 1),
        "{retry:?}"
    );
    // Unknown names are throttled alike (the throttle does not tell).
    for _ in 0..4 {
        login(&s, "nobody-0", "x").await;
    }
    assert_eq!(
        login(&s, "nobody-0", "x").await.0,
        StatusCode::TOO_MANY_REQUESTS
    );
    // 22 failures from this address so far (18 + 4); at 25 every name
    // waits.
    for i in 0..3 {
        login(&s, &format!("guess-{i}"), "x").await;
    }
    let (st, retry, _) = login(&s, "vic", "secret-password").await;
    assert_eq!(st, StatusCode::TOO_MANY_REQUESTS);
    assert!(retry.is_some());
    assert!(s.health().await.0);
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_logins_is_bounded_and_others_are_served() {
    let s = Server::with(rowpilot_gcs::Limits {
        login: rowpilot_gcs::throttle::LoginLimits {
            per_user: 1000,
            per_address: 1000,
            ..Default::default()
        },
        ..Default::default()
    })
    .await;
    let vic = s.token("vic").await;
    // 96 logins at once: at most 2 argon2 checks run (19 MiB each); the
    // rest queue (64) or get a 503 with Retry-After; reads go on.
    let flood = futures_util::future::join_all((0..96).map(|i| {
        login(
            &s,
            if i % 2 == 0 { "olga" } else { "nobody" },
            "wrong-password",
        )
    }));
    let (answers, times) = read_while(&s, &vic, flood).await;
    let mut by_status = std::collections::BTreeMap::new();
    for (st, retry, _) in &answers {
        *by_status.entry(st.as_u16()).or_insert(0) += 1;
        if *st == StatusCode::SERVICE_UNAVAILABLE {
            assert!(retry.is_some());
        } else {
            assert_eq!(*st, StatusCode::UNAUTHORIZED);
        }
    }
    eprintln!("96 concurrent logins: {by_status:?}");
    assert!(!times.is_empty());
    let max = slowest("during the login flood", &times);
    assert!(max < Duration::from_secs(5), "a read waited {max:?}");
    s.task.abort();
}

/// A TCP connection to `addr` from the loopback address `from`.
async fn connect_from(
    from: &str,
    addr: std::net::SocketAddr,
) -> std::io::Result<tokio::net::TcpStream> {
    let sock = tokio::net::TcpSocket::new_v4()?;
    sock.bind(format!("{from}:0").parse().unwrap())?;
    sock.connect(addr).await
}

/// Whether the server closes `c` (EOF or reset) within `within`.
async fn closed(c: &mut tokio::net::TcpStream, within: Duration) -> bool {
    use tokio::io::AsyncReadExt;
    let mut buf = [0u8; 512];
    loop {
        match tokio::time::timeout(within, c.read(&mut buf)).await {
            Err(_) => return false,
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slowloris_client_neither_holds_connections_nor_starves_others() {
    use tokio::io::AsyncWriteExt;
    let s = Server::with(rowpilot_gcs::Limits {
        connections: rowpilot_gcs::serve::ConnLimits {
            max_connections: 200,
            per_client: 40,
            header_timeout: Duration::from_secs(4),
        },
        ..Default::default()
    })
    .await;
    let addr: std::net::SocketAddr = s.base.trim_start_matches("http://").parse().unwrap();
    // 300 connections from one address (127.0.0.2) that start a request
    // and never finish its headers.
    let t0 = Instant::now();
    let mut slow = Vec::new();
    for _ in 0..300 {
        let mut c = connect_from("127.0.0.2", addr).await.unwrap();
        let _ = c
            .write_all(b"GET /api/health HTTP/1.1\r\nHost: x\r\n")
            .await;
        slow.push(c);
    }
    // Another client is served at once...
    let (ok, t) = s.health().await;
    assert!(ok);
    eprintln!("health during 300 slow connections: {t:?}");
    // ...the slow client's connections beyond its share of 40 were closed
    // at once, the others stay until their headers are 4 s late.
    let mut refused = 0;
    for c in slow.iter_mut() {
        if closed(c, Duration::from_millis(10)).await {
            refused += 1;
        }
    }
    let checked = t0.elapsed();
    eprintln!("{refused} of 300 closed at once (checked within {checked:?})");
    if checked < Duration::from_secs(4) {
        assert_eq!(refused, 260);
    }
    for c in slow.iter_mut() {
        assert!(
            closed(c, Duration::from_secs(20)).await,
            "a slow connection stayed open"
        );
    }
    // A connection idle after a full request is closed in time too, and a
    // fresh one from the slow address is served again.
    let (ok, _) = s.health().await;
    assert!(ok);
    let mut c = connect_from("127.0.0.2", addr).await.unwrap();
    c.write_all(b"GET /api/health HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    use tokio::io::AsyncReadExt;
    let mut buf = [0u8; 256];
    let n = c.read(&mut buf).await.unwrap();
    assert!(
        buf[..n].starts_with(b"HTTP/1.1 200"),
        "{:?}",
        String::from_utf8_lossy(&buf[..n])
    );
    assert!(closed(&mut c, Duration::from_secs(20)).await);
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_sent_too_slowly_times_out_with_json() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = Server::with(rowpilot_gcs::Limits {
        request_timeout: Duration::from_secs(2),
        ..Default::default()
    })
    .await;
    let addr: std::net::SocketAddr = s.base.trim_start_matches("http://").parse().unwrap();
    let mut c = tokio::net::TcpStream::connect(addr).await.unwrap();
    // Headers in time, then one byte of a 1000-byte body, then nothing.
    let head = "POST /api/login HTTP/1.1\r\nHost: x\r\n\
                Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n{";
    c.write_all(head.as_bytes()).await.unwrap();
    let mut buf = vec![0u8; 4096];
    let n = tokio::time::timeout(Duration::from_secs(30), c.read(&mut buf))
        .await
        .expect("an answer")
        .unwrap();
    let text = String::from_utf8_lossy(&buf[..n]);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(
        text.contains("\"error\":\"the request took over 2 s"),
        "{text}"
    );
    assert!(s.health().await.0);
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn foreign_origins_and_form_bodies_are_refused() {
    let s = Server::start().await;
    let op = s.token("olga").await;
    let host = s.base.trim_start_matches("http://").to_string();
    let body = regular(1.0, 100.0).to_string();
    let send = |origin: Option<&str>, ct: &str| {
        let mut rq = s
            .http
            .post(format!("{}/api/plants", s.base))
            .header("cookie", format!("rowpilot_session={op}"))
            .header("content-type", ct)
            .body(body.clone());
        if let Some(o) = origin {
            rq = rq.header("origin", o);
        }
        async move {
            let r = rq.send().await.unwrap();
            (r.status(), r.text().await.unwrap())
        }
    };
    // A form on another site posting as text/plain, or any foreign Origin.
    let (st, e) = send(Some("http://evil.example"), "text/plain").await;
    assert_eq!(st, StatusCode::FORBIDDEN, "{e}");
    assert!(e.contains("cross-site request refused"), "{e}");
    let (st, _) = send(Some("http://evil.example"), "application/json").await;
    assert_eq!(st, StatusCode::FORBIDDEN);
    let (st, _) = send(Some("null"), "application/json").await;
    assert_eq!(st, StatusCode::FORBIDDEN);
    // The same origin, but a form's content type: 415, JSON.
    let own = format!("http://{host}");
    let (st, e) = send(Some(&own), "text/plain").await;
    assert_eq!(st, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{e}");
    assert!(e.contains("application/json"), "{e}");
    let (st, _) = send(None, "application/x-www-form-urlencoded").await;
    assert_eq!(st, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    // The web UI's own request passes; nothing else was stored.
    let (st, e) = send(Some(&own), "application/json").await;
    assert_eq!(st, StatusCode::CREATED, "{e}");
    let list: Value = s
        .http
        .get(format!("{}/api/plants", s.base))
        .bearer_auth(&op)
        .header("origin", "http://evil.example")
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(list.as_array().unwrap().len(), 1);
    // The WebSocket refuses a foreign Origin and accepts its own.
    let ws = |origin: &str| {
        let mut rq =
            tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
                format!("ws://{host}/api/ws"),
            )
            .unwrap();
        rq.headers_mut().insert("origin", origin.parse().unwrap());
        rq.headers_mut()
            .insert("authorization", format!("Bearer {op}").parse().unwrap());
        tokio_tungstenite::connect_async(rq)
    };
    match ws("http://evil.example").await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status(), StatusCode::FORBIDDEN)
        }
        other => panic!(
            "a foreign Origin's WebSocket was not refused: {:?}",
            other.map(|_| ())
        ),
    }
    assert!(ws(&own).await.is_ok());
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_logged_out_websocket_closes_and_errors_are_json() {
    use futures_util::StreamExt;
    use tokio_tungstenite::tungstenite::Message;
    let s = Server::start().await;
    let vic = s.token("vic").await;
    let host = s.base.trim_start_matches("http://").to_string();
    let mut rq = tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
        format!("ws://{host}/api/ws"),
    )
    .unwrap();
    rq.headers_mut()
        .insert("authorization", format!("Bearer {vic}").parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(rq).await.unwrap();
    let stats = |t: String| {
        let http = s.http.clone();
        let url = format!("{}/api/live/stats", s.base);
        async move {
            http.get(url)
                .bearer_auth(t)
                .send()
                .await
                .unwrap()
                .json::<Value>()
                .await
                .unwrap()
        }
    };
    let other = s.token("vic").await;
    assert_eq!(stats(other.clone()).await["clients"], 1);
    // A message far over the limit closes that socket, not the server.
    let (mut big, _) = {
        let mut rq =
            tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
                format!("ws://{host}/api/ws"),
            )
            .unwrap();
        rq.headers_mut()
            .insert("authorization", format!("Bearer {other}").parse().unwrap());
        tokio_tungstenite::connect_async(rq).await.unwrap()
    };
    use futures_util::SinkExt;
    let _ = big.send(Message::Binary(vec![0u8; 1 << 20].into())).await;
    let gone = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            match big.next().await {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return,
                Some(Ok(_)) => {}
            }
        }
    })
    .await;
    assert!(gone.is_ok(), "a 1 MiB client message was accepted");
    // Logging out closes the socket at once, with a reason.
    let r = s
        .http
        .post(format!("{}/api/logout", s.base))
        .bearer_auth(&vic)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let closed = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            match ws.next().await {
                Some(Ok(Message::Close(f))) => return f.map(|f| u16::from(f.code)),
                None | Some(Err(_)) => return None,
                Some(Ok(_)) => {}
            }
        }
    })
    .await
    .expect("the logged-out socket stayed open");
    assert_eq!(closed, Some(4001));
    // Without Zenoh the hub forgets closed sockets too.
    let mut left = Value::Null;
    for _ in 0..100 {
        left = stats(other.clone()).await["clients"].clone();
        if left == 0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(left, 0);

    // Every error is JSON: a bad id, an unrouted method, an unknown flight.
    for (method, path, want) in [
        ("GET", "/api/plants/abc", StatusCode::BAD_REQUEST),
        ("DELETE", "/api/plants", StatusCode::METHOD_NOT_ALLOWED),
        ("GET", "/api/flights/0/track", StatusCode::NOT_FOUND),
        ("GET", "/api/flights/0/report", StatusCode::NOT_FOUND),
    ] {
        let r = s
            .http
            .request(method.parse().unwrap(), format!("{}{path}", s.base))
            .bearer_auth(&other)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), want, "{method} {path}");
        let e: Value = r
            .json()
            .await
            .unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        assert!(e["error"].as_str().is_some_and(|m| !m.is_empty()), "{e}");
    }
    s.task.abort();
}
