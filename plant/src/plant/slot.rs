//! What the plant knows of one agent ([`Slot`]), and the slots of the swarm ([`Slots`]) with
//! the counts the tick loop reads on every wake-up, kept in step with the slots.

use wire::payload::RosterEntry;
use wire::{AgentTelemetry, Command};

/// The incarnation of an agent that has written to the plant with its current token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Registration {
    pub token: u64,
    pub incarnation: u32,
}

/// What the plant knows of an agent within one tick; every tick starts from [`TickState::NEW`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TickState {
    /// The agent's accepted command for this tick.
    pub u: Option<[f64; 2]>,
    /// The agent answered this tick (its command was accepted, or refused for its value).
    pub answered: bool,
    /// State published -> its command in, as in [`AgentTelemetry::latency_ns`].
    pub latency: u32,
}

impl TickState {
    pub const NEW: Self = Self {
        u: None,
        answered: false,
        latency: AgentTelemetry::NONE,
    };
}

/// The `u` the last step used for an agent, and why ([`AgentTelemetry::USED`], `HELD_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Step {
    pub u: [f64; 2],
    pub status: u32,
    /// How many ticks before the step's own the state was that the used command answered
    /// (lockstep: 0; realtime: the command's age in ticks, saturated). Kept as an age so that
    /// the step stays in the slot's first cache line.
    pub age: u32,
}

impl Step {
    /// The tick the used command answered, for the step of tick `k`; `None` when held.
    pub fn answered_tick(&self, k: u64) -> Option<u64> {
        (self.status == AgentTelemetry::USED).then(|| k.saturating_sub(u64::from(self.age)))
    }
}

/// Everything the plant knows of one agent.
///
/// Laid out so that what every tick rewrites comes first and fills one cache line: the
/// passes over all the slots in each tick (the reset, the choice of `u`, the step) then touch
/// one line per agent.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub(super) struct Slot {
    pub tick: TickState,
    pub step: Step,
    /// The plant waits for the agent's command (lockstep) and counts it missing.
    pub expected: bool,
    /// The agent has said hello to this plant (or written to it with its current token).
    pub connected: bool,
    /// Velocity commands accepted so far.
    pub commands_total: u32,
    /// What the newest roster says of the agent (before the first: down, no token).
    pub roster: RosterEntry,
    /// With a roster: the incarnation that has written with the roster's token.
    pub registered: Option<Registration>,
    /// Realtime: the agent's newest accepted command `(tick, u)`.
    pub latest: Option<(u64, [f64; 2])>,
    /// The CPU its last accepted message was written on, as a [`Command::cpu`] word
    /// ([`Command::CPU_UNKNOWN`] before the first, and for an agent on another host).
    pub cpu: u32,
    /// The time its controller took for its newest accepted command
    /// ([`AgentTelemetry::controller_ns`]; [`AgentTelemetry::NONE`] before the first).
    pub controller_ns: u32,
}

impl Slot {
    /// An agent the plant has not heard of; without a roster every agent is expected.
    fn new(roster_enforced: bool) -> Self {
        Self {
            roster: RosterEntry::default(),
            registered: None,
            connected: false,
            cpu: Command::CPU_UNKNOWN,
            controller_ns: AgentTelemetry::NONE,
            expected: !roster_enforced,
            commands_total: 0,
            latest: None,
            tick: TickState::NEW,
            step: Step {
                u: [0.0; 2],
                status: AgentTelemetry::HELD_MISSING,
                age: 0,
            },
        }
    }

    /// The plant is still waiting for this agent's answer to the tick.
    #[inline]
    pub fn awaited(&self) -> bool {
        self.expected && !self.tick.answered
    }

    /// The plant, on `plant_cpu` (a [`Command::cpu`] word), is still waiting for this agent's
    /// answer, and the agent may need the plant's CPU to give it: it last wrote there, or
    /// either CPU is not known.
    #[inline]
    fn awaited_beside(&self, plant_cpu: u32) -> bool {
        self.awaited()
            && (plant_cpu == Command::CPU_UNKNOWN
                || self.cpu == Command::CPU_UNKNOWN
                || self.cpu == plant_cpu)
    }

