//! What every API request passes before its handler: the cross-site
//! request check and the request's time limit.
//!
//! Cross-site requests: the session cookie is `SameSite=Strict`, and on
//! top of that a request that changes something (any method but GET, HEAD
//! and OPTIONS) or opens the WebSocket is refused when a browser says it
//! comes from another site: its `Origin` is not this server's own (the
//! scheme and the `Host` the request was sent to) nor one of the origins
//! configured as allowed (a UI served from elsewhere), or, without
//! `Origin`, its `Sec-Fetch-Site` is `cross-site`. Clients that are not
//! browsers send neither and are let through: they must still carry a
//! token. JSON bodies must also be sent as `Content-Type:
//! application/json` (see `http::JsonBody`), which an HTML form cannot do.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::{Request, State};
use axum::http::header::{HOST, ORIGIN};
use axum::http::{HeaderMap, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::http::ApiError;

#[derive(Clone, Debug)]
pub struct Guard {
    pub request_timeout: Duration,
    /// Origins besides the server's own allowed to send changes, exactly
    /// as browsers write them (`https://ui.example.org`).
    pub allowed_origins: Arc<[String]>,
}

/// Whether a request may go on; the 403 otherwise.
pub fn same_site(
    g: &Guard,
    method: &Method,
    path: &str,
    headers: &HeaderMap,
) -> Result<(), ApiError> {
    let changes = !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS);
    if !changes && path != "/api/ws" {
        return Ok(());
    }
    let refuse = |why: String| {
        Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!("cross-site request refused: {why}"),
        ))
    };
    match headers.get(ORIGIN) {
        Some(o) => {
            let origin = o.to_str().unwrap_or("");
            let host = headers
                .get(HOST)
                .and_then(|h| h.to_str().ok())
                .unwrap_or("");
            let own = !host.is_empty()
                && ["http://", "https://"]
                    .iter()
                    .any(|s| origin.strip_prefix(s) == Some(host));
            if own || g.allowed_origins.iter().any(|a| a == origin) {
                Ok(())
            } else {
                refuse(format!(
                    "Origin {origin:?} is not this server ({host:?}) nor an allowed origin"
                ))
            }
        }
        None => match headers.get("sec-fetch-site").and_then(|v| v.to_str().ok()) {
            Some("cross-site") => refuse("the browser says it comes from another site".into()),
            _ => Ok(()),
        },
    }
}

/// The middleware: the cross-site check, then the handler within the
/// request's time limit (a JSON 408 when over).
pub async fn check(State(g): State<Guard>, req: Request, next: Next) -> Response {
    if let Err(e) = same_site(&g, req.method(), req.uri().path(), req.headers()) {
        return e.into_response();
    }
    match tokio::time::timeout(g.request_timeout, next.run(req)).await {
        Ok(r) => as_json(r).await,
        Err(_) => ApiError::new(
            StatusCode::REQUEST_TIMEOUT,
            format!(
                "the request took over {} s (its body was sent too slowly?)",
                g.request_timeout.as_secs()
            ),
        )
        .into_response(),
    }
}

/// Every API error as the documented JSON: axum's own rejections (a bad
/// path parameter, a method not routed) answer plain text or nothing.
async fn as_json(r: Response) -> Response {
    let s = r.status();
    let is_json = r
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(s.is_client_error() || s.is_server_error()) || is_json {
        return r;
    }
    let (parts, body) = r.into_parts();
    let text = axum::body::to_bytes(body, 4096).await.unwrap_or_default();
    let text = String::from_utf8_lossy(&text);
    let msg = match (text.trim(), s) {
        ("", StatusCode::METHOD_NOT_ALLOWED) => "this route does not take that method".to_string(),
        ("", _) => s.canonical_reason().unwrap_or("error").to_lowercase(),
        (t, _) => t.to_string(),
    };
    let mut e = ApiError::new(s, msg).into_response();
    // Keep what axum said besides (Allow on a 405).
    for (k, v) in parts.headers.iter() {
        if k != axum::http::header::CONTENT_TYPE && k != axum::http::header::CONTENT_LENGTH {
            e.headers_mut().insert(k.clone(), v.clone());
        }
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, v.parse().unwrap());
        }
        h
    }

    #[test]
    fn only_the_own_or_allowed_origin_may_change_things() {
        let g = Guard {
            request_timeout: Duration::from_secs(1),
            allowed_origins: Arc::from(vec!["https://ui.example.org".to_string()]),
        };
        let post = |h: &HeaderMap| same_site(&g, &Method::POST, "/api/plants", h).is_ok();
        let host = ("host", "127.0.0.1:8080");
        assert!(post(&headers(&[host, ("origin", "http://127.0.0.1:8080")])));
        assert!(post(&headers(&[
            host,
            ("origin", "https://ui.example.org")
        ])));
        assert!(!post(&headers(&[host, ("origin", "http://evil.example")])));
        assert!(!post(&headers(&[host, ("origin", "null")])));
        assert!(!post(&headers(&[
            host,
            ("origin", "http://127.0.0.1:8081")
        ])));
        assert!(!post(&headers(&[host, ("sec-fetch-site", "cross-site")])));
        assert!(post(&headers(&[host, ("sec-fetch-site", "same-origin")])));
        assert!(post(&headers(&[host])));
        // Reads pass; the WebSocket is checked like a change.
        let evil = headers(&[host, ("origin", "http://evil.example")]);
        assert!(same_site(&g, &Method::GET, "/api/plants", &evil).is_ok());
        assert!(same_site(&g, &Method::GET, "/api/ws", &evil).is_err());
    }
}
