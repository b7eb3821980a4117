//! Learning of a child's exit the moment it happens: one pidfd per child (`pidfd_open`),
//! all of them in one epoll set. A pidfd becomes readable when its process exits (before it is
//! reaped), so a supervisor that waits in [`ExitWatch::wait`] instead of sleeping wakes at
//! once, and learns which children to reap without asking every one of them.

use std::collections::HashMap;
use std::io;
use std::os::fd::{AsRawFd as _, FromRawFd as _, OwnedFd, RawFd};
use std::time::Duration;

use thiserror::Error;

/// A child could not be watched, or the watch could not wait.
#[derive(Debug, Error)]
pub enum ExitWatchError {
    #[error("cannot create an epoll set for the children's exits: {0}")]
    Create(#[source] io::Error),
    #[error("cannot watch process {pid} for its exit: {source}")]
    Add { pid: u32, source: io::Error },
    #[error("cannot wait for the children's exits: {0}")]
    Wait(#[source] io::Error),
}

/// The exits of a set of child processes, waited for all at once.
#[derive(Debug)]
pub struct ExitWatch {
    epoll: OwnedFd,
    /// The pidfd of each watched pid; closing one takes it out of the epoll set.
    pidfds: HashMap<u32, OwnedFd>,
}

/// Most exits one [`ExitWatch::wait`] reports; the rest come with the next call.
const EVENTS: usize = 64;

impl ExitWatch {
    pub fn new() -> Result<Self, ExitWatchError> {
        // SAFETY: epoll_create1 takes a flag and returns a new descriptor or -1; no memory is
        // passed.
        let fd = unsafe { libc::epoll_create1(libc::EPOLL_CLOEXEC) };
        if fd < 0 {
            return Err(ExitWatchError::Create(io::Error::last_os_error()));
        }
        // SAFETY: `fd` is a descriptor that was just created and that nothing else owns.
        let epoll = unsafe { OwnedFd::from_raw_fd(fd) };
        Ok(Self {
            epoll,
            pidfds: HashMap::new(),
        })
    }

    /// Watches process `pid`, which must be an unreaped child of this process (so that the
    /// pid names it and no other process).
    pub fn add(&mut self, pid: u32) -> Result<(), ExitWatchError> {
        let err = |source| ExitWatchError::Add { pid, source };
        let target = libc::pid_t::try_from(pid)
            .map_err(|_| err(io::Error::from_raw_os_error(libc::EINVAL)))?;
        // SAFETY: pidfd_open takes a pid and flags and returns a new descriptor or -1; no memory
        // is passed. (libc has no wrapper for it, hence the raw system call.)
        let raw = unsafe { libc::syscall(libc::SYS_pidfd_open, target, 0) };
        if raw < 0 {
            return Err(err(io::Error::last_os_error()));
        }
        let raw =
            RawFd::try_from(raw).map_err(|_| err(io::Error::from_raw_os_error(libc::EBADF)))?;
        // SAFETY: `raw` is a descriptor that pidfd_open just returned and nothing else owns.
        let pidfd = unsafe { OwnedFd::from_raw_fd(raw) };
        let mut event = libc::epoll_event {
            events: libc::EPOLLIN as u32,
            u64: u64::from(pid),
        };
        // SAFETY: both descriptors are open (owned here); `event` is a valid epoll_event that
        // the kernel only reads during the call.
        let r = unsafe {
            libc::epoll_ctl(
                self.epoll.as_raw_fd(),
                libc::EPOLL_CTL_ADD,
                pidfd.as_raw_fd(),
                &mut event,
            )
        };
        if r != 0 {
            return Err(err(io::Error::last_os_error()));
        }
        self.pidfds.insert(pid, pidfd);
        Ok(())
    }

    /// Stops watching `pid` (once it is reaped: its pid may be reused).
    pub fn remove(&mut self, pid: u32) {
        // Closing the last descriptor of the pidfd removes it from the epoll set.
        self.pidfds.remove(&pid);
    }

    /// Waits up to `timeout` for a watched child to exit; returns the pids of those that have
    /// (empty at the timeout, or when a signal interrupted the wait). A child that exited stays
    /// reported until it is [removed](Self::remove).
    pub fn wait(&self, timeout: Duration) -> Result<Vec<u32>, ExitWatchError> {
        let mut events = [libc::epoll_event { events: 0, u64: 0 }; EVENTS];
        // Rounded up: a wait never ends before its time.
        let ms = timeout.as_nanos().div_ceil(1_000_000);
        let ms = libc::c_int::try_from(ms).unwrap_or(libc::c_int::MAX);
        // SAFETY: `events` is a writable array of EVENTS epoll_events, and EVENTS is the
        // length passed; the kernel writes at most that many.
        let count = unsafe {
            libc::epoll_wait(
                self.epoll.as_raw_fd(),
                events.as_mut_ptr(),
                EVENTS as libc::c_int,
                ms,
            )
        };
        if count < 0 {
            let e = io::Error::last_os_error();
            return if e.raw_os_error() == Some(libc::EINTR) {
                Ok(Vec::new())
            } else {
                Err(ExitWatchError::Wait(e))
            };
        }
        let count = usize::try_from(count).unwrap_or(0).min(EVENTS);
        Ok(events[..count]
            .iter()
            .filter_map(|e| {
                let pid = e.u64;
                u32::try_from(pid).ok()
            })
            .collect())
    }

    /// Children watched.
    pub fn len(&self) -> usize {
        self.pidfds.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pidfds.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;
    use std::time::Instant;

    #[test]
    fn an_exit_is_reported_at_once_and_until_the_child_is_removed() {
        let mut watch = ExitWatch::new().unwrap();
        let mut sleeper = Command::new("sleep").arg("30").spawn().unwrap();
        let mut quick = Command::new("true").spawn().unwrap();
        watch.add(sleeper.id()).unwrap();
        watch.add(quick.id()).unwrap();
        assert_eq!(watch.len(), 2);
        // `true` exits by itself; `sleep` does not.
        let start = Instant::now();
        let mut exited = Vec::new();
        while exited.is_empty() {
            exited = watch.wait(Duration::from_secs(10)).unwrap();
        }
        assert_eq!(exited, vec![quick.id()]);
        assert!(start.elapsed() < Duration::from_secs(10));
        // Not reaped and not removed: still reported.
        assert_eq!(watch.wait(Duration::ZERO).unwrap(), vec![quick.id()]);
        quick.wait().unwrap();
        watch.remove(quick.id());
        assert_eq!(
            watch.wait(Duration::from_millis(1)).unwrap(),
            Vec::<u32>::new()
        );
        sleeper.kill().unwrap();
        let mut exited = Vec::new();
        while exited.is_empty() {
            exited = watch.wait(Duration::from_secs(10)).unwrap();
        }
        assert_eq!(exited, vec![sleeper.id()]);
        sleeper.wait().unwrap();
        watch.remove(sleeper.id());
        assert!(watch.is_empty());
    }

    #[test]
    fn a_process_that_is_not_there_cannot_be_watched() {
        let mut watch = ExitWatch::new().unwrap();
        assert!(matches!(
            watch.add(u32::MAX),
            Err(ExitWatchError::Add { .. })
        ));
    }
}
