//! The HTTP API: JSON over REST under `/api` (axum 0.8), one module per
//! resource, each with its routes.
//!
//! This module owns the route table and what is built from it: the router,
//! the access rule of every route (a layer per route from the table, so a
//! handler never checks a role itself) and `/api/openapi.json`, whose
//! request and response schemas are derived from the very types the
//! handlers parse and answer. Failures map to a status and a JSON body
//! `{"error": "...", "field": "..."}` ([`ApiError`]).
//!
//! The store is one SQLite connection behind a mutex: requests hold it for
//! one short query or transaction, never across an await or a password
//! hash.

mod error;
mod extract;
pub mod flights;
pub mod missions;
mod plants;
mod proposals;
mod rows;
mod session;
mod socket;
mod vehicles;

use std::sync::{Arc, Mutex, MutexGuard};

use axum::extract::{Request, State};
use axum::http::StatusCode;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, MethodRouter};
use axum::{Json, Router};
use serde_json::{json, Value};

use crate::auth::{self, Role};
use crate::store::Store;

pub use error::{ApiError, ApiResult};
pub use extract::{require_json, Caller, JsonBody};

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
    pub(crate) fn db(&self) -> Result<MutexGuard<'_, Store>, ApiError> {
        // A panic while holding the lock cannot leave SQLite inconsistent
        // (transactions roll back), so a poisoned lock is still usable.
        Ok(self.store.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// Who may call a route.
#[derive(Clone, Copy)]
pub(crate) enum Access {
    Anyone,
    At(Role),
}

type SchemaFn = fn(&mut schemars::SchemaGenerator) -> schemars::Schema;

/// A route's request body, for the OpenAPI document.
#[derive(Clone, Copy)]
enum Body {
    /// JSON, with the JSON Schema of the type the handler parses it into.
    Json(SchemaFn),
    /// A file's text (GeoJSON/KML, .plan/WPL), told apart by its content.
    Text(&'static [&'static str]),
}

/// A route's success answer, for the OpenAPI document.
#[derive(Clone, Copy)]
enum Reply {
    /// JSON of a type, with its status (200, or 201 when created).
    Json(StatusCode, SchemaFn),
    /// A file in one of these media types.
    File(&'static [&'static str]),
    /// A WebSocket upgrade (101): its text messages are JSON of one type;
    /// each binary one is a length-prefixed JSON head of another type, then
    /// opaque bytes.
    Upgrade {
        text: SchemaFn,
        binary_head: SchemaFn,
    },
}

/// What `/api/openapi.json` says of one route.
pub(crate) struct Operation {
    method: &'static str,
    path: &'static str,
    access: Access,
    summary: &'static str,
    body: Option<Body>,
    reply: Option<Reply>,
}

/// One route: the router, its access layer and `/api/openapi.json` are
/// all built from the route tables (this module's resources and the
/// imagery's, whose handlers have a state `S` of their own), so the
/// document cannot miss or invent a route, and an access rule is declared
/// once.
pub(crate) struct RouteDoc<S = AppState> {
    op: Operation,
    handler: MethodRouter<S>,
}

fn schema_of<T: schemars::JsonSchema>(g: &mut schemars::SchemaGenerator) -> schemars::Schema {
    g.subschema_for::<T>()
}

