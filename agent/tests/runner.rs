//! The mission runner flown through its public API against a simulated
//! vehicle: a simulated clock (20 Hz ticks of vehicle time), a kinematic
//! vehicle whose position follows the set-point with a first-order lag (as a
//! PX4 position loop), and mode/armed flags the test sets as an autopilot
//! would after the runner's actions (and a PX4-like offboard-loss failsafe
//! to Hold when the stream stops). A camera model gives sightings of the
//! TRUE rows, offset from the map.
//!
//! It proves: a whole mission goes Ready -> Arming -> TakingOff -> Transit
//! -> OnRow -> Transit -> OnRow -> Returning -> Done and flies over the true
//! rows with its set-points inside the geofence (and a tight fence clamps);
//! the approval gate holds a large map correction until an approving
//! decision for that proposal, ignores rejections and foreign ids, applies
//! at once in auto mode, and never beyond `max_correction_m`; line lost
//! freezes and holds the correction; heartbeat loss and a pilot's mode
//! change stop the stream until `resume`; pause, resume and abort; commands
//! in the wrong state, bad missions and a start without HOME are refused
//! with the reason. Every test is bounded in simulated time (a few thousand
//! ticks), so runs in milliseconds.

use rowpilot_agent::config::{AgentConfig, CorrectionMode};
use rowpilot_agent::guidance::{RejectReason, RowSighting, SightingUse};
use rowpilot_agent::link::{FlightMode, PositionTarget};
use rowpilot_agent::runner::{Action, Runner, VehicleNow};
use rowpilot_core::protocol::{
    CommandKind, Decision, Event, EventKind, MissionState, Payload, Proposal,
};
use rowpilot_core::{EndAction, GeoPoint, Mission, MissionRow, Plant};

const DT: f64 = 0.05;
/// Bandwidth of the vehicle's position loop, 1/s.
const K: f64 = 1.2;
/// Horizontal speed limit of the vehicle, m/s.
const VMAX: f64 = 6.0;
/// PX4's COM_OF_LOSS_T: offboard without set-points this long -> Hold.
const OFFBOARD_LOSS_S: f64 = 0.5;

fn origin() -> GeoPoint {
    GeoPoint::new(45.0, 9.0, 100.0).unwrap()
}

/// `n` rows heading north, 40 m long, 7.5 m apart (eastwards), flown
/// serpentine; 10 m above 1.2 m panels at 3 m/s; 5 m run-in and run-out.
fn mission(n: usize) -> Mission {
    let plant = Plant::regular([0.0, 0.0], 0.0, n, 40.0, 7.5, 3.0, 1.2);
    Mission {
        id: "m1".into(),
        origin: origin(),
        rows: plant
            .rows
            .into_iter()
            .enumerate()
            .map(|(i, row)| MissionRow {
                row,
                reverse: i % 2 == 1,
            })
            .collect(),
        height_m: 10.0,
        speed_m_s: 3.0,
        run_in_m: 5.0,
        run_out_m: 5.0,
        transit_height_m: None,
        end_action: EndAction::Rtl,
        rows_complete: false,
        other_rows: Vec::new(),
    }
}

/// A sighting of the line through `a` with direction `psi` from a vehicle
/// at `v` (no attitude, no noise: the geometry the vision hands over).
fn sighting(v: [f64; 2], a: [f64; 2], psi: f64) -> RowSighting {
    let u = [psi.cos(), psi.sin()];
    let s = (v[0] - a[0]) * u[0] + (v[1] - a[1]) * u[1];
    let nearest = [a[0] + s * u[0] - v[0], a[1] + s * u[1] - v[1]];
    RowSighting {
        right_m: -nearest[0] * u[1] + nearest[1] * u[0],
        direction_rad: psi,
        nearest_ne: nearest,
    }
}

/// One streamed set-point with the state it was streamed in.
#[derive(Debug, Clone)]
struct Sp {
    t: f64,
    state: MissionState,
    target: PositionTarget,
    /// The in-row loop's correction right after the tick (None off a row).
    correction: Option<f64>,
}

/// The vehicle, its autopilot and its camera around a [`Runner`].
struct Sim {
    runner: Runner,
    mission: Mission,
    t: f64,
    pos: [f64; 3],
    yaw: f64,
    mode: Option<FlightMode>,
    armed: bool,
    link_ok: bool,
    home: Option<(GeoPoint, [f64; 3])>,
    /// Where the vehicle holds in Hold/Position.
    hold: [f64; 3],
    last_sp: Option<(f64, PositionTarget)>,
    /// The true rows are the map rows turned by this about the origin
    /// (radians, clockwise seen from above) ...
    true_rotation_rad: f64,
    /// ... and moved east by this, metres.
    true_east_m: f64,
    vision: bool,
    next_frame: f64,
    events: Vec<Event>,
    setpoints: Vec<Sp>,
    states: Vec<MissionState>,
    actions: Vec<(f64, Action)>,
    proposals: Vec<Proposal>,
    /// (t, row, true cross-track east, along on the row) while on a row.
    xtrack: Vec<(f64, usize, f64)>,
    /// The autopilot is ArduPilot Copter: GUIDED needs no stream, takes off
    /// on NAV_TAKEOFF alone and drops that take-off on any set-point.
    ardupilot: bool,
    /// ArduPilot's GUIDED take-off in progress: the height it climbs to.
    takeoff_down: Option<f64>,
    /// The autopilot's boot count (the link's reboot counter).
    boot: u64,
}

impl Sim {
    fn new(cfg: &AgentConfig, mission: Mission, true_east_m: f64) -> Sim {
        let mut s = Sim {
            runner: Runner::new(cfg),
            mission: mission.clone(),
            t: 10.0,
            pos: [0.0; 3],
            yaw: 0.0,
            mode: Some(FlightMode::Hold),
            armed: false,
            link_ok: true,
            home: Some((origin(), [0.0; 3])),
            hold: [0.0; 3],
            last_sp: None,
            true_rotation_rad: 0.0,
            true_east_m,
            vision: true,
            next_frame: 0.0,
            events: Vec::new(),
            setpoints: Vec::new(),
            states: Vec::new(),
            actions: Vec::new(),
            proposals: Vec::new(),
            xtrack: Vec::new(),
            ardupilot: false,
            takeoff_down: None,
            boot: 0,
        };
        s.runner.observe(s.now());
        s.runner.on_mission(mission).expect("valid mission");
        s.collect();
        s
    }

