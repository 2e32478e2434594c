//! What the ground station's tests and benches share: a free loopback port
//! and a bearer token from the real login route.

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
