//! The scenario file: the example parses to the defaults, every impossible
//! value is refused naming its field, and the map plant is the true plant
//! moved by exactly the map error.

use std::path::Path;

use rowpilot_core::{CameraModel, GeoPoint, Plant};
use rowpilot_sim::scenario::{Scenario, ScenarioError};

fn example_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/example.toml")
}

#[test]
fn example_file_parses_and_equals_the_defaults_where_unchanged() {
    let s = Scenario::from_file(&example_path()).unwrap();
    // Only the seed differs from the defaults.
    assert_eq!(
        s,
        Scenario {
            seed: 7,
            ..Scenario::default()
        }
    );
    // An empty file is the defaults, which are valid.
    assert_eq!(Scenario::from_toml_str("").unwrap(), Scenario::default());
    // A partial section keeps the defaults of the fields it leaves out.
    let s = Scenario::from_toml_str("[gnss]\nrate_hz = 5\n").unwrap();
    assert_eq!(s.gnss.rate_hz, 5.0);
    assert_eq!(s.gnss.white_sigma_m, 0.2);
    assert_eq!(s.plant, Scenario::default().plant);
}

#[test]
fn derived_models_follow_the_file() {
    let s = Scenario::from_file(&example_path()).unwrap();
    let cam = s.camera();
    assert_eq!((cam.width, cam.height), (640, 480));
    assert!((cam.hfov_deg() - 60.0).abs() < 1e-9);
    // The camera as an agent is configured with it is the same camera, at
    // any field of view (an agent told 60 degrees of a 75-degree camera
    // puts every row 30 % too near and leaves a quarter of the roll in).
    for (w, h, hfov) in [(640, 480, 60.0), (1280, 960, 74.664), (640, 480, 88.0)] {
        let s = Scenario::from_toml_str(&format!(
            "[camera]\nwidth = {w}\nheight = {h}\nhfov_deg = {hfov}\n"
        ))
        .unwrap();
        let told = CameraModel::from_config(&s.camera_config()).unwrap();
        assert_eq!(told, s.camera(), "{w}x{h} at {hfov} deg");
        assert!((told.hfov_deg() - hfov).abs() < 1e-9);
    }
    let f = s.local_frame();
    assert_eq!(f.origin(), GeoPoint::new(45.4642, 9.19, 120.0).unwrap());
    assert!(f.to_ned(&f.origin()).iter().all(|v| v.abs() < 1e-9));
    // A west wind blows east.
    let [n, e, d] = s.wind.mean_velocity_ned();
    assert!(n.abs() < 1e-9 && (e - 2.0).abs() < 1e-9 && d == 0.0);
    // The true plant: the origin is the first row's start, heading 30 deg.
    let p = s.true_plant();
    p.validate().unwrap();
    assert_eq!(p.rows.len(), 4);
    assert_eq!(p.rows[0].start, [0.0, 0.0]);
    assert!((p.rows[0].heading_rad().to_degrees() - 30.0).abs() < 1e-9);
    assert!((p.rows[3].cross_track_m(0.0, 0.0) + 3.0 * 7.5).abs() < 1e-9);
    assert_eq!(p.rows[2].panel_height_m, 1.2);
    let mut g = s.gnss_receiver();
    assert!(g.poll(0.0, [0.0; 3], [0.0; 3]).is_some());
}

#[test]
fn an_airframe_path_is_relative_to_the_scenario_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.toml");
    std::fs::write(&path, "[vehicle]\nairframe = \"quad.toml\"\n").unwrap();
    let s = Scenario::from_file(&path).unwrap();
    assert_eq!(s.vehicle.airframe, Some(dir.path().join("quad.toml")));
    let missing = Scenario::from_file(&dir.path().join("none.toml")).unwrap_err();
    assert!(matches!(missing, ScenarioError::Read { .. }), "{missing}");
}

