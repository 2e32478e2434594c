//! The planner's rules, on small plants.

use super::*;
use rowpilot_core::Plant;

/// A 1-inch-type camera: 13.2 mm wide, 8.8 mm focal, 5472 x 3648 px
/// (2.41 um pixels): the footprint is 1.5 h across and h along.
fn params() -> PlanParams {
    serde_json::from_value(serde_json::json!({
        "camera": {"sensor_width_mm": 13.2, "focal_mm": 8.8, "width_px": 5472, "height_px": 3648},
        "height_m": 12.0,
    }))
    .unwrap()
}

/// Four rows heading north, 6 m apart eastwards, 100 m long, 2 m wide.
fn plant() -> PlantContent {
    PlantContent {
        origin: GeoPoint::new(45.0, 9.0, 100.0).unwrap(),
        rows: Plant::regular([0.0, 0.0], 0.0, 4, 100.0, 6.0, 2.0, 1.0).rows,
    }
}

#[test]
fn gsd_and_altitude_give_each_other() {
    let pc = plant();
    let mut p = params();
    let a = plan(&pc, &p, "m").unwrap().stats;
    let gsd_per_m = 13.2e-3 / 5472.0 / 8.8e-3;
    assert!((a.gsd_cm - 12.0 * gsd_per_m * 100.0).abs() < 1e-12);
    assert!((a.footprint_across_m - 12.0 * gsd_per_m * 5472.0).abs() < 1e-9);
    assert!((a.footprint_across_m - 18.0).abs() < 1e-9); // 12 * 13.2 / 8.8
    assert!((a.footprint_along_m - 12.0).abs() < 1e-9);
    p.height_m = None;
    p.gsd_cm = Some(a.gsd_cm);
    let b = plan(&pc, &p, "m").unwrap().stats;
    assert!((b.height_m - 12.0).abs() < 1e-9, "{}", b.height_m);
    p.height_m = Some(12.0);
    let e = plan(&pc, &p, "m").unwrap_err();
    assert!(e.to_string().starts_with("gsd_cm: give exactly one"), "{e}");
}

#[test]
fn a_row_wider_than_the_footprint_is_refused_with_the_height_that_fits() {
    let pc = plant();
    let mut p = params();
    // Footprint across = 1.5 h; 2 m row + 2 x 1 m margin = 4 m -> 2.67 m.
    p.height_m = Some(2.0);
    let e = plan(&pc, &p, "m").unwrap_err().to_string();
    assert!(e.contains("needs 4.00 m across"), "{e}");
    assert!(e.contains("footprint is 3.00 m across"), "{e}");
    assert!(e.contains("at least 2.7 m above the panels"), "{e}");
    p.height_m = Some(2.7);
    plan(&pc, &p, "m").unwrap();
}

#[test]
fn speed_is_capped_by_front_overlap_and_interval() {
    let mut p = params();
    // Along-track footprint 12 m; 80 % overlap -> 2.4 m per image; one
    // image every 2 s -> 1.2 m/s.
    p.speed_m_s = Some(5.0);
    p.front_overlap = Some(0.8);
    p.capture_interval_s = Some(2.0);
    let r = plan(&plant(), &p, "m").unwrap();
    assert!((r.stats.speed_m_s - 1.2).abs() < 1e-9);
    assert_eq!(
        r.stats.speed_cap_m_s.map(|c| (c * 1e9).round()),
        Some(1.2e9)
    );
    assert!(r.notes[0].contains("capped"), "{:?}", r.notes);
    p.speed_m_s = Some(1.0);
    assert_eq!(plan(&plant(), &p, "m").unwrap().stats.speed_m_s, 1.0);
    p.capture_interval_s = None;
    let e = plan(&plant(), &p, "m").unwrap_err();
    assert!(e.to_string().starts_with("capture_interval_s"), "{e}");
}

