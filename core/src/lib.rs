//! RowPilot core: the vocabulary every other crate speaks.
//!
//! It owns the conventions of `DESIGN.md` in code: the camera model and the
//! ground sample distance ([`camera`]), the image-line convention of a row's
//! mid-line ([`midline`]), and the PV plant and row model in the local NED
//! frame ([`plant`]). It does no I/O, so the agent, the SITL and the ground
//! station can all depend on it without pulling in each other. The WGS84 <->
//! local NED conversion about the plant's reference point is [`geodesy`].

pub mod camera;
pub mod geodesy;
pub mod midline;
pub mod plant;

pub use camera::{CameraConfig, CameraError, CameraModel, Distortion};
pub use geodesy::{GeoPoint, GeodesyError, LocalFrame};
pub use midline::MidLine;
pub use plant::{Plant, PlantError, Row};
