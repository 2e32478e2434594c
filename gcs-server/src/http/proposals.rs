//! Map-correction proposals from the vehicles: listed, read, and decided
//! by an operator (stored first, then published to the vehicle; an
//! approved one also makes a corrected version of the plant).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::routing::{get, post};
use axum::Json;
use rowpilot_core::Row;
use serde::{Deserialize, Serialize};

use super::extract::parse;
use super::Access::At;
use super::{ApiError, ApiResult, AppState, Caller, JsonBody, RouteDoc};
use crate::auth::Role::{Operator, Viewer};
use crate::store::{DecisionRow, PlantContent, ProposalRow, Store};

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

/// The plant the proposal's mission was planned on, corrected by it.
fn corrected_plant(
    db: &Store,
    proposal: &rowpilot_core::protocol::Proposal,
) -> Option<(i64, PlantContent)> {
    // Mission ids are "m<id>" or "m<id>-s<sortie>".
    let id: i64 = proposal
        .mission_id
        .strip_prefix('m')?
        .split('-')
        .next()?
        .parse()
        .ok()?;
    // Only its plant version: the plan itself is not parsed under the lock.
    let m = db.mission_raw(id).ok()?;
    let v = db.plant_version(m.plant_version_id?).ok()?;
    Some((v.plant_id, apply_correction(&v.content, proposal)))
}

/// Rotates the rows by `rotation_deg` (clockwise seen from above) about the
/// plant's reference point, then moves them by (north, east).
pub fn apply_correction(c: &PlantContent, p: &rowpilot_core::protocol::Proposal) -> PlantContent {
    let (s, co) = p.rotation_deg.to_radians().sin_cos();
    let f = |q: [f64; 2]| {
        [
            q[0] * co - q[1] * s + p.north_m,
            q[0] * s + q[1] * co + p.east_m,
        ]
    };
    PlantContent {
        origin: c.origin,
        rows: c
            .rows
            .iter()
            .map(|r| Row {
                start: f(r.start),
                end: f(r.end),
                ..r.clone()
            })
            .collect(),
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
        let proposal: rowpilot_core::protocol::Proposal =
            serde_json::from_value(p.proposal.clone())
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
