//! The bridge on a remote host, in `supervisor join`: its session to the run, its orders and
//! events, its liveliness tokens, and the relay of the ticks.
//!
//! The relay (a thread with its own iceoryx2 node in the host's namespace) writes each
//! [`message::State`] to the host's state board of that plant epoch (and the epoch board) and
//! rings the host's state doorbell; then it reads the boards of the agents that rang, and once
//! every running agent of the host has answered the tick (or half the agent timeout passed) it
//! sends their commands back in one [`message::Commands`]. Hellos of agents that wait for
//! their first state go out as they come.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use wire::boards::{CommandReader, StateBoardWriter};
use wire::names::{self, HostKey, host_key};
use wire::payload::PlantEpoch;
use wire::{Bus, Command, Limits, Namespace, Wait, WaitPolicy};
use zenoh::Wait as _;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};

use crate::message::{self, Commands, Control, Event, RemoteCommand, State};
use crate::tls::TlsFiles;
use crate::{BridgeError, config};

/// How long a `join` waits for a run whose host went silent before it ends.
pub const RUN_GONE_GRACE: Duration = Duration::from_secs(10);

/// How often a `join` says it is there.
pub const HEARTBEAT: Duration = Duration::from_millis(100);

/// Which incarnation of each of the host's agents runs (written by `join` as it starts and
/// reaps them, read by the relay to know whose boards to read).
#[derive(Debug)]
pub struct AgentTable {
    running: Mutex<Vec<Option<u32>>>,
    version: AtomicU64,
}

impl AgentTable {
    pub fn new(n: usize) -> Self {
        Self {
            running: Mutex::new(vec![None; n]),
            version: AtomicU64::new(0),
        }
    }

    /// Agent `i` (0-based) runs as `incarnation` (`None`: not at all).
    pub fn set(&self, i: usize, incarnation: Option<u32>) {
        let mut running = self.running.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(slot) = running.get_mut(i) {
            *slot = incarnation;
            self.version.fetch_add(1, Ordering::AcqRel);
        }
    }

    fn snapshot(&self, version: &mut u64, into: &mut Vec<Option<u32>>) -> bool {
        let now = self.version.load(Ordering::Acquire);
        if now == *version {
            return false;
        }
        *version = now;
        into.clone_from(&self.running.lock().unwrap_or_else(|e| e.into_inner()));
        true
    }
}

/// What the relay serves.
#[derive(Debug, Clone)]
pub struct RelaySetup {
    /// The host's own namespace.
    pub namespace: Namespace,
    pub n: usize,
    /// The host's agents, 0-based.
    pub agents: Vec<usize>,
    /// The plant's agent timeout: the relay waits half of it for a tick's commands.
    pub agent_timeout: Duration,
}

/// The relay's stop flag and thread.
type RelayThread = (Arc<AtomicBool>, JoinHandle<Result<(), BridgeError>>);

/// A remote host's side of the bridge.
pub struct HostBridge {
    session: zenoh::Session,
    host: String,
    instance: u64,
    control: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    run_alive: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    events: zenoh::pubsub::Publisher<'static>,
    agent_tokens: HashMap<(usize, u32), zenoh::liveliness::LivelinessToken>,
    relay: Option<RelayThread>,
    /// The run's host was seen, and then its token went (when).
    run_seen: bool,
    run_gone: Option<Instant>,
    _token: zenoh::liveliness::LivelinessToken,
    _claim: zenoh::liveliness::LivelinessToken,
}

impl std::fmt::Debug for HostBridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HostBridge")
            .field("host", &self.host)
            .field("instance", &self.instance)
            .finish_non_exhaustive()
    }
}

