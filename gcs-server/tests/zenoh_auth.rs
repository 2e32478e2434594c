//! The station's Zenoh side with `[zenoh.auth]`: the real server on
//! loopback, configured from its `--config` file, and real Zenoh
//! sessions as vehicles. An authenticated vehicle is discovered and its
//! proposals stored; peers without valid credentials (none, a wrong
//! password, an unknown user) have nothing stored, and a vehicle with valid
//! credentials can neither publish nor listen under another vehicle's keys.
//!
//! A refusal cannot be seen arriving, so each is bracketed: the hostile
//! publication first, then one that must be stored; once that is stored,
//! the hostile one would have been too (on the same session, which Zenoh
//! delivers in order, it certainly would have).

mod common;

use common::{bearer_token, free_port};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use reqwest::{Client, StatusCode};
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_bus::{BusAuth, BusConfig};
use rowpilot_core::protocol::{Command, Proposal, Topic, VehicleId};
use rowpilot_core::MapCorrection;
use rowpilot_gcs::store::Store;
use serde_json::{json, Value};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn proposal(id: &str) -> Proposal {
    Proposal {
        v: 1,
        id: id.into(),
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
    }
}

fn vehicle(endpoint: &str, user: &str, password_file: &Path) -> Session {
    rowpilot_bus::open(&BusConfig::peer(&[], &[endpoint]).with_auth(BusAuth {
        user: Some(user.into()),
        password_file: Some(password_file.into()),
        users_file: None,
    }))
    .unwrap()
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
async fn only_authenticated_vehicles_reach_the_station_and_only_as_themselves() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gcs.db");
    {
        let mut s = Store::open(&db).unwrap();
        let hash = rowpilot_gcs::auth::hash_password("secret-password");
        s.add_user("olga", "operator", &hash).unwrap();
    }
    let users = write(dir.path(), "zenoh-users", "uav-1:pw-one\nuav-2:pw-two\n");
    let pw_one = write(dir.path(), "uav-1.password", "pw-one\n");
    let wrong = write(dir.path(), "wrong.password", "pw-two\n");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let station_file = write(
        dir.path(),
        "zenoh.toml",
        &format!(
            "[zenoh]\nlisten = [{endpoint:?}]\nconnect = []\n[zenoh.auth]\nusers_file = {:?}\n",
            users.to_str().unwrap()
        ),
    );
    let zenoh = rowpilot_gcs::read_zenoh_config(&station_file).unwrap();
    assert!(zenoh.security_line().contains("only the users of"));
    let server = rowpilot_gcs::start(rowpilot_gcs::Config {
        db,
        listen: "127.0.0.1:0".parse().unwrap(),
        web: None,
        zenoh: Some(zenoh),
    })
    .await
    .unwrap();
    let base = format!("http://{}", server.addr);
    let http = Client::new();
    let token = bearer_token(&http, &base, "olga", "secret-password").await;
    let get = |path: &str| {
        let (http, token) = (http.clone(), token.clone());
        let url = format!("{base}{path}");
        async move {
            let r = http.get(url).bearer_auth(token).send().await.unwrap();
            assert_eq!(r.status(), StatusCode::OK);
            r.json::<Value>().await.unwrap()
        }
    };
    // (vehicle, proposal id) of every stored proposal.
    let stored = async || -> Vec<(String, String)> {
        let ps = get("/api/proposals").await;
        ps.as_array()
            .unwrap()
            .iter()
            .map(|p| {
                (
                    p["vehicle_id"].as_str().unwrap().to_string(),
                    p["proposal_id"].as_str().unwrap().to_string(),
                )
            })
            .collect()
    };
    let has = |list: &[(String, String)], v: &str, id: &str| {
        list.iter().any(|(pv, pid)| pv == v && pid == id)
    };

    // The authenticated vehicle: discovered, its proposal stored.
    let uav1 = vehicle(&endpoint, "uav-1", &pw_one);
    let id1 = VehicleId::new("uav-1").unwrap();
    let id2 = VehicleId::new("uav-2").unwrap();
    let _alive = uav1
        .liveliness()
        .declare_token(id1.key(Topic::Alive))
        .wait()
        .unwrap();
    until("uav-1 to be discovered", async || {
        let v = get("/api/vehicles").await;
        (v[0]["id"] == "uav-1" && v[0]["alive"] == true).then_some(())
    })
    .await;
    until("uav-1's proposal to be stored", async || {
        // Again until stored: the station's subscription reaches a new
        // peer asynchronously (a proposal id is stored once).
        rowpilot_bus::put(&uav1, &id1.key(Topic::Proposal), &proposal("p-ok")).unwrap();
        has(&stored().await, "uav-1", "p-ok").then_some(())
    })
    .await;

    // With uav-1's credentials, uav-2's keys are out of reach: the fake
    // token and proposal are dropped, the proposal after them is stored.
    let _fake = uav1
        .liveliness()
        .declare_token(id2.key(Topic::Alive))
        .wait()
        .unwrap();
    rowpilot_bus::put(&uav1, &id2.key(Topic::Proposal), &proposal("p-as-uav-2")).unwrap();
    rowpilot_bus::put(&uav1, &id1.key(Topic::Proposal), &proposal("p-after")).unwrap();
    until("p-after to be stored", async || {
        has(&stored().await, "uav-1", "p-after").then_some(())
    })
    .await;

    // Sessions without valid credentials, each claiming a vehicle.
    let open = rowpilot_bus::open(&BusConfig::peer(&[], &[&endpoint])).unwrap();
    let wrong_password = vehicle(&endpoint, "uav-1", &wrong);
    let unknown_user = vehicle(&endpoint, "uav-9", &wrong);
    let hostile = [
        (&open, VehicleId::new("uav-3").unwrap()),
        (&wrong_password, id1.clone()),
        (&unknown_user, VehicleId::new("uav-9").unwrap()),
    ];
    let mut tokens = Vec::new();
    for (s, id) in &hostile {
        tokens.push(
            s.liveliness()
                .declare_token(id.key(Topic::Alive))
                .wait()
                .unwrap(),
        );
    }
    // Twenty rounds over more than a second: time for every hostile
    // session to have connected, had it been let in.
    for round in 0..20 {
        for (s, id) in &hostile {
            let p = proposal(&format!("p-hostile-{round}"));
            rowpilot_bus::put(s, &id.key(Topic::Proposal), &p).unwrap();
        }
        let mark = format!("p-mark-{round}");
        rowpilot_bus::put(&uav1, &id1.key(Topic::Proposal), &proposal(&mark)).unwrap();
        until(&mark, async || {
            has(&stored().await, "uav-1", &mark).then_some(())
        })
        .await;
    }
    let all = stored().await;
    let foreign: Vec<_> = all
        .iter()
        .filter(|(v, id)| {
            !(v == "uav-1" && (id == "p-ok" || id == "p-after" || id.starts_with("p-mark-")))
        })
        .collect();
    assert!(
        foreign.is_empty(),
        "stored from the wrong peers: {foreign:?}"
    );
    assert_eq!(all.len(), 22, "{all:?}");
    let vehicles = get("/api/vehicles").await;
    let ids: Vec<&str> = vehicles
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["uav-1"], "{vehicles}");
    for (s, _) in &hostile {
        assert_eq!(
            s.info().peers_zid().wait().count(),
            0,
            "a refused peer is connected"
        );
    }

    // The station's commands reach the vehicle they are for, and uav-1's
    // subscription to uav-2's commands was refused at the station.
    let own = uav1
        .declare_subscriber(id1.key(Topic::Command))
        .wait()
        .unwrap();
    let other = uav1
        .declare_subscriber(id2.key(Topic::Command))
        .wait()
        .unwrap();
    let post_command = async |v: &str| {
        let r = http
            .post(format!("{base}/api/vehicles/{v}/command"))
            .bearer_auth(&token)
            .json(&json!({"command": "pause"}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
    };
    let got: Command = until("uav-1's command", async || {
        post_command("uav-2").await;
        post_command("uav-1").await;
        own.try_recv()
            .ok()
            .flatten()
            .map(|s| rowpilot_bus::decode_sample(&s).unwrap())
    })
    .await;
    assert_eq!(got.command, rowpilot_core::protocol::CommandKind::Pause);
    assert!(
        other.try_recv().unwrap().is_none(),
        "uav-1 heard uav-2's command"
    );
}

#[test]
fn a_bad_zenoh_file_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    // The shipped example names /etc/rowpilot/zenoh-users, absent here.
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("zenoh.example.toml");
    let e = format!(
        "{:#}",
        rowpilot_gcs::read_zenoh_config(&example).unwrap_err()
    );
    assert!(
        e.contains("zenoh.auth.users_file: cannot read /etc/rowpilot/zenoh-users"),
        "{e}"
    );
    // The same with a users file that exists is a working configuration.
    let users = write(dir.path(), "users", "uav-1:pw\n");
    let text = std::fs::read_to_string(&example)
        .unwrap()
        .replace("/etc/rowpilot/zenoh-users", users.to_str().unwrap());
    let ok = write(dir.path(), "ok.toml", &text);
    let z = rowpilot_gcs::read_zenoh_config(&ok).unwrap();
    assert_eq!(z.listen, ["tcp/0.0.0.0:7447"]);

    let cases = [
        (
            "[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\n[zenoh.auth]\n",
            "zenoh.auth: set",
        ),
        ("[zenoh.auth]\nusers = \"x\"\n", "unknown field `users`"),
        ("[zenoh]\nlisten = \"tcp/127.0.0.1:0\"\n", "listen"),
        ("[zenoh\n", "bad.toml"),
        ("zenoh = 1\n", "zenoh"),
    ];
    for (text, want) in cases {
        let f = write(dir.path(), "bad.toml", text);
        let e = format!("{:#}", rowpilot_gcs::read_zenoh_config(&f).unwrap_err());
        assert!(e.contains(want), "{text:?} gave {e:?}, not {want:?}");
    }
    let users = write(dir.path(), "bad-users", "uav-1 pw\n");
    let f = write(
        dir.path(),
        "bad.toml",
        &format!("[zenoh.auth]\nusers_file = {:?}\n", users.to_str().unwrap()),
    );
    let e = format!("{:#}", rowpilot_gcs::read_zenoh_config(&f).unwrap_err());
    assert!(
        e.contains("zenoh.auth.users_file") && e.contains("line 1: expected <user>:<password>"),
        "{e}"
    );
    let e = format!(
        "{:#}",
        rowpilot_gcs::read_zenoh_config(&dir.path().join("none.toml")).unwrap_err()
    );
    assert!(e.contains("cannot read") && e.contains("none.toml"), "{e}");
}
