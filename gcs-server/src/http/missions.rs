//! Missions: planned on a plant version (previewed without storing, or
//! stored), imported from QGroundControl or WPL files, read, and exported
//! sortie by sortie.

use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::header::{CONTENT_DISPOSITION, CONTENT_TYPE};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Json;
use rowpilot_core::GeoPoint;
use serde::{Deserialize, Serialize};

use super::extract::{body, parse, text};
use super::rows::{on_map, RowOnMap};
use super::Access::At;
use super::{ApiError, ApiResult, AppState, Caller, JsonBody, RouteDoc};
use crate::auth::Role::{Operator, Viewer};
use crate::interchange::{self, ItemList};
use crate::planner::{self, Plan, PlanParams};
use crate::store::{MissionSummary, Store, StoreError, StoredMission};

pub(super) fn routes() -> Vec<RouteDoc> {
    vec![
        RouteDoc::new(
            "post",
            "/api/plan",
            At(Operator),
            "plan without storing: statistics and waypoints",
            post(preview_plan),
        )
        .json::<PlanRequest>()
        .returns::<PlanPreview>(),
        RouteDoc::new(
            "get",
            "/api/missions",
            At(Viewer),
            "stored missions",
            get(list_missions),
        )
        .returns::<Vec<MissionSummary>>(),
        RouteDoc::new(
            "post",
            "/api/missions",
            At(Operator),
            "plan and store a mission",
            post(create_mission),
        )
        .json::<PlanRequest>()
        .creates::<MissionReply>(),
        RouteDoc::new(
            "post",
            "/api/missions/import",
            At(Operator),
            "import a QGroundControl .plan or WPL 110 file",
            post(import_mission),
        )
        .text(&["application/json", "text/plain"])
        .creates::<MissionReply>(),
        RouteDoc::new(
            "get",
            "/api/missions/{id}",
            At(Viewer),
            "a mission with its plan",
            get(get_mission),
        )
        .returns::<MissionReply>(),
        RouteDoc::new(
            "get",
            "/api/missions/{id}/rows",
            At(Viewer),
            "the rows a mission was planned on, as the map draws them",
            get(mission_rows),
        )
        .returns::<MissionRows>(),
        RouteDoc::new(
            "get",
            "/api/missions/{id}/{format}",
            At(Viewer),
            "export: plan, waypoints, kml or geojson (?sortie=k)",
            get(export_mission),
        )
        .file(&[
            "application/json",
            "text/plain",
            "application/vnd.google-earth.kml+xml",
            "application/geo+json",
        ]),
    ]
}

/// What a mission holds: the planner's plan (its sorties, each a core
/// mission and its MAVLink items), or the items of an imported file.
#[derive(Debug, Clone, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StoredPlan<P = Plan> {
    Planned { plan: P },
    Imported { items: ItemList },
}

/// A stored mission as the API answers it: the store's row with its plan
/// and parameters read.
#[derive(Serialize, Deserialize, schemars::JsonSchema)]
#[schemars(rename = "StoredMission")]
pub struct MissionReply {
    pub id: i64,
    pub name: String,
    /// `planner`, or the format it was imported from.
    pub source: String,
    pub plant_version_id: Option<i64>,
    pub params: Option<PlanParams>,
    pub plan: StoredPlan,
    pub created_by: String,
    pub created_at: i64,
}

/// A plan, not stored: the version it was made on and the plan.
#[derive(Serialize, Deserialize, schemars::JsonSchema)]
pub struct PlanPreview {
    pub plant_version_id: i64,
    pub plan: Plan,
}