impl<S: Clone + Send + Sync + 'static> RouteDoc<S> {
    pub(crate) fn new(
        method: &'static str,
        path: &'static str,
        access: Access,
        summary: &'static str,
        handler: MethodRouter<S>,
    ) -> Self {
        Self {
            op: Operation {
                method,
                path,
                access,
                summary,
                body: None,
                reply: None,
            },
            handler,
        }
    }

    /// The route's handler behind its access rule: the caller is
    /// authenticated and its role checked before any extractor runs.
    pub(crate) fn guarded(self, app: &AppState) -> (&'static str, MethodRouter<S>) {
        let handler = match self.op.access {
            Access::Anyone => self.handler,
            Access::At(role) => self
                .handler
                .route_layer(axum::middleware::from_fn_with_state(
                    Gate {
                        state: app.clone(),
                        role,
                    },
                    gate,
                )),
        };
        (self.op.path, handler)
    }

    /// The request body is JSON of `T`.
    pub(crate) fn json<T: schemars::JsonSchema>(mut self) -> Self {
        self.op.body = Some(Body::Json(schema_of::<T>));
        self
    }

    /// The request body is a file's text in one of `types`.
    pub(crate) fn text(mut self, types: &'static [&'static str]) -> Self {
        self.op.body = Some(Body::Text(types));
        self
    }

    /// Answers 200 with JSON of `T`.
    pub(crate) fn returns<T: schemars::JsonSchema>(mut self) -> Self {
        self.op.reply = Some(Reply::Json(StatusCode::OK, schema_of::<T>));
        self
    }

    /// Answers 201 with JSON of `T`.
    pub(crate) fn creates<T: schemars::JsonSchema>(mut self) -> Self {
        self.op.reply = Some(Reply::Json(StatusCode::CREATED, schema_of::<T>));
        self
    }

    /// Answers 202 with JSON of `T`: work started, not done.
    pub(crate) fn accepts<T: schemars::JsonSchema>(mut self) -> Self {
        self.op.reply = Some(Reply::Json(StatusCode::ACCEPTED, schema_of::<T>));
        self
    }

    /// Answers with a file in one of `types`.
    pub(crate) fn file(mut self, types: &'static [&'static str]) -> Self {
        self.op.reply = Some(Reply::File(types));
        self
    }

    /// Upgrades to a WebSocket whose text messages are JSON of `T` and
    /// whose binary messages start with a JSON head of `H`.
    pub(crate) fn upgrade<T: schemars::JsonSchema, H: schemars::JsonSchema>(mut self) -> Self {
        self.op.reply = Some(Reply::Upgrade {
            text: schema_of::<T>,
            binary_head: schema_of::<H>,
        });
        self
    }
}

