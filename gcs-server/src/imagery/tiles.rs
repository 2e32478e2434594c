//! Tiles: the web-mercator (XYZ) tile grid, the one configured upstream
//! source and the cache of its tiles in the store.
//!
//! The upstream is fetched only at URLs made from its template (the host
//! fixed by the station file, redirects not followed), within a time limit
//! and a size limit, and only as many at once as the source is configured
//! to take: a browser panning fast or a hostile client asking for every
//! tile of the world waits or is refused (503), the source is not flooded.
//! Fetched tiles are kept in the `tiles` table; a cached tile is served
//! without asking the source again, so an area viewed once (or cached with
//! a job) works without the network.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use axum::http::StatusCode;
use rusqlite::{params, Connection, OptionalExtension};
use serde::{Deserialize, Serialize};

use tokio::sync::Semaphore;

use super::Imagery;
use crate::http::ApiError;

/// The configured tile source (the station file's `[imagery]` table).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TileSource {
    /// XYZ template with `{z}`, `{x}` and `{y}`:
    /// `https://tiles.example.org/{z}/{x}/{y}.jpg`; or a WMTS RESTful
    /// template in the Web Mercator tile matrix set (OGC's
    /// `WebMercatorQuad`, "GoogleMapsCompatible") with `{TileMatrix}`,
    /// `{TileCol}` and `{TileRow}`, the same grid under WMTS's names.
    pub url: String,
    /// Shown on the map under the imagery (the source's terms ask for it).
    pub attribution: String,
    #[serde(default)]
    pub min_zoom: u8,
    /// The source's highest zoom; the map scales its tiles beyond.
    #[serde(default = "default_max_zoom")]
    pub max_zoom: u8,
    /// Largest tile accepted from the source, KiB.
    #[serde(default = "default_max_tile_kib")]
    pub max_tile_kib: usize,
    /// Longest one fetch may take, seconds.
    #[serde(default = "default_timeout_s")]
    pub timeout_s: f64,
    /// Fetches in flight at once (the source's fair use).
    #[serde(default = "default_concurrent")]
    pub concurrent_fetches: usize,
}

fn default_max_zoom() -> u8 {
    19
}
fn default_max_tile_kib() -> usize {
    1024
}
fn default_timeout_s() -> f64 {
    10.0
}
fn default_concurrent() -> usize {
    4
}

/// Requests waiting for a fetch beyond those in flight before more are
/// refused with a 503 (a screen of tiles is some 30).
const FETCH_QUEUE: usize = 96;

/// Cache jobs running at once.
const JOBS_AT_ONCE: usize = 2;

/// Fetches one cache job has in flight: it shares the source with the
/// browsers, who must not wait behind thousands of its tiles.
const JOB_WORKERS: usize = 2;

impl TileSource {
    pub fn validate(&self) -> Result<(), String> {
        let u = self.url.trim();
        let rest = u
            .strip_prefix("https://")
            .or_else(|| u.strip_prefix("http://"))
            .ok_or_else(|| format!("imagery.url {u:?}: expected an http:// or https:// URL"))?;
        let wmts = WMTS_PLACEHOLDERS.iter().any(|p| u.contains(p));
        let needed = if wmts {
            WMTS_PLACEHOLDERS
        } else {
            XYZ_PLACEHOLDERS
        };
        for p in needed {
            if !u.contains(p) {
                return Err(format!(
                    "imagery.url {u:?}: has no {p} ({} template)",
                    if wmts { "a WMTS" } else { "an XYZ" }
                ));
            }
        }
        let authority = rest.split('/').next().unwrap_or("");
        if authority.is_empty() || authority.contains(['{', '}', '@']) {
            return Err(format!(
                "imagery.url {u:?}: the host must be written out (no placeholder, no user info)"
            ));
        }
        let probe = fill(u, TileKey { z: 0, x: 0, y: 0 });
        let parsed = reqwest::Url::parse(&probe).map_err(|e| format!("imagery.url {u:?}: {e}"))?;
        if parsed.host_str().is_none() {
            return Err(format!("imagery.url {u:?}: no host"));
        }
        let a = self.attribution.trim();
        if a.is_empty() || a.chars().count() > 500 {
            return Err(
                "imagery.attribution: required (the source's credit, at most 500 characters)"
                    .into(),
            );
        }
        if self.max_zoom > 22 || self.min_zoom > self.max_zoom {
            return Err(format!(
                "imagery.min_zoom {} / max_zoom {}: expected 0 <= min_zoom <= max_zoom <= 22",
                self.min_zoom, self.max_zoom
            ));
        }
        if !(1..=16384).contains(&self.max_tile_kib) {
            return Err(format!(
                "imagery.max_tile_kib {}: expected 1 to 16384",
                self.max_tile_kib
            ));
        }
        if !(0.5..=120.0).contains(&self.timeout_s) {
            return Err(format!(
                "imagery.timeout_s {}: expected 0.5 to 120",
                self.timeout_s
            ));
        }
        if !(1..=32).contains(&self.concurrent_fetches) {
            return Err(format!(
                "imagery.concurrent_fetches {}: expected 1 to 32",
                self.concurrent_fetches
            ));
        }
        Ok(())
    }
}

