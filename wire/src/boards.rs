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
//!
//! The names and keys of the boards are in [`crate::names`]; processes open them through
//! [`crate::Bus`], which sizes them with the run's [`Limits`].

use iceoryx2::node::Node;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, EntryHandleMutError, Writer, WriterCreateError};
use iceoryx2::prelude::{ServiceName, ZeroCopySend, ipc};
use iceoryx2::service::builder::blackboard::{BlackboardCreateError, BlackboardOpenError, Creator};
use iceoryx2::service::port_factory::{PortFactory as _, blackboard};
use thiserror::Error;

use crate::error::OpenError;
use crate::limits::Limits;
use crate::names::{EPOCH_KEY, state_header_key, state_point_key};
use crate::payload::{Command, PlantEpoch, StateHeader, StatePoint};

// Where callers have always found the boards' names.
pub use crate::env::INCARNATION_VAR;
pub use crate::names::{
    COMMAND_KEY, COMMANDS, PLANT_EPOCH, STATE_BOARD, command_board_name, state_board_name,
};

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

impl<T: Copy + ZeroCopySend + 'static> EntryWriter<T> {
    /// The one writer of entry `key` of `board`; [`BoardWriterError::Taken`] if another
    /// process holds it.
    pub(crate) fn new(board: &Board, key: u32) -> Result<Self, BoardWriterError> {
        let writer = writer_port(board)?;
        Ok(Self {
            entry: writer_entry(board, &writer, key)?,
            _writer: writer,
        })
    }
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

impl<T: Copy + ZeroCopySend> EntryReader<T> {
    /// A reader of entry `key` of `board`.
    pub(crate) fn new(board: &Board, key: u32) -> Result<Self, OpenError> {
        let reader = reader_port(board)?;
        Ok(Self {
            entry: reader_entry(board, &reader, key)?,
            _reader: reader,
        })
    }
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
    /// The one writer of the state board `board` of `n` agents.
    pub(crate) fn new(board: &StateBoard, n: usize) -> Result<Self, BoardWriterError> {
        let writer = writer_port(board)?;
        let points = (0..n)
            .map(|i| writer_entry(board, &writer, state_point_key(i)))
            .collect::<Result<_, _>>()?;
        let header = writer_entry(board, &writer, state_header_key(n))?;
        Ok(Self {
            points,
            header,
            _writer: writer,
        })
    }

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

    /// Writes the positions of some agents only (`(i, [x_i, y_i])`, 0-based), then the
    /// header: what a remote host's agents read, as its bridge received it. The other
    /// positions keep the stamps of an older tick, so a reader of them finds no state.
    pub fn write_some(&self, header: StateHeader, points: &[(u32, [f64; 2])]) {
        for &(i, p) in points {
            if let Some(entry) = self.points.get(i as usize) {
                entry.update_with_copy(StatePoint {
                    tick: header.tick,
                    epoch: header.epoch,
                    reserved: 0,
                    p,
                });
            }
        }
        self.header.update_with_copy(header);
    }
}

impl std::fmt::Debug for StateBoardWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StateBoardWriter").finish_non_exhaustive()
    }
}

/// What a read of a state board found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StateRead {
    /// The newest state's header; the positions read are all of its tick.
    State(StateHeader),
    /// The plant has written no state to this board yet.
    Empty,
    /// The plant overwrote the positions [`StateBoardReader::ATTEMPTS`] times in a row while
    /// they were read: no consistent state this time. The plant was writing a newer tick, whose
    /// header and doorbell ring follow (unless it died half-way through); the state being read
    /// is lost to this reader.
    Torn,
}

impl StateRead {
    /// The header of the state read, if one was.
    pub fn state(self) -> Option<StateHeader> {
        match self {
            Self::State(header) => Some(header),
            Self::Empty | Self::Torn => None,
        }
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
    pub const ATTEMPTS: usize = 64;

    /// A reader of the state board `board` of `n` agents, for the positions of agents `agents`
    /// (0-based) only.
    pub(crate) fn new(board: &StateBoard, agents: &[usize], n: usize) -> Result<Self, OpenError> {
        let reader = reader_port(board)?;
        let points = agents
            .iter()
            .map(|&i| reader_entry(board, &reader, state_point_key(i)))
            .collect::<Result<_, _>>()?;
        let header = reader_entry(board, &reader, state_header_key(n))?;
        Ok(Self {
            points,
            header,
            _reader: reader,
        })
    }

    /// The newest header (all zero, `n == 0`, before the plant's first state).
    pub fn header(&self) -> StateHeader {
        *self.header.get()
    }

    /// The newest state: its header, and into `out` the positions of the agents this reader
    /// was made for, all of that tick ([`StateRead::State`]); [`StateRead::Empty`] before the
    /// first state; [`StateRead::Torn`] if the plant overwrote the positions
    /// [`Self::ATTEMPTS`] times while they were read (then `out` holds positions of mixed
    /// ticks).
    pub fn read(&self, out: &mut [[f64; 2]]) -> StateRead {
        for _ in 0..Self::ATTEMPTS {
            let header = self.header();
            if header.n == 0 {
                return StateRead::Empty;
            }
            let mut same = true;
            for (slot, entry) in out.iter_mut().zip(&self.points) {
                let point = *entry.get();
                same &= point.tick == header.tick && point.epoch == header.epoch;
                *slot = point.p;
            }
            if same {
                return StateRead::State(header);
            }
        }
        StateRead::Torn
    }
}

impl std::fmt::Debug for StateBoardReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StateBoardReader").finish_non_exhaustive()
    }
}

