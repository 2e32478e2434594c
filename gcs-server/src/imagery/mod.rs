//! Map imagery: what the map shows under the plant's rows.
//!
//! It owns what the station file's `[imagery]` and `[map]` tables
//! configure (the tile source, its attribution and zooms; the map's home
//! view; the file itself is [`crate::station`]), the tile routes
//! under `/api/imagery` (tiles fetched through the server from the one
//! configured source and kept in the store, so that an area viewed once is
//! there offline), the "cache this plant" jobs, and orthophoto imports
//! (GeoTIFF in, web-mercator tiles out, served like the cached ones).
//!
//! The routes are a [`Router`] of their own, merged into the application's
//! in `lib.rs`; they take the same caller (session cookie or bearer token)
//! and pass the same cross-site and time-limit guard as the rest of the API.

pub mod ortho;
pub mod tiles;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, FromRequestParts, Path, Query, State};
use axum::http::header::{CACHE_CONTROL, CONTENT_TYPE};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use rowpilot_core::geodesy::LocalFrame;
use rusqlite::Connection;
use serde::{Deserialize, Serialize};

use crate::auth::Role::{Operator, Viewer};
use crate::http::Access::At;
use crate::http::{ApiError, AppState, Caller, RouteDoc};

pub use crate::station::{Home, MapConfig, StationFile};
pub use ortho::Orthophoto;
pub use tiles::{CacheJob, TileKey, TileSource};

/// Largest orthophoto upload, bytes: a 4000x4000 px RGB GeoTIFF is 48 MB
/// uncompressed; mapping flights of a large plant come bigger.
pub const ORTHO_BODY_LIMIT: usize = 256 * 1024 * 1024;

/// Most tiles one "cache this plant" job fetches.
pub const MAX_JOB_TILES: usize = 6000;

/// The imagery side of the server: the tile source, its cache (a
/// connection of its own to the store's file, so tile traffic never waits
/// on the API's) and the cache jobs.
pub struct Imagery {
    pub(crate) upstream: Option<tiles::Upstream>,
    home: Option<Home>,
    db: Mutex<Connection>,
    jobs: Mutex<BTreeMap<u64, tiles::JobHandle>>,
}

impl Imagery {
    /// Opens the cache over the store at `db` (already migrated by
    /// [`crate::store::Store::open`]).
    pub fn open(db: &std::path::Path, file: &StationFile) -> anyhow::Result<Self> {
        let conn = Connection::open(db)?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        Ok(Self {
            upstream: file
                .imagery
                .as_ref()
                .map(tiles::Upstream::new)
                .transpose()?,
            home: file.map.home,
            db: Mutex::new(conn),
            jobs: Mutex::default(),
        })
    }

    pub(crate) fn db(&self) -> MutexGuard<'_, Connection> {
        // SQLite rolls back what a panicking holder left: still usable.
        self.db.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[derive(Clone)]
pub(crate) struct ImgState {
    app: AppState,
    img: Arc<Imagery>,
}

/// The caller, as the rest of the API knows it.
struct Who(Caller);

impl FromRequestParts<ImgState> for Who {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, s: &ImgState) -> Result<Self, ApiError> {
        Caller::from_request_parts(parts, &s.app).await.map(Who)
    }
}

