//! Plants: created from parameters or imported from GeoJSON/KML, read
//! version by version, and edited row by row (each edit a new version).

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::header::CONTENT_TYPE;
use axum::http::{HeaderMap, StatusCode};
use axum::routing::{get, post, put};
use axum::Json;
use rowpilot_core::Row;
use serde::{Deserialize, Serialize};

use super::extract::{body, parse, text};
use super::rows::{version_on_map, PlantVersionReply};
use super::Access::At;
use super::{ApiError, ApiResult, AppState, Caller, JsonBody, RouteDoc};
use crate::auth::Role::{Operator, Viewer};
use crate::plants::{self, ImportOptions, RegularParams};
use crate::store::{PlantSummary, PlantVersion};

pub(super) fn routes() -> Vec<RouteDoc> {
    vec![
        RouteDoc::new(
            "get",
            "/api/plants",
            At(Viewer),
            "plants with their latest version",
            get(list_plants),
        )
        .returns::<Vec<PlantSummary>>(),
        RouteDoc::new(
            "post",
            "/api/plants",
            At(Operator),
            "create a regular plant from parameters",
            post(create_plant),
        )
        .json::<RegularParams>()
        .creates::<PlantVersionReply>(),
        RouteDoc::new(
            "post",
            "/api/plants/import",
            At(Operator),
            "import a plant from GeoJSON or KML",
            post(import_plant),
        )
        .text(&[
            "application/geo+json",
            "application/vnd.google-earth.kml+xml",
        ])
        .creates::<ImportedPlant>(),
        RouteDoc::new(
            "get",
            "/api/plants/{id}",
            At(Viewer),
            "a plant's latest version",
            get(get_plant),
        )
        .returns::<PlantVersionReply>(),
        RouteDoc::new(
            "get",
            "/api/plants/{id}/versions",
            At(Viewer),
            "a plant's versions",
            get(plant_versions),
        )
        .returns::<Vec<VersionSummary>>(),
        RouteDoc::new(
            "get",
            "/api/plants/{id}/versions/{version}",
            At(Viewer),
            "one version of a plant",
            get(plant_version),
        )
        .returns::<PlantVersionReply>(),
        RouteDoc::new(
            "get",
            "/api/plants/{id}/geojson",
            At(Viewer),
            "a plant's latest rows as GeoJSON",
            get(plant_geojson),
        )
        .returns::<GeoJson>(),
        RouteDoc::new(
            "put",
            "/api/plants/{id}/rows/{row_id}",
            At(Operator),
            "edit or delete a row: a new version",
            put(edit_row),
        )
        .json::<RowEdit>()
        .returns::<PlantVersionReply>(),
    ]
}

/// A plant imported from a file: its new version, and what the import
/// assumed or left out.
#[derive(Serialize, schemars::JsonSchema)]
pub struct ImportedPlant {
    pub version: PlantVersionReply,
    pub warnings: Vec<String>,
}

/// One version of a plant, without its rows.
#[derive(Serialize, schemars::JsonSchema)]
pub struct VersionSummary {
    pub id: i64,
    pub version: i64,
    pub note: String,
    pub created_by: String,
    pub created_at: i64,
    /// How many rows it has.
    pub rows: usize,
}

/// A GeoJSON FeatureCollection (RFC 7946): one LineString per row (its
/// centre line, WGS84), its properties the row's id, width and panel
/// height.
#[derive(Serialize, schemars::JsonSchema)]
#[serde(transparent)]
pub struct GeoJson(pub serde_json::Value);

/// A version as the API answers it, its rows put on the map off the async
/// workers (a plant may have tens of thousands).
async fn reply(st: &AppState, v: PlantVersion) -> ApiResult<PlantVersionReply> {
    st.work.cpu.run(move || version_on_map(v)).await?
}

async fn list_plants(State(st): State<AppState>) -> ApiResult<Json<Vec<PlantSummary>>> {
    Ok(Json(st.db()?.list_plants()?))
}

