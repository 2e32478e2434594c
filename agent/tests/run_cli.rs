//! `rowpilot-agent run` refuses bad input before it opens anything: the
//! real binary with an unknown field in its configuration file, a bad value,
//! a missing file, a bad `--vehicle` and a bad `--mavlink` each exits
//! non-zero at once with a message naming the field. Good input (which
//! would run until Ctrl-C) is checked through the library's
//! `RunArgs::config()`: the example file parses to the defaults and the
//! flags override the file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use clap::Parser;
use rowpilot_agent::cli::{Cli, Command as Sub, RunArgs};
use rowpilot_agent::config::AgentConfig;

fn example() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("agent.example.toml")
}

/// Runs the binary with `args`, killing it if it is still running after
/// 20 s (it must fail at once on bad input).
fn run(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rowpilot-agent"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn rowpilot-agent");
    let end = Instant::now() + Duration::from_secs(20);
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if Instant::now() > end {
            child.kill().unwrap();
            let out = child.wait_with_output().unwrap();
            panic!(
                "rowpilot-agent {args:?} still running after 20 s: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The run failed with exit status 2 and its stderr names every one of
/// `words`.
fn refused(args: &[&str], words: &[&str]) -> String {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.starts_with("rowpilot-agent run: "), "{err}");
    for w in words {
        assert!(err.contains(w), "{args:?}: {w:?} not in {err:?}");
    }
    err
}

#[test]
fn a_bad_configuration_file_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let unknown = dir.path().join("unknown.toml");
    std::fs::write(&unknown, "[safety]\nspeed = 3.0\n").unwrap();
    let p = unknown.to_str().unwrap();
    refused(&["run", "--config", p], &["unknown field", "speed", p]);

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[safety]\nsetpoint_hz = 1.0\n").unwrap();
    refused(
        &["run", "--config", bad.to_str().unwrap()],
        &["safety.setpoint_hz", "2"],
    );

    let gains = dir.path().join("gains.toml");
    std::fs::write(&gains, "[guidance]\nki = -0.1\n").unwrap();
    refused(
        &["run", "--config", gains.to_str().unwrap()],
        &["guidance.ki"],
    );

    let missing = dir.path().join("nope.toml");
    refused(
        &["run", "--config", missing.to_str().unwrap()],
        &["cannot read", "nope.toml"],
    );
}

#[test]
fn bad_flags_are_refused_naming_the_field() {
    let e = refused(&["run", "--vehicle", "a/b"], &["vehicle", "a/b"]);
    assert!(e.contains("flags"), "{e}");
    refused(&["run", "--vehicle", "sim"], &["vehicle", "reserved"]);
    refused(
        &["run", "--mavlink", "tcpin:127.0.0.1:14540"],
        &["mavlink.url", "tcpin:127.0.0.1:14540", "not supported"],
    );
    refused(
        &["run", "--mavlink", "tcp:0.0.0.0:5760"],
        &["mavlink.url", "the autopilot's address"],
    );
    refused(
        &["run", "--mavlink", "udpin:0.0.0.0:notaport"],
        &["mavlink.url", "notaport"],
    );
    refused(
        &["run", "--mavlink", "14540"],
        &["mavlink.url", "no scheme"],
    );
    refused(
        &[
            "run",
            "--config",
            example().to_str().unwrap(),
            "--zenoh-connect",
            "udp/1",
        ],
        &["zenoh", "udp/1"],
    );
}

#[test]
fn the_example_parses_and_flags_override_it() {
    let args = RunArgs {
        config: Some(example()),
        vehicle: None,
        mavlink: None,
        zenoh_connect: Vec::new(),
        zenoh_listen: Vec::new(),
    };
    assert_eq!(args.config().unwrap(), AgentConfig::default());

    let cli = Cli::try_parse_from([
        "rowpilot-agent",
        "run",
        "--config",
        example().to_str().unwrap(),
        "--vehicle",
        "uav-7",
        "--mavlink",
        "serial:/dev/ttyS1:921600",
        "--zenoh-connect",
        "tcp/10.0.0.2:7447",
        "--zenoh-connect",
        "tcp/10.0.0.3:7447",
        "--zenoh-listen",
        "tcp/0.0.0.0:7448",
    ])
    .unwrap();
    let Sub::Run(args) = cli.command else {
        panic!("not run")
    };
    let c = args.config().unwrap();
    assert_eq!(c.vehicle, "uav-7");
    assert_eq!(
        c.vehicle_id().key(rowpilot_core::Topic::Mission),
        "rowpilot/uav-7/mission"
    );
    assert_eq!(c.mavlink.url, "serial:/dev/ttyS1:921600");
    assert_eq!(c.zenoh.connect, ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]);
    assert_eq!(c.zenoh.listen, ["tcp/0.0.0.0:7448"]);
    // Everything else is the file's.
    let d = AgentConfig::default();
    assert_eq!(
        (c.guidance, c.safety, c.corrections),
        (d.guidance, d.safety, d.corrections)
    );

    // No file: the defaults, which fly the SITL.
    let none = RunArgs {
        config: None,
        ..args
    };
    assert_eq!(none.config().unwrap().vehicle, "uav-7");
    assert_eq!(
        none.config().unwrap().mavlink.url,
        "serial:/dev/ttyS1:921600"
    );
}
