//! The mission runner: the state machine that flies a PV-row mission.
//!
//! It owns the mission's states (docs/agent.md has the diagram): Ready ->
//! Arming -> TakingOff -> Transit -> OnRow -> (Transit -> OnRow)* ->
//! Returning or Landing -> Done, with Paused and Suspended beside them. It
//! is pure: the run loop feeds it the vehicle's state, the sightings, the
//! operator's commands and decisions, and the results of the autopilot
//! commands it asked for, and it answers with the set-point to stream (or
//! none), the autopilot commands to issue, and the events to publish. Its
//! clock is the vehicle's (message timestamps), so a flight in the SITL at
//! 10x runs the same as at 1x, and its tests need no autopilot.
//!
//! Safety rules it enforces: it streams only while it commands; when the
//! autopilot leaves the commanded mode (the pilot took over, or a failsafe)
//! or its heartbeat stops, it stops streaming and waits for `resume`; when
//! the vehicle disarms or the autopilot reboots, the mission stops and
//! nothing is streamed until a new `start`; every
//! set-point is clamped into the mission's geofence; a plant-level map
//! correction is applied only within `max_correction_m`, and in approval
//! mode one larger than `auto_limit_m` only after the operator approved it.
//!
//! Its parts: [`geometry`] (the mission in the autopilot's frame, the
//! geofence), [`row`] (one row flown), [`correction`] (the plant-level map
//! correction).

use rowpilot_core::geodesy::LocalFrame;
use rowpilot_core::protocol::{
    CommandKind, CompensatorState, Decision, Event, EventKind, MissionState, Payload, Proposal,
};
use rowpilot_core::{EndAction, GeoPoint, Mission};

use crate::config::{AgentConfig, CorrectionMode};
use crate::guidance::{
    edge_look_climb_m, EdgeLook, Entry, ExpectedRow, GuidanceConfig, MapCorrection, MapFit,
    MapObservation, RowGuidance, RowPattern, RowSighting, SightingUse,
};
use crate::link::{FlightMode, PositionTarget};

mod correction;
mod geometry;
mod row;

use correction::Pending;
use geometry::{carrot_3d, Placement, PreparedRow};
use row::RowRun;

/// An autopilot command the runner asks the run loop to issue (on a worker
/// thread, so that the set-point stream never waits for an acknowledgement).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    SetMode(FlightMode),
    Arm,
    /// Take off to this height above home, metres (ArduPilot's GUIDED needs
    /// it; PX4 climbs on the offboard set-point).
    Takeoff(f64),
    ReturnToLaunch,
    Land,
}

/// What the runner needs to know of the vehicle at a tick.
#[derive(Debug, Clone, Default)]
pub struct VehicleNow {
    /// Vehicle time, seconds.
    pub time_s: f64,
    /// Estimated local NED position (autopilot frame).
    pub ned: Option<[f64; 3]>,
    pub yaw_rad: f64,
    pub mode: Option<FlightMode>,
    pub armed: bool,
    /// Autopilot heartbeat within its timeout.
    pub link_ok: bool,
    /// Home: its geodetic point and its local NED position.
    pub home: Option<(GeoPoint, [f64; 3])>,
    /// Whether the autopilot is ArduPilot (takes off by command in GUIDED).
    pub ardupilot: bool,
    /// The autopilot's pre-arm checks pass (`true` when it does not say).
    pub armable: bool,
    /// Reboots of the autopilot seen since the link opened: a change means
    /// the vehicle the mission was started on is gone (disarmed, new EKF
    /// origin, new clock).
    pub boot: u64,
}

/// The runner's answer to a tick.
#[derive(Debug, Default)]
pub struct Tick {
    pub setpoint: Option<PositionTarget>,
    pub actions: Vec<Action>,
}