/// Each impossible value, the field it must be refused by, and the text
/// the message must carry.
#[test]
fn impossible_values_are_refused_naming_their_field() {
    let cases: &[(&str, &str, &str)] = &[
        (
            "[plant]\nrow_width_m = -3.0",
            "plant.row_width_m",
            "plant.row_width_m must be positive, got -3",
        ),
        (
            "[plant]\nrow_length_m = 0.0",
            "plant.row_length_m",
            "positive",
        ),
        (
            "[plant]\nrow_length_m = nan",
            "plant.row_length_m",
            "got NaN",
        ),
        (
            "[plant]\nrow_pitch_m = -7.5",
            "plant.row_pitch_m",
            "positive",
        ),
        ("[plant]\nrow_pitch_m = 2.0", "plant.row_pitch_m", "overlap"),
        ("[plant]\nrows = 0", "plant.rows", "between 1 and"),
        ("[plant]\npanel_height_m = -1.0", "plant.panel_height_m", ""),
        ("[plant]\nheading_deg = inf", "plant.heading_deg", "finite"),
        (
            "[plant]\norigin = { lat = 91.0, lon = 9.0, alt_m = 0.0 }",
            "plant.origin.lat",
            "between -90 and 90",
        ),
        (
            "[plant]\norigin = { lat = 45.0, lon = nan, alt_m = 0.0 }",
            "plant.origin.lon",
            "",
        ),
        ("[plant.origin]\nalt_m = -inf", "plant.origin.alt_m", ""),
        ("[map_error]\nnorth_m = nan", "map_error.north_m", "finite"),
        (
            "[map_error]\nrotation_deg = 400.0",
            "map_error.rotation_deg",
            "",
        ),
        (
            "[gnss]\nrandom_walk_sigma_m = -1.5",
            "gnss.random_walk_sigma_m",
            "zero or positive",
        ),
        ("[gnss]\nwhite_sigma_m = -0.2", "gnss.white_sigma_m", ""),
        (
            "[gnss]\ncorrelation_time_s = 0.0",
            "gnss.correlation_time_s",
            "",
        ),
        (
            "[gnss]\ncorrelation_time_s = -5.0",
            "gnss.correlation_time_s",
            "",
        ),
        ("[gnss]\nrate_hz = 0.0", "gnss.rate_hz", ""),
        ("[gnss]\nrate_hz = -10.0", "gnss.rate_hz", ""),
        (
            "[gnss]\nvelocity_sigma_m_s = 1e300",
            "gnss.velocity_sigma_m_s",
            "between 0 and 10",
        ),
        ("[camera]\nfps = 0", "camera.fps", "positive"),
        ("[camera]\nfps = -15", "camera.fps", "positive"),
        ("[camera]\nwidth = 0", "camera.width", "pixels"),
        ("[camera]\nheight = 1", "camera.height", "pixels"),
        (
            "[camera]\nhfov_deg = 1.0",
            "camera.hfov_deg",
            "between 1 and 170",
        ),
        (
            "[camera]\nhfov_deg = 170.0",
            "camera.hfov_deg",
            "between 1 and 170",
        ),
        ("[camera]\nhfov_deg = nan", "camera.hfov_deg", ""),
        // Inside (1, 170) horizontally, but the corners look at the horizon.
        (
            "[camera]\nhfov_deg = 169.0",
            "camera.hfov_deg",
            "see the ground",
        ),
        (
            "[camera]\nwidth = 2\nheight = 2000\nhfov_deg = 60.0",
            "camera.hfov_deg",
            "see the ground",
        ),
        ("[wind]\nmean_m_s = -2.0", "wind.mean_m_s", ""),
        ("[wind]\ngust_m_s = -1.0", "wind.gust_m_s", ""),
        ("[wind]\ndirection_deg = nan", "wind.direction_deg", ""),
        (
            "[vehicle]\nstart_ned = [0.0, inf, 0.0]",
            "vehicle.start_ned[1]",
            "",
        ),
        (
            "[vehicle]\nstart_ned = [0.0, 0.0, 5.0]",
            "vehicle.start_ned[2]",
            "ground",
        ),
    ];
    for (text, field, says) in cases {
        let err = Scenario::from_toml_str(text).unwrap_err();
        let msg = err.to_string();
        assert_eq!(err.field(), Some(*field), "{text:?} -> {msg}");
        assert!(msg.starts_with(field), "{text:?} -> {msg}");
        assert!(msg.contains(says), "{text:?} -> {msg} (wanted {says:?})");
    }
}

