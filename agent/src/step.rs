//! The agent's loop: wait for a new state, answer it, repeat.
//!
//! [`Agent::answer`] is the per-tick step: it takes the agent's own and its neighbours'
//! positions (nothing else), read from the plant's state board, calls the agent's
//! [`Controller`] and writes the command to the agent's command board. It allocates nothing.
//! The paper's laws and a user's controller take this same path.

use std::time::{Duration, Instant};

use anyhow::Result;
use controller::{Controller, ControllerError, Observation, checked};
use wire::boards::{CommandWriter, EpochReader, STATE_BOARD, StateBoard, StateBoardReader};
use wire::{
    Bus, Command, Doorbell, Limits, Namespace, ReceiveError, StateHeader, StateRead, Wait,
    WaitPolicy, Waiter,
};

/// Until the first state arrives, a hello goes out after this long, then after twice as long
/// each time up to [`HELLO_EVERY_MAX`]: the first reaches a running plant at once, and a
/// thousand agents waiting for the first tick do not keep the plant busy with theirs.
const HELLO_EVERY: Duration = Duration::from_millis(20);
const HELLO_EVERY_MAX: Duration = Duration::from_millis(320);

/// Commands written (hellos included) after which an agent is settled (see [`run`]): about ten
/// ticks. Settling at its first answer left the answer to the next tick, once the spare had
/// moved to a busy CPU at the others' priority, late by milliseconds (recovery max 6.3-30 ms
/// against 5.2-7.5 ms in three chaos runs each, back to back).
const SETTLED_AFTER: u64 = 10;

/// What the agent reads of the plant: the state board of the current plant epoch.
struct StateView {
    epochs: EpochReader,
    /// The epoch of `board`, and its reader; `None` until the first check.
    board: Option<(u32, StateBoardReader)>,
    /// A state board opened before this process knew which agent it is (a spare), and its
    /// epoch: its reader is made at the first check.
    prepared: Option<(u32, StateBoard)>,
    /// Agents whose positions are read: this agent, then its neighbours.
    watched: Vec<usize>,
    /// Reads that found the positions overwritten while they were read ([`StateRead::Torn`]):
    /// each lost this agent a state (it answers the next one).
    torn_reads: u64,
}

impl StateView {
    /// The newest state of the current plant and the watched positions, unless it is the one
    /// answered last.
    ///
    /// The epoch board is read only when the board in use has nothing new: a plant is replaced
    /// only once it is dead, so a board with a new state is the current plant's. Reading it at
    /// every check cost each agent a second board's lines per tick, on the cycle's path.
    fn newest_unanswered(
        &mut self,
        bus: &Bus,
        last: Option<(u32, u64)>,
        out: &mut [[f64; 2]],
    ) -> Result<Option<StateHeader>, ReceiveError> {
        if let Some((_, reader)) = &self.board
            && let Some(header) = Self::unanswered(reader, last, out, &mut self.torn_reads)
        {
            return Ok(Some(header));
        }
        let epoch = self.epochs.read().epoch;
        if self.board.as_ref().is_some_and(|(e, _)| *e == epoch) {
            return Ok(None);
        }
        // A new plant: its own board (the old one's writer is dead).
        let board = match self.prepared.take() {
            Some((e, board)) if e == epoch => Ok(board),
            _ => bus.state_board(epoch),
        };
        let reader = board
            .and_then(|board| bus.state_board_reader(&board, &self.watched))
            .map_err(|e| ReceiveError::new(STATE_BOARD, e))?;
        let (_, reader) = self.board.insert((epoch, reader));
        Ok(Self::unanswered(reader, last, out, &mut self.torn_reads))
    }

    /// The state on `reader` and the watched positions, unless it is the one answered last.
    fn unanswered(
        reader: &StateBoardReader,
        last: Option<(u32, u64)>,
        out: &mut [[f64; 2]],
        torn_reads: &mut u64,
    ) -> Option<StateHeader> {
        match reader.read(out) {
            StateRead::State(header) => Some(header).filter(|h| last != Some((h.epoch, h.tick))),
            StateRead::Empty => None,
            StateRead::Torn => {
                *torn_reads += 1;
                None
            }
        }
    }
}

