//! The ground station's store: one SQLite file in WAL mode.
//!
//! It owns the schema and its versioned migrations (the `schema_version`
//! table; every pending migration runs at open, each in its own transaction,
//! so a failed one leaves the file at the last good version), and every read
//! and write the server does. Changes that span rows (a plant and its first
//! version, a decision and its proposal's status) run in one transaction:
//! a refused or interrupted request leaves nothing half-written.
//!
//! Times are Unix seconds (UTC) as integers; structured values that the
//! server never queries inside (rows, plan parameters, waypoints) are JSON
//! text.

use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use rowpilot_core::{GeoPoint, Row};
use rusqlite::{params, Connection, OptionalExtension, Transaction};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Sqlite(#[from] rusqlite::Error),
    #[error("database holds schema version {found}, newer than this build's {known}")]
    TooNew { found: i64, known: i64 },
    #[error("{what} {id} not found")]
    NotFound { what: &'static str, id: String },
    #[error("{0}")]
    Conflict(String),
    #[error("stored JSON is unreadable: {0}")]
    Json(#[from] serde_json::Error),
}

pub type Result<T> = std::result::Result<T, StoreError>;

/// A stored event: (time_s, kind, message, ref_id).
pub type EventRow = (f64, String, String, Option<String>);

/// The migrations, in order; migration `i` brings the schema to version
/// `i + 1`. Never edit one that has shipped: add a new one.
const MIGRATIONS: &[&str] = &[
    // 1: the first schema.
    r#"
    CREATE TABLE plants (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        created_at INTEGER NOT NULL
    );
    CREATE TABLE plant_versions (
        id INTEGER PRIMARY KEY,
        plant_id INTEGER NOT NULL REFERENCES plants(id),
        version INTEGER NOT NULL,
        origin_lat REAL NOT NULL,
        origin_lon REAL NOT NULL,
        origin_alt REAL NOT NULL,
        rows_json TEXT NOT NULL,
        note TEXT NOT NULL DEFAULT '',
        created_by TEXT NOT NULL DEFAULT '',
        created_at INTEGER NOT NULL,
        UNIQUE (plant_id, version)
    );
    CREATE TABLE missions (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        source TEXT NOT NULL CHECK (source IN ('planner', 'qgc_plan', 'wpl')),
        plant_version_id INTEGER REFERENCES plant_versions(id),
        params_json TEXT,
        plan_json TEXT NOT NULL,
        created_by TEXT NOT NULL DEFAULT '',
        created_at INTEGER NOT NULL
    );
    CREATE TABLE vehicles (
        id TEXT PRIMARY KEY,
        first_seen INTEGER NOT NULL,
        last_seen INTEGER NOT NULL,
        alive INTEGER NOT NULL DEFAULT 0
    );
    CREATE TABLE flights (
        id INTEGER PRIMARY KEY,
        vehicle_id TEXT NOT NULL REFERENCES vehicles(id),
        mission_id INTEGER REFERENCES missions(id),
        started_at INTEGER NOT NULL,
        ended_at INTEGER,
        state TEXT NOT NULL DEFAULT 'sent'
    );
    CREATE TABLE telemetry (
        flight_id INTEGER NOT NULL REFERENCES flights(id),
        time_s REAL NOT NULL,
        lat REAL, lon REAL, alt REAL,
        north REAL NOT NULL, east REAL NOT NULL, down REAL NOT NULL,
        row_id TEXT,
        cross_track_m REAL,
        line_lost INTEGER NOT NULL DEFAULT 0,
        PRIMARY KEY (flight_id, time_s)
    );
    CREATE TABLE events (
        id INTEGER PRIMARY KEY,
        vehicle_id TEXT NOT NULL,
        flight_id INTEGER REFERENCES flights(id),
        time_s REAL NOT NULL,
        kind TEXT NOT NULL,
        message TEXT NOT NULL,
        ref_id TEXT,
        received_at INTEGER NOT NULL
    );
    CREATE TABLE proposals (
        id INTEGER PRIMARY KEY,
        vehicle_id TEXT NOT NULL,
        proposal_id TEXT NOT NULL,
        mission_id TEXT NOT NULL,
        flight_id INTEGER REFERENCES flights(id),
        payload_json TEXT NOT NULL,
        status TEXT NOT NULL DEFAULT 'pending'
            CHECK (status IN ('pending', 'approved', 'rejected')),
        received_at INTEGER NOT NULL,
        UNIQUE (vehicle_id, proposal_id)
    );
    CREATE TABLE decisions (
        id INTEGER PRIMARY KEY,
        proposal INTEGER NOT NULL UNIQUE REFERENCES proposals(id),
        approved INTEGER NOT NULL,
        comment TEXT NOT NULL DEFAULT '',
        operator TEXT NOT NULL,
        decided_at INTEGER NOT NULL,
        published_at INTEGER,
        acknowledged_at INTEGER,
        corrected_plant_version INTEGER REFERENCES plant_versions(id)
    );
    CREATE TABLE users (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        role TEXT NOT NULL CHECK (role IN ('viewer', 'operator', 'admin')),
        password_hash TEXT NOT NULL,
        created_at INTEGER NOT NULL
    );
    CREATE TABLE tokens (
        token_sha256 TEXT PRIMARY KEY,
        user_id INTEGER NOT NULL REFERENCES users(id) ON DELETE CASCADE,
        kind TEXT NOT NULL CHECK (kind IN ('session', 'bearer')),
        created_at INTEGER NOT NULL,
        expires_at INTEGER NOT NULL
    );
    "#,
    // 2: map imagery (imagery/): tiles fetched from the configured source
    // or cut from an imported orthophoto, kept so that a field without
    // internet still has its map. `source` is `xyz:<URL template>` (a new
    // template never serves the old one's tiles) or `ortho:<id>`.
    r#"
    CREATE TABLE tiles (
        source TEXT NOT NULL,
        z INTEGER NOT NULL,
        x INTEGER NOT NULL,
        y INTEGER NOT NULL,
        content_type TEXT NOT NULL,
        data BLOB NOT NULL,
        fetched_at INTEGER NOT NULL,
        PRIMARY KEY (source, z, x, y)
    ) WITHOUT ROWID;
    CREATE TABLE orthophotos (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        crs TEXT NOT NULL,
        width_px INTEGER NOT NULL,
        height_px INTEGER NOT NULL,
        west REAL NOT NULL, south REAL NOT NULL,
        east REAL NOT NULL, north REAL NOT NULL,
        min_zoom INTEGER NOT NULL,
        max_zoom INTEGER NOT NULL,
        created_by TEXT NOT NULL DEFAULT '',
        created_at INTEGER NOT NULL
    );
    "#,
];

/// Unix seconds now.
pub fn now() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0)
}

