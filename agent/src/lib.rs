//! RowPilot onboard agent. [`vision`] holds the row detector; guidance, the
//! MAVLink link, camera sources and the Zenoh bus come with the agent's own
//! issue. [`cli`] is the command line, over library functions, so `main` is
//! a thin wrapper and tests can call the same code.

pub mod cli;
pub mod vision;
