//! The PX4-like flight modes, arming and offboard rules of the SITL vehicle.
//!
//! [`Autopilot`] owns what PX4's commander and navigator decide on top of
//! the position controller: the flight mode (PX4 custom modes, encoded as
//! `px4_custom_mode`), the armed and landed states, home, the offboard
//! set-point stream and its failsafe, the parameter table, the message
//! intervals the MAVLink link asked for, the battery and the STATUSTEXTs
//! waiting to be sent. It turns all of that into the [`Setpoint`] the
//! [`Sitl`]'s controller flies.
//!
//! It is pure logic over a [`Sitl`]: no sockets, no wall clock. Every time
//! is the Sitl's sim time; [`Autopilot::step`] advances both together, one
//! controller period at a time, so a test flies a mission in milliseconds
//! and the MAVLink link ([`crate::mavlink_link`]) only translates messages.
//! MAVLink's enums (`MavCmd`, `MavResult`, ...) are used as plain types, so
//! the answers are exactly what goes on the wire.
//!
//! Differences from PX4, still to remove:
//! - a vehicle armed on the ground before takeoff idles on a descend
//!   set-point that drives the collective thrust to its minimum, below the
//!   weight, where PX4 spins its motors at idle (disarmed, the motors are
//!   cut with `Sitl::set_motors_enabled`);
//! - MANUAL and POSCTL have no sticks to read: both hold position.
//!
//! AUTO.MISSION flies the mission stored by [`crate::mission`] item by item
//! with position set-points, as PX4's navigator does: TAKEOFF climbs
//! vertically (then flies to the item's position if it has one), a
//! WAYPOINT is reached within its acceptance radius (param2, else 1 m) and
//! 0.8 m vertically (`NAV_MC_ALT_RAD`), then held for param1 seconds; a
//! waypoint started on the ground climbs first. LAND flies to its position
//! and descends, and the vehicle disarms as after any landing; RTL hands
//! over to Return. Heading: param4 when finite, else towards the waypoint
//! (PX4's `MPC_YAW_MODE` 0). MISSION_CURRENT is queued when an item starts
//! and MISSION_ITEM_REACHED when it is reached ([`Autopilot::drain_messages`]);
//! a mission that ends without LAND or RTL switches to Hold.
//!
//! One file per concern: the modes' encoding (`mode.rs`), arming, take-off
//! and the land detector (`arming.rs`), OFFBOARD and its failsafe
//! (`offboard.rs`), AUTO.MISSION (`mission_exec.rs`), the parameter table
//! (`params.rs`); here the state, the mode transitions, Return and Hold,
//! and the set-point each mode flies.
//!
//! Parameters: `MPC_TILTMAX_AIR` and `MPC_XY_VEL_MAX` set by PARAM_SET reach
//! the controller (`Controller::set_limits`) at the next update, as PX4's
//! parameter update does within a cycle; the other parameters are read
//! where they are used.

use std::collections::{BTreeMap, VecDeque};

use mavlink::dialects::ardupilotmega::{
    MavCmd, MavLandedState, MavMessage, MavModeFlag, MavResult, MavSeverity, MISSION_CURRENT_DATA,
    MISSION_ITEM_REACHED_DATA,
};
use nalgebra::{Vector2, Vector3};
use rowpilot_core::angle::wrap_pi;

use crate::control::Setpoint;
use crate::mission::{MissionProtocol, NavCommand, NavItem, Outgoing, Peer};
use crate::sitl::Sitl;

mod arming;
mod mission_exec;
mod mode;
mod offboard;
mod params;
#[cfg(test)]
mod tests;

pub use mode::FlightMode;
pub use offboard::OffboardTarget;
pub use params::ParamError;
use params::PARAM_SPECS;

/// PX4 main modes (`PX4_CUSTOM_MAIN_MODE_*`).
pub mod px4_main {
    pub const MANUAL: u8 = 1;
    pub const ALTCTL: u8 = 2;
    pub const POSCTL: u8 = 3;
    pub const AUTO: u8 = 4;
    pub const ACRO: u8 = 5;
    pub const OFFBOARD: u8 = 6;
    pub const STABILIZED: u8 = 7;
}

