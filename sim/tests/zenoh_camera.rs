//! `run_sim` in process publishing on real Zenoh sessions over loopback: a
//! vehicle hovering at a known pose above row R1 (armed in Hold in
//! process, GNSS noise and wind off, so it stays there to micrometres), and
//! a second session that receives its camera frames and its truth.
//!
//! Checked: frame size, format and byte count; `time_s` = seq / fps, so
//! consecutive frames step by 1/fps of sim time; the frame is the render of
//! the known pose (same world, same per-frame noise) and the row's
//! projected centre line lies on the dark panel band; the truth's
//! cross-track error is the known offset.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::MavCmd;
use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::{self as bus, BusConfig};
use rowpilot_core::protocol::{FrameMeta, PixelFormat, Topic, VehicleId};
use rowpilot_sim::autopilot::FORCE_MAGIC;
use rowpilot_sim::camera::{row_truth, Pose};
use rowpilot_sim::cli::{run_sim_with, RunArgs, RunReport};
use rowpilot_sim::feed::{camera_world, frame_post, render_frame, FramePacing};
use rowpilot_sim::scenario::{CameraFormat, Scenario};
use rowpilot_sim::truth::Truth;

const ALTITUDE_M: f64 = 12.0;
/// Right of row R1's centre line (positive cross-track).
const OFFSET_M: f64 = 1.0;
const FPS: f64 = 10.0;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The example plant, calm and noiseless, a small camera (cheap renders),
/// the vehicle hovering 12 m up, 1 m right of the middle of row R1.
fn hover_scenario(format: CameraFormat) -> Scenario {
    let mut s = Scenario::from_toml_str(
        "seed = 5\n[gnss]\nrandom_walk_sigma_m = 0.0\nwhite_sigma_m = 0.0\nvelocity_sigma_m_s = 0.0\n\
         [wind]\nmean_m_s = 0.0\ngust_m_s = 0.0\n\
         [camera]\nwidth = 160\nheight = 120\nhfov_deg = 60.0\nfps = 10\n",
    )
    .unwrap();
    s.camera.format = format;
    let h = s.plant.heading_deg.to_radians();
    let mid = s.plant.row_length_m / 2.0;
    let (along, right) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
    s.vehicle.start_ned = [
        mid * along[0] + OFFSET_M * right[0],
        mid * along[1] + OFFSET_M * right[1],
        -ALTITUDE_M,
    ];
    s
}

struct Run {
    handle: std::thread::JoinHandle<anyhow::Result<RunReport>>,
    stop: Arc<AtomicBool>,
    endpoint: String,
    _dir: tempfile::TempDir,
}

/// Starts `run_sim` in a thread at 2x on a free Zenoh port, the vehicle
/// armed in Hold before the first pass (so it hovers where it starts).
fn start(scenario: &Scenario, vehicle: &str) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let path: PathBuf = dir.path().join("hover.toml");
    std::fs::write(&path, toml::to_string(scenario).unwrap()).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut a = RunArgs::new(&path);
    a.speed = 2.0;
    // A backstop: the test stops the run as soon as it has what it needs.
    a.duration_s = Some(120.0);
    a.zenoh_listen = vec![endpoint.clone()];
    a.mavlink_bind = "127.0.0.1:0".parse().unwrap();
    a.mavlink_remote = "127.0.0.1:9".parse().unwrap();
    a.no_gcs = true;
    a.vehicle = VehicleId::new(vehicle).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        run_sim_with(&a, &flag, |sitl, ap| {
            let force_arm = [1.0, FORCE_MAGIC, 0.0, 0.0, 0.0, 0.0, 0.0];
            ap.command(sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, force_arm);
        })
    });
    Run {
        handle,
        stop,
        endpoint,
        _dir: dir,
    }
}

impl Run {
    fn finish(self) -> RunReport {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().expect("run_sim panicked").unwrap()
    }
}

fn luma(px: &[u8]) -> f64 {
    0.299 * px[0] as f64 + 0.587 * px[1] as f64 + 0.114 * px[2] as f64
}

