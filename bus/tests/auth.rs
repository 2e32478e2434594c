//! Zenoh's user/password authentication and access control between real
//! sessions on loopback: a station that lets in the users of its users file,
//! vehicles that present their credentials, and the peers it must refuse
//! (none, a wrong password, an unknown user) or restrict (a valid vehicle
//! publishing under another's key).
//!
//! A refusal cannot be seen arriving, so each is bracketed: the hostile put
//! goes first, then a put that must arrive (on the same session where it has
//! one); once that has arrived, the hostile one would have too.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rowpilot_bus::zenoh::handlers::FifoChannelHandler;
use rowpilot_bus::zenoh::pubsub::Subscriber;
use rowpilot_bus::zenoh::sample::Sample;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_bus::{self as bus, BusAuth, BusConfig};
use rowpilot_core::protocol::{Event, EventKind, Topic, VehicleId};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn event(message: &str) -> Event {
    Event {
        v: 1,
        time_s: 1.0,
        kind: EventKind::Info,
        message: message.into(),
        ref_id: None,
        seq: 0,
    }
}

/// (key, message) of every event queued on `sub`.
fn drain(sub: &Subscriber<FifoChannelHandler<Sample>>, into: &mut Vec<(String, String)>) {
    while let Ok(Some(s)) = sub.try_recv() {
        let e: Event = bus::decode_sample(&s).unwrap();
        into.push((s.key_expr().as_str().to_string(), e.message));
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn vehicle(endpoint: &str, user: &str, password_file: PathBuf) -> Session {
    bus::open(&BusConfig::peer(&[], &[endpoint]).with_auth(BusAuth {
        user: Some(user.into()),
        password_file: Some(password_file),
        users_file: None,
    }))
    .unwrap()
}

#[test]
fn only_authenticated_vehicles_publish_and_only_under_their_own_keys() {
    let dir = tempfile::tempdir().unwrap();
    let users = write(dir.path(), "users", "uav-1:pw-one\nuav-2:pw-two\n");
    let pw_one = write(dir.path(), "one", "pw-one\n");
    let wrong = write(dir.path(), "wrong", "pw-two\n");
    let ep = format!("tcp/127.0.0.1:{}", free_port());

    let station = bus::open(&BusConfig::peer(&[&ep], &[]).with_auth(BusAuth {
        users_file: Some(users),
        ..BusAuth::default()
    }))
    .unwrap();
    let events = station
        .declare_subscriber(Topic::Event.all_vehicles())
        .wait()
        .unwrap();
    let alive = station
        .liveliness()
        .declare_subscriber(rowpilot_core::protocol::ALIVE_ALL)
        .wait()
        .unwrap();
    let mut got = Vec::new();

    // The authenticated vehicle reaches the station (retried: the
    // station's subscription reaches it asynchronously).
    let uav1 = vehicle(&ep, "uav-1", pw_one.clone());
    let id1 = VehicleId::new("uav-1").unwrap();
    let t0 = Instant::now();
    while !got.iter().any(|(_, m)| m == "hello") {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "uav-1 never arrived"
        );
        bus::put(&uav1, &id1.key(Topic::Event), &event("hello")).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        drain(&events, &mut got);
    }
    let _token = uav1
        .liveliness()
        .declare_token(id1.key(Topic::Alive))
        .wait()
        .unwrap();
    let first = alive
        .recv_timeout(Duration::from_secs(10))
        .unwrap()
        .unwrap();
    assert_eq!(first.key_expr().as_str(), "rowpilot/uav-1/alive");

    // uav-1's credentials do not make it uav-2: its put and its token under
    // uav-2's keys are dropped, the put after them on the same session
    // arrives.
    let id2 = VehicleId::new("uav-2").unwrap();
    let _fake_token = uav1
        .liveliness()
        .declare_token(id2.key(Topic::Alive))
        .wait()
        .unwrap();
    bus::put(&uav1, &id2.key(Topic::Event), &event("as uav-2")).unwrap();
    bus::put(&uav1, "rowpilot/*/event", &event("as everyone")).unwrap();
    bus::put(&uav1, &id1.key(Topic::Event), &event("after")).unwrap();

    // Peers without valid credentials cannot even connect.
    let open = bus::open(&BusConfig::peer(&[], &[&ep])).unwrap();
    let wrong_password = vehicle(&ep, "uav-1", wrong.clone());
    let unknown = vehicle(&ep, "uav-9", wrong);
    let hostile = [
        (&open, "rowpilot/uav-1/event"),
        (&wrong_password, "rowpilot/uav-1/event"),
        (&unknown, "rowpilot/uav-9/event"),
    ];
    // Each round: the hostile puts, then one that must arrive. Twenty
    // rounds over at least a second give every hostile session time to
    // have connected, had it been let in.
    for round in 0..20 {
        for (s, key) in hostile {
            bus::put(s, key, &event(&format!("hostile {round}"))).unwrap();
        }
        let mark = format!("mark {round}");
        bus::put(&uav1, &id1.key(Topic::Event), &event(&mark)).unwrap();
        let t0 = Instant::now();
        while !got.iter().any(|(_, m)| *m == mark) {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "{mark} never arrived"
            );
            std::thread::sleep(Duration::from_millis(10));
            drain(&events, &mut got);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    drain(&events, &mut got);
    assert!(got.iter().any(|(_, m)| m == "after"));
    let refused: Vec<_> = got
        .iter()
        .filter(|(k, m)| {
            k != "rowpilot/uav-1/event" || !(m == "hello" || m == "after" || m.starts_with("mark"))
        })
        .collect();
    assert!(refused.is_empty(), "let through: {refused:?}");
    // The only token the station holds is uav-1's own.
    assert!(alive.try_recv().unwrap().is_none());
    let tokens = station
        .liveliness()
        .get(rowpilot_core::protocol::ALIVE_ALL)
        .timeout(Duration::from_secs(1))
        .wait()
        .unwrap();
    let keys: Vec<String> = std::iter::from_fn(|| tokens.recv().ok())
        .filter_map(|r| r.into_result().ok())
        .map(|s| s.key_expr().as_str().to_string())
        .collect();
    assert_eq!(keys, ["rowpilot/uav-1/alive"]);
    // And none of the refused sessions is connected to anyone.
    for (s, _) in hostile {
        assert_eq!(s.info().peers_zid().wait().count(), 0);
    }
    let station_zid = station.info().zid().wait();
    assert!(uav1.info().peers_zid().wait().any(|z| z == station_zid));
}

#[test]
fn the_station_sends_a_vehicle_only_its_own_keys() {
    let dir = tempfile::tempdir().unwrap();
    let users = write(dir.path(), "users", "uav-1:pw-one\nuav-2:pw-two\n");
    let pw_one = write(dir.path(), "one", "pw-one\n");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let station = bus::open(&BusConfig::peer(&[&ep], &[]).with_auth(BusAuth {
        users_file: Some(users),
        ..BusAuth::default()
    }))
    .unwrap();
    let uav1 = vehicle(&ep, "uav-1", pw_one);
    // uav-1 listens to its own commands and to uav-2's (refused).
    let own = uav1
        .declare_subscriber("rowpilot/uav-1/command")
        .wait()
        .unwrap();
    let other = uav1
        .declare_subscriber("rowpilot/uav-2/command")
        .wait()
        .unwrap();
    let all = uav1
        .declare_subscriber("rowpilot/*/command")
        .wait()
        .unwrap();
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(10), "no command arrived");
        bus::put(&station, "rowpilot/uav-2/command", &event("for uav-2")).unwrap();
        bus::put(&station, "rowpilot/uav-1/command", &event("for uav-1")).unwrap();
        if own
            .recv_timeout(Duration::from_millis(100))
            .ok()
            .flatten()
            .is_some()
        {
            break;
        }
    }
    assert!(other.try_recv().unwrap().is_none());
    // The wildcard subscription was refused at the station: what reaches
    // it is only what uav-1's own subscription let through.
    while let Ok(Some(s)) = all.try_recv() {
        assert_eq!(s.key_expr().as_str(), "rowpilot/uav-1/command");
    }
}
