//! The spare agent processes of a run (`spares = K`), as a state machine: which spares exist
//! and which have joined the run, which one takes over a dead agent, how many to start to
//! keep `K`, and when to give up refilling. It reads no clock and starts nothing.
//!
//! ```text
//!   started           said `ready`              assigned an agent's id
//!   ───────► Starting ─────────────► Ready ──────────────────────────► (an agent, not a spare)
//!               │ exited                │ exited
//!               ▼                       ▼
//!            (gone; a failure in a row) (gone)
//! ```
//!
//! A spare has no command board and no token until it is assigned: the supervisor then gives
//! it the agent's id, a new incarnation and a new token (the plant learns the token from the
//! roster first), and the spare opens that incarnation's board. The oldest ready spare is
//! taken first; one still starting is taken when none is ready (it has a head start on a
//! process started then). A restart whose backoff may be skipped ([`SparePool::reserve`]) is
//! one of a process that had worked: a process that died before its first accepted command
//! may be a crash loop, and waits out its delay as a fresh restart would.

/// Spares that die before joining the run, in a row, after which no more are started.
pub const FAILED_STARTS_LIMIT: u32 = 3;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Spare {
    pid: u32,
    ready: bool,
    /// When it was started ([`wire::clock`] ns).
    started_ns: u64,
    /// Not ready in time: it is being killed, and no longer handed anything.
    given_up: bool,
}

/// Who takes over an agent whose restart is due.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Handoff {
    /// The spare `pid`; `ready`: it had joined the run.
    Spare { pid: u32, ready: bool },
    /// No spare: start a new process.
    Fresh,
}

/// The spares of a run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SparePool {
    target: usize,
    /// Oldest first.
    spares: Vec<Spare>,
    failed_starts: u32,
    /// Ready spares promised to restarts that skip their backoff and are not carried out yet.
    reserved: usize,
    /// Spares started over the run.
    pub started: u64,
    /// Spares that took over an agent.
    pub used: u64,
}

impl SparePool {
    /// A pool that keeps `target` spares.
    pub fn new(target: usize) -> Self {
        Self {
            target,
            spares: Vec::new(),
            failed_starts: 0,
            reserved: 0,
            started: 0,
            used: 0,
        }
    }

    pub fn target(&self) -> usize {
        self.target
    }

    /// Spares to start now to have `target` (none once [`FAILED_STARTS_LIMIT`] died in a row
    /// before joining).
    pub fn to_start(&self) -> usize {
        if self.gave_up() {
            0
        } else {
            self.target.saturating_sub(self.spares.len())
        }
    }

    /// True once [`FAILED_STARTS_LIMIT`] spares in a row died before they joined the run.
    pub fn gave_up(&self) -> bool {
        self.failed_starts >= FAILED_STARTS_LIMIT
    }

    /// The spare `pid` was started at `now_ns`.
    pub fn started(&mut self, pid: u32, now_ns: u64) {
        self.spares.push(Spare {
            pid,
            ready: false,
            started_ns: now_ns,
            given_up: false,
        });
        self.started += 1;
    }

    /// The spares started more than `timeout_ns` before `now_ns` that have not said they are
    /// ready (each once): to be killed, as an agent that never connects is. Their exits count as
    /// failed starts, so a run whose spares never get ready stops starting them (and a lockstep
    /// run stops waiting for them).
    pub fn overdue(&mut self, now_ns: u64, timeout_ns: u64) -> Vec<u32> {
        self.spares
            .iter_mut()
            .filter(|s| !s.ready && !s.given_up && now_ns.saturating_sub(s.started_ns) > timeout_ns)
            .map(|s| {
                s.given_up = true;
                s.pid
            })
            .collect()
    }

    /// The spare `pid` has joined the run and waits; false if it is not one of the pool's (or
    /// was given up on).
    pub fn ready(&mut self, pid: u32) -> bool {
        let Some(spare) = self.spares.iter_mut().find(|s| s.pid == pid && !s.given_up) else {
            return false;
        };
        spare.ready = true;
        self.failed_starts = 0;
        true
    }

