//! The bridge on the plant's host: the state out to each remote host, their commands in, their
//! liveliness and events up to the supervisor.
//!
//! Two threads of its own, each with its own iceoryx2 node: the **downlink** waits on the
//! state doorbell like an agent and sends each host one [`message::State`] per tick; the
//! **uplink** takes each host's [`message::Commands`], refuses what is not of the agent's
//! current incarnation (the roster's incarnation and token, see [`PlantBridge::set_roster`]),
//! writes the rest to the agents' command boards and rings the plant's command doorbell with
//! their bits. Liveliness and events arrive through Zenoh callbacks and wait in a channel for
//! [`PlantBridge::events`].
//!
//! A partition ([`RemotePartition`]) is made here, as a cut cable would make it: while the
//! newest state's tick is in its range, nothing of that host's traffic is carried either way
//! (states, commands, events and heartbeats), so the host falls silent and is found lost by
//! its silence ([`PlantBridge::silent_for`]).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use wire::boards::{CommandWriter, EpochReader, StateBoardReader};
use wire::names::{self, HostKey, host_key};
use wire::{Bus, Doorbell, Limits, Namespace, StateHeader, StateRead, Wait, WaitPolicy, clock};
use zenoh::Wait as _;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use crate::message::{self, Commands, Control, Event, RemoteCommand, State};
use crate::stats::{Counters, HostStats, Refusal};
use crate::tls::TlsFiles;
use crate::{BridgeError, config};

/// One remote host as the bridge serves it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemoteHost {
    pub name: String,
    /// Its agents, 0-based.
    pub agents: Vec<usize>,
    /// The positions they read: their own and their neighbours', 0-based, sorted.
    pub watched: Vec<usize>,
}

/// A host's traffic is cut while the newest state's tick is in `from..=to`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RemotePartition {
    pub host: usize,
    pub from: u64,
    pub to: u64,
}

/// What the bridge tells the supervisor.
#[derive(Debug, Clone, PartialEq)]
pub enum HostEvent {
    /// A `join` of host `host` holds its liveliness token.
    Appeared { host: usize, instance: u64 },
    /// Its token is gone: the `join` ended, was killed, or its link was lost.
    Vanished { host: usize, instance: u64 },
    /// A `join` with a name the run does not know connected; it gets nothing.
    Unknown { name: String },
    /// An event of host `host`.
    Event { host: usize, event: Event },
    /// Over TLS: a `join` asked to be host `asked`, and the certificate of its link names
    /// `certificate` (its common name, as the TLS handshake proved it). Access control gives a
    /// link only its certificate's host, whatever it asks.
    Claimed { asked: String, certificate: String },
}

/// The bridge's state that its threads, its callbacks and the supervisor share.
struct Shared {
    stop: AtomicBool,
    hosts: Vec<HostShared>,
    /// Per agent, what the roster says: the incarnation whose board is written and its token.
    roster: Mutex<Vec<(u32, u64)>>,
    roster_version: AtomicU64,
    /// Per agent, 1 + the newest incarnation a message was carried of (0: none yet).
    carried: Vec<AtomicU64>,
}

struct HostShared {
    host: RemoteHost,
    /// The `join` instance whose messages are taken (0: none yet).
    adopted: AtomicU64,
    /// The host's traffic is cut (a partition).
    cut: AtomicBool,
    /// When a message of the adopted instance last arrived ([`clock::monotonic_ns`]).
    heard_ns: AtomicU64,
    /// A newly adopted `join` has not had the newest state yet: the downlink sends it again.
    resend: AtomicBool,
    counters: Mutex<Counters>,
}

impl HostShared {
    fn counters(&self) -> MutexGuard<'_, Counters> {
        self.counters.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Shared {
    fn host_named(&self, name: &str) -> Option<usize> {
        self.hosts.iter().position(|h| h.host.name == name)
    }
}

/// The plant's host's side of the bridge.
pub struct PlantBridge {
    shared: Arc<Shared>,
    session: zenoh::Session,
    control: Vec<zenoh::pubsub::Publisher<'static>>,
    events: Receiver<HostEvent>,
    /// Over TLS: the claims seen, `(session, host asked)`, not yet matched with their link.
    claims: Receiver<(String, String)>,
    threads: Vec<JoinHandle<Result<(), BridgeError>>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _run_token: zenoh::liveliness::LivelinessToken,
}

impl std::fmt::Debug for PlantBridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantBridge").finish_non_exhaustive()
    }
}

