//! The HTTP API: JSON over REST under `/api` (axum 0.8).
//!
//! It owns the routes, the access rules (who may call what) and the
//! mapping of every failure to a status and a JSON body
//! `{"error": "...", "field": "..."}`. Bodies are read as bytes and parsed
//! here, so that a malformed or oversized body gets the same JSON error as
//! any other bad request, not axum's plain-text rejection.
//!
//! The store is one SQLite connection behind a mutex: requests hold it for
//! one short query or transaction, never across an await or a password
//! hash.

use std::sync::{Arc, Mutex, MutexGuard};

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{ConnectInfo, DefaultBodyLimit, FromRequestParts, Path, Query, State};
use axum::http::header::{AUTHORIZATION, CONTENT_DISPOSITION, CONTENT_TYPE, COOKIE, SET_COOKIE};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put, MethodRouter};
use axum::{Json, Router};
use rowpilot_core::Row;
use serde::de::DeserializeOwned;
use serde::Deserialize;
use serde_json::{json, Value};

use crate::auth::{self, Role};
use crate::interchange::{self, ItemList};
use crate::planner::{self, PlanParams};
use crate::plants::{self, ImportOptions, RegularParams};
use crate::store::{PlantContent, Store, StoreError, UserRow};

/// Largest accepted request body (uploads included), bytes.
pub const BODY_LIMIT: usize = 10 * 1024 * 1024;

#[derive(Clone)]
pub struct AppState {
    pub store: Arc<Mutex<Store>>,
    pub hub: crate::live::Hub,
    /// `None` when the server runs without a Zenoh session.
    pub bridge: Option<crate::bridge::Bridge>,
    /// Where long work runs (off the async workers, bounded).
    pub work: crate::work::Pools,
    pub throttle: Arc<crate::throttle::Throttle>,
    pub guard: crate::guard::Guard,
    /// Digests of tokens just logged out: their WebSockets close.
    pub logged_out: tokio::sync::broadcast::Sender<String>,
}

impl AppState {
    fn db(&self) -> Result<MutexGuard<'_, Store>, ApiError> {
        // A panic while holding the lock cannot leave SQLite inconsistent
        // (transactions roll back), so a poisoned lock is still usable.
        Ok(self.store.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// An error response: status and `{"error", "field"}`.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub error: String,
    pub field: Option<String>,
    /// Seconds for a `Retry-After` header (429, 503).
    pub retry_after_s: Option<u64>,
}

impl ApiError {
    pub fn new(status: StatusCode, error: impl Into<String>) -> Self {
        Self {
            status,
            error: error.into(),
            field: None,
            retry_after_s: None,
        }
    }

    /// A 500 whose detail stays in the server's log: clients learn that it
    /// failed, not the database's or the parser's inner words.
    pub fn internal(detail: impl std::fmt::Display) -> Self {
        eprintln!("rowpilot-gcs: internal error: {detail}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal error: the server could not complete the request (see its log)",
        )
    }

    pub fn retry_after(mut self, seconds: u64) -> Self {
        self.retry_after_s = Some(seconds.max(1));
        self
    }

    pub fn bad(error: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, error)
    }

    pub fn field(mut self, f: impl Into<String>) -> Self {
        self.field = Some(f.into());
        self
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut body = json!({"error": self.error});
        if let Some(f) = self.field {
            body["field"] = json!(f);
        }
        let mut resp = (self.status, Json(body)).into_response();
        if let Some(s) = self.retry_after_s {
            resp.headers_mut()
                .insert(axum::http::header::RETRY_AFTER, HeaderValue::from(s));
        }
        resp
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match &e {
            StoreError::NotFound { .. } => ApiError::new(StatusCode::NOT_FOUND, e.to_string()),
            StoreError::Conflict(_) => ApiError::new(StatusCode::CONFLICT, e.to_string()),
            _ => ApiError::internal(e),
        }
    }
}

impl From<plants::ImportError> for ApiError {
    fn from(e: plants::ImportError) -> Self {
        // The first word before ':' of a parameter error is the field.
        let field = match &e {
            plants::ImportError::Format(s) => s.split(':').next().filter(|f| !f.contains(' ')),
            _ => None,
        }
        .map(str::to_string);
        let mut err = ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string());
        err.field = field;
        err
    }
}

impl From<planner::PlanError> for ApiError {
    fn from(e: planner::PlanError) -> Self {
        match &e {
            planner::PlanError::Param { field, .. } => {
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()).field(field.clone())
            }
            planner::PlanError::Impossible(_) => {
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string())
            }
        }
    }
}

