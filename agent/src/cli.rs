//! The `rowpilot-agent` command line: `detect` runs the row detector over
//! image files and prints one JSON object per line and image; `run` is the
//! onboard agent ([`crate::run::run`]) with its configuration file, a few
//! fields of which can be overridden by flags.

use crate::config::AgentConfig;
use crate::vision::{load, overlay, AnglePrior, Detector, DetectorConfig, GreyMethod};
use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, Parser)]
#[command(name = "rowpilot-agent", version, about = "RowPilot onboard agent")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Detect the PV row in image files; one JSON line per image.
    Detect(DetectArgs),
    /// Run the onboard agent until Ctrl-C.
    Run(RunArgs),
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The agent's TOML configuration (agent/agent.example.toml documents
    /// every field); the defaults fly the SITL when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override `vehicle`.
    #[arg(long)]
    pub vehicle: Option<String>,
    /// Override `mavlink.url` (udpin:HOST:PORT, udpout:HOST:PORT,
    /// serial:DEVICE:BAUD).
    #[arg(long)]
    pub mavlink: Option<String>,
    /// Override `zenoh.connect` (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long = "zenoh-connect")]
    pub zenoh_connect: Vec<String>,
    /// Override `zenoh.listen` (repeatable).
    #[arg(long = "zenoh-listen")]
    pub zenoh_listen: Vec<String>,
}

impl RunArgs {
    /// The configuration: the file (or the defaults) with the flags over it.
    pub fn config(&self) -> anyhow::Result<AgentConfig> {
        let mut cfg = match &self.config {
            Some(p) => AgentConfig::from_file(p)?,
            None => AgentConfig::default(),
        };
        if let Some(v) = &self.vehicle {
            cfg.vehicle = v.clone();
        }
        if let Some(u) = &self.mavlink {
            cfg.mavlink.url = u.clone();
        }
        if !self.zenoh_connect.is_empty() {
            cfg.zenoh.connect = self.zenoh_connect.clone();
        }
        if !self.zenoh_listen.is_empty() {
            cfg.zenoh.listen = self.zenoh_listen.clone();
        }
        cfg.validate()
            .map_err(|e| anyhow::anyhow!("{e} (from the configuration and the flags)"))?;
        Ok(cfg)
    }
}

#[derive(Debug, clap::Args)]
pub struct DetectArgs {
    /// Write a copy of each image with the detection drawn on it here.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// A TOML file whose `[detector]` table sets the detector parameters.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Report only rows at this mid-line angle (degrees from image-up,
    /// clockwise positive), within --row-angle-tol; by default every
    /// orientation is searched.
    #[arg(long, allow_hyphen_values = true)]
    pub row_angle: Option<f64>,
    /// Tolerance of --row-angle, degrees, in [1, 90].
    #[arg(long, default_value_t = 20.0, requires = "row_angle")]
    pub row_angle_tol: f64,
    /// PNG, JPEG or TIFF images (8-bit, or 16-bit grey for thermal).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
}

