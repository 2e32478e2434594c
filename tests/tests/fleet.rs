//! Three vehicles (SITL and agent each) through a Zenoh router to one real
//! ground station, the plant's rows split between them by the planner and
//! every step taken through the station's HTTP API; the third is killed
//! after its first row while a stand-in floods the router at 100 times a
//! vehicle's telemetry rate with malformed payloads. The other two fly all
//! their rows and return, and the station heard every telemetry message
//! and event they sent, at the rate they sent it, with no gap near a
//! second (issue 17; `sitl-bench --fleet` is the bench).

use std::time::Duration;

use rowpilot_e2e::fleet::{fly_fleet, FleetOptions};

#[test]
fn a_killed_and_a_flooding_vehicle_do_not_disturb_the_fleet() {
    let o = FleetOptions {
        vehicles: 3,
        speed: 5.0,
        kill: Some(3),
        flood: true,
        timeout: Duration::from_secs(400),
        ..FleetOptions::default()
    };
    let (lines, summary) = fly_fleet(&o).expect("the fleet flies");
    for l in &lines {
        eprintln!("{}", serde_json::to_string(l).unwrap());
    }
    eprintln!("{}", serde_json::to_string(&summary).unwrap());
    assert_eq!(lines.len(), 3);
    // The planner gave each vehicle its own rows: six rows, two each.
    let mut rows: Vec<usize> = lines.iter().map(|l| l.rows_planned).collect();
    rows.sort();
    assert_eq!(rows, [2, 2, 2]);
    let killed = &lines[2];
    assert!(killed.killed && killed.rows_flown >= 1, "{killed:?}");
    for l in &lines[..2] {
        assert!(l.finished && l.rows_flown == 2, "{l:?}");
        assert_eq!(l.neighbour_rows, 0, "{l:?}");
        // Every telemetry message and event it sent reached the station.
        assert!(l.telemetry_sent > 100, "{l:?}");
        assert_eq!(l.telemetry_lost, 0, "{l:?}");
        assert_eq!(l.events_lost, 0, "{l:?}");
        assert!(l.events_received >= 8, "{l:?}");
        assert_eq!(l.over_budget, 0, "{l:?}");
        // At the rate it sent, by the station's own reading while it flew.
        assert!(
            l.telemetry_hz_min >= 0.95 * l.telemetry_hz_sent
                && l.telemetry_hz_max <= 1.05 * l.telemetry_hz_sent,
            "{l:?}"
        );
        assert!(l.worst_gap_s < 1.0, "{l:?}");
    }
    // The flood was a flood, and the station dropped it unread.
    assert!(
        summary.flood_sent as f64 > 100.0 * 10.0 * summary.wall_s,
        "{summary:?}"
    );
    assert!(
        summary.flood_dropped > summary.flood_sent / 2,
        "{summary:?}"
    );
    assert_eq!(summary.finished, 2, "{summary:?}");
}
