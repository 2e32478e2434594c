//! Scenario sampler: draws whole SITL flights from documented ranges, so
//! that guidance is judged over every plausible flight and not only the
//! example scenario (issue 13).
//!
//! It owns the ranges ([`RANGES`]) and the draw ([`draw`]): a [`Scenario`]
//! (plant, map error, GNSS error, wind, camera) and the mission's flight
//! height, chosen as a planner would from the GSD that makes the row fill a
//! fixed share of the image. Draw `i` of sweep seed `s` comes from its own
//! ChaCha8 stream (seed `s`, stream `i`), so it is the same whatever the
//! sweep's length, and the flight's own seed (GNSS, gusts) is drawn from it.
//!
//! What today's SITL can vary is what is drawn: the camera's size, field of
//! view, rate and published layout (`rgb8` or its luma `gray8`). The
//! renderer has one look (the RGB test-set default); thermal palettes are
//! not in the scenario file and are not drawn.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::gnss::GnssConfig;
use crate::scenario::{CameraFormat, CameraSpec, MapError, PlantSpec, Scenario, VehicleSpec, Wind};

/// A closed range `[lo, hi]` of one drawn quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
}

const fn r(lo: f64, hi: f64) -> Range {
    Range { lo, hi }
}

/// The ranges every draw comes from. Uniform unless said otherwise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ranges {
    /// GNSS bias: stationary sigma of the Gauss-Markov process, m.
    pub gnss_sigma_m: Range,
    /// Its correlation time, s; log-uniform (it is a scale: 30-60 s is as
    /// likely as 150-300 s).
    pub gnss_tau_s: Range,
    /// White noise per fix, m.
    pub gnss_white_m: Range,
    /// Fix rate, Hz.
    pub gnss_rate_hz: Range,
    /// Map error north and east, each uniform in `[-hi, hi]`, m.
    pub map_shift_m: f64,
    /// Map rotation, degrees.
    pub map_rotation_deg: Range,
    /// Mean wind, m/s, from a direction uniform over 360 degrees.
    pub wind_m_s: Range,
    /// Gust standard deviation, m/s.
    pub gust_m_s: Range,
    /// Number of rows (whole).
    pub rows: (u32, u32),
    pub row_length_m: Range,
    pub row_width_m: Range,
    /// Free gap between two rows, edge to edge, m (pitch = width + gap).
    /// The rows' heading is uniform over 360 degrees.
    pub row_gap_m: Range,
    /// Camera horizontal field of view, degrees.
    pub hfov_deg: Range,
    /// Camera frame rate (whole frames per second).
    pub fps: (u32, u32),
    /// Image sizes drawn from, equally likely.
    pub sizes: [(u32, u32); 2],
    /// The row's share of the image width the flight height is chosen
    /// for, and the heights it is clamped to (m above the panels).
    pub row_share_of_image: f64,
    pub height_m: Range,
}

/// The documented ranges (docs/guidance.md, "The sweep").
pub const RANGES: Ranges = Ranges {
    gnss_sigma_m: r(0.5, 3.0),
    gnss_tau_s: r(30.0, 300.0),
    gnss_white_m: r(0.1, 0.5),
    gnss_rate_hz: r(5.0, 10.0),
    map_shift_m: 8.0,
    map_rotation_deg: r(-3.0, 3.0),
    wind_m_s: r(0.0, 8.0),
    gust_m_s: r(0.0, 3.0),
    rows: (3, 10),
    row_length_m: r(40.0, 150.0),
    row_width_m: r(1.0, 4.0),
    row_gap_m: r(2.0, 10.0),
    hfov_deg: r(50.0, 90.0),
    fps: (8, 30),
    sizes: [(640, 480), (1280, 960)],
    // The example flight: a 3 m row 138 px wide in a 640 px image at 12 m.
    row_share_of_image: 0.22,
    height_m: r(8.0, 30.0),
};

/// One drawn flight: the scenario and the mission's height.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DrawnFlight {
    /// Which draw of the sweep (its stream).
    pub index: u32,
    pub scenario: Scenario,
    /// Mission height above the panel surface, m.
    pub height_m: f64,
    /// Ground sample distance on the panels at that height, cm per pixel.
    pub gsd_cm: f64,
}

impl DrawnFlight {
    /// The GNSS bias's diffusion `2 sigma^2 / tau`, m^2/s per axis: how fast
    /// the drift wanders over times short against `tau`
    /// (docs/guidance.md).
    pub fn gnss_diffusion_m2_s(&self) -> f64 {
        let g = &self.scenario.gnss;
        2.0 * g.random_walk_sigma_m.powi(2) / g.correlation_time_s
    }
}

fn uniform(rng: &mut ChaCha8Rng, r: Range) -> f64 {
    rng.random_range(r.lo..=r.hi)
}

