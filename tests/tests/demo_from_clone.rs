//! Issue 7's proof: a fresh clone of this repository, the README's first
//! command run as written, and a script acting as the operator's browser
//! over the ground station's real API. The vehicle must reach the first
//! row, the overlay stream must reach a WebSocket client, and Ctrl-C must
//! stop everything with a clean exit.
//!
//! Only what is committed is cloned, so a file missing from git fails here.
//! The clone builds into its own target directory under this workspace's
//! (a full debug build, some minutes): sharing this workspace's would
//! overwrite its binaries with the clone's, which point at the clone's
//! deleted paths.

use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The first command of the first code block under `## Quick start`.
fn readme_first_command(readme: &str) -> String {
    let quick = readme
        .split("\n## Quick start")
        .nth(1)
        .expect("README has a `## Quick start` section");
    let block = quick
        .split("```")
        .nth(1)
        .expect("a code block under Quick start");
    let commands: Vec<&str> = block
        .lines()
        .skip(1) // the fence's language tag
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    assert_eq!(
        commands.len(),
        2,
        "the Quick start block holds exactly two commands: {commands:?}"
    );
    commands[0].to_string()
}

/// The demo's process group: Ctrl-C goes to all of it (cargo and the
/// demo), as from a terminal.
struct Demo(Child);

impl Demo {
    fn signal_group(&self, sig: libc::c_int) {
        let pgid = self.0.id() as libc::pid_t;
        // The group id is the child's pid (process_group(0)); never 0 or
        // 1, which would signal this process's own group or every process.
        assert!(pgid > 1);
        // SAFETY: killpg has no memory-safety preconditions. (The procps
        // `kill` command is not used: it took `-INT -PGID` for "every
        // process" on this machine.)
        unsafe { libc::killpg(pgid, sig) };
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            self.signal_group(libc::SIGKILL);
            let _ = self.0.wait();
        }
    }
}

