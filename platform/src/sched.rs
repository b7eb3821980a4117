//! Realtime scheduling: `SCHED_FIFO` for the calling thread, memory locked in RAM (`mlockall`),
//! and, for tests, children that may not do either.
//!
//! What the realtime guides of ROS 2 and copper-rs ask of a control loop: a fixed priority
//! above every ordinary process (a `SCHED_FIFO` thread runs as soon as it is runnable) and no
//! page faults on the way (every page of the process resident and locked). Both need
//! privileges: `CAP_SYS_NICE` (or an `RLIMIT_RTPRIO` of at least the priority) and
//! `CAP_IPC_LOCK` (or an `RLIMIT_MEMLOCK` above the process's size). The kernel's realtime
//! throttling (`/proc/sys/kernel/sched_rt_runtime_us`) is left as it is: it keeps 5 % of every
//! second for ordinary processes even if a `SCHED_FIFO` thread never sleeps.

use std::io;
use std::os::unix::process::CommandExt as _;
use std::process::Command;

use thiserror::Error;

/// The lowest and highest `SCHED_FIFO` priority Linux accepts.
pub const FIFO_PRIORITIES: std::ops::RangeInclusive<u8> = 1..=99;

/// `SCHED_FIFO` was refused.
#[derive(Debug, Error)]
#[error(
    "SCHED_FIFO priority {priority} is not permitted here ({source}): it needs CAP_SYS_NICE or \
     an RLIMIT_RTPRIO of at least {priority} (`ulimit -r`)"
)]
pub struct FifoError {
    pub priority: u8,
    pub source: io::Error,
}

/// Memory could not be locked.
#[derive(Debug, Error)]
#[error(
    "cannot lock the process's memory ({0}): mlockall needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK \
     above the process's size (`ulimit -l`)"
)]
pub struct MemoryLockError(pub io::Error);

/// Realtime scheduling could not be entered.
#[derive(Debug, Error)]
pub enum RealtimeError {
    #[error(transparent)]
    Fifo(#[from] FifoError),
    #[error(transparent)]
    MemoryLock(#[from] MemoryLockError),
}

/// Runs the calling thread under `SCHED_FIFO` at `priority` (see [`FIFO_PRIORITIES`]). Threads
/// and children started later do not inherit it (`SCHED_RESET_ON_FORK`).
pub fn set_fifo(priority: u8) -> Result<(), FifoError> {
    let param = libc::sched_param {
        sched_priority: libc::c_int::from(priority),
    };
    // SAFETY: `param` is a valid `sched_param` that outlives the call; pid 0 is the calling
    // thread, the only one changed.
    let rc = unsafe {
        libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(FifoError {
            priority,
            source: io::Error::last_os_error(),
        })
    }
}

/// Locks every page of the process in RAM, those mapped later too (`MCL_CURRENT | MCL_FUTURE`).
pub fn lock_memory() -> Result<(), MemoryLockError> {
    // SAFETY: mlockall takes flags only and changes no memory contents.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        Ok(())
    } else {
        Err(MemoryLockError(io::Error::last_os_error()))
    }
}

/// Unlocks every page of the process and ends `MCL_FUTURE`.
pub fn unlock_memory() {
    // SAFETY: munlockall takes no arguments; it only lets pages be swapped again.
    unsafe { libc::munlockall() };
}

/// [`lock_memory`], then [`set_fifo`] for the calling thread: what a realtime process does
/// first.
pub fn enter_realtime(priority: u8) -> Result<(), RealtimeError> {
    lock_memory()?;
    set_fifo(priority)?;
    Ok(())
}

/// The scheduling policy of the calling thread is `SCHED_FIFO`.
pub fn is_fifo() -> bool {
    // SAFETY: no arguments; pid 0 is the calling thread.
    let policy = unsafe { libc::sched_getscheduler(0) };
    policy >= 0 && policy & !libc::SCHED_RESET_ON_FORK == libc::SCHED_FIFO
}

/// Whether this process may run threads under `SCHED_FIFO` at `priority` and lock its memory:
/// tried on a thread of its own (which ends with its policy), the memory locked and unlocked
/// again. Lets a supervisor refuse a run before it starts processes that would fail.
pub fn check_realtime(priority: u8) -> Result<(), RealtimeError> {
    lock_memory()?;
    unlock_memory();
    std::thread::scope(|s| s.spawn(|| set_fifo(priority)).join())
        .unwrap_or_else(|_| {
            Err(FifoError {
                priority,
                source: io::Error::other("the probing thread panicked"),
            })
        })
        .map_err(RealtimeError::from)
}

/// `CAP_SYS_NICE` in `linux/capability.h`.
const CAP_SYS_NICE: libc::c_ulong = 23;

/// Makes the process `command` starts unable to use realtime priorities, even as root: its
/// `RLIMIT_RTPRIO` is 0 and `CAP_SYS_NICE` is out of its capability bounding set, so that
/// neither it nor what it executes can gain it. For tests of what a run does where realtime
/// scheduling is not permitted.
pub fn forbid_realtime(command: &mut Command) -> &mut Command {
    // SAFETY: the hook runs in the child between fork and exec and makes only two system
    // calls (setrlimit, prctl), both async-signal-safe; it touches no memory of the parent.
    unsafe {
        command.pre_exec(|| {
            let none = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            if libc::setrlimit(libc::RLIMIT_RTPRIO, &none) != 0 {
                return Err(io::Error::last_os_error());
            }
            // Without CAP_SETPCAP (not root) the capability is not ours to drop, nor to use.
            if libc::prctl(libc::PR_CAPBSET_DROP, CAP_SYS_NICE, 0, 0, 0) != 0 {
                let e = io::Error::last_os_error();
                if e.raw_os_error() != Some(libc::EPERM) {
                    return Err(e);
                }
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_priority_out_of_range_is_refused() {
        let e = std::thread::spawn(|| set_fifo(0))
            .join()
            .unwrap()
            .unwrap_err();
        assert_eq!(e.source.raw_os_error(), Some(libc::EINVAL));
        assert!(e.to_string().contains("SCHED_FIFO priority 0"), "{e}");
    }

    #[test]
    fn a_forbidden_child_has_no_realtime_priority_nor_the_capability() {
        let out = forbid_realtime(
            Command::new("sh").args(["-c", "ulimit -r; grep CapBnd /proc/self/status"]),
        )
        .output()
        .unwrap();
        assert!(out.status.success(), "{out:?}");
        let text = String::from_utf8_lossy(&out.stdout);
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("0"), "{text}");
        let bounding = lines
            .next()
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|hex| u64::from_str_radix(hex, 16).ok())
            .unwrap();
        assert_eq!(bounding & (1 << CAP_SYS_NICE), 0, "{text}");
    }
}
