//! Map-correction proposals from the vehicles: listed, read, and decided
//! by an operator (stored first, then published to the vehicle; an
//! approved one also makes a corrected version of the plant).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::routing::{get, post};
use axum::Json;
use rowpilot_core::protocol::Proposal;
use rowpilot_core::{GeoPoint, MissionRef};
use serde::{Deserialize, Serialize};

use super::extract::parse;
use super::rows::{on_map, RowOnMap};
use super::Access::At;
use super::{ApiError, ApiResult, AppState, Caller, JsonBody, RouteDoc};
use crate::auth::Role::{Operator, Viewer};
use crate::store::{DecisionRow, PlantContent, PlantVersion, ProposalRow, Store};

pub(super) fn routes() -> Vec<RouteDoc> {
    vec![
        RouteDoc::new(
            "get",
            "/api/proposals",
            At(Viewer),
            "map-correction proposals (?status=)",
            get(proposals),
        )
        .returns::<Vec<ProposalRow>>(),
        RouteDoc::new(
            "get",
            "/api/proposals/{id}",
            At(Viewer),
            "one proposal with its decision",
            get(proposal),
        )
        .returns::<ProposalRow>(),
        RouteDoc::new(
            "get",
            "/api/proposals/{id}/rows",
            At(Viewer),
            "the rows a proposal moves, as mapped and as corrected",
            get(proposal_rows),
        )
        .returns::<ProposalRows>(),
        RouteDoc::new(
            "post",
            "/api/proposals/{id}/decision",
            At(Operator),
            "approve or reject: stored, then published",
            post(decide),
        )
        .json::<DecisionBody>()
        .returns::<Decided>(),
    ]
}

/// A decision, stored; and whether the vehicle was told.
#[derive(Serialize, schemars::JsonSchema)]
pub struct Decided {
    #[serde(flatten)]
    pub decision: DecisionRow,
    /// Published to the vehicle (it acknowledges on its own).
    pub published: bool,
    /// Why it was not published.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProposalQuery {
    status: Option<String>,
}

async fn proposals(
    State(st): State<AppState>,
    q: Result<Query<ProposalQuery>, QueryRejection>,
) -> ApiResult<Json<Vec<ProposalRow>>> {
    let Query(q) = q.map_err(|e| ApiError::bad(e.body_text()))?;
    if let Some(s) = q.status.as_deref() {
        if !["pending", "approved", "rejected"].contains(&s) {
            return Err(
                ApiError::bad(format!("status {s:?}: pending, approved or rejected"))
                    .field("status"),
            );
        }
    }
    Ok(Json(st.db()?.proposals(q.status.as_deref())?))
}

async fn proposal(State(st): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<ProposalRow>> {
    Ok(Json(st.db()?.proposal(id)?))
}

#[derive(Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct DecisionBody {
    approved: bool,
    #[serde(default)]
    comment: String,
}

/// The plant version the proposal's mission was planned on, when it was
/// planned here.
fn planned_on(db: &Store, proposal: &Proposal) -> Option<PlantVersion> {
    let r: MissionRef = proposal.mission_id.parse().ok()?;
    // Only its plant version: the plan itself is not parsed under the lock.
    let m = db.mission_raw(r.mission).ok()?;
    db.plant_version(m.plant_version_id?).ok()
}

/// The plant the proposal's mission was planned on, corrected by it.
fn corrected_plant(db: &Store, proposal: &Proposal) -> Option<(i64, PlantContent)> {
    let v = planned_on(db, proposal)?;
    Some((v.plant_id, apply_correction(&v.content, proposal)))
}

/// The rows a proposal moves: those of the plant version its mission was
/// planned on, as mapped and as the correction would lay them (what the
/// plant's new version holds if it is approved).
#[derive(Serialize, schemars::JsonSchema)]
pub struct ProposalRows {
    pub plant_version_id: i64,
    pub origin: GeoPoint,
    pub rows: Vec<RowOnMap>,
    pub corrected: Vec<RowOnMap>,
}

async fn proposal_rows(
    State(st): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<ProposalRows>> {
    let (proposal, v) = {
        let db = st.db()?;
        let p = db.proposal(id)?;
        let proposal: Proposal = serde_json::from_value(p.proposal)
            .map_err(|e| ApiError::internal(format!("stored proposal: {e}")))?;
        let v = planned_on(&db, &proposal);
        (proposal, v)
    };
    let v = v.ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!(
                "mission {} of proposal {id} was not planned here: no rows to correct",
                proposal.mission_id
            ),
        )
    })?;
    // Linear in the plant's rows: off the async workers.
    let rows = st
        .work
        .cpu
        .run(move || -> ApiResult<ProposalRows> {
            let corrected = apply_correction(&v.content, &proposal).rows;
            let origin = v.content.origin;
            Ok(ProposalRows {
                plant_version_id: v.id,
                origin,
                rows: on_map(origin, v.content.rows)?,
                corrected: on_map(origin, corrected)?,
            })
        })
        .await??;
    Ok(Json(rows))
}

/// The plant content moved by the proposal's correction (core's
/// [`rowpilot_core::MapCorrection`], as the agent applies it to the rows it flies).
pub fn apply_correction(c: &PlantContent, p: &Proposal) -> PlantContent {
    PlantContent {
        origin: c.origin,
        rows: c.rows.iter().map(|r| p.correction.apply_row(r)).collect(),
    }
}

async fn decide(
    c: Caller,
    State(st): State<AppState>,
    Path(id): Path<i64>,
    JsonBody(b): JsonBody,
) -> ApiResult<Json<Decided>> {
    let d: DecisionBody = parse(&b)?;
    if d.comment.len() > 2000 {
        return Err(ApiError::bad("comment is over 2000 characters").field("comment"));
    }
    let (p, decision) = {
        let mut db = st.db()?;
        let p = db.proposal(id)?;
        let proposal: Proposal = serde_json::from_value(p.proposal.clone())
            .map_err(|e| ApiError::internal(format!("stored proposal: {e}")))?;
        let corrected = if d.approved {
            corrected_plant(&db, &proposal)
        } else {
            None
        };
        // Stored (and synced) before this returns, and before any publishing.
        let decision = db.decide(
            id,
            d.approved,
            &d.comment,
            &c.user.name,
            corrected.as_ref().map(|(pid, content)| (*pid, content)),
        )?;
        (p, decision)
    };
    // Only now, with the decision on disk, does the agent hear of it.
    let published = match &st.bridge {
        Some(b) => {
            let msg = crate::bridge::decision_message(&p, &decision);
            b.publish_decision(&p.vehicle_id, id, &msg).await
        }
        None => Err("no Zenoh session: the decision is stored, not sent".into()),
    };
    Ok(Json(Decided {
        decision,
        published: published.is_ok(),
        warning: published.err(),
    }))
}
