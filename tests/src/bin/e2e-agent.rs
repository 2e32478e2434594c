//! The onboard agent as a process of its own, for the end-to-end tests
//! that must kill it (`kill -9`) and start it again: the agent's own main,
//! built with this crate so that the tests always run the agent of this
//! checkout.

fn main() -> std::process::ExitCode {
    rowpilot_agent::cli::main()
}
