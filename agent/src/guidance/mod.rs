//! Guidance: the pure maths of the vision loop (thesis, chapter 3), no
//! I/O and no clock. Every time it uses comes from message timestamps, so the
//! loop is the same at 1x and 10x simulation speed.
//!
//! - [`observe`]: a detected mid-line (pixels) -> the row's centre line in
//!   metres relative to the vehicle, in NED, with roll and pitch compensated
//!   (thesis 3.2.3, 3.2.4).
//! - [`drift`]: the Kalman filter on the row's offset in the autopilot's
//!   frame, through a model of the GNSS drift; predicts it to the
//!   set-point's time (the default law).
//! - [`compensator`]: the PI in the set-point path, with saturation,
//!   back-calculation anti-windup and a rate limit (thesis 3.3, 4.4; the
//!   other law).
//! - [`config`]: the loop's tuning, as the `[guidance]` table has it.
//! - [`row`]: following one row: gating of sightings, the compensator on
//!   the vision cross-track, the carrot set-point and line-lost handling.
//! - [`map_fit`]: the plant-level map correction (translation + rotation)
//!   from the lateral offsets seen on every row flown.
//!
//! The theory, the frames and the tuning are in docs/guidance.md.

pub mod compensator;
pub mod config;
pub mod drift;
pub mod map_fit;
pub mod observe;
pub mod row;

pub use compensator::{Pi, PiConfig};
pub use config::{GuidanceConfig, Law};
pub use drift::{DriftConfig, OffsetFilter};
pub use map_fit::{MapCorrection, MapFit, MapObservation};
pub use observe::{camera_to_level, sight_row, sight_row_small_angle, Attitude, RowSighting};
pub use row::{
    edge_look_climb_m, EdgeLook, Entry, ExpectedRow, RejectReason, RowGuidance, RowPattern,
    RowSetpoint, SightingUse,
};

/// A guidance configuration refused; the field is named as it is written in
/// the configuration file, `guidance.<field>`.
pub type GuidanceError = rowpilot_core::OutOfRange;

/// `Ok` when `v` is finite and `ok` holds, else the error naming
/// `guidance.<field>`: the one range check of every `[guidance]` field.
fn check_field(
    field: &'static str,
    v: f64,
    ok: bool,
    what: &'static str,
) -> Result<(), GuidanceError> {
    GuidanceError::check(field, v.is_finite() && ok, what, v).map_err(|e| e.within("guidance"))
}
