//! What the bridge of the plant's host counts per remote host: round trips, messages lost,
//! messages refused.

use hdrhistogram::Histogram;
use serde::Serialize;

/// Why the bridge refused a message from a host (each counts once, under the first that
/// applies).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The agent is not one of the host's, or the message is not one.
    UnknownAgent,
    /// Not the incarnation and token the run's roster gives the agent: a stale incarnation
    /// (after a partition, a restart).
    WrongToken,
    /// A message of the incarnation already carried (`seq` not newer).
    Duplicate,
}

/// The round trip of a host's tick (state out -> its commands in), microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RttSummary {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Refused messages by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Refused {
    pub unknown_agent: u64,
    pub wrong_token: u64,
    pub duplicate: u64,
}

/// What the bridge saw of one host.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct HostStats {
    pub rtt_us: RttSummary,
    /// Messages of the tick exchange that never arrived: states the host never answered
    /// (the answers that were lost, too, show as such a gap), and every message a partition
    /// dropped either way.
    pub messages_lost: u64,
    /// States sent to the host.
    pub states_sent: u64,
    /// Its messages carried to the plant.
    pub messages_received: u64,
    /// Commands written to the plant's boards.
    pub commands_carried: u64,
    pub refused: Refused,
}

/// The counters as the bridge's threads keep them.
#[derive(Debug)]
pub(crate) struct Counters {
    rtt_ns: Histogram<u64>,
    /// The newest state answered.
    answered: u64,
    pub lost: u64,
    pub states_sent: u64,
    pub received: u64,
    pub carried: u64,
    pub refused: Refused,
}

impl Counters {
    pub fn new() -> Self {
        Self {
            // 1 us .. 100 s, 3 digits.
            rtt_ns: Histogram::new_with_bounds(1_000, 100_000_000_000, 3)
                .expect("constant histogram bounds are valid"),
            answered: 0,
            lost: 0,
            states_sent: 0,
            received: 0,
            carried: 0,
            refused: Refused::default(),
        }
    }

    /// An answer to state `answers`, sent at `sent_ns`, arrived at `now_ns`: its round trip,
    /// and the states between the last one answered and this one that were never answered.
    pub fn answered(&mut self, answers: u64, sent_ns: u64, now_ns: u64) {
        if answers == 0 {
            return;
        }
        if answers > self.answered {
            self.lost += answers - self.answered - 1;
            self.answered = answers;
            self.rtt_ns
                .saturating_record(now_ns.saturating_sub(sent_ns).max(1_000));
        }
    }

    /// The states a partition kept from the host are answered by nobody: counted already.
    pub fn skip_to(&mut self, seq: u64) {
        self.answered = self.answered.max(seq);
    }

    pub fn refuse(&mut self, why: Refusal) {
        match why {
            Refusal::UnknownAgent => self.refused.unknown_agent += 1,
            Refusal::WrongToken => self.refused.wrong_token += 1,
            Refusal::Duplicate => self.refused.duplicate += 1,
        }
    }

    pub fn stats(&self) -> HostStats {
        let us = |q: f64| {
            if self.rtt_ns.is_empty() {
                0.0
            } else {
                self.rtt_ns.value_at_quantile(q) as f64 / 1e3
            }
        };
        HostStats {
            rtt_us: RttSummary {
                p50: us(0.5),
                p99: us(0.99),
                max: if self.rtt_ns.is_empty() {
                    0.0
                } else {
                    self.rtt_ns.max() as f64 / 1e3
                },
            },
            messages_lost: self.lost,
            states_sent: self.states_sent,
            messages_received: self.received,
            commands_carried: self.carried,
            refused: self.refused,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_in_the_answers_are_lost_messages() {
        let mut c = Counters::new();
        c.answered(1, 0, 300_000);
        c.answered(2, 0, 200_000);
        c.answered(5, 0, 250_000);
        // A late answer to a state already counted lost is not a round trip.
        c.answered(4, 0, 900_000_000);
        let s = c.stats();
        assert_eq!(s.messages_lost, 2);
        assert!(s.rtt_us.max < 400.0, "{s:?}");
        c.skip_to(9);
        c.answered(10, 0, 1_000_000);
        assert_eq!(c.stats().messages_lost, 2);
    }
}
