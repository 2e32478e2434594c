//! The real `rowpilot-sim run` binary: a short paced flight of the example
//! scenario with its truth log and its MAVLink telemetry on loopback, a
//! clean stop on SIGINT, and the refusals of bad inputs, each naming what is
//! wrong.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage};
use mavlink::MavlinkReader;
use rowpilot_sim::truth::TRUTH_CSV_HEADER;

const BIN: &str = env!("CARGO_BIN_EXE_rowpilot-sim");

fn example() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/example.toml")
}

/// Waits for `child` at most `limit` of wall time; kills it past that.
fn wait_bounded(mut child: Child, limit: Duration) -> (Output, Duration) {
    let start = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return (child.wait_with_output().unwrap(), start.elapsed());
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "rowpilot-sim still running after {limit:?}; stderr:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn spawn(args: &[&str]) -> Child {
    Command::new(BIN)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn rowpilot-sim")
}

fn run_bounded(args: &[&str]) -> (Output, Duration) {
    wait_bounded(spawn(args), Duration::from_secs(60))
}

/// The truth log's times, after checking its header.
fn truth_times(path: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(TRUTH_CSV_HEADER));
    lines
        .map(|l| {
            assert_eq!(l.split(',').count(), 13, "{l}");
            l.split(',').next().unwrap().parse().unwrap()
        })
        .collect()
}

/// A socket standing in for the agent on the offboard link's remote port.
fn listener() -> (UdpSocket, String) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap().to_string();
    (sock, addr)
}

/// Decodes what arrives on `sock` in a thread, until `stop` is set.
fn collect(sock: UdpSocket, stop: Arc<AtomicBool>) -> JoinHandle<Vec<MavMessage>> {
    std::thread::spawn(move || {
        sock.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut buf = [0u8; 2048];
        let mut msgs = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            let Ok(n) = sock.recv(&mut buf) else {
                continue;
            };
            let mut r = MavlinkReader::new(&buf[..n]);
            while let Ok((_, m)) = r.read_any_message::<MavMessage>() {
                msgs.push(m);
            }
        }
        msgs
    })
}

#[test]
fn runs_five_sim_seconds_at_20x_with_a_truth_log_and_telemetry() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("truth.csv");
    let (agent, agent_addr) = listener();
    let stop = Arc::new(AtomicBool::new(false));
    let received = collect(agent, stop.clone());
    let (out, wall) = run_bounded(&[
        "run",
        "--scenario",
        example().to_str().unwrap(),
        "--speed",
        "20",
        "--duration-s",
        "5",
        "--truth-log",
        log.to_str().unwrap(),
        "--mavlink-bind",
        "127.0.0.1:0",
        "--mavlink-remote",
        &agent_addr,
        "--no-gcs",
        // A free port: tests run in parallel, and 7447 is the default.
        "--zenoh-listen",
        "tcp/127.0.0.1:0",
        "--no-camera",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}\n{stderr}", out.status);
    eprintln!("{stderr}wall {:.2} s", wall.as_secs_f64());
    // 5 s at 20 Hz of sim time: the truth went out on Zenoh as well.
    assert!(
        stderr.contains("zenoh: no camera; 100 truth messages"),
        "{stderr}"
    );
    // 5 s of sim time at 20x is 0.25 s; start-up and a loaded machine get
    // some slack, but not enough to hide an unpaced or stuck loop.
    assert!(wall < Duration::from_secs(15), "{wall:?}");
    assert!(wall >= Duration::from_millis(240), "not paced: {wall:?}");

    let t = truth_times(&log);
    eprintln!(
        "truth log: {} lines, {} to {} s",
        t.len(),
        t[0],
        t[t.len() - 1]
    );
    assert!((48..=52).contains(&t.len()), "{} lines", t.len());
    assert_eq!(t[0], 0.0);
    for w in t.windows(2) {
        assert!((w[1] - w[0] - 0.1).abs() < 1e-3, "{w:?}");
    }
    assert!(t[t.len() - 1] < 5.0 + 1e-9);

    // The link served the agent's port: a PX4 heartbeat, and attitude
    // stamped in sim time (within the 5 s flown), not wall time.
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, Ordering::Relaxed);
    let msgs = received.join().unwrap();
    let heartbeat = msgs.iter().any(
        |m| matches!(m, MavMessage::HEARTBEAT(h) if h.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4),
    );
    let last_ms = msgs
        .iter()
        .filter_map(|m| match m {
            MavMessage::ATTITUDE(a) => Some(a.time_boot_ms),
            _ => None,
        })
        .max();
    eprintln!(
        "telemetry: {} messages, last ATTITUDE at {last_ms:?} ms",
        msgs.len()
    );
    assert!(heartbeat, "no HEARTBEAT among {} messages", msgs.len());
    assert!(
        last_ms.is_some_and(|ms| (4500..=5000).contains(&ms)),
        "{last_ms:?}"
    );
}

#[cfg(unix)]
#[test]
fn sigint_stops_it_cleanly_with_the_log_flushed() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("truth.csv");
    let (_agent, agent_addr) = listener();
    let child = spawn(&[
        "run",
        "--scenario",
        example().to_str().unwrap(),
        "--speed",
        "10",
        "--truth-log",
        log.to_str().unwrap(),
        "--mavlink-bind",
        "127.0.0.1:0",
        "--mavlink-remote",
        &agent_addr,
        "--no-gcs",
        // A free port: tests run in parallel, and 7447 is the default.
        "--zenoh-listen",
        "tcp/127.0.0.1:0",
        "--no-camera",
    ]);
    // Until the first lines are on disk (flushed once a sim second).
    let start = Instant::now();
    while std::fs::read_to_string(&log).map_or(0, |s| s.lines().count()) < 11 {
        assert!(start.elapsed() < Duration::from_secs(30), "no truth log");
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let (out, _) = wait_bounded(child, Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}\n{stderr}", out.status);
    assert!(stderr.contains("stopped at sim"), "{stderr}");
    let t = truth_times(&log);
    assert!(t.len() >= 10, "{} lines", t.len());
}

#[test]
fn a_bad_scenario_value_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[plant]\nrow_width_m = -3\n").unwrap();
    let (out, _) = run_bounded(&[
        "run",
        "--scenario",
        bad.to_str().unwrap(),
        "--duration-s",
        "1",
        "--mavlink-bind",
        "127.0.0.1:0",
        "--no-gcs",
        // A free port: tests run in parallel, and 7447 is the default.
        "--zenoh-listen",
        "tcp/127.0.0.1:0",
        "--no-camera",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("plant.row_width_m"), "{stderr}");
    assert!(stderr.contains("bad.toml"), "{stderr}");
}

#[test]
fn a_zero_speed_is_refused_by_name() {
    let (out, _) = run_bounded(&[
        "run",
        "--scenario",
        example().to_str().unwrap(),
        "--speed",
        "0",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("--speed"), "{stderr}");
}

#[test]
fn a_missing_scenario_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-scenario.toml");
    let (out, _) = run_bounded(&[
        "run",
        "--scenario",
        missing.to_str().unwrap(),
        "--mavlink-bind",
        "127.0.0.1:0",
        "--no-gcs",
        // A free port: tests run in parallel, and 7447 is the default.
        "--zenoh-listen",
        "tcp/127.0.0.1:0",
        "--no-camera",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains(missing.to_str().unwrap()), "{stderr}");
}