    /// Whether the plant should wait for the agent, as the roster and its registration say.
    fn should_expect(&self, roster_enforced: bool) -> bool {
        if !roster_enforced {
            return true;
        }
        match self.roster.status {
            RosterEntry::UP => true,
            // A replacement the supervisor says is awaited: the clock stops until it answers.
            RosterEntry::STARTING if self.roster.flags & RosterEntry::AWAITED != 0 => true,
            RosterEntry::STARTING => self
                .registered
                .is_some_and(|r| r.token == self.roster.token),
            _ => false,
        }
    }

    /// Takes the roster's new word on the agent. An agent whose token changed (a new
    /// incarnation) or that is down loses its registration and its last command; returns
    /// whether it did.
    pub fn follow_roster(&mut self, entry: RosterEntry, roster_enforced: bool) -> bool {
        let old = self.roster;
        self.roster = entry;
        let lost = entry.token != old.token || entry.status == RosterEntry::DOWN;
        if lost {
            self.registered = None;
            self.latest = None;
            self.connected = false;
        }
        self.expected = self.should_expect(roster_enforced);
        lost
    }

    /// The agent has written: without a roster (`registration` is `None`) it is connected;
    /// with one, the incarnation its token is of is registered the first time the token comes.
    #[inline]
    pub fn register(&mut self, registration: Option<Registration>, roster_enforced: bool) {
        let Some(new) = registration else {
            self.connected = true;
            return;
        };
        if self.registered.is_none_or(|r| r.token != new.token) {
            self.registered = Some(new);
            self.connected = true;
            self.expected = self.should_expect(roster_enforced);
        }
    }

    /// The agent answered the tick; true if that is its first answer to it.
    #[inline]
    pub fn answer(&mut self) -> bool {
        let first = !self.tick.answered;
        self.tick.answered = true;
        first
    }

    /// Sets the step of tick `k`: `u` answering the tick given with it (0 where `u` is
    /// `None`), and why.
    fn choose(&mut self, k: u64, u: Option<(u64, [f64; 2])>) {
        self.step = Step {
            u: u.map_or([0.0; 2], |(_, u)| u),
            age: u.map_or(0, |(tick, _)| {
                u32::try_from(k.saturating_sub(tick)).unwrap_or(u32::MAX)
            }),
            status: if u.is_some() {
                AgentTelemetry::USED
            } else if !self.expected && self.roster.status == RosterEntry::STARTING {
                AgentTelemetry::HELD_CONNECTING
            } else if !self.expected {
                AgentTelemetry::HELD_DOWN
            } else if self.tick.answered && self.tick.u.is_none() {
                AgentTelemetry::HELD_REJECTED
            } else {
                AgentTelemetry::HELD_MISSING
            },
        };
    }

    /// The incarnation telemetry reports: the registered one, 0 for an agent believed without
    /// a roster, [`AgentTelemetry::NONE`] for one not connected.
    pub fn incarnation(&self) -> u32 {
        match (self.registered, self.connected) {
            (Some(r), _) => r.incarnation,
            (None, true) => 0,
            (None, false) => AgentTelemetry::NONE,
        }
    }
}

/// The slots of the swarm, and how many of them are connected and awaited (and awaited on
/// the plant's CPU).
///
/// Slots are changed only through [`Slots::update`], [`Slots::begin_tick`] and
/// [`Slots::choose`], which keep the counts in step with them.
#[derive(Debug)]
pub(super) struct Slots {
    slots: Vec<Slot>,
    connected: usize,
    awaited: usize,
    awaited_beside: usize,
    /// The plant's CPU as of the tick's start, as a [`Command::cpu`] word.
    plant_cpu: u32,
}

impl Slots {
    pub fn new(n: usize, roster_enforced: bool) -> Self {
        let slots = vec![Slot::new(roster_enforced); n];
        let plant_cpu = Command::CPU_UNKNOWN;
        let (connected, awaited, awaited_beside) = Self::count(&slots, plant_cpu);
        Self {
            slots,
            connected,
            awaited,
            awaited_beside,
            plant_cpu,
        }
    }

