//! Map-correction proposals from the vehicles and the operator's decision
//! on each: a proposal is decided once, and the decision is kept until the
//! agent acknowledges it, so that a vehicle offline at the time hears of it
//! when it comes back.

use rusqlite::{params, OptionalExtension};
use schemars::JsonSchema;
use serde::Serialize;

use super::plants::insert_next_version;
use super::{now, Found, PlantContent, Result, Store, StoreError};

/// Where a proposal stands, as the `status` column holds it.
#[derive(JsonSchema)]
#[serde(rename_all = "snake_case")]
#[allow(dead_code)] // a schema: the column is read as text
enum ProposalStatus {
    Pending,
    Approved,
    Rejected,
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

impl Store {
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
        let ids: Vec<i64> = self.select(
            "SELECT id FROM proposals WHERE (?1 IS NULL OR status = ?1) ORDER BY id DESC",
            [status],
            |r| r.get(0),
        )?;
        ids.into_iter().map(|id| self.proposal(id)).collect()
    }

    pub fn proposal(&self, id: i64) -> Result<ProposalRow> {
        let (vehicle_id, proposal_id, mission_id, flight_id, json, status, received_at) = self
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
            .found("proposal", id)?;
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
        let status: String = tx
            .query_row(
                "SELECT status FROM proposals WHERE id = ?1",
                [proposal],
                |r| r.get(0),
            )
            .found("proposal", proposal)?;
        if status != "pending" {
            return Err(StoreError::Conflict(format!(
                "proposal {proposal} is already {status}"
            )));
        }
        let version_id = match corrected {
            Some((plant_id, content)) if approved => Some(insert_next_version(
                &tx,
                plant_id,
                content,
                &format!("map correction from proposal {proposal}"),
                operator,
            )?),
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_decision_is_taken_once_and_acknowledged() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Store::open(&dir.path().join("gcs.db")).unwrap();
        let p = rowpilot_core::protocol::Proposal {
            v: 1,
            id: "p1".into(),
            time_s: 3.0,
            mission_id: "m1".into(),
            correction: rowpilot_core::MapCorrection {
                north_m: 1.0,
                east_m: -0.5,
                rotation_deg: 0.2,
                sigma_north_m: 0.1,
                sigma_east_m: 0.1,
                sigma_rotation_deg: 0.05,
                rows_used: 3,
            },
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