/// The command board of agent `i`'s incarnation `incarnation` (opened, or created by the
/// first process that needs it).
pub(crate) fn command_board(
    node: &Node<ipc::Service>,
    limits: &Limits,
    i: usize,
    incarnation: u32,
) -> Result<CommandBoard, OpenError> {
    let readers = limits.plant_slots + limits.observer_slots;
    open_or_create(
        node,
        limits,
        &command_board_name(i, incarnation),
        readers,
        |b| b.add_with_default::<Command>(COMMAND_KEY),
    )
}

/// The state board of plant epoch `epoch`: `n` positions and a header (opened, or created by
/// the first process that needs it).
pub(crate) fn state_board(
    node: &Node<ipc::Service>,
    limits: &Limits,
    epoch: u32,
) -> Result<StateBoard, OpenError> {
    let n = limits.n;
    let readers = limits.agent_slots + limits.observer_slots;
    open_or_create(node, limits, &state_board_name(epoch), readers, |mut b| {
        for i in 0..n {
            b = b.add_with_default::<StatePoint>(state_point_key(i));
        }
        b.add_with_default::<StateHeader>(state_header_key(n))
    })
}

/// The board that says which plant epoch is current (written by the supervisor).
pub(crate) fn epoch_board(
    node: &Node<ipc::Service>,
    limits: &Limits,
) -> Result<EpochBoard, OpenError> {
    let readers = limits.agent_slots + limits.observer_slots + limits.plant_slots;
    open_or_create(node, limits, PLANT_EPOCH, readers, |b| {
        b.add_with_default::<PlantEpoch>(EPOCH_KEY)
    })
}

/// The writing end of a command board: for one process only.
pub(crate) fn command_writer(board: &CommandBoard) -> Result<CommandWriter, BoardWriterError> {
    EntryWriter::new(board, COMMAND_KEY)
}

/// A reading end of a command board.
pub(crate) fn command_reader(board: &CommandBoard) -> Result<CommandReader, OpenError> {
    EntryReader::new(board, COMMAND_KEY)
}

/// The supervisor's writing end of the epoch board.
pub(crate) fn epoch_writer(board: &EpochBoard) -> Result<EpochWriter, BoardWriterError> {
    EntryWriter::new(board, EPOCH_KEY)
}

/// A reading end of the epoch board.
pub(crate) fn epoch_reader(board: &EpochBoard) -> Result<EpochReader, OpenError> {
    EntryReader::new(board, EPOCH_KEY)
}

