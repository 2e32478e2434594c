//! Live fan-out benchmark (issue 5): one agent stand-in publishing
//! telemetry at 10 Hz and overlay frames at 5 Hz over Zenoh to a real
//! `rowpilot-gcs` process, and N WebSocket clients reading `/api/ws`.
//!
//! It reports, per client count: the server's CPU (from /proc, as % of one
//! core), the server-side delay from Zenoh arrival to the end of the
//! WebSocket send (`GET /api/live/stats`), the end-to-end delay from the
//! publisher's put to the client's receive, and what every client got.
//! The 1-client run is the baseline of the same run; ratios are against it.
//!
//! `cargo bench -p rowpilot-gcs --bench fanout [-- --clients 1,50 --seconds 20 --frame-kib 40]`
//!
//! Not a timed test: it prints numbers for docs/perf.md and fails only when
//! messages are lost.

#[path = "../tests/common/mod.rs"]
mod common;

use common::{bearer_token, free_port};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use rowpilot_core::protocol::{DetectionMsg, OverlayMeta, Payload, Topic, VehicleId};
use serde_json::Value;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

const GCS: &str = env!("CARGO_BIN_EXE_rowpilot-gcs");
/// Linux reports process times in USER_HZ ticks, 100 per second on every
/// architecture's ABI.
const TICKS_PER_S: f64 = 100.0;

struct Args {
    clients: Vec<usize>,
    seconds: f64,
    frame_kib: usize,
}

fn args() -> Args {
    let mut a = Args {
        clients: vec![1, 50],
        seconds: 20.0,
        frame_kib: 40,
    };
    let mut it = std::env::args().skip(1);
    while let Some(f) = it.next() {
        let mut val = |name: &str| it.next().unwrap_or_else(|| panic!("{name} needs a value"));
        match f.as_str() {
            "--clients" => {
                a.clients = val("--clients")
                    .split(',')
                    .map(|c| {
                        c.parse()
                            .expect("--clients: a comma-separated list of counts")
                    })
                    .collect()
            }
            "--seconds" => a.seconds = val("--seconds").parse().expect("--seconds: a number"),
            "--frame-kib" => a.frame_kib = val("--frame-kib").parse().expect("--frame-kib: KiB"),
            // cargo bench passes --bench.
            "--bench" => {}
            other => panic!("unknown flag {other} (--clients, --seconds, --frame-kib)"),
        }
    }
    a
}

fn cpu_ticks(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("/proc/PID/stat");
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()
}

fn overlay(time_s: f64, seq: u64) -> OverlayMeta {
    OverlayMeta {
        v: OverlayMeta::VERSION,
        time_s,
        seq,
        width: 320,
        height: 240,
        scale: 2.0,
        detection: DetectionMsg {
            v: DetectionMsg::VERSION,
            time_s,
            seq,
            width: 640,
            height: 480,
            found: true,
            x_px: Some(322.0),
            angle_deg: Some(0.4),
            confidence: 0.9,
            edges: vec![],
            rows_seen: 3,
            latency_ms: 12.0,
            offset_m: Some(0.1),
        },
    }
}

