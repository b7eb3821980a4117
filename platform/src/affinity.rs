//! The CPUs a thread may run on (`sched_getaffinity` / `sched_setaffinity`).
//!
//! A set applies to the calling thread; threads it starts later inherit it, and so do
//! processes it spawns (see [`crate::process::die_with_parent`] for one pinned from its start).

use std::io;

use thiserror::Error;

/// A CPU affinity could not be read or set.
#[derive(Debug, Error)]
pub enum AffinityError {
    #[error("cannot read the CPUs this thread may run on: {0}")]
    Read(#[source] io::Error),
    #[error("cannot restrict this thread to CPUs {cpus:?}: {source}")]
    Set { cpus: Vec<usize>, source: io::Error },
    #[error("CPU {cpu} is past the largest CPU set ({max} CPUs)")]
    OutOfRange { cpu: usize, max: usize },
}

/// A set of CPUs.
#[derive(Clone, Copy)]
pub struct CpuSet(libc::cpu_set_t);

impl std::fmt::Debug for CpuSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("CpuSet").field(&self.cpus()).finish()
    }
}

impl CpuSet {
    /// How many CPUs a set can name (0..MAX).
    pub const MAX: usize = 8 * size_of::<libc::cpu_set_t>();

    /// The empty set.
    pub fn empty() -> Self {
        // SAFETY: cpu_set_t is a plain bit array; all-zero is the empty set.
        Self(unsafe { std::mem::zeroed() })
    }

    /// The set of the one CPU `cpu`.
    pub fn single(cpu: usize) -> Result<Self, AffinityError> {
        if cpu >= Self::MAX {
            return Err(AffinityError::OutOfRange {
                cpu,
                max: Self::MAX,
            });
        }
        let mut set = Self::empty();
        // SAFETY: CPU_SET writes one bit of `set`, at an index below its capacity.
        unsafe { libc::CPU_SET(cpu, &mut set.0) };
        Ok(set)
    }

    /// The CPUs of the set, in increasing order.
    pub fn cpus(&self) -> Vec<usize> {
        (0..Self::MAX)
            // SAFETY: CPU_ISSET only reads `self`, at indices below its capacity.
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &self.0) })
            .collect()
    }

    /// The CPUs the calling thread may run on.
    pub fn of_this_thread() -> Result<Self, AffinityError> {
        let mut set = Self::empty();
        // SAFETY: pid 0 is the calling thread; the pointer and size describe `set`, which the
        // call writes at most.
        let rc = unsafe { libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut set.0) };
        if rc != 0 {
            return Err(AffinityError::Read(io::Error::last_os_error()));
        }
        Ok(set)
    }

    /// Restricts the calling thread to the CPUs of the set.
    pub fn apply_to_this_thread(&self) -> Result<(), AffinityError> {
        if self.apply_raw() {
            Ok(())
        } else {
            Err(AffinityError::Set {
                cpus: self.cpus(),
                source: io::Error::last_os_error(),
            })
        }
    }

    /// `sched_setaffinity` of the calling thread; false if it failed (`errno` says why).
    /// Async-signal-safe (allocates nothing): also used between fork and exec.
    pub(crate) fn apply_raw(&self) -> bool {
        // SAFETY: pid 0 is the calling thread; the pointer and size describe `self`, which the
        // call only reads.
        unsafe { libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &self.0) == 0 }
    }
}

/// The CPUs the calling thread may run on, in increasing order.
pub fn allowed_cpus() -> Result<Vec<usize>, AffinityError> {
    Ok(CpuSet::of_this_thread()?.cpus())
}

/// The CPU the calling thread runs on now (`None` if the system cannot say). A read of the
/// vDSO, no system call on x86-64: cheap enough for every message.
pub fn current_cpu() -> Option<usize> {
    // SAFETY: sched_getcpu takes no arguments and touches no memory of the caller's.
    let cpu = unsafe { libc::sched_getcpu() };
    usize::try_from(cpu).ok()
}

/// Pins the calling thread (and the threads it starts later) to `cpu`.
pub fn pin_to(cpu: usize) -> Result<(), AffinityError> {
    CpuSet::single(cpu)?.apply_to_this_thread()
}

/// Pins the calling thread to a CPU until dropped; then its former CPU set is back. A process
/// the thread starts meanwhile starts on that CPU from its first instruction (a child inherits
/// the CPU set of the thread that spawns it), with no work between fork and exec.
pub struct ThreadPin {
    previous: Option<CpuSet>,
}

impl ThreadPin {
    /// Pins the calling thread to `cpu`; `None` changes nothing.
    pub fn new(cpu: Option<usize>) -> Result<Self, AffinityError> {
        let Some(cpu) = cpu else {
            return Ok(Self { previous: None });
        };
        let previous = CpuSet::of_this_thread()?;
        pin_to(cpu)?;
        Ok(Self {
            previous: Some(previous),
        })
    }
}

impl Drop for ThreadPin {
    fn drop(&mut self) {
        if let Some(previous) = &self.previous {
            // A set this thread had: it can only fail if the CPUs went offline since.
            previous.apply_to_this_thread().ok();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_pin_holds_while_it_lives() {
        let before = CpuSet::of_this_thread().unwrap().cpus();
        let last = *before.last().unwrap();
        std::thread::spawn(move || {
            {
                let _pin = ThreadPin::new(Some(last)).unwrap();
                assert_eq!(allowed_cpus().unwrap(), vec![last]);
            }
            assert_eq!(allowed_cpus().unwrap(), before);
            let _none = ThreadPin::new(None).unwrap();
            assert_eq!(allowed_cpus().unwrap(), before);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn this_thread_may_run_somewhere_and_can_be_pinned_and_restored() {
        let before = CpuSet::of_this_thread().unwrap();
        let cpus = before.cpus();
        assert!(!cpus.is_empty());
        let last = *cpus.last().unwrap();
        // A thread of its own, so that no other test's thread is pinned.
        std::thread::spawn(move || {
            pin_to(last).unwrap();
            assert_eq!(allowed_cpus().unwrap(), vec![last]);
            before.apply_to_this_thread().unwrap();
            assert_eq!(allowed_cpus().unwrap(), cpus);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_cpu_past_the_set_is_refused() {
        assert!(matches!(
            pin_to(CpuSet::MAX),
            Err(AffinityError::OutOfRange { .. })
        ));
        assert_eq!(CpuSet::single(3).unwrap().cpus(), vec![3]);
        assert_eq!(CpuSet::empty().cpus(), Vec::<usize>::new());
    }
}
