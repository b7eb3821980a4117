//! The plant's tick loop, lockstep and realtime, and its checks of the agents' messages.
//!
//! Started by the supervisor (`--roster`), the plant obeys the supervisor's roster: it waits
//! only for agents that are up, holds the others still (u = 0) without waiting for them, and
//! accepts an agent's messages only with its current incarnation's token, read from that
//! incarnation's command board. Started by hand (no roster), every agent is expected, every
//! board is its agent's first incarnation's, and every message is believed.

use std::cell::RefCell;
use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use formation::{Mode, Setup};
use wire::boards::{COMMANDS, CommandReader, StateBoardWriter};
use wire::payload::{RejectCause, RosterEntry, RosterHeader};
use wire::services::{
    RECORD, ROSTER, RecordPublisher, RosterSubscriber, STATE, StatePublisher, TELEMETRY,
    TelemetryPublisher,
};
use wire::{
    AgentTelemetry, Bus, Command, CommandKind, Doorbell, Limits, Namespace, OpenError,
    ReceiveError, RecordHeader, SendError, StateHeader, TelemetryHeader, Wait, WaitPolicy, Waiter,
    clock,
};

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

/// Realtime: publish instants of this many recent ticks are kept to age commands.
const PUBLISH_RING: usize = 4096;

/// Realtime: the plant sleeps until this long before a tick, then yields until it is due. It
/// must wake before the agents do ([`wire::WaitPolicy::PACED_LEAD`] before the tick): a plant
/// woken among dozens of polling agents waited up to 3 ms for the core.
const SCHEDULE_SPIN: Duration = Duration::from_micros(300);

/// While it waits for its agents before the first tick, the plant says so this often.
const STARTUP_HEARTBEAT: Duration = Duration::from_millis(20);

/// The plant's ports. Kept apart from [`Swarm`] so that a wait can borrow the ports while its
/// check mutates the swarm.
struct Ports {
    state: StatePublisher,
    /// The state board of this plant's epoch: what the agents read.
    state_board: StateBoardWriter,
    state_bell: Doorbell,
    /// The command board of each agent's current incarnation.
    commands: RefCell<Boards>,
    command_waiter: Waiter,
    telemetry: TelemetryPublisher,
    record: Option<RecordPublisher>,
    roster: Option<RosterSubscriber>,
    // Last: the node outlives its ports.
    _bus: Bus,
}

/// The command board of each agent's current incarnation (see [`wire::services`]).
struct Boards {
    readers: Vec<CommandReader>,
    incarnation: Vec<u32>,
    /// The roster these incarnations are from.
    roster_version: Option<u64>,
}

impl Boards {
    /// The boards of every agent's first incarnation.
    fn open(bus: &Bus, n: usize) -> Result<Self, OpenError> {
        let readers = (0..n)
            .map(|i| bus.command_reader(&bus.command_board(i, 0)?))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            readers,
            incarnation: vec![0; n],
            roster_version: None,
        })
    }

    /// Reads agent `i`'s board of `incarnation` from now on (the old one is closed).
    fn reopen(&mut self, bus: &Bus, i: usize, incarnation: u32) -> Result<(), ReceiveError> {
        let reader = bus
            .command_board(i, incarnation)
            .and_then(|board| bus.command_reader(&board))
            .map_err(|e| ReceiveError::new(COMMANDS, e))?;
        self.readers[i] = reader;
        self.incarnation[i] = incarnation;
        Ok(())
    }
}

/// Cumulative counters, as sent in every telemetry record.
#[derive(Debug, Default, Clone, Copy)]
struct Totals {
    degraded_ticks: u64,
    deadline_misses: u64,
    rejected: [u64; RejectCause::COUNT],
    stale: u64,
}

/// The incarnation of an agent that has written to the plant with its current token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Registration {
    token: u64,
    incarnation: u32,
}

/// The newest roster of the supervisor.
#[derive(Debug)]
struct Roster {
    /// A roster is obeyed (the plant was started with `--roster`).
    enforced: bool,
    /// Version of the newest roster, `None` before the first.
    version: Option<u64>,
    pause_at: u64,
    entries: Vec<RosterEntry>,
}

