//! Whether the plant takes a message found on a command board, and from whom it is.
//!
//! [`admit`] is a pure function of the message, the board it was found on, the tick being
//! collected and what the plant knows of the agents; the swarm applies its answer. A refused
//! message counts once, under the first [`RejectCause`] that applies, in the order of the
//! checks: the kind and the agent, the sender (token, then board), the epoch, the tick, a
//! repeat, the value.

use scenario::Mode;
use wire::payload::{RejectCause, RosterEntry};
use wire::{Command, CommandKind};

use super::slot::{Registration, Slot};

/// What the plant holds every message to; fixed for the plant's run.
#[derive(Debug, Clone, Copy)]
pub(super) struct Rules {
    /// This plant's incarnation: a command answers a state of this epoch.
    pub epoch: u32,
    pub mode: Mode,
    /// The largest `|u|` taken.
    pub max_speed: f64,
    /// A roster is obeyed (the plant was started with `--roster`): a message must carry its
    /// agent's current token and be found on that agent's board (only agent `i`'s process can
    /// write board `i`). Without a roster every message is believed.
    pub roster_enforced: bool,
}

/// The agent a message is from, once its token and board say so.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Sender {
    pub agent: usize,
    /// With a roster: the incarnation its token is of. `None` without a roster.
    pub registration: Option<Registration>,
}

