//! Cross-process futex words in a `MAP_SHARED` file mapping under `/dev/shm`.
//!
//! The `atomic-wait` crate (and `std`'s parking) use `FUTEX_PRIVATE_FLAG`, which only wakes
//! waiters of the same process; waking another process needs the plain `FUTEX_WAIT` /
//! `FUTEX_WAKE` operations on a word that both map with `MAP_SHARED`.
//!
//! Every file this module creates is named `{PREFIX}{pid}_{seq}_{tag}`; [`clean_stale`] removes
//! those whose creating process no longer exists (runs that crashed).

use std::fs::{self, File, OpenOptions};
use std::io;
use std::os::fd::AsRawFd as _;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU64, Ordering};

use thiserror::Error;

/// Directory of the mapping files.
pub const SHM_DIR: &str = "/dev/shm";
/// Name prefix of every mapping file of the bench.
pub const PREFIX: &str = "formation_bench_";

static SEQ: AtomicU64 = AtomicU64::new(0);

#[derive(Debug, Error)]
pub enum MapError {
    #[error("cannot create shared-memory file {path}: {source}")]
    Create { path: PathBuf, source: io::Error },
    #[error("cannot open shared-memory file {path}: {source}")]
    Open { path: PathBuf, source: io::Error },
    #[error("shared-memory file {path} has {len} bytes, expected at least {need}")]
    TooSmall {
        path: PathBuf,
        len: u64,
        need: usize,
    },
    #[error("mmap of {path} failed: {source}")]
    Map { path: PathBuf, source: io::Error },
}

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
        let Some(pid) = rest.split('_').next().and_then(|p| p.parse::<i32>().ok()) else {
            continue;
        };
        if !process_exists(pid) && fs::remove_file(entry.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// True if a process `pid` exists.
pub fn process_exists(pid: i32) -> bool {
    // SAFETY: kill with signal 0 only checks for existence and permission.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// A `MAP_SHARED` mapping of a file, typed as `T` (a `#[repr(C)]` struct of atomics).
///
/// The creator ([`SharedMap::create`]) removes the file when dropped; openers only unmap.
pub struct SharedMap<T> {
    ptr: NonNull<T>,
    len: usize,
    path: PathBuf,
    owner: bool,
    _file: File,
}

// SAFETY: T is made of atomics only (the callers' contract, see `create`); the mapping lives
// as long as the value.
unsafe impl<T: Sync> Send for SharedMap<T> {}
// SAFETY: as above.
unsafe impl<T: Sync> Sync for SharedMap<T> {}

impl<T> SharedMap<T> {
    /// Creates (exclusively) and maps a zero-filled file of `size_of::<T>()` bytes.
    ///
    /// `T` must be valid when all-zero and be made only of atomics (it is shared with other
    /// processes that write it concurrently).
    pub fn create(path: PathBuf) -> Result<Self, MapError> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|source| MapError::Create {
                path: path.clone(),
                source,
            })?;
        let len = size_of::<T>();
        if let Err(source) = file.set_len(len as u64) {
            fs::remove_file(&path).ok();
            return Err(MapError::Create { path, source });
        }
        match Self::map(&file, &path, len) {
            Ok(ptr) => Ok(Self {
                ptr,
                len,
                path,
                owner: true,
                _file: file,
            }),
            Err(e) => {
                fs::remove_file(&path).ok();
                Err(e)
            }
        }
    }

    /// Maps an existing file made by [`SharedMap::create`] for the same `T`.
    pub fn open(path: &Path) -> Result<Self, MapError> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|source| MapError::Open {
                path: path.to_path_buf(),
                source,
            })?;
        let len = size_of::<T>();
        let actual = file
            .metadata()
            .map_err(|source| MapError::Open {
                path: path.to_path_buf(),
                source,
            })?
            .len();
        if actual < len as u64 {
            return Err(MapError::TooSmall {
                path: path.to_path_buf(),
                len: actual,
                need: len,
            });
        }
        let ptr = Self::map(&file, path, len)?;
        Ok(Self {
            ptr,
            len,
            path: path.to_path_buf(),
            owner: false,
            _file: file,
        })
    }

    fn map(file: &File, path: &Path, len: usize) -> Result<NonNull<T>, MapError> {
        // SAFETY: a fresh shared read-write mapping of an open file of at least `len` bytes.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if p == libc::MAP_FAILED {
            return Err(MapError::Map {
                path: path.to_path_buf(),
                source: io::Error::last_os_error(),
            });
        }
        NonNull::new(p.cast::<T>()).ok_or_else(|| MapError::Map {
            path: path.to_path_buf(),
            source: io::Error::other("mmap returned null"),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl<T> std::ops::Deref for SharedMap<T> {
    type Target = T;
    fn deref(&self) -> &T {
        // SAFETY: the mapping is page-aligned, at least size_of::<T>() long, zero-initialised
        // (valid for an all-atomics T) and lives as long as self.
        unsafe { self.ptr.as_ref() }
    }
}

impl<T> Drop for SharedMap<T> {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly the region mapped in `map`; no reference outlives self.
        unsafe {
            libc::munmap(self.ptr.as_ptr().cast(), self.len);
        }
        if self.owner {
            fs::remove_file(&self.path).ok();
        }
    }
}

/// The cross-process futex calls are the runtime's own (`wire::futex`): the floor measures the
/// same mechanism the runtime wakes its processes with.
pub use wire::futex::{Woke as Wake, wait as futex_wait, wake as futex_wake};

/// Gives the core to another runnable thread, if any.
pub fn yield_now() {
    // SAFETY: sched_yield has no preconditions.
    unsafe {
        libc::sched_yield();
    }
}

/// Asks the kernel to SIGKILL this process when its parent exits; `false` if the parent is
/// already gone (it is not `parent`).
pub fn die_with_parent(parent: u32) -> bool {
    // SAFETY: prctl(PR_SET_PDEATHSIG) with a valid signal number.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        );
    }
    // SAFETY: getppid has no preconditions.
    let ppid = unsafe { libc::getppid() };
    ppid as u32 == parent
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;
    use std::time::Duration;

    #[repr(C)]
    #[derive(Default)]
    struct Two {
        a: AtomicU32,
        b: AtomicU32,
    }

    #[test]
    fn create_open_share_and_remove() {
        let path = unique_path("test");
        let owner = SharedMap::<Two>::create(path.clone()).unwrap();
        let other = SharedMap::<Two>::open(&path).unwrap();
        owner.a.store(7, Ordering::SeqCst);
        assert_eq!(other.a.load(Ordering::SeqCst), 7);
        assert_eq!(
            futex_wait(&other.b, 1, Duration::from_millis(1)),
            Wake::Recheck
        );
        drop(other);
        assert!(path.exists());
        drop(owner);
        assert!(!path.exists());
    }

    #[test]
    fn wait_times_out_only_by_its_own_result() {
        let path = unique_path("test");
        let m = SharedMap::<Two>::create(path).unwrap();
        assert_eq!(
            futex_wait(&m.a, 0, Duration::from_millis(2)),
            Wake::TimedOut
        );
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