/// One output line.
#[derive(Debug, Serialize, PartialEq)]
pub struct DetectLine {
    pub file: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub found: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub angle_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rows_in_view: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ms: Option<f64>,
    /// How the frame was made grey (`{"method": "palette", "palette":
    /// "ironbow"}`, `{"method": "projection", ...}`, ...).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grey: Option<GreyMethod>,
    /// Why no row could be looked for in a frame that was read.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unusable: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    rowpilot_bus::init_logging("warn,rowpilot_agent=info");
    match cli.command {
        Command::Detect(args) => {
            let stdout = std::io::stdout();
            match run_detect(&args, &mut stdout.lock()) {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::from(1),
                Err(e) => {
                    eprintln!("rowpilot-agent detect: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Run(args) => match run_agent(&args) {
            Ok(s) => {
                let p = s.published;
                eprintln!(
                    "rowpilot-agent: stopped; {} frames, {} set-points, {} bad messages; \
                     {} publications ({} telemetry superseded, {} failed)",
                    s.frames, s.setpoints, s.bad_messages, p.put, p.superseded, p.failed
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("rowpilot-agent run: {e:#}");
                ExitCode::from(2)
            }
        },
    }
}

/// `run` with Ctrl-C (and SIGTERM) stopping it cleanly.
pub fn run_agent(args: &RunArgs) -> anyhow::Result<crate::run::RunSummary> {
    let cfg = args.config()?;
    let security = cfg.zenoh.security_line();
    if cfg.zenoh.auth.is_some() {
        tracing::info!("{security}");
    } else {
        tracing::warn!("{security}");
    }
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("cannot install the Ctrl-C handler")?;
    crate::run::run(&cfg, &stop)
}

/// Read the detector parameters from the `[detector]` table of a TOML file
/// (other tables belong to the rest of the agent's configuration).
pub fn load_detector_config(path: &Path) -> anyhow::Result<DetectorConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not valid TOML", path.display()))?;
    let cfg = match table.get("detector") {
        None => DetectorConfig::default(),
        Some(v) => v
            .clone()
            .try_into::<DetectorConfig>()
            .with_context(|| format!("{}: [detector]", path.display()))?,
    };
    cfg.validate().with_context(|| path.display().to_string())?;
    Ok(cfg)
}

/// Run `detect`, writing JSON lines to `out`. `Ok(false)` when some file
/// could not be read (each has an `error` line; the others were processed).
pub fn run_detect(args: &DetectArgs, out: &mut impl Write) -> anyhow::Result<bool> {
    let cfg = match &args.config {
        Some(p) => load_detector_config(p)?,
        None => DetectorConfig::default(),
    };
    if let Some(dir) = &args.overlay {
        if dir.exists() && !dir.is_dir() {
            bail!("--overlay {}: not a directory", dir.display());
        }
        std::fs::create_dir_all(dir).with_context(|| format!("--overlay {}", dir.display()))?;
    }
    let mut det = Detector::new(cfg)?;
    if let Some(a) = args.row_angle {
        let p = AnglePrior::new(a, args.row_angle_tol)
            .map_err(|e| anyhow::anyhow!("--row-angle / --row-angle-tol: {e}"))?;
        det.set_prior(Some(p))?;
    }
    let mut all_ok = true;
    for path in &args.images {
        let file = path.display().to_string();
        let line = match load::load_image(path) {
            Err(e) => {
                all_ok = false;
                DetectLine {
                    file,
                    found: None,
                    x_px: None,
                    angle_deg: None,
                    width_px: None,
                    confidence: None,
                    rows_in_view: None,
                    ms: None,
                    grey: None,
                    unusable: None,
                    error: Some(e.to_string()),
                }
            }
            Ok(img) => {
                let t = Instant::now();
                let d = det.detect_image(&img);
                let ms = t.elapsed().as_secs_f64() * 1e3;
                let target = d.target_row();
                if let Some(dir) = &args.overlay {
                    let mut rgb = img.to_rgb8();
                    overlay::draw_detection(&mut rgb, d);
                    let name = path.file_stem().unwrap_or_default().to_string_lossy();
                    let dst = dir.join(format!("{name}.overlay.png"));
                    rgb.save(&dst)
                        .with_context(|| format!("cannot write {}", dst.display()))?;
                }
                DetectLine {
                    file,
                    found: Some(target.is_some()),
                    x_px: target.map(|r| round(r.midline.x_px, 2)),
                    angle_deg: target.map(|r| round(r.midline.angle_deg, 3)),
                    width_px: target.map(|r| round(r.width_px as f64, 2)),
                    confidence: target.map(|r| round(r.confidence as f64, 3)),
                    rows_in_view: Some(d.rows.len()),
                    ms: Some(round(ms, 3)),
                    grey: Some(d.grey),
                    unusable: d.unusable.map(|u| u.to_string()),
                    error: None,
                }
            }
        };
        serde_json::to_writer(&mut *out, &line)?;
        writeln!(out)?;
    }
    Ok(all_ok)
}

fn round(v: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (v * s).round() / s
}