/// A plant version's content: the reference point and the rows in the
/// local NED frame about it (core's model, what missions are planned on).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlantContent {
    pub origin: GeoPoint,
    pub rows: Vec<Row>,
}

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct PlantSummary {
    pub id: i64,
    pub name: String,
    pub created_at: i64,
    pub latest_version: i64,
    pub rows: usize,
}

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct PlantVersion {
    /// The version's own id (what missions refer to).
    pub id: i64,
    pub plant_id: i64,
    /// 1, 2, ... per plant.
    pub version: i64,
    pub note: String,
    pub created_by: String,
    pub created_at: i64,
    #[serde(flatten)]
    pub content: PlantContent,
}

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

/// Where a proposal stands, as the `status` column holds it.
#[derive(JsonSchema)]
#[serde(rename_all = "snake_case")]
#[allow(dead_code)] // a schema: the column is read as text
enum ProposalStatus {
    Pending,
    Approved,
    Rejected,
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

/// A plant version with its rows as JSON text.
#[derive(Debug, Clone)]
pub struct RawPlantVersion {
    pub id: i64,
    pub plant_id: i64,
    pub version: i64,
    pub origin: GeoPoint,
    pub rows_json: String,
    pub note: String,
    pub created_by: String,
    pub created_at: i64,
}

impl RawPlantVersion {
    pub fn parse(self) -> Result<PlantVersion> {
        Ok(PlantVersion {
            id: self.id,
            plant_id: self.plant_id,
            version: self.version,
            note: self.note,
            created_by: self.created_by,
            created_at: self.created_at,
            content: PlantContent {
                origin: self.origin,
                rows: serde_json::from_str(&self.rows_json)?,
            },
        })
    }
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

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct VehicleRow {
    pub id: String,
    pub first_seen: i64,
    pub last_seen: i64,
    pub alive: bool,
}

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct FlightRow {
    pub id: i64,
    pub vehicle_id: String,
    pub mission_id: Option<i64>,
    pub started_at: i64,
    pub ended_at: Option<i64>,
    pub state: String,
}

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct ProposalRow {
    pub id: i64,
    pub vehicle_id: String,
    pub proposal_id: String,
    pub mission_id: String,
    pub flight_id: Option<i64>,
    #[schemars(with = "rowpilot_core::protocol::Proposal")]
    pub proposal: serde_json::Value,
    #[schemars(with = "ProposalStatus")]
    pub status: String,
    pub received_at: i64,
    pub decision: Option<DecisionRow>,
}

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct DecisionRow {
    pub id: i64,
    pub proposal: i64,
    pub approved: bool,
    pub comment: String,
    pub operator: String,
    pub decided_at: i64,
    pub published_at: Option<i64>,
    pub acknowledged_at: Option<i64>,
    pub corrected_plant_version: Option<i64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct UserRow {
    pub id: i64,
    pub name: String,
    pub role: String,
    #[serde(skip)]
    pub password_hash: String,
}

/// The store: one connection (SQLite serialises writers anyway; the
/// server's requests are short).
pub struct Store {
    conn: Connection,
}

impl Store {
    /// Opens (creating when absent) the file and brings its schema up to
    /// date.
    pub fn open(path: &Path) -> Result<Self> {
        let conn = Connection::open(path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        // NORMAL is durable against a killed process in WAL mode (only a
        // power cut can lose the last transactions); FULL also syncs the WAL
        // on every commit, which decisions deserve.
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let mut store = Self { conn };
        store.migrate()?;
        Ok(store)
    }

    /// The schema version the file is at.
    pub fn schema_version(&self) -> Result<i64> {
        Ok(self.conn.query_row(
            "SELECT COALESCE(MAX(version), 0) FROM schema_version",
            [],
            |r| r.get(0),
        )?)
    }

    fn migrate(&mut self) -> Result<()> {
        self.conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS schema_version (
                version INTEGER PRIMARY KEY, applied_at INTEGER NOT NULL)",
        )?;
        let known = MIGRATIONS.len() as i64;
        let found = self.schema_version()?;
        if found > known {
            return Err(StoreError::TooNew { found, known });
        }
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(found as usize) {
            let tx = self.conn.transaction()?;
            tx.execute_batch(sql)?;
            tx.execute(
                "INSERT INTO schema_version (version, applied_at) VALUES (?1, ?2)",
                params![i as i64 + 1, now()],
            )?;
            tx.commit()?;
        }
        Ok(())
    }

    // ---- plants ----

    /// A new plant with its version 1.
    pub fn create_plant(
        &mut self,
        name: &str,
        content: &PlantContent,
        note: &str,
        by: &str,
    ) -> Result<PlantVersion> {
        let tx = self.conn.transaction()?;
        tx.execute(
            "INSERT INTO plants (name, created_at) VALUES (?1, ?2)",
            params![name, now()],
        )?;
        let plant_id = tx.last_insert_rowid();
        let id = insert_version(&tx, plant_id, 1, content, note, by)?;
        tx.commit()?;
        self.plant_version(id)
    }

    /// A new version of an existing plant (the old ones stay).
    pub fn add_plant_version(
        &mut self,
        plant_id: i64,
        content: &PlantContent,
        note: &str,
        by: &str,
    ) -> Result<PlantVersion> {
        let tx = self.conn.transaction()?;
        let latest: Option<i64> = tx
            .query_row(
                "SELECT MAX(version) FROM plant_versions WHERE plant_id = ?1",
                [plant_id],
                |r| r.get(0),
            )
            .optional()?
            .flatten();
        let Some(latest) = latest else {
            return Err(StoreError::NotFound {
                what: "plant",
                id: plant_id.to_string(),
            });
        };
        let id = insert_version(&tx, plant_id, latest + 1, content, note, by)?;
        tx.commit()?;
        self.plant_version(id)
    }

    pub fn list_plants(&self) -> Result<Vec<PlantSummary>> {
        // The row count comes from SQLite's JSON functions: parsing every
        // plant's rows here would hold the store for as long as that takes.
        let mut st = self.conn.prepare(
            "SELECT p.id, p.name, p.created_at, v.version, json_array_length(v.rows_json)
             FROM plants p JOIN plant_versions v ON v.plant_id = p.id
             WHERE v.version = (SELECT MAX(version) FROM plant_versions WHERE plant_id = p.id)
             ORDER BY p.id",
        )?;
        let rows = st.query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, i64>(3)?,
                r.get::<_, i64>(4)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, name, created_at, latest_version, rows) = row?;
            out.push(PlantSummary {
                id,
                name,
                created_at,
                latest_version,
                rows: rows.max(0) as usize,
            });
        }
        Ok(out)
    }

