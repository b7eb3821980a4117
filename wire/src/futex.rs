//! Cross-process futex words in a `MAP_SHARED` file under `/dev/shm`.
//!
//! A futex wakes another process only through the plain `FUTEX_WAIT` / `FUTEX_WAKE`
//! operations on a word that both processes map with `MAP_SHARED` (`std`'s parking and the
//! `atomic-wait` crate use `FUTEX_PRIVATE_FLAG`, which wakes only threads of the same process).
//! The system calls and the mapping are [`platform`]'s; this module names them for the
//! runtime.
//!
//! [`SharedPage::open`] maps one page of a file, creating the file if needed: every process of a
//! run opens the same path and sees the same words. Files are never removed here: they are named
//! with the run's namespace prefix, so [`crate::Namespace::cleanup`] sweeps them with the rest.

use std::path::Path;
use std::sync::atomic::AtomicU32;

use platform::shm::SharedMap;

pub use platform::futex::{Woke, wait, wake};
pub use platform::shm::MapError;
/// Gives the core to another runnable thread, if any.
pub use std::thread::yield_now;

/// Size of a [`SharedPage`].
pub const PAGE: usize = 4096;

/// One page of a file, mapped `MAP_SHARED`, read as 32-bit atomic words.
#[derive(Debug)]
pub struct SharedPage {
    map: SharedMap<[AtomicU32; PAGE / 4]>,
}

impl SharedPage {
    /// Maps the page of `path`, creating a zero-filled file if there is none (see
    /// [`SharedMap::open_or_create`]).
    pub fn open(path: &Path) -> Result<Self, MapError> {
        Ok(Self {
            map: SharedMap::open_or_create(path)?,
        })
    }

    /// The `index`-th 32-bit word of the page (`index < PAGE / 4`, else the last one).
    pub fn word(&self, index: usize) -> &AtomicU32 {
        &self.map[index.min(PAGE / 4 - 1)]
    }

    pub fn path(&self) -> &Path {
        self.map.path()
    }
}

/// Sets the calling thread's timer slack to 1 ns (the least), so that timed waits end when
/// asked rather than up to 50 us (the default slack) later. Best effort: with the default
/// slack, waits only end later.
pub fn precise_timers() {
    platform::process::precise_timers().ok();
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;
    use std::sync::atomic::Ordering;

    fn temp_path(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("wire_futex_test_{}_{tag}", std::process::id()))
    }

    #[test]
    fn two_openers_share_the_words() {
        let path = temp_path("share");
        let a = SharedPage::open(&path).unwrap();
        let b = SharedPage::open(&path).unwrap();
        a.word(16).store(7, Ordering::SeqCst);
        assert_eq!(b.word(16).load(Ordering::SeqCst), 7);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), PAGE as u64);
        drop((a, b));
        std::fs::remove_file(&path).unwrap();
    }
}
