//! What the grouping's parameters decide, on synthetic frames small enough
//! to be worked at their own size.

use super::RowConfig;
use crate::vision::tests::band_image;
use crate::vision::{Detector, DetectorConfig};
use image::{GrayImage, Luma};

fn detector(rows: RowConfig) -> Detector {
    Detector::new(DetectorConfig {
        rows,
        ..Default::default()
    })
    .unwrap()
}

/// Widths of the rows found, left to right.
fn widths(rows: RowConfig, img: &GrayImage) -> Vec<f32> {
    let mut det = detector(rows);
    det.detect_gray(img)
        .rows
        .iter()
        .map(|r| r.width_px)
        .collect()
}

/// A bright band as [`band_image`] draws it, its grey levels scaled so that
/// it differs from the ground by `contrast` levels.
fn faint_band(contrast: f32) -> GrayImage {
    let mut img = band_image(320, 240, 160.0, 3.0, 50.0, true);
    for p in img.pixels_mut() {
        let v = p[0] as f32;
        // band_image's ground is 60, its panels 200.
        p[0] = (100.0 + (v - 60.0) * contrast / 140.0).round() as u8;
    }
    img
}

/// A bright row `width` px wide whose two modules across are split by a dark
/// 3 px line along its middle. The modules of one half are longer than the
/// other's and differ in brightness from their neighbours across, so the two
/// halves' patterns do not follow each other and the whole band is not
/// coherent on its own.
fn two_modules_across(x_mid: f32, width: f32) -> GrayImage {
    GrayImage::from_fn(320, 240, |x, y| {
        let (xf, yf) = (x as f32 + 0.5, y as f32 + 0.5);
        let d = xf - x_mid;
        let v = if d.abs() > width / 2.0 {
            60.0 + ((x * 13 + y * 7) % 9) as f32
        } else if d.abs() < 1.5 {
            90.0
        } else {
            let len = if d > 0.0 { 27.0 } else { 20.0 };
            let module = (yf / len) as u32 * 2 + (d > 0.0) as u32;
            let var = (module.wrapping_mul(2_654_435_761) >> 28) as f32; // 0..15
            if yf.rem_euclid(len) < 2.0 {
                120.0
            } else {
                185.0 + var
            }
        };
        Luma([v as u8])
    })
}

#[test]
fn a_band_narrower_than_min_width_px_is_no_row() {
    let img = band_image(320, 240, 150.0, 2.0, 14.0, true);
    let found = widths(RowConfig::default(), &img);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!((found[0] - 14.0).abs() < 1.5, "{found:?}");
    let strict = RowConfig {
        min_width_px: 16.0,
        ..Default::default()
    };
    assert!(widths(strict, &img).is_empty());
}

#[test]
fn a_band_wider_than_max_width_frac_is_no_row() {
    // 110 px of a 320 px frame: 0.34 of its width.
    let img = band_image(320, 240, 160.0, -4.0, 110.0, false);
    let found = widths(RowConfig::default(), &img);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!((found[0] - 110.0).abs() < 2.0, "{found:?}");
    let narrow = RowConfig {
        max_width_frac: 0.3,
        ..Default::default()
    };
    assert!(widths(narrow, &img).is_empty());
}

#[test]
fn the_widest_row_is_measured_against_the_frames_extent_across_it() {
    // 150 px: 0.47 of a 320 px frame's width but 0.63 of its 240 px height.
    // Upright it is a row; lying across the frame, with max_width_frac 0.6,
    // it is no row: module frames a band's height apart across a frame make
    // such a band (a row's modules seen from above, lying across it).
    let narrow = RowConfig {
        max_width_frac: 0.6,
        ..Default::default()
    };
    let upright = band_image(320, 240, 160.0, 0.0, 150.0, true);
    let found = widths(narrow, &upright);
    assert_eq!(found.len(), 1, "{found:?}");
    let across = band_image(320, 240, 160.0, 90.0, 150.0, true);
    assert_eq!(widths(RowConfig::default(), &across).len(), 1);
    assert!(widths(narrow, &across).is_empty());
}

#[test]
fn a_band_fainter_than_min_contrast_is_no_row() {
    let img = faint_band(20.0);
    assert_eq!(widths(RowConfig::default(), &img).len(), 1);
    let strict = RowConfig {
        min_contrast: 25.0,
        ..Default::default()
    };
    assert!(widths(strict, &img).is_empty());
}