    fn count(slots: &[Slot], plant_cpu: u32) -> (usize, usize, usize) {
        let connected = slots.iter().filter(|s| s.connected).count();
        let awaited = slots.iter().filter(|s| s.awaited()).count();
        let awaited_beside = slots.iter().filter(|s| s.awaited_beside(plant_cpu)).count();
        (connected, awaited, awaited_beside)
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn as_slice(&self) -> &[Slot] {
        &self.slots
    }

    pub fn get(&self, i: usize) -> &Slot {
        &self.slots[i]
    }

    pub fn iter(&self) -> std::slice::Iter<'_, Slot> {
        self.slots.iter()
    }

    /// Agents that have said hello to this plant.
    pub fn connected(&self) -> usize {
        self.connected
    }

    /// Expected agents that have not answered this tick.
    pub fn awaited(&self) -> usize {
        self.awaited
    }

    /// Expected agents that have not answered this tick and run on the plant's CPU (or may).
    pub fn awaited_beside(&self) -> usize {
        self.awaited_beside
    }

    /// Changes slot `i` with `change`, and the counts with it.
    #[inline]
    pub fn update<R>(&mut self, i: usize, change: impl FnOnce(&mut Slot) -> R) -> R {
        let slot = &mut self.slots[i];
        let plant_cpu = self.plant_cpu;
        let (connected, awaited) = (slot.connected, slot.awaited());
        let beside = slot.awaited_beside(plant_cpu);
        let result = change(slot);
        self.connected = self.connected + usize::from(slot.connected) - usize::from(connected);
        self.awaited = self.awaited + usize::from(slot.awaited()) - usize::from(awaited);
        self.awaited_beside =
            self.awaited_beside + usize::from(slot.awaited_beside(plant_cpu)) - usize::from(beside);
        result
    }

    /// A new tick, with the plant on `plant_cpu` (a [`Command::cpu`] word): nobody has
    /// answered it.
    pub fn begin_tick(&mut self, plant_cpu: u32) {
        self.plant_cpu = plant_cpu;
        let (mut awaited, mut awaited_beside) = (0, 0);
        for slot in &mut self.slots {
            slot.tick = TickState::NEW;
            awaited += usize::from(slot.expected);
            awaited_beside += usize::from(slot.awaited_beside(plant_cpu));
        }
        self.awaited = awaited;
        self.awaited_beside = awaited_beside;
    }

    /// Picks each agent's `u` for the step of tick `k` (0 where `u` gives none), with the
    /// tick it answered, and says why; returns how many agents had none.
    pub fn choose(&mut self, k: u64, u: impl Fn(&Slot) -> Option<(u64, [f64; 2])>) -> usize {
        let mut held = 0;
        for slot in &mut self.slots {
            let chosen = u(slot);
            held += usize::from(chosen.is_none());
            slot.choose(k, chosen);
        }
        held
    }

