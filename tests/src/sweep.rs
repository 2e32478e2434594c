//! The sweep (issue 13): N flights drawn by the SITL's scenario sampler
//! (`rowpilot_sim::sampler`), each flown with vision on and on the map
//! alone, one after the other (two cores: flights in parallel would share
//! them with each other's renderer and detector and make the SITL slip).
//!
//! It owns the sweep's outputs: one JSON line per draw (its drawn
//! scenario and both scores), a summary line over all draws, and a PNG
//! (the RMS of every flight against its drawn GNSS drift; the worst
//! flight's cross-track over time). The drawn scenarios are written as
//! scenario files into the sweep's directory, so any flight can be flown
//! again alone with `sitl-bench --scenario`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use rowpilot_sim::sampler::{self, DrawnFlight};
use serde::Serialize;
use serde_json::json;

use crate::sitl::{fly_traced, Flight, FlightOptions, FlightScore};

/// What to sweep.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    pub flights: u32,
    /// The first draw flown: draws `first..first + flights` of the seed, so
    /// that any draw of a long sweep can be flown again alone.
    pub first: u32,
    pub seed: u64,
    pub speed: f64,
    /// Where the drawn scenario files and the PNG go.
    pub dir: PathBuf,
    /// Rows flown with vision on (from the first); `None`: all (a quick
    /// sweep flies a few).
    pub on_rows: Option<usize>,
    /// Rows flown on the map alone (from the first); `None`: all. The map
    /// alone misses the rows by about the same on every row, so a few rows
    /// measure it at a fraction of the time.
    pub off_rows: Option<usize>,
    /// Wall-clock limit per flight.
    pub timeout: Duration,
    pub verbose: bool,
    /// The agent's guidance (its default when `None`).
    pub guidance: Option<rowpilot_agent::guidance::GuidanceConfig>,
    /// Whether the SITL waits for its camera.
    pub pacing: rowpilot_sim::feed::FramePacing,
}

/// One draw, flown both ways: the JSON line.
#[derive(Debug, Clone, Serialize)]
pub struct SweepLine {
    pub flight: u32,
    pub draw: DrawnFlight,
    /// `2 sigma^2 / tau` of the drawn GNSS bias, m^2/s.
    pub gnss_diffusion_m2_s: f64,
    /// Vision on: the score, or why the flight has none.
    pub on: Option<FlightScore>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub on_error: Option<String>,
    /// On the map alone.
    pub off: Option<FlightScore>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub off_error: Option<String>,
    /// Vision-off RMS over vision-on RMS, when both flew.
    pub ratio: Option<f64>,
}

/// Median, 90th percentile and worst of a set of values.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Spread {
    pub median: f64,
    pub p90: f64,
    pub worst: f64,
}

impl Spread {
    /// `None` when empty. Percentiles by the nearest rank.
    pub fn of(values: &[f64]) -> Option<Spread> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| v[((v.len() as f64 * q).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Spread {
            median: rank(0.5),
            p90: rank(0.9),
            worst: v[v.len() - 1],
        })
    }
}

/// The summary line.
#[derive(Debug, Clone, Serialize)]
pub struct SweepSummary {
    pub flights: u32,
    pub sweep_seed: u64,
    pub speed: f64,
    /// Draws whose vision-on flight gave no score (an error or a timeout).
    pub failed: u32,
    pub rms_m: Option<Spread>,
    pub p95_m: Option<Spread>,
    /// Flights (vision on) that flew at least one row over a neighbour.
    pub neighbour_row_flights: u32,
    /// Flights (vision on or off) that ended in a failsafe.
    pub failsafes: u32,
    pub line_lost_s: Option<Spread>,
    /// Vision-off RMS over vision-on RMS, per draw; the "worst" is the
    /// smallest ratio.
    pub ratio_median: Option<f64>,
    pub ratio_worst: Option<f64>,
    pub off_rms_m: Option<Spread>,
    /// The SITL's pacing over all flights: the lowest real-time factor
    /// relative to the speed asked, and the slips.
    pub min_rtf_share: Option<f64>,
    pub slips: u64,
    /// Camera frames published over frames due, all vision-on flights.
    pub frames_published_share: Option<f64>,
    pub png: Option<PathBuf>,
}

fn flight_options(d: &DrawnFlight, path: &Path, o: &SweepOptions, vision: bool) -> FlightOptions {
    let mut f = FlightOptions::new(path);
    f.vision = vision;
    f.speed = o.speed;
    f.height_m = d.height_m;
    f.timeout = o.timeout;
    f.verbose = o.verbose;
    f.guidance = o.guidance;
    f.pacing = o.pacing;
    f.rows = if vision { o.on_rows } else { o.off_rows };
    f
}

