//! The plant's tick loop, lockstep and realtime.

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use formation::{Mode, Setup};
use wire::services::{
    COMMANDS, CommandSubscriber, RECORD, RecordPublisher, STATE, StatePublisher, TELEMETRY,
    TelemetryPublisher,
};
use wire::{
    AgentTelemetry, Bus, Command, CommandKind, Doorbell, Limits, Namespace, ReceiveError,
    RecordHeader, SendError, StateHeader, TelemetryHeader, Wait, WaitPolicy, Waiter, clock,
};

/// How the plant runs, beyond the scenario.
#[derive(Debug, Clone)]
pub struct Options {
    pub epoch: u32,
    pub wait: WaitPolicy,
    pub cycle_log: Option<PathBuf>,
    /// Publish a trajectory record every this many ticks (and of the final state).
    pub record_every: Option<u64>,
}

/// Realtime: publish instants of this many recent ticks are kept to age commands.
const PUBLISH_RING: usize = 4096;

/// Realtime: the plant sleeps until this long before a tick, then yields until it is due.
const SCHEDULE_SPIN: Duration = Duration::from_micros(100);

/// The plant's ports. Kept apart from [`Swarm`] so that a wait can borrow the ports while its
/// check mutates the swarm.
struct Ports {
    state: StatePublisher,
    state_bell: Doorbell,
    commands: CommandSubscriber,
    command_waiter: Waiter,
    telemetry: TelemetryPublisher,
    record: Option<RecordPublisher>,
    // Last: the node outlives its ports.
    _bus: Bus,
}

/// Cumulative counters, as sent in every telemetry record.
#[derive(Debug, Default, Clone, Copy)]
struct Totals {
    degraded_ticks: u64,
    deadline_misses: u64,
    rejected: u64,
    stale: u64,
}

/// The positions and everything the plant knows about the agents.
struct Swarm {
    n: usize,
    dt: f64,
    epoch: u32,
    max_speed: f64,
    /// `x_1, y_1, x_2, y_2, ...`
    p: Vec<f64>,
    connected: Vec<bool>,
    connected_count: usize,
    /// This tick: the accepted command of each agent.
    u_tick: Vec<Option<[f64; 2]>>,
    /// This tick: whether the agent answered (accepted or rejected).
    done: Vec<bool>,
    remaining: usize,
    /// This tick: when the last command came in.
    last_in: Option<Instant>,
    /// This tick: state published -> command in, per agent.
    latency: Vec<u32>,
    commands_total: Vec<u32>,
    /// Realtime: each agent's newest accepted command `(tick, u)`.
    latest: Vec<Option<(u64, [f64; 2])>>,
    /// This tick: the `u` of the step, 0 for an agent without a command.
    u_used: Vec<[f64; 2]>,
    totals: Totals,
}

impl Swarm {
    fn new(setup: &Setup, epoch: u32) -> Self {
        let n = setup.formation.n();
        Self {
            n,
            dt: setup.scenario.dt,
            epoch,
            max_speed: setup.scenario.max_speed,
            p: setup.initial.iter().flat_map(|p| [p.x, p.y]).collect(),
            connected: vec![false; n],
            connected_count: 0,
            u_tick: vec![None; n],
            done: vec![false; n],
            remaining: n,
            last_in: None,
            latency: vec![AgentTelemetry::NONE; n],
            commands_total: vec![0; n],
            latest: vec![None; n],
            u_used: vec![[0.0; 2]; n],
            totals: Totals::default(),
        }
    }

    fn begin_tick(&mut self) {
        self.u_tick.fill(None);
        self.done.fill(false);
        self.latency.fill(AgentTelemetry::NONE);
        self.remaining = self.n;
        self.last_in = None;
    }

    fn connect(&mut self, i: usize) {
        if let Some(c) = self.connected.get_mut(i)
            && !*c
        {
            *c = true;
            self.connected_count += 1;
        }
    }

    /// Takes one message of an agent, during tick `k` whose state was published at `published`.
    fn handle(&mut self, cmd: &Command, k: u64, published: Instant) {
        let i = cmd.agent as usize;
        if i >= self.n {
            return;
        }
        match cmd.kind() {
            Some(CommandKind::Hello) => self.connect(i),
            Some(CommandKind::Velocity) => {
                // Answers to another plant incarnation, or from the future, are not ours.
                if cmd.epoch != self.epoch || cmd.tick > k {
                    return;
                }
                self.connect(i);
                let now = Instant::now();
                let speed = (cmd.u[0] * cmd.u[0] + cmd.u[1] * cmd.u[1]).sqrt();
                let valid = cmd.u.iter().all(|v| v.is_finite()) && speed <= self.max_speed;
                let current = cmd.tick == k && !self.done[i];
                if !valid {
                    self.totals.rejected += 1;
                    if current {
                        self.done[i] = true;
                        self.remaining -= 1;
                        self.last_in = Some(now);
                    }
                    return;
                }
                self.commands_total[i] = self.commands_total[i].saturating_add(1);
                if current {
                    self.done[i] = true;
                    self.remaining -= 1;
                    self.u_tick[i] = Some(cmd.u);
                    self.latency[i] = AgentTelemetry::latency_from_ns(
                        now.duration_since(published).as_nanos() as u64,
                    );
                    self.last_in = Some(now);
                }
                if self.latest[i].is_none_or(|(t, _)| cmd.tick >= t) {
                    self.latest[i] = Some((cmd.tick, cmd.u));
                }
            }
            None => {}
        }
    }