impl From<interchange::InterchangeError> for ApiError {
    fn from(e: interchange::InterchangeError) -> Self {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string())
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// The body, or the JSON error for an oversized or unreadable one.
fn body(b: Result<Bytes, BytesRejection>) -> ApiResult<Bytes> {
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
fn parse<T: DeserializeOwned>(b: &[u8]) -> ApiResult<T> {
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
pub(crate) fn require_json(headers: &axum::http::HeaderMap) -> ApiResult<()> {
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

fn text(b: &[u8]) -> ApiResult<&str> {
    std::str::from_utf8(b).map_err(|e| ApiError::bad(format!("body is not UTF-8 text: {e}")))
}

/// The caller, from the session cookie or a bearer token.
pub struct Caller {
    pub user: UserRow,
    pub role: Role,
    /// What the store keeps of the caller's token (a WebSocket watches
    /// for its logout).
    pub token_digest: String,
}

impl Caller {
    fn require(&self, role: Role) -> ApiResult<()> {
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

fn token_of(headers: &HeaderMap) -> Option<String> {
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

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> ApiResult<Self> {
        let unauth = || {
            ApiError::new(
                StatusCode::UNAUTHORIZED,
                "log in first: POST /api/login, then send the cookie or an \
                 Authorization: Bearer token",
            )
        };
        let token = token_of(&parts.headers).ok_or_else(unauth)?;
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

/// Who may call a route.
#[derive(Clone, Copy)]
enum Access {
    Anyone,
    At(Role),
}

/// One route: the router and `/api/openapi.json` are both built from this
/// list, so the document cannot miss or invent a route.
struct RouteDoc {
    method: &'static str,
    path: &'static str,
    access: Access,
    summary: &'static str,
    handler: MethodRouter<AppState>,
    body: Option<Body>,
}

/// A route's request body, for the OpenAPI document.
#[derive(Clone, Copy)]
enum Body {
    /// JSON, with the JSON Schema of the type the handler parses it into.
    Json(fn(&mut schemars::SchemaGenerator) -> schemars::Schema),
    /// A file's text (GeoJSON/KML, .plan/WPL), told apart by its content.
    Text(&'static [&'static str]),
}

fn schema_of<T: schemars::JsonSchema>(g: &mut schemars::SchemaGenerator) -> schemars::Schema {
    g.subschema_for::<T>()
}

impl RouteDoc {
    fn json<T: schemars::JsonSchema>(mut self) -> Self {
        self.body = Some(Body::Json(schema_of::<T>));
        self
    }

    fn text(mut self, types: &'static [&'static str]) -> Self {
        self.body = Some(Body::Text(types));
        self
    }
}

fn routes() -> Vec<RouteDoc> {
    use Access::{Anyone, At};
    use Role::{Operator, Viewer};
    let r = |method, path, access, summary, handler| RouteDoc {
        method,
        path,
        access,
        summary,
        handler,
        body: None,
    };
    vec![
        r(
            "get",
            "/api/health",
            Anyone,
            "liveness check",
            get(|| async { Json(json!({"ok": true})) }),
        ),
        r(
            "post",
            "/api/login",
            Anyone,
            "log in: {user, password} -> token and session cookie",
            post(login),
        )
        .json::<Login>(),
        r(
            "post",
            "/api/logout",
            Anyone,
            "delete the caller's token",
            post(logout),
        ),
        r(
            "get",
            "/api/me",
            At(Viewer),
            "the caller's name and role",
            get(me),
        ),
        r(
            "get",
            "/api/plants",
            At(Viewer),
            "plants with their latest version",
            get(list_plants),
        ),
        r(
            "post",
            "/api/plants",
            At(Operator),
            "create a regular plant from parameters",
            post(create_plant),
        )
        .json::<RegularParams>(),
        r(
            "post",
            "/api/plants/import",
            At(Operator),
            "import a plant from GeoJSON or KML",
            post(import_plant),
        )
        .text(&[
            "application/geo+json",
            "application/vnd.google-earth.kml+xml",
        ]),
        r(
            "get",
            "/api/plants/{id}",
            At(Viewer),
            "a plant's latest version",
            get(get_plant),
        ),
        r(
            "get",
            "/api/plants/{id}/versions",
            At(Viewer),
            "a plant's versions",
            get(plant_versions),
        ),
        r(
            "get",
            "/api/plants/{id}/versions/{version}",
            At(Viewer),
            "one version of a plant",
            get(plant_version),
        ),
        r(
            "get",
            "/api/plants/{id}/geojson",
            At(Viewer),
            "a plant's latest rows as GeoJSON",
            get(plant_geojson),
        ),
        r(
            "put",
            "/api/plants/{id}/rows/{row_id}",
            At(Operator),
            "edit or delete a row: a new version",
            put(edit_row),
        )
        .json::<RowEdit>(),
        r(
            "post",
            "/api/plan",
            At(Operator),
            "plan without storing: statistics and waypoints",
            post(preview_plan),
        )
        .json::<PlanRequest>(),
        r(
            "get",
            "/api/missions",
            At(Viewer),
            "stored missions",
            get(list_missions),
        ),
        r(
            "post",
            "/api/missions",
            At(Operator),
            "plan and store a mission",
            post(create_mission),
        )
        .json::<PlanRequest>(),
        r(
            "post",
            "/api/missions/import",
            At(Operator),
            "import a QGroundControl .plan or WPL 110 file",
            post(import_mission),
        )
        .text(&["application/json", "text/plain"]),
        r(
            "get",
            "/api/missions/{id}",
            At(Viewer),
            "a mission with its plan",
            get(get_mission),
        ),
        r(
            "get",
            "/api/missions/{id}/{format}",
            At(Viewer),
            "export: plan, waypoints, kml or geojson (?sortie=k)",
            get(export_mission),
        ),
        r(
            "get",
            "/api/vehicles",
            At(Viewer),
            "vehicles seen on Zenoh",
            get(vehicles),
        ),
        r(
            "post",
            "/api/vehicles/{id}/mission",
            At(Operator),
            "send a planned mission's sortie to a vehicle",
            post(send_mission),
        )
        .json::<SendMission>(),
        r(
            "post",
            "/api/vehicles/{id}/command",
            At(Operator),
            "send start, pause, resume or abort",
            post(send_command),
        )
        .json::<SendCommand>(),
        r(
            "get",
            "/api/ws",
            At(Viewer),
            "WebSocket: live JSON and overlay frames",
            get(ws),
        ),
        r(
            "get",
            "/api/live/stats",
            At(Viewer),
            "live fan-out: clients, Zenoh-arrival-to-send delays, frames replaced",
            get(live_stats),
        ),
        r("get", "/api/flights", At(Viewer), "flights", get(flights)),
        r(
            "get",
            "/api/flights/{id}/track",
            At(Viewer),
            "a flight's downsampled track",
            get(track),
        ),
        r(
            "get",
            "/api/flights/{id}/report",
            At(Viewer),
            "per-row cross-track, line-lost time, corrections applied",
            get(report),
        ),
        r(
            "get",
            "/api/proposals",
            At(Viewer),
            "map-correction proposals (?status=)",
            get(proposals),
        ),
        r(
            "get",
            "/api/proposals/{id}",
            At(Viewer),
            "one proposal with its decision",
            get(proposal),
        ),
        r(
            "post",
            "/api/proposals/{id}/decision",
            At(Operator),
            "approve or reject: stored, then published",
            post(decide),
        )
        .json::<DecisionBody>(),
    ]
}

/// An OpenAPI 3.1 document of the routes: paths, methods, parameters,
/// access, the error shape, and the request bodies' JSON Schemas (derived
/// from the very types the handlers parse into, doc comments included).
/// Response bodies are described in docs/gcs.md.
fn openapi(routes: &[RouteDoc]) -> Value {
    let mut gen = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.definitions_path = "/components/schemas".into())
        .into_generator();
    let mut paths = serde_json::Map::new();
    for r in routes {
        let params: Vec<Value> = r
            .path
            .split('/')
            .filter_map(|c| c.strip_prefix('{')?.strip_suffix('}'))
            .map(|n| json!({"name": n, "in": "path", "required": true, "schema": {"type": "string"}}))
            .collect();
        let mut op = json!({
            "summary": r.summary,
            "parameters": params,
            "responses": {
                "200": {"description": "success (201 when something is created)"},
                "default": {"description": "error", "content": {"application/json": {
                    "schema": {"$ref": "#/components/schemas/Error"}}}},
            },
        });
        match r.body {
            Some(Body::Json(schema)) => {
                op["requestBody"] = json!({"required": true, "content": {
                    "application/json": {"schema": schema(&mut gen)}}});
            }
            Some(Body::Text(types)) => {
                let content: serde_json::Map<String, Value> = types
                    .iter()
                    .map(|t| (t.to_string(), json!({"schema": {"type": "string"}})))
                    .collect();
                op["requestBody"] = json!({"required": true, "content": content});
            }
            None => {}
        }
        match r.access {
            Access::Anyone => op["security"] = json!([]),
            Access::At(role) => op["x-role"] = json!(role.as_str()),
        }
        let entry = paths.entry(r.path.to_string()).or_insert_with(|| json!({}));
        entry[r.method] = op;
    }
    let mut schemas = gen.take_definitions(true);
    schemas.insert(
        "Error".into(),
        json!({"type": "object", "required": ["error"], "properties": {
            "error": {"type": "string"}, "field": {"type": "string"}}}),
    );
    json!({
        "openapi": "3.1.0",
        "info": {"title": "RowPilot ground station", "version": env!("CARGO_PKG_VERSION")},
        "paths": paths,
        "components": {
            "schemas": schemas,
            "securitySchemes": {
                "cookie": {"type": "apiKey", "in": "cookie", "name": auth::COOKIE},
                "bearer": {"type": "http", "scheme": "bearer"},
            },
        },
        "security": [{"cookie": []}, {"bearer": []}],
    })
}

async fn no_route() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "no such route under /api")
}

pub fn router(state: AppState) -> Router {
    let guard = state.guard.clone();
    let routes = routes();
    let doc = Arc::new(crate::imagery::extend_openapi(openapi(&routes)));
    let mut router = Router::new().route(
        "/api/openapi.json",
        get(move || {
            let doc = doc.clone();
            async move { Json((*doc).clone()) }
        }),
    );
    for r in routes {
        router = router.route(r.path, r.handler);
    }
    router
        // Unknown API paths answer JSON even when the web UI is served at
        // `/` (its fallback would otherwise answer them with index.html).
        .route("/api/{*rest}", axum::routing::any(no_route))
        .fallback(no_route)
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .layer(axum::middleware::from_fn_with_state(
            guard,
            crate::guard::check,
        ))
        .with_state(state)
}

// ---- access ----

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
    let mut resp = Json(json!({"token": token, "user": user.name, "role": user.role,
                               "expires_in_s": auth::TOKEN_TTL_S}))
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
    let mut resp = Json(json!({"ok": true})).into_response();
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

async fn me(c: Caller) -> Json<Value> {
    Json(json!({"user": c.user.name, "role": c.role}))
}

// ---- plants ----

async fn list_plants(_: Caller, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.db()?.list_plants()?)))
}

