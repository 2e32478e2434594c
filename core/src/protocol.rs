//! The wire protocol: every Zenoh key expression and payload type, defined
//! once, so the agent, the SITL, the ground station and the tests cannot
//! disagree on a topic name or a field.
//!
//! Conventions (docs/design.md): payloads are JSON with a `v` version field,
//! except image frames, which are raw bytes with a [`FrameMeta`] (JSON) in
//! the Zenoh attachment. Every payload carries the time it refers to
//! (`time_s`: the vehicle's boot time, or sim time in the SITL), never the
//! time it was sent. A payload with another `v` than this build's is refused
//! by [`decode`] with both versions named, not half-read.
//!
//! docs/protocol.md lists the keys and fields for people.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::correction::MapCorrection;
use crate::mission::Mission;

/// First chunk of every key.
pub const ROOT: &str = "rowpilot";
/// Every simulated vehicle's ground truth ([`VehicleId::truth_key`]).
pub const SIM_TRUTH_ALL: &str = "rowpilot/sim/truth/*";
/// Every vehicle's liveliness token, for discovery.
pub const ALIVE_ALL: &str = "rowpilot/*/alive";

/// Why a key or a payload was refused.
#[derive(Debug, Error)]
pub enum ProtocolError {
    #[error("vehicle id {id:?}: {what}")]
    BadVehicleId { id: String, what: &'static str },
    #[error("{kind} payload is not valid JSON for this version: {source}")]
    Json {
        kind: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("{kind} payload has version v={got}, this build speaks v={want}")]
    Version {
        kind: &'static str,
        got: u64,
        want: u32,
    },
    #[error("{kind} payload has no `v` version field")]
    NoVersion { kind: &'static str },
}

/// A vehicle's id as it appears in keys: one non-empty chunk of letters,
/// digits, `-` and `_`, so it can never be a wildcard or span chunks.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(try_from = "String", into = "String")]
pub struct VehicleId(String);

impl VehicleId {
    pub fn new(id: impl Into<String>) -> Result<Self, ProtocolError> {
        let id = id.into();
        let what = if id.is_empty() {
            Some("must not be empty")
        } else if id.len() > 64 {
            Some("must be at most 64 characters")
        } else if !id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            Some("may hold only letters, digits, '-' and '_'")
        } else if id == "sim" {
            Some("\"sim\" is reserved for the SITL's truth")
        } else {
            None
        };
        match what {
            Some(what) => Err(ProtocolError::BadVehicleId { id, what }),
            None => Ok(Self(id)),
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The key of `topic` for this vehicle.
    pub fn key(&self, topic: Topic) -> String {
        format!("{ROOT}/{}/{}", self.0, topic.chunk())
    }

    /// The key of the SITL's ground truth for this vehicle: not one of the
    /// vehicle's topics (no vehicle can see its truth), but one per
    /// vehicle, so that a fleet of SITLs on one bus is scored vehicle by
    /// vehicle.
    pub fn truth_key(&self) -> String {
        format!("{ROOT}/sim/truth/{}", self.0)
    }
}

impl TryFrom<String> for VehicleId {
    type Error = ProtocolError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        Self::new(s)
    }
}

impl From<VehicleId> for String {
    fn from(v: VehicleId) -> Self {
        v.0
    }
}

impl std::fmt::Display for VehicleId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A vehicle's topics: `rowpilot/<vehicle>/<topic>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// Raw camera frames into the agent (from the SITL or a camera bridge).
    Camera,
    /// Overlay frames out of the agent: downscaled JPEG, detection attached.
    Frame,
    Telemetry,
    Detection,
    Proposal,
    Decision,
    Mission,
    Command,
    Progress,
    Event,
    /// The liveliness token.
    Alive,
}

impl Topic {
    pub const ALL: [Topic; 11] = [
        Topic::Camera,
        Topic::Frame,
        Topic::Telemetry,
        Topic::Detection,
        Topic::Proposal,
        Topic::Decision,
        Topic::Mission,
        Topic::Command,
        Topic::Progress,
        Topic::Event,
        Topic::Alive,
    ];

    pub fn chunk(self) -> &'static str {
        match self {
            Topic::Camera => "camera",
            Topic::Frame => "frame",
            Topic::Telemetry => "telemetry",
            Topic::Detection => "detection",
            Topic::Proposal => "proposal",
            Topic::Decision => "decision",
            Topic::Mission => "mission",
            Topic::Command => "command",
            Topic::Progress => "progress",
            Topic::Event => "event",
            Topic::Alive => "alive",
        }
    }