/// The imagery's routes, with their access and what they answer.
pub(crate) fn routes() -> Vec<RouteDoc<ImgState>> {
    const TILE: &[&str] = &["image/png", "image/jpeg", "image/webp"];
    vec![
        RouteDoc::new(
            "get",
            "/api/imagery",
            At(Viewer),
            "the map's imagery: tile source, home view, orthophotos, cache size",
            get(summary),
        )
        .returns::<ImagerySummary>(),
        RouteDoc::new(
            "get",
            "/api/imagery/tiles/{z}/{x}/{y}",
            At(Viewer),
            "a tile of the configured source: from the cache, else fetched and kept (?fallback=blank)",
            get(source_tile),
        )
        .file(TILE),
        RouteDoc::new(
            "post",
            "/api/imagery/cache",
            At(Operator),
            "cache this plant: fetch its area's tiles at the useful zooms (a job)",
            post(start_cache),
        )
        .json::<CacheRequest>()
        .accepts::<CacheJob>(),
        RouteDoc::new(
            "get",
            "/api/imagery/cache/{job}",
            At(Viewer),
            "a cache job's progress",
            get(cache_job),
        )
        .returns::<CacheJob>(),
        RouteDoc::new(
            "post",
            "/api/imagery/orthophotos",
            At(Operator),
            "import a GeoTIFF orthophoto (EPSG:4326 or UTM) as tiles (?name=)",
            post(import_ortho).layer(DefaultBodyLimit::max(ORTHO_BODY_LIMIT)),
        )
        .text(&["image/tiff"])
        .creates::<Orthophoto>(),
        RouteDoc::new(
            "get",
            "/api/imagery/orthophotos/{id}/tiles/{z}/{x}/{y}",
            At(Viewer),
            "a tile of an orthophoto (?fallback=blank)",
            get(ortho_tile),
        )
        .file(&["image/png"]),
        RouteDoc::new(
            "delete",
            "/api/imagery/orthophotos/{id}",
            At(Operator),
            "delete an orthophoto and its tiles",
            delete(delete_ortho),
        )
        .returns::<Deleted>(),
    ]
}

/// The imagery routes, guarded like the rest of the API.
pub fn router(app: AppState, img: Arc<Imagery>) -> Router {
    let guard = app.guard.clone();
    let mut router = Router::new();
    for r in routes() {
        let (path, handler) = r.guarded(&app);
        router = router.route(path, handler);
    }
    router
        .layer(DefaultBodyLimit::max(crate::http::BODY_LIMIT))
        .layer(axum::middleware::from_fn_with_state(
            guard,
            crate::guard::check,
        ))
        .with_state(ImgState { app, img })
}

/// The configured tile source, as the map uses it.
#[derive(Serialize, schemars::JsonSchema)]
pub struct SourceInfo {
    /// The tiles' URL template (through this server).
    pub tiles: String,
    pub attribution: String,
    pub min_zoom: u8,
    pub max_zoom: u8,
}

/// What the map shows under the rows.
#[derive(Serialize, schemars::JsonSchema)]
pub struct ImagerySummary {
    /// `None` when the station file configures no tile source.
    pub source: Option<SourceInfo>,
    /// The map's home view from the station file.
    pub home: Option<Home>,
    pub orthophotos: Vec<Orthophoto>,
    /// Tiles of the source in the cache.
    pub cached_tiles: i64,
}

/// An orthophoto deleted.
#[derive(Serialize, schemars::JsonSchema)]
pub struct Deleted {
    pub deleted: i64,
}

async fn summary(State(s): State<ImgState>) -> Result<Json<ImagerySummary>, ApiError> {
    let source = s.img.upstream.as_ref().map(|u| SourceInfo {
        tiles: "/api/imagery/tiles/{z}/{x}/{y}".into(),
        attribution: u.source.attribution.clone(),
        min_zoom: u.source.min_zoom,
        max_zoom: u.source.max_zoom,
    });
    let db = s.img.db();
    let orthos = ortho::list(&db).map_err(ApiError::internal)?;
    let cached = match &s.img.upstream {
        Some(u) => tiles::count(&db, &u.key).map_err(ApiError::internal)?,
        None => 0,
    };
    Ok(Json(ImagerySummary {
        source,
        home: s.img.home,
        orthophotos: orthos,
        cached_tiles: cached,
    }))
}

#[derive(Deserialize)]
struct TileQuery {
    /// `blank`: a missing tile answers a transparent one (200, with
    /// `X-Tile-Missing` saying why), so that a map offline draws what it
    /// has without a failed request per missing tile.
    fallback: Option<String>,
}

/// `z`, `x`, `y` of a path, checked against the zooms `0..=max_zoom`.
fn tile_of(z: &str, x: &str, y: &str, max_zoom: u8) -> Result<TileKey, ApiError> {
    let num = |v: &str, f: &str| {
        v.parse::<u32>().map_err(|_| {
            ApiError::bad(format!("{f} {v:?} is not a tile index (0, 1, 2, ...)")).field(f)
        })
    };
    let (z, x, y) = (num(z, "z")?, num(x, "x")?, num(y, "y")?);
    if z > u32::from(max_zoom) {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("zoom {z} is beyond this imagery's highest zoom {max_zoom}"),
        )
        .field("z"));
    }
    let n = 1u32 << z;
    if x >= n || y >= n {
        return Err(ApiError::bad(format!(
            "tile {x}/{y} is outside zoom {z}, whose indices run 0..{}",
            n - 1
        ))
        .field(if x >= n { "x" } else { "y" }));
    }
    Ok(TileKey { z: z as u8, x, y })
}

