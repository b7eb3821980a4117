//! The per-run namespace: an iceoryx2 config whose `global.prefix` is unique to one run.
//!
//! Every file iceoryx2 creates for a run (shared memory in `/dev/shm`, node and service
//! records under the config's root path) starts with the run's prefix `fm_<name>_`, and
//! `Node::list` sees only the run's own nodes. Names are `[a-z0-9]`, so no prefix is a prefix of
//! another. [`Namespace::cleanup`] removes what the run left: the resources of dead nodes
//! (a crashed run) and the files iceoryx2 keeps after a clean exit (`*.global_mgmt`).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use iceoryx2::config::Config;
use iceoryx2::prelude::{
    CallbackProgression, FileName, Node, NodeState, Path as IoxPath, SemanticString as _, ipc,
};
use thiserror::Error;

use crate::names::SHM_DIR;

/// A run's namespace.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Namespace {
    name: String,
}

/// A namespace name was refused.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum NamespaceError {
    #[error("namespace must not be empty")]
    Empty,
    #[error("namespace `{name}` is longer than {max} characters", max = Namespace::MAX_LEN)]
    TooLong { name: String },
    #[error("namespace `{name}` may contain only lowercase letters a-z and digits 0-9")]
    BadCharacter { name: String },
}

/// The namespace could not be cleaned.
#[derive(Debug, Error)]
pub enum CleanupError {
    #[error("namespace {name} is still in use by {alive} live process(es)")]
    StillInUse { name: String, alive: usize },
    #[error("cannot list the nodes of namespace {name}: {detail}")]
    List { name: String, detail: String },
    #[error("cannot remove {path}: {source}")]
    Remove {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What [`Namespace::cleanup`] removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose resources iceoryx2 removed.
    pub dead_nodes: usize,
    /// Files and directories removed by the final sweep.
    pub files_removed: usize,
}

impl std::str::FromStr for Namespace {
    type Err = NamespaceError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl std::fmt::Display for Namespace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name)
    }
}

impl Namespace {
    /// Longest accepted name.
    pub const MAX_LEN: usize = 40;