async fn create_plant(
    c: Caller,
    State(st): State<AppState>,
    JsonBody(b): JsonBody,
) -> ApiResult<(StatusCode, Json<Value>)> {
    c.require(Role::Operator)?;
    let p: RegularParams = parse(&b)?;
    let content = plants::regular(&p)?;
    let v = st.db()?.create_plant(
        p.name.trim(),
        &content,
        &format!("regular: {} rows, heading {} deg", p.rows, p.heading_deg),
        &c.user.name,
    )?;
    Ok((StatusCode::CREATED, Json(json!(v))))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImportQuery {
    name: Option<String>,
    /// Add a version to this plant instead of creating a new one.
    plant_id: Option<i64>,
    width_m: Option<f64>,
    panel_height_m: Option<f64>,
    origin_alt_m: Option<f64>,
}

async fn import_plant(
    c: Caller,
    State(st): State<AppState>,
    q: Result<Query<ImportQuery>, axum::extract::rejection::QueryRejection>,
    headers: HeaderMap,
    b: Result<Bytes, BytesRejection>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    c.require(Role::Operator)?;
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    let b = body(b)?;
    let opts = ImportOptions {
        width_m: q.width_m,
        panel_height_m: q.panel_height_m,
        origin_alt_m: q.origin_alt_m,
    };
    let ct = headers
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    // Parsing and the geometry checks take time in the size of the file:
    // off the async workers, bounded.
    let imported = st
        .work
        .cpu
        .run(move || -> ApiResult<plants::Imported> {
            let t = text(&b)?;
            Ok(
                if ct.contains("geo+json") || ct.contains("application/json") {
                    plants::import_geojson(t, &opts)?
                } else if ct.contains("kml") {
                    plants::import_kml(t, &opts)?
                } else {
                    plants::import_any(t, &opts)?
                },
            )
        })
        .await??;
    let name = q
        .name
        .or(imported.name.clone())
        .unwrap_or_else(|| "imported plant".into());
    let mut db = st.db()?;
    let v = match q.plant_id {
        Some(pid) => db.add_plant_version(pid, &imported.content, "import", &c.user.name)?,
        None => db.create_plant(&name, &imported.content, "import", &c.user.name)?,
    };
    Ok((
        StatusCode::CREATED,
        Json(json!({"version": v, "warnings": imported.warnings})),
    ))
}

async fn get_plant(
    _: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.db()?.latest_plant_version(id)?)))
}