impl HostBridge {
    /// Connects to the run's host at `endpoint` (`tcp/ADDR:PORT`, or `tls/ADDR:PORT` with
    /// `tls`; waiting for it as long as it takes) as host `host`, `join` instance `instance`.
    pub fn connect(
        endpoint: &str,
        tls: Option<&TlsFiles>,
        host: &str,
        instance: u64,
    ) -> Result<Self, BridgeError> {
        let session = config::open(
            config::Side::Connect,
            endpoint,
            config::Security { tls, hosts: &[] },
        )?;
        let control_key = host_key(host, HostKey::Control);
        let control = session
            .declare_subscriber(control_key.clone())
            .with(FifoChannel::new(1024))
            .wait()
            .map_err(|e| BridgeError::declare("a subscriber", &control_key, e))?;
        let run_alive = session
            .liveliness()
            .declare_subscriber(names::RUN_ALIVE)
            .history(true)
            .with(FifoChannel::new(64))
            .wait()
            .map_err(|e| BridgeError::declare("a liveliness subscriber", names::RUN_ALIVE, e))?;
        let events_key = host_key(host, HostKey::Events);
        let events = session
            .declare_publisher(events_key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| BridgeError::declare("a publisher", &events_key, e))?;
        // The name it asks for, under its session's id: over TLS the run's host compares it
        // with its certificate's, and lists a refusal.
        let claim_key = names::claim_key(&session.zid().to_string(), host);
        let claim = session
            .liveliness()
            .declare_token(claim_key.clone())
            .wait()
            .map_err(|e| BridgeError::declare("a liveliness token", &claim_key, e))?;
        // Last: the run's host sees the token once the subscribers exist.
        let alive_key = names::host_alive_key(host, instance);
        let token = session
            .liveliness()
            .declare_token(alive_key.clone())
            .wait()
            .map_err(|e| BridgeError::declare("a liveliness token", &alive_key, e))?;
        Ok(Self {
            session,
            host: host.to_string(),
            instance,
            control,
            run_alive,
            events,
            agent_tokens: HashMap::new(),
            relay: None,
            run_seen: false,
            run_gone: None,
            _token: token,
            _claim: claim,
        })
    }

    pub fn instance(&self) -> u64 {
        self.instance
    }

    /// The next order for this instance, waiting at most `timeout`.
    pub fn next_control(&self, timeout: Duration) -> Option<Control> {
        let deadline = Instant::now() + timeout;
        loop {
            let sample = self.control.recv_deadline(deadline).ok().flatten()?;
            if let Some(control) = message::decode::<Control>(&sample.payload().to_bytes())
                && control.instance() == self.instance
            {
                return Some(control);
            }
        }
    }

    /// The run's host was there and has been gone for [`RUN_GONE_GRACE`] (its token was
    /// withdrawn, or its link lost and not found again): the run's supervisor ended without
    /// saying so. A link that comes back within the grace is a partition, not the end.
    pub fn run_gone(&mut self) -> bool {
        while let Ok(Some(sample)) = self.run_alive.try_recv() {
            match sample.kind() {
                SampleKind::Put => {
                    self.run_seen = true;
                    self.run_gone = None;
                }
                SampleKind::Delete if self.run_seen => {
                    self.run_gone.get_or_insert_with(Instant::now);
                }
                SampleKind::Delete => {}
            }
        }
        self.run_gone.is_some_and(|t| t.elapsed() >= RUN_GONE_GRACE)
    }

    /// Tells the run's host.
    pub fn send(&self, event: &Event) -> Result<(), BridgeError> {
        self.events
            .put(message::encode(event))
            .wait()
            .map_err(|e| BridgeError::send(self.events.key_expr().as_str(), e))
    }

    /// Agent `i`'s incarnation `incarnation` runs: its liveliness token.
    pub fn agent_started(&mut self, i: usize, incarnation: u32) -> Result<(), BridgeError> {
        let key = names::host_agent_key(&self.host, i, incarnation);
        let token = self
            .session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(|e| BridgeError::declare("a liveliness token", &key, e))?;
        self.agent_tokens.insert((i, incarnation), token);
        Ok(())
    }

    /// Agent `i`'s incarnation `incarnation` ended: its token goes.
    pub fn agent_ended(&mut self, i: usize, incarnation: u32) {
        self.agent_tokens.remove(&(i, incarnation));
    }

    /// Starts relaying the ticks between the run and the host's agents.
    pub fn start_relay(
        &mut self,
        setup: RelaySetup,
        table: Arc<AgentTable>,
    ) -> Result<(), BridgeError> {
        if self.relay.is_some() {
            return Ok(());
        }
        let state_key = host_key(&self.host, HostKey::State);
        let states = self
            .session
            .declare_subscriber(state_key.clone())
            .with(FifoChannel::new(1024))
            .wait()
            .map_err(|e| BridgeError::declare("a subscriber", &state_key, e))?;
        let commands_key = host_key(&self.host, HostKey::Commands);
        let commands = self
            .session
            .declare_publisher(commands_key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| BridgeError::declare("a publisher", &commands_key, e))?;
        let stop = Arc::new(AtomicBool::new(false));
        let instance = self.instance;
        let thread_stop = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("join-relay".into())
            .spawn(move || {
                let (mut relay, waiter) = Relay::open(&setup, instance, &table)?;
                relay.run(&waiter, &thread_stop, &states, &commands)
            })?;
        self.relay = Some((stop, handle));
        Ok(())
    }

