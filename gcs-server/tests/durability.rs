//! A decision the API has answered survives `kill -9` of the server: the
//! real binary, killed (SIGKILL) while decisions are being posted from
//! several clients; the file is then reopened and every answered decision
//! must be in it.

mod common;

use common::{bearer_token, free_port};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rowpilot_core::protocol::Proposal;
use rowpilot_core::MapCorrection;
use rowpilot_gcs::store::Store;
use serde_json::json;

const BIN: &str = env!("CARGO_BIN_EXE_rowpilot-gcs");
const PROPOSALS: usize = 60;

fn proposal(i: usize) -> Proposal {
    Proposal {
        v: 1,
        id: format!("p-{i}"),
        time_s: i as f64,
        mission_id: "m-none".into(),
        correction: MapCorrection {
            north_m: 0.5,
            east_m: 0.0,
            rotation_deg: 0.0,
            sigma_north_m: 0.1,
            sigma_east_m: 0.1,
            sigma_rotation_deg: 0.1,
            rows_used: 2,
        },
        magnitude_m: 0.5,
        needs_approval: true,
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn answered_decisions_survive_kill_9() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gcs.db");
    let mut rows = Vec::new();
    {
        let mut s = Store::open(&db).unwrap();
        let hash = rowpilot_gcs::auth::hash_password("secret-password");
        s.add_user("olga", "operator", &hash).unwrap();
        for i in 0..PROPOSALS {
            rows.push(s.insert_proposal("uav-1", &proposal(i), None).unwrap());
        }
    }
    let port = free_port();
    let mut child = Command::new(BIN)
        .args([
            "serve",
            "--no-zenoh",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--db",
        ])
        .arg(&db)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let base = format!("http://127.0.0.1:{port}");
    let http = reqwest::Client::new();
    let t0 = Instant::now();
    while http.get(format!("{base}/api/health")).send().await.is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "server did not start"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let token = bearer_token(&http, &base, "olga", "secret-password").await;

    // Four clients decide in parallel; the server is killed once 20
    // decisions have been answered, with others still in flight.
    let answered: Arc<Mutex<Vec<(i64, bool)>>> = Arc::default();
    let queue = Arc::new(Mutex::new(rows.clone()));
    let mut workers = Vec::new();
    for _ in 0..4 {
        let (http, token, base) = (http.clone(), token.clone(), base.clone());
        let (answered, queue) = (answered.clone(), queue.clone());
        workers.push(tokio::spawn(async move {
            loop {
                let Some(row) = queue.lock().unwrap().pop() else {
                    return;
                };
                let approved = row % 2 == 0;
                let r = http
                    .post(format!("{base}/api/proposals/{row}/decision"))
                    .bearer_auth(&token)
                    .json(&json!({"approved": approved, "comment": format!("c{row}")}))
                    .send()
                    .await;
                match r {
                    Ok(r) if r.status().is_success() => {
                        answered.lock().unwrap().push((row, approved));
                    }
                    // The server is gone.
                    _ => return,
                }
            }
        }));
    }
    let t0 = Instant::now();
    while answered.lock().unwrap().len() < 20 {
        assert!(t0.elapsed() < Duration::from_secs(30), "decisions too slow");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    for w in workers {
        w.await.unwrap();
    }
    let answered = answered.lock().unwrap().clone();
    assert!(
        answered.len() >= 20 && answered.len() < PROPOSALS,
        "{}",
        answered.len()
    );

    let s = Store::open(&db).unwrap();
    for (row, approved) in &answered {
        let p = s.proposal(*row).unwrap();
        let d = p
            .decision
            .unwrap_or_else(|| panic!("answered decision on {row} lost"));
        assert_eq!(d.approved, *approved);
        assert_eq!(d.comment, format!("c{row}"));
        assert_eq!(p.status, if *approved { "approved" } else { "rejected" });
    }
    // Nothing is half-written: a proposal has a decision iff its status
    // says so.
    for row in rows {
        let p = s.proposal(row).unwrap();
        assert_eq!(
            p.decision.is_some(),
            p.status != "pending",
            "proposal {row}"
        );
    }
}