/// The controller gave no command for a tick: the agent's loop ends with it (as the error
/// of [`run`], to be told from the runtime's own by `downcast_ref`).
#[derive(Debug, thiserror::Error)]
#[error("agent {}: controller {} at tick {tick}: {error}", agent + 1, error.verb())]
pub struct ControllerFailed {
    /// 0-based.
    pub agent: usize,
    pub tick: u64,
    pub error: ControllerError,
}

/// Who the agent is and whom it reads.
pub struct Identity {
    /// 0-based.
    pub agent: usize,
    pub n: usize,
    pub dt: f64,
    /// 0-based labels of the neighbours it reads, in the order its controller sees them.
    pub neighbours: Vec<usize>,
}

struct Agent<C> {
    controller: C,
    /// 0-based.
    id: usize,
    n: usize,
    dt: f64,
    /// The neighbours' 1-based labels, as observations give them.
    neighbour_ids: Vec<usize>,
    pid: u32,
    token: u64,
    state: StateView,
    state_waiter: Waiter,
    /// The state doorbell for the wait before the first state: blocking at once, since that
    /// wait may be long (until every agent of the run has started), and a thousand agents
    /// polling through it would take the machine from the ones still starting.
    first_state_waiter: Waiter,
    commands: CommandWriter,
    /// Messages written so far (the next one's `seq` is one more).
    sent: u64,
    command_bell: Doorbell,
    clock: quanta::Clock,
    /// `(epoch, tick)` of the last state answered.
    last: Option<(u32, u64)>,
    // Last: the node outlives its ports.
    bus: Bus,
}

/// A process's place in the run before it knows which agent it is: its node, the epoch
/// board, the doorbells. An agent opens it at its start; a spare opens it and then waits for
/// its assignment, with no command board.
pub struct Connection {
    epochs: EpochReader,
    /// The current plant's state board, opened ahead (a spare's).
    prepared: Option<(u32, StateBoard)>,
    state_waiter: Waiter,
    first_state_waiter: Waiter,
    command_bell: Doorbell,
    /// Times the controller's `step`, calibrated when the process joins (not when a spare is
    /// handed its agent).
    clock: quanta::Clock,
    // Last: the node outlives its ports.
    bus: Bus,
}

impl Connection {
    /// Joins the run of `n` agents and `spares` spares in `namespace` as node `node_name`.
    pub fn open(
        namespace: &Namespace,
        node_name: &str,
        n: usize,
        spares: usize,
        wait: WaitPolicy,
    ) -> Result<Self> {
        let bus = Bus::open(namespace, node_name, Limits::for_swarm(n, spares))?;
        Ok(Self {
            epochs: bus.epoch_reader(&bus.epoch_board()?)?,
            prepared: None,
            state_waiter: bus.waiter(&bus.state_ready_service()?, wait)?,
            first_state_waiter: bus.waiter(
                &bus.state_ready_service()?,
                WaitPolicy {
                    poll: Duration::ZERO,
                    // One slice per hello: a thousand agents each waking every 10 ms (the
                    // default slice) to look took the CPUs from the ones still being started
                    // (spawning the 897th of 1024 agents took 67 ms). A stop still ends the
                    // wait at once (the signal interrupts it).
                    block: HELLO_EVERY_MAX,
                    ..wait
                },
            )?,
            command_bell: bus.doorbell(&bus.command_ready_service()?)?,
            clock: quanta::Clock::new(),
            bus,
        })
    }

    /// Opens the current plant's state board now, so that the first state after an
    /// assignment is read without opening it then.
    pub fn prepare(&mut self) -> Result<()> {
        let epoch = self.epochs.read().epoch;
        self.prepared = Some((epoch, self.bus.state_board(epoch)?));
        Ok(())
    }
}