    /// Drains every queued message; true once every agent has answered tick `k`.
    fn drain(
        &mut self,
        commands: &CommandSubscriber,
        k: u64,
        published: Instant,
    ) -> Result<bool, ReceiveError> {
        while let Some(sample) = commands
            .receive()
            .map_err(|e| ReceiveError::new(COMMANDS, e))?
        {
            self.handle(sample.payload(), k, published);
        }
        Ok(self.remaining == 0)
    }

    /// Picks each agent's `u` for the step (0 where `u` gives none); true if one had none
    /// (the tick is degraded).
    fn choose(&mut self, u: impl Fn(&Self, usize) -> Option<[f64; 2]>) -> bool {
        let mut degraded = false;
        for i in 0..self.n {
            let chosen = u(self, i);
            degraded |= chosen.is_none();
            self.u_used[i] = chosen.unwrap_or([0.0; 2]);
        }
        degraded
    }

    /// Forward Euler, `p_i += dt * u_i`, with the same f64 operations as `Formation::euler`
    /// (an agent without a command has `u_i = 0`, which leaves `p_i` as it is).
    fn integrate(&mut self) {
        for (p, u) in self.p.chunks_exact_mut(2).zip(&self.u_used) {
            p[0] += self.dt * u[0];
            p[1] += self.dt * u[1];
        }
    }

    fn cycle_ns(&self, published: Instant) -> u64 {
        match (self.remaining, self.last_in) {
            (0, Some(t)) => t.duration_since(published).as_nanos() as u64,
            (0, None) => 0,
            _ => TelemetryHeader::NONE,
        }
    }
}

struct Plant {
    ports: Ports,
    swarm: Swarm,
    mode: Mode,
    steps: u64,
    agent_timeout: Duration,
    startup_timeout: Duration,
    period: Duration,
    max_command_age: Duration,
    last_published: Option<Instant>,
    cycle_log: Option<BufWriter<File>>,
    record_every: Option<u64>,
}

pub fn run(namespace: &Namespace, setup: &Setup, options: &Options) -> Result<()> {
    let n = setup.formation.n();
    let bus = Bus::open(namespace, "plant", Limits::for_n(n))?;
    let state_service = bus.state_service()?;
    let telemetry_service = bus.telemetry_service()?;
    let command_service = bus.command_service()?;
    let ports = Ports {
        state: bus.state_publisher(&state_service)?,
        state_bell: bus.doorbell(&bus.state_ready_service()?)?,
        commands: bus.command_subscriber(&command_service)?,
        command_waiter: bus.waiter(&bus.command_ready_service()?, options.wait)?,
        telemetry: bus.telemetry_publisher(&telemetry_service)?,
        record: match options.record_every {
            Some(_) => Some(bus.record_publisher(&bus.record_service()?)?),
            None => None,
        },
        _bus: bus,
    };
    let cycle_log = match &options.cycle_log {
        Some(path) => Some(BufWriter::new(File::create(path).with_context(|| {
            format!("cannot create the cycle log {}", path.display())
        })?)),
        None => None,
    };
    let s = &setup.scenario;
    let mut plant = Plant {
        ports,
        swarm: Swarm::new(setup, options.epoch),
        mode: s.mode,
        steps: s.steps,
        agent_timeout: Duration::from_millis(s.agent_timeout_ms),
        startup_timeout: Duration::from_millis(s.startup_timeout_ms),
        period: Duration::from_secs_f64(1.0 / s.rate_hz),
        max_command_age: Duration::from_secs_f64(s.max_command_age_ms / 1000.0),
        last_published: None,
        cycle_log,
        record_every: options.record_every.filter(|&k| k > 0),
    };
    let last = if plant.await_agents()? {
        match plant.mode {
            Mode::Lockstep => plant.run_lockstep()?,
            Mode::Realtime => plant.run_realtime()?,
        }
    } else {
        0
    };
    let stopped = last < plant.steps;
    plant.publish_final(last, stopped)?;
    if let Some(log) = &mut plant.cycle_log {
        log.flush().context("cannot write the cycle log")?;
    }
    Ok(())
}