fn tile_response(t: tiles::Tile) -> Response {
    (
        [
            (CONTENT_TYPE, HeaderValue::from_static(t.content_type)),
            // Private: the routes need a login.
            (
                CACHE_CONTROL,
                HeaderValue::from_static("private, max-age=86400"),
            ),
        ],
        t.data,
    )
        .into_response()
}

/// The answer for a tile that cannot be had: the error, or with
/// `?fallback=blank` a transparent tile saying why.
fn missing(q: &TileQuery, e: ApiError) -> Response {
    if q.fallback.as_deref() != Some("blank") {
        return e.into_response();
    }
    let mut headers = HeaderMap::new();
    headers.insert(CONTENT_TYPE, HeaderValue::from_static("image/png"));
    // Asked again next time: the source may be back.
    headers.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    let why: String = e
        .error
        .chars()
        .filter(|c| c.is_ascii() && !c.is_ascii_control())
        .take(200)
        .collect();
    if let Ok(v) = HeaderValue::from_str(&why) {
        headers.insert("x-tile-missing", v);
    }
    (headers, tiles::blank_png()).into_response()
}

async fn source_tile(
    State(s): State<ImgState>,
    Path((z, x, y)): Path<(String, String, String)>,
    Query(q): Query<TileQuery>,
) -> Response {
    let Some(up) = &s.img.upstream else {
        return missing(
            &q,
            ApiError::new(
                StatusCode::NOT_FOUND,
                "no tile source is configured (the station file's [imagery] table)",
            ),
        );
    };
    let key = match tile_of(&z, &x, &y, up.source.max_zoom) {
        Ok(k) => k,
        Err(e) => return missing(&q, e),
    };
    match tiles::get_or_fetch(&s.img, up, key).await {
        Ok(t) => tile_response(t),
        Err(e) => missing(&q, e),
    }
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct CacheRequest {
    plant_id: i64,
    /// Highest zoom to fetch; default the source's highest (at most 20).
    max_zoom: Option<u8>,
    /// Margin around the rows, metres; default 30.
    margin_m: Option<f64>,
}

/// A JSON body, refused unless sent as `application/json` (what an HTML
/// form cannot send), as the rest of the API does.
fn json_body(headers: &HeaderMap, body: Result<Bytes, BytesRejection>) -> Result<Bytes, ApiError> {
    crate::http::require_json(headers)?;
    let b = body.map_err(|r| ApiError::new(r.status(), r.body_text()))?;
    if b.is_empty() {
        return Err(ApiError::bad("request body is empty: expected JSON"));
    }
    Ok(b)
}

async fn start_cache(
    State(s): State<ImgState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<CacheJob>), ApiError> {
    let b = json_body(&headers, body)?;
    let r: CacheRequest = serde_json::from_slice(&b).map_err(|e| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("invalid JSON body: {e}"),
        )
    })?;
    let Some(up) = s.img.upstream.clone() else {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "no tile source is configured (the station file's [imagery] table): nothing to cache",
        ));
    };
    let margin = r.margin_m.unwrap_or(30.0);
    if !(0.0..=2000.0).contains(&margin) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("margin_m {margin} is not in [0, 2000]"),
        )
        .field("margin_m"));
    }
    let plant = s
        .app
        .store
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .latest_plant_version(r.plant_id)?;
    let frame = LocalFrame::new(plant.content.origin)
        .map_err(|e| ApiError::internal(format!("plant {}: {e}", r.plant_id)))?;
    let mut bbox = tiles::BBox::empty();
    for row in &plant.content.rows {
        for p in [row.start, row.end] {
            for (dn, de) in [(margin, margin), (-margin, -margin)] {
                let g = frame.to_geo([p[0] + dn, p[1] + de, 0.0]);
                bbox.add(g.lat_deg, g.lon_deg);
            }
        }
    }
    if !bbox.is_valid() {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("plant {} has no rows: no area to cache", r.plant_id),
        ));
    }
    let top = r
        .max_zoom
        .unwrap_or(up.source.max_zoom)
        .min(up.source.max_zoom)
        .min(20);
    let plan = tiles::plan_job(&bbox, up.source.min_zoom, top, MAX_JOB_TILES)
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e).field("max_zoom"))?;
    let job = tiles::start_job(s.img.clone(), up, r.plant_id, plan)?;
    Ok((StatusCode::ACCEPTED, Json(job)))
}

