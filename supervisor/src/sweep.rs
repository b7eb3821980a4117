//! What crashed runs left in shared memory, removed by the next run.
//!
//! A run's namespace is named by [`wire::Namespace::unique`] `p<pid>c<count>t<time>` (hex), the
//! pid being the process that picked it (the supervisor, or a test harness that passed
//! `--namespace`). When that process no longer exists, no one will clean its namespace: the
//! next `supervisor run` does, through [`wire::Namespace::cleanup`], which also refuses while a
//! node of the namespace is alive. Only names of exactly that form are looked at; other users
//! of iceoryx2 (and the benchmark's `bench...` namespaces) are left alone.

use std::collections::BTreeSet;

use wire::Namespace;

/// Where iceoryx2 puts the shared memory of every namespace.
const SHM_DIR: &str = "/dev/shm";

/// What a sweep removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Swept {
    pub namespaces: usize,
    pub files: usize,
}

/// The pid in a name made by [`Namespace::unique`], if `name` is one.
pub fn owner_pid(name: &str) -> Option<i32> {
    let rest = name.strip_prefix('p')?;
    let (pid, rest) = rest.split_once('c')?;
    let (count, time) = rest.split_once('t')?;
    let hex = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_hexdigit());
    if !(hex(pid) && hex(count) && hex(time)) {
        return None;
    }
    i32::from_str_radix(pid, 16).ok()
}

/// True if a process `pid` exists (or exists but is not ours to signal).
fn process_exists(pid: i32) -> bool {
    if pid <= 0 {
        return true;
    }
    // SAFETY: signal 0 only checks for existence and permission.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// Namespaces of this project found in shared memory whose owner process is gone.
pub fn orphaned() -> Vec<Namespace> {
    let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
        return Vec::new();
    };
    let names: BTreeSet<String> = entries
        .flatten()
        .filter_map(|e| {
            let file = e.file_name().to_str()?.to_string();
            // iceoryx2 names every file of a namespace `fm_<name>_...`.
            let name = file.strip_prefix("fm_")?.split('_').next()?.to_string();
            let pid = owner_pid(&name)?;
            (!process_exists(pid)).then_some(name)
        })
        .collect();
    names
        .iter()
        .filter_map(|n| Namespace::new(n).ok())
        .collect()
}

/// Cleans every orphaned namespace (skipping `keep`); returns what was removed.
pub fn sweep(keep: &Namespace) -> Swept {
    let mut swept = Swept::default();
    for ns in orphaned().into_iter().filter(|ns| ns != keep) {
        if let Ok(report) = ns.cleanup() {
            swept.namespaces += 1;
            swept.files += report.files_removed;
        }
    }
    swept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_unique_names_have_an_owner() {
        let ns = Namespace::unique();
        assert_eq!(owner_pid(ns.name()), Some(std::process::id() as i32));
        assert_eq!(owner_pid("p1fc0t5"), Some(0x1f));
        for other in ["bench12n0", "p12", "p12c0", "pzzc0t1", "p1c2t", "run42", ""] {
            assert_eq!(owner_pid(other), None, "{other}");
        }
    }

    #[test]
    fn a_live_owner_keeps_its_namespace() {
        assert!(process_exists(std::process::id() as i32));
        let ns = Namespace::unique();
        assert!(!orphaned().contains(&ns));
    }
}
