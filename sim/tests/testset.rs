//! The test set as the accuracy test sees it: determinism, the statistics
//! of the scene distribution, the files on disk and the command line.

use std::collections::BTreeSet;

use clap::Parser;
use rowpilot_sim::cli::{run, Cli};
use rowpilot_sim::testset::{sample, scene, write_set, Entry};

#[test]
fn samples_are_deterministic_and_independent() {
    let a = sample(7, 3);
    let b = sample(7, 3);
    assert_eq!(a.image.as_bytes(), b.image.as_bytes());
    assert_eq!(a.truth, b.truth);
    let c = sample(7, 4);
    assert_ne!(a.image.as_bytes(), c.image.as_bytes());
    assert_eq!(a.truth.index, 3);
    assert_eq!(
        (a.image.width(), a.image.height()),
        (a.truth.width, a.truth.height)
    );
}

#[test]
fn set_statistics_cover_the_distribution() {
    let n = 200;
    let truths: Vec<_> = (0..n).map(|i| scene(5, i).truth).collect();
    let negatives = truths.iter().filter(|t| t.target.is_none()).count();
    assert!((14..=48).contains(&negatives), "negatives {negatives}/200");
    let sizes: BTreeSet<_> = truths.iter().map(|t| (t.width, t.height)).collect();
    assert_eq!(sizes.len(), 5, "{sizes:?}");
    let vga = truths.iter().filter(|t| t.width == 640).count();
    assert!(vga > n as usize / 4, "640x480 should dominate: {vga}");
    let polarities: BTreeSet<_> = truths.iter().map(|t| t.meta.polarity.as_str()).collect();
    assert_eq!(polarities.len(), 2, "{polarities:?}");
    // Reverse polarity in thermal: panels colder than the ground, shown
    // white-hot (or hotter, shown black-hot).
    assert!(truths
        .iter()
        .any(|t| t.meta.modality.starts_with("thermal") && t.meta.polarity == "bright-rows"));
    assert!(truths
        .iter()
        .any(|t| t.meta.modality.starts_with("thermal") && t.meta.polarity == "dark-rows"));
    let thermal = truths.iter().filter(|t| t.meta.modality != "rgb").count();
    assert!((60..=120).contains(&thermal), "thermal {thermal}/200");
    let formats: BTreeSet<_> = truths.iter().map(|t| t.meta.file_format.as_str()).collect();
    assert!(
        formats.is_superset(&["png", "jpeg", "png16"].into()),
        "{formats:?}"
    );
    let positives: Vec<_> = truths.iter().filter(|t| t.target.is_some()).collect();
    let ends = positives.iter().filter(|t| t.meta.row_end_in_view).count();
    assert!(
        ends * 100 >= positives.len() * 10,
        "row ends {ends}/{}",
        positives.len()
    );
    assert!(positives.iter().any(|t| t.ambiguous));
    assert!(positives
        .iter()
        .any(|t| t.meta.yaw_rel_row_deg.abs() > 30.0));
    assert!(positives
        .iter()
        .all(|t| t.meta.yaw_rel_row_deg.abs() <= 60.0));
    assert!(positives.iter().all(|t| (1..=6).contains(&t.rows.len())));
    let kinds: BTreeSet<_> = truths
        .iter()
        .flat_map(|t| t.meta.distractors.clone())
        .collect();
    eprintln!(
        "negatives {negatives}, thermal {thermal}, 640x480 {vga}, row ends {ends}/{}, \
         ambiguous {}, formats {formats:?}, kinds {kinds:?}, bright {}",
        positives.len(),
        positives.iter().filter(|t| t.ambiguous).count(),
        truths
            .iter()
            .filter(|t| t.meta.polarity == "bright-rows")
            .count()
    );
    for k in ["road", "fence", "tree-shadow", "track", "glare"] {
        assert!(kinds.contains(k), "no {k} in {kinds:?}");
    }
}

#[test]
fn a_written_set_has_its_files_and_truth() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("set");
    run(Cli::try_parse_from(
        ["rowpilot-sim", "render-set", "--seed", "2", "--count", "4"]
            .into_iter()
            .chain([out.to_str().unwrap()]),
    )
    .unwrap())
    .unwrap();
    let entries: Vec<Entry> =
        serde_json::from_slice(&std::fs::read(out.join("truth.json")).unwrap()).unwrap();
    assert_eq!(entries.len(), 4);
    for (i, e) in entries.iter().enumerate() {
        assert_eq!(e.truth.index, i as u64);
        let img = image::open(out.join(&e.file)).unwrap();
        assert_eq!((img.width(), img.height()), (e.truth.width, e.truth.height));
        // The file holds what sample() returns.
        let s = sample(2, i as u64);
        assert_eq!(img.as_bytes(), s.image.as_bytes(), "{}", e.file);
    }
}

#[test]
fn bad_arguments_are_named() {
    let parse = |args: &[&str]| {
        Cli::try_parse_from(["rowpilot-sim"].iter().chain(args))
            .map_err(|e| e.to_string())
            .and_then(|c| run(c).map_err(|e| format!("{e:#}")))
    };
    let err = parse(&["render-set", "--count", "0", "/tmp/x"]).unwrap_err();
    assert!(err.contains("--count"), "{err}");
    let err = parse(&["render-set", "--count", "100001", "/tmp/x"]).unwrap_err();
    assert!(err.contains("--count"), "{err}");
    let err = parse(&["render-set", "--count", "3"]).unwrap_err();
    assert!(err.contains("DIR"), "{err}");
    let file = tempfile::NamedTempFile::new().unwrap();
    let path = file.path().to_str().unwrap().to_string();
    let err = parse(&["render-set", "--count", "3", &path]).unwrap_err();
    assert!(
        err.contains("DIR") && err.contains(&path) && err.contains("file"),
        "{err}"
    );
    // The library refuses the same, for callers that skip the CLI.
    let err = write_set(file.path(), 1, 1).unwrap_err().to_string();
    assert!(err.contains("not a directory"), "{err}");
    let err = write_set(std::path::Path::new("/tmp"), 1, 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("count"), "{err}");
}

#[test]
fn the_binary_exits_non_zero_on_bad_arguments() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rowpilot-sim"))
        .args(["render-set", "--count", "0", "/tmp/never"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--count"));
}
