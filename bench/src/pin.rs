//! Placement of every transport's processes (and of the `threads` transport's threads): by
//! default each is pinned to one CPU, spread as the runtime spreads its own processes
//! ([`wire::affinity::spread_cpu`], offset 0: the plant on the first CPU, agent `i` of `n` in
//! arc `floor(i m / n)` on the `(arc + 1) mod m`-th), so that the runtime is compared with
//! baselines placed alike;
//! `--no-pin` leaves every transport to the scheduler.

use wire::affinity::{Role, spread_cpu};

use crate::protocol::Spec;

/// The CPU `role` is pinned to in this run, if the run pins.
pub fn cpu(spec: &Spec, role: Role) -> Option<usize> {
    spec.pin
        .as_deref()
        .and_then(|cpus| spread_cpu(role, cpus, 0))
}

/// Pins the calling thread to `cpu` (if any) until dropped.
pub use platform::affinity::ThreadPin;