    pub fn ready_count(&self) -> usize {
        self.spares.iter().filter(|s| s.ready).count()
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.spares.len()
    }

    pub fn is_empty(&self) -> bool {
        self.spares.is_empty()
    }

    /// True if `pid` is a spare of the pool (not yet assigned).
    #[cfg(test)]
    pub fn contains(&self, pid: u32) -> bool {
        self.spares.iter().any(|s| s.pid == pid)
    }

    /// Whether the restart of an agent whose process `worked` (its first command was
    /// accepted) may be carried out at once, skipping its backoff: true if a ready spare is
    /// there to take it, which is then promised to it (agents killed together each get one
    /// while they last; the others wait out their delay).
    pub fn reserve(&mut self, worked: bool) -> bool {
        let free = worked && self.ready_count() > self.reserved;
        if free {
            self.reserved += 1;
        }
        free
    }

    /// True when every spare is started and ready (or no more are started): a lockstep run's
    /// scheduled faults wait for this, so that whether a spare serves one does not depend on
    /// how fast the machine started the spares.
    pub fn settled(&self) -> bool {
        self.gave_up() || (self.spares.len() >= self.target && self.ready_count() >= self.target)
    }

    /// An agent's restart is due: the oldest ready spare takes it, else the oldest one still
    /// starting, else a new process. The spare taken leaves the pool (and is to be replaced).
    pub fn handoff(&mut self) -> Handoff {
        let at = self
            .spares
            .iter()
            .position(|s| s.ready)
            .or_else(|| self.spares.iter().position(|s| !s.given_up));
        match at {
            Some(at) => {
                let spare = self.spares.remove(at);
                if spare.ready {
                    self.reserved = self.reserved.saturating_sub(1);
                }
                self.used += 1;
                Handoff::Spare {
                    pid: spare.pid,
                    ready: spare.ready,
                }
            }
            None => Handoff::Fresh,
        }
    }

    /// A spare that was taken could not be told its assignment (it had died): it was no
    /// handoff.
    pub fn handoff_failed(&mut self) {
        self.used = self.used.saturating_sub(1);
    }

    /// The idle spare `pid` exited; false if it is not one of the pool's (an assigned one is an
    /// agent). One that had not joined the run counts as a failed start.
    pub fn exited(&mut self, pid: u32) -> bool {
        let Some(at) = self.spares.iter().position(|s| s.pid == pid) else {
            return false;
        };
        if self.spares.remove(at).ready {
            // A promised spare is gone: the restart it was promised to still comes (fresh).
            self.reserved = self.reserved.min(self.ready_count());
        } else {
            self.failed_starts += 1;
        }
        true
    }

