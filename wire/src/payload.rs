//! The payload types on the wire. All are `#[repr(C)]`, plain old data, with a stable
//! `#[type_name]` so that separately built binaries agree on them.
//!
//! Fields that another process writes are never trusted: enumerations travel as `u32` with
//! accessor methods that return `None` for unknown values, and labels are checked against `n`
//! by the reader.

use iceoryx2::prelude::ZeroCopySend;

/// The user header of a state sample. The payload is a `[f64]` slice of `2n` numbers:
/// `x_1, y_1, x_2, y_2, ...` (agent `i`, 0-based, at `2i` and `2i + 1`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.StateHeader")]
pub struct StateHeader {
    /// The tick `k` of these positions.
    pub tick: u64,
    /// `t = k * dt`, computed by the plant; agents evaluate their law at this time.
    pub t: f64,
    /// [`crate::clock::monotonic_ns`] when the plant published the sample.
    pub published_ns: u64,
    /// The plant's incarnation; a restarted plant publishes with a higher one.
    pub epoch: u32,
    /// [`StateHeader::FINAL`], [`StateHeader::STOPPED`].
    pub flags: u32,
    /// Number of agents.
    pub n: u32,
    pub reserved: u32,
}

impl StateHeader {
    /// The last state of the run: agents exit when they see it, without answering.
    pub const FINAL: u32 = 1;
    /// Set with [`StateHeader::FINAL`] when the run was stopped before its last tick.
    pub const STOPPED: u32 = 2;

    pub fn is_final(&self) -> bool {
        self.flags & Self::FINAL != 0
    }
    pub fn is_stopped(&self) -> bool {
        self.flags & Self::STOPPED != 0
    }
}

/// One agent's position on a state board (see [`crate::names::state_board_name`]), stamped
/// with the tick and epoch it belongs to, so that a reader can tell a tick's positions from
/// the next one's that the plant is writing.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.StatePoint")]
pub struct StatePoint {
    pub tick: u64,
    pub epoch: u32,
    pub reserved: u32,
    /// `[x_i, y_i]`.
    pub p: [f64; 2],
}

/// The current plant epoch, on the epoch board (see [`crate::names::PLANT_EPOCH`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.PlantEpoch")]
pub struct PlantEpoch {
    pub epoch: u32,
    pub reserved: u32,
}

/// What a [`Command`] carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind {
    /// The velocity command answering state `tick`.
    Velocity,
    /// "I am connected and waiting for the state" (sent until the first state arrives).
    Hello,
}

/// An agent's message to the plant, written to the agent's command board (see
/// [`crate::names::command_board_name`]): the board holds the newest message only, and
/// `seq` tells a new message from one already read.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.Command")]
pub struct Command {
    /// The tick of the state this command answers.
    pub tick: u64,
    /// The velocity `u_i`.
    pub u: [f64; 2],
    /// The message's number in its incarnation, from 1 (0: the board was never written).
    pub seq: u64,
    /// The sender, 0-based.
    pub agent: u32,
    /// [`Command::VELOCITY`] or [`Command::HELLO`].
    pub kind: u32,
    /// The plant epoch of the state this command answers.
    pub epoch: u32,
    /// The sender's process id.
    pub pid: u32,
    /// The secret of the sender's incarnation, given to it by the supervisor (see
    /// [`RosterEntry::token`]); 0 when it was started without one.
    pub token: u64,
    /// 1 + the CPU the sender wrote the message on; [`Command::CPU_UNKNOWN`] when not known
    /// (a message that crossed from another host). The plant keeps its core while the agents
    /// still to answer run on other CPUs.
    pub cpu: u32,
    /// Nanoseconds the agent's controller took to compute `u` (saturated; 0 in a hello).
    pub controller_ns: u32,
}

impl Command {
    pub const VELOCITY: u32 = 0;
    pub const HELLO: u32 = 1;
    /// The [`Command::cpu`] of a message whose CPU is not known.
    pub const CPU_UNKNOWN: u32 = 0;

    /// The [`Command::cpu`] of a message written on `cpu` (`None`: not known).
    pub fn cpu_word(cpu: Option<usize>) -> u32 {
        cpu.and_then(|c| u32::try_from(c).ok())
            .and_then(|c| c.checked_add(1))
            .unwrap_or(Self::CPU_UNKNOWN)
    }

    /// The [`Command::controller_ns`] of a controller that took `spent`.
    pub fn controller_ns_of(spent: std::time::Duration) -> u32 {
        u32::try_from(spent.as_nanos()).unwrap_or(u32::MAX)
    }

    /// The kind, or `None` for a value this build does not know.
    pub fn kind(&self) -> Option<CommandKind> {
        match self.kind {
            Self::VELOCITY => Some(CommandKind::Velocity),
            Self::HELLO => Some(CommandKind::Hello),
            _ => None,
        }
    }
}

