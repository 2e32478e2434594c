//! The `rowpilot-sim` command line: argument parsing (clap) and dispatch to
//! the library. `main.rs` only parses and reports; everything testable is
//! here.
//!
//! `camera` is the downward camera alone, for another autopilot's SITL
//! ([`crate::external`]): ArduPilot's firmware flies, this renders the
//! scenario's plant under it and publishes as `run` does.
//!
//! `run` is the SITL vehicle itself: the scenario's [`Sitl`] under the
//! PX4-like [`Autopilot`], served over MAVLink/UDP by [`MavlinkLink`] and
//! paced at `--speed` times real time, until Ctrl-C or `--duration-s` of sim
//! time. Its loop is [`MavlinkLink::run`]'s (service the links, step the
//! autopilot by [`LOOP_STEP_S`], pace) with the truth log sampled in between,
//! which `run` has no hook for, and the Zenoh feed ([`SimFeed`]: camera
//! frames and truth) observing every pass.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use rowpilot_bus::BusConfig;
use rowpilot_core::protocol::VehicleId;

use crate::autopilot::Autopilot;
use crate::external::{self, AutopilotUrl};
use crate::feed::{FeedConfig, FeedReport, FramePacing, SimFeed, DEFAULT_VEHICLE};
use crate::mavlink_link::{Endpoint, LinkConfig, MavlinkLink, LOOP_STEP_S};
use crate::scenario::{CameraFormat, Scenario, ScenarioError};
use crate::sitl::{Pacer, Sitl};
use crate::testset::{self, MAX_COUNT};
use crate::truth::TruthLog;

/// Fastest `--speed`: past it the loop's own cost (a few hundred
/// microseconds per 10 ms of sim time) is what limits, and the MAVLink
/// streams would run at thousands of datagrams per wall second.
pub const MAX_SPEED: f64 = 100.0;

/// Rate of the truth log's lines, in sim time [Hz].
pub const TRUTH_LOG_RATE_HZ: f64 = 10.0;

/// Where the SITL's Zenoh peer listens when no `--zenoh-listen` is given:
/// the agent's and the ground station's default `connect`.
pub const DEFAULT_ZENOH_LISTEN: &str = "tcp/127.0.0.1:7447";

/// Tolerance on sim-time comparisons (sums of controller periods).
const TIME_EPS_S: f64 = 1e-9;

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
    /// Fly the SITL vehicle of a scenario, served over MAVLink/UDP like PX4
    /// SITL, until Ctrl-C or --duration-s.
    // Boxed: the run's flags are most of the enum's size.
    Run(Box<RunArgs>),
    /// Render the scenario's camera under an external autopilot's SITL
    /// (ArduPilot's own firmware) from its true pose, and publish the frames
    /// on Zenoh as `run` does, until Ctrl-C.
    Camera(Box<CameraArgs>),
}

#[derive(Debug, Clone, Args)]
pub struct CameraArgs {
    /// Scenario file: its true plant, camera and start (the external
    /// SITL's home must be the start: see docs/sim.md).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// The external SITL's MAVLink: udpin:HOST:PORT (where it sends) or
    /// tcp:HOST:PORT (one of its TCP serial ports).
    #[arg(long, value_name = "URL", value_parser = parse_autopilot_url)]
    pub mavlink: AutopilotUrl,
    /// Vehicle id in the Zenoh keys (rowpilot/<ID>/camera).
    #[arg(long, value_name = "ID", default_value = DEFAULT_VEHICLE, value_parser = parse_vehicle)]
    pub vehicle: VehicleId,
    /// Zenoh endpoint to listen on, tcp/<host>:<port>; repeatable.
    /// Default: tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoint (peer or router) to connect to; repeatable.
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub zenoh_connect: Vec<String>,
    /// Pixel layout of the frames: rgb8 or gray8 (default: the scenario's).
    #[arg(long, value_enum, value_name = "FORMAT")]
    pub camera_format: Option<CameraFormat>,
}