    /// The counts, recounted from the slots.
    #[cfg(test)]
    pub fn recount(&self) -> (usize, usize, usize) {
        Self::count(&self.slots, self.plant_cpu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(token: u64, incarnation: u32, status: u32) -> RosterEntry {
        RosterEntry {
            token,
            pid: 1,
            incarnation,
            status,
            flags: 0,
        }
    }

    #[test]
    fn what_every_tick_rewrites_is_the_first_cache_line_of_a_slot() {
        assert_eq!(std::mem::align_of::<Slot>(), 64);
        assert_eq!(std::mem::offset_of!(Slot, tick), 0);
        assert!(std::mem::offset_of!(Slot, commands_total) + 4 <= 64);
        assert_eq!(std::mem::offset_of!(Slot, roster), 64);
    }

    #[test]
    fn the_counts_follow_every_change_of_a_slot() {
        let mut slots = Slots::new(3, true);
        assert_eq!((slots.connected(), slots.awaited()), (0, 0));
        slots.update(0, |s| s.follow_roster(entry(11, 0, RosterEntry::UP), true));
        slots.update(1, |s| {
            s.follow_roster(entry(22, 0, RosterEntry::STARTING), true)
        });
        assert_eq!((slots.connected(), slots.awaited()), (0, 1));
        let registration = Registration {
            token: 22,
            incarnation: 0,
        };
        slots.update(1, |s| s.register(Some(registration), true));
        assert_eq!((slots.connected(), slots.awaited()), (1, 2));
        slots.update(0, |s| s.answer());
        assert_eq!(slots.awaited(), 1);
        // Down: neither connected nor awaited any more.
        slots.update(1, |s| {
            s.follow_roster(entry(22, 0, RosterEntry::DOWN), true)
        });
        assert_eq!((slots.connected(), slots.awaited()), (0, 0));
        slots.begin_tick(Command::CPU_UNKNOWN);
        assert_eq!(slots.awaited(), 1);
        assert_eq!(
            slots.recount(),
            (slots.connected(), slots.awaited(), slots.awaited_beside())
        );
    }

    #[test]
    fn a_starting_agent_is_expected_once_its_token_is_registered() {
        let mut slot = Slot::new(true);
        slot.follow_roster(entry(44, 1, RosterEntry::STARTING), true);
        assert!(!slot.expected);
        // Its first message with the roster's token registers it: now it is waited for.
        slot.register(
            Some(Registration {
                token: 44,
                incarnation: 1,
            }),
            true,
        );
        assert!(slot.expected && slot.connected);
        assert_eq!(slot.incarnation(), 1);
        // A new token: the registration and the last command are gone.
        slot.latest = Some((3, [0.1, 0.0]));
        slot.follow_roster(entry(55, 2, RosterEntry::STARTING), true);
        assert_eq!(
            (slot.registered, slot.latest, slot.connected),
            (None, None, false)
        );
        assert_eq!(slot.incarnation(), AgentTelemetry::NONE);
    }

    #[test]
    fn without_a_roster_an_agent_is_expected_and_believed() {
        let mut slot = Slot::new(false);
        assert!(slot.expected);
        slot.register(None, false);
        assert!(slot.connected);
        assert_eq!(slot.incarnation(), 0);
    }

    #[test]
    fn the_step_says_why_an_agent_was_held() {
        let mut slots = Slots::new(4, false);
        slots.update(1, |s| s.answer());
        slots.update(2, |s| s.expected = false);
        slots.update(3, |s| {
            s.answer();
            s.tick.u = Some([0.5, 0.0]);
        });
        assert_eq!(slots.choose(9, |s| s.tick.u.map(|u| (9, u))), 3);
        let status: Vec<u32> = slots.iter().map(|s| s.step.status).collect();
        assert_eq!(
            status,
            [
                AgentTelemetry::HELD_MISSING,
                AgentTelemetry::HELD_REJECTED,
                AgentTelemetry::HELD_DOWN,
                AgentTelemetry::USED,
            ]
        );
        assert_eq!(slots.get(3).step.u, [0.5, 0.0]);
        assert_eq!(slots.get(3).step.answered_tick(9), Some(9));
        assert_eq!(slots.get(0).step.u, [0.0; 2]);
        assert_eq!(slots.get(0).step.answered_tick(9), None);
    }

    #[test]
    fn a_starting_agent_not_yet_connected_is_held_connecting_and_an_old_command_has_its_age() {
        let mut slots = Slots::new(2, true);
        slots.update(0, |s| {
            s.follow_roster(entry(7, 1, RosterEntry::STARTING), true)
        });
        slots.update(1, |s| s.follow_roster(entry(8, 0, RosterEntry::UP), true));
        slots.choose(12, |s| s.latest);
        assert_eq!(slots.get(0).step.status, AgentTelemetry::HELD_CONNECTING);
        slots.update(1, |s| s.latest = Some((10, [0.25, -0.5])));
        slots.choose(12, |s| s.latest);
        assert_eq!(slots.get(1).step.status, AgentTelemetry::USED);
        assert_eq!(slots.get(1).step.answered_tick(12), Some(10));
    }
}
