//! Removal of the resources of the namespace's dead nodes: right after a process of the run
//! died (before its successor opens its own ports), and every few seconds for processes the
//! supervisor did not start, with a bounded share of the supervisor's time.

use std::time::{Duration, Instant};

use wire::Namespace;

/// Dead nodes are looked for at least this often...
///
/// Listing the nodes reads and parses a file per process of the run: about 10 ms at n = 64,
/// once a second half of what the supervisor spent in a realtime run at 100 Hz. The deaths it
/// finds this way are only those of processes the supervisor did not start (an observer, a
/// tool); its own children's are cleaned at once.
const PERIOD: Duration = Duration::from_secs(5);
/// ...and at most this share of the time goes into it.
const DUTY: u32 = 50;

/// When the dead nodes are cleaned next.
#[derive(Debug)]
pub struct DeadNodes {
    /// A process died since the last cleaning.
    due: bool,
    last: Instant,
    period: Duration,
}

impl DeadNodes {
    pub fn new(now: Instant) -> Self {
        Self {
            due: false,
            last: now,
            period: PERIOD,
        }
    }

    /// A process of the run died: its resources go at the next cleaning.
    pub fn died(&mut self) {
        self.due = true;
    }

    /// True if a process died since the last cleaning.
    pub fn due(&self) -> bool {
        self.due
    }

    /// True if a cleaning is wanted at `now`: a process died, or the period passed.
    pub fn wanted(&self, now: Instant) -> bool {
        self.due || now.duration_since(self.last) >= self.period
    }

    /// A cleaning ran from `started` to `finished`: the next comes a period later, longer if
    /// cleaning is slow.
    pub fn cleaned(&mut self, started: Instant, finished: Instant) {
        self.period = PERIOD.max(finished.duration_since(started) * DUTY);
        self.last = finished;
        self.due = false;
    }

    /// Cleans if wanted now.
    pub fn clean(&mut self, namespace: &Namespace) {
        let started = Instant::now();
        if !self.wanted(started) {
            return;
        }
        if let Err(e) = namespace.clean_dead_nodes() {
            eprintln!("warning: cannot clean the run's dead nodes: {e}");
        }
        self.cleaned(started, Instant::now());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_death_is_cleaned_at_once_and_otherwise_once_a_period() {
        let t0 = Instant::now();
        let ms = |ms| t0 + Duration::from_millis(ms);
        let mut d = DeadNodes::new(t0);
        assert!(!d.wanted(ms(4_999)));
        assert!(d.wanted(ms(5_000)));
        d.died();
        assert!(d.due() && d.wanted(ms(1)));
        d.cleaned(ms(1), ms(3));
        assert!(!d.due());
        assert!(!d.wanted(ms(5_002)));
        assert!(d.wanted(ms(5_003)));
    }

    #[test]
    fn slow_cleaning_is_done_less_often() {
        let t0 = Instant::now();
        let ms = |ms| t0 + Duration::from_millis(ms);
        let mut d = DeadNodes::new(t0);
        // 200 ms of cleaning: the next one 50 times that later.
        d.cleaned(ms(0), ms(200));
        assert!(!d.wanted(ms(10_199)));
        assert!(d.wanted(ms(10_200)));
    }
}
