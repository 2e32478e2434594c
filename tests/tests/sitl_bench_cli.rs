//! `sitl-bench` refuses bad flags with the flag named, before it starts
//! anything.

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