    /// The key expression matching this topic of every vehicle.
    pub fn all_vehicles(self) -> String {
        format!("{ROOT}/*/{}", self.chunk())
    }

    /// (vehicle, topic) of a concrete key, `None` when it is not one of ours.
    pub fn parse_key(key: &str) -> Option<(VehicleId, Topic)> {
        let mut parts = key.split('/');
        let (root, vehicle, chunk) = (parts.next()?, parts.next()?, parts.next()?);
        if root != ROOT || parts.next().is_some() {
            return None;
        }
        let topic = Topic::ALL.into_iter().find(|t| t.chunk() == chunk)?;
        Some((VehicleId::new(vehicle).ok()?, topic))
    }
}

/// A JSON payload type of the protocol.
pub trait Payload: Serialize + DeserializeOwned {
    /// Name used in errors.
    const KIND: &'static str;
    /// The `v` this build writes and accepts.
    const VERSION: u32;
}

/// The JSON bytes of `p`.
pub fn encode<P: Payload>(p: &P) -> Vec<u8> {
    // Serialising plain structs of numbers and strings cannot fail.
    serde_json::to_vec(p).expect("protocol payloads serialise")
}

/// `bytes` as a `P`, refused with a named reason when it is not one of
/// this version.
pub fn decode<P: Payload>(bytes: &[u8]) -> Result<P, ProtocolError> {
    let json = |source| ProtocolError::Json {
        kind: P::KIND,
        source,
    };
    let value: serde_json::Value = serde_json::from_slice(bytes).map_err(json)?;
    match value.get("v").and_then(|v| v.as_u64()) {
        None => return Err(ProtocolError::NoVersion { kind: P::KIND }),
        Some(v) if v != P::VERSION as u64 => {
            return Err(ProtocolError::Version {
                kind: P::KIND,
                got: v,
                want: P::VERSION,
            })
        }
        Some(_) => {}
    }
    serde_json::from_value(value).map_err(json)
}

macro_rules! payload {
    ($t:ty, $kind:literal, $v:expr) => {
        impl Payload for $t {
            const KIND: &'static str = $kind;
            const VERSION: u32 = $v;
        }
    };
}

/// Pixel layout of a frame's bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelFormat {
    /// One byte per pixel, rows top to bottom, no padding.
    Gray8,
    /// Three bytes per pixel (R, G, B), rows top to bottom, no padding.
    Rgb8,
    /// A JPEG file.
    Jpeg,
}

impl PixelFormat {
    /// Bytes a raw frame of this size must have; `None` for compressed.
    pub fn raw_len(self, width: u32, height: u32) -> Option<usize> {
        let px = width as usize * height as usize;
        match self {
            PixelFormat::Gray8 => Some(px),
            PixelFormat::Rgb8 => Some(px * 3),
            PixelFormat::Jpeg => None,
        }
    }
}

/// The attachment of a camera frame on `camera` (no pose: the agent takes
/// the attitude from the autopilot, as on a real vehicle).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    pub v: u32,
    /// Exposure time: vehicle boot time or sim time, seconds.
    pub time_s: f64,
    /// Frame counter of the source.
    pub seq: u64,
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
}
payload!(FrameMeta, "frame metadata", 1);

impl FrameMeta {
    /// Checks that `bytes` can be this frame, naming what is wrong.
    pub fn check(&self, bytes: &[u8]) -> Result<(), String> {
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            return Err(format!(
                "frame size {}x{} is outside 1..=8192",
                self.width, self.height
            ));
        }
        if !self.time_s.is_finite() {
            return Err("frame time_s is not finite".into());
        }
        match self.format.raw_len(self.width, self.height) {
            Some(n) if n != bytes.len() => Err(format!(
                "{:?} frame {}x{} needs {n} bytes, got {}",
                self.format,
                self.width,
                self.height,
                bytes.len()
            )),
            _ => Ok(()),
        }
    }
}

/// One straight line in the image, by its two ends (pixels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ImageLine {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

