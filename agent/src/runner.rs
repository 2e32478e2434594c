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

/// A row prepared in the autopilot's frame.
#[derive(Debug, Clone)]
struct PreparedRow {
    id: String,
    /// Map row ends in the plant frame (flight direction).
    map_entry: [f64; 2],
    map_exit: [f64; 2],
}

/// Where the plant frame sits in the autopilot's frame.
#[derive(Debug, Clone)]
struct Frames {
    plant: LocalFrame,
    home: LocalFrame,
    home_local: [f64; 3],
}

impl Frames {
    /// Plant-frame (north, east, down) to autopilot local NED. The
    /// horizontal goes through WGS84 (the EKF origin need not be the plant's
    /// reference point); the down is taken from home, since the vehicle
    /// takes off from the plant's ground and HOME_POSITION's altitude is
    /// above mean sea level, not the ellipsoid the plant is surveyed on.
    fn to_local(&self, p: [f64; 3]) -> [f64; 3] {
        let g = self.plant.to_geo([p[0], p[1], 0.0]);
        let h = self.home.to_ned(&g);
        [
            h[0] + self.home_local[0],
            h[1] + self.home_local[1],
            p[2] + self.home_local[2],
        ]
    }
}

/// A box in the frame of the first row's direction (along, across), in
/// autopilot local NED, that no set-point leaves.
#[derive(Debug, Clone, Copy)]
pub struct Geofence {
    heading_rad: f64,
    origin: [f64; 2],
    along: (f64, f64),
    across: (f64, f64),
    /// Highest set-point (most negative down).
    min_down: f64,
}

impl Geofence {
    fn new(points: &[[f64; 2]], heading_rad: f64, margin_m: f64, min_down: f64) -> Self {
        let origin = points[0];
        let (s, c) = heading_rad.sin_cos();
        let mut along = (f64::INFINITY, f64::NEG_INFINITY);
        let mut across = along;
        for p in points {
            let (dn, de) = (p[0] - origin[0], p[1] - origin[1]);
            let a = dn * c + de * s;
            let x = -dn * s + de * c;
            along = (along.0.min(a), along.1.max(a));
            across = (across.0.min(x), across.1.max(x));
        }
        Self {
            heading_rad,
            origin,
            along: (along.0 - margin_m, along.1 + margin_m),
            across: (across.0 - margin_m, across.1 + margin_m),
            min_down,
        }
    }

