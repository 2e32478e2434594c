//! `rowpilot-sim camera` against a stand-in of an external autopilot's SITL
//! on loopback UDP (what ArduPilot sends: HEARTBEAT, ATTITUDE with its boot
//! time, SIMSTATE and SIM_STATE with the true pose): the frames it
//! publishes on Zenoh are stamped with that boot time and rendered at the
//! true pose, the truth's cross-track is to the TRUE rows, it asks the
//! autopilot for the true state, a reboot starts its schedule again, and
//! the real binary refuses bad flags naming them.

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavState, MavType, ATTITUDE_DATA,
    HEARTBEAT_DATA, SIMSTATE_DATA, SIM_STATE_DATA,
};
use mavlink::MavHeader;
use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::{self as bus, BusConfig};
use rowpilot_core::geodesy::LocalFrame;
use rowpilot_core::protocol::{FrameMeta, Topic, Truth, VehicleId};
use rowpilot_sim::external::{run_camera, AutopilotUrl};
use rowpilot_sim::feed::{FeedConfig, FramePacing};
use rowpilot_sim::scenario::{CameraFormat, Scenario};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn send(sock: &UdpSocket, to: u16, msg: &MavMessage) {
    let mut buf = Vec::new();
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    mavlink::write_v2_msg(&mut buf, h, msg).unwrap();
    let _ = sock.send_to(&buf, ("127.0.0.1", to));
}

