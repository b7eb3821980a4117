//! Before the first tick: the supervisor's first roster and the agents' hellos. A restarted
//! plant skips the hellos: its agents are running and answer its first state, at the tick
//! where its predecessor stopped.

use std::time::{Duration, Instant};

use anyhow::Result;
use wire::{TelemetryHeader, Wait};

use super::Plant;
use super::publish::TickTimes;

/// While it waits for its agents before the first tick, the plant says so this often.
const STARTUP_HEARTBEAT: Duration = Duration::from_millis(20);
/// Boards of next incarnations opened between two looks at the hellos before the first tick.
const PREPARED_PER_LOOK: usize = 8;

impl Plant {
    /// Makes ready for the first tick; false on a stop. `resumed`: this plant takes over a
    /// run (a higher epoch, or a start tick past 0).
    pub(super) fn start(&mut self, resumed: bool) -> Result<bool> {
        self.inbox.mark_boards();
        if !self.await_roster()? {
            return Ok(false);
        }
        if resumed {
            // The boards of the roster's incarnations are opened (and what is on them taken as
            // read) before the first state goes out: opened at the first drain, after it, an
            // agent's answer to that state written meanwhile was taken as read, and a lockstep
            // plant waited `agent_timeout_ms` for an answer it already had.
            self.inbox.follow(&self.bus, &self.swarm)?;
            // The agents wait for this plant: it opens the next boards in its ticks instead.
            return Ok(true);
        }
        let ready = self.await_agents()?;
        // The first tick has every next board open.
        self.inbox.prepare(&self.bus, usize::MAX);
        Ok(ready)
    }

    /// With a roster: waits for the supervisor's first roster; false on a stop.
    fn await_roster(&mut self) -> Result<bool> {
        if !self.inbox.obeys_roster() {
            return Ok(true);
        }
        let deadline = Instant::now() + self.startup_timeout;
        let (inbox, swarm) = (&self.inbox, &mut self.swarm);
        let outcome = self.startup_waiter.wait(Some(deadline), || {
            inbox.drain_roster(swarm)?;
            Ok(swarm.roster.version.map(|_| ()))
        })?;
        match outcome {
            Wait::Ready(()) => Ok(true),
            Wait::Stopped => Ok(false),
            Wait::TimedOut => anyhow::bail!(
                "no roster from the supervisor within {} ms",
                self.startup_timeout.as_millis()
            ),
        }
    }

    /// Waits until every agent has said hello, or until no new one has for the startup timeout
    /// (then it starts without the others); false on a stop. The deadline moves with every new
    /// agent: a run of a thousand agents takes seconds to start them all, and each has the
    /// whole timeout from its own start (the supervisor replaces one that never connects, and
    /// the roster then no longer waits for it). Meanwhile a startup record goes out every few
    /// milliseconds, so that the supervisor sees who is connected.
    fn await_agents(&mut self) -> Result<bool> {
        let start = Instant::now();
        let mut deadline = start + self.startup_timeout;
        let mut connected = self.swarm.slots.connected();
        let mut last_heartbeat = start;
        let k = self.start_tick;
        loop {
            let (inbox, swarm, waiter, bus) = (
                &mut self.inbox,
                &mut self.swarm,
                &self.startup_waiter,
                &self.bus,
            );
            // The next incarnations' boards are opened while the agents start, a few at a
            // time between looks at the hellos.
            let unprepared = inbox.prepare(bus, PREPARED_PER_LOOK);
            let now = Instant::now();
            let slice = if unprepared {
                now
            } else {
                (last_heartbeat + STARTUP_HEARTBEAT).min(deadline)
            };
            let outcome = waiter.wait(Some(slice), || {
                inbox.drain(bus, waiter, swarm, k)?;
                Ok(swarm.all_connected().then_some(()))
            })?;
            if swarm.slots.connected() > connected {
                connected = swarm.slots.connected();
                deadline = Instant::now() + self.startup_timeout;
            }
            match outcome {
                Wait::Ready(()) => return Ok(true),
                Wait::Stopped => return Ok(false),
                Wait::TimedOut if Instant::now() < deadline => {
                    if last_heartbeat.elapsed() >= STARTUP_HEARTBEAT {
                        last_heartbeat = Instant::now();
                        let times = TickTimes::unmeasured(start);
                        self.outbox
                            .telemetry(swarm, k, times, TelemetryHeader::STARTUP)?;
                    }
                }
                Wait::TimedOut => {
                    eprintln!(
                        "warning: plant: only {} of {} agents connected, none more within {} ms; starting without the others",
                        swarm.slots.connected(),
                        swarm.n(),
                        self.startup_timeout.as_millis()
                    );
                    return Ok(true);
                }
            }
        }
    }
}
