//! `zenoh`: plant and agents talking Zenoh directly, one key per agent: what a user of dora or
//! rmw_zenoh would build. Every process is a Zenoh peer with the session of the runtime's
//! bridge ([`bridge::config::open`]: TCP on loopback, multicast scouting off); the plant
//! listens on a free port, each agent connects.
//!
//! Each tick the plant puts the whole state on `<run>/state`; agent `i` answers on its own key
//! `<run>/command/<i>`; the plant waits for all `n` answers. Publishers block rather than drop
//! and are express, as the bridge's are.
//!
//! State payload: `tick: u64, t: f64, n x (x: f64, y: f64)`; command payload:
//! `tick: u64, ux: f64, uy: f64`; all little-endian. An agent's first put on its key is a
//! hello of one byte (it is subscribed then); a state of one byte tells every agent to exit.

use std::net::{Ipv4Addr, TcpListener};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use bridge::config::Side;
use formation::Vector2;
use platform::Signal;
use wire::affinity::Role;
use zenoh::Wait as _;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use crate::children::Children;
use crate::pin;
use crate::protocol::{self, Command, Link, Run, RunError, Spec, Transport};

const NAME: &str = "zenoh";
const HELLO: &[u8] = &[1];
const STOP: &[u8] = &[0];

/// A free TCP port on loopback (the kernel's pick; free again once the probe is closed).
pub fn free_port() -> std::io::Result<u16> {
    Ok(TcpListener::bind((Ipv4Addr::LOCALHOST, 0))?
        .local_addr()?
        .port())
}

/// The key prefix of one run: unique per bench process and run.
fn run_prefix() -> String {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    format!(
        "bench/{}/{}",
        std::process::id(),
        SEQ.fetch_add(1, Ordering::Relaxed)
    )
}

fn state_key(prefix: &str) -> String {
    format!("{prefix}/state")
}

fn command_key(prefix: &str, id: &str) -> String {
    format!("{prefix}/command/{id}")
}

/// The `zenoh` transport.
#[derive(Debug, Clone, Copy)]
pub struct Zenoh;

fn failed(e: impl std::fmt::Display) -> RunError {
    RunError::failed(NAME, anyhow::anyhow!("{e}"))
}

impl Transport for Zenoh {
    fn name(&self) -> &'static str {
        NAME
    }

    fn carries_law(&self) -> bool {
        true
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        let _pin = pin::ThreadPin::new(pin::cpu(spec, Role::Plant)).map_err(failed)?;
        let port = free_port().map_err(|e| RunError::io(NAME, "find a free port", e))?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let prefix = run_prefix();
        let session =
            bridge::config::open(Side::Listen, &endpoint, Default::default()).map_err(failed)?;
        let commands = session
            .declare_subscriber(command_key(&prefix, "*"))
            .wait()
            .map_err(failed)?;
        let state = session
            .declare_publisher(state_key(&prefix))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(failed)?;
        let mut kids = Children::new();
        let parent = std::process::id().to_string();
        for i in 0..spec.n {
            kids.spawn_on(
                &spec.agent_exe,
                [
                    "agent-zenoh".to_string(),
                    "--connect".into(),
                    endpoint.clone(),
                    "--prefix".into(),
                    prefix.clone(),
                    "--id".into(),
                    i.to_string(),
                    "--n".into(),
                    spec.n.to_string(),
                    "--parent".into(),
                    parent.clone(),
                ],
                pin::cpu(spec, Role::agent(i, spec.n)),
            )
            .map_err(failed)?;
        }
        // Each agent says hello once it is subscribed to the state.
        let mut hello = vec![false; spec.n];
        let deadline = Instant::now() + Duration::from_secs(20) + spec.tick_timeout;
        while hello.iter().any(|h| !h) {
            if Instant::now() > deadline || kids.any_exited() {
                return Err(failed("agents did not all say hello"));
            }
            if let Ok(Some(sample)) = commands.recv_timeout(Duration::from_millis(100))
                && let Some(slot) = agent_of(&sample).and_then(|i| hello.get_mut(i))
            {
                *slot = true;
            }
        }
        let link = ZenohLink {
            stamp: matches!(spec.mode, protocol::Mode::Realtime { .. }),
            state,
            commands,
            kids: Some(kids),
            out: vec![0u8; 16 + 16 * spec.n],
            answers: 0,
            _session: session,
        };
        protocol::drive(NAME, Box::new(link), spec, true)
    }
}

/// The agent a sample on a command key comes from.
fn agent_of(sample: &Sample) -> Option<usize> {
    sample.key_expr().as_str().rsplit('/').next()?.parse().ok()
}