/// One frame's detection, on `detection` and attached to overlay frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct DetectionMsg {
    pub v: u32,
    /// The frame's time, seconds.
    pub time_s: f64,
    pub seq: u64,
    /// Size of the frame the pixels refer to.
    pub width: u32,
    pub height: u32,
    /// Whether a target row was found.
    pub found: bool,
    /// The target row's mid-line (docs/design.md image convention).
    pub x_px: Option<f64>,
    pub angle_deg: Option<f64>,
    /// In [0, 1].
    pub confidence: f64,
    /// The target row's two edges, in full-frame pixels.
    pub edges: Vec<ImageLine>,
    /// Rows seen in the frame.
    pub rows_seen: u32,
    /// Age of the frame when its detection was done, milliseconds of
    /// vehicle time (the latest autopilot time minus the frame's): what the
    /// guidance loop sees, the same at 1x and at 10x in the SITL.
    pub latency_ms: f64,
    /// Lateral offset of the row's centre line from the vehicle, metres,
    /// positive when the row is to the right (after attitude compensation).
    pub offset_m: Option<f64>,
}
payload!(DetectionMsg, "detection", 1);

/// The overlay frame's attachment on `frame`: what the JPEG is and what was
/// detected in it, so a browser can draw the line itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct OverlayMeta {
    pub v: u32,
    pub time_s: f64,
    pub seq: u64,
    /// The JPEG's size (the frame downscaled).
    pub width: u32,
    pub height: u32,
    /// Factor from the JPEG's pixels to the detection's (full-frame) pixels.
    pub scale: f64,
    pub detection: DetectionMsg,
}
payload!(OverlayMeta, "overlay metadata", 1);

/// Where the vehicle is in the mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum MissionState {
    /// No mission, or a mission not started.
    Idle,
    /// Mission received, waiting for `start`.
    Ready,
    Arming,
    TakingOff,
    /// Flying to the next row's run-in point.
    Transit,
    /// Following a row on vision.
    OnRow,
    /// Holding position on the operator's `pause`.
    Paused,
    /// Not commanding: the pilot took over, the autopilot failed safe or the
    /// link was lost. Resumes only on `resume`.
    Suspended,
    Returning,
    Landing,
    /// Mission flown (or aborted) and the vehicle landed or returning.
    Done,
}

/// Link health as the agent sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct LinkHealth {
    /// Autopilot heartbeat received within its timeout.
    pub autopilot: bool,
    /// Seconds since the last autopilot heartbeat (vehicle time).
    pub heartbeat_age_s: f64,
    /// Camera frames received within the line-lost time.
    pub camera: bool,
}

/// State of the in-row PI compensator (thesis, chapter 3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct CompensatorState {
    /// Proportional and integral parts of the lateral correction, metres.
    pub p_m: f64,
    pub i_m: f64,
    /// Whether the output hit its saturation.
    pub saturated: bool,
    /// Whether the integrator is frozen (line lost).
    pub frozen: bool,
}

/// The agent's telemetry at 10 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Telemetry {
    pub v: u32,
    /// Vehicle boot time, seconds (of the latest autopilot message).
    pub time_s: f64,
    /// Local NED position (autopilot frame) and velocity.
    pub position_ned: [f64; 3],
    pub velocity_ned: [f64; 3],
    /// Latitude, longitude (degrees) and altitude above the ellipsoid (m).
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub alt_m: Option<f64>,
    /// Roll, pitch, yaw, degrees.
    pub attitude_deg: [f64; 3],
    /// Autopilot mode name (e.g. "OFFBOARD", "GUIDED").
    pub mode: String,
    pub armed: bool,
    /// Remaining battery, percent; voltage.
    pub battery_pct: Option<f64>,
    pub battery_v: Option<f64>,
    /// GNSS fix type (GPS_RAW_INT fix_type) and satellites.
    pub gnss_fix: Option<u8>,
    pub satellites: Option<u8>,
    pub link: LinkHealth,
    pub state: MissionState,
    /// Index into the mission's rows, and that row's id.
    pub row_index: Option<usize>,
    pub row_id: Option<String>,
    /// The vision estimate of the distance from the true row's centre line,
    /// metres, positive right of the flight direction.
    pub cross_track_m: Option<f64>,
    /// Vehicle heading minus the observed row's direction, degrees.
    pub heading_error_deg: Option<f64>,
    /// Lateral correction applied to the map row, metres (positive right).
    pub correction_m: f64,
    pub compensator: CompensatorState,
    /// Whether the line is lost now.
    pub line_lost: bool,
    /// 1, 2, 3, ... in the order the agent put them (0: not numbered): the
    /// station counts the gaps as telemetry lost on the way.
    #[serde(default)]
    pub seq: u64,
}
payload!(Telemetry, "telemetry", 1);