#[test]
fn a_row_two_modules_across_is_one_row_within_the_second_half_bounds() {
    let (x_mid, width) = (160.0f32, 80.0f32);
    let img = two_modules_across(x_mid, width);
    let mut det = detector(RowConfig::default());
    let d = det.detect_gray(&img);
    let row = d.target_row().expect("the row");
    assert_eq!(d.rows.len(), 1, "{:?}", d.rows);
    // Joined from its halves, not found whole.
    assert!(row.coherence >= 0.3, "{row:?}");
    assert!((row.width_px - width).abs() < 4.0, "{row:?}");
    assert!((row.midline.x_px - x_mid as f64).abs() < 2.0, "{row:?}");
    // The other half is as wide as the first: bounds that leave out a
    // second half of the same width leave the half row.
    let no_equal_half = RowConfig {
        second_half_min_frac: 1.1,
        second_half_max_frac: 1.35,
        ..Default::default()
    };
    let mut det = detector(no_equal_half);
    let d = det.detect_gray(&img);
    assert!(
        d.rows.iter().all(|r| r.width_px < 0.6 * width),
        "{:?}",
        d.rows
    );
}

#[test]
fn rows_far_from_the_plants_width_are_dropped() {
    // Two bright rows, 70 and 30 px wide: 0.43 of each other.
    let (a, b) = (
        band_image(320, 240, 90.0, 0.0, 70.0, true),
        band_image(320, 240, 240.0, 0.0, 30.0, true),
    );
    let img = GrayImage::from_fn(320, 240, |x, y| {
        Luma([a.get_pixel(x, y)[0].max(b.get_pixel(x, y)[0])])
    });
    assert_eq!(widths(RowConfig::default(), &img).len(), 1);
    let wide_plant = RowConfig {
        plant_width_min_ratio: 0.4,
        plant_width_max_ratio: 2.5,
        ..Default::default()
    };
    let found = widths(wide_plant, &img);
    assert_eq!(found.len(), 2, "{found:?}");
    assert!((found[0] - 70.0).abs() < 2.0 && (found[1] - 30.0).abs() < 2.0);
}

#[test]
fn a_band_below_min_confidence_is_no_row() {
    let img = band_image(320, 240, 150.0, 2.0, 40.0, true);
    let mut det = detector(RowConfig::default());
    let conf = det
        .detect_gray(&img)
        .target_row()
        .expect("the row")
        .confidence;
    let strict = RowConfig {
        min_confidence: conf + 0.01,
        ..Default::default()
    };
    assert!(widths(strict, &img).is_empty());
}

#[test]
fn a_bad_row_parameter_is_refused_naming_it() {
    assert_eq!(RowConfig::default().validate(), Ok(()));
    for (rows, field) in [
        (
            RowConfig {
                same_width_tolerance: 1.5,
                ..Default::default()
            },
            "rows.same_width_tolerance",
        ),
        (
            RowConfig {
                texture_zero_coherence: 0.5,
                ..Default::default()
            },
            "rows.texture_zero_coherence",
        ),
        (
            RowConfig {
                uniformity_min_contrast: 0.0,
                ..Default::default()
            },
            "rows.uniformity_min_contrast",
        ),
        (
            RowConfig {
                weak_confidence_factor: f32::NAN,
                ..Default::default()
            },
            "rows.weak_confidence_factor",
        ),
    ] {
        let cfg = DetectorConfig {
            rows,
            ..Default::default()
        };
        assert_eq!(Detector::new(cfg).unwrap_err().field, field);
    }
    // As written in the `[detector]` table.
    let cfg: DetectorConfig = toml::from_str("[rows]\nshadow_cut_search_to_frac = 1.2\n").unwrap();
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("rows.shadow_cut_search_to_frac"), "{err}");
    let err = toml::from_str::<DetectorConfig>("[rows]\nsame_width_tol = 0.1\n").unwrap_err();
    assert!(err.to_string().contains("same_width_tol"), "{err}");
}

/// Two rows of `panel` colour, 50 px wide and without any module pattern
/// (dark frames the camera does not resolve), on noisy brown soil.
fn colour_rows(panel: [u8; 3]) -> image::DynamicImage {
    let soil = [112u8, 88, 64];
    image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(320, 240, |x, y| {
        let d = (x as f32 + 0.5 + 0.2 * y as f32) % 160.0;
        let noise = ((x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663)) % 17) as i16 - 8;
        let c = if (60.0..110.0).contains(&d) {
            panel
        } else {
            soil
        };
        image::Rgb(c.map(|v| (v as i16 + noise).clamp(0, 255) as u8))
    }))
}