/// PX4 AUTO sub modes (`PX4_CUSTOM_SUB_MODE_AUTO_*`).
pub mod px4_auto {
    pub const READY: u8 = 1;
    pub const TAKEOFF: u8 = 2;
    pub const LOITER: u8 = 3;
    pub const MISSION: u8 = 4;
    pub const RTL: u8 = 5;
    pub const LAND: u8 = 6;
}

/// `param2` of MAV_CMD_COMPONENT_ARM_DISARM that overrides the checks.
pub const FORCE_MAGIC: f32 = 21196.0;

/// How long the GNSS must have been delivering fixes before arming: PX4's
/// EKF2 wants its GPS checks passing for 10 s (`_min_gps_health_time_us`).
pub const GNSS_CHECKS_S: f64 = 10.0;

/// A fix older than this is no fix (several periods at any usual rate).
pub const GNSS_FIX_TIMEOUT_S: f64 = 0.5;

/// Ground contact must last this long before the vehicle counts as landed
/// (PX4's land detector also waits through its "maybe landed" stages).
pub const LAND_DETECT_S: f64 = 1.0;

/// Height above ground [m] and speed [m/s] under which the vehicle may be
/// landed, and height over which it is airborne.
pub const LAND_HEIGHT_M: f64 = 0.1;
pub const LAND_MAX_SPEED_MPS: f64 = 0.3;
pub const AIRBORNE_HEIGHT_M: f64 = 0.3;

/// Window over which the offboard stream's rate is measured.
pub const OFFBOARD_RATE_WINDOW_S: f64 = 1.0;

/// The stream must be faster than this to enter OFFBOARD (PX4: "> 2 Hz").
pub const OFFBOARD_MIN_RATE_HZ: f64 = 2.0;

/// Vertical distance to the takeoff altitude at which takeoff is done.
pub const TAKEOFF_ACCEPT_M: f64 = 0.3;

/// Horizontal distance to home at which RTL stops flying and descends.
pub const RTL_ACCEPT_M: f64 = 1.0;

/// Vertical acceptance of a mission waypoint (PX4's `NAV_MC_ALT_RAD`).
pub const MISSION_ALT_ACCEPT_M: f64 = 0.8;

/// A leg shorter than this keeps the heading instead of turning to it.
const YAW_TO_WAYPOINT_MIN_M: f64 = 2.0;

/// Battery model: minutes of hover from full, pack voltage full and empty (4S).
const BATTERY_ENDURANCE_S: f64 = 20.0 * 60.0;
const BATTERY_FULL_V: f64 = 16.8;
const BATTERY_EMPTY_V: f64 = 14.0;
const BATTERY_CURRENT_ARMED_A: f64 = 15.0;
const BATTERY_CURRENT_IDLE_A: f64 = 0.4;

/// Tolerance on sim-time comparisons (controller periods summed).
const TIME_EPS_S: f64 = 1e-9;

/// One line for STATUSTEXT.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusText {
    pub severity: MavSeverity,
    pub text: String,
}

/// What SET_MESSAGE_INTERVAL asked for one message id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MessageInterval {
    /// Interval -1: stop sending it.
    Disabled,
    /// Send every this many seconds (of sim time).
    Every(f64),
}

/// The battery as BATTERY_STATUS and SYS_STATUS report it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Battery {
    /// Remaining charge, 0..1.
    pub remaining: f64,
    pub voltage_v: f64,
    pub current_a: f64,
    /// Charge used since boot [mAh].
    pub consumed_mah: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum RtlPhase {
    Climb,
    Return,
    Descend,
}

/// Where AUTO.MISSION is in the current item.
#[derive(Debug, Clone, Copy, PartialEq)]
enum MissionPhase {
    /// Vertically to the target's down at the start's north-east.
    Climb,
    /// To the target.
    Cruise,
    /// Landing at the target's north-east.
    Descend,
    /// Reached; holding the target until then (param1).
    Holding { until_s: f64 },
    /// The mission is over (landed after its LAND item).
    Done,
}

