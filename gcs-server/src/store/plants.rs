//! Plants and their versions: a plant is a name; what it holds (the
//! reference point and the rows) is a numbered version, and a change adds
//! a version rather than editing one, so a mission keeps the rows it was
//! planned on.

use rowpilot_core::{GeoPoint, Row};
use rusqlite::{params, Transaction};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{not_found, now, Found, Result, Store};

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

/// A plant version: its numbers, who made it and when, its reference point
/// and rows (as stored, or as an answer shows them).
#[derive(Debug, Clone, Serialize, JsonSchema)]
#[schemars(rename = "PlantVersion")]
pub struct PlantVersion<C = PlantContent> {
    /// The version's own id (what missions refer to).
    pub id: i64,
    pub plant_id: i64,
    /// 1, 2, ... per plant.
    pub version: i64,
    pub note: String,
    pub created_by: String,
    pub created_at: i64,
    #[serde(flatten)]
    pub content: C,
}

impl<C> PlantVersion<C> {
    /// The same version with its content made by `f`.
    pub fn try_map<D, E>(
        self,
        f: impl FnOnce(C) -> std::result::Result<D, E>,
    ) -> std::result::Result<PlantVersion<D>, E> {
        Ok(PlantVersion {
            content: f(self.content)?,
            id: self.id,
            plant_id: self.plant_id,
            version: self.version,
            note: self.note,
            created_by: self.created_by,
            created_at: self.created_at,
        })
    }
}

/// A plant version's content as stored: its rows as JSON text.
#[derive(Debug, Clone)]
pub struct StoredContent {
    pub origin: GeoPoint,
    pub rows_json: String,
}

/// A plant version with its rows as JSON text, to be parsed after letting
/// go of the store.
pub type RawPlantVersion = PlantVersion<StoredContent>;

impl RawPlantVersion {
    pub fn parse(self) -> Result<PlantVersion> {
        self.try_map(|c| {
            Ok(PlantContent {
                origin: c.origin,
                rows: serde_json::from_str(&c.rows_json)?,
            })
        })
    }
}

impl Store {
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
        let id = insert_next_version(&tx, plant_id, content, note, by)?;
        tx.commit()?;
        self.plant_version(id)
    }

    pub fn list_plants(&self) -> Result<Vec<PlantSummary>> {
        // The row count comes from SQLite's JSON functions: parsing every
        // plant's rows here would hold the store for as long as that takes.
        self.select(
            "SELECT p.id, p.name, p.created_at, v.version, json_array_length(v.rows_json)
             FROM plants p JOIN plant_versions v ON v.plant_id = p.id
             WHERE v.version = (SELECT MAX(version) FROM plant_versions WHERE plant_id = p.id)
             ORDER BY p.id",
            [],
            |r| {
                Ok(PlantSummary {
                    id: r.get(0)?,
                    name: r.get(1)?,
                    created_at: r.get(2)?,
                    latest_version: r.get(3)?,
                    rows: r.get::<_, i64>(4)?.max(0) as usize,
                })
            },
        )
    }

    /// Every version of a plant, oldest first.
    pub fn plant_versions(&self, plant_id: i64) -> Result<Vec<PlantVersion>> {
        let ids: Vec<i64> = self.select(
            "SELECT id FROM plant_versions WHERE plant_id = ?1 ORDER BY version",
            [plant_id],
            |r| r.get(0),
        )?;
        if ids.is_empty() {
            return Err(not_found("plant", plant_id));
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
        self.conn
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
                        content: StoredContent {
                            origin: GeoPoint {
                                lat_deg: r.get(2)?,
                                lon_deg: r.get(3)?,
                                alt_m: r.get(4)?,
                            },
                            rows_json: r.get(5)?,
                        },
                        note: r.get(6)?,
                        created_by: r.get(7)?,
                        created_at: r.get(8)?,
                    })
                },
            )
            .found("plant version", id)
    }

    /// The latest version of a plant, its rows unparsed.
    pub fn latest_plant_version_raw(&self, plant_id: i64) -> Result<RawPlantVersion> {
        let id: i64 = self
            .conn
            .query_row(
                "SELECT id FROM plant_versions WHERE plant_id = ?1 ORDER BY version DESC LIMIT 1",
                [plant_id],
                |r| r.get(0),
            )
            .found("plant", plant_id)?;
        self.plant_version_raw(id)
    }
}

/// Stores `content` as the plant's next version, inside `tx`: a NotFound
/// when the plant has no version (every stored plant has its first).
pub(super) fn insert_next_version(
    tx: &Transaction<'_>,
    plant_id: i64,
    content: &PlantContent,
    note: &str,
    by: &str,
) -> Result<i64> {
    let latest: Option<i64> = tx.query_row(
        "SELECT MAX(version) FROM plant_versions WHERE plant_id = ?1",
        [plant_id],
        |r| r.get(0),
    )?;
    let latest = latest.ok_or_else(|| not_found("plant", plant_id))?;
    insert_version(tx, plant_id, latest + 1, content, note, by)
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
pub(super) mod tests {
    use super::*;
    use crate::store::StoreError;
    use rowpilot_core::Plant;

    /// A small plant: three rows about a point in northern Italy.
    pub(in crate::store) fn content() -> PlantContent {
        PlantContent {
            origin: GeoPoint::new(45.0, 9.0, 100.0).unwrap(),
            rows: Plant::regular([0.0, 0.0], 0.0, 3, 50.0, 6.0, 2.0, 1.0).rows,
        }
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
}