    fn now(&self) -> VehicleNow {
        VehicleNow {
            time_s: self.t,
            ned: Some(self.pos),
            yaw_rad: self.yaw,
            mode: self.mode,
            armed: self.armed,
            link_ok: self.link_ok,
            home: self.home,
            ardupilot: self.ardupilot,
            armable: true,
            boot: self.boot,
        }
    }

    fn collect(&mut self) {
        self.events.extend(self.runner.take_events());
        if let Some(p) = self.runner.take_proposal() {
            self.proposals.push(p);
        }
        let st = self.runner.state();
        if self.states.last() != Some(&st) {
            self.states.push(st);
        }
    }

    fn command(&mut self, id: &str, kind: CommandKind) {
        self.runner.observe(self.now());
        self.runner.on_command(id, kind);
        self.collect();
    }

    fn decide(&mut self, proposal_id: &str, approved: bool) {
        self.runner.on_decision(&Decision {
            v: Decision::VERSION,
            proposal_id: proposal_id.into(),
            approved,
            comment: "test".into(),
            operator: "op".into(),
        });
        self.collect();
    }

    fn set_mode(&mut self, m: FlightMode) {
        if m != FlightMode::Offboard {
            self.hold = self.pos;
        }
        self.mode = Some(m);
    }

    /// One tick of vehicle time: runner, autopilot, vehicle, camera.
    fn step(&mut self) -> Option<PositionTarget> {
        let tick = self.runner.tick(self.now());
        let sp = tick.setpoint;
        if let Some(target) = sp {
            self.setpoints.push(Sp {
                t: self.t,
                state: self.runner.state(),
                target,
                correction: self.runner.guidance().map(|g| g.correction_m()),
            });
            // A stream cut by the link does not reach the autopilot.
            if self.link_ok {
                self.last_sp = Some((self.t, target));
                self.takeoff_down = None;
            }
        }
        for a in tick.actions {
            self.actions.push((self.t, a));
            let r = match a {
                Action::SetMode(FlightMode::Offboard) if self.ardupilot => {
                    self.set_mode(FlightMode::Offboard);
                    Ok(())
                }
                Action::SetMode(FlightMode::Offboard) => {
                    // PX4 refuses offboard without a live set-point stream.
                    if self
                        .last_sp
                        .is_some_and(|(t, _)| self.t - t < OFFBOARD_LOSS_S)
                    {
                        self.set_mode(FlightMode::Offboard);
                        Ok(())
                    } else {
                        Err("denied: no set-point stream".to_string())
                    }
                }
                Action::SetMode(m) => {
                    self.set_mode(m);
                    Ok(())
                }
                Action::Arm => {
                    self.armed = true;
                    Ok(())
                }
                Action::Takeoff(h) if self.ardupilot => {
                    self.takeoff_down = Some(self.pos[2] - h);
                    Ok(())
                }
                Action::Takeoff(_) => Ok(()),
                Action::ReturnToLaunch => {
                    self.set_mode(FlightMode::Rtl);
                    Ok(())
                }
                Action::Land => {
                    self.set_mode(FlightMode::Land);
                    Ok(())
                }
            };
            self.runner.on_action_result(a, r);
        }
        self.fly();
        self.t += DT;
        self.see();
        self.collect();
        sp
    }

    fn fly(&mut self) {
        if !self.armed {
            return;
        }
        let guided_takeoff = self.ardupilot && self.mode == Some(FlightMode::Offboard);
        if let (true, Some(down)) = (guided_takeoff, self.takeoff_down) {
            // ArduPilot climbs on NAV_TAKEOFF where it is.
            self.pos[2] += (down - self.pos[2]).clamp(-2.0 * DT, 2.0 * DT);
            return;
        }
        if self.mode == Some(FlightMode::Offboard)
            && !self.ardupilot
            && self
                .last_sp
                .is_none_or(|(t, _)| self.t - t > OFFBOARD_LOSS_S)
        {
            self.set_mode(FlightMode::Hold);
        }
        let mut feed_forward = [0.0; 3];
        let target = match self.mode {
            // ArduPilot's GUIDED holds the last target when the stream stops.
            Some(FlightMode::Offboard) if self.last_sp.is_none() => self.pos,
            Some(FlightMode::Offboard) => {
                let (_, sp) = self.last_sp.expect("checked");
                if let Some(y) = sp.yaw_rad {
                    self.yaw = y;
                }
                feed_forward = sp.velocity_ned.unwrap_or([0.0; 3]);
                sp.ned
            }
            Some(FlightMode::Rtl) => {
                let d = self.pos[0].hypot(self.pos[1]);
                if d > 0.3 {
                    [0.0, 0.0, self.pos[2]]
                } else {
                    [0.0, 0.0, 0.0]
                }
            }
            Some(FlightMode::Land) => [self.pos[0], self.pos[1], 0.0],
            _ => self.hold,
        };
        let mut v = [0.0; 3];
        for (i, vi) in v.iter_mut().enumerate() {
            *vi = K * (target[i] - self.pos[i]) + feed_forward[i];
        }
        let h = v[0].hypot(v[1]);
        if h > VMAX {
            v[0] *= VMAX / h;
            v[1] *= VMAX / h;
        }
        for (p, vi) in self.pos.iter_mut().zip(v) {
            *p += vi * DT;
        }
        if matches!(self.mode, Some(FlightMode::Rtl | FlightMode::Land)) && self.pos[2] > -0.05 {
            self.pos[2] = 0.0;
            self.armed = false;
        }
    }

    /// The camera at 10 Hz: the true row of the row being flown.
    fn see(&mut self) {
        if self.t + 1e-9 < self.next_frame {
            return;
        }
        self.next_frame = self.t + 0.1;
        let Some((i, _)) = self.runner.current_row() else {
            return;
        };
        if self.runner.state() != MissionState::OnRow {
            return;
        }
        let r = &self.mission.rows[i];
        let (a, b) = (r.entry(), r.exit());
        let course = r.course_rad();
        let (sr, cr) = self.true_rotation_rad.sin_cos();
        let true_a = [
            a[0] * cr - a[1] * sr,
            a[0] * sr + a[1] * cr + self.true_east_m,
        ];
        let true_course = course + self.true_rotation_rad;
        let v = [self.pos[0], self.pos[1]];
        let along = (v[0] - a[0]) * course.cos() + (v[1] - a[1]) * course.sin();
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if along > 0.0 && along < len {
            // East of the true row (the rows run north), whichever way flown.
            let heading = r.row.heading_rad() + self.true_rotation_rad;
            let east = -(v[0] - true_a[0]) * heading.sin() + (v[1] - true_a[1]) * heading.cos();
            self.xtrack.push((self.t, i, east));
        }
        if self.vision {
            self.runner
                .on_sighting(self.t, v, &sighting(v, true_a, true_course), 0.9);
        }
    }

