//! What the plant reads: the supervisor's roster and each agent's command board, read when
//! the agent rings the command doorbell.

use std::time::Instant;

use wire::boards::{COMMANDS, CommandReader};
use wire::services::{ROSTER, RosterSubscriber};
use wire::wake::ROSTER_RINGER;
use wire::{Bus, Command, OpenError, ReceiveError, Waiter};

use super::swarm::Swarm;

/// The command board of an agent's current incarnation (see [`wire::services`]).
struct Board {
    reader: CommandReader,
    incarnation: u32,
    /// `(token, seq)` of the last message read from it.
    read: (u64, u64),
    /// The board of the next incarnation, opened ahead ([`Inbox::prepare`]).
    next: Option<CommandReader>,
}

impl Board {
    fn open(bus: &Bus, i: usize, incarnation: u32) -> Result<CommandReader, OpenError> {
        bus.command_reader(&bus.command_board(i, incarnation)?)
    }

    /// The message on the board, if it was not read before.
    fn take_new(&mut self) -> Option<Command> {
        let cmd = self.reader.read();
        if cmd.seq == 0 || (cmd.token, cmd.seq) == self.read {
            return None;
        }
        self.read = (cmd.token, cmd.seq);
        Some(cmd)
    }

    /// Sets the read mark of a board just opened: a restarted plant (epoch > 0) takes what is
    /// on it as read, since it was written to its predecessor (an agent that started since
    /// says hello again); a first plant takes it (the hellos of agents that started before it).
    fn mark_unread(&mut self, epoch: u32) {
        self.read = if epoch == 0 {
            (0, 0)
        } else {
            let cmd = self.reader.read();
            (cmd.token, cmd.seq)
        };
    }
}

/// When a board is opened as the roster names it.
#[derive(Debug, Clone, Copy)]
enum Opened {
    /// By a plant that takes over a run, before its first state.
    BeforeFirstState,
    /// In a tick.
    InATick,
}

pub(super) struct Inbox {
    /// Agent `i`'s board is `boards[i]`.
    boards: Vec<Board>,
    /// The roster the boards' incarnations are from.
    boards_roster: Option<u64>,
    /// The epoch of this plant, which says how it reads a board it opens.
    epoch: u32,
    /// `None`: no roster is obeyed.
    roster: Option<RosterSubscriber>,
    /// Whether next incarnations' boards are opened ahead ([`Inbox::open_ahead`]).
    ahead: bool,
    /// Boards whose next incarnation's board is not opened ahead.
    unprepared: usize,
    /// Opening a board ahead failed once: boards are opened when the roster names them.
    prepare_failed: bool,
    /// Readers of boards the roster moved away from, closed in [`Inbox::prepare`]: closing
    /// one takes about a tenth of a millisecond, which a tick need not wait for.
    retired: Vec<CommandReader>,
    /// The tick whose first check drained the roster (see [`Inbox::drain`]).
    roster_drained_at: Option<u64>,
}

impl Inbox {
    /// The boards of every agent's first incarnation, for a plant of `epoch`; no roster yet.
    pub fn open(bus: &Bus, n: usize, epoch: u32) -> Result<Self, OpenError> {
        let boards = (0..n)
            .map(|i| {
                Ok(Board {
                    reader: Board::open(bus, i, 0)?,
                    incarnation: 0,
                    read: (0, 0),
                    next: None,
                })
            })
            .collect::<Result<_, OpenError>>()?;
        Ok(Self {
            boards,
            boards_roster: None,
            epoch,
            roster: None,
            ahead: false,
            unprepared: n,
            prepare_failed: false,
            retired: Vec::new(),
            roster_drained_at: None,
        })
    }

    /// Obeys the supervisor's roster, as `subscriber` receives it.
    pub fn obey(&mut self, subscriber: RosterSubscriber) {
        self.roster = Some(subscriber);
    }

    /// Opens the boards of the agents' next incarnations ahead ([`Inbox::prepare`]): a run
    /// with spares, whose recoveries take a few ticks. Each board open costs the plant about
    /// 50 KiB (at n = 1024, 50 MiB), and a run without spares takes tens of milliseconds to
    /// start a replacement anyway.
    pub fn open_ahead(&mut self) {
        self.ahead = true;
    }

    pub fn obeys_roster(&self) -> bool {
        self.roster.is_some()
    }

    /// Sets every board's read mark, as [`Board::mark_unread`] says.
    pub fn mark_boards(&mut self) {
        for board in &mut self.boards {
            board.mark_unread(self.epoch);
        }
    }

    /// Takes every queued roster.
    pub fn drain_roster(&self, swarm: &mut Swarm) -> Result<(), ReceiveError> {
        let Some(roster) = &self.roster else {
            return Ok(());
        };
        while let Some(sample) = roster.receive().map_err(|e| ReceiveError::new(ROSTER, e))? {
            swarm.apply_roster(sample.user_header(), sample.payload());
        }
        Ok(())
    }

