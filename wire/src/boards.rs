//! Blackboards: shared memory that one process writes and others copy out of, in a few
//! nanoseconds, with no queue. The tick's data travels on them:
//!
//! | board | keys | values | writer -> readers |
//! |---|---|---|---|
//! | [`state_board_name`] `(epoch)` | `0..n`, `n` | [`StatePoint`] per agent, [`StateHeader`] | plant -> agents |
//! | [`command_board_name`] `(i, incarnation)` | 0 | [`Command`] | agent `i` -> plant |
//! | [`PLANT_EPOCH`] | 0 | [`PlantEpoch`] | supervisor -> agents |
//!
//! The agents read the state from the plant's state board: each copies the header and its own
//! and its neighbours' positions, every position stamped with its tick so that a reader never
//! mixes two ticks. Each incarnation of an agent writes a command board of its own and rings
//! the command doorbell with its bit set ([`crate::Doorbell::ring_as`]); the plant reads the
//! boards of the agents that rang, so collecting `n` commands costs `n` reads (a shared
//! publish-subscribe service made each `receive` scan every publisher's queue).
//!
//! iceoryx2 admits one writer per board, so a second process for the same agent cannot write
//! its board; and the entry of a writer that died stays claimed, so every plant epoch writes a
//! state board of its own (named on the epoch board by the supervisor before it starts the
//! plant) and every agent incarnation a command board of its own (the supervisor gives it in
//! [`INCARNATION_VAR`], the plant reads it from the roster).

use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, EntryHandleMutError, Writer, WriterCreateError};
use iceoryx2::prelude::{ZeroCopySend, ipc};
use iceoryx2::service::builder::blackboard::{BlackboardCreateError, BlackboardOpenError, Creator};
use iceoryx2::service::port_factory::{PortFactory as _, blackboard};
use thiserror::Error;

use crate::payload::{Command, PlantEpoch, StateHeader, StatePoint};
use crate::services::{Bus, OpenError, service_name};

/// The agents' command boards, see [`command_board_name`].
pub const COMMANDS: &str = "formation/commands";

/// The name of the command board of agent `i` (0-based) in its incarnation `incarnation`:
/// `formation/commands/<i + 1>/<incarnation>`.
pub fn command_board_name(i: usize, incarnation: u32) -> String {
    format!("{COMMANDS}/{}/{incarnation}", i + 1)
}

/// The environment variable that gives an agent its incarnation (0 when unset): the board it
/// writes.
pub const INCARNATION_VAR: &str = "FORMATION_INCARNATION";

/// The key of the one entry of a command board.
pub const COMMAND_KEY: u32 = 0;

/// The plant's state boards, see [`state_board_name`].
pub const STATE_BOARD: &str = "formation/state-board";

/// The name of the state board of plant epoch `epoch`: `formation/state-board/<epoch>`. Each
/// plant incarnation writes its own (a writer that died keeps its entries claimed).
pub fn state_board_name(epoch: u32) -> String {
    format!("{STATE_BOARD}/{epoch}")
}

/// The key of agent `i`'s position on a state board.
fn point_key(i: usize) -> u32 {
    u32::try_from(i).unwrap_or(u32::MAX)
}

/// The key of the header on a state board of `n` agents.
fn header_key(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// The board that names the current plant epoch, written by the supervisor before it starts
/// a plant; 0 when nobody wrote it (a plant started by hand).
pub const PLANT_EPOCH: &str = "formation/plant-epoch";

/// The key of the one entry of the epoch board.
const EPOCH_KEY: u32 = 0;
pub type Board = blackboard::PortFactory<ipc::Service, u32>;
pub type CommandBoard = Board;
pub type StateBoard = Board;
pub type EpochBoard = Board;
type BoardCreator = Creator<u32, ipc::Service>;

/// An agent's command board as its agent writes it.
pub type CommandWriter = EntryWriter<Command>;
/// An agent's command board as the plant reads it.
pub type CommandReader = EntryReader<Command>;
/// The epoch board as the supervisor writes it.
pub type EpochWriter = EntryWriter<PlantEpoch>;
/// The epoch board as an agent reads it.
pub type EpochReader = EntryReader<PlantEpoch>;

/// A board could not be written.
#[derive(Debug, Error)]
pub enum BoardWriterError {
    /// Another process writes, or wrote, this board: a second process for the same agent.
    #[error("{0} has a writer already: another process of this agent runs in the namespace")]
    Taken(String),
    #[error(transparent)]
    Open(#[from] OpenError),
}

/// The writing end of a board with one entry.
pub struct EntryWriter<T: Copy + 'static> {
    entry: EntryHandleMut<ipc::Service, u32, T>,
    _writer: Writer<ipc::Service, u32>,
}

impl<T: Copy + 'static> EntryWriter<T> {
    /// Replaces the entry's value.
    pub fn write(&self, value: T) {
        self.entry.update_with_copy(value);
    }
}

impl<T: Copy + 'static> std::fmt::Debug for EntryWriter<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EntryWriter").finish_non_exhaustive()
    }
}

