//! What can go wrong on the link, each case naming what is wrong: a config
//! field, a command and its result, a mission protocol step.

use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavCmd, MavMissionResult, MavResult};
use thiserror::Error;

use super::mode::AutopilotKind;

/// Errors of [`super::Link`] and [`super::LinkConfig`].
#[derive(Debug, Error)]
pub enum LinkError {
    /// A config field is invalid; `field` is its dotted name
    /// (`mavlink.url`, ...).
    #[error("invalid {field}: {problem}")]
    Config {
        field: &'static str,
        problem: String,
    },
    /// The transport could not be opened.
    #[error("cannot open the MAVLink link {url:?}: {source}")]
    Open {
        url: String,
        #[source]
        source: std::io::Error,
    },
    /// Writing a message failed.
    #[error("cannot send {what} on the MAVLink link: {source}")]
    Send {
        what: &'static str,
        #[source]
        source: mavlink::error::MessageWriteError,
    },
    /// A `udpin` link has not heard anyone yet, so it has nowhere to send.
    #[error("cannot send {what}: no peer has spoken to this udpin link yet")]
    NoPeer { what: &'static str },
    /// No autopilot HEARTBEAT yet: the target or its kind is unknown.
    #[error("no autopilot HEARTBEAT heard yet ({need})")]
    NotConnected { need: &'static str },
    /// No fresh autopilot HEARTBEAT within the wait.
    #[error("no autopilot HEARTBEAT within {waited:?}")]
    NoHeartbeat { waited: Duration },
    /// A COMMAND_LONG got no final COMMAND_ACK after every attempt.
    #[error("no COMMAND_ACK for {cmd:?} after {attempts} attempts")]
    NoAck { cmd: MavCmd, attempts: u32 },
    /// The autopilot answered, but not MAV_RESULT_ACCEPTED.
    #[error("{what} refused by the autopilot: {result:?}")]
    Denied { what: String, result: MavResult },
    /// The flight mode has no number on this autopilot.
    #[error("flight mode {mode} does not exist on {kind:?}")]
    ModeUnsupported { mode: String, kind: AutopilotKind },
    /// An argument the link cannot put on the wire.
    #[error("invalid {name}: {problem}")]
    InvalidArgument { name: &'static str, problem: String },
    /// A takeoff to a height above home needs home's altitude (PX4 takes
    /// an AMSL altitude).
    #[error("home altitude unknown: no HOME_POSITION or GLOBAL_POSITION_INT yet")]
    NoHome,
    /// A mission protocol step timed out after every retry.
    #[error("mission {op}: no answer while {waiting_for}, after {attempts} attempts")]
    MissionTimeout {
        op: &'static str,
        waiting_for: String,
        attempts: u32,
    },
    /// The vehicle ended a transfer with an error MISSION_ACK.
    #[error("mission {op} rejected by the autopilot: {result:?}")]
    MissionRejected {
        op: &'static str,
        result: MavMissionResult,
    },
    /// The vehicle broke the protocol (asked for an item we do not have...).
    #[error("mission {op}: {problem}")]
    MissionProtocol { op: &'static str, problem: String },
    /// The receive thread is gone.
    #[error("the MAVLink link is closed")]
    Closed,
}
