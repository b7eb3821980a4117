//! The plant's tick loop, lockstep and realtime, and its checks of the agents' messages.
//!
//! Started by the supervisor (`--roster`), the plant obeys the supervisor's roster: it waits
//! only for agents that are up, holds the others still (u = 0) without waiting for them, and
//! accepts an agent's messages only with its current incarnation's token, read from that
//! incarnation's command board. Started by hand (no roster), every agent is expected, every
//! board is its agent's first incarnation's, and every message is believed.

mod admission;
mod inbox;
mod publish;
mod slot;
mod swarm;

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use formation::{Mode, Setup};
use wire::{
    Bus, Limits, Namespace, RecordHeader, StateHeader, TelemetryHeader, Wait, WaitPolicy, Waiter,
};

use inbox::Inbox;
use publish::{Outbox, TickTimes};
use swarm::Swarm;

/// How the plant runs, beyond the scenario.
#[derive(Debug, Clone)]
pub struct Options {
    pub epoch: u32,
    pub wait: WaitPolicy,
    pub cycle_log: Option<PathBuf>,
    /// Publish a trajectory record every this many ticks (and of the final state).
    pub record_every: Option<u64>,
    /// Obey the supervisor's roster (wait for it at the start).
    pub roster: bool,
    /// The first tick: a restarted plant resumes here, from the setup's initial positions.
    pub start_tick: u64,
}

struct Plant {
    swarm: Swarm,
    inbox: Inbox,
    outbox: Outbox,
    /// The command doorbell: the agents ring it after each command.
    waiter: Waiter,
    steps: u64,
    start_tick: u64,
    agent_timeout: Duration,
    startup_timeout: Duration,
    period: Duration,
    max_command_age: Duration,
    /// When the state of the last tick was published.
    last_published: Option<Instant>,
    // Last: the node outlives its ports.
    bus: Bus,
}

pub fn run(namespace: &Namespace, setup: &Setup, options: &Options) -> Result<()> {
    let n = setup.formation.n();
    let bus = Bus::open(namespace, "plant", Limits::for_n(n))?;
    let state_service = bus.state_service()?;
    let telemetry_service = bus.telemetry_service()?;
    let state = bus.state_publisher(&state_service)?;
    let state_board = bus.state_board_writer(&bus.state_board(options.epoch)?)?;
    let state_bell = bus.doorbell(&bus.state_ready_service()?)?;
    let mut inbox = Inbox::open(&bus, n, options.epoch)?;
    let waiter = bus.waiter(&bus.command_ready_service()?, options.wait)?;
    let telemetry = bus.telemetry_publisher(&telemetry_service)?;
    let record = match options.record_every {
        Some(_) => Some(bus.record_publisher(&bus.record_service()?)?),
        None => None,
    };
    if options.roster {
        inbox.obey(bus.roster_subscriber(&bus.roster_service()?)?);
    }
    let cycle_log = match &options.cycle_log {
        Some(path) => Some(BufWriter::new(File::create(path).with_context(|| {
            format!("cannot create the cycle log {}", path.display())
        })?)),
        None => None,
    };
    let s = &setup.scenario;
    let mut plant = Plant {
        swarm: Swarm::new(setup, options.epoch, options.roster),
        inbox,
        outbox: Outbox {
            state,
            state_board,
            state_bell,
            telemetry,
            record,
            record_every: options.record_every.filter(|&k| k > 0),
            cycle_log,
        },
        waiter,
        steps: s.steps,
        start_tick: options.start_tick.min(s.steps),
        agent_timeout: Duration::from_millis(s.agent_timeout_ms),
        startup_timeout: Duration::from_millis(s.startup_timeout_ms),
        period: Duration::from_secs_f64(1.0 / s.rate_hz),
        max_command_age: Duration::from_secs_f64(s.max_command_age_ms / 1000.0),
        last_published: None,
        bus,
    };
    let resumed = options.start_tick > 0 || options.epoch > 0;
    let last = if plant.start(resumed)? {
        match plant.swarm.rules.mode {
            Mode::Lockstep => plant.run_lockstep()?,
            Mode::Realtime => plant.run_realtime()?,
        }
    } else {
        plant.start_tick
    };
    let stopped = last < plant.steps;
    plant.publish_final(last, stopped)?;
    plant.outbox.flush()
}