/// AUTO.MISSION's progress through the stored mission.
#[derive(Debug, Clone)]
struct MissionExec {
    /// The current item has been set up (targets from where the vehicle
    /// was when it started).
    started: bool,
    item: Option<NavItem>,
    phase: MissionPhase,
    /// Where the vehicle flies in this phase, local NED.
    target_ned_m: Vector3<f64>,
    /// The item's final target (after a climb).
    goal_ned_m: Vector3<f64>,
    yaw_rad: f64,
    /// Ran to its end; the next arming or start restarts at item 0.
    finished: bool,
}

impl MissionExec {
    fn new() -> Self {
        Self {
            started: false,
            item: None,
            phase: MissionPhase::Done,
            target_ned_m: Vector3::zeros(),
            goal_ned_m: Vector3::zeros(),
            yaw_rad: 0.0,
            finished: false,
        }
    }
}

/// The mode/arming/offboard state machine. See the module documentation.
#[derive(Debug, Clone)]
pub struct Autopilot {
    mode: FlightMode,
    armed: bool,
    /// Set once the motors have been started: from then on a disarmed
    /// vehicle is held down by minimum thrust rather than stopped motors.
    ever_armed: bool,
    landed: bool,
    ground_since_s: Option<f64>,
    landed_at_s: f64,
    armed_at_s: f64,
    flown_since_arming: bool,
    gnss_good_since_s: Option<f64>,
    home_ned_m: Vector3<f64>,
    hold_ned_m: Vector3<f64>,
    hold_yaw_rad: f64,
    takeoff_ned_m: Vector3<f64>,
    rtl_phase: RtlPhase,
    rtl_alt_ned_m: f64,
    offboard_times_s: VecDeque<f64>,
    offboard_target: Option<OffboardTarget>,
    offboard_last_s: Option<f64>,
    offboard_anchor_ned_m: Vector3<f64>,
    offboard_yaw_rad: Option<f64>,
    params: Vec<(&'static str, f32)>,
    message_intervals: BTreeMap<u32, MessageInterval>,
    /// Messages asked for once by MAV_CMD_REQUEST_MESSAGE, to send.
    requested: Vec<u32>,
    status_texts: Vec<StatusText>,
    mission: MissionProtocol,
    exec: MissionExec,
    outgoing: Vec<MavMessage>,
    armed_time_s: f64,
    consumed_mah: f64,
    pending_s: f64,
    /// A tilt or speed limit was set and has not reached the controller yet
    /// (`set_param` has no Sitl; `update` has).
    limits_changed: bool,
}

impl Autopilot {
    /// The autopilot of `sitl` at its current time: disarmed, in Hold,
    /// home at the current estimate; the tilt and speed parameters read
    /// from the Sitl's controller so that they report the real limits.
    pub fn new(sitl: &Sitl) -> Self {
        let est = sitl.estimate();
        let cp = sitl.controller().params();
        let params = vec![
            ("COM_OF_LOSS_T", 1.0),
            ("COM_DISARM_LAND", 2.0),
            ("COM_DISARM_PRFLT", 10.0),
            ("MPC_TILTMAX_AIR", cp.tilt_max_deg as f32),
            ("MPC_XY_VEL_MAX", cp.xy_vel_max_mps as f32),
            ("MPC_LAND_SPEED", 0.7),
            // PX4's default is 2.5 m; an inspection flight starts at 10 m.
            ("MIS_TAKEOFF_ALT", 10.0),
            ("RTL_RETURN_ALT", 60.0),
        ];
        debug_assert!(params.iter().zip(&PARAM_SPECS).all(|(p, s)| p.0 == s.name));
        let now = sitl.time_s();
        let yaw = est.attitude.euler_angles().2;
        Self {
            mode: FlightMode::Hold,
            armed: false,
            ever_armed: false,
            landed: sitl.state().position_ned_m.z > -LAND_HEIGHT_M,
            ground_since_s: (sitl.state().position_ned_m.z > -LAND_HEIGHT_M).then_some(now),
            landed_at_s: now,
            armed_at_s: now,
            flown_since_arming: false,
            gnss_good_since_s: None,
            home_ned_m: est.position_ned_m,
            hold_ned_m: est.position_ned_m,
            hold_yaw_rad: yaw,
            takeoff_ned_m: est.position_ned_m,
            rtl_phase: RtlPhase::Climb,
            rtl_alt_ned_m: 0.0,
            offboard_times_s: VecDeque::new(),
            offboard_target: None,
            offboard_last_s: None,
            offboard_anchor_ned_m: est.position_ned_m,
            offboard_yaw_rad: None,
            params,
            message_intervals: BTreeMap::new(),
            requested: Vec::new(),
            status_texts: Vec::new(),
            mission: MissionProtocol::new(sitl.scenario().local_frame()),
            exec: MissionExec::new(),
            outgoing: Vec::new(),
            armed_time_s: 0.0,
            consumed_mah: 0.0,
            pending_s: 0.0,
            limits_changed: false,
        }
    }

    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// Whether the land detector says the vehicle is on the ground.
    pub fn is_landed(&self) -> bool {
        self.landed
    }

