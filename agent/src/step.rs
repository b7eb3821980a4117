//! The agent's loop: wait for a new state, answer it, repeat.
//!
//! [`Agent::answer`] is the per-tick step: it reads the agent's own and its neighbours'
//! positions (nothing else) from the loaned state sample, evaluates the local law and sends the
//! command. It allocates nothing.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use formation::{AgentLaw, Vector2};
use wire::services::{CommandWriter, STATE, StateSample, StateSubscriber};
use wire::{
    Bus, Command, Doorbell, Limits, Namespace, ReceiveError, Wait, WaitPolicy, Waiter, clock,
};

/// Until the first state arrives, a hello goes out this often.
const HELLO_EVERY: Duration = Duration::from_millis(20);

struct Agent {
    law: AgentLaw,
    pid: u32,
    token: u64,
    state: StateSubscriber,
    state_waiter: Waiter,
    commands: CommandWriter,
    /// Messages written so far (the next one's `seq` is one more).
    sent: u64,
    command_bell: Doorbell,
    /// `(epoch, tick)` of the last state answered.
    last: Option<(u32, u64)>,
    /// The newest plant epoch seen: states of older (dead) plants are not answered.
    epoch: u32,
    // Last: the node outlives its ports.
    _bus: Bus,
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
        &format!("agent-{}", law.id() + 1),
        Limits::for_n(n),
    )?;
    let state_service = bus.state_service()?;
    let commands = bus.command_writer(&bus.command_board(law.id(), incarnation)?)?;
    let mut agent = Agent {
        law,
        pid: std::process::id(),
        token,
        state: bus.state_subscriber(&state_service)?,
        state_waiter: bus.waiter(&bus.state_ready_service()?, wait)?,
        commands,
        sent: 0,
        command_bell: bus.doorbell(&bus.command_ready_service()?)?,
        last: None,
        epoch: 0,
        _bus: bus,
    };
    agent.run()
}

/// Position of agent `j` (0-based) in a state payload, if the payload has it.
fn position(p: &[f64], j: usize) -> Option<Vector2<f64>> {
    let xy = p.get(2 * j..2 * j + 2)?;
    Some(Vector2::new(xy[0], xy[1]))
}

impl Agent {
    fn run(&mut self) -> Result<()> {
        let mut connected = false;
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
            let state = &self.state;
            let last = self.last;
            let epoch = self.epoch;
            let outcome = self
                .state_waiter
                .wait_new(deadline, || newest_unanswered(state, last, epoch))?;
            match outcome {
                Wait::TimedOut => {}
                Wait::Stopped => return Ok(()),
                Wait::Ready(sample) => {
                    connected = true;
                    let header = *sample.user_header();
                    if header.is_final() {
                        return Ok(());
                    }
                    self.last = Some((header.epoch, header.tick));
                    self.epoch = header.epoch;
                    self.answer(&sample)?;
                }
            }
        }
    }

    /// The per-tick step: own and neighbours' positions -> local law -> command.
    fn answer(&mut self, sample: &StateSample) -> Result<()> {
        let header = sample.user_header();
        let p = sample.payload();
        let me = self.law.id();
        let Some(p_self) = position(p, me) else {
            bail!(
                "the state has {} numbers, too few for agent {}",
                p.len(),
                me + 1
            );
        };
        let mut neighbors = [Vector2::zeros(); 2];
        let count = self.law.neighbors().len().min(2);
        for (slot, &j) in neighbors.iter_mut().zip(self.law.neighbors()) {
            let Some(p_j) = position(p, j) else {
                bail!(
                    "the state has {} numbers, too few for neighbour {}",
                    p.len(),
                    j + 1
                );
            };
            *slot = p_j;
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
        cmd.sent_ns = clock::monotonic_ns();
        self.commands.write(cmd);
        self.command_bell.ring()?;
        Ok(())
    }
}

/// The newest queued state, if it is not the one answered last and not from a plant older
/// than `epoch` (a dead plant's last sample can still be queued after its successor's).
fn newest_unanswered(
    state: &StateSubscriber,
    last: Option<(u32, u64)>,
    epoch: u32,
) -> Result<Option<StateSample>, ReceiveError> {
    let mut newest: Option<StateSample> = None;
    while let Some(sample) = state.receive().map_err(|e| ReceiveError::new(STATE, e))? {
        if sample.user_header().epoch >= newest.as_ref().map_or(epoch, |s| s.user_header().epoch) {
            newest = Some(sample);
        }
    }
    Ok(newest.filter(|s| {
        let h = s.user_header();
        last != Some((h.epoch, h.tick))
    }))
}