/// The user header of one telemetry record, published by the plant once per tick.
/// The payload is a `[AgentTelemetry]` slice of `n` entries.
///
/// Counters ending in `_total` are cumulative since the plant started, so a reader that misses
/// records still gets them right from the latest one.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.TelemetryHeader")]
pub struct TelemetryHeader {
    /// The tick this record describes (the state of tick `tick` and the commands answering it).
    pub tick: u64,
    /// When the state of `tick` was published ([`crate::clock::monotonic_ns`]).
    pub published_ns: u64,
    /// When this record was sent: the end of the tick ([`crate::clock::monotonic_ns`]).
    pub sent_ns: u64,
    /// State published -> last command of the tick in, or [`TelemetryHeader::NONE`] when some
    /// command never came in time.
    pub cycle_ns: u64,
    /// Time since the previous tick's state was published, or [`TelemetryHeader::NONE`] for the
    /// first tick.
    pub period_ns: u64,
    /// Realtime: how late the state was published against its schedule; lockstep: 0.
    pub late_ns: u64,
    /// Ticks in which at least one agent's command was missing, stale or rejected (its `u` = 0).
    pub degraded_ticks_total: u64,
    /// Realtime: ticks whose commands were not all in before the next tick.
    pub deadline_misses_total: u64,
    /// Messages refused, all causes (the sum of [`TelemetryHeader::rejected_by_cause`]).
    pub rejected_total: u64,
    /// Messages refused, per [`RejectCause`] (indexed by `cause as usize`).
    pub rejected_by_cause: [u64; RejectCause::COUNT],
    /// Realtime: per-agent uses of a command older than `max_command_age_ms`, or of none.
    pub stale_total: u64,
    /// The plant's incarnation.
    pub epoch: u32,
    /// [`TelemetryHeader::FINAL`], [`TelemetryHeader::DEGRADED`], [`TelemetryHeader::STARTUP`].
    pub flags: u32,
    /// Agents whose command for this tick was used.
    pub answered: u32,
    /// Agents that said hello to this plant.
    pub connected: u32,
}

impl TelemetryHeader {
    /// No value (a duration that was not measured).
    pub const NONE: u64 = u64::MAX;
    /// The last record of the run.
    pub const FINAL: u32 = 1;
    /// Some agent's `u` was 0 in this tick (no command, a rejected one, or the agent was down).
    pub const DEGRADED: u32 = 2;
    /// Not a tick: the plant is waiting for its agents before tick `tick`; the per-agent
    /// entries say which are connected. Sent every few milliseconds until the first tick.
    pub const STARTUP: u32 = 4;

    pub fn is_final(&self) -> bool {
        self.flags & Self::FINAL != 0
    }
    pub fn is_degraded(&self) -> bool {
        self.flags & Self::DEGRADED != 0
    }
    pub fn is_startup(&self) -> bool {
        self.flags & Self::STARTUP != 0
    }
}

/// Why the plant refused a message. Every refused message counts once, under the first cause
/// that applies, in this order of checks.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RejectCause {
    /// The agent label is outside `0..n`, or the kind is unknown.
    UnknownAgent = 0,
    /// The token is not the one the roster gives the agent's current incarnation, or the roster
    /// says the agent is down (a process the supervisor did not start, or a dead incarnation).
    WrongToken = 1,
    /// The right token from another publisher than the one registered for this incarnation.
    WrongPublisher = 2,
    /// An answer to another plant incarnation.
    WrongEpoch = 3,
    /// Lockstep: not the tick being collected; realtime: a tick not yet published, or older
    /// than the agent's newest command.
    WrongTick = 4,
    /// A second command of the same agent for the same tick.
    Duplicate = 5,
    /// A velocity that is NaN or infinite.
    NonFinite = 6,
    /// `|u| > max_speed`.
    TooFast = 7,
}

impl RejectCause {
    pub const COUNT: usize = 8;
    pub const ALL: [RejectCause; Self::COUNT] = [
        RejectCause::UnknownAgent,
        RejectCause::WrongToken,
        RejectCause::WrongPublisher,
        RejectCause::WrongEpoch,
        RejectCause::WrongTick,
        RejectCause::Duplicate,
        RejectCause::NonFinite,
        RejectCause::TooFast,
    ];

    /// The cause's name in reports (`snake_case`).
    pub fn name(self) -> &'static str {
        match self {
            RejectCause::UnknownAgent => "unknown_agent",
            RejectCause::WrongToken => "wrong_token",
            RejectCause::WrongPublisher => "wrong_publisher",
            RejectCause::WrongEpoch => "wrong_epoch",
            RejectCause::WrongTick => "wrong_tick",
            RejectCause::Duplicate => "duplicate",
            RejectCause::NonFinite => "non_finite",
            RejectCause::TooFast => "too_fast",
        }
    }
}