/// A sortie that the mission does not have.
pub(super) fn no_sortie(status: StatusCode, sortie: usize, sorties: usize) -> ApiError {
    ApiError::new(
        status,
        format!("the mission has sorties 1..={sorties}, not {sortie}"),
    )
    .field("sortie")
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct PlanRequest {
    /// The plant version to plan on (its own id), or...
    #[serde(default)]
    plant_version_id: Option<i64>,
    /// ...the latest version of this plant.
    #[serde(default)]
    plant_id: Option<i64>,
    #[serde(default)]
    name: Option<String>,
    params: PlanParams,
}

/// The plant version a plan request names, read from the store and parsed
/// after letting go of it.
async fn version_for(st: &AppState, r: &PlanRequest) -> ApiResult<crate::store::PlantVersion> {
    let raw = {
        let db = st.db()?;
        match (r.plant_version_id, r.plant_id) {
            (Some(v), None) => db.plant_version_raw(v)?,
            (None, Some(p)) => db.latest_plant_version_raw(p)?,
            _ => return Err(one_version()),
        }
    };
    st.work
        .cpu
        .run(move || raw.parse().map_err(ApiError::from))
        .await?
}

fn one_version() -> ApiError {
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "give exactly one of plant_version_id and plant_id",
    )
    .field("plant_version_id")
}

/// A JSON body already serialised (built off the async workers).
fn json_body(status: StatusCode, body: String) -> Response {
    let mut resp = (status, body).into_response();
    resp.headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static("application/json"));
    resp
}

async fn preview_plan(State(st): State<AppState>, JsonBody(b): JsonBody) -> ApiResult<Response> {
    let r: PlanRequest = parse(&b)?;
    let v = version_for(&st, &r).await?;
    // Planning is linear in rows but a plant may have tens of thousands:
    // off the async workers, bounded, and never holding the store.
    let out = st
        .work
        .cpu
        .run(move || -> ApiResult<String> {
            let plan = planner::plan(&v.content, &r.params, "preview")?;
            serde_json::to_string(&PlanPreview {
                plant_version_id: v.id,
                plan,
            })
            .map_err(ApiError::internal)
        })
        .await??;
    Ok(json_body(StatusCode::OK, out))
}

async fn create_mission(
    c: Caller,
    State(st): State<AppState>,
    JsonBody(b): JsonBody,
) -> ApiResult<Response> {
    let r: PlanRequest = parse(&b)?;
    let v = version_for(&st, &r).await?;
    let name = r.name.clone().unwrap_or_else(|| "mission".into());
    let author = c.user.name.clone();
    let plan = {
        let content = v.content.clone();
        let params = r.params.clone();
        st.work
            .cpu
            .run(move || planner::plan(&content, &params, "m"))
            .await??
    };
    let planned = Planned {
        plan: Arc::new(Mutex::new(plan)),
        params: serde_json::to_string(&r.params).map_err(ApiError::internal)?,
        plant_version_id: v.id,
        name,
        author,
    };
    // The plan names its missions after the store's id ("m<id>", what the
    // agent sees): it is serialised with the id the store will most likely
    // give, off the store, and stored under exactly that id; when another
    // mission took it meanwhile, again with the next.
    for _ in 0..8 {
        let id = st.db()?.next_mission_id()?;
        let p = planned.clone();
        let created_at = crate::store::now();
        let (plan_json, response) = st
            .work
            .cpu
            .run(move || p.serialise(id, created_at))
            .await??;
        if st.db()?.insert_mission_at(
            id,
            &planned.name,
            "planner",
            Some(planned.plant_version_id),
            Some(&planned.params),
            &planned.author,
            created_at,
            &plan_json,
        )? {
            return Ok(json_body(StatusCode::CREATED, response));
        }
    }
    Err(ApiError::new(
        StatusCode::SERVICE_UNAVAILABLE,
        "missions are being created faster than this one could be stored: try again",
    )
    .retry_after(1))
}

/// A plan ready to store, waiting for its id.
#[derive(Clone)]
struct Planned {
    plan: Arc<Mutex<planner::Plan>>,
    params: String,
    plant_version_id: i64,
    name: String,
    author: String,
}