#[test]
fn hover_frames_and_truth_arrive_over_zenoh() {
    let scenario = hover_scenario(CameraFormat::Rgb8);
    let run = start(&scenario, "hover1");
    let sub = bus::open(&BusConfig::peer(&[], &[&run.endpoint])).unwrap();
    let key = VehicleId::new("hover1").unwrap().key(Topic::Camera);
    let frames = sub.declare_subscriber(key).wait().unwrap();
    let truths = sub
        .declare_subscriber(VehicleId::new("hover1").unwrap().truth_key())
        .wait()
        .unwrap();

    // Polled against a deadline: the subscription reaches the sim's
    // session asynchronously, and early frames may go to nobody.
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut got: Vec<(FrameMeta, Vec<u8>)> = Vec::new();
    let mut truth: Vec<Truth> = Vec::new();
    while (got.len() < 8 || truth.len() < 10) && Instant::now() < deadline {
        if let Ok(Some(s)) = frames.recv_timeout(Duration::from_millis(20)) {
            got.push(bus::frame_of(&s).expect("a well-formed frame"));
        }
        while let Ok(Some(s)) = truths.try_recv() {
            truth.push(bus::decode_sample(&s).expect("a truth message"));
        }
    }
    let report = run.finish();
    assert!(got.len() >= 8, "{} frames in 60 s", got.len());
    assert!(truth.len() >= 10, "{} truth messages in 60 s", truth.len());

    let cam = scenario.camera();
    for (m, bytes) in &got {
        assert_eq!((m.width, m.height, m.format), (160, 120, PixelFormat::Rgb8));
        assert_eq!(bytes.len(), 160 * 120 * 3);
        // Exposure k at k / fps of sim time, exactly as counted.
        assert!((m.time_s - m.seq as f64 / FPS).abs() < 1e-9, "{m:?}");
    }
    let steps: Vec<f64> = got
        .windows(2)
        .filter(|w| w[1].0.seq == w[0].0.seq + 1)
        .map(|w| w[1].0.time_s - w[0].0.time_s)
        .collect();
    assert!(!steps.is_empty(), "no two consecutive frames");
    assert!(
        steps.iter().all(|d| (d - 1.0 / FPS).abs() < 1e-9),
        "{steps:?}"
    );

    // The frame is the render of the known pose: same world, same noise.
    // The hover moves the vehicle by micrometres, which may flip the
    // rounding of a few anti-aliased pixels, no more.
    let [n, e, d] = scenario.vehicle.start_ned;
    let pose = Pose {
        position_ned: nalgebra::Vector3::new(n, e, d),
        roll: 0.0,
        pitch: 0.0,
        yaw: 0.0,
    };
    let world = camera_world(&scenario).unwrap();
    let (m, bytes) = got.last().unwrap();
    let expected = render_frame(
        &world,
        &cam,
        &pose,
        CameraFormat::Rgb8,
        &frame_post(scenario.seed, m.seq),
    );
    let differ = bytes.iter().zip(&expected).filter(|(a, b)| a != b).count();
    let worst = bytes
        .iter()
        .zip(&expected)
        .map(|(a, b)| a.abs_diff(*b))
        .max()
        .unwrap();
    eprintln!(
        "frame {}: {differ} of {} bytes differ from the render of the nominal pose, by at most {worst}",
        m.seq,
        bytes.len()
    );
    assert!(
        differ * 100 < bytes.len() && worst <= 3,
        "{differ} differ, worst {worst}"
    );

    // The row's projected centre line lies on the dark panel band: dark
    // across the middle of the band, brighter ground a row width beyond.
    let row = &scenario.true_plant().rows[0];
    let t = row_truth(row, &cam, &pose).unwrap();
    let (w, h) = (160usize, 120usize);
    let (mut inside, mut outside) = (Vec::new(), Vec::new());
    for y in (10..h - 10).step_by(4) {
        let xc = t.midline.x_at(y as f64 + 0.5, h as f64);
        for x in 0..w {
            let dx = (x as f64 + 0.5 - xc).abs();
            let l = luma(&bytes[(y * w + x) * 3..]);
            if dx < 0.25 * t.width_px {
                inside.push(l);
            } else if dx > 1.0 * t.width_px && dx < 1.6 * t.width_px {
                outside.push(l);
            }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (li, lo) = (mean(&inside), mean(&outside));
    eprintln!(
        "row R1 at x {:.1} px, width {:.1} px: luma {li:.0} on it, {lo:.0} beside it",
        t.midline.x_px, t.width_px
    );
    assert!(li + 30.0 < lo, "band luma {li:.0}, ground {lo:.0}");

    // The truth: the known position, 1 m right of R1's centre line.
    for m in &truth {
        assert_eq!(m.nearest_row.as_deref(), Some("R1"), "{m:?}");
        let ct = m.cross_track_m.unwrap();
        assert!((ct - OFFSET_M).abs() < 0.01, "cross-track {ct}");
        assert!((m.true_ned[2] + ALTITUDE_M).abs() < 0.01, "{m:?}");
    }
    let dt: Vec<f64> = truth
        .windows(2)
        .map(|w| w[1].time_s - w[0].time_s)
        .collect();
    // 20 Hz of sim time: message k at the first loop pass (10 ms apart) at
    // or after k / 20 s, stamped with that pass's time.
    assert!(dt.iter().all(|d| (d - 0.05).abs() <= 0.0101), "{dt:?}");
    for m in &truth {
        let late = m.time_s - (m.time_s / 0.05 + 1e-6).floor() * 0.05;
        assert!((-1e-9..=0.0101).contains(&late), "{} s", m.time_s);
    }

    let f = &report.feed;
    assert_eq!(f.frames_due, f.frames_rendered + f.frames_dropped, "{f:?}");
    assert!(f.frames_published >= got.len() as u64, "{f:?}");
    assert!(f.truth_published >= truth.len() as u64, "{f:?}");
    assert_eq!(f.publish_errors, 0, "{f:?}");
    assert!(f.render_ms_p50.is_some() && f.render_ms_p95 >= f.render_ms_p50);
}

#[test]
fn gray8_frames_are_the_luma_on_the_vehicle_s_key() {
    let scenario = hover_scenario(CameraFormat::Gray8);
    let run = start(&scenario, "mono-2");
    let sub = bus::open(&BusConfig::peer(&[], &[&run.endpoint])).unwrap();
    let frames = sub
        .declare_subscriber("rowpilot/mono-2/camera")
        .wait()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let got = loop {
        assert!(Instant::now() < deadline, "no gray frame in 60 s");
        if let Ok(Some(s)) = frames.recv_timeout(Duration::from_millis(50)) {
            break bus::frame_of(&s).unwrap();
        }
    };
    let report = run.finish();
    let (m, bytes) = got;
    assert_eq!(
        (m.width, m.height, m.format),
        (160, 120, PixelFormat::Gray8)
    );
    assert_eq!(bytes.len(), 160 * 120);
    // The luma of what the colour camera would have given.
    let [n, e, d] = scenario.vehicle.start_ned;
    let pose = Pose::level(n, e, -d, 0.0);
    let world = camera_world(&scenario).unwrap();
    let post = frame_post(scenario.seed, m.seq);
    let rgb = render_frame(&world, &scenario.camera(), &pose, CameraFormat::Rgb8, &post);
    let worst = bytes
        .iter()
        .zip(rgb.chunks(3))
        .map(|(g, c)| (*g as f64 - luma(c)).abs())
        .fold(0.0, f64::max);
    assert!(worst <= 4.0, "gray differs from the luma by {worst}");
    assert!(report.feed.frames_published >= 1);
}

/// Runs the hover for `sim_s` of sim time at 100x with a 1280x960 camera at
/// 30 fps (3000 frames a wall second asked of one render worker), paced by
/// `pacing`.
fn flood_of_frames(pacing: FramePacing, sim_s: f64) -> RunReport {
    let mut scenario = hover_scenario(CameraFormat::Rgb8);
    (
        scenario.camera.width,
        scenario.camera.height,
        scenario.camera.fps,
    ) = (1280, 960, 30.0);
    let dir = tempfile::tempdir().unwrap();
    let path: PathBuf = dir.path().join("flood.toml");
    std::fs::write(&path, toml::to_string(&scenario).unwrap()).unwrap();
    let mut a = RunArgs::new(&path);
    a.speed = 100.0;
    a.duration_s = Some(sim_s);
    a.zenoh_listen = vec![format!("tcp/127.0.0.1:{}", free_port())];
    a.mavlink_bind = "127.0.0.1:0".parse().unwrap();
    a.mavlink_remote = "127.0.0.1:9".parse().unwrap();
    a.no_gcs = true;
    a.frame_pacing = pacing;
    run_sim_with(&a, &AtomicBool::new(false), |_, _| {}).unwrap()
}

#[test]
fn lockstep_publishes_every_frame_a_dropping_camera_cannot_keep_up_with() {
    let drop = flood_of_frames(FramePacing::Drop, 2.0).feed;
    assert!(drop.frames_dropped > 0, "{drop:?}");
    let lock = flood_of_frames(FramePacing::Lockstep, 2.0);
    let f = &lock.feed;
    // Frames 0..=60 are due in [0, 2] s at 30 fps.
    assert!((60..=61).contains(&f.frames_due), "{f:?}");
    assert_eq!(f.frames_dropped, 0, "{f:?}");
    assert_eq!(f.frames_rendered, f.frames_due, "{f:?}");
    assert_eq!(f.frames_published, f.frames_due, "{f:?}");
    // The sim waited for them: slower than asked, and it says so.
    assert!(
        lock.real_time_factor.is_some_and(|r| r < 100.0),
        "{:?}",
        lock.real_time_factor
    );
}
