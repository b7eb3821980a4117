//! The positions and everything the plant knows of the agents: what the roster says, which
//! messages it took this tick, the `u` of each step, and the run's counters.

use std::time::Instant;

use scenario::{Mode, Setup};
use wire::payload::{RejectCause, RosterEntry, RosterHeader};
use wire::{AgentTelemetry, Command, TelemetryHeader};

use super::admission::{self, Accepted, Message, Refused, Rules};
use super::slot::{Slot, Slots, TickState};

/// Cumulative counters, as sent in every telemetry record.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct Totals {
    pub degraded_ticks: u64,
    pub deadline_misses: u64,
    pub rejected: [u64; RejectCause::COUNT],
    pub stale: u64,
}

/// The newest roster of the supervisor, beyond what it says of each agent.
#[derive(Debug)]
pub(super) struct Roster {
    /// Version of the newest roster, `None` before the first.
    pub version: Option<u64>,
    pub pause_at: u64,
    /// Some entry is an awaited replacement ([`RosterEntry::AWAITED`]): a lockstep tick
    /// waits for it up to `startup_timeout_ms`, the time a new process may take to start.
    pub awaits_replacement: bool,
}

pub(super) struct Swarm {
    pub rules: Rules,
    pub dt: f64,
    /// `x_1, y_1, x_2, y_2, ...`: one slice, as the state board and the observers' sample
    /// take it.
    pub p: Vec<f64>,
    pub roster: Roster,
    pub slots: Slots,
    /// When the state of this tick was published.
    pub published_at: Instant,
    /// This tick: when the last command came in.
    last_in: Option<Instant>,
    /// This tick: some agent's `u` was 0.
    pub degraded: bool,
    pub totals: Totals,
}

impl Swarm {
    pub fn new(setup: &Setup, epoch: u32, roster_enforced: bool) -> Self {
        let s = &setup.scenario;
        Self {
            rules: Rules {
                epoch,
                mode: s.run.mode,
                max_speed: s.run.max_speed,
                roster_enforced,
            },
            dt: s.formation.dt,
            p: setup.initial.iter().flat_map(|p| [p.x, p.y]).collect(),
            roster: Roster {
                version: None,
                pause_at: RosterHeader::NO_PAUSE,
                awaits_replacement: false,
            },
            slots: Slots::new(setup.formation.n(), roster_enforced),
            published_at: Instant::now(),
            last_in: None,
            degraded: false,
            totals: Totals::default(),
        }
    }

    pub fn n(&self) -> usize {
        self.slots.len()
    }

    /// A new tick: nobody has answered it yet. `plant_cpu`: the plant's CPU now, as a
    /// [`Command::cpu`] word.
    pub fn begin_tick(&mut self, plant_cpu: u32) {
        self.last_in = None;
        self.slots.begin_tick(plant_cpu);
    }

    /// Every expected agent has answered the tick.
    pub fn all_answered(&self) -> bool {
        self.slots.awaited() == 0
    }

    /// How many expected agents have not answered this tick yet.
    pub fn unanswered(&self) -> usize {
        self.slots.awaited()
    }

    /// True once every agent that should be there has said hello: all of them without a
    /// roster, the ones the roster says are up with one.
    pub fn all_connected(&self) -> bool {
        if self.rules.roster_enforced {
            self.slots
                .iter()
                .all(|s| s.roster.status != RosterEntry::UP || s.connected)
        } else {
            self.slots.connected() == self.n()
        }
    }

    /// Takes a roster of the supervisor (an older one than the newest is ignored).
    pub fn apply_roster(&mut self, header: &RosterHeader, entries: &[RosterEntry]) {
        if entries.len() != self.n() || self.roster.version.is_some_and(|v| header.version <= v) {
            return;
        }
        self.roster.version = Some(header.version);
        self.roster.pause_at = header.pause_at;
        self.roster.awaits_replacement = entries
            .iter()
            .any(|e| e.status == RosterEntry::STARTING && e.flags & RosterEntry::AWAITED != 0);
        let enforced = self.rules.roster_enforced;
        let realtime = self.rules.mode == Mode::Realtime;
        for (i, entry) in entries.iter().enumerate() {
            self.slots.update(i, |slot| {
                if slot.follow_roster(*entry, enforced) && realtime {
                    // Realtime steps with each agent's newest command, which the agent just
                    // lost: the tick is no longer answered, and the incarnation that replaces
                    // the one gone may answer it (a spare does within the tick).
                    slot.tick = TickState::NEW;
                }
            });
        }
    }