    /// Every version of a plant, oldest first.
    pub fn plant_versions(&self, plant_id: i64) -> Result<Vec<PlantVersion>> {
        let ids: Vec<i64> = {
            let mut st = self
                .conn
                .prepare("SELECT id FROM plant_versions WHERE plant_id = ?1 ORDER BY version")?;
            let ids = st.query_map([plant_id], |r| r.get(0))?;
            ids.collect::<rusqlite::Result<_>>()?
        };
        if ids.is_empty() {
            return Err(StoreError::NotFound {
                what: "plant",
                id: plant_id.to_string(),
            });
        }
        ids.into_iter().map(|id| self.plant_version(id)).collect()
    }

    /// The latest version of a plant.
    pub fn latest_plant_version(&self, plant_id: i64) -> Result<PlantVersion> {
        self.latest_plant_version_raw(plant_id)?.parse()
    }

    /// A plant version by its own id.
    pub fn plant_version(&self, id: i64) -> Result<PlantVersion> {
        self.plant_version_raw(id)?.parse()
    }

    /// A plant version with its rows as stored JSON text, to be parsed
    /// after letting go of the store (a large plant takes a while).
    pub fn plant_version_raw(&self, id: i64) -> Result<RawPlantVersion> {
        let v = self
            .conn
            .query_row(
                "SELECT plant_id, version, origin_lat, origin_lon, origin_alt, rows_json,
                        note, created_by, created_at
                 FROM plant_versions WHERE id = ?1",
                [id],
                |r| {
                    Ok(RawPlantVersion {
                        id,
                        plant_id: r.get(0)?,
                        version: r.get(1)?,
                        origin: GeoPoint {
                            lat_deg: r.get(2)?,
                            lon_deg: r.get(3)?,
                            alt_m: r.get(4)?,
                        },
                        rows_json: r.get(5)?,
                        note: r.get(6)?,
                        created_by: r.get(7)?,
                        created_at: r.get(8)?,
                    })
                },
            )
            .optional()?;
        v.ok_or_else(|| StoreError::NotFound {
            what: "plant version",
            id: id.to_string(),
        })
    }

