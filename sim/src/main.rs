//! `rowpilot-sim`: the SITL vehicle's binary. Parses the command line and
//! reports errors with a non-zero exit; the work is in the library
//! (`rowpilot_sim::cli`).

use clap::Parser;

fn main() {
    rowpilot_bus::init_logging("warn,rowpilot_sim=info");
    if let Err(e) = rowpilot_sim::cli::run(rowpilot_sim::cli::Cli::parse()) {
        // The chain of contexts, without a backtrace: the message is for
        // the operator, who needs to know which argument or file is wrong.
        eprintln!("error: {}", rowpilot_sim::cli::error_message(&e));
        std::process::exit(1);
    }
}