/// The feed of `run` and `camera` alike: the Zenoh flags (listening on
/// [`DEFAULT_ZENOH_LISTEN`] when none is given) and what to publish.
fn feed_config(
    vehicle: &VehicleId,
    listen: &[String],
    connect: &[String],
    camera: bool,
    format: CameraFormat,
    pacing: FramePacing,
) -> FeedConfig {
    let listen = if listen.is_empty() {
        vec![DEFAULT_ZENOH_LISTEN.to_string()]
    } else {
        listen.to_vec()
    };
    FeedConfig {
        vehicle: vehicle.clone(),
        bus: BusConfig {
            listen,
            connect: connect.to_vec(),
            ..BusConfig::default()
        },
        camera,
        format,
        pacing,
    }
}

fn parse_autopilot_url(s: &str) -> Result<AutopilotUrl, String> {
    AutopilotUrl::parse(s)
}

impl CameraArgs {
    /// The Zenoh session and what to publish (frames and truth).
    pub fn feed_config(&self, scenario: &Scenario) -> FeedConfig {
        feed_config(
            &self.vehicle,
            &self.zenoh_listen,
            &self.zenoh_connect,
            true,
            self.camera_format.unwrap_or(scenario.camera.format),
            // The external SITL runs on its own clock: nothing to hold.
            FramePacing::Drop,
        )
    }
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

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    /// Scenario file (TOML; see sim/scenarios/example.toml).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Sim time per wall time, > 0 and <= 100 (20: twenty times real time).
    #[arg(
        long,
        value_name = "N",
        default_value_t = 1.0,
        value_parser = parse_speed,
        allow_negative_numbers = true
    )]
    pub speed: f64,
    /// Write the ground truth as CSV to FILE, 10 lines per sim second.
    #[arg(long, value_name = "FILE")]
    pub truth_log: Option<PathBuf>,
    /// Where the offboard MAVLink link listens (PX4 SITL: 14580; port 0
    /// picks a free one).
    #[arg(long, value_name = "ADDR", default_value = "0.0.0.0:14580")]
    pub mavlink_bind: SocketAddr,
    /// Where the offboard link sends until a peer speaks (where MAVSDK or
    /// the agent listens).
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:14540")]
    pub mavlink_remote: SocketAddr,
    /// Where the ground-station link sends (it listens on 0.0.0.0:18570,
    /// as PX4 SITL).
    #[arg(
        long,
        value_name = "ADDR",
        default_value = "127.0.0.1:14550",
        conflicts_with = "no_gcs"
    )]
    pub gcs_remote: SocketAddr,
    /// Run without the ground-station link.
    #[arg(long)]
    pub no_gcs: bool,
    /// Stop after S seconds of sim time (> 0); without it, run until Ctrl-C.
    #[arg(
        long,
        value_name = "S",
        value_parser = parse_duration,
        allow_negative_numbers = true
    )]
    pub duration_s: Option<f64>,
    /// Vehicle id in the Zenoh keys: frames go out on
    /// rowpilot/<ID>/camera (letters, digits, '-', '_'; not "sim").
    #[arg(long, value_name = "ID", default_value = DEFAULT_VEHICLE, value_parser = parse_vehicle)]
    pub vehicle: VehicleId,
    /// Zenoh endpoint to listen on, tcp/<host>:<port>; repeatable.
    /// Default: tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoint (peer or router) to connect to, tcp/<host>:<port>;
    /// repeatable.
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub zenoh_connect: Vec<String>,
    /// Publish no camera frames (the truth still goes out).
    #[arg(long)]
    pub no_camera: bool,
    /// Pixel layout of the frames: rgb8 or gray8 (default: the scenario's
    /// camera.format, rgb8 unless it says otherwise).
    #[arg(long, value_enum, value_name = "FORMAT", conflicts_with = "no_camera")]
    pub camera_format: Option<CameraFormat>,
    /// drop: a frame due while the last one renders is dropped, the loop
    /// keeps its pace (a real camera); lockstep: the loop waits for every
    /// frame, running slower than --speed when rendering cannot keep up
    /// (benches that must measure the guidance, not this machine).
    #[arg(
        long,
        value_enum,
        value_name = "PACING",
        default_value = "drop",
        conflicts_with = "no_camera"
    )]
    pub frame_pacing: FramePacing,
}