#[test]
fn serpentine_starts_at_the_chosen_corner_and_alternates() {
    let pc = plant();
    let mut p = params();
    // Rows R1..R4 from west (east = 0) to east (east = 18), south ends at
    // north = 0.
    let ids = |r: &Plan| -> Vec<(String, bool)> {
        r.sorties[0]
            .mission
            .rows
            .iter()
            .map(|m| (m.row.id.clone(), m.reverse))
            .collect()
    };
    p.order = Order::Serpentine {
        start_corner: Corner::SouthWest,
    };
    let r = plan(&pc, &p, "m").unwrap();
    let west_first: Vec<String> = ids(&r).into_iter().map(|x| x.0).collect();
    assert_eq!(west_first, ["R1", "R2", "R3", "R4"]);
    let first = &r.sorties[0].mission.rows[0];
    assert!(
        first.entry()[0] < 1.0 && first.entry()[1] < 1.0,
        "{:?}",
        first.entry()
    );
    let m = &r.sorties[0].mission.rows;
    for w in m.windows(2) {
        // Alternate directions: courses differ by 180 degrees.
        let d = (w[0].course_rad() - w[1].course_rad()).abs().to_degrees();
        assert!((d - 180.0).abs() < 1e-6, "{d}");
        // Adjacent rows: 6 m apart.
        assert!((dist(w[0].exit(), w[1].entry()) - 6.0).abs() < 1e-6);
    }
    p.order = Order::Serpentine {
        start_corner: Corner::NorthEast,
    };
    let r2 = plan(&pc, &p, "m").unwrap();
    let e = r2.sorties[0].mission.rows[0].entry();
    assert!(
        (e[0] - 100.0).abs() < 1e-6 && (e[1] - 18.0).abs() < 1e-6,
        "{e:?}"
    );
    let east_first: Vec<String> = ids(&r2).into_iter().map(|x| x.0).collect();
    assert_eq!(east_first, ["R4", "R3", "R2", "R1"]);
    // Deterministic: the same input gives the same plan.
    assert_eq!(plan(&pc, &p, "m").unwrap(), r2);
}

#[test]
fn a_given_order_is_kept_and_bad_ids_are_named() {
    let mut p = params();
    p.order = serde_json::from_value(serde_json::json!(
        {"kind": "list", "rows": ["R3", {"id": "R1", "reverse": true}]}))
    .unwrap();
    let r = plan(&plant(), &p, "m").unwrap();
    let m = &r.sorties[0].mission.rows;
    assert_eq!((m[0].row.id.as_str(), m[0].reverse), ("R3", false));
    assert_eq!((m[1].row.id.as_str(), m[1].reverse), ("R1", true));
    p.order = Order::List {
        rows: vec![RowRef::Id("R9".into())],
    };
    let e = plan(&plant(), &p, "m").unwrap_err().to_string();
    assert_eq!(e, "order.rows[0]: no row \"R9\" in this plant version");
}

#[test]
fn the_battery_splits_rows_into_sorties() {
    let mut p = params();
    p.speed_m_s = Some(5.0);
    p.transit_height_m = Some(20.0);
    p.order = Order::Serpentine {
        start_corner: Corner::SouthWest,
    };
    let whole = plan(&plant(), &p, "m").unwrap();
    assert_eq!(whole.stats.sorties, 1);
    // A row is 115 m at 5 m/s = 23 s; take-off 8 s, descend 4.67 s,
    // return climb 2.8 s + landing 13.3 s: two rows with a 6 m hop and a
    // 4 s turn take about 85 s; four rows about 146 s.
    let t = whole.stats.flight_time_s;
    assert!(t > 100.0 && t < 200.0, "{t}");
    p.battery = Some(Battery {
        flight_time_s: 110.0,
        reserve_fraction: 0.1,
    });
    let split = plan(&plant(), &p, "m").unwrap();
    assert_eq!(split.stats.rows_per_sortie, vec![2, 2]);
    for s in &split.sorties {
        assert!(s.stats.flight_time_s <= 99.0, "{}", s.stats.flight_time_s);
        assert_eq!(s.mission.end_action, EndAction::Rtl);
        s.mission.validate().unwrap();
    }
    assert_eq!(split.sorties[1].mission.id, "m-s2");
    // Each sortie names the plant's rows it leaves to the other, so the
    // vision side knows the whole pattern around its rows.
    assert!(whole.sorties[0].mission.rows_complete);
    assert!(whole.sorties[0].mission.other_rows.is_empty());
    let whole_plant = plant();
    for (k, s) in split.sorties.iter().enumerate() {
        let m = &s.mission;
        assert!(m.rows_complete, "sortie {k}");
        let mut ids: Vec<&str> = (m.rows.iter().map(|r| r.row.id.as_str()))
            .chain(m.other_rows.iter().map(|r| r.id.as_str()))
            .collect();
        ids.sort();
        let mut all: Vec<&str> = whole_plant.rows.iter().map(|r| r.id.as_str()).collect();
        all.sort();
        assert_eq!(ids, all, "sortie {k}: flown and named are the plant");
    }
    p.battery = Some(Battery {
        flight_time_s: 30.0,
        reserve_fraction: 0.0,
    });
    let e = plan(&plant(), &p, "m").unwrap_err().to_string();
    assert!(e.contains("alone needs"), "{e}");
}

