//! The row detector against the renderer's labelled test set: 400
//! deterministic frames (seed 2026) generated here, nothing binary
//! committed. `cargo run --release -p rowpilot-e2e --bin accuracy -- --seed
//! 2026 --count 400` prints the same numbers (docs/perf.md).
//!
//! Also the labelled real thermal frames (read from outside the repository
//! at test time, skipped with a message where absent), as stored and
//! painted again through each other palette.
//!
//! Two tests on the rendered set: the first holds the detector to what it measurably achieves
//! today (so a change that makes it worse fails); the second states the
//! row-detector issue's targets, which it does not all meet yet, and is
//! ignored until it does (`cargo test -p rowpilot-e2e -- --ignored`).

use rowpilot_agent::vision::DetectorConfig;
use rowpilot_e2e::accuracy::{evaluate, evaluate_labelled, LabelledSummary, Recolour, Summary};
use rowpilot_sim::camera::Palette;
use std::sync::OnceLock;

/// Real frames found correctly, of 26 (measured: docs/perf.md).
const REAL_FLOOR: usize = 25;
/// ... and of the same frames painted through each other palette (measured
/// 24 to 25 per palette).
const RECOLOURED_FLOOR: usize = 23;

fn summary() -> &'static Summary {
    static S: OnceLock<Summary> = OnceLock::new();
    S.get_or_init(|| {
        let (results, s) = evaluate(2026, 400, DetectorConfig::default());
        eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
        for r in results
            .iter()
            .filter(|r| (r.has_row && !r.correct) || (!r.has_row && r.found))
        {
            eprintln!("failure: {}", serde_json::to_string(r).unwrap());
        }
        s
    })
}

/// The set is large enough, and the detector at least this good: correct
/// rate, false rate at most, angle error p95 (degrees) and x error p95
/// (pixels at 640 px width) below.
fn check(s: &Summary, correct: f64, false_rate: f64, angle_p95: f64, x_p95: f64) {
    assert!(
        s.with_row >= 300 && s.without_row >= 40,
        "set too small: {s:?}"
    );
    assert!(
        s.correct_rate >= correct,
        "correct on {:.1}% of frames with a row",
        100.0 * s.correct_rate
    );
    assert!(
        s.false_rate <= false_rate,
        "false detections on {:.1}% of frames without a row",
        100.0 * s.false_rate
    );
    assert!(
        s.angle_err_p95_deg < angle_p95,
        "angle error p95 {:.3} deg",
        s.angle_err_p95_deg
    );
    assert!(
        s.x_err_p95_640 < x_p95,
        "x error p95 {:.2} px at 640",
        s.x_err_p95_640
    );
}

#[test]
fn detector_holds_its_measured_accuracy_on_the_rendered_set() {
    // Measured 93.6% correct, 1.8% false (1 of 57), angle p95 0.37 deg,
    // x p95 3.34 px (docs/perf.md).
    check(summary(), 0.93, 0.02, 0.40, 3.6);
}

#[test]
#[ignore = "the issue's targets: not all met yet (docs/perf.md has the numbers)"]
fn detector_meets_the_issue_targets_on_the_rendered_set() {
    check(summary(), 0.97, 0.02, 0.5, 3.0);
}

/// The labelled real frames: `ROWPILOT_REAL_FRAMES` if set, else the shared
/// data directory beside the workspace. `None` (the test is skipped, and
/// says so) where neither exists: the frames are GPL-3.0 and never part of
/// this repository.
fn real_frames() -> Option<std::path::PathBuf> {
    let dir = match std::env::var_os("ROWPILOT_REAL_FRAMES") {
        Some(d) => std::path::PathBuf::from(d),
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/realpv/manishsahu-xt2-ironbow"),
    };
    if dir.join("labels.json").is_file() {
        Some(dir)
    } else {
        eprintln!(
            "skipped: no labelled real frames at {} (set ROWPILOT_REAL_FRAMES)",
            dir.display()
        );
        None
    }
}

fn real(how: Recolour) -> Option<LabelledSummary> {
    let dir = real_frames()?;
    let (results, s) = evaluate_labelled(
        &dir.join("labels.json"),
        &dir,
        DetectorConfig::default(),
        how,
    )
    .expect("the labelled frames are readable");
    for r in results.iter().filter(|r| !r.correct) {
        eprintln!("{how:?} failure: {}", serde_json::to_string(r).unwrap());
    }
    eprintln!("{how:?}: {}", serde_json::to_string(&s).unwrap());
    Some(s)
}

#[test]
fn detector_finds_the_row_in_real_thermal_frames() {
    let Some(s) = real(Recolour::AsIs) else {
        return;
    };
    assert!(s.frames >= 26, "{s:?}");
    assert!(
        s.correct >= REAL_FLOOR,
        "{} of {} correct",
        s.correct,
        s.frames
    );
}

#[test]
fn detector_finds_the_row_in_real_frames_in_other_palettes() {
    // The frames are stored in ironbow: every other palette paints them anew.
    for p in Palette::ALL.into_iter().filter(|&p| p != Palette::Ironbow) {
        let Some(s) = real(Recolour::Palette(p)) else {
            return;
        };
        assert!(
            s.correct >= RECOLOURED_FLOOR,
            "{}: {} of {} correct",
            p.name(),
            s.correct,
            s.frames
        );
    }
}
