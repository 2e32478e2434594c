//! The scenario file: everything a SITL flight is made of, in one TOML file
//! (see `sim/scenarios/example.toml`).
//!
//! It owns the schema, its defaults and its validation, and turns the file
//! into what the rest of the SITL uses: the true plant the world is built
//! from, the map plant the mission is planned on (the true plant moved by
//! the map error), the GNSS error model, the camera, the wind and the
//! vehicle's start. Every field has a default, unknown fields are refused,
//! and an impossible value is refused with an error naming its field, so a
//! typo cannot silently fly a different scenario.
//!
//! Placement of the plant: the plant origin (`plant.origin`, the reference
//! point of the local NED frame) is the start of the first row's centre
//! line; the rows run along `heading_deg` and the others follow to their
//! right, `row_pitch_m` apart (as [`Plant::regular`] lays them out).

use std::path::{Path, PathBuf};

use rowpilot_core::{CameraConfig, CameraModel, GeoPoint, GeodesyError, LocalFrame, Plant};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::gnss::{Gnss, GnssConfig};

/// Most rows a scenario may have (a bound against typos, not a limit of the
/// world).
pub const MAX_ROWS: u32 = 10_000;

/// Largest diagonal field of view, degrees: beyond it the image corners look
/// at the horizon rather than at the ground below.
pub const MAX_DIAGONAL_FOV_DEG: f64 = 170.0;

#[derive(Debug, Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("scenario: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("{field} must be {what}, got {value}")]
    Invalid {
        field: String,
        what: String,
        value: String,
    },
}

impl ScenarioError {
    /// The field at fault, when a value (rather than the syntax) was refused.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

fn invalid(
    field: impl Into<String>,
    what: impl Into<String>,
    value: impl ToString,
) -> ScenarioError {
    ScenarioError::Invalid {
        field: field.into(),
        what: what.into(),
        value: value.to_string(),
    }
}

fn positive(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, "positive", v))
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, "zero or positive", v))
    }
}

fn finite(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, "finite", v))
    }
}

/// A SITL scenario. Defaults are those of `sim/scenarios/example.toml`,
/// except the seed (0).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Seed of every random draw of the flight (GNSS, gusts, ...).
    pub seed: u64,
    pub plant: PlantSpec,
    pub map_error: MapError,
    pub gnss: GnssConfig,
    pub camera: CameraSpec,
    pub wind: Wind,
    pub vehicle: VehicleSpec,
}

/// The plant's reference point, WGS84 degrees and metres above the
/// ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Origin {
    pub lat: f64,
    pub lon: f64,
    pub alt_m: f64,
}

impl Default for Origin {
    fn default() -> Self {
        Self {
            lat: 45.4642,
            lon: 9.19,
            alt_m: 120.0,
        }
    }
}

impl Origin {
    pub fn geo_point(&self) -> GeoPoint {
        GeoPoint {
            lat_deg: self.lat,
            lon_deg: self.lon,
            alt_m: self.alt_m,
        }
    }
}

/// The true plant: a regular block of parallel rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSpec {
    pub origin: Origin,
    pub rows: u32,
    pub row_length_m: f64,
    pub row_width_m: f64,
    /// Centre line to centre line.
    pub row_pitch_m: f64,
    /// Row direction, degrees from North, clockwise.
    pub heading_deg: f64,
    /// Height of the panel surface above the ground.
    pub panel_height_m: f64,
}

impl Default for PlantSpec {
    fn default() -> Self {
        Self {
            origin: Origin::default(),
            rows: 4,
            row_length_m: 80.0,
            row_width_m: 3.0,
            row_pitch_m: 7.5,
            heading_deg: 30.0,
            panel_height_m: 1.2,
        }
    }
}

/// How wrong the map is: the map plant is the true plant rotated by
/// `rotation_deg` (clockwise seen from above, like a heading) about the
/// plant origin, then shifted by (`north_m`, `east_m`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapError {
    pub north_m: f64,
    pub east_m: f64,
    pub rotation_deg: f64,
}

impl Default for MapError {
    fn default() -> Self {
        Self {
            north_m: 1.0,
            east_m: 4.0,
            rotation_deg: 1.5,
        }
    }
}

/// The downward camera: a distortion-free pinhole.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    pub width: u32,
    pub height: u32,
    pub hfov_deg: f64,
    /// Frames per second.
    pub fps: f64,
    /// Pixel layout of the published frames: `rgb8` (what the renderer
    /// draws) or `gray8` (its luma, as a monochrome camera gives).
    pub format: CameraFormat,
}

