//! Map imagery against real parts: a tile server on loopback (a small axum
//! server made here, serving PNGs it draws), the ground station on a real
//! SQLite file fetching through it, then that tile server stopped and the
//! cached tiles still served; hostile tile paths, hostile upstreams (huge
//! tiles, lies about size, redirects, slowness, not images, down) and a
//! flood of requests; orthophoto GeoTIFFs written here, imported, and their
//! tiles checked pixel by pixel where the photo says they are.

mod common;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use common::bearer_token;
use reqwest::Client;
use rowpilot_gcs::imagery::{StationFile, TileSource};
use rowpilot_gcs::store::Store;
use serde_json::{json, Value};

// ---- the tile server ----

#[derive(Default)]
struct Counters {
    requests: AtomicUsize,
    in_flight: AtomicUsize,
    max_in_flight: AtomicUsize,
}

/// A PNG tile whose colour encodes its z/x/y.
fn png_for(z: u32, x: u32, y: u32) -> Vec<u8> {
    let img = image::RgbaImage::from_pixel(
        256,
        256,
        image::Rgba([(z * 10) as u8, (x % 251) as u8, (y % 251) as u8, 255]),
    );
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn parse(y: &str) -> u32 {
    y.trim_end_matches(".png").parse().unwrap()
}

async fn tile(
    State(c): State<Arc<Counters>>,
    Path((z, x, y)): Path<(u32, u32, String)>,
) -> Response {
    c.requests.fetch_add(1, Ordering::SeqCst);
    let now = c.in_flight.fetch_add(1, Ordering::SeqCst) + 1;
    c.max_in_flight.fetch_max(now, Ordering::SeqCst);
    // Slow enough that a flood piles up behind the fetch limit.
    tokio::time::sleep(Duration::from_millis(20)).await;
    c.in_flight.fetch_sub(1, Ordering::SeqCst);
    (
        [(header::CONTENT_TYPE, "image/png")],
        png_for(z, x, parse(&y)),
    )
        .into_response()
}

async fn slow_tile(State(c): State<Arc<Counters>>) -> Response {
    c.requests.fetch_add(1, Ordering::SeqCst);
    let now = c.in_flight.fetch_add(1, Ordering::SeqCst) + 1;
    c.max_in_flight.fetch_max(now, Ordering::SeqCst);
    tokio::time::sleep(Duration::from_millis(250)).await;
    c.in_flight.fetch_sub(1, Ordering::SeqCst);
    ([(header::CONTENT_TYPE, "image/png")], png_for(1, 0, 0)).into_response()
}

/// Three MiB that start like a PNG, with their length announced.
async fn huge() -> Response {
    let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
    b.resize(3 << 20, 0);
    ([(header::CONTENT_TYPE, "image/png")], b).into_response()
}

/// Three MiB sent chunked: no length announced, so only counting stops it.
async fn huge_chunked() -> Response {
    let chunks = (0..48).map(|i| {
        let mut c = vec![0u8; 64 * 1024];
        if i == 0 {
            c[..8].copy_from_slice(b"\x89PNG\r\n\x1a\n");
        }
        Ok::<_, std::io::Error>(c)
    });
    Response::builder()
        .header(header::CONTENT_TYPE, "image/png")
        .body(Body::from_stream(futures_util::stream::iter(chunks)))
        .unwrap()
}

struct TileServer {
    base: String,
    counters: Arc<Counters>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<()>,
}

impl TileServer {
    async fn start() -> Self {
        let counters = Arc::new(Counters::default());
        let app = Router::new()
            .route("/tiles/{z}/{x}/{y}", get(tile))
            .route("/slow/{z}/{x}/{y}", get(slow_tile))
            .route("/huge/{z}/{x}/{y}", get(huge))
            .route("/chunked/{z}/{x}/{y}", get(huge_chunked))
            .route(
                "/text/{z}/{x}/{y}",
                get(|| async { "<html>not a tile</html>" }),
            )
            .route(
                "/redirect/{z}/{x}/{y}",
                get(|| async {
                    (
                        StatusCode::FOUND,
                        [(header::LOCATION, "http://198.51.100.1/evil.png")],
                    )
                }),
            )
            .route(
                "/sleep/{z}/{x}/{y}",
                get(|| async {
                    tokio::time::sleep(Duration::from_secs(20)).await;
                    "late"
                }),
            )
            .with_state(counters.clone());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            axum::serve(listener, app)
                .with_graceful_shutdown(async {
                    let _ = rx.await;
                })
                .await
                .unwrap();
        });
        Self {
            base,
            counters,
            stop: Some(tx),
            task,
        }
    }

    /// Stops it: its port closed, its connections too.
    async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(10), self.task)
            .await
            .expect("the tile server stops")
            .unwrap();
    }

    fn requests(&self) -> usize {
        self.counters.requests.load(Ordering::SeqCst)
    }
}