#[test]
fn rows_are_split_between_vehicles_in_runs_of_neighbours() {
    // Ten rows of 60 m and two of 150 m: three vehicles get runs of
    // neighbouring rows of about equal length, each with its sorties.
    let mut rows = Plant::regular([0.0, 0.0], 0.0, 12, 60.0, 6.0, 2.0, 1.0).rows;
    for r in rows.iter_mut().skip(10) {
        r.end = [150.0, r.end[1]];
    }
    let plant = PlantContent {
        origin: GeoPoint::new(45.0, 9.0, 100.0).unwrap(),
        rows,
    };
    let mut p = params();
    p.vehicles = Some(3);
    p.end_action = EndAction::Land;
    let split = plan(&plant, &p, "m").unwrap();
    assert_eq!(split.stats.vehicles, 3);
    let mut per_vehicle = [Vec::new(), Vec::new(), Vec::new()];
    for s in &split.sorties {
        per_vehicle[s.vehicle - 1].extend(s.stats.row_ids.iter().cloned());
    }
    let lengths: Vec<f64> = per_vehicle
        .iter()
        .map(|ids| {
            ids.iter()
                .map(|id| plant.rows.iter().find(|r| &r.id == id).unwrap().length_m() + 15.0)
                .sum()
        })
        .collect();
    let total: f64 = lengths.iter().sum();
    for (v, l) in lengths.iter().enumerate() {
        // Within one long row of a third each.
        assert!(
            (l - total / 3.0).abs() <= 165.0,
            "vehicle {}: {l} of {total}",
            v + 1
        );
    }
    // Every row flown once, by one vehicle, in runs of neighbours in
    // the flight order.
    let order: Vec<String> = split
        .sorties
        .iter()
        .flat_map(|s| s.stats.row_ids.clone())
        .collect();
    assert_eq!(order.len(), 12);
    let vehicles: Vec<usize> = split.sorties.iter().map(|s| s.vehicle).collect();
    assert!(vehicles.windows(2).all(|w| w[0] <= w[1]), "{vehicles:?}");
    // Each vehicle's last sortie ends as asked, none in between.
    for (k, s) in split.sorties.iter().enumerate() {
        s.mission.validate().unwrap();
        let last = split
            .sorties
            .get(k + 1)
            .is_none_or(|n| n.vehicle != s.vehicle);
        let want = if last {
            EndAction::Land
        } else {
            EndAction::Rtl
        };
        assert_eq!(s.mission.end_action, want, "sortie {k}");
    }
    assert!(split.notes.iter().any(|n| n.contains("3 vehicles share")));
    // One vehicle, the default: the plan as before.
    assert_eq!(plan(&plant, &params(), "m").unwrap().stats.vehicles, 1);
}

#[test]
fn a_bad_vehicle_count_is_refused_by_name() {
    for (n, want) in [
        (0, "must be 1 to 64"),
        (65, "must be 1 to 64"),
        (5, "each vehicle needs"),
    ] {
        let mut p = params();
        p.vehicles = Some(n);
        let e = plan(&plant(), &p, "m").unwrap_err().to_string();
        assert!(e.contains("vehicles") && e.contains(want), "{n}: {e}");
    }
    // A stored plan from before vehicles existed still reads.
    let mut old = serde_json::to_value(plan(&plant(), &params(), "m").unwrap()).unwrap();
    old["stats"].as_object_mut().unwrap().remove("vehicles");
    old["sorties"][0].as_object_mut().unwrap().remove("vehicle");
    let back: Plan = serde_json::from_value(old).unwrap();
    assert_eq!((back.stats.vehicles, back.sorties[0].vehicle), (1, 1));
}

#[test]
fn items_take_off_fly_each_row_along_its_course_and_end_as_asked() {
    let mut p = params();
    p.transit_height_m = Some(25.0);
    p.end_action = EndAction::Land;
    p.order = Order::Serpentine {
        start_corner: Corner::SouthWest,
    };
    let r = plan(&plant(), &p, "m").unwrap();
    let items = &r.sorties[0].items.items;
    let cmds: Vec<u16> = items.iter().map(|i| i.command).collect();
    // take-off, transit above run-in, then 2 per row, then land.
    assert_eq!(cmds.len(), 1 + 1 + 8 + 1);
    assert_eq!(cmds[0], MAV_CMD_NAV_TAKEOFF);
    assert_eq!(*cmds.last().unwrap(), MAV_CMD_NAV_LAND);
    assert_eq!(items[1].params[6], Some(25.0));
    assert_eq!(items[2].params[6], Some(13.0)); // 12 m above 1 m panels
                                                // First row flown north (yaw 0), second south (180).
    assert_eq!(items[2].params[3], Some(0.0));
    assert_eq!(items[4].params[3], Some(180.0));
    // Run-in: 10 m before the row's south end.
    let f = LocalFrame::new(plant().origin).unwrap();
    let (lat, lon, _) = items[2].position().unwrap();
    let ned = f.to_ned(&GeoPoint::new(lat, lon, 100.0).unwrap());
    assert!(
        (ned[0] + 10.0).abs() < 1e-3 && ned[1].abs() < 1e-3,
        "{ned:?}"
    );
}
