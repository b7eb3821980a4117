//! On Linux the `supervisor` executable is linked at a fixed address (`-no-pie`). Every plant
//! and agent of a run is this image, and a position-independent one is relocated in each
//! process at its start: the loader writes its 30 000 relocations into private copies of half a
//! megabyte of pages. Linked at a fixed address, those pages stay the file's, shared by every
//! process: an agent's PSS was 632 KiB instead of 1153 KiB at n = 1024. The code stays
//! position independent; only the executable's own base address is no longer randomized.
//! (The build's identity that a recording carries is the `recording` crate's `build.rs`.)

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_else(|_| "unknown".to_string());
    if target.contains("-linux-") {
        println!("cargo:rustc-link-arg-bins=-no-pie");
    }
}