fn source(url: String) -> TileSource {
    TileSource {
        url,
        attribution: "Test tiles (loopback)".into(),
        min_zoom: 0,
        max_zoom: 19,
        max_tile_kib: 1024,
        timeout_s: 10.0,
        concurrent_fetches: 4,
    }
}

// ---- the ground station ----

struct Gcs {
    base: String,
    http: Client,
    op: String,
    viewer: String,
    _dir: tempfile::TempDir,
}

impl Gcs {
    async fn start(imagery: Option<TileSource>) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("gcs.db");
        {
            let mut s = Store::open(&db).unwrap();
            let hash = rowpilot_gcs::auth::hash_password("secret-password");
            s.add_user("olga", "operator", &hash).unwrap();
            s.add_user("vic", "viewer", &hash).unwrap();
        }
        let station = StationFile {
            imagery,
            ..Default::default()
        };
        let r = rowpilot_gcs::start_station(
            rowpilot_gcs::Config {
                db,
                listen: "127.0.0.1:0".parse().unwrap(),
                web: None,
                zenoh: None,
            },
            rowpilot_gcs::Limits::default(),
            station,
        )
        .await
        .unwrap();
        let base = format!("http://{}", r.addr);
        let http = Client::new();
        let op = bearer_token(&http, &base, "olga", "secret-password").await;
        let viewer = bearer_token(&http, &base, "vic", "secret-password").await;
        Self {
            base,
            http,
            op,
            viewer,
            _dir: dir,
        }
    }

    async fn get(&self, path: &str, token: &str) -> reqwest::Response {
        self.http
            .get(format!("{}{path}", self.base))
            .bearer_auth(token)
            .timeout(Duration::from_secs(60))
            .send()
            .await
            .unwrap()
    }

    async fn get_json(&self, path: &str) -> (StatusCode, Value) {
        let r = self.get(path, &self.op).await;
        let s = r.status();
        (s, r.json().await.unwrap())
    }

    async fn post(&self, path: &str, token: &str, ct: &str, body: Vec<u8>) -> (StatusCode, Value) {
        let r = self
            .http
            .post(format!("{}{path}", self.base))
            .bearer_auth(token)
            .header("content-type", ct)
            .body(body)
            .timeout(Duration::from_secs(120))
            .send()
            .await
            .unwrap();
        let s = r.status();
        let t = r.text().await.unwrap();
        (
            s,
            serde_json::from_str(&t).unwrap_or_else(|_| panic!("{path}: not JSON: {t}")),
        )
    }

    /// Imports a four-row plant near (45.5, 9.2) from GeoJSON; its id.
    async fn plant(&self) -> i64 {
        let (lat0, lon0) = (45.5, 9.2);
        let (dlat, dlon) = (50.0 / 111_132.0, 5.0 / 78_030.0);
        let fc = json!({
            "type": "FeatureCollection",
            "features": (0..4).map(|i| json!({
                "type": "Feature",
                "properties": {"id": format!("R{}", i + 1), "width_m": 2.0},
                "geometry": {"type": "LineString", "coordinates": [
                    [lon0 + f64::from(i) * dlon, lat0],
                    [lon0 + f64::from(i) * dlon, lat0 + dlat]]},
            })).collect::<Vec<_>>(),
        });
        let (s, v) = self
            .post(
                "/api/plants/import?name=Imagery",
                &self.op,
                "application/geo+json",
                fc.to_string().into_bytes(),
            )
            .await;
        assert_eq!(s, StatusCode::CREATED, "{v}");
        v["version"]["plant_id"].as_i64().unwrap()
    }

    async fn health(&self) -> bool {
        self.http
            .get(format!("{}/api/health", self.base))
            .timeout(Duration::from_secs(10))
            .send()
            .await
            .is_ok_and(|r| r.status() == StatusCode::OK)
    }
}

