//! `rowpilot-agent detect` as a user runs it: the real binary over files on
//! disk, good and bad, checking each JSON line and the exit status.

use image::{DynamicImage, GrayImage, ImageBuffer, Luma};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn agent() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rowpilot-agent"))
}

/// A bright band with module frames on dark ground: x_mid 300, 80 px wide.
fn band(w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |x, y| {
        let inside = (x as f32 + 0.5 - 300.0).abs() < 40.0;
        Luma([match (inside, y % 40 < 2) {
            (true, false) => 190,
            (true, true) => 120,
            _ => 50 + ((x * 7 + y * 13) % 11) as u8,
        }])
    })
}

fn lines(out: &[u8]) -> Vec<Value> {
    String::from_utf8_lossy(out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l}: {e}")))
        .collect()
}

#[test]
fn good_and_bad_files_each_get_a_line_and_the_status_is_1() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = d.join("good.png");
    band(640, 480).save(&good).unwrap();
    // 16-bit thermal: the same band as centikelvin, 3 K warmer than ground.
    let raw: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(640, 480, |x, y| {
        let inside = (x as f32 + 0.5 - 300.0).abs() < 40.0;
        Luma([if inside && y % 40 >= 2 { 30300 } else { 30000 }])
    });
    let thermal = d.join("thermal16.png");
    DynamicImage::ImageLuma16(raw).save(&thermal).unwrap();
    std::fs::write(d.join("empty.png"), b"").unwrap();
    std::fs::write(d.join("text.png"), b"hello, not an image\n").unwrap();
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(d.join("truncated.png"), &bytes[..bytes.len() / 3]).unwrap();
    GrayImage::new(1, 1).save(d.join("one.png")).unwrap();
    GrayImage::from_pixel(320, 240, Luma([80]))
        .save(d.join("flat.jpg"))
        .unwrap();

    let names = [
        "good.png",
        "thermal16.png",
        "empty.png",
        "text.png",
        "truncated.png",
        "one.png",
        "missing.png",
        "flat.jpg",
    ];
    let overlay = d.join("overlay");
    let out = agent()
        .arg("detect")
        .arg("--overlay")
        .arg(&overlay)
        .args(names.iter().map(|n| d.join(n)))
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = lines(&out.stdout);
    assert_eq!(v.len(), names.len());
    for (line, name) in v.iter().zip(names) {
        assert!(line["file"].as_str().unwrap().ends_with(name));
    }
    for line in &v[..2] {
        assert_eq!(line["found"], true, "{line}");
        assert!(
            (line["x_px"].as_f64().unwrap() - 300.0).abs() < 1.0,
            "{line}"
        );
        assert!(line["angle_deg"].as_f64().unwrap().abs() < 0.5);
        assert!((line["width_px"].as_f64().unwrap() - 80.0).abs() < 2.0);
        assert!(line["ms"].as_f64().unwrap() >= 0.0);
        assert!(line["rows_in_view"].as_u64().unwrap() >= 1);
    }
    let err = |i: usize| {
        v[i]["error"]
            .as_str()
            .unwrap_or_else(|| panic!("{}", v[i]))
            .to_string()
    };
    assert!(err(2).contains("empty file"));
    assert!(err(3).contains("not a PNG, JPEG or TIFF"));
    assert!(err(4).contains("cannot decode"));
    assert!(err(5).contains("too small"));
    assert!(err(6).contains("cannot read"));
    assert_eq!(v[7]["found"], false);
    assert!(v[7].get("x_px").is_none());
    // Overlays for the decoded frames only.
    assert!(overlay.join("good.overlay.png").is_file());
    assert!(overlay.join("flat.overlay.png").is_file());
    assert!(!overlay.join("empty.overlay.png").exists());
}

#[test]
fn all_good_files_exit_0() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.png");
    band(640, 480).save(&p).unwrap();
    let out = agent().arg("detect").arg(&p).output().unwrap();
    assert!(out.status.success());
    assert_eq!(lines(&out.stdout)[0]["found"], true);
}

fn run_with_config(dir: &Path, text: &str) -> std::process::Output {
    let cfg = dir.join("agent.toml");
    std::fs::write(&cfg, text).unwrap();
    let img = dir.join("a.png");
    band(640, 480).save(&img).unwrap();
    agent()
        .arg("detect")
        .arg("--config")
        .arg(&cfg)
        .arg(&img)
        .output()
        .unwrap()
}

#[test]
fn a_bad_config_names_the_field_and_exits_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = run_with_config(dir.path(), "[detector]\nk_low = 3.0\n");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("k_low"));
    let out = run_with_config(dir.path(), "[detector]\nthreshold = 3\n");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("threshold"));
    let out = run_with_config(dir.path(), "[detector\n");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not valid TOML"));
    // A good config with other tables of the agent's file is accepted.
    let out = run_with_config(
        dir.path(),
        "[mavlink]\nurl = \"x\"\n[detector]\nk_low = 0.45\n",
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn no_image_is_a_usage_error() {
    let out = agent().arg("detect").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn the_row_angle_prior_restricts_and_bad_values_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.png");
    band(640, 480).save(&good).unwrap();
    // The band runs along image-up: a prior across it finds nothing.
    for (angle, tol, found) in [("0", "10", true), ("-85", "20", false), ("90", "30", false)] {
        let out = agent()
            .args(["detect", "--row-angle", angle, "--row-angle-tol", tol])
            .arg(&good)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let l = &lines(&out.stdout)[0];
        assert_eq!(l["found"], found, "{angle} {tol}: {l}");
        assert_eq!(l["grey"]["method"], "grey", "{l}");
    }
    for (angle, tol, what) in [
        ("0", "0", "tolerance"),
        ("0", "500", "tolerance"),
        ("NaN", "10", "angle"),
        ("inf", "10", "angle"),
    ] {
        let out = agent()
            .args(["detect", "--row-angle", angle, "--row-angle-tol", tol])
            .arg(&good)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{angle} {tol}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--row-angle") && err.contains(what), "{err}");
    }
    // A tolerance without an angle is a usage error.
    let out = agent()
        .args(["detect", "--row-angle-tol", "10"])
        .arg(&good)
        .output()
        .unwrap();
    assert!(!out.status.success());
}