    /// Steps until `until` holds or `max_s` of vehicle time passed; whether
    /// it held.
    fn run_until(&mut self, max_s: f64, mut until: impl FnMut(&Sim) -> bool) -> bool {
        let end = self.t + max_s;
        while self.t < end {
            if until(self) {
                return true;
            }
            self.step();
        }
        until(self)
    }

    fn run_for(&mut self, s: f64) {
        let end = self.t + s;
        while self.t < end - 1e-9 {
            self.step();
        }
    }

    fn start(&mut self) {
        self.command("c-start", CommandKind::Start);
        assert!(
            self.run_until(30.0, |s| s.runner.state() == MissionState::OnRow),
            "never reached the first row: {:?}",
            self.states
        );
    }

    fn on_row_for(&mut self, row: usize, s: f64) {
        assert!(
            self.run_until(120.0, |s| s.runner.state() == MissionState::OnRow
                && s.runner.current_row().map(|r| r.0) == Some(row)),
            "never on row {row}: {:?}",
            self.states
        );
        self.run_for(s);
    }

    fn events_of(&self, kind: EventKind) -> Vec<&Event> {
        self.events.iter().filter(|e| e.kind == kind).collect()
    }

    fn has(&self, kind: EventKind) -> bool {
        !self.events_of(kind).is_empty()
    }

    /// The worst |true cross-track| over the second half of row `row`.
    fn worst_xtrack_second_half(&self, row: usize) -> f64 {
        let on: Vec<_> = self.xtrack.iter().filter(|x| x.1 == row).collect();
        assert!(on.len() > 20, "row {row}: {} samples", on.len());
        on[on.len() / 2..]
            .iter()
            .map(|x| x.2.abs())
            .fold(0.0, f64::max)
    }
}

/// The geofence as docs/agent.md defines it, for rows heading north:
/// the rows and home, widened by margin + run-in/out + max_correction_m,
/// and no higher than max_height_m above home.
fn inside_fence(cfg: &AgentConfig, m: &Mission, p: [f64; 3]) -> bool {
    let w = cfg.safety.geofence_margin_m
        + m.run_in_m.max(m.run_out_m)
        + cfg.corrections.max_correction_m
        + 1e-6;
    let mut n = (0.0f64, 0.0f64);
    let mut e = (0.0f64, 0.0f64);
    for r in &m.rows {
        for q in [r.row.start, r.row.end] {
            n = (n.0.min(q[0]), n.1.max(q[0]));
            e = (e.0.min(q[1]), e.1.max(q[1]));
        }
    }
    p[0] >= n.0 - w
        && p[0] <= n.1 + w
        && p[1] >= e.0 - w
        && p[1] <= e.1 + w
        && p[2] >= -cfg.safety.max_height_m - 1e-6
}

fn decision_messages(s: &Sim) -> Vec<String> {
    s.events_of(EventKind::DecisionReceived)
        .iter()
        .map(|e| e.message.clone())
        .collect()
}

#[test]
fn a_two_row_mission_flies_over_the_true_rows_and_lands() {
    let cfg = AgentConfig::default();
    let m = mission(2);
    // The true rows 1.5 m east of the map's.
    let mut s = Sim::new(&cfg, m.clone(), 1.5);
    assert_eq!(s.runner.state(), MissionState::Ready);
    s.command("c1", CommandKind::Start);
    assert!(s.run_until(200.0, |s| s.runner.state() == MissionState::Done));
    use MissionState::*;
    assert_eq!(
        s.states,
        [Ready, Arming, TakingOff, Transit, OnRow, Transit, OnRow, Returning, Done]
    );
    let acts: Vec<Action> = s.actions.iter().map(|a| a.1).collect();
    assert_eq!(
        acts,
        [
            Action::SetMode(FlightMode::Offboard),
            Action::Arm,
            Action::ReturnToLaunch
        ]
    );
    // The offboard mode was asked after a stream of set-points (PX4).
    let asked = s.actions[0].0;
    let first_sp = s.setpoints[0].t;
    assert!(
        asked - first_sp >= 0.55,
        "asked {asked}, streaming since {first_sp}"
    );
    assert!(!s.armed && s.pos[2] == 0.0);
    assert!(s.has(EventKind::MissionAccepted));
    let started: Vec<_> = s
        .events_of(EventKind::RowStarted)
        .iter()
        .map(|e| e.ref_id.clone().unwrap())
        .collect();
    let done: Vec<_> = s
        .events_of(EventKind::RowDone)
        .iter()
        .map(|e| e.ref_id.clone().unwrap())
        .collect();
    assert_eq!(started, ["R1", "R2"]);
    assert_eq!(done, ["R1", "R2"]);
    assert_eq!(s.runner.rows_done(), 2);
    assert!(
        s.events_of(EventKind::Info)
            .iter()
            .any(|e| e.message.contains("mission done")),
        "{:?}",
        s.events
    );
    // Never outside the fence; in fact never further than a few metres
    // outside the rows' box with their run-in and run-out.
    for sp in &s.setpoints {
        let p = sp.target.ned;
        assert!(inside_fence(&cfg, &m, p), "{sp:?} outside the geofence");
        assert!(
            p[0] > -5.0 - 1.0 && p[0] < 45.0 + 1.0 && p[1] > -1.0 && p[1] < 7.5 + 1.5 + 1.0,
            "{sp:?} wandered"
        );
        assert!((p[2] + 11.2).abs() < 0.7 || sp.state == Arming, "{sp:?}");
    }
    // No set-point streamed once RTL was asked (the autopilot flies it).
    let rtl_at = s.actions[2].0;
    assert!(s.setpoints.iter().all(|sp| sp.t <= rtl_at));
    // Vision laid the vehicle on the true rows (1.5 m from the map).
    for row in 0..2 {
        let w = s.worst_xtrack_second_half(row);
        assert!(w < 0.25, "row {row}: true cross-track up to {w:.2} m");
    }
}

