//! The parts of a tick that both loops share: its start, the supervisor's pause, the wait for
//! the agents' commands, its end, and the final state.

use std::cell::Cell;
use std::time::Instant;

use anyhow::Result;
use wire::{Command, RecordHeader, StateHeader, TelemetryHeader, Wait};

use super::Plant;
use super::publish::TickTimes;

impl Plant {
    /// Tick `k` begins now: nobody has answered it yet ([`Plant::open_tick`]), and its state
    /// goes out to the agents ([`Plant::publish_tick`]). Returns the publish instant.
    pub(super) fn begin_tick(&mut self, k: u64, flags: u32) -> Result<Instant> {
        self.open_tick();
        self.publish_tick(k, flags, Instant::now())
    }

    /// Nobody has answered the next tick yet: every slot's answer is cleared (a pass over the
    /// swarm, which realtime makes before it waits for the tick to be due).
    pub(super) fn open_tick(&mut self) {
        let plant_cpu = Command::cpu_word(wire::affinity::current_cpu());
        self.swarm.begin_tick(plant_cpu);
    }

    /// The state of tick `k`, opened, goes out to the agents, stamped as published at
    /// `published` (the tick's begin: now, or when the wait for it ended); returns it.
    pub(super) fn publish_tick(
        &mut self,
        k: u64,
        flags: u32,
        published: Instant,
    ) -> Result<Instant> {
        self.outbox.state(&self.swarm, k, flags, published)?;
        self.swarm.published_at = published;
        Ok(published)
    }

    /// Lockstep, if the roster asks: after publishing the state of tick `k`, waits until the
    /// roster no longer pauses at `k` (the supervisor injects the faults of tick `k`
    /// meanwhile). False on a stop.
    pub(super) fn pause_if_asked(&mut self, k: u64) -> Result<bool> {
        if self.swarm.roster.pause_at != k {
            return Ok(true);
        }
        let (inbox, swarm) = (&self.inbox, &mut self.swarm);
        let outcome = self.waiter.wait(None, || {
            inbox.drain_roster(swarm)?;
            Ok((swarm.roster.pause_at != k).then_some(()))
        })?;
        Ok(outcome != Wait::Stopped)
    }

    /// Takes the agents' commands for tick `k` until every expected agent has answered,
    /// `deadline` passes or a stop is asked. While it polls, the plant keeps its CPU once every
    /// agent still to answer runs on another ([`wire::Waiter::wait_new_keeping_core`]).
    pub(super) fn collect(&mut self, k: u64, deadline: Instant) -> Result<Wait<()>> {
        let (inbox, swarm, waiter, bus) =
            (&mut self.inbox, &mut self.swarm, &self.waiter, &self.bus);
        let keep_core = Cell::new(false);
        let outcome = waiter.wait_new_keeping_core(Some(deadline), &keep_core, || {
            let all_in = inbox.drain(bus, waiter, swarm, k)?;
            keep_core.set(swarm.slots.awaited_beside() == 0);
            Ok(all_in.then_some(()))
        })?;
        Ok(outcome)
    }

    /// [`Plant::collect`] for a realtime plant under SCHED_FIFO: blocks until the last expected
    /// command comes (no poll, and the answers before it wake nobody:
    /// `Waiter::wait_for_rings`), `deadline` passes or a stop is asked.
    ///
    /// Such a plant does not poll (its yield would give the CPU to no ordinary process), and
    /// when a ring woke it, it took the CPU from the agent that rang: two switches per answer,
    /// and beside 64 agents at 1 kHz it missed 3000 deadlines in 3000 ticks. An ordinary plant
    /// keeps [`Plant::collect`]: woken at the deadline, it waited behind the agents still
    /// answering (tens to hundreds of microseconds when their answers overran the period),
    /// where a polling one, among them already, takes its turn sooner.
    pub(super) fn collect_until_all_in(&mut self, k: u64, deadline: Instant) -> Result<Wait<()>> {
        let (inbox, swarm, waiter, bus) =
            (&mut self.inbox, &mut self.swarm, &self.waiter, &self.bus);
        let outcome = waiter.wait_for_rings(Some(deadline), || {
            Ok(if inbox.drain(bus, waiter, swarm, k)? {
                Ok(())
            } else {
                Err(u32::try_from(swarm.unanswered()).unwrap_or(u32::MAX))
            })
        })?;
        Ok(outcome)
    }

    /// The end of tick `k`, its commands chosen: the trajectory record (if one is due), the
    /// step, the telemetry record and the cycle-log line.
    pub(super) fn end_tick(
        &mut self,
        k: u64,
        published: Instant,
        cycle_ns: u64,
        late_ns: u64,
    ) -> Result<()> {
        let period_ns = self.last_published.map_or(TelemetryHeader::NONE, |prev| {
            published.duration_since(prev).as_nanos() as u64
        });
        self.last_published = Some(published);
        if self.outbox.record_due(k) {
            self.outbox.record(&self.swarm, k, cycle_ns, period_ns, 0)?;
        }
        let times = TickTimes {
            published,
            cycle_ns,
            period_ns,
            late_ns,
        };
        // Before the step and the next state: a plant killed after the next state went out
        // (its successor resumes there) has told what it integrated.
        self.outbox.step(&self.swarm, k, &times)?;
        self.swarm.integrate();
        if k + 1 < self.steps {
            self.outbox.observe(&self.swarm, k + 1, 0)?;
        }
        self.outbox.telemetry(&self.swarm, k, times, 0)?;
        self.outbox.log_cycle(cycle_ns)?;
        self.outbox.log_period(period_ns)
    }

    /// The last state (agents exit on it), the last trajectory and telemetry records.
    pub(super) fn publish_final(&mut self, ticks: u64, stopped: bool) -> Result<()> {
        let flags = StateHeader::FINAL | if stopped { StateHeader::STOPPED } else { 0 };
        if self.outbox.record.is_some() {
            let none = TelemetryHeader::NONE;
            self.outbox
                .record(&self.swarm, ticks, none, none, RecordHeader::FINAL)?;
        }
        // The observers' final sample first, as every tick's goes out before its board: an
        // agent exits on the final state, and the supervisor, which reaps it, must have seen the
        // end by then, or it takes the exit for a death.
        self.outbox.observe(&self.swarm, ticks, flags)?;
        let published = self.begin_tick(ticks, flags)?;
        let times = TickTimes::unmeasured(published);
        self.outbox
            .telemetry(&self.swarm, ticks, times, TelemetryHeader::FINAL)
    }
}