fn tile_y(lat: f64, z: u8) -> u32 {
    rowpilot_gcs::imagery::tiles::to_tile(lat, 9.2, z).1 as u32
}

fn tile_x(lon: f64, z: u8) -> u32 {
    rowpilot_gcs::imagery::tiles::to_tile(45.5, lon, z).0 as u32
}

#[tokio::test(flavor = "multi_thread")]
async fn a_cached_plant_is_served_with_the_tile_server_stopped() {
    let ts = TileServer::start().await;
    let gcs = Gcs::start(Some(source(format!(
        "{}/tiles/{{z}}/{{x}}/{{y}}.png",
        ts.base
    ))))
    .await;
    let plant = gcs.plant().await;

    let (s, info) = gcs.get_json("/api/imagery").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(info["source"]["attribution"], "Test tiles (loopback)");
    assert_eq!(info["source"]["tiles"], "/api/imagery/tiles/{z}/{x}/{y}");
    assert_eq!(info["cached_tiles"], 0);

    // One tile through the server: the source's very bytes, fetched once.
    let (z, x, y) = (17u8, tile_x(9.2, 17), tile_y(45.5, 17));
    let path = format!("/api/imagery/tiles/{z}/{x}/{y}");
    let r = gcs.get(&path, &gcs.viewer).await;
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(r.headers()["content-type"], "image/png");
    assert_eq!(r.bytes().await.unwrap().to_vec(), png_for(z.into(), x, y));
    let before = ts.requests();
    assert_eq!(before, 1);
    assert_eq!(gcs.get(&path, &gcs.viewer).await.status(), StatusCode::OK);
    assert_eq!(ts.requests(), before, "a cached tile is not fetched again");

    // Cache this plant: a job, polled to its end.
    let (s, job) = gcs
        .post(
            "/api/imagery/cache",
            &gcs.op,
            "application/json",
            json!({"plant_id": plant}).to_string().into_bytes(),
        )
        .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{job}");
    let id = job["id"].as_u64().unwrap();
    let total = job["total"].as_u64().unwrap();
    assert!(total > 20, "{job}");
    let mut last = job.clone();
    for _ in 0..600 {
        let (s, j) = gcs.get_json(&format!("/api/imagery/cache/{id}")).await;
        assert_eq!(s, StatusCode::OK);
        assert!(j["done"].as_u64().unwrap() >= last["done"].as_u64().unwrap());
        last = j;
        if last["state"] != "running" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(last["state"], "done", "{last}");
    assert_eq!(last["done"], total);
    assert_eq!(last["failed"], 0);
    // The tile viewed first was not fetched again.
    assert_eq!(last["already_cached"], 1, "{last}");
    assert_eq!(last["fetched"].as_u64().unwrap(), total - 1);
    let (lo, hi) = (
        last["min_zoom"].as_u64().unwrap() as u8,
        last["max_zoom"].as_u64().unwrap() as u8,
    );
    assert!(lo < 17 && hi == 19, "{last}");
    let (_, info) = gcs.get_json("/api/imagery").await;
    assert_eq!(info["cached_tiles"].as_u64().unwrap(), total);

    // The network to the tile server cut.
    ts.stop().await;
    // Every zoom of the plant's area, from the cache: the plant's corners
    // and its middle.
    for z in lo..=hi {
        for (lat, lon) in [
            (45.5, 9.2),
            (45.5 + 50.0 / 111_132.0, 9.2 + 15.0 / 78_030.0),
        ] {
            let (x, y) = (tile_x(lon, z), tile_y(lat, z));
            let r = gcs
                .get(&format!("/api/imagery/tiles/{z}/{x}/{y}"), &gcs.viewer)
                .await;
            assert_eq!(r.status(), StatusCode::OK, "{z}/{x}/{y} offline");
            assert_eq!(r.bytes().await.unwrap().to_vec(), png_for(z.into(), x, y));
        }
    }
    // Far away: not cached, and the source is gone: a clear 502, or with
    // ?fallback=blank a transparent tile saying why.
    let r = gcs.get("/api/imagery/tiles/10/1/1", &gcs.viewer).await;
    assert_eq!(r.status(), StatusCode::BAD_GATEWAY);
    let e: Value = r.json().await.unwrap();
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .contains("could not be reached"),
        "{e}"
    );
    let r = gcs
        .get("/api/imagery/tiles/10/1/1?fallback=blank", &gcs.viewer)
        .await;
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(r.headers()["cache-control"], "no-store");
    assert!(r.headers()["x-tile-missing"]
        .to_str()
        .unwrap()
        .contains("could not be reached"));
    let blank = image::load_from_memory(&r.bytes().await.unwrap()).unwrap();
    assert_eq!(blank.to_rgba8().get_pixel(100, 100).0[3], 0);
}

