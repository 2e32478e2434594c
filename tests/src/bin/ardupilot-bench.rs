//! `ardupilot-bench`: flies ArduPilot's own firmware (ArduCopter SITL,
//! beside the checkout) with the agent and vision on, over drawn variations
//! of `sim/scenarios/ardupilot.toml`: the map off by 3-5 m in any direction
//! and turned by up to 1.5 degrees, ArduPilot's GNSS offset by up to 1.5 m
//! north and east, wind 0-4 m/s from anywhere. Prints one JSON line per
//! draw (what was drawn and its scores) and a summary (median, p90 and
//! worst RMS, draws within 0.2 m) over the true rows and over the map's
//! rows; docs/perf.md.

use std::process::ExitCode;

use clap::Parser;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rowpilot_e2e::ardupilot::{arducopter_binary, ardupilot_scenario, fly, ApFlight, GpsError};
use rowpilot_sim::scenario::Scenario;

/// Most draws one run may ask for (each flies about a minute and a half).
const MAX_DRAWS: u32 = 200;

#[derive(Debug, Parser)]
#[command(
    name = "ardupilot-bench",
    about = "Fly ArduPilot's SITL with vision over drawn map and GNSS errors and score each flight"
)]
struct Args {
    /// Draws to fly.
    #[arg(long, default_value_t = 6)]
    draws: u32,
    /// Seed of the draws (draw k is stream k of it).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The first draw flown (draws `from` .. `from + draws`): one draw of a
    /// run flown again alone.
    #[arg(long, default_value_t = 0)]
    from: u32,
    /// Print the agent's events and progress to stderr.
    #[arg(long)]
    verbose: bool,
}

/// One draw: the map error (north, east m, rotation deg), the GNSS offset
/// (north, east m) and the wind (m/s, from deg).
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Draw {
    map: [f64; 3],
    gnss_offset_m: [f64; 2],
    wind: [f64; 2],
}

fn draw(seed: u64, k: u32) -> Draw {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(k as u64);
    let (m, dir) = (rng.random_range(3.0..5.0), rng.random_range(0.0..360.0f64));
    Draw {
        map: [
            m * dir.to_radians().cos(),
            m * dir.to_radians().sin(),
            rng.random_range(-1.5..1.5),
        ],
        gnss_offset_m: [rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5)],
        wind: [rng.random_range(0.0..4.0), rng.random_range(0.0..360.0)],
    }
}

fn main() -> ExitCode {
    let a = Args::parse();
    if !(1..=MAX_DRAWS).contains(&a.draws) {
        eprintln!(
            "ardupilot-bench: --draws must be between 1 and {MAX_DRAWS}, got {}",
            a.draws
        );
        return ExitCode::from(2);
    }
    if a.from
        .checked_add(a.draws)
        .is_none_or(|end| end > MAX_DRAWS)
    {
        eprintln!(
            "ardupilot-bench: --from {} with --draws {} goes past draw {MAX_DRAWS}",
            a.from, a.draws
        );
        return ExitCode::from(2);
    }
    let Some(bin) = arducopter_binary() else {
        eprintln!(
            "ardupilot-bench: no ArduCopter SITL binary (../shared/ardupilot/arducopter or $ROWPILOT_ARDUCOPTER)"
        );
        return ExitCode::from(2);
    };
    // The agent's own main, built beside this binary.
    let agent = match std::env::current_exe() {
        Ok(p) => p.with_file_name("e2e-agent"),
        Err(e) => {
            eprintln!("ardupilot-bench: cannot find its own directory: {e}");
            return ExitCode::from(1);
        }
    };
    if !agent.is_file() {
        eprintln!(
            "ardupilot-bench: {} is missing: build it with `cargo build -p rowpilot-e2e --bins`",
            agent.display()
        );
        return ExitCode::from(2);
    }
    let base = match Scenario::from_file(&ardupilot_scenario()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("ardupilot-bench: {e:#}");
            return ExitCode::from(1);
        }
    };
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => {
            eprintln!("ardupilot-bench: {e}");
            return ExitCode::from(1);
        }
    };
    // Over the true rows (what the thermal images cover), and over the
    // map's rows (which also counts a wait beside a row not yet started).
    let (mut rms, mut rms_map) = (Vec::new(), Vec::new());
    for k in a.from..a.from + a.draws {
        let d = draw(a.seed, k);
        let mut sc = base.clone();
        sc.map_error.north_m = d.map[0];
        sc.map_error.east_m = d.map[1];
        sc.map_error.rotation_deg = d.map[2];
        let path = dir.path().join(format!("draw-{k}.toml"));
        let written = toml::to_string(&sc)
            .map_err(anyhow::Error::from)
            .and_then(|t| std::fs::write(&path, t).map_err(anyhow::Error::from));
        if let Err(e) = written {
            eprintln!("ardupilot-bench: {}: {e:#}", path.display());
            return ExitCode::from(1);
        }
        let o = ApFlight {
            scenario: path,
            gps: GpsError {
                bias_ne_m: d.gnss_offset_m,
                noise_m: 0.2,
            },
            wind: (d.wind[0], d.wind[1]),
            verbose: a.verbose,
            ..ApFlight::new(bin.clone(), true)
        };
        let line = match fly(&o, &agent) {
            Ok(s) => {
                rms.push(s.xtrack_rms_true_rows_m);
                rms_map.push(s.xtrack_rms_m);
                serde_json::json!({"draw": k, "drawn": d, "score": s})
            }
            Err(e) => serde_json::json!({"draw": k, "drawn": d, "error": format!("{e:#}")}),
        };
        println!("{line}");
    }
    let spread = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            v.get(((v.len() as f64 * q).ceil() as usize).saturating_sub(1))
                .copied()
        };
        serde_json::json!({
            "median": at(0.5), "p90": at(0.9), "worst": v.last(),
            "within_0_2_m": v.iter().filter(|r| **r <= 0.2).count(),
        })
    };
    println!(
        "{}",
        serde_json::json!({"summary": {
            "draws": a.draws,
            "flown": rms.len(),
            "rms_true_rows_m": spread(&mut rms),
            "rms_map_rows_m": spread(&mut rms_map),
        }})
    );
    ExitCode::SUCCESS
}