/// The states with their data.
#[derive(Debug, Clone)]
enum Phase {
    Idle,
    Ready,
    /// Streaming the hold set-point before asking for the mode and arming.
    Arming {
        since_s: f64,
        asked: bool,
    },
    TakingOff,
    Transit {
        row: usize,
    },
    /// The row being flown, with its loop.
    OnRow(Box<RowRun>),
    Paused {
        resume_to: Box<Phase>,
        hold: [f64; 3],
    },
    Suspended {
        resume_to: Box<Phase>,
        /// Re-entering the commanded mode after `resume`.
        resuming_since: Option<f64>,
    },
    Returning,
    Landing,
    Done,
}

impl Phase {
    fn state(&self) -> MissionState {
        match self {
            Phase::Idle => MissionState::Idle,
            Phase::Ready => MissionState::Ready,
            Phase::Arming { .. } => MissionState::Arming,
            Phase::TakingOff => MissionState::TakingOff,
            Phase::Transit { .. } => MissionState::Transit,
            Phase::OnRow(_) => MissionState::OnRow,
            Phase::Paused { .. } => MissionState::Paused,
            Phase::Suspended { .. } => MissionState::Suspended,
            Phase::Returning => MissionState::Returning,
            Phase::Landing => MissionState::Landing,
            Phase::Done => MissionState::Done,
        }
    }

    /// Whether the runner streams set-points and expects the offboard mode.
    fn commands(&self) -> bool {
        matches!(
            self,
            Phase::TakingOff | Phase::Transit { .. } | Phase::OnRow(_) | Phase::Paused { .. }
        )
    }
}

/// Seconds of set-points streamed before asking for the offboard mode: PX4
/// refuses it without a stream above 2 Hz.
const PRESTREAM_S: f64 = 0.6;
/// On a row the along-track reference advances at the feed-forward speed
/// by itself (a trajectory, as an autopilot's own mission does), but never
/// more than this far behind or this many seconds of speed ahead of the
/// vehicle: a vehicle held back by wind or a pause is not chased by a
/// reference that ran away.
const ROW_REF_BEHIND_M: f64 = 1.0;
const ROW_REF_AHEAD_S: f64 = 0.5;
/// Grace after asking for the offboard mode before a different mode counts
/// as the pilot's (the heartbeat reporting the new mode lags the ack).
const MODE_GRACE_S: f64 = 2.0;
/// Vertical acceptance of take-off and run-in points, metres.
const VERTICAL_ACCEPT_M: f64 = 0.6;
/// Along-row spacing of the observations fed to the map fit, metres: the
/// frames closer than this are not independent.
const MAP_OBS_SPACING_M: f64 = 2.0;
/// One-sigma of one map observation, metres: detector noise plus the GNSS
/// error the estimate cannot tell apart from the map's.
const MAP_OBS_SIGMA_M: f64 = 0.5;

/// The mission runner.
pub struct Runner {
    cfg: AgentConfig,
    guidance_cfg: GuidanceConfig,
    phase: Phase,
    mission: Option<Mission>,
    rows: Vec<PreparedRow>,
    /// Where `start` placed the mission in the autopilot's frame; kept
    /// until the next start.
    placed: Option<Placement>,
    rows_done: usize,
    /// The last physical lateral shift (true minus map, NED) the in-row
    /// loop found, carried to the next row.
    carry_ne: [f64; 2],
    /// The row whose loop found `carry_ne`: the shift holds at that row's
    /// exit, where its loop last measured the row (a serpentine's next
    /// entry is beside it).
    carry_from: Option<usize>,
    /// The plant-level correction in force, and the proposal waiting.
    applied: Option<MapCorrection>,
    pending: Option<Pending>,
    last_proposed: Option<MapCorrection>,
    proposals_made: u64,
    fit: MapFit,
    offboard_asked_s: Option<f64>,
    /// The autopilot's boot the mission was started on.
    boot: u64,
    events: Vec<Event>,
    now: VehicleNow,
    /// Set-point in force (for pause and telemetry).
    last_setpoint: Option<[f64; 3]>,
    progress_dirty: bool,
    queued: Vec<Action>,
    new_proposal: Option<Proposal>,
}