async fn create_plant(
    c: Caller,
    State(st): State<AppState>,
    JsonBody(b): JsonBody,
) -> ApiResult<(StatusCode, Json<PlantVersionReply>)> {
    let p: RegularParams = parse(&b)?;
    let content = plants::regular(&p)?;
    let v = st.db()?.create_plant(
        p.name.trim(),
        &content,
        &format!("regular: {} rows, heading {} deg", p.rows, p.heading_deg),
        &c.user.name,
    )?;
    Ok((StatusCode::CREATED, Json(reply(&st, v).await?)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImportQuery {
    name: Option<String>,
    /// Add a version to this plant instead of creating a new one.
    plant_id: Option<i64>,
    width_m: Option<f64>,
    panel_height_m: Option<f64>,
    origin_alt_m: Option<f64>,
}

async fn import_plant(
    c: Caller,
    State(st): State<AppState>,
    q: Result<Query<ImportQuery>, QueryRejection>,
    headers: HeaderMap,
    b: Result<Bytes, BytesRejection>,
) -> ApiResult<(StatusCode, Json<ImportedPlant>)> {
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    let b = body(b)?;
    let opts = ImportOptions {
        width_m: q.width_m,
        panel_height_m: q.panel_height_m,
        origin_alt_m: q.origin_alt_m,
    };
    let ct = headers
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    // Parsing and the geometry checks take time in the size of the file:
    // off the async workers, bounded.
    let imported = st
        .work
        .cpu
        .run(move || -> ApiResult<plants::Imported> {
            let t = text(&b)?;
            Ok(
                if ct.contains("geo+json") || ct.contains("application/json") {
                    plants::import_geojson(t, &opts)?
                } else if ct.contains("kml") {
                    plants::import_kml(t, &opts)?
                } else {
                    plants::import_any(t, &opts)?
                },
            )
        })
        .await??;
    let name = q
        .name
        .or(imported.name.clone())
        .unwrap_or_else(|| "imported plant".into());
    let v = {
        let mut db = st.db()?;
        match q.plant_id {
            Some(pid) => db.add_plant_version(pid, &imported.content, "import", &c.user.name)?,
            None => db.create_plant(&name, &imported.content, "import", &c.user.name)?,
        }
    };
    Ok((
        StatusCode::CREATED,
        Json(ImportedPlant {
            version: reply(&st, v).await?,
            warnings: imported.warnings,
        }),
    ))
}

async fn get_plant(
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<PlantVersionReply>> {
    let raw = st.db()?.latest_plant_version_raw(id)?;
    let v = st
        .work
        .cpu
        .run(move || version_on_map(raw.parse()?))
        .await??;
    Ok(Json(v))
}

async fn plant_versions(
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Vec<VersionSummary>>> {
    let vs = st.db()?.plant_versions(id)?;
    Ok(Json(
        vs.into_iter()
            .map(|v| VersionSummary {
                id: v.id,
                version: v.version,
                rows: v.content.rows.len(),
                note: v.note,
                created_by: v.created_by,
                created_at: v.created_at,
            })
            .collect(),
    ))
}

async fn plant_version(
    State(st): State<AppState>,
    Path((id, version)): Path<(i64, i64)>,
) -> ApiResult<Json<PlantVersionReply>> {
    let vs = st.db()?.plant_versions(id)?;
    let v = vs
        .into_iter()
        .find(|v| v.version == version)
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                format!("plant {id} has no version {version}"),
            )
        })?;
    Ok(Json(reply(&st, v).await?))
}

async fn plant_geojson(
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<GeoJson>> {
    let v = st.db()?.latest_plant_version(id)?;
    Ok(Json(GeoJson(plants::to_geojson(&v.content))))
}

/// A change to one row; what is absent stays.
#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct RowEdit {
    #[serde(default)]
    start: Option<[f64; 2]>,
    #[serde(default)]
    end: Option<[f64; 2]>,
    #[serde(default)]
    width_m: Option<f64>,
    #[serde(default)]
    panel_height_m: Option<f64>,
    /// Remove the row.
    #[serde(default)]
    delete: bool,
    #[serde(default)]
    note: Option<String>,
}

async fn edit_row(
    c: Caller,
    State(st): State<AppState>,
    Path((id, row_id)): Path<(i64, String)>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<PlantVersionReply>> {
    let e: RowEdit = parse(&b)?;
    let v = edit(&c, &st, id, &row_id, e)?;
    Ok(Json(reply(&st, v).await?))
}

/// The new version a row edit makes, stored.
fn edit(c: &Caller, st: &AppState, id: i64, row_id: &str, e: RowEdit) -> ApiResult<PlantVersion> {
    let mut db = st.db()?;
    let latest = db.latest_plant_version(id)?;
    let mut content = latest.content.clone();
    let i = content
        .rows
        .iter()
        .position(|r| r.id == row_id)
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                format!("plant {id} has no row {row_id:?}"),
            )
        })?;
    if e.delete {
        content.rows.remove(i);
    } else {
        let r: &mut Row = &mut content.rows[i];
        if let Some(s) = e.start {
            r.start = s;
        }
        if let Some(s) = e.end {
            r.end = s;
        }
        if let Some(w) = e.width_m {
            r.width_m = w;
        }
        if let Some(h) = e.panel_height_m {
            r.panel_height_m = h;
        }
    }
    plants::check(&content)?;
    let note = e.note.unwrap_or_else(|| format!("edit of row {row_id}"));
    Ok(db.add_plant_version(id, &content, &note, &c.user.name)?)
}
