//! The command board of each agent's next incarnation, made by the supervisor ahead of need.
//!
//! Making a board (an iceoryx2 blackboard service) takes about half a millisecond here, and a
//! plant and a replacement agent that both find it missing race to make it, the one that loses
//! trying again a millisecond later: measured, the plant then stopped ticking for 0.5-4.7 ms
//! at each recovery. Made in the supervision loop while the agent still runs, the next
//! incarnation's board is only opened after a death. The supervisor holds no writer of it:
//! the board's one writer is still the process given that incarnation. Only in a run with
//! spares, as the plant opens them ahead only then (`plant::inbox`).

use wire::boards::CommandBoard;

/// The boards made ahead, per agent.
pub(super) struct NextBoards {
    /// `ahead[i]`: agent `i`'s incarnation whose board is made, and the board.
    ahead: Vec<Option<(u32, CommandBoard)>>,
    /// The board made ahead before, held until the next one is made: it is the current
    /// incarnation's, and a service nobody holds any more is removed.
    before: Vec<Option<CommandBoard>>,
    /// Making failed: no more are made (a restart makes its board itself, as without).
    failed: bool,
}

impl NextBoards {
    pub fn new(n: usize) -> Self {
        Self {
            ahead: (0..n).map(|_| None).collect(),
            before: (0..n).map(|_| None).collect(),
            failed: false,
        }
    }

    /// The board to make next, if one is missing: `(agent, incarnation)` for agents now in
    /// `incarnations`, if making has not failed.
    pub fn wanted(&self, incarnations: impl IntoIterator<Item = u32>) -> Option<(usize, u32)> {
        if self.failed {
            return None;
        }
        let made = self.ahead.iter().map(|a| a.as_ref().map(|(k, _)| *k));
        next_missing(made, incarnations)
    }

    /// The board of agent `i`'s incarnation `incarnation` is made.
    pub fn made(&mut self, i: usize, incarnation: u32, board: CommandBoard) {
        let Some(ahead) = self.ahead.get_mut(i) else {
            return;
        };
        self.before[i] = ahead.take().map(|(_, b)| b);
        *ahead = Some((incarnation, board));
    }

    /// Making one failed: no more are made.
    pub fn failed(&mut self) {
        self.failed = true;
    }
}

/// The first agent whose next incarnation (one past `incarnations`) is not in `made`.
fn next_missing(
    made: impl IntoIterator<Item = Option<u32>>,
    incarnations: impl IntoIterator<Item = u32>,
) -> Option<(usize, u32)> {
    made.into_iter()
        .zip(incarnations)
        .enumerate()
        .find_map(|(i, (made, now))| {
            let next = now.checked_add(1)?;
            (made != Some(next)).then_some((i, next))
        })
}

#[cfg(test)]
mod tests {
    use super::next_missing;

    #[test]
    fn the_next_board_missing_is_the_first_agent_s_without_its_next_incarnation() {
        assert_eq!(next_missing([None, None], [0, 0]), Some((0, 1)));
        assert_eq!(next_missing([Some(1), None], [0, 0]), Some((1, 1)));
        assert_eq!(next_missing([Some(1), Some(1)], [0, 0]), None);
        // Agent 2 was restarted into incarnation 1: its board of incarnation 2 is missing.
        assert_eq!(next_missing([Some(1), Some(1)], [0, 1]), Some((1, 2)));
        // Restarted twice before the loop made one: the next one is wanted, not the one missed.
        assert_eq!(next_missing([Some(1)], [3]), Some((0, 4)));
        // No incarnation past the last.
        assert_eq!(next_missing([None], [u32::MAX]), None);
    }
}
