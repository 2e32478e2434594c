//! RowPilot SITL (software-in-the-loop) vehicle.
//!
//! So far it owns the simulated PV plant ([`world`]), the downward camera
//! that renders it with exact row truth ([`camera`]), the labelled test set
//! for the row detector built from both ([`testset`]) and the command line
//! ([`cli`]). The vehicle flies with the rigid-body quadrotor model of
//! [`dynamics`] under the PX4-like cascaded autopilot of [`control`]; PX4's
//! modes, arming and offboard rules are [`autopilot`], and [`mavlink_link`]
//! serves them over MAVLink/UDP as PX4 SITL does.
//!
//! A flight is described by a scenario file ([`scenario`]), and the GNSS
//! error model with the position estimate the autopilot flies on is [`gnss`].
//! [`sitl`] steps all of them together in sim time (with a real-time
//! [`sitl::Clock`]), and [`truth`] measures the flight against the true rows.
//! [`feed`] publishes the camera's frames and the truth over Zenoh;
//! [`external`] does the same for another autopilot's SITL (ArduPilot's
//! own firmware), from the true pose that SITL reports. [`sampler`] draws
//! whole scenarios from documented ranges for sweeps.

pub mod autopilot;
pub mod camera;
pub mod cli;
pub mod control;
pub mod dynamics;
pub mod external;
pub mod feed;
pub mod gnss;
pub mod mavlink_link;
pub mod mission;
pub mod sampler;
pub mod scenario;
pub mod sitl;
pub mod testset;
pub mod truth;
pub mod world;
