//! Row detector against imageproc's Canny + Hough reference, on rendered
//! frames at three resolutions.
//!
//! `cargo bench -p rowpilot-e2e --bench detect`
//!
//! After criterion's own report, a separate timing pass (median of
//! `TABLE_ITERS` runs each, same process, single thread) prints one table
//! row per resolution with the imageproc / rowpilot ratio.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, Criterion};
use image::{DynamicImage, GrayImage};
use imageproc::hough::LineDetectionOptions;
use rowpilot_agent::vision::{load, Detector, DetectorConfig, GreyChoice, ToGrey};
use rowpilot_sim::testset;

/// Set seed of the frames; the first RGB scene with a target row is used.
const SEED: u64 = 7;
const SIZES: [(u32, u32); 3] = [(320, 240), (640, 480), (1280, 960)];
/// Iterations of each pipeline in the final median table.
const TABLE_ITERS: usize = 50;

struct Frame {
    label: String,
    rgb: DynamicImage,
    gray: GrayImage,
}

/// The first scene of set `SEED` that is RGB and has a target row.
fn scene_index() -> u64 {
    (0..10_000)
        .find(|&i| {
            let s = testset::scene(SEED, i);
            s.truth.target.is_some() && s.truth.meta.modality == "rgb"
        })
        .expect("no RGB scene with a target row in the first 10000")
}

/// The same scene rendered at each of `SIZES` (field of view kept).
fn frames() -> Vec<Frame> {
    let index = scene_index();
    SIZES
        .iter()
        .map(|&(w, h)| {
            let mut scene = testset::scene(SEED, index);
            scene.camera = scene.camera.scaled_to(w, h);
            let rgb = testset::render_scene(&scene);
            assert_eq!((rgb.width(), rgb.height()), (w, h));
            let mut gray = GrayImage::new(0, 0);
            load::to_gray_into(&rgb, &mut gray);
            Frame {
                label: format!("{w}x{h}"),
                rgb,
                gray,
            }
        })
        .collect()
}

fn detector() -> Detector {
    Detector::new(DetectorConfig::default()).expect("default config is valid")
}

/// The thesis's thresholds: Otsu level of the grey image as the high
/// threshold, low = 0.4 x high.
fn thresholds(gray: &GrayImage) -> (f32, f32) {
    let high = imageproc::contrast::otsu_level(gray) as f32;
    (0.4 * high, high)
}

fn hough_options(gray: &GrayImage) -> LineDetectionOptions {
    LineDetectionOptions {
        vote_threshold: (0.18 * gray.height() as f32) as u32,
        suppression_radius: 4,
    }
}

/// The reference pipeline: imageproc Canny, then imageproc Hough.
fn reference(gray: &GrayImage, low: f32, high: f32, opts: LineDetectionOptions) -> usize {
    let edges = imageproc::edges::canny(gray, low, high);
    imageproc::hough::detect_lines(&edges, opts).len()
}

fn bench_detect(c: &mut Criterion) {
    for f in frames() {
        let (low, high) = thresholds(&f.gray);
        let opts = hough_options(&f.gray);
        let edges = imageproc::edges::canny(&f.gray, low, high);
        let mut det = detector();

        let mut g = c.benchmark_group(format!("detect/{}", f.label));
        g.bench_function("rowpilot/detect_gray", |b| {
            b.iter(|| black_box(det.detect_gray(black_box(&f.gray)).target))
        });
        g.bench_function("rowpilot/detect_rgb", |b| {
            b.iter(|| black_box(det.detect_image(black_box(&f.rgb)).target))
        });
        let mut streamed = detector();
        streamed.keep_for_stream(true);
        g.bench_function("rowpilot/detect_rgb_stream", |b| {
            b.iter(|| black_box(streamed.detect_image(black_box(&f.rgb)).target))
        });
        // The same pipeline without the working-resolution reduction.
        let mut full = Detector::new(DetectorConfig {
            max_work_width: 0,
            ..Default::default()
        })
        .expect("valid config");
        g.bench_function("rowpilot/detect_gray_full_res", |b| {
            b.iter(|| black_box(full.detect_gray(black_box(&f.gray)).target))
        });
        g.bench_function("imageproc/canny+hough", |b| {
            b.iter(|| black_box(reference(black_box(&f.gray), low, high, opts)))
        });
        g.bench_function("imageproc/canny", |b| {
            b.iter(|| black_box(imageproc::edges::canny(black_box(&f.gray), low, high)))
        });
        g.bench_function("imageproc/hough", |b| {
            b.iter(|| black_box(imageproc::hough::detect_lines(black_box(&edges), opts).len()))
        });
        g.finish();
    }
}

