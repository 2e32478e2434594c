//! RowPilot end-to-end: every crate together. [`accuracy`] scores the row
//! detector (agent) against the SITL renderer's labelled test set (sim),
//! [`accuracy_cli`] is its tool's flags;
//! [`sitl`] flies whole missions with the SITL and the agent talking over
//! real MAVLink and Zenoh and scores them from the SITL's ground truth, and
//! [`sweep`] flies many drawn scenarios that way (with [`sweep_plot`] its
//! PNG). The
//! agent and the sim never depend on each other, so this is where they
//! meet. [`ardupilot`] flies the agent against ArduPilot's own firmware (its
//! SITL, a program of its own) with the sim's camera rendering under it.
//! [`demo`] composes them with the ground station into the one-command
//! demo; [`fleet`] flies many vehicles at once through a Zenoh router to
//! one station.

pub mod accuracy;
pub mod accuracy_cli;
pub mod ardupilot;
pub mod demo;
pub mod fleet;
pub mod sitl;
pub mod sweep;
pub mod sweep_plot;