fn parse_speed(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if v.is_finite() && v > 0.0 && v <= MAX_SPEED {
        Ok(v)
    } else {
        Err(format!("must be > 0 and <= {MAX_SPEED} (times real time)"))
    }
}

fn parse_duration(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err("must be a finite number of seconds > 0".into())
    }
}

fn parse_vehicle(s: &str) -> Result<VehicleId, String> {
    VehicleId::new(s).map_err(|e| e.to_string())
}

fn parse_endpoint(s: &str) -> Result<String, String> {
    let port_ok = s
        .rsplit_once(':')
        .is_some_and(|(_, port)| port.parse::<u16>().is_ok());
    BusConfig::peer(&[s], &[])
        .validate()
        .map_err(|_| format!("{s:?} is not a tcp/<host>:<port> endpoint"))?;
    if port_ok {
        Ok(s.to_string())
    } else {
        Err(format!("{s:?} has no port number 0..65535"))
    }
}

impl RunArgs {
    /// The arguments of `run --scenario <scenario>` with every other flag
    /// at its default, for callers in code (tests, the bench) that then
    /// change the fields they need.
    pub fn new(scenario: impl Into<PathBuf>) -> Self {
        let Command::Run(mut a) =
            Cli::parse_from(["rowpilot-sim", "run", "--scenario", "-"]).command
        else {
            unreachable!("`run` parses as the run command")
        };
        a.scenario = scenario.into();
        *a
    }

    /// The Zenoh session and what to publish, for `scenario`.
    pub fn feed_config(&self, scenario: &Scenario) -> FeedConfig {
        feed_config(
            &self.vehicle,
            &self.zenoh_listen,
            &self.zenoh_connect,
            !self.no_camera,
            self.camera_format.unwrap_or(scenario.camera.format),
            self.frame_pacing,
        )
    }

    /// The links asked for: PX4 SITL's with the addresses given.
    pub fn link_config(&self) -> LinkConfig {
        let default = LinkConfig::default();
        LinkConfig {
            offboard: Endpoint {
                bind: self.mavlink_bind,
                remote: self.mavlink_remote,
            },
            gcs: if self.no_gcs {
                None
            } else {
                default.gcs.map(|g| Endpoint {
                    bind: g.bind,
                    remote: self.gcs_remote,
                })
            },
            ..default
        }
    }
}

/// What a finished `run` did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    /// Sim time reached [s].
    pub sim_s: f64,
    /// Wall time of the loop [s].
    pub wall_s: f64,
    /// Sim seconds per wall second, as measured by the pacer.
    pub real_time_factor: Option<f64>,
    /// Times the loop fell so far behind that its schedule was moved.
    pub slips: u64,
    /// Records written to the truth log (header not counted).
    pub truth_lines: u64,
    /// The address the offboard link listened on.
    pub offboard_addr: SocketAddr,
    /// What went out on Zenoh: frames (due, dropped, published, render
    /// times) and truth messages.
    pub feed: FeedReport,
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
        Command::Camera(a) => {
            let scenario = load_scenario(&a.scenario)?;
            let stop = ctrl_c_stop()?;
            let r = external::run_camera(&scenario, &a.mavlink, &a.feed_config(&scenario), &stop)?;
            eprintln!(
                "camera: {} true states from the autopilot, {} reboots; {} frames due, {} published, {} dropped; {} truth messages",
                r.poses,
                r.reboots,
                r.feed.frames_due,
                r.feed.frames_published,
                r.feed.frames_dropped,
                r.feed.truth_published
            );
            Ok(())
        }
        Command::Run(a) => {
            let stop = ctrl_c_stop()?;
            let r = run_sim(&a, &stop)?;
            let rtf = r
                .real_time_factor
                .map_or("n/a".into(), |f| format!("{f:.2}"));
            eprintln!(
                "stopped at sim {:.2} s after {:.2} s wall (real-time factor {rtf}, asked {}, {} slips){}",
                r.sim_s,
                r.wall_s,
                a.speed,
                r.slips,
                a.truth_log.as_ref().map_or(String::new(), |p| format!(
                    "; {} truth lines in {}",
                    r.truth_lines,
                    p.display()
                )),
            );
            let f = &r.feed;
            let ms = |v: Option<f64>| v.map_or("n/a".into(), |v| format!("{v:.1}"));
            if a.no_camera {
                eprintln!("zenoh: no camera; {} truth messages", f.truth_published);
            } else {
                eprintln!(
                    "zenoh: {} frames due, {} published, {} dropped (renderer busy); render {} ms p50, {} ms p95; {} truth messages",
                    f.frames_due,
                    f.frames_published,
                    f.frames_dropped,
                    ms(f.render_ms_p50),
                    ms(f.render_ms_p95),
                    f.truth_published,
                );
            }
            if let Some(e) = &f.first_error {
                eprintln!(
                    "warning: {} zenoh puts failed, the first: {e}",
                    f.publish_errors
                );
            }
            if r.real_time_factor.is_some_and(|f| f < 0.95 * a.speed) {
                eprintln!("warning: the loop ran slower than --speed {}", a.speed);
            }
            Ok(())
        }
    }
}

