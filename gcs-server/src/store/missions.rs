//! Missions: a plan as stored (the planner's, or one imported from
//! QGroundControl or a waypoint list), with the plant version and the
//! parameters it was planned from.

use rusqlite::params;
use schemars::JsonSchema;
use serde::Serialize;

use super::{now, Found, Result, Store};

/// A mission as stored; the API's answer is `http::missions::MissionReply`.
#[derive(Debug, Clone, Serialize)]
pub struct StoredMission {
    pub id: i64,
    pub name: String,
    pub source: String,
    pub plant_version_id: Option<i64>,
    pub params: Option<serde_json::Value>,
    pub plan: serde_json::Value,
    pub created_by: String,
    pub created_at: i64,
}

/// A mission in the list, without its plan.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct MissionSummary {
    pub id: i64,
    pub name: String,
    pub source: String,
    pub plant_version_id: Option<i64>,
    pub created_by: String,
    pub created_at: i64,
}

/// A stored mission with its JSON columns as text.
#[derive(Debug, Clone)]
pub struct RawMission {
    pub id: i64,
    pub name: String,
    pub source: String,
    pub plant_version_id: Option<i64>,
    pub params_json: Option<String>,
    pub plan_json: String,
    pub created_by: String,
    pub created_at: i64,
}

impl RawMission {
    pub fn parse(self) -> Result<StoredMission> {
        Ok(StoredMission {
            id: self.id,
            name: self.name,
            source: self.source,
            plant_version_id: self.plant_version_id,
            params: self
                .params_json
                .map(|p| serde_json::from_str(&p))
                .transpose()?,
            plan: serde_json::from_str(&self.plan_json)?,
            created_by: self.created_by,
            created_at: self.created_at,
        })
    }
}

impl Store {
    /// Stores a mission whose plan depends on its own id (the planner
    /// names the missions it makes "m<id>"): `plan(id)` runs inside the
    /// transaction, so the row never exists without its plan.
    pub fn insert_mission_with(
        &mut self,
        name: &str,
        source: &str,
        plant_version_id: Option<i64>,
        params: Option<&serde_json::Value>,
        by: &str,
        plan: impl FnOnce(i64) -> serde_json::Value,
    ) -> Result<i64> {
        let tx = self.conn.transaction()?;
        tx.execute(
            "INSERT INTO missions (name, source, plant_version_id, params_json, plan_json,
                                   created_by, created_at)
             VALUES (?1, ?2, ?3, ?4, '{}', ?5, ?6)",
            params![
                name,
                source,
                plant_version_id,
                params.map(|p| p.to_string()),
                by,
                now()
            ],
        )?;
        let id = tx.last_insert_rowid();
        tx.execute(
            "UPDATE missions SET plan_json = ?2 WHERE id = ?1",
            params![id, plan(id).to_string()],
        )?;
        tx.commit()?;
        Ok(id)
    }

    /// The id the next stored mission will most likely get (its plan is
    /// built with it, outside the store, then stored with
    /// [`Store::insert_mission_at`]).
    pub fn next_mission_id(&self) -> Result<i64> {
        Ok(self
            .conn
            .query_row("SELECT COALESCE(MAX(id), 0) + 1 FROM missions", [], |r| {
                r.get(0)
            })?)
    }

    /// Stores a mission under `id` with its plan already serialised;
    /// `false` (nothing written) when another mission took that id first.
    #[allow(clippy::too_many_arguments)]
    pub fn insert_mission_at(
        &mut self,
        id: i64,
        name: &str,
        source: &str,
        plant_version_id: Option<i64>,
        params: Option<&str>,
        by: &str,
        created_at: i64,
        plan_json: &str,
    ) -> Result<bool> {
        let n = self.conn.execute(
            "INSERT OR IGNORE INTO missions (id, name, source, plant_version_id, params_json,
                                             plan_json, created_by, created_at)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![
                id,
                name,
                source,
                plant_version_id,
                params,
                plan_json,
                by,
                created_at
            ],
        )?;
        Ok(n == 1)
    }

    /// A mission as stored, its JSON unparsed: callers parse it after
    /// letting go of the store (a large plan takes a while to parse).
    pub fn mission_raw(&self, id: i64) -> Result<RawMission> {
        self.conn
            .query_row(
                "SELECT name, source, plant_version_id, params_json, plan_json, created_by,
                        created_at FROM missions WHERE id = ?1",
                [id],
                |r| {
                    Ok(RawMission {
                        id,
                        name: r.get(0)?,
                        source: r.get(1)?,
                        plant_version_id: r.get(2)?,
                        params_json: r.get(3)?,
                        plan_json: r.get(4)?,
                        created_by: r.get(5)?,
                        created_at: r.get(6)?,
                    })
                },
            )
            .found("mission", id)
    }

    pub fn mission(&self, id: i64) -> Result<StoredMission> {
        self.mission_raw(id)?.parse()
    }

    /// Missions, newest first, without their plans.
    pub fn list_missions(&self) -> Result<Vec<MissionSummary>> {
        self.select(
            "SELECT id, name, source, plant_version_id, created_by, created_at
             FROM missions ORDER BY id DESC",
            [],
            |r| {
                Ok(MissionSummary {
                    id: r.get(0)?,
                    name: r.get(1)?,
                    source: r.get(2)?,
                    plant_version_id: r.get(3)?,
                    created_by: r.get(4)?,
                    created_at: r.get(5)?,
                })
            },
        )
    }
}
