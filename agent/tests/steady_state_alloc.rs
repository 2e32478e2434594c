//! A `Detector` owns its buffers: once it has seen a frame size, detecting
//! on further frames of that size allocates nothing. Counted with a global
//! allocator wrapper, in its own test binary so no other test interferes.

use image::{DynamicImage, GrayImage, Luma, Rgb, RgbImage};
use rowpilot_agent::vision::{Detector, DetectorConfig, GreyMethod, KnownPalette};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Rows with module frames on textured ground, shifted by `shift` px.
fn frame(shift: u32) -> GrayImage {
    GrayImage::from_fn(640, 480, |x, y| {
        let xs = (x + shift) % 200;
        let inside = (60..140).contains(&xs);
        let v = match (inside, y % 40 < 2) {
            (true, false) => 190,
            (true, true) => 120,
            _ => 50 + ((x * 7 + y * 13) % 23) as u8,
        };
        Luma([v])
    })
}

#[test]
fn detecting_on_same_sized_frames_allocates_nothing() {
    let mut det = Detector::new(DetectorConfig::default()).unwrap();
    let frames: Vec<GrayImage> = (0..4).map(|k| frame(7 * k)).collect();
    // The three colour paths: grey saved as RGB (luminance), an ironbow
    // thermal frame (palette inversion) and blue rows on green ground (the
    // colours' principal component).
    let rgb: Vec<DynamicImage> = frames
        .iter()
        .enumerate()
        .map(|(k, g)| {
            DynamicImage::ImageRgb8(RgbImage::from_fn(640, 480, |x, y| {
                let v = g.get_pixel(x, y)[0];
                match k % 3 {
                    0 => Rgb([v; 3]),
                    1 => Rgb(KnownPalette::Ironbow
                        .colour(v as f32 / 255.0)
                        .map(|c| c.round() as u8)),
                    _ => Rgb([v / 4, 40 + v / 8, v / 2]),
                }
            }))
        })
        .collect();
    // Warm-up: buffers grow to this frame size and to the largest counts.
    for _ in 0..2 {
        for (g, c) in frames.iter().zip(&rgb) {
            assert!(det.detect_gray(g).target.is_some());
            assert!(det.detect_image(c).target.is_some());
        }
    }
    let methods: Vec<GreyMethod> = rgb.iter().map(|c| det.detect_image(c).grey).collect();
    assert!(matches!(methods[0], GreyMethod::Luminance), "{methods:?}");
    assert!(
        matches!(methods[1], GreyMethod::Palette { .. }),
        "{methods:?}"
    );
    assert!(
        matches!(methods[2], GreyMethod::Projection { .. }),
        "{methods:?}"
    );
    let before = ALLOCS.load(Ordering::Relaxed);
    for (g, c) in frames.iter().zip(&rgb) {
        std::hint::black_box(det.detect_gray(g).target);
        std::hint::black_box(det.detect_image(c).target);
    }
    let during = ALLOCS.load(Ordering::Relaxed) - before;
    assert_eq!(
        during, 0,
        "{during} allocations in 8 steady-state detections"
    );
    // And the count is real: a new frame size does allocate.
    let before = ALLOCS.load(Ordering::Relaxed);
    det.detect_image(&DynamicImage::ImageRgb8(RgbImage::new(320, 240)));
    assert!(ALLOCS.load(Ordering::Relaxed) > before);
}
