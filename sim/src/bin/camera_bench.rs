//! `camera_bench`: the real-time factor of `rowpilot-sim run` with the
//! camera publishing. Runs `run_sim` in process on a scenario (the example
//! by default) with the vehicle hovering 12 m above the middle of row 1
//! (armed in Hold in process, no MAVLink peer needed), a second Zenoh
//! session subscribed to the camera so that every frame really goes out,
//! and prints one JSON line: sim and wall time, real-time factor, frames
//! due / rendered / published / received / dropped, render time p50/p95.
//!
//! ```sh
//! cargo run --release -p rowpilot-sim --bin camera_bench -- [--speed 10] [--sim-s 30] \
//!     [--scenario FILE] [--format rgb8|gray8]
//! ```
//!
//! With `--render-only N` it runs no SITL: it renders N frames on this
//! thread at that hover (small roll/pitch/yaw and position changes from
//! frame to frame, so the pose is never exactly repeated) with the live
//! renderer the feed uses, and with `--full` also with the test set's full
//! renderer (what the feed used before; it splits rows over the cores),
//! and prints the render times.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use mavlink::dialects::ardupilotmega::MavCmd;
use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::{self as bus, BusConfig};
use rowpilot_core::protocol::Topic;
use rowpilot_sim::autopilot::FORCE_MAGIC;
use rowpilot_sim::cli::{run_sim_with, RunArgs};
use rowpilot_sim::scenario::{CameraFormat, Scenario};

#[derive(Debug, Parser)]
struct Args {
    /// --speed of the run.
    #[arg(long, default_value_t = 10.0)]
    speed: f64,
    /// Sim seconds to fly.
    #[arg(long, default_value_t = 30.0)]
    sim_s: f64,
    /// Scenario (default: sim/scenarios/example.toml); its vehicle is moved
    /// to 12 m above the middle of row 1.
    #[arg(long)]
    scenario: Option<std::path::PathBuf>,
    #[arg(long, value_enum, default_value = "rgb8")]
    format: CameraFormat,
    /// Render this many frames in process instead of running the SITL.
    #[arg(long)]
    render_only: Option<usize>,
    /// With --render-only: also time the full (test-set) renderer.
    #[arg(long)]
    full: bool,
}

/// Median and 95th percentile of `ms`.
fn p50_p95(mut ms: Vec<f64>) -> (f64, f64) {
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.95))
}