/// A stop flag set by Ctrl-C; a second Ctrl-C exits at once (the operator
/// does not want to wait).
fn ctrl_c_stop() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::Relaxed) {
            std::process::exit(130);
        }
    })
    .context("cannot install the Ctrl-C handler")?;
    Ok(stop)
}

/// The error for the operator: its chain of contexts joined with ": ",
/// without a backtrace, and without a cause whose text the message before
/// it already ends with (several of the library's errors print their
/// source in their own message and also hand it out as `source()`).
pub fn error_message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.is_empty() {
            out = text;
        } else if !out.ends_with(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
    }
    out
}

/// Reads the scenario; a refused value is reported with its field and the
/// file, an unreadable file with its path.
fn load_scenario(path: &std::path::Path) -> anyhow::Result<Scenario> {
    Scenario::from_file(path).map_err(|e| match e {
        ScenarioError::Read { .. } => anyhow::Error::new(e),
        e => anyhow::Error::new(e).context(format!("scenario file {}", path.display())),
    })
}

/// The `run` subcommand without its signal handler: flies `a.scenario`
/// served over MAVLink and publishing on Zenoh until `stop` is set or
/// `a.duration_s` of sim time has run, writing the truth log if asked.
pub fn run_sim(a: &RunArgs, stop: &AtomicBool) -> anyhow::Result<RunReport> {
    run_sim_with(a, stop, |_, _| {})
}

