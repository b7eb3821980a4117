//! The messages between hosts, encoded with `postcard` (numbers as they are: an `f64`
//! arrives bit for bit).

use serde::{Deserialize, Serialize};
use wire::{Command, StateHeader};

/// Plant's host -> remote host, once per tick: the state entries its agents read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// This host's messages, from 1.
    pub seq: u64,
    /// When the bridge sent it, on the plant's host's clock (echoed back for the round trip).
    pub sent_ns: u64,
    pub tick: u64,
    pub t: f64,
    pub published_ns: u64,
    pub epoch: u32,
    pub flags: u32,
    pub n: u32,
    /// `(i, [x_i, y_i])`, 0-based: the host's agents' own and neighbours' positions.
    pub points: Vec<(u32, [f64; 2])>,
}

impl State {
    pub fn header(&self) -> StateHeader {
        StateHeader {
            tick: self.tick,
            t: self.t,
            published_ns: self.published_ns,
            epoch: self.epoch,
            flags: self.flags,
            n: self.n,
            reserved: 0,
        }
    }

    pub fn is_final(&self) -> bool {
        self.header().is_final()
    }
}

/// One agent's message as it crossed: the [`Command`] and the incarnation whose board it was
/// read from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RemoteCommand {
    pub incarnation: u32,
    pub tick: u64,
    pub u: [f64; 2],
    pub seq: u64,
    pub agent: u32,
    pub kind: u32,
    pub epoch: u32,
    pub pid: u32,
    pub token: u64,
    /// The time the agent's controller took ([`Command::controller_ns`]).
    pub controller_ns: u32,
}

impl RemoteCommand {
    pub fn new(incarnation: u32, c: &Command) -> Self {
        Self {
            incarnation,
            tick: c.tick,
            u: c.u,
            seq: c.seq,
            agent: c.agent,
            kind: c.kind,
            epoch: c.epoch,
            pid: c.pid,
            token: c.token,
            controller_ns: c.controller_ns,
        }
    }

    pub fn command(&self) -> Command {
        Command {
            tick: self.tick,
            u: self.u,
            seq: self.seq,
            agent: self.agent,
            kind: self.kind,
            epoch: self.epoch,
            pid: self.pid,
            token: self.token,
            // The sender's CPU is another host's: it says nothing of this one's.
            cpu: Command::CPU_UNKNOWN,
            controller_ns: self.controller_ns,
        }
    }
}

/// Remote host -> plant's host, once per tick (and while agents say hello): its agents'
/// messages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Commands {
    /// The `join` instance that sent it.
    pub instance: u64,
    /// The [`State::seq`] this answers, 0 for hellos between states.
    pub answers: u64,
    /// That state's [`State::sent_ns`].
    pub answers_sent_ns: u64,
    pub commands: Vec<RemoteCommand>,
}

/// Which signal a host sends one of its agents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AgentSignal {
    Kill,
    Stop,
}

/// What a `join` is given to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Setup {
    /// The scenario, as TOML (as every agent reads it on stdin).
    pub scenario: String,
    pub n: u32,
    /// The host's agents, 0-based.
    pub agents: Vec<u32>,
    /// `--poll-us` of the agents.
    pub poll_us: Option<u64>,
    /// How long the host waits for its agents' commands of a tick (the plant's agent
    /// timeout).
    pub agent_timeout_ms: u64,
}

/// Plant's host -> remote host: the run's orders. Each names the `join` instance it is for;
/// another instance of the same host ignores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Control {
    Setup {
        instance: u64,
        setup: Setup,
    },
    /// Start agent `agent` (0-based) as incarnation `incarnation` with secret `token`
    /// (replacing a process of an older incarnation).
    Start {
        instance: u64,
        agent: u32,
        incarnation: u32,
        token: u64,
    },
    Signal {
        instance: u64,
        agent: u32,
        incarnation: u32,
        signal: AgentSignal,
    },
    /// `--kill-host`: the `join` SIGKILLs itself, and its agents die with it.
    Die {
        instance: u64,
    },
    /// The run is over.
    End {
        instance: u64,
    },
}

impl Control {
    pub fn instance(&self) -> u64 {
        match self {
            Control::Setup { instance, .. }
            | Control::Start { instance, .. }
            | Control::Signal { instance, .. }
            | Control::Die { instance }
            | Control::End { instance } => *instance,
        }
    }
}

/// Remote host -> plant's host: what happened to its agents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Event {
    /// About every [`HEARTBEAT`](crate::HEARTBEAT); `set_up`: the run's setup arrived;
    /// `running`: `(agent, incarnation, pid)` of every agent process that runs (an exit whose
    /// [`Event::Exited`] a partition dropped shows here).
    Heartbeat {
        instance: u64,
        set_up: bool,
        running: Vec<(u32, u32, u32)>,
    },
    Started {
        instance: u64,
        agent: u32,
        incarnation: u32,
        pid: u32,
    },
    StartFailed {
        instance: u64,
        agent: u32,
        incarnation: u32,
        error: String,
    },
    /// The process ended; `wait_status` as `waitpid` gives it.
    Exited {
        instance: u64,
        agent: u32,
        incarnation: u32,
        pid: u32,
        wait_status: i32,
    },
}

impl Event {
    pub fn instance(&self) -> u64 {
        match self {
            Event::Heartbeat { instance, .. }
            | Event::Started { instance, .. }
            | Event::StartFailed { instance, .. }
            | Event::Exited { instance, .. } => *instance,
        }
    }
}

/// Encodes a message.
pub fn encode<T: Serialize>(message: &T) -> Vec<u8> {
    // Only a writer that fails can fail postcard's encoding into a Vec.
    postcard::to_stdvec(message).unwrap_or_default()
}

/// Decodes a message; `None` for bytes that are not one.
pub fn decode<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Option<T> {
    postcard::from_bytes(bytes).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_cross_bit_for_bit() {
        let state = State {
            seq: 3,
            sent_ns: 9,
            tick: 7,
            t: 0.1 + 0.2,
            published_ns: 5,
            epoch: 1,
            flags: 0,
            n: 6,
            points: vec![(3, [f64::MIN_POSITIVE, -1.0 / 3.0]), (4, [1e300, f64::NAN])],
        };
        let back: State = decode(&encode(&state)).unwrap();
        assert_eq!(back.t.to_bits(), state.t.to_bits());
        for (a, b) in back.points.iter().zip(&state.points) {
            assert_eq!(a.0, b.0);
            assert_eq!(a.1[0].to_bits(), b.1[0].to_bits());
            assert_eq!(a.1[1].to_bits(), b.1[1].to_bits());
        }
        assert_eq!(decode::<State>(&[1, 2]), None);
    }

    #[test]
    fn a_command_crosses_whole_but_for_its_cpu() {
        let c = Command {
            tick: 4,
            u: [0.5, -0.25],
            seq: 8,
            agent: 3,
            kind: Command::VELOCITY,
            epoch: 2,
            pid: 77,
            token: u64::MAX,
            cpu: Command::cpu_word(Some(1)),
            controller_ns: 1234,
        };
        let r = RemoteCommand::new(5, &c);
        let back: RemoteCommand = decode(&encode(&r)).unwrap();
        // All but the sender's CPU, which is another host's.
        let sent_here = Command {
            cpu: Command::CPU_UNKNOWN,
            ..c
        };
        assert_eq!((back.incarnation, back.command()), (5, sent_here));
    }
}