/// Runs the sweep; `emit` gets each JSON line as it is made (the summary
/// last). Returns the summary.
pub fn run(o: &SweepOptions, mut emit: impl FnMut(&str)) -> anyhow::Result<SweepSummary> {
    std::fs::create_dir_all(&o.dir)
        .with_context(|| format!("cannot create the sweep directory {}", o.dir.display()))?;
    let mut lines = Vec::new();
    let mut worst: Option<(f64, u32, Flight)> = None;
    let last = o
        .first
        .checked_add(o.flights)
        .context("the sweep's draws run past the last one there is")?;
    for i in o.first..last {
        let d = sampler::draw(o.seed, i);
        let path = o.dir.join(format!("flight-{:03}.toml", i));
        let text = toml::to_string(&d.scenario).context("drawn scenario")?;
        let header = format!(
            "# Drawn by sitl-bench --sweep-seed {} (flight {i}); mission height {} m above the panels\n",
            o.seed, d.height_m
        );
        std::fs::write(&path, header + &text)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let on = fly_traced(&flight_options(&d, &path, o, true));
        let off = fly_traced(&flight_options(&d, &path, o, false)).map(|f| f.score);
        let on = match on {
            Ok(f) => {
                let rms = f.score.xtrack_rms_m;
                if worst.as_ref().is_none_or(|w| rms > w.0 || !w.0.is_finite()) {
                    worst = Some((rms, i, f.clone()));
                }
                Ok(f.score)
            }
            Err(e) => Err(format!("{e:#}")),
        };
        let off = off.map_err(|e| format!("{e:#}"));
        let ratio = match (&on, &off) {
            (Ok(a), Ok(b)) if a.xtrack_rms_m > 0.0 => Some(b.xtrack_rms_m / a.xtrack_rms_m),
            _ => None,
        };
        let line = SweepLine {
            flight: i,
            gnss_diffusion_m2_s: d.gnss_diffusion_m2_s(),
            draw: d,
            on_error: on.as_ref().err().cloned(),
            on: on.ok(),
            off_error: off.as_ref().err().cloned(),
            off: off.ok(),
            ratio,
        };
        emit(&serde_json::to_string(&line).expect("line serialises"));
        lines.push(line);
    }
    let png = o.dir.join("sweep.png");
    let png = match crate::sweep_plot::draw(&png, &lines, worst.as_ref().map(|w| (w.1, &w.2))) {
        Ok(()) => Some(png),
        Err(e) => {
            eprintln!("sitl-bench: no plot: {e:#}");
            None
        }
    };
    let s = summarise(o, &lines, png);
    emit(&json!({ "summary": s }).to_string());
    Ok(s)
}

/// The summary of the lines.
pub fn summarise(o: &SweepOptions, lines: &[SweepLine], png: Option<PathBuf>) -> SweepSummary {
    let on: Vec<&FlightScore> = lines.iter().filter_map(|l| l.on.as_ref()).collect();
    let off: Vec<&FlightScore> = lines.iter().filter_map(|l| l.off.as_ref()).collect();
    let all = || on.iter().chain(off.iter());
    let ratios: Vec<f64> = lines.iter().filter_map(|l| l.ratio).collect();
    let ratio_spread = Spread::of(&ratios);
    let rtf: Vec<f64> = all()
        .filter_map(|s| s.real_time_factor.map(|f| f / o.speed))
        .collect();
    let (due, published) = on.iter().fold((0, 0), |(d, p), s| {
        (d + s.frames_due, p + s.frames_published)
    });
    SweepSummary {
        flights: lines.len() as u32,
        sweep_seed: o.seed,
        speed: o.speed,
        failed: (lines.len() - on.len()) as u32,
        rms_m: Spread::of(&on.iter().map(|s| s.xtrack_rms_m).collect::<Vec<_>>()),
        p95_m: Spread::of(&on.iter().map(|s| s.xtrack_p95_m).collect::<Vec<_>>()),
        neighbour_row_flights: on.iter().filter(|s| s.neighbour_rows > 0).count() as u32,
        failsafes: all().filter(|s| s.failsafe).count() as u32,
        line_lost_s: Spread::of(&on.iter().map(|s| s.line_lost_s).collect::<Vec<_>>()),
        ratio_median: ratio_spread.map(|s| s.median),
        ratio_worst: ratios.iter().copied().reduce(f64::min),
        off_rms_m: Spread::of(&off.iter().map(|s| s.xtrack_rms_m).collect::<Vec<_>>()),
        min_rtf_share: rtf.into_iter().reduce(f64::min),
        slips: all().map(|s| s.sim_slips).sum(),
        frames_published_share: (due > 0).then(|| published as f64 / due as f64),
        png,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_by_nearest_rank() {
        let v: Vec<f64> = (1..=10).map(|k| k as f64).collect();
        let s = Spread::of(&v).unwrap();
        assert_eq!((s.median, s.p90, s.worst), (5.0, 9.0, 10.0));
        assert_eq!(Spread::of(&[]), None);
        assert_eq!(Spread::of(&[f64::NAN]), None);
        let s = Spread::of(&[0.3]).unwrap();
        assert_eq!((s.median, s.p90, s.worst), (0.3, 0.3, 0.3));
    }
}