fn publisher(
    session: &zenoh::Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, BridgeError> {
    session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| BridgeError::declare("a publisher", &key, e))
}

impl PlantBridge {
    /// Listens on `listen` (`tcp/ADDR:PORT`, or `tls/ADDR:PORT` with `tls`) for the `hosts`,
    /// and starts carrying the run's ticks in `namespace` between them and the plant.
    pub fn start(
        namespace: &Namespace,
        limits: Limits,
        listen: &str,
        tls: Option<&TlsFiles>,
        hosts: Vec<RemoteHost>,
        partitions: Vec<RemotePartition>,
    ) -> Result<Self, BridgeError> {
        let names: Vec<String> = hosts.iter().map(|h| h.name.clone()).collect();
        let session = config::open(
            config::Side::Listen,
            listen,
            config::Security { tls, hosts: &names },
        )?;
        let n = limits.n;
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            hosts: hosts
                .into_iter()
                .map(|host| HostShared {
                    host,
                    adopted: AtomicU64::new(0),
                    cut: AtomicBool::new(false),
                    heard_ns: AtomicU64::new(0),
                    resend: AtomicBool::new(false),
                    counters: Mutex::new(Counters::new()),
                })
                .collect(),
            roster: Mutex::new(vec![(0, 0); n]),
            roster_version: AtomicU64::new(0),
            carried: (0..n).map(|_| AtomicU64::new(0)).collect(),
        });
        let (events_tx, events) = mpsc::channel();
        let mut subscribers = vec![
            liveliness_subscriber(&session, &shared, events_tx.clone())?,
            events_subscriber(&session, &shared, events_tx)?,
        ];
        let (claims_tx, claims) = mpsc::channel();
        if tls.is_some() {
            subscribers.push(claims_subscriber(&session, claims_tx)?);
        }
        let control = shared
            .hosts
            .iter()
            .map(|h| publisher(&session, host_key(&h.host.name, HostKey::Control)))
            .collect::<Result<Vec<_>, _>>()?;
        let run_token = session
            .liveliness()
            .declare_token(names::RUN_ALIVE)
            .wait()
            .map_err(|e| BridgeError::declare("a liveliness token", names::RUN_ALIVE, e))?;
        let commands = session
            .declare_subscriber(host_key("*", HostKey::Commands))
            .with(FifoChannel::new(4096))
            .wait()
            .map_err(|e| {
                BridgeError::declare("a subscriber", &host_key("*", HostKey::Commands), e)
            })?;
        let states = shared
            .hosts
            .iter()
            .map(|h| publisher(&session, host_key(&h.host.name, HostKey::State)))
            .collect::<Result<Vec<_>, _>>()?;

        let mut threads = Vec::new();
        let (ns, sh) = (namespace.clone(), Arc::clone(&shared));
        threads.push(
            std::thread::Builder::new()
                .name("bridge-down".into())
                .spawn(move || downlink(&ns, limits, &sh, &states, &partitions))?,
        );
        let (ns, sh) = (namespace.clone(), Arc::clone(&shared));
        threads.push(
            std::thread::Builder::new()
                .name("bridge-up".into())
                .spawn(move || uplink(&ns, limits, &sh, &commands))?,
        );
        Ok(Self {
            shared,
            session,
            control,
            events,
            claims,
            threads,
            _subscribers: subscribers,
            _run_token: run_token,
        })
    }

    /// The hosts served, by index.
    pub fn hosts(&self) -> impl Iterator<Item = &RemoteHost> {
        self.shared.hosts.iter().map(|h| &h.host)
    }

    /// Takes the messages of `join` instance `instance` of host `host` from now on (0: none).
    pub fn adopt(&self, host: usize, instance: u64) {
        if let Some(h) = self.shared.hosts.get(host) {
            h.adopted.store(instance, Ordering::Release);
            h.heard_ns.store(clock::monotonic_ns(), Ordering::Release);
        }
    }

    /// Sends host `host` the newest state again: a `join` that replaced another has not had it
    /// (and lockstep waits for its agents' answers to it).
    pub fn resend(&self, host: usize) {
        if let Some(h) = self.shared.hosts.get(host) {
            h.resend.store(true, Ordering::Release);
        }
    }

    /// What the roster says of agent `i`: the commands of incarnation `incarnation` with token
    /// `token` are carried, any other is refused.
    pub fn set_roster(&self, i: usize, incarnation: u32, token: u64) {
        let mut roster = self.shared.roster.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(entry) = roster.get_mut(i)
            && *entry != (incarnation, token)
        {
            *entry = (incarnation, token);
            self.shared.roster_version.fetch_add(1, Ordering::AcqRel);
        }
    }

    /// A message of agent `i`'s incarnation `incarnation` (a hello, say) has reached the plant's
    /// board.
    pub fn carried(&self, i: usize, incarnation: u32) -> bool {
        self.shared
            .carried
            .get(i)
            .is_some_and(|c| c.load(Ordering::Acquire) == u64::from(incarnation) + 1)
    }

    /// Sends host `host` an order.
    pub fn send(&self, host: usize, control: &Control) -> Result<(), BridgeError> {
        let Some(publisher) = self.control.get(host) else {
            return Ok(());
        };
        if self.is_cut(host) {
            self.shared.hosts[host].counters().lost += 1;
            return Ok(());
        }
        publisher
            .put(message::encode(control))
            .wait()
            .map_err(|e| BridgeError::send(publisher.key_expr().as_str(), e))
    }

    /// What happened since the last call.
    pub fn events(&self) -> Vec<HostEvent> {
        let mut events: Vec<HostEvent> = self.events.try_iter().collect();
        let claims: Vec<(String, String)> = self.claims.try_iter().collect();
        if !claims.is_empty() {
            // The name the TLS handshake proved for each session's link (read here, on the
            // caller's thread, not in a Zenoh callback).
            let links: Vec<(String, Option<String>)> = self
                .session
                .info()
                .links()
                .wait()
                .map(|l| (l.zid().to_string(), l.auth_identifier().map(str::to_string)))
                .collect();
            for (session, asked) in claims {
                // A claim no link of this session proves is nobody's to list: its `join` is
                // gone already, or it names a session that is not its own.
                let Some(certificate) = links
                    .iter()
                    .find(|(zid, _)| *zid == session)
                    .and_then(|(_, name)| name.clone())
                else {
                    continue;
                };
                events.push(HostEvent::Claimed { asked, certificate });
            }
        }
        events
    }

    /// The host's traffic is cut by a partition right now.
    pub fn is_cut(&self, host: usize) -> bool {
        self.shared
            .hosts
            .get(host)
            .is_some_and(|h| h.cut.load(Ordering::Acquire))
    }

    /// How long nothing came from the adopted `join` of host `host`.
    pub fn silent_for(&self, host: usize) -> Duration {
        let heard = self
            .shared
            .hosts
            .get(host)
            .map_or(0, |h| h.heard_ns.load(Ordering::Acquire));
        Duration::from_nanos(clock::monotonic_ns().saturating_sub(heard))
    }

    pub fn stats(&self, host: usize) -> HostStats {
        self.shared
            .hosts
            .get(host)
            .map(|h| h.counters().stats())
            .unwrap_or_default()
    }

    /// Stops the threads and closes the session; the first error a thread met, if any.
    pub fn shutdown(mut self) -> Result<(), BridgeError> {
        self.shared.stop.store(true, Ordering::Release);
        let mut outcome = Ok(());
        for t in self.threads.drain(..) {
            let result = t
                .join()
                .unwrap_or_else(|_| Err(BridgeError::Ports("a bridge thread panicked".into())));
            if outcome.is_ok() {
                outcome = result;
            }
        }
        self._subscribers.clear();
        self.session.close().wait().ok();
        outcome
    }
}