/// [`run_sim`], with `prepare` given the Sitl and the autopilot before the
/// first pass: how a test or the bench arms the vehicle, or changes a
/// parameter, in process instead of over MAVLink.
pub fn run_sim_with(
    a: &RunArgs,
    stop: &AtomicBool,
    prepare: impl FnOnce(&mut Sitl, &mut Autopilot),
) -> anyhow::Result<RunReport> {
    let scenario = load_scenario(&a.scenario)?;
    let mut sitl = Sitl::new(&scenario)
        .with_context(|| format!("cannot build the SITL of {}", a.scenario.display()))?;
    let mut autopilot = Autopilot::new(&sitl);
    prepare(&mut sitl, &mut autopilot);
    let mut truth = a
        .truth_log
        .as_ref()
        .map(TruthLog::create)
        .transpose()
        .context("--truth-log")?;
    let config = a.link_config();
    let mut link = MavlinkLink::bind(&config).context("MAVLink link")?;
    let offboard_addr = link
        .offboard_local_addr()
        .context("MAVLink offboard socket")?;
    let feed_config = a.feed_config(&scenario);
    let mut feed = SimFeed::start(&feed_config, &scenario).context("zenoh feed")?;
    eprintln!(
        "rowpilot-sim: {} at {}x; MAVLink offboard on {offboard_addr} -> {}, {}{}",
        a.scenario.display(),
        a.speed,
        config.offboard.remote,
        config.gcs.map_or("no GCS link".into(), |g| format!(
            "GCS on {} -> {}",
            g.bind, g.remote
        )),
        a.duration_s.map_or("; Ctrl-C stops".into(), |d| format!(
            "; for {d} s of sim time"
        )),
    );
    eprintln!(
        "rowpilot-sim: zenoh peer listening on {}{}; {}; truth on {} at {} Hz",
        feed_config.bus.listen.join(", "),
        if feed_config.bus.connect.is_empty() {
            String::new()
        } else {
            format!(", connecting to {}", feed_config.bus.connect.join(", "))
        },
        if feed_config.camera {
            let c = &scenario.camera;
            format!(
                "camera {}x{} {:?} at {} fps on {}",
                c.width,
                c.height,
                feed_config.format,
                c.fps,
                feed_config
                    .vehicle
                    .key(rowpilot_core::protocol::Topic::Camera)
            )
        } else {
            "no camera".into()
        },
        feed_config.vehicle.truth_key(),
        crate::feed::TRUTH_RATE_HZ,
    );

    let sample_s = 1.0 / TRUTH_LOG_RATE_HZ;
    let mut next_sample: u64 = 0;
    let mut truth_lines = 0;
    let mut pacer = Pacer::new(a.speed)?;
    let start = Instant::now();
    loop {
        let now = sitl.time_s();
        if stop.load(Ordering::Relaxed) || a.duration_s.is_some_and(|d| now + TIME_EPS_S >= d) {
            break;
        }
        if let Some(log) = &mut truth {
            if now + TIME_EPS_S >= next_sample as f64 * sample_s {
                log.write(&sitl.truth())?;
                truth_lines += 1;
                // Counted, not summed: the k-th line is at k / rate.
                next_sample = (now / sample_s + 1e-6).floor() as u64 + 1;
                if truth_lines % TRUTH_LOG_RATE_HZ as u64 == 0 {
                    // About once a sim second, so `tail -f` follows along.
                    log.flush()?;
                }
            }
        }
        // While a lockstep frame is awaited the clock stands, and the link is
        // served meanwhile (commands answered, HEARTBEATs in wall time).
        feed.observe(&sitl, &mut || link.service(&sitl, &mut autopilot));
        link.service(&sitl, &mut autopilot);
        autopilot.step(&mut sitl, LOOP_STEP_S);
        pacer.wait_until(sitl.time_s());
    }
    if let Some(log) = &mut truth {
        log.flush()?;
    }
    let sim_s = sitl.time_s();
    let wall_s = start.elapsed().as_secs_f64();
    let real_time_factor = pacer.real_time_factor(sim_s);
    let feed = feed.finish();
    Ok(RunReport {
        sim_s,
        wall_s,
        real_time_factor,
        slips: pacer.clock().slips(),
        truth_lines,
        offboard_addr,
        feed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("rowpilot-sim").chain(args.iter().copied()))
    }

    #[test]
    fn run_defaults_are_px4_sitls() {
        let Command::Run(a) = parse(&["run", "--scenario", "s.toml"]).unwrap().command else {
            panic!("not run");
        };
        assert_eq!(a.speed, 1.0);
        assert_eq!(a.duration_s, None);
        assert_eq!(a.truth_log, None);
        assert_eq!(a.link_config(), LinkConfig::default());
        let Command::Run(a) = parse(&["run", "--scenario", "s", "--no-gcs", "--speed", "100"])
            .unwrap()
            .command
        else {
            panic!("not run");
        };
        assert_eq!(a.link_config().gcs, None);
        assert_eq!(a.speed, 100.0);
    }

    #[test]
    fn zenoh_defaults_and_flags() {
        let scenario = Scenario::default();
        let a = RunArgs::new("s.toml");
        assert_eq!(a.scenario, PathBuf::from("s.toml"));
        let f = a.feed_config(&scenario);
        assert_eq!(f.vehicle.as_str(), "sitl");
        assert_eq!(f.bus.listen, vec![DEFAULT_ZENOH_LISTEN.to_string()]);
        assert!(f.bus.connect.is_empty());
        assert!(f.camera);
        assert_eq!(f.format, CameraFormat::Rgb8);
        let Command::Run(a) = parse(&[
            "run",
            "--scenario",
            "s",
            "--vehicle",
            "px4_1",
            "--zenoh-listen",
            "tcp/0.0.0.0:7500",
            "--zenoh-listen",
            "tcp/127.0.0.1:7501",
            "--zenoh-connect",
            "tcp/10.0.0.2:7447",
            "--camera-format",
            "gray8",
        ])
        .unwrap()
        .command
        else {
            panic!("not run");
        };
        let f = a.feed_config(&scenario);
        assert_eq!(f.vehicle.as_str(), "px4_1");
        assert_eq!(f.bus.listen, ["tcp/0.0.0.0:7500", "tcp/127.0.0.1:7501"]);
        assert_eq!(f.bus.connect, ["tcp/10.0.0.2:7447"]);
        assert_eq!(f.format, CameraFormat::Gray8);
        let Command::Run(a) = parse(&["run", "--scenario", "s", "--no-camera"])
            .unwrap()
            .command
        else {
            panic!("not run");
        };
        assert!(!a.feed_config(&scenario).camera);
        assert_eq!(
            RunArgs::new("s").feed_config(&scenario).pacing,
            FramePacing::Drop
        );
        let Command::Run(a) = parse(&["run", "--scenario", "s", "--frame-pacing", "lockstep"])
            .unwrap()
            .command
        else {
            panic!("not run");
        };
        assert_eq!(a.feed_config(&scenario).pacing, FramePacing::Lockstep);
        // The scenario's format unless the flag says otherwise.
        let mut gray = Scenario::default();
        gray.camera.format = CameraFormat::Gray8;
        assert_eq!(
            RunArgs::new("s").feed_config(&gray).format,
            CameraFormat::Gray8
        );
    }

    #[test]
    fn bad_run_arguments_are_refused_by_name() {
        for (args, name) in [
            (&["--speed", "0"][..], "--speed"),
            (&["--speed", "101"], "--speed"),
            (&["--speed", "nan"], "--speed"),
            (&["--speed", "-2"], "--speed"),
            (&["--duration-s", "-1"], "--duration-s"),
            (&["--mavlink-bind", "nowhere"], "--mavlink-bind"),
            (&["--no-gcs", "--gcs-remote", "127.0.0.1:1"], "--gcs-remote"),
            (&["--vehicle", "sim"], "--vehicle"),
            (&["--vehicle", "a/b"], "--vehicle"),
            (&["--vehicle", ""], "--vehicle"),
            (&["--zenoh-listen", "udp/127.0.0.1:7447"], "--zenoh-listen"),
            (&["--zenoh-listen", "tcp/127.0.0.1:99999"], "--zenoh-listen"),
            (&["--zenoh-connect", "tcp/localhost"], "--zenoh-connect"),
            (&["--zenoh-connect", "127.0.0.1:7447"], "--zenoh-connect"),
            (&["--camera-format", "jpeg"], "--camera-format"),
            (
                &["--no-camera", "--camera-format", "gray8"],
                "--camera-format",
            ),
            (&["--frame-pacing", "wait"], "--frame-pacing"),
            (&["--frame-pacing", ""], "--frame-pacing"),
            (
                &["--no-camera", "--frame-pacing", "lockstep"],
                "--frame-pacing",
            ),
        ] {
            let mut all = vec!["run", "--scenario", "s.toml"];
            all.extend_from_slice(args);
            let e = parse(&all).unwrap_err().to_string();
            assert!(e.contains(name), "{args:?}: {e}");
        }
        assert!(parse(&["run"])
            .unwrap_err()
            .to_string()
            .contains("--scenario"));
    }

    #[test]
    fn a_bad_scenario_is_reported_with_its_field_and_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, "[plant]\nrow_width_m = -3\n").unwrap();
        let e = format!("{:#}", load_scenario(&path).unwrap_err());
        assert!(
            e.contains("plant.row_width_m") && e.contains("bad.toml"),
            "{e}"
        );
        let missing = dir.path().join("missing.toml");
        let e = format!("{:#}", load_scenario(&missing).unwrap_err());
        assert!(e.contains("missing.toml"), "{e}");
    }

    #[test]
    fn error_messages_say_each_cause_once() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.toml");
        let e = load_scenario(&missing).unwrap_err();
        let m = error_message(&e);
        assert_eq!(m.matches("os error").count(), 1, "{m}");
        let e = anyhow::anyhow!("inner").context("middle").context("outer");
        assert_eq!(error_message(&e), "outer: middle: inner");
    }
}
