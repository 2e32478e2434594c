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
//! - "disarmed" after a first arming (and a vehicle armed on the ground
//!   before takeoff) is a descend set-point that drives the collective
//!   thrust to its minimum, below the weight; `Sitl::set_motors_enabled`
//!   now gives a real motor cut, not yet used here;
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

/// The flight modes the SITL implements, with PX4's names in the docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// MANUAL (no sticks here: holds position).
    Manual,
    /// POSCTL (no sticks here: holds position).
    Posctl,
    /// AUTO.LOITER, shown as "Hold".
    Hold,
    /// AUTO.TAKEOFF.
    Takeoff,
    /// AUTO.LAND.
    Land,
    /// AUTO.RTL.
    Rtl,
    /// OFFBOARD.
    Offboard,
    /// AUTO.MISSION.
    Mission,
}

impl FlightMode {
    /// PX4's (main mode, sub mode).
    pub fn px4_main_sub(self) -> (u8, u8) {
        match self {
            FlightMode::Manual => (px4_main::MANUAL, 0),
            FlightMode::Posctl => (px4_main::POSCTL, 0),
            FlightMode::Hold => (px4_main::AUTO, px4_auto::LOITER),
            FlightMode::Takeoff => (px4_main::AUTO, px4_auto::TAKEOFF),
            FlightMode::Land => (px4_main::AUTO, px4_auto::LAND),
            FlightMode::Rtl => (px4_main::AUTO, px4_auto::RTL),
            FlightMode::Offboard => (px4_main::OFFBOARD, 0),
            FlightMode::Mission => (px4_main::AUTO, px4_auto::MISSION),
        }
    }

    /// HEARTBEAT `custom_mode`: PX4's `px4_custom_mode` union, main mode in
    /// byte 2 and sub mode in byte 3.
    pub fn custom_mode(self) -> u32 {
        let (main, sub) = self.px4_main_sub();
        ((main as u32) << 16) | ((sub as u32) << 24)
    }

    /// The mode of a HEARTBEAT `custom_mode`, if the SITL implements it.
    pub fn from_custom_mode(custom_mode: u32) -> Option<Self> {
        Self::from_px4((custom_mode >> 16) as u8, (custom_mode >> 24) as u8)
    }

    /// The mode of PX4's (main, sub), if the SITL implements it.
    pub fn from_px4(main: u8, sub: u8) -> Option<Self> {
        match (main, sub) {
            (px4_main::MANUAL, _) => Some(FlightMode::Manual),
            (px4_main::POSCTL, 0) => Some(FlightMode::Posctl),
            (px4_main::AUTO, px4_auto::LOITER) => Some(FlightMode::Hold),
            (px4_main::AUTO, px4_auto::TAKEOFF) => Some(FlightMode::Takeoff),
            (px4_main::AUTO, px4_auto::LAND) => Some(FlightMode::Land),
            (px4_main::AUTO, px4_auto::RTL) => Some(FlightMode::Rtl),
            (px4_main::AUTO, px4_auto::MISSION) => Some(FlightMode::Mission),
            (px4_main::OFFBOARD, _) => Some(FlightMode::Offboard),
            _ => None,
        }
    }

    /// HEARTBEAT `base_mode` flags of this mode, as PX4's commander sets
    /// them (the armed flag is added by the caller).
    pub fn base_mode(self) -> MavModeFlag {
        let guided = MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | match self {
                FlightMode::Manual => MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
                FlightMode::Posctl => MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | guided,
                _ => MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED | guided,
            }
    }

    /// PX4's user-facing name.
    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Manual => "Manual",
            FlightMode::Posctl => "Position",
            FlightMode::Hold => "Hold",
            FlightMode::Takeoff => "Takeoff",
            FlightMode::Land => "Land",
            FlightMode::Rtl => "Return",
            FlightMode::Offboard => "Offboard",
            FlightMode::Mission => "Mission",
        }
    }
}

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

/// An offboard set-point as SET_POSITION_TARGET_LOCAL_NED gives it, with
/// `type_mask` already applied: an ignored field is `None`. Accelerations
/// are not represented (PX4 ignores them in position/velocity control).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OffboardTarget {
    /// Position per NED axis [m].
    pub position_ned_m: [Option<f64>; 3],
    /// Velocity per NED axis [m/s].
    pub velocity_ned_mps: [Option<f64>; 3],
    /// Heading [rad], from North clockwise.
    pub yaw_rad: Option<f64>,
    /// Heading rate [rad/s], used when `yaw_rad` is ignored.
    pub yaw_rate_radps: Option<f64>,
}

impl OffboardTarget {
    /// Go to `position_ned_m`, velocities and yaw ignored.
    pub fn position(position_ned_m: Vector3<f64>) -> Self {
        Self {
            position_ned_m: [
                Some(position_ned_m.x),
                Some(position_ned_m.y),
                Some(position_ned_m.z),
            ],
            ..Default::default()
        }
    }
}

/// Why PARAM_SET was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("no parameter named {0:?}")]
    Unknown(String),
    #[error("parameter {name} must be {what}, got {value}")]
    OutOfRange {
        name: &'static str,
        what: &'static str,
        value: f32,
    },
}

/// Name and accepted range of a parameter, in table order.
struct ParamSpec {
    name: &'static str,
    min: f32,
    max: f32,
}

