//! Realtime: ticks on a fixed schedule; each agent's newest command is used while it is fresh.

use std::time::{Duration, Instant};

use anyhow::Result;
use wire::{Schedule, Wait};

use super::Plant;

/// Publish instants of this many recent ticks are kept to age commands.
const PUBLISH_RING: usize = 4096;

/// When each of the last [`PUBLISH_RING`] ticks was published.
struct Published {
    at: Vec<(u64, Instant)>,
}

impl Published {
    /// No tick published yet (`filler` stands in for the instants).
    fn new(filler: Instant) -> Self {
        Self {
            at: vec![(u64::MAX, filler); PUBLISH_RING],
        }
    }

    fn stamp(&mut self, k: u64, published: Instant) {
        self.at[(k as usize) % PUBLISH_RING] = (k, published);
    }

    /// Whether a command answering tick `tick` is at most `max_age` old at `now` (counted from
    /// the tick's publication; a tick too old to be remembered is not fresh).
    fn fresh(&self, tick: u64, now: Instant, max_age: Duration) -> bool {
        let (at_tick, at) = self.at[(tick as usize) % PUBLISH_RING];
        at_tick == tick && now.duration_since(at) <= max_age
    }
}

impl Plant {
    /// Ticks on a fixed schedule `start + k * period`; each agent's newest command is used
    /// unless it is older than `max_command_age` (then its `u` is 0).
    /// Returns the number of ticks done.
    pub(super) fn run_realtime(&mut self) -> Result<u64> {
        let first = self.start_tick;
        let mut published_at = Published::new(Instant::now());
        if first < self.steps {
            self.outbox.observe(&self.swarm, first, 0)?;
            self.outbox.keyframe(&self.swarm, first)?;
        }
        // After the samples above and the ring's first touch (about 100 us together): counted
        // from before them, the first tick went out that late, and the second period was that
        // much short.
        let start = Instant::now();
        let schedule = Schedule::new(start, self.period).with_spin(self.schedule_spin);
        self.open_tick();
        // When the wait for the next tick ended (the first is due at `start`); `None` after a
        // missed deadline, when the next tick is due already and not waited for.
        let mut woke = Some(start);
        for k in first..self.steps {
            // Opened before the wait, and the schedule read after: nothing but the state's
            // write comes between the tick's due time and its publication. It is stamped with
            // the instant the wait ended, as the bench's floor and timer stamp theirs: the same
            // clock reading of the same code, before the way back from the wait, which runs
            // from cold caches after a sleep (0.2-2 us at 100 Hz here, from tick to tick).
            let begun = woke.take().unwrap_or_else(Instant::now);
            let published = self.publish_tick(k, 0, begun)?;
            let scheduled = schedule.due(k - first);
            let next = schedule.due(k - first + 1);
            if !self.pause_if_asked(k)? {
                return Ok(k);
            }
            let late = published.saturating_duration_since(scheduled);
            published_at.stamp(k, published);
            // While the agents answer: the plant would only wait.
            self.inbox.prepare(&self.bus, 1);
            let collected = if self.wait_for_last_answer {
                self.collect_until_all_in(k, next)?
            } else {
                self.collect(k, next)?
            };
            let all_in = match collected {
                Wait::Stopped => return Ok(k),
                Wait::Ready(()) => true,
                Wait::TimedOut => false,
            };
            // With every command in, no newer one can come before the next state: the step is
            // taken now, and the next state goes out when it is due, not after the step's work
            // (the integration and two samples, for observers and for telemetry: tens of
            // microseconds, hundreds from cold caches after a long sleep, all of it in the
            // period jitter when it came after the wait). Otherwise the tick is due: the last
            // commands, then the step with each agent's newest one.
            let swarm = &mut self.swarm;
            if !all_in {
                self.inbox.drain(&self.bus, &self.waiter, swarm, k)?;
            }
            let cycle = swarm.cycle_ns();
            if !swarm.all_answered() {
                swarm.totals.deadline_misses += 1;
            }
            let now = Instant::now();
            let max_age = self.max_command_age;
            let stale = swarm.choose(k, |slot| {
                let (tick, u) = slot.latest?;
                published_at.fresh(tick, now, max_age).then_some((tick, u))
            });
            swarm.totals.stale += stale as u64;
            self.end_tick(k, published, cycle, late.as_nanos() as u64)?;
            self.open_tick();
            if all_in {
                match schedule.wait_until(next) {
                    Wait::Ready(at) => woke = Some(at),
                    Wait::Stopped => return Ok(k + 1),
                    Wait::TimedOut => {}
                }
            }
        }
        Ok(self.steps)
    }
}