/// A tile of the XYZ grid (y down from the north, as Leaflet counts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TileKey {
    pub z: u8,
    pub x: u32,
    pub y: u32,
}

/// A tile's image.
#[derive(Debug, Clone)]
pub struct Tile {
    pub content_type: &'static str,
    pub data: Vec<u8>,
}

/// An XYZ template's placeholders: zoom, column, row (rows from the north).
const XYZ_PLACEHOLDERS: [&str; 3] = ["{z}", "{x}", "{y}"];
/// The same in a WMTS RESTful template over the Web Mercator matrix set,
/// whose tile matrix is the zoom and whose rows also run from the north.
const WMTS_PLACEHOLDERS: [&str; 3] = ["{TileMatrix}", "{TileCol}", "{TileRow}"];

fn fill(template: &str, k: TileKey) -> String {
    let (z, x, y) = (k.z.to_string(), k.x.to_string(), k.y.to_string());
    let mut out = template.to_string();
    for names in [XYZ_PLACEHOLDERS, WMTS_PLACEHOLDERS] {
        out = out
            .replace(names[0], &z)
            .replace(names[1], &x)
            .replace(names[2], &y);
    }
    out
}

/// The image type of a tile's bytes, by their signature (what the source
/// says in Content-Type is not trusted).
pub fn sniff(data: &[u8]) -> Option<&'static str> {
    if data.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("image/png")
    } else if data.starts_with(&[0xff, 0xd8, 0xff]) {
        Some("image/jpeg")
    } else if data.len() >= 12 && &data[..4] == b"RIFF" && &data[8..12] == b"WEBP" {
        Some("image/webp")
    } else {
        None
    }
}

/// A transparent 256 px tile (what `?fallback=blank` answers).
pub fn blank_png() -> Vec<u8> {
    static BLANK: OnceLock<Vec<u8>> = OnceLock::new();
    BLANK
        .get_or_init(|| {
            let img = image::RgbaImage::new(256, 256);
            let mut out = std::io::Cursor::new(Vec::new());
            img.write_to(&mut out, image::ImageFormat::Png)
                .expect("encoding a blank PNG in memory");
            out.into_inner()
        })
        .clone()
}

/// The source with its HTTP client and its share of fetches.
#[derive(Clone)]
pub(crate) struct Upstream {
    pub source: TileSource,
    /// The cache's `source` column for this template.
    pub key: String,
    client: reqwest::Client,
    permits: Arc<Semaphore>,
    admitted: Arc<AtomicUsize>,
}

/// A request's place among the fetches; given back however it ends.
struct Place(Arc<AtomicUsize>);

