//! The row detector on the SITL's live camera frames: the frames the feed
//! publishes come from the live renderer (one sample per pixel, cached
//! ground texture; sim/src/camera/live.rs), not from the test set's full
//! renderer, so check that the detector sees rows in them as it does in the
//! labelled set.
//!
//! 30 frames of the example scenario (sim/scenarios/example.toml) rendered
//! exactly as the feed renders them (`render_frame`, the feed's per-frame
//! ramp, vignetting and noise), hovering 12 m up over its rows with small
//! roll, pitch and yaw offsets; the detector's target mid-line must match
//! the projected truth of the row nearest the image centre (the test set's
//! truth projection) on at least 90% of them. Measured: 28 of 30 (4 px,
//! 2 degrees); the same 30 poses through the full renderer miss the same
//! two frames (10: a neighbouring row chosen; 27: 42 px off), so the misses
//! are the detector's, not the live path's.

use image::{DynamicImage, RgbImage};
use rowpilot_agent::guidance::{camera_to_level, Attitude};
use rowpilot_agent::vision::{Detector, DetectorConfig, LevelView};
use rowpilot_core::midline::normalise_angle_deg;
use rowpilot_sim::camera::{row_truths, Pose};
use rowpilot_sim::feed::{camera_world, frame_post, render_frame};
use rowpilot_sim::scenario::{CameraFormat, Scenario};

const FRAMES: usize = 30;
const ALTITUDE_M: f64 = 12.0;
/// A match: mid-line position at the middle row and angle.
const X_TOL_PX: f64 = 4.0;
const ANGLE_TOL_DEG: f64 = 2.0;

#[test]
fn detector_finds_the_rows_on_live_feed_frames() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/scenarios/example.toml");
    let scenario = Scenario::from_file(&path).unwrap();
    let world = camera_world(&scenario).unwrap();
    let cam = scenario.camera();
    let plant = scenario.true_plant();
    let mut det = Detector::new(DetectorConfig::default()).unwrap();

    let mut matched = 0;
    for k in 0..FRAMES {
        // Spread over the rows and along them, a little off the centre
        // line, with the attitude of a hovering multicopter.
        let row = &plant.rows[k % plant.rows.len()];
        let h = row.heading_rad();
        let (along, right) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
        let s = k as f64;
        let a = 15.0 + (s * 7.3) % 50.0;
        let off = 1.2 * (s * 1.7).sin();
        let pose = Pose {
            roll: 0.05 * (s * 0.9).sin(),
            pitch: 0.05 * (s * 1.3).cos(),
            ..Pose::level(
                row.start[0] + a * along[0] + off * right[0],
                row.start[1] + a * along[1] + off * right[1],
                ALTITUDE_M,
                h + 0.08 * (s * 0.7).sin(),
            )
        };
        let post = frame_post(scenario.seed, k as u64);
        let bytes = render_frame(&world, &cam, &pose, CameraFormat::Rgb8, &post);
        let img =
            DynamicImage::ImageRgb8(RgbImage::from_raw(cam.width, cam.height, bytes).unwrap());

        let truth = row_truths(&plant, &cam, &pose)
            .into_iter()
            .map(|(_, t)| t)
            .min_by(|p, q| p.centre_distance_px.total_cmp(&q.centre_distance_px))
            .expect("a row in view");
        let found = det
            .detect_image(&img)
            .target_row()
            .map(|r| (r.midline.x_px, r.midline.angle_deg));
        let ok = found.is_some_and(|(x, ang)| {
            (x - truth.midline.x_px).abs() <= X_TOL_PX
                && normalise_angle_deg(ang - truth.midline.angle_deg).abs() <= ANGLE_TOL_DEG
        });
        eprintln!(
            "frame {k}: truth x {:.1} angle {:.2}, found {found:?}: {}",
            truth.midline.x_px,
            truth.midline.angle_deg,
            if ok { "ok" } else { "MISS" }
        );
        matched += ok as usize;
    }
    assert!(
        matched * 10 >= FRAMES * 9,
        "target mid-line matched on {matched} of {FRAMES} live frames"
    );
}

/// A match at 6-15 degrees of tilt, at 640 px: told the tilt, the band's
/// edge landed up to 3.4 working pixels out there (5.6 px at 640; not
/// traced, docs/perf.md); 6 px is 0.13 m at the example's height.
const TILTED_X_TOL_PX: f64 = 6.0;

