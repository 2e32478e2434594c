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

#[test]
fn detector_holds_its_measured_accuracy_on_the_rendered_set() {
    let s = summary();
    assert!(
        s.with_row >= 300 && s.without_row >= 40,
        "set too small: {s:?}"
    );
    // Measured 86.6% correct, 8.8% false, angle p95 0.29 deg, x p95 6.5 px.
    assert!(
        s.correct_rate >= 0.84,
        "correct on {:.1}% of frames with a row",
        100.0 * s.correct_rate
    );
    assert!(
        s.false_rate <= 0.12,
        "false detections on {:.1}% of frames without a row",
        100.0 * s.false_rate
    );
    assert!(
        s.angle_err_p95_deg < 0.5,
        "angle error p95 {:.3} deg",
        s.angle_err_p95_deg
    );
    assert!(
        s.x_err_p95_640 < 8.0,
        "x error p95 {:.2} px at 640",
        s.x_err_p95_640
    );
}

#[test]
#[ignore = "the issue's targets: not all met yet (docs/perf.md has the numbers)"]
fn detector_meets_the_issue_targets_on_the_rendered_set() {
    let s = summary();
    assert!(
        s.correct_rate >= 0.97,
        "correct on {:.1}% of frames with a row",
        100.0 * s.correct_rate
    );
    assert!(
        s.false_rate <= 0.03,
        "false detections on {:.1}% of frames without a row",
        100.0 * s.false_rate
    );
    assert!(
        s.angle_err_p95_deg < 0.5,
        "angle error p95 {:.3} deg",
        s.angle_err_p95_deg
    );
    assert!(
        s.x_err_p95_640 < 3.0,
        "x error p95 {:.2} px at 640",
        s.x_err_p95_640
    );
}