#[test]
fn a_row_is_acquired_where_it_is_expected_not_where_a_neighbour_is() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(3), 0.0);
    s.vision = false;
    s.command("c1", CommandKind::Start);
    assert!(s.run_until(100.0, |s| s.runner.state() == MissionState::OnRow));
    assert_eq!(s.runner.current_row().map(|r| r.0), Some(0));
    // R1 is flown north on the map line east 0; R2 is 7.5 m east. A line
    // 4.3 m east of the map line is nearer where R2 is expected.
    let v = [s.pos[0], s.pos[1]];
    let far = sighting(v, [0.0, 4.3], 0.0);
    match s.runner.on_sighting(s.t, v, &far, 0.9) {
        Some(SightingUse::Rejected(RejectReason::NearerNeighbour { miss_m })) => {
            assert!((miss_m - 4.3).abs() < 0.05, "{miss_m}")
        }
        other => panic!("{other:?}"),
    }
    // Both lines in view soon after, the vehicle pushed 1 m east: the line at 4.3 is
    // nearer the nadir (3.3 m against 4.3 m), but the one to follow is at
    // -3.3, nearer the row's expected place.
    let x = s.runner.expected_row().expect("on a row");
    let pushed = [v[0], v[1] + 1.0];
    let candidates = [
        (sighting(pushed, [0.0, 4.3], 0.0), 0.9),
        (sighting(pushed, [0.0, -3.3], 0.0), 0.9),
    ];
    assert_eq!(x.choose(pushed, &candidates), Some(1));
    assert_eq!(
        s.runner.on_sighting(s.t, pushed, &candidates[1].0, 0.9),
        Some(SightingUse::Accepted)
    );
    let x = s.runner.expected_row().expect("on a row");
    assert!(x.acquired());
    assert!((x.offset_m() + 3.3).abs() < 0.05, "{}", x.offset_m());
}

#[test]
fn a_sortie_of_one_row_knows_the_plants_pattern_from_the_rows_it_names() {
    // The sortie flies R1, the plant's west edge row; R2 and R3 (7.5 and
    // 15 m east) are flown by others and named beside it. The true rows
    // lie 3.9 m west of the map: from the map line the true R1 is seen
    // 3.9 m west and the true R2 3.6 m east, nearer where R1 is expected.
    let plant = Plant::regular([0.0, 0.0], 0.0, 3, 40.0, 7.5, 3.0, 1.2);
    let candidates_at = |s: &Sim| {
        let v = [s.pos[0], s.pos[1]];
        (
            v,
            [
                (sighting(v, [0.0, 3.6], 0.0), 0.9),
                (sighting(v, [0.0, -3.9], 0.0), 0.9),
            ],
        )
    };
    let choice = |other_rows: Vec<rowpilot_core::Row>| {
        let mut m = mission(1);
        m.rows_complete = true;
        m.other_rows = other_rows;
        let mut s = Sim::new(&AgentConfig::default(), m, 0.0);
        s.vision = false;
        s.command("c1", CommandKind::Start);
        assert!(s.run_until(100.0, |s| s.runner.state() == MissionState::OnRow));
        let (v, c) = candidates_at(&s);
        s.runner.expected_row().expect("on a row").choose(v, &c)
    };
    // Alone, the nearest line is taken: the neighbour.
    assert_eq!(choice(Vec::new()), Some(0));
    // With the plant's other rows: a line 7.5 m west of R2 would be where
    // the plant has no row, so the line 3.9 m west is R1.
    assert_eq!(choice(plant.rows[1..].to_vec()), Some(1));
}

#[test]
fn the_first_edge_row_with_no_row_in_view_is_searched_from_higher_up_and_said() {
    // A one-row sortie over the plant's edge row, its neighbours named; the
    // camera sees nothing (the row far off the map): at the run-in's start
    // the vehicle climbs to look, says so, comes back down, searches along
    // and flies the row on the map to the end.
    let plant = Plant::regular([0.0, 0.0], 0.0, 3, 40.0, 7.5, 3.0, 1.2);
    let mut m = mission(1);
    m.rows_complete = true;
    m.other_rows = plant.rows[1..].to_vec();
    let mut s = Sim::new(&AgentConfig::default(), m, 0.0);
    s.vision = false;
    s.command("c1", CommandKind::Start);
    assert!(s.run_until(400.0, |s| s.runner.state() == MissionState::Done));
    let said = s
        .events
        .iter()
        .find(|e| e.message.contains("climbing") && e.message.contains("to look for it"))
        .unwrap_or_else(|| panic!("no search climb reported: {:?}", s.events));
    assert_eq!(said.kind, EventKind::Info);
    let on_row: Vec<&Sp> = s
        .setpoints
        .iter()
        .filter(|p| p.state == MissionState::OnRow)
        .collect();
    let row_down = on_row.first().expect("set-points on the row").target.ned[2];
    let highest = on_row
        .iter()
        .map(|p| p.target.ned[2])
        .fold(f64::INFINITY, f64::min);
    assert!(
        highest < row_down - 5.0,
        "the search climbs: {highest:.1} against {row_down:.1} m down"
    );
    let last = on_row.last().expect("set-points on the row").target.ned[2];
    assert!(
        (last - row_down).abs() < 0.1,
        "flown at the row's height: {last:.1}"
    );
}

#[test]
fn a_tight_geofence_clamps_the_setpoints() {
    let mut cfg = AgentConfig::default();
    cfg.safety.geofence_margin_m = 0.1;
    cfg.corrections.max_correction_m = 0.1;
    cfg.corrections.auto_limit_m = 0.05;
    let m = mission(1);
    // A true row 8 m east: the loop would follow it to its 6 m saturation.
    let mut s = Sim::new(&cfg, m.clone(), 8.0);
    s.start();
    s.run_for(10.0);
    // run-in 5 m + 0.1 + 0.1 each side of the row line (east 0).
    let max_e = 5.2 + 1e-6;
    let worst = s
        .setpoints
        .iter()
        .map(|sp| sp.target.ned[1].abs())
        .fold(0.0, f64::max);
    assert!(worst <= max_e, "set-point {worst} m east, fence {max_e}");
    assert!(
        worst > 5.0,
        "the correction should have pushed it to the fence: {worst}"
    );
    assert!(s.runner.guidance().unwrap().correction_m() > max_e);
    assert!(s
        .events_of(EventKind::Info)
        .iter()
        .any(|e| e.message.contains("geofence")));
}

