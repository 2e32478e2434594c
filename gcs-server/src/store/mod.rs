//! The ground station's store: one SQLite file in WAL mode.
//!
//! It owns the schema and its versioned migrations (the `schema_version`
//! table; every pending migration runs at open, each in its own transaction,
//! so a failed one leaves the file at the last good version), and every read
//! and write the server does but map imagery's (`imagery/` keeps its tiles
//! and orthophotos in the same file, on its own connection). Changes that
//! span rows (a plant and its first version, a decision and its proposal's
//! status) run in one transaction: a refused or interrupted request leaves
//! nothing half-written.
//!
//! Times are Unix seconds (UTC) as integers; structured values that the
//! server never queries inside (rows, plan parameters, waypoints) are JSON
//! text.
//!
//! This module holds the schema, the opening of the file and what every
//! resource's queries share; each resource's rows and queries live in their
//! own module: `plants` (plants and their versions), `missions`,
//! `vehicles`, `flights` (flights, their tracks and events), `proposals`
//! (proposals and the operator's decisions) and `users` (users and their
//! tokens).

use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{params, Connection, OptionalExtension};
use thiserror::Error;

mod flights;
mod missions;
mod plants;
mod proposals;
mod users;
mod vehicles;

pub use flights::{EventRow, FlightRow, TrackPoint};
pub use missions::{MissionSummary, RawMission, StoredMission};
pub use plants::{PlantContent, PlantSummary, PlantVersion, RawPlantVersion};
pub use proposals::{DecisionRow, ProposalRow};
pub use users::UserRow;
pub use vehicles::VehicleRow;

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

/// The answer for a `what` the caller named by an id that is not stored.
fn not_found(what: &'static str, id: impl ToString) -> StoreError {
    StoreError::NotFound {
        what,
        id: id.to_string(),
    }
}

/// A query for one row that the caller named by its id: no row is a
/// NotFound naming `what` and `id`, other failures stay database errors.
trait Found<T> {
    fn found(self, what: &'static str, id: impl ToString) -> Result<T>;
}

impl<T> Found<T> for rusqlite::Result<T> {
    fn found(self, what: &'static str, id: impl ToString) -> Result<T> {
        self.optional()?.ok_or_else(|| not_found(what, id))
    }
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

    /// Every row `sql` selects, each read by `read`, in the query's order.
    fn select<T>(
        &self,
        sql: &str,
        params: impl rusqlite::Params,
        read: impl FnMut(&rusqlite::Row<'_>) -> rusqlite::Result<T>,
    ) -> Result<Vec<T>> {
        let mut st = self.conn.prepare(sql)?;
        let rows = st.query_map(params, read)?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::plants::tests::content;
    use super::*;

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
}
