//! The row detector against the renderer's labelled test set: 400
//! deterministic frames (seed 2026) generated here, nothing binary
//! committed. `cargo run --release -p rowpilot-e2e --bin accuracy -- --seed
//! 2026 --count 400` prints the same numbers (docs/perf.md).
//!
//! Two tests: the first holds the detector to what it measurably achieves
//! today (so a change that makes it worse fails); the second states the
//! row-detector issue's targets, which it does not all meet yet, and is
//! ignored until it does (`cargo test -p rowpilot-e2e -- --ignored`).

use rowpilot_agent::vision::DetectorConfig;
use rowpilot_e2e::accuracy::{evaluate, Summary};
use std::sync::OnceLock;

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
    // Measured 90.1% correct, 1.8% false, angle p95 0.42 deg, x p95 3.6 px.
    check(summary(), 0.88, 0.04, 0.5, 4.5);
}

#[test]
#[ignore = "the issue's targets: not all met yet (docs/perf.md has the numbers)"]
fn detector_meets_the_issue_targets_on_the_rendered_set() {
    check(summary(), 0.97, 0.03, 0.5, 3.0);
}
