//! RowPilot onboard agent: it flies PV rows on vision-corrected set-points.
//!
//! [`vision`] is the row detector; [`guidance`] the maths from the detected
//! line to the corrected set-point (thesis, chapter 3); [`link`] the MAVLink
//! link to PX4 or ArduPilot; [`source`] the camera sources; [`runner`] the
//! mission state machine; [`pipeline`] one camera frame from pixels to
//! the sighting and the detection published; [`run`] wires them with the Zenoh bus into the
//! running agent, publishing through [`outbox`] so that the ground link
//! never holds up the set-points; [`config`] is its configuration file. [`cli`] is the
//! command line over library functions, so `main` is a thin wrapper and
//! tests can call the same code.

pub mod cli;
pub mod config;
pub mod guidance;
pub mod link;
pub mod outbox;
pub mod pipeline;
pub mod run;
pub mod runner;
pub mod source;
pub mod vision;