    /// EXTENDED_SYS_STATE's landed state.
    pub fn landed_state(&self) -> MavLandedState {
        if self.landed {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        } else {
            match (self.mode, self.rtl_phase) {
                (FlightMode::Takeoff, _) => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                (FlightMode::Land, _) | (FlightMode::Rtl, RtlPhase::Descend) => {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                }
                (FlightMode::Mission, _) if self.exec.phase == MissionPhase::Descend => {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                }
                (FlightMode::Mission, _)
                    if self.exec.phase == MissionPhase::Climb
                        && self
                            .exec
                            .item
                            .is_some_and(|i| i.command == NavCommand::Takeoff) =>
                {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                }
                _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
            }
        }
    }

    /// HEARTBEAT `base_mode`, armed flag included.
    pub fn base_mode(&self) -> MavModeFlag {
        let mut m = self.mode.base_mode();
        if self.armed {
            m |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        m
    }

    /// Home, local NED [m]: the estimate at the last arming (at start-up
    /// before that), as PX4 sets it.
    pub fn home_ned_m(&self) -> Vector3<f64> {
        self.home_ned_m
    }

    /// Where Hold holds, local NED [m].
    pub fn hold_ned_m(&self) -> Vector3<f64> {
        self.hold_ned_m
    }

    /// Whether the GNSS checks pass at the Sitl's time (fix fresh and
    /// delivered for [`GNSS_CHECKS_S`]).
    pub fn gnss_ok(&self, sitl: &Sitl) -> bool {
        fix_fresh(sitl)
            && self
                .gnss_good_since_s
                .is_some_and(|t| sitl.time_s() - t + TIME_EPS_S >= GNSS_CHECKS_S)
    }

    /// The STATUSTEXTs queued since the last call, oldest first.
    pub fn drain_status_texts(&mut self) -> Vec<StatusText> {
        std::mem::take(&mut self.status_texts)
    }

    /// The other messages for every link queued since the last call
    /// (MISSION_CURRENT, MISSION_ITEM_REACHED), oldest first.
    pub fn drain_messages(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.outgoing)
    }

    /// The stored mission and its protocol state.
    pub fn mission(&self) -> &MissionProtocol {
        &self.mission
    }

    /// MISSION_CURRENT's `seq`.
    pub fn mission_current(&self) -> u16 {
        self.mission.current()
    }

    /// Handles a mission-protocol message from `from` at the Sitl's time;
    /// returns the answers (see [`MissionProtocol::handle`]).
    pub fn mission_message(
        &mut self,
        sitl: &Sitl,
        from: Peer,
        msg: &MavMessage,
        mission_type: u8,
    ) -> Vec<Outgoing> {
        self.mission.handle(from, msg, mission_type, sitl.time_s())
    }

    /// The mission protocol's timeouts at the Sitl's time.
    pub fn mission_poll(&mut self, sitl: &Sitl) -> Vec<Outgoing> {
        self.mission.poll(sitl.time_s())
    }

    /// The messages MAV_CMD_REQUEST_MESSAGE asked for since the last call.
    pub fn drain_requested(&mut self) -> Vec<u32> {
        std::mem::take(&mut self.requested)
    }

