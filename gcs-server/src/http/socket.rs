//! The live socket: telemetry, detections and overlay frames pushed to the
//! browser over a WebSocket (JSON first, never dropped; then the newest
//! frame), closed when the caller's login ends; and its fan-out statistics.

use axum::extract::State;
use axum::response::Response;
use axum::routing::get;
use axum::Json;

use super::Access::At;
use super::{AppState, Caller, RouteDoc};
use crate::auth::Role::Viewer;
use crate::live::{FrameHead, LiveMessage, LiveStats};

pub(super) fn routes() -> Vec<RouteDoc> {
    vec![
        RouteDoc::new(
            "get",
            "/api/ws",
            At(Viewer),
            "WebSocket: live JSON and overlay frames",
            get(ws),
        )
        .upgrade::<LiveMessage, FrameHead>(),
        RouteDoc::new(
            "get",
            "/api/live/stats",
            At(Viewer),
            "live fan-out: clients, Zenoh-arrival-to-send delays, frames replaced",
            get(live_stats),
        )
        .returns::<LiveStats>(),
    ]
}

async fn live_stats(State(st): State<AppState>) -> Json<LiveStats> {
    Json(st.hub.stats())
}

/// Largest message a browser may send on the WebSocket (it sends none
/// that the server reads; this bounds what a hostile one can make it hold).
pub const WS_MAX_MESSAGE: usize = 64 * 1024;
/// How often an open WebSocket checks that its token is still valid (it
/// closes at once on logout, and within this after the token expires).
pub const WS_TOKEN_CHECK: std::time::Duration = std::time::Duration::from_secs(30);

async fn ws(
    c: Caller,
    State(st): State<AppState>,
    up: axum::extract::ws::WebSocketUpgrade,
) -> Response {
    let sub = st.hub.subscribe();
    let session = Session {
        st: st.clone(),
        digest: c.token_digest,
        logged_out: st.logged_out.subscribe(),
    };
    up.max_message_size(WS_MAX_MESSAGE)
        .max_frame_size(WS_MAX_MESSAGE)
        .on_upgrade(move |socket| pump(socket, sub, session))
}

/// What a socket needs to know when its login ends.
struct Session {
    st: AppState,
    digest: String,
    logged_out: tokio::sync::broadcast::Receiver<String>,
}

impl Session {
    /// Completes when the socket's token is logged out or has expired.
    async fn ended(&mut self) {
        let mut check = tokio::time::interval(WS_TOKEN_CHECK);
        check.tick().await;
        loop {
            tokio::select! {
                m = self.logged_out.recv() => match m {
                    Ok(d) if d == self.digest => return,
                    Ok(_) => {}
                    // Missed some: look the token up instead.
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {
                        if !self.valid() { return; }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
                },
                _ = check.tick() => if !self.valid() { return },
            }
        }
    }

    fn valid(&self) -> bool {
        self.st
            .db()
            .ok()
            .and_then(|db| db.user_by_token(&self.digest).ok())
            .flatten()
            .is_some()
    }
}

/// One browser's socket: JSON first (never dropped), then the newest frame;
/// closed when its login ends.
async fn pump(
    mut socket: axum::extract::ws::WebSocket,
    mut sub: crate::live::Subscription,
    mut session: Session,
) {
    use crate::live::Sent;
    use axum::extract::ws::{CloseFrame, Message};
    let hub = session.st.hub.clone();
    let ended = session.ended();
    tokio::pin!(ended);
    loop {
        tokio::select! {
            biased;
            m = sub.json.recv() => match m {
                Some(m) => {
                    if socket.send(Message::Text(m.body)).await.is_err() {
                        break;
                    }
                    hub.sent(Sent::Json, m.arrived);
                }
                // Dropped by the hub (too far behind) or the server stops.
                None => break,
            },
            changed = sub.frame.changed() => {
                if changed.is_err() {
                    break;
                }
                let frame = sub.frame.borrow_and_update().clone();
                if let Some(f) = frame {
                    if socket.send(Message::Binary(f.body)).await.is_err() {
                        break;
                    }
                    hub.sent(Sent::Frame, f.arrived);
                }
            }
            m = socket.recv() => match m {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                Some(Ok(_)) => {}
            },
            _ = &mut ended => {
                let _ = socket
                    .send(Message::Close(Some(CloseFrame {
                        // 4001: the application's "logged out".
                        code: 4001,
                        reason: "the session ended: log in again".into(),
                    })))
                    .await;
                break;
            }
        }
    }
}
