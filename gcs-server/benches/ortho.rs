//! Orthophoto import benchmark: a 4000x4000 px RGB GeoTIFF (UTM zone 32N,
//! 5 cm per pixel, 200 m x 200 m) made here, imported through the real API
//! of a running ground station (upload, decode, reprojection to
//! web-mercator tiles, PNG encoding, the SQLite transaction), and the same
//! file rendered in-process to split where the time goes.
//!
//! `cargo bench -p rowpilot-gcs --bench ortho [-- --size 4000 --runs 3]`
//!
//! Not a timed test: it prints numbers for docs/perf.md.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::{Duration, Instant};

use rowpilot_gcs::imagery::ortho;
use rowpilot_gcs::store::Store;

/// A GeoTIFF of `size` x `size` px: rows of dark panels on grass.
fn geotiff(size: u32) -> Vec<u8> {
    use tiff::encoder::{colortype, TiffEncoder};
    use tiff::tags::Tag;
    let mut data = Vec::with_capacity((size * size * 3) as usize);
    for r in 0..size {
        for c in 0..size {
            // A 2 m wide row every 6 m (40 px of 120).
            let px = if c % 120 < 40 {
                [32, 48, 92]
            } else {
                [100 + (r % 20) as u8, 118 + (c % 17) as u8, 70]
            };
            data.extend_from_slice(&px);
        }
    }
    let (e0, n0) = ortho::utm_forward(45.5, 9.2, 32);
    let mut out = std::io::Cursor::new(Vec::new());
    let mut enc = TiffEncoder::new(&mut out).unwrap();
    let mut img = enc.new_image::<colortype::RGB8>(size, size).unwrap();
    img.encoder()
        .write_tag(Tag::ModelPixelScaleTag, &[0.05f64, 0.05, 0.0][..])
        .unwrap();
    img.encoder()
        .write_tag(Tag::ModelTiepointTag, &[0.0, 0.0, 0.0, e0, n0, 0.0][..])
        .unwrap();
    img.encoder()
        .write_tag(
            Tag::GeoKeyDirectoryTag,
            &[
                1u16, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 32632,
            ][..],
        )
        .unwrap();
    img.write_data(&data).unwrap();
    out.into_inner()
}

fn arg(name: &str, default: u32) -> u32 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let size = arg("--size", 4000);
    let runs = arg("--runs", 3);
    let t = Instant::now();
    let tif = geotiff(size);
    println!(
        "orthophoto: {size}x{size} px RGB, {:.1} MB GeoTIFF (made in {:.1} s)",
        tif.len() as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );

    // In-process: decode, then reproject and encode.
    for run in 1..=runs {
        let t = Instant::now();
        let photo = ortho::read(&tif).unwrap();
        let read_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let r = photo.render().unwrap();
        let render_s = t.elapsed().as_secs_f64();
        let bytes: usize = r.tiles.iter().map(|(_, p)| p.len()).sum();
        println!(
            "render run {run}: decode {read_s:.2} s, reproject + encode {render_s:.2} s: \
             {} tiles, zoom {}-{}, {:.1} MB of PNG",
            r.tiles.len(),
            r.min_zoom,
            r.max_zoom,
            bytes as f64 / 1e6
        );
    }

    // Through the API of a running server: what an operator waits for.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("gcs.db");
        {
            let mut s = Store::open(&db).unwrap();
            let hash = rowpilot_gcs::auth::hash_password("secret-password");
            s.add_user("olga", "operator", &hash).unwrap();
        }
        let r = rowpilot_gcs::start(rowpilot_gcs::Config {
            db,
            listen: "127.0.0.1:0".parse().unwrap(),
            web: None,
            zenoh: None,
        })
        .await
        .unwrap();
        let base = format!("http://{}", r.addr);
        let http = reqwest::Client::new();
        let token = common::bearer_token(&http, &base, "olga", "secret-password").await;
        let mut times = Vec::new();
        for run in 1..=runs {
            let t = Instant::now();
            let resp = http
                .post(format!("{base}/api/imagery/orthophotos?name=bench"))
                .bearer_auth(&token)
                .header("content-type", "image/tiff")
                .body(tif.clone())
                .timeout(Duration::from_secs(300))
                .send()
                .await
                .unwrap();
            let status = resp.status();
            let body: serde_json::Value = resp.json().await.unwrap();
            let s = t.elapsed().as_secs_f64();
            assert_eq!(status, 201, "{body}");
            println!(
                "API import run {run}: {s:.2} s (orthophoto #{}, zoom {}-{})",
                body["id"], body["min_zoom"], body["max_zoom"]
            );
            times.push(s);
        }
        times.sort_by(f64::total_cmp);
        println!(
            "API import of {size}x{size} px: median {:.2} s, best {:.2} s, worst {:.2} s ({runs} runs; target < 10 s)",
            times[times.len() / 2],
            times[0],
            times[times.len() - 1]
        );
    });
}