async fn plant_versions(
    _: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    let vs = st.db()?.plant_versions(id)?;
    Ok(Json(json!(vs
        .iter()
        .map(|v| json!({"id": v.id, "version": v.version, "note": v.note,
                        "created_by": v.created_by, "created_at": v.created_at,
                        "rows": v.content.rows.len()}))
        .collect::<Vec<_>>())))
}

async fn plant_version(
    _: Caller,
    State(st): State<AppState>,
    Path((id, version)): Path<(i64, i64)>,
) -> ApiResult<Json<Value>> {
    let vs = st.db()?.plant_versions(id)?;
    let v = vs
        .into_iter()
        .find(|v| v.version == version)
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                format!("plant {id} has no version {version}"),
            )
        })?;
    Ok(Json(json!(v)))
}

async fn plant_geojson(
    _: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    let v = st.db()?.latest_plant_version(id)?;
    Ok(Json(plants::to_geojson(&v.content)))
}

/// A change to one row; what is absent stays.
#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct RowEdit {
    #[serde(default)]
    start: Option<[f64; 2]>,
    #[serde(default)]
    end: Option<[f64; 2]>,
    #[serde(default)]
    width_m: Option<f64>,
    #[serde(default)]
    panel_height_m: Option<f64>,
    /// Remove the row.
    #[serde(default)]
    delete: bool,
    #[serde(default)]
    note: Option<String>,
}