impl Runner {
    pub fn new(cfg: &AgentConfig) -> Self {
        let mut guidance_cfg = cfg.guidance;
        if !cfg.camera.enabled {
            // Without a camera no row is ever acquired: nothing to wait for
            // at the entries.
            guidance_cfg.entry_hold_s = 0.0;
        }
        Self {
            guidance_cfg,
            cfg: cfg.clone(),
            phase: Phase::Idle,
            mission: None,
            rows: Vec::new(),
            placed: None,
            rows_done: 0,
            carry_ne: [0.0; 2],
            carry_from: None,
            applied: None,
            pending: None,
            last_proposed: None,
            proposals_made: 0,
            fit: MapFit::new(10.0, 5.0),
            offboard_asked_s: None,
            boot: 0,
            events: Vec::new(),
            now: VehicleNow::default(),
            last_setpoint: None,
            progress_dirty: true,
            queued: Vec::new(),
            new_proposal: None,
        }
    }

    pub fn state(&self) -> MissionState {
        self.phase.state()
    }

    pub fn mission(&self) -> Option<&Mission> {
        self.mission.as_ref()
    }

    /// Index and id of the row being flown or flown to.
    pub fn current_row(&self) -> Option<(usize, String)> {
        let i = match &self.phase {
            Phase::Transit { row } => *row,
            Phase::OnRow(run) => run.row,
            Phase::Paused { resume_to, .. } | Phase::Suspended { resume_to, .. } => {
                match &**resume_to {
                    Phase::Transit { row } => *row,
                    Phase::OnRow(run) => run.row,
                    _ => return None,
                }
            }
            _ => return None,
        };
        Some((i, self.rows.get(i)?.id.clone()))
    }

    pub fn rows_done(&self) -> usize {
        self.rows_done
    }

    pub fn panel_down(&self) -> Option<f64> {
        self.placed.as_ref().map(|p| p.panel_down)
    }

    /// The row loop of the row being flown, paused or suspended on it too.
    pub fn guidance(&self) -> Option<&RowGuidance> {
        self.row_run().map(|r| &r.guidance)
    }

    /// The row being flown, paused or suspended on it too.
    fn row_run(&self) -> Option<&RowRun> {
        match &self.phase {
            Phase::OnRow(run) => Some(run),
            Phase::Paused { resume_to, .. } | Phase::Suspended { resume_to, .. } => {
                match &**resume_to {
                    Phase::OnRow(run) => Some(run),
                    _ => None,
                }
            }
            _ => None,
        }
    }

    /// The course of the row being flown or flown to, in the autopilot's
    /// frame [rad from North]; `None` when no row is.
    pub fn row_course_rad(&self) -> Option<f64> {
        let (i, _) = self.current_row()?;
        self.placed.as_ref()?;
        let (a, b) = self.row_line(i);
        Some((b[1] - a[1]).atan2(b[0] - a[0]))
    }

    /// Where guidance expects the row being flown; `None` off a row.
    pub fn expected_row(&self) -> Option<ExpectedRow> {
        match &self.phase {
            Phase::OnRow(run) => Some(run.guidance.expected()),
            _ => None,
        }
    }

    pub fn compensator(&self) -> CompensatorState {
        self.guidance().map(|g| g.compensator()).unwrap_or_default()
    }

    /// On a row, no row seen for longer than the line-lost time.
    pub fn line_lost(&self) -> bool {
        self.row_run().is_some_and(|r| r.line_lost)
    }

    /// The plant-level correction in force.
    pub fn applied_correction(&self) -> Option<&MapCorrection> {
        self.applied.as_ref()
    }