impl Drop for Place {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Upstream {
    pub fn new(source: &TileSource) -> anyhow::Result<Self> {
        source.validate().map_err(anyhow::Error::msg)?;
        let client = reqwest::Client::builder()
            // Redirects could lead anywhere: only the configured host is
            // asked.
            .redirect(reqwest::redirect::Policy::none())
            .connect_timeout(Duration::from_secs_f64(source.timeout_s.min(5.0)))
            .timeout(Duration::from_secs_f64(source.timeout_s))
            .user_agent(concat!("rowpilot-gcs/", env!("CARGO_PKG_VERSION")))
            .build()?;
        Ok(Self {
            key: format!("xyz:{}", source.url.trim()),
            permits: Arc::new(Semaphore::new(source.concurrent_fetches)),
            admitted: Arc::default(),
            client,
            source: source.clone(),
        })
    }

    /// One tile from the source: a 502 when it cannot be had (down,
    /// refused, too big, not an image), a 504 when it takes too long.
    pub async fn fetch(&self, k: TileKey) -> Result<Tile, ApiError> {
        let url = fill(self.source.url.trim(), k);
        let at = format!("{}/{}/{}", k.z, k.x, k.y);
        let bad = |why: String| {
            ApiError::new(
                StatusCode::BAD_GATEWAY,
                format!("tile {at}: the tile source {why}"),
            )
        };
        let err = |e: reqwest::Error| {
            if e.is_timeout() {
                ApiError::new(
                    StatusCode::GATEWAY_TIMEOUT,
                    format!(
                        "tile {at}: the tile source did not answer within {} s",
                        self.source.timeout_s
                    ),
                )
            } else {
                bad(format!("could not be reached ({})", root_cause(&e)))
            }
        };
        let mut resp = self.client.get(&url).send().await.map_err(err)?;
        if !resp.status().is_success() {
            return Err(bad(format!("answered {}", resp.status())));
        }
        let max = self.source.max_tile_kib * 1024;
        let too_big = || {
            bad(format!(
                "sent over {} KiB: refused",
                self.source.max_tile_kib
            ))
        };
        if resp.content_length().is_some_and(|n| n > max as u64) {
            return Err(too_big());
        }
        let mut data = Vec::new();
        while let Some(chunk) = resp.chunk().await.map_err(err)? {
            if data.len() + chunk.len() > max {
                return Err(too_big());
            }
            data.extend_from_slice(&chunk);
        }
        let content_type = sniff(&data)
            .ok_or_else(|| bad("sent something that is not a PNG, JPEG or WebP image".into()))?;
        Ok(Tile { content_type, data })
    }

    /// A place among the fetches for a browser's request, or a 503 when
    /// too many wait already.
    fn admit(&self) -> Result<Place, ApiError> {
        let before = self.admitted.fetch_add(1, Ordering::AcqRel);
        let place = Place(self.admitted.clone());
        if before >= self.source.concurrent_fetches + FETCH_QUEUE {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!("{before} tiles are being fetched or waiting: try again shortly"),
            )
            .retry_after(1));
        }
        Ok(place)
    }
}