/// Rounded to a millimetre (or a thousandth): the drawn scenario written
/// to its file reads back the same, and the JSON lines stay short.
fn milli(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// Draw `index` of the sweep seeded `sweep_seed`.
pub fn draw(sweep_seed: u64, index: u32) -> DrawnFlight {
    let g = RANGES;
    let mut rng = ChaCha8Rng::seed_from_u64(sweep_seed);
    rng.set_stream(index as u64);
    let gnss = GnssConfig {
        random_walk_sigma_m: milli(uniform(&mut rng, g.gnss_sigma_m)),
        correlation_time_s: milli(
            (uniform(&mut rng, r(g.gnss_tau_s.lo.ln(), g.gnss_tau_s.hi.ln()))).exp(),
        ),
        white_sigma_m: milli(uniform(&mut rng, g.gnss_white_m)),
        rate_hz: milli(uniform(&mut rng, g.gnss_rate_hz)),
        ..GnssConfig::default()
    };
    let map_error = MapError {
        north_m: milli(uniform(&mut rng, r(-g.map_shift_m, g.map_shift_m))),
        east_m: milli(uniform(&mut rng, r(-g.map_shift_m, g.map_shift_m))),
        rotation_deg: milli(uniform(&mut rng, g.map_rotation_deg)),
    };
    let wind = Wind {
        mean_m_s: milli(uniform(&mut rng, g.wind_m_s)),
        direction_deg: milli(rng.random_range(0.0..360.0)),
        gust_m_s: milli(uniform(&mut rng, g.gust_m_s)),
    };
    let width = milli(uniform(&mut rng, g.row_width_m));
    let plant = PlantSpec {
        rows: rng.random_range(g.rows.0..=g.rows.1),
        row_length_m: milli(uniform(&mut rng, g.row_length_m)),
        row_width_m: width,
        row_pitch_m: milli(width + uniform(&mut rng, g.row_gap_m)),
        heading_deg: milli(rng.random_range(0.0..360.0)),
        ..PlantSpec::default()
    };
    let (w, h) = g.sizes[rng.random_range(0..g.sizes.len())];
    let camera = CameraSpec {
        width: w,
        height: h,
        hfov_deg: milli(uniform(&mut rng, g.hfov_deg)),
        fps: rng.random_range(g.fps.0..=g.fps.1) as f64,
        format: if rng.random_bool(0.5) {
            CameraFormat::Rgb8
        } else {
            CameraFormat::Gray8
        },
    };
    let seed = rng.random::<u32>() as u64;
    let scenario = Scenario {
        seed,
        plant,
        map_error,
        gnss,
        camera,
        wind,
        vehicle: VehicleSpec::default(),
    };
    // The planner's height (gcs planner: h = GSD * f_px) for the GSD that
    // puts the row across `row_share_of_image` of the image width.
    let cam = scenario.camera();
    let gsd = width / (g.row_share_of_image * w as f64);
    let height_m = milli((gsd * cam.focal_px).clamp(g.height_m.lo, g.height_m.hi));
    DrawnFlight {
        index,
        gsd_cm: milli(cam.gsd_m(height_m) * 100.0),
        height_m,
        scenario,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_valid_within_the_ranges_and_reproducible() {
        let g = RANGES;
        let within = |v: f64, r: Range| v >= r.lo - 1e-3 && v <= r.hi + 1e-3;
        let mut formats = [0; 2];
        let mut sizes = [0; 2];
        for i in 0..200 {
            let d = draw(42, i);
            let s = &d.scenario;
            s.validate().unwrap();
            assert!(within(s.gnss.random_walk_sigma_m, g.gnss_sigma_m));
            assert!(within(s.gnss.correlation_time_s, g.gnss_tau_s));
            assert!(within(s.gnss.white_sigma_m, g.gnss_white_m));
            assert!(within(s.gnss.rate_hz, g.gnss_rate_hz));
            assert!(s.map_error.north_m.abs() <= 8.0 && s.map_error.east_m.abs() <= 8.0);
            assert!(within(s.map_error.rotation_deg, g.map_rotation_deg));
            assert!(within(s.wind.mean_m_s, g.wind_m_s) && within(s.wind.gust_m_s, g.gust_m_s));
            assert!((3..=10).contains(&s.plant.rows));
            assert!(within(s.plant.row_length_m, g.row_length_m));
            assert!(within(s.plant.row_width_m, g.row_width_m));
            let gap = s.plant.row_pitch_m - s.plant.row_width_m;
            assert!(within(gap, g.row_gap_m), "gap {gap}");
            assert!(within(s.camera.hfov_deg, g.hfov_deg));
            assert!((8.0..=30.0).contains(&s.camera.fps));
            assert!(within(d.height_m, g.height_m));
            formats[(s.camera.format == CameraFormat::Gray8) as usize] += 1;
            sizes[(s.camera.width == 1280) as usize] += 1;
            // The row fits the footprint with room for its neighbours' edges.
            let (across, _) = s.camera().footprint_m(d.height_m);
            assert!(across > s.plant.row_width_m * 2.0, "{across} m for {d:?}");
            // Written and read back, the scenario is the same.
            let text = toml::to_string(s).unwrap();
            assert_eq!(&Scenario::from_toml_str(&text).unwrap(), s);
        }
        assert!(formats.iter().all(|&n| n > 60), "{formats:?}");
        assert!(sizes.iter().all(|&n| n > 60), "{sizes:?}");
        // Reproducible, and each draw independent of how many are drawn.
        assert_eq!(draw(42, 7), draw(42, 7));
        assert_ne!(draw(42, 7).scenario, draw(42, 8).scenario);
        assert_ne!(draw(42, 7).scenario, draw(43, 7).scenario);
    }

    #[test]
    fn the_example_camera_and_row_give_the_example_height() {
        // A 3 m row with the example's 640x480, 60 degree camera: about the
        // 12 m the example mission flies.
        let cam = rowpilot_core::CameraModel::from_hfov(640, 480, 60.0).unwrap();
        let gsd = 3.0 / (RANGES.row_share_of_image * 640.0);
        let h = gsd * cam.focal_px;
        assert!((h - 11.8).abs() < 0.2, "{h}");
    }
}
