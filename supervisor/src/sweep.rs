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
    /// Dead nodes whose resources iceoryx2 removed.
    pub dead_nodes: usize,
    /// Files removed after that.
    pub files: usize,
}

/// The pids that may have made `name` with [`Namespace::unique`] (`None` if it is not such a
/// name): `p<pid>n<count>t<time>` names one. Names of older builds used `c` (a hex digit)
/// between pid and count, so `p3c4fc0t..` is pid `0x3c4f` with count 0 or pid `0x3` with count
/// `0x4fc0`: every split is a candidate, and all must be gone.
pub fn owner_pids(name: &str) -> Option<Vec<i32>> {
    let rest = name.strip_prefix('p')?;
    let (pid_and_count, time) = rest.split_once('t')?;
    let hex = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_hexdigit());
    if !hex(time) {
        return None;
    }
    if let Some((pid, count)) = pid_and_count.split_once('n') {
        return (hex(pid) && hex(count))
            .then(|| i32::from_str_radix(pid, 16).ok().map(|p| vec![p]))
            .flatten();
    }
    if !hex(pid_and_count) {
        return None;
    }
    let pids: Vec<i32> = pid_and_count
        .match_indices('c')
        .filter_map(|(i, _)| {
            let (pid, count) = (&pid_and_count[..i], &pid_and_count[i + 1..]);
            (hex(pid) && hex(count))
                .then(|| i32::from_str_radix(pid, 16).ok())
                .flatten()
        })
        .collect();
    (!pids.is_empty()).then_some(pids)
}

/// True if a user process `pid` exists (or exists but is not ours to signal). Kernel threads
/// (an empty command line) never own a namespace.
fn process_exists(pid: i32) -> bool {
    if pid <= 0 {
        return true;
    }
    u32::try_from(pid).is_ok_and(platform::process::exists)
        && std::fs::read(format!("/proc/{pid}/cmdline")).map_or(true, |cmdline| !cmdline.is_empty())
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
            let pids = owner_pids(&name)?;
            pids.iter().all(|&p| !process_exists(p)).then_some(name)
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
        match ns.cleanup() {
            Ok(report) => {
                swept.namespaces += 1;
                swept.dead_nodes += report.dead_nodes;
                swept.files += report.files_removed;
            }
            Err(e) => eprintln!("warning: cannot clean a crashed run's files: {e}"),
        }
    }
    swept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_unique_names_have_owners_and_every_split_is_one() {
        let ns = Namespace::unique();
        let me = std::process::id() as i32;
        assert_eq!(owner_pids(ns.name()), Some(vec![me]));
        assert_eq!(owner_pids("p3c4fn0t33b"), Some(vec![0x3c4f]));
        assert_eq!(owner_pids("p1fc0t5"), Some(vec![0x1f]));
        assert_eq!(owner_pids("p3c4fc0t33b"), Some(vec![0x3, 0x3c4f]));
        for other in [
            "bench12n0",
            "p12",
            "p12c0",
            "pzzc0t1",
            "p1c2t",
            "p12t5",
            "p1n2",
            "pxn1t2",
            "run42",
            "",
        ] {
            assert_eq!(owner_pids(other), None, "{other}");
        }
    }

    #[test]
    fn a_live_owner_keeps_its_namespace() {
        assert!(process_exists(std::process::id() as i32));
        let ns = Namespace::unique();
        assert!(!orphaned().contains(&ns));
    }
}
