//! `--live`: the recording's channels served over the Foxglove WebSocket protocol while the run
//! goes (or while a recording is replayed), by the Foxglove SDK's server.
//!
//! The messages are the recording's own bytes, encoded once by its writer thread: a client sees
//! what the file holds, as it happens. Nothing of this is on the tick's path. The writer hands
//! each message to a bounded queue ([`LIVE_QUEUE`]) without waiting; a thread of its own passes
//! them to the server, whose client tasks send them. A message that finds the queue full is
//! dropped and counted (`live.dropped`); so is every message a client's own queue
//! ([`CLIENT_BACKLOG`] messages) pushes out, as far as the SDK tells (it drops a slow client's
//! oldest messages without a count: see [`LiveReport::dropped`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use serde::Serialize;
use thiserror::Error;

use super::channels::{self, MESSAGE_ENCODING, SCHEMA_ENCODING};

/// Messages waiting between the writer and the server: a few seconds of a realtime run.
pub const LIVE_QUEUE: usize = 4096;
/// Messages the SDK holds per client before it drops that client's oldest.
pub const CLIENT_BACKLOG: usize = 4096;

/// Why the live view could not start.
#[derive(Debug, Error)]
pub enum LiveError {
    #[error(
        "--live {host}:{port}: cannot listen there ({reason}); is the port in use? Give \
         another port, or 0 for any free one"
    )]
    Bind {
        host: String,
        port: u16,
        reason: String,
    },
    #[error("--live: cannot start the live view's threads")]
    Runtime(#[source] std::io::Error),
    #[error("--live: the channel {topic}: {reason}")]
    Channel { topic: &'static str, reason: String },
}

/// What the report says of the live view (`live`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct LiveReport {
    /// Where it listened, `ADDR:PORT` (the port the system gave for `:0`).
    pub address: String,
    /// `ws://ADDR:PORT`, what the Foxglove app opens.
    pub url: String,
    /// Clients that connected over the run.
    pub clients: u64,
    /// Messages passed to the server while a client was subscribed to their channel.
    pub sent: u64,
    /// Messages lost on the way: the live queue was full because the server lagged. A client
    /// slower than its own backlog ([`CLIENT_BACKLOG`] messages) loses its oldest too, inside
    /// the SDK, which does not count them.
    pub dropped: u64,
}

#[derive(Default)]
struct Counts {
    clients: AtomicU64,
    subscriptions: AtomicU64,
    sent: AtomicU64,
    dropped: AtomicU64,
}

/// Counts the clients and their subscriptions as the server tells of them.
struct Listener(Arc<Counts>);

impl ServerListener for Listener {
    fn on_client_connect(&self) {
        self.0.clients.fetch_add(1, Ordering::Relaxed);
    }

    fn on_subscribe(&self, _client: Client, _channel: ChannelView) {
        self.0.subscriptions.fetch_add(1, Ordering::Relaxed);
    }

    fn on_unsubscribe(&self, _client: Client, _channel: ChannelView) {
        self.0.subscriptions.fetch_sub(1, Ordering::Relaxed);
    }
}

/// A message for the server: the channel's place in [`channels::ALL`], its log time, its bytes.
struct Outgoing {
    channel: usize,
    log_time_ns: u64,
    data: Vec<u8>,
}

/// The live view's server, listening.
pub struct LiveServer {
    address: String,
    /// Holds the channels and the server together: they keep only weak references to it.
    context: Arc<Context>,
    channels: Arc<[Arc<RawChannel>]>,
    counts: Arc<Counts>,
    tx: Option<Sender<Outgoing>>,
    publisher: Option<JoinHandle<()>>,
    server: Option<foxglove::WebSocketServerHandle>,
    /// Dropped last: the server's tasks run on it.
    runtime: Option<tokio::runtime::Runtime>,
}

/// The writer's side of the live view: cheap to clone, never waits.
#[derive(Clone)]
pub struct LiveFeed {
    channels: Arc<[Arc<RawChannel>]>,
    counts: Arc<Counts>,
    tx: Sender<Outgoing>,
}

