//! The Zenoh bridge between the ground station and the agents.
//!
//! It owns the ground station's Zenoh session: discovery of vehicles by
//! their liveliness tokens (`rowpilot/*/alive`, with history, so agents
//! already running are found at start), what agents publish (telemetry,
//! detection, progress, proposals, events, overlay frames) into the store
//! and the live hub, and what the operator sends (missions, commands,
//! decisions). Order matters where the audit log does: a proposal is stored
//! before browsers hear of it; a decision is stored (by the API, durably)
//! before it is published; the agent's `decision_received` event (its
//! `ref_id` the proposal id) is recorded as the acknowledgement.
//!
//! Telemetry is stored downsampled to one point per second per vehicle
//! while a flight (a mission sent to it) is open; all of it goes live.
//! Every message passes [`Links`] first: a vehicle over its budget has the
//! excess dropped unread, so one vehicle cannot slow the others.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rowpilot_bus::zenoh::qos::CongestionControl;
use rowpilot_bus::zenoh::sample::{Sample, SampleKind};
use rowpilot_bus::zenoh::Session;
use rowpilot_bus::{BusConfig, BusError};
use rowpilot_core::protocol::{
    self, Command, CommandKind, Decision, DetectionMsg, Event, EventKind, MissionMsg, MissionState,
    OverlayMeta, Payload, Progress, Proposal, Telemetry, Topic, VehicleId, ALIVE_ALL,
};
use rowpilot_core::{GeoPoint, Mission};

use crate::links::{Admit, Budget, LinkStats, Links};
use crate::live::{self, FrameHead, Hub, LiveMessage};
use crate::store::{DecisionRow, ProposalRow, Store};

/// Seconds of vehicle time between two stored track points.
pub const TRACK_PERIOD_S: f64 = 1.0;

#[derive(Default)]
struct VehicleState {
    flight: Option<i64>,
    last_track_s: Option<f64>,
}