fn root_cause(e: &(dyn std::error::Error + 'static)) -> String {
    let mut cur = e;
    while let Some(next) = cur.source() {
        cur = next;
    }
    cur.to_string()
}

/// A cached tile.
pub fn cached(db: &Connection, source: &str, k: TileKey) -> rusqlite::Result<Option<Tile>> {
    db.query_row(
        "SELECT content_type, data FROM tiles WHERE source = ?1 AND z = ?2 AND x = ?3 AND y = ?4",
        params![source, k.z, k.x, k.y],
        |r| {
            let ct: String = r.get(0)?;
            let data: Vec<u8> = r.get(1)?;
            Ok((ct, data))
        },
    )
    .optional()
    .map(|o| {
        o.map(|(ct, data)| Tile {
            // Only what sniff() or the orthophoto encoder wrote is stored.
            content_type: sniff(&data).unwrap_or(match ct.as_str() {
                "image/jpeg" => "image/jpeg",
                "image/webp" => "image/webp",
                _ => "image/png",
            }),
            data,
        })
    })
}

pub fn is_cached(db: &Connection, source: &str, k: TileKey) -> rusqlite::Result<bool> {
    db.query_row(
        "SELECT 1 FROM tiles WHERE source = ?1 AND z = ?2 AND x = ?3 AND y = ?4",
        params![source, k.z, k.x, k.y],
        |_| Ok(()),
    )
    .optional()
    .map(|o| o.is_some())
}

pub fn put(db: &Connection, source: &str, k: TileKey, t: &Tile) -> rusqlite::Result<()> {
    db.execute(
        "INSERT OR REPLACE INTO tiles (source, z, x, y, content_type, data, fetched_at)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
        params![
            source,
            k.z,
            k.x,
            k.y,
            t.content_type,
            t.data,
            crate::store::now()
        ],
    )?;
    Ok(())
}

pub fn count(db: &Connection, source: &str) -> rusqlite::Result<i64> {
    db.query_row(
        "SELECT COUNT(*) FROM tiles WHERE source = ?1",
        params![source],
        |r| r.get(0),
    )
}

/// A tile from the cache, else from the source (then kept).
pub(crate) async fn get_or_fetch(
    img: &Imagery,
    up: &Upstream,
    k: TileKey,
) -> Result<Tile, ApiError> {
    let hit = cached(&img.db(), &up.key, k).map_err(ApiError::internal)?;
    if let Some(t) = hit {
        return Ok(t);
    }
    let _place = up.admit()?;
    let _permit = up
        .permits
        .acquire()
        .await
        .map_err(|_| ApiError::internal("the fetch permits are closed"))?;
    // Another request may have fetched it while this one waited.
    let hit = cached(&img.db(), &up.key, k).map_err(ApiError::internal)?;
    if let Some(t) = hit {
        return Ok(t);
    }
    let t = up.fetch(k).await?;
    put(&img.db(), &up.key, k, &t).map_err(ApiError::internal)?;
    Ok(t)
}

// ---- the grid ----

/// A latitude/longitude box.
#[derive(Debug, Clone, Copy)]
pub struct BBox {
    pub south: f64,
    pub west: f64,
    pub north: f64,
    pub east: f64,
}

/// Web mercator's latitude limit (the square world).
pub const MAX_LAT: f64 = 85.051_128_779_806_59;

impl BBox {
    pub fn empty() -> Self {
        Self {
            south: f64::INFINITY,
            west: f64::INFINITY,
            north: f64::NEG_INFINITY,
            east: f64::NEG_INFINITY,
        }
    }

    pub fn add(&mut self, lat: f64, lon: f64) {
        self.south = self.south.min(lat);
        self.north = self.north.max(lat);
        self.west = self.west.min(lon);
        self.east = self.east.max(lon);
    }

    pub fn is_valid(&self) -> bool {
        self.south <= self.north && self.west <= self.east
    }
}

/// Fractional tile coordinates of a point at zoom `z`.
pub fn to_tile(lat: f64, lon: f64, z: u8) -> (f64, f64) {
    let n = f64::from(1u32 << z);
    let lat = lat.clamp(-MAX_LAT, MAX_LAT).to_radians();
    let x = (lon + 180.0) / 360.0 * n;
    let y = (1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / std::f64::consts::PI) / 2.0 * n;
    (x, y)
}

/// Latitude and longitude of fractional tile coordinates at zoom `z`.
pub fn from_tile(x: f64, y: f64, z: u8) -> (f64, f64) {
    let n = f64::from(1u32 << z);
    let lon = x / n * 360.0 - 180.0;
    let lat = (std::f64::consts::PI * (1.0 - 2.0 * y / n))
        .sinh()
        .atan()
        .to_degrees();
    (lat, lon)
}

/// The tiles covering a box at zoom `z`: x and y ranges, inclusive.
pub fn tile_range(b: &BBox, z: u8) -> ((u32, u32), (u32, u32)) {
    let last = (1u32 << z) - 1;
    let (x0, y0) = to_tile(b.north, b.west, z);
    let (x1, y1) = to_tile(b.south, b.east, z);
    let c = |v: f64| (v.floor().max(0.0) as u32).min(last);
    ((c(x0), c(x1)), (c(y0), c(y1)))
}

/// What a cache job fetches.
#[derive(Debug, Clone)]
pub struct JobPlan {
    pub min_zoom: u8,
    pub max_zoom: u8,
    pub keys: Vec<TileKey>,
}

/// A screen's worth of tiles (a 1920x1080 map is 7.5x4.2 tiles): what a
/// map centred on the plant shows at any zoom, beyond the plant itself.
const SCREEN_TILES: (u32, u32) = (8, 5);

/// The tiles of a zoom that a job fetches: the box, and a screen about
/// its centre.
fn job_range(b: &BBox, z: u8) -> ((u32, u32), (u32, u32)) {
    let ((x0, x1), (y0, y1)) = tile_range(b, z);
    let last = (1u32 << z) - 1;
    let (cx, cy) = to_tile((b.south + b.north) / 2.0, (b.west + b.east) / 2.0, z);
    let (hx, hy) = (
        f64::from(SCREEN_TILES.0) / 2.0,
        f64::from(SCREEN_TILES.1) / 2.0,
    );
    let c = |v: f64| (v.floor().max(0.0) as u32).min(last);
    (
        (x0.min(c(cx - hx)), x1.max(c(cx + hx))),
        (y0.min(c(cy - hy)), y1.max(c(cy + hy))),
    )
}

fn tiles_at(b: &BBox, z: u8) -> usize {
    let ((x0, x1), (y0, y1)) = job_range(b, z);
    (x1 - x0 + 1) as usize * (y1 - y0 + 1) as usize
}

/// The tiles that matter for a box: at every zoom from three wider than
/// the one that shows the whole box on a screen (to find the plant from
/// its surroundings) to `top` (to see the panels), the box and a screen
/// about it; `top` is lowered until the count is within `limit`.
pub fn plan_job(b: &BBox, min_zoom: u8, top: u8, limit: usize) -> Result<JobPlan, String> {
    let fit = (0..=top)
        .rev()
        .find(|&z| {
            let ((x0, x1), (y0, y1)) = tile_range(b, z);
            x1 - x0 < SCREEN_TILES.0 - 3 && y1 - y0 < SCREEN_TILES.1 - 2
        })
        .unwrap_or(0);
    let lo = fit.saturating_sub(3).max(min_zoom).min(top);
    let mut hi = top;
    let total = |hi: u8| (lo..=hi).map(|z| tiles_at(b, z)).sum::<usize>();
    while hi > lo && total(hi) > limit {
        hi -= 1;
    }
    if total(hi) > limit {
        return Err(format!(
            "the plant's area needs {} tiles at zoom {lo} alone, over the {limit} a job fetches",
            total(hi)
        ));
    }
    let mut keys = Vec::with_capacity(total(hi));
    for z in lo..=hi {
        let ((x0, x1), (y0, y1)) = job_range(b, z);
        for x in x0..=x1 {
            for y in y0..=y1 {
                keys.push(TileKey { z, x, y });
            }
        }
    }
    Ok(JobPlan {
        min_zoom: lo,
        max_zoom: hi,
        keys,
    })
}

// ---- cache jobs ----

#[derive(Default)]
struct Progress {
    done: AtomicUsize,
    fetched: AtomicUsize,
    already: AtomicUsize,
    failed: AtomicUsize,
    finished: AtomicBool,
    last_error: Mutex<Option<String>>,
}

/// A cache job: what it was asked and how far it got.
pub(crate) struct JobHandle {
    id: u64,
    plant_id: i64,
    min_zoom: u8,
    max_zoom: u8,
    total: usize,
    started_at: i64,
    progress: Arc<Progress>,
}

/// Where a cache job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    Running,
    /// Every tile is in the cache.
    Done,
    /// No tile could be fetched.
    Failed,
    /// Some tiles could not be fetched (`last_error` says why).
    Partial,
}