    /// Every spare left, for the end of the run; the pool is empty and starts no more.
    pub fn release_all(&mut self) -> Vec<u32> {
        self.target = 0;
        self.reserved = 0;
        self.spares.drain(..).map(|s| s.pid).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pool_is_filled_to_its_target_and_refilled_after_a_handoff() {
        let mut pool = SparePool::new(2);
        assert_eq!(pool.to_start(), 2);
        pool.started(10, 0);
        pool.started(11, 0);
        assert_eq!((pool.to_start(), pool.len(), pool.ready_count()), (0, 2, 0));
        assert!(pool.ready(11));
        assert!(!pool.ready(99), "not a spare of the pool");
        // The ready one goes first, though it is younger.
        assert_eq!(
            pool.handoff(),
            Handoff::Spare {
                pid: 11,
                ready: true
            }
        );
        assert!(!pool.contains(11), "an assigned spare is an agent");
        assert_eq!(pool.to_start(), 1);
        // Then the one still starting, then none.
        assert_eq!(
            pool.handoff(),
            Handoff::Spare {
                pid: 10,
                ready: false
            }
        );
        assert_eq!(pool.handoff(), Handoff::Fresh);
        assert_eq!((pool.used, pool.started, pool.to_start()), (2, 2, 2));
        pool.handoff_failed();
        assert_eq!(pool.used, 1);
    }

    #[test]
    fn the_oldest_ready_spare_is_taken_first() {
        let mut pool = SparePool::new(3);
        for pid in [1, 2, 3] {
            pool.started(pid, 0);
        }
        pool.ready(3);
        pool.ready(2);
        assert_eq!(
            pool.handoff(),
            Handoff::Spare {
                pid: 2,
                ready: true
            }
        );
        assert_eq!(
            pool.handoff(),
            Handoff::Spare {
                pid: 3,
                ready: true
            }
        );
    }

    /// Only the restart of a process that had worked skips its delay, and only while a ready
    /// spare is there for it: agents killed together share the ready spares.
    #[test]
    fn the_backoff_is_skipped_for_a_process_that_worked_while_ready_spares_last() {
        let mut pool = SparePool::new(2);
        assert!(!pool.reserve(true), "no spare");
        assert!(!pool.settled());
        pool.started(5, 0);
        pool.started(6, 0);
        assert!(!pool.reserve(true), "no spare has joined yet");
        pool.ready(5);
        assert!(!pool.settled());
        pool.ready(6);
        assert!(pool.settled());
        assert!(!pool.reserve(false), "it may be a crash loop");
        // Three agents killed at once: two spares.
        assert!(pool.reserve(true));
        assert!(pool.reserve(true));
        assert!(!pool.reserve(true), "both spares are promised");
        assert!(matches!(pool.handoff(), Handoff::Spare { pid: 5, .. }));
        assert!(!pool.reserve(true), "the other one is still promised");
        assert!(matches!(pool.handoff(), Handoff::Spare { pid: 6, .. }));
        pool.started(7, 0);
        pool.ready(7);
        assert!(pool.reserve(true), "a refilled spare is free again");
        // A promised spare that dies frees its promise.
        assert!(pool.exited(7));
        pool.started(8, 0);
        pool.ready(8);
        assert!(pool.reserve(true));
    }

    #[test]
    fn spares_that_die_before_joining_in_a_row_stop_the_refills() {
        let mut pool = SparePool::new(1);
        for pid in 0..FAILED_STARTS_LIMIT - 1 {
            pool.started(pid, 0);
            assert!(pool.exited(pid));
            assert_eq!(pool.to_start(), 1);
        }
        // One that joins clears the count; losing it once ready is no failed start.
        pool.started(50, 0);
        pool.ready(50);
        assert!(pool.exited(50));
        assert!(!pool.exited(50), "gone already");
        for pid in 100..100 + FAILED_STARTS_LIMIT {
            assert!(!pool.gave_up());
            pool.started(pid, 0);
            pool.exited(pid);
        }
        assert!(pool.gave_up());
        assert_eq!(pool.to_start(), 0);
    }

    #[test]
    fn a_spare_not_ready_in_time_is_given_up_once_and_never_handed_an_agent() {
        let mut pool = SparePool::new(2);
        pool.started(1, 0);
        pool.started(2, 50);
        pool.ready(2);
        assert_eq!(pool.overdue(100, 100), Vec::<u32>::new(), "not yet");
        assert_eq!(pool.overdue(101, 100), vec![1]);
        assert_eq!(pool.overdue(500, 100), Vec::<u32>::new(), "once");
        assert!(!pool.ready(1), "too late: it is being killed");
        assert!(matches!(pool.handoff(), Handoff::Spare { pid: 2, .. }));
        assert_eq!(
            pool.handoff(),
            Handoff::Fresh,
            "the overdue one is not handed anything"
        );
        assert!(pool.exited(1));
        assert!(!pool.gave_up(), "one failed start");
    }

    #[test]
    fn at_the_end_every_spare_is_released_and_none_started() {
        let mut pool = SparePool::new(2);
        pool.started(7, 0);
        pool.started(8, 0);
        pool.ready(7);
        assert_eq!(pool.release_all(), vec![7, 8]);
        assert!(pool.is_empty());
        assert_eq!(pool.to_start(), 0);
        assert_eq!(pool.handoff(), Handoff::Fresh);
    }
}