    /// `p` moved to the nearest point inside; whether it had to be.
    pub fn clamp(&self, p: [f64; 3]) -> ([f64; 3], bool) {
        let (s, c) = self.heading_rad.sin_cos();
        let (dn, de) = (p[0] - self.origin[0], p[1] - self.origin[1]);
        let a = dn * c + de * s;
        let x = -dn * s + de * c;
        let (ac, xc) = (
            a.clamp(self.along.0, self.along.1),
            x.clamp(self.across.0, self.across.1),
        );
        let d = p[2].max(self.min_down);
        let out = [
            self.origin[0] + ac * c - xc * s,
            self.origin[1] + ac * s + xc * c,
            d,
        ];
        (out, ac != a || xc != x || d != p[2])
    }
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
    OnRow {
        row: usize,
    },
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
            Phase::OnRow { .. } => MissionState::OnRow,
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
            Phase::TakingOff | Phase::Transit { .. } | Phase::OnRow { .. } | Phase::Paused { .. }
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

/// The proposal and its gate.
#[derive(Debug, Clone)]
struct Pending {
    proposal: Proposal,
    correction: MapCorrection,
}

/// The mission runner.
pub struct Runner {
    cfg: AgentConfig,
    guidance_cfg: GuidanceConfig,
    phase: Phase,
    mission: Option<Mission>,
    rows: Vec<PreparedRow>,
    frames: Option<Frames>,
    fence: Option<Geofence>,
    guidance: Option<RowGuidance>,
    rows_done: usize,
    /// Height of the panel surface in local NED down (negative): the
    /// vision's height reference.
    panel_down: Option<f64>,
    /// Down of the row set-points and of the transit.
    row_down: f64,
    transit_down: f64,
    /// The last physical lateral shift (true minus map, NED) the in-row
    /// loop found, carried to the next row.
    carry_ne: [f64; 2],
    /// The plant-level correction in force, and the proposal waiting.
    applied: Option<MapCorrection>,
    /// The correction in force when the current row's loop was started:
    /// its line is the map moved by this, whatever was applied since.
    row_correction: Option<MapCorrection>,
    pending: Option<Pending>,
    last_proposed: Option<MapCorrection>,
    proposals_made: u64,
    fit: MapFit,
    last_obs_along: Option<f64>,
    offboard_asked_s: Option<f64>,
    /// The autopilot's boot the mission was started on.
    boot: u64,
    /// On a row: the along-track reference and the vehicle time it is for.
    row_ref: Option<(f64, f64)>,
    line_lost: bool,
    events: Vec<Event>,
    now: VehicleNow,
    /// Set-point in force (for pause and telemetry).
    last_setpoint: Option<[f64; 3]>,
    last_along: Option<f64>,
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
            frames: None,
            fence: None,
            guidance: None,
            rows_done: 0,
            panel_down: None,
            row_down: 0.0,
            transit_down: 0.0,
            carry_ne: [0.0; 2],
            applied: None,
            row_correction: None,
            pending: None,
            last_proposed: None,
            proposals_made: 0,
            fit: MapFit::new(10.0, 5.0),
            last_obs_along: None,
            offboard_asked_s: None,
            boot: 0,
            row_ref: None,
            line_lost: false,
            events: Vec::new(),
            now: VehicleNow::default(),
            last_setpoint: None,
            last_along: None,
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
            Phase::Transit { row } | Phase::OnRow { row } => *row,
            Phase::Paused { resume_to, .. } | Phase::Suspended { resume_to, .. } => {
                match **resume_to {
                    Phase::Transit { row } | Phase::OnRow { row } => row,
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
        self.panel_down
    }

    pub fn guidance(&self) -> Option<&RowGuidance> {
        self.guidance.as_ref()
    }

    /// The course of the row being flown or flown to, in the autopilot's
    /// frame [rad from North]; `None` when no row is.
    pub fn row_course_rad(&self) -> Option<f64> {
        let (i, _) = self.current_row()?;
        self.frames.as_ref()?;
        let (a, b) = self.row_line(i);
        Some((b[1] - a[1]).atan2(b[0] - a[0]))
    }

    /// Where guidance expects the row being flown; `None` off a row.
    pub fn expected_row(&self) -> Option<ExpectedRow> {
        matches!(self.phase, Phase::OnRow { .. })
            .then(|| self.guidance.as_ref().map(RowGuidance::expected))
            .flatten()
    }

    pub fn compensator(&self) -> CompensatorState {
        self.guidance
            .as_ref()
            .map(|g| g.compensator())
            .unwrap_or_default()
    }

    pub fn line_lost(&self) -> bool {
        self.line_lost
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
        self.guidance.as_ref().and(self.last_along)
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

    /// Places the mission in the autopilot's frame: rows, heights, fence.
    fn prepare(&mut self) -> Result<(), String> {
        let m = self.mission.as_ref().ok_or("no mission")?;
        let (home_geo, home_local) = self
            .now
            .home
            .ok_or("no HOME_POSITION from the autopilot yet: cannot place the rows")?;
        if !self.now.link_ok {
            return Err("the autopilot link is down".into());
        }
        if self.now.ned.is_none() {
            return Err(
                "no LOCAL_POSITION_NED from the autopilot yet: its estimator has no position"
                    .into(),
            );
        }
        let frames = Frames {
            plant: LocalFrame::new(m.origin).map_err(|e| e.to_string())?,
            home: LocalFrame::new(home_geo).map_err(|e| e.to_string())?,
            home_local,
        };
        let panel = m.panel_height_m();
        self.panel_down = Some(frames.to_local([0.0, 0.0, -panel])[2]);
        self.row_down = frames.to_local([0.0, 0.0, -(panel + m.height_m)])[2];
        self.transit_down = frames.to_local([0.0, 0.0, -m.transit_height()])[2];
        let max_up = home_local[2] - self.cfg.safety.max_height_m;
        if self.row_down < max_up || self.transit_down < max_up {
            return Err(format!(
                "the mission flies higher than safety.max_height_m = {} m above home",
                self.cfg.safety.max_height_m
            ));
        }
        self.rows = m
            .rows
            .iter()
            .map(|r| PreparedRow {
                id: r.row.id.clone(),
                map_entry: r.entry(),
                map_exit: r.exit(),
            })
            .collect();
        // The fence holds every row (run-in and run-out included, on the
        // map and after the largest correction allowed) and home.
        let reach = m.run_in_m.max(m.run_out_m);
        let mut pts = vec![[home_local[0], home_local[1]]];
        for r in &m.rows {
            for p in [r.row.start, r.row.end] {
                let l = frames.to_local([p[0], p[1], 0.0]);
                pts.push([l[0], l[1]]);
            }
        }
        let heading = m.rows[0].course_rad();
        self.fence = Some(Geofence::new(
            &pts,
            heading,
            self.cfg.safety.geofence_margin_m + reach + self.cfg.corrections.max_correction_m,
            max_up,
        ));
        self.frames = Some(frames);
        self.rows_done = 0;
        self.carry_ne = [0.0; 2];
        self.guidance = None;
        self.offboard_asked_s = None;
        self.boot = self.now.boot;
        Ok(())
    }

    /// A row's line in the autopilot frame, with the plant-level correction
    /// in force applied to the map.
    fn row_line(&self, i: usize) -> ([f64; 2], [f64; 2]) {
        self.row_line_with(i, self.applied.as_ref())
    }

    /// A row's line in the autopilot frame with the correction `k`.
    fn row_line_with(&self, i: usize, k: Option<&MapCorrection>) -> ([f64; 2], [f64; 2]) {
        let r = &self.rows[i];
        self.place_line(r.map_entry, r.map_exit, k)
    }

    /// A line of the map in the autopilot frame with the correction `k`.
    fn place_line(
        &self,
        a: [f64; 2],
        b: [f64; 2],
        k: Option<&MapCorrection>,
    ) -> ([f64; 2], [f64; 2]) {
        let frames = self.frames.as_ref().expect("prepared");
        let place = |p: [f64; 2]| {
            let p = k.map_or(p, |c| c.apply(p));
            let l = frames.to_local([p[0], p[1], 0.0]);
            [l[0], l[1]]
        };
        (place(a), place(b))
    }

    /// The run-in point of row `i` and its course.
    fn run_in_point(&self, i: usize) -> ([f64; 3], f64) {
        let (a, b) = self.row_line(i);
        let course = (b[1] - a[1]).atan2(b[0] - a[0]);
        let run_in = self.mission.as_ref().map_or(0.0, |m| m.run_in_m);
        let carry = self.carry_lateral(i);
        let (s, c) = course.sin_cos();
        // Right of the course is (-sin, cos).
        (
            [
                a[0] - run_in * c - carry * s,
                a[1] - run_in * s + carry * c,
                self.row_down,
            ],
            course,
        )
    }

    /// The carried lateral shift projected on row `i`'s right normal.
    fn carry_lateral(&self, i: usize) -> f64 {
        let (a, b) = self.row_line(i);
        let course = (b[1] - a[1]).atan2(b[0] - a[0]);
        -self.carry_ne[0] * course.sin() + self.carry_ne[1] * course.cos()
    }

    /// The signed distances (right of row `i`'s flight direction positive)
    /// of the rows that run beside row `i`, the mission's own and the
    /// plant's it names beside them (`Mission::other_rows`): parallel within
    /// 10 degrees and overlapping it along the row. The nearest is the
    /// pitch that gates the acquisition; a mission that skips rows without
    /// naming them sees a multiple of it.
    fn rows_beside(&self, i: usize) -> Vec<f64> {
        let (a, b) = self.row_line(i);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len < 1e-6 {
            return Vec::new();
        }
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let along = |p: [f64; 2]| (p[0] - a[0]) * u[0] + (p[1] - a[1]) * u[1];
        let across = |p: [f64; 2]| -(p[0] - a[0]) * u[1] + (p[1] - a[1]) * u[0];
        // The mission's other rows, and the plant's rows it names beside
        // them, placed as the rows flown are (the same correction).
        let others = self.mission.as_ref().map_or(&[][..], |m| &m.other_rows[..]);
        let lines = (0..self.rows.len())
            .filter(|&j| j != i)
            .map(|j| self.row_line(j))
            .chain(
                others
                    .iter()
                    .map(|r| self.place_line(r.start, r.end, self.applied.as_ref())),
            );
        lines
            .filter_map(|(c, d)| {
                let lj = (d[0] - c[0]).hypot(d[1] - c[1]);
                let cos = ((d[0] - c[0]) * u[0] + (d[1] - c[1]) * u[1]) / lj.max(1e-9);
                let (s0, s1) = (along(c).min(along(d)), along(c).max(along(d)));
                let parallel = cos.abs() >= 10f64.to_radians().cos();
                let overlaps = s1 > 0.0 && s0 < len;
                let mid = [(c[0] + d[0]) / 2.0, (c[1] + d[1]) / 2.0];
                (parallel && overlaps).then(|| across(mid))
            })
            .filter(|p| p.abs() > 0.1)
            .collect()
    }

    fn start_row(&mut self, i: usize) {
        let m = self.mission.as_ref().expect("mission");
        let (a, b) = self.row_line(i);
        let init = self.carry_lateral(i);
        let mut g = RowGuidance::new(
            &self.guidance_cfg,
            a,
            b,
            self.row_down,
            m.speed_m_s,
            m.run_in_m,
            m.run_out_m,
            init,
        );
        let beside = self.rows_beside(i);
        if let Some(p) = beside.iter().map(|o| o.abs()).min_by(f64::total_cmp) {
            g = g.with_row_pitch(p);
        }
        // Only a mission over every row of the plant knows where none is.
        let complete = self.mission.as_ref().is_some_and(|m| m.rows_complete);
        if let Some(p) = RowPattern::new(&beside).filter(|_| complete) {
            g = g.with_row_pattern(p);
            // With nothing learnt yet the row taken may be one over: an
            // edge row is checked by looking past the plant's edge, from as
            // high as the camera needs to see a pitch away.
            if self.carry_ne == [0.0, 0.0] && self.applied.is_none() {
                let half_width_per_m = self.cfg.camera_model().footprint_m(1.0).0 / 2.0;
                let pitch = p.pitch_m();
                // Below the fence's ceiling (heights above home and above
                // the panels differ by the panels' height: a metre or two).
                let room = (self.cfg.safety.max_height_m - m.height_m - 2.0).max(0.0);
                let climb = edge_look_climb_m(pitch, m.height_m, half_width_per_m).min(room);
                g = g.with_edge_look(climb);
            }
        }
        self.guidance = Some(g);
        self.row_correction = self.applied;
        self.last_obs_along = None;
        // The last row's along-track position means nothing on this one.
        self.last_along = None;
        self.row_ref = None;
        self.line_lost = false;
        let id = self.rows[i].id.clone();
        self.event(EventKind::RowStarted, format!("row {id}"), Some(id));
        self.set_phase(Phase::OnRow { row: i });
    }

    /// Keeps what the finished row's loop learnt and drops it.
    fn finish_guidance(&mut self) {
        if let (Some(g), Some((i, _))) = (self.guidance.take(), self.current_row()) {
            // The loop's correction is across the line it was started on;
            // a correction applied since moved the row line: carry the
            // physical shift, measured from the line now in force.
            let mid = |l: ([f64; 2], [f64; 2])| [(l.0[0] + l.1[0]) / 2.0, (l.0[1] + l.1[1]) / 2.0];
            let flown = mid(self.row_line_with(i, self.row_correction.as_ref()));
            let now = mid(self.row_line(i));
            let course = g.course_rad();
            let c = g.correction_m();
            self.carry_ne = [
                -c * course.sin() + flown[0] - now[0],
                c * course.cos() + flown[1] - now[1],
            ];
        }
    }

    /// A sighting of the row at frame time `time_s`, the vehicle then at
    /// `vehicle_ne` (estimated, autopilot frame).
    pub fn on_sighting(
        &mut self,
        time_s: f64,
        vehicle_ne: [f64; 2],
        s: &RowSighting,
        confidence: f64,
    ) -> Option<SightingUse> {
        let Phase::OnRow { row } = self.phase else {
            return None;
        };
        let g = self.guidance.as_mut()?;
        let used = g.on_sighting(time_s, vehicle_ne, s, confidence);
        if matches!(used, SightingUse::Accepted) {
            if let Some(offset) = g.observed_offset_m() {
                // Where the vehicle was when the frame was taken, not where
                // the last tick found it.
                let along = g.along_m(vehicle_ne);
                let far_enough = self
                    .last_obs_along
                    .is_none_or(|l| (along - l).abs() >= MAP_OBS_SPACING_M);
                if far_enough && along >= 0.0 {
                    self.last_obs_along = Some(along);
                    self.add_map_observation(row, along, offset);
                }
            }
        }
        Some(used)
    }

    /// `offset` (true row minus the row line flown, right of the flight
    /// direction) at `along` metres into row `row`, referred back to the
    /// uncorrected map for the fit.
    fn add_map_observation(&mut self, row: usize, along: f64, offset: f64) {
        let r = &self.rows[row];
        let (a, b) = (r.map_entry, r.map_exit);
        let course = (b[1] - a[1]).atan2(b[0] - a[0]);
        let (s, c) = course.sin_cos();
        let p = [a[0] + along * c, a[1] + along * s];
        // The line flown was the map corrected as when the row started:
        // add back what that correction moved it, across the row.
        let shift = self.row_correction.as_ref().map_or(0.0, |k| {
            let q = k.apply(p);
            -(q[0] - p[0]) * s + (q[1] - p[1]) * c
        });
        let id = r.id.clone();
        self.fit.add(
            &id,
            MapObservation {
                map_point_ne: p,
                row_direction_rad: course,
                offset_m: offset + shift,
                sigma_m: MAP_OBS_SIGMA_M,
            },
        );
    }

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
            self.apply_correction(p.correction, &p.proposal.id);
        } else {
            self.event(
                EventKind::DecisionReceived,
                format!("rejected by {}: {}", d.operator, d.comment),
                Some(d.proposal_id.clone()),
            );
        }
    }

