//! Two real Zenoh peers on loopback: a frame with its metadata and a JSON
//! payload go across, and a frame whose bytes do not fit its metadata is
//! refused on arrival with the reason.

use std::time::{Duration, Instant};

use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::{self as bus, BusConfig};
use rowpilot_core::protocol::{
    Command, CommandKind, FrameMeta, Payload, PixelFormat, Topic, VehicleId,
};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn frames_and_payloads_cross_between_peers() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let a = bus::open(&BusConfig::peer(&[&ep], &[])).unwrap();
    let b = bus::open(&BusConfig::peer(&[], &[&ep])).unwrap();
    let id = VehicleId::new("t1").unwrap();
    let cam_key = id.key(Topic::Camera);
    let cmd_key = id.key(Topic::Command);
    let cams = b.declare_subscriber(cam_key.clone()).wait().unwrap();
    let cmds = b.declare_subscriber(cmd_key.clone()).wait().unwrap();
    let publisher = bus::frame_publisher(&a, &cam_key).unwrap();

    let meta = FrameMeta {
        v: FrameMeta::VERSION,
        time_s: 2.5,
        seq: 7,
        width: 4,
        height: 2,
        format: PixelFormat::Gray8,
    };
    let bad = FrameMeta {
        seq: 8,
        width: 5,
        ..meta.clone()
    };
    let cmd = Command {
        v: Command::VERSION,
        id: "c1".into(),
        command: CommandKind::Start,
    };
    // The subscription reaches the publisher asynchronously: repeat until
    // the first arrives, then check the rest.
    let end = Instant::now() + Duration::from_secs(10);
    let first = loop {
        assert!(Instant::now() < end, "no frame crossed in 10 s");
        bus::put_frame(&publisher, &meta, vec![9u8; 8]).unwrap();
        if let Ok(Some(s)) = cams.recv_timeout(Duration::from_millis(100)) {
            break s;
        }
    };
    let (m, bytes) = bus::frame_of(&first).unwrap();
    assert_eq!((m, bytes), (meta.clone(), vec![9u8; 8]));

    // Frames are dropped under congestion by design (a late frame is worth
    // less than the next), so the bad one too is sent until one arrives.
    let end = Instant::now() + Duration::from_secs(10);
    let e = loop {
        assert!(Instant::now() < end, "no bad frame crossed in 10 s");
        bus::put_frame(&publisher, &bad, vec![9u8; 8]).unwrap();
        if let Ok(Some(s)) = cams.recv_timeout(Duration::from_millis(100)) {
            if bus::attachment_of::<FrameMeta>(&s).unwrap().seq == 8 {
                break bus::frame_of(&s).unwrap_err().to_string();
            }
        }
    };
    assert!(
        e.contains("needs 10 bytes, got 8") && e.contains("rowpilot/t1/camera"),
        "{e}"
    );

    let end = Instant::now() + Duration::from_secs(10);
    let got = loop {
        assert!(Instant::now() < end, "no command crossed in 10 s");
        bus::put(&a, &cmd_key, &cmd).unwrap();
        if let Ok(Some(s)) = cmds.recv_timeout(Duration::from_millis(100)) {
            break s;
        }
    };
    assert_eq!(bus::decode_sample::<Command>(&got).unwrap(), cmd);
    a.put(&cmd_key, "{\"v\":9}")
        .congestion_control(bus::zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
    // Repeats of the good command may still be on their way: skip them.
    let e = loop {
        let s = cmds
            .recv_timeout(Duration::from_secs(5))
            .unwrap()
            .expect("the bad command arrives");
        if let Err(e) = bus::decode_sample::<Command>(&s) {
            break e.to_string();
        }
    };
    assert!(e.contains("v=9"), "{e}");
}
