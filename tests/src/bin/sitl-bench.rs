//! `sitl-bench`: flies the whole mission of a scenario in the SITL with the
//! agent, and prints as its last line the JSON score of issue 4
//! (cross-track RMS and p95 to the true rows after 5 s on each row, heading
//! RMS, line-lost time, sim time). `--vision off` flies the same mission on
//! the map alone, for the comparison.
//!
//! `--sweep N --sweep-seed S` draws N scenarios from the sampler's ranges
//! (`rowpilot_sim::sampler`), flies each with vision on and off, prints
//! one JSON line per draw and a summary line, and writes the drawn
//! scenario files and a PNG into `--sweep-dir` (issue 13; docs/perf.md).
//!
//! `--fleet N` flies N vehicles at once through a Zenoh router to one
//! ground station, the plant's rows split between them, and prints one
//! JSON line per vehicle and a summary (docs/perf.md, "Fleet").

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use rowpilot_agent::guidance::{GuidanceConfig, Law};
use rowpilot_e2e::fleet::{self, FleetOptions};
use rowpilot_e2e::sitl::{example_scenario, fly, FlightOptions};
use rowpilot_e2e::sweep::{self, SweepOptions};
use rowpilot_sim::feed::FramePacing;

/// Most flights a sweep may draw (a bound against typos: each takes a
/// minute or more).
const MAX_SWEEP: u32 = 10_000;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OnOff {
    On,
    Off,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum LawArg {
    /// The Kalman filter on the GNSS drift (the agent's default).
    Kalman,
    /// The PI, with the gains and limits it was tuned with on the example
    /// scenario (kp 0.2, ki 1.2, at most 6 m and 1 m/s), for comparison.
    Pi,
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
    /// Mission height above the panels, metres (a sweep flies each draw's).
    #[arg(long, default_value_t = 12.0, conflicts_with = "sweep")]
    height_m: f64,
    /// Rows to fly from the first (default: all).
    #[arg(long)]
    rows: Option<usize>,
    /// Leave proposals that need approval undecided (default: approve).
    #[arg(long)]
    no_approve: bool,
    /// Print the agent's events and progress to stderr, and on the first row
    /// what the detector saw twice a second.
    #[arg(long)]
    verbose: bool,
    /// Wall-clock limit, seconds (per flight in a sweep).
    #[arg(long, default_value_t = 900)]
    timeout_s: u64,
    /// The agent's guidance law (default: the agent's default).
    #[arg(long, value_enum)]
    guidance_law: Option<LawArg>,
    /// Draw this many scenarios and fly each with vision on and off.
    #[arg(long, conflicts_with_all = ["scenario", "vision", "rows"])]
    sweep: Option<u32>,
    /// Seed of the sweep's draws.
    #[arg(long, default_value_t = 1, requires = "sweep")]
    sweep_seed: u64,
    /// The sweep's first draw (the draws flown are FROM..FROM+N of the
    /// seed: any draw of a long sweep flown again alone).
    #[arg(long, default_value_t = 0, requires = "sweep")]
    sweep_from: u32,
    /// Where the sweep writes its scenario files and PNG (default: a
    /// directory named after the seed in the system's temporary directory).
    #[arg(long, requires = "sweep")]
    sweep_dir: Option<PathBuf>,
    /// Rows flown on the map alone in a sweep (from the first).
    #[arg(long, default_value_t = 2, requires = "sweep")]
    sweep_off_rows: usize,
    /// Rows flown with vision on in a sweep (from the first; default all).
    /// With 1, the sweep measures the first row's choice and acquisition,
    /// where nothing learnt helps, at a fraction of the time.
    #[arg(long, requires = "sweep")]
    sweep_on_rows: Option<usize>,
    /// The SITL's camera: drop frames it cannot render in time (a real
    /// camera), or lockstep (every frame, the sim slower than --speed when
    /// rendering cannot keep up).
    #[arg(long, value_enum, default_value = "drop")]
    frame_pacing: FramePacing,
    /// Fly this many vehicles at once through a Zenoh router to one
    /// station (camera off unless --fleet-camera).
    #[arg(long, conflicts_with_all = ["sweep", "scenario", "vision", "rows"])]
    fleet: Option<usize>,
    /// Of the fleet, the first this many fly with their camera on.
    #[arg(long, default_value_t = 0, requires = "fleet")]
    fleet_camera: usize,
    /// Rows each vehicle of the fleet flies.
    #[arg(long, default_value_t = 2, requires = "fleet")]
    fleet_rows: usize,
    /// Stop this vehicle of the fleet (1-based) after its first row.
    #[arg(long, requires = "fleet")]
    fleet_kill: Option<usize>,
    /// Add a stand-in vehicle flooding at 100 times a vehicle's telemetry
    /// rate, malformed payloads mixed in.
    #[arg(long, requires = "fleet")]
    fleet_flood: bool,
    /// rowpilot-gcs to run the router and the station as processes of
    /// their own (their CPU measured); default: the one beside this
    /// program when it is there, else both in this process.
    #[arg(long, requires = "fleet")]
    gcs_bin: Option<PathBuf>,
}

/// The agent's guidance for `--guidance-law`.
fn guidance(law: Option<LawArg>) -> Option<GuidanceConfig> {
    law.map(|l| match l {
        LawArg::Kalman => GuidanceConfig {
            law: Law::Kalman,
            ..GuidanceConfig::default()
        },
        LawArg::Pi => {
            let mut g = GuidanceConfig {
                law: Law::Pi,
                ..GuidanceConfig::default()
            };
            g.pi.max_correction_m = 6.0;
            g.pi.max_rate_m_s = 1.0;
            g
        }
    })
}

fn main() -> ExitCode {
    let a = Args::parse();
    if !(a.speed.is_finite() && a.speed > 0.0 && a.speed <= 100.0) {
        eprintln!("sitl-bench: --speed must be in (0, 100], got {}", a.speed);
        return ExitCode::from(2);
    }
    if let Some(n) = a.sweep {
        return run_sweep(&a, n);
    }
    if let Some(n) = a.fleet {
        return run_fleet(&a, n);
    }
    if !(a.height_m.is_finite() && a.height_m > 0.5 && a.height_m <= 120.0) {
        eprintln!(
            "sitl-bench: --height-m must be in (0.5, 120], got {}",
            a.height_m
        );
        return ExitCode::from(2);
    }
    let mut o = FlightOptions::new(a.scenario.unwrap_or_else(example_scenario));
    o.height_m = a.height_m;
    o.vision = a.vision == OnOff::On;
    o.speed = a.speed;
    o.rows = a.rows;
    o.approve = !a.no_approve;
    o.verbose = a.verbose;
    o.timeout = Duration::from_secs(a.timeout_s);
    o.guidance = guidance(a.guidance_law);
    o.pacing = a.frame_pacing;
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

fn run_sweep(a: &Args, n: u32) -> ExitCode {
    if !(1..=MAX_SWEEP).contains(&n) {
        eprintln!("sitl-bench: --sweep must be between 1 and {MAX_SWEEP} flights, got {n}");
        return ExitCode::from(2);
    }
    if a.sweep_from.checked_add(n).is_none() {
        eprintln!(
            "sitl-bench: --sweep-from {} with --sweep {n} runs past the last draw there is",
            a.sweep_from
        );
        return ExitCode::from(2);
    }
    if a.sweep_off_rows == 0 {
        eprintln!("sitl-bench: --sweep-off-rows must be at least 1");
        return ExitCode::from(2);
    }
    if a.sweep_on_rows == Some(0) {
        eprintln!("sitl-bench: --sweep-on-rows must be at least 1");
        return ExitCode::from(2);
    }
    let o = SweepOptions {
        flights: n,
        first: a.sweep_from,
        seed: a.sweep_seed,
        speed: a.speed,
        dir: a.sweep_dir.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("rowpilot-sweep-{}", a.sweep_seed))
        }),
        on_rows: a.sweep_on_rows,
        off_rows: Some(a.sweep_off_rows),
        timeout: Duration::from_secs(a.timeout_s),
        verbose: a.verbose,
        guidance: guidance(a.guidance_law),
        pacing: a.frame_pacing,
    };
    match sweep::run(&o, |line| println!("{line}")) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sitl-bench: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn run_fleet(a: &Args, n: usize) -> ExitCode {
    if !(1..=rowpilot_gcs::planner::MAX_VEHICLES).contains(&n) {
        eprintln!(
            "sitl-bench: --fleet must be 1 to {} vehicles, got {n}",
            rowpilot_gcs::planner::MAX_VEHICLES
        );
        return ExitCode::from(2);
    }
    if a.fleet_kill.is_some_and(|k| k == 0 || k > n) {
        eprintln!("sitl-bench: --fleet-kill must name one of the {n} vehicles (1 to {n})");
        return ExitCode::from(2);
    }
    if !(1..=50).contains(&a.fleet_rows) {
        eprintln!(
            "sitl-bench: --fleet-rows must be 1 to 50, got {}",
            a.fleet_rows
        );
        return ExitCode::from(2);
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|p| Some(p.parent()?.join("rowpilot-gcs")))
        .filter(|p| p.is_file());
    let o = FleetOptions {
        vehicles: n,
        with_camera: a.fleet_camera,
        speed: a.speed,
        rows_per_vehicle: a.fleet_rows,
        timeout: Duration::from_secs(a.timeout_s),
        gcs_bin: a.gcs_bin.clone().or(beside),
        kill: a.fleet_kill,
        flood: a.fleet_flood,
        ..FleetOptions::default()
    };
    if let Some(b) = &o.gcs_bin {
        if !b.is_file() {
            eprintln!("sitl-bench: --gcs-bin {}: no such file", b.display());
            return ExitCode::from(2);
        }
    }
    match fleet::fly_fleet(&o) {
        Ok((lines, summary)) => {
            for l in &lines {
                println!("{}", serde_json::to_string(l).expect("line serialises"));
            }
            println!(
                "{}",
                serde_json::to_string(&summary).expect("summary serialises")
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("sitl-bench: {e:#}");
            ExitCode::from(1)
        }
    }
}
