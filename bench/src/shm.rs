//! Shared-memory files of the bench: where they live, how they are named, and the removal of
//! those that crashed runs left.
//!
//! The mappings themselves are [`platform::shm`]'s: a [`SharedMap`] of a type made of atomics
//! ([`platform::shared_struct!`]). The futex calls are the runtime's own (`wire::futex`), so the
//! floor measures the mechanism the runtime wakes its processes with.
//!
//! Every file this module names is `{PREFIX}{pid}_{seq}_{tag}`; [`clean_stale`] removes those
//! whose creating process no longer exists (runs that crashed).

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

pub use platform::shm::{CacheLine, MapError, SharedMap};
pub use wire::futex::{Woke as Wake, wait as futex_wait, wake as futex_wake};

/// Directory of the mapping files.
pub const SHM_DIR: &str = "/dev/shm";
/// Name prefix of every mapping file of the bench.
pub const PREFIX: &str = "formation_bench_";

static SEQ: AtomicU64 = AtomicU64::new(0);

/// A fresh, unique mapping-file path for this process: `/dev/shm/formation_bench_{pid}_{seq}_{tag}`.
pub fn unique_path(tag: &str) -> PathBuf {
    let seq = SEQ.fetch_add(1, Ordering::Relaxed);
    Path::new(SHM_DIR).join(format!("{PREFIX}{}_{seq}_{tag}", std::process::id()))
}

/// Removes mapping files (in `/dev/shm`) and temporary files (in the temporary directory) of
/// the bench whose creating process is gone; returns how many.
pub fn clean_stale() -> usize {
    clean_stale_in(Path::new(SHM_DIR)) + clean_stale_in(&std::env::temp_dir())
}

fn clean_stale_in(dir: &Path) -> usize {
    let Ok(entries) = fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(rest) = name.to_str().and_then(|s| s.strip_prefix(PREFIX)) else {
            continue;
        };
        let Some(pid) = rest.split('_').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if !platform::process::exists(pid) && fs::remove_file(entry.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;

    platform::shared_struct! {
        struct Two {
            a: AtomicU32,
            b: AtomicU32,
        }
    }

    #[test]
    fn stale_files_of_dead_processes_are_removed() {
        // pid 2^22 + 1 is above the default pid_max, so no such process exists.
        let path = Path::new(SHM_DIR).join(format!("{PREFIX}4194305_0_test"));
        fs::write(&path, b"x").unwrap();
        let mine = unique_path("test");
        let live = SharedMap::<Two>::create(mine.clone()).unwrap();
        clean_stale();
        assert!(!path.exists());
        assert!(mine.exists());
        drop(live);
    }
}