impl Drop for PlantBridge {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
    }
}

fn liveliness_subscriber(
    session: &zenoh::Session,
    shared: &Arc<Shared>,
    tx: Sender<HostEvent>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    let key = format!("{}/*", host_key("*", HostKey::Alive));
    let shared = Arc::clone(shared);
    let tx = Mutex::new(tx);
    session
        .liveliness()
        .declare_subscriber(key.clone())
        .history(true)
        .callback(move |sample| {
            let Some((name, rest)) = names::parse_host_key(sample.key_expr().as_str()) else {
                return;
            };
            let Some(instance) = rest
                .strip_prefix(HostKey::Alive.as_str())
                .and_then(|r| r.strip_prefix('/'))
                .and_then(|hex| u64::from_str_radix(hex, 16).ok())
            else {
                return;
            };
            let event = match (shared.host_named(name), sample.kind()) {
                (None, SampleKind::Put) => HostEvent::Unknown {
                    name: name.to_string(),
                },
                (None, SampleKind::Delete) => return,
                (Some(host), SampleKind::Put) => HostEvent::Appeared { host, instance },
                (Some(host), SampleKind::Delete) => HostEvent::Vanished { host, instance },
            };
            let tx = tx.lock().unwrap_or_else(|e| e.into_inner());
            tx.send(event).ok();
        })
        .wait()
        .map_err(|e| BridgeError::declare("a liveliness subscriber", &key, e))
}