impl Planned {
    /// The stored plan's JSON and the whole mission as `GET
    /// /api/missions/{id}` answers it, for mission `id`.
    fn serialise(&self, id: i64, created_at: i64) -> ApiResult<(String, String)> {
        let mut plan = self.plan.lock().unwrap_or_else(|p| p.into_inner());
        plan.name_missions(id);
        let plan_json = serde_json::to_string(&StoredPlan::Planned { plan: &*plan })
            .map_err(ApiError::internal)?;
        // A `MissionReply` written around the plan's JSON, which is
        // serialised once for the store and the answer alike.
        let text = |s: &str| serde_json::to_string(s).map_err(ApiError::internal);
        let response = format!(
            "{{\"id\":{id},\"name\":{},\"source\":\"planner\",\"plant_version_id\":{},\
             \"params\":{},\"plan\":{plan_json},\"created_by\":{},\"created_at\":{created_at}}}",
            text(&self.name)?,
            self.plant_version_id,
            self.params,
            text(&self.author)?,
        );
        Ok((plan_json, response))
    }
}

/// Plans a mission on a plant version and stores it; its id. What
/// `POST /api/missions` does, for callers that seed a store (the demo).
pub fn store_planned_mission(
    db: &mut Store,
    v: &crate::store::PlantVersion,
    params: &PlanParams,
    name: &str,
    author: &str,
) -> ApiResult<i64> {
    let mut plan = planner::plan(&v.content, params, "m")?;
    let json_params = serde_json::to_value(params).map_err(ApiError::internal)?;
    Ok(db.insert_mission_with(
        name,
        "planner",
        Some(v.id),
        Some(&json_params),
        author,
        |id| {
            plan.name_missions(id);
            // Plain data (no map with non-string keys): it always
            // serialises.
            serde_json::to_value(StoredPlan::Planned { plan: &plan })
                .expect("a plan serialises to JSON")
        },
    )?)
}

async fn list_missions(State(st): State<AppState>) -> ApiResult<Json<Vec<MissionSummary>>> {
    Ok(Json(st.db()?.list_missions()?))
}

impl TryFrom<StoredMission> for MissionReply {
    type Error = ApiError;

    fn try_from(m: StoredMission) -> ApiResult<Self> {
        let stored =
            |e: serde_json::Error| ApiError::internal(format!("stored mission {}: {e}", m.id));
        Ok(MissionReply {
            params: m
                .params
                .as_ref()
                .map(PlanParams::deserialize)
                .transpose()
                .map_err(stored)?,
            plan: StoredPlan::deserialize(&m.plan).map_err(stored)?,
            id: m.id,
            name: m.name,
            source: m.source,
            plant_version_id: m.plant_version_id,
            created_by: m.created_by,
            created_at: m.created_at,
        })
    }
}

/// A stored mission, read from the store and parsed after letting go of it.
pub(super) async fn load_mission(st: &AppState, id: i64) -> ApiResult<MissionReply> {
    let raw = st.db()?.mission_raw(id)?;
    st.work
        .cpu
        .run(move || MissionReply::try_from(raw.parse()?))
        .await?
}