    /// Takes one message found on agent `board`'s command board, during tick `k`, as
    /// [`admission::admit`] says. A refused message is counted under its cause and never
    /// moves an agent.
    #[inline]
    pub fn handle(&mut self, cmd: &Command, board: usize, k: u64, now: Instant) {
        match admission::admit(&self.rules, self.slots.as_slice(), cmd, board, k) {
            Ok(accepted) => self.accept(accepted, cmd.cpu, cmd.controller_ns, now),
            Err(refused) => self.refuse(refused, now),
        }
    }

    /// Takes an accepted message, written on CPU `cpu` (a [`Command::cpu`] word), whose
    /// controller took `controller_ns`.
    #[inline]
    fn accept(&mut self, accepted: Accepted, cpu: u32, controller_ns: u32, now: Instant) {
        let Accepted { sender, message } = accepted;
        let enforced = self.rules.roster_enforced;
        let published_at = self.published_at;
        let last_in = &mut self.last_in;
        self.slots.update(sender.agent, |slot| {
            slot.register(sender.registration, enforced);
            slot.cpu = cpu;
            let Message::Velocity { tick, u, current } = message else {
                return;
            };
            slot.commands_total = slot.commands_total.saturating_add(1);
            slot.controller_ns = controller_ns;
            if current {
                if slot.answer() {
                    *last_in = Some(now);
                }
                slot.tick.u = Some(u);
                slot.tick.latency = AgentTelemetry::latency_from_ns(
                    now.duration_since(published_at).as_nanos() as u64,
                );
            }
            slot.latest = Some((tick, u));
        });
    }

    #[inline]
    fn refuse(&mut self, refused: Refused, now: Instant) {
        self.totals.rejected[refused.cause as usize] += 1;
        let Some(sender) = refused.sender else {
            return;
        };
        let enforced = self.rules.roster_enforced;
        let last_in = &mut self.last_in;
        self.slots.update(sender.agent, |slot| {
            slot.register(sender.registration, enforced);
            if refused.answers_tick && slot.answer() {
                *last_in = Some(now);
            }
        });
    }

    /// Picks each agent's `u` for the step of tick `k` (0 where `u` gives none), with the
    /// tick it answered, and counts a degraded tick if one had none; returns how many had none.
    pub fn choose(&mut self, k: u64, u: impl Fn(&Slot) -> Option<(u64, [f64; 2])>) -> usize {
        let held = self.slots.choose(k, u);
        self.degraded = held > 0;
        if self.degraded {
            self.totals.degraded_ticks += 1;
        }
        held
    }

    /// Forward Euler, `p_i += dt * u_i`, with the same f64 operations as `Formation::euler`
    /// (an agent without a command has `u_i = 0`, which leaves `p_i` as it is).
    pub fn integrate(&mut self) {
        for (p, slot) in self.p.chunks_exact_mut(2).zip(self.slots.iter()) {
            p[0] += self.dt * slot.step.u[0];
            p[1] += self.dt * slot.step.u[1];
        }
    }