/// What an accepted message says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Message {
    Hello,
    /// The velocity `u` answering the state of `tick`; `current`: `tick` is the tick being
    /// collected (realtime also takes a late command, to use while it is fresh).
    Velocity {
        tick: u64,
        u: [f64; 2],
        current: bool,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Accepted {
    pub sender: Sender,
    pub message: Message,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Refused {
    pub cause: RejectCause,
    /// The sender, when the message was refused once it was known: a refused message still
    /// says that its sender is there.
    pub sender: Option<Sender>,
    /// The message answered the tick being collected, with a value that was refused: the
    /// plant waits no longer for its sender this tick, and holds it still.
    pub answers_tick: bool,
}

impl Refused {
    fn unknown_sender(cause: RejectCause) -> Self {
        Self {
            cause,
            sender: None,
            answers_tick: false,
        }
    }
}

/// Admits or refuses `cmd`, found on agent `board`'s command board while the plant collects
/// tick `k`, by `rules` and what the plant knows of each agent (`slots`, by label).
#[inline]
pub(super) fn admit(
    rules: &Rules,
    slots: &[Slot],
    cmd: &Command,
    board: usize,
    k: u64,
) -> Result<Accepted, Refused> {
    let agent = cmd.agent as usize;
    let kind = cmd
        .kind()
        .ok_or(Refused::unknown_sender(RejectCause::UnknownAgent))?;
    let slot = slots
        .get(agent)
        .ok_or(Refused::unknown_sender(RejectCause::UnknownAgent))?;
    let sender = identify(rules, slot, agent, cmd, board).map_err(Refused::unknown_sender)?;
    if kind == CommandKind::Hello {
        return Ok(Accepted {
            sender,
            message: Message::Hello,
        });
    }

    let refuse = |cause, answers_tick| Refused {
        cause,
        sender: Some(sender),
        answers_tick,
    };
    if cmd.epoch != rules.epoch {
        return Err(refuse(RejectCause::WrongEpoch, false));
    }
    let current = cmd.tick == k;
    match rules.mode {
        Mode::Lockstep if !current => return Err(refuse(RejectCause::WrongTick, false)),
        Mode::Realtime if cmd.tick > k => return Err(refuse(RejectCause::WrongTick, false)),
        Mode::Realtime => match slot.latest {
            Some((t, _)) if cmd.tick == t => return Err(refuse(RejectCause::Duplicate, false)),
            Some((t, _)) if cmd.tick < t => return Err(refuse(RejectCause::WrongTick, false)),
            _ => {}
        },
        Mode::Lockstep => {}
    }
    if current && slot.tick.answered {
        return Err(refuse(RejectCause::Duplicate, false));
    }
    let u = cmd.u;
    if !u.iter().all(|v| v.is_finite()) {
        return Err(refuse(RejectCause::NonFinite, current));
    }
    if (u[0] * u[0] + u[1] * u[1]).sqrt() > rules.max_speed {
        return Err(refuse(RejectCause::TooFast, current));
    }
    Ok(Accepted {
        sender,
        message: Message::Velocity {
            tick: cmd.tick,
            u,
            current,
        },
    })
}

/// Who sent a message that names `agent` and was found on agent `board`'s board: with a
/// roster, its token must be the current incarnation's of `agent`, and the board `agent`'s.
#[inline]
fn identify(
    rules: &Rules,
    slot: &Slot,
    agent: usize,
    cmd: &Command,
    board: usize,
) -> Result<Sender, RejectCause> {
    if !rules.roster_enforced {
        return Ok(Sender {
            agent,
            registration: None,
        });
    }
    let entry = slot.roster;
    if entry.status == RosterEntry::DOWN || cmd.token != entry.token {
        return Err(RejectCause::WrongToken);
    }
    if board != agent {
        return Err(RejectCause::WrongPublisher);
    }
    Ok(Sender {
        agent,
        registration: Some(Registration {
            token: cmd.token,
            incarnation: entry.incarnation,
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::super::slot::Slots;
    use super::*;

    const EPOCH: u32 = 4;

    fn rules(mode: Mode, roster_enforced: bool) -> Rules {
        Rules {
            epoch: EPOCH,
            mode,
            max_speed: 10.0,
            roster_enforced,
        }
    }

    /// Three agents up with tokens 11, 22, 33 (agent 1 in its incarnation 2).
    fn up() -> Slots {
        let mut slots = Slots::new(3, true);
        for (i, (token, incarnation)) in [(11, 0), (22, 2), (33, 0)].into_iter().enumerate() {
            let entry = RosterEntry {
                token,
                pid: 1,
                incarnation,
                status: RosterEntry::UP,
                flags: 0,
            };
            slots.update(i, |s| s.follow_roster(entry, true));
        }
        slots
    }

    fn velocity(agent: u32, tick: u64, u: [f64; 2], token: u64) -> Command {
        Command {
            tick,
            u,
            agent,
            kind: Command::VELOCITY,
            epoch: EPOCH,
            token,
            seq: 1,
            ..Command::default()
        }
    }

    fn hello(agent: u32, token: u64) -> Command {
        Command {
            kind: Command::HELLO,
            ..velocity(agent, 0, [0.0; 2], token)
        }
    }

    fn sender(agent: usize, token: u64, incarnation: u32) -> Sender {
        Sender {
            agent,
            registration: Some(Registration { token, incarnation }),
        }
    }

    fn cause(result: Result<Accepted, Refused>) -> Option<RejectCause> {
        result.err().map(|r| r.cause)
    }

    #[test]
    fn each_cause_is_found() {
        let slots = up();
        let lockstep = rules(Mode::Lockstep, true);
        let mut answered = up();
        answered.update(2, |s| s.answer());
        let cases = [
            (velocity(3, 5, [0.1, 0.0], 33), 2, RejectCause::UnknownAgent),
            (
                Command {
                    kind: 9,
                    ..velocity(2, 5, [0.1, 0.0], 33)
                },
                2,
                RejectCause::UnknownAgent,
            ),
            (velocity(2, 5, [0.1, 0.0], 0), 2, RejectCause::WrongToken),
            (
                velocity(2, 5, [0.1, 0.0], 33),
                1,
                RejectCause::WrongPublisher,
            ),
            (
                Command {
                    epoch: EPOCH - 1,
                    ..velocity(2, 5, [0.1, 0.0], 33)
                },
                2,
                RejectCause::WrongEpoch,
            ),
            (velocity(2, 4, [0.1, 0.0], 33), 2, RejectCause::WrongTick),
            (velocity(2, 6, [0.1, 0.0], 33), 2, RejectCause::WrongTick),
            (
                velocity(2, 5, [f64::NAN, 0.0], 33),
                2,
                RejectCause::NonFinite,
            ),
            (
                velocity(2, 5, [0.0, f64::INFINITY], 33),
                2,
                RejectCause::NonFinite,
            ),
            (velocity(2, 5, [8.0, 6.01], 33), 2, RejectCause::TooFast),
        ];
        for (cmd, board, expected) in cases {
            let got = cause(admit(&lockstep, slots.as_slice(), &cmd, board, 5));
            assert_eq!(got, Some(expected), "{cmd:?} on board {board}");
        }
        let repeat = admit(
            &lockstep,
            answered.as_slice(),
            &velocity(2, 5, [0.1, 0.0], 33),
            2,
            5,
        );
        assert_eq!(cause(repeat), Some(RejectCause::Duplicate));
    }

    #[test]
    fn the_first_cause_that_applies_is_the_one() {
        let slots = up();
        let lockstep = rules(Mode::Lockstep, true);
        let admit5 =
            |cmd: Command, board| cause(admit(&lockstep, slots.as_slice(), &cmd, board, 5));
        let bad = |agent, tick, token| Command {
            epoch: EPOCH + 1,
            ..velocity(agent, tick, [f64::NAN, 0.0], token)
        };
        assert_eq!(admit5(bad(7, 5, 0), 1), Some(RejectCause::UnknownAgent));
        assert_eq!(admit5(bad(2, 5, 0), 1), Some(RejectCause::WrongToken));
        assert_eq!(admit5(bad(2, 5, 33), 1), Some(RejectCause::WrongPublisher));
        assert_eq!(admit5(bad(2, 4, 33), 2), Some(RejectCause::WrongEpoch));
        let stale_nan = velocity(2, 4, [f64::NAN, 0.0], 33);
        assert_eq!(admit5(stale_nan, 2), Some(RejectCause::WrongTick));
        // Infinite is too fast too; non-finite comes first.
        let inf = velocity(2, 5, [f64::INFINITY, 0.0], 33);
        assert_eq!(admit5(inf, 2), Some(RejectCause::NonFinite));
    }

    #[test]
    fn a_command_of_the_current_token_on_its_own_board_is_taken_up_to_max_speed() {
        let slots = up();
        let got = admit(
            &rules(Mode::Lockstep, true),
            slots.as_slice(),
            &velocity(1, 5, [6.0, 8.0], 22),
            1,
            5,
        );
        assert_eq!(
            got,
            Ok(Accepted {
                sender: sender(1, 22, 2),
                message: Message::Velocity {
                    tick: 5,
                    u: [6.0, 8.0],
                    current: true
                },
            })
        );
    }

    #[test]
    fn a_refusal_names_the_sender_once_it_is_known_and_whether_it_answered_the_tick() {
        let slots = up();
        let lockstep = rules(Mode::Lockstep, true);
        let refused = |cmd: Command, board| {
            admit(&lockstep, slots.as_slice(), &cmd, board, 5)
                .err()
                .map(|r| (r.sender, r.answers_tick))
        };
        let known = Some(sender(0, 11, 0));
        assert_eq!(
            refused(velocity(0, 5, [0.1, 0.0], 12), 0),
            Some((None, false))
        );
        assert_eq!(
            refused(velocity(0, 5, [0.1, 0.0], 11), 1),
            Some((None, false))
        );
        assert_eq!(
            refused(velocity(0, 6, [0.1, 0.0], 11), 0),
            Some((known, false))
        );
        assert_eq!(
            refused(velocity(0, 5, [f64::NAN, 0.0], 11), 0),
            Some((known, true))
        );
        assert_eq!(
            refused(velocity(0, 5, [20.0, 0.0], 11), 0),
            Some((known, true))
        );
        // Realtime: a late command with a bad value does not answer the tick being collected.
        let late = admit(
            &rules(Mode::Realtime, true),
            slots.as_slice(),
            &velocity(0, 4, [20.0, 0.0], 11),
            0,
            5,
        );
        assert_eq!(late.err().map(|r| r.answers_tick), Some(false));
    }

    #[test]
    fn a_hello_is_checked_for_its_sender_only() {
        let mut slots = up();
        let lockstep = rules(Mode::Lockstep, true);
        let old = Command {
            epoch: EPOCH - 1,
            tick: 99,
            ..hello(1, 22)
        };
        assert_eq!(
            admit(&lockstep, slots.as_slice(), &old, 1, 5),
            Ok(Accepted {
                sender: sender(1, 22, 2),
                message: Message::Hello
            })
        );
        assert_eq!(
            cause(admit(&lockstep, slots.as_slice(), &hello(1, 22), 0, 5)),
            Some(RejectCause::WrongPublisher)
        );
        // A down agent's token is no token.
        let down = RosterEntry {
            status: RosterEntry::DOWN,
            ..slots.get(1).roster
        };
        slots.update(1, |s| s.follow_roster(down, true));
        assert_eq!(
            cause(admit(&lockstep, slots.as_slice(), &hello(1, 22), 1, 5)),
            Some(RejectCause::WrongToken)
        );
    }

    #[test]
    fn without_a_roster_every_message_is_believed() {
        let slots = Slots::new(3, false);
        let got = admit(
            &rules(Mode::Lockstep, false),
            slots.as_slice(),
            &velocity(2, 5, [0.1, 0.0], 0),
            1,
            5,
        );
        assert_eq!(
            got.map(|a| a.sender),
            Ok(Sender {
                agent: 2,
                registration: None
            })
        );
    }

    #[test]
    fn realtime_takes_late_commands_but_not_future_older_or_repeated_ones() {
        let mut slots = up();
        let realtime = rules(Mode::Realtime, true);
        let at5 = |slots: &Slots, tick| {
            admit(
                &realtime,
                slots.as_slice(),
                &velocity(0, tick, [0.1, 0.0], 11),
                0,
                5,
            )
        };
        assert_eq!(
            at5(&slots, 4).map(|a| a.message),
            Ok(Message::Velocity {
                tick: 4,
                u: [0.1, 0.0],
                current: false
            })
        );
        assert_eq!(cause(at5(&slots, 6)), Some(RejectCause::WrongTick));
        slots.update(0, |s| s.latest = Some((4, [0.1, 0.0])));
        assert_eq!(cause(at5(&slots, 4)), Some(RejectCause::Duplicate));
        assert_eq!(cause(at5(&slots, 3)), Some(RejectCause::WrongTick));
        assert!(at5(&slots, 5).is_ok());
        // The tick being collected, once answered.
        slots.update(0, |s| s.answer());
        assert_eq!(cause(at5(&slots, 5)), Some(RejectCause::Duplicate));
    }
}
