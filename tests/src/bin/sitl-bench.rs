//! `sitl-bench`: flies the whole mission of a scenario in the SITL with the
//! agent, and prints as its last line the JSON score of issue 4
//! (cross-track RMS and p95 to the true rows after 5 s on each row, heading
//! RMS, line-lost time, sim time). `--vision off` flies the same mission on
//! the map alone, for the comparison.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use rowpilot_e2e::sitl::{example_scenario, fly, FlightOptions};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OnOff {
    On,
    Off,
}

#[derive(Debug, Parser)]
#[command(
    name = "sitl-bench",
    about = "Fly a scenario's mission in the SITL and score it"
)]
struct Args {
    /// Scenario file (default: sim/scenarios/example.toml).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Vision on (default) or off (the map alone).
    #[arg(long, value_enum, default_value = "on")]
    vision: OnOff,
    /// Sim speed factor, (0, 100].
    #[arg(long, default_value_t = 5.0)]
    speed: f64,
    /// Rows to fly from the first (default: all).
    #[arg(long)]
    rows: Option<usize>,
    /// Leave proposals that need approval undecided (default: approve).
    #[arg(long)]
    no_approve: bool,
    /// Print the agent's events and progress to stderr.
    #[arg(long)]
    verbose: bool,
    /// Wall-clock limit, seconds.
    #[arg(long, default_value_t = 900)]
    timeout_s: u64,
}

fn main() -> ExitCode {
    let a = Args::parse();
    if !(a.speed.is_finite() && a.speed > 0.0 && a.speed <= 100.0) {
        eprintln!("sitl-bench: --speed must be in (0, 100], got {}", a.speed);
        return ExitCode::from(2);
    }
    let mut o = FlightOptions::new(a.scenario.unwrap_or_else(example_scenario));
    o.vision = a.vision == OnOff::On;
    o.speed = a.speed;
    o.rows = a.rows;
    o.approve = !a.no_approve;
    o.verbose = a.verbose;
    o.timeout = Duration::from_secs(a.timeout_s);
    match fly(&o) {
        Ok(score) => {
            println!(
                "{}",
                serde_json::to_string(&score).expect("score serialises")
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("sitl-bench: {e:#}");
            ExitCode::from(1)
        }
    }
}