fn f64_at(b: &[u8], at: usize) -> Option<f64> {
    Some(f64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

struct ZenohLink {
    /// Realtime mode: stamp each command's arrival.
    stamp: bool,
    state: Publisher<'static>,
    commands: Subscriber<FifoChannelHandler<Sample>>,
    kids: Option<Children>,
    out: Vec<u8>,
    answers: u64,
    /// Dropped last: the publisher and subscriber belong to it.
    _session: zenoh::Session,
}

impl Link for ZenohLink {
    fn publish(&mut self, k: u64, t: f64, p: &[Vector2<f64>]) -> Result<(), RunError> {
        self.out[..8].copy_from_slice(&k.to_le_bytes());
        self.out[8..16].copy_from_slice(&t.to_le_bytes());
        for (chunk, p_i) in self.out[16..].chunks_exact_mut(16).zip(p) {
            chunk[..8].copy_from_slice(&p_i.x.to_le_bytes());
            chunk[8..].copy_from_slice(&p_i.y.to_le_bytes());
        }
        self.state.put(self.out.clone()).wait().map_err(failed)
    }

    fn collect(
        &mut self,
        k: u64,
        commands: &mut [Command],
        deadline: Instant,
    ) -> Result<usize, RunError> {
        let mut got = commands.iter().filter(|c| c.tick == Some(k)).count();
        while got < commands.len() {
            let sample = match self.commands.recv_deadline(deadline) {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => return Err(failed(format!("the subscriber is closed: {e}"))),
            };
            let b = sample.payload().to_bytes();
            let (Some(tick), Some(ux), Some(uy)) = (u64_at(&b, 0), f64_at(&b, 8), f64_at(&b, 16))
            else {
                continue;
            };
            let Some(c) = agent_of(&sample).and_then(|i| commands.get_mut(i)) else {
                continue;
            };
            self.answers += 1;
            got += usize::from(c.offer(tick, Vector2::new(ux, uy), self.stamp, k));
        }
        Ok(got)
    }

    fn pids(&self) -> Vec<u32> {
        self.kids.as_ref().map(Children::pids).unwrap_or_default()
    }

    fn answers(&self) -> u64 {
        self.answers
    }

    fn finish(mut self: Box<Self>) -> Result<(), RunError> {
        self.state.put(STOP).wait().ok();
        match self.kids.take() {
            Some(kids) => kids.wait_all(Duration::from_secs(5)).map_err(failed),
            None => Ok(()),
        }
    }
}

/// What the hidden `agent-zenoh` subcommand is given.
#[derive(Debug, Clone)]
pub struct AgentArgs<'a> {
    pub connect: &'a str,
    pub prefix: &'a str,
    pub id: usize,
    pub n: usize,
    pub parent: u32,
}

/// The agent's loop (the hidden `agent-zenoh` subcommand): answer every state on its own key
/// with the command of the agent's law, until a one-byte state or the plant's exit.
pub fn agent(a: &AgentArgs) -> anyhow::Result<()> {
    let AgentArgs { id, n, .. } = *a;
    anyhow::ensure!(id < n, "agent id {id} out of range for n = {n}");
    platform::process::set_death_signal(a.parent, Signal::Kill).context("the plant is gone")?;
    let (formation, _) = protocol::workload(n)?;
    let law = formation.agent_law(id);
    let neighbors = law.neighbors().to_vec();
    let session = bridge::config::open(Side::Connect, a.connect, Default::default())?;
    let z = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let states = session
        .declare_subscriber(state_key(a.prefix))
        .wait()
        .map_err(z)?;
    let reply_to = session
        .declare_publisher(command_key(a.prefix, &id.to_string()))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(z)?;
    // Said until the first state comes: a put before the link is up goes nowhere.
    reply_to.put(HELLO).wait().map_err(z)?;
    let mut reply = [0u8; 24];
    let mut nbr = [Vector2::zeros(); 2];
    let mut greeted = false;
    let position = |b: &[u8], j: usize| -> Option<Vector2<f64>> {
        Some(Vector2::new(
            f64_at(b, 16 + 16 * j)?,
            f64_at(b, 24 + 16 * j)?,
        ))
    };
    loop {
        let sample = match states.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(sample)) => sample,
            Ok(None) if !greeted => {
                reply_to.put(HELLO).wait().map_err(z)?;
                continue;
            }
            Ok(None) => continue,
            Err(e) => anyhow::bail!("the state subscriber is closed: {e}"),
        };
        greeted = true;
        let b = sample.payload().to_bytes();
        if b.len() <= 1 {
            return Ok(());
        }
        let (Some(k), Some(t), Some(p_self)) = (u64_at(&b, 0), f64_at(&b, 8), position(&b, id))
        else {
            anyhow::bail!("malformed state of {} bytes", b.len());
        };
        for (slot, &j) in nbr.iter_mut().zip(&neighbors) {
            *slot = position(&b, j).ok_or_else(|| anyhow::anyhow!("the state lacks agent {j}"))?;
        }
        let u = law.command(t, p_self, &nbr[..neighbors.len()]);
        reply[..8].copy_from_slice(&k.to_le_bytes());
        reply[8..16].copy_from_slice(&u.x.to_le_bytes());
        reply[16..24].copy_from_slice(&u.y.to_le_bytes());
        reply_to.put(reply.to_vec()).wait().map_err(z)?;
    }
}