/// The user header of a trajectory record: every K-th tick (and the final state) for the
/// supervisor's trajectory log. The payload is a `[f64]` slice of `4n` numbers: the positions
/// `p(t_k)` as in the state (`2n`), then the commands `u(t_k)` the plant used for the step
/// from them (`2n`, 0 for an agent without one; NaN in the final record, which has no step).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.RecordHeader")]
pub struct RecordHeader {
    pub tick: u64,
    pub t: f64,
    /// When the state of `tick` was published ([`crate::clock::monotonic_ns`]); for a keyframe
    /// or the final state, when the record was sent.
    pub published_ns: u64,
    /// As in [`TelemetryHeader::cycle_ns`].
    pub cycle_ns: u64,
    /// As in [`TelemetryHeader::period_ns`].
    pub period_ns: u64,
    /// [`RecordHeader::FINAL`], [`RecordHeader::KEYFRAME`].
    pub flags: u32,
    pub n: u32,
    /// The publishing plant's incarnation.
    pub epoch: u32,
    pub reserved: u32,
}

impl RecordHeader {
    /// The final state: no commands follow the positions.
    pub const FINAL: u32 = 1;
    /// The positions a plant starts from, before its first tick (sent with `--record-steps`
    /// only): no commands follow them, and the tick may be repeated by a regular record.
    pub const KEYFRAME: u32 = 2;

    pub fn is_final(&self) -> bool {
        self.flags & Self::FINAL != 0
    }
    pub fn is_keyframe(&self) -> bool {
        self.flags & Self::KEYFRAME != 0
    }
}

/// The user header of a step record: what the plant integrated in one tick, sent every tick
/// with `--record-steps`, before the step, so that a plant killed after it has told what it
/// did. The payload is a `[StepEntry]` slice of `n` entries.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.StepHeader")]
pub struct StepHeader {
    pub tick: u64,
    /// When the state of `tick` was published ([`crate::clock::monotonic_ns`]).
    pub published_ns: u64,
    /// As in [`TelemetryHeader::cycle_ns`].
    pub cycle_ns: u64,
    /// As in [`TelemetryHeader::period_ns`].
    pub period_ns: u64,
    /// As in [`TelemetryHeader::late_ns`].
    pub late_ns: u64,
    /// The plant's incarnation.
    pub epoch: u32,
    pub n: u32,
}

/// One agent's part of a step record.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.StepEntry")]
pub struct StepEntry {
    /// The `u_i` the plant integrated, exactly (0 when held).
    pub u: [f64; 2],
    /// The tick of the state the used command answered, or [`StepEntry::NO_TICK`] when held.
    pub answered_tick: u64,
    /// As in [`AgentTelemetry::latency_ns`].
    pub latency_ns: u32,
    /// As in [`AgentTelemetry::status`].
    pub status: u32,
    /// As in [`AgentTelemetry::incarnation`].
    pub incarnation: u32,
    pub reserved: u32,
}

impl StepEntry {
    pub const NO_TICK: u64 = u64::MAX;
}

/// One agent's part of a telemetry record.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.AgentTelemetry")]
pub struct AgentTelemetry {
    /// State published -> this agent's command for the tick read by the plant (in the plant's
    /// first turn after the agent rang), in ns (saturated), or [`AgentTelemetry::NONE`] if it
    /// did not come in time.
    pub latency_ns: u32,
    /// Velocity commands of this agent the plant has accepted so far.
    pub commands_total: u32,
    /// What the plant did with this agent in this tick: [`AgentTelemetry::USED`] or one of the
    /// `HELD_*` values (its `u` was 0).
    pub status: u32,
    /// The roster incarnation the plant has registered for this agent (its hello or first
    /// command came in with that incarnation's token), or [`AgentTelemetry::NONE`].
    pub incarnation: u32,
    /// Nanoseconds the agent's controller took for the command used in this tick (as the
    /// agent measured it, [`Command::controller_ns`]), or [`AgentTelemetry::NONE`] when none
    /// was used.
    pub controller_ns: u32,
}

impl AgentTelemetry {
    pub const NONE: u32 = u32::MAX;
    /// The agent's command for this tick was used.
    pub const USED: u32 = 0;
    /// Held still: the roster says the agent is down.
    pub const HELD_DOWN: u32 = 1;
    /// Held still: lockstep, no command came within `agent_timeout_ms`; realtime, no command
    /// younger than `max_command_age_ms`.
    pub const HELD_MISSING: u32 = 2;
    /// Held still: its command for this tick was rejected (non-finite, too fast).
    pub const HELD_REJECTED: u32 = 3;
    /// Held still: the roster says a new incarnation was started, and it has not connected.
    pub const HELD_CONNECTING: u32 = 4;

