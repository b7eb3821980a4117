//! The realtime tick schedule: tick `k` is due at `start + k * period`, and the process that
//! keeps it (the plant, and the bench's `timer` transport, which is this schedule alone) sleeps
//! until [`Schedule::spin`] before a tick, then spins on the clock until the tick is due.
//!
//! Sleeping to the very instant does not work on these machines: a timed sleep ends 40-100 us
//! late at the median and milliseconds late at its worst, and a process that wakes among
//! dozens of polling ones waits for their turns first. Waking early and spinning trades CPU
//! for punctuality; the spin does not yield, since a yield on a loaded machine gives the core
//! to a busy process for a whole time slice (see [`Waiter::sleep_until`]).

use std::time::{Duration, Instant};

use crate::wake::{Wait, Waiter};

/// A fixed-rate schedule of ticks, counted from its start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    start: Instant,
    period: Duration,
    spin: Duration,
}

impl Schedule {
    /// How long before a tick the plant stops sleeping and spins until the tick is due. It
    /// must wake before the agents do ([`crate::WaitPolicy::PACED_LEAD`] before the tick): a
    /// plant woken among dozens of polling agents waited up to 3 ms for the core.
    pub const SPIN: Duration = Duration::from_micros(300);

    /// [`Schedule::SPIN`] for a plant under SCHED_FIFO: its timed wake-up is not queued behind
    /// ordinary processes, and its spinning starves every other process of its CPU, so it
    /// wakes later. It must stay above
    /// [`crate::WaitPolicy::FIFO_PACED_LEAD`], when realtime agents wake.
    pub const SPIN_FIFO: Duration = Duration::from_micros(100);

    /// Ticks every `period` from `start` (tick 0 is due at `start`), spinning [`Self::SPIN`]
    /// before each.
    pub fn new(start: Instant, period: Duration) -> Self {
        Self {
            start,
            period,
            spin: Self::SPIN,
        }
    }

    /// The same schedule with `spin` of spinning before each tick.
    pub fn with_spin(self, spin: Duration) -> Self {
        Self { spin, ..self }
    }

    pub fn period(&self) -> Duration {
        self.period
    }

    pub fn spin(&self) -> Duration {
        self.spin
    }

    /// When tick `k` is due (absolute, so that the schedule does not drift).
    pub fn due(&self, k: u64) -> Instant {
        self.start + self.period.mul_f64(k as f64)
    }

    /// Waits until tick `k` is due: sleeps until [`Schedule::spin`] before it (with 1 ns timer
    /// slack), then spins until it is due. [`Wait::Ready`] carries the instant the wait found
    /// the tick due (see [`Waiter::sleep_until`]); [`Wait::Stopped`] if SIGINT or SIGTERM came
    /// first.
    pub fn wait_for(&self, k: u64) -> Wait<Instant> {
        self.wait_until(self.due(k))
    }

    /// [`Schedule::wait_for`] an instant of this schedule's making.
    pub fn wait_until(&self, due: Instant) -> Wait<Instant> {
        Waiter::sleep_until(due, self.spin)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_counted_from_the_start_without_drift() {
        let start = Instant::now();
        let s = Schedule::new(start, Duration::from_millis(1));
        assert_eq!(s.due(0), start);
        assert_eq!(s.due(1000), start + Duration::from_secs(1));
        assert_eq!(s.spin(), Schedule::SPIN);
        assert_eq!(s.with_spin(Duration::ZERO).spin(), Duration::ZERO);
    }

    #[test]
    fn a_wait_ends_at_or_after_the_tick() {
        let s = Schedule::new(Instant::now(), Duration::from_millis(2));
        let Wait::Ready(woke) = s.wait_for(1) else {
            panic!("the wait was stopped");
        };
        assert!(woke >= s.due(1));
        assert!(Instant::now() >= woke);
    }
}