    /// Drains the roster if it rang or at the first check of tick `k`, then reads the board of
    /// every agent that has not answered tick `k` and takes each new message; true once every
    /// expected agent has answered.
    ///
    /// The roster's subscriber is asked only then: asked at every ring (one per agent per
    /// tick), it took a sixth of the plant's CPU in lockstep at n = 64, while the plant waited
    /// for the other agents (the cycle was the same). The supervisor rings
    /// as [`ROSTER_RINGER`] after each roster it publishes; one that reaches a restarted plant
    /// by the subscriber's history alone is taken at the next tick's first check.
    pub fn drain(
        &mut self,
        bus: &Bus,
        waiter: &Waiter,
        swarm: &mut Swarm,
        k: u64,
    ) -> Result<bool, ReceiveError> {
        let roster_rang = waiter.take_rang(ROSTER_RINGER);
        if roster_rang || self.roster_drained_at != Some(k) {
            self.roster_drained_at = Some(k);
            self.drain_roster(swarm)?;
        }
        if self.boards_roster != swarm.roster.version {
            self.follow_roster(bus, swarm, Opened::InATick)?;
        }
        let now = Instant::now();
        let boards = &mut self.boards;
        // The boards of the agents that rang since the last check; a ring that names nobody
        // (a roster, or none at all: a deadline, the end of the poll) reads every board that
        // has not answered.
        let named = waiter.take_ringers(swarm.n(), |i| {
            if let Some(cmd) = boards[i].take_new() {
                swarm.handle(&cmd, i, k, now);
            }
        });
        if named == 0 {
            for (i, board) in boards.iter_mut().enumerate() {
                if !swarm.slots.get(i).tick.answered
                    && let Some(cmd) = board.take_new()
                {
                    swarm.handle(&cmd, i, k, now);
                }
            }
        }
        Ok(swarm.all_answered())
    }

    /// Opens the boards the newest roster names, if it names others than those open, before
    /// the first state: what is on them is taken as [`Board::mark_unread`] says.
    pub fn follow(&mut self, bus: &Bus, swarm: &Swarm) -> Result<(), ReceiveError> {
        if self.boards_roster != swarm.roster.version {
            self.follow_roster(bus, swarm, Opened::BeforeFirstState)?;
        }
        Ok(())
    }

    /// A roster names each agent's incarnation, and so the board to read: the one opened
    /// ahead if it is that incarnation's.
    fn follow_roster(
        &mut self,
        bus: &Bus,
        swarm: &Swarm,
        opened: Opened,
    ) -> Result<(), ReceiveError> {
        for (i, (board, slot)) in self.boards.iter_mut().zip(swarm.slots.iter()).enumerate() {
            let incarnation = slot.roster.incarnation;
            if board.incarnation != incarnation {
                let ahead = board.next.take();
                if ahead.is_some() {
                    self.unprepared += 1;
                }
                let reader = match ahead {
                    Some(next) if board.incarnation.checked_add(1) == Some(incarnation) => next,
                    _ => Board::open(bus, i, incarnation)
                        .map_err(|e| ReceiveError::new(COMMANDS, e))?,
                };
                self.retired
                    .push(std::mem::replace(&mut board.reader, reader));
                board.incarnation = incarnation;
                match opened {
                    Opened::BeforeFirstState => board.mark_unread(self.epoch),
                    // An incarnation the roster names after this plant's first state was
                    // started for this plant: what it wrote (its answer to the tick the plant
                    // waits in, written before the plant followed the roster) is taken. Taken
                    // as read, a restarted plant waited out its timeout for a replacement that
                    // had answered, and held it a tick more when the machine was busy.
                    Opened::InATick => board.read = (0, 0),
                }
            }
        }
        self.boards_roster = swarm.roster.version;
        Ok(())
    }

    /// Opens the boards of up to `most` agents' next incarnations ahead, so that following the
    /// roster to a replacement takes no board opening (about half a millisecond here, and
    /// more while the replacement makes it) in a tick; closes the boards the roster moved
    /// away from. Returns whether some are still to open. Without a roster incarnations never
    /// change, and nothing is opened.
    pub fn prepare(&mut self, bus: &Bus, most: usize) -> bool {
        self.retired.clear();
        if !self.ahead || self.roster.is_none() || self.prepare_failed || self.unprepared == 0 {
            return false;
        }
        let mut opened = 0;
        for (i, board) in self.boards.iter_mut().enumerate() {
            if opened == most {
                break;
            }
            if board.next.is_some() {
                continue;
            }
            let Some(next) = board.incarnation.checked_add(1) else {
                // The last incarnation there is: no next one to open.
                self.unprepared -= 1;
                continue;
            };
            match Board::open(bus, i, next) {
                Ok(reader) => board.next = Some(reader),
                Err(e) => {
                    eprintln!(
                        "warning: plant: cannot open agent {}'s next board ahead ({e}); boards \
                         are opened when the roster names them",
                        i + 1
                    );
                    self.prepare_failed = true;
                    return false;
                }
            }
            opened += 1;
            self.unprepared -= 1;
        }
        self.unprepared > 0
    }
}
