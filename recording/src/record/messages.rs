//! The messages of the replay channels, as written and as read back: `/replay/step` and
//! `/replay/keyframe` (see the schemas `formation.ReplayStep` and `formation.ReplayKeyframe`).
//!
//! Floats are written by serde_json's shortest round-trip form and read with its
//! `float_roundtrip` parser, so every `u` and position comes back bit for bit. A number that is
//! not finite (a diverging run) is written as `null` and read back as NaN.

use serde::ser::SerializeSeq as _;
use serde::{Deserialize, Serialize, Serializer};
use wire::{AgentTelemetry, StepEntry};

/// What the plant did with one agent in one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// Its command was integrated.
    Used,
    /// Held still: the roster said it was down.
    HeldDown,
    /// Held still: no command in time (lockstep timeout, realtime command too old).
    HeldLate,
    /// Held still: its command was refused (non-finite, too fast).
    HeldRejected,
    /// Held still: a new incarnation was started and has not connected yet.
    HeldConnecting,
}

impl StepStatus {
    /// The status of a plant's [`AgentTelemetry::status`] value.
    pub fn of_wire(status: u32) -> Self {
        match status {
            AgentTelemetry::USED => Self::Used,
            AgentTelemetry::HELD_DOWN => Self::HeldDown,
            AgentTelemetry::HELD_REJECTED => Self::HeldRejected,
            AgentTelemetry::HELD_CONNECTING => Self::HeldConnecting,
            _ => Self::HeldLate,
        }
    }

    pub fn held(self) -> bool {
        self != Self::Used
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Used => "used",
            Self::HeldDown => "held_down",
            Self::HeldLate => "held_late",
            Self::HeldRejected => "held_rejected",
            Self::HeldConnecting => "held_connecting",
        }
    }
}

/// One agent's part of a `/replay/step` message.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepAgent {
    /// 1-based label.
    pub id: usize,
    /// The `u` integrated, exact; `[0, 0]` when held.
    #[serde(deserialize_with = "crate::trajlog::point_or_nan")]
    pub u: [f64; 2],
    pub status: StepStatus,
    /// The tick of the state the used command answered; `None` when held.
    pub answered_tick: Option<u64>,
    /// The incarnation the plant had registered; `None` when none.
    pub incarnation: Option<u32>,
}

impl StepAgent {
    /// Agent `i` (0-based) of a step record.
    pub fn of_wire(i: usize, e: &StepEntry) -> Self {
        Self {
            id: i + 1,
            u: e.u,
            status: StepStatus::of_wire(e.status),
            answered_tick: (e.answered_tick != StepEntry::NO_TICK).then_some(e.answered_tick),
            incarnation: (e.incarnation != AgentTelemetry::NONE).then_some(e.incarnation),
        }
    }
}

/// A `/replay/step` message read back.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayStep {
    pub tick: u64,
    pub epoch: u32,
    pub agents: Vec<StepAgent>,
}

/// A `/replay/step` message to write, straight from a step record (allocates nothing).
#[derive(Serialize)]
pub struct ReplayStepOut<'a> {
    pub tick: u64,
    pub epoch: u32,
    #[serde(serialize_with = "agents_of_wire")]
    pub agents: &'a [StepEntry],
}

fn agents_of_wire<S: Serializer>(entries: &&[StepEntry], s: S) -> Result<S::Ok, S::Error> {
    let mut seq = s.serialize_seq(Some(entries.len()))?;
    for (i, e) in entries.iter().enumerate() {
        seq.serialize_element(&StepAgent::of_wire(i, e))?;
    }
    seq.end()
}

/// A `/replay/keyframe` message: the positions at the start of `tick`, before its commands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayKeyframe {
    pub tick: u64,
    pub epoch: u32,
    #[serde(deserialize_with = "crate::trajlog::points_or_nan")]
    pub positions: Vec<[f64; 2]>,
}

/// A `/replay/keyframe` message to write, from a record's `x_1, y_1, ...` (allocates nothing).
#[derive(Serialize)]
pub struct ReplayKeyframeOut<'a> {
    pub tick: u64,
    pub epoch: u32,
    #[serde(serialize_with = "pairs")]
    pub positions: &'a [f64],
}

fn pairs<S: Serializer>(xy: &&[f64], s: S) -> Result<S::Ok, S::Error> {
    let mut seq = s.serialize_seq(Some(xy.len() / 2))?;
    for p in xy.chunks_exact(2) {
        seq.serialize_element(&[p[0], p[1]])?;
    }
    seq.end()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_round_trips_bit_for_bit() {
        let entries = [
            StepEntry {
                u: [0.1 + 0.2, -5e-324],
                answered_tick: 7,
                status: AgentTelemetry::USED,
                incarnation: 2,
                ..StepEntry::default()
            },
            StepEntry {
                u: [0.0, -0.0],
                answered_tick: StepEntry::NO_TICK,
                status: AgentTelemetry::HELD_CONNECTING,
                incarnation: AgentTelemetry::NONE,
                ..StepEntry::default()
            },
        ];
        let text = serde_json::to_string(&ReplayStepOut {
            tick: 7,
            epoch: 1,
            agents: &entries,
        })
        .unwrap();
        let back: ReplayStep = serde_json::from_str(&text).unwrap();
        assert_eq!((back.tick, back.epoch), (7, 1));
        let [a, b] = back.agents.as_slice() else {
            panic!("two agents: {text}");
        };
        assert_eq!(a.u.map(f64::to_bits), entries[0].u.map(f64::to_bits));
        assert_eq!(
            (a.id, a.status, a.answered_tick),
            (1, StepStatus::Used, Some(7))
        );
        assert_eq!(b.u.map(f64::to_bits), [0.0f64, -0.0].map(f64::to_bits));
        assert_eq!(
            (b.status, b.answered_tick, b.incarnation),
            (StepStatus::HeldConnecting, None, None)
        );
        assert!(text.contains(r#""status":"held_connecting""#), "{text}");
    }

    #[test]
    fn a_keyframe_round_trips_and_a_non_finite_position_is_null() {
        let xy = [1.0 / 3.0, 2.5, f64::NAN, 1e300];
        let text = serde_json::to_string(&ReplayKeyframeOut {
            tick: 0,
            epoch: 0,
            positions: &xy,
        })
        .unwrap();
        assert!(text.contains("null"), "{text}");
        let back: ReplayKeyframe = serde_json::from_str(&text).unwrap();
        assert_eq!(back.positions[0][0].to_bits(), (1.0f64 / 3.0).to_bits());
        assert!(back.positions[1][0].is_nan());
    }
}
