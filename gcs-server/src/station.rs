//! The station file (`rowpilot-gcs serve --config FILE`): one TOML file
//! for what the station is configured with beyond its flags — the map's
//! tile source (`[imagery]`, served by [`crate::imagery`]), the map's home
//! view (`[map]`) and the Zenoh session (`[zenoh]`, as the agent's).

use anyhow::Context;
use serde::Deserialize;

use crate::imagery::TileSource;

/// The station file (`rowpilot-gcs serve --config FILE`, TOML): the tile
/// source, the map's home view and the Zenoh session. Every table is
/// optional.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationFile {
    /// The map's tile source; none: the map shows a metric grid (and the
    /// orthophotos imported).
    pub imagery: Option<TileSource>,
    #[serde(default)]
    pub map: MapConfig,
    /// The Zenoh session, as the agent's `[zenoh]` table (endpoints,
    /// `[zenoh.auth]`); none: an open peer on loopback.
    pub zenoh: Option<rowpilot_bus::BusConfig>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapConfig {
    /// Where the map opens when there is neither a plant nor a vehicle.
    pub home: Option<Home>,
}

#[derive(Debug, Clone, Copy, serde::Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Home {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default = "default_home_zoom")]
    pub zoom: f64,
}

fn default_home_zoom() -> f64 {
    16.0
}

impl StationFile {
    /// Reads and checks a station file.
    pub fn load(path: &std::path::Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let f: StationFile =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        f.validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        if let Some(z) = &f.zenoh {
            z.validate()
                .with_context(|| format!("{}", path.display()))?;
        }
        Ok(f)
    }

    pub fn validate(&self) -> Result<(), String> {
        if let Some(s) = &self.imagery {
            s.validate()?;
        }
        if let Some(h) = &self.map.home {
            if !(-85.0..=85.0).contains(&h.lat_deg) || !(-180.0..=180.0).contains(&h.lon_deg) {
                return Err(format!(
                    "map.home: ({}, {}) is not a latitude in [-85, 85] and a longitude in [-180, 180]",
                    h.lat_deg, h.lon_deg
                ));
            }
            if !(1.0..=22.0).contains(&h.zoom) {
                return Err(format!("map.home.zoom: {} is not in [1, 22]", h.zoom));
            }
        }
        Ok(())
    }
}