/// A reading end of a board with one entry.
pub struct EntryReader<T: Copy> {
    entry: EntryHandle<ipc::Service, u32, T>,
    _reader: Reader<ipc::Service, u32>,
}

impl<T: Copy> EntryReader<T> {
    /// A copy of the newest value (the type's default before the first write).
    pub fn read(&self) -> T {
        *self.entry.get()
    }
}

impl<T: Copy> std::fmt::Debug for EntryReader<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EntryReader").finish_non_exhaustive()
    }
}

/// The plant's writing end of a state board.
pub struct StateBoardWriter {
    points: Vec<EntryHandleMut<ipc::Service, u32, StatePoint>>,
    header: EntryHandleMut<ipc::Service, u32, StateHeader>,
    _writer: Writer<ipc::Service, u32>,
}

impl StateBoardWriter {
    /// Writes the positions `p` (`x_1, y_1, ...`) of the tick, then its header: a reader that
    /// sees the header finds every position of that tick or of a later one.
    pub fn write(&self, header: StateHeader, p: &[f64]) {
        for (entry, xy) in self.points.iter().zip(p.chunks_exact(2)) {
            entry.update_with_copy(StatePoint {
                tick: header.tick,
                epoch: header.epoch,
                reserved: 0,
                p: [xy[0], xy[1]],
            });
        }
        self.header.update_with_copy(header);
    }
}

impl std::fmt::Debug for StateBoardWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StateBoardWriter").finish_non_exhaustive()
    }
}

/// A reading end of a state board: the header and the positions of a few agents.
pub struct StateBoardReader {
    points: Vec<EntryHandle<ipc::Service, u32, StatePoint>>,
    header: EntryHandle<ipc::Service, u32, StateHeader>,
    _reader: Reader<ipc::Service, u32>,
}

impl StateBoardReader {
    /// Tries this often to read a tick's positions while the plant overwrites them.
    const ATTEMPTS: usize = 64;

    /// The newest header (all zero, `n == 0`, before the plant's first state).
    pub fn header(&self) -> StateHeader {
        *self.header.get()
    }

    /// The newest state: its header, and into `out` the positions of the agents this reader
    /// was made for, all of that tick. `None` before the first state, or if the plant
    /// overwrote the positions on each of its 64 attempts to read them.
    pub fn read(&self, out: &mut [[f64; 2]]) -> Option<StateHeader> {
        for _ in 0..Self::ATTEMPTS {
            let header = self.header();
            if header.n == 0 {
                return None;
            }
            let mut same = true;
            for (slot, entry) in out.iter_mut().zip(&self.points) {
                let point = *entry.get();
                same &= point.tick == header.tick && point.epoch == header.epoch;
                *slot = point.p;
            }
            if same {
                return Some(header);
            }
        }
        None
    }
}

impl std::fmt::Debug for StateBoardReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StateBoardReader").finish_non_exhaustive()
    }
}

impl Bus {
    /// The command board of agent `i`'s incarnation `incarnation` (opened, or created by the
    /// first process that needs it).
    pub fn command_board(&self, i: usize, incarnation: u32) -> Result<CommandBoard, OpenError> {
        let readers = self.limits().plant_slots + self.limits().observer_slots;
        self.blackboard(&command_board_name(i, incarnation), readers, |b| {
            b.add_with_default::<Command>(COMMAND_KEY)
        })
    }

    /// The state board of plant epoch `epoch`: `n` positions and a header (opened, or created
    /// by the first process that needs it).
    pub fn state_board(&self, epoch: u32) -> Result<StateBoard, OpenError> {
        let l = self.limits();
        let n = l.n;
        self.blackboard(
            &state_board_name(epoch),
            l.agent_slots + l.observer_slots,
            |mut b| {
                for i in 0..n {
                    b = b.add_with_default::<StatePoint>(point_key(i));
                }
                b.add_with_default::<StateHeader>(header_key(n))
            },
        )
    }

    /// The board that says which plant epoch is current (written by the supervisor).
    pub fn epoch_board(&self) -> Result<EpochBoard, OpenError> {
        let l = self.limits();
        self.blackboard(
            PLANT_EPOCH,
            l.agent_slots + l.observer_slots + l.plant_slots,
            |b| b.add_with_default::<PlantEpoch>(EPOCH_KEY),
        )
    }

