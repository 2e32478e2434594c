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

use clap::Parser;
use rowpilot_e2e::accuracy_cli::{run, AccuracyArgs};

fn main() -> anyhow::Result<()> {
    run(&AccuracyArgs::parse())
}
