//! RowPilot end-to-end: every crate together. [`accuracy`] scores the row
//! detector (agent) against the SITL renderer's labelled test set (sim);
//! the agent and the sim never depend on each other, so this is where they
//! meet.

pub mod accuracy;
