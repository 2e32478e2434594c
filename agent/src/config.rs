//! The agent's configuration file (TOML): every table, every default.
//!
//! It owns [`AgentConfig`] and its validation. Each field has a default
//! that flies the SITL's example scenario, so an empty file is a working
//! configuration; unknown fields are refused, and a bad value is refused
//! with its table and field named (`guidance.pi.kp must be ...`). The
//! example with every field and its meaning is `agent/agent.example.toml`,
//! which a test reads back.

use std::path::Path;

use rowpilot_bus::BusConfig;
use rowpilot_core::protocol::VehicleId;
use rowpilot_core::{CameraConfig, CameraModel};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::guidance::GuidanceConfig;
use crate::link::LinkConfig;
use crate::source::SourceConfig;
use crate::vision::DetectorConfig;

/// Why a configuration was refused.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{field}: {what}")]
    Field { field: String, what: String },
}

fn field(field: impl Into<String>, what: impl std::fmt::Display) -> ConfigError {
    ConfigError::Field {
        field: field.into(),
        what: what.to_string(),
    }
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// The vehicle's id in every Zenoh key (`rowpilot/<vehicle>/...`).
    pub vehicle: String,
    pub mavlink: LinkConfig,
    pub zenoh: BusConfig,
    pub camera: CameraSection,
    pub detector: DetectorConfig,
    pub guidance: GuidanceConfig,
    pub corrections: CorrectionConfig,
    pub publish: PublishConfig,
    pub safety: SafetyConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            vehicle: "sitl".into(),
            mavlink: LinkConfig::default(),
            zenoh: BusConfig::default(),
            camera: CameraSection::default(),
            detector: DetectorConfig::default(),
            guidance: GuidanceConfig::default(),
            corrections: CorrectionConfig::default(),
            publish: PublishConfig::default(),
            safety: SafetyConfig::default(),
        }
    }
}

/// The downward camera: where frames come from and what lens made them.
/// It is mounted looking straight down with image-up = body-forward
/// (docs/design.md); `yaw_offset_deg = 180` is the same camera mounted the other
/// way round (image-up = body-backward), as cable routing often makes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// Use the camera. `false` flies the mission on the map alone (the
    /// comparison of `sitl-bench --vision off`).
    pub enabled: bool,
    pub source: SourceConfig,
    /// Intrinsics (core camera model): size, focal length as one of
    /// focal_px / focal_mm (+ pixel_pitch_um) / hfov_deg, principal point,
    /// k1/k2. Frames of another size are scaled to it.
    pub intrinsics: CameraConfig,
    /// Rotation of image-up from body-forward, degrees: 0 or 180. (A camera
    /// turned by 90 degrees swaps the image's sides, which the intrinsics
    /// would have to say too; not supported.)
    pub yaw_offset_deg: f64,
}

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            enabled: true,
            source: SourceConfig::Zenoh,
            // The SITL example scenario's camera.
            intrinsics: CameraConfig::from_hfov(640, 480, 60.0),
            yaw_offset_deg: 0.0,
        }
    }
}

/// How plant-level map corrections are handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CorrectionMode {
    /// A correction larger than `auto_limit_m` waits for the operator's
    /// decision (the default: the map is the operator's).
    #[default]
    Approval,
    /// Applied as soon as confident, within `max_correction_m`.
    Auto,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CorrectionConfig {
    pub mode: CorrectionMode,
    /// In approval mode, corrections up to this (largest displacement at a
    /// row point, metres) are applied without asking.
    pub auto_limit_m: f64,
    /// Never apply a correction that moves a row point further than this,
    /// whatever is decided: a larger one is scaled down to it.
    pub max_correction_m: f64,
    /// Rows flown before a proposal is made.
    pub min_rows: usize,
    /// Largest one-sigma uncertainty of the across-row offset for a
    /// proposal, metres.
    pub max_sigma_m: f64,
    /// ... and of the rotation, degrees.
    pub max_sigma_deg: f64,
    /// A new proposal is published when the estimate moved by more than
    /// this since the last one, metres.
    pub republish_m: f64,
}