async fn api(c: &reqwest::Client, method: &str, url: String, token: &str, body: Value) -> Value {
    let rq = match method {
        "POST" => c.post(url.clone()).json(&body),
        _ => c.get(url.clone()),
    };
    let r = rq.bearer_auth(token).send().await.unwrap();
    let status = r.status();
    let v: Value = r.json().await.unwrap_or(Value::Null);
    assert!(status.is_success(), "{method} {url}: {status} {v}");
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readmes_first_command_flies_the_demo_from_a_fresh_clone() {
    let command = readme_first_command(&std::fs::read_to_string(repo().join("README.md")).unwrap());
    let dir = tempfile::tempdir().unwrap();
    let clone = dir.path().join("rowpilot");
    let st = Command::new("git")
        .args(["clone", "--quiet", "--no-hardlinks"])
        .arg(repo())
        .arg(&clone)
        .status()
        .expect("git");
    assert!(st.success(), "git clone");
    // CARGO_TARGET_TMPDIR is <target>/tmp.
    let target = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .unwrap()
        .join("demo-clone");
    // The command's words, as a shell would split them (no quoting in it);
    // run without a shell so that Ctrl-C reaches cargo, which execs the
    // demo, as from a terminal.
    let words: Vec<&str> = command.split_whitespace().collect();
    assert!(
        !command.contains(['"', '\'', '|', '&', ';', '$']),
        "a plain command: {command}"
    );
    let mut child = Command::new(words[0])
        .args(&words[1..])
        .current_dir(&clone)
        .env("CARGO_TARGET_DIR", &target)
        .env("ROWPILOT_DEMO_LISTEN", "127.0.0.1:0")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap();
    let (out, err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let demo = Demo(child);
    let (tx, rx) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    {
        let log = log.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines().map_while(Result::ok) {
                let mut g = log.lock().unwrap();
                g.push_str(&l);
                g.push('\n');
            }
        });
    }
    let tail = || {
        let g = log.lock().unwrap();
        g[g.len().saturating_sub(3000)..].to_string()
    };

    // Building the clone's own crates and the web UI comes first.
    let t0 = Instant::now();
    let creds: Value = loop {
        match rx.recv_timeout(Duration::from_secs(1)) {
            Ok(l) if l.starts_with('{') => break serde_json::from_str(&l).unwrap(),
            Ok(_) | Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                panic!("`{command}` ended before printing its address:\n{}", tail())
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(1800),
            "`{command}` printed no address within 30 min:\n{}",
            tail()
        );
    };
    let base = creds["url"].as_str().unwrap().to_string();
    let c = reqwest::Client::new();
    let login: Value = c
        .post(format!("{base}/api/login"))
        .json(&json!({"user": creds["user"], "password": creds["password"]}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let token = login["token"]
        .as_str()
        .expect("the seeded operator logs in")
        .to_string();
    // The UI is served at /.
    let index = c
        .get(format!("{base}/"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(index.contains("<html"), "the web UI at /: {index:.200}");

    let mut rq = format!("ws://{}/api/ws", base.trim_start_matches("http://"))
        .into_client_request()
        .unwrap();
    rq.headers_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(rq).await.unwrap();

    // The seeded mission goes to the vehicle once it is online.
    let missions = api(
        &c,
        "GET",
        format!("{base}/api/missions"),
        &token,
        Value::Null,
    )
    .await;
    let mission_id = missions[0]["id"].as_i64().expect("a seeded mission");
    let t1 = Instant::now();
    loop {
        let v = api(
            &c,
            "GET",
            format!("{base}/api/vehicles"),
            &token,
            Value::Null,
        )
        .await;
        if v.as_array()
            .unwrap()
            .iter()
            .any(|v| v["id"] == "sitl" && v["alive"] == true)
        {
            break;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(60),
            "vehicle sitl never came online: {v}\n{}",
            tail()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    api(
        &c,
        "POST",
        format!("{base}/api/vehicles/sitl/mission"),
        &token,
        json!({"mission_id": mission_id}),
    )
    .await;
    // The agent may still be loading the mission: start is retried until
    // the vehicle leaves Ready.
    let mut started = false;
    let mut on_first_row = false;
    let mut frames = 0usize;
    let t2 = Instant::now();
    let mut last_start = None::<Instant>;
    while !(on_first_row && frames >= 3) {
        assert!(
            t2.elapsed() < Duration::from_secs(300),
            "within 300 s: started {started}, on the first row {on_first_row}, frames {frames}\n{}",
            tail()
        );
        if !started && last_start.is_none_or(|t| t.elapsed() > Duration::from_secs(3)) {
            last_start = Some(Instant::now());
            api(
                &c,
                "POST",
                format!("{base}/api/vehicles/sitl/command"),
                &token,
                json!({"command": "start"}),
            )
            .await;
        }
        let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(500), ws.next()).await else {
            continue;
        };
        match m.unwrap() {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "telemetry" {
                    let state = v["data"]["state"].as_str().unwrap_or("");
                    started |= !["idle", "ready"].contains(&state);
                    on_first_row |= state == "on_row" && v["data"]["row_index"] == 0;
                }
            }
            Message::Binary(b) => {
                // Overlay frame: u32 header length, header JSON, JPEG.
                let n = u32::from_be_bytes(b[..4].try_into().unwrap()) as usize;
                let head: Value = serde_json::from_slice(&b[4..4 + n]).unwrap();
                assert_eq!(head["vehicle"], "sitl");
                assert_eq!(
                    &b[4 + n..4 + n + 2],
                    &[0xFF, 0xD8],
                    "a JPEG follows the header"
                );
                frames += on_first_row as usize;
            }
            _ => {}
        }
    }

    // Ctrl-C: everything stops, cleanly.
    demo.signal_group(libc::SIGINT);
    let mut demo = demo;
    let t3 = Instant::now();
    let status = loop {
        if let Some(s) = demo.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t3.elapsed() < Duration::from_secs(30),
            "the demo did not stop within 30 s of Ctrl-C\n{}",
            tail()
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        status.success(),
        "the demo's exit after Ctrl-C: {status}\n{}",
        tail()
    );
}