/// Runs agent `me.agent` with `controller` in its incarnation `incarnation` with `token`, on
/// `connection`; `settled` runs once [`SETTLED_AFTER`] commands are written (a spare places
/// itself on its CPU and gives up its priority then: doing so before would delay its first
/// answers, which the plant takes only once it has followed the roster to the new
/// incarnation).
pub fn run<C: Controller>(
    connection: Connection,
    me: Identity,
    controller: C,
    token: u64,
    incarnation: u32,
    settled: impl FnOnce(),
) -> Result<()> {
    let Connection {
        epochs,
        prepared,
        state_waiter,
        first_state_waiter,
        command_bell,
        clock,
        bus,
    } = connection;
    let commands = bus.command_writer(&bus.command_board(me.agent, incarnation)?)?;
    let watched = std::iter::once(me.agent)
        .chain(me.neighbours.iter().copied())
        .collect();
    let mut agent = Agent {
        controller,
        id: me.agent,
        n: me.n,
        dt: me.dt,
        neighbour_ids: me.neighbours.iter().map(|j| j + 1).collect(),
        pid: std::process::id(),
        token,
        state: StateView {
            epochs,
            board: None,
            prepared,
            watched,
            torn_reads: 0,
        },
        state_waiter,
        first_state_waiter,
        commands,
        sent: 0,
        command_bell,
        clock,
        last: None,
        bus,
    };
    let outcome = agent.run(settled);
    let torn = agent.state.torn_reads;
    if torn > 0 {
        eprintln!(
            "warning: agent {}: skipped {torn} state(s) whose positions the plant overwrote \
             while they were read",
            agent.id + 1
        );
    }
    outcome
}

impl<C: Controller> Agent<C> {
    fn run(&mut self, settled: impl FnOnce()) -> Result<()> {
        let mut settled = Some(settled);
        let mut connected = false;
        let mut hello_every = HELLO_EVERY;
        // This agent's position, then its neighbours': filled in place every tick.
        let mut positions = vec![[0.0; 2]; 1 + self.neighbour_ids.len()];
        loop {
            let deadline = if connected {
                None
            } else {
                self.send(Command {
                    kind: Command::HELLO,
                    ..self.message()
                })?;
                let deadline = Instant::now() + hello_every;
                hello_every = (hello_every * 2).min(HELLO_EVERY_MAX);
                Some(deadline)
            };
            let (state, bus, last) = (&mut self.state, &self.bus, self.last);
            let waiter = if connected {
                &self.state_waiter
            } else {
                &self.first_state_waiter
            };
            let outcome = waiter.wait_new(deadline, || {
                state.newest_unanswered(bus, last, &mut positions)
            })?;
            match outcome {
                Wait::TimedOut => {}
                Wait::Stopped => return Ok(()),
                Wait::Ready(header) => {
                    connected = true;
                    if header.is_final() {
                        return Ok(());
                    }
                    self.last = Some((header.epoch, header.tick));
                    self.answer(&header, &positions)?;
                    if self.sent > SETTLED_AFTER
                        && let Some(settle) = settled.take()
                    {
                        settle();
                    }
                }
            }
        }
    }

    /// The per-tick step: own and neighbours' positions -> controller -> command, with the
    /// time spent in the controller.
    fn answer(&mut self, header: &StateHeader, positions: &[[f64; 2]]) -> Result<()> {
        let obs = Observation {
            tick: header.tick,
            t: header.t,
            dt: self.dt,
            id: self.id + 1,
            n: self.n,
            position: positions[0],
            neighbour_ids: &self.neighbour_ids,
            neighbours: &positions[1..],
        };
        // Two TSC reads: the two clock_gettime calls they replace made the lockstep cycle of 8
        // agents on 2 CPUs 0.6 us longer (each CPU runs its agents' steps in turn).
        let started = self.clock.raw();
        let u = self.controller.step(&obs).and_then(checked);
        let spent = self.clock.delta(started, self.clock.raw());
        let u = u.map_err(|error| ControllerFailed {
            agent: self.id,
            tick: header.tick,
            error,
        })?;
        self.send(Command {
            tick: header.tick,
            u,
            epoch: header.epoch,
            controller_ns: Command::controller_ns_of(spent),
            ..self.message()
        })
    }

    /// A velocity message of this agent with no content yet.
    fn message(&self) -> Command {
        Command {
            agent: self.id as u32,
            pid: self.pid,
            token: self.token,
            kind: Command::VELOCITY,
            cpu: Command::cpu_word(wire::affinity::current_cpu()),
            ..Command::default()
        }
    }

    fn send(&mut self, mut cmd: Command) -> Result<()> {
        self.sent += 1;
        cmd.seq = self.sent;
        self.commands.write(cmd);
        self.command_bell.ring_as(self.id)?;
        Ok(())
    }
}
