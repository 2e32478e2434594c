//! The probe: a session on the router that hears every vehicle and SITL.
//! It owns each vehicle's [`Watch`] (mission accepted, started, finished,
//! killed, its telemetry rates at the station) and scores each from its
//! progress and its SITL's truth, as `sitl-bench` does one flight.

use std::collections::HashMap;
use std::time::Instant;

use rowpilot_bus::zenoh::Session;
use rowpilot_bus::{BusConfig, BusMode};
use rowpilot_core::protocol::{
    self, EventKind, MissionState, Progress, Proposal, Telemetry, Topic, Truth, VehicleId,
    SIM_TRUTH_ALL,
};
use rowpilot_core::{Mission, Row};

use super::api::{approve, Api};
use crate::sitl::{past_rows, subscribe, Scorer, Sub};

/// Per-vehicle state of the probe.
#[derive(Default)]
pub(super) struct Watch {
    pub scorer: Scorer,
    pub state: Option<MissionState>,
    pub rows_done: usize,
    pub accepted: bool,
    pub started: bool,
    pub finished: bool,
    pub killed: bool,
    pub flew_first_row: bool,
    pub mission: Option<Mission>,
    /// When it was started, and the station's rate readings since 5 s
    /// after (the window full of flight).
    pub started_at: Option<Instant>,
    pub rates: Vec<f64>,
}

/// The probe's subscriptions on the router and what it learned of each
/// vehicle.
pub(super) struct Probe {
    progress: Sub,
    events: Sub,
    proposals: Sub,
    telemetry: Sub,
    truth: Sub,
    /// Kept after the subscribers, which it outlives.
    _session: Session,
    /// Each vehicle's, by its id.
    pub watch: HashMap<String, Watch>,
}

/// The vehicle a key of the agents' topics is for.
fn vehicle_of(key: &str) -> Option<String> {
    Topic::parse_key(key).map(|(v, _)| v.to_string())
}

impl Probe {
    /// A client of the router at `router_ep`, watching the vehicles `ids`.
    pub(super) fn open(router_ep: &str, ids: &[VehicleId]) -> anyhow::Result<Self> {
        let session = rowpilot_bus::open(&BusConfig {
            mode: BusMode::Client,
            ..BusConfig::peer(&[], &[router_ep])
        })?;
        let sub = |k: String| subscribe(&session, k);
        Ok(Self {
            progress: sub(Topic::Progress.all_vehicles())?,
            events: sub(Topic::Event.all_vehicles())?,
            proposals: sub(Topic::Proposal.all_vehicles())?,
            telemetry: sub(Topic::Telemetry.all_vehicles())?,
            truth: sub(SIM_TRUTH_ALL.to_string())?,
            _session: session,
            watch: ids
                .iter()
                .map(|id| (id.to_string(), Watch::default()))
                .collect(),
        })
    }

    /// Takes in everything that arrived, approving proposals at the
    /// station; `true_rows` are the plant's, to score against.
    pub(super) fn take_in(&mut self, api: &Api, true_rows: &[Row]) -> anyhow::Result<()> {
        let watch = &mut self.watch;
        while let Ok(Some(s)) = self.events.try_recv() {
            let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                continue;
            };
            let Ok(e) = protocol::decode::<protocol::Event>(&s.payload().to_bytes()) else {
                continue;
            };
            let Some(w) = watch.get_mut(&v) else { continue };
            match e.kind {
                EventKind::MissionAccepted => w.accepted = true,
                EventKind::CommandAccepted => {
                    w.started = true;
                    w.started_at.get_or_insert_with(Instant::now);
                }
                _ => {}
            }
        }
        while let Ok(Some(s)) = self.proposals.try_recv() {
            if let Ok(p) = protocol::decode::<Proposal>(&s.payload().to_bytes()) {
                if p.needs_approval {
                    approve(api, &p)?;
                }
            }
        }
        while let Ok(Some(s)) = self.progress.try_recv() {
            let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                continue;
            };
            let Ok(p) = protocol::decode::<Progress>(&s.payload().to_bytes()) else {
                continue;
            };
            let Some(w) = watch.get_mut(&v) else { continue };
            w.scorer.progress(&p);
            w.state = Some(p.state);
            w.rows_done = p.rows_done;
            w.flew_first_row |= p.rows_done >= 1;
            if w.started && past_rows(p.state) {
                w.finished = true;
            }
        }
        while let Ok(Some(s)) = self.telemetry.try_recv() {
            let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                continue;
            };
            let Some(w) = watch.get_mut(&v) else { continue };
            if let Ok(t) = protocol::decode::<Telemetry>(&s.payload().to_bytes()) {
                w.scorer.telemetry(&t);
            }
        }
        while let Ok(Some(s)) = self.truth.try_recv() {
            let key = s.key_expr().as_str();
            let Some(v) = key.rsplit('/').next() else {
                continue;
            };
            let Some(w) = watch.get_mut(v) else { continue };
            let Ok(t) = protocol::decode::<Truth>(&s.payload().to_bytes()) else {
                continue;
            };
            let Some(m) = &w.mission else { continue };
            let planned = |i: usize| -> Option<&Row> {
                let id = &m.rows.get(i)?.row.id;
                true_rows.iter().find(|r| &r.id == id)
            };
            w.scorer.truth(&t, planned);
        }
        Ok(())
    }
}