impl Plant {
    /// Waits until every agent has said hello (or the startup deadline); false on a stop.
    fn await_agents(&mut self) -> Result<bool> {
        let deadline = Instant::now() + self.startup_timeout;
        let ports = &self.ports;
        let swarm = &mut self.swarm;
        let start = Instant::now();
        let outcome = ports.command_waiter.wait(Some(deadline), || {
            swarm.drain(&ports.commands, 0, start)?;
            Ok((swarm.connected_count == swarm.n).then_some(()))
        })?;
        match outcome {
            Wait::Ready(()) => Ok(true),
            Wait::Stopped => Ok(false),
            Wait::TimedOut => {
                eprintln!(
                    "plant: only {} of {} agents connected within {} ms; starting without the others",
                    swarm.connected_count,
                    swarm.n,
                    self.startup_timeout.as_millis()
                );
                Ok(true)
            }
        }
    }

    /// Lockstep: tick `k + 1` starts when every agent answered tick `k`, or at the timeout.
    /// Returns the number of ticks done.
    fn run_lockstep(&mut self) -> Result<u64> {
        for k in 0..self.steps {
            self.swarm.begin_tick();
            let published = self.publish_state(k, 0)?;
            let deadline = published + self.agent_timeout;
            let ports = &self.ports;
            let swarm = &mut self.swarm;
            let outcome = ports.command_waiter.wait(Some(deadline), || {
                Ok(swarm.drain(&ports.commands, k, published)?.then_some(()))
            })?;
            if outcome == Wait::Stopped {
                return Ok(k);
            }
            let cycle = swarm.cycle_ns(published);
            if swarm.choose(|s, i| s.u_tick[i]) {
                swarm.totals.degraded_ticks += 1;
            }
            self.step(k, published, cycle, 0)?;
        }
        Ok(self.steps)
    }

    /// Realtime: ticks on a fixed schedule `start + k * period`; each agent's newest command is
    /// used unless it is older than `max_command_age` (then its `u` is 0).
    /// Returns the number of ticks done.
    fn run_realtime(&mut self) -> Result<u64> {
        let start = Instant::now();
        let mut published_at: Vec<(u64, Instant)> = vec![(u64::MAX, start); PUBLISH_RING];
        for k in 0..self.steps {
            let scheduled = start + self.period.mul_f64(k as f64);
            let next = start + self.period.mul_f64((k + 1) as f64);
            self.swarm.begin_tick();
            let published = self.publish_state(k, 0)?;
            let late = published.saturating_duration_since(scheduled);
            published_at[(k as usize) % PUBLISH_RING] = (k, published);

            let ports = &self.ports;
            let swarm = &mut self.swarm;
            let outcome = ports.command_waiter.wait(Some(next), || {
                Ok(swarm.drain(&ports.commands, k, published)?.then_some(()))
            })?;
            match outcome {
                Wait::Stopped => return Ok(k),
                Wait::Ready(()) => {
                    if Waiter::sleep_until(next, SCHEDULE_SPIN) == Wait::Stopped {
                        return Ok(k);
                    }
                }
                Wait::TimedOut => {}
            }
            // The tick is due: the last commands, then the step with each agent's newest one.
            swarm.drain(&ports.commands, k, published)?;
            let cycle = swarm.cycle_ns(published);
            if swarm.remaining > 0 {
                swarm.totals.deadline_misses += 1;
            }
            let now = Instant::now();
            let max_age = self.max_command_age;
            let fresh = |s: &Swarm, i: usize| -> Option<[f64; 2]> {
                let (tick, u) = s.latest[i]?;
                let (at_tick, at) = published_at[(tick as usize) % PUBLISH_RING];
                (at_tick == tick && now.duration_since(at) <= max_age).then_some(u)
            };
            let stale = (0..swarm.n).filter(|&i| fresh(swarm, i).is_none()).count();
            swarm.totals.stale += stale as u64;
            if swarm.choose(fresh) {
                swarm.totals.degraded_ticks += 1;
            }
            self.step(k, published, cycle, late.as_nanos() as u64)?;
        }
        Ok(self.steps)
    }

    /// Publishes the state of tick `k` and rings the doorbell; returns the publish instant.
    fn publish_state(&mut self, k: u64, flags: u32) -> Result<Instant> {
        let swarm = &self.swarm;
        let mut sample = self
            .ports
            .state
            .loan_slice_uninit(2 * swarm.n)
            .map_err(|e| SendError::new(STATE, e))?;
        let published = Instant::now();
        *sample.user_header_mut() = StateHeader {
            tick: k,
            t: k as f64 * swarm.dt,
            published_ns: clock::monotonic_ns(),
            epoch: swarm.epoch,
            flags,
            n: swarm.n as u32,
            reserved: 0,
        };
        let sample = sample.write_from_slice(&swarm.p);
        sample.send().map_err(|e| SendError::new(STATE, e))?;
        self.ports.state_bell.ring()?;
        Ok(published)
    }