#[tokio::test(flavor = "multi_thread")]
async fn hostile_tile_paths_and_requests_are_refused_clearly() {
    let ts = TileServer::start().await;
    let gcs = Gcs::start(Some(source(format!(
        "{}/tiles/{{z}}/{{x}}/{{y}}.png",
        ts.base
    ))))
    .await;
    for (path, status, field) in [
        ("/api/imagery/tiles/40/0/0", StatusCode::NOT_FOUND, "z"),
        ("/api/imagery/tiles/20/0/0", StatusCode::NOT_FOUND, "z"),
        ("/api/imagery/tiles/3/8/0", StatusCode::BAD_REQUEST, "x"),
        ("/api/imagery/tiles/3/0/8", StatusCode::BAD_REQUEST, "y"),
        ("/api/imagery/tiles/3/-1/0", StatusCode::BAD_REQUEST, "x"),
        (
            "/api/imagery/tiles/99999999999999999999/0/0",
            StatusCode::BAD_REQUEST,
            "z",
        ),
        ("/api/imagery/tiles/a/b/c", StatusCode::BAD_REQUEST, "z"),
        ("/api/imagery/tiles/3/1.5/0", StatusCode::BAD_REQUEST, "x"),
        (
            "/api/imagery/tiles/3/0/1%20OR%201",
            StatusCode::BAD_REQUEST,
            "y",
        ),
        ("/api/imagery/cache/x", StatusCode::BAD_REQUEST, "job"),
        ("/api/imagery/cache/77", StatusCode::NOT_FOUND, ""),
        (
            "/api/imagery/orthophotos/1/tiles/0/0/0",
            StatusCode::NOT_FOUND,
            "",
        ),
    ] {
        let r = gcs.get(path, &gcs.viewer).await;
        assert_eq!(r.status(), status, "{path}");
        let e: Value = r.json().await.unwrap();
        assert!(e["error"].is_string(), "{path}: {e}");
        if !field.is_empty() {
            assert_eq!(e["field"], field, "{path}: {e}");
        }
    }
    assert_eq!(ts.requests(), 0, "no hostile path reached the source");
    // Unauthenticated.
    let r = gcs
        .http
        .get(format!("{}/api/imagery/tiles/0/0/0", gcs.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    // Cache jobs: a viewer, a missing plant, a bad margin, a text body,
    // from another site.
    let plant = gcs.plant().await;
    let cache = |token: String, body: Value| {
        let gcs = &gcs;
        async move {
            gcs.post(
                "/api/imagery/cache",
                &token,
                "application/json",
                body.to_string().into_bytes(),
            )
            .await
        }
    };
    let (s, _) = cache(gcs.viewer.clone(), json!({"plant_id": plant})).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _) = cache(gcs.op.clone(), json!({"plant_id": 999})).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, e) = cache(gcs.op.clone(), json!({"plant_id": plant, "margin_m": -1})).await;
    assert_eq!(
        (s, e["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("margin_m"))
    );
    let (s, _) = cache(gcs.op.clone(), json!({"plant_id": plant, "zoom": 30})).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    let (s, _) = gcs
        .post(
            "/api/imagery/cache",
            &gcs.op,
            "text/plain",
            json!({"plant_id": plant}).to_string().into_bytes(),
        )
        .await;
    assert_eq!(s, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let r = gcs
        .http
        .post(format!("{}/api/imagery/cache", gcs.base))
        .bearer_auth(&gcs.op)
        .header("origin", "http://evil.example")
        .header("content-type", "application/json")
        .body(json!({"plant_id": plant}).to_string())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    assert_eq!(ts.requests(), 0);

    // No tile source configured: tiles 404, caching 409, the summary says
    // so.
    let bare = Gcs::start(None).await;
    let (s, info) = bare.get_json("/api/imagery").await;
    assert_eq!(s, StatusCode::OK);
    assert!(info["source"].is_null());
    let r = bare.get("/api/imagery/tiles/0/0/0", &bare.viewer).await;
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    let plant = bare.plant().await;
    let (s, _) = bare
        .post(
            "/api/imagery/cache",
            &bare.op,
            "application/json",
            json!({"plant_id": plant}).to_string().into_bytes(),
        )
        .await;
    assert_eq!(s, StatusCode::CONFLICT);
    ts.stop().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn hostile_upstreams_are_refused_and_nothing_bad_is_cached() {
    let ts = TileServer::start().await;
    // A port nothing listens on: below the ephemeral range, so no server
    // another test binds to port 0 can be given it (a port found free and
    // released can be, and then answers).
    let dead = 1;
    for (route, status, says) in [
        ("huge", StatusCode::BAD_GATEWAY, "over 1024 KiB"),
        ("chunked", StatusCode::BAD_GATEWAY, "over 1024 KiB"),
        ("text", StatusCode::BAD_GATEWAY, "not a PNG"),
        ("redirect", StatusCode::BAD_GATEWAY, "answered 302"),
        ("sleep", StatusCode::GATEWAY_TIMEOUT, "within 1 s"),
        ("dead", StatusCode::BAD_GATEWAY, "could not be reached"),
    ] {
        let base = if route == "dead" {
            format!("http://127.0.0.1:{dead}/tiles")
        } else {
            format!("{}/{route}", ts.base)
        };
        let mut src = source(format!("{base}/{{z}}/{{x}}/{{y}}"));
        src.timeout_s = 1.0;
        let gcs = Gcs::start(Some(src)).await;
        for _ in 0..2 {
            let r = gcs.get("/api/imagery/tiles/2/1/1", &gcs.viewer).await;
            assert_eq!(r.status(), status, "{route}");
            let e: Value = r.json().await.unwrap();
            assert!(e["error"].as_str().unwrap().contains(says), "{route}: {e}");
        }
        let (_, info) = gcs.get_json("/api/imagery").await;
        assert_eq!(info["cached_tiles"], 0, "{route}: nothing cached");
        assert!(gcs.health().await);
    }
    // Not stopped gracefully: its /sleep handlers would hold it 20 s.
    drop(ts);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_tile_requests_keeps_the_source_within_its_limit() {
    let ts = TileServer::start().await;
    let mut src = source(format!("{}/slow/{{z}}/{{x}}/{{y}}", ts.base));
    src.concurrent_fetches = 2;
    let gcs = Arc::new(Gcs::start(Some(src)).await);
    // 120 different tiles at once (under the per-client connection cap):
    // 2 fetched at a time, 96 more wait, the rest are told to retry.
    let mut tasks = Vec::new();
    for i in 0..120u32 {
        let gcs = gcs.clone();
        tasks.push(tokio::spawn(async move {
            let r = gcs
                .get(&format!("/api/imagery/tiles/12/{i}/7"), &gcs.viewer)
                .await;
            (r.status(), r.headers().get("retry-after").cloned())
        }));
    }
    // Everyone else is still answered meanwhile.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(gcs.health().await);
    let (s, _) = gcs.get_json("/api/plants").await;
    assert_eq!(s, StatusCode::OK);
    let mut ok = 0;
    let mut busy = 0;
    for t in tasks {
        match t.await.unwrap() {
            (StatusCode::OK, _) => ok += 1,
            (StatusCode::SERVICE_UNAVAILABLE, Some(_)) => busy += 1,
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(ok + busy, 120);
    assert!(busy >= 1 && ok >= 98, "ok {ok}, busy {busy}");
    assert!(
        ts.counters.max_in_flight.load(Ordering::SeqCst) <= 2,
        "the source had {} fetches at once",
        ts.counters.max_in_flight.load(Ordering::SeqCst)
    );
    assert_eq!(ts.requests(), ok);
    ts.stop().await;
}

// ---- orthophotos ----

/// A GeoTIFF written here: `w` x `h` px RGB, the left half red and the
/// right half blue, georeferenced by `tie` (x, y of the top-left corner)
/// and `scale` (map units per pixel) in EPSG `epsg`.
fn geotiff(w: u32, h: u32, epsg: u16, tie: (f64, f64), scale: f64) -> Vec<u8> {
    use tiff::encoder::{colortype, TiffEncoder};
    use tiff::tags::Tag;
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    for _ in 0..h {
        for c in 0..w {
            data.extend_from_slice(if c < w / 2 {
                &[220, 20, 20]
            } else {
                &[20, 20, 220]
            });
        }
    }
    let geographic = epsg == 4326 || epsg == 4258;
    let keys: Vec<u16> = if geographic {
        vec![1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 1, 2048, 0, 1, epsg]
    } else {
        vec![1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, epsg]
    };
    let mut out = std::io::Cursor::new(Vec::new());
    let mut enc = TiffEncoder::new(&mut out).unwrap();
    let mut img = enc.new_image::<colortype::RGB8>(w, h).unwrap();
    img.encoder()
        .write_tag(Tag::ModelPixelScaleTag, &[scale, scale, 0.0][..])
        .unwrap();
    img.encoder()
        .write_tag(
            Tag::ModelTiepointTag,
            &[0.0, 0.0, 0.0, tie.0, tie.1, 0.0][..],
        )
        .unwrap();
    img.encoder()
        .write_tag(Tag::GeoKeyDirectoryTag, &keys[..])
        .unwrap();
    img.write_data(&data).unwrap();
    out.into_inner()
}

/// The colour the orthophoto's tiles show at a latitude and longitude.
async fn ortho_pixel(gcs: &Gcs, id: i64, z: u8, lat: f64, lon: f64) -> [u8; 4] {
    let (fx, fy) = rowpilot_gcs::imagery::tiles::to_tile(lat, lon, z);
    let (x, y) = (fx as u32, fy as u32);
    let r = gcs
        .get(
            &format!("/api/imagery/orthophotos/{id}/tiles/{z}/{x}/{y}"),
            &gcs.viewer,
        )
        .await;
    assert_eq!(r.status(), StatusCode::OK, "{z}/{x}/{y}");
    let img = image::load_from_memory(&r.bytes().await.unwrap())
        .unwrap()
        .to_rgba8();
    let px = ((fx - f64::from(x)) * 256.0) as u32;
    let py = ((fy - f64::from(y)) * 256.0) as u32;
    img.get_pixel(px.min(255), py.min(255)).0
}

fn is_red(p: [u8; 4]) -> bool {
    p[3] > 200 && p[0] > 180 && p[2] < 60
}

fn is_blue(p: [u8; 4]) -> bool {
    p[3] > 200 && p[2] > 180 && p[0] < 60
}

#[tokio::test(flavor = "multi_thread")]
async fn orthophotos_in_wgs84_and_utm_land_where_their_tags_say() {
    let gcs = Gcs::start(None).await;
    // UTM zone 32N about (45.5, 9.2): 400x300 px at 5 cm, 20 m x 15 m.
    let (e0, n0) = rowpilot_gcs::imagery::ortho::utm_forward(45.5, 9.2, 32);
    let tif = geotiff(400, 300, 32632, (e0, n0), 0.05);
    let (s, m) = gcs
        .post(
            "/api/imagery/orthophotos?name=Mapping%20flight",
            &gcs.op,
            "image/tiff",
            tif,
        )
        .await;
    assert_eq!(s, StatusCode::CREATED, "{m}");
    assert_eq!(m["crs"], "EPSG:32632");
    assert_eq!(m["name"], "Mapping flight");
    let id = m["id"].as_i64().unwrap();
    let (zmin, zmax) = (
        m["min_zoom"].as_u64().unwrap() as u8,
        m["max_zoom"].as_u64().unwrap() as u8,
    );
    // 5 cm per pixel at 45.5 N: zoom 21 (5.2 cm) is the nearest.
    assert_eq!(zmax, 21, "{m}");
    assert!(zmin < zmax);
    // The top-left corner is at (45.5, 9.2); bounds round it.
    let b = &m["bounds"];
    assert!((b["north"].as_f64().unwrap() - 45.5).abs() < 1e-6, "{m}");
    assert!((b["west"].as_f64().unwrap() - 9.2).abs() < 1e-6, "{m}");
    // Inside: 3 m east and 3 m south of the corner is red (left half), 17
    // m east is blue; at the deepest zoom and two wider.
    let (dlat, dlon) = (1.0 / 111_132.0, 1.0 / 78_030.0);
    for z in [zmax, zmin] {
        assert!(is_red(
            ortho_pixel(&gcs, id, z, 45.5 - 3.0 * dlat, 9.2 + 3.0 * dlon).await
        ));
        assert!(is_blue(
            ortho_pixel(&gcs, id, z, 45.5 - 3.0 * dlat, 9.2 + 17.0 * dlon).await
        ));
    }
    // Just outside the photo (1 m north of its top edge): transparent.
    let p = ortho_pixel(&gcs, id, zmax, 45.5 + 1.0 * dlat, 9.2 + 3.0 * dlon).await;
    assert_eq!(p[3], 0, "{p:?}");

    // EPSG:4326: the same place in degrees.
    let tif = geotiff(400, 300, 4326, (9.2, 45.5), 0.05 / 78_030.0);
    let (s, m) = gcs
        .post("/api/imagery/orthophotos", &gcs.op, "image/tiff", tif)
        .await;
    assert_eq!(s, StatusCode::CREATED, "{m}");
    assert_eq!(m["crs"], "EPSG:4326");
    let id2 = m["id"].as_i64().unwrap();
    let z = m["max_zoom"].as_u64().unwrap() as u8;
    assert!(is_red(
        ortho_pixel(&gcs, id2, z, 45.5 - 0.5 * dlat, 9.2 + 3.0 * dlon).await
    ));
    assert!(is_blue(
        ortho_pixel(&gcs, id2, z, 45.5 - 0.5 * dlat, 9.2 + 17.0 * dlon).await
    ));

    // Listed, newest first; deleted with its tiles.
    let (_, info) = gcs.get_json("/api/imagery").await;
    let ids: Vec<i64> = info["orthophotos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["id"].as_i64().unwrap())
        .collect();
    assert_eq!(ids, vec![id2, id]);
    let r = gcs
        .http
        .delete(format!("{}/api/imagery/orthophotos/{id}", gcs.base))
        .bearer_auth(&gcs.op)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let r = gcs
        .get(
            &format!("/api/imagery/orthophotos/{id}/tiles/{zmax}/0/0"),
            &gcs.viewer,
        )
        .await;
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
}

#[tokio::test(flavor = "multi_thread")]
async fn hostile_orthophotos_get_clear_errors() {
    let gcs = Gcs::start(None).await;
    let (e0, n0) = rowpilot_gcs::imagery::ortho::utm_forward(45.5, 9.2, 32);
    let good = geotiff(64, 64, 32632, (e0, n0), 0.05);
    let cases: Vec<(&str, &str, Vec<u8>, StatusCode, &str)> = vec![
        (
            "web mercator",
            "image/tiff",
            geotiff(64, 64, 3857, (1_024_000.0, 5_700_000.0), 0.05),
            StatusCode::UNPROCESSABLE_ENTITY,
            "EPSG:3857",
        ),
        (
            "ETRS89",
            "image/tiff",
            geotiff(64, 64, 4258, (9.2, 45.5), 1e-6),
            StatusCode::UNPROCESSABLE_ENTITY,
            "EPSG:4258",
        ),
        (
            "not a TIFF",
            "image/tiff",
            b"GIF89a this is not a tiff".to_vec(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "not a readable TIFF",
        ),
        (
            "a TIFF cut short",
            "image/tiff",
            good[..good.len() / 2].to_vec(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "",
        ),
        (
            "a plain TIFF",
            "image/tiff",
            {
                let mut out = std::io::Cursor::new(Vec::new());
                tiff::encoder::TiffEncoder::new(&mut out)
                    .unwrap()
                    .write_image::<tiff::encoder::colortype::Gray8>(8, 8, &[0u8; 64])
                    .unwrap();
                out.into_inner()
            },
            StatusCode::UNPROCESSABLE_ENTITY,
            "no GeoKeyDirectory",
        ),
        (
            "off the map",
            "image/tiff",
            geotiff(64, 64, 4326, (9.2, 89.9), 0.01),
            StatusCode::UNPROCESSABLE_ENTITY,
            "off the map",
        ),
        (
            "empty",
            "image/tiff",
            Vec::new(),
            StatusCode::BAD_REQUEST,
            "empty",
        ),
        (
            "sent as JSON",
            "application/json",
            good.clone(),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "image/tiff",
        ),
    ];
    for (what, ct, body, status, says) in cases {
        let (s, e) = gcs
            .post("/api/imagery/orthophotos", &gcs.op, ct, body)
            .await;
        assert_eq!(s, status, "{what}: {e}");
        assert!(e["error"].as_str().unwrap().contains(says), "{what}: {e}");
    }
    let (s, _) = gcs
        .post("/api/imagery/orthophotos", &gcs.viewer, "image/tiff", good)
        .await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (_, info) = gcs.get_json("/api/imagery").await;
    assert_eq!(info["orthophotos"], json!([]));
    assert!(gcs.health().await);
}

#[test]
fn a_bad_station_file_stops_the_server_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gcs.db");
    for (text, says) in [
        (
            "[imagery]\nurl = \"https://{z}.example.org/{x}/{y}.png\"\nattribution = \"x\"\n",
            "the host must be written out",
        ),
        (
            "[imagery]\nurl = \"https://tiles.example.org/{z}/{x}.png\"\nattribution = \"x\"\n",
            "has no {y}",
        ),
        (
            "[imagery]\nurl = \"https://tiles.example.org/{z}/{x}/{y}.png\"\n",
            "attribution",
        ),
        (
            "[imagery]\nurl = \"file:///etc/{z}/{x}/{y}\"\nattribution = \"x\"\n",
            "expected an http:// or https:// URL",
        ),
        (
            "[imagery]\nurl = \"https://t.example.org/{z}/{x}/{y}\"\nattribution = \"x\"\nmax_zoom = 40\n",
            "max_zoom",
        ),
        ("[map]\nhome = { lat_deg = 95.0, lon_deg = 9.0 }\n", "map.home"),
        ("[imagery\nurl = 1", "station.toml"),
        ("[tiles]\nurl = \"x\"\n", "unknown field"),
    ] {
        let conf = dir.path().join("station.toml");
        std::fs::write(&conf, text).unwrap();
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_rowpilot-gcs"))
            .args(["serve", "--no-zenoh", "--listen", "127.0.0.1:0", "--db"])
            .arg(&db)
            .arg("--config")
            .arg(&conf)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{text}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{text}: {err}");
    }
}
