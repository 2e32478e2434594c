//! RowPilot core: the vocabulary every other crate speaks.
//!
//! It owns the conventions of `docs/design.md` in code: the camera model and the
//! ground sample distance ([`camera`]), the image-line convention of a row's
//! mid-line ([`midline`]), and the PV plant and row model in the local NED
//! frame ([`plant`]). It does no I/O, so the agent, the SITL and the ground
//! station can all depend on it without pulling in each other. The WGS84 <->
//! local NED conversion about the plant's reference point is [`geodesy`].
//! The PV-row mission is [`mission`]; every Zenoh key and payload is
//! [`protocol`]; the plant-level map correction is [`correction`]; how
//! angles wrap is [`angle`].

pub mod angle;
pub mod camera;
pub mod correction;
pub mod geodesy;
pub mod midline;
pub mod mission;
pub mod plant;
pub mod protocol;
pub mod range;

pub use camera::{CameraConfig, CameraError, CameraModel, Distortion};
pub use correction::MapCorrection;
pub use geodesy::{GeoPoint, GeodesyError, LocalFrame};
pub use midline::MidLine;
pub use mission::{EndAction, Mission, MissionError, MissionRef, MissionRow};
pub use plant::{Plant, PlantError, Row};
pub use protocol::{Topic, VehicleId};
pub use range::OutOfRange;
