//! Flights: a mission sent to a vehicle, from its start to the agent's
//! report that it is done, with the track the vehicle flew (telemetry kept
//! at 1 Hz) and the events it reported on the way.

use rowpilot_core::GeoPoint;
use rusqlite::params;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{not_found, now, Result, Store};

/// A stored event: (time_s, kind, message, ref_id).
pub type EventRow = (f64, String, String, Option<String>);

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct FlightRow {
    pub id: i64,
    pub vehicle_id: String,
    pub mission_id: Option<i64>,
    pub started_at: i64,
    pub ended_at: Option<i64>,
    pub state: String,
}

/// One telemetry sample of a flight's track (1 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrackPoint {
    pub time_s: f64,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub alt_m: Option<f64>,
    /// North, east, down in the mission's frame, m.
    pub ned: [f64; 3],
    pub row_id: Option<String>,
    pub cross_track_m: Option<f64>,
    pub line_lost: bool,
}

impl Store {
    pub fn start_flight(&mut self, vehicle_id: &str, mission_id: Option<i64>) -> Result<i64> {
        self.conn.execute(
            "INSERT INTO flights (vehicle_id, mission_id, started_at) VALUES (?1, ?2, ?3)",
            params![vehicle_id, mission_id, now()],
        )?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Closes a flight (the agent reported its mission done).
    pub fn end_flight(&mut self, flight_id: i64, state: &str) -> Result<()> {
        self.conn.execute(
            "UPDATE flights SET ended_at = ?2, state = ?3 WHERE id = ?1 AND ended_at IS NULL",
            params![flight_id, now(), state],
        )?;
        Ok(())
    }

    pub fn flights(&self) -> Result<Vec<FlightRow>> {
        self.select(
            "SELECT id, vehicle_id, mission_id, started_at, ended_at, state
             FROM flights ORDER BY id DESC",
            [],
            |r| {
                Ok(FlightRow {
                    id: r.get(0)?,
                    vehicle_id: r.get(1)?,
                    mission_id: r.get(2)?,
                    started_at: r.get(3)?,
                    ended_at: r.get(4)?,
                    state: r.get(5)?,
                })
            },
        )
    }

    /// Whether flight `id` exists (a NotFound otherwise).
    pub fn flight_exists(&self, id: i64) -> Result<()> {
        let found: bool = self.conn.query_row(
            "SELECT EXISTS (SELECT 1 FROM flights WHERE id = ?1)",
            [id],
            |r| r.get(0),
        )?;
        if found {
            Ok(())
        } else {
            Err(not_found("flight", id))
        }
    }

    /// One downsampled telemetry point of a flight; a second point with
    /// the same time is ignored (the bus may deliver twice).
    #[allow(clippy::too_many_arguments)]
    pub fn add_track_point(
        &mut self,
        flight_id: i64,
        time_s: f64,
        geo: Option<GeoPoint>,
        ned: [f64; 3],
        row_id: Option<&str>,
        cross_track_m: Option<f64>,
        line_lost: bool,
    ) -> Result<()> {
        self.conn.execute(
            "INSERT OR IGNORE INTO telemetry (flight_id, time_s, lat, lon, alt, north, east, down,
                                              row_id, cross_track_m, line_lost)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
            params![
                flight_id,
                time_s,
                geo.map(|g| g.lat_deg),
                geo.map(|g| g.lon_deg),
                geo.map(|g| g.alt_m),
                ned[0],
                ned[1],
                ned[2],
                row_id,
                cross_track_m,
                line_lost
            ],
        )?;
        Ok(())
    }

    /// A flight's track, oldest first.
    pub fn track(&self, flight_id: i64) -> Result<Vec<TrackPoint>> {
        self.flight_exists(flight_id)?;
        self.select(
            "SELECT time_s, lat, lon, alt, north, east, down, row_id, cross_track_m, line_lost
             FROM telemetry WHERE flight_id = ?1 ORDER BY time_s",
            [flight_id],
            |r| {
                Ok(TrackPoint {
                    time_s: r.get(0)?,
                    lat_deg: r.get(1)?,
                    lon_deg: r.get(2)?,
                    alt_m: r.get(3)?,
                    ned: [r.get(4)?, r.get(5)?, r.get(6)?],
                    row_id: r.get(7)?,
                    cross_track_m: r.get(8)?,
                    line_lost: r.get(9)?,
                })
            },
        )
    }

    /// An event a vehicle reported, with the flight it belongs to when one
    /// is under way.
    pub fn add_event(
        &mut self,
        vehicle_id: &str,
        flight_id: Option<i64>,
        e: &rowpilot_core::protocol::Event,
    ) -> Result<()> {
        let kind = serde_json::to_value(e.kind)?;
        self.conn.execute(
            "INSERT INTO events (vehicle_id, flight_id, time_s, kind, message, ref_id, received_at)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![
                vehicle_id,
                flight_id,
                e.time_s,
                kind.as_str().unwrap_or("info"),
                e.message,
                e.ref_id,
                now()
            ],
        )?;
        Ok(())
    }

    /// A flight's events as `(time_s, kind, message, ref_id)`, in order.
    pub fn flight_events(&self, flight_id: i64) -> Result<Vec<EventRow>> {
        self.flight_exists(flight_id)?;
        self.select(
            "SELECT time_s, kind, message, ref_id FROM events WHERE flight_id = ?1
             ORDER BY time_s, id",
            [flight_id],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
        )
    }
}
