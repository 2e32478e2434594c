//! The row detector against the renderer's labelled test set: the accuracy
//! targets of the row-detector issue, on a few hundred deterministic frames
//! generated here (nothing binary is committed).

use rowpilot_agent::vision::DetectorConfig;
use rowpilot_e2e::accuracy::evaluate;

#[test]
fn detector_meets_its_accuracy_targets_on_the_rendered_set() {
    let (results, s) = evaluate(2026, 400, DetectorConfig::default());
    eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
    for r in results
        .iter()
        .filter(|r| (r.has_row && !r.correct) || (!r.has_row && r.found))
    {
        eprintln!("failure: {}", serde_json::to_string(r).unwrap());
    }
    assert!(
        s.with_row >= 300 && s.without_row >= 40,
        "set too small: {s:?}"
    );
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
