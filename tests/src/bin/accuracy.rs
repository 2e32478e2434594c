//! Prints the detector's accuracy on the rendered test set, for docs/perf.md
//! and for tuning: `cargo run --release -p rowpilot-e2e --bin accuracy --
//! --seed 1 --count 400 [--k-low 0.4] [--otsu-on gradient|intensity]
//! [--failures] [--all] [--by-category] [--dir SET] [--toml 'rows.min_confidence = 0.2']`
//! (`--dir`: a set written by `rowpilot-sim render-set`, read from disk
//! instead of rendered; `--by-category`: a table of the results per scene
//! category, e.g. row ends in view, rows cut by the border, distractors).
//!
//! Labelled real frames: `--labels labels.json --dir DIR [--recolour
//! PALETTE]` scores the frames of DIR against a map from file name to the
//! row nearest the centre (angle_deg, x_px, nearest_ambiguous, alt_x_px);
//! `--recolour` paints ironbow frames again through another palette
//! (rainbow, plasma, inferno, magma, white-hot, black-hot).

use anyhow::{bail, Context};
use rowpilot_agent::vision::{DetectorConfig, OtsuOn};
use rowpilot_e2e::accuracy::{by_category, evaluate, evaluate_dir, evaluate_labelled, Recolour};
use rowpilot_sim::camera::Palette;

fn main() -> anyhow::Result<()> {
    let mut cfg = DetectorConfig::default();
    let (mut seed, mut count, mut failures) = (1u64, 400u64, false);
    let mut dir: Option<std::path::PathBuf> = None;
    let mut all = false;
    let mut per_category = false;
    let mut labels: Option<std::path::PathBuf> = None;
    let mut how = Recolour::AsIs;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--seed" => seed = val()?.parse().context("--seed")?,
            "--count" => count = val()?.parse().context("--count")?,
            "--k-low" => cfg.k_low = val()?.parse().context("--k-low")?,
            "--otsu-on" => {
                cfg.otsu_on = match val()?.as_str() {
                    "gradient" => OtsuOn::Gradient,
                    "intensity" => OtsuOn::Intensity,
                    other => bail!("--otsu-on: expected gradient or intensity, got {other}"),
                }
            }
            "--failures" => failures = true,
            "--all" => {
                failures = true;
                all = true
            }
            "--by-category" => per_category = true,
            "--dir" => dir = Some(val()?.into()),
            "--labels" => labels = Some(val()?.into()),
            "--recolour" => {
                let v = val()?;
                how = Recolour::Palette(Palette::from_name(&v).with_context(|| {
                    let names: Vec<_> = Palette::ALL.iter().map(|p| p.name()).collect();
                    format!(
                        "--recolour: unknown palette {v} (one of {})",
                        names.join(", ")
                    )
                })?)
            }
            // Any detector parameter, as the [detector] table of the agent's
            // TOML file: --toml 'rows.min_confidence = 0.2'.
            "--toml" => {
                let text = val()?.replace("\\n", "\n");
                cfg = toml::from_str(&text).context("--toml")?;
            }
            other => bail!("unknown argument {other}"),
        }
    }
    cfg.validate()?;
    if let Some(l) = &labels {
        let d = dir
            .as_ref()
            .context("--labels needs --dir, the frames' directory")?;
        let (results, summary) = evaluate_labelled(l, d, cfg, how)?;
        for r in results.iter().filter(|r| all || (failures && !r.correct)) {
            println!("{}", serde_json::to_string(r)?);
        }
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    if how != Recolour::AsIs {
        bail!("--recolour applies to labelled frames (--labels)");
    }
    let (results, summary) = match &dir {
        Some(d) => evaluate_dir(d, cfg)?,
        None => evaluate(seed, count, cfg),
    };
    if failures {
        for r in results
            .iter()
            .filter(|r| all || (r.has_row && !r.correct) || (!r.has_row && r.found))
        {
            println!("{}", serde_json::to_string(r)?);
        }
    }
    if per_category {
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
