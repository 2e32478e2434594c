//! The `accuracy` tool's flags and what it prints: the detector scored on a
//! rendered set (drawn here, or read from a directory `rowpilot-sim
//! render-set` wrote) or on labelled real frames, as JSON, with the
//! failures and a table per scene category on request.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use rowpilot_agent::vision::{DetectorConfig, OtsuOn};
use rowpilot_sim::camera::Palette;

use crate::accuracy::{
    by_category, evaluate_dir, evaluate_labelled, evaluate_with, Recolour, Tilt,
};

/// Score the row detector on a labelled set of frames.
#[derive(Debug, Parser)]
#[command(name = "accuracy")]
pub struct AccuracyArgs {
    /// Seed of the rendered set.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Frames in the rendered set, 1 to 100000.
    #[arg(long, default_value_t = 400, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub count: u64,
    /// Canny's low threshold as a fraction of the high one.
    #[arg(long)]
    pub k_low: Option<f32>,
    /// What Otsu's threshold is taken on: gradient or intensity.
    #[arg(long, value_parser = otsu_on)]
    pub otsu_on: Option<OtsuOn>,
    /// Print each frame got wrong (a row missed or wrong, a false row).
    #[arg(long)]
    pub failures: bool,
    /// Print every frame.
    #[arg(long)]
    pub all: bool,
    /// A table of the results per scene category.
    #[arg(long)]
    pub by_category: bool,
    /// A set written by `rowpilot-sim render-set` (read instead of
    /// rendered), or with --labels the real frames' directory.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Labels of real frames (file name -> the row nearest the centre).
    #[arg(long, requires = "dir")]
    pub labels: Option<PathBuf>,
    /// Paint labelled ironbow frames again through this palette.
    #[arg(long, value_parser = palette, requires = "labels")]
    pub recolour: Option<Palette>,
    /// Tell the detector each rendered frame's roll and pitch, as the agent
    /// tells it the attitude in flight (rendered sets only: real frames
    /// carry none).
    #[arg(long, conflicts_with = "labels")]
    pub told_tilt: bool,
    /// Detector parameters as the [detector] table of the agent's TOML
    /// file, e.g. 'rows.min_confidence = 0.2' ("\n" between lines).
    #[arg(long)]
    pub toml: Option<String>,
}

fn otsu_on(s: &str) -> Result<OtsuOn, String> {
    match s {
        "gradient" => Ok(OtsuOn::Gradient),
        "intensity" => Ok(OtsuOn::Intensity),
        other => Err(format!("expected gradient or intensity, got {other}")),
    }
}

fn palette(s: &str) -> Result<Palette, String> {
    Palette::from_name(s).ok_or_else(|| {
        let names: Vec<_> = Palette::ALL.iter().map(|p| p.name()).collect();
        format!("unknown palette {s} (one of {})", names.join(", "))
    })
}

impl AccuracyArgs {
    /// The detector's configuration the flags give, checked.
    pub fn config(&self) -> anyhow::Result<DetectorConfig> {
        let mut cfg = match &self.toml {
            Some(t) => toml::from_str(&t.replace("\\n", "\n")).context("--toml")?,
            None => DetectorConfig::default(),
        };
        if let Some(k) = self.k_low {
            cfg.k_low = k;
        }
        if let Some(o) = self.otsu_on {
            cfg.otsu_on = o;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Scores and prints as the flags say.
pub fn run(a: &AccuracyArgs) -> anyhow::Result<()> {
    let cfg = a.config()?;
    let failures = a.failures || a.all;
    if let (Some(l), Some(d)) = (&a.labels, &a.dir) {
        let how = a.recolour.map_or(Recolour::AsIs, Recolour::Palette);
        let (results, summary) = evaluate_labelled(l, d, cfg, how)?;
        for r in results.iter().filter(|r| a.all || (failures && !r.correct)) {
            println!("{}", serde_json::to_string(r)?);
        }
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    let tilt = if a.told_tilt {
        Tilt::Told
    } else {
        Tilt::Untold
    };
    let (results, summary) = match &a.dir {
        Some(d) => evaluate_dir(d, cfg, tilt)?,
        None => evaluate_with(a.seed, a.count, cfg, tilt),
    };
    if failures {
        for r in results
            .iter()
            .filter(|r| a.all || (r.has_row && !r.correct) || (!r.has_row && r.found))
        {
            println!("{}", serde_json::to_string(r)?);
        }
    }
    if a.by_category {
        println!(
            "| category | with a row | correct | wrong row | missed | without a row | false |"
        );
        println!("|---|---|---|---|---|---|---|");
        for c in by_category(&results) {
            println!(
                "| {} | {} | {} | {} | {} | {} | {} |",
                c.category,
                c.with_row,
                c.correct,
                c.wrong,
                c.missed,
                c.without_row,
                c.false_detections
            );
        }
    }
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<AccuracyArgs, clap::Error> {
        AccuracyArgs::try_parse_from(std::iter::once("accuracy").chain(args.iter().copied()))
    }

    fn refused(args: &[&str]) -> String {
        match parse(args) {
            Ok(a) => match a.config() {
                Ok(_) => panic!("{args:?} taken"),
                Err(e) => format!("{e:#}"),
            },
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn flags_set_the_detector_and_the_set() {
        let a = parse(&["--seed", "2026", "--count", "10", "--k-low", "0.5"]).unwrap();
        assert_eq!((a.seed, a.count), (2026, 10));
        assert_eq!(a.config().unwrap().k_low, 0.5);
        let a = parse(&[
            "--toml",
            "rows.min_confidence = 0.2",
            "--otsu-on",
            "intensity",
        ])
        .unwrap();
        let cfg = a.config().unwrap();
        assert_eq!(cfg.rows.min_confidence, 0.2);
        assert_eq!(cfg.otsu_on, OtsuOn::Intensity);
        let a = parse(&["--labels", "l.json", "--dir", "d", "--recolour", "plasma"]).unwrap();
        assert_eq!(a.recolour, Some(Palette::from_name("plasma").unwrap()));
        assert!(!a.told_tilt);
        assert!(parse(&["--seed", "1", "--told-tilt"]).unwrap().told_tilt);
    }

    #[test]
    fn bad_flags_are_refused_naming_what_is_wrong() {
        assert!(refused(&["--count", "0"]).contains("--count"));
        assert!(refused(&["--count", "99999999999999999999"]).contains("--count"));
        let neg = refused(&["--seed", "-1"]);
        assert!(neg.contains("-1"), "{neg}");
        assert!(refused(&["--otsu-on", "edges"]).contains("gradient or intensity"));
        assert!(refused(&["--labels", "l.json"]).contains("--dir"));
        assert!(refused(&["--recolour", "plasma"]).contains("--labels"));
        // Real frames carry no attitude to tell.
        let t = refused(&["--labels", "l", "--dir", "d", "--told-tilt"]);
        assert!(t.contains("--told-tilt") && t.contains("--labels"), "{t}");
        let p = refused(&["--labels", "l", "--dir", "d", "--recolour", "sepia"]);
        assert!(p.contains("unknown palette sepia"), "{p}");
        assert!(refused(&["--k-low", "NaN"]).contains("k_low"));
        assert!(refused(&["--toml", "rows.min_confidence = 7.0"]).contains("min_confidence"));
        // Deeply nested TOML is a parse error, not a crash.
        let deep = format!("a = {}1{}", "[".repeat(5000), "]".repeat(5000));
        assert!(refused(&["--toml", &deep]).contains("--toml"));
        assert!(refused(&["--frobnicate"]).contains("--frobnicate"));
    }
}