    /// The latest version of a plant, its rows unparsed.
    pub fn latest_plant_version_raw(&self, plant_id: i64) -> Result<RawPlantVersion> {
        let id: Option<i64> = self
            .conn
            .query_row(
                "SELECT id FROM plant_versions WHERE plant_id = ?1 ORDER BY version DESC LIMIT 1",
                [plant_id],
                |r| r.get(0),
            )
            .optional()?;
        match id {
            Some(id) => self.plant_version_raw(id),
            None => Err(StoreError::NotFound {
                what: "plant",
                id: plant_id.to_string(),
            }),
        }
    }

    // ---- missions ----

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
        let m = self
            .conn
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
            .optional()?;
        m.ok_or_else(|| StoreError::NotFound {
            what: "mission",
            id: id.to_string(),
        })
    }

    pub fn mission(&self, id: i64) -> Result<StoredMission> {
        let m = self
            .conn
            .query_row(
                "SELECT name, source, plant_version_id, params_json, plan_json, created_by,
                        created_at FROM missions WHERE id = ?1",
                [id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, Option<i64>>(2)?,
                        r.get::<_, Option<String>>(3)?,
                        r.get::<_, String>(4)?,
                        r.get::<_, String>(5)?,
                        r.get::<_, i64>(6)?,
                    ))
                },
            )
            .optional()?;
        let Some((name, source, plant_version_id, params, plan, created_by, created_at)) = m else {
            return Err(StoreError::NotFound {
                what: "mission",
                id: id.to_string(),
            });
        };
        Ok(StoredMission {
            id,
            name,
            source,
            plant_version_id,
            params: params.map(|p| serde_json::from_str(&p)).transpose()?,
            plan: serde_json::from_str(&plan)?,
            created_by,
            created_at,
        })
    }

    /// Missions, newest first, without their plans.
    pub fn list_missions(&self) -> Result<Vec<MissionSummary>> {
        let mut st = self.conn.prepare(
            "SELECT id, name, source, plant_version_id, created_by, created_at
             FROM missions ORDER BY id DESC",
        )?;
        let rows = st.query_map([], |r| {
            Ok(MissionSummary {
                id: r.get(0)?,
                name: r.get(1)?,
                source: r.get(2)?,
                plant_version_id: r.get(3)?,
                created_by: r.get(4)?,
                created_at: r.get(5)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    // ---- vehicles and flights ----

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
        let mut st = self
            .conn
            .prepare("SELECT id, first_seen, last_seen, alive FROM vehicles ORDER BY id")?;
        let rows = st.query_map([], |r| {
            Ok(VehicleRow {
                id: r.get(0)?,
                first_seen: r.get(1)?,
                last_seen: r.get(2)?,
                alive: r.get(3)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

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

    /// A flight's events as `(time_s, kind, message, ref_id)`, in order.
    pub fn flight_events(&self, flight_id: i64) -> Result<Vec<EventRow>> {
        self.flight_exists(flight_id)?;
        let mut st = self.conn.prepare(
            "SELECT time_s, kind, message, ref_id FROM events WHERE flight_id = ?1
             ORDER BY time_s, id",
        )?;
        let rows = st.query_map([flight_id], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    pub fn flights(&self) -> Result<Vec<FlightRow>> {
        let mut st = self.conn.prepare(
            "SELECT id, vehicle_id, mission_id, started_at, ended_at, state
             FROM flights ORDER BY id DESC",
        )?;
        let rows = st.query_map([], |r| {
            Ok(FlightRow {
                id: r.get(0)?,
                vehicle_id: r.get(1)?,
                mission_id: r.get(2)?,
                started_at: r.get(3)?,
                ended_at: r.get(4)?,
                state: r.get(5)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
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
            Err(StoreError::NotFound {
                what: "flight",
                id: id.to_string(),
            })
        }
    }

    /// A flight's track, oldest first.
    pub fn track(&self, flight_id: i64) -> Result<Vec<TrackPoint>> {
        self.flight_exists(flight_id)?;
        let mut st = self.conn.prepare(
            "SELECT time_s, lat, lon, alt, north, east, down, row_id, cross_track_m, line_lost
             FROM telemetry WHERE flight_id = ?1 ORDER BY time_s",
        )?;
        let rows = st.query_map([flight_id], |r| {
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
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    // ---- proposals and decisions ----

    /// Stores a proposal from a vehicle; the same (vehicle, proposal id)
    /// twice is stored once. Returns the row id.
    pub fn insert_proposal(
        &mut self,
        vehicle_id: &str,
        p: &rowpilot_core::protocol::Proposal,
        flight_id: Option<i64>,
    ) -> Result<i64> {
        self.conn.execute(
            "INSERT OR IGNORE INTO proposals (vehicle_id, proposal_id, mission_id, flight_id,
                                              payload_json, received_at)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![
                vehicle_id,
                p.id,
                p.mission_id,
                flight_id,
                serde_json::to_string(p)?,
                now()
            ],
        )?;
        Ok(self.conn.query_row(
            "SELECT id FROM proposals WHERE vehicle_id = ?1 AND proposal_id = ?2",
            params![vehicle_id, p.id],
            |r| r.get(0),
        )?)
    }

    pub fn proposals(&self, status: Option<&str>) -> Result<Vec<ProposalRow>> {
        let ids: Vec<i64> = {
            let mut st = self.conn.prepare(
                "SELECT id FROM proposals WHERE (?1 IS NULL OR status = ?1) ORDER BY id DESC",
            )?;
            let ids = st.query_map([status], |r| r.get(0))?;
            ids.collect::<rusqlite::Result<_>>()?
        };
        ids.into_iter().map(|id| self.proposal(id)).collect()
    }

    pub fn proposal(&self, id: i64) -> Result<ProposalRow> {
        let p = self
            .conn
            .query_row(
                "SELECT vehicle_id, proposal_id, mission_id, flight_id, payload_json, status,
                        received_at FROM proposals WHERE id = ?1",
                [id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, Option<i64>>(3)?,
                        r.get::<_, String>(4)?,
                        r.get::<_, String>(5)?,
                        r.get::<_, i64>(6)?,
                    ))
                },
            )
            .optional()?;
        let Some((vehicle_id, proposal_id, mission_id, flight_id, json, status, received_at)) = p
        else {
            return Err(StoreError::NotFound {
                what: "proposal",
                id: id.to_string(),
            });
        };
        let decision = self
            .conn
            .query_row(
                "SELECT id, approved, comment, operator, decided_at, published_at,
                        acknowledged_at, corrected_plant_version
                 FROM decisions WHERE proposal = ?1",
                [id],
                |r| {
                    Ok(DecisionRow {
                        id: r.get(0)?,
                        proposal: id,
                        approved: r.get(1)?,
                        comment: r.get(2)?,
                        operator: r.get(3)?,
                        decided_at: r.get(4)?,
                        published_at: r.get(5)?,
                        acknowledged_at: r.get(6)?,
                        corrected_plant_version: r.get(7)?,
                    })
                },
            )
            .optional()?;
        Ok(ProposalRow {
            id,
            vehicle_id,
            proposal_id,
            mission_id,
            flight_id,
            proposal: serde_json::from_str(&json)?,
            status,
            received_at,
            decision,
        })
    }

    /// Records the operator's decision on a pending proposal, and (when
    /// approved and a plant version is given) the corrected plant version,
    /// in one durable transaction: this returns only once the decision is
    /// on disk, before anything is published.
    pub fn decide(
        &mut self,
        proposal: i64,
        approved: bool,
        comment: &str,
        operator: &str,
        corrected: Option<(i64, &PlantContent)>,
    ) -> Result<DecisionRow> {
        let tx = self.conn.transaction()?;
        let status: Option<String> = tx
            .query_row(
                "SELECT status FROM proposals WHERE id = ?1",
                [proposal],
                |r| r.get(0),
            )
            .optional()?;
        match status.as_deref() {
            None => {
                return Err(StoreError::NotFound {
                    what: "proposal",
                    id: proposal.to_string(),
                })
            }
            Some("pending") => {}
            Some(s) => {
                return Err(StoreError::Conflict(format!(
                    "proposal {proposal} is already {s}"
                )))
            }
        }
        let version_id = match corrected {
            Some((plant_id, content)) if approved => {
                let latest: i64 = tx.query_row(
                    "SELECT MAX(version) FROM plant_versions WHERE plant_id = ?1",
                    [plant_id],
                    |r| r.get(0),
                )?;
                Some(insert_version(
                    &tx,
                    plant_id,
                    latest + 1,
                    content,
                    &format!("map correction from proposal {proposal}"),
                    operator,
                )?)
            }
            _ => None,
        };
        tx.execute(
            "UPDATE proposals SET status = ?2 WHERE id = ?1",
            params![proposal, if approved { "approved" } else { "rejected" }],
        )?;
        tx.execute(
            "INSERT INTO decisions (proposal, approved, comment, operator, decided_at,
                                    corrected_plant_version)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![proposal, approved, comment, operator, now(), version_id],
        )?;
        tx.commit()?;
        let p = self.proposal(proposal)?;
        Ok(p.decision.expect("just inserted"))
    }

    /// The vehicle's decided proposals whose decision the agent has not
    /// acknowledged: what to send again when it comes back online.
    pub fn unacknowledged_decisions(&self, vehicle_id: &str) -> Result<Vec<ProposalRow>> {
        Ok(self
            .proposals(None)?
            .into_iter()
            .filter(|p| {
                p.vehicle_id == vehicle_id
                    && p.decision
                        .as_ref()
                        .is_some_and(|d| d.acknowledged_at.is_none())
            })
            .collect())
    }

    pub fn mark_decision_published(&mut self, proposal: i64) -> Result<()> {
        self.conn.execute(
            "UPDATE decisions SET published_at = ?2 WHERE proposal = ?1",
            params![proposal, now()],
        )?;
        Ok(())
    }

    /// The agent's acknowledgement (an event `decision_received` naming the
    /// proposal id); `false` when no decision on it is known.
    pub fn acknowledge_decision(&mut self, vehicle_id: &str, proposal_id: &str) -> Result<bool> {
        let n = self.conn.execute(
            "UPDATE decisions SET acknowledged_at = ?3
             WHERE acknowledged_at IS NULL AND proposal =
                (SELECT id FROM proposals WHERE vehicle_id = ?1 AND proposal_id = ?2)",
            params![vehicle_id, proposal_id, now()],
        )?;
        Ok(n > 0)
    }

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

    // ---- users and tokens ----

    pub fn add_user(&mut self, name: &str, role: &str, password_hash: &str) -> Result<i64> {
        let exists: bool = self.conn.query_row(
            "SELECT EXISTS (SELECT 1 FROM users WHERE name = ?1)",
            [name],
            |r| r.get(0),
        )?;
        if exists {
            return Err(StoreError::Conflict(format!(
                "user {name:?} already exists"
            )));
        }
        self.conn.execute(
            "INSERT INTO users (name, role, password_hash, created_at) VALUES (?1, ?2, ?3, ?4)",
            params![name, role, password_hash, now()],
        )?;
        Ok(self.conn.last_insert_rowid())
    }

    pub fn user_by_name(&self, name: &str) -> Result<Option<UserRow>> {
        Ok(self
            .conn
            .query_row(
                "SELECT id, name, role, password_hash FROM users WHERE name = ?1",
                [name],
                |r| {
                    Ok(UserRow {
                        id: r.get(0)?,
                        name: r.get(1)?,
                        role: r.get(2)?,
                        password_hash: r.get(3)?,
                    })
                },
            )
            .optional()?)
    }

    pub fn add_token(&mut self, sha256: &str, user_id: i64, kind: &str, ttl_s: i64) -> Result<()> {
        let t = now();
        // Expired tokens go as new ones come: the table holds live ones.
        self.conn
            .execute("DELETE FROM tokens WHERE expires_at <= ?1", [t])?;
        self.conn.execute(
            "INSERT INTO tokens (token_sha256, user_id, kind, created_at, expires_at)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![sha256, user_id, kind, t, t + ttl_s],
        )?;
        Ok(())
    }

    /// The user of an unexpired token.
    pub fn user_by_token(&self, sha256: &str) -> Result<Option<UserRow>> {
        Ok(self
            .conn
            .query_row(
                "SELECT u.id, u.name, u.role, u.password_hash
                 FROM tokens t JOIN users u ON u.id = t.user_id
                 WHERE t.token_sha256 = ?1 AND t.expires_at > ?2",
                params![sha256, now()],
                |r| {
                    Ok(UserRow {
                        id: r.get(0)?,
                        name: r.get(1)?,
                        role: r.get(2)?,
                        password_hash: r.get(3)?,
                    })
                },
            )
            .optional()?)
    }

    pub fn delete_token(&mut self, sha256: &str) -> Result<()> {
        self.conn
            .execute("DELETE FROM tokens WHERE token_sha256 = ?1", [sha256])?;
        Ok(())
    }
}

fn insert_version(
    tx: &Transaction<'_>,
    plant_id: i64,
    version: i64,
    content: &PlantContent,
    note: &str,
    by: &str,
) -> Result<i64> {
    tx.execute(
        "INSERT INTO plant_versions (plant_id, version, origin_lat, origin_lon, origin_alt,
                                     rows_json, note, created_by, created_at)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
        params![
            plant_id,
            version,
            content.origin.lat_deg,
            content.origin.lon_deg,
            content.origin.alt_m,
            serde_json::to_string(&content.rows)?,
            note,
            by,
            now()
        ],
    )?;
    Ok(tx.last_insert_rowid())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rowpilot_core::Plant;

    fn content() -> PlantContent {
        PlantContent {
            origin: GeoPoint::new(45.0, 9.0, 100.0).unwrap(),
            rows: Plant::regular([0.0, 0.0], 0.0, 3, 50.0, 6.0, 2.0, 1.0).rows,
        }
    }

    #[test]
    fn migrations_run_once_and_the_file_reopens() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gcs.db");
        {
            let mut s = Store::open(&path).unwrap();
            assert_eq!(s.schema_version().unwrap(), MIGRATIONS.len() as i64);
            s.create_plant("p", &content(), "", "t").unwrap();
        }
        let s = Store::open(&path).unwrap();
        assert_eq!(s.schema_version().unwrap(), MIGRATIONS.len() as i64);
        assert_eq!(s.list_plants().unwrap().len(), 1);
        let mode: String = s
            .conn
            .query_row("PRAGMA journal_mode", [], |r| r.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
    }

    #[test]
    fn a_newer_schema_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gcs.db");
        drop(Store::open(&path).unwrap());
        let c = Connection::open(&path).unwrap();
        c.execute("INSERT INTO schema_version VALUES (99, 0)", [])
            .unwrap();
        drop(c);
        let e = Store::open(&path).err().unwrap().to_string();
        assert!(e.contains("schema version 99"), "{e}");
    }

    #[test]
    fn versions_accumulate_and_old_ones_stay() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Store::open(&dir.path().join("gcs.db")).unwrap();
        let v1 = s.create_plant("p", &content(), "first", "t").unwrap();
        let mut c2 = content();
        c2.rows.pop();
        let v2 = s
            .add_plant_version(v1.plant_id, &c2, "second", "t")
            .unwrap();
        assert_eq!(v2.version, 2);
        let all = s.plant_versions(v1.plant_id).unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!(all[0].content.rows.len(), 3);
        assert_eq!(all[1].content.rows.len(), 2);
        assert!(matches!(
            s.add_plant_version(99, &c2, "", "t"),
            Err(StoreError::NotFound { .. })
        ));
    }

    #[test]
    fn a_decision_is_taken_once_and_acknowledged() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Store::open(&dir.path().join("gcs.db")).unwrap();
        let p = rowpilot_core::protocol::Proposal {
            v: 1,
            id: "p1".into(),
            time_s: 3.0,
            mission_id: "m1".into(),
            north_m: 1.0,
            east_m: -0.5,
            rotation_deg: 0.2,
            sigma_north_m: 0.1,
            sigma_east_m: 0.1,
            sigma_rotation_deg: 0.05,
            rows_used: 3,
            magnitude_m: 1.3,
            needs_approval: true,
        };
        let id = s.insert_proposal("uav-1", &p, None).unwrap();
        assert_eq!(s.insert_proposal("uav-1", &p, None).unwrap(), id);
        let d = s.decide(id, true, "ok", "alice", None).unwrap();
        assert!(d.approved && d.acknowledged_at.is_none());
        let e = s.decide(id, false, "", "bob", None).unwrap_err();
        assert!(e.to_string().contains("already approved"), "{e}");
        assert!(s.acknowledge_decision("uav-1", "p1").unwrap());
        assert!(!s.acknowledge_decision("uav-1", "nope").unwrap());
        let p = s.proposal(id).unwrap();
        assert_eq!(p.status, "approved");
        assert!(p.decision.unwrap().acknowledged_at.is_some());
    }
}
