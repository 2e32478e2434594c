//! Sessions: logging in and out, who the caller is, and the liveness
//! check.

use axum::extract::{ConnectInfo, State};
use axum::http::header::SET_COOKIE;
use axum::http::{HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Json;
use serde::{Deserialize, Serialize};

use super::extract::{parse, token_of};
use super::Access::{Anyone, At};
use super::{ApiError, ApiResult, AppState, Caller, JsonBody, RouteDoc};
use crate::auth::{self, Role};

pub(super) fn routes() -> Vec<RouteDoc> {
    vec![
        RouteDoc::new(
            "get",
            "/api/health",
            Anyone,
            "liveness check",
            get(|| async { Json(Done { ok: true }) }),
        )
        .returns::<Done>(),
        RouteDoc::new(
            "post",
            "/api/login",
            Anyone,
            "log in: {user, password} -> token and session cookie",
            post(login),
        )
        .json::<Login>()
        .returns::<LoggedIn>(),
        RouteDoc::new(
            "post",
            "/api/logout",
            Anyone,
            "delete the caller's token",
            post(logout),
        )
        .returns::<Done>(),
        RouteDoc::new(
            "get",
            "/api/me",
            At(Role::Viewer),
            "the caller's name and role",
            get(me),
        )
        .returns::<Me>(),
    ]
}

/// Done, nothing more to say.
#[derive(Serialize, schemars::JsonSchema)]
pub struct Done {
    pub ok: bool,
}

/// A new session: the token (also set as the session cookie) and whose
/// it is.
#[derive(Serialize, schemars::JsonSchema)]
pub struct LoggedIn {
    pub token: String,
    pub user: String,
    pub role: Role,
    pub expires_in_s: i64,
}

/// The caller.
#[derive(Serialize, schemars::JsonSchema)]
pub struct Me {
    pub user: String,
    pub role: Role,
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct Login {
    user: String,
    password: String,
}

async fn login(
    State(st): State<AppState>,
    ConnectInfo(peer): ConnectInfo<std::net::SocketAddr>,
    JsonBody(b): JsonBody,
) -> ApiResult<Response> {
    let l: Login = parse(&b)?;
    if l.user.len() > 64 {
        return Err(ApiError::bad("user name is over 64 characters").field("user"));
    }
    if l.password.len() > auth::MAX_PASSWORD_BYTES {
        return Err(ApiError::bad(format!(
            "password is over {} bytes",
            auth::MAX_PASSWORD_BYTES
        ))
        .field("password"));
    }
    // Throttled before any password is checked.
    if let Err(r) = st.throttle.check(&l.user, peer.ip()) {
        let s = r.retry_after().as_secs() + 1;
        let who = match r {
            crate::throttle::Refused::User { .. } => "for this user",
            crate::throttle::Refused::Address { .. } => "from this address",
        };
        return Err(ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            format!("too many failed logins {who}: try again in {s} s"),
        )
        .retry_after(s));
    }
    let user = st.db()?.user_by_name(&l.user)?;
    // An unknown user is checked against a real hash too: the same work,
    // the same time, so timing does not tell which names exist.
    let hash = user
        .as_ref()
        .map(|u| u.password_hash.clone())
        .unwrap_or_else(|| auth::dummy_hash().to_string());
    let password = l.password.clone();
    let ok = st
        .work
        .password
        .run(move || auth::verify_password(&hash, &password))
        .await?;
    let Some(user) = user.filter(|_| ok) else {
        st.throttle.failed(&l.user, peer.ip());
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unknown user or wrong password",
        ));
    };
    st.throttle.succeeded(&l.user);
    let token = auth::new_token();
    st.db()?.add_token(
        &auth::token_digest(&token),
        user.id,
        "session",
        auth::TOKEN_TTL_S,
    )?;
    let cookie = format!(
        "{}={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}",
        auth::COOKIE,
        auth::TOKEN_TTL_S
    );
    let mut resp = Json(LoggedIn {
        token,
        user: user.name,
        // The role the token's requests get (the extractor's reading).
        role: Role::parse(&user.role).unwrap_or(Role::Viewer),
        expires_in_s: auth::TOKEN_TTL_S,
    })
    .into_response();
    resp.headers_mut().insert(
        SET_COOKIE,
        HeaderValue::from_str(&cookie).expect("token is hex"),
    );
    Ok(resp)
}

async fn logout(State(st): State<AppState>, headers: HeaderMap) -> ApiResult<Response> {
    if let Some(t) = token_of(&headers) {
        let digest = auth::token_digest(&t);
        st.db()?.delete_token(&digest)?;
        // No receiver (no socket open) is fine.
        let _ = st.logged_out.send(digest);
    }
    let mut resp = Json(Done { ok: true }).into_response();
    resp.headers_mut().insert(
        SET_COOKIE,
        HeaderValue::from_str(&format!(
            "{}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0",
            auth::COOKIE
        ))
        .expect("ascii"),
    );
    Ok(resp)
}

async fn me(c: Caller) -> Json<Me> {
    Json(Me {
        user: c.user.name,
        role: c.role,
    })
}