    /// What SET_MESSAGE_INTERVAL set for `message_id`; `None`: the default.
    pub fn message_interval(&self, message_id: u32) -> Option<MessageInterval> {
        self.message_intervals.get(&message_id).copied()
    }

    /// The battery: a linear discharge over [`BATTERY_ENDURANCE_S`] of
    /// armed time (a little self-discharge disarmed is not modelled).
    pub fn battery(&self) -> Battery {
        let remaining = (1.0 - self.armed_time_s / BATTERY_ENDURANCE_S).clamp(0.0, 1.0);
        Battery {
            remaining,
            voltage_v: BATTERY_EMPTY_V + (BATTERY_FULL_V - BATTERY_EMPTY_V) * remaining,
            current_a: if self.armed {
                BATTERY_CURRENT_ARMED_A
            } else {
                BATTERY_CURRENT_IDLE_A
            },
            consumed_mah: self.consumed_mah,
        }
    }

    /// Handles a COMMAND_LONG; the answer is COMMAND_ACK's result.
    pub fn command(&mut self, sitl: &Sitl, command: MavCmd, p: [f32; 7]) -> MavResult {
        match command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = p[1] == FORCE_MAGIC;
                if p[0] == 1.0 {
                    self.arm(sitl, force)
                } else if p[0] == 0.0 {
                    self.disarm(sitl, force)
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                let amsl = p[6] as f64;
                let home_amsl = sitl.scenario().plant.origin.alt_m - self.home_ned_m.z;
                let rel = amsl.is_finite().then_some(amsl - home_amsl);
                let yaw = (p[3].is_finite()).then(|| (p[3] as f64).to_radians());
                self.takeoff(sitl, rel, yaw)
            }
            MavCmd::MAV_CMD_NAV_LAND => self.set_mode(sitl, FlightMode::Land),
            MavCmd::MAV_CMD_MISSION_START => self.mission_start(sitl, p[0]),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.set_mode(sitl, FlightMode::Rtl),
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let base = p[0] as u8;
                if base & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() == 0 {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                let (main, sub) = (p[1] as u8, p[2] as u8);
                match FlightMode::from_px4(main, sub) {
                    Some(mode) => self.set_mode(sitl, mode),
                    None if (1..=8).contains(&main) => {
                        // PX4 has it (ALTCTL, ACRO, STABILIZED, ...); the
                        // SITL does not fly it yet.
                        self.say(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            format!("Mode {main}.{sub} not supported by the SITL"),
                        );
                        MavResult::MAV_RESULT_UNSUPPORTED
                    }
                    None => MavResult::MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let (id, us) = (p[0], p[1]);
                if !(id.is_finite() && id >= 0.0 && us.is_finite()) {
                    return MavResult::MAV_RESULT_DENIED;
                }
                let id = id as u32;
                if us < 0.0 {
                    self.message_intervals.insert(id, MessageInterval::Disabled);
                } else if us == 0.0 {
                    self.message_intervals.remove(&id);
                } else {
                    self.message_intervals
                        .insert(id, MessageInterval::Every(us as f64 * 1e-6));
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0];
                if !(id.is_finite() && (0.0..=u32::MAX as f32).contains(&id)) {
                    return MavResult::MAV_RESULT_DENIED;
                }
                // Bounded: a flood of requests is not a flood of answers.
                if self.requested.len() < 64 {
                    self.requested.push(id as u32);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// A mode change (DO_SET_MODE, NAV_LAND, NAV_RETURN_TO_LAUNCH).
    pub fn set_mode(&mut self, sitl: &Sitl, mode: FlightMode) -> MavResult {
        let now = sitl.time_s();
        match mode {
            FlightMode::Offboard => {
                if !self.offboard_stream_ok(now) {
                    self.say(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Switching to Offboard is currently not available".into(),
                    );
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                if self.mode != FlightMode::Offboard {
                    self.offboard_anchor_ned_m = sitl.estimate().position_ned_m;
                    self.offboard_yaw_rad = None;
                }
            }
            FlightMode::Takeoff => return self.takeoff(sitl, None, None),
            FlightMode::Mission => {
                if self.mission.is_empty() {
                    self.say(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Switching to Mission is currently not available: no mission".into(),
                    );
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                if self.mode != FlightMode::Mission {
                    if self.exec.finished {
                        self.mission.set_current(0);
                        self.exec.finished = false;
                    }
                    // Resumes the current item from where the vehicle is.
                    self.exec.started = false;
                }
            }
            FlightMode::Rtl => {
                if !self.armed || self.landed {
                    self.say(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Return denied: not flying".into(),
                    );
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                let z = sitl.estimate().position_ned_m.z;
                self.rtl_alt_ned_m = z.min(self.home_ned_m.z - self.p("RTL_RETURN_ALT"));
                self.rtl_phase = RtlPhase::Climb;
                self.capture_hold(sitl);
            }
            FlightMode::Hold | FlightMode::Manual | FlightMode::Posctl | FlightMode::Land => {
                if self.mode != mode {
                    self.capture_hold(sitl);
                }
            }
        }
        if self.mode != mode {
            self.say(
                MavSeverity::MAV_SEVERITY_INFO,
                format!("Mode: {}", mode.name()),
            );
        }
        self.mode = mode;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// Advances the Sitl by `dt_s` of sim time in controller periods,
    /// deciding the set-point before each one. Time that does not fill a
    /// period is kept for the next call, as [`Sitl::step`] does.
    pub fn step(&mut self, sitl: &mut Sitl, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let period = sitl.controller().dt_s();
        self.pending_s += dt_s;
        while self.pending_s + TIME_EPS_S >= period {
            self.update(sitl);
            sitl.step(period);
            self.pending_s -= period;
            if self.armed {
                self.armed_time_s += period;
            }
            self.consumed_mah += self.battery().current_a * period / 3.6;
        }
    }

    /// Detectors, transitions and the set-point for the next period.
    pub fn update(&mut self, sitl: &mut Sitl) {
        if std::mem::take(&mut self.limits_changed) {
            self.apply_limits(sitl);
        }
        let now = sitl.time_s();
        self.prune_offboard(now);
        if fix_fresh(sitl) {
            self.gnss_good_since_s.get_or_insert(now);
        } else {
            self.gnss_good_since_s = None;
        }
        self.land_detector(sitl, now);
        self.auto_disarm(now);
        // A disarmed vehicle's motors are stopped, as PX4's are: no
        // controller runs, so nothing its integrators wound up against the
        // ground can lift the thrust to the weight, and re-arming starts
        // them from zero. Before the first arming the Sitl has no set-point
        // and its motors are off anyway.
        let motors = self.armed || !self.ever_armed;
        if sitl.motors_enabled() != motors {
            sitl.set_motors_enabled(motors);
        }
        if self.mission.take_jump().is_some() {
            // A new mission, a clear or MISSION_SET_CURRENT.
            self.exec.started = false;
            self.exec.finished = false;
            if self.mode == FlightMode::Mission && self.mission.is_empty() {
                self.capture_hold(sitl);
                self.mode = FlightMode::Hold;
                self.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Mission cleared: Hold".into(),
                );
            }
        }
        self.transitions(sitl, now);
        if self.mode == FlightMode::Mission && self.armed {
            self.mission_transitions(sitl, now);
        }
        let sp = self.setpoint(sitl);
        if let Some(sp) = sp {
            sitl.set_setpoint(sp);
        }
    }

    fn transitions(&mut self, sitl: &Sitl, now: f64) {
        let est = sitl.estimate().position_ned_m;
        match self.mode {
            FlightMode::Offboard => {
                let lost = self
                    .offboard_last_s
                    .is_none_or(|t| now - t > self.p("COM_OF_LOSS_T") + TIME_EPS_S);
                if lost {
                    self.capture_hold(sitl);
                    self.mode = FlightMode::Hold;
                    self.say(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Failsafe: offboard control lost, switching to Hold".into(),
                    );
                }
            }
            FlightMode::Takeoff
                if self.armed && (est.z - self.takeoff_ned_m.z).abs() < TAKEOFF_ACCEPT_M =>
            {
                self.hold_ned_m = self.takeoff_ned_m;
                self.mode = FlightMode::Hold;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Takeoff complete: Hold".into(),
                );
            }
            FlightMode::Rtl if self.armed => match self.rtl_phase {
                RtlPhase::Climb if est.z <= self.rtl_alt_ned_m + TAKEOFF_ACCEPT_M => {
                    self.rtl_phase = RtlPhase::Return;
                }
                RtlPhase::Return if (est.xy() - self.home_ned_m.xy()).norm() < RTL_ACCEPT_M => {
                    self.rtl_phase = RtlPhase::Descend;
                    self.hold_ned_m = Vector3::new(self.home_ned_m.x, self.home_ned_m.y, est.z);
                }
                _ => {}
            },
            _ => {}
        }
    }

    /// What the controller should fly now; `None` keeps the motors stopped
    /// (never armed).
    fn setpoint(&mut self, sitl: &Sitl) -> Option<Setpoint> {
        let est = sitl.estimate();
        let idle = Setpoint {
            position_ned_m: None,
            velocity_ned_mps: Some(Vector3::new(0.0, 0.0, self.p("MPC_LAND_SPEED"))),
            yaw_rad: None,
        };
        if !self.armed {
            return self.ever_armed.then_some(idle);
        }
        let climbs = matches!(self.mode, FlightMode::Takeoff | FlightMode::Offboard)
            || (self.mode == FlightMode::Mission
                && matches!(self.exec.phase, MissionPhase::Climb | MissionPhase::Cruise));
        if self.landed && !climbs {
            return Some(idle);
        }
        let hold = Setpoint::position(self.hold_ned_m).with_yaw(self.hold_yaw_rad);
        let descend = |xy: Vector3<f64>, speed: f64| Setpoint {
            // Position on the current estimate's down with a descent
            // feed-forward: xy held, down at the landing speed.
            position_ned_m: Some(Vector3::new(xy.x, xy.y, est.position_ned_m.z)),
            velocity_ned_mps: Some(Vector3::new(0.0, 0.0, speed)),
            yaw_rad: Some(self.hold_yaw_rad),
        };
        let sp = match self.mode {
            FlightMode::Hold | FlightMode::Manual | FlightMode::Posctl => hold,
            FlightMode::Takeoff => {
                Setpoint::position(self.takeoff_ned_m).with_yaw(self.hold_yaw_rad)
            }
            FlightMode::Land => descend(self.hold_ned_m, self.p("MPC_LAND_SPEED")),
            FlightMode::Rtl => match self.rtl_phase {
                RtlPhase::Climb => Setpoint::position(Vector3::new(
                    self.hold_ned_m.x,
                    self.hold_ned_m.y,
                    self.rtl_alt_ned_m,
                ))
                .with_yaw(self.hold_yaw_rad),
                RtlPhase::Return => Setpoint::position(Vector3::new(
                    self.home_ned_m.x,
                    self.home_ned_m.y,
                    self.rtl_alt_ned_m,
                ))
                .with_yaw(self.hold_yaw_rad),
                RtlPhase::Descend => descend(self.hold_ned_m, self.p("MPC_LAND_SPEED")),
            },
            FlightMode::Offboard => self.offboard_control(sitl, hold),
            FlightMode::Mission => match self.exec.phase {
                MissionPhase::Descend => descend(self.exec.target_ned_m, self.p("MPC_LAND_SPEED")),
                MissionPhase::Done => hold,
                _ => Setpoint::position(self.exec.target_ned_m).with_yaw(self.exec.yaw_rad),
            },
        };
        Some(sp)
    }

    fn capture_hold(&mut self, sitl: &Sitl) {
        let est = sitl.estimate();
        self.hold_ned_m = est.position_ned_m;
        self.hold_yaw_rad = est.attitude.euler_angles().2;
    }

    fn say(&mut self, severity: MavSeverity, text: String) {
        self.status_texts.push(StatusText { severity, text });
    }
}

fn fix_fresh(sitl: &Sitl) -> bool {
    sitl.last_fix()
        .is_some_and(|f| sitl.time_s() - f.time_s <= GNSS_FIX_TIMEOUT_S)
}