/// `--render-only`: render times of the live and (optionally) full paths.
fn render_only(scenario: &Scenario, frames: usize, full: bool) -> anyhow::Result<()> {
    use rowpilot_sim::camera::{render, LiveRenderer, Modality, Pose};
    use rowpilot_sim::feed::{camera_world, frame_post};
    let world = camera_world(scenario)?;
    let cam = scenario.camera();
    let [n, e, d] = scenario.vehicle.start_ned;
    let h = scenario.plant.heading_deg.to_radians();
    let pose = |k: usize| {
        let s = k as f64 * 0.37;
        Pose {
            position_ned: nalgebra::Vector3::new(n + 0.02 * s.sin(), e + 0.3 * s.cos(), d),
            roll: 0.05 * s.sin(),
            pitch: 0.05 * (1.3 * s).cos(),
            yaw: h + 0.03 * (0.7 * s).sin(),
        }
    };
    let mut live = LiveRenderer::new(world.clone(), cam);
    let mut bytes = Vec::new();
    let t = Instant::now();
    live.render_rgb_into(&pose(0), &frame_post(scenario.seed, 0), &mut bytes);
    let first_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut live_ms = Vec::new();
    for k in 1..=frames {
        let t = Instant::now();
        live.render_rgb_into(&pose(k), &frame_post(scenario.seed, k as u64), &mut bytes);
        live_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let (lp50, lp95) = p50_p95(live_ms);
    let mut out = serde_json::json!({
        "camera": format!("{}x{}", cam.width, cam.height),
        "frames": frames,
        "live_first_frame_ms": first_ms,
        "live_ms_p50": lp50,
        "live_ms_p95": lp95,
    });
    if full {
        let mut full_ms = Vec::new();
        for k in 1..=frames.min(20) {
            let t = Instant::now();
            let post = frame_post(scenario.seed, k as u64);
            std::hint::black_box(render(&world, &cam, &pose(k), Modality::Rgb, &post));
            full_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let (fp50, fp95) = p50_p95(full_ms);
        out["full_ms_p50"] = fp50.into();
        out["full_ms_p95"] = fp95.into();
    }
    println!("{out}");
    Ok(())
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let path = args.scenario.clone().unwrap_or_else(|| {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/example.toml")
    });
    let mut scenario = Scenario::from_file(&path).with_context(|| path.display().to_string())?;
    let h = scenario.plant.heading_deg.to_radians();
    let mid = scenario.plant.row_length_m / 2.0;
    scenario.vehicle.start_ned = [mid * h.cos(), mid * h.sin(), -12.0];
    if let Some(frames) = args.render_only {
        return render_only(&scenario, frames.max(1), args.full);
    }
    let file = std::env::temp_dir().join(format!("camera_bench_{}.toml", std::process::id()));
    std::fs::write(&file, toml::to_string(&scenario)?)?;

    let ep = format!("tcp/127.0.0.1:{}", free_port()?);
    // Stands in for the agent's MAVLink port; nothing reads it.
    let sink = UdpSocket::bind("127.0.0.1:0")?;
    let mut run = RunArgs::new(&file);
    run.speed = args.speed;
    run.duration_s = Some(args.sim_s);
    run.zenoh_listen = vec![ep.clone()];
    run.mavlink_bind = "127.0.0.1:0".parse()?;
    run.mavlink_remote = sink.local_addr()?;
    run.no_gcs = true;
    run.camera_format = Some(args.format);

    let sub_session = bus::open(&BusConfig::peer(&[], &[&ep]))?;
    let received = Arc::new(AtomicU64::new(0));
    let bytes = Arc::new(AtomicU64::new(0));
    let (r, b) = (received.clone(), bytes.clone());
    let _sub = sub_session
        .declare_subscriber(run.vehicle.key(Topic::Camera))
        .callback(move |s| {
            r.fetch_add(1, Ordering::Relaxed);
            b.fetch_add(s.payload().len() as u64, Ordering::Relaxed);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;

    let stop = AtomicBool::new(false);
    let t0 = Instant::now();
    let report = run_sim_with(&run, &stop, |sitl, ap| {
        let arm = [1.0, FORCE_MAGIC, 0.0, 0.0, 0.0, 0.0, 0.0];
        ap.command(sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
    })?;
    let total_s = t0.elapsed().as_secs_f64();
    // Frames in flight arrive within a few milliseconds.
    std::thread::sleep(Duration::from_millis(200));
    let _ = std::fs::remove_file(&file);
    let f = &report.feed;
    let c = &scenario.camera;
    println!(
        "{}",
        serde_json::json!({
            "speed": args.speed,
            "camera": format!("{}x{} {:?} @ {} fps", c.width, c.height, args.format, c.fps),
            "sim_s": report.sim_s,
            "wall_s": report.wall_s,
            "wall_with_setup_s": total_s,
            "real_time_factor": report.real_time_factor,
            "slips": report.slips,
            "frames_due": f.frames_due,
            "frames_rendered": f.frames_rendered,
            "frames_published": f.frames_published,
            "frames_received": received.load(Ordering::Relaxed),
            "bytes_received": bytes.load(Ordering::Relaxed),
            "frames_dropped": f.frames_dropped,
            "render_ms_p50": f.render_ms_p50,
            "render_ms_p95": f.render_ms_p95,
            "truth_published": f.truth_published,
            "publish_errors": f.publish_errors,
        })
    );
    Ok(())
}
