//! `udp`: the plain-socket design people write by hand. Plant and agents are separate
//! processes with blocking UDP sockets on loopback; each tick the plant sends one datagram with
//! the whole state to every agent, and each agent answers with one datagram.
//!
//! State datagram: `tick: u64, t: f64, n x (x: f64, y: f64)`; command datagram:
//! `tick: u64, id: u64, ux: f64, uy: f64`; all little-endian. A datagram of one byte tells an
//! agent to exit.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use formation::Vector2;
use platform::Signal;
use wire::affinity::Role;

use crate::children::Children;
use crate::pin;
use crate::protocol::{self, Command, Link, Run, RunError, Spec, Transport};

const NAME: &str = "udp";
const COMMAND_LEN: usize = 32;
const HELLO: &[u8] = b"hello";
/// Largest UDP payload over IPv4.
const MAX_DATAGRAM: usize = 65_507;

/// Bytes of a state datagram for `n` agents.
pub fn state_len(n: usize) -> usize {
    16 + 16 * n
}

/// The `udp` transport.
#[derive(Debug, Clone, Copy)]
pub struct Udp;

impl Transport for Udp {
    fn name(&self) -> &'static str {
        NAME
    }

    fn carries_law(&self) -> bool {
        true
    }

    fn unavailable(&self, spec: &Spec) -> Option<String> {
        (state_len(spec.n) > MAX_DATAGRAM)
            .then(|| format!("the state of {} agents does not fit a datagram", spec.n))
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        let io = |what: &str| {
            let what = what.to_string();
            move |e| RunError::io(NAME, what, e)
        };
        let _pin = pin::ThreadPin::new(pin::cpu(spec, Role::Plant))
            .map_err(|e| RunError::failed(NAME, e))?;
        let socket = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).map_err(io("bind"))?;
        let port = socket.local_addr().map_err(io("local address"))?.port();
        socket
            .set_read_timeout(Some(Duration::from_millis(100)))
            .map_err(io("read timeout"))?;
        // All n answers of a tick must fit the receive buffer (about 1 KiB of kernel memory
        // each, whatever their size); the default holds about 200.
        platform::net::set_receive_buffer(&socket, (spec.n * 2048).max(1 << 18))
            .map_err(|e| RunError::failed(NAME, e))?;
        let mut kids = Children::new();
        let parent = std::process::id().to_string();
        for i in 0..spec.n {
            kids.spawn_on(
                &spec.agent_exe,
                [
                    "agent-udp".to_string(),
                    "--port".into(),
                    port.to_string(),
                    "--id".into(),
                    i.to_string(),
                    "--n".into(),
                    spec.n.to_string(),
                    "--parent".into(),
                    parent.clone(),
                ],
                pin::cpu(spec, Role::agent(i, spec.n)),
            )
            .map_err(|e| RunError::failed(NAME, e))?;
        }
        // Each agent says hello from its own socket; that is its address.
        let mut addrs: Vec<Option<SocketAddr>> = vec![None; spec.n];
        let mut buf = vec![0u8; MAX_DATAGRAM];
        let deadline = Instant::now() + Duration::from_secs(10) + spec.tick_timeout;
        while addrs.iter().any(Option::is_none) {
            if Instant::now() > deadline || kids.any_exited() {
                return Err(RunError::failed(
                    NAME,
                    anyhow::anyhow!("agents did not all say hello"),
                ));
            }
            match socket.recv_from(&mut buf) {
                Ok((len, from)) => {
                    if let Some(slot) = parse_hello(&buf[..len]).and_then(|id| addrs.get_mut(id)) {
                        *slot = Some(from);
                    }
                }
                Err(e) if is_timeout(&e) => {}
                Err(e) => return Err(RunError::io(NAME, "receive hello", e)),
            }
        }
        let link = UdpLink {
            stamp: matches!(spec.mode, protocol::Mode::Realtime { .. }),
            socket,
            agents: addrs.into_iter().flatten().collect(),
            kids: Some(kids),
            out: vec![0u8; state_len(spec.n)],
            buf,
            answers: 0,
            timeout: Some(Duration::from_millis(100)),
        };
        protocol::drive(NAME, Box::new(link), spec, true)
    }
}

