//! The build's identity for a recording's `formation.build` metadata: the git commit (when the
//! source is a git checkout; `unknown` in a tarball or a copy without `.git`), the compiler and
//! the target. Nothing here may fail the build.
//!
//! On Linux the `supervisor` executable is linked at a fixed address (`-no-pie`). Every plant
//! and agent of a run is this image, and a position-independent one is relocated in each
//! process at its start: the loader writes its 30 000 relocations into private copies of half a
//! megabyte of pages. Linked at a fixed address, those pages stay the file's, shared by every
//! process: an agent's PSS was 632 KiB instead of 1153 KiB at n = 1024. The code stays
//! position independent; only the executable's own base address is no longer randomized.

use std::process::Command;

fn output(program: &str, args: &[&str]) -> Option<String> {
    let out = Command::new(program).args(args).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8(out.stdout).ok()?;
    let text = text.trim();
    (!text.is_empty()).then(|| text.to_string())
}

fn main() {
    let commit = output("git", &["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".to_string());
    // Rebuild when the checkout moves (HEAD's log grows with every commit and checkout).
    if let Some(dir) = output("git", &["rev-parse", "--git-dir"]) {
        for file in ["HEAD", "logs/HEAD"] {
            let path = std::path::Path::new(&dir).join(file);
            if path.exists() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".to_string());
    let rustc_version = output(&rustc, &["--version"]).unwrap_or_else(|| "unknown".to_string());
    let target = std::env::var("TARGET").unwrap_or_else(|_| "unknown".to_string());
    println!("cargo:rustc-env=FORMATION_GIT_COMMIT={commit}");
    println!("cargo:rustc-env=FORMATION_RUSTC={rustc_version}");
    println!("cargo:rustc-env=FORMATION_TARGET={target}");
    if target.contains("-linux-") {
        println!("cargo:rustc-link-arg-bins=-no-pie");
    }
}
