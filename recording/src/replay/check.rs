//! The replay: `p += dt u` from the first keyframe with every tick's recorded step, checked
//! bit for bit against every keyframe and scene position; with `resim`, every used command
//! recomputed from the law on the replayed positions of the tick it answered.

use std::collections::{BTreeMap, VecDeque};

use serde::Serialize;

use super::commander::Commander;
use super::read::Recording;
use crate::record::messages::ReplayStep;

/// Replayed positions kept for `--resim`: a realtime command may answer an older tick.
const HISTORY: usize = 8192;

/// The first value that differs.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Mismatch {
    /// `keyframe`, `scene` (a recorded position) or `command` (`--resim`).
    pub what: &'static str,
    pub tick: u64,
    /// The epoch of the keyframe or step (null for a scene).
    pub epoch: Option<u32>,
    /// 1-based agent.
    pub agent: usize,
    /// `x` or `y`.
    pub axis: &'static str,
    pub recorded: f64,
    pub replayed: f64,
    /// Units in the last place between the two.
    pub ulps: u64,
}

/// How a replay ended.
#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(tag = "verdict", rename_all = "snake_case")]
pub enum Verdict {
    Match,
    Mismatch(Mismatch),
    /// Steps are missing: nothing past `first_missing_tick` can be recomputed.
    Incomplete {
        first_missing_tick: u64,
        why: String,
    },
}

/// What a replay found.
#[derive(Debug, Clone, Serialize)]
pub struct Replay {
    #[serde(flatten)]
    pub verdict: Verdict,
    /// The first keyframe's tick and the end's (the final keyframe's).
    pub first_tick: u64,
    pub end_tick: Option<u64>,
    /// The plant epochs the steps came from.
    pub epochs: Vec<u32>,
    pub steps: u64,
    /// Steps of a tick a later epoch ran again (replaced by the later one).
    pub steps_replaced: u64,
    pub keyframes_checked: u64,
    pub scenes_checked: u64,
    pub commands_checked: u64,
    /// The replayed positions at the end (or where the replay stopped).
    pub final_positions: Vec<[f64; 2]>,
}