/// Over TLS: the claims of the `join`s, `(session, host asked)`, as their tokens appear.
fn claims_subscriber(
    session: &zenoh::Session,
    tx: Sender<(String, String)>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    let key = names::claim_key("*", "*");
    let tx = Mutex::new(tx);
    session
        .liveliness()
        .declare_subscriber(key.clone())
        .history(true)
        .callback(move |sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            if let Some((session, host)) = names::parse_claim_key(sample.key_expr().as_str()) {
                let tx = tx.lock().unwrap_or_else(|e| e.into_inner());
                tx.send((session.to_string(), host.to_string())).ok();
            }
        })
        .wait()
        .map_err(|e| BridgeError::declare("a liveliness subscriber", &key, e))
}

fn events_subscriber(
    session: &zenoh::Session,
    shared: &Arc<Shared>,
    tx: Sender<HostEvent>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    let key = host_key("*", HostKey::Events);
    let shared = Arc::clone(shared);
    let tx = Mutex::new(tx);
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let Some(host) = names::parse_host_key(sample.key_expr().as_str())
                .and_then(|(name, _)| shared.host_named(name))
            else {
                return;
            };
            let h = &shared.hosts[host];
            if h.cut.load(Ordering::Acquire) {
                h.counters().lost += 1;
                return;
            }
            let Some(event) = message::decode::<Event>(&sample.payload().to_bytes()) else {
                return;
            };
            if event.instance() == h.adopted.load(Ordering::Acquire) {
                h.heard_ns.store(clock::monotonic_ns(), Ordering::Release);
            }
            let tx = tx.lock().unwrap_or_else(|e| e.into_inner());
            tx.send(HostEvent::Event { host, event }).ok();
        })
        .wait()
        .map_err(|e| BridgeError::declare("a subscriber", &key, e))
}

/// How long a wait of the bridge's threads lasts at most (they check the stop flag between).
const SLICE: Duration = Duration::from_millis(50);