/// How the SITL's camera frames are laid out on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum CameraFormat {
    /// Three bytes per pixel: the renderer's colour image as it is.
    #[default]
    Rgb8,
    /// One byte per pixel: the colour image's luma (ITU-R 601 weights).
    Gray8,
}

impl CameraFormat {
    /// The wire protocol's name for this layout.
    pub fn pixel_format(self) -> rowpilot_core::protocol::PixelFormat {
        match self {
            CameraFormat::Rgb8 => rowpilot_core::protocol::PixelFormat::Rgb8,
            CameraFormat::Gray8 => rowpilot_core::protocol::PixelFormat::Gray8,
        }
    }
}

impl Default for CameraSpec {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            hfov_deg: 60.0,
            fps: 15.0,
            format: CameraFormat::Rgb8,
        }
    }
}

impl CameraSpec {
    /// Diagonal field of view, degrees.
    pub fn diagonal_fov_deg(&self) -> f64 {
        let (w, h) = (self.width as f64, self.height as f64);
        let focal_px = w / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan();
        (2.0 * (w.hypot(h) / 2.0 / focal_px).atan()).to_degrees()
    }
}

/// The wind: a mean plus gusts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Wind {
    /// Mean wind speed, m/s.
    pub mean_m_s: f64,
    /// Where the wind blows FROM, degrees from North clockwise
    /// (meteorological convention): 270 is a west wind, blowing east.
    pub direction_deg: f64,
    /// Gust amplitude (standard deviation), m/s.
    pub gust_m_s: f64,
}

impl Default for Wind {
    fn default() -> Self {
        Self {
            mean_m_s: 2.0,
            direction_deg: 270.0,
            gust_m_s: 1.0,
        }
    }
}

impl Wind {
    /// Velocity of the air, NED m/s: it moves towards the opposite of
    /// `direction_deg`.
    pub fn mean_velocity_ned(&self) -> [f64; 3] {
        let from = self.direction_deg.to_radians();
        [
            -self.mean_m_s * from.cos(),
            -self.mean_m_s * from.sin(),
            0.0,
        ]
    }
}

/// The vehicle at the start of the flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleSpec {
    /// Start position, local NED metres (down = 0: on the ground).
    pub start_ned: [f64; 3],
    /// Airframe file; the SITL's built-in airframe when absent. A relative
    /// path read by [`Scenario::from_file`] is relative to the scenario
    /// file's directory.
    pub airframe: Option<PathBuf>,
}

impl Default for VehicleSpec {
    fn default() -> Self {
        Self {
            start_ned: [-10.0, 0.0, 0.0],
            airframe: None,
        }
    }
}

