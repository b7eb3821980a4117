//! The restart policy of one supervised process (an agent, or the plant), as a state machine:
//! it is told when the process ended and how, when a new one started and when that one began
//! to work; it answers whether and when to start the next. It reads no clock and starts
//! nothing: every time is a `now` given to it, in nanoseconds of [`wire::clock`].
//!
//! The rules (the scenario's `restart`, `max_restarts`, `restart_backoff_ms` and
//! `restart_backoff_max_ms`):
//! - `always` restarts whatever the ending, `on-failure` unless the process exited with status
//!   0 on its own (a process the supervisor killed has failed), `never` never;
//! - at most `max_restarts` restarts in the whole run;
//! - the delay is `restart_backoff_ms * 2^f`, at most `restart_backoff_max_ms`, where `f`
//!   counts the restarts in a row that failed again: a process that worked (an agent: its
//!   first command was accepted) for `restart_backoff_max_ms` before it ended starts over from
//!   the first delay. The plant is never told that it works, so its delay only grows.

use scenario::RestartPolicy;

/// How a process ended, as the restart policy sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// It exited on its own with status 0.
    Success,
    /// It exited on its own with another status, or died of a signal the supervisor did not send.
    Failure,
    /// The supervisor killed it (an injected fault, or it was hung or never connected).
    Killed,
}

/// The scenario's restart settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rules {
    pub policy: RestartPolicy,
    /// Restarts allowed per process over the run.
    pub max_restarts: u32,
    /// The first delay, ms.
    pub backoff_ms: u64,
    /// The longest delay, ms; also how long a process must work to start over from the first.
    pub backoff_max_ms: u64,
}

impl Rules {
    /// True if the policy restarts a process that ended so.
    pub fn wanted(&self, ending: Ending) -> bool {
        match self.policy {
            RestartPolicy::Always => true,
            RestartPolicy::OnFailure => ending != Ending::Success,
            RestartPolicy::Never => false,
        }
    }

    /// The delay before the restart after `failures` restarts in a row that failed, ns:
    /// `backoff_ms * 2^failures`, at most `backoff_max_ms`.
    pub fn backoff_ns(&self, failures: u32) -> u64 {
        let ms = self
            .backoff_ms
            .saturating_mul(1u64.checked_shl(failures).unwrap_or(u64::MAX))
            .min(self.backoff_max_ms);
        ms.saturating_mul(1_000_000)
    }

    /// The policy's name as the scenario spells it.
    pub fn policy_name(&self) -> &'static str {
        match self.policy {
            RestartPolicy::Always => "always",
            RestartPolicy::OnFailure => "on-failure",
            RestartPolicy::Never => "never",
        }
    }
}

/// What to do about a process that ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Start a new process at `at_ns` (see [`Restarts::take_due`]).
    Restart { at_ns: u64 },
    /// The policy does not restart a process that ended this way.
    NotWanted,
    /// `max_restarts` restarts are done.
    Exhausted,
}

impl Decision {
    pub fn restarts(self) -> bool {
        matches!(self, Decision::Restart { .. })
    }
}

/// The restart state of one process.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Restarts {
    /// Restarts carried out.
    done: u32,
    /// Restarts in a row whose process did not work long enough: the exponent of the delay.
    failures: u32,
    /// When the current process began to work.
    working_since_ns: Option<u64>,
    /// When the decided restart is due.
    due_ns: Option<u64>,
}

impl Restarts {
    pub fn new() -> Self {
        Self::default()
    }

    /// Restarts carried out so far.
    pub fn done(&self) -> u32 {
        self.done
    }

    /// A new process was started: it has not worked yet.
    pub fn started(&mut self) {
        self.working_since_ns = None;
    }

    /// The current process did its work at `now_ns` (the first time counts).
    pub fn working(&mut self, now_ns: u64) {
        self.working_since_ns.get_or_insert(now_ns);
    }

    /// True once the current process has worked (an agent: its first command was accepted).
    pub fn worked(&self) -> bool {
        self.working_since_ns.is_some()
    }