/// While it waits for its agents before the first tick, the plant says so this often.
const STARTUP_HEARTBEAT: Duration = Duration::from_millis(20);

impl Plant {
    /// Makes ready for the first tick; false on a stop. `resumed`: this plant takes over a
    /// run (a higher epoch, or a start tick past 0).
    fn start(&mut self, resumed: bool) -> Result<bool> {
        self.inbox.mark_boards();
        Ok(self.await_roster()? && (resumed || self.await_agents()?))
    }

    /// With a roster: waits for the supervisor's first roster; false on a stop.
    fn await_roster(&mut self) -> Result<bool> {
        if !self.inbox.obeys_roster() {
            return Ok(true);
        }
        let deadline = Instant::now() + self.startup_timeout;
        let (inbox, swarm) = (&self.inbox, &mut self.swarm);
        let outcome = self.waiter.wait(Some(deadline), || {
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

    /// Waits until every agent has said hello (or the startup deadline); false on a stop.
    /// Meanwhile a startup record goes out every few milliseconds, so that the supervisor
    /// sees who is connected.
    fn await_agents(&mut self) -> Result<bool> {
        let start = Instant::now();
        let deadline = start + self.startup_timeout;
        let k = self.start_tick;
        loop {
            let (inbox, swarm, waiter, bus) =
                (&mut self.inbox, &mut self.swarm, &self.waiter, &self.bus);
            let slice = (Instant::now() + STARTUP_HEARTBEAT).min(deadline);
            let outcome = waiter.wait(Some(slice), || {
                inbox.drain(bus, waiter, swarm, k)?;
                Ok(swarm.all_connected().then_some(()))
            })?;
            match outcome {
                Wait::Ready(()) => return Ok(true),
                Wait::Stopped => return Ok(false),
                Wait::TimedOut if Instant::now() < deadline => {
                    let times = TickTimes::unmeasured(start);
                    self.outbox
                        .telemetry(swarm, k, times, TelemetryHeader::STARTUP)?;
                }
                Wait::TimedOut => {
                    eprintln!(
                        "plant: only {} of {} agents connected within {} ms; starting without the others",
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

impl Plant {
    /// Tick `k` begins: nobody has answered it yet, and its state goes out to the agents.
    /// Returns the publish instant.
    fn begin_tick(&mut self, k: u64, flags: u32) -> Result<Instant> {
        self.swarm.begin_tick();
        let published = self.outbox.state(&self.swarm, k, flags)?;
        self.swarm.published_at = published;
        Ok(published)
    }

    /// Lockstep, if the roster asks: after publishing the state of tick `k`, waits until the
    /// roster no longer pauses at `k` (the supervisor injects the faults of tick `k`
    /// meanwhile). False on a stop.
    fn pause_if_asked(&mut self, k: u64) -> Result<bool> {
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
    /// `deadline` passes or a stop is asked.
    fn collect(&mut self, k: u64, deadline: Instant) -> Result<Wait<()>> {
        let (inbox, swarm, waiter, bus) =
            (&mut self.inbox, &mut self.swarm, &self.waiter, &self.bus);
        let outcome = waiter.wait_new(Some(deadline), || {
            Ok(inbox.drain(bus, waiter, swarm, k)?.then_some(()))
        })?;
        Ok(outcome)
    }

    /// The end of tick `k`, its commands chosen: the trajectory record (if one is due), the
    /// step, the telemetry record and the cycle-log line.
    fn end_tick(&mut self, k: u64, published: Instant, cycle_ns: u64, late_ns: u64) -> Result<()> {
        let period_ns = self.last_published.map_or(TelemetryHeader::NONE, |prev| {
            published.duration_since(prev).as_nanos() as u64
        });
        self.last_published = Some(published);
        if self.outbox.record_due(k) {
            self.outbox.record(&self.swarm, k, cycle_ns, period_ns, 0)?;
        }
        self.swarm.integrate();
        if k + 1 < self.steps {
            self.outbox.observe(&self.swarm, k + 1, 0)?;
        }
        let times = TickTimes {
            published,
            cycle_ns,
            period_ns,
            late_ns,
        };
        self.outbox.telemetry(&self.swarm, k, times, 0)?;
        self.outbox.log_cycle(cycle_ns)
    }

    /// The last state (agents exit on it), the last trajectory and telemetry records.
    fn publish_final(&mut self, ticks: u64, stopped: bool) -> Result<()> {
        let flags = StateHeader::FINAL | if stopped { StateHeader::STOPPED } else { 0 };
        if self.outbox.record_every.is_some() {
            let none = TelemetryHeader::NONE;
            self.outbox
                .record(&self.swarm, ticks, none, none, RecordHeader::FINAL)?;
        }
        let published = self.begin_tick(ticks, flags)?;
        self.outbox.observe(&self.swarm, ticks, flags)?;
        let times = TickTimes::unmeasured(published);
        self.outbox
            .telemetry(&self.swarm, ticks, times, TelemetryHeader::FINAL)
    }
}

impl Plant {
    /// Tick `k + 1` starts when every expected agent answered tick `k`, or at the timeout.
    /// Returns the number of ticks done.
    fn run_lockstep(&mut self) -> Result<u64> {
        if self.start_tick < self.steps {
            self.outbox.observe(&self.swarm, self.start_tick, 0)?;
        }
        for k in self.start_tick..self.steps {
            let published = self.begin_tick(k, 0)?;
            if !self.pause_if_asked(k)? {
                return Ok(k);
            }
            if self.collect(k, published + self.agent_timeout)? == Wait::Stopped {
                return Ok(k);
            }
            let cycle = self.swarm.cycle_ns();
            self.swarm.choose(|slot| slot.tick.u);
            self.end_tick(k, published, cycle, 0)?;
        }
        Ok(self.steps)
    }
}

/// Publish instants of this many recent ticks are kept to age commands.
const PUBLISH_RING: usize = 4096;

/// The plant sleeps until this long before a tick, then yields until it is due. It must wake
/// before the agents do ([`wire::WaitPolicy::PACED_LEAD`] before the tick): a plant woken among
/// dozens of polling agents waited up to 3 ms for the core.
const SCHEDULE_SPIN: Duration = Duration::from_micros(300);

/// When each of the last [`PUBLISH_RING`] ticks was published.
struct Published {
    at: Vec<(u64, Instant)>,
}

impl Published {
    fn new(start: Instant) -> Self {
        Self {
            at: vec![(u64::MAX, start); PUBLISH_RING],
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
    fn run_realtime(&mut self) -> Result<u64> {
        let start = Instant::now();
        let first = self.start_tick;
        let mut published_at = Published::new(start);
        if first < self.steps {
            self.outbox.observe(&self.swarm, first, 0)?;
        }
        for k in first..self.steps {
            let scheduled = start + self.period.mul_f64((k - first) as f64);
            let next = start + self.period.mul_f64((k - first + 1) as f64);
            let published = self.begin_tick(k, 0)?;
            if !self.pause_if_asked(k)? {
                return Ok(k);
            }
            let late = published.saturating_duration_since(scheduled);
            published_at.stamp(k, published);
            match self.collect(k, next)? {
                Wait::Stopped => return Ok(k),
                Wait::Ready(()) => {
                    if Waiter::sleep_until(next, SCHEDULE_SPIN) == Wait::Stopped {
                        return Ok(k);
                    }
                }
                Wait::TimedOut => {}
            }
            // The tick is due: the last commands, then the step with each agent's newest one.
            let swarm = &mut self.swarm;
            self.inbox.drain(&self.bus, &self.waiter, swarm, k)?;
            let cycle = swarm.cycle_ns();
            if !swarm.all_answered() {
                swarm.totals.deadline_misses += 1;
            }
            let now = Instant::now();
            let max_age = self.max_command_age;
            let stale = swarm.choose(|slot| {
                let (tick, u) = slot.latest?;
                published_at.fresh(tick, now, max_age).then_some(u)
            });
            swarm.totals.stale += stale as u64;
            self.end_tick(k, published, cycle, late.as_nanos() as u64)?;
        }
        Ok(self.steps)
    }
}