/// Opens blackboard `name`, or creates it with the entries `add` gives. Two processes may
/// both find it missing; the loser of the creation opens it.
fn open_or_create(
    node: &Node<ipc::Service>,
    limits: &Limits,
    name: &str,
    readers: usize,
    add: impl Fn(BoardCreator) -> BoardCreator,
) -> Result<Board, OpenError> {
    let service = ServiceName::new(name).map_err(|e| OpenError::new(name, e))?;
    let mut attempts = 0;
    loop {
        let opened = node
            .service_builder(&service)
            .blackboard_opener::<u32>()
            .max_readers(readers)
            .max_nodes(limits.max_nodes)
            .open();
        let error = match opened {
            Ok(board) => return Ok(board),
            Err(BlackboardOpenError::DoesNotExist) => {
                let creator = node
                    .service_builder(&service)
                    .blackboard_creator::<u32>()
                    .max_readers(readers)
                    .max_nodes(limits.max_nodes);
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

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicBool, Ordering};

    use iceoryx2::node::NodeBuilder;
    use iceoryx2::prelude::SignalHandlingMode;

    use super::*;
    use crate::namespace::Namespace;

    /// A node in a namespace of its own, cleaned when the test ends (declare it first).
    struct TestNode {
        node: Option<Node<ipc::Service>>,
        namespace: Namespace,
    }

    fn node_in(namespace: &Namespace) -> Node<ipc::Service> {
        NodeBuilder::new()
            .config(&namespace.config())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap()
    }

    impl TestNode {
        fn new() -> Self {
            let namespace = Namespace::unique();
            Self {
                node: Some(node_in(&namespace)),
                namespace,
            }
        }

        fn node(&self) -> &Node<ipc::Service> {
            self.node.as_ref().unwrap()
        }
    }

    impl Drop for TestNode {
        fn drop(&mut self) {
            self.node.take();
            self.namespace.cleanup().ok();
        }
    }

    fn header(tick: u64, n: usize) -> StateHeader {
        StateHeader {
            tick,
            t: tick as f64 * 0.01,
            n: n as u32,
            ..StateHeader::default()
        }
    }

    /// The positions of tick `tick`: agent `i` at `(tick, i)`, so a reader can tell which tick
    /// each position it copied belongs to.
    fn positions(tick: u64, n: usize) -> Vec<f64> {
        (0..n).flat_map(|i| [tick as f64, i as f64]).collect()
    }

    #[test]
    fn a_half_written_tick_reads_as_torn_not_as_nothing() {
        let n = 4;
        let test = TestNode::new();
        let limits = Limits::for_n(n);
        let board = state_board(test.node(), &limits, 0).unwrap();
        let writer = StateBoardWriter::new(&board, n).unwrap();
        let reader = StateBoardReader::new(&board, &[2, 1, 3], n).unwrap();
        let own_only = StateBoardReader::new(&board, &[0], n).unwrap();
        let mut out = [[0.0; 2]; 3];

        assert_eq!(reader.read(&mut out), StateRead::Empty);

        writer.write(header(1, n), &positions(1, n));
        assert_eq!(reader.read(&mut out), StateRead::State(header(1, n)));
        assert_eq!(out, [[1.0, 2.0], [1.0, 1.0], [1.0, 3.0]]);

        // The plant is half-way through tick 2: agent 3's position is written, the header is
        // not yet.
        writer.points[3].update_with_copy(StatePoint {
            tick: 2,
            epoch: 0,
            reserved: 0,
            p: [2.0, 3.0],
        });
        assert_eq!(reader.read(&mut out), StateRead::Torn);
        assert_eq!(reader.read(&mut out).state(), None);
        // A reader that does not watch agent 3 still reads tick 1 whole.
        let mut own = [[0.0; 2]; 1];
        assert_eq!(own_only.read(&mut own), StateRead::State(header(1, n)));
        assert_eq!(own, [[1.0, 0.0]]);

        writer.write(header(2, n), &positions(2, n));
        assert_eq!(reader.read(&mut out).state(), Some(header(2, n)));
        assert_eq!(out, [[2.0, 2.0], [2.0, 1.0], [2.0, 3.0]]);
    }

    #[test]
    fn a_reader_racing_the_writer_never_mixes_ticks() {
        let n = 64;
        // Distinct ticks the reader must see while the writer writes.
        let wanted = 1000;
        let test = TestNode::new();
        let limits = Limits::for_n(n);
        let board = state_board(test.node(), &limits, 0).unwrap();
        // The first and the last position: the writer writes them furthest apart.
        let reader = StateBoardReader::new(&board, &[0, n - 1], n).unwrap();
        let done = AtomicBool::new(false);
        std::thread::scope(|s| {
            // The plant: a node of its own (ports stay on the thread that made them).
            let plant = s.spawn(|| {
                let node = node_in(&test.namespace);
                let board = state_board(&node, &limits, 0).unwrap();
                let writer = StateBoardWriter::new(&board, n).unwrap();
                let mut tick = 0;
                while !done.load(Ordering::Relaxed) {
                    tick += 1;
                    writer.write(header(tick, n), &positions(tick, n));
                }
            });
            let mut out = [[0.0; 2]; 2];
            let (mut last, mut seen) = (0, 0);
            // Until the reader saw `wanted` ticks, or the writer failed.
            while seen < wanted && !plant.is_finished() {
                // Empty before the first write, torn at times; a state is always whole.
                if let StateRead::State(h) = reader.read(&mut out) {
                    let tick = h.tick as f64;
                    let whole = out == [[tick, 0.0], [tick, (n - 1) as f64]];
                    if !whole {
                        done.store(true, Ordering::Relaxed);
                    }
                    assert!(whole, "tick {} read with positions {out:?}", h.tick);
                    if h.tick > last {
                        (last, seen) = (h.tick, seen + 1);
                    }
                }
            }
            done.store(true, Ordering::Relaxed);
            assert_eq!(seen, wanted, "the writer stopped early");
        });
    }
}
