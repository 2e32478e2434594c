//! The ground-station stand-in on Zenoh for ArduPilot flights: it sends
//! the mission and commands, approves proposals, and keeps what the agent
//! says and the truth samples taken on a row, for [`Station::score`].

use std::time::{Duration, Instant};

use anyhow::bail;
use rowpilot_bus::BusConfig;
use rowpilot_core::protocol::{
    Command as AgentCommand, CommandKind, Event, EventKind, MissionMsg, MissionState, Payload,
    Progress, Proposal, Telemetry, Topic, Truth, VehicleId,
};
use rowpilot_core::Mission;
use serde::Serialize;

use crate::sitl::{approve, over_row, subscribe, Sub};

/// The ground-station stand-in on Zenoh: sends missions and commands,
/// approves proposals, and collects what the agent says and the truth.
pub struct Station {
    session: rowpilot_bus::zenoh::Session,
    vehicle: VehicleId,
    subs: Subs,
    pub events: Vec<Event>,
    pub state: MissionState,
    pub row_index: Option<usize>,
    pub last_progress: Option<Progress>,
    pub last_telemetry: Option<Telemetry>,
    pub last_truth: Option<Truth>,
    pub verbose: bool,
    /// Truth samples while on a row (run-in and run-out included).
    pub scored: Vec<Scored>,
    /// Scoring is paused while this is set (a fault being injected).
    pub scoring: bool,
    row_since: Option<(usize, f64)>,
    /// The plant's true rows, for [`Scored::over_true_row`].
    pub true_rows: Vec<rowpilot_core::Row>,
}

/// One truth sample on a row.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Scored {
    pub time_s: f64,
    pub row: usize,
    /// Seconds since the row started.
    pub on_row_s: f64,
    /// The agent's along-track position on the row then, metres from the
    /// entry.
    pub along_m: Option<f64>,
    pub xtrack_m: f64,
    pub heading_error_deg: f64,
    /// The vehicle truly between the ends of the true row nearest it.
    pub over_true_row: bool,
}

struct Subs {
    truth: Sub,
    progress: Sub,
    events: Sub,
    proposals: Sub,
    telemetry: Sub,
}

impl Station {
    pub fn connect(endpoint: &str, vehicle: &VehicleId) -> anyhow::Result<Self> {
        let session = rowpilot_bus::open(&BusConfig::peer(&["tcp/127.0.0.1:0"], &[endpoint]))?;
        let sub = |k: String| subscribe(&session, k);
        let subs = Subs {
            truth: sub(vehicle.truth_key())?,
            progress: sub(vehicle.key(Topic::Progress))?,
            events: sub(vehicle.key(Topic::Event))?,
            proposals: sub(vehicle.key(Topic::Proposal))?,
            telemetry: sub(vehicle.key(Topic::Telemetry))?,
        };
        Ok(Self {
            session,
            vehicle: vehicle.clone(),
            subs,
            events: Vec::new(),
            state: MissionState::Idle,
            row_index: None,
            last_progress: None,
            last_telemetry: None,
            last_truth: None,
            verbose: false,
            scored: Vec::new(),
            scoring: true,
            row_since: None,
            true_rows: Vec::new(),
        })
    }