    /// The relay ended by itself (with its error, if any); `None` while it runs.
    pub fn relay_ended(&mut self) -> Option<Result<(), BridgeError>> {
        if !self.relay.as_ref().is_some_and(|(_, h)| h.is_finished()) {
            return None;
        }
        let (_, handle) = self.relay.take()?;
        Some(
            handle
                .join()
                .unwrap_or_else(|_| Err(BridgeError::Ports("the relay panicked".into()))),
        )
    }

    /// Stops the relay and closes the session.
    pub fn shutdown(mut self) -> Result<(), BridgeError> {
        let mut outcome = Ok(());
        if let Some((stop, handle)) = self.relay.take() {
            stop.store(true, Ordering::Release);
            outcome = handle
                .join()
                .unwrap_or_else(|_| Err(BridgeError::Ports("the relay panicked".into())));
        }
        self.agent_tokens.clear();
        self.session.close().wait().ok();
        outcome
    }
}

/// A state sent to the host's agents whose commands are being collected.
#[derive(Debug, Clone, Copy)]
struct Pending {
    seq: u64,
    sent_ns: u64,
    tick: u64,
    epoch: u32,
    deadline: Instant,
}

/// One agent's board as the relay reads it.
struct AgentReader {
    incarnation: u32,
    reader: CommandReader,
    seq: u64,
}

struct Relay<'a> {
    setup: &'a RelaySetup,
    instance: u64,
    table: &'a AgentTable,
    table_version: u64,
    running: Vec<Option<u32>>,
    readers: Vec<Option<AgentReader>>,
    epochs: wire::boards::EpochWriter,
    board: Option<(u32, StateBoardWriter)>,
    state_bell: wire::Doorbell,
    pending: Option<Pending>,
    /// Agents that answered the pending tick.
    answered: Vec<bool>,
    outbox: Vec<RemoteCommand>,
    rang: Vec<usize>,
    // Last: the node outlives its ports.
    bus: Bus,
}

/// How long the relay waits on one thing before it looks at the other.
const TURN: Duration = Duration::from_millis(2);

impl<'a> Relay<'a> {
    fn open(
        setup: &'a RelaySetup,
        instance: u64,
        table: &'a AgentTable,
    ) -> Result<(Self, wire::Waiter), BridgeError> {
        let n = setup.n;
        let bus = Bus::open(&setup.namespace, names::JOIN_NODE, Limits::for_n(n))
            .map_err(BridgeError::ports)?;
        let epochs = bus
            .epoch_writer(&bus.epoch_board().map_err(BridgeError::ports)?)
            .map_err(BridgeError::ports)?;
        let state_bell = bus
            .doorbell(&bus.state_ready_service().map_err(BridgeError::ports)?)
            .map_err(BridgeError::ports)?;
        let commands_waiter = bus
            .waiter(
                &bus.command_ready_service().map_err(BridgeError::ports)?,
                WaitPolicy::for_agents(n),
            )
            .map_err(BridgeError::ports)?;
        let relay = Self {
            setup,
            instance,
            table,
            table_version: u64::MAX,
            running: vec![None; n],
            readers: (0..n).map(|_| None).collect(),
            epochs,
            board: None,
            state_bell,
            pending: None,
            answered: vec![false; n],
            outbox: Vec::new(),
            rang: Vec::new(),
            bus,
        };
        Ok((relay, commands_waiter))
    }

    fn run(
        &mut self,
        waiter: &wire::Waiter,
        stop: &AtomicBool,
        states: &zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
        commands: &zenoh::pubsub::Publisher<'static>,
    ) -> Result<(), BridgeError> {
        while !stop.load(Ordering::Acquire) {
            self.follow_table();
            if let Some(pending) = self.pending {
                let deadline = (Instant::now() + TURN).min(pending.deadline);
                let outcome = waiter
                    .wait(Some(deadline), || {
                        self.collect(waiter);
                        Ok(self.all_answered().then_some(()))
                    })
                    .map_err(BridgeError::ports)?;
                let done = matches!(outcome, Wait::Ready(())) || self.all_answered();
                if done || Instant::now() >= pending.deadline {
                    self.flush(commands)?;
                } else if let Ok(Some(sample)) = states.try_recv() {
                    // A newer state came before every agent answered: the plant moved on.
                    self.flush(commands)?;
                    self.take_state(&sample, commands)?;
                }
            } else {
                if let Ok(Some(sample)) = states.recv_timeout(TURN) {
                    self.take_state(&sample, commands)?;
                }
                self.collect(waiter);
                if self.pending.is_none() && !self.outbox.is_empty() {
                    self.flush(commands)?;
                }
            }
        }
        Ok(())
    }