impl LiveFeed {
    /// Hands message `data` of channel `channel` (its place in [`channels::ALL`]) to the
    /// server, unless no client is subscribed to that channel; dropped and counted when the
    /// queue is full.
    pub fn send(&self, channel: usize, log_time_ns: u64, data: &[u8]) {
        if !self.channels.get(channel).is_some_and(|c| c.has_sinks()) {
            return;
        }
        let message = Outgoing {
            channel,
            log_time_ns,
            data: data.to_vec(),
        };
        match self.tx.try_send(message) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.counts.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl LiveServer {
    /// Listens at `host:port` now (so that a port in use is told before anything starts) with
    /// every channel of a recording advertised.
    pub fn start(host: &str, port: u16) -> Result<Self, LiveError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("live")
            .on_thread_start(|| {
                // Without it the view only competes for the CPU.
                platform::process::low_priority_thread().ok();
            })
            .enable_all()
            .build()
            .map_err(LiveError::Runtime)?;
        let context = Context::new();
        let channels = channels::ALL
            .iter()
            .map(|c| {
                ChannelBuilder::new(c.topic)
                    .message_encoding(MESSAGE_ENCODING)
                    .schema(Schema::new(
                        c.schema,
                        SCHEMA_ENCODING,
                        c.schema_text.as_bytes(),
                    ))
                    .context(&context)
                    .build_raw()
                    .map_err(|e| LiveError::Channel {
                        topic: c.topic,
                        reason: e.to_string(),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let counts = Arc::new(Counts::default());
        let server = WebSocketServer::new()
            .name("formation")
            .bind(host, port)
            .context(&context)
            .tokio_runtime(runtime.handle())
            .message_backlog_size(CLIENT_BACKLOG)
            .listener(Arc::new(Listener(Arc::clone(&counts))));
        let server = runtime
            .block_on(server.start())
            .map_err(|e| LiveError::Bind {
                host: host.to_string(),
                port,
                reason: match e {
                    foxglove::FoxgloveError::Bind(io) => io.to_string(),
                    other => other.to_string(),
                },
            })?;
        let bound = server.port();
        let address = if host.contains(':') {
            format!("[{host}]:{bound}")
        } else {
            format!("{host}:{bound}")
        };
        let channels: Arc<[Arc<RawChannel>]> = channels.into();
        let (tx, rx) = bounded(LIVE_QUEUE);
        let publisher = {
            let channels = Arc::clone(&channels);
            let counts = Arc::clone(&counts);
            std::thread::Builder::new()
                .name("live".into())
                .spawn(move || publish(&channels, &counts, &rx))
                .map_err(LiveError::Runtime)?
        };
        Ok(Self {
            address,
            context,
            channels,
            counts,
            tx: Some(tx),
            publisher: Some(publisher),
            server: Some(server),
            runtime: Some(runtime),
        })
    }

    /// `ADDR:PORT`, as bound.
    pub fn address(&self) -> &str {
        &self.address
    }

    /// The URL to open in the Foxglove app.
    pub fn url(&self) -> String {
        format!("ws://{}", self.address)
    }

    /// The writer's side.
    pub fn feed(&self) -> LiveFeed {
        LiveFeed {
            channels: Arc::clone(&self.channels),
            counts: Arc::clone(&self.counts),
            tx: self
                .tx
                .clone()
                .expect("the feed exists until the server stops"),
        }
    }

    /// Whether some client is subscribed to some channel.
    pub fn subscribed(&self) -> bool {
        self.counts.subscriptions.load(Ordering::Relaxed) > 0
    }

    /// The channel of `topic`, by its place in [`channels::ALL`].
    pub fn channel_of(topic: &str) -> Option<usize> {
        channels::ALL.iter().position(|c| c.topic == topic)
    }

    /// The counts so far.
    pub fn report(&self) -> LiveReport {
        LiveReport {
            address: self.address.clone(),
            url: self.url(),
            clients: self.counts.clients.load(Ordering::Relaxed),
            sent: self.counts.sent.load(Ordering::Relaxed),
            dropped: self.counts.dropped.load(Ordering::Relaxed),
        }
    }

    /// Waits until what was handed over has gone to the server's clients' queues, or
    /// `within` has passed.
    pub fn drain(&self, within: Duration) {
        let until = Instant::now() + within;
        while self.tx.as_ref().is_some_and(|tx| !tx.is_empty()) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

fn publish(channels: &[Arc<RawChannel>], counts: &Counts, rx: &Receiver<Outgoing>) {
    // Without it the view only competes for the CPU.
    platform::process::low_priority_thread().ok();
    for m in rx.iter() {
        if let Some(channel) = channels.get(m.channel) {
            channel.log_with_meta(&m.data, PartialMetadata::with_log_time(m.log_time_ns));
            counts.sent.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The live view, listening before any process starts; a warning when others can reach it.
pub fn start_live(host: &str, port: u16) -> Result<LiveServer, LiveError> {
    let live = LiveServer::start(host, port)?;
    if !scenario::live::is_loopback(host) {
        eprintln!(
            "warning: --live {}: anyone who can reach this address can watch the run (its \
             positions, commands and events); serve it on 127.0.0.1 to keep it on this machine",
            live.address()
        );
    }
    eprintln!(
        "note: live view at {} (Foxglove: Open connection, Foxglove WebSocket)",
        live.url()
    );
    Ok(live)
}

impl Drop for LiveServer {
    /// Stops the server: its clients are disconnected; its threads end.
    fn drop(&mut self) {
        self.tx.take();
        let _ = &self.context;
        if let Some(publisher) = self.publisher.take() {
            publisher.join().ok();
        }
        if let Some(server) = self.server.take()
            && let Some(runtime) = &self.runtime
        {
            let shutdown = server.stop();
            // A client that does not close its end is not waited for long.
            runtime.block_on(async {
                tokio::time::timeout(Duration::from_secs(1), shutdown.wait())
                    .await
                    .ok();
            });
        }
        if let Some(runtime) = self.runtime.take() {
            runtime.shutdown_timeout(Duration::from_millis(500));
        }
    }
}