    /// The end of tick `k`, its commands chosen: the trajectory record (if one is due), the
    /// step, the telemetry record and the cycle-log line.
    fn step(&mut self, k: u64, published: Instant, cycle_ns: u64, late_ns: u64) -> Result<()> {
        let period_ns = self.last_published.map_or(TelemetryHeader::NONE, |prev| {
            published.duration_since(prev).as_nanos() as u64
        });
        self.last_published = Some(published);
        if self
            .record_every
            .is_some_and(|every| k.is_multiple_of(every))
        {
            self.publish_record(k, cycle_ns, period_ns, 0)?;
        }
        self.swarm.integrate();
        self.publish_telemetry(k, published, cycle_ns, period_ns, late_ns, 0)?;
        if let Some(log) = &mut self.cycle_log {
            let written = if cycle_ns == TelemetryHeader::NONE {
                writeln!(log, "-")
            } else {
                writeln!(log, "{cycle_ns}")
            };
            written.context("cannot write the cycle log")?;
        }
        Ok(())
    }

    fn publish_telemetry(
        &mut self,
        k: u64,
        published: Instant,
        cycle_ns: u64,
        period_ns: u64,
        late_ns: u64,
        flags: u32,
    ) -> Result<()> {
        let swarm = &self.swarm;
        let mut sample = self
            .ports
            .telemetry
            .loan_slice_uninit(swarm.n)
            .map_err(|e| SendError::new(TELEMETRY, e))?;
        let age_ns = published.elapsed().as_nanos() as u64;
        *sample.user_header_mut() = TelemetryHeader {
            tick: k,
            published_ns: clock::monotonic_ns().saturating_sub(age_ns),
            cycle_ns,
            period_ns,
            late_ns,
            degraded_ticks_total: swarm.totals.degraded_ticks,
            deadline_misses_total: swarm.totals.deadline_misses,
            rejected_total: swarm.totals.rejected,
            stale_total: swarm.totals.stale,
            epoch: swarm.epoch,
            flags,
            answered: swarm.u_tick.iter().filter(|u| u.is_some()).count() as u32,
            connected: swarm.connected_count as u32,
        };
        let sample = sample.write_from_fn(|i| AgentTelemetry {
            latency_ns: swarm
                .latency
                .get(i)
                .copied()
                .unwrap_or(AgentTelemetry::NONE),
            commands_total: swarm.commands_total.get(i).copied().unwrap_or(0),
        });
        sample.send().map_err(|e| SendError::new(TELEMETRY, e))?;
        Ok(())
    }

    /// Positions `p(t_k)` and the commands of the step from them, for the trajectory log.
    fn publish_record(&mut self, k: u64, cycle_ns: u64, period_ns: u64, flags: u32) -> Result<()> {
        let Some(publisher) = &self.ports.record else {
            return Ok(());
        };
        let swarm = &self.swarm;
        let mut sample = publisher
            .loan_slice_uninit(4 * swarm.n)
            .map_err(|e| SendError::new(RECORD, e))?;
        *sample.user_header_mut() = RecordHeader {
            tick: k,
            t: k as f64 * swarm.dt,
            cycle_ns,
            period_ns,
            flags,
            n: swarm.n as u32,
        };
        let final_state = flags & RecordHeader::FINAL != 0;
        let two_n = 2 * swarm.n;
        let sample = sample.write_from_fn(|j| {
            if j < two_n {
                swarm.p[j]
            } else if final_state {
                f64::NAN
            } else {
                let i = j - two_n;
                swarm.u_used[i / 2][i % 2]
            }
        });
        sample.send().map_err(|e| SendError::new(RECORD, e))?;
        Ok(())
    }

    /// The last state (agents exit on it), the last trajectory and telemetry records.
    fn publish_final(&mut self, ticks: u64, stopped: bool) -> Result<()> {
        let flags = StateHeader::FINAL | if stopped { StateHeader::STOPPED } else { 0 };
        self.swarm.begin_tick();
        if self.record_every.is_some() {
            self.publish_record(
                ticks,
                TelemetryHeader::NONE,
                TelemetryHeader::NONE,
                RecordHeader::FINAL,
            )?;
        }
        let published = self.publish_state(ticks, flags)?;
        self.publish_telemetry(
            ticks,
            published,
            TelemetryHeader::NONE,
            TelemetryHeader::NONE,
            0,
            TelemetryHeader::FINAL,
        )
    }
}