/// A cache job's progress, as `/api/imagery/cache/{job}` answers it.
#[derive(Debug, Clone, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CacheJob {
    pub id: u64,
    pub plant_id: i64,
    pub state: JobState,
    pub min_zoom: u8,
    pub max_zoom: u8,
    /// Tiles to have.
    pub total: usize,
    /// Tiles dealt with so far: fetched, already cached or failed.
    pub done: usize,
    pub fetched: usize,
    pub already_cached: usize,
    pub failed: usize,
    pub last_error: Option<String>,
    pub started_at: i64,
}

impl JobHandle {
    pub fn progress(&self) -> CacheJob {
        let p = &self.progress;
        let finished = p.finished.load(Ordering::Acquire);
        let failed = p.failed.load(Ordering::Acquire);
        let state = match (finished, failed) {
            (false, _) => JobState::Running,
            (true, 0) => JobState::Done,
            (true, f) if f == self.total => JobState::Failed,
            (true, _) => JobState::Partial,
        };
        CacheJob {
            id: self.id,
            plant_id: self.plant_id,
            state,
            min_zoom: self.min_zoom,
            max_zoom: self.max_zoom,
            total: self.total,
            done: p.done.load(Ordering::Acquire),
            fetched: p.fetched.load(Ordering::Acquire),
            already_cached: p.already.load(Ordering::Acquire),
            failed,
            last_error: p
                .last_error
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone(),
            started_at: self.started_at,
        }
    }
}

