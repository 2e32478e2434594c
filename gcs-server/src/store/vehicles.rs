//! Vehicles: each one the station has heard of or sent a mission to, when
//! it was first and last seen, and whether it is alive now.

use rusqlite::params;
use schemars::JsonSchema;
use serde::Serialize;

use super::{now, Result, Store};

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct VehicleRow {
    pub id: String,
    pub first_seen: i64,
    pub last_seen: i64,
    pub alive: bool,
}

impl Store {
    /// Records that a vehicle is alive (or gone).
    pub fn vehicle_seen(&mut self, id: &str, alive: bool) -> Result<()> {
        let t = now();
        self.conn.execute(
            "INSERT INTO vehicles (id, first_seen, last_seen, alive) VALUES (?1, ?2, ?2, ?3)
             ON CONFLICT (id) DO UPDATE SET last_seen = ?2, alive = ?3",
            params![id, t, alive],
        )?;
        Ok(())
    }

    /// Makes sure a vehicle row exists (a mission may be sent to a vehicle
    /// not discovered yet), leaving its liveliness as it is.
    pub fn vehicle_seen_if_new(&mut self, id: &str) -> Result<()> {
        self.conn.execute(
            "INSERT OR IGNORE INTO vehicles (id, first_seen, last_seen, alive) VALUES (?1, ?2, ?2, 0)",
            params![id, now()],
        )?;
        Ok(())
    }

    pub fn vehicles(&self) -> Result<Vec<VehicleRow>> {
        self.select(
            "SELECT id, first_seen, last_seen, alive FROM vehicles ORDER BY id",
            [],
            |r| {
                Ok(VehicleRow {
                    id: r.get(0)?,
                    first_seen: r.get(1)?,
                    last_seen: r.get(2)?,
                    alive: r.get(3)?,
                })
            },
        )
    }
}