const PARAM_SPECS: [ParamSpec; 8] = [
    ParamSpec {
        name: "COM_OF_LOSS_T",
        min: 0.0,
        max: 60.0,
    },
    ParamSpec {
        name: "COM_DISARM_LAND",
        min: 0.0,
        max: 20.0,
    },
    ParamSpec {
        name: "COM_DISARM_PRFLT",
        min: 0.0,
        max: 60.0,
    },
    ParamSpec {
        name: "MPC_TILTMAX_AIR",
        min: 1.0,
        max: 89.0,
    },
    ParamSpec {
        name: "MPC_XY_VEL_MAX",
        min: 0.1,
        max: 50.0,
    },
    ParamSpec {
        name: "MPC_LAND_SPEED",
        min: 0.1,
        max: 5.0,
    },
    ParamSpec {
        name: "MIS_TAKEOFF_ALT",
        min: 1.0,
        max: 500.0,
    },
    ParamSpec {
        name: "RTL_RETURN_ALT",
        min: 0.0,
        max: 500.0,
    },
];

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

    /// Offboard set-points received in the last [`OFFBOARD_RATE_WINDOW_S`].
    pub fn offboard_rate_hz(&self, now_s: f64) -> f64 {
        let n = self
            .offboard_times_s
            .iter()
            .filter(|&&t| t > now_s - OFFBOARD_RATE_WINDOW_S + TIME_EPS_S)
            .count();
        n as f64 / OFFBOARD_RATE_WINDOW_S
    }

    /// Sim time of the last offboard set-point.
    pub fn offboard_last_s(&self) -> Option<f64> {
        self.offboard_last_s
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

    /// The parameter table, in index order (PARAM_VALUE's `param_index`).
    pub fn params(&self) -> &[(&'static str, f32)] {
        &self.params
    }

    /// A parameter's value.
    pub fn param(&self, name: &str) -> Option<f32> {
        self.params.iter().find(|p| p.0 == name).map(|p| p.1)
    }

    fn p(&self, name: &str) -> f64 {
        self.param(name).expect("parameter in the table") as f64
    }

    /// Sets a parameter; returns its index and the value now stored.
    pub fn set_param(&mut self, name: &str, value: f32) -> Result<(usize, f32), ParamError> {
        let idx = self
            .params
            .iter()
            .position(|p| p.0 == name)
            .ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let spec = &PARAM_SPECS[idx];
        if !(value.is_finite() && value >= spec.min && value <= spec.max) {
            return Err(ParamError::OutOfRange {
                name: spec.name,
                what: "finite and within its range",
                value,
            });
        }
        self.params[idx].1 = value;
        if matches!(spec.name, "MPC_TILTMAX_AIR" | "MPC_XY_VEL_MAX") {
            self.limits_changed = true;
        }
        Ok((idx, value))
    }

    /// Hands `MPC_TILTMAX_AIR` and `MPC_XY_VEL_MAX` to the controller. The
    /// parameter ranges lie inside what the controller accepts, so a refusal
    /// is a bug of the tables; it is said, and the parameters go back to
    /// what the controller flies, so they never report a limit not in force.
    fn apply_limits(&mut self, sitl: &mut Sitl) {
        let (tilt, vel) = (self.p("MPC_TILTMAX_AIR"), self.p("MPC_XY_VEL_MAX"));
        if let Err(e) = sitl.controller_mut().set_limits(tilt, vel) {
            let cp = sitl.controller().params();
            let (tilt, vel) = (cp.tilt_max_deg as f32, cp.xy_vel_max_mps as f32);
            for p in &mut self.params {
                match p.0 {
                    "MPC_TILTMAX_AIR" => p.1 = tilt,
                    "MPC_XY_VEL_MAX" => p.1 = vel,
                    _ => {}
                }
            }
            self.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                format!("tilt/speed limits refused by the controller: {e}"),
            );
        }
    }

    /// Records one SET_POSITION_TARGET_LOCAL_NED (in MAV_FRAME_LOCAL_NED)
    /// received at the Sitl's time. It counts towards the stream rate in
    /// any mode and is flown in OFFBOARD.
    pub fn offboard_setpoint(&mut self, sitl: &Sitl, target: OffboardTarget) {
        let now = sitl.time_s();
        self.offboard_times_s.push_back(now);
        self.prune_offboard(now);
        self.offboard_last_s = Some(now);
        if target.yaw_rad.is_some() || target.yaw_rate_radps.is_none() {
            self.offboard_yaw_rad = None;
        }
        self.offboard_target = Some(target);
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

    /// MAV_CMD_MISSION_START, as PX4's commander: denied without a
    /// mission, else AUTO.MISSION from item `first` (when given) and arm.
    fn mission_start(&mut self, sitl: &Sitl, first: f32) -> MavResult {
        let n = self.mission.nav_items().len();
        if n == 0 {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mission start denied! No valid mission".into(),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if first.is_finite() && first >= 0.0 {
            if first as usize >= n {
                return MavResult::MAV_RESULT_DENIED;
            }
            self.mission.set_current(first as u16);
        } else if self.exec.finished {
            self.mission.set_current(0);
        }
        self.exec.finished = false;
        self.exec.started = false;
        let r = self.set_mode(sitl, FlightMode::Mission);
        if r != MavResult::MAV_RESULT_ACCEPTED {
            return r;
        }
        if !self.armed && self.arm(sitl, false) != MavResult::MAV_RESULT_ACCEPTED {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mission start denied".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn arm(&mut self, sitl: &Sitl, force: bool) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.gnss_ok(sitl) {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: no valid GNSS fix yet".into(),
            );
            // PX4's commander answers a refused arming transition so.
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        if !force && self.mode == FlightMode::Offboard && !self.offboard_stream_ok(sitl.time_s()) {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: no offboard set-points".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        let est = sitl.estimate();
        let now = sitl.time_s();
        self.armed = true;
        self.ever_armed = true;
        self.armed_at_s = now;
        self.flown_since_arming = false;
        if self.landed {
            self.home_ned_m = est.position_ned_m;
        }
        // A mission starts (again) from where the vehicle is now.
        self.exec.started = false;
        self.say(MavSeverity::MAV_SEVERITY_INFO, "Armed".into());
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self, _sitl: &Sitl, force: bool) -> MavResult {
        if !self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !self.landed && !force {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Disarming denied: not landed".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.armed = false;
        self.mission_after_disarm();
        self.say(MavSeverity::MAV_SEVERITY_INFO, "Disarmed".into());
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// AUTO.TAKEOFF to `rel_alt_m` above home (MIS_TAKEOFF_ALT when `None`
    /// or below 1 m, as an AMSL altitude under home would be).
    fn takeoff(&mut self, sitl: &Sitl, rel_alt_m: Option<f64>, yaw_rad: Option<f64>) -> MavResult {
        if !self.armed {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Takeoff denied: disarmed".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        let alt = match rel_alt_m {
            Some(a) if a >= 1.0 => a,
            Some(_) => {
                self.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Takeoff altitude below home: using MIS_TAKEOFF_ALT".into(),
                );
                self.p("MIS_TAKEOFF_ALT")
            }
            None => self.p("MIS_TAKEOFF_ALT"),
        };
        let est = sitl.estimate();
        let target_z = (self.home_ned_m.z - alt).min(est.position_ned_m.z);
        self.takeoff_ned_m = Vector3::new(est.position_ned_m.x, est.position_ned_m.y, target_z);
        self.hold_yaw_rad = yaw_rad.unwrap_or_else(|| est.attitude.euler_angles().2);
        self.mode = FlightMode::Takeoff;
        MavResult::MAV_RESULT_ACCEPTED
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

    /// PX4's land detector, with the height above ground a range finder
    /// would give (the Sitl's ground is z = 0): landed after
    /// [`LAND_DETECT_S`] still on the ground, airborne once above
    /// [`AIRBORNE_HEIGHT_M`]. The hysteresis matters: at minimum thrust the
    /// controller's integrators (which the Sitl does not let us reset) can
    /// lift the thrust to about the weight, and the ground contact flickers.
    fn land_detector(&mut self, sitl: &Sitl, now: f64) {
        let s = sitl.state();
        let height = -s.position_ned_m.z;
        let still = s.velocity_ned_mps.norm() < LAND_MAX_SPEED_MPS;
        if height < LAND_HEIGHT_M && still {
            let since = *self.ground_since_s.get_or_insert(now);
            if !self.landed && now - since + TIME_EPS_S >= LAND_DETECT_S {
                self.landed = true;
                self.landed_at_s = now;
                self.say(MavSeverity::MAV_SEVERITY_INFO, "Landing detected".into());
            }
        } else {
            self.ground_since_s = None;
        }
        if self.landed && height > AIRBORNE_HEIGHT_M {
            self.landed = false;
            if self.armed {
                self.flown_since_arming = true;
            }
        }
    }

    fn auto_disarm(&mut self, now: f64) {
        if !(self.armed && self.landed) {
            return;
        }
        let since = self.landed_at_s.max(self.armed_at_s);
        let (limit, why) = if self.flown_since_arming {
            (self.p("COM_DISARM_LAND"), "landed")
        } else {
            (self.p("COM_DISARM_PRFLT"), "no takeoff")
        };
        if limit > 0.0 && now - since + TIME_EPS_S >= limit {
            self.armed = false;
            self.mission_after_disarm();
            self.say(
                MavSeverity::MAV_SEVERITY_INFO,
                format!("Disarmed by auto disarm ({why})"),
            );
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

    /// The offboard target as a controller set-point: an axis with a
    /// position flies to it; an axis with only a velocity tracks the current
    /// estimate with the velocity as feed-forward (so the position term is
    /// zero and the velocity is flown); an axis with neither stays where
    /// OFFBOARD was entered.
    fn offboard_control(&mut self, sitl: &Sitl, fallback: Setpoint) -> Setpoint {
        let Some(t) = self.offboard_target else {
            return fallback;
        };
        let est = sitl.estimate();
        let mut pos = Vector3::zeros();
        let mut vel = Vector3::zeros();
        for k in 0..3 {
            pos[k] = match (t.position_ned_m[k], t.velocity_ned_mps[k]) {
                (Some(p), _) => p,
                (None, Some(_)) => est.position_ned_m[k],
                (None, None) => self.offboard_anchor_ned_m[k],
            };
            vel[k] = t.velocity_ned_mps[k].unwrap_or(0.0);
        }
        let yaw = match (t.yaw_rad, t.yaw_rate_radps) {
            (Some(y), _) => Some(y),
            (None, Some(rate)) => {
                let y = self
                    .offboard_yaw_rad
                    .get_or_insert_with(|| est.attitude.euler_angles().2);
                *y = wrap_pi(*y + rate * sitl.controller().dt_s());
                Some(*y)
            }
            (None, None) => None,
        };
        Setpoint {
            position_ned_m: Some(pos),
            velocity_ned_mps: Some(vel),
            yaw_rad: yaw,
        }
    }

    fn offboard_stream_ok(&self, now: f64) -> bool {
        self.offboard_rate_hz(now) > OFFBOARD_MIN_RATE_HZ
            && self
                .offboard_last_s
                .is_some_and(|t| now - t <= self.p("COM_OF_LOSS_T"))
    }

    fn prune_offboard(&mut self, now: f64) {
        while self
            .offboard_times_s
            .front()
            .is_some_and(|&t| t <= now - OFFBOARD_RATE_WINDOW_S + TIME_EPS_S)
        {
            self.offboard_times_s.pop_front();
        }
    }

    /// After a disarm: a finished mission restarts at item 0, as PX4
    /// resets it once landed and disarmed.
    fn mission_after_disarm(&mut self) {
        if self.exec.finished {
            self.mission.set_current(0);
            self.exec.finished = false;
        }
        self.exec.started = false;
    }

    /// Sets up the current mission item from where the vehicle is.
    fn begin_item(&mut self, sitl: &Sitl, now: f64) {
        let seq = self.mission.current();
        let Some(item) = self.mission.nav_items().get(seq as usize).copied() else {
            self.finish_mission(sitl, None);
            return;
        };
        self.exec.started = true;
        self.exec.item = Some(item);
        self.outgoing
            .push(MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq }));
        let est = sitl.estimate();
        let here = est.position_ned_m;
        let origin_alt = sitl.scenario().plant.origin.alt_m;
        let goal_xy = item
            .north_east_m
            .map(|[n, e]| Vector2::new(n, e))
            .unwrap_or(here.xy());
        let goal_z = item
            .altitude
            .map(|a| a.down_m(self.home_ned_m.z, origin_alt))
            .unwrap_or(here.z);
        let current_yaw = est.attitude.euler_angles().2;
        let leg = goal_xy - here.xy();
        let towards = if leg.norm() > YAW_TO_WAYPOINT_MIN_M {
            leg.y.atan2(leg.x)
        } else {
            current_yaw
        };
        self.exec.yaw_rad = item.yaw_rad.unwrap_or(towards);
        match item.command {
            NavCommand::Takeoff => {
                // Never down in a takeoff.
                let z = goal_z.min(here.z);
                self.exec.goal_ned_m = Vector3::new(goal_xy.x, goal_xy.y, z);
                self.exec.target_ned_m = Vector3::new(here.x, here.y, z);
                self.exec.phase = MissionPhase::Climb;
                self.exec.yaw_rad = item.yaw_rad.unwrap_or(current_yaw);
            }
            NavCommand::Waypoint => {
                self.exec.goal_ned_m = Vector3::new(goal_xy.x, goal_xy.y, goal_z);
                if self.landed {
                    self.exec.target_ned_m = Vector3::new(here.x, here.y, goal_z.min(here.z));
                    self.exec.phase = MissionPhase::Climb;
                } else {
                    self.exec.target_ned_m = self.exec.goal_ned_m;
                    self.exec.phase = MissionPhase::Cruise;
                }
            }
            NavCommand::Land => {
                self.exec.goal_ned_m = Vector3::new(goal_xy.x, goal_xy.y, here.z);
                self.exec.target_ned_m = self.exec.goal_ned_m;
                self.exec.phase = if leg.norm() > item.acceptance_m && !self.landed {
                    MissionPhase::Cruise
                } else {
                    MissionPhase::Descend
                };
            }
            NavCommand::ReturnToLaunch => {
                self.item_reached(sitl, now, item);
                self.finish_mission(sitl, Some(item));
                if self.set_mode(sitl, FlightMode::Rtl) != MavResult::MAV_RESULT_ACCEPTED {
                    self.capture_hold(sitl);
                    self.mode = FlightMode::Hold;
                }
            }
        }
    }

    /// AUTO.MISSION's progress through the current item.
    fn mission_transitions(&mut self, sitl: &Sitl, now: f64) {
        if self.exec.finished {
            return;
        }
        if !self.exec.started {
            self.begin_item(sitl, now);
            if self.mode != FlightMode::Mission || self.exec.finished {
                return;
            }
        }
        let Some(item) = self.exec.item else {
            return;
        };
        let est = sitl.estimate().position_ned_m;
        let target = self.exec.target_ned_m;
        match self.exec.phase {
            MissionPhase::Climb if (est.z - target.z).abs() < TAKEOFF_ACCEPT_M => {
                let goal = self.exec.goal_ned_m;
                let far = (goal.xy() - est.xy()).norm() > item.acceptance_m;
                if item.command == NavCommand::Takeoff && !far {
                    self.exec.target_ned_m = Vector3::new(est.x, est.y, target.z);
                    self.item_reached(sitl, now, item);
                } else {
                    self.exec.target_ned_m = goal;
                    self.exec.phase = MissionPhase::Cruise;
                    if item.yaw_rad.is_none() {
                        let leg = goal.xy() - est.xy();
                        if leg.norm() > YAW_TO_WAYPOINT_MIN_M {
                            self.exec.yaw_rad = leg.y.atan2(leg.x);
                        }
                    }
                }
            }
            MissionPhase::Cruise => {
                let horizontal = (target.xy() - est.xy()).norm();
                let vertical = (target.z - est.z).abs();
                if horizontal < item.acceptance_m && vertical < MISSION_ALT_ACCEPT_M {
                    if item.command == NavCommand::Land {
                        self.exec.phase = MissionPhase::Descend;
                    } else {
                        self.item_reached(sitl, now, item);
                    }
                }
            }
            MissionPhase::Descend if self.landed => self.item_reached(sitl, now, item),
            MissionPhase::Holding { until_s } if now + TIME_EPS_S >= until_s => {
                self.advance_mission(sitl, now, item);
            }
            _ => {}
        }
    }

    fn item_reached(&mut self, sitl: &Sitl, now: f64, item: NavItem) {
        self.outgoing.push(MavMessage::MISSION_ITEM_REACHED(
            MISSION_ITEM_REACHED_DATA { seq: item.seq },
        ));
        if item.command == NavCommand::ReturnToLaunch {
            return;
        }
        if item.hold_s > 0.0 {
            self.exec.phase = MissionPhase::Holding {
                until_s: now + item.hold_s,
            };
        } else {
            self.advance_mission(sitl, now, item);
        }
    }

    fn advance_mission(&mut self, sitl: &Sitl, now: f64, item: NavItem) {
        let next = item.seq as usize + 1;
        if next < self.mission.nav_items().len() {
            self.mission.set_current(next as u16);
            self.begin_item(sitl, now);
        } else {
            self.finish_mission(sitl, Some(item));
        }
    }

    /// The mission is over: landed after LAND it stays (and disarms); else
    /// Hold where it is, as PX4 loiters at the last waypoint.
    fn finish_mission(&mut self, sitl: &Sitl, last: Option<NavItem>) {
        self.exec.finished = true;
        self.exec.started = true;
        match last.map(|i| i.command) {
            Some(NavCommand::Land) => {
                self.exec.phase = MissionPhase::Done;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Mission finished, landed".into(),
                );
            }
            Some(NavCommand::ReturnToLaunch) => {
                self.exec.phase = MissionPhase::Done;
            }
            _ => {
                self.exec.phase = MissionPhase::Done;
                if self.landed {
                    self.capture_hold(sitl);
                } else {
                    self.hold_ned_m = self.exec.target_ned_m;
                    self.hold_yaw_rad = self.exec.yaw_rad;
                }
                self.mode = FlightMode::Hold;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Mission finished, loitering: Hold".into(),
                );
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    fn calm() -> Scenario {
        let mut s = Scenario::default();
        s.wind.mean_m_s = 0.0;
        s.wind.gust_m_s = 0.0;
        s
    }

    fn run_until(
        ap: &mut Autopilot,
        sitl: &mut Sitl,
        max_s: f64,
        mut done: impl FnMut(&Autopilot, &Sitl) -> bool,
    ) -> Option<f64> {
        let end = sitl.time_s() + max_s;
        while sitl.time_s() < end {
            ap.step(sitl, 0.02);
            if done(ap, sitl) {
                return Some(sitl.time_s());
            }
        }
        None
    }

    fn armed_in_air(alt: f64) -> (Autopilot, Sitl) {
        let mut sitl = Sitl::new(&calm()).unwrap();
        let mut ap = Autopilot::new(&sitl);
        ap.step(&mut sitl, GNSS_CHECKS_S);
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        ap.set_param("MIS_TAKEOFF_ALT", alt as f32).unwrap();
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_NAV_TAKEOFF, nan_alt()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        run_until(&mut ap, &mut sitl, 30.0, |ap, _| {
            ap.mode() == FlightMode::Hold
        })
        .expect("takeoff completes");
        (ap, sitl)
    }

    fn arm() -> [f32; 7] {
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    }

    fn nan_alt() -> [f32; 7] {
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN]
    }

    fn offboard_mode() -> [f32; 7] {
        let base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        [base, px4_main::OFFBOARD as f32, 0.0, 0.0, 0.0, 0.0, 0.0]
    }

    #[test]
    fn custom_mode_encoding_is_px4s() {
        // Values seen in PX4 SITL heartbeats.
        assert_eq!(FlightMode::Hold.custom_mode(), 0x0304_0000);
        assert_eq!(FlightMode::Offboard.custom_mode(), 0x0006_0000);
        assert_eq!(FlightMode::Takeoff.custom_mode(), 0x0204_0000);
        for m in [
            FlightMode::Manual,
            FlightMode::Posctl,
            FlightMode::Hold,
            FlightMode::Takeoff,
            FlightMode::Land,
            FlightMode::Rtl,
            FlightMode::Offboard,
        ] {
            assert_eq!(FlightMode::from_custom_mode(m.custom_mode()), Some(m));
        }
    }

    #[test]
    fn arming_is_refused_until_the_gnss_checks_pass_then_accepted() {
        let mut sitl = Sitl::new(&calm()).unwrap();
        let mut ap = Autopilot::new(&sitl);
        ap.step(&mut sitl, 1.0);
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm()),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert!(!ap.is_armed());
        assert!(ap
            .drain_status_texts()
            .iter()
            .any(|s| s.text.contains("GNSS")));
        ap.step(&mut sitl, GNSS_CHECKS_S);
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(ap.is_armed());
        assert!(ap
            .base_mode()
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        // Armed on the ground, the vehicle stays there.
        ap.step(&mut sitl, 2.0);
        assert!(sitl.state().on_ground && ap.is_landed());
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, [0.0; 7]),
            MavResult::MAV_RESULT_UNSUPPORTED
        );
    }

    #[test]
    fn takeoff_reaches_altitude_then_holds_and_disarm_in_air_is_refused() {
        let (mut ap, mut sitl) = armed_in_air(10.0);
        let home = ap.home_ned_m();
        ap.step(&mut sitl, 5.0);
        let est = sitl.estimate().position_ned_m;
        assert!(
            (home.z - est.z - 10.0).abs() < 0.3,
            "alt {}",
            home.z - est.z
        );
        assert!((est.xy() - home.xy()).norm() < 0.5);
        assert_eq!(ap.landed_state(), MavLandedState::MAV_LANDED_STATE_IN_AIR);
        let disarm = [0.0; 7];
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert!(ap.is_armed());
    }

    #[test]
    fn offboard_is_refused_without_a_stream_and_accepted_with_one() {
        let (mut ap, mut sitl) = armed_in_air(10.0);
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, offboard_mode()),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        let target = Vector3::new(sitl.estimate().position_ned_m.x + 10.0, 0.0, -10.0);
        // 2 Hz is not above 2 Hz.
        for _ in 0..4 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
            ap.step(&mut sitl, 0.5);
        }
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, offboard_mode()),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        for _ in 0..20 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
            ap.step(&mut sitl, 0.1);
        }
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, offboard_mode()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(ap.mode(), FlightMode::Offboard);
        for _ in 0..150 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
            ap.step(&mut sitl, 0.1);
        }
        let err = (sitl.estimate().position_ned_m - target).norm();
        assert!(err < 0.5, "offboard position error {err}");
    }

    /// Flies a 30 m offboard jump north from a 10 m hover with the tilt
    /// and speed parameters set first; (peak tilt [deg], peak horizontal
    /// speed [m/s]) of the true vehicle, and what the controller flies with.
    fn jump_with_limits(tilt_deg: Option<f32>, vel_mps: Option<f32>) -> (f64, f64, f64, f64) {
        let (mut ap, mut sitl) = armed_in_air(10.0);
        if let Some(t) = tilt_deg {
            ap.set_param("MPC_TILTMAX_AIR", t).unwrap();
        }
        if let Some(v) = vel_mps {
            ap.set_param("MPC_XY_VEL_MAX", v).unwrap();
        }
        let start = sitl.estimate().position_ned_m;
        let target = start + Vector3::new(30.0, 0.0, 0.0);
        for _ in 0..20 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(start));
            ap.step(&mut sitl, 0.05);
        }
        assert_eq!(
            ap.set_mode(&sitl, FlightMode::Offboard),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let (mut tilt, mut speed) = (0.0f64, 0.0f64);
        for _ in 0..400 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(target));
            ap.step(&mut sitl, 0.05);
            let s = sitl.state();
            let z = s.attitude * Vector3::z();
            tilt = tilt.max(z.z.clamp(-1.0, 1.0).acos().to_degrees());
            speed = speed.max(s.velocity_ned_mps.xy().norm());
        }
        let cp = sitl.controller().params();
        (tilt, speed, cp.tilt_max_deg, cp.xy_vel_max_mps)
    }

    #[test]
    fn tilt_and_speed_parameters_reach_the_controller() {
        let (tilt, speed, c_tilt, c_vel) = jump_with_limits(None, None);
        assert_eq!((c_tilt, c_vel), (35.0, 12.0));
        assert!(tilt > 30.0, "default: peak tilt {tilt:.2} deg");
        let (tilt, speed_15, c_tilt, _) = jump_with_limits(Some(15.0), None);
        assert_eq!(c_tilt, 15.0);
        assert!(tilt <= 15.5, "MPC_TILTMAX_AIR 15: peak tilt {tilt:.2} deg");
        let (_, slow, _, c_vel) = jump_with_limits(None, Some(3.0));
        assert_eq!(c_vel, 3.0);
        assert!(
            slow <= 3.3 && slow < speed,
            "MPC_XY_VEL_MAX 3: peak speed {slow:.2} m/s (default {speed:.2}, tilt 15: {speed_15:.2})"
        );
    }

    #[test]
    fn losing_the_stream_falls_back_to_hold_after_com_of_loss_t_not_before() {
        let (mut ap, mut sitl) = armed_in_air(10.0);
        let here = sitl.estimate().position_ned_m;
        for _ in 0..20 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(here));
            ap.step(&mut sitl, 0.05);
        }
        assert_eq!(
            ap.set_mode(&sitl, FlightMode::Offboard),
            MavResult::MAV_RESULT_ACCEPTED
        );
        ap.drain_status_texts();
        // A velocity set-point: the vehicle moves while the stream lasts.
        let v = OffboardTarget {
            velocity_ned_mps: [Some(2.0), Some(0.0), Some(0.0)],
            ..Default::default()
        };
        for _ in 0..20 {
            ap.offboard_setpoint(&sitl, v);
            ap.step(&mut sitl, 0.05);
        }
        let last = ap.offboard_last_s().unwrap();
        let wait = 0.97 - (sitl.time_s() - last);
        ap.step(&mut sitl, wait);
        assert_eq!(
            ap.mode(),
            FlightMode::Offboard,
            "too early at {}",
            sitl.time_s() - last
        );
        let t = run_until(&mut ap, &mut sitl, 1.0, |ap, _| {
            ap.mode() == FlightMode::Hold
        })
        .expect("falls back to Hold");
        let after = t - last;
        assert!((1.0..1.03).contains(&after), "Hold after {after} s");
        let texts = ap.drain_status_texts();
        assert!(
            texts
                .iter()
                .any(|s| s.text.contains("offboard control lost")),
            "{texts:?}"
        );
        // Hold keeps the position where it was entered.
        let held = ap.hold_ned_m();
        ap.step(&mut sitl, 8.0);
        let drift = (sitl.estimate().position_ned_m - held).norm();
        assert!(drift < 1.0, "drift from hold {drift}");
    }

    #[test]
    fn land_lands_and_auto_disarms() {
        let (mut ap, mut sitl) = armed_in_air(5.0);
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        run_until(&mut ap, &mut sitl, 5.0, |ap, _| {
            ap.landed_state() == MavLandedState::MAV_LANDED_STATE_LANDING
        })
        .expect("landing state");
        let landed = run_until(&mut ap, &mut sitl, 30.0, |ap, _| ap.is_landed()).expect("lands");
        assert!(ap.is_armed(), "not disarmed before COM_DISARM_LAND");
        let disarmed =
            run_until(&mut ap, &mut sitl, 5.0, |ap, _| !ap.is_armed()).expect("auto-disarm");
        assert!(
            (disarmed - landed - 2.0).abs() < 0.05,
            "{}",
            disarmed - landed
        );
        ap.step(&mut sitl, 3.0);
        assert!(sitl.state().on_ground);
    }

    #[test]
    fn rtl_climbs_flies_home_and_lands() {
        let (mut ap, mut sitl) = armed_in_air(5.0);
        ap.set_param("RTL_RETURN_ALT", 15.0).unwrap();
        let home = ap.home_ned_m();
        let away = Vector3::new(home.x + 20.0, home.y + 10.0, home.z - 5.0);
        for _ in 0..10 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(away));
            ap.step(&mut sitl, 0.05);
        }
        assert_eq!(
            ap.set_mode(&sitl, FlightMode::Offboard),
            MavResult::MAV_RESULT_ACCEPTED
        );
        for _ in 0..200 {
            ap.offboard_setpoint(&sitl, OffboardTarget::position(away));
            ap.step(&mut sitl, 0.05);
        }
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let mut top = f64::MAX;
        run_until(&mut ap, &mut sitl, 60.0, |ap, s| {
            top = top.min(s.estimate().position_ned_m.z);
            !ap.is_armed()
        })
        .expect("RTL ends disarmed");
        assert!(
            (home.z - top - 15.0).abs() < 0.7,
            "rtl alt {}",
            home.z - top
        );
        let est = sitl.estimate().position_ned_m;
        assert!((est.xy() - home.xy()).norm() < 1.5);
    }

    mod mission_flight {
        use super::*;
        use crate::mission::Peer;
        use mavlink::dialects::ardupilotmega::{MavMissionResult, MISSION_COUNT_DATA};

        const GCS: Peer = Peer {
            system_id: 255,
            component_id: 190,
            link: 0,
        };

        fn item(sitl: &Sitl, seq: u16, command: MavCmd, ne: [f64; 2], alt: f32) -> MavMessage {
            let frame = sitl.scenario().local_frame();
            MavMessage::MISSION_ITEM_INT(crate::mission::global_item(&frame, seq, command, ne, alt))
        }

        fn upload(ap: &mut Autopilot, sitl: &Sitl, items: &[MavMessage]) -> MavMissionResult {
            let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: items.len() as u16,
                ..Default::default()
            });
            ap.mission_message(sitl, GCS, &count, 0);
            let mut last = Vec::new();
            for it in items {
                last = ap.mission_message(sitl, GCS, it, 0);
            }
            last.iter()
                .find_map(|o| match &o.msg {
                    MavMessage::MISSION_ACK(a) => Some(a.mavtype),
                    _ => None,
                })
                .expect("ACK after the last item")
        }

        fn reached(ap: &mut Autopilot, seen: &mut Vec<u16>) {
            for m in ap.drain_messages() {
                if let MavMessage::MISSION_ITEM_REACHED(r) = m {
                    seen.push(r.seq);
                }
            }
        }

        #[test]
        fn mission_mode_is_refused_without_a_mission() {
            let mut sitl = Sitl::new(&calm()).unwrap();
            let mut ap = Autopilot::new(&sitl);
            ap.step(&mut sitl, GNSS_CHECKS_S);
            let mission_mode = [
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                px4_main::AUTO as f32,
                px4_auto::MISSION as f32,
                0.0,
                0.0,
                0.0,
                0.0,
            ];
            assert_eq!(
                ap.command(&sitl, MavCmd::MAV_CMD_DO_SET_MODE, mission_mode),
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            );
            assert_eq!(
                ap.command(&sitl, MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
                MavResult::MAV_RESULT_DENIED
            );
            assert_eq!(ap.mode(), FlightMode::Hold);
            assert!(!ap.is_armed());
            assert_eq!(FlightMode::Mission.custom_mode(), 0x0404_0000);
            assert_eq!(
                FlightMode::from_custom_mode(0x0404_0000),
                Some(FlightMode::Mission)
            );
        }

        #[test]
        fn mission_start_flies_takeoff_waypoints_and_land_then_disarms() {
            let mut sitl = Sitl::new(&calm()).unwrap();
            let mut ap = Autopilot::new(&sitl);
            let start = sitl.estimate().position_ned_m;
            let (n0, e0) = (start.x, start.y);
            let items = [
                item(&sitl, 0, MavCmd::MAV_CMD_NAV_TAKEOFF, [n0, e0], 10.0),
                item(
                    &sitl,
                    1,
                    MavCmd::MAV_CMD_NAV_WAYPOINT,
                    [n0 + 20.0, e0],
                    10.0,
                ),
                item(
                    &sitl,
                    2,
                    MavCmd::MAV_CMD_NAV_WAYPOINT,
                    [n0 + 20.0, e0 + 10.0],
                    10.0,
                ),
                item(
                    &sitl,
                    3,
                    MavCmd::MAV_CMD_NAV_LAND,
                    [n0 + 20.0, e0 + 10.0],
                    0.0,
                ),
            ];
            assert_eq!(
                upload(&mut ap, &sitl, &items),
                MavMissionResult::MAV_MISSION_ACCEPTED
            );
            ap.step(&mut sitl, GNSS_CHECKS_S);
            assert_eq!(
                ap.command(&sitl, MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
                MavResult::MAV_RESULT_ACCEPTED
            );
            assert!(ap.is_armed(), "MISSION_START arms");
            assert_eq!(ap.mode(), FlightMode::Mission);
            let home = ap.home_ned_m();
            let mut seen = Vec::new();
            let mut top = f64::MAX;
            let t0 = sitl.time_s();
            let mut touchdown = None;
            let end = run_until(&mut ap, &mut sitl, 120.0, |ap, s| {
                top = top.min(s.estimate().position_ned_m.z);
                if ap.is_landed() && top < home.z - 5.0 {
                    touchdown.get_or_insert(s.estimate().position_ned_m);
                }
                !ap.is_armed()
            })
            .expect("the mission ends disarmed");
            eprintln!("mission flown in {:.1} s of sim", end - t0);
            reached(&mut ap, &mut seen);
            assert_eq!(seen, [0, 1, 2, 3]);
            assert!(ap.is_landed(), "disarmed after landing");
            ap.step(&mut sitl, 3.0);
            assert!(!ap.is_armed() && sitl.state().on_ground);
            // On the estimate, as PX4 flies; the GNSS error moves the truth.
            let p = touchdown.expect("touchdown");
            let miss = (p.xy() - Vector2::new(n0 + 20.0, e0 + 10.0)).norm();
            assert!(miss < 1.0, "landed {miss} m from the LAND item");
            assert!(
                (home.z - top - 10.0).abs() < 1.0,
                "flew at {}",
                home.z - top
            );
            assert_eq!(ap.mission_current(), 0, "reset after landing");
        }

        #[test]
        fn a_mission_without_land_ends_in_hold_at_the_last_waypoint() {
            let (mut ap, mut sitl) = armed_in_air(5.0);
            let p = sitl.estimate().position_ned_m;
            let goal = [p.x + 10.0, p.y - 5.0];
            let items = [item(&sitl, 0, MavCmd::MAV_CMD_NAV_WAYPOINT, goal, 8.0)];
            assert_eq!(
                upload(&mut ap, &sitl, &items),
                MavMissionResult::MAV_MISSION_ACCEPTED
            );
            assert_eq!(
                ap.set_mode(&sitl, FlightMode::Mission),
                MavResult::MAV_RESULT_ACCEPTED
            );
            let mut seen = Vec::new();
            run_until(&mut ap, &mut sitl, 40.0, |ap, _| {
                ap.mode() == FlightMode::Hold
            })
            .expect("Hold at the end");
            reached(&mut ap, &mut seen);
            assert_eq!(seen, [0]);
            ap.step(&mut sitl, 5.0);
            let est = sitl.estimate().position_ned_m;
            assert!((est.xy() - Vector2::new(goal[0], goal[1])).norm() < 1.0);
            assert!((ap.home_ned_m().z - est.z - 8.0).abs() < 0.5);
            assert!(ap.is_armed());
        }
    }

    #[test]
    fn params_and_message_intervals() {
        let sitl = Sitl::new(&calm()).unwrap();
        let mut ap = Autopilot::new(&sitl);
        assert_eq!(ap.param("COM_OF_LOSS_T"), Some(1.0));
        assert_eq!(ap.params().len(), PARAM_SPECS.len());
        assert!(matches!(
            ap.set_param("NOPE", 1.0),
            Err(ParamError::Unknown(_))
        ));
        assert!(ap.set_param("COM_OF_LOSS_T", -1.0).is_err());
        assert_eq!(ap.set_param("COM_OF_LOSS_T", 2.0), Ok((0, 2.0)));
        ap.set_param("MPC_TILTMAX_AIR", 20.0).unwrap();
        assert!(ap.drain_status_texts().is_empty());
        let p = [32.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let Some(MessageInterval::Every(dt)) = ap.message_interval(32) else {
            panic!("interval not stored");
        };
        assert!((dt - 0.1).abs() < 1e-9);
        let p = [32.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        ap.command(&sitl, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p);
        assert_eq!(ap.message_interval(32), Some(MessageInterval::Disabled));
        // REQUEST_MESSAGE: queued once each, bounded under a flood; a bad
        // id is denied.
        let home = [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        for _ in 0..1000 {
            assert_eq!(
                ap.command(&sitl, MavCmd::MAV_CMD_REQUEST_MESSAGE, home),
                MavResult::MAV_RESULT_ACCEPTED
            );
        }
        let queued = ap.drain_requested();
        assert_eq!((queued.len(), queued[0]), (64, 242));
        assert!(ap.drain_requested().is_empty());
        let nan = [f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(
            ap.command(&sitl, MavCmd::MAV_CMD_REQUEST_MESSAGE, nan),
            MavResult::MAV_RESULT_DENIED
        );
    }
}
