//! Vehicles: the ones seen on Zenoh, their links as the station hears
//! them, and what an operator sends them (a planned mission's sortie, and
//! start, pause, resume or abort).

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::routing::{get, post};
use axum::Json;
use serde::{Deserialize, Serialize};

use super::extract::parse;
use super::missions::{load_mission, no_sortie, StoredPlan};
use super::Access::At;
use super::{ApiError, ApiResult, AppState, JsonBody, RouteDoc};
use crate::auth::Role::{Operator, Viewer};
use crate::links::LinkStats;
use crate::store::VehicleRow;

pub(super) fn routes() -> Vec<RouteDoc> {
    vec![
        RouteDoc::new(
            "get",
            "/api/vehicles",
            At(Viewer),
            "vehicles seen on Zenoh",
            get(vehicles),
        )
        .returns::<Vec<VehicleRow>>(),
        RouteDoc::new(
            "get",
            "/api/vehicles/links",
            At(Viewer),
            "each vehicle's link: telemetry and events received and lost, rate, worst gap, \
             messages refused or over budget",
            get(links),
        )
        .returns::<Vec<LinkStats>>(),
        RouteDoc::new(
            "post",
            "/api/vehicles/{id}/mission",
            At(Operator),
            "send a planned mission's sortie to a vehicle",
            post(send_mission),
        )
        .json::<SendMission>()
        .returns::<MissionSent>(),
        RouteDoc::new(
            "post",
            "/api/vehicles/{id}/command",
            At(Operator),
            "send start, pause, resume or abort",
            post(send_command),
        )
        .json::<SendCommand>()
        .returns::<CommandSent>(),
    ]
}

/// A sortie sent: the flight it opened and the mission id the vehicle
/// flies it under.
#[derive(Serialize, schemars::JsonSchema)]
pub struct MissionSent {
    pub flight_id: i64,
    pub mission: String,
    pub vehicle: String,
}

/// A command sent; the vehicle's answer comes as an event.
#[derive(Serialize, schemars::JsonSchema)]
pub struct CommandSent {
    pub command_id: String,
}

async fn vehicles(State(st): State<AppState>) -> ApiResult<Json<Vec<VehicleRow>>> {
    Ok(Json(st.db()?.vehicles()?))
}

/// Without a Zenoh session the station hears no vehicle: no links.
async fn links(State(st): State<AppState>) -> ApiResult<Json<Vec<LinkStats>>> {
    Ok(Json(
        st.bridge.as_ref().map(|b| b.links()).unwrap_or_default(),
    ))
}

fn bridge_of(st: &AppState) -> ApiResult<&crate::bridge::Bridge> {
    st.bridge.as_ref().ok_or_else(|| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "the server runs without a Zenoh session (started with --no-zenoh)",
        )
    })
}

fn vehicle_id(id: &str) -> ApiResult<rowpilot_core::VehicleId> {
    rowpilot_core::VehicleId::new(id).map_err(|e| ApiError::bad(e.to_string()).field("id"))
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct SendMission {
    mission_id: i64,
    /// 1-based; default 1.
    #[serde(default)]
    sortie: Option<usize>,
}

async fn send_mission(
    State(st): State<AppState>,
    Path(id): Path<String>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<MissionSent>> {
    let r: SendMission = parse(&b)?;
    let vehicle = vehicle_id(&id)?;
    let bridge = bridge_of(&st)?;
    let m = load_mission(&st, r.mission_id).await?;
    if m.source != "planner" {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "mission {} was imported from {}: the agent flies planned PV-row missions only",
                r.mission_id, m.source
            ),
        )
        .field("mission_id"));
    }
    let sortie = r.sortie.unwrap_or(1);
    let StoredPlan::Planned { plan } = m.plan else {
        return Err(ApiError::internal(format!(
            "mission {} is from the planner but holds no plan",
            r.mission_id
        )));
    };
    let n = plan.sorties.len();
    let mission = plan
        .sorties
        .into_iter()
        .nth(sortie.wrapping_sub(1))
        .map(|s| s.mission)
        .ok_or_else(|| no_sortie(StatusCode::UNPROCESSABLE_ENTITY, sortie, n))?;
    let mission_name = mission.id.clone();
    let flight = bridge
        .send_mission(&vehicle, mission, r.mission_id)
        .await
        .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, e))?;
    Ok(Json(MissionSent {
        flight_id: flight,
        mission: mission_name,
        vehicle: vehicle.to_string(),
    }))
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct SendCommand {
    command: rowpilot_core::protocol::CommandKind,
}

async fn send_command(
    State(st): State<AppState>,
    Path(id): Path<String>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<CommandSent>> {
    let r: SendCommand = parse(&b)?;
    let vehicle = vehicle_id(&id)?;
    let cid = bridge_of(&st)?
        .send_command(&vehicle, r.command)
        .await
        .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, e))?;
    Ok(Json(CommandSent { command_id: cid }))
}
