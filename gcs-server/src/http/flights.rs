//! Flights: the list, a flight's track, and its report (per row, the
//! cross-track over time and its RMS, the line-lost time, the corrections
//! applied).

use axum::extract::{Path, State};
use axum::routing::get;
use axum::Json;
use serde::{Deserialize, Serialize};

use super::Access::At;
use super::{ApiResult, AppState, RouteDoc};
use crate::auth::Role::Viewer;
use crate::store::{EventRow, FlightRow, TrackPoint};

pub(super) fn routes() -> Vec<RouteDoc> {
    vec![
        RouteDoc::new("get", "/api/flights", At(Viewer), "flights", get(flights))
            .returns::<Vec<FlightRow>>(),
        RouteDoc::new(
            "get",
            "/api/flights/{id}/track",
            At(Viewer),
            "a flight's downsampled track",
            get(track),
        )
        .returns::<Vec<TrackPoint>>(),
        RouteDoc::new(
            "get",
            "/api/flights/{id}/report",
            At(Viewer),
            "per-row cross-track, line-lost time, corrections applied",
            get(report),
        )
        .returns::<FlightReport>(),
    ]
}

/// A flight's report.
#[derive(Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FlightReport {
    pub flight_id: i64,
    /// The rows flown, in the order first flown.
    pub rows: Vec<RowReport>,
    /// The corrections applied (the `correction_applied` events).
    pub corrections: Vec<ReportEvent>,
    /// Every event of the flight.
    pub events: Vec<ReportEvent>,
    /// Line-lost time over all rows, s.
    pub line_lost_s: f64,
}

/// One row of a flight's report.
#[derive(Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RowReport {
    pub row_id: String,
    /// `[time_s, cross_track_m]` of every track sample on the row.
    pub cross_track: Vec<[f64; 2]>,
    /// `None` when no sample on the row had a cross-track.
    pub cross_track_rms_m: Option<f64>,
    pub line_lost_s: f64,
}

/// One event of a flight.
#[derive(Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ReportEvent {
    pub time_s: f64,
    pub kind: String,
    pub message: String,
    /// The proposal or command it refers to.
    pub ref_id: Option<String>,
}

async fn flights(State(st): State<AppState>) -> ApiResult<Json<Vec<FlightRow>>> {
    Ok(Json(st.db()?.flights()?))
}

async fn track(
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Vec<TrackPoint>>> {
    Ok(Json(st.db()?.track(id)?))
}

/// A flight's report: per row, the cross-track estimate over time and its
/// RMS, and the time the line was lost (from the 1 Hz track: each sample
/// stands for the time to the next); the corrections applied (events).
async fn report(State(st): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<FlightReport>> {
    let (track, events) = {
        let db = st.db()?;
        (db.track(id)?, db.flight_events(id)?)
    };
    Ok(Json(flight_report(id, &track, &events)))
}

/// The report of flight `id` from its track and events.
pub fn flight_report(id: i64, track: &[TrackPoint], events: &[EventRow]) -> FlightReport {
    let mut rows: Vec<RowReport> = Vec::new();
    for (i, p) in track.iter().enumerate() {
        let Some(row) = &p.row_id else {
            continue;
        };
        let dt = track.get(i + 1).map(|n| n.time_s - p.time_s).unwrap_or(0.0);
        let k = match rows.iter().position(|r| &r.row_id == row) {
            Some(k) => k,
            None => {
                rows.push(RowReport {
                    row_id: row.clone(),
                    cross_track: Vec::new(),
                    cross_track_rms_m: None,
                    line_lost_s: 0.0,
                });
                rows.len() - 1
            }
        };
        if let Some(x) = p.cross_track_m {
            rows[k].cross_track.push([p.time_s, x]);
        }
        if p.line_lost {
            rows[k].line_lost_s += dt;
        }
    }
    for r in &mut rows {
        let n = r.cross_track.len();
        r.cross_track_rms_m = (n > 0)
            .then(|| (r.cross_track.iter().map(|p| p[1] * p[1]).sum::<f64>() / n as f64).sqrt());
    }
    let event = |e: &EventRow| ReportEvent {
        time_s: e.0,
        kind: e.1.clone(),
        message: e.2.clone(),
        ref_id: e.3.clone(),
    };
    FlightReport {
        flight_id: id,
        line_lost_s: rows.iter().map(|r| r.line_lost_s).sum(),
        rows,
        corrections: events
            .iter()
            .filter(|e| e.1 == "correction_applied")
            .map(event)
            .collect(),
        events: events.iter().map(event).collect(),
    }
}