/// Starts fetching a plan's tiles in the background; its progress.
pub(crate) fn start_job(
    img: Arc<Imagery>,
    up: Upstream,
    plant_id: i64,
    plan: JobPlan,
) -> Result<CacheJob, ApiError> {
    let progress = Arc::new(Progress::default());
    let mut jobs = img.jobs.lock().unwrap_or_else(|p| p.into_inner());
    let running = jobs
        .values()
        .filter(|j| !j.progress.finished.load(Ordering::Acquire))
        .count();
    if running >= JOBS_AT_ONCE {
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("{running} cache jobs are running: try again when one is done"),
        )
        .retry_after(10));
    }
    // The last 64 jobs are kept to be asked about.
    while jobs.len() >= 64 {
        let Some(oldest) = jobs
            .iter()
            .find(|(_, j)| j.progress.finished.load(Ordering::Acquire))
            .map(|(k, _)| *k)
        else {
            break;
        };
        jobs.remove(&oldest);
    }
    let id = jobs.keys().next_back().map_or(1, |k| k + 1);
    let handle = JobHandle {
        id,
        plant_id,
        min_zoom: plan.min_zoom,
        max_zoom: plan.max_zoom,
        total: plan.keys.len(),
        started_at: crate::store::now(),
        progress: progress.clone(),
    };
    let answer = handle.progress();
    jobs.insert(id, handle);
    drop(jobs);
    let queue = Arc::new(Mutex::new(VecDeque::from(plan.keys)));
    let workers = Arc::new(AtomicUsize::new(JOB_WORKERS));
    for _ in 0..JOB_WORKERS {
        let (img, up, queue, progress, workers) = (
            img.clone(),
            up.clone(),
            queue.clone(),
            progress.clone(),
            workers.clone(),
        );
        tokio::spawn(async move {
            loop {
                let next = queue.lock().unwrap_or_else(|p| p.into_inner()).pop_front();
                let Some(k) = next else { break };
                job_tile(&img, &up, k, &progress).await;
                progress.done.fetch_add(1, Ordering::AcqRel);
            }
            if workers.fetch_sub(1, Ordering::AcqRel) == 1 {
                progress.finished.store(true, Ordering::Release);
            }
        });
    }
    Ok(answer)
}