/// Mission progress, on every state change and row end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Progress {
    pub v: u32,
    pub time_s: f64,
    pub mission_id: Option<String>,
    pub state: MissionState,
    pub row_index: Option<usize>,
    pub row_id: Option<String>,
    pub rows_total: usize,
    pub rows_done: usize,
    /// Distance flown along the current row from its entry, metres.
    pub along_m: Option<f64>,
}
payload!(Progress, "progress", 1);

/// The mission on `mission` (the ground station to the agent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionMsg {
    pub v: u32,
    pub mission: Mission,
}
payload!(MissionMsg, "mission", 1);

/// What an operator asks of the mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum CommandKind {
    Start,
    Pause,
    Resume,
    /// Return to launch now.
    Abort,
}

/// An operator command on `command`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    pub v: u32,
    /// Chosen by the sender; the agent's event acknowledging it repeats it.
    pub id: String,
    pub command: CommandKind,
}
payload!(Command, "command", 1);

/// A plant-level map correction estimated by the agent, on `proposal`:
/// move the map by (north, east) and rotate it by `rotation_deg` about the
/// mission's origin (clockwise seen from above) to lay it on the true rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Proposal {
    pub v: u32,
    /// Unique per agent run.
    pub id: String,
    pub time_s: f64,
    pub mission_id: String,
    /// The correction, its fields at this object's top level.
    #[serde(flatten)]
    pub correction: MapCorrection,
    /// Largest displacement it makes at any row point, metres.
    pub magnitude_m: f64,
    /// Whether the agent waits for a decision before applying it.
    pub needs_approval: bool,
}
payload!(Proposal, "proposal", 1);

/// The operator's decision on a proposal, on `decision`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub v: u32,
    pub proposal_id: String,
    pub approved: bool,
    #[serde(default)]
    pub comment: String,
    #[serde(default)]
    pub operator: String,
}
payload!(Decision, "decision", 1);

/// What an event reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    LineLost,
    LineFound,
    /// The autopilot's heartbeat stopped (or came back: `LinkRegained`).
    LinkLost,
    LinkRegained,
    /// The autopilot left the mode the agent commands in, by the pilot or a
    /// failsafe; the agent stopped commanding.
    ModeChange,
    Failsafe,
    MissionAccepted,
    MissionRejected,
    CommandAccepted,
    CommandRejected,
    RowStarted,
    RowDone,
    /// A proposal's decision was received (`ref_id` names the proposal).
    DecisionReceived,
    /// A map correction now applies to the remaining rows.
    CorrectionApplied,
    Info,
}

/// An event on `event`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Event {
    pub v: u32,
    pub time_s: f64,
    pub kind: EventKind,
    pub message: String,
    /// The command, proposal or row the event is about.
    #[serde(default)]
    pub ref_id: Option<String>,
    /// 1, 2, 3, ... in the order the agent put them (0: not numbered): a
    /// gap at the station is an event lost.
    #[serde(default)]
    pub seq: u64,
}
payload!(Event, "event", 1);

/// A payload numbered by its publisher, in the order it is put, so that a
/// receiver can count what it missed (as MAVLink's sequence byte lets a
/// ground station count lost packets).
pub trait Numbered: Payload {
    fn set_seq(&mut self, seq: u64);
    fn seq(&self) -> u64;
}

impl Numbered for Telemetry {
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
    fn seq(&self) -> u64 {
        self.seq
    }
}

