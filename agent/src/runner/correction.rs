//! The plant-level map correction: proposing one from the rows flown,
//! gating it (automatic below `auto_limit_m`, the operator's decision above,
//! never past `max_correction_m`), and applying it to the rows still to fly.

use super::*;

/// The proposal awaiting the operator's decision (its correction is what
/// an approval applies).
#[derive(Debug, Clone)]
pub(super) struct Pending {
    pub(super) proposal: Proposal,
}

impl Runner {
    /// The operator's decision on a proposal.
    pub fn on_decision(&mut self, d: &Decision) {
        let Some(p) = self.pending.as_ref() else {
            self.event(
                EventKind::DecisionReceived,
                "decision for no pending proposal: ignored",
                Some(d.proposal_id.clone()),
            );
            return;
        };
        if p.proposal.id != d.proposal_id {
            let msg = format!(
                "decision for {} but {} is pending: ignored",
                d.proposal_id, p.proposal.id
            );
            self.event(
                EventKind::DecisionReceived,
                msg,
                Some(d.proposal_id.clone()),
            );
            return;
        }
        let p = self.pending.take().expect("checked");
        if d.approved {
            self.event(
                EventKind::DecisionReceived,
                format!("approved by {}: {}", d.operator, d.comment),
                Some(d.proposal_id.clone()),
            );
            self.apply_correction(p.proposal.correction, &p.proposal.id);
        } else {
            self.event(
                EventKind::DecisionReceived,
                format!("rejected by {}: {}", d.operator, d.comment),
                Some(d.proposal_id.clone()),
            );
        }
    }

    /// Applies `c` to the remaining rows, scaled down to max_correction_m.
    pub(super) fn apply_correction(&mut self, c: MapCorrection, id: &str) {
        let points = self.map_points();
        let max = self.cfg.corrections.max_correction_m;
        let mag = c.magnitude_m(&points);
        let c = if mag > max {
            let k = max / mag;
            MapCorrection {
                north_m: c.north_m * k,
                east_m: c.east_m * k,
                rotation_deg: c.rotation_deg * k,
                ..c
            }
        } else {
            c
        };
        let msg = format!(
            "map correction {:.2} m N, {:.2} m E, {:.2} deg ({:.2} m at most{}) on the remaining rows",
            c.north_m,
            c.east_m,
            c.rotation_deg,
            c.magnitude_m(&points),
            if mag > max { ", scaled down to max_correction_m" } else { "" }
        );
        // The in-row loop's carried shift was measured against the old
        // line, at the exit of the row it was found on: keep the physical
        // line the same there (see `finish_guidance`). A row being flown
        // carries its own shift, measured against the line now in force,
        // when it ends.
        let exit_of = |r: &Self, i: usize| r.row_line(i).1;
        let before = self.carry_from.map(|i| (i, exit_of(self, i)));
        self.applied = Some(c);
        if let Some((i, m0)) = before {
            let m1 = exit_of(self, i);
            self.carry_ne = [
                self.carry_ne[0] - (m1[0] - m0[0]),
                self.carry_ne[1] - (m1[1] - m0[1]),
            ];
        }
        self.event(EventKind::CorrectionApplied, msg, Some(id.to_string()));
    }

    pub(super) fn map_points(&self) -> Vec<[f64; 2]> {
        self.rows
            .iter()
            .flat_map(|r| [r.map_entry, r.map_exit])
            .collect()
    }

    /// After a row: estimate the plant-level correction, propose it when
    /// confident, apply it when the gate allows. Returns the proposal made.
    pub(super) fn maybe_propose(&mut self) -> Option<Proposal> {
        let cc = self.cfg.corrections.clone();
        if self.rows_done < cc.min_rows {
            return None;
        }
        let est = self.fit.estimate()?;
        let course = self.rows.first().map(|r| {
            let (a, b) = (r.map_entry, r.map_exit);
            (b[1] - a[1]).atan2(b[0] - a[0])
        })?;
        // The across-row sigma: only that component is observable from the
        // rows' lateral offsets (parallel rows), see docs/guidance.md.
        let sigma_across = self
            .fit
            .sigma_along_m(course + std::f64::consts::FRAC_PI_2)
            .unwrap_or(f64::INFINITY);
        if sigma_across > cc.max_sigma_m || est.sigma_rotation_deg > cc.max_sigma_deg {
            return None;
        }
        let points = self.map_points();
        if let Some(last) = &self.last_proposed {
            let moved = points
                .iter()
                .map(|p| {
                    let (a, b) = (est.apply(*p), last.apply(*p));
                    (a[0] - b[0]).hypot(a[1] - b[1])
                })
                .fold(0.0, f64::max);
            if moved < cc.republish_m {
                return None;
            }
        }
        let magnitude = est.magnitude_m(&points);
        let needs_approval = cc.mode == CorrectionMode::Approval && magnitude > cc.auto_limit_m;
        self.proposals_made += 1;
        let mission_id = self
            .mission
            .as_ref()
            .map(|m| m.id.clone())
            .unwrap_or_default();
        let proposal = Proposal::of(
            format!("{mission_id}-p{}", self.proposals_made),
            self.now.time_s,
            mission_id,
            &est,
            magnitude,
            needs_approval,
        );
        self.last_proposed = Some(est);
        if needs_approval {
            self.pending = Some(Pending {
                proposal: proposal.clone(),
            });
        } else {
            self.pending = None;
            self.apply_correction(est, &proposal.id);
        }
        Some(proposal)
    }

    /// Proposals made since the last call.
    pub fn take_proposal(&mut self) -> Option<Proposal> {
        self.new_proposal.take()
    }
}