async fn edit_row(
    c: Caller,
    State(st): State<AppState>,
    Path((id, row_id)): Path<(i64, String)>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<Value>> {
    c.require(Role::Operator)?;
    let e: RowEdit = parse(&b)?;
    let mut db = st.db()?;
    let latest = db.latest_plant_version(id)?;
    let mut content = latest.content.clone();
    let i = content
        .rows
        .iter()
        .position(|r| r.id == row_id)
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                format!("plant {id} has no row {row_id:?}"),
            )
        })?;
    if e.delete {
        content.rows.remove(i);
    } else {
        let r: &mut Row = &mut content.rows[i];
        if let Some(s) = e.start {
            r.start = s;
        }
        if let Some(s) = e.end {
            r.end = s;
        }
        if let Some(w) = e.width_m {
            r.width_m = w;
        }
        if let Some(h) = e.panel_height_m {
            r.panel_height_m = h;
        }
    }
    plants::check(&content)?;
    let note = e.note.unwrap_or_else(|| format!("edit of row {row_id}"));
    let v = db.add_plant_version(id, &content, &note, &c.user.name)?;
    Ok(Json(json!(v)))
}

// ---- planning and missions ----

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct PlanRequest {
    /// The plant version to plan on (its own id), or...
    #[serde(default)]
    plant_version_id: Option<i64>,
    /// ...the latest version of this plant.
    #[serde(default)]
    plant_id: Option<i64>,
    #[serde(default)]
    name: Option<String>,
    params: PlanParams,
}

/// The plant version a plan request names, read from the store and parsed
/// after letting go of it.
async fn version_for(st: &AppState, r: &PlanRequest) -> ApiResult<crate::store::PlantVersion> {
    let raw = {
        let db = st.db()?;
        match (r.plant_version_id, r.plant_id) {
            (Some(v), None) => db.plant_version_raw(v)?,
            (None, Some(p)) => db.latest_plant_version_raw(p)?,
            _ => return Err(one_version()),
        }
    };
    st.work
        .cpu
        .run(move || raw.parse().map_err(ApiError::from))
        .await?
}

fn one_version() -> ApiError {
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "give exactly one of plant_version_id and plant_id",
    )
    .field("plant_version_id")
}

/// A JSON body already serialised (built off the async workers).
fn json_body(status: StatusCode, body: String) -> Response {
    let mut resp = (status, body).into_response();
    resp.headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static("application/json"));
    resp
}

async fn preview_plan(
    c: Caller,
    State(st): State<AppState>,
    JsonBody(b): JsonBody,
) -> ApiResult<Response> {
    c.require(Role::Operator)?;
    let r: PlanRequest = parse(&b)?;
    let v = version_for(&st, &r).await?;
    // Planning is linear in rows but a plant may have tens of thousands:
    // off the async workers, bounded, and never holding the store.
    let out = st
        .work
        .cpu
        .run(move || -> ApiResult<String> {
            let plan = planner::plan(&v.content, &r.params, "preview")?;
            serde_json::to_string(&json!({"plant_version_id": v.id, "plan": plan}))
                .map_err(ApiError::internal)
        })
        .await??;
    Ok(json_body(StatusCode::OK, out))
}

async fn create_mission(
    c: Caller,
    State(st): State<AppState>,
    JsonBody(b): JsonBody,
) -> ApiResult<Response> {
    c.require(Role::Operator)?;
    let r: PlanRequest = parse(&b)?;
    let v = version_for(&st, &r).await?;
    let name = r.name.clone().unwrap_or_else(|| "mission".into());
    let author = c.user.name.clone();
    let plan = {
        let content = v.content.clone();
        let params = r.params.clone();
        st.work
            .cpu
            .run(move || planner::plan(&content, &params, "m"))
            .await??
    };
    let planned = Planned {
        plan: Arc::new(Mutex::new(plan)),
        params: serde_json::to_string(&r.params).map_err(ApiError::internal)?,
        plant_version_id: v.id,
        name,
        author,
    };
    // The plan names its missions after the store's id ("m<id>", what the
    // agent sees): it is serialised with the id the store will most likely
    // give, off the store, and stored under exactly that id; when another
    // mission took it meanwhile, again with the next.
    for _ in 0..8 {
        let id = st.db()?.next_mission_id()?;
        let p = planned.clone();
        let created_at = crate::store::now();
        let (plan_json, response) = st
            .work
            .cpu
            .run(move || p.serialise(id, created_at))
            .await??;
        if st.db()?.insert_mission_at(
            id,
            &planned.name,
            "planner",
            Some(planned.plant_version_id),
            Some(&planned.params),
            &planned.author,
            created_at,
            &plan_json,
        )? {
            return Ok(json_body(StatusCode::CREATED, response));
        }
    }
    Err(ApiError::new(
        StatusCode::SERVICE_UNAVAILABLE,
        "missions are being created faster than this one could be stored: try again",
    )
    .retry_after(1))
}

/// A plan ready to store, waiting for its id.
#[derive(Clone)]
struct Planned {
    plan: Arc<Mutex<planner::Plan>>,
    params: String,
    plant_version_id: i64,
    name: String,
    author: String,
}