#[test]
fn blue_rows_without_a_visible_pattern_are_found_on_their_colour() {
    let img = colour_rows([30, 42, 95]);
    let mut det = detector(RowConfig::default());
    let found = det.detect_image(&img);
    assert_eq!(found.rows.len(), 2, "{:?}", found.rows);
    for r in &found.rows {
        assert!((r.width_px - 50.0).abs() < 4.0, "{r:?}");
    }
    // The colour is what finds them: weighed on grey alone, neither is.
    let grey_only = RowConfig {
        colour_min_blueness: 127.0,
        ..Default::default()
    };
    assert!(detector(grey_only).detect_image(&img).rows.is_empty());
    // A grey frame handed in after it is weighed on its own grey, not on
    // the colour frame's blueness.
    let grey = img.to_luma8();
    let fresh = detector(RowConfig::default()).detect_gray(&grey).rows.len();
    assert_eq!(det.detect_gray(&grey).rows.len(), fresh);
    assert_eq!(fresh, 0, "the grey alone shows the rows");
}

#[test]
fn a_grey_road_on_brown_soil_is_not_taken_for_its_colour() {
    // Asphalt is bluer than brown soil, but not blue.
    let img = colour_rows([70, 70, 72]);
    let mut det = detector(RowConfig::default());
    assert!(det.detect_image(&img).rows.is_empty());
}

/// Rough ground (random grey from 115 to 146 per pixel) with flat dark
/// bands `width` px wide starting at each of `starts`: rows whose module
/// pattern the camera does not resolve.
fn flat_rows_on_rough_ground(starts: &[u32], width: u32) -> GrayImage {
    GrayImage::from_fn(320, 240, |x, y| {
        if starts.iter().any(|&s| x >= s && x < s + width) {
            return Luma([60]);
        }
        let cell = x.wrapping_mul(7_919) ^ y.wrapping_mul(104_729);
        let n = (cell.wrapping_mul(2_654_435_761) >> 27) as u8; // 0..31
        Luma([115 + n])
    })
}

#[test]
fn flat_rows_on_rough_ground_are_rows_by_their_smoothness() {
    let img = flat_rows_on_rough_ground(&[80, 190], 30);
    let found = widths(RowConfig::default(), &img);
    assert_eq!(found.len(), 2, "{found:?}");
    assert!(found.iter().all(|w| (w - 30.0).abs() < 2.0), "{found:?}");
    // Without the smoothness cue neither band reaches the confidence floor.
    let patternless = RowConfig {
        smooth_max_factor: 0.0,
        ..Default::default()
    };
    assert!(widths(patternless, &img).is_empty());
}

#[test]
fn a_lone_flat_band_on_rough_ground_is_no_row() {
    // A road or a pond: smooth, but nothing beside it repeats it.
    let img = flat_rows_on_rough_ground(&[140], 30);
    assert!(widths(RowConfig::default(), &img).is_empty());
    let alone = RowConfig {
        smooth_needs_sibling: false,
        ..Default::default()
    };
    let found = widths(alone, &img);
    assert_eq!(found.len(), 1, "{found:?}");
}

/// As [`flat_rows_on_rough_ground`], with a strip `shadow` px wide beside
/// each row's right edge of rough ground in shade, of the panels' mean
/// grey (44 to 75).
fn flat_rows_with_shadows(starts: &[u32], width: u32, shadow: u32) -> GrayImage {
    let mut img = flat_rows_on_rough_ground(starts, width);
    for (x, y, p) in img.enumerate_pixels_mut() {
        if starts
            .iter()
            .any(|&s| x >= s + width && x < s + width + shadow)
        {
            let cell = x.wrapping_mul(7_919) ^ y.wrapping_mul(104_729);
            let n = (cell.wrapping_mul(2_654_435_761) >> 27) as u8;
            *p = Luma([44 + n]);
        }
    }
    img
}

#[test]
fn a_flat_row_is_cut_from_the_rough_shadow_of_its_grey_beside_it() {
    let img = flat_rows_with_shadows(&[60, 190], 36, 10);
    let uncut = RowConfig {
        smooth_cut_max_frac: 0.0,
        ..Default::default()
    };
    let found = widths(uncut, &img);
    assert!(
        !found.is_empty() && found.iter().all(|w| (w - 46.0).abs() < 2.5),
        "{found:?}"
    );
    let found = widths(RowConfig::default(), &img);
    assert_eq!(found.len(), 2, "{found:?}");
    assert!(found.iter().all(|w| (w - 36.0).abs() < 2.0), "{found:?}");
    // Flat rows without a shadow keep their width.
    let img = flat_rows_on_rough_ground(&[80, 190], 30);
    let found = widths(RowConfig::default(), &img);
    assert!(found.iter().all(|w| (w - 30.0).abs() < 2.0), "{found:?}");
}