#[test]
fn a_large_correction_waits_for_the_operator_then_applies() {
    let cfg = AgentConfig::default();
    assert_eq!(cfg.corrections.mode, CorrectionMode::Approval);
    let m = mission(3);
    let mut s = Sim::new(&cfg, m.clone(), 4.0);
    s.start();
    assert!(s.run_until(60.0, |s| !s.proposals.is_empty()));
    let p = s.proposals[0].clone();
    assert_eq!(s.runner.rows_done(), 1);
    assert!(p.needs_approval, "{p:?}");
    assert!((p.correction.east_m - 4.0).abs() < 0.3, "{p:?}");
    assert!((p.magnitude_m - 4.0).abs() < 0.5, "{p:?}");
    assert!(p.correction.rotation_deg.abs() < 0.5, "{p:?}");
    assert_eq!(p.mission_id, "m1");
    assert_eq!(
        s.runner.pending_proposal().map(|q| q.id.clone()),
        Some(p.id.clone())
    );
    assert!(s.runner.applied_correction().is_none());
    assert!(!s.has(EventKind::CorrectionApplied));

    // A decision for another proposal is ignored.
    s.decide("other-p9", true);
    assert!(s.runner.applied_correction().is_none());
    assert!(s.runner.pending_proposal().is_some());
    assert!(decision_messages(&s)[0].contains("ignored"));

    // Row 2 flies on the map line plus the in-row loop's carry-over only.
    s.on_row_for(1, 0.0);
    let from = s.setpoints.len();
    s.run_for(8.0);
    let row2 = &m.rows[1];
    let course = row2.course_rad();
    let (right_n, right_e) = (-course.sin(), course.cos());
    let mut checked = 0;
    for sp in &s.setpoints[from..] {
        if let (MissionState::OnRow, Some(c)) = (sp.state, sp.correction) {
            let a = row2.entry();
            let lat = (sp.target.ned[0] - a[0]) * right_n + (sp.target.ned[1] - a[1]) * right_e;
            assert!((lat - c).abs() < 1e-6, "lateral {lat} vs the loop's {c}");
            checked += 1;
        }
    }
    assert!(checked > 100);
    assert!(s.runner.applied_correction().is_none());

    // Approved in the middle of row 2: applied to the remaining rows.
    s.decide(&p.id, true);
    assert!(s.has(EventKind::CorrectionApplied));
    let applied = *s.runner.applied_correction().expect("applied");
    assert!((applied.east_m - p.correction.east_m).abs() < 1e-9);
    assert!(s.runner.pending_proposal().is_none());
    let ev = s.events_of(EventKind::CorrectionApplied)[0].clone();
    assert_eq!(ev.ref_id.as_deref(), Some(p.id.as_str()));

    // Row 3 is flown on the corrected line: the loop starts near zero and
    // the vehicle is on the true row (no jump to 8 m).
    s.on_row_for(2, 0.1);
    let c3 = s.runner.guidance().unwrap().correction_m();
    assert!(c3.abs() < 0.5, "row 3 starts with correction {c3}");
    assert!(s.run_until(120.0, |s| s.runner.state() == MissionState::Done));
    for row in 1..3 {
        let w = s.worst_xtrack_second_half(row);
        assert!(w < 0.25, "row {row}: true cross-track up to {w:.2} m");
    }
    // No further proposal: the rows flown after the approval, referred
    // back to the map, agree with the first estimate.
    assert_eq!(s.proposals.len(), 1, "{:?}", s.proposals);
}

#[test]
fn a_correction_that_turns_the_plant_keeps_the_next_entry_where_the_loop_left_it() {
    // The true rows are the map's turned by 2 degrees about the first row's
    // start and 4 m east: at the north ends, where row 1 ends and row 2
    // starts, 5.4 m east of the map. The correction applied after row 1
    // moves row 2's north end by as much, its middle by 0.7 m less. The
    // loop's shift carried from row 1's exit (5.4 m) must be kept the same
    // there, not at a middle: row 2 starts on the true row.
    let mut cfg = AgentConfig::default();
    cfg.corrections.mode = CorrectionMode::Auto;
    let m = mission(3);
    let mut s = Sim::new(&cfg, m, 4.0);
    s.true_rotation_rad = 2f64.to_radians();
    s.start();
    assert!(s.run_until(60.0, |s| s.runner.applied_correction().is_some()));
    let c = *s.runner.applied_correction().unwrap();
    assert!((c.rotation_deg - 2.0).abs() < 0.3, "{c:?}");
    let from = s.setpoints.len();
    s.on_row_for(1, 0.0);
    // Where the transit brought the vehicle for row 2's entry (its north
    // end, row 2 flown south), against the true row 2 there: before any
    // sighting of it, the carried shift alone.
    let sp = s.setpoints[from..]
        .iter()
        .rev()
        .find(|sp| sp.state == MissionState::Transit)
        .expect("a transit to row 2");
    let (sr, cr) = s.true_rotation_rad.sin_cos();
    let a = [0.0, 7.5];
    let true_a = [a[0] * cr - a[1] * sr, a[0] * sr + a[1] * cr + 4.0];
    let [n, e, _] = sp.target.ned;
    let off = -(n - true_a[0]) * sr + (e - true_a[1]) * cr;
    // 5 m of run-out past row 1's exit at 2 degrees: 0.17 m; kept at the
    // middle instead, 0.7 m more.
    assert!(
        off.abs() < 0.25,
        "row 2 entered {off:.2} m off the true row"
    );
    assert!(s.run_until(120.0, |s| s.runner.state() == MissionState::Done));
    for row in 1..3 {
        let w = s.worst_xtrack_second_half(row);
        assert!(w < 0.25, "row {row}: true cross-track up to {w:.2} m");
    }
}

#[test]
fn a_rejected_correction_is_not_applied() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(2), 4.0);
    s.start();
    assert!(s.run_until(60.0, |s| !s.proposals.is_empty()));
    let p = s.proposals[0].clone();
    assert!(p.needs_approval);
    s.decide(&p.id, false);
    assert!(decision_messages(&s)[0].contains("rejected by op"));
    assert!(s.runner.applied_correction().is_none());
    assert!(s.runner.pending_proposal().is_none());
    // A late approval of the rejected proposal finds nothing pending.
    s.decide(&p.id, true);
    assert!(decision_messages(&s)[1].contains("no pending proposal"));
    assert!(s.runner.applied_correction().is_none());
    assert!(s.run_until(120.0, |s| s.runner.state() == MissionState::Done));
    assert!(!s.has(EventKind::CorrectionApplied));
    // The loop alone kept the vehicle on the true row 2.
    assert!(s.worst_xtrack_second_half(1) < 0.25);
}