impl Planned {
    /// The stored plan's JSON and the whole mission as `GET
    /// /api/missions/{id}` answers it, for mission `id`.
    fn serialise(&self, id: i64, created_at: i64) -> ApiResult<(String, String)> {
        let mut plan = self.plan.lock().unwrap_or_else(|p| p.into_inner());
        plan.name_missions(&format!("m{id}"));
        let plan_json = serde_json::to_string(&json!({"kind": "planned", "plan": &*plan}))
            .map_err(ApiError::internal)?;
        let head = |v: Value| v.to_string();
        let response = format!(
            "{{\"id\":{id},\"name\":{},\"source\":\"planner\",\"plant_version_id\":{},\
             \"params\":{},\"plan\":{plan_json},\"created_by\":{},\"created_at\":{created_at}}}",
            head(json!(self.name)),
            self.plant_version_id,
            self.params,
            head(json!(self.author)),
        );
        Ok((plan_json, response))
    }
}

/// Plans a mission on a plant version and stores it; its id. What
/// `POST /api/missions` does, for callers that seed a store (the demo).
pub fn store_planned_mission(
    db: &mut Store,
    v: &crate::store::PlantVersion,
    params: &PlanParams,
    name: &str,
    author: &str,
) -> ApiResult<i64> {
    let mut plan = planner::plan(&v.content, params, "m")?;
    let json_params = serde_json::to_value(params).map_err(ApiError::internal)?;
    Ok(db.insert_mission_with(
        name,
        "planner",
        Some(v.id),
        Some(&json_params),
        author,
        |id| {
            plan.name_missions(&format!("m{id}"));
            json!({"kind": "planned", "plan": plan})
        },
    )?)
}

async fn list_missions(_: Caller, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.db()?.list_missions()?)))
}

/// A stored mission, read from the store and parsed after letting go of it.
async fn load_mission(st: &AppState, id: i64) -> ApiResult<crate::store::StoredMission> {
    let raw = st.db()?.mission_raw(id)?;
    st.work
        .cpu
        .run(move || raw.parse().map_err(ApiError::from))
        .await?
}

async fn get_mission(
    _: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let raw = st.db()?.mission_raw(id)?;
    let out = st
        .work
        .cpu
        .run(move || {
            let m = raw.parse()?;
            serde_json::to_string(&m).map_err(crate::store::StoreError::from)
        })
        .await??;
    Ok(json_body(StatusCode::OK, out))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImportMissionQuery {
    name: Option<String>,
}

async fn import_mission(
    c: Caller,
    State(st): State<AppState>,
    q: Result<Query<ImportMissionQuery>, axum::extract::rejection::QueryRejection>,
    b: Result<Bytes, BytesRejection>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    c.require(Role::Operator)?;
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    let b = body(b)?;
    let (list, source) = st
        .work
        .cpu
        .run(move || -> ApiResult<_> { Ok(interchange::import_any(text(&b)?)?) })
        .await??;
    let name = q.name.unwrap_or_else(|| "imported mission".into());
    let plan = json!({"kind": "imported", "items": list});
    let id = st
        .db()?
        .insert_mission_with(&name, source, None, None, &c.user.name, |_| plan)?;
    Ok((
        StatusCode::CREATED,
        Json(json!(load_mission(&st, id).await?)),
    ))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExportQuery {
    /// 1-based sortie of a planned mission; default 1.
    sortie: Option<usize>,
}

/// The item list of a stored mission (one sortie of a planned one).
fn items_of(plan: &Value, sortie: usize) -> ApiResult<ItemList> {
    let v = match plan.get("kind").and_then(Value::as_str) {
        Some("imported") => plan.get("items").cloned(),
        _ => {
            let sorties = plan["plan"]["sorties"]
                .as_array()
                .cloned()
                .unwrap_or_default();
            if sortie == 0 || sortie > sorties.len() {
                return Err(ApiError::new(
                    StatusCode::NOT_FOUND,
                    format!(
                        "the mission has sorties 1..={}, not {sortie}",
                        sorties.len()
                    ),
                )
                .field("sortie"));
            }
            sorties[sortie - 1].get("items").cloned()
        }
    };
    let v = v.ok_or_else(|| ApiError::internal("stored mission has no items"))?;
    serde_json::from_value(v).map_err(|e| ApiError::internal(format!("stored mission: {e}")))
}

async fn export_mission(
    _: Caller,
    State(st): State<AppState>,
    Path((id, format)): Path<(i64, String)>,
    q: Result<Query<ExportQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    let m = load_mission(&st, id).await?;
    let sortie = q.sortie.unwrap_or(1);
    let stem = format!("mission-{id}-{sortie}");
    let (ct, ext, body) = st
        .work
        .cpu
        .run(move || -> ApiResult<(&'static str, &'static str, String)> {
            let list = items_of(&m.plan, sortie)?;
            Ok(match format.as_str() {
                "plan" => (
                    "application/json",
                    "plan",
                    serde_json::to_string_pretty(&interchange::to_qgc_plan(&list))
                        .map_err(ApiError::internal)?,
                ),
                "waypoints" => (
                    "text/plain; charset=utf-8",
                    "waypoints",
                    interchange::to_wpl(&list),
                ),
                "kml" => (
                    "application/vnd.google-earth.kml+xml",
                    "kml",
                    interchange::to_kml(&m.name, &list),
                ),
                "geojson" => (
                    "application/geo+json",
                    "geojson",
                    interchange::to_geojson(&list).to_string(),
                ),
                other => {
                    return Err(ApiError::new(
                        StatusCode::NOT_FOUND,
                        format!("unknown export format {other:?}: plan, waypoints, kml or geojson"),
                    )
                    .field("format"))
                }
            })
        })
        .await??;
    let mut resp = body.into_response();
    let h = resp.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static(ct));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{stem}.{ext}\"")) {
        h.insert(CONTENT_DISPOSITION, v);
    }
    Ok(resp)
}

