//! The bench carries the runtime (`bench plant`, `bench agent`, `bench supervisor`), so its
//! executable is linked at a fixed address on Linux, as the `supervisor` is (see
//! `supervisor/build.rs`): its plant and agent processes then share the image's relocated
//! pages instead of each writing private copies of them, and measure the memory a run of the
//! supervisor has.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    if target.contains("-linux-") {
        println!("cargo:rustc-link-arg-bins=-no-pie");
    }
}