    /// Takes in everything that arrived; approves proposals.
    pub fn poll(&mut self) -> anyhow::Result<()> {
        while let Ok(Some(s)) = self.subs.events.try_recv() {
            let e: Event = rowpilot_bus::decode_sample(&s)?;
            if self.verbose {
                eprintln!("[{:7.2}] event {:?}: {}", e.time_s, e.kind, e.message);
            }
            self.events.push(e);
        }
        while let Ok(Some(s)) = self.subs.proposals.try_recv() {
            let p: Proposal = rowpilot_bus::decode_sample(&s)?;
            if p.needs_approval {
                approve(&self.session, &self.vehicle, &p, "e2e")?;
            }
        }
        while let Ok(Some(s)) = self.subs.progress.try_recv() {
            let p: Progress = rowpilot_bus::decode_sample(&s)?;
            if self.verbose && (p.state != self.state || p.row_index != self.row_index) {
                eprintln!(
                    "[{:7.2}] progress {:?} row {:?} along {:?}",
                    p.time_s, p.state, p.row_index, p.along_m
                );
            }
            self.state = p.state;
            let on_row = (p.state == MissionState::OnRow)
                .then_some(p.row_index)
                .flatten();
            match (on_row, self.row_since) {
                (Some(i), Some((j, _))) if i == j => {}
                (Some(i), _) => self.row_since = Some((i, p.time_s)),
                (None, _) => self.row_since = None,
            }
            self.row_index = p.row_index;
            self.last_progress = Some(p);
        }
        while let Ok(Some(s)) = self.subs.telemetry.try_recv() {
            self.last_telemetry = Some(rowpilot_bus::decode_sample(&s)?);
        }
        while let Ok(Some(s)) = self.subs.truth.try_recv() {
            let t: Truth = rowpilot_bus::decode_sample(&s)?;
            if let (true, Some((row, since))) = (self.scoring, self.row_since) {
                if let (Some(x), Some(h)) = (t.cross_track_m, t.heading_error_deg) {
                    let over_true_row = (self.true_rows.iter())
                        .find(|r| t.nearest_row.as_deref() == Some(r.id.as_str()))
                        .is_some_and(|r| over_row(r, &t));
                    self.scored.push(Scored {
                        over_true_row,
                        time_s: t.time_s,
                        row,
                        on_row_s: t.time_s - since,
                        along_m: self.last_progress.as_ref().and_then(|p| p.along_m),
                        xtrack_m: x,
                        heading_error_deg: h,
                    });
                }
            }
            self.last_truth = Some(t);
        }
        Ok(())
    }

    pub fn send_mission(&self, mission: &Mission) -> anyhow::Result<()> {
        let msg = MissionMsg {
            v: MissionMsg::VERSION,
            mission: mission.clone(),
        };
        rowpilot_bus::put(&self.session, &self.vehicle.key(Topic::Mission), &msg)?;
        Ok(())
    }

    pub fn send_command(&self, id: &str, command: CommandKind) -> anyhow::Result<()> {
        let c = AgentCommand {
            v: AgentCommand::VERSION,
            id: id.into(),
            command,
        };
        rowpilot_bus::put(&self.session, &self.vehicle.key(Topic::Command), &c)?;
        Ok(())
    }

    /// Polls until `f` holds; whether it did within `within`.
    pub fn wait(
        &mut self,
        within: Duration,
        mut f: impl FnMut(&Station) -> bool,
    ) -> anyhow::Result<bool> {
        let end = Instant::now() + within;
        loop {
            self.poll()?;
            if f(self) {
                return Ok(true);
            }
            if Instant::now() > end {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The first event of `kind` (and, with `ref_id`, for it) after event
    /// number `from`.
    pub fn event_after(
        &self,
        from: usize,
        kind: EventKind,
        ref_id: Option<&str>,
    ) -> Option<&Event> {
        self.events[from.min(self.events.len())..]
            .iter()
            .find(|e| e.kind == kind && ref_id.is_none_or(|r| e.ref_id.as_deref() == Some(r)))
    }

    /// Sends the mission until accepted and `start` until accepted (the
    /// agent refuses it while the autopilot has no home or position).
    pub fn start_mission(&mut self, mission: &Mission, within: Duration) -> anyhow::Result<()> {
        let end = Instant::now() + within;
        let from = self.events.len();
        let mut last = Instant::now() - Duration::from_secs(10);
        while self
            .event_after(from, EventKind::MissionAccepted, None)
            .is_none()
        {
            if Instant::now() > end {
                bail!("mission never accepted: {:?}", self.events.last());
            }
            if last.elapsed() > Duration::from_millis(500) {
                self.send_mission(mission)?;
                last = Instant::now();
            }
            self.poll()?;
            std::thread::sleep(Duration::from_millis(10));
        }
        let mut n = 0;
        loop {
            let id = format!("start-{n}");
            let sent = self.events.len();
            self.send_command(&id, CommandKind::Start)?;
            let answered = self.wait(Duration::from_secs(2), |s| {
                s.event_after(sent, EventKind::CommandAccepted, Some(&id))
                    .is_some()
                    || s.event_after(sent, EventKind::CommandRejected, Some(&id))
                        .is_some()
            })?;
            if answered
                && self
                    .event_after(sent, EventKind::CommandAccepted, Some(&id))
                    .is_some()
            {
                return Ok(());
            }
            if Instant::now() > end {
                bail!(
                    "start never accepted: {:?}",
                    self.event_after(sent, EventKind::CommandRejected, Some(&id))
                );
            }
            n += 1;
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}