#[test]
fn frames_follow_the_external_autopilots_true_pose_and_clock() {
    let mut scenario = Scenario::default();
    scenario.camera.width = 160;
    scenario.camera.height = 120;
    scenario.camera.fps = 10.0;
    let origin = scenario.plant.origin.geo_point();
    let frame = LocalFrame::new(origin).unwrap();
    // Hovering 12 m above a point 2 m right of row R1's centre line.
    let truth_plant = scenario.true_plant();
    let r1 = &truth_plant.rows[0];
    let mid = [
        (r1.start[0] + r1.end[0]) / 2.0,
        (r1.start[1] + r1.end[1]) / 2.0,
    ];
    let h = r1.heading_rad();
    let at = [mid[0] - 2.0 * h.sin(), mid[1] + 2.0 * h.cos()];
    let g = frame.to_geo([at[0], at[1], -12.0]);

    let cam_port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let vehicle = VehicleId::new("extcam").unwrap();
    let feed = FeedConfig {
        vehicle: vehicle.clone(),
        bus: BusConfig::peer(&[endpoint.as_str()], &[]),
        camera: true,
        format: CameraFormat::Rgb8,
        pacing: FramePacing::Drop,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let camera = {
        let (stop, scenario) = (stop.clone(), scenario.clone());
        let url = AutopilotUrl::UdpIn(format!("127.0.0.1:{cam_port}"));
        std::thread::spawn(move || run_camera(&scenario, &url, &feed, &stop))
    };
    let sub = bus::open(&BusConfig::peer(&[], &[&endpoint])).unwrap();
    let frames = sub
        .declare_subscriber(vehicle.key(Topic::Camera))
        .wait()
        .unwrap();
    let truths = sub.declare_subscriber(vehicle.truth_key()).wait().unwrap();

    // The stand-in autopilot: 50 Hz of its time, at 5x; boots again at
    // t = 8 s.
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(1)))
        .unwrap();
    let mut asked = Vec::new();
    let mut got: Vec<FrameMeta> = Vec::new();
    let mut truth: Vec<Truth> = Vec::new();
    let start = Instant::now();
    let mut t = 5.0f64;
    let mut rebooted = false;
    while start.elapsed() < Duration::from_secs(40)
        && !(rebooted && got.iter().any(|m| m.time_s < 2.0))
    {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        send(&sock, cam_port, &hb);
        let ms = (t * 1000.0) as u32;
        send(
            &sock,
            cam_port,
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: ms,
                yaw: h as f32,
                ..Default::default()
            }),
        );
        send(
            &sock,
            cam_port,
            &MavMessage::SIM_STATE(SIM_STATE_DATA {
                alt: g.alt_m as f32,
                ..Default::default()
            }),
        );
        send(
            &sock,
            cam_port,
            &MavMessage::SIMSTATE(SIMSTATE_DATA {
                lat: (g.lat_deg * 1e7).round() as i32,
                lng: (g.lon_deg * 1e7).round() as i32,
                yaw: h as f32,
                ..Default::default()
            }),
        );
        let mut buf = [0u8; 512];
        while let Ok(n) = sock.recv(&mut buf) {
            let mut r = mavlink::MavlinkReader::new(&buf[..n]);
            if let Ok((_, MavMessage::COMMAND_LONG(c))) = r.read_any_message::<MavMessage>() {
                if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                    asked.push(c.param1 as u32);
                }
            }
        }
        while let Ok(Some(s)) = frames.try_recv() {
            got.push(bus::frame_of(&s).unwrap().0);
        }
        while let Ok(Some(s)) = truths.try_recv() {
            truth.push(bus::decode_sample(&s).unwrap());
        }
        std::thread::sleep(Duration::from_millis(4));
        t += 0.02;
        if t > 8.0 && !rebooted {
            rebooted = true;
            t = 0.5;
        }
    }
    stop.store(true, Ordering::Relaxed);
    let report = camera.join().unwrap().unwrap();

    // It asked for the true state and the boot clock.
    for id in [164, 108, 30] {
        assert!(asked.contains(&id), "message {id} not asked for: {asked:?}");
    }
    assert!(report.poses > 50, "{report:?}");
    assert_eq!(report.reboots, 1, "{report:?}");
    let before: Vec<&FrameMeta> = got.iter().filter(|m| m.time_s >= 5.0).collect();
    assert!(
        before.len() >= 5,
        "{} frames before the reboot",
        before.len()
    );
    // Exposures on the 10 fps grid of the autopilot's clock.
    for m in &got {
        let k = m.time_s * 10.0;
        assert!((k - k.round()).abs() < 1e-6, "{m:?}");
        assert_eq!((m.width, m.height), (160, 120));
    }
    // After the reboot the schedule starts again from the new clock, and
    // the frame numbers go on.
    let after: Vec<&FrameMeta> = got.iter().filter(|m| m.time_s < 2.0).collect();
    assert!(!after.is_empty(), "no frame after the reboot");
    assert!(after[0].seq > before.last().unwrap().seq);
    // The truth: 2 m right of R1, at 12 m, in the plant's frame.
    let last = truth.last().expect("truth published");
    assert_eq!(last.nearest_row.as_deref(), Some(r1.id.as_str()));
    let x = last.cross_track_m.unwrap();
    assert!((x - 2.0).abs() < 0.05, "cross-track {x}");
    assert!((last.true_ned[2] + 12.0).abs() < 0.05, "{last:?}");
}

#[test]
fn the_camera_command_refuses_bad_flags_naming_them() {
    let bin = env!("CARGO_BIN_EXE_rowpilot-sim");
    let run = |args: &[&str]| {
        let out = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let example = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/example.toml");
    for (url, says) in [
        ("serial:/dev/ttyS0:57600", "not supported"),
        ("udpin:127.0.0.1", "HOST:PORT"),
        ("tcp:127.0.0.1:99999", "port"),
        (&"x".repeat(5000)[..], "udpin:HOST:PORT"),
    ] {
        let (code, err) = run(&["camera", "--scenario", example, "--mavlink", url]);
        assert_eq!(code, Some(2), "{url}: {err}");
        assert!(
            err.contains("--mavlink") && err.contains(says),
            "{url}: {err}"
        );
    }
    let (code, err) = run(&[
        "camera",
        "--scenario",
        "/nonexistent.toml",
        "--mavlink",
        "udpin:127.0.0.1:0",
    ]);
    assert_ne!(code, Some(0));
    assert!(err.contains("/nonexistent.toml"), "{err}");
    let (code, err) = run(&["camera", "--mavlink", "udpin:127.0.0.1:0"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("--scenario"), "{err}");
}