    /// Applies `c` to the remaining rows, scaled down to max_correction_m.
    fn apply_correction(&mut self, c: MapCorrection, id: &str) {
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
        // line: keep the physical line the same.
        if let Some((i, _)) = self.current_row().or(Some((
            self.rows_done.min(self.rows.len().saturating_sub(1)),
            String::new(),
        ))) {
            let before = self.row_line(i);
            self.applied = Some(c);
            let after = self.row_line(i);
            let mid = |l: ([f64; 2], [f64; 2])| [(l.0[0] + l.1[0]) / 2.0, (l.0[1] + l.1[1]) / 2.0];
            let (m0, m1) = (mid(before), mid(after));
            self.carry_ne = [
                self.carry_ne[0] - (m1[0] - m0[0]),
                self.carry_ne[1] - (m1[1] - m0[1]),
            ];
        }
        self.event(EventKind::CorrectionApplied, msg, Some(id.to_string()));
    }

    fn map_points(&self) -> Vec<[f64; 2]> {
        self.rows
            .iter()
            .flat_map(|r| [r.map_entry, r.map_exit])
            .collect()
    }

    /// After a row: estimate the plant-level correction, propose it when
    /// confident, apply it when the gate allows. Returns the proposal made.
    fn maybe_propose(&mut self) -> Option<Proposal> {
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
                correction: est,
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
        let sp: Option<([f64; 3], f64)> = match self.phase.clone() {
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
                        out.actions
                            .push(Action::Takeoff(-(self.transit_down - hold[2])));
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
                    self.transit_down
                } else {
                    hold[2]
                };
                // ArduPilot's GUIDED drops its take-off on any position
                // target: it climbs on NAV_TAKEOFF alone.
                (!self.now.ardupilot).then_some(([hold[0], hold[1], down], self.now.yaw_rad))
            }
            Phase::TakingOff => {
                let (home, _) = self.home_xy();
                let target = [home[0], home[1], self.transit_down];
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
            Phase::OnRow { row } => {
                let g = self.guidance.as_mut().expect("on a row");
                let was = g.entry();
                let s = g.setpoint(t, [ned[0], ned[1]]);
                let course = g.course_rad();
                let entry = g.entry();
                self.last_along = Some(s.along_m);
                if let (Entry::Waiting { .. }, Entry::Released { timed_out, edge }) = (was, entry) {
                    let id = self.rows[row].id.clone();
                    let looked = match edge {
                        EdgeLook::Done { moved: false } => Some(format!(
                            "row {id}: no row past the plant's edge seen from higher up; \
                             the row taken is the edge row"
                        )),
                        EdgeLook::Done { moved: true } => Some(format!(
                            "row {id}: a row past the one taken, where the plant has none: \
                             following it (the map is off by more than half the row pitch)"
                        )),
                        EdgeLook::Unneeded => Some(format!(
                            "row {id}: the row taken lies where the map puts the plant's edge \
                             row or outwards of it; not looked past the edge"
                        )),
                        _ => None,
                    };
                    if let Some(message) = looked {
                        self.event(EventKind::Info, message, Some(id.clone()));
                    }
                    let message = if timed_out {
                        format!(
                            "row {id}: not on the corrected line after waiting at the entry; \
                             flying the row on the correction in force"
                        )
                    } else {
                        format!("row {id}: on the corrected line, flying the row")
                    };
                    self.event(EventKind::Info, message, Some(id));
                }
                if s.line_lost != self.line_lost {
                    self.line_lost = s.line_lost;
                    let id = self.rows[row].id.clone();
                    if s.line_lost {
                        self.event(
                            EventKind::LineLost,
                            format!("row {id}: no row seen; holding the correction"),
                            Some(id),
                        );
                    } else {
                        self.event(
                            EventKind::LineFound,
                            format!("row {id}: row seen again"),
                            Some(id),
                        );
                    }
                }
                if s.finished {
                    self.finish_guidance();
                    self.rows_done += 1;
                    let id = self.rows[row].id.clone();
                    self.event(EventKind::RowDone, format!("row {id} flown"), Some(id));
                    if let Some(p) = self.maybe_propose() {
                        self.new_proposal = Some(p);
                    }
                    if row + 1 < self.rows.len() {
                        self.set_phase(Phase::Transit { row: row + 1 });
                    } else {
                        let end = self
                            .mission
                            .as_ref()
                            .map_or(EndAction::Rtl, |m| m.end_action);
                        match end {
                            EndAction::Rtl => {
                                self.set_phase(Phase::Returning);
                                out.actions.push(Action::ReturnToLaunch);
                            }
                            EndAction::Land => {
                                self.set_phase(Phase::Landing);
                                out.actions.push(Action::Land);
                            }
                        }
                    }
                }
                // Flown at the row's speed by feed-forward, the position
                // on the corrected line where the vehicle should be now:
                // the autopilot's position gain holds the line and the
                // place along it, the speed is not left to a carrot.
                let v = (s.velocity_ne[0]).hypot(s.velocity_ne[1]);
                let along_ref = match self.row_ref {
                    Some((t0, a0)) if t >= t0 => a0 + v * (t - t0),
                    _ => s.along_m,
                }
                .clamp(
                    s.along_m - ROW_REF_BEHIND_M,
                    s.along_m + v * ROW_REF_AHEAD_S,
                )
                .min(s.carrot_along_m);
                self.row_ref = Some((t, along_ref));
                let back = s.carrot_along_m - along_ref;
                let (sn, cs) = course.sin_cos();
                velocity = Some([s.velocity_ne[0], s.velocity_ne[1], 0.0]);
                Some((
                    [s.ne[0] - back * cs, s.ne[1] - back * sn, s.down_m],
                    s.yaw_rad,
                ))
            }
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
        };
        if let Some((p, yaw)) = sp {
            let (p, clamped) = match &self.fence {
                Some(f) => f.clamp(p),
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

    fn home_xy(&self) -> ([f64; 2], f64) {
        let h = self.now.home.map_or([0.0; 3], |h| h.1);
        ([h[0], h[1]], h[2])
    }
}

/// A point on the straight line from `from` to `to`, `speed` seconds... one
/// second of flight at `speed` ahead of `from` (or `to` when nearer): the
/// autopilot flies towards it at about that speed instead of its maximum.
fn carrot_3d(from: [f64; 3], to: [f64; 3], speed: f64) -> [f64; 3] {
    let d = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let step = speed.max(0.5);
    if n <= step {
        return to;
    }
    let k = step / n;
    [from[0] + d[0] * k, from[1] + d[1] * k, from[2] + d[2] * k]
}