#[test]
fn auto_mode_applies_at_once_but_never_beyond_max_correction() {
    for max in [15.0, 2.0] {
        let mut cfg = AgentConfig::default();
        cfg.corrections.mode = CorrectionMode::Auto;
        cfg.corrections.max_correction_m = max;
        let m = mission(2);
        let points: Vec<[f64; 2]> = m.rows.iter().flat_map(|r| [r.entry(), r.exit()]).collect();
        let mut s = Sim::new(&cfg, m, 4.0);
        s.start();
        assert!(s.run_until(60.0, |s| !s.proposals.is_empty()));
        let p = s.proposals[0].clone();
        assert!(!p.needs_approval, "{p:?}");
        assert!(s.runner.pending_proposal().is_none());
        let c = *s.runner.applied_correction().expect("applied at once");
        let ev = s.events_of(EventKind::CorrectionApplied)[0].clone();
        assert_eq!(ev.ref_id.as_deref(), Some(p.id.as_str()));
        let mag = c.magnitude_m(&points);
        if max < p.magnitude_m {
            assert!((mag - max).abs() < 1e-6, "scaled to {mag}, max {max}");
            assert!(ev.message.contains("scaled down"), "{}", ev.message);
        } else {
            assert!((mag - p.magnitude_m).abs() < 1e-6);
        }
        // Either way the vehicle flies row 2 on the true row: the in-row
        // loop's carry-over makes up what the correction did not move.
        assert!(s.run_until(120.0, |s| s.runner.state() == MissionState::Done));
        let w = s.worst_xtrack_second_half(1);
        assert!(w < 0.25, "max {max}: row 2 true cross-track up to {w:.2} m");
    }
    // In approval mode an approved proposal is scaled down too.
    let mut cfg = AgentConfig::default();
    cfg.corrections.max_correction_m = 2.0;
    let m = mission(2);
    let points: Vec<[f64; 2]> = m.rows.iter().flat_map(|r| [r.entry(), r.exit()]).collect();
    let mut s = Sim::new(&cfg, m, 4.0);
    s.start();
    assert!(s.run_until(60.0, |s| !s.proposals.is_empty()));
    let p = s.proposals[0].clone();
    assert!(p.needs_approval && p.magnitude_m > 3.5);
    s.decide(&p.id, true);
    let mag = s.runner.applied_correction().unwrap().magnitude_m(&points);
    assert!((mag - 2.0).abs() < 1e-6, "{mag}");
}

#[test]
fn line_lost_freezes_and_holds_the_correction_until_seen_again() {
    let cfg = AgentConfig::default();
    let lost_s = cfg.guidance.line_lost_s;
    let mut s = Sim::new(&cfg, mission(1), 1.5);
    s.start();
    s.run_for(8.0);
    assert!(!s.runner.line_lost());
    let c0 = s.runner.guidance().unwrap().correction_m();
    assert!(c0 > 0.5, "the loop moved towards the true row: {c0}");
    let gap_from = s.t;
    s.vision = false;
    assert!(s.run_until(lost_s + 0.5, |s| s.runner.line_lost()));
    let e = s.events_of(EventKind::LineLost)[0].clone();
    assert!(
        e.time_s > gap_from + lost_s - 0.1 && e.time_s < gap_from + lost_s + 0.2,
        "line lost at {} for a gap from {gap_from}",
        e.time_s
    );
    assert_eq!(e.ref_id.as_deref(), Some("R1"));
    assert!(s.runner.compensator().frozen);
    let held = s.runner.guidance().unwrap().correction_m();
    let i = s.runner.compensator().i_m;
    for _ in 0..40 {
        s.step();
        assert_eq!(s.runner.guidance().unwrap().correction_m(), held);
        let sp = s.setpoints.last().unwrap();
        assert!((sp.target.ned[1] - held).abs() < 1e-9, "on the held line");
    }
    assert_eq!(s.runner.compensator().i_m, i);
    assert_eq!(s.runner.state(), MissionState::OnRow);
    s.vision = true;
    assert!(s.run_until(0.3, |s| !s.runner.line_lost()));
    assert!(s.has(EventKind::LineFound));
    assert!(!s.runner.compensator().frozen);
    assert!(s.run_until(60.0, |s| s.runner.state() == MissionState::Done));
}

#[test]
fn heartbeat_loss_stops_the_stream_until_resume() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(1), 1.0);
    s.start();
    s.run_for(4.0);
    let along = s.runner.along_m().unwrap();
    s.link_ok = false;
    assert!(s.step().is_none(), "streamed with the link down");
    assert_eq!(s.runner.state(), MissionState::Suspended);
    assert!(s.has(EventKind::LinkLost));
    assert!(s
        .events_of(EventKind::ModeChange)
        .iter()
        .any(|e| e.message.contains("link lost")));
    // A resume while the link is down is refused.
    s.command("c-r1", CommandKind::Resume);
    assert!(s.events_of(EventKind::CommandRejected)[0]
        .message
        .contains("link is down"));
    for _ in 0..40 {
        assert!(s.step().is_none());
    }
    // The autopilot failed safe to Hold when the stream stopped.
    assert_eq!(s.mode, Some(FlightMode::Hold));
    // The link is back: still not commanding, never by itself.
    s.link_ok = true;
    for _ in 0..100 {
        assert!(s.step().is_none());
    }
    assert_eq!(s.runner.state(), MissionState::Suspended);
    let n_actions = s.actions.len();
    s.command("c-r2", CommandKind::Resume);
    assert_eq!(
        s.events.last().map(|e| (e.kind, e.ref_id.clone())),
        Some((EventKind::CommandAccepted, Some("c-r2".into())))
    );
    assert!(s.step().is_some(), "streams again after resume");
    assert!(s.run_until(3.0, |s| s.runner.state() == MissionState::OnRow));
    assert_eq!(
        s.actions[n_actions..]
            .iter()
            .map(|a| a.1)
            .collect::<Vec<_>>(),
        [Action::SetMode(FlightMode::Offboard)]
    );
    assert_eq!(s.mode, Some(FlightMode::Offboard));
    assert_eq!(s.runner.current_row().unwrap().0, 0);
    assert!(s.run_until(60.0, |s| s.runner.state() == MissionState::Done));
    assert!(along < 40.0);
    assert_eq!(s.runner.rows_done(), 1);
    assert_eq!(
        s.events_of(EventKind::RowStarted).len(),
        1,
        "the row continued"
    );
}

