//! What the ground station's tests and benches share: a free loopback port
//! and a bearer token from the real login route.

use rowpilot_core::protocol::{CompensatorState, LinkHealth, MissionState, Payload, Telemetry};
use serde_json::{json, Value};

/// A TCP port free on 127.0.0.1 now (the OS picks it).
#[allow(dead_code)] // not every test binary needs one
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Logs `user` in on the server at `base` and returns its bearer token.
pub async fn bearer_token(
    http: &reqwest::Client,
    base: &str,
    user: &str,
    password: &str,
) -> String {
    let r: Value = http
        .post(format!("{base}/api/login"))
        .json(&json!({"user": user, "password": password}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    r["token"]
        .as_str()
        .unwrap_or_else(|| panic!("no token for {user}: {r}"))
        .to_string()
}

/// A vehicle's telemetry on a row at `t`, numbered `seq` (0: not numbered).
#[allow(dead_code)] // not every test binary sends telemetry
pub fn telemetry(t: f64, seq: u64) -> Telemetry {
    Telemetry {
        v: Telemetry::VERSION,
        time_s: t,
        position_ned: [1.0, 2.0, -13.0],
        velocity_ned: [3.0, 0.0, 0.0],
        lat_deg: Some(45.0),
        lon_deg: Some(9.0),
        alt_m: Some(133.0),
        attitude_deg: [0.0, 0.0, 0.0],
        mode: "OFFBOARD".into(),
        armed: true,
        battery_pct: Some(80.0),
        battery_v: None,
        gnss_fix: Some(3),
        satellites: Some(14),
        link: LinkHealth {
            autopilot: true,
            heartbeat_age_s: 0.1,
            camera: true,
        },
        state: MissionState::OnRow,
        row_index: Some(0),
        row_id: Some("R1".into()),
        cross_track_m: Some(0.2),
        heading_error_deg: Some(1.0),
        correction_m: 0.1,
        compensator: CompensatorState::default(),
        line_lost: false,
        seq,
    }
}