impl Default for CorrectionConfig {
    fn default() -> Self {
        Self {
            mode: CorrectionMode::Approval,
            auto_limit_m: 0.5,
            max_correction_m: 15.0,
            min_rows: 1,
            max_sigma_m: 0.5,
            max_sigma_deg: 1.0,
            republish_m: 0.3,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PublishConfig {
    /// Telemetry rate, Hz of vehicle time.
    pub telemetry_hz: f64,
    /// Overlay frames (JPEG with the detection attached), Hz of frame time;
    /// 0 publishes none.
    pub overlay_hz: f64,
    /// Width of the overlay JPEG, pixels (the frame is scaled down to it).
    pub overlay_width: u32,
    /// JPEG quality, 1..=100.
    pub jpeg_quality: u8,
}

impl Default for PublishConfig {
    fn default() -> Self {
        Self {
            telemetry_hz: 10.0,
            overlay_hz: 5.0,
            overlay_width: 320,
            jpeg_quality: 70,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Set-points never leave the box around the mission's rows (with their
    /// run-in and run-out) and home, widened by this, metres.
    pub geofence_margin_m: f64,
    /// Highest set-point above home, metres.
    pub max_height_m: f64,
    /// Set-point stream rate, Hz of vehicle time (PX4 needs > 2 Hz).
    pub setpoint_hz: f64,
    /// Speed of the transit between rows and to the first row, m/s.
    pub transit_speed_m_s: f64,
    /// Position error at which a waypoint (take-off, run-in point) counts
    /// as reached, metres.
    pub acceptance_m: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            geofence_margin_m: 20.0,
            max_height_m: 60.0,
            setpoint_hz: 20.0,
            transit_speed_m_s: 4.0,
            acceptance_m: 1.0,
        }
    }
}

impl AgentConfig {
    /// Reads and checks the file at `path`.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.display().to_string(),
                message,
            },
            other => other,
        })
    }

    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: "config".into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn vehicle_id(&self) -> VehicleId {
        VehicleId::new(self.vehicle.clone()).expect("validated")
    }

    /// The camera model of the intrinsics.
    pub fn camera_model(&self) -> CameraModel {
        CameraModel::from_config(&self.camera.intrinsics).expect("validated")
    }

    /// Every check, the first fault named by its field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        VehicleId::new(self.vehicle.clone()).map_err(|e| field("vehicle", e))?;
        self.mavlink.validate().map_err(|e| field("mavlink", e))?;
        self.zenoh.validate().map_err(|e| field("zenoh", e))?;
        if let Some(user) = self.zenoh.auth.as_ref().and_then(|a| a.user.as_ref()) {
            // The station lets a user publish only under rowpilot/<user>/:
            // any other name would leave every publication dropped.
            if *user != self.vehicle {
                return Err(field(
                    "zenoh.auth.user",
                    format!(
                        "{user:?} is not this vehicle's id {:?}: the station lets a user \
                         publish only under rowpilot/<user>/",
                        self.vehicle
                    ),
                ));
            }
        }
        CameraModel::from_config(&self.camera.intrinsics)
            .map_err(|e| field("camera.intrinsics", e))?;
        if ![0.0, 180.0].contains(&self.camera.yaw_offset_deg) {
            return Err(field(
                "camera.yaw_offset_deg",
                format!("must be 0 or 180, got {}", self.camera.yaw_offset_deg),
            ));
        }
        self.detector.validate().map_err(|e| field("detector", e))?;
        self.guidance.validate().map_err(|e| field("guidance", e))?;
        let c = &self.corrections;
        let pos = |name: &str, v: f64, max: f64| {
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(())
            } else {
                Err(field(name, format!("must be in (0, {max}], got {v}")))
            }
        };
        pos("corrections.max_correction_m", c.max_correction_m, 100.0)?;
        if !(c.auto_limit_m.is_finite() && (0.0..=c.max_correction_m).contains(&c.auto_limit_m)) {
            return Err(field(
                "corrections.auto_limit_m",
                format!(
                    "must be in [0, max_correction_m = {}], got {}",
                    c.max_correction_m, c.auto_limit_m
                ),
            ));
        }
        pos("corrections.max_sigma_m", c.max_sigma_m, 100.0)?;
        pos("corrections.max_sigma_deg", c.max_sigma_deg, 90.0)?;
        pos("corrections.republish_m", c.republish_m, 100.0)?;
        if c.min_rows == 0 {
            return Err(field("corrections.min_rows", "must be at least 1"));
        }
        let p = &self.publish;
        pos("publish.telemetry_hz", p.telemetry_hz, 100.0)?;
        if !(p.overlay_hz.is_finite() && (0.0..=30.0).contains(&p.overlay_hz)) {
            return Err(field(
                "publish.overlay_hz",
                format!("must be in [0, 30], got {}", p.overlay_hz),
            ));
        }
        if !(32..=4096).contains(&p.overlay_width) {
            return Err(field(
                "publish.overlay_width",
                format!("must be in [32, 4096], got {}", p.overlay_width),
            ));
        }
        if !(1..=100).contains(&p.jpeg_quality) {
            return Err(field(
                "publish.jpeg_quality",
                format!("must be in [1, 100], got {}", p.jpeg_quality),
            ));
        }
        let s = &self.safety;
        pos("safety.geofence_margin_m", s.geofence_margin_m, 1000.0)?;
        pos("safety.max_height_m", s.max_height_m, 500.0)?;
        if !(s.setpoint_hz.is_finite() && s.setpoint_hz > 2.0 && s.setpoint_hz <= 100.0) {
            return Err(field(
                "safety.setpoint_hz",
                format!(
                    "must be in (2, 100] (PX4 leaves offboard at 2 Hz), got {}",
                    s.setpoint_hz
                ),
            ));
        }
        pos("safety.transit_speed_m_s", s.transit_speed_m_s, 20.0)?;
        pos("safety.acceptance_m", s.acceptance_m, 20.0)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_the_default_and_the_example_parses() {
        let c = AgentConfig::from_toml_str("").unwrap();
        assert_eq!(c, AgentConfig::default());
        let example = include_str!("../agent.example.toml");
        let e = AgentConfig::from_toml_str(example).unwrap();
        assert_eq!(
            e,
            AgentConfig::default(),
            "the example documents the defaults"
        );
    }

    #[test]
    fn bad_values_are_named() {
        let cases = [
            ("vehicle = \"a/b\"", "vehicle"),
            ("[mavlink]\nurl = \"tcp:x\"", "mavlink"),
            ("[zenoh]\nconnect = [\"udp:1\"]", "zenoh.connect"),
            (
                "[camera.intrinsics]\nwidth = 0\nheight = 480\nhfov_deg = 60.0",
                "camera.intrinsics",
            ),
            ("[camera]\nyaw_offset_deg = 45.0", "camera.yaw_offset_deg"),
            (
                "[corrections]\nauto_limit_m = 50.0",
                "corrections.auto_limit_m",
            ),
            ("[publish]\njpeg_quality = 0", "publish.jpeg_quality"),
            ("[safety]\nsetpoint_hz = 2.0", "safety.setpoint_hz"),
        ];
        for (text, name) in cases {
            let e = AgentConfig::from_toml_str(text).unwrap_err().to_string();
            assert!(e.contains(name), "{text:?} gave {e:?}");
        }
        let e = AgentConfig::from_toml_str("[safety]\nspeed = 3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field") && e.contains("speed"), "{e}");
        let e = AgentConfig::from_file(Path::new("/nonexistent/agent.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/agent.toml"), "{e}");
    }

    #[test]
    fn zenoh_auth_is_checked_with_its_files() {
        let dir = tempfile::tempdir().unwrap();
        let pw = dir.path().join("uav-1.password");
        std::fs::write(&pw, "secret\n").unwrap();
        let text = |user: &str, file: &Path| {
            format!(
                "vehicle = \"uav-1\"\n[zenoh]\nlisten = []\n[zenoh.auth]\nuser = \"{user}\"\n\
                 password_file = {:?}\n",
                file.to_str().unwrap()
            )
        };
        let c = AgentConfig::from_toml_str(&text("uav-1", &pw)).unwrap();
        assert_eq!(c.zenoh.auth.unwrap().user.as_deref(), Some("uav-1"));
        let e = AgentConfig::from_toml_str(&text("uav-2", &pw))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("zenoh.auth.user") && e.contains("not this vehicle's id"),
            "{e}"
        );
        let missing = dir.path().join("missing");
        let e = AgentConfig::from_toml_str(&text("uav-1", &missing))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("zenoh.auth.password_file: cannot read") && e.contains("missing"),
            "{e}"
        );
    }
}