    /// The proposal waiting for a decision.
    pub fn pending_proposal(&self) -> Option<&Proposal> {
        self.pending.as_ref().map(|p| &p.proposal)
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Whether progress changed since the last call.
    pub fn take_progress_dirty(&mut self) -> bool {
        std::mem::replace(&mut self.progress_dirty, false)
    }

    /// Along-row distance on the current row.
    pub fn along_m(&self) -> Option<f64> {
        self.row_run().and_then(|r| r.along_m)
    }

    fn event(&mut self, kind: EventKind, message: impl Into<String>, ref_id: Option<String>) {
        self.events.push(Event {
            v: Event::VERSION,
            time_s: self.now.time_s,
            kind,
            message: message.into(),
            ref_id,
            seq: 0,
        });
    }

    fn set_phase(&mut self, p: Phase) {
        self.phase = p;
        self.progress_dirty = true;
    }

    /// A mission from the ground station: accepted when valid and the
    /// vehicle is not flying one.
    pub fn on_mission(&mut self, m: Mission) -> Result<(), String> {
        let result = if let Err(e) = m.validate() {
            Err(e.to_string())
        } else if !matches!(self.phase, Phase::Idle | Phase::Ready | Phase::Done) {
            Err(format!(
                "a mission is being flown ({:?}); abort it first",
                self.state()
            ))
        } else {
            Ok(())
        };
        match &result {
            Ok(()) => {
                let id = m.id.clone();
                self.event(
                    EventKind::MissionAccepted,
                    format!("mission {id}: {} rows", m.rows.len()),
                    Some(id),
                );
                self.mission = Some(m);
                self.applied = None;
                self.pending = None;
                self.last_proposed = None;
                self.fit = MapFit::new(10.0, 5.0);
                self.rows_done = 0;
                self.set_phase(Phase::Ready);
            }
            Err(e) => {
                self.event(EventKind::MissionRejected, e.clone(), Some(m.id.clone()));
            }
        }
        result
    }

    /// An operator command.
    pub fn on_command(&mut self, id: &str, kind: CommandKind) {
        let phase = self.phase.clone();
        let outcome: Result<&str, String> = match (kind, phase) {
            (CommandKind::Start, Phase::Ready | Phase::Done)
                if self.mission.is_some() && self.now.armed =>
            {
                Err(
                    "the vehicle is already armed: start needs it disarmed on the ground \
                     (the agent does not take over a flight it did not start)"
                        .to_string(),
                )
            }
            (CommandKind::Start, Phase::Ready | Phase::Done) if self.mission.is_some() => {
                match self.prepare() {
                    Ok(()) => {
                        self.set_phase(Phase::Arming {
                            since_s: self.now.time_s,
                            asked: false,
                        });
                        Ok("starting")
                    }
                    Err(e) => Err(e),
                }
            }
            (CommandKind::Start, _) => Err(format!(
                "start needs a mission and a vehicle not flying (state {:?})",
                self.state()
            )),
            (CommandKind::Pause, p) if p.commands() && !matches!(p, Phase::Paused { .. }) => {
                let hold = self.now.ned.or(self.last_setpoint).unwrap_or([0.0; 3]);
                self.set_phase(Phase::Paused {
                    resume_to: Box::new(p),
                    hold,
                });
                Ok("paused: holding position")
            }
            (CommandKind::Pause, _) => Err(format!("nothing to pause (state {:?})", self.state())),
            (CommandKind::Resume, Phase::Paused { resume_to, .. }) => {
                self.set_phase(*resume_to);
                Ok("resumed")
            }
            (CommandKind::Resume, Phase::Suspended { resume_to, .. }) => {
                if !self.now.link_ok {
                    Err("the autopilot link is down".to_string())
                } else if !self.now.armed {
                    Err(
                        "the vehicle is disarmed: nothing to resume; start the mission again"
                            .into(),
                    )
                } else {
                    self.set_phase(Phase::Suspended {
                        resume_to,
                        resuming_since: Some(self.now.time_s),
                    });
                    Ok("resuming: re-entering offboard")
                }
            }
            (CommandKind::Resume, _) => {
                Err(format!("nothing to resume (state {:?})", self.state()))
            }
            (CommandKind::Abort, Phase::Idle | Phase::Ready | Phase::Done) => {
                Err("not flying".to_string())
            }
            (CommandKind::Abort, _) => {
                self.finish_guidance();
                self.set_phase(Phase::Returning);
                self.queued.push(Action::ReturnToLaunch);
                Ok("aborted: returning to launch")
            }
        };
        match outcome {
            Ok(msg) => self.event(EventKind::CommandAccepted, msg, Some(id.to_string())),
            Err(e) => self.event(EventKind::CommandRejected, e, Some(id.to_string())),
        }
    }

    /// The result of an action the run loop issued.
    pub fn on_action_result(&mut self, action: Action, result: Result<(), String>) {
        match (&result, action) {
            (Ok(()), Action::SetMode(FlightMode::Offboard)) => {
                self.offboard_asked_s = Some(self.now.time_s);
            }
            (Ok(()), _) => {}
            (Err(e), a) => {
                let msg = format!("{a:?} failed: {e}");
                self.event(EventKind::Failsafe, msg.clone(), None);
                // A start that cannot arm or take the mode falls back to
                // Ready; in flight, stop commanding.
                match &self.phase {
                    Phase::Arming { .. } => self.set_phase(Phase::Ready),
                    p if p.commands() => {
                        let p = p.clone();
                        self.suspend(p, "an autopilot command failed");
                    }
                    _ => {}
                }
            }
        }
    }

    fn suspend(&mut self, from: Phase, why: &str) {
        let resume_to = match from {
            Phase::Paused { resume_to, .. } => resume_to,
            p => Box::new(p),
        };
        self.event(
            EventKind::ModeChange,
            format!("{why}: not commanding until resume"),
            None,
        );
        self.set_phase(Phase::Suspended {
            resume_to,
            resuming_since: None,
        });
    }

    /// The vehicle's state between ticks (a command needs it to start).
    pub fn observe(&mut self, now: VehicleNow) {
        self.now = now;
    }

    /// One tick at the set-point rate, vehicle time `now.time_s`.
    pub fn tick(&mut self, now: VehicleNow) -> Tick {
        self.now = now;
        let mut out = Tick {
            actions: std::mem::take(&mut self.queued),
            ..Tick::default()
        };
        let Some(ned) = self.now.ned else {
            return out;
        };
        let t = self.now.time_s;

        // Safety first: the vehicle the mission was started on, the link,
        // then the mode.
        let arming = matches!(self.phase, Phase::Arming { .. });
        let flying = self.phase.commands() || matches!(self.phase, Phase::Suspended { .. });
        if (arming || flying) && self.now.boot != self.boot {
            self.stop_mission("the autopilot rebooted");
            return out;
        }
        if flying && !self.now.armed {
            self.stop_mission(
                "the vehicle disarmed (landed, stopped by the autopilot or the pilot)",
            );
            return out;
        }
        if arming && !self.now.link_ok {
            self.event(EventKind::LinkLost, "autopilot heartbeat lost", None);
            self.stop_mission("autopilot link lost before take-off");
            return out;
        }
        if self.phase.commands() {
            if !self.now.link_ok {
                let p = self.phase.clone();
                self.event(EventKind::LinkLost, "autopilot heartbeat lost", None);
                self.suspend(p, "autopilot link lost");
                return out;
            }
            let in_grace = self.offboard_asked_s.is_some_and(|s| t - s < MODE_GRACE_S);
            let offboard = self.now.mode == Some(FlightMode::Offboard);
            if self.phase.commands() && !offboard && !in_grace {
                let p = self.phase.clone();
                let mode = self
                    .now
                    .mode
                    .map_or("unknown".to_string(), |m| format!("{m:?}"));
                self.suspend(p, &format!("the autopilot switched to {mode}"));
                return out;
            }
        }

        let hold = [ned[0], ned[1], ned[2]];
        let mut velocity = None;
        let sp: Option<([f64; 3], f64)> = if matches!(self.phase, Phase::OnRow(_)) {
            self.fly_row(t, ned, &mut out, &mut velocity)
        } else {
            self.off_row(t, hold, &mut out)
        };
        if let Some((p, yaw)) = sp {
            let (p, clamped) = match &self.placed {
                Some(placed) => placed.fence.clamp(p),
                None => (p, false),
            };
            if clamped && self.phase.commands() {
                self.event(EventKind::Info, "set-point clamped to the geofence", None);
            }
            self.last_setpoint = Some(p);
            out.setpoint = Some(PositionTarget {
                ned: p,
                yaw_rad: Some(yaw),
                // A clamped set-point holds at the fence, not beyond it.
                velocity_ned: velocity.filter(|_| !clamped),
            });
        }
        out
    }

    /// The set-point and actions of every phase but on a row.
    fn off_row(&mut self, t: f64, hold: [f64; 3], out: &mut Tick) -> Option<([f64; 3], f64)> {
        let ned = hold;
        // Set by `start`, before any phase that climbs.
        let transit_down = self.placed.as_ref().map_or(hold[2], |p| p.transit_down);
        match self.phase.clone() {
            Phase::Idle | Phase::Ready | Phase::Done => None,
            Phase::Returning | Phase::Landing => {
                if !self.now.armed {
                    self.set_phase(Phase::Done);
                    let id = self.mission.as_ref().map(|m| m.id.clone());
                    self.event(EventKind::Info, "mission done: landed", id);
                }
                None
            }
            Phase::Arming { since_s, asked } => {
                // ArduPilot's GUIDED needs no stream to be entered.
                let prestream = if self.now.ardupilot { 0.0 } else { PRESTREAM_S };
                if !asked && t - since_s >= prestream && self.now.armable {
                    out.actions.push(Action::SetMode(FlightMode::Offboard));
                    out.actions.push(Action::Arm);
                    if self.now.ardupilot {
                        out.actions.push(Action::Takeoff(-(transit_down - hold[2])));
                    }
                    self.phase = Phase::Arming {
                        since_s,
                        asked: true,
                    };
                }
                if self.now.armed && self.now.mode == Some(FlightMode::Offboard) {
                    self.set_phase(Phase::TakingOff);
                }
                let down = if self.now.armed {
                    transit_down
                } else {
                    hold[2]
                };
                // ArduPilot's GUIDED drops its take-off on any position
                // target: it climbs on NAV_TAKEOFF alone.
                (!self.now.ardupilot).then_some(([hold[0], hold[1], down], self.now.yaw_rad))
            }
            Phase::TakingOff => {
                let (home, _) = self.home_xy();
                let target = [home[0], home[1], transit_down];
                if (ned[2] - target[2]).abs() < VERTICAL_ACCEPT_M {
                    self.set_phase(Phase::Transit { row: 0 });
                }
                (!self.now.ardupilot).then_some((target, self.now.yaw_rad))
            }
            Phase::Transit { row } => {
                let (p, course) = self.run_in_point(row);
                let d = (p[0] - ned[0]).hypot(p[1] - ned[1]);
                if d < self.cfg.safety.acceptance_m && (p[2] - ned[2]).abs() < VERTICAL_ACCEPT_M {
                    self.start_row(row);
                }
                Some((carrot_3d(ned, p, self.cfg.safety.transit_speed_m_s), course))
            }
            // Flown by `fly_row`.
            Phase::OnRow(_) => None,
            Phase::Paused { hold, .. } => Some((hold, self.now.yaw_rad)),
            Phase::Suspended {
                resume_to,
                resuming_since,
            } => match resuming_since {
                None => None,
                Some(since) => {
                    if t - since >= PRESTREAM_S && self.offboard_asked_s.is_none_or(|a| a < since) {
                        out.actions.push(Action::SetMode(FlightMode::Offboard));
                        self.offboard_asked_s = Some(t);
                    }
                    if self.now.mode == Some(FlightMode::Offboard) && t - since >= PRESTREAM_S {
                        self.event(EventKind::Info, "commanding again", None);
                        self.set_phase(*resume_to);
                    }
                    Some((hold, self.now.yaw_rad))
                }
            },
        }
    }

    /// Stops the mission: no set-point, nothing asked of the autopilot,
    /// until a new `start` (the mission is kept).
    fn stop_mission(&mut self, why: &str) {
        self.finish_guidance();
        self.event(
            EventKind::Failsafe,
            format!("{why}: mission stopped, not commanding; start it again when ready"),
            self.mission.as_ref().map(|m| m.id.clone()),
        );
        self.set_phase(Phase::Ready);
    }
}
