//! The `rowpilot-sim` command line: argument parsing (clap) and dispatch to
//! the library. `main.rs` only parses and reports; everything testable is
//! here.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::testset::{self, MAX_COUNT};

#[derive(Debug, Parser)]
#[command(
    name = "rowpilot-sim",
    version,
    about = "RowPilot SITL vehicle and test-set renderer"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Render a labelled test set of downward camera frames over PV plants.
    RenderSet(RenderSetArgs),
}

#[derive(Debug, Args)]
pub struct RenderSetArgs {
    /// Seed of the set; the same seed gives the same files.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of frames, 1 to 100000.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=MAX_COUNT))]
    pub count: u64,
    /// Output directory (created if missing).
    pub dir: PathBuf,
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::RenderSet(a) => {
            if a.dir.exists() && !a.dir.is_dir() {
                anyhow::bail!("DIR {} is a file, not a directory", a.dir.display());
            }
            testset::write_set(&a.dir, a.seed, a.count)?;
            eprintln!(
                "wrote {} frames and truth.json to {}",
                a.count,
                a.dir.display()
            );
            Ok(())
        }
    }
}
