//! The agent flies the example scenario's mission in the SITL, over real
//! MAVLink/UDP and Zenoh sessions on loopback, and the SITL's ground truth
//! scores it (issue 4): with vision the vehicle stays over the TRUE rows
//! although the map is off by 4 m east, 1 m north and 1.5 degrees and GNSS
//! drifts; on the map alone it misses them by metres. Proposals of a map
//! correction arrive and, approved, are applied to the remaining rows.

use std::time::Duration;

use rowpilot_e2e::sitl::{example_scenario, fly, FlightOptions};

#[test]
fn vision_keeps_the_vehicle_over_the_true_rows_and_the_map_alone_does_not() {
    let mut o = FlightOptions::new(example_scenario());
    o.speed = 2.0;
    o.timeout = Duration::from_secs(600);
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
