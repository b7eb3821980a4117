//! Cross-process futex words in a `MAP_SHARED` file under `/dev/shm`.
//!
//! A futex wakes another process only through the plain `FUTEX_WAIT` / `FUTEX_WAKE`
//! operations on a word that both processes map with `MAP_SHARED` (`std`'s parking and the
//! `atomic-wait` crate use `FUTEX_PRIVATE_FLAG`, which wakes only threads of the same process).
//!
//! [`SharedPage::open`] maps one page of a file, creating the file if needed: every process of a
//! run opens the same path and sees the same words. Files are never removed here: they are named
//! with the run's namespace prefix, so [`crate::Namespace::cleanup`] sweeps them with the rest.

use std::fs::{File, OpenOptions};
use std::io;
use std::os::fd::AsRawFd as _;
use std::os::unix::fs::OpenOptionsExt as _;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::atomic::AtomicU32;
use std::time::Duration;

use thiserror::Error;

/// Size of a [`SharedPage`].
pub const PAGE: usize = 4096;

/// A shared page could not be opened.
#[derive(Debug, Error)]
pub enum MapError {
    #[error("cannot open {path}: {source}")]
    Open { path: PathBuf, source: io::Error },
    #[error("cannot size {path}: {source}")]
    Size { path: PathBuf, source: io::Error },
    #[error("cannot map {path}: {source}")]
    Map { path: PathBuf, source: io::Error },
}

/// One page of a file, mapped `MAP_SHARED`, read as 32-bit atomic words.
#[derive(Debug)]
pub struct SharedPage {
    ptr: NonNull<AtomicU32>,
    path: PathBuf,
    _file: File,
}

// SAFETY: the page is only accessed through atomics; the mapping lives as long as the value.
unsafe impl Send for SharedPage {}
// SAFETY: as above.
unsafe impl Sync for SharedPage {}

impl SharedPage {
    /// Maps the page of `path`, creating a zero-filled file if there is none.
    ///
    /// Every opener sizes the file itself before mapping it (sizing to the same length is
    /// harmless), so a process that opens the file between another one's create and sizing
    /// never maps a file that is too short.
    pub fn open(path: &Path) -> Result<Self, MapError> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            // Another process may have created and sized it already: keep its contents.
            .truncate(false)
            .mode(0o600)
            .open(path)
            .map_err(|source| MapError::Open {
                path: path.to_path_buf(),
                source,
            })?;
        let size_err = |source| MapError::Size {
            path: path.to_path_buf(),
            source,
        };
        let len = file.metadata().map_err(size_err)?.len();
        if len < PAGE as u64 {
            file.set_len(PAGE as u64).map_err(size_err)?;
        }
        // SAFETY: a fresh shared read-write mapping of an open file of at least PAGE bytes.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                PAGE,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        let map_err = |source| MapError::Map {
            path: path.to_path_buf(),
            source,
        };
        if p == libc::MAP_FAILED {
            return Err(map_err(io::Error::last_os_error()));
        }
        let ptr = NonNull::new(p.cast::<AtomicU32>())
            .ok_or_else(|| map_err(io::Error::other("mmap returned null")))?;
        Ok(Self {
            ptr,
            path: path.to_path_buf(),
            _file: file,
        })
    }

    /// The `index`-th 32-bit word of the page (`index < PAGE / 4`, else the last one).
    pub fn word(&self, index: usize) -> &AtomicU32 {
        let index = index.min(PAGE / 4 - 1);
        // SAFETY: the page is PAGE bytes, page-aligned, zero-initialised (a valid AtomicU32) and
        // mapped as long as self lives; `index` is in range.
        unsafe { &*self.ptr.as_ptr().add(index) }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for SharedPage {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly the region mapped in `open`; no reference outlives self.
        unsafe {
            libc::munmap(self.ptr.as_ptr().cast(), PAGE);
        }
    }
}

/// How a [`wait`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woke {
    /// Woken, or the word did not hold the expected value, or a signal arrived.
    Recheck,
    /// The timeout passed (the call's own `ETIMEDOUT`).
    TimedOut,
}

/// `FUTEX_WAIT` (shared): sleeps while `*word == expected`, at most `timeout`.
pub fn wait(word: &AtomicU32, expected: u32, timeout: Duration) -> Woke {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `word` is a valid, aligned u32 for the duration of the call; the timespec lives on
    // the stack across it.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            &ts as *const libc::timespec,
            std::ptr::null::<u32>(),
            0u32,
        )
    };
    if r == -1 && io::Error::last_os_error().raw_os_error() == Some(libc::ETIMEDOUT) {
        Woke::TimedOut
    } else {
        Woke::Recheck
    }
}

/// `FUTEX_WAKE` (shared): wakes up to `count` waiters of `word`; returns how many woke.
pub fn wake(word: &AtomicU32, count: i32) -> usize {
    // SAFETY: `word` is a valid, aligned u32; FUTEX_WAKE only uses the address.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            count,
            std::ptr::null::<libc::timespec>(),
            std::ptr::null::<u32>(),
            0u32,
        )
    };
    usize::try_from(r).unwrap_or(0)
}

/// Sets the calling thread's timer slack to 1 ns (the least), so that timed waits end when
/// asked rather than up to 50 us (the default slack) later.
pub fn precise_timers() {
    // SAFETY: PR_SET_TIMERSLACK takes a value and changes only the calling thread's slack.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
}

/// Gives the core to another runnable thread, if any.
pub fn yield_now() {
    // SAFETY: sched_yield has no preconditions.
    unsafe {
        libc::sched_yield();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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

    #[test]
    fn a_wait_times_out_only_by_its_own_result() {
        let path = temp_path("timeout");
        let page = SharedPage::open(&path).unwrap();
        assert_eq!(
            wait(page.word(0), 0, Duration::from_millis(2)),
            Woke::TimedOut
        );
        // The word does not hold the expected value: no sleep at all.
        assert_eq!(wait(page.word(0), 1, Duration::from_secs(5)), Woke::Recheck);
        assert_eq!(wake(page.word(0), i32::MAX), 0);
        drop(page);
        std::fs::remove_file(&path).unwrap();
    }
}