/// The positions and everything the plant knows about the agents.
struct Swarm {
    n: usize,
    dt: f64,
    epoch: u32,
    max_speed: f64,
    mode: Mode,
    /// `x_1, y_1, x_2, y_2, ...`
    p: Vec<f64>,
    roster: Roster,
    registered: Vec<Option<Registration>>,
    /// `(token, seq)` of the last message read from each agent's board.
    read: Vec<(u64, u64)>,
    /// When the state of this tick was published ([`clock::monotonic_ns`]).
    published_ns: u64,
    /// The same instant on this process's clock.
    published_at: Instant,
    connected: Vec<bool>,
    connected_count: usize,
    /// Whether the plant waits for the agent's command (lockstep) / counts it missing.
    expected: Vec<bool>,
    /// This tick: the accepted command of each agent.
    u_tick: Vec<Option<[f64; 2]>>,
    /// This tick: whether the agent answered (accepted or rejected).
    done: Vec<bool>,
    /// Expected agents that have not answered this tick.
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
    /// This tick: what was done with each agent ([`AgentTelemetry::USED`], `HELD_*`).
    status: Vec<u32>,
    /// This tick: some agent's `u` was 0.
    degraded: bool,
    totals: Totals,
}

impl Swarm {
    fn new(setup: &Setup, epoch: u32, roster: bool) -> Self {
        let n = setup.formation.n();
        Self {
            n,
            dt: setup.scenario.dt,
            epoch,
            max_speed: setup.scenario.max_speed,
            mode: setup.scenario.mode,
            p: setup.initial.iter().flat_map(|p| [p.x, p.y]).collect(),
            roster: Roster {
                enforced: roster,
                version: None,
                pause_at: RosterHeader::NO_PAUSE,
                entries: vec![RosterEntry::default(); n],
            },
            registered: vec![None; n],
            read: vec![(0, 0); n],
            published_ns: 0,
            published_at: Instant::now(),
            connected: vec![false; n],
            connected_count: 0,
            // Without a roster every agent is expected; with one, the roster says.
            expected: vec![!roster; n],
            u_tick: vec![None; n],
            done: vec![false; n],
            remaining: n,
            last_in: None,
            latency: vec![AgentTelemetry::NONE; n],
            commands_total: vec![0; n],
            latest: vec![None; n],
            u_used: vec![[0.0; 2]; n],
            status: vec![AgentTelemetry::HELD_MISSING; n],
            degraded: false,
            totals: Totals::default(),
        }
    }

    fn begin_tick(&mut self) {
        self.u_tick.fill(None);
        self.done.fill(false);
        self.latency.fill(AgentTelemetry::NONE);
        self.remaining = self.expected.iter().filter(|&&e| e).count();
        self.last_in = None;
    }

    fn set_connected(&mut self, i: usize, connected: bool) {
        if self.connected[i] != connected {
            self.connected[i] = connected;
            if connected {
                self.connected_count += 1;
            } else {
                self.connected_count -= 1;
            }
        }
    }

    /// Whether the plant should wait for agent `i`, as the roster and its registration say.
    fn should_expect(&self, i: usize) -> bool {
        if !self.roster.enforced {
            return true;
        }
        let entry = &self.roster.entries[i];
        match entry.status {
            RosterEntry::UP => true,
            RosterEntry::STARTING => self.registered[i].is_some_and(|r| r.token == entry.token),
            _ => false,
        }
    }

    /// Brings `expected[i]` (and the tick's `remaining`) up to date.
    fn refresh_expected(&mut self, i: usize) {
        let expected = self.should_expect(i);
        if expected != self.expected[i] {
            self.expected[i] = expected;
            if !self.done[i] {
                if expected {
                    self.remaining += 1;
                } else {
                    self.remaining -= 1;
                }
            }
        }
    }