/// Every route of the API, resource by resource.
fn routes() -> Vec<RouteDoc> {
    [
        session::routes(),
        plants::routes(),
        missions::routes(),
        vehicles::routes(),
        socket::routes(),
        flights::routes(),
        proposals::routes(),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// The success response of an operation.
fn reply_doc(reply: Option<Reply>, gen: &mut schemars::SchemaGenerator) -> (String, Value) {
    match reply {
        Some(Reply::Json(status, schema)) => (
            status.as_u16().to_string(),
            json!({"description": status.canonical_reason().unwrap_or("success"),
                   "content": {"application/json": {"schema": schema(gen)}}}),
        ),
        Some(Reply::File(types)) => {
            let content: serde_json::Map<String, Value> = types
                .iter()
                .map(|t| (t.to_string(), json!({"schema": {"type": "string"}})))
                .collect();
            (
                "200".into(),
                json!({"description": "the file", "content": content}),
            )
        }
        // OpenAPI has no words for a WebSocket's messages: the text ones
        // are the JSON content, the binary ones bytes whose head's schema
        // is an extension, so that both types are in the components.
        Some(Reply::Upgrade { text, binary_head }) => (
            "101".into(),
            json!({"description": "switching to the WebSocket protocol; text messages are \
             JSON, binary ones a u32 big-endian length n, n bytes of JSON (x-head), \
             then the payload",
            "content": {
                "application/json": {"schema": text(gen)},
                "application/octet-stream": {"schema": {
                    "type": "string", "format": "binary",
                    "x-head": binary_head(gen)}},
            }}),
        ),
        None => ("200".into(), json!({"description": "success"})),
    }
}

/// An OpenAPI 3.1 document of the routes: paths, methods, parameters,
/// access, the error shape, and the request and response bodies' JSON
/// Schemas (derived from the types the handlers parse into and answer,
/// doc comments included).
///
/// Requests are described as the server reads them (a field with a
/// default may be left out) and answers as it writes them (every field is
/// there): a type whose two descriptions differ appears twice, its request
/// form named `<Name>Input`.
fn openapi<'a>(ops: impl Iterator<Item = &'a Operation>) -> Value {
    let settings = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.definitions_path = "/components/schemas".into());
    let mut reads = settings.clone().for_deserialize().into_generator();
    let mut writes = settings.for_serialize().into_generator();
    let mut paths = serde_json::Map::new();
    for r in ops {
        let params: Vec<Value> = r
            .path
            .split('/')
            .filter_map(|c| c.strip_prefix('{')?.strip_suffix('}'))
            .map(|n| json!({"name": n, "in": "path", "required": true, "schema": {"type": "string"}}))
            .collect();
        let (status, reply) = reply_doc(r.reply, &mut writes);
        let mut op = json!({
            "summary": r.summary,
            "parameters": params,
            "responses": {
                status: reply,
                "default": {"description": "error", "content": {"application/json": {
                    "schema": {"$ref": "#/components/schemas/Error"}}}},
            },
        });
        match r.body {
            Some(Body::Json(schema)) => {
                op["requestBody"] = json!({"required": true, "content": {
                    "application/json": {"schema": schema(&mut reads)}}});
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
    let mut schemas = writes.take_definitions(true);
    let mut read_defs = reads.take_definitions(true);
    // The request forms that differ from the answers' are renamed, and the
    // request side's references with them.
    let renamed: Vec<String> = read_defs
        .iter()
        .filter(|(name, schema)| schemas.get(*name).is_some_and(|w| w != *schema))
        .map(|(name, _)| name.clone())
        .collect();
    let rename = |v: &mut Value| rename_refs(v, &renamed);
    for (name, mut schema) in std::mem::take(&mut read_defs) {
        rename(&mut schema);
        let name = if renamed.contains(&name) {
            format!("{name}Input")
        } else {
            name
        };
        schemas.insert(name, schema);
    }
    for op in paths.values_mut().filter_map(Value::as_object_mut) {
        for o in op.values_mut() {
            if let Some(b) = o.get_mut("requestBody") {
                rename(b);
            }
        }
    }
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

/// Points every `$ref` to one of `names` in `v` at its `<Name>Input`.
fn rename_refs(v: &mut Value, names: &[String]) {
    match v {
        Value::Object(m) => {
            if let Some(Value::String(r)) = m.get_mut("$ref") {
                if let Some(n) = r.strip_prefix("#/components/schemas/") {
                    if names.iter().any(|x| x == n) {
                        *r = format!("{r}Input");
                    }
                }
            }
            m.values_mut().for_each(|x| rename_refs(x, names));
        }
        Value::Array(a) => a.iter_mut().for_each(|x| rename_refs(x, names)),
        _ => {}
    }
}

/// The OpenAPI document of the whole API, the imagery routes included:
/// what `/api/openapi.json` serves and `rowpilot-gcs openapi` prints.
pub fn openapi_document() -> Value {
    let (api, imagery) = (routes(), crate::imagery::routes());
    openapi(
        api.iter()
            .map(|r| &r.op)
            .chain(imagery.iter().map(|r| &r.op)),
    )
}

async fn no_route() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "no such route under /api")
}

/// The access rule of one route, as a layer: the caller is authenticated
/// and its role checked before any extractor of the handler runs, and
/// handed to the handler's [`Caller`] through the request's extensions.
#[derive(Clone)]
struct Gate {
    state: AppState,
    role: Role,
}

async fn gate(State(g): State<Gate>, req: Request, next: Next) -> Response {
    let (mut parts, body) = req.into_parts();
    match Caller::authenticate(&parts.headers, &g.state) {
        Ok(c) => match c.require(g.role) {
            Ok(()) => {
                parts.extensions.insert(c);
                next.run(Request::from_parts(parts, body)).await
            }
            Err(e) => e.into_response(),
        },
        Err(e) => e.into_response(),
    }
}

pub fn router(state: AppState) -> Router {
    let guard = state.guard.clone();
    let doc = Arc::new(openapi_document());
    let mut router = Router::new().route(
        "/api/openapi.json",
        get(move || {
            let doc = doc.clone();
            async move { Json((*doc).clone()) }
        }),
    );
    for r in routes() {
        let (path, handler) = r.guarded(&state);
        router = router.route(path, handler);
    }
    router
        // Unknown API paths answer JSON even when the web UI is served at
        // `/` (its fallback would otherwise answer them with index.html).
        .route("/api/{*rest}", axum::routing::any(no_route))
        .fallback(no_route)
        .layer(axum::extract::DefaultBodyLimit::max(BODY_LIMIT))
        .layer(axum::middleware::from_fn_with_state(
            guard,
            crate::guard::check,
        ))
        .with_state(state)
}