async fn cache_job(
    State(s): State<ImgState>,
    Path(id): Path<String>,
) -> Result<Json<CacheJob>, ApiError> {
    let id: u64 = id
        .parse()
        .map_err(|_| ApiError::bad(format!("job {id:?} is not a job id")).field("job"))?;
    let jobs = s.img.jobs.lock().unwrap_or_else(|p| p.into_inner());
    let j = jobs
        .get(&id)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("cache job {id} not found")))?;
    Ok(Json(j.progress()))
}

#[derive(Deserialize)]
struct OrthoQuery {
    name: Option<String>,
}

async fn import_ortho(
    c: Who,
    State(s): State<ImgState>,
    Query(q): Query<OrthoQuery>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<Orthophoto>), ApiError> {
    let ct = headers
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let essence = ct
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    if essence != "image/tiff" && essence != "application/octet-stream" {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            format!(
                "an orthophoto is sent as Content-Type: image/tiff (a GeoTIFF), not {:?}",
                if ct.is_empty() { "(none)" } else { ct }
            ),
        ));
    }
    let body = body.map_err(|r| {
        if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!(
                    "the orthophoto is over the {} MiB limit",
                    ORTHO_BODY_LIMIT / (1024 * 1024)
                ),
            )
        } else {
            ApiError::new(r.status(), r.body_text())
        }
    })?;
    if body.is_empty() {
        return Err(ApiError::bad("request body is empty: expected a GeoTIFF"));
    }
    let name = q.name.unwrap_or_default().trim().to_string();
    if name.chars().count() > 120 {
        return Err(ApiError::bad("name is over 120 characters").field("name"));
    }
    let rendered = s
        .app
        .work
        .cpu
        .run(move || ortho::render(&body))
        .await?
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
    let img = s.img.clone();
    let who = c.0.user.name.clone();
    let name = if name.is_empty() {
        "orthophoto".to_string()
    } else {
        name
    };
    let meta = s
        .app
        .work
        .cpu
        .run(move || ortho::store(&mut img.db(), &name, &who, &rendered))
        .await?
        .map_err(ApiError::internal)?;
    Ok((StatusCode::CREATED, Json(meta)))
}

async fn ortho_tile(
    State(s): State<ImgState>,
    Path((id, z, x, y)): Path<(String, String, String, String)>,
    Query(q): Query<TileQuery>,
) -> Response {
    let id: i64 = match id.parse() {
        Ok(i) => i,
        Err(_) => {
            return missing(
                &q,
                ApiError::bad(format!("{id:?} is not an orthophoto id")).field("id"),
            )
        }
    };
    let key = match tile_of(&z, &x, &y, 24) {
        Ok(k) => k,
        Err(e) => return missing(&q, e),
    };
    let hit = tiles::cached(&s.img.db(), &ortho::source_key(id), key);
    match hit {
        Ok(Some(t)) => tile_response(t),
        Ok(None) => missing(
            &q,
            ApiError::new(
                StatusCode::NOT_FOUND,
                format!("orthophoto {id} has no tile {}/{}/{}", key.z, key.x, key.y),
            ),
        ),
        Err(e) => missing(&q, ApiError::internal(e)),
    }
}

async fn delete_ortho(
    State(s): State<ImgState>,
    Path(id): Path<String>,
) -> Result<Json<Deleted>, ApiError> {
    let id: i64 = id
        .parse()
        .map_err(|_| ApiError::bad(format!("{id:?} is not an orthophoto id")).field("id"))?;
    let gone = ortho::delete(&mut s.img.db(), id).map_err(ApiError::internal)?;
    if !gone {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("orthophoto {id} not found"),
        ));
    }
    Ok(Json(Deleted { deleted: id }))
}