/// The plant's states out: one message per host per tick.
fn downlink(
    namespace: &Namespace,
    limits: Limits,
    shared: &Shared,
    states: &[zenoh::pubsub::Publisher<'static>],
    partitions: &[RemotePartition],
) -> Result<(), BridgeError> {
    let bus = Bus::open(namespace, names::BRIDGE_NODE, limits).map_err(BridgeError::ports)?;
    let mut watched: Vec<usize> = shared
        .hosts
        .iter()
        .flat_map(|h| h.host.watched.iter().copied())
        .collect();
    watched.sort_unstable();
    watched.dedup();
    // Where each host's positions are in `positions`.
    let picks: Vec<Vec<(u32, usize)>> = shared
        .hosts
        .iter()
        .map(|h| {
            h.host
                .watched
                .iter()
                .filter_map(|i| watched.binary_search(i).ok().map(|k| (*i as u32, k)))
                .collect()
        })
        .collect();
    let mut view = StateView {
        epochs: bus
            .epoch_reader(&bus.epoch_board().map_err(BridgeError::ports)?)
            .map_err(BridgeError::ports)?,
        board: None,
        watched,
    };
    let waiter = bus
        .waiter(
            &bus.state_ready_service().map_err(BridgeError::ports)?,
            WaitPolicy::for_agents(limits.n),
        )
        .map_err(BridgeError::ports)?;
    let mut positions = vec![[0.0; 2]; view.watched.len()];
    let mut last: Option<(u32, u64)> = None;
    // Per host: its messages so far, and the newest state made for it.
    let mut seqs = vec![0u64; shared.hosts.len()];
    let mut newest: Vec<Option<State>> = vec![None; shared.hosts.len()];
    let send = |host: usize, message: &State| -> Result<(), BridgeError> {
        let publisher = &states[host];
        publisher
            .put(message::encode(message))
            .wait()
            .map_err(|e| BridgeError::send(publisher.key_expr().as_str(), e))?;
        shared.hosts[host].counters().states_sent += 1;
        Ok(())
    };
    while !shared.stop.load(Ordering::Acquire) {
        for (host, h) in shared.hosts.iter().enumerate() {
            if h.resend.swap(false, Ordering::AcqRel)
                && !h.cut.load(Ordering::Acquire)
                && let Some(message) = newest[host].as_mut()
            {
                seqs[host] += 1;
                message.seq = seqs[host];
                message.sent_ns = clock::monotonic_ns();
                h.counters().skip_to(message.seq - 1);
                send(host, message)?;
            }
        }
        let outcome = waiter
            .wait_new(Some(Instant::now() + TURN), || {
                view.newest_unanswered(&bus, last, &mut positions)
            })
            .map_err(BridgeError::ports)?;
        let header = match outcome {
            Wait::Ready(header) => header,
            Wait::TimedOut => continue,
            // The supervisor stops the bridge once the run is over.
            Wait::Stopped => {
                std::thread::sleep(TURN);
                continue;
            }
        };
        last = Some((header.epoch, header.tick));
        for (host, h) in shared.hosts.iter().enumerate() {
            seqs[host] += 1;
            let message = State {
                seq: seqs[host],
                sent_ns: clock::monotonic_ns(),
                tick: header.tick,
                t: header.t,
                published_ns: header.published_ns,
                epoch: header.epoch,
                flags: header.flags,
                n: header.n,
                points: picks[host]
                    .iter()
                    .map(|&(i, k)| (i, positions[k]))
                    .collect(),
            };
            let cut = partitions
                .iter()
                .any(|p| p.host == host && (p.from..=p.to).contains(&header.tick));
            h.cut.store(cut, Ordering::Release);
            if cut {
                let mut counters = h.counters();
                counters.lost += 1;
                counters.skip_to(message.seq);
            } else {
                send(host, &message)?;
            }
            newest[host] = Some(message);
        }
    }
    Ok(())
}

/// How long the downlink waits for a state before it looks for a host to send one again.
const TURN: Duration = Duration::from_millis(5);

/// The state board of the current plant epoch, as the downlink reads it.
struct StateView {
    epochs: EpochReader,
    board: Option<(u32, StateBoardReader)>,
    watched: Vec<usize>,
}

impl StateView {
    fn newest_unanswered(
        &mut self,
        bus: &Bus,
        last: Option<(u32, u64)>,
        out: &mut [[f64; 2]],
    ) -> Result<Option<StateHeader>, wire::ReceiveError> {
        let epoch = self.epochs.read().epoch;
        if self.board.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let reader = bus
                .state_board(epoch)
                .and_then(|board| bus.state_board_reader(&board, &self.watched))
                .map_err(|e| wire::ReceiveError::new(names::STATE_BOARD, e))?;
            self.board = Some((epoch, reader));
        }
        let Some((_, reader)) = &self.board else {
            return Ok(None);
        };
        Ok(match reader.read(out) {
            StateRead::State(h) => Some(h).filter(|h| last != Some((h.epoch, h.tick))),
            StateRead::Empty | StateRead::Torn => None,
        })
    }
}

/// Whether the uplink carries `c`, a message from the host whose agents are `agents`: it must
/// be one of theirs, of the incarnation and token the roster gives it (`roster[i]`), and newer
/// than the last message written to that incarnation's board (`written`: its incarnation and
/// `seq`). Each refusal counts once, under the first cause that applies.
fn admit(
    agents: &[usize],
    roster: &[(u32, u64)],
    written: Option<(u32, u64)>,
    c: &RemoteCommand,
) -> Result<(), Refusal> {
    let i = c.agent as usize;
    if !agents.contains(&i) || roster.get(i).is_none() {
        return Err(Refusal::UnknownAgent);
    }
    if roster[i] != (c.incarnation, c.token) {
        return Err(Refusal::WrongToken);
    }
    match written {
        Some((incarnation, seq)) if incarnation == c.incarnation && c.seq <= seq => {
            Err(Refusal::Duplicate)
        }
        _ => Ok(()),
    }
}

/// The board of one remote agent's current incarnation, as the uplink writes it.
struct AgentBoard {
    incarnation: u32,
    writer: CommandWriter,
    /// The newest `seq` written.
    seq: u64,
}

