//! `threads`: the agents as threads of the bench's own process over crossbeam channels (no
//! process boundary). Each tick the plant sends every agent a shared handle to the state;
//! each agent answers on one channel that all agents share.
//!
//! The state buffer is reused: agents drop their handle before they answer, so once all
//! answers are in the plant holds the only handle again and writes the next state in place.

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, RecvTimeoutError, Sender, TrySendError};
use formation::Vector2;

use crate::pin;
use crate::protocol::{self, Command, Link, Run, RunError, Spec, Transport};
use wire::affinity::Role;

const NAME: &str = "threads";

enum ToAgent {
    Tick {
        k: u64,
        t: f64,
        state: Arc<[Vector2<f64>]>,
    },
    Quit,
}

struct Answer {
    k: u64,
    id: usize,
    u: Vector2<f64>,
}

/// The `threads` transport.
#[derive(Debug, Clone, Copy)]
pub struct Threads;

impl Transport for Threads {
    fn name(&self) -> &'static str {
        NAME
    }

    fn carries_law(&self) -> bool {
        true
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        let _pin = pin::ThreadPin::new(pin::cpu(spec, Role::Plant))
            .map_err(|e| RunError::failed(NAME, e))?;
        let (formation, initial) =
            protocol::workload(spec.n).map_err(|e| RunError::failed(NAME, e))?;
        let (answer_tx, answers) = channel::bounded::<Answer>(spec.n);
        let mut agents = Vec::with_capacity(spec.n);
        let mut threads = Vec::with_capacity(spec.n);
        for id in 0..spec.n {
            let (tx, rx) = channel::bounded::<ToAgent>(1);
            let law = formation.agent_law(id);
            let answer_tx = answer_tx.clone();
            let cpu = pin::cpu(spec, Role::agent(id, spec.n));
            let handle = std::thread::Builder::new()
                .name(format!("agent-{id}"))
                .spawn(move || {
                    // A thread starts with its creator's CPU set (the pinned plant's): set its own.
                    let own = cpu.map_or(Ok(()), wire::affinity::pin_to);
                    if own.is_ok() {
                        agent(law, rx, answer_tx);
                    }
                })
                .map_err(|e| RunError::io(NAME, "spawn agent thread", e))?;
            agents.push(tx);
            threads.push(handle);
        }
        let link = ThreadsLink {
            stamp: matches!(spec.mode, protocol::Mode::Realtime { .. }),
            agents,
            threads,
            answers,
            state: Arc::from(initial),
            received: 0,
        };
        protocol::drive(NAME, Box::new(link), spec, true)
    }
}

fn agent(law: formation::AgentLaw, rx: Receiver<ToAgent>, tx: Sender<Answer>) {
    let id = law.id();
    let mut nbr = [Vector2::zeros(); 2];
    let count = law.neighbors().len();
    while let Ok(ToAgent::Tick { k, t, state }) = rx.recv() {
        let (Some(&p_self), true) = (
            state.get(id),
            law.neighbors().iter().all(|&j| j < state.len()),
        ) else {
            return;
        };
        for (slot, &j) in nbr.iter_mut().zip(law.neighbors()) {
            *slot = state[j];
        }
        drop(state);
        let u = law.command(t, p_self, &nbr[..count]);
        if tx.send(Answer { k, id, u }).is_err() {
            return;
        }
    }
}

struct ThreadsLink {
    /// Realtime mode: stamp each command's arrival.
    stamp: bool,
    agents: Vec<Sender<ToAgent>>,
    threads: Vec<JoinHandle<()>>,
    answers: Receiver<Answer>,
    state: Arc<[Vector2<f64>]>,
    received: u64,
}

impl Link for ThreadsLink {
    fn publish(&mut self, k: u64, t: f64, p: &[Vector2<f64>]) -> Result<(), RunError> {
        match Arc::get_mut(&mut self.state) {
            Some(buf) => buf.copy_from_slice(p),
            // An agent still holds the old state (realtime, late agent): use a new buffer.
            None => self.state = Arc::from(p),
        }
        for tx in &self.agents {
            let tick = ToAgent::Tick {
                k,
                t,
                state: Arc::clone(&self.state),
            };
            // Full only in realtime mode, for an agent still busy with an older tick: it skips
            // this one.
            if let Err(TrySendError::Disconnected(_)) = tx.try_send(tick) {
                return Err(RunError::failed(
                    NAME,
                    anyhow::anyhow!("an agent thread is gone"),
                ));
            }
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
            match self.answers.recv_deadline(deadline) {
                Ok(a) => {
                    self.received += 1;
                    if let Some(c) = commands.get_mut(a.id) {
                        got += usize::from(c.offer(a.k, a.u, self.stamp, k));
                    }
                }
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(RunError::failed(
                        NAME,
                        anyhow::anyhow!("the agent threads are gone"),
                    ));
                }
            }
        }
        Ok(got)
    }

    fn pids(&self) -> Vec<u32> {
        Vec::new()
    }

    fn answers(&self) -> u64 {
        self.received
    }

    fn finish(self: Box<Self>) -> Result<(), RunError> {
        let ThreadsLink {
            agents,
            threads,
            answers,
            ..
        } = *self;
        // Agents blocked on answering see the closed channel; the others get Quit.
        drop(answers);
        let deadline = Instant::now() + Duration::from_secs(5);
        for tx in &agents {
            tx.send_deadline(ToAgent::Quit, deadline).ok();
        }
        let mut panicked = 0;
        for handle in threads {
            panicked += usize::from(handle.join().is_err());
        }
        if panicked > 0 {
            return Err(RunError::failed(
                NAME,
                anyhow::anyhow!("{panicked} agent threads panicked"),
            ));
        }
        Ok(())
    }
}
