//! Rows as the map draws them and the rows table shows them: every answer
//! that carries rows for display carries each with its footprint in WGS84,
//! its length and its heading, from core's geodesy, so that the browser
//! has no geodesy of its own to drift from the one missions are planned
//! and flown with.

use rowpilot_core::{GeoPoint, LocalFrame, Row};
use serde::Serialize;

use super::{ApiError, ApiResult};
use crate::store::PlantVersion;

/// A row with what the map and the rows table show of it.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct RowOnMap {
    #[serde(flatten)]
    pub row: Row,
    /// The footprint's corners in WGS84: along the left edge (looking
    /// from start to end) from start to end, then back along the right
    /// edge.
    pub outline: [GeoPoint; 4],
    /// Centre line length, metres.
    pub length_m: f64,
    /// Heading of start -> end, degrees clockwise from North, in [0, 360).
    pub heading_deg: f64,
}

/// Rows in the local NED frame about `origin`, as the map draws them.
pub fn on_map(origin: GeoPoint, rows: Vec<Row>) -> ApiResult<Vec<RowOnMap>> {
    // Stored reference points are checked on the way in: a bad one here
    // is the store's fault, not the caller's.
    let frame = LocalFrame::new(origin)
        .map_err(|e| ApiError::internal(format!("reference point of stored rows: {e}")))?;
    Ok(rows
        .into_iter()
        .map(|row| RowOnMap {
            outline: row.outline(&frame),
            length_m: row.length_m(),
            heading_deg: row.heading_deg(),
            row,
        })
        .collect())
}

/// A plant version's content as the map draws it.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct ContentOnMap {
    /// The reference point: the origin of the rows' NED frame.
    pub origin: GeoPoint,
    pub rows: Vec<RowOnMap>,
}

/// A plant version as the API answers it: the store's version, its rows
/// as the map draws them.
pub type PlantVersionReply = PlantVersion<ContentOnMap>;

/// The answer for a stored plant version.
pub fn version_on_map(v: PlantVersion) -> ApiResult<PlantVersionReply> {
    v.try_map(|c| {
        Ok(ContentOnMap {
            rows: on_map(c.origin, c.rows)?,
            origin: c.origin,
        })
    })
}