    /// Makes a decided restart due at `now_ns` already, skipping the rest of its delay (a
    /// ready spare takes over: nothing is started). No restart decided, nothing changes.
    pub fn hasten(&mut self, now_ns: u64) {
        if let Some(due) = &mut self.due_ns {
            *due = (*due).min(now_ns);
        }
    }

    /// The current process ended at `now_ns`: restart it, and when?
    pub fn ended(&mut self, rules: &Rules, ending: Ending, now_ns: u64) -> Decision {
        let stable_ns = rules.backoff_max_ms.saturating_mul(1_000_000);
        if self
            .working_since_ns
            .is_some_and(|t| now_ns.saturating_sub(t) >= stable_ns)
        {
            self.failures = 0;
        }
        if !rules.wanted(ending) {
            return Decision::NotWanted;
        }
        if self.done >= rules.max_restarts {
            return Decision::Exhausted;
        }
        let at_ns = now_ns.saturating_add(rules.backoff_ns(self.failures));
        self.failures = self.failures.saturating_add(1);
        self.due_ns = Some(at_ns);
        Decision::Restart { at_ns }
    }

    /// True if the decided restart is due at `now_ns`; it then counts as carried out (whether
    /// or not the new process manages to start) and is not due again.
    pub fn take_due(&mut self, now_ns: u64) -> bool {
        if self.due_ns.is_some_and(|t| now_ns >= t) {
            self.due_ns = None;
            self.done += 1;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn rules(policy: RestartPolicy) -> Rules {
        Rules {
            policy,
            max_restarts: 3,
            backoff_ms: 20,
            backoff_max_ms: 100,
        }
    }

    #[test]
    fn each_policy_restarts_what_it_says() {
        use Ending::*;
        let wanted = |p| [Success, Failure, Killed].map(|e| rules(p).wanted(e));
        assert_eq!(wanted(RestartPolicy::Always), [true, true, true]);
        assert_eq!(wanted(RestartPolicy::OnFailure), [false, true, true]);
        assert_eq!(wanted(RestartPolicy::Never), [false, false, false]);
        let mut r = Restarts::new();
        let never = rules(RestartPolicy::Never);
        assert_eq!(r.ended(&never, Killed, 0), Decision::NotWanted);
        assert!(!r.take_due(u64::MAX), "nothing was decided");
        let on_failure = rules(RestartPolicy::OnFailure);
        assert_eq!(r.ended(&on_failure, Success, 0), Decision::NotWanted);
        assert_eq!(r.done(), 0);
    }

    #[test]
    fn backoff_doubles_up_to_the_cap() {
        let r = rules(RestartPolicy::Always);
        let ms: Vec<u64> = (0..5).map(|f| r.backoff_ns(f) / MS).collect();
        assert_eq!(ms, vec![20, 40, 80, 100, 100]);
        assert_eq!(r.backoff_ns(200), 100 * MS);
        let huge = Rules {
            backoff_ms: u64::MAX,
            backoff_max_ms: u64::MAX,
            ..r
        };
        assert_eq!(huge.backoff_ns(3), u64::MAX, "saturates, does not wrap");
    }

    #[test]
    fn a_restart_is_due_after_its_delay_and_taken_once() {
        let rules = rules(RestartPolicy::OnFailure);
        let mut r = Restarts::new();
        let d = r.ended(&rules, Ending::Failure, 1_000 * MS);
        assert_eq!(d, Decision::Restart { at_ns: 1_020 * MS });
        assert!(d.restarts());
        assert!(!r.take_due(1_020 * MS - 1));
        assert_eq!(r.done(), 0);
        assert!(r.take_due(1_020 * MS));
        assert!(!r.take_due(2_000 * MS), "taken already");
        assert_eq!(r.done(), 1);
    }

    /// Restarts that fail again in a row double the delay; `max_restarts` ends it.
    #[test]
    fn failing_restarts_back_off_until_max_restarts() {
        let rules = rules(RestartPolicy::Always);
        let mut r = Restarts::new();
        let mut now = 0;
        let mut delays = Vec::new();
        for _ in 0..3 {
            r.started();
            let Decision::Restart { at_ns } = r.ended(&rules, Ending::Killed, now) else {
                panic!("restarts are left");
            };
            delays.push((at_ns - now) / MS);
            now = at_ns;
            assert!(r.take_due(now));
            // It works at once, but not for long.
            r.working(now);
            now += 50 * MS;
        }
        assert_eq!(delays, vec![20, 40, 80]);
        assert_eq!(r.done(), 3);
        assert_eq!(r.ended(&rules, Ending::Killed, now), Decision::Exhausted);
        assert!(!r.take_due(u64::MAX));
    }

    /// A process that worked for `restart_backoff_max_ms` starts over from the first delay;
    /// the time counts from its first work, not from its start.
    #[test]
    fn working_long_enough_starts_the_backoff_over() {
        let rules = Rules {
            max_restarts: 10,
            ..rules(RestartPolicy::Always)
        };
        let mut r = Restarts::new();
        let delay = |r: &mut Restarts, now| match r.ended(&rules, Ending::Failure, now) {
            Decision::Restart { at_ns } => {
                assert!(r.take_due(at_ns));
                r.started();
                (at_ns - now) / MS
            }
            other => panic!("{other:?}"),
        };
        assert_eq!(delay(&mut r, 0), 20);
        assert_eq!(delay(&mut r, 100 * MS), 40);
        // Started at 140 ms, worked from 500 ms, ended at 599 ms: 99 ms of work.
        r.working(500 * MS);
        r.working(550 * MS);
        assert_eq!(delay(&mut r, 599 * MS), 80);
        // Worked exactly restart_backoff_max_ms.
        r.working(1_000 * MS);
        assert_eq!(delay(&mut r, 1_100 * MS), 20);
        // The new process has not worked: its end is a failure in a row.
        assert_eq!(delay(&mut r, 1_300 * MS), 40);
    }

    /// The plant is never told that it works: its delay grows with every restart.
    #[test]
    fn without_work_the_delay_only_grows() {
        let rules = Rules {
            max_restarts: 10,
            ..rules(RestartPolicy::OnFailure)
        };
        let mut r = Restarts::new();
        let mut delays = Vec::new();
        let mut now = 0;
        for _ in 0..5 {
            let Decision::Restart { at_ns } = r.ended(&rules, Ending::Killed, now) else {
                panic!("restarts are left");
            };
            delays.push((at_ns - now) / MS);
            assert!(r.take_due(at_ns));
            now = at_ns + 10_000 * MS;
        }
        assert_eq!(delays, vec![20, 40, 80, 100, 100]);
    }

    #[test]
    fn a_hastened_restart_is_due_at_once_and_only_a_decided_one() {
        let rules = rules(RestartPolicy::Always);
        let mut r = Restarts::new();
        r.hasten(0);
        assert!(!r.take_due(u64::MAX), "nothing was decided");
        r.started();
        assert!(!r.worked());
        r.working(5 * MS);
        assert!(r.worked());
        assert_eq!(
            r.ended(&rules, Ending::Killed, 10 * MS),
            Decision::Restart { at_ns: 30 * MS }
        );
        assert!(!r.take_due(10 * MS));
        r.hasten(10 * MS);
        assert!(r.take_due(10 * MS));
        assert_eq!(r.done(), 1);
        // The delay still grows for the next one: hastening skips a delay, not the count.
        r.started();
        assert_eq!(
            r.ended(&rules, Ending::Killed, 20 * MS),
            Decision::Restart { at_ns: 60 * MS }
        );
    }

    #[test]
    fn policy_names_are_the_scenario_s() {
        let names = [
            RestartPolicy::Always,
            RestartPolicy::OnFailure,
            RestartPolicy::Never,
        ]
        .map(|p| rules(p).policy_name());
        assert_eq!(names, ["always", "on-failure", "never"]);
    }
}
