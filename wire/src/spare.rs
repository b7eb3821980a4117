//! How the supervisor talks to a spare agent process (`agent --spare`) over its stdin and
//! stdout; a leaf, like [`crate::names`].
//!
//! A spare reads the scenario from stdin up to [`SCENARIO_END`] (stdin stays open), joins the
//! run (its node, the epoch board, the doorbells; no command board), writes [`READY`] to its
//! stdout, and waits on stdin for one [`Assignment`] line: which agent it now is, its
//! incarnation and its token. Only then does it open that incarnation's command board. The end
//! of stdin before an assignment (the supervisor stops, or gives the spare up) ends it.

use thiserror::Error;

/// Ends the scenario on a spare's stdin (TOML never contains a NUL).
pub const SCENARIO_END: u8 = 0;

/// What a spare writes to its stdout once it has joined the run and waits for an assignment.
pub const READY: &str = "ready";

/// The agent a spare becomes: `<id> <incarnation> <token>` on one line, the id 1-based.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Assignment {
    /// 0-based agent label.
    pub agent: usize,
    pub incarnation: u32,
    pub token: u64,
}

/// An assignment line could not be read.
#[derive(Debug, Error, PartialEq, Eq)]
#[error("not an assignment `<id> <incarnation> <token>`: `{0}`")]
pub struct AssignmentError(pub String);

impl Assignment {
    /// The line the supervisor writes (with its newline).
    pub fn line(&self) -> String {
        format!("{} {} {}\n", self.agent + 1, self.incarnation, self.token)
    }

    /// Reads a line written by [`Assignment::line`].
    pub fn parse(line: &str) -> Result<Self, AssignmentError> {
        let bad = || AssignmentError(line.trim_end().to_string());
        let mut words = line.split_whitespace();
        let id: usize = words.next().and_then(|w| w.parse().ok()).ok_or_else(bad)?;
        let incarnation = words.next().and_then(|w| w.parse().ok()).ok_or_else(bad)?;
        let token = words.next().and_then(|w| w.parse().ok()).ok_or_else(bad)?;
        if id == 0 || words.next().is_some() {
            return Err(bad());
        }
        Ok(Self {
            agent: id - 1,
            incarnation,
            token,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_assignment_comes_back_from_its_line() {
        let a = Assignment {
            agent: 2,
            incarnation: 7,
            token: u64::MAX,
        };
        assert_eq!(a.line(), format!("3 7 {}\n", u64::MAX));
        assert_eq!(Assignment::parse(&a.line()), Ok(a));
        for bad in ["", "3 7", "0 1 2", "3 7 9 1", "x 1 2", "3 -1 2"] {
            assert!(Assignment::parse(bad).is_err(), "{bad}");
        }
    }
}