#[test]
fn a_pilot_taking_over_is_never_fought() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(1), 1.0);
    s.start();
    s.run_for(4.0);
    s.set_mode(FlightMode::Position);
    assert!(s.step().is_none());
    assert_eq!(s.runner.state(), MissionState::Suspended);
    assert!(s
        .events_of(EventKind::ModeChange)
        .iter()
        .any(|e| e.message.contains("Position")));
    let n_actions = s.actions.len();
    for _ in 0..100 {
        assert!(s.step().is_none(), "set-point while the pilot flies");
    }
    assert_eq!(s.actions.len(), n_actions, "no mode asked behind the pilot");
    assert_eq!(s.mode, Some(FlightMode::Position));
    s.command("c-r", CommandKind::Resume);
    assert!(s.run_until(3.0, |s| s.runner.state() == MissionState::OnRow));
    assert_eq!(
        s.actions.last().unwrap().1,
        Action::SetMode(FlightMode::Offboard)
    );
    assert!(s.run_until(60.0, |s| s.runner.state() == MissionState::Done));
    assert_eq!(s.runner.rows_done(), 1);
}

#[test]
fn pause_holds_resume_continues_abort_returns() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(2), 1.0);
    s.start();
    s.run_for(4.0);
    s.command("c-p", CommandKind::Pause);
    assert_eq!(s.runner.state(), MissionState::Paused);
    assert_eq!(s.runner.current_row().unwrap().0, 0);
    let here = s.pos;
    let from = s.setpoints.len();
    s.run_for(3.0);
    let held: Vec<_> = s.setpoints[from..].iter().map(|sp| sp.target.ned).collect();
    assert!(held.len() >= 59);
    assert!(held.iter().all(|p| *p == held[0]), "one hold set-point");
    assert!((held[0][0] - here[0]).abs() < 1e-9 && (held[0][1] - here[1]).abs() < 1e-9);
    assert!((s.pos[0] - here[0]).hypot(s.pos[1] - here[1]) < 0.05);
    // Pausing twice is refused.
    s.command("c-p2", CommandKind::Pause);
    assert_eq!(s.events.last().unwrap().kind, EventKind::CommandRejected);
    s.command("c-r", CommandKind::Resume);
    assert_eq!(s.runner.state(), MissionState::OnRow);
    let n0 = s.pos[0];
    s.run_for(2.0);
    assert!(s.pos[0] > n0 + 3.0, "moves on along the row");
    s.command("c-a", CommandKind::Abort);
    assert_eq!(s.runner.state(), MissionState::Returning);
    s.step();
    assert_eq!(s.actions.last().unwrap().1, Action::ReturnToLaunch);
    assert_eq!(s.mode, Some(FlightMode::Rtl));
    assert!(s.run_until(60.0, |s| s.runner.state() == MissionState::Done));
    assert_eq!(s.runner.rows_done(), 0);
    assert!(s.pos[0].hypot(s.pos[1]) < 0.5 && !s.armed);
}

#[test]
fn commands_in_the_wrong_state_and_bad_missions_are_refused() {
    let cfg = AgentConfig::default();
    let mut r = Runner::new(&cfg);
    let now = VehicleNow {
        time_s: 1.0,
        ned: Some([0.0; 3]),
        link_ok: true,
        mode: Some(FlightMode::Hold),
        home: Some((origin(), [0.0; 3])),
        armable: true,
        ..VehicleNow::default()
    };
    r.observe(now.clone());
    for (i, k) in [
        CommandKind::Start,
        CommandKind::Pause,
        CommandKind::Resume,
        CommandKind::Abort,
    ]
    .into_iter()
    .enumerate()
    {
        r.on_command(&format!("c{i}"), k);
        let ev = r.take_events();
        assert_eq!(ev.len(), 1);
        assert_eq!(ev[0].kind, EventKind::CommandRejected, "{k:?}: {ev:?}");
        assert_eq!(ev[0].ref_id.as_deref(), Some(format!("c{i}").as_str()));
        assert_eq!(r.state(), MissionState::Idle);
    }

    // A bad mission is refused naming the field.
    let mut bad = mission(2);
    bad.speed_m_s = 0.0;
    let e = r.on_mission(bad).unwrap_err();
    assert!(e.contains("mission.speed_m_s"), "{e}");
    let ev = r.take_events();
    assert_eq!(ev[0].kind, EventKind::MissionRejected);
    assert!(ev[0].message.contains("speed_m_s") && ev[0].ref_id.as_deref() == Some("m1"));
    let mut bad = mission(2);
    bad.rows[1].row.width_m = -1.0;
    let e = r.on_mission(bad).unwrap_err();
    assert!(e.contains("rows[1]") && e.contains("width_m"), "{e}");
    assert_eq!(r.state(), MissionState::Idle);
    assert!(r.mission().is_none());

    // A good mission, but no HOME_POSITION yet: start is refused.
    r.on_mission(mission(2)).unwrap();
    r.take_events();
    r.observe(VehicleNow {
        home: None,
        ..now.clone()
    });
    r.on_command("c-start", CommandKind::Start);
    let ev = r.take_events();
    assert_eq!(ev[0].kind, EventKind::CommandRejected);
    assert!(ev[0].message.contains("HOME_POSITION"), "{}", ev[0].message);
    assert_eq!(r.state(), MissionState::Ready);
    // ... nor with the link down.
    r.observe(VehicleNow {
        link_ok: false,
        ..now.clone()
    });
    r.on_command("c-start", CommandKind::Start);
    assert!(r.take_events()[0].message.contains("link is down"));
    assert_eq!(r.state(), MissionState::Ready);
    // ... nor higher than max_height_m.
    let mut high = mission(2);
    high.height_m = 80.0;
    r.on_mission(high).unwrap();
    r.observe(now.clone());
    r.on_command("c-start", CommandKind::Start);
    let ev = r.take_events();
    assert!(
        ev.last().unwrap().message.contains("safety.max_height_m"),
        "{ev:?}"
    );

    // Flying: another mission and a second start are refused.
    let mut s = Sim::new(&cfg, mission(2), 0.0);
    s.start();
    assert!(s
        .runner
        .on_mission(mission(1))
        .unwrap_err()
        .contains("abort it first"));
    s.command("c-start2", CommandKind::Start);
    assert_eq!(s.events.last().unwrap().kind, EventKind::CommandRejected);
    assert_eq!(s.runner.state(), MissionState::OnRow);
    assert_eq!(s.runner.mission().unwrap().rows.len(), 2);
}

