//! Placement of every transport's processes (and of the `threads` transport's threads): by
//! default each is pinned to one CPU, spread as the runtime spreads its own processes
//! ([`wire::affinity::spread_cpu`], offset 0: the plant on the first CPU, agent `i` on the
//! `(i + 1) mod m`-th), so that the runtime is compared with baselines placed alike;
//! `--no-pin` leaves every transport to the scheduler.

use std::io;

use wire::affinity::{Role, spread_cpu};

use crate::protocol::Spec;

/// The CPU `role` is pinned to in this run, if the run pins.
pub fn cpu(spec: &Spec, role: Role) -> Option<usize> {
    spec.pin
        .as_deref()
        .and_then(|cpus| spread_cpu(role, cpus, 0))
}

/// Pins the calling thread to `cpu` (if any) until dropped; then its former CPU set is back.
pub struct ThreadPin {
    previous: Option<libc::cpu_set_t>,
}

impl ThreadPin {
    pub fn new(cpu: Option<usize>) -> io::Result<Self> {
        let Some(cpu) = cpu else {
            return Ok(Self { previous: None });
        };
        // SAFETY: a zeroed cpu_set_t is an empty set; sched_getaffinity writes at most its size
        // for the calling thread (pid 0).
        let mut previous: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        let rc = unsafe { libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut previous) };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
        wire::affinity::pin_to(cpu)?;
        Ok(Self {
            previous: Some(previous),
        })
    }
}

impl Drop for ThreadPin {
    fn drop(&mut self) {
        if let Some(previous) = &self.previous {
            // SAFETY: restores a set read from this thread; pid 0 is the calling thread.
            unsafe {
                libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), previous);
            }
        }
    }
}
