//! `sitl-bench` and `ardupilot-bench` refuse bad flags with the flag named,
//! before they start anything.

use std::process::Command;

fn bench(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sitl-bench"))
        .args(args)
        .output()
        .expect("sitl-bench runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_flags_are_named() {
    let (code, err) = bench(&["--speed", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--speed must be in (0, 100]"), "{err}");
    let (code, err) = bench(&["--vision", "maybe"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--vision") && err.contains("maybe"), "{err}");
    let (code, err) = bench(&[
        "--scenario",
        "/nonexistent/scenario.toml",
        "--timeout-s",
        "5",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("/nonexistent/scenario.toml"), "{err}");
}

#[test]
fn bad_fleet_flags_are_named_before_anything_flies() {
    for (args, want) in [
        (&["--fleet", "0"][..], "--fleet must be 1 to 64"),
        (&["--fleet", "65"][..], "--fleet must be 1 to 64"),
        (&["--fleet", "-1"][..], "-1"),
        (
            &["--fleet", "3", "--fleet-kill", "4"][..],
            "--fleet-kill must name one of the 3",
        ),
        (
            &["--fleet", "3", "--fleet-kill", "0"][..],
            "--fleet-kill must name one of the 3",
        ),
        (
            &["--fleet", "3", "--fleet-rows", "0"][..],
            "--fleet-rows must be 1 to 50",
        ),
        (
            &["--fleet", "3", "--fleet-rows", "1000000"][..],
            "--fleet-rows must be 1 to 50",
        ),
        (&["--fleet-kill", "1"][..], "--fleet"),
        (&["--fleet", "2", "--sweep", "2"][..], "--sweep"),
        (
            &["--fleet", "2", "--gcs-bin", "/nonexistent/rowpilot-gcs"][..],
            "/nonexistent/rowpilot-gcs: no such file",
        ),
    ] {
        let (c, err) = bench(args);
        assert_eq!(c, 2, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

#[test]
fn bad_sweep_flags_are_named_before_anything_flies() {
    for (args, code, want) in [
        (
            &["--sweep", "0"][..],
            2,
            "--sweep must be between 1 and 10000",
        ),
        (
            &["--sweep", "99999999"][..],
            2,
            "--sweep must be between 1 and 10000",
        ),
        (&["--sweep", "-3"][..], 2, "-3"),
        (&["--sweep", "many"][..], 2, "--sweep"),
        (
            &["--sweep", "2", "--scenario", "x.toml"][..],
            2,
            "--scenario",
        ),
        (&["--sweep", "2", "--vision", "off"][..], 2, "--vision"),
        (&["--sweep-seed", "3"][..], 2, "--sweep"),
        (
            &["--sweep", "2", "--sweep-seed", "1e99"][..],
            2,
            "--sweep-seed",
        ),
        (
            &["--sweep", "2", "--sweep-off-rows", "0"][..],
            2,
            "--sweep-off-rows must be at least 1",
        ),
        (
            &["--sweep", "2", "--sweep-on-rows", "0"][..],
            2,
            "--sweep-on-rows must be at least 1",
        ),
        (&["--sweep-on-rows", "1"][..], 2, "--sweep"),
        (&["--sweep", "2", "--sweep-on-rows", "-1"][..], 2, "-1"),
        (
            &["--sweep", "2", "--speed", "1e308"][..],
            2,
            "--speed must be in (0, 100]",
        ),
        (&["--guidance-law", "lqr"][..], 2, "lqr"),
        (&["--sweep-from", "4"][..], 2, "--sweep"),
        (&["--sweep", "2", "--sweep-from", "-1"][..], 2, "-1"),
        (
            &["--sweep", "2", "--sweep-from", "4294967295"][..],
            2,
            "runs past the last draw there is",
        ),
    ] {
        let (c, err) = bench(args);
        assert_eq!(c, code, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    // A sweep directory that cannot be made is named, and nothing flies.
    let file = tempfile::NamedTempFile::new().unwrap();
    let dir = file.path().join("sub");
    let (c, err) = bench(&["--sweep", "1", "--sweep-dir", dir.to_str().unwrap()]);
    assert_eq!(c, 1, "{err}");
    assert!(err.contains("cannot create the sweep directory"), "{err}");
}

#[test]
fn ardupilot_bench_names_a_bad_draw_count_before_anything_flies() {
    for (args, want) in [
        (
            &["--draws", "0"][..],
            "--draws must be between 1 and 200, got 0",
        ),
        (
            &["--draws", "100000"][..],
            "--draws must be between 1 and 200",
        ),
        (&["--draws", "-1"][..], "-1"),
        (&["--seed", "x"][..], "--seed"),
        (
            &["--from", "199", "--draws", "2"][..],
            "--from 199 with --draws 2 goes past draw 200",
        ),
        (&["--from", "4294967295"][..], "goes past draw 200"),
        (&["--from", "-3"][..], "-3"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_ardupilot-bench"))
            .args(args)
            .output()
            .expect("ardupilot-bench runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