fn parse_hello(datagram: &[u8]) -> Option<usize> {
    let rest = datagram.strip_prefix(HELLO)?;
    let id: [u8; 8] = rest.try_into().ok()?;
    usize::try_from(u64::from_le_bytes(id)).ok()
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

fn f64_at(b: &[u8], at: usize) -> Option<f64> {
    Some(f64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

struct UdpLink {
    /// Realtime mode: stamp each command's arrival.
    stamp: bool,
    socket: UdpSocket,
    agents: Vec<SocketAddr>,
    kids: Option<Children>,
    out: Vec<u8>,
    buf: Vec<u8>,
    answers: u64,
    /// The read timeout currently set on the socket.
    timeout: Option<Duration>,
}

impl Link for UdpLink {
    fn publish(&mut self, k: u64, t: f64, p: &[Vector2<f64>]) -> Result<(), RunError> {
        self.out[..8].copy_from_slice(&k.to_le_bytes());
        self.out[8..16].copy_from_slice(&t.to_le_bytes());
        for (chunk, p_i) in self.out[16..].chunks_exact_mut(16).zip(p) {
            chunk[..8].copy_from_slice(&p_i.x.to_le_bytes());
            chunk[8..].copy_from_slice(&p_i.y.to_le_bytes());
        }
        for addr in &self.agents {
            self.socket
                .send_to(&self.out, addr)
                .map_err(|e| RunError::io(NAME, "send state", e))?;
        }
        Ok(())
    }

    fn collect(
        &mut self,
        k: u64,
        commands: &mut [Command],
        deadline: Instant,
    ) -> Result<usize, RunError> {
        let mut got = commands.iter().filter(|c| c.tick == Some(k)).count();
        while got < commands.len() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            // Lockstep keeps one long timeout (no syscall per tick); realtime needs the
            // remaining time of the tick.
            let left = (deadline - now).max(Duration::from_micros(1));
            let want = if left < Duration::from_millis(100) {
                Some(left)
            } else {
                Some(Duration::from_millis(100))
            };
            if want != self.timeout {
                self.socket
                    .set_read_timeout(want)
                    .map_err(|e| RunError::io(NAME, "read timeout", e))?;
                self.timeout = want;
            }
            match self.socket.recv(&mut self.buf) {
                Ok(len) => {
                    let b = &self.buf[..len];
                    let (Some(tick), Some(id), Some(ux), Some(uy)) =
                        (u64_at(b, 0), u64_at(b, 8), f64_at(b, 16), f64_at(b, 24))
                    else {
                        continue;
                    };
                    let Some(c) = usize::try_from(id).ok().and_then(|i| commands.get_mut(i)) else {
                        continue;
                    };
                    self.answers += 1;
                    got += usize::from(c.offer(tick, Vector2::new(ux, uy), self.stamp, k));
                }
                Err(e) if is_timeout(&e) => {}
                Err(e) => return Err(RunError::io(NAME, "receive command", e)),
            }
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
        for addr in &self.agents {
            self.socket.send_to(&[0], addr).ok();
        }
        match self.kids.take() {
            Some(kids) => kids
                .wait_all(Duration::from_secs(5))
                .map_err(|e| RunError::failed(NAME, e)),
            None => Ok(()),
        }
    }
}

/// The agent's loop (the hidden `agent-udp` subcommand): answer every state datagram with
/// the command of the agent's law, until a one-byte datagram or the plant's exit.
pub fn agent(port: u16, id: usize, n: usize, parent: u32) -> anyhow::Result<()> {
    anyhow::ensure!(id < n, "agent id {id} out of range for n = {n}");
    platform::process::set_death_signal(parent, Signal::Kill).context("the plant is gone")?;
    let (formation, _) = protocol::workload(n)?;
    let law = formation.agent_law(id);
    let neighbors = law.neighbors().to_vec();
    let socket = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))?;
    let plant = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
    let mut hello = HELLO.to_vec();
    hello.extend_from_slice(&(id as u64).to_le_bytes());
    socket.send_to(&hello, plant)?;
    let mut buf = vec![0u8; MAX_DATAGRAM];
    let mut reply = [0u8; COMMAND_LEN];
    reply[8..16].copy_from_slice(&(id as u64).to_le_bytes());
    let mut nbr = [Vector2::zeros(); 2];
    let position = |b: &[u8], j: usize| -> Option<Vector2<f64>> {
        Some(Vector2::new(
            f64_at(b, 16 + 16 * j)?,
            f64_at(b, 24 + 16 * j)?,
        ))
    };
    loop {
        let len = socket.recv(&mut buf)?;
        let b = &buf[..len];
        if len <= 1 {
            return Ok(());
        }
        let (Some(k), Some(t), Some(p_self)) = (u64_at(b, 0), f64_at(b, 8), position(b, id)) else {
            anyhow::bail!("malformed state datagram of {len} bytes");
        };
        for (slot, &j) in nbr.iter_mut().zip(&neighbors) {
            *slot =
                position(b, j).ok_or_else(|| anyhow::anyhow!("state datagram lacks agent {j}"))?;
        }
        let u = law.command(t, p_self, &nbr[..neighbors.len()]);
        reply[..8].copy_from_slice(&k.to_le_bytes());
        reply[16..24].copy_from_slice(&u.x.to_le_bytes());
        reply[24..32].copy_from_slice(&u.y.to_le_bytes());
        socket.send_to(&reply, plant)?;
    }
}