impl Scenario {
    /// Parse and validate a scenario.
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let s: Self = toml::from_str(text)?;
        s.validate()?;
        Ok(s)
    }

    /// Read, parse and validate a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut s = Self::from_toml_str(&text)?;
        if let Some(a) = &s.vehicle.airframe {
            if a.is_relative() {
                let dir = path.parent().unwrap_or(Path::new(""));
                s.vehicle.airframe = Some(dir.join(a));
            }
        }
        Ok(s)
    }

    /// Check every value; the first fault found is named by its field.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let p = &self.plant;
        let geo = |e: GeodesyError| {
            let field = match &*e.field {
                "lat_deg" => "plant.origin.lat",
                "lon_deg" => "plant.origin.lon",
                _ => "plant.origin.alt_m",
            };
            invalid(field, e.what, e.value)
        };
        p.origin.geo_point().validate().map_err(geo)?;
        if !(1..=MAX_ROWS).contains(&p.rows) {
            return Err(invalid("plant.rows", "between 1 and 10000", p.rows));
        }
        positive("plant.row_length_m", p.row_length_m)?;
        positive("plant.row_width_m", p.row_width_m)?;
        positive("plant.row_pitch_m", p.row_pitch_m)?;
        if p.rows > 1 && p.row_pitch_m <= p.row_width_m {
            return Err(invalid(
                "plant.row_pitch_m",
                format!(
                    "larger than plant.row_width_m ({}) or the rows overlap",
                    p.row_width_m
                ),
                p.row_pitch_m,
            ));
        }
        finite("plant.heading_deg", p.heading_deg)?;
        non_negative("plant.panel_height_m", p.panel_height_m)?;

        let m = &self.map_error;
        finite("map_error.north_m", m.north_m)?;
        finite("map_error.east_m", m.east_m)?;
        if !(m.rotation_deg.is_finite() && m.rotation_deg.abs() <= 180.0) {
            return Err(invalid(
                "map_error.rotation_deg",
                "between -180 and 180",
                m.rotation_deg,
            ));
        }

        self.gnss.validate().map_err(|e| {
            let e = e.within("gnss");
            invalid(e.field.into_owned(), e.what, e.value)
        })?;

        let c = &self.camera;
        for (field, v) in [("camera.width", c.width), ("camera.height", c.height)] {
            if !(2..=rowpilot_core::camera::MAX_SIDE).contains(&v) {
                return Err(invalid(field, "between 2 and 16384 pixels", v));
            }
        }
        if !(c.hfov_deg.is_finite() && c.hfov_deg > 1.0 && c.hfov_deg < 170.0) {
            return Err(invalid(
                "camera.hfov_deg",
                "between 1 and 170 degrees (exclusive)",
                c.hfov_deg,
            ));
        }
        let diagonal = c.diagonal_fov_deg();
        if diagonal >= MAX_DIAGONAL_FOV_DEG {
            return Err(invalid(
                "camera.hfov_deg",
                format!(
                    "small enough for a {} x {} image to see the ground in its corners \
                     (diagonal field of view {diagonal:.1} deg, at most 170)",
                    c.width, c.height
                ),
                c.hfov_deg,
            ));
        }
        positive("camera.fps", c.fps)?;

        let w = &self.wind;
        non_negative("wind.mean_m_s", w.mean_m_s)?;
        finite("wind.direction_deg", w.direction_deg)?;
        non_negative("wind.gust_m_s", w.gust_m_s)?;

        for (k, v) in self.vehicle.start_ned.iter().enumerate() {
            finite(&format!("vehicle.start_ned[{k}]"), *v)?;
        }
        let down = self.vehicle.start_ned[2];
        if down > 0.0 {
            return Err(invalid(
                "vehicle.start_ned[2]",
                "zero or negative (down: the vehicle starts on or above the ground)",
                down,
            ));
        }
        Ok(())
    }

    /// The plant as it really is, in the local NED frame.
    pub fn true_plant(&self) -> Plant {
        let p = &self.plant;
        Plant::regular(
            [0.0, 0.0],
            p.heading_deg,
            p.rows as usize,
            p.row_length_m,
            p.row_pitch_m,
            p.row_width_m,
            p.panel_height_m,
        )
    }

    /// The plant as the map has it: the true plant rotated by
    /// `map_error.rotation_deg` about the plant origin, then shifted by
    /// `map_error.north_m`, `map_error.east_m`.
    pub fn map_plant(&self) -> Plant {
        let m = &self.map_error;
        let (s, c) = m.rotation_deg.to_radians().sin_cos();
        // Clockwise seen from above in (north, east) is a positive heading
        // change: heading h maps to h + rotation.
        let moved = |[n, e]: [f64; 2]| [c * n - s * e + m.north_m, s * n + c * e + m.east_m];
        let mut plant = self.true_plant();
        for row in &mut plant.rows {
            row.start = moved(row.start);
            row.end = moved(row.end);
        }
        plant
    }

    /// The downward camera.
    ///
    /// # Panics
    /// On a scenario that fails [`Scenario::validate`] (every scenario read
    /// by [`Scenario::from_toml_str`] or [`Scenario::from_file`] passed it).
    pub fn camera(&self) -> CameraModel {
        let c = &self.camera;
        CameraModel::from_hfov(c.width, c.height, c.hfov_deg)
            .expect("the camera of a validated scenario")
    }

    /// The downward camera as an agent's configuration names it
    /// (`[camera.intrinsics]`): the agent flying this scenario must be told
    /// the camera it flies with, or every sighting is scaled by the wrong
    /// focal length and the roll it removes is wrong by as much.
    pub fn camera_config(&self) -> CameraConfig {
        let c = &self.camera;
        CameraConfig::from_hfov(c.width, c.height, c.hfov_deg)
    }

    /// The local NED frame about the plant origin.
    ///
    /// # Panics
    /// On a scenario that fails [`Scenario::validate`].
    pub fn local_frame(&self) -> LocalFrame {
        LocalFrame::new(self.plant.origin.geo_point()).expect("the origin of a validated scenario")
    }

    /// The GNSS receiver of this flight, seeded from the scenario seed.
    ///
    /// # Panics
    /// On a scenario that fails [`Scenario::validate`].
    pub fn gnss_receiver(&self) -> Gnss {
        Gnss::new(self.gnss, self.seed).expect("the GNSS of a validated scenario")
    }
}
