//! `replay --agent I`: one agent's law replayed on its recorded inputs, tick by tick: its own
//! and its neighbours' positions at the tick its command answered (replayed from the
//! keyframe), the command the plant integrated, and the law's command on those inputs.

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;

use serde::Serialize;

use super::check::{counting_steps, ulps};
use super::commander::law_command;
use super::read::Recording;
use crate::record::messages::StepStatus;

/// A neighbour's position as the agent read it.
#[derive(Debug, Clone, Serialize)]
pub struct Neighbor {
    /// 1-based label.
    pub id: usize,
    pub p: [f64; 2],
}

/// One tick of one agent.
#[derive(Debug, Clone, Serialize)]
pub struct AgentRow {
    pub tick: u64,
    pub epoch: u32,
    pub status: StepStatus,
    /// The tick whose state the used command answered; null when held (then the inputs are
    /// the state of `tick`, and `law` is what the agent would have sent).
    pub answered_tick: Option<u64>,
    /// The time the law was evaluated at, `input_tick * dt`.
    pub t: f64,
    pub p_self: [f64; 2],
    pub neighbors: Vec<Neighbor>,
    /// The `u` the plant integrated.
    pub u: [f64; 2],
    /// The law's command on the inputs.
    pub law: [f64; 2],
    /// ULPs between `u` and `law` (null when held).
    pub ulps: Option<[u64; 2]>,
}

/// The rows of agent `agent` (0-based) for ticks `from..=to`, as far as the recording replays.
pub fn rows(recording: &Recording, agent: usize, from: u64, to: u64) -> Vec<AgentRow> {
    let dt = recording.setup.scenario.formation.dt;
    let laws = recording.setup.formation.agent_laws();
    let Some(law) = laws.get(agent) else {
        return Vec::new();
    };
    let (by_tick, _) = counting_steps(recording);
    let mut keyframes: Vec<_> = recording.keyframes.iter().collect();
    keyframes.sort_by_key(|k| (k.tick, k.epoch));
    let Some(first) = keyframes.first() else {
        return Vec::new();
    };
    let mut p = first.positions.clone();
    let mut history: VecDeque<(u64, Vec<[f64; 2]>)> = VecDeque::new();
    let mut out = Vec::new();
    let steps: BTreeMap<u64, _> = by_tick
        .range(first.tick..=to)
        .map(|(k, s)| (*k, *s))
        .collect();
    let mut expected = first.tick;
    for (k, step) in steps {
        if k != expected {
            break;
        }
        expected = k + 1;
        if history.len() == 8192 {
            history.pop_front();
        }
        history.push_back((k, p.clone()));
        if k >= from
            && let Some(a) = step.agents.get(agent)
        {
            let input_tick = a.answered_tick.unwrap_or(k);
            if let Some((_, inputs)) = history.iter().rev().find(|(t, _)| *t == input_tick) {
                let law_u = law_command(law, dt, input_tick, inputs).unwrap_or([f64::NAN; 2]);
                out.push(AgentRow {
                    tick: k,
                    epoch: step.epoch,
                    status: a.status,
                    answered_tick: a.answered_tick,
                    t: input_tick as f64 * dt,
                    p_self: inputs.get(agent).copied().unwrap_or([f64::NAN; 2]),
                    neighbors: law
                        .neighbors()
                        .iter()
                        .map(|&j| Neighbor {
                            id: j + 1,
                            p: inputs.get(j).copied().unwrap_or([f64::NAN; 2]),
                        })
                        .collect(),
                    u: a.u,
                    law: law_u,
                    ulps: a
                        .answered_tick
                        .map(|_| [ulps(a.u[0], law_u[0]), ulps(a.u[1], law_u[1])]),
                });
            }
        }
        for (pi, a) in p.iter_mut().zip(&step.agents) {
            pi[0] += dt * a.u[0];
            pi[1] += dt * a.u[1];
        }
    }
    out
}

/// The rows as CSV, one line per tick (floats in their shortest exact form).
pub fn csv(rows: &[AgentRow]) -> String {
    let mut text = String::from(
        "tick,epoch,status,answered_tick,t,x,y,n1,n1_x,n1_y,n2,n2_x,n2_y,u_x,u_y,law_x,law_y,ulps_x,ulps_y\n",
    );
    for r in rows {
        let answered = r.answered_tick.map_or(String::new(), |t| t.to_string());
        write!(
            text,
            "{},{},{},{answered},{:?},{:?},{:?}",
            r.tick,
            r.epoch,
            r.status.name(),
            r.t,
            r.p_self[0],
            r.p_self[1]
        )
        .ok();
        for slot in 0..2 {
            match r.neighbors.get(slot) {
                Some(n) => write!(text, ",{},{:?},{:?}", n.id, n.p[0], n.p[1]),
                None => write!(text, ",,,"),
            }
            .ok();
        }
        write!(
            text,
            ",{:?},{:?},{:?},{:?}",
            r.u[0], r.u[1], r.law[0], r.law[1]
        )
        .ok();
        match r.ulps {
            Some([x, y]) => writeln!(text, ",{x},{y}"),
            None => writeln!(text, ",,"),
        }
        .ok();
    }
    text
}