/// The hosts' commands in: written to the agents' boards, the plant's doorbell rung.
fn uplink(
    namespace: &Namespace,
    limits: Limits,
    shared: &Shared,
    commands: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
) -> Result<(), BridgeError> {
    let bus = Bus::open(namespace, names::BRIDGE_NODE, limits).map_err(BridgeError::ports)?;
    let bell: Doorbell = bus
        .doorbell(&bus.command_ready_service().map_err(BridgeError::ports)?)
        .map_err(BridgeError::ports)?;
    let mut boards: Vec<Option<AgentBoard>> = (0..limits.n).map(|_| None).collect();
    let mut roster: Vec<(u32, u64)> = vec![(0, 0); limits.n];
    let mut roster_version = u64::MAX;
    while !shared.stop.load(Ordering::Acquire) {
        let Ok(Some(sample)) = commands.recv_timeout(SLICE) else {
            continue;
        };
        let now = clock::monotonic_ns();
        let Some(host) = names::parse_host_key(sample.key_expr().as_str())
            .and_then(|(name, _)| shared.host_named(name))
        else {
            continue;
        };
        let h = &shared.hosts[host];
        if h.cut.load(Ordering::Acquire) {
            h.counters().lost += 1;
            continue;
        }
        let Some(message) = message::decode::<Commands>(&sample.payload().to_bytes()) else {
            h.counters().refuse(Refusal::UnknownAgent);
            continue;
        };
        if message.instance != h.adopted.load(Ordering::Acquire) {
            continue;
        }
        h.heard_ns.store(now, Ordering::Release);
        let version = shared.roster_version.load(Ordering::Acquire);
        if version != roster_version {
            roster_version = version;
            roster.clone_from(&shared.roster.lock().unwrap_or_else(|e| e.into_inner()));
        }
        let mut counters = h.counters();
        counters.received += 1;
        counters.answered(message.answers, message.answers_sent_ns, now);
        for c in &message.commands {
            let i = c.agent as usize;
            let written = boards
                .get(i)
                .and_then(Option::as_ref)
                .map(|b| (b.incarnation, b.seq));
            if let Err(why) = admit(&h.host.agents, &roster, written, c) {
                counters.refuse(why);
                continue;
            }
            let board = match &mut boards[i] {
                Some(b) if b.incarnation == c.incarnation => b,
                slot => {
                    let writer = bus
                        .command_board(i, c.incarnation)
                        .map_err(BridgeError::ports)
                        .and_then(|b| bus.command_writer(&b).map_err(BridgeError::ports));
                    match writer {
                        Ok(writer) => slot.insert(AgentBoard {
                            incarnation: c.incarnation,
                            writer,
                            seq: 0,
                        }),
                        // The plant is creating the board right now: this message is lost
                        // (counted), the next one tries again.
                        Err(_) => {
                            counters.lost += 1;
                            continue;
                        }
                    }
                }
            };
            board.seq = c.seq;
            board.writer.write(c.command());
            bell.ring_as(i).map_err(BridgeError::ports)?;
            shared.carried[i].store(u64::from(c.incarnation) + 1, Ordering::Release);
            counters.carried += 1;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(agent: u32, incarnation: u32, token: u64, seq: u64) -> RemoteCommand {
        RemoteCommand {
            incarnation,
            tick: 7,
            u: [0.5, 0.25],
            seq,
            agent,
            kind: wire::Command::VELOCITY,
            epoch: 0,
            pid: 99,
            token,
            controller_ns: 0,
        }
    }

    #[test]
    fn only_the_current_incarnation_of_the_host_s_agents_is_carried_once() {
        let agents = [3, 4, 5];
        let roster = [(0, 0), (0, 0), (0, 0), (0, 11), (2, 22), (0, 33)];
        assert_eq!(admit(&agents, &roster, None, &command(4, 2, 22, 1)), Ok(()));
        // Another host's agent, or none at all.
        assert_eq!(
            admit(&agents, &roster, None, &command(1, 0, 0, 1)),
            Err(Refusal::UnknownAgent)
        );
        assert_eq!(
            admit(&agents, &roster, None, &command(9, 0, 0, 1)),
            Err(Refusal::UnknownAgent)
        );
        // A stale incarnation (the one before a restart), or its token on a new board.
        assert_eq!(
            admit(&agents, &roster, None, &command(4, 1, 21, 5)),
            Err(Refusal::WrongToken)
        );
        assert_eq!(
            admit(&agents, &roster, None, &command(4, 2, 21, 5)),
            Err(Refusal::WrongToken)
        );
        // A message already written is not written twice; a newer one is.
        assert_eq!(
            admit(&agents, &roster, Some((2, 5)), &command(4, 2, 22, 5)),
            Err(Refusal::Duplicate)
        );
        assert_eq!(
            admit(&agents, &roster, Some((2, 5)), &command(4, 2, 22, 6)),
            Ok(())
        );
        // A new incarnation's board starts over.
        assert_eq!(
            admit(&agents, &roster, Some((1, 50)), &command(4, 2, 22, 1)),
            Ok(())
        );
    }
}