/// Rows flown in a gusty crosswind: 6-15 degrees of roll, up to 5 of pitch.
/// The module frames across the row converge in such frames; told the
/// tilt, the detector measures their pattern in the level view
/// (agent/src/vision/level.rs) and finds the row as in a level frame.
/// Each pose is flown with the example scenario's camera and with the
/// widest the sweep draws (90 degrees, 1280x960), where the convergence is
/// strongest. Measured (told the tilt / not): 40 / 28 of 40, the misses
/// untold all past 8 degrees of roll.
#[test]
fn rows_are_found_at_a_crosswinds_roll_when_the_detector_is_told_the_tilt() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/scenarios/example.toml");
    let mut scenario = Scenario::from_file(&path).unwrap();
    let world = camera_world(&scenario).unwrap();
    let plant = scenario.true_plant();
    let (mut told, mut untold, mut total) = (0, 0, 0);
    for (width, height, hfov_deg) in [(640, 480, 60.0), (1280, 960, 90.0)] {
        scenario.camera.width = width;
        scenario.camera.height = height;
        scenario.camera.hfov_deg = hfov_deg;
        let cam = scenario.camera();
        for k in 0..20 {
            let row = &plant.rows[k % plant.rows.len()];
            let h = row.heading_rad();
            let along = [h.cos(), h.sin()];
            let s = k as f64;
            let a = 15.0 + (s * 7.3) % 50.0;
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let roll_deg = sign * (6.0 + (s * 0.47) % 9.0);
            let pitch_deg = 5.0 * (s * 1.3).cos();
            // Over the row's mid-line on the ground, as the position loop
            // holds the vehicle: the tilt turns the view to the side.
            let pose = Pose {
                roll: roll_deg.to_radians(),
                pitch: pitch_deg.to_radians(),
                ..Pose::level(
                    row.start[0] + a * along[0],
                    row.start[1] + a * along[1],
                    ALTITUDE_M,
                    h,
                )
            };
            let post = frame_post(scenario.seed, k as u64);
            let bytes = render_frame(&world, &cam, &pose, CameraFormat::Rgb8, &post);
            let img = DynamicImage::ImageRgb8(RgbImage::from_raw(width, height, bytes).unwrap());
            let truth = row_truths(&plant, &cam, &pose)
                .into_iter()
                .map(|(_, t)| t)
                .min_by(|p, q| p.centre_distance_px.total_cmp(&q.centre_distance_px))
                .expect("a row in view");
            let attitude = Attitude {
                roll_rad: pose.roll,
                pitch_rad: pose.pitch,
                yaw_rad: pose.yaw,
            };
            let x_tol = TILTED_X_TOL_PX * width as f64 / 640.0;
            // Whether the target is the truth's row, and its confidence
            // and pattern coherence.
            let found_with = |view: Option<LevelView>| {
                let mut det = Detector::new(DetectorConfig::default()).unwrap();
                det.set_level_view(view);
                let d = det.detect_image(&img);
                let target = d.target_row().copied();
                let ok = target.is_some_and(|r| {
                    (r.midline.x_px - truth.midline.x_px).abs() <= x_tol
                        && normalise_angle_deg(r.midline.angle_deg - truth.midline.angle_deg).abs()
                            <= ANGLE_TOL_DEG
                });
                let shown = target.map_or("none".to_string(), |r| {
                    format!(
                        "x {:+.1} px, confidence {:.2}, coherence {:.2}",
                        r.midline.x_px - truth.midline.x_px,
                        r.confidence,
                        r.coherence
                    )
                });
                (ok, shown)
            };
            let (with, with_shown) = found_with(Some(LevelView {
                camera: cam,
                cam_to_level: camera_to_level(&attitude, false),
            }));
            let (without, without_shown) = found_with(None);
            eprintln!(
                "{width}x{height} {hfov_deg} deg, roll {roll_deg:+.1} pitch {pitch_deg:+.1}: told {with} ({with_shown}); untold {without} ({without_shown})"
            );
            told += with as usize;
            untold += without as usize;
            total += 1;
        }
    }
    eprintln!("found: told the tilt {told} of {total}, untold {untold}");
    assert!(
        told * 20 >= total * 19,
        "told the tilt, the row was found in {told} of {total} frames"
    );
    assert!(
        told >= untold + total / 8,
        "the level view found {told} rows of {total}, the frame as it is {untold}"
    );
}