async fn get_mission(
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<MissionReply>> {
    Ok(Json(load_mission(&st, id).await?))
}

/// The rows a mission was planned on, as the map draws them: its plant
/// version's while the store has it, else the rows its sorties fly.
#[derive(Serialize, schemars::JsonSchema)]
pub struct MissionRows {
    /// The plant version the rows are of; null when they are the rows the
    /// sorties fly.
    pub plant_version_id: Option<i64>,
    /// The reference point: the origin of the rows' NED frame.
    pub origin: GeoPoint,
    pub rows: Vec<RowOnMap>,
}

async fn mission_rows(
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<MissionRows>> {
    let (raw, version) = {
        let db = st.db()?;
        let raw = db.mission_raw(id)?;
        let version = match raw.plant_version_id.map(|v| db.plant_version_raw(v)) {
            Some(Ok(v)) => Some(v),
            None | Some(Err(StoreError::NotFound { .. })) => None,
            Some(Err(e)) => return Err(e.into()),
        };
        (raw, version)
    };
    let no_rows = move || {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("mission {id} was imported from a file: it has no rows"),
        )
    };
    // Parsing and the geodesy are linear in rows: off the async workers.
    let rows = st
        .work
        .cpu
        .run(move || -> ApiResult<MissionRows> {
            if let Some(v) = version {
                let v = v.parse()?;
                let origin = v.content.origin;
                return Ok(MissionRows {
                    plant_version_id: Some(v.id),
                    origin,
                    rows: on_map(origin, v.content.rows)?,
                });
            }
            let StoredPlan::Planned { plan } = MissionReply::try_from(raw.parse()?)?.plan else {
                return Err(no_rows());
            };
            let origin = plan.sorties.first().ok_or_else(no_rows)?.mission.origin;
            let rows = plan
                .sorties
                .into_iter()
                .flat_map(|s| s.mission.rows)
                .map(|r| r.row)
                .collect();
            Ok(MissionRows {
                plant_version_id: None,
                origin,
                rows: on_map(origin, rows)?,
            })
        })
        .await??;
    Ok(Json(rows))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImportMissionQuery {
    name: Option<String>,
}

async fn import_mission(
    c: Caller,
    State(st): State<AppState>,
    q: Result<Query<ImportMissionQuery>, QueryRejection>,
    b: Result<Bytes, BytesRejection>,
) -> ApiResult<(StatusCode, Json<MissionReply>)> {
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    let b = body(b)?;
    let (list, source) = st
        .work
        .cpu
        .run(move || -> ApiResult<_> { Ok(interchange::import_any(text(&b)?)?) })
        .await??;
    let name = q.name.unwrap_or_else(|| "imported mission".into());
    let plan = serde_json::to_value(StoredPlan::<Plan>::Imported { items: list })
        .map_err(ApiError::internal)?;
    let id = st
        .db()?
        .insert_mission_with(&name, source, None, None, &c.user.name, |_| plan)?;
    Ok((StatusCode::CREATED, Json(load_mission(&st, id).await?)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExportQuery {
    /// 1-based sortie of a planned mission; default 1.
    sortie: Option<usize>,
}

/// The item list of a stored mission (one sortie of a planned one).
fn items_of(plan: StoredPlan, sortie: usize) -> ApiResult<ItemList> {
    match plan {
        StoredPlan::Imported { items } => Ok(items),
        StoredPlan::Planned { plan } => {
            let n = plan.sorties.len();
            plan.sorties
                .into_iter()
                .nth(sortie.wrapping_sub(1))
                .map(|s| s.items)
                .ok_or_else(|| no_sortie(StatusCode::NOT_FOUND, sortie, n))
        }
    }
}

async fn export_mission(
    State(st): State<AppState>,
    Path((id, format)): Path<(i64, String)>,
    q: Result<Query<ExportQuery>, QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    let m = load_mission(&st, id).await?;
    let sortie = q.sortie.unwrap_or(1);
    let stem = format!("mission-{id}-{sortie}");
    let (ct, ext, body) = st
        .work
        .cpu
        .run(move || -> ApiResult<(&'static str, &'static str, String)> {
            let list = items_of(m.plan, sortie)?;
            Ok(match format.as_str() {
                "plan" => (
                    "application/json",
                    "plan",
                    serde_json::to_string_pretty(&interchange::to_qgc_plan(&list))
                        .map_err(ApiError::internal)?,
                ),
                "waypoints" => (
                    "text/plain; charset=utf-8",
                    "waypoints",
                    interchange::to_wpl(&list),
                ),
                "kml" => (
                    "application/vnd.google-earth.kml+xml",
                    "kml",
                    interchange::to_kml(&m.name, &list),
                ),
                "geojson" => (
                    "application/geo+json",
                    "geojson",
                    interchange::to_geojson(&list).to_string(),
                ),
                other => {
                    return Err(ApiError::new(
                        StatusCode::NOT_FOUND,
                        format!("unknown export format {other:?}: plan, waypoints, kml or geojson"),
                    )
                    .field("format"))
                }
            })
        })
        .await??;
    let mut resp = body.into_response();
    let h = resp.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static(ct));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{stem}.{ext}\"")) {
        h.insert(CONTENT_DISPOSITION, v);
    }
    Ok(resp)
}