async fn job_tile(img: &Imagery, up: &Upstream, k: TileKey, p: &Progress) {
    let fail = |e: String| {
        p.failed.fetch_add(1, Ordering::AcqRel);
        *p.last_error.lock().unwrap_or_else(|e| e.into_inner()) = Some(e);
    };
    let known = is_cached(&img.db(), &up.key, k);
    match known {
        Ok(true) => {
            p.already.fetch_add(1, Ordering::AcqRel);
            return;
        }
        Ok(false) => {}
        Err(e) => return fail(format!("the cache: {e}")),
    }
    let Ok(_permit) = up.permits.acquire().await else {
        return fail("the fetch permits are closed".into());
    };
    match up.fetch(k).await {
        Ok(t) => {
            let stored = put(&img.db(), &up.key, k, &t);
            match stored {
                Ok(()) => {
                    p.fetched.fetch_add(1, Ordering::AcqRel);
                }
                Err(e) => fail(format!("the cache: {e}")),
            }
        }
        Err(e) => fail(e.error),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tile_coordinates_round_trip_and_match_the_known_grid() {
        // Zoom 1: four tiles, (0, 0) is the north-west quarter.
        let (x, y) = to_tile(45.0, -90.0, 1);
        assert!(x > 0.0 && x < 1.0 && y > 0.0 && y < 1.0);
        let (x, y) = to_tile(45.5, 9.2, 17);
        let (lat, lon) = from_tile(x, y, 17);
        assert!((lat - 45.5).abs() < 1e-9 && (lon - 9.2).abs() < 1e-9);
        // The OSM wiki's example: zoom 10 around Munich... (11.58, 48.14).
        let (x, y) = to_tile(48.1372, 11.5756, 10);
        assert_eq!((x as u32, y as u32), (544, 355));
    }

    #[test]
    fn a_job_plan_stays_within_its_limit() {
        let mut b = BBox::empty();
        b.add(45.5, 9.2);
        b.add(45.502, 9.203);
        let p = plan_job(&b, 0, 20, 6000).unwrap();
        assert!(p.keys.len() <= 6000);
        assert!(p.max_zoom >= 18, "{p:?}");
        let small = plan_job(&b, 0, 20, 200).unwrap();
        assert!(small.keys.len() <= 200 && small.max_zoom < p.max_zoom);
        // Not even one zoom fits: refused, not cut.
        assert!(plan_job(&b, 0, 20, 10).is_err());
        // Every tile of the box is in the plan at every zoom.
        for z in p.min_zoom..=p.max_zoom {
            let ((x0, x1), (y0, y1)) = tile_range(&b, z);
            for (x, y) in [(x0, y0), (x1, y1)] {
                assert!(p.keys.contains(&TileKey { z, x, y }));
            }
        }
    }

    #[test]
    fn a_template_must_name_its_host() {
        let src = |url: &str| TileSource {
            url: url.into(),
            attribution: "test".into(),
            min_zoom: 0,
            max_zoom: 19,
            max_tile_kib: 1024,
            timeout_s: 10.0,
            concurrent_fetches: 4,
        };
        assert!(src("https://tiles.example.org/{z}/{x}/{y}.png")
            .validate()
            .is_ok());
        assert!(src("https://{z}.example.org/{x}/{y}.png")
            .validate()
            .is_err());
        assert!(src("https://u@example.org/{z}/{x}/{y}").validate().is_err());
        assert!(src("ftp://example.org/{z}/{x}/{y}").validate().is_err());
        assert!(src("https://example.org/{z}/{x}").validate().is_err());
        // WMTS RESTful, the Web Mercator matrix set under WMTS's names.
        let wmts = "https://wmts.example.org/ortho/default/GoogleMapsCompatible/{TileMatrix}/{TileRow}/{TileCol}.jpeg";
        assert!(src(wmts).validate().is_ok());
        assert_eq!(
            fill(
                wmts,
                TileKey {
                    z: 17,
                    x: 68955,
                    y: 46419
                }
            ),
            "https://wmts.example.org/ortho/default/GoogleMapsCompatible/17/46419/68955.jpeg"
        );
        let e = src("https://wmts.example.org/{TileMatrix}/{TileRow}.png")
            .validate()
            .unwrap_err();
        assert!(e.contains("{TileCol}") && e.contains("WMTS"), "{e}");
    }
}
