//! Real Zenoh routers on loopback: clients that never meet directly talk
//! through one router, and through two routers linked to each other (a
//! site's and the office's), as a fleet does.

use std::time::{Duration, Instant};

use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_bus::{self as bus, BusConfig, BusMode};
use rowpilot_core::protocol::{Command, CommandKind, Payload, Topic, VehicleId};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn router(listen: &str, connect: &[&str]) -> Session {
    bus::open(&BusConfig {
        mode: BusMode::Router,
        ..BusConfig::peer(&[listen], connect)
    })
    .unwrap()
}

fn client(router: &str) -> Session {
    bus::open(&BusConfig {
        mode: BusMode::Client,
        ..BusConfig::peer(&[], &[router])
    })
    .unwrap()
}

/// Puts a command from `from` until `to` hears it (the subscription
/// propagates through the routers asynchronously); the time it took.
fn crosses(from: &Session, to: &Session) -> Duration {
    let key = VehicleId::new("uav-1").unwrap().key(Topic::Command);
    let sub = to.declare_subscriber(key.clone()).wait().unwrap();
    let cmd = Command {
        v: Command::VERSION,
        id: "c1".into(),
        command: CommandKind::Pause,
    };
    let t0 = Instant::now();
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "nothing crossed in 15 s"
        );
        bus::put(from, &key, &cmd).unwrap();
        if let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(100)) {
            let got: Command = bus::decode_sample(&s).unwrap();
            assert_eq!(got, cmd);
            return t0.elapsed();
        }
    }
}

#[test]
fn clients_talk_through_one_router() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _router = router(&ep, &[]);
    let (a, b) = (client(&ep), client(&ep));
    crosses(&a, &b);
    crosses(&b, &a);
}

#[test]
fn clients_talk_through_two_linked_routers() {
    let office = format!("tcp/127.0.0.1:{}", free_port());
    let site = format!("tcp/127.0.0.1:{}", free_port());
    let _office = router(&office, &[]);
    // The site's router links to the office's, as a site server on LTE
    // does: its vehicles never reach the office directly.
    let _site = router(&site, &[&office]);
    let vehicle = client(&site);
    let station = client(&office);
    crosses(&vehicle, &station);
    crosses(&station, &vehicle);
}

#[test]
fn a_client_without_its_router_is_refused_naming_it() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let e = bus::open(&BusConfig {
        mode: BusMode::Client,
        ..BusConfig::peer(&[], &[&ep])
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains(&ep[4..]), "{e}");
}

#[test]
fn a_router_without_listen_is_refused_by_name() {
    let e = bus::open(&BusConfig {
        mode: BusMode::Router,
        ..BusConfig::peer(&[], &["tcp/127.0.0.1:7447"])
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("zenoh.listen") && e.contains("router"), "{e}");
}