    /// True if the agent's `u` was 0 in this tick because it had no usable command.
    pub fn held(&self) -> bool {
        self.status != Self::USED
    }

    /// A latency in ns, saturated below [`AgentTelemetry::NONE`].
    pub fn latency_from_ns(ns: u64) -> u32 {
        u32::try_from(ns)
            .unwrap_or(Self::NONE - 1)
            .min(Self::NONE - 1)
    }
}

/// The user header of a roster sample, published by the supervisor whenever something changes.
/// The payload is a `[RosterEntry]` slice of `n` entries. The plant obeys the newest one.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("formation.RosterHeader")]
pub struct RosterHeader {
    /// Grows by one with every roster the supervisor publishes.
    pub version: u64,
    /// Lockstep: the plant stops after publishing the state of this tick and waits until a
    /// roster with another `pause_at` comes (the supervisor injects the faults of that tick
    /// meanwhile). [`RosterHeader::NO_PAUSE`] for none.
    pub pause_at: u64,
    pub n: u32,
    pub reserved: u32,
}

impl RosterHeader {
    pub const NO_PAUSE: u64 = u64::MAX;
}

/// What the supervisor says of one agent.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("formation.RosterEntry")]
pub struct RosterEntry {
    /// The secret of the current incarnation; the plant accepts only messages that carry it.
    pub token: u64,
    /// Process id of the current incarnation (0 while none runs).
    pub pid: u32,
    /// 0 for the first process of the agent, +1 per restart.
    pub incarnation: u32,
    /// [`RosterEntry::DOWN`], [`RosterEntry::STARTING`] or [`RosterEntry::UP`].
    pub status: u32,
    /// [`RosterEntry::AWAITED`] or 0.
    pub flags: u32,
}

impl RosterEntry {
    /// No process: the plant holds the agent still and does not wait for it.
    pub const DOWN: u32 = 0;
    /// A new incarnation was started: the plant waits for it once it has said hello.
    pub const STARTING: u32 = 1;
    /// Running: the plant waits for its command every lockstep tick.
    pub const UP: u32 = 2;
    /// Flag of a `STARTING` entry: in lockstep the plant waits for this incarnation's answer
    /// from the tick it reads the entry at, before it has said hello (the replacement of an
    /// injected fault, whose outage ends there).
    pub const AWAITED: u32 = 1;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_s_cpu_word_is_one_more_than_the_cpu_and_zero_when_unknown() {
        assert_eq!(Command::cpu_word(Some(0)), 1);
        assert_eq!(Command::cpu_word(Some(5)), 6);
        assert_eq!(Command::cpu_word(None), Command::CPU_UNKNOWN);
        assert_eq!(
            Command::cpu_word(Some(u32::MAX as usize)),
            Command::CPU_UNKNOWN
        );
        assert_eq!(Command::default().cpu, Command::CPU_UNKNOWN);
    }

    #[test]
    fn type_names_are_stable() {
        use iceoryx2::service::static_config::message_type_details::{TypeDetail, TypeVariant};
        // The name iceoryx2 gives the type in a service's configuration.
        fn name<T: ZeroCopySend>() -> String {
            TypeDetail::new::<T>(TypeVariant::FixedSize)
                .type_name()
                .to_string()
        }
        assert_eq!(name::<StateHeader>(), "formation.StateHeader");
        assert_eq!(name::<Command>(), "formation.Command");
        assert_eq!(name::<TelemetryHeader>(), "formation.TelemetryHeader");
        assert_eq!(name::<AgentTelemetry>(), "formation.AgentTelemetry");
        assert_eq!(name::<RecordHeader>(), "formation.RecordHeader");
        assert_eq!(name::<StepHeader>(), "formation.StepHeader");
        assert_eq!(name::<StepEntry>(), "formation.StepEntry");
        assert_eq!(name::<RosterHeader>(), "formation.RosterHeader");
        assert_eq!(name::<RosterEntry>(), "formation.RosterEntry");
    }

    #[test]
    fn unknown_command_kind_is_none() {
        let c = Command {
            kind: 7,
            ..Command::default()
        };
        assert_eq!(c.kind(), None);
        assert_eq!(
            Command {
                kind: Command::HELLO,
                ..c
            }
            .kind(),
            Some(CommandKind::Hello)
        );
    }

    #[test]
    fn reject_causes_are_indexed_in_order() {
        for (i, c) in RejectCause::ALL.iter().enumerate() {
            assert_eq!(*c as usize, i);
        }
        assert_eq!(RejectCause::ALL.len(), RejectCause::COUNT);
    }

    #[test]
    fn latency_saturates() {
        assert_eq!(AgentTelemetry::latency_from_ns(5), 5);
        assert_eq!(
            AgentTelemetry::latency_from_ns(u64::MAX),
            AgentTelemetry::NONE - 1
        );
    }
}