    /// Opens the boards of the incarnations that run now. A board that cannot be opened yet
    /// (its agent is creating it right now) is tried again on the next turn.
    fn follow_table(&mut self) {
        if !self
            .table
            .snapshot(&mut self.table_version, &mut self.running)
        {
            return;
        }
        for &i in &self.setup.agents {
            let wanted = self.running.get(i).copied().flatten();
            let have = self.readers[i].as_ref().map(|r| r.incarnation);
            if wanted == have {
                continue;
            }
            self.readers[i] = None;
            let Some(incarnation) = wanted else { continue };
            let reader = self
                .bus
                .command_board(i, incarnation)
                .and_then(|board| self.bus.command_reader(&board));
            match reader {
                Ok(reader) => {
                    self.readers[i] = Some(AgentReader {
                        incarnation,
                        reader,
                        seq: 0,
                    });
                }
                // Looked at again on the next turn.
                Err(_) => self.table_version = u64::MAX,
            }
        }
    }

    fn all_answered(&self) -> bool {
        self.setup
            .agents
            .iter()
            .all(|&i| self.readers[i].is_none() || self.answered[i])
    }

    /// Reads the boards of the agents that rang; new messages go to the outbox.
    fn collect(&mut self, waiter: &wire::Waiter) {
        self.rang.clear();
        let rang = &mut self.rang;
        waiter.take_ringers(self.setup.n, |i| rang.push(i));
        for k in 0..self.rang.len() {
            let i = self.rang[k];
            let Some(r) = self.readers[i].as_mut() else {
                continue;
            };
            let cmd: Command = r.reader.read();
            if cmd.seq <= r.seq {
                continue;
            }
            r.seq = cmd.seq;
            if let Some(p) = self.pending
                && cmd.kind == Command::VELOCITY
                && cmd.tick == p.tick
                && cmd.epoch == p.epoch
            {
                self.answered[i] = true;
            }
            self.outbox.push(RemoteCommand::new(r.incarnation, &cmd));
        }
    }

    /// Sends the outbox, answering the pending state if there is one.
    fn flush(&mut self, commands: &zenoh::pubsub::Publisher<'static>) -> Result<(), BridgeError> {
        let (answers, answers_sent_ns) = self.pending.take().map_or((0, 0), |p| (p.seq, p.sent_ns));
        let message = Commands {
            instance: self.instance,
            answers,
            answers_sent_ns,
            commands: std::mem::take(&mut self.outbox),
        };
        commands
            .put(message::encode(&message))
            .wait()
            .map_err(|e| BridgeError::send(commands.key_expr().as_str(), e))
    }

    /// A state from the run: onto the host's board, the agents rung.
    fn take_state(
        &mut self,
        sample: &Sample,
        commands: &zenoh::pubsub::Publisher<'static>,
    ) -> Result<(), BridgeError> {
        let Some(state) = message::decode::<State>(&sample.payload().to_bytes()) else {
            return Ok(());
        };
        let epoch = state.epoch;
        if self.board.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let board = self.bus.state_board(epoch).map_err(BridgeError::ports)?;
            let writer = self
                .bus
                .state_board_writer(&board)
                .map_err(BridgeError::ports)?;
            self.board = Some((epoch, writer));
            self.epochs.write(PlantEpoch { epoch, reserved: 0 });
        }
        if let Some((_, writer)) = &self.board {
            writer.write_some(state.header(), &state.points);
        }
        self.state_bell.ring().map_err(BridgeError::ports)?;
        self.answered.fill(false);
        self.pending = Some(Pending {
            seq: state.seq,
            sent_ns: state.sent_ns,
            tick: state.tick,
            epoch,
            deadline: Instant::now() + self.setup.agent_timeout / 2,
        });
        if state.is_final() {
            // Nobody answers the last state: the agents exit on it.
            self.flush(commands)?;
        }
        Ok(())
    }
}