// ---- vehicles, flights, proposals ----

async fn vehicles(_: Caller, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.db()?.vehicles()?)))
}

async fn flights(_: Caller, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.db()?.flights()?)))
}

async fn track(
    _: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.db()?.track(id)?)))
}

/// A flight's report: per row, the cross-track estimate over time and its
/// RMS, and the time the line was lost (from the 1 Hz track: each sample
/// stands for the time to the next); the corrections applied (events).
async fn report(
    _: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    let (track, events) = {
        let db = st.db()?;
        (db.track(id)?, db.flight_events(id)?)
    };
    Ok(Json(flight_report(id, &track, &events)))
}

pub fn flight_report(id: i64, track: &[Value], events: &[crate::store::EventRow]) -> Value {
    let mut rows: Vec<(String, Vec<[f64; 2]>, f64)> = Vec::new();
    for (i, p) in track.iter().enumerate() {
        let Some(row) = p["row_id"].as_str() else {
            continue;
        };
        let t = p["time_s"].as_f64().unwrap_or(0.0);
        let dt = track
            .get(i + 1)
            .and_then(|n| n["time_s"].as_f64())
            .map(|n| n - t)
            .unwrap_or(0.0);
        let k = match rows.iter().position(|r| r.0 == row) {
            Some(k) => k,
            None => {
                rows.push((row.to_string(), Vec::new(), 0.0));
                rows.len() - 1
            }
        };
        if let Some(x) = p["cross_track_m"].as_f64() {
            rows[k].1.push([t, x]);
        }
        if p["line_lost"].as_bool() == Some(true) {
            rows[k].2 += dt;
        }
    }
    let rows: Vec<Value> = rows
        .into_iter()
        .map(|(row, xt, lost)| {
            let rms = if xt.is_empty() {
                None
            } else {
                Some((xt.iter().map(|p| p[1] * p[1]).sum::<f64>() / xt.len() as f64).sqrt())
            };
            json!({"row_id": row, "cross_track": xt, "cross_track_rms_m": rms, "line_lost_s": lost})
        })
        .collect();
    let corrections: Vec<Value> = events
        .iter()
        .filter(|e| e.1 == "correction_applied")
        .map(|e| json!({"time_s": e.0, "message": e.2, "ref_id": e.3}))
        .collect();
    let events: Vec<Value> = events
        .iter()
        .map(|e| json!({"time_s": e.0, "kind": e.1, "message": e.2, "ref_id": e.3}))
        .collect();
    json!({"flight_id": id, "rows": rows, "corrections": corrections, "events": events,
           "line_lost_s": rows.iter().filter_map(|r| r["line_lost_s"].as_f64()).sum::<f64>()})
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProposalQuery {
    status: Option<String>,
}

async fn proposals(
    _: Caller,
    State(st): State<AppState>,
    q: Result<Query<ProposalQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Json<Value>> {
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    if let Some(s) = q.status.as_deref() {
        if !["pending", "approved", "rejected"].contains(&s) {
            return Err(
                ApiError::bad(format!("status {s:?}: pending, approved or rejected"))
                    .field("status"),
            );
        }
    }
    Ok(Json(json!(st.db()?.proposals(q.status.as_deref())?)))
}

async fn proposal(
    _: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.db()?.proposal(id)?)))
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct DecisionBody {
    approved: bool,
    #[serde(default)]
    comment: String,
}

/// The plant the proposal's mission was planned on, corrected by it.
fn corrected_plant(
    db: &Store,
    proposal: &rowpilot_core::protocol::Proposal,
) -> Option<(i64, PlantContent)> {
    // Mission ids are "m<id>" or "m<id>-s<sortie>".
    let id: i64 = proposal
        .mission_id
        .strip_prefix('m')?
        .split('-')
        .next()?
        .parse()
        .ok()?;
    // Only its plant version: the plan itself is not parsed under the lock.
    let m = db.mission_raw(id).ok()?;
    let v = db.plant_version(m.plant_version_id?).ok()?;
    Some((v.plant_id, apply_correction(&v.content, proposal)))
}

