//! The build's identity for a recording's `formation.build` metadata: the git commit (when the
//! source is a git checkout; `unknown` in a tarball or a copy without `.git`), the compiler and
//! the target. Nothing here may fail the build.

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
}