/// The running bridge; cheap to clone (the session is shared).
#[derive(Clone)]
pub struct Bridge {
    session: Session,
    store: Arc<Mutex<Store>>,
    hub: Hub,
    vehicles: Arc<Mutex<HashMap<String, VehicleState>>>,
    links: Arc<Links>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Bridge {
    /// Opens the session and starts listening.
    pub async fn start(
        config: BusConfig,
        store: Arc<Mutex<Store>>,
        hub: Hub,
        budget: Budget,
    ) -> Result<Self, BusError> {
        // Opening waits on zenoh's own runtime: keep it off the async
        // worker threads.
        let session = tokio::task::spawn_blocking(move || rowpilot_bus::open(&config))
            .await
            .map_err(|e| BusError::Open(e.to_string()))??;
        let bridge = Self {
            session,
            store,
            hub,
            vehicles: Arc::default(),
            links: Arc::new(Links::new(budget)),
        };
        let live = bridge
            .session
            .liveliness()
            .declare_subscriber(ALIVE_ALL)
            .history(true)
            .await
            .map_err(|e| BusError::Open(format!("liveliness subscriber: {e}")))?;
        let b = bridge.clone();
        tokio::spawn(async move {
            while let Ok(s) = live.recv_async().await {
                b.on_liveliness(&s);
            }
        });
        for topic in [
            Topic::Telemetry,
            Topic::Detection,
            Topic::Progress,
            Topic::Proposal,
            Topic::Event,
            Topic::Frame,
        ] {
            let sub = bridge
                .session
                .declare_subscriber(topic.all_vehicles())
                .await
                .map_err(|e| BusError::Open(format!("subscriber {}: {e}", topic.chunk())))?;
            let b = bridge.clone();
            tokio::spawn(async move {
                while let Ok(s) = sub.recv_async().await {
                    b.on_sample(topic, &s);
                }
            });
        }
        Ok(bridge)
    }

    fn on_liveliness(&self, s: &Sample) {
        let Some((vehicle, Topic::Alive)) = Topic::parse_key(s.key_expr().as_str()) else {
            return;
        };
        let alive = s.kind() == SampleKind::Put;
        if let Err(e) = lock(&self.store).vehicle_seen(vehicle.as_str(), alive) {
            tracing::error!(%vehicle, "storing the vehicle: {e}");
        }
        if alive {
            // A decision put while the agent was away reached nobody (a
            // Zenoh put without subscribers succeeds): send again what it
            // has not acknowledged. The agent ignores a decision on a
            // proposal it no longer holds, and says so.
            let b = self.clone();
            let v = vehicle.as_str().to_string();
            tokio::spawn(async move { b.resend_decisions(&v).await });
        }
        self.hub
            .json(&LiveMessage::Vehicle { vehicle, alive }, Instant::now());
    }

    fn on_sample(&self, topic: Topic, s: &Sample) {
        let arrived = Instant::now();
        let Some((vehicle, t)) = Topic::parse_key(s.key_expr().as_str()) else {
            return;
        };
        if t != topic {
            return;
        }
        if let Admit::Drop { tell } =
            self.links
                .admit(vehicle.as_str(), topic, s.payload().len(), arrived)
        {
            if let Some(n) = tell {
                tracing::warn!(%vehicle, topic = topic.chunk(), dropped = n,
                    "over its rate budget: dropping what exceeds it unread");
            }
            return;
        }
        if let Err(e) = self.handle(&vehicle, topic, s, arrived) {
            // A bad payload from one agent must not stop the bridge, nor
            // a flood of them its log.
            if let Some(n) = self.links.refused(vehicle.as_str(), arrived) {
                tracing::warn!(%vehicle, topic = topic.chunk(), since_last_told = n, "refused: {e}");
            }
        }
    }

    /// Every vehicle's link as the station hears it.
    pub fn links(&self) -> Vec<LinkStats> {
        self.links.stats(Instant::now())
    }

    fn handle(
        &self,
        vehicle: &VehicleId,
        topic: Topic,
        s: &Sample,
        arrived: Instant,
    ) -> Result<(), String> {
        let decode = |s: &Sample| s.payload().to_bytes().into_owned();
        let e = |e: protocol::ProtocolError| e.to_string();
        let v = vehicle.as_str();
        match topic {
            Topic::Telemetry => {
                let t: Telemetry = protocol::decode(&decode(s)).map_err(e)?;
                self.links.telemetry(v, t.seq, arrived);
                self.track(v, &t).map_err(|e| e.to_string())?;
                self.hub.json(
                    &LiveMessage::Telemetry {
                        vehicle: vehicle.clone(),
                        data: t,
                    },
                    arrived,
                );
            }
            Topic::Detection => {
                let d: DetectionMsg = protocol::decode(&decode(s)).map_err(e)?;
                self.hub.json(
                    &LiveMessage::Detection {
                        vehicle: vehicle.clone(),
                        data: d,
                    },
                    arrived,
                );
            }
            Topic::Progress => {
                let p: Progress = protocol::decode(&decode(s)).map_err(e)?;
                if p.state == MissionState::Done {
                    let flight = lock(&self.vehicles)
                        .get_mut(v)
                        .and_then(|st| st.flight.take());
                    if let Some(f) = flight {
                        lock(&self.store)
                            .end_flight(f, "done")
                            .map_err(|e| e.to_string())?;
                    }
                }
                self.hub.json(
                    &LiveMessage::Progress {
                        vehicle: vehicle.clone(),
                        data: p,
                    },
                    arrived,
                );
            }
            Topic::Proposal => {
                let p: Proposal = protocol::decode(&decode(s)).map_err(e)?;
                let flight = lock(&self.vehicles).get(v).and_then(|st| st.flight);
                let id = lock(&self.store)
                    .insert_proposal(v, &p, flight)
                    .map_err(|e| e.to_string())?;
                self.hub.json(
                    &LiveMessage::Proposal {
                        vehicle: vehicle.clone(),
                        id,
                        data: p,
                    },
                    arrived,
                );
            }
            Topic::Event => {
                let ev: Event = protocol::decode(&decode(s)).map_err(e)?;
                self.links.event(v, ev.seq);
                let flight = lock(&self.vehicles).get(v).and_then(|st| st.flight);
                {
                    let mut db = lock(&self.store);
                    db.add_event(v, flight, &ev).map_err(|e| e.to_string())?;
                    if ev.kind == EventKind::DecisionReceived {
                        if let Some(pid) = &ev.ref_id {
                            db.acknowledge_decision(v, pid).map_err(|e| e.to_string())?;
                        }
                    }
                }
                self.hub.json(
                    &LiveMessage::Event {
                        vehicle: vehicle.clone(),
                        data: ev,
                    },
                    arrived,
                );
            }
            Topic::Frame => {
                let meta: OverlayMeta =
                    rowpilot_bus::attachment_of(s).map_err(|e| e.to_string())?;
                let head = FrameHead {
                    vehicle: vehicle.clone(),
                    meta,
                };
                self.hub
                    .frame(live::frame_message(&head, &decode(s)), arrived);
            }
            _ => {}
        }
        Ok(())
    }

    fn track(&self, v: &str, t: &Telemetry) -> Result<(), crate::store::StoreError> {
        let mut vehicles = lock(&self.vehicles);
        let st = vehicles.entry(v.to_string()).or_default();
        let Some(flight) = st.flight else {
            return Ok(());
        };
        if st
            .last_track_s
            .is_some_and(|last| (t.time_s - last).abs() < TRACK_PERIOD_S)
        {
            return Ok(());
        }
        st.last_track_s = Some(t.time_s);
        drop(vehicles);
        let geo = match (t.lat_deg, t.lon_deg, t.alt_m) {
            (Some(lat), Some(lon), Some(alt)) => Some(GeoPoint {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: alt,
            }),
            _ => None,
        };
        lock(&self.store).add_track_point(
            flight,
            t.time_s,
            geo,
            t.position_ned,
            t.row_id.as_deref(),
            t.cross_track_m,
            t.line_lost,
        )
    }

    async fn put<P: Payload>(&self, key: String, p: &P) -> Result<(), String> {
        self.session
            .put(key.clone(), protocol::encode(p))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| format!("zenoh put on {key}: {e}"))
    }