/// Rotates the rows by `rotation_deg` (clockwise seen from above) about the
/// plant's reference point, then moves them by (north, east).
pub fn apply_correction(c: &PlantContent, p: &rowpilot_core::protocol::Proposal) -> PlantContent {
    let (s, co) = p.rotation_deg.to_radians().sin_cos();
    let f = |q: [f64; 2]| {
        [
            q[0] * co - q[1] * s + p.north_m,
            q[0] * s + q[1] * co + p.east_m,
        ]
    };
    PlantContent {
        origin: c.origin,
        rows: c
            .rows
            .iter()
            .map(|r| Row {
                start: f(r.start),
                end: f(r.end),
                ..r.clone()
            })
            .collect(),
    }
}

async fn decide(
    c: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<Value>> {
    c.require(Role::Operator)?;
    let d: DecisionBody = parse(&b)?;
    if d.comment.len() > 2000 {
        return Err(ApiError::bad("comment is over 2000 characters").field("comment"));
    }
    let (p, decision) = {
        let mut db = st.db()?;
        let p = db.proposal(id)?;
        let proposal: rowpilot_core::protocol::Proposal =
            serde_json::from_value(p.proposal.clone())
                .map_err(|e| ApiError::internal(format!("stored proposal: {e}")))?;
        let corrected = if d.approved {
            corrected_plant(&db, &proposal)
        } else {
            None
        };
        // Stored (and synced) before this returns, and before any publishing.
        let decision = db.decide(
            id,
            d.approved,
            &d.comment,
            &c.user.name,
            corrected.as_ref().map(|(pid, content)| (*pid, content)),
        )?;
        (p, decision)
    };
    // Only now, with the decision on disk, does the agent hear of it.
    let published = match &st.bridge {
        Some(b) => {
            let msg = crate::bridge::decision_message(&p, &decision);
            b.publish_decision(&p.vehicle_id, id, &msg).await
        }
        None => Err("no Zenoh session: the decision is stored, not sent".into()),
    };
    let mut out = json!(decision);
    match published {
        Ok(()) => out["published"] = json!(true),
        Err(e) => {
            out["published"] = json!(false);
            out["warning"] = json!(e);
        }
    }
    Ok(Json(out))
}

// ---- sending to vehicles, live ----

fn bridge_of(st: &AppState) -> ApiResult<&crate::bridge::Bridge> {
    st.bridge.as_ref().ok_or_else(|| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "the server runs without a Zenoh session (started with --no-zenoh)",
        )
    })
}

fn vehicle_id(id: &str) -> ApiResult<rowpilot_core::VehicleId> {
    rowpilot_core::VehicleId::new(id).map_err(|e| ApiError::bad(e.to_string()).field("id"))
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct SendMission {
    mission_id: i64,
    /// 1-based; default 1.
    #[serde(default)]
    sortie: Option<usize>,
}

async fn send_mission(
    c: Caller,
    State(st): State<AppState>,
    Path(id): Path<String>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<Value>> {
    c.require(Role::Operator)?;
    let r: SendMission = parse(&b)?;
    let vehicle = vehicle_id(&id)?;
    let bridge = bridge_of(&st)?;
    let m = load_mission(&st, r.mission_id).await?;
    if m.source != "planner" {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "mission {} was imported from {}: the agent flies planned PV-row missions only",
                r.mission_id, m.source
            ),
        )
        .field("mission_id"));
    }
    let sortie = r.sortie.unwrap_or(1);
    let sorties = m.plan["plan"]["sorties"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let s = sortie
        .checked_sub(1)
        .and_then(|i| sorties.get(i))
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!(
                    "the mission has sorties 1..={}, not {sortie}",
                    sorties.len()
                ),
            )
            .field("sortie")
        })?;
    let mission: rowpilot_core::Mission = serde_json::from_value(s["mission"].clone())
        .map_err(|e| ApiError::internal(format!("stored mission: {e}")))?;
    let mission_name = mission.id.clone();
    let flight = bridge
        .send_mission(&vehicle, mission, r.mission_id)
        .await
        .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, e))?;
    Ok(Json(
        json!({"flight_id": flight, "mission": mission_name, "vehicle": vehicle.as_str()}),
    ))
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct SendCommand {
    command: rowpilot_core::protocol::CommandKind,
}

async fn send_command(
    c: Caller,
    State(st): State<AppState>,
    Path(id): Path<String>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<Value>> {
    c.require(Role::Operator)?;
    let r: SendCommand = parse(&b)?;
    let vehicle = vehicle_id(&id)?;
    let cid = bridge_of(&st)?
        .send_command(&vehicle, r.command)
        .await
        .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, e))?;
    Ok(Json(json!({"command_id": cid})))
}

async fn live_stats(_: Caller, State(st): State<AppState>) -> Json<crate::live::LiveStats> {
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