    /// State published -> last command in, `TelemetryHeader::NONE` if some expected agent has
    /// not answered.
    pub fn cycle_ns(&self) -> u64 {
        match (self.slots.awaited(), self.last_in) {
            (0, Some(t)) => t.duration_since(self.published_at).as_nanos() as u64,
            (0, None) => 0,
            _ => TelemetryHeader::NONE,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scenario::Scenario;

    fn swarm(mode: &str, roster: bool) -> Swarm {
        let setup = Scenario::from_toml(&format!("n = 3\nmode = \"{mode}\"\nmax_speed = 10.0\n"))
            .unwrap()
            .build()
            .unwrap();
        Swarm::new(&setup, 4, roster)
    }

    fn roster(version: u64, entries: [(u64, u32, u32); 3]) -> (RosterHeader, Vec<RosterEntry>) {
        let header = RosterHeader {
            version,
            pause_at: RosterHeader::NO_PAUSE,
            n: 3,
            reserved: 0,
        };
        let entries = entries
            .iter()
            .map(|&(token, incarnation, status)| RosterEntry {
                token,
                pid: 1,
                incarnation,
                status,
                flags: 0,
            })
            .collect();
        (header, entries)
    }

    fn velocity(agent: u32, tick: u64, u: [f64; 2], token: u64) -> Command {
        Command {
            tick,
            u,
            agent,
            kind: Command::VELOCITY,
            epoch: 4,
            token,
            ..Command::default()
        }
    }

    fn rejected(s: &Swarm, cause: RejectCause) -> u64 {
        s.totals.rejected[cause as usize]
    }

    fn u_tick(s: &Swarm, i: usize) -> Option<[f64; 2]> {
        s.slots.get(i).tick.u
    }

    /// The counts the swarm keeps are those of its slots.
    fn counted(s: &Swarm) -> usize {
        assert_eq!(
            s.slots.recount(),
            (
                s.slots.connected(),
                s.slots.awaited(),
                s.slots.awaited_beside()
            )
        );
        s.slots.awaited()
    }

    const UP: u32 = RosterEntry::UP;

    #[test]
    fn agents_still_to_answer_on_the_plant_s_cpu_are_counted_from_their_last_message() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        let plant_cpu = Command::cpu_word(Some(0));
        s.begin_tick(plant_cpu);
        // Not heard from yet: any of them may need the plant's CPU.
        assert_eq!(s.slots.awaited_beside(), 3);
        let on = |cpu, agent: u32, tick, token| Command {
            cpu: Command::cpu_word(cpu),
            ..velocity(agent, tick, [0.1, 0.0], token)
        };
        s.handle(&on(Some(1), 0, 0, 11), 0, 0, Instant::now());
        s.handle(&on(Some(0), 1, 0, 22), 1, 0, Instant::now());
        s.handle(&on(None, 2, 0, 33), 2, 0, Instant::now());
        assert_eq!((counted(&s), s.slots.awaited_beside()), (0, 0));
        // The next tick: agent 1 last wrote on CPU 1, so only agents 2 (on the plant's CPU)
        // and 3 (CPU not known) may need the plant's.
        s.begin_tick(plant_cpu);
        assert_eq!((counted(&s), s.slots.awaited_beside()), (3, 2));
        s.handle(&on(Some(0), 1, 1, 22), 1, 1, Instant::now());
        s.handle(&on(Some(1), 2, 1, 33), 2, 1, Instant::now());
        assert_eq!((counted(&s), s.slots.awaited_beside()), (1, 0));
        // A refused message says nothing of where its agent runs.
        s.begin_tick(plant_cpu);
        s.handle(&on(Some(1), 1, 2, 999), 1, 2, Instant::now());
        assert_eq!(s.slots.awaited_beside(), 1);
        // A plant that does not know its own CPU counts every agent as beside it.
        s.begin_tick(Command::CPU_UNKNOWN);
        assert_eq!(s.slots.awaited_beside(), 3);
    }

    #[test]
    fn only_the_current_token_on_the_agents_own_board_moves_it() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick(Command::CPU_UNKNOWN);
        assert_eq!(counted(&s), 3);
        // Agent 3 without its token, and agent 3's token on agent 2's board.
        s.handle(&velocity(2, 0, [100.0, 0.0], 0), 2, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongToken), 1);
        s.handle(&velocity(2, 0, [1.0, 0.0], 33), 1, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongPublisher), 1);
        assert_eq!(u_tick(&s, 2), None);
        s.handle(&velocity(2, 0, [0.5, 0.0], 33), 2, 0, Instant::now());
        assert_eq!(u_tick(&s, 2), Some([0.5, 0.0]));
        assert_eq!(s.slots.get(2).registered.map(|r| r.token), Some(33));
        // Its own board again, same tick: a duplicate.
        s.handle(&velocity(2, 0, [1.0, 0.0], 33), 2, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::Duplicate), 1);
        assert_eq!(u_tick(&s, 2), Some([0.5, 0.0]));
        assert_eq!(counted(&s), 2);
        assert_eq!(s.slots.get(2).commands_total, 1);
    }

    #[test]
    fn bad_values_wrong_ticks_and_epochs_are_refused_and_counted() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick(Command::CPU_UNKNOWN);
        s.handle(&velocity(0, 5, [f64::NAN, 0.0], 11), 0, 5, Instant::now());
        s.handle(&velocity(1, 5, [20.0, 0.0], 22), 1, 5, Instant::now());
        s.handle(&velocity(2, 4, [0.1, 0.0], 33), 2, 5, Instant::now());
        s.handle(&velocity(2, 6, [0.1, 0.0], 33), 2, 5, Instant::now());
        s.handle(
            &Command {
                epoch: 3,
                ..velocity(2, 5, [0.1, 0.0], 33)
            },
            2,
            5,
            Instant::now(),
        );
        s.handle(&velocity(9, 5, [0.1, 0.0], 33), 3, 5, Instant::now());
        s.handle(
            &Command {
                kind: 9,
                ..velocity(2, 5, [0.1, 0.0], 33)
            },
            2,
            5,
            Instant::now(),
        );
        assert_eq!(rejected(&s, RejectCause::NonFinite), 1);
        assert_eq!(rejected(&s, RejectCause::TooFast), 1);
        assert_eq!(rejected(&s, RejectCause::WrongTick), 2);
        assert_eq!(rejected(&s, RejectCause::WrongEpoch), 1);
        assert_eq!(rejected(&s, RejectCause::UnknownAgent), 2);
        // Agents 1 and 2 answered (refused values): held still, not waited for.
        assert_eq!(counted(&s), 1);
        assert!(s.slots.iter().all(|slot| slot.tick.u.is_none()));
        assert_eq!(s.cycle_ns(), TelemetryHeader::NONE);
        assert_eq!(s.choose(0, |slot| slot.tick.u.map(|u| (0, u))), 3);
        let status: Vec<u32> = s.slots.iter().map(|slot| slot.step.status).collect();
        assert_eq!(
            status,
            [
                AgentTelemetry::HELD_REJECTED,
                AgentTelemetry::HELD_REJECTED,
                AgentTelemetry::HELD_MISSING
            ]
        );
        assert!(s.slots.iter().all(|slot| slot.step.u == [0.0; 2]));
        assert!(s.degraded);
        assert_eq!(s.totals.degraded_ticks, 1);
    }

    #[test]
    fn a_down_agent_is_not_waited_for_and_a_restarted_one_once_it_says_hello() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, RosterEntry::DOWN), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick(Command::CPU_UNKNOWN);
        assert_eq!(counted(&s), 2);
        // The dead incarnation's last command is refused.
        s.handle(&velocity(1, 0, [0.1, 0.0], 22), 1, 0, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongToken), 1);
        // Restarted: a new token, starting; not waited for until it says hello.
        let (h, e) = roster(
            2,
            [(11, 0, UP), (44, 1, RosterEntry::STARTING), (33, 0, UP)],
        );
        s.apply_roster(&h, &e);
        assert_eq!(counted(&s), 2);
        s.handle(
            &Command {
                kind: Command::HELLO,
                ..velocity(1, 0, [0.0; 2], 44)
            },
            1,
            0,
            Instant::now(),
        );
        assert_eq!(counted(&s), 3);
        assert_eq!(s.slots.get(1).registered.map(|r| r.incarnation), Some(1));
        s.handle(&velocity(1, 0, [0.1, 0.0], 44), 1, 0, Instant::now());
        assert_eq!(counted(&s), 2);
        assert_eq!(u_tick(&s, 1), Some([0.1, 0.0]));
        // An older roster is ignored.
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, RosterEntry::DOWN), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        assert_eq!(s.slots.get(1).roster.token, 44);
        // Agent 1 dies mid-tick: the plant stops waiting for it.
        let (h, e) = roster(3, [(11, 0, RosterEntry::DOWN), (44, 1, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        assert_eq!(counted(&s), 1);
        s.choose(0, |slot| slot.tick.u.map(|u| (0, u)));
        assert_eq!(s.slots.get(0).step.status, AgentTelemetry::HELD_DOWN);
    }

    #[test]
    fn a_command_with_a_wrong_epoch_still_registers_its_sender() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(
            1,
            [(11, 0, UP), (22, 0, UP), (33, 0, RosterEntry::STARTING)],
        );
        s.apply_roster(&h, &e);
        s.begin_tick(Command::CPU_UNKNOWN);
        assert_eq!(counted(&s), 2);
        s.handle(
            &Command {
                epoch: 3,
                ..velocity(2, 0, [0.1, 0.0], 33)
            },
            2,
            0,
            Instant::now(),
        );
        assert_eq!(rejected(&s, RejectCause::WrongEpoch), 1);
        assert!(s.slots.get(2).connected);
        // Registered, so now waited for; it has not answered the tick.
        assert_eq!(counted(&s), 3);
    }

    #[test]
    fn without_a_roster_every_agent_is_expected_and_believed() {
        let mut s = swarm("lockstep", false);
        s.begin_tick(Command::CPU_UNKNOWN);
        assert_eq!(counted(&s), 3);
        s.handle(&velocity(0, 0, [0.1, 0.0], 0), 0, 0, Instant::now());
        assert_eq!(u_tick(&s, 0), Some([0.1, 0.0]));
        assert_eq!(s.slots.connected(), 1);
        assert!(!s.all_connected());
    }

    #[test]
    fn realtime_takes_late_commands_but_not_older_ones_or_repeats() {
        let mut s = swarm("realtime", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick(Command::CPU_UNKNOWN);
        s.handle(&velocity(0, 4, [0.1, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(s.slots.get(0).latest, Some((4, [0.1, 0.0])));
        s.handle(&velocity(0, 4, [0.2, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(rejected(&s, RejectCause::Duplicate), 1);
        s.handle(&velocity(0, 3, [0.2, 0.0], 11), 0, 5, Instant::now());
        s.handle(&velocity(0, 6, [0.2, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongTick), 2);
        s.handle(&velocity(0, 5, [0.3, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(u_tick(&s, 0), Some([0.3, 0.0]));
        // Down: its last command is forgotten.
        let (h, e) = roster(2, [(11, 0, RosterEntry::DOWN), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        assert_eq!(s.slots.get(0).latest, None);
    }

    #[test]
    fn realtime_lets_a_new_incarnation_answer_the_tick_its_predecessor_answered() {
        let mut s = swarm("realtime", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick(Command::CPU_UNKNOWN);
        s.handle(&velocity(0, 5, [0.1, 0.0], 11), 0, 5, Instant::now());
        assert!(s.slots.get(0).tick.answered);
        // Replaced mid-tick: the answer of the incarnation gone no longer counts...
        let (h, e) = roster(
            2,
            [(44, 1, RosterEntry::STARTING), (22, 0, UP), (33, 0, UP)],
        );
        s.apply_roster(&h, &e);
        assert!(!s.slots.get(0).tick.answered);
        assert_eq!(u_tick(&s, 0), None);
        // ...its old token is refused, and its successor's answer to the same tick is taken.
        s.handle(&velocity(0, 5, [0.2, 0.0], 11), 0, 5, Instant::now());
        assert_eq!(rejected(&s, RejectCause::WrongToken), 1);
        s.handle(&velocity(0, 5, [0.3, 0.0], 44), 0, 5, Instant::now());
        assert_eq!(rejected(&s, RejectCause::Duplicate), 0);
        assert_eq!(s.slots.get(0).latest, Some((5, [0.3, 0.0])));
        assert_eq!(s.slots.get(0).registered.map(|r| r.incarnation), Some(1));
    }

    #[test]
    fn lockstep_keeps_the_answer_an_incarnation_gave_before_it_was_replaced() {
        let mut s = swarm("lockstep", true);
        let (h, e) = roster(1, [(11, 0, UP), (22, 0, UP), (33, 0, UP)]);
        s.apply_roster(&h, &e);
        s.begin_tick(Command::CPU_UNKNOWN);
        s.handle(&velocity(0, 0, [0.1, 0.0], 11), 0, 0, Instant::now());
        let (h, e) = roster(
            2,
            [(44, 1, RosterEntry::STARTING), (22, 0, UP), (33, 0, UP)],
        );
        s.apply_roster(&h, &e);
        assert!(s.slots.get(0).tick.answered);
        assert_eq!(u_tick(&s, 0), Some([0.1, 0.0]));
    }

    #[test]
    fn the_step_moves_each_agent_by_dt_times_its_chosen_u() {
        let mut s = swarm("lockstep", false);
        let before = s.p.clone();
        s.begin_tick(Command::CPU_UNKNOWN);
        s.handle(&velocity(1, 0, [0.5, -0.25], 0), 1, 0, Instant::now());
        s.choose(0, |slot| slot.tick.u.map(|u| (0, u)));
        s.integrate();
        assert_eq!(s.p[0..2], before[0..2]);
        assert_eq!(s.p[2], before[2] + s.dt * 0.5);
        assert_eq!(s.p[3], before[3] + s.dt * -0.25);
    }
}