/// Median wall time of `n` calls of `f`, in milliseconds.
fn median_ms(n: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm caches and buffers
    let mut t: Vec<Duration> = (0..n)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed()
        })
        .collect();
    t.sort_unstable();
    t[n / 2].as_secs_f64() * 1e3
}

/// Own timing pass: median per pipeline and resolution, in one table.
fn median_table() {
    println!();
    println!("Median of {TABLE_ITERS} iterations each, single thread (imageproc = canny + hough):");
    for f in frames() {
        let (low, high) = thresholds(&f.gray);
        let opts = hough_options(&f.gray);
        let mut det = detector();
        let gray = median_ms(TABLE_ITERS, || {
            black_box(det.detect_gray(black_box(&f.gray)).target);
        });
        let rgb = median_ms(TABLE_ITERS, || {
            black_box(det.detect_image(black_box(&f.rgb)).target);
        });
        // As in flight: the frames one camera's stream.
        let mut streamed = detector();
        streamed.keep_for_stream(true);
        let rgb_stream = median_ms(TABLE_ITERS, || {
            black_box(streamed.detect_image(black_box(&f.rgb)).target);
        });
        let reference_ms = median_ms(TABLE_ITERS, || {
            black_box(reference(black_box(&f.gray), low, high, opts));
        });
        // Where the RGB frame's extra time goes: the colour to grey at the
        // working resolution alone, and of it the palette test alone.
        // And the same with the natural-colour frame's blue-minus-red
        // beside the grey.
        let (mut work, mut full) = (GrayImage::new(1, 1), GrayImage::new(1, 1));
        let factor = f
            .rgb
            .width()
            .div_ceil(DetectorConfig::default().max_work_width.max(1));
        let [grey_ms, with_blueness_ms] = [false, true].map(|blueness| {
            let mut tg = ToGrey::new();
            tg.want_blueness(blueness);
            median_ms(TABLE_ITERS, || {
                black_box(tg.convert_reduced(
                    black_box(&f.rgb),
                    factor,
                    &mut work,
                    &mut full,
                    GreyChoice::Auto,
                ));
            })
        });
        let mut tg = ToGrey::new();
        let raw = f.rgb.to_rgb8();
        let palette_ms = median_ms(TABLE_ITERS, || {
            black_box(tg.palette_of(black_box(raw.as_raw()), 3));
        });
        // What each found on this frame, to show both did real work.
        let d = det.detect_gray(&f.gray);
        let (rows, target, edge_px) = (d.rows.len(), d.target, d.edge_pixels);
        let ref_lines = reference(&f.gray, low, high, opts);
        println!(
            "| {} | rowpilot gray {gray:.2} ms | rowpilot rgb {rgb:.2} ms | rgb as a stream {rgb_stream:.2} ms | imageproc {reference_ms:.1} ms | ratio {:.1}x |",
            f.label,
            reference_ms / gray,
        );
        println!(
            "    colour to grey (reduced by {factor}) {grey_ms:.3} ms, of it the palette test {palette_ms:.3} ms; with the blueness {with_blueness_ms:.3} ms"
        );
        println!(
            "    rowpilot: {edge_px} edge px, {rows} rows, target {target:?}; \
             imageproc: thresholds {low:.1}/{high:.1}, {ref_lines} lines"
        );
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    targets = bench_detect
}

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    // `cargo bench` passes `--bench`; skip the extra pass under
    // `cargo test --benches` and `--list`.
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--bench") && !args.iter().any(|a| a == "--list") {
        median_table();
    }
}