    /// Opens blackboard `name`, or creates it with the entries `add` gives. Two processes may
    /// both find it missing; the loser of the creation opens it.
    fn blackboard(
        &self,
        name: &str,
        readers: usize,
        add: impl Fn(BoardCreator) -> BoardCreator,
    ) -> Result<Board, OpenError> {
        let l = self.limits();
        let service = service_name(name)?;
        let mut attempts = 0;
        loop {
            let opened = self
                .node()
                .service_builder(&service)
                .blackboard_opener::<u32>()
                .max_readers(readers)
                .max_nodes(l.max_nodes)
                .open();
            let error = match opened {
                Ok(board) => return Ok(board),
                Err(BlackboardOpenError::DoesNotExist) => {
                    let creator = self
                        .node()
                        .service_builder(&service)
                        .blackboard_creator::<u32>()
                        .max_readers(readers)
                        .max_nodes(l.max_nodes);
                    match add(creator).create() {
                        Ok(board) => return Ok(board),
                        Err(
                            e @ (BlackboardCreateError::AlreadyExists
                            | BlackboardCreateError::IsBeingCreatedByAnotherInstance),
                        ) => format!("{e:?}"),
                        Err(e) => return Err(OpenError::new(name, e)),
                    }
                }
                // Another process is creating it right now.
                Err(
                    e @ (BlackboardOpenError::HangsInCreation
                    | BlackboardOpenError::ServiceInCorruptedState),
                ) => format!("{e:?}"),
                Err(e) => return Err(OpenError::new(name, e)),
            };
            attempts += 1;
            if attempts >= 100 {
                return Err(OpenError::new(name, error));
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }

    /// The writing end of agent `i`'s command board: for one process only.
    pub fn command_writer(&self, board: &CommandBoard) -> Result<CommandWriter, BoardWriterError> {
        entry_writer(board, COMMAND_KEY)
    }

    /// A reading end of a command board.
    pub fn command_reader(&self, board: &CommandBoard) -> Result<CommandReader, OpenError> {
        entry_reader(board, COMMAND_KEY)
    }

    /// The supervisor's writing end of the epoch board.
    pub fn epoch_writer(&self, board: &EpochBoard) -> Result<EpochWriter, BoardWriterError> {
        entry_writer(board, EPOCH_KEY)
    }

    /// A reading end of the epoch board.
    pub fn epoch_reader(&self, board: &EpochBoard) -> Result<EpochReader, OpenError> {
        entry_reader(board, EPOCH_KEY)
    }

    /// The plant's writing end of a state board.
    pub fn state_board_writer(
        &self,
        board: &StateBoard,
    ) -> Result<StateBoardWriter, BoardWriterError> {
        let writer = writer_port(board)?;
        let n = self.limits().n;
        let points = (0..n)
            .map(|i| writer_entry(board, &writer, point_key(i)))
            .collect::<Result<_, _>>()?;
        let header = writer_entry(board, &writer, header_key(n))?;
        Ok(StateBoardWriter {
            points,
            header,
            _writer: writer,
        })
    }

    /// A reading end of a state board for the positions of agents `agents` (0-based) only.
    pub fn state_board_reader(
        &self,
        board: &StateBoard,
        agents: &[usize],
    ) -> Result<StateBoardReader, OpenError> {
        let reader = reader_port(board)?;
        let points = agents
            .iter()
            .map(|&i| reader_entry(board, &reader, point_key(i)))
            .collect::<Result<_, _>>()?;
        let header = reader_entry(board, &reader, header_key(self.limits().n))?;
        Ok(StateBoardReader {
            points,
            header,
            _reader: reader,
        })
    }
}

/// The one writer of `board`; [`BoardWriterError::Taken`] if another process holds it.
fn writer_port(board: &Board) -> Result<Writer<ipc::Service, u32>, BoardWriterError> {
    let name = board.name().to_string();
    board.writer_builder().create().map_err(|e| match e {
        WriterCreateError::ExceedsMaxSupportedWriters => BoardWriterError::Taken(name),
        e => BoardWriterError::Open(OpenError::new(name, e)),
    })
}

/// The writing handle of entry `key`; [`BoardWriterError::Taken`] if a writer that died
/// still claims it.
fn writer_entry<T: Copy + ZeroCopySend + 'static>(
    board: &Board,
    writer: &Writer<ipc::Service, u32>,
    key: u32,
) -> Result<EntryHandleMut<ipc::Service, u32, T>, BoardWriterError> {
    let name = || board.name().to_string();
    writer.entry::<T>(&key).map_err(|e| match e {
        EntryHandleMutError::HandleAlreadyExists => BoardWriterError::Taken(name()),
        e => BoardWriterError::Open(OpenError::new(name(), e)),
    })
}

fn reader_port(board: &Board) -> Result<Reader<ipc::Service, u32>, OpenError> {
    board
        .reader_builder()
        .create()
        .map_err(|e| OpenError::new(board.name().to_string(), e))
}

fn reader_entry<T: Copy + ZeroCopySend>(
    board: &Board,
    reader: &Reader<ipc::Service, u32>,
    key: u32,
) -> Result<EntryHandle<ipc::Service, u32, T>, OpenError> {
    reader
        .entry::<T>(&key)
        .map_err(|e| OpenError::new(board.name().to_string(), e))
}

fn entry_writer<T: Copy + ZeroCopySend + 'static>(
    board: &Board,
    key: u32,
) -> Result<EntryWriter<T>, BoardWriterError> {
    let writer = writer_port(board)?;
    Ok(EntryWriter {
        entry: writer_entry(board, &writer, key)?,
        _writer: writer,
    })
}

fn entry_reader<T: Copy + ZeroCopySend>(
    board: &Board,
    key: u32,
) -> Result<EntryReader<T>, OpenError> {
    let reader = reader_port(board)?;
    Ok(EntryReader {
        entry: reader_entry(board, &reader, key)?,
        _reader: reader,
    })
}