    /// Takes a roster of the supervisor. An agent whose token changed (a new incarnation) or
    /// that is down loses its registration and its last command.
    fn apply_roster(&mut self, header: &RosterHeader, entries: &[RosterEntry]) {
        if entries.len() != self.n || self.roster.version.is_some_and(|v| header.version <= v) {
            return;
        }
        self.roster.version = Some(header.version);
        self.roster.pause_at = header.pause_at;
        for (i, new) in entries.iter().enumerate() {
            let old = self.roster.entries[i];
            self.roster.entries[i] = *new;
            if new.token != old.token || new.status == RosterEntry::DOWN {
                self.registered[i] = None;
                self.latest[i] = None;
                self.set_connected(i, false);
            }
            self.refresh_expected(i);
        }
    }

    fn reject(&mut self, cause: RejectCause) {
        self.totals.rejected[cause as usize] += 1;
    }

    /// Agent `i` answered the tick (with a command that was accepted or refused).
    fn answered(&mut self, i: usize, now: Instant) {
        if !self.done[i] {
            self.done[i] = true;
            if self.expected[i] {
                self.remaining -= 1;
            }
            self.last_in = Some(now);
        }
    }

    /// Checks who sent a message found on agent `board`'s command board: with a roster, its
    /// token must be the current incarnation's of the agent it names, and that agent must be
    /// the board's (only agent `i`'s process can write board `i`).
    fn check_sender(&mut self, i: usize, cmd: &Command, board: usize) -> Result<(), RejectCause> {
        if !self.roster.enforced {
            self.set_connected(i, true);
            return Ok(());
        }
        let entry = self.roster.entries[i];
        if entry.status == RosterEntry::DOWN || cmd.token != entry.token {
            return Err(RejectCause::WrongToken);
        }
        if board != i {
            return Err(RejectCause::WrongPublisher);
        }
        if self.registered[i].is_none_or(|r| r.token != cmd.token) {
            self.registered[i] = Some(Registration {
                token: cmd.token,
                incarnation: entry.incarnation,
            });
            self.set_connected(i, true);
            self.refresh_expected(i);
        }
        Ok(())
    }

    /// Takes one message found on agent `board`'s command board, during tick `k`. A refused
    /// message is counted under its cause and never
    /// moves an agent.
    fn handle(&mut self, cmd: &Command, board: usize, k: u64, now: Instant) {
        if let Err(cause) = self.take(cmd, board, k, now) {
            self.reject(cause);
        }
    }

    fn take(
        &mut self,
        cmd: &Command,
        board: usize,
        k: u64,
        now: Instant,
    ) -> Result<(), RejectCause> {
        let i = cmd.agent as usize;
        let kind = cmd.kind().ok_or(RejectCause::UnknownAgent)?;
        if i >= self.n {
            return Err(RejectCause::UnknownAgent);
        }
        self.check_sender(i, cmd, board)?;
        if kind == CommandKind::Hello {
            return Ok(());
        }
        if cmd.epoch != self.epoch {
            return Err(RejectCause::WrongEpoch);
        }
        let current = cmd.tick == k;
        match self.mode {
            Mode::Lockstep if !current => return Err(RejectCause::WrongTick),
            Mode::Realtime if cmd.tick > k => return Err(RejectCause::WrongTick),
            Mode::Realtime => match self.latest[i] {
                Some((t, _)) if cmd.tick == t => return Err(RejectCause::Duplicate),
                Some((t, _)) if cmd.tick < t => return Err(RejectCause::WrongTick),
                _ => {}
            },
            Mode::Lockstep => {}
        }
        if current && self.done[i] {
            return Err(RejectCause::Duplicate);
        }

        let invalid = if !cmd.u.iter().all(|v| v.is_finite()) {
            Some(RejectCause::NonFinite)
        } else if (cmd.u[0] * cmd.u[0] + cmd.u[1] * cmd.u[1]).sqrt() > self.max_speed {
            Some(RejectCause::TooFast)
        } else {
            None
        };
        if let Some(cause) = invalid {
            // The agent did answer: the plant does not wait for it any longer this tick.
            if current {
                self.answered(i, now);
            }
            return Err(cause);
        }
        self.commands_total[i] = self.commands_total[i].saturating_add(1);
        if current {
            self.answered(i, now);
            self.u_tick[i] = Some(cmd.u);
            self.latency[i] = AgentTelemetry::latency_from_ns(
                now.duration_since(self.published_at).as_nanos() as u64,
            );
        }
        self.latest[i] = Some((cmd.tick, cmd.u));
        Ok(())
    }

