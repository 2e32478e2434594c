//! The server as a client sees it: a real SQLite file in a temp dir, the
//! real server on a loopback port, driven over HTTP; users added with the
//! real `rowpilot-gcs user add` binary.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use reqwest::{Client, StatusCode};
use rowpilot_gcs::store::Store;
use serde_json::{json, Value};

const BIN: &str = env!("CARGO_BIN_EXE_rowpilot-gcs");

fn add_user(db: &Path, name: &str, role: &str, password: &str) -> std::process::Output {
    let mut child = Command::new(BIN)
        .args([
            "user",
            "add",
            name,
            "--role",
            role,
            "--password-stdin",
            "--db",
        ])
        .arg(db)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    writeln!(child.stdin.take().unwrap(), "{password}").unwrap();
    child.wait_with_output().unwrap()
}

struct Server {
    base: String,
    http: Client,
    db: PathBuf,
    _dir: tempfile::TempDir,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl Server {
    async fn start() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("data").join("gcs.db");
        for (name, role) in [("olga", "operator"), ("vic", "viewer")] {
            let out = add_user(&db, name, role, "secret-password");
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        // A stand-in for the built web UI, served at `/`.
        std::fs::create_dir_all(dir.path().join("web")).unwrap();
        std::fs::write(dir.path().join("web/index.html"), "<html>test ui</html>").unwrap();
        Self::on(dir, db).await
    }

    async fn on(dir: tempfile::TempDir, db: PathBuf) -> Self {
        let r = rowpilot_gcs::start(rowpilot_gcs::Config {
            db: db.clone(),
            listen: "127.0.0.1:0".parse().unwrap(),
            web: Some(dir.path().join("web")),
            zenoh: None,
        })
        .await
        .unwrap();
        Self {
            base: format!("http://{}", r.addr),
            http: Client::new(),
            db,
            _dir: dir,
            task: r.task,
        }
    }

    async fn login(&self, user: &str) -> String {
        let r = self
            .http
            .post(format!("{}/api/login", self.base))
            .json(&json!({"user": user, "password": "secret-password"}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        let cookie = r.headers()["set-cookie"].to_str().unwrap().to_string();
        assert!(
            cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"),
            "{cookie}"
        );
        r.json::<Value>().await.unwrap()["token"]
            .as_str()
            .unwrap()
            .to_string()
    }

    async fn call(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<String>,
    ) -> (StatusCode, String) {
        let url = format!("{}{path}", self.base);
        let mut rq = match method {
            "GET" => self.http.get(url),
            "PUT" => self.http.put(url),
            _ => self.http.post(url),
        };
        if let Some(t) = token {
            rq = rq.bearer_auth(t);
        }
        if let Some(b) = body {
            // JSON routes need their content type; file imports tell the
            // format from the text itself.
            if !path.contains("/import") {
                rq = rq.header("content-type", "application/json");
            }
            rq = rq.body(b);
        }
        let r = rq.send().await.unwrap();
        (r.status(), r.text().await.unwrap())
    }

    async fn json(
        &self,
        method: &str,
        path: &str,
        token: &str,
        body: Value,
    ) -> (StatusCode, Value) {
        let (s, t) = self
            .call(method, path, Some(token), Some(body.to_string()))
            .await;
        (
            s,
            serde_json::from_str(&t).unwrap_or_else(|_| panic!("{path}: not JSON: {t}")),
        )
    }

    async fn get(&self, path: &str, token: &str) -> (StatusCode, Value) {
        let (s, t) = self.call("GET", path, Some(token), None).await;
        (
            s,
            serde_json::from_str(&t).unwrap_or_else(|_| panic!("{path}: not JSON: {t}")),
        )
    }
}

fn regular_plant() -> Value {
    json!({"name": "Sunfield", "origin": {"lat_deg": 45.0, "lon_deg": 9.0, "alt_m": 120.0},
           "heading_deg": 0.0, "rows": 4, "length_m": 80.0, "pitch_m": 6.0, "width_m": 2.0,
           "panel_height_m": 1.2})
}

fn plan_params() -> Value {
    json!({"camera": {"sensor_width_mm": 13.2, "focal_mm": 8.8, "width_px": 5472, "height_px": 3648},
           "gsd_cm": 0.33, "speed_m_s": 3.0, "transit_height_m": 25.0,
           "order": {"kind": "serpentine", "start_corner": "south_west"}})
}

fn fixture(name: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/qgc")
        .join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[tokio::test(flavor = "multi_thread")]
async fn anonymous_and_viewer_clients_are_refused_every_mutation() {
    let s = Server::start().await;
    let vic = s.login("vic").await;
    let olga = s.login("olga").await;
    let (st, _) = s.json("POST", "/api/plants", &olga, regular_plant()).await;
    assert_eq!(st, StatusCode::CREATED);
    let mutations = [
        ("POST", "/api/plants", regular_plant().to_string()),
        ("POST", "/api/plants/import", "{}".to_string()),
        (
            "PUT",
            "/api/plants/1/rows/R1",
            r#"{"width_m": 2.5}"#.to_string(),
        ),
        ("POST", "/api/plan", "{}".to_string()),
        ("POST", "/api/missions", "{}".to_string()),
        (
            "POST",
            "/api/missions/import",
            fixture("simple_square.plan"),
        ),
        (
            "POST",
            "/api/proposals/1/decision",
            r#"{"approved": true}"#.to_string(),
        ),
    ];
    for (m, path, body) in &mutations {
        let (st, t) = s.call(m, path, None, Some(body.clone())).await;
        assert_eq!(st, StatusCode::UNAUTHORIZED, "{m} {path}: {t}");
        assert!(t.contains("\"error\""), "{t}");
        let (st, t) = s.call(m, path, Some(&vic), Some(body.clone())).await;
        assert_eq!(st, StatusCode::FORBIDDEN, "{m} {path}: {t}");
        assert!(t.contains("needs the operator role"), "{t}");
    }
    // Without a Zenoh session an operator's send is a clear 503.
    let (st, e) = s
        .json(
            "POST",
            "/api/vehicles/uav-1/command",
            &olga,
            json!({"command": "abort"}),
        )
        .await;
    assert_eq!(st, StatusCode::SERVICE_UNAVAILABLE);
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .contains("without a Zenoh session"),
        "{e}"
    );
    // Reading is a viewer's right, not an anonymous client's.
    assert_eq!(s.get("/api/plants", &vic).await.0, StatusCode::OK);
    assert_eq!(
        s.call("GET", "/api/plants", None, None).await.0,
        StatusCode::UNAUTHORIZED
    );
    // A bad password and a made-up token are refused.
    let (st, _) = s
        .call(
            "POST",
            "/api/login",
            None,
            Some(json!({"user": "olga", "password": "nope"}).to_string()),
        )
        .await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    assert_eq!(
        s.get("/api/me", &"0".repeat(64)).await.0,
        StatusCode::UNAUTHORIZED
    );
    // The cookie works as well as the bearer token.
    let r = s
        .http
        .get(format!("{}/api/me", s.base))
        .header("cookie", format!("other=1; rowpilot_session={olga}"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.json::<Value>().await.unwrap()["role"], "operator");
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread")]
async fn plants_import_version_and_refuse_bad_files_without_writing() {
    let s = Server::start().await;
    let op = s.login("olga").await;
    let geojson = json!({"type": "FeatureCollection", "name": "North field", "features": [
        {"type": "Feature", "properties": {"id": "A", "width_m": 2.0},
         "geometry": {"type": "LineString", "coordinates": [[9.0, 45.0], [9.0, 45.0008]]}},
        {"type": "Feature", "properties": {"id": "B", "width_m": 2.0},
         "geometry": {"type": "LineString", "coordinates": [[9.0001, 45.0], [9.0001, 45.0008]]}}]});
    let (st, v) = s
        .call(
            "POST",
            "/api/plants/import",
            Some(&op),
            Some(geojson.to_string()),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let (_, list) = s.get("/api/plants", &op).await;
    assert_eq!(list[0]["name"], "North field");
    assert_eq!(list[0]["rows"], 2);

    let bad = r#"{"type":"FeatureCollection","features":[
        {"type":"Feature","properties":{"id":"A","width_m":2},"geometry":{"type":"LineString","coordinates":[[9,45],[9,45.001]]}},
        {"type":"Feature","properties":{"id":"B","width_m":2},"geometry":{"type":"LineString"}}]}"#;
    let (st, e) = s
        .json(
            "POST",
            "/api/plants/import",
            &op,
            serde_json::from_str(bad).unwrap(),
        )
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(e["error"], "feature 1 (B): missing coordinates");
    let (st, e) = s
        .call(
            "POST",
            "/api/plants/import",
            Some(&op),
            Some("<kml><Placemark>".into()),
        )
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(e.contains("not valid XML"), "{e}");
    assert_eq!(
        s.get("/api/plants", &op).await.1.as_array().unwrap().len(),
        1
    );

    // Editing a row makes version 2; version 1 stays as it was.
    let (st, v2) = s
        .json(
            "PUT",
            "/api/plants/1/rows/B",
            &op,
            json!({"width_m": 2.4, "note": "measured"}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v2}");
    assert_eq!(v2["version"], 2);
    let (_, versions) = s.get("/api/plants/1/versions", &op).await;
    assert_eq!(versions.as_array().unwrap().len(), 2);
    let (_, v1) = s.get("/api/plants/1/versions/1", &op).await;
    assert_eq!(v1["rows"][1]["width_m"], 2.0);
    let (st, e) = s
        .json("PUT", "/api/plants/1/rows/B", &op, json!({"width_m": -1}))
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .contains("width_m must be positive"),
        "{e}"
    );
    let (st, e) = s
        .json("PUT", "/api/plants/1/rows/B", &op, json!({"colour": "red"}))
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(e["field"], "colour");
    let (st, _) = s.json("PUT", "/api/plants/1/rows/Z", &op, json!({})).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    assert_eq!(
        s.get("/api/plants/1/versions", &op)
            .await
            .1
            .as_array()
            .unwrap()
            .len(),
        2
    );

    // A regular plant with a missing field names it.
    let mut p = regular_plant();
    p.as_object_mut().unwrap().remove("pitch_m");
    let (st, e) = s.json("POST", "/api/plants", &op, p).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(e["field"], "pitch_m");
    // Malformed JSON is a 400, an oversized body a 413, both JSON.
    let (st, t) = s
        .call("POST", "/api/plants", Some(&op), Some("{".into()))
        .await;
    assert_eq!(st, StatusCode::BAD_REQUEST, "{t}");
    let big = "x".repeat(11 * 1024 * 1024);
    let (st, t) = s
        .call("POST", "/api/plants/import", Some(&op), Some(big))
        .await;
    assert_eq!(st, StatusCode::PAYLOAD_TOO_LARGE);
    assert!(t.contains("10 MiB"), "{t}");
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_planned_mission_exports_and_reimports_as_the_same_waypoints() {
    let s = Server::start().await;
    let op = s.login("olga").await;
    s.json("POST", "/api/plants", &op, regular_plant()).await;
    let (st, m) = s
        .json(
            "POST",
            "/api/missions",
            &op,
            json!({"plant_id": 1, "name": "morning", "params": plan_params()}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{m}");
    let plan = &m["plan"]["plan"];
    assert_eq!(plan["sorties"][0]["mission"]["id"], "m1");
    assert!((plan["stats"]["gsd_cm"].as_f64().unwrap() - 0.33).abs() < 1e-9);
    assert_eq!(plan["stats"]["rows"], 4);
    // The answer assembled around the stored plan's JSON is the typed
    // reply, and the same as reading the mission back.
    let typed: rowpilot_gcs::http::missions::MissionReply =
        serde_json::from_value(m.clone()).expect("POST /api/missions answers a Mission");
    assert_eq!(typed.name, "morning");
    let (_, again) = s.get("/api/missions/1", &op).await;
    assert_eq!(again, m);

    let (st, text) = s.call("GET", "/api/missions/1/plan", Some(&op), None).await;
    assert_eq!(st, StatusCode::OK);
    let file: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(file["fileType"], "Plan");
    assert_eq!(file["version"], 1);
    assert_eq!(file["mission"]["version"], 2);
    let items = file["mission"]["items"].as_array().unwrap();
    assert_eq!(items[0]["command"], 22);
    assert_eq!(items[2]["command"], 16);
    assert_eq!(items[2]["frame"], 3);
    assert_eq!(items[2]["params"][3], 0.0); // first row flown north
    assert_eq!(items.last().unwrap()["command"], 20);
    assert_eq!(file["mission"]["plannedHomePosition"][2], 120.0);

    let (st, back) = s
        .call("POST", "/api/missions/import", Some(&op), Some(text))
        .await;
    assert_eq!(st, StatusCode::CREATED, "{back}");
    let back: Value = serde_json::from_str(&back).unwrap();
    assert_eq!(
        back["plan"]["items"]["items"],
        plan["sorties"][0]["items"]["items"]
    );

    let (_, wpl) = s
        .call("GET", "/api/missions/1/waypoints", Some(&op), None)
        .await;
    assert!(wpl.starts_with("QGC WPL 110\n"));
    let (st, back) = s
        .call("POST", "/api/missions/import", Some(&op), Some(wpl))
        .await;
    assert_eq!(st, StatusCode::CREATED);
    let back: Value = serde_json::from_str(&back).unwrap();
    assert_eq!(back["source"], "wpl");
    assert_eq!(
        back["plan"]["items"]["items"],
        plan["sorties"][0]["items"]["items"]
    );

    let (st, kml) = s.call("GET", "/api/missions/1/kml", Some(&op), None).await;
    assert_eq!(st, StatusCode::OK);
    assert!(kml.contains("<LineString>"));
    let (st, gj) = s.get("/api/missions/1/geojson", &op).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(gj["type"], "FeatureCollection");
    assert_eq!(
        s.call("GET", "/api/missions/1/gpx", Some(&op), None)
            .await
            .0,
        StatusCode::NOT_FOUND
    );
    assert_eq!(
        s.call("GET", "/api/missions/1/plan?sortie=2", Some(&op), None)
            .await
            .0,
        StatusCode::NOT_FOUND
    );

    // The real QGroundControl files import; a survey is refused by name.
    for name in ["simple_square.plan", "ArduPilotSITL-ArduCopter.plan"] {
        let (st, t) = s
            .call(
                "POST",
                "/api/missions/import",
                Some(&op),
                Some(fixture(name)),
            )
            .await;
        assert_eq!(st, StatusCode::CREATED, "{name}: {t}");
    }
    let survey = json!({"fileType": "Plan", "version": 1, "mission": {"version": 2,
        "plannedHomePosition": [45, 9, 100],
        "items": [{"type": "ComplexItem", "complexItemType": "survey"}]}});
    let (st, e) = s.json("POST", "/api/missions/import", &op, survey).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(
        e["error"].as_str().unwrap().contains("item 0 (survey)"),
        "{e}"
    );

    // An impossible plan is a 422 naming why, and stores nothing.
    let mut p = plan_params();
    p["gsd_cm"] = json!(0.05);
    let (st, e) = s
        .json(
            "POST",
            "/api/missions",
            &op,
            json!({"plant_id": 1, "params": p}),
        )
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(e["error"].as_str().unwrap().contains("footprint"), "{e}");
    let mut p = plan_params();
    p["height_m"] = json!(10);
    let (st, e) = s
        .json(
            "POST",
            "/api/plan",
            &op,
            json!({"plant_id": 1, "params": p}),
        )
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(e["field"], "gsd_cm");
    let (st, _) = s
        .json(
            "POST",
            "/api/plan",
            &op,
            json!({"plant_id": 9, "params": plan_params()}),
        )
        .await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    assert_eq!(
        s.get("/api/missions", &op)
            .await
            .1
            .as_array()
            .unwrap()
            .len(),
        5
    );
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread")]
async fn decisions_are_stored_once_correct_the_plant_and_survive_a_restart() {
    let s = Server::start().await;
    let op = s.login("olga").await;
    let vic = s.login("vic").await;
    s.json("POST", "/api/plants", &op, regular_plant()).await;
    s.json(
        "POST",
        "/api/missions",
        &op,
        json!({"plant_id": 1, "params": plan_params()}),
    )
    .await;
    // What the Zenoh bridge does on a proposal, through a second connection
    // to the same file (WAL lets both work).
    let p = rowpilot_core::protocol::Proposal {
        v: 1,
        id: "p-1".into(),
        time_s: 42.0,
        mission_id: "m1".into(),
        correction: rowpilot_core::MapCorrection {
            north_m: 1.5,
            east_m: -0.5,
            rotation_deg: 0.0,
            sigma_north_m: 0.1,
            sigma_east_m: 0.1,
            sigma_rotation_deg: 0.05,
            rows_used: 3,
        },
        magnitude_m: 1.6,
        needs_approval: true,
    };
    let pid = Store::open(&s.db)
        .unwrap()
        .insert_proposal("uav-1", &p, None)
        .unwrap();
    let (_, list) = s.get("/api/proposals?status=pending", &vic).await;
    assert_eq!(list.as_array().unwrap().len(), 1);
    // What approving it would store, for the map preview: the same rows,
    // moved by the correction.
    let (st, rows) = s.get(&format!("/api/proposals/{pid}/rows"), &vic).await;
    assert_eq!(st, StatusCode::OK, "{rows}");
    assert_eq!(rows["plant_version_id"], 1);
    let (a, b) = (&rows["rows"][2]["start"], &rows["corrected"][2]["start"]);
    assert!((b[0].as_f64().unwrap() - a[0].as_f64().unwrap() - 1.5).abs() < 1e-9);
    assert!((b[1].as_f64().unwrap() - a[1].as_f64().unwrap() + 0.5).abs() < 1e-9);
    // A proposal of a mission not planned here has no rows to move.
    let stray = rowpilot_core::protocol::Proposal {
        id: "p-2".into(),
        mission_id: "m99-s2".into(),
        ..p.clone()
    };
    let other = Store::open(&s.db)
        .unwrap()
        .insert_proposal("uav-1", &stray, None)
        .unwrap();
    let (st, e) = s.get(&format!("/api/proposals/{other}/rows"), &vic).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "{e}");
    assert!(
        e["error"].as_str().unwrap().contains("m99-s2 of proposal"),
        "{e}"
    );
    let path = format!("/api/proposals/{pid}/decision");
    let (st, _) = s.json("POST", &path, &vic, json!({"approved": true})).await;
    assert_eq!(st, StatusCode::FORBIDDEN);
    let (st, e) = s.json("POST", &path, &op, json!({"approved": "yes"})).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    let (st, d) = s
        .json(
            "POST",
            &path,
            &op,
            json!({"approved": true, "comment": "matches the rows"}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{d}");
    assert_eq!(d["operator"], "olga");
    let corrected = d["corrected_plant_version"].as_i64().unwrap();
    let (st, e) = s.json("POST", &path, &op, json!({"approved": false})).await;
    assert_eq!(st, StatusCode::CONFLICT, "{e}");
    assert_eq!(
        s.get("/api/proposals?status=maybe", &op).await.0,
        StatusCode::BAD_REQUEST
    );

    // The corrected map is version 2 of the plant, moved by the proposal.
    let (_, v2) = s.get("/api/plants/1", &op).await;
    assert_eq!(v2["id"], corrected);
    assert_eq!(v2["version"], 2);
    assert!((v2["rows"][0]["start"][0].as_f64().unwrap() - 1.5).abs() < 1e-9);
    assert!((v2["rows"][0]["start"][1].as_f64().unwrap() + 0.5).abs() < 1e-9);

    // A restarted server on the same file has the decision.
    s.task.abort();
    let _ = s.task.await;
    let s2 = Server::on(s._dir, s.db).await;
    let op = s2.login("olga").await;
    let (_, p) = s2.get(&format!("/api/proposals/{pid}"), &op).await;
    assert_eq!(p["status"], "approved");
    assert_eq!(p["decision"]["comment"], "matches the rows");
    s2.task.abort();
}

#[test]
fn router_and_zenoh_mode_flags_are_refused_by_name() {
    let run = |args: &[&str]| Command::new(BIN).args(args).output().unwrap();
    // A router with nowhere to listen, however it is asked for.
    let out = run(&["router"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("zenoh.listen") && err.contains("router"),
        "{err}"
    );
    let out = run(&["router", "--listen", "udp/127.0.0.1:7447"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("zenoh.listen") && err.contains("udp/127.0.0.1:7447"),
        "{err}"
    );
    let out = run(&["router", "--config", "/nonexistent/station.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/station.toml"));
    // Client and router at once, or a router without Zenoh.
    let out = run(&["serve", "--zenoh-router", "--zenoh-client"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--zenoh-client"));
    let out = run(&["serve", "--zenoh-router", "--no-zenoh"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--no-zenoh"));
}

#[test]
fn user_add_refuses_bad_flags_and_duplicates() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gcs.db");
    let out = add_user(&db, "ann", "pilot", "secret-password");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--role \"pilot\""));
    let out = add_user(&db, "ann", "viewer", "short");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 8"));
    assert!(add_user(&db, "ann", "viewer", "secret-password")
        .status
        .success());
    let out = add_user(&db, "ann", "admin", "secret-password");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("already exists"));
    let out = Command::new(BIN)
        .args([
            "user",
            "add",
            "bob",
            "--role",
            "admin",
            "--password",
            "secret-password",
            "--db",
        ])
        .arg(&db)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = Command::new(BIN)
        .args(["serve", "--listen", "nowhere"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--listen"));
    let out = Command::new(BIN)
        .args([
            "serve",
            "--no-zenoh",
            "--allow-origin",
            "ui.example.org/",
            "--db",
        ])
        .arg(&db)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--allow-origin \"ui.example.org/\""));
    let out = Command::new(BIN)
        .args(["serve", "--zenoh-connect", "udp:1", "--db"])
        .arg(&db)
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("zenoh.connect: \"udp:1\" is not a tcp/<host>:<port>"),
        "{err}"
    );
}

/// Where the footprint of the row from `start`, heading `heading_deg`,
/// `length_m` long and `width_m` wide has its corners (north, east): the
/// left edge from start to end, then the right edge back.
fn footprint(start: [f64; 2], heading_deg: f64, length_m: f64, width_m: f64) -> [[f64; 2]; 4] {
    let h = heading_deg.to_radians();
    let (along, right) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
    [(0.0, -0.5), (1.0, -0.5), (1.0, 0.5), (0.0, 0.5)].map(|(a, b)| {
        [
            start[0] + along[0] * a * length_m + right[0] * b * width_m,
            start[1] + along[1] * a * length_m + right[1] * b * width_m,
        ]
    })
}

/// A served row's outline is `want`, in the frame about `origin`, to a
/// centimetre (on the tangent plane: down within a centimetre of 0).
fn assert_outline(frame: &rowpilot_core::LocalFrame, row: &Value, want: [[f64; 2]; 4]) {
    let outline = row["outline"].as_array().unwrap();
    assert_eq!(outline.len(), 4, "{row}");
    for (k, (p, w)) in outline.iter().zip(want).enumerate() {
        let p: rowpilot_core::GeoPoint = serde_json::from_value(p.clone()).unwrap();
        let [n, e, d] = frame.to_ned(&p);
        let off = (n - w[0]).hypot(e - w[1]).hypot(d);
        assert!(
            off < 0.01,
            "row {} corner {k}: {off} m from {w:?}",
            row["id"]
        );
    }
}

fn close(v: &Value, want: f64, what: &str) {
    let got = v.as_f64().unwrap_or_else(|| panic!("{what}: {v}"));
    assert!((got - want).abs() < 1e-6, "{what}: {got}, want {want}");
}

#[tokio::test(flavor = "multi_thread")]
async fn served_rows_carry_their_wgs84_outline_length_and_heading() {
    let s = Server::start().await;
    let op = s.login("olga").await;
    // Rows heading 30 degrees east of north, 6 m apart, to the right.
    let mut plant = regular_plant();
    plant["heading_deg"] = json!(30.0);
    plant["rows"] = json!(3);
    let (st, created) = s.json("POST", "/api/plants", &op, plant).await;
    assert_eq!(st, StatusCode::CREATED, "{created}");
    let origin = rowpilot_core::GeoPoint::new(45.0, 9.0, 120.0).unwrap();
    let frame = rowpilot_core::LocalFrame::new(origin).unwrap();
    let h = 30f64.to_radians();
    let start = |i: usize| [-h.sin() * 6.0 * i as f64, h.cos() * 6.0 * i as f64];
    let (_, v1) = s.get("/api/plants/1", &op).await;
    assert_eq!(created, v1);
    for (i, r) in v1["rows"].as_array().unwrap().iter().enumerate() {
        assert_outline(&frame, r, footprint(start(i), 30.0, 80.0, 2.0));
        close(&r["length_m"], 80.0, "length_m");
        close(&r["heading_deg"], 30.0, "heading_deg");
    }
    // An edit turns R2 north-west and widens it: the answer and the
    // version read back show it so.
    let (st, v2) = s
        .json(
            "PUT",
            "/api/plants/1/rows/R2",
            &op,
            json!({"start": [0.0, 20.0], "end": [30.0, 20.0 - 30.0 * 3f64.sqrt()], "width_m": 3.0}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v2}");
    assert_eq!(s.get("/api/plants/1/versions/2", &op).await.1, v2);
    let r2 = &v2["rows"][1];
    assert_outline(&frame, r2, footprint([0.0, 20.0], 300.0, 60.0, 3.0));
    close(&r2["length_m"], 60.0, "length_m");
    close(&r2["heading_deg"], 300.0, "heading_deg");
    // The row's own fields are there beside them.
    assert_eq!(r2["id"], "R2");
    assert_eq!(r2["width_m"], 3.0);
    assert_eq!(r2["start"], json!([0.0, 20.0]));

    // A mission's rows: its plant version's...
    let (st, m) = s
        .json(
            "POST",
            "/api/missions",
            &op,
            json!({"plant_id": 1, "params": plan_params()}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{m}");
    let (st, rows) = s.get("/api/missions/1/rows", &op).await;
    assert_eq!(st, StatusCode::OK, "{rows}");
    assert_eq!(rows["plant_version_id"], v2["id"]);
    assert_eq!(rows["origin"], v2["origin"]);
    assert_eq!(rows["rows"], v2["rows"]);
    // ...and, when the store has no version for it, the rows it flies.
    let db = rusqlite::Connection::open(&s.db).unwrap();
    db.busy_timeout(std::time::Duration::from_secs(5)).unwrap();
    db.execute(
        "UPDATE missions SET plant_version_id = NULL WHERE id = 1",
        [],
    )
    .unwrap();
    let (st, flown) = s.get("/api/missions/1/rows", &op).await;
    assert_eq!(st, StatusCode::OK, "{flown}");
    assert_eq!(flown["plant_version_id"], Value::Null);
    let flown = flown["rows"].as_array().unwrap();
    assert_eq!(flown.len(), 3);
    for r in flown {
        let want = v2["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|w| w["id"] == r["id"])
            .unwrap();
        assert_eq!(r, want);
    }
    // An imported mission has no rows to draw.
    let (st, _) = s
        .call(
            "POST",
            "/api/missions/import",
            Some(&op),
            Some(fixture("simple_square.plan")),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, e) = s.get("/api/missions/2/rows", &op).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "{e}");
    assert!(e["error"].as_str().unwrap().contains("imported"), "{e}");
    // Ids that are not one or name no mission are refused with a JSON
    // error saying so; without a login, nothing; the rows stay served.
    for (path, want) in [
        ("/api/missions/abc/rows", StatusCode::BAD_REQUEST),
        (
            "/api/missions/99999999999999999999/rows",
            StatusCode::BAD_REQUEST,
        ),
        ("/api/missions/999/rows", StatusCode::NOT_FOUND),
        ("/api/missions/-1/rows", StatusCode::NOT_FOUND),
    ] {
        let (st, e) = s.get(path, &op).await;
        assert_eq!(st, want, "{path}: {e}");
        assert!(
            e["error"].as_str().is_some_and(|m| !m.is_empty()),
            "{path}: {e}"
        );
    }
    let (st, _) = s.call("GET", "/api/missions/1/rows", None, None).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    let (st, again) = s.get("/api/missions/1/rows", &op).await;
    assert_eq!(st, StatusCode::OK, "{again}");
    assert_eq!(
        again["rows"].as_array().map(Vec::len),
        rows["rows"].as_array().map(Vec::len)
    );

    // A proposal's rows, as mapped and as corrected: rotated 90 degrees
    // clockwise about the reference point, then 2 m north.
    db.execute(
        "UPDATE missions SET plant_version_id = ?1 WHERE id = 1",
        [v2["id"].as_i64().unwrap()],
    )
    .unwrap();
    let p = rowpilot_core::protocol::Proposal {
        v: 1,
        id: "p-1".into(),
        time_s: 1.0,
        mission_id: "m1".into(),
        correction: rowpilot_core::MapCorrection {
            north_m: 2.0,
            east_m: 0.0,
            rotation_deg: 90.0,
            sigma_north_m: 0.1,
            sigma_east_m: 0.1,
            sigma_rotation_deg: 0.1,
            rows_used: 3,
        },
        magnitude_m: 2.0,
        needs_approval: true,
    };
    let pid = Store::open(&s.db)
        .unwrap()
        .insert_proposal("uav-1", &p, None)
        .unwrap();
    let (st, pr) = s.get(&format!("/api/proposals/{pid}/rows"), &op).await;
    assert_eq!(st, StatusCode::OK, "{pr}");
    assert_eq!(pr["rows"], v2["rows"]);
    let c = &pr["corrected"][0];
    // R1 started at the origin heading 30: now at 2 m north, heading 120.
    assert_outline(&frame, c, footprint([2.0, 0.0], 120.0, 80.0, 2.0));
    close(&c["length_m"], 80.0, "length_m");
    close(&c["heading_deg"], 120.0, "heading_deg");
    s.task.abort();
}

#[tokio::test(flavor = "multi_thread")]
async fn the_openapi_document_lists_every_route_and_each_answers() {
    let s = Server::start().await;
    let op = s.login("olga").await;
    let (st, doc) = s.get("/api/openapi.json", &op).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(doc["openapi"], "3.1.0");
    let paths = doc["paths"].as_object().unwrap();
    for p in [
        "/api/login",
        "/api/plants/import",
        "/api/plants",
        "/api/missions",
        "/api/missions/{id}/{format}",
        "/api/missions/import",
        "/api/vehicles",
        "/api/proposals",
        "/api/proposals/{id}/decision",
        "/api/ws",
    ] {
        assert!(paths.contains_key(p), "{p} missing");
    }
    assert_eq!(paths["/api/plants"]["post"]["x-role"], "operator");
    // Request bodies carry the JSON Schema of the type the handler parses:
    // the planner's parameters, down to the camera's fields, with their
    // doc comments.
    let body = |p: &str, m: &str| {
        paths[p][m]["requestBody"]["content"]["application/json"]["schema"].clone()
    };
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    let resolve = |v: &serde_json::Value| -> serde_json::Value {
        match v["$ref"].as_str() {
            Some(r) => schemas[r
                .strip_prefix("#/components/schemas/")
                .expect("a component ref")]
            .clone(),
            None => v.clone(),
        }
    };
    let plan = resolve(&body("/api/missions", "post"));
    let params = resolve(&plan["properties"]["params"]);
    assert!(
        params["required"]
            .as_array()
            .unwrap()
            .contains(&json!("camera")),
        "{params}"
    );
    let camera = resolve(&params["properties"]["camera"]);
    assert!(camera["properties"]["sensor_width_mm"]["description"]
        .as_str()
        .unwrap()
        .contains("Sensor width"));
    let decision = resolve(&body("/api/proposals/{id}/decision", "post"));
    assert_eq!(decision["properties"]["approved"]["type"], "boolean");
    assert!(
        paths["/api/plants/import"]["post"]["requestBody"]["content"]
            ["application/vnd.google-earth.kml+xml"]
            .is_object()
    );
    // Every operation says what it answers: JSON of a schema, a file or
    // the socket's messages; and the answers are the types' own schemas.
    for (p, ops) in paths {
        for (m, o) in ops.as_object().unwrap() {
            let replies = o["responses"].as_object().unwrap();
            let (code, r) = replies
                .iter()
                .find(|(c, _)| *c != "default")
                .unwrap_or_else(|| panic!("{m} {p}: no success response"));
            assert!(
                r["content"].as_object().is_some_and(|c| !c.is_empty()),
                "{m} {p}: {code} describes no content: {r}"
            );
        }
    }
    let reply = |p: &str, m: &str, code: &str| {
        resolve(&paths[p][m]["responses"][code]["content"]["application/json"]["schema"])
    };
    let mission = reply("/api/missions/{id}", "get", "200");
    let plan = resolve(&mission["properties"]["plan"]);
    let kinds: Vec<&str> = plan["oneOf"]
        .as_array()
        .unwrap_or_else(|| panic!("{plan}"))
        .iter()
        .map(|k| k["properties"]["kind"]["const"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["planned", "imported"]);
    // The live socket's text messages, by their `type`, and the head of
    // its binary ones.
    let live = reply("/api/ws", "get", "101");
    let types: Vec<&str> = live["oneOf"]
        .as_array()
        .unwrap_or_else(|| panic!("{live}"))
        .iter()
        .map(|k| k["properties"]["type"]["const"].as_str().unwrap())
        .collect();
    assert_eq!(
        types,
        [
            "telemetry",
            "detection",
            "progress",
            "event",
            "proposal",
            "vehicle"
        ]
    );
    let frame = &paths["/api/ws"]["get"]["responses"]["101"]["content"]["application/octet-stream"]
        ["schema"];
    let head = resolve(&frame["x-head"]);
    assert_eq!(head["required"], json!(["vehicle", "meta"]), "{head}");
    assert_eq!(
        resolve(&head["properties"]["meta"])["properties"]["detection"]["$ref"],
        "#/components/schemas/DetectionMsg"
    );
    assert_eq!(reply("/api/missions", "post", "201"), mission);
    assert_eq!(
        reply("/api/imagery/cache", "post", "202")["properties"]["state"]["$ref"],
        "#/components/schemas/JobState"
    );
    // Every $ref in the document resolves.
    let text = doc.to_string();
    for r in text.split("\"$ref\":\"").skip(1) {
        let name = r.split('"').next().unwrap();
        let name = name
            .strip_prefix("#/components/schemas/")
            .unwrap_or_else(|| panic!("ref {name}"));
        assert!(schemas.contains_key(name), "{name} unresolved");
    }
    // Every documented GET without parameters answers (is routed).
    for (p, ops) in paths {
        if ops.get("get").is_some() && !p.contains('{') && p != "/api/ws" {
            let (st, t) = s.call("GET", p, Some(&op), None).await;
            assert_eq!(st, StatusCode::OK, "{p}: {t}");
        }
    }
    let (st, e) = s.get("/api/nothing", &op).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    assert_eq!(e["error"], "no such route under /api");
    // The UI is at `/`, with index.html for its client-side routes; the
    // API's unknown paths stay JSON 404s.
    for p in ["/", "/fly/sitl"] {
        let r = s.http.get(format!("{}{p}", s.base)).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{p}");
        assert_eq!(r.text().await.unwrap(), "<html>test ui</html>", "{p}");
    }
    let r = s
        .http
        .get(format!("{}/api/plants/1/nothing/else", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    assert_eq!(
        r.json::<Value>().await.unwrap()["error"],
        "no such route under /api"
    );
    s.task.abort();
}
