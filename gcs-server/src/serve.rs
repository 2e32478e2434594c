//! The HTTP server's connections: accepting, bounding and timing them.
//!
//! It owns the accept loop (hyper's HTTP/1.1 server with WebSocket
//! upgrades, as `axum::serve` runs it) with what that one lacks against a
//! hostile network: a client must send a request's headers within
//! [`ConnLimits::header_timeout`] (a connection idle that long between
//! requests closes too), at most [`ConnLimits::per_client`] connections
//! come from one address (more are closed at once), and at most
//! [`ConnLimits::max_connections`] are open in all (further clients wait
//! in the kernel's backlog). The total is kept below the process's open-file
//! limit, so that a flood of connections cannot leave the store or the
//! Zenoh session without file descriptors. Each request knows its client's
//! address (`ConnectInfo`), which the login throttle counts by.

use std::collections::HashMap;
use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::ConnectInfo;
use axum::Router;
use hyper::body::Incoming;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::TcpListener;
use tokio::sync::{watch, Semaphore};
use tower::ServiceExt;

/// Bounds on connections.
#[derive(Debug, Clone)]
pub struct ConnLimits {
    pub max_connections: usize,
    pub per_client: usize,
    /// Time a client has to send a request's headers (and the most a
    /// kept-alive connection may sit idle).
    pub header_timeout: Duration,
}

impl Default for ConnLimits {
    fn default() -> Self {
        Self {
            max_connections: 512,
            per_client: 128,
            header_timeout: Duration::from_secs(10),
        }
    }
}

/// The soft limit on open files of this process (Linux), if known.
fn open_file_limit() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// Connections to allow in all: the configured number, kept 64 below the
/// open-file limit (the store, its WAL, Zenoh and the listener need some).
pub fn connection_cap(configured: usize) -> usize {
    match open_file_limit() {
        Some(n) if n > 128 => configured.min(n - 64),
        _ => configured,
    }
    .max(1)
}

/// Open connections per client address.
#[derive(Clone, Default)]
struct PerClient(Arc<Mutex<HashMap<IpAddr, usize>>>);

/// One client's place; given back when its connection ends.
struct Place {
    table: PerClient,
    ip: IpAddr,
}

impl PerClient {
    fn take(&self, ip: IpAddr, limit: usize) -> Option<Place> {
        let mut m = self.0.lock().unwrap_or_else(|p| p.into_inner());
        let n = m.entry(ip).or_default();
        if *n >= limit {
            return None;
        }
        *n += 1;
        Some(Place {
            table: self.clone(),
            ip,
        })
    }
}

impl Drop for Place {
    fn drop(&mut self) {
        let mut m = self.table.0.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(n) = m.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                m.remove(&self.ip);
            }
        }
    }
}

/// Serves `app` on `listener` until `shutdown` completes; then lets open
/// connections finish their requests (at most 5 s).
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: ConnLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let cap = connection_cap(limits.max_connections);
    let open = Arc::new(Semaphore::new(cap));
    let clients = PerClient::default();
    let (stop_tx, stop_rx) = watch::channel(false);
    tokio::pin!(shutdown);
    loop {
        let permit = tokio::select! {
            p = open.clone().acquire_owned() => p.expect("never closed"),
            _ = &mut shutdown => break,
        };
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors, or a connection reset before
                    // it was accepted: not the server's end.
                    tracing::warn!("accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = &mut shutdown => break,
        };
        let Some(place) = clients.take(peer.ip(), limits.per_client) else {
            // Closed at once: this address already holds its share.
            drop(stream);
            continue;
        };
        let _ = stream.set_nodelay(true);
        let app = app.clone();
        let mut stop = stop_rx.clone();
        let header_timeout = limits.header_timeout;
        tokio::spawn(async move {
            let _held = (permit, place);
            let service = hyper::service::service_fn(move |mut req: hyper::Request<Incoming>| {
                req.extensions_mut().insert(ConnectInfo::<SocketAddr>(peer));
                app.clone().oneshot(req)
            });
            let mut builder = http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(header_timeout);
            let conn = builder
                .serve_connection(TokioIo::new(stream), service)
                .with_upgrades();
            tokio::pin!(conn);
            let stopping = tokio::select! {
                _ = conn.as_mut() => false,
                r = stop.wait_for(|s| *s) => r.is_ok(),
            };
            if stopping {
                conn.as_mut().graceful_shutdown();
                let _ = conn.await;
            }
        });
    }
    let _ = stop_tx.send(true);
    // Every permit back means every connection has ended.
    let _ = tokio::time::timeout(Duration::from_secs(5), open.acquire_many(cap as u32)).await;
    Ok(())
}
