//! Lockstep: a tick ends when every expected agent has answered it, or at the timeout.

use anyhow::Result;
use wire::Wait;

use super::Plant;

impl Plant {
    /// Tick `k + 1` starts when every expected agent answered tick `k`, or at the timeout.
    /// Returns the number of ticks done.
    pub(super) fn run_lockstep(&mut self) -> Result<u64> {
        if self.start_tick < self.steps {
            self.outbox.observe(&self.swarm, self.start_tick, 0)?;
            self.outbox.keyframe(&self.swarm, self.start_tick)?;
        }
        for k in self.start_tick..self.steps {
            let published = self.begin_tick(k, 0)?;
            if !self.pause_if_asked(k)? {
                return Ok(k);
            }
            // While the agents answer: the plant would only wait.
            self.inbox.prepare(&self.bus, 1);
            let timeout = match self.swarm.roster.awaits_replacement {
                true => self.startup_timeout.max(self.agent_timeout),
                false => self.agent_timeout,
            };
            if self.collect(k, published + timeout)? == Wait::Stopped {
                return Ok(k);
            }
            let cycle = self.swarm.cycle_ns();
            self.swarm.choose(k, |slot| slot.tick.u.map(|u| (k, u)));
            self.end_tick(k, published, cycle, 0)?;
        }
        Ok(self.steps)
    }
}