    /// A namespace with the given name (`[a-z0-9]`, 1..=40 characters).
    pub fn new(name: &str) -> Result<Self, NamespaceError> {
        if name.is_empty() {
            return Err(NamespaceError::Empty);
        }
        if name.len() > Self::MAX_LEN {
            return Err(NamespaceError::TooLong { name: name.into() });
        }
        if !name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit())
        {
            return Err(NamespaceError::BadCharacter { name: name.into() });
        }
        Ok(Self { name: name.into() })
    }

    /// A fresh name, unique on this machine: process id, a per-process counter and the clock,
    /// separated by letters that are not hex digits.
    pub fn unique() -> Self {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let count = COUNTER.fetch_add(1, Ordering::Relaxed);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        Self {
            name: format!(
                "p{:x}n{:x}t{:x}",
                std::process::id(),
                count,
                now & 0xffff_ffff_ffff
            ),
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The file-name prefix of every resource of this namespace.
    pub fn prefix(&self) -> String {
        format!("fm_{}_", self.name)
    }

    /// The directory (on the tmpfs of [`SHM_DIR`]) under which iceoryx2 keeps this namespace's
    /// node and service records: `/dev/shm/fm_<name>_iceoryx2/`.
    pub fn root_dir(&self) -> PathBuf {
        Path::new(SHM_DIR).join(format!("{}iceoryx2", self.prefix()))
    }

    /// The iceoryx2 config of this namespace: the defaults with this namespace's prefix, its
    /// own root directory, and without iceoryx2's automatic scans for dead nodes.
    ///
    /// iceoryx2 writes every node's, service's and port's record as a file under its root path
    /// and `fsync`s it (7 of them for an agent): on a disk (the default `/tmp/iceoryx2/`) each
    /// costs 1-13 ms and they queue behind each other's journal commits, on tmpfs nothing. The
    /// namespace's own root also keeps `Node::list` to the run's nodes, and its removal is one
    /// directory's.
    ///
    /// By default every node creation, service open and node drop lists all nodes and checks
    /// each: with `n` agents starting at once that is `O(n^2)` work (n = 256 took 9 s to start
    /// instead of 2), and a node that scans while others are being torn down at the end of a
    /// run sees them half-removed. The supervisor cleans instead, when it knows a process died
    /// ([`Namespace::clean_dead_nodes`]) and at the end ([`Namespace::cleanup`]).
    pub fn config(&self) -> Config {
        let mut config = Config::default();
        // The name is validated to [a-z0-9]{1,40}, which is always a valid file name.
        if let Ok(prefix) = FileName::new(self.prefix().as_bytes()) {
            config.global.prefix = prefix;
        }
        let root = format!("{}/", self.root_dir().display());
        if let Ok(root) = IoxPath::new(root.as_bytes()) {
            config.global.set_root_path(&root);
        }
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        config.global.service.cleanup_dead_nodes_on_open = false;
        config
    }

    /// Removes the resources of this namespace's dead nodes (processes that died without
    /// cleaning up), leaving live ones alone. Returns `(alive, removed)`.
    pub fn clean_dead_nodes(&self) -> Result<(usize, usize), CleanupError> {
        let mut alive = 0;
        let mut dead = Vec::new();
        Node::<ipc::Service>::list(&self.config(), |state| {
            match state {
                NodeState::Alive(_) => alive += 1,
                NodeState::Dead(view) => dead.push(view),
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
            }
            CallbackProgression::Continue
        })
        .map_err(|e| CleanupError::List {
            name: self.name.clone(),
            detail: format!("{e:?}"),
        })?;
        let removed = dead
            .into_iter()
            .filter_map(|view| view.try_remove_stale_resources().ok())
            .count();
        Ok((alive, removed))
    }

    /// Directories in which iceoryx2 creates this namespace's files (node directories, one per
    /// node, are searched one level below the node directory).
    fn directories(config: &Config) -> (Vec<PathBuf>, PathBuf) {
        let root = PathBuf::from(config.global.root_path().as_str());
        let services = PathBuf::from(config.global.service_dir().as_str());
        let nodes = PathBuf::from(config.global.node_dir().as_str());
        (vec![PathBuf::from(SHM_DIR), root, services], nodes)
    }

    /// Every file or directory of this namespace that exists now.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let prefix = self.prefix();
        let (flat, nodes) = Self::directories(&self.config());
        let mut found = Vec::new();
        for dir in flat.iter().chain(std::iter::once(&nodes)) {
            found.extend(prefixed_entries(dir, &prefix));
        }
        for node_dir in subdirectories(&nodes) {
            found.extend(prefixed_entries(&node_dir, &prefix));
        }
        found
    }

    /// Removes everything this namespace left behind. Call it only when no process of the
    /// namespace is alive: first the resources of dead nodes are removed through iceoryx2
    /// (what a crashed run left), then the files iceoryx2 keeps after a clean exit.
    ///
    /// Refuses (and removes nothing) while a node of the namespace is alive.
    pub fn cleanup(&self) -> Result<CleanupReport, CleanupError> {
        let config = self.config();
        let mut alive = 0;
        Node::<ipc::Service>::list(&config, |state| {
            if matches!(state, NodeState::Alive(_)) {
                alive += 1;
            }
            CallbackProgression::Continue
        })
        .map_err(|e| CleanupError::List {
            name: self.name.clone(),
            detail: format!("{e:?}"),
        })?;
        if alive > 0 {
            return Err(CleanupError::StillInUse {
                name: self.name.clone(),
                alive,
            });
        }
        let (_, dead_nodes) = self.clean_dead_nodes()?;
        let mut report = CleanupReport {
            dead_nodes,
            ..CleanupReport::default()
        };

        let prefix = self.prefix();
        let (flat, nodes) = Self::directories(&config);
        for dir in flat.iter().chain(std::iter::once(&nodes)) {
            for path in prefixed_entries(dir, &prefix) {
                report.files_removed += remove(&path)?;
            }
        }
        for node_dir in subdirectories(&nodes) {
            let ours = prefixed_entries(&node_dir, &prefix);
            if ours.is_empty() {
                continue;
            }
            for path in ours {
                report.files_removed += remove(&path)?;
            }
            // The directory was this namespace's node; remove it once empty.
            if std::fs::remove_dir(&node_dir).is_ok() {
                report.files_removed += 1;
            }
        }
        Ok(report)
    }
}

fn prefixed_entries(dir: &Path, prefix: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .collect()
}

fn subdirectories(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.path())
        .collect()
}

/// Removes a file or directory tree; one that is already gone counts 0.
fn remove(path: &Path) -> Result<usize, CleanupError> {
    let result = if path.is_dir() {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    };
    match result {
        Ok(()) => Ok(1),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(0),
        Err(source) => Err(CleanupError::Remove {
            path: path.to_path_buf(),
            source,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_checked() {
        assert!(Namespace::new("run42").is_ok());
        assert_eq!(Namespace::new(""), Err(NamespaceError::Empty));
        assert!(matches!(
            Namespace::new("a_b"),
            Err(NamespaceError::BadCharacter { .. })
        ));
        assert!(matches!(
            Namespace::new("Run"),
            Err(NamespaceError::BadCharacter { .. })
        ));
        assert!(matches!(
            Namespace::new(&"a".repeat(41)),
            Err(NamespaceError::TooLong { .. })
        ));
    }

    #[test]
    fn unique_names_differ_and_are_valid() {
        let a = Namespace::unique();
        let b = Namespace::unique();
        assert_ne!(a, b);
        assert!(Namespace::new(a.name()).is_ok());
        assert_eq!(a.prefix(), format!("fm_{}_", a.name()));
    }

    #[test]
    fn config_carries_the_prefix() {
        let ns = Namespace::new("abc1").unwrap();
        assert_eq!(ns.config().global.prefix.as_bytes(), b"fm_abc1_");
    }
}
