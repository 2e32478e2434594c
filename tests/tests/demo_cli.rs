//! `rowpilot-demo` refuses bad flags with the flag named, before it starts
//! anything, and never touches an existing database.

use std::process::Command;

fn demo(args: &[&str], env: Option<(&str, &str)>) -> (i32, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rowpilot-demo"));
    c.args(args);
    if let Some((k, v)) = env {
        c.env(k, v);
    }
    let out = c.output().expect("rowpilot-demo runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_flags_are_named_and_nothing_stored_is_touched() {
    let (code, err) = demo(&["--speed", "0"], None);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--speed must be in (0, 100]"), "{err}");
    let (code, err) = demo(&["--vehicle", "a b"], None);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--vehicle"), "{err}");
    let (code, err) = demo(&["--scenario", "/nonexistent/scenario.toml"], None);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("/nonexistent/scenario.toml"), "{err}");
    let (code, err) = demo(&["--extra-vehicles", "99"], None);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--extra-vehicles must be at most 15"), "{err}");
    let (code, err) = demo(&["--listen", "here"], None);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--listen"), "{err}");
    let (code, err) = demo(&[], Some(("ROWPILOT_DEMO_LISTEN", "nowhere")));
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("ROWPILOT_DEMO_LISTEN"), "{err}");

    // An existing database is refused, and left as it was.
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("mine.db");
    std::fs::write(&db, b"operator's data").unwrap();
    let (code, err) = demo(&["--db", db.to_str().unwrap()], None);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("the file exists"), "{err}");
    assert_eq!(std::fs::read(&db).unwrap(), b"operator's data");

    let empty = dir.path().join("ui");
    std::fs::create_dir(&empty).unwrap();
    let (code, err) = demo(&["--web", empty.to_str().unwrap()], None);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--web") && err.contains("index.html"), "{err}");
}
