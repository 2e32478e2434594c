//! What handlers take from a request: the caller (from the session
//! cookie or a bearer token), a JSON body sent as JSON, a body's bytes
//! with the API's own errors for oversized or malformed ones.

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::FromRequestParts;
use axum::http::header::{AUTHORIZATION, CONTENT_TYPE, COOKIE};
use axum::http::request::Parts;
use axum::http::{HeaderMap, StatusCode};
use serde::de::DeserializeOwned;

use super::{ApiError, ApiResult, AppState, BODY_LIMIT};
use crate::auth::{self, Role};
use crate::store::UserRow;

/// The body, or the JSON error for an oversized or unreadable one.
pub(super) fn body(b: Result<Bytes, BytesRejection>) -> ApiResult<Bytes> {
    b.map_err(|r| {
        let status = r.status();
        let msg = if status == StatusCode::PAYLOAD_TOO_LARGE {
            format!(
                "request body is over the {} MiB limit",
                BODY_LIMIT / (1024 * 1024)
            )
        } else {
            r.body_text()
        };
        ApiError::new(status, msg)
    })
}

/// The body as JSON of `T`; the error names the field serde stopped at.
pub(super) fn parse<T: DeserializeOwned>(b: &[u8]) -> ApiResult<T> {
    if b.is_empty() {
        return Err(ApiError::bad("request body is empty: expected JSON"));
    }
    serde_json::from_slice(b).map_err(|e| {
        let msg = e.to_string();
        let field = msg
            .split('`')
            .nth(1)
            .filter(|_| msg.starts_with("unknown field") || msg.starts_with("missing field"))
            .map(str::to_string);
        let mut err = ApiError::new(
            if e.is_syntax() || e.is_eof() {
                StatusCode::BAD_REQUEST
            } else {
                StatusCode::UNPROCESSABLE_ENTITY
            },
            format!("invalid JSON body: {msg}"),
        );
        err.field = field;
        err
    })
}

/// A JSON request body: refused unless sent as `Content-Type:
/// application/json`, which a cross-site HTML form cannot send (its
/// `text/plain` would otherwise be parsed as JSON all the same).
pub struct JsonBody(pub Bytes);

impl axum::extract::FromRequest<AppState> for JsonBody {
    type Rejection = ApiError;

    async fn from_request(req: axum::extract::Request, state: &AppState) -> ApiResult<Self> {
        require_json(req.headers())?;
        let b = Bytes::from_request(req, state).await;
        Ok(JsonBody(body(b)?))
    }
}

/// A body is taken as JSON only when sent as `application/json`, which an
/// HTML form on another site cannot send (with the Origin check, the
/// API's defence against cross-site requests).
pub fn require_json(headers: &axum::http::HeaderMap) -> ApiResult<()> {
    let ct = headers
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let essence = ct.split(';').next().unwrap_or("").trim();
    if essence.eq_ignore_ascii_case("application/json") {
        return Ok(());
    }
    Err(ApiError::new(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        format!(
            "the body must be sent as Content-Type: application/json, not {:?}",
            if ct.is_empty() { "(none)" } else { ct }
        ),
    ))
}

pub(super) fn text(b: &[u8]) -> ApiResult<&str> {
    std::str::from_utf8(b).map_err(|e| ApiError::bad(format!("body is not UTF-8 text: {e}")))
}

/// The caller, from the session cookie or a bearer token.
#[derive(Clone)]
pub struct Caller {
    pub user: UserRow,
    pub role: Role,
    /// What the store keeps of the caller's token (a WebSocket watches
    /// for its logout).
    pub token_digest: String,
}

impl Caller {
    pub(super) fn require(&self, role: Role) -> ApiResult<()> {
        if self.role >= role {
            Ok(())
        } else {
            Err(ApiError::new(
                StatusCode::FORBIDDEN,
                format!(
                    "user {} is {}: this needs the {} role",
                    self.user.name,
                    self.role.as_str(),
                    role.as_str()
                ),
            ))
        }
    }
}

pub(super) fn token_of(headers: &HeaderMap) -> Option<String> {
    if let Some(v) = headers.get(AUTHORIZATION).and_then(|v| v.to_str().ok()) {
        if let Some(t) = v.strip_prefix("Bearer ") {
            return Some(t.trim().to_string());
        }
    }
    headers
        .get_all(COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|kv| {
            let (k, v) = kv.trim().split_once('=')?;
            (k == auth::COOKIE).then(|| v.to_string())
        })
}

impl Caller {
    /// The caller a request's cookie or bearer token names.
    pub(super) fn authenticate(headers: &HeaderMap, state: &AppState) -> ApiResult<Self> {
        let unauth = || {
            ApiError::new(
                StatusCode::UNAUTHORIZED,
                "log in first: POST /api/login, then send the cookie or an \
                 Authorization: Bearer token",
            )
        };
        let token = token_of(headers).ok_or_else(unauth)?;
        let token_digest = auth::token_digest(&token);
        let user = state
            .db()?
            .user_by_token(&token_digest)?
            .ok_or_else(unauth)?;
        let role = Role::parse(&user.role).unwrap_or(Role::Viewer);
        Ok(Caller {
            user,
            role,
            token_digest,
        })
    }
}

/// The caller the route's access layer authenticated (every route but the
/// public ones has one); on a route without it, authenticated here.
impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> ApiResult<Self> {
        match parts.extensions.get::<Caller>() {
            Some(c) => Ok(c.clone()),
            None => Caller::authenticate(&parts.headers, state),
        }
    }
}
