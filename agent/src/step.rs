//! The agent's loop: wait for a new state, answer it, repeat.
//!
//! [`Agent::answer`] is the per-tick step: it takes the agent's own and its neighbours'
//! positions (nothing else), read from the plant's state board, evaluates the local law and
//! writes the command to the agent's command board. It allocates nothing.

use std::time::{Duration, Instant};

use anyhow::Result;
use formation::{AgentLaw, Vector2};
use wire::boards::{CommandWriter, EpochReader, STATE_BOARD, StateBoardReader};
use wire::{
    Bus, Command, Doorbell, Limits, Namespace, ReceiveError, StateHeader, StateRead, Wait,
    WaitPolicy, Waiter,
};

/// Until the first state arrives, a hello goes out this often.
const HELLO_EVERY: Duration = Duration::from_millis(20);

/// The agent's own position and its neighbours' (at most two on a tree of the cycle).
type Positions = [[f64; 2]; 3];

/// What the agent reads of the plant: the state board of the current plant epoch.
struct StateView {
    epochs: EpochReader,
    /// The epoch of `board`, and its reader; `None` until the first check.
    board: Option<(u32, StateBoardReader)>,
    /// Agents whose positions are read: this agent, then its neighbours.
    watched: Vec<usize>,
    /// Reads that found the positions overwritten while they were read ([`StateRead::Torn`]):
    /// each lost this agent a state (it answers the next one).
    torn_reads: u64,
}

impl StateView {
    /// The newest state of the current plant and the watched positions, unless it is the one
    /// answered last.
    fn newest_unanswered(
        &mut self,
        bus: &Bus,
        last: Option<(u32, u64)>,
        out: &mut Positions,
    ) -> Result<Option<StateHeader>, ReceiveError> {
        let epoch = self.epochs.read().epoch;
        if self.board.as_ref().is_none_or(|(e, _)| *e != epoch) {
            // A new plant: its own board (the old one's writer may be dead).
            let reader = bus
                .state_board(epoch)
                .and_then(|board| bus.state_board_reader(&board, &self.watched))
                .map_err(|e| ReceiveError::new(STATE_BOARD, e))?;
            self.board = Some((epoch, reader));
        }
        let Some((_, reader)) = &self.board else {
            return Ok(None);
        };
        Ok(match reader.read(out) {
            StateRead::State(header) => Some(header).filter(|h| last != Some((h.epoch, h.tick))),
            StateRead::Empty => None,
            StateRead::Torn => {
                self.torn_reads += 1;
                None
            }
        })
    }
}

struct Agent {
    law: AgentLaw,
    pid: u32,
    token: u64,
    state: StateView,
    state_waiter: Waiter,
    commands: CommandWriter,
    /// Messages written so far (the next one's `seq` is one more).
    sent: u64,
    command_bell: Doorbell,
    /// `(epoch, tick)` of the last state answered.
    last: Option<(u32, u64)>,
    // Last: the node outlives its ports.
    bus: Bus,
}

pub fn run(
    namespace: &Namespace,
    n: usize,
    law: AgentLaw,
    wait: WaitPolicy,
    token: u64,
    incarnation: u32,
) -> Result<()> {
    let bus = Bus::open(
        namespace,
        &wire::names::agent_node_name(law.id()),
        Limits::for_n(n),
    )?;
    let commands = bus.command_writer(&bus.command_board(law.id(), incarnation)?)?;
    let watched = std::iter::once(law.id())
        .chain(law.neighbors().iter().copied())
        .take(3)
        .collect();
    let mut agent = Agent {
        law,
        pid: std::process::id(),
        token,
        state: StateView {
            epochs: bus.epoch_reader(&bus.epoch_board()?)?,
            board: None,
            watched,
            torn_reads: 0,
        },
        state_waiter: bus.waiter(&bus.state_ready_service()?, wait)?,
        commands,
        sent: 0,
        command_bell: bus.doorbell(&bus.command_ready_service()?)?,
        last: None,
        bus,
    };
    let outcome = agent.run();
    let torn = agent.state.torn_reads;
    if torn > 0 {
        eprintln!(
            "warning: agent {}: skipped {torn} state(s) whose positions the plant overwrote \
             while they were read",
            agent.law.id() + 1
        );
    }
    outcome
}

impl Agent {
    fn run(&mut self) -> Result<()> {
        let mut connected = false;
        let mut positions: Positions = [[0.0; 2]; 3];
        loop {
            let deadline = if connected {
                None
            } else {
                self.send(Command {
                    kind: Command::HELLO,
                    ..self.message()
                })?;
                Some(Instant::now() + HELLO_EVERY)
            };
            let (state, bus, last) = (&mut self.state, &self.bus, self.last);
            let outcome = self.state_waiter.wait_new(deadline, || {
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
                }
            }
        }
    }

    /// The per-tick step: own and neighbours' positions -> local law -> command.
    fn answer(&mut self, header: &StateHeader, positions: &Positions) -> Result<()> {
        let count = self.law.neighbors().len().min(2);
        let p_self = Vector2::from(positions[0]);
        let mut neighbors = [Vector2::zeros(); 2];
        for (slot, p) in neighbors.iter_mut().zip(&positions[1..=count]) {
            *slot = Vector2::from(*p);
        }
        let u = self.law.command(header.t, p_self, &neighbors[..count]);
        self.send(Command {
            tick: header.tick,
            u: [u.x, u.y],
            epoch: header.epoch,
            ..self.message()
        })
    }

    /// A velocity message of this agent with no content yet.
    fn message(&self) -> Command {
        Command {
            agent: self.law.id() as u32,
            pid: self.pid,
            token: self.token,
            kind: Command::VELOCITY,
            ..Command::default()
        }
    }

    fn send(&mut self, mut cmd: Command) -> Result<()> {
        self.sent += 1;
        cmd.seq = self.sent;
        self.commands.write(cmd);
        self.command_bell.ring_as(self.law.id())?;
        Ok(())
    }
}