    /// Takes every queued roster.
    fn drain_roster(&mut self, roster: Option<&RosterSubscriber>) -> Result<(), ReceiveError> {
        let Some(roster) = roster else {
            return Ok(());
        };
        while let Some(sample) = roster.receive().map_err(|e| ReceiveError::new(ROSTER, e))? {
            self.apply_roster(sample.user_header(), sample.payload());
        }
        Ok(())
    }

    /// Drains the roster, then reads the board of every agent that has not answered tick `k`
    /// and takes each new message; true once every expected agent has answered.
    fn drain(&mut self, ports: &Ports, k: u64) -> Result<bool, ReceiveError> {
        self.drain_roster(ports.roster.as_ref())?;
        let mut boards = ports.commands.borrow_mut();
        if boards.roster_version != self.roster.version {
            // A roster names each agent's incarnation, and so the board to read.
            for (i, entry) in self.roster.entries.iter().enumerate() {
                if boards.incarnation[i] != entry.incarnation {
                    boards.reopen(&ports._bus, i, entry.incarnation)?;
                    self.read[i] = self.unread_mark(&boards.readers[i]);
                }
            }
            boards.roster_version = self.roster.version;
        }
        let now = Instant::now();
        // The boards of the agents that rang since the last check; a ring that names nobody
        // (a roster, or none at all: a deadline, the end of the poll) reads every board that
        // has not answered.
        let named = ports
            .command_waiter
            .take_ringers(self.n, |i| self.read_board(&boards.readers[i], i, k, now));
        if named == 0 {
            for (board, reader) in boards.readers.iter().enumerate() {
                if !self.done[board] {
                    self.read_board(reader, board, k, now);
                }
            }
        }
        Ok(self.remaining == 0)
    }

    /// Takes the message on agent `board`'s board if it is new.
    fn read_board(&mut self, reader: &CommandReader, board: usize, k: u64, now: Instant) {
        let cmd = reader.read();
        if cmd.seq == 0 || (cmd.token, cmd.seq) == self.read[board] {
            return;
        }
        self.read[board] = (cmd.token, cmd.seq);
        self.handle(&cmd, board, k, now);
    }

    /// The read mark of a board just opened: a restarted plant (epoch > 0) takes what is on
    /// it as read, since it was written to its predecessor (an agent that started since says
    /// hello again); a first plant takes it (the hellos of agents that started before it).
    fn unread_mark(&self, reader: &CommandReader) -> (u64, u64) {
        if self.epoch == 0 {
            return (0, 0);
        }
        let cmd = reader.read();
        (cmd.token, cmd.seq)
    }

    /// Sets every board's read mark, as [`Swarm::unread_mark`] says.
    fn mark_boards(&mut self, ports: &Ports) {
        let boards = ports.commands.borrow();
        for (i, reader) in boards.readers.iter().enumerate() {
            self.read[i] = self.unread_mark(reader);
        }
    }