/// Distance in units in the last place (0 for equal bits; NaNs are equal to each other).
pub fn ulps(a: f64, b: f64) -> u64 {
    if a.is_nan() && b.is_nan() {
        return 0;
    }
    let ordered = |x: f64| {
        let bits = x.to_bits() as i64;
        i128::from(if bits < 0 { i64::MIN - bits } else { bits })
    };
    (ordered(a) - ordered(b))
        .unsigned_abs()
        .min(u128::from(u64::MAX)) as u64
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// The first coordinate where `recorded` and `replayed` differ.
fn compare(
    what: &'static str,
    tick: u64,
    epoch: Option<u32>,
    recorded: &[[f64; 2]],
    replayed: &[[f64; 2]],
) -> Option<Mismatch> {
    for (i, (r, p)) in recorded.iter().zip(replayed).enumerate() {
        for (axis, name) in ["x", "y"].into_iter().enumerate() {
            if !same(r[axis], p[axis]) {
                return Some(Mismatch {
                    what,
                    tick,
                    epoch,
                    agent: i + 1,
                    axis: name,
                    recorded: r[axis],
                    replayed: p[axis],
                    ulps: ulps(r[axis], p[axis]),
                });
            }
        }
    }
    None
}

/// The steps that count: per tick, the latest epoch's.
pub fn counting_steps(recording: &Recording) -> (BTreeMap<u64, &ReplayStep>, u64) {
    let mut by_tick: BTreeMap<u64, &ReplayStep> = BTreeMap::new();
    let mut replaced = 0;
    for s in &recording.steps {
        match by_tick.get(&s.tick) {
            Some(old) if old.epoch > s.epoch => replaced += 1,
            Some(_) => {
                replaced += 1;
                by_tick.insert(s.tick, s);
            }
            None => {
                by_tick.insert(s.tick, s);
            }
        }
    }
    (by_tick, replaced)
}

/// Replays `recording`; with `resim`, recomputes every command with it too.
pub fn replay(recording: &Recording, mut resim: Option<&mut (dyn Commander + 'static)>) -> Replay {
    let dt = recording.setup.scenario.formation.dt;
    let (by_tick, steps_replaced) = counting_steps(recording);
    let mut epochs: Vec<u32> = recording.steps.iter().map(|s| s.epoch).collect();
    epochs.sort_unstable();
    epochs.dedup();
    let mut keyframes: Vec<_> = recording.keyframes.iter().collect();
    keyframes.sort_by_key(|k| (k.tick, k.epoch));
    let mut scenes: Vec<_> = recording.scenes.iter().collect();
    scenes.sort_by_key(|s| s.tick);
    let mut out = Replay {
        verdict: Verdict::Match,
        first_tick: 0,
        end_tick: None,
        epochs,
        steps: recording.steps.len() as u64,
        steps_replaced,
        keyframes_checked: 0,
        scenes_checked: 0,
        commands_checked: 0,
        final_positions: Vec::new(),
    };
    let Some(first) = keyframes.first() else {
        out.verdict = Verdict::Incomplete {
            first_missing_tick: 0,
            why: "no keyframe: the positions the run started from are missing".into(),
        };
        return out;
    };
    out.first_tick = first.tick;
    // The end: the last keyframe, when no step follows it (the final state's).
    let end = keyframes
        .last()
        .map(|k| k.tick)
        .filter(|t| !by_tick.contains_key(t));
    out.end_tick = end;
    // The first tick without a step: the replay cannot go past it.
    let gap = (first.tick..)
        .find(|t| !by_tick.contains_key(t))
        .unwrap_or(u64::MAX);
    let mut incomplete = |why: String| {
        out.verdict = Verdict::Incomplete {
            first_missing_tick: gap,
            why,
        };
        gap
    };
    let stop = match (&recording.damage, end) {
        (Some(why), _) => incomplete(format!("the file ends early or is damaged: {why}")),
        (None, Some(end)) if gap < end => incomplete(format!("no step of tick {gap}")),
        (None, Some(end)) => end,
        (None, None) => incomplete(format!("no final keyframe, and no step of tick {gap}")),
    };
    let mut history: VecDeque<(u64, Vec<[f64; 2]>)> = VecDeque::new();
    let mut p = first.positions.clone();
    let (mut ki, mut si) = (0, 0);
    for k in first.tick..=stop {
        while let Some(kf) = keyframes.get(ki).filter(|kf| kf.tick <= k) {
            ki += 1;
            if kf.tick < k {
                continue;
            }
            out.keyframes_checked += 1;
            if let Some(m) = compare("keyframe", k, Some(kf.epoch), &kf.positions, &p) {
                out.verdict = Verdict::Mismatch(m);
                out.final_positions = p;
                return out;
            }
        }
        while let Some(scene) = scenes.get(si).filter(|s| s.tick <= k) {
            si += 1;
            if scene.tick < k {
                continue;
            }
            out.scenes_checked += 1;
            if let Some(m) = compare("scene", k, None, &scene.positions, &p) {
                out.verdict = Verdict::Mismatch(m);
                out.final_positions = p;
                return out;
            }
        }
        if k == stop {
            break;
        }
        let Some(step) = by_tick.get(&k) else { break };
        if let Some(commander) = resim.as_deref_mut() {
            if history.len() == HISTORY {
                history.pop_front();
            }
            history.push_back((k, p.clone()));
            if let Some(m) = resim_step(commander, step, &history) {
                out.verdict = Verdict::Mismatch(m);
                out.final_positions = p;
                return out;
            }
            out.commands_checked += step.agents.len() as u64;
        }
        for (pi, a) in p.iter_mut().zip(&step.agents) {
            pi[0] += dt * a.u[0];
            pi[1] += dt * a.u[1];
        }
    }
    out.final_positions = p;
    out
}

/// The first command of `step` that `commander` does not give, on the replayed positions of
/// the tick it answered (`history`, the newest last); a held agent's must be zero. A command
/// the commander cannot give is said on stderr and counts as NaN.
fn resim_step(
    commander: &mut dyn Commander,
    step: &ReplayStep,
    history: &VecDeque<(u64, Vec<[f64; 2]>)>,
) -> Option<Mismatch> {
    for (agent, a) in step.agents.iter().enumerate() {
        let expected = match a.answered_tick {
            None => Ok([0.0, 0.0]),
            Some(at) => history
                .iter()
                .rev()
                .find(|(t, _)| *t == at)
                .ok_or_else(|| format!("the positions of tick {at} are gone"))
                .and_then(|(_, p)| commander.command(agent, at, p)),
        };
        let expected = expected.unwrap_or_else(|e| {
            eprintln!("error: tick {}: {e}", step.tick);
            [f64::NAN; 2]
        });
        for (axis, name) in ["x", "y"].into_iter().enumerate() {
            if !same(a.u[axis], expected[axis]) {
                return Some(Mismatch {
                    what: "command",
                    tick: step.tick,
                    epoch: Some(step.epoch),
                    agent: a.id,
                    axis: name,
                    recorded: a.u[axis],
                    replayed: expected[axis],
                    ulps: ulps(a.u[axis], expected[axis]),
                });
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ulps_count_representable_values_between() {
        assert_eq!(ulps(1.0, 1.0), 0);
        assert_eq!(ulps(1.0, f64::from_bits(1.0f64.to_bits() + 3)), 3);
        assert_eq!(ulps(0.0, -0.0), 0);
        assert_eq!(ulps(-5e-324, 5e-324), 2);
        assert_eq!(ulps(f64::NAN, f64::NAN), 0);
    }
}