    /// Sends a mission to a vehicle and opens a flight for it.
    pub async fn send_mission(
        &self,
        vehicle: &VehicleId,
        mission: Mission,
        mission_db_id: i64,
    ) -> Result<i64, String> {
        let msg = MissionMsg {
            v: MissionMsg::VERSION,
            mission,
        };
        self.put(vehicle.key(Topic::Mission), &msg).await?;
        let flight = {
            let mut db = lock(&self.store);
            db.vehicle_seen_if_new(vehicle.as_str())
                .and_then(|_| db.start_flight(vehicle.as_str(), Some(mission_db_id)))
                .map_err(|e| e.to_string())?
        };
        let mut vs = lock(&self.vehicles);
        let st = vs.entry(vehicle.to_string()).or_default();
        st.flight = Some(flight);
        st.last_track_s = None;
        Ok(flight)
    }

    /// Sends a command; returns its id (the agent's event repeats it).
    pub async fn send_command(
        &self,
        vehicle: &VehicleId,
        kind: CommandKind,
    ) -> Result<String, String> {
        let id = format!("c-{}", &crate::auth::new_token()[..12]);
        let c = Command {
            v: Command::VERSION,
            id: id.clone(),
            command: kind,
        };
        self.put(vehicle.key(Topic::Command), &c).await?;
        Ok(id)
    }

    /// Publishes a stored decision to the proposing vehicle and records
    /// when it went out.
    async fn resend_decisions(&self, vehicle: &str) {
        let pending = match lock(&self.store).unacknowledged_decisions(vehicle) {
            Ok(p) => p,
            Err(e) => {
                tracing::error!(%vehicle, "reading its decisions: {e}");
                return;
            }
        };
        for p in pending {
            let Some(d) = &p.decision else { continue };
            if let Err(e) = self
                .publish_decision(vehicle, p.id, &decision_message(&p, d))
                .await
            {
                tracing::warn!(%vehicle, proposal = %p.proposal_id, "re-sending the decision: {e}");
            }
        }
    }

    pub async fn publish_decision(
        &self,
        vehicle: &str,
        proposal_row: i64,
        d: &Decision,
    ) -> Result<(), String> {
        let vehicle = VehicleId::new(vehicle).map_err(|e| e.to_string())?;
        self.put(vehicle.key(Topic::Decision), d).await?;
        lock(&self.store)
            .mark_decision_published(proposal_row)
            .map_err(|e| e.to_string())
    }
}

/// The wire message of a stored decision.
pub fn decision_message(p: &ProposalRow, d: &DecisionRow) -> Decision {
    Decision {
        v: Decision::VERSION,
        proposal_id: p.proposal_id.clone(),
        approved: d.approved,
        comment: d.comment.clone(),
        operator: d.operator.clone(),
    }
}
