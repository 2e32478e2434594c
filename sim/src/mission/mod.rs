//! The vehicle side of the MAVLink mission protocol, as PX4 runs it.
//!
//! [`MissionProtocol`] is pure logic: it is handed each mission message with
//! the peer that sent it, the message's `mission_type` and the sim time, and
//! answers with the messages to send back ([`Outgoing`], addressed to a
//! [`Peer`]); [`MissionProtocol::poll`] runs the timeouts. No sockets, no
//! wall clock, so every transfer is unit-tested message by message.
//!
//! - Upload: MISSION_COUNT -> the vehicle asks for each item in turn with
//!   MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT (or the float
//!   MISSION_ITEM) -> ... -> MISSION_ACK(ACCEPTED). An item that does not
//!   come within [`RETRY_TIMEOUT_S`] of sim time is asked for again, up to
//!   [`MAX_RETRIES`] times (1.5 s in all), then the transfer is cancelled
//!   with MISSION_ACK(OPERATION_CANCELLED). An item out of sequence is
//!   ignored and the expected one asked for again. Each item is validated
//!   on arrival; the first bad one ends the transfer with its error ACK (and
//!   a STATUSTEXT naming the field). The new mission replaces the old one
//!   only when it is complete and valid: any error leaves the old mission in
//!   place. If the final ACK is lost and the peer sends the last item again,
//!   the ACK is repeated.
//! - Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT(seq)
//!   -> MISSION_ITEM_INT (MISSION_REQUEST -> MISSION_ITEM) with the items
//!   exactly as they were uploaded; the peer's MISSION_ACK ends it. The
//!   peer drives the retries, as the protocol wants.
//! - MISSION_CLEAR_ALL clears; MISSION_SET_CURRENT moves the current item
//!   (answered with MISSION_CURRENT).
//!
//! Only `mission_type` MISSION (0) is stored; fence and rally plans are
//! answered MAV_MISSION_UNSUPPORTED. Items may be NAV_WAYPOINT, NAV_TAKEOFF,
//! NAV_LAND and NAV_RETURN_TO_LAUNCH (others: MAV_MISSION_UNSUPPORTED) in
//! the global frames GLOBAL / GLOBAL_RELATIVE_ALT and their `_INT` twins
//! (others: MAV_MISSION_UNSUPPORTED_FRAME; an RTL item, which has no
//! position, may be in any frame). Latitude and longitude are converted to
//! the local NED frame of the scenario with the core geodesy; heights stay
//! as given ([`Altitude`]) because "relative" means relative to home, which
//! is only known at arming. A TAKEOFF or LAND item without a horizontal
//! position (NaN in MISSION_ITEM, `i32::MAX` in MISSION_ITEM_INT) is flown
//! where the vehicle is, as PX4 does.
//!
//! The stored mission and the transfers are [`MissionProtocol`]
//! (`protocol`); what one item must be, and how it is converted to the
//! local frame, is [`validate`] (`item`); the answers they send are built
//! in `reply`.

// MISSION_ITEM, MISSION_REQUEST, MISSION_SET_CURRENT and the `_INT` frames
// are deprecated in MAVLink but still sent by ground stations, and PX4
// still answers them.
#![allow(deprecated)]

mod item;
mod protocol;
mod reply;

use mavlink::dialects::ardupilotmega::{MavMessage, MavMissionResult};

pub use item::{global_item, validate};
pub use protocol::MissionProtocol;

/// `mission_type` of flight plans (MAV_MISSION_TYPE_MISSION).
pub const MISSION_TYPE_MISSION: u8 = 0;
/// `mission_type` of "all plans" (MAV_MISSION_TYPE_ALL), for CLEAR_ALL.
pub const MISSION_TYPE_ALL: u8 = 255;

/// Largest mission accepted (PX4's dataman holds 500 items by default).
pub const MAX_ITEMS: u16 = 500;

/// Sim time without the requested item after which it is asked for again.
pub const RETRY_TIMEOUT_S: f64 = 0.25;
/// Times an item is asked for again before the upload is cancelled.
pub const MAX_RETRIES: u32 = 5;
/// A download with no request from its peer for this long is over.
pub const DOWNLOAD_TIMEOUT_S: f64 = 5.0;

/// Acceptance radius of an item whose param2 is not > 0 [m].
pub const DEFAULT_ACCEPTANCE_M: f64 = 1.0;

/// Who a mission message came from or goes to: the peer's MAVLink ids and
/// the link it spoke on (an index the caller gives meaning to).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer {
    pub system_id: u8,
    pub component_id: u8,
    pub link: usize,
}

/// A message to send, to whom, and the `mission_type` its extension field
/// must carry (the dialect is built without MAVLink 2 extensions, so the
/// link writes that byte itself; 0 needs nothing).
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub to: Peer,
    pub msg: MavMessage,
    pub mission_type: u8,
}

/// The navigation commands the SITL flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavCommand {
    Waypoint,
    Takeoff,
    Land,
    ReturnToLaunch,
}

/// The height of an item, as its frame gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Altitude {
    /// Metres above home (the `RELATIVE_ALT` frames).
    AboveHome(f64),
    /// Metres above mean sea level (GLOBAL frames); the SITL, like its
    /// telemetry, takes the scenario's ellipsoidal heights as MSL.
    Amsl(f64),
}

impl Altitude {
    /// Local NED down [m] of this height, with home at `home_down_m` and
    /// the local frame's origin at `origin_alt_m` AMSL. The Earth's
    /// curvature over a mission (millimetres) is neglected.
    pub fn down_m(self, home_down_m: f64, origin_alt_m: f64) -> f64 {
        match self {
            Altitude::AboveHome(h) => home_down_m - h,
            Altitude::Amsl(a) => origin_alt_m - a,
        }
    }
}

/// One validated mission item, in the terms the autopilot flies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavItem {
    pub seq: u16,
    pub command: NavCommand,
    /// (north, east) in the scenario's local frame [m]; `None`: where the
    /// vehicle is when the item starts.
    pub north_east_m: Option<[f64; 2]>,
    /// `None` for LAND (down to the ground) and RTL (RTL_RETURN_ALT).
    pub altitude: Option<Altitude>,
    /// Horizontal acceptance radius [m]: param2 when > 0, else
    /// [`DEFAULT_ACCEPTANCE_M`].
    pub acceptance_m: f64,
    /// Time to hold once reached [s] (param1 of a waypoint).
    pub hold_s: f64,
    /// Heading [rad] from param4 when finite.
    pub yaw_rad: Option<f64>,
}

/// Why an item was refused, with the MAVLink answer.
#[derive(Debug, Clone, PartialEq)]
pub struct ItemError {
    pub result: MavMissionResult,
    pub text: String,
}