impl Numbered for Event {
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// The SITL's ground truth on [`VehicleId::truth_key`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub v: u32,
    /// Sim time, seconds.
    pub time_s: f64,
    /// True position, local NED metres.
    pub true_ned: [f64; 3],
    /// True roll, pitch, yaw in degrees; yaw from North, clockwise, in
    /// (-180, 180].
    pub true_rpy_deg: [f64; 3],
    /// The position the autopilot believes, local NED metres.
    pub est_ned: [f64; 3],
    /// Id of the true row whose centre-line segment is nearest the vehicle
    /// (horizontally); `None` on a plant without rows.
    pub nearest_row: Option<String>,
    /// Signed distance from that row's centre line in metres, positive to the
    /// right of its start -> end direction (`Row::cross_track_m`).
    pub cross_track_m: Option<f64>,
    /// Vehicle yaw minus the row's heading in degrees, wrapped to (-90, 90]: a
    /// row looks the same flown either way.
    pub heading_error_deg: Option<f64>,
}
payload!(Truth, "truth", 1);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_built_and_parsed_back() {
        let id = VehicleId::new("uav-1").unwrap();
        assert_eq!(id.key(Topic::Camera), "rowpilot/uav-1/camera");
        assert_eq!(Topic::Alive.all_vehicles(), ALIVE_ALL);
        for t in Topic::ALL {
            assert_eq!(Topic::parse_key(&id.key(t)), Some((id.clone(), t)));
        }
        assert_eq!(Topic::parse_key("rowpilot/uav-1/nothing"), None);
        assert_eq!(Topic::parse_key("other/uav-1/camera"), None);
        assert_eq!(Topic::parse_key("rowpilot/uav-1/camera/x"), None);
    }

    #[test]
    fn bad_vehicle_ids_are_refused() {
        for bad in ["", "a/b", "*", "a b", "sim", &"x".repeat(65)] {
            let e = VehicleId::new(bad).unwrap_err().to_string();
            assert!(e.starts_with("vehicle id"), "{e}");
        }
        let e = serde_json::from_str::<VehicleId>("\"a/b\"").unwrap_err();
        assert!(e.to_string().contains("may hold only"), "{e}");
    }

    #[test]
    fn payloads_round_trip_and_wrong_versions_are_named() {
        let c = Command {
            v: Command::VERSION,
            id: "c1".into(),
            command: CommandKind::Abort,
        };
        let bytes = encode(&c);
        assert_eq!(decode::<Command>(&bytes).unwrap(), c);
        let newer = br#"{"v":2,"id":"c1","command":"abort"}"#;
        let e = decode::<Command>(newer).unwrap_err().to_string();
        assert_eq!(e, "command payload has version v=2, this build speaks v=1");
        let e = decode::<Command>(br#"{"id":"c1"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no `v`"), "{e}");
        let e = decode::<Command>(br#"{"v":1,"id":"c1","command":"fly"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("command payload") && e.contains("fly"), "{e}");
        assert!(decode::<Command>(b"\xff").is_err());
    }

    #[test]
    fn frame_meta_checks_the_byte_count() {
        let m = FrameMeta {
            v: 1,
            time_s: 1.5,
            seq: 3,
            width: 4,
            height: 2,
            format: PixelFormat::Rgb8,
        };
        assert!(m.check(&[0; 24]).is_ok());
        let e = m.check(&[0; 23]).unwrap_err();
        assert!(e.contains("needs 24 bytes, got 23"), "{e}");
        let jpeg = FrameMeta {
            format: PixelFormat::Jpeg,
            ..m.clone()
        };
        assert!(jpeg.check(&[1, 2, 3]).is_ok());
        let zero = FrameMeta { width: 0, ..m };
        assert!(zero.check(&[]).unwrap_err().contains("outside"));
    }

    /// The proposal's JSON as agents send it and the store keeps it: the
    /// correction's fields at the top level, beside the proposal's own.
    const PROPOSAL_JSON: &str = r#"{"v":1,"id":"m1-p1","time_s":12.5,"mission_id":"m1",
        "north_m":1.5,"east_m":-2.5,"rotation_deg":0.7,"sigma_north_m":0.1,
        "sigma_east_m":0.2,"sigma_rotation_deg":0.03,"rows_used":3,
        "magnitude_m":4.2,"needs_approval":true}"#;

    #[test]
    fn a_proposal_has_exactly_its_wire_keys() {
        let p = decode::<Proposal>(PROPOSAL_JSON.as_bytes()).unwrap();
        assert_eq!(
            p.correction,
            MapCorrection {
                north_m: 1.5,
                east_m: -2.5,
                rotation_deg: 0.7,
                sigma_north_m: 0.1,
                sigma_east_m: 0.2,
                sigma_rotation_deg: 0.03,
                rows_used: 3,
            }
        );
        assert_eq!((p.magnitude_m, p.needs_approval), (4.2, true));
        let back: serde_json::Value = serde_json::from_slice(&encode(&p)).unwrap();
        let want: serde_json::Value = serde_json::from_str(PROPOSAL_JSON).unwrap();
        assert_eq!(back, want);
        let mut keys: Vec<_> = back.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "east_m",
                "id",
                "magnitude_m",
                "mission_id",
                "needs_approval",
                "north_m",
                "rotation_deg",
                "rows_used",
                "sigma_east_m",
                "sigma_north_m",
                "sigma_rotation_deg",
                "time_s",
                "v"
            ]
        );
        // A proposal missing a correction field is refused, naming it.
        let short = PROPOSAL_JSON.replace(r#""rows_used":3,"#, "");
        let e = decode::<Proposal>(short.as_bytes())
            .unwrap_err()
            .to_string();
        assert!(e.contains("rows_used"), "{e}");
    }
}
