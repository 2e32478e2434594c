//! RowPilot SITL (software-in-the-loop) vehicle.
//!
//! So far it owns the simulated PV plant ([`world`]), the downward camera
//! that renders it with exact row truth ([`camera`]), the labelled test set
//! for the row detector built from both ([`testset`]) and the command line
//! ([`cli`]). Dynamics and the MAVLink endpoint come next.

pub mod camera;
pub mod cli;
pub mod testset;
pub mod world;