    /// Picks each agent's `u` for the step (0 where `u` gives none) and says why in `status`;
    /// true if one had none (the tick is degraded).
    fn choose(&mut self, u: impl Fn(&Self, usize) -> Option<[f64; 2]>) -> bool {
        let mut degraded = false;
        for i in 0..self.n {
            let chosen = u(self, i);
            degraded |= chosen.is_none();
            self.u_used[i] = chosen.unwrap_or([0.0; 2]);
            self.status[i] = if chosen.is_some() {
                AgentTelemetry::USED
            } else if !self.expected[i] {
                AgentTelemetry::HELD_DOWN
            } else if self.done[i] && self.u_tick[i].is_none() {
                AgentTelemetry::HELD_REJECTED
            } else {
                AgentTelemetry::HELD_MISSING
            };
        }
        self.degraded = degraded;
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
    start_tick: u64,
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
    let ports = Ports {
        state: bus.state_publisher(&state_service)?,
        state_board: bus.state_board_writer(&bus.state_board(options.epoch)?)?,
        state_bell: bus.doorbell(&bus.state_ready_service()?)?,
        commands: RefCell::new(Boards::open(&bus, n)?),
        command_waiter: bus.waiter(&bus.command_ready_service()?, options.wait)?,
        telemetry: bus.telemetry_publisher(&telemetry_service)?,
        record: match options.record_every {
            Some(_) => Some(bus.record_publisher(&bus.record_service()?)?),
            None => None,
        },
        roster: if options.roster {
            Some(bus.roster_subscriber(&bus.roster_service()?)?)
        } else {
            None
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
        swarm: Swarm::new(setup, options.epoch, options.roster),
        mode: s.mode,
        steps: s.steps,
        start_tick: options.start_tick.min(s.steps),
        agent_timeout: Duration::from_millis(s.agent_timeout_ms),
        startup_timeout: Duration::from_millis(s.startup_timeout_ms),
        period: Duration::from_secs_f64(1.0 / s.rate_hz),
        max_command_age: Duration::from_secs_f64(s.max_command_age_ms / 1000.0),
        last_published: None,
        cycle_log,
        record_every: options.record_every.filter(|&k| k > 0),
    };
    // A restarted plant does not wait for hellos: its agents are running and answer the state.
    let resumed = options.start_tick > 0 || options.epoch > 0;
    plant.swarm.mark_boards(&plant.ports);
    let ready = plant.await_roster()? && (resumed || plant.await_agents()?);
    let last = if ready {
        match plant.mode {
            Mode::Lockstep => plant.run_lockstep()?,
            Mode::Realtime => plant.run_realtime()?,
        }
    } else {
        plant.start_tick
    };
    let stopped = last < plant.steps;
    plant.publish_final(last, stopped)?;
    if let Some(log) = &mut plant.cycle_log {
        log.flush().context("cannot write the cycle log")?;
    }
    Ok(())
}

impl Plant {
    /// With a roster: waits for the supervisor's first roster; false on a stop.
    fn await_roster(&mut self) -> Result<bool> {
        let Some(roster) = &self.ports.roster else {
            return Ok(true);
        };
        let deadline = Instant::now() + self.startup_timeout;
        let swarm = &mut self.swarm;
        let outcome = self.ports.command_waiter.wait(Some(deadline), || {
            swarm.drain_roster(Some(roster))?;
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

    /// True once every agent that should be there has said hello: all of them without a
    /// roster, the ones the roster says are up with one.
    fn all_connected(swarm: &Swarm) -> bool {
        if swarm.roster.enforced {
            (0..swarm.n)
                .all(|i| swarm.roster.entries[i].status != RosterEntry::UP || swarm.connected[i])
        } else {
            swarm.connected_count == swarm.n
        }
    }

    /// Waits until every agent has said hello (or the startup deadline); false on a stop.
    /// Meanwhile a startup record goes out every few milliseconds, so that the supervisor
    /// sees who is connected.
    fn await_agents(&mut self) -> Result<bool> {
        let start = Instant::now();
        let deadline = start + self.startup_timeout;
        loop {
            let ports = &self.ports;
            let swarm = &mut self.swarm;
            let slice = (Instant::now() + STARTUP_HEARTBEAT).min(deadline);
            let outcome = ports.command_waiter.wait(Some(slice), || {
                swarm.drain(ports, self.start_tick)?;
                Ok(Self::all_connected(swarm).then_some(()))
            })?;
            match outcome {
                Wait::Ready(()) => return Ok(true),
                Wait::Stopped => return Ok(false),
                Wait::TimedOut if Instant::now() < deadline => {
                    let k = self.start_tick;
                    self.publish_telemetry(
                        k,
                        start,
                        TelemetryHeader::NONE,
                        TelemetryHeader::NONE,
                        0,
                        TelemetryHeader::STARTUP,
                    )?;
                }
                Wait::TimedOut => {
                    eprintln!(
                        "plant: only {} of {} agents connected within {} ms; starting without the others",
                        swarm.connected_count,
                        swarm.n,
                        self.startup_timeout.as_millis()
                    );
                    return Ok(true);
                }
            }
        }
    }

    /// Lockstep, if the roster asks: after publishing the state of tick `k`, waits until the
    /// roster no longer pauses at `k` (the supervisor injects the faults of tick `k`
    /// meanwhile). False on a stop.
    fn pause_if_asked(&mut self, k: u64) -> Result<bool> {
        if self.swarm.roster.pause_at != k {
            return Ok(true);
        }
        let ports = &self.ports;
        let swarm = &mut self.swarm;
        let outcome = ports.command_waiter.wait(None, || {
            swarm.drain_roster(ports.roster.as_ref())?;
            Ok((swarm.roster.pause_at != k).then_some(()))
        })?;
        Ok(outcome != Wait::Stopped)
    }

    /// Lockstep: tick `k + 1` starts when every expected agent answered tick `k`, or at the
    /// timeout. Returns the number of ticks done.
    fn run_lockstep(&mut self) -> Result<u64> {
        if self.start_tick < self.steps {
            self.observe(self.start_tick, 0)?;
        }
        for k in self.start_tick..self.steps {
            self.swarm.begin_tick();
            let published = self.publish_state(k, 0)?;
            if !self.pause_if_asked(k)? {
                return Ok(k);
            }
            let deadline = published + self.agent_timeout;
            let ports = &self.ports;
            let swarm = &mut self.swarm;
            let outcome = ports
                .command_waiter
                .wait_new(Some(deadline), || Ok(swarm.drain(ports, k)?.then_some(())))?;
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
        let first = self.start_tick;
        let mut published_at: Vec<(u64, Instant)> = vec![(u64::MAX, start); PUBLISH_RING];
        if first < self.steps {
            self.observe(first, 0)?;
        }
        for k in first..self.steps {
            let scheduled = start + self.period.mul_f64((k - first) as f64);
            let next = start + self.period.mul_f64((k - first + 1) as f64);
            self.swarm.begin_tick();
            let published = self.publish_state(k, 0)?;
            if !self.pause_if_asked(k)? {
                return Ok(k);
            }
            let late = published.saturating_duration_since(scheduled);
            published_at[(k as usize) % PUBLISH_RING] = (k, published);

            let ports = &self.ports;
            let swarm = &mut self.swarm;
            let outcome = ports
                .command_waiter
                .wait_new(Some(next), || Ok(swarm.drain(ports, k)?.then_some(())))?;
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
            swarm.drain(ports, k)?;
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
        let published = Instant::now();
        self.swarm.published_at = published;
        self.swarm.published_ns = clock::monotonic_ns();
        let swarm = &self.swarm;
        let header = StateHeader {
            tick: k,
            t: k as f64 * swarm.dt,
            published_ns: swarm.published_ns,
            epoch: swarm.epoch,
            flags,
            n: swarm.n as u32,
            reserved: 0,
        };
        self.ports.state_board.write(header, &swarm.p);
        self.ports.state_bell.ring()?;
        Ok(published)
    }

    /// Publishes the state of tick `k` (the positions now) as a sample for observers (the
    /// supervisor). The agents read the board, so this goes out between ticks, before the
    /// board is written, outside the agents' way: once the sample of tick `k` is out, the plant
    /// has done tick `k - 1` and not yet begun tick `k`, which is where a restarted plant
    /// resumes.
    fn observe(&mut self, k: u64, flags: u32) -> Result<()> {
        let swarm = &self.swarm;
        let mut sample = self
            .ports
            .state
            .loan_slice_uninit(2 * swarm.n)
            .map_err(|e| SendError::new(STATE, e))?;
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
        Ok(())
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
        if k + 1 < self.steps {
            self.observe(k + 1, 0)?;
        }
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
        let now_ns = clock::monotonic_ns();
        *sample.user_header_mut() = TelemetryHeader {
            tick: k,
            published_ns: now_ns.saturating_sub(age_ns),
            sent_ns: now_ns,
            cycle_ns,
            period_ns,
            late_ns,
            degraded_ticks_total: swarm.totals.degraded_ticks,
            deadline_misses_total: swarm.totals.deadline_misses,
            rejected_total: swarm.totals.rejected.iter().sum(),
            rejected_by_cause: swarm.totals.rejected,
            stale_total: swarm.totals.stale,
            epoch: swarm.epoch,
            flags: flags
                | if swarm.degraded && flags == 0 {
                    TelemetryHeader::DEGRADED
                } else {
                    0
                },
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
            status: swarm
                .status
                .get(i)
                .copied()
                .unwrap_or(AgentTelemetry::HELD_MISSING),
            incarnation: match (swarm.registered.get(i), swarm.connected.get(i)) {
                (Some(Some(r)), _) => r.incarnation,
                (_, Some(true)) => 0,
                _ => AgentTelemetry::NONE,
            },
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
        self.observe(ticks, flags)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use formation::Scenario;

    fn swarm(mode: &str, roster: bool) -> Swarm {
        let setup = Scenario::from_toml(&format!("n = 3\nmode = \"{mode}\"\nmax_speed = 10.0\n"))
            .unwrap()
            .build()
            .unwrap();
        Swarm::new(&setup, 4, roster)
    }

    fn roster(version: u64, entries: [(u64, u32, u32); 3]) -> (RosterHeader, Vec<RosterEntry>) {
        let header = RosterHeader {
            version,
            pause_at: RosterHeader::NO_PAUSE,
            n: 3,
            reserved: 0,
        };
        let entries = entries
            .iter()
            .map(|&(token, incarnation, status)| RosterEntry {
                token,
                pid: 1,
                incarnation,
                status,
                reserved: 0,
            })
            .collect();
        (header, entries)
    }

    fn velocity(agent: u32, tick: u64, u: [f64; 2], token: u64) -> Command {
        Command {
            tick,
            u,
            agent,
            kind: Command::VELOCITY,
            epoch: 4,
            token,
            ..Command::default()
        }
    }

    fn rejected(s: &Swarm, cause: RejectCause) -> u64 {
        s.totals.rejected[cause as usize]
    }

    const UP: u32 = RosterEntry::UP;

    #[test]
    fn only_the_current_token_on_the_agents_own_board_moves_it() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick();
        assert_eq!(s.remaining, 3);
        // Agent 3 without its token, and agent 3's token on agent 2's board.
        s.handle(&velocity(2, 0, [100.0, 0.0], 0), 2, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongToken), 1);
        s.handle(&velocity(2, 0, [1.0, 0.0], 33), 1, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongPublisher), 1);
        assert_eq!(s.u_tick[2], None);
        s.handle(&velocity(2, 0, [0.5, 0.0], 33), 2, 0, Instant::now());
        assert_eq!(s.u_tick[2], Some([0.5, 0.0]));
        assert_eq!(s.registered[2].map(|r| r.token), Some(33));
        // Its own board again, same tick: a duplicate.
        s.handle(&velocity(2, 0, [1.0, 0.0], 33), 2, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::Duplicate), 1);
        assert_eq!(s.u_tick[2], Some([0.5, 0.0]));
        assert_eq!(s.remaining, 2);
    }

    #[test]
    fn bad_values_wrong_ticks_and_epochs_are_refused_and_counted() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick();
        s.handle(&velocity(0, 5, [f64::NAN, 0.0], 11), 0, 5, Instant::now());
        s.handle(&velocity(1, 5, [20.0, 0.0], 22), 1, 5, Instant::now());
        s.handle(&velocity(2, 4, [0.1, 0.0], 33), 2, 5, Instant::now());
        s.handle(&velocity(2, 6, [0.1, 0.0], 33), 2, 5, Instant::now());
        s.handle(
            &Command {
                epoch: 3,
                ..velocity(2, 5, [0.1, 0.0], 33)
            },
            2,
            5,
            Instant::now(),
        );
        s.handle(&velocity(9, 5, [0.1, 0.0], 33), 3, 5, Instant::now());
        s.handle(
            &Command {
                kind: 9,
                ..velocity(2, 5, [0.1, 0.0], 33)
            },
            2,
            5,
            Instant::now(),
        );
        assert_eq!(rejected(&s, RejectCause::NonFinite), 1);
        assert_eq!(rejected(&s, RejectCause::TooFast), 1);
        assert_eq!(rejected(&s, RejectCause::WrongTick), 2);
        assert_eq!(rejected(&s, RejectCause::WrongEpoch), 1);
        assert_eq!(rejected(&s, RejectCause::UnknownAgent), 2);
        // Agents 1 and 2 answered (refused values): held still, not waited for.
        assert_eq!(s.remaining, 1);
        assert!(s.u_tick.iter().all(Option::is_none));
        s.choose(|s, i| s.u_tick[i]);
        assert_eq!(
            s.status,
            vec![
                AgentTelemetry::HELD_REJECTED,
                AgentTelemetry::HELD_REJECTED,
                AgentTelemetry::HELD_MISSING
            ]
        );
        assert_eq!(s.u_used, vec![[0.0; 2]; 3]);
        assert!(s.degraded);
    }

    #[test]
    fn a_down_agent_is_not_waited_for_and_a_restarted_one_once_it_says_hello() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, RosterEntry::DOWN), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick();
        assert_eq!(s.remaining, 2);
        // The dead incarnation's last command is refused.
        s.handle(&velocity(1, 0, [0.1, 0.0], 22), 1, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongToken), 1);
        // Restarted: a new token, starting; not waited for until it says hello.
        let (h, e) = roster(
            2,
            [(11, 0, UP), (44, 1, RosterEntry::STARTING), (33, 0, UP)],
        );
        s.apply_roster(&h, &e);
        assert_eq!(s.remaining, 2);
        s.handle(
            &Command {
                kind: Command::HELLO,
                ..velocity(1, 0, [0.0; 2], 44)
            },
            1,
            0,
            Instant::now(),
        );
        assert_eq!(s.remaining, 3);
        assert_eq!(s.registered[1].map(|r| r.incarnation), Some(1));
        s.handle(&velocity(1, 0, [0.1, 0.0], 44), 1, 0, Instant::now());
        assert_eq!(s.remaining, 2);
        assert_eq!(s.u_tick[1], Some([0.1, 0.0]));
        // An older roster is ignored.
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, RosterEntry::DOWN), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        assert_eq!(s.roster.entries[1].token, 44);
        // Agent 1 dies mid-tick: the plant stops waiting for it.
        let (h, e) = roster(3, [(11, 0, RosterEntry::DOWN), (44, 1, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        assert_eq!(s.remaining, 1);
        s.choose(|s, i| s.u_tick[i]);
        assert_eq!(s.status[0], AgentTelemetry::HELD_DOWN);
    }

    #[test]
    fn without_a_roster_every_agent_is_expected_and_believed() {
        let mut s = swarm("lockstep", false);
        s.begin_tick();
        assert_eq!(s.remaining, 3);
        s.handle(&velocity(0, 0, [0.1, 0.0], 0), 0, 0, Instant::now());
        assert_eq!(s.u_tick[0], Some([0.1, 0.0]));
        assert_eq!(s.connected_count, 1);
    }

    #[test]
    fn realtime_takes_late_commands_but_not_older_ones_or_repeats() {
        let mut s = swarm("realtime", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick();
        s.handle(&velocity(0, 4, [0.1, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(s.latest[0], Some((4, [0.1, 0.0])));
        s.handle(&velocity(0, 4, [0.2, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(rejected(&s, RejectCause::Duplicate), 1);
        s.handle(&velocity(0, 3, [0.2, 0.0], 11), 0, 5, Instant::now());
        s.handle(&velocity(0, 6, [0.2, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongTick), 2);
        s.handle(&velocity(0, 5, [0.3, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(s.u_tick[0], Some([0.3, 0.0]));
        // Down: its last command is forgotten.
        let (h, e) = roster(2, [(11, 0, RosterEntry::DOWN), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        assert_eq!(s.latest[0], None);
    }
}