#[test]
fn unparseable_files_and_unknown_fields_are_refused_naming_them() {
    let cases: &[(&str, &str)] = &[
        ("sede = 7", "sede"),
        ("[plant]\nrow_widht_m = 3.0", "row_widht_m"),
        ("[gnss]\nsigma = 1.0", "sigma"),
        ("[camara]\nwidth = 640", "camara"),
        ("[plant]\norigin = { lat = 45.0, lng = 9.0 }", "lng"),
        // Not TOML at all, and a value of the wrong type or sign.
        ("[plant\nrows = 4", "plant"),
        ("[plant]\nrows = \"four\"", "rows"),
        ("[plant]\nrows = -1", "rows"),
    ];
    for (text, named) in cases {
        let err = Scenario::from_toml_str(text).unwrap_err();
        assert!(matches!(err, ScenarioError::Parse(_)), "{text:?} -> {err}");
        let msg = err.to_string();
        assert!(msg.contains(named), "{text:?} -> {msg}");
    }
}

/// The map plant, checked analytically: row `i` of the map starts at the
/// shift plus `i` pitches to the right of the rotated heading, and ends one
/// row length along it.
#[test]
fn map_plant_is_the_true_plant_moved_by_exactly_the_map_error() {
    let s = Scenario::from_file(&example_path()).unwrap();
    let (truth, map) = (s.true_plant(), s.map_plant());
    let h = (30.0f64 + 1.5).to_radians();
    let (along, right) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
    let (l, pitch) = (80.0, 7.5);
    for i in 0..4 {
        let k = i as f64;
        let start = [1.0 + k * pitch * right[0], 4.0 + k * pitch * right[1]];
        let end = [start[0] + l * along[0], start[1] + l * along[1]];
        let r = &map.rows[i];
        for j in 0..2 {
            assert!((r.start[j] - start[j]).abs() < 1e-9, "row {i} start");
            assert!((r.end[j] - end[j]).abs() < 1e-9, "row {i} end");
        }
        assert_eq!(r.width_m, truth.rows[i].width_m);
        assert_eq!(r.id, truth.rows[i].id);
        // Rigid motion: length and spacing are kept.
        assert!((r.length_m() - l).abs() < 1e-9);
    }
    // The last row's far end, by hand: 3 pitches right and 80 m along
    // 31.5 deg, plus (1, 4).
    let far = map.rows[3].end;
    let expect_n = 1.0 + 80.0 * h.cos() - 22.5 * h.sin();
    let expect_e = 4.0 + 80.0 * h.sin() + 22.5 * h.cos();
    assert!((far[0] - expect_n).abs() < 1e-9 && (far[1] - expect_e).abs() < 1e-9);
    assert!((far[0] - 57.455_0).abs() < 1e-3 && (far[1] - 64.984_3).abs() < 1e-3);
    let regular = Plant::regular([1.0, 4.0], 31.5, 4, 80.0, 7.5, 3.0, 1.2);
    assert_eq!(map.rows.len(), regular.rows.len());
    // No map error: the map is the truth.
    let exact = Scenario {
        map_error: rowpilot_sim::scenario::MapError {
            north_m: 0.0,
            east_m: 0.0,
            rotation_deg: 0.0,
        },
        ..s
    };
    assert_eq!(exact.map_plant(), exact.true_plant());
}
