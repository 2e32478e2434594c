//! The station as the operator sees it: its HTTP API logged in, a browser
//! client on its WebSocket that keeps the fan-out busy, and approvals of
//! the agents' proposals through it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use futures_util::StreamExt;
use rowpilot_core::protocol::Proposal;
use serde_json::{json, Value};

use crate::demo::OPERATOR;

/// The station's HTTP API, as the operator.
pub(super) struct Api {
    rt: tokio::runtime::Runtime,
    http: reqwest::Client,
    base: String,
    token: String,
}

impl Api {
    pub(super) fn login(base: String) -> anyhow::Result<Self> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let http = reqwest::Client::new();
        let t0 = Instant::now();
        let token = loop {
            let r = rt.block_on(async {
                http.post(format!("{base}/api/login"))
                    .json(&json!({"user": OPERATOR.0, "password": OPERATOR.1}))
                    .send()
                    .await?
                    .json::<Value>()
                    .await
            });
            match r {
                Ok(v) if v["token"].is_string() => break v["token"].as_str().unwrap().to_string(),
                Ok(v) => bail!("login refused: {v}"),
                Err(e) if t0.elapsed() > Duration::from_secs(30) => {
                    bail!("the station never answered at {base}: {e}")
                }
                Err(_) => std::thread::sleep(Duration::from_millis(200)),
            }
        };
        Ok(Self {
            rt,
            http,
            base,
            token,
        })
    }

    fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Value>,
    ) -> anyhow::Result<Value> {
        self.rt.block_on(async {
            let mut rq = self
                .http
                .request(method, format!("{}{path}", self.base))
                .bearer_auth(&self.token);
            if let Some(b) = body {
                rq = rq.json(&b);
            }
            let r = rq.send().await?;
            let status = r.status();
            let v: Value = r.json().await.unwrap_or(Value::Null);
            if !status.is_success() {
                bail!("{path}: {status}: {v}");
            }
            Ok(v)
        })
    }

    pub(super) fn get(&self, path: &str) -> anyhow::Result<Value> {
        self.call(reqwest::Method::GET, path, None)
    }

    pub(super) fn post(&self, path: &str, body: Value) -> anyhow::Result<Value> {
        self.call(reqwest::Method::POST, path, Some(body))
    }
}

/// A browser client on the station's WebSocket for the whole flight, so
/// that the fan-out has someone to send to; it counts what it gets.
pub(super) fn browser(
    api: &Api,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<std::thread::JoinHandle<u64>> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut rq = format!("{}/api/ws", api.base.replacen("http", "ws", 1)).into_client_request()?;
    rq.headers_mut()
        .insert("authorization", format!("Bearer {}", api.token).parse()?);
    Ok(std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("a runtime");
        rt.block_on(async move {
            let Ok((mut ws, _)) = tokio_tungstenite::connect_async(rq).await else {
                return 0;
            };
            let mut n = 0;
            while !stop.load(Ordering::Relaxed) {
                match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
                    Ok(Some(Ok(_))) => n += 1,
                    Ok(_) => break,
                    Err(_) => {}
                }
            }
            n
        })
    }))
}

/// Approves proposal `p` at the station, as the operator.
pub(super) fn approve(api: &Api, p: &Proposal) -> anyhow::Result<()> {
    // The station stores it as it arrives; find its row.
    for _ in 0..50 {
        let pending = api.get("/api/proposals?status=pending")?;
        if let Some(row) = pending
            .as_array()
            .and_then(|a| a.iter().find(|r| r["proposal_id"] == p.id.as_str()))
        {
            let id = row["id"].as_i64().context("a proposal row id")?;
            api.post(
                &format!("/api/proposals/{id}/decision"),
                json!({"approved": true, "comment": "fleet bench"}),
            )?;
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!("proposal {} never reached the station", p.id)
}
