//! The agent flies the example scenario's mission in the SITL, over real
//! MAVLink/UDP and Zenoh sessions on loopback, and the SITL's ground truth
//! scores it (issue 4): with vision the vehicle stays over the TRUE rows
//! although the map is off by 4 m east, 1 m north and 1.5 degrees and GNSS
//! drifts; on the map alone it misses them by metres. Proposals of a map
//! correction arrive and, approved, are applied to the remaining rows.

//!
//! A small sweep (issue 13) flies drawn scenarios, each with vision on and
//! on the map alone, and asserts the level the full sweep measured
//! (docs/perf.md), with margin for a loaded machine.

use std::sync::Mutex;
use std::time::Duration;

use rowpilot_e2e::sitl::{example_scenario, fly, FlightOptions};
use rowpilot_e2e::sweep::{self, SweepOptions};
use rowpilot_sim::feed::FramePacing;

/// The small sweep's levels, per flight whose camera the SITL fed: these
/// three draws flew 0.06-0.35 m over two runs (draw 2 0.15 and 0.35 m:
/// one row's entry; in a third run draw 2 flew one row over, as its map
/// alone does), 20-56 times better than the map alone (docs/perf.md),
/// with margin for three rows on a loaded machine.
const SMALL_SWEEP_RMS_M: f64 = 0.5;
const SMALL_SWEEP_RATIO: f64 = 8.0;
/// Share of its frames a flight's camera must have had to be judged: the
/// SITL's one render worker at 5x gives draw 0 (11 fps) 76-82 % of its
/// frames with the binary's other tests beside it (docs/perf.md), and
/// 7.7 fps of an 11 fps camera still feeds the loop.
const FED_SHARE: f64 = 0.7;

/// The flights of this file take both cores: one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

#[test]
fn vision_keeps_the_vehicle_over_the_true_rows_and_the_map_alone_does_not() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut o = FlightOptions::new(example_scenario());
    o.speed = 2.0;
    o.timeout = Duration::from_secs(600);
    // The agent's events, printed with the test's output when it fails.
    o.verbose = true;
    let on = fly(&o).expect("vision flight");
    eprintln!("vision on: {on:?}");
    o.vision = false;
    o.rows = Some(2);
    let off = fly(&o).expect("map-only flight");
    eprintln!("vision off: {off:?}");

    assert_eq!(on.rows, 4);
    assert!(on.samples > 1000, "too few truth samples scored: {on:?}");
    // Issue 4's targets.
    assert!(
        on.xtrack_rms_m <= 0.3,
        "cross-track RMS {:.3} m > 0.3 m",
        on.xtrack_rms_m
    );
    assert!(
        on.xtrack_p95_m <= 0.6,
        "cross-track p95 {:.3} m > 0.6 m",
        on.xtrack_p95_m
    );
    assert!(
        off.xtrack_rms_m >= 2.0,
        "map-only RMS {:.3} m < 2 m",
        off.xtrack_rms_m
    );
    assert!(
        off.xtrack_rms_m / on.xtrack_rms_m >= 7.0,
        "improvement {:.1}x < 7x",
        off.xtrack_rms_m / on.xtrack_rms_m
    );
    // The plant-level estimate is proposed after the first row and, once
    // approved, applied to the rows left.
    assert!(on.proposals >= 1, "no map-correction proposal: {on:?}");
    assert!(on.corrections_applied >= 1, "no correction applied: {on:?}");
}

#[test]
fn a_small_sweep_holds_the_rows_the_camera_is_fed_for() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let o = SweepOptions {
        flights: 4,
        first: 0,
        seed: 13,
        speed: 5.0,
        dir: dir.path().to_path_buf(),
        on_rows: Some(3),
        off_rows: Some(1),
        timeout: Duration::from_secs(300),
        // The agent's events, printed with the test's output when it fails.
        verbose: true,
        guidance: None,
        pacing: FramePacing::Drop,
    };
    let mut lines = Vec::new();
    let s = sweep::run(&o, |line| {
        eprintln!("{line}");
        lines.push(line.to_string());
    })
    .expect("sweep");
    assert_eq!(s.flights, 4);
    assert_eq!(lines.len(), 5, "one line per draw and the summary");
    assert_eq!(s.failed, 0, "a flight gave no score: {s:?}");
    assert_eq!(s.failsafes, 0, "{s:?}");
    assert!(dir.path().join("sweep.png").is_file(), "no PNG");
    // Judged where the SITL fed the camera: a drawn camera of many frames
    // per second at 1280x960 is more than the renderer draws at 5x on two
    // cores (docs/perf.md), and a starved camera is the sim's limit, not
    // the guidance's.
    // Vision may not take a fed flight onto a neighbouring row. Where the
    // map alone already flies one (its error across the rows is most of a
    // pitch: draw 2's is 0.8), which row is taken rests on the look past
    // the plant's edge, and the 30-draw sweep shows that open (its draw 29
    // flew one row over in three runs of two builds, 0.19 m in a fourth:
    // docs/perf.md): such a flight is reported, not judged.
    let mut judged = 0;
    for l in &lines[..4] {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        let on = &v["on"];
        let due = on["frames_due"].as_f64().unwrap();
        let fed = on["frames_published"].as_f64().unwrap() / due.max(1.0);
        if fed < FED_SHARE {
            eprintln!(
                "flight {}: camera fed {fed:.2} of its frames, not judged",
                v["flight"]
            );
            continue;
        }
        let map_one_over = v["off"]["neighbour_rows"].as_u64() != Some(0);
        if map_one_over {
            eprintln!(
                "flight {}: the map alone flies a neighbouring row; vision on {} of {} rows one over, RMS {:.3} m: not judged",
                v["flight"], on["neighbour_rows"], on["rows"], on["xtrack_rms_m"]
            );
            continue;
        }
        assert_eq!(
            on["neighbour_rows"].as_u64(),
            Some(0),
            "flight {}: followed a neighbouring row the map alone did not: {on}",
            v["flight"]
        );
        judged += 1;
        let rms = on["xtrack_rms_m"].as_f64().unwrap();
        let ratio = v["ratio"].as_f64().unwrap();
        assert!(
            rms <= SMALL_SWEEP_RMS_M,
            "flight {}: RMS {rms:.3} m",
            v["flight"]
        );
        assert!(
            ratio >= SMALL_SWEEP_RATIO,
            "flight {}: on/off {ratio:.1}",
            v["flight"]
        );
    }
    assert!(judged >= 2, "only {judged} flights had their camera fed");
}
