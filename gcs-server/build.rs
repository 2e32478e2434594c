//! Embeds the browser UI in release builds when it is built: with
//! `web/dist/index.html` present at build time, `cfg(embedded_web)` is set
//! and the binary carries the files (rust-embed), so it is self-contained.
//! Debug builds, and release builds without a built UI, serve `--web DIR`
//! from disk only.

use std::path::Path;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(embedded_web)");
    println!("cargo::rerun-if-changed=../web/dist");
    let release = std::env::var("PROFILE").is_ok_and(|p| p == "release");
    let built = Path::new("../web/dist/index.html").is_file();
    if release && built {
        println!("cargo::rustc-cfg=embedded_web");
    } else if release {
        println!(
            "cargo::warning=web/dist is not built (cd web && npm ci && npm run build): this binary serves the UI only from --web DIR"
        );
    }
}
