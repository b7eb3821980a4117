//! `FUTEX_WAIT` and `FUTEX_WAKE` on a word that other processes may map too.
//!
//! A futex wakes another process only through the plain (shared) operations on a word that
//! both map with `MAP_SHARED` (see [`crate::shm`]); `std`'s parking uses `FUTEX_PRIVATE_FLAG`,
//! which wakes only threads of the same process. On a word of private memory the same calls
//! wake the threads of this process.

use std::io;
use std::sync::atomic::AtomicU32;
use std::time::Duration;

/// How a [`wait`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woke {
    /// Woken, or the word did not hold the expected value, or a signal arrived.
    Recheck,
    /// The timeout passed (the call's own `ETIMEDOUT`).
    TimedOut,
}

/// Sleeps while `*word == expected`, at most `timeout` (`FUTEX_WAIT`, shared).
///
/// The kernel compares the word and queues the caller in one step, so a [`wake`] after a
/// change of the word either finds the caller queued or the caller sees the new value.
pub fn wait(word: &AtomicU32, expected: u32, timeout: Duration) -> Woke {
    let ts = libc::timespec {
        tv_sec: libc::time_t::try_from(timeout.as_secs()).unwrap_or(libc::time_t::MAX),
        // Below 10^9: exact in every c_long.
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `word` is a valid, aligned u32 for the duration of the call (the kernel only
    // reads it); the timespec lives on the stack across the call; the last two arguments are
    // unused by FUTEX_WAIT.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            &raw const ts,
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

/// Wakes up to `count` waiters of `word` (`FUTEX_WAKE`, shared); returns how many woke.
pub fn wake(word: &AtomicU32, count: i32) -> usize {
    // SAFETY: FUTEX_WAKE only uses the address of `word` (valid and aligned) as a key and
    // reads no memory; the other pointer arguments are unused.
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::Ordering;

    #[test]
    fn a_wait_times_out_only_by_its_own_result() {
        let word = AtomicU32::new(0);
        assert_eq!(wait(&word, 0, Duration::from_millis(2)), Woke::TimedOut);
        // The word does not hold the expected value: no sleep at all.
        assert_eq!(wait(&word, 1, Duration::from_secs(30)), Woke::Recheck);
        assert_eq!(wake(&word, i32::MAX), 0);
    }

    #[test]
    fn a_wake_ends_a_queued_wait() {
        let word = Arc::new(AtomicU32::new(0));
        let sleeper = {
            let word = word.clone();
            std::thread::spawn(move || {
                let mut timed_out = 0;
                while word.load(Ordering::SeqCst) == 0 {
                    if wait(&word, 0, Duration::from_secs(30)) == Woke::TimedOut {
                        timed_out += 1;
                    }
                }
                timed_out
            })
        };
        // A wake that finds the sleeper queued reports it (the word unchanged: it sleeps again).
        while wake(&word, i32::MAX) == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        word.store(1, Ordering::SeqCst);
        wake(&word, i32::MAX);
        assert_eq!(sleeper.join().unwrap(), 0, "every wait ended by a wake");
    }
}