#[test]
fn rows_are_flown_at_their_speed_by_velocity_feed_forward() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(1), 0.5);
    s.start();
    s.run_for(3.0);
    let (a0, t0) = (s.runner.along_m().unwrap(), s.t);
    s.run_for(5.0);
    let speed = (s.runner.along_m().unwrap() - a0) / (s.t - t0);
    assert!(
        (speed - 3.0).abs() < 0.15,
        "flown at {speed:.2} m/s for 3.0"
    );
    // The set-points on the row carry the row's velocity, north at 3 m/s.
    let on_row: Vec<_> = (s.setpoints.iter())
        .filter(|sp| sp.state == MissionState::OnRow)
        .collect();
    let v = on_row
        .last()
        .unwrap()
        .target
        .velocity_ned
        .expect("feed-forward");
    assert!(
        (v[0] - 3.0).abs() < 1e-6 && v[1].abs() < 1e-6 && v[2] == 0.0,
        "{v:?}"
    );
    // Off the rows, none.
    assert!(s
        .setpoints
        .iter()
        .filter(|sp| sp.state != MissionState::OnRow)
        .all(|sp| sp.target.velocity_ned.is_none()));
}

#[test]
fn the_first_progress_of_a_row_is_on_that_row() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(2), 0.0);
    s.start();
    // Until the next row starts.
    assert!(
        s.run_until(120.0, |s| s.runner.state() == MissionState::Transit
            && s.runner.rows_done() == 1)
    );
    assert!(s.run_until(60.0, |s| s.runner.state() == MissionState::OnRow));
    // Before its first tick on the row, the along is unknown, not the
    // last row's 45 m.
    assert_eq!(s.runner.along_m(), None);
    s.step();
    let along = s.runner.along_m().unwrap();
    assert!((-6.0..0.0).contains(&along), "row 2 starts at {along} m");
}

#[test]
fn ardupilot_takes_off_on_its_command_alone_then_is_streamed_to() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(1), 0.0);
    s.ardupilot = true;
    s.command("c-start", CommandKind::Start);
    assert!(s.run_until(60.0, |s| s.runner.state() == MissionState::Transit));
    let acts: Vec<Action> = s.actions.iter().map(|a| a.1).collect();
    assert!(
        matches!(
            acts[..],
            [Action::SetMode(FlightMode::Offboard), Action::Arm, Action::Takeoff(h)] if (h - 11.2).abs() < 1e-6
        ),
        "{acts:?}"
    );
    // Nothing streamed before the take-off height: any position target
    // would cancel ArduPilot's GUIDED take-off.
    assert!(s.setpoints.is_empty(), "{:?}", s.setpoints.first());
    assert!(s.pos[2] < -10.6, "climbed to {}", s.pos[2]);
    assert!(s.run_until(60.0, |s| s.runner.state() == MissionState::OnRow));
    assert!(!s.setpoints.is_empty());
    assert!(s.run_until(200.0, |s| s.runner.state() == MissionState::Returning));
}

#[test]
fn a_vehicle_that_disarms_in_flight_stops_the_mission() {
    let cfg = AgentConfig::default();
    let mut s = Sim::new(&cfg, mission(1), 0.0);
    s.start();
    s.run_for(2.0);
    s.armed = false;
    assert!(s.step().is_none(), "streamed to a disarmed vehicle");
    assert_eq!(s.runner.state(), MissionState::Ready);
    let f = s.events_of(EventKind::Failsafe);
    assert!(f.last().unwrap().message.contains("disarmed"), "{f:?}");
    for _ in 0..100 {
        assert!(s.step().is_none());
    }
    // A start while it is armed again (in the air, say) is refused.
    s.armed = true;
    s.command("c-again", CommandKind::Start);
    let r = s.events_of(EventKind::CommandRejected);
    assert!(r.last().unwrap().message.contains("already armed"), "{r:?}");
    assert_eq!(s.runner.state(), MissionState::Ready);
}

#[test]
fn an_autopilot_reboot_stops_the_mission_and_resume_is_refused() {
    let cfg = AgentConfig::default();
    // On a row, the autopilot reboots while the link is up.
    let mut s = Sim::new(&cfg, mission(1), 0.0);
    s.start();
    s.run_for(2.0);
    s.boot += 1;
    s.t = 3.0;
    s.armed = false;
    assert!(s.step().is_none());
    assert_eq!(s.runner.state(), MissionState::Ready);
    assert!(s
        .events_of(EventKind::Failsafe)
        .last()
        .unwrap()
        .message
        .contains("rebooted"));
    for _ in 0..50 {
        assert!(s.step().is_none(), "set-point to a rebooted autopilot");
    }
    s.command("c-r", CommandKind::Resume);
    assert!(s
        .events_of(EventKind::CommandRejected)
        .last()
        .unwrap()
        .message
        .contains("nothing to resume"));

    // Suspended by the pilot, then the vehicle disarms (landed, rebooted):
    // resume is refused and the mission stops.
    let mut s = Sim::new(&cfg, mission(1), 0.0);
    s.start();
    s.run_for(2.0);
    s.set_mode(FlightMode::Hold);
    s.run_for(3.0);
    assert_eq!(s.runner.state(), MissionState::Suspended);
    s.armed = false;
    s.command("c-r", CommandKind::Resume);
    assert!(s
        .events_of(EventKind::CommandRejected)
        .last()
        .unwrap()
        .message
        .contains("disarmed"));
    s.step();
    assert_eq!(s.runner.state(), MissionState::Ready);
    // A reboot before take-off (while arming) stops the start too.
    s.armed = false;
    s.mode = Some(FlightMode::Hold);
    s.command("c-s", CommandKind::Start);
    s.step();
    assert_eq!(s.runner.state(), MissionState::Arming);
    s.boot += 1;
    s.step();
    assert_eq!(s.runner.state(), MissionState::Ready);
}