/// What one run measured.
struct Run {
    clients: usize,
    cpu_pct: f64,
    server: Value,
    e2e_json_ms: (f64, f64),
    e2e_frame_ms: (f64, f64),
    per_client_min: (u64, u64),
    sent: (u64, u64),
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

struct Server {
    child: Child,
    base: String,
    token: String,
    _dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn server(zenoh_port: u16) -> Server {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gcs.db");
    let ok = Command::new(GCS)
        .args(["user", "add", "bench", "--role", "viewer", "--password"])
        .arg("bench-password")
        .arg("--db")
        .arg(&db)
        .status()
        .unwrap();
    assert!(ok.success(), "user add");
    let mut child = Command::new(GCS)
        .arg("serve")
        .arg("--db")
        .arg(&db)
        .args(["--listen", "127.0.0.1:0"])
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{zenoh_port}")])
        .args(["--zenoh-listen", "tcp/127.0.0.1:0"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let base = loop {
        let l = lines.next().expect("server exited").unwrap();
        if let Some(a) = l.split("listening on ").nth(1) {
            break a.trim().to_string();
        }
    };
    std::thread::spawn(move || lines.for_each(drop));
    let token = bearer_token(&reqwest::Client::new(), &base, "bench", "bench-password").await;
    Server {
        child,
        base,
        token,
        _dir: dir,
    }
}

async fn stats(s: &Server) -> Value {
    reqwest::Client::new()
        .get(format!("{}/api/live/stats", s.base))
        .bearer_auth(&s.token)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

async fn run(n: usize, a: &Args) -> Run {
    let zport = free_port();
    let session = rowpilot_bus::open(&rowpilot_bus::BusConfig::peer(
        &[&format!("tcp/127.0.0.1:{zport}")],
        &[],
    ))
    .unwrap();
    let srv = server(zport).await;
    let vehicle = VehicleId::new("bench").unwrap();
    let _alive = session
        .liveliness()
        .declare_token(vehicle.key(Topic::Alive))
        .await
        .unwrap();
    let epoch = Instant::now();

    // Clients: count what they get and time it against the put.
    // 2 s of warm-up (Zenoh routes, sockets), then the measured window:
    // what was put in it (by its time stamp) is what is counted.
    let warm = 2.0;
    let total = warm + a.seconds;
    let window = move |sent: f64| (warm..total).contains(&sent);
    let json_delays = Arc::new(Mutex::new(Vec::<f64>::new()));
    let frame_delays = Arc::new(Mutex::new(Vec::<f64>::new()));
    let mut counts = Vec::new();
    for _ in 0..n {
        let mut rq = format!("ws://{}/api/ws", srv.base.trim_start_matches("http://"))
            .into_client_request()
            .unwrap();
        rq.headers_mut().insert(
            "authorization",
            format!("Bearer {}", srv.token).parse().unwrap(),
        );
        let (mut ws, _) = tokio_tungstenite::connect_async(rq).await.unwrap();
        let got = Arc::new((AtomicU64::new(0), AtomicU64::new(0)));
        counts.push(got.clone());
        let (jd, fd) = (json_delays.clone(), frame_delays.clone());
        tokio::spawn(async move {
            while let Some(Ok(m)) = ws.next().await {
                let now = epoch.elapsed().as_secs_f64();
                match m {
                    Message::Text(t) => {
                        let v: Value = serde_json::from_str(&t).unwrap();
                        let sent = v["data"]["time_s"].as_f64().unwrap_or(-1.0);
                        if v["type"] == "telemetry" && window(sent) {
                            got.0.fetch_add(1, Ordering::Relaxed);
                            jd.lock().unwrap().push((now - sent) * 1e3);
                        }
                    }
                    Message::Binary(b) => {
                        let len = u32::from_be_bytes(b[..4].try_into().unwrap()) as usize;
                        let head: Value = serde_json::from_slice(&b[4..4 + len]).unwrap();
                        let sent = head["meta"]["time_s"].as_f64().unwrap();
                        if window(sent) {
                            got.1.fetch_add(1, Ordering::Relaxed);
                            fd.lock().unwrap().push((now - sent) * 1e3);
                        }
                    }
                    _ => {}
                }
            }
        });
    }
    // Every client subscribed before the clock starts.
    for _ in 0..100 {
        if stats(&srv).await["clients"].as_u64() == Some(n as u64) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    let telemetry_key = vehicle.key(Topic::Telemetry);
    let frames = rowpilot_bus::frame_publisher(&session, &vehicle.key(Topic::Frame)).unwrap();
    // Incompressible bytes of a typical overlay JPEG's size: the server
    // never decodes the JPEG, only its size and the header matter.
    let jpeg: Vec<u8> = (0..a.frame_kib * 1024)
        .map(|i| (i as u32).wrapping_mul(2_654_435_761).rotate_left(7) as u8)
        .collect();
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let (mut sent_t, mut sent_f, mut seq) = (0u64, 0u64, 0u64);
    let mut cpu0: Option<(f64, Instant)> = None;
    loop {
        tick.tick().await;
        let t = epoch.elapsed().as_secs_f64();
        if t >= total {
            break;
        }
        let on = window(t);
        if on && cpu0.is_none() {
            cpu0 = Some((cpu_ticks(srv.child.id()), Instant::now()));
        }
        rowpilot_bus::put(&session, &telemetry_key, &common::telemetry(t, 0)).unwrap();
        sent_t += on as u64;
        if seq % 2 == 0 {
            let meta = overlay(t, seq);
            rowpilot_bus::put_frame(&frames, &meta, jpeg.clone()).unwrap();
            sent_f += on as u64;
        }
        seq += 1;
    }
    let (cpu0, t_cpu0) = cpu0.expect("a measured window");
    let cpu = (cpu_ticks(srv.child.id()) - cpu0) / TICKS_PER_S;
    let wall = t_cpu0.elapsed().as_secs_f64();
    // Let the last messages arrive.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let server = stats(&srv).await;
    let per_client_min = (
        counts
            .iter()
            .map(|c| c.0.load(Ordering::Relaxed))
            .min()
            .unwrap(),
        counts
            .iter()
            .map(|c| c.1.load(Ordering::Relaxed))
            .min()
            .unwrap(),
    );
    let mut jd = json_delays.lock().unwrap().clone();
    let mut fd = frame_delays.lock().unwrap().clone();
    Run {
        clients: n,
        cpu_pct: 100.0 * cpu / wall,
        server,
        e2e_json_ms: (quantile(&mut jd, 0.5), quantile(&mut jd, 0.99)),
        e2e_frame_ms: (quantile(&mut fd, 0.5), quantile(&mut fd, 0.99)),
        per_client_min,
        sent: (sent_t, sent_f),
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let a = args();
    println!(
        "fan-out: telemetry 10 Hz + overlay frames 5 Hz ({} KiB) for {} s, clients {:?}",
        a.frame_kib, a.seconds, a.clients
    );
    let mut runs = Vec::new();
    for &n in &a.clients {
        let r = run(n, &a).await;
        let s = &r.server;
        println!(
            "clients {:>3}: server CPU {:5.1} % of a core | arrival->send json p50 {:.2} p99 {:.2} max {:.2} ms, \
             frames p50 {:.2} p99 {:.2} ms, frames replaced {} of {} | put->receive json p50 {:.2} p99 {:.2} ms, \
             frames p50 {:.2} p99 {:.2} ms | each client got >= {} of {} telemetry, >= {} of {} frames",
            n,
            r.cpu_pct,
            s["json"]["p50_ms"].as_f64().unwrap(),
            s["json"]["p99_ms"].as_f64().unwrap(),
            s["json"]["max_ms"].as_f64().unwrap(),
            s["frames"]["p50_ms"].as_f64().unwrap(),
            s["frames"]["p99_ms"].as_f64().unwrap(),
            s["frames_replaced"],
            s["frames_offered"],
            r.e2e_json_ms.0,
            r.e2e_json_ms.1,
            r.e2e_frame_ms.0,
            r.e2e_frame_ms.1,
            r.per_client_min.0,
            r.sent.0,
            r.per_client_min.1,
            r.sent.1,
        );
        runs.push(r);
    }
    if let (Some(base), Some(last)) = (runs.first(), runs.last()) {
        if runs.len() > 1 {
            println!(
                "ratio {} vs {} clients: CPU x{:.1}, server p99 json x{:.1}",
                last.clients,
                base.clients,
                last.cpu_pct / base.cpu_pct,
                last.server["json"]["p99_ms"].as_f64().unwrap()
                    / base.server["json"]["p99_ms"].as_f64().unwrap(),
            );
        }
    }
    // Telemetry must reach every client, all of it: a loss is a bug, not a
    // number.
    for r in &runs {
        assert_eq!(
            r.per_client_min.0, r.sent.0,
            "{} clients: a client missed telemetry",
            r.clients
        );
    }
}
